"""What the learned fusion's evidence is worth, in numbers: per source, per step, per fault.

Computed inside every outer fold on the test subject (the models never saw
it), returned with the fold's record and pooled over folds by
:func:`pool`:

* **each source alone** at every τ: F1 of class 1 of the arg-max of its
  pignistic probability, its negative log-likelihood (NLL) and expected
  calibration error (ECE, 10 equal-width bins of the probability of the
  predicted class), and the points of a reliability diagram;
* **each fusion step**: Dempster's rule over the undiscounted sources
  (``dempster``), with the learned discounts but no recursion
  (``discounted``), and the whole learned fusion (``learned``): F1, NLL, ECE;
* **coverage of [bel, pl]**: frames binned by the fused BetP(class 1); per
  bin, does the observed frequency of class 1 lie between the mean belief
  and the mean plausibility of class 1?
* **faults as conflict**: a fault is injected into one sensor of the test
  segments from a random onset on (stuck value, noise burst, offset jump,
  two channels swapped); the per-frame fused conflict K and the largest
  per-source disagreement (the conflict between one source's discounted mass
  and the combination of all the others) score every frame, and the AUROC
  says how well they separate faulty frames from the same frames without the
  fault.

Everything here is evaluation; nothing feeds back into training.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

__all__ = ["FAULTS", "inject_fault", "fold_diagnostics", "pool", "auroc", "ece",
           "disagreement"]

#: The injected fault kinds.
FAULTS = ("stuck", "noise", "offset", "swap")

#: The per-frame fault scores whose AUROC is reported: the fused class conflict K, the
#: largest per-source disagreement derived from it, and the sensor-health alarm
#: (:class:`predictors.health.SensorHealth`, belief that some sensor is faulty).
FAULT_SCORES = ("conflict", "disagreement", "health")

#: Test segments per fold (a seeded subset) into which faults are injected: 24, pooled
#: over the folds of ``earlyturn run`` 288 segments x 12 sensor-fault pairs (48 until the
#: run's 10-minute budget asked for the 2.5 s a fold they cost; ``benchmarks/fault_alarm.py``
#: keeps 48).
FAULT_SEGMENTS = 24

_EPS = 1e-6


def auroc(score: np.ndarray, label: np.ndarray) -> float | None:
    """Area under the ROC curve of ``score`` for ``label`` (ties count half); None if one class.

    >>> auroc(np.array([0.1, 0.4, 0.35, 0.8]), np.array([0, 0, 1, 1]))
    0.75
    """
    from scipy.stats import rankdata

    s = np.asarray(score, dtype=np.float64).ravel()
    lab = np.asarray(label, dtype=bool).ravel()
    n1, n0 = int(lab.sum()), int((~lab).sum())
    if n1 == 0 or n0 == 0:
        return None
    r = rankdata(s)
    return float((r[lab].sum() - n1 * (n1 + 1) / 2) / (n1 * n0))


def ece(p_true: np.ndarray, probs: np.ndarray, bins: int = 10) -> float:
    """Expected calibration error of the predicted class (equal-width confidence bins).

    ``probs`` ``(M, K)``, ``p_true`` unused except for the labels' correctness
    via ``probs``; pass the labels as ``p_true`` (ints). ``None`` rows skipped.
    """
    y = np.asarray(p_true, dtype=np.int64)
    conf = probs.max(axis=1)
    pred = probs.argmax(axis=1)
    edges = np.linspace(0.0, 1.0, bins + 1)
    idx = np.clip(np.digitize(conf, edges[1:-1]), 0, bins - 1)
    total = 0.0
    for b in range(bins):
        sel = idx == b
        if sel.any():
            total += sel.mean() * abs(float((pred[sel] == y[sel]).mean()) - float(conf[sel].mean()))
    return float(total)


def _betp2(v: np.ndarray) -> np.ndarray:
    """Pignistic probability on a binary frame, ``(..., 4) -> (..., 2)`` (normalised)."""
    s = np.maximum(1.0 - v[..., 0], 1e-300)
    half = v[..., 3] / 2
    return np.stack([(v[..., 1] + half) / s, (v[..., 2] + half) / s], axis=-1)


def _q2(v: np.ndarray) -> np.ndarray:
    """Commonalities ``(q(∅), q({a}), q({b}), q(Ω))`` of binary-frame masses."""
    return np.stack([np.ones(v.shape[:-1]), v[..., 1] + v[..., 3], v[..., 2] + v[..., 3],
                     v[..., 3]], axis=-1)


def _from_q2(q: np.ndarray) -> np.ndarray:
    m_o = q[..., 3]
    m_a = q[..., 1] - m_o
    m_b = q[..., 2] - m_o
    m_e = 1.0 - m_a - m_b - m_o
    return np.stack([m_e, m_a, m_b, m_o], axis=-1)


def _dempster2(values: np.ndarray, axis: int) -> tuple[np.ndarray, np.ndarray]:
    """Dempster's rule along ``axis`` of binary-frame masses: (normalised mass, K)."""
    q = np.prod(_q2(values), axis=axis)
    m = _from_q2(q)
    k = np.clip(m[..., 0], 0.0, 1.0)
    s = np.maximum(1.0 - k, 1e-300)[..., None]
    out = m / s
    out[..., 0] = 0.0
    return out, k


