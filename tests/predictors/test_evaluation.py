"""Early-prediction evaluation: τ prefixes, F1, PoF/PoC, earliness, chance, LOSO, cross_validate."""

from __future__ import annotations

import json
import math
import pickle

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from predictors.evaluation import (
    TAUS,
    CVResult,
    EvaluationError,
    NearestCentroid,
    accuracy_at_taus,
    chance_metrics,
    confusion_at_taus,
    cross_validate,
    early_decision,
    f1_at_taus,
    fold_metrics,
    loso_folds,
    mean_se,
    pof_poc,
    predictions_at_taus,
    prefix_index,
    summarize,
    validate_for_evaluation,
)
from predictors.segments import InvalidSegmentsError, Segments


def synthetic(n_subjects=3, per_class=4, l_min=10, l_max=16, c=2, seed=0, shift=1.5):
    """Class 1 drifts upwards on channel 0; subjects differ by an offset."""
    rng = np.random.default_rng(seed)
    rows = []
    for s in range(n_subjects):
        for label in (0, 1):
            for k in range(per_class):
                L = int(rng.integers(l_min, l_max + 1))
                x = rng.normal(scale=1.0, size=(L, c)) + 0.2 * s
                if label:
                    x[:, 0] += shift * np.linspace(0.3, 1.0, L)
                rows.append((x, L, label, f"sub-{s:02d}", k % 2))
    X = np.full((len(rows), l_max, c), np.nan, dtype=np.float32)
    for i, (x, L, *_rest) in enumerate(rows):
        X[i, :L] = x
    return Segments(X=X, lengths=[r[1] for r in rows], y=[r[2] for r in rows],
                    subject=[r[3] for r in rows], trial=[r[4] for r in rows],
                    instrument=["scalpel" if r[2] else "" for r in rows],
                    channels=[f"s{j}.c{j}" for j in range(c)],
                    sensors=[f"s{j}" for j in range(c)], frame_rate=20.0)


# -- prefix_index ------------------------------------------------------------------


def test_taus_are_the_papers():
    assert TAUS == (0.1, 0.2, 0.3, 0.4, 0.5, 0.6, 0.7, 0.8, 0.9, 1.0)


@pytest.mark.parametrize("L, expected", [
    (10, [0, 1, 2, 3, 4, 5, 6, 7, 8, 9]),          # exact tenths, despite 0.1 * 3 != 0.3
    (40, [3, 7, 11, 15, 19, 23, 27, 31, 35, 39]),
    (1, [0] * 10),
    (7, [0, 1, 2, 2, 3, 4, 4, 5, 6, 6]),            # ceil(0.7)=1, ceil(1.4)=2, ceil(2.1)=3, ...
    (15, [1, 2, 4, 5, 7, 8, 10, 11, 13, 14]),
])
def test_prefix_index_hand_cases(L, expected):
    assert prefix_index([L]).tolist() == [expected]


@given(st.lists(st.integers(1, 500), min_size=1, max_size=20),
       st.lists(st.floats(0.001, 1.0), min_size=1, max_size=12, unique=True))
def test_prefix_index_laws(lengths, taus):
    taus = sorted(taus)
    idx = prefix_index(lengths, taus)
    L = np.asarray(lengths)[:, None]
    t = np.asarray(taus)[None, :]
    assert idx.shape == (len(lengths), len(taus))
    assert (idx >= 0).all() and (idx <= L - 1).all()
    assert (np.diff(idx, axis=1) >= 0).all()
    seen = idx + 1  # frames seen: the least count covering τL, at least one
    assert (seen >= t * L - 1e-6).all()
    assert ((seen - 1 < t * L + 1e-6) | (seen == 1)).all()  # the least such count


@pytest.mark.parametrize("shape", [(), (3,), (2, 3)])
def test_prefix_index_over_batch_shapes(shape):
    rng = np.random.default_rng(0)
    lengths = rng.integers(1, 60, size=shape)
    idx = prefix_index(lengths)
    assert idx.shape == shape + (10,)
    flat = prefix_index(np.ravel(lengths))
    np.testing.assert_array_equal(idx.reshape(-1, 10), flat)


