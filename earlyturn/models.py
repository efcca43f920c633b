"""The predictor models of the experiments, and their files.

Each model turns a :class:`~earlyturn.configs.ModelConfig` into the
evaluation protocol of :mod:`predictors.evaluation` —
``fit(train: Segments)`` and ``predict(test, taus) -> (N, n_taus)`` labels —
and, for the fusion models, a directory of files that loads without
executing code (:meth:`FusionModel.save`, :func:`load_fusion_model`), read by
``earlyturn replay`` and ``earlyturn live``.

:class:`LSTMModel`
    :class:`predictors.features.FeaturePipeline` on all channels, then one
    :class:`predictors.lstm.LSTMSource`; the prediction at τ is the arg-max of
    its softmax output at ``prefix_index(τ)``.
:class:`DTWModel`
    the pipeline, then :class:`predictors.dtw_source.DTWSource` with one
    template per class (eq. 2); the prediction at τ compares the first τL
    frames with the templates (eq. 8).
:class:`PrefixModel`
    logistic regression or gradient boosting on the causal prefix statistics
    of all channels (:class:`predictors.prefix_stats.PrefixStatsSource`).
:class:`FusionModel`
    one pipeline and one LSTM *per sensor*, fused per frame: by a combination
    rule with the task-progress context and the previous fused mass (the
    paper's, ``combiner="rule"``), as the learned fusion of
    :mod:`earlyturn.stack` (``"learned"``), or as the mean of the per-sensor
    probability vectors (``"late_average"``).

The runner, the experiments and their significance tests are
:mod:`earlyturn.experiments`.

References
----------
.. [1] T. Zhou and J. P. Wachs, "Early prediction for physical human robot
   collaboration in the operating room", sections IV-VI.
"""

from __future__ import annotations

import json
import zlib
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from earlyturn.configs import ModelConfig, get_config
from evidence.files import atomic_write_text
from earlyturn.errors import EarlyturnError
from earlyturn.shared import (_jsonable, _padding_mask, at_taus, channel_means,  # noqa: F401
                              event_hypotheses, impute_dropped, prefix_positions)

__all__ = [
    "APP_HYPOTHESES",
    "TAUS",
    "ExperimentError",
    "Scenario",
    "DROPOUT_FRACTIONS",
    "BURST_MEAN",
    "dropout_scenarios",
    "random_dropout",
    "make_model",
    "LSTMModel",
    "DTWModel",
    "PrefixModel",
    "FusionModel",
    "load_fusion_model",
    "frame_for",
    "event_hypotheses",
    "prefix_positions",
    "at_taus",
    "decisions",
    "interval_decisions",
]

#: The application's frame: label 0 is operating, label 1 is requesting.
APP_HYPOTHESES = ("operating", "requesting")

#: The paper's prefix fractions τ = 10 %, ..., 100 %.
TAUS = (0.1, 0.2, 0.3, 0.4, 0.5, 0.6, 0.7, 0.8, 0.9, 1.0)


class ExperimentError(EarlyturnError):
    """An experiment cannot run on the data or the arguments it was given."""


# ---------------------------------------------------------------------------------------
# helpers over the other parts (kept in one place, so the contracts show)
# ---------------------------------------------------------------------------------------

def frame_for(classes: Iterable[int] | Any) -> Any:
    """The frame of discernment of a segments file, or of class labels ``0 .. K-1``.

    A :class:`~predictors.segments.Segments` gets ``Frame(segments.hypotheses)``:
    its ``classes`` key, else the paper's two (label 0 operating, 1
    requesting), else ``class_0 .. class_{K-1}``. Labels alone: binary labels
    get the application's ``Frame(["operating", "requesting"])``; other label
    sets get ``class_0 .. class_{K-1}``.
    """
    from evidence import Frame

    names = getattr(classes, "hypotheses", None)
    if names is not None:
        return Frame(list(names))
    k = int(max(classes)) + 1
    if k <= 2:
        return Frame(list(APP_HYPOTHESES))
    return Frame([f"class_{i}" for i in range(k)])


def _pipeline(cfg: ModelConfig, channels: Sequence[str] | None, feature_set: str | None = None,
              ) -> Any:
    from predictors.features import FeaturePipeline

    return FeaturePipeline(feature_set=feature_set or cfg.feature_set,
                           normalization=cfg.normalization,
                           channels=None if channels is None else list(channels))


