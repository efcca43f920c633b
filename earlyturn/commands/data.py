"""Data verbs of the ``earlyturn`` command: ``simulate``, ``segment``, ``info``.

``register(app)`` adds them to the typer app of :mod:`earlyturn.cli`.
"""

from __future__ import annotations

from pathlib import Path

import typer

__all__ = ["register", "simulate_cmd", "segment_cmd", "info_cmd", "dataset_info"]


def _fail(error: Exception) -> typer.Exit:
    """One line ``error: ...`` on stderr (not wrapped, no markup: it names paths); exit 2."""
    typer.secho(f"error: {' '.join(str(error).split())}", err=True, fg=typer.colors.RED)
    return typer.Exit(2)


def simulate_cmd(
    out: Path = typer.Argument(..., help="Dataset directory to write."),
    subjects: int = typer.Option(12, "--subjects", min=1, help="Number of subjects."),
    trials: int = typer.Option(5, "--trials", min=1, help="Trials per subject."),
    seed: int = typer.Option(0, "--seed", help="Random seed (the output is a function of it)."),
    jobs: int = typer.Option(-1, "--jobs", "-j", help="Parallel processes (-1: all cores)."),
    overwrite: bool = typer.Option(False, "--overwrite", help="Replace an existing OUT."),
) -> None:
    """Simulate an operating-room dataset (the paper's setup; labelled simulated)."""
    from rich.console import Console

    from earlyturn.data.simulator import simulate

    console = Console(stderr=True)
    try:
        path = simulate(out, subjects=subjects, trials=trials, seed=seed, n_jobs=jobs,
                        progress=True, overwrite=overwrite)
    except (FileExistsError, ValueError) as e:
        raise _fail(e) from None
    console.print(f"wrote simulated dataset {path} ({subjects} subjects x {trials} trials)")


def segment_cmd(
    dataset: Path = typer.Argument(..., help="Dataset directory."),
    out: Path = typer.Argument(..., help="Segments file to write (.npz)."),
    ratio: float = typer.Option(1305 / 846, "--operating-ratio",
                                help="Operating segments per requesting segment "
                                     "(the paper's 1305/846); 0 keeps all."),
    jobs: int = typer.Option(-1, "--jobs", "-j", help="Parallel processes (-1: all cores)."),
    classes: str = typer.Option("binary", "--classes",
                                help="Labels: binary (the paper's requesting/operating) or "
                                     "instrument (operating + the instrument requested)."),
) -> None:
    """Align a dataset at 20 Hz and cut the paper's segments into one .npz file."""
    from rich.console import Console

    from earlyturn.data._errors import DataError
    from earlyturn.data.segment import segment_dataset

    console = Console(stderr=True)
    try:
        path = segment_dataset(dataset, out, operating_ratio=ratio or None, progress=True,
                               n_jobs=jobs, classes=classes)
    except (DataError, ValueError, OSError) as e:
        raise _fail(e) from None
    from predictors.segments import Segments

    console.print(f"wrote {path}: {Segments.load(path)!r}")


def _recording_summary(path: Path) -> tuple:
    """``(events, duration in s, share of frames without data per sensor)`` of one recording."""
    from earlyturn.data.framing import align
    from earlyturn.data.recordings import read_recording

    rec = read_recording(path)
    return rec.events, rec.duration, align(rec).dropout.mean(axis=0)


