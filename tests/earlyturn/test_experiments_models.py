"""The experiment models on tiny data: equivalences, persistence, the τ protocol."""

from __future__ import annotations

import json
from dataclasses import replace

import numpy as np
import pytest

from earlyturn import experiments as X
from earlyturn.configs import budget, get_config
from tests.earlyturn.test_experiments import toy_segments


def tiny(name, **kw):
    cfg = budget(get_config(name), "test")
    return replace(cfg, feature_set=kw.pop("feature_set", "te_2"), **kw)


@pytest.fixture(scope="module")
def split():
    seg = toy_segments(subjects=("a", "b", "c"), per_class=5, length=14, seed=2)
    subj = np.asarray(seg.subject)
    return seg.subset(subj != "c"), seg.subset(subj == "c")


@pytest.fixture(scope="module")
def fusion(split):
    train, _ = split
    return X.make_model(tiny("fusion_paper")).fit(train)


def test_predict_is_the_per_frame_decision_at_the_tau_prefix(fusion, split):
    _, test = split
    frames = fusion.predict_frames(test)
    assert frames.shape == test.X.shape[:2]
    assert (frames[~test.valid] == -1).all() and set(np.unique(frames[test.valid])) <= {0, 1}
    pred = fusion.predict(test, X.TAUS)
    idx = X.prefix_positions(test.lengths, X.TAUS)
    assert np.array_equal(pred, np.take_along_axis(frames, idx, axis=1))


def test_fusion_decision_is_the_pignistic_argmax_of_the_trace(fusion, split):
    _, test = split
    trace = fusion.run(test)
    bel = trace.belief("requesting")
    pl = trace.plausibility("requesting")
    betp = (bel + pl) / 2  # binary frame: BetP(requesting) = m(r) + m(Ω)/2
    frames = fusion.predict_frames(test)
    valid = test.valid
    # labels from other arithmetic (m(r) > m(o) vs BetP > 1/2): equal as no frame is a near-tie
    # (|BetP - 1/2| > 0.05 on this data), far beyond rounding
    assert np.array_equal(frames[valid], (betp[valid] > 0.5).astype(int))


def test_a_lost_sensor_equals_the_fusion_without_it(split):
    train, test = split
    both = X.make_model(tiny("fusion_te_10_context")).fit(train)
    kinect = X.make_model(tiny("fusion_te_10_context", sources=("kinect",))).fit(train)
    # labels: the masses agree to 1e-12 (below) and no decision is that close to a tie (> 3e-4)
    assert np.array_equal(both.predict_scenarios(test, X.TAUS, ["lost:myo"])["lost:myo"],
                          kinect.predict(test, X.TAUS))
    np.testing.assert_allclose(both.run(test, "lost:myo").fused.values,
                               kinect.run(test).fused.values, atol=1e-12)


def test_only_a_sensor_is_that_sensors_lstm_alone(fusion, split):
    _, test = split
    p = fusion.sources_["myo"].predict_proba(
        fusion.pipelines_["myo"].transform(test.select_sensor("myo").X, test.lengths),
        test.lengths)
    frames = fusion.predict_frames(test, "only:myo")
    # labels: |p(r) - p(o)| > 0.04 everywhere here, so rounding cannot flip one
    assert np.array_equal(frames[test.valid], np.argmax(p, axis=-1)[test.valid])


def test_random_dropout_is_seeded_and_covers_all_sensors(fusion, split):
    _, test = split
    a = fusion.sensor_mask(test, "random:0.3")
    assert np.array_equal(a, fusion.sensor_mask(test, "random:0.3"))
    assert a[test.valid].any(axis=0).all()
    assert a[~test.valid].all()  # padding is always dropped


def test_unknown_sensor_in_a_scenario_is_an_error(fusion, split):
    _, test = split
    with pytest.raises(X.ExperimentError, match="'epoc' is not one of"):
        fusion.predict_frames(test, "lost:epoc")


def test_saved_fusion_model_predicts_the_same(fusion, split, tmp_path):
    _, test = split
    fusion.save(tmp_path / "m", extra={"fold": 0})
    manifest = json.loads((tmp_path / "m" / "manifest.json").read_text())
    assert manifest["sensors"] == ["myo", "kinect"] and manifest["fold"] == 0
    assert manifest["channels"]["myo"] == ["myo.c0", "myo.c1"]
    back = X.load_fusion_model(tmp_path / "m")
    assert back.config == fusion.config
    # exact: the loaded model holds the same weights and runs the same code on the same shapes
    assert np.array_equal(back.predict(test, X.TAUS), fusion.predict(test, X.TAUS))


def test_loading_a_directory_without_a_manifest_is_a_clear_error(tmp_path):
    with pytest.raises(X.ExperimentError, match="no manifest.json"):
        X.load_fusion_model(tmp_path)
    (tmp_path / "manifest.json").write_text('{"format": "x"}')
    with pytest.raises(X.ExperimentError, match="earlyturn.models/1"):
        X.load_fusion_model(tmp_path)


def test_global_split_selection_gives_each_sensor_its_share(split):
    train, _ = split
    m = X.make_model(tiny("fusion_te_10", selection="global_split", feature_set="te_3"))
    m.fit(train)
    n = sum(len(v) for v in m.info_["features"].values())
    assert n == 3
    for s, feats in m.info_["features"].items():
        assert all(f.startswith(s + ".") for f in feats)


def test_lstm_model_fits_and_predicts_labels(split):
    train, test = split
    m = X.make_model(tiny("lstm")).fit(train)
    pred = m.predict(test, X.TAUS)
    assert pred.shape == (len(test.y), 10) and set(np.unique(pred)) <= {0, 1}
    assert len(m.info_["features"]) == 2 and 1 <= m.info_["epochs"]["epochs"] <= 2


def test_fusion_variants_share_one_fit_and_equal_separate_runs():
    seg = toy_segments(subjects=("a", "b"), per_class=4, length=12, seed=4)
    both = X.evaluate_configs(seg, [tiny("fusion_te_10"), tiny("fusion_te_10_context")], n_jobs=1)
    alone = X.evaluate_configs(seg, [tiny("fusion_te_10_context")], n_jobs=1)
    for fold in (0, 1):
        # exact: the shared fit is the same computation as the separate one (same seeds, shapes)
        assert np.array_equal(both["configs"]["fusion_te_10_context"]["predictions"][fold]["none"],
                              alone["configs"]["fusion_te_10_context"]["predictions"][fold]["none"])
    rows = both["configs"]["fusion_te_10"]["scenarios"]["none"]["folds"]
    assert rows[0]["info"]["epochs"] == both["configs"]["fusion_te_10_context"]["scenarios"][
        "none"]["folds"][0]["info"]["epochs"]
    assert "significance" in both and both["significance"]["blocks"] == ["fold", "tau"]
