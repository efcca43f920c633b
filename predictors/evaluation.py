"""Generic early-prediction evaluation: τ prefixes, the paper's metrics, LOSO and a CV driver.

Early prediction asks for the class of a segment after seeing only its first
fraction τ. Zhou & Wachs (section VI-A) evaluate at
:data:`TAUS` = 10 %, 20 %, ..., 100 % with

- **F1 at every τ** over the test segments, positive class 1 (:func:`f1_at_taus`);
- **PoF**, the point of first detection, and **PoC**, the point of confident
  detection, per segment, as fractions of the segment (eq. 6–7;
  :func:`pof_poc`), averaged over the test segments of both classes;

and this module adds, as the early-classification literature reports them,
accuracy at every τ, earliness and their harmonic mean (:func:`early_decision`,
after Schäfer & Leser's TEASER), and chance baselines computed exactly
(:func:`chance_metrics`).

On whole recordings instead of segments, :func:`event_metrics` scores a
detector's triggers against the recordings' events: detections, repeats,
false alarms per minute of background, event F1, the latency at detection
(as a fraction of the event and in seconds) and the label accuracy, per
recording and pooled.

Everything is computed per fold of a leave-one-group-out split
(:func:`loso_folds`) and summarised as mean and standard error over folds
(:func:`summarize`). :func:`cross_validate` runs any model with
``fit(train: Segments)`` and ``predict(test: Segments, taus) -> (N_test,
n_taus)`` through the folds, locally or on a Dask cluster
(:mod:`predictors.parallel`). Nothing here knows about surgery.

References
----------
.. [1] T. Zhou and J. P. Wachs, "Early prediction for physical human robot
   collaboration in the operating room", Autonomous Robots, section VI-A.
.. [2] P. Schäfer and U. Leser, "TEASER: early and accurate time series
   classification", Data Mining and Knowledge Discovery 34 (2020).
.. [3] U. Mori, A. Mendiburu, E. Keogh and J. A. Lozano, "Reliable early
   classification of time series based on discriminating the classes over
   time", Data Mining and Knowledge Discovery 31 (2017).
"""

from __future__ import annotations

import math
import os
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from scipy import stats as _sps

from predictors.exceptions import PredictorError
from predictors.parallel import BACKENDS, run_folds
from predictors.segments import Segments

__all__ = [
    "TAUS",
    "EvaluationError",
    "prefix_index",
    "predictions_at_taus",
    "confusion_at_taus",
    "f1_at_taus",
    "accuracy_at_taus",
    "pof_poc",
    "early_decision",
    "fold_metrics",
    "chance_metrics",
    "Fold",
    "loso_folds",
    "validate_for_evaluation",
    "FoldResult",
    "CVResult",
    "cross_validate",
    "summarize",
    "mean_se",
    "NearestCentroid",
    "CHANCE_STRATEGIES",
    "EVENT_METRICS",
    "EventMatch",
    "EventMetrics",
    "match_events",
    "event_metrics",
]

#: The paper's fractions of a segment: 10 %, 20 %, ..., 100 %.
TAUS: tuple[float, ...] = tuple(round(0.1 * k, 1) for k in range(1, 11))

_EPS = 1e-9


class EvaluationError(PredictorError):
    """Segments, folds, τ or a model's output that cannot be evaluated as asked."""


# ---------------------------------------------------------------------------------------
# τ prefixes
# ---------------------------------------------------------------------------------------


def _check_taus(taus: Sequence[float], owner: str) -> np.ndarray:
    t = np.asarray(taus, dtype=float)
    if t.ndim != 1 or t.size == 0:
        raise EvaluationError(f"The 'taus' parameter of {owner} must be a non-empty 1-D "
                              f"sequence of fractions; got shape {t.shape}")
    if not np.all(np.isfinite(t)) or (t <= 0).any() or (t > 1).any():
        raise EvaluationError(f"The 'taus' parameter of {owner} must lie in (0, 1]; got "
                              f"{t.tolist()}")
    if (np.diff(t) <= 0).any():
        raise EvaluationError(f"The 'taus' parameter of {owner} must be strictly increasing; "
                              f"got {t.tolist()}")
    return t


def _check_lengths(lengths: Any, owner: str, any_shape: bool = False) -> np.ndarray:
    arr = np.asarray(lengths)
    if (arr.ndim != 1 and not any_shape) or arr.dtype.kind not in "iu":
        want = "an integer array" if any_shape else "a 1-D integer array"
        raise EvaluationError(f"The 'lengths' parameter of {owner} must be {want}; "
                              f"got shape {arr.shape} and dtype {arr.dtype}")
    if (arr < 1).any():
        raise EvaluationError(f"The 'lengths' parameter of {owner} must be >= 1; got "
                              f"{int(arr.min())}")
    return arr.astype(np.int64)


def prefix_index(lengths: Any, taus: Sequence[float] = TAUS) -> np.ndarray:
    """Frame index of the prediction at each fraction τ of each segment.

    After seeing ``ceil(τ·L)`` frames (at least one) of a segment of length
    ``L``, the prediction is the output at frame

    .. math:: i(τ, L) = \\max(1, \\lceil τ L - 10^{-9} \\rceil) - 1,

    the tolerance keeping ``0.3 · 10`` at 3 frames despite floating point.

    Parameters
    ----------
    lengths : array_like of int, shape (N,) or any ``lead`` shape
        Segment lengths, ``>= 1``.
    taus : sequence of float, shape (n_taus,)
        Fractions in (0, 1], strictly increasing.

    Returns
    -------
    ndarray of int64, shape ``lengths.shape + (n_taus,)``
        Indices in ``0 .. L_i - 1``; the last column is ``L_i - 1`` when τ = 1.

    Examples
    --------
    >>> prefix_index([10, 40, 5], taus=(0.1, 0.25, 1.0)).tolist()
    [[0, 2, 9], [3, 9, 39], [0, 1, 4]]
    """
    lengths = _check_lengths(lengths, "prefix_index", any_shape=True)
    t = _check_taus(taus, "prefix_index")
    seen = np.ceil(t * lengths[..., None] - _EPS).astype(np.int64)
    return np.maximum(seen, 1) - 1


def predictions_at_taus(per_frame: Any, lengths: Any, taus: Sequence[float] = TAUS
                        ) -> np.ndarray:
    """Pick each segment's per-frame output at the τ prefixes.

    Parameters
    ----------
    per_frame : array_like, shape (N, L_max, *rest)
        Output at every frame (labels, scores or class probabilities); what
        lies after ``lengths[i]`` is never read.
    lengths : array_like of int, shape (N,)
    taus : sequence of float, shape (n_taus,)

    Returns
    -------
    ndarray, shape (N, n_taus, *rest)
        ``per_frame[i, prefix_index(lengths, taus)[i, k]]``.

    Examples
    --------
    >>> frames = [[0, 0, 1, 1], [1, 0, 0, 0]]
    >>> predictions_at_taus(frames, [4, 2], taus=(0.5, 1.0)).tolist()
    [[0, 1], [1, 0]]
    """
    arr = np.asarray(per_frame)
    lengths = _check_lengths(lengths, "predictions_at_taus")
    if arr.ndim < 2 or arr.shape[0] != lengths.shape[0]:
        raise EvaluationError(f"The 'per_frame' parameter of predictions_at_taus must have shape "
                              f"(N={lengths.shape[0]}, L_max, ...); got {arr.shape}")
    if (lengths > arr.shape[1]).any():
        raise EvaluationError(f"The 'lengths' parameter of predictions_at_taus must be <= "
                              f"L_max={arr.shape[1]}; got {int(lengths.max())}")
    idx = prefix_index(lengths, taus)
    return arr[np.arange(arr.shape[0])[:, None], idx]


# ---------------------------------------------------------------------------------------
# Metrics
# ---------------------------------------------------------------------------------------


