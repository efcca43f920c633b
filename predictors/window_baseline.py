"""The sliding-window logistic detector: the baseline of detection on whole recordings.

A detector on a stream must say *when* to act, without knowing where events
start or end. This one is the plain baseline every detector of the project is
reported against (issue 13):

1. **Features** at frame ``t`` of a recording: per channel the mean, the
   (population) standard deviation, the minimum, the maximum and last − first
   of the frames in the trailing window ``max(0, t - w + 1) .. t``, ``w`` the
   window in frames (0.5 s at the recording's frame rate, at least one frame;
   fewer frames at the start of a recording), statistic-major like
   :func:`predictors.prefix_stats.prefix_statistics` (``5·C`` values). A
   missing value (NaN) is held from the channel's last value first; before a
   channel's first value its features are missing, and missing features enter
   the classifier at the training mean (0 after standardisation).
2. **Classifier**: scikit-learn's ``LogisticRegression`` on the standardised
   features of the training recordings' frames, each labelled with its class
   (the event's label inside an event, 0 the background outside): ``k``
   classes, ``p(c | window)`` per frame.
3. **Trigger**: it fires at the frame where ``p(not background) = 1 - p(0)``
   has been above ``threshold`` (0.5) for ``consecutive`` (3) frames in a row,
   once; it re-arms at the first frame at or below the threshold. The fired
   label is the arg-max over the event classes ``1 .. k-1`` at that frame and
   the score that frame's ``p(not background)``.

Everything is causal (the output at frame ``t`` uses frames ``<= t`` only: the
same whether the recording is cut after ``t`` or not) and computed for all
recordings of a batch at once. The fitted detector is saved as JSON plus an
``.npz`` of arrays, loaded without pickle.

Examples
--------
>>> import numpy as np
>>> rng = np.random.default_rng(0)
>>> X = rng.normal(size=(2, 400, 2))
>>> y = np.zeros((2, 400), dtype=int)
>>> for a in range(20, 400, 60):
...     X[:, a:a + 30, 0] += 3.0
...     y[:, a:a + 30] = 1
>>> det = WindowBaseline(frame_rate=20.0).fit(X, y)
>>> det.window
10
>>> trig = det.triggers(X)
>>> trig.recording.shape == trig.frame.shape == trig.label.shape == trig.score.shape
True
>>> bool(((y[trig.recording, trig.frame] == 1).mean() > 0.9))
True
"""

from __future__ import annotations

import math
import os
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np

from predictors._files import file_pair, read_arrays, read_config, write_pair
from predictors.exceptions import PredictorError, _FileError
from predictors.preprocess import infer_lengths

__all__ = ["WindowBaseline", "WindowBaselineError", "WindowBaselineFileError", "Triggers",
           "window_frames", "window_statistics", "fire", "STATISTICS"]

#: The statistics of a window, per channel, in feature order (statistic-major).
STATISTICS: tuple[str, ...] = ("mean", "std", "min", "max", "delta")

_FORMAT = "earlyturn.window_baseline"
_FORMAT_VERSION = 1


class WindowBaselineError(PredictorError):
    """Input, parameters or a state the window baseline cannot work with."""


class WindowBaselineFileError(_FileError, WindowBaselineError):
    """A window-baseline file that is missing, unreadable or does not match its config."""


class Triggers(NamedTuple):
    """What a detector fired: one entry per trigger, ordered by recording and frame.

    ``(recording, frame, label)`` is the ``triggers`` argument of
    :func:`predictors.evaluation.event_metrics`.
    """

    recording: np.ndarray  #: (N,) int64, the recording's row in the batch
    frame: np.ndarray      #: (N,) int64, the frame it fired at (frames <= it were used)
    label: np.ndarray      #: (N,) int64, the class it names, 1 .. k-1
    score: np.ndarray      #: (N,) float64, p(not background) at that frame


# ---------------------------------------------------------------------------------------------
# Checks
# ---------------------------------------------------------------------------------------------

def _is_real(v: Any) -> bool:
    return (isinstance(v, (int, float, np.integer, np.floating)) and not isinstance(v, bool)
            and math.isfinite(float(v)))


