"""Conflict K of the continuous detector under sensor faults on whole held-out recordings.

Issue 13, item 2, measured: the fused conflict should fall when the sources
agree and rise when one of them is wrong. Per outer fold (leave one subject
out over the ``--folds`` last subjects) a :class:`earlyturn.continuous.ContinuousFusion`
is fitted on the other subjects' recordings (its own settings, nothing
chosen here), and :func:`earlyturn.detection.conflict_under_faults` puts a
fault on one sensor over the middle third of every held-out recording —
``dropout`` (missing, then back), ``stuck``, ``noise`` (+3 sd), ``offset``
(±3 sd), ``swap`` (two channels exchanged), ``disagree`` (the sensor's own
data from half a recording later) — and compares K with the same frames of
the healthy run: mean K, the AUROC of K (faulty frames positive, the same
frames healthy negative; 0.5 = blind, above = K rises, below = K falls), K
in the 2 s after the fault ends, and event F1 and false alarms per minute
under the fault. On the healthy run it also reports mean K where the
sources' arg-max classes agree and where they do not. Nothing is trained or
tuned on faults.

Usage::

    python benchmarks/conflict_faults.py                      # default simulated room, 6 x 2
    python benchmarks/conflict_faults.py --recordings FILE.npz --folds 2 --out benchmarks/results
    python benchmarks/conflict_faults.py --quick --out /tmp/q  # toy recordings, seconds

Writes ``conflict_faults.json`` and ``conflict_faults.md`` into ``--out``.
"""

from __future__ import annotations

import argparse
import json
import os
import shlex
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from earlyturn.continuous import ContinuousFusion, ContinuousSettings  # noqa: E402
from earlyturn.detection import FAULT_KINDS, conflict_under_faults  # noqa: E402


def default_recordings(subjects: int = 6, runs: int = 2):
    """The default simulated room (cached), framed: its first ``subjects`` subjects, runs
    1 .. ``runs`` (as docs/results.md's continuous table: 6 x 2)."""
    from earlyturn.data.cache import default_dataset
    from earlyturn.data.recordings_npz import recordings_from_dataset

    recs = recordings_from_dataset(default_dataset())
    keep_s = list(recs.subjects)[:subjects]
    keep = [i for i, (s, n) in enumerate(zip(recs.subject, recs.recording))
            if s in keep_s and int(str(n).rsplit("-", 1)[1]) <= runs]
    return recs.subset(np.array(keep))