def _fit_pipeline(pipe: Any, seg: Any, everything: Any = None) -> np.ndarray:
    """Fit ``pipe`` on ``seg`` and return its features ``(N, L_max, m)``.

    With ``normalization="global"`` (the paper's leaking choice) the mean and
    deviation come from ``everything`` (all segments, test subject included),
    restricted to ``seg``'s channels.
    """
    kw: dict[str, Any] = {}
    if pipe.normalization == "global":
        if everything is None:
            raise ExperimentError("normalization='global' needs the whole data set; "
                                  "evaluate_configs passes it to every fold.")
        idx = everything.channel_indices(list(seg.channels))
        kw["global_data"] = (np.asarray(everything.X)[..., idx], np.asarray(everything.lengths))
    return np.asarray(pipe.fit_transform(seg.X, seg.lengths, np.array(seg.y), list(seg.channels),
                                         **kw))


def _transform(pipe: Any, seg: Any) -> np.ndarray:
    return np.asarray(pipe.transform(seg.X, seg.lengths))


def _lstm_source(cfg: ModelConfig, name: str, frame: Any, seed: int) -> Any:
    from predictors.lstm import LSTMSource

    s = cfg.lstm
    return LSTMSource(name, frame, hidden_size=s.hidden_size, lr=s.lr,
                      batch_size=s.batch_size, max_epochs=s.max_epochs, patience=s.patience,
                      val_fraction=s.val_fraction, seed=seed, threads=s.threads)


def _sensor_seed(seed: int, sensor: str) -> int:
    """The seed of a sensor's LSTM: depends on its name, not its position, so that a fusion
    of fewer sensors trains the very same networks (masked = left out)."""
    return (int(seed) * 1_000_003 + zlib.crc32(sensor.encode("utf-8"))) % (2**31 - 1)


# ---------------------------------------------------------------------------------------
# dropout scenarios (experiment 4)
# ---------------------------------------------------------------------------------------

@dataclass(frozen=True)
class Scenario:
    """A test-time condition of a fusion model (experiment 4).

    Attributes
    ----------
    name : str
        ``none`` (all sensors), ``lost:<sensor>`` (that sensor dropped for the
        whole test segment), ``random:<p>`` (each sensor independently drops
        bursts of frames, a fraction p of them on average), ``only:<sensor>``
        (that sensor's LSTM alone, no fusion: the single-sensor result).
    """

    name: str

    @property
    def kind(self) -> str:
        return self.name.split(":", 1)[0]

    @property
    def arg(self) -> str:
        return self.name.split(":", 1)[1] if ":" in self.name else ""

    @classmethod
    def parse(cls, name: str) -> Scenario:
        kind, _, arg = name.partition(":")
        if kind == "none" and not arg:
            return cls(name)
        if kind in ("lost", "only") and arg:
            return cls(name)
        if kind == "random":
            try:
                p = float(arg)
            except ValueError:
                p = -1.0
            if 0.0 < p < 1.0:
                return cls(name)
        raise ExperimentError(f"The scenario parameter of earlyturn.experiments must be 'none', "
                              f"'lost:<sensor>', 'only:<sensor>' or 'random:<p>' with 0 < p < 1; "
                              f"got {name!r} instead.")


#: Mean length, in frames, of a random dropout burst (0.25 s at 20 Hz).
BURST_MEAN = 5.0


def random_dropout(shape: tuple[int, int, int], fraction: float, seed: int,
                   mean_length: float = BURST_MEAN) -> np.ndarray:
    """Bursty random dropout of every sensor: :meth:`evidence.DropoutSchedule.bursts`.

    Parameters
    ----------
    shape : tuple of int
        ``(N, T, S)``: segments, frames, sensors; every ``(n, s)`` series is
        an independent two-state (Gilbert-Elliott) chain over ``T`` frames.
    fraction : float
        Long-run fraction of dropped frames, in (0, 1).
    seed : int
        Seed of the draws.
    mean_length : float
        Mean burst length in frames.

    Returns
    -------
    ndarray of bool, shape ``shape``
        True where dropped.

    >>> m = random_dropout((400, 200, 3), 0.3, seed=1)
    >>> round(float(m.mean()), 1)
    0.3
    """
    from evidence.dropout import DropoutSchedule

    n, t, s = shape
    names = [f"s{i}" for i in range(s)]
    sched = DropoutSchedule.bursts(None, rate=float(fraction), mean_length=float(mean_length),
                                   seed=int(seed))
    return sched.mask(t, names, lead=(n,))


DROPOUT_FRACTIONS = (0.1, 0.3, 0.5)


def dropout_scenarios(sensors: Sequence[str]) -> tuple[str, ...]:
    """The scenarios of experiment 4 for these sensors."""
    return (("none",) + tuple(f"lost:{s}" for s in sensors)
            + tuple(f"random:{p}" for p in DROPOUT_FRACTIONS)
            + tuple(f"only:{s}" for s in sensors))




# ---------------------------------------------------------------------------------------
# models
# ---------------------------------------------------------------------------------------