def _check_pred(y_true: Any, y_pred: Any, owner: str, n_taus: int | None = None
                ) -> tuple[np.ndarray, np.ndarray]:
    yt = np.asarray(y_true)
    yp = np.asarray(y_pred)
    if yt.ndim != 1:
        raise EvaluationError(f"The 'y_true' parameter of {owner} must have shape (N,); got "
                              f"{yt.shape}")
    if yp.ndim != 2 or yp.shape[0] != yt.shape[0] or (n_taus is not None
                                                      and yp.shape[1] != n_taus):
        want = f"(N={yt.shape[0]}, n_taus{'' if n_taus is None else '=' + str(n_taus)})"
        raise EvaluationError(f"The 'y_pred' parameter of {owner} must have shape {want}; got "
                              f"{yp.shape}")
    for name, a in (("y_true", yt), ("y_pred", yp)):
        if a.size and (a.dtype.kind not in "iub" or (a.dtype.kind == "i" and (a < 0).any())):
            raise EvaluationError(f"The '{name}' parameter of {owner} must hold class labels "
                                  f"0..K-1 (non-negative integers); got dtype {a.dtype}"
                                  + (f" with minimum {a.min()}" if a.dtype.kind == "i" else ""))
    return yt.astype(np.int64), yp.astype(np.int64)


def confusion_at_taus(y_true: Any, y_pred: Any, positive: int = 1) -> dict[str, np.ndarray]:
    """TP, FP, TN, FN at every τ (the paper's eq. 5), positive class ``positive``.

    Parameters
    ----------
    y_true : array_like of int, shape (N,)
    y_pred : array_like of int, shape (N, n_taus)
    positive : int
        The positive label; every other label counts as negative.

    Returns
    -------
    dict of str to ndarray of int64, shape (n_taus,)
        Keys ``'tp'``, ``'fp'``, ``'tn'``, ``'fn'``.
    """
    yt, yp = _check_pred(y_true, y_pred, "confusion_at_taus")
    t = (yt == positive)[:, None]
    p = yp == positive
    return {"tp": (p & t).sum(0), "fp": (p & ~t).sum(0), "tn": (~p & ~t).sum(0),
            "fn": (~p & t).sum(0)}


def f1_at_taus(y_true: Any, y_pred: Any, positive: int = 1,
               zero_division: float = float("nan")) -> np.ndarray:
    """F1 score of the positive class at every τ (the paper's eq. 5).

    .. math:: F_1 = \\frac{2PR}{P + R} = \\frac{2\\,TP}{2\\,TP + FP + FN}

    The second form equals the first wherever the first is defined and gives
    0 when there are positives but no true positive (P or R is 0/0 there).
    When there is nothing to find and nothing was claimed (``TP = FP = FN =
    0``: no positive segment, none predicted) F1 is undefined; it is then
    ``zero_division`` — NaN by default, which :func:`mean_se` leaves out of the
    average over folds.

    Parameters
    ----------
    y_true : array_like of int, shape (N,)
    y_pred : array_like of int, shape (N, n_taus)
    positive : int
    zero_division : float

    Returns
    -------
    ndarray of float, shape (n_taus,)

    Examples
    --------
    >>> f1_at_taus([1, 1, 0, 0], [[1, 1], [0, 1], [1, 0], [0, 0]]).round(4).tolist()
    [0.5, 1.0]
    """
    c = confusion_at_taus(y_true, y_pred, positive)
    denom = 2 * c["tp"] + c["fp"] + c["fn"]
    with np.errstate(invalid="ignore", divide="ignore"):
        f1 = np.where(denom > 0, 2 * c["tp"] / np.maximum(denom, 1), zero_division)
    return f1.astype(float)


def accuracy_at_taus(y_true: Any, y_pred: Any) -> np.ndarray:
    """Fraction of correctly classified test segments at every τ, shape ``(n_taus,)``."""
    yt, yp = _check_pred(y_true, y_pred, "accuracy_at_taus")
    if yt.size == 0:
        return np.full(yp.shape[1], np.nan)
    return (yp == yt[:, None]).mean(0)


def pof_poc(y_true: Any, y_pred: Any, taus: Sequence[float] = TAUS,
            never: float = 1.0) -> tuple[np.ndarray, np.ndarray]:
    """Point of first detection and point of confident detection of every segment.

    With :math:`\\hat y_i^τ` the prediction at fraction τ (the paper's eq. 6–7):

    - PoF is the first τ at which the prediction is correct;
    - PoC is the smallest τ* such that the prediction is correct at every
      τ ≥ τ*.

    A segment never predicted correctly gets ``never`` (100 %, i.e. 1.0, as the
    paper assigns) for both. A segment wrong at the last τ has no τ* for PoC
    either — it never becomes confident — and gets ``never`` for PoC too
    (its PoF is still its first correct τ). Values are fractions of the
    segment (0.1 = 10 %); lower is better.

    Parameters
    ----------
    y_true : array_like of int, shape (N,)
    y_pred : array_like of int, shape (N, n_taus)
    taus : sequence of float, shape (n_taus,)
    never : float
        Value for a segment never (or, for PoC, not finally) correct.

    Returns
    -------
    pof, poc : ndarray of float, shape (N,)

    Examples
    --------
    >>> pof, poc = pof_poc([1, 1, 0], [[0, 1, 1], [1, 0, 1], [1, 1, 1]], taus=(0.2, 0.6, 1.0))
    >>> pof.tolist(), poc.tolist()
    ([0.6, 0.2, 1.0], [0.6, 1.0, 1.0])
    """
    t = _check_taus(taus, "pof_poc")
    yt, yp = _check_pred(y_true, y_pred, "pof_poc", n_taus=t.size)
    correct = yp == yt[:, None]
    any_correct = correct.any(axis=1)
    pof = np.where(any_correct, t[np.argmax(correct, axis=1)], never)
    # suffix[i, k]: correct at every τ from k on (a running AND from the end).
    suffix = np.logical_and.accumulate(correct[:, ::-1], axis=1)[:, ::-1]
    confident = suffix[:, -1] if suffix.shape[1] else np.zeros(len(yt), bool)
    poc = np.where(confident, t[np.argmax(suffix, axis=1)], never)
    return pof.astype(float), poc.astype(float)


def early_decision(y_true: Any, y_pred: Any, taus: Sequence[float] = TAUS,
                   consistency: int = 1) -> dict[str, Any]:
    """Accuracy, earliness and their harmonic mean, at every τ and for a stopping rule.

    Two readings, both reported:

    **Fixed τ.** Deciding at fraction τ for every segment has earliness τ
    and accuracy ``accuracy_at_taus`` (so the curve is the accuracy–earliness
    trade-off); ``hm_at_taus`` is their harmonic mean (below).

    **Stopping rule (TEASER's consistency check).** Each segment commits to a
    class at the first τ_k where the last ``consistency`` predictions
    (τ_{k-v+1} .. τ_k) agree, and at the last τ if that never happens
    (Schäfer & Leser 2020, with v = ``consistency``; ``consistency=1``
    commits at the first τ). Its earliness is the mean committed τ, its
    accuracy the fraction of correct commitments.

    The harmonic mean (Schäfer & Leser, eq. 7) is

    .. math:: HM = \\frac{2\\,A\\,(1 - E)}{A + (1 - E)},

    with accuracy A and earliness E; 0 when both A = 0 and E = 1. Earliness
    uses the nominal τ (not ``ceil(τL)/L``), on the same scale as PoF and PoC.

    Parameters
    ----------
    y_true : array_like of int, shape (N,)
    y_pred : array_like of int, shape (N, n_taus)
    taus : sequence of float, shape (n_taus,)
    consistency : int
        Number of consecutive equal predictions required to commit, ``>= 1``.

    Returns
    -------
    dict
        ``accuracy_at_taus``, ``hm_at_taus`` (n_taus,), and for the stopping
        rule ``accuracy``, ``earliness``, ``hm`` (floats) and ``tau``,
        ``label``, ``correct`` per segment (N,).

    Examples
    --------
    >>> d = early_decision([1, 0], [[0, 1, 1], [0, 0, 1]], taus=(0.2, 0.6, 1.0), consistency=2)
    >>> d["tau"].tolist(), d["accuracy"], round(d["earliness"], 3)
    ([1.0, 0.6], 1.0, 0.8)
    """
    t = _check_taus(taus, "early_decision")
    yt, yp = _check_pred(y_true, y_pred, "early_decision", n_taus=t.size)
    if not isinstance(consistency, (int, np.integer)) or consistency < 1:
        raise EvaluationError(f"The 'consistency' parameter of early_decision must be an integer "
                              f">= 1; got {consistency!r}")
    v = int(consistency)
    n, k = yp.shape
    # run[i, j]: length of the run of equal predictions ending at τ_j.
    run = np.ones((n, k), dtype=np.int64)
    for j in range(1, k):  # n_taus is small (10); the segments axis is vectorised
        run[:, j] = np.where(yp[:, j] == yp[:, j - 1], run[:, j - 1] + 1, 1)
    hit = run >= v
    hit[:, -1] = True  # commit at the last τ at the latest
    stop = np.argmax(hit, axis=1)
    label = yp[np.arange(n), stop]
    correct = label == yt
    tau = t[stop]
    acc = float(correct.mean()) if n else float("nan")
    earliness = float(tau.mean()) if n else float("nan")
    acc_t = accuracy_at_taus(yt, yp)
    return {"accuracy_at_taus": acc_t, "hm_at_taus": _harmonic(acc_t, t),
            "accuracy": acc, "earliness": earliness,
            "hm": float(_harmonic(np.asarray(acc), np.asarray(earliness))),
            "consistency": v, "tau": tau, "label": label, "correct": correct}


