"""Block ANOVA and Tukey's HSD against published textbook examples and scipy."""

from __future__ import annotations

import json

import numpy as np
import pytest
from scipy import stats

from predictors.stats import (
    StatsInputError,
    block_anova,
    compare_methods,
    fold_summary_anova,
    long_table,
    tukey_hsd,
)

# Montgomery, Design and Analysis of Experiments, Example 4.1 (vascular graft):
# extrusion pressure (treatment) x batch of resin (block), randomized complete block design.
GRAFT = {8500: [90.3, 89.2, 98.2, 93.9, 87.4, 97.9],
         8700: [92.5, 89.5, 90.6, 94.7, 87.0, 95.8],
         8900: [85.5, 90.8, 89.6, 86.2, 88.0, 93.4],
         9100: [82.5, 89.5, 85.6, 87.4, 78.9, 90.7]}

# Montgomery, Example 3.1 (plasma etch rate by RF power), one-way.
ETCH = {160: [575, 542, 530, 539, 570], 180: [565, 593, 590, 579, 610],
        200: [600, 651, 610, 637, 629], 220: [725, 700, 715, 685, 710]}

# Montgomery, Example 4.3 (rocket propellant): formulation (Latin letter) x batch x operator.
PROPELLANT = [["A24", "B20", "C19", "D24", "E24"],
              ["B17", "C24", "D30", "E27", "A36"],
              ["C18", "D38", "E26", "A27", "B21"],
              ["D26", "E31", "A26", "B23", "C22"],
              ["E22", "A30", "B20", "C29", "D31"]]


# Field, Discovering Statistics Using SPSS (3rd ed., 2009), the repeated-measures "Bushtucker"
# example: 8 participants (blocks) x 4 foods (treatment), seconds to retch. Field reports
# F(3, 21) = 3.79, p = .026; Mauchly W = .136, chi2(5) = 11.41; Greenhouse-Geisser
# epsilon = .533, p = .063; Huynh-Feldt epsilon = .666, p = .048.
BUSHTUCKER = {"stick insect": [8, 9, 6, 5, 8, 7, 10, 12],
              "kangaroo testicle": [7, 5, 2, 3, 4, 5, 2, 6],
              "fish eye": [1, 2, 3, 1, 5, 6, 7, 8],
              "witchetty grub": [6, 5, 8, 9, 8, 7, 2, 1]}


def graft_table(order=None):
    rows = [(x, p, b) for p, v in GRAFT.items() for b, x in enumerate(v)]
    if order is not None:
        rows = [rows[i] for i in order]
    return {"y": np.array([r[0] for r in rows]), "pressure": np.array([r[1] for r in rows]),
            "batch": np.array([r[2] for r in rows])}


def test_rcbd_matches_montgomery_example_4_1():
    res = block_anova(graft_table(), response="y", treatment="pressure", blocks=["batch"])
    assert res["pressure"].df == 3 and res["batch"].df == 5 and res.df_error == 15
    assert res["pressure"].ss == pytest.approx(178.17, abs=0.01)
    assert res["batch"].ss == pytest.approx(192.25, abs=0.01)
    assert res["Error"].ss == pytest.approx(109.89, abs=0.01)
    assert res["Total"].ss == pytest.approx(480.31, abs=0.01)
    assert res.mse == pytest.approx(7.33, abs=0.005)
    assert res["pressure"].f == pytest.approx(8.11, abs=0.005)
    assert res.p == pytest.approx(0.0019, abs=0.0001)


def test_tukey_matches_montgomery_example_4_1():
    res = block_anova(graft_table(), response="y", treatment="pressure", blocks=["batch"])
    tk = tukey_hsd(anova=res)
    assert tk.means == pytest.approx([92.82, 91.68, 88.92, 85.77], abs=0.005)
    # Montgomery: T_0.05 = q_0.05(4, 15) sqrt(MSE / b) = 4.08 sqrt(7.33 / 6) = 4.51.
    half = tk.pair(8500, 9100).high - tk.pair(8500, 9100).diff
    assert half == pytest.approx(4.51, abs=0.01)
    significant = {(p.a, p.b) for p in tk.pairs if p.reject}
    assert significant == {(8500, 9100), (8700, 9100)}
    assert tk.pair(8500, 9100).diff == pytest.approx(7.05, abs=0.005)
    assert tk.pair(9100, 8500).diff == pytest.approx(-7.05, abs=0.005)


