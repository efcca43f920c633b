"""Live fusion: the engine without a network, then sessions on loopback LSL.

LSL is confined to 127.0.0.1 by ``tests/lsl_api.cfg``, set before the first
``import pylsl`` of the process. Every session uses its own stream-name suffix
(uuid), so that parallel workers do not see each other's streams, and every
loop is bounded in frames and in time.
"""

from __future__ import annotations

import os
from pathlib import Path

# tests/lsl_api.cfg, found from this file so that the test runs from any working directory
os.environ["LSLAPICFG"] = str(Path(__file__).resolve().parents[1] / "lsl_api.cfg")

import threading  # noqa: E402
import time  # noqa: E402

import numpy as np  # noqa: E402
import pytest  # noqa: E402
from hypothesis import given, settings  # noqa: E402
from hypothesis import strategies as st  # noqa: E402

from tests.earlyturn._streams import sim_thread  # noqa: E402
from earlyturn.data.channels import STREAMS  # noqa: E402
from earlyturn.live import (  # noqa: E402
    LiveConfig,
    LiveError,
    LiveFusion,
    LiveSession,
    StreamSelector,
    import_pylsl,
    output_labels,
    select_channels,
    stream_labels,
    unique_suffix,
)

CROP = 12.0  # seconds of the recording used by the sessions (240 frames)


# ----------------------------------------------------------------------------- fixtures

@pytest.fixture(scope="module")
def world(tmp_path_factory):
    """A small simulated dataset, fusion models fitted on it, and a 12 s recording."""
    from earlyturn.configs import budget, get_config
    from earlyturn.data.recordings import Events, Recording, read_recording, write_recording
    from earlyturn.data.segment import segment_dataset
    from earlyturn.data.simulator import simulate
    from earlyturn.data.xdf import XDFStream
    from earlyturn.experiments import FusionModel
    from predictors.segments import Segments

    root = tmp_path_factory.mktemp("live")
    ds = simulate(root / "ds", subjects=2, trials=1, seed=3)
    seg = Segments.load(segment_dataset(ds, root / "segments.npz"))
    # the live engine streams the rule-based fusion (the learned one is replay's only, so far)
    FusionModel(budget(get_config("fusion_paper"), "test")).fit(seg).save(root / "models")
    rec = read_recording(sorted((ds / "sub-01").glob("**/*.xdf"))[0])
    streams = {}
    for n, s in rec.streams.items():
        k = s.timestamps < rec.start + CROP
        streams[n] = XDFStream(s.name, s.type, s.srate, s.labels, s.timestamps[k], s.values[k],
                               units=s.units, source_id=s.source_id)
    ev = rec.events
    keep = np.flatnonzero(ev.end <= CROP)
    crop = Recording(streams, Events(ev.onset[keep], ev.duration[keep],
                                     [ev.state[i] for i in keep],
                                     [ev.instrument[i] for i in keep]), rec.start, CROP)
    path = write_recording(root / "crop_recording.xdf", crop)
    return {"models": root / "models", "recording": path, "root": root}


@pytest.fixture(scope="module")
def model(world):
    from earlyturn.experiments import load_fusion_model

    return load_fusion_model(world["models"])


@pytest.fixture(scope="module")
def recording(world):
    from earlyturn.data.recordings import read_recording

    return read_recording(world["recording"])


@pytest.fixture(scope="module")
def replayed(world):
    from earlyturn.replay import replay

    return replay(world["recording"], world["models"])


def _bel(frames):
    return np.array([f.belief["requesting"] for f in frames])


def _feed_all(engine, rec, chunk=None, rng=None, now=None):
    """Push a recording's streams into an engine, in chunks of random size and order."""
    pieces = []
    for n, s in rec.streams.items():
        if n not in engine.streams:
            continue
        if chunk is None:
            pieces.append((n, s.values, s.timestamps))
            continue
        i = 0
        while i < len(s.timestamps):
            k = int(rng.integers(1, chunk + 1))
            pieces.append((n, s.values[i:i + k], s.timestamps[i:i + k]))
            i += k
    if rng is not None:
        rng.shuffle(pieces)
    for n, v, t in pieces:
        engine.push(n, v, t, now=rec.start if now is None else now)


# ----------------------------------------------------------------------------- the engine

def test_engine_fed_a_whole_recording_equals_replay(model, recording, replayed):
    eng = LiveFusion(model, start=recording.start, horizon=None)  # all of it arrives at once
    _feed_all(eng, recording)
    frames = eng.poll(recording.start + CROP + 1.0, limit=replayed.n_frames)
    assert [f.index for f in frames] == list(range(replayed.n_frames))
    np.testing.assert_allclose(_bel(frames), replayed.belief["requesting"], atol=1e-9)
    np.testing.assert_allclose([f.plausibility["requesting"] for f in frames],
                               replayed.plausibility["requesting"], atol=1e-9)
    np.testing.assert_allclose([f.conflict for f in frames], replayed.conflict, atol=1e-9)
    assert [f.decision for f in frames] == replayed.decision.tolist()
    for s in model.sensors_:
        assert [not f.present[s] for f in frames] == replayed.dropped[s].tolist()


