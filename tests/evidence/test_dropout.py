"""Dropout masks and schedules: exact for given forms, right statistics and seeds for bursts."""

from __future__ import annotations

import pickle

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from evidence.dropout import DropoutSchedule, dropout_mask

NAMES = ["epoc", "kinect", "myo"]


@pytest.mark.parametrize("lead", [(), (3,), (2, 3)])
def test_permanent_and_intervals_are_exact(lead):
    s = DropoutSchedule.permanent("myo", 4) | DropoutSchedule.intervals(["epoc", "kinect"], [(1, 3), (6, 7)])
    m = s.mask(8, NAMES, lead)
    assert m.shape == lead + (8, 3) and m.dtype == bool
    np.testing.assert_array_equal(m[..., 2], np.broadcast_to([0, 0, 0, 0, 1, 1, 1, 1], lead + (8,)))
    np.testing.assert_array_equal(m[..., 0], np.broadcast_to([0, 1, 1, 0, 0, 0, 1, 0], lead + (8,)))
    np.testing.assert_array_equal(m[..., 0], m[..., 1])


def test_none_means_every_source():
    assert DropoutSchedule.permanent(None, 2).mask(4, NAMES)[2:].all()


def test_bursts_match_rate_and_mean_length():
    m = DropoutSchedule.bursts("kinect", 0.25, 8.0, seed=3).mask(200_000, NAMES)
    x = m[:, 1]
    assert not m[:, [0, 2]].any()
    assert abs(x.mean() - 0.25) < 0.02
    d = np.diff(np.r_[0, x.astype(int), 0])
    lengths = np.flatnonzero(d == -1) - np.flatnonzero(d == 1)
    assert abs(lengths.mean() - 8.0) < 0.5


def test_bursts_are_reproducible_and_independent_per_position():
    s = DropoutSchedule.bursts(None, 0.3, 3.0)
    a = s.mask(500, NAMES, (4,), seed=11)
    np.testing.assert_array_equal(a, s.mask(500, NAMES, (4,), seed=11))
    assert not np.array_equal(a, s.mask(500, NAMES, (4,), seed=12))
    assert not np.array_equal(a[0], a[1]) and not np.array_equal(a[..., 0], a[..., 1])
    own = DropoutSchedule.bursts(None, 0.3, 3.0, seed=5)
    np.testing.assert_array_equal(own.mask(100, NAMES, seed=1), own.mask(100, NAMES, seed=2))


@settings(max_examples=30, deadline=None)
@given(rate=st.sampled_from([0.0, 0.1, 0.5, 1.0]), mean=st.floats(1.0, 20.0), T=st.integers(0, 60),
       seed=st.integers(0, 2**31))
def test_bursts_shape_and_extremes(rate, mean, T, seed):
    if rate not in (0.0, 1.0) and rate / (mean * (1 - rate)) > 1:
        return
    m = DropoutSchedule.bursts("myo", rate, mean, seed=seed).mask(T, NAMES, (2,))
    assert m.shape == (2, T, 3)
    if rate == 0.0:
        assert not m.any()
    if rate == 1.0:
        assert m[..., 2].all()


def test_schedules_are_values():
    s = DropoutSchedule.permanent("myo", 3) | DropoutSchedule.bursts("epoc", 0.1, 2, seed=1)
    assert pickle.loads(pickle.dumps(s)) == s and hash(s) == hash(pickle.loads(pickle.dumps(s)))
    assert repr(s) == "DropoutSchedule(permanent(myo from 3) | bursts(epoc rate=0.1 mean_length=2 seed=1))"
    with pytest.raises(AttributeError):
        s.x = 1


@pytest.mark.parametrize("call, match", [
    (lambda: DropoutSchedule.permanent("myo", -1), "'start' parameter"),
    (lambda: DropoutSchedule.intervals("myo", [(3, 1)]), "start <= stop"),
    (lambda: DropoutSchedule.intervals("myo", [3]), "\\(start, stop\\) pairs"),
    (lambda: DropoutSchedule.bursts("myo", 1.5, 3), "'rate' parameter"),
    (lambda: DropoutSchedule.bursts("myo", 0.5, 0.5), "'mean_length' parameter"),
    (lambda: DropoutSchedule.bursts("myo", 0.9, 2), "mean length >= rate/\\(1-rate\\)"),
    (lambda: DropoutSchedule.permanent("eeg", 1).mask(4, NAMES), "'eeg', which is not among"),
])
def test_schedule_errors(call, match):
    with pytest.raises(ValueError, match=match):
        call()


def test_dropout_mask_forms():
    T = 4
    assert not dropout_mask(None, T, NAMES, (2,)).any()
    arr = np.zeros((T, 3), dtype=bool)
    arr[1, 2] = True
    m = dropout_mask(arr, T, NAMES, (2,))
    assert m.shape == (2, T, 3) and m[:, 1, 2].all() and m.sum() == 2
    m.flags.writeable = True  # a fresh array, safe to modify
    by_name = dropout_mask({"kinect": np.array([True, False, False, True])}, T, NAMES)
    np.testing.assert_array_equal(by_name[:, 1], [True, False, False, True])
    assert not by_name[:, [0, 2]].any()
    with pytest.raises(TypeError, match="bool array"):
        dropout_mask(np.zeros((T, 3)), T, NAMES)
    with pytest.raises(ValueError, match="shape \\(T, n_sources\\) = \\(4, 3\\)"):
        dropout_mask(np.zeros((T, 2), dtype=bool), T, NAMES)
    with pytest.raises(ValueError, match="'nope', which is not among"):
        dropout_mask({"nope": np.zeros(T, bool)}, T, NAMES)
    with pytest.raises(TypeError, match="entry for 'myo' must be a bool array"):
        dropout_mask({"myo": np.zeros(T)}, T, NAMES)