class _Model:
    """Shared surface of the experiment models (the evaluation protocol)."""

    config: ModelConfig

    def __init__(self, config: ModelConfig) -> None:
        self.config = config
        self.info_: dict[str, Any] = {}
        #: all segments (test fold included), only read for normalization="global"
        self.everything: Any = None

    def clone(self) -> _Model:
        return type(self)(self.config)

    def fit(self, train: Any) -> _Model:  # pragma: no cover - abstract
        raise NotImplementedError

    def predict_frames(self, test: Any, scenario: str = "none") -> np.ndarray:
        """Per-frame labels ``(N, L_max)``; -1 after each segment's length."""
        raise NotImplementedError  # pragma: no cover

    def predict(self, test: Any, taus: Sequence[float] = TAUS) -> np.ndarray:
        """Labels at every τ, shape ``(N, n_taus)``."""
        return at_taus(self.predict_frames(test), test.lengths, taus)

    def predict_scenarios(self, test: Any, taus: Sequence[float],
                          scenarios: Sequence[str] = ("none",)) -> dict[str, np.ndarray]:
        """Labels at every τ under each scenario (only ``none`` for single models)."""
        out = {}
        for sc in scenarios:
            if sc != "none":
                raise ExperimentError(f"The scenarios parameter of {type(self).__name__}."
                                      f"predict_scenarios supports only 'none' (dropout is a "
                                      f"fusion experiment); got {sc!r} instead.")
            out[sc] = self.predict(test, taus)
        return out

    def __repr__(self) -> str:
        return f"{type(self).__name__}({self.config.name!r}, {self.config.label!r})"


class LSTMModel(_Model):
    """One LSTM on the features of all channels (sections IV-C-1, VI-B).

    Parameters
    ----------
    config : ModelConfig
        ``kind == "lstm"``.
    """

    def fit(self, train: Any) -> LSTMModel:
        cfg = self.config
        self.frame_ = frame_for(train)
        self.pipeline_ = _pipeline(cfg, None)
        feats = _fit_pipeline(self.pipeline_, train, self.everything)
        self.source_ = _lstm_source(cfg, "lstm", self.frame_, cfg.seed)
        self.source_.fit(feats, np.array(train.y), lengths=np.array(train.lengths),
                         groups=np.array(train.subject))
        self.info_ = {"features": list(getattr(self.pipeline_, "selected", []) or []),
                      "epochs": _epochs(self.source_)}
        self.imputer_ = _Imputer(train)
        return self

    def predict_scenarios(self, test: Any, taus: Sequence[float],
                          scenarios: Sequence[str] = ("none",)) -> dict[str, np.ndarray]:
        """Labels at every τ under each dropout scenario, the lost data imputed (:class:`_Imputer`)."""
        return {sc: at_taus(self.predict_frames(self.imputer_(test, sc, self.config.seed)),
                            test.lengths, taus)
                for sc in scenarios}

    def proba_frames(self, test: Any) -> np.ndarray:
        """Softmax output ``(N, L_max, K)``."""
        feats = _transform(self.pipeline_, test)
        return np.asarray(self.source_.predict_proba(feats, np.asarray(test.lengths)))

    def predict_frames(self, test: Any, scenario: str = "none") -> np.ndarray:
        p = self.proba_frames(test)
        lab = np.argmax(np.nan_to_num(p, nan=-1.0), axis=-1)
        return np.where(_padding_mask(test.lengths, p.shape[1]), -1, lab)


class PrefixModel(_Model):
    """A plain classifier on the causal prefix statistics of all channels (the baselines).

    ``config.kind`` ``"logistic"`` (logistic regression, ``C = 0.5``) or
    ``"boosting"`` (gradient boosting, 200 iterations):
    :class:`predictors.prefix_stats.PrefixStatsSource` on every channel,
    trained on the prefixes of the training segments at the τ positions; the
    prediction at frame ``i`` reads frames ``0 .. i`` only. What a user would
    try first, and the bar the fusion must clear.
    """

    def fit(self, train: Any) -> PrefixModel:
        from predictors.prefix_stats import PrefixStatsSource

        cfg = self.config
        self.frame_ = frame_for(train)
        self.source_ = PrefixStatsSource(cfg.kind, self.frame_, model=cfg.kind, seed=cfg.seed)
        self.source_.fit(np.asarray(train.X, dtype=np.float64), np.asarray(train.y),
                         lengths=np.asarray(train.lengths), groups=np.asarray(train.subject))
        self.imputer_ = _Imputer(train)
        self.info_ = {"model": cfg.kind}
        return self

    @classmethod
    def from_source(cls, config: ModelConfig, source: Any, train: Any) -> PrefixModel:
        """The model of an already fitted :class:`~predictors.prefix_stats.PrefixStatsSource`."""
        self = cls(config)
        self.frame_ = source.frame
        self.source_ = source
        self.imputer_ = _Imputer(train)
        self.info_ = {"model": config.kind}
        return self

    def proba_frames(self, test: Any) -> np.ndarray:
        """Class probabilities ``(N, L_max, K)`` (NaN before the first frame)."""
        return np.asarray(self.source_.predict_proba(np.asarray(test.X, dtype=np.float64),
                                                     np.asarray(test.lengths)))

    def predict_frames(self, test: Any, scenario: str = "none") -> np.ndarray:
        test = self.imputer_(test, scenario, self.config.seed)
        p = self.proba_frames(test)
        lab = np.argmax(np.nan_to_num(p, nan=-1.0), axis=-1)
        return np.where(_padding_mask(test.lengths, p.shape[1]), -1, lab)

    def predict_scenarios(self, test: Any, taus: Sequence[float],
                          scenarios: Sequence[str] = ("none",)) -> dict[str, np.ndarray]:
        return {sc: at_taus(self.predict_frames(test, sc), test.lengths, taus)
                for sc in scenarios}