def test_prefix_index_errors():
    with pytest.raises(EvaluationError, match=r"'taus' parameter of prefix_index must lie in \(0, 1\]"):
        prefix_index([10], [0.0, 0.5])
    with pytest.raises(EvaluationError, match="strictly increasing"):
        prefix_index([10], [0.5, 0.5])
    with pytest.raises(EvaluationError, match="non-empty 1-D"):
        prefix_index([10], [])
    with pytest.raises(EvaluationError, match=r"'lengths' parameter of prefix_index must be >= 1; got 0"):
        prefix_index([10, 0])
    with pytest.raises(EvaluationError, match="must be an integer array; got shape \\(1,\\) and dtype float64"):
        prefix_index([1.5])
    with pytest.raises(EvaluationError, match="must be a 1-D integer array"):
        predictions_at_taus(np.zeros((1, 2, 3)), [[1]])


@pytest.mark.parametrize("rest", [(), (3,), (2, 3)])
def test_predictions_at_taus_equals_a_loop(rest):
    rng = np.random.default_rng(1)
    lengths = np.array([5, 12, 1, 9])
    per_frame = rng.normal(size=(4, 12) + rest)
    out = predictions_at_taus(per_frame, lengths)
    assert out.shape == (4, 10) + rest
    for i, L in enumerate(lengths):
        for k, tau in enumerate(TAUS):
            frame = max(1, math.ceil(tau * L - 1e-9)) - 1
            np.testing.assert_array_equal(out[i, k], per_frame[i, frame])


def test_predictions_at_taus_errors():
    with pytest.raises(EvaluationError, match=r"'per_frame' parameter .* shape \(N=2, L_max, ...\); got \(3, 4\)"):
        predictions_at_taus(np.zeros((3, 4)), [1, 2])
    with pytest.raises(EvaluationError, match="must be <= L_max=4; got 5"):
        predictions_at_taus(np.zeros((2, 4)), [1, 5])


# -- F1 ----------------------------------------------------------------------------


def test_f1_by_hand():
    y = [1, 1, 1, 0, 0]
    pred = np.array([[1, 0, 1],
                     [1, 0, 1],
                     [0, 0, 1],
                     [1, 0, 0],
                     [0, 0, 0]])
    # τ0: TP=2 FP=1 FN=1 -> P=2/3, R=2/3, F1=2/3; τ1: TP=0 FN=3 -> 0; τ2: TP=3 -> 1.
    np.testing.assert_allclose(f1_at_taus(y, pred), [2 / 3, 0.0, 1.0])
    c = confusion_at_taus(y, pred)
    assert c["tp"].tolist() == [2, 0, 3] and c["fp"].tolist() == [1, 0, 0]
    assert c["tn"].tolist() == [1, 2, 2] and c["fn"].tolist() == [1, 3, 0]
    np.testing.assert_allclose(accuracy_at_taus(y, pred), [3 / 5, 2 / 5, 1.0])


def test_f1_zero_division_and_positive_label():
    y = [0, 0, 0]
    pred = [[0, 1], [0, 0], [0, 0]]
    out = f1_at_taus(y, pred)
    assert math.isnan(out[0]) and out[1] == 0.0  # nothing to find, nothing claimed: undefined
    assert f1_at_taus(y, pred, zero_division=1.0)[0] == 1.0
    assert f1_at_taus([2, 0], [[2], [2]], positive=2).tolist() == [pytest.approx(2 / 3)]


@given(st.integers(1, 30).flatmap(lambda n: st.tuples(
    st.lists(st.integers(0, 1), min_size=n, max_size=n),
    st.lists(st.lists(st.integers(0, 1), min_size=3, max_size=3), min_size=n, max_size=n))))
def test_f1_equals_2pr_over_p_plus_r_where_defined(data):
    y, pred = np.array(data[0]), np.array(data[1])
    f1 = f1_at_taus(y, pred)
    for k in range(3):
        tp = int(((pred[:, k] == 1) & (y == 1)).sum())
        fp = int(((pred[:, k] == 1) & (y == 0)).sum())
        fn = int(((pred[:, k] == 0) & (y == 1)).sum())
        if tp > 0:
            p, r = tp / (tp + fp), tp / (tp + fn)
            assert f1[k] == pytest.approx(2 * p * r / (p + r))
        elif fp + fn > 0:
            assert f1[k] == 0.0
        else:
            assert math.isnan(f1[k])


