"""The temporal recursion: the previous fused mass as a source.

Zhou & Wachs fuse, at every frame t, the sensors' masses, the context and
"the final BBA from the previous time frame b̃^{t-1}" by Dempster's rule, with
the same weight for every input, i.e. without discounting.
:class:`TemporalRecursion` is that source; :class:`evidence.Fusion` feeds it
the fused mass of the frame before (``FusionState.previous``).

Undiscounted, the recursion under Dempster's rule is a running product of
commonalities: every frame's evidence stays in forever at full weight, so
after a long run of agreeing frames the fused mass is practically
categorical and new evidence can hardly move it ("lock-in"). An optional
discount (``reliability < 1``) bounds that: the previous mass is discounted
before it is fused, so evidence ``k`` frames old is weakened about as if
discounted ``k`` times — an exponential decay with half-life
``log 2 / -log(reliability)`` frames (:meth:`TemporalRecursion.with_half_life`).

This module is a source only; the recursion itself happens in the fusion.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from evidence.sources import EvidenceSource, FusionState, as_mask, mask_values

__all__ = ["TemporalRecursion"]


class TemporalRecursion(EvidenceSource):
    """The previous fused mass ``b̃^{t-1}``, optionally discounted.

    Parameters
    ----------
    name : str, default "previous"
    frame : Frame, optional
        Default: the paper's ``Frame(["operating", "requesting"])``.
    reliability : float in [0, 1], default 1.0
        Discount of the previous mass: 1 is the paper (no discount), 0 turns
        the recursion off (vacuous).

    Notes
    -----
    At the first frame of a segment or stream there is no previous mass and
    the source is vacuous. In a batch call, ``state.previous`` is a mass of
    batch ``(*lead, T)`` whose entry ``t`` is the fused mass of frame ``t-1``
    (vacuous at ``t = 0``); in :meth:`step` it is the previous fused mass of
    batch ``lead`` (None at the first frame).

    References
    ----------
    .. [1] T. Zhou, J. P. Wachs, "Early prediction for physical human robot
       collaboration in the operating room", Sec. V-B.
    .. [2] P. Smets, "Belief functions: the disjunctive rule of combination
       and the generalized Bayesian theorem", IJAR 9, 1993 (discounting).

    Examples
    --------
    >>> from evidence import Mass
    >>> from evidence.sources import FusionState
    >>> rec = TemporalRecursion(reliability=0.5)
    >>> prev = Mass.from_dict(rec.frame, {"requesting": 0.8, "operating": 0.2})
    >>> rec.step(None, state=FusionState(t=1, previous=prev))
    m({operating}=0.1, {requesting}=0.4, Ω=0.5)
    """

    streaming = True
    needs_state = True
    recursive = True
    needs_input = False

    def __init__(self, name: str = "previous", frame: Any = None, *, reliability: float = 1.0) -> None:
        from evidence import Frame
        frame = Frame(["operating", "requesting"]) if frame is None else frame
        if not isinstance(frame, Frame):
            raise TypeError(f"The 'frame' parameter of TemporalRecursion must be an evidence.Frame. Got {frame!r}.")
        if isinstance(reliability, bool) or not isinstance(reliability, (int, float, np.floating)) \
                or not 0.0 <= float(reliability) <= 1.0:
            raise ValueError("The 'reliability' parameter of TemporalRecursion must be a number in [0, 1]. "
                             f"Got {reliability!r} instead.")
        if not isinstance(name, str) or not name:
            raise TypeError(f"The 'name' parameter of TemporalRecursion must be a non-empty str. Got {name!r}.")
        self.name = name
        self.frame = frame
        self.reliability = reliability

    @classmethod
    def with_half_life(cls, half_life: float, name: str = "previous", frame: Any = None) -> TemporalRecursion:
        """A recursion whose old evidence fades with the given half-life in frames.

        ``reliability = 0.5 ** (1 / half_life)``; ``inf`` gives the paper's 1.
        """
        if isinstance(half_life, bool) or not isinstance(half_life, (int, float)) or not half_life > 0:
            raise ValueError("The 'half_life' parameter of TemporalRecursion.with_half_life must be a positive "
                             f"number of frames. Got {half_life!r} instead.")
        rel = 1.0 if math.isinf(half_life) else 0.5 ** (1.0 / float(half_life))
        return cls(name, frame, reliability=rel)

    @property
    def passthrough(self) -> bool:
        """True when the source returns the previous mass unchanged (the paper).

        :class:`evidence.Fusion` reads it to run the undiscounted recursion
        vectorised over time.
        """
        return float(self.reliability) == 1.0

    @property
    def previous_reliability(self) -> float:
        """The constant discount this source applies to the previous fused mass.

        :class:`evidence.Fusion` reads it to run a discounted recursion as a
        parallel matrix scan instead of a loop over time.
        """
        return float(self.reliability)

    def _transform(self, prev: Any, shape: tuple[int, ...], mask: Any, owner: str) -> Any:
        from evidence import Mass
        if prev is None:
            if len(self.frame) > 20:     # a frame held as focal sets only: the sparse vacuous mass
                from evidence import SparseMass
                return SparseMass.vacuous(self.frame, shape)
            vals = np.zeros(shape + (self.frame.size,))
            vals[..., -1] = 1.0
            return Mass(self.frame, vals, validate=False)
        from evidence import SparseMass
        if isinstance(prev, SparseMass) and prev.frame == self.frame:
            # a large frame's fused mass (focal sets): the same discount, without the 2**n values
            if prev.batch_shape != shape:
                raise ValueError(f"{owner}: state.previous must have batch shape {shape}. Got {prev.batch_shape}.")
            m = as_mask(mask, shape, owner)
            m = np.zeros(shape, dtype=bool) if m is None else m
            r = np.where(m, 0.0, 1.0 if self.passthrough else float(self.reliability))
            return prev if not m.any() and self.passthrough else prev.discount(r)
        if not isinstance(prev, Mass) or prev.frame != self.frame:
            raise TypeError(f"{owner}: state.previous must be a Mass or SparseMass on {self.frame!r}. "
                            f"Got {prev!r}.")
        if prev.batch_shape != shape:
            raise ValueError(f"{owner}: state.previous must have batch shape {shape}. Got {prev.batch_shape}.")
        vals = prev.values
        if not self.passthrough:
            r = float(self.reliability)
            vals = vals * r
            vals[..., -1] += 1.0 - r
        m = as_mask(mask, shape, owner)
        return Mass(self.frame, mask_values(vals, m), validate=False)

    def evaluate(self, x: np.ndarray | None = None, *, mask: np.ndarray | None = None,
                 state: FusionState | None = None) -> Any:
        """The previous fused masses ``state.previous`` (batch ``(*lead, T)``), discounted."""
        owner = f"TemporalRecursion {self.name!r}"
        if state is None:
            raise ValueError(f"{owner} needs a FusionState with previous (or batch_shape). Got None.")
        if state.batch_shape is not None:
            shape = tuple(state.batch_shape)
        elif state.previous is not None:
            shape = tuple(state.previous.batch_shape)
        else:
            raise ValueError(f"{owner} needs state.previous or state.batch_shape. Got {state!r}.")
        return self._transform(state.previous, shape, mask, owner)

    def reset(self, lead: tuple[int, ...] = ()) -> None:
        """Nothing is kept here: the fusion passes the previous mass each frame."""
        self._lead = tuple(lead)

    def step(self, x_t: np.ndarray | None = None, *, dropped: np.ndarray | bool = False,
             state: FusionState | None = None) -> Any:
        """The previous fused mass of batch ``lead`` (vacuous when there is none)."""
        owner = f"TemporalRecursion {self.name!r}.step"
        prev = None if state is None else state.previous
        if state is not None and state.batch_shape is not None:
            shape = tuple(state.batch_shape)
        elif prev is not None:
            shape = tuple(prev.batch_shape)
        else:
            shape = getattr(self, "_lead", ())
        return self._transform(prev, shape, dropped, owner)

    @classmethod
    def conformance_example(cls) -> tuple[EvidenceSource, dict[str, Any]]:
        """A discounted recursion over 5 frames of given previous masses (vacuous first)."""
        from evidence import Mass
        src = cls(reliability=0.8)
        rng = np.random.default_rng(1)
        vals = rng.dirichlet(np.ones(4), size=5)
        vals[:, 0] = 0.0
        vals /= vals.sum(axis=1, keepdims=True)
        vals[0] = [0.0, 0.0, 0.0, 1.0]
        prev = Mass(src.frame, vals)
        return src, {"example_input": None, "state": FusionState(previous=prev, batch_shape=(5,))}
