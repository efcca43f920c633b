"""aeon's TEASER beside our best configurations, on aeon's shipped sets and on the simulated room.

Issue 12, item 5 ("Peers, side by side"). Two parts, in one process each:

**UEA/UCR sets shipped in the aeon wheel** (loaded offline from
``aeon/datasets/data``: the multivariate BasicMotions and the univariate
GunPoint, ArrowHead and ItalyPowerDemand, all equal length), on their
**published train/test splits**, with their own classes (4, 2, 3, 2):

- TEASER (``aeon.classification.early_classification.TEASER``) with its
  defaults (WEASEL on univariate data, MUSE on multivariate, 20 checkpoints
  ``round(L / i)``, a one-class SVM per checkpoint with its gamma grid, the
  number of consecutive agreeing decisions tuned on the training set) and
  ``random_state=seed``, ``n_jobs=1``. Its **own** accuracy, earliness and
  harmonic mean are ``TEASER.score(X_test, y_test)``, aeon's definition:
  earliness = mean over the test cases of (checkpoint length at the decision)
  / L, HM = 2·acc·(1−earliness) / (acc + 1−earliness).
- TEASER **forced at τ**: its per-checkpoint classifier
  (``estimators_[k].predict_proba``) at the largest checkpoint at or below
  ⌈τL⌉ (arg-max, ties to the first class); where no checkpoint is at or
  below ⌈τL⌉ there is no decision, counted wrong. This is what TEASER would
  answer if it had to answer after ⌈τL⌉ points, with nothing it has not seen.
  Beside it, TEASER's **own decision by τ**: the label it has committed to by
  ⌈τL⌉ points (its one-class SVMs and consecutive rule, read from
  ``state_info`` after a full-length predict), "no decision yet" counted wrong.
- Ours: the project's ``fusion`` (the learned fusion, the configuration
  ``earlyturn evaluate`` is judged by) and ``boosting`` (gradient boosting on
  prefix statistics, the best single model it fuses), budget preset ``run``,
  built with ``earlyturn.models.make_model`` and fitted on the train split,
  predicting the test split at every τ from its first ⌈τL⌉ frames. Each split
  is converted to a segments file with ``benchmarks/robustness/make_sets.py``'s
  converter (``_from_series``: aeon's (n, C, L) to our (N, L, C); BasicMotions
  as sensors ``acc`` and ``gyro`` as there). The learned fusion calibrates on
  held-out *training subjects*; the UEA files have none, so the train split
  gets 8 pseudo-subjects (``make_sets.pseudo_subjects``, stratified by class,
  seed 0) and the test split is one more "subject"; nothing is left-one-out.
  Our earliness: a fixed-τ predictor decides after ⌈τL⌉ of L points for every
  case, so its HM at τ is HM(acc(τ), ⌈τL⌉/L); and the stopping rule the
  project already has (``predictors.evaluation.early_decision`` with its
  default consistency 2, TEASER's consecutive-agreement check on the ten τ
  0.1 … 1.0: commit at the first τ where the last two predictions agree),
  earliness ⌈τL⌉/L at the committed τ. Neither is tuned on the test split.

Metrics at τ: accuracy and macro-F1 over the set's classes (a -1 / no
decision is a false negative of the true class and no one's false positive).

**The simulated operating room** (the default segments of ``earlyturn run``,
``earlyturn.data.cache.default_segments()``, 12 subjects, binary
"requesting"), leave one subject out: TEASER on segments **padded with
each segment's last value** to the longest (81 frames; causal: the padding
repeats the past, never shows the future), forced at τ from the first
⌈τL_i⌉ frames of each segment *i* (so the classifiers never see a test
segment's padding: every checkpoint used is ≤ L_i). MUSE on 50 channels ×
~1,980 training segments × 14 checkpoints × 6 fits per fold is far beyond
the budget (one MUSE fit on BasicMotions' 40 × 6 series takes 2–7 s), so
TEASER's per-checkpoint classifier there is aeon's ``SummaryClassifier``
(per-channel summary statistics) with a random forest of ``--room-trees``
trees (default 20); everything else of TEASER stays default. Pooled F1 of
class 1 per τ, on the test subjects run (``--room-subjects``: the first *n*
subjects in sorted order, default 3, for the same budget reason), beside
``fusion``'s and ``boosting``'s pooled F1 on **the same test segments**,
read from the ``predictions.npz`` of an ``earlyturn run`` on that segments
file (``--room-predictions``; checked against the file: one subject per fold).

Run::

    .venv/bin/python benchmarks/bench_teaser.py                           # everything
    .venv/bin/python benchmarks/bench_teaser.py --parts uea               # the four sets only
    .venv/bin/python benchmarks/bench_teaser.py --parts room --room-predictions RUN/predictions.npz
    .venv/bin/python benchmarks/bench_teaser.py --quick --out /tmp/t      # smoke test (< 30 s)

Writes ``teaser.json`` and ``teaser.md`` into ``--out`` (default
``benchmarks/results``); a part not run this time keeps its previous result
in the JSON (each stamped with its command, date and commit).
"""

