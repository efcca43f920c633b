"""Segments of k classes end to end (issue 12, item 1): `classes`, the context on the
non-background set, macro-F1, the set-valued decision, results.json and the report."""

from __future__ import annotations

import json

import numpy as np
import pytest
import typer
from typer.testing import CliRunner

import evidence as ev
from context.task_progress import TaskProgress
from earlyturn import experiments as X
from earlyturn.commands.experiments import register
from earlyturn.configs import MAIN_CONFIGS
from earlyturn.models import FusionModel, event_hypotheses, frame_for
from evidence.sources import FusionState
from predictors.segments import InvalidSegmentsError, Segments

NAMES = ("operating", "scalpel", "hemostat", "forceps")


def toy_k(k=4, subjects=("a", "b", "c"), per_class=3, length=12, seed=0,
          sensors=("myo", "kinect"), names=NAMES) -> Segments:
    """k classes that show in every sensor: class c ramps along its own direction."""
    rng = np.random.default_rng(seed)
    chans = [f"{s}.c{j}" for s in sensors for j in range(2)]
    sens = [s for s in sensors for _ in range(2)]
    n = len(subjects) * k * per_class
    X_ = np.full((n, length, len(chans)), np.nan, dtype=np.float32)
    lengths, y, subj, onset = [], [], [], []
    i = 0
    for s in subjects:
        for c in range(k):
            for _ in range(per_class):
                L = int(rng.integers(length - 2, length + 1))
                t = np.linspace(0, 1, L)[:, None]
                direction = np.cos(np.arange(len(chans)) * c)[None, :]
                X_[i, :L] = c * 1.5 * t * direction + rng.normal(0, 0.3, (L, len(chans)))
                lengths.append(L)
                y.append(c)
                subj.append(s)
                onset.append(40 * i)
                i += 1
    return Segments(X=X_, lengths=lengths, y=y, subject=subj, trial=[0] * n,
                    instrument=[names[c] if c else "" for c in y], channels=chans,
                    sensors=sens, frame_rate=20.0, class_names=list(names[:k]), onset=onset)


# --- the format ----------------------------------------------------------------------------

def test_classes_and_onset_round_trip_and_subsets_keep_the_names(tmp_path):
    seg = toy_k()
    path = seg.save(tmp_path / "k.npz")
    back = Segments.load(path)
    assert back == seg and back.hypotheses == NAMES and back.n_classes == 4
    assert back.onset.tolist() == seg.onset.tolist()
    one = back.subset(np.flatnonzero(back.y == 0))  # a subset without the event classes
    assert one.hypotheses == NAMES and one.onset.tolist() == back.onset[back.y == 0].tolist()
    assert back.select_sensor("myo").hypotheses == NAMES
    assert "'scalpel': 9" in repr(back) and back.summary()["classes"] == list(NAMES)
    with np.load(path, allow_pickle=False) as z:
        assert z["classes"].tolist() == list(NAMES)


def test_without_classes_the_labels_are_the_papers_two():
    seg = toy_k(k=2)
    plain = Segments(**{k: v for k, v in seg.arrays().items() if k != "classes"})
    assert plain.class_names is None and plain.hypotheses == ("operating", "requesting")
    assert "classes" not in plain.arrays()  # the binary file is written as before
    assert frame_for(plain) == ev.Frame(["operating", "requesting"])


def _file_with(tmp_path, **changes):
    arrays = dict(toy_k().arrays())
    arrays.update(changes)
    path = tmp_path / "bad.npz"
    np.savez(path, **arrays)
    return path


@pytest.mark.parametrize("classes, match", [
    (["operating", "scalpel"], r"key 'classes': holds 2 names \['operating', 'scalpel'\], so "
                               r"the labels in 'y' must be 0..1; got y\[6\] = 2"),
    (["operating", "scalpel", "scalpel", "forceps"], r"key 'classes': names must be unique; "
                                                     r"got duplicates \['scalpel'\]"),
    (["operating"], "key 'classes': must name at least two classes"),
    (["operating", "", "hemostat", "forceps"], "key 'classes': names must be non-empty"),
])
def test_classes_that_disagree_with_the_labels_are_refused_naming_the_file(tmp_path, classes,
                                                                          match):
    path = _file_with(tmp_path, classes=np.asarray(classes))
    with pytest.raises(InvalidSegmentsError, match=match) as err:
        Segments.load(path)
    assert str(path) in str(err.value) and err.value.key == "classes"


