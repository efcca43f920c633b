"""earlyturn.continuous (the evidential detector on whole recordings, its act-now rule) and
``earlyturn detect`` (issue 13)."""

from __future__ import annotations

import json

import numpy as np
import pytest
from typer.testing import CliRunner

from earlyturn.cli import app
from earlyturn.continuous import (ActRule, ContinuousError, ContinuousFileError,
                                  ContinuousFusion, ContinuousSettings, DetectionCost,
                                  fire_rule, fit_rule, request_scores)
from earlyturn.data.recordings_npz import toy_recordings

SMALL = ContinuousSettings(max_train_frames=1500, max_rows=300, boosting_iter=8)


@pytest.fixture(scope="module")
def recs():
    return toy_recordings(subjects=4, per_subject=2, seconds=(25.0, 35.0), missing=0.05, seed=3)


@pytest.fixture(scope="module")
def fitted(recs):
    train = recs.subset(recs.subject != "sub-04")
    return ContinuousFusion(SMALL).fit(train)


@pytest.fixture(scope="module")
def test_recs(recs):
    return recs.subset(recs.subject == "sub-04")


# -- the detector ---------------------------------------------------------------------------

def test_outputs_are_masses_and_intervals(fitted, test_recs):
    out = fitted.run(test_recs.X, test_recs.lengths)
    R, T = test_recs.n_recordings, test_recs.max_length
    assert out.mass.shape == (R, T, 8) and out.pignistic.shape == (R, T, 3)
    valid = test_recs.valid
    np.testing.assert_allclose(out.mass[valid].sum(-1), 1.0, atol=1e-9)
    assert (out.belief[valid] <= out.plausibility[valid] + 1e-12).all()
    assert ((out.conflict[valid] >= 0) & (out.conflict[valid] <= 1)).all()
    np.testing.assert_allclose(out.pignistic[valid].sum(-1), 1.0, atol=1e-9)
    assert np.isnan(out.belief[~valid]).all()
    info = fitted.info_
    assert info["half_life_frames"] > 0 and set(info["reliabilities"]) == set(fitted.source_names_)
    assert fitted.source_names_ == ["logistic:s0", "logistic:s1", "logistic:all", "boosting:all"]


def test_causal_by_truncation(fitted, test_recs):
    x = test_recs.frames(0)
    full = fitted.run(x)
    for cut in (1, 7, 60, x.shape[0] - 3):
        part = fitted.run(x[:cut])
        np.testing.assert_allclose(part.mass[0], full.mass[0, :cut], rtol=0, atol=1e-12)
        np.testing.assert_allclose(part.conflict[0], full.conflict[0, :cut], rtol=0, atol=1e-12)
        assert (part.fired[0] == full.fired[0, :cut]).all()


def test_step_equals_batch(fitted, test_recs):
    T = int(test_recs.lengths.min())
    X = np.array(test_recs.X[:, :T])
    X[1, 30:50, :2] = np.nan                                # a dropout of sensor s0
    out = fitted.run(X)
    fitted.reset()
    steps = [fitted.step(X[:, t]) for t in range(T)]
    for name in ("mass", "conflict", "belief", "plausibility", "pignistic"):
        got = np.stack([getattr(s, name) for s in steps], axis=1)
        np.testing.assert_allclose(got, getattr(out, name), rtol=0, atol=1e-9, err_msg=name)
    fired = np.stack([s.fired for s in steps], axis=1)
    assert (fired == out.fired).all()
    trig = fitted.triggers(out)
    labels = np.stack([s.label for s in steps], axis=1)
    assert (labels[trig[0], trig[1]] == trig[2]).all()
    fitted.reset()
    one = [fitted.step(X[0, t]) for t in range(5)]                 # one stream, (C,)
    np.testing.assert_allclose([s.belief for s in one], out.belief[0, :5], atol=1e-9)
    with pytest.raises(ContinuousError, match="streams so far"):
        fitted.step(X[:, 5])
    fitted.reset()


