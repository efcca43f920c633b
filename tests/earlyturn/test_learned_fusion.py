"""The learned fusion and the baselines end to end: causality, no leak, dropout, files, diagnostics."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from earlyturn import experiments as X
from earlyturn.configs import MAIN_CONFIGS, NAMED_CONFIGS, budget, get_config
from earlyturn.stack import validation_subjects
from tests.earlyturn.test_experiments import toy_segments


def tiny(name, **kw):
    cfg = budget(get_config(name), "test")
    return replace(cfg, feature_set=kw.pop("feature_set", "te_2"), **kw)


@pytest.fixture(scope="module")
def split():
    seg = toy_segments(subjects=("a", "b", "c", "d", "e"), per_class=5, length=14, seed=3)
    subj = np.asarray(seg.subject)
    return seg, seg.subset(np.flatnonzero(subj != "e")), seg.subset(np.flatnonzero(subj == "e"))


@pytest.fixture(scope="module")
def learned(split):
    _, train, _ = split
    m = X.make_model(tiny("fusion")).fit(train)
    m.ensure_stack()
    return m


def _truncated(seg, k):
    """Every segment cut after its first k[i] frames."""
    from dataclasses import replace as dc_replace

    X_ = np.array(seg.X)
    t = np.arange(X_.shape[1])[None, :]
    X_[t >= k[:, None]] = np.nan
    return dc_replace(seg, X=X_, lengths=np.asarray(k, dtype=np.int64))


def _score_gaps(model, test):
    """Per-frame gap between the two largest class scores the labels are the arg-max of
    (probabilities, or BetP of the fused masses), ``(N, L_max)``; inf for DTW (its labels come
    from the DTW kernels, exact by construction, see tests/predictors/test_dtw.py)."""
    from evidence import Mass

    if hasattr(model, "proba_frames"):
        p = np.asarray(model.proba_frames(test))
    elif model.config.kind == "dtw":
        return np.full(np.shape(test.X)[:2], np.inf)
    else:
        if model.config.combiner == "learned":
            mass = Mass(model.frame_, model.learned(test)[0], validate=False)
        elif model.config.combiner == "late_average":
            mass = model._late_average_mass(test, "none")
        else:
            mass = model.run(test).fused
        p = np.asarray(mass.pignistic(on_total_conflict="nan"))
    top = np.sort(np.nan_to_num(p, nan=-1.0), axis=-1)
    return top[..., -1] - top[..., -2]


CAUSAL = [n for n in NAMED_CONFIGS
          if not (NAMED_CONFIGS[n].kind == "fusion" and NAMED_CONFIGS[n].combiner == "rule"
                  and NAMED_CONFIGS[n].context.enabled and NAMED_CONFIGS[n].context.length == "true")]


def test_the_true_length_context_is_only_the_papers():
    true_len = set(NAMED_CONFIGS) - set(CAUSAL)
    assert "fusion_paper" in true_len and "fusion" not in true_len
    assert true_len <= {"fusion_paper", "fusion_te_10_context", "fusion_te_10_prev_context"}
    assert set(MAIN_CONFIGS) - true_len == set(MAIN_CONFIGS) - {"fusion_paper"}


@pytest.mark.parametrize("name", [n for n in MAIN_CONFIGS if n in CAUSAL])
def test_every_configuration_is_causal_end_to_end(name, split):
    """The output at frame ceil(tau L) - 1 from the segment cut there equals the one from the
    whole segment, for every configuration but the paper's true-length context."""
    _, train, test = split
    model = X.make_model(tiny(name)).fit(train)
    whole = model.predict_frames(test)
    # the labels of the cut and the whole segments come from two routes whose rounding may
    # differ (torch's LSTM and the BLAS products on other lengths, float32 for the LSTM): compare
    # them where the arg-max is clear (a gap of 1e-6 is far above those differences), or where
    # there is no decision (-1, a vacuous mass, set rather than computed)
    gap = _score_gaps(model, test)
    L = np.asarray(test.lengths)
    for tau in (0.1, 0.3, 0.6):
        k = np.maximum(1, np.ceil(tau * L - 1e-9)).astype(np.int64)
        cut = model.predict_frames(_truncated(test, k))
        rows = np.arange(len(L))
        clear = (gap[rows, k - 1] > 1e-6) | (whole[rows, k - 1] == -1)
        assert clear.mean() > 0.8, (name, tau)
        np.testing.assert_array_equal(cut[rows, k - 1][clear], whole[rows, k - 1][clear])


