"""Leave-one-subject-out continuous detection: what ``earlyturn detect`` runs and writes.

:func:`detect` holds out every subject in turn; per fold it fits the
evidential detector (:class:`earlyturn.continuous.ContinuousFusion`) and the
baseline (:class:`predictors.window_baseline.WindowBaseline`) on the other
subjects' recordings, runs every held-out recording causally through both,
and scores the triggers with :func:`predictors.evaluation.event_metrics`,
per fold and pooled. The folds go through
:func:`predictors.parallel.run_folds` (progress, processes).

:func:`write_outputs` writes the result directory:

==============================  ================================================================
``detections.csv``              ours: ``recording,frame,label,score`` (recording name, the frame
                                it fired at, frames <= it used; the class index; ``bel`` of a
                                request there)
``baseline_detections.csv``     the baseline's, same columns (``score`` its p(not background))
``results.json``                event metrics per fold and pooled for both, the fitted rules
                                and half-lives per fold, the input file, settings, timings
``report.md``                   the table ours vs baseline, the figures
``figures/<recording>.png``     bel and pl of a request, conflict K, both detectors' triggers,
                                true events; the first ``max_figures`` (12) recordings only
``figures/latency.png``         histogram of the latency (fraction of the event seen)
==============================  ================================================================

Everything is written into a temporary directory beside ``DIR`` and moved
into place at the end, so an error leaves no partial result.
"""

from __future__ import annotations

import json
import math
import os
import shutil
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

from earlyturn.continuous import ContinuousError, ContinuousFusion, ContinuousSettings, _plain

__all__ = ["detect", "write_outputs", "TABLE_COLUMNS", "MAX_FIGURES"]

#: The report's columns: (key of the pooled event metrics, heading, format).
TABLE_COLUMNS: tuple[tuple[str, str, str], ...] = (
    ("precision", "precision", "{:.3f}"),
    ("recall", "recall", "{:.3f}"),
    ("f1", "event F1", "{:.3f}"),
    ("false_alarms_per_minute", "false alarms / min", "{:.3f}"),
    ("latency_fraction", "median latency (fraction)", "{:.3f}"),
    ("latency_seconds", "median latency (s)", "{:.2f}"),
    ("repeats", "repeats", "{:d}"),
    ("label_accuracy", "label accuracy", "{:.3f}"),
)

#: Figures of single recordings written at most (the first ones of the file).
MAX_FIGURES = 12

DETECTORS = ("continuous", "baseline")


def _fold(shared: tuple[Any, ContinuousSettings, frozenset[int]], item: tuple[int, Any]
          ) -> dict[str, Any]:
    """Fit both detectors without ``item``'s subject and run its recordings."""
    from predictors.window_baseline import WindowBaseline

    recs, settings, figure_rows = shared
    fold, subject = item
    test_rows = np.flatnonzero(recs.subject == subject)
    train = recs.subset(recs.subject != subject)
    test = recs.subset(test_rows)
    t0 = time.perf_counter()
    ours = ContinuousFusion(settings).fit(train)
    t1 = time.perf_counter()
    base = WindowBaseline(frame_rate=recs.frame_rate, seed=settings.seed).fit(
        train.X, train.frame_labels(), train.lengths, n_classes=recs.n_classes)
    t2 = time.perf_counter()
    out = ours.run(test.X, test.lengths)
    r, f, lab, score = ours.triggers(out)
    t3 = time.perf_counter()
    bt = base.triggers(test.X, test.lengths)
    b_p = base.event_probability(test.X, test.lengths)
    t4 = time.perf_counter()
    traces = {}
    for i, row in enumerate(test_rows):
        if int(row) in figure_rows:
            n = int(test.lengths[i])
            traces[int(row)] = {"belief": out.belief[i, :n].astype(np.float32),
                                "plausibility": out.plausibility[i, :n].astype(np.float32),
                                "conflict": out.conflict[i, :n].astype(np.float32),
                                "baseline": b_p[i, :n].astype(np.float32)}
    return {
        "fold": fold, "subject": subject, "rows": test_rows,
        "continuous": (test_rows[r], f, lab, score),
        "baseline": (test_rows[bt.recording], bt.frame, bt.label, bt.score),
        "info": ours.info_, "traces": traces,
        "seconds": {"fit": t1 - t0, "baseline_fit": t2 - t1, "run": t3 - t2,
                    "baseline_run": t4 - t3,
                    "frames": int(test.lengths.sum())},
    }


