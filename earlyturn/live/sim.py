"""Play a recording out over Lab Streaming Layer as the three sensors would.

``earlyturn stream-sim DATASET|RECORDING`` opens one LSL outlet per device
stream of the recording (:data:`~earlyturn.data.channels.STREAMS`: names,
types, channel labels and nominal rates as the devices declare them) and
pushes every sample at its own time, in the chunks the devices send (the Myo
delivers EMG two samples per BLE packet; everything else one sample per push),
in real time or ``speed`` times faster. It is the way to test the live path
without hardware; pyxdf's playback is an alternative reference.

Timestamps
----------
A sample recorded at ``t`` seconds after the recording's start is stamped
``session_start + t`` on the LSL clock (the original spacing, whatever the
speed), and pushed when the LSL clock reads ``session_start + t / speed``.
``session_start`` is the LSL clock when the outlets open plus ``lead`` seconds
(time for the consumers to connect). Both are in every stream header under
``desc/earlyturn`` (``session_start``, ``speed``), which is how
:class:`earlyturn.live.LiveSession` finds the frame origin and runs its clock
``speed`` times faster; then live frames equal the recording's frames.

Dropout
-------
``dropout`` takes the SPECs of ``earlyturn replay`` (seconds from the start;
see :func:`earlyturn.replay.parse_dropout`). On a dropped frame of a sensor
nothing of that sensor is pushed. With ``mode="disconnect"`` (default) the
sensor's outlets are also closed when its dropout begins and opened again, with
the same source ids, when it ends (a device that goes away and comes back);
with ``mode="stall"`` they stay open and just go quiet.

Recordings files
----------------
A recording of a recordings ``.npz`` (``earlyturn detect``'s input, any
sensors and frame rate) plays through :func:`framed_playback`: one stream per
sensor, named by the sensor, carrying its channels, one sample per frame
stamped in the middle of its frame, the layout that
:func:`earlyturn.live.engine.model_streams` gives a continuous detector fitted
on that file. Dropout SPECs then name that file's sensors and count frames at
its frame rate.

Faults
------
``play(faults=...)`` takes a callable that :meth:`StreamSim.play` asks before
every push: it may withhold the push (a stall), shift its timestamps (a clock
jump) and close or reopen a stream's outlet with :meth:`StreamSim.set_open`
(a restart). ``benchmarks/soak_live.py`` injects its seeded schedule this way.
"""

from __future__ import annotations

import os
import threading
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from earlyturn.data.channels import SENSORS, STREAMS
from evidence.files import atomic_write
from earlyturn.live.config import LiveError
from earlyturn.live.lsl import SIM_DESC, import_pylsl

__all__ = ["SimLog", "DEFAULT_CHUNKS", "load_for_streaming", "stream_recording", "StreamSim",
           "FramedPlayback", "framed_playback"]

#: Samples per push of each device stream (others: 1).
DEFAULT_CHUNKS: dict[str, int] = {"Myo-EMG": 2}


@dataclass
class SimLog:
    """What :func:`stream_recording` pushed, for latency measurements.

    Attributes
    ----------
    session_start, speed : float
    streams : tuple of str
        Index -> stream name for ``stream``.
    stream : ndarray of int, shape (n_pushes,)
    first, last : ndarray, shape (n_pushes,)
        Session-clock stamps of the first and last sample of each push.
    pushed : ndarray, shape (n_pushes,)
        LSL local clock right after each push returned.
    dropped : int
        Samples withheld by the dropout schedule.
    events : list of (float, str, str)
        ``(session time, stream, "closed" | "opened")``.
    """

    session_start: float
    speed: float
    streams: tuple[str, ...]
    stream: np.ndarray
    first: np.ndarray
    last: np.ndarray
    pushed: np.ndarray
    dropped: int
    events: list[tuple[float, str, str]]

    def __repr__(self) -> str:
        return (f"SimLog({len(self.pushed)} pushes of {len(self.streams)} streams, speed="
                f"{self.speed:g}, dropped={self.dropped} samples, {len(self.events)} events)")

    def save(self, path: str | os.PathLike) -> Path:
        """Write the log as ``.npz`` (no pickles) to ``path`` as given, atomically."""
        arrays = dict(session_start=self.session_start, speed=self.speed,
                      streams=np.array(self.streams), stream=self.stream, first=self.first,
                      last=self.last, pushed=self.pushed, dropped=self.dropped)
        return atomic_write(path, lambda f: np.savez(f, **arrays))