def test_evaluate_refuses_a_classes_key_that_disagrees_with_y(tmp_path):
    app = typer.Typer(pretty_exceptions_enable=False)
    register(app)
    app.callback()(lambda: None)
    path = _file_with(tmp_path, classes=np.asarray(["operating", "scalpel", "hemostat"]))
    res = CliRunner().invoke(app, ["evaluate", "--segments", str(path), "--out",
                                   str(tmp_path / "o"), "--preset", "test"])
    assert res.exit_code == 2
    assert "key 'classes': holds 3 names" in res.output and "got y[" in res.output


def test_negative_onsets_are_refused():
    seg = toy_k()
    arrays = dict(seg.arrays())
    arrays["onset"] = -np.asarray(arrays["onset"]) - 1
    arrays["class_names"] = arrays.pop("classes")
    with pytest.raises(InvalidSegmentsError, match="key 'onset': must be frame indices >= 0"):
        Segments(**arrays)


# --- the context on the set of events ------------------------------------------------------

def test_task_progress_puts_its_growing_mass_on_the_non_background_set():
    frame = ev.Frame(list(NAMES))
    tp = TaskProgress("context", frame, expected_length=4, hypothesis=event_hypotheses(frame))
    m = tp.evaluate(None, state=FusionState(batch_shape=(4,)))
    events = frozenset(NAMES[1:])
    for t in range(4):
        d = m[t].to_dict()
        assert set(d) == {events, frozenset({"operating"})}
        assert d[events] == pytest.approx(0.4 + 0.2 * (t + 1) / 4)
    # the default on a frame without 'requesting' is the same set
    np.testing.assert_array_equal(TaskProgress("c", frame, expected_length=4).evaluate(
        None, state=FusionState(batch_shape=(4,))).values, m.values)


def test_on_the_papers_frame_the_set_is_requesting_the_same_numbers():
    frame = ev.Frame(["operating", "requesting"])
    state = FusionState(lengths=np.array([5, 7]), batch_shape=(2, 8))
    a = TaskProgress(frame=frame).evaluate(None, state=state).values
    b = TaskProgress(frame=frame, hypothesis=event_hypotheses(frame)).evaluate(
        None, state=state).values
    np.testing.assert_array_equal(a, b)   # exact: the default hypothesis is event_hypotheses(frame), the same call


def test_the_fusion_models_context_is_on_the_event_set():
    from earlyturn.configs import get_config

    model = FusionModel(get_config("fusion_paper"))
    model.frame_, model.sensors_, model.sources_ = ev.Frame(list(NAMES)), [], {}
    ctx = model.fusion(expected_length=10.0).sources[0]
    assert isinstance(ctx, TaskProgress) and ctx.hypothesis == NAMES[1:]


def test_task_progress_refuses_a_set_without_complement_or_unknown_names():
    frame = ev.Frame(list(NAMES))
    with pytest.raises(ValueError, match="must leave a complement"):
        TaskProgress(frame=frame, hypothesis=NAMES)
    with pytest.raises(ValueError, match=r"\['scalple'\] not in the frame"):
        TaskProgress(frame=frame, hypothesis=["scalple"])


# --- metrics -------------------------------------------------------------------------------

def test_macro_f1_is_sklearns_with_the_true_or_predicted_labels():
    from sklearn.metrics import f1_score

    rng = np.random.default_rng(3)
    y = rng.integers(0, 5, 60)
    pred = np.where(rng.random((60, 4)) < 0.6, y[:, None], rng.integers(-1, 5, (60, 4)))
    got = X.macro_f1(y, pred, 5)
    per = X.f1_per_class(y, pred, 5)
    for j in range(4):
        labels = sorted(set(y.tolist()) | set(pred[pred[:, j] >= 0, j].tolist()))
        want = f1_score(y, pred[:, j], labels=labels, average="macro", zero_division=0)
        assert got[j] == pytest.approx(want)
        each = f1_score(y, pred[:, j], labels=list(range(5)), average=None, zero_division=0)
        np.testing.assert_allclose([v or 0.0 for v in (row[j] for row in per)], each)


