"""The live session: LSL inlets -> :class:`~earlyturn.live.engine.LiveFusion` -> the belief outlet.

:class:`LiveSession` resolves one inlet per device stream of the models'
sensors, moves samples from the inlets to the engine and frames from the engine
to the outlet, looks again every 0.25 s for the streams not found at start
(a device that goes away and comes back under the same source id is picked
up again by LSL's recovery), logs when a stream connects, stalls past
``timeout`` or is refused, and can record what it received and decided to XDF.
How the streams are found and read is in :mod:`earlyturn.live.lsl`; when a
frame goes out is the engine's (``docs/live.md``).
"""

from __future__ import annotations

import math
import os
import socket
import threading
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from earlyturn.data.channels import STREAM_ORDER, STREAMS
from earlyturn.live.config import LiveConfig, LiveError, StreamSelector
from earlyturn.live.engine import LiveFrame, LiveFusion, is_continuous, load_model, model_streams
from earlyturn.live.lsl import DeviceInlet, import_pylsl, open_outlet, resolve, sim_session

__all__ = ["LiveSession", "LiveSummary", "iter_frames"]


# ----------------------------------------------------------------------------- the session

@dataclass
class LiveSummary:
    """What a :class:`LiveSession` did.

    Attributes
    ----------
    frames : list of LiveFrame
        Every frame emitted, in order (kept when ``keep_frames``; else empty).
    published : ndarray, shape (n_frames,)
        LSL local clock when each frame was pushed to the outlet (kept when
        ``keep_frames``; else empty, so that a session of hours keeps nothing
        per frame).
    n_frames, n_deadline : int
        Frames emitted, and of those by the deadline.
    late, non_monotonic, invalid, received : dict of str to int
        Per stream (see :class:`LiveFusion`).
    connections : list of (float, str, str)
        ``(session time, stream, what)``: ``"resolved"``, ``"connected"``,
        ``"disconnected"``, or ``"refused: <reason>"`` for a stream that
        appeared while running and did not fit its spec.
    recording : Path or None
    """

    frames: list[LiveFrame]
    published: np.ndarray
    n_frames: int
    n_deadline: int
    late: dict[str, int]
    non_monotonic: dict[str, int]
    invalid: dict[str, int]
    received: dict[str, int]
    connections: list[tuple[float, str, str]]
    recording: Path | None = None

    def __repr__(self) -> str:
        late = sum(self.late.values())
        return (f"LiveSummary({self.n_frames} frames, {self.n_deadline} by deadline, "
                f"{late} late samples, recording={self.recording})")