def disagreement(values: np.ndarray) -> np.ndarray:
    """Per-source disagreement on a binary frame: ``(..., S, 4) -> (..., S)``.

    For source ``s``: the conflict between its mass and the conjunctive
    combination of all the other sources.
    """
    q = _q2(values)                                        # (..., S, 4)
    S = values.shape[-2]
    out = np.empty(values.shape[:-1])
    for s in range(S):
        others = np.prod(np.delete(q, s, axis=-2), axis=-2)
        m_others = _from_q2(others)
        joint = _from_q2(others * q[..., s, :])
        # conflict of the pair = new empty mass relative to what the others already had
        k_o = np.clip(m_others[..., 0], 0.0, 1.0)
        k = np.clip(joint[..., 0], 0.0, 1.0)
        out[..., s] = np.where(k_o < 1.0, (k - k_o) / np.maximum(1.0 - k_o, 1e-300), 1.0)
    return np.clip(out, 0.0, 1.0)


def inject_fault(test: Any, sensor: str, kind: str, seed: int) -> tuple[Any, np.ndarray]:
    """A copy of ``test`` with a fault on ``sensor`` from a random onset on.

    ``stuck``: every channel of the sensor holds its value at the onset;
    ``noise``: Gaussian noise of 3 training-free standard deviations (the
    segment's own per-channel standard deviation) is added; ``offset``: a
    jump of 3 such deviations; ``swap``: the sensor's two channels of largest
    deviation are exchanged. The onset is uniform in the first 60 % of each
    segment. Returns the faulty segments and the faulty-frame mask ``(N, L_max)``.
    """
    from dataclasses import replace as dc_replace

    if kind not in FAULTS:
        raise ValueError(f"The kind parameter of earlyturn.diagnostics.inject_fault must be one "
                         f"of {FAULTS}; got {kind!r} instead.")
    rng = np.random.default_rng(seed)
    X = np.array(test.X, dtype=np.float64)
    n, l_max, _ = X.shape
    lengths = np.asarray(test.lengths)
    idx = test.channel_indices(list(test.sensor_channels(sensor)))
    onset = np.floor(rng.uniform(0.0, 0.6, n) * lengths).astype(np.int64)
    t = np.arange(l_max)[None, :]
    faulty = (t >= onset[:, None]) & (t < lengths[:, None])
    xs = X[:, :, idx]
    valid = (t < lengths[:, None])[..., None]
    sd = np.sqrt(np.nanmean(np.where(valid, (xs - np.nanmean(np.where(valid, xs, np.nan), axis=1,
                                                               keepdims=True)) ** 2, np.nan),
                            axis=1, keepdims=True))
    sd = np.where(np.isfinite(sd) & (sd > 0), sd, 1.0)
    if kind == "stuck":
        at = np.take_along_axis(xs, onset[:, None, None], axis=1)
        new = np.broadcast_to(at, xs.shape)
    elif kind == "noise":
        new = xs + 3.0 * sd * rng.standard_normal(xs.shape)
    elif kind == "offset":
        new = xs + 3.0 * sd * np.where(rng.uniform(size=(n, 1, len(idx))) < 0.5, -1.0, 1.0)
    else:
        if len(idx) < 2:
            return test, np.zeros((n, l_max), dtype=bool)
        order = np.argsort(-np.nanmean(sd, axis=(0, 1)))
        a, b = order[0], order[1]
        new = xs.copy()
        new[..., [a, b]] = xs[..., [b, a]]
    xs = np.where(faulty[..., None], new, xs)
    X[:, :, idx] = np.where(valid, xs, np.nan)
    return dc_replace(test, X=X.astype(np.asarray(test.X).dtype)), faulty


def _tau_rows(values: np.ndarray, lengths: np.ndarray, taus: Sequence[float]) -> np.ndarray:
    from earlyturn.models import at_taus

    return at_taus(values, lengths, taus)


