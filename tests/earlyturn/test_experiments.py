"""Experiments: metrics from known predictions, bad input before training, scenarios, configs."""

from __future__ import annotations

import numpy as np
import pytest

from earlyturn import experiments as X
from earlyturn.configs import ConfigError, ModelConfig, budget, get_config
from predictors.evaluation import EvaluationError
from predictors.segments import Segments

TAUS = X.TAUS


def toy_segments(subjects=("a", "b", "c"), per_class=4, length=12, seed=0,
                 sensors=("myo", "kinect"), short=None) -> Segments:
    """Segments whose class shows in every sensor's channels (a rising ramp for class 1)."""
    rng = np.random.default_rng(seed)
    chans = [f"{s}.c{k}" for s in sensors for k in range(2)]
    sens = [s for s in sensors for _ in range(2)]
    n = len(subjects) * 2 * per_class
    X_ = np.full((n, length, len(chans)), np.nan, dtype=np.float32)
    lengths, y, subj = [], [], []
    i = 0
    for s in subjects:
        for label in (0, 1):
            for _ in range(per_class):
                L = int(rng.integers(length - 2, length + 1)) if short is None else short
                t = np.linspace(0, 1, L)[:, None]
                X_[i, :L] = (label * 2.0 * t + rng.normal(0, 0.3, (L, len(chans))))
                lengths.append(L)
                y.append(label)
                subj.append(s)
                i += 1
    return Segments(X=X_, lengths=lengths, y=y, subject=subj, trial=[0] * n,
                    instrument=["scalpel" if v else "" for v in y], channels=chans,
                    sensors=sens, frame_rate=20.0)


# --- metrics on known predictions ---------------------------------------------------------

def _f1(y, p):
    tp = int(((p == 1) & (y == 1)).sum())
    fp = int(((p == 1) & (y == 0)).sum())
    fn = int(((p == 0) & (y == 1)).sum())
    return 2 * tp / (2 * tp + fp + fn)


def _pof_poc(y, row, taus):
    ok = row == y
    pof = next((taus[k] for k in range(len(taus)) if ok[k]), 1.0)
    if not ok[-1]:
        return pof, 1.0
    k = len(taus) - 1
    while k > 0 and ok[k - 1]:
        k -= 1
    return pof, taus[k]


def test_summarize_matches_a_hand_computation_on_known_predictions():
    seg = toy_segments(subjects=("a", "b"), per_class=2)
    folds = X.check_segments(seg, TAUS)
    rng = np.random.default_rng(3)
    preds = {f.fold: rng.integers(0, 2, (len(f.test), len(TAUS))) for f in folds}
    # one never-correct row, one always-correct row
    y = np.asarray(seg.y)
    preds[0][0] = 1 - y[folds[0].test[0]]
    preds[0][1] = y[folds[0].test[1]]
    cfg = get_config("lstm")
    records = [{"config": "lstm", "fold": f.fold, "subject": f.test_group, "test": f.test,
                "predictions": {"none": preds[f.fold]}, "info": {}, "fit_seconds": 0.0}
               for f in folds]
    summ = X.summarize(seg, [cfg], folds, records, TAUS)
    entry = summ["configs"]["lstm"]["scenarios"]["none"]
    f1_folds, pof_folds, poc_folds = [], [], []
    for f in folds:
        yt, p = y[f.test], preds[f.fold]
        f1_folds.append([_f1(yt, p[:, k]) for k in range(len(TAUS))])
        pp = np.array([_pof_poc(yt[i], p[i], TAUS) for i in range(len(yt))])
        pof_folds.append(pp[:, 0].mean())
        poc_folds.append(pp[:, 1].mean())
    f1_folds = np.array(f1_folds)
    np.testing.assert_allclose(entry["f1"]["mean"], f1_folds.mean(0))
    np.testing.assert_allclose(entry["f1"]["se"], f1_folds.std(0, ddof=1) / np.sqrt(2))
    assert entry["pof"]["mean"] == pytest.approx(np.mean(pof_folds))
    assert entry["poc"]["mean"] == pytest.approx(np.mean(poc_folds))
    assert entry["poc"]["se"] == pytest.approx(np.std(poc_folds, ddof=1) / np.sqrt(2))
    assert [r["subject"] for r in entry["folds"]] == ["a", "b"]
    # never correct -> PoF = PoC = 1; always correct -> 0.1 and 0.1
    assert entry["folds"][0]["n_test"] == len(folds[0].test)
    assert summ["chance"]["uniform"]["pof"]["mean"] == pytest.approx(0.1998, abs=1e-4)


