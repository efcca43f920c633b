"""Named predictor configurations of the experiments, and their TOML files.

A configuration says *what* is evaluated — which kind of predictor (one LSTM
on all channels, MD-DTW, or the per-sensor LSTMs fused by a combination rule),
on which feature set, with which sources, context and training budget. It is
a frozen value; :mod:`earlyturn.experiments` turns it into a model with
``fit(train)`` / ``predict(test, taus)``. This module knows no torch and fits
nothing.

The configurations of ``earlyturn run`` and ``earlyturn evaluate`` are

================ ============================================================
``fusion``       the learned fusion (:mod:`earlyturn.stack`): per-sensor LSTMs
                 on ``te_10`` and per-sensor logistic regressions, logistic
                 regression, gradient boosting and EK-NN on all channels'
                 prefix statistics, the task-progress context (expected
                 length) and the recursion, each discounted per class and by
                 frames seen, fitted on held-out training subjects
``fusion_paper`` the paper's best (section VI-D, ``TE_10 + prev + context``):
                 per-sensor LSTMs fused by Dempster's rule with the
                 task-progress context at the *true* segment length and the
                 undiscounted previous fused belief
``lstm``         one LSTM on ``te_10`` over all channels (section VI-B/C)
``dtw``          MD-DTW with one template per class on ``te_10`` (VI-C)
``logistic``     logistic regression on the prefix statistics of all channels
``boosting``     gradient boosting on the same statistics
``late_average`` the mean of the per-sensor LSTMs' probability vectors
================ ============================================================

>>> from earlyturn.configs import get_config
>>> cfg = get_config("fusion_paper")
>>> cfg.kind, cfg.feature_set, cfg.context.enabled, cfg.context.length, cfg.prev.enabled
('fusion', 'te_10', True, 'true', True)
>>> get_config("fusion").combiner
'learned'
>>> get_config("lstm_bte_30").feature_set
'bte_30'
>>> get_config("fusoin")
Traceback (most recent call last):
...
earlyturn.configs.ConfigError: The configuration name of earlyturn.configs.get_config must be one of ...; got 'fusoin' instead.

TOML files (``earlyturn evaluate --config FILE.toml``) override these; the
schema is in ``docs/cli.md`` and :func:`load_config`.
"""

from __future__ import annotations

import dataclasses
import functools
import math
import tomllib
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

from earlyturn.errors import EarlyturnError

__all__ = [
    "ConfigError",
    "LSTMSettings",
    "DTWSettings",
    "ContextSettings",
    "PrevSettings",
    "StackSettings",
    "CANDIDATES",
    "ModelConfig",
    "EvaluationConfig",
    "NAMED_CONFIGS",
    "MAIN_CONFIGS",
    "TASK_CONFIGS",
    "task_configs",
    "get_config",
    "config_names",
    "parse_feature_set",
    "load_config",
    "budget",
]

KINDS = ("lstm", "dtw", "fusion", "logistic", "boosting")
COMBINERS = ("rule", "learned", "late_average")
#: What the learned fusion may draw on (:class:`StackSettings`).
CANDIDATES = ("lstm", "logistic", "logistic_all", "boosting_all", "eknn_all", "context",
              "previous")
SELECTIONS = ("per_sensor", "global_split")
RULES = ("dempster", "conjunctive", "yager", "dubois_prade", "pcr6", "disjunctive",
         "average", "cautious")


class ConfigError(EarlyturnError):
    """A configuration (named, or from a TOML file) is unknown or malformed.

    Subclasses :class:`~earlyturn.errors.EarlyturnError` (a :class:`ValueError`), so
    ``except ValueError`` keeps working.
    """


