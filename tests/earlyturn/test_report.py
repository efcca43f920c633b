"""The report: results.json schema, report.md tables, figures, the simulated-data label."""

from __future__ import annotations

import json

import numpy as np
import pytest

from earlyturn import experiments as X
from earlyturn import report as R
from earlyturn.configs import get_config
from tests.earlyturn.test_experiments import toy_segments

PNG = b"\x89PNG\r\n\x1a\n"


def fake_summary(seed=0, with_dropout=True):
    """A summary of three configurations from random (known) predictions: no training."""
    seg = toy_segments(subjects=("a", "b", "c"), per_class=3)
    folds = X.check_segments(seg, X.TAUS)
    rng = np.random.default_rng(seed)
    cfgs = [get_config(n) for n in ("fusion", "lstm", "dtw")]
    records = []
    for cfg in cfgs:
        for f in folds:
            scen = X.dropout_scenarios(["myo", "kinect"]) if (
                with_dropout and cfg.kind == "fusion") else ("none",)
            preds = {sc: rng.integers(0, 2, (len(f.test), len(X.TAUS))) for sc in scen}
            records.append({"config": cfg.name, "fold": f.fold, "subject": f.test_group,
                            "test": f.test, "predictions": preds, "info": {"epochs": 3},
                            "fit_seconds": 0.5})
    return seg, X.summarize(seg, cfgs, folds, records, X.TAUS, wall_seconds=1.0)


def doc_for(simulated=True, **kw):
    seg, summ = fake_summary(**kw)
    ds = R.dataset_info(seg, name="toy", path=None, simulated=simulated)
    return seg, summ, R.build_results(summ, ds, {"command": "earlyturn evaluate"})


def test_results_json_has_the_layout_of_the_issue():
    _, summ, doc = doc_for()
    assert doc["format"] == R.RESULTS_FORMAT
    assert doc["taus"] == pytest.approx([0.1 * k for k in range(1, 11)])
    assert doc["dataset"]["simulated"] is True
    assert doc["folds"] == ["a", "b", "c"]
    assert set(doc["configs"]) == {"fusion", "lstm", "dtw"}
    for name, c in doc["configs"].items():
        assert len(c["f1"]["mean"]) == 10 and len(c["f1"]["se"]) == 10
        for key in ("pof", "poc"):
            assert 0.1 <= c[key]["mean"] <= 1.0  # a fraction of the segment
            assert isinstance(c[key]["se"], float)
        assert len(c["folds"]) == 3
        assert c["folds"][0]["f1"] == summ["configs"][name]["scenarios"]["none"]["folds"][0]["f1"]
        assert c["settings"]["name"] == name
    assert set(doc["dropout"]["fusion"]) >= {"none", "lost:myo", "random:0.5", "only:kinect"}
    assert doc["human_baseline"]["available"] is False
    assert doc["chance"]["uniform"]["pof"]["mean"] == pytest.approx(0.1998, abs=1e-4)
    json.dumps(doc, allow_nan=False)  # strict JSON


def test_build_results_needs_the_simulated_flag():
    seg, summ = fake_summary()
    ds = R.dataset_info(seg, name="toy", path=None, simulated=False)
    del ds["simulated"]
    with pytest.raises(ValueError, match="'simulated' flag"):
        R.build_results(summ, ds)


def test_write_report_writes_json_markdown_and_figures(tmp_path):
    seg, summ, doc = doc_for()
    report = R.write_report(doc, tmp_path)
    assert report == tmp_path / "report.md"
    back = R.read_results(tmp_path)
    assert back == json.loads(json.dumps(doc))
    pngs = sorted(p.name for p in tmp_path.glob("*.png"))
    assert pngs == ["dropout_fusion.png", "f1_tau.png", "pof_poc.png"]
    for p in tmp_path.glob("*.png"):
        assert p.read_bytes()[:8] == PNG
    text = report.read_text()
    for p in pngs:
        assert f"]({p})" in text
    assert not list(tmp_path.glob(".*tmp*"))


def test_report_tables_and_figures_say_simulated_data(tmp_path, monkeypatch):
    titles = []
    real_save = R._save

    def spy(fig, path):
        titles.extend(ax.get_title() for ax in fig.axes if ax.get_title())
        return real_save(fig, path)

    monkeypatch.setattr(R, "_save", spy)
    _, _, doc = doc_for(simulated=True)
    text = R.write_report(doc, tmp_path).read_text()
    bold_titles = [line for line in text.splitlines() if line.startswith("**")]
    assert bold_titles and all("(simulated data)" in line for line in bold_titles)
    assert text.startswith("# earlyturn report (simulated data)")
    assert titles and all("simulated data" in t for t in titles)
    assert "human baseline" in text.lower() and "cannot be re-run" in text


def test_recorded_data_is_not_labelled_simulated(tmp_path):
    _, _, doc = doc_for(simulated=False, with_dropout=False)
    text = R.render_markdown(doc)
    assert "simulated data" not in text.lower()


def test_markdown_table_values_are_the_results(tmp_path):
    _, _, doc = doc_for(with_dropout=False)
    text = R.render_markdown(doc)
    c = doc["configs"]["lstm"]
    row = next(line for line in text.splitlines() if line.startswith("| `lstm` (LSTM TE_10)"))
    cells = [x.strip() for x in row.strip("|").split("|")][1:]
    assert cells[0] == f"{c['f1']['mean'][0]:.3f} ± {c['f1']['se'][0]:.3f}"
    assert cells[-1] == f"{c['f1']['mean'][-1]:.3f} ± {c['f1']['se'][-1]:.3f}"
    early = next(line for line in text.splitlines() if line.startswith("| `lstm` |"))
    assert f"{100 * c['pof']['mean']:.1f} ± {100 * c['pof']['se']:.1f}" in early


