"""CLI verbs of the experiments: ``run``, ``reproduce``, ``evaluate``, ``replay``.

Each verb is a thin layer over :mod:`earlyturn.experiments`,
:mod:`earlyturn.report` and :mod:`earlyturn.replay`; heavy imports (torch,
numba) happen inside the commands, so ``earlyturn --help`` stays fast.
Documented in ``docs/cli.md``.
"""

from __future__ import annotations

import shlex
import sys
import time
from pathlib import Path
from typing import Annotated, Any

import typer

__all__ = ["register"]

BACKENDS = ("joblib", "dask")


def _fail(message: str) -> typer.Exit:
    typer.secho(f"error: {message}", err=True, fg=typer.colors.RED)
    return typer.Exit(code=2)


def _naming(exc: Exception, path: Path) -> str:
    """The message of ``exc``, prefixed with the segments file unless it names it already."""
    msg = " ".join(str(exc).split())
    return msg if str(path) in msg else f"segments file {str(path)!r}: {msg}"


def _check_backend(backend: str, scheduler: str | None) -> None:
    if backend not in BACKENDS:
        raise _fail(f"--backend must be one of {list(BACKENDS)}; got {backend!r}.")
    if scheduler is not None and backend != "dask":
        raise _fail("--scheduler needs --backend dask.")


def _command_line() -> str:
    return "earlyturn " + " ".join(shlex.quote(a) for a in sys.argv[1:])


def _version() -> str:
    from earlyturn import __version__

    return __version__


def _load_segments(path: Path) -> Any:
    from predictors.segments import Segments

    return Segments.load(path)


def _dataset_simulated(dataset_dir: Path | None) -> bool:
    import json

    if dataset_dir is None:
        return False
    desc = Path(dataset_dir) / "dataset_description.json"
    try:
        return bool(json.loads(desc.read_text(encoding="utf-8")).get("simulated", False))
    except (OSError, ValueError):
        return False


def _belief_figure(models: Path, dataset_dir: Path | None, subject: Any, out: Path,
                   simulated: bool, name: str = "belief_recording") -> list[Path]:
    """Replay one recording of the held-out subject with the saved models (best effort)."""
    if dataset_dir is None:
        return []
    from earlyturn.replay import find_recording, replay

    rec = find_recording(dataset_dir, subject)
    if rec is None or not (models / "manifest.json").is_file():
        return []
    result = replay(rec, models, simulated=simulated)
    png = out / f"{name}.png"
    result.plot(png, title=f"Per-frame fused belief of {models.name}, {rec.name} (held-out "
                           f"subject {subject})")
    result.to_csv(out / f"{name}.csv")
    return [png]


def _finish(summary: dict[str, Any], segments: Any, out: Path, *, name: str,
            path: str | None, simulated: bool, run_info: dict[str, Any],
            extra_figures: list[Path], tasks: dict[str, dict[str, Any]] | None = None) -> Path:
    """Write results.json, report.md, the figures and predictions.npz; every other task
    (``tasks``: name -> its ``summary``, ``segments``, ``title``, ``run``) goes under
    ``tasks.<name>`` of results.json, its predictions to ``tasks/<name>/predictions.npz``."""
    from earlyturn.report import build_results, dataset_info, task_entry, write_predictions, \
        write_report

    ds = dataset_info(segments, name=name, path=path, simulated=simulated)
    doc = build_results(summary, ds, run_info)
    write_predictions(summary, out, len(segments.y))
    for key, t in (tasks or {}).items():
        tds = dataset_info(t["segments"], name=f"{name}, task {key}", path=t.get("path", path),
                           simulated=simulated)
        sub = build_results(t["summary"], tds, t.get("run"))
        doc.setdefault("tasks", {})[key] = task_entry(sub, t["title"])
        write_predictions(t["summary"], out / "tasks" / key, len(t["segments"].y))
    return write_report(doc, out, extra_figures=extra_figures)