def _harmonic(acc: np.ndarray, earliness: np.ndarray) -> np.ndarray:
    a, e = np.asarray(acc, float), 1.0 - np.asarray(earliness, float)
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(a + e > 0, 2 * a * e / np.where(a + e > 0, a + e, 1.0), 0.0)


def fold_metrics(y_true: Any, y_pred: Any, taus: Sequence[float] = TAUS, positive: int = 1,
                 consistency: int = 2) -> dict[str, Any]:
    """Every metric of one test fold, as plain Python values (JSON-ready).

    Returns
    -------
    dict
        ``f1``, ``accuracy``, ``hm_at_taus`` (lists of n_taus floats);
        ``pof``, ``poc`` (means over the fold's segments of both classes);
        ``pof_by_class``, ``poc_by_class`` (``{label: mean}``);
        ``early`` (stopping-rule ``accuracy``, ``earliness``, ``hm``,
        ``consistency``); ``n``, ``n_by_class``; ``confusion`` (per τ lists).
    """
    t = _check_taus(taus, "fold_metrics")
    yt, yp = _check_pred(y_true, y_pred, "fold_metrics", n_taus=t.size)
    pof, poc = pof_poc(yt, yp, t)
    early = early_decision(yt, yp, t, consistency=consistency)
    classes = np.unique(yt)
    conf = confusion_at_taus(yt, yp, positive)
    return {
        "f1": _floats(f1_at_taus(yt, yp, positive)),
        "accuracy": _floats(early["accuracy_at_taus"]),
        "hm_at_taus": _floats(early["hm_at_taus"]),
        "pof": _float(pof.mean()) if yt.size else None,
        "poc": _float(poc.mean()) if yt.size else None,
        "pof_by_class": {int(c): _float(pof[yt == c].mean()) for c in classes},
        "poc_by_class": {int(c): _float(poc[yt == c].mean()) for c in classes},
        "early": {k: _float(early[k]) for k in ("accuracy", "earliness", "hm")}
        | {"consistency": early["consistency"]},
        "n": int(yt.size),
        "n_by_class": {int(c): int((yt == c).sum()) for c in classes},
        "confusion": {k: [int(x) for x in v] for k, v in conf.items()},
    }


def _float(x: Any) -> float | None:
    x = float(x)
    return None if math.isnan(x) else x


def _floats(a: Any) -> list[float | None]:
    return [_float(x) for x in np.asarray(a, dtype=float)]


# ---------------------------------------------------------------------------------------
# Chance
# ---------------------------------------------------------------------------------------


def chance_metrics(y_true: Any, train_y: Any, taus: Sequence[float] = TAUS,
                   strategy: str = "stratified", positive: int = 1,
                   zero_division: float = float("nan")) -> dict[str, Any]:
    """Expected metrics of a predictor that ignores its input, computed exactly.

    ``strategy``:

    - ``'majority'``: always the most frequent class of ``train_y`` (ties:
      the smallest label). Deterministic.
    - ``'stratified'``: at every τ, independently, class k with its
      frequency p_k in ``train_y``.
    - ``'uniform'``: at every τ, independently, each class seen in
      ``train_y`` with equal probability (the paper's coin flip for K = 2).

    For the random strategies the expectations are exact, not simulated: a
    segment of class c is correct at each τ with probability q = p_c,
    independently, so with n τ values

    .. math::

       E[\\mathrm{PoF}] = \\sum_{k=1}^{n} τ_k (1-q)^{k-1} q + (1-q)^n \\cdot 1,
       \\qquad
       E[\\mathrm{PoC}] = τ_1 q^n + \\sum_{k=2}^{n} τ_k (1-q) q^{n-k+1} + (1-q) \\cdot 1;

    E[F1] at every τ sums ``2a / (a + b + n_pos)`` over TP = a ~ Bin(n_pos, p),
    FP = b ~ Bin(n_neg, p) (exact; ``zero_division`` where the ratio is 0/0).
    With q = 1/2 and the paper's ten τ, E[PoF] = 0.1998 (the paper: 0.198).

    Parameters
    ----------
    y_true : array_like of int, shape (N,)
        Test labels.
    train_y : array_like of int, shape (M,)
        Training labels (the class frequencies the baseline may know).
    taus : sequence of float
    strategy : {'stratified', 'uniform', 'majority'}
    positive : int
    zero_division : float

    Returns
    -------
    dict
        ``f1``, ``accuracy`` (lists, n_taus), ``pof``, ``poc`` (means over
        the test segments), ``strategy``.

    Examples
    --------
    >>> c = chance_metrics([0, 1], [0, 1], strategy="uniform")
    >>> round(c["pof"], 4), round(c["accuracy"][0], 2)
    (0.1998, 0.5)
    """
    t = _check_taus(taus, "chance_metrics")
    yt = np.asarray(y_true)
    ty = np.asarray(train_y)
    if yt.ndim != 1 or ty.ndim != 1 or ty.size == 0:
        raise EvaluationError(f"The 'y_true' and 'train_y' parameters of chance_metrics must be "
                              f"1-D label arrays, 'train_y' non-empty; got shapes {yt.shape} and "
                              f"{ty.shape}")
    labels, counts = np.unique(ty, return_counts=True)
    if strategy == "majority":
        probs = np.zeros(labels.size)
        probs[np.argmax(counts)] = 1.0
    elif strategy == "stratified":
        probs = counts / counts.sum()
    elif strategy == "uniform":
        probs = np.full(labels.size, 1.0 / labels.size)
    else:
        raise EvaluationError(f"The 'strategy' parameter of chance_metrics must be one of "
                              f"['stratified', 'uniform', 'majority']; got {strategy!r}")
    p_of = dict(zip(labels.tolist(), probs.tolist()))
    q = np.array([p_of.get(int(c), 0.0) for c in yt])  # P(correct) per segment and τ
    n = t.size
    k = np.arange(1, n + 1)
    # E[PoF]: first success at k has probability (1-q)^(k-1) q; none, (1-q)^n.
    pof = ((t[None, :] * (1 - q[:, None]) ** (k[None, :] - 1) * q[:, None]).sum(1)
           + (1 - q) ** n)
    # E[PoC]: all correct (q^n) -> τ_1; wrong at k-1 then right to the end -> τ_k;
    # wrong at the end (1-q) -> 1.
    tail = (t[None, 1:] * (1 - q[:, None]) * q[:, None] ** (n - k[None, 1:] + 1)).sum(1)
    poc = t[0] * q ** n + tail + (1 - q)
    n_pos = int((yt == positive).sum())
    n_neg = int(yt.size - n_pos)
    p = p_of.get(positive, 0.0)
    a = np.arange(n_pos + 1)
    b = np.arange(n_neg + 1)
    joint = _sps.binom.pmf(a, n_pos, p)[:, None] * _sps.binom.pmf(b, n_neg, p)[None, :]
    denom = a[:, None] + b[None, :] + n_pos
    with np.errstate(invalid="ignore", divide="ignore"):
        ratio = np.where(denom > 0, 2 * a[:, None] / np.where(denom > 0, denom, 1),
                         zero_division)
    undefined = np.isnan(ratio) & (joint > 0)  # 0/0 happens with positive probability
    f1 = zero_division if undefined.any() else float((joint * np.nan_to_num(ratio)).sum())
    acc = float(q.mean()) if yt.size else float("nan")
    return {"strategy": strategy, "f1": [_float(f1)] * n, "accuracy": [_float(acc)] * n,
            "pof": _float(pof.mean()) if yt.size else None,
            "poc": _float(poc.mean()) if yt.size else None}


