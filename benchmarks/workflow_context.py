"""Does the workflow help tell which instrument is requested? With and without, LOSO.

The task: given a request segment, which of the six instruments is it for,
at every τ (the first ⌈τL⌉ frames). Two sources and their fusion, leave one
subject out:

- ``sensors``: a causal prefix-statistics logistic regression on every
  channel (:class:`predictors.prefix_stats.PrefixStatsSource`, ``C = 0.5``),
  its probabilities as Bayesian masses;
- ``workflow``: :class:`context.workflow_context.WorkflowContext` on the
  trial's deliveries so far (the instruments of the trial's earlier request
  segments), ``m(A) = r``, ``m(Θ) = 1 − r`` with ``r`` learned on the
  training subjects;
- ``sensors ⊕ workflow``: Dempster's rule, decided by the pignistic arg-max.

``workflow`` alone is decided by the pignistic arg-max too (uniform over its
set ``A``; ties go to the first instrument of the frame). Reported: accuracy
and macro-F1 over the six instruments, pooled over folds, at each τ. The order
of a trial's requests is the segments file's ``onset`` where it has one, else
the order of the segments in the file (the project's segmenter writes a
trial's requests in time order).

Usage::

    python benchmarks/workflow_context.py                    # the default simulated room
    python benchmarks/workflow_context.py --segments F.npz --quick --out DIR

**Simulated data**: the default file is the project's simulated operating
room, whose trials follow the procedure graph the workflow source reads (the
simulator draws them from it), so ``r`` comes out near 1 there; on real
trials it is whatever the training data show.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from context.workflow import INSTRUMENTS  # noqa: E402
from context.workflow_context import WorkflowContext, history_codes  # noqa: E402

TAUS = (0.1, 0.2, 0.3, 0.5, 0.7, 1.0)


def request_histories(seg, names: list[str]) -> tuple[np.ndarray, np.ndarray]:
    """Indices of the request segments and each one's delivered history (names)."""
    req = np.flatnonzero((np.asarray(seg.y) == 1) & np.isin(seg.instrument, names))
    onset = getattr(seg, "onset", None)
    hist: list[list[str]] = []
    keys = list(zip(np.asarray(seg.subject)[req], np.asarray(seg.trial)[req]))
    order = np.arange(len(req)) if onset is None else np.asarray(onset)[req]
    for i, key in enumerate(keys):
        earlier = [j for j, k in enumerate(keys) if k == key and (order[j], j) < (order[i], i)]
        earlier.sort(key=lambda j: (order[j], j))
        hist.append([str(seg.instrument[req[j]]) for j in earlier])
    return req, np.asarray(hist, dtype=object) if hist else np.empty(0, dtype=object)


def _prefix(X: np.ndarray, lengths: np.ndarray, tau: float) -> tuple[np.ndarray, np.ndarray]:
    n_obs = np.maximum(1, np.ceil(tau * lengths - 1e-9).astype(int))
    return n_obs - 1, n_obs


def _scores(y: np.ndarray, pred: np.ndarray, k: int) -> dict[str, float]:
    from sklearn.metrics import f1_score

    return {"accuracy": float(np.mean(pred == y)),
            "macro_f1": float(f1_score(y, pred, labels=np.arange(k), average="macro",
                                       zero_division=0))}


