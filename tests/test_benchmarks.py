"""The speed scripts of ``benchmarks/`` run and print their targets (smoke runs, tiny sizes; no timing asserted)."""

from __future__ import annotations

import importlib.util
import subprocess
import sys
from pathlib import Path

import pytest

BENCH = Path(__file__).resolve().parents[1] / "benchmarks"


def _run(script: str, *args: str, env_extra: dict[str, str] | None = None) -> str:
    import os
    env = {**os.environ, **(env_extra or {})}
    out = subprocess.run([sys.executable, str(BENCH / script), *args], capture_output=True, text=True,
                         timeout=600, env=env, cwd=BENCH.parent)
    assert out.returncode == 0, out.stderr[-3000:]
    return out.stdout


@pytest.mark.parametrize("jit", ["1", "0"])
def test_fusion_benchmark_runs_small(jit):
    text = _run("bench_fusion.py", "--frames", "4000", "--stream-frames", "50", "--repeat", "1",
                env_extra={"EVIDENCE_JIT": jit})
    assert f"compiled kernels {'on' if jit == '1' else 'off'}" in text
    for row in ("the fusion's own work", "same, gross", "numpy routes", "streaming step, 5 sources"):
        assert row in text, row
    assert "nan" not in text  # every time and ratio is a number


@pytest.mark.skipif(any(importlib.util.find_spec(m) is None for m in ("pyds", "pybelief", "torchbelief")),
                    reason="the peers are in the 'bench' extra: pip install -e '.[bench]'")
def test_evidence_benchmark_runs_quick(tmp_path):
    out = tmp_path / "evidence.md"
    text = _run("bench_evidence.py", "--quick", "--out", str(out))
    table = out.read_text()
    for mode in ("(cold)", "(warm)"):
        for kind in ("pre-validated", "validation included"):
            assert f"{mode} | torchbelief / earlyturn ({kind}) |" in table
    assert "numpy routes (EVIDENCE_JIT=0)" in text


@pytest.mark.parametrize("jit", ["1", "0"])
def test_sparse_benchmark_runs_quick_and_writes_its_results(tmp_path, jit):
    """bench_sparse.py --quick: every contender, the ratios, the agreement checks, the Markdown and the JSON."""
    import json

    out = tmp_path / "sparse.md"
    text = _run("bench_sparse.py", "--quick", "--out", str(out), env_extra={"EVIDENCE_JIT": jit})
    for row in ("earlyturn one fold", "earlyturn two calls", "earlyturn Fusion.run", "numpy route",
                "validation included", "per-mass loop", "fastest per-mass loop", "agreement: dense Mass vs SparseMass",
                "n = 64"):
        assert row in text, row
    assert "nan" not in text
    r = json.loads(out.with_suffix(".json").read_text())
    assert r["compiled_kernels"] is (jit == "1")
    assert r["machine"]["logical_cpus"] and r["frames"] == 400
    dense = next(x for x in r["ratios"] if x["workload"].startswith("dense Mass vs SparseMass"))
    assert dense["met"] is True and dense["value"] <= 1e-12
    assert all(v < 1e-10 for v in r["agreement"].values())
    md = out.read_text()
    assert md.startswith("# Sparse core benchmark") and "| fastest per-mass loop" in md and "Machine:" in md


def _soak_module():
    spec = importlib.util.spec_from_file_location("soak_live", BENCH / "soak_live.py")
    mod = importlib.util.module_from_spec(spec)
    sys.modules.setdefault("soak_live", mod)  # dataclasses look their module up there
    spec.loader.exec_module(sys.modules["soak_live"])
    return sys.modules["soak_live"]


