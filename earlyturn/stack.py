"""The learned fusion: many evidence sources, discounted by what held-out subjects showed.

The paper fuses per-sensor LSTM softmax outputs — Bayesian masses, with no
ignorance — with a context prior and the undiscounted previous fused mass.
Such a fusion is as sure of itself as its most confident source and locks
early mistakes in. The learned fusion keeps Dempster's rule but lets each
source say how far it can be trusted, per class and by how many frames it has
seen, and lets held-out data decide:

1. **Validation subjects.** Inside each outer fold, :func:`validation_subjects`
   holds out a seeded ``val_fraction`` of the *training* subjects (never the
   test subject). The per-sensor LSTMs early-stop on them (the fusion
   model trains them with these ``val_groups``).
2. **Candidate sources** (:data:`earlyturn.configs.CANDIDATES`): the per-sensor
   LSTMs (``lstm``), a logistic regression on each sensor's prefix statistics
   (``logistic``), logistic regression, gradient boosting and EK-NN on all
   channels' prefix statistics (``*_all``; vacuous on a frame where any sensor
   is missing), the task-progress context at the training fold's median
   length (``context``), and the recursion of the fused mass (``previous``).
   Every one is fitted on the training subjects minus the validation ones.
3. **Calibration.** Their per-frame masses on the validation subjects fit a
   :class:`evidence.calibration.FusionCalibrator`: contextual discounting
   per source and per class, as a function of the frames seen, plus the
   recursion's reliability (its forgetting), by minimising the negative
   log-likelihood of the fused pignistic probability at the τ prefixes. A
   useless source is discounted to (nearly) vacuous: that is the selection.
4. **Refit.** The cheap sources (everything but the LSTMs) are refitted on all
   training subjects; the fitted discounts are kept (as scikit-learn's
   stacking and ``CalibratedClassifierCV(ensemble=False)`` do).
5. **Sensor health.** A :class:`predictors.health.SensorHealth` is fitted on
   the same split (statistics of healthy frames on the training subjects
   minus the validation ones, conformal p-values on the validation ones):
   per frame, the belief that each sensor is faulty — the fault alarm the
   class conflict cannot be (``docs/fusion.md``).

The decision is the arg-max of the fused pignistic probability; on a frame of
two hypotheses the arg-max of belief, plausibility and pignistic probability
coincide, so there is no rule to choose. Nothing here reads a segment's true
length: the output at frame ``i`` depends on frames ``0 .. i`` only.

This module is used by :class:`earlyturn.experiments.FusionModel`
(``combiner = "learned"``).
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from evidence.files import atomic_write_text

from earlyturn.errors import EarlyturnError

__all__ = ["validation_subjects", "LearnedFusion", "source_names", "StackError"]


class StackError(EarlyturnError):
    """The learned fusion cannot be built on these data or from these files."""


def validation_subjects(subjects: Any, fraction: float, seed: int) -> np.ndarray:
    """The training subjects held out to calibrate the fusion (seeded, sorted).

    ``round(fraction · n)`` of the ``n`` distinct subjects, at least one, and
    at least one left for training; none when there is a single subject (the
    learned fusion then refuses to fit, see :meth:`LearnedFusion.fit`).

    >>> validation_subjects(["a", "b", "c", "d", "e", "f", "g", "h"], 0.25, 0).tolist()
    ['a', 'h']
    >>> validation_subjects(["a", "a"], 0.25, 0).tolist()
    []
    """
    uniq = np.unique(np.asarray(subjects))
    if uniq.size < 2:
        return uniq[:0]
    n = min(uniq.size - 1, max(1, int(round(float(fraction) * uniq.size))))
    rng = np.random.default_rng(int(seed) + 104_729)
    return np.sort(rng.permutation(uniq)[:n])


def source_names(candidates: Sequence[str], sensors: Sequence[str]) -> list[str]:
    """The fused sources, in order: ``lstm:<sensor>``, ``logistic:<sensor>``, the ``*_all``
    sources, ``context`` (``previous`` is the calibrator's recursion, not a column)."""
    out: list[str] = []
    for c in candidates:
        if c in ("lstm", "logistic"):
            out += [f"{c}:{s}" for s in sensors]
        elif c.endswith("_all"):
            out.append(c[:-4] + ":all")
        elif c == "context":
            out.append("context")
    return out


def _prefix_source(name: str, frame: Any, seed: int, eknn_references: int | None = None) -> Any:
    from predictors.prefix_stats import PrefixStatsSource

    kind = name.split(":", 1)[0]
    if kind == "eknn" and eknn_references is not None:
        from predictors.eknn_source import EKNNSource

        return EKNNSource(name, frame, max_train=int(eknn_references), seed=int(seed))
    return PrefixStatsSource(name, frame, model=kind, seed=int(seed))


class LearnedFusion:
    """The fitted learned fusion of one fold (see the module docstring).

    Parameters
    ----------
    config : earlyturn.configs.ModelConfig
        ``combiner == "learned"``.
    frame : evidence.Frame
    sensors : list of str
        The fusion model's sensors (its LSTMs).
    """

    def __init__(self, config: Any, frame: Any, sensors: Sequence[str]) -> None:
        self.config = config
        self.frame = frame
        self.sensors = list(sensors)
        self.names = source_names(config.stack.candidates, self.sensors)
        if not self.names:
            raise StackError(f"Configuration {config.name!r}: the learned fusion needs at least "
                             f"one source besides 'previous'; candidates "
                             f"{list(config.stack.candidates)}.")
        self.recursion = "previous" in config.stack.candidates
        self.cheap_: dict[str, Any] = {}
        self.calibrator_: Any = None
        self.output_reliability_: float = 1.0
        self.channel_mean_: Any = None
        self.expected_length_: float = 40.0
        self.health_: Any = None
        self.info_: dict[str, Any] = {}
        self._memo: tuple[Any, ...] | None = None    # fitted_values' last result

    # -- the sources' masses --------------------------------------------------------------
    def values(self, model: Any, seg: Any, smask: np.ndarray, cheap: dict[str, Any],
               expected_length: float) -> np.ndarray:
        """Per-frame masses of every source, ``(N, L_max, S, 2**n)``.

        ``smask`` ``(N, L_max, n_sensors)``: True where a sensor is dropped
        (padding included). A per-sensor source is vacuous where its sensor is
        dropped; an all-channel source reads the dropped sensors' channels filled
        in (:func:`earlyturn.shared.impute_dropped`: last delivered values, the
        training means before the first), as the single all-channel models do,
        and is vacuous only until the first frame that delivers any sensor (a
        frame where every sensor is dropped after that still carries the prefix
        seen so far, held, as it does for the single models; vacuous there, it
        left the fusion to the context prior under bursts of dropout).
        """
        from evidence.sources import FusionState

        n, l_max = len(seg.lengths), int(seg.X.shape[1])
        pad = np.arange(l_max)[None, :] >= np.asarray(seg.lengths)[:, None]
        all_drop = np.logical_and.accumulate(smask.all(axis=-1), axis=1) | pad
        x_all = None
        feats = None
        cols = []
        # the all-channel prefix-statistics sources read the same channels: their running
        # statistics are computed once (predictors.prefix_stats.evaluate_together)
        together = [nm for nm in self.names if nm.partition(":")[2] == "all"]
        shared: dict[str, Any] = {}
        if len(together) > 1:
            from predictors.prefix_stats import PrefixSequenceSource, evaluate_together

            if all(isinstance(cheap[nm], PrefixSequenceSource) for nm in together):
                x_all = self._filled(seg, smask, pad)
                shared = dict(zip(together, evaluate_together(
                    [cheap[nm] for nm in together], x_all, mask=all_drop)))
        for name in self.names:
            kind, _, where = name.partition(":")
            if kind == "lstm":
                if feats is None:
                    feats = model.features(seg)
                i = self.sensors.index(where)
                m = model.sources_[where].evaluate(feats[where], mask=smask[:, :, i])
            elif kind == "context":
                from context.task_progress import TaskProgress

                cx = model.config.context
                from earlyturn.shared import event_hypotheses

                tp = TaskProgress("context", self.frame, a=cx.a, slope=cx.step,
                                  expected_length=float(expected_length),
                                  hypothesis=event_hypotheses(self.frame))
                m = tp.evaluate(None, mask=pad, state=FusionState(batch_shape=(n, l_max)))
            elif name in shared:
                m = shared[name]
            elif where == "all":
                if x_all is None:
                    x_all = self._filled(seg, smask, pad)
                m = cheap[name].evaluate(x_all, mask=all_drop)
            else:
                i = self.sensors.index(where)
                x = np.asarray(seg.select_sensor(where).X, dtype=np.float64)
                m = cheap[name].evaluate(x, mask=smask[:, :, i])
            cols.append(np.asarray(m.values, dtype=np.float64))
        return np.stack(cols, axis=2)

    def _filled(self, seg: Any, smask: np.ndarray, pad: np.ndarray) -> np.ndarray:
        from earlyturn.shared import impute_dropped

        drop = smask & ~pad[..., None]
        if not drop.any():
            return np.asarray(seg.X, dtype=np.float64)
        mean = self.channel_mean_
        if mean is None or len(mean) != seg.X.shape[2]:
            raise StackError(f"The learned fusion was fitted on {0 if mean is None else len(mean)} "
                             f"channels; the data have {seg.X.shape[2]}.")
        return impute_dropped(seg, drop, self.sensors, np.asarray(mean))

    def _fit_cheap(self, seg: Any) -> dict[str, Any]:
        out = {}
        seed = int(self.config.seed)
        for name in self.names:
            kind, _, where = name.partition(":")
            if kind in ("lstm", "context"):
                continue
            src = _prefix_source(name, self.frame, seed, self.config.stack.eknn_references)
            part = seg if where == "all" else seg.select_sensor(where)
            src.fit(np.asarray(part.X, dtype=np.float64), np.asarray(seg.y),
                    lengths=np.asarray(seg.lengths), groups=np.asarray(seg.subject))
            out[name] = src
        return out

    # -- fitting --------------------------------------------------------------------------
    def fit(self, model: Any, train: Any, val_subjects: np.ndarray,
            taus: Sequence[float]) -> LearnedFusion:
        """Fit on the training fold ``train``; ``model``'s LSTMs are already trained on
        ``train`` minus ``val_subjects`` (early-stopped on them)."""
        import time

        from earlyturn.shared import channel_means, prefix_positions

        t0 = time.perf_counter()
        self.channel_mean_ = channel_means(train)
        if len(val_subjects) == 0:
            raise StackError(f"Configuration {self.config.name!r}: the learned fusion holds out "
                             f"training subjects to calibrate its sources, so the training fold "
                             f"needs at least 2 subjects; got "
                             f"{np.unique(np.asarray(train.subject)).tolist()}.")
        is_val = np.isin(np.asarray(train.subject), val_subjects)
        inner, val = train.subset(np.flatnonzero(~is_val)), train.subset(np.flatnonzero(is_val))
        cheap = self._fit_cheap(inner)
        t_inner = time.perf_counter() - t0
        l_med = float(np.median(np.asarray(inner.lengths)))
        smask = np.repeat((np.arange(int(val.X.shape[1]))[None, :]
                           >= np.asarray(val.lengths)[:, None])[:, :, None],
                          len(self.sensors), 2)
        vals = self.values(model, val, smask, cheap, l_med)
        at = prefix_positions(val.lengths, taus)
        y_cal, len_cal, subj_cal = (np.asarray(val.y), np.asarray(val.lengths),
                                    np.asarray(val.subject))
        if len(np.unique(subj_cal)) < 2:
            # one validation subject: its segments are the groups the cross-fit splits
            subj_cal = np.arange(len(y_cal))
        at_cal = at
        n_lost = 0
        if getattr(self.config.stack, "lost_sensor_copies", False) and len(self.sensors) > 1:
            # discounts fitted with every source present under-trust the sources left when
            # one sensor drops out (redundant sources were discounted for being redundant):
            # the calibration also sees each validation segment with one sensor lost
            rng = np.random.default_rng(int(self.config.seed) + 23)
            lost = rng.integers(0, len(self.sensors), len(y_cal))
            sm_lost = smask.copy()
            sm_lost[np.arange(len(y_cal)), :, lost] = True
            vals = np.concatenate([vals, self.values(model, val, sm_lost, cheap, l_med)])
            y_cal, len_cal, subj_cal = (np.concatenate([a, a]) for a in (y_cal, len_cal,
                                                                          subj_cal))
            at_cal = np.concatenate([at, at])
            n_lost = int(len(lost))
        t_vals = time.perf_counter() - t0 - t_inner
        cal = self._calibrator(l_med)
        cal.fit(vals, y_cal, len_cal, at_cal)
        self.calibrator_ = cal
        t_cal = time.perf_counter() - t0 - t_inner
        # the output discount is chosen on masses the calibrator did not see: each half
        # of the validation subjects is fused by a calibrator fitted on the other half
        # (chosen in-sample, it widened the intervals by 0.005 and covered 0 % on test)
        fused_val = self._cross_fitted(vals, y_cal, len_cal, subj_cal, at_cal, l_med)
        self.output_reliability_, coverage = interval_reliability(
            fused_val, y_cal, at_cal, COVERAGE_TARGET)
        t_cross = time.perf_counter() - t0 - t_inner - t_cal
        self.cheap_ = self._fit_cheap(train)
        self.expected_length_ = float(np.median(np.asarray(train.lengths)))
        t_h = time.perf_counter()
        self.health_ = self.fit_health(train, val_subjects)
        t_h = time.perf_counter() - t_h
        self.info_ = {
            "sources": list(self.names), "recursion": self.recursion,
            "validation_subjects": [v.item() if hasattr(v, "item") else v for v in val_subjects],
            "n_validation_segments": int(len(val.lengths)),
            "n_lost_sensor_copies": n_lost,
            "validation_nll": float(cal.nll_),
            "output_reliability": self.output_reliability_,
            "validation_coverage": coverage,
            "reliability": self.reliability_table(l_med),
            "half_life_frames": _finite_or_none(getattr(cal, "half_life_", None)),
            # calibration = validation_masses (the sources on the held-out subjects, and
            # their lost-sensor copies) + the calibrator's fit
            "seconds": {"inner_sources": t_inner, "calibration": t_cal,
                        "validation_masses": t_vals, "calibrator_fit": t_cal - t_vals,
                        "interval_cross_fit": t_cross, "health": t_h,
                        "refit": time.perf_counter() - t0 - t_inner - t_cal - t_cross - t_h},
        }
        return self

    def _calibrator(self, l_med: float) -> Any:
        from evidence.calibration import FusionCalibrator

        st = self.config.stack
        return FusionCalibrator(self.frame, sources=self.names,
                                per_class=st.per_class and len(self.frame) <= 8,
                                time_dependent=st.time_dependent, recursion=self.recursion,
                                t_ref=l_med, l2=st.penalty)

    def _cross_fitted(self, vals: np.ndarray, y: np.ndarray, lengths: np.ndarray,
                      subj: np.ndarray, at: np.ndarray, l_med: float) -> np.ndarray:
        """Fused validation masses, each half fused by a calibrator fitted on the other.

        The halves split the groups ``subj`` (the validation subjects, or with
        one validation subject its segments; seeded), so a segment and its
        lost-sensor copy stay in one half. A half left empty falls back to
        the full calibrator's (in-sample) masses.
        """
        rng = np.random.default_rng(int(self.config.seed) + 17)
        uniq = np.unique(subj)
        if len(uniq) >= 2:
            perm = rng.permutation(uniq)
            part = np.isin(subj, perm[0::2])
        else:
            part = np.zeros(len(y), dtype=bool)
            part[rng.permutation(len(y))[: len(y) // 2]] = True
        out = np.asarray(self.calibrator_.transform(vals, lengths)[0]).copy()
        for held in (part, ~part):
            fit_rows = ~held
            if not held.any() or not fit_rows.any():
                continue
            cal = self._calibrator(l_med)
            cal.fit(vals[fit_rows], y[fit_rows], lengths[fit_rows], at[fit_rows])
            out[held] = np.asarray(cal.transform(vals[held], lengths[held])[0])
        return out

    def fit_health(self, train: Any, val_subjects: np.ndarray) -> Any:
        """The sensor-health detector of the fusion's sensors, on the same split."""
        from predictors.health import SensorHealth

        sel = self._sensor_view(train)
        return SensorHealth(seed=int(self.config.seed)).fit(
            np.asarray(sel.X, dtype=np.float64), np.asarray(sel.sensors),
            np.asarray(sel.lengths), np.asarray(sel.subject), validation_groups=val_subjects)

    def _sensor_view(self, seg: Any) -> Any:
        return seg.select_channels([c for s in self.sensors for c in seg.sensor_channels(s)])

    def health(self, seg: Any, smask: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Per-frame p-values of the health detectors ``(N, L_max, D)`` (1 where the
        sensor is dropped) and the alarm ``(N, L_max)``: belief that some sensor is
        faulty. ``smask`` as in :meth:`values`."""
        if self.health_ is None:
            raise StackError("LearnedFusion.health: this fusion was fitted or saved without "
                             "a sensor-health detector; refit it.")
        sel = self._sensor_view(seg)
        x = np.asarray(sel.X, dtype=np.float64)
        names = np.asarray(sel.sensors)
        # a dropped sensor's channels carry no evidence on health
        drop = np.zeros(x.shape, dtype=bool)
        for i, s in enumerate(self.sensors):
            drop[:, :, names == s] = smask[:, :, i][..., None]
        x = np.where(drop, np.nan, x)
        p = self.health_.p_values(x, np.asarray(sel.lengths))
        return p, 1.0 - self.health_.combine(p)

    def reliability_table(self, l_ref: float) -> dict[str, dict[str, list[float]]]:
        """Fitted reliabilities per source and hypothesis at 1, L/4, L/2, L and 2L frames seen."""
        ts = sorted({1, max(1, int(round(l_ref / 4))), max(1, int(round(l_ref / 2))),
                     max(1, int(round(l_ref))), max(1, int(round(2 * l_ref)))})
        out: dict[str, dict[str, list[float]]] = {}
        per_t = [np.asarray(self.calibrator_.reliabilities(t)) for t in ts]
        for j, name in enumerate(self.names):
            out[name] = {str(h): [round(float(b[j, k]), 4) for b in per_t]
                         for k, h in enumerate(self.frame)}
        out["frames_seen"] = {"t": [float(t) for t in ts]}
        return out

    # -- prediction -----------------------------------------------------------------------
    def fuse(self, model: Any, test: Any, smask: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Fused per-frame masses ``(N, L_max, 2**n)`` and conflict ``(N, L_max)``."""
        if self.calibrator_ is None:
            from evidence.exceptions import NotFittedError

            raise NotFittedError("LearnedFusion.fuse: fit the learned fusion first.")
        vals = self.fitted_values(model, test, smask)
        fused, k = self.calibrator_.transform(vals, np.asarray(test.lengths))
        return self.widen(np.asarray(fused)), np.asarray(k)

    def fitted_values(self, model: Any, seg: Any, smask: np.ndarray) -> np.ndarray:
        """:meth:`values` of the fitted sources (read-only).

        The last result is kept (for the same ``model`` and ``seg`` objects
        and an equal ``smask``): a fold asks for the clean test masses twice,
        for its predictions and for its diagnostics.
        """
        memo = self._memo
        if memo is not None and memo[0] is seg and memo[1] is model \
                and memo[2].shape == smask.shape and np.array_equal(memo[2], smask):
            return memo[3]
        vals = self.values(model, seg, smask, self.cheap_, self.expected_length_)
        vals.flags.writeable = False
        self._memo = (seg, model, np.array(smask, copy=True), vals)
        return vals

    def widen(self, fused: np.ndarray) -> np.ndarray:
        """The output discount: ``m' = r·m``, ``m'(Ω) += 1 - r`` (``output_reliability_``)."""
        r = float(self.output_reliability_)
        out = fused * r
        out[..., -1] += 1.0 - r
        return out

    # -- files ----------------------------------------------------------------------------
    def save(self, directory: str | Path) -> None:
        """``calibrator.json`` and one folder per cheap source (no pickle)."""
        from earlyturn.shared import _jsonable

        d = Path(directory)
        d.mkdir(parents=True, exist_ok=True)
        for name, src in self.cheap_.items():
            src.save(d / name.replace(":", "__"))
        if self.health_ is not None:
            self.health_.save(d / "health.json")
        atomic_write_text(d / "calibrator.json", json.dumps(
            {"names": self.names, "recursion": self.recursion,
             "expected_length": self.expected_length_,
             "output_reliability": self.output_reliability_,
             "channel_mean": [float(v) for v in np.asarray(self.channel_mean_)],
             "calibrator": self.calibrator_.to_dict(), "info": self.info_},
            indent=1, default=_jsonable))

    @classmethod
    def load(cls, directory: str | Path, config: Any, frame: Any,
             sensors: Sequence[str]) -> LearnedFusion:
        from evidence.calibration import FusionCalibrator

        from predictors.prefix_stats import PrefixSequenceSource

        d = Path(directory)
        path = d / "calibrator.json"
        try:
            doc = json.loads(path.read_text(encoding="utf-8"))
        except (OSError, ValueError) as exc:
            raise StackError(f"The learned fusion file {path} cannot be read: {exc}") from None
        out = cls(config, frame, sensors)
        if list(doc.get("names", [])) != out.names:
            raise StackError(f"The learned fusion file {path} fuses {doc.get('names')}, but the "
                             f"configuration asks for {out.names}.")
        out.cheap_ = {n: PrefixSequenceSource.load(d / n.replace(":", "__"))
                      for n in out.names if n.partition(":")[0] not in ("lstm", "context")}
        out.calibrator_ = FusionCalibrator.from_dict(doc["calibrator"])
        out.expected_length_ = float(doc["expected_length"])
        out.output_reliability_ = float(doc.get("output_reliability", 1.0))
        cm = doc.get("channel_mean")
        out.channel_mean_ = None if cm is None else np.asarray(cm, dtype=np.float64)
        out.info_ = dict(doc.get("info", {}))
        if (d / "health.json").exists():
            from predictors.health import SensorHealth

            out.health_ = SensorHealth.load(d / "health.json")
        return out


#: The fraction of validation frames whose bin's class frequency [bel, pl] must cover.
COVERAGE_TARGET = 0.9

#: The output reliabilities tried, largest (narrowest intervals) first.
_OUTPUT_GRID = (1.0, 0.995, 0.99, 0.98, 0.97, 0.96, 0.95, 0.94, 0.93, 0.92, 0.9, 0.88, 0.85,
                0.8, 0.75, 0.7, 0.6, 0.5)


def coverage_bins(y: np.ndarray, p1: np.ndarray, bel: np.ndarray, pl: np.ndarray,
                  bins: int = 10) -> tuple[float, list[dict[str, Any]]]:
    """Binned coverage of [bel, pl] of class 1, with the bins.

    Masses are binned by ``p1`` (their BetP of class 1) in ``bins`` equal
    bins; a bin covers when the observed frequency of class 1 of its masses
    (labels ``y``) lies between their mean belief and mean plausibility of
    class 1. Returns the fraction of masses in covering bins, and per
    non-empty bin its edges, count, frequency, mean bel, mean pl, covered,
    and ``consistent``: whether [bel, pl] meets the 95 % Wilson interval of
    the frequency (a bin of 1,000 frames that saw class 1 in 0.1 % of them
    does not prove a probability of 0.1 %; the strict ``covered`` is the
    headline figure, this one says how much of a miss is sampling).
    """
    p1, bel, pl, y = (np.asarray(a).ravel() for a in (p1, bel, pl, y))
    edges = np.linspace(0, 1, bins + 1)
    idx = np.clip(np.digitize(p1, edges[1:-1]), 0, bins - 1)
    rows, covered = [], 0
    for b in range(bins):
        sel = idx == b
        if not sel.any():
            continue
        f = float((y[sel] == 1).mean())
        lo, hi = float(bel[sel].mean()), float(pl[sel].mean())
        ok = lo - 1e-12 <= f <= hi + 1e-12
        w_lo, w_hi = wilson_interval(f, int(sel.sum()))
        rows.append({"bin": [float(edges[b]), float(edges[b + 1])], "n": int(sel.sum()),
                     "frequency": f, "bel": lo, "pl": hi, "covered": bool(ok),
                     "consistent": bool(lo <= w_hi + 1e-12 and hi >= w_lo - 1e-12)})
        covered += int(sel.sum()) if ok else 0
    return covered / max(len(y), 1), rows


def wilson_interval(p: float, n: int, z: float = 1.959963984540054) -> tuple[float, float]:
    """The Wilson score interval of a binomial proportion ``p`` observed in ``n`` trials."""
    if n <= 0:
        return 0.0, 1.0
    d = 1.0 + z * z / n
    c = (p + z * z / (2 * n)) / d
    h = z * np.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / d
    return float(max(0.0, c - h)), float(min(1.0, c + h))


def binned_coverage(y: np.ndarray, fused: np.ndarray, bins: int = 10) -> float:
    """:func:`coverage_bins` of binary-frame masses ``fused`` ``(M, 4)``: the fraction only."""
    s = np.maximum(1.0 - fused[:, 0], 1e-300)
    p1 = (fused[:, 2] + fused[:, 3] / 2) / s
    return coverage_bins(y, p1, fused[:, 2], fused[:, 2] + fused[:, 3], bins)[0]


def interval_reliability(fused: np.ndarray, y: np.ndarray, at: np.ndarray,
                         target: float) -> tuple[float, float]:
    """The largest output reliability whose [bel, pl] intervals cover on validation data.

    Dempster's rule over many dependent sources multiplies their ignorance
    away: the fused mass is nearly Bayesian and [bel, pl] is a point that
    misses the observed frequency by the calibration error. A classical
    discount of the fused mass by ``r`` keeps the pignistic arg-max (BetP' =
    r·BetP + (1 - r)/n) and widens every interval by ``1 - r``; ``r`` is the
    largest value of a fixed grid for which :func:`binned_coverage` of the
    validation masses at the scored frames reaches ``target``. Binary frames
    only (other frames keep ``r = 1``). Returns ``(r, coverage at r)``.
    """
    if fused.shape[-1] != 4:
        return 1.0, float("nan")
    rows = np.arange(fused.shape[0])[:, None]
    m = fused[rows, at].reshape(-1, 4)
    yy = np.repeat(np.asarray(y)[:, None], at.shape[1], axis=1).ravel()
    cov = 0.0
    for r in _OUTPUT_GRID:
        w = m * r
        w[:, 3] += 1.0 - r
        cov = binned_coverage(yy, w)
        if cov >= target:
            return float(r), float(cov)
    return float(_OUTPUT_GRID[-1]), float(cov)


def _finite_or_none(v: Any) -> float | None:
    try:
        f = float(v)
    except (TypeError, ValueError):
        return None
    return f if np.isfinite(f) else None