def test_save_load_round_trip(fitted, test_recs, tmp_path):
    path = fitted.save(tmp_path / "model")
    assert path.name == "continuous.json" and (tmp_path / "model" / "continuous.npz").exists()
    again = ContinuousFusion.load(tmp_path / "model")
    a, b = fitted.run(test_recs.X, test_recs.lengths), again.run(test_recs.X, test_recs.lengths)
    np.testing.assert_array_equal(a.mass, b.mass)   # exact: a file round trip, same code and shapes
    assert again.rule_ == fitted.rule_
    with np.load(tmp_path / "model" / "continuous.npz", allow_pickle=False) as npz:
        assert all(npz[k].dtype != object for k in npz.files)
    with pytest.raises(ContinuousFileError, match="no such config"):
        ContinuousFusion.load(tmp_path / "nowhere")
    bad = json.loads(path.read_text())
    bad["format"] = "other"
    (tmp_path / "bad").mkdir()
    (tmp_path / "bad" / "continuous.json").write_text(json.dumps(bad))
    with pytest.raises(ContinuousFileError, match="not a continuous-detector config"):
        ContinuousFusion.load(tmp_path / "bad")


def test_bad_input(fitted, recs):
    with pytest.raises(ContinuousError, match="channels it was fitted on"):
        fitted.run(np.zeros((10, 3)))
    with pytest.raises(ContinuousError, match="not fitted"):
        ContinuousFusion().run(np.zeros((10, 4)))
    with pytest.raises(ContinuousError, match="two subjects"):
        ContinuousFusion(SMALL).fit(recs.subset(recs.subject == "sub-01"))
    with pytest.raises(ContinuousError, match="FramedRecordings"):
        ContinuousFusion(SMALL).fit(np.zeros((2, 10, 4)))
    with pytest.raises(ContinuousError, match="'false_alarm'"):
        DetectionCost(false_alarm=-1)


def test_request_scores_on_a_known_mass():
    m = np.zeros(8)
    m[1], m[2], m[6], m[7] = 0.2, 0.3, 0.1, 0.4          # {bg}, {a}, {a, b}, Ω
    bel, pl, betp = request_scores(m)
    assert bel == pytest.approx(0.4) and pl == pytest.approx(0.8)
    np.testing.assert_allclose(betp, [0.2 + 0.4 / 3, 0.3 + 0.05 + 0.4 / 3, 0.05 + 0.4 / 3])


# -- the act-now rule -----------------------------------------------------------------------

def _state_machine(s, rule):
    out, run, armed = np.zeros(len(s), dtype=bool), 0, True
    for t, v in enumerate(s):
        v = -np.inf if np.isnan(v) else v
        if v < rule.rearm_level:
            armed = True
        run = run + 1 if v > rule.threshold else 0
        if armed and run == rule.persistence:
            out[t], armed = True, False
    return out


@pytest.mark.parametrize("seed", range(6))
def test_fire_rule_equals_the_state_machine(seed):
    rng = np.random.default_rng(seed)
    s = np.clip(np.cumsum(rng.normal(0, 0.15, (3, 300)), axis=1) % 1.0, 0, 1)
    s[1, 40:45] = np.nan
    for rule in (ActRule(0.5, 1, 1.0), ActRule(0.6, 3, 0.5), ActRule(0.3, 5, 0.0)):
        got = fire_rule(s, rule)
        for r in range(3):
            assert (got[r] == _state_machine(s[r], rule)).all()


def test_rule_fires_once_per_excursion_and_rearms():
    s = np.zeros(60)
    s[10:30] = 0.9
    s[18] = 0.6                      # a dip above the re-arm level (0.4): no second trigger
    s[40:50] = 0.9
    rule = ActRule(0.8, 2, 0.5)
    assert np.flatnonzero(fire_rule(s, rule)).tolist() == [11, 41]
    s[18] = 0.1                      # below it: re-armed, fires again in the same excursion
    assert np.flatnonzero(fire_rule(s, rule)).tolist() == [11, 20, 41]
    s[18] = 0.6
    assert np.flatnonzero(fire_rule(s, ActRule(0.8, 2, 1.0))).tolist() == [11, 20, 41]
    assert np.flatnonzero(fire_rule(s, rule, lengths=[30])).tolist() == [11]


