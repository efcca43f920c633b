"""Recordings: one XDF file of the sensors' streams plus its events table.

A *recording* is what a lab captures with LabRecorder during one trial: one XDF
file with one stream per device stream of :data:`~earlyturn.data.channels.STREAMS`
(at its native rate, channel labels in the stream header) and, next to it, an
events table ``*_events.tsv`` (tab-separated, one header line)::

    onset   duration  state       instrument
    12.350  1.900     requesting  scalpel
    14.250  30.100    operating   n/a

``onset`` and ``duration`` are seconds from the start of the recording (see
:attr:`Recording.start`); ``state`` is ``requesting`` or ``operating``;
``instrument`` names the requested instrument and is ``n/a`` for operating rows.
Further columns are allowed and ignored (BIDS style). Rows may not overlap and
must lie inside the recording. Time not covered by a row is operating when the
table has no operating rows at all (the paper's convention: the data between two
requests is operating), and unlabelled otherwise.

Examples
--------
>>> ev = Events([1.0, 3.0], [1.5, 2.0], ["requesting", "operating"], ["scalpel", "n/a"])
>>> ev
Events(2 rows: 1 requesting, 1 operating)
>>> ev.instrument
('scalpel', '')
"""

from __future__ import annotations

import csv
import io
import os
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from evidence.files import atomic_write_text

from ._errors import EventsError, RecordingError
from .channels import STREAM_ORDER, STREAMS
from .xdf import XDFStream, read_xdf, write_xdf

__all__ = ["STATES", "MAX_DURATION", "Events", "Recording", "read_events", "write_events", "read_recording",
           "write_recording", "events_path_for"]

#: The two surgeon states of the paper's finite state machine (label 0, label 1).
STATES: tuple[str, ...] = ("operating", "requesting")

_EVENT_COLUMNS = ("onset", "duration", "state", "instrument")

#: The longest recording read, in seconds (12 hours): its frames are allocated at once, so a
#: corrupt ``recording_duration`` or timestamp must not ask for gigabytes.
MAX_DURATION: float = 12 * 3600.0
_EPS = 1e-6