def test_soak_schedule_is_seeded_cycles_the_kinds_and_leaves_time_to_recover():
    soak = _soak_module()
    sensors = ("myo", "epoc", "kinect")
    a = soak.schedule(1800.0, 3, sensors)
    assert a == soak.schedule(1800.0, 3, sensors) and a != soak.schedule(1800.0, 4, sensors)
    assert a[0].start == 20.0 and a[-1].end <= 1800.0 - 10.0
    assert all(f.end + 6.0 <= g.start for f, g in zip(a, a[1:]))  # one at a time
    for i in range(0, len(a) - 3, 4):  # every round has each kind once
        assert sorted(f.kind for f in a[i:i + 4]) == sorted(soak.KINDS)
    assert all((f.shift > 0) == (f.kind == "jump_forward") for f in a if "jump" in f.kind)
    assert {f.sensor for f in a} == set(sensors)


def test_soak_injector_stalls_restarts_and_shifts_only_the_faulted_sensor():
    soak = _soak_module()

    class Sim:
        names = ("Myo-EMG", "Myo-IMU", "Kinect-Body")

        def __init__(self):
            self.open = set(self.names)

        def set_open(self, name, up):
            (self.open.add if up else self.open.discard)(name)

    sim = Sim()
    inj = soak.Injector(sim, [soak.Fault("stall", "myo", 1.0, 1.0),
                              soak.Fault("restart", "myo", 3.0, 1.0),
                              soak.Fault("jump_backward", "kinect", 5.0, 1.0, -2.5)])
    assert inj("Myo-EMG", 0.5) == 0.0
    assert inj("Myo-EMG", 1.5) is None and inj("Kinect-Body", 1.6) == 0.0
    assert inj("Myo-IMU", 3.1) is None and sim.open == {"Kinect-Body"}
    assert inj("Kinect-Body", 3.5) == 0.0
    assert inj("Myo-EMG", 4.2) == 0.0 and sim.open == set(Sim.names)  # reopened at its end
    assert inj("Kinect-Body", 5.5) == -2.5 and inj("Myo-EMG", 5.6) == 0.0
    assert inj("Kinect-Body", 6.0) == 0.0


def test_soak_live_runs_a_short_session_with_faults_and_writes_its_results(tmp_path):
    """About 35 s: 9 s of live fusion (``earlyturn live`` in its own process) with faults."""
    import json

    # a lead of 12 s for `earlyturn live` to start; on a loaded machine (the suite's other
    # worker, other jobs) it may still start after frame 0, and its consumer then misses the
    # first frames, which the figures below allow
    _run("soak_live.py", "--minutes", "0.15", "--sample-every", "1", "--lead", "12",
         "--out", str(tmp_path))
    r = json.loads((tmp_path / "soak_live.json").read_text())
    assert r["live_exit_status"] == 0 and r["live_summary"]["frames"] == 180
    assert r["frames"]["expected"] == 180 and r["frames"]["received"] > 60
    assert r["faults"]["n"] >= 1 and len(r["faults"]["each"]) == r["faults"]["n"]
    assert r["latency_ms"]["all"]["n"] > 40 and r["rss"]["samples"]
    assert r["rss"]["judged"] is False and r["verdicts"]["memory flat"] is None
    md = (tmp_path / "soak_live.md").read_text()
    assert md.startswith("# Soak") and "2 cores shared" in md and "MiB/hour" in md


def test_workflow_benchmark_runs_on_a_small_file_and_the_workflow_helps(tmp_path):
    """workflow_context.py on synthetic trials drawn from the procedure: sensors that carry
    no instrument information, so whatever the fused result gains over them is the
    workflow's; the JSON and Markdown are written."""
    import json

    import numpy as np

    from context.workflow import abdominal_incision_closure
    from predictors.segments import Segments

    rng = np.random.default_rng(0)
    proc = abdominal_incision_closure()
    rows = []
    for s in range(4):
        for trial in range(2):
            rows += [(f"sub-{s}", trial + 1, i) for _, i in proc.sample_requests(rng)]
    n = len(rows)
    seg = Segments(X=rng.normal(size=(n, 6, 3)), lengths=np.full(n, 6), y=np.ones(n, int),
                   subject=np.array([r[0] for r in rows]), trial=np.array([r[1] for r in rows]),
                   instrument=np.array([r[2] for r in rows]),
                   channels=np.array(["a.x", "a.y", "b.x"]), sensors=np.array(["a", "a", "b"]),
                   frame_rate=20.0)
    path = seg.save(tmp_path / "trials.npz")
    out = tmp_path / "res"
    text = _run("workflow_context.py", "--segments", str(path), "--quick", "--out", str(out))
    assert "Which instrument" in text
    res = json.loads((out / "workflow_context.json").read_text())
    assert (out / "workflow_context.md").exists() and res["folds"] == 3
    for tau in ("0.1", "1.0"):
        by = res["by_tau"]
        assert by["fused"][tau]["accuracy"] > by["sensors"][tau]["accuracy"] + 0.2
    assert min(res["reliability"]) > 0.9          # the trials follow the procedure