def _is_int(v: Any) -> bool:
    return isinstance(v, (int, np.integer)) and not isinstance(v, bool)


def _signal(x: Any, owner: str, param: str = "X") -> np.ndarray:
    try:
        arr = np.asarray(x, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise WindowBaselineError(f"The {param!r} argument of {owner} must be a float array of "
                                  f"shape (T, C) or (R, T, C); got {type(x).__name__} "
                                  f"({exc})") from None
    if arr.ndim not in (2, 3) or arr.shape[-1] < 1 or arr.shape[-2] < 1:
        raise WindowBaselineError(f"The {param!r} argument of {owner} must have shape (T, C) or "
                                  f"(R, T, C) with T, C >= 1; got shape {arr.shape}")
    if np.isinf(arr).any():
        r = tuple(int(v) for v in np.argwhere(np.isinf(arr))[0])
        raise WindowBaselineError(f"The {param!r} argument of {owner} must be finite or NaN "
                                  f"(missing); got {arr[r]} at index {r}")
    return arr if arr.ndim == 3 else arr[None]


def _lengths(lengths: Any, X: np.ndarray, owner: str) -> np.ndarray:
    R, T = X.shape[:2]
    if lengths is None:
        return infer_lengths(X)
    arr = np.asarray(lengths)
    if arr.ndim == 0:
        arr = arr.reshape(1)
    if arr.shape != (R,) or arr.dtype.kind not in "iu" or (arr < 1).any() or (arr > T).any():
        got = (f"values {arr.tolist()}" if arr.shape == (R,) and arr.dtype.kind in "iu"
               else f"shape {arr.shape} and dtype {arr.dtype}")
        raise WindowBaselineError(f"The 'lengths' argument of {owner} must be integers in "
                                  f"1..{T} of shape ({R},); got {got}")
    return arr.astype(np.int64)


def window_frames(frame_rate: float, seconds: float = 0.5) -> int:
    """Frames in a window of ``seconds`` at ``frame_rate``: ``max(1, round(seconds * rate))``.

    >>> window_frames(20.0), window_frames(25.0), window_frames(1.0)
    (10, 12, 1)
    """
    if not _is_real(frame_rate) or frame_rate <= 0 or not _is_real(seconds) or seconds <= 0:
        raise WindowBaselineError(f"window_frames: 'frame_rate' and 'seconds' must be positive "
                                  f"numbers; got {frame_rate!r} and {seconds!r}")
    return max(1, int(round(float(seconds) * float(frame_rate))))


# ---------------------------------------------------------------------------------------------
# Features
# ---------------------------------------------------------------------------------------------

def _hold(x: np.ndarray) -> np.ndarray:
    """Hold each channel's last value over NaN along axis 0 (causal); NaN before the first."""
    ok = ~np.isnan(x)
    idx = np.where(ok, np.arange(x.shape[0])[:, None], -1)
    np.maximum.accumulate(idx, axis=0, out=idx)
    out = np.take_along_axis(x, np.maximum(idx, 0), axis=0)
    out[idx < 0] = np.nan
    return out


def _one_recording(x: np.ndarray, w: int) -> np.ndarray:
    """Window statistics of one recording ``x`` (T, C) -> (T, 5C)."""
    return _stats_of_windows(_trailing_windows(x, w))


def _trailing_windows(x: np.ndarray, w: int, last_only: bool = False) -> np.ndarray:
    """The trailing windows of ``x`` (T, C) after the hold, a ``(T, C, w)`` view, NaN before frame 0.

    With ``last_only``, the last frame's alone, ``(1, C, w)`` (a stream's step).
    """
    C = x.shape[1]
    padded = np.concatenate([np.full((w - 1, C), np.nan), _hold(x)], axis=0)
    if last_only:
        padded = padded[-w:]
    return np.lib.stride_tricks.sliding_window_view(padded, w, axis=0)


def _stats_of_windows(v: np.ndarray) -> np.ndarray:
    """:data:`STATISTICS` of windows ``v`` (rows, C, w), NaN ignored -> (rows, 5C); NaN where a window is all NaN."""
    T, C = v.shape[0], v.shape[1]
    ok = ~np.isnan(v)
    n = ok.sum(axis=-1)
    seen = n > 0
    safe_n = np.maximum(n, 1)
    mean = np.sum(v, axis=-1, where=ok) / safe_n
    dev = np.where(ok, v - mean[..., None], 0.0)
    std = np.sqrt(np.sum(dev * dev, axis=-1) / safe_n)
    lo = np.min(v, axis=-1, where=ok, initial=np.inf)
    hi = np.max(v, axis=-1, where=ok, initial=-np.inf)
    first = np.take_along_axis(v, np.argmax(ok, axis=-1)[..., None], axis=-1)[..., 0]
    delta = v[..., -1] - first
    out = np.stack([mean, std, lo, hi, delta], axis=1)  # (T, 5, C)
    out[np.broadcast_to(~seen[:, None, :], out.shape)] = np.nan
    return out.reshape(T, 5 * C)


def window_statistics(X: Any, window: int, lengths: Any = None) -> np.ndarray:
    """Trailing-window statistics of every frame (causal).

    Parameters
    ----------
    X : array_like, shape (T, C) or (R, T, C)
        Frames; NaN is a missing value (held from the channel's last value) or,
        after ``lengths``, padding.
    window : int
        Window in frames, ``>= 1`` (:func:`window_frames`).
    lengths : array_like of int, shape (R,), optional
        Frames of each recording; default one past the last frame with a
        finite value.

    Returns
    -------
    ndarray of float64, shape ``X.shape[:-1] + (5·C,)``
        ``[mean_0 .. mean_{C-1}, std_0 .., min_0 .., max_0 .., delta_0 ..]`` of
        frames ``max(0, t - window + 1) .. t``; NaN for a channel with no value
        yet and after each recording's length.

    Examples
    --------
    >>> window_statistics(np.array([[1.0], [3.0], [np.nan], [8.0]]), 2).tolist()
    [[1.0, 0.0, 1.0, 1.0, 0.0], [2.0, 1.0, 1.0, 3.0, 2.0], [3.0, 0.0, 3.0, 3.0, 0.0], [5.5, 2.5, 3.0, 8.0, 5.0]]
    """
    owner = "window_statistics"
    arr = _signal(X, owner)
    if not _is_int(window) or window < 1:
        raise WindowBaselineError(f"The 'window' argument of {owner} must be an integer >= 1 "
                                  f"(frames); got {window!r}")
    L = _lengths(lengths, arr, owner)
    R, T, C = arr.shape
    out = np.full((R, T, 5 * C), np.nan)
    for r in range(R):  # one recording at a time keeps the (T, C, w) windows small
        out[r, : L[r]] = _one_recording(arr[r, : L[r]], int(window))
    return out if np.ndim(X) == 3 else out[0]


# ---------------------------------------------------------------------------------------------
# The trigger rule
# ---------------------------------------------------------------------------------------------

def fire(p_event: Any, threshold: float = 0.5, consecutive: int = 3,
         lengths: Any = None) -> np.ndarray:
    """Where the rule fires: ``p_event > threshold`` for ``consecutive`` frames in a row.

    It fires once per run of frames above the threshold, at the run's
    ``consecutive``-th frame, and re-arms at the first frame at or below it
    (NaN counts as below). Causal: whether it fires at ``t`` depends on
    ``p_event[..., :t+1]`` only.

    Parameters
    ----------
    p_event : array_like, shape (T,) or (R, T)
    threshold : float
    consecutive : int, >= 1
    lengths : array_like of int, shape (R,), optional
        Frames after a recording's length never fire.

    Returns
    -------
    ndarray of bool, the shape of ``p_event``

    Examples
    --------
    >>> p = [0.9, 0.9, 0.9, 0.9, 0.2, 0.6, 0.7, 0.8, 0.5, 0.9]
    >>> np.flatnonzero(fire(p)).tolist()
    [2, 7]
    """
    p = np.asarray(p_event, dtype=np.float64)
    if p.ndim not in (1, 2) or p.shape[-1] < 1:
        raise WindowBaselineError(f"The 'p_event' argument of fire must have shape (T,) or "
                                  f"(R, T); got {p.shape}")
    if not _is_real(threshold):
        raise WindowBaselineError(f"The 'threshold' argument of fire must be a number; got "
                                  f"{threshold!r}")
    if not _is_int(consecutive) or consecutive < 1:
        raise WindowBaselineError(f"The 'consecutive' argument of fire must be an integer >= 1; "
                                  f"got {consecutive!r}")
    p2 = p if p.ndim == 2 else p[None]
    R, T = p2.shape
    above = p2 > threshold                      # NaN > x is False
    if lengths is not None:
        L = np.asarray(lengths)
        if L.shape != (R,) or L.dtype.kind not in "iu":
            raise WindowBaselineError(f"The 'lengths' argument of fire must be integers of shape "
                                      f"({R},); got shape {L.shape} and dtype {L.dtype}")
        above &= np.arange(T)[None, :] < L[:, None]
    t = np.arange(T)
    last_below = np.where(above, -1, t[None, :])
    np.maximum.accumulate(last_below, axis=1, out=last_below)
    run = t[None, :] - last_below               # frames above in a row, ending at t
    out = above & (run == consecutive)
    return out if p.ndim == 2 else out[0]


# ---------------------------------------------------------------------------------------------
# The detector
# ---------------------------------------------------------------------------------------------

def _softmax(z: np.ndarray) -> np.ndarray:
    z = z - z.max(axis=-1, keepdims=True)
    e = np.exp(z)
    return e / e.sum(axis=-1, keepdims=True)


class WindowBaseline:
    """Sliding-window logistic detector (see the module docstring).

    Parameters
    ----------
    frame_rate : float
        Frames per second of the recordings it will see.
    window_s : float
        Window in seconds (0.5); :attr:`window` frames.
    threshold : float
        ``p(not background)`` above which a frame counts (0.5).
    consecutive : int
        Frames above the threshold in a row before it fires (3).
    C : float
        Inverse regularisation of the logistic regression (1.0).
    max_iter : int
        Iterations of its solver (1000).
    class_weight : None or 'balanced'
        Passed to scikit-learn (None: every frame counts once).
    max_frames : int or None
        Training frames used at most, drawn uniformly (seeded) when there are
        more (200,000); None uses all.
    seed : int
        The draw of the training frames.

    Attributes
    ----------
    n_classes_ : int
        ``k``, the background included.
    classes_ : ndarray of int
        The classes seen in training (the others get probability 0).
    n_channels_ : int
    feature_mean_, feature_scale_ : ndarray, shape (5·C,)
    coef_ : ndarray, shape (1 or k', 5·C)
    intercept_ : ndarray, shape (1 or k',)
    n_frames_ : int
        Training frames used.
    """

    def __init__(self, frame_rate: float, *, window_s: float = 0.5, threshold: float = 0.5,
                 consecutive: int = 3, C: float = 1.0, max_iter: int = 1000,
                 class_weight: str | None = None, max_frames: int | None = 200_000,
                 seed: int = 0) -> None:
        owner = "WindowBaseline"
        checks = [
            ("frame_rate", _is_real(frame_rate) and frame_rate > 0, "a positive number"),
            ("window_s", _is_real(window_s) and window_s > 0, "a positive number of seconds"),
            ("threshold", _is_real(threshold) and 0 <= threshold < 1, "a number in [0, 1)"),
            ("consecutive", _is_int(consecutive) and consecutive >= 1, "an integer >= 1"),
            ("C", _is_real(C) and C > 0, "a positive number"),
            ("max_iter", _is_int(max_iter) and max_iter >= 1, "an integer >= 1"),
            ("class_weight", class_weight in (None, "balanced"), "None or 'balanced'"),
            ("max_frames", max_frames is None or (_is_int(max_frames) and max_frames >= 2),
             "None or an integer >= 2"),
            ("seed", _is_int(seed) and seed >= 0, "an integer >= 0"),
        ]
        for name, ok, want in checks:
            if not ok:
                raise WindowBaselineError(f"The {name!r} parameter of {owner} must be {want}; "
                                          f"got {locals()[name]!r}")
        self.frame_rate = float(frame_rate)
        self.window_s = float(window_s)
        self.threshold = float(threshold)
        self.consecutive = int(consecutive)
        self.C = float(C)
        self.max_iter = int(max_iter)
        self.class_weight = class_weight
        self.max_frames = None if max_frames is None else int(max_frames)
        self.seed = int(seed)
        self.n_classes_: int | None = None

    @property
    def window(self) -> int:
        """The window in frames (:func:`window_frames`)."""
        return window_frames(self.frame_rate, self.window_s)

    def get_params(self) -> dict[str, Any]:
        """The constructor's parameters."""
        return {"frame_rate": self.frame_rate, "window_s": self.window_s,
                "threshold": self.threshold, "consecutive": self.consecutive, "C": self.C,
                "max_iter": self.max_iter, "class_weight": self.class_weight,
                "max_frames": self.max_frames, "seed": self.seed}

    def __repr__(self) -> str:
        state = f", fitted on {self.n_frames_} frames" if self.is_fitted else ""
        return (f"WindowBaseline(frame_rate={self.frame_rate:g}, window={self.window} frames, "
                f"threshold={self.threshold:g}, consecutive={self.consecutive}{state})")

    @property
    def is_fitted(self) -> bool:
        """Whether :meth:`fit` (or :meth:`load`) has run."""
        return self.n_classes_ is not None

    def _require_fitted(self, what: str) -> None:
        if not self.is_fitted:
            raise WindowBaselineError(f"WindowBaseline.{what}: the detector is not fitted; call "
                                      f"fit(X, y) first")

    # -- fitting -------------------------------------------------------------------------------
    def fit(self, X: Any, y: Any, lengths: Any = None, *, n_classes: int | None = None
            ) -> WindowBaseline:
        """Fit the classifier on every frame of the training recordings.

        Parameters
        ----------
        X : array_like, shape (R, T, C) or (T, C)
        y : array_like of int, shape (R, T) or (T,)
            The class of each frame: 0 background, ``1 .. k-1`` inside an event
            of that label; -1 (e.g. padding, or
            ``FramedRecordings.frame_labels()``'s padding) is left out.
        lengths : array_like of int, shape (R,), optional
            Default one past each recording's last frame with a finite value.
        n_classes : int, optional
            ``k``; default ``max(y) + 1``.

        Returns
        -------
        self

        Raises
        ------
        WindowBaselineError
            Shapes that do not match, labels out of range, fewer than two
            classes among the training frames.
        """
        owner = "WindowBaseline.fit"
        arr = _signal(X, owner)
        L = _lengths(lengths, arr, owner)
        lab = np.asarray(y)
        lab = lab if lab.ndim == 2 else lab[None] if lab.ndim == 1 else lab
        if lab.shape != arr.shape[:2] or lab.dtype.kind not in "iu":
            raise WindowBaselineError(f"The 'y' argument of {owner} must be integer labels of "
                                      f"shape {arr.shape[:2] if np.ndim(X) == 3 else arr.shape[1:2]}"
                                      f" (one per frame); got shape {np.shape(y)} and dtype "
                                      f"{lab.dtype}")
        lab = lab.astype(np.int64)
        use = (np.arange(arr.shape[1])[None, :] < L[:, None]) & (lab >= 0)
        if (lab < -1).any():
            raise WindowBaselineError(f"The 'y' argument of {owner} must hold labels >= 0 (or -1 "
                                      f"for frames to leave out); got {int(lab.min())}")
        k = int(lab[use].max()) + 1 if use.any() else 0
        if n_classes is not None:
            if not _is_int(n_classes) or n_classes < max(k, 2):
                raise WindowBaselineError(f"The 'n_classes' argument of {owner} must be an "
                                          f"integer >= 2 and > every label (max {k - 1}); got "
                                          f"{n_classes!r}")
            k = int(n_classes)
        present = np.unique(lab[use])
        if present.size < 2:
            raise WindowBaselineError(f"{owner}: the training frames must hold at least two "
                                      f"classes (background and an event); got "
                                      f"{present.tolist()}")
        rows, ts = np.nonzero(use)
        if self.max_frames is not None and rows.size > self.max_frames:
            pick = np.sort(np.random.default_rng(self.seed).choice(rows.size, self.max_frames,
                                                                   replace=False))
            rows, ts = rows[pick], ts[pick]
        F = np.empty((rows.size, 5 * arr.shape[-1]))
        for r in np.unique(rows):  # one recording's windows at a time: memory of one recording
            mine = rows == r
            F[mine] = _one_recording(arr[r, : L[r]], self.window)[ts[mine]]
        target = lab[rows, ts]
        seen = ~np.isnan(F)
        cnt = seen.sum(axis=0)
        mean = np.where(cnt > 0, np.sum(np.where(seen, F, 0.0), axis=0) / np.maximum(cnt, 1), 0.0)
        dev = np.where(seen, F - mean, 0.0)
        scale = np.sqrt(np.sum(dev * dev, axis=0) / np.maximum(cnt, 1))
        scale = np.where(scale > 1e-12, scale, 1.0)
        Z = np.where(seen, (F - mean) / scale, 0.0)
        from sklearn.linear_model import LogisticRegression

        clf = LogisticRegression(C=self.C, max_iter=self.max_iter,
                                 class_weight=self.class_weight).fit(Z, target)
        self.n_classes_ = k
        self.n_channels_ = int(arr.shape[-1])
        self.classes_ = np.asarray(clf.classes_, dtype=np.int64)
        self.coef_ = np.array(clf.coef_, dtype=np.float64)
        self.intercept_ = np.array(clf.intercept_, dtype=np.float64)
        self.feature_mean_ = mean.astype(np.float64)
        self.feature_scale_ = scale.astype(np.float64)
        self.n_frames_ = int(target.size)
        return self

    # -- prediction ----------------------------------------------------------------------------
    def _input(self, X: Any, lengths: Any, owner: str) -> tuple[np.ndarray, np.ndarray]:
        self._require_fitted(owner.split(".")[-1])
        arr = _signal(X, owner)
        if arr.shape[-1] != self.n_channels_:
            raise WindowBaselineError(f"The 'X' argument of {owner} must have "
                                      f"{self.n_channels_} channels (as in training); got "
                                      f"{arr.shape[-1]}")
        return arr, _lengths(lengths, arr, owner)

    def _proba(self, arr: np.ndarray, L: np.ndarray) -> np.ndarray:
        R, T, _ = arr.shape
        out = np.full((R, T, self.n_classes_), np.nan)
        for r in range(R):  # the (T, 5C) features of one recording at a time
            Z = (_one_recording(arr[r, : L[r]], self.window) - self.feature_mean_) \
                / self.feature_scale_
            Z = np.where(np.isnan(Z), 0.0, Z)
            z = Z @ self.coef_.T + self.intercept_
            if self.coef_.shape[0] == 1:
                p1 = 1.0 / (1.0 + np.exp(-z[:, 0]))
                p = np.stack([1.0 - p1, p1], axis=-1)
            else:
                p = _softmax(z)
            block = np.zeros((int(L[r]), self.n_classes_))
            block[:, self.classes_] = p
            out[r, : L[r]] = block
        return out

    def predict_proba(self, X: Any, lengths: Any = None) -> np.ndarray:
        """``p(class | window)`` per frame, shape ``X.shape[:-1] + (k,)``; NaN after each
        recording's length. Causal."""
        arr, L = self._input(X, lengths, "WindowBaseline.predict_proba")
        p = self._proba(arr, L)
        return p if np.ndim(X) == 3 else p[0]

    def event_probability(self, X: Any, lengths: Any = None) -> np.ndarray:
        """``p(not background) = 1 - p(0)`` per frame, shape ``X.shape[:-1]``; NaN after
        each recording's length."""
        arr, L = self._input(X, lengths, "WindowBaseline.event_probability")
        p = 1.0 - self._proba(arr, L)[..., 0]
        return p if np.ndim(X) == 3 else p[0]

    def triggers(self, X: Any, lengths: Any = None) -> Triggers:
        """Run the detector over whole recordings: where it fires, with which label.

        Parameters
        ----------
        X : array_like, shape (R, T, C) or (T, C)
        lengths : array_like of int, shape (R,), optional

        Returns
        -------
        Triggers
            Ordered by recording and frame; ``recording`` the row of ``X`` (0
            for a single recording).
        """
        arr, L = self._input(X, lengths, "WindowBaseline.triggers")
        p = self._proba(arr, L)
        p_event = 1.0 - p[..., 0]
        rows, frames = np.nonzero(fire(p_event, self.threshold, self.consecutive, L))
        at = p[rows, frames]
        label = (np.argmax(at[:, 1:], axis=1) + 1) if at.size else np.zeros(0, dtype=np.int64)
        return Triggers(rows.astype(np.int64), frames.astype(np.int64), label.astype(np.int64),
                        p_event[rows, frames].astype(np.float64))

    # -- files ---------------------------------------------------------------------------------
    @staticmethod
    def _paths(path: str | os.PathLike[str]) -> tuple[Path, Path]:
        return file_pair(path, "window_baseline")

    def save(self, path: str | os.PathLike[str]) -> Path:
        """Write the fitted detector: a JSON config and an ``.npz`` of arrays, no pickle.

        ``path`` ends in ``.json`` or ``.npz`` (the other file goes beside it), or
        is a directory (created; ``window_baseline.json`` and ``.npz``). Each
        file is written atomically. Returns the config file.
        """
        self._require_fitted("save")
        config_path, arrays_path = self._paths(path)
        arrays = {"coef": self.coef_, "intercept": self.intercept_, "classes": self.classes_,
                  "feature_mean": self.feature_mean_, "feature_scale": self.feature_scale_}
        config = {"format": _FORMAT, "version": _FORMAT_VERSION, "arrays": arrays_path.name,
                  "params": self.get_params(),
                  "fitted": {"n_classes_": self.n_classes_, "n_channels_": self.n_channels_,
                             "n_frames_": self.n_frames_}}
        return write_pair(config_path, arrays_path, config, arrays, "WindowBaseline")

    @classmethod
    def load(cls, path: str | os.PathLike[str]) -> WindowBaseline:
        """Load a detector written by :meth:`save` (JSON and ``numpy.load(allow_pickle=False)``).

        Raises
        ------
        WindowBaselineFileError
            A missing or unreadable file, another format or version, arrays that
            do not match the config; naming the file.
        """
        config_path, _ = cls._paths(path)
        config = read_config(config_path, WindowBaselineFileError, _FORMAT, _FORMAT_VERSION,
                             "a window-baseline config")
        try:
            det = cls(**config["params"])
            fitted = config["fitted"]
            k, C = int(fitted["n_classes_"]), int(fitted["n_channels_"])
            n_frames = int(fitted["n_frames_"])
            name = config["arrays"]
        except (KeyError, TypeError, ValueError) as exc:
            raise WindowBaselineFileError(config_path, f"incomplete or invalid config "
                                          f"({type(exc).__name__}: {exc})") from None
        arrays_path, arrays = read_arrays(config_path, name, WindowBaselineFileError)
        F = 5 * C
        classes = arrays.get("classes")
        ok_classes = (classes is not None and classes.ndim == 1 and classes.dtype.kind in "iu"
                      and 2 <= classes.size <= k and (np.diff(classes) > 0).all()
                      and classes.min() >= 0 and classes.max() < k)
        rows = 1 if ok_classes and classes.size == 2 else (classes.size if ok_classes else -1)
        want = {"coef": (rows, F), "intercept": (rows,), "feature_mean": (F,),
                "feature_scale": (F,)}
        bad = [key for key, shape in want.items()
               if key not in arrays or arrays[key].shape != shape
               or arrays[key].dtype.kind != "f" or not np.isfinite(arrays[key]).all()]
        if not ok_classes or bad or k < 2 or C < 1:
            raise WindowBaselineFileError(arrays_path, f"arrays do not match the config (k={k}, "
                                          f"C={C}): bad {['classes'] if not ok_classes else bad}")
        if not (arrays["feature_scale"] > 0).all():
            raise WindowBaselineFileError(arrays_path, "feature_scale must be positive")
        det.n_classes_, det.n_channels_, det.n_frames_ = k, C, n_frames
        det.classes_ = classes.astype(np.int64)
        det.coef_ = arrays["coef"].astype(np.float64)
        det.intercept_ = arrays["intercept"].astype(np.float64)
        det.feature_mean_ = arrays["feature_mean"].astype(np.float64)
        det.feature_scale_ = arrays["feature_scale"].astype(np.float64)
        return det