# ---------------------------------------------------------------------------------------
# Events on whole recordings: triggers against events
# ---------------------------------------------------------------------------------------

#: The pooled and per-recording numbers of :func:`event_metrics`, in this order.
EVENT_METRICS: tuple[str, ...] = (
    "n_events", "n_triggers", "detected", "missed", "false_alarms", "repeats", "precision",
    "recall", "f1", "repeat_fraction", "background_minutes", "false_alarms_per_minute",
    "latency_fraction", "latency_seconds", "label_accuracy")

_TRIGGER_COLUMNS = ("recording", "frame", "label")
_EVENT_COLUMNS = ("recording", "onset", "offset", "label")


def _columns(value: Any, names: tuple[str, ...], param: str) -> list[np.ndarray]:
    """Parallel integer arrays: a tuple, a mapping with those names, or an object with those
    attributes (a detector's ``Triggers``), checked."""
    owner = "event_metrics"
    if not isinstance(value, dict) and all(hasattr(value, n) for n in names):
        value = [getattr(value, n) for n in names]
    elif isinstance(value, dict):
        missing = [n for n in names if n not in value]
        if missing:
            raise EvaluationError(f"The {param!r} parameter of {owner} must have the keys "
                                  f"{list(names)}; missing {missing}")
        value = [value[n] for n in names]
    if not isinstance(value, (tuple, list)) or len(value) != len(names):
        got = f"{len(value)} arrays" if isinstance(value, (tuple, list)) else \
            type(value).__name__
        raise EvaluationError(f"The {param!r} parameter of {owner} must be {len(names)} "
                              f"parallel arrays ({', '.join(names)}); got {got}")
    cols = []
    for n, v in zip(names, value):
        a = np.asarray(v)
        if a.ndim != 1:
            raise EvaluationError(f"{param}.{n} of {owner} must be 1-D; got shape {a.shape}")
        if a.size == 0:
            a = a.astype(np.int64)
        if a.dtype.kind not in "iu":
            raise EvaluationError(f"{param}.{n} of {owner} must hold integers; got dtype "
                                  f"{a.dtype}")
        cols.append(a.astype(np.int64))
    sizes = [c.size for c in cols]
    if len(set(sizes)) != 1:
        raise EvaluationError(f"The arrays of {param!r} of {owner} ({', '.join(names)}) must "
                              f"have one length; got {sizes}")
    return cols


@dataclass(frozen=True, eq=False)
class EventMatch:
    """Which trigger detected which event (:func:`match_events`).

    Attributes
    ----------
    trigger_event : ndarray of int64, shape (N,)
        The event a trigger fell in (its index in the event arrays), -1 for a
        false alarm.
    trigger_kind : ndarray of int8, shape (N,)
        0 false alarm, 1 detection (the first trigger in its event), 2 repeat
        (a later trigger in an event already detected).
    event_trigger : ndarray of int64, shape (E,)
        The trigger that detected an event, -1 for a missed event.
    latency_frames : ndarray of float, shape (E,)
        ``frame - onset + 1`` of the detecting trigger (the frames of the event
        seen when it fired), NaN for a missed event.
    latency_fraction : ndarray of float, shape (E,)
        ``latency_frames / (offset - onset)``, in (0, 1]; NaN when missed.
    label_correct : ndarray of bool, shape (E,)
        The detecting trigger's label equals the event's (False when missed).
    """

    trigger_event: np.ndarray
    trigger_kind: np.ndarray
    event_trigger: np.ndarray
    latency_frames: np.ndarray
    latency_fraction: np.ndarray
    label_correct: np.ndarray


def match_events(triggers: Any, events: Any, lengths: Any) -> EventMatch:
    """Match triggers to events, each recording on its own.

    A trigger at frame ``f`` of recording ``r`` is inside an event of ``r``
    with ``onset <= f < offset``. The earliest trigger inside an event detects
    it (ties at one frame: the smallest label); the later ones there are
    repeats. A trigger inside no event is a false alarm. The result does not
    depend on the order of the triggers (up to which of two identical triggers
    is called the repeat).

    Parameters
    ----------
    triggers : (recording, frame, label)
        Three parallel integer arrays of shape (N,) (or a dict with those keys,
        or an object with those attributes, such as
        :class:`predictors.window_baseline.Triggers`):
        the recording's row (``0 .. R-1``), the frame it fired at (``0 ..
        lengths[r]-1``), the class it named.
    events : (recording, onset, offset, label)
        Four parallel integer arrays of shape (E,) (or a dict): frames, offset
        exclusive, ``0 <= onset < offset <= lengths[r]``; events of one
        recording must not overlap.
    lengths : array_like of int, shape (R,)
        Frames of each recording.

    Raises
    ------
    EvaluationError
        A trigger or an event outside its recording, overlapping events, arrays
        of different lengths or not integers.

    Examples
    --------
    >>> m = match_events(([0, 0, 0, 1], [2, 4, 9, 0], [1, 1, 1, 1]),
    ...                  ([0, 1], [2, 3], [6, 5], [1, 1]), lengths=[10, 5])
    >>> m.trigger_kind.tolist(), m.event_trigger.tolist(), m.latency_fraction.tolist()
    ([1, 2, 0, 0], [0, -1], [0.25, nan])
    """
    R = _check_lengths(lengths, "event_metrics")
    t_rec, t_frame, t_lab = _columns(triggers, _TRIGGER_COLUMNS, "triggers")
    e_rec, e_on, e_off, e_lab = _columns(events, _EVENT_COLUMNS, "events")
    n_rec = R.size
    for name, rec in (("triggers", t_rec), ("events", e_rec)):
        bad = np.flatnonzero((rec < 0) | (rec >= n_rec))
        if bad.size:
            i = int(bad[0])
            raise EvaluationError(f"{name}.recording of event_metrics must be a row of "
                                  f"'lengths', 0 .. {n_rec - 1}; got {int(rec[i])} at index {i}")
    bad = np.flatnonzero((t_frame < 0) | (t_frame >= R[t_rec]))
    if bad.size:
        i = int(bad[0])
        raise EvaluationError(f"trigger {i} of event_metrics is outside its recording "
                              f"{int(t_rec[i])}: frame {int(t_frame[i])}, but the recording "
                              f"has frames 0 .. {int(R[t_rec[i]]) - 1}")
    bad = np.flatnonzero((e_on < 0) | (e_off <= e_on) | (e_off > R[e_rec]))
    if bad.size:
        i = int(bad[0])
        raise EvaluationError(f"event {i} of event_metrics must have 0 <= onset < offset <= "
                              f"the length of its recording {int(e_rec[i])} "
                              f"({int(R[e_rec[i]])} frames); got [{int(e_on[i])}, "
                              f"{int(e_off[i])})")
    # one axis for all recordings: recording r's frames start at base[r]
    base = np.concatenate([[0], np.cumsum(R)[:-1]])
    g_on, g_off = base[e_rec] + e_on, base[e_rec] + e_off
    order = np.argsort(g_on, kind="stable")
    s_on, s_off = g_on[order], g_off[order]
    clash = np.flatnonzero(s_on[1:] < s_off[:-1])
    if clash.size:
        a, b = int(order[clash[0]]), int(order[clash[0] + 1])
        raise EvaluationError(f"events {a} and {b} of event_metrics overlap in recording "
                              f"{int(e_rec[a])}: [{int(e_on[a])}, {int(e_off[a])}) and "
                              f"[{int(e_on[b])}, {int(e_off[b])})")
    g_t = base[t_rec] + t_frame
    pos = np.searchsorted(s_on, g_t, side="right") - 1
    safe = np.maximum(pos, 0)
    inside = (pos >= 0) & (g_t < (s_off[safe] if s_off.size else g_t))
    t_event = np.where(inside, order[safe] if order.size else -1, -1).astype(np.int64)
    idx = np.flatnonzero(inside)
    idx = idx[np.lexsort((t_lab[idx], t_frame[idx], t_event[idx]))]
    first = np.ones(idx.size, dtype=bool)
    first[1:] = t_event[idx[1:]] != t_event[idx[:-1]]
    firsts = idx[first]
    kind = np.zeros(t_rec.size, dtype=np.int8)
    kind[idx] = 2
    kind[firsts] = 1
    e_trig = np.full(e_rec.size, -1, dtype=np.int64)
    e_trig[t_event[firsts]] = firsts
    hit = e_trig >= 0
    lat = np.full(e_rec.size, np.nan)
    lat[hit] = t_frame[e_trig[hit]] - e_on[hit] + 1
    correct = np.zeros(e_rec.size, dtype=bool)
    correct[hit] = t_lab[e_trig[hit]] == e_lab[hit]
    return EventMatch(trigger_event=t_event, trigger_kind=kind, event_trigger=e_trig,
                      latency_frames=lat, latency_fraction=lat / (e_off - e_on),
                      label_correct=correct)


