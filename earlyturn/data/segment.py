"""The paper's segments {X_i, y_i} from a dataset of recordings.

Section V-A of the paper: "846 segments of *requesting* state and 1305
segments of *operating* state. The *operating* states were segmented to have a
duration equal to the median length of all *requesting* states (approximately
40 frames, or 2 seconds)". Here:

- a **requesting segment** is one requesting row of an events table, from its
  first frame ``round(onset * 20)`` to its end frame ``round((onset + duration) * 20)``
  (exclusive);
- the **operating length** ``L_op`` is the median requesting length over the
  whole dataset, in frames (rounded);
- **operating segments** are windows of ``L_op`` frames inside operating
  periods (the explicit operating rows, or the gaps between requesting rows
  when a table has none). The candidates tile each period back to back (at
  most ``operating_per_period`` per period, spread evenly, when given); of a
  recording's candidates, ``round(operating_ratio * n_requesting)`` are kept,
  evenly spaced in time. The paper does not say how it chose its 1,305 windows
  from far more operating time (tiling all of it gives about five operating
  segments per request); the default ratio is the paper's, 1305 / 846, because
  the class balance sets what an F1 score of the requesting class means.
  ``operating_ratio=None`` keeps every candidate.

Classes. By default (``classes="binary"``) the labels are the paper's two,
1 requesting and 0 operating. With ``classes="instrument"`` (``earlyturn
segment --classes instrument``) a requesting segment is labelled by the
instrument requested: the file's ``classes`` key is ``operating`` (label 0,
the background) followed by the six instruments of the paper
(:data:`context.workflow.INSTRUMENTS`: scalpel, hemostat, forceps, retractor,
scissors, needle) and, after them, any other instrument an events table names
(sorted); the same segments, the same windows, only ``y`` differs. That file
also has the optional ``onset`` key (each segment's first frame in its
recording). The binary file is written exactly as before.

Frames come from :func:`~earlyturn.data.framing.align`, with recorded dropouts
bridged by :meth:`~earlyturn.data.framing.Aligned.filled` (hold the last value;
the segments file must be finite inside each segment).

The result is written as a :class:`predictors.segments.Segments` file.
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from ._errors import DatasetError
from .framing import FRAME_RATE, Aligned, align, event_frames
from .dataset import Dataset, open_dataset
from .recordings import read_recording

__all__ = ["PAPER_OPERATING_RATIO", "CLASSES", "operating_windows", "segment_arrays",
           "segment_dataset", "instrument_classes", "instrument_segments"]

#: What ``classes`` of :func:`segment_arrays` may be: the paper's two, or the instruments.
CLASSES = ("binary", "instrument")


def instrument_classes(found: Sequence[str] = ()) -> tuple[str, ...]:
    """The class names of the instrument task: ``operating``, the six instruments, then any
    other instrument in ``found`` (sorted).

    >>> instrument_classes(["forceps", "clamp"])
    ('operating', 'scalpel', 'hemostat', 'forceps', 'retractor', 'scissors', 'needle', 'clamp')
    """
    from context.workflow import INSTRUMENTS

    extra = sorted({str(f) for f in found} - set(INSTRUMENTS))
    return ("operating",) + tuple(INSTRUMENTS) + tuple(extra)

#: Operating segments per requesting segment in the paper (1,305 / 846).
PAPER_OPERATING_RATIO: float = 1305 / 846


def operating_windows(start: int, stop: int, length: int, at_most: int | None) -> list[int]:
    """Start frames of operating windows of ``length`` frames inside ``[start, stop)``.

    ``at_most`` windows, evenly spaced with equal gaps before, between and after
    them (``None``: as many as fit, back to back from ``start``).

    Examples
    --------
    >>> operating_windows(0, 100, 40, 2)
    [7, 53]
    >>> operating_windows(0, 100, 40, None)
    [0, 40]
    >>> operating_windows(10, 45, 40, 2)
    []
    """
    if length < 1:
        raise ValueError(f"operating_windows: 'length' must be >= 1 frame, got {length}")
    span = stop - start
    fit = span // length
    if at_most is None:
        return [start + i * length for i in range(fit)]
    n = min(fit, at_most)
    if n <= 0:
        return []
    gap = (span - n * length) / (n + 1)
    return [start + int(round(gap * (i + 1) + i * length)) for i in range(n)]


def _periods(al: Aligned) -> tuple[list[tuple[int, int, str]], list[tuple[int, int]]]:
    """Requesting (start, stop, instrument) and operating (start, stop) frame ranges."""
    T = al.frames.shape[0]
    ev = al.events
    starts, stops = event_frames(ev, al.rate)
    req = [(int(a), int(min(b, T)), n) for a, b, s, n in zip(starts, stops, ev.state,
                                                             ev.instrument)
           if s == "requesting" and a < T]
    if any(s == "operating" for s in ev.state):
        op = [(int(a), int(min(b, T))) for a, b, s in zip(starts, stops, ev.state)
              if s == "operating" and a < T]
    else:
        op, t = [], 0
        for a, b, _ in req:
            if a > t:
                op.append((t, a))
            t = b
        if T > t:
            op.append((t, T))
    return req, op


def _keep_evenly(n: int, k: int) -> list[int]:
    """``k`` of ``n`` indices, evenly spread (all when ``k >= n``)."""
    if k >= n:
        return list(range(n))
    return [int((i + 0.5) * n / k) for i in range(k)]


def instrument_segments(segments: object) -> object:
    """The instrument task's segments from the paper's binary ones: the same segments, each
    requesting one labelled by its ``instrument`` (:func:`instrument_classes`), operating 0.

    What ``earlyturn run`` evaluates as the task "which instrument" (the binary file it
    caches already names the instrument of every request, so nothing is aligned again);
    ``earlyturn segment --classes instrument`` writes the same labels from the dataset, with
    the ``onset`` key besides.

    Raises
    ------
    ValueError
        A file with ``classes`` already, or a requesting segment without an instrument.
    """
    from predictors.segments import Segments

    seg = segments
    if not isinstance(seg, Segments):
        raise TypeError(f"instrument_segments needs a predictors.segments.Segments; got "
                        f"{type(seg).__name__}")
    if seg.class_names is not None or int(np.asarray(seg.y).max(initial=0)) > 1:
        raise ValueError(f"instrument_segments needs the paper's binary segments (labels 0 and "
                         f"1, no 'classes' key); got classes {list(seg.hypotheses)}")
    y = np.asarray(seg.y)
    instr = np.asarray(seg.instrument)
    unnamed = np.flatnonzero((y == 1) & (instr == ""))
    if unnamed.size:
        i = int(unnamed[0])
        raise ValueError(f"instrument_segments: {unnamed.size} requesting segments have no "
                         f"instrument (the first: segment {i}, subject {seg.subject[i]!r}, "
                         f"trial {int(seg.trial[i])})")
    names = instrument_classes(instr[y == 1].tolist())
    lookup = {n: i for i, n in enumerate(names)}
    labels = np.array([lookup[n] if v == 1 else 0 for v, n in zip(y.tolist(), instr.tolist())],
                      dtype=np.int64)
    from dataclasses import replace

    return replace(seg, y=labels, class_names=np.asarray(names))


def _check_classes(classes: str) -> None:
    if classes not in CLASSES:
        raise ValueError(f"The classes (--classes) of the segments must be one of "
                         f"{list(CLASSES)}; got {classes!r} instead.")


def _check_counts(ratio: float | None, per_period: int | None, length: int | None) -> None:
    if ratio is not None and (isinstance(ratio, bool) or not isinstance(ratio, (int, float))
                              or not np.isfinite(ratio) or ratio < 0):
        raise ValueError(f"The operating_ratio (--operating-ratio) must be a finite number "
                         f">= 0 or None; got {ratio!r} instead.")
    for name, v in (("operating_per_period", per_period), ("operating_length", length)):
        if v is not None and (isinstance(v, bool) or not isinstance(v, (int, np.integer))
                              or v < 1):
            raise ValueError(f"The {name} parameter must be an integer >= 1 or None; got {v!r} "
                             f"instead.")


def segment_arrays(items: Sequence[tuple[str, int, Aligned]], *,
                   operating_ratio: float | None = PAPER_OPERATING_RATIO,
                   operating_per_period: int | None = None, operating_length: int | None = None,
                   classes: str = "binary") -> dict[str, np.ndarray]:
    """Cut segments from aligned recordings.

    Parameters
    ----------
    items : sequence of (subject, trial, Aligned)
    operating_ratio : float or None
        Operating segments kept per requesting segment, per recording (None: all).
    operating_per_period : int or None
        At most this many candidate windows per operating period (None: tile).
    operating_length : int, optional
        Window length in frames; default the median requesting length.
    classes : {"binary", "instrument"}
        The labels: 1 requesting / 0 operating, or the instrument requested
        (:func:`instrument_classes`; adds the keys ``classes`` and ``onset``).

    Returns
    -------
    dict
        The keys of a segments file: ``X`` (N, L_max, C) float32 NaN-padded,
        ``lengths``, ``y`` (1 requesting, 0 operating; or the instrument's
        index in ``classes``), ``subject``, ``trial``, ``instrument``,
        ``channels``, ``sensors``, ``frame_rate``; with ``classes="instrument"``
        also ``classes`` and ``onset``.
    """
    if not items:
        raise ValueError("segment_arrays: 'items' must hold at least one recording, got none")
    _check_counts(operating_ratio, operating_per_period, operating_length)
    _check_classes(classes)
    pieces = []
    req_lengths = []
    per = []
    for subject, trial, al in items:
        req, op = _periods(al)
        per.append((subject, trial, al, req, op))
        req_lengths += [b - a for a, b, _ in req]
    if not req_lengths and operating_length is None:
        raise ValueError("segment_arrays: no requesting rows in any recording, so there is no "
                         "median length to cut operating windows with; pass operating_length")
    L_op = int(operating_length or max(int(round(float(np.median(req_lengths)))), 1))
    for subject, trial, al, req, op in per:
        filled = al.filled()
        for a, b, n in req:
            if b > a:
                pieces.append((filled[a:b], 1, subject, trial, n, a))
        cand = [s for a, b in op for s in operating_windows(a, b, L_op, operating_per_period)]
        if operating_ratio is not None:
            n_req = sum(1 for a, b, _ in req if b > a)
            cand = [cand[i] for i in _keep_evenly(len(cand),
                                                  int(round(operating_ratio * n_req)))]
        for s in cand:
            pieces.append((filled[s:s + L_op], 0, subject, trial, "", s))
    channels = items[0][2].channels
    N = len(pieces)
    L_max = max(p[0].shape[0] for p in pieces)
    X = np.full((N, L_max, len(channels)), np.nan, dtype=np.float32)
    for i, p in enumerate(pieces):
        X[i, : p[0].shape[0]] = p[0]
    y = np.array([p[1] for p in pieces], dtype=np.int64)
    extra: dict[str, np.ndarray] = {}
    if classes == "instrument":
        names = instrument_classes([p[4] for p in pieces if p[1] == 1])
        unnamed = [i for i, p in enumerate(pieces) if p[1] == 1 and not p[4]]
        if unnamed:
            p = pieces[unnamed[0]]
            raise ValueError(f"segment_arrays: classes='instrument' needs the instrument of every "
                             f"requesting row; {len(unnamed)} have none (the first: subject "
                             f"{p[2]!r}, trial {p[3]}, frame {p[5]})")
        y = np.array([names.index(p[4]) if p[1] == 1 else 0 for p in pieces], dtype=np.int64)
        extra = {"classes": np.array(names, dtype=str),
                 "onset": np.array([p[5] for p in pieces], dtype=np.int64)}
    return {
        "X": X,
        "lengths": np.array([p[0].shape[0] for p in pieces], dtype=np.int64),
        "y": y,
        "subject": np.array([p[2] for p in pieces], dtype=str),
        "trial": np.array([p[3] for p in pieces], dtype=np.int64),
        "instrument": np.array([p[4] for p in pieces], dtype=str),
        "channels": np.array(channels, dtype=str),
        "sensors": np.array(items[0][2].sensors, dtype=str),
        "frame_rate": np.float64(items[0][2].rate),
        **extra,
    }


def _align_one(options: tuple[float, bool], path: Path) -> Aligned:
    rate, allow_missing = options
    return align(read_recording(path, allow_missing=allow_missing), rate=rate)


def segment_dataset(dataset: str | os.PathLike | Dataset, out: str | os.PathLike, *,
                    operating_ratio: float | None = PAPER_OPERATING_RATIO,
                    operating_per_period: int | None = None, operating_length: int | None = None,
                    rate: float = FRAME_RATE, progress: bool = False, n_jobs: int = 1,
                    allow_missing: bool = False, classes: str = "binary") -> Path:
    """Align every recording of a dataset, cut segments, write one segments ``.npz``.

    Parameters
    ----------
    dataset : path-like or Dataset
    out : path-like
        The ``.npz`` to write (atomically, by :meth:`predictors.segments.Segments.save`).
    operating_ratio, operating_per_period, operating_length
        See :func:`segment_arrays`.
    rate : float
        Frame rate (20 Hz).
    progress : bool
        A rich progress bar over recordings.
    n_jobs : int
        joblib processes for reading and aligning (-1: all cores).
    allow_missing : bool
        Accept recordings that lack a stream (its channels are a dropout for the
        whole recording, bridged like any other; see ``read_recording``).
    classes : {"binary", "instrument"}
        See :func:`segment_arrays`.

    Returns
    -------
    Path
        ``out``.
    """
    from predictors.segments import Segments

    _check_counts(operating_ratio, operating_per_period, operating_length)
    _check_classes(classes)
    if isinstance(n_jobs, bool) or not isinstance(n_jobs, int) or n_jobs == 0:
        raise ValueError(f"The n_jobs (--jobs) of segment_dataset must be a non-zero integer "
                         f"(-1: all cores); got {n_jobs!r} instead.")
    ds = dataset if isinstance(dataset, Dataset) else open_dataset(dataset)
    if not len(ds):
        raise DatasetError(ds.root, "recordings", "the dataset has none (no "
                           "sub-XX/sub-XX_run-N_recording.xdf)")
    from predictors.parallel import run_folds

    entries = list(ds)
    aligned: list[Aligned] = run_folds(_align_one, [e.path for e in entries], n_jobs=n_jobs,
                                       shared=(rate, allow_missing), progress=progress,
                                       label="aligning recordings", transient=True)
    try:
        arrays = segment_arrays([(e.subject, e.run, a) for e, a in zip(entries, aligned)],
                                operating_ratio=operating_ratio,
                                operating_per_period=operating_per_period,
                                operating_length=operating_length, classes=classes)
    except ValueError as exc:  # no requesting row anywhere: name the dataset
        raise DatasetError(ds.root, "events tables", str(exc)) from None
    if "classes" in arrays:
        arrays["class_names"] = arrays.pop("classes")
    return Path(Segments(**arrays).save(out))
