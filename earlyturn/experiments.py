"""The paper's experiments: predictor models, leave-one-subject-out runs, and their results.

This module runs the models of :mod:`earlyturn.models` under
leave-one-subject-out and the experiments of Zhou & Wachs (section VI) on a
:class:`~predictors.segments.Segments` set:

1. feature sets ``raw``, ``te_10/30/50``, ``bte_10/30/50``, one LSTM on all
   channels (section VI-B);
2. LSTM against MD-DTW on ``raw`` and ``te_10/30/50`` (section VI-C);
3. the per-sensor LSTMs fused by Dempster's rule: ``TE_10``, ``+ context``,
   ``+ prev``, ``+ prev + context`` (section VI-D);
4. sensor dropout (beyond the paper): each sensor lost for the whole test
   segment, and random dropout of 10 %, 30 %, 50 % of the frames, against the
   single-sensor LSTMs and the fusion without dropout.

The human baseline of section VI-E cannot be re-run without people; the
report says so.

This module is the application layer: the metrics, folds, parallel runners
and significance tests are those of :mod:`predictors.evaluation` and
:mod:`predictors.stats`; the report is :mod:`earlyturn.report`.

References
----------
.. [1] T. Zhou and J. P. Wachs, "Early prediction for physical human robot
   collaboration in the operating room", sections IV-VI.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np

from earlyturn.configs import (
    MAIN_CONFIGS,
    ModelConfig,
    budget,
    get_config,
)
# the models live in earlyturn.models; their names stay importable from here
from earlyturn.models import (  # noqa: F401
    APP_HYPOTHESES,
    BURST_MEAN,
    DROPOUT_FRACTIONS,
    TAUS,
    DTWModel,
    ExperimentError,
    FusionModel,
    LSTMModel,
    PrefixModel,
    Scenario,
    _atomic_write,
    _jsonable,
    at_taus,
    decisions,
    dropout_scenarios,
    frame_for,
    load_fusion_model,
    make_model,
    prefix_positions,
    random_dropout,
)

# besides the models' names above, re-exported for the code written before the split
__all__ = [
    "check_segments",
    "evaluate_configs",
    "pooled_f1",
    "macro_f1",
    "f1_per_class",
    "confusion_matrices",
    "interval_metrics",
    "F1_KINDS",
    "scored",
    "summarize",
    "significance",
    "EXPERIMENTS",
    "experiment_configs",
    "run_experiments",
    "main_configs",
    "comparison_scenarios",
    "with_seed",
]


# ---------------------------------------------------------------------------------------
# checks before any training
# ---------------------------------------------------------------------------------------

def check_segments(segments: Any, taus: Sequence[float] = TAUS,
                   configs: Sequence[ModelConfig] = ()) -> list[Any]:
    """Everything that can be wrong with the input, before any training starts.

    The generic checks — one subject only (no fold possible), a class missing
    from a training fold, segments shorter than the smallest τ allows, NaN
    channels — are :func:`predictors.evaluation.validate_for_evaluation`'s;
    this adds the configuration checks (sensors the file lacks, a fusion
    configuration on a file with one sensor only is allowed).

    Returns
    -------
    list of predictors.evaluation.Fold
        The leave-one-subject-out folds.

    Raises
    ------
    predictors.evaluation.EvaluationError, predictors.segments.InvalidSegmentsError
        Bad segments.
    ExperimentError
        A configuration that cannot run on these segments.
    """
    from predictors.evaluation import validate_for_evaluation

    names = getattr(segments, "hypotheses", None)
    if getattr(segments, "class_names", None) is not None and len(segments):
        counts = np.bincount(np.asarray(segments.y), minlength=len(names))
        empty = [f"{names[i]!r} (label {i})" for i in np.flatnonzero(counts == 0)]
        if empty:
            raise ExperimentError(
                f"The segments file's 'classes' key names {len(names)} classes, but no segment "
                f"has {', '.join(empty)}: no model can learn a class it never sees; drop it "
                f"from 'classes' (and renumber 'y') or add segments of it.")
    for cfg in configs:
        if cfg.kind == "fusion" and cfg.sources is not None:
            missing = [s for s in cfg.sources if s not in segments.sensor_names]
            if missing:
                raise ExperimentError(f"The sources of configuration {cfg.name!r} name sensors "
                                      f"{missing} that the segments file does not have; its "
                                      f"'sensors' key holds {list(segments.sensor_names)}.")
    return list(validate_for_evaluation(segments, tuple(taus)))


# ---------------------------------------------------------------------------------------
# the cross-validation
# ---------------------------------------------------------------------------------------

@dataclass(frozen=True)
class _Task:
    """One fit on one fold, predicting for every configuration that shares the fit."""

    configs: tuple[ModelConfig, ...]
    fold: int
    subject: Any
    train: np.ndarray
    test: np.ndarray
    taus: tuple[float, ...]
    scenarios: tuple[tuple[str, ...], ...]
    save_dirs: tuple[str | None, ...]


def _training_key(cfg: ModelConfig) -> Any:
    """Configurations with equal keys train the very same models.

    Fusion configurations that differ only in how they fuse (context, previous
    belief, rule) share their per-sensor LSTMs: they are fitted once per fold,
    which also makes experiment 3 a comparison of the fusion alone.
    """
    from earlyturn.configs import ContextSettings, PrevSettings

    if cfg.kind != "fusion":
        return ("single", cfg.name)
    from earlyturn.configs import StackSettings

    return replace(cfg, name="", context=ContextSettings(), prev=PrevSettings(), rule="dempster",
                   combiner="rule", stack=replace(StackSettings(),
                                                  val_fraction=cfg.stack.val_fraction))


def _stack_source_name(cfg: ModelConfig, fusion: ModelConfig) -> str | None:
    """``"boosting:all"`` when the plain ``boosting`` configuration is the very model the
    learned fusion refits on all training subjects (same kind, seed), else None."""
    if (cfg.kind in ("logistic", "boosting") and fusion.kind == "fusion"
            and fusion.combiner == "learned" and f"{cfg.kind}_all" in fusion.stack.candidates
            and cfg.seed == fusion.seed):
        return f"{cfg.kind}:all"
    return None


def _share_stack_sources(groups: dict[Any, list[Any]]) -> dict[Any, list[Any]]:
    """Move the ``logistic``/``boosting`` configurations into the learned fusion's task.

    The learned fusion refits logistic regression and gradient boosting on all
    training subjects of the fold; the baselines of the same name are those very
    models, so they are read from it instead of being fitted a second time (the
    comparison is then with the identical single model).
    """
    learned = [k for k, ms in groups.items() if any(c.kind == "fusion" and c.combiner == "learned"
                                                     for c, _ in ms)]
    if not learned:
        return groups
    key = learned[0]
    fusion = next(c for c, _ in groups[key] if c.kind == "fusion" and c.combiner == "learned")
    out: dict[Any, list[Any]] = {}
    for k, members in groups.items():
        if k != key and all(_stack_source_name(c, fusion) for c, _ in members):
            out.setdefault(key, list(groups[key])).extend(members)
        else:
            out.setdefault(k, list(members))
    return out


def _run_task(segments: Any, task: _Task) -> list[dict[str, Any]]:
    """Fit on the training fold, predict the test fold: one unit of parallel work."""
    first = task.configs[0]
    try:
        import torch

        torch.set_num_threads(max(1, first.lstm.threads))
    except ImportError:  # pragma: no cover - torch is a dependency
        pass
    # the folds run in parallel processes: every library inside one runs on lstm.threads
    # threads (scikit-learn's OpenMP would otherwise take every core in every process)
    from threadpoolctl import threadpool_limits

    import predictors.eknn as eknn

    # the EK-NN's neighbour selection has a thread pool of its own; restored afterwards,
    # since with n_jobs=1 the task runs in the caller's process
    threads, eknn.SEARCH_THREADS = eknn.SEARCH_THREADS, max(1, first.lstm.threads)
    try:
        with threadpool_limits(limits=max(1, first.lstm.threads)):
            return _run_task_limited(segments, task, first)
    finally:
        eknn.SEARCH_THREADS = threads


def _run_task_limited(segments: Any, task: _Task, first: ModelConfig) -> list[dict[str, Any]]:
    t0 = time.perf_counter()
    train, test = segments.subset(task.train), segments.subset(task.test)
    model = make_model(first)
    if first.normalization == "global":
        model.everything = segments
    model.fit(train)
    t_fit = time.perf_counter() - t0
    out = []
    fused_cfg = next((c for c in task.configs if c.kind == "fusion" and c.combiner == "learned"),
                     first)
    for cfg, scs, save in zip(task.configs, task.scenarios, task.save_dirs, strict=True):
        shared = _stack_source_name(cfg, fused_cfg) if isinstance(model, FusionModel) else None
        if shared is not None:
            model.config = fused_cfg
            single = PrefixModel.from_source(cfg, model.ensure_stack().cheap_[shared], train)
            out.append({"config": cfg.name, "fold": task.fold, "subject": task.subject,
                        "test": task.test, "predictions": single.predict_scenarios(
                            test, task.taus, scs),
                        "info": {"model": cfg.kind, "shared_with": fused_cfg.name},
                        "fit_seconds": t_fit, "shared_fit": True,
                        "seconds": time.perf_counter() - t0, "diagnostics": None})
            continue
        model.config = cfg
        preds = model.predict_scenarios(test, task.taus, scs)
        diag = None
        if isinstance(model, FusionModel) and cfg.combiner == "learned" and len(model.frame_) == 2:
            # the diagnostics (coverage of [bel, pl], per-source disagreement) are those of a
            # binary frame; with k classes the interval decision is reported instead
            from earlyturn.diagnostics import fold_diagnostics

            diag = fold_diagnostics(model, test, task.taus, seed=cfg.seed + 7 * task.fold)
        if save is not None and isinstance(model, FusionModel):
            model.save(save, extra={"test_subject": task.subject, "fold": task.fold,
                                    "trained_on": "all subjects but the test subject"})
        out.append({"config": cfg.name, "fold": task.fold, "subject": task.subject,
                    "test": task.test, "predictions": preds,
                    "interval": getattr(model, "interval_", None), "info": model.info_,
                    "fit_seconds": t_fit, "shared_fit": len(task.configs) > 1,
                    "seconds": time.perf_counter() - t0, "diagnostics": diag})
    return out


def _run_parallel(segments: Any, items: list[Any], backend: str, n_jobs: int,
                  scheduler: str | None, progress: Any) -> list[Any]:
    from predictors.parallel import run_folds

    done = run_folds(_run_task, items, backend=backend, n_jobs=n_jobs, scheduler=scheduler,
                     shared=segments, progress=progress, label="folds x models")
    return [rec for recs in done for rec in recs]


def evaluate_configs(segments: Any, configs: Sequence[ModelConfig | str],
                     taus: Sequence[float] = TAUS, *, n_jobs: int = 2, backend: str = "joblib",
                     scheduler: str | None = None, scenarios: dict[str, Sequence[str]] | None = None,
                     save_models: str | Path | None = None, save_fold: int = 0,
                     progress: bool | Callable[[int, int], None] | None = None) -> dict[str, Any]:
    """Leave-one-subject-out evaluation of several configurations.

    Every configuration is fitted per fold on the training subjects only
    (a fresh model per fold) and predicts the test subject at every τ; fusion
    configurations that differ only in how they fuse share one fit of their
    per-sensor LSTMs per fold. Folds and models run in parallel (``backend="joblib"``: local
    processes; ``"dask"``: the cluster at ``scheduler``).

    Parameters
    ----------
    segments : Segments
        The data; grouping by ``subject``.
    configs : sequence of ModelConfig or str
        Configurations (or names of :data:`earlyturn.configs.NAMED_CONFIGS`).
    taus : sequence of float
        Prefix fractions.
    n_jobs, backend, scheduler
        Passed to :func:`predictors.parallel.run_folds`.
    scenarios : dict, optional
        ``config name -> scenarios`` (fusion only; see :class:`Scenario`);
        every configuration gets ``("none",)`` otherwise.
    save_models : path, optional
        Directory where the fusion models of fold ``save_fold`` are written
        (``<save_models>/<config name>/``) for ``earlyturn replay``.
    progress : bool or callable, optional
        ``True`` for a rich progress bar, or ``progress(done, total)``.

    Returns
    -------
    dict
        ``{"taus", "folds" (subjects), "configs": {name: {scenario: summary}},
        "raw": per-task records}``; see :func:`summarize`.

    Raises
    ------
    ExperimentError, predictors.segments.InvalidSegmentsError
        Before any training, for bad input (see :func:`check_segments`).
    """
    cfgs = [get_config(c) if isinstance(c, str) else c for c in configs]
    names = [c.name for c in cfgs]
    if len(set(names)) != len(names):
        raise ExperimentError(f"The configs parameter of earlyturn.experiments.evaluate_configs "
                              f"must have unique names; got {names} instead.")
    taus = tuple(float(t) for t in taus)
    scenarios = dict(scenarios or {})
    for name, scs in scenarios.items():
        if name not in names:
            raise ExperimentError(f"The scenarios parameter of evaluate_configs names "
                                  f"configuration {name!r}, which is not among {names}.")
        for sc in scs:
            Scenario.parse(sc)
    folds = check_segments(segments, taus, cfgs)
    groups: dict[Any, list[tuple[ModelConfig, tuple[str, ...]]]] = {}
    for cfg in cfgs:
        scs = tuple(scenarios.get(cfg.name, ("none",)))
        if "none" not in scs:
            scs = ("none",) + scs
        if cfg.kind == "dtw" and scs != ("none",):
            raise ExperimentError(f"Dropout scenarios apply to fusion, LSTM and prefix-statistics "
                                  f"configurations; {cfg.name!r} is {cfg.kind!r}.")
        if cfg.kind != "fusion" and any(Scenario.parse(x).kind == "only" for x in scs):
            raise ExperimentError(f"The 'only:<sensor>' scenario is the fusion's single-sensor "
                                  f"result; {cfg.name!r} is {cfg.kind!r}.")
        groups.setdefault(_training_key(cfg), []).append((cfg, scs))
    groups = _share_stack_sources(groups)
    tasks = []
    for members in groups.values():
        for i, fold in enumerate(folds):
            saves = tuple(str(Path(save_models) / c.name) if save_models is not None
                          and c.kind == "fusion" and i == save_fold else None
                          for c, _ in members)
            tasks.append(_Task(tuple(c for c, _ in members), i, fold.test_group,
                               np.asarray(fold.train), np.asarray(fold.test), taus,
                               tuple(sc for _, sc in members), saves))
    t0 = time.perf_counter()
    records = _run_parallel(segments, tasks, backend, n_jobs, scheduler, progress)
    wall = time.perf_counter() - t0
    summary = summarize(segments, cfgs, folds, records, taus, wall_seconds=wall)
    if len(cfgs) > 1:
        try:
            summary["significance"] = significance(summary, names)
        except ValueError as exc:  # e.g. F1 undefined everywhere: reported, not fatal
            summary["significance"] = {"error": f"{type(exc).__name__}: {exc}"}
    return summary


def summarize(segments: Any, configs: Sequence[ModelConfig], folds: list[Any],
              records: list[dict[str, Any]], taus: Sequence[float],
              wall_seconds: float | None = None) -> dict[str, Any]:
    """Metrics per fold and mean ± standard error over folds, per configuration and scenario.

    Per fold, :func:`predictors.evaluation.fold_metrics` of the :func:`scored`
    labels (a -1, no decision, is the wrong answer; F1 at every τ with
    positive class 1, PoF and PoC per segment — 1.0 when never correct —
    averaged over the fold's test segments of both classes, accuracy,
    earliness and their harmonic mean) and the exact chance baselines of
    :func:`~predictors.evaluation.chance_metrics`; over folds,
    :func:`predictors.evaluation.summarize` (mean, and standard error = sample
    standard deviation / sqrt(number of folds)).

    Returns
    -------
    dict
        ``taus``, ``folds`` (test subjects in fold order), ``configs``:
        ``name -> {"config", "scenarios": {scenario: entry}, "predictions",
        "tests"}`` where an entry holds ``f1``, ``accuracy`` (``mean``/``se``
        lists), ``pof``, ``poc``, ``earliness``, ``harmonic_mean``
        (``mean``/``se``), ``folds`` (per-fold records); ``chance``.
    """
    from predictors import evaluation as E

    y = np.asarray(segments.y)
    taus = tuple(float(t) for t in taus)
    classes = list(segments.hypotheses)
    k = len(classes)
    out: dict[str, Any] = {}
    chance = None
    for cfg in configs:
        recs = sorted((r for r in records if r["config"] == cfg.name), key=lambda r: r["fold"])
        per_scenario: dict[str, Any] = {}
        for sc in recs[0]["predictions"]:
            results = []
            for r in recs:
                te, tr = np.asarray(r["test"]), np.asarray(folds[r["fold"]].train)
                pred = np.asarray(r["predictions"][sc])
                metrics = E.fold_metrics(y[te], scored(y[te], pred), taus)
                chance_of = {st: E.chance_metrics(y[te], y[tr], taus, strategy=st)
                             for st in E.CHANCE_STRATEGIES}
                if k > 2:
                    _macro_metrics(metrics, chance_of, y[te], y[tr], pred, taus, k)
                results.append(E.FoldResult(
                    fold=r["fold"], test_group=_jsonable_key(r["subject"]), test_index=te,
                    y_true=y[te], predictions=pred, scores=None, metrics=metrics,
                    chance=chance_of))
            summ = E.summarize(results)
            if chance is None:
                chance = summ["chance"]
            per_scenario[sc] = _entry(summ, results, recs if sc == "none" else None)
            y_all = np.concatenate([fr.y_true for fr in results])
            p_all = np.concatenate([np.asarray(fr.predictions) for fr in results])
            per_scenario[sc]["pooled_f1"] = pooled_f1(y_all, p_all, n_classes=k)
            per_scenario[sc]["f1_kind"] = F1_KINDS[k > 2]
            if k > 2:
                per_scenario[sc]["pooled_f1_per_class"] = {
                    name: vals for name, vals in zip(classes, f1_per_class(y_all, p_all, k),
                                                     strict=True)}
                per_scenario[sc]["confusion"] = confusion_matrices(y_all, p_all, k)
            if sc == "none" and all(r.get("interval") is not None for r in recs):
                per_scenario[sc]["interval_decision"] = interval_metrics(
                    y_all, np.concatenate([np.asarray(r["interval"]) for r in recs]))
        diags = [r["diagnostics"] for r in recs if r.get("diagnostics") is not None]
        out[cfg.name] = {"config": cfg, "scenarios": per_scenario,
                         "diagnostics": _pool_diagnostics(diags, taus),
                         "predictions": {r["fold"]: r["predictions"] for r in recs},
                         "interval": {r["fold"]: r["interval"] for r in recs
                                      if r.get("interval") is not None},
                         "tests": {r["fold"]: np.asarray(r["test"]) for r in recs}}
    return {"taus": list(taus), "folds": [_jsonable_key(f.test_group) for f in folds],
            "configs": out, "chance": chance, "wall_seconds": wall_seconds,
            "classes": classes, "f1_kind": F1_KINDS[k > 2]}


#: What ``f1`` means in a summary: with two classes the F1 of class 1 (the paper's), with
#: more the macro-averaged F1 (:func:`macro_f1`).
F1_KINDS = ("f1 of class 1", "macro f1")


def f1_per_class(y_true: np.ndarray, predictions: np.ndarray, n_classes: int
                 ) -> list[list[float | None]]:
    """F1 of every class at every τ, ``[class][τ]``; None where the class is neither true
    nor predicted (0/0). A -1 (no decision) is a miss of the true class and a false alarm
    of none.

    >>> f1_per_class(np.array([0, 1, 2]), np.array([[0], [2], [-1]]), 3)
    [[1.0], [0.0], [0.0]]
    """
    y = np.asarray(y_true)[:, None]
    p = np.asarray(predictions)
    out = []
    for c in range(int(n_classes)):
        tp = ((p == c) & (y == c)).sum(axis=0)
        fp = ((p == c) & (y != c)).sum(axis=0)
        fn = ((p != c) & (y == c)).sum(axis=0)
        den = 2 * tp + fp + fn
        out.append([None if d == 0 else float(2 * a / d) for a, d in zip(tp, den, strict=True)])
    return out


def macro_f1(y_true: np.ndarray, predictions: np.ndarray, n_classes: int
             ) -> list[float | None]:
    """The macro-averaged F1 at every τ: the mean of the per-class F1 over the classes that
    are true or predicted there (scikit-learn's ``f1_score(average="macro")`` with its
    default labels, a -1 being a label of its own that is never right).

    >>> macro_f1(np.array([0, 1, 2]), np.array([[0], [2], [-1]]), 3)
    [0.3333333333333333]
    """
    per = f1_per_class(y_true, predictions, n_classes)
    out: list[float | None] = []
    for j in range(np.asarray(predictions).shape[1]):
        vals = [row[j] for row in per if row[j] is not None]
        out.append(float(np.mean(vals)) if vals else None)
    return out


def _macro_metrics(metrics: dict[str, Any], chance: dict[str, Any], y_test: np.ndarray,
                   y_train: np.ndarray, pred: np.ndarray, taus: Sequence[float], k: int) -> None:
    """Replace the F1 of class 1 of one fold's metrics and chance baselines by the macro F1.

    The chance macro F1 is the mean over the test fold's classes of the exact expected F1 of
    each class (:func:`predictors.evaluation.chance_metrics` with that class as positive).
    """
    from predictors import evaluation as E

    metrics["f1"] = macro_f1(y_test, pred, k)
    metrics["f1_per_class"] = f1_per_class(y_test, pred, k)
    present = np.unique(y_test).tolist()
    for st in chance:
        per = [E.chance_metrics(y_test, y_train, taus, strategy=st, positive=int(c))["f1"]
               for c in present]
        chance[st]["f1"] = [None if any(v[j] is None for v in per)
                            else float(np.mean([v[j] for v in per])) for j in range(len(taus))]


def confusion_matrices(y_true: np.ndarray, predictions: np.ndarray, n_classes: int
                       ) -> list[list[list[int]]]:
    """Counts ``[τ][true class][predicted]``, the last column no decision (-1).

    >>> confusion_matrices(np.array([0, 1]), np.array([[0], [-1]]), 2)
    [[[1, 0, 0], [0, 0, 1]]]
    """
    y = np.asarray(y_true)
    p = np.asarray(predictions)
    k = int(n_classes)
    out = []
    for j in range(p.shape[1]):
        col = np.where(p[:, j] < 0, k, p[:, j])
        m = np.zeros((k, k + 1), dtype=np.int64)
        np.add.at(m, (y, col), 1)
        out.append(m.tolist())
    return out


def interval_metrics(y_true: np.ndarray, interval: np.ndarray) -> dict[str, list[float | None]]:
    """The set-valued decision (:func:`earlyturn.models.interval_decisions`) over all folds:
    per τ the fraction of segments decided (``coverage``; the rest abstained) and the
    accuracy on the decided ones (``accuracy_decided``, None where none was decided).

    >>> interval_metrics(np.array([1, 0, 1]), np.array([[1, -1], [1, 0], [-1, 1]]))
    {'coverage': [0.6666666666666666, 0.6666666666666666], 'accuracy_decided': [0.5, 1.0]}
    """
    y = np.asarray(y_true)[:, None]
    iv = np.asarray(interval)
    decided = iv >= 0
    n = decided.sum(axis=0)
    right = ((iv == y) & decided).sum(axis=0)
    return {"coverage": [float(v) for v in decided.mean(axis=0)],
            "accuracy_decided": [None if d == 0 else float(r / d)
                                 for r, d in zip(right, n, strict=True)]}


def scored(y_true: np.ndarray, predictions: np.ndarray) -> np.ndarray:
    """The labels as the metrics score them: a -1 (no decision) becomes the wrong answer.

    A fused mass that is vacuous (every source dropped) has no decision
    (:func:`evidence.decide` gives -1); the metrics take labels ``0..K-1``, so
    a -1 is replaced by the next label after the true one, which is never
    right.

    >>> scored(np.array([1, 0]), np.array([[1, -1], [-1, 0]])).tolist()
    [[1, 0], [1, 0]]
    """
    y = np.asarray(y_true)
    pred = np.asarray(predictions)
    k = max(2, int(max(y.max(initial=0), pred.max(initial=0))) + 1)
    return np.where(pred < 0, (y[:, None] + 1) % k, pred)


def pooled_f1(y_true: np.ndarray, predictions: np.ndarray, n_classes: int = 2
              ) -> list[float | None]:
    """F1 at every τ over all segments of all folds (a -1 counts as wrong): of class 1 with
    two classes, the macro F1 (:func:`macro_f1`) with more.

    >>> pooled_f1(np.array([1, 1, 0]), np.array([[1, -1], [0, 1], [1, 0]]))
    [0.5, 0.6666666666666666]
    """
    from predictors.evaluation import f1_at_taus

    if n_classes > 2:
        return macro_f1(y_true, predictions, n_classes)
    y = np.asarray(y_true)
    f1 = f1_at_taus(y, scored(y, predictions))
    return [None if not np.isfinite(v) else float(v) for v in f1]


def _pool_diagnostics(diags: list[dict[str, Any]], taus: Sequence[float]) -> dict[str, Any] | None:
    if not diags:
        return None
    from earlyturn.diagnostics import pool

    return pool(diags, taus)


def _jsonable_key(v: Any) -> Any:
    return v.item() if isinstance(v, np.generic) else v


def _ms(d: dict[str, Any]) -> dict[str, Any]:
    return {"mean": d["mean"], "se": d["se"]}


def _entry(summ: dict[str, Any], results: list[Any], recs: list[dict[str, Any]] | None
           ) -> dict[str, Any]:
    rows = []
    for k, fr in enumerate(results):
        m = fr.metrics
        row = {"fold": fr.fold, "subject": fr.test_group, "n_test": m["n"], "f1": m["f1"],
               "accuracy": m["accuracy"], "pof": m["pof"], "poc": m["poc"],
               "earliness": m["early"]["earliness"], "harmonic_mean": m["early"]["hm"],
               "pof_by_class": m["pof_by_class"], "poc_by_class": m["poc_by_class"]}
        if "f1_per_class" in m:
            row["f1_per_class"] = m["f1_per_class"]
        if recs is not None:
            row["info"] = recs[k]["info"]
            row["fit_seconds"] = recs[k]["fit_seconds"]
        rows.append(row)
    return {"f1": _ms(summ["f1"]), "accuracy": _ms(summ["accuracy"]), "pof": _ms(summ["pof"]),
            "poc": _ms(summ["poc"]), "earliness": _ms(summ["earliness"]),
            "harmonic_mean": _ms(summ["early_hm"]), "early_accuracy": _ms(summ["early_accuracy"]),
            "pooled": summ["pooled"], "folds": rows}


# ---------------------------------------------------------------------------------------
# the four experiments
# ---------------------------------------------------------------------------------------

EXPERIMENTS: dict[str, dict[str, Any]] = {
    "feature_sets": {
        "title": "Experiment 1: feature sets (one LSTM on all channels)",
        "paper": "section VI-B, Fig. 8-9",
        "configs": ["lstm_raw", "lstm_te_10", "lstm_te_30", "lstm_te_50", "lstm_bte_10",
                    "lstm_bte_30", "lstm_bte_50"],
        # paper: with feature selection (TE_m and BTE_m) against without (raw)
        "factor": {"lstm_raw": "raw", "*": "feature selection"},
    },
    "lstm_vs_dtw": {
        "title": "Experiment 2: LSTM against MD-DTW",
        "paper": "section VI-C, Fig. 10",
        "configs": ["lstm_raw", "lstm_te_10", "lstm_te_30", "lstm_te_50", "dtw_raw",
                    "dtw_te_10", "dtw_te_30", "dtw_te_50"],
        "factor": {"lstm_*": "LSTM", "dtw_*": "DTW"},
    },
    "fusion": {
        "title": "Experiment 3: fusion configurations (Dempster's rule)",
        "paper": "section VI-D, Fig. 11",
        "configs": ["fusion_te_10", "fusion_te_10_context", "fusion_te_10_prev",
                    "fusion_te_10_prev_context"],
        "factor": None,
    },
    "dropout": {
        "title": "Experiment 4: sensor dropout (beyond the paper)",
        "paper": "not in the paper",
        "configs": ["fusion_te_10_prev_context"],
        "factor": None,
    },
}
"""The four experiments: their configurations and the ANOVA factor of each."""


def experiment_configs(names: Sequence[str] = tuple(EXPERIMENTS), preset: str = "reproduce",
                       ) -> list[ModelConfig]:
    """The distinct configurations the named experiments need, with a budget preset."""
    seen: dict[str, ModelConfig] = {}
    for e in names:
        if e not in EXPERIMENTS:
            raise ExperimentError(f"The experiment name must be one of {list(EXPERIMENTS)}; "
                                  f"got {e!r} instead.")
        for c in EXPERIMENTS[e]["configs"]:
            seen.setdefault(c, budget(get_config(c), preset))
    return list(seen.values())


def factor_level(spec: dict[str, str], name: str) -> str:
    """The ANOVA factor level of a configuration (``*`` patterns as in :data:`EXPERIMENTS`)."""
    if name in spec:
        return spec[name]
    for pat, level in spec.items():
        if pat.endswith("*") and name.startswith(pat[:-1]) and pat != "*":
            return level
    return spec.get("*", name)


def significance(summary: dict[str, Any], names: Sequence[str],
                 factor: dict[str, str] | None = None, scenario: str = "none") -> dict[str, Any]:
    """Block-design ANOVA of F1 (folds and τ as blocks) and Tukey's HSD (section VI).

    The response is the F1 score of every (configuration, fold, τ); the
    treatment is the configuration, or the factor level it maps to (e.g.
    ``LSTM`` vs ``DTW``, with the feature set then another block, as the
    paper does); folds and τ are blocks. Uses :mod:`predictors.stats`.
    """
    from predictors import stats

    response, treatment, fold_b, tau_b, extra_b = [], [], [], [], []
    for name in names:
        entry = summary["configs"][name]["scenarios"][scenario]
        level = factor_level(factor, name) if factor else name
        for row in entry["folds"]:
            for k, f1 in enumerate(row["f1"]):
                response.append(f1)
                treatment.append(level)
                fold_b.append(str(row["subject"]))
                tau_b.append(str(summary["taus"][k]))
                extra_b.append(name.split("_", 1)[1] if factor else "")
    data: dict[str, Any] = {"f1": np.array([np.nan if v is None else v for v in response],
                                            dtype=float),
                            "method": np.array(treatment), "fold": np.array(fold_b),
                            "tau": np.array(tau_b), "feature_set": np.array(extra_b)}
    blocks = ["fold", "tau"]
    if factor and len(set(extra_b)) > 1 and len(set(zip(treatment, extra_b))) > len(set(extra_b)):
        blocks.append("feature_set")  # LSTM vs DTW: the feature set is a block (paper VI-C)
    ok = np.isfinite(data["f1"])  # F1 undefined (0/0) in a fold: that observation is left out
    data = {k: v[ok] for k, v in data.items()}
    res = stats.block_anova(data, response="f1", treatment="method", blocks=blocks)
    tuk = stats.tukey_hsd(anova=res)
    out = {"design": "the paper's: every (fold, tau) an observation, folds and tau as blocks; "
                     "the ten tau of one fold are not independent, so its p-values are "
                     "overstated (see per_fold)",
           "anova": res.to_dict(), "tukey": tuk.to_dict(), "levels": sorted(set(treatment)),
           "blocks": blocks, "n_left_out": int((~ok).sum()),
           "p": float(res.p)}
    out["per_fold"] = _per_fold_significance(summary, names, factor, scenario, blocks)
    return out


def _per_fold_significance(summary: dict[str, Any], names: Sequence[str],
                           factor: dict[str, str] | None, scenario: str,
                           blocks: list[str]) -> dict[str, Any]:
    """One value per (fold, configuration) — F1 averaged over τ — folds as blocks
    (:func:`predictors.stats.fold_summary_anova`); reported, not fatal, when it cannot run."""
    from predictors import stats

    try:
        values, folds = {}, None
        for name in names:
            rows = summary["configs"][name]["scenarios"][scenario]["folds"]
            values[name] = np.array([[np.nan if v is None else v for v in r["f1"]] for r in rows],
                                    dtype=float)
            fl = [str(r["subject"]) for r in rows]
            if folds is not None and fl != folds:
                raise ValueError("the configurations' folds differ")
            folds = fl
        kw: dict[str, Any] = {"folds": folds}
        if factor:
            kw["treatment"] = {n: factor_level(factor, n) for n in names}
            if "feature_set" in blocks:
                kw["extra_blocks"] = {"feature_set": {n: n.split("_", 1)[1] for n in names}}
        res = stats.fold_summary_anova(values, **kw)
    except (ValueError, KeyError) as exc:
        return {"error": f"{type(exc).__name__}: {exc}"}
    return {"design": "one value per (fold, configuration): F1 averaged over tau; folds as "
                      "blocks (randomised-block / repeated-measures ANOVA)",
            "anova": res["anova"].to_dict(), "tukey": res["tukey"].to_dict(),
            "p": float(res["p"]), "p_gg": None if res["p_gg"] is None else float(res["p_gg"]),
            "folds_left_out": list(res["folds_left_out"])}


def run_experiments(segments: Any, names: Sequence[str] = tuple(EXPERIMENTS), *,
                    preset: str = "reproduce", taus: Sequence[float] = TAUS, n_jobs: int = 2,
                    backend: str = "joblib", scheduler: str | None = None,
                    save_models: str | Path | None = None,
                    progress: Callable[[int, int], None] | None = None) -> dict[str, Any]:
    """Experiments 1-4 on ``segments``: one cross-validation, shared configurations.

    A configuration used by two experiments (``lstm_te_10`` in 1 and 2) is
    fitted once. Returns the summary of :func:`evaluate_configs` with an
    ``experiments`` entry: per experiment its configurations and its
    significance test.
    """
    cfgs = experiment_configs(names, preset)
    scen: dict[str, Sequence[str]] = {}
    if "dropout" in names:
        sensors = list(segments.sensor_names)
        for c in EXPERIMENTS["dropout"]["configs"]:
            scen[c] = dropout_scenarios(sensors)
    summary = evaluate_configs(segments, cfgs, taus, n_jobs=n_jobs, backend=backend,
                               scheduler=scheduler, scenarios=scen, save_models=save_models,
                               progress=progress)
    exps: dict[str, Any] = {}
    for e in names:
        spec = EXPERIMENTS[e]
        entry: dict[str, Any] = {"title": spec["title"], "paper": spec["paper"],
                                 "configs": list(spec["configs"])}
        if e == "dropout":
            entry["scenarios"] = list(scen[spec["configs"][0]])
        else:
            try:
                entry["significance"] = significance(summary, spec["configs"], spec["factor"])
            except Exception as exc:  # noqa: BLE001 - a failed test is reported, not fatal
                entry["significance"] = {"error": f"{type(exc).__name__}: {exc}"}
        exps[e] = entry
    summary["experiments"] = exps
    return summary


def comparison_scenarios(configs: Sequence[ModelConfig], sensors: Sequence[str]
                         ) -> dict[str, tuple[str, ...]]:
    """The dropout scenarios of ``run`` and ``evaluate``: each sensor lost (when there are two
    or more) and random bursts over 30 % of the frames, for every model that can be fed them."""
    out = {}
    for c in configs:
        if c.kind not in ("fusion", "lstm", "logistic", "boosting"):
            continue
        own = [s for s in sensors if c.kind != "fusion" or c.sources is None or s in c.sources]
        out[c.name] = (tuple(f"lost:{s}" for s in own) if len(own) > 1 else ()) + ("random:0.3",)
    return out


def main_configs(preset: str = "run") -> list[ModelConfig]:
    """``fusion``, ``lstm`` and ``dtw`` with a budget preset."""
    return [budget(get_config(n), preset) for n in MAIN_CONFIGS]


def with_seed(configs: Sequence[ModelConfig], seed: int) -> list[ModelConfig]:
    """The configurations with ``seed`` replaced."""
    return [replace(c, seed=int(seed)) for c in configs]