def parse_feature_set(name: str, owner: str = "earlyturn.configs") -> str:
    """Check a feature-set name (``raw``, ``te_m``, ``bte_m`` with m >= 1, any case).

    The grammar is :func:`predictors.features.parse_feature_set`'s (one home);
    this returns the canonical lower-case name and words the error for a
    configuration.

    >>> parse_feature_set("te_10"), parse_feature_set("TE_10")
    ('te_10', 'te_10')
    >>> parse_feature_set("te10")
    Traceback (most recent call last):
    ...
    earlyturn.configs.ConfigError: The feature_set parameter of earlyturn.configs must be 'raw', 'te_<m>' or 'bte_<m>' with m >= 1; got 'te10' instead.
    """
    from predictors.features import parse_feature_set as grammar

    try:
        kind, m = grammar(str(name))
    except ValueError:
        raise ConfigError(f"The feature_set parameter of {owner} must be 'raw', 'te_<m>' or "
                          f"'bte_<m>' with m >= 1; got {name!r} instead.") from None
    return kind if m is None else f"{kind}_{m}"


@dataclass(frozen=True)
class LSTMSettings:
    """Training settings of every LSTM of a configuration (paper, section VI-A).

    The paper trains 100,000 iterations of Adam (lr 0.001, batch 128, 32 hidden
    units); we keep the architecture and optimiser and replace the iteration
    count by early stopping on a validation split by subject, within
    ``max_epochs`` (the budget of ``earlyturn run`` is set by :func:`budget`).
    """

    hidden_size: int = 32
    lr: float = 1e-3
    batch_size: int = 128
    max_epochs: int = 30
    patience: int = 4
    val_fraction: float = 0.2
    threads: int = 1


@dataclass(frozen=True)
class DTWSettings:
    """MD-DTW settings (paper, section IV-C-2 and eq. 8).

    ``mode`` is ``"paper"`` (prefix against the whole template, eq. 8) or
    ``"open_end"``. ``max_candidates`` bounds the template search per class:
    the template (eq. 2) is the medoid of a seeded random sample of at most
    this many training segments of the class (``None``: all of them, as the
    paper). The all-pairs search is quadratic in the class size.
    """

    mode: str = "paper"
    window: int | None = None
    max_candidates: int | None = 150


@dataclass(frozen=True)
class ContextSettings:
    """The task-progress context b_c(requesting) = a + step * t / L (section V-B)."""

    enabled: bool = False
    a: float = 0.4
    step: float = 0.2
    #: ``"expected"``: L is the training fold's median segment length, what a
    #: stream can know (causal); ``"true"``: each segment's own length, the
    #: paper's definition, which tells the predictor how far through the
    #: action it is (only ``fusion_paper`` and the paper's experiment 3).
    length: str = "expected"


@dataclass(frozen=True)
class PrevSettings:
    """The previous fused belief as a source (section V-B).

    ``discount`` is 0 for the paper's undiscounted recursion; a value in
    (0, 1] moves that fraction of the previous mass to Ω before combining.
    """

    enabled: bool = False
    discount: float = 0.0


@dataclass(frozen=True)
class StackSettings:
    """The learned fusion (``combiner = "learned"``, :mod:`earlyturn.stack`).

    Inside every outer fold, ``val_fraction`` of the training subjects
    (seeded, at least one, at least one left) are held out: every candidate
    source is fitted on the others, their per-frame masses on the held-out
    subjects fit the contextual discounts (per source, per class, by frames
    seen), the recursion's forgetting and the context's weight
    (:class:`evidence.calibration.FusionCalibrator`); the cheap sources are
    then refitted on all training subjects. ``candidates`` names what may be
    fused (:data:`CANDIDATES`): ``lstm`` and ``logistic`` per sensor,
    ``*_all`` on all channels, ``context`` (task progress with the expected
    length) and ``previous`` (the recursion). With ``lost_sensor_copies``
    (and two or more sensors) the calibration also sees a copy of every
    validation segment with one sensor, drawn at random, lost throughout, so
    that the discounts hold when a source falls silent. On by default since it
    was measured on the default room (``docs/results.md``): every lost-sensor
    drop smaller (lost:kinect −0.047 against −0.063 averaged over τ), the
    coverage of [bel, pl] 95 % against 36 %, clean F1 at most 0.004 lower, the
    calibration about twice as long; on the 30-subject stand-in +0.017 and
    +0.037 under the two lost sensors, −0.003 on clean data.
    """

    candidates: tuple[str, ...] = CANDIDATES
    val_fraction: float = 0.25
    per_class: bool = True
    time_dependent: bool = True
    penalty: float = 1e-4
    lost_sensor_copies: bool = True
    #: Reference prefixes of the EK-NN source (a seeded class-stratified subsample;
    #: :class:`predictors.eknn_source.EKNNSource` ``max_train``). 2,500 rather than the
    #: classifier's default 5,000 keeps ``earlyturn run`` within its budget: the search
    #: costs in proportion, the fit's leave-one-out search with the square, and the fitted
    #: discounts kept the source's reliability low in fold 0 of the default room (at most 0.66).
    eknn_references: int = 2500