@settings(max_examples=6, deadline=None)
@given(chunk=st.integers(1, 40), seed=st.integers(0, 2**16),
       step=st.sampled_from([0.013, 0.05, 0.31, 5.0]))
def test_chunking_arrival_order_and_poll_cadence_do_not_change_the_frames(
        model, recording, replayed, chunk, seed, step):
    """Samples are placed by timestamp: how they are chunked, the order chunks arrive in
    (before their frames go out) and how often the engine is polled do not matter."""
    eng = LiveFusion(model, start=recording.start, horizon=None)  # all of it arrives at once
    _feed_all(eng, recording, chunk=chunk, rng=np.random.default_rng(seed))
    frames, now = [], recording.start
    while len(frames) < replayed.n_frames:  # bounded: the clock passes the end in finite steps
        now += step
        frames += eng.poll(now, limit=replayed.n_frames - len(frames))
    assert [f.index for f in frames] == list(range(replayed.n_frames))
    np.testing.assert_allclose(_bel(frames), replayed.belief["requesting"], atol=1e-9)
    assert [f.decision for f in frames] == replayed.decision.tolist()
    assert sum(eng.late.values()) == 0
    assert sum(eng.non_monotonic.values()) > 0  # shuffled chunks do arrive out of order


def test_frame_by_frame_streaming_equals_one_poll(model, recording, replayed):
    """Samples pushed as time goes by, polled every 10 ms: the same frames, mostly by data."""
    eng = LiveFusion(model, start=recording.start, grace=0.2)
    per = {n: (s.values, s.timestamps) for n, s in recording.streams.items()}
    out = []
    for now in recording.start + np.arange(1, int(CROP * 100) + 1) / 100.0:
        for n, (v, t) in per.items():
            k = (t >= now - 0.01) & (t < now)
            if k.any():
                eng.push(n, v[k], t[k], now=now)
        out += eng.poll(now)
    assert [f.index for f in out] == list(range(len(out)))
    assert len(out) >= replayed.n_frames - 2  # the last frames wait for data past the end
    np.testing.assert_allclose(_bel(out), replayed.belief["requesting"][:len(out)], atol=1e-9)
    # the recording's own gaps (BLE losses, occlusions) make a few frames wait for the grace
    assert sum(f.by == "data" for f in out) > 0.9 * len(out)


def test_no_frame_before_its_end_and_none_skipped_without_data(model):
    eng = LiveFusion(model, start=100.0, timeout=0.5, grace=0.05)
    assert eng.poll(100.049) == []
    frames = eng.poll(100.5)  # no stream ever connected: frames go out as they end
    assert [f.index for f in frames] == list(range(10))
    assert all(not any(f.present.values()) and not any(f.connected.values()) for f in frames)
    # every sensor vacuous: what is left is the context and the recursion alone
    ctx = model.fusion(expected_length=eng.window)
    n = len(ctx.sources)
    trace = ctx.run({s: np.zeros((1, 10, model.sources_[s].n_features_in_))
                     for s in model.sensors_},
                    dropout=np.tile(np.arange(n) < 3, (1, 10, 1)), lengths=np.array([10]))
    np.testing.assert_allclose(_bel(frames), trace.belief("requesting")[0], atol=1e-12)


def _emg(t):
    return np.ones((len(t), STREAMS["Myo-EMG"].channel_count)), t


def test_a_connected_stream_holds_a_frame_until_grace_then_it_goes_by_deadline(model):
    eng = LiveFusion(model, start=0.0, timeout=0.5, grace=0.05)
    v, t = _emg(np.arange(0, 0.05, 0.005))        # EMG for frame 0 only
    eng.push("Myo-EMG", v, t, now=0.05)
    assert eng.poll(0.06) == []                   # EMG is connected, has not passed 0.05
    eng.push("Myo-EMG", *_emg(np.array([0.051])), now=0.07)
    (f0,) = eng.poll(0.07)                        # its data passed the frame's end
    assert (f0.index, f0.by, f0.present["myo"], f0.present["epoc"]) == (0, "data", True, False)
    assert eng.poll(0.099) == []
    (f1,) = eng.poll(0.1 + 0.05)                  # frame 1 [0.05, 0.1): EMG stopped at 0.051
    assert (f1.index, f1.by, f1.present["myo"]) == (1, "deadline", True)
    assert f1.connected["myo"] and not f1.connected["kinect"]