from __future__ import annotations

import os

# one thread everywhere (the machine is shared), set before numpy, numba and torch load
for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "NUMBA_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import argparse  # noqa: E402
import datetime as _dt  # noqa: E402
import json  # noqa: E402
import platform  # noqa: E402
import subprocess  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
import warnings  # noqa: E402
from pathlib import Path  # noqa: E402
from typing import Any  # noqa: E402

import numpy as np  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
HERE = Path(__file__).resolve().parent
for _p in (str(ROOT), str(HERE), str(HERE / "robustness")):
    if _p not in sys.path:
        sys.path.insert(0, _p)

from _machine import cpu_name  # noqa: E402

#: τ of the tables (all ten are computed and kept in the JSON)
SHOWN_TAUS = (0.1, 0.2, 0.3, 0.5, 1.0)
TAUS = tuple(round(0.1 * k, 1) for k in range(1, 11))
UEA_SETS = ("BasicMotions", "GunPoint", "ArrowHead", "ItalyPowerDemand")
#: published TEASER on BasicMotions (issue 12): accuracy, earliness, HM
PUBLISHED = {"BasicMotions": {"accuracy": 1.0, "earliness": 0.35, "hm": 0.79}}
OURS = ("fusion", "boosting")
#: pseudo-subjects of a train split (the learned fusion holds some out to calibrate)
TRAIN_GROUPS = 8


# ---------------------------------------------------------------------------------------
# metrics
# ---------------------------------------------------------------------------------------

def n_points(length: int | np.ndarray, tau: float) -> Any:
    """⌈τL⌉, at least 1 (the project's prefix rule, ``predictors.evaluation.prefix_index`` + 1)."""
    return np.maximum(1, np.ceil(np.asarray(length) * tau - 1e-9)).astype(np.int64)


def macro_f1(y: np.ndarray, pred: np.ndarray, k: int) -> float:
    """Macro-F1 over classes 0..k-1; -1 (no decision) is a false negative, nobody's false positive."""
    f = []
    for c in range(k):
        tp = int(np.sum((pred == c) & (y == c)))
        fp = int(np.sum((pred == c) & (y != c)))
        fn = int(np.sum((pred != c) & (y == c)))
        den = 2 * tp + fp + fn
        f.append(2 * tp / den if den else 0.0)
    return float(np.mean(f))


def f1_positive(y: np.ndarray, pred: np.ndarray, positive: int = 1) -> float | None:
    tp = int(np.sum((pred == positive) & (y == positive)))
    fp = int(np.sum((pred == positive) & (y != positive)))
    fn = int(np.sum((pred != positive) & (y == positive)))
    den = 2 * tp + fp + fn
    return 2 * tp / den if den else None


def harmonic(acc: float, earliness: float) -> float:
    a, e = float(acc), 1.0 - float(earliness)
    return 2 * a * e / (a + e) if a + e > 0 else 0.0


def per_tau(y: np.ndarray, pred: np.ndarray, k: int, length: int) -> dict[str, list]:
    """accuracy, macro-F1, decided fraction and the fixed-τ HM at each of :data:`TAUS`."""
    acc = [float(np.mean(pred[:, j] == y)) for j in range(len(TAUS))]
    e = [float(n_points(length, t)) / length for t in TAUS]
    return {"accuracy": acc, "macro_f1": [macro_f1(y, pred[:, j], k) for j in range(len(TAUS))],
            "decided": [float(np.mean(pred[:, j] >= 0)) for j in range(len(TAUS))],
            "earliness_at_tau": e, "hm_at_tau": [harmonic(a, x) for a, x in zip(acc, e)]}


