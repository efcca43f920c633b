"""Batched mass functions (basic belief assignments) and their transforms.

:class:`Mass` is the one data type every part of earlyturn exchanges: a
frame and an array of masses with the subsets on the last axis. Combination
rules live in :mod:`evidence._rules`; this module holds the object, its
validation, its constructors and the one-mass operations (belief,
plausibility, commonality, pignistic and plausibility transforms,
discounting, conditioning, normalisation).
"""

from __future__ import annotations

import numbers
from collections.abc import Iterable, Iterator, Mapping, Sequence
from typing import Any

import numpy as np

from evidence import _fmt
from evidence._deprecation import warn_renamed
from evidence._frame import Frame, SubsetLike
from evidence.exceptions import (
    FrameMismatchError,
    InvalidMassError,
    TotalConflictError,
)

__all__ = ["Mass", "SUM_TOL", "NEG_TOL"]

#: Masses must sum to 1 within this absolute tolerance at construction. It is
#: loose enough for float32 network outputs (softmax sums are within ~1e-7 of 1)
#: and tight enough to catch unnormalised input.
SUM_TOL = 1e-6

#: Negative values no smaller than ``-NEG_TOL`` are rounding noise (e.g. from a
#: Möbius transform) and are set to 0 at construction; anything below raises.
NEG_TOL = 1e-9

_EPS = np.finfo(np.float64).eps


def _fmt_pos(pos: tuple[int, ...]) -> str:
    return "()" if not pos else str(tuple(int(i) for i in pos))


def _first_bad(mask: np.ndarray) -> tuple[int, ...]:
    return tuple(int(i) for i in np.argwhere(mask)[0])


def validate_values(values: np.ndarray, frame: Frame, owner: str = "Mass",
                    param: str = "values") -> np.ndarray:
    """Check an array of masses and return it with rounding negatives set to 0.

    Raises :class:`InvalidMassError` naming the parameter, what was expected
    and the offending value with its position. ``values`` must already be a
    float64 array the caller owns (it may be modified).
    """
    n = len(frame)
    if values.ndim == 0 or values.shape[-1] != frame.size:
        raise InvalidMassError(
            f"The {param!r} parameter of {owner} must have shape batch_shape + (2**{n},) = "
            f"(..., {frame.size}) for {frame!r} (subset bitmask on the last axis, bit i <-> "
            f"frame[i]). Got shape {values.shape} instead.")
    # Two reductions in the common case: the row sums (NaN/inf propagate into
    # them) and the minimum; the element-wise searches run only on failure.
    ones = np.ones(frame.size)
    return _check_rows(values, lambda v: v @ ones, lambda pos: f"subset {frame.format(pos[-1])}", owner, param)


#: The dense-to-sparse conversion, registered by :mod:`evidence._sparse` when it loads (so that
#: this module, which the sparse one is built on, does not import it back).
_TO_SPARSE: list[Any] = []


def _check_rows(values: np.ndarray, row_sums: Any, where: Any, owner: str, param: str,
                axis_note: str = "") -> np.ndarray:
    """The checks a dense and a sparse mass share: finite, >= 0 (rounding negatives set to 0), rows summing to 1.

    ``row_sums(values)`` gives the sums over the last axis (NaN and inf propagate into them, so the
    element-wise searches run only on failure); ``where(pos)`` names the entry at ``pos`` in a
    message (its subset, its focal set); ``axis_note`` says what the last axis holds. ``values``
    is a float64 array the caller owns (it may be modified) and is returned.
    """
    sums = row_sums(values)
    if not np.all(np.isfinite(sums)):
        finite = np.isfinite(values)
        if not finite.all():
            pos = _first_bad(~finite)
            raise InvalidMassError(
                f"The {param!r} parameter of {owner} must be finite. Got {float(values[pos])!r} "
                f"at index {pos} ({where(pos)}).")
    if values.size and values.min() < 0:
        worst = values.min()
        if worst < -NEG_TOL:
            pos = _first_bad(values == worst)
            raise InvalidMassError(
                f"The {param!r} parameter of {owner} must be non-negative. Got {float(worst)!r} "
                f"at index {pos} ({where(pos)}).")
        values[values < 0] = 0.0
        sums = row_sums(values)
    bad = np.abs(sums - 1.0) > SUM_TOL
    if np.any(bad):
        pos = _first_bad(np.atleast_1d(bad)) if sums.ndim else ()
        got = sums[pos] if sums.ndim else sums
        raise InvalidMassError(
            f"The {param!r} parameter of {owner} must sum to 1 over the last axis ({axis_note}tolerance "
            f"{SUM_TOL:g}). Got a sum of {float(got)!r} at batch position {_fmt_pos(pos)}.")
    return values