def dataset_info(dataset: Path, *, dropout: bool = True, progress: bool = False) -> dict:
    """Summary of a dataset: subjects, trials, counts, durations, channels, dropout.

    Returns
    -------
    dict
        ``name``, ``simulated``, ``subjects``, ``recordings``, ``trials_per_subject``,
        ``requests`` (total), ``requests_per_trial`` (min, median, max),
        ``trial_minutes`` (min, median, max), ``request_seconds`` (min, median, max),
        ``instruments`` (counts), ``channels`` (per sensor) and, with ``dropout``,
        ``dropout_percent`` per sensor (frames where the sensor delivered nothing).
    """
    import numpy as np

    from earlyturn.data.channels import CHANNELS, SENSORS, channel_sensors
    from earlyturn.data.dataset import open_dataset
    from earlyturn.data.recordings import read_events
    from predictors.parallel import run_folds

    ds = open_dataset(dataset)
    if dropout:
        rows = run_folds(_recording_summary, [e.path for e in ds], progress=progress,
                         label="aligning recordings", transient=True)
    else:
        rows = [(ev, float(ev.end.max()) if len(ev) else 0.0, None)
                for ev in (read_events(e.events_path) for e in ds)]
    per_trial, durs, req_d, instr = [], [], [], {}
    drops = [d for _, _, d in rows if d is not None]
    for ev, dur, _ in rows:
        req = ev.select("requesting")
        per_trial.append(len(req))
        durs.append(dur / 60.0)
        req_d += req.duration.tolist()
        for n in req.instrument:
            instr[n] = instr.get(n, 0) + 1

    def mmm(x):
        return (float(np.min(x)), float(np.median(x)), float(np.max(x))) if len(x) else ()

    sens = channel_sensors(CHANNELS)
    info = {
        "name": ds.description.get("Name", ""),
        "simulated": ds.simulated,
        "subjects": len(ds.subjects),
        "recordings": len(ds),
        "trials_per_subject": {s: sum(e.subject == s for e in ds) for s in ds.subjects},
        "requests": int(sum(per_trial)),
        "requests_per_trial": mmm(per_trial),
        "trial_minutes": mmm(durs),
        "request_seconds": mmm(req_d),
        "instruments": dict(sorted(instr.items())),
        "channels": {s: sens.count(s) for s in SENSORS},
    }
    if dropout and drops:
        info["dropout_percent"] = {s: float(100 * np.mean([d[i] for d in drops]))
                                   for i, s in enumerate(SENSORS)}
    return info


def info_cmd(
    dataset: Path = typer.Argument(..., help="Dataset directory."),
    dropout: bool = typer.Option(True, "--dropout/--no-dropout",
                                 help="Align every recording to measure dropout (slower)."),
) -> None:
    """Print subjects, trials, counts, durations, channels and dropout of a dataset."""
    from rich.console import Console
    from rich.table import Table

    from earlyturn.data._errors import DataError

    console = Console()
    try:
        info = dataset_info(dataset, dropout=dropout, progress=True)
    except (DataError, ValueError, OSError) as e:
        raise _fail(e) from None
    t = Table(title=f"{info['name']}" + (" (SIMULATED)" if info["simulated"] else ""),
              show_header=False)
    fmt = lambda x, f: " / ".join(f.format(v) for v in x) if x else "-"  # noqa: E731
    t.add_row("subjects", str(info["subjects"]))
    t.add_row("recordings (trials)", str(info["recordings"]))
    t.add_row("requests", str(info["requests"]))
    t.add_row("requests per trial (min/median/max)", fmt(info["requests_per_trial"], "{:.0f}"))
    t.add_row("trial duration, min (min/median/max)", fmt(info["trial_minutes"], "{:.2f}"))
    t.add_row("request duration, s (min/median/max)", fmt(info["request_seconds"], "{:.2f}"))
    t.add_row("instruments", ", ".join(f"{k} {v}" for k, v in info["instruments"].items()))
    t.add_row("channels", ", ".join(f"{k} {v}" for k, v in info["channels"].items())
              + f" (total {sum(info['channels'].values())})")
    if "dropout_percent" in info:
        t.add_row("dropout, % of frames", ", ".join(f"{k} {v:.2f}" for k, v in
                                                    info["dropout_percent"].items()))
    console.print(t)


def register(app: typer.Typer) -> None:
    """Add ``simulate``, ``segment`` and ``info`` to ``app``."""
    app.command("simulate")(simulate_cmd)
    app.command("segment")(segment_cmd)
    app.command("info")(info_cmd)