@dataclass(frozen=True, eq=False)
class Events:
    """The events table of one recording, rows sorted by onset.

    Parameters
    ----------
    onset, duration : array-like of float, shape (E,)
        Seconds from the start of the recording; duration > 0.
    state : sequence of str, shape (E,)
        Each one of :data:`STATES`.
    instrument : sequence of str, shape (E,)
        Requested instrument; ``""`` (written ``n/a``) for operating rows.
    path : Path, optional
        The file the table came from (used in error messages).

    Raises
    ------
    EventsError
        Unknown state, non-positive duration, negative onset, overlapping rows,
        a requesting row without an instrument.
    """

    onset: np.ndarray
    duration: np.ndarray
    state: tuple[str, ...]
    instrument: tuple[str, ...]
    path: Path | None = field(default=None, compare=False)

    def __post_init__(self) -> None:
        on = np.asarray(self.onset, dtype=np.float64).reshape(-1)
        du = np.asarray(self.duration, dtype=np.float64).reshape(-1)
        stt = tuple(str(s) for s in self.state)
        ins = tuple("" if s in ("n/a", None) else str(s) for s in self.instrument)
        if not (len(on) == len(du) == len(stt) == len(ins)):
            raise EventsError(self.path, "columns", f"onset, duration, state, instrument must "
                              f"have equal lengths, got {len(on)}, {len(du)}, {len(stt)}, "
                              f"{len(ins)}")
        order = np.argsort(on, kind="stable")
        on, du = on[order], du[order]
        stt = tuple(stt[i] for i in order)
        ins = tuple(ins[i] for i in order)
        for i, (o, d, s, n) in enumerate(zip(on, du, stt, ins)):
            row = f"event row {int(order[i]) + 1}"
            if not np.isfinite(o) or o < -_EPS:
                raise EventsError(self.path, row, f"onset must be a finite time >= 0 s, got {o}")
            if not np.isfinite(d) or d <= 0:
                raise EventsError(self.path, row, f"duration must be > 0 s, got {d}")
            if not np.isfinite(float(o) + float(d)):
                raise EventsError(self.path, row, f"onset + duration must be a finite time, got "
                                  f"{o} + {d}")
            if s not in STATES:
                raise EventsError(self.path, row, f"unknown state {s!r}; expected one of "
                                  f"{STATES}")
            if s == "requesting" and not n:
                raise EventsError(self.path, row, "a requesting row must name the instrument, "
                                  "got n/a")
        ends = on + du
        clash = np.flatnonzero(on[1:] < ends[:-1] - _EPS)
        if clash.size:
            i = int(clash[0])
            raise EventsError(self.path, f"event rows {int(order[i]) + 1} and "
                              f"{int(order[i + 1]) + 1}",
                              f"overlap: [{on[i]:.3f}, {ends[i]:.3f}) s and "
                              f"[{on[i + 1]:.3f}, {ends[i + 1]:.3f}) s")
        object.__setattr__(self, "onset", on)
        object.__setattr__(self, "duration", du)
        object.__setattr__(self, "state", stt)
        object.__setattr__(self, "instrument", ins)

    def __len__(self) -> int:
        return len(self.onset)

    def __repr__(self) -> str:
        n = sum(s == "requesting" for s in self.state)
        return f"Events({len(self)} rows: {n} requesting, {len(self) - n} operating)"

    @property
    def end(self) -> np.ndarray:
        """``onset + duration``, shape (E,)."""
        return self.onset + self.duration

    def select(self, state: str) -> Events:
        """The rows of one state."""
        keep = [i for i, s in enumerate(self.state) if s == state]
        return Events(self.onset[keep], self.duration[keep], [self.state[i] for i in keep],
                      [self.instrument[i] for i in keep], path=self.path)

    def check_within(self, duration: float, where: str | Path | None = None) -> None:
        """Raise :class:`EventsError` for a row outside ``[0, duration]`` seconds."""
        out = np.flatnonzero(self.end > duration + 1e-3)
        if out.size:
            i = int(out[0])
            raise EventsError(where or self.path, f"event at onset {self.onset[i]:.3f} s",
                              f"ends at {self.end[i]:.3f} s, after the end of the recording "
                              f"({duration:.3f} s)")

    def to_tsv(self) -> str:
        """The table as ``*_events.tsv`` text."""
        buf = io.StringIO()
        buf.write("\t".join(_EVENT_COLUMNS) + "\n")
        for o, d, s, n in zip(self.onset, self.duration, self.state, self.instrument):
            buf.write(f"{o:.4f}\t{d:.4f}\t{s}\t{n or 'n/a'}\n")
        return buf.getvalue()


def read_events(path: str | os.PathLike, *, duration: float | None = None) -> Events:
    """Read an ``*_events.tsv`` table.

    Parameters
    ----------
    path : path-like
    duration : float, optional
        Length of the recording in seconds; rows ending after it are an error.

    Raises
    ------
    EventsError
        Missing file or column, a value that is not a number, and every check
        of :class:`Events`; the message names the file and the row.
    """
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except OSError as e:
        raise EventsError(path, "file", f"cannot read the events table: {e.strerror}") from None
    except UnicodeDecodeError as e:
        raise EventsError(path, "file", f"not UTF-8 text (byte {e.start}: {e.reason})") from None
    reader = csv.reader(io.StringIO(text), delimiter="\t")
    try:
        rows = list(reader)
    except csv.Error as e:  # a field over csv's size limit, a broken quote
        raise EventsError(path, f"line {reader.line_num}", f"not a tab-separated table: {e}") \
            from None
    if not rows:
        raise EventsError(path, "header", f"empty file; expected the columns {_EVENT_COLUMNS}")
    head = [h.strip() for h in rows[0]]
    miss = [c for c in _EVENT_COLUMNS if c not in head]
    if miss:
        raise EventsError(path, "header", f"missing columns {miss}; expected {_EVENT_COLUMNS}, "
                          f"got {head}")
    col = {c: head.index(c) for c in _EVENT_COLUMNS}
    on, du, st, ins = [], [], [], []
    for lineno, r in enumerate(rows[1:], start=2):
        if not r or all(not x.strip() for x in r):
            continue
        if len(r) < len(head):
            raise EventsError(path, f"line {lineno}", f"expected {len(head)} tab-separated "
                              f"fields, got {len(r)}")
        try:
            on.append(float(r[col["onset"]]))
            du.append(float(r[col["duration"]]))
        except ValueError:
            raise EventsError(path, f"line {lineno}", f"onset and duration must be numbers, got "
                              f"{r[col['onset']]!r} and {r[col['duration']]!r}") from None
        st.append(r[col["state"]].strip())
        ins.append(r[col["instrument"]].strip())
    ev = Events(on, du, st, ins, path=path)
    if duration is not None:
        ev.check_within(duration)
    return ev


