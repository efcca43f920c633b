"""Combination rules, the conflict K, its weight, and decombination.

The rules are pure functions on arrays (``RULES[name](arrays) -> array``,
each array ``batch_shape + (2**n,)``, batch shapes broadcasting);
:func:`combine` is the convenience over them that checks frames, names the
sources in errors and wraps the result in a :class:`~evidence.Mass`.

Routes, chosen per call and invisible in the result (up to round-off):

- binary frames (``n = 2``, the application's hot path) use closed forms on
  the four columns, no transform at all;
- masses with few focal sets use the sparse route (pairwise intersections of
  focal lists, exact: sums of products only);
- everything else uses the fast Möbius transform in the commonality
  (conjunctive) or implicability (disjunctive) domain, ``O(n·2^n)``.

Normalised rules divide by the sum of the non-empty masses, never by
``1 - K``, so that near-total conflict stays exact.

References
----------
.. [1] A. P. Dempster, "Upper and lower probabilities induced by a
   multivalued mapping", Ann. Math. Statist. 38, 1967.
.. [2] P. Smets, "The combination of evidence in the transferable belief
   model", IEEE Trans. PAMI 12(5), 1990 (conjunctive rule, m(∅) kept).
.. [3] R. R. Yager, "On the Dempster–Shafer framework and new combination
   rules", Information Sciences 41, 1987.
.. [4] D. Dubois, H. Prade, "Representation and combination of uncertainty
   with belief functions and possibility measures", Comput. Intell. 4, 1988.
.. [5] A. Martin, C. Osswald, "A new generalization of the proportional
   conflict redistribution rule stable in terms of decision", in
   *Advances and Applications of DSmT*, vol. 2, 2006 (PCR6).
.. [6] T. Denœux, "Conjunctive and disjunctive combination of belief
   functions induced by nondistinct bodies of evidence", Artificial
   Intelligence 172, 2008 (cautious rule, decombination).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping, Sequence
from types import MappingProxyType
from typing import Any

import numpy as np

from evidence import _fmt, _jit
from evidence._mass import Mass, _check_total, _common_frame, _snap, normalize_values
from evidence._sparse import SparseMass, combine_sparse, conflict_sparse, nonempty_sum_sparse
from evidence.exceptions import DogmaticSourceError, InvalidMassError

__all__ = ["combine", "conflict", "weight_of_conflict", "decombine", "RULES"]

#: Largest number of focal-set tuples (per batch position) the enumerating
#: rules (PCR6, Dubois–Prade) will visit before refusing.
TUPLE_LIMIT = 2**22


# ---------------------------------------------------------------------------
# array-level rules
# ---------------------------------------------------------------------------
def _n_of(arrays: Sequence[np.ndarray]) -> int:
    size = arrays[0].shape[-1]
    return size.bit_length() - 1


#: Binary frame, columns [m(∅), m({a}), m({b}), m(Ω)]. ``m @ _BIN_Q`` gives the
#: commonalities [q({a}), q({b}), q(Ω), Σm] in one BLAS call per source (faster
#: than four strided column operations), and ``q @ _BIN_M`` maps the product
#: back to [m(∅), m({a}), m({b}), m(Ω)]. Both matrices hold 0 and ±1 only, so
#: each entry is the same sum of the same terms as the closed form.
_BIN_Q = np.array([[0, 0, 0, 1], [1, 0, 0, 1], [0, 1, 0, 1], [1, 1, 1, 1]], dtype=np.float64)
_BIN_M = np.array([[-1, 1, 0, 0], [-1, 0, 1, 0], [1, -1, -1, 1], [1, 0, 0, 0]], dtype=np.float64)
_BIN_S = np.array([1.0, 1.0, -1.0])  # Σ_{A≠∅} m(A) = q({a}) + q({b}) - q(Ω)


def _binary_q(arrays: Sequence[np.ndarray], with_total: bool = False) -> np.ndarray:
    """``(..., 3)`` (or ``(..., 4)`` with the total) commonalities of the conjunctive combination."""
    cols = _BIN_Q if with_total else _BIN_Q[:, :3]
    q = arrays[0] @ cols
    for v in arrays[1:]:
        qv = v @ cols
        if qv.shape == q.shape:
            q *= qv
        else:
            q = q * qv
    return q


def _conjunctive_dense(arrays: Sequence[np.ndarray], n: int) -> tuple[np.ndarray, np.ndarray]:
    """Dense conjunctive combination; returns (m, q) with round-off snapped."""
    q = _fmt.zeta_sup(arrays[0])
    for v in arrays[1:]:
        qv = _fmt.zeta_sup(v)
        if qv.shape == q.shape:
            q *= qv
        else:
            q = q * qv
    m = _fmt.mobius_sup(q)
    return _snap(m, q, n, len(arrays)), q


def _use_sparse(arrays: Sequence[np.ndarray], n: int) -> bool:
    if len(arrays) < 2 or n < 3:
        return False
    sparse, dense = _fmt.sparse_cost(arrays, n)
    return sparse < dense


def _dense_from_focal(masks: np.ndarray, vals: np.ndarray, size: int) -> np.ndarray:
    out = np.zeros(vals.shape[:-1] + (size,))
    out[..., masks] = vals
    return out


#: Rows per block of the binary-frame kernel. Its temporaries (a few
#: ``BINARY_BLOCK x 4`` arrays, allocated once) stay in cache and below the
#: allocator's mmap threshold, which on a busy machine is worth far more than
#: the few numpy calls per block.
BINARY_BLOCK = 16384


def _binary_blocked(arrays: Sequence[np.ndarray], normalized: bool) -> tuple[np.ndarray, bool] | None:
    """Conjunctive (or Dempster) combination on a binary frame, block by block.

    Uses the compiled kernels of :mod:`evidence._jit` where they apply, else
    numpy in cache-sized blocks. Returns the combined values (Dempster rows
    with a zero non-empty mass are NaN) and whether there are any such rows,
    or None where neither applies: unequal (broadcasting) shapes, or too few
    rows to be worth blocking.
    """
    compiled = _jit.binary_combine(arrays, normalized)
    if compiled is not None:
        return compiled[0], compiled[1] > 0   # total conflict: NaN rows, as below
    shape = arrays[0].shape
    rows = math.prod(shape[:-1])
    block = BINARY_BLOCK
    if rows < 2 * block or any(a.shape != shape for a in arrays[1:]):
        return None
    flat = [a.reshape(rows, 4) for a in arrays]
    cols = 3 if normalized else 4
    qmat = np.ascontiguousarray(_BIN_Q[:, :cols])
    mmat = np.ascontiguousarray(_BIN_M[:cols])
    q = np.empty((block, cols))
    t = np.empty((block, cols))
    out = np.empty((rows, 4))
    s = np.empty(rows) if normalized else None
    with np.errstate(invalid="ignore", divide="ignore"):
        for start in range(0, rows, block):
            stop = min(start + block, rows)
            qq, tt = q[: stop - start], t[: stop - start]
            np.matmul(flat[0][start:stop], qmat, out=qq)
            for v in flat[1:]:
                np.matmul(v[start:stop], qmat, out=tt)
                qq *= tt
            o = out[start:stop]
            np.matmul(qq, mmat, out=o)
            if normalized:
                ss = s[start:stop]
                np.matmul(qq, _BIN_S, out=ss)
                o /= ss[:, None]
    total = False
    if normalized:
        out[:, 0] = 0.0
        zero = s <= 0
        total = bool(zero.any())
        if total:
            out[zero] = np.nan
    else:
        np.maximum(out[:, 0], 0.0, out=out[:, 0])
    return out.reshape(shape), total


def _conjunctive(arrays: Sequence[np.ndarray]) -> np.ndarray:
    n = _n_of(arrays)
    if n == 2:
        out = _binary_q(arrays, with_total=True) @ _BIN_M
        np.maximum(out[..., 0], 0.0, out=out[..., 0])
        return out
    if _use_sparse(arrays, n):
        masks, vals = _fmt.sparse_conjunctive(list(arrays))
        return _dense_from_focal(masks, vals, 1 << n)
    return _conjunctive_dense(arrays, n)[0]


def conjunctive_values(arrays: Sequence[np.ndarray]) -> np.ndarray:
    """Smets's unnormalised conjunctive rule: ``q = Π q_j``; ``m(∅)`` is the conflict K."""
    if len(arrays) == 1:
        return np.array(arrays[0], dtype=np.float64)
    blocked = _binary_blocked(arrays, normalized=False) if _n_of(arrays) == 2 else None
    return _conjunctive(arrays) if blocked is None else blocked[0]


