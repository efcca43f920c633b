"""Evidence from the surgical workflow: which instruments the next request can be for.

The paper's nurses "predict the most-likely next surgical operation and
prepare instruments correspondingly". The procedure is a graph of steps
(:class:`context.workflow.Procedure`); given the instruments already
delivered in this trial, only a few instruments can come next. That is a
*set*, not a probability: the workflow says "the next request, if one comes,
is for one of these" and nothing about which of them, nor whether a request
comes at all. So the source's mass is the simple support function

``m(A ∪ {background}) = r``,  ``m(Θ) = 1 − r``,

where ``A`` is the set of instruments the next step can need
(:meth:`Procedure.next_after`) and ``background`` the frame's first
hypothesis (no request). ``r`` is how often the workflow was followed in
the training data: the share of training requests whose instrument lay in
their ``A`` (Laplace's rule, ``(k + 1) / (n + 2)``). A history the procedure
cannot produce gives the vacuous mass.

Input. ``x`` has shape ``(*lead, T, H)``: at every frame, the trial's
delivered instruments so far as indices into the frame (``1 .. k-1``), in
order, padded with ``-1`` (the history is known to the robot: it handed the
instruments over). It does not change within a segment, but a stream may
move on to the next request, so it is read per frame.

Examples
--------
>>> import numpy as np
>>> from evidence import Frame
>>> frame = Frame(["operating", "scalpel", "hemostat", "forceps", "retractor",
...                "scissors", "needle"])
>>> src = WorkflowContext(frame=frame)
>>> hist = np.array([[1, -1]])                  # the scalpel was delivered
>>> src.fit(hist[:, None, :], np.array([5]))    # ... then scissors came: the workflow held
WorkflowContext(name='workflow', procedure=None)
>>> m = src.evaluate(hist[:, None, :])
>>> {tuple(sorted(k)): round(v, 3) for k, v in m[0, 0].to_dict().items()}
... # doctest: +NORMALIZE_WHITESPACE
{('hemostat', 'operating', 'scissors'): 0.667,
 ('forceps', 'hemostat', 'needle', 'operating', 'retractor', 'scalpel', 'scissors'): 0.333}
"""

from __future__ import annotations

from typing import Any

import numpy as np

from context.workflow import Procedure, abdominal_incision_closure
from evidence.sources import EvidenceSource, FusionState, as_mask, vacate

__all__ = ["WorkflowContext", "history_codes"]


def history_codes(frame: Any, delivered: list[list[str]], width: int | None = None,
                  background: bool = True) -> np.ndarray:
    """Delivered-instrument histories as the source's input rows ``(N, H)``.

    ``delivered[i]`` is the list of instrument names delivered before item
    ``i``; every name must be a hypothesis of ``frame`` other than the first
    (any hypothesis with ``background=False``).
    """
    names = list(frame)
    lo = 1 if background else 0
    h = max([len(d) for d in delivered] + [0]) if width is None else int(width)
    out = np.full((len(delivered), max(h, 1)), -1, dtype=np.int64)
    for i, d in enumerate(delivered):
        if len(d) > out.shape[1]:
            raise ValueError(f"history_codes: item {i} has {len(d)} deliveries; width is "
                             f"{out.shape[1]}.")
        for j, name in enumerate(d):
            if name not in names[lo:]:
                raise ValueError(f"history_codes: item {i} names {name!r}, which is not an "
                                 f"instrument of the frame {names[lo:]}.")
            out[i, j] = names.index(name)
    return out