def stopping_rule(y: np.ndarray, pred: np.ndarray, length: int) -> dict[str, float]:
    """The project's stopping rule (consistency 2 on the ten τ), earliness as ⌈τL⌉/L."""
    from predictors.evaluation import early_decision

    d = early_decision(y, pred, TAUS, consistency=2)
    e = float(np.mean(n_points(length, np.asarray(d["tau"])) / length))
    acc = float(d["accuracy"])
    return {"accuracy": acc, "earliness": e, "hm": harmonic(acc, e), "consistency": 2}


# ---------------------------------------------------------------------------------------
# TEASER
# ---------------------------------------------------------------------------------------

def teaser_checkpoints(clf: Any) -> list[int]:
    # aeon keeps them in a private attribute; default: round(L / i), i = 1..20, >= 8
    return [int(c) for c in clf._classification_points]


def teaser_outputs(clf: Any, X: np.ndarray, lengths: np.ndarray) -> dict[str, np.ndarray]:
    """TEASER's forced and own labels at every τ, as class indices (-1: no decision).

    ``X`` (n, C, L_fit) with every row valid up to its ``lengths`` (padded after).
    Forced: the classifier of the largest checkpoint <= ⌈τL_i⌉. Own: the label
    committed by ⌈τL_i⌉ (``state_info`` of a predict over all checkpoints: the
    decision's checkpoint index, the count of consecutive safe decisions, the
    class index; a case short of the required count was decided only by the
    forced decision at the last checkpoint, which needs the full fitted length).
    """
    cps = np.asarray(teaser_checkpoints(clf))
    n = X.shape[0]
    probas = [clf.estimators_[k].predict_proba(X[:, :, :cp]) for k, cp in enumerate(cps)]
    forced = np.full((n, len(TAUS)), -1, dtype=np.int64)
    own = np.full((n, len(TAUS)), -1, dtype=np.int64)
    clf.predict(X)
    info = np.asarray(clf.state_info)
    safe = info[:, 1] >= clf._consecutive_predictions
    at = cps[info[:, 0]]  # points seen at the decision
    label = info[:, 2]
    for j, tau in enumerate(TAUS):
        npts = n_points(lengths, tau)
        k = np.searchsorted(cps, npts, side="right") - 1  # largest checkpoint <= npts
        for i in np.flatnonzero(k >= 0):
            forced[i, j] = int(np.argmax(probas[k[i]][i]))
        decided = (safe & (at <= npts)) | (~safe & (npts >= cps[-1]))
        own[decided, j] = label[decided]
    return {"forced": forced, "own": own, "decision_points": at, "safe": safe}


def make_teaser(seed: int, estimator: Any = None) -> Any:
    from aeon.classification.early_classification import TEASER

    return TEASER(estimator=estimator, random_state=seed, n_jobs=1)


# ---------------------------------------------------------------------------------------
# the UEA sets
# ---------------------------------------------------------------------------------------

def wheel_data_dir() -> Path:
    import aeon.datasets

    return Path(aeon.datasets.__file__).resolve().parent / "data"


def load_split(name: str, split: str) -> tuple[np.ndarray, np.ndarray]:
    """One published split from the wheel's own files (never a download)."""
    from aeon.datasets import load_classification

    d = wheel_data_dir()
    f = d / name / f"{name}_{split.upper()}.ts"
    if not f.exists():
        raise FileNotFoundError(f"{f} is not in the installed aeon wheel; this benchmark loads "
                                f"only shipped data")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        X, y = load_classification(name, split=split, extract_path=str(d))
    return np.asarray(X, dtype=np.float64), np.asarray(y).astype(str)


def to_segments(name: str, X: np.ndarray, yi: np.ndarray, subject: np.ndarray) -> Any:
    import make_sets

    C = X.shape[1]
    if name == "BasicMotions":  # make_sets.convert_basic_motions' channels and sensors
        channels = ["acc.x", "acc.y", "acc.z", "gyro.x", "gyro.y", "gyro.z"]
        sensors, rate = ["acc"] * 3 + ["gyro"] * 3, 10.0
    elif name == "GunPoint":
        channels, sensors, rate = ["video.hand_x"], ["video"], 30.0
    else:  # no rate in the file: one frame per sample (only scales times)
        channels = [f"series.c{i}" for i in range(C)]
        sensors, rate = ["series"] * C, 1.0
    return make_sets._from_series(X, yi, subject, np.array([""] * len(yi)), channels, sensors,
                                  rate)