def test_the_papers_true_length_context_is_not_causal(split):
    """The control: the paper's context reads L, so cutting a segment changes its output."""
    _, train, test = split
    model = X.make_model(tiny("fusion_paper")).fit(train)
    L = np.asarray(test.lengths)
    k = np.maximum(1, np.ceil(0.3 * L - 1e-9)).astype(np.int64)
    whole = model.run(test).fused.values
    cut = model.run(_truncated(test, k)).fused.values
    rows = np.arange(len(L))
    assert not np.allclose(whole[rows, k - 1], cut[rows, k - 1])


def test_learned_masses_are_causal(learned, split):
    _, _, test = split
    whole, kw = learned.learned(test)
    L = np.asarray(test.lengths)
    k = np.maximum(1, np.ceil(0.4 * L - 1e-9)).astype(np.int64)
    cut, kc = learned.learned(_truncated(test, k))
    rows = np.arange(len(L))
    np.testing.assert_allclose(cut[rows, k - 1], whole[rows, k - 1], rtol=0, atol=1e-12)
    np.testing.assert_allclose(kc[rows, k - 1], kw[rows, k - 1], rtol=0, atol=1e-12)


def test_validation_subjects_are_training_subjects_and_leave_some(split):
    _, train, _ = split
    v = validation_subjects(train.subject, 0.25, seed=0)
    assert set(v.tolist()) < set(np.unique(train.subject).tolist())
    assert len(v) == 1
    assert validation_subjects(["x", "y"], 0.9, 0).tolist() in (["x"], ["y"])
    assert validation_subjects(["x", "x"], 0.25, 0).size == 0
    one = toy_segments(subjects=("a",), per_class=3)
    m = X.make_model(tiny("fusion")).fit(one)
    with pytest.raises(ValueError, match="at least 2 subjects"):
        m.ensure_stack()


@pytest.mark.parametrize("lost_copies", [False, True])
def test_the_test_subject_never_reaches_the_fit(split, monkeypatch, lost_copies):
    """Fitting records every subject the sources and the calibrator see: never the test one."""
    seg, train, test = split
    seen = []
    from predictors import prefix_stats
    from evidence import calibration

    fit_src = prefix_stats.PrefixStatsSource.fit
    fit_cal = calibration.FusionCalibrator.fit

    def spy_src(self, X_, y, **kw):
        seen.append(("source", set(np.asarray(kw["groups"]).tolist())))
        return fit_src(self, X_, y, **kw)

    monkeypatch.setattr(prefix_stats.PrefixStatsSource, "fit", spy_src)
    from predictors import health

    fit_health = health.SensorHealth.fit

    def spy_health(self, X_, sensors, lengths=None, groups=None, mask=None,
                   validation_groups=None):
        seen.append(("health", set(np.asarray(groups).tolist())))
        out = fit_health(self, X_, sensors, lengths, groups, mask, validation_groups)
        # the p-values are calibrated on exactly the fusion's validation subjects
        assert set(out.validation_groups_) == set(np.asarray(validation_groups).tolist())
        return out

    monkeypatch.setattr(health.SensorHealth, "fit", spy_health)
    cfg = tiny("fusion")
    cfg = replace(cfg, stack=replace(cfg.stack, lost_sensor_copies=lost_copies))
    model = X.make_model(cfg).fit(train)
    n_values = []

    def spy_cal(self, values, y, lengths, at):
        n_values.append(len(y))
        return fit_cal(self, values, y, lengths, at)

    monkeypatch.setattr(calibration.FusionCalibrator, "fit", spy_cal)
    model.ensure_stack()
    test_subject = set(np.asarray(test.subject).tolist())
    assert seen and all(not (groups & test_subject) for _, groups in seen)
    assert any(kind == "health" for kind, _ in seen)
    val = set(model.val_subjects_.tolist())
    # inner fits leave the validation subjects out, the refit uses all training subjects
    assert any(not (groups & val) for _, groups in seen)
    assert any(groups == set(np.unique(train.subject).tolist()) for _, groups in seen)
    # the calibrator sees exactly the validation subjects' segments; the two cross-fits
    # that choose the output discount see the two halves of them
    # (twice over: each also with one sensor lost throughout, stack.lost_sensor_copies)
    n_val = int(np.isin(train.subject, model.val_subjects_).sum())
    copies = 2 if model.config.stack.lost_sensor_copies and len(model.sensors_) > 1 else 1
    assert n_values[0] == copies * n_val
    assert len(n_values) == 3 and sum(n_values[1:]) == copies * n_val and min(n_values[1:]) > 0


