"""Framed recordings: whole recordings at one frame rate, with their events, as one ``.npz``.

The continuous task (``earlyturn detect``) reads whole recordings, not
segments. They come either as a dataset directory written by ``earlyturn
simulate`` (XDF + events tables, framed here by
:func:`~earlyturn.data.framing.align`) or as a *recordings file*, an ``.npz``
any lab can write with numpy alone. Both become one in-memory
:class:`FramedRecordings` (:func:`open_recordings`).

==================  =================  =======================================================
key                 shape, dtype       meaning
==================  =================  =======================================================
``X``               (R, T_max, C) f4   frames x channels; NaN after ``lengths[r]`` frames, and
                                       NaN inside a recording where a channel is missing
``lengths``         (R,) int           frames of each recording, ``1 <= lengths[r] <= T_max``
``recording``       (R,) str           unique, non-empty name of each recording
``subject``         (R,) str or int    who; leave-one-subject-out groups by it
``channels``        (C,) str           unique, non-empty channel names
``sensors``         (C,) str           the sensor of each channel
``frame_rate``      () float           frames per second the recordings are framed at
``classes``         (k,) str           class names, ``k >= 2``; ``classes[0]`` the background
``event_recording`` (E,) int           the row of ``X`` an event is in, ``0 <= . < R``
``event_onset``     (E,) int           first frame of the event
``event_offset``    (E,) int           end frame, exclusive: ``onset < offset <= lengths[r]``
``event_label``     (E,) int           its class, ``1 .. k-1``
==================  =================  =======================================================

An optional ``format`` key (``'earlyturn.recordings/1'``, written by
:meth:`FramedRecordings.save`) marks the version. Strings are unicode
arrays; the file loads with ``allow_pickle=False``.

Rules, each checked with a :class:`~earlyturn.data.RecordingsError` that
names the file and the key or the event:

- every frame of a recording outside its events is background (label 0);
  events of one recording do not overlap (they may abut: an offset equal to
  the next onset);
- an event lies inside its recording and has a label of ``1 .. k-1``;
- values are finite or NaN (a missing channel in a frame; a sensor whose
  channels are all NaN is a dropout of that sensor); ``±inf`` is refused, and
  the padding after ``lengths[r]`` must be NaN.

Documented behaviour, not errors:

- **a recording without events** is allowed: all of it is background, so it
  counts for false alarms and contributes background to training;
- **a subject with one recording** is allowed: leave-one-subject-out holds
  out subjects, so that subject is a fold with one test recording;
- **a class without events** is allowed (``classes`` names what a label
  *may* be); it gets no training segments.

Events are kept sorted by (recording, onset); the arrays of a loaded file
are in that order.

:func:`cut_segments` turns recordings into the training segments of the
segment-based models (:class:`predictors.segments.Segments`): each event a
segment with its label, and background segments sampled, seeded, from
outside the events with lengths drawn from the events' lengths.
:func:`toy_recordings` is a small deterministic generator for tests and
examples.

Examples
--------
>>> recs = toy_recordings(subjects=2, per_subject=2, seed=0)
>>> recs                                             # doctest: +ELLIPSIS
FramedRecordings(R=4, T_max=..., C=4, frame_rate=20.0, classes=['background', 'a', 'b'], events=..., subjects=2)
>>> labels = recs.frame_labels()                     # 0 background, 1.. in events, -1 padding
>>> int(labels[0, recs.event_onset[0]]) == int(recs.event_label[0])
True
>>> seg = cut_segments(recs, seed=0)
>>> sorted(seg.classes.tolist())
[0, 1, 2]
"""

from __future__ import annotations

import math
import os
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from evidence.files import atomic_write

from ._errors import RecordingsError
from .framing import FRAME_RATE, event_frames, hold_fill

if TYPE_CHECKING:  # pragma: no cover
    from predictors.segments import Segments

    from .dataset import Dataset

__all__ = ["KEYS", "FORMAT", "FramedRecordings", "load_recordings", "save_recordings",
           "recordings_from_dataset", "open_recordings", "cut_segments", "toy_recordings"]

#: The keys of a recordings file, in the order they are documented.
KEYS: tuple[str, ...] = ("X", "lengths", "recording", "subject", "channels", "sensors",
                         "frame_rate", "classes", "event_recording", "event_onset",
                         "event_offset", "event_label")

#: Value of the optional ``format`` key written by :meth:`FramedRecordings.save`.
FORMAT = "earlyturn.recordings/1"

_EVENT_KEYS = ("event_recording", "event_onset", "event_offset", "event_label")
_F32_MAX = float(np.finfo(np.float32).max)


def _describe(value: Any) -> str:
    arr = np.asarray(value)
    return f"an array of shape {arr.shape} and dtype {arr.dtype}"


def _readonly(arr: np.ndarray) -> np.ndarray:
    arr.setflags(write=False)
    return arr


def _ints(value: Any, key: str, n: int | None, path: str | None) -> np.ndarray:
    try:
        arr = np.asarray(value)
    except Exception as exc:  # a ragged list and the like
        raise RecordingsError(path, f"key {key!r}", f"must be an integer array; got "
                              f"{type(value).__name__} ({exc})") from None
    if arr.ndim != 1 or (n is not None and arr.shape[0] != n):
        want = f"({n},)" if n is not None else "(E,)"
        raise RecordingsError(path, f"key {key!r}", f"must have shape {want}; got "
                              f"{_describe(arr)}")
    if arr.size == 0:
        return np.zeros(0, dtype=np.int64)
    if arr.dtype.kind == "b" or arr.dtype.kind not in "iuf":
        raise RecordingsError(path, f"key {key!r}", f"must hold integers; got dtype {arr.dtype}")
    if arr.dtype.kind == "f":
        bad = ~np.isfinite(arr) | (arr != np.round(arr)) | (np.abs(arr) >= 2.0**62)
        if bad.any():
            i = int(np.flatnonzero(bad)[0])
            raise RecordingsError(path, f"key {key!r}", f"must hold integers; got "
                                  f"{arr[i].item()!r} at index {i}")
    elif arr.dtype.kind == "u" and (arr > np.iinfo(np.int64).max).any():
        i = int(np.flatnonzero(arr > np.iinfo(np.int64).max)[0])
        raise RecordingsError(path, f"key {key!r}", f"must hold 64-bit integers; got "
                              f"{arr[i].item()!r} at index {i}")
    return arr.astype(np.int64)