def test_predictions_file_recomputes_the_metrics(tmp_path):
    seg, summ, doc = doc_for()
    path = R.write_predictions(summ, tmp_path, len(seg.y))
    z = np.load(path, allow_pickle=False)
    y = np.asarray(seg.y)
    p = z["lstm/none"]
    assert p.shape == (len(y), 10) and (p >= 0).all()
    for k, row in enumerate(doc["configs"]["lstm"]["folds"]):
        te = z["fold"] == row["fold"]
        pred = p[te][:, 0]
        tp = ((pred == 1) & (y[te] == 1)).sum()
        fp = ((pred == 1) & (y[te] == 0)).sum()
        fn = ((pred == 0) & (y[te] == 1)).sum()
        assert row["f1"][0] == pytest.approx(2 * tp / (2 * tp + fp + fn))
    assert "fusion/lost:myo" in z.files


def test_render_rebuilds_from_results_json(tmp_path):
    _, _, doc = doc_for(with_dropout=False)
    R.write_results(doc, tmp_path)
    report = R.render(tmp_path)
    assert report.is_file() and (tmp_path / "f1_tau.png").is_file()


def test_read_results_refuses_other_files(tmp_path):
    (tmp_path / "results.json").write_text('{"format": "other"}')
    with pytest.raises(ValueError, match="must have format"):
        R.read_results(tmp_path)
    with pytest.raises(ValueError, match="No results file"):
        R.read_results(tmp_path / "nope")


def test_plot_belief_marks_requests_and_dropouts(tmp_path, monkeypatch):
    seen = {}
    real_save = R._save

    def spy(fig, path):
        ax, ax2 = fig.axes
        seen["title"] = ax.get_title()
        seen["spans"] = len(ax.patches)
        seen["bars"] = len(ax2.collections)
        seen["labels"] = [t.get_text() for t in ax2.get_yticklabels()]
        return real_save(fig, path)

    monkeypatch.setattr(R, "_save", spy)
    t = np.arange(100) * 0.05
    b = np.clip(np.sin(t), 0, 1)
    path = R.plot_belief(t, b * 0.8, b, 0.1 * b, tmp_path / "b.png",
                         requests=[(1.0, 2.0), (3.0, 4.0)],
                         dropouts={"myo": [(0.5, 1.5)], "kinect": []}, simulated=True)
    assert path.read_bytes()[:8] == PNG
    assert "simulated data" in seen["title"]
    assert seen["spans"] == 2 and seen["bars"] == 1 and seen["labels"] == ["myo", "kinect"]


def test_significance_is_the_block_anova_of_f1_and_is_reported():
    seg, summ = fake_summary(with_dropout=False)
    sig = X.significance(summ, ["fusion", "lstm", "dtw"])
    assert sig["blocks"] == ["fold", "tau"]
    assert sig["anova"]["treatment"] == "method" and 0.0 <= sig["p"] <= 1.0
    n_obs = 3 * 3 * 10 - sig["n_left_out"]
    assert sig["anova"]["n"] == n_obs
    assert {(p["a"], p["b"]) for p in sig["tukey"]["pairs"]} == {
        ("dtw", "fusion"), ("dtw", "lstm"), ("fusion", "lstm")}
    summ["significance"] = sig
    ds = R.dataset_info(seg, name="toy", path=None, simulated=True)
    text = R.render_markdown(R.build_results(summ, ds))
    assert "block-design ANOVA (response F1 at every τ; blocks: fold, tau;" in text
    # the per-fold design beside it: one value per (fold, configuration), folds as blocks
    assert sig["per_fold"]["anova"]["n"] == 3 * 3
    assert "Per-fold summaries (one value per fold and configuration" in text
    assert "| dtw − fusion |" in text


def test_lstm_against_dtw_blocks_on_the_feature_set():
    seg = toy_segments(subjects=("a", "b", "c"), per_class=3)
    folds = X.check_segments(seg, X.TAUS)
    rng = np.random.default_rng(1)
    names = ["lstm_raw", "lstm_te_10", "dtw_raw", "dtw_te_10"]
    cfgs = [get_config(n) for n in names]
    records = [{"config": n, "fold": f.fold, "subject": f.test_group, "test": f.test,
                "predictions": {"none": rng.integers(0, 2, (len(f.test), 10))}, "info": {},
                "fit_seconds": 0.0} for n in names for f in folds]
    summ = X.summarize(seg, cfgs, folds, records, X.TAUS)
    sig = X.significance(summ, names, X.EXPERIMENTS["lstm_vs_dtw"]["factor"])
    assert sig["levels"] == ["DTW", "LSTM"]
    assert sig["blocks"] == ["fold", "tau", "feature_set"]


def test_chance_baseline_is_a_table_with_the_exact_coin_flip():
    _, _, doc = doc_for(with_dropout=False)
    text = R.render_markdown(doc)
    row = next(line for line in text.splitlines() if line.startswith("| uniform |"))
    pof = doc["chance"]["uniform"]["pof"]
    assert f"{100 * pof['mean']:.1f} ± {100 * pof['se']:.1f}" in row
    assert "**Predictors that ignore their input (simulated data)**" in text
