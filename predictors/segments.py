"""The segments file: the paper's set {X_i, y_i} as one ``.npz`` that loads without pickle.

A :class:`Segments` holds ``N`` variable-length multichannel segments, padded
with NaN to a common length, with one label and its bookkeeping per segment.
It is the only thing the evaluation (:mod:`predictors.evaluation`) reads, so a
lab can bring its own data by writing these arrays and nothing else.

==============  ==================  ========================================================
key             shape, dtype        meaning
==============  ==================  ========================================================
``X``           (N, L_max, C) f4    frames x channels; NaN after ``lengths[i]`` frames
``lengths``     (N,) int            valid frames of each segment, ``1 <= L_i <= L_max``
``y``           (N,) int            class label ``0 .. K-1``: ``classes[y]`` (1 requesting, 0
                                    operating when ``classes`` is absent)
``subject``     (N,) str or int     who; the default grouping of leave-one-subject-out
``trial``       (N,) int            which recording of that subject
``instrument``  (N,) str            requested instrument, ``''`` for operating segments
``channels``    (C,) str            unique channel names, e.g. ``'epoc.gyro_y'``
``sensors``     (C,) str            the sensor each channel comes from, e.g. ``'epoc'``
``frame_rate``  () float            frames per second (20.0 in the paper)
``classes``     (K,) str            optional: the class names, ``y = i`` means ``classes[i]``;
                                    ``classes[0]`` is the background (no event) class
``onset``       (N,) int            optional: each segment's first frame in its recording
==============  ==================  ========================================================

Without ``classes`` the labels are the paper's two, ``0`` operating and ``1``
requesting; a file whose labels go beyond 1 without naming them gets the
names ``class_0 .. class_{K-1}`` (``class_0`` the background).
:attr:`Segments.hypotheses` is the resolved list either way. With
``classes``, every label must name one of them (a class may have no segment:
a subset keeps the names of the whole).

Strings are stored as NumPy unicode arrays (``<U``), never as object arrays,
so :func:`numpy.load` with ``allow_pickle=False`` reads the file. The valid part
of every segment must be finite (a recorded dropout is bridged before
segmenting, see :mod:`predictors.preprocess`), and the padding must be NaN.

This module is the file format and its checks; it is not the segmenter (that
lives in :mod:`earlyturn.data`) and knows nothing about surgery.

Examples
--------
>>> import numpy as np
>>> X = np.full((3, 4, 2), np.nan, dtype=np.float32)
>>> X[0, :4] = 1.0; X[1, :2] = 2.0; X[2, :3] = 3.0
>>> seg = Segments(X=X, lengths=[4, 2, 3], y=[1, 0, 1], subject=["s1", "s1", "s2"],
...                trial=[0, 0, 1], instrument=["scalpel", "", "forceps"],
...                channels=["myo.emg_1", "kinect.audio"], sensors=["myo", "kinect"],
...                frame_rate=20.0)
>>> seg
Segments(N=3, L_max=4, C=2, classes={0: 1, 1: 2}, subjects=2, sensors=['myo', 'kinect'], frame_rate=20.0)
>>> seg.select_channels(["kinect.audio"]).channels.tolist()
['kinect.audio']
>>> {k: v.tolist() for k, v in seg.groups("subject").items()}
{'s1': [0, 1], 's2': [2]}
"""

from __future__ import annotations

import math
import os
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from predictors.exceptions import PredictorError
from evidence.files import atomic_write

__all__ = ["Segments", "InvalidSegmentsError", "KEYS", "OPTIONAL_KEYS", "FORMAT",
           "PAPER_CLASSES"]

#: The keys of a segments file, in the order they are documented.
KEYS = ("X", "lengths", "y", "subject", "trial", "instrument", "channels", "sensors",
        "frame_rate")

#: Keys a file may hold besides :data:`KEYS` (and ``format``).
OPTIONAL_KEYS = ("classes", "onset")

#: The class names of a file without ``classes``: the paper's two.
PAPER_CLASSES = ("operating", "requesting")

#: Value of the optional ``format`` key written by :meth:`Segments.save`.
FORMAT = "earlyturn.segments/1"