def _strs(value: Any, key: str, n: int | None, path: str | None, *, allow_int: bool = False,
          unique: bool = False) -> np.ndarray:
    arr = np.asarray(value)
    if arr.ndim != 1 or (n is not None and arr.shape[0] != n):
        want = f"({n},)" if n is not None else "(k,)"
        raise RecordingsError(path, f"key {key!r}", f"must have shape {want}; got "
                              f"{_describe(arr)}")
    if allow_int and arr.dtype.kind in "iu" and arr.size:
        return arr.astype(np.int64)
    if arr.dtype.kind == "O" and all(isinstance(v, str) for v in arr):
        arr = arr.astype(str) if arr.size else np.zeros(0, dtype="<U1")
    elif (arr.dtype.kind == "O" and allow_int and arr.size
          and all(isinstance(v, (int, np.integer)) and not isinstance(v, bool) for v in arr)):
        return arr.astype(np.int64)
    if arr.dtype.kind != "U":
        want = "strings or integers" if allow_int else "strings"
        raise RecordingsError(path, f"key {key!r}", f"must hold {want} (a unicode array); got "
                              f"dtype {arr.dtype}")
    empty = np.flatnonzero(np.char.str_len(arr) == 0) if arr.size else []
    if len(empty):
        raise RecordingsError(path, f"key {key!r}", f"names must be non-empty; got '' at index "
                              f"{int(empty[0])}")
    if unique:
        uniq, counts = np.unique(arr, return_counts=True)
        if (counts > 1).any():
            raise RecordingsError(path, f"key {key!r}", f"names must be unique; got duplicates "
                                  f"{[str(u) for u in uniq[counts > 1]]}")
    return arr