def _dempster(arrays: Sequence[np.ndarray], on_total_conflict: str,
              sources: Sequence[str]) -> np.ndarray:
    n = _n_of(arrays)
    if n == 2 and len(arrays) > 1:
        q = _binary_q(arrays)
        s = q @ _BIN_S
        zero = _check_total(s, on_total_conflict, "combine(rule='dempster')", sources)
        out = q @ _BIN_M[:3]
        out[..., 0] = 0.0
        if zero.any():
            with np.errstate(invalid="ignore", divide="ignore"):
                out /= s[..., None]
            out[zero] = np.nan
        else:
            out /= s[..., None]
        return out
    return normalize_values(_conjunctive(arrays) if len(arrays) > 1 else np.array(arrays[0]),
                            on_total_conflict, "combine(rule='dempster')", sources)


def dempster_values(arrays: Sequence[np.ndarray], *, on_total_conflict: str = "raise",
                    sources: Sequence[str] = ()) -> np.ndarray:
    """Dempster's rule: the conjunctive combination normalised by its non-empty mass."""
    what = "combine(rule='dempster')"
    if on_total_conflict not in ("raise", "nan"):
        _check_total(np.ones(()), on_total_conflict, what)      # raises, naming the option
    blocked = len(arrays) > 1 and _n_of(arrays) == 2
    done = _binary_blocked(arrays, normalized=True) if blocked else None
    if done is None:
        return _dempster(arrays, on_total_conflict, sources)
    out, total = done
    if total and on_total_conflict == "raise":
        bad = np.isnan(out[..., -1])       # the rows in total conflict, for the message
        _check_total(np.where(bad, 0.0, 1.0), "raise", what, sources)
    return out


