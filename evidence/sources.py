"""Evidence sources: the one small interface every producer of belief implements.

A source has a ``name``, a ``frame`` and one required ability,
:meth:`EvidenceSource.evaluate`: turn its input for a batch of time steps into
a :class:`~evidence.Mass` of that batch shape on its frame. Everything else is
optional and *declared* by class attributes, which the conformance kit
(:func:`evidence.testing.check_source`) and :class:`evidence.Fusion` read:

========== ==============================================================
streaming  implements :meth:`reset` and :meth:`step` (one frame at a time)
learned    implements :meth:`fit`
stochastic takes a ``seed`` parameter; equal seeds give equal output
needs_state reads a :class:`FusionState` (time index, segment length)
recursive  reads the previous fused mass (``FusionState.previous``)
needs_input consumes an input array (False for context-only sources)
========== ==============================================================

Shapes. A sequence source receives ``x`` of shape ``(*lead, T, C)`` and
returns a mass with ``batch_shape == (*lead, T)``; ``step`` receives
``(*lead, C)`` and returns ``(*lead,)``. ``mask`` (bool, ``(*lead, T)``, True =
dropped) makes those frames vacuous.

Constructor parameters are stored verbatim as attributes of the same name
(as in scikit-learn), so :meth:`get_params` and :meth:`clone` work for every
source without extra code.
"""

from __future__ import annotations

import copy
import inspect
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, ClassVar

import numpy as np

if TYPE_CHECKING:  # pragma: no cover
    from evidence._frame import Frame
    from evidence._mass import Mass

__all__ = ["EvidenceSource", "FusionState", "FunctionSource", "ConstantSource"]


@dataclass(frozen=True)
class FusionState:
    """What the fusion engine tells a source that declares ``needs_state``.

    Parameters
    ----------
    t : int or ndarray or None
        Frame index within the segment or stream. In batch calls it is None:
        the frames are ``0 .. T-1`` along the time axis (plus ``offset``).
        In ``step`` it is the index of the current frame.
    lengths : ndarray of int, shape ``lead``, or None
        True segment lengths L when known (segments); None on a stream.
    previous : Mass or None
        The previous fused mass, batch ``lead`` (``step``), for recursive
        sources. None at the first frame.
    offset : int
        Index of the first frame of a batch call within its stream.
    """

    t: Any = None
    lengths: Any = None
    previous: Any = None
    offset: int = 0


class EvidenceSource:
    """Base class of every evidence source.

    Subclasses set ``name`` and ``frame`` (usually constructor parameters) and
    implement :meth:`evaluate`; optional abilities are declared by the class
    attributes below and implemented by the matching methods.
    """

    streaming: ClassVar[bool] = False
    learned: ClassVar[bool] = False
    stochastic: ClassVar[bool] = False
    needs_state: ClassVar[bool] = False
    recursive: ClassVar[bool] = False
    needs_input: ClassVar[bool] = True

    name: str
    frame: Frame

    # -- required -----------------------------------------------------------
    def evaluate(self, x: np.ndarray | None, *, mask: np.ndarray | None = None,
                 state: FusionState | None = None) -> Mass:
        """Masses for a batch of time steps: ``x`` ``(*lead, T, C)`` -> batch ``(*lead, T)``."""
        raise NotImplementedError(f"{type(self).__name__} must implement evaluate()")

    # -- optional -----------------------------------------------------------
    def fit(self, x: np.ndarray, y: np.ndarray, **kwargs: Any) -> EvidenceSource:
        """Learn from data; only for sources that declare ``learned = True``."""
        raise NotImplementedError(f"{type(self).__name__} does not learn (learned=False)")

    def reset(self, lead: tuple[int, ...] = ()) -> None:
        """Forget the streaming state; the next :meth:`step` is frame 0."""
        if self.streaming:
            raise NotImplementedError(f"{type(self).__name__} declares streaming but has no reset()")

    def step(self, x_t: np.ndarray | None, *, dropped: np.ndarray | bool = False,
             state: FusionState | None = None) -> Mass:
        """The mass of one frame: ``x_t`` ``(*lead, C)`` -> batch ``(*lead,)``."""
        raise NotImplementedError(f"{type(self).__name__} is not a streaming source (streaming=False)")

    # -- parameters ----------------------------------------------------------
    @classmethod
    def _param_names(cls) -> list[str]:
        sig = inspect.signature(cls.__init__)
        return [p.name for p in sig.parameters.values()
                if p.name != "self" and p.kind not in (p.VAR_POSITIONAL, p.VAR_KEYWORD)]

    def get_params(self) -> dict[str, Any]:
        """Constructor parameters, exactly as given (stored as same-named attributes)."""
        return {k: getattr(self, k) for k in self._param_names()}

    def clone(self) -> EvidenceSource:
        """A new, unfitted source with deep copies of the same parameters."""
        return type(self)(**copy.deepcopy(self.get_params()))

    @classmethod
    def conformance_example(cls) -> tuple[EvidenceSource, dict[str, Any]]:
        """A small ready-to-use instance and the keyword arguments for ``check_source``.

        Registered sources override this so that one parametrised test can run
        every plugin through :func:`evidence.testing.check_source`:
        ``source, kwargs = cls.conformance_example(); check_source(source, **kwargs)``.
        """
        raise NotImplementedError(f"{cls.__name__} provides no conformance_example()")

    def __repr__(self) -> str:
        params = ", ".join(f"{k}={v!r}" for k, v in self.get_params().items()
                           if k not in ("frame",))
        return f"{type(self).__name__}({params})"