class _Imputer:
    """What a single all-channel model is fed when sensors drop out (experiment 4).

    A model trained on every channel cannot leave a sensor out; it must be fed
    something (:func:`impute_dropped`). ``lost:<sensor>``: that sensor's
    channels read their training-fold means for the whole segment;
    ``random:<p>``: each sensor's dropped frames (the very bursts the fusion is
    given, same seed) hold the sensor's last delivered values. ``none`` and
    ``only:`` leave the data alone.
    """

    def __init__(self, train: Any) -> None:
        self.mean_ = channel_means(train)
        self.sensors_ = list(train.sensor_names)

    def __call__(self, test: Any, scenario: str, seed: int) -> Any:
        from dataclasses import replace as dc_replace

        sc = Scenario.parse(scenario)
        if sc.kind in ("none", "only"):
            return test
        n, l_max = np.asarray(test.X).shape[:2]
        if sc.kind == "lost":
            if sc.arg not in self.sensors_:
                raise ExperimentError(f"Scenario {scenario!r}: sensor {sc.arg!r} is not one of "
                                      f"the segments' sensors {self.sensors_}.")
            drop = np.zeros((n, l_max, len(self.sensors_)), dtype=bool)
            drop[:, :, self.sensors_.index(sc.arg)] = True
        else:
            drop = random_dropout((n, l_max, len(self.sensors_)), float(sc.arg),
                                  seed=seed + 7919)
        X = impute_dropped(test, drop, self.sensors_, self.mean_)
        return dc_replace(test, X=X.astype(np.asarray(test.X).dtype))


class DTWModel(_Model):
    """MD-DTW, one template per class (sections IV-C-2, VI-C, eq. 2 and 8).

    The template search is over a seeded, class-stratified random sample of
    at most ``config.dtw.max_candidates`` training segments per class (all of
    them when None, as the paper).
    """

    def fit(self, train: Any) -> DTWModel:
        from predictors.dtw_source import DTWSource

        cfg = self.config
        self.frame_ = frame_for(train)
        self.pipeline_ = _pipeline(cfg, None)
        feats = _fit_pipeline(self.pipeline_, train, self.everything)
        y = np.asarray(train.y)
        keep = _stratified_sample(y, cfg.dtw.max_candidates, cfg.seed)
        # one thread per process: the folds themselves run in parallel
        self.source_ = DTWSource("dtw", self.frame_, mode=cfg.dtw.mode, window=cfg.dtw.window,
                                 n_jobs=max(1, cfg.lstm.threads))
        self.source_.fit(feats[keep], y[keep], lengths=np.asarray(train.lengths)[keep])
        self.info_ = {"features": list(getattr(self.pipeline_, "selected", []) or []),
                      "candidates": int(keep.size)}
        return self

    def predict_frames(self, test: Any, scenario: str = "none") -> np.ndarray:
        feats = _transform(self.pipeline_, test)
        lab = np.asarray(self.source_.predict(feats, np.asarray(test.lengths)), dtype=np.int64)
        return np.where(_padding_mask(test.lengths, lab.shape[1]), -1, lab)


def _stratified_sample(y: np.ndarray, per_class: int | None, seed: int) -> np.ndarray:
    if per_class is None:
        return np.arange(y.size)
    rng = np.random.default_rng(seed)
    keep = []
    for k in np.unique(y):
        idx = np.flatnonzero(y == k)
        if idx.size > per_class:
            idx = np.sort(rng.choice(idx, per_class, replace=False))
        keep.append(idx)
    return np.sort(np.concatenate(keep))