def write_events(path: str | os.PathLike, events: Events) -> Path:
    """Write ``events`` as an ``*_events.tsv`` table (temporary name, then rename)."""
    path = Path(path)
    atomic_write_text(path, events.to_tsv(), parents=True)
    return path


def events_path_for(xdf_path: str | os.PathLike) -> Path:
    """The events table beside a recording: ``X_recording.xdf`` -> ``X_events.tsv``."""
    p = Path(xdf_path)
    stem = p.name[: -len(".xdf")] if p.name.endswith(".xdf") else p.stem
    stem = stem[: -len("_recording")] if stem.endswith("_recording") else stem
    return p.with_name(f"{stem}_events.tsv")


@dataclass(frozen=True, eq=False)
class Recording:
    """One trial: the sensors' streams on one clock and its events table.

    Parameters
    ----------
    streams : mapping of str to XDFStream
        By stream name; every stream of :data:`~earlyturn.data.channels.STREAM_ORDER`
        unless ``missing`` lists it. Timestamps in seconds on the recorder's clock.
    events : Events
    start : float
        Recorder-clock time of the recording's t = 0 (event onsets count from it).
    duration : float
        Length in seconds.
    path : Path, optional
    missing : tuple of str
        Streams the recording does not have (whole-recording dropout).
    """

    streams: Mapping[str, XDFStream]
    events: Events
    start: float
    duration: float
    path: Path | None = None
    missing: tuple[str, ...] = ()

    def __post_init__(self) -> None:
        where = self.path
        for name in STREAM_ORDER:
            if name in self.missing:
                continue
            if name not in self.streams:
                raise RecordingError(where, f"stream {name!r}", f"missing; a recording needs "
                                     f"the streams {STREAM_ORDER}")
            s, spec = self.streams[name], STREAMS[name]
            if len(s.labels) != spec.channel_count:
                raise RecordingError(where, f"stream {name!r}", f"expected "
                                     f"{spec.channel_count} channels {spec.labels}, got "
                                     f"{len(s.labels)} {s.labels}")
            if s.labels != spec.labels:
                raise RecordingError(where, f"stream {name!r}", f"channel labels must be "
                                     f"{spec.labels}, got {s.labels}")
            if not np.isfinite(s.timestamps).all():
                raise RecordingError(where, f"stream {name!r}", "timestamps must be finite")
            with np.errstate(invalid="ignore"):  # NaN (a missing value) compares False
                bad = np.abs(s.values) > np.finfo(np.float32).max
            if bad.any():  # inf, or beyond the float32 of the frames and the segments file
                i, j = (int(v) for v in np.argwhere(bad)[0])
                raise RecordingError(where, f"channel {spec.sensor}.{s.labels[j]}",
                                     f"sample {i} of stream {name!r} is {float(s.values[i, j])}; "
                                     f"values must be finite (NaN for missing) and fit float32")
        if not np.isfinite(self.duration) or not 0 < self.duration <= MAX_DURATION:
            raise RecordingError(where, "duration", f"must be > 0 s and at most "
                                 f"MAX_DURATION = {MAX_DURATION:g} s (12 hours; its 20 Hz frames "
                                 f"are allocated), got {self.duration} (a corrupt "
                                 f"recording_duration or timestamp?)")
        self.events.check_within(self.duration, self.events.path or where)
        object.__setattr__(self, "streams", {n: self.streams[n] for n in STREAM_ORDER
                                             if n in self.streams})

    def __repr__(self) -> str:
        name = self.path.name if self.path else "in memory"
        return (f"Recording({name!r}, {self.duration:.1f} s, streams={len(self.streams)}, "
                f"{self.events!r})")

    @classmethod
    def from_streams(cls, streams: Iterable[XDFStream], events: Events, *,
                     start: float | None = None, duration: float | None = None,
                     path: Path | None = None, allow_missing: bool = False) -> Recording:
        """Pick and order the needed streams; fix ``start`` and ``duration`` when not given.

        Streams are matched by name; a stream whose labels hold the needed ones in
        another order, or extra channels, is reduced to the spec's channels in
        spec order. Streams not in the spec (markers, video) are ignored.
        ``start`` defaults to the earliest first timestamp, ``duration`` to the
        latest last timestamp minus ``start``.
        """
        by_name: dict[str, XDFStream] = {}
        for s in streams:
            if s.name not in STREAMS:
                continue
            if s.name in by_name:
                raise RecordingError(path, f"stream {s.name!r}", "appears twice")
            spec = STREAMS[s.name]
            if s.labels != spec.labels:
                lost = [lab for lab in spec.labels if lab not in s.labels]
                if lost:
                    raise RecordingError(path, f"channel {spec.sensor}.{lost[0]}",
                                         f"missing from stream {s.name!r}, which has "
                                         f"{s.labels}")
                idx = [s.labels.index(lab) for lab in spec.labels]
                s = XDFStream(s.name, s.type, s.srate, spec.labels, s.timestamps,
                              s.values[:, idx], s.clock_times, s.clock_values,
                              tuple(s.units[i] for i in idx), s.source_id, s.desc)
            by_name[s.name] = s
        absent = tuple(n for n in STREAM_ORDER if n not in by_name)
        if absent and not allow_missing:
            raise RecordingError(path, f"stream {absent[0]!r}", f"missing; the file has "
                                 f"{sorted(by_name)} of the needed {STREAM_ORDER}")
        firsts = [s.timestamps[0] for s in by_name.values() if len(s.timestamps)]
        lasts = [s.timestamps[-1] for s in by_name.values() if len(s.timestamps)]
        if start is None or duration is None:
            if not firsts:
                raise RecordingError(path, "streams", "no stream has any sample, and the "
                                     "file header gives no recording_start/duration")
        start = float(min(firsts)) if start is None else float(start)
        duration = float(max(lasts) - start) if duration is None else float(duration)
        return cls(by_name, events, start, duration, path=path, missing=absent)