@dataclass(frozen=True)
class ModelConfig:
    """One predictor configuration.

    Parameters
    ----------
    name : str
        Its name in ``results.json``.
    kind : {"lstm", "dtw", "fusion"}
        One LSTM on all channels, MD-DTW on all channels, or per-sensor LSTMs
        fused per frame.
    feature_set : str
        ``raw``, ``te_m`` or ``bte_m`` (section VI-B).
    sources : tuple of str or None
        Fusion only: the sensors whose LSTMs are fused (None: every sensor of
        the segments file's ``sensors`` key).
    selection : {"per_sensor", "global_split"}
        Fusion only: the top m features within each sensor's channels
        (default; every sensor keeps m features, so it stands alone under
        dropout), or the global top m split by sensor (a sensor may get none;
        it is then left out of the fusion).
    rule : str
        Combination rule of :func:`evidence.combine` (``dempster``: the paper).
    combiner : {"rule", "learned", "late_average"}
        Fusion only: ``rule`` fuses the per-sensor LSTMs (with context and
        previous belief as configured) by ``rule``; ``learned`` is the
        learned fusion of :class:`StackSettings`; ``late_average`` averages
        the per-sensor LSTMs' probability vectors.
    stack : StackSettings
        Settings of the learned fusion.
    context, prev : ContextSettings, PrevSettings
        Fusion only: the task-progress context and the temporal recursion.
    lstm, dtw : LSTMSettings, DTWSettings
        Training settings.
    normalization : {"train", "global"}
        Feature normalisation fitted on the training fold (default) or on all
        data (the paper's choice, which leaks).
    seed : int
        Seed of everything stochastic in the configuration.
    """

    name: str
    kind: str
    feature_set: str = "te_10"
    sources: tuple[str, ...] | None = None
    selection: str = "per_sensor"
    rule: str = "dempster"
    context: ContextSettings = field(default_factory=ContextSettings)
    prev: PrevSettings = field(default_factory=PrevSettings)
    combiner: str = "rule"
    stack: StackSettings = field(default_factory=StackSettings)
    lstm: LSTMSettings = field(default_factory=LSTMSettings)
    dtw: DTWSettings = field(default_factory=DTWSettings)
    normalization: str = "train"
    seed: int = 0

    def __post_init__(self) -> None:
        owner = f"earlyturn.configs.ModelConfig({self.name!r})"
        if self.kind not in KINDS:
            raise ConfigError(f"The kind parameter of {owner} must be one of {KINDS}; "
                              f"got {self.kind!r} instead.")
        object.__setattr__(self, "feature_set", parse_feature_set(self.feature_set, owner))
        if self.selection not in SELECTIONS:
            raise ConfigError(f"The selection parameter of {owner} must be one of "
                              f"{SELECTIONS}; got {self.selection!r} instead.")
        if self.rule not in RULES:
            raise ConfigError(f"The rule parameter of {owner} must be one of {RULES}; "
                              f"got {self.rule!r} instead.")
        if self.normalization not in ("train", "global"):
            raise ConfigError(f"The normalization parameter of {owner} must be 'train' or "
                              f"'global'; got {self.normalization!r} instead.")
        if self.dtw.mode not in ("paper", "open_end"):
            raise ConfigError(f"The dtw.mode parameter of {owner} must be 'paper' or "
                              f"'open_end'; got {self.dtw.mode!r} instead.")
        if self.combiner not in COMBINERS:
            raise ConfigError(f"The combiner parameter of {owner} must be one of {COMBINERS}; "
                              f"got {self.combiner!r} instead.")
        if self.context.length not in ("expected", "true"):
            raise ConfigError(f"The context.length parameter of {owner} must be 'expected' or "
                              f"'true'; got {self.context.length!r} instead.")
        bad = [c for c in self.stack.candidates if c not in CANDIDATES]
        if bad or not self.stack.candidates:
            raise ConfigError(f"The stack.candidates parameter of {owner} must be a non-empty "
                              f"list drawn from {CANDIDATES}; got {list(self.stack.candidates)} "
                              f"instead.")
        object.__setattr__(self, "stack", replace(
            self.stack, candidates=tuple(str(c) for c in self.stack.candidates)))
        if not 0.0 < float(self.stack.val_fraction) < 1.0:
            raise ConfigError(f"The stack.val_fraction parameter of {owner} must be in (0, 1); "
                              f"got {self.stack.val_fraction!r} instead.")
        if not 0.0 <= float(self.prev.discount) <= 1.0:
            raise ConfigError(f"The prev.discount parameter of {owner} must be in [0, 1]; "
                              f"got {self.prev.discount!r} instead.")
        if self.lstm.max_epochs < 1 or self.lstm.hidden_size < 1 or self.lstm.batch_size < 1:
            raise ConfigError(f"The lstm settings of {owner} must have max_epochs, hidden_size "
                              f"and batch_size >= 1; got {self.lstm!r} instead.")
        if self.sources is not None:
            object.__setattr__(self, "sources", tuple(str(s) for s in self.sources))
            if not self.sources:
                raise ConfigError(f"The sources parameter of {owner} must name at least one "
                                  f"sensor; got an empty list instead.")

    @property
    def label(self) -> str:
        """A human label, e.g. ``TE_10 + prev + context`` (the paper's legend)."""
        fs = self.feature_set.upper()
        if self.kind == "fusion":
            if self.combiner == "learned":
                return "learned fusion (" + ", ".join(self.stack.candidates) + ")"
            if self.combiner == "late_average":
                return f"late average of per-sensor LSTMs {fs}"
            parts = [fs] + (["prev"] if self.prev.enabled else []) + \
                (["context"] if self.context.enabled else [])
            if self.context.enabled and self.context.length == "true":
                parts[-1] = "context (true length)"
            return "fusion " + " + ".join(parts)
        if self.kind in ("logistic", "boosting"):
            return f"{self.kind} on prefix statistics"
        return f"{self.kind.upper()} {fs}"

    def to_dict(self) -> dict[str, Any]:
        """Plain JSON-able dict (for ``results.json`` and the model manifest)."""
        d = dataclasses.asdict(self)
        if d["sources"] is not None:
            d["sources"] = list(d["sources"])
        d["stack"]["candidates"] = list(d["stack"]["candidates"])
        return d

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> ModelConfig:
        """Inverse of :meth:`to_dict`."""
        d = dict(d)
        for key, typ in (("context", ContextSettings), ("prev", PrevSettings),
                         ("lstm", LSTMSettings), ("dtw", DTWSettings),
                         ("stack", StackSettings)):
            if key in d and isinstance(d[key], dict):
                d[key] = typ(**d[key])
        if d.get("sources") is not None:
            d["sources"] = tuple(d["sources"])
        if isinstance(d.get("stack"), StackSettings):
            d["stack"] = replace(d["stack"], candidates=tuple(d["stack"].candidates))
        return cls(**d)