def detect(recordings: Any, *, settings: ContinuousSettings | None = None, n_jobs: int = 1,
           progress: bool = False, max_figures: int = MAX_FIGURES) -> dict[str, Any]:
    """Leave-one-subject-out detection over ``recordings`` (a :class:`FramedRecordings`).

    Returns the folds' results (triggers in recording rows of ``recordings``,
    fitted information, timings, the traces of the first ``max_figures``
    recordings) and the metrics, ready for :func:`write_outputs`.

    Raises
    ------
    ContinuousError
        Fewer than three subjects (each fold needs two training subjects: one
        held out for the fusion and the rule), no events.
    """
    from predictors.evaluation import event_metrics
    from predictors.parallel import run_folds

    recs = recordings
    settings = settings or ContinuousSettings()
    subjects = recs.subjects
    where = f"recordings {recs.path!r}" if recs.path else "recordings"
    if len(subjects) < 3:
        raise ContinuousError(f"{where}: leave-one-subject-out detection needs at least three "
                              f"subjects (each fold trains on two or more, one held out to fit "
                              f"the fusion and the rule); got {len(subjects)}: {list(subjects)}")
    if recs.n_events == 0:
        raise ContinuousError(f"{where}: there are no events to train or score a detector on")
    t0 = time.perf_counter()
    figure_rows = frozenset(range(min(int(max_figures), recs.n_recordings)))
    folds = run_folds(_fold, list(enumerate(subjects)), n_jobs=n_jobs,
                      shared=(recs, settings, figure_rows), progress=progress,
                      label="detect: folds")
    wall = time.perf_counter() - t0
    metrics: dict[str, Any] = {}
    for det in DETECTORS:
        trig = tuple(np.concatenate([f[det][j] for f in folds]) for j in range(4))
        pooled = event_metrics(trig[:3], recs.events, recs.lengths, recs.frame_rate)
        per_fold = []
        for f in folds:
            rows = f["rows"]
            sub = recs.subset(rows)
            new = np.full(recs.n_recordings, -1)
            new[rows] = np.arange(rows.size)
            t = f[det]
            m = event_metrics((new[t[0]], t[1], t[2]), sub.events, sub.lengths, recs.frame_rate)
            per_fold.append({"fold": f["fold"], "subject": str(f["subject"]), **m.pooled})
        metrics[det] = {"pooled": pooled, "per_fold": per_fold, "triggers": trig}
    return {"recordings": recs, "settings": settings, "folds": folds, "metrics": metrics,
            "wall_seconds": wall, "n_jobs": n_jobs}


# ---------------------------------------------------------------------------------------------
# Writing
# ---------------------------------------------------------------------------------------------

def _csv(recs: Any, trig: tuple[np.ndarray, ...]) -> str:
    order = np.lexsort((trig[1], trig[0]))
    lines = ["recording,frame,label,score"]
    for i in order:
        lines.append(f"{recs.recording[trig[0][i]]},{int(trig[1][i])},{int(trig[2][i])},"
                     f"{float(trig[3][i]):.6g}")
    return "\n".join(lines) + "\n"


def _cell(v: Any, fmt: str) -> str:
    if v is None or (isinstance(v, float) and not math.isfinite(v)):
        return "n/a"
    return fmt.format(int(v)) if fmt == "{:d}" else fmt.format(float(v))


def _table(pooled: dict[str, dict[str, Any]]) -> str:
    head = "| detector | " + " | ".join(h for _, h, _ in TABLE_COLUMNS) + " |"
    rule = "|---|" + "---:|" * len(TABLE_COLUMNS)
    names = {"continuous": "ours (evidential, `ContinuousFusion`)",
             "baseline": "baseline (window logistic)"}
    rows = [f"| {names[d]} | " + " | ".join(_cell(pooled[d].get(k), fmt)
                                             for k, _, fmt in TABLE_COLUMNS) + " |"
            for d in DETECTORS]
    return "\n".join([head, rule, *rows])


