"""Sparse batched masses for large frames: focal sets as uint64 bitmasks.

A dense :class:`~evidence.Mass` stores one value per subset, ``2**n`` per
batch position, which stops at about 27 hypotheses (the dense limit). Users
of evidence theory routinely reason over dozens of classes with a handful of
focal sets each; :class:`SparseMass` stores exactly those: per batch
position ``F`` *slots*, each a focal set (a uint64 bitmask, bit ``i`` <->
``frame[i]``, so frames of up to 64 hypotheses) and its mass.

Shapes, said once: ``focal.shape == values.shape == batch_shape + (F,)``.
The mass function of a batch position is ``m(A) = Σ {values[j] : focal[j] = A}``:
slots of value 0 are padding (they carry any focal set, 0 by convention),
and two slots with the same focal set add up — *duplicates are summed*, so
every operation that is linear in the mass (belief, plausibility, the
pignistic transform, discounting, the combination rules) works on the slots
as they are, and :meth:`SparseMass.compact` gives the canonical form (each
focal set once, ascending by bitmask, zeros dropped, the fewest slots).

The rules (:func:`combine_sparse`): the conjunctive rule (Dempster's,
Smets's unnormalised, Yager's) intersects every focal set of one mass with
every one of the next and merges equal results; the disjunctive rule takes
unions. Per batch row and step that is ``F1 x F2`` pairs, merged by a hash
table in a compiled kernel (:mod:`evidence._sparse_jit`) or, without numba,
by a sort per row in numpy (the same sums in another order). Nothing is
pruned: the result is exact up to round-off, however many focal sets it has.

References
----------
.. [1] G. Shafer, *A Mathematical Theory of Evidence*, Princeton, 1976.
.. [2] P. Smets, R. Kennes, "The transferable belief model", Artificial
   Intelligence 66, 1994.
.. [3] R. R. Yager, "On the Dempster–Shafer framework and new combination
   rules", Information Sciences 41, 1987.
"""

from __future__ import annotations

import math
import numbers
import weakref
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from evidence import _fmt, _sparse_jit
from evidence._frame import Frame, SubsetLike
from evidence._mass import (_TO_SPARSE, Mass, _Batched, _batch_shape_arg, _check_rows, _check_total, _first_bad, _float_copy,
                            _mapping_items, _per_total, _reliability, _singleton_probs, _unit_interval)
from evidence.exceptions import FrameMismatchError, InvalidFrameError, InvalidMassError

__all__ = ["SparseMass", "SPARSE_LIMIT", "SPARSE_RULES", "combine_sparse", "conflict_sparse",
           "nonempty_sum_sparse"]

#: The largest frame a sparse mass can be on: one bit of a uint64 per hypothesis.
SPARSE_LIMIT = 64

#: The rules :func:`evidence.combine` runs on sparse masses.
SPARSE_RULES = ("average", "conjunctive", "dempster", "disjunctive", "yager")

#: Largest number of pair products (rows x pairs) the numpy fold holds at once.
CHUNK_PAIRS = 2**22

_U1 = np.uint64(1)
_EPS = np.finfo(np.float64).eps


# ---------------------------------------------------------------------------
# helpers: frames, bit counts, checks
# ---------------------------------------------------------------------------
def _frame_label(frame: Frame) -> str:
    """``Frame([...])`` in full for small frames, elided for large ones."""
    if len(frame) <= 8:
        return repr(frame)
    names = frame.hypotheses
    return f"Frame([{names[0]!r}, {names[1]!r}, ..., {names[-1]!r}]) ({len(frame)} hypotheses)"


def _check_frame(frame: Any, owner: str) -> Frame:
    if not isinstance(frame, Frame):
        raise TypeError(f"The 'frame' parameter of {owner} must be an evidence.Frame. "
                        f"Got {type(frame).__name__} {frame!r} instead.")
    if len(frame) > SPARSE_LIMIT:
        raise InvalidFrameError(
            f"The 'frame' parameter of {owner} must have at most {SPARSE_LIMIT} hypotheses (each is one bit "
            f"of a uint64 focal set). Got a frame of {len(frame)} hypotheses: {_frame_label(frame)}.")
    return frame


def _full(frame: Frame) -> np.uint64:
    return np.uint64(frame.full)


def popcount(x: np.ndarray) -> np.ndarray:
    """``|A|`` of every uint64 bitmask in ``x`` (int64, same shape)."""
    if hasattr(np, "bitwise_count"):
        return np.bitwise_count(x).astype(np.int64)
    x = x.astype(np.uint64)  # pragma: no cover - numpy < 2.0: the SWAR count
    x = x - ((x >> np.uint64(1)) & np.uint64(0x5555555555555555))
    x = (x & np.uint64(0x3333333333333333)) + ((x >> np.uint64(2)) & np.uint64(0x3333333333333333))
    x = (x + (x >> np.uint64(4))) & np.uint64(0x0F0F0F0F0F0F0F0F)
    return ((x * np.uint64(0x0101010101010101)) >> np.uint64(56)).astype(np.int64)


def _fmt_subset(frame: Frame, a: Any) -> str:
    try:
        return frame.format(int(a))
    except InvalidFrameError:
        return f"bitmask {int(a)}"


def _focal_array(focal: Any, frame: Frame, owner: str, param: str = "focal") -> np.ndarray:
    """``focal`` as a fresh uint64 array of bitmasks of ``frame``, or an InvalidMassError naming what is wrong."""
    what = (f"The {param!r} parameter of {owner} must hold focal sets as unsigned 64-bit integer bitmasks "
            f"(uint64, bit i <-> frame[i])")
    if isinstance(focal, np.ndarray) and focal.dtype != object:
        kind = focal.dtype.kind
        if kind == "b" or kind not in "ui":
            hint = (" (floats hold integers exactly only up to 2**53: build the bitmasks as integers, "
                    "e.g. with np.uint64)" if kind == "f" else "")
            raise InvalidMassError(f"{what}. Got an array of dtype {focal.dtype}{hint}.")
        if kind == "i" and focal.size and focal.min() < 0:
            pos = _first_bad(focal < 0)
            raise InvalidMassError(f"{what}; a bitmask is never negative. Got {int(focal[pos])} at index {pos}.")
        arr = focal.astype(np.uint64, copy=True)
    else:
        try:
            obj = np.array(focal, dtype=object)
        except (TypeError, ValueError) as exc:
            raise InvalidMassError(f"{what}. Got {type(focal).__name__}: {exc}") from None
        flat = obj.ravel()
        for i, x in enumerate(flat):
            if isinstance(x, (bool, np.bool_)) or not isinstance(x, numbers.Integral):
                pos = np.unravel_index(i, obj.shape) if obj.shape else ()
                raise InvalidMassError(f"{what}. Got {x!r} ({type(x).__name__}) at index "
                                       f"{tuple(int(p) for p in pos)}.")
            if not 0 <= int(x) < 2**64:
                pos = np.unravel_index(i, obj.shape) if obj.shape else ()
                raise InvalidMassError(f"{what}; a bitmask lies in [0, 2**64). Got {int(x)} at index "
                                       f"{tuple(int(p) for p in pos)}.")
        arr = np.array([int(x) for x in flat], dtype=np.uint64).reshape(obj.shape)
    n = len(frame)
    if n < 64 and arr.size:
        big = arr > _full(frame)
        if big.any():
            pos = _first_bad(big)
            bad = int(arr[pos])
            raise InvalidMassError(
                f"The {param!r} parameter of {owner} holds the bitmask {bad} at index {pos}, which sets bit "
                f"{bad.bit_length() - 1}; {_frame_label(frame)} has {n} hypotheses (bits 0..{n - 1}, bitmasks "
                f"at most {frame.full}).")
    return arr