def _mapping_items(frame: Frame, masses: Any, owner: str) -> tuple[list[int], list[np.ndarray], tuple[int, ...]]:
    """``{subset: mass}`` as its bitmasks, its float64 arrays and the batch shape they broadcast to.

    The checks ``Mass.from_dict`` and ``SparseMass.from_dict`` share: a mapping, no two keys for
    one subset, numbers, at least one key, arrays of one batch shape.
    """
    if not isinstance(masses, Mapping):
        raise TypeError(
            f"The 'masses' parameter of {owner} must be a mapping {{subset: mass}}. "
            f"Got {type(masses).__name__} instead.")
    seen: dict[int, Any] = {}
    arrays = []
    for key, val in masses.items():
        a = frame.mask(key)
        if a in seen:
            raise InvalidMassError(
                f"{owner}: keys {seen[a]!r} and {key!r} both denote the subset {frame.format(a)}.")
        seen[a] = key
        try:
            arrays.append(np.asarray(val, dtype=np.float64))
        except (TypeError, ValueError) as exc:
            raise InvalidMassError(
                f"{owner}: the mass of {key!r} must be a number or an array of numbers. Got {val!r}: {exc}"
            ) from None
    if not seen:
        raise InvalidMassError(f"{owner} needs at least one focal set. Got an empty mapping.")
    try:
        batch = np.broadcast_shapes(*(x.shape for x in arrays))
    except ValueError:
        raise InvalidMassError(
            f"{owner}: the mass arrays must broadcast to one batch shape. Got shapes "
            f"{[x.shape for x in arrays]}.") from None
    return list(seen), arrays, batch


def _float_copy(values: Any, param: str, owner: str) -> np.ndarray:
    """``values`` as a fresh float64 array the caller owns; an error naming ``param`` if it is not numeric."""
    try:
        return np.array(values, dtype=np.float64, copy=True)
    except (TypeError, ValueError) as exc:
        raise InvalidMassError(
            f"The {param!r} parameter of {owner} must be a numeric array. Got "
            f"{type(values).__name__}: {exc}") from None


def _singleton_probs(probs: Any, frame: Frame, owner: str, frame_label: str) -> np.ndarray:
    """Probabilities on the singletons, ``batch_shape + (n,)`` in frame order, as a fresh float64 array."""
    p = _float_copy(probs, "probs", owner)
    n = len(frame)
    if p.ndim == 0 or p.shape[-1] != n:
        raise InvalidMassError(
            f"The 'probs' parameter of {owner} must have shape batch_shape + ({n},) for "
            f"{frame_label}. Got shape {p.shape} instead.")
    return p


def _reliability(reliability: Any, batch_shape: tuple[int, ...], owner: str) -> tuple[np.ndarray, tuple[int, ...]]:
    """A discount's reliability in [0, 1] and the batch shape it broadcasts to against ``batch_shape``."""
    r = _unit_interval(reliability, "reliability", owner)
    try:
        return r, np.broadcast_shapes(r.shape, batch_shape)
    except ValueError:
        raise ValueError(
            f"The 'reliability' parameter of {owner} must broadcast against batch_shape "
            f"{batch_shape}. Got shape {r.shape}.") from None


class _Batched:
    """What Mass and SparseMass share: immutability, a frame, and batch axes (those of ``_values`` but the last).

    A class sets ``_KIND`` (its name in messages) and ``_LAST`` (what its last axis holds) and has
    its ``__getitem__`` index the arrays it holds with :meth:`_index_batch`.
    """

    __slots__ = ()
    _KIND = ""
    _LAST = ""

    def __setattr__(self, name: str, value: object) -> None:
        raise AttributeError(f"{self._KIND} is immutable; cannot set {name!r} (operations return new masses)")

    def __delattr__(self, name: str) -> None:
        raise AttributeError(f"{self._KIND} is immutable; cannot delete {name!r}")

    @property
    def frame(self) -> Frame:
        """The frame of discernment."""
        return self._frame  # type: ignore[attr-defined]

    @property
    def batch_shape(self) -> tuple[int, ...]:
        """The leading shape: one mass per batch position."""
        return self._values.shape[:-1]  # type: ignore[attr-defined]

    @property
    def ndim(self) -> int:
        """Number of batch dimensions (0 for a single mass)."""
        return self._values.ndim - 1  # type: ignore[attr-defined]

    def __len__(self) -> int:
        if self.ndim == 0:
            raise TypeError(f"len() of an unbatched {self._KIND} (batch_shape == ())")
        return self._values.shape[0]  # type: ignore[attr-defined]

    def __iter__(self) -> Iterator[Any]:
        if self.ndim == 0:
            raise TypeError(f"iteration over an unbatched {self._KIND} (batch_shape == ())")
        for i in range(self._values.shape[0]):  # type: ignore[attr-defined]
            yield self[i]  # type: ignore[index]

    def _require_single(self, method: str) -> None:
        if self.ndim:
            raise ValueError(
                f"{self._KIND}.{method} works on a single mass; this one has batch_shape {self.batch_shape}. "
                f"Index it first, e.g. m[0].{method}().")

    def _index_batch(self, index: Any, *arrays: np.ndarray) -> list[np.ndarray]:
        """``arrays`` (each ``batch_shape + (k,)``) indexed on their batch axes only, as fresh copies."""
        if self.ndim == 0:
            raise IndexError(f"cannot index an unbatched {self._KIND} (batch_shape == ())")
        if not isinstance(index, tuple):
            index = (index,)
        try:
            out = [a[index + (slice(None),)] for a in arrays]
        except IndexError as exc:
            raise IndexError(
                f"{self._KIND} batch index {index!r} does not fit batch_shape {self.batch_shape}: {exc}"
            ) from None
        if out[0].shape[-1] != arrays[0].shape[-1]:  # e.g. np.newaxis after the batch axes
            raise IndexError(f"{self._KIND} batch index {index!r} must not touch the {self._LAST} axis")
        return [np.array(a) for a in out]

    def bel(self, subset: SubsetLike = None) -> np.ndarray:
        """Deprecated alias of :meth:`belief` (warns, then calls it)."""
        warn_renamed(f"{self._KIND}.bel()", f"{self._KIND}.belief()")
        return self.belief(subset)  # type: ignore[attr-defined]

    def pl(self, subset: SubsetLike = None) -> np.ndarray:
        """Deprecated alias of :meth:`plausibility` (warns, then calls it)."""
        warn_renamed(f"{self._KIND}.pl()", f"{self._KIND}.plausibility()")
        return self.plausibility(subset)  # type: ignore[attr-defined]

    def q(self, subset: SubsetLike = None) -> np.ndarray:
        """Deprecated alias of :meth:`commonality` (warns, then calls it)."""
        warn_renamed(f"{self._KIND}.q()", f"{self._KIND}.commonality()")
        return self.commonality(subset)  # type: ignore[attr-defined]