def _epochs(source: Any) -> dict[str, Any]:
    """What early stopping did (:attr:`predictors.lstm.LSTMSource.history_`)."""
    h = source.history_
    return {"epochs": int(h["epochs"]), "best_epoch": int(h["best_epoch"]),
            "stopped_early": bool(h["stopped_early"])}


class FusionModel(_Model):
    """Per-sensor LSTMs fused per frame by a combination rule (sections V, VI-D).

    Each sensor gets its own feature pipeline and LSTM; with
    ``selection="per_sensor"`` (default) ``te_m`` keeps the top m features
    *within* the sensor's channels; with ``"global_split"`` the global top m
    are split by sensor (equal to a within-sensor top ``m_s`` for the m_s of
    them that fall on sensor s, since the χ² ranking is per feature), and a
    sensor with none is left out. The fusion adds
    :class:`context.task_progress.TaskProgress` (``a + step t / L``) and
    :class:`context.recursion.TemporalRecursion` (the previous fused mass)
    when the configuration asks, and combines by ``config.rule``.
    """

    def fit(self, train: Any) -> FusionModel:
        cfg = self.config
        self.frame_ = frame_for(train)
        available = list(train.sensor_names)
        sensors = list(cfg.sources) if cfg.sources is not None else available
        unknown = [s for s in sensors if s not in available]
        if unknown:
            raise ExperimentError(f"The sources parameter of configuration {cfg.name!r} names "
                                  f"sensors {unknown} that the segments do not have; the "
                                  f"segments' sensors are {available}.")
        counts = self._feature_counts(train, sensors)
        # what a stream can know of the segment length: the training median
        self.expected_length_ = float(np.median(np.asarray(train.lengths)))
        # one set of held-out training subjects for every LSTM's early stopping, which the
        # learned fusion then calibrates on (earlyturn.stack)
        from earlyturn.stack import validation_subjects

        self.val_subjects_ = validation_subjects(train.subject, cfg.stack.val_fraction, cfg.seed)
        self._train = train
        self.channels_all_ = [str(c) for c in train.channels]
        self.sensors_all_ = [str(c) for c in train.sensors]
        self.stack_: Any = None
        self.frame_rate_ = float(train.frame_rate)
        self.sensors_: list[str] = []
        self.pipelines_: dict[str, Any] = {}
        self.sources_: dict[str, Any] = {}
        self.info_ = {"features": {}, "epochs": {}}
        for s in sensors:
            fs = counts[s]
            if fs is None:
                continue
            seg = train.select_sensor(s)
            pipe = _pipeline(cfg, list(seg.channels), feature_set=fs)
            feats = _fit_pipeline(pipe, seg, self.everything)
            src = _lstm_source(cfg, s, self.frame_, _sensor_seed(cfg.seed, s))
            src.fit(feats, np.array(train.y), lengths=np.array(train.lengths),
                    groups=np.array(train.subject),
                    val_groups=self.val_subjects_ if len(self.val_subjects_) else None)
            self.sensors_.append(s)
            self.pipelines_[s] = pipe
            self.sources_[s] = src
            self.info_["features"][s] = list(getattr(pipe, "selected", []) or [])
            self.info_["epochs"][s] = _epochs(src)
        if not self.sensors_:
            raise ExperimentError(f"Configuration {cfg.name!r}: no sensor received a feature "
                                  f"(selection {cfg.selection!r}, feature set "
                                  f"{cfg.feature_set!r}).")
        return self

    def _feature_counts(self, train: Any, sensors: list[str]) -> dict[str, str | None]:
        cfg = self.config
        if cfg.selection == "per_sensor" or cfg.feature_set == "raw":
            return {s: cfg.feature_set for s in sensors}
        chans = [c for s in sensors for c in train.sensor_channels(s)]
        seg = train.select_channels(chans)
        pipe = _pipeline(cfg, chans)
        _fit_pipeline(pipe, seg, self.everything)
        prefix, _ = cfg.feature_set.split("_")
        out: dict[str, str | None] = {}
        for s in sensors:
            own = set(train.sensor_channels(s))
            n = sum(1 for f in pipe.selected if f.split("+", 1)[0] in own)
            out[s] = f"{prefix}_{n}" if n else None
        return out

    # -- the fusion ------------------------------------------------------------------
    def fusion(self, expected_length: float | None = None) -> Any:
        """The :class:`evidence.Fusion` of this model's sources.

        Sources in order: the sensors' LSTMs (``self.sensors_``), then
        ``context`` (:class:`~context.task_progress.TaskProgress`, with the
        true segment length as the paper, or ``expected_length`` on streams),
        then ``previous`` (:class:`~context.recursion.TemporalRecursion`,
        reliability ``1 - prev.discount``; 1 is the paper's).
        """
        from evidence import Fusion

        cfg = self.config
        sources: list[Any] = [self.sources_[s] for s in self.sensors_]
        if cfg.context.enabled:
            from context.task_progress import TaskProgress

            sources.append(TaskProgress("context", self.frame_, a=cfg.context.a,
                                        slope=cfg.context.step, expected_length=expected_length,
                                        hypothesis=event_hypotheses(self.frame_)))
        if cfg.prev.enabled:
            from context.recursion import TemporalRecursion

            sources.append(TemporalRecursion("previous", self.frame_,
                                             reliability=1.0 - float(cfg.prev.discount)))
        return Fusion(self.frame_, sources, rule=cfg.rule)

    def features(self, test: Any) -> dict[str, np.ndarray]:
        """Per-sensor features of ``test``, ``sensor -> (N, L_max, m_s)``."""
        return {s: _transform(self.pipelines_[s], test.select_sensor(s)) for s in self.sensors_}

    def sensor_mask(self, test: Any, scenario: str, seed: int | None = None) -> np.ndarray:
        """Dropped frames per sensor, ``(N, L_max, n_sensors)`` (padding included)."""
        sc = Scenario.parse(scenario)
        n, l_max = len(test.lengths), int(test.X.shape[1])
        mask = np.repeat(_padding_mask(test.lengths, l_max)[:, :, None], len(self.sensors_), 2)
        if sc.kind == "lost":
            if sc.arg not in self.sensors_:
                raise ExperimentError(f"Scenario {scenario!r}: sensor {sc.arg!r} is not one of "
                                      f"this model's sensors {self.sensors_}.")
            mask[:, :, self.sensors_.index(sc.arg)] = True
        elif sc.kind == "random":
            s = self.config.seed if seed is None else seed
            mask |= random_dropout((n, l_max, len(self.sensors_)), float(sc.arg), seed=s + 7919)
        return mask

    def run(self, test: Any, scenario: str = "none", seed: int | None = None) -> Any:
        """The fusion trace over the test segments, batch ``(N, L_max)``.

        The context reads the training fold's median length (what a stream can
        know), or each segment's true length where ``context.length == "true"``
        (the paper's definition, ``fusion_paper``).
        """
        fusion = self.fusion(expected_length=None if self.config.context.length == "true"
                             else self.expected_length_)
        smask = self.sensor_mask(test, scenario, seed)
        n_src = len(self.sensors_) + int(self.config.context.enabled) + \
            int(self.config.prev.enabled)
        mask = np.zeros(smask.shape[:2] + (n_src,), dtype=bool)
        mask[:, :, :len(self.sensors_)] = smask
        return fusion.run(self.features(test), dropout=mask, lengths=np.asarray(test.lengths))

    def predict_frames(self, test: Any, scenario: str = "none") -> np.ndarray:
        return self._frames(test, scenario)[0]

    def _frames(self, test: Any, scenario: str = "none", interval: bool = False
                ) -> tuple[np.ndarray, np.ndarray | None]:
        """Per-frame labels ``(N, L_max)`` (-1 in the padding), and with ``interval`` the
        set-valued decision of the same fused masses (:func:`interval_decisions`; None for
        ``only:<sensor>``)."""
        sc = Scenario.parse(scenario)
        pad = _padding_mask(test.lengths, int(test.X.shape[1]))
        if sc.kind == "only":
            if sc.arg not in self.sensors_:
                raise ExperimentError(f"Scenario {scenario!r}: sensor {sc.arg!r} is not one of "
                                      f"this model's sensors {self.sensors_}.")
            pipe, src = self.pipelines_[sc.arg], self.sources_[sc.arg]
            feats = _transform(pipe, test.select_sensor(sc.arg))
            p = np.asarray(src.predict_proba(feats, np.asarray(test.lengths)))
            lab = np.argmax(np.nan_to_num(p, nan=-1.0), axis=-1)
            return np.where(pad, -1, lab), None
        if self.config.combiner == "learned":
            fused, _ = self.learned(test, scenario)
            from evidence import Mass

            mass = Mass(self.frame_, fused, validate=False)
        elif self.config.combiner == "late_average":
            mass = self._late_average_mass(test, scenario)
        else:
            mass = self.run(test, scenario).fused
        lab = np.where(pad, -1, decisions(mass))
        return lab, (np.where(pad, -1, interval_decisions(mass)) if interval else None)

    # -- the learned fusion and the late average -------------------------------------------
    def ensure_stack(self) -> Any:
        """Fit the learned fusion on the training fold the model was fitted on (once)."""
        if getattr(self, "stack_", None) is None:
            from earlyturn.stack import LearnedFusion

            train = getattr(self, "_train", None)
            if train is None:
                raise ExperimentError("The learned fusion of this model was neither fitted nor "
                                      "loaded; call fit(train) first.")
            self.stack_ = LearnedFusion(self.config, self.frame_, self.sensors_).fit(
                self, train, self.val_subjects_, TAUS)
            self.info_["stack"] = self.stack_.info_
        return self.stack_

    def learned(self, test: Any, scenario: str = "none", seed: int | None = None
                ) -> tuple[np.ndarray, np.ndarray]:
        """Fused masses ``(N, L_max, 2**n)`` and conflict ``(N, L_max)`` of the learned fusion."""
        stack = self.ensure_stack()
        return stack.fuse(self, test, self.sensor_mask(test, scenario, seed))

    def _late_average(self, test: Any, scenario: str) -> np.ndarray:
        """Arg-max of the mean probability vector of the sensors present (-1: none present)."""
        return decisions(self._late_average_mass(test, scenario))

    def _late_average_mass(self, test: Any, scenario: str) -> Any:
        """The mean of the present sensors' probability vectors over the k classes, as a
        Bayesian mass ``(N, L_max, 2**k)``; vacuous where no sensor is present."""
        smask = self.sensor_mask(test, scenario)
        feats = self.features(test)
        total, count = None, np.zeros(smask.shape[:2])
        for i, s in enumerate(self.sensors_):
            m = self.sources_[s].evaluate(feats[s], mask=smask[:, :, i])
            bet = np.asarray(m.pignistic())
            keep = ~smask[:, :, i]
            contrib = np.where(keep[..., None], bet, 0.0)
            total = contrib if total is None else total + contrib
            count += keep
        # the mean as a Bayesian mass, decided as every fused mass is (evidence.decide): ties go
        # to the lowest label, and with no sensor present the mass is vacuous: -1, no decision
        from evidence import Mass

        n = total.shape[-1]
        values = np.zeros(total.shape[:-1] + (1 << n,))
        values[..., 1 << np.arange(n)] = total / np.maximum(count, 1)[..., None]
        values[..., -1] = np.where(count == 0, 1.0, values[..., -1])
        return Mass(self.frame_, values, validate=False)

    def predict_scenarios(self, test: Any, taus: Sequence[float],
                          scenarios: Sequence[str] = ("none",)) -> dict[str, np.ndarray]:
        """Labels at every τ per scenario; the set-valued decision of scenario ``none``, from
        the same fused masses, is kept in :attr:`interval_` ``(N, n_taus)`` (-1: abstained)."""
        out = {}
        self.interval_: np.ndarray | None = None
        for sc in scenarios:
            lab, iv = self._frames(test, sc, interval=sc == "none")
            out[sc] = at_taus(lab, test.lengths, taus)
            if iv is not None:
                self.interval_ = at_taus(iv, test.lengths, taus)
        return out

    # -- persistence (for replay) -------------------------------------------------------
    def save(self, directory: str | Path, extra: dict[str, Any] | None = None) -> Path:
        """Write the pipelines, the LSTMs and a ``manifest.json`` to ``directory``.

        Layout: ``manifest.json``, ``<sensor>/pipeline.json``,
        ``<sensor>/lstm/`` (what :meth:`LSTMSource.save` writes). Nothing is
        pickled; :func:`load_fusion_model` reads it back.
        """
        d = Path(directory)
        d.mkdir(parents=True, exist_ok=True)
        for s in self.sensors_:
            (d / s).mkdir(exist_ok=True)
            self.pipelines_[s].save(d / s / "pipeline.json")
            self.sources_[s].save(d / s / "lstm")
        manifest = {
            "format": "earlyturn.models/1",
            "config": self.config.to_dict(),
            "frame": list(self.frame_),
            "sensors": self.sensors_,
            "channels": {s: [str(c) for c in self.pipelines_[s].channels_in_]
                         for s in self.sensors_},
            "expected_length": self.expected_length_,
            "frame_rate": self.frame_rate_,
            "features": self.info_.get("features", {}),
            "validation_subjects": [v.item() if hasattr(v, "item") else v
                                    for v in getattr(self, "val_subjects_", [])],
            "all_channels": list(getattr(self, "channels_all_", [])),
            "all_sensors": list(getattr(self, "sensors_all_", [])),
            **(extra or {}),
        }
        if self.config.combiner == "learned":
            self.ensure_stack().save(d / "stack")
        atomic_write_text(d / "manifest.json", json.dumps(manifest, indent=2,
                                                           default=_jsonable))
        return d