def _scored_stream(seed=0):
    rng = np.random.default_rng(seed)
    T, on = 4000, np.arange(100, 3900, 130)
    s = rng.uniform(0, 0.6, T)
    for a in rng.choice(T - 20, 80, replace=False):        # background bursts: false alarms
        s[a: a + rng.integers(1, 13)] = rng.uniform(0.6, 1.0)
    for a in on:                                            # events: a ramp from 0.6 to 0.9
        s[a: a + 40] = np.linspace(0.6, 0.9, 40)
    ev = (np.zeros(on.size, int), on, on + 40, np.ones(on.size, int))
    return s[None], ev, np.array([T])


def test_cost_fit_prefers_fewer_false_alarms_when_they_cost_more():
    from predictors.evaluation import event_metrics

    s, ev, L = _scored_stream()
    fas = []
    for c_fa in (0.05, 1.0, 20.0):
        rule, info = fit_rule(s, ev, L, 20.0, DetectionCost(false_alarm=c_fa, delay=0.0))
        rows, frames = np.nonzero(fire_rule(s, rule, L))
        m = event_metrics((rows, frames, np.ones_like(rows)), ev, L, 20.0)
        assert info["metrics"]["false_alarms"] == m.pooled["false_alarms"]
        fas.append(m.pooled["false_alarms"])
    assert fas[0] >= fas[1] >= fas[2]
    assert fas[2] < fas[0]


def test_cost_fit_waits_less_when_delay_costs_more():
    s, ev, L = _scored_stream(1)
    slow, _ = fit_rule(s, ev, L, 20.0, DetectionCost(delay=0.0))
    fast, info = fit_rule(s, ev, L, 20.0, DetectionCost(delay=1.0, false_alarm=0.01))
    assert (fast.persistence, fast.threshold) <= (slow.persistence, slow.threshold)
    assert info["metrics"]["latency_fraction"] <= 0.2


# -- earlyturn detect -----------------------------------------------------------------------

FAST = ["--max-train-frames", "800", "--boosting-iter", "5"]


@pytest.fixture(scope="module")
def tiny_file(tmp_path_factory):
    path = tmp_path_factory.mktemp("rec") / "tiny.npz"
    toy_recordings(subjects=3, per_subject=2, seconds=(20.0, 25.0), seed=1).save(path)
    return path


def test_cli_end_to_end(tiny_file, tmp_path):
    out = tmp_path / "det"
    res = CliRunner().invoke(app, ["detect", "--recordings", str(tiny_file), "--out", str(out),
                                   *FAST])
    assert res.exit_code == 0, res.output
    for name in ("detections.csv", "baseline_detections.csv", "results.json", "report.md",
                 "figures/latency.png", "figures/sub-01_run-1.png"):
        assert (out / name).is_file(), name
    head = (out / "detections.csv").read_text().splitlines()
    assert head[0] == "recording,frame,label,score"
    data = json.loads((out / "results.json").read_text())
    assert set(data["pooled"]) == {"continuous", "baseline"}
    assert len(data["per_fold"]["continuous"]) == 3 and len(data["folds"]) == 3
    assert all(f["half_life_frames"] > 0 and 0 <= f["rule"]["threshold"] < 1
               for f in data["folds"])
    report = (out / "report.md").read_text()
    assert "| ours (evidential" in report and "| baseline (window logistic)" in report
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".det.")]   # no temporary


def _run(args):
    return CliRunner().invoke(app, ["detect", *args, *FAST])