#: Columns that :meth:`Segments.groups` can group by.
_GROUP_COLUMNS = ("subject", "trial", "y", "instrument")

#: The most classes a segments file can have: a sparse mass's focal set is a uint64.
MAX_CLASSES = 64


class InvalidSegmentsError(PredictorError):
    """A segments file or array set that does not meet the format.

    Attributes
    ----------
    file : str or None
        The file it came from, when it came from a file.
    key : str or None
        The offending key (``'X'``, ``'lengths'``, ...), when one is to blame.
    """

    def __init__(self, message: str, file: str | None = None, key: str | None = None) -> None:
        where = f"segments file {file!r}" if file is not None else "Segments"
        what = f": key {key!r}" if key is not None else ""
        super().__init__(f"{where}{what}: {message}")
        self.file = file
        self.key = key


def _describe(value: Any) -> str:
    arr = np.asarray(value) if not isinstance(value, np.ndarray) else value
    return f"an array of shape {arr.shape} and dtype {arr.dtype}"


def _readonly(arr: np.ndarray, copy: bool = True) -> np.ndarray:
    # A private, read-only copy: the caller's arrays can change without changing us.
    arr = np.array(arr, copy=True) if copy else arr
    arr.setflags(write=False)
    return arr


def _int_array(value: Any, key: str, n: int | None, file: str | None) -> np.ndarray:
    try:
        arr = np.asarray(value)
    except Exception as exc:  # ragged lists and the like
        raise InvalidSegmentsError(f"must be an integer array; got {type(value).__name__} "
                                   f"({exc})", file, key) from None
    if arr.ndim != 1 or (n is not None and arr.shape[0] != n):
        want = f"({n},)" if n is not None else "(N,)"
        raise InvalidSegmentsError(f"must have shape {want}; got {_describe(arr)}", file, key)
    if arr.dtype.kind == "b" or arr.dtype.kind not in "iuf":
        raise InvalidSegmentsError(f"must hold integers; got dtype {arr.dtype}", file, key)
    if arr.dtype.kind == "f":
        bad = ~np.isfinite(arr) | (arr != np.round(arr))
        if bad.any():
            i = int(np.flatnonzero(bad)[0])
            raise InvalidSegmentsError(f"must hold integers; got {arr[i].item()!r} at index {i}",
                                       file, key)
    if arr.dtype.kind in "uf" and arr.size:
        # beyond int64 a cast would wrap or be undefined: report the value as it came
        big = (arr >= 2.0**63) | (arr < -(2.0**63)) if arr.dtype.kind == "f" else \
            arr > np.iinfo(np.int64).max
        if big.any():
            i = int(np.flatnonzero(big)[0])
            raise InvalidSegmentsError(f"must hold 64-bit integers; got {arr[i].item()!r} at "
                                       f"index {i}", file, key)
    return arr.astype(np.int64)


def _str_array(value: Any, key: str, n: int, file: str | None, allow_int: bool = False
               ) -> np.ndarray:
    arr = np.asarray(value)
    if arr.ndim != 1 or arr.shape[0] != n:
        raise InvalidSegmentsError(f"must have shape ({n},); got {_describe(arr)}", file, key)
    if allow_int and arr.dtype.kind in "iu":
        return arr.astype(np.int64)
    if arr.dtype.kind == "O":
        if all(isinstance(v, str) for v in arr):
            return arr.astype(str) if n else np.zeros(0, dtype="<U1")
        if allow_int and all(isinstance(v, (int, np.integer)) and not isinstance(v, bool)
                             for v in arr):
            return arr.astype(np.int64)
    if arr.dtype.kind == "U":
        return arr
    want = "strings or integers" if allow_int else "strings"
    raise InvalidSegmentsError(f"must hold {want} (a unicode array); got dtype {arr.dtype}",
                               file, key)