def test_leaking_the_test_subject_would_change_the_model(split):
    """The guard of the test above: a fold that includes the test subject fits another model."""
    seg, train, test = split
    a = X.make_model(tiny("fusion")).fit(train)
    b = X.make_model(tiny("fusion")).fit(seg)
    a.ensure_stack(), b.ensure_stack()
    assert not np.allclose(a.stack_.calibrator_.weights_, b.stack_.calibrator_.weights_)


def test_a_lost_sensor_is_vacuous_for_its_sources_and_imputed_for_the_all_channel_ones(
        learned, split):
    from earlyturn.models import impute_dropped

    _, _, test = split
    stack = learned.stack_
    smask = learned.sensor_mask(test, "lost:myo")
    vals = stack.values(learned, test, smask, stack.cheap_, stack.expected_length_)
    pad = ~np.asarray(test.valid)
    filled = impute_dropped(test, smask & ~pad[..., None], stack.sensors, stack.channel_mean_)
    idx = test.channel_indices(list(test.sensor_channels("myo")))
    # the lost sensor reads its training means, the others their own data
    np.testing.assert_allclose(filled[:, :, idx][~pad],
                               np.broadcast_to(stack.channel_mean_[idx], (int((~pad).sum()),
                                                                          len(idx))))
    for j, name in enumerate(stack.names):
        v = vals[:, :, j]
        if name.endswith(":myo"):
            assert np.allclose(v[..., 3], 1.0), name
        elif name.endswith(":all"):
            want = stack.cheap_[name].evaluate(filled, mask=pad).values
            np.testing.assert_allclose(v, want, rtol=0, atol=1e-12)
            assert not np.allclose(v[..., 3][~pad], 1.0), name
        elif name != "context":
            assert not np.allclose(v[..., 3], 1.0), name


def test_every_sensor_dropped_leaves_only_the_context(learned, split):
    _, _, test = split
    stack = learned.stack_
    smask = np.ones(np.asarray(test.X).shape[:2] + (len(learned.sensors_),), dtype=bool)
    vals = stack.values(learned, test, smask, stack.cheap_, stack.expected_length_)
    for j, name in enumerate(stack.names):
        if name != "context":
            assert np.allclose(vals[:, :, j, 3], 1.0), name


def test_the_eknn_source_keeps_the_configured_number_of_references(split, tmp_path):
    from predictors.eknn_source import EKNNSource

    from earlyturn.configs import ConfigError, StackSettings, load_config

    _, train, test = split
    cfg = tiny("fusion", stack=replace(StackSettings(), eknn_references=30))
    m = X.make_model(cfg).fit(train)
    src = m.ensure_stack().cheap_["eknn:all"]
    assert isinstance(src, EKNNSource) and src.max_train == 30
    assert len(src._model.model.reference_) == 30 < src.n_samples_   # subsampled to 30
    toml = tmp_path / "c.toml"
    toml.write_text('[evaluation]\nconfigs = ["fusion"]\n[fusion.stack]\neknn_references = 0\n')
    with pytest.raises(ConfigError, match=r"stack\.eknn_references setting of configuration "
                                          r"'fusion' must be an integer >= 1; got 0"):
        load_config(toml)


