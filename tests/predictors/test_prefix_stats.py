"""Prefix statistics and the sources that classify them (PrefixStatsSource, EKNNSource).

What is pinned down here: the statistics equal the direct numpy statistics of
every prefix; every output is causal (frame i from the input cut after frame i
equals frame i from the whole input); a masked frame is left out exactly as if
it had not been recorded; streaming equals the batch pass to 1e-12; save/load
gives identical output for all three classifiers; the exported trees equal
scikit-learn's predict_proba; the training samples are the τ prefixes, each
segment weighing the same; a learnable toy problem is learned; and the errors
name parameter, owner, expectation and what came.
"""

from __future__ import annotations

import json
import math
import re

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

import evidence as ev
from evidence.exceptions import NotFittedError
from evidence.testing import check_source
from predictors.eknn_source import EKNNSource
from predictors.evaluation import prefix_index
from predictors.prefix_stats import (PrefixSequenceSource, PrefixStatsError,
                                     PrefixStatsFileError, PrefixStatsSource,
                                     RunningPrefixStats, TreeEnsemble, feature_names,
                                     prefix_statistics, seen_counts)

FRAME = ev.Frame(["calm", "busy"])
FRAME3 = ev.Frame(["a", "b", "c"])
MODELS = ("logistic", "boosting", "eknn")
LEADS = [(), (3,)]


# ---------------------------------------------------------------------------
# data
# ---------------------------------------------------------------------------