def ours_configs(preset: str) -> list[Any]:
    from earlyturn.configs import budget, get_config

    return [budget(get_config(n), preset) for n in OURS]


def run_uea(name: str, seed: int, preset: str, quick: bool) -> dict[str, Any]:
    from earlyturn.models import make_model

    Xtr, ytr = load_split(name, "train")
    Xte, yte = load_split(name, "test")
    if quick:  # smoke test: 20 training cases per class, 60 test cases
        keep = np.sort(np.concatenate([np.flatnonzero(ytr == c)[:20] for c in np.unique(ytr)]))
        Xtr, ytr, Xte, yte = Xtr[keep], ytr[keep], Xte[:60], yte[:60]
    classes = sorted(np.unique(ytr))
    k, L = len(classes), Xtr.shape[2]
    ytr_i = np.array([classes.index(v) for v in ytr])
    yte_i = np.array([classes.index(v) for v in yte])
    out: dict[str, Any] = {"name": name, "n_train": int(len(ytr)), "n_test": int(len(yte)),
                           "channels": int(Xtr.shape[1]), "length": int(L), "classes": classes,
                           "test_class_counts": {c: int((yte == c).sum()) for c in classes}}
    say(f"{name}: train {Xtr.shape}, test {Xte.shape}, {k} classes")

    c0, w0 = time.process_time(), time.perf_counter()
    clf = make_teaser(seed).fit(Xtr, ytr)
    fit_cpu = time.process_time() - c0
    hm, acc, earl = clf.score(Xte, yte)
    outs = teaser_outputs(clf, Xte, np.full(len(yte), L))
    assert list(clf.classes_) == classes
    out["teaser"] = {
        "own": {"accuracy": float(acc), "earliness": float(earl), "hm": float(hm)},
        "checkpoints": teaser_checkpoints(clf),
        "consecutive_predictions": int(clf._consecutive_predictions),
        "base_classifier": type(clf._estimator).__name__,
        "forced": per_tau(yte_i, outs["forced"], k, L),
        "own_by_tau": per_tau(yte_i, outs["own"], k, L),
        "fit_cpu_seconds": round(fit_cpu, 1), "cpu_seconds": round(time.process_time() - c0, 1),
        "wall_seconds": round(time.perf_counter() - w0, 1)}
    say(f"  TEASER: HM {hm:.3f} acc {acc:.3f} earliness {earl:.3f} "
        f"({out['teaser']['cpu_seconds']} s CPU)")

    tr = to_segments(name, Xtr, ytr_i, _pseudo(ytr_i, seed))
    te = to_segments(name, Xte, yte_i, np.array(["test"] * len(yte_i)))
    out["ours"] = {}
    for cfg in ours_configs(preset):
        c0, w0 = time.process_time(), time.perf_counter()
        model = make_model(cfg).fit(tr)
        pred = np.asarray(model.predict(te, TAUS), dtype=np.int64)
        r = per_tau(yte_i, pred, k, L)
        r["stopping_rule"] = stopping_rule(yte_i, pred, L)
        r["cpu_seconds"] = round(time.process_time() - c0, 1)
        r["wall_seconds"] = round(time.perf_counter() - w0, 1)
        out["ours"][cfg.name] = r
        say(f"  {cfg.name}: acc@τ {' '.join(f'{a:.2f}' for a in r['accuracy'])}; stopping rule "
            f"HM {r['stopping_rule']['hm']:.3f} ({r['cpu_seconds']} s CPU)")
    return out


def _pseudo(y: np.ndarray, seed: int) -> np.ndarray:
    import make_sets

    groups = min(TRAIN_GROUPS, int(np.bincount(y).min()) if len(y) else 1)
    return make_sets.pseudo_subjects(y, max(2, groups), seed)


# ---------------------------------------------------------------------------------------
# the simulated operating room, leave one subject out
# ---------------------------------------------------------------------------------------

