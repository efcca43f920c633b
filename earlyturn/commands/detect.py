"""The ``earlyturn detect`` verb: leave-one-subject-out continuous detection on whole recordings.

``register(app)`` adds it to the typer app of :mod:`earlyturn.cli`. The work is
:func:`earlyturn.detection.detect` and :func:`earlyturn.detection.write_outputs`;
documented in ``docs/cli.md``.
"""

from __future__ import annotations

import shlex
import sys
import time
from pathlib import Path
from typing import Annotated

import typer

__all__ = ["register", "detect_cmd"]


def detect_cmd(
        recordings: Annotated[Path, typer.Option(
            "--recordings", help="A dataset directory (earlyturn simulate) or a recordings .npz "
                                 "(docs/data.md).")],
        out: Annotated[Path, typer.Option("--out", help="Output directory (created; files in "
                                                         "it replaced).")],
        jobs: Annotated[int, typer.Option("--jobs", "-j", min=1,
                                          help="Parallel processes over the folds.")] = 1,
        c_fa: Annotated[float, typer.Option("--c-fa", help="Cost of a false alarm.")] = 1.0,
        c_miss: Annotated[float, typer.Option("--c-miss", help="Cost of a missed event.")] = 1.0,
        c_delay: Annotated[float, typer.Option("--c-delay",
                                               help="Cost of each frame of delay.")] = 0.01,
        c_repeat: Annotated[float, typer.Option("--c-repeat",
                                                help="Cost of a repeat trigger.")] = 0.5,
        seed: Annotated[int, typer.Option(help="Seed of every draw (validation subjects, "
                                               "training frames, calibration rows).")] = 0,
        max_train_frames: Annotated[int, typer.Option(
            min=10, help="Training frames of each source (seeded draw).")] = 20_000,
        boosting_iter: Annotated[int, typer.Option(
            min=1, help="Boosting iterations of the all-channel trees.")] = 100,
) -> None:
    """Detect requests on whole recordings, leave-one-subject-out: ours vs the window
    baseline (detections.csv, baseline_detections.csv, results.json, report.md, figures/)."""
    from earlyturn.continuous import ContinuousSettings, DetectionCost
    from earlyturn.data.recordings_npz import open_recordings
    from earlyturn.detection import detect, write_outputs

    t0 = time.perf_counter()
    cost = DetectionCost(false_alarm=c_fa, miss=c_miss, delay=c_delay, repeat=c_repeat)
    settings = ContinuousSettings(cost=cost, seed=seed, max_train_frames=max_train_frames,
                                  boosting_iter=boosting_iter)
    if out.exists() and not out.is_dir():
        raise typer.BadParameter(f"{out} is a file; expected a directory", param_hint="--out")
    recs = open_recordings(recordings)
    result = detect(recs, settings=settings, n_jobs=jobs, progress=True)
    run_info = {"command": "earlyturn " + " ".join(shlex.quote(a) for a in sys.argv[1:]),
                "n_jobs": jobs, "total_seconds": time.perf_counter() - t0}
    write_outputs(result, out, source=str(recordings), run_info=run_info)
    ours = result["metrics"]["continuous"]["pooled"].pooled
    base = result["metrics"]["baseline"]["pooled"].pooled
    typer.echo(f"event F1 {ours['f1']:.3f} (baseline {base['f1']:.3f}), false alarms/min "
               f"{ours['false_alarms_per_minute']:.3f} ({base['false_alarms_per_minute']:.3f}); "
               f"report: {out / 'report.md'}")


def register(app: typer.Typer) -> None:
    """Add ``detect`` to ``app``."""
    app.command("detect")(detect_cmd)