def test_metric_input_errors():
    with pytest.raises(EvaluationError, match=r"'y_pred' parameter of f1_at_taus|'y_pred' parameter of confusion_at_taus"):
        f1_at_taus([1, 0], [[1], [0], [1]])
    with pytest.raises(EvaluationError, match="must hold class labels"):
        f1_at_taus([1, -1], [[1], [0]])
    with pytest.raises(EvaluationError, match="must hold class labels"):
        accuracy_at_taus([1, 0], [[0.5], [0.0]])
    with pytest.raises(EvaluationError, match=r"shape \(N=2, n_taus=10\); got \(2, 3\)"):
        pof_poc([1, 0], np.zeros((2, 3), int))


# -- PoF / PoC ---------------------------------------------------------------------


@pytest.mark.parametrize("seq, label, pof, poc", [
    ([0] * 10, 1, 1.0, 1.0),                               # never correct: 100 %
    ([1] * 10, 1, 0.1, 0.1),                               # always correct
    ([0, 1] * 5, 1, 0.2, 1.0),                             # flip-flop ending right -> confident only at the last τ
    ([1, 0] * 5, 1, 0.1, 1.0),                             # flip-flop ending wrong: never confident
    ([0, 0, 0, 1, 0, 1, 1, 1, 1, 1], 1, 0.4, 0.6),
    ([1, 1, 1, 1, 1, 1, 1, 1, 1, 0], 0, 1.0, 1.0),         # correct only at the last τ (label 0)
    ([0, 0, 0, 0, 0, 0, 0, 0, 0, 1], 1, 1.0, 1.0),
    ([1, 1, 0, 0, 0, 0, 0, 0, 0, 0], 0, 0.3, 0.3),
])
def test_pof_poc_hand_made(seq, label, pof, poc):
    got_pof, got_poc = pof_poc([label], [seq])
    assert got_pof.tolist() == [pytest.approx(pof)]
    assert got_poc.tolist() == [pytest.approx(poc)]


def test_pof_poc_batch_equals_one_by_one_and_paper_bound():
    rng = np.random.default_rng(3)
    y = rng.integers(0, 2, 50)
    pred = rng.integers(0, 2, (50, 10))
    pof, poc = pof_poc(y, pred)
    for i in range(50):
        a, b = pof_poc(y[i:i + 1], pred[i:i + 1])
        assert (a[0], b[0]) == (pof[i], poc[i])
    # The paper's worst case: balanced classes, always one label -> (0.1 + 1.0) / 2 = 0.55.
    y = np.array([0, 1] * 10)
    for constant in (0, 1):
        pf, pc = pof_poc(y, np.full((20, 10), constant))
        assert pf.mean() == pytest.approx(0.55) and pc.mean() == pytest.approx(0.55)


@given(st.lists(st.tuples(st.integers(0, 1), st.lists(st.integers(0, 1), min_size=10,
                                                      max_size=10)), min_size=1, max_size=20))
def test_pof_poc_laws(rows):
    y = np.array([r[0] for r in rows])
    pred = np.array([r[1] for r in rows])
    pof, poc = pof_poc(y, pred)
    assert (pof <= poc + 1e-12).all()
    assert np.isin(pof, TAUS).all() and np.isin(poc, TAUS).all()
    correct = pred == y[:, None]
    for i in range(len(y)):
        k = round(poc[i] * 10) - 1
        if correct[i, -1]:
            assert correct[i, k:].all() and (k == 0 or not correct[i, k - 1])
        else:
            assert poc[i] == 1.0


# -- earliness ---------------------------------------------------------------------