def test_two_blocking_factors_match_montgomery_latin_square():
    data = {"y": [], "formulation": [], "batch": [], "operator": []}
    for i, row in enumerate(PROPELLANT):
        for j, cell in enumerate(row):
            data["y"].append(float(cell[1:]))
            data["formulation"].append(cell[0])
            data["batch"].append(i)
            data["operator"].append(j)
    res = block_anova(data, response="y", treatment="formulation", blocks=["batch", "operator"])
    assert [res[s].ss for s in ("formulation", "batch", "operator", "Error", "Total")] == \
        pytest.approx([330.0, 68.0, 150.0, 128.0, 676.0])
    assert res["formulation"].f == pytest.approx(7.73, abs=0.005)
    assert res.p == pytest.approx(0.0025, abs=0.0001)
    assert res.df_error == 12


def one_way(groups):
    return {"y": np.concatenate([np.asarray(v, float) for v in groups.values()]),
            "g": np.concatenate([[k] * len(v) for k, v in groups.items()])}


def test_one_way_matches_montgomery_and_scipy():
    res = block_anova(one_way(ETCH), response="y", treatment="g", blocks=())
    assert res["g"].ss == pytest.approx(66870.55)
    assert res["Error"].ss == pytest.approx(5339.20)
    assert res["g"].f == pytest.approx(66.80, abs=0.01)
    f, p = stats.f_oneway(*ETCH.values())
    assert res["g"].f == pytest.approx(f) and res.p == pytest.approx(p)


@pytest.mark.parametrize("groups", [
    ETCH,
    {"a": [1.0, 2.1, 2.9, 4.2], "b": [2.5, 3.1, 3.3], "c": [5.0, 4.1, 6.2, 5.5, 4.9]},  # unequal n
])
def test_tukey_one_way_equals_scipy(groups):
    mine = tukey_hsd(one_way(groups), response="y", treatment="g", alpha=0.05)
    ref = stats.tukey_hsd(*groups.values())
    ci = ref.confidence_interval(confidence_level=0.95)
    keys = list(groups)
    for i in range(len(keys)):
        for j in range(i + 1, len(keys)):
            p = mine.pair(keys[i], keys[j])
            assert p.diff == pytest.approx(ref.statistic[i, j])
            assert p.p == pytest.approx(ref.pvalue[i, j], rel=1e-6, abs=1e-9)
            assert p.low == pytest.approx(ci.low[i, j]) and p.high == pytest.approx(ci.high[i, j])


def test_type_one_and_two_agree_when_balanced_and_differ_when_not():
    a = block_anova(graft_table(), "y", "pressure", ["batch"], ss_type=1)
    b = block_anova(graft_table(), "y", "pressure", ["batch"], ss_type=2)
    assert a["pressure"].ss == pytest.approx(b["pressure"].ss)
    data = graft_table()
    keep = np.ones(24, bool)
    keep[[0, 7, 13]] = False  # unbalanced now
    sub = {k: v[keep] for k, v in data.items()}
    t1 = block_anova(sub, "y", "pressure", ["batch"], ss_type=1)
    t2 = block_anova(sub, "y", "pressure", ["batch"], ss_type=2)
    assert t1["pressure"].ss != pytest.approx(t2["pressure"].ss)
    # Type I sums of squares add up to the model sum of squares.
    total_model = t1["Total"].ss - t1["Error"].ss
    assert t1["pressure"].ss + t1["batch"].ss == pytest.approx(total_model)
    # Type II of the last term equals type I of the last term.
    assert t2["batch"].ss == pytest.approx(t1["batch"].ss)