def test_at_taus_picks_the_prefix_frame():
    per_frame = np.arange(20).reshape(2, 10)
    got = X.at_taus(per_frame, np.array([10, 4]), (0.1, 0.5, 1.0))
    # L=10: frames 0, 4, 9; L=4: ceil(0.4)=1 -> 0, ceil(2)=2 -> 1, 3
    assert got.tolist() == [[0, 4, 9], [10, 11, 13]]


# --- bad input: a clear error before any training (fixture no_training: conftest.py) -------

def test_one_subject_is_refused_before_training(no_training):
    seg = toy_segments(subjects=("a",))
    with pytest.raises(EvaluationError, match="at least two groups"):
        X.evaluate_configs(seg, ["lstm"], n_jobs=1)


def test_class_missing_from_a_training_fold_is_refused(no_training):
    seg = toy_segments(subjects=("a", "b", "c"))
    keep = ~((np.asarray(seg.y) == 1) & (np.asarray(seg.subject) != "a"))
    with pytest.raises(EvaluationError, match="lacks class"):
        X.evaluate_configs(seg.subset(keep), ["fusion"], n_jobs=1)


def test_too_short_segments_are_refused(no_training):
    seg = toy_segments(short=5)
    with pytest.raises(EvaluationError, match="shorter than the smallest tau"):
        X.evaluate_configs(seg, ["dtw"], n_jobs=1)


def test_nan_channel_is_refused_by_the_segments_file():
    seg = toy_segments()
    arrays = {k: np.array(v) for k, v in seg.arrays().items()}
    arrays["X"][:, :, 1] = np.nan
    with pytest.raises(ValueError, match="X"):
        Segments(**{k: (v.item() if k == "frame_rate" else v) for k, v in arrays.items()})


def test_unknown_configuration_name_is_refused(no_training):
    with pytest.raises(ConfigError, match="'fusoin'"):
        X.evaluate_configs(toy_segments(), ["fusoin"], n_jobs=1)


def test_fusion_sources_the_file_lacks_are_refused(no_training):
    cfg = get_config("fusion", sources=("myo", "epoc"))
    with pytest.raises(X.ExperimentError, match=r"\['epoc'\].*\['myo', 'kinect'\]"):
        X.evaluate_configs(toy_segments(), [cfg], n_jobs=1)


def test_dropout_scenarios_not_for_dtw_and_only_sensor_not_for_single_models(no_training):
    with pytest.raises(X.ExperimentError, match="'dtw' is 'dtw'"):
        X.evaluate_configs(toy_segments(), ["dtw"], scenarios={"dtw": ["lost:myo"]}, n_jobs=1)
    with pytest.raises(X.ExperimentError, match="single-sensor result"):
        X.evaluate_configs(toy_segments(), ["lstm"], scenarios={"lstm": ["only:myo"]}, n_jobs=1)


def test_duplicate_configuration_names_are_refused(no_training):
    with pytest.raises(X.ExperimentError, match="unique names"):
        X.evaluate_configs(toy_segments(), ["lstm", "lstm"], n_jobs=1)


# --- scenarios -----------------------------------------------------------------------------

@pytest.mark.parametrize("name", ["none", "lost:myo", "only:kinect", "random:0.3"])
def test_scenario_names_parse(name):
    assert X.Scenario.parse(name).name == name