def _named() -> dict[str, ModelConfig]:
    out: dict[str, ModelConfig] = {}
    out["fusion"] = ModelConfig("fusion", "fusion", combiner="learned")
    out["fusion_paper"] = ModelConfig("fusion_paper", "fusion",
                                      context=ContextSettings(True, length="true"),
                                      prev=PrevSettings(True))
    out["lstm"] = ModelConfig("lstm", "lstm")
    out["dtw"] = ModelConfig("dtw", "dtw")
    out["logistic"] = ModelConfig("logistic", "logistic")
    out["boosting"] = ModelConfig("boosting", "boosting")
    out["late_average"] = ModelConfig("late_average", "fusion", combiner="late_average")
    for fs in ("raw", "te_10", "te_30", "te_50", "bte_10", "bte_30", "bte_50"):
        out[f"lstm_{fs}"] = ModelConfig(f"lstm_{fs}", "lstm", feature_set=fs)
    for fs in ("raw", "te_10", "te_30", "te_50"):
        out[f"dtw_{fs}"] = ModelConfig(f"dtw_{fs}", "dtw", feature_set=fs)
    for suffix, ctx, prev in (("", False, False), ("_context", True, False),
                              ("_prev", False, True), ("_prev_context", True, True)):
        name = f"fusion_te_10{suffix}"
        # the paper's experiment 3: its context reads the true length (labelled so)
        out[name] = ModelConfig(name, "fusion", context=ContextSettings(ctx, length="true"),
                                prev=PrevSettings(prev))
    return out