class LiveSession:
    """LSL inlets -> :class:`LiveFusion` -> the belief outlet (and an optional XDF file).

    Parameters
    ----------
    models : path, ContinuousFusion or FusionModel
        The model the engine hosts (:class:`LiveFusion`): a continuous
        detector (``ContinuousFusion.save``'s directory or file) or a segment
        fusion model (``earlyturn run`` writes ``OUT/models/fusion``).
    config : LiveConfig, optional
    record : path, optional
        Write what was received and what was decided to this XDF file (and an
        empty ``*_events.tsv`` beside it) when the session closes; it replays
        with ``earlyturn replay``.
    lsl_config : path, optional
        See :func:`import_pylsl` (default: loopback).
    keep_frames : bool
        Keep every :class:`LiveFrame` in the summary (default True).

    Notes
    -----
    The session clock and the frame origin come from the streams when they are
    the simulator's (``desc/earlyturn/session_start`` and ``speed``); otherwise
    frame 0 starts at the LSL clock when :meth:`run` starts and speed is 1.
    Streams on another host are moved to this host's clock with
    ``inlet.time_correction()`` (refreshed every 5 s); streams on this host are
    taken as stamped (their clock is ours).
    """

    def __init__(self, models: Any, config: LiveConfig | None = None, *,
                 record: str | os.PathLike | None = None,
                 lsl_config: str | os.PathLike | None = None, keep_frames: bool = True) -> None:
        self.pylsl = import_pylsl(lsl_config)
        self.model = load_model(models) if isinstance(models, str | os.PathLike) else models
        self.config = config or LiveConfig()
        self.record = None if record is None else Path(record)
        self.keep_frames = keep_frames
        self.continuous = is_continuous(self.model)
        if self.continuous:
            m = self.model
            m._require_fitted("LiveSession")
            specs, _ = model_streams(m.channels_, m.sensors_, m.frame_rate_)
            self.sensors = list(dict.fromkeys(m.sensors_))
            self.hypothesis = "request"
        else:
            self.sensors = list(self.model.sensors_)
            self.hypothesis = [str(h) for h in self.model.frame_][-1]
            specs = [STREAMS[n] for n in STREAM_ORDER if STREAMS[n].sensor in self.sensors]
        self.specs = {sp.name: sp for sp in specs}
        self.streams = tuple(self.specs)
        self._inlets = {n: DeviceInlet(self._selector(n)) for n in self.streams}
        # what went into frames, per stream, for the record: stamps and values
        self._kept: dict[str, tuple[list[np.ndarray], list[np.ndarray]]] = {
            n: ([], []) for n in self.streams}
        self._outlet: Any = None
        self.engine: LiveFusion | None = None
        self._t0_local = 0.0
        self._speed = 1.0
        self._out_ts: list[float] = []
        self._out_rows: list[list[float]] = []
        self._connections: list[tuple[float, str, str]] = []
        self._host = socket.gethostname()
        self._sim: tuple[float, float] | None = None

    def __repr__(self) -> str:
        found = [n for n, i in self._inlets.items() if i.inlet is not None]
        return (f"LiveSession(sensors={self.sensors}, streams found {len(found)}/"
                f"{len(self.streams)}, output={self.config.output_name!r})")

    def _selector(self, name: str) -> StreamSelector:
        if name in STREAMS and self.specs[name] is STREAMS[name]:
            return self.config.selector(name)
        # a stream of a continuous model's own sensors (earlyturn.live.engine.model_streams),
        # found by its sensor's name plus the suffix of --suffix
        return StreamSelector(name, name=name + self.config.name_suffix, layout=self.specs[name])

    # -- resolution -------------------------------------------------------------------------
    def _open(self, name: str, info: Any) -> None:
        full = self._inlets[name].open(self.pylsl, info)
        self._connections.append((self._now(), name, "resolved"))
        self._sim = self._sim or sim_session(full)

    def connect(self, timeout: float | None = None) -> list[str]:
        """Resolve the streams, waiting up to ``timeout`` (default ``resolve_timeout``) for all.

        Returns
        -------
        list of str
            The spec streams not found (they are looked for again while running).

        Raises
        ------
        LiveError
            A found stream does not carry the channels its spec needs.
        """
        pylsl = self.pylsl
        wait = self.config.resolve_timeout if timeout is None else float(timeout)
        deadline = time.monotonic() + wait
        while True:
            want = {n: s.selector for n, s in self._inlets.items() if s.inlet is None}
            if want:
                for name, info in resolve(pylsl, want, max(0.05, deadline - time.monotonic())):
                    self._open(name, info)
            missing = [n for n, s in self._inlets.items() if s.inlet is None]
            if not missing or time.monotonic() >= deadline:
                for n in missing:  # looked for in the background while running
                    self._inlets[n].look_for(pylsl)
                return missing

    def _now(self, local: float | None = None) -> float:
        local = self.pylsl.local_clock() if local is None else local
        return self._t0_local + self._speed * (local - self._t0_local)

    def _make_outlet(self) -> None:
        pylsl = self.pylsl
        labels = self.engine.output_labels()
        sid = self.config.output_source_id or f"{self.config.output_name}@{self._host}"
        units = ["frame" if lab == "frame" else "label" if lab in ("decision", "trigger")
                 else "flag" if lab.startswith(("present", "connected")) else "probability"
                 for lab in labels]
        meta = {"hypotheses": ",".join(self.engine.hypotheses),
                "frame_rate": repr(self.engine.rate),
                "session_start": repr(self.engine.start),
                "window": str(self.engine.window)}
        if self.continuous:
            meta["classes"] = ",".join(self.model.classes_)
            meta["rule"] = repr(self.model.rule_)
        self._outlet = open_outlet(pylsl, self.config.output_name, "Belief", labels, units,
                                   self.engine.rate, pylsl.cf_double64, sid, meta)

    # -- running ----------------------------------------------------------------------------
    def start(self) -> LiveFusion:
        """Resolve (if not yet), fix the session clock, build the engine, open the outlet.

        Called by :meth:`run`; call it first to attach a consumer to the outlet
        before the first frame. Returns the engine.
        """
        pylsl = self.pylsl
        if all(s.inlet is None for s in self._inlets.values()):
            self.connect()
        if self._sim is not None:
            self._t0_local, self._speed = self._sim
            start = self._sim[0]
        else:
            self._t0_local, self._speed = pylsl.local_clock(), 1.0
            start = self._t0_local
        self.engine = LiveFusion(self.model, start, timeout=self.config.timeout,
                                 grace=self.config.grace, window=self.config.window)
        self._make_outlet()
        return self.engine

    def run(self, duration: float | None = None, *, max_frames: int | None = None,
            stop: threading.Event | None = None,
            on_frame: Callable[[LiveFrame], None] | None = None,
            idle_stop: float | None = None) -> LiveSummary:
        """Run until ``duration`` seconds of frames, ``max_frames``, ``stop``, or idleness.

        Parameters
        ----------
        duration : float, optional
            Session seconds of frames to emit.
        max_frames : int, optional
            Frames to emit.
        stop : threading.Event, optional
            Set from another thread to end the session.
        on_frame : callable, optional
            Called with each frame after it is published.
        idle_stop : float, optional
            End when no stream has delivered for this many session seconds
            (after at least one did).

        Returns
        -------
        LiveSummary
        """
        pylsl = self.pylsl
        if self.engine is None:
            self.start()
        limit = max_frames if max_frames is not None else (
            None if duration is None else int(math.floor(duration * self.engine.rate + 1e-9)))
        frames: list[LiveFrame] = []
        published: list[float] = []  # with keep_frames only: one float per frame adds up
        n_out = 0
        was = {n: False for n in self.streams}
        last_offsets = -np.inf
        ever = False
        try:
            while True:
                got = False
                local = pylsl.local_clock()
                if local - last_offsets > 5.0:
                    self._refresh_offsets()
                    last_offsets = local
                for name, slot in self._inlets.items():
                    if slot.inlet is None:
                        self._retry(name, slot, local)
                        continue
                    data, ts = self._pull(slot)
                    if ts is None:
                        continue
                    got = ever = True
                    now = self._now()
                    tsn = ts + slot.offset  # stamped on the session clock already
                    vals = data[:, slot.cols]
                    if self.record is not None:
                        # keep what goes into frames: late samples are counted, not kept,
                        # so that replaying the record gives the live beliefs
                        keep = self.engine.frame_of(tsn) >= self.engine.next_frame
                        kept_ts, kept_vals = self._kept[name]
                        kept_ts.append(tsn[keep])
                        kept_vals.append(vals[keep].astype(np.float32))
                    self.engine.push(name, vals, tsn, now)
                now = self._now()
                for name in self.streams:
                    c = self.engine.connected(name, now)
                    if c != was[name]:
                        self._connections.append((now, name, "connected" if c else
                                                  "disconnected"))
                        was[name] = c
                room = None if limit is None else limit - self.engine.n_emitted
                new = self.engine.poll(now, room)
                for f in new:
                    row = self.engine.row(f)
                    self._outlet.push_sample(row, self._local_of(self.engine.start + f.time))
                    n_out += 1
                    if self.keep_frames:
                        published.append(pylsl.local_clock())
                        frames.append(f)
                    if self.record is not None:
                        self._out_ts.append(self.engine.start + f.time)
                        self._out_rows.append(row)
                    if on_frame is not None:
                        on_frame(f)
                if limit is not None and n_out >= limit:
                    break
                if stop is not None and stop.is_set():
                    break
                if idle_stop is not None and ever and not any(
                        now - self.engine.last_seen(n) <= idle_stop for n in self.streams):
                    # flush what the data already covers, then stop
                    break
                if not got:
                    time.sleep(0.0005)
        finally:
            rec = self._write_record() if self.record is not None else None
        e = self.engine
        return LiveSummary(frames, np.asarray(published), e.n_emitted, e.n_deadline, e.late,
                           e.non_monotonic, e.invalid, e.received, list(self._connections), rec)

    def _local_of(self, t: float) -> float:
        """Session time -> LSL local clock (for the outlet's timestamps)."""
        return self._t0_local + (t - self._t0_local) / self._speed

    def _pull(self, slot: DeviceInlet) -> tuple[np.ndarray | None, np.ndarray | None]:
        # The samples may be a view of the inlet's buffer, valid until its next pull; the
        # caller copies what it keeps (``data[:, cols]``).
        return slot.pull(self._log_pull_error)

    def _log_pull_error(self, stream: str, exc: Exception) -> None:
        # a pull that fails (pylsl raises only when recovery is off) is logged, not fatal
        self._connections.append((self._now(), stream, f"error: {exc}"))

    def _retry(self, name: str, slot: DeviceInlet, local: float) -> None:
        if local < slot.next_try:
            return
        slot.next_try = local + 0.25
        found = slot.found()
        if found:
            try:
                self._open(name, found[0])
            except LiveError as exc:
                # a stream that appears while running and does not fit is not used (the
                # session goes on with the sensor dropped); the summary says why
                slot.inlet = None
                slot.next_try = local + 5.0
                self._connections.append((self._now(), name, f"refused: {exc}"))

    def _refresh_offsets(self) -> None:
        for slot in self._inlets.values():
            if slot.is_remote(self._host):
                try:
                    slot.refresh_offset()
                except Exception:  # noqa: BLE001 - keep the last offset; counted as an event
                    self._connections.append((self._now(), slot.selector.stream,
                                              "time_correction failed"))

    def _write_record(self) -> Path:
        from earlyturn.data.recordings import Events, write_events, events_path_for
        from earlyturn.data.xdf import XDFStream, write_xdf

        e = self.engine
        streams = []
        for name, slot in self._inlets.items():
            spec = self.specs[name]
            kept_ts, kept_vals = self._kept[name]
            ts = np.concatenate(kept_ts) if kept_ts else np.zeros(0)
            vals = np.concatenate(kept_vals) if kept_vals else np.zeros(
                (0, spec.channel_count), np.float32)
            streams.append(XDFStream(spec.name, spec.type, spec.srate, spec.labels, ts, vals,
                                     units=tuple(spec.channel_units),
                                     source_id=slot.source_id or spec.name))
        labels = e.output_labels()
        streams.append(XDFStream(self.config.output_name, "Belief", e.rate, labels,
                                 np.asarray(self._out_ts, dtype=np.float64),
                                 np.asarray(self._out_rows, dtype=np.float64).reshape(
                                     -1, len(labels)),
                                 source_id=self.config.output_source_id or
                                 self.config.output_name))
        n = e.n_emitted
        header = {"recording_start": repr(float(e.start)),
                  "recording_duration": repr(max(n, 1) / e.rate),
                  "earlyturn_live": "true", "frames": str(n)}
        write_events(events_path_for(self.record), Events([], [], [], []))
        write_xdf(self.record, streams, header=header)
        return self.record

    def close(self) -> None:
        """Close the inlets and the outlet (idempotent)."""
        for slot in self._inlets.values():
            slot.close()
        self._outlet = None

    def __enter__(self) -> LiveSession:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def iter_frames(summary: LiveSummary) -> Iterator[LiveFrame]:
    """The frames of a summary (convenience for tests and docs)."""
    return iter(summary.frames)
