"""Why does one LSTM lose to a logistic regression on prefix statistics at small τ? (issue 11, item 1)

On the default simulated dataset the all-channel ``lstm`` configuration
(``te_10`` features, EWMA smoothing, causal filter bank, one LSTM trained on
every frame) reaches a pooled F1 of about 0.35 / 0.68 / 0.83 at τ = 0.1 / 0.2 /
0.3, where a logistic regression on the per-channel prefix mean, std, min, max
and last − first reaches 0.72 / 0.88 / 0.93. This script tests the candidate
causes one at a time against the ``lstm`` configuration (budget preset
``run``), on a fixed subset of leave-one-subject-out folds:

==================  ============================================================
``baseline``        ``earlyturn.experiments.LSTMModel(budget(get_config("lstm"), "run"))``
``first_frame``     the raw channels minus the segment's first frame (causal),
                    then the baseline pipeline and LSTM
``subject_mean``    the raw channels minus the subject's own per-channel mean
                    over all its frames (NOT causal: it reads the whole test
                    subject, no labels; an upper bound for per-subject
                    normalisation)
``no_ewma``         ``FeaturePipeline(smoothing="none")``: no EWMA lag
``raw``             ``feature_set="raw"``: all 50 smoothed, normalised channels,
                    no filter bank, no χ² selection
``raw_no_ewma``     ``raw`` without the EWMA
``target_last``     ``LSTMSource(target="last")`` (the paper's training target)
``balanced``        class 1 segments duplicated (seeded) to as many as class 0:
                    balanced batches in expectation
``long_budget``     ``max_epochs=200, patience=20`` (the ``paper`` preset)
``prefix_stats``    the LSTM fed the causal prefix statistics
                    (:func:`predictors.prefix_stats.prefix_statistics`) of the
                    raw channels, standardised on the training frames, instead
                    of ``te_10``
``combined``        the helpful causal changes together: ``raw`` channels without
                    EWMA and their first-frame offsets, class 1 oversampled
``prefix_balanced`` ``prefix_stats`` with class 1 oversampled
``logistic_ref``    the reference: ``PrefixStatsSource("logistic", frame,
                    model="logistic")`` (C = 0.5, ``log t``, standardised)
==================  ============================================================

Every variant changes one thing and keeps the rest of the baseline (seed 0,
32 units, Adam 1e-3, batch 128, ``max_epochs=30, patience=4`` (the ``run`` preset
when the results were made; 25 epochs since session 6), 2 of the 11
training subjects for early stopping). The predictions of the fixed folds are
pooled and F1 of class 1 (requesting) is computed at τ = 0.1 … 1.0
(:func:`predictors.evaluation.f1_at_taus`).

Run (one process, low priority; each variant is stored as it finishes, and
``--resume`` keeps the variants already in the JSON)::

    OMP_NUM_THREADS=1 nice -n 19 .venv/bin/python benchmarks/diagnose_lstm.py \\
        --folds 4 [--variants baseline,raw,...] [--resume]

It writes ``benchmarks/results/diagnose_lstm.md`` and ``.json``.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(Path(__file__).resolve().parent))

from _machine import cpu_name  # noqa: E402

DEFAULT_SEGMENTS = Path("/root/.cache/earlyturn/sim-v1.0-7990f36d9b2531cf-s12x5-seed0.segments.npz")
RESULTS = ROOT / "benchmarks" / "results" / "diagnose_lstm"
TAUS = tuple(round(0.1 * k, 1) for k in range(1, 11))


# ---------------------------------------------------------------------------------------
# causal (and one non-causal) input transforms, applied to the raw NaN-padded frames
# ---------------------------------------------------------------------------------------

def minus_first_frame(X: np.ndarray, lengths: np.ndarray, subject: np.ndarray) -> np.ndarray:
    """Each segment minus its own first frame: known at t = 0, so causal."""
    return X - X[:, :1, :]


def minus_subject_mean(X: np.ndarray, lengths: np.ndarray, subject: np.ndarray) -> np.ndarray:
    """Each segment minus its subject's per-channel mean over all of the subject's frames.

    Not causal and transductive: the test subject's mean is computed from all
    of its segments (no labels). A diagnostic upper bound only.
    """
    out = X.copy()
    for s in np.unique(subject):
        rows = subject == s
        out[rows] -= np.nanmean(X[rows].reshape(-1, X.shape[2]), axis=0)
    return out


def with_first_frame_offsets(X: np.ndarray, lengths: np.ndarray, subject: np.ndarray
                             ) -> np.ndarray:
    """The raw channels and, appended, the same channels minus the segment's first frame (causal)."""
    return np.concatenate([X, X - X[:, :1, :]], axis=2)