def _ratio(num: np.ndarray, den: np.ndarray) -> np.ndarray:
    num, den = np.asarray(num, dtype=float), np.asarray(den, dtype=float)
    out = np.full(np.broadcast(num, den).shape, np.nan)
    np.divide(num, den, out=out, where=den > 0)
    return out


def _group_median(values: np.ndarray, groups: np.ndarray, n: int) -> np.ndarray:
    """Median of ``values`` per group ``0 .. n-1`` (NaN for an empty group), sorting once."""
    o = np.lexsort((values, groups))
    v = values[o]
    counts = np.bincount(groups, minlength=n)
    start = np.cumsum(counts) - counts
    out = np.full(n, np.nan)
    has = counts > 0
    lo, hi = start[has] + (counts[has] - 1) // 2, start[has] + counts[has] // 2
    out[has] = (v[lo] + v[hi]) / 2
    return out


def _table(rec_t: np.ndarray, kind: np.ndarray, rec_e: np.ndarray, match: EventMatch,
           background: np.ndarray, frame_rate: float, n: int) -> dict[str, np.ndarray]:
    """Every metric of :data:`EVENT_METRICS` per group ``0 .. n-1`` (a recording, or one
    group for the pooled numbers)."""
    count = lambda g, w=None: np.bincount(g, weights=w, minlength=n)  # noqa: E731
    n_ev, n_tr = count(rec_e), count(rec_t)
    det = count(rec_t, kind == 1)
    fa = count(rec_t, kind == 0)
    rep = count(rec_t, kind == 2)
    hit = match.event_trigger >= 0
    minutes = background / frame_rate / 60.0
    return {
        "n_events": n_ev.astype(np.int64), "n_triggers": n_tr.astype(np.int64),
        "detected": det.astype(np.int64), "missed": (n_ev - det).astype(np.int64),
        "false_alarms": fa.astype(np.int64), "repeats": rep.astype(np.int64),
        "precision": _ratio(det, det + fa), "recall": _ratio(det, n_ev),
        "f1": _ratio(2 * det, det + fa + n_ev), "repeat_fraction": _ratio(rep, n_tr),
        "background_minutes": minutes, "false_alarms_per_minute": _ratio(fa, minutes),
        "latency_fraction": _group_median(match.latency_fraction[hit], rec_e[hit], n),
        "latency_seconds": _group_median(match.latency_frames[hit] / frame_rate, rec_e[hit], n),
        "label_accuracy": _ratio(count(rec_e, match.label_correct), det),
    }


@dataclass(frozen=True, eq=False)
class EventMetrics:
    """The event metrics of triggers on whole recordings (:func:`event_metrics`).

    Attributes
    ----------
    pooled : dict of str to float or int
        Every name of :data:`EVENT_METRICS` over all recordings together (counts
        summed, medians over all detected events).
    per_recording : dict of str to ndarray, shape (R,)
        The same names, one value per recording (NaN where undefined).
    match : EventMatch
        Trigger by trigger and event by event.
    """

    pooled: dict[str, Any]
    per_recording: dict[str, np.ndarray] = field(repr=False)
    match: EventMatch = field(repr=False)

    def to_dict(self, recordings: Sequence[str] | None = None) -> dict[str, Any]:
        """JSON-ready: ``{"pooled": {...}, "per_recording": [{"recording": ..., ...}]}``,
        NaN as None; ``recordings`` names the rows (default their indices)."""
        n = len(next(iter(self.per_recording.values())))
        names = list(range(n)) if recordings is None else [str(r) for r in recordings]
        if len(names) != n:
            raise EvaluationError(f"EventMetrics.to_dict: 'recordings' must name {n} "
                                  f"recordings; got {len(names)}")

        def plain(v: Any) -> Any:
            return int(v) if isinstance(v, (int, np.integer)) else _float(v)

        rows = [{"recording": names[r], **{k: plain(self.per_recording[k][r])
                                           for k in EVENT_METRICS}} for r in range(n)]
        return {"pooled": {k: plain(self.pooled[k]) for k in EVENT_METRICS},
                "per_recording": rows}


def event_metrics(triggers: Any, events: Any, lengths: Any, frame_rate: float) -> EventMetrics:
    """Score triggers on whole recordings against their events, per recording and pooled.

    Triggers are matched to events by :func:`match_events`: the first
    trigger inside an event ``[onset, offset)`` of its recording detects it,
    later ones there are **repeats**, a trigger inside no event is a **false
    alarm**. Then, with D detected events, FA false alarms, E events:

    ==========================  =======================================================
    ``precision``               D / (D + FA); repeats are neither (they are counted on
                                their own)
    ``recall``                  D / E
    ``f1``                      2D / (2D + FA + (E - D)), the event F1
    ``repeats``                 triggers inside an event already detected
    ``repeat_fraction``         repeats / triggers
    ``background_minutes``      frames outside every event / ``frame_rate`` / 60
    ``false_alarms_per_minute`` FA / background minutes
    ``latency_fraction``        median over detected events of the fraction of the
                                event seen when it was detected,
                                ``(frame - onset + 1) / (offset - onset)``
    ``latency_seconds``         median of ``(frame - onset + 1) / frame_rate``, the
                                same in seconds
    ``label_accuracy``          share of the detected events whose detecting trigger
                                names the event's label
    ==========================  =======================================================

    A ratio with a zero denominator is NaN (no triggers: no precision; no
    events: no recall; no detection: no latency). Everything is computed with
    array operations over all triggers and events at once.

    Parameters
    ----------
    triggers : (recording, frame, label)
        Parallel integer arrays, shape (N,), or a dict with those keys, or an
        object with those attributes (a detector's ``Triggers``); the
        recording is a row ``0 .. R-1`` of ``lengths``.
    events : (recording, onset, offset, label)
        Parallel integer arrays, shape (E,), or a dict; frames, offset
        exclusive, events of one recording not overlapping.
    lengths : array_like of int, shape (R,)
        Frames of each recording.
    frame_rate : float
        Frames per second (for the minutes and the seconds).

    Returns
    -------
    EventMetrics

    Raises
    ------
    EvaluationError
        See :func:`match_events`; a frame rate that is not a positive number.

    Examples
    --------
    Two recordings at 10 frames/s. In the first, a trigger at frame 2 detects
    the event [2, 6) having seen 1 of its 4 frames, frame 4 repeats, frame 9 is
    a false alarm; the event of the second recording is missed, and its frame 0
    is a false alarm:

    >>> m = event_metrics(triggers=([0, 0, 0, 1], [2, 4, 9, 0], [1, 1, 1, 1]),
    ...                   events=([0, 1], [2, 3], [6, 5], [1, 2]),
    ...                   lengths=[10, 5], frame_rate=10.0)
    >>> {k: m.pooled[k] for k in ("detected", "missed", "false_alarms", "repeats")}
    {'detected': 1, 'missed': 1, 'false_alarms': 2, 'repeats': 1}
    >>> round(m.pooled["precision"], 4), m.pooled["recall"], round(m.pooled["f1"], 4)
    (0.3333, 0.5, 0.4)
    >>> m.pooled["latency_fraction"], m.pooled["latency_seconds"], m.pooled["label_accuracy"]
    (0.25, 0.1, 1.0)
    >>> round(m.pooled["false_alarms_per_minute"], 4)   # 2 over 9 background frames = 0.9 s
    133.3333
    >>> m.per_recording["recall"].tolist(), m.per_recording["false_alarms"].tolist()
    ([1.0, 0.0], [1, 1])
    """
    if isinstance(frame_rate, bool) or not isinstance(frame_rate, (int, float, np.integer,
                                                                   np.floating)) \
            or not math.isfinite(frame_rate) or frame_rate <= 0:
        raise EvaluationError(f"The 'frame_rate' parameter of event_metrics must be a positive "
                              f"number of frames per second; got {frame_rate!r}")
    match = match_events(triggers, events, lengths)
    R = _check_lengths(lengths, "event_metrics")
    t_rec = _columns(triggers, _TRIGGER_COLUMNS, "triggers")[0]
    e_rec, e_on, e_off, _ = _columns(events, _EVENT_COLUMNS, "events")
    background = R - np.bincount(e_rec, weights=e_off - e_on, minlength=R.size)
    rate = float(frame_rate)
    per = _table(t_rec, match.trigger_kind, e_rec, match, background, rate, R.size)
    pooled = _table(np.zeros_like(t_rec), match.trigger_kind, np.zeros_like(e_rec), match,
                    np.array([background.sum()]), rate, 1)
    return EventMetrics(pooled={k: v[0].item() for k, v in pooled.items()},
                        per_recording=per, match=match)


