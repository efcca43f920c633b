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

__all__ = ["detect", "run_detector", "write_outputs", "TABLE_COLUMNS", "MAX_FIGURES"]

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


def run_detector(model: ContinuousFusion, recs: Any) -> tuple[Any, tuple[np.ndarray, ...]]:
    """What ``detect`` runs on held-out recordings: ``model``'s batch run over ``recs`` (a
    :class:`FramedRecordings`) and its triggers ``(row, frame, label, score)``.

    The batch run is the twin of the streaming engine (:class:`earlyturn.live.LiveFusion`,
    which ``replay`` and ``live`` drive frame by frame through ``ContinuousFusion.step``):
    the same per-frame numbers and triggers (``tests/earlyturn/test_one_engine.py``), at a
    fraction of the cost, which is what makes all folds of a large file fit in minutes.
    """
    out = model.run(recs.X, recs.lengths)
    return out, model.triggers(out)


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
    out, (r, f, lab, score) = run_detector(ours, test)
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


# ---------------------------------------------------------------------------------------------
# Conflict under faults (issue 13, item 2: measured)
# ---------------------------------------------------------------------------------------------

#: The faults of :func:`conflict_under_faults`, each on one sensor over a window of frames.
FAULT_KINDS: tuple[str, ...] = ("dropout", "stuck", "noise", "offset", "swap", "disagree")


