"""Replay a whole recording through a saved model, frame by frame, with dropout.

A continuous detector (:class:`~earlyturn.continuous.ContinuousFusion`) is
replayed by :func:`replay_continuous`: the recording's samples go into the
streaming engine of ``earlyturn live`` (:class:`earlyturn.live.LiveFusion`)
and every frame comes out of it, with the act-now rule's triggers
(``ReplayResult.detections``, written as ``detect``'s ``detections.csv``
columns). What follows is the segment fusion model's replay.

``earlyturn replay RECORDING --models DIR [--dropout SPEC]...`` reads a
recording (XDF + events), aligns it to 20 Hz frames, featurises each sensor
with the saved pipelines, runs the saved per-sensor LSTMs and the fusion over
the *whole* recording (not segmented) and writes the per-frame fused belief,
plausibility and conflict K as CSV and PNG, with the true request periods and
the dropout spans marked.

Dropout SPEC syntax
-------------------
One spec per ``--dropout`` option (or several joined by ``;``)::

    SENSOR:permanent@T            lost from T seconds on
    SENSOR:bursts:rate=R,mean=M   random bursts: a fraction R of the frames,
                                  mean burst length M frames (seeded by --seed)
    SENSOR:intervals=A-B,C-D      dropped on [A, B) and [C, D) seconds

``SENSOR`` is a sensor of the models (``myo``, ``epoc``, ``kinect``) or
``all``. Frames where the recording itself has no data for a sensor are
dropped as well (that is the recording's own dropout), and marked.

>>> from earlyturn.replay import parse_dropout
>>> sched = parse_dropout(["myo:permanent@1", "kinect:intervals=0-0.1"], frame_rate=20.0)
>>> sched.mask(25, ["myo", "epoc", "kinect"]).sum(axis=0).tolist()
[5, 0, 2]

Streams and segments
--------------------
The models were trained on segments that start at an action's onset; on a
whole recording the LSTMs run from the first frame on, the task-progress
context sees the frame index within a window of the expected segment length
(the median training length, which the manifest records) and the temporal
recursion restarts at every window, so that the fused belief cannot lock in
for the rest of the recording. This is a stream, so PoF/PoC do not apply;
the replay shows what the fused belief does between and across requests.
"""

from __future__ import annotations

import csv
import io
import os
import re
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from earlyturn.errors import EarlyturnError

__all__ = ["ReplayError", "parse_dropout", "ReplayResult", "replay", "replay_continuous",
           "find_recording", "spans"]


class ReplayError(EarlyturnError):
    """A replay cannot run: bad dropout SPEC, models that do not fit the recording."""


_NUM = r"[0-9]*\.?[0-9]+(?:[eE][-+]?[0-9]+)?"
_PERM = re.compile(rf"^permanent@({_NUM})$")
_BURST = re.compile(r"^bursts:(.+)$")
_IVS = re.compile(r"^intervals=(.+)$")