def _print_headline(summary: dict[str, Any]) -> None:
    if summary.get("f1_kind") == "macro f1":
        typer.echo(f"  (F1 = macro-F1 over {len(summary['classes'])} classes)")
    for name, entry in summary["configs"].items():
        e = entry["scenarios"]["none"]
        f1 = " ".join(f"{v:.2f}" for v in e["f1"]["mean"])
        typer.echo(f"  {name:28s} F1@τ [{f1}]  PoF {100 * e['pof']['mean']:.1f}%  "
                   f"PoC {100 * e['poc']['mean']:.1f}%")


#: The tasks of ``earlyturn run``: the paper's binary task and "which instrument".
TASKS = ("binary", "instrument")

#: What ``earlyturn run`` runs without ``--tasks``: the binary task alone. The instrument
#: task is opt-in (``--tasks binary,instrument``): the binary task already takes about the
#: run's 10 minutes on 2 cores, and the instrument task's configurations add about as much
#: again (docs/cli.md has the measurements).
DEFAULT_TASKS = ("binary",)

TASK_TITLES = {"instrument": "which instrument (operating + the six instruments)"}

TASK_NOTES = {"instrument": "The same segments as the binary task, each request labelled by "
                            "the instrument it asks for; a smaller set of configurations than "
                            "the binary task's (earlyturn.configs.TASK_CONFIGS: the paper's "
                            "fusion and the late average on one fit of the per-sensor LSTMs, "
                            "one LSTM, MD-DTW; the learned fusion and the prefix-statistics "
                            "baselines cost several times more with seven classes), without "
                            "dropout scenarios or saved models."}


JobsOpt = Annotated[int, typer.Option("--jobs", "-j", help="Parallel processes (joblib).",
                                      min=1)]
BackendOpt = Annotated[str, typer.Option(help="Fold runner: joblib (local processes) or dask.")]
SchedOpt = Annotated[str | None, typer.Option(help="Dask scheduler address (with --backend "
                                                   "dask), e.g. tcp://127.0.0.1:8786.")]


def run(out: Annotated[Path, typer.Option(help="Output directory of the report.")] =
        Path("runs/latest"),
        jobs: JobsOpt = 2, backend: BackendOpt = "joblib", scheduler: SchedOpt = None,
        cache: Annotated[Path | None, typer.Option(help="Dataset cache directory "
                                                        "($EARLYTURN_CACHE or ~/.cache/earlyturn)."
                                                   )] = None,
        preset: Annotated[str, typer.Option(help="Training budget: test, run, reproduce.")] =
        "run",
        seed: Annotated[int, typer.Option(help="Seed of the models.")] = 0,
        tasks: Annotated[str, typer.Option(
            help="Comma-separated tasks: binary (the paper's, always run: the report's top "
                 "level) and instrument (which instrument: operating + six instruments, "
                 "under tasks.instrument; opt-in, it about doubles the run's time).")]
        = ",".join(DEFAULT_TASKS)) -> None:
    """The main job: simulate (cached), segment, evaluate the learned fusion against the paper's
    fusion, one LSTM, MD-DTW and plain baselines, report; and the task "which instrument"."""
    _check_backend(backend, scheduler)
    from earlyturn import experiments as X
    from earlyturn.configs import ConfigError, task_configs
    from earlyturn.data.cache import default_dataset, default_segments

    t0 = time.perf_counter()
    wanted = _parse_tasks(tasks)
    try:
        configs = X.with_seed(X.main_configs(preset), seed)
        other = {k: X.with_seed(task_configs(k, preset), seed) for k in wanted if k != "binary"}
    except ConfigError as exc:
        raise _fail(str(exc)) from None
    dataset_dir = Path(default_dataset(cache_dir=cache, progress=True))
    seg_path = Path(default_segments(cache_dir=cache, progress=True))
    segments = _load_segments(seg_path)
    t_data = time.perf_counter() - t0
    typer.echo(f"data: {segments!r} ({t_data:.0f} s)")
    out.mkdir(parents=True, exist_ok=True)
    models = out / "models"
    try:
        summary = X.evaluate_configs(segments, configs, n_jobs=jobs, backend=backend,
                                     scheduler=scheduler, save_models=models, progress=True,
                                     scenarios=X.comparison_scenarios(
                                         configs, list(segments.sensor_names)))
    except ValueError as exc:
        raise _fail(str(exc)) from None
    simulated = _dataset_simulated(dataset_dir)
    figs = _belief_figure(models / "fusion", dataset_dir, summary["folds"][0], out, simulated)
    figs += _belief_figure(models / "fusion_paper", dataset_dir, summary["folds"][0], out,
                           simulated, name="belief_recording_paper")
    t_binary = time.perf_counter() - t0
    done: dict[str, dict[str, Any]] = {}
    for key, cfgs in other.items():
        t1 = time.perf_counter()
        task_seg = _task_segments(key, segments)
        typer.echo(f"task {key}: {task_seg!r}")
        try:
            task_summary = X.evaluate_configs(task_seg, cfgs, n_jobs=jobs, backend=backend,
                                              scheduler=scheduler, progress=True)
        except ValueError as exc:
            raise _fail(f"task {key}: {exc}") from None
        done[key] = {"summary": task_summary, "segments": task_seg, "title": TASK_TITLES[key],
                     "path": str(seg_path),
                     "run": {"configs": [c.name for c in cfgs], "preset": preset,
                             "seconds": time.perf_counter() - t1,
                             "note": TASK_NOTES.get(key, "")}}
    total = time.perf_counter() - t0
    report = _finish(summary, segments, out, name="earlyturn default (simulated operating room)",
                     path=str(seg_path), simulated=simulated,
                     run_info={"command": _command_line(), "preset": preset, "backend": backend,
                               "n_jobs": jobs, "version": _version(),
                               "data_seconds": t_data, "binary_seconds": t_binary,
                               "total_seconds": total, "tasks": ["binary", *done],
                               "models": str(models / "fusion")},
                     extra_figures=figs, tasks=done)
    _print_headline(summary)
    for key, t in done.items():
        typer.echo(f"task {key} ({t['run']['seconds']:.0f} s):")
        _print_headline(t["summary"])
    typer.echo(f"total {total:.0f} s. Report: {report}")