def test_early_decision_by_hand():
    taus = (0.25, 0.5, 0.75, 1.0)
    y = [1, 0, 1]
    pred = [[0, 1, 1, 1],   # v=2 commits at 0.75 with 1 (right)
            [0, 0, 1, 1],   # commits at 0.5 with 0 (right)
            [0, 1, 0, 1]]   # never two equal in a row: commits at the last τ with 1 (right)
    d = early_decision(y, pred, taus, consistency=2)
    assert d["tau"].tolist() == [0.75, 0.5, 1.0]
    assert d["label"].tolist() == [1, 0, 1]
    assert d["accuracy"] == 1.0
    assert d["earliness"] == pytest.approx(0.75)
    assert d["hm"] == pytest.approx(2 * 1.0 * 0.25 / 1.25)
    d1 = early_decision(y, pred, taus, consistency=1)
    assert d1["tau"].tolist() == [0.25] * 3 and d1["accuracy"] == pytest.approx(1 / 3)
    np.testing.assert_allclose(d1["accuracy_at_taus"], [1 / 3, 1.0, 1 / 3, 2 / 3])
    a, e = np.array([1 / 3, 1.0, 1 / 3, 2 / 3]), 1 - np.array(taus)
    np.testing.assert_allclose(d1["hm_at_taus"], 2 * a * e / (a + e))
    with pytest.raises(EvaluationError, match="'consistency' parameter of early_decision must be an integer >= 1; got 0"):
        early_decision(y, pred, taus, consistency=0)


# -- chance ------------------------------------------------------------------------


def test_chance_majority_by_hand():
    y = np.array([1, 1, 0, 0, 0])
    c = chance_metrics(y, train_y=[0, 0, 1], strategy="majority")
    assert c["f1"] == [0.0] * 10 and c["accuracy"] == [pytest.approx(0.6)] * 10
    assert c["pof"] == pytest.approx((3 * 0.1 + 2 * 1.0) / 5)
    c = chance_metrics(y, train_y=[1, 1, 0], strategy="majority")
    assert c["f1"][0] == pytest.approx(2 * 2 / (2 + 2 + 3))  # P=2/5, R=1
    pof, poc = pof_poc(y, np.ones((5, 10), int))
    assert c["pof"] == pytest.approx(pof.mean()) and c["poc"] == pytest.approx(poc.mean())


def test_chance_uniform_reproduces_the_papers_coin():
    c = chance_metrics([0, 1], [0, 1], strategy="uniform")
    expected = sum(0.1 * k * 0.5 ** k for k in range(1, 11)) + 0.5 ** 10
    assert c["pof"] == pytest.approx(expected) and round(c["pof"], 3) == 0.2


@pytest.mark.parametrize("strategy", ["stratified", "uniform"])
def test_chance_exact_equals_seeded_simulation(strategy):
    rng = np.random.default_rng(7)
    y = np.array([1] * 6 + [0] * 9)
    train_y = np.array([1] * 30 + [0] * 45)
    exact = chance_metrics(y, train_y, strategy=strategy)
    p = 0.4 if strategy == "stratified" else 0.5
    sims = 4000
    pred = (rng.random((sims, y.size, 10)) < p).astype(int)
    f1s, pofs, pocs = [], [], []
    for s in range(sims):
        f1s.append(f1_at_taus(y, pred[s])[0])
        pf, pc = pof_poc(y, pred[s])
        pofs.append(pf.mean())
        pocs.append(pc.mean())
    assert exact["f1"][0] == pytest.approx(np.mean(f1s), abs=0.01)
    assert exact["pof"] == pytest.approx(np.mean(pofs), abs=0.01)
    assert exact["poc"] == pytest.approx(np.mean(pocs), abs=0.01)
    assert exact["accuracy"][0] == pytest.approx((6 * p + 9 * (1 - p)) / 15)


def test_chance_errors():
    with pytest.raises(EvaluationError, match="'strategy' parameter of chance_metrics must be one of"):
        chance_metrics([0, 1], [0, 1], strategy="coin")
    with pytest.raises(EvaluationError, match="'train_y' non-empty"):
        chance_metrics([0, 1], [])


# -- folds and validation ----------------------------------------------------------