def pad_last(seg: Any) -> np.ndarray:
    """(N, C, L_max) float64: each segment padded after its end with its last frame."""
    X = np.array(seg.X, dtype=np.float64)
    for i, n in enumerate(np.asarray(seg.lengths)):
        X[i, n:] = X[i, n - 1]
    if np.isnan(X).any():  # a NaN inside a segment (sensor dropout): carry the last value
        for i in range(X.shape[0]):
            for c in np.flatnonzero(np.isnan(X[i]).any(axis=0)):
                col = X[i, :, c]
                ok = np.flatnonzero(~np.isnan(col))
                if ok.size == 0:
                    col[:] = 0.0
                    continue
                idx = np.maximum.accumulate(np.where(np.isnan(col), 0, np.arange(col.size)))
                col[:] = col[idx]
                col[: ok[0]] = col[ok[0]]  # leading NaN: the first value seen (within the frame)
    return np.transpose(X, (0, 2, 1))


def read_predictions(path: Path, seg: Any) -> dict[str, np.ndarray]:
    z = np.load(path)
    fold = z["fold"]
    if fold.shape != (seg.n_segments,):
        raise ValueError(f"{path}: {fold.shape[0]} segments, the segments file has "
                         f"{seg.n_segments}")
    for f in np.unique(fold):
        subj = np.unique(np.asarray(seg.subject)[fold == f])
        if f < 0 or subj.size != 1:
            raise ValueError(f"{path}: fold {f} holds subjects {subj.tolist()}: not this "
                             f"segments file's leave-one-subject-out run")
    if not np.allclose(z["taus"], TAUS):
        raise ValueError(f"{path}: taus {z['taus'].tolist()}, expected {list(TAUS)}")
    return {name: z[f"{name}/none"] for name in OURS if f"{name}/none" in z.files}


def quick_room() -> Any:
    from predictors.lstm import toy_segments
    from predictors.segments import Segments

    X, y, lengths, groups = toy_segments(30, 16, 2, seed=0)
    return Segments(X=X.astype(np.float32), lengths=lengths, y=y,
                    subject=np.array([f"s{g}" for g in groups % 3]), trial=np.ones(len(y), int),
                    instrument=np.array([""] * len(y)), channels=["a.x", "b.x"],
                    sensors=["a", "b"], frame_rate=20.0)


def run_room(seg: Any, source: str, predictions: Path | None, n_subjects: int, trees: int,
             seed: int) -> dict[str, Any]:
    from aeon.classification.feature_based import SummaryClassifier
    from sklearn.ensemble import RandomForestClassifier

    subjects = np.unique(np.asarray(seg.subject))
    tested = subjects[:n_subjects] if n_subjects else subjects
    X = pad_last(seg)
    y, lengths = np.asarray(seg.y), np.asarray(seg.lengths)
    forced = np.full((seg.n_segments, len(TAUS)), -1, dtype=np.int64)
    own = forced.copy()
    test_mask = np.isin(np.asarray(seg.subject), tested)
    preds = read_predictions(predictions, seg) if predictions is not None else {}
    folds = []
    c_all, w_all = time.process_time(), time.perf_counter()
    for f, s in enumerate(tested):
        te = np.flatnonzero(np.asarray(seg.subject) == s)
        tr = np.flatnonzero(np.asarray(seg.subject) != s)
        c0 = time.process_time()
        est = SummaryClassifier(estimator=RandomForestClassifier(n_estimators=trees), n_jobs=1)
        clf = make_teaser(seed + f, est).fit(X[tr], y[tr])
        o = teaser_outputs(clf, X[te], lengths[te])
        forced[te], own[te] = o["forced"], o["own"]
        folds.append({"subject": str(s), "n_test": int(te.size),
                      "checkpoints": teaser_checkpoints(clf),
                      "consecutive_predictions": int(clf._consecutive_predictions),
                      "cpu_seconds": round(time.process_time() - c0, 1)})
        say(f"  room fold {f + 1}/{len(tested)} ({s}): {folds[-1]['cpu_seconds']} s CPU")
    yt = y[test_mask]
    out: dict[str, Any] = {
        "segments": source, "n_segments": int(seg.n_segments),
        "n_subjects": int(subjects.size), "channels": int(seg.n_channels),
        "length_min": int(lengths.min()), "length_median": float(np.median(lengths)),
        "length_max": int(lengths.max()), "tested_subjects": [str(s) for s in tested],
        "n_tested": int(test_mask.sum()), "positive_fraction_tested": float(np.mean(yt == 1)),
        "teaser_base": f"SummaryClassifier(RandomForestClassifier(n_estimators={trees}))",
        "folds": folds, "cpu_seconds": round(time.process_time() - c_all, 1),
        "wall_seconds": round(time.perf_counter() - w_all, 1),
        "pooled_f1": {
            "teaser_forced": [f1_positive(yt, forced[test_mask][:, j]) for j in range(len(TAUS))],
            "teaser_own_by_tau": [f1_positive(yt, own[test_mask][:, j])
                                  for j in range(len(TAUS))]},
        "decided_teaser_own": [float(np.mean(own[test_mask][:, j] >= 0))
                               for j in range(len(TAUS))],
        "predictions": None}
    if predictions is not None:
        out["predictions"] = str(predictions)
        for name, p in preds.items():
            out["pooled_f1"][name] = [f1_positive(yt, p[test_mask][:, j])
                                      for j in range(len(TAUS))]
            # the same run on every subject, for the reader to check against docs/results.md
            out["pooled_f1"][f"{name}_all_subjects"] = [f1_positive(y, p[:, j])
                                                        for j in range(len(TAUS))]
    return out