# ---------------------------------------------------------------------------------------
# variants
# ---------------------------------------------------------------------------------------

@dataclass(frozen=True)
class Variant:
    name: str
    what: str
    #: ``"lstm_model"`` (the experiment's own LSTMModel), ``"pipeline"`` (FeaturePipeline
    #: + LSTMSource), ``"prefix_stats"`` (prefix statistics + LSTMSource), ``"logistic"``
    kind: str = "pipeline"
    transform: Callable[[np.ndarray, np.ndarray, np.ndarray], np.ndarray] | None = None
    pipeline: dict[str, Any] = field(default_factory=dict)
    lstm: dict[str, Any] = field(default_factory=dict)
    balance: bool = False
    causal: bool = True


VARIANTS = [
    Variant("baseline", "`lstm` configuration, preset `run` (LSTMModel itself)", kind="lstm_model"),
    Variant("first_frame", "raw channels minus the segment's first frame", transform=minus_first_frame),
    Variant("subject_mean", "raw channels minus the subject's mean (non-causal, reads the test "
            "subject)", transform=minus_subject_mean, causal=False),
    Variant("no_ewma", "no EWMA smoothing (`smoothing=\"none\"`)", pipeline={"smoothing": "none"}),
    Variant("raw", "`raw`: all 50 channels, EWMA + standardised, no filters, no χ²",
            pipeline={"feature_set": "raw"}),
    Variant("raw_no_ewma", "`raw` without EWMA", pipeline={"feature_set": "raw", "smoothing": "none"}),
    Variant("target_last", "`target=\"last\"` (paper's loss on the last step)",
            lstm={"target": "last"}),
    Variant("balanced", "class 1 oversampled to class 0's count", balance=True),
    Variant("long_budget", "`max_epochs=200, patience=20`", lstm={"max_epochs": 200, "patience": 20}),
    Variant("prefix_stats", "LSTM on the 250 causal prefix statistics (standardised)",
            kind="prefix_stats"),
    Variant("combined", "`raw` without EWMA, on the channels and their first-frame offsets "
            "(100 inputs), class 1 oversampled", transform=with_first_frame_offsets,
            pipeline={"feature_set": "raw", "smoothing": "none"}, balance=True),
    Variant("prefix_balanced", "`prefix_stats` with class 1 oversampled", kind="prefix_stats",
            balance=True),
    Variant("logistic_ref", "reference: logistic regression on prefix statistics (C = 0.5)",
            kind="logistic"),
]
BY_NAME = {v.name: v for v in VARIANTS}


def _config():
    from earlyturn.configs import budget, get_config

    return budget(get_config("lstm"), "run")


def _lstm_source(frame: Any, overrides: dict[str, Any]) -> Any:
    """The LSTMSource the ``lstm`` configuration builds (experiments._lstm_source), with overrides."""
    from predictors.lstm import LSTMSource

    cfg = _config()
    s = cfg.lstm
    kw = dict(hidden_size=s.hidden_size, lr=s.lr, batch_size=s.batch_size,
              max_epochs=s.max_epochs, patience=s.patience, val_fraction=s.val_fraction,
              seed=cfg.seed, threads=s.threads)
    kw.update(overrides)
    return LSTMSource("lstm", frame, **kw)


def _pipeline(overrides: dict[str, Any]) -> Any:
    """The FeaturePipeline the ``lstm`` configuration builds (experiments._pipeline), with overrides."""
    from predictors.features import FeaturePipeline

    cfg = _config()
    kw = dict(feature_set=cfg.feature_set, normalization=cfg.normalization, channels=None)
    kw.update(overrides)
    return FeaturePipeline(**kw)


def _oversample(y: np.ndarray, seed: int) -> np.ndarray:
    """Indices with every minority-class segment kept and duplicates drawn up to the majority count."""
    rng = np.random.default_rng(seed)
    counts = np.bincount(y)
    idx = [np.arange(y.size)]
    for k in range(counts.size):
        extra = counts.max() - counts[k]
        if extra > 0:
            idx.append(rng.choice(np.flatnonzero(y == k), extra, replace=True))
    return np.sort(np.concatenate(idx))


