"""The boosting configuration with and without early stopping on held-out segments.

Leave-one-subject-out pooled F1 of class 1 per τ (a -1 counts as wrong) of
the ``boosting`` configuration of ``earlyturn run``, fitted two ways on the
same folds:

``held-out segments``
    the default: :class:`predictors.prefix_stats.PrefixStatsSource` holds out
    a seeded tenth of the training *segments* (every prefix of a segment on one
    side) and stops when their log-loss has not improved for 10 iterations;
``scikit-learn default``
    ``validation_fraction=None``: scikit-learn's own early stopping, on above
    10,000 samples a random tenth of the *rows* (prefixes of the segments it
    trains on, and copies of its own rows).

Run::

    .venv/bin/python benchmarks/boosting_early_stopping.py FILE.npz [FILE.npz ...]

(with no file: the default simulated room, made or read from the cache).
Writes ``benchmarks/results/boosting_early_stopping.{md,json}``.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path
from unittest import mock

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from earlyturn.configs import budget, get_config  # noqa: E402
from earlyturn.experiments import evaluate_configs  # noqa: E402
from predictors.prefix_stats import PrefixStatsSource  # noqa: E402
from predictors.segments import Segments  # noqa: E402

VARIANTS = ("held-out segments", "scikit-learn default")


def evaluate(seg: Segments, variant: str, jobs: int) -> dict:
    """Pooled F1 per τ and the boosting iterations of every fold, for one variant."""
    cfg = budget(get_config("boosting"), "run")
    original = PrefixStatsSource.__init__

    def plain(self, *args, **kw):   # the scikit-learn default: no held-out segments
        kw["validation_fraction"] = None
        original(self, *args, **kw)

    t0 = time.perf_counter()
    if variant == VARIANTS[1]:
        # the folds run in this process (jobs=1) so that the patch reaches them
        with mock.patch.object(PrefixStatsSource, "__init__", plain):
            res = evaluate_configs(seg, [cfg], n_jobs=1)
    else:
        res = evaluate_configs(seg, [cfg], n_jobs=jobs)
    entry = res["configs"]["boosting"]["scenarios"]["none"]
    return {"pooled_f1": [round(float(v), 4) for v in entry["pooled_f1"]],
            "wall_seconds": round(time.perf_counter() - t0, 1)}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("files", nargs="*", type=Path)
    ap.add_argument("--jobs", type=int, default=2)
    ap.add_argument("--out", type=Path, default=ROOT / "benchmarks" / "results"
                    / "boosting_early_stopping")
    a = ap.parse_args(argv)
    files = list(a.files)
    if not files:
        from earlyturn.data.cache import default_segments

        files = [Path(default_segments(progress=True))]
    doc: dict = {"what": __doc__.split("\n\n")[0], "sets": {}}
    lines = ["# Boosting: early stopping on held-out segments against scikit-learn's default",
             "", "Leave-one-subject-out pooled F1 of class 1 at τ = 0.1 … 1.0 of the `boosting` "
             "configuration (`run` preset); the same folds for both. **Simulated** files are "
             "the project's simulator and its variants. Wall seconds are not a speed "
             "comparison: the held-out variant runs its folds in `--jobs` processes, the "
             "default in one (the patch that switches it off must reach the folds).", ""]
    for path in files:
        seg = Segments.load(path)
        rows = {}
        for variant in VARIANTS:
            print(f"{path.name}: {variant} ...", file=sys.stderr, flush=True)
            rows[variant] = evaluate(seg, variant, a.jobs)
        taus = [0.1, 0.2, 0.3, 0.4, 0.5, 0.6, 0.7, 0.8, 0.9, 1.0]
        doc["sets"][path.name] = rows
        lines += [f"## {path.name} ({seg.n_segments} segments, "
                  f"{len(np.unique(seg.subject))} subjects, {seg.n_channels} channels)", "",
                  "| variant | " + " | ".join(f"{t:g}" for t in taus) + " | wall s |",
                  "|---|" + "---:|" * (len(taus) + 1)]
        for variant, r in rows.items():
            lines.append(f"| {variant} | " + " | ".join(f"{v:.3f}" for v in r["pooled_f1"])
                         + f" | {r['wall_seconds']} |")
        lines.append("")
    a.out.parent.mkdir(parents=True, exist_ok=True)
    a.out.with_suffix(".json").write_text(json.dumps(doc, indent=1) + "\n", encoding="utf-8")
    a.out.with_suffix(".md").write_text("\n".join(lines) + "\n", encoding="utf-8")
    print("\n".join(lines))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
