"""detect = replay = live on the same recording (issue 13, item 1).

One trained continuous detector, one held-out recording of a recordings file
(two sensors, 25 frames/s: not the paper's streams, not 20 Hz), three paths:

- detect: :func:`earlyturn.detection.run_detector`, the batch run that
  ``earlyturn detect`` scores;
- replay: :func:`earlyturn.replay.replay`, the recording's frames pushed into
  the live engine (:class:`earlyturn.live.LiveFusion`) and stepped out;
- live: :class:`earlyturn.live.LiveSession` reading the recording from the
  stream simulator over loopback LSL (``tests/lsl_api.cfg``), and a consumer
  reading the belief outlet.

They must give the same triggers (frame and class) and, to ``atol=1e-9,
rtol=0``, the same per-frame bel and pl of a request and conflict K (the
batch and the streaming sums run in another order, so equality is to
round-off, not bitwise).
"""

from __future__ import annotations

import os
from pathlib import Path

os.environ["LSLAPICFG"] = str(Path(__file__).parents[1] / "lsl_api.cfg")

import threading  # noqa: E402
import time  # noqa: E402

import numpy as np  # noqa: E402
import pytest  # noqa: E402

from earlyturn.continuous import ContinuousFusion, ContinuousSettings  # noqa: E402
from tests.earlyturn._streams import sim_thread  # noqa: E402
from earlyturn.data.recordings_npz import toy_recordings  # noqa: E402

ATOL = 1e-9
RATE = 25.0


@pytest.fixture(scope="module")
def world(tmp_path_factory):
    root = tmp_path_factory.mktemp("one_engine")
    recs = toy_recordings(subjects=4, per_subject=1, seconds=(20.0, 25.0), missing=0.05,
                          seed=3, frame_rate=RATE)
    train = recs.subset(recs.subject != "sub-04")
    test = recs.subset(recs.subject == "sub-04")
    det = ContinuousFusion(ContinuousSettings(max_train_frames=1000, max_rows=100,
                                              boosting_iter=5)).fit(train)
    det.save(root / "model")
    test.save(root / "test.npz")
    return {"root": root, "model": root / "model", "file": root / "test.npz", "test": test,
            "det": det, "name": str(test.recording[0]), "T": int(test.lengths[0])}


@pytest.fixture(scope="module")
def detected(world):
    from earlyturn.detection import run_detector

    out, trig = run_detector(ContinuousFusion.load(world["model"]), world["test"])
    T = world["T"]
    return {"belief": out.belief[0, :T], "plausibility": out.plausibility[0, :T],
            "conflict": out.conflict[0, :T], "frames": trig[1][trig[0] == 0],
            "labels": trig[2][trig[0] == 0]}


@pytest.fixture(scope="module")
def replayed(world):
    from earlyturn.replay import replay

    return replay(world["file"], world["model"], name=world["name"])


def _close(a, b, what):
    a, b = np.asarray(a, dtype=np.float64), np.asarray(b, dtype=np.float64)
    assert a.shape == b.shape, what
    bad = np.flatnonzero(~np.isclose(a, b, rtol=0, atol=ATOL))
    assert not bad.size, f"{what}: frames {bad[:10].tolist()} differ ({a[bad[:3]]} vs {b[bad[:3]]})"


def test_the_recording_makes_the_detector_fire(detected, world):
    # else "the same triggers" would be vacuous
    assert detected["frames"].size >= 1
    assert world["test"].n_events >= 1


def test_replay_equals_detect(detected, replayed, world):
    assert replayed.n_frames == world["T"]
    _close(replayed.belief["request"], detected["belief"], "bel(request)")
    _close(replayed.plausibility["request"], detected["plausibility"], "pl(request)")
    _close(replayed.conflict, detected["conflict"], "conflict")
    frames, labels, scores = replayed.detections()
    assert frames.tolist() == detected["frames"].tolist()
    assert labels.tolist() == detected["labels"].tolist()
    _close(scores, detected["belief"][frames], "trigger score")
    # and the recording's own dropout (5 % of frames, one sensor's channels NaN) is marked
    x = world["test"].frames(0)[: world["T"]]
    sens = world["test"].sensors
    for s in replayed.sensors:
        assert replayed.dropped[s].tolist() == np.isnan(x[:, sens == s]).all(axis=1).tolist()


