"""The streaming engine: samples in, one fused :class:`LiveFrame` per frame out.

:class:`LiveFusion` is the one engine of ``earlyturn live``, ``earlyturn
replay`` and (through its batch twin) ``earlyturn detect``. It cuts frames *by
timestamp* at the model's frame rate with the recordings' own
:class:`~earlyturn.data.framing.FrameAligner`, runs the model's per-frame step,
and decides when each frame goes out. It is given samples (``push``) and the
time (``poll``) and hands out :class:`LiveFrame` results; it knows nothing of
LSL, so that it is testable without a network
(:class:`~earlyturn.live.session.LiveSession` connects it to the streams;
:func:`earlyturn.replay.replay` feeds it a file). ``docs/detection.md``, "One
engine", says why it is built this way.

The model it hosts
------------------
- a :class:`~earlyturn.continuous.ContinuousFusion` (``earlyturn detect``'s
  detector): the frame rate, sensors, channels and classes are the model's,
  i.e. those of the file it was fitted on. Its streams are
  :func:`model_streams`: the paper's device streams at their native rates when
  the model reads the paper's channels (a dataset of ``earlyturn simulate``),
  else one stream per sensor carrying that sensor's channels, one sample per
  frame. Each frame goes through :meth:`ContinuousFusion.step
  <earlyturn.continuous.ContinuousFusion.step>` (equal to its batch ``run``,
  which ``detect`` uses), and the act-now rule's trigger rides on the frame
  (:attr:`LiveFrame.trigger`).
- a segment fusion model (:class:`~earlyturn.experiments.FusionModel`, the
  paper's): the paper's streams of its sensors, 20 Hz, its feature pipelines'
  and fusion's streaming ``step``, the context and the recursion restarting
  every ``window`` frames (the expected segment length), as
  :func:`earlyturn.replay.replay` does over a whole recording (tested equal).

When a frame goes out, and what happens to late, non-monotonic and invalid
samples, is the emission policy of ``docs/live.md``, "When a frame goes out:
latency and lateness"; it is written there only, and :meth:`LiveFusion.poll`
implements it.

Examples
--------
The engine alone, on samples given by hand (``model`` a fitted model or the
directory it was saved to)::

    engine = LiveFusion(model, start=0.0)
    engine.push("Myo-EMG", emg, emg_times, now=0.2)
    for frame in engine.poll(now=0.2):
        print(frame.index, frame.belief, frame.present, frame.trigger)
"""

from __future__ import annotations

import copy
import math
import os
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from earlyturn.data.channels import CHANNELS, STREAM_ORDER, STREAMS, StreamSpec
from earlyturn.data.framing import FRAME_RATE, FrameAligner, hold_fill
from earlyturn.live.config import LiveConfig, LiveError

__all__ = ["LiveFrame", "LiveFusion", "SLOW_LOOKAHEAD", "FUTURE_HORIZON", "lookahead",
           "output_labels", "frame_row", "model_streams", "load_model", "is_continuous",
           "REQUEST"]

#: The name under which a continuous model's frames carry bel and pl of *a request* (the set
#: of every class but the background).
REQUEST = "request"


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
    trigger : int
        The act-now rule of a continuous model: the class index it names at
        the frame where it fires, 0 elsewhere (and always 0 for a segment
        fusion model, which has no rule).
    score : float
        What the rule reads, bel of a request (NaN for a segment fusion model).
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
    trigger: int = 0
    score: float = math.nan

    def __repr__(self) -> str:
        h = list(self.belief)[-1]
        gone = [s for s, p in self.present.items() if not p]
        return (f"LiveFrame({self.index}, t={self.time:.2f} s, bel({h})={self.belief[h]:.3f}, "
                f"pl={self.plausibility[h]:.3f}, K={self.conflict:.3f}, decision={self.decision}"
                f"{', dropped ' + '+'.join(gone) if gone else ''}"
                f"{f', TRIGGER {self.trigger}' if self.trigger else ''})")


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


def is_continuous(model: Any) -> bool:
    """Whether ``model`` is a :class:`~earlyturn.continuous.ContinuousFusion` (else a
    segment fusion model)."""
    from earlyturn.continuous import ContinuousFusion

    return isinstance(model, ContinuousFusion)


def load_model(path: str | os.PathLike) -> Any:
    """The model saved at ``path``: a continuous detector (``continuous.json`` there, or a
    ``.json``/``.npz`` path) or a segment fusion model's directory."""
    from earlyturn.continuous import ContinuousFusion

    p = Path(path)
    if p.suffix in (".json", ".npz") or (p / "continuous.json").is_file():
        return ContinuousFusion.load(p)
    from earlyturn.models import load_fusion_model

    return load_fusion_model(p)