def disjunctive_values(arrays: Sequence[np.ndarray]) -> np.ndarray:
    """Disjunctive rule: ``b = Π b_j`` (implicabilities); mass goes to unions."""
    n = _n_of(arrays)
    if len(arrays) == 1:
        return np.array(arrays[0], dtype=np.float64)
    if _use_sparse(arrays, n):
        masks, vals = _fmt.sparse_disjunctive(list(arrays))
        return _dense_from_focal(masks, vals, 1 << n)
    b = _fmt.zeta_sub(arrays[0])
    for v in arrays[1:]:
        b = b * _fmt.zeta_sub(v)
    m = _fmt.mobius_sub(b)
    return _snap(m, b, n, len(arrays))


def yager_values(arrays: Sequence[np.ndarray]) -> np.ndarray:
    """Yager's rule: the conjunctive combination with the conflict moved to Ω.

    For more than two sources this is the ``k``-ary rule (the conflict of the
    joint conjunctive combination goes to Ω once), not a pairwise fold.
    """
    m = conjunctive_values(arrays)
    m[..., -1] += m[..., 0]
    m[..., 0] = 0.0
    return m


def average_values(arrays: Sequence[np.ndarray], *, weights: Any = None) -> np.ndarray:
    """The (weighted) arithmetic mean of the masses."""
    k = len(arrays)
    if weights is None:
        w = np.full(k, 1.0 / k)
    else:
        w = np.asarray(weights, dtype=np.float64)
        if w.shape != (k,) or not np.all(np.isfinite(w)) or np.any(w < 0) or w.sum() <= 0:
            raise ValueError(
                f"The 'weights' parameter of combine(rule='average') must be {k} non-negative "
                f"finite numbers with a positive sum (one per mass). Got {weights!r}.")
        w = w / w.sum()
    out = arrays[0] * w[0]
    for v, wj in zip(arrays[1:], w[1:]):
        out = out + v * wj
    return out


def _focal_lists(arrays: Sequence[np.ndarray]) -> list[tuple[np.ndarray, np.ndarray]]:
    return [(masks, v[..., masks]) for v in arrays for masks in [_fmt.focal_columns(v)]]


def _tuple_count(lists: Sequence[tuple[np.ndarray, np.ndarray]], rule: str) -> int:
    count = math.prod(len(masks) for masks, _ in lists)
    if count > TUPLE_LIMIT:
        raise ValueError(
            f"combine(rule={rule!r}) enumerates every tuple of focal sets: here "
            f"{' x '.join(str(len(m)) for m, _ in lists)} = {count} tuples, over the limit of "
            f"{TUPLE_LIMIT} (evidence._rules.TUPLE_LIMIT). Combine fewer sources at once, or use "
            "a rule that works in the transform domain.")
    return count


#: Largest number of per-row intermediate values (rows x tuples) the
#: enumerating rules hold at once; bigger batches are processed in row chunks.
CHUNK_VALUES = 2**21