def test_replay_writes_detections_csv(replayed, world, tmp_path):
    path = replayed.detections_csv(tmp_path / "detections.csv")
    lines = path.read_text().splitlines()
    assert lines[0] == "recording,frame,label,score"
    frames, labels, _ = replayed.detections()
    assert [tuple(x.split(",")[:3]) for x in lines[1:]] == [
        (world["name"], str(f), str(lab)) for f, lab in zip(frames, labels)]


def test_the_engine_fed_in_random_chunks_equals_detect(detected, world):
    """Samples are placed by timestamp: chunking and poll cadence do not change a frame."""
    from earlyturn.live import LiveFusion

    eng = LiveFusion(world["model"], start=0.0, horizon=None)
    assert eng.continuous and eng.rate == RATE and list(eng.streams) == ["s0", "s1"]
    test, T = world["test"], world["T"]
    x = test.frames(0)[:T]
    stamps = (np.arange(T) + 0.5) / RATE
    rng = np.random.default_rng(0)
    pieces = []
    for n in eng.streams:
        cols = np.flatnonzero(test.sensors == n)
        i = 0
        while i < T:
            k = int(rng.integers(1, 30))
            pieces.append((n, x[i:i + k][:, cols], stamps[i:i + k]))
            i += k
    frames, now = [], 0.0
    for n, v, t in pieces:      # in order per stream, polled as time goes by
        eng.push(n, v, t, now=float(t[-1]))
    while len(frames) < T:
        now += 0.37
        frames += eng.poll(now, limit=T - len(frames))
    _close([f.belief["request"] for f in frames], detected["belief"], "bel(request)")
    _close([f.conflict for f in frames], detected["conflict"], "conflict")
    fired = [f.index for f in frames if f.trigger]
    assert fired == detected["frames"].tolist()


def _live(world, *, dropout=(), speed=4.0):
    """A loopback session on the test recording: the simulator in a thread, the session and
    a consumer of its outlet here; bounded in frames and time."""
    from earlyturn.live import (LiveConfig, LiveSession, StreamSim, framed_playback,
                                import_pylsl, stream_labels, unique_suffix)

    sfx = unique_suffix()
    T = world["T"]
    # a generous grace and timeout (session seconds; a quarter in real time at 4x), as in
    # tests/earlyturn/test_live.py: a starved simulator must not make a frame go out early
    cfg = LiveConfig(timeout=6.0, grace=6.0, resolve_timeout=5.0,
                     output_name="belief" + sfx).with_suffix(sfx)
    sess = LiveSession(world["model"], cfg)
    sim = StreamSim(framed_playback(world["file"], world["name"]), speed=speed, suffix=sfx,
                    lead=1.0, dropout=dropout, mode="stall")
    sim.open()
    stop = threading.Event()

    th = sim_thread(sim, 5.0, stop)
    with sess:
        assert sess.connect(timeout=5.0) == []
        sess.start()
        pylsl = import_pylsl()
        (info,) = pylsl.resolve_bypred(f"name='belief{sfx}'", 1, 5.0)
        inlet = pylsl.StreamInlet(info)
        labels = stream_labels(inlet.info(timeout=2.0))
        inlet.open_stream(timeout=2.0)
        th.start()
        timer = threading.Timer(T / RATE / speed + 30.0, stop.set)  # a hard bound
        timer.start()
        try:
            summary = sess.run(max_frames=T, stop=stop)
        finally:
            timer.cancel()
            stop.set()
            th.join(10.0)
        rows = []
        end = time.monotonic() + 3.0
        while len(rows) < T and time.monotonic() < end:
            d, _ = inlet.pull_chunk(timeout=0.1)
            rows += d
        inlet.close_stream()
    return summary, labels, np.asarray(rows)