def _shapes(focal: np.ndarray, values: np.ndarray, owner: str, fparam: str = "focal",
            vparam: str = "values") -> np.ndarray:
    """Check the shapes; return ``focal`` broadcast to ``values.shape`` (a view when it broadcasts)."""
    if values.ndim == 0:
        raise InvalidMassError(
            f"The {vparam!r} parameter of {owner} must have shape batch_shape + (F,): F focal slots on the last "
            f"axis. Got a scalar.")
    if values.shape[-1] == 0:
        raise InvalidMassError(
            f"The {vparam!r} parameter of {owner} needs at least one focal slot (F >= 1) on its last axis. Got "
            f"shape {values.shape}.")
    if focal.shape != values.shape:
        try:
            ok = focal.ndim >= 1 and np.broadcast_shapes(focal.shape, values.shape) == values.shape
        except ValueError:
            ok = False
        if not ok:
            raise InvalidMassError(
                f"The {fparam!r} and {vparam!r} parameters of {owner} must have the same shape batch_shape + (F,) "
                f"(one focal set per mass; {fparam!r} may also broadcast to the shape of {vparam!r}). Got "
                f"{fparam!r} of shape {focal.shape} and {vparam!r} of shape {values.shape}.")
        focal = np.broadcast_to(focal, values.shape)
    return focal


def _validate_values(values: np.ndarray, focal: np.ndarray, frame: Frame, owner: str,
                     param: str = "values") -> np.ndarray:
    """The checks of :func:`evidence._mass.validate_values`, on slots: finite, >= 0, rows summing to 1."""
    return _check_rows(values, lambda v: v.sum(axis=-1), lambda pos: f"focal set {_fmt_subset(frame, focal[pos])}",
                       owner, param, axis_note="the focal slots; ")


# ---------------------------------------------------------------------------
# merging duplicates, row by row (numpy)
# ---------------------------------------------------------------------------
def _merge_rows(keys: np.ndarray, *vals: np.ndarray) -> tuple[np.ndarray, list[np.ndarray]]:
    """Sum the entries of equal key in every row of ``(rows, P)`` arrays.

    Returns ``(keys, [vals...])`` of shape ``(rows, G)``: each row's distinct
    keys ascending, then padding ``(0, 0.0)``; keys whose values are all 0
    are dropped, and ``G >= 1`` is the most any row keeps. Several value
    arrays are merged on the same keys (aligned, as :meth:`SparseMass.allclose`
    needs).
    """
    rows, width = keys.shape
    if rows == 0:
        return np.zeros((0, 1), np.uint64), [np.zeros((0, 1)) for _ in vals]
    order = np.argsort(keys, axis=1, kind="stable")
    ks = np.take_along_axis(keys, order, axis=1)
    new = np.ones(ks.shape, dtype=bool)
    np.not_equal(ks[:, 1:], ks[:, :-1], out=new[:, 1:])
    gid = np.cumsum(new, axis=1) - 1
    groups = int(gid[:, -1].max()) + 1
    flat = (np.arange(rows)[:, None] * groups + gid).ravel()
    out_k = np.zeros(rows * groups, np.uint64)
    out_k[flat[new.ravel()]] = ks[new]
    out_v = [np.bincount(flat, weights=np.take_along_axis(v, order, axis=1).ravel(),
                         minlength=rows * groups).reshape(rows, groups) for v in vals]
    out_k = out_k.reshape(rows, groups)
    keep = out_v[0] != 0
    for v in out_v[1:]:
        keep |= v != 0
    if keep.all():
        return out_k, out_v
    width = max(1, int(keep.sum(axis=1).max()))
    order = np.argsort(~keep, axis=1, kind="stable")[:, :width]
    kept = np.take_along_axis(keep, order, axis=1)
    out_k = np.where(kept, np.take_along_axis(out_k, order, axis=1), np.uint64(0))
    out_v = [np.where(kept, np.take_along_axis(v, order, axis=1), 0.0) for v in out_v]
    return out_k, out_v