def parse_dropout(specs: Sequence[str] | str, frame_rate: float = 20.0,
                  sensors: Sequence[str] | None = None, seed: int | None = 0) -> Any:
    """Parse dropout SPECs into an :class:`evidence.DropoutSchedule` (times in seconds).

    Parameters
    ----------
    specs : str or sequence of str
        See the module docstring; ``;`` separates several in one string.
    frame_rate : float
        Frames per second, to turn seconds into frame indices.
    sensors : sequence of str, optional
        Known sensor names; a spec naming another is an error.
    seed : int, optional
        Seed of random bursts.

    Raises
    ------
    ReplayError
        Naming the spec and what was expected.
    """
    from evidence.dropout import DropoutSchedule

    if isinstance(specs, str):
        specs = [specs]
    items = [p.strip() for s in specs for p in s.split(";") if p.strip()]
    sched = DropoutSchedule()
    for k, spec in enumerate(items):
        sensor, sep, rest = spec.partition(":")
        if not sep or not sensor:
            raise ReplayError(_spec_error(spec, "SENSOR:KIND..."))
        if sensors is not None and sensor != "all" and sensor not in sensors:
            raise ReplayError(f"The dropout SPEC {spec!r} names sensor {sensor!r}; the models' "
                              f"sensors are {list(sensors)} (or 'all').")
        src: str | None = None if sensor == "all" else sensor
        if m := _PERM.match(rest):
            if not np.isfinite(float(m.group(1)) * frame_rate):
                raise ReplayError(_spec_error(spec, "SENSOR:permanent@T with a finite T"))
            part = DropoutSchedule.permanent(src, int(round(float(m.group(1)) * frame_rate)))
        elif m := _BURST.match(rest):
            kv = _keyvals(m.group(1), spec)
            if set(kv) - {"rate", "mean"} or "rate" not in kv:
                raise ReplayError(_spec_error(spec, "SENSOR:bursts:rate=R,mean=M"))
            try:
                part = DropoutSchedule.bursts(src, rate=kv["rate"], mean_length=kv.get("mean", 20.0),
                                              seed=None if seed is None else int(seed) + k)
            except ValueError as exc:
                raise ReplayError(f"The dropout SPEC {spec!r}: {exc}") from None
        elif m := _IVS.match(rest):
            ivs = []
            for iv in m.group(1).split(","):
                a, dash, b = iv.partition("-")
                try:
                    lo, hi = float(a), float(b)
                except ValueError:
                    raise ReplayError(_spec_error(spec, "SENSOR:intervals=A-B,C-D (seconds)")
                                      ) from None
                if not dash or not 0 <= lo <= hi < np.inf or hi * frame_rate == np.inf:
                    raise ReplayError(_spec_error(spec, "SENSOR:intervals=A-B,C-D with "
                                                        "0 <= A <= B (seconds)"))
                ivs.append((int(round(lo * frame_rate)), int(round(hi * frame_rate))))
            part = DropoutSchedule.intervals(src, ivs)
        else:
            raise ReplayError(_spec_error(spec, "SENSOR:permanent@T, SENSOR:bursts:rate=R,mean=M "
                                                "or SENSOR:intervals=A-B,C-D"))
        sched = sched | part
    return sched


def _spec_error(spec: str, expected: str) -> str:
    return f"The dropout SPEC of earlyturn replay must be {expected}; got {spec!r} instead."


def _keyvals(text: str, spec: str) -> dict[str, float]:
    out = {}
    for item in text.split(","):
        k, eq, v = item.partition("=")
        try:
            out[k.strip()] = float(v)
        except ValueError:
            raise ReplayError(_spec_error(spec, "SENSOR:bursts:rate=R,mean=M")) from None
        if not eq:
            raise ReplayError(_spec_error(spec, "SENSOR:bursts:rate=R,mean=M"))
    return out


def spans(flags: np.ndarray, times: np.ndarray, dt: float) -> list[tuple[float, float]]:
    """Runs of True in ``flags`` as ``(start, end)`` times (end = last frame + dt).

    >>> spans(np.array([0, 1, 1, 0, 1], bool), np.arange(5) * 0.05, 0.05)
    [(0.05, 0.15), (0.2, 0.25)]
    """
    f = np.asarray(flags, dtype=bool)
    if not f.any():
        return []
    d = np.diff(np.concatenate([[0], f.astype(np.int8), [0]]))
    starts, ends = np.flatnonzero(d == 1), np.flatnonzero(d == -1)
    return [(round(float(times[s]), 9), round(float(times[e - 1] + dt), 9))
            for s, e in zip(starts, ends, strict=True)]


