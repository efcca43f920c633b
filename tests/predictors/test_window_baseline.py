"""The sliding-window logistic detector (predictors.window_baseline): features against a
loop, the trigger rule against a state machine, causality by truncation, batch = one by one,
files, bad input."""

from __future__ import annotations

import json

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from earlyturn.data.recordings_npz import toy_recordings
from predictors.evaluation import event_metrics
from predictors.window_baseline import (STATISTICS, Triggers, WindowBaseline,
                                        WindowBaselineError, WindowBaselineFileError, fire,
                                        window_frames, window_statistics)


@pytest.fixture(scope="module")
def toy():
    return toy_recordings(subjects=4, per_subject=2, missing=0.01, seed=1)


@pytest.fixture(scope="module")
def split(toy):
    test = toy.subject == "sub-04"
    return toy.subset(np.flatnonzero(~test)), toy.subset(np.flatnonzero(test))


@pytest.fixture(scope="module")
def fitted(split):
    train, _ = split
    return WindowBaseline(train.frame_rate, class_weight="balanced").fit(
        train.X, train.frame_labels(), train.lengths, n_classes=train.n_classes)


# -- features -----------------------------------------------------------------------------------

def _loop_statistics(x, w):
    """Window statistics frame by frame, channel by channel (the reference)."""
    T, C = x.shape
    held = x.copy()
    for c in range(C):
        last = np.nan
        for t in range(T):
            if np.isnan(held[t, c]):
                held[t, c] = last
            last = held[t, c]
    out = np.full((T, 5, C), np.nan)
    for t in range(T):
        for c in range(C):
            v = held[max(0, t - w + 1): t + 1, c]
            v = v[~np.isnan(v)]
            if v.size:
                out[t, :, c] = [v.mean(), v.std(), v.min(), v.max(), v[-1] - v[0]]
    return out.reshape(T, 5 * C)


@given(st.integers(1, 30), st.integers(1, 3), st.integers(1, 8), st.floats(0, 0.5),
       st.integers(0, 2**31))
def test_window_statistics_equal_a_loop(T, C, w, p_missing, seed):
    rng = np.random.default_rng(seed)
    x = rng.normal(size=(T, C)) * 10 + 100
    x[rng.random((T, C)) < p_missing] = np.nan
    got = window_statistics(x, w, lengths=[T])
    assert np.allclose(got, _loop_statistics(x, w), atol=1e-9, equal_nan=True)


def test_window_statistics_by_hand_and_their_layout():
    x = np.array([[1.0, 10.0], [3.0, 10.0], [2.0, np.nan]])
    f = window_statistics(x, 2)
    assert f.shape == (3, 10) and len(STATISTICS) == 5
    assert f[1].tolist() == [2.0, 10.0, 1.0, 0.0, 1.0, 10.0, 3.0, 10.0, 2.0, 0.0]
    assert f[2].tolist() == [2.5, 10.0, 0.5, 0.0, 2.0, 10.0, 3.0, 10.0, -1.0, 0.0]
    lead = window_statistics(np.array([[np.nan], [4.0], [6.0]]), 3)
    assert np.isnan(lead[0]).all() and lead[2].tolist() == [5.0, 1.0, 4.0, 6.0, 2.0]


def test_window_statistics_pad_after_lengths_and_batch_equals_one_by_one(toy):
    f = window_statistics(toy.X, 10, toy.lengths)
    for r in range(toy.n_recordings):
        n = int(toy.lengths[r])
        assert np.isnan(f[r, n:]).all()
        # exact by construction: the batch runs _one_recording on each recording's own frames,
        # the same call on the same shape as the recording alone
        assert np.array_equal(f[r, :n], window_statistics(toy.frames(r), 10), equal_nan=True)


def test_window_frames():
    assert window_frames(20.0) == 10 and window_frames(25.0) == 12 and window_frames(30.0) == 15
    assert window_frames(2.0, 0.1) == 1
    with pytest.raises(WindowBaselineError, match="positive"):
        window_frames(0.0)


# -- the trigger rule -----------------------------------------------------------------------------

def _machine(p, thr, n):
    """The rule as a state machine, frame by frame."""
    out, run, armed = [], 0, True
    for v in p:
        if v > thr:
            run += 1
        else:
            run, armed = 0, True
        hit = armed and run >= n
        if hit:
            armed = False
        out.append(hit)
    return out


@given(st.lists(st.sampled_from([0.1, 0.5, 0.6, 0.9, float("nan")]), min_size=1, max_size=40),
       st.integers(1, 5))
def test_fire_equals_a_state_machine(p, n):
    assert fire(p, 0.5, n).tolist() == _machine(p, 0.5, n)


@given(st.lists(st.floats(0, 1), min_size=2, max_size=40), st.data())
def test_fire_is_causal(p, data):
    t = data.draw(st.integers(0, len(p) - 1))
    assert fire(p[: t + 1]).tolist() == fire(p).tolist()[: t + 1]