def test_row_order_does_not_matter():
    rng = np.random.default_rng(0)
    res = block_anova(graft_table(rng.permutation(24)), "y", "pressure", ["batch"])
    assert res["pressure"].f == pytest.approx(8.11, abs=0.005)


def test_two_methods_with_fold_blocks_is_the_paired_t_test():
    rng = np.random.default_rng(5)
    a, b = rng.normal(0.7, 0.05, 12), rng.normal(0.75, 0.05, 12)
    data = {"f1": np.r_[a, b], "method": ["a"] * 12 + ["b"] * 12, "fold": np.r_[range(12), range(12)]}
    res = block_anova(data, blocks=["fold"])
    t, p = stats.ttest_rel(a, b)
    assert res["method"].f == pytest.approx(t ** 2) and res.p == pytest.approx(p)
    tk = tukey_hsd(anova=res)
    assert tk.pairs[0].p == pytest.approx(p, rel=1e-5)  # k = 2: Tukey's test is the t-test


def test_compare_methods_paper_design():
    rng = np.random.default_rng(1)
    taus = np.round(np.arange(1, 11) / 10, 1)
    base = 0.6 + 0.3 * taus[None, :] + rng.normal(0, 0.03, (12, 1))  # fold effects
    values = {"dtw": base + rng.normal(0, 0.02, base.shape),
              "lstm": base + 0.05 + rng.normal(0, 0.02, base.shape),
              "fusion": base + 0.06 + rng.normal(0, 0.02, base.shape)}
    out = compare_methods(values, taus)
    anova, tk = out["anova"], out["tukey"]
    assert anova.blocks == ("fold", "tau") and anova.n == 3 * 12 * 10
    assert anova["method"].df == 2 and anova["fold"].df == 11 and anova["tau"].df == 9
    assert anova.df_error == 360 - 1 - 2 - 11 - 9
    assert anova.p < 1e-6
    assert tk.pair("dtw", "lstm").reject and tk.pair("dtw", "fusion").reject
    assert tk.means == pytest.approx([values[m].mean() for m in tk.levels])
    json.dumps(anova.to_dict()) and json.dumps(tk.to_dict())
    assert anova.to_markdown().splitlines()[0] == "| source | df | SS | MS | F | p |"
    assert "| dtw | fusion |" in tk.to_markdown()
    assert repr(anova).startswith("AnovaResult(f1 ~ method + fold + tau, F(2, 337)=")


def test_long_table_layout_and_errors():
    t = long_table({"a": [[1, 2], [3, 4]], "b": [[5, 6], [7, 8]]}, (0.5, 1.0))
    assert t["fold"].tolist() == [0, 0, 1, 1, 0, 0, 1, 1]
    assert t["f1"].tolist() == [1, 2, 3, 4, 5, 6, 7, 8]
    with pytest.raises(StatsInputError, match=r"values of 'a' must have shape \(R, n_taus=3\)"):
        long_table({"a": [[1, 2]]}, (0.1, 0.5, 1.0))
    with pytest.raises(StatsInputError, match="same folds"):
        long_table({"a": [[1, 2]], "b": [[1, 2], [3, 4]]}, (0.5, 1.0))


def test_bad_input_errors():
    data = graft_table()
    with pytest.raises(StatsInputError, match=r"column 'colour' is not in 'data'"):
        block_anova(data, "y", "colour", ["batch"])
    with pytest.raises(StatsInputError, match="'ss_type' parameter of block_anova must be 1 or 2; got 3"):
        block_anova(data, "y", "pressure", ["batch"], ss_type=3)
    bad = dict(data, y=np.where(np.arange(24) == 4, np.nan, data["y"]))
    with pytest.raises(StatsInputError, match="response 'y' must be finite; got nan at row 4"):
        block_anova(bad, "y", "pressure", ["batch"])
    with pytest.raises(StatsInputError, match="factor 'pressure' must have at least two levels"):
        block_anova(dict(data, pressure=np.zeros(24)), "y", "pressure", ["batch"])
    with pytest.raises(StatsInputError, match="no degrees of freedom left for the error"):
        block_anova({k: v[::6] for k, v in data.items()} | {"batch": np.arange(4)},
                    "y", "pressure", ["batch"])
    with pytest.raises(StatsInputError, match="has 3 rows, the others 24"):
        block_anova(dict(data, batch=[1, 2, 3]), "y", "pressure", ["batch"])
    with pytest.raises(StatsInputError, match="must be distinct"):
        block_anova(data, "y", "pressure", ["pressure"])
    with pytest.raises(StatsInputError, match="must be a mapping"):
        block_anova([1, 2], "y", "pressure")
    with pytest.raises(StatsInputError, match="'alpha' parameter of tukey_hsd"):
        tukey_hsd(data, "y", "pressure", alpha=1.5)
    with pytest.raises(StatsInputError, match="needs 'data' or 'anova'"):
        tukey_hsd()