# ---------------------------------------------------------------------------------------
# output
# ---------------------------------------------------------------------------------------

def say(msg: str) -> None:
    print(msg, file=sys.stderr, flush=True)


def _commit() -> str:
    try:
        return subprocess.run(["git", "describe", "--always", "--dirty"], cwd=ROOT,
                              capture_output=True, text=True, timeout=10).stdout.strip()
    except Exception:  # noqa: BLE001 - no git
        return "unknown"


def machine() -> dict[str, str]:
    from importlib.metadata import version

    out = {"cpu": cpu_name(), "logical_cpus": str(os.cpu_count()),
           "load_average_at_start": f"{os.getloadavg()[0]:.1f}", "python": platform.python_version(),
           "numpy": np.__version__}
    for dist in ("aeon", "scikit-learn", "torch", "numba"):
        try:
            out[dist] = version(dist)
        except Exception:  # noqa: BLE001
            out[dist] = "not installed"
    return out


def _fmt(v: Any, nd: int = 3) -> str:
    return "—" if v is None else f"{v:.{nd}f}"


def render(doc: dict[str, Any]) -> str:
    cols = [TAUS.index(t) for t in SHOWN_TAUS]
    head = " | ".join(f"τ={t:g}" for t in SHOWN_TAUS)
    L = ["# TEASER (aeon) beside our best configurations", "",
         "Written by `benchmarks/bench_teaser.py` (issue 12, item 5); how every number is made is "
         "in the script's docstring and in `benchmarks/README.md`. **Real** data: the UEA/UCR "
         "sets shipped in the aeon wheel, published train/test splits. **Simulated** data: the "
         "default simulated operating room. Nothing here was tuned to a file.", ""]
    uea = doc.get("uea")
    if uea:
        L += [f"Command: `{uea['command']}`; {uea['date']}, commit {uea['commit']}; machine: "
              f"{_machine_line(uea['machine'])}.", "",
              "## Accuracy, earliness and their harmonic mean (test split)", "",
              "TEASER's own (aeon's `score`: earliness = points seen at the decision / L). "
              "Ours: the project's stopping rule (commit at the first τ of 0.1 … 1.0 where the "
              "last two predictions agree; earliness ⌈τL⌉/L at the commitment), and, beside it, "
              "the fixed-τ reading at the τ with the best HM (**chosen on the test split: "
              "optimistic**, shown only to bound what a fixed τ can give).", "",
              "| set | TEASER acc | TEASER earliness | **TEASER HM** | `fusion` acc / earl. / "
              "**HM** (stopping rule) | `boosting` acc / earl. / **HM** (stopping rule) | best "
              "fixed-τ HM: `fusion`, `boosting` (τ) |",
              "|---|---:|---:|---:|---|---|---|"]
        for r in uea["sets"].values():
            t = r["teaser"]["own"]
            cells = []
            for n in OURS:
                s = r["ours"][n]["stopping_rule"]
                cells.append(f"{s['accuracy']:.3f} / {s['earliness']:.3f} / **{s['hm']:.3f}**")
            best = []
            for n in OURS:
                h = r["ours"][n]["hm_at_tau"]
                j = int(np.argmax(h))
                best.append(f"{h[j]:.3f} ({TAUS[j]:g})")
            L.append(f"| {r['name']} | {t['accuracy']:.3f} | {t['earliness']:.3f} | "
                     f"**{t['hm']:.3f}** | {cells[0]} | {cells[1]} | {', '.join(best)} |")
        pub = PUBLISHED["BasicMotions"]
        bm = uea["sets"].get("BasicMotions")
        if bm:
            t = bm["teaser"]["own"]
            L += ["", f"Published TEASER on BasicMotions: HM {pub['hm']}, accuracy "
                  f"{pub['accuracy']}, earliness {pub['earliness']}; this run: HM {t['hm']:.3f}, "
                  f"accuracy {t['accuracy']:.3f}, earliness {t['earliness']:.3f} "
                  f"(consecutive decisions tuned to {bm['teaser']['consecutive_predictions']}, "
                  f"checkpoints {bm['teaser']['checkpoints']})."]
        L += ["", "## Macro-F1 and accuracy at τ (test split)", "",
              "From the first ⌈τL⌉ points. TEASER forced: the classifier of the largest "
              "checkpoint ≤ ⌈τL⌉ (none: no decision, wrong). TEASER own: the label it has "
              "committed to by ⌈τL⌉ (not yet: wrong). Each cell is macro-F1 / accuracy.", ""]
        for r in uea["sets"].values():
            L += [f"### {r['name']} (real; train {r['n_train']}, test {r['n_test']}, "
                  f"C = {r['channels']}, L = {r['length']}, {len(r['classes'])} classes)", "",
                  f"| method | {head} |", "|---|" + "---:|" * len(cols)]
            rows = [("TEASER forced", r["teaser"]["forced"]),
                    ("TEASER own decision", r["teaser"]["own_by_tau"])]
            rows += [(f"`{n}`", r["ours"][n]) for n in OURS]
            for label, m in rows:
                L.append(f"| {label} | " + " | ".join(
                    f"{m['macro_f1'][j]:.3f} / {m['accuracy'][j]:.3f}" for j in cols) + " |")
            L += ["", "CPU seconds (fit + predict): TEASER "
                  f"{r['teaser']['cpu_seconds']}, " + ", ".join(
                      f"`{n}` {r['ours'][n]['cpu_seconds']}" for n in OURS) + ".", ""]
    room = doc.get("room")
    if room:
        L += ["## The simulated operating room, leave one subject out (simulated data)", "",
              f"Command: `{room['command']}`; {room['date']}, commit {room['commit']}; machine: "
              f"{_machine_line(room['machine'])}.", "",
              f"{room['segments']}: {room['n_segments']} segments, {room['n_subjects']} subjects, "
              f"C = {room['channels']}, lengths {room['length_min']}–{room['length_max']} "
              f"(median {room['length_median']:g}). Tested: subjects "
              f"{', '.join(room['tested_subjects'])} ({room['n_tested']} segments, "
              f"{room['positive_fraction_tested']:.0%} requesting), each by a TEASER fitted on "
              f"the other {room['n_subjects'] - 1}; TEASER's base classifier "
              f"`{room['teaser_base']}`; segments padded with their last value to "
              f"{room['length_max']}, and read at τ from the first ⌈τL_i⌉ frames of their own. "
              f"Pooled F1 of class 1 (requesting) over those test segments:", "",
              f"| method | {head} |", "|---|" + "---:|" * len(cols)]
        names = [("TEASER forced", "teaser_forced"), ("TEASER own decision", "teaser_own_by_tau")]
        names += [(f"`{n}` (same segments)", n) for n in OURS]
        names += [(f"`{n}` (all 12 subjects)", f"{n}_all_subjects") for n in OURS]
        for label, key in names:
            if key in room["pooled_f1"]:
                L.append(f"| {label} | " + " | ".join(_fmt(room["pooled_f1"][key][j])
                                                     for j in cols) + " |")
        src = room.get("predictions")
        L += ["", (f"`fusion` and `boosting`: their leave-one-subject-out predictions from "
                   f"`{src}` (an `earlyturn run` on this segments file)." if src else
                   "No `predictions.npz` was given: TEASER only (compare docs/results.md)."),
              f"TEASER's own rule had decided {_fmt(room['decided_teaser_own'][0], 2)} of the "
              f"segments by τ = 0.1 and {_fmt(room['decided_teaser_own'][-1], 2)} by τ = 1. "
              f"TEASER took {room['cpu_seconds']} s of CPU for {len(room['folds'])} folds.", ""]
    return "\n".join(L) + "\n"