def _fmt(v, f="{:.3f}"):
    return "–" if v is None else f.format(v)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--recordings", type=Path, help="recordings .npz or dataset directory "
                    "(default: the default simulated room, 6 subjects x 2 runs)")
    ap.add_argument("--folds", type=int, default=2, help="held-out subjects (the last ones)")
    ap.add_argument("--quick", action="store_true", help="toy recordings and a tiny fit (smoke)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", type=Path, default=ROOT / "benchmarks" / "results")
    a = ap.parse_args(argv)
    t0 = time.perf_counter()
    if a.quick:
        from earlyturn.data.recordings_npz import toy_recordings

        recs = toy_recordings(subjects=4, per_subject=1, seconds=(20.0, 25.0), missing=0.05,
                              seed=3, frame_rate=25.0)
        settings = ContinuousSettings(max_train_frames=1000, max_rows=100, boosting_iter=5,
                                      seed=a.seed)
        source = "toy_recordings(subjects=4, per_subject=1, frame_rate=25, seed=3) (--quick)"
    else:
        from earlyturn.data.recordings_npz import open_recordings

        recs = open_recordings(a.recordings) if a.recordings else default_recordings()
        settings = ContinuousSettings(seed=a.seed)
        source = str(a.recordings) if a.recordings else \
            "default simulated room (cached), subjects 1-6, runs 1-2"
    subjects = list(recs.subjects)[-max(1, a.folds):]
    folds = []
    for s in subjects:
        t1 = time.perf_counter()
        det = ContinuousFusion(settings).fit(recs.subset(recs.subject != s))
        t2 = time.perf_counter()
        res = conflict_under_faults(det, recs.subset(recs.subject == s), seed=a.seed)
        res.update(subject=str(s), fit_seconds=t2 - t1,
                   measure_seconds=time.perf_counter() - t2)
        folds.append(res)
        print(f"fold {s}: fit {t2 - t1:.0f} s, measured {res['measure_seconds']:.0f} s",
              flush=True)
    # pooled over folds: frame-weighted means of the per-fold means, AUROCs averaged
    pooled = []
    for i, f0 in enumerate(folds[0]["faults"]):
        rows = [f["faults"][i] for f in folds]
        w = np.array([f["frames"] for f in folds], dtype=np.float64)

        def mean(key):
            v = [r[key] for r in rows]
            if any(x is None for x in v):
                return None
            return float(np.average(v, weights=w))
        pooled.append({"sensor": f0["sensor"], "kind": f0["kind"],
                       **{k: mean(k) for k in ("K_faulty", "K_healthy", "auroc", "K_after",
                                               "K_after_healthy", "f1",
                                               "false_alarms_per_minute")}})
    result = {"source": source, "settings": settings.to_dict(), "kinds": list(FAULT_KINDS),
              "folds": folds, "pooled": pooled,
              "command": "python benchmarks/conflict_faults.py "
                         + " ".join(shlex.quote(x) for x in (argv or sys.argv[1:])),
              "seconds": time.perf_counter() - t0, "threads": os.environ.get("OMP_NUM_THREADS")}
    a.out.mkdir(parents=True, exist_ok=True)
    (a.out / "conflict_faults.json").write_text(json.dumps(result, indent=1) + "\n")
    lines = ["# Conflict under sensor faults (continuous detector)", "",
             f"Input: {source}; held-out subjects {', '.join(map(str, subjects))} "
             f"(one fold each, the detector fitted on the others with its default settings). "
             f"A fault on one sensor over the middle third of every held-out recording; K "
             f"compared with the same frames of the healthy run. AUROC of K: faulty frames "
             f"against the same frames healthy (0.5 blind, > 0.5 K rises, < 0.5 K falls). "
             f"\"after\": the 2 s after the fault ends. Command: `{result['command']}` "
             f"({result['seconds']:.0f} s).", "",
             "## Healthy runs: K where the sources agree and where they do not", "",
             "| held-out | mean K | K, sources agree | K, sources disagree | frames disagreeing "
             "| AUROC of K for disagreement | event F1 | false alarms / min |",
             "|---|---:|---:|---:|---:|---:|---:|---:|"]
    for f in folds:
        g, h = f["agreement"], f["healthy"]
        lines.append(f"| {f['subject']} | {_fmt(h['K_mean'])} | {_fmt(g['K_agree'])} | "
                     f"{_fmt(g['K_disagree'])} | {_fmt(g['share_disagree'], '{:.1%}')} | "
                     f"{_fmt(g['auroc_disagree'])} | {_fmt(h['f1'])} | "
                     f"{_fmt(h['false_alarms_per_minute'])} |")
    lines += ["", "## Faults (pooled over the held-out subjects, frame-weighted)", "",
              "| sensor | fault | K healthy | K faulty | AUROC of K | K after (healthy) | "
              "event F1 | false alarms / min |", "|---|---|---:|---:|---:|---:|---:|---:|"]
    for p in pooled:
        lines.append(f"| {p['sensor']} | {p['kind']} | {_fmt(p['K_healthy'])} | "
                     f"{_fmt(p['K_faulty'])} | {_fmt(p['auroc'])} | {_fmt(p['K_after'])} "
                     f"({_fmt(p['K_after_healthy'])}) | {_fmt(p['f1'])} | "
                     f"{_fmt(p['false_alarms_per_minute'])} |")
    (a.out / "conflict_faults.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