class WorkflowContext(EvidenceSource):
    """The set of instruments the workflow allows next, discounted by how often it holds.

    Parameters
    ----------
    name : str, default "workflow"
    frame : Frame
        The classes: ``frame[0]`` the background (no request), the others
        instruments, matched to the procedure's instruments by name.
    procedure : Procedure, optional
        Default: :func:`context.workflow.abdominal_incision_closure`.
    background : bool, default True
        Whether ``frame[0]`` is the background. False: every hypothesis is an
        instrument (the task "which instrument, given that a request comes"),
        the focal set is ``A`` alone and history codes index ``0 .. k-1``.
    """

    streaming = True
    learned = True

    def __init__(self, name: str = "workflow", frame: Any = None,
                 procedure: Procedure | None = None, background: bool = True) -> None:
        from evidence import Frame

        if not isinstance(name, str) or not name:
            raise TypeError(f"The 'name' parameter of WorkflowContext must be a non-empty str. "
                            f"Got {name!r}.")
        if not isinstance(frame, Frame) or len(frame) < 2:
            raise TypeError(f"The 'frame' parameter of WorkflowContext must be an evidence.Frame "
                            f"of the background and at least one instrument. Got {frame!r}.")
        if procedure is not None and not isinstance(procedure, Procedure):
            raise TypeError(f"The 'procedure' parameter of WorkflowContext must be a "
                            f"context.workflow.Procedure or None. Got {procedure!r}.")
        if not isinstance(background, bool):
            raise TypeError(f"The 'background' parameter of WorkflowContext must be a bool. Got "
                            f"{background!r}.")
        self.name = name
        self.frame = frame
        self.procedure = procedure
        self.background = background
        self._first = 1 if background else 0
        self._proc = procedure if procedure is not None else abdominal_incision_closure()
        self._cache: dict[tuple[int, ...], int | None] = {}

    def _names(self) -> list[str]:
        return list(self.frame)

    # -- the workflow -----------------------------------------------------------------------
    def focal(self, history: Any) -> int | None:
        """The focal set's bitmask (background included) after one history row, or
        None where the procedure cannot produce the history."""
        key = tuple(int(v) for v in np.asarray(history).ravel() if v >= 0)
        if key not in self._cache:
            names = self._names()
            lo = self._first
            bad = [v for v in key if not lo <= v < len(names)]
            if bad:
                raise ValueError(f"WorkflowContext {self.name!r}: history codes must index the "
                                 f"frame's instruments {lo}..{len(names) - 1} (or be -1 "
                                 f"padding); got {bad}.")
            nxt = self._proc.next_after([names[v] for v in key])
            if nxt is None:
                self._cache[key] = None
            else:
                bits = 1 if self.background else 0
                for inst in nxt:
                    if inst in names[lo:]:
                        bits |= 1 << names.index(inst)
                self._cache[key] = bits
        return self._cache[key]

    def _x(self, x: Any, where: str) -> np.ndarray:
        if x is None:
            raise ValueError(f"WorkflowContext {self.name!r}.{where}: needs the delivered-"
                             f"instrument histories as input (…, H); got None.")
        try:
            arr = np.asarray(x, dtype=np.float64)
        except (TypeError, ValueError):
            raise ValueError(f"WorkflowContext {self.name!r}.{where}: the input must be a numeric "
                             f"array of history codes; got {type(x).__name__}.") from None
        if arr.ndim < 1 or arr.shape[-1] < 1 or not np.isfinite(arr).all() \
                or (arr != np.round(arr)).any():
            raise ValueError(f"WorkflowContext {self.name!r}.{where}: the input must be integer "
                             f"history codes of shape (…, H) with H >= 1; got shape "
                             f"{arr.shape}.")
        return arr.astype(np.int64)

    # -- learning ---------------------------------------------------------------------------
    def fit(self, x: Any, y: Any, **kwargs: Any) -> WorkflowContext:
        """``r`` from training histories ``x`` ``(*lead, T, H)`` (the first frame of each
        item is read) and labels ``y`` ``(*lead)``: the share of requests (``y > 0``)
        whose class lay in the workflow's set, by Laplace's rule."""
        arr = self._x(x, "fit")
        if arr.ndim < 2:
            raise ValueError(f"WorkflowContext {self.name!r}.fit: x must be (*lead, T, H); got "
                             f"shape {arr.shape}.")
        first = arr[..., 0, :].reshape(-1, arr.shape[-1])
        yy = np.asarray(y).reshape(-1)
        if yy.shape[0] != first.shape[0]:
            raise ValueError(f"WorkflowContext {self.name!r}.fit: {first.shape[0]} histories but "
                             f"{yy.shape[0]} labels.")
        if not np.issubdtype(yy.dtype, np.integer) or (yy < 0).any() \
                or (yy >= len(self.frame)).any():
            raise ValueError(f"WorkflowContext {self.name!r}.fit: labels must be class indices "
                             f"0..{len(self.frame) - 1}; got {np.unique(yy)[:8].tolist()}.")
        hits = n = 0
        for h, lab in zip(first, yy):
            if lab == 0 and self.background:
                continue
            f = self.focal(h)
            if f is None:
                continue
            n += 1
            hits += int(bool(f >> int(lab) & 1))
        self.reliability_ = (hits + 1.0) / (n + 2.0)
        self.n_requests_ = n
        return self

    # -- evidence ---------------------------------------------------------------------------
    def _values(self, arr: np.ndarray) -> np.ndarray:
        if not hasattr(self, "reliability_"):
            from evidence import NotFittedError

            raise NotFittedError(f"WorkflowContext {self.name!r}: fit it first (the reliability "
                                 f"r comes from training data).")
        lead = arr.shape[:-1]
        flat = arr.reshape(-1, arr.shape[-1])
        out = np.zeros((flat.shape[0], self.frame.size))
        r = float(self.reliability_)
        uniq, inv = np.unique(flat, axis=0, return_inverse=True)
        for u, row in enumerate(uniq):
            f = self.focal(row)
            sel = inv.reshape(-1) == u
            if f is None or f == 0 or f == self.frame.full:
                out[sel, self.frame.full] = 1.0
            else:
                out[sel, f] = r
                out[sel, self.frame.full] = 1.0 - r
        return out.reshape(lead + (self.frame.size,))

    def evaluate(self, x: Any, *, mask: np.ndarray | None = None,
                 state: FusionState | None = None) -> Any:
        """Masses for every frame: ``x`` ``(*lead, T, H)`` -> batch ``(*lead, T)``."""
        from evidence import Mass

        arr = self._x(x, "evaluate")
        vals = self._values(arr)
        m = as_mask(mask, arr.shape[:-1], f"WorkflowContext {self.name!r}")
        return Mass(self.frame, vacate(vals, m), validate=False)

    def reset(self, lead: tuple[int, ...] = ()) -> None:
        """Nothing is kept between frames (the history comes with each frame)."""

    def step(self, x_t: Any, *, dropped: np.ndarray | bool = False,
             state: FusionState | None = None) -> Any:
        """The mass of one frame: ``x_t`` ``(*lead, H)`` -> batch ``lead``."""
        from evidence import Mass

        arr = self._x(x_t, "step")
        vals = self._values(arr)
        m = as_mask(dropped, arr.shape[:-1], f"WorkflowContext {self.name!r}.step")
        return Mass(self.frame, vacate(vals, m), validate=False)

    def __repr__(self) -> str:
        extra = "" if self.background else ", background=False"
        return f"WorkflowContext(name={self.name!r}, procedure={self.procedure!r}{extra})"

    @classmethod
    def conformance_example(cls) -> tuple[EvidenceSource, dict[str, Any]]:
        """Seven classes; two trials' histories over 4 frames, fitted on them."""
        from evidence import Frame

        frame = Frame(["operating", "scalpel", "hemostat", "forceps", "retractor", "scissors",
                       "needle"])
        src = cls(frame=frame)
        hist = np.array([[-1, -1, -1], [1, -1, -1], [1, 5, -1], [1, 3, -1]])
        x = np.repeat(hist[:, None, :], 4, axis=1)
        y = np.array([1, 5, 2, 0])
        src.fit(x, y)
        return src, {"example_input": x, "fit_data": (x, y)}