def load_fusion_model(directory: str | Path) -> FusionModel:
    """Read back a :class:`FusionModel` written by :meth:`FusionModel.save`.

    Raises
    ------
    ExperimentError
        When the directory has no manifest, it is not a model manifest, a value
        in it is malformed, or a file it names is missing.
    predictors.lstm.ModelFileError
        A damaged LSTM file (both name the file; both are ValueErrors).
    """
    from predictors.features import FeaturePipeline
    from predictors.lstm import LSTMSource

    from evidence import Frame

    d = Path(directory)
    path = d / "manifest.json"
    if not path.is_file():
        raise ExperimentError(f"The models directory {d} has no manifest.json; write one with "
                              f"`earlyturn run` (it saves DIR/models).")
    try:
        manifest = json.loads(path.read_text(encoding="utf-8"))
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise ExperimentError(f"The model manifest {path} is not valid JSON: {exc}") from None
    fmt = manifest.get("format") if isinstance(manifest, dict) else manifest
    if fmt != "earlyturn.models/1":
        raise ExperimentError(f"The model manifest {path} must be an object with format "
                              f"'earlyturn.models/1'; got {fmt!r} instead.")
    from earlyturn.data.recordings import MAX_DURATION

    try:  # a manifest edited by hand or damaged: every value is checked before it is used
        model = FusionModel(ModelConfig.from_dict(manifest["config"]))
        model.frame_ = Frame(manifest["frame"])
        if not isinstance(manifest["sensors"], list) or \
                not all(isinstance(s, str) and s for s in manifest["sensors"]):
            raise TypeError(f"'sensors' must be a list of names, got {manifest['sensors']!r}")
        model.sensors_ = list(manifest["sensors"])
        model.expected_length_ = float(manifest.get("expected_length") or 40.0)
        model.frame_rate_ = float(manifest.get("frame_rate") or 20.0)
        model.channels_all_ = [str(c) for c in manifest.get("all_channels") or []]
        model.sensors_all_ = [str(c) for c in manifest.get("all_sensors") or []]
        if not (0 < model.frame_rate_ < np.inf
                and 1 <= model.expected_length_ <= MAX_DURATION * model.frame_rate_):
            raise ValueError(f"'expected_length' must be 1..{MAX_DURATION:g} s of frames and "
                             f"'frame_rate' positive; got {model.expected_length_!r} and "
                             f"{model.frame_rate_!r}")
    except (KeyError, TypeError, ValueError, AttributeError) as exc:
        raise ExperimentError(f"The model manifest {path} is malformed: {type(exc).__name__}: "
                              f"{' '.join(str(exc).split())}") from None
    try:
        model.pipelines_ = {s: FeaturePipeline.load(d / s / "pipeline.json")
                            for s in model.sensors_}
    except OSError as exc:
        raise ExperimentError(f"The models directory {d} lacks a file its manifest names: "
                              f"{exc}") from None
    model.sources_ = {s: LSTMSource.load(d / s / "lstm") for s in model.sensors_}
    model.info_ = {"features": manifest.get("features", {}), "manifest": manifest}
    model.val_subjects_ = np.asarray(manifest.get("validation_subjects", []))
    model.stack_ = None
    if model.config.combiner == "learned":
        from earlyturn.stack import LearnedFusion

        model.stack_ = LearnedFusion.load(d / "stack", model.config, model.frame_, model.sensors_)
    return model