def test_compare_methods_drops_undefined_f1_and_takes_extra_blocks():
    rng = np.random.default_rng(2)
    taus = (0.5, 1.0)
    values = {"a": rng.normal(0.7, 0.05, (6, 2)), "b": rng.normal(0.8, 0.05, (6, 2))}
    values["a"][2, 0] = np.nan
    out = compare_methods(values, taus)
    assert out["n_dropped"] == 1 and out["anova"].n == 23
    with pytest.raises(StatsInputError, match="must be finite"):
        compare_methods(values, taus, dropna=False)
    values["a"][2, 0] = 0.7
    fs = np.tile(["raw", "raw", "te", "te"] * 3, 2)
    out = compare_methods(values, taus, extra_blocks={"feature_set": fs})
    assert out["anova"].blocks == ("fold", "tau", "feature_set")
    with pytest.raises(StatsInputError, match="extra block 'fs' must have one value per row"):
        compare_methods(values, taus, extra_blocks={"fs": fs[:3]})


# --------------------------------------------------------------------- fold summaries


def test_fold_summary_matches_field_repeated_measures_example():
    out = fold_summary_anova(BUSHTUCKER, folds=[f"p{i}" for i in range(1, 9)], response="time")
    a = out["anova"]
    assert a["method"].df == 3 and a.df_error == 21 and a["fold"].df == 7
    assert a["method"].ss == pytest.approx(83.125) and a["Error"].ss == pytest.approx(153.375)
    assert a["method"].f == pytest.approx(3.79, abs=0.005)
    assert out["p"] == pytest.approx(0.026, abs=0.0005) and out["p"] == a.p
    sph = out["sphericity"]
    assert sph["epsilon_gg"] == pytest.approx(0.533, abs=0.0005)
    assert sph["p_gg"] == pytest.approx(0.063, abs=0.0005) and out["p_gg"] == sph["p_gg"]
    assert sph["epsilon_hf"] == pytest.approx(0.666, abs=0.0005)
    assert sph["p_hf"] == pytest.approx(0.048, abs=0.0005)
    assert sph["mauchly_w"] == pytest.approx(0.136, abs=0.0005)
    assert sph["mauchly_chi2"] == pytest.approx(11.41, abs=0.005) and sph["mauchly_df"] == 5
    assert sph["mauchly_p"] == pytest.approx(stats.chi2.sf(sph["mauchly_chi2"], 5))
    assert out["folds"] == [f"p{i}" for i in range(1, 9)] and out["folds_left_out"] == []
    assert out["n_taus"] is None
    json.dumps(sph) and json.dumps(a.to_dict()) and json.dumps(out["tukey"].to_dict())


def test_fold_summary_epsilon_equals_the_eigenvalue_form():
    # Box's epsilon from the eigenvalues of the double-centred covariance matrix, an
    # independent formula for what the contrasts compute.
    rng = np.random.default_rng(3)
    y = rng.normal(size=(12, 5)) @ rng.normal(size=(5, 5))  # 12 folds, 5 configurations
    out = fold_summary_anova({f"c{j}": y[:, j] for j in range(5)})
    s = np.cov(y, rowvar=False)
    h = np.eye(5) - 1 / 5
    lam = np.linalg.eigvalsh(h @ s @ h)
    assert out["sphericity"]["epsilon_gg"] == pytest.approx(lam.sum() ** 2 / (4 * (lam ** 2).sum()))
    assert 1 / 4 <= out["sphericity"]["epsilon_gg"] <= 1