@dataclass(frozen=True, eq=False, repr=False)
class Segments:
    """A set of labelled, variable-length, multichannel segments (the paper's {X_i, y_i}).

    Every field is validated and stored as a read-only array; operations
    return new objects. Shapes: ``N`` segments, ``L_max`` frames, ``C``
    channels (see the module docstring for the table of keys).

    Parameters
    ----------
    X : array_like, shape (N, L_max, C)
        Frames; stored as float32. ``X[i, :lengths[i]]`` must be finite and
        ``X[i, lengths[i]:]`` must be NaN.
    lengths : array_like of int, shape (N,)
        Valid frames per segment, ``1 <= lengths[i] <= L_max``.
    y : array_like of int, shape (N,)
        Class labels ``0 .. K-1``; label ``k`` is ``frame[k]`` of the
        application's frame (0 operating, 1 requesting).
    subject : array_like of str or int, shape (N,)
        Subject of each segment.
    trial : array_like of int, shape (N,)
        Trial (recording) of each segment within its subject.
    instrument : array_like of str, shape (N,)
        Requested instrument; ``''`` for operating segments.
    channels : array_like of str, shape (C,)
        Unique, non-empty channel names.
    sensors : array_like of str, shape (C,)
        Non-empty sensor name of each channel.
    frame_rate : float
        Frames per second, positive.
    class_names : array_like of str, shape (K,), optional
        The file's ``classes`` key: unique, non-empty names, ``K >= 2``, the
        background first; every label of ``y`` must be below ``K``. None: the
        paper's two (see :attr:`hypotheses`).
    onset : array_like of int, shape (N,), optional
        The file's ``onset`` key: each segment's first frame (>= 0) in its
        recording.

    Raises
    ------
    InvalidSegmentsError
        Naming the key (and the file, for :meth:`load`), what was expected and
        what came.

    References
    ----------
    .. [1] T. Zhou and J. P. Wachs, "Early prediction for physical human robot
       collaboration in the operating room", section VI-A (the segments).
    """

    X: np.ndarray
    lengths: np.ndarray
    y: np.ndarray
    subject: np.ndarray
    trial: np.ndarray
    instrument: np.ndarray
    channels: np.ndarray
    sensors: np.ndarray
    frame_rate: float
    class_names: np.ndarray | None = None
    onset: np.ndarray | None = None

    def __post_init__(self) -> None:
        self._validate(file=None)

    # -- validation -------------------------------------------------------------------
    def _validate(self, file: str | None) -> None:
        set_ = object.__setattr__
        X = np.asarray(self.X)
        if X.ndim != 3:
            raise InvalidSegmentsError(f"must have shape (N, L_max, C); got {_describe(X)}",
                                       file, "X")
        if X.dtype.kind not in "fiu" or X.dtype.kind == "b":
            raise InvalidSegmentsError(f"must hold floats; got dtype {X.dtype}", file, "X")
        n, l_max, c = X.shape
        if l_max < 1 or c < 1:
            raise InvalidSegmentsError(f"must have L_max >= 1 and C >= 1; got shape {X.shape}",
                                       file, "X")
        with np.errstate(over="ignore", invalid="ignore"):
            X32 = X.astype(np.float32, copy=True)
        if X.dtype.kind == "f" and X.dtype.itemsize > 4:
            over = np.isfinite(X) & ~np.isfinite(X32)
            if over.any():
                i, t, ch = (int(v) for v in np.argwhere(over)[0])
                raise InvalidSegmentsError(
                    f"must fit float32 (|x| <= {float(np.finfo(np.float32).max):.4g}); got "
                    f"{X[i, t, ch].item()!r} in segment {i} at frame {t}, channel {ch}", file, "X")
        X = X32

        lengths = _int_array(self.lengths, "lengths", n, file)
        out = (lengths < 1) | (lengths > l_max)
        if out.any():
            i = int(np.flatnonzero(out)[0])
            raise InvalidSegmentsError(
                f"must lie in [1, L_max={l_max}]; got {int(lengths[i])} for segment {i}",
                file, "lengths")
        valid = np.arange(l_max)[None, :] < lengths[:, None]  # (N, L_max)
        finite = np.isfinite(X)
        bad_valid = valid[:, :, None] & ~finite
        if bad_valid.any():
            channels = np.asarray(self.channels)
            names = (channels.tolist() if channels.ndim == 1 and channels.shape[0] == c
                     else list(range(c)))
            per_channel = bad_valid.sum(axis=(0, 1))
            whole = np.flatnonzero(per_channel == lengths.sum())
            if whole.size:
                raise InvalidSegmentsError(
                    f"must be finite in each segment's valid part; got channels "
                    f"{[names[j] for j in whole]} non-finite (NaN) in every frame of every "
                    f"segment (a sensor that delivered nothing: drop those channels)",
                    file, "X")
            i, t, ch = (int(v) for v in np.argwhere(bad_valid)[0])
            raise InvalidSegmentsError(
                f"must be finite in each segment's valid part (frames < lengths[i]); got "
                f"{X[i, t, ch]} in segment {i} at frame {t}, channel {names[ch]!r} "
                f"({int(bad_valid.sum())} such values in channels "
                f"{[names[j] for j in np.flatnonzero(per_channel)]}; bridge dropouts before "
                f"segmenting)", file, "X")
        bad_pad = ~valid[:, :, None] & ~np.isnan(X)
        if bad_pad.any():
            i, t, _ = (int(v) for v in np.argwhere(bad_pad)[0])
            raise InvalidSegmentsError(
                f"must be NaN after each segment's length (padding); segment {i} has "
                f"lengths[{i}]={int(lengths[i])} but a value at frame {t} — is 'lengths' right?",
                file, "X")

        y = _int_array(self.y, "y", n, file)
        if (y < 0).any():
            i = int(np.flatnonzero(y < 0)[0])
            raise InvalidSegmentsError(f"must be class labels 0..K-1; got {int(y[i])} for "
                                       f"segment {i}", file, "y")
        if self.class_names is None and y.size and int(y.max()) >= MAX_CLASSES:
            i = int(np.argmax(y))
            raise InvalidSegmentsError(f"must be class labels 0..K-1 with K <= {MAX_CLASSES} (a "
                                       f"frame of evidence holds at most {MAX_CLASSES} "
                                       f"hypotheses); got {int(y[i])} for segment {i}", file, "y")
        subject = _str_array(self.subject, "subject", n, file, allow_int=True)
        trial = _int_array(self.trial, "trial", n, file)
        instrument = _str_array(self.instrument, "instrument", n, file)
        channels = _str_array(self.channels, "channels", c, file)
        sensors = _str_array(self.sensors, "sensors", c, file)
        for key, arr in (("channels", channels), ("sensors", sensors)):
            empty = np.flatnonzero(np.char.str_len(arr) == 0) if c else []
            if len(empty):
                raise InvalidSegmentsError(f"names must be non-empty; got '' at index "
                                           f"{int(empty[0])}", file, key)
        uniq, counts = np.unique(channels, return_counts=True)
        if (counts > 1).any():
            dup = [str(u) for u in uniq[counts > 1]]
            raise InvalidSegmentsError(f"names must be unique; got duplicates {dup}", file,
                                       "channels")
        try:
            rate = float(np.asarray(self.frame_rate).item())
        except (TypeError, ValueError):
            raise InvalidSegmentsError(f"must be one positive number; got "
                                       f"{_describe(self.frame_rate)}", file,
                                       "frame_rate") from None
        if not np.isfinite(rate) or rate <= 0:
            raise InvalidSegmentsError(f"must be a positive, finite number; got {rate}", file,
                                       "frame_rate")
        class_names = None
        if self.class_names is not None:
            raw = np.asarray(self.class_names)
            if raw.ndim != 1:
                raise InvalidSegmentsError(f"must have shape (K,), one name per class; got "
                                           f"{_describe(raw)}", file, "classes")
            class_names = _str_array(raw, "classes", raw.shape[0], file)
            k = class_names.shape[0]
            if k < 2:
                raise InvalidSegmentsError(f"must name at least two classes (the background "
                                           f"first); got {class_names.tolist()}", file, "classes")
            empty = np.flatnonzero(np.char.str_len(class_names) == 0)
            if empty.size:
                raise InvalidSegmentsError(f"names must be non-empty; got '' at index "
                                           f"{int(empty[0])}", file, "classes")
            uniq, counts = np.unique(class_names, return_counts=True)
            if (counts > 1).any():
                raise InvalidSegmentsError(f"names must be unique; got duplicates "
                                           f"{[str(u) for u in uniq[counts > 1]]}", file,
                                           "classes")
            if n and int(y.max()) >= k:
                i = int(np.flatnonzero(y >= k)[0])
                raise InvalidSegmentsError(
                    f"holds {k} names {class_names.tolist()}, so the labels in 'y' must be "
                    f"0..{k - 1}; got y[{i}] = {int(y[i])} (largest label {int(y.max())}): "
                    f"'classes' and 'y' disagree", file, "classes")
        onset = None
        if self.onset is not None:
            onset = _int_array(self.onset, "onset", n, file)
            if (onset < 0).any():
                i = int(np.flatnonzero(onset < 0)[0])
                raise InvalidSegmentsError(f"must be frame indices >= 0; got {int(onset[i])} "
                                           f"for segment {i}", file, "onset")
        for name, arr in (("X", X), ("lengths", lengths), ("y", y), ("subject", subject),
                          ("trial", trial), ("instrument", instrument),
                          ("channels", channels), ("sensors", sensors),
                          ("class_names", class_names), ("onset", onset)):
            set_(self, name, None if arr is None else _readonly(arr, copy=name != "X"))
        set_(self, "frame_rate", rate)

    # -- sizes and views ----------------------------------------------------------------
    @property
    def n_segments(self) -> int:
        """Number of segments ``N``."""
        return int(self.X.shape[0])

    def __len__(self) -> int:
        return self.n_segments

    @property
    def max_length(self) -> int:
        """Padded length ``L_max``."""
        return int(self.X.shape[1])

    @property
    def n_channels(self) -> int:
        """Number of channels ``C``."""
        return int(self.X.shape[2])

    @property
    def classes(self) -> np.ndarray:
        """Sorted distinct labels present, shape ``(K_present,)``."""
        return np.unique(self.y)

    @property
    def hypotheses(self) -> tuple[str, ...]:
        """The class names, label ``i`` is ``hypotheses[i]``, the background first.

        The ``classes`` key when the file has one; else the paper's
        ``('operating', 'requesting')`` for labels 0 and 1, and
        ``class_0 .. class_{K-1}`` for labels that go beyond 1.
        """
        if self.class_names is not None:
            return tuple(str(c) for c in self.class_names.tolist())
        k = int(self.y.max()) + 1 if self.y.size else 2
        if k <= 2:
            return PAPER_CLASSES
        return tuple(f"class_{i}" for i in range(k))

    @property
    def n_classes(self) -> int:
        """``K = len(hypotheses)``."""
        return len(self.hypotheses)

    @property
    def sensor_names(self) -> tuple[str, ...]:
        """Distinct sensors, in the order their first channel appears."""
        seen: dict[str, None] = {}
        for s in self.sensors.tolist():
            seen.setdefault(s, None)
        return tuple(seen)

    @property
    def valid(self) -> np.ndarray:
        """Boolean mask of valid frames, shape ``(N, L_max)``."""
        return np.arange(self.max_length)[None, :] < self.lengths[:, None]

    def arrays(self) -> dict[str, np.ndarray]:
        """The file's keys as a dict of arrays (what :meth:`save` writes); ``classes`` and
        ``onset`` only when set."""
        out = {"X": self.X, "lengths": self.lengths, "y": self.y, "subject": self.subject,
               "trial": self.trial, "instrument": self.instrument, "channels": self.channels,
               "sensors": self.sensors, "frame_rate": np.asarray(self.frame_rate)}
        if self.class_names is not None:
            out["classes"] = self.class_names
        if self.onset is not None:
            out["onset"] = self.onset
        return out

    def subset(self, indices: Sequence[int] | np.ndarray) -> Segments:
        """The segments at ``indices`` (ints, or a boolean mask of shape ``(N,)``).

        The result is trimmed to its own longest segment.
        """
        idx = np.asarray(indices)
        if idx.dtype == bool:
            if idx.shape != (self.n_segments,):
                raise InvalidSegmentsError(f"Segments.subset: a boolean 'indices' must have "
                                           f"shape ({self.n_segments},); got {idx.shape}")
            idx = np.flatnonzero(idx)
        elif idx.size == 0:
            idx = idx.astype(np.int64)
        elif idx.dtype.kind not in "iu" or idx.ndim != 1:
            raise InvalidSegmentsError(f"Segments.subset: 'indices' must be a 1-D integer or "
                                       f"boolean array; got {_describe(idx)}")
        if idx.size and (idx.min() < -self.n_segments or idx.max() >= self.n_segments):
            raise InvalidSegmentsError(f"Segments.subset: 'indices' must lie in "
                                       f"[0, {self.n_segments}); got {idx.min()}..{idx.max()}")
        lengths = self.lengths[idx]
        l_max = int(lengths.max()) if lengths.size else 1
        return Segments(X=self.X[idx, :l_max], lengths=lengths, y=self.y[idx],
                        subject=self.subject[idx], trial=self.trial[idx],
                        instrument=self.instrument[idx], channels=self.channels,
                        sensors=self.sensors, frame_rate=self.frame_rate,
                        class_names=self._names_for_subset(),
                        onset=None if self.onset is None else self.onset[idx])

    def _names_for_subset(self) -> np.ndarray | None:
        # a subset keeps the whole's names, also those resolved from its labels (a fold without
        # the top class of a file without 'classes' still has its K hypotheses)
        if self.class_names is not None:
            return self.class_names
        names = self.hypotheses
        return None if names == PAPER_CLASSES else np.asarray(names)

    def sensor_channels(self, sensor: str) -> tuple[str, ...]:
        """Names of the channels of ``sensor``, in file order."""
        if sensor not in self.sensor_names:
            raise InvalidSegmentsError(f"Segments.sensor_channels: 'sensor' must be one of "
                                       f"{list(self.sensor_names)}; got {sensor!r}")
        return tuple(self.channels[self.sensors == sensor].tolist())

    def channel_indices(self, names: Sequence[str]) -> np.ndarray:
        """Positions of the channels ``names`` along the last axis of ``X``."""
        if isinstance(names, str):
            names = [names]
        lookup = {name: i for i, name in enumerate(self.channels.tolist())}
        missing = [n for n in names if n not in lookup]
        if missing:
            raise InvalidSegmentsError(f"Segments.select_channels: unknown channel names "
                                       f"{missing}; known: {self.channels.tolist()}")
        if len(set(names)) != len(names):
            raise InvalidSegmentsError(f"Segments.select_channels: 'names' must be unique; "
                                       f"got {list(names)}")
        if len(names) == 0:
            raise InvalidSegmentsError("Segments.select_channels: 'names' must name at least "
                                       "one channel; got none")
        return np.array([lookup[n] for n in names], dtype=np.int64)

    def select_channels(self, names: Sequence[str]) -> Segments:
        """The same segments restricted to the channels ``names``, in that order."""
        idx = self.channel_indices(names)
        return Segments(X=self.X[:, :, idx], lengths=self.lengths, y=self.y,
                        subject=self.subject, trial=self.trial, instrument=self.instrument,
                        channels=self.channels[idx], sensors=self.sensors[idx],
                        frame_rate=self.frame_rate, class_names=self.class_names,
                        onset=self.onset)

    def select_sensor(self, sensor: str) -> Segments:
        """The same segments restricted to the channels of ``sensor``."""
        return self.select_channels(self.sensor_channels(sensor))

    def groups(self, column: str = "subject") -> dict[Any, np.ndarray]:
        """Segment indices per distinct value of ``column``, keys sorted.

        Parameters
        ----------
        column : {'subject', 'trial', 'y', 'instrument'}
            The grouping column.

        Returns
        -------
        dict
            ``value -> ndarray of int`` (ascending indices). Keys are Python
            ``str`` or ``int``.
        """
        if column not in _GROUP_COLUMNS:
            raise InvalidSegmentsError(f"Segments.groups: 'column' must be one of "
                                       f"{list(_GROUP_COLUMNS)}; got {column!r}")
        values = getattr(self, column)
        keys, inverse = np.unique(values, return_inverse=True)
        return {k.item(): np.flatnonzero(inverse == j) for j, k in enumerate(keys)}

    def summary(self) -> dict[str, Any]:
        """Counts and durations, as plain JSON-ready Python values."""
        lengths = self.lengths
        per_class = {int(k): int((self.y == k).sum()) for k in self.classes}

        def stats(x: np.ndarray) -> dict[str, float]:
            if x.size == 0:
                return {"min": 0.0, "median": 0.0, "mean": 0.0, "max": 0.0}
            return {"min": float(x.min()), "median": float(np.median(x)),
                    "mean": float(x.mean()), "max": float(x.max())}

        return {
            "n_segments": self.n_segments,
            "per_class": per_class,
            "classes": list(self.hypotheses),
            "subjects": [k for k in self.groups("subject")],
            "n_subjects": len(np.unique(self.subject)),
            "n_trials": len({(s, t) for s, t in zip(self.subject.tolist(), self.trial.tolist())}),
            "length_frames": stats(lengths.astype(float)),
            "length_frames_per_class": {int(k): stats(lengths[self.y == k].astype(float))
                                        for k in self.classes},
            "length_seconds": stats(lengths / self.frame_rate),
            "frame_rate": self.frame_rate,
            "n_channels": self.n_channels,
            "channels_per_sensor": {s: len(self.sensor_channels(s)) for s in self.sensor_names},
            "instruments": {str(k): int(len(v)) for k, v in self.groups("instrument").items()
                            if k != ""},
        }

    # -- dunder ---------------------------------------------------------------------------
    def __repr__(self) -> str:
        per_class: dict[Any, int] = {int(k): int((self.y == k).sum()) for k in self.classes}
        if self.class_names is not None:
            per_class = {name: int((self.y == i).sum()) for i, name in enumerate(self.hypotheses)}
        return (f"Segments(N={self.n_segments}, L_max={self.max_length}, C={self.n_channels}, "
                f"classes={per_class}, subjects={len(np.unique(self.subject))}, "
                f"sensors={list(self.sensor_names)}, frame_rate={self.frame_rate})")

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, Segments):
            return NotImplemented
        if self.X.shape != other.X.shape or self.frame_rate != other.frame_rate:
            return False
        mine, theirs = self.arrays(), other.arrays()
        if set(mine) != set(theirs):
            return False
        return all(mine[k].dtype.kind == theirs[k].dtype.kind
                   and np.array_equal(mine[k], theirs[k], equal_nan=(k == "X"))
                   for k in mine if k != "frame_rate")

    __hash__ = None  # type: ignore[assignment]  # holds arrays; equality is by value

    def __setstate__(self, state: dict[str, Any]) -> None:
        # Unpickled arrays come back writeable: restore the read-only promise.
        for key, value in state.items():
            if isinstance(value, np.ndarray) and value.flags.writeable:
                value.setflags(write=False)
            object.__setattr__(self, key, value)

    # -- files ----------------------------------------------------------------------------
    def save(self, path: str | os.PathLike[str], compress: bool = True) -> Path:
        """Write the segments to ``path`` as ``.npz``, atomically.

        The file is written under a temporary name in the same directory and
        renamed over ``path`` once complete, so a reader never sees a partial
        file and a failed write leaves nothing behind.

        Parameters
        ----------
        path : path-like
            Target file (written as given; ``.npz`` is not appended).
        compress : bool
            Use :func:`numpy.savez_compressed` (the NaN padding compresses well).

        Returns
        -------
        Path
            ``path``.
        """
        path = Path(path)
        directory = path.parent if str(path.parent) else Path(".")
        directory.mkdir(parents=True, exist_ok=True)
        arrays = self.arrays()
        arrays["format"] = np.asarray(FORMAT)
        writer = np.savez_compressed if compress else np.savez
        # flushed to the disk before the rename: a segments file can hold hours of simulation
        return atomic_write(path, lambda fh: writer(fh, **arrays), fsync=True)

    @classmethod
    def load(cls, path: str | os.PathLike[str]) -> Segments:
        """Read a segments file written by :meth:`save` or by anyone else.

        Uses ``numpy.load(..., allow_pickle=False)``: object arrays are refused.

        Raises
        ------
        FileNotFoundError
            When ``path`` does not exist.
        InvalidSegmentsError
            For a file that is not a readable ``.npz``, a missing key, an
            object (pickled) array, or any check of the format, naming the file
            and the key.
        """
        path = Path(path)
        name = str(path)
        if not path.exists():
            raise FileNotFoundError(f"segments file {name!r} does not exist")
        try:
            # Open the file ourselves so that it is closed even when numpy fails mid-read.
            with open(path, "rb") as fh:
                data = np.load(fh, allow_pickle=False)
                if not isinstance(data, np.lib.npyio.NpzFile):
                    raise InvalidSegmentsError("must be an .npz archive of the documented "
                                               "keys; got a single .npy array", name)
                with data:
                    fields = _read_keys(data, name)
        except InvalidSegmentsError:
            raise
        except Exception as exc:  # zipfile, zlib and numpy raise many types for a damaged file
            raise InvalidSegmentsError(f"is not a readable .npz archive "
                                       f"({_oneline(exc)})", name) from None
        obj = cls.__new__(cls)
        fields["class_names"] = fields.pop("classes", None)
        fields.setdefault("onset", None)
        for key, value in fields.items():
            object.__setattr__(obj, key, value)
        obj._validate(file=name)
        return obj