def test_a_slow_stream_holds_only_the_frame_its_next_sample_is_due_in(model):
    # 2 Hz affective samples at 0.0 and 0.5: frames between them go out by data as soon as
    # the 200 Hz EMG has passed their end; the frame of the next due sample (after
    # 0 + 0.9 * 0.5 = 0.45) waits for it instead of emitting without it and dropping it as late
    eng = LiveFusion(model, start=0.0, timeout=1.0, grace=1.0)
    aff = STREAMS["Epoc-Affective"].channel_count
    eng.push("Epoc-Affective", np.full((1, aff), 0.3), np.array([0.0]), now=0.0)
    eng.push("Myo-EMG", *_emg(np.arange(0, 0.6, 0.005)), now=0.6)
    out = eng.poll(0.6)
    assert [f.index for f in out] == list(range(9)) and {f.by for f in out} == {"data"}
    assert eng.poll(0.61) == []                   # frame 9 [0.45, 0.5) waits for affective
    eng.push("Epoc-Affective", np.full((1, aff), 0.7), np.array([0.5]), now=0.62)
    out = eng.poll(0.62)
    assert [f.index for f in out] == [9, 10] and {f.by for f in out} == {"data"}
    assert sum(eng.late.values()) == 0


def test_a_stalled_stream_stops_holding_after_the_timeout_and_comes_back(model):
    eng = LiveFusion(model, start=0.0, timeout=0.3, grace=0.05)
    eng.push("Myo-EMG", *_emg(np.arange(0, 0.2, 0.005)), now=0.2)
    out = eng.poll(0.2)
    assert [f.index for f in out] == [0, 1, 2]    # frame 3 ends at 0.2: waits for data
    out = eng.poll(0.45)                          # stalled: deadline for frames 3..7
    assert [f.by for f in out] == ["deadline"] * 5 and out[-1].connected["myo"]
    out = eng.poll(0.6)                           # > timeout since last chunk: no holding
    assert [f.index for f in out] == [8, 9, 10, 11]
    assert {f.by for f in out} == {"data"} and not out[-1].connected["myo"]
    assert not any(f.present["myo"] for f in out)
    eng.push("Myo-EMG", *_emg(np.arange(0.6, 0.708, 0.005)), now=0.7)
    out = eng.poll(0.7)
    assert [f.index for f in out] == [12, 13] and all(f.present["myo"] for f in out)
    assert out[-1].connected["myo"]


def test_late_samples_are_dropped_and_counted_and_frames_never_change(model):
    eng = LiveFusion(model, start=0.0, timeout=1.0, grace=0.0)
    eng.push("Myo-EMG", *_emg(np.arange(0, 0.1, 0.005)), now=0.1)
    a = eng.poll(0.1)
    eng.push("Myo-EMG", *_emg(np.array([0.01, 0.02, 0.12])), now=0.12)  # two late, one fine
    b = eng.poll(0.16)
    assert eng.late["Myo-EMG"] == 2 and eng.non_monotonic["Myo-EMG"] == 2
    assert [f.index for f in a + b] == [0, 1, 2]
    assert b[0].present["myo"]


def test_non_finite_timestamps_are_dropped_and_counted_values_make_a_channel_missing(model):
    eng = LiveFusion(model, start=0.0, grace=0.0)
    v, t = _emg(np.array([0.01, np.nan, np.inf, 0.02, 0.06, 0.11]))
    v[4] = np.nan                                 # the only sample of frame 1
    eng.push("Myo-EMG", v, t, now=0.11)
    f0, f1 = eng.poll(0.11)
    assert eng.invalid["Myo-EMG"] == 2 and eng.received["Myo-EMG"] == 4
    assert f0.present["myo"] and not f1.present["myo"]  # as the aligner treats recordings


def test_samples_stamped_past_the_horizon_are_invalid_not_held(model):
    """A device clock that jumps forward: its samples are dropped and counted at once, not
    kept (with their memory) until the clock reaches them; the stream holds no frame with
    them, and its samples count again once its clock is back (the soak's forward jumps)."""
    from earlyturn.live import FUTURE_HORIZON

    eng = LiveFusion(model, start=0.0, timeout=0.5, grace=0.05)
    assert eng.horizon == FUTURE_HORIZON == 1.0
    eng.push("Myo-EMG", *_emg(np.arange(0, 0.1, 0.005)), now=0.1)
    eng.push("Myo-EMG", *_emg(np.arange(0.1, 0.2, 0.005) + 3.0), now=0.2)  # jumped 3 s ahead
    assert eng.invalid["Myo-EMG"] == 20 and eng.received["Myo-EMG"] == 20
    out = eng.poll(0.3)  # frames 0..4: the jumped samples neither fill nor complete them
    assert [f.present["myo"] for f in out] == [True, True, False, False, False]
    assert [f.by for f in out[2:]] == ["deadline"] * 3
    eng.push("Myo-EMG", *_emg(np.array([0.95, 1.2])), now=0.3)  # within the horizon: kept
    assert eng.invalid["Myo-EMG"] == 20 and eng.received["Myo-EMG"] == 22
    off = LiveFusion(model, start=0.0, horizon=None)
    off.push("Myo-EMG", *_emg(np.array([100.0])), now=0.0)
    assert off.invalid["Myo-EMG"] == 0
    with pytest.raises(LiveError, match="horizon parameter of LiveFusion"):
        LiveFusion(model, start=0.0, horizon=-1)