def model_streams(channels: Sequence[str], sensors: Sequence[str], rate: float
                  ) -> tuple[list[StreamSpec], dict[str, str]]:
    """The streams that carry a continuous model's channels, and each channel's frame name.

    When every channel is one of the paper's (:data:`~earlyturn.data.channels.CHANNELS`,
    a dataset of ``earlyturn simulate``): the paper's device streams that carry them, at
    their native rates, aggregated into frames as :func:`~earlyturn.data.framing.align`
    does. Otherwise one stream per sensor (in the order the channels first name them),
    named by the sensor, carrying its channels in the model's order, one sample per frame
    (``srate`` the frame rate; a frame's value is the mean of the samples stamped in it,
    so one sample is taken as it is). Returns ``(specs, {model channel: aligner channel})``.

    Raises
    ------
    LiveError
        A sensor name with a ``"."`` (frame channels are ``sensor.label``) or that is
        empty, or channels and sensors of different lengths.
    """
    channels, sensors = [str(c) for c in channels], [str(s) for s in sensors]
    if len(channels) != len(sensors) or not channels:
        raise LiveError(f"A model's channels and sensors must be as many, at least one; got "
                        f"{len(channels)} channels and {len(sensors)} sensors.")
    if all(c in CHANNELS for c in channels):
        specs = [STREAMS[n] for n in STREAM_ORDER if set(STREAMS[n].channels) & set(channels)]
        return specs, {c: c for c in channels}
    specs, names = [], {}
    for sensor in dict.fromkeys(sensors):
        if not sensor or "." in sensor:
            raise LiveError(f"The live engine names a frame channel 'sensor.label', so a "
                            f"sensor name must be non-empty and without '.'; got {sensor!r}.")
        mine = [c for c, s in zip(channels, sensors) if s == sensor]
        specs.append(StreamSpec(sensor, sensor, "Frames", float(rate), tuple(mine),
                                ("motion",) * len(mine), ""))  # "motion": the mean
        names.update({c: f"{sensor}.{c}" for c in mine})
    return specs, names


class _ContinuousCore:
    """A :class:`ContinuousFusion` behind the engine: its ``step`` per frame."""

    window = None

    def __init__(self, model: Any) -> None:
        model._require_fitted("the live engine")
        self.model = copy.deepcopy(model)   # the engine owns its streams' state
        self.model.reset()
        self.rate = float(model.frame_rate_)
        self.sensors = list(dict.fromkeys(model.sensors_))
        self.classes = [str(c) for c in model.classes_]
        if REQUEST in self.classes:
            raise LiveError(f"A class of the continuous model is named {REQUEST!r}, the name "
                            f"the live frames give the set of every class but the background; "
                            f"rename it.")
        self.hypotheses = [*self.classes, REQUEST]
        self.specs, self._names = model_streams(model.channels_, model.sensors_, self.rate)
        k = len(self.classes)
        idx = np.arange(1 << k)
        bits = (idx[:, None] >> np.arange(k)[None, :]) & 1
        self._pl = bits.astype(np.float64)                        # (2**k, k) subsets with i
        self._single = 1 << np.arange(k)

    def bind(self, channels: Sequence[str]) -> None:
        chans = list(channels)
        self._cols = np.array([chans.index(self._names[c]) for c in self.model.channels_],
                              dtype=np.int64)

    def reset(self) -> None:
        self.model.reset()

    def frames(self, chunk: Any) -> list[tuple[dict, dict, float, int, int, float]]:
        x = chunk.frames[:, self._cols].astype(np.float64)
        out = []
        for j in range(x.shape[0]):
            r = self.model.step(x[j])
            m = r.mass
            bel = {c: float(m[self._single[i]]) for i, c in enumerate(self.classes)}
            pl = dict(zip(self.classes, (m @ self._pl).tolist()))
            bel[REQUEST], pl[REQUEST] = float(r.belief), float(r.plausibility)
            # the pignistic arg-max, -1 for a vacuous mass (as the segment fusion's decision)
            dec = -1 if m[-1] >= 1.0 - 1e-12 else int(np.argmax(r.pignistic))
            out.append((bel, pl, float(r.conflict), dec,
                        int(r.label) if bool(r.fired) else 0, float(r.belief)))
        return out