def test_live_over_loopback_equals_detect_and_publishes_the_trigger(detected, world):
    T = world["T"]
    summary, labels, rows = _live(world)
    assert summary.n_frames == T and [f.index for f in summary.frames] == list(range(T))
    assert sum(summary.late.values()) == 0, summary.late
    fr = summary.frames
    _close([f.belief["request"] for f in fr], detected["belief"], "live bel(request)")
    _close([f.plausibility["request"] for f in fr], detected["plausibility"], "live pl(request)")
    _close([f.conflict for f in fr], detected["conflict"], "live conflict")
    assert [f.index for f in fr if f.trigger] == detected["frames"].tolist()
    assert [f.trigger for f in fr if f.trigger] == detected["labels"].tolist()
    # the robot's side: the outlet carries the trigger
    assert labels[:7] == ("frame", "belief_request", "plausibility_request", "conflict",
                          "decision", "trigger", "score")
    assert rows.shape[0] == T and rows[:, 0].tolist() == list(range(T))
    _close(rows[:, 1], detected["belief"], "outlet bel(request)")
    _close(rows[:, 3], detected["conflict"], "outlet conflict")
    assert np.flatnonzero(rows[:, 5]).tolist() == detected["frames"].tolist()
    assert rows[rows[:, 5] > 0, 5].astype(int).tolist() == detected["labels"].tolist()


@pytest.mark.slow
def test_a_sensor_that_drops_out_and_comes_back_live_equals_replay(world):
    """s0 goes quiet for 4 s (the simulator withholds its samples): live frames those
    frames without it, and equal replay with the same dropout SPEC.

    Slow-marked (``-m slow``): it compares every frame's presence, and under a loaded
    2-core CI run (the other worker compiling numba at full load) s0's very first sample
    reached the session after frame 0's deadline once (frame 0 framed without s0), which
    says nothing about the dropout in the middle; the default suite keeps the loopback
    equality of the same engine without a dropout (the test above)."""
    from earlyturn.replay import replay

    spec = "s0:intervals=8-12"
    rep = replay(world["file"], world["model"], name=world["name"], dropout=spec)
    assert rep.dropped["s0"][int(8 * RATE): int(12 * RATE)].all()
    summary, _, _ = _live(world, dropout=spec)
    fr = summary.frames
    assert [f.index for f in fr] == list(range(world["T"]))
    assert [not f.present["s0"] for f in fr] == rep.dropped["s0"].tolist()
    _close([f.belief["request"] for f in fr], rep.belief["request"], "bel(request)")
    _close([f.conflict for f in fr], rep.conflict, "conflict")
    assert [f.trigger for f in fr] == rep.trigger.tolist()


def test_replay_of_a_file_names_the_recording(world, tmp_path):
    from earlyturn.replay import ReplayError, replay

    with pytest.raises(ReplayError, match="name the one to replay"):
        toy = toy_recordings(subjects=1, per_subject=2, seconds=(5.0, 6.0), frame_rate=RATE)
        toy.save(tmp_path / "two.npz")
        replay(tmp_path / "two.npz", world["model"])
    with pytest.raises(ReplayError, match="no recording named"):
        replay(world["file"], world["model"], name="nobody")


@pytest.mark.slow   # a simulated dataset, a fit and 6,000 Python steps: about a minute
def test_replay_of_an_xdf_recording_equals_detect_on_the_paper_streams(tmp_path):
    """A detector fitted on a dataset of `earlyturn simulate` reads the paper's 50 channels:
    the engine frames the recording's device streams at their native rates (as the dataset
    was framed for detect) and gives detect's frames and triggers."""
    from earlyturn.data.recordings_npz import open_recordings
    from earlyturn.data.simulator import simulate
    from earlyturn.detection import run_detector
    from earlyturn.replay import replay

    ds = simulate(tmp_path / "ds", subjects=3, trials=1, seed=3)
    recs = open_recordings(ds)
    last = recs.subjects[-1]
    det = ContinuousFusion(ContinuousSettings(max_train_frames=1000, max_rows=100,
                                              boosting_iter=5)).fit(recs.subset(recs.subject
                                                                                != last))
    test = recs.subset(recs.subject == last)
    out, trig = run_detector(det, test)
    T = int(test.lengths[0])
    res = replay(ds, det, name=str(test.recording[0]))
    assert res.n_frames == T
    _close(res.belief["request"], out.belief[0, :T], "bel(request)")
    _close(res.conflict, out.conflict[0, :T], "conflict")
    assert res.detections()[0].tolist() == trig[1][trig[0] == 0].tolist()
    assert (res.truth == test.frame_labels()[0, :T]).all()
