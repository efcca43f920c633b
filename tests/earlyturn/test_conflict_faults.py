"""Conflict under faults (issue 13, item 2): the fault injection and the measurement's
invariants, and a smoke run of ``benchmarks/conflict_faults.py --quick``. Nothing here
asserts how large an effect is: the figures are measured, in docs/detection.md."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from earlyturn.continuous import ContinuousError, ContinuousFusion, ContinuousSettings
from earlyturn.data.recordings_npz import toy_recordings
from earlyturn.detection import FAULT_KINDS, conflict_under_faults, inject_window_fault

ROOT = Path(__file__).resolve().parents[2]


@pytest.fixture(scope="module")
def recs():
    return toy_recordings(subjects=4, per_subject=1, seconds=(20.0, 25.0), missing=0.05,
                          seed=3, frame_rate=25.0)


@pytest.fixture(scope="module")
def fitted(recs):
    return ContinuousFusion(ContinuousSettings(max_train_frames=1000, max_rows=100,
                                               boosting_iter=5)).fit(
        recs.subset(recs.subject != "sub-04"))


@pytest.mark.parametrize("kind", FAULT_KINDS)
def test_a_fault_touches_its_channels_in_its_window_only(kind):
    rng = np.random.default_rng(0)
    x = rng.normal(size=(100, 4))
    cols = np.array([1, 2])
    y = inject_window_fault(x, cols, kind, 30, 60, np.random.default_rng(1))
    same = np.ones_like(x, dtype=bool)
    same[30:60][:, cols] = False
    np.testing.assert_array_equal(y[same], x[same])
    w = y[30:60][:, cols]
    if kind == "dropout":
        assert np.isnan(w).all()
    elif kind == "stuck":
        assert (w == x[30, cols]).all()
    elif kind == "swap":
        assert sorted(map(tuple, w.T.tolist())) == sorted(map(tuple, x[30:60][:, cols].T.tolist()))
        assert not np.array_equal(w, x[30:60][:, cols])
    elif kind == "disagree":
        np.testing.assert_array_equal(w, x[80:100, :][:, cols].tolist() + x[:10][:, cols].tolist())
    else:
        assert np.isfinite(w).all() and not np.allclose(w, x[30:60][:, cols])
    with pytest.raises(ContinuousError, match="kind"):
        inject_window_fault(x, cols, "melted", 0, 1, rng)


def test_the_measurement_is_causal_and_reports_every_fault(fitted, recs):
    test = recs.subset(recs.subject == "sub-04")
    res = conflict_under_faults(fitted, test, kinds=("dropout", "noise"), seed=0)
    assert [(f["sensor"], f["kind"]) for f in res["faults"]] == [
        (s, k) for s in ("s0", "s1") for k in ("dropout", "noise")]
    for f in res["faults"]:
        assert 0 <= f["K_faulty"] <= 1 and 0 <= f["K_healthy"] <= 1
        assert f["auroc"] is None or 0 <= f["auroc"] <= 1
    # a dropped-out sensor's source is vacuous, and so are the all-channel sources: fewer
    # sources, less to conflict; what is measured is how much (docs/detection.md)
    drop = [f for f in res["faults"] if f["kind"] == "dropout"]
    assert all(f["K_faulty"] <= f["K_healthy"] for f in drop)
    # causal: frames before the fault are the healthy run's (the fault starts at T/3)
    L = int(test.lengths[0])
    X = np.asarray(test.X, dtype=np.float64)
    Xf = X.copy()
    Xf[0, :L] = inject_window_fault(X[0, :L], np.array([0, 1]), "noise", L // 3, 2 * L // 3,
                                    np.random.default_rng(0))
    a, b = fitted.run(X, test.lengths), fitted.run(Xf, test.lengths)
    # exact by construction: the same shapes through the same code, and the detector is causal
    np.testing.assert_array_equal(a.conflict[0, : L // 3], b.conflict[0, : L // 3])
    g = res["agreement"]
    assert 0 <= g["share_disagree"] <= 1 and g["K_agree"] is not None


def test_bad_window_is_refused(fitted, recs):
    with pytest.raises(ContinuousError, match="window"):
        conflict_under_faults(fitted, recs.subset(recs.subject == "sub-04"), window=(0.6, 0.2))


@pytest.mark.slow   # two fits in a subprocess: 15-40 s on the shared 2 cores
def test_benchmark_quick_writes_its_tables(tmp_path):
    out = subprocess.run([sys.executable, str(ROOT / "benchmarks" / "conflict_faults.py"),
                          "--quick", "--folds", "1", "--out", str(tmp_path)],
                         capture_output=True, text=True, timeout=300, cwd=ROOT)
    assert out.returncode == 0, out.stderr[-3000:]
    r = json.loads((tmp_path / "conflict_faults.json").read_text())
    assert len(r["pooled"]) == 2 * len(FAULT_KINDS)
    md = (tmp_path / "conflict_faults.md").read_text()
    assert "| s1 | disagree |" in md and "AUROC of K" in md