def _machine_line(m: dict[str, str]) -> str:
    return (f"{m['cpu']}, {m['logical_cpus']} logical CPUs, load {m['load_average_at_start']} at "
            f"start, Python {m['python']}, aeon {m['aeon']}, scikit-learn {m['scikit-learn']}, "
            f"torch {m['torch']}")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--parts", default="uea,room", help="uea, room or both (default)")
    ap.add_argument("--sets", default=",".join(UEA_SETS), help="comma-separated UEA/UCR sets")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--preset", default="run", help="training budget of our configurations")
    ap.add_argument("--room-segments", type=Path, default=None,
                    help="segments file (default: the default simulated room of earlyturn run)")
    ap.add_argument("--room-predictions", type=Path, default=None,
                    help="predictions.npz of an earlyturn run on that segments file")
    ap.add_argument("--room-subjects", type=int, default=3,
                    help="test the first N subjects (sorted); 0 = all")
    ap.add_argument("--room-trees", type=int, default=20)
    ap.add_argument("--quick", action="store_true",
                    help="smoke test: ItalyPowerDemand (40 train, 60 test cases), preset 'test', "
                         "a toy room (1 fold, 5 trees)")
    ap.add_argument("--out", type=Path, default=ROOT / "benchmarks" / "results")
    a = ap.parse_args(argv)
    parts = {p.strip() for p in a.parts.split(",") if p.strip()}
    if not parts <= {"uea", "room"}:
        ap.error(f"--parts: uea and/or room; got {a.parts!r}")
    sets = [s.strip() for s in a.sets.split(",") if s.strip()]
    preset = a.preset
    if a.quick:
        sets, preset = ["ItalyPowerDemand"], "test"
        a.room_subjects, a.room_trees = 1, 5
    cmd = "python benchmarks/bench_teaser.py " + " ".join(argv if argv is not None else sys.argv[1:])
    doc: dict[str, Any] = {}
    stamp = lambda: {"command": cmd.strip(), "machine": machine(), "commit": _commit(),  # noqa: E731
                     "date": _dt.datetime.now(_dt.timezone.utc).strftime("%Y-%m-%d %H:%M UTC")}
    if "uea" in parts:
        st = stamp()
        prev = _read(a.out).get("uea", {}).get("sets", {}) if not a.quick else {}
        res: dict[str, Any] = {}
        for s in sets:  # written after every set: a long run keeps what it has done
            res[s] = {**run_uea(s, a.seed, preset, a.quick), "date": stamp()["date"]}
            merged = {**{k: v for k, v in prev.items() if k not in res}, **res}
            doc["uea"] = {**st, "preset": preset, "seed": a.seed, "taus": list(TAUS),
                          "sets": {k: merged[k] for k in UEA_SETS if k in merged}
                          | {k: v for k, v in merged.items() if k not in UEA_SETS}}
            doc = _write(a.out, doc, "uea")
    if "room" in parts:
        st = stamp()
        if a.quick:
            seg, source = quick_room(), "toy segments (quick)"
        else:
            from predictors.segments import Segments

            path = a.room_segments
            if path is None:
                from earlyturn.data.cache import default_segments

                path = Path(default_segments(n_jobs=1))
            seg, source = Segments.load(path), str(path)
        res = run_room(seg, source, a.room_predictions, a.room_subjects, a.room_trees, a.seed)
        doc["room"] = {**st, "seed": a.seed, "taus": list(TAUS), **res}
        doc = _write(a.out, doc, "room")
    print(render(doc))
    return 0


def _read(out: Path) -> dict[str, Any]:
    path = out / "teaser.json"
    return json.loads(path.read_text()) if path.exists() else {}


def _write(out: Path, doc: dict[str, Any], part: str) -> dict[str, Any]:
    """Write ``doc[part]`` into the JSON as it is now (another run may have written the other part)."""
    from evidence.files import atomic_write_text

    doc = {**_read(out), part: doc[part]}
    atomic_write_text(out / "teaser.json", json.dumps(doc, indent=1) + "\n", parents=True)
    atomic_write_text(out / "teaser.md", render(doc), parents=True)
    return doc


if __name__ == "__main__":
    raise SystemExit(main())