def _parse_tasks(text: str) -> list[str]:
    wanted = [t.strip() for t in str(text).split(",") if t.strip()]
    bad = [t for t in wanted if t not in TASKS]
    if bad or not wanted:
        raise _fail(f"--tasks must list names among {list(TASKS)}; got {text!r}.")
    if "binary" not in wanted:
        raise _fail(f"--tasks must include binary (the paper's task is the report's top "
                    f"level; other tasks go under tasks.<name>); got {text!r}.")
    return list(dict.fromkeys(wanted))


def _task_segments(key: str, segments: Any) -> Any:
    """The segments of another task, from the binary task's (the same segments)."""
    if key == "instrument":
        from earlyturn.data.segment import instrument_segments

        return instrument_segments(segments)
    raise _fail(f"unknown task {key!r}; known: {list(TASKS)}")  # pragma: no cover


def reproduce(out: Annotated[Path, typer.Option(help="Output directory.")] =
              Path("runs/reproduce"),
              jobs: JobsOpt = 2, backend: BackendOpt = "joblib", scheduler: SchedOpt = None,
              cache: Annotated[Path | None, typer.Option(help="Dataset cache directory.")] = None,
              experiment: Annotated[list[str] | None, typer.Option(
                  help="Experiments to run (repeatable): feature_sets, lstm_vs_dtw, fusion, "
                       "dropout; default all.")] = None,
              preset: Annotated[str, typer.Option(help="Training budget.")] = "reproduce",
              segments_file: Annotated[Path | None, typer.Option(
                  "--segments", help="Use this segments file instead of the default dataset.")]
              = None) -> None:
    """All four experiments of the paper (feature sets, LSTM vs DTW, fusion, dropout)."""
    _check_backend(backend, scheduler)
    from earlyturn import experiments as X

    names = tuple(experiment) if experiment else tuple(X.EXPERIMENTS)
    unknown = [n for n in names if n not in X.EXPERIMENTS]
    if unknown:
        raise _fail(f"--experiment must be among {list(X.EXPERIMENTS)}; got {unknown}.")
    t0 = time.perf_counter()
    dataset_dir = None
    if segments_file is None:
        from earlyturn.data.cache import default_dataset, default_segments

        dataset_dir = Path(default_dataset(cache_dir=cache, progress=True))
        segments_file = Path(default_segments(cache_dir=cache, progress=True))
    try:
        segments = _load_segments(segments_file)
        out.mkdir(parents=True, exist_ok=True)
        summary = X.run_experiments(segments, names, preset=preset, n_jobs=jobs,
                                    backend=backend, scheduler=scheduler,
                                    save_models=out / "models", progress=True)
    except (ValueError, OSError) as exc:  # OSError: an absent file, an --out that is a file
        raise _fail(_naming(exc, segments_file)) from None
    simulated = _dataset_simulated(dataset_dir) if dataset_dir else \
        _segments_simulated(segments_file)
    figs: list[Path] = []
    if "fusion" in names or "dropout" in names:
        cfg = X.EXPERIMENTS["fusion" if "fusion" in names else "dropout"]["configs"][-1]
        figs = _belief_figure(out / "models" / cfg, dataset_dir, summary["folds"][0], out,
                              simulated)
    total = time.perf_counter() - t0
    report = _finish(summary, segments, out, name=str(segments_file.name),
                     path=str(segments_file), simulated=simulated,
                     run_info={"command": _command_line(), "preset": preset, "backend": backend,
                               "n_jobs": jobs, "version": _version(), "total_seconds": total},
                     extra_figures=figs)
    _print_headline(summary)
    typer.echo(f"total {total:.0f} s. Report: {report}")