def _oneline(exc: BaseException) -> str:
    text = " ".join(str(exc).split())
    return f"{type(exc).__name__}: {text}" if text else type(exc).__name__


def _check_member(data: Any, key: str, name: str) -> None:
    """Check a key's ``.npy`` header before numpy reads it.

    numpy allocates the array its header declares before reading the data, so a
    damaged or hostile header (terabytes declared, a few bytes stored) would be a
    MemoryError, and an object dtype needs pickle: both are refused here.
    """
    zf = data.zip
    member = key + ".npy" if key + ".npy" in zf.namelist() else key
    stored = zf.getinfo(member).file_size
    with zf.open(member) as fh:
        version = np.lib.format.read_magic(fh)
        read_header = {(1, 0): np.lib.format.read_array_header_1_0,
                       (2, 0): np.lib.format.read_array_header_2_0}.get(version)
        if read_header is None:
            return  # another .npy version: numpy's own reader decides
        shape, _, dtype = read_header(fh)
        available = stored - fh.tell()
    if dtype.hasobject:
        raise InvalidSegmentsError(f"cannot be read without pickle: it holds Python objects "
                                   f"(dtype {dtype}), which are never unpickled; store strings "
                                   "as a unicode array", name, key)
    declared = dtype.itemsize * math.prod(shape)
    if declared > available:
        raise InvalidSegmentsError(f"declares shape {shape} of dtype {dtype} ({declared} bytes) "
                                   f"but the file holds {max(available, 0)} bytes for it "
                                   "(truncated or corrupt)", name, key)


def _read_keys(data: Any, name: str) -> dict[str, Any]:
    present = set(data.files)
    missing = [k for k in KEYS if k not in present]
    if missing:
        extra = sorted(present - set(KEYS) - set(OPTIONAL_KEYS) - {"format"})
        hint = f" (unexpected keys present: {extra})" if extra else ""
        raise InvalidSegmentsError(f"missing keys {missing}; the file has "
                                   f"{sorted(present)}{hint}", name, missing[0])
    fields: dict[str, Any] = {}
    optional = tuple(k for k in OPTIONAL_KEYS if k in present)
    for key in (("format",) if "format" in present else ()) + KEYS + optional:
        try:
            _check_member(data, key, name)
            fields[key] = data[key]
        except InvalidSegmentsError:
            raise
        except Exception as exc:  # a damaged member: bad CRC, bad deflate data, bad header
            raise InvalidSegmentsError(f"cannot be read ({_oneline(exc)})", name, key) from None
    fmt = fields.pop("format", None)
    if fmt is not None and (fmt.dtype.kind != "U" or fmt.ndim != 0
                            or not str(fmt).startswith("earlyturn.segments/")):
        raise InvalidSegmentsError(f"must be {FORMAT!r}; got {fmt!r}", name, "format")
    return fields
