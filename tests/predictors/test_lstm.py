"""LSTMSource: training, inference, masses, streaming, persistence, pickling."""

from __future__ import annotations

import copy
import json
import math
import os
import pickle
import re

import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from evidence._frame import Frame
from evidence.exceptions import NotFittedError
from predictors.lstm import LSTMSource, ModelFileError, toy_segments

FRAME = Frame(["a", "b"])


def _src(**kw):
    base = dict(hidden_size=8, max_epochs=6, patience=3, val_fraction=0.25, seed=0, threads=1)
    base.update(kw)
    return LSTMSource("toy", FRAME, **base)


@pytest.fixture(scope="module")
def data():
    return toy_segments(n=32, length=10, channels=3, seed=0)


@pytest.fixture(scope="module")
def fitted(data):
    X, y, lengths, groups = data
    return _src().fit(X, y, lengths=lengths, groups=groups)


def _ref_forward(src, x):
    """The paper's eq. 5 written out with [x_t, h_{t-1}] concatenation (an independent oracle).

    x : (T, C) without missing frames -> probabilities (T, n).
    """
    w = src._weights
    W = np.concatenate([w["lstm.weight_ih_l0"], w["lstm.weight_hh_l0"]], axis=1).astype(float)
    b = w["lstm.bias_ih_l0"].astype(float) + w["lstm.bias_hh_l0"].astype(float)
    H = src.hidden_size
    W_i, W_f, W_g, W_o = (W[k * H:(k + 1) * H] for k in range(4))
    b_i, b_f, b_g, b_o = (b[k * H:(k + 1) * H] for k in range(4))
    sig = lambda z: 1.0 / (1.0 + np.exp(-z))  # noqa: E731
    h, c, out = np.zeros(H), np.zeros(H), []
    for x_t in x:
        xh = np.concatenate([x_t, h])
        f = sig(W_f @ xh + b_f)
        i = sig(W_i @ xh + b_i)
        g = np.tanh(W_g @ xh + b_g)
        o = sig(W_o @ xh + b_o)
        c = f * c + i * g
        h = o * np.tanh(c)
        z = (w["head.weight"].astype(float) @ h + w["head.bias"]) / src.temperature_
        e = np.exp(z - z.max())
        out.append(e / e.sum())
    return np.array(out)


# -- parameters ------------------------------------------------------------------

@pytest.mark.parametrize("param, value, exc", [
    ("hidden_size", 0, ValueError), ("hidden_size", 2.5, TypeError), ("hidden_size", True, TypeError),
    ("batch_size", -1, ValueError), ("max_epochs", 0, ValueError), ("patience", 0, ValueError),
    ("lr", 0.0, ValueError), ("lr", "fast", TypeError), ("val_fraction", 1.0, ValueError),
    ("seed", 1.5, TypeError), ("threads", 0, ValueError), ("device", "tpu", ValueError),
    ("device", 3, TypeError), ("reliability", 1.5, ValueError), ("reliability", "best", ValueError),
    ("channels", [], ValueError), ("channels", [0, 0], ValueError), ("channels", "01", ValueError),
    ("target", "first", ValueError),
])
def test_bad_parameter_is_named(param, value, exc):
    with pytest.raises(exc, match=rf"'{param}' parameter of LSTMSource .*Got {re.escape(repr(value))}"):
        LSTMSource("x", FRAME, **{param: value})


def test_frame_needs_two_hypotheses():
    with pytest.raises(ValueError, match="'frame' parameter of LSTMSource must be a Frame of at least 2"):
        LSTMSource("x", Frame(["only"]))


@pytest.mark.skipif(torch.cuda.is_available(), reason="CUDA is present here")
def test_cuda_asked_without_cuda_is_a_clear_error():
    with pytest.raises(ValueError, match="'device' parameter of LSTMSource is 'cuda', but CUDA is not available"):
        LSTMSource("x", FRAME, device="cuda")


def test_params_stored_verbatim_and_clone_is_unfitted(fitted):
    p = fitted.get_params()
    assert p["hidden_size"] == 8 and p["frame"] == FRAME and p["name"] == "toy"
    c = fitted.clone()
    assert c.get_params() == p and not c.is_fitted
    assert repr(c).startswith("LSTMSource(name='toy', hidden_size=8")


def test_not_fitted_errors_name_the_source():
    s = _src()
    for call in (lambda: s.evaluate(np.zeros((3, 3))), lambda: s.step(np.zeros(3)),
                 lambda: s.predict_proba(np.zeros((1, 3, 3))), lambda: s.save("unused.pt"),
                 lambda: s.reset()):
        with pytest.raises(NotFittedError, match="LSTMSource 'toy' is not fitted yet"):
            call()