def _segments_simulated(path: Path) -> bool:
    """A segments file inside a simulated dataset, or beside it as ``<dataset>.segments.npz``
    (the cache's layout), counts as simulated."""
    name = path.name
    if name.endswith(".segments.npz") and _dataset_simulated(path.with_name(
            name[:-len(".segments.npz")])):
        return True
    for parent in [path.parent, *path.parents][:3]:
        if _dataset_simulated(parent):
            return True
    return False


def evaluate(segments: Annotated[Path, typer.Option(help="Segments file (.npz).", exists=False)],
             out: Annotated[Path, typer.Option(help="Output directory of the report.")],
             config: Annotated[Path | None, typer.Option(
                 help="TOML file choosing sources, features, rule and context (docs/cli.md)."
             )] = None,
             configs: Annotated[str | None, typer.Option(
                 help="Comma-separated configurations among fusion, fusion_paper, lstm, dtw, "
                      "logistic, boosting, late_average (default all; overrides the TOML's "
                      "evaluation.configs).")] = None,
             jobs: JobsOpt = 2, backend: BackendOpt = "joblib", scheduler: SchedOpt = None,
             preset: Annotated[str | None, typer.Option(
                 help="Training budget (test, run, reproduce); default the TOML's or run.")]
             = None,
             simulated: Annotated[bool | None, typer.Option(
                 "--simulated/--recorded",
                 help="Label the report as simulated or recorded data (default: guessed from a "
                      "dataset_description.json next to the file).")] = None) -> None:
    """Evaluate the learned fusion, the paper's fusion and the baselines on your own segments
    file under leave-one-subject-out."""
    _check_backend(backend, scheduler)
    from dataclasses import replace

    from earlyturn import experiments as X
    from earlyturn.configs import MAIN_CONFIGS, ConfigError, EvaluationConfig, budget, \
        get_config, load_config

    t0 = time.perf_counter()
    try:
        if config is not None:
            ev = load_config(config)
        else:
            ev = EvaluationConfig(tuple(budget(get_config(n), preset or "run")
                                        for n in MAIN_CONFIGS))
        cfgs = list(ev.configs)
        if preset is not None:
            cfgs = [budget(c, preset) for c in cfgs]
        if configs is not None:
            wanted = [c.strip() for c in configs.split(",") if c.strip()]
            bad = [c for c in wanted if c not in MAIN_CONFIGS]
            if bad or not wanted:
                raise ConfigError(f"The --configs option must list names among "
                                  f"{list(MAIN_CONFIGS)}; got {configs!r} instead.")
            by_name = {c.name: c for c in cfgs}
            cfgs = [by_name.get(n) or budget(get_config(n), preset or ev.preset) for n in wanted]
        ev = replace(ev, configs=tuple(cfgs))
    except ConfigError as exc:
        raise _fail(str(exc)) from None
    if not segments.is_file():
        raise _fail(f"--segments: no file at {segments}.")
    try:
        seg = _load_segments(segments)
        out.mkdir(parents=True, exist_ok=True)
        summary = X.evaluate_configs(seg, list(ev.configs), ev.taus, n_jobs=jobs,
                                     backend=backend, scheduler=scheduler,
                                     save_models=out / "models", progress=True,
                                     scenarios=X.comparison_scenarios(
                                         ev.configs, list(seg.sensor_names)))
    except (ValueError, OSError) as exc:  # OSError: an --out that is a file
        raise _fail(_naming(exc, segments)) from None
    is_sim = _segments_simulated(segments) if simulated is None else simulated
    report = _finish(summary, seg, out, name=segments.name, path=str(segments),
                     simulated=is_sim,
                     run_info={"command": _command_line(), "preset": preset or ev.preset,
                               "backend": backend, "n_jobs": jobs, "version": _version(),
                               "config_file": str(config) if config else None,
                               "total_seconds": time.perf_counter() - t0},
                     extra_figures=[])
    _print_headline(summary)
    typer.echo(f"Report: {report}")