def test_cli_bad_inputs_exit_2_and_write_nothing(tiny_file, tmp_path):
    from earlyturn.data.recordings_npz import FramedRecordings

    out = tmp_path / "out"
    res = _run(["--recordings", str(tmp_path / "missing.npz"), "--out", str(out)])
    assert res.exit_code == 2 and "does not exist" in res.output
    two = FramedRecordings.load(tiny_file)
    two = two.subset(np.flatnonzero(two.subject != "sub-03"))
    two.save(tmp_path / "two.npz")
    res = _run(["--recordings", str(tmp_path / "two.npz"), "--out", str(out)])
    assert res.exit_code == 2 and "at least three subjects" in res.output
    arrays = dict(np.load(tiny_file, allow_pickle=False))
    arrays["event_offset"] = arrays["event_offset"].copy()
    arrays["event_offset"][0] = arrays["lengths"][arrays["event_recording"][0]] + 5
    np.savez(tmp_path / "outside.npz", **arrays)
    res = _run(["--recordings", str(tmp_path / "outside.npz"), "--out", str(out)])
    assert res.exit_code == 2 and "outside its recording" in res.output
    assert not out.exists()
    (tmp_path / "afile").write_text("x")
    res = _run(["--recordings", str(tiny_file), "--out", str(tmp_path / "afile")])
    assert res.exit_code == 2
    res = _run(["--recordings", str(tiny_file), "--out", str(out), "--c-fa", "-1"])
    assert res.exit_code == 2 and "false_alarm" in res.output
    assert not out.exists()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["afile", "outside.npz", "two.npz"]


def test_no_test_subject_reaches_any_fit(tiny_file, monkeypatch):
    """A spy on every fit: the sources', the calibrator's (inside ContinuousFusion.fit) and
    the baseline's, fold by fold."""
    from earlyturn.data.recordings_npz import FramedRecordings
    from earlyturn.detection import detect
    from predictors.window_baseline import WindowBaseline

    recs = FramedRecordings.load(tiny_file)
    seen: dict[str, list] = {"fit": [], "sources": [], "baseline": []}
    fit, fit_sources, base_fit = (ContinuousFusion.fit, ContinuousFusion._fit_sources,
                                  WindowBaseline.fit)

    def spy_fit(self, r):
        seen["fit"].append(set(r.subject.tolist()))
        return fit(self, r)

    def spy_sources(self, r):
        seen["sources"].append(set(r.subject.tolist()))
        return fit_sources(self, r)

    def spy_base(self, X, y, lengths=None, **kw):
        seen["baseline"].append(np.asarray(X))
        return base_fit(self, X, y, lengths, **kw)

    monkeypatch.setattr(ContinuousFusion, "fit", spy_fit)
    monkeypatch.setattr(ContinuousFusion, "_fit_sources", spy_sources)
    monkeypatch.setattr(WindowBaseline, "fit", spy_base)
    detect(recs, settings=ContinuousSettings(max_train_frames=800, boosting_iter=5), n_jobs=1)
    subjects = list(recs.subjects)
    assert len(seen["fit"]) == len(subjects) and len(seen["sources"]) == 2 * len(subjects)
    for i, s in enumerate(subjects):
        assert s not in seen["fit"][i]
        assert s not in seen["sources"][2 * i] | seen["sources"][2 * i + 1]
        assert seen["sources"][2 * i] < seen["fit"][i]          # the held-out subjects left out
        X = seen["baseline"][i]
        for r in np.flatnonzero(recs.subject == s):
            x = recs.frames(int(r))[:50]
            assert not any(np.array_equal(row[:50], x, equal_nan=True) for row in X)


def test_the_steps_window_statistics_are_the_batch_ones_to_the_bit():
    """ContinuousFusion.step computes the last row of the window statistics alone; it must be
    the bits of predictors.window_baseline._one_recording's last row (so step = run holds
    however the trees split)."""
    from earlyturn.continuous import _last_window_stats
    from predictors.window_baseline import _one_recording

    rng = np.random.default_rng(0)
    for C in (1, 4, 17):
        for w in (1, 2, 10, 40):
            for n in range(1, w + 1):
                x = rng.normal(size=(n, C)) * 10 ** rng.uniform(-3, 3)
                x[rng.random(x.shape) < 0.25] = np.nan
                np.testing.assert_array_equal(_last_window_stats(x, w), _one_recording(x, w)[-1])