def test_loso_folds_partition():
    groups = np.array(["c", "a", "b", "a", "c", "c"])
    folds = loso_folds(groups)
    assert [f.test_group for f in folds] == ["a", "b", "c"]
    assert [f.fold for f in folds] == [0, 1, 2]
    all_test = np.concatenate([f.test for f in folds])
    assert sorted(all_test.tolist()) == list(range(6))
    for f in folds:
        assert set(f.train).isdisjoint(f.test)
        assert len(f.train) + len(f.test) == 6
        assert set(groups[f.test]) == {f.test_group}
        assert f.test_group not in set(groups[f.train])
    assert [f.test_group for f in loso_folds([3, 1, 2])] == [1, 2, 3]


def test_loso_needs_two_groups():
    with pytest.raises(EvaluationError, match=r"at least two groups; got only 'sub-01': no fold"):
        loso_folds(["sub-01"] * 4)
    with pytest.raises(EvaluationError, match="none"):
        loso_folds([])


def test_validate_one_subject():
    seg = synthetic(n_subjects=1)
    with pytest.raises(EvaluationError, match="at least two groups; got only 'sub-00'"):
        validate_for_evaluation(seg)


def test_validate_class_missing_from_a_training_fold():
    seg = synthetic(n_subjects=3)
    keep = ~((seg.y == 1) & (seg.subject != "sub-01"))
    with pytest.raises(EvaluationError,
                       match=r"training set of fold 1 \(leaving out subject 'sub-01'\) lacks class\(es\) \[1\]"):
        validate_for_evaluation(seg.subset(keep))


def test_validate_single_class():
    seg = synthetic()
    with pytest.raises(EvaluationError, match=r"at least two classes in 'y'; got only \[0\]"):
        validate_for_evaluation(seg.subset(seg.y == 0))


def test_validate_short_segments():
    seg = synthetic(l_min=5, l_max=12, seed=2)
    short = np.flatnonzero(seg.lengths < 10)
    assert short.size
    with pytest.raises(EvaluationError, match=r"shorter than the smallest tau allows: tau=0.1 needs L >= 10"):
        validate_for_evaluation(seg)
    validate_for_evaluation(seg, min_length=1)
    validate_for_evaluation(seg, taus=(0.2, 0.6, 1.0), min_length=None)  # 1/0.2 = 5 frames
    validate_for_evaluation(seg.subset(seg.lengths >= 10))


def test_validate_nan_channel_file(tmp_path):
    seg = synthetic()
    arrays = {k: np.array(v) for k, v in seg.arrays().items()}
    arrays["X"][:, :, 1] = np.nan
    path = tmp_path / "nan.npz"
    with open(path, "wb") as fh:
        np.savez(fh, **arrays)
    with pytest.raises(InvalidSegmentsError, match=r"nan.npz': key 'X'.*\['s1.c1'\] non-finite \(NaN\)"):
        validate_for_evaluation(path)
    with pytest.raises(InvalidSegmentsError, match="nan.npz'"):
        cross_validate(NearestCentroid, path)


def test_validate_other_errors():
    seg = synthetic()
    with pytest.raises(EvaluationError, match="'column' parameter of validate_for_evaluation"):
        validate_for_evaluation(seg, column="colour")
    with pytest.raises(EvaluationError, match="'taus' parameter of validate_for_evaluation"):
        validate_for_evaluation(seg, taus=(0.5, 1.5))
    with pytest.raises(EvaluationError, match="must be a Segments or a path; got list"):
        validate_for_evaluation([1, 2])
    folds = validate_for_evaluation(seg, column="trial")
    assert [f.test_group for f in folds] == [0, 1]


# -- cross-validation --------------------------------------------------------------


class Fixed:
    """Predicts a given label per segment (by the segment's first value), for hand checks."""

    def __init__(self, table):
        self.table = table

    def fit(self, train):
        self.fitted_on = set(train.subject.tolist())

    def predict(self, test, taus):
        return np.array([self.table[float(x)] for x in test.X[:, 0, 0]])


class BadShape:
    def fit(self, train):
        pass

    def predict(self, test, taus):
        return np.zeros((len(test), len(taus) + 1), int)


class BadLabels(BadShape):
    def predict(self, test, taus):
        return np.full((len(test), len(taus)), 7)