def evaluate(path: Path | None, max_folds: int | None = None, quick: bool = False) -> dict:
    import evidence as ev
    from predictors.prefix_stats import PrefixStatsSource
    from predictors.segments import Segments

    if path is None:
        from earlyturn.data.cache import default_segments

        path = Path(default_segments())
    seg = Segments.load(path)
    names = [i for i in INSTRUMENTS if i in set(np.asarray(seg.instrument).tolist())]
    frame = ev.Frame(names)
    req, hist = request_histories(seg, names)
    X = np.asarray(seg.X, dtype=np.float64)[req]
    lengths = np.asarray(seg.lengths)[req]
    y = np.array([names.index(str(i)) for i in np.asarray(seg.instrument)[req]])
    subj = np.asarray(seg.subject)[req]
    H = history_codes(frame, [list(h) for h in hist], background=False)
    subjects = np.unique(subj)[:max_folds]
    out_pred: dict[str, dict[float, list[np.ndarray]]] = {
        m: {t: [] for t in TAUS} for m in ("sensors", "workflow", "fused")}
    truth: list[np.ndarray] = []
    rel = []
    t0 = time.perf_counter()
    for f, s in enumerate(subjects):
        tr, te = subj != s, subj == s
        sens = PrefixStatsSource("sensors", frame, C=0.5, max_iter=100 if quick else 200)
        sens.fit(X[tr], y[tr], lengths=lengths[tr])
        wf = WorkflowContext(frame=frame, background=False)
        wf.fit(H[tr][:, None, :], y[tr])
        rel.append(float(wf.reliability_))
        ms = sens.evaluate(X[te])                                    # (n, L)
        L = X.shape[1]
        mw = wf.evaluate(np.repeat(H[te][:, None, :], L, axis=1))    # (n, L)
        fused = ev.combine([ms, mw])
        rows = np.arange(te.sum())
        bet = {key: m.pignistic(on_total_conflict="nan")
               for key, m in (("sensors", ms), ("workflow", mw), ("fused", fused))}
        for tau in TAUS:
            at, _ = _prefix(X[te], lengths[te], tau)
            for key, p in bet.items():
                p = np.nan_to_num(p[rows, at], nan=-1.0)
                out_pred[key][tau].append(np.argmax(p, axis=-1))
        truth.append(y[te])
        print(f"  fold {f + 1}/{len(subjects)} ({s}): r = {wf.reliability_:.3f}",
              file=sys.stderr, flush=True)
    yt = np.concatenate(truth)
    k = len(names)
    table = {key: {str(t): _scores(yt, np.concatenate(v[t]), k) for t in TAUS}
             for key, v in out_pred.items()}
    chance = float(np.max(np.bincount(yt, minlength=k)) / len(yt))
    return {"file": str(path), "instruments": names, "requests": int(len(yt)),
            "folds": int(len(subjects)), "reliability": rel, "by_tau": table,
            "majority_class_accuracy": chance, "seconds": time.perf_counter() - t0,
            "order": "onset" if getattr(seg, "onset", None) is not None else "file order"}


def render(res: dict) -> str:
    lines = ["# Which instrument: the workflow as evidence, with and without", "",
             f"File `{Path(res['file']).name}` (**simulated** unless it says otherwise), "
             f"{res['requests']} request segments, {res['folds']} leave-one-subject-out folds, "
             f"six-way task over {', '.join(res['instruments'])}; a trial's order from "
             f"{res['order']}. `r` (how often training requests followed the workflow) "
             f"{min(res['reliability']):.3f}–{max(res['reliability']):.3f} over the folds; "
             f"the majority instrument alone is right {res['majority_class_accuracy']:.3f} of "
             "the time.", "",
             "| τ | sensors acc | workflow acc | **fused acc** | sensors macro-F1 | "
             "workflow macro-F1 | **fused macro-F1** |", "|---|---:|---:|---:|---:|---:|---:|"]
    for t in TAUS:
        r = {k: res["by_tau"][k][str(t)] for k in ("sensors", "workflow", "fused")}
        lines.append(f"| {t} | {r['sensors']['accuracy']:.3f} | {r['workflow']['accuracy']:.3f} "
                     f"| **{r['fused']['accuracy']:.3f}** | {r['sensors']['macro_f1']:.3f} | "
                     f"{r['workflow']['macro_f1']:.3f} | **{r['fused']['macro_f1']:.3f}** |")
    lines += ["", f"`python benchmarks/workflow_context.py`, {res['seconds']:.0f} s.", ""]
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--segments", type=Path, default=None)
    ap.add_argument("--out", type=Path, default=ROOT / "benchmarks" / "results")
    ap.add_argument("--max-folds", type=int, default=None)
    ap.add_argument("--quick", action="store_true", help="3 folds, fewer iterations (smoke test)")
    a = ap.parse_args(argv)
    res = evaluate(a.segments, 3 if a.quick and a.max_folds is None else a.max_folds, a.quick)
    a.out.mkdir(parents=True, exist_ok=True)
    from evidence.files import atomic_write_text

    atomic_write_text(a.out / "workflow_context.json", json.dumps(res, indent=1))
    atomic_write_text(a.out / "workflow_context.md", render(res))
    print(render(res))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