class _SegmentCore:
    """A segment fusion model (the paper's) behind the engine: pipelines, fusion, restarts."""

    def __init__(self, model: Any, window: int | None) -> None:
        if getattr(model.config, "combiner", "rule") != "rule":
            raise LiveError(f"The live engine fuses a rule-based fusion model (e.g. "
                            f"DIR/models/fusion_paper of `earlyturn run`); the model "
                            f"{model.config.name!r} is a {model.config.combiner!r} fusion, which "
                            f"`earlyturn replay` runs but the live engine does not stream yet.")
        self.model = model
        self.sensors: list[str] = list(model.sensors_)
        self.hypotheses: list[str] = [str(h) for h in model.frame_]
        self.rate = float(getattr(model, "frame_rate_", FRAME_RATE) or FRAME_RATE)
        self.specs = [STREAMS[n] for n in STREAM_ORDER if STREAMS[n].sensor in self.sensors]
        self.window = int(round(window or model.expected_length_))
        self.fusion = model.fusion(expected_length=self.window)
        self._n_extra = len(self.fusion.sources) - len(self.sensors)
        for s in self.sensors:
            model.pipelines_[s].reset(())
        self._held: np.ndarray | None = None

    def bind(self, channels: Sequence[str]) -> None:
        chans = list(channels)
        self._cols: dict[str, np.ndarray] = {}
        for s in self.sensors:
            need = [str(c) for c in self.model.pipelines_[s].channels_in_]
            lost = [c for c in need if c not in chans]
            if lost:
                raise LiveError(f"The {s!r} model reads channels {lost} that no stream of the "
                                f"spec carries; the live streams give {chans}.")
            self._cols[s] = np.array([chans.index(c) for c in need], dtype=np.int64)

    def frames(self, chunk: Any, drops: np.ndarray) -> list[tuple[dict, dict, float, int, int,
                                                                  float]]:
        filled, self._held = hold_fill(chunk.frames, self._held)
        filled = np.nan_to_num(filled, nan=0.0)
        out = []
        for j in range(len(chunk.index)):
            if int(chunk.index[j]) % self.window == 0:
                self.fusion.reset(())
            inputs = {s: self.model.pipelines_[s].step(filled[j, self._cols[s]])
                      for s in self.sensors}
            dropped = np.concatenate([drops[j], np.zeros(self._n_extra, dtype=bool)])
            res = self.fusion.step(inputs, dropped=dropped)
            fused = res.fused
            bel = {h: float(fused.belief(h)) for h in self.hypotheses}
            pl = {h: float(fused.plausibility(h)) for h in self.hypotheses}
            # the frame's decision is the fusion's own (evidence.decide, as replay's)
            out.append((bel, pl, float(res.conflict), int(res.decision), 0, math.nan))
        return out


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
    """Live framing and fusion of pushed samples through the model's per-frame step; no
    networking.

    Parameters
    ----------
    model : ContinuousFusion, FusionModel or path
        A fitted :class:`~earlyturn.continuous.ContinuousFusion` or
        :class:`~earlyturn.experiments.FusionModel`, or the path either was
        saved to (:func:`load_model`). The engine copies a continuous model
        (its streams' state is the engine's).
    start : float
        Session-clock time where frame 0 begins.
    timeout, grace : float
        See :class:`LiveConfig` and the emission policy (``docs/live.md``).
    window : int, optional
        Segment fusion models only: frames after which the context and the
        recursion restart (default the model's expected segment length, as
        replay). A continuous model never restarts (its recursion forgets).
    horizon : float or None
        Samples stamped more than this many seconds after the ``now`` of their
        :meth:`push` are dropped and counted in :attr:`invalid` (default
        :data:`FUTURE_HORIZON`); None accepts any stamp, for feeding a whole
        recording at once.

    Attributes
    ----------
    streams : tuple of str
        The streams fed (:attr:`specs` by name).
    specs : dict of str to StreamSpec
        Their layout: the paper's device streams, or :func:`model_streams`.
    sensors : list of str
        The model's sensors, the order of the flags in the output.
    hypotheses : list of str
        The keys of a frame's ``belief`` and ``plausibility``: the frame of a
        segment fusion model; a continuous model's classes and then
        :data:`REQUEST`.
    rate : float
        Frames per second (the model's).
    continuous : bool
        Whether the model is a continuous detector (frames carry its trigger).
    """

    def __init__(self, model: Any, start: float, *, timeout: float = 0.5, grace: float = 0.05,
                 window: int | None = None, horizon: float | None = FUTURE_HORIZON) -> None:
        if isinstance(model, str | os.PathLike):
            model = load_model(model)
        cfg = LiveConfig(timeout=timeout, grace=grace, window=window)  # validates
        if horizon is not None and not (isinstance(horizon, int | float) and horizon >= 0):
            raise LiveError(f"The horizon parameter of LiveFusion must be None or a number of "
                            f"seconds >= 0; got {horizon!r} instead.")
        self.continuous = is_continuous(model)
        core: Any = _ContinuousCore(model) if self.continuous else _SegmentCore(model, window)
        self._core = core
        self.horizon = None if horizon is None else float(horizon)
        self.model = model
        self.timeout, self.grace = float(cfg.timeout), float(cfg.grace)
        self.sensors: list[str] = list(core.sensors)
        self.hypotheses: list[str] = list(core.hypotheses)
        self.rate = float(core.rate)
        self.specs: dict[str, StreamSpec] = {sp.name: sp for sp in core.specs}
        self.streams: tuple[str, ...] = tuple(self.specs)
        self.aligner = FrameAligner(start, list(core.specs), rate=self.rate)
        self.start = float(start)
        core.bind(self.aligner.channels)
        self._sensor_col = [list(self.aligner.sensors).index(s) for s in self.sensors]
        self.window = core.window
        if not self.continuous:
            self.fusion = core.fusion
        self._feeds = {n: _Feed(sp) for n, sp in self.specs.items()}
        self.n_emitted = 0
        self.n_deadline = 0

    def __repr__(self) -> str:
        return (f"LiveFusion(sensors={self.sensors}, start={self.start:.3f}, rate={self.rate:g}, "
                f"window={self.window}, continuous={self.continuous}, timeout={self.timeout:g}, grace={self.grace:g}, "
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
        conn = {s: any(self.connected(n, now) for n in self.streams
                       if self.specs[n].sensor == s) for s in self.sensors}
        drops = chunk.dropout[:, self._sensor_col]
        res = (self._core.frames(chunk) if self.continuous
               else self._core.frames(chunk, drops))
        out = []
        for j, (bel, pl, K, dec, trig, score) in enumerate(res):
            k = int(chunk.index[j])
            out.append(LiveFrame(k, k / self.rate, bel, pl, K, dec,
                                 {s: not bool(d) for s, d in zip(self.sensors, drops[j])},
                                 dict(conn), "data" if j < n_data else "deadline", float(now),
                                 trig, score))
        self.n_emitted += len(out)
        self.n_deadline += max(0, len(out) - n_data)
        return out

    # -- the outlet's layout --------------------------------------------------------------
    @property
    def hypothesis(self) -> str:
        """What the outlet carries bel and pl of: :data:`REQUEST` for a continuous model,
        else the last hypothesis of the frame (``requesting``)."""
        return REQUEST if self.continuous else self.hypotheses[-1]

    def output_labels(self) -> tuple[str, ...]:
        """The outlet's channel labels (:func:`output_labels`)."""
        return output_labels(self.sensors, self.hypothesis, trigger=self.continuous)

    def row(self, f: LiveFrame) -> list[float]:
        """The outlet's sample for one frame (:func:`frame_row`)."""
        return frame_row(f, self.sensors, self.hypothesis, trigger=self.continuous)


def output_labels(sensors: Sequence[str], hypothesis: str = "requesting", *,
                  trigger: bool = False) -> tuple[str, ...]:
    """Channel labels of the belief outlet, in order.

    With ``trigger`` (a continuous model's outlet) two channels follow
    ``decision``: ``trigger`` (the class index the act-now rule names at the
    frame where it fires, 0 elsewhere) and ``score`` (bel of a request, what
    the rule reads).

    >>> output_labels(["myo", "kinect"])
    ('frame', 'belief_requesting', 'plausibility_requesting', 'conflict', 'decision', \
'present_myo', 'present_kinect', 'connected_myo', 'connected_kinect')
    >>> output_labels(["s0"], "request", trigger=True)
    ('frame', 'belief_request', 'plausibility_request', 'conflict', 'decision', 'trigger', \
'score', 'present_s0', 'connected_s0')
    """
    return (("frame", f"belief_{hypothesis}", f"plausibility_{hypothesis}", "conflict",
             "decision") + (("trigger", "score") if trigger else ())
            + tuple(f"present_{s}" for s in sensors)
            + tuple(f"connected_{s}" for s in sensors))


def frame_row(f: LiveFrame, sensors: Sequence[str], hypothesis: str, *,
              trigger: bool = False) -> list[float]:
    """The outlet's sample for one frame, in the order of :func:`output_labels`."""
    return ([float(f.index), f.belief[hypothesis], f.plausibility[hypothesis], f.conflict,
             float(f.decision)] + ([float(f.trigger), float(f.score)] if trigger else [])
            + [float(f.present[s]) for s in sensors]
            + [float(f.connected[s]) for s in sensors])