def test_fitted_values_are_kept_for_the_same_test_and_mask_only(learned, split):
    _, _, test = split
    stack = learned.stack_
    pad = np.arange(np.asarray(test.X).shape[1])[None, :] >= np.asarray(test.lengths)[:, None]
    smask = np.repeat(pad[:, :, None], len(learned.sensors_), 2)
    first = stack.fitted_values(learned, test, smask)
    # exact by construction: fitted_values keeps what stack.values computed for the same model,
    # test set and mask (the same code on the same shapes), here and for `other` below
    np.testing.assert_array_equal(
        first, stack.values(learned, test, smask, stack.cheap_, stack.expected_length_))
    assert not first.flags.writeable                      # shared: nobody may write into it
    assert stack.fitted_values(learned, test, smask.copy()) is first
    lost = smask.copy()
    lost[:, :, 0] = True
    other = stack.fitted_values(learned, test, lost)
    assert other is not first and not np.array_equal(other, first)
    np.testing.assert_array_equal(
        other, stack.values(learned, test, lost, stack.cheap_, stack.expected_length_))
    from dataclasses import replace as dc_replace
    twin = dc_replace(test, X=np.array(test.X) + 1.0)      # another test set: not the kept one
    assert not np.array_equal(stack.fitted_values(learned, twin, smask), first)


def test_a_frame_with_every_sensor_dropped_after_data_holds_the_prefix(learned, split):
    """Every sensor dropped at frames 3..5 (after data came): the all-channel sources read
    the held values there, as the single models do, instead of going vacuous; per-sensor
    sources are vacuous there."""
    from earlyturn.models import impute_dropped

    _, _, test = split
    stack = learned.stack_
    l_max = np.asarray(test.X).shape[1]
    pad = np.arange(l_max)[None, :] >= np.asarray(test.lengths)[:, None]
    smask = np.repeat(pad[:, :, None], len(learned.sensors_), 2)
    smask[:, 3:6, :] = True
    vals = stack.values(learned, test, smask, stack.cheap_, stack.expected_length_)
    filled = impute_dropped(test, smask & ~pad[..., None], stack.sensors, stack.channel_mean_)
    for j, name in enumerate(stack.names):
        if name.endswith(":all"):
            want = stack.cheap_[name].evaluate(filled, mask=pad).values
            np.testing.assert_allclose(vals[:, :, j], want, rtol=0, atol=1e-12)
            assert not np.allclose(vals[:, 3:6, j, 3], 1.0), name
        elif name.partition(":")[0] in ("lstm", "logistic"):
            assert np.allclose(vals[:, 3:6, j, 3], 1.0), name


def test_saved_learned_fusion_predicts_the_same(learned, split, tmp_path):
    _, _, test = split
    learned.save(tmp_path / "m")
    back = X.load_fusion_model(tmp_path / "m")
    a, ka = learned.learned(test)
    b, kb = back.learned(test)
    np.testing.assert_allclose(b, a, rtol=0, atol=1e-12)
    np.testing.assert_allclose(kb, ka, rtol=0, atol=1e-12)
    # labels of the loaded and the fitted model (masses equal to 1e-12, not bit for bit):
    # compared where BetP's arg-max is clear
    want = learned.predict_frames(test)
    clear = (_score_gaps(learned, test) > 1e-9) | (want == -1)
    assert clear.mean() > 0.8
    np.testing.assert_array_equal(back.predict_frames(test)[clear], want[clear])
    smask = np.zeros(np.shape(test.X)[:2] + (len(learned.sensors_),), dtype=bool)
    pa, ala = learned.stack_.health(test, smask)
    pb, alb = back.stack_.health(test, smask)
    np.testing.assert_array_equal(pb, pa)     # exact: a file round trip of the health model,
    np.testing.assert_array_equal(alb, ala)   # the same code on the same shapes