def load_for_streaming(source: str | os.PathLike, subject: str | None = None) -> Any:
    """The :class:`~earlyturn.data.recordings.Recording` to play: a file, or a dataset's first.

    Parameters
    ----------
    source : path
        An ``*.xdf`` recording, or a dataset directory (its first recording,
        or the first of ``subject``).

    Raises
    ------
    LiveError
        When nothing playable is found.
    """
    from earlyturn.data.recordings import read_recording

    p = Path(source)
    if p.is_dir():
        pattern = f"sub-{subject.removeprefix('sub-')}/**/*.xdf" if subject else "**/*.xdf"
        cands = sorted(p.glob(pattern))
        if not cands:
            raise LiveError(f"The source parameter of earlyturn stream-sim must be a recording "
                            f"or a dataset with recordings; {p} has no {pattern}.")
        p = cands[0]
    elif not p.is_file():
        raise LiveError(f"The source parameter of earlyturn stream-sim must be an XDF recording "
                        f"or a dataset directory; got {str(p)!r}, which does not exist.")
    return read_recording(p, allow_missing=True)


@dataclass
class FramedPlayback:
    """One recording of a recordings file as streams, for :class:`StreamSim`.

    Attributes
    ----------
    streams : dict of str to XDFStream
        One per sensor (named by it), its channels, one sample per frame.
    start, duration : float
        0, and the recording's frames over the frame rate (seconds).
    frame_rate : float
    sensor_of : dict of str to str
        Stream -> sensor (the stream's own name).
    name : str
        The recording's name in the file.
    """

    streams: dict[str, Any]
    start: float
    duration: float
    frame_rate: float
    sensor_of: dict[str, str]
    name: str

    def __repr__(self) -> str:
        return (f"FramedPlayback({self.name!r}, {self.duration:.1f} s at {self.frame_rate:g} "
                f"frames/s, streams={list(self.streams)})")


def framed_playback(recordings: Any, name: str | None = None) -> FramedPlayback:
    """The recording ``name`` (default: the only one) of a :class:`FramedRecordings` (or the
    path of a recordings ``.npz``) as one stream per sensor (module docstring).

    Raises
    ------
    LiveError
        Several recordings and no ``name``, or a name not in the file.
    """
    from earlyturn.data.recordings_npz import FramedRecordings, load_recordings
    from earlyturn.data.xdf import XDFStream

    recs = recordings if isinstance(recordings, FramedRecordings) else load_recordings(recordings)
    if name is None:
        if recs.n_recordings != 1:
            raise LiveError(f"The recordings {recs.path or ''} hold {recs.n_recordings} "
                            f"recordings; name the one to play")
        row = 0
    else:
        hits = np.flatnonzero(recs.recording == name)
        if not hits.size:
            raise LiveError(f"The recordings {recs.path or ''} have no recording {name!r}")
        row = int(hits[0])
    T, rate = int(recs.lengths[row]), float(recs.frame_rate)
    x = recs.frames(row)[:T]
    stamps = (np.arange(T) + 0.5) / rate
    streams, sensor_of = {}, {}
    sens = [str(v) for v in recs.sensors]
    for sensor in dict.fromkeys(sens):
        cols = [c for c, v in enumerate(sens) if v == sensor]
        labels = tuple(str(recs.channels[c]) for c in cols)
        streams[sensor] = XDFStream(sensor, "Frames", rate, labels, stamps,
                                    np.ascontiguousarray(x[:, cols], dtype=np.float32),
                                    source_id=sensor)
        sensor_of[sensor] = sensor
    return FramedPlayback(streams, 0.0, T / rate, rate, sensor_of, str(recs.recording[row]))


def _chunks(ts: np.ndarray, n: int) -> list[slice]:
    return [slice(i, min(i + n, len(ts))) for i in range(0, len(ts), n)]


