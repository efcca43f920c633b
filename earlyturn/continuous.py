"""Continuous detection on whole recordings: an evidential detector and its "act now" rule.

A robot never gets segments; it gets streams. :class:`ContinuousFusion` reads
whole recordings frame by frame, causally, with no knowledge of where events
start or end, and gives at every frame

- the fused mass over ``Frame(classes)`` (``classes[0]`` the background),
- the conflict ``K`` of the frame's Dempster combination,
- ``bel`` and ``pl`` of **a request** (the set of the non-background classes),
- the pignistic probabilities of the classes,

and an "act now" trigger (:class:`ActRule`) that fires at most once per
request when the evidence is strong enough, naming the class.

Sources (all causal, one mass per frame)
----------------------------------------
Window statistics (:func:`predictors.window_baseline.window_statistics`: per
channel mean, std, min, max, last - first) over the trailing
``windows_s`` (0.5 s and 2 s, in frames from the recordings' frame rate):

- ``logistic:<sensor>``: a logistic regression on one sensor's channels,
- ``logistic:all`` and ``boosting:all``: a logistic regression and
  scikit-learn's ``HistGradientBoostingClassifier`` (exported to numpy,
  :class:`predictors.prefix_stats.TreeEnsemble`, no pickle) on all channels.

Each gives k-class probabilities, read as a Bayesian mass. A sensor source is
vacuous at a frame where all of its sensor's channels are missing (a
dropout); the all-channel sources where any sensor is. Single missing values
are held from the channel's last value.

Fusion
------
:class:`evidence.calibration.FusionCalibrator`: per-class contextual
discounting of every source (classical beyond ``PER_CLASS_LIMIT`` = 8
classes), Dempster's rule, and the previous fused mass as one more source
discounted by a fitted ``ρ`` (``recursion=True``: a forgetting with half-life
``ln ½ / ln ρ`` frames, no restarts).

**Time dependence is off** (``time_dependent=False``). The calibrator's time
axis is "frames seen", which on a segment is the progress of the event. On a
stream it is the time since the stream began, which says nothing about where
a request is: a reliability that changed with it would only learn when the
recordings of the training subjects happened to start. And the calibrator
is fitted on short windows of frames (below), in which "frames seen" is the
position inside the window, which does not exist on the stream.

How it is fitted (:meth:`ContinuousFusion.fit`, training subjects only)
-----------------------------------------------------------------------
1. A seeded quarter of the training subjects is held out
   (:func:`earlyturn.stack.validation_subjects`; at least one, never all).
2. The sources are fitted on the other training subjects' frames (each
   labelled with its class; at most ``max_train_frames`` frames, seeded).
3. On the held-out subjects' recordings every scored frame becomes one row
   of the calibrator: the last ``W`` frames of source masses (``history_s``,
   2 s; fewer at a recording's start) with ``at`` the row's last index and
   ``y`` that frame's label. Rows are drawn seeded and balanced over the
   classes (the background one of them), at most ``max_rows`` and at most
   ``memory_values`` float64 values in all. The recursion of a row starts
   vacuous at its first frame, so a half-life much longer than ``W`` is
   truncated in the fit (``results`` report ``ρ**W``).
4. The act-now rule is fitted on the fused output of the held-out subjects'
   whole recordings (:func:`fit_rule`).
5. The sources are refitted on all training subjects; the calibrator and the
   rule are kept.

Outputs
-------
:meth:`ContinuousFusion.run` (a batch of recordings, one recording at a time
in memory) and :meth:`ContinuousFusion.step` (one frame of M streams) give
the same numbers (to rounding; tested to 1e-9). Files: a JSON config and an
``.npz`` of arrays, no pickle (:meth:`save`, :meth:`load`).

The act-now rule
----------------
The rule watches **the belief of a request**, ``bel(R)`` with ``R`` the set
of non-background classes. Belief counts only the evidence committed to a
request; the mass a discounted, conflicting or dropped source leaves on
ignorance (Ω) does not raise it, so the robot does not act on "I do not
know". Plausibility would rise exactly then (``pl(R) = 1 - m({background})``
grows with ignorance), and the pignistic probability gives half of the
ignorance to a request. ``pl`` stays in the outputs as the upper end of the
interval (e.g. to hold back other actions). See :class:`ActRule`.
"""

from __future__ import annotations

import json
import math
import os
import zipfile
from collections.abc import Sequence
from dataclasses import asdict, dataclass, field, fields
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np

from earlyturn.errors import EarlyturnError

__all__ = ["ContinuousError", "ContinuousFileError", "DetectionCost", "ActRule",
           "ContinuousSettings", "ContinuousOutput", "StepOutput", "ContinuousFusion",
           "fire_rule", "rule_cost", "fit_rule", "request_scores"]

_FORMAT = "earlyturn.continuous"
_FORMAT_VERSION = 1


class ContinuousError(EarlyturnError):
    """Input, parameters or a state the continuous detector cannot work with."""


class ContinuousFileError(ContinuousError):
    """A continuous-detector file that is missing, unreadable or inconsistent (``.path``)."""

    def __init__(self, path: str | os.PathLike[str], problem: str) -> None:
        self.path = os.fspath(path)
        super().__init__(f"continuous detector file {self.path!r}: {problem}")


def _is_real(v: Any) -> bool:
    return (isinstance(v, (int, float, np.integer, np.floating)) and not isinstance(v, bool)
            and math.isfinite(float(v)))


def _is_int(v: Any) -> bool:
    return isinstance(v, (int, np.integer)) and not isinstance(v, bool)


# ---------------------------------------------------------------------------------------------
# The rule and its cost
# ---------------------------------------------------------------------------------------------