def test_two_classes_keep_the_f1_of_class_1():
    y = np.array([1, 1, 0, 0])
    pred = np.array([[1], [0], [0], [1]])
    assert X.pooled_f1(y, pred) == X.pooled_f1(y, pred, n_classes=2) == [0.5]


# --- end to end through `earlyturn evaluate` -----------------------------------------------

@pytest.fixture(scope="module")
def k_run(tmp_path_factory):
    root = tmp_path_factory.mktemp("kclass")
    seg = toy_k(k=3, names=("operating", "scalpel", "forceps"))
    path = seg.save(root / "k3.npz")
    app = typer.Typer(pretty_exceptions_enable=False)
    register(app)
    app.callback()(lambda: None)
    res = CliRunner().invoke(app, ["evaluate", "--segments", str(path), "--out",
                                   str(root / "out"), "--preset", "test", "--jobs", "1"])
    assert res.exit_code == 0, res.output
    return seg, root / "out"


def test_every_default_configuration_runs_on_k_classes(k_run):
    seg, out = k_run
    doc = json.loads((out / "results.json").read_text())
    assert set(doc["configs"]) == set(MAIN_CONFIGS)
    assert doc["classes"] == ["operating", "scalpel", "forceps"]
    assert doc["dataset"]["classes"] == doc["classes"] and doc["f1_kind"] == "macro f1"
    for name, c in doc["configs"].items():
        assert c["f1_kind"] == "macro f1"
        assert set(c["pooled_f1_per_class"]) == set(doc["classes"])
        conf = np.asarray(c["confusion"])
        assert conf.shape == (len(doc["taus"]), 3, 4)
        assert (conf.sum(axis=(1, 2)) == len(seg)).all()
    for name in ("fusion", "fusion_paper", "late_average"):
        iv = doc["configs"][name]["interval_decision"]
        assert all(0.0 <= v <= 1.0 for v in iv["coverage"])


def test_predictions_are_labels_of_the_k_classes_and_recompute_the_macro_f1(k_run):
    seg, out = k_run
    doc = json.loads((out / "results.json").read_text())
    with np.load(out / "predictions.npz", allow_pickle=False) as z:
        assert z["classes"].tolist() == doc["classes"]
        y = np.asarray(seg.y)
        for name in MAIN_CONFIGS:
            pred = z[f"{name}/none"]
            assert pred.min() >= -1 and pred.max() <= 2
            folds = [X.macro_f1(y[z["fold"] == f], pred[z["fold"] == f], 3) for f in range(3)]
            mean = [np.mean([r[j] for r in folds if r[j] is not None]) for j in range(10)]
            np.testing.assert_allclose(doc["configs"][name]["f1"]["mean"], mean, atol=1e-12)
            np.testing.assert_allclose(doc["configs"][name]["pooled_f1"],
                                       X.macro_f1(y, pred, 3), atol=1e-12)
        iv = z["fusion/none/interval"]
        assert iv.min() >= -1 and iv.max() <= 2


def test_the_report_names_the_classes_and_draws_the_confusion_per_tau_band(k_run):
    _, out = k_run
    md = (out / "report.md").read_text()
    assert "## Per-class F1" in md and "0 `operating`, 1 `scalpel`, 2 `forceps`" in md
    assert "macro-F1" in md and "Set-valued decision with abstention" in md
    for name in MAIN_CONFIGS:
        assert (out / f"confusion_{name}.png").is_file()


def test_a_named_class_without_any_segment_is_refused_before_training():
    seg = toy_k()
    keep = np.flatnonzero(seg.y != 2)
    short = seg.subset(keep)  # keeps the four names; 'hemostat' has no segment left
    with pytest.raises(X.ExperimentError, match=r"no segment has 'hemostat' \(label 2\)"):
        X.evaluate_configs(short, ["dtw"], n_jobs=1)


def test_a_class_missing_from_a_training_fold_is_refused_naming_it():
    from predictors.evaluation import EvaluationError

    seg = toy_k()
    drop = (seg.y == 3) & (np.asarray(seg.subject) != "a")  # only subject a has forceps
    with pytest.raises(EvaluationError, match=r"fold 0 \(leaving out subject 'a'\) lacks "
                                              r"class\(es\) \[3\]"):
        X.evaluate_configs(seg.subset(np.flatnonzero(~drop)), ["dtw"], n_jobs=1)