def _standardised_prefix_stats(X: np.ndarray, lengths: np.ndarray,
                               mean: np.ndarray | None = None, scale: np.ndarray | None = None
                               ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    from predictors.prefix_stats import prefix_statistics

    F = prefix_statistics(X, lengths)                       # (N, L, 5C), causal
    valid = np.arange(X.shape[1])[None, :] < lengths[:, None]
    if mean is None:
        flat = F[valid]
        mean = flat.mean(axis=0)
        scale = flat.std(axis=0)
        scale[scale < 1e-12] = 1.0
    F = (F - mean) / scale
    F[~valid] = np.nan
    return F, mean, scale


def fit_predict(v: Variant, train: Any, test: Any) -> tuple[np.ndarray, dict[str, Any]]:
    """Fit variant ``v`` on ``train``; class-1 probability per frame of ``test`` ``(N, L_max)``."""
    from earlyturn.experiments import LSTMModel, frame_for

    frame = frame_for([0, 1])
    info: dict[str, Any] = {}
    y_tr = np.asarray(train.y)
    len_tr, len_te = np.asarray(train.lengths), np.asarray(test.lengths)
    if v.kind == "lstm_model":
        model = LSTMModel(_config()).fit(train)
        p = model.proba_frames(test)[..., 1]
        info.update(model.info_)
        return p, info
    if v.kind == "logistic":
        from predictors.prefix_stats import PrefixStatsSource

        src = PrefixStatsSource("logistic", frame, model="logistic")
        src.fit(np.asarray(train.X, dtype=np.float64), y_tr, lengths=len_tr,
                groups=np.asarray(train.subject))
        return np.asarray(src.predict_proba(np.asarray(test.X, dtype=np.float64), len_te))[..., 1], info
    X_tr, X_te = np.asarray(train.X), np.asarray(test.X)     # as LSTMModel passes them
    if v.transform is not None:
        X_tr = v.transform(X_tr.astype(np.float64), len_tr, np.asarray(train.subject))
        X_te = v.transform(X_te.astype(np.float64), len_te, np.asarray(test.subject))
    if v.kind == "pipeline":
        pipe = _pipeline(v.pipeline)
        names = list(train.channels)
        if X_tr.shape[2] == 2 * len(names):                 # with_first_frame_offsets
            names += [f"{c}-first" for c in names]
        F_tr = np.asarray(pipe.fit_transform(X_tr, len_tr, y_tr, names))
        F_te = np.asarray(pipe.transform(X_te, len_te))
        info["features"] = list(getattr(pipe, "selected", []) or [])[:50]
    elif v.kind == "prefix_stats":
        F_tr, mean, scale = _standardised_prefix_stats(X_tr, len_tr)
        F_te, _, _ = _standardised_prefix_stats(X_te, len_te, mean, scale)
    else:  # pragma: no cover
        raise ValueError(v.kind)
    groups = np.asarray(train.subject)
    rows = _oversample(y_tr, 0) if v.balance else np.arange(y_tr.size)
    src = _lstm_source(frame, v.lstm)
    src.fit(F_tr[rows], y_tr[rows], lengths=len_tr[rows], groups=groups[rows])
    h = src.history_
    info["epochs"] = {"epochs": int(h["epochs"]), "best_epoch": int(h["best_epoch"]),
                      "stopped_early": bool(h["stopped_early"])}
    return np.asarray(src.predict_proba(F_te, len_te))[..., 1], info


# ---------------------------------------------------------------------------------------
# the run
# ---------------------------------------------------------------------------------------

def run_variant(v: Variant, seg: Any, test_subjects: list[str]) -> dict[str, Any]:
    from predictors.evaluation import f1_at_taus, prefix_index

    subject = np.asarray(seg.subject)
    ys, preds, probs, folds = [], [], [], []
    for s in test_subjects:
        test_idx = np.flatnonzero(subject == s)
        train_idx = np.flatnonzero(subject != s)
        train, test = seg.subset(train_idx), seg.subset(test_idx)
        t0 = time.perf_counter()
        p1, info = fit_predict(v, train, test)
        fit_s = time.perf_counter() - t0
        lengths = np.asarray(test.lengths)
        idx = prefix_index(lengths, TAUS)
        p_tau = p1[np.arange(len(lengths))[:, None], idx]
        pred = (np.nan_to_num(p_tau, nan=0.0) > 0.5).astype(int)   # arg-max of two classes
        y = np.asarray(test.y)
        ys.append(y)
        preds.append(pred)
        probs.append(p_tau)
        folds.append({"test_subject": str(s), "n_test": int(y.size), "seconds": round(fit_s, 2),
                      "f1": [None if np.isnan(f) else round(float(f), 4)
                             for f in f1_at_taus(y, pred)],
                      **info})
        print(f"  {v.name:14s} {s}: {fit_s:6.1f} s  F1@0.1..0.3 "
              f"{np.round(f1_at_taus(y, pred)[:3], 3).tolist()}  {info.get('epochs', '')}",
              flush=True)
    y_all, pred_all = np.concatenate(ys), np.concatenate(preds)
    f1 = f1_at_taus(y_all, pred_all)
    acc = (pred_all == y_all[:, None]).mean(axis=0)
    from sklearn.metrics import roc_auc_score

    p_all = np.concatenate(probs)
    auc = [roc_auc_score(y_all, np.nan_to_num(p_all[:, j], nan=0.5)) for j in range(len(TAUS))]
    return {"name": v.name, "what": v.what, "causal": v.causal,
            "pooled_f1": [round(float(f), 4) for f in f1],
            "pooled_accuracy": [round(float(a), 4) for a in acc],
            # threshold-free: does the score rank the classes, whatever its calibration?
            "pooled_auc": [round(float(a), 4) for a in auc],
            "predicted_positive_rate": [round(float(r), 4) for r in pred_all.mean(axis=0)],
            "seconds_total": round(sum(f["seconds"] for f in folds), 1),
            "seconds_per_fold": round(sum(f["seconds"] for f in folds) / len(folds), 1),
            "folds": folds}


def write_report(data: dict[str, Any], out: Path) -> None:
    out.parent.mkdir(parents=True, exist_ok=True)
    out.with_suffix(".json").write_text(json.dumps(data, indent=1) + "\n", encoding="utf-8")
    rows = [data["variants"][v.name] for v in VARIANTS if v.name in data["variants"]]
    base = data["variants"].get("baseline")
    lines = [
        "# Why the LSTM loses early: one cause at a time (issue 11, item 1)",
        "",
        f"Data: `{data['segments']}` ({data['n_segments']} segments, {data['n_subjects']} "
        f"subjects, {data['n_channels']} channels; simulated). Leave-one-subject-out on a FIXED "
        f"subset of folds: test subjects {', '.join(data['test_subjects'])} (the first "
        f"{len(data['test_subjects'])} in sorted order), {data['n_test']} test segments pooled. "
        "F1 of class 1 (requesting) at each τ over the pooled test predictions. Every LSTM: "
        "seed 0, budget preset `run` (30 epochs, patience 4) unless the variant says otherwise; "
        "one seed, so differences of a few hundredths are within seed and fold noise.",
        "",
        f"Machine: {data['machine']}, 1 thread, `nice -n 19`, shared with other jobs "
        f"(fit times are indicative). Created {data['created']}.",
        "",
        "| variant | what changes | " + " | ".join(f"τ={t:g}" for t in TAUS)
        + " | fit s/fold |",
        "|---|---|" + "---:|" * len(TAUS) + "---:|",
    ]
    for r in rows:
        f1 = " | ".join(f"{f:.2f}" for f in r["pooled_f1"])
        lines.append(f"| `{r['name']}` | {r['what']} | {f1} | {r['seconds_per_fold']:.1f} |")
    if base:
        lines += ["", "Difference to `baseline` (pooled F1):", "",
                  "| variant | " + " | ".join(f"τ={t:g}" for t in TAUS) + " |",
                  "|---|" + "---:|" * len(TAUS)]
        for r in rows:
            if r["name"] == "baseline":
                continue
            d = " | ".join(f"{a - b:+.2f}" for a, b in zip(r["pooled_f1"], base["pooled_f1"]))
            lines.append(f"| `{r['name']}` | {d} |")
    with_auc = [r for r in rows if "pooled_auc" in r]
    if with_auc:
        lines += ["", "ROC AUC of the class-1 probability at each τ, pooled (threshold-free: "
                  "does the score rank the classes, whatever its calibration?). Only the "
                  "variants listed have it in the JSON (it was added after the others had run, "
                  "and the compute limit allowed rerunning these):", "",
                  "| variant | " + " | ".join(f"τ={t:g}" for t in TAUS) + " |",
                  "|---|" + "---:|" * len(TAUS)]
        for r in with_auc:
            lines.append(f"| `{r['name']}` | " + " | ".join(f"{a:.2f}" for a in r["pooled_auc"])
                         + " |")
    lines += ["", "Predicted-positive rate at τ = 0.1 / 0.2 / 0.3 (true rate "
              f"{data['positive_rate']:.2f}) and early stopping (epochs run / best, per fold):", "",
              "| variant | positive rate | epochs |", "|---|---|---|"]
    for r in rows:
        pr = " / ".join(f"{x:.2f}" for x in r["predicted_positive_rate"][:3])
        ep = ", ".join(f"{f['epochs']['epochs']}/{f['epochs']['best_epoch']}"
                       for f in r["folds"] if "epochs" in f) or "—"
        lines.append(f"| `{r['name']}` | {pr} | {ep} |")
    feats = (base or {}).get("folds", [{}])[0].get("features")
    if feats:
        lines += ["", f"`te_10` of the baseline, fold {data['test_subjects'][0]}: "
                  + ", ".join(f"`{f}`" for f in feats)]
    lines += ["", "Reproduce: `OMP_NUM_THREADS=1 nice -n 19 .venv/bin/python "
              f"benchmarks/diagnose_lstm.py --folds {len(data['test_subjects'])}`.", ""]
    out.with_suffix(".md").write_text("\n".join(lines), encoding="utf-8")


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--segments", type=Path, default=DEFAULT_SEGMENTS)
    ap.add_argument("--folds", type=int, default=4, help="first N test subjects in sorted order")
    ap.add_argument("--variants", default="all", help="comma-separated names, or 'all'")
    ap.add_argument("--resume", action="store_true",
                    help="keep the variants already in the JSON (those named in --variants are "
                         "rerun; with --variants all, only the missing ones run)")
    ap.add_argument("--out", type=Path, default=RESULTS)
    args = ap.parse_args(argv)

    import torch

    from predictors.segments import Segments

    seg = Segments.load(args.segments)
    subjects = sorted({str(s) for s in np.asarray(seg.subject).tolist()})
    test_subjects = subjects[:args.folds]
    names = [v.name for v in VARIANTS] if args.variants == "all" else args.variants.split(",")
    unknown = [n for n in names if n not in BY_NAME]
    if unknown:
        ap.error(f"unknown variant(s) {unknown}; known: {list(BY_NAME)}")
    data: dict[str, Any] = {"variants": {}}
    if args.resume and args.out.with_suffix(".json").exists():
        data = json.loads(args.out.with_suffix(".json").read_text(encoding="utf-8"))
        if data.get("test_subjects") != test_subjects:
            ap.error(f"--resume: the JSON holds folds {data.get('test_subjects')}, not {test_subjects}")
    in_test = np.isin(np.asarray(seg.subject).astype(str), test_subjects)
    data.update({
        "segments": str(args.segments), "n_segments": int(len(seg.y)),
        "n_subjects": len(subjects), "n_channels": int(np.asarray(seg.X).shape[2]),
        "test_subjects": test_subjects, "n_test": int(in_test.sum()),
        "positive_rate": float(np.asarray(seg.y)[in_test].mean()),
        "taus": list(TAUS), "created": time.strftime("%Y-%m-%d %H:%M:%S"),
        "machine": f"{cpu_name()}, {os.cpu_count()} logical CPUs, Python "
                   f"{platform.python_version()}, numpy {np.__version__}, torch {torch.__version__}",
    })
    for n in names:
        if args.resume and n in data["variants"] and args.variants == "all":
            print(f"{n}: kept from the JSON")
            continue
        print(f"{n}:", flush=True)
        data["variants"][n] = run_variant(BY_NAME[n], seg, test_subjects)
        write_report(data, args.out)                 # after every variant: nothing is lost
        r = data["variants"][n]
        print(f"  pooled F1 {r['pooled_f1']}  ({r['seconds_total']} s)", flush=True)
    write_report(data, args.out)


if __name__ == "__main__":
    main()