def _squeeze(keys: np.ndarray, vals: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Move each row's non-zero slots to the front and drop the columns that are padding everywhere."""
    nz = vals != 0
    if nz.all() or keys.shape[0] == 0:
        return keys, vals
    width = max(1, int(nz.sum(axis=1).max()))
    order = np.argsort(~nz, axis=1, kind="stable")[:, :width]
    kept = np.take_along_axis(nz, order, axis=1)
    return (np.where(kept, np.take_along_axis(keys, order, axis=1), np.uint64(0)),
            np.where(kept, np.take_along_axis(vals, order, axis=1), 0.0))


# ---------------------------------------------------------------------------
# the object
# ---------------------------------------------------------------------------
class SparseMass(_Batched):
    """A batch of mass functions on one frame, stored as focal sets and their masses.

    Shapes, said once: ``focal.shape == values.shape == batch_shape + (F,)``,
    ``F`` *slots* per batch position. ``focal`` holds uint64 bitmasks (bit
    ``i`` <-> ``frame[i]``; frames of up to :data:`SPARSE_LIMIT` = 64
    hypotheses), ``values`` their masses. The mass function of a batch
    position is ``m(A) = Σ {values[j] : focal[j] = A}``: a slot of value 0 is
    padding (its focal set is irrelevant, 0 by convention), and *duplicate
    focal sets are summed*. Slot order carries no meaning; :meth:`compact`
    gives the canonical form. Belief, plausibility and commonality of a
    subset have shape ``batch_shape``, the pignistic transform
    ``batch_shape + (n,)``, exactly as on :class:`~evidence.Mass`.

    A sparse mass is immutable: ``focal`` and ``values`` are read-only and
    every operation returns a new mass.

    Parameters
    ----------
    frame : Frame
        At most 64 hypotheses.
    focal : array_like of unsigned integers, ``batch_shape + (F,)``
        Bitmasks of subsets of ``frame``; integer arrays and Python ints are
        converted exactly (floats are refused: they lose bits above 2**53). May
        also broadcast to the shape of ``values`` (e.g. ``(F,)``: the same
        focal sets at every batch position).
    values : array_like, ``batch_shape + (F,)``
        Non-negative, finite, each row summing to 1 within :data:`SUM_TOL`
        (``1e-6``); ``m(∅) > 0`` is allowed (an unnormalised mass). Negative
        values down to ``-NEG_TOL`` are rounding noise and become 0.
    validate : bool, default True
        Copy and check both arrays. ``validate=False`` is the fast path for
        producers that guarantee validity: ``focal`` must then already be a
        uint64 array (no conversion, no copy) and nothing but the frame and the
        shapes is checked.

    Raises
    ------
    InvalidFrameError
        A frame of more than 64 hypotheses (the message says how many).
    InvalidMassError
        A focal array of another dtype (float, bool, ...), a negative bitmask
        or one with a bit outside the frame, mismatched shapes, no slot, or
        values that are NaN/inf, negative or do not sum to 1; the message names
        the parameter, the position and the focal set.
    TypeError
        ``frame`` is not a :class:`Frame`.

    See Also
    --------
    evidence.Mass : the dense mass (every subset), for frames of up to ~20 hypotheses.
    evidence.combine, evidence.conflict : take sparse masses and return sparse masses / K.

    Examples
    --------
    >>> import numpy as np, evidence as ev
    >>> f = ev.Frame(["a", "b", "c"])
    >>> m = ev.SparseMass(f, np.array([1, 6, 7], np.uint64), [0.5, 0.3, 0.2])
    >>> m
    SparseMass({a}=0.5, {b, c}=0.3, Ω=0.2)
    >>> float(m.belief(("a", "b"))), float(m.plausibility("b"))
    (0.5, 0.5)
    >>> ev.SparseMass.from_dict(f, {"a": 0.5, ("b", "c"): 0.3, f: 0.2}).to_dense()
    m({a}=0.5, {b, c}=0.3, Ω=0.2)
    """

    __slots__ = ("_frame", "_focal", "_values", "__weakref__")
    _KIND = "SparseMass"
    _LAST = "slot"
    __array_ufunc__ = None  # keep numpy from treating a SparseMass as an array operand

    def __init__(self, frame: Frame, focal: Any, values: Any, *, validate: bool = True) -> None:
        frame = _check_frame(frame, "SparseMass")
        if validate:
            f = _focal_array(focal, frame, "SparseMass")
            v = _float_copy(values, "values", "SparseMass")
            f = _shapes(f, v, "SparseMass")
            v = _validate_values(v, f, frame, "SparseMass")
        else:
            f = np.asarray(focal)
            if f.dtype != np.uint64:
                raise InvalidMassError(
                    "The 'focal' parameter of SparseMass(..., validate=False) must already be a uint64 array (the "
                    f"fast path converts nothing). Got dtype {f.dtype}; pass validate=True to convert it.")
            v = np.asarray(values, dtype=np.float64)
            f = _shapes(f, v, "SparseMass")
        self._init(frame, f, v)

    def _init(self, frame: Frame, focal: np.ndarray, values: np.ndarray) -> None:
        focal = focal.view()
        values = values.view()
        focal.flags.writeable = False
        values.flags.writeable = False
        object.__setattr__(self, "_frame", frame)
        object.__setattr__(self, "_focal", focal)
        object.__setattr__(self, "_values", values)

    @classmethod
    def _wrap(cls, frame: Frame, focal: np.ndarray, values: np.ndarray) -> SparseMass:
        """Internal: adopt fresh uint64 / float64 arrays of equal shape without copying or checking."""
        self = object.__new__(cls)
        self._init(frame, focal, values)
        return self

    def __reduce__(self) -> tuple[Any, ...]:
        return (_rebuild, (self._frame, np.array(self._focal), np.array(self._values)))

    # -- basic properties ------------------------------------------------------
    @property
    def focal(self) -> np.ndarray:
        """The focal sets, uint64 bitmasks, ``batch_shape + (F,)``, read-only."""
        return self._focal

    @property
    def values(self) -> np.ndarray:
        """The masses of the slots, ``batch_shape + (F,)``, read-only."""
        return self._values

    @property
    def slots(self) -> int:
        """``F``, the number of slots per batch position."""
        return self._values.shape[-1]

    def __getitem__(self, index: Any) -> SparseMass:
        """Index the batch axes only; the slot axis is always kept."""
        values, focal = self._index_batch(index, self._values, self._focal)
        return SparseMass._wrap(self._frame, focal, values)

    def _rows(self) -> tuple[np.ndarray, np.ndarray]:
        """``(focal, values)`` as ``(rows, F)`` arrays (views where possible)."""
        F = self.slots
        return self._focal.reshape(-1, F), self._values.reshape(-1, F)

    # -- display -----------------------------------------------------------------
    def _order(self, masks: Sequence[int]) -> list[int]:
        return sorted(masks, key=lambda a: (int(a).bit_count(), int(a)))

    def __repr__(self) -> str:
        f = self._frame
        if self.ndim == 0:
            d = self._merged_dict()
            masks = self._order(list(d))
            parts = [f"{f.format(a)}={d[a]:.4g}" for a in masks[:12]]
            if len(masks) > 12:
                parts.append(f"... {len(masks) - 12} more")
            return "SparseMass(" + ", ".join(parts) + ")"
        return (f"SparseMass(batch_shape={self.batch_shape}, frame={_frame_label(f)}, slots={self.slots})")

    def _merged_dict(self) -> dict[int, float]:
        out: dict[int, float] = {}
        for a, v in zip(self._focal.ravel().tolist(), self._values.ravel().tolist()):
            if v != 0:
                out[a] = out.get(a, 0.0) + v
        return {a: v for a, v in out.items() if v != 0}

    # -- constructors ------------------------------------------------------------
    @classmethod
    def from_dict(cls, frame: Frame, masses: Mapping[SubsetLike, Any]) -> SparseMass:
        """A sparse mass from ``{subset: value}``, as :meth:`Mass.from_dict <evidence.Mass.from_dict>`.

        Keys: a hypothesis name, any iterable of names (``()`` is ∅), an
        integer bitmask, or the frame (Ω). Values: numbers, or arrays
        broadcasting to a common batch shape. One slot per key.

        Raises
        ------
        InvalidFrameError
            A key names a hypothesis not in the frame, or the frame has more than 64 hypotheses.
        InvalidMassError
            Two keys denote the same subset, or the values are not a mass.

        Examples
        --------
        >>> import evidence as ev
        >>> f = ev.Frame([f"class_{i}" for i in range(40)])
        >>> m = ev.SparseMass.from_dict(f, {"class_3": 0.6, ("class_3", "class_7"): 0.3, f: 0.1})
        >>> float(m.plausibility("class_7")), m.slots
        (0.4, 3)
        """
        frame = _check_frame(frame, "SparseMass.from_dict")
        subsets, arrays, batch = _mapping_items(frame, masses, "SparseMass.from_dict")
        values = np.stack([np.broadcast_to(x, batch) for x in arrays], axis=-1)
        focal = np.broadcast_to(np.array(subsets, dtype=np.uint64), values.shape)
        values = _validate_values(values, focal, frame, "SparseMass.from_dict", "masses")
        return cls._wrap(frame, focal, values)

    @classmethod
    def vacuous(cls, frame: Frame, batch_shape: int | tuple[int, ...] = ()) -> SparseMass:
        """Total ignorance, ``m(Ω) = 1`` (one slot), the neutral element of the conjunctive rules."""
        return cls.categorical(frame, _check_frame(frame, "SparseMass.vacuous").full, batch_shape)

    @classmethod
    def categorical(cls, frame: Frame, subset: SubsetLike,
                    batch_shape: int | tuple[int, ...] = ()) -> SparseMass:
        """All mass on one subset, ``m(subset) = 1`` (one slot)."""
        frame = _check_frame(frame, "SparseMass.categorical")
        shape = _batch_shape_arg(batch_shape, "SparseMass.categorical")
        a = frame.mask(subset)
        return cls._wrap(frame, np.full(shape + (1,), a, dtype=np.uint64), np.ones(shape + (1,)))

    @classmethod
    def simple(cls, frame: Frame, subset: SubsetLike, support: Any) -> SparseMass:
        """A simple support function ``m(subset) = support``, ``m(Ω) = 1 - support`` (two slots)."""
        frame = _check_frame(frame, "SparseMass.simple")
        s = _unit_interval(support, "support", "SparseMass.simple")
        a = frame.mask(subset)
        focal = np.broadcast_to(np.array([a, frame.full], dtype=np.uint64), s.shape + (2,))
        return cls._wrap(frame, focal, np.stack([s, 1.0 - s], axis=-1))

    @classmethod
    def bayesian(cls, frame: Frame, probs: Any, *, validate: bool = True) -> SparseMass:
        """Probabilities on the singletons, ``probs`` of shape ``batch_shape + (n,)`` in frame order (n slots)."""
        frame = _check_frame(frame, "SparseMass.bayesian")
        p = _singleton_probs(probs, frame, "SparseMass.bayesian", _frame_label(frame))
        n = len(frame)
        focal = np.broadcast_to(_U1 << np.arange(n, dtype=np.uint64), p.shape)
        if validate:
            p = _validate_values(p, focal, frame, "SparseMass.bayesian", "probs")
        return cls._wrap(frame, focal, p)

    @classmethod
    def from_dense(cls, mass: Mass) -> SparseMass:
        """The sparse form of a dense :class:`~evidence.Mass`: its non-zero entries, in as few slots as its
        busiest batch position needs."""
        if not isinstance(mass, Mass):
            raise TypeError(f"SparseMass.from_dense takes an evidence.Mass. Got {type(mass).__name__}.")
        frame = _check_frame(mass.frame, "SparseMass.from_dense")
        size = frame.size
        vals = mass.values.reshape(-1, size)
        nz = vals != 0
        width = max(1, int(nz.sum(axis=1).max())) if vals.shape[0] else 1
        order = np.argsort(~nz, axis=1, kind="stable")[:, :width]
        kept = np.take_along_axis(nz, order, axis=1)
        focal = np.where(kept, order, 0).astype(np.uint64)
        values = np.where(kept, np.take_along_axis(vals, order, axis=1), 0.0)
        shape = mass.batch_shape + (width,)
        return cls._wrap(frame, focal.reshape(shape), values.reshape(shape))

    @staticmethod
    def stack(masses: Sequence[SparseMass | Mass], axis: int = 0) -> SparseMass:
        """Stack masses on one frame along a new batch axis (like :func:`numpy.stack`); slots padded to the widest.

        Dense masses among them are converted with :meth:`from_dense`.
        """
        items = _as_sparse(list(masses), "SparseMass.stack")
        frame = items[0].frame
        nd = items[0].ndim
        if not -nd - 1 <= axis <= nd:
            raise ValueError(f"The 'axis' parameter of SparseMass.stack must be in [{-nd - 1}, {nd}]. Got {axis}.")
        width = max(m.slots for m in items)
        ax = axis if axis >= 0 else axis - 1   # count from before the slot axis
        padded = [m._padded(width) for m in items]
        return SparseMass._wrap(frame, np.stack([p[0] for p in padded], axis=ax),
                                np.stack([p[1] for p in padded], axis=ax))

    def _padded(self, width: int) -> tuple[np.ndarray, np.ndarray]:
        """``(focal, values)`` with ``width >= F`` slots (zero padding at the end)."""
        extra = width - self.slots
        if extra == 0:
            return self._focal, self._values
        pad = [(0, 0)] * self.ndim + [(0, extra)]
        return np.pad(self._focal, pad), np.pad(self._values, pad)

    def broadcast_to(self, batch_shape: tuple[int, ...]) -> SparseMass:
        """This mass repeated to ``batch_shape`` (read-only broadcast views)."""
        shape = _batch_shape_arg(batch_shape, "SparseMass.broadcast_to") + (self.slots,)
        try:
            return SparseMass._wrap(self._frame, np.broadcast_to(self._focal, shape),
                                    np.broadcast_to(self._values, shape))
        except ValueError:
            raise ValueError(f"SparseMass.broadcast_to: batch_shape {self.batch_shape} does not broadcast to "
                             f"{shape[:-1]}.") from None

    # -- conversions ---------------------------------------------------------------
    def to_dense(self) -> Mass:
        """The dense :class:`~evidence.Mass` (``batch_shape + (2**n,)``); duplicates summed.

        Raises :class:`~evidence.DenseLimitError` where ``2**n`` values per
        batch position do not fit (frames beyond about 20 hypotheses). A NaN
        row (total conflict with ``on_total_conflict="nan"``) becomes an
        all-NaN dense row.
        """
        frame = self._frame
        _fmt.check_dense(len(frame), self.batch_shape, "SparseMass.to_dense")
        size = frame.size
        focal, vals = self._rows()
        rows = vals.shape[0]
        idx = (np.arange(rows, dtype=np.int64)[:, None] * size + focal.astype(np.int64)).ravel()
        nan = np.isnan(vals).any(axis=1)
        w = np.where(np.isnan(vals), 0.0, vals).ravel()
        out = np.bincount(idx, weights=w, minlength=rows * size).reshape(rows, size)
        if nan.any():
            out[nan] = np.nan
        return Mass._wrap(frame, out.reshape(self.batch_shape + (size,)))

    def to_dict(self) -> dict[frozenset[str], float]:
        """The focal sets and their masses, ``{frozenset of names: mass}`` (unbatched only; duplicates summed).

        Examples
        --------
        >>> import numpy as np, evidence as ev
        >>> f = ev.Frame(["a", "b"])
        >>> ev.SparseMass(f, np.array([1, 3, 1], np.uint64), [0.25, 0.5, 0.25]).to_dict() == {
        ...     frozenset({"a"}): 0.5, frozenset({"a", "b"}): 0.5}
        True
        """
        self._require_single("to_dict")
        d = self._merged_dict()
        return {self._frame.subset(a): float(d[a]) for a in self._order(list(d))}

    def compact(self) -> SparseMass:
        """The canonical form: each focal set once per row, ascending by bitmask, zero slots dropped, the
        fewest slots."""
        focal, vals = self._rows()
        k, (v,) = _merge_rows(np.ascontiguousarray(focal), np.ascontiguousarray(vals))
        shape = self.batch_shape + (k.shape[1],)
        return SparseMass._wrap(self._frame, k.reshape(shape), v.reshape(shape))

    def focal_sets(self) -> list[frozenset[str]]:
        """The subsets with non-zero mass at some batch position, by size then frame order."""
        masks = np.unique(self._focal[self._values != 0]).tolist()
        return [self._frame.subset(a) for a in self._order(masks)]

    # -- set functions -------------------------------------------------------------
    def mass(self, subset: SubsetLike) -> np.ndarray:
        """``m(A)`` of one subset, ``batch_shape`` (the dense equivalent is ``m.values[..., frame.mask(A)]``)."""
        a = self._frame.mask(subset)
        if self.ndim:
            done = _sparse_jit.mass_of(*self._rows(), a)    # one pass instead of three (large batches)
            if done is not None:
                return done.reshape(self.batch_shape)
        return np.where(self._focal == np.uint64(a), self._values, 0.0).sum(axis=-1)

    def _dense_function(self, kind: str) -> np.ndarray:
        dense = self.to_dense()
        return getattr(dense, kind)()

    def belief(self, subset: SubsetLike = None) -> np.ndarray:
        """Belief ``bel(A) = Σ_{∅ ≠ B ⊆ A} m(B)``, ``batch_shape``.

        Without a subset: the belief of every subset, ``batch_shape + (2**n,)``,
        through :meth:`to_dense` (so only where the dense form fits).
        """
        if subset is None:
            return self._dense_function("belief")
        out_of = np.uint64(self._frame.full ^ self._frame.mask(subset))
        inside = ((self._focal & out_of) == 0) & (self._focal != 0)
        return np.where(inside, self._values, 0.0).sum(axis=-1)

    def plausibility(self, subset: SubsetLike = None) -> np.ndarray:
        """Plausibility ``pl(A) = Σ_{B ∩ A ≠ ∅} m(B)``, ``batch_shape`` (every subset: as :meth:`belief`)."""
        if subset is None:
            return self._dense_function("plausibility")
        a = np.uint64(self._frame.mask(subset))
        return np.where((self._focal & a) != 0, self._values, 0.0).sum(axis=-1)

    def commonality(self, subset: SubsetLike = None) -> np.ndarray:
        """Commonality ``q(A) = Σ_{B ⊇ A} m(B)``, ``batch_shape`` (every subset: as :meth:`belief`)."""
        if subset is None:
            return self._dense_function("commonality")
        a = np.uint64(self._frame.mask(subset))
        return np.where((self._focal & a) == a, self._values, 0.0).sum(axis=-1)

    # -- probability transforms ----------------------------------------------------
    def _bit_sums(self, w: np.ndarray) -> np.ndarray:
        """``out[..., i] = Σ_j w[..., j] · [frame[i] ∈ focal[..., j]]``, ``batch_shape + (n,)``."""
        n = len(self._frame)
        out = np.empty(w.shape[:-1] + (n,))
        focal = self._focal
        for i in range(n):
            member = ((focal >> np.uint64(i)) & _U1) != 0
            out[..., i] = np.where(member, w, 0.0).sum(axis=-1)
        return out

    def singleton_belief(self) -> np.ndarray:
        """``bel({ω}) = m({ω})`` of every hypothesis, ``batch_shape + (n,)`` (for :func:`evidence.decide`)."""
        single = popcount(self._focal) == 1
        return self._bit_sums(np.where(single, self._values, 0.0))

    def singleton_plausibility(self) -> np.ndarray:
        """``pl({ω}) = Σ_{A ∋ ω} m(A)`` of every hypothesis, ``batch_shape + (n,)``."""
        return self._bit_sums(self._values)

    def _pignistic_scores(self) -> np.ndarray:
        """``Σ_{A ∋ ω} m(A) / |A|`` (BetP without its factor ``1 / (1 - m(∅))``), ``batch_shape + (n,)``."""
        card = popcount(self._focal)
        w = np.where(card > 0, self._values / np.maximum(card, 1), 0.0)
        return self._bit_sums(w)

    def pignistic(self, *, on_total_conflict: str = "raise") -> np.ndarray:
        """Smets's pignistic probability ``BetP(ω) = Σ_{A ∋ ω} m(A) / (|A| (1 - m(∅)))``, ``batch_shape + (n,)``.

        As :meth:`Mass.pignistic <evidence.Mass.pignistic>`: undefined where
        ``m(∅) = 1`` (:class:`~evidence.TotalConflictError`, or NaN rows with
        ``on_total_conflict="nan"``).
        """
        return _per_total(self._pignistic_scores(), 1.0 - self.mass(()), on_total_conflict, "SparseMass.pignistic")

    def plausibility_transform(self, *, on_total_conflict: str = "raise") -> np.ndarray:
        """Cobb–Shenoy ``pl({ω}) / Σ_ω' pl({ω'})``, ``batch_shape + (n,)`` (undefined where ``m(∅) = 1``)."""
        pls = self.singleton_plausibility()
        s = pls.sum(axis=-1)
        zero = _check_total(s, on_total_conflict, "SparseMass.plausibility_transform")
        with np.errstate(invalid="ignore", divide="ignore"):
            out = pls / s[..., None]
        if np.any(zero):
            out[zero] = np.nan
        return out

    # -- one-mass operations ---------------------------------------------------------
    def discount(self, reliability: Any) -> SparseMass:
        """Shafer's discounting: ``m'(A) = r·m(A)`` for ``A ≠ Ω``, ``m'(Ω) = r·m(Ω) + (1 - r)``.

        ``reliability`` broadcasts against ``batch_shape``. The ``1 - r`` goes to
        each row's first Ω slot, or to one new slot where some row has none.

        Examples
        --------
        >>> import evidence as ev
        >>> ev.SparseMass.from_dict(ev.Frame(["a", "b"]), {"a": 0.8, "b": 0.2}).discount(0.5)
        SparseMass({a}=0.4, {b}=0.1, Ω=0.5)
        """
        r, shape = _reliability(reliability, self.batch_shape, "SparseMass.discount")
        full = _full(self._frame)
        focal = np.broadcast_to(self._focal, shape + (self.slots,))
        values = self._values * r[..., None]
        values = np.broadcast_to(values, shape + (self.slots,)).copy()
        is_full = focal == full
        rest = np.broadcast_to(1.0 - r, shape)
        if is_full.any(axis=-1).all():
            first = np.argmax(is_full, axis=-1)[..., None]
            np.put_along_axis(values, first, np.take_along_axis(values, first, axis=-1) + rest[..., None], axis=-1)
            return SparseMass._wrap(self._frame, focal if focal.shape == self._focal.shape else np.array(focal), values)
        focal = np.concatenate([focal, np.full(shape + (1,), full, dtype=np.uint64)], axis=-1)
        values = np.concatenate([values, rest[..., None]], axis=-1)
        return SparseMass._wrap(self._frame, focal, values)

    def condition(self, subset: SubsetLike, normalize: bool = True, *,
                  on_total_conflict: str = "raise") -> SparseMass:
        """Dempster conditioning on ``C``: every focal set moves to its intersection with ``C`` (then, by default,
        normalised; undefined where ``pl(C) = 0``). As :meth:`Mass.condition <evidence.Mass.condition>`."""
        c = np.uint64(self._frame.mask(subset))
        out = SparseMass._wrap(self._frame, self._focal & c, np.array(self._values)).compact()
        return out._normalized(on_total_conflict, "SparseMass.condition") if normalize else out

    def normalize(self, *, on_total_conflict: str = "raise") -> SparseMass:
        """Dempster normalisation: ``m(∅) -> 0``, the rest divided by their sum (undefined where ``m(∅) = 1``)."""
        return self._normalized(on_total_conflict, "SparseMass.normalize")

    def _normalized(self, on_total_conflict: str, what: str) -> SparseMass:
        done = _sparse_jit.normalize(*self._rows()) if self.ndim else None
        if done is not None:                    # one pass instead of three (large batches)
            values, s = done[0].reshape(self._values.shape), done[1].reshape(self.batch_shape)
            zero = _check_total(s, on_total_conflict, what)
        else:
            values = np.where(self._focal == 0, 0.0, self._values)
            s = values.sum(axis=-1)
            zero = _check_total(s, on_total_conflict, what)
            with np.errstate(invalid="ignore", divide="ignore"):
                values /= s[..., None]      # a fresh array: divided in place
        if np.any(zero):
            values[zero] = np.nan
        return SparseMass._wrap(self._frame, self._focal, values)

    # -- predicates and comparison ----------------------------------------------------
    def is_bayesian(self) -> np.ndarray:
        """Whether every focal set is a singleton (``batch_shape`` bool)."""
        return ~np.any((self._values > 0) & (popcount(self._focal) != 1), axis=-1)

    def is_dogmatic(self) -> np.ndarray:
        """Whether ``m(Ω) = 0`` (``batch_shape`` bool)."""
        return self.mass(self._frame.full) <= 0

    def allclose(self, other: SparseMass | Mass, *, rtol: float = 1e-9, atol: float = 1e-12) -> bool:
        """True if ``other`` (sparse or dense) is on the same frame and gives every subset a close mass
        (``|m(A) - m'(A)| <= atol + rtol·|m'(A)|``, as :func:`numpy.allclose`; batch shapes broadcast)."""
        if isinstance(other, Mass):
            if other.frame != self._frame:
                return False
            other = SparseMass.from_dense(other)
        if not isinstance(other, SparseMass):
            raise TypeError(f"SparseMass.allclose compares two masses. Got {type(other).__name__}.")
        if other._frame != self._frame:
            return False
        try:
            shape = np.broadcast_shapes(self.batch_shape, other.batch_shape)
        except ValueError:
            return False
        rows = math.prod(shape)
        fa = np.broadcast_to(self._focal, shape + (self.slots,)).reshape(rows, self.slots)
        va = np.broadcast_to(self._values, shape + (self.slots,)).reshape(rows, self.slots)
        fb = np.broadcast_to(other._focal, shape + (other.slots,)).reshape(rows, other.slots)
        vb = np.broadcast_to(other._values, shape + (other.slots,)).reshape(rows, other.slots)
        keys = np.concatenate([fa, fb], axis=1)
        _, (a, b) = _merge_rows(keys, np.concatenate([va, np.zeros_like(vb)], axis=1),
                                np.concatenate([np.zeros_like(va), vb], axis=1))
        return bool(np.allclose(a, b, rtol=rtol, atol=atol))


# Mass.to_sparse converts through this module without importing it (it is built on evidence._mass)
_TO_SPARSE[:] = [SparseMass.from_dense]


def _rebuild(frame: Frame, focal: np.ndarray, values: np.ndarray) -> SparseMass:
    return SparseMass._wrap(frame, focal, values)


# ---------------------------------------------------------------------------
# combination on focal lists
# ---------------------------------------------------------------------------
def _as_sparse(items: Sequence[Any], owner: str) -> list[SparseMass]:
    """Every item as a SparseMass on one frame (dense masses converted); errors name the item."""
    if not items:
        raise ValueError(f"{owner} needs at least one mass. Got an empty sequence.")
    out: list[SparseMass] = []
    for i, m in enumerate(items):
        if isinstance(m, SparseMass):
            out.append(m)
        elif isinstance(m, Mass):
            out.append(SparseMass.from_dense(m))
        else:
            raise TypeError(f"{owner}: item {i} must be an evidence.Mass or evidence.SparseMass. "
                            f"Got {type(m).__name__}.")
    frame = out[0].frame
    for i, m in enumerate(out[1:], start=1):
        if m.frame != frame:
            hint = (" (same hypotheses in another order: the bit order differs)"
                    if set(m.frame) == set(frame) else "")
            raise FrameMismatchError(f"{owner}: every mass must be on the same frame. Mass 0 is on "
                                     f"{_frame_label(frame)} but mass {i} is on {_frame_label(m.frame)}{hint}.")
    return out


def _batch(items: Sequence[SparseMass], owner: str) -> tuple[int, ...]:
    shapes = [m.batch_shape for m in items]
    try:
        return shapes[0] if all(s == shapes[0] for s in shapes) else tuple(np.broadcast_shapes(*shapes))
    except ValueError:
        raise ValueError(f"{owner}: the batch shapes must broadcast. Got {shapes}.") from None


def _row_lists(items: Sequence[SparseMass], shape: tuple[int, ...]) -> list[tuple[np.ndarray, np.ndarray]]:
    """Each mass's ``(focal, values)`` broadcast to ``shape`` as C-contiguous ``(rows, F)`` arrays."""
    rows = math.prod(shape)
    out = []
    for m in items:
        full = shape + (m.slots,)
        f = m.focal if m.focal.shape == full else np.broadcast_to(m.focal, full)
        v = m.values if m.values.shape == full else np.broadcast_to(m.values, full)
        out.append((np.ascontiguousarray(f.reshape(rows, m.slots)), np.ascontiguousarray(v.reshape(rows, m.slots))))
    return out


def _pairwise_numpy(k1: np.ndarray, v1: np.ndarray, k2: np.ndarray, v2: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """One step of the numpy fold: every slot of ``(k1, v1)`` meets every slot of ``(k2, v2)``, merged by row."""
    rows, f1 = k1.shape
    f2 = k2.shape[1]
    chunk = max(1, CHUNK_PAIRS // max(1, f1 * f2))
    if rows <= chunk:
        t = (k1[:, :, None] & k2[:, None, :]).reshape(rows, f1 * f2)
        p = (v1[:, :, None] * v2[:, None, :]).reshape(rows, f1 * f2)
        k, (v,) = _merge_rows(t, p)
        return k, v
    parts = [_pairwise_numpy(k1[i:i + chunk], v1[i:i + chunk], k2[i:i + chunk], v2[i:i + chunk])
             for i in range(0, rows, chunk)]
    width = max(p[0].shape[1] for p in parts)
    k = np.zeros((rows, width), np.uint64)
    v = np.zeros((rows, width))
    for i, (pk, pv) in zip(range(0, rows, chunk), parts):
        k[i:i + chunk, :pk.shape[1]] = pk
        v[i:i + chunk, :pv.shape[1]] = pv
    return k, v


class _Folded:
    """A fold's result per row: the focal sets not on the absorbing subset, their sum ``s`` and the absorbed mass ``e``.

    Held as CSR (the compiled route) or as padded ``(rows, G)`` arrays (numpy);
    :meth:`assemble` turns either into the padded arrays of a result.
    """

    __slots__ = ("csr", "keys", "vals", "s", "e", "rows")

    def __init__(self, rows: int, s: np.ndarray, e: np.ndarray, csr: tuple[np.ndarray, ...] | None = None,
                 keys: np.ndarray | None = None, vals: np.ndarray | None = None) -> None:
        self.rows, self.s, self.e, self.csr, self.keys, self.vals = rows, s, e, csr, keys, vals

    def assemble(self, extra: np.ndarray | None, target: int, div: np.ndarray | None) -> tuple[np.ndarray, np.ndarray]:
        """``(keys, vals)``: ``extra`` (per row, or None) added to ``target``, every mass divided by ``div``."""
        rows = self.rows
        ones = np.ones(rows)
        if self.csr is not None:
            off, k, v = self.csr
            counts = np.diff(off)
            width = max(1, int(counts.max(initial=0)) + (1 if extra is not None and np.any(extra != 0) else 0))
            done = _sparse_jit.pad(off, k, v, np.zeros(rows) if extra is None else extra, target,
                                   ones if div is None else div, width)
            if done is not None:
                keys, vals = done
                if width > 1 and not vals[:, -1].any():    # the extra went to an existing slot everywhere
                    keys, vals = keys[:, :-1], vals[:, :-1]
                return keys, vals
            keys, vals = self._csr_to_padded(off, k, v, width)        # pragma: no cover - numba gone meanwhile
        else:
            keys, vals = self.keys, self.vals.copy()
        if div is not None:
            vals = vals / div[:, None]
        if extra is not None and np.any(extra != 0):
            x = extra if div is None else extra / div
            hit = (keys == np.uint64(target)) & (vals != 0)
            has = hit.any(axis=1)
            first = np.argmax(hit, axis=1)
            vals[np.arange(rows)[has], first[has]] += x[has]
            add = ~has & (x != 0)
            if add.any():
                keys = np.concatenate([keys, np.where(add, np.uint64(target), np.uint64(0))[:, None]], axis=1)
                vals = np.concatenate([vals, np.where(add, x, 0.0)[:, None]], axis=1)
        return _squeeze(keys, vals)

    @staticmethod
    def _csr_to_padded(off: np.ndarray, k: np.ndarray, v: np.ndarray, width: int) -> tuple[np.ndarray, np.ndarray]:
        rows = off.shape[0] - 1
        counts = np.diff(off)
        r = np.repeat(np.arange(rows), counts)
        col = np.arange(off[-1]) - off[:-1][r]
        keys = np.zeros((rows, width), np.uint64)
        vals = np.zeros((rows, width))
        keys[r, col] = k
        vals[r, col] = v
        return keys, vals


def _fold(lists: Sequence[tuple[np.ndarray, np.ndarray]], is_and: bool, full: int) -> _Folded:
    """The conjunctive (``is_and``) or disjunctive fold of the row lists.

    The result holds the focal sets off the rule's absorbing subset (∅ for
    the intersection, Ω for the union) and that subset's mass ``e`` apart.
    The union is folded as the intersection of the complements and
    complemented back (``A ∪ B`` is the complement of ``Ā ∩ B̄``).
    """
    rows = lists[0][0].shape[0]
    if not is_and:
        flip = np.uint64(full)
        folded = _fold([(k ^ flip, v) for k, v in lists], True, full)
        if folded.csr is not None:
            off, k, v = folded.csr
            folded.csr = (off, k ^ flip, v)
        else:
            folded.keys = np.where(folded.vals != 0, folded.keys ^ flip, np.uint64(0))
        return folded
    if len(lists) > 1:
        done = _sparse_jit.fold([k for k, _ in lists], [v for _, v in lists])
        if done is not None:
            off, k, v, s, totals = done
            e = totals - s
            # the mass on ∅ is what the list does not hold: round-off of a zero is zero
            e[e <= 64.0 * _EPS * len(lists) * np.abs(totals)] = 0.0
            return _Folded(rows, s, e, csr=(off, k, v))
    k, v = lists[0]
    for k2, v2 in lists[1:]:
        k, v = _pairwise_numpy(k, v, k2, v2)
    on = k == 0
    e = np.where(on, v, 0.0).sum(axis=1)
    v = np.where(on, 0.0, v)
    return _Folded(rows, v.sum(axis=1), e, keys=k, vals=v)


def _weights(weights: Any, k: int) -> np.ndarray:
    if weights is None:
        return np.full(k, 1.0 / k)
    w = np.asarray(weights, dtype=np.float64)
    if w.shape != (k,) or not np.all(np.isfinite(w)) or np.any(w < 0) or w.sum() <= 0:
        raise ValueError(f"The 'weights' parameter of combine(rule='average') must be {k} non-negative finite "
                         f"numbers with a positive sum (one per mass). Got {weights!r}.")
    return w / w.sum()


def _check_rule(rule: Any) -> None:
    if rule in SPARSE_RULES:
        return
    RULES = _fmt.RULE_NAMES
    if isinstance(rule, str) and rule in RULES:
        raise ValueError(
            f"combine(rule={rule!r}) is not available for sparse masses: the rules for evidence.SparseMass are "
            f"{list(SPARSE_RULES)}. Convert the masses with .to_dense() where the frame is small enough (about 20 "
            "hypotheses) to use it.")
    raise ValueError(f"The 'rule' parameter of combine must be one of {sorted(RULES)} (for sparse masses: "
                     f"{list(SPARSE_RULES)}). Got {rule!r} instead.")


#: The non-empty mass ``s = 1 - K`` of the last conjunctive fold and (weak references to) the sparse
#: masses it folded: ``conflict(ms)`` right after ``combine(ms)`` on the same (immutable) masses reads it
#: instead of folding again. One entry, replaced whole (an atomic assignment), so threads are safe.
_LAST_FOLD: tuple[tuple[weakref.ref, ...], np.ndarray] | None = None


def _remember(items: Sequence[Any], s: np.ndarray) -> None:
    global _LAST_FOLD
    if all(isinstance(m, SparseMass) for m in items):
        s.flags.writeable = False
        _LAST_FOLD = (tuple(weakref.ref(m) for m in items), s)


def _recall(items: Sequence[Any]) -> np.ndarray | None:
    last = _LAST_FOLD
    if last is None or len(last[0]) != len(items):
        return None
    if all(r() is m for r, m in zip(last[0], items)):
        return last[1]
    return None


def combine_with_conflict(items: Sequence[Any], rule: str = "dempster", *, on_total_conflict: str = "raise",
                          sources: Sequence[str] = (), weights: Any = None, owner: str = "combine",
                          with_conflict: bool = False, where: Any = None) -> tuple[SparseMass, np.ndarray | None]:
    """The combination of ``items`` (sparse, or dense converted) by ``rule``, and K when asked and the rule computes it.

    ``K`` (``batch_shape``) comes with the conjunctive rules (Dempster's,
    Smets's, Yager's), from the same fold; None for the others. ``where``
    (optional) turns the rows in total conflict into the error the caller
    wants: ``where(zero_mask)`` raises.
    """
    _check_rule(rule)
    ms = _as_sparse(list(items), owner)
    frame = ms[0].frame
    full = frame.full
    shape = _batch(ms, owner)
    if rule == "average":
        w = _weights(weights, len(ms))
        lists = _row_lists(ms, shape)
        keys = np.concatenate([k for k, _ in lists], axis=1)
        vals = np.concatenate([v * wj for (_, v), wj in zip(lists, w)], axis=1)
        k, (v,) = _merge_rows(keys, vals)
        return SparseMass._wrap(frame, k.reshape(shape + (k.shape[1],)), v.reshape(shape + (k.shape[1],))), None
    is_and = rule != "disjunctive"
    folded = _fold(_row_lists(ms, shape), is_and, full)
    K = None
    if rule == "dempster":
        zero = folded.s <= 0
        if zero.any():
            if where is not None:
                where(zero.reshape(shape))
            _check_total(folded.s.reshape(shape), on_total_conflict, "combine(rule='dempster')", sources)
        keys, vals = folded.assemble(None, 0, np.where(zero, 1.0, folded.s))
        if zero.any():
            vals[zero] = np.nan
    elif rule == "disjunctive":
        keys, vals = folded.assemble(folded.e, full, None)
    elif rule == "yager":
        keys, vals = folded.assemble(folded.e, full, None)
    else:  # conjunctive: K stays on ∅
        keys, vals = folded.assemble(folded.e, 0, None)
    if is_and:
        _remember(items, folded.s.reshape(shape))
        if with_conflict:
            K = np.clip(1.0 - folded.s, 0.0, 1.0).reshape(shape)
    out = SparseMass._wrap(frame, keys.reshape(shape + (keys.shape[1],)), vals.reshape(shape + (keys.shape[1],)))
    return out, K


def combine_sparse(items: Sequence[Any], rule: str = "dempster", *, on_total_conflict: str = "raise",
                   sources: Sequence[str] = (), weights: Any = None) -> SparseMass:
    """:func:`evidence.combine` on sparse masses (dense ones among them converted); returns a :class:`SparseMass`."""
    return combine_with_conflict(items, rule, on_total_conflict=on_total_conflict, sources=sources,
                                 weights=weights)[0]


def nonempty_sum_sparse(items: Sequence[Any], owner: str = "conflict") -> np.ndarray:
    """``Σ_{A≠∅} m∩(A)`` of the conjunctive combination of ``items``, ``batch_shape`` (1 - K)."""
    items = list(items)
    known = _recall(items)
    if known is not None:       # the masses just combined: their fold's non-empty mass
        return known
    ms = _as_sparse(items, owner)
    shape = _batch(ms, owner)
    s = _fold(_row_lists(ms, shape), True, ms[0].frame.full).s.reshape(shape)
    _remember(items, s)
    return s


def conflict_sparse(items: Sequence[Any], owner: str = "conflict") -> np.ndarray:
    """:func:`evidence.conflict` on sparse masses: ``K = 1 - Σ_{A≠∅} m∩(A)``, ``batch_shape``, in [0, 1]."""
    return np.clip(1.0 - nonempty_sum_sparse(items, owner), 0.0, 1.0)


def vacate(m: SparseMass, mask: np.ndarray) -> SparseMass:
    """``m`` with the batch positions where ``mask`` is True made vacuous (slot 0 on Ω, the rest padding)."""
    if not np.any(mask):
        return m
    F = m.slots
    vac_f = np.zeros(F, np.uint64)
    vac_f[0] = _full(m.frame)
    vac_v = np.zeros(F)
    vac_v[0] = 1.0
    sel = np.asarray(mask)[..., None]
    return SparseMass._wrap(m.frame, np.where(sel, vac_f, m.focal), np.where(sel, vac_v, m.values))
