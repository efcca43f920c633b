"""The base of every exception that :mod:`predictors` raises: :class:`PredictorError`.

Each error lives with the code that raises it and subclasses
:class:`PredictorError`, which subclasses :class:`ValueError`, so
``except ValueError`` keeps working for callers who do not know this module,
and one ``except PredictorError`` catches them all::

    PredictorError(ValueError)
    ├── InvalidSegmentsError     predictors.segments       malformed segments arrays or file (.file, .key)
    ├── EvaluationError          predictors.evaluation     data or model output that cannot be evaluated
    ├── StatsInputError          predictors.stats          tables the ANOVA or Tukey's test cannot run on
    ├── ModelFileError           predictors.lstm           an unreadable or corrupted model file (.path)
    ├── EKNNError                predictors.eknn           input the EK-NN classifier cannot work with
    ├── PrefixStatsError         predictors.prefix_stats   input the prefix statistics cannot be used with
    │   └── PrefixStatsFileError                           an unreadable prefix-statistics file (.path)
    └── WindowBaselineError      predictors.window_baseline  input or parameters the window detector refuses
        └── WindowBaselineFileError                        an unreadable window-detector file (.path)

They are not evidence-theory concepts, so they do not derive from
:class:`evidence.EvidenceError` (the core's own errors); an error of the core
raised inside a predictor (an invalid mass, a source not fitted) keeps its
own class. The application's errors have their own base,
:class:`earlyturn.errors.EarlyturnError`. This module imports only the
standard library, so importing it never pulls in torch.
"""

from __future__ import annotations

import os

__all__ = ["PredictorError"]


class PredictorError(ValueError):
    """Base class of every error raised by :mod:`predictors` (see the module docstring)."""


class _FileError:
    """What the model-file errors share: ``Error(path, message)`` reads ``model file 'PATH':
    message`` and keeps ``.path`` (``ModelFileError``, ``PrefixStatsFileError``,
    ``WindowBaselineFileError``)."""

    def __init__(self, path: str | os.PathLike[str], message: str) -> None:
        super().__init__(f"model file '{os.fspath(path)}': {message}")
        self.path = os.fspath(path)
