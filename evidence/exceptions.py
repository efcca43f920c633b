"""Every exception that :mod:`evidence` raises, in one place.

Each one subclasses the builtin it refines, so ``except ValueError`` keeps
working for callers who do not know this module::

    EvidenceError
    ├── InvalidFrameError(ValueError)       empty frame, duplicate or unknown hypotheses
    ├── InvalidMassError(ValueError)        negative, NaN/inf, not summing to 1, wrong length
    ├── FrameMismatchError(ValueError)      masses on different frames meet
    ├── TotalConflictError(ValueError)      K = 1 under a normalised rule
    ├── DogmaticSourceError(ValueError)     decombination of a source with q(A) = 0
    ├── DenseLimitError(ValueError)         a dense 2**n array would be too large
    ├── NotFittedError(ValueError, AttributeError)
    ├── PluginValidationError(TypeError)    a source that does not meet the interface
    └── SourceNotFoundError(LookupError)    no registered source of that name

Only the core raises these. The packages above it have their own bases, as
they are not evidence-theory concepts: ``predictors.exceptions.PredictorError``
(segments, evaluation, statistics, model files, ...) and
``earlyturn.errors.EarlyturnError`` (every application error); both are
``ValueError`` too.

The conflict K and the weight of conflict ``-log(1 - K)`` are two different
quantities with two different names (:func:`evidence.conflict` and
:func:`evidence.weight_of_conflict`); nothing here calls the latter "conflict".
"""

from __future__ import annotations

from collections.abc import Sequence

__all__ = [
    "EvidenceError",
    "InvalidFrameError",
    "InvalidMassError",
    "FrameMismatchError",
    "TotalConflictError",
    "DogmaticSourceError",
    "DenseLimitError",
    "NotFittedError",
    "PluginValidationError",
    "SourceNotFoundError",
]


class EvidenceError(Exception):
    """Base class of every error raised by :mod:`evidence`."""


class InvalidFrameError(EvidenceError, ValueError):
    """A frame of discernment, or a subset of one, is malformed."""


class InvalidMassError(EvidenceError, ValueError):
    """Mass values that are not a valid basic belief assignment."""


class FrameMismatchError(EvidenceError, ValueError):
    """Two masses on different frames were asked to interact."""


class TotalConflictError(EvidenceError, ValueError):
    """The sources are in total conflict (K = 1): a normalised rule is undefined.

    Attributes
    ----------
    positions : tuple of tuple of int
        Batch positions (index tuples into the batch shape) where K = 1.
    sources : tuple of str
        Names of the combined sources, when the caller knows them.
    """

    def __init__(self, message: str, positions: Sequence[tuple[int, ...]] = (),
                 sources: Sequence[str] = ()) -> None:
        super().__init__(message)
        self.positions = tuple(tuple(int(i) for i in p) for p in positions)
        self.sources = tuple(sources)


class DogmaticSourceError(EvidenceError, ValueError):
    """Removing a source from a combination is undefined: it is dogmatic (some q(A) = 0)."""


class DenseLimitError(EvidenceError, ValueError):
    """A dense array of ``2**n`` masses would exceed the configured size limit."""


class NotFittedError(EvidenceError, ValueError, AttributeError):
    """A learned source was used before :meth:`fit`."""


class PluginValidationError(EvidenceError, TypeError):
    """A plugin does not meet the evidence-source interface.

    Attributes
    ----------
    plugin : str
        The name under which the plugin was registered (or its entry point).
    """

    def __init__(self, plugin: str, message: str) -> None:
        super().__init__(f"plugin {plugin!r}: {message}")
        self.plugin = plugin


class SourceNotFoundError(EvidenceError, LookupError):
    """No evidence source is registered under the requested name."""