@dataclass(frozen=True, eq=False, repr=False)
class FramedRecordings:
    """Whole recordings framed at one rate, with their events (the recordings ``.npz``).

    Fields are the keys of the file (see the module docstring for the table);
    every one is validated and stored as a private read-only array, events
    sorted by (recording, onset). Operations return new objects.

    Parameters
    ----------
    X : array_like, shape (R, T_max, C)
        Stored as float32; NaN after each recording's length and where a
        channel is missing.
    lengths : array_like of int, shape (R,)
    recording : array_like of str, shape (R,)
    subject : array_like of str or int, shape (R,)
    channels, sensors : array_like of str, shape (C,)
    frame_rate : float
    classes : array_like of str, shape (k,)
        ``classes[0]`` is the background.
    event_recording, event_onset, event_offset, event_label : array_like of int, shape (E,)
    path : str, optional
        The file the arrays came from (named in error messages).

    Raises
    ------
    RecordingsError
        Naming the file (when there is one), the key or the event, what was
        expected and what came.
    """

    X: np.ndarray
    lengths: np.ndarray
    recording: np.ndarray
    subject: np.ndarray
    channels: np.ndarray
    sensors: np.ndarray
    frame_rate: float
    classes: np.ndarray
    event_recording: np.ndarray
    event_onset: np.ndarray
    event_offset: np.ndarray
    event_label: np.ndarray
    path: str | None = field(default=None, compare=False)

    def __post_init__(self) -> None:
        path = None if self.path is None else os.fspath(self.path)
        object.__setattr__(self, "path", path)
        set_ = object.__setattr__
        X = np.asarray(self.X)
        if X.ndim != 3:
            raise RecordingsError(path, "key 'X'", f"must have shape (R, T_max, C); got "
                                  f"{_describe(X)}")
        if X.dtype.kind not in "fiu":
            raise RecordingsError(path, "key 'X'", f"must hold numbers; got dtype {X.dtype}")
        R, T_max, C = X.shape
        if R < 1 or T_max < 1 or C < 1:
            raise RecordingsError(path, "key 'X'", f"must hold at least one recording, frame "
                                  f"and channel; got shape {X.shape}")
        with np.errstate(over="ignore", invalid="ignore"):
            X32 = X.astype(np.float32)
            inf = np.isinf(X) | (np.isfinite(X) & (np.abs(X) > _F32_MAX))
        if inf.any():
            r, t, c = (int(v) for v in np.argwhere(inf)[0])
            raise RecordingsError(path, "key 'X'", f"values must be finite and fit float32 (NaN "
                                  f"for a missing value); got {X[r, t, c].item()!r} in recording "
                                  f"{r} at frame {t}, channel {c}")
        lengths = _ints(self.lengths, "lengths", R, path)
        out = (lengths < 1) | (lengths > T_max)
        if out.any():
            r = int(np.flatnonzero(out)[0])
            raise RecordingsError(path, "key 'lengths'", f"must lie in [1, T_max={T_max}]; got "
                                  f"{int(lengths[r])} for recording {r}")
        pad = np.arange(T_max)[None, :] >= lengths[:, None]
        bad_pad = pad[:, :, None] & ~np.isnan(X32)
        if bad_pad.any():
            r, t, _ = (int(v) for v in np.argwhere(bad_pad)[0])
            raise RecordingsError(path, "key 'X'", f"must be NaN after each recording's length "
                                  f"(padding); recording {r} has lengths[{r}]={int(lengths[r])} "
                                  f"but a value at frame {t}: is 'lengths' right?")
        recording = _strs(self.recording, "recording", R, path, unique=True)
        subject = _strs(self.subject, "subject", R, path, allow_int=True)
        channels = _strs(self.channels, "channels", C, path, unique=True)
        sensors = _strs(self.sensors, "sensors", C, path)
        try:
            rate = float(np.asarray(self.frame_rate).item())
        except (TypeError, ValueError):
            raise RecordingsError(path, "key 'frame_rate'", f"must be one positive number; got "
                                  f"{_describe(self.frame_rate)}") from None
        if not math.isfinite(rate) or rate <= 0:
            raise RecordingsError(path, "key 'frame_rate'", f"must be a positive, finite number "
                                  f"of frames per second; got {rate}")
        classes = _strs(self.classes, "classes", None, path, unique=True)
        if classes.shape[0] < 2:
            raise RecordingsError(path, "key 'classes'", f"must name at least two classes (the "
                                  f"background first, then the events'); got "
                                  f"{classes.tolist()}")
        ev = {k: _ints(getattr(self, k), k, None, path) for k in _EVENT_KEYS}
        sizes = {k: v.shape[0] for k, v in ev.items()}
        if len(set(sizes.values())) != 1:
            raise RecordingsError(path, "events", f"event_recording, event_onset, event_offset "
                                  f"and event_label must have one length; got {sizes}")
        rec, on, off, lab = (ev[k] for k in _EVENT_KEYS)
        self._check_events(path, rec, on, off, lab, lengths, recording, classes)
        order = np.lexsort((on, rec))
        rec, on, off, lab = rec[order], on[order], off[order], lab[order]
        clash = np.flatnonzero((rec[1:] == rec[:-1]) & (on[1:] < off[:-1]))
        if clash.size:
            i = int(clash[0])
            a, b = int(order[i]), int(order[i + 1])
            raise RecordingsError(path, f"events {a} and {b}", f"overlap in recording "
                                  f"{str(recording[rec[i]])!r}: frames [{on[i]}, {off[i]}) and "
                                  f"[{on[i + 1]}, {off[i + 1]}); events of one recording must "
                                  f"not overlap (every frame has one label)")
        set_(self, "X", _readonly(X32))
        for name, arr in (("lengths", lengths), ("recording", recording), ("subject", subject),
                          ("channels", channels), ("sensors", sensors), ("classes", classes),
                          ("event_recording", rec), ("event_onset", on),
                          ("event_offset", off), ("event_label", lab)):
            set_(self, name, _readonly(np.array(arr, copy=True)))
        set_(self, "frame_rate", rate)

    @staticmethod
    def _check_events(path: str | None, rec: np.ndarray, on: np.ndarray, off: np.ndarray,
                      lab: np.ndarray, lengths: np.ndarray, names: np.ndarray,
                      classes: np.ndarray) -> None:
        R, k = lengths.shape[0], classes.shape[0]
        bad = np.flatnonzero((rec < 0) | (rec >= R))
        if bad.size:
            i = int(bad[0])
            raise RecordingsError(path, f"event {i}", f"event_recording must be a row of X, "
                                  f"0 .. {R - 1}; got {int(rec[i])}")
        bad = np.flatnonzero((lab < 1) | (lab >= k))
        if bad.size:
            i = int(bad[0])
            raise RecordingsError(path, f"event {i}", f"unknown label {int(lab[i])} in recording "
                                  f"{str(names[rec[i]])!r}; event labels are 1 .. {k - 1} "
                                  f"(classes {classes.tolist()}, 0 the background)")
        bad = np.flatnonzero((on < 0) | (off <= on))
        if bad.size:
            i = int(bad[0])
            raise RecordingsError(path, f"event {i}", f"must have 0 <= event_onset < "
                                  f"event_offset (frames, offset exclusive); got onset "
                                  f"{int(on[i])}, offset {int(off[i])} in recording "
                                  f"{str(names[rec[i]])!r}")
        bad = np.flatnonzero(off > lengths[rec])
        if bad.size:
            i = int(bad[0])
            raise RecordingsError(path, f"event {i}", f"lies outside its recording "
                                  f"{str(names[rec[i]])!r}: frames [{int(on[i])}, {int(off[i])}) but "
                                  f"the recording has {int(lengths[rec[i]])} frames")

    # -- sizes ------------------------------------------------------------------------------
    @property
    def n_recordings(self) -> int:
        """Number of recordings ``R``."""
        return int(self.X.shape[0])

    def __len__(self) -> int:
        return self.n_recordings

    @property
    def max_length(self) -> int:
        """Padded length ``T_max`` in frames."""
        return int(self.X.shape[1])

    @property
    def n_channels(self) -> int:
        """Number of channels ``C``."""
        return int(self.X.shape[2])

    @property
    def n_classes(self) -> int:
        """Number of classes ``k`` (the background included)."""
        return int(self.classes.shape[0])

    @property
    def n_events(self) -> int:
        """Number of events ``E``."""
        return int(self.event_onset.shape[0])

    @property
    def subjects(self) -> tuple[Any, ...]:
        """Distinct subjects, sorted (the folds of leave-one-subject-out)."""
        return tuple(v.item() for v in np.unique(self.subject))

    @property
    def sensor_names(self) -> tuple[str, ...]:
        """Distinct sensors, in the order their first channel appears."""
        return tuple(dict.fromkeys(self.sensors.tolist()))

    @property
    def event_lengths(self) -> np.ndarray:
        """``event_offset - event_onset``, frames, shape (E,)."""
        return self.event_offset - self.event_onset

    @property
    def events(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """``(event_recording, event_onset, event_offset, event_label)``, the ``events``
        argument of :func:`predictors.evaluation.event_metrics`."""
        return self.event_recording, self.event_onset, self.event_offset, self.event_label

    def frames(self, r: int) -> np.ndarray:
        """The valid frames of recording ``r`` (a row index), shape ``(lengths[r], C)``."""
        r = self._row(r)
        return self.X[r, : int(self.lengths[r])]

    def _row(self, r: Any) -> int:
        if isinstance(r, bool) or not isinstance(r, (int, np.integer)) \
                or not -self.n_recordings <= r < self.n_recordings:
            raise RecordingsError(self.path, "recording row", f"must be an integer in "
                                  f"[0, {self.n_recordings}); got {r!r}")
        return int(r) % self.n_recordings

    def row_of(self, name: str) -> int:
        """The row of the recording called ``name``."""
        hits = np.flatnonzero(self.recording == name)
        if not hits.size:
            raise RecordingsError(self.path, "recording", f"no recording named {name!r}; have "
                                  f"{self.recording.tolist()}")
        return int(hits[0])

    # -- per-frame views -----------------------------------------------------------------------
    def _paint(self, values: np.ndarray) -> np.ndarray:
        # values (E,) painted over each event's frames; 0 elsewhere (events never overlap)
        R, T = self.n_recordings, self.max_length
        acc = np.zeros((R, T + 1), dtype=np.int64)
        np.add.at(acc, (self.event_recording, self.event_onset), values)
        np.add.at(acc, (self.event_recording, self.event_offset), -values)
        return np.cumsum(acc, axis=1)[:, :T]

    @property
    def valid(self) -> np.ndarray:
        """Frames inside each recording, bool, shape (R, T_max)."""
        return np.arange(self.max_length)[None, :] < self.lengths[:, None]

    def frame_labels(self) -> np.ndarray:
        """The class of every frame, int64, shape (R, T_max): the event's label inside an
        event, 0 (background) elsewhere in the recording, -1 in the padding."""
        out = self._paint(self.event_label)
        out[~self.valid] = -1
        return out

    def event_index(self) -> np.ndarray:
        """The event covering every frame (its index in the event arrays), -1 for none;
        int64, shape (R, T_max)."""
        return self._paint(np.arange(1, self.n_events + 1, dtype=np.int64)) - 1

    def background_frames(self) -> np.ndarray:
        """Frames outside every event, per recording, int64, shape (R,)."""
        inside = np.bincount(self.event_recording, weights=self.event_lengths,
                             minlength=self.n_recordings)
        return self.lengths - inside.astype(np.int64)

    def filled(self) -> np.ndarray:
        """``X`` with missing values held: each channel keeps its last value (causal), a
        leading gap takes the channel's first value, a channel that never delivered in a
        recording is 0; NaN padding kept. float32, shape (R, T_max, C)."""
        out = np.full(self.X.shape, np.nan, dtype=np.float32)
        for r in range(self.n_recordings):
            n = int(self.lengths[r])
            f, _ = hold_fill(self.X[r, :n])
            f, _ = hold_fill(f[::-1])
            out[r, :n] = np.nan_to_num(f[::-1], nan=0.0)
        return out

    # -- selections ---------------------------------------------------------------------------
    def subset(self, rows: Sequence[int] | np.ndarray) -> FramedRecordings:
        """The recordings at ``rows`` (integers, or a boolean mask of shape (R,)), in that
        order, with their events; trimmed to the longest of them."""
        idx = np.asarray(rows)
        if idx.dtype == bool:
            if idx.shape != (self.n_recordings,):
                raise RecordingsError(self.path, "subset", f"a boolean 'rows' must have shape "
                                      f"({self.n_recordings},); got {idx.shape}")
            idx = np.flatnonzero(idx)
        if idx.size == 0:
            raise RecordingsError(self.path, "subset", "'rows' must select at least one "
                                  "recording; got none")
        if idx.ndim != 1 or idx.dtype.kind not in "iu":
            raise RecordingsError(self.path, "subset", f"'rows' must be a 1-D integer or "
                                  f"boolean array; got {_describe(idx)}")
        if idx.min() < 0 or idx.max() >= self.n_recordings or np.unique(idx).size != idx.size:
            raise RecordingsError(self.path, "subset", f"'rows' must be distinct rows in "
                                  f"[0, {self.n_recordings}); got {idx.tolist()}")
        new_row = np.full(self.n_recordings, -1, dtype=np.int64)
        new_row[idx] = np.arange(idx.size)
        keep = new_row[self.event_recording] >= 0
        lengths = self.lengths[idx]
        return FramedRecordings(
            X=self.X[idx, : int(lengths.max())], lengths=lengths, recording=self.recording[idx],
            subject=self.subject[idx], channels=self.channels, sensors=self.sensors,
            frame_rate=self.frame_rate, classes=self.classes,
            event_recording=new_row[self.event_recording[keep]],
            event_onset=self.event_onset[keep], event_offset=self.event_offset[keep],
            event_label=self.event_label[keep])

    def select_channels(self, names: Sequence[str]) -> FramedRecordings:
        """The same recordings restricted to the channels ``names``, in that order."""
        names = [names] if isinstance(names, str) else list(names)
        lookup = {n: i for i, n in enumerate(self.channels.tolist())}
        missing = [n for n in names if n not in lookup]
        if missing or not names or len(set(names)) != len(names):
            raise RecordingsError(self.path, "channels", f"select_channels needs distinct known "
                                  f"channel names, at least one; got {names} (unknown: "
                                  f"{missing}; known: {self.channels.tolist()})")
        idx = np.array([lookup[n] for n in names])
        return FramedRecordings(
            X=self.X[:, :, idx], lengths=self.lengths, recording=self.recording,
            subject=self.subject, channels=self.channels[idx], sensors=self.sensors[idx],
            frame_rate=self.frame_rate, classes=self.classes,
            event_recording=self.event_recording, event_onset=self.event_onset,
            event_offset=self.event_offset, event_label=self.event_label)

    # -- summaries ----------------------------------------------------------------------------
    def summary(self) -> dict[str, Any]:
        """Counts and durations as plain, JSON-ready Python values."""
        el = self.event_lengths / self.frame_rate
        per_class = np.bincount(self.event_label, minlength=self.n_classes)
        subj, per_subject = np.unique(self.subject, return_counts=True)
        return {
            "n_recordings": self.n_recordings,
            "n_subjects": int(subj.size),
            "recordings_per_subject": {str(s.item()): int(c) for s, c in zip(subj, per_subject)},
            "frame_rate": self.frame_rate,
            "hours": float(self.lengths.sum() / self.frame_rate / 3600.0),
            "n_channels": self.n_channels,
            "sensors": list(self.sensor_names),
            "classes": self.classes.tolist(),
            "n_events": self.n_events,
            "events_per_class": {str(self.classes[j]): int(per_class[j])
                                 for j in range(1, self.n_classes)},
            "event_seconds": ({"min": float(el.min()), "median": float(np.median(el)),
                               "max": float(el.max())} if el.size else None),
            "background_minutes": float(self.background_frames().sum() / self.frame_rate / 60),
            "recordings_without_events": int((np.bincount(
                self.event_recording, minlength=self.n_recordings) == 0).sum()),
        }

    def __repr__(self) -> str:
        return (f"FramedRecordings(R={self.n_recordings}, T_max={self.max_length}, "
                f"C={self.n_channels}, frame_rate={self.frame_rate}, "
                f"classes={self.classes.tolist()}, events={self.n_events}, "
                f"subjects={len(self.subjects)})")

    def arrays(self) -> dict[str, np.ndarray]:
        """The file's keys as a dict of arrays (what :meth:`save` writes)."""
        return {k: (np.asarray(self.frame_rate) if k == "frame_rate" else getattr(self, k))
                for k in KEYS}

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, FramedRecordings):
            return NotImplemented
        if self.X.shape != other.X.shape or self.frame_rate != other.frame_rate:
            return False
        a, b = self.arrays(), other.arrays()
        return all(a[k].shape == b[k].shape and a[k].dtype.kind == b[k].dtype.kind
                   and np.array_equal(a[k], b[k], equal_nan=k == "X")
                   for k in KEYS if k != "frame_rate")

    __hash__ = None  # type: ignore[assignment]  # holds arrays; equality is by value

    def __setstate__(self, state: dict[str, Any]) -> None:
        # unpickled arrays (a worker process of run_folds) come back writeable: read-only again
        for key, value in state.items():
            if isinstance(value, np.ndarray) and value.flags.writeable:
                value.setflags(write=False)
            object.__setattr__(self, key, value)

    # -- files --------------------------------------------------------------------------------
    def save(self, path: str | os.PathLike[str], compress: bool = True) -> Path:
        """Write the recordings file ``path`` (``.npz``, as given), atomically.

        The bytes go to a temporary file beside ``path``, flushed to the disk and
        renamed over it (:func:`evidence.files.atomic_write`): a failed write
        leaves the old file, or none, and no temporary.
        """
        arrays = self.arrays()
        arrays["format"] = np.asarray(FORMAT)
        writer = np.savez_compressed if compress else np.savez
        return atomic_write(path, lambda fh: writer(fh, **arrays), fsync=True, parents=True)

    @classmethod
    def load(cls, path: str | os.PathLike[str]) -> FramedRecordings:
        """Read a recordings file (``numpy.load(allow_pickle=False)``) and validate it.

        Raises
        ------
        RecordingsError
            A missing or unreadable file, not an ``.npz``, a missing key, an
            object (pickled) array, a key that declares more data than the file
            holds, and every check of the format; naming the file and the key.
        """
        name = os.fspath(path)
        if not os.path.isfile(name):
            raise RecordingsError(name, "file", "does not exist (expected a recordings .npz)")
        try:
            with open(name, "rb") as fh:
                data = np.load(fh, allow_pickle=False)
                if not isinstance(data, np.lib.npyio.NpzFile):
                    raise RecordingsError(name, "file", "must be an .npz archive of the "
                                          f"documented keys {list(KEYS)}; got a single .npy array")
                with data:
                    fields = _read_keys(data, name)
        except RecordingsError:
            raise
        except Exception as exc:  # zipfile, zlib and numpy raise many kinds for a damaged file
            raise RecordingsError(name, "file", f"is not a readable .npz archive "
                                  f"({type(exc).__name__}: {' '.join(str(exc).split())})") \
                from None
        return cls(**fields, path=name)