def toy(n: int, length: int, seed: int, n_classes: int = 2):
    """Segments whose class shows in how the channels *move*, not in their level.

    Class q: channel 0 has noise scale 0.5 + q (a std feature), channel 1 drifts
    by 0.15·q per frame (a delta feature), channel 2 is noise; every channel
    gets a random offset per segment, so a mean alone does not tell.
    """
    rng = np.random.default_rng(seed)
    y = np.arange(n) % n_classes
    lengths = rng.integers(max(2, length // 2), length + 1, size=n)
    t = np.arange(length)[None, :]
    X = rng.normal(size=(n, length, 3)) + rng.normal(scale=2.0, size=(n, 1, 3))
    X[:, :, 0] *= (0.5 + y)[:, None]
    X[:, :, 1] += 0.15 * y[:, None] * t
    X[t >= lengths[:, None]] = np.nan
    return X, y, lengths


def make(model: str, frame: ev.Frame = FRAME, **kw):
    if model == "eknn" and not kw.pop("via_prefix", False):
        return EKNNSource("src", frame, k=kw.pop("k", 7), **kw)
    extra = {"max_iter": 25} if model == "boosting" else {}
    extra.update(kw)
    return PrefixStatsSource("src", frame, model=model, **extra)


@pytest.fixture(scope="module", autouse=True)
def one_thread():
    """One BLAS/OpenMP thread: the fits here are tiny, and threads only contend."""
    from threadpoolctl import threadpool_limits
    with threadpool_limits(limits=1):
        yield


@pytest.fixture(scope="module")
def fitted(one_thread):
    X, y, lengths = toy(80, 16, seed=0)
    return {m: make(m, reliability=0.8).fit(X, y, lengths=lengths) for m in MODELS}


def queries(lead: tuple[int, ...], T: int = 9, seed: int = 5) -> np.ndarray:
    """Inputs of shape (*lead, T, 3) with missing frames, leading ones included."""
    X, _, _ = toy(max(1, math.prod(lead)), T, seed=seed)
    rng = np.random.default_rng(seed)
    X = X.reshape(lead + (T, 3)).copy()
    X = np.nan_to_num(X, nan=0.25)                 # the toy's padding becomes data ...
    drop = rng.random(lead + (T,)) < 0.25           # ... and these frames go missing
    drop[..., 0] = True                              # nothing seen at frame 0
    X[drop] = np.nan
    return X


# ---------------------------------------------------------------------------
# the feature map
# ---------------------------------------------------------------------------

def direct_statistics(x: np.ndarray, left_out: np.ndarray) -> np.ndarray:
    """The statistics of every prefix by plain numpy on the kept frames, (T, 5C)."""
    T, C = x.shape
    out = np.full((T, 5 * C), np.nan)
    for i in range(T):
        keep = [j for j in range(i + 1) if not left_out[j] and np.isfinite(x[j]).all()]
        if not keep:
            continue
        p = x[keep]
        out[i] = np.concatenate([p.mean(0), p.std(0), p.min(0), p.max(0), p[-1] - p[0]])
    return out


@st.composite
def sequences(draw):
    lead = draw(st.sampled_from(LEADS))
    T = draw(st.integers(1, 10))
    C = draw(st.integers(1, 3))
    shape = lead + (T, C)
    n = math.prod(shape)
    vals = draw(st.lists(st.floats(-1e3, 1e3, allow_nan=False), min_size=n, max_size=n))
    x = np.array(vals, dtype=float).reshape(shape)
    missing = np.array(draw(st.lists(st.booleans(), min_size=n // C, max_size=n // C)),
                       dtype=bool).reshape(lead + (T,))
    x[missing] = np.nan
    mask = np.array(draw(st.lists(st.booleans(), min_size=n // C, max_size=n // C)),
                    dtype=bool).reshape(lead + (T,))
    lengths = np.array(draw(st.lists(st.integers(0, T), min_size=math.prod(lead),
                                     max_size=math.prod(lead))), dtype=np.int64).reshape(lead)
    return x, mask, lengths


@given(sequences())
def test_prefix_statistics_equal_the_direct_statistics_of_every_prefix(case):
    x, mask, lengths = case
    T = x.shape[-2]
    got = prefix_statistics(x)
    got_m = prefix_statistics(x, mask=mask)
    got_l = prefix_statistics(x, lengths)
    for idx in np.ndindex(*x.shape[:-2]):
        none = np.zeros(T, dtype=bool)
        np.testing.assert_allclose(got[idx], direct_statistics(x[idx], none), rtol=1e-9, atol=1e-7)
        np.testing.assert_allclose(got_m[idx], direct_statistics(x[idx], mask[idx]),
                                   rtol=1e-9, atol=1e-7)
        np.testing.assert_allclose(got_l[idx], direct_statistics(x[idx], np.arange(T) >= lengths[idx]),
                                   rtol=1e-9, atol=1e-7)
    counts = seen_counts(x, mask=mask)
    assert np.array_equal(np.isnan(got_m[..., 0]), counts == 0)


@given(sequences())
def test_prefix_statistics_are_causal_and_stream_bit_for_bit(case):
    x, mask, _ = case
    full = prefix_statistics(x, mask=mask)
    T = x.shape[-2]
    run = RunningPrefixStats(x.shape[:-2], x.shape[-1])
    # exact by construction: the running sums are cumsum (sequential along time, so a prefix of a
    # longer call is the call on the prefix) and the stream adds the same terms in the same order;
    # both end in the same _finish; everything is elementwise (no BLAS, no pairwise sums)
    for i in range(T):
        cut = prefix_statistics(x[..., :i + 1, :], mask=mask[..., :i + 1])
        assert np.array_equal(cut[..., i, :], full[..., i, :], equal_nan=True)
        seen = np.isfinite(x[..., i, :]).all(-1) & ~mask[..., i]
        assert np.array_equal(run.update(x[..., i, :], seen), full[..., i, :], equal_nan=True)


def test_prefix_statistics_examples_and_names():
    x = np.array([[1.0, 10.0], [3.0, 10.0], [np.nan, np.nan], [2.0, 13.0]])
    f = prefix_statistics(x)
    assert f.shape == (4, 10)
    assert np.isnan(prefix_statistics(x, mask=np.array([True, False, False, False]))[0]).all()
    np.testing.assert_allclose(f[3], [2.0, 11.0, math.sqrt(2 / 3), math.sqrt(2.0), 1.0, 10.0,
                                      3.0, 13.0, 1.0, 3.0])
    assert np.array_equal(f[2], f[1])          # exact: a missing frame adds 0.0 to every sum
    assert feature_names(["p", "q"], time_feature=True) == [
        "p:mean", "q:mean", "p:std", "q:std", "p:min", "q:min", "p:max", "q:max",
        "p:delta", "q:delta", "log_t"]
    assert seen_counts(x).tolist() == [1, 2, 2, 3]
    # a large offset does not cost precision: deviations from the first value
    big = np.array([[1e9], [1e9 + 1.0], [1e9 + 2.0]])
    assert prefix_statistics(big)[2, 1] == pytest.approx(math.sqrt(2 / 3), rel=1e-12)


def test_a_partly_missing_frame_is_an_error_unless_it_is_left_out():
    x = np.array([[1.0, 2.0], [np.nan, 1.0], [0.0, 0.0]])
    with pytest.raises(PrefixStatsError, match=r"'x' argument of .*prefix_statistics.* index \(1,\)"):
        prefix_statistics(x)
    f = prefix_statistics(x, mask=np.array([False, True, False]))
    assert f[1].tolist() == f[0].tolist()      # exact: a left-out frame adds 0.0 to every sum
    assert np.isfinite(prefix_statistics(x, np.int64(1))).all()


# ---------------------------------------------------------------------------
# the sources: causality, masking = leaving out, streaming = batch
# ---------------------------------------------------------------------------

@pytest.mark.parametrize("model", MODELS)
@pytest.mark.parametrize("lead", LEADS)
def test_sources_are_causal(fitted, model, lead):
    src = fitted[model]
    x = queries(lead)
    full = src.evaluate(x).values
    T = x.shape[-2]
    for i in range(T):
        cut = src.evaluate(x[..., :i + 1, :]).values
        np.testing.assert_allclose(cut[..., i, :], full[..., i, :], rtol=0, atol=1e-12)
    # NaN padding after the end (a longer L_max) changes nothing before it
    padded = np.concatenate([x, np.full(lead + (5, 3), np.nan)], axis=-2)
    np.testing.assert_allclose(src.evaluate(padded).values[..., :T, :], full, rtol=0, atol=1e-12)


@pytest.mark.parametrize("model", MODELS)
@pytest.mark.parametrize("lead", LEADS)
def test_a_masked_frame_is_left_out_as_if_never_recorded(fitted, model, lead):
    src = fitted[model]
    x = queries(lead, T=10, seed=7)
    rng = np.random.default_rng(3)
    mask = rng.random(lead + (10,)) < 0.4
    out = src.evaluate(x, mask=mask).values
    vac = np.eye(4)[3]
    assert np.array_equal(out[mask], np.broadcast_to(vac, out[mask].shape))
    for idx in np.ndindex(*lead):
        keep = ~mask[idx]
        alone = src.evaluate(x[idx][keep]).values
        np.testing.assert_allclose(out[idx][keep], alone, rtol=0, atol=1e-12)
    # what a mask hides does not matter, not even a partly missing frame
    y = x.copy()
    y[mask] = np.where(rng.random(y[mask].shape) < 0.5, np.nan, 1e6)
    np.testing.assert_allclose(src.evaluate(y, mask=mask).values, out, rtol=0, atol=1e-12)


@pytest.mark.parametrize("lead", LEADS)
@pytest.mark.parametrize("masked", [False, True])
def test_sources_evaluated_together_equal_each_alone(fitted, lead, masked):
    from predictors.prefix_stats import evaluate_together

    x = queries(lead, T=10, seed=11)
    mask = np.random.default_rng(4).random(lead + (10,)) < 0.3 if masked else None
    srcs = [fitted[m] for m in MODELS] + [fitted["logistic"]]
    together = evaluate_together(srcs, x, mask=mask)
    assert len(together) == len(srcs)
    # exact by construction: evaluate is _per_frame_many([src]), the same blocks of rows and the
    # same model call on the same shapes
    for src, m in zip(srcs, together, strict=True):
        np.testing.assert_array_equal(m.values, src.evaluate(x, mask=mask).values)


def test_evaluate_together_refuses_what_it_cannot_share(fitted):
    from predictors.prefix_stats import evaluate_together

    with pytest.raises(PrefixStatsError, match=r"'sources' argument of predictors.prefix_stats."
                                               r"evaluate_together must be a non-empty list of "
                                               r"PrefixSequenceSource; got \[\] instead"):
        evaluate_together([], queries((2,)))
    with pytest.raises(PrefixStatsError, match=r"got \['PrefixStatsSource', 'str'\] instead"):
        evaluate_together([fitted["logistic"], "boosting"], queries((2,)))
    with pytest.raises(NotFittedError):
        evaluate_together([fitted["logistic"], make("logistic")], queries((2,)))
    with pytest.raises(PrefixStatsError, match="channels"):
        evaluate_together([fitted["logistic"]], queries((2,))[..., :2])


@pytest.mark.parametrize("model", MODELS)
@pytest.mark.parametrize("lead", LEADS)
def test_streaming_equals_batch(fitted, model, lead):
    src = fitted[model]
    x = queries(lead, T=11, seed=9)
    mask = np.random.default_rng(4).random(lead + (11,)) < 0.3
    batch = src.evaluate(x, mask=mask).values
    src.reset(lead)
    for t in range(x.shape[-2]):
        m = src.step(x[..., t, :], dropped=mask[..., t])
        assert m.batch_shape == lead
        np.testing.assert_allclose(m.values, batch[..., t, :], rtol=0, atol=1e-12)
    # without a reset, a fresh copy (pickling drops the stream) starts at the first frame
    import pickle
    fresh = pickle.loads(pickle.dumps(src))
    np.testing.assert_allclose(fresh.step(x[..., 0, :], dropped=mask[..., 0]).values,
                               batch[..., 0, :], rtol=0, atol=1e-12)


@pytest.mark.parametrize("model", MODELS)
def test_lead_batch_equals_each_row_alone(fitted, model):
    src = fitted[model]
    x = queries((2, 3), T=7, seed=11)
    out = src.evaluate(x).values
    for idx in np.ndindex(2, 3):
        np.testing.assert_allclose(out[idx], src.evaluate(x[idx]).values, rtol=0, atol=1e-12)


@pytest.mark.parametrize("model", MODELS)
def test_masses_probabilities_and_vacuous_frames(fitted, model):
    src = fitted[model]
    x = queries((4,), T=8, seed=13)
    m = src.evaluate(x).values
    p = src.predict_proba(x)
    unseen = ~np.isfinite(x).all(-1)
    assert np.array_equal(np.isnan(p).any(-1), unseen)
    assert np.array_equal(m[unseen], np.broadcast_to(np.eye(4)[3], m[unseen].shape))
    seen = ~unseen
    np.testing.assert_allclose(p[seen].sum(-1), 1.0, atol=1e-12)
    np.testing.assert_allclose(m.sum(-1), 1.0, atol=1e-12)
    assert (m[..., 0] == 0).all()
    r = src.reliability
    if model == "eknn":
        # the k-NN's own masses (pignistic = p), discounted by r
        raw = (m[seen] - np.eye(4)[3] * (1 - r)) / r
        np.testing.assert_allclose(raw[:, 1:3] + raw[:, 3:] / 2, p[seen], atol=1e-12)
        assert (raw[:, 3] > 0).all()
    else:
        np.testing.assert_allclose(m[seen][:, 1:3], r * p[seen], atol=1e-12)
        np.testing.assert_allclose(m[seen][:, 3], 1 - r, atol=1e-12)
    # lengths: frames from L on are left out of predict_proba whatever they hold
    L = np.array([8, 3, 1, 5])
    pl = src.predict_proba(np.nan_to_num(x, nan=0.0), lengths=L)
    assert np.isnan(pl[np.arange(8)[None, :] >= L[:, None]]).all()


def test_reliability_discounts_the_same_classifier():
    X, y, lengths = toy(40, 10, seed=2)
    full = make("eknn", reliability=1.0).fit(X, y, lengths=lengths)
    half = make("eknn", reliability=0.5).fit(X, y, lengths=lengths)
    x = queries((), T=6)
    a, b = full.evaluate(x).values, half.evaluate(x).values
    np.testing.assert_allclose(b, 0.5 * a + 0.5 * np.eye(4)[3], atol=1e-12)
    z = make("logistic", reliability=0.0).fit(X, y, lengths=lengths).evaluate(x).values
    assert np.array_equal(z, np.broadcast_to(np.eye(4)[3], z.shape))


# ---------------------------------------------------------------------------
# training samples
# ---------------------------------------------------------------------------

class Recording(PrefixStatsSource):
    """Keeps what the classifier was fitted on."""

    def _fit_model(self, Z, y, w, mult, segments=None):
        self.seen_fit = (Z, y, w, mult)
        self.seen_segments = segments
        return super()._fit_model(Z, y, w, mult, segments)


class OldStyle(PrefixStatsSource):
    """A subclass written against the four-argument _fit_model."""

    def _fit_model(self, Z, y, w, mult):
        self.called = True
        return super()._fit_model(Z, y, w, mult)


def test_a_four_argument_fit_model_override_is_still_called():
    X, y, lengths = toy(12, 12, seed=3)
    src = OldStyle("old", FRAME).fit(X, y, lengths=lengths)
    assert src.called and src.evaluate(X[:2]).batch_shape == (2, 12)


def test_training_samples_are_the_tau_prefixes_each_segment_weighing_the_same():
    X, y, lengths = toy(12, 12, seed=3)
    X[0, :2] = np.nan                       # segment 0 sees nothing at its first τ
    lengths[1] = 3                          # segment 1: many τ share a frame
    taus = (0.1, 0.25, 0.5, 1.0)
    src = Recording("rec", FRAME, sample_taus=taus).fit(X, y, lengths=lengths)
    Z, ys, w, mult = src.seen_fit
    idx = prefix_index(lengths, taus)
    stats = prefix_statistics(X, lengths)
    counts = seen_counts(X, lengths)
    rows, labels, weight = [], [], []
    for i in range(12):
        pos = [j for j in idx[i] if counts[i, j] > 0]
        u, c = np.unique(pos, return_counts=True)
        for j, k in zip(u, c):
            rows.append(np.r_[stats[i, j], math.log(counts[i, j])])
            labels.append(y[i])
            weight.append(k / len(pos))
    rows, weight = np.array(rows), np.array(weight)
    assert src.n_samples_ == len(rows) == len(Z)
    np.testing.assert_allclose(Z * src.feature_scale_ + src.feature_mean_, rows, atol=1e-9)
    np.testing.assert_allclose(src.feature_mean_, rows.mean(0), atol=1e-12)
    np.testing.assert_allclose(w, weight * len(w) / weight.sum(), atol=1e-12)
    assert np.array_equal(ys, labels)
    # every segment's weights sum to the same total
    seg = np.repeat(np.arange(12), [len(np.unique([j for j in idx[i] if counts[i, j] > 0]))
                                    for i in range(12)])
    np.testing.assert_allclose(np.bincount(seg, weights=w), w.sum() / 12, atol=1e-12)
    assert mult.sum() == sum(int((counts[i, idx[i]] > 0).sum()) for i in range(12))
    np.testing.assert_array_equal(src.seen_segments, seg)     # each sample's segment


def test_boosting_stops_early_on_held_out_segments_only():
    """The early stopping validates on whole held-out segments (never on prefixes of a
    segment it trains on), seeded; with too few segments it does not stop early."""
    from predictors.prefix_stats import MIN_SEGMENTS_TO_HOLD_OUT, _held_out_segments

    X, y, lengths = toy(60, 12, seed=8)
    src = Recording("b", FRAME, model="boosting", max_iter=300, learning_rate=0.3).fit(
        X, y, lengths=lengths)
    segs = src.seen_segments
    held = _held_out_segments(src.seen_fit[1], segs, 0.1, 0)
    assert held is not None and held.any() and (~held).any()
    for g in np.unique(segs):                    # a segment is wholly on one side
        assert len(np.unique(held[segs == g])) == 1
    assert len(np.unique(segs[held])) == 6       # a tenth of the 60 segments
    assert src._model.trees.n_iter < 300         # it stopped, on an easy toy problem
    again = Recording("b", FRAME, model="boosting", max_iter=300, learning_rate=0.3).fit(
        X, y, lengths=lengths)
    np.testing.assert_array_equal(again._model.trees.value, src._model.trees.value)
    plain = Recording("b", FRAME, model="boosting", max_iter=300, learning_rate=0.3,
                      validation_fraction=None).fit(X, y, lengths=lengths)
    assert plain._model.trees.n_iter == 300      # under 10,000 samples: scikit-learn's 'auto'
    few = toy(MIN_SEGMENTS_TO_HOLD_OUT - 1, 12, seed=8)
    small = make("boosting", max_iter=40).fit(few[0], few[1], lengths=few[2])
    assert small._model.trees.n_iter == 40       # too few segments to hold any out
    assert _held_out_segments(np.array([0, 0, 1]), np.array([0, 1, 2]), None, 0) is None


@pytest.mark.parametrize("bad", [0.0, 0.6, -0.1, "0.1", True])
def test_validation_fraction_is_checked(bad):
    with pytest.raises((ValueError, TypeError), match=r"'validation_fraction' parameter of "
                                                      r".* must be None or a fraction in "
                                                      r"\(0, 0\.5\]"):
        make("boosting", validation_fraction=bad)


def test_a_zero_sample_weight_is_leaving_the_segment_out():
    X, y, lengths = toy(30, 10, seed=4)
    sw = np.ones(30)
    sw[[2, 7, 8]] = 0.0
    keep = sw > 0
    a = make("logistic").fit(X, y, lengths=lengths, sample_weight=sw)
    b = make("logistic").fit(X[keep], y[keep], lengths=lengths[keep])
    x = queries((2,), T=6)
    np.testing.assert_allclose(a.evaluate(x).values, b.evaluate(x).values, atol=1e-9)


def test_the_time_feature_is_frames_seen_not_the_segment_length():
    X, y, lengths = toy(30, 10, seed=5)
    with_t = make("logistic").fit(X, y, lengths=lengths)
    without = make("logistic", time_feature=False).fit(X, y, lengths=lengths)
    assert len(with_t.feature_mean_) == 16 and len(without.feature_mean_) == 15
    # a missing frame does not advance t: the source at the next frame equals the one
    # on the input with that frame removed (checked above); here the count itself
    x = np.array([[1.0, 2.0, 3.0], [np.nan] * 3, [2.0, 2.0, 2.0]])
    assert seen_counts(x).tolist() == [1, 1, 2]


# ---------------------------------------------------------------------------
# learning
# ---------------------------------------------------------------------------

@pytest.mark.parametrize("model", MODELS)
def test_a_learnable_toy_problem_is_learned(fitted, model):
    X, y, lengths = toy(60, 16, seed=21)
    src = fitted[model]
    p = src.predict_proba(X, lengths)
    at = prefix_index(lengths, (0.5, 1.0))
    rows = np.arange(60)[:, None]
    acc = (p[rows, at].argmax(-1) == y[:, None]).mean(0)
    assert acc[1] >= 0.85, acc       # chance is 0.5
    assert acc[0] >= 0.7, acc


@pytest.mark.parametrize("model", ["logistic", "boosting"])
def test_three_classes_and_a_class_never_seen_in_training(model):
    X, y, lengths = toy(60, 14, seed=6, n_classes=3)
    src = make(model, FRAME3, max_iter=10 if model == "boosting" else 200).fit(X, y, lengths=lengths)
    Xt, yt, lt = toy(45, 14, seed=7, n_classes=3)
    p = src.predict_proba(Xt, lt)[np.arange(45), lt - 1]
    assert (p.argmax(-1) == yt).mean() > 0.6
    two = make(model, FRAME3, max_iter=5 if model == "boosting" else 200).fit(
        X[y < 2], y[y < 2], lengths=lengths[y < 2])
    assert two.classes_.tolist() == [0, 1]
    p2 = two.predict_proba(Xt, lt)
    assert np.all(p2[np.isfinite(p2[..., 0])][:, 2] == 0)


# ---------------------------------------------------------------------------
# the exported models equal scikit-learn
# ---------------------------------------------------------------------------

@pytest.mark.parametrize("n_classes", [2, 3])
def test_exported_trees_equal_sklearn_predict_proba(n_classes):
    from sklearn.ensemble import HistGradientBoostingClassifier
    rng = np.random.default_rng(n_classes)
    Z = rng.normal(size=(400, 5))
    y = (np.digitize(Z[:, 0] + 0.5 * Z[:, 1] * Z[:, 2], [-0.4, 0.4]) if n_classes == 3
         else (Z[:, 0] * Z[:, 1] > 0)).astype(int)
    Z[rng.random(Z.shape) < 0.1] = np.nan          # NaN: missing_go_to_left is exercised
    clf = HistGradientBoostingClassifier(max_iter=30, random_state=0).fit(Z, y)
    trees = TreeEnsemble.from_sklearn(clf)
    Q = rng.normal(scale=1.5, size=(300, 5))
    Q[rng.random(Q.shape) < 0.1] = np.nan
    np.testing.assert_allclose(trees.predict_proba(Q), clf.predict_proba(Q), rtol=0, atol=1e-12)
    np.testing.assert_allclose(trees.raw(Q), clf._raw_predict(Q), rtol=0, atol=1e-12)
    assert trees.n_iter == clf.n_iter_ and trees.n_trees_per_iteration == (1 if n_classes == 2
                                                                             else 3)
    # the compiled descent and the numpy one add the same values in the same order
    np.testing.assert_array_equal(trees.raw(Q), trees.raw_numpy(Q))
    np.testing.assert_array_equal(trees.raw(Q[:0]), trees.raw_numpy(Q[:0]))
    np.testing.assert_array_equal(trees.raw(np.asfortranarray(Q)), trees.raw_numpy(Q))


def test_tree_raw_refuses_a_sample_array_that_is_not_2d():
    from sklearn.ensemble import HistGradientBoostingClassifier
    X = np.random.default_rng(0).normal(size=(60, 3))
    trees = TreeEnsemble.from_sklearn(HistGradientBoostingClassifier(max_iter=3).fit(
        X, (X[:, 0] > 0).astype(int)))
    with pytest.raises(ValueError, match=r"'Z' parameter of TreeEnsemble.raw must be an array of "
                                         r"shape \(M, F\)\. Got \(3,\)"):
        trees.raw(X[0])
    with pytest.raises(ValueError, match=r"must be at least \d features \(columns\), as the "
                                         r"trees split on\. Got \(60, 0\)"):
        trees.raw(X[:, :0])


@pytest.mark.parametrize("n_classes", [2, 3])
def test_logistic_coefficients_equal_sklearn_predict_proba(n_classes):
    from sklearn.linear_model import LogisticRegression

    from predictors.prefix_stats import _Logistic
    rng = np.random.default_rng(n_classes)
    Z = rng.normal(size=(300, 4))
    y = np.digitize(Z[:, 0], [-0.4, 0.4] if n_classes == 3 else [0.0])
    clf = LogisticRegression(C=0.5).fit(Z, y)
    mine = _Logistic(clf.coef_, clf.intercept_, clf.classes_)
    Q = rng.normal(size=(50, 4))
    np.testing.assert_allclose(mine.proba(Q, n_classes), clf.predict_proba(Q), rtol=0, atol=1e-12)


def test_from_sklearn_refuses_what_it_cannot_export():
    with pytest.raises(TypeError, match=r"'clf' parameter of TreeEnsemble.from_sklearn must be "
                                        r"a fitted sklearn HistGradientBoostingClassifier\. Got 'dict'"):
        TreeEnsemble.from_sklearn({})


# ---------------------------------------------------------------------------
# files
# ---------------------------------------------------------------------------

@pytest.mark.parametrize("model", MODELS)
def test_save_load_gives_identical_output(fitted, model, tmp_path):
    src = fitted[model]
    config = src.save(tmp_path / "m")
    assert config.name == "prefix_stats.json" and (tmp_path / "m" / "prefix_stats.npz").exists()
    assert sorted(p.name for p in (tmp_path / "m").iterdir()) == ["prefix_stats.json",
                                                                  "prefix_stats.npz"]
    x = queries((3,), T=9)
    want_m, want_p = src.evaluate(x).values, src.predict_proba(x)
    for path in (tmp_path / "m", config, config.with_suffix(".npz")):
        # exact by construction: the stored arrays come back unchanged, same code and shapes
        back = type(src).load(path)
        assert type(back) is type(src) and back.get_params() == src.get_params()
        assert np.array_equal(back.evaluate(x).values, want_m)
        assert np.array_equal(back.predict_proba(x), want_p, equal_nan=True)
    generic = PrefixSequenceSource.load(config)
    assert type(generic) is type(src)
    with np.load(config.with_suffix(".npz"), allow_pickle=False) as npz:
        assert all(npz[k].dtype != object for k in npz.files)
    # a file name instead of a directory
    other = src.save(tmp_path / "single.json")
    assert other == tmp_path / "single.json" and (tmp_path / "single.npz").exists()
    assert np.array_equal(type(src).load(tmp_path / "single.npz").evaluate(x).values, want_m)


def test_a_loaded_source_predicts_without_sklearn(fitted, tmp_path, monkeypatch):
    import builtins
    import sys
    paths = {m: fitted[m].save(tmp_path / m) for m in ("logistic", "boosting")}
    real_import = builtins.__import__

    def no_sklearn(name, *args, **kwargs):
        if name == "sklearn" or name.startswith("sklearn."):
            raise ImportError("sklearn is blocked in this test")
        return real_import(name, *args, **kwargs)

    for name in [k for k in sys.modules if k == "sklearn" or k.startswith("sklearn.")]:
        monkeypatch.delitem(sys.modules, name)
    monkeypatch.setattr(builtins, "__import__", no_sklearn)
    x = queries((2,), T=5)
    for m, path in paths.items():
        back = PrefixStatsSource.load(path)
        # exact: the fitted source predicts with the same own code (no sklearn) on the same arrays
        assert np.array_equal(back.evaluate(x).values, fitted[m].evaluate(x).values)


def test_load_refuses_broken_files(fitted, tmp_path):
    config = fitted["boosting"].save(tmp_path / "b")
    text = config.read_text()
    with pytest.raises(PrefixStatsFileError, match="no such config file"):
        PrefixStatsSource.load(tmp_path / "nowhere")
    config.write_text("{not json")
    with pytest.raises(PrefixStatsFileError, match="not a readable JSON config"):
        PrefixStatsSource.load(config)
    d = json.loads(text)
    for change, message in ((("format", "x"), "not a prefix-statistics source config"),
                            (("version", 99), "format version 99"),
                            (("source", "os.system"), "unknown source class 'os.system'"),
                            (("arrays", "../elsewhere.npz"), "beside the config")):
        config.write_text(json.dumps({**d, change[0]: change[1]}))
        with pytest.raises(PrefixStatsFileError, match=re.escape(message)):
            PrefixStatsSource.load(config)
    config.write_text(text)
    with pytest.raises(PrefixStatsFileError, match="holds a PrefixStatsSource, which EKNNSource.load does not make"):
        EKNNSource.load(config)
    npz = config.with_suffix(".npz")
    with np.load(npz) as f:
        arrays = {k: f[k] for k in f.files}
    bad = dict(arrays)
    bad["model.trees.left"] = bad["model.trees.left"] + 10**6
    np.savez(npz, **bad)
    with pytest.raises(PrefixStatsFileError, match="trees.left points outside"):
        PrefixStatsSource.load(config)
    bad = {k: v for k, v in arrays.items() if k != "feature_scale"}
    np.savez(npz, **bad)
    with pytest.raises(PrefixStatsFileError, match="'feature_scale' is missing"):
        PrefixStatsSource.load(config)
    np.savez(npz, **{**arrays, "feature_mean": arrays["feature_mean"][:-1]})
    with pytest.raises(PrefixStatsFileError, match=r"'feature_mean' has shape \(15,\); expected \(16,\)"):
        PrefixStatsSource.load(config)
    np.savez(npz, **{**arrays, "classes": np.array([b"x"], dtype=object)})
    with pytest.raises(PrefixStatsFileError, match="not a readable .npz without pickled objects"):
        PrefixStatsSource.load(config)
    npz.write_bytes(b"garbage")
    with pytest.raises(PrefixStatsFileError, match=r"prefix_stats.npz': not a readable .npz"):
        PrefixStatsSource.load(config)
    npz.unlink()
    with pytest.raises(PrefixStatsFileError, match="no such arrays file"):
        PrefixStatsSource.load(config)


# ---------------------------------------------------------------------------
# conformance
# ---------------------------------------------------------------------------

@pytest.mark.parametrize("model", MODELS)
def test_check_source_passes_for_every_classifier(model):
    src, kwargs = PrefixStatsSource.conformance_example()
    params = {**src.get_params(), "model": model, "max_iter": 20}
    other = PrefixStatsSource(**params).fit(**kwargs["fit_data"])
    result = check_source(other, **kwargs)
    assert result.ok and {"streaming_equals_batch", "mask_gives_vacuous", "equal_seeds",
                          "pickle_roundtrip", "clone_unfitted"} <= set(result.passed)


def test_check_source_passes_for_the_eknn_source():
    src, kwargs = EKNNSource.conformance_example()
    assert check_source(src, **kwargs).ok


def test_equal_seeds_give_equal_boosting_and_a_pickled_stream_starts_fresh(fitted):
    import pickle
    X, y, lengths = toy(40, 10, seed=8)
    a = make("boosting", seed=3).fit(X, y, lengths=lengths)
    b = make("boosting", seed=3).fit(X, y, lengths=lengths)
    x = queries((2,), T=6)
    assert np.array_equal(a.evaluate(x).values, b.evaluate(x).values)   # exact: the same fit twice
    src = fitted["logistic"]
    src.reset((2,))
    src.step(x[:, 1])
    copy = pickle.loads(pickle.dumps(src))
    np.testing.assert_allclose(copy.step(x[:, 1]).values, src.evaluate(x[:, 1:2]).values[:, 0],
                               atol=1e-12)


# ---------------------------------------------------------------------------
# errors
# ---------------------------------------------------------------------------

@pytest.mark.parametrize("kw, exc, pattern", [
    ({"model": "svm"}, ValueError, r"'model' parameter of PrefixStatsSource must be one of "
                                   r"\('logistic', 'boosting', 'eknn'\)\. Got 'svm'"),
    ({"C": 0.0}, ValueError, r"'C' parameter of PrefixStatsSource must be a positive finite float\. Got 0\.0"),
    ({"C": "1"}, TypeError, r"'C' parameter of PrefixStatsSource must be a positive float\. Got '1'"),
    ({"max_iter": 0}, ValueError, r"'max_iter' parameter of PrefixStatsSource must be a positive int\. Got 0"),
    ({"max_iter": 2.0}, TypeError, r"'max_iter' parameter .* positive int\. Got 2\.0"),
    ({"learning_rate": -1}, ValueError, r"'learning_rate' parameter of PrefixStatsSource .* Got -1"),
    ({"sample_taus": (0.5, 0.2)}, ValueError, r"'sample_taus' parameter of PrefixStatsSource must "
                                              r"be strictly increasing fractions in \(0, 1\]\. Got \(0\.5, 0\.2\)"),
    ({"sample_taus": (0.0, 1.0)}, ValueError, r"'sample_taus' .* Got \(0\.0, 1\.0\)"),
    ({"sample_taus": ()}, TypeError, r"'sample_taus' parameter .* non-empty sequence .* Got \(\)"),
    ({"time_feature": 1}, TypeError, r"'time_feature' parameter of PrefixStatsSource must be a bool\. Got 1"),
    ({"reliability": 1.5}, ValueError, r"'reliability' parameter of PrefixStatsSource must be a "
                                       r"float in \[0, 1\]\. Got 1\.5"),
    ({"seed": "0"}, TypeError, r"'seed' parameter of PrefixStatsSource must be an int or None\. Got '0'"),
    ({"name": ""}, TypeError, r"'name' parameter of PrefixStatsSource must be a non-empty str\. Got ''"),
    ({"frame": ev.Frame(["only"])}, ValueError, r"'frame' parameter of PrefixStatsSource must be a "
                                                r"Frame of at least 2 hypotheses"),
])
def test_parameter_errors_name_parameter_owner_expectation_and_value(kw, exc, pattern):
    params = {"name": "src", "frame": FRAME, **kw}
    with pytest.raises(exc, match=pattern):
        PrefixStatsSource(**params)


def test_eknn_parameter_errors_name_the_source():
    with pytest.raises(ValueError, match=r"'alpha' parameter of EKNNSource must be a number in the "
                                         r"open interval \(0, 1\)\. Got 1\.0"):
        EKNNSource("e", FRAME, alpha=1.0)


def test_an_unfitted_source_says_so():
    src = make("logistic")
    x = np.zeros((4, 3))
    for call in (lambda: src.evaluate(x), lambda: src.predict_proba(x[None]),
                 lambda: src.reset(), lambda: src.step(x[0]), lambda: src.save("nowhere")):
        with pytest.raises(NotFittedError, match=r"PrefixStatsSource 'src' is not fitted yet: call "
                                                 r"fit\(X, y, \.\.\.\) or PrefixStatsSource\.load"):
            call()


@pytest.mark.parametrize("args, kw, pattern", [
    ((np.zeros((4, 3)), np.zeros(4, int)), {}, r"'X' argument of PrefixStatsSource\.fit must have "
                                              r"shape \(N, L_max, C\); got shape \(4, 3\)"),
    ((np.zeros((4, 5, 3)), np.zeros(3, int)), {}, r"'y' argument .* shape \(4,\); got int64 of shape \(3,\)"),
    ((np.zeros((4, 5, 3)), np.array([0, 1, 2, 0])), {}, r"'y' argument .* labels in 0\.\.1 .* got labels \[0, 1, 2\]"),
    ((np.zeros((4, 5, 3)), np.zeros(4, int)), {}, r"'y' argument .* at least two classes .* got \[0\]"),
    ((np.zeros((4, 5, 3)), np.arange(4) % 2), {"lengths": np.array([1, 2, 6, 3])},
     r"'lengths' argument of PrefixStatsSource\.fit must be ints in 1\.\.5 of shape \(4,\)\. Got values in 1\.\.6"),
    ((np.zeros((4, 5, 3)), np.arange(4) % 2), {"sample_weight": np.array([1, -1, 1, 1.0])},
     r"'sample_weight' argument .* finite non-negative weights, not all zero; got shape \(4,\) with values in \[-1\.0, 1\.0\]"),
    ((np.zeros((4, 5, 3)), np.arange(4) % 2), {"groups": np.zeros(3)}, r"'groups' argument .* shape \(4,\); got shape \(3,\)"),
    ((np.where(np.arange(3) == 1, np.nan, np.zeros((4, 5, 3))), np.arange(4) % 2), {},
     r"'X' argument of PrefixStatsSource\.fit has a frame with only some channels finite at index \(0, 0\)"),
])
def test_fit_errors(args, kw, pattern):
    with pytest.raises(PrefixStatsError, match=pattern):
        make("logistic").fit(*args, **kw)


def test_input_errors_after_fit(fitted):
    src = fitted["logistic"]
    with pytest.raises(PrefixStatsError, match=r"'x' argument of PrefixStatsSource 'src' must have 3 "
                                               r"channels on its last axis \(as in fit\); got shape \(4, 2\)"):
        src.evaluate(np.zeros((4, 2)))
    with pytest.raises(PrefixStatsError, match=r"'x' argument .* shape \(\*lead, T, C\); got None"):
        src.evaluate(None)
    # the mask is checked by the core's plugin helper, evidence.sources.as_mask (ValueError)
    with pytest.raises(ValueError, match=r"'mask' argument of PrefixStatsSource 'src' must be a bool "
                                         r"array \(True = dropped\)\. Got dtype int64"):
        src.evaluate(np.zeros((4, 3)), mask=np.zeros(4, dtype=np.int64))
    with pytest.raises(ValueError, match=r"'mask' argument .* broadcast to the batch shape \(4,\)\. "
                                         r"Got shape \(3,\)"):
        src.evaluate(np.zeros((4, 3)), mask=np.zeros(3, dtype=bool))
    with pytest.raises(PrefixStatsError, match=r"'lengths' argument of PrefixStatsSource\.predict_proba "
                                               r"must be integers of shape \(2,\)"):
        src.predict_proba(np.zeros((2, 4, 3)), lengths=np.array([1.0, 2.0]))
    src.reset((2,))
    with pytest.raises(PrefixStatsError, match=r"'x_t' argument of PrefixStatsSource 'src'\.step has "
                                               r"lead shape \(3,\), but the stream was reset with lead \(2,\)"):
        src.step(np.zeros((3, 3)))
    with pytest.raises(PrefixStatsError, match=r"'x_t' argument .*only some channels finite at index \(1,\)"):
        src.step(np.array([[0.0, 0.0, 0.0], [np.nan, 0.0, 0.0]]))
    src.reset()


def test_importing_the_sources_imports_neither_sklearn_nor_torch():
    import subprocess
    import sys
    code = ("import sys, predictors.prefix_stats, predictors.eknn_source; "
            "print(sorted(m for m in sys.modules if m.split('.')[0] in ('sklearn', 'torch')))")
    out = subprocess.run([sys.executable, "-c", code], check=True, capture_output=True, text=True)
    assert out.stdout.strip() == "[]"


def test_the_eknn_model_of_prefix_stats_source_saves_and_loads(tmp_path):
    X, y, lengths = toy(30, 10, seed=12)
    src = make("eknn", via_prefix=True, reliability=0.7).fit(X, y, lengths=lengths)
    assert type(src) is PrefixStatsSource
    back = PrefixStatsSource.load(src.save(tmp_path / "e.json"))
    x = queries((2,), T=6)
    assert np.array_equal(back.evaluate(x).values, src.evaluate(x).values)   # exact: a file round trip
    assert back._model.model.get_params() == src._model.model.get_params()