# ---------------------------------------------------------------------------------------
# Folds and validation
# ---------------------------------------------------------------------------------------


@dataclass(frozen=True)
class Fold:
    """One leave-one-group-out fold.

    Attributes
    ----------
    fold : int
        Fold number, ``0 .. R-1`` in sorted order of the groups.
    test_group : str or int
        The group left out.
    train : ndarray of int
        Indices of the training segments (ascending).
    test : ndarray of int
        Indices of the test segments (ascending).
    """

    fold: int
    test_group: Any
    train: np.ndarray = field(repr=False)
    test: np.ndarray = field(repr=False)

    def __repr__(self) -> str:
        return (f"Fold({self.fold}, test_group={self.test_group!r}, n_train={len(self.train)}, "
                f"n_test={len(self.test)})")


def loso_folds(groups: Any) -> list[Fold]:
    """Leave-one-group-out folds: each distinct group is the test set once.

    Parameters
    ----------
    groups : array_like, shape (N,)
        The group of every segment (subject ids, typically:
        ``segments.subject``).

    Returns
    -------
    list of Fold
        One per distinct group, in sorted order of the groups.

    Raises
    ------
    EvaluationError
        With fewer than two groups (no training set would remain).

    Examples
    --------
    >>> loso_folds(["b", "a", "b", "c"])
    [Fold(0, test_group='a', n_train=3, n_test=1), Fold(1, test_group='b', n_train=2, n_test=2), Fold(2, test_group='c', n_train=3, n_test=1)]
    """
    g = np.asarray(groups)
    if g.ndim != 1:
        raise EvaluationError(f"The 'groups' parameter of loso_folds must have shape (N,); got "
                              f"{g.shape}")
    keys, inverse = np.unique(g, return_inverse=True)
    if keys.size < 2:
        got = f"only {keys[0].item()!r}" if keys.size else "none (no segments)"
        raise EvaluationError(f"leave-one-group-out needs at least two groups; got {got}: "
                              "no fold can train on the others")
    return [Fold(j, k.item(), np.flatnonzero(inverse != j), np.flatnonzero(inverse == j))
            for j, k in enumerate(keys)]


def validate_for_evaluation(segments: Segments | str | os.PathLike[str],
                            taus: Sequence[float] = TAUS, column: str = "subject",
                            min_length: int | None = None) -> list[Fold]:
    """Check, before any training, that ``segments`` can be evaluated at ``taus``.

    Checks, each a clear :class:`EvaluationError` (or, for the file,
    :class:`~predictors.segments.InvalidSegmentsError`):

    - a path is loaded and checked as a segments file (missing or mis-shaped
      keys, NaN channels or NaN inside a segment, bad labels);
    - ``taus`` are fractions in (0, 1], strictly increasing;
    - there are at least two groups in ``column`` (no fold is possible with one);
    - there are at least two classes, and every class is present in every
      fold's training set;
    - every segment is long enough for the smallest τ: ``τ_min · L >= 1``, so
      that each prefix holds at least one frame of its own rather than being
      clamped (``min_length``, default ``ceil(1 / τ_min)``; pass 1 to accept
      clamping).

    Parameters
    ----------
    segments : Segments or path-like
    taus : sequence of float
    column : str
        The grouping column of the folds (see :meth:`Segments.groups`).
    min_length : int or None
        Shortest admissible segment.

    Returns
    -------
    list of Fold
        The folds (:func:`loso_folds` on ``column``).
    """
    if not isinstance(segments, Segments):
        if isinstance(segments, (str, os.PathLike)):
            segments = Segments.load(Path(segments))
        else:
            raise EvaluationError(f"The 'segments' parameter of validate_for_evaluation must be "
                                  f"a Segments or a path; got {type(segments).__name__}")
    t = _check_taus(taus, "validate_for_evaluation")
    if column not in ("subject", "trial", "y", "instrument"):
        raise EvaluationError(f"The 'column' parameter of validate_for_evaluation must be one of "
                              f"['subject', 'trial', 'y', 'instrument']; got {column!r}")
    if len(segments) == 0:
        raise EvaluationError("validate_for_evaluation: the segments are empty (N = 0)")
    classes = segments.classes
    if classes.size < 2:
        raise EvaluationError(f"evaluation needs at least two classes in 'y'; got only "
                              f"{classes.tolist()} ({len(segments)} segments)")
    if classes[-1] != classes.size - 1:  # label k is frame[k]: a gap is a class never seen
        raise EvaluationError(f"the labels in 'y' must be 0..K-1 for the K={classes.size} "
                              f"classes present; got {classes[:10].tolist()}")
    folds = loso_folds(getattr(segments, column))
    for f in folds:
        missing = sorted(set(classes.tolist()) - set(np.unique(segments.y[f.train]).tolist()))
        if missing:
            raise EvaluationError(
                f"the training set of fold {f.fold} (leaving out {column} {f.test_group!r}) "
                f"lacks class(es) {missing}: only {column} {f.test_group!r} has them, so no "
                f"model trained without it can predict them")
    need = int(math.ceil(1.0 / t[0] - _EPS)) if min_length is None else int(min_length)
    if need < 1:
        raise EvaluationError(f"The 'min_length' parameter of validate_for_evaluation must be "
                              f">= 1; got {min_length!r}")
    short = np.flatnonzero(segments.lengths < need)
    if short.size:
        raise EvaluationError(
            f"{short.size} segment(s) are shorter than the smallest tau allows: tau={t[0]:g} "
            f"needs L >= {need} frames for tau*L >= 1, but segment(s) {short[:10].tolist()} "
            f"have lengths {segments.lengths[short[:10]].tolist()}; drop them "
            f"(segments.subset(segments.lengths >= {need})) or pass min_length=1 to accept "
            f"prefixes clamped to one frame")
    return folds


# ---------------------------------------------------------------------------------------
# Cross-validation
# ---------------------------------------------------------------------------------------


@dataclass(frozen=True)
class FoldResult:
    """What one fold produced: a plain record that pickles and converts to JSON.

    Attributes
    ----------
    fold : int
    test_group : str or int
    test_index : ndarray of int, shape (N_test,)
        Indices of the test segments in the evaluated set.
    y_true : ndarray of int, shape (N_test,)
    predictions : ndarray of int, shape (N_test, n_taus)
    scores : ndarray of float or None
        ``(N_test, n_taus)`` or ``(N_test, n_taus, K)`` when the model has
        ``scores``.
    metrics : dict
        :func:`fold_metrics` of the fold.
    chance : dict
        :func:`chance_metrics` per strategy, from the fold's training labels.
    """

    fold: int
    test_group: Any
    test_index: np.ndarray = field(repr=False)
    y_true: np.ndarray = field(repr=False)
    predictions: np.ndarray = field(repr=False)
    scores: np.ndarray | None = field(repr=False)
    metrics: dict[str, Any] = field(repr=False)
    chance: dict[str, Any] = field(repr=False)

    def __repr__(self) -> str:
        f1 = self.metrics["f1"]
        return (f"FoldResult({self.fold}, test_group={self.test_group!r}, "
                f"n_test={len(self.y_true)}, f1@last={f1[-1]}, pof={self.metrics['pof']}, "
                f"poc={self.metrics['poc']})")

    def to_dict(self, predictions: bool = True) -> dict[str, Any]:
        """A JSON-ready dict (NaN becomes None)."""
        out: dict[str, Any] = {"fold": self.fold, "test_group": _plain(self.test_group),
                               "n_test": int(len(self.y_true)), "metrics": self.metrics,
                               "chance": self.chance}
        if predictions:
            out["test_index"] = self.test_index.tolist()
            out["y_true"] = self.y_true.tolist()
            out["predictions"] = self.predictions.tolist()
            if self.scores is not None:
                out["scores"] = [_floats(row) if np.ndim(row) == 1 else
                                 [_floats(r) for r in row] for row in self.scores]
        return out