def decisions(mass: Any) -> np.ndarray:
    """:func:`evidence.decide` by the pignistic probability, over any batch shape.

    The application's labels from masses (experiments, replay; live reads the
    fusion's own, which is the same call): the arg-max of BetP, ties to the
    lowest label, and -1 (no decision) where the mass is vacuous, as the
    fusion's :attr:`~evidence.Trace.decision` gives. The experiments score a
    -1 as the wrong answer (:func:`earlyturn.experiments.scored`).
    """
    from evidence import decide

    return np.asarray(decide(mass, method="pignistic"), dtype=np.int64)


def interval_decisions(mass: Any) -> np.ndarray:
    """The set-valued decision with abstention: :func:`evidence.decide` by interval dominance.

    A hypothesis is chosen where it alone is not dominated (no other has a
    belief above its plausibility); where two or more remain the decision is
    -1: the evidence narrows the answer to a set but does not settle it. The
    experiments report its coverage (the fraction decided) and its accuracy
    on the decided segments apart from the pignistic labels.
    """
    from evidence import decide

    return np.asarray(decide(mass, method="interval"), dtype=np.int64)


#: The old private writer's name, kept for code that imported it (evidence.files.atomic_write_text).
_atomic_write = atomic_write_text


def make_model(config: ModelConfig | str) -> _Model:
    """The model of a configuration (or of a configuration name)."""
    if isinstance(config, str):
        config = get_config(config)
    return {"lstm": LSTMModel, "dtw": DTWModel, "fusion": FusionModel, "logistic": PrefixModel,
            "boosting": PrefixModel}[config.kind](config)