def read_recording(path: str | os.PathLike, *, events: str | os.PathLike | None = None,
                   synchronize_clocks: bool = True, allow_missing: bool = False) -> Recording:
    """Read one recording: its XDF file and its events table.

    Parameters
    ----------
    path : path-like
        The ``*_recording.xdf`` file.
    events : path-like, optional
        The events table; default :func:`events_path_for` ``(path)``.
    synchronize_clocks : bool
        pyxdf clock synchronisation (see :func:`~earlyturn.data.xdf.read_xdf`).
    allow_missing : bool
        Accept a recording without some of the streams (they count as dropped for
        the whole recording); default False, a missing stream is an error.

    Returns
    -------
    Recording
        ``start`` and ``duration`` come from the FileHeader elements
        ``recording_start`` and ``recording_duration`` when present (our writer
        puts them there), else from the streams' first and last timestamps.

    Raises
    ------
    XDFError, RecordingError, EventsError
    """
    path = Path(path)
    xf = read_xdf(path, synchronize_clocks=synchronize_clocks)
    start = duration = None
    try:
        if "recording_start" in xf.header:
            start = float(xf.header["recording_start"])
        if "recording_duration" in xf.header:
            duration = float(xf.header["recording_duration"])
    except ValueError as e:
        raise RecordingError(path, "FileHeader", f"recording_start/duration must be numbers: "
                             f"{e}") from None
    ev = read_events(events if events is not None else events_path_for(path))
    return Recording.from_streams(xf.streams, ev, start=start, duration=duration, path=path,
                                  allow_missing=allow_missing)


def write_recording(path: str | os.PathLike, recording: Recording, *,
                    extra_header: Mapping[str, object] | None = None) -> Path:
    """Write a recording as ``path`` (XDF) and its events table beside it.

    The XDF FileHeader carries ``recording_start`` and ``recording_duration`` so
    that the file reads back with the same time origin. Streams are written as
    given (their timestamps in their own clock and their ClockOffset chunks).

    Returns
    -------
    Path
        ``path``.
    """
    path = Path(path)
    header = {"recording_start": repr(float(recording.start)),
              "recording_duration": repr(float(recording.duration))}
    header.update({k: str(v) for k, v in (extra_header or {}).items()})
    write_events(events_path_for(path), recording.events)
    write_xdf(path, list(recording.streams.values()), header=header)
    return path