NAMED_CONFIGS: dict[str, ModelConfig] = _named()
"""Every named configuration, by name."""

MAIN_CONFIGS: tuple[str, ...] = ("fusion", "fusion_paper", "lstm", "dtw", "logistic", "boosting",
                                 "late_average")
"""The configurations of ``earlyturn run`` and ``earlyturn evaluate``."""

#: The configurations of the other tasks of ``earlyturn run`` (``tasks.<name>`` of
#: results.json): fewer and cheaper than the binary task's, so that the run keeps its budget.
TASK_CONFIGS: dict[str, tuple[str, ...]] = {
    "instrument": ("fusion_paper", "late_average", "lstm", "dtw"),
}


def task_configs(task: str, preset: str = "run") -> list[ModelConfig]:
    """The configurations of another task of ``earlyturn run`` with a budget preset.

    >>> [c.name for c in task_configs("instrument")]
    ['fusion_paper', 'late_average', 'lstm', 'dtw']
    """
    if task not in TASK_CONFIGS:
        raise ConfigError(f"The task of earlyturn.configs.task_configs must be one of "
                          f"{sorted(TASK_CONFIGS)}; got {task!r} instead.")
    return [budget(get_config(n), preset) for n in TASK_CONFIGS[task]]


def config_names() -> list[str]:
    """The names :func:`get_config` knows."""
    return list(NAMED_CONFIGS)


def get_config(name: str, **overrides: Any) -> ModelConfig:
    """The named configuration, with fields replaced by ``overrides``.

    Raises
    ------
    ConfigError
        For an unknown name, listing the known ones.
    """
    if name not in NAMED_CONFIGS:
        raise ConfigError(f"The configuration name of earlyturn.configs.get_config must be one "
                          f"of {config_names()}; got {name!r} instead.")
    cfg = NAMED_CONFIGS[name]
    return replace(cfg, **overrides) if overrides else cfg


def budget(config: ModelConfig, preset: str) -> ModelConfig:
    """The configuration with the training budget of a preset.

    ``"run"`` keeps ``earlyturn run`` (12 folds, seven configurations, four
    LSTMs a fold) within 10 minutes on 2 cores: 25 epochs at most and a
    template searched among 80 segments per class (30 and 120 until session
    6, when the run took 10 min 29 s from a fresh cache; ``docs/results.md``);
    ``"reproduce"`` allows more epochs and a larger template search;
    ``"test"`` is tiny (a couple of epochs).
    """
    presets = {
        "run": (LSTMSettings(max_epochs=25, patience=4), 80),
        "reproduce": (LSTMSettings(max_epochs=40, patience=5), 200),
        "test": (LSTMSettings(max_epochs=2, patience=1, batch_size=64), 20),
        "paper": (LSTMSettings(max_epochs=200, patience=20), None),
    }
    if preset not in presets:
        raise ConfigError(f"The preset parameter of earlyturn.configs.budget must be one of "
                          f"{sorted(presets)}; got {preset!r} instead.")
    lstm, cand = presets[preset]
    lstm = replace(lstm, threads=config.lstm.threads)
    return replace(config, lstm=lstm, dtw=replace(config.dtw, max_candidates=cand))


@dataclass(frozen=True)
class EvaluationConfig:
    """What ``earlyturn evaluate --config FILE.toml`` evaluates.

    Attributes
    ----------
    configs : tuple of ModelConfig
        The configurations, in report order.
    taus : tuple of float
        The prefix fractions τ.
    preset : str
        The training budget (:func:`budget`).
    """

    configs: tuple[ModelConfig, ...]
    taus: tuple[float, ...] = (0.1, 0.2, 0.3, 0.4, 0.5, 0.6, 0.7, 0.8, 0.9, 1.0)
    preset: str = "run"