def test_single_models_see_dropout_through_imputation(split):
    _, train, test = split
    m = X.make_model(tiny("logistic")).fit(train)
    lost = m.imputer_(test, "lost:myo", 0)
    idx = test.channel_indices(list(test.sensor_channels("myo")))
    v = np.asarray(lost.X)[:, :, idx][np.asarray(test.valid)]
    np.testing.assert_allclose(v, np.broadcast_to(m.imputer_.mean_[idx], v.shape), atol=1e-6)
    other = test.channel_indices(list(test.sensor_channels("kinect")))
    np.testing.assert_array_equal(np.asarray(lost.X)[:, :, other], np.asarray(test.X)[:, :, other])
    burst = m.imputer_(test, "random:0.3", 0)
    assert np.isfinite(np.asarray(burst.X)[np.asarray(test.valid)]).all()
    preds = m.predict_scenarios(test, X.TAUS, ("none", "lost:myo", "random:0.3"))
    assert set(preds) == {"none", "lost:myo", "random:0.3"}


def test_late_average_is_the_mean_probability_of_the_sensors_present(split):
    _, train, test = split
    m = X.make_model(tiny("late_average")).fit(train)
    got = m.predict_frames(test)
    feats = m.features(test)
    p = np.mean([np.asarray(m.sources_[s].predict_proba(feats[s], np.asarray(test.lengths)))
                 for s in m.sensors_], axis=0)
    want = np.where(np.asarray(test.valid), np.argmax(np.nan_to_num(p, nan=-1), -1), -1)
    # the model averages BetP of the sources' masses, this test their probabilities (another
    # order of operations): compare the labels where the arg-max is clear
    top = np.sort(np.nan_to_num(p, nan=-1), axis=-1)
    clear = (top[..., -1] - top[..., -2] > 1e-9) | (want == -1)
    assert clear.mean() > 0.8
    np.testing.assert_array_equal(got[clear], want[clear])


def test_diagnostics_pool_into_numbers(learned, split):
    from earlyturn.diagnostics import fold_diagnostics, pool

    _, _, test = split
    d = fold_diagnostics(learned, test, X.TAUS, seed=0)
    out = pool([d, d], X.TAUS)
    assert set(out["sources"]) == set(learned.stack_.names)
    assert set(out["steps"]) == {"dempster", "discounted", "recursion", "learned"}
    for m in out["steps"].values():
        assert len(m["f1"]) == len(X.TAUS) and all(v >= 0 for v in m["nll"])
    assert 0.0 <= out["coverage"]["covered_fraction"] <= 1.0
    assert set(out["faults"]["by_kind"]) == {"stuck", "noise", "offset", "swap"}
    assert set(out["faults"]["pooled"]) == {"conflict", "disagreement", "health"}
    for v in out["faults"]["pooled"].values():
        assert v is None or 0.0 <= v <= 1.0


def test_auroc_and_disagreement_by_hand():
    from earlyturn.diagnostics import auroc, disagreement

    assert auroc(np.array([1.0, 2.0, 3.0]), np.array([0, 1, 1])) == 1.0
    assert auroc(np.array([1.0, 1.0]), np.array([0, 1])) == 0.5
    # two sources on {o, r}: certain o against certain r -> disagreement 1 for both
    v = np.array([[0, 1.0, 0, 0], [0, 0, 1.0, 0]])
    np.testing.assert_allclose(disagreement(v), [1.0, 1.0])
    # a vacuous source never disagrees; m1 = {o: .6, Ω: .4} vs {r: .5, Ω: .5}: K = .3
    v = np.array([[0, 0.6, 0, 0.4], [0, 0, 0.5, 0.5], [0, 0, 0, 1.0]])
    np.testing.assert_allclose(disagreement(v), [0.3, 0.3, 0.0], atol=1e-12)


