"""Fault alarm of the sensor-health detector, leave one subject out, on any segments files.

For every outer fold a :class:`predictors.health.SensorHealth` is fitted on the
training subjects (statistics on three quarters of them, conformal p-values on
the held-out quarter, as the learned fusion does), and the four faults of
:func:`earlyturn.diagnostics.inject_fault` (stuck, noise, offset, two
channels swapped) are injected into each sensor of a seeded subset of the
test subject's segments. The score of a frame is the alarm, the belief that
some sensor is faulty; its AUROC compares the frames after the fault with
the same frames without it (the report's definition), per fault kind and
pooled. Nothing is trained on faults.

Usage::

    python benchmarks/fault_alarm.py                       # default simulated room + robustness set
    python benchmarks/fault_alarm.py --segments a.npz b.npz --out benchmarks/results

Writes ``fault_alarm.json`` and ``fault_alarm.md`` into ``--out``.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from earlyturn.diagnostics import FAULTS, auroc, inject_fault  # noqa: E402
from predictors.health import SensorHealth  # noqa: E402
from predictors.segments import Segments  # noqa: E402

#: Test segments per fold into which faults are injected (the run's diagnostics take 24).
FAULT_SEGMENTS = 48


def evaluate(path: Path, seed: int = 0, max_folds: int | None = None) -> dict:
    seg = Segments.load(path)
    subjects = np.unique(seg.subject)[:max_folds]
    scores: dict[str, list[tuple[np.ndarray, np.ndarray]]] = {}
    t0 = time.perf_counter()
    fit_s = []
    for f, test_subject in enumerate(subjects):
        train = seg.subset(np.flatnonzero(seg.subject != test_subject))
        test = seg.subset(np.flatnonzero(seg.subject == test_subject))
        rng = np.random.default_rng(seed + f)
        test = test.subset(np.sort(rng.permutation(len(test.lengths))[:FAULT_SEGMENTS]))
        t = time.perf_counter()
        health = SensorHealth(seed=seed).fit(train.X, train.sensors, train.lengths,
                                             train.subject)
        fit_s.append(time.perf_counter() - t)
        clean = health.alarm(test.X, test.lengths)
        for j, sensor in enumerate(seg.sensor_names):
            for i, kind in enumerate(FAULTS):
                bad, faulty = inject_fault(test, sensor, kind, seed + f + 31 * j + i)
                if not faulty.any():
                    continue
                alarm = health.alarm(bad.X, bad.lengths)
                scores.setdefault(f"{sensor}:{kind}", []).append((alarm[faulty], clean[faulty]))
        print(f"  {path.name}: fold {f + 1}/{len(subjects)}", file=sys.stderr, flush=True)

    def score(items):
        if not items:
            return None
        b = np.concatenate([x[0] for x in items])
        c = np.concatenate([x[1] for x in items])
        return auroc(np.r_[b, c], np.r_[np.ones(len(b)), np.zeros(len(c))])

    by_kind = {k: score([x for key, v in scores.items() if key.endswith(":" + k) for x in v])
               for k in FAULTS}
    return {"file": str(path), "name": path.stem.split(".")[0], "folds": len(subjects),
            "sensors": list(seg.sensor_names),
            "channels": {s: len(seg.sensor_channels(s)) for s in seg.sensor_names},
            "by_fault": {k: score(v) for k, v in sorted(scores.items())},
            "by_kind": by_kind, "pooled": score([x for v in scores.values() for x in v]),
            "fit_seconds_mean": float(np.mean(fit_s)), "seconds": time.perf_counter() - t0}


def default_files() -> list[Path]:
    from earlyturn.data.cache import cache_dir, default_segments

    out = [Path(default_segments())]
    rob = sorted((cache_dir() / "robustness").glob("*.npz"))
    if not rob:
        print("(no robustness set: python benchmarks/robustness/make_sets.py builds it)",
              file=sys.stderr)
    return out + rob


def render(rows: list[dict]) -> str:
    lines = ["# Fault alarm of the sensor-health detector", "",
             "Leave one subject out; a fault (stuck, noise burst of 3 segment standard "
             "deviations, offset jump of 3, the two channels of largest deviation swapped) is "
             "injected into one sensor of up to "
             f"{FAULT_SEGMENTS} test segments per fold from a random onset in the first 60 % of "
             "each segment; AUROC of the alarm (belief that some sensor is faulty) for the "
             "frames after the onset against the same frames without the fault. The detector "
             "never sees a fault: it learns healthy training subjects only. **Simulated** "
             "files are the project's simulator and its variants; BasicMotions and GunPoint "
             "are real UEA recordings with pseudo-subjects (`benchmarks/robustness/`).", "",
             "| file | sensors (channels) | stuck | noise | offset | swap | **pooled** | fit s |",
             "|---|---|---:|---:|---:|---:|---:|---:|"]

    def f(v):
        return "–" if v is None else f"{v:.3f}"

    for r in rows:
        ch = ", ".join(f"{s} ({n})" for s, n in r["channels"].items())
        lines.append(f"| {r['name']} | {ch} | " + " | ".join(f(r["by_kind"][k]) for k in FAULTS)
                     + f" | **{f(r['pooled'])}** | {r['fit_seconds_mean']:.1f} |")
    pooled = [r["pooled"] for r in rows if r["pooled"] is not None]
    lines += ["", f"Files at or above the 0.9 target: {sum(p >= 0.9 for p in pooled)} of "
              f"{len(pooled)}; median pooled AUROC {np.median(pooled):.3f}.", ""]
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--segments", nargs="*", type=Path, help="segments files (.npz)")
    ap.add_argument("--out", type=Path, default=ROOT / "benchmarks" / "results")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--max-folds", type=int, default=None)
    a = ap.parse_args(argv)
    files = a.segments or default_files()
    rows = [evaluate(p, a.seed, a.max_folds) for p in files]
    a.out.mkdir(parents=True, exist_ok=True)
    (a.out / "fault_alarm.json").write_text(json.dumps(rows, indent=1))
    (a.out / "fault_alarm.md").write_text(render(rows))
    print(render(rows))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