@dataclass
class ReplayResult:
    """Per-frame fused belief over one recording.

    Attributes
    ----------
    times : ndarray, shape (T,)
        Frame times in seconds from the recording's start.
    belief, plausibility : dict of str -> ndarray (T,)
        bel and pl of every hypothesis of the frame.
    conflict : ndarray, shape (T,)
        Conflict K of the combination at every frame.
    decision : ndarray of int, shape (T,)
        Pignistic arg-max per frame (label index).
    truth : ndarray of int, shape (T,)
        True state per frame (1 requesting, 0 operating; -1 unknown).
    dropped : dict of str -> ndarray of bool (T,)
        Per sensor, frames dropped (schedule or recording).
    sensors : list of str
    recording : str
    simulated : bool
    hypotheses : list of str
        The keys of ``belief`` and ``plausibility``.
    trigger : ndarray of int, shape (T,), optional
        A continuous model's act-now rule: the class index it names where it
        fires, 0 elsewhere (None for a segment fusion model, which has none).
    score : ndarray, shape (T,), optional
        What the rule reads, bel of a request.
    """

    times: np.ndarray
    belief: dict[str, np.ndarray]
    plausibility: dict[str, np.ndarray]
    conflict: np.ndarray
    decision: np.ndarray
    truth: np.ndarray
    dropped: dict[str, np.ndarray]
    sensors: list[str]
    recording: str
    simulated: bool = False
    hypotheses: list[str] = field(default_factory=lambda: ["operating", "requesting"])
    trigger: np.ndarray | None = None
    score: np.ndarray | None = None

    @property
    def n_frames(self) -> int:
        return int(self.times.size)

    def to_csv(self, path: str | Path) -> Path:
        """Write one row per frame: time, truth, decision, conflict, bel/pl per hypothesis,
        dropped flag per sensor (:func:`evidence.files.atomic_write_text`: nothing partial)."""
        from evidence.files import atomic_write_text

        cols = ["time", "truth", "decision", "conflict"]
        cols += [f"bel_{h}" for h in self.hypotheses] + [f"pl_{h}" for h in self.hypotheses]
        cols += [f"dropped_{s}" for s in self.sensors]
        if self.trigger is not None:
            cols += ["trigger", "score"]
        buf = io.StringIO()
        w = csv.writer(buf)
        w.writerow(cols)
        for t in range(self.n_frames):
            row = [f"{self.times[t]:.3f}", int(self.truth[t]), int(self.decision[t]),
                   f"{self.conflict[t]:.6f}"]
            row += [f"{self.belief[h][t]:.6f}" for h in self.hypotheses]
            row += [f"{self.plausibility[h][t]:.6f}" for h in self.hypotheses]
            row += [int(self.dropped[s][t]) for s in self.sensors]
            if self.trigger is not None:
                row += [int(self.trigger[t]), f"{self.score[t]:.6g}"]
            w.writerow(row)
        return atomic_write_text(path, buf.getvalue(), parents=True)

    def detections(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(frame, label, score)`` of every trigger of the act-now rule, in frame order.

        Raises
        ------
        ReplayError
            A segment fusion model's replay (it has no act-now rule).
        """
        if self.trigger is None:
            raise ReplayError("This replay ran a segment fusion model, which has no act-now "
                              "rule; replay a continuous detector (ContinuousFusion.save) for "
                              "triggers.")
        at = np.flatnonzero(self.trigger > 0)
        return at.astype(np.int64), self.trigger[at].astype(np.int64), self.score[at]

    def detections_csv(self, path: str | Path) -> Path:
        """Write the triggers as ``earlyturn detect``'s ``detections.csv`` does: columns
        ``recording,frame,label,score`` (nothing partial)."""
        from evidence.files import atomic_write_text

        frames, labels, scores = self.detections()
        lines = ["recording,frame,label,score"]
        lines += [f"{self.recording},{int(f)},{int(lab)},{float(sc):.6g}"
                  for f, lab, sc in zip(frames, labels, scores)]
        return atomic_write_text(path, "\n".join(lines) + "\n", parents=True)

    def requests(self) -> list[tuple[float, float]]:
        """True request periods (seconds)."""
        return spans(self.truth == 1, self.times, self._dt())

    def _dt(self) -> float:
        return float(np.median(np.diff(self.times))) if self.n_frames > 1 else 0.05

    def plot(self, path: str | Path, title: str | None = None,
             hypothesis: str | None = None) -> Path:
        """Draw belief, plausibility and conflict with request and dropout spans (PNG);
        ``hypothesis`` default the last of :attr:`hypotheses` (``requesting``, or a
        continuous model's ``request``)."""
        from earlyturn.report import plot_belief

        hypothesis = hypothesis or self.hypotheses[-1]
        dt = self._dt()
        return plot_belief(self.times, self.belief[hypothesis], self.plausibility[hypothesis],
                           self.conflict, path, requests=self.requests(),
                           dropouts={s: spans(self.dropped[s], self.times, dt)
                                     for s in self.sensors},
                           title=title or f"Per-frame fused belief, {self.recording}",
                           simulated=self.simulated, hypothesis=hypothesis)


def _aligned(recording: str | Path) -> Any:
    from earlyturn.data.framing import align
    from earlyturn.data.recordings import read_recording

    return align(read_recording(recording))


def _get(obj: Any, *names: str) -> Any:
    for n in names:
        if hasattr(obj, n):
            return getattr(obj, n)
    raise ReplayError(f"The aligned recording has none of the attributes {names}.")


def replay(recording: str | Path, models: Any, dropout: Sequence[str] | str = (),
           seed: int = 0, simulated: bool | None = None, window: int | None = None,
           name: str | None = None) -> ReplayResult:
    """Run a saved model over a whole recording.

    A continuous detector (:class:`~earlyturn.continuous.ContinuousFusion`)
    goes to :func:`replay_continuous`: through the streaming engine of
    ``earlyturn live``, frame by frame. A segment fusion model runs its
    windowed batch fusion below (equal to the live engine on it, tested).

    Parameters
    ----------
    recording : path
        The recording file (what :func:`earlyturn.data.read_recording` reads);
        for a continuous detector also a recordings ``.npz`` or a dataset
        directory (:func:`replay_continuous`).
    models : path or model
        A directory written by :meth:`earlyturn.experiments.FusionModel.save`
        or by :meth:`earlyturn.continuous.ContinuousFusion.save` (or the
        fitted model itself).
    name : str, optional
        Continuous detectors: which recording of a recordings file or dataset.
    dropout : str or sequence of str
        Dropout SPECs (module docstring).
    seed : int
        Seed of random bursts.
    simulated : bool, optional
        Label of the plot; default: whether the recording's dataset says so.
    window : int, optional
        Frames after which the context and the recursion restart (default:
        the expected segment length of the manifest, else 40).

    Returns
    -------
    ReplayResult
    """
    from earlyturn.live.engine import is_continuous, load_model
    from earlyturn.models import decisions

    model = load_model(models) if isinstance(models, str | os.PathLike) else models
    if is_continuous(model):
        return replay_continuous(recording, model, dropout=dropout, seed=seed,
                                 simulated=simulated, name=name)
    if name is not None:
        raise ReplayError(f"The name parameter of replay picks a recording of a recordings "
                          f"file for a continuous detector; the models {models} are a segment "
                          f"fusion model, which replays one XDF recording.")
    al = _aligned(recording)
    frames = np.asarray(_get(al, "frames", "X", "values"), dtype=np.float64)
    times = np.asarray(_get(al, "times", "t"), dtype=np.float64)
    times = times - times[0] if times.size else times
    channels = [str(c) for c in _get(al, "channels")]
    frame_rate = float(getattr(al, "rate", 20.0))
    T = frames.shape[0]
    sched = parse_dropout(dropout, frame_rate=frame_rate, sensors=model.sensors_, seed=seed)
    mask = sched.mask(T, model.sensors_) if dropout else np.zeros((T, len(model.sensors_)), bool)
    present = _present(al, model.sensors_, T)
    dropped = {s: mask[:, i] | ~present[:, i] for i, s in enumerate(model.sensors_)}
    from earlyturn.data.framing import hold_fill

    # the segmenter's rule: hold the last value over gaps; the fusion then drops the sensor
    # on the frames where it delivered nothing (vacuous mass), so held values never vote
    held = np.nan_to_num(hold_fill(frames)[0], nan=0.0)
    feats: dict[str, np.ndarray] = {}
    for s in model.sensors_:
        pipe = model.pipelines_[s]
        chans = [str(c) for c in pipe.channels_in_]
        missing = [c for c in chans if c not in channels]
        if missing:
            raise ReplayError(f"The recording {recording} lacks channels {missing} that the "
                              f"{s!r} model reads.")
        idx = [channels.index(c) for c in chans]
        feats[s] = np.asarray(pipe.transform(held[None][..., idx], np.array([T])))[0]
    win = int(round(window or model.expected_length_))
    n_win = -(-T // win)
    pad = n_win * win - T
    fmask = np.stack([dropped[s] for s in model.sensors_], axis=-1)

    def windows(a: np.ndarray, fill: Any) -> np.ndarray:
        a = np.concatenate([a, np.full((pad,) + a.shape[1:], fill, dtype=a.dtype)], axis=0)
        return a.reshape((n_win, win) + a.shape[1:])

    wf = {s: windows(np.where(np.isfinite(f), f, np.nan), np.nan) for s, f in feats.items()}
    wm = windows(fmask, True)
    hyps = [str(h) for h in model.frame_]
    lengths = np.full(n_win, win)
    if model.config.combiner == "learned":
        fused, k = _learned_windows(model, held, channels, windows, wm, lengths, frame_rate,
                                    recording)
        bel = {h: np.asarray(fused.belief(h)).reshape(-1)[:T] for h in hyps}
        pl = {h: np.asarray(fused.plausibility(h)).reshape(-1)[:T] for h in hyps}
        conflict = np.asarray(k).reshape(-1)[:T]
        dec = decisions(fused).reshape(-1)[:T]
    else:
        fusion = model.fusion(expected_length=win)
        n_src = (len(model.sensors_) + int(model.config.context.enabled)
                 + int(model.config.prev.enabled))
        full = np.zeros((n_win, win, n_src), dtype=bool)
        full[..., :len(model.sensors_)] = wm
        trace = fusion.run(wf, dropout=full, lengths=lengths)
        fused = trace.fused
        bel = {h: np.asarray(trace.belief(h)).reshape(-1)[:T] for h in hyps}
        pl = {h: np.asarray(trace.plausibility(h)).reshape(-1)[:T] for h in hyps}
        conflict = np.asarray(trace.conflict).reshape(-1)[:T]
        dec = np.asarray(trace.decision).reshape(-1)[:T]   # evidence.decide, as decisions() is
    truth = _truth(al, T)
    if simulated is None:
        simulated = _is_simulated(Path(recording))
    return ReplayResult(times=times, belief=bel, plausibility=pl, conflict=conflict,
                        decision=dec, truth=truth, dropped=dropped, sensors=list(model.sensors_),
                        recording=Path(recording).name, simulated=bool(simulated),
                        hypotheses=hyps)


def replay_continuous(source: str | Path, model: Any, *, name: str | None = None,
                      dropout: Sequence[str] | str = (), seed: int = 0,
                      simulated: bool | None = None) -> ReplayResult:
    """A continuous detector over one whole recording, through the live engine.

    The recording's samples are pushed into :class:`earlyturn.live.LiveFusion`
    (the engine of ``earlyturn live``, no network) and every frame is polled
    out of it: framing by timestamp at the model's frame rate, the model's
    ``step`` per frame, the act-now rule. So replay = live on the same
    samples, and both = ``earlyturn detect``'s batch run (tested).

    Parameters
    ----------
    source : path
        An XDF recording (with its events table; for a model fitted on the
        paper's channels, i.e. on a dataset of ``earlyturn simulate``); a
        dataset directory (``name`` picks the recording, e.g.
        ``sub-01_run-1``; its XDF is replayed); or a recordings ``.npz``
        (``name`` picks the row; default its only recording), whose frames are
        pushed as one stream per sensor, one sample per frame.
    model : ContinuousFusion or path
    dropout : str or sequence of str
        Dropout SPECs (module docstring; seconds): the dropped sensor
        delivers nothing on those frames (its samples are not pushed).

    Raises
    ------
    ReplayError
        A recording that lacks the model's channels, a name not in the file,
        a file of several recordings without ``name``.
    """
    from earlyturn.live.engine import LiveFusion, is_continuous, load_model

    if isinstance(model, str | os.PathLike):
        model = load_model(model)
    if not is_continuous(model):
        raise ReplayError(f"replay_continuous runs a continuous detector (ContinuousFusion); "
                          f"got {type(model).__name__}")
    path = Path(source)
    rate = float(model.frame_rate_)
    sensors = list(dict.fromkeys(model.sensors_))
    if path.is_dir():
        if name is None:
            raise ReplayError(f"{path} is a dataset directory: name the recording to replay "
                              f"(e.g. sub-01_run-1)")
        cands = sorted(path.glob(f"**/{name}_recording.xdf"))
        if not cands:
            raise ReplayError(f"The dataset {path} has no recording {name!r} "
                              f"(**/{name}_recording.xdf)")
        path, name = cands[0], None
    if path.suffix == ".npz":
        return _replay_frames(path, model, name, dropout, seed, simulated, rate, sensors)
    if name is not None:
        raise ReplayError(f"The name parameter picks a recording of a recordings file or a "
                          f"dataset; {path} is one recording")
    from earlyturn.data.channels import STREAM_ORDER
    from earlyturn.data.recordings import read_recording

    rec = read_recording(path, allow_missing=True)
    engine = LiveFusion(model, start=rec.start, horizon=None)  # a whole recording at once
    lost = [n for n in engine.streams if n not in rec.streams]
    if not set(engine.streams) <= set(STREAM_ORDER):
        raise ReplayError(f"The detector reads the channels of its own sensors {sensors} "
                          f"(streams {list(engine.streams)}); the XDF recording {path} has the "
                          f"paper's streams: replay a recordings file of those sensors instead")
    T = int(np.floor(rec.duration * rate + 1e-9))
    mask = _dropout_mask(dropout, rate, sensors, seed, T)
    for n in engine.streams:
        if n in lost:
            continue
        st = rec.streams[n]
        col = sensors.index(engine.specs[n].sensor)
        keep = _kept(st.timestamps - rec.start, rate, mask[:, col])
        engine.push(n, st.values[keep], st.timestamps[keep], now=rec.start)
    frames = engine.poll(rec.start + T / rate + 1.0, limit=T)
    truth = _event_truth(rec.events, model.classes_, rate, T)
    if simulated is None:
        simulated = _is_simulated(path)
    return _result(frames, engine, truth, mask, path.name, bool(simulated))


def _dropout_mask(dropout: Sequence[str] | str, rate: float, sensors: list[str], seed: int,
                  T: int) -> np.ndarray:
    if not dropout:
        return np.zeros((T, len(sensors)), dtype=bool)
    return parse_dropout(dropout, frame_rate=rate, sensors=sensors, seed=seed).mask(T, sensors)


def _kept(rel: np.ndarray, rate: float, dropped: np.ndarray) -> np.ndarray:
    """Samples (at ``rel`` seconds) outside the dropped frames."""
    if not dropped.any():
        return np.ones(rel.shape, dtype=bool)
    fr = np.floor(rel * rate).astype(np.int64)
    inside = (fr >= 0) & (fr < dropped.size)
    out = np.ones(rel.shape, dtype=bool)
    out[inside] = ~dropped[fr[inside]]
    return out


def _replay_frames(path: Path, model: Any, name: str | None, dropout: Any, seed: int,
                   simulated: bool | None, rate: float, sensors: list[str]) -> ReplayResult:
    from earlyturn.data.recordings_npz import load_recordings
    from earlyturn.live.engine import LiveFusion

    recs = load_recordings(path)
    if name is None:
        if recs.n_recordings != 1:
            raise ReplayError(f"The recordings file {path} holds {recs.n_recordings} "
                              f"recordings; name the one to replay (--name), one of "
                              f"{recs.recording.tolist()[:8]}"
                              f"{' ...' if recs.n_recordings > 8 else ''}")
        row = 0
    else:
        try:
            row = recs.row_of(name)
        except Exception as exc:  # RecordingsError: names the file and the names
            raise ReplayError(str(exc)) from None
    if abs(float(recs.frame_rate) - rate) > 1e-9 * rate:
        raise ReplayError(f"The recordings file {path} is framed at {recs.frame_rate:g} "
                          f"frames/s; the detector was fitted at {rate:g}")
    chans = [str(c) for c in recs.channels]
    lost = [c for c in model.channels_ if c not in chans]
    if lost:
        raise ReplayError(f"The recordings file {path} lacks the channels {lost} that the "
                          f"detector reads")
    T = int(recs.lengths[row])
    x = recs.frames(row)[:T]
    mask = _dropout_mask(dropout, rate, sensors, seed, T)
    engine = LiveFusion(model, start=0.0, horizon=None)
    stamps = (np.arange(T) + 0.5) / rate              # mid-frame: one sample per frame
    for n in engine.streams:
        spec = engine.specs[n]
        cols = [chans.index(c) for c, s in zip(model.channels_, model.sensors_)
                if s == spec.sensor]
        keep = ~mask[:, sensors.index(spec.sensor)]
        engine.push(n, x[keep][:, cols], stamps[keep], now=0.0)
    frames = engine.poll(T / rate + 1.0, limit=T)
    truth = recs.frame_labels()[row, :T].astype(np.int64)
    return _result(frames, engine, truth, mask, str(recs.recording[row]),
                   bool(simulated) if simulated is not None else False)


def _event_truth(events: Any, classes: Sequence[str], rate: float, T: int) -> np.ndarray:
    """The class index of every frame from an events table (0 background; -1 unknown: an
    event whose state and instrument are no class of the model)."""
    from earlyturn.data.framing import event_frames

    classes = [str(c) for c in classes]
    out = np.zeros(T, dtype=np.int64)
    starts, stops = event_frames(events, rate)
    for a, b, st, ins in zip(starts, stops, events.state, events.instrument):
        if st == "operating":
            continue
        lab = classes.index(ins) if ins in classes else classes.index(st) if st in classes \
            else (1 if len(classes) == 2 else -1)
        out[min(a, T): min(b, T)] = lab
    return out


def _result(frames: list, engine: Any, truth: np.ndarray, mask: np.ndarray, name: str,
            simulated: bool) -> ReplayResult:
    T = truth.size
    if len(frames) != T:
        raise ReplayError(f"The engine gave {len(frames)} frames of the {T} of {name}")
    hyps = list(engine.hypotheses)
    sensors = list(engine.sensors)
    present = np.array([[f.present[s] for s in sensors] for f in frames],
                       dtype=bool).reshape(T, len(sensors))
    return ReplayResult(
        times=np.arange(T) / engine.rate,
        belief={h: np.array([f.belief[h] for f in frames]) for h in hyps},
        plausibility={h: np.array([f.plausibility[h] for f in frames]) for h in hyps},
        conflict=np.array([f.conflict for f in frames]),
        decision=np.array([f.decision for f in frames], dtype=np.int64), truth=truth,
        dropped={s: mask[:, i] | ~present[:, i] for i, s in enumerate(sensors)},
        sensors=sensors, recording=name, simulated=simulated, hypotheses=hyps,
        trigger=np.array([f.trigger for f in frames], dtype=np.int64),
        score=np.array([f.score for f in frames]))


def _learned_windows(model: Any, held: np.ndarray, channels: list[str], windows: Any,
                     wm: np.ndarray, lengths: np.ndarray, frame_rate: float, recording: Any
                     ) -> tuple[Any, np.ndarray]:
    """The learned fusion over the recording's windows: fused Mass ``(n_win, win)`` and K."""
    from evidence import Mass

    from predictors.segments import Segments

    chans = list(model.channels_all_)
    missing = [c for c in chans if c not in channels]
    if not chans or missing:
        raise ReplayError(f"The recording {recording} lacks channels {missing or '(unknown)'} "
                          f"that the learned fusion reads (all channels of its training data).")
    idx = [channels.index(c) for c in chans]
    xw = windows(held[:, idx], np.nan)
    n_win = xw.shape[0]
    lengths = np.isfinite(xw).all(axis=-1).sum(axis=1)  # the last window ends with the recording
    seg = Segments(X=xw.astype(np.float32), lengths=lengths, y=np.zeros(n_win, np.int64),
                   subject=np.array(["replay"] * n_win), trial=np.zeros(n_win, np.int64),
                   instrument=np.array([""] * n_win), channels=np.array(chans),
                   sensors=np.array(model.sensors_all_), frame_rate=frame_rate)
    stack = model.ensure_stack()
    fused, k = stack.fuse(model, seg, wm)
    return Mass(model.frame_, fused, validate=False), k


def _present(al: Any, sensors: Sequence[str], T: int) -> np.ndarray:
    """``(T, n_sensors)``: True where the recording has data of the sensor in the frame."""
    out = np.ones((T, len(sensors)), dtype=bool)
    names = list(getattr(al, "sensor_names", ()))
    drop = getattr(al, "dropout", None)
    if drop is not None:
        drop = np.asarray(drop, dtype=bool)
        for i, s in enumerate(sensors):
            if s in names:
                out[:, i] = ~drop[:, names.index(s)]
    return out


def _truth(al: Any, T: int) -> np.ndarray:
    for name in ("labels", "state", "y"):
        v = getattr(al, name, None)
        if v is not None:
            v = np.asarray(v)
            if v.shape == (T,):
                if v.dtype.kind in "iub":
                    return v.astype(np.int64)
                return np.where(v == "requesting", 1, np.where(v == "operating", 0, -1))
    return np.full(T, -1, dtype=np.int64)


def _is_simulated(recording: Path) -> bool:
    import json

    for parent in list(recording.parents)[:4]:
        desc = parent / "dataset_description.json"
        if desc.is_file():
            try:
                return bool(json.loads(desc.read_text(encoding="utf-8")).get("simulated"))
            except (OSError, ValueError):
                return False
    return False


def find_recording(dataset: str | Path, subject: Any) -> Path | None:
    """The first recording (``*.xdf``) of ``subject`` in a dataset directory, if any."""
    root = Path(dataset)
    s = str(subject)
    folder = s if s.startswith("sub-") else f"sub-{s}"
    cands = sorted((root / folder).glob("**/*.xdf"))
    return cands[0] if cands else None
