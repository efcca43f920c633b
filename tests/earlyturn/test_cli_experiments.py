"""The CLI verbs run / evaluate / reproduce / replay, through typer's CliRunner."""

from __future__ import annotations

import json
import re
from pathlib import Path

import numpy as np
import pytest
import typer
from typer.testing import CliRunner

from earlyturn.commands.experiments import register
from earlyturn.configs import MAIN_CONFIGS, load_config
from tests.earlyturn.test_experiments import toy_segments

DOCS = Path(__file__).resolve().parents[2] / "docs" / "cli.md"


@pytest.fixture(scope="module")
def app():
    a = typer.Typer(pretty_exceptions_enable=False)
    register(a)

    @a.callback()
    def _root() -> None:  # a group, so that verbs are named as in `earlyturn VERB`
        pass

    return a


@pytest.fixture(scope="module")
def runner():
    return CliRunner()


@pytest.fixture(scope="module")
def segments_file(tmp_path_factory):
    path = tmp_path_factory.mktemp("seg") / "toy.npz"
    toy_segments(subjects=("a", "b", "c"), per_class=4, length=12, seed=5).save(path)
    return path


def test_every_verb_is_registered(app, runner):
    out = runner.invoke(app, ["--help"]).output
    for verb in ("run", "reproduce", "evaluate", "replay"):
        assert verb in out


def test_evaluate_with_a_toml_config(app, runner, segments_file, tmp_path):
    toml = tmp_path / "c.toml"
    toml.write_text('[evaluation]\nconfigs = ["fusion_paper"]\npreset = "test"\n'
                    'taus = [0.2, 0.6, 1.0]\n[fusion_paper]\nsources = ["kinect"]\n'
                    'feature_set = "te_2"\n'
                    'context = { enabled = true, a = 0.3, step = 0.4 }\n'
                    'prev = { enabled = false }\n')
    res = runner.invoke(app, ["evaluate", "--segments", str(segments_file), "--out",
                              str(tmp_path / "o"), "--config", str(toml), "--jobs", "1"])
    assert res.exit_code == 0, res.output
    doc = json.loads((tmp_path / "o" / "results.json").read_text())
    assert doc["taus"] == [0.2, 0.6, 1.0] and list(doc["configs"]) == ["fusion_paper"]
    s = doc["configs"]["fusion_paper"]["settings"]
    # the table overrides key by key: the paper's true-length context is kept
    assert s["sources"] == ["kinect"] and s["context"] == {"enabled": True, "a": 0.3, "step": 0.4,
                                                           "length": "true"}
    assert s["prev"]["enabled"] is False and s["lstm"]["max_epochs"] == 2
    assert "fusion TE_2 + context" in (tmp_path / "o" / "report.md").read_text()


@pytest.mark.parametrize("args, message", [
    (["--configs", "fusoin"], "--configs option must list names among"),
    (["--backend", "spark"], "--backend must be one of"),
    (["--scheduler", "tcp://x:1"], "--scheduler needs --backend dask"),
])
def test_evaluate_bad_options_fail_clearly(app, runner, segments_file, tmp_path, args, message):
    res = runner.invoke(app, ["evaluate", "--segments", str(segments_file), "--out",
                              str(tmp_path), *args])
    assert res.exit_code == 2
    assert message in res.output
    assert not (tmp_path / "results.json").exists()


def test_evaluate_one_subject_fails_before_training(app, runner, tmp_path):
    path = tmp_path / "one.npz"
    toy_segments(subjects=("a",)).save(path)
    res = runner.invoke(app, ["evaluate", "--segments", str(path), "--out", str(tmp_path / "o"),
                              "--preset", "test"])
    assert res.exit_code == 2 and "at least two groups" in res.output
    assert not (tmp_path / "o" / "results.json").exists()


def test_evaluate_missing_file_and_bad_toml(app, runner, tmp_path):
    res = runner.invoke(app, ["evaluate", "--segments", str(tmp_path / "nope.npz"), "--out",
                              str(tmp_path)])
    assert res.exit_code == 2 and "no file at" in res.output
    bad = tmp_path / "bad.toml"
    bad.write_text("[fusion]\nrules = 'dempster'\n")
    res = runner.invoke(app, ["evaluate", "--segments", str(tmp_path / "x.npz"), "--out",
                              str(tmp_path), "--config", str(bad)])
    assert res.exit_code == 2 and "unknown key(s) ['rules']" in res.output