_TOP_KEYS = {"evaluation", "training"} | set(MAIN_CONFIGS)
_EVAL_KEYS = {"configs", "taus", "preset", "seed"}
_FUSION_KEYS = {"sources", "feature_set", "selection", "rule", "normalization", "context", "prev",
                "stack"}
_SINGLE_KEYS = {"feature_set", "normalization"}
_DTW_KEYS = {"feature_set", "normalization", "mode", "window", "max_candidates"}
_TRAIN_KEYS = {f.name for f in dataclasses.fields(LSTMSettings)}


def _check_keys(table: dict[str, Any], allowed: set[str], where: str, path: Path) -> None:
    extra = sorted(set(table) - allowed)
    if extra:
        raise ConfigError(f"The [{where}] table of the configuration file {path} may only hold "
                          f"{sorted(allowed)}; got unknown key(s) {extra} instead.")


def _check_settings(cfg: ModelConfig) -> None:
    """Values from a file: the type of each setting's default and the range its model needs."""
    for part in ("lstm", "dtw", "context", "prev", "stack"):
        obj = getattr(cfg, part)
        for f in dataclasses.fields(obj):
            v, d = getattr(obj, f.name), f.default
            num = isinstance(v, (int, float)) and not isinstance(v, bool)
            if (v is None and "None" in str(f.type)) or f.name == "candidates":
                continue
            if isinstance(d, (bool, str)):
                ok, want = type(v) is type(d), type(d).__name__
            elif isinstance(d, int) or d is None:
                low = 0 if f.name in ("patience", "window") else 1
                ok, want = isinstance(v, int) and num and v >= low, f"an integer >= {low}"
            else:
                lo, hi = {"lr": (1e-300, math.inf), "val_fraction": (0.0, 1.0 - 1e-12),
                          "a": (0.0, 1.0), "discount": (0.0, 1.0)}.get(f.name,
                                                                       (-math.inf, math.inf))
                ok = num and math.isfinite(v) and lo <= v <= hi
                want = f"a finite number in [{lo:g}, {hi:g}]"
            if not ok:
                raise ConfigError(f"The {part}.{f.name} setting of configuration {cfg.name!r} "
                                  f"must be {want}; got {v!r} instead.")
    if not 0.0 <= cfg.context.a + cfg.context.step <= 1.0:
        raise ConfigError(f"The context of configuration {cfg.name!r} must have "
                          f"0 <= a + step <= 1 (a belief); got a={cfg.context.a!r}, "
                          f"step={cfg.context.step!r} instead.")


def _naming_the_file(load: Any) -> Any:
    """Every error of ``load(path)`` as a ConfigError naming the file: TOML values are untyped."""
    @functools.wraps(load)
    def wrapped(path: str | Path) -> EvaluationConfig:
        try:
            return load(path)
        except ConfigError as exc:
            if str(Path(path)) in str(exc):
                raise
            raise ConfigError(f"In the configuration file {Path(path)}: {exc}") from None
        except (OSError, TypeError, ValueError, AttributeError) as exc:
            raise ConfigError(f"The configuration file {Path(path)} cannot be read as a "
                              f"configuration ({type(exc).__name__}: {exc})") from None
    return wrapped


