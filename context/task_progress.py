"""Task progress as evidence: the paper's linear context mass.

Zhou & Wachs (Sec. "DST in Turn-taking Prediction") assume that a surgeon's
intention to request an instrument grows stronger as the action goes on, and
fuse a context mass

    b_c^t(requesting) = a + step · t / L,   b_c^t(operating) = 1 − b_c^t(requesting)

with ``a = 0.4`` and ``step = 0.2``, where ``t`` is the time since the start
of the action and ``L`` its length. :class:`TaskProgress` is that source.

The length leak. In a segment the paper uses the segment's *true* length L,
which is only known once the action has ended: at test time this tells the
predictor how far through the action it is, information a live system does
not have. :class:`TaskProgress` reproduces the paper when the fusion engine
passes the true lengths (``Fusion.run(..., lengths=L)``); with
``expected_length`` set it uses that fixed L instead (e.g. the median action
length of the training data, about 2 s = 40 frames in the paper), which is
what a stream can do, and never reads the true lengths.

Any number of classes. On a frame of k hypotheses whose first is the
background (no event, e.g. ``operating``), the intention that grows is "some
event is coming", not one class: the growing mass goes to the *set* of the
non-background hypotheses and the rest to the background, and the context
says nothing about which event it is (``hypothesis`` names the set). On the
paper's two-hypothesis frame the set is ``{requesting}``, the same numbers.

This module is a source only; it knows nothing of sensors or of the fusion.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from evidence.sources import EvidenceSource, FusionState, as_mask, vacate

__all__ = ["TaskProgress"]


def _paper_frame() -> Any:
    from evidence import Frame
    return Frame(["operating", "requesting"])


def _hypothesis_bits(frame: Any, hypothesis: Any) -> int:
    """The bitmask of the set that gains mass (see ``hypothesis`` of :class:`TaskProgress`)."""
    names = list(frame)
    if hypothesis is None:
        if "requesting" in names:
            return 1 << names.index("requesting")
        return frame.full & ~1
    items = [hypothesis] if isinstance(hypothesis, str) else None
    if items is None:
        try:
            items = list(hypothesis)
        except TypeError:
            items = [hypothesis]
    bad = [h for h in items if not isinstance(h, str) or h not in names]
    if bad or not items:
        raise ValueError(f"The 'hypothesis' parameter of TaskProgress must be one of {names}, a "
                         f"non-empty set of them, or None (the non-background hypotheses). Got "
                         f"{hypothesis!r} instead" + (f" ({bad} not in the frame)." if bad else "."))
    bits = 0
    for h in items:
        bits |= 1 << names.index(h)
    if bits == frame.full:
        raise ValueError(f"The 'hypothesis' parameter of TaskProgress must leave a complement: "
                         f"got every hypothesis of the frame {names} ({hypothesis!r}).")
    return bits


class TaskProgress(EvidenceSource):
    """The task-progress context mass ``m(H) = a + slope·min(t/L, 1)``, the rest on the complement.

    Parameters
    ----------
    name : str, default "context"
    frame : Frame, optional
        Default: the paper's ``Frame(["operating", "requesting"])``.
    a : float, default 0.4
        Offset: the mass on ``hypothesis`` at the start of the action.
    slope : float, default 0.2
        The paper's ``step`` (renamed, because :meth:`step` is the streaming
        method): the mass gained over the whole action.
    hypothesis : str or sequence of str, optional
        The hypothesis, or the set ``H`` of hypotheses, that gains mass; the
        complement (every other hypothesis, ``{operating}`` on the paper's
        frame) gets the rest. None (default): ``"requesting"`` on a frame that
        has it (the paper), else every hypothesis but the first, the
        background (a frame of k classes: "an event is coming").
    expected_length : float, optional
        L to use instead of the true segment lengths (streams). None: the
        true lengths from :class:`~evidence.FusionState` (the paper; leaks L).

    Notes
    -----
    Time. At frame index ``i`` (0-based) the source has seen ``t = i + 1``
    frames, so ``t/L`` is the fraction of the action seen and equals τ at the
    τ-prefix index of ``docs/architecture.md``; at the last frame of a segment
    ``t/L = 1``. Beyond L (padding, or a stream longer than the expected
    length) the progress is held at 1. Input shapes: no input; batch shape
    ``(*lead, T)`` from ``state.batch_shape``, lengths of shape ``lead``.

    References
    ----------
    .. [1] T. Zhou, J. P. Wachs, "Early prediction for physical human robot
       collaboration in the operating room", Sec. V-B (context BBA b_c).

    Examples
    --------
    >>> import numpy as np
    >>> from evidence.sources import FusionState
    >>> tp = TaskProgress()
    >>> m = tp.evaluate(None, state=FusionState(lengths=np.array(4), batch_shape=(4,)))
    >>> np.round(m.values[:, 2], 3).tolist()   # m({requesting}) at t/L = 1/4 .. 4/4
    [0.45, 0.5, 0.55, 0.6]
    """

    streaming = True
    needs_state = True
    needs_input = False

    def __init__(self, name: str = "context", frame: Any = None, *, a: float = 0.4,
                 slope: float = 0.2, hypothesis: str | Any = None,
                 expected_length: float | None = None) -> None:
        frame = _paper_frame() if frame is None else frame
        from evidence import Frame
        if not isinstance(frame, Frame):
            raise TypeError(f"The 'frame' parameter of TaskProgress must be an evidence.Frame. Got {frame!r}.")
        if len(frame) < 2:
            raise ValueError(f"TaskProgress needs a frame of at least two hypotheses. Got {frame!r}.")
        self._bits = _hypothesis_bits(frame, hypothesis)
        for pname, v in (("a", a), ("slope", slope)):
            if isinstance(v, bool) or not isinstance(v, (int, float, np.floating)) or not np.isfinite(v):
                raise ValueError(f"The {pname!r} parameter of TaskProgress must be a finite number. Got {v!r}.")
        if not (0.0 <= a <= 1.0 and 0.0 <= a + slope <= 1.0):
            raise ValueError("TaskProgress masses must stay in [0, 1]: the 'a' parameter and a + slope must "
                             f"lie in [0, 1]. Got a={a!r}, slope={slope!r} (a + slope = {a + slope!r}).")
        if expected_length is not None and (isinstance(expected_length, bool)
                                            or not isinstance(expected_length, (int, float, np.number))
                                            or not expected_length > 0):
            raise ValueError("The 'expected_length' parameter of TaskProgress must be a positive number of "
                             f"frames or None. Got {expected_length!r} instead.")
        if not isinstance(name, str) or not name:
            raise TypeError(f"The 'name' parameter of TaskProgress must be a non-empty str. Got {name!r}.")
        self.name = name
        self.frame = frame
        self.a = a
        self.slope = slope
        self.hypothesis = (hypothesis if hypothesis is None or isinstance(hypothesis, str)
                           else tuple(hypothesis))
        self.expected_length = expected_length

    # -- the formula ----------------------------------------------------------
    def _lengths(self, state: FusionState | None, lead: tuple[int, ...]) -> np.ndarray:
        if self.expected_length is not None:
            return np.full(lead, float(self.expected_length))
        lengths = None if state is None else state.lengths
        if lengths is None:
            raise ValueError(f"TaskProgress {self.name!r} needs the segment lengths L: pass lengths to the "
                             "fusion (FusionState.lengths), or set expected_length for streams. Got neither.")
        arr = np.asarray(lengths, dtype=float)
        if np.any(~np.isfinite(arr)) or np.any(arr < 0):
            raise ValueError(f"TaskProgress {self.name!r}: segment lengths must be >= 0. Got {lengths!r}.")
        # an empty segment has only padding frames (the fusion drops them); avoid 0/0 there
        arr = np.maximum(arr, 1.0)
        try:
            return np.broadcast_to(arr, lead)
        except ValueError:
            raise ValueError(f"TaskProgress {self.name!r}: lengths must have the lead shape {lead}. "
                             f"Got shape {arr.shape}.") from None

    def _values(self, seen: np.ndarray, L: np.ndarray) -> np.ndarray:
        p = np.asarray(np.divide(seen, L), dtype=float)  # 0-d (a stream's frame) stays an array
        np.minimum(p, 1.0, out=p)
        p *= self.slope
        p += self.a
        np.clip(p, 0.0, 1.0, out=p)
        h = self._bits
        comp = self.frame.full & ~h
        out = np.zeros(p.shape + (self.frame.size,))
        out[..., h] = p
        np.subtract(1.0, p, out=out[..., comp])
        return out

    def evaluate(self, x: np.ndarray | None = None, *, mask: np.ndarray | None = None,
                 state: FusionState | None = None) -> Any:
        """Context masses for frames ``offset .. offset+T-1``: batch ``state.batch_shape``."""
        from evidence import Mass
        if state is None or state.batch_shape is None:
            if x is None:
                raise ValueError(f"TaskProgress {self.name!r} needs state.batch_shape = (*lead, T) "
                                 "(or an x of shape (*lead, T, C)) to know how many frames to produce.")
            shape = tuple(np.asarray(x).shape[:-1])
        else:
            shape = tuple(state.batch_shape)
        if len(shape) < 1:
            raise ValueError(f"TaskProgress {self.name!r}: the batch shape must end in a time axis. Got {shape}.")
        lead, T = shape[:-1], shape[-1]
        offset = 0 if state is None else int(state.offset)
        L = self._lengths(state, lead)
        seen = np.arange(offset + 1, offset + T + 1, dtype=float)
        vals = self._values(seen, L[..., None])
        m = as_mask(mask, shape, f"TaskProgress {self.name!r}")
        return Mass(self.frame, vacate(vals, m), validate=False)  # vals is our own

    def reset(self, lead: tuple[int, ...] = ()) -> None:
        """Nothing is kept between frames (the time comes in ``state.t``)."""
        self._lead = tuple(lead)

    def step(self, x_t: np.ndarray | None = None, *, dropped: np.ndarray | bool = False,
             state: FusionState | None = None) -> Any:
        """The context mass of frame ``state.t``: batch ``lead``."""
        from evidence import Mass
        if state is None or state.t is None:
            raise ValueError(f"TaskProgress {self.name!r}.step needs state.t, the frame index. Got {state!r}.")
        if state.batch_shape is not None:
            lead = tuple(state.batch_shape)
        elif state.lengths is not None and self.expected_length is None:
            lead = np.shape(state.lengths)
        else:
            lead = getattr(self, "_lead", ())
        t = np.broadcast_to(np.asarray(state.t, dtype=float), lead)
        vals = self._values(t + 1.0, self._lengths(state, lead))
        m = as_mask(dropped, lead, f"TaskProgress {self.name!r}.step")
        return Mass(self.frame, vacate(vals, m), validate=False)  # vals is our own

    @classmethod
    def conformance_example(cls) -> tuple[EvidenceSource, dict[str, Any]]:
        """The paper's source on a 6-frame segment of true length 5 (one padded frame)."""
        return cls(), {"example_input": None, "state": FusionState(lengths=np.array(5), batch_shape=(6,))}