def _in_row_chunks(fn: Callable[[list[np.ndarray]], np.ndarray], arrays: Sequence[np.ndarray],
                   per_row: int) -> np.ndarray:
    """``fn`` over row chunks of the broadcast batch, so that memory stays bounded.

    ``per_row`` is the number of intermediate values ``fn`` needs per batch
    position; chunks hold at most :data:`CHUNK_VALUES` of them.
    """
    size = arrays[0].shape[-1]
    shape = np.broadcast_shapes(*(a.shape[:-1] for a in arrays))
    rows = math.prod(shape)
    chunk = max(1, CHUNK_VALUES // max(per_row, 1))
    if rows <= chunk:
        return fn(list(arrays))
    flat = [np.broadcast_to(a, shape + (size,)).reshape(rows, size) for a in arrays]
    out = np.empty((rows, size))
    for start in range(0, rows, chunk):
        stop = min(start + chunk, rows)
        out[start:stop] = fn([f[start:stop] for f in flat])
    return out.reshape(shape + (size,))


def dubois_prade_values(arrays: Sequence[np.ndarray]) -> np.ndarray:
    """Dubois–Prade rule: each tuple of focal sets gives its product to their
    intersection if it is non-empty, else to their union.

    For ``k`` sources this is the ``k``-ary rule of Dubois & Prade (1988),
    which is not a pairwise fold. The state is the set of distinct
    (intersection, union) pairs, at most ``3**n``, so the cost is bounded by
    ``3**n · F`` per source rather than by the number of tuples.
    """
    n = _n_of(arrays)
    focal = max(_fmt.focal_columns(a).size for a in arrays)
    per_row = 3**n * focal             # (intersection, union) states x focal sets
    return _in_row_chunks(lambda chunk: _dubois_prade(chunk, n), arrays, per_row)


def _dubois_prade(arrays: Sequence[np.ndarray], n: int) -> np.ndarray:
    size = 1 << n
    full = size - 1
    inter = np.array([full], dtype=np.int64)
    union = np.array([0], dtype=np.int64)
    shape = np.broadcast_shapes(*(a.shape[:-1] for a in arrays))
    vals = np.ones(shape + (1,))
    for masks, fv in _focal_lists(arrays):
        new_i = (inter[:, None] & masks[None, :]).ravel()
        new_u = (union[:, None] | masks[None, :]).ravel()
        prods = vals[..., :, None] * fv[..., None, :]
        prods = prods.reshape(prods.shape[:-2] + (-1,))
        key = new_i * size + new_u
        uniq, inverse = np.unique(key, return_inverse=True)
        vals = _fmt.scatter_add(inverse.astype(np.int64), prods, uniq.size)
        inter, union = uniq // size, uniq % size
    target = np.where(inter != 0, inter, union)
    return _fmt.scatter_add(target, vals, size)


def pcr6_values(arrays: Sequence[np.ndarray]) -> np.ndarray:
    """PCR6 (Martin & Osswald): the conjunctive rule with each conflicting
    product ``Π_j m_j(X_j)`` (``∩ X_j = ∅``) given back to the ``X_j`` in
    proportion to ``m_j(X_j)``.

    Two sources give PCR5. Inputs must be normalised (``m(∅) = 0``).
    """
    n = _n_of(arrays)
    size = 1 << n
    for j, v in enumerate(arrays):
        if np.any(v[..., 0] > 0):
            raise InvalidMassError(
                f"combine(rule='pcr6') needs normalised masses (m(∅) = 0); mass {j} has "
                f"m(∅) = {float(np.max(v[..., 0]))!r}. Normalise it first (Mass.normalize()).")
    count = _tuple_count(_focal_lists(arrays), "pcr6")
    return _in_row_chunks(lambda chunk: _pcr6(chunk, size), arrays, count * (len(arrays) + 3))


def _pcr6(arrays: Sequence[np.ndarray], size: int) -> np.ndarray:
    lists = _focal_lists(arrays)
    grids = np.meshgrid(*(np.arange(len(m)) for m, _ in lists), indexing="ij")
    idx = np.stack([g.ravel() for g in grids], axis=1)                        # (T, k)
    k = len(lists)
    masks = np.stack([lists[j][0][idx[:, j]] for j in range(k)], axis=1)     # (T, k)
    vals = [lists[j][1][..., idx[:, j]] for j in range(k)]                  # each (..., T)
    inter = np.bitwise_and.reduce(masks, axis=1)
    prod = vals[0]
    for v in vals[1:]:
        prod = prod * v
    ok = inter != 0
    targets = [inter[ok]]
    cols = [prod[..., ok]]
    bad = ~ok
    if np.any(bad):
        pb = prod[..., bad]
        denom = sum(v[..., bad] for v in vals)
        with np.errstate(invalid="ignore", divide="ignore"):
            share = np.where(denom > 0, pb / denom, 0.0)
        for j in range(k):
            targets.append(masks[bad, j])
            cols.append(share * vals[j][..., bad])
    shape = np.broadcast_shapes(*(c.shape[:-1] for c in cols))
    cols = [np.broadcast_to(c, shape + c.shape[-1:]) for c in cols]
    return _fmt.scatter_add(np.concatenate(targets), np.concatenate(cols, axis=-1), size)


def _check_nondogmatic(arrays: Sequence[np.ndarray], what: str, names: Sequence[str]) -> None:
    for j, v in enumerate(arrays):
        dog = v[..., -1] <= 0
        if np.any(dog):
            pos = [tuple(int(i) for i in p) for p in np.argwhere(dog)] if dog.ndim else [()]
            shown = ", ".join(str(p) for p in pos[:10])
            raise DogmaticSourceError(
                f"{what}: {names[j] if j < len(names) else f'mass {j}'} is dogmatic (m(Ω) = 0) at "
                f"batch position(s) {shown}{' ...' if len(pos) > 10 else ''}; its conjunctive "
                "weights are undefined (some q(A) = 0). Discount it slightly first, e.g. "
                "m.discount(0.999).")


def log_weights(v: np.ndarray) -> np.ndarray:
    """``ln w(A)`` of every ``A ≠ Ω`` (Denœux 2008, eq. 10); entry Ω is 0.

    ``ln w(A) = -Σ_{B ⊇ A} (-1)^{|B|-|A|} ln q(B)``, i.e. minus the Möbius
    (superset) inverse of ``ln q``. Needs ``q > 0`` (a non-dogmatic mass).
    """
    with np.errstate(divide="ignore"):
        lq = np.log(_fmt.zeta_sup(v))
    lw = -_fmt.mobius_sup(lq)
    lw[..., -1] = 0.0
    return lw


def from_log_weights(lw: np.ndarray, n: int) -> np.ndarray:
    """The mass with conjunctive log-weights ``lw`` (entry Ω ignored): ``m = ∩_A A^{w(A)}``."""
    v = -np.array(lw, dtype=np.float64)
    v[..., -1] = 0.0
    v[..., -1] = -v.sum(axis=-1)          # ln q(Ω) = Σ_{A≠Ω} ln w(A)
    q = np.exp(_fmt.zeta_sup(v))
    m = _fmt.mobius_sup(q)
    return _snap(m, q, n, 4)


def cautious_values(arrays: Sequence[np.ndarray], *, sources: Sequence[str] = ()) -> np.ndarray:
    """Denœux's cautious conjunctive rule: ``w = min_j w_j`` on the conjunctive weights.

    Idempotent, commutative and associative; unnormalised (``m(∅)`` may be >
    0; normalise the result for the normalised cautious rule). Every mass must
    be non-dogmatic (``m(Ω) > 0``).
    """
    n = _n_of(arrays)
    _check_nondogmatic(arrays, "combine(rule='cautious')", sources)
    lw = log_weights(arrays[0])
    for v in arrays[1:]:
        lw = np.minimum(lw, log_weights(v))
    return from_log_weights(lw, n)


#: name -> array function ``f(arrays, **options) -> array``. Options:
#: ``on_total_conflict`` and ``sources`` (dempster), ``sources`` (cautious),
#: ``weights`` (average).
RULES: Mapping[str, Callable[..., np.ndarray]] = MappingProxyType({
    "dempster": dempster_values,
    "conjunctive": conjunctive_values,
    "disjunctive": disjunctive_values,
    "yager": yager_values,
    "dubois_prade": dubois_prade_values,
    "pcr6": pcr6_values,
    "cautious": cautious_values,
    "average": average_values,
})
if tuple(RULES) != _fmt.RULE_NAMES:   # pragma: no cover - a guard for whoever adds a rule
    raise ImportError(f"evidence._fmt.RULE_NAMES {_fmt.RULE_NAMES} must list evidence._rules.RULES {tuple(RULES)}.")


# ---------------------------------------------------------------------------
# the Mass-level API
# ---------------------------------------------------------------------------
def _items(masses: Any, more: tuple[Any, ...], owner: str) -> list[Any]:
    if isinstance(masses, (Mass, SparseMass)):
        items = [masses, *more]
    else:
        try:
            items = [*masses, *more]
        except TypeError:
            raise TypeError(
                f"The 'masses' parameter of {owner} must be a Mass, a SparseMass or a sequence of them. "
                f"Got {type(masses).__name__}.") from None
    if not items:
        raise ValueError(f"{owner} needs at least one mass. Got an empty sequence.")
    return items


def _is_sparse(items: Sequence[Any]) -> bool:
    """Whether any item is a SparseMass: then the sparse route takes them all (dense ones converted)."""
    return any(isinstance(m, SparseMass) for m in items)


def _collect(masses: Any, more: tuple[Any, ...], owner: str) -> list[Mass]:
    items = _items(masses, more, owner)
    _common_frame(items, owner)
    return items


def _broadcast_batch(items: Sequence[Mass], owner: str) -> tuple[int, ...]:
    shapes = [m._values.shape[:-1] for m in items]
    first = shapes[0]
    try:
        shape = first if all(sh == first for sh in shapes) else np.broadcast_shapes(*shapes)
    except ValueError:
        raise ValueError(
            f"{owner}: the batch shapes must broadcast. Got "
            f"{[m.batch_shape for m in items]}.") from None
    _fmt.check_dense(len(items[0].frame), shape, owner)
    return shape


def combine(masses: Mass | Sequence[Mass], *more: Mass, rule: str = "dempster",
            on_total_conflict: str = "raise", names: Sequence[str] | None = None,
            weights: Any = None) -> Mass:
    """Combine any number of masses on one frame.

    Parameters
    ----------
    masses : Mass or sequence of Mass (or SparseMass)
        The masses (further masses may follow positionally:
        ``combine(m1, m2, m3)`` is ``combine([m1, m2, m3])``). Batch shapes
        broadcast; the result has the broadcast batch shape. If any of them
        is an :class:`~evidence.SparseMass`, the dense ones are converted
        (``SparseMass.from_dense``) and the result is a ``SparseMass``;
        sparse masses take the rules ``"dempster"``, ``"conjunctive"``,
        ``"disjunctive"``, ``"yager"`` and ``"average"``.
    rule : str, default "dempster"
        One of :data:`RULES`:

        ``"dempster"``
            Conjunctive, then normalised by the sum of the non-empty masses.
        ``"conjunctive"``
            Smets's unnormalised rule; keeps ``m(∅) = K``.
        ``"disjunctive"``
            Products go to unions (for when one source is reliable, not all).
        ``"yager"``
            Conjunctive, conflict moved to Ω.
        ``"dubois_prade"``
            Conflicting products go to the union of their focal sets.
        ``"pcr6"``
            Conflicting products redistributed proportionally (Martin–Osswald).
        ``"cautious"``
            Denœux's idempotent rule for non-distinct evidence (unnormalised;
            needs non-dogmatic masses).
        ``"average"``
            The (weighted) arithmetic mean.
    on_total_conflict : {"raise", "nan"}
        For ``"dempster"``: raise :class:`~evidence.TotalConflictError` naming
        the batch positions where ``K = 1``, or return NaN rows there.
    names : sequence of str, optional
        Names of the masses, used in error messages (default ``masses[i]``).
    weights : array_like, optional
        One non-negative weight per mass, for ``"average"`` only.

    Returns
    -------
    Mass
        On the common frame, batch shape broadcast over the inputs.

    Raises
    ------
    FrameMismatchError
        If the masses are not all on the same frame (the message names both).
    TotalConflictError
        Total conflict under ``"dempster"`` (unless ``on_total_conflict="nan"``).
    DogmaticSourceError
        A dogmatic mass under ``"cautious"``.

    Notes
    -----
    ``"dempster"``, ``"conjunctive"``, ``"disjunctive"`` and ``"cautious"``
    are commutative and associative; the vacuous mass is neutral for
    ``"dempster"``, ``"conjunctive"``, ``"yager"``, ``"dubois_prade"`` and
    ``"pcr6"``, and for ``"cautious"`` on separable masses only (all
    ``w(A) <= 1``, Denœux 2008); ``"yager"``, ``"dubois_prade"``, ``"pcr6"`` and
    ``"average"`` are commutative but not associative, so for more than two
    masses they apply their ``k``-ary definition to all masses at once.

    Examples
    --------
    Zadeh's example [Zadeh 1986]: two doctors, nearly sure of different
    diagnoses, agree only on a 1 % chance of a tumour; Dempster's rule makes
    the tumour certain.

    >>> import evidence as ev
    >>> f = ev.Frame(["meningitis", "concussion", "tumour"])
    >>> d1 = ev.Mass.from_dict(f, {"meningitis": 0.99, "tumour": 0.01})
    >>> d2 = ev.Mass.from_dict(f, {"concussion": 0.99, "tumour": 0.01})
    >>> ev.combine([d1, d2])
    m({tumour}=1)
    >>> float(ev.conflict([d1, d2]))
    0.9999
    >>> ev.combine([d1, d2], rule="yager")
    m({tumour}=0.0001, Ω=0.9999)
    """
    items = _items(masses, more, "combine")
    if not isinstance(rule, str) or rule not in RULES:
        raise ValueError(
            f"The 'rule' parameter of combine must be one of {sorted(RULES)}. Got {rule!r} instead.")
    if weights is not None and rule != "average":
        raise ValueError(f"The 'weights' parameter of combine is for rule='average' only. Got rule={rule!r}.")
    if on_total_conflict not in ("raise", "nan"):
        raise ValueError(
            "The 'on_total_conflict' parameter of combine must be 'raise' or 'nan'. "
            f"Got {on_total_conflict!r} instead.")
    src = _names(items, names, "combine")
    if _is_sparse(items):
        return combine_sparse(items, rule, on_total_conflict=on_total_conflict, sources=src, weights=weights)
    _common_frame(items, "combine")
    _broadcast_batch(items, "combine")
    arrays = [m.values for m in items]
    fn = RULES[rule]
    if rule == "dempster":
        out = fn(arrays, on_total_conflict=on_total_conflict, sources=src)
    elif rule == "cautious":
        out = fn(arrays, sources=src)
    elif rule == "average":
        out = fn(arrays, weights=weights)
    else:
        out = fn(arrays)
    if not out.flags.owndata or not out.flags.writeable:
        out = np.array(out)
    return Mass._wrap(items[0].frame, out)


class _DefaultNames(Sequence[str]):
    """``("masses[0]", "masses[1]", ...)``, built only when an error message needs it."""

    def __init__(self, count: int) -> None:
        self._count = count

    def __len__(self) -> int:
        return self._count

    def __getitem__(self, i):  # type: ignore[override]
        if isinstance(i, slice):
            return [self[j] for j in range(*i.indices(self._count))]
        if not -self._count <= i < self._count:
            raise IndexError(i)
        return f"masses[{i % self._count}]"


def _names(items: Sequence[Mass], names: Sequence[str] | None, owner: str) -> Sequence[str]:
    if names is None:
        return _DefaultNames(len(items))
    names = tuple(str(x) for x in names)
    if len(names) != len(items):
        raise ValueError(
            f"The 'names' parameter of {owner} must name each of the {len(items)} masses. "
            f"Got {len(names)} names.")
    return names


def _nonempty_sum(items: Sequence[Mass]) -> np.ndarray:
    arrays = [m.values for m in items]
    n = len(items[0].frame)
    if n == 2 and len(arrays) > 1:
        s = _jit.binary_nonempty(arrays)
        return _binary_q(arrays) @ _BIN_S if s is None else s
    return conjunctive_values(arrays)[..., 1:].sum(axis=-1)


def conflict(masses: Mass | Sequence[Mass], *more: Mass) -> np.ndarray:
    """The conflict ``K = m∩(∅)`` of the conjunctive combination, ``batch_shape``.

    ``K = Σ_{∩ X_j = ∅} Π_j m_j(X_j)``, computed as one minus the non-empty
    mass of the conjunctive combination (accurate near ``K = 1``). In [0, 1].

    Examples
    --------
    >>> import evidence as ev
    >>> f = ev.Frame(["a", "b"])
    >>> float(ev.conflict(ev.Mass.bayesian(f, [0.5, 0.5]), ev.Mass.bayesian(f, [0.5, 0.5])))
    0.5
    """
    items = _items(masses, more, "conflict")
    if _is_sparse(items):
        return conflict_sparse(items, "conflict")
    _common_frame(items, "conflict")
    _broadcast_batch(items, "conflict")
    return np.clip(1.0 - _nonempty_sum(items), 0.0, 1.0)


def weight_of_conflict(masses: Mass | Sequence[Mass], *more: Mass) -> np.ndarray:
    """Shafer's weight of conflict ``-log(1 - K)``, ``batch_shape``; ``inf`` at ``K = 1``.

    Computed as ``-log`` of the non-empty conjunctive mass, so it stays finite
    and exact where ``1 - K`` underflows in ``1 - K`` form (e.g. ``K = 1 - 1e-18``).
    (pyds calls this quantity "conflict"; here K and its weight have two names.)

    References
    ----------
    .. [1] G. Shafer, *A Mathematical Theory of Evidence*, 1976, p. 65.

    Examples
    --------
    >>> import evidence as ev
    >>> f = ev.Frame(["a", "b"])
    >>> float(ev.weight_of_conflict(ev.Mass.categorical(f, "a"), ev.Mass.categorical(f, "b")))
    inf
    """
    items = _items(masses, more, "weight_of_conflict")
    if _is_sparse(items):
        s = np.clip(nonempty_sum_sparse(items, "weight_of_conflict"), 0.0, 1.0)
    else:
        _common_frame(items, "weight_of_conflict")
        _broadcast_batch(items, "weight_of_conflict")
        s = np.clip(_nonempty_sum(items), 0.0, 1.0)
    with np.errstate(divide="ignore"):
        return -np.log(s)


def decombine(combined: Mass, removed: Mass, *, rule: str = "conjunctive") -> Mass:
    """Remove the evidence of ``removed`` from ``combined`` (Smets's decombination).

    Under the conjunctive rule, ``q = q_combined / q_removed``; under
    Dempster's rule the same division on the non-empty subsets, renormalised.
    The result is the mass ``m`` with ``combine([m, removed]) == combined``.

    Parameters
    ----------
    combined, removed : Mass
        On the same frame; batch shapes broadcast.
    rule : {"conjunctive", "dempster"}
        The rule ``combined`` was made with.

    Raises
    ------
    DogmaticSourceError
        If ``removed`` is dogmatic (``m(Ω) = 0``, so some ``q(A) = 0``): its
        evidence cannot be divided out.
    InvalidMassError
        If the quotient is not a mass (``removed`` was not a factor of
        ``combined``); Denœux calls such quotients generalised mass functions.

    References
    ----------
    .. [1] P. Smets, "The canonical decomposition of a weighted belief", IJCAI 1995.
    .. [2] T. Denœux, Artificial Intelligence 172, 2008, §3.

    Examples
    --------
    >>> import evidence as ev
    >>> f = ev.Frame(["a", "b", "c"])
    >>> m1 = ev.Mass.from_dict(f, {"a": 0.3, ("a", "b"): 0.3, f: 0.4})
    >>> m2 = ev.Mass.from_dict(f, {"b": 0.5, f: 0.5})
    >>> ev.decombine(ev.combine([m1, m2], rule="conjunctive"), m2)
    m({a}=0.3, {a, b}=0.3, Ω=0.4)
    """
    if _is_sparse([combined, removed]):
        raise TypeError("decombine works on dense masses (it divides commonalities of every subset); got an "
                        "evidence.SparseMass. Convert with .to_dense() where the frame is small enough.")
    items = _collect([combined, removed], (), "decombine")
    if rule not in ("conjunctive", "dempster"):
        raise ValueError(
            "The 'rule' parameter of decombine must be 'conjunctive' or 'dempster' (the other "
            f"rules have no inverse). Got {rule!r} instead.")
    _broadcast_batch(items, "decombine")
    n = len(combined.frame)
    _check_nondogmatic([removed.values], "decombine", ["the removed mass"])
    q12 = _fmt.zeta_sup(combined.values)
    q2 = _fmt.zeta_sup(removed.values)
    q = q12 / q2
    if rule == "dempster":
        q[..., 0] = 0.0
    m = _fmt.mobius_sup(q)
    scale = np.maximum(np.abs(q), 1.0)
    noise = 64.0 * np.finfo(np.float64).eps * (n + 2) * scale
    body = m[..., 1:] if rule == "dempster" else m    # m(∅) is discarded under Dempster
    if np.any(body < -noise[..., -body.shape[-1]:] - 1e-9):
        worst = float(body.min())
        raise InvalidMassError(
            f"decombine: the quotient has a negative mass ({worst:.3g}), so 'removed' was not "
            "combined into 'combined' under this rule; the result would be a generalised mass "
            "function, not a mass.")
    m[np.abs(m) <= noise] = 0.0
    m = np.maximum(m, 0.0)
    if rule == "dempster":
        m = normalize_values(m, "raise", "decombine")
    else:
        m[..., 0] = np.maximum(1.0 - m[..., 1:].sum(axis=-1), 0.0)
    return Mass._wrap(combined.frame, m)
