"""Fast Möbius and zeta transforms over the last axis, dense and sparse.

Dense arrays hold one value per subset of an ``n``-hypothesis frame on their
last axis, subset ``A`` at index ``A`` read as a bitmask (bit ``i`` <->
hypothesis ``i``). Every transform here is the classic fast Möbius transform
(Kennes 1992): ``n`` passes, each adding (or subtracting) one half of the array
into the other along one bit, so ``O(n·2^n)`` per batch position and fully
vectorised over the leading (batch) axes.

=========================  ===========================================  =============================
function                   formula                                      takes a mass to
=========================  ===========================================  =============================
:func:`zeta_sub`           ``f(A) = Σ_{B ⊆ A} x(B)``                    implicability ``b`` (bel + m(∅))
:func:`mobius_sub`         inverse of :func:`zeta_sub`                  ``b`` -> ``m``
:func:`zeta_sup`           ``f(A) = Σ_{B ⊇ A} x(B)``                    commonality ``q``
:func:`mobius_sup`         inverse of :func:`zeta_sup`                  ``q`` -> ``m``
=========================  ===========================================  =============================

The sparse helpers work on *focal lists* (integer masks and a value array with
one column per mask) and never allocate ``2**n`` values; they are what makes
combining masses with few focal sets cheap.

This module is private: it knows nothing of frames or of :class:`~evidence.Mass`.

References
----------
.. [1] R. Kennes, "Computational aspects of the Möbius transformation of
   graphs", IEEE Trans. SMC 22(2), 1992, pp. 201–223.
.. [2] P. Smets, "The application of the matrix calculus to belief
   functions", Int. J. Approx. Reasoning 31, 2002, pp. 1–30.
"""

from __future__ import annotations

import math
from functools import lru_cache

import numpy as np

from evidence.exceptions import DenseLimitError

__all__ = [
    "DENSE_LIMIT",
    "check_dense",
    "zeta_sub",
    "mobius_sub",
    "zeta_sup",
    "mobius_sup",
    "popcount",
    "focal_columns",
    "sparse_conjunctive",
    "sparse_disjunctive",
    "scatter_add",
]

#: Largest number of float64 values one dense array may hold (``2**27``,
#: 1 GiB). A mass on ``n`` hypotheses with batch shape ``s`` needs
#: ``prod(s) * 2**n`` values; beyond this, :class:`~evidence.DenseLimitError`
#: is raised before anything is allocated. Change it with
#: ``evidence._fmt.DENSE_LIMIT = ...`` if you know your memory.
DENSE_LIMIT = 2**27

#: The names of the dense combination rules, in the order of ``evidence._rules.RULES`` (a
#: leaf copy, so that the sparse module can name them without importing the dense one).
RULE_NAMES = ("dempster", "conjunctive", "disjunctive", "yager", "dubois_prade", "pcr6", "cautious",
              "average")


def check_dense(n: int, batch_shape: tuple[int, ...], what: str) -> None:
    """Raise :class:`DenseLimitError` if ``batch_shape + (2**n,)`` is too large.

    ``what`` names the operation for the message (e.g. ``"Mass.vacuous"``).
    """
    batch = math.prod(batch_shape)
    if n > 62 or batch * (1 << n) > DENSE_LIMIT:
        need = batch * (2.0 ** n)
        raise DenseLimitError(
            f"{what}: a dense mass on {n} hypotheses with batch shape {tuple(batch_shape)} needs "
            f"{batch} x 2**{n} = {need:.3g} float64 values ({need * 8 / 2**30:.3g} GiB), over the "
            f"dense limit of {DENSE_LIMIT} values (evidence._fmt.DENSE_LIMIT). Use a smaller frame "
            "or batch, or raise the limit if the memory is there.")


def _passes(x: np.ndarray, op: str) -> np.ndarray:
    """Apply the n butterfly passes of a zeta/Möbius transform to a private copy.

    Pass ``i`` views the last axis as ``(2**(n-1-i), 2, 2**i)`` (the middle
    axis is bit ``i``) and adds or subtracts one half into the other in place.
    """
    out = np.array(x, dtype=np.float64)
    size = out.shape[-1]
    n = size.bit_length() - 1
    if size != 1 << n:
        raise ValueError(f"last axis must have length 2**n, got {size}")
    lead = out.shape[:-1]
    into, src = (1, 0) if op[:3] == "sub" else (0, 1)
    fn = np.add if op[3] == "+" else np.subtract
    for i in range(n):
        v = out.reshape(lead + (size >> (i + 1), 2, 1 << i))
        dst = v[..., into, :]
        fn(dst, v[..., src, :], out=dst)
    return out


def zeta_sub(x: np.ndarray) -> np.ndarray:
    """``f(A) = Σ_{B ⊆ A} x(B)`` over the last axis (``x``: ``(..., 2**n)``)."""
    return _passes(x, "sub+")