@pytest.mark.parametrize("stream, shape, message", [
    ("Myo-Foo", (1, 8), "must be one of"),
    ("Myo-EMG", (1, 7), r"must have shape \(1, 8\); got \(1, 7\)"),
])
def test_bad_pushes_are_clear_errors(model, stream, shape, message):
    eng = LiveFusion(model, start=0.0)
    with pytest.raises(LiveError, match=message):
        eng.push(stream, np.zeros(shape), [0.0], now=0.0)


def test_engine_repr_and_frame_repr_read_well(model):
    eng = LiveFusion(model, start=0.0)
    assert repr(eng).startswith("LiveFusion(sensors=['myo', 'epoc', 'kinect']")
    (f,) = eng.poll(0.05)
    assert repr(f).startswith("LiveFrame(0, t=0.00 s, bel(requesting)=")
    assert repr(f).endswith("dropped myo+epoc+kinect)")


# ----------------------------------------------------------------------------- selection, config

def test_channels_are_picked_by_label_from_a_stream_with_extra_channels():
    sel = StreamSelector("Epoc-EEG")
    labels = ("COUNTER",) + tuple(reversed(STREAMS["Epoc-EEG"].labels)) + ("GYROX", "MARKER")
    idx = select_channels(sel, labels, len(labels))
    assert [labels[i] for i in idx] == list(STREAMS["Epoc-EEG"].labels)
    renamed = StreamSelector("Epoc-EEG", type="EEG",
                             labels=tuple(f"EEG.{x}" for x in STREAMS["Epoc-EEG"].labels))
    lab2 = tuple(f"EEG.{x}" for x in STREAMS["Epoc-EEG"].labels) + ("EEG.Counter",)
    assert select_channels(renamed, lab2, 15).tolist() == list(range(14))
    assert renamed.predicate() == "type='EEG'"


@pytest.mark.parametrize("labels, count, message", [
    (("face_roll", "face_pitch"), 2, r"lacks the channel labels \['face_yaw'\]"),
    ((), 4, "no channel labels and 4 channels; expected exactly 3"),
    (("face_roll", "face_pitch", "face_yaw", "face_yaw"), 4, "more than once"),
    (("face_roll", "face_pitch", "face_yaw"), 5, "declares 5 channels but labels 3"),
])
def test_malformed_stream_headers_are_clear_errors(labels, count, message):
    with pytest.raises(LiveError, match=message):
        select_channels(StreamSelector("Kinect-Face"), labels, count)


def test_selectors_validate_and_build_predicates():
    assert StreamSelector("Myo-EMG").predicate() == "name='Myo-EMG'"
    assert StreamSelector("Myo-EMG", name="X", source_id="s1").predicate() == \
        "name='X' and source_id='s1'"
    with pytest.raises(LiveError, match="must be one of"):
        StreamSelector("EMG")
    with pytest.raises(LiveError, match="must name 8 channels"):
        StreamSelector("Myo-EMG", labels=("a",))
    with pytest.raises(LiveError, match="without quotes"):
        StreamSelector("Myo-EMG", name="a' or name='b")


def test_live_config_from_toml(tmp_path):
    p = tmp_path / "live.toml"
    p.write_text('[live]\ntimeout = 1.5\ngrace = 0.02\nwindow = 30\n'
                 '[live.streams.Epoc-EEG]\ntype = "EEG"\nsource_id = "emotiv-1"\n')
    cfg = LiveConfig.from_toml(p)
    assert (cfg.timeout, cfg.grace, cfg.window) == (1.5, 0.02, 30)
    assert cfg.selector("Epoc-EEG").predicate() == "type='EEG' and source_id='emotiv-1'"
    assert cfg.selector("Myo-EMG").predicate() == "name='Myo-EMG'"
    assert cfg.with_suffix("-x").selector("Myo-EMG").predicate() == "name='Myo-EMG-x'"


@pytest.mark.parametrize("text, message", [
    ("[live]\ntimeot = 1\n", r"unknown keys \['timeot'\]"),
    ("[live]\ntimeout = 0\n", "timeout parameter of LiveConfig must be a positive"),
    ("[live]\ngrace = -1\n", "grace parameter of LiveConfig must be a non-negative"),
    ("[live]\nwindow = 0\n", "window parameter"),
    ("[live.streams.Epoc-EEG]\nlabel = ['a']\n", r"unknown keys \['label'\]"),
    ("[live.streams.EEG]\ntype = 'EEG'\n", "must be one of"),
    ("[live\n", "not valid TOML"),
])
def test_bad_live_configs_are_refused(tmp_path, text, message):
    p = tmp_path / "bad.toml"
    p.write_text(text)
    with pytest.raises(LiveError, match=message):
        LiveConfig.from_toml(p)


def test_pylsl_config_must_exist_and_cannot_change_after_import(tmp_path):
    with pytest.raises(LiveError, match="existing lsl_api.cfg"):
        import_pylsl(tmp_path / "none.cfg")
    import_pylsl()
    other = tmp_path / "other.cfg"
    other.write_text("[multicast]\nResolveScope = machine\n")
    with pytest.raises(LiveError, match="already imported"):
        import_pylsl(other)


