"""The base of every error the application raises: :class:`EarlyturnError`.

Each error lives with the code that raises it and subclasses
:class:`EarlyturnError`, which subclasses :class:`ValueError`, so
``except ValueError`` keeps working, and one ``except EarlyturnError``
catches every error a user of :mod:`earlyturn` can fix::

    EarlyturnError(ValueError)
    ├── ConfigError          earlyturn.configs       an unknown or malformed configuration or TOML file
    ├── DataError            earlyturn.data          a recording or dataset file (.path, .item); see
    │                                                earlyturn.data._errors for XDFError, RecordingError,
    │                                                EventsError, DatasetError
    ├── ExperimentError      earlyturn.models        an experiment that cannot run on its data or arguments
    ├── StackError           earlyturn.stack         the learned fusion cannot be built or read
    ├── ReplayError          earlyturn.replay        a bad dropout SPEC, models that do not fit the recording
    └── LiveError            earlyturn.live.config   a stream that does not match its spec, a bad option

The errors of the packages below keep their own bases:
:class:`predictors.exceptions.PredictorError` and
:class:`evidence.EvidenceError`. The command line (:mod:`earlyturn.cli`)
turns any :data:`USER_ERRORS` that a verb raises into one line
``error: <message>`` on stderr and exit status 2.
"""

from __future__ import annotations

from predictors.exceptions import PredictorError

__all__ = ["EarlyturnError", "USER_ERRORS"]


class EarlyturnError(ValueError):
    """Base class of every error raised by :mod:`earlyturn` (see the module docstring)."""


#: What the command line reports as the user's error (one line, exit status 2): the
#: application's errors and those of the predictors it runs (segments files, model files).
USER_ERRORS: tuple[type[Exception], ...] = (EarlyturnError, PredictorError)
