"""Featurized(pipeline, source): a source that featurises raw input for an inner source."""

from __future__ import annotations

import pickle

import numpy as np
import pytest

from evidence._frame import Frame
from evidence._mass import Mass
from evidence.exceptions import NotFittedError
from evidence.sources import ConstantSource, EvidenceSource, FusionState
from predictors.features import FeaturePipeline
from predictors.pipeline import Featurized

FRAME = Frame(["operating", "requesting"])
CHANNELS = ["myo.a", "myo.b", "kinect.c"]


class ToySource(EvidenceSource):
    """A learned, streaming, pointwise source: logistic of a class-mean projection."""

    learned = True
    streaming = True

    def __init__(self, name: str = "toy", frame: Frame = FRAME, scale: float = 1.0) -> None:
        self.name, self.frame, self.scale = name, frame, scale

    def fit(self, x, y, *, lengths=None, groups=None):
        x = np.asarray(x, dtype=float)
        ok = np.isfinite(x).all(axis=-1)
        if lengths is not None:
            ok &= np.arange(x.shape[1])[None] < np.asarray(lengths)[:, None]
        fy = np.broadcast_to(np.asarray(y)[:, None], ok.shape)
        mu1, mu0 = x[ok & (fy == 1)].mean(axis=0), x[ok & (fy == 0)].mean(axis=0)
        self.w_ = mu1 - mu0
        self.b_ = float((mu1 + mu0) @ self.w_ / 2)
        self.seen_ = {"shape": x.shape, "lengths": lengths, "groups": groups, "y": np.asarray(y)}
        return self

    def _mass(self, x, missing):
        if not hasattr(self, "w_"):
            raise NotFittedError("ToySource is not fitted")
        x = np.where(missing[..., None], 0.0, x)
        s = 1.0 / (1.0 + np.exp(-self.scale * (x @ self.w_ - self.b_)))
        v = np.zeros(x.shape[:-1] + (4,))
        v[..., 1], v[..., 2] = 1 - s, s
        v = np.where(missing[..., None], np.array([0.0, 0.0, 0.0, 1.0]), v)
        return Mass(self.frame, v)

    def evaluate(self, x, *, mask=None, state=None):
        x = np.asarray(x, dtype=float)
        missing = ~np.isfinite(x).all(axis=-1)
        if mask is not None:
            missing = missing | np.asarray(mask, dtype=bool)
        return self._mass(x, missing)

    def reset(self, lead=()):
        pass

    def step(self, x_t, *, dropped=False, state=None):
        x_t = np.asarray(x_t, dtype=float)
        missing = ~np.isfinite(x_t).all(axis=-1) | np.asarray(dropped, dtype=bool)
        return self._mass(x_t, np.broadcast_to(missing, x_t.shape[:-1]))