@pytest.mark.parametrize("name", ["lost", "random:1.5", "random:x", "gone:myo", "none:x"])
def test_bad_scenario_names_are_refused(name):
    with pytest.raises(X.ExperimentError, match=repr(name)):
        X.Scenario.parse(name)


@pytest.mark.parametrize("fraction", [0.1, 0.3, 0.5])
def test_random_dropout_drops_the_asked_fraction_reproducibly(fraction):
    a = X.random_dropout((300, 100, 3), fraction, seed=4)
    b = X.random_dropout((300, 100, 3), fraction, seed=4)
    assert a.shape == (300, 100, 3) and a.dtype == bool
    assert np.array_equal(a, b)
    assert a.mean() == pytest.approx(fraction, abs=0.03)
    # bursty: runs longer than independent draws would give
    runs = np.count_nonzero(np.diff(a.astype(int), axis=1) == 1)
    assert runs < 0.8 * fraction * (1 - fraction) * a[:, 1:].size


def test_dropout_scenarios_cover_experiment_4():
    sc = X.dropout_scenarios(["myo", "epoc"])
    assert sc == ("none", "lost:myo", "lost:epoc", "random:0.1", "random:0.3", "random:0.5",
                  "only:myo", "only:epoc")


# --- experiments and configurations ------------------------------------------------------

def test_experiment_configs_are_shared_and_budgeted():
    cfgs = X.experiment_configs(["feature_sets", "lstm_vs_dtw"], preset="test")
    names = [c.name for c in cfgs]
    assert len(names) == len(set(names))
    assert set(names) == set(X.EXPERIMENTS["feature_sets"]["configs"]) | set(
        X.EXPERIMENTS["lstm_vs_dtw"]["configs"])
    assert all(c.lstm.max_epochs == 2 for c in cfgs)
    with pytest.raises(X.ExperimentError, match="'exp5'"):
        X.experiment_configs(["exp5"])


def test_factor_levels_follow_the_paper():
    spec = X.EXPERIMENTS["lstm_vs_dtw"]["factor"]
    assert X.factor_level(spec, "lstm_te_30") == "LSTM"
    assert X.factor_level(spec, "dtw_raw") == "DTW"
    spec = X.EXPERIMENTS["feature_sets"]["factor"]
    assert X.factor_level(spec, "lstm_raw") == "raw"
    assert X.factor_level(spec, "lstm_bte_10") == "feature selection"


def test_model_kinds_and_labels():
    assert isinstance(X.make_model("fusion"), X.FusionModel)
    assert isinstance(X.make_model("lstm_raw"), X.LSTMModel)
    assert isinstance(X.make_model(budget(get_config("dtw"), "test")), X.DTWModel)
    assert get_config("fusion_paper").label == "fusion TE_10 + prev + context (true length)"
    assert get_config("fusion").label.startswith("learned fusion (lstm, logistic")
    assert isinstance(X.make_model("logistic"), X.PrefixModel)
    assert get_config("boosting").label == "boosting on prefix statistics"
    assert repr(X.make_model("dtw")) == "DTWModel('dtw', 'DTW TE_10')"


def test_model_config_round_trips_through_a_dict():
    cfg = budget(get_config("fusion", sources=("myo",)), "test")
    assert ModelConfig.from_dict(cfg.to_dict()) == cfg


def test_a_fold_run_in_the_callers_process_leaves_the_eknn_threads_as_they_were():
    import predictors.eknn as eknn

    seg = toy_segments(subjects=("a", "b", "c"), per_class=6, length=20, seed=2)
    before = eknn.SEARCH_THREADS
    eknn.SEARCH_THREADS = before + 3
    try:
        X.evaluate_configs(seg, [budget(get_config("logistic"), "test")], taus=(0.5, 1.0), n_jobs=1)
        assert eknn.SEARCH_THREADS == before + 3
    finally:
        eknn.SEARCH_THREADS = before