def _plain(v: Any) -> Any:
    return v.item() if isinstance(v, np.generic) else v


@dataclass(frozen=True)
class CVResult:
    """All folds of one cross-validation, with their summary.

    Attributes
    ----------
    taus : tuple of float
    column : str
        The grouping column of the folds.
    folds : tuple of FoldResult
    """

    taus: tuple[float, ...]
    column: str
    folds: tuple[FoldResult, ...]

    def summary(self) -> dict[str, Any]:
        """:func:`summarize` of the folds."""
        return summarize(self.folds)

    def predictions(self, n: int | None = None) -> np.ndarray:
        """Predictions of every segment in the evaluated set's order, ``(N, n_taus)``."""
        n = n if n is not None else sum(len(f.test_index) for f in self.folds)
        out = np.full((n, len(self.taus)), -1, dtype=np.int64)
        for f in self.folds:
            out[f.test_index] = f.predictions
        return out

    def f1_matrix(self) -> np.ndarray:
        """F1 per fold and τ, shape ``(R, n_taus)`` (NaN where undefined)."""
        return np.array([[np.nan if v is None else v for v in f.metrics["f1"]]
                         for f in self.folds], dtype=float)

    def to_dict(self, predictions: bool = True) -> dict[str, Any]:
        """JSON-ready: ``taus``, ``column``, ``summary`` and ``folds``."""
        return {"taus": list(self.taus), "column": self.column, "summary": self.summary(),
                "folds": [f.to_dict(predictions) for f in self.folds]}