def _snap(m: np.ndarray, scale: np.ndarray | float, n: int, extra: int = 0,
          clip: bool = True) -> np.ndarray:
    """Zero the entries of ``m`` that are within transform round-off of 0 (in place).

    A Möbius inversion computes ``m(A)`` as an alternating sum of values no
    larger than ``scale(A)``; entries within ``64·eps·(n+extra+1)·scale`` of
    0, either side, are rounding noise, not evidence. With ``clip`` (results
    of rules, which are masses by construction) any remaining negative value
    is set to 0 too; without it (user-supplied functions) larger negative
    values are left for validation to report.
    """
    noise = np.multiply(scale, 64.0 * _EPS * (n + extra + 1))
    if clip:        # one pass: noise and every negative value go to 0
        m[m <= noise] = 0.0
    else:
        m[np.abs(m) <= noise] = 0.0
    return m


def _rebuild(frame: Frame, values: np.ndarray) -> Mass:
    return Mass._wrap(frame, np.array(values, dtype=np.float64))


def _check_total(s: np.ndarray, on_total_conflict: str, what: str,
                 sources: Sequence[str] = ()) -> np.ndarray:
    """Positions where the non-empty mass ``s`` is 0; raise unless NaN rows are wanted."""
    if on_total_conflict not in ("raise", "nan"):
        raise ValueError(
            f"The 'on_total_conflict' parameter of {what} must be 'raise' or 'nan'. "
            f"Got {on_total_conflict!r} instead.")
    zero = s <= 0
    if on_total_conflict == "raise" and zero.any():
        positions = [tuple(int(i) for i in p) for p in np.argwhere(zero)] if s.ndim else [()]
        shown = ", ".join(_fmt_pos(p) for p in positions[:10])
        more = f" and {len(positions) - 10} more" if len(positions) > 10 else ""
        who = f" between {', '.join(sources)}" if sources else ""
        raise TotalConflictError(
            f"{what}: total conflict (K = 1){who} at batch position(s) {shown}{more}: every "
            "combination of focal sets has an empty intersection, so normalisation is "
            "undefined. Pass on_total_conflict='nan' to get NaN rows there instead.",
            positions=positions, sources=sources)
    return zero


def _per_total(x: np.ndarray, s: np.ndarray, on_total_conflict: str, what: str) -> np.ndarray:
    """``x / s`` over the last axis; where ``s`` is 0 (total conflict) raise, or NaN rows."""
    zero = _check_total(s, on_total_conflict, what)
    with np.errstate(invalid="ignore", divide="ignore"):
        out = x / s[..., None]
    if np.any(zero):
        out[zero] = np.nan
    return out


def normalize_values(m: np.ndarray, on_total_conflict: str = "raise", what: str = "normalize",
                     sources: Sequence[str] = ()) -> np.ndarray:
    """Dempster normalisation: ``m(∅) -> 0``, the rest divided by their sum.

    Dividing by the sum of the non-empty masses rather than by ``1 - K`` keeps
    near-total conflict exact: the two are equal in exact arithmetic but
    ``1 - K`` cancels catastrophically as ``K -> 1``.
    """
    s = m[..., 1:].sum(axis=-1)
    zero = _check_total(s, on_total_conflict, what, sources)
    fresh = m.flags.writeable and m.flags.owndata      # a fresh result: scale it in place
    if zero.any():
        with np.errstate(invalid="ignore", divide="ignore"):
            out = np.divide(m, s[..., None], out=m if fresh else None)
        out[zero] = np.nan
    else:
        out = np.divide(m, s[..., None], out=m if fresh else None)
    out[..., 0] = np.where(zero, np.nan, 0.0) if np.ndim(zero) else (np.nan if zero else 0.0)
    return out