# -- fitting -----------------------------------------------------------------------

def test_history_records_early_stopping(fitted, data):
    h = fitted.history_
    assert 1 <= h["best_epoch"] <= h["epochs"] <= 6
    assert len(h["train_loss"]) == len(h["val_loss"]) == len(h["val_accuracy"]) == h["epochs"]
    assert h["best_epoch"] - 1 == int(np.argmin(h["val_loss"]))
    if h["stopped_early"]:
        assert h["epochs"] - h["best_epoch"] == fitted.patience
    else:
        assert h["epochs"] == fitted.max_epochs
    # 24 training segments in batches of 128: one gradient step per epoch
    assert h["iterations"] == h["epochs"] * math.ceil(h["n_train"] / fitted.batch_size)


def test_validation_split_holds_out_whole_groups(fitted, data):
    X, y, lengths, groups = data
    val = fitted.history_["val_groups"]
    assert len(val) == 1  # round(0.25 * 4 groups)
    assert fitted.history_["n_val"] == int(np.isin(groups, val).sum())
    assert fitted.history_["n_train"] == int((~np.isin(groups, val)).sum())


@pytest.mark.parametrize("target", ["every_step", "last"])
def test_best_weights_kept_and_val_loss_matches_the_target(data, target):
    """The recorded best validation loss is the masked CE of the kept weights on the held-out groups."""
    X, y, lengths, groups = data
    s = _src(target=target, max_epochs=4, patience=10).fit(X, y, lengths=lengths, groups=groups)
    val = np.isin(groups, s.history_["val_groups"])
    P = s.predict_proba(X[val], lengths[val])
    yv, lv = y[val], lengths[val]
    if target == "every_step":
        nll = [-np.log(P[i, :lv[i], yv[i]]) for i in range(len(yv))]
        expected = np.concatenate(nll).mean()
    else:
        expected = np.mean([-np.log(P[i, lv[i] - 1, yv[i]]) for i in range(len(yv))])
    best = s.history_["val_loss"][s.history_["best_epoch"] - 1]
    assert best == pytest.approx(expected, rel=1e-5)


def test_training_learns_the_toy_problem():
    X, y, lengths, groups = toy_segments(n=64, length=10, channels=3, seed=3)
    s = _src(hidden_size=16, lr=1e-2, max_epochs=40, patience=40, batch_size=16)
    s.fit(X, y, lengths=lengths, groups=groups)
    P = s.predict_proba(X, lengths)
    last = P[np.arange(len(y)), lengths - 1]
    assert (last.argmax(1) == y).mean() > 0.9


def test_same_seed_same_weights_other_seed_other_weights(data):
    X, y, lengths, groups = data
    a = _src(seed=7).fit(X, y, lengths=lengths, groups=groups)
    b = _src(seed=7).fit(X, y, lengths=lengths, groups=groups)
    c = _src(seed=8).fit(X, y, lengths=lengths, groups=groups)
    # exact: two runs of the same code on the same data, shapes and machine
    for k in a._weights:
        np.testing.assert_array_equal(a._weights[k], b._weights[k])
    assert a.history_ == b.history_
    assert any(not np.array_equal(a._weights[k], c._weights[k]) for k in a._weights)


def test_fit_leaves_the_global_torch_rng_and_thread_count_alone(data, monkeypatch):
    X, y, lengths, groups = data
    before_rng = torch.get_rng_state()
    before_threads = torch.get_num_threads()
    seen = []
    real = torch.set_num_threads
    monkeypatch.setattr(torch, "set_num_threads", lambda n: (seen.append(n), real(n))[1])
    s = LSTMSource("toy", FRAME, hidden_size=4, max_epochs=2, threads=1)
    s.fit(X, y, lengths=lengths, groups=groups)
    s.predict_proba(X)
    assert torch.equal(torch.get_rng_state(), before_rng)
    assert torch.get_num_threads() == before_threads
    assert seen[:2] == [1, before_threads] and seen[2:] == [1, before_threads]


def test_lengths_inferred_from_nan_padding(data):
    X, y, lengths, groups = data
    a = _src().fit(X, y, lengths=lengths, groups=groups)
    b = _src().fit(X, y, groups=groups)
    # exact: the inferred lengths equal the given ones, so both fits see the same arrays
    for k in a._weights:
        np.testing.assert_array_equal(a._weights[k], b._weights[k])