def test_cross_validate_metrics_match_a_hand_computation():
    seg = synthetic()
    rng = np.random.default_rng(11)
    table = {float(x): rng.integers(0, 2, 10) for x in seg.X[:, 0, 0]}
    result = cross_validate(lambda: Fixed(table), seg)
    assert isinstance(result, CVResult) and len(result.folds) == 3
    f1_rows, pof_rows = [], []
    for fold, subject in zip(result.folds, ["sub-00", "sub-01", "sub-02"]):
        idx = np.flatnonzero(seg.subject == subject)
        assert fold.test_group == subject and fold.test_index.tolist() == idx.tolist()
        pred = np.array([table[float(x)] for x in seg.X[idx, 0, 0]])
        np.testing.assert_array_equal(fold.predictions, pred)
        y = seg.y[idx]
        f1 = []
        for k in range(10):
            tp = int(((pred[:, k] == 1) & (y == 1)).sum())
            fp = int(((pred[:, k] == 1) & (y == 0)).sum())
            fn = int(((pred[:, k] == 0) & (y == 1)).sum())
            f1.append(2 * tp / (2 * tp + fp + fn))
        assert fold.metrics["f1"] == pytest.approx(f1)
        f1_rows.append(f1)
        pofs = []
        for i in range(len(idx)):
            hits = [k for k in range(10) if pred[i, k] == y[i]]
            pofs.append(TAUS[hits[0]] if hits else 1.0)
        assert fold.metrics["pof"] == pytest.approx(np.mean(pofs))
        pof_rows.append(np.mean(pofs))
    summary = result.summary()
    f1_rows = np.array(f1_rows)
    assert summary["f1"]["mean"] == pytest.approx(f1_rows.mean(0).tolist())
    assert summary["f1"]["se"] == pytest.approx((f1_rows.std(0, ddof=1) / np.sqrt(3)).tolist())
    assert summary["pof"]["mean"] == pytest.approx(np.mean(pof_rows))
    assert summary["pooled"]["pof"] == pytest.approx(np.mean(pof_rows))  # equal fold sizes
    np.testing.assert_array_equal(result.predictions(len(seg)),
                                  np.array([table[float(x)] for x in seg.X[:, 0, 0]]))


def test_cross_validate_trains_on_the_other_subjects_only():
    seg = synthetic(n_subjects=4)
    seen = []

    class Spy(NearestCentroid):
        def fit(self, train):
            seen.append(set(train.subject.tolist()))
            return super().fit(train)

    result = cross_validate(Spy, seg)
    subjects = {"sub-00", "sub-01", "sub-02", "sub-03"}
    assert [subjects - s for s in seen] == [{f.test_group} for f in result.folds]


def test_cross_validate_learns_something_and_records_are_clean():
    seg = synthetic(n_subjects=4, per_class=6, shift=3.0)
    result = cross_validate(NearestCentroid(), seg)  # a model with clone()
    s = result.summary()
    assert s["f1"]["mean"][-1] > 0.8 > s["chance"]["stratified"]["f1"]["mean"][-1]
    assert s["poc"]["mean"] < s["chance"]["uniform"]["poc"]["mean"]
    text = json.dumps(result.to_dict(), allow_nan=False)
    back = json.loads(text)
    assert back["taus"] == list(TAUS) and len(back["folds"]) == 4
    assert back["folds"][0]["predictions"] == result.folds[0].predictions.tolist()
    clone = pickle.loads(pickle.dumps(result))
    assert clone.to_dict() == result.to_dict()
    assert set(s) >= {"f1", "pof", "poc", "accuracy", "earliness", "early_hm", "chance", "pooled"}
    assert "FoldResult(0, test_group='sub-00'" in repr(result.folds[0])


def test_cross_validate_progress_callback_and_bar(capsys):
    calls = []
    cross_validate(NearestCentroid, synthetic(), progress=lambda d, t: calls.append((d, t)))
    assert calls == [(1, 3), (2, 3), (3, 3)]
    bar = cross_validate(NearestCentroid, synthetic(), progress=True)
    assert len(bar.folds) == 3
    assert "3 folds" in capsys.readouterr().out