@dataclass(frozen=True)
class DetectionCost:
    """What a detector's mistakes cost, to fit the act-now rule (:func:`fit_rule`).

    Defaults: a false alarm and a missed request cost the same (``1``), so the
    fit trades them as the event F1 does; each frame of delay before the
    detecting trigger costs ``0.01`` (a request detected 1 s late at 20
    frames/s costs a fifth of a miss: latency counts, but never more than
    finding the request at all); a repeat (a second trigger inside a request
    already detected) ``0.5``, since acting twice on one request is half a
    wrong action.
    """

    false_alarm: float = 1.0
    miss: float = 1.0
    delay: float = 0.01
    repeat: float = 0.5

    def __post_init__(self) -> None:
        for f in fields(self):
            v = getattr(self, f.name)
            if not _is_real(v) or v < 0:
                raise ContinuousError(f"The {f.name!r} cost of DetectionCost must be a finite "
                                      f"number >= 0; got {v!r}")


@dataclass(frozen=True)
class ActRule:
    """Fire once when ``score > threshold`` for ``persistence`` frames; re-arm below
    ``rearm * threshold``.

    At every frame, in this order: a score below the re-arm level
    ``rearm * threshold`` re-arms the rule; a run counts the consecutive
    frames with ``score > threshold`` (a frame at or below it ends the run);
    an armed rule fires at the frame where the run reaches ``persistence``
    and is then disarmed. So it fires at most once per excursion of the score
    above the threshold, and once more only after the score fell below the
    re-arm level (hysteresis): one request, one action. NaN counts as a low
    score. Causal.
    """

    threshold: float = 0.5
    persistence: int = 3
    rearm: float = 1.0

    def __post_init__(self) -> None:
        if not _is_real(self.threshold) or not 0 <= self.threshold < 1:
            raise ContinuousError(f"ActRule: 'threshold' must be a number in [0, 1); got "
                                  f"{self.threshold!r}")
        if not _is_int(self.persistence) or self.persistence < 1:
            raise ContinuousError(f"ActRule: 'persistence' must be an integer >= 1 (frames); got "
                                  f"{self.persistence!r}")
        if not _is_real(self.rearm) or not 0 <= self.rearm <= 1:
            raise ContinuousError(f"ActRule: 'rearm' must be a number in [0, 1] (a fraction of "
                                  f"the threshold); got {self.rearm!r}")

    @property
    def rearm_level(self) -> float:
        """The score below which the rule re-arms."""
        return float(self.rearm) * float(self.threshold)


def _scores2d(score: Any, lengths: Any, owner: str) -> tuple[np.ndarray, np.ndarray]:
    s = np.asarray(score, dtype=np.float64)
    if s.ndim == 1:
        s = s[None]
    if s.ndim != 2 or s.shape[1] < 1:
        raise ContinuousError(f"The 'score' argument of {owner} must have shape (T,) or (R, T); "
                              f"got shape {np.shape(score)}")
    R, T = s.shape
    if lengths is None:
        L = np.full(R, T, dtype=np.int64)
    else:
        L = np.asarray(lengths).reshape(-1)
        if L.shape != (R,) or L.dtype.kind not in "iu" or (L < 0).any() or (L > T).any():
            raise ContinuousError(f"The 'lengths' argument of {owner} must be {R} integers in "
                                  f"0..{T}; got {np.asarray(lengths).tolist()!r}")
        L = L.astype(np.int64)
    return s, L


def fire_rule(score: Any, rule: ActRule, lengths: Any = None) -> np.ndarray:
    """Where :class:`ActRule` fires, bool, the shape of ``score`` ((T,) or (R, T)).

    Vectorised: a *candidate* is the frame where a run of ``score > threshold``
    reaches ``persistence`` frames; the rule fires at a candidate exactly when
    it is the first candidate since the last re-arm frame (``score <
    rearm_level``, the recording's start counting as one), because a re-arm
    frame is below the threshold and so ends every run. Equal to the state
    machine of :meth:`ContinuousFusion.step` (tested).
    """
    s, L = _scores2d(score, lengths, "fire_rule")
    R, T = s.shape
    valid = np.arange(T)[None, :] < L[:, None]
    s = np.where(valid & ~np.isnan(s), s, -np.inf)
    above = s > rule.threshold
    # run length of consecutive above-threshold frames ending at each frame
    idx = np.arange(T)[None, :]
    last_below = np.where(~above, idx, -1)
    np.maximum.accumulate(last_below, axis=1, out=last_below)
    run = idx - last_below
    cand = above & (run == rule.persistence)
    rearm = (s < rule.rearm_level) | (idx == 0)
    epoch = np.cumsum(rearm, axis=1)            # which re-arm a frame follows (1-based)
    out = np.zeros((R, T), dtype=bool)
    r, t = np.nonzero(cand)
    if r.size:
        key = r * (T + 1) + epoch[r, t]
        _, first = np.unique(key, return_index=True)   # nonzero is row-major: first in time
        out[r[first], t[first]] = True
    return out if np.ndim(score) == 2 else out[0]


def rule_cost(metrics: Any, cost: DetectionCost) -> float:
    """The cost of an :class:`~predictors.evaluation.EventMetrics`:
    ``C_fa·FA + C_miss·missed + C_d·Σ delay frames + C_repeat·repeats``, the delay of a
    detected event being ``frame - onset`` (0 when it fires at the onset)."""
    p = metrics.pooled
    lat = metrics.match.latency_frames
    delay = float(np.nansum(lat - 1.0)) if lat.size else 0.0
    return (cost.false_alarm * p["false_alarms"] + cost.miss * p["missed"]
            + cost.delay * delay + cost.repeat * p["repeats"])


#: The persistence grid of :func:`fit_rule`, seconds (at least one frame each).
PERSISTENCE_S: tuple[float, ...] = (0.0, 0.1, 0.2, 0.4)
#: The re-arm grid of :func:`fit_rule`, fractions of the threshold.
REARM: tuple[float, ...] = (0.5, 0.75, 1.0)