def inject_window_fault(x: np.ndarray, cols: np.ndarray, kind: str, a: int, b: int,
                        rng: np.random.Generator) -> np.ndarray:
    """A copy of one recording's frames ``x`` (T, C) with a fault on channels ``cols`` in
    frames ``[a, b)``; the frames outside are untouched.

    ``dropout``: the channels are missing (NaN: the sensor drops out and comes back at
    ``b``); ``stuck``: they hold their value at ``a``; ``noise``: Gaussian noise of 3
    standard deviations (the channel's own over the recording) is added; ``offset``: a
    jump of ± 3 of them; ``swap``: the two channels of largest deviation exchange their
    values (nothing when the sensor has one channel); ``disagree``: the channels carry
    the same sensor's values from half a recording later (circularly), real data of
    this sensor that belongs to another moment, so that it disagrees with the others.
    """
    if kind not in FAULT_KINDS:
        raise ContinuousError(f"inject_window_fault: 'kind' must be one of {FAULT_KINDS}; got "
                              f"{kind!r}")
    out = np.array(x, dtype=np.float64)
    T = out.shape[0]
    xs = out[:, cols]
    with np.errstate(invalid="ignore"):
        sd = np.nanstd(xs, axis=0) if np.isfinite(xs).any() else np.ones(len(cols))
    sd = np.where(np.isfinite(sd) & (sd > 0), sd, 1.0)
    w = xs[a:b]
    if kind == "dropout":
        new = np.full_like(w, np.nan)
    elif kind == "stuck":
        at = xs[a]
        new = np.broadcast_to(at, w.shape).copy()
    elif kind == "noise":
        new = w + 3.0 * sd * rng.standard_normal(w.shape)
    elif kind == "offset":
        new = w + 3.0 * sd * np.where(rng.uniform(size=len(cols)) < 0.5, -1.0, 1.0)
    elif kind == "swap":
        new = w.copy()
        if len(cols) >= 2:
            i, j = np.argsort(-sd)[:2]
            new[:, [i, j]] = w[:, [j, i]]
    else:
        new = xs[(np.arange(a, b) + T // 2) % T]
    out[a:b, cols] = new
    return out


def _source_agreement(model: ContinuousFusion, x: np.ndarray) -> np.ndarray:
    """(T,) bool: every non-vacuous source's arg-max class is the same (None vacuous: True)."""
    masses = model._source_masses(x, model._sources)           # (T, S, 2**k)
    k = model.n_classes
    singles = masses[..., 1 << np.arange(k)]                     # (T, S, k)
    vac = masses[..., -1] >= 1.0 - 1e-12
    arg = np.argmax(singles, axis=-1)
    arg = np.where(vac, -1, arg)
    first = np.max(arg, axis=1)                                  # some non-vacuous source's
    return np.all((arg == first[:, None]) | vac, axis=1)


def conflict_under_faults(model: ContinuousFusion, recs: Any, *,
                          kinds: tuple[str, ...] = FAULT_KINDS,
                          window: tuple[float, float] = (1 / 3, 2 / 3),
                          recovery_s: float = 2.0, seed: int = 0) -> dict[str, Any]:
    """How the fused conflict K of ``model`` answers faults on held-out recordings ``recs``.

    For every sensor and every kind of :data:`FAULT_KINDS`, the fault is put on
    that sensor over ``window`` (fractions of each recording: the middle third by
    default) of every recording (:func:`inject_window_fault`), and the recordings
    run causally through the detector (``ContinuousFusion.run``, the batch twin of
    the streaming engine). Against the same recordings without the fault:

    - ``K_faulty`` / ``K_healthy``: mean K over the window's frames, faulty and healthy
      run (the same frames);
    - ``auroc``: of K, the window's frames of the faulty run (positive) against the
      same frames of the healthy run (0.5: K does not see the fault; above: K rises);
    - ``K_after`` / ``K_after_healthy``: mean K over the ``recovery_s`` seconds after
      the window (the sensor is back);
    - ``f1``, ``false_alarms_per_minute``: the event metrics with the fault.

    And on the healthy run alone, ``agreement``: mean K over frames where every
    non-vacuous source names the same class (arg-max) and where they do not, and
    the AUROC of K for "the sources disagree".
    """
    from predictors.evaluation import event_metrics

    from earlyturn.diagnostics import auroc

    if not isinstance(model, ContinuousFusion) or not model.is_fitted:
        raise ContinuousError("conflict_under_faults: 'model' must be a fitted ContinuousFusion")
    lo, hi = window
    if not 0 <= lo < hi <= 1:
        raise ContinuousError(f"conflict_under_faults: 'window' must be fractions 0 <= a < b <= 1;"
                              f" got {window!r}")
    rate = float(recs.frame_rate)
    L = recs.lengths.astype(np.int64)
    X = np.asarray(recs.X, dtype=np.float64)
    ch = [str(c) for c in recs.channels]
    idx = np.array([ch.index(c) for c in model.channels_])
    X = X[:, :, idx]
    sens = np.array(model.sensors_)
    healthy = model.run(X, L)
    base = event_metrics(model.triggers(healthy)[:3], recs.events, L, rate).pooled
    R, Tm = X.shape[:2]
    win = np.zeros((R, Tm), dtype=bool)
    after = np.zeros((R, Tm), dtype=bool)
    bounds = []
    for r in range(R):
        a, b = int(np.floor(lo * L[r])), int(np.floor(hi * L[r]))
        b = max(b, a + 1)
        bounds.append((a, b))
        win[r, a:b] = True
        after[r, b: min(L[r], b + int(round(recovery_s * rate)))] = True
    agree = np.zeros((R, Tm), dtype=bool)
    valid = np.arange(Tm)[None, :] < L[:, None]
    for r in range(R):
        agree[r, : L[r]] = _source_agreement(model, X[r, : L[r]])
    Kh = healthy.conflict
    out: dict[str, Any] = {
        "recordings": [str(v) for v in recs.recording], "frames": int(L.sum()),
        "window": [float(lo), float(hi)], "recovery_s": float(recovery_s),
        "healthy": {"K_mean": float(np.nanmean(Kh[valid])), "f1": base["f1"],
                    "false_alarms_per_minute": base["false_alarms_per_minute"]},
        "agreement": {"K_agree": float(np.nanmean(Kh[valid & agree])) if (valid & agree).any()
                      else None,
                      "K_disagree": float(np.nanmean(Kh[valid & ~agree]))
                      if (valid & ~agree).any() else None,
                      "share_disagree": float((valid & ~agree).sum() / valid.sum()),
                      "auroc_disagree": auroc(Kh[valid], ~agree[valid])},
        "faults": [],
    }
    rng = np.random.default_rng(seed)
    for sensor in dict.fromkeys(model.sensors_):
        cols = np.flatnonzero(sens == sensor)
        for kind in kinds:
            Xf = X.copy()
            for r, (a, b) in enumerate(bounds):
                Xf[r, : L[r]] = inject_window_fault(X[r, : L[r]], cols, kind, a, b, rng)
            res = model.run(Xf, L)
            m = event_metrics(model.triggers(res)[:3], recs.events, L, rate).pooled
            Kf = res.conflict
            out["faults"].append({
                "sensor": sensor, "kind": kind,
                "K_faulty": float(np.nanmean(Kf[win])), "K_healthy": float(np.nanmean(Kh[win])),
                "auroc": auroc(np.concatenate([Kf[win], Kh[win]]),
                               np.concatenate([np.ones(win.sum()), np.zeros(win.sum())])),
                "K_after": float(np.nanmean(Kf[after])) if after.any() else None,
                "K_after_healthy": float(np.nanmean(Kh[after])) if after.any() else None,
                "f1": m["f1"], "false_alarms_per_minute": m["false_alarms_per_minute"]})
    return _plain(out)
