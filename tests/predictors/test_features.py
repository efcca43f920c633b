"""2-means, chi-squared ranking, feature sets and the FeaturePipeline (predictors.features)."""

from __future__ import annotations

import json

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.stats import chi2_contingency

from evidence.exceptions import NotFittedError
from predictors.features import (
    FeaturePipeline,
    Ranking,
    chi2_statistic,
    parse_feature_set,
    rank_features,
    selection_sample,
    two_means,
)
from predictors.filterbank import FilterBank
from predictors.preprocess import Standardizer, ewma, kalman_smooth

CHANNELS = ["myo.emg_1", "myo.orientation_x", "epoc.gyro_y", "epoc.af3", "kinect.audio"]


def make_data(N=40, T=20, seed=0, informative=(2, 4), lengths=True):
    """Segments where the given channels carry the label (shifted mean), others noise."""
    rng = np.random.default_rng(seed)
    y = rng.permutation(np.arange(N) % 2)
    X = rng.normal(size=(N, T, len(CHANNELS))).cumsum(axis=1) * 0.3
    for k, c in enumerate(informative):
        X[:, :, c] += (1.5 - 0.5 * k) * y[:, None]
    L = rng.integers(T // 2, T + 1, size=N) if lengths else np.full(N, T)
    X[np.arange(T)[None, :] >= L[:, None]] = np.nan
    return X, L, y


# -- 2-means ------------------------------------------------------------------
def brute_sse(v):
    v = np.sort(v)
    best = np.inf
    for k in range(1, len(v)):
        if v[k] == v[k - 1]:
            continue
        a, b = v[:k], v[k:]
        best = min(best, ((a - a.mean()) ** 2).sum() + ((b - b.mean()) ** 2).sum())
    return best


@settings(max_examples=60, deadline=None)
@given(st.lists(st.integers(-6, 6), min_size=2, max_size=25), st.floats(0.1, 10.0))
def test_two_means_is_the_exact_optimum(ints, scale):
    v = np.array(ints, dtype=float) * scale
    thr, lo, hi = two_means(v)
    if np.unique(v).size < 2:
        assert thr == np.inf and lo == hi
        return
    hi_mask = v > thr
    a, b = v[~hi_mask], v[hi_mask]
    sse = ((a - a.mean()) ** 2).sum() + ((b - b.mean()) ** 2).sum()
    assert sse <= brute_sse(v) + 1e-9 * (1 + sse)
    assert np.isclose(lo, a.mean()) and np.isclose(hi, b.mean())


def test_two_means_columns_nan_and_constant():
    v = np.array([[0.0, 3.0, 1.0], [1.0, 3.0, np.nan], [10.0, 3.0, 5.0], [11.0, 3.0, np.nan]])
    thr, lo, hi = two_means(v)
    np.testing.assert_allclose([lo[0], hi[0], thr[0]], [0.5, 10.5, 5.5])
    assert thr[1] == np.inf and lo[1] == hi[1] == 3.0
    np.testing.assert_allclose([lo[2], hi[2], thr[2]], [1.0, 5.0, 3.0])  # NaN ignored


# -- chi-squared --------------------------------------------------------------
@pytest.mark.parametrize("table", [[[10, 20], [30, 5]], [[3, 1], [1, 3]], [[50, 49], [51, 50]],
                                   [[7, 2, 9], [1, 8, 4]]])
@pytest.mark.parametrize("correction", [False, True])
def test_chi2_equals_scipy(table, correction):
    table = np.array(table)
    binary, labels = [], []
    for level in (0, 1):
        for cls in range(table.shape[1]):
            binary += [level] * table[level, cls]
            labels += [cls] * table[level, cls]
    chi2, p = chi2_statistic(np.array(binary), np.array(labels), correction=correction)
    ref = chi2_contingency(table, correction=correction)
    assert np.isclose(chi2, ref.statistic) and np.isclose(p, ref.pvalue)


def test_chi2_hand_computed_and_degenerate():
    # [[a, b], [c, d]] = [[3, 1], [1, 3]]: n (ad - bc)^2 / (4 * 4 * 4 * 4) = 8 * 64 / 256
    chi2, _ = chi2_statistic([1, 1, 1, 0, 0, 0, 1, 0], [1, 1, 1, 1, 0, 0, 0, 0])
    assert chi2 == pytest.approx(2.0)
    # perfect association: chi2 = n
    assert chi2_statistic([1, 1, 0, 0, 0], [1, 1, 0, 0, 0])[0] == pytest.approx(5.0)
    # a constant feature (an empty row margin) scores 0, p = 1
    c, p = chi2_statistic(np.zeros((6, 2)), [0, 1, 0, 1, 0, 1])
    assert c.tolist() == [0.0, 0.0] and p.tolist() == [1.0, 1.0]
    # 'valid' leaves observations out of one column only
    b = np.array([[1, 1], [1, 1], [0, 0], [0, 1]])
    v = np.array([[1, 1], [1, 1], [1, 1], [1, 0]], dtype=bool)
    c, _ = chi2_statistic(b, [1, 1, 0, 0], v)
    assert c[1] == pytest.approx(chi2_statistic([1, 1, 0], [1, 1, 0])[0])


# -- ranking ---------------------------------------------------------------------
def test_rank_features_counts_every_valid_frame_with_its_segment_label():
    # feature 0 separates the classes perfectly on every frame: chi2 = number of frames
    X = np.full((4, 5, 2), np.nan)
    L = np.array([5, 3, 4, 2])
    y = np.array([1, 0, 1, 0])
    for i in range(4):
        X[i, :L[i], 0] = 10.0 * y[i] + np.arange(L[i]) * 0.01
        X[i, :L[i], 1] = np.arange(L[i])   # unrelated to the label
    r = rank_features(X, L, y, ["a.x+identity", "a.z+identity"])
    assert r.n_observations == 14
    assert r.features[0] == "a.x+identity" and r.chi2[0] == pytest.approx(14.0)
    assert r.chi2[1] < 14.0 and r.index.tolist() == [0, 1]


def test_ranking_top_per_sensor_table_and_round_trip():
    names = ["a.x+identity", "a.x+sobel", "b.y+identity", "b.y+sobel", "c.z+identity"]
    r = Ranking.from_arrays(names, [5.0, 9.0, 7.0, 1.0, 3.0])
    assert r.features == ("a.x+sobel", "b.y+identity", "a.x+identity", "c.z+identity",
                          "b.y+sobel")
    assert r.top(2).tolist() == [1, 2]
    assert r.top(1, per_sensor=True).tolist() == [1, 2, 4]  # best of a, b, c in rank order
    recs = r.to_records(2)
    assert recs[0] == {"rank": 1, "feature": "a.x+sobel", "channel": "a.x", "sensor": "a",
                       "filter": "sobel", "chi2": 9.0, "p_value": recs[0]["p_value"],
                       "threshold": recs[0]["threshold"]}
    md = r.to_markdown(3).splitlines()
    assert md[0] == "| Rank | Feature name + Filter name | χ² statistic |"
    assert md[2] == "| 1 | a.x + sobel | 9.0 |" and len(md) == 5
    back = Ranking.from_dict(json.loads(json.dumps(r.to_dict())))
    assert back.features == r.features and np.array_equal(back.chi2, r.chi2)
    assert np.array_equal(back.index, r.index)
    with pytest.raises(ValueError, match="at most 5"):
        r.top(6)
    with pytest.raises(ValueError, match="sensor 'c'"):
        r.top(2, per_sensor=True)
    assert "Ranking(5 features: a.x+sobel=9.0" in repr(r)


def test_parse_feature_set_and_errors():
    assert parse_feature_set("TE_10") == ("te", 10)
    assert parse_feature_set("bte_50") == ("bte", 50)
    assert parse_feature_set("raw") == ("raw", None)
    for bad in ("te", "te_0", "bte_x", "fe_10"):
        with pytest.raises(ValueError, match="'feature_set' parameter of FeaturePipeline"):
            parse_feature_set(bad)


def test_selection_sample_is_stratified_disjoint_and_seeded():
    y = np.array([0] * 130 + [1] * 85)
    s, r = selection_sample(y, 0.1, seed=3)
    assert np.intersect1d(s, r).size == 0 and s.size + r.size == y.size
    assert (y[s] == 0).sum() == 13 and (y[s] == 1).sum() == round(0.1 * 85)
    s2, _ = selection_sample(y, 0.1, seed=3)
    assert np.array_equal(s, s2)
    assert not np.array_equal(s, selection_sample(y, 0.1, seed=4)[0])
    s3, _ = selection_sample(y, 0.1, seed=3, stratify=False)
    assert s3.size == 22  # round(0.1 * 215)


# -- the pipeline -------------------------------------------------------------
def manual_te(X, L, y, m, train_idx, sel_idx, alpha=0.2):
    """The paper's recipe written out step by step with the module functions."""
    S = ewma(X, alpha, lengths=L)
    st_ = Standardizer().fit(S[train_idx], L[train_idx])
    Z = st_.transform(S, L)
    E = FilterBank().transform(Z, L)
    names = FilterBank().feature_names(CHANNELS)
    r = rank_features(E[sel_idx], L[sel_idx], y[sel_idx], names)
    idx = r.top(m)
    return E[..., idx], [names[i] for i in idx], r


def test_pipeline_equals_the_recipe_written_out():
    X, L, y = make_data()
    pipe = FeaturePipeline("te_7").fit(X, L, y, CHANNELS)
    allidx = np.arange(len(y))
    F_ref, names_ref, r_ref = manual_te(X, L, y, 7, allidx, allidx)
    assert pipe.selected == names_ref
    np.testing.assert_allclose(pipe.transform(X, L), F_ref, rtol=1e-10, atol=1e-12,
                               equal_nan=True)
    np.testing.assert_allclose(pipe.ranking.chi2, r_ref.chi2)
    assert pipe.transform(X, L).shape == (40, 20, 7)


def test_pipeline_picks_the_informative_channels():
    X, L, y = make_data(N=60, seed=1)
    pipe = FeaturePipeline("te_4").fit(X, L, y, CHANNELS)
    chans = {name.split("+")[0] for name in pipe.selected}
    assert chans == {"epoc.gyro_y", "kinect.audio"}
    # a mean shift is seen by the filters that pass DC (identity, even Gabor), not derivatives
    assert {name.split("+")[1] for name in pipe.selected} == {"identity", "gabor1"}
    assert pipe.selected[0].startswith("epoc.gyro_y")  # the stronger one ranks first
    assert pipe.ranking.chi2[0] > 10.828  # the paper's 99.9 % critical value at df = 1


def test_pipeline_nan_after_lengths_and_lengths_inferred():
    X, L, y = make_data(seed=2)
    pipe = FeaturePipeline("te_4").fit(X, None, y, CHANNELS)  # lengths from the padding
    F = pipe.transform(X)
    inside = np.arange(20)[None, :] < L[:, None]
    assert np.isfinite(F[inside]).all() and np.isnan(F[~inside]).all()
    np.testing.assert_array_equal(F, pipe.transform(X, L))  # exact: the same lengths, the same calls


def test_bte_is_te_binarised_by_the_fitted_thresholds():
    X, L, y = make_data(seed=3)
    te = FeaturePipeline("te_5").fit(X, L, y, CHANNELS)
    bte = FeaturePipeline("bte_5").fit(X, L, y, CHANNELS)
    assert te.selected == bte.selected
    Ft, Fb = te.transform(X, L), bte.transform(X, L)
    inside = np.isfinite(Ft)
    assert set(np.unique(Fb[inside])) <= {0.0, 1.0}
    # exact: both pipelines are fitted alike on the same data, so Ft is what bte thresholds
    np.testing.assert_array_equal(Fb[inside], (Ft > bte.thresholds_)[inside].astype(float))


def test_raw_is_the_preprocessed_channels():
    X, L, y = make_data(seed=4)
    pipe = FeaturePipeline("raw").fit(X, L, y, CHANNELS)
    S = ewma(X, 0.2, lengths=L)
    ref = Standardizer().fit(S, L).transform(S, L)
    np.testing.assert_allclose(pipe.transform(X, L), ref, equal_nan=True)
    assert pipe.selected == CHANNELS and pipe.ranking is None


def test_train_normalisation_uses_only_training_data_and_global_leaks():
    X, L, y = make_data(seed=5)
    Xtest = X[:10] + 100.0  # a test subject far away
    train = FeaturePipeline("raw").fit(X, L, y, CHANNELS)
    S = ewma(X, 0.2, lengths=L)
    np.testing.assert_allclose(train.standardizer_.mean_, Standardizer().fit(S, L).mean_)
    Xall = np.concatenate([X, Xtest]); Lall = np.concatenate([L, L[:10]])
    glob = FeaturePipeline("raw", normalization="global").fit(X, L, y, CHANNELS,
                                                              global_data=(Xall, Lall))
    Sall = ewma(Xall, 0.2, lengths=Lall)
    np.testing.assert_allclose(glob.standardizer_.mean_, Standardizer().fit(Sall, Lall).mean_)
    assert not np.allclose(glob.standardizer_.mean_, train.standardizer_.mean_)
    with pytest.raises(ValueError, match="'global_data' parameter .* only for "
                                         "normalization='global'"):
        FeaturePipeline("raw").fit(X, L, y, CHANNELS, global_data=(Xall, Lall))


def test_sample_selection_ranks_on_the_sample_and_normalises_on_the_rest():
    X, L, y = make_data(N=80, seed=6)
    pipe = FeaturePipeline("te_5", selection="sample", seed=7).fit(X, L, y, CHANNELS)
    s, r = pipe.sample_indices_, pipe.training_indices_
    assert np.array_equal(s, selection_sample(y, 0.1, 7)[0])
    assert np.intersect1d(s, r).size == 0 and s.size + r.size == 80
    F_ref, names_ref, r_ref = manual_te(X, L, y, 5, r, s)
    assert pipe.selected == names_ref
    np.testing.assert_allclose(pipe.ranking.chi2, r_ref.chi2)
    np.testing.assert_allclose(pipe.transform(X, L), F_ref, rtol=1e-10, atol=1e-12,
                               equal_nan=True)
    assert pipe.ranking.n_observations == int(L[s].sum())
    fold = FeaturePipeline("te_5").fit(X, L, y, CHANNELS)
    assert fold.sample_indices_.size == 0 and fold.training_indices_.size == 80


def test_channel_restriction_and_per_sensor():
    X, L, y = make_data(seed=8)
    myo = FeaturePipeline("te_3", channels=["myo.*"]).fit(X, L, y, CHANNELS)
    assert all(n.startswith("myo.") for n in myo.selected)
    assert len(myo.ranking) == 2 * 6
    both = FeaturePipeline("te_2", per_sensor=True).fit(X, L, y, CHANNELS)
    sensors = [n.split(".")[0] for n in both.selected]
    assert sorted(sensors) == ["epoc", "epoc", "kinect", "kinect", "myo", "myo"]
    assert list(both.ranking.chi2) == sorted(both.ranking.chi2, reverse=True)
    with pytest.raises(ValueError, match="'channels' parameter of FeaturePipeline names "
                                         "'eeg.\\*', which matches none"):
        FeaturePipeline("te_2", channels=["eeg.*"]).fit(X, L, y, CHANNELS)


@pytest.mark.parametrize("feature_set", ["te_6", "bte_4", "raw"])
@pytest.mark.parametrize("smoothing", ["ewma", "kalman", "none"])
def test_streaming_equals_transform(feature_set, smoothing):
    X, L, y = make_data(N=12, seed=9, lengths=False)
    X[3, 5, 1] = np.nan  # a missing frame, bridged
    pipe = FeaturePipeline(feature_set, smoothing=smoothing,
                           kalman_channels=["myo.*", "epoc.gyro_y"]).fit(X, L, y, CHANNELS)
    F = pipe.transform(X, L)
    for lead_x, lead_f in ((X, F), (X[0], F[0])):  # lead (N,) and ()
        pipe.reset(lead_x.shape[:-2])
        stream = np.stack([pipe.step(lead_x[..., t, :]) for t in range(20)], axis=-2)
        np.testing.assert_allclose(stream, lead_f, rtol=1e-9, atol=1e-10, equal_nan=True)


def test_kalman_channels_get_kalman_others_ewma():
    X, L, y = make_data(seed=10, lengths=False)
    pipe = FeaturePipeline("raw", smoothing="kalman", kalman_channels=["myo.*"])
    F = pipe.fit(X, L, y, CHANNELS).transform(X, L)
    S = np.concatenate([kalman_smooth(X[..., :2]), ewma(X[..., 2:], 0.2)], axis=-1)
    ref = Standardizer().fit(S).transform(S)
    np.testing.assert_allclose(F, ref, rtol=1e-10, atol=1e-12)


def test_causal_prefix_honesty_and_centred_differs():
    X, L, y = make_data(seed=11, lengths=False)
    pipe = FeaturePipeline("te_8").fit(X, L, y, CHANNELS)
    k = 6
    np.testing.assert_allclose(pipe.transform(X[:, :k]), pipe.transform(X)[:, :k], atol=1e-12)
    centred = FeaturePipeline("te_8", causal=False).fit(X, L, y, CHANNELS)
    prefix = centred.transform(X[:, :k])
    if any("+identity" not in n for n in centred.selected):
        assert not np.allclose(prefix, centred.transform(X)[:, :k])  # it peeked ahead
    with pytest.raises(ValueError, match="causal=False.*cannot stream"):
        centred.reset()


def test_mask_in_transform_equals_nan():
    X, L, y = make_data(seed=12, lengths=False)
    pipe = FeaturePipeline("te_5").fit(X, L, y, CHANNELS)
    mask = np.zeros(X.shape[:2], dtype=bool); mask[:, 7] = True
    Xn = X.copy(); Xn[:, 7] = np.nan
    np.testing.assert_allclose(pipe.transform(X, L, mask=mask), pipe.transform(Xn, L),
                               equal_nan=True)


def test_save_load_round_trip_is_plain_json(tmp_path):
    X, L, y = make_data(seed=13)
    pipe = FeaturePipeline("bte_6", selection="sample", per_sensor=False,
                           smoothing="kalman").fit(X, L, y, CHANNELS)
    path = pipe.save(tmp_path / "pipe.json")
    data = json.loads(path.read_text())
    assert data["format"] == "earlyturn.feature_pipeline/1"
    back = FeaturePipeline.load(path)
    # exact: JSON writes floats with repr, which round-trips, and transform is the same code
    np.testing.assert_array_equal(back.transform(X, L), pipe.transform(X, L))
    assert back.selected == pipe.selected and back.get_params() == pipe.get_params()
    assert np.array_equal(back.sample_indices_, pipe.sample_indices_)
    assert back.ranking.to_dict() == pipe.ranking.to_dict()
    (tmp_path / "bad.json").write_text("{not json")
    with pytest.raises(ValueError, match="not a JSON pipeline file"):
        FeaturePipeline.load(tmp_path / "bad.json")
    data["format"] = "something/else"
    (tmp_path / "other.json").write_text(json.dumps(data))
    with pytest.raises(ValueError, match="expected a dict with format"):
        FeaturePipeline.load(tmp_path / "other.json")
    data["format"] = "earlyturn.feature_pipeline/1"
    data["feature_index"] = [10_000]
    data["selected"] = ["x"]
    (tmp_path / "incons.json").write_text(json.dumps(data))
    with pytest.raises(ValueError, match="inconsistent pipeline file"):
        FeaturePipeline.load(tmp_path / "incons.json")


def test_params_clone_repr_and_errors():
    pipe = FeaturePipeline("te_3", alpha=0.3, channels=["myo.*"])
    c = pipe.clone()
    assert c.get_params() == pipe.get_params() and c is not pipe
    assert repr(pipe) == "FeaturePipeline('te_3', alpha=0.3, channels=['myo.*'])"
    with pytest.raises(NotFittedError, match="not fitted"):
        pipe.transform(np.zeros((1, 3, 5)))
    with pytest.raises(ValueError, match="'normalization' parameter of FeaturePipeline must be "
                                         "one of \\['train', 'global'\\]. Got 'zscore'"):
        FeaturePipeline(normalization="zscore")
    with pytest.raises(ValueError, match="'smoothing'"):
        FeaturePipeline(smoothing="median")
    with pytest.raises(ValueError, match="'alpha' parameter of EWMASmoother"):
        FeaturePipeline(alpha=2.0)
    X, L, y = make_data(seed=14)
    with pytest.raises(ValueError, match="at least two classes"):
        FeaturePipeline("te_2").fit(X, L, np.zeros(40, dtype=int), CHANNELS)
    with pytest.raises(ValueError, match="'channels' parameter of FeaturePipeline.fit\\(\\) "
                                         "must be 5 distinct names"):
        FeaturePipeline("te_2").fit(X, L, y, CHANNELS[:4])
    fitted = FeaturePipeline("te_2").fit(X, L, y, CHANNELS)
    with pytest.raises(ValueError, match="must have 5 channels \\(as fitted\\). Got 4"):
        fitted.transform(X[..., :4])
    # te_m with more than the 30 encoded features keeps all 30 (a file with few channels)
    wide = FeaturePipeline("te_31").fit(X, L, y, CHANNELS)
    assert wide.m_used_ == 30 and len(wide.selected) == 30
    assert wide.selected == FeaturePipeline("te_30").fit(X, L, y, CHANNELS).selected
    with pytest.raises(ValueError, match="'y' parameter of FeaturePipeline.fit\\(\\) must have "
                                         "shape \\(40,\\)"):
        FeaturePipeline("te_2").fit(X, L, y[:3], CHANNELS)


def test_transform_any_lead_and_step_missing_and_refit_resets_stream():
    X, L, y = make_data(N=12, seed=15, lengths=False)
    pipe = FeaturePipeline("te_4", smoothing="kalman").fit(X, L, y, CHANNELS)
    F = pipe.transform(X)
    np.testing.assert_allclose(pipe.transform(X[3]), F[3])                  # (T, C)
    np.testing.assert_allclose(pipe.transform(X.reshape(3, 4, 20, 5)), F.reshape(3, 4, 20, 4))
    missing = np.zeros((12, 20), dtype=bool); missing[:, 4] = True
    Fm = pipe.transform(X, mask=missing)
    assert not np.allclose(Fm, F)
    pipe.reset((12,))
    stream = np.stack([pipe.step(X[:, t], missing=missing[:, t]) for t in range(20)], axis=1)
    np.testing.assert_allclose(stream, Fm, rtol=1e-9, atol=1e-10, equal_nan=True)
    pipe.step(X[:, 0])
    pipe.fit(X, L, y, CHANNELS)  # a refit forgets the stream: the next step is frame 0
    np.testing.assert_allclose(pipe.step(X[:, 0]), F[:, 0], atol=1e-12)