def test_cross_validate_model_errors():
    seg = synthetic()
    with pytest.raises(EvaluationError, match=r"BadShape.predict \(fold 0\) must return labels of shape \(N_test=8, n_taus=10\); got shape \(8, 11\)"):
        cross_validate(BadShape, seg)
    with pytest.raises(EvaluationError, match=r"returned labels \[7\] that are not classes"):
        cross_validate(BadLabels, seg)
    with pytest.raises(EvaluationError, match="'make_model' parameter of cross_validate"):
        cross_validate(42, seg)
    with pytest.raises(EvaluationError, match="'backend' parameter of cross_validate"):
        cross_validate(NearestCentroid, seg, backend="spark")


def test_cross_validate_validates_before_building_a_model():
    built = []

    def make():
        built.append(1)
        return NearestCentroid()

    with pytest.raises(EvaluationError):
        cross_validate(make, synthetic(n_subjects=1))
    assert built == []


def test_mean_se_ignores_nan():
    mean, se, n = mean_se([[1.0, np.nan], [3.0, 2.0], [5.0, np.nan]])
    assert mean.tolist() == [3.0, 2.0] and n.tolist() == [3, 1]
    assert se[0] == pytest.approx(2.0 / np.sqrt(3)) and math.isnan(se[1])


def test_fold_metrics_by_class_and_summarize_errors():
    m = fold_metrics([1, 0], [[1] * 10, [1] * 10])
    assert m["pof_by_class"] == {0: 1.0, 1: pytest.approx(0.1)}
    assert m["n_by_class"] == {0: 1, 1: 1}
    with pytest.raises(EvaluationError, match="at least one fold"):
        summarize([])


@settings(max_examples=20, deadline=None)
@given(st.integers(0, 2**16))
def test_nearest_centroid_prediction_is_causal(seed):
    seg = synthetic(seed=seed % 7)
    model = NearestCentroid().fit(seg)
    per_frame = model.per_frame(seg)
    # Changing frames after t does not change the label at t.
    arrays = {k: np.array(v) for k, v in seg.arrays().items()}
    t = 4
    valid_after = seg.valid[:, t + 1:]
    arrays["X"][:, t + 1:][valid_after] += 100.0
    changed = model.per_frame(Segments(**arrays))
    # exact: the same shapes; cumsum runs in time order, so frames after t cannot reach frame t
    np.testing.assert_array_equal(changed[:, : t + 1], per_frame[:, : t + 1])


class WithScores(NearestCentroid):
    def scores(self, test, taus):
        x = np.nan_to_num(test.X[:, :, 0].astype(float))
        running = np.cumsum(x, axis=1) / np.arange(1, x.shape[1] + 1)
        return predictions_at_taus(running, test.lengths, taus)


def test_scores_are_kept_and_pooled_weights_by_fold_size():
    seg = synthetic(n_subjects=3)
    seg = seg.subset(np.flatnonzero((seg.subject != "sub-02") | (np.arange(len(seg)) % 4 == 0)))
    result = cross_validate(WithScores, seg, column="subject")
    sizes = [len(f.y_true) for f in result.folds]
    assert sizes[0] != sizes[2]
    for f in result.folds:
        assert f.scores.shape == (len(f.y_true), 10)
        assert len(f.to_dict()["scores"]) == len(f.y_true)
    s = result.summary()
    pofs = np.array([f.metrics["pof"] for f in result.folds])
    assert s["pof"]["mean"] == pytest.approx(pofs.mean())
    assert s["pooled"]["pof"] == pytest.approx((pofs * sizes).sum() / sum(sizes))
    assert result.f1_matrix().shape == (3, 10)
    assert s["f1"]["mean"] == pytest.approx(np.nanmean(result.f1_matrix(), axis=0).tolist())


class BadScores(NearestCentroid):
    def scores(self, test, taus):
        return np.zeros((len(test), 2))


def test_bad_scores_shape():
    with pytest.raises(EvaluationError, match=r"BadScores.scores \(fold 0\) must return shape"):
        cross_validate(BadScores, synthetic())