def _figure(path: Path, recs: Any, row: int, trace: dict[str, np.ndarray],
            trig: dict[str, tuple[np.ndarray, ...]]) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from evidence.files import atomic_write

    rate = recs.frame_rate
    n = int(recs.lengths[row])
    t = np.arange(n) / rate
    fig, (a1, a2) = plt.subplots(2, 1, figsize=(12, 4.8), sharex=True,
                                 gridspec_kw={"height_ratios": [3, 1.3]})
    try:
        mine = recs.event_recording == row
        for on, off in zip(recs.event_onset[mine], recs.event_offset[mine]):
            for ax in (a1, a2):
                ax.axvspan(on / rate, off / rate, color="tab:green", alpha=0.15, lw=0)
        a1.plot(t, trace["plausibility"], color="tab:orange", lw=0.8, label="pl(request)")
        a1.plot(t, trace["belief"], color="tab:blue", lw=0.9, label="bel(request)")
        a1.plot(t, trace["baseline"], color="0.55", lw=0.6, ls=":", label="baseline p(event)")
        for det, style in (("continuous", dict(color="tab:blue", marker="v")),
                           ("baseline", dict(color="0.3", marker="^"))):
            r, f = trig[det][0], trig[det][1]
            at = f[r == row]
            y = 1.04 if det == "continuous" else -0.06
            a1.scatter(at / rate, np.full(at.size, y), s=22, label=f"trigger ({det})",
                       clip_on=False, **style)
        a1.set_ylim(-0.1, 1.1)
        a1.set_ylabel("request")
        # above the axes: inside it would hide the triggers drawn at the top
        a1.legend(loc="lower left", bbox_to_anchor=(0.0, 1.0), fontsize=7, ncol=5,
                  frameon=False)
        fig.suptitle(f"{recs.recording[row]} (subject {recs.subject[row]}): green = true "
                     f"events", fontsize=10)
        a2.plot(t, trace["conflict"], color="tab:red", lw=0.7)
        a2.set_ylabel("conflict K")
        a2.set_ylim(0, 1)
        a2.set_xlabel("seconds")
        fig.tight_layout()
        atomic_write(path, lambda fh: fig.savefig(fh, format="png", dpi=90), parents=True)
    finally:
        plt.close(fig)


def _latency_figure(path: Path, result: dict[str, Any]) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from evidence.files import atomic_write

    fig, ax = plt.subplots(figsize=(6, 3.5))
    try:
        bins = np.linspace(0, 1, 21)
        for det, color in (("continuous", "tab:blue"), ("baseline", "0.5")):
            lat = result["metrics"][det]["pooled"].match.latency_fraction
            lat = lat[np.isfinite(lat)]
            ax.hist(lat, bins=bins, alpha=0.55, color=color,
                    label=f"{det} (median {np.median(lat):.2f})" if lat.size else det)
        ax.set_xlabel("fraction of the event seen at detection")
        ax.set_ylabel("detected events")
        ax.legend(fontsize=8)
        fig.tight_layout()
        atomic_write(path, lambda fh: fig.savefig(fh, format="png", dpi=90), parents=True)
    finally:
        plt.close(fig)


def _results_json(result: dict[str, Any], source: str, run_info: dict[str, Any]) -> dict[str, Any]:
    recs = result["recordings"]
    out: dict[str, Any] = {
        "input": {"path": source, **recs.summary()},
        "settings": result["settings"].to_dict(),
        "detectors": {
            "continuous": "earlyturn.continuous.ContinuousFusion (detections.csv)",
            "baseline": "predictors.window_baseline.WindowBaseline (baseline_detections.csv)"},
        "pooled": {d: dict(result["metrics"][d]["pooled"].pooled) for d in DETECTORS},
        "per_fold": {d: result["metrics"][d]["per_fold"] for d in DETECTORS},
        "folds": [{"fold": f["fold"], "subject": str(f["subject"]),
                   "test_recordings": [str(recs.recording[r]) for r in f["rows"]],
                   "rule": f["info"]["rule"],
                   "half_life_frames": f["info"]["half_life_frames"],
                   "half_life_seconds": f["info"]["half_life_seconds"],
                   "fit": f["info"], "seconds": f["seconds"]} for f in result["folds"]],
        "seconds": {"folds_wall": result["wall_seconds"],
                    "inference_total": sum(f["seconds"]["run"] for f in result["folds"]),
                    "fit_total": sum(f["seconds"]["fit"] for f in result["folds"]),
                    "baseline_total": sum(f["seconds"]["baseline_fit"]
                                          + f["seconds"]["baseline_run"]
                                          for f in result["folds"])},
        "figures": {"max_figures": MAX_FIGURES},
        "run": run_info,
    }
    return _plain(out)