def test_fire_by_hand_batch_and_lengths():
    p = np.array([[0.9] * 8, [0.6, 0.6, 0.4, 0.6, 0.6, 0.6, 0.6, 0.6]])
    assert [np.flatnonzero(r).tolist() for r in fire(p)] == [[2], [5]]
    assert [np.flatnonzero(r).tolist() for r in fire(p, consecutive=1)] == [[0], [0, 3]]
    assert [np.flatnonzero(r).tolist() for r in fire(p, lengths=[8, 5])] == [[2], []]
    with pytest.raises(WindowBaselineError, match="consecutive"):
        fire(p, consecutive=0)
    with pytest.raises(WindowBaselineError, match="lengths"):
        fire(p, lengths=[8])


# -- the detector -------------------------------------------------------------------------------

def test_it_detects_the_events_of_a_held_out_subject(fitted, split):
    _, test = split
    trig = fitted.triggers(test.X, test.lengths)
    assert isinstance(trig, Triggers)
    m = event_metrics(trig, test.events, test.lengths, test.frame_rate).pooled
    assert m["recall"] >= 0.6 and m["precision"] >= 0.6
    assert m["label_accuracy"] >= 0.8
    assert (trig.label >= 1).all() and (trig.label < test.n_classes).all()
    assert ((trig.score > 0.5) & (trig.score <= 1)).all()
    assert np.all(np.diff(trig.recording) >= 0)


def test_the_fired_label_is_the_arg_max_event_class_and_the_score_p_not_background(fitted, split):
    _, test = split
    p = fitted.predict_proba(test.X, test.lengths)
    trig = fitted.triggers(test.X, test.lengths)
    at = p[trig.recording, trig.frame]
    assert np.array_equal(trig.label, 1 + np.argmax(at[:, 1:], axis=1))
    assert np.allclose(trig.score, 1 - at[:, 0])
    ev = fitted.event_probability(test.X, test.lengths)
    assert np.allclose(ev, 1 - p[..., 0], equal_nan=True)
    assert np.array_equal(fire(ev, 0.5, 3, test.lengths)[trig.recording, trig.frame],
                          np.ones(len(trig.frame), bool))


def test_probabilities_sum_to_one_and_pad_with_nan(fitted, split):
    _, test = split
    p = fitted.predict_proba(test.X, test.lengths)
    assert p.shape == test.X.shape[:2] + (test.n_classes,)
    v = test.valid
    assert np.allclose(p[v].sum(axis=-1), 1.0) and np.isnan(p[~v]).all()


@pytest.mark.parametrize("t", [0, 1, 7, 120, 500])
def test_it_is_causal_by_truncation(fitted, split, t):
    _, test = split
    full = fitted.predict_proba(test.X, test.lengths)
    cut = np.minimum(test.lengths, t + 1)
    part = fitted.predict_proba(test.X[:, : t + 1], cut)
    assert np.allclose(part, full[:, : t + 1], rtol=0, atol=1e-12, equal_nan=True)
    a, b = fitted.triggers(test.X, test.lengths), fitted.triggers(test.X[:, : t + 1], cut)
    early = a.frame <= t
    assert np.array_equal(b.recording, a.recording[early])
    assert np.array_equal(b.frame, a.frame[early]) and np.array_equal(b.label, a.label[early])


def test_a_batch_equals_its_recordings_one_by_one(fitted, split):
    _, test = split
    p = fitted.predict_proba(test.X, test.lengths)
    trig = fitted.triggers(test.X, test.lengths)
    for r in range(test.n_recordings):
        one = fitted.predict_proba(test.frames(r))
        assert np.allclose(one, p[r, : test.lengths[r]], rtol=0, atol=1e-12)
        alone = fitted.triggers(test.frames(r))
        assert np.array_equal(alone.frame, trig.frame[trig.recording == r])
        assert (alone.recording == 0).all()


def test_two_classes_and_a_class_absent_from_training(toy):
    binary = (toy.frame_labels() > 0).astype(int) - (toy.frame_labels() < 0)
    det = WindowBaseline(toy.frame_rate).fit(toy.X, binary, toy.lengths)
    assert det.n_classes_ == 2 and det.coef_.shape[0] == 1
    assert (det.triggers(toy.X, toy.lengths).label == 1).all()
    det = WindowBaseline(toy.frame_rate).fit(toy.X, binary, toy.lengths, n_classes=4)
    p = det.predict_proba(toy.X, toy.lengths)
    assert p.shape[-1] == 4 and (p[toy.valid][:, 2:] == 0).all()


def test_training_frames_are_drawn_seeded(toy):
    y = toy.frame_labels()
    a = WindowBaseline(toy.frame_rate, max_frames=500, seed=3).fit(toy.X, y, toy.lengths)
    b = WindowBaseline(toy.frame_rate, max_frames=500, seed=3).fit(toy.X, y, toy.lengths)
    c = WindowBaseline(toy.frame_rate, max_frames=500, seed=4).fit(toy.X, y, toy.lengths)
    assert a.n_frames_ == 500 and np.array_equal(a.coef_, b.coef_)   # exact: the same fit twice
    assert not np.array_equal(a.coef_, c.coef_)
    full = WindowBaseline(toy.frame_rate, max_frames=None).fit(toy.X, y, toy.lengths)
    assert full.n_frames_ == int(toy.lengths.sum())