@_naming_the_file
def load_config(path: str | Path) -> EvaluationConfig:
    """Read an evaluation configuration from a TOML file.

    Every table is optional; what is left out keeps the defaults of the named
    configurations ``fusion``, ``lstm`` and ``dtw``. Unknown keys are errors.

    .. code-block:: toml

        [evaluation]
        configs = ["fusion", "lstm", "dtw"]   # which of the three to run
        taus = [0.1, 0.2, 0.3, 0.4, 0.5, 0.6, 0.7, 0.8, 0.9, 1.0]
        preset = "run"                        # training budget: test, run, reproduce, paper
        seed = 0

        [fusion]
        sources = ["myo", "epoc", "kinect"]   # sensors (the file's `sensors` key)
        feature_set = "te_10"
        selection = "per_sensor"              # or "global_split"
        rule = "dempster"
        context = { enabled = true, a = 0.4, step = 0.2 }
        prev = { enabled = true, discount = 0.0 }

        [lstm]
        feature_set = "te_10"

        [dtw]
        feature_set = "te_10"
        mode = "paper"                        # or "open_end"
        max_candidates = 150

        [training]                            # every LSTM
        hidden_size = 32
        max_epochs = 30
        patience = 4

    Raises
    ------
    ConfigError
        Unreadable TOML, unknown tables or keys, bad values — naming the file.
    """
    path = Path(path)
    try:
        data = tomllib.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise ConfigError(f"The configuration file {path} does not exist.") from None
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"The configuration file {path} is not valid TOML: {exc}") from None
    _check_keys(data, _TOP_KEYS, "top level", path)
    ev = data.get("evaluation", {})
    _check_keys(ev, _EVAL_KEYS, "evaluation", path)
    names = ev.get("configs", list(MAIN_CONFIGS))
    if not isinstance(names, list) or not names or any(n not in MAIN_CONFIGS for n in names):
        raise ConfigError(f"The evaluation.configs key of the configuration file {path} must be "
                          f"a non-empty list drawn from {list(MAIN_CONFIGS)}; got {names!r} "
                          f"instead.")
    seed = ev.get("seed", 0)
    preset = ev.get("preset", "run")
    taus = ev.get("taus", list(EvaluationConfig.__dataclass_fields__["taus"].default))
    try:
        taus = tuple(float(t) for t in taus)
    except (TypeError, ValueError):
        raise ConfigError(f"The evaluation.taus key of the configuration file {path} must be a "
                          f"list of numbers in (0, 1]; got {taus!r} instead.") from None
    if not taus or any(not 0 < t <= 1 for t in taus) or list(taus) != sorted(set(taus)):
        raise ConfigError(f"The evaluation.taus key of the configuration file {path} must be an "
                          f"increasing list of numbers in (0, 1]; got {list(taus)!r} instead.")
    training = data.get("training", {})
    _check_keys(training, _TRAIN_KEYS, "training", path)
    out = []
    for name in names:
        base = budget(get_config(name), preset)
        table = data.get(name, {})
        allowed = {"fusion": _FUSION_KEYS, "dtw": _DTW_KEYS}.get(base.kind, _SINGLE_KEYS)
        _check_keys(table, allowed, name, path)
        if isinstance(seed, bool) or not isinstance(seed, int):
            raise ConfigError(f"The evaluation.seed key of the configuration file {path} must be "
                              f"an integer; got {seed!r} instead.")
        kw: dict[str, Any] = {"seed": int(seed)}
        try:
            kw["lstm"] = replace(base.lstm, **training)
            for key in ("feature_set", "normalization", "selection", "rule"):
                if key in table:
                    kw[key] = table[key]
            if "sources" in table:
                if not isinstance(table["sources"], list) or \
                        not all(isinstance(x, str) for x in table["sources"]):
                    raise ConfigError(f"The sources key of [{name}] must be a list of sensor "
                                      f"names; got {table['sources']!r} instead.")
                kw["sources"] = tuple(table["sources"])
            # a table overrides the named configuration's settings key by key
            if "context" in table:
                kw["context"] = replace(base.context, **table["context"])
            if "prev" in table:
                kw["prev"] = replace(base.prev, **table["prev"])
            if "stack" in table:
                st = dict(table["stack"])
                if "candidates" in st:
                    st["candidates"] = tuple(st["candidates"])
                kw["stack"] = replace(base.stack, **st)
            dtw_kw = {k: table[k] for k in ("mode", "window", "max_candidates") if k in table}
            if dtw_kw:
                kw["dtw"] = replace(base.dtw, **dtw_kw)
            out.append(replace(base, **kw))
            _check_settings(out[-1])
        except TypeError as exc:
            raise ConfigError(f"The [{name}] table of the configuration file {path} is "
                              f"malformed: {exc}") from None
        except ConfigError as exc:
            raise ConfigError(f"In the configuration file {path}: {exc}") from None
    return EvaluationConfig(configs=tuple(out), taus=taus, preset=preset)