def _report(result: dict[str, Any], source: str, figures: list[str], run_info: dict[str, Any]
            ) -> str:
    recs = result["recordings"]
    pooled = {d: result["metrics"][d]["pooled"].pooled for d in DETECTORS}
    hl = [f["info"]["half_life_seconds"] for f in result["folds"]]
    th = [f["info"]["rule"]["threshold"] for f in result["folds"]]
    lines = [
        "# Continuous detection", "",
        f"Input: `{source}` — {recs.n_recordings} recordings of {len(recs.subjects)} subjects, "
        f"{recs.lengths.sum() / recs.frame_rate / 3600:.2f} h at {recs.frame_rate:g} frames/s, "
        f"{recs.n_events} events, classes {recs.classes.tolist()}.", "",
        "Leave-one-subject-out: per fold both detectors are fitted on the other subjects' "
        "recordings and every held-out recording is run causally, frame by frame.", "",
        "## Ours vs the baseline (pooled over the folds)", "",
        _table(pooled), "",
        f"Ours: the act-now rule fires on bel(request) (threshold per fold "
        f"{min(th):.3f}–{max(th):.3f}); the fusion's fitted half-life "
        f"{min(hl):.3g}–{max(hl):.3g} s. Detections: `detections.csv` (ours), "
        f"`baseline_detections.csv` (the baseline). Per fold: `results.json`.", "",
        f"Wall time of the folds {result['wall_seconds']:.1f} s with {result['n_jobs']} "
        f"process(es); command `{run_info.get('command', '')}`.", "",
        "## Latency", "", "![latency](figures/latency.png)", "",
        f"## Recordings (the first {min(MAX_FIGURES, recs.n_recordings)} of "
        f"{recs.n_recordings})", "",
    ]
    for name in figures:
        lines += [f"![{name}](figures/{name}.png)", ""]
    return "\n".join(lines)


def write_outputs(result: dict[str, Any], out: str | os.PathLike[str], *, source: str,
                  run_info: dict[str, Any] | None = None) -> Path:
    """Write ``detections.csv``, ``baseline_detections.csv``, ``results.json``,
    ``report.md`` and ``figures/`` into ``out`` (see the module docstring), all or nothing.

    The files are written into a temporary directory beside ``out``; ``out`` is
    created from it, or (when it exists) the new files replace their old
    versions in it. Returns ``out``.
    """
    from evidence.files import atomic_write_text

    out = Path(out)
    if out.exists() and not out.is_dir():
        raise ContinuousError(f"--out {str(out)!r} is a file; expected a directory (created "
                              f"when missing)")
    run_info = dict(run_info or {})
    recs = result["recordings"]
    parent = out.resolve().parent
    parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{out.name}.", dir=parent))
    try:
        trig = {d: result["metrics"][d]["triggers"] for d in DETECTORS}
        atomic_write_text(tmp / "detections.csv", _csv(recs, trig["continuous"]))
        atomic_write_text(tmp / "baseline_detections.csv", _csv(recs, trig["baseline"]))
        names = []
        traces = {row: tr for f in result["folds"] for row, tr in f["traces"].items()}
        for row in sorted(traces):
            name = str(recs.recording[row])
            _figure(tmp / "figures" / f"{name}.png", recs, row, traces[row], trig)
            names.append(name)
        _latency_figure(tmp / "figures" / "latency.png", result)
        run_info.setdefault("total_seconds", None)
        atomic_write_text(tmp / "report.md", _report(result, source, names, run_info))
        atomic_write_text(tmp / "results.json",
                          json.dumps(_results_json(result, source, run_info), indent=1) + "\n")
        if not out.exists():
            os.replace(tmp, out)
        else:
            for path in sorted(tmp.rglob("*")):
                if path.is_file():
                    dest = out / path.relative_to(tmp)
                    dest.parent.mkdir(parents=True, exist_ok=True)
                    os.replace(path, dest)
            shutil.rmtree(tmp, ignore_errors=True)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return out