def _triggers_of(fired: np.ndarray, pignistic: np.ndarray | None, score: np.ndarray
                 ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    rows, frames = np.nonzero(fired)
    if pignistic is None or pignistic.shape[-1] <= 2:
        label = np.ones(rows.size, dtype=np.int64)
    else:
        label = np.argmax(pignistic[rows, frames, 1:], axis=-1).astype(np.int64) + 1
    return rows.astype(np.int64), frames.astype(np.int64), label, score[rows, frames]


def fit_rule(score: Any, events: Any, lengths: Any, frame_rate: float,
             cost: DetectionCost = DetectionCost(), *, pignistic: Any = None,
             thresholds: int = 60) -> tuple[ActRule, dict[str, Any]]:
    """The :class:`ActRule` of least :func:`rule_cost` on these recordings (a grid search).

    Thresholds: ``thresholds`` quantiles of the valid scores (evenly spaced
    in probability from 0.5 to 0.999, so the grid follows the scores' scale)
    and 0.05 .. 0.95 in steps of 0.05, and the largest score (a rule that never fires,
    when every trigger costs more than it saves); persistence :data:`PERSISTENCE_S`
    seconds; re-arm :data:`REARM`. Ties go to the higher threshold, then the
    shorter persistence. Scored by :func:`predictors.evaluation.event_metrics`
    with labels from ``pignistic`` (arg-max among the event classes).

    Returns
    -------
    (ActRule, dict)
        The rule and ``{"cost", "metrics" (pooled), "grid_size"}``.
    """
    from predictors.evaluation import event_metrics

    s, L = _scores2d(score, lengths, "fit_rule")
    valid = np.arange(s.shape[1])[None, :] < L[:, None]
    vals = s[valid & np.isfinite(s)]
    if not vals.size:
        raise ContinuousError("fit_rule: no finite score in the recordings")
    grid = np.unique(np.concatenate([np.round(np.concatenate([
        np.quantile(vals, np.linspace(0.5, 0.999, int(thresholds))),
        np.arange(0.05, 0.951, 0.05)]), 6), [vals.max()]]))
    grid = grid[(grid >= 0) & (grid < 1)]
    pig = None if pignistic is None else np.asarray(pignistic, dtype=np.float64)
    if pig is not None and pig.ndim == 2:
        pig = pig[None]
    persist = sorted({max(1, int(round(p * float(frame_rate)))) for p in PERSISTENCE_S})
    best: tuple[float, float, int, float] | None = None
    best_info: dict[str, Any] = {}
    for th in grid[::-1]:
        for p in persist:
            for ra in REARM:
                rule = ActRule(float(th), int(p), float(ra))
                rows, frames, label, _ = _triggers_of(fire_rule(s, rule, L), pig, s)
                m = event_metrics((rows, frames, label), events, L, frame_rate)
                c = rule_cost(m, cost)
                key = (c, -float(th), int(p), -float(ra))
                if best is None or key < best:
                    best = key
                    best_info = {"rule": rule, "cost": c, "metrics": dict(m.pooled)}
    assert best is not None  # the grid is never empty (0.05 .. 0.95 are in it)
    return best_info["rule"], {"cost": best_info["cost"], "metrics": best_info["metrics"],
                               "grid_size": int(grid.size * len(persist) * len(REARM))}


# ---------------------------------------------------------------------------------------------
# Masses and request scores
# ---------------------------------------------------------------------------------------------

def _pignistic_matrix(n: int) -> np.ndarray:
    idx = np.arange(1 << n)
    bits = ((idx[:, None] >> np.arange(n)[None, :]) & 1).astype(np.float64)
    size = bits.sum(axis=1, keepdims=True)
    return np.where(size > 0, bits / np.maximum(size, 1.0), 0.0)


def request_scores(mass: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(bel(R), pl(R), BetP)`` of normalised masses ``(..., 2**n)``, R the non-background
    set (every class but ``frame[0]``); BetP ``(..., n)``."""
    n = int(mass.shape[-1]).bit_length() - 1
    idx = np.arange(1 << n)
    inside = ((idx & 1) == 0) & (idx > 0)           # non-empty subsets of R
    hits = (idx & ~1) != 0                          # subsets meeting R
    bel = mass[..., inside].sum(axis=-1)
    pl = mass[..., hits].sum(axis=-1)
    return bel, pl, mass @ _pignistic_matrix(n)


# ---------------------------------------------------------------------------------------------
# Settings and outputs
# ---------------------------------------------------------------------------------------------

@dataclass(frozen=True)
class ContinuousSettings:
    """How :class:`ContinuousFusion` is built and fitted (one fixed procedure for every file).

    Attributes
    ----------
    windows_s : tuple of float
        Trailing windows of the window statistics, seconds (0.5, 2.0).
    history_s : float
        ``W``, the frames of source masses in one calibrator row, seconds (2.0).
    max_train_frames : int
        Training frames of the sources, seeded draw (20,000).
    max_rows : int
        Calibrator rows, balanced over the classes (3,000).
    memory_values : int
        Most float64 values of the calibrator's rows (``rows · W · S · 2**k``; 2**23,
        64 MiB).
    boosting_iter, learning_rate : int, float
        The gradient boosting's iterations (100) and learning rate (0.1).
    C : float
        Inverse regularisation of the logistic regressions (1.0).
    validation_fraction : float
        Share of the training subjects held out for the fusion and the rule (0.25).
    cost : DetectionCost
        What the act-now rule minimises.
    seed : int
    """

    windows_s: tuple[float, ...] = (0.5, 2.0)
    history_s: float = 2.0
    max_train_frames: int = 20_000
    max_rows: int = 3_000
    memory_values: int = 1 << 23
    boosting_iter: int = 100
    learning_rate: float = 0.1
    C: float = 1.0
    validation_fraction: float = 0.25
    cost: DetectionCost = field(default_factory=DetectionCost)
    seed: int = 0

    def __post_init__(self) -> None:
        ws = self.windows_s
        if not isinstance(ws, (tuple, list)) or not ws or not all(_is_real(w) and w > 0
                                                                  for w in ws):
            raise ContinuousError(f"ContinuousSettings: 'windows_s' must be positive seconds, at "
                                  f"least one; got {ws!r}")
        object.__setattr__(self, "windows_s", tuple(float(w) for w in ws))
        if isinstance(self.cost, dict):
            object.__setattr__(self, "cost", DetectionCost(**self.cost))
        checks = [("history_s", _is_real(self.history_s) and self.history_s > 0),
                  ("max_train_frames", _is_int(self.max_train_frames) and self.max_train_frames >= 10),
                  ("max_rows", _is_int(self.max_rows) and self.max_rows >= 2),
                  ("memory_values", _is_int(self.memory_values) and self.memory_values >= 1),
                  ("boosting_iter", _is_int(self.boosting_iter) and self.boosting_iter >= 1),
                  ("learning_rate", _is_real(self.learning_rate) and self.learning_rate > 0),
                  ("C", _is_real(self.C) and self.C > 0),
                  ("validation_fraction", _is_real(self.validation_fraction)
                   and 0 < self.validation_fraction < 1),
                  ("seed", _is_int(self.seed))]
        for name, ok in checks:
            if not ok:
                raise ContinuousError(f"ContinuousSettings: bad {name!r}: "
                                      f"{getattr(self, name)!r}")
        if not isinstance(self.cost, DetectionCost):
            raise ContinuousError(f"ContinuousSettings: 'cost' must be a DetectionCost; got "
                                  f"{type(self.cost).__name__}")

    def to_dict(self) -> dict[str, Any]:
        d = asdict(self)
        d["windows_s"] = list(self.windows_s)
        return d


class ContinuousOutput(NamedTuple):
    """Per-frame outputs of :meth:`ContinuousFusion.run` (NaN after each recording's
    length; the mass is vacuous there)."""

    mass: np.ndarray         #: (R, T, 2**k) fused mass over Frame(classes)
    conflict: np.ndarray     #: (R, T) K of the frame's combination
    belief: np.ndarray       #: (R, T) bel of a request (the non-background set)
    plausibility: np.ndarray  #: (R, T) pl of a request
    pignistic: np.ndarray    #: (R, T, k)
    fired: np.ndarray        #: (R, T) bool, where the act-now rule fires
    lengths: np.ndarray      #: (R,)


class StepOutput(NamedTuple):
    """One frame of M streams (:meth:`ContinuousFusion.step`)."""

    mass: np.ndarray         #: (M, 2**k)
    conflict: np.ndarray     #: (M,)
    belief: np.ndarray       #: (M,)
    plausibility: np.ndarray  #: (M,)
    pignistic: np.ndarray    #: (M, k)
    fired: np.ndarray        #: (M,) bool
    label: np.ndarray        #: (M,) int, the class it names where it fired (0 elsewhere)


# ---------------------------------------------------------------------------------------------
# Sources
# ---------------------------------------------------------------------------------------------

@dataclass
class _Source:
    name: str
    kind: str                     # 'logistic' or 'boosting'
    columns: np.ndarray           # channel indices it reads
    sensors: tuple[int, ...]      # sensor indices whose dropout makes it vacuous
    mean: np.ndarray | None = None
    scale: np.ndarray | None = None
    coef: np.ndarray | None = None
    intercept: np.ndarray | None = None
    classes: np.ndarray | None = None
    trees: Any = None
    _index: dict = field(default_factory=dict, repr=False, compare=False)

    def feature_index(self, C: int, n_windows: int) -> np.ndarray:
        """Columns of the stacked window statistics ``(T, n_windows · 5C)`` it reads
        (computed once per layout: the streaming step asks for it every frame)."""
        key = (int(C), int(n_windows))
        got = self._index.get(key)
        if got is None:
            per = [w * 5 * C + s * C + self.columns for w in range(n_windows)
                   for s in range(5)]
            got = self._index[key] = np.concatenate(per)
            got.setflags(write=False)
        return got

    def proba(self, F: np.ndarray, k: int) -> np.ndarray:
        Z = (F - self.mean) / self.scale
        Z = np.where(np.isnan(Z), 0.0, Z)
        if self.kind == "logistic":
            z = Z @ self.coef.T + self.intercept
            if self.coef.shape[0] == 1:
                p1 = 1.0 / (1.0 + np.exp(-z[:, 0]))
                p = np.stack([1.0 - p1, p1], axis=-1)
            else:
                e = np.exp(z - z.max(axis=-1, keepdims=True))
                p = e / e.sum(axis=-1, keepdims=True)
        else:
            p = self.trees.predict_proba(Z)
        out = np.zeros((Z.shape[0], k))
        out[:, self.classes] = p
        return out


def _window_stats_one(x: np.ndarray, windows: Sequence[int]) -> np.ndarray:
    from predictors.window_baseline import _one_recording

    return np.concatenate([_one_recording(x, int(w)) for w in windows], axis=1)


def _last_window_stats(x: np.ndarray, w: int) -> np.ndarray:
    """The last row of ``predictors.window_baseline._one_recording(x, w)``, (5C,), computed
    for that row alone (O(C·w) instead of O(T·C·w)): the same padded sliding view, one
    window, the same reductions in the same order, so the same bits (tested against
    ``_one_recording``). What :meth:`ContinuousFusion.step` needs per frame."""
    from predictors.window_baseline import _stats_of_windows, _trailing_windows

    return _stats_of_windows(_trailing_windows(x, w, last_only=True)).reshape(5 * x.shape[1])


# ---------------------------------------------------------------------------------------------
# The detector
# ---------------------------------------------------------------------------------------------

class ContinuousFusion:
    """The evidential detector on whole recordings (see the module docstring).

    Parameters
    ----------
    settings : ContinuousSettings, optional

    Attributes (after :meth:`fit` or :meth:`load`)
    ----------------------------------------------
    classes_, channels_, sensors_ : list of str
    frame_rate_ : float
    windows_ : list of int
        The windows in frames.
    history_ : int
        ``W`` in frames.
    source_names_ : list of str
    calibrator_ : evidence.calibration.FusionCalibrator
    rule_ : ActRule
    info_ : dict
        What the fit did (validation subjects, rows, half-life, the rule's fit).
    """

    def __init__(self, settings: ContinuousSettings | None = None) -> None:
        if settings is None:
            settings = ContinuousSettings()
        if not isinstance(settings, ContinuousSettings):
            raise ContinuousError(f"ContinuousFusion: 'settings' must be ContinuousSettings; got "
                                  f"{type(settings).__name__}")
        self.settings = settings
        self._sources: list[_Source] | None = None
        self._stream: dict[str, Any] | None = None

    def __repr__(self) -> str:
        if not self.is_fitted:
            return "ContinuousFusion(unfitted)"
        return (f"ContinuousFusion(classes={self.classes_}, sources={self.source_names_}, "
                f"half_life={self.half_life_:.3g} frames, rule={self.rule_})")

    @property
    def is_fitted(self) -> bool:
        return self._sources is not None and hasattr(self, "rule_")

    def _require_fitted(self, what: str) -> None:
        if not self.is_fitted:
            raise ContinuousError(f"ContinuousFusion.{what}: the detector is not fitted; call "
                                  f"fit(recordings) or ContinuousFusion.load(path) first")

    @property
    def n_classes(self) -> int:
        return len(self.classes_)

    @property
    def half_life_(self) -> float:
        """The fitted forgetting's half-life, frames."""
        return float(self.calibrator_.half_life_)

    # -- building blocks -----------------------------------------------------------------------
    def _layout(self, recs: Any) -> None:
        self.classes_ = [str(c) for c in recs.classes]
        self.channels_ = [str(c) for c in recs.channels]
        self.sensors_ = [str(s) for s in recs.sensors]
        self.frame_rate_ = float(recs.frame_rate)
        from predictors.window_baseline import window_frames

        self.windows_ = [window_frames(self.frame_rate_, w) for w in self.settings.windows_s]
        self.history_ = window_frames(self.frame_rate_, self.settings.history_s)

    def _sensor_groups(self) -> list[np.ndarray]:
        names = list(dict.fromkeys(self.sensors_))
        sens = np.array(self.sensors_)
        return [np.flatnonzero(sens == s) for s in names]

    def _make_sources(self) -> list[_Source]:
        groups = self._sensor_groups()
        names = list(dict.fromkeys(self.sensors_))
        C = len(self.channels_)
        every = tuple(range(len(groups)))
        out = [_Source(f"logistic:{n}", "logistic", g, (i,))
               for i, (n, g) in enumerate(zip(names, groups))]
        out.append(_Source("logistic:all", "logistic", np.arange(C), every))
        out.append(_Source("boosting:all", "boosting", np.arange(C), every))
        return out

    def _features(self, x: np.ndarray) -> np.ndarray:
        return _window_stats_one(x, self.windows_)

    def _dropped(self, x: np.ndarray) -> np.ndarray:
        """(T, n_sensors) bool: every channel of the sensor missing at that frame."""
        return np.stack([np.isnan(x[:, g]).all(axis=1) for g in self._sensor_groups()], axis=1)

    def _source_masses(self, x: np.ndarray, sources: list[_Source]) -> np.ndarray:
        """(T, S, 2**k) masses of one recording's frames ``x`` (T, C)."""
        k = self.n_classes
        F = self._features(x)
        drop = self._dropped(x)
        return self._masses_from(F, drop, sources, k)

    def _masses_from(self, F: np.ndarray, drop: np.ndarray, sources: list[_Source], k: int
                     ) -> np.ndarray:
        C, nw = len(self.channels_), len(self.windows_)
        out = np.zeros((F.shape[0], len(sources), 1 << k))
        singles = 1 << np.arange(k)
        for j, src in enumerate(sources):
            p = src.proba(F[:, src.feature_index(C, nw)], k)
            out[:, j, singles] = p
            gone = drop[:, list(src.sensors)].any(axis=1)
            if gone.any():
                out[gone, j] = 0.0
                out[gone, j, -1] = 1.0
        return out

    def _fit_sources(self, recs: Any) -> list[_Source]:
        """Fit every source on the frames of ``recs`` (seeded draw of at most
        ``max_train_frames``)."""
        from sklearn.ensemble import HistGradientBoostingClassifier
        from sklearn.linear_model import LogisticRegression

        from predictors.prefix_stats import TreeEnsemble

        st = self.settings
        labels = recs.frame_labels()
        rows, ts = np.nonzero(labels >= 0)
        rng = np.random.default_rng(st.seed + 7)
        if rows.size > st.max_train_frames:
            pick = np.sort(rng.choice(rows.size, st.max_train_frames, replace=False))
            rows, ts = rows[pick], ts[pick]
        y = labels[rows, ts]
        if np.unique(y).size < 2:
            raise ContinuousError(f"ContinuousFusion.fit: the training frames must hold at least "
                                  f"two classes (background and an event); got "
                                  f"{np.unique(y).tolist()}")
        C, nw = len(self.channels_), len(self.windows_)
        F = np.empty((rows.size, nw * 5 * C))
        for r in np.unique(rows):
            mine = rows == r
            F[mine] = self._features(recs.frames(int(r)).astype(np.float64))[ts[mine]]
        sources = self._make_sources()
        for src in sources:
            G = F[:, src.feature_index(C, nw)]
            seen = ~np.isnan(G)
            cnt = seen.sum(axis=0)
            mean = np.where(cnt > 0, np.where(seen, G, 0.0).sum(axis=0) / np.maximum(cnt, 1), 0.0)
            dev = np.where(seen, G - mean, 0.0)
            scale = np.sqrt((dev * dev).sum(axis=0) / np.maximum(cnt, 1))
            scale = np.where(scale > 1e-12, scale, 1.0)
            Z = np.where(seen, (G - mean) / scale, 0.0)
            src.mean, src.scale = mean, scale
            if src.kind == "logistic":
                clf = LogisticRegression(C=st.C, max_iter=1000).fit(Z, y)
                src.coef = np.array(clf.coef_, dtype=np.float64)
                src.intercept = np.array(clf.intercept_, dtype=np.float64)
            else:
                clf = HistGradientBoostingClassifier(max_iter=st.boosting_iter,
                                                     learning_rate=st.learning_rate,
                                                     random_state=st.seed).fit(Z, y)
                src.trees = TreeEnsemble.from_sklearn(clf)
            src.classes = np.asarray(clf.classes_, dtype=np.int64)
        return sources

    def _calibration_rows(self, recs: Any, masses: list[np.ndarray]
                          ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        st = self.settings
        k, W = self.n_classes, self.history_
        S = masses[0].shape[1]
        labels = recs.frame_labels()
        cap = max(2, min(st.max_rows, st.memory_values // max(1, W * S * (1 << k))))
        rng = np.random.default_rng(st.seed + 11)
        present = [c for c in range(k) if (labels == c).any()]
        per = max(1, cap // max(1, len(present)))
        picks = []
        for c in present:
            rr, tt = np.nonzero(labels == c)
            if rr.size > per:
                sel = np.sort(rng.choice(rr.size, per, replace=False))
                rr, tt = rr[sel], tt[sel]
            picks.append(np.stack([rr, tt, np.full(rr.size, c)], axis=1))
        pick = np.concatenate(picks)
        N = pick.shape[0]
        values = np.zeros((N, W, S, 1 << k))
        values[..., -1] = 1.0
        lengths = np.empty(N, dtype=np.int64)
        for i, (r, t, _) in enumerate(pick):
            a = max(0, int(t) - W + 1)
            n = int(t) - a + 1
            values[i, :n] = masses[int(r)][a: int(t) + 1]
            lengths[i] = n
        return values, pick[:, 2].astype(np.int64), lengths, (lengths - 1)[:, None]

    # -- fitting -------------------------------------------------------------------------------
    def fit(self, recordings: Any) -> ContinuousFusion:
        """Fit on the training subjects' recordings (a :class:`FramedRecordings`).

        See the module docstring for the procedure. Needs at least two
        subjects (one held out for the fusion and the rule) and events of at
        least one class.

        Raises
        ------
        ContinuousError
            Not FramedRecordings, one subject, no event in the training or the
            held-out subjects' recordings.
        """
        import time

        from evidence import Frame
        from evidence.calibration import FusionCalibrator

        from earlyturn.data.recordings_npz import FramedRecordings
        from earlyturn.stack import validation_subjects

        if not isinstance(recordings, FramedRecordings):
            raise ContinuousError(f"ContinuousFusion.fit: 'recordings' must be FramedRecordings; "
                                  f"got {type(recordings).__name__}")
        st = self.settings
        t0 = time.perf_counter()
        recs = recordings
        self._layout(recs)
        val = validation_subjects(recs.subject, st.validation_fraction, st.seed)
        if val.size == 0:
            raise ContinuousError(f"ContinuousFusion.fit: needs recordings of at least two "
                                  f"subjects (a quarter is held out to fit the fusion and the "
                                  f"rule); got subjects {list(recs.subjects)}")
        is_val = np.isin(recs.subject, val)
        inner, held = recs.subset(~is_val), recs.subset(is_val)
        if held.n_events == 0 or inner.n_events == 0:
            raise ContinuousError(f"ContinuousFusion.fit: both the held-out subjects "
                                  f"{val.tolist()} and the others need events; got "
                                  f"{held.n_events} and {inner.n_events}")
        sources = self._fit_sources(inner)
        t1 = time.perf_counter()
        masses = [self._source_masses(held.frames(r).astype(np.float64), sources)
                  for r in range(held.n_recordings)]
        values, y, lengths, at = self._calibration_rows(held, masses)
        names = [s.name for s in sources]
        cal = FusionCalibrator(Frame(self.classes_), sources=names, time_dependent=False,
                               recursion=True)
        cal.fit(values, y, lengths, at)
        self.calibrator_ = cal
        t2 = time.perf_counter()
        fused = [self._fuse(m) for m in masses]
        Tm = held.max_length
        bel = np.full((held.n_recordings, Tm), np.nan)
        pig = np.full((held.n_recordings, Tm, self.n_classes), np.nan)
        for r, (m, _) in enumerate(fused):
            b, _, p = request_scores(m)
            bel[r, : len(b)], pig[r, : len(b)] = b, p
        rule, rule_info = fit_rule(bel, held.events, held.lengths, self.frame_rate_, st.cost,
                                   pignistic=pig)
        self.rule_ = rule
        t3 = time.perf_counter()
        self._sources = self._fit_sources(recs)
        t4 = time.perf_counter()
        self.source_names_ = names
        rho = cal.recursion_reliability_
        self.info_ = {
            "validation_subjects": [str(v) for v in val.tolist()],
            "calibration_rows": int(values.shape[0]),
            "history_frames": int(self.history_),
            "windows_frames": list(self.windows_),
            "half_life_frames": self.half_life_,
            "half_life_seconds": self.half_life_ / self.frame_rate_,
            "recursion_reliability": rho,
            "rho_to_the_W": float(rho ** self.history_),
            "reliabilities": {n: cal.reliabilities(1)[j].tolist() for j, n in enumerate(names)},
            "calibration_nll": float(cal.data_nll_),
            "rule": asdict(rule),
            "rule_fit": rule_info,
            "seconds": {"sources": t1 - t0, "calibration": t2 - t1, "rule": t3 - t2,
                        "refit": t4 - t3},
        }
        self.reset()
        return self

    # -- running -------------------------------------------------------------------------------
    def _fuse(self, masses: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        m, K = self.calibrator_.transform(masses[None])
        return m[0], K[0]

    def _check_X(self, X: Any, owner: str) -> np.ndarray:
        try:
            arr = np.asarray(X, dtype=np.float64)
        except (TypeError, ValueError) as exc:
            raise ContinuousError(f"The 'X' argument of {owner} must be a float array (R, T, C) "
                                  f"or (T, C); got {type(X).__name__} ({exc})") from None
        if arr.ndim == 2:
            arr = arr[None]
        if arr.ndim != 3 or arr.shape[-1] != len(self.channels_) or arr.shape[1] < 1:
            raise ContinuousError(f"The 'X' argument of {owner} must have shape (R, T, "
                                  f"{len(self.channels_)}) or (T, {len(self.channels_)}) (the "
                                  f"channels it was fitted on); got shape {np.shape(X)}")
        if np.isinf(arr).any():
            raise ContinuousError(f"The 'X' argument of {owner} must be finite or NaN (missing)")
        return arr

    def run(self, X: Any, lengths: Any = None) -> ContinuousOutput:
        """Run over whole recordings ``X`` (R, T, C) (or one, (T, C)); causal.

        ``lengths`` default: one past each recording's last frame with a value.
        One recording's features and masses are in memory at a time.
        """
        self._require_fitted("run")
        from predictors.preprocess import infer_lengths

        arr = self._check_X(X, "ContinuousFusion.run")
        R, T, _ = arr.shape
        if lengths is None:
            L = infer_lengths(arr)
        else:
            L = np.asarray(lengths).reshape(-1)
            if L.shape != (R,) or L.dtype.kind not in "iu" or (L < 1).any() or (L > T).any():
                raise ContinuousError(f"The 'lengths' argument of ContinuousFusion.run must be "
                                      f"{R} integers in 1..{T}; got {np.asarray(lengths).tolist()}")
            L = L.astype(np.int64)
        k = self.n_classes
        mass = np.zeros((R, T, 1 << k))
        mass[..., -1] = 1.0
        K = np.full((R, T), np.nan)
        for r in range(R):
            n = int(L[r])
            m, kk = self._fuse(self._source_masses(arr[r, :n], self._sources))
            mass[r, :n], K[r, :n] = m, kk
        bel, pl, pig = request_scores(mass)
        pad = np.arange(T)[None, :] >= L[:, None]
        for a in (bel, pl, pig):
            a[pad] = np.nan
        fired = fire_rule(bel, self.rule_, L)
        out = ContinuousOutput(mass, K, bel, pl, pig, fired, L)
        return out

    def triggers(self, out: ContinuousOutput) -> tuple[np.ndarray, ...]:
        """``(recording, frame, label, score)`` of a :meth:`run`'s output: where it fired,
        the class it names (arg-max pignistic among the event classes) and ``bel``."""
        return _triggers_of(out.fired, out.pignistic, out.belief)

    # -- streaming -----------------------------------------------------------------------------
    def reset(self) -> None:
        """Forget the streams: the next :meth:`step` starts new ones."""
        self._stream = None
        if hasattr(self, "calibrator_"):
            self.calibrator_.reset()

    def step(self, x_t: Any) -> StepOutput:
        """One frame of M streams, ``x_t`` (M, C) (or (C,) for one): the same numbers as
        :meth:`run` on the frames so far (the first call after :meth:`reset` is frame 0)."""
        self._require_fitted("step")
        try:
            x = np.asarray(x_t, dtype=np.float64)
        except (TypeError, ValueError) as exc:
            raise ContinuousError(f"The 'x_t' argument of ContinuousFusion.step must be a float "
                                  f"array (M, C); got {type(x_t).__name__} ({exc})") from None
        single = x.ndim == 1
        x = x[None] if single else x
        C = len(self.channels_)
        if x.ndim != 2 or x.shape[1] != C or np.isinf(x).any():
            raise ContinuousError(f"The 'x_t' argument of ContinuousFusion.step must have shape "
                                  f"(M, {C}) or ({C},), finite or NaN; got shape {np.shape(x_t)}")
        M = x.shape[0]
        st = self._stream
        if st is None:
            wmax = max(self.windows_)
            st = self._stream = {"t": 0, "last": np.full((M, C), np.nan),
                                 "buf": np.full((M, wmax, C), np.nan),
                                 "run": np.zeros(M, dtype=np.int64),
                                 "armed": np.ones(M, dtype=bool)}
            self.calibrator_.reset()
        elif st["last"].shape[0] != M:
            raise ContinuousError(f"ContinuousFusion.step: the streams so far are "
                                  f"{st['last'].shape[0]}; got {M} (call reset() for new ones)")
        t = st["t"]
        held = np.where(np.isnan(x), st["last"], x)
        st["last"] = held
        buf = st["buf"]
        buf[:, :-1] = buf[:, 1:]
        buf[:, -1] = held
        n = min(t + 1, buf.shape[1])
        F = np.empty((M, len(self.windows_) * 5 * C))
        for i in range(M):
            parts = []
            for w in self.windows_:
                win = buf[i, buf.shape[1] - min(n, w):]
                parts.append(_last_window_stats(win, w))
            F[i] = np.concatenate(parts)
        drop = np.stack([np.isnan(x[:, g]).all(axis=1) for g in self._sensor_groups()], axis=1)
        values = self._masses_from(F, drop, self._sources, self.n_classes)
        m, K = self.calibrator_.step(values, t, return_conflict=True)
        bel, pl, pig = request_scores(m)
        rule = self.rule_
        s = np.where(np.isnan(bel), -np.inf, bel)
        rearm = s < rule.rearm_level
        st["armed"] |= rearm
        above = s > rule.threshold
        st["run"] = np.where(above, st["run"] + 1, 0)
        fired = st["armed"] & (st["run"] == rule.persistence)
        st["armed"] &= ~fired
        label = np.where(fired, np.argmax(pig[:, 1:], axis=-1) + 1 if self.n_classes > 2
                         else 1, 0).astype(np.int64)
        st["t"] = t + 1
        out = StepOutput(m, K, bel, pl, pig, fired, label)
        if single:
            out = StepOutput(*(a[0] for a in out))
        return out

    # -- files ---------------------------------------------------------------------------------
    @staticmethod
    def _paths(path: str | os.PathLike[str]) -> tuple[Path, Path]:
        path = Path(path)
        if path.suffix in (".json", ".npz"):
            return path.with_suffix(".json"), path.with_suffix(".npz")
        return path / "continuous.json", path / "continuous.npz"

    def save(self, path: str | os.PathLike[str]) -> Path:
        """Write a JSON config and an ``.npz`` of arrays (no pickle), each atomically.

        ``path`` ends in ``.json`` or ``.npz`` (the other file beside it) or is a
        directory (``continuous.json`` and ``continuous.npz``). Returns the config.
        """
        from evidence.files import atomic_write

        self._require_fitted("save")
        config_path, arrays_path = self._paths(path)
        arrays: dict[str, np.ndarray] = {}
        srcs = []
        for j, s in enumerate(self._sources):
            p = f"s{j}."
            arrays[p + "columns"] = np.asarray(s.columns, dtype=np.int64)
            arrays[p + "mean"], arrays[p + "scale"] = s.mean, s.scale
            arrays[p + "classes"] = s.classes
            meta: dict[str, Any] = {"name": s.name, "kind": s.kind, "sensors": list(s.sensors)}
            if s.kind == "logistic":
                arrays[p + "coef"], arrays[p + "intercept"] = s.coef, s.intercept
            else:
                for key, v in s.trees.arrays().items():
                    arrays[p + "trees." + key] = v
                meta["depth"] = int(s.trees.depth)
            srcs.append(meta)
        config = {"format": _FORMAT, "version": _FORMAT_VERSION, "arrays": arrays_path.name,
                  "settings": self.settings.to_dict(), "classes": self.classes_,
                  "channels": self.channels_, "sensors": self.sensors_,
                  "frame_rate": self.frame_rate_, "windows": self.windows_,
                  "history": self.history_, "sources": srcs,
                  "calibrator": self.calibrator_.to_dict(), "rule": asdict(self.rule_),
                  "info": _plain(getattr(self, "info_", {}))}
        text = json.dumps(config, indent=1)
        atomic_write(arrays_path, lambda f: np.savez(f, **arrays), parents=True)
        atomic_write(config_path, lambda f: f.write(text.encode("utf-8")), parents=True)
        return config_path

    @classmethod
    def load(cls, path: str | os.PathLike[str]) -> ContinuousFusion:
        """Load what :meth:`save` wrote (JSON and ``numpy.load(allow_pickle=False)``).

        Raises
        ------
        ContinuousFileError
            A missing or unreadable file, another format, arrays that do not
            match the config; naming the file.
        """
        from evidence.calibration import FusionCalibrator

        from predictors.prefix_stats import TreeEnsemble

        config_path, _ = cls._paths(path)
        try:
            config = json.loads(config_path.read_text(encoding="utf-8"))
        except FileNotFoundError:
            raise ContinuousFileError(config_path, "no such config file") from None
        except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
            raise ContinuousFileError(config_path, f"not a readable JSON config "
                                      f"({type(exc).__name__}: {exc})") from None
        if not isinstance(config, dict) or config.get("format") != _FORMAT \
                or config.get("version") != _FORMAT_VERSION:
            got = (config.get("format"), config.get("version")) if isinstance(config, dict) \
                else type(config).__name__
            raise ContinuousFileError(config_path, f"not a continuous-detector config (expected "
                                      f"format {_FORMAT!r} version {_FORMAT_VERSION}; got {got!r})")
        name = config.get("arrays")
        if not isinstance(name, str) or Path(name).name != name:
            raise ContinuousFileError(config_path, f"the arrays file must lie beside the config; "
                                      f"got {name!r}")
        arrays_path = config_path.parent / name
        try:
            with np.load(arrays_path, allow_pickle=False) as npz:
                arrays = {key: npz[key] for key in npz.files}
        except FileNotFoundError:
            raise ContinuousFileError(arrays_path, "no such arrays file") from None
        except (OSError, ValueError, EOFError, zipfile.BadZipFile) as exc:
            raise ContinuousFileError(arrays_path, f"not a readable .npz without pickled objects "
                                      f"({type(exc).__name__}: {exc})") from None
        try:
            det = cls(ContinuousSettings(**{**config["settings"],
                                            "windows_s": tuple(config["settings"]["windows_s"])}))
            det.classes_ = [str(c) for c in config["classes"]]
            det.channels_ = [str(c) for c in config["channels"]]
            det.sensors_ = [str(s) for s in config["sensors"]]
            det.frame_rate_ = float(config["frame_rate"])
            det.windows_ = [int(w) for w in config["windows"]]
            det.history_ = int(config["history"])
            det.calibrator_ = FusionCalibrator.from_dict(config["calibrator"])
            det.rule_ = ActRule(**config["rule"])
            det.info_ = config.get("info", {})
            sources = []
            C, nw, k = len(det.channels_), len(det.windows_), len(det.classes_)
            for j, meta in enumerate(config["sources"]):
                p = f"s{j}."
                src = _Source(str(meta["name"]), str(meta["kind"]),
                              arrays[p + "columns"].astype(np.int64),
                              tuple(int(v) for v in meta["sensors"]),
                              mean=arrays[p + "mean"].astype(np.float64),
                              scale=arrays[p + "scale"].astype(np.float64),
                              classes=arrays[p + "classes"].astype(np.int64))
                F = src.feature_index(C, nw).size
                if src.mean.shape != (F,) or src.scale.shape != (F,) \
                        or src.classes.min() < 0 or src.classes.max() >= k:
                    raise ValueError(f"source {src.name!r}: arrays of the wrong shape")
                if src.kind == "logistic":
                    src.coef = arrays[p + "coef"].astype(np.float64)
                    src.intercept = arrays[p + "intercept"].astype(np.float64)
                    rows = 1 if src.classes.size == 2 else src.classes.size
                    if src.coef.shape != (rows, F) or src.intercept.shape != (rows,):
                        raise ValueError(f"source {src.name!r}: coefficients of the wrong shape")
                elif src.kind == "boosting":
                    src.trees = TreeEnsemble(**{key: arrays[p + "trees." + key]
                                                for key in TreeEnsemble.ARRAYS},
                                             depth=int(meta["depth"]))
                else:
                    raise ValueError(f"unknown source kind {src.kind!r}")
                sources.append(src)
            if len(sources) != det.calibrator_.weights_.shape[0]:
                raise ValueError("the calibrator's sources do not match the sources")
        except ContinuousFileError:
            raise
        except (KeyError, TypeError, ValueError, IndexError) as exc:
            raise ContinuousFileError(config_path, f"incomplete or inconsistent model "
                                      f"({type(exc).__name__}: {exc})") from None
        det._sources = sources
        det.source_names_ = [s.name for s in sources]
        det.reset()
        return det


def _plain(obj: Any) -> Any:
    """JSON-ready copy: numpy scalars and arrays as Python values, NaN as None."""
    if isinstance(obj, dict):
        return {str(k): _plain(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_plain(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return _plain(obj.tolist())
    if isinstance(obj, (np.integer,)):
        return int(obj)
    if isinstance(obj, (float, np.floating)):
        v = float(obj)
        return v if math.isfinite(v) else None
    if isinstance(obj, ActRule):
        return asdict(obj)
    return obj