def test_the_shipped_configs_keep_lsl_on_loopback():
    import configparser

    from earlyturn.live import LOOPBACK_CONFIG

    for path in (Path(os.environ["LSLAPICFG"]), LOOPBACK_CONFIG):
        c = configparser.ConfigParser()
        c.read(path)
        assert c["multicast"]["ResolveScope"] == "machine"
        assert c["multicast"]["MachineAddresses"] == "{127.0.0.1}"
        for k in ("LinkAddresses", "SiteAddresses", "OrganizationAddresses", "GlobalAddresses"):
            assert c["multicast"][k] == "{}"
        assert c["lab"]["KnownPeers"] == "{127.0.0.1}" and c["ports"]["IPv6"] == "disable"


# names that earlyturn/live.py and earlyturn/live_sim.py had before they became the package
_OLD_LIVE = ("LOOPBACK_CONFIG", "OUTPUT_NAME", "LiveError", "import_pylsl", "StreamSelector",
             "LiveConfig", "LiveFrame", "LiveFusion", "LiveSession", "LiveSummary",
             "select_channels", "output_labels", "stream_labels", "SIM_DESC", "SLOW_LOOKAHEAD",
             "lookahead", "unique_suffix", "iter_frames")
_OLD_LIVE_SIM = ("SimLog", "DEFAULT_CHUNKS", "load_for_streaming", "stream_recording",
                 "StreamSim")


def test_the_package_keeps_the_old_names_and_live_sim_is_a_deprecated_alias():
    import earlyturn.live as live
    from earlyturn.live import sim

    assert set(_OLD_LIVE + _OLD_LIVE_SIM) <= set(live.__all__)
    for n in live.__all__:
        getattr(live, n)
    assert all(getattr(live, n) is getattr(sim, n) for n in _OLD_LIVE_SIM)
    with pytest.deprecated_call(match="earlyturn.live_sim is deprecated"):
        from earlyturn.live_sim import StreamSim
    assert StreamSim is sim.StreamSim
    import earlyturn.live_sim as old

    with pytest.raises(AttributeError, match="no attribute 'LiveSession'"):
        old.LiveSession  # noqa: B018 - only the simulator's names are forwarded


def test_the_live_modules_import_one_way():
    """config <- lsl, engine <- session; sim reads config and lsl; none imports the package."""
    import ast

    import earlyturn.live as live

    allowed = {"config": set(), "lsl": {"config"}, "engine": {"config"},
               "session": {"config", "lsl", "engine"}, "sim": {"config", "lsl"}}
    root = Path(live.__file__).parent
    for mod, ok in allowed.items():
        got = set()
        for node in ast.walk(ast.parse((root / f"{mod}.py").read_text(encoding="utf-8"))):
            names = ([node.module or ""] if isinstance(node, ast.ImportFrom) else
                     [a.name for a in node.names] if isinstance(node, ast.Import) else [])
            for name in names:
                if name == "earlyturn.live":
                    got.add("__init__")
                elif name.startswith("earlyturn.live."):
                    got.add(name.split(".")[2])
        assert got <= ok, f"earlyturn/live/{mod}.py imports {sorted(got - ok)}"


# ----------------------------------------------------------------------------- loopback sessions

def _session(world, suffix, *, dropout=(), speed=4.0, grace=0.5, timeout=0.5, record=None,
             frames=240, consumer=False):
    """A simulated session: stream-sim in a thread, a live session here; both bounded."""
    from earlyturn.live import StreamSim, load_for_streaming

    cfg = LiveConfig(timeout=timeout, grace=grace, resolve_timeout=5.0,
                     output_name="belief" + suffix).with_suffix(suffix)
    sess = LiveSession(world["models"], cfg, record=record)
    cfg_out = sess.config.output_name
    sim = StreamSim(load_for_streaming(world["recording"]), speed=speed, dropout=dropout,
                    suffix=suffix, lead=1.0)
    sim.open()
    stop = threading.Event()
    logs = {}

    got = {}
    th = sim_thread(sim, 5.0, stop, logs)
    with sess:
        assert sess.connect(timeout=5.0) == []
        sess.start()
        if consumer:
            pylsl = import_pylsl()
            (info,) = pylsl.resolve_bypred(f"name='{cfg_out}'", 1, 5.0)
            inlet = pylsl.StreamInlet(info)
            got["labels"] = stream_labels(inlet.info(timeout=2.0))
            inlet.open_stream(timeout=2.0)
        th.start()
        timer = threading.Timer(CROP / speed + 20.0, stop.set)  # a hard bound on the session
        timer.start()
        try:
            summary = sess.run(max_frames=frames, stop=stop)
        finally:
            timer.cancel()
            stop.set()
            th.join(10.0)
        if consumer:
            rows, ts = [], []
            end = time.monotonic() + 2.0
            while len(rows) < frames and time.monotonic() < end:
                d, t = inlet.pull_chunk(timeout=0.1)
                rows += d
                ts += t
            got["rows"], got["ts"] = np.asarray(rows), np.asarray(ts)
            inlet.close_stream()
    return summary, logs.get("sim"), got


