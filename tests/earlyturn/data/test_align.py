"""20 Hz alignment: aggregation rules, dropout mask, jitter and clock offsets, live = replay."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from earlyturn.data.framing import FrameAligner, align, hold_fill
from earlyturn.data.channels import CHANNELS, STREAM_ORDER, STREAMS, channel_kinds
from earlyturn.data.recordings import Events, Recording, read_recording, write_recording
from earlyturn.data.xdf import XDFStream


def test_hand_computed_rules():
    specs = [STREAMS["Myo-EMG"], STREAMS["Kinect-Face"], STREAMS["Kinect-Audio"],
             STREAMS["Epoc-Affective"]]
    al = FrameAligner(10.0, specs)
    al.push("Myo-EMG", np.array([[3.0] * 8, [-4.0] * 8]), [10.01, 10.02])
    al.push("Kinect-Face", np.array([[179.0, 0, 10], [-179.0, 0, 20]]), [10.01, 10.03])
    al.push("Kinect-Audio", np.array([[0.2], [0.7], [0.1]]), [10.0, 10.02, 10.04])
    al.push("Epoc-Affective", np.array([[0.5] * 5]), [9.9])  # before frame 0: held
    ch = al.pop_ready(10.05)
    assert ch.frames.shape == (1, 8 + 3 + 1 + 5)
    np.testing.assert_allclose(ch.frames[0, :8], np.sqrt(12.5), rtol=1e-6)
    assert abs(abs(ch.frames[0, 8]) - 180.0) < 1e-3          # circular mean of 179, -179
    np.testing.assert_allclose(ch.frames[0, 10], 15.0, rtol=1e-6)
    np.testing.assert_allclose(ch.frames[0, 11], 0.7)
    np.testing.assert_allclose(ch.frames[0, 12:], 0.5)
    # nothing more arrives: EMG frame missing, affective stale after max_gap (1.25 s)
    ch = al.pop_ready(11.5)
    assert ch.index.tolist() == list(range(1, 30))
    assert np.isnan(ch.frames[:, :12]).all()
    held = ~np.isnan(ch.frames[:, 12])
    assert held[: int(round((11.15 - 10.05) / 0.05))].all() and not held[-1]
    assert al.sensors == ("myo", "kinect", "epoc")
    assert ch.dropout.shape == (29, 3) and ch.dropout[:, :2].all()
    assert ch.dropout[:, 2].tolist() == (~held).tolist()


def test_boundary_is_half_open_and_late_samples_are_counted():
    al = FrameAligner(0.0, [STREAMS["Epoc-Gyro"]])
    al.push("Epoc-Gyro", np.array([[1.0, 1.0], [5.0, 5.0]]), [0.0499999, 0.05])
    f = al.pop_ready(0.1).frames
    assert f[0, 0] == 1.0 and f[1, 0] == 5.0
    al.push("Epoc-Gyro", np.array([[9.0, 9.0]]), [0.07])
    al.push("Epoc-Gyro", np.array([[2.0, 2.0]]), [0.12])
    assert al.pop_ready(0.1).frames.shape[0] == 0
    assert al.late == {"Epoc-Gyro": 1}      # 0.07 s belongs to frame 1, already out
    assert al.pop_ready(0.15).frames[0, 0] == 2.0


def _reference(spec, ts, vals, start, T, rate=20.0):
    """Loop-per-frame reference of the aggregation rules (not for slow streams)."""
    out = np.full((T, spec.channel_count), np.nan)
    for k in range(T):
        lo, hi = start + k / rate, start + (k + 1) / rate
        sel = (ts >= lo) & (ts < hi)
        if not sel.any():
            continue
        x = vals[sel]
        for j, kind in enumerate(spec.kinds):
            if kind == "emg":
                out[k, j] = np.sqrt(np.mean(x[:, j] ** 2))
            elif kind in ("eeg", "motion"):
                out[k, j] = np.mean(x[:, j])
            elif kind == "angle":
                r = np.deg2rad(x[:, j])
                out[k, j] = np.rad2deg(np.arctan2(np.sin(r).sum(), np.cos(r).sum()))
            elif kind == "audio":
                out[k, j] = np.max(x[:, j])
    return out


def _synthetic_recording(rng, duration=6.0, start=100.0, offsets=True, gap=(2.0, 2.6)):
    """Streams with jitter, a Myo dropout, in sender clocks with clock offsets."""
    streams, true = [], {}
    for name in STREAM_ORDER:
        spec = STREAMS[name]
        n = int(duration * spec.srate)
        t = start + (np.arange(n) + 0.5) / spec.srate + rng.normal(0, 0.15 / spec.srate, n)
        t = np.sort(t)
        # keep true times clear of frame edges so a 1e-7 s clock-fit error cannot move them
        frac = ((t - start) * 20) % 1
        t = np.where(frac < 1e-3, t + 1e-4, np.where(frac > 1 - 1e-3, t - 1e-4, t))
        if spec.sensor == "myo":
            t = t[(t < start + gap[0]) | (t >= start + gap[1])]
        v = rng.normal(size=(len(t), spec.channel_count)) * 10
        if "angle" in spec.kinds:
            v[:, :3] = rng.uniform(-179, 179, size=(len(t), 3))
        true[name] = (t, v.astype(np.float32))
        off0 = rng.uniform(-5, 5) if offsets else 0.0
        drift = rng.uniform(-3e-5, 3e-5) if offsets else 0.0
        sent = t - (off0 + drift * t)
        ct = np.arange(sent[0] - 1, sent[-1] + 5, 5.0) if offsets else np.zeros(0)
        cv = off0 + drift * (ct + off0)  # offset at the sender time ct (drift is tiny)
        streams.append(XDFStream(name, spec.type, spec.srate, spec.labels, sent,
                                 v.astype(np.float32), ct, cv))
    ev = Events([1.0, 4.0], [1.5, 1.0], ["requesting", "requesting"], ["scalpel", "needle"])
    rec = Recording({s.name: s for s in streams}, ev, start, duration)
    return rec, true


def test_alignment_with_jitter_and_clock_offsets_through_xdf(tmp_path):
    rng = np.random.default_rng(3)
    rec, true = _synthetic_recording(rng)
    path = write_recording(tmp_path / "sub-01_run-1_recording.xdf", rec)
    back = read_recording(path)
    a = align(back)
    T = 120
    assert a.frames.shape == (T, 50) and a.channels == CHANNELS
    col = 0
    for name in STREAM_ORDER:
        spec = STREAMS[name]
        sl = slice(col, col + spec.channel_count)
        col += spec.channel_count
        if spec.kinds[0] == "slow":
            continue
        ref = _reference(spec, *true[name], 100.0, T)
        got = a.frames[:, sl].astype(np.float64)
        np.testing.assert_array_equal(np.isnan(got), np.isnan(ref), err_msg=name)
        if "angle" in spec.kinds:  # compare angles on the circle
            d = np.deg2rad(got - ref)
            np.testing.assert_allclose(np.cos(d)[~np.isnan(d)], 1, atol=1e-6, err_msg=name)
        else:
            np.testing.assert_allclose(got, ref, rtol=1e-5, atol=1e-4, err_msg=name)
    # the Myo gap [2.0, 2.6) s is frames 40..51, a recorded dropout of the myo sensor only
    assert a.dropout[40:52, 0].all() and not a.dropout[:40, 0].any() and not a.dropout[52:, 0].any()
    assert not a.dropout[:, 1:].any()
    assert a.labels[20:50].tolist() == [1] * 30 and a.labels[19] == 0 and a.labels[50] == 0
    assert set(a.instrument[80:100]) == {"needle"}
    assert "dropout: myo=10.0%" in repr(a)


@settings(max_examples=10, deadline=None)
@given(seed=st.integers(0, 2**31), pops=st.lists(st.floats(0, 6.0), min_size=1, max_size=8))
def test_live_equals_replay(seed, pops):
    rng = np.random.default_rng(seed)
    rec, _ = _synthetic_recording(rng, offsets=False)
    batch = align(rec)
    live = FrameAligner(rec.start)
    # feed every stream in random chunks, popping at random times no later than what arrived
    cursors = {n: 0 for n in rec.streams}
    got = []
    for until in sorted(pops) + [6.0]:
        for n, s in rec.streams.items():
            hi = int(np.searchsorted(s.timestamps, rec.start + until, side="left"))
            if hi > cursors[n]:
                live.push(n, s.values[cursors[n]:hi], s.timestamps[cursors[n]:hi])
                cursors[n] = hi
        got.append(live.pop_ready(rec.start + until))
    frames = np.concatenate([g.frames for g in got])
    # exact but for the angles: the other rules (mean, rms, max, hold) are IEEE adds, products, a
    # division, a sqrt in sample order, the same on every CPU however the samples were chunked;
    # the circular mean's np.sin/np.cos/np.arctan2 run on arrays of other lengths than in the
    # batch, where numpy may take its SIMD or scalar loop (the last float64 bit differs), so
    # after the float32 cast the angles agree to one float32 ulp
    angle = np.array([k == "angle" for k in channel_kinds()])
    np.testing.assert_array_equal(frames[:, ~angle], batch.frames[:, ~angle])
    got_a, want_a = frames[:, angle], batch.frames[:, angle]
    np.testing.assert_array_equal(np.isnan(got_a), np.isnan(want_a))
    np.testing.assert_array_max_ulp(got_a[~np.isnan(want_a)], want_a[~np.isnan(want_a)], maxulp=1)
    np.testing.assert_array_equal(np.concatenate([g.dropout for g in got]), batch.dropout)
    assert sum(live.late.values()) == 0


def test_hold_fill_streams_like_batch():
    rng = np.random.default_rng(0)
    x = rng.normal(size=(50, 4))
    x[rng.random((50, 4)) < 0.4] = np.nan
    full, _ = hold_fill(x)
    a, last = hold_fill(x[:17])
    b, _ = hold_fill(x[17:], last)
    np.testing.assert_array_equal(np.vstack([a, b]), full)  # exact: hold_fill only copies values
    with pytest.raises(ValueError, match="hold_fill: 'frames' must have shape"):
        hold_fill(np.zeros(3))


def test_push_errors_name_the_stream():
    al = FrameAligner(0.0)
    with pytest.raises(KeyError, match="'stream' must be one of"):
        al.push("Nope", np.zeros((1, 1)), [0.0])
    with pytest.raises(ValueError, match=r"stream 'Myo-EMG' must have shape \(2, 8\)"):
        al.push("Myo-EMG", np.zeros((2, 7)), [0.0, 0.1])
    with pytest.raises(ValueError, match=r"'timestamps' of stream 'Myo-EMG' must be finite, "
                                         r"got nan at sample 1"):
        al.push("Myo-EMG", np.zeros((2, 8)), [0.0, np.nan])


def test_dropout_ignores_held_slow_channels_and_partial_is_flagged():
    specs = [STREAMS["Epoc-EEG"], STREAMS["Epoc-Affective"], STREAMS["Kinect-Face"],
             STREAMS["Kinect-Body"]]
    al = FrameAligner(0.0, specs)
    al.push("Epoc-EEG", np.ones((3, 14)), [0.01, 0.02, 0.03])         # frame 0 only
    al.push("Epoc-Affective", np.full((1, 5), 0.4), [0.0])            # held for 1.25 s
    al.push("Kinect-Body", np.zeros((4, 8)), [0.01, 0.06, 0.11, 0.16])  # every frame
    al.push("Kinect-Face", np.zeros((1, 3)), [0.01])                  # frame 0 only
    ch = al.pop_ready(0.2)
    assert al.sensors == ("epoc", "kinect")
    assert not np.isnan(ch.frames[:, 14:19]).any()                    # affective held
    assert ch.dropout[:, 0].tolist() == [False, True, True, True]     # EEG gone = epoc gone
    assert ch.dropout[:, 1].tolist() == [False] * 4
    assert ch.partial[:, 1].tolist() == [False, True, True, True]     # face lost, body on


def test_package_level_align_stays_the_function_after_its_module_is_imported():
    import importlib

    import earlyturn.data as data

    importlib.import_module("earlyturn.data.framing")
    assert callable(data.align) and data.align.__module__ == "earlyturn.data.framing"
    assert isinstance(data.FrameAligner, type)