def test_fold_summary_is_the_block_anova_of_the_fold_table():
    # Montgomery's example 4.1 with the batches as folds: the RCBD of test_rcbd_..., and Tukey.
    out = fold_summary_anova(GRAFT)
    ref = block_anova(graft_table(), response="y", treatment="pressure", blocks=["batch"])
    a = out["anova"]
    assert a["method"].f == pytest.approx(ref["pressure"].f) and a.p == pytest.approx(ref.p)
    assert a.mse == pytest.approx(ref.mse) and a.df_error == ref.df_error == 15
    tk = out["tukey"]
    assert tk.means == pytest.approx([92.82, 91.68, 88.92, 85.77], abs=0.005)
    assert {(p.a, p.b) for p in tk.pairs if p.reject} == {(8500, 9100), (8700, 9100)}
    assert out["summary"][8500].tolist() == GRAFT[8500]


def test_fold_summary_of_two_configurations_is_the_paired_t_test():
    rng = np.random.default_rng(5)
    a, b = rng.normal(0.7, 0.05, 12), rng.normal(0.75, 0.05, 12)
    out = fold_summary_anova({"a": a, "b": b})
    t, p = stats.ttest_rel(a, b)
    assert out["anova"]["method"].f == pytest.approx(t ** 2) and out["p"] == pytest.approx(p)
    assert out["sphericity"]["epsilon_gg"] == pytest.approx(1.0)
    assert out["p_gg"] == pytest.approx(p) and out["sphericity"]["mauchly_w"] is None


def test_fold_summary_averages_the_common_taus_and_leaves_out_incomplete_folds():
    nan = np.nan
    a = np.array([[0.2, 0.4, 0.6], [0.1, nan, 0.5], [nan, nan, nan], [0.3, 0.3, 0.9]])
    b = np.array([[0.4, 0.4, 0.7], [0.2, 0.3, 0.6], [0.5, 0.5, 0.5], [nan, 0.6, 0.6]])
    c = np.array([[0.1, 0.2, 0.3], [0.3, 0.3, 0.3], [0.4, 0.4, 0.4], [0.5, 0.5, 0.8]])
    out = fold_summary_anova({"a": a, "b": b, "c": c}, folds=["s1", "s2", "s3", "s4"])
    # fold s2: tau 2 is undefined for a, so every configuration is averaged over taus 1 and 3;
    # fold s3: a has no tau at all, so s3 is left out; fold s4: taus 2 and 3 for everyone
    assert out["folds"] == ["s1", "s2", "s4"] and out["folds_left_out"] == ["s3"]
    assert out["n_taus"] == [3, 2, 2]
    assert out["summary"]["a"] == pytest.approx([0.4, 0.3, 0.6])
    assert out["summary"]["b"] == pytest.approx([0.5, 0.4, 0.6])
    assert out["summary"]["c"] == pytest.approx([0.2, 0.3, 0.65])
    assert out["anova"].n == 9 and out["anova"].df_error == 4
    with pytest.raises(StatsInputError, match=r"summary of 'a' in fold 's3' is not finite"):
        fold_summary_anova({"a": a, "b": b, "c": c}, folds=["s1", "s2", "s3", "s4"], dropna=False)