def test_frames_beyond_lengths_are_padding_whatever_they_hold(data):
    X, y, lengths, groups = data
    junk = np.where(np.isnan(X), 123.0, X)
    a = _src().fit(X, y, lengths=lengths, groups=groups)
    b = _src().fit(junk, y, lengths=lengths, groups=groups)
    # exact: padding is overwritten (NaN, then 0) before any arithmetic, so both runs compute on
    # identical arrays of identical shape
    for k in a._weights:
        np.testing.assert_array_equal(a._weights[k], b._weights[k])
    np.testing.assert_array_equal(a.predict_proba(junk, lengths), a.predict_proba(X, lengths))


def test_no_validation_trains_max_epochs(data):
    X, y, lengths, _ = data
    s = _src(val_fraction=0.0, max_epochs=3).fit(X, y, lengths=lengths)
    assert s.history_["epochs"] == 3 and s.history_["val_loss"] == [] and s.history_["n_val"] == 0


@pytest.mark.parametrize("kwargs, match", [
    (dict(y=np.array([0, 2] * 16)), r"'y' argument of LSTMSource.fit must hold labels in 0..1"),
    (dict(y=np.zeros(5, int)), r"'y' argument of LSTMSource.fit must be integer labels of shape \(32,\)"),
    (dict(lengths=np.full(32, 11)), r"'lengths' argument of LSTMSource.fit must be ints in 1..10 of shape \(32,\)\. Got values in 11..11"),
    (dict(groups=np.zeros(3)), r"'groups' argument of LSTMSource.fit must have shape \(32,\)"),
])
def test_fit_input_errors(data, kwargs, match):
    X, y, lengths, groups = data
    args = dict(y=y, lengths=lengths, groups=groups)
    args.update(kwargs)
    with pytest.raises(ValueError, match=match):
        _src().fit(X, args.pop("y"), **args)


def test_fit_rejects_wrong_rank_and_partial_nan(data):
    X, y, lengths, groups = data
    with pytest.raises(ValueError, match=r"'X' argument of LSTMSource.fit must have shape \(N, L_max, C\)"):
        _src().fit(X[0], y)
    bad = X.copy()
    bad[0, 0, 1] = np.nan
    with pytest.raises(ValueError, match=r"some but not all channels non-finite \(first at index \(0, 0\)\)"):
        _src().fit(bad, y, lengths=lengths)


def test_calibrated_reliability_needs_a_validation_split(data):
    X, y, lengths, _ = data
    with pytest.raises(ValueError, match="reliability='accuracy' is calibrated on the validation split"):
        _src(reliability="accuracy", val_fraction=0.0).fit(X, y, lengths=lengths)


# -- inference -----------------------------------------------------------------------------

def test_predict_proba_shape_nan_padding_and_oracle(fitted, data):
    X, y, lengths, _ = data
    P = fitted.predict_proba(X, lengths)
    assert P.shape == (32, 10, 2)
    pad = np.arange(10)[None, :] >= lengths[:, None]
    assert np.isnan(P[pad]).all() and np.isfinite(P[~pad]).all()
    np.testing.assert_allclose(P[~pad].sum(-1), 1.0, atol=1e-12)
    for i in (0, 5, 17):
        np.testing.assert_allclose(P[i, :lengths[i]], _ref_forward(fitted, X[i, :lengths[i]]),
                                   rtol=0, atol=1e-12)


def test_output_is_causal(fitted, data):
    X, _, lengths, _ = data
    full = fitted.predict_proba(X, lengths)
    for t in (1, 3, 6):
        # not exact: the truncated batch has another shape, so BLAS may block/vectorise the
        # matmuls differently (last-bit differences seen on AMD EPYC); a leak from the future
        # would change the probabilities far above 1e-12
        np.testing.assert_allclose(fitted.predict_proba(X[:, :t], np.minimum(lengths, t)),
                                   full[:, :t], rtol=0, atol=1e-12)


@settings(max_examples=25, deadline=None)
@given(st.lists(st.booleans(), min_size=7, max_size=7), st.integers(0, 31))
def test_masked_frames_are_left_out(fitted, data, drop, i):
    X, _, _, _ = data
    x = X[i, :7]
    x = np.where(np.isnan(x), 0.0, x)
    drop = np.array(drop)
    m = fitted.evaluate(x, mask=drop)
    vals = m.values
    assert m.batch_shape == (7,)
    np.testing.assert_array_equal(vals[drop], np.tile([0, 0, 0, 1.0], (drop.sum(), 1)))
    if (~drop).any():
        kept = fitted.predict_proba(x[~drop][None])[0]
        np.testing.assert_allclose(vals[~drop][:, [1, 2]], kept, rtol=0, atol=1e-12)
        assert np.all(vals[~drop][:, 3] == 0)