@pytest.mark.skipif(importlib.util.find_spec("aeon") is None,
                    reason="aeon is in the 'test' and 'bench' extras: pip install -e '.[test]'")
def test_teaser_benchmark_runs_quick_and_writes_its_results(tmp_path):
    """bench_teaser.py --quick: TEASER and ours on a slice of ItalyPowerDemand, TEASER on a toy room."""
    import json

    text = _run("bench_teaser.py", "--quick", "--out", str(tmp_path))
    r = json.loads((tmp_path / "teaser.json").read_text())
    s = r["uea"]["sets"]["ItalyPowerDemand"]
    own = s["teaser"]["own"]
    assert 0 <= own["accuracy"] <= 1 and 0 < own["earliness"] <= 1
    assert abs(own["hm"] - 2 * own["accuracy"] * (1 - own["earliness"])
               / (own["accuracy"] + 1 - own["earliness"])) < 1e-9
    for m in (s["teaser"]["forced"], s["teaser"]["own_by_tau"], *s["ours"].values()):
        assert len(m["macro_f1"]) == 10 and all(0 <= v <= 1 for v in m["accuracy"])
    assert set(s["ours"]) == {"fusion", "boosting"}
    # L = 24: the first checkpoint is 8 points, so nothing is decided at τ = 0.1 (3 points)
    assert s["teaser"]["forced"]["decided"][0] == 0 and s["teaser"]["forced"]["decided"][-1] == 1
    assert r["room"]["n_tested"] > 0 and len(r["room"]["pooled_f1"]["teaser_forced"]) == 10
    assert r["uea"]["machine"]["logical_cpus"] and r["uea"]["command"].endswith("--quick --out " + str(tmp_path))
    md = (tmp_path / "teaser.md").read_text()
    assert md.startswith("# TEASER (aeon)") and "| ItalyPowerDemand |" in md and "TEASER forced" in md
    assert " nan" not in md and "nan /" not in md  # every figure is a number
    assert "TEASER" in text


def test_boosting_early_stopping_benchmark_compares_the_two_stoppings(tmp_path, monkeypatch):
    """boosting_early_stopping.py on a toy file: both variants on the same folds, and the
    scikit-learn-default variant really fits without held-out segments."""
    import importlib.util
    import json

    from predictors.prefix_stats import PrefixStatsSource
    from tests.earlyturn.test_experiments import toy_segments

    seg = toy_segments(subjects=("a", "b", "c"), per_class=12, length=24, seed=5)
    path = seg.save(tmp_path / "toy.npz")
    spec = importlib.util.spec_from_file_location(
        "boosting_early_stopping", BENCH / "boosting_early_stopping.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    seen = []
    original = PrefixStatsSource.__init__

    def spy(self, *args, **kw):
        original(self, *args, **kw)
        seen.append(self.validation_fraction)

    monkeypatch.setattr(PrefixStatsSource, "__init__", spy)
    assert mod.main([str(path), "--jobs", "1", "--out", str(tmp_path / "b")]) == 0
    doc = json.loads((tmp_path / "b.json").read_text())
    rows = doc["sets"]["toy.npz"]
    assert set(rows) == set(mod.VARIANTS)
    assert all(len(r["pooled_f1"]) == 10 for r in rows.values())
    assert 0.1 in seen and None in seen          # one fit each way at least
    assert "held-out segments" in (tmp_path / "b.md").read_text()
