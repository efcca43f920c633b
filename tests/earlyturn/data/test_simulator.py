"""Simulator: documented statistics, cue order, cues visible in the right channels, determinism."""

from __future__ import annotations

import numpy as np
import pytest

from context.workflow import INSTRUMENTS, abdominal_incision_closure
from earlyturn.data.framing import align
from earlyturn.data.channels import CHANNELS, STREAM_ORDER
from earlyturn.data.simulator import (CUES, SimulatorParams, _timeline, draw_subject,
                                      simulate_trial)

P = SimulatorParams()


def _styles(n, seed=0):
    ss = np.random.SeedSequence(seed).spawn(n)
    return [draw_subject(i + 1, np.random.default_rng(s), P) for i, s in enumerate(ss)]


def test_timeline_statistics_match_the_documented_ones():
    """12 x 5 timelines: counts, durations and request lengths of docs/simulator.md."""
    rng = np.random.default_rng(7)
    durations, counts, D = [], [], []
    for style in _styles(12):
        for trial in range(5):
            tr = _timeline(style, trial, rng, P)
            durations.append(tr.duration)
            counts.append(len(tr.requests))
            D += [r["D"] for r in tr.requests]
            assert {r["instrument"] for r in tr.requests} <= set(INSTRUMENTS)
    assert all(P.trial_min_s <= d <= P.trial_max_s for d in durations)   # 3-7 min
    assert 13 <= min(counts) and max(counts) <= 15
    assert 780 <= sum(counts) <= 900                                       # ~840
    assert 1.8 <= float(np.median(D)) <= 2.2                               # ~2 s = 40 frames
    assert 0.5 < np.mean(D) / np.median(D) < 1.3


def test_request_order_follows_the_procedure():
    proc = abdominal_incision_closure()
    rng = np.random.default_rng(1)
    for style in _styles(3):
        tr = _timeline(style, 0, rng, P)
        steps = list(dict.fromkeys(r["step"] for r in tr.requests))
        assert proc.is_valid_order(steps)
        assert tr.requests[0]["instrument"] == "scalpel"


def test_cue_order_early_to_late():
    """Torso and gaze start early, arm in the middle, speech and hand late (paper III-C)."""
    rng = np.random.default_rng(2)
    starts = {c: [] for c in CUES}
    for style in _styles(6):
        tr = _timeline(style, 1, rng, P)
        for r in tr.requests:
            cues = r["cues"]
            # the requesting state spans the earliest cue start to the latest cue end
            assert min(a for a, _, _ in cues.values()) == pytest.approx(0.0, abs=1e-9)
            assert max(b for _, b, _ in cues.values()) == pytest.approx(r["D"], rel=1e-9)
            assert "speech" in cues                       # verbal commands were required
            for c, (a, b, _) in cues.items():
                assert 0 <= a < b
                starts[c].append(a / r["D"])
    med = {c: np.median(v) for c, v in starts.items()}
    assert med["torso"] < med["arm"] < med["speech"] < med["hand"]
    assert med["gaze"] < med["arm"]


@pytest.fixture(scope="module")
def trial():
    params = SimulatorParams(trial_min_s=60.0, trial_max_s=90.0)
    style = _styles(1, seed=3)[0]
    rec, cues = simulate_trial(style, 0, np.random.SeedSequence(11), params)
    return rec, cues, style


def test_trial_is_a_valid_recording(trial):
    rec, cues, _ = trial
    assert list(rec.streams) == list(STREAM_ORDER)
    ev = rec.events
    assert ev.onset[0] == 0.0
    np.testing.assert_allclose(ev.end[:-1], ev.onset[1:], atol=1e-9)     # rows abut
    assert ev.end[-1] == pytest.approx(rec.duration, abs=1e-3)
    kinds = {k for _, _, _, k, _ in cues}
    assert kinds == {"cue", "distractor", "dropout"}
    # streams are in device clocks: raw timestamps are off the recorder clock by seconds
    emg = rec.streams["Myo-EMG"]
    assert emg.clock_times.size >= 2
    assert np.abs(emg.clock_values).max() > 0.0


def test_cues_show_in_the_channels_a_sensor_would_show_them(trial):
    rec, cues, style = trial
    from earlyturn.data.xdf import XDFStream
    from earlyturn.data.recordings import Recording

    # put the streams on the recorder clock, as pyxdf's clock sync does
    synced = {}
    for n, s in rec.streams.items():
        off = np.interp(s.timestamps, s.clock_times, s.clock_values)
        synced[n] = XDFStream(n, s.type, s.srate, s.labels, s.timestamps + off, s.values)
    a = align(Recording(synced, rec.events, rec.start, rec.duration))
    assert a.channels == CHANNELS and a.frames.shape[1] == 50          # the paper's channel set
    f = a.frames.astype(np.float64)
    T = f.shape[0]

    def frames_of(name, kind="cue"):
        m = np.zeros(T, bool)
        for on, du, n, k, _ in cues:
            if n == name and k == kind:
                m[int(on * 20): int((on + du) * 20)] = True
        return m

    quiet = a.labels == 0
    for on, du, n, k, _ in cues:
        if k == "distractor" and n in ("talk", "nurse_voice", "clatter", "receive"):
            quiet[max(int(on * 20) - 10, 0): int((on + du) * 20) + 10] = False
    audio = CHANNELS.index("kinect.audio")
    sp = frames_of("speech")
    assert np.nanmean(f[sp, audio]) > 3 * np.nanmean(f[quiet, audio])
    # reaching toward the nurse raises the Myo's forearm pitch (orientation_y)
    arm = frames_of("arm")
    if arm.any():
        pitch = CHANNELS.index("myo.orientation_y")
        assert np.nanmean(f[arm, pitch]) > np.nanmean(f[quiet, pitch])
    # EEG never carries the speech envelope as a level: channels stay near the DC offset
    eeg = [CHANNELS.index(f"epoc.{c}") for c in ("AF3", "O1")]
    assert 3500 < np.nanmedian(f[:, eeg]) < 5000


def test_deterministic_from_the_seed():
    params = SimulatorParams(trial_min_s=30.0, trial_max_s=40.0)
    style = _styles(1, seed=5)[0]
    r1, c1 = simulate_trial(style, 2, np.random.SeedSequence(9), params)
    r2, c2 = simulate_trial(style, 2, np.random.SeedSequence(9), params)
    r3, _ = simulate_trial(style, 2, np.random.SeedSequence(10), params)
    assert c1 == c2
    for n in STREAM_ORDER:
        np.testing.assert_array_equal(r1.streams[n].values, r2.streams[n].values)
        np.testing.assert_array_equal(r1.streams[n].timestamps, r2.streams[n].timestamps)
    assert not np.array_equal(r1.streams["Myo-EMG"].values[:100],
                              r3.streams["Myo-EMG"].values[:100])


def test_styles_cover_both_head_habits_and_handedness():
    styles = _styles(40, seed=1)
    assert {s.head_turner for s in styles} == {True, False}
    assert {s.right_handed for s in styles} == {True, False}
    turners = [s.gaze_yaw for s in styles if s.head_turner]
    lookers = [s.gaze_yaw for s in styles if not s.head_turner]
    assert min(turners) > max(lookers)


def test_params_key_changes_with_any_parameter():
    assert SimulatorParams().key() == SimulatorParams().key()
    assert SimulatorParams(rate_talk=0.9).key() != SimulatorParams().key()