def test_all_nan_frame_equals_masked_frame_and_partial_nan_is_an_error(fitted, data):
    X, _, _, _ = data
    x = np.nan_to_num(X[:3, :6])
    mask = np.zeros((3, 6), bool)
    mask[1, 2] = mask[0, 0] = True
    nan = x.copy()
    nan[mask] = np.nan
    # exact: NaN frames become the same mask and are zeroed, so both calls feed identical arrays
    np.testing.assert_array_equal(fitted.evaluate(nan).values, fitted.evaluate(x, mask=mask).values)
    nan[2, 4, 0] = np.nan
    with pytest.raises(ValueError, match=r"'x' argument of LSTMSource has a frame with some but not all"):
        fitted.evaluate(nan)


@pytest.mark.parametrize("lead", [(), (3,), (2, 3)])
def test_evaluate_batch_shapes_and_bayesian_mass(fitted, lead):
    rng = np.random.default_rng(0)
    x = rng.normal(size=lead + (5, 3))
    m = fitted.evaluate(x)
    assert m.batch_shape == lead + (5,)
    assert m.frame == FRAME
    P = fitted.predict_proba(x.reshape(-1, 5, 3)).reshape(lead + (5, 2))
    np.testing.assert_allclose(m.values[..., [1, 2]], P, atol=1e-15)
    np.testing.assert_array_equal(m.values[..., [0, 3]], 0.0)


def test_fixed_reliability_discounts_onto_omega(data):
    X, y, lengths, groups = data
    s = _src(reliability=0.7).fit(X, y, lengths=lengths, groups=groups)
    x = np.nan_to_num(X[:2, :5])
    m = s.evaluate(x)
    P = s.predict_proba(x)
    np.testing.assert_allclose(m.values[..., [1, 2]], 0.7 * P, atol=1e-15)
    np.testing.assert_allclose(m.values[..., 3], 0.3, atol=1e-15)
    s0 = _src(reliability=0.0).fit(X, y, lengths=lengths, groups=groups)
    np.testing.assert_array_equal(s0.evaluate(x).values[..., 3], 1.0)


def _val_predictions(s, data):
    X, y, lengths, groups = data
    val = np.isin(groups, s.history_["val_groups"])
    P = s.predict_proba(X[val], lengths[val])
    present = ~np.isnan(P[..., 0])
    labels = np.broadcast_to(y[val][:, None], present.shape)[present]
    return P[present], labels


def test_accuracy_reliability_is_chance_corrected_validation_accuracy(data):
    X, y, lengths, groups = data
    s = _src(reliability="accuracy").fit(X, y, lengths=lengths, groups=groups)
    P, labels = _val_predictions(s, data)
    acc = (P.argmax(1) == labels).mean()
    assert s.reliability_ == pytest.approx(np.clip(2 * acc - 1, 0, 1), abs=1e-12)
    assert s.temperature_ == 1.0


def test_elouedi_reliability_minimises_the_pignistic_distance(data):
    from scipy.optimize import minimize_scalar

    X, y, lengths, groups = data
    s = _src(reliability="elouedi").fit(X, y, lengths=lengths, groups=groups)
    P, labels = _val_predictions(s, data)
    E = np.eye(2)[labels]
    res = minimize_scalar(lambda r: ((r * P + (1 - r) / 2 - E) ** 2).sum(), bounds=(0, 1),
                          method="bounded", options={"xatol": 1e-10})
    assert 0 <= s.reliability_ <= 1
    assert s.reliability_ == pytest.approx(res.x, abs=1e-6)


def test_temperature_minimises_validation_nll_and_keeps_the_mass_bayesian(data):
    X, y, lengths, groups = data
    y = np.where(np.random.default_rng(9).random(len(y)) < 0.3, 1 - y, y)  # noisy labels: not separable
    data = (X, y, lengths, groups)
    plain = _src().fit(X, y, lengths=lengths, groups=groups)
    s = _src(reliability="temperature").fit(X, y, lengths=lengths, groups=groups)
    assert s.reliability_ == 1.0 and s.temperature_ > 0
    P0, labels = _val_predictions(plain, data)
    logits = np.log(P0)  # softmax is shift-invariant, so log-probabilities are logits

    def nll(t):
        z = logits / t
        z = z - z.max(1, keepdims=True)
        return -(z[np.arange(len(labels)), labels] - np.log(np.exp(z).sum(1))).mean()

    t = s.temperature_
    assert 0.05 < t < 20  # inside the search bounds, so a stationary point
    assert nll(t) <= min(nll(t * 1.01), nll(t / 1.01), nll(1.0)) + 1e-12
    m = s.evaluate(np.nan_to_num(X[:2, :4]))
    np.testing.assert_array_equal(m.values[..., 3], 0.0)