def test_the_toml_example_of_the_docs_loads(tmp_path):
    text = DOCS.read_text()
    block = re.search(r"```toml\n(.*?)```", text, re.S).group(1)
    path = tmp_path / "example.toml"
    path.write_text(block)
    ev = load_config(path)
    assert [c.name for c in ev.configs] == ["fusion", "lstm", "dtw"]
    assert ev.configs[0].context.a == 0.4 and ev.configs[0].rule == "dempster"


# --- a small simulated dataset: evaluate end to end, and replay a recording ----------------

@pytest.fixture(scope="module")
def simulated(tmp_path_factory):
    from earlyturn.data.segment import segment_dataset
    from earlyturn.data.simulator import simulate

    root = tmp_path_factory.mktemp("sim")
    ds = simulate(root / "ds", subjects=3, trials=1, seed=1)
    seg = segment_dataset(ds, root / "ds" / "segments.npz")
    return ds, seg


@pytest.fixture(scope="module")
def simulated_run(app, runner, simulated, tmp_path_factory):
    ds, seg = simulated
    out = tmp_path_factory.mktemp("simrun")
    res = runner.invoke(app, ["evaluate", "--segments", str(seg), "--out", str(out),
                              "--preset", "test", "--jobs", "1"])
    assert res.exit_code == 0, res.output
    return out, res


def test_evaluate_on_simulated_segments_says_simulated_data(simulated_run):
    simulated_run, _ = simulated_run
    doc = json.loads((simulated_run / "results.json").read_text())
    assert doc["dataset"]["simulated"] is True  # dataset_description.json next to the file
    assert doc["dataset"]["sensors"] == ["myo", "epoc", "kinect"]
    assert doc["dataset"]["n_channels"] == 50 and doc["folds"] == ["sub-01", "sub-02", "sub-03"]
    text = (simulated_run / "report.md").read_text()
    assert text.startswith("# earlyturn report (simulated data)")
    manifest = json.loads((simulated_run / "models" / "fusion" / "manifest.json").read_text())
    assert manifest["sensors"] == ["myo", "epoc", "kinect"] and manifest["test_subject"] == "sub-01"
    assert all(len(v) == 10 for v in manifest["features"].values())  # te_10 within each sensor


def test_replay_writes_csv_and_png_with_dropout(app, runner, simulated, simulated_run, tmp_path):
    import csv

    simulated_run, _ = simulated_run
    from earlyturn.replay import find_recording

    ds, _ = simulated
    rec = find_recording(ds, "sub-01")
    res = runner.invoke(app, ["replay", str(rec), "--models",
                              str(simulated_run / "models" / "fusion"), "--dropout",
                              "myo:permanent@30", "--dropout", "epoc:intervals=5-6;kinect:bursts:rate=0.2,mean=10",
                              "--out", str(tmp_path)])
    assert res.exit_code == 0, res.output
    stem = rec.name.split(".")[0]
    with (tmp_path / f"{stem}_belief.csv").open(newline="") as fh:
        rows = list(csv.DictReader(fh))
    assert (tmp_path / f"{stem}_belief.png").read_bytes()[:4] == b"\x89PNG"
    assert f"{len(rows)} frames" in res.output
    t = np.array([float(r["time"]) for r in rows])
    myo = np.array([int(r["dropped_myo"]) for r in rows])
    epoc = np.array([int(r["dropped_epoc"]) for r in rows])
    assert myo[t >= 30].all()
    assert epoc[(t >= 5) & (t < 6)].all()
    bel = np.array([float(r["bel_requesting"]) for r in rows])
    pl = np.array([float(r["pl_requesting"]) for r in rows])
    k = np.array([float(r["conflict"]) for r in rows])
    assert (bel <= pl + 1e-12).all() and ((k >= 0) & (k <= 1)).all()
    truth = np.array([int(r["truth"]) for r in rows])
    assert set(np.unique(truth)) <= {-1, 0, 1} and (truth == 1).any()