def test_live_over_loopback_equals_replay_and_its_record_replays_the_same(world, replayed,
                                                                          tmp_path):
    from earlyturn.replay import replay

    sfx = unique_suffix()
    # a generous grace and timeout (session seconds; a quarter of that in real time at 4x):
    # a simulator thread starved by a loaded machine must not make samples late here. The
    # session's last frames have no next sample to complete them and go out by the deadline;
    # with a grace of 2 s (0.5 s real) a simulator starved under load (two busy loops beside
    # the test) had not pushed their last samples yet in 2 runs of 8, and the session, done,
    # never saw them (not late: unseen), so those frames differed from the replay by 2e-5.
    # 6 s (1.5 s real): 10 of 10 runs under the same load passed.
    summary, log, got = _session(world, sfx, record=tmp_path / "live_recording.xdf",
                                 consumer=True, grace=6.0, timeout=6.0)
    assert summary.n_frames == 240 and [f.index for f in summary.frames] == list(range(240))
    assert sum(summary.late.values()) == 0, summary.late
    differ = np.flatnonzero(~np.isclose(_bel(summary.frames), replayed.belief["requesting"], rtol=0,
                                        atol=1e-9))
    assert not differ.size, (f"frames {differ.tolist()} differ from the replay; emitted by "
                             f"{[summary.frames[i].by for i in differ]}")
    np.testing.assert_allclose(_bel(summary.frames), replayed.belief["requesting"], atol=1e-9)
    np.testing.assert_allclose([f.conflict for f in summary.frames], replayed.conflict,
                               atol=1e-9)
    np.testing.assert_allclose([f.plausibility["requesting"] for f in summary.frames],
                               replayed.plausibility["requesting"], atol=1e-9)
    assert [f.decision for f in summary.frames] == replayed.decision.tolist()
    # the robot's side: the outlet's header and rows
    sensors = ["myo", "epoc", "kinect"]
    assert got["labels"] == output_labels(sensors)
    rows = got["rows"]
    assert len(rows) == 240 and rows[:, 0].tolist() == list(range(240))
    np.testing.assert_allclose(rows[:, 1], replayed.belief["requesting"], atol=1e-9)
    np.testing.assert_allclose(rows[:, 3], replayed.conflict, atol=1e-9)
    np.testing.assert_array_equal(rows[:, 5:8] == 0,
                                  np.stack([replayed.dropped[s] for s in sensors], 1))
    # what it received replays to what it decided
    back = replay(summary.recording, world["models"])
    np.testing.assert_allclose(back.belief["requesting"], _bel(summary.frames), atol=1e-9)
    assert log.dropped == 0 and len(log.pushed) > 5000


def test_a_sensor_killed_and_restarted_shows_the_dropout_and_recovers(world):
    sfx = unique_suffix()
    # speed 2, not faster: liblsl re-resolves a restarted outlet in 1.2-1.6 s of real time here
    # (sometimes more under load), and the session must leave it that long after the restart
    summary, log, _ = _session(world, sfx, dropout="kinect:intervals=2-4", speed=2.0,
                               grace=0.3, timeout=0.4)
    assert [e[2] for e in log.events] == ["closed"] * 3 + ["opened"] * 3
    frames = summary.frames
    assert [f.index for f in frames] == list(range(240))  # no frame skipped
    present = np.array([f.present["kinect"] for f in frames])
    connected = np.array([f.connected["kinect"] for f in frames])
    assert not present[40:80].any()                    # the dropout is in the output
    assert not connected[50:80].any()                  # and declared after the timeout
    # used before (away from the start-up and the kill, whose edge frames a loaded machine
    # can miss), and again once the stream is back (liblsl takes a few session seconds to
    # reconnect): judged on the 20 frames after it returns, not on the session's last
    # frames, which a loaded machine can push past the grace deadline (late, by policy)
    assert present[5:35].mean() > 0.8
    assert present[80:].any(), "the restarted sensor was never used again"
    back = 80 + int(np.argmax(present[80:]))
    assert back <= 220, f"the sensor came back only at frame {back}"
    assert present[back:back + 20].mean() > 0.8 and connected[back:back + 20].mean() > 0.8
    assert all(np.isfinite(f.belief["requesting"]) for f in frames)
    myo = np.array([f.present["myo"] for f in frames])
    assert myo[40:80].mean() > 0.8                    # the others go on
    kinds = [(s, k) for _, s, k in summary.connections if s.startswith("Kinect")]
    gone = kinds.index(("Kinect-Body", "disconnected"))
    assert ("Kinect-Body", "connected") in kinds[gone:]