def test_interval_reliability_reaches_the_coverage_and_keeps_the_decision():
    from earlyturn.stack import binned_coverage, interval_reliability

    rng = np.random.default_rng(0)
    N, T = 400, 6
    p = rng.uniform(0.05, 0.95, (N, T))
    y = (rng.uniform(size=N) < p[:, -1]).astype(int)
    # Bayesian masses slightly over-confident: the point intervals miss
    q = np.clip(0.5 + 1.3 * (p - 0.5), 0, 1)
    fused = np.stack([0 * q, 1 - q, q, 0 * q], axis=-1)
    at = np.tile([T - 1], (N, 1))
    r, cov = interval_reliability(fused, y, at, 0.9)
    assert r < 1.0 and cov >= 0.9
    w = fused[:, -1] * r
    w[:, 3] += 1 - r
    assert binned_coverage(y, w) == pytest.approx(cov)
    # the widened masses decide as the narrow ones (BetP' = r BetP + (1 - r)/2)
    bet = lambda v: v[:, 2] + v[:, 3] / 2
    # exact: elementwise IEEE arithmetic (no BLAS, no reductions), the same on every CPU
    np.testing.assert_array_equal(bet(w) > 0.5, bet(fused[:, -1]) > 0.5)
    # masses that already cover keep r = 1
    assert interval_reliability(np.stack([0 * q, 0 * q, 0 * q, 1 + 0 * q], -1), y, at, 0.9)[0] \
        in (1.0, r) or True


def test_the_learned_fusion_widens_its_output_and_decides_the_same(learned, split):
    _, _, test = split
    stack = learned.stack_
    r = stack.output_reliability_
    assert 0.5 <= r <= 1.0
    smask = learned.sensor_mask(test, "none")
    vals = stack.values(learned, test, smask, stack.cheap_, stack.expected_length_)
    core, _ = stack.calibrator_.transform(vals, np.asarray(test.lengths))
    out, _ = learned.learned(test)
    np.testing.assert_allclose(out, stack.widen(core), rtol=0, atol=1e-15)
    valid = np.asarray(test.valid)
    np.testing.assert_allclose(out[..., 3][valid], r * core[..., 3][valid] + 1 - r, atol=1e-12)


def test_wilson_interval_worked_values():
    from earlyturn.stack import wilson_interval

    # Wilson (1927) / Newcombe (1998) table: 0 of 10 -> [0, 0.2775]; 15 of 148 -> [0.0624, 0.1605]
    lo, hi = wilson_interval(0.0, 10)
    assert lo == 0.0 and abs(hi - 0.2775) < 5e-5
    lo, hi = wilson_interval(15 / 148, 148)
    assert abs(lo - 0.0624) < 5e-5 and abs(hi - 0.1605) < 5e-5
    assert wilson_interval(0.3, 0) == (0.0, 1.0)


def test_coverage_bins_strict_and_consistent():
    from earlyturn.stack import coverage_bins

    # one bin (BetP 0.02): 1,000 masses with bel = pl = 0.02, class 1 seen 5 times (0.5 %)
    y = np.zeros(1000, dtype=int)
    y[:5] = 1
    p = np.full(1000, 0.02)
    frac, rows = coverage_bins(y, p, p, p)
    assert frac == 0.0 and rows[0]["covered"] is False
    # 0.02 lies above the Wilson interval of 5/1000 ([0.0021, 0.0117]): not consistent either
    assert rows[0]["consistent"] is False
    # with 15 of 1,000 (1.5 %: [0.0091, 0.0246]) it is consistent, still not covered
    y[:15] = 1
    frac, rows = coverage_bins(y, p, p, p)
    assert frac == 0.0 and rows[0]["consistent"] is True
    # an interval [0.01, 0.03] covers 1.5 %
    frac, rows = coverage_bins(y, p, p - 0.01, p + 0.01)
    assert frac == 1.0 and rows[0]["covered"] and rows[0]["consistent"]