def test_replay_is_causal_in_the_dropout(simulated, simulated_run):
    from earlyturn.replay import find_recording, replay

    ds, _ = simulated
    rec = find_recording(ds, "sub-02")
    models = simulated_run[0] / "models" / "fusion"
    a = replay(rec, models)
    b = replay(rec, models, dropout="myo:intervals=100-110")
    before = a.times < 100 - 40 / 20.0  # windows of the expected length that end before 100 s
    # exact: the windows are independent rows of batches of the same shape, and each step is
    # causal, so the windows before the dropout go through the same arithmetic in both runs
    np.testing.assert_array_equal(a.belief["requesting"][before], b.belief["requesting"][before])
    inside = (a.times >= 100) & (a.times < 110)
    assert not np.allclose(a.belief["requesting"][inside], b.belief["requesting"][inside])
    assert b.dropped["myo"][inside].all() and not a.dropped["myo"][inside].all()


@pytest.mark.parametrize("spec, message", [
    ("emg:permanent@3", "names sensor 'emg'"),
    ("myo:gone", "SENSOR:permanent@T"),
    ("myo:intervals=5-3", "0 <= A <= B"),
    ("myo:bursts:mean=3", "rate=R,mean=M"),
    ("myo", "SENSOR:KIND"),
])
def test_bad_dropout_specs_are_refused(spec, message):
    from earlyturn.replay import ReplayError, parse_dropout

    with pytest.raises(ReplayError, match=re.escape(message)):
        parse_dropout(spec, sensors=["myo", "epoc", "kinect"])


def test_replay_without_models_fails_clearly(app, runner, simulated, tmp_path):
    from earlyturn.replay import find_recording

    rec = find_recording(simulated[0], "sub-01")
    res = runner.invoke(app, ["replay", str(rec), "--models", str(tmp_path)])
    assert res.exit_code == 2 and "no manifest.json" in res.output


def test_evaluate_writes_the_report_with_the_schema(simulated_run):
    out, res = simulated_run
    assert f"Report: {out / 'report.md'}" in res.output
    doc = json.loads((out / "results.json").read_text())
    assert set(doc["configs"]) == set(MAIN_CONFIGS)
    assert doc["taus"] == pytest.approx([0.1 * k for k in range(1, 11)])
    for c in doc["configs"].values():
        assert len(c["f1"]["mean"]) == len(c["f1"]["se"]) == 10
        assert set(c["pof"]) == {"mean", "se"} and 0.1 <= c["pof"]["mean"] <= 1.0
        assert len(c["folds"]) == 3
    assert (out / "models" / "fusion" / "manifest.json").is_file()
    assert (out / "f1_tau.png").is_file() and (out / "pof_poc.png").is_file()


def test_evaluate_metrics_match_a_hand_computation(simulated_run, simulated):
    out, _ = simulated_run
    doc = json.loads((out / "results.json").read_text())
    z = np.load(out / "predictions.npz", allow_pickle=False)
    seg = np.load(simulated[1], allow_pickle=False)
    y = seg["y"]
    taus = z["taus"]
    for name in MAIN_CONFIGS:
        pred = z[f"{name}/none"]
        f1s, pofs, pocs = [], [], []
        for fold in range(3):
            te = z["fold"] == fold
            yt, p = y[te], pred[te]
            row = []
            for k in range(len(taus)):
                tp = np.sum((p[:, k] == 1) & (yt == 1))
                fp = np.sum((p[:, k] == 1) & (yt == 0))
                fn = np.sum((p[:, k] == 0) & (yt == 1))
                row.append(2 * tp / (2 * tp + fp + fn) if tp + fp + fn else np.nan)
            f1s.append(row)
            ok = p == yt[:, None]
            pof = np.where(ok.any(1), taus[np.argmax(ok, 1)], 1.0)
            # PoC: first τ from which every prediction is right; 1.0 if the last is wrong
            tail = np.flip(np.cumprod(np.flip(ok, 1), 1), 1).astype(bool)
            poc = np.where(ok[:, -1], taus[np.argmax(tail, 1)], 1.0)
            pofs.append(pof.mean())
            pocs.append(poc.mean())
        f1s = np.array(f1s, dtype=float)
        c = doc["configs"][name]
        np.testing.assert_allclose(np.array(c["f1"]["mean"], dtype=float),
                                   np.nanmean(f1s, 0), atol=1e-12)
        assert c["pof"]["mean"] == pytest.approx(np.mean(pofs))
        assert c["poc"]["mean"] == pytest.approx(np.mean(pocs))
        assert c["poc"]["se"] == pytest.approx(np.std(pocs, ddof=1) / np.sqrt(3))