def fold_diagnostics(model: Any, test: Any, taus: Sequence[float], seed: int,
                     faults: bool = True) -> dict[str, Any]:
    """The raw material of the diagnostics on one test fold (pooled later by :func:`pool`).

    ``model`` is a fitted :class:`earlyturn.experiments.FusionModel` with
    ``combiner == "learned"``.
    """
    from evidence import Mass
    from evidence.calibration import contextual_discount

    stack = model.ensure_stack()
    cal = stack.calibrator_
    lengths = np.asarray(test.lengths)
    l_max = int(test.X.shape[1])
    pad = np.arange(l_max)[None, :] >= lengths[:, None]
    smask = np.repeat(pad[:, :, None], len(model.sensors_), 2)
    vals = stack.fitted_values(model, test, smask)  # (N, L, S, 4), kept from the predictions
    core, k = cal.transform(vals, lengths)
    fused = stack.widen(np.asarray(core))     # what the fusion outputs (intervals widened)
    t_seen = np.arange(1, l_max + 1, dtype=np.float64)
    beta = np.asarray(cal.reliabilities(t_seen))                                 # (L, S, 2)
    disc = np.asarray(contextual_discount(Mass(model.frame_, vals, validate=False),
                                          np.broadcast_to(beta, vals.shape[:-1] + (2,))).values)
    raw, _ = _dempster2(vals, axis=2)
    dsc, _ = _dempster2(disc, axis=2)
    out: dict[str, Any] = {"sources": list(stack.names)}
    # per source and per step, at the τ prefixes: BetP (N, n_taus, [S,] 2)
    out["y"] = np.asarray(test.y)
    out["source_betp"] = _tau_rows(_betp2(vals), lengths, taus)
    out["step_betp"] = {"dempster": _tau_rows(_betp2(raw), lengths, taus),
                        "discounted": _tau_rows(_betp2(dsc), lengths, taus),
                        "recursion": _tau_rows(_betp2(np.asarray(core)), lengths, taus),
                        "learned": _tau_rows(_betp2(fused), lengths, taus)}
    bel1 = fused[..., 2]
    pl1 = fused[..., 2] + fused[..., 3]
    out["bel_pl"] = np.stack([_tau_rows(bel1, lengths, taus), _tau_rows(pl1, lengths, taus)], -1)
    out["conflict_mean"] = float(k[~pad].mean())
    if faults:
        # a seeded subset of the test segments keeps the 4 x sensors re-evaluations cheap
        rng = np.random.default_rng(seed)
        keep = np.sort(rng.permutation(len(lengths))[:FAULT_SEGMENTS])
        sub = test.subset(keep)
        l_sub = int(sub.X.shape[1])
        out["faults"] = _fault_scores(model, stack, sub, vals[keep, :l_sub], k[keep, :l_sub],
                                      seed)
    return out


def _fault_scores(model: Any, stack: Any, test: Any, clean_vals: np.ndarray, clean_k: np.ndarray,
                  seed: int) -> dict[str, Any]:
    from evidence import Mass
    from evidence.calibration import contextual_discount

    cal = stack.calibrator_
    lengths = np.asarray(test.lengths)
    l_max = int(test.X.shape[1])
    pad = np.arange(l_max)[None, :] >= lengths[:, None]
    smask = np.repeat(pad[:, :, None], len(model.sensors_), 2)
    beta = np.asarray(cal.reliabilities(np.arange(1, l_max + 1, dtype=np.float64)))

    def dis(v: np.ndarray) -> np.ndarray:
        d = contextual_discount(Mass(model.frame_, v, validate=False),
                                np.broadcast_to(beta, v.shape[:-1] + (2,))).values
        return disagreement(np.asarray(d)).max(axis=-1)

    clean_d = dis(clean_vals)
    has_health = getattr(stack, "health_", None) is not None
    clean_h = stack.health(test, smask)[1] if has_health else None
    res: dict[str, Any] = {}
    for j, sensor in enumerate(model.sensors_):
        for i, kind in enumerate(FAULTS):
            bad, faulty = inject_fault(test, sensor, kind, seed + 31 * j + i)
            if not faulty.any():
                continue
            v = stack.values(model, bad, smask, stack.cheap_, stack.expected_length_)
            _, kb = cal.transform(v, lengths)
            db = dis(v)
            # faulty frames of the faulty copy against the same frames of the clean data
            res[f"{sensor}:{kind}"] = item = {
                "conflict": (np.concatenate([kb[faulty], clean_k[faulty]]).tolist()),
                "disagreement": (np.concatenate([db[faulty], clean_d[faulty]]).tolist()),
                "n": int(faulty.sum())}
            if has_health:
                hb = stack.health(bad, smask)[1]
                item["health"] = np.concatenate([hb[faulty], clean_h[faulty]]).tolist()
    return res