def mean_se(values: Any, axis: int = 0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Mean and standard error over ``axis``, leaving NaN out.

    SE is the sample standard deviation (``ddof=1``) over ``sqrt(n)``, with n
    the count of non-NaN values; NaN where n < 2 (for SE) or n = 0 (mean).

    Returns
    -------
    mean, se, n : ndarray
    """
    a = np.asarray(values, dtype=float)
    ok = ~np.isnan(a)
    n = ok.sum(axis=axis)
    total = np.where(ok, a, 0.0).sum(axis=axis)
    with np.errstate(invalid="ignore", divide="ignore"):
        mean = np.where(n > 0, total / np.maximum(n, 1), np.nan)
        dev = np.where(ok, a - np.expand_dims(mean, axis), 0.0)
        var = (dev ** 2).sum(axis=axis) / np.maximum(n - 1, 1)
        se = np.where(n > 1, np.sqrt(var) / np.sqrt(np.maximum(n, 1)), np.nan)
    return mean, se, n


def _ms(values: Any) -> dict[str, Any]:
    mean, se, n = mean_se(values)
    if np.ndim(mean) == 0:
        return {"mean": _float(mean), "se": _float(se), "n_folds": int(n)}
    return {"mean": _floats(mean), "se": _floats(se), "n_folds": [int(x) for x in n]}


def summarize(folds: Sequence[FoldResult]) -> dict[str, Any]:
    """Mean and standard error over folds of every metric, plus pooled PoF/PoC.

    The paper's figures show the mean over folds with one standard error;
    PoF and PoC are first averaged over each fold's test segments (both
    classes). ``pooled`` averages PoF and PoC over all segments of all folds
    instead (the paper's "average over all examples").

    Returns
    -------
    dict
        ``f1``, ``accuracy``, ``hm_at_taus``: ``{"mean": [...], "se": [...],
        "n_folds": [...]}``; ``pof``, ``poc``, ``early_accuracy``,
        ``earliness``, ``early_hm``: ``{"mean": x, "se": x, "n_folds": n}``;
        ``pooled``: ``{"pof": x, "poc": x}``; ``chance``: the same summary
        for every chance strategy; ``n_folds``.
    """
    if not folds:
        raise EvaluationError("summarize needs at least one fold; got none")

    def col(key: str) -> np.ndarray:
        return np.array([[np.nan if v is None else v for v in f.metrics[key]] for f in folds],
                        dtype=float)

    def scalar(get: Callable[[dict[str, Any]], Any], src: str = "metrics",
               strategy: str | None = None) -> np.ndarray:
        vals = []
        for f in folds:
            d = f.metrics if src == "metrics" else f.chance[strategy]
            v = get(d)
            vals.append(np.nan if v is None else v)
        return np.array(vals, dtype=float)

    out: dict[str, Any] = {
        "n_folds": len(folds),
        "f1": _ms(col("f1")), "accuracy": _ms(col("accuracy")),
        "hm_at_taus": _ms(col("hm_at_taus")),
        "pof": _ms(scalar(lambda d: d["pof"])), "poc": _ms(scalar(lambda d: d["poc"])),
        "early_accuracy": _ms(scalar(lambda d: d["early"]["accuracy"])),
        "earliness": _ms(scalar(lambda d: d["early"]["earliness"])),
        "early_hm": _ms(scalar(lambda d: d["early"]["hm"])),
    }
    n = np.array([f.metrics["n"] for f in folds], dtype=float)
    pof = scalar(lambda d: d["pof"])
    poc = scalar(lambda d: d["poc"])
    ok = ~np.isnan(pof)
    out["pooled"] = {"pof": _float((pof[ok] * n[ok]).sum() / n[ok].sum()) if ok.any() else None,
                     "poc": _float((poc[ok] * n[ok]).sum() / n[ok].sum()) if ok.any() else None}
    chance: dict[str, Any] = {}
    for strategy in folds[0].chance:
        rows = np.array([[np.nan if v is None else v for v in f.chance[strategy]["f1"]]
                         for f in folds], dtype=float)
        acc = np.array([[np.nan if v is None else v for v in f.chance[strategy]["accuracy"]]
                        for f in folds], dtype=float)
        chance[strategy] = {
            "f1": _ms(rows), "accuracy": _ms(acc),
            "pof": _ms(scalar(lambda d: d["pof"], "chance", strategy)),
            "poc": _ms(scalar(lambda d: d["poc"], "chance", strategy)),
        }
    out["chance"] = chance
    return out


#: The chance baselines every fold reports (see :func:`chance_metrics`).
CHANCE_STRATEGIES = ("stratified", "uniform", "majority")


def _is_model(obj: Any) -> bool:
    # A model instance with clone(); a class is a factory even though it has these attributes.
    return not isinstance(obj, type) and hasattr(obj, "fit") and hasattr(obj, "clone")


def _new_model(make_model: Any) -> Any:
    if _is_model(make_model):
        return make_model.clone()
    if callable(make_model):
        return make_model()
    raise EvaluationError(f"The 'make_model' parameter of cross_validate must be a callable "
                          f"returning a model, or a model with clone(); got "
                          f"{type(make_model).__name__}")


def _check_model_output(pred: Any, n: int, n_taus: int, classes: np.ndarray, name: str,
                        fold: int, model: Any) -> np.ndarray:
    arr = np.asarray(pred)
    owner = f"{type(model).__name__}.{name} (fold {fold})"
    if arr.shape != (n, n_taus):
        raise EvaluationError(f"{owner} must return labels of shape (N_test={n}, "
                              f"n_taus={n_taus}); got shape {arr.shape}")
    if arr.dtype.kind == "f":
        if not np.all(np.isfinite(arr)) or (arr != np.round(arr)).any():
            raise EvaluationError(f"{owner} must return integer class labels; got non-integer "
                                  f"floats")
    elif arr.dtype.kind not in "iub":
        raise EvaluationError(f"{owner} must return integer class labels; got dtype {arr.dtype}")
    arr = arr.astype(np.int64)
    unknown = sorted(set(np.unique(arr).tolist()) - set(classes.tolist()))
    if unknown:
        raise EvaluationError(f"{owner} returned labels {unknown} that are not classes of the "
                              f"segments ({classes.tolist()})")
    return arr


def _run_one_fold(shared: tuple[Any, Segments, tuple[float, ...], int, np.ndarray],
                  fold: Fold) -> FoldResult:
    make_model, segments, taus, consistency, classes = shared
    train = segments.subset(fold.train)
    test = segments.subset(fold.test)
    model = _new_model(make_model)
    model.fit(train)
    pred = _check_model_output(model.predict(test, taus), len(test), len(taus), classes,
                               "predict", fold.fold, model)
    scores = None
    if hasattr(model, "scores") and callable(model.scores):
        scores = np.asarray(model.scores(test, taus), dtype=float)
        if scores.shape[:2] != (len(test), len(taus)):
            raise EvaluationError(f"{type(model).__name__}.scores (fold {fold.fold}) must "
                                  f"return shape (N_test={len(test)}, n_taus={len(taus)}, ...); "
                                  f"got {scores.shape}")
    metrics = fold_metrics(test.y, pred, taus, consistency=consistency)
    chance = {s: chance_metrics(test.y, train.y, taus, strategy=s) for s in CHANCE_STRATEGIES}
    return FoldResult(fold=fold.fold, test_group=_plain(fold.test_group),
                      test_index=np.asarray(fold.test), y_true=np.asarray(test.y),
                      predictions=pred, scores=scores, metrics=metrics, chance=chance)


def cross_validate(make_model: Any, segments: Segments | str | os.PathLike[str],
                   taus: Sequence[float] = TAUS, *, column: str = "subject",
                   n_jobs: int | None = 1, backend: str = "joblib", scheduler: Any = None,
                   progress: Any = None, min_length: int | None = None,
                   consistency: int = 2) -> CVResult:
    """Leave-one-group-out cross-validation of an early predictor.

    Every fold gets a fresh model (``make_model()``, or ``make_model.clone()``
    for a model with ``clone``), fits it on the training groups only and asks
    it for a label at every τ of every test segment.

    The model protocol:

    - ``fit(train: Segments) -> Any``;
    - ``predict(test: Segments, taus) -> (N_test, n_taus)`` integer labels,
      the prediction from the first ``ceil(τ·L)`` frames (use
      :func:`predictions_at_taus` on per-frame output);
    - optionally ``scores(test, taus) -> (N_test, n_taus[, K])``, kept in the
      fold records.

    Parameters
    ----------
    make_model : callable or model with ``clone``
        Must pickle for process or Dask backends (a module-level class or
        function, or :func:`functools.partial` of one).
    segments : Segments or path-like
    taus : sequence of float
    column : str
        Grouping column of the folds (``'subject'``: LOSO).
    n_jobs, backend, scheduler
        See :func:`predictors.parallel.run_folds`.
    progress : bool or callable or None
        ``True`` for a progress bar, or ``progress(done, total)``.
    min_length : int or None
        See :func:`validate_for_evaluation`.
    consistency : int
        The stopping rule of :func:`early_decision`.

    Returns
    -------
    CVResult
        Fold records in fold order, identical whatever the backend for a
        deterministic model.

    Raises
    ------
    EvaluationError, InvalidSegmentsError
        From :func:`validate_for_evaluation`, before any model is built; or
        when a model returns something that is not a label per segment and τ.

    Examples
    --------
    >>> import numpy as np
    >>> from predictors.segments import Segments
    >>> class FirstFrameSign:
    ...     def fit(self, train):
    ...         return self
    ...     def predict(self, test, taus):
    ...         per_frame = (np.nan_to_num(test.X[:, :, 0]) > 0).astype(int)
    ...         return predictions_at_taus(per_frame, test.lengths, taus)
    >>> X = np.full((4, 10, 1), np.nan, dtype=np.float32)
    >>> X[:, :10, 0] = [[1.0], [-1.0], [1.0], [-1.0]]
    >>> seg = Segments(X=X, lengths=[10] * 4, y=[1, 0, 1, 0], subject=["a", "a", "b", "b"],
    ...                trial=[0] * 4, instrument=["x", "", "x", ""], channels=["c"],
    ...                sensors=["s"], frame_rate=20.0)
    >>> result = cross_validate(FirstFrameSign, seg)
    >>> result.summary()["f1"]["mean"][0], result.summary()["pof"]["mean"]
    (1.0, 0.1)
    """
    if backend not in BACKENDS:
        raise EvaluationError(f"The 'backend' parameter of cross_validate must be one of "
                              f"{list(BACKENDS)}; got {backend!r}")
    if not _is_model(make_model) and not callable(make_model):
        raise EvaluationError(f"The 'make_model' parameter of cross_validate must be a callable "
                              f"returning a model, or a model with clone(); got "
                              f"{type(make_model).__name__}")
    if isinstance(segments, (str, os.PathLike)):
        segments = Segments.load(Path(segments))
    folds = validate_for_evaluation(segments, taus, column=column, min_length=min_length)
    t = tuple(float(x) for x in taus)
    shared = (make_model, segments, t, int(consistency), segments.classes)
    results = run_folds(_run_one_fold, folds, backend=backend, n_jobs=n_jobs,
                        scheduler=scheduler, shared=shared, progress=progress,
                        label=f"{len(folds)} folds")
    return CVResult(taus=t, column=column, folds=tuple(results))


class NearestCentroid:
    """A small, deterministic early classifier that follows the model protocol.

    For tests, docs and as a floor to beat: each class is represented by the
    mean of all valid training frames of its segments (per channel); at frame
    t a segment is assigned the class whose centroid is nearest (Euclidean)
    to the running mean of its frames ``0..t`` — causal, so the prediction at
    τ uses the first ``ceil(τL)`` frames only.

    Parameters
    ----------
    channels : sequence of str or None
        Channels to use (all when None).

    Attributes
    ----------
    centroids_ : ndarray, shape (K, C)
    classes_ : ndarray of int, shape (K,)
    train_groups_ : tuple
        The subjects it was fitted on (to check that folds do not leak).
    """

    def __init__(self, channels: Sequence[str] | None = None) -> None:
        self.channels = channels

    def get_params(self) -> dict[str, Any]:
        """Constructor parameters, verbatim."""
        return {"channels": self.channels}

    def clone(self) -> NearestCentroid:
        """A new, unfitted model with the same parameters."""
        return type(self)(**self.get_params())

    def _x(self, seg: Segments) -> np.ndarray:
        return (seg.select_channels(list(self.channels)) if self.channels else seg).X

    def fit(self, train: Segments) -> NearestCentroid:
        """Class centroids from the valid frames of ``train``."""
        x = self._x(train).astype(np.float64)
        valid = train.valid
        self.classes_ = train.classes
        self.centroids_ = np.stack([x[valid & (train.y == k)[:, None]].mean(axis=0)
                                    for k in self.classes_])
        self.train_groups_ = tuple(np.unique(train.subject).tolist())
        return self

    def per_frame(self, test: Segments) -> np.ndarray:
        """Label at every frame, shape ``(N, L_max)`` (-1 in the padding)."""
        if not hasattr(self, "centroids_"):
            from evidence.exceptions import NotFittedError
            raise NotFittedError("NearestCentroid.per_frame: call fit(train) first")
        x = np.nan_to_num(self._x(test).astype(np.float64))
        running = np.cumsum(x, axis=1) / np.arange(1, x.shape[1] + 1)[None, :, None]
        d = ((running[:, :, None, :] - self.centroids_[None, None]) ** 2).sum(-1)
        labels = self.classes_[np.argmin(d, axis=-1)]
        return np.where(test.valid, labels, -1)

    def predict(self, test: Segments, taus: Sequence[float] = TAUS) -> np.ndarray:
        """Labels at every τ, shape ``(N_test, n_taus)``."""
        return predictions_at_taus(self.per_frame(test), test.lengths, taus)

    def __repr__(self) -> str:
        return f"NearestCentroid(channels={self.channels!r})"