def test_the_window_follows_the_frame_rate():
    assert WindowBaseline(25.0).window == 12 and WindowBaseline(20.0, window_s=1.0).window == 20


def test_save_and_load(fitted, split, tmp_path):
    _, test = split
    cfg = fitted.save(tmp_path / "model")
    assert cfg == tmp_path / "model" / "window_baseline.json"
    back = WindowBaseline.load(tmp_path / "model")
    assert back.get_params() == fitted.get_params()
    # exact by construction: the stored arrays come back unchanged, same code and shapes
    assert np.array_equal(back.predict_proba(test.X, test.lengths),
                          fitted.predict_proba(test.X, test.lengths), equal_nan=True)
    assert WindowBaseline.load(fitted.save(tmp_path / "m.npz")).n_classes_ == fitted.n_classes_
    assert sorted(p.name for p in tmp_path.iterdir()) == ["m.json", "m.npz", "model"]


def test_bad_files(fitted, tmp_path):
    with pytest.raises(WindowBaselineFileError, match="no such config"):
        WindowBaseline.load(tmp_path / "none.json")
    cfg = fitted.save(tmp_path / "a.json")
    text = json.loads(cfg.read_text())
    (tmp_path / "b.json").write_text(json.dumps({**text, "format": "other"}))
    with pytest.raises(WindowBaselineFileError, match="not a window-baseline config"):
        WindowBaseline.load(tmp_path / "b.json")
    (tmp_path / "c.json").write_text(json.dumps({**text, "version": 99}))
    with pytest.raises(WindowBaselineFileError, match="version 99"):
        WindowBaseline.load(tmp_path / "c.json")
    (tmp_path / "d.json").write_text(json.dumps({**text, "arrays": "../a.npz"}))
    with pytest.raises(WindowBaselineFileError, match="beside the config"):
        WindowBaseline.load(tmp_path / "d.json")
    (tmp_path / "e.json").write_text(json.dumps({**text, "arrays": "e.npz"}))
    np.savez(tmp_path / "e.npz", coef=np.zeros((1, 3)))
    with pytest.raises(WindowBaselineFileError, match="e.npz.*do not match the config"):
        WindowBaseline.load(tmp_path / "e.json")
    (tmp_path / "f.json").write_text("{")
    with pytest.raises(WindowBaselineFileError, match="not a readable JSON"):
        WindowBaseline.load(tmp_path / "f.json")
    with pytest.raises(WindowBaselineError, match="not fitted"):
        WindowBaseline(20.0).save(tmp_path / "g")


def test_bad_input(fitted, toy):
    with pytest.raises(WindowBaselineError, match="not fitted"):
        WindowBaseline(20.0).triggers(toy.X)
    with pytest.raises(WindowBaselineError, match="must have 4 channels"):
        fitted.triggers(toy.X[..., :3])
    with pytest.raises(WindowBaselineError, match="at least two classes"):
        WindowBaseline(20.0).fit(toy.X, np.zeros(toy.X.shape[:2], int), toy.lengths)
    with pytest.raises(WindowBaselineError, match="'y' argument .* shape"):
        WindowBaseline(20.0).fit(toy.X, np.zeros(5, int))
    with pytest.raises(WindowBaselineError, match="labels >= 0"):
        WindowBaseline(20.0).fit(toy.X, np.full(toy.X.shape[:2], -2), toy.lengths)
    with pytest.raises(WindowBaselineError, match="n_classes"):
        WindowBaseline(20.0).fit(toy.X, toy.frame_labels(), toy.lengths, n_classes=2)
    with pytest.raises(WindowBaselineError, match="'lengths' argument .* 1\\.\\."):
        fitted.triggers(toy.X, lengths=[0] * toy.n_recordings)
    X = np.array(toy.X)
    X[0, 0, 0] = np.inf
    with pytest.raises(WindowBaselineError, match="finite or NaN"):
        fitted.triggers(X, toy.lengths)
    with pytest.raises(WindowBaselineError, match="shape \\(T, C\\) or \\(R, T, C\\)"):
        fitted.triggers(np.zeros(5))
    for kw, match in [({"frame_rate": 0}, "frame_rate"), ({"threshold": 1.5}, "threshold"),
                      ({"consecutive": 0}, "consecutive"), ({"class_weight": "x"}, "class_weight"),
                      ({"max_frames": 1}, "max_frames"), ({"C": -1.0}, "'C'")]:
        args = {"frame_rate": 20.0, **kw}
        with pytest.raises(WindowBaselineError, match=match):
            WindowBaseline(**args)