def _read_keys(data: Any, name: str) -> dict[str, Any]:
    present = set(data.files)
    missing = [k for k in KEYS if k not in present]
    if missing:
        raise RecordingsError(name, f"key {missing[0]!r}", f"missing (all missing: {missing}); "
                              f"the file has {sorted(present)}")
    fields: dict[str, Any] = {}
    for key in (("format",) if "format" in present else ()) + KEYS:
        _check_member(data, key, name)
        try:
            fields[key] = data[key]
        except Exception as exc:  # a damaged member: bad CRC, bad deflate data
            raise RecordingsError(name, f"key {key!r}", f"cannot be read ({type(exc).__name__}: "
                                  f"{exc})") from None
    fmt = fields.pop("format", None)
    if fmt is not None and (fmt.dtype.kind != "U" or fmt.ndim != 0
                            or not str(fmt).startswith("earlyturn.recordings/")):
        raise RecordingsError(name, "key 'format'", f"must be {FORMAT!r}; got {fmt!r} (a "
                              f"segments file is read by predictors.segments.Segments.load)")
    return fields


def _check_member(data: Any, key: str, name: str) -> None:
    """Refuse an object dtype and a header that declares more bytes than are stored, before
    numpy allocates what the header declares."""
    zf = data.zip
    member = key + ".npy" if key + ".npy" in zf.namelist() else key
    try:
        stored = zf.getinfo(member).file_size
        with zf.open(member) as fh:
            version = np.lib.format.read_magic(fh)
            if version == (1, 0):
                shape, _, dtype = np.lib.format.read_array_header_1_0(fh)
            elif version == (2, 0):
                shape, _, dtype = np.lib.format.read_array_header_2_0(fh)
            else:
                return  # another .npy version: numpy's own reader decides
            available = stored - fh.tell()
    except Exception as exc:
        raise RecordingsError(name, f"key {key!r}", f"cannot be read ({type(exc).__name__}: "
                              f"{exc})") from None
    if dtype.hasobject:
        raise RecordingsError(name, f"key {key!r}", f"holds Python objects (dtype {dtype}), which "
                              f"are never unpickled; store strings as a unicode array")
    declared = dtype.itemsize * math.prod(shape)
    if declared > available:
        raise RecordingsError(name, f"key {key!r}", f"declares shape {shape} of dtype {dtype} "
                              f"({declared} bytes) but the file holds {max(available, 0)} bytes "
                              f"for it (truncated or corrupt)")


