"""Sensor dropout: which source is missing at which frame.

A dropout *mask* is a bool array of shape ``(*lead, T, n_sources)``, True =
dropped, with the sources in the order :class:`evidence.Fusion` was given
them. A dropped source contributes the vacuous mass (the neutral element of
the conjunctive rules), so fusion never branches on missing data.

A :class:`DropoutSchedule` describes dropout instead of listing it, and
builds the mask for any length, lead batch and source list:

- :meth:`DropoutSchedule.permanent` — a source is lost from a frame on;
- :meth:`DropoutSchedule.bursts` — random bursts with a long-run dropped
  fraction and a mean burst length (a two-state Gilbert–Elliott chain),
  reproducible from a seed;
- :meth:`DropoutSchedule.intervals` — given ``[start, stop)`` frame intervals.

Schedules combine with ``|`` (a frame is dropped if any part drops it).
:func:`dropout_mask` turns any accepted form (None, a mask, a per-source
mapping, a schedule) into the mask.

This module only describes dropout; :mod:`evidence.fusion` applies it.

References
----------
.. [1] E. N. Gilbert, "Capacity of a burst-noise channel", *Bell System
   Technical Journal* 39(5), 1960 (the two-state burst model).

Examples
--------
>>> s = DropoutSchedule.permanent("kinect", start=3) | DropoutSchedule.intervals("myo", [(0, 2)])
>>> dropout_mask(s, 5, ["myo", "kinect"]).astype(int).T.tolist()
[[1, 1, 0, 0, 0], [0, 0, 0, 1, 1]]
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

__all__ = ["DropoutSchedule", "dropout_mask"]


def _names(sources: Any) -> tuple[str, ...] | None:
    if sources is None:
        return None
    if isinstance(sources, str):
        return (sources,)
    out = tuple(sources)
    for s in out:
        if not isinstance(s, str):
            raise TypeError(f"The 'source' parameter of DropoutSchedule must be a source name, a list "
                            f"of names or None (all sources). Got {s!r} in {sources!r}.")
    return out


def _frame_index(value: Any, what: str) -> int:
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < 0:
        raise ValueError(f"The {what!r} parameter of DropoutSchedule must be a frame index (int >= 0). "
                         f"Got {value!r} instead.")
    return int(value)


@dataclass(frozen=True)
class _Part:
    kind: str
    sources: tuple[str, ...] | None
    params: tuple[Any, ...]


class DropoutSchedule:
    """A reproducible description of which sources drop out when.

    Build one with :meth:`permanent`, :meth:`bursts` or :meth:`intervals`;
    combine with ``|``; make the mask with :meth:`mask`. Immutable.

    Parameters
    ----------
    parts : tuple
        Internal; use the constructors.
    """

    __slots__ = ("_parts",)

    def __init__(self, parts: tuple[_Part, ...] = ()) -> None:
        object.__setattr__(self, "_parts", tuple(parts))

    def __setattr__(self, name: str, value: object) -> None:
        raise AttributeError("DropoutSchedule is immutable")

    def __reduce__(self) -> tuple[Any, ...]:
        return (DropoutSchedule, (self._parts,))

    def __eq__(self, other: object) -> bool:
        return isinstance(other, DropoutSchedule) and self._parts == other._parts

    def __hash__(self) -> int:
        return hash(self._parts)

    # -- constructors -----------------------------------------------------------
    @classmethod
    def permanent(cls, source: str | Sequence[str] | None, start: int) -> DropoutSchedule:
        """``source`` (a name, names, or None = all) is lost from frame ``start`` on."""
        return cls((_Part("permanent", _names(source), (_frame_index(start, "start"),)),))

    @classmethod
    def intervals(cls, source: str | Sequence[str] | None,
                  intervals: Iterable[tuple[int, int]]) -> DropoutSchedule:
        """``source`` is dropped on each half-open frame interval ``[start, stop)``."""
        ivs = []
        for iv in intervals:
            try:
                start, stop = iv
            except (TypeError, ValueError):
                raise ValueError("The 'intervals' parameter of DropoutSchedule.intervals must be "
                                 f"(start, stop) pairs. Got {iv!r}.") from None
            start, stop = _frame_index(start, "start"), _frame_index(stop, "stop")
            if stop < start:
                raise ValueError("The 'intervals' parameter of DropoutSchedule.intervals needs "
                                 f"start <= stop. Got ({start}, {stop}).")
            ivs.append((start, stop))
        return cls((_Part("intervals", _names(source), tuple(ivs)),))

    @classmethod
    def bursts(cls, source: str | Sequence[str] | None, rate: float, mean_length: float,
               seed: int | None = None) -> DropoutSchedule:
        """Random dropout bursts, independently per source and lead position.

        Parameters
        ----------
        source : str, sequence of str or None
            The source(s) affected; None = all.
        rate : float in [0, 1]
            Long-run fraction of frames dropped.
        mean_length : float >= 1
            Mean burst length in frames (burst lengths are geometric).
        seed : int, optional
            Seed of the random draw; overrides the ``seed`` of :meth:`mask`.
            With neither, every call draws afresh.

        Notes
        -----
        A two-state chain: from "present" a burst starts with probability
        ``p = rate / (mean_length (1 - rate))`` per frame, and a burst ends with
        probability ``1 / mean_length``, so the stationary dropped fraction is
        ``rate``. The first frame is drawn from the stationary distribution.
        ``p <= 1`` requires ``mean_length >= rate / (1 - rate)``.
        """
        if not isinstance(rate, (int, float, np.floating)) or not 0.0 <= float(rate) <= 1.0:
            raise ValueError("The 'rate' parameter of DropoutSchedule.bursts must be a fraction in [0, 1]. "
                             f"Got {rate!r} instead.")
        if not isinstance(mean_length, (int, float, np.floating)) or not float(mean_length) >= 1.0 \
                or not math.isfinite(float(mean_length)):
            raise ValueError("The 'mean_length' parameter of DropoutSchedule.bursts must be a finite "
                             f"number of frames >= 1. Got {mean_length!r} instead.")
        rate, mean_length = float(rate), float(mean_length)
        if rate < 1.0 and rate / (mean_length * (1.0 - rate)) > 1.0:
            raise ValueError(f"DropoutSchedule.bursts: a dropped fraction rate={rate} needs bursts of mean "
                             f"length >= rate/(1-rate) = {rate / (1 - rate):.3g} frames. "
                             f"Got mean_length={mean_length}.")
        if seed is not None and (isinstance(seed, bool) or not isinstance(seed, (int, np.integer))):
            raise TypeError(f"The 'seed' parameter of DropoutSchedule.bursts must be an int or None. Got {seed!r}.")
        return cls((_Part("bursts", _names(source), (rate, mean_length, seed)),))

    def __or__(self, other: DropoutSchedule) -> DropoutSchedule:
        if not isinstance(other, DropoutSchedule):
            return NotImplemented
        return DropoutSchedule(self._parts + other._parts)

    def __repr__(self) -> str:
        def one(p: _Part) -> str:
            src = "all" if p.sources is None else ",".join(p.sources)
            if p.kind == "permanent":
                return f"permanent({src} from {p.params[0]})"
            if p.kind == "intervals":
                return f"intervals({src} {list(p.params)})"
            return f"bursts({src} rate={p.params[0]:g} mean_length={p.params[1]:g} seed={p.params[2]})"
        return "DropoutSchedule(" + " | ".join(one(p) for p in self._parts) + ")"

    # -- the mask -----------------------------------------------------------------
    def mask(self, n_frames: int, sources: Sequence[str], lead: tuple[int, ...] = (),
             seed: int | None = None) -> np.ndarray:
        """The dropout mask, bool ``(*lead, n_frames, len(sources))``, True = dropped.

        Parameters
        ----------
        n_frames : int
            T, the number of frames.
        sources : sequence of str
            The source names, in fusion order. Every name a part mentions must
            be among them.
        lead : tuple of int
            Lead batch shape (e.g. ``(N,)`` segments); random parts draw
            independently per lead position.
        seed : int, optional
            Seed for random parts that have none of their own.
        """
        T = _frame_index(n_frames, "n_frames")
        names = list(sources)
        lead = tuple(int(s) for s in lead)
        out = np.zeros(lead + (T, len(names)), dtype=bool)
        for k, part in enumerate(self._parts):
            cols = list(range(len(names))) if part.sources is None else []
            for s in part.sources or ():
                if s not in names:
                    raise ValueError(f"DropoutSchedule names the source {s!r}, which is not among the "
                                     f"fused sources {names!r}.")
                cols.append(names.index(s))
            if not cols:
                continue
            if part.kind == "permanent":
                out[..., part.params[0]:, cols] = True
            elif part.kind == "intervals":
                for start, stop in part.params:
                    out[..., start:stop, cols] = True
            else:
                rate, mean_length, own_seed = part.params
                s = own_seed if own_seed is not None else seed
                ss = np.random.SeedSequence(None if s is None else [int(s), k])
                rng = np.random.default_rng(ss)
                n_series = int(np.prod(lead, dtype=int)) * len(cols)
                drawn = _gilbert(rng, n_series, T, rate, mean_length)
                drawn = drawn.reshape(lead + (len(cols), T))
                out[..., cols] |= np.moveaxis(drawn, -1, -2)
        return out


def _gilbert(rng: np.random.Generator, n_series: int, T: int, rate: float,
             mean_length: float) -> np.ndarray:
    """Bool ``(n_series, T)`` from the two-state burst chain, vectorised over runs."""
    if T == 0 or n_series == 0 or rate == 0.0:
        return np.zeros((n_series, T), dtype=bool)
    if rate == 1.0:
        return np.ones((n_series, T), dtype=bool)
    p_start = rate / (mean_length * (1.0 - rate))
    p_end = 1.0 / mean_length
    down0 = rng.random(n_series) < rate
    # alternate run lengths; draw in chunks until every series covers T frames
    mean_pair = 1.0 / p_start + mean_length
    k = max(4, 2 * int(math.ceil(T / mean_pair)) + 4)
    runs = np.empty((n_series, 0), dtype=np.int64)
    while True:
        # run j is a burst iff the series started in a burst xor j is odd
        j = np.arange(runs.shape[1], runs.shape[1] + k)
        is_down = down0[:, None] ^ (j % 2 == 1)[None, :]
        chunk = np.where(is_down, rng.geometric(p_end, (n_series, k)),
                         rng.geometric(p_start, (n_series, k)))
        runs = np.concatenate([runs, chunk], axis=1)
        if np.all(runs.sum(axis=1) >= T):
            break
    ends = np.cumsum(runs, axis=1)  # frame index where each run ends (exclusive)
    change = np.zeros((n_series, T + 1), dtype=np.int64)
    rows = np.broadcast_to(np.arange(n_series)[:, None], ends.shape)
    inside = ends < T
    np.add.at(change, (rows[inside], ends[inside]), 1)
    state = (down0[:, None].astype(np.int64) + np.cumsum(change[:, :T], axis=1)) % 2
    return state.astype(bool)


def dropout_mask(dropout: Any, n_frames: int, sources: Sequence[str], lead: tuple[int, ...] = (),
                 seed: int | None = None) -> np.ndarray:
    """Any accepted form of dropout as the mask ``(*lead, n_frames, len(sources))``.

    Parameters
    ----------
    dropout : None, array-like of bool, mapping, or DropoutSchedule
        None: nothing dropped. An array: bool of shape ``(T, n_sources)`` or
        ``(*lead, T, n_sources)`` (broadcast over ``lead``). A mapping: source
        name -> bool ``(T,)`` or ``(*lead, T)`` (unnamed sources present). A
        schedule: :meth:`DropoutSchedule.mask`.
    n_frames : int
    sources : sequence of str
        Source names in fusion order.
    lead : tuple of int
    seed : int, optional
        For schedules with random parts.

    Returns
    -------
    ndarray of bool, shape ``(*lead, n_frames, len(sources))``, writable.

    Raises
    ------
    ValueError, TypeError
        Wrong dtype or shape (the message gives both), or an unknown name.
    """
    names = list(sources)
    lead = tuple(int(s) for s in lead)
    shape = lead + (int(n_frames), len(names))
    if dropout is None:
        return np.zeros(shape, dtype=bool)
    if isinstance(dropout, DropoutSchedule):
        return dropout.mask(n_frames, names, lead, seed=seed)
    if isinstance(dropout, Mapping):
        out = np.zeros(shape, dtype=bool)
        for name, m in dropout.items():
            if name not in names:
                raise ValueError(f"The 'dropout' mapping names the source {name!r}, which is not among "
                                 f"the fused sources {names!r}.")
            arr = np.asarray(m)
            if arr.dtype != bool:
                raise TypeError(f"The 'dropout' entry for {name!r} must be a bool array (True = dropped). "
                                f"Got dtype {arr.dtype}.")
            try:
                out[..., names.index(name)] = np.broadcast_to(arr, shape[:-1])
            except ValueError:
                raise ValueError(f"The 'dropout' entry for {name!r} must have shape (T,) or (*lead, T) = "
                                 f"{shape[:-1]}. Got {arr.shape}.") from None
        return out
    arr = np.asarray(dropout)
    if arr.dtype != bool:
        raise TypeError(f"The 'dropout' mask must be a bool array (True = dropped) of shape "
                        f"(T, n_sources) or (*lead, T, n_sources) = {shape}. Got dtype {arr.dtype}.")
    if arr.ndim < 2 or arr.shape[-2:] != shape[-2:]:
        raise ValueError(f"The 'dropout' mask must have shape (T, n_sources) = {shape[-2:]} or "
                         f"(*lead, T, n_sources) = {shape}, sources in the order {names!r}. "
                         f"Got shape {arr.shape}.")
    try:
        return np.array(np.broadcast_to(arr, shape))
    except ValueError:
        raise ValueError(f"The 'dropout' mask must have shape (T, n_sources) = {shape[-2:]} or "
                         f"(*lead, T, n_sources) = {shape}. Got shape {arr.shape}.") from None