# --- Dask gives the joblib results; reproduce runs the experiments ------------------------

def test_evaluate_on_a_local_dask_cluster_equals_joblib(app, runner, segments_file, tmp_path):
    distributed = pytest.importorskip("distributed")
    base = ["evaluate", "--segments", str(segments_file), "--configs", "dtw", "--preset", "test"]
    res = runner.invoke(app, base + ["--out", str(tmp_path / "j"), "--jobs", "1"])
    assert res.exit_code == 0, res.output
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=False,
                                  protocol="tcp", host="127.0.0.1",
                                  dashboard_address=None) as cluster:
        res = runner.invoke(app, base + ["--out", str(tmp_path / "d"), "--backend", "dask",
                                         "--scheduler", cluster.scheduler_address])
    assert res.exit_code == 0, res.output
    j = json.loads((tmp_path / "j" / "results.json").read_text())
    d = json.loads((tmp_path / "d" / "results.json").read_text())
    assert j["configs"]["dtw"]["f1"] == d["configs"]["dtw"]["f1"]
    assert j["configs"]["dtw"]["poc"] == d["configs"]["dtw"]["poc"]
    pj = np.load(tmp_path / "j" / "predictions.npz")["dtw/none"]
    pd = np.load(tmp_path / "d" / "predictions.npz")["dtw/none"]
    assert np.array_equal(pj, pd)


def test_reproduce_fusion_and_dropout_experiments(app, runner, segments_file, tmp_path):
    res = runner.invoke(app, ["reproduce", "--segments", str(segments_file), "--out",
                              str(tmp_path), "--experiment", "fusion", "--experiment", "dropout",
                              "--preset", "test", "--jobs", "1"])
    assert res.exit_code == 0, res.output
    doc = json.loads((tmp_path / "results.json").read_text())
    assert list(doc["experiments"]) == ["fusion", "dropout"]
    assert set(doc["configs"]) == {"fusion_te_10", "fusion_te_10_context", "fusion_te_10_prev",
                                   "fusion_te_10_prev_context"}
    sig = doc["experiments"]["fusion"]["significance"]
    assert sig["anova"]["treatment"] == "method" and 0 <= sig["p"] <= 1
    drop = doc["dropout"]["fusion_te_10_prev_context"]
    assert list(drop) == ["none", "lost:myo", "lost:kinect", "random:0.1", "random:0.3",
                          "random:0.5", "only:myo", "only:kinect"]
    assert drop["none"]["f1"] == doc["configs"]["fusion_te_10_prev_context"]["f1"]
    text = (tmp_path / "report.md").read_text()
    assert "Experiment 3: fusion configurations" in text and "Sensor dropout" in text
    assert (tmp_path / "dropout_fusion_te_10_prev_context.png").is_file()
    assert (tmp_path / "f1_fusion.png").is_file()


def test_reproduce_unknown_experiment_fails(app, runner, segments_file, tmp_path):
    res = runner.invoke(app, ["reproduce", "--segments", str(segments_file), "--out",
                              str(tmp_path), "--experiment", "exp5"])
    assert res.exit_code == 2 and "--experiment must be among" in res.output


@pytest.mark.slow
def test_earlyturn_run_end_to_end(app, runner, tmp_path, monkeypatch):
    """The main job on the default dataset (minutes: simulation, 12 folds x 3 models)."""
    monkeypatch.setenv("EARLYTURN_CACHE", str(tmp_path / "cache"))
    res = runner.invoke(app, ["run", "--out", str(tmp_path / "run")])
    assert res.exit_code == 0, res.output
    assert f"Report: {tmp_path / 'run' / 'report.md'}" in res.output
    doc = json.loads((tmp_path / "run" / "results.json").read_text())
    assert doc["dataset"]["simulated"] is True and len(doc["folds"]) == 12
    assert set(doc["configs"]) == set(MAIN_CONFIGS)
    for name in ("f1_tau.png", "pof_poc.png", "belief_recording.png", "report.md"):
        assert (tmp_path / "run" / name).is_file()
    assert (tmp_path / "run" / "models" / "fusion" / "manifest.json").is_file()