def replay(recording: Annotated[Path, typer.Argument(help="A recording (.xdf with its "
                                                           "_events.tsv); for a continuous "
                                                           "detector also a recordings .npz or "
                                                           "a dataset directory (with --name).")],
           models: Annotated[Path, typer.Option(help="Saved model: a segment fusion model "
                                                     "(DIR/models/fusion of `earlyturn run`) or "
                                                     "a continuous detector "
                                                     "(ContinuousFusion.save).")],
           dropout: Annotated[list[str] | None, typer.Option(
               help="Dropout SPEC (repeatable), e.g. myo:permanent@60, "
                    "kinect:bursts:rate=0.1,mean=20, epoc:intervals=10-20,30-40.")] = None,
           seed: Annotated[int, typer.Option(help="Seed of random dropout bursts.")] = 0,
           name: Annotated[str | None, typer.Option(
               help="Continuous detector: the recording of a recordings file or dataset "
                    "to replay.")] = None,
           out: Annotated[Path | None, typer.Option(help="Output directory (default: next to "
                                                         "the recording's name in ./runs/replay)."
                                                    )] = None) -> None:
    """Per-frame fused belief, plausibility and conflict over a whole recording (CSV + PNG);
    a continuous detector's triggers too (detections.csv columns)."""
    from earlyturn.errors import EarlyturnError
    from earlyturn.replay import ReplayError, replay as do_replay

    out = out or Path("runs/replay")
    try:
        result = do_replay(recording, models, dropout=list(dropout or []), seed=seed, name=name)
    except (ReplayError, EarlyturnError, ValueError, FileNotFoundError) as exc:
        raise _fail(str(exc)) from None
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:  # an --out that is a file
        raise _fail(f"--out {out}: {exc}") from None
    stem = name or recording.name.split(".")[0]
    csv = result.to_csv(out / f"{stem}_belief.csv")
    png = result.plot(out / f"{stem}_belief.png")
    extra = ""
    if result.trigger is not None:
        det = result.detections_csv(out / f"{stem}_detections.csv")
        extra = f"; {int((result.trigger > 0).sum())} triggers: {det}"
    typer.echo(f"{result.n_frames} frames; mean conflict {result.conflict.mean():.3f}; "
               f"CSV: {csv}  PNG: {png}{extra}")


def register(app: typer.Typer) -> None:
    """Add ``run``, ``reproduce``, ``evaluate`` and ``replay`` to ``app``."""
    app.command("run")(run)
    app.command("reproduce")(reproduce)
    app.command("evaluate")(evaluate)
    app.command("replay")(replay)

