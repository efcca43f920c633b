"""Causal prefix statistics, and evidence sources that classify them.

The feature map
---------------
At frame index ``i`` of a sequence (``t`` frames seen so far) the statistics of
channel ``c`` summarise the frames seen among ``0 .. i`` only:

========  ===========================================================
``mean``  running mean
``std``   running (population) standard deviation
``min``   running minimum
``max``   running maximum
``delta`` last value minus first value
========  ===========================================================

so the value at frame ``i`` computed from the sequence truncated after frame
``i`` equals the one computed from the whole sequence (causal by
construction). The feature vector of a frame is these five statistics for
every channel, statistic-major: ``[mean_0 .. mean_{C-1}, std_0 .., min_0 ..,
max_0 .., delta_0 ..]`` (``5·C`` values).

Frames that are entirely non-finite (NaN padding after a segment's end, a
sensor that delivered nothing), frames at or after ``lengths`` and masked
frames are left out: the statistics of such a frame are those of the last
frame that was seen (NaN before the first seen frame). A frame that is not
left out but has only *some* channels non-finite is an error, as everywhere in
:mod:`predictors` (bridge gaps first, :mod:`predictors.preprocess`).

The running variance is computed on deviations from the first seen value
(``Σ(x - x_first)``, ``Σ(x - x_first)²``), which keeps ``E[d²] - E[d]²`` well
conditioned for channels with a large offset. The batch pass
(:func:`prefix_statistics`) and the streaming accumulator
(:class:`RunningPrefixStats`) do the same floating-point operations in the
same order, so they agree bit for bit.

The sources
-----------
:class:`PrefixSequenceSource` is the base of the sequence sources that
classify the prefix statistics of the frames seen so far (plus ``log t`` when
``time_feature``): :class:`PrefixStatsSource` (logistic regression, gradient
boosting or the evidential k-NN) and :class:`predictors.eknn_source.EKNNSource`
(the evidential k-NN with its own parameters). See ``docs/sources.md``,
"Prefix-statistics sources", for the training samples, the masses and the
files.

Examples
--------
>>> import numpy as np
>>> x = np.array([[1.0], [3.0], [2.0], [np.nan]])
>>> f = prefix_statistics(x)
>>> f.shape
(4, 5)
>>> f[2].tolist()            # mean, std, min, max, last - first after 3 frames
[2.0, 0.816496580927726, 1.0, 3.0, 1.0]
>>> bool(np.array_equal(f[3], f[2]))   # a missing frame holds the statistics
True
>>> prefix_statistics(x, mask=np.array([False, True, False, False]))[2].tolist()
[1.5, 0.5, 1.0, 2.0, 1.0]
"""

from __future__ import annotations

import math
import numbers
import os
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from evidence import Frame, Mass
from evidence.exceptions import NotFittedError
from predictors._files import file_pair, read_arrays, read_config, write_pair
from predictors.exceptions import PredictorError, _FileError
from predictors.preprocess import _fit_lengths
from evidence.sources import EvidenceSource, FusionState, as_mask

__all__ = ["STATISTICS", "MODELS", "prefix_statistics", "feature_names", "seen_counts",
           "RunningPrefixStats", "TreeEnsemble", "PrefixSequenceSource", "PrefixStatsSource",
           "evaluate_together",
           "PrefixStatsError", "PrefixStatsFileError"]

#: The statistics per channel, in feature order.
STATISTICS = ("mean", "std", "min", "max", "delta")
#: The classifiers of :class:`PrefixStatsSource`.
MODELS = ("logistic", "boosting", "eknn")
#: The default τ positions of the training samples (those of the evaluation).
DEFAULT_TAUS = tuple(round(0.1 * k, 1) for k in range(1, 11))

_FORMAT = "earlyturn.predictors.prefix_stats"
_FORMAT_VERSION = 1
_FILE_STEM = "prefix_stats"
_CHUNK = 1 << 19          # input values (frames × channels) per block of the batch pass
_TREE_CHUNK = 1 << 20     # (sample, tree) pairs per block of the tree traversal
#: Source classes that :meth:`PrefixSequenceSource.load` may build (no other names are read).
_SOURCE_CLASSES = {"PrefixStatsSource": "predictors.prefix_stats",
                   "EKNNSource": "predictors.eknn_source"}


class PrefixStatsError(PredictorError):
    """Input that the prefix statistics (or a source built on them) cannot be used with."""


class PrefixStatsFileError(_FileError, PrefixStatsError):
    """A saved prefix-statistics source is unreadable, corrupted or inconsistent.

    ``PrefixStatsFileError(path, message)``.

    Attributes
    ----------
    path : str
        The offending file.
    """


# ---------------------------------------------------------------------------
# the feature map
# ---------------------------------------------------------------------------

def feature_names(channels: Any, time_feature: bool = False) -> list[str]:
    """Names of the ``5·C`` features (plus ``'log_t'``), e.g. ``'myo.emg_1:mean'``.

    >>> feature_names(["a", "b"])[:3]
    ['a:mean', 'b:mean', 'a:std']
    >>> feature_names(["a"], time_feature=True)[-1]
    'log_t'
    """
    chans = [str(c) for c in channels]
    names = [f"{c}:{s}" for s in STATISTICS for c in chans]
    return names + ["log_t"] if time_feature else names


def _seen(x: np.ndarray, owner: str, exclude: np.ndarray | None = None,
          param: str = "x") -> np.ndarray:
    """Frames (all but the last axis) that count: every channel finite and not excluded.

    A frame that is not excluded and has some but not all channels finite is an error.
    """
    finite = np.isfinite(x)
    seen = finite.all(axis=-1)
    partial = finite.any(axis=-1) & ~seen
    if exclude is not None:
        seen &= ~exclude
        partial &= ~exclude
    if partial.any():
        where = tuple(int(v) for v in np.argwhere(partial)[0])
        raise PrefixStatsError(f"The {param!r} argument of {owner} has a frame with only some "
                               f"channels finite at index {where}; expected every channel of a "
                               f"frame finite, or all of them missing (bridge gaps first, see "
                               f"predictors.preprocess).")
    return seen