def load_recordings(path: str | os.PathLike[str]) -> FramedRecordings:
    """Read a recordings ``.npz`` (:meth:`FramedRecordings.load`)."""
    return FramedRecordings.load(path)


def save_recordings(path: str | os.PathLike[str], recordings: FramedRecordings,
                    compress: bool = True) -> Path:
    """Write ``recordings`` to ``path`` atomically (:meth:`FramedRecordings.save`)."""
    return recordings.save(path, compress=compress)


# ---------------------------------------------------------------------------------------------
# From a dataset directory
# ---------------------------------------------------------------------------------------------

_LABEL_BY = ("state", "instrument")


def _frame_one(options: tuple[float, bool], path: Path
               ) -> tuple[np.ndarray, list[tuple], tuple[str, ...], tuple[str, ...]]:
    from .framing import align
    from .recordings import read_recording

    rate, allow_missing = options
    al = align(read_recording(path, allow_missing=allow_missing), rate=rate)
    ev = al.events
    starts, stops = event_frames(ev, rate)
    rows = [(int(a), int(b), s, n) for a, b, s, n in zip(starts, stops, ev.state, ev.instrument)
            if s != "operating"]
    return al.frames, rows, al.channels, al.sensors


def recordings_from_dataset(dataset: str | os.PathLike[str] | Dataset, *,
                            rate: float | None = None, label_by: str = "state", n_jobs: int = 1,
                            progress: bool = False, allow_missing: bool = False
                            ) -> FramedRecordings:
    """Frame every recording of a dataset directory (``earlyturn simulate``'s layout).

    Each XDF recording is framed by timestamp at ``rate`` Hz exactly as
    ``earlyturn segment`` frames it (:func:`~earlyturn.data.framing.align`;
    missing values stay NaN, a dropout is a sensor's channels all NaN), and
    each non-operating row of its events table becomes an event, from frame
    ``round(onset * rate)`` to ``round((onset + duration) * rate)``
    (:func:`~earlyturn.data.framing.event_frames`), clipped to the recording
    (a row starting after its last frame is left out) and to the next event's
    onset, so rounding never makes two events overlap. Time that no row covers,
    and operating rows, are background.

    Parameters
    ----------
    dataset : path-like or Dataset
    rate : float, optional
        Frames per second; default the dataset description's ``frame_rate``
        (20 Hz for ours).
    label_by : {'state', 'instrument'}
        ``'state'``: classes ``('operating', 'requesting')``, every request
        label 1. ``'instrument'``: classes ``('operating', *instruments)``, the
        requested instrument (sorted names) as the label.
    n_jobs : int
        Processes reading and framing recordings (``predictors.parallel.run_folds``).
    progress : bool
        A progress bar over the recordings.
    allow_missing : bool
        Accept recordings that lack a stream (its channels are NaN throughout).

    Returns
    -------
    FramedRecordings
        Recording names ``sub-XX_run-N``, in the dataset's order; ``path`` the
        dataset directory.

    Raises
    ------
    DatasetError, XDFError, RecordingError, EventsError
        From reading the dataset.
    RecordingsError
        An unknown ``label_by``, a recording shorter than one frame.
    """
    from predictors.parallel import run_folds

    from ._errors import DatasetError
    from .dataset import Dataset, open_dataset
    from .recordings import STATES

    ds = dataset if isinstance(dataset, Dataset) else open_dataset(dataset)
    root = os.fspath(ds.root)
    if label_by not in _LABEL_BY:
        raise RecordingsError(root, "label_by", f"must be one of {_LABEL_BY}; got {label_by!r}")
    if rate is None:
        rate = float(ds.description.get("frame_rate", FRAME_RATE))
    if isinstance(rate, bool) or not isinstance(rate, (int, float)) or not math.isfinite(rate) \
            or rate <= 0:
        raise RecordingsError(root, "rate", f"must be a positive number of frames per second; "
                              f"got {rate!r}")
    if not len(ds):
        raise DatasetError(ds.root, "recordings", "the dataset has none (no "
                           "sub-XX/sub-XX_run-N_recording.xdf)")
    entries = list(ds)
    framed = run_folds(_frame_one, [e.path for e in entries], n_jobs=n_jobs,
                       shared=(float(rate), allow_missing), progress=progress,
                       label="framing recordings", transient=True)
    if label_by == "state":
        classes = list(STATES)
        label_of = {s: STATES.index(s) for s in STATES}
    else:
        instruments = sorted({row[3] for f in framed for row in f[1]})
        classes = [STATES[0], *instruments]
        label_of = {n: j + 1 for j, n in enumerate(instruments)}
    names = [e.path.name[: -len("_recording.xdf")] for e in entries]
    T = [f[0].shape[0] for f in framed]
    channels, sensors = framed[0][2], framed[0][3]
    for e, f in zip(entries, framed):
        if f[2] != channels:
            raise RecordingsError(os.fspath(e.path), "channels", f"framed to {list(f[2])}, but "
                                  f"the first recording to {list(channels)}")
    for name, t, e in zip(names, T, entries):
        if t < 1:
            raise RecordingsError(os.fspath(e.path), "duration", f"recording {name!r} is shorter "
                                  f"than one frame at {rate:g} Hz")
    X = np.full((len(entries), max(T), framed[0][0].shape[1]), np.nan, dtype=np.float32)
    ev_rec, ev_on, ev_off, ev_lab = [], [], [], []
    for r, ((frames, rows, _, _), t) in enumerate(zip(framed, T)):
        X[r, :t] = frames
        rows = sorted(rows)
        for j, (a, b, s, n) in enumerate(rows):
            if a >= t:
                continue
            b = min(b, t, rows[j + 1][0] if j + 1 < len(rows) else t)
            if b <= a:
                continue
            ev_rec.append(r), ev_on.append(a), ev_off.append(b)
            ev_lab.append(label_of[s] if label_by == "state" else label_of[n])
    return FramedRecordings(
        X=X, lengths=T, recording=np.array(names, dtype=str),
        subject=np.array([e.subject for e in entries], dtype=str),
        channels=np.array(channels, dtype=str), sensors=np.array(sensors, dtype=str),
        frame_rate=float(rate), classes=np.array(classes, dtype=str),
        event_recording=np.array(ev_rec, dtype=np.int64), event_onset=np.array(ev_on, np.int64),
        event_offset=np.array(ev_off, np.int64), event_label=np.array(ev_lab, np.int64),
        path=root)