def mobius_sub(f: np.ndarray) -> np.ndarray:
    """Inverse of :func:`zeta_sub`: ``x(A) = Σ_{B ⊆ A} (-1)^{|A∖B|} f(B)``."""
    return _passes(f, "sub-")


def zeta_sup(x: np.ndarray) -> np.ndarray:
    """``f(A) = Σ_{B ⊇ A} x(B)`` over the last axis (``x``: ``(..., 2**n)``)."""
    return _passes(x, "sup+")


def mobius_sup(f: np.ndarray) -> np.ndarray:
    """Inverse of :func:`zeta_sup`: ``x(A) = Σ_{B ⊇ A} (-1)^{|B∖A|} f(B)``."""
    return _passes(f, "sup-")


@lru_cache(maxsize=64)
def _popcount(n: int) -> np.ndarray:
    idx = np.arange(1 << n, dtype=np.int64)
    out = np.zeros(1 << n, dtype=np.int64)
    for i in range(n):
        out += (idx >> i) & 1
    out.flags.writeable = False
    return out


def popcount(n: int) -> np.ndarray:
    """Cardinality ``|A|`` of every subset ``A`` of an ``n``-frame, shape ``(2**n,)`` (read-only)."""
    return _popcount(n)


def focal_columns(values: np.ndarray) -> np.ndarray:
    """Masks (sorted int64) of the subsets that are non-zero anywhere in the batch."""
    flat = values.reshape(-1, values.shape[-1])
    return np.flatnonzero(np.any(flat != 0, axis=0)).astype(np.int64)


def scatter_add(targets: np.ndarray, cols: np.ndarray, size: int) -> np.ndarray:
    """Dense ``(..., size)`` array with ``out[..., t] = Σ_{j: targets[j]=t} cols[..., j]``.

    Sorting the targets and summing runs with :func:`numpy.add.reduceat`
    keeps this ``O(batch · len(targets))`` without a Python loop.
    """
    lead = cols.shape[:-1]
    out = np.zeros(lead + (size,), dtype=np.float64)
    if targets.size == 0:
        return out
    order = np.argsort(targets, kind="stable")
    t = targets[order]
    starts = np.flatnonzero(np.concatenate(([True], t[1:] != t[:-1])))
    out[..., t[starts]] = np.add.reduceat(cols[..., order], starts, axis=-1)
    return out


def _sparse_pairwise(values_list: list[np.ndarray], combine_masks) -> tuple[np.ndarray, np.ndarray]:
    """Fold focal lists pairwise: returns (masks, values) with values ``(..., F)``."""
    first = values_list[0]
    masks = focal_columns(first)
    vals = first[..., masks]
    for v in values_list[1:]:
        m2 = focal_columns(v)
        targets = combine_masks(masks[:, None], m2[None, :]).ravel()
        prods = (vals[..., :, None] * v[..., None, m2])
        prods = prods.reshape(prods.shape[:-2] + (-1,))
        uniq, inverse = np.unique(targets, return_inverse=True)
        vals = scatter_add(inverse.astype(np.int64), prods, uniq.size)
        masks = uniq.astype(np.int64)
    return masks, vals


def sparse_conjunctive(values_list: list[np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
    """Unnormalised conjunctive combination on focal lists (exact: no subtraction).

    Parameters
    ----------
    values_list : list of ndarray, each ``(..., 2**n)``, broadcastable batch shapes

    Returns
    -------
    masks : ndarray of int64, ``(F,)``
        The focal sets of the result (some may carry zero mass at some
        batch positions).
    values : ndarray, ``(..., F)``
        Their masses, the batch broadcast over the inputs.
    """
    return _sparse_pairwise(values_list, np.bitwise_and)


def sparse_disjunctive(values_list: list[np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
    """Disjunctive combination on focal lists (unions instead of intersections)."""
    return _sparse_pairwise(values_list, np.bitwise_or)


def sparse_cost(values_list: list[np.ndarray], n: int) -> tuple[float, float]:
    """Rough operation counts (sparse, dense) per batch position for a conjunctive fold.

    The dense route costs one transform per input and one inverse (``n·2^(n-1)``
    additions each) plus the products; the sparse route costs the pairwise
    products of the focal lists, bounded by ``2**n`` focal sets at each step.
    """
    size = 1 << n
    dense = (len(values_list) + 1) * n * size / 2 + len(values_list) * size
    sparse = 0.0
    current = 0
    for v in values_list:
        # unbatched: count the non-zeros directly; batched: focal anywhere in the batch
        c = int(np.count_nonzero(v if v.ndim == 1 else (v.reshape(-1, size) != 0).any(axis=0)))
        if current:
            sparse += 4.0 * current * c   # product, sort, reduce: a few ops per pair
            current = min(current * c, size)
            if sparse >= dense:           # already too dense: stop counting
                break
        else:
            current = c
    return sparse, dense