def _as_input(x: Any, owner: str, param: str = "x") -> np.ndarray:
    try:
        x = np.asarray(x, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise PrefixStatsError(f"The {param!r} argument of {owner} must be a numeric array of "
                               f"shape (*lead, T, C); got {type(x).__name__} ({exc}).") from None
    if x.ndim < 2:
        raise PrefixStatsError(f"The {param!r} argument of {owner} must have shape (*lead, T, C); "
                               f"got shape {x.shape} instead.")
    return x


def _excluded(x: np.ndarray, lengths: Any, mask: Any, owner: str) -> np.ndarray | None:
    """Frames left out by ``lengths`` (at or after) or ``mask`` (True), ``(*lead, T)`` or None."""
    lead_t = x.shape[:-1]
    out = None
    if lengths is not None:
        lengths = np.asarray(lengths)
        if lengths.shape != x.shape[:-2] or not np.issubdtype(lengths.dtype, np.integer):
            raise PrefixStatsError(f"The 'lengths' argument of {owner} must be integers of shape "
                                   f"{x.shape[:-2]}; got {lengths.dtype} of shape "
                                   f"{lengths.shape} instead.")
        out = np.arange(x.shape[-2]) >= lengths[..., None]
    if mask is not None:
        m = as_mask(mask, lead_t, owner)
        out = m if out is None else out | m
    return out


def seen_counts(x: Any, lengths: Any = None, *, mask: Any = None) -> np.ndarray:
    """Frames seen so far at every frame, ``(*lead, T)`` int (left-out frames do not count)."""
    owner = "predictors.prefix_stats.seen_counts"
    x = _as_input(x, owner)
    seen = _seen(x, owner, _excluded(x, lengths, mask, owner))
    return np.cumsum(seen, axis=-1)


def _finish(n: np.ndarray, first: np.ndarray, last: np.ndarray, s1: np.ndarray,
            s2: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    """The ``5·C`` statistics from the running sums; NaN where ``n == 0``.

    Shared by the batch pass and the streaming accumulator, so that both do the
    same operations: ``n`` has shape ``S``, the others ``S + (C,)``.
    """
    with np.errstate(invalid="ignore", divide="ignore"):
        nn = n[..., None].astype(np.float64)
        m1 = s1 / nn
        var = np.maximum(s2 / nn - m1 * m1, 0.0)
    mean = first + m1
    std = np.sqrt(var)
    delta = last - first
    out = np.concatenate([mean, std, lo, hi, delta], axis=-1)
    none = n == 0
    if none.any():
        out[none] = np.nan
    return out


def _batch_stats(x: np.ndarray, seen: np.ndarray) -> np.ndarray:
    """Running statistics ``(*lead, T, 5C)`` of ``x`` ``(*lead, T, C)`` over the ``seen`` frames."""
    T = x.shape[-2]
    n = np.cumsum(seen, axis=-1)                          # (*lead, T)
    w = seen[..., None]
    xz = np.where(w, x, 0.0)                              # no arithmetic on non-finite values
    first_idx = np.argmax(seen, axis=-1)                  # 0 when nothing is seen
    first = np.take_along_axis(xz, first_idx[..., None, None], axis=-2)  # (*lead, 1, C)
    d = np.where(w, xz - first, 0.0)
    s1 = np.cumsum(d, axis=-2)
    s2 = np.cumsum(d * d, axis=-2)
    lo = np.minimum.accumulate(np.where(w, xz, np.inf), axis=-2)
    hi = np.maximum.accumulate(np.where(w, xz, -np.inf), axis=-2)
    idx = np.where(seen, np.arange(T), -1)
    last_idx = np.maximum.accumulate(idx, axis=-1)
    last = np.take_along_axis(xz, np.maximum(last_idx, 0)[..., None], axis=-2)
    return _finish(n, np.broadcast_to(first, x.shape), last, s1, s2, lo, hi)


def prefix_statistics(x: Any, lengths: Any = None, *, mask: Any = None) -> np.ndarray:
    """The five running statistics of every channel at every frame.

    Parameters
    ----------
    x : array_like, shape ``(*lead, T, C)``
        Sequences; entirely non-finite frames are missing.
    lengths : array_like of int, shape ``lead``, optional
        Valid frames per sequence; frames from ``lengths`` on are left out
        whatever they hold.
    mask : array_like of bool, broadcastable to ``(*lead, T)``, optional
        True = dropped: the frame is left out, exactly as if it had not been
        recorded.

    Returns
    -------
    ndarray, shape ``(*lead, T, 5·C)``, float64
        Statistic-major features (see the module docstring); NaN before the
        first seen frame.
    """
    owner = "predictors.prefix_stats.prefix_statistics"
    x = _as_input(x, owner)
    seen = _seen(x, owner, _excluded(x, lengths, mask, owner))
    return _batch_stats(x, seen)


class RunningPrefixStats:
    """The prefix statistics one frame at a time (the streaming twin of :func:`prefix_statistics`).

    Keeps, per batch position, the count of frames seen, the first and last
    seen value, the sums of the deviations from the first value and of their
    squares, and the running minimum and maximum.

    Parameters
    ----------
    lead : tuple of int
        Batch shape of the stream.
    n_channels : int
        Channels per frame, ``C``.

    Examples
    --------
    >>> import numpy as np
    >>> x = np.array([[1.0], [3.0], [np.nan], [2.0]])
    >>> run = RunningPrefixStats((), 1)
    >>> rows = [run.update(x[t], np.isfinite(x[t]).all()) for t in range(4)]
    >>> bool(np.array_equal(np.stack(rows), prefix_statistics(x)))
    True
    """

    __slots__ = ("lead", "n", "first", "last", "s1", "s2", "lo", "hi")

    def __init__(self, lead: tuple[int, ...], n_channels: int) -> None:
        self.lead = tuple(int(i) for i in lead)
        shape = self.lead + (int(n_channels),)
        self.n = np.zeros(self.lead, dtype=np.int64)
        self.first = np.zeros(shape)
        self.last = np.zeros(shape)
        self.s1 = np.zeros(shape)
        self.s2 = np.zeros(shape)
        self.lo = np.full(shape, np.inf)
        self.hi = np.full(shape, -np.inf)

    def update(self, x: np.ndarray, seen: np.ndarray) -> np.ndarray:
        """Add frame ``x`` ``(*lead, C)`` where ``seen`` ``(*lead,)``; the statistics ``(*lead, 5C)``."""
        w = np.asarray(seen, dtype=bool)[..., None]
        xz = np.where(w, x, 0.0)
        self.first = np.where(w & (self.n == 0)[..., None], xz, self.first)
        d = np.where(w, xz - self.first, 0.0)
        self.s1 = self.s1 + d
        self.s2 = self.s2 + d * d
        self.lo = np.minimum(self.lo, np.where(w, xz, np.inf))
        self.hi = np.maximum(self.hi, np.where(w, xz, -np.inf))
        self.last = np.where(w, xz, self.last)
        self.n = self.n + w[..., 0]
        return _finish(self.n, self.first, self.last, self.s1, self.s2, self.lo, self.hi)


# ---------------------------------------------------------------------------
# parameter checks: messages name the parameter, the owner, what was expected, what came
# ---------------------------------------------------------------------------

def _bad(owner: str, param: str, expected: str, got: Any,
         exc: type[Exception] = ValueError) -> Exception:
    return exc(f"The {param!r} parameter of {owner} must be {expected}. Got {got!r} instead.")


def _is_int(v: Any) -> bool:
    return isinstance(v, numbers.Integral) and not isinstance(v, bool)


def _is_real(v: Any) -> bool:
    return isinstance(v, numbers.Real) and not isinstance(v, bool)


def _check_pos_int(owner: str, param: str, v: Any) -> None:
    if not _is_int(v):
        raise _bad(owner, param, "a positive int", v, TypeError)
    if v < 1:
        raise _bad(owner, param, "a positive int", v)


def _check_pos_real(owner: str, param: str, v: Any) -> None:
    if not _is_real(v):
        raise _bad(owner, param, "a positive float", v, TypeError)
    if not (math.isfinite(v) and v > 0):
        raise _bad(owner, param, "a positive finite float", v)


def _softmax(z: np.ndarray) -> np.ndarray:
    e = np.exp(z - z.max(axis=-1, keepdims=True))
    return e / e.sum(axis=-1, keepdims=True)


def _expit(z: np.ndarray) -> np.ndarray:
    from scipy.special import expit
    return expit(z)


def _two_class(p1: np.ndarray) -> np.ndarray:
    out = np.empty(p1.shape + (2,))
    out[..., 1] = p1
    out[..., 0] = 1.0 - p1
    return out


def _bayesian(p: np.ndarray, n: int) -> np.ndarray:
    """Probabilities ``(M, n)`` as Bayesian mass values ``(M, 2**n)`` (bit k <-> class k)."""
    out = np.zeros(p.shape[:-1] + (1 << n,))
    out[..., 1 << np.arange(n)] = p
    return out


def _scatter(p: np.ndarray, classes: np.ndarray, n: int) -> np.ndarray:
    """Probabilities over the model's ``classes`` ``(M, len(classes))`` as ``(M, n)`` (0 elsewhere)."""
    if len(classes) == n:
        return p
    out = np.zeros(p.shape[:-1] + (n,))
    out[..., classes] = p
    return out


def _array(arrays: Any, key: str, path: Path, dtype: Any, shape: tuple[int | None, ...]) -> np.ndarray:
    """``arrays[key]`` as ``dtype``, checked against ``shape`` (None = any length)."""
    if key not in arrays:
        raise PrefixStatsFileError(path, f"the array {key!r} is missing")
    a = np.asarray(arrays[key])
    if a.ndim != len(shape) or any(s is not None and s != g for s, g in zip(shape, a.shape)):
        raise PrefixStatsFileError(path, f"the array {key!r} has shape {a.shape}; expected {shape} "
                                   "(None: any length)")
    try:
        a = a.astype(dtype, casting="same_kind" if np.dtype(dtype).kind == "f" else "unsafe")
    except TypeError:
        raise PrefixStatsFileError(path, f"the array {key!r} has dtype {a.dtype}, expected "
                                   f"{np.dtype(dtype)}") from None
    if a.dtype.kind == "f" and not np.isfinite(a).all() and key not in ("trees.threshold",):
        raise PrefixStatsFileError(path, f"the array {key!r} holds non-finite values")
    return a


# ---------------------------------------------------------------------------
# the classifiers behind the sources (one small class each, plain arrays inside)
# ---------------------------------------------------------------------------

class _Logistic:
    """Multinomial (binary: logistic) regression, predicted from ``coef``/``intercept``."""

    kind = "logistic"

    def __init__(self, coef: np.ndarray, intercept: np.ndarray, classes: np.ndarray) -> None:
        self.coef = coef            # (1 or K', F)
        self.intercept = intercept  # (1 or K',)
        self.classes = classes      # (K',) labels of the frame, increasing

    @classmethod
    def fit(cls, Z: np.ndarray, y: np.ndarray, w: np.ndarray, mult: np.ndarray, *, C: float,
            max_iter: int) -> _Logistic:
        from sklearn.linear_model import LogisticRegression
        clf = LogisticRegression(C=C, max_iter=max_iter).fit(Z, y, sample_weight=w)
        return cls(np.array(clf.coef_, dtype=np.float64), np.array(clf.intercept_, dtype=np.float64),
                   np.asarray(clf.classes_, dtype=np.int64))

    def proba(self, Z: np.ndarray, n: int) -> np.ndarray:
        z = Z @ self.coef.T + self.intercept
        p = _two_class(_expit(z[:, 0])) if self.coef.shape[0] == 1 else _softmax(z)
        return _scatter(p, self.classes, n)

    def masses(self, Z: np.ndarray, n: int) -> np.ndarray:
        return _bayesian(self.proba(Z, n), n)

    def to_files(self) -> tuple[dict[str, Any], dict[str, np.ndarray]]:
        return {}, {"coef": self.coef, "intercept": self.intercept, "classes": self.classes}

    @classmethod
    def from_files(cls, meta: dict[str, Any], arrays: Any, n: int, n_features: int,
                   path: Path) -> _Logistic:
        classes = _classes(arrays, "classes", n, path)
        rows = 1 if len(classes) == 2 else len(classes)
        return cls(_array(arrays, "coef", path, np.float64, (rows, n_features)),
                   _array(arrays, "intercept", path, np.float64, (rows,)), classes)


def _classes(arrays: Any, key: str, n: int, path: Path) -> np.ndarray:
    c = _array(arrays, key, path, np.int64, (None,))
    if len(c) < 2 or (np.diff(c) <= 0).any() or c.min() < 0 or c.max() >= n:
        raise PrefixStatsFileError(path, f"the array {key!r} must hold 2 or more increasing labels "
                                   f"in 0..{n - 1}; got {c.tolist()}")
    return c


def _tree_raw(Z, feature, threshold, missing_left, left, right, value, roots, baseline,
              out):  # pragma: no cover - compiled
    """Raw scores of ``Z`` ``(M, F)`` into ``out`` ``(M, K)``: the baseline, then every
    tree in order (tree ``t`` adds to column ``t % K``); a leaf is its own child."""
    K = baseline.shape[0]
    for i in range(Z.shape[0]):
        for k in range(K):
            out[i, k] = baseline[k]
        for t in range(roots.shape[0]):
            node = roots[t]
            while left[node] != node:
                v = Z[i, feature[node]]
                if v != v:
                    go_left = missing_left[node]
                else:
                    go_left = v <= threshold[node]
                node = left[node] if go_left else right[node]
            out[i, t % K] += value[node]


_TREE_KERNEL: list[Any] = []


def _tree_kernel() -> Any:
    """The compiled :func:`_tree_raw` (compiled on first use, cached on disk where possible)."""
    if not _TREE_KERNEL:
        from evidence.kernels import compile_kernel

        _TREE_KERNEL.append(compile_kernel(_tree_raw)[0])
    return _TREE_KERNEL[0]


class TreeEnsemble:
    """A fitted scikit-learn ``HistGradientBoostingClassifier`` as plain arrays.

    The trees of the classifier (its ``_predictors``: per boosting iteration,
    one tree per class, or a single tree for two classes) are concatenated
    into one table of nodes; a sample descends all trees at once, one level
    per step, in vectorised numpy. The raw score is the baseline plus the
    leaf values, added in the classifier's order, and the probabilities are
    its link (``expit`` for two classes, ``softmax`` otherwise), so
    :meth:`predict_proba` equals the classifier's to rounding.

    Categorical splits are not supported (the prefix statistics are numeric).

    Parameters
    ----------
    feature, threshold, missing_left, left, right, value : ndarray, shape ``(n_nodes,)``
        Per node: the feature index, the split threshold (``x <= threshold``
        goes left), whether a NaN goes left, the global indices of the
        children (a leaf points at itself) and the leaf value.
    roots : ndarray of int, shape ``(n_iter * n_trees_per_iteration,)``
        The root node of every tree, iteration-major.
    baseline : ndarray, shape ``(n_trees_per_iteration,)``
        The initial raw score.
    classes : ndarray of int
        The classifier's ``classes_``.
    depth : int
        The deepest leaf: the number of descent steps.

    Examples
    --------
    >>> import numpy as np
    >>> from sklearn.ensemble import HistGradientBoostingClassifier
    >>> X = np.random.default_rng(0).normal(size=(200, 3)); y = (X[:, 0] > 0).astype(int)
    >>> clf = HistGradientBoostingClassifier(max_iter=10).fit(X, y)
    >>> trees = TreeEnsemble.from_sklearn(clf)
    >>> bool(np.allclose(trees.predict_proba(X), clf.predict_proba(X), rtol=0, atol=1e-12))
    True
    """

    ARRAYS = ("feature", "threshold", "missing_left", "left", "right", "value", "roots",
              "baseline", "classes")

    def __init__(self, feature: np.ndarray, threshold: np.ndarray, missing_left: np.ndarray,
                 left: np.ndarray, right: np.ndarray, value: np.ndarray, roots: np.ndarray,
                 baseline: np.ndarray, classes: np.ndarray, depth: int) -> None:
        self.feature = feature
        self.threshold = threshold
        self.missing_left = missing_left
        self.left = left
        self.right = right
        self.value = value
        self.roots = roots
        self.baseline = baseline
        self.classes = classes
        self.depth = int(depth)

    @property
    def n_trees_per_iteration(self) -> int:
        """Trees per boosting iteration: 1 for two classes, else the number of classes."""
        return len(self.baseline)

    @property
    def n_iter(self) -> int:
        """Boosting iterations."""
        return len(self.roots) // self.n_trees_per_iteration

    @classmethod
    def from_sklearn(cls, clf: Any) -> TreeEnsemble:
        """Export a fitted ``HistGradientBoostingClassifier`` (numeric features only)."""
        owner = "TreeEnsemble.from_sklearn"
        predictors = getattr(clf, "_predictors", None)
        if predictors is None or not hasattr(clf, "_baseline_prediction"):
            raise _bad(owner, "clf", "a fitted sklearn HistGradientBoostingClassifier",
                       type(clf).__name__, TypeError)
        if getattr(clf, "is_categorical_", None) is not None \
                and np.any(clf.is_categorical_):
            raise _bad(owner, "clf", "a classifier without categorical features",
                       "is_categorical_ with True entries")
        K = int(clf.n_trees_per_iteration_)
        parts: dict[str, list[np.ndarray]] = {k: [] for k in ("feature", "threshold",
                                                              "missing_left", "left", "right",
                                                              "value")}
        roots, depth, offset = [], 0, 0
        for it, trees in enumerate(predictors):
            if len(trees) != K:
                raise _bad(owner, "clf", f"{K} trees per iteration", f"{len(trees)} at iteration {it}")
            for tree in trees:
                nodes = tree.nodes
                if np.any(nodes["is_categorical"]):
                    raise _bad(owner, "clf", "trees without categorical splits",
                               f"a categorical split at iteration {it}")
                m = len(nodes)
                own = np.arange(offset, offset + m, dtype=np.int64)
                leaf = nodes["is_leaf"].astype(bool)
                parts["feature"].append(np.where(leaf, 0, nodes["feature_idx"]).astype(np.int64))
                parts["threshold"].append(np.where(leaf, np.inf, nodes["num_threshold"])
                                          .astype(np.float64))
                parts["missing_left"].append(nodes["missing_go_to_left"].astype(bool))
                parts["left"].append(np.where(leaf, own, nodes["left"].astype(np.int64) + offset))
                parts["right"].append(np.where(leaf, own, nodes["right"].astype(np.int64) + offset))
                parts["value"].append(np.where(leaf, nodes["value"], 0.0).astype(np.float64))
                roots.append(offset)
                depth = max(depth, int(nodes["depth"][leaf].max()) if leaf.any() else 0)
                offset += m
        baseline = np.asarray(clf._baseline_prediction, dtype=np.float64).reshape(-1)
        if baseline.shape != (K,):
            raise _bad(owner, "clf", f"a baseline of {K} values", baseline.shape)
        return cls(**{k: np.concatenate(v) for k, v in parts.items()},
                   roots=np.asarray(roots, dtype=np.int64), baseline=baseline,
                   classes=np.asarray(clf.classes_, dtype=np.int64), depth=depth)

    def raw(self, Z: np.ndarray) -> np.ndarray:
        """Raw scores ``(M, n_trees_per_iteration)`` of the samples ``Z`` ``(M, F)``.

        A compiled descent (numba), one sample and tree at a time: the numpy
        descent (:meth:`raw_numpy`, the reference) gathers every (sample,
        tree) pair through every level of the deepest tree, about 10x the
        work. Both add the baseline and then the trees in the classifier's
        order, so they agree to the bit (tested).
        """
        Z = np.ascontiguousarray(Z, dtype=np.float64)
        if Z.ndim != 2:
            raise _bad("TreeEnsemble.raw", "Z", "an array of shape (M, F)", Z.shape)
        need = int(self.feature.max()) + 1 if self.feature.size else 0
        if Z.shape[1] < need:   # the compiled descent reads without bounds checks
            raise _bad("TreeEnsemble.raw", "Z", f"at least {need} features (columns), as the "
                       f"trees split on", Z.shape)
        out = np.empty((Z.shape[0], self.n_trees_per_iteration))
        _tree_kernel()(Z, self.feature, self.threshold, self.missing_left, self.left,
                       self.right, self.value, self.roots, self.baseline, out)
        return out

    def raw_numpy(self, Z: np.ndarray) -> np.ndarray:
        """:meth:`raw` by vectorised numpy gathers, level by level (the reference)."""
        Z = np.asarray(Z, dtype=np.float64)
        K, n_iter, n_trees = self.n_trees_per_iteration, self.n_iter, len(self.roots)
        M = Z.shape[0]
        out = np.empty((M, K))
        rows = max(1, _TREE_CHUNK // max(1, n_trees))
        n_nodes = len(self.feature)
        child = np.concatenate([self.right, self.left])   # child[node + n_nodes·go_left]
        for s in range(0, M, rows):
            z = Z[s:s + rows]
            m, F = z.shape
            flat = z.reshape(-1)
            base = (np.arange(m) * F)[:, None]
            has_nan = bool(np.isnan(z).any())
            idx = np.broadcast_to(self.roots, (m, n_trees))
            for _ in range(self.depth):
                v = flat[base + self.feature[idx]]
                go_left = v <= self.threshold[idx]
                if has_nan:
                    go_left = np.where(np.isnan(v), self.missing_left[idx], go_left)
                idx = child[idx + n_nodes * go_left]
            vals = self.value[idx].reshape(m, n_iter, K)
            # baseline, then the trees in the classifier's order (a sequential sum)
            acc = np.concatenate([np.broadcast_to(self.baseline, (m, 1, K)), vals], axis=1)
            out[s:s + rows] = np.cumsum(acc, axis=1)[:, -1]
        return out

    def predict_proba(self, Z: np.ndarray) -> np.ndarray:
        """Probabilities ``(M, len(classes))``, in the order of ``classes``."""
        raw = self.raw(Z)
        return _two_class(_expit(raw[:, 0])) if raw.shape[1] == 1 else _softmax(raw)

    def arrays(self) -> dict[str, np.ndarray]:
        """The arrays, by name (for an ``.npz``)."""
        return {k: getattr(self, k) for k in self.ARRAYS}


#: Fewest training segments for which the boosting holds some out for its early stopping.
MIN_SEGMENTS_TO_HOLD_OUT = 20


def _held_out_segments(y: np.ndarray, segments: np.ndarray | None, fraction: float | None,
                       seed: int | None) -> np.ndarray | None:
    """Rows of the seeded held-out segments (``fraction`` of them), or None where there is
    no split to make: no fraction or segments, too few segments, or a class missing on
    either side."""
    if fraction is None or segments is None:
        return None
    uniq = np.unique(segments)
    n_val = int(round(fraction * len(uniq)))
    if len(uniq) < MIN_SEGMENTS_TO_HOLD_OUT or n_val < 1:
        return None
    rng = np.random.default_rng(0 if seed is None else int(seed))
    held = np.isin(segments, rng.permutation(uniq)[:n_val])
    classes = np.unique(y)
    if len(np.unique(y[held])) < len(classes) or len(np.unique(y[~held])) < len(classes):
        return None
    return held


class _Boosting:
    """Gradient-boosted trees, predicted from the exported :class:`TreeEnsemble`."""

    kind = "boosting"

    def __init__(self, trees: TreeEnsemble) -> None:
        self.trees = trees

    @classmethod
    def fit(cls, Z: np.ndarray, y: np.ndarray, w: np.ndarray, mult: np.ndarray, *,
            max_iter: int, learning_rate: float, seed: int | None,
            segments: np.ndarray | None = None,
            validation_fraction: float | None = None) -> _Boosting:
        from sklearn.ensemble import HistGradientBoostingClassifier
        held = _held_out_segments(y, segments, validation_fraction, seed)
        # scikit-learn >= 1.6 bins weighted samples through one weighted percentile per bin
        # edge, which costs ~8x the whole fit for a few hundred features. Where the weight
        # per tau is the same everywhere (the usual case), the samples are repeated once per
        # tau instead and fitted unweighted: the same gradients and hessians, fast binning.
        per_tau = w / mult
        sw: np.ndarray | None = w
        if np.ptp(per_tau) <= 1e-12 * per_tau.max():
            rep = np.repeat(np.arange(len(y)), mult)
            Z, y, sw = Z[rep], y[rep], None
            held = None if held is None else held[rep]
        if held is None:
            clf = HistGradientBoostingClassifier(
                max_iter=max_iter, learning_rate=learning_rate, random_state=seed,
                early_stopping="auto" if validation_fraction is None else False)
            clf.fit(Z, y, sample_weight=sw)
        else:
            import inspect

            if "X_val" not in inspect.signature(HistGradientBoostingClassifier.fit).parameters:
                raise PrefixStatsError("The boosting source's validation_fraction needs "
                                       "scikit-learn >= 1.6 (HistGradientBoostingClassifier.fit "
                                       "with X_val); install it or set validation_fraction=None.")
            clf = HistGradientBoostingClassifier(max_iter=max_iter, learning_rate=learning_rate,
                                                 random_state=seed, early_stopping=True)
            fit = ~held
            clf.fit(Z[fit], y[fit], sample_weight=None if sw is None else sw[fit],
                    X_val=Z[held], y_val=y[held],
                    sample_weight_val=None if sw is None else sw[held])
        return cls(TreeEnsemble.from_sklearn(clf))

    def proba(self, Z: np.ndarray, n: int) -> np.ndarray:
        return _scatter(self.trees.predict_proba(Z), self.trees.classes, n)

    def masses(self, Z: np.ndarray, n: int) -> np.ndarray:
        return _bayesian(self.proba(Z, n), n)

    def to_files(self) -> tuple[dict[str, Any], dict[str, np.ndarray]]:
        return ({"depth": self.trees.depth},
                {f"trees.{k}": v for k, v in self.trees.arrays().items()})

    @classmethod
    def from_files(cls, meta: dict[str, Any], arrays: Any, n: int, n_features: int,
                   path: Path) -> _Boosting:
        classes = _classes(arrays, "trees.classes", n, path)
        K = 1 if len(classes) == 2 else len(classes)
        got = {k: _array(arrays, f"trees.{k}", path, dt, (None,)) for k, dt in (
            ("feature", np.int64), ("threshold", np.float64), ("missing_left", bool),
            ("left", np.int64), ("right", np.int64), ("value", np.float64), ("roots", np.int64))}
        n_nodes = len(got["feature"])
        if any(len(v) != n_nodes for k, v in got.items() if k != "roots"):
            raise PrefixStatsFileError(path, "the node arrays trees.* differ in length")
        if len(got["roots"]) == 0 or len(got["roots"]) % K:
            raise PrefixStatsFileError(path, f"trees.roots must hold a multiple of {K} trees; got "
                                       f"{len(got['roots'])}")
        for k in ("left", "right", "roots"):
            if n_nodes == 0 or got[k].min() < 0 or got[k].max() >= n_nodes:
                raise PrefixStatsFileError(path, f"trees.{k} points outside the {n_nodes} nodes")
        if n_nodes and (got["feature"].min() < 0 or got["feature"].max() >= n_features):
            raise PrefixStatsFileError(path, f"trees.feature must index the {n_features} features")
        if np.isnan(got["threshold"]).any():
            raise PrefixStatsFileError(path, "trees.threshold holds NaN")
        depth = meta.get("depth")
        if not _is_int(depth) or depth < 0:
            raise PrefixStatsFileError(path, f"model.depth must be a non-negative int; got {depth!r}")
        baseline = _array(arrays, "trees.baseline", path, np.float64, (K,))
        return cls(TreeEnsemble(**got, baseline=baseline, classes=classes, depth=depth))


class _EKNN:
    """The evidential k-NN of :mod:`predictors.eknn` (imported when first needed)."""

    kind = "eknn"

    def __init__(self, model: Any) -> None:
        self.model = model

    @classmethod
    def fit(cls, Z: np.ndarray, y: np.ndarray, w: np.ndarray, mult: np.ndarray, *, n: int,
            **params: Any) -> _EKNN:
        from predictors.eknn import EKNN
        return cls(EKNN(n, **params).fit(Z, y, sample_weight=w))

    def proba(self, Z: np.ndarray, n: int) -> np.ndarray:
        return np.asarray(self.model.pignistic(Z), dtype=np.float64)

    def masses(self, Z: np.ndarray, n: int) -> np.ndarray:
        return np.asarray(self.model.mass_values(Z), dtype=np.float64)

    def to_files(self) -> tuple[dict[str, Any], dict[str, np.ndarray]]:
        arrays: dict[str, np.ndarray] = {}
        return {"eknn": _split_arrays(self.model.to_dict(), "eknn", arrays)}, arrays

    @classmethod
    def from_files(cls, meta: dict[str, Any], arrays: Any, n: int, n_features: int,
                   path: Path) -> _EKNN:
        from predictors.eknn import EKNN
        try:
            model = EKNN.from_dict(_join_arrays(meta["eknn"], arrays))
        except (KeyError, TypeError, ValueError) as exc:
            raise PrefixStatsFileError(path, f"the EK-NN model does not load "
                                       f"({type(exc).__name__}: {exc})") from None
        return cls(model)


_BACKENDS: dict[str, Any] = {"logistic": _Logistic, "boosting": _Boosting, "eknn": _EKNN}


def _split_arrays(obj: Any, key: str, arrays: dict[str, np.ndarray]) -> Any:
    """``obj`` with its ndarrays moved into ``arrays`` (replaced by ``{"__npz__": name}``)."""
    if isinstance(obj, np.ndarray):
        if obj.dtype == object:
            raise TypeError(f"{key}: object arrays cannot be saved without pickle")
        arrays[key] = obj
        return {"__npz__": key}
    if isinstance(obj, dict):
        return {str(k): _split_arrays(v, f"{key}.{k}", arrays) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_split_arrays(v, f"{key}.{i}", arrays) for i, v in enumerate(obj)]
    if isinstance(obj, np.generic):
        return obj.item()
    return obj


def _join_arrays(obj: Any, arrays: Any) -> Any:
    if isinstance(obj, dict):
        if set(obj) == {"__npz__"}:
            return np.asarray(arrays[obj["__npz__"]])
        return {k: _join_arrays(v, arrays) for k, v in obj.items()}
    if isinstance(obj, list):
        return [_join_arrays(v, arrays) for v in obj]
    return obj


# ---------------------------------------------------------------------------
# the sources
# ---------------------------------------------------------------------------

def _per_frame_many(sources: Sequence[PrefixSequenceSource], x: Any, excluded: np.ndarray | None,
                    param: str, owner: str, want: str) -> list[np.ndarray]:
    """:meth:`PrefixSequenceSource._per_frame` of several sources of the same input, the
    running statistics computed once per block of rows."""
    xs = [src._input(x, param, owner) for src in sources]
    x = xs[0]
    lead_t = x.shape[:-1]
    T, C = x.shape[-2:]
    B = math.prod(x.shape[:-2])
    xb = x.reshape(B, T, C)
    eb = None if excluded is None else np.broadcast_to(excluded, lead_t).reshape(B, T)
    outs = []
    for src in sources:
        n = src.n_classes
        if want == "mass":
            out = np.zeros((B, T, 1 << n))
            out[..., -1] = 1.0
        else:
            out = np.full((B, T, n), np.nan)
        outs.append(out)
    rows = max(1, _CHUNK // max(1, T * C))
    for s in range(0, B, rows):
        seen = _seen(xb[s:s + rows], owner, None if eb is None else eb[s:s + rows], param)
        if not seen.any():
            continue
        st = _batch_stats(xb[s:s + rows], seen)[seen]
        cnt = np.cumsum(seen, axis=1)[seen]
        for src, out in zip(sources, outs):
            out[s:s + rows][seen] = src._outputs(st, cnt, want)
    return [out.reshape(lead_t + (out.shape[-1],)) for out in outs]


def evaluate_together(sources: Sequence[PrefixSequenceSource], x: Any, *,
                      mask: Any = None) -> list[Mass]:
    """The masses of several fitted prefix-statistics sources on the same input.

    ``[src.evaluate(x, mask=mask) for src in sources]``, value for value,
    with the running statistics of ``x`` computed once instead of once per
    source (the all-channel logistic regression, gradient boosting and
    evidential k-NN of the learned fusion read the same channels).

    Raises
    ------
    PrefixStatsError
        For an empty list or a source that is not a fitted
        :class:`PrefixSequenceSource`; the sources' own errors for ``x``.
    """
    owner = "predictors.prefix_stats.evaluate_together"
    sources = list(sources)
    if not sources or not all(isinstance(s, PrefixSequenceSource) for s in sources):
        raise PrefixStatsError(f"The 'sources' argument of {owner} must be a non-empty list of "
                               f"PrefixSequenceSource; got "
                               f"{[type(s).__name__ for s in sources]} instead.")
    for src in sources:
        src._require_fitted("evaluate")
    first = sources[0]
    where = f"{first._owner} {first.name!r}"
    excluded = None
    if mask is not None:
        shape = first._input(x, "x", where).shape[:-1]
        excluded = as_mask(mask, shape, where)
    values = _per_frame_many(sources, x, excluded, "x", where, "mass")
    return [Mass(src.frame, v, validate=False) for src, v in zip(sources, values)]


class PrefixSequenceSource(EvidenceSource):
    """Base of the sequence sources that classify the prefix statistics of the frames seen so far.

    At every frame that is itself seen, the features are the ``5·C`` prefix
    statistics of the frames seen so far (:func:`prefix_statistics`) plus,
    with ``time_feature``, ``log t`` for ``t`` frames seen — never the
    segment's true length, so the source is causal — standardised with the
    mean and standard deviation of the training samples. A classifier turns
    them into a mass on the frame, discounted by ``reliability``. Frames with
    nothing seen yet, masked frames and entirely non-finite frames give the
    vacuous mass and are left out of the running statistics: a sensor that
    drops out for some frames behaves as if those frames never arrived.

    Subclasses define ``__init__`` (storing their parameters verbatim, then
    calling :meth:`_validate_common`) and :meth:`_fit_model`.

    Attributes
    ----------
    (set by :meth:`fit` or :meth:`load`)

    n_features_in_ : int
        Channels ``C`` of the input.
    classes_ : ndarray of int
        The labels seen in training (those the classifier can say).
    feature_mean_, feature_scale_ : ndarray, shape ``(5·C + time_feature,)``
        The standardisation.
    n_samples_ : int
        Training samples (distinct prefixes) the classifier was fitted on.
    """

    streaming = True
    learned = True
    stochastic = True

    name: str
    frame: Frame
    sample_taus: Sequence[float]
    time_feature: bool
    reliability: float
    seed: int | None

    # -- parameters -------------------------------------------------------------------
    @property
    def _owner(self) -> str:
        return type(self).__name__

    def _validate_common(self) -> None:
        owner = self._owner
        if not isinstance(self.name, str) or not self.name:
            raise _bad(owner, "name", "a non-empty str", self.name, TypeError)
        if not isinstance(self.frame, Frame):
            raise _bad(owner, "frame", "an evidence.Frame", self.frame, TypeError)
        if len(self.frame) < 2:
            raise _bad(owner, "frame", "a Frame of at least 2 hypotheses (one per class)", self.frame)
        taus = self.sample_taus
        if isinstance(taus, (str, bytes)) or not isinstance(taus, Sequence) or len(taus) == 0 \
                or not all(_is_real(t) for t in taus):
            raise _bad(owner, "sample_taus", "a non-empty sequence of fractions in (0, 1]", taus,
                       TypeError)
        t = np.asarray(taus, dtype=float)
        if not np.all(np.isfinite(t)) or (t <= 0).any() or (t > 1).any() or (np.diff(t) <= 0).any():
            raise _bad(owner, "sample_taus", "strictly increasing fractions in (0, 1]", taus)
        if not isinstance(self.time_feature, (bool, np.bool_)):
            raise _bad(owner, "time_feature", "a bool", self.time_feature, TypeError)
        r = self.reliability
        if not _is_real(r):
            raise _bad(owner, "reliability", "a float in [0, 1]", r, TypeError)
        if not 0.0 <= r <= 1.0:
            raise _bad(owner, "reliability", "a float in [0, 1]", r)
        if self.seed is not None and not _is_int(self.seed):
            raise _bad(owner, "seed", "an int or None", self.seed, TypeError)
        self._model: Any = None
        self._stream: RunningPrefixStats | None = None

    @property
    def n_classes(self) -> int:
        """Number of classes: ``len(frame)``."""
        return len(self.frame)

    @property
    def n_model_features(self) -> int:
        """Features the classifier reads: ``5·C`` plus one with ``time_feature``."""
        self._require_fitted("n_model_features")
        return 5 * self.n_features_in_ + int(bool(self.time_feature))

    @property
    def is_fitted(self) -> bool:
        """True once :meth:`fit` or :meth:`load` has given the source a classifier."""
        return getattr(self, "_model", None) is not None

    def _require_fitted(self, what: str) -> None:
        if getattr(self, "_model", None) is None:
            raise NotFittedError(f"{self._owner} {self.name!r} is not fitted yet: call "
                                 f"fit(X, y, ...) or {self._owner}.load(path) before {what}().")

    # -- the classifier (subclasses) ---------------------------------------------------
    def _fit_model(self, Z: np.ndarray, y: np.ndarray, w: np.ndarray, mult: np.ndarray,
                   segments: np.ndarray | None = None) -> Any:
        """Fit and return the classifier on standardised samples ``Z`` ``(M, F)``.

        ``w`` (mean 1) are the sample weights, ``mult`` the number of τ that
        fell on each sample (``w / mult`` is the weight per τ).
        """
        raise NotImplementedError(f"{type(self).__name__} must implement _fit_model()")

    # -- features -------------------------------------------------------------------
    def _design(self, stats: np.ndarray, n: np.ndarray) -> np.ndarray:
        """Standardised model inputs ``(M, F)`` from statistics ``(M, 5C)`` and counts ``(M,)``."""
        if self.time_feature:
            stats = np.concatenate([stats, np.log(n.astype(np.float64))[:, None]], axis=1)
        return (stats - self.feature_mean_) / self.feature_scale_

    def _input(self, x: Any, param: str, owner: str) -> np.ndarray:
        if x is None:
            raise PrefixStatsError(f"The {param!r} argument of {owner} must be an array of shape "
                                   f"(*lead, T, C); got None.")
        x = _as_input(x, owner, param) if param != "x_t" else np.asarray(x, dtype=np.float64)
        C = self.n_features_in_
        if x.ndim < 1 or x.shape[-1] != C:
            raise PrefixStatsError(f"The {param!r} argument of {owner} must have {C} channels on "
                                   f"its last axis (as in fit); got shape {x.shape} instead.")
        return x

    # -- training -------------------------------------------------------------------
    def fit(self, X: Any, y: Any, *, lengths: Any = None, groups: Any = None,
            sample_weight: Any = None) -> PrefixSequenceSource:
        """Fit the standardisation and the classifier on the prefixes of labelled segments.

        Parameters
        ----------
        X : ndarray, shape ``(N, L_max, C)``
            Segments, NaN-padded after ``lengths[i]`` frames.
        y : ndarray of int, shape ``(N,)``
            Labels in ``0 .. len(frame) - 1``; at least two distinct ones.
        lengths : ndarray of int, shape ``(N,)``, optional
            Segment lengths ``L``; by default each segment ends after its last
            frame with a finite value.
        groups : ndarray, shape ``(N,)``, optional
            Accepted (and checked) for the fold runners; nothing is held out.
        sample_weight : ndarray, shape ``(N,)``, optional
            Weight of each segment (non-negative, finite, not all zero).

        Returns
        -------
        self

        Notes
        -----
        The samples are each segment's prefixes at the frame indices
        ``max(1, ceil(τ·L - 1e-9)) - 1`` for τ in ``sample_taus``
        (:func:`predictors.evaluation.prefix_index`), one sample per distinct
        index, weighted by how many τ map to it, so that every segment weighs
        the same in total (times its ``sample_weight``); prefixes in which
        nothing was seen are dropped. The weights are scaled to a mean of 1.
        """
        owner = f"{self._owner}.fit"
        X = _as_input(X, owner, "X")
        if X.ndim != 3:
            raise PrefixStatsError(f"The 'X' argument of {owner} must have shape (N, L_max, C); "
                                   f"got shape {X.shape} instead.")
        N, L, C = X.shape
        if N == 0 or L == 0 or C == 0:
            raise PrefixStatsError(f"The 'X' argument of {owner} must hold at least one segment of "
                                   f"one frame of one channel; got shape {X.shape} instead.")
        y = np.asarray(y)
        if y.shape != (N,) or not np.issubdtype(y.dtype, np.integer):
            raise PrefixStatsError(f"The 'y' argument of {owner} must be integer labels of shape "
                                   f"({N},); got {y.dtype} of shape {y.shape} instead.")
        if y.min() < 0 or y.max() >= self.n_classes:
            raise PrefixStatsError(f"The 'y' argument of {owner} must hold labels in "
                                   f"0..{self.n_classes - 1} (one per hypothesis of {self.frame!r}); "
                                   f"got labels {np.unique(y).tolist()}.")
        lengths = _fit_lengths(X, lengths, owner, PrefixStatsError)
        if groups is not None and np.shape(groups) != (N,):
            raise PrefixStatsError(f"The 'groups' argument of {owner} must have shape ({N},); got "
                                   f"shape {np.shape(groups)} instead.")
        if sample_weight is None:
            sw = np.ones(N)
        else:
            try:
                sw = np.asarray(sample_weight, dtype=np.float64)
            except (TypeError, ValueError):
                raise PrefixStatsError(f"The 'sample_weight' argument of {owner} must be numeric; "
                                       f"got {type(sample_weight).__name__}.") from None
            if sw.shape != (N,) or not np.isfinite(sw).all() or (sw < 0).any() or sw.sum() <= 0:
                raise PrefixStatsError(f"The 'sample_weight' argument of {owner} must be {N} finite "
                                       f"non-negative weights, not all zero; got shape {sw.shape}"
                                       + (f" with values in [{float(sw.min())!r}, {float(sw.max())!r}]"
                                          if sw.size else "") + " instead.")
        from predictors.evaluation import prefix_index
        idx = prefix_index(lengths.astype(np.int64), tuple(float(t) for t in self.sample_taus))
        pad = np.arange(L) >= lengths[:, None]
        stats = np.empty((N, idx.shape[1], 5 * C))
        counts = np.empty((N, idx.shape[1]), dtype=np.int64)
        rows = max(1, _CHUNK // (L * C))
        for s in range(0, N, rows):
            seen = _seen(X[s:s + rows], owner, pad[s:s + rows], "X")
            ii = idx[s:s + rows]
            st = _batch_stats(X[s:s + rows], seen)
            stats[s:s + rows] = np.take_along_axis(st, ii[..., None], axis=1)
            counts[s:s + rows] = np.take_along_axis(np.cumsum(seen, axis=1), ii, axis=1)
        # one sample per distinct (segment, index) that has seen something, weighted by
        # how many τ fall on it, so that each segment's weights sum to its sample_weight
        seg = np.repeat(np.arange(N), idx.shape[1])
        ok = counts.reshape(-1) > 0
        key = seg[ok] * L + idx.reshape(-1)[ok]
        uniq, first, mult = np.unique(key, return_index=True, return_counts=True)
        if uniq.size == 0:
            raise PrefixStatsError(f"The 'X' argument of {owner} has no finite frame in any prefix "
                                   f"at the sample_taus {list(self.sample_taus)}.")
        useg = uniq // L
        per_seg = np.bincount(useg, weights=mult, minlength=N)
        w = sw[useg] * mult / per_seg[useg]
        keep = w > 0
        flat_stats = stats.reshape(-1, 5 * C)[ok][first][keep]
        flat_n = counts.reshape(-1)[ok][first][keep]
        ys, w, mult = y[useg][keep], w[keep], mult[keep]
        if len(np.unique(ys)) < 2:
            raise PrefixStatsError(f"The 'y' argument of {owner} must hold at least two classes "
                                   f"among the weighted segments with a finite prefix; got "
                                   f"{np.unique(ys).tolist()}.")
        w = w * (len(w) / w.sum())
        F = flat_stats
        if self.time_feature:
            F = np.concatenate([F, np.log(flat_n.astype(np.float64))[:, None]], axis=1)
        mean = F.mean(axis=0)
        scale = F.std(axis=0)
        scale[~(scale > 1e-12 * np.maximum(1.0, np.abs(mean)))] = 1.0
        self._model = None
        self._stream = None
        self.n_features_in_ = int(C)
        self.feature_mean_ = mean
        self.feature_scale_ = scale
        self.n_samples_ = int(len(w))
        Z = (F - mean) / scale
        import inspect

        # the segment of every sample (for held-out validation); a subclass written
        # against the older four-argument _fit_model is still called as before
        extra = ({"segments": useg[keep]}
                 if "segments" in inspect.signature(self._fit_model).parameters else {})
        self._model = self._fit_model(Z, ys.astype(np.int64), w, mult, **extra)
        self.classes_ = np.unique(ys).astype(np.int64)
        return self

    # -- inference ------------------------------------------------------------------
    def _per_frame(self, x: Any, excluded: np.ndarray | None, param: str, owner: str,
                   want: str) -> np.ndarray:
        """Mass values ``(*lead, T, 2**n)`` (vacuous where not seen) or probabilities (NaN)."""
        return _per_frame_many([self], x, excluded, param, owner, want)[0]

    def _outputs(self, stats: np.ndarray, n: np.ndarray, want: str) -> np.ndarray:
        Z = self._design(stats, n)
        if want != "mass":
            return self._model.proba(Z, self.n_classes)
        v = self._model.masses(Z, self.n_classes)
        r = float(self.reliability)
        if r != 1.0:
            v = v * r
            v[:, -1] += 1.0 - r
        return v

    def evaluate(self, x: np.ndarray | None, *, mask: np.ndarray | None = None,
                 state: FusionState | None = None) -> Mass:
        """One mass per frame: ``x`` ``(*lead, T, C)`` -> ``Mass`` with batch ``(*lead, T)``.

        The mass at frame t uses the frames seen among ``0..t`` only. Masked
        (``mask`` True) and entirely non-finite frames are vacuous and left out
        of the statistics; so are the frames before the first seen one.
        ``state`` is accepted for the interface and not read.
        """
        owner = f"{self._owner} {self.name!r}"
        self._require_fitted("evaluate")
        excluded = None
        if mask is not None:
            shape = self._input(x, "x", owner).shape[:-1]
            excluded = as_mask(mask, shape, owner)
        return Mass(self.frame, self._per_frame(x, excluded, "x", owner, "mass"), validate=False)

    def predict_proba(self, X: Any, lengths: Any = None) -> np.ndarray:
        """Class probabilities at every frame: ``(N, L_max, C)`` -> ``(N, L_max, K)``.

        The classifier's probabilities (the pignistic transform of the masses
        for the evidential k-NN), not discounted. NaN at the frames whose mass
        is vacuous: where nothing has been seen yet, at entirely non-finite
        frames and at frames from ``lengths`` on (which are left out whatever
        they hold). The prediction at fraction τ is row
        ``predictors.evaluation.prefix_index(τ, L)``.
        """
        owner = f"{self._owner}.predict_proba"
        self._require_fitted("predict_proba")
        x = self._input(X, "X", owner)
        excluded = _excluded(x, lengths, None, owner)
        return self._per_frame(x, excluded, "X", owner, "proba")

    # -- streaming --------------------------------------------------------------------
    def reset(self, lead: tuple[int, ...] = ()) -> None:
        """Start a new stream of batch shape ``lead``: nothing seen."""
        self._require_fitted("reset")
        self._stream = RunningPrefixStats(tuple(lead), self.n_features_in_)

    def step(self, x_t: np.ndarray | None, *, dropped: np.ndarray | bool = False,
             state: FusionState | None = None) -> Mass:
        """The mass of the next frame: ``x_t`` ``(*lead, C)`` -> ``Mass`` with batch ``lead``.

        Equals :meth:`evaluate` frame by frame. A dropped or entirely
        non-finite frame gives the vacuous mass and leaves the running sums
        unchanged. Without a prior :meth:`reset` the stream starts with the
        lead shape of the first ``x_t``.
        """
        owner = f"{self._owner} {self.name!r}.step"
        self._require_fitted("step")
        x = self._input(x_t, "x_t", owner)
        lead = x.shape[:-1]
        if self._stream is None:
            self.reset(lead)
        elif self._stream.lead != lead:
            raise PrefixStatsError(f"The 'x_t' argument of {owner} has lead shape {lead}, but the "
                                   f"stream was reset with lead {self._stream.lead}; call "
                                   f"reset(lead) first.")
        d = None if dropped is False else as_mask(dropped, lead, owner, param="dropped")
        seen = _seen(x, owner, d, "x_t")
        stats = self._stream.update(x, seen)
        n = self.n_classes
        values = np.zeros(lead + (1 << n,))
        values[..., -1] = 1.0
        if seen.any():
            values[seen] = self._outputs(stats[seen], self._stream.n[seen], "mass")
        return Mass(self.frame, values, validate=False)

    # -- persistence --------------------------------------------------------------------
    def _json_params(self) -> dict[str, Any]:
        params = self.get_params()
        params["frame"] = list(self.frame)
        params["sample_taus"] = [float(t) for t in self.sample_taus]
        return params

    @staticmethod
    def _paths(path: str | os.PathLike[str]) -> tuple[Path, Path]:
        return file_pair(path, _FILE_STEM)

    def save(self, path: str | os.PathLike[str]) -> Path:
        """Write the fitted source as a JSON config and an ``.npz`` of arrays (no pickle).

        Parameters
        ----------
        path : path-like
            A file name ending in ``.json`` or ``.npz`` (the other file goes
            next to it, same stem), or a directory (created; files
            ``prefix_stats.json`` and ``prefix_stats.npz``). Each file is
            written to a temporary name and renamed.

        Returns
        -------
        Path
            The config file, which :meth:`load` accepts (as it accepts the
            ``.npz`` or the directory).
        """
        self._require_fitted("save")
        config_path, arrays_path = self._paths(path)
        meta, model_arrays = self._model.to_files()
        arrays = {"feature_mean": self.feature_mean_, "feature_scale": self.feature_scale_,
                  "classes": self.classes_, **{f"model.{k}": v for k, v in model_arrays.items()}}
        config = {"format": _FORMAT, "version": _FORMAT_VERSION, "source": type(self).__name__,
                  "arrays": arrays_path.name, "params": self._json_params(),
                  "fitted": {"n_features_in_": self.n_features_in_, "n_samples_": self.n_samples_,
                             "model": self._model.kind, "model_meta": meta}}
        return write_pair(config_path, arrays_path, config, arrays, f"{self._owner} {self.name!r}")

    @classmethod
    def load(cls, path: str | os.PathLike[str]) -> PrefixSequenceSource:
        """Load a source written by :meth:`save` (JSON and ``numpy.load(allow_pickle=False)``).

        ``PrefixSequenceSource.load`` returns whichever source was saved;
        ``PrefixStatsSource.load`` / ``EKNNSource.load`` insist on their class.

        Raises
        ------
        PrefixStatsFileError
            A file is missing, unreadable, of another format or class, or its
            arrays do not match the configuration; the message names the file.
        """
        config_path, _ = cls._paths(path)
        config = read_config(config_path, PrefixStatsFileError, _FORMAT, _FORMAT_VERSION,
                             "a prefix-statistics source config", "save() writes one next to the arrays")
        kind = config.get("source")
        if kind not in _SOURCE_CLASSES:
            raise PrefixStatsFileError(config_path, f"unknown source class {kind!r}; expected one "
                                       f"of {sorted(_SOURCE_CLASSES)}")
        import importlib
        target = getattr(importlib.import_module(_SOURCE_CLASSES[kind]), kind)
        if not issubclass(target, cls):
            raise PrefixStatsFileError(config_path, f"holds a {kind}, which {cls.__name__}.load "
                                       f"does not make (use {kind}.load or "
                                       f"PrefixSequenceSource.load)")
        try:
            params = dict(config["params"])
            params["frame"] = Frame(params["frame"])
            params["sample_taus"] = tuple(params["sample_taus"])
            fitted = config["fitted"]
            C = fitted["n_features_in_"]
            model_kind = fitted["model"]
            meta = fitted["model_meta"]
            arrays_name = config["arrays"]
        except (KeyError, TypeError, ValueError) as exc:
            raise PrefixStatsFileError(config_path, f"incomplete or invalid config "
                                       f"({type(exc).__name__}: {exc})") from None
        try:
            src = target(**params)
        except (TypeError, ValueError) as exc:
            raise PrefixStatsFileError(config_path, f"its parameters do not make a {kind} "
                                       f"({type(exc).__name__}: {exc})") from None
        if not _is_int(C) or C < 1 or model_kind not in _BACKENDS or not isinstance(meta, dict):
            raise PrefixStatsFileError(config_path, f"invalid fitted state: n_features_in_={C!r}, "
                                       f"model={model_kind!r}")
        arrays_path, arrays = read_arrays(config_path, arrays_name, PrefixStatsFileError)
        F = 5 * C + int(bool(src.time_feature))
        src.n_features_in_ = int(C)
        src.feature_mean_ = _array(arrays, "feature_mean", arrays_path, np.float64, (F,))
        src.feature_scale_ = _array(arrays, "feature_scale", arrays_path, np.float64, (F,))
        if not (src.feature_scale_ > 0).all():
            raise PrefixStatsFileError(arrays_path, "feature_scale must be positive")
        src.classes_ = _classes(arrays, "classes", src.n_classes, arrays_path)
        src.n_samples_ = int(fitted.get("n_samples_", 0))
        model_arrays = {k[6:]: v for k, v in arrays.items() if k.startswith("model.")}
        src._model = _BACKENDS[model_kind].from_files(meta, model_arrays, src.n_classes, F,
                                                      arrays_path)
        return src

    # -- pickling: the streaming state is not part of the model -------------------------------
    def __getstate__(self) -> dict[str, Any]:
        state = self.__dict__.copy()
        state["_stream"] = None
        return state


class PrefixStatsSource(PrefixSequenceSource):
    """A classifier of the prefix statistics, as an evidence source with one mass per frame.

    Parameters
    ----------
    name : str
        Name of the source, used in fusion traces and errors.
    frame : Frame
        Frame of discernment; class label ``k`` <-> ``frame[k]`` (2 or more).
    model : {"logistic", "boosting", "eknn"}, default "logistic"
        ``"logistic"``: scikit-learn ``LogisticRegression(C=C, max_iter=max_iter)``.
        ``"boosting"``: ``HistGradientBoostingClassifier(max_iter=max_iter,
        learning_rate=learning_rate, random_state=seed)``, early-stopped on
        held-out segments (``validation_fraction``), exported to a
        :class:`TreeEnsemble` and predicted in compiled code. ``"eknn"``: the
        evidential k-NN :class:`predictors.eknn.EKNN` with its defaults
        (:class:`predictors.eknn_source.EKNNSource` exposes its parameters).
    C : float, default 0.5
        Inverse L2 regularisation strength of the logistic regression.
    max_iter : int, default 200
        Solver iterations (logistic) or boosting iterations (boosting).
    learning_rate : float, default 0.1
        Shrinkage of the boosting.
    validation_fraction : float in (0, 0.5] or None, default 0.1
        Boosting only: this fraction of the training *segments* (seeded; all
        the prefixes of a segment on one side) is held out, and the boosting
        stops once their log-loss has not improved for 10 iterations.
        scikit-learn's own early stopping (``None``: on above 10,000 samples,
        a random tenth of the *rows*) validates on prefixes of the very
        segments it trains on, and on copies of its training rows, so it stops
        late: on the default simulated room after 177 iterations on average
        against 113, and on the independent turn-taking stand-in it was
        0.01-0.05 lower in F1 at every τ (``docs/results.md``). Falls back to
        no early stopping where a held-out part or the rest would miss a class
        or the fit has fewer than 20 segments.
    sample_taus : sequence of float, default (0.1, 0.2, ..., 1.0)
        The τ positions of each training segment's prefixes that are the
        training samples.
    time_feature : bool, default True
        Add ``log t`` (``t`` = frames seen so far) to the features.
    reliability : float in [0, 1], default 1.0
        Discount ``r``: logistic and boosting give ``m({frame[k]}) = r·p_k``,
        ``m(Ω) = 1 - r``; the k-NN's own masses are discounted by ``r``.
    seed : int or None, default 0
        ``random_state`` of the boosting and the k-NN's seed (the logistic
        regression is deterministic).

    Notes
    -----
    scikit-learn is imported in :meth:`fit` only: a fitted or loaded source
    predicts from plain arrays (coefficients, exported trees).

    Examples
    --------
    >>> import numpy as np
    >>> src, _ = PrefixStatsSource.conformance_example()
    >>> src.evaluate(np.zeros((2, 5, 3))).batch_shape
    (2, 5)
    >>> src.predict_proba(np.zeros((1, 4, 3))).shape
    (1, 4, 2)
    """

    def __init__(self, name: str, frame: Frame, *, model: str = "logistic", C: float = 0.5,
                 max_iter: int = 200, learning_rate: float = 0.1,
                 validation_fraction: float | None = 0.1,
                 sample_taus: Sequence[float] = DEFAULT_TAUS, time_feature: bool = True,
                 reliability: float = 1.0, seed: int | None = 0) -> None:
        self.name = name
        self.frame = frame
        self.model = model
        self.C = C
        self.max_iter = max_iter
        self.learning_rate = learning_rate
        self.validation_fraction = validation_fraction
        self.sample_taus = sample_taus
        self.time_feature = time_feature
        self.reliability = reliability
        self.seed = seed
        self._validate_common()
        owner = self._owner
        if not isinstance(model, str) or model not in MODELS:
            raise _bad(owner, "model", f"one of {MODELS}", model)
        _check_pos_real(owner, "C", C)
        _check_pos_int(owner, "max_iter", max_iter)
        _check_pos_real(owner, "learning_rate", learning_rate)
        vf = validation_fraction
        if vf is not None and not (_is_real(vf) and 0.0 < float(vf) <= 0.5):
            raise _bad(owner, "validation_fraction", "None or a fraction in (0, 0.5]", vf)

    def _fit_model(self, Z: np.ndarray, y: np.ndarray, w: np.ndarray, mult: np.ndarray,
                   segments: np.ndarray | None = None) -> Any:
        if self.model == "logistic":
            return _Logistic.fit(Z, y, w, mult, C=float(self.C), max_iter=int(self.max_iter))
        if self.model == "boosting":
            vf = getattr(self, "validation_fraction", None)
            return _Boosting.fit(Z, y, w, mult, max_iter=int(self.max_iter),
                                 learning_rate=float(self.learning_rate), seed=self.seed,
                                 segments=segments,
                                 validation_fraction=None if vf is None else float(vf))
        return _EKNN.fit(Z, y, w, mult, n=self.n_classes, seed=self.seed, standardize=False)

    @classmethod
    def conformance_example(cls) -> tuple[PrefixStatsSource, dict[str, Any]]:
        """A small fitted logistic source (frame ``{a, b}``, 3 channels) and ``check_source`` kwargs.

        Fitted on 24 synthetic segments whose class shows in the mean of
        channel 0 (:func:`predictors.prefix_stats.toy_segments`); the example
        input has a lead axis of 2 and one entirely missing frame.
        """
        X, y, lengths = toy_segments(n=24, length=8, channels=3, seed=0)
        src = cls("prefix_stats", Frame(["a", "b"]), reliability=0.9)
        src.fit(X, y, lengths=lengths)
        example = np.random.default_rng(1).normal(size=(2, 6, 3))
        example[1, 2] = np.nan
        return src, {"example_input": example,
                     "fit_data": {"X": X, "y": y, "lengths": lengths}}


def toy_segments(n: int, length: int, channels: int, seed: int
                 ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Synthetic NaN-padded segments whose label shows in the mean of channel 0 (tests, docs).

    Returns
    -------
    X : ndarray, shape ``(n, length, channels)``
        Gaussian noise, channel 0 shifted by +1 (label 1) or -1 (label 0), NaN
        after each segment's length.
    y : ndarray of int, shape ``(n,)``
        Alternating labels 0, 1, 0, ...
    lengths : ndarray of int, shape ``(n,)``
        Drawn in ``length // 2 .. length``.
    """
    rng = np.random.default_rng(seed)
    y = np.arange(n) % 2
    lengths = rng.integers(max(1, length // 2), length + 1, size=n)
    X = rng.normal(size=(n, length, channels))
    X[:, :, 0] += np.where(y == 1, 1.0, -1.0)[:, None]
    X[np.arange(length)[None, :] >= lengths[:, None]] = np.nan
    return X, y, lengths