def test_a_stream_with_extra_channels_is_read_by_label_and_a_bad_one_is_refused(world):
    """Over LSL: an EEG stream with extra, shuffled channels; one without the labels."""
    pylsl = import_pylsl()
    sfx = unique_suffix()
    spec = STREAMS["Epoc-EEG"]
    labels = ("COUNTER",) + tuple(reversed(spec.labels)) + ("MARKER",)
    info = pylsl.StreamInfo("EmotivPRO" + sfx, "EEG", len(labels), 128.0, pylsl.cf_float32,
                            "emotiv" + sfx)
    chans = info.desc().append_child("channels")
    for lab in labels:
        chans.append_child("channel").append_child_value("label", lab)
    outlet = pylsl.StreamOutlet(info)
    bad = pylsl.StreamInfo("Bad" + sfx, "Gyro", 5, 128.0, pylsl.cf_float32, "bad" + sfx)
    bad_outlet = pylsl.StreamOutlet(bad)
    cfg = LiveConfig(resolve_timeout=3.0, streams={
        "Epoc-EEG": StreamSelector("Epoc-EEG", name="EmotivPRO" + sfx)})
    with LiveSession(world["models"], cfg) as sess:
        missing = sess.connect(timeout=1.0)
        assert "Epoc-EEG" not in missing and "Myo-EMG" in missing
        eng = sess.start()
        row = np.arange(len(labels), dtype=np.float32)
        t0 = eng.start
        # bounded: at most 200 polls of 10 ms for one sample to come through
        for _ in range(200):
            outlet.push_sample(row, t0 + 0.01)
            data, ts = sess._pull(sess._inlets["Epoc-EEG"])
            if ts is not None:
                break
            time.sleep(0.01)
        assert ts is not None
        picked = data[:, sess._inlets["Epoc-EEG"].cols][0]
        assert picked.tolist() == [float(labels.index(x)) for x in spec.labels]
    cfg = LiveConfig(resolve_timeout=3.0, streams={
        "Epoc-Gyro": StreamSelector("Epoc-Gyro", name="Bad" + sfx)})
    with LiveSession(world["models"], cfg) as sess:
        with pytest.raises(LiveError, match="no channel labels and 5 channels; expected "
                                            "exactly 2"):
            sess.connect(timeout=1.0)
    del outlet, bad_outlet


def test_a_stream_that_appears_while_running_and_does_not_fit_is_refused_not_fatal(world):
    pylsl = import_pylsl()
    sfx = unique_suffix()
    cfg = LiveConfig(resolve_timeout=0.1, output_name="belief" + sfx).with_suffix(sfx)
    with LiveSession(world["models"], cfg) as sess:
        assert len(sess.connect(timeout=0.1)) == 8
        sess.start()
        bad = pylsl.StreamOutlet(pylsl.StreamInfo("Myo-EMG" + sfx, "EMG", 3, 200.0,
                                                  pylsl.cf_float32, "bad" + sfx))
        summary = sess.run(max_frames=40)  # 2 s of real time, no sensor at all
        del bad
    assert [f.index for f in summary.frames] == list(range(40))
    assert not any(any(f.present.values()) for f in summary.frames)
    refused = [w for _, s, w in summary.connections if s == "Myo-EMG"]
    assert refused and refused[0].startswith("refused: The LSL stream for 'Myo-EMG' has no "
                                             "channel labels and 3 channels")


def test_a_session_without_keep_frames_keeps_nothing_per_frame(world):
    """``earlyturn live`` runs for hours with keep_frames=False: the summary has counts only.
    (The session kept every frame's publication time anyway: a float a frame, 2 MiB an hour.)"""
    sfx = unique_suffix()
    cfg = LiveConfig(resolve_timeout=0.1, output_name="belief" + sfx).with_suffix(sfx)
    with LiveSession(world["models"], cfg, keep_frames=False) as sess:
        sess.connect(timeout=0.1)
        sess.start()
        seen = []
        summary = sess.run(max_frames=30, on_frame=seen.append)  # 1.5 s, no sensor at all
    assert summary.n_frames == 30 and [f.index for f in seen] == list(range(30))
    assert summary.frames == [] and summary.published.shape == (0,)


@pytest.mark.parametrize("mode", ["stall", "disconnect"])
def test_stream_sim_loops_on_with_increasing_stamps_and_withholds_dropped_frames(world, mode):
    from earlyturn.live import StreamSim, load_for_streaming

    rec = load_for_streaming(world["recording"])
    sim = StreamSim(rec, speed=200.0, loop=True, suffix=unique_suffix(), lead=0.0, mode=mode,
                    dropout="myo:intervals=3-5")
    try:
        log = sim.play(duration=1.5 * CROP)  # no consumer needed; 0.1 s of real time
    finally:
        sim.close()
    rel_last = log.last - log.session_start
    assert CROP < rel_last.max() <= 1.5 * CROP + 0.05  # went round once more
    for j, name in enumerate(log.streams):
        mine = rel_last[log.stream == j]
        assert (np.diff(mine) >= 0).all(), name
        if STREAMS[name].sensor == "myo":  # nothing of the Myo in [3, 5) s, either round
            assert not ((mine >= 3.0) & (mine < 4.99)).any()
            assert not ((mine >= CROP + 3.0) & (mine < CROP + 4.99)).any()
    assert log.dropped > 0
    kinds = sorted({k for _, _, k in log.events})
    assert kinds == ([] if mode == "stall" else ["closed", "opened"])