def test_channels_select_the_source_inputs(data):
    X, y, lengths, groups = data
    rng = np.random.default_rng(5)
    wide = np.concatenate([rng.normal(size=X.shape[:2] + (1,)), X], axis=-1)
    wide[np.isnan(X[..., 0]), 0] = np.nan
    a = _src(channels=[1, 2, 3]).fit(wide, y, lengths=lengths, groups=groups)
    b = _src().fit(X, y, lengths=lengths, groups=groups)
    # not exact by construction: the selected channels are a non-contiguous view, which reaches
    # torch with other strides than X and may take another GEMM path
    np.testing.assert_allclose(a.predict_proba(wide, lengths), b.predict_proba(X, lengths),
                               rtol=0, atol=1e-12)
    with pytest.raises(ValueError, match=r"'x' argument of LSTMSource 'toy' has 3 channels on its last "
                                         r"axis, but the source reads channels \[1, 2, 3\]"):
        a.evaluate(X[0])
    with pytest.raises(ValueError, match=r"'x' argument of LSTMSource 'toy' must have 3 channels"):
        b.evaluate(wide[0])


# -- streaming -----------------------------------------------------------------------------------

@pytest.mark.parametrize("lead", [(), (3,), (2, 3)])
def test_streaming_equals_batch(fitted, lead):
    rng = np.random.default_rng(1)
    T = 9
    x = rng.normal(size=lead + (T, 3))
    mask = rng.random(lead + (T,)) < 0.25
    batch = fitted.evaluate(x, mask=mask).values
    fitted.reset(lead)
    stream = np.stack([fitted.step(x[..., t, :], dropped=mask[..., t]).values for t in range(T)],
                      axis=len(lead))
    np.testing.assert_allclose(stream, batch, rtol=0, atol=1e-6)
    np.testing.assert_allclose(stream, batch, rtol=0, atol=1e-13)  # float64 both ways


def test_step_nan_frame_is_dropped_and_state_skips_it(fitted):
    x = np.random.default_rng(2).normal(size=(4, 3))
    fitted.reset()
    a = [fitted.step(x[0]), fitted.step(np.full(3, np.nan)), fitted.step(x[1])]
    fitted.reset()
    b = [fitted.step(x[0]), fitted.step(x[1])]
    np.testing.assert_array_equal(a[1].values, [0, 0, 0, 1.0])
    # exact: the NaN frame leaves (h, c) bit-identical, then both take the same step
    np.testing.assert_array_equal(a[2].values, b[1].values)


def test_step_without_reset_starts_a_stream_and_checks_lead(data):
    X, y, lengths, groups = data
    s = _src().fit(X, y, lengths=lengths, groups=groups)
    x = np.random.default_rng(3).normal(size=(2, 4, 3))
    m0 = s.step(x[:, 0])
    assert m0.batch_shape == (2,)
    np.testing.assert_allclose(m0.values, s.evaluate(x).values[:, 0], atol=1e-13)
    with pytest.raises(ValueError, match=r"lead shape \(3,\), but the stream was reset with lead \(2,\)"):
        s.step(np.zeros((3, 3)))


# -- persistence and pickling --------------------------------------------------------------------------

@pytest.mark.parametrize("where", ["dir", "model.pt"])
def test_save_load_round_trip(fitted, data, tmp_path, where):
    X, _, lengths, _ = data
    target = tmp_path / where if where != "dir" else tmp_path / "m"
    config = fitted.save(target)
    cfg = json.loads(config.read_text())
    assert cfg["params"]["frame"] == ["a", "b"] and cfg["fitted"]["n_features_in_"] == 3
    for p in {target, config} | ({target / "lstm.pt"} if where == "dir" else set()):
        back = LSTMSource.load(p)
        # exact: the same weights through the same code and shapes
        np.testing.assert_array_equal(back.predict_proba(X, lengths), fitted.predict_proba(X, lengths))
        assert back.get_params() == fitted.get_params()
        assert back.history_ == fitted.history_
        assert (back.reliability_, back.temperature_) == (fitted.reliability_, fitted.temperature_)
    assert not [f for f in os.listdir(config.parent) if f.endswith(".tmp")]