class Mass(_Batched):
    """A batch of mass functions (basic belief assignments) on one frame.

    Shapes, said once and kept everywhere: ``values.shape == batch_shape +
    (2**n,)`` with ``n = len(frame)``. The last axis is indexed by subset
    bitmask, bit ``i`` <-> ``frame[i]``: for ``Frame(["a", "b"])`` the four
    entries are ``m(∅), m({a}), m({b}), m(Ω)``. One object holds one mass per
    frame of a recording, per segment, per source. Belief, plausibility and
    commonality of a subset have shape ``batch_shape``; of every subset,
    ``batch_shape + (2**n,)``; the pignistic transform ``batch_shape + (n,)``.

    A mass is immutable: its ``values`` array is read-only and every operation
    returns a new mass.

    Parameters
    ----------
    frame : Frame
        The frame of discernment.
    values : array_like, shape ``batch_shape + (2**n,)``
        Non-negative, finite, summing to 1 over the last axis within
        :data:`SUM_TOL` (``1e-6``). ``m(∅) > 0`` is allowed (an unnormalised
        mass, as the conjunctive rule produces). Negative values down to
        ``-NEG_TOL`` (``1e-9``) are taken as rounding noise and set to 0.
    validate : bool, default True
        Copy and check ``values``. ``validate=False`` is the documented fast
        path for producers that guarantee validity (e.g. a softmax output
        already in float64): no copy and no value check (the shape is still
        checked), only a read-only view. Invalid values passed this way give
        undefined results.

    Raises
    ------
    InvalidMassError
        If ``values`` has the wrong last-axis length, holds NaN/inf or a
        negative value, or does not sum to 1; the message names the value
        and its position.
    TypeError
        If ``frame`` is not a :class:`Frame`.

    See Also
    --------
    evidence.combine : combination rules over any number of masses.

    References
    ----------
    .. [1] G. Shafer, *A Mathematical Theory of Evidence*, Princeton, 1976.
    .. [2] P. Smets, R. Kennes, "The transferable belief model", Artificial
       Intelligence 66, 1994, pp. 191–234.

    Examples
    --------
    >>> from evidence import Frame, Mass
    >>> f = Frame(["operating", "requesting"])
    >>> m = Mass.from_dict(f, {"requesting": 0.62, ("operating", "requesting"): 0.38})
    >>> m
    m({requesting}=0.62, Ω=0.38)
    >>> m.values
    array([0.  , 0.  , 0.62, 0.38])
    >>> float(m.belief("requesting")), float(m.plausibility("operating"))
    (0.62, 0.38)
    >>> batch = Mass(f, [[0, 0.1, 0.5, 0.4], [0, 0.7, 0.0, 0.3]])
    >>> batch
    Mass(batch_shape=(2,), frame=Frame(['operating', 'requesting']), focal={operating}, {requesting}, Ω)
    >>> batch[1]
    m({operating}=0.7, Ω=0.3)
    """

    # _cache holds transforms of the (immutable) values, computed on first use
    __slots__ = ("_frame", "_values", "_cache")
    _KIND = "Mass"
    _LAST = "subset"
    __array_ufunc__ = None  # keep numpy from treating a Mass as an array operand

    def __init__(self, frame: Frame, values: Any, *, validate: bool = True) -> None:
        if not isinstance(frame, Frame):
            raise TypeError(
                "The 'frame' parameter of Mass must be an evidence.Frame. "
                f"Got {type(frame).__name__} {frame!r} instead.")
        if validate:
            arr = validate_values(_float_copy(values, "values", "Mass"), frame)
        else:
            arr = np.asarray(values, dtype=np.float64).view()
            if arr.ndim == 0 or arr.shape[-1] != frame.size:   # O(1), so checked anyway
                raise InvalidMassError(
                    f"The 'values' parameter of Mass must have shape batch_shape + "
                    f"({frame.size},) for {frame!r}. Got shape {arr.shape} instead.")
        arr.flags.writeable = False
        object.__setattr__(self, "_frame", frame)
        object.__setattr__(self, "_values", arr)
        object.__setattr__(self, "_cache", {})

    @classmethod
    def _wrap(cls, frame: Frame, values: np.ndarray) -> Mass:
        """Internal: adopt a fresh float64 array without copying or checking."""
        self = object.__new__(cls)
        values.flags.writeable = False
        object.__setattr__(self, "_frame", frame)
        object.__setattr__(self, "_values", values)
        object.__setattr__(self, "_cache", {})
        return self

    def __reduce__(self) -> tuple[Any, ...]:
        return (_rebuild, (self._frame, np.asarray(self._values)))

    # -- basic properties ------------------------------------------------------
    @property
    def values(self) -> np.ndarray:
        """The masses, ``batch_shape + (2**n,)``, read-only."""
        return self._values

    def __getitem__(self, index: Any) -> Mass:
        """Index the batch axes only; the subset axis is always kept."""
        (values,) = self._index_batch(index, self._values)
        return Mass._wrap(self._frame, values)

    # -- display -----------------------------------------------------------------
    def _focal_order(self, masks: Iterable[int]) -> list[int]:
        pc = _fmt.popcount(len(self._frame))
        return sorted(masks, key=lambda a: (int(pc[a]), a))

    def __repr__(self) -> str:
        f = self._frame
        if self.ndim == 0:
            masks = self._focal_order(np.flatnonzero(self._values).tolist())
            parts = [f"{f.format(a)}={self._values[a]:.4g}" for a in masks[:12]]
            if len(masks) > 12:
                parts.append(f"... {len(masks) - 12} more")
            return "m(" + ", ".join(parts) + ")"
        masks = self._focal_order(_fmt.focal_columns(self._values).tolist())
        focal = ", ".join(f.format(a) for a in masks[:12])
        if len(masks) > 12:
            focal += f", ... {len(masks) - 12} more"
        return f"Mass(batch_shape={self.batch_shape}, frame={f!r}, focal={focal})"

    # -- constructors ------------------------------------------------------------
    @classmethod
    def from_dict(cls, frame: Frame, masses: Mapping[SubsetLike, Any]) -> Mass:
        """A mass from ``{subset: value}``.

        Parameters
        ----------
        frame : Frame
        masses : mapping
            Keys: a hypothesis name, or any iterable of names (a subset; ``()``
            is the empty set), or an integer bitmask. Values: numbers, or
            arrays broadcasting to a common batch shape.

        Raises
        ------
        InvalidFrameError
            If a key names a hypothesis not in the frame.
        InvalidMassError
            If two keys denote the same subset, or the values are not a mass.

        Examples
        --------
        >>> from evidence import Frame, Mass
        >>> f = Frame(["a", "b", "c"])
        >>> Mass.from_dict(f, {"a": 0.5, ("b", "c"): 0.25, f: 0.25})
        m({a}=0.5, {b, c}=0.25, Ω=0.25)
        >>> Mass.from_dict(f, {"a": [0.2, 0.9], f: [0.8, 0.1]}).batch_shape
        (2,)
        """
        if not isinstance(frame, Frame):
            raise TypeError(f"The 'frame' parameter of Mass.from_dict must be a Frame. Got {frame!r}.")
        subsets, arrays, batch = _mapping_items(frame, masses, "Mass.from_dict")
        _fmt.check_dense(len(frame), batch, "Mass.from_dict")
        values = np.zeros(batch + (frame.size,))
        for a, x in zip(subsets, arrays):
            values[..., a] = x
        return cls._wrap(frame, validate_values(values, frame, "Mass.from_dict", "masses"))

    @classmethod
    def vacuous(cls, frame: Frame, batch_shape: int | tuple[int, ...] = ()) -> Mass:
        """Total ignorance, ``m(Ω) = 1``: the neutral element of the conjunctive rules.

        Examples
        --------
        >>> from evidence import Frame, Mass
        >>> Mass.vacuous(Frame(["a", "b"]))
        m(Ω=1)
        """
        return cls.categorical(frame, frame.full, batch_shape)

    @classmethod
    def categorical(cls, frame: Frame, subset: SubsetLike,
                    batch_shape: int | tuple[int, ...] = ()) -> Mass:
        """All mass on one subset: ``m(subset) = 1``.

        Examples
        --------
        >>> from evidence import Frame, Mass
        >>> Mass.categorical(Frame(["a", "b", "c"]), ["a", "c"])
        m({a, c}=1)
        """
        if not isinstance(frame, Frame):
            raise TypeError(f"The 'frame' parameter of Mass.categorical must be a Frame. Got {frame!r}.")
        shape = _batch_shape_arg(batch_shape, "Mass.categorical")
        a = frame.mask(subset)
        _fmt.check_dense(len(frame), shape, "Mass.categorical")
        values = np.zeros(shape + (frame.size,))
        values[..., a] = 1.0
        return cls._wrap(frame, values)

    @classmethod
    def simple(cls, frame: Frame, subset: SubsetLike, support: Any) -> Mass:
        """A simple support function: ``m(subset) = support``, ``m(Ω) = 1 - support``.

        ``support`` may be an array (the batch shape); it must lie in [0, 1].

        Examples
        --------
        >>> from evidence import Frame, Mass
        >>> Mass.simple(Frame(["a", "b"]), "a", 0.8)
        m({a}=0.8, Ω=0.2)
        """
        s = _unit_interval(support, "support", "Mass.simple")
        a = frame.mask(subset)
        _fmt.check_dense(len(frame), s.shape, "Mass.simple")
        values = np.zeros(s.shape + (frame.size,))
        values[..., frame.full] = 1.0 - s
        values[..., a] += s
        return cls._wrap(frame, values)

    @classmethod
    def bayesian(cls, frame: Frame, probs: Any, *, validate: bool = True) -> Mass:
        """A Bayesian mass: probabilities on the singletons.

        Parameters
        ----------
        frame : Frame
        probs : array_like, shape ``batch_shape + (n,)``
            Probabilities in frame order, summing to 1 (within ``SUM_TOL``).
        validate : bool, default True
            Check ``probs``; ``False`` is the fast path for trusted input.

        Examples
        --------
        >>> from evidence import Frame, Mass
        >>> Mass.bayesian(Frame(["a", "b"]), [0.3, 0.7])
        m({a}=0.3, {b}=0.7)
        """
        if not isinstance(frame, Frame):
            raise TypeError(f"The 'frame' parameter of Mass.bayesian must be a Frame. Got {frame!r}.")
        p = _singleton_probs(probs, frame, "Mass.bayesian", repr(frame))
        n = len(frame)
        _fmt.check_dense(n, p.shape[:-1], "Mass.bayesian")
        values = np.zeros(p.shape[:-1] + (frame.size,))
        values[..., 1 << np.arange(n)] = p
        if validate:
            values = validate_values(values, frame, "Mass.bayesian", "probs")
        return cls._wrap(frame, values)

    @classmethod
    def from_belief(cls, frame: Frame, belief: Any) -> Mass:
        """The mass whose belief function is ``belief`` (every subset, ``bel(∅) = 0``).

        ``m`` is the Möbius inverse of ``bel`` on the non-empty subsets and
        ``m(∅) = 1 - bel(Ω)``, so unnormalised belief functions round-trip.

        Examples
        --------
        >>> from evidence import Frame, Mass
        >>> m = Mass.from_dict(Frame(["a", "b"]), {"a": 0.5, ("a", "b"): 0.5})
        >>> Mass.from_belief(m.frame, m.belief())
        m({a}=0.5, Ω=0.5)
        """
        b = _function_array(frame, belief, "belief", "Mass.from_belief")
        if np.any(np.abs(b[..., 0]) > SUM_TOL):
            raise InvalidMassError(f"Mass.from_belief: bel(∅) must be 0. Got {b[..., 0]!r}.")
        b[..., 0] = 0.0
        m = _fmt.mobius_sub(b)
        m[..., 0] = 1.0 - b[..., frame.full]
        m = _snap(m, 1.0, len(frame), clip=False)
        return cls._wrap(frame, validate_values(m, frame, "Mass.from_belief", "belief"))

    @classmethod
    def from_plausibility(cls, frame: Frame, plausibility: Any) -> Mass:
        """The mass whose plausibility function is ``plausibility`` (every subset, ``pl(∅) = 0``).

        Uses ``b(A) = 1 - pl(Ā)`` (implicability) and its Möbius inverse.
        """
        p = _function_array(frame, plausibility, "plausibility", "Mass.from_plausibility")
        if np.any(np.abs(p[..., 0]) > SUM_TOL):
            raise InvalidMassError(f"Mass.from_plausibility: pl(∅) must be 0. Got {p[..., 0]!r}.")
        b = 1.0 - p[..., ::-1]           # index full - A is the complement of A
        m = _snap(_fmt.mobius_sub(b), 1.0, len(frame), clip=False)
        return cls._wrap(frame, validate_values(m, frame, "Mass.from_plausibility", "plausibility"))

    @classmethod
    def from_commonality(cls, frame: Frame, commonality: Any) -> Mass:
        """The mass whose commonality function is ``commonality`` (every subset, ``q(∅) = 1``)."""
        qq = _function_array(frame, commonality, "commonality", "Mass.from_commonality")
        m = _snap(_fmt.mobius_sup(qq), np.abs(qq), len(frame), clip=False)
        return cls._wrap(frame, validate_values(m, frame, "Mass.from_commonality", "commonality"))

    @classmethod
    def from_bel(cls, frame: Frame, bel: Any) -> Mass:
        """Deprecated alias of :meth:`from_belief` (warns, then calls it)."""
        warn_renamed("Mass.from_bel()", "Mass.from_belief()")
        return cls.from_belief(frame, bel)

    @classmethod
    def from_pl(cls, frame: Frame, pl: Any) -> Mass:
        """Deprecated alias of :meth:`from_plausibility` (warns, then calls it)."""
        warn_renamed("Mass.from_pl()", "Mass.from_plausibility()")
        return cls.from_plausibility(frame, pl)

    @classmethod
    def from_q(cls, frame: Frame, q: Any) -> Mass:
        """Deprecated alias of :meth:`from_commonality` (warns, then calls it)."""
        warn_renamed("Mass.from_q()", "Mass.from_commonality()")
        return cls.from_commonality(frame, q)

    @staticmethod
    def stack(masses: Sequence[Mass], axis: int = 0) -> Mass:
        """Stack masses on one frame along a new batch axis (like :func:`numpy.stack`)."""
        masses = list(masses)
        if not masses:
            raise ValueError("Mass.stack needs at least one mass. Got an empty sequence.")
        frame = _common_frame(masses, "Mass.stack")
        nd = masses[0].ndim
        if not -nd - 1 <= axis <= nd:
            raise ValueError(f"The 'axis' parameter of Mass.stack must be in [{-nd - 1}, {nd}]. Got {axis}.")
        ax = axis if axis >= 0 else axis - 1   # count from before the subset axis
        return Mass._wrap(frame, np.stack([m.values for m in masses], axis=ax))

    def broadcast_to(self, batch_shape: tuple[int, ...]) -> Mass:
        """This mass repeated to ``batch_shape`` (a read-only broadcast view)."""
        shape = _batch_shape_arg(batch_shape, "Mass.broadcast_to")
        return Mass._wrap(self._frame, np.broadcast_to(self._values, shape + (self._frame.size,)))

    # -- set functions -------------------------------------------------------------
    def _sel(self, subset: SubsetLike, kind: str) -> np.ndarray:
        a = self._frame.mask(subset)
        idx = np.arange(self._frame.size)
        if kind == "bel":
            return np.flatnonzero(((idx & ~a) == 0) & (idx != 0))
        if kind == "pl":
            return np.flatnonzero((idx & a) != 0)
        return np.flatnonzero((idx & a) == a)

    def belief(self, subset: SubsetLike = None) -> np.ndarray:
        """Belief ``bel(A) = Σ_{∅ ≠ B ⊆ A} m(B)``.

        Parameters
        ----------
        subset : subset-like, optional
            A name, names or bitmask. If omitted, the belief of every subset.

        Returns
        -------
        ndarray
            ``batch_shape`` (a numpy float when unbatched) for one subset;
            ``batch_shape + (2**n,)`` for all of them.
        """
        if subset is None:
            return self._implicability() - self._values[..., :1]
        return self._values[..., self._sel(subset, "bel")].sum(axis=-1)

    def plausibility(self, subset: SubsetLike = None) -> np.ndarray:
        """Plausibility ``pl(A) = Σ_{B ∩ A ≠ ∅} m(B)`` (shapes as :meth:`belief`)."""
        if subset is None:
            b = self._implicability()
            return b[..., -1:] - b[..., ::-1]
        return self._values[..., self._sel(subset, "pl")].sum(axis=-1)

    def commonality(self, subset: SubsetLike = None) -> np.ndarray:
        """Commonality ``q(A) = Σ_{B ⊇ A} m(B)`` (shapes as :meth:`belief`)."""
        if subset is None:
            return _fmt.zeta_sup(self._values)
        return self._values[..., self._sel(subset, "q")].sum(axis=-1)

    def implicability(self) -> np.ndarray:
        """``b(A) = Σ_{B ⊆ A} m(B) = bel(A) + m(∅)`` of every subset, ``batch_shape + (2**n,)``."""
        return self._implicability().copy()

    def _implicability(self) -> np.ndarray:
        """The implicability, computed once per mass (belief and plausibility both derive from it)."""
        b = self._cache.get("b")
        if b is None:
            b = _fmt.zeta_sub(self._values)
            b.flags.writeable = False
            self._cache["b"] = b
        return b

    # -- probability transforms ----------------------------------------------------
    def _singleton_sums(self, v: np.ndarray) -> np.ndarray:
        """``out[..., i] = Σ_{A ∋ frame[i]} v[..., A]``, ``batch_shape + (n,)``."""
        n = len(self._frame)
        if n <= 10:
            idx = np.arange(self._frame.size)
            member = ((idx[:, None] >> np.arange(n)[None, :]) & 1).astype(np.float64)
            return v @ member
        lead = v.shape[:-1]
        out = np.empty(lead + (n,))
        for i in range(n):
            out[..., i] = v.reshape(lead + (self._frame.size >> (i + 1), 2, 1 << i))[..., 1, :].sum(axis=(-2, -1))
        return out

    def pignistic(self, *, on_total_conflict: str = "raise") -> np.ndarray:
        """Smets's pignistic probability ``BetP(ω) = Σ_{A ∋ ω} m(A) / (|A| (1 - m(∅)))``.

        Returns
        -------
        ndarray, ``batch_shape + (n,)``, in frame order
            ``m(∅)`` is renormalised away. Where ``m(∅) = 1`` it is undefined:
            :class:`TotalConflictError`, or NaN rows with ``on_total_conflict="nan"``.

        References
        ----------
        .. [1] P. Smets, "Decision making in the TBM: the necessity of the
           pignistic transformation", Int. J. Approx. Reasoning 38, 2005.

        Examples
        --------
        >>> from evidence import Frame, Mass
        >>> m = Mass.from_dict(Frame(["a", "b", "c"]), {"a": 0.4, ("b", "c"): 0.3, ("a", "b", "c"): 0.3})
        >>> m.pignistic().round(4)
        array([0.5 , 0.25, 0.25])
        """
        pc = _fmt.popcount(len(self._frame)).astype(np.float64)
        pc[0] = 1.0
        v = self._values / pc
        v[..., 0] = 0.0
        return _per_total(self._singleton_sums(v), 1.0 - self._values[..., 0],
                          on_total_conflict, "Mass.pignistic")

    def plausibility_transform(self, *, on_total_conflict: str = "raise") -> np.ndarray:
        """Cobb–Shenoy plausibility transform ``Pl_P(ω) = pl({ω}) / Σ_ω' pl({ω'})``.

        Returns ``batch_shape + (n,)`` in frame order; undefined (raise or NaN)
        where every singleton has plausibility 0, i.e. ``m(∅) = 1``.

        References
        ----------
        .. [1] B. R. Cobb, P. P. Shenoy, "On the plausibility transformation
           method for translating belief function models to probability
           models", Int. J. Approx. Reasoning 41, 2006, pp. 314–330.

        Examples
        --------
        >>> from evidence import Frame, Mass
        >>> m = Mass.from_dict(Frame(["a", "b"]), {"a": 0.5, ("a", "b"): 0.5})
        >>> m.plausibility_transform()
        array([0.66666667, 0.33333333])
        """
        pls = self._singleton_sums(self._values)
        return _per_total(pls, pls.sum(axis=-1), on_total_conflict, "Mass.plausibility_transform")

    # -- one-mass operations ---------------------------------------------------------
    def discount(self, reliability: Any) -> Mass:
        """Shafer's discounting: trust the source with ``reliability`` ``r``.

        ``m'(A) = r·m(A)`` for ``A ≠ Ω`` and ``m'(Ω) = r·m(Ω) + (1 - r)``: 1
        keeps ``m``, 0 gives the vacuous mass. ``reliability`` may be an array
        broadcasting against ``batch_shape`` (the result has the broadcast
        batch shape).

        References
        ----------
        .. [1] G. Shafer, *A Mathematical Theory of Evidence*, 1976, p. 252.

        Examples
        --------
        >>> from evidence import Frame, Mass
        >>> Mass.from_dict(Frame(["a", "b"]), {"a": 0.8, "b": 0.2}).discount(0.5)
        m({a}=0.4, {b}=0.1, Ω=0.5)
        """
        r, shape = _reliability(reliability, self.batch_shape, "Mass.discount")
        _fmt.check_dense(len(self._frame), shape, "Mass.discount")
        out = self._values * r[..., None]
        out[..., self._frame.full] += 1.0 - r
        return Mass._wrap(self._frame, out)

    def condition(self, subset: SubsetLike, normalize: bool = True, *,
                  on_total_conflict: str = "raise") -> Mass:
        """Dempster conditioning on ``subset`` ``C``: ``m(B | C) ∝ Σ_{A ∩ C = B} m(A)``.

        The mass of each focal set moves to its intersection with ``C``. With
        ``normalize=True`` (Dempster's rule of conditioning) the mass that
        falls on ∅ is removed and the rest renormalised; undefined where
        ``pl(C) = 0`` (raise, or NaN rows). ``normalize=False`` keeps it on ∅
        (Smets's unnormalised conditioning).

        Examples
        --------
        >>> from evidence import Frame, Mass
        >>> m = Mass.from_dict(Frame(["a", "b", "c"]), {"a": 0.2, ("b", "c"): 0.5, ("a", "b", "c"): 0.3})
        >>> m.condition(["a", "b"])
        m({a}=0.2, {b}=0.5, {a, b}=0.3)
        """
        c = self._frame.mask(subset)
        out = np.array(self._values, dtype=np.float64)
        size = self._frame.size
        lead = out.shape[:-1]
        for i in range(len(self._frame)):
            if not c >> i & 1:
                v = out.reshape(lead + (size >> (i + 1), 2, 1 << i))
                v[..., 0, :] += v[..., 1, :]
                v[..., 1, :] = 0.0
        if normalize:
            out = normalize_values(out, on_total_conflict, "Mass.condition")
        return Mass._wrap(self._frame, out)

    def normalize(self, *, on_total_conflict: str = "raise") -> Mass:
        """Dempster normalisation: ``m(∅) -> 0``, the rest rescaled to sum to 1.

        Undefined where ``m(∅) = 1`` (raise, or NaN rows with
        ``on_total_conflict="nan"``).
        """
        return Mass._wrap(self._frame, normalize_values(self._values, on_total_conflict, "Mass.normalize"))

    # -- export ------------------------------------------------------------------------
    def to_dict(self) -> dict[frozenset[str], float]:
        """The focal sets and their masses, ``{frozenset of names: mass}`` (unbatched only).

        Examples
        --------
        >>> from evidence import Frame, Mass
        >>> Mass.simple(Frame(["a", "b"]), "a", 0.25).to_dict() == {frozenset({"a"}): 0.25, frozenset({"a", "b"}): 0.75}
        True
        """
        self._require_single("to_dict")
        return {self._frame.subset(a): float(self._values[a])
                for a in self._focal_order(np.flatnonzero(self._values).tolist())}

    def to_sparse(self) -> Any:
        """This mass as an :class:`evidence.SparseMass`: its non-zero entries as focal slots (``from_dense``)."""
        if not _TO_SPARSE:     # evidence/__init__ imports evidence._sparse, which registers itself
            raise RuntimeError("Mass.to_sparse: evidence._sparse is not loaded; import evidence first.")
        return _TO_SPARSE[0](self)

    def focal_sets(self) -> list[frozenset[str]]:
        """The subsets with non-zero mass at some batch position, by size then frame order."""
        return [self._frame.subset(a) for a in self._focal_order(_fmt.focal_columns(self._values).tolist())]

    def is_bayesian(self) -> np.ndarray:
        """Whether every focal set is a singleton (``batch_shape`` bool)."""
        pc = _fmt.popcount(len(self._frame))
        return ~np.any(self._values[..., pc != 1] > 0, axis=-1)

    def is_dogmatic(self) -> np.ndarray:
        """Whether ``m(Ω) = 0`` (``batch_shape`` bool): some ``q(A)`` is then 0."""
        return self._values[..., self._frame.full] <= 0

    def allclose(self, other: Mass, *, rtol: float = 1e-9, atol: float = 1e-12) -> bool:
        """True if ``other`` is on the same frame and its values are close (broadcasting)."""
        if not isinstance(other, Mass):
            raise TypeError(f"Mass.allclose compares two masses. Got {type(other).__name__}.")
        if other._frame != self._frame:
            return False
        try:
            return bool(np.allclose(self._values, other._values, rtol=rtol, atol=atol))
        except ValueError:
            return False