def pool(per_fold: list[dict[str, Any]], taus: Sequence[float]) -> dict[str, Any]:
    """Pool the folds' raw diagnostics into the report's numbers (JSON-able)."""
    from predictors.evaluation import f1_at_taus

    if not per_fold:
        return {}
    names = per_fold[0]["sources"]
    y = np.concatenate([d["y"] for d in per_fold])

    def metrics(betp: np.ndarray) -> dict[str, list[float | None]]:
        f1, nll, ec = [], [], []
        norm = betp / np.maximum(betp.sum(axis=-1, keepdims=True), 1e-300)
        f1 = [_num(v) for v in f1_at_taus(y, norm.argmax(axis=-1))]
        for k in range(len(taus)):
            p = norm[:, k]
            nll.append(float(-np.log(np.clip(p[np.arange(len(y)), y], _EPS, 1.0)).mean()))
            ec.append(ece(y, p))
        return {"f1": f1, "nll": nll, "ece": ec}

    src = np.concatenate([d["source_betp"] for d in per_fold])            # (N, n_taus, S, 2)
    out: dict[str, Any] = {"taus": list(taus), "n": int(len(y))}
    out["sources"] = {name: metrics(src[:, :, s]) for s, name in enumerate(names)}
    out["steps"] = {step: metrics(np.concatenate([d["step_betp"][step] for d in per_fold]))
                    for step in per_fold[0]["step_betp"]}
    out["reliability_diagram"] = {
        name: _diagram(y, src[:, :, s]) for s, name in enumerate(names)}
    out["reliability_diagram"]["learned fusion"] = _diagram(
        y, np.concatenate([d["step_betp"]["learned"] for d in per_fold]))
    bp = np.concatenate([d["bel_pl"] for d in per_fold])                  # (N, n_taus, 2)
    fused = np.concatenate([d["step_betp"]["learned"] for d in per_fold])
    out["coverage"] = _coverage(y, fused[..., 1], bp[..., 0], bp[..., 1])
    out["conflict_mean"] = float(np.mean([d["conflict_mean"] for d in per_fold]))
    if all("faults" in d for d in per_fold):
        out["faults"] = _pool_faults(per_fold)
    return out


def _num(v: Any) -> float | None:
    try:
        f = float(v)
    except (TypeError, ValueError):
        return None
    return f if np.isfinite(f) else None


def _diagram(y: np.ndarray, betp: np.ndarray, bins: int = 10) -> dict[str, list[float]]:
    """Reliability diagram of P(class 1) over all τ: mean predicted vs observed per bin."""
    p = (betp[..., 1] / np.maximum(betp.sum(axis=-1), 1e-300)).ravel()
    yy = np.repeat(y[:, None], betp.shape[1], axis=1).ravel()
    edges = np.linspace(0, 1, bins + 1)
    idx = np.clip(np.digitize(p, edges[1:-1]), 0, bins - 1)
    pred, obs, cnt = [], [], []
    for b in range(bins):
        sel = idx == b
        if sel.any():
            pred.append(float(p[sel].mean()))
            obs.append(float((yy[sel] == 1).mean()))
            cnt.append(int(sel.sum()))
    return {"predicted": pred, "observed": obs, "count": cnt}


def _coverage(y: np.ndarray, p1: np.ndarray, bel: np.ndarray, pl: np.ndarray,
              bins: int = 10) -> dict[str, Any]:
    from earlyturn.stack import coverage_bins

    yy = np.repeat(y[:, None], p1.shape[1], axis=1)
    frac, rows = coverage_bins(yy, p1, bel, pl, bins)
    n = sum(r["n"] for r in rows)
    consistent = sum(r["n"] for r in rows if r["consistent"]) / max(n, 1)
    return {"bins": rows, "covered_fraction": frac, "consistent_fraction": consistent,
            "mean_width": float((pl - bel).mean())}


def _pool_faults(per_fold: list[dict[str, Any]]) -> dict[str, Any]:
    from earlyturn.diagnostics import FAULTS as kinds

    keys = sorted({k for d in per_fold for k in d["faults"]})
    out: dict[str, Any] = {"by_fault": {}, "by_kind": {}, "pooled": {}}

    def score(items: list[dict[str, Any]], what: str) -> float | None:
        s, lab = [], []
        for it in items:
            v = np.asarray(it[what])
            n = it["n"]
            s.append(v)
            lab.append(np.r_[np.ones(n), np.zeros(n)])
        return auroc(np.concatenate(s), np.concatenate(lab)) if s else None

    every = [d["faults"][k] for d in per_fold for k in d["faults"]]
    what = [w for w in FAULT_SCORES if every and all(w in it for it in every)]
    for key in keys:
        items = [d["faults"][key] for d in per_fold if key in d["faults"]]
        out["by_fault"][key] = {w: score(items, w) for w in what}
    for kind in kinds:
        items = [d["faults"][k] for d in per_fold for k in d["faults"] if k.endswith(":" + kind)]
        out["by_kind"][kind] = {w: score(items, w) for w in what}
    out["pooled"] = {w: score(every, w) for w in what}
    return out