def test_stream_sim_faults_hook_withholds_shifts_and_restarts_outlets(world):
    """``play(faults=...)``: None withholds a push, a number shifts its stamps, and the hook
    may close and reopen outlets (``set_open``) as the soak's restarts do."""
    from earlyturn.live import StreamSim, load_for_streaming

    rec = load_for_streaming(world["recording"])
    sim = StreamSim(rec, speed=200.0, suffix=unique_suffix(), lead=0.0, mode="stall")
    calls = []

    def faults(name, t):
        calls.append(t)
        if name == "Myo-EMG" and 2.0 <= t < 3.0:
            return None
        if name == "Kinect-Audio":
            sim.set_open(name, not 6.0 <= t < 7.0)  # closed for a second, then back
            return 0.0
        return 100.0 if name == "Kinect-Face" and 4.0 <= t < 5.0 else 0.0

    try:
        log = sim.play(duration=CROP, faults=faults)
    finally:
        sim.close()
    assert np.all(np.diff(calls) >= 0)  # asked in time order
    rel = log.last - log.session_start
    j = {n: i for i, n in enumerate(log.streams)}
    emg, face = rel[log.stream == j["Myo-EMG"]], rel[log.stream == j["Kinect-Face"]]
    audio = rel[log.stream == j["Kinect-Audio"]]
    assert not ((emg >= 2.0) & (emg < 2.99)).any() and ((emg >= 3.0) & (emg < 4.0)).any()
    assert ((face >= 104.0) & (face < 105.0)).any() and not ((face >= 4.03) & (face < 5.0)).any()
    assert not ((audio >= 6.04) & (audio < 7.0)).any() and (audio >= 7.04).any()
    assert 0.8 * 230 <= log.dropped <= 232  # a second of EMG (200 Hz) and of audio (30 Hz)


# ----------------------------------------------------------------------------- the CLI

def test_cli_verbs_are_registered_and_fail_clearly(world, tmp_path):
    from typer.testing import CliRunner

    from earlyturn.cli import app

    runner = CliRunner()
    res = runner.invoke(app, ["stream-sim", str(tmp_path / "nothing")])
    assert res.exit_code == 2 and "does not exist" in res.output
    res = runner.invoke(app, ["stream-sim", str(world["recording"]), "--speed", "0"])
    assert res.exit_code == 2 and "speed parameter" in res.output
    res = runner.invoke(app, ["stream-sim", str(world["recording"]), "--dropout", "myo:gone"])
    assert res.exit_code == 2 and "SENSOR:permanent@T" in res.output
    res = runner.invoke(app, ["live", "--models", str(tmp_path)])
    assert res.exit_code == 2 and "no manifest.json" in res.output
    bad = tmp_path / "bad.toml"
    bad.write_text("[live]\ngrace = 'x'\n")
    res = runner.invoke(app, ["live", "--models", str(world["models"]), "--config", str(bad)])
    assert res.exit_code == 2 and "grace parameter" in res.output


def test_cli_stream_sim_plays_a_recording_fast_without_consumers(world):
    from typer.testing import CliRunner

    from earlyturn.cli import app

    res = CliRunner().invoke(app, ["stream-sim", str(world["recording"]), "--speed", "60",
                                   "--wait", "0", "--lead", "0", "--suffix", unique_suffix(),
                                   "--dropout", "epoc:intervals=0-12"])
    assert res.exit_code == 0, res.output
    pushed = int(res.output.split("pushed ")[1].split()[0])
    assert 2000 < pushed < 6000 and "withheld by dropout" in res.output


def test_cli_live_runs_a_bounded_session_against_stream_sim(world, tmp_path):
    from typer.testing import CliRunner

    from earlyturn.cli import app
    from earlyturn.data.xdf import read_xdf
    from earlyturn.live import StreamSim, load_for_streaming

    sfx = unique_suffix()
    out = tmp_path / "cli_recording.xdf"
    sim = StreamSim(load_for_streaming(world["recording"]), speed=4.0, suffix=sfx, lead=2.0)
    sim.open()
    stop = threading.Event()

    th = sim_thread(sim, 10.0, stop)
    th.start()
    try:
        res = CliRunner().invoke(app, ["live", "--models", str(world["models"]), "--suffix",
                                       sfx, "--duration", "3", "--record", str(out), "-q",
                                       "--output-name", "belief" + sfx])
    finally:
        stop.set()
        th.join(15.0)
    assert res.exit_code == 0, res.output
    assert "60 frames" in res.output
    names = [s.name for s in read_xdf(out).streams]
    assert "belief" + sfx in names and "Myo-EMG" in names


def test_the_live_engine_refuses_a_learned_fusion_model_clearly():
    from earlyturn.live import LiveError, LiveFusion

    class _Cfg:
        name, combiner = "fusion", "learned"

    class _Model:
        config = _Cfg()

    with pytest.raises(LiveError, match="'learned' fusion, which `earlyturn replay` runs"):
        LiveFusion(_Model(), start=0.0)