def _batch_shape_arg(batch_shape: Any, owner: str) -> tuple[int, ...]:
    if isinstance(batch_shape, numbers.Integral):
        batch_shape = (int(batch_shape),)
    try:
        shape = tuple(int(s) for s in batch_shape)
    except TypeError:
        raise TypeError(
            f"The 'batch_shape' parameter of {owner} must be a tuple of ints. Got {batch_shape!r}.") from None
    if any(s < 0 for s in shape):
        raise ValueError(f"The 'batch_shape' parameter of {owner} must be non-negative. Got {shape}.")
    return shape


def _unit_interval(x: Any, param: str, owner: str) -> np.ndarray:
    arr = np.asarray(x, dtype=np.float64)
    bad = ~np.isfinite(arr) | (arr < 0) | (arr > 1)
    if np.any(bad):
        got = arr[tuple(np.argwhere(bad)[0])] if arr.ndim else arr
        raise ValueError(f"The {param!r} parameter of {owner} must lie in [0, 1]. Got {float(got)!r}.")
    return arr


def _function_array(frame: Frame, x: Any, param: str, owner: str) -> np.ndarray:
    if not isinstance(frame, Frame):
        raise TypeError(f"The 'frame' parameter of {owner} must be a Frame. Got {frame!r}.")
    arr = np.array(x, dtype=np.float64, copy=True)
    if arr.ndim == 0 or arr.shape[-1] != frame.size:
        raise InvalidMassError(
            f"The {param!r} parameter of {owner} must have shape batch_shape + ({frame.size},) "
            f"(one value per subset of {frame!r}). Got shape {arr.shape}.")
    if not np.all(np.isfinite(arr)):
        raise InvalidMassError(f"The {param!r} parameter of {owner} must be finite.")
    return arr


def _common_frame(masses: Sequence[Any], owner: str) -> Frame:
    for i, m in enumerate(masses):
        if not isinstance(m, Mass):
            raise TypeError(f"{owner}: item {i} must be an evidence.Mass. Got {type(m).__name__}.")
    frame = masses[0]._frame
    for i, m in enumerate(masses[1:], start=1):
        if m._frame is not frame and m._frame != frame:
            hint = (" (same hypotheses in another order: the bit order differs)"
                    if set(m.frame) == set(frame) else "")
            raise FrameMismatchError(
                f"{owner}: every mass must be on the same frame. Mass 0 is on {frame!r} but "
                f"mass {i} is on {m.frame!r}{hint}.")
    return frame