def test_load_rejects_a_corrupted_weights_file(fitted, tmp_path):
    fitted.save(tmp_path / "m.pt")
    raw = (tmp_path / "m.pt").read_bytes()
    (tmp_path / "m.pt").write_bytes(raw[: len(raw) // 2])
    with pytest.raises(ModelFileError, match=r"model file '.*m\.pt': cannot be read as a torch state_dict"):
        LSTMSource.load(tmp_path / "m.pt")
    (tmp_path / "m.pt").write_bytes(b"not a model at all")
    with pytest.raises(ModelFileError, match=r"m\.pt'.*corrupted"):
        LSTMSource.load(tmp_path / "m.pt")


def test_load_never_executes_code_from_the_file(fitted, tmp_path):
    marker = tmp_path / "pwned"

    class Evil:
        def __reduce__(self):
            return (open, (str(marker), "w"))

    fitted.save(tmp_path / "m.pt")
    torch.save({"head.bias": Evil()}, tmp_path / "m.pt")
    with pytest.raises(ModelFileError, match="cannot be read as a torch state_dict"):
        LSTMSource.load(tmp_path / "m.pt")
    assert not marker.exists()


def test_load_rejects_shapes_that_do_not_match_the_config(fitted, data, tmp_path):
    X, y, lengths, groups = data
    fitted.save(tmp_path / "m.pt")
    other = _src(hidden_size=5).fit(X, y, lengths=lengths, groups=groups)
    other.save(tmp_path / "o.pt")
    os.replace(tmp_path / "o.pt", tmp_path / "m.pt")
    with pytest.raises(ModelFileError, match=r"m\.pt': tensor 'lstm.weight_ih_l0' has shape \(20, 3\), "
                                             r"but the config .*hidden_size=8.* requires \(32, 3\)"):
        LSTMSource.load(tmp_path / "m.pt")
    state = {k: torch.from_numpy(v) for k, v in fitted._weights.items()}
    del state["head.bias"]
    torch.save(state, tmp_path / "m.pt")
    with pytest.raises(ModelFileError, match=r"expected tensors .*'head.bias'"):
        LSTMSource.load(tmp_path / "m.pt")


def test_load_rejects_bad_configs(fitted, tmp_path):
    with pytest.raises(ModelFileError, match=r"lstm.json': no such config file"):
        LSTMSource.load(tmp_path)
    cfg = fitted.save(tmp_path / "d")
    cfg.write_text("{ nope")
    with pytest.raises(ModelFileError, match=r"lstm.json': not a readable JSON config"):
        LSTMSource.load(tmp_path / "d")
    cfg.write_text(json.dumps({"format": "something.else"}))
    with pytest.raises(ModelFileError, match="not an LSTMSource config"):
        LSTMSource.load(cfg)


def test_pickle_and_deepcopy_round_trip_with_stream_state(fitted, data):
    X, _, lengths, _ = data
    x = np.random.default_rng(4).normal(size=(3, 3))
    fitted.evaluate(np.zeros((1, 2, 3)))  # builds the cached torch module
    fitted.reset()
    fitted.step(x[0])
    for back in (pickle.loads(pickle.dumps(fitted)), copy.deepcopy(fitted)):
        # exact: copies of the same weights and stream state, same code and shapes
        np.testing.assert_array_equal(back.predict_proba(X, lengths), fitted.predict_proba(X, lengths))
        np.testing.assert_array_equal(back.step(x[1]).values, copy.deepcopy(fitted).step(x[1]).values)
        assert back.history_ == fitted.history_


def test_joblib_round_trip(fitted, data, tmp_path):
    joblib = pytest.importorskip("joblib")
    X, _, lengths, _ = data
    joblib.dump(fitted, tmp_path / "s.joblib")
    back = joblib.load(tmp_path / "s.joblib")
    np.testing.assert_array_equal(back.predict_proba(X, lengths), fitted.predict_proba(X, lengths))   # exact: same weights, code, shapes



# -- edge cases --------------------------------------------------------------------------------------

@pytest.mark.parametrize("shape, batch", [((0, 5, 3), (0, 5)), ((2, 0, 3), (2, 0))])
def test_empty_batches(fitted, shape, batch):
    assert fitted.evaluate(np.zeros(shape)).batch_shape == batch


def test_step_dropped_must_match_the_lead(fitted):
    fitted.reset()
    with pytest.raises(ValueError, match=r"'dropped' argument of LSTMSource 'toy' must broadcast to the "
                                         r"lead shape \(\)\. Got shape \(2,\)"):
        fitted.step(np.zeros(3), dropped=np.array([True, False]))


def test_zero_length_segment_is_all_nan(fitted):
    P = fitted.predict_proba(np.zeros((2, 4, 3)), np.array([0, 4]))
    assert np.isnan(P[0]).all() and np.isfinite(P[1]).all()


@pytest.mark.slow
def test_benchmark_script_runs_quick(tmp_path):
    import subprocess
    import sys
    from pathlib import Path

    script = Path(__file__).resolve().parents[2] / "benchmarks" / "bench_lstm.py"
    out = subprocess.run([sys.executable, str(script), "--quick"], capture_output=True, text=True,
                         check=True, timeout=300)
    assert "streaming step, 3 sensors" in out.stdout


def test_frame_must_be_a_frame():
    with pytest.raises(TypeError, match=r"'frame' parameter of LSTMSource must be an evidence.Frame\. "
                                        r"Got \['a', 'b'\]"):
        LSTMSource("x", ["a", "b"])


# -- conformance ------------------------------------------------------------------------------------

def test_conformance_kit_passes():
    from evidence.testing import check_source

    src, kwargs = LSTMSource.conformance_example()
    result = check_source(src, **kwargs)
    assert result.ok
    for name in ("valid_mass", "streaming_equals_batch", "mask_gives_vacuous", "pickle_roundtrip",
                 "equal_seeds", "clone_unfitted"):
        assert name in result.passed, result


def test_inference_is_repeatable_and_lead_copies_agree(fitted):
    """The kit skips these for stochastic sources; the LSTM is stochastic in training only."""
    x = np.random.default_rng(6).normal(size=(5, 3))
    one = fitted.evaluate(x).values
    np.testing.assert_array_equal(fitted.evaluate(x).values, one)   # exact: the same call, same shapes
    for lead in ((2,), (2, 3)):
        many = fitted.evaluate(np.broadcast_to(x, lead + x.shape).copy()).values
        np.testing.assert_allclose(many, np.broadcast_to(one, lead + one.shape), rtol=0, atol=1e-15)


def test_registered_under_lstm_entry_point():
    import evidence

    src = evidence.load_source("lstm", name="myo", frame=FRAME, hidden_size=4)
    assert isinstance(src, LSTMSource) and src.hidden_size == 4


def test_seed_none_draws_fresh_weights(data):
    X, y, lengths, groups = data
    a = _src(seed=None, max_epochs=1).fit(X, y, lengths=lengths, groups=groups)
    b = _src(seed=None, max_epochs=1).fit(X, y, lengths=lengths, groups=groups)
    assert not np.array_equal(a._weights["head.weight"], b._weights["head.weight"])


def test_empty_segment_without_lengths_is_named(data):
    X, y, _, _ = data
    bad = X.copy()
    bad[3] = np.nan
    with pytest.raises(ValueError, match=r"segment\(s\) \[3\] with no finite frame"):
        _src().fit(bad, y)


def test_three_sensor_fusion_batch_equals_streaming_with_dropout():
    """The contracts the fusion engine relies on, end to end: per-sensor channels, masks, streaming."""
    from evidence.fusion import Fusion

    X, y, lengths, groups = toy_segments(n=24, length=8, channels=6, seed=2)
    sources = [LSTMSource(name, FRAME, hidden_size=8, max_epochs=4, seed=k, threads=1, channels=ch)
               .fit(X, y, lengths=lengths, groups=groups)
               for k, (name, ch) in enumerate((("myo", [0, 1]), ("epoc", [2, 3]), ("kinect", [4, 5])))]
    fusion = Fusion(FRAME, sources, rule="dempster")
    x = np.nan_to_num(X[:4])
    inputs = {s.name: x for s in sources}
    drop = np.random.default_rng(3).random((4, 8, 3)) < 0.3
    batch = fusion.run(inputs, dropout=drop, lengths=lengths[:4])
    stream = fusion.run_streaming(inputs, dropout=drop, lengths=lengths[:4])
    np.testing.assert_allclose(stream.fused.values, batch.fused.values, rtol=0, atol=1e-12)
    # a sensor dropped everywhere contributes nothing: the fusion of the other two
    all_drop = np.zeros((4, 8, 3), bool)
    all_drop[..., 2] = True
    two = Fusion(FRAME, sources[:2], rule="dempster").run(
        {s.name: x for s in sources[:2]}, lengths=lengths[:4])
    np.testing.assert_allclose(fusion.run(inputs, dropout=all_drop, lengths=lengths[:4]).fused.values,
                               two.fused.values, rtol=0, atol=1e-12)


def test_load_rejects_config_parameters_it_cannot_use(fitted, tmp_path):
    cfg = fitted.save(tmp_path / "d")
    good = json.loads(cfg.read_text())
    for change in ({"hidden_size": -3}, {"no_such_parameter": 1}):
        bad = copy.deepcopy(good)
        bad["params"].update(change)
        cfg.write_text(json.dumps(bad))
        with pytest.raises(ModelFileError, match=r"lstm.json': its parameters do not make an LSTMSource"):
            LSTMSource.load(cfg)


def test_load_overrides_device_and_threads(fitted, tmp_path):
    cfg = fitted.save(tmp_path / "d")
    back = LSTMSource.load(cfg, device="cpu", threads=2)
    assert back.threads == 2 and back.device == "cpu"


def test_temperature_then_discount_composes_the_two_calibrations(data):
    from scipy.optimize import minimize_scalar

    X, y, lengths, groups = data
    y = np.where(np.random.default_rng(9).random(len(y)) < 0.3, 1 - y, y)
    data = (X, y, lengths, groups)
    t_only = _src(reliability="temperature").fit(X, y, lengths=lengths, groups=groups)
    both = _src(reliability="temperature+elouedi").fit(X, y, lengths=lengths, groups=groups)
    assert both.temperature_ == t_only.temperature_
    P, labels = _val_predictions(both, data)  # tempered probabilities
    E = np.eye(2)[labels]
    res = minimize_scalar(lambda r: ((r * P + (1 - r) / 2 - E) ** 2).sum(), bounds=(0, 1),
                          method="bounded", options={"xatol": 1e-10})
    assert both.reliability_ == pytest.approx(res.x, abs=1e-6)
    acc = _src(reliability="temperature+accuracy").fit(X, y, lengths=lengths, groups=groups)
    Pa, la = _val_predictions(acc, data)
    assert acc.reliability_ == pytest.approx(np.clip(2 * (Pa.argmax(1) == la).mean() - 1, 0, 1))
    m = both.evaluate(np.nan_to_num(X[:1, :3]))
    np.testing.assert_allclose(m.values[..., 3], 1 - both.reliability_, atol=1e-15)


def test_fit_and_predict_accept_read_only_arrays():
    # Segments hands out read-only views; torch must not warn (warnings are errors here)
    from predictors.lstm import LSTMSource, toy_segments
    from evidence import Frame

    X, y, lengths, groups = toy_segments(16, 6, 2, seed=3)
    for a in (X, y, lengths):
        a.setflags(write=False)
    src = LSTMSource("m", Frame(["operating", "requesting"]), hidden_size=3, max_epochs=1,
                     patience=1, seed=0, threads=1)
    src.fit(X, y, lengths=lengths, groups=groups)
    p = src.predict_proba(X, lengths)
    assert p.shape == X.shape[:2] + (2,)


@pytest.mark.parametrize("target", ["every_step", "last_step"])
@pytest.mark.parametrize("batch", [1, 7, 64])
def test_a_batch_cut_in_time_gives_the_logits_of_one_padded_call(target, batch):
    """Training runs the steps after _split_step only for the longer sequences: the causal
    LSTM gives the very logits (and labels) of one padded call, in another row order."""
    import torch

    from predictors.lstm import _Net, _selected_logits, _split_step

    torch.manual_seed(batch)
    rng = np.random.default_rng(batch)
    n, L, F = 90, 50, 3
    counts = np.where(rng.random(n) < 0.7, 20, rng.integers(1, L + 1, n))
    net = _Net(F, 8, 3)
    xt, yt = torch.randn(n, L, F), torch.as_tensor(rng.integers(0, 3, n))
    ct = torch.as_tensor(counts)
    steps = torch.arange(L)[None, :]
    mask = steps < ct[:, None] if target == "every_step" else steps == ct[:, None] - 1
    idx = torch.as_tensor(rng.permutation(n)[:batch])
    logits, labels = _selected_logits(net, xt, yt, ct, mask, idx)
    lb = int(ct[idx].max())
    m = mask[idx, :lb]
    ref, ref_labels = net(xt[idx, :lb])[m], yt[idx][:, None].expand(-1, lb)[m]
    assert logits.shape == ref.shape
    # the rows come in another order and the two calls run torch's LSTM on other batch sizes and
    # lengths (float32, last-bit differences): sorting both on the float values could put two
    # close rows in different orders, so match each row to its nearest one instead (rows of
    # random inputs are far apart in all three logits) and check that this is a bijection
    got, want = logits.detach().numpy(), ref.detach().numpy()
    match = np.abs(got[:, None, :] - want[None, :, :]).max(axis=-1).argmin(axis=1)
    np.testing.assert_array_equal(np.sort(match), np.arange(len(want)))
    np.testing.assert_allclose(got, want[match], rtol=0, atol=1e-5)
    np.testing.assert_array_equal(labels.numpy(), ref_labels.numpy()[match])   # integer labels
    if batch == 64:
        assert _split_step(counts[idx.numpy()]) > 0     # the cut is taken on such a batch


def test_split_step_cuts_only_where_it_saves():
    from predictors.lstm import _split_step

    assert _split_step(np.full(128, 41)) == 0            # all equally long: nothing to save
    assert _split_step(np.array([41] * 120 + [81] * 8)) == 41
    assert _split_step(np.array([5])) == 0