def open_recordings(path: str | os.PathLike[str], **dataset_options: Any) -> FramedRecordings:
    """Either input of ``earlyturn detect`` as one object: a dataset directory
    (:func:`recordings_from_dataset`, with ``dataset_options``) or a recordings ``.npz``
    (:func:`load_recordings`; options are refused there)."""
    name = os.fspath(path)
    if os.path.isdir(name):
        return recordings_from_dataset(name, **dataset_options)
    if dataset_options:
        raise RecordingsError(name, "options", f"{sorted(dataset_options)} apply to a dataset "
                              f"directory only; a recordings file is already framed")
    if not os.path.exists(name):
        raise RecordingsError(name, "file", "does not exist: expected a dataset directory "
                              "(earlyturn simulate) or a recordings .npz")
    return load_recordings(name)


# ---------------------------------------------------------------------------------------------
# Training segments
# ---------------------------------------------------------------------------------------------


def _background_runs(recs: FramedRecordings) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(row, start, stop) of every stretch of background frames, in (row, start) order."""
    R = recs.n_recordings
    rows = np.arange(R, dtype=np.int64)
    s_rec = np.concatenate([rows, recs.event_recording])
    s_val = np.concatenate([np.zeros(R, dtype=np.int64), recs.event_offset])
    e_rec = np.concatenate([recs.event_recording, rows])
    e_val = np.concatenate([recs.event_onset, recs.lengths])
    so, eo = np.lexsort((s_val, s_rec)), np.lexsort((e_val, e_rec))
    row, start, stop = s_rec[so], s_val[so], e_val[eo]
    keep = stop > start
    return row[keep], start[keep], stop[keep]


def _check_ratio(value: Any, name: str) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float, np.integer, np.floating)) \
            or not math.isfinite(value) or value < 0:
        raise RecordingsError(None, name, f"cut_segments: must be a finite number >= 0; got "
                              f"{value!r}")
    return float(value)


def cut_segments(recordings: FramedRecordings, *, background_ratio: float = 1.0,
                 n_background: int | None = None, background_lengths: Any = None,
                 seed: int | np.random.Generator | None = 0, return_origin: bool = False
                 ) -> Segments | tuple[Segments, np.ndarray, np.ndarray]:
    """Training segments from whole recordings: every event, and sampled background.

    - Every event is one segment with the event's label, its frames
      ``[onset, offset)``.
    - ``n_background`` background segments (default
      ``round(background_ratio * E)``), label 0. Each one's length is drawn
      from ``background_lengths`` (default the events' lengths), leaving out
      lengths no background stretch can hold; its position uniformly among all
      the places, over all recordings, where that many frames lie outside every
      event. Draws are independent: two background segments may overlap.
      Recordings without events take part (all their frames are background).
    - Missing values are held first (:meth:`FramedRecordings.filled`), as the
      segments file must be finite.

    Parameters
    ----------
    recordings : FramedRecordings
    background_ratio : float
        Background segments per event (1.0).
    n_background : int, optional
        Their number, instead of the ratio.
    background_lengths : array_like of int, optional
        Lengths (frames) to draw from; needed when there are no events.
    seed : int or numpy.random.Generator or None
        The draws are a function of it (0).
    return_origin : bool
        Also return, per segment, the recording row and the start frame.

    Returns
    -------
    Segments or (Segments, rows, starts)
        Ordered by recording, then start frame. ``y`` the label (0
        background), ``subject`` the recording's, ``trial`` the recording's
        rank among its subject's recordings (0-based, row order),
        ``instrument`` the class name of an event segment (``''`` for
        background), ``channels``, ``sensors`` and ``frame_rate`` the
        recordings'.

    Raises
    ------
    RecordingsError
        Bad counts or lengths, nothing to draw lengths from, no background
        stretch long enough for any of them, no segment at all.
    """
    from predictors.segments import Segments

    recs = recordings
    if not isinstance(recs, FramedRecordings):
        raise RecordingsError(None, "recordings", f"cut_segments: must be FramedRecordings; got "
                              f"{type(recs).__name__}")
    ratio = _check_ratio(background_ratio, "background_ratio")
    if n_background is None:
        n_bg = int(round(ratio * recs.n_events))
    elif isinstance(n_background, bool) or not isinstance(n_background, (int, np.integer)) \
            or n_background < 0:
        raise RecordingsError(recs.path, "n_background", f"cut_segments: must be an integer "
                              f">= 0 or None; got {n_background!r}")
    else:
        n_bg = int(n_background)
    if background_lengths is None:
        pool = recs.event_lengths
        pool_name = "the events' lengths"
    else:
        pool = _ints(np.atleast_1d(background_lengths), "background_lengths", None, recs.path)
        pool_name = "background_lengths"
        if (pool < 1).any():
            raise RecordingsError(recs.path, "background_lengths", f"cut_segments: lengths must "
                                  f"be >= 1 frame; got {pool.tolist()}")
    rng = seed if isinstance(seed, np.random.Generator) else np.random.default_rng(seed)
    ev_rows, ev_starts, ev_lengths = recs.event_recording, recs.event_onset, recs.event_lengths
    bg_rows = bg_starts = bg_lengths = np.zeros(0, dtype=np.int64)
    if n_bg:
        run_row, run_start, run_stop = _background_runs(recs)
        longest = int((run_stop - run_start).max()) if run_row.size else 0
        fit = pool[pool <= longest]
        if not pool.size:
            raise RecordingsError(recs.path, "background_lengths", "cut_segments: there are no "
                                  "events to draw background lengths from; pass "
                                  "background_lengths (or n_background=0)")
        if not fit.size:
            raise RecordingsError(recs.path, "background", f"cut_segments: no stretch of "
                                  f"background is as long as any of {pool_name} (shortest "
                                  f"{int(pool.min())} frames; longest background stretch "
                                  f"{longest} frames)")
        bg_lengths = rng.choice(fit, size=n_bg)
        bg_rows = np.empty(n_bg, dtype=np.int64)
        bg_starts = np.empty(n_bg, dtype=np.int64)
        run_len = run_stop - run_start
        for L in np.unique(bg_lengths):
            which = np.flatnonzero(bg_lengths == L)
            places = np.maximum(run_len - L + 1, 0)
            cum = np.cumsum(places)
            u = rng.integers(0, int(cum[-1]), size=which.size)
            j = np.searchsorted(cum, u, side="right")
            bg_rows[which] = run_row[j]
            bg_starts[which] = run_start[j] + u - (cum[j] - places[j])
    rows = np.concatenate([ev_rows, bg_rows])
    starts = np.concatenate([ev_starts, bg_starts])
    lengths = np.concatenate([ev_lengths, bg_lengths]).astype(np.int64)
    y = np.concatenate([recs.event_label, np.zeros(bg_rows.size, dtype=np.int64)])
    if not rows.size:
        raise RecordingsError(recs.path, "segments", "cut_segments: no events and no "
                              "background segments asked for: nothing to cut (recordings "
                              "without events give background with n_background and "
                              "background_lengths)")
    order = np.lexsort((y, starts, rows))
    rows, starts, lengths, y = rows[order], starts[order], lengths[order], y[order]
    filled = recs.filled()
    L_max = int(lengths.max())
    X = np.full((rows.size, L_max, recs.n_channels), np.nan, dtype=np.float32)
    for i in range(rows.size):  # one copy per segment; the arrays are ragged
        X[i, : lengths[i]] = filled[rows[i], starts[i]: starts[i] + lengths[i]]
    _, subj_index = np.unique(recs.subject, return_inverse=True)
    rank = np.zeros(recs.n_recordings, dtype=np.int64)
    for s in np.unique(subj_index):
        mine = np.flatnonzero(subj_index == s)
        rank[mine] = np.arange(mine.size)
    seg = Segments(X=X, lengths=lengths, y=y, subject=recs.subject[rows], trial=rank[rows],
                   instrument=np.where(y > 0, recs.classes[y], ""), channels=recs.channels,
                   sensors=recs.sensors, frame_rate=recs.frame_rate)
    return (seg, rows, starts) if return_origin else seg


# ---------------------------------------------------------------------------------------------
# A small deterministic generator
# ---------------------------------------------------------------------------------------------


def toy_recordings(subjects: int = 3, per_subject: int = 2, *, seconds: tuple[float, float] =
                   (40.0, 60.0), frame_rate: float = 20.0, channels: int = 4, sensors: int = 2,
                   classes: Sequence[str] = ("background", "a", "b"),
                   event_seconds: tuple[float, float] = (1.5, 4.0),
                   gap_seconds: tuple[float, float] = (3.0, 8.0), amplitude: float = 2.0,
                   noise: float = 0.5, missing: float = 0.0, seed: int = 0) -> FramedRecordings:
    """Small synthetic recordings with events on some channels, for tests and examples.

    Each recording lasts a uniform draw from ``seconds``; events alternate with
    background gaps (durations uniform in ``event_seconds`` and
    ``gap_seconds``), labels drawn uniformly from ``1 .. k-1``. The signal is
    Gaussian noise (``noise``) around a per-subject, per-channel level; an
    event of label ``l`` adds a ramp rising from 0 to ``amplitude`` over the
    event on channel ``(l - 1) % channels`` (so its first frames look like
    background), the other channels carry nothing of it. Channels are split
    evenly among ``sensors`` sensors (``s0``, ``s1``, ...). With ``missing``
    > 0, that fraction of the frames have one sensor's channels NaN (a
    dropout). Subjects are ``sub-01`` ...; a function of ``seed`` alone.
    """
    if subjects < 1 or per_subject < 1 or channels < 1 or not 1 <= sensors <= channels:
        raise RecordingsError(None, "toy_recordings", f"needs subjects, per_subject, channels "
                              f">= 1 and 1 <= sensors <= channels; got {subjects}, {per_subject}, "
                              f"{channels}, {sensors}")
    rng = np.random.default_rng(seed)
    k = len(classes)
    R = subjects * per_subject
    T = [int(round(rng.uniform(*seconds) * frame_rate)) for _ in range(R)]
    X = np.full((R, max(T), channels), np.nan, dtype=np.float32)
    sensor_of = np.minimum(np.arange(channels) * sensors // channels, sensors - 1)
    ev: list[tuple[int, int, int, int]] = []
    for r in range(R):
        level = np.random.default_rng([seed, r // per_subject]).normal(0, 1, channels)
        x = level + noise * rng.standard_normal((T[r], channels))
        t = int(round(rng.uniform(*gap_seconds) * frame_rate))
        while True:
            n = max(int(round(rng.uniform(*event_seconds) * frame_rate)), 1)
            if t + n > T[r]:
                break
            lab = int(rng.integers(1, k))
            x[t:t + n, (lab - 1) % channels] += amplitude * np.arange(1, n + 1) / n
            ev.append((r, t, t + n, lab))
            t += n + int(round(rng.uniform(*gap_seconds) * frame_rate))
        if missing > 0:
            drop = rng.random(T[r]) < missing
            s = rng.integers(0, sensors, T[r])
            x[drop[:, None] & (sensor_of[None, :] == s[:, None])] = np.nan
        X[r, : T[r]] = x
    e = np.array(ev, dtype=np.int64).reshape(-1, 4)
    return FramedRecordings(
        X=X, lengths=T,
        recording=np.array([f"sub-{r // per_subject + 1:02d}_run-{r % per_subject + 1}"
                            for r in range(R)]),
        subject=np.array([f"sub-{r // per_subject + 1:02d}" for r in range(R)]),
        channels=np.array([f"s{sensor_of[c]}.ch{c}" for c in range(channels)]),
        sensors=np.array([f"s{sensor_of[c]}" for c in range(channels)]),
        frame_rate=float(frame_rate), classes=np.array(list(classes), dtype=str),
        event_recording=e[:, 0], event_onset=e[:, 1], event_offset=e[:, 2], event_label=e[:, 3])