def test_fold_summary_does_not_count_the_taus_of_a_fold_as_independent():
    # The ten tau of a fold are nearly the same number (prefixes of the same segments, the same
    # models): the per-tau table multiplies the error degrees of freedom by ten and makes a
    # difference that the folds do not support look overwhelming.
    rng = np.random.default_rng(11)
    taus = np.round(np.arange(1, 11) / 10, 1)
    folds = 6
    fold_effect = rng.normal(0, 0.05, (folds, 1))
    diff = np.array([[0.05], [-0.02], [0.04], [-0.01], [0.03], [0.0]])  # varies over folds
    a = 0.6 + 0.2 * taus + fold_effect + rng.normal(0, 0.001, (folds, 10))
    b = a + diff + rng.normal(0, 0.001, (folds, 10))
    per_tau = compare_methods({"a": a, "b": b}, taus)["anova"]
    per_fold = fold_summary_anova({"a": a, "b": b})
    assert per_tau.df_error == 2 * folds * 10 - 2 - folds - 10 + 2
    assert per_fold["anova"].df_error == folds - 1
    t, p = stats.ttest_rel(a.mean(axis=1), b.mean(axis=1))
    assert per_fold["p"] == pytest.approx(p)
    assert per_tau.p < 1e-6 < 0.05 < per_fold["p"]


def test_fold_summary_with_a_factor_and_an_extra_block():
    # LSTM vs DTW over two feature sets: the algorithm is the treatment, fold and feature set
    # are blocks, exactly the block ANOVA of the hand-built table.
    rng = np.random.default_rng(4)
    names = ["lstm_raw", "lstm_te", "dtw_raw", "dtw_te"]
    values = {n: rng.normal(0.7 if n.startswith("lstm") else 0.6, 0.05, 8) for n in names}
    algo = {n: n.split("_")[0].upper() for n in names}
    fs = {n: n.split("_")[1] for n in names}
    out = fold_summary_anova(values, treatment=algo, extra_blocks={"feature_set": fs})
    table = {"f1": np.concatenate([values[n] for n in names]),
             "method": np.repeat([algo[n] for n in names], 8),
             "fold": np.tile(np.arange(8), 4), "feature_set": np.repeat([fs[n] for n in names], 8)}
    ref = block_anova(table, blocks=["fold", "feature_set"])
    assert out["anova"].blocks == ("fold", "feature_set")
    assert out["anova"]["method"].f == pytest.approx(ref["method"].f)
    assert out["anova"].df_error == ref.df_error == 32 - 1 - 1 - 7 - 1
    assert out["tukey"].levels == ("DTW", "LSTM") and out["tukey"].pair("LSTM", "DTW").diff > 0
    assert out["sphericity"] is None and out["p_gg"] is None


def test_fold_summary_errors():
    with pytest.raises(StatsInputError, match="at least two configurations"):
        fold_summary_anova({"a": [1.0, 2.0]})
    with pytest.raises(StatsInputError, match="same folds"):
        fold_summary_anova({"a": [1.0, 2.0, 3.0], "b": [1.0, 2.0]})
    with pytest.raises(StatsInputError, match=r"must have shape \(R,\) or \(R, T\)"):
        fold_summary_anova({"a": np.zeros((2, 2, 2)), "b": np.zeros((2, 2, 2))})
    with pytest.raises(StatsInputError, match="one label per fold"):
        fold_summary_anova({"a": [1.0, 2.0, 3.0], "b": [2.0, 1.0, 0.0]}, folds=["x", "y"])
    with pytest.raises(StatsInputError, match="must not repeat a label"):
        fold_summary_anova({"a": [1.0, 2.0, 3.0], "b": [2.0, 1.0, 0.0]}, folds=["x", "y", "x"])
    with pytest.raises(StatsInputError, match=r"'treatment' .* missing \['b'\]"):
        fold_summary_anova({"a": [1.0, 2.0, 3.0], "b": [2.0, 1.0, 0.0]}, treatment={"a": "A"})
    with pytest.raises(StatsInputError, match=r"extra block 'fs' .* missing \['a'\]"):
        fold_summary_anova({"a": [1.0, 2.0, 3.0], "b": [2.0, 1.0, 0.0]},
                           extra_blocks={"fs": {"b": "x"}})
    with pytest.raises(StatsInputError, match="at least two folds"):
        fold_summary_anova({"a": [1.0, np.nan, 3.0], "b": [np.nan, 1.0, 0.0]})
    with pytest.raises(StatsInputError, match="must be numeric"):
        fold_summary_anova({"a": ["x", "y"], "b": [1.0, 2.0]})