class StreamSim:
    """The outlets of one simulated session; :meth:`play` pushes the recording.

    Parameters
    ----------
    recording : Recording
    speed : float
        Playback speed (1 = real time).
    dropout : str or sequence of str
        Dropout SPECs (module docstring).
    mode : str
        ``"disconnect"`` or ``"stall"``.
    loop : bool
        Start again at the end (timestamps go on increasing).
    suffix : str
        Appended to every stream name (and source id), so that parallel
        sessions on one machine do not see each other.
    lead : float
        Seconds between opening the outlets and the first sample.
    chunks : mapping of str to int, optional
        Samples per push per stream (default :data:`DEFAULT_CHUNKS`).
    lsl_config : path, optional
        See :func:`earlyturn.live.import_pylsl`.
    seed : int
        Seed of random dropout bursts.
    """

    def __init__(self, recording: Any, *, speed: float = 1.0,
                 dropout: Sequence[str] | str = (), mode: str = "disconnect", loop: bool = False,
                 suffix: str = "", lead: float = 1.0, chunks: Mapping[str, int] | None = None,
                 lsl_config: str | os.PathLike | None = None, seed: int = 0) -> None:
        from earlyturn.replay import ReplayError, parse_dropout

        if not (isinstance(speed, int | float) and np.isfinite(speed) and speed > 0):
            raise LiveError(f"The speed parameter of earlyturn stream-sim must be a positive "
                            f"number; got {speed!r} instead.")
        if mode not in ("disconnect", "stall"):
            raise LiveError(f"The mode parameter of earlyturn stream-sim must be 'disconnect' "
                            f"or 'stall'; got {mode!r} instead.")
        if not lead >= 0:
            raise LiveError(f"The lead parameter of earlyturn stream-sim must be >= 0 s; got "
                            f"{lead!r} instead.")
        self.pylsl = import_pylsl(lsl_config)
        self.recording = recording
        self.speed, self.mode, self.loop, self.suffix = float(speed), mode, bool(loop), suffix
        self.lead = float(lead)
        self.chunks = dict(DEFAULT_CHUNKS if chunks is None else chunks)
        # a recording of the paper's streams counts dropout frames at 20 Hz on its sensors; a
        # FramedPlayback at its own frame rate on its own sensors
        self.frame_rate = float(getattr(recording, "frame_rate", 20.0))
        sensor_of = getattr(recording, "sensor_of", None)
        self.sensor_of = dict(sensor_of) if sensor_of is not None else {
            n: STREAMS[n].sensor for n in recording.streams}
        self.sensors = (tuple(dict.fromkeys(self.sensor_of.values())) if sensor_of is not None
                        else SENSORS)
        try:
            self.schedule = parse_dropout(dropout, frame_rate=self.frame_rate,
                                          sensors=self.sensors, seed=seed)
        except ReplayError as exc:
            raise LiveError(str(exc).replace("earlyturn replay", "earlyturn stream-sim")) from None
        self.has_dropout = bool(dropout)
        self.names = tuple(recording.streams)
        self._outlets: dict[str, Any] = {}
        self._infos: dict[str, Any] = {}
        self.session_start = float("nan")

    def __repr__(self) -> str:
        return (f"StreamSim({len(self.names)} streams, {self.recording.duration:.1f} s, speed="
                f"{self.speed:g}, mode={self.mode!r}, loop={self.loop}, suffix={self.suffix!r})")

    def _info(self, name: str) -> Any:
        pylsl = self.pylsl
        s = self.recording.streams[name]
        spec = STREAMS.get(name)
        if spec is None:   # a FramedPlayback's stream: its own header
            from earlyturn.data.channels import StreamSpec

            spec = StreamSpec(s.name, self.sensor_of[name], s.type, float(s.srate),
                              tuple(s.labels), ("motion",) * len(s.labels), "")
        info = pylsl.StreamInfo(spec.name + self.suffix, spec.type, spec.channel_count,
                                spec.srate, pylsl.cf_float32,
                                f"earlyturn-sim:{spec.name}{self.suffix}")
        chans = info.desc().append_child("channels")
        units = dict(zip(spec.labels, spec.channel_units))
        for lab in s.labels:
            c = chans.append_child("channel")
            c.append_child_value("label", lab)
            c.append_child_value("unit", units.get(lab, ""))
        meta = info.desc().append_child(SIM_DESC)
        meta.append_child_value("session_start", repr(self.session_start))
        meta.append_child_value("speed", repr(self.speed))
        meta.append_child_value("simulated", "true")
        return info

    def open(self) -> float:
        """Open every outlet; returns the session start (LSL clock)."""
        self.session_start = float(self.pylsl.local_clock()) + self.lead
        for name in self.names:
            self._infos[name] = self._info(name)
            self._outlets[name] = self.pylsl.StreamOutlet(self._infos[name])
        return self.session_start

    def wait_for_consumers(self, timeout: float) -> bool:
        """Wait until every outlet has a consumer, at most ``timeout`` seconds."""
        end = time.monotonic() + timeout
        for o in self._outlets.values():
            if not o.wait_for_consumers(max(0.0, end - time.monotonic())):
                return False
        return True

    def close(self) -> None:
        """Close every outlet."""
        self._outlets.clear()

    def play(self, stop: threading.Event | None = None, duration: float | None = None,
             faults: Callable[[str, float], float | None] | None = None) -> SimLog:
        """Push the recording (once, or on and on with ``loop`` until ``stop`` or ``duration``).

        Parameters
        ----------
        stop : threading.Event, optional
        duration : float, optional
            Session seconds to play at most.
        faults : callable, optional
            ``faults(stream, t)``, called before each push with the session
            seconds ``t`` of its last sample (after the wait for its time):
            ``None`` withholds the push (counted in ``dropped``), a number
            shifts its timestamps by that many seconds (0: as recorded). It may
            call :meth:`set_open` to close or reopen outlets; a push to a
            closed outlet is withheld.

        Returns
        -------
        SimLog
        """
        if not self._outlets:
            self.open()
        rec, pylsl = self.recording, self.pylsl
        t0, speed = self.session_start, self.speed
        # one table of pushes over all streams, in time order
        rows = []
        for j, name in enumerate(self.names):
            s = rec.streams[name]
            rel = s.timestamps - rec.start
            order = np.argsort(rel, kind="stable")
            for sl in _chunks(rel[order], int(self.chunks.get(name, 1))):
                idx = order[sl]
                rows.append((float(rel[idx].max()), j, idx))
        rows.sort(key=lambda r: (r[0], r[1]))
        rate = self.frame_rate
        n_frames = int(np.ceil(rec.duration * rate)) + 1
        mask = (self.schedule.mask(n_frames, list(self.sensors)) if self.has_dropout
                else np.zeros((n_frames, len(self.sensors)), bool))
        sens_col = {n: list(self.sensors).index(self.sensor_of[n]) for n in self.names}
        log_s, log_f, log_l, log_p = [], [], [], []
        events: list[tuple[float, str, str]] = []
        withheld = 0
        offset = 0.0
        done = False
        while not done:
            for t_rel, j, idx in rows:
                t_sess = offset + t_rel
                if duration is not None and t_sess > duration:
                    done = True
                    break
                if stop is not None and stop.is_set():
                    done = True
                    break
                name = self.names[j]
                s = rec.streams[name]
                rel = s.timestamps[idx] - rec.start
                fr = np.clip(np.floor(rel * rate).astype(np.int64), 0, n_frames - 1)
                gone = mask[fr, sens_col[name]]
                due = t0 + t_sess / speed
                wait = due - pylsl.local_clock()
                if wait > 0:
                    time.sleep(wait)
                if self.mode == "disconnect":
                    self._connect(name, not bool(gone[-1]), t_sess, events)
                keep = ~gone
                shift = 0.0
                if faults is not None:
                    shift = faults(name, t_sess)
                    if shift is None or name not in self._outlets:
                        keep[:] = False
                withheld += int((~keep).sum())
                if not keep.any() or name not in self._outlets:
                    continue
                ts = (t0 + offset + float(shift) + rel[keep]).tolist()
                self._outlets[name].push_chunk(np.ascontiguousarray(s.values[idx][keep],
                                                                    dtype=np.float32), ts)
                log_p.append(pylsl.local_clock())
                log_s.append(j)
                log_f.append(ts[0])
                log_l.append(ts[-1])
            else:
                if not self.loop:
                    done = True
            offset += rec.duration
        return SimLog(t0, speed, self.names, np.asarray(log_s, dtype=np.int64),
                      np.asarray(log_f), np.asarray(log_l), np.asarray(log_p), withheld, events)

    def set_open(self, name: str, up: bool) -> bool:
        """Open (``up``) or close the outlet of stream ``name``; whether that changed anything.

        A reopened outlet has the header and source id it had (a device that
        restarts): LSL's recovery in the consumers' inlets picks it up again.
        """
        if up and name not in self._outlets:
            self._outlets[name] = self.pylsl.StreamOutlet(self._infos[name])
            return True
        if not up and name in self._outlets:
            del self._outlets[name]
            return True
        return False

    def _connect(self, name: str, up: bool, t: float, events: list) -> None:
        if self.set_open(name, up):
            events.append((t, name, "opened" if up else "closed"))


def stream_recording(source: Any, *, wait: float = 10.0, stop: threading.Event | None = None,
                     duration: float | None = None, **kwargs: Any) -> SimLog:
    """Open the outlets, wait for consumers (at most ``wait`` s), play, close.

    ``source`` is a Recording or a path (:func:`load_for_streaming`); other
    keywords go to :class:`StreamSim`.
    """
    rec = source if hasattr(source, "streams") else load_for_streaming(source)
    sim = StreamSim(rec, **kwargs)
    sim.open()
    try:
        if wait:
            sim.wait_for_consumers(wait)
        return sim.play(stop=stop, duration=duration)
    finally:
        sim.close()