# --- the instrument task: `earlyturn segment --classes instrument`, `earlyturn run --tasks` ----

@pytest.fixture(scope="module")
def small_room(tmp_path_factory):
    from earlyturn.data.segment import segment_dataset
    from earlyturn.data.simulator import simulate

    root = tmp_path_factory.mktemp("room")
    ds = simulate(root / "ds", subjects=3, trials=2, seed=2)
    return ds, segment_dataset(ds, root / "ds.segments.npz")


def test_segment_classes_instrument_labels_the_same_segments_by_instrument(small_room, tmp_path):
    from earlyturn.commands.data import register as register_data
    from earlyturn.data.segment import instrument_classes, instrument_segments

    ds, binary = small_room
    app = typer.Typer(pretty_exceptions_enable=False)
    register_data(app)
    app.callback()(lambda: None)
    out = tmp_path / "instr.npz"
    res = CliRunner().invoke(app, ["segment", str(ds), str(out), "--classes", "instrument",
                                   "--jobs", "1"])
    assert res.exit_code == 0, res.output
    seg, b = Segments.load(out), Segments.load(binary)
    assert seg.hypotheses == instrument_classes() and seg.hypotheses[0] == "operating"
    assert len(seg.hypotheses) == 7 and seg.onset is not None
    np.testing.assert_array_equal(seg.lengths, b.lengths)
    np.testing.assert_array_equal(seg.y > 0, b.y == 1)
    names = np.asarray(seg.hypotheses)[seg.y]
    np.testing.assert_array_equal(np.where(seg.y > 0, names, ""), seg.instrument)
    # run derives the same labels from the cached binary file
    np.testing.assert_array_equal(instrument_segments(b).y, seg.y)
    bad = CliRunner().invoke(app, ["segment", str(ds), str(tmp_path / "x.npz"), "--classes",
                                   "instruments"])
    assert bad.exit_code != 0 and "must be one of ['binary', 'instrument']" in bad.output


def test_run_adds_the_instrument_task_beside_the_binary_one(small_room, tmp_path, monkeypatch):
    import earlyturn.data.cache as cache
    from earlyturn.configs import budget, get_config

    ds, binary = small_room
    monkeypatch.setattr(cache, "default_dataset", lambda **kw: ds)
    monkeypatch.setattr(cache, "default_segments", lambda **kw: binary)
    monkeypatch.setattr(X, "main_configs", lambda preset: [budget(get_config("logistic"),
                                                                  preset)])
    app = typer.Typer(pretty_exceptions_enable=False)
    register(app)
    app.callback()(lambda: None)
    out = tmp_path / "run"
    res = CliRunner().invoke(app, ["run", "--out", str(out), "--preset", "test", "--jobs", "1",
                                   "--tasks", "binary,instrument"])
    assert res.exit_code == 0, res.output
    doc = json.loads((out / "results.json").read_text())
    assert list(doc["configs"]) == ["logistic"] and doc["f1_kind"] == "f1 of class 1"
    task = doc["tasks"]["instrument"]
    assert task["classes"][0] == "operating" and len(task["classes"]) == 7
    assert task["f1_kind"] == "macro f1" and task["folds"] == doc["folds"]
    assert list(task["configs"]) == ["fusion_paper", "late_average", "lstm", "dtw"]
    for c in task["configs"].values():  # the top level's layout
        assert set(c) >= {"f1", "pof", "poc", "pooled_f1", "folds", "settings", "confusion"}
    assert task["run"]["seconds"] > 0 and doc["run"]["tasks"] == ["binary", "instrument"]
    with np.load(out / "tasks" / "instrument" / "predictions.npz", allow_pickle=False) as z:
        assert z["classes"].tolist() == task["classes"]
        assert z["fusion_paper/none"].max() <= 6 and "fusion_paper/none/interval" in z.files
    md = (out / "report.md").read_text()
    assert "## Task `instrument`: which instrument" in md
    assert (out / "instrument_f1_tau.png").is_file()
    assert (out / "instrument_confusion_fusion_paper.png").is_file()
    only = CliRunner().invoke(app, ["run", "--out", str(tmp_path / "r2"), "--tasks",
                                    "instrument"])
    assert only.exit_code == 2 and "--tasks must include binary" in only.output