def make_data(N=30, T=12, seed=0):
    rng = np.random.default_rng(seed)
    y = np.arange(N) % 2
    X = rng.normal(size=(N, T, 3)).cumsum(axis=1) * 0.3
    X[:, :, 1] += 1.5 * y[:, None]
    L = rng.integers(T // 2, T + 1, size=N)
    X[np.arange(T)[None] >= L[:, None]] = np.nan
    return X, L, y


def fitted(feature_set="te_3", **kw):
    X, L, y = make_data()
    src = Featurized(FeaturePipeline(feature_set, **kw), ToySource())
    src.fit(X, y, lengths=L, channels=CHANNELS, groups=np.arange(30) // 5)
    return src, X, L, y


def test_fit_fits_pipeline_then_source_on_the_features():
    src, X, L, y = fitted()
    seen = src.source.seen_
    assert seen["shape"] == (30, 12, 3)
    assert np.array_equal(seen["lengths"], L) and np.array_equal(seen["groups"], np.arange(30) // 5)
    assert src.pipeline.selected[0].startswith("myo.b")
    F = src.pipeline.transform(X, L)
    ref = ToySource().fit(F, y, lengths=L)
    np.testing.assert_allclose(src.source.w_, ref.w_)


def test_evaluate_equals_inner_source_on_features():
    src, X, L, y = fitted()
    F = src.pipeline.transform(X, L)
    out = src.evaluate(X)
    assert out.batch_shape == (30, 12)
    np.testing.assert_allclose(out.values, src.source.evaluate(F).values)
    # padding frames are vacuous
    pad = np.arange(12)[None] >= L[:, None]
    assert np.all(out.values[pad] == np.array([0.0, 0.0, 0.0, 1.0]))
    assert np.all(out.values[~pad][..., 3] == 0.0)


def test_sample_selection_keeps_the_sample_out_of_source_training():
    src, X, L, y = fitted(selection="sample", sample_fraction=0.2)
    keep = src.pipeline.training_indices_
    assert src.source.seen_["shape"][0] == keep.size == 30 - src.pipeline.sample_indices_.size
    assert np.array_equal(src.source.seen_["y"], y[keep])
    assert np.array_equal(src.source.seen_["groups"], (np.arange(30) // 5)[keep])


@pytest.mark.parametrize("lead", [(), (4,), (2, 2)])
def test_streaming_equals_batch(lead):
    src, X, L, y = fitted()
    x = X[:4].reshape(lead + (12, 3)) if lead else X[0]  # padding included
    batch = src.evaluate(x)
    src.reset(lead)
    steps = np.stack([src.step(x[..., t, :]).values for t in range(12)], axis=-2)
    np.testing.assert_allclose(steps, batch.values, rtol=1e-9, atol=1e-12)


def test_mask_is_delegated_and_other_frames_unchanged():
    src, X, L, y = fitted()
    mask = np.zeros((30, 12), dtype=bool); mask[:, 2] = True
    out, ref = src.evaluate(X, mask=mask), src.evaluate(X)
    assert np.all(out.values[:, 2] == np.array([0.0, 0.0, 0.0, 1.0]))
    keep = ~mask
    # exact: the same shapes through the same code; only the masked frames' values differ
    np.testing.assert_array_equal(out.values[keep], ref.values[keep])
    src.reset((30,))
    for t in range(3):
        m = src.step(X[:, t], dropped=(t == 2))
    assert np.all(m.values == np.array([0.0, 0.0, 0.0, 1.0]))


def test_state_lengths_are_used():
    src, X, L, y = fitted()
    Xfull = np.nan_to_num(X, nan=0.0)  # no padding to infer from
    out = src.evaluate(Xfull, state=FusionState(lengths=L))
    np.testing.assert_allclose(out.values, src.evaluate(X).values)


def test_unbridged_gap_is_vacuous_not_nan():
    src, X, L, y = fitted(max_gap=0)
    Xg = X.copy(); Xg[0, 3, 1] = np.nan  # one missing sample, not bridged
    out = src.evaluate(Xg)
    assert np.all(out.values[0, 3] == np.array([0.0, 0.0, 0.0, 1.0]))
    assert np.isfinite(out.values).all()
    # a frame with every raw channel missing is vacuous even when bridged
    bridged, _, _, _ = fitted(max_gap=5)
    Xd = X.copy(); Xd[0, 3, :] = np.nan
    out = bridged.evaluate(Xd)
    assert np.all(out.values[0, 3] == np.array([0.0, 0.0, 0.0, 1.0]))
    assert np.all(out.values[0, 4][..., 3] == 0.0)


def test_centred_pipeline_does_not_stream():
    src = Featurized(FeaturePipeline("te_2", causal=False), ToySource())
    assert src.streaming is False and src.learned is True
    with pytest.raises(NotImplementedError, match="cannot stream: pipeline causal=False"):
        src.reset()


def test_clone_pickle_repr_and_errors():
    src, X, L, y = fitted()
    c = src.clone()
    assert c.pipeline.get_params() == src.pipeline.get_params()
    assert c.source.get_params() == src.source.get_params() and c.name == "toy"
    with pytest.raises(NotFittedError):
        c.evaluate(X)
    back = pickle.loads(pickle.dumps(src))
    np.testing.assert_array_equal(back.evaluate(X).values, src.evaluate(X).values)   # exact: a copy, same code and shapes
    assert repr(src).startswith("Featurized(FeaturePipeline('te_3') [fitted, m=3], ToySource(")
    assert Featurized(FeaturePipeline(), ToySource(), name="myo").name == "myo"
    with pytest.raises(TypeError, match="'pipeline' parameter of Featurized must be a "
                                        "FeaturePipeline"):
        Featurized(object(), ToySource())
    with pytest.raises(TypeError, match="'source' parameter of Featurized"):
        Featurized(FeaturePipeline(), object())


def test_unlearned_inner_source_only_fits_the_pipeline():
    X, L, y = make_data()
    inner = ConstantSource("k", FRAME, [0.0, 0.3, 0.5, 0.2])
    src = Featurized(FeaturePipeline("te_2"), inner).fit(X, y, lengths=L, channels=CHANNELS)
    out = src.evaluate(X)
    assert out.batch_shape == (30, 12)


def test_conformance_kit():
    testing = pytest.importorskip("evidence.testing._conformance")
    src, X, L, y = fitted()
    result = testing.check_source(src, X[:2, :6], raise_on_failure=False)
    assert not dict(result.failed), result


@pytest.mark.slow  # torch import and training: seconds, not milliseconds
def test_with_the_lstm_source():
    lstm = pytest.importorskip("predictors.lstm")
    X, L, y = make_data(N=24, T=8)
    inner = lstm.LSTMSource("myo", FRAME, hidden_size=4, max_epochs=2, patience=1,
                            val_fraction=0.25, seed=0, threads=1)
    src = Featurized(FeaturePipeline("te_3"), inner)
    src.fit(X, y, lengths=L, channels=CHANNELS, groups=np.arange(24) // 6)
    out = src.evaluate(X[:3])
    assert out.batch_shape == (3, 8)
    src.reset((3,))
    steps = np.stack([src.step(X[:3, t]).values for t in range(8)], axis=-2)
    np.testing.assert_allclose(steps, out.values, rtol=1e-7, atol=1e-9)
