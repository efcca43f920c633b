"""The live fusion engine: pushed samples in, one fused :class:`LiveFrame` per 20 Hz frame out.

:class:`LiveFusion` cuts 20 Hz frames *by timestamp* with the recordings' own
:class:`~earlyturn.data.framing.FrameAligner` (so that live equals replay),
runs the streaming ``step`` of every feature pipeline, every per-sensor model
and the fusion, and decides when each frame goes out. It is given samples
(``push``) and the time (``poll``) and hands out :class:`LiveFrame` results; it
knows nothing of LSL, so that it is testable without a network
(:class:`~earlyturn.live.session.LiveSession` connects it to the streams).

When a frame goes out, and what happens to late, non-monotonic and invalid
samples, is the emission policy of ``docs/live.md``, "When a frame goes out:
latency and lateness"; it is written there only, and :meth:`LiveFusion.poll`
implements it.

Equal to replay
---------------
Per frame the engine does what :func:`earlyturn.replay.replay` does over a
whole recording: hold each channel's last value over gaps (leading gaps 0),
featurise with the saved pipelines (their streaming ``step`` equals their batch
``transform``), and fuse with the sensors dropped on frames without data; the
context and the temporal recursion restart every ``window`` frames (the
expected segment length of the manifest). Given the same samples, live and
replay give the same beliefs (tested on loopback with the simulator).

Examples
--------
The engine alone, on samples given by hand (``model`` is a
:class:`~earlyturn.experiments.FusionModel`)::

    engine = LiveFusion(model, start=0.0)
    engine.push("Myo-EMG", emg, emg_times, now=0.2)
    for frame in engine.poll(now=0.2):
        print(frame.index, frame.belief, frame.present)
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from earlyturn.data.channels import STREAM_ORDER, STREAMS, StreamSpec
from earlyturn.data.framing import FRAME_RATE, FrameAligner, hold_fill
from earlyturn.live.config import LiveConfig, LiveError

__all__ = ["LiveFrame", "LiveFusion", "SLOW_LOOKAHEAD", "FUTURE_HORIZON", "lookahead",
           "output_labels", "frame_row"]


@dataclass(frozen=True)
class LiveFrame:
    """The fused result of one 20 Hz frame, as published.

    Attributes
    ----------
    index : int
        Frame number from the session start.
    time : float
        Frame start in seconds from the session start (``index / rate``).
    belief, plausibility : dict of str to float
        bel and pl of each hypothesis.
    conflict : float
        Conflict K of the frame's combination.
    decision : int
        Pignistic arg-max (label index; -1 when the fused mass is vacuous).
    present : dict of str to bool
        Per sensor: had data in the frame and took part in the fusion.
    connected : dict of str to bool
        Per sensor: some stream of it delivered within ``timeout`` at emission.
    by : str
        ``"data"`` (every holding stream had passed the frame's end) or
        ``"deadline"`` (``grace`` ran out).
    emitted : float
        Session-clock time of emission.
    """

    index: int
    time: float
    belief: dict[str, float]
    plausibility: dict[str, float]
    conflict: float
    decision: int
    present: dict[str, bool]
    connected: dict[str, bool]
    by: str
    emitted: float

    def __repr__(self) -> str:
        h = list(self.belief)[-1]
        gone = [s for s, p in self.present.items() if not p]
        return (f"LiveFrame({self.index}, t={self.time:.2f} s, bel({h})={self.belief[h]:.3f}, "
                f"pl={self.plausibility[h]:.3f}, K={self.conflict:.3f}, decision={self.decision}"
                f"{', dropped ' + '+'.join(gone) if gone else ''})")


#: A slow stream's next sample is not due before this fraction of its period after its
#: last one (10 % margin for jitter): its data counts as complete up to there.
SLOW_LOOKAHEAD = 0.9


#: Seconds after the session clock's ``now`` past which a sample's timestamp cannot be right
#: (a device clock that jumped forward): such samples are dropped and counted as invalid,
#: instead of being held, with their memory, until the clock reaches them.
FUTURE_HORIZON = 1.0


def lookahead(spec: StreamSpec) -> float:
    """How far past its last sample a stream's data is known complete (s): 0 but for slow streams."""
    return SLOW_LOOKAHEAD / spec.srate if "slow" in spec.kinds else 0.0


class _Feed:
    __slots__ = ("spec", "lookahead", "last_ts", "last_seen", "non_monotonic", "invalid",
                 "samples")

    def __init__(self, spec: StreamSpec) -> None:
        self.spec = spec
        self.lookahead = lookahead(spec)
        self.last_ts = -np.inf       # highest timestamp received
        self.last_seen = -np.inf     # session-clock time of the last chunk
        self.non_monotonic = 0
        self.invalid = 0
        self.samples = 0


class LiveFusion:
    """Live framing, featurisation and fusion of pushed samples; no networking.

    Parameters
    ----------
    model : FusionModel or path
        A fitted :class:`~earlyturn.experiments.FusionModel`, or the directory
        that :meth:`~earlyturn.experiments.FusionModel.save` wrote (loaded with
        :func:`~earlyturn.experiments.load_fusion_model`, as replay does).
    start : float
        Session-clock time where frame 0 begins.
    timeout, grace : float
        See :class:`LiveConfig` and the emission policy (``docs/live.md``).
    window : int, optional
        Frames after which the context and the recursion restart (default the
        model's expected segment length, as replay).
    horizon : float or None
        Samples stamped more than this many seconds after the ``now`` of their
        :meth:`push` are dropped and counted in :attr:`invalid` (default
        :data:`FUTURE_HORIZON`); None accepts any stamp, for feeding a whole
        recording at once.

    Attributes
    ----------
    streams : tuple of str
        The spec streams fed: every stream of the model's sensors.
    sensors : list of str
        The model's sensors, the order of the flags in the output.
    """

    def __init__(self, model: Any, start: float, *, timeout: float = 0.5, grace: float = 0.05,
                 window: int | None = None, horizon: float | None = FUTURE_HORIZON) -> None:
        from earlyturn.models import load_fusion_model

        if isinstance(model, str | os.PathLike):
            model = load_fusion_model(model)
        if getattr(model.config, "combiner", "rule") != "rule":
            raise LiveError(f"The live engine fuses a rule-based fusion model (e.g. "
                            f"DIR/models/fusion_paper of `earlyturn run`); the model "
                            f"{model.config.name!r} is a {model.config.combiner!r} fusion, which "
                            f"`earlyturn replay` runs but the live engine does not stream yet.")
        cfg = LiveConfig(timeout=timeout, grace=grace, window=window)  # validates
        if horizon is not None and not (isinstance(horizon, int | float) and horizon >= 0):
            raise LiveError(f"The horizon parameter of LiveFusion must be None or a number of "
                            f"seconds >= 0; got {horizon!r} instead.")
        self.horizon = None if horizon is None else float(horizon)
        self.model = model
        self.timeout, self.grace = float(cfg.timeout), float(cfg.grace)
        self.sensors: list[str] = list(model.sensors_)
        self.hypotheses: list[str] = [str(h) for h in model.frame_]
        self.rate = float(getattr(model, "frame_rate_", FRAME_RATE) or FRAME_RATE)
        self.streams: tuple[str, ...] = tuple(n for n in STREAM_ORDER
                                              if STREAMS[n].sensor in self.sensors)
        self.aligner = FrameAligner(start, [STREAMS[n] for n in self.streams], rate=self.rate)
        self.start = float(start)
        chans = list(self.aligner.channels)
        self._cols: dict[str, np.ndarray] = {}
        for s in self.sensors:
            need = [str(c) for c in model.pipelines_[s].channels_in_]
            lost = [c for c in need if c not in chans]
            if lost:
                raise LiveError(f"The {s!r} model reads channels {lost} that no stream of the "
                                f"spec carries; the live streams give {chans}.")
            self._cols[s] = np.array([chans.index(c) for c in need], dtype=np.int64)
        self._sensor_col = [list(self.aligner.sensors).index(s) for s in self.sensors]
        self.window = int(round(window or model.expected_length_))
        self.fusion = model.fusion(expected_length=self.window)
        self._n_extra = len(self.fusion.sources) - len(self.sensors)
        for s in self.sensors:
            model.pipelines_[s].reset(())
        self._held: np.ndarray | None = None
        self._feeds = {n: _Feed(STREAMS[n]) for n in self.streams}
        self.n_emitted = 0
        self.n_deadline = 0

    def __repr__(self) -> str:
        return (f"LiveFusion(sensors={self.sensors}, start={self.start:.3f}, rate={self.rate:g}, "
                f"window={self.window}, timeout={self.timeout:g}, grace={self.grace:g}, "
                f"emitted={self.n_emitted})")

    # -- counters -------------------------------------------------------------------------
    @property
    def late(self) -> dict[str, int]:
        """Per stream, samples dropped because their frame had been emitted."""
        return dict(self.aligner.late)

    @property
    def non_monotonic(self) -> dict[str, int]:
        """Per stream, samples stamped before an earlier-received one."""
        return {n: f.non_monotonic for n, f in self._feeds.items()}

    @property
    def invalid(self) -> dict[str, int]:
        """Per stream, samples dropped for a non-finite timestamp or one past the horizon."""
        return {n: f.invalid for n, f in self._feeds.items()}

    @property
    def received(self) -> dict[str, int]:
        """Per stream, samples received (valid timestamps)."""
        return {n: f.samples for n, f in self._feeds.items()}

    @property
    def next_frame(self) -> int:
        return self.aligner.next_frame

    def frame_of(self, t: Any) -> np.ndarray:
        """Frame number of session times ``t`` (negative before the start)."""
        return np.floor((np.asarray(t, dtype=np.float64) - self.start) * self.rate).astype(
            np.int64)

    def frame_end(self, k: int) -> float:
        """Session-clock end of frame ``k``."""
        return self.start + (k + 1) / self.rate

    def connected(self, stream: str, now: float) -> bool:
        """Whether ``stream`` delivered a chunk within its timeout before ``now``.

        The timeout of a stream is ``max(timeout, 2.5 / srate)``: a 2 Hz stream
        is not late after 0.5 s of silence.
        """
        f = self._feeds[stream]
        return now - f.last_seen <= max(self.timeout, 2.5 / f.spec.srate)

    def last_seen(self, stream: str) -> float:
        """Session-clock arrival of the last chunk of ``stream`` (-inf before the first)."""
        return self._feeds[stream].last_seen

    # -- input ----------------------------------------------------------------------------
    def push(self, stream: str, samples: Any, timestamps: Any, now: float) -> None:
        """Add a chunk of one stream (channels already in spec order).

        Parameters
        ----------
        stream : str
            One of :attr:`streams`.
        samples : array-like, shape (n, C_spec)
        timestamps : array-like, shape (n,)
            Session-clock seconds; any order.
        now : float
            Session-clock arrival time of the chunk.

        Raises
        ------
        LiveError
            Unknown stream, or samples of the wrong shape.
        """
        feed = self._feeds.get(stream)
        if feed is None:
            raise LiveError(f"The stream parameter of LiveFusion.push must be one of "
                            f"{list(self.streams)}; got {stream!r} instead.")
        ts = np.atleast_1d(np.asarray(timestamps, dtype=np.float64))
        v = np.asarray(samples, dtype=np.float64)
        if v.ndim == 1 and ts.shape[0] == 1:
            v = v[None, :]
        if v.ndim != 2 or ts.ndim != 1 or v.shape != (ts.shape[0], feed.spec.channel_count):
            raise LiveError(f"The samples of stream {stream!r} given to LiveFusion.push must "
                            f"have shape ({ts.shape[0]}, {feed.spec.channel_count}); got "
                            f"{v.shape} instead.")
        feed.last_seen = max(feed.last_seen, float(now))
        ok = np.isfinite(ts)
        if self.horizon is not None:
            ok &= ts <= float(now) + self.horizon  # NaN compares False: already out
        if not ok.all():
            feed.invalid += int((~ok).sum())
            ts, v = ts[ok], v[ok]
        if not len(ts):
            return
        prev = np.maximum.accumulate(np.concatenate([[feed.last_ts], ts]))[:-1]
        feed.non_monotonic += int((ts < prev).sum())
        feed.last_ts = max(feed.last_ts, float(ts.max()))
        feed.samples += len(ts)
        self.aligner.push(stream, v, ts)

    # -- output ---------------------------------------------------------------------------
    def _ready(self, now: float) -> tuple[int, int]:
        """How many frames may go out now: by data, and in all (by data or deadline)."""
        k0 = self.aligner.next_frame
        ended = self.aligner.ready_frames(now)
        if ended <= k0:
            return 0, 0
        holding = [f for n, f in self._feeds.items() if self.connected(n, now)]
        if holding:
            mark = min(f.last_ts + f.lookahead for f in holding)
            by_data = self.aligner.ready_frames(mark)
        else:
            by_data = ended
        by_deadline = self.aligner.ready_frames(now - self.grace)
        n_data = max(0, min(by_data, ended) - k0)
        n_all = max(n_data, max(0, min(by_deadline, ended) - k0))
        return n_data, n_all

    def poll(self, now: float, limit: int | None = None) -> list[LiveFrame]:
        """Emit every frame that is ready at session time ``now`` (``docs/live.md``).

        Parameters
        ----------
        now : float
            Session-clock time.
        limit : int, optional
            Emit at most this many (the rest stay pending).

        Returns
        -------
        list of LiveFrame
            In frame order, consecutive, possibly empty.
        """
        n_data, n_all = self._ready(now)
        if limit is not None:
            n_all = min(n_all, max(int(limit), 0))
            n_data = min(n_data, n_all)
        if n_all == 0:
            return []
        k0 = self.aligner.next_frame
        chunk = self.aligner.pop_ready(self.start + (k0 + n_all) / self.rate)
        conn = {s: any(self.connected(n, now) for n in self.streams if STREAMS[n].sensor == s)
                for s in self.sensors}
        filled, self._held = hold_fill(chunk.frames, self._held)
        filled = np.nan_to_num(filled, nan=0.0)
        out = []
        for j in range(len(chunk.index)):
            k = int(chunk.index[j])
            if k % self.window == 0:
                self.fusion.reset(())
            drop = chunk.dropout[j, self._sensor_col]
            inputs = {s: self.model.pipelines_[s].step(filled[j, self._cols[s]])
                      for s in self.sensors}
            dropped = np.concatenate([drop, np.zeros(self._n_extra, dtype=bool)])
            res = self.fusion.step(inputs, dropped=dropped)
            out.append(self._frame(k, res, drop, conn, "data" if j < n_data else "deadline",
                                   now))
        self.n_emitted += len(out)
        self.n_deadline += max(0, len(out) - n_data)
        return out

    def _frame(self, k: int, res: Any, drop: np.ndarray, conn: dict[str, bool], by: str,
               now: float) -> LiveFrame:
        fused = res.fused
        bel = {h: float(fused.belief(h)) for h in self.hypotheses}
        pl = {h: float(fused.plausibility(h)) for h in self.hypotheses}
        # the frame's decision is the fusion's own (evidence.decide, as replay's)
        return LiveFrame(k, k / self.rate, bel, pl, float(res.conflict),
                         int(res.decision), {s: not bool(d) for s, d in
                                                 zip(self.sensors, drop)}, dict(conn), by,
                         float(now))


def output_labels(sensors: Sequence[str], hypothesis: str = "requesting") -> tuple[str, ...]:
    """Channel labels of the belief outlet, in order.

    >>> output_labels(["myo", "kinect"])
    ('frame', 'belief_requesting', 'plausibility_requesting', 'conflict', 'decision', \
'present_myo', 'present_kinect', 'connected_myo', 'connected_kinect')
    """
    return (("frame", f"belief_{hypothesis}", f"plausibility_{hypothesis}", "conflict",
             "decision") + tuple(f"present_{s}" for s in sensors)
            + tuple(f"connected_{s}" for s in sensors))


def frame_row(f: LiveFrame, sensors: Sequence[str], hypothesis: str) -> list[float]:
    """The outlet's sample for one frame, in the order of :func:`output_labels`."""
    return ([float(f.index), f.belief[hypothesis], f.plausibility[hypothesis], f.conflict,
             float(f.decision)] + [float(f.present[s]) for s in sensors]
            + [float(f.connected[s]) for s in sensors])
