"""Evidence sources: the one small interface every producer of belief implements.

A source has a ``name``, a ``frame`` and one required ability,
:meth:`EvidenceSource.evaluate`: turn its input for a batch of time steps into
a :class:`~evidence.Mass` of that batch shape on its frame. Everything else is
optional and *declared* by class attributes of :class:`EvidenceSource`, with
the defaults shown; the conformance kit (:func:`evidence.testing.check_source`)
and :class:`evidence.Fusion` read no other attributes (:data:`ATTRIBUTES`):

=============================== ================================================================
``streaming = False``           implements :meth:`reset` and :meth:`step` (one frame at a time)
``learned = False``             implements :meth:`fit`
``stochastic = False``          takes a ``seed`` parameter; equal seeds give equal output
``needs_state = False``         reads a :class:`FusionState` (time index, segment length)
``recursive = False``           reads the previous fused mass (``FusionState.previous``)
``needs_input = True``          consumes an input array (False for context-only sources)
``event_ndim = 1``              feature axes per frame: the input is ``(*lead, T, *feature)``
                                with ``len(feature) == event_ndim`` (1: the usual ``C``)
``passthrough = False``         recursive sources: the output *is* the previous fused mass,
                                undiscounted, so the fusion may run the recursion as a
                                running product of commonalities instead of calling :meth:`step`
``previous_reliability = None`` recursive sources: a float ``r`` when the output is the
                                previous fused mass discounted by the constant ``r`` (the
                                fusion then runs a matrix scan); None for anything else
=============================== ================================================================

The first six are the *abilities* (:data:`ABILITIES`): bools, checked at
registration against the methods that back them. The last three describe
the data and may be instance attributes or properties (``event_ndim`` is a
constructor parameter of :class:`FunctionSource`; ``passthrough`` and
``previous_reliability`` of :class:`context.recursion.TemporalRecursion`
follow its ``reliability``). A source that declares ``passthrough`` or
``previous_reliability`` promises exactly that output: a batch run may then
compute it without calling the source.

Shapes. A sequence source receives ``x`` of shape ``(*lead, T, C)`` and
returns a mass with ``batch_shape == (*lead, T)``; ``step`` receives
``(*lead, C)`` and returns ``(*lead,)``. ``mask`` (bool, ``(*lead, T)``, True =
dropped) makes those frames vacuous. A source that needs no input
(``needs_input = False``) reads its batch shape from
``FusionState.batch_shape``.

Constructor parameters are stored verbatim as attributes of the same name
(as in scikit-learn), so :meth:`get_params` and :meth:`clone` work for every
source without extra code.

Two test doubles ship here, for tests, documentation and users (in the spirit
of httpx's ``MockTransport``): :class:`FunctionSource` wraps a plain function
of the input, :class:`ConstantSource` always says the same thing.

Helpers for writing a source, public so that plugins need no private module:
:func:`as_mask` checks a ``mask`` / ``dropped`` argument and broadcasts it to
the batch shape, :func:`mask_values` makes the masked positions of some mass
values vacuous (a copy), and :func:`vacate` does the same in place on an
array the source built itself. With :class:`evidence.Frame` and
:class:`evidence.Mass` (``from evidence import Frame, Mass``) and, for a
compiled loop, :func:`evidence.kernels.compile_kernel`, they are all that the
sources of this project import from :mod:`evidence`.

This module defines the interface only; finding sources by name is
:mod:`evidence._registry`, running them together is :mod:`evidence.fusion`.
"""

from __future__ import annotations

import copy
import inspect
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, ClassVar

import numpy as np

from evidence.exceptions import InvalidMassError

if TYPE_CHECKING:  # pragma: no cover
    from evidence._frame import Frame
    from evidence._mass import Mass

__all__ = ["EvidenceSource", "FusionState", "FunctionSource", "ConstantSource",
           "ABILITIES", "ATTRIBUTES", "interface_problems", "as_mask", "mask_values", "vacate"]

#: The declared abilities, in the order of the module table.
ABILITIES = ("streaming", "learned", "stochastic", "needs_state", "recursive", "needs_input")

#: Every attribute :class:`evidence.Fusion` reads from a source: ``name`` and
#: ``frame`` (set by each source), then those of the module table, whose
#: defaults :class:`EvidenceSource` declares.
ATTRIBUTES = ("name", "frame", *ABILITIES, "event_ndim", "passthrough", "previous_reliability")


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
        For recursive sources: in ``step``, the previous fused mass, batch
        ``lead`` (None at the first frame); in a batch call, a mass of batch
        ``(*lead, T)`` whose entry ``t`` is the fused mass of frame ``t - 1``
        (the vacuous mass at ``t = 0``).
    offset : int
        Index of the first frame of a batch call within its stream.
    batch_shape : tuple of int or None
        The batch shape the source must return: ``(*lead, T)`` in batch
        calls, ``lead`` in ``step``. Sources without input
        (``needs_input = False``) read their shape from here.
    """

    t: Any = None
    lengths: Any = None
    previous: Any = None
    offset: int = 0
    batch_shape: tuple[int, ...] | None = None


class EvidenceSource:
    """Base class of every evidence source.

    Subclasses set ``name`` and ``frame`` (usually constructor parameters) and
    implement :meth:`evaluate`; optional abilities are declared by the class
    attributes below and implemented by the matching methods. These attributes
    (:data:`ATTRIBUTES`) are the whole of what :class:`evidence.Fusion` reads
    from a source; the module docstring has them in one table.

    Every mass a source returns has ``values.shape == batch_shape + (2**n,)``
    with ``n = len(frame)``: ``batch_shape == (*lead, T)`` from
    :meth:`evaluate` and ``lead`` from :meth:`step`.
    """

    #: Implements :meth:`reset` and :meth:`step`, one frame at a time.
    streaming: ClassVar[bool] = False
    #: Implements :meth:`fit`; an unfitted source raises ``NotFittedError``.
    learned: ClassVar[bool] = False
    #: Takes a ``seed`` constructor parameter; equal seeds give equal output.
    stochastic: ClassVar[bool] = False
    #: Reads the :class:`FusionState` (time index, segment lengths, offset).
    needs_state: ClassVar[bool] = False
    #: Reads the previous fused mass (``FusionState.previous``); must be streaming.
    recursive: ClassVar[bool] = False
    #: Consumes an input array; False for context-only sources, which take
    #: their batch shape from ``FusionState.batch_shape``.
    needs_input: ClassVar[bool] = True

    #: Feature axes per frame: ``x`` is ``(*lead, T, *feature)`` with
    #: ``len(feature) == event_ndim`` (1: the usual ``(*lead, T, C)``). The
    #: fusion slices frame ``t`` of a stream as ``x[..., t, :]`` with this many
    #: trailing axes.
    event_ndim: int = 1
    #: Recursive sources only: True when the output is the previous fused mass
    #: itself, undiscounted (vacuous where dropped or at the first frame). The
    #: fusion may then compute the recursion in closed form without calling
    #: :meth:`step`.
    passthrough: bool = False
    #: Recursive sources only: a float ``r`` in [0, 1] when the output is the
    #: previous fused mass discounted by the constant ``r`` (``passthrough`` is
    #: ``r = 1``); the fusion may then run the recursion as a matrix scan. None:
    #: any other output.
    previous_reliability: float | None = None

    #: The source's name, the key of its input in :meth:`evidence.Fusion.run`.
    name: str
    #: The frame of every mass it returns.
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


# ---------------------------------------------------------------------------
# interface validation (used by the registry and the conformance kit)
# ---------------------------------------------------------------------------
def _overrides(cls: type, method: str) -> bool:
    """Whether ``cls`` defines ``method`` itself or below EvidenceSource."""
    impl = getattr(cls, method, None)
    if impl is None or not callable(impl):
        return False
    base = getattr(EvidenceSource, method, None)
    return getattr(impl, "__func__", impl) is not getattr(base, "__func__", base)


def interface_problems(cls: Any) -> list[str]:
    """What keeps ``cls`` from meeting the evidence-source interface (empty if nothing).

    Checked without instantiating: ``cls`` is a class; :meth:`evaluate` is
    implemented; every declared ability is a bool and is backed by its
    methods (``streaming`` -> ``step`` and ``reset``, ``learned`` -> ``fit``,
    ``stochastic`` -> a ``seed`` constructor parameter); the constructor takes
    named parameters only, so that :meth:`EvidenceSource.clone` can rebuild it.

    Parameters
    ----------
    cls : object
        The candidate, usually what an entry point loaded.

    Returns
    -------
    list of str
        One readable sentence per problem.

    Examples
    --------
    >>> class Half(EvidenceSource):
    ...     streaming = True
    ...     def evaluate(self, x, *, mask=None, state=None): ...
    >>> interface_problems(Half)
    ['declares streaming = True but does not implement step()', 'declares streaming = True but does not implement reset()']
    """
    if not isinstance(cls, type):
        return [f"must be a class, got {type(cls).__name__} {cls!r}"]
    problems: list[str] = []
    if not _overrides(cls, "evaluate"):
        problems.append("does not implement evaluate(x, *, mask=None, state=None)")
    else:
        params = inspect.signature(cls.evaluate).parameters
        for kw in ("mask", "state"):
            if kw not in params and not any(p.kind is p.VAR_KEYWORD for p in params.values()):
                problems.append(f"evaluate() does not accept the keyword argument {kw!r}")
    for ability in ABILITIES:
        value = getattr(cls, ability, None)
        if not isinstance(value, bool):
            problems.append(f"the ability {ability!r} must be declared as a bool, got {value!r}")
    if getattr(cls, "streaming", False) is True:
        for method in ("step", "reset"):
            if not _overrides(cls, method):
                problems.append(f"declares streaming = True but does not implement {method}()")
    if getattr(cls, "learned", False) is True and not _overrides(cls, "fit"):
        problems.append("declares learned = True but does not implement fit()")
    sig = None
    if cls.__init__ is not object.__init__:
        try:
            sig = inspect.signature(cls.__init__)
        except (TypeError, ValueError):  # pragma: no cover - builtins without a signature
            sig = None
    if sig is not None:
        if any(p.kind is p.VAR_POSITIONAL for p in sig.parameters.values()):
            problems.append("__init__ takes *args; parameters must be named so that clone() can rebuild it")
    if getattr(cls, "stochastic", False) is True and (sig is None or "seed" not in sig.parameters):
        problems.append("declares stochastic = True but __init__ has no 'seed' parameter")
    return problems


# ---------------------------------------------------------------------------
# helpers shared by the sources in this package and by plugin authors
# (as_mask, mask_values, vacate are public; the underscored ones serve this module)
# ---------------------------------------------------------------------------
def _frame_cls() -> type:
    from evidence._frame import Frame
    return Frame


def _check_frame(owner: str, frame: Any) -> None:
    Frame = _frame_cls()
    if not isinstance(frame, Frame):
        raise TypeError(f"The 'frame' parameter of {owner} must be an evidence.Frame. "
                        f"Got {type(frame).__name__} {frame!r} instead.")


def _check_name(owner: str, name: Any) -> None:
    if not isinstance(name, str) or not name:
        raise TypeError(f"The 'name' parameter of {owner} must be a non-empty str. Got {name!r} instead.")


def as_mask(mask: Any, batch_shape: tuple[int, ...], owner: str, *,
            param: str = "mask") -> np.ndarray | None:
    """``mask`` as a bool array of ``batch_shape`` (None stays None).

    Parameters
    ----------
    mask : array-like of bool or None
        True = dropped. Broadcast to ``batch_shape``.
    batch_shape : tuple of int
    owner : str
        Who asks, for the error message.
    param : str
        The argument's name, for the error message (``"dropped"`` in ``step``).

    Returns
    -------
    ndarray of bool, ``batch_shape``, or None
        A read-only broadcast view; None when ``mask`` is None.

    Raises
    ------
    ValueError
        If the mask is not boolean or does not broadcast.

    Examples
    --------
    A source calls it first in ``evaluate`` (``mask``) and ``step`` (``dropped``):

    >>> as_mask(True, (2,), "MySource.step").tolist()
    [True, True]
    >>> as_mask([1, 0], (2,), "MySource")
    Traceback (most recent call last):
    ...
    ValueError: The 'mask' argument of MySource must be a bool array (True = dropped). Got dtype int64 instead.
    """
    if mask is None:
        return None
    arr = np.asarray(mask)
    if arr.dtype != bool:
        raise ValueError(f"The {param!r} argument of {owner} must be a bool array (True = "
                         f"dropped). Got dtype {arr.dtype} instead.")
    try:
        return np.broadcast_to(arr, batch_shape)
    except ValueError:
        raise ValueError(f"The {param!r} argument of {owner} must broadcast to the batch shape "
                         f"{batch_shape}. Got shape {arr.shape} instead.") from None


def mask_values(values: np.ndarray, mask: np.ndarray | None) -> np.ndarray:
    """Mass values with the masked batch positions replaced by the vacuous mass.

    ``values`` has shape ``batch_shape + (2**n,)``; ``mask`` is bool of
    ``batch_shape`` (or None). Returns a new array when something is masked,
    ``values`` itself otherwise, so it is safe on arrays the source was given.
    NaN at a masked position (a missing input) becomes the vacuous mass too.

    Examples
    --------
    >>> v = np.array([[0.0, 0.3, 0.7, 0.0], [0.0, np.nan, np.nan, 0.0]])
    >>> mask_values(v, np.array([False, True])).tolist()
    [[0.0, 0.3, 0.7, 0.0], [0.0, 0.0, 0.0, 1.0]]
    >>> mask_values(v, None) is v
    True
    """
    if mask is None or mask is False:
        return values
    if not (mask.any() if isinstance(mask, np.ndarray) else np.any(mask)):
        return values
    return vacate(np.array(values, dtype=float, copy=True), mask)  # NaN-safe, unlike a multiply by 0


def vacate(values: np.ndarray, mask: np.ndarray | None) -> np.ndarray:
    """:func:`mask_values` in place, for a source's own freshly built array; returns ``values``.

    ``mask`` broadcasts to ``values.shape[:-1]``. A source that builds its
    values itself saves the copy :func:`mask_values` makes (it must not
    modify arrays it was given).

    Examples
    --------
    >>> v = np.tile([0.0, 0.5, 0.5, 0.0], (3, 1))
    >>> vacate(v, np.array([True, False, False])) is v, v[0].tolist()
    (True, [0.0, 0.0, 0.0, 1.0])
    """
    if mask is None or mask is False:
        return values
    mask = np.asarray(mask)
    if not mask.any():
        return values
    vacuous = np.zeros(values.shape[-1])
    vacuous[-1] = 1.0
    if mask.shape == values.shape[:-1]:
        values.reshape(-1, values.shape[-1])[np.flatnonzero(mask)] = vacuous
    else:
        values[np.broadcast_to(mask, values.shape[:-1])] = vacuous
    return values


def _mass(frame: Frame, values: np.ndarray) -> Mass:
    from evidence._mass import Mass
    return Mass(frame, values)


def _batch_shape_of(owner: str, x: Any, state: FusionState | None, *, what: str = "x") -> tuple[int, ...]:
    if x is not None:
        arr = np.asarray(x)
        if arr.ndim < 1:
            raise ValueError(f"The {what!r} argument of {owner} must have a time axis and a "
                             f"feature axis, (*lead, T, C). Got a scalar.")
        return tuple(arr.shape[:-1])
    if state is not None and state.batch_shape is not None:
        return tuple(int(s) for s in state.batch_shape)
    raise ValueError(f"{owner} needs either an input x of shape (*lead, T, C) or a FusionState "
                     f"with batch_shape to know its batch shape. Got x=None and state={state!r}.")


# ---------------------------------------------------------------------------
# test doubles
# ---------------------------------------------------------------------------
class FunctionSource(EvidenceSource):
    """A source that wraps a plain function of the input (a test double, and a quick adapter).

    Parameters
    ----------
    name : str
        The source's name (the key of its input in :meth:`evidence.Fusion.run`).
    frame : Frame
        The frame its masses live on, ``n = len(frame)``.
    fn : callable
        ``fn(x) -> values``: input ``(T, *feature)`` to mass values
        ``(T, 2**n)`` (an array, or a :class:`~evidence.Mass` of batch ``(T,)``).
        Bit ``i`` of the last axis is ``frame[i]``. Use a module-level function
        if the source must pickle.
    event_ndim : int, default 1
        Number of trailing feature axes per frame (1 for the usual ``C``), so
        that ``x`` is ``(*lead, T, *feature)`` with ``len(feature) == event_ndim``.
    vectorized : bool, default False
        If True, ``fn`` accepts the whole ``(*lead, T, *feature)`` array and
        returns ``(*lead, T, 2**n)`` in one call. If False, ``fn`` is called once
        per lead position on ``(T, *feature)``.
    pointwise : bool, default True
        If True, ``fn`` treats every frame on its own, so :meth:`step` calls it
        on one frame. If False, ``fn`` may use the past (it must be causal:
        output ``t`` depends on frames ``0..t`` only) and :meth:`step` keeps the
        history and calls it on everything seen so far (O(t) per step).

    Notes
    -----
    Masked frames (``mask`` True) give the vacuous mass whatever ``fn``
    returns there, so ``fn`` may return NaN for missing input at those frames.

    Examples
    --------
    >>> import numpy as np
    >>> from evidence._frame import Frame
    >>> f = Frame(["operating", "requesting"])
    >>> def softmax_to_mass(p):   # p: (T, 2) class probabilities -> Bayesian masses
    ...     out = np.zeros(p.shape[:-1] + (4,))
    ...     out[..., 1], out[..., 2] = p[..., 0], p[..., 1]
    ...     return out
    >>> src = FunctionSource("myo", f, softmax_to_mass)
    >>> m = src.evaluate(np.array([[0.3, 0.7], [0.9, 0.1]]))
    >>> m.batch_shape
    (2,)
    >>> m.values[0].tolist()
    [0.0, 0.3, 0.7, 0.0]
    """

    streaming = True

    def __init__(self, name: str, frame: Frame, fn: Callable[[np.ndarray], Any], *,
                 event_ndim: int = 1, vectorized: bool = False, pointwise: bool = True) -> None:
        _check_name("FunctionSource", name)
        _check_frame("FunctionSource", frame)
        if not callable(fn):
            raise TypeError(f"The 'fn' parameter of FunctionSource must be callable. Got {fn!r} instead.")
        if not isinstance(event_ndim, int) or isinstance(event_ndim, bool) or event_ndim < 0:
            raise ValueError("The 'event_ndim' parameter of FunctionSource must be an int >= 0. "
                             f"Got {event_ndim!r} instead.")
        self.name = name
        self.frame = frame
        self.fn = fn
        self.event_ndim = event_ndim
        self.vectorized = bool(vectorized)
        self.pointwise = bool(pointwise)
        self._history: list[np.ndarray] | None = None
        self._lead: tuple[int, ...] | None = None

    def _values(self, res: Any, expected: tuple[int, ...], where: str) -> np.ndarray:
        from evidence._mass import Mass
        if isinstance(res, Mass):
            if res.frame != self.frame:
                from evidence.exceptions import FrameMismatchError
                raise FrameMismatchError(f"FunctionSource {self.name!r}: fn returned a mass on "
                                         f"{res.frame!r}, expected {self.frame!r}.")
            res = res.values
        vals = np.asarray(res, dtype=float)
        want = expected + (self.frame.size,)
        if vals.shape != want:
            raise InvalidMassError(f"FunctionSource {self.name!r}: fn must return mass values of "
                                   f"shape {want} {where}. Got shape {vals.shape} instead.")
        return vals

    def _split(self, arr: np.ndarray) -> tuple[tuple[int, ...], int]:
        k = self.event_ndim + 1
        if arr.ndim < k:
            raise ValueError(f"The 'x' argument of FunctionSource {self.name!r} must have shape "
                             f"(*lead, T{', *feature' if self.event_ndim else ''}) with "
                             f"{self.event_ndim} feature axes. Got shape {arr.shape} instead.")
        return tuple(arr.shape[:arr.ndim - k]), arr.shape[arr.ndim - k]

    def _apply(self, arr: np.ndarray) -> np.ndarray:
        lead, T = self._split(arr)
        if self.vectorized or not lead:
            where = "for an input of shape (*lead, T, ...)" if self.vectorized else "(T, 2**n)"
            return self._values(self.fn(arr), lead + (T,), where)
        flat = arr.reshape((-1,) + arr.shape[len(lead):])
        out = np.stack([self._values(self.fn(flat[i]), (T,), "(T, 2**n)") for i in range(flat.shape[0])])
        return out.reshape(lead + (T, self.frame.size))

    def evaluate(self, x: np.ndarray | None, *, mask: np.ndarray | None = None,
                 state: FusionState | None = None) -> Mass:
        """Masses for ``x`` ``(*lead, T, *feature)`` -> batch ``(*lead, T)``."""
        if x is None:
            raise ValueError(f"FunctionSource {self.name!r} needs an input array x; got None.")
        arr = np.asarray(x)
        vals = self._apply(arr)
        m = as_mask(mask, vals.shape[:-1], f"FunctionSource {self.name!r}")
        return _mass(self.frame, mask_values(vals, m))

    def reset(self, lead: tuple[int, ...] = ()) -> None:
        """Forget the history kept for non-pointwise functions."""
        self._history = []
        self._lead = tuple(lead)

    def step(self, x_t: np.ndarray | None, *, dropped: np.ndarray | bool = False,
             state: FusionState | None = None) -> Mass:
        """The mass of one frame: ``x_t`` ``(*lead, *feature)`` -> batch ``lead``."""
        if x_t is None:
            raise ValueError(f"FunctionSource {self.name!r} needs an input x_t; got None.")
        arr = np.asarray(x_t)
        frame_ax = arr.ndim - self.event_ndim
        if frame_ax < 0:
            raise ValueError(f"The 'x_t' argument of FunctionSource {self.name!r} needs "
                             f"{self.event_ndim} feature axes. Got shape {arr.shape}.")
        if self.pointwise:
            window = np.expand_dims(arr, frame_ax)
        else:
            if self._history is None:
                self.reset(tuple(arr.shape[:frame_ax]))
            history = self._history if self._history is not None else []
            history.append(np.array(arr, copy=True))
            window = np.stack(history, axis=frame_ax)
        vals = self._apply(window)[..., -1, :]
        m = as_mask(dropped, vals.shape[:-1], f"FunctionSource {self.name!r}.step")
        return _mass(self.frame, mask_values(vals, m))

    @classmethod
    def conformance_example(cls) -> tuple[EvidenceSource, dict[str, Any]]:
        """A softmax-to-Bayesian-mass source on the paper's frame, with 6 frames of input."""
        from evidence._frame import Frame
        frame = Frame(["operating", "requesting"])
        rng = np.random.default_rng(0)
        logits = rng.normal(size=(6, 2))
        return cls("function", frame, _softmax_bayesian), {"example_input": logits}


def _softmax_bayesian(x: np.ndarray) -> np.ndarray:
    """Softmax over the last axis of ``(..., n)`` as Bayesian mass values ``(..., 2**n)``."""
    z = np.exp(x - x.max(axis=-1, keepdims=True))
    p = z / z.sum(axis=-1, keepdims=True)
    n = x.shape[-1]
    out = np.zeros(x.shape[:-1] + (1 << n,))
    for i in range(n):
        out[..., 1 << i] = p[..., i]
    return out


class ConstantSource(EvidenceSource):
    """A source that always returns the same mass (a test double, and a fixed prior).

    Parameters
    ----------
    name : str
        The source's name.
    frame : Frame
        The frame, ``n = len(frame)``.
    mass : Mass, mapping or array-like
        The constant: an unbatched :class:`~evidence.Mass` on ``frame``, a
        mapping ``{subset: value}`` as for :meth:`evidence.Mass.from_dict`, or
        ``2**n`` values in bitmask order.

    Notes
    -----
    It needs no input: its batch shape is that of ``x`` without the last axis
    when ``x`` is given, else ``FusionState.batch_shape``.

    Examples
    --------
    >>> from evidence._frame import Frame
    >>> f = Frame(["operating", "requesting"])
    >>> prior = ConstantSource("prior", f, {"requesting": 0.3, ("operating", "requesting"): 0.7})
    >>> prior.evaluate(None, state=FusionState(batch_shape=(3,))).values.tolist()
    [[0.0, 0.0, 0.3, 0.7], [0.0, 0.0, 0.3, 0.7], [0.0, 0.0, 0.3, 0.7]]
    """

    streaming = True
    needs_input = False

    def __init__(self, name: str, frame: Frame, mass: Any) -> None:
        _check_name("ConstantSource", name)
        _check_frame("ConstantSource", frame)
        self.name = name
        self.frame = frame
        self.mass = mass
        self._values = self._constant_values()

    def _constant_values(self) -> np.ndarray:
        from evidence._mass import Mass
        m = self.mass
        if isinstance(m, Mass):
            if m.frame != self.frame:
                from evidence.exceptions import FrameMismatchError
                raise FrameMismatchError(f"The 'mass' parameter of ConstantSource {self.name!r} is on "
                                         f"{m.frame!r}, but the source's frame is {self.frame!r}.")
            if m.batch_shape != ():
                raise InvalidMassError(f"The 'mass' parameter of ConstantSource {self.name!r} must be "
                                       f"unbatched. Got batch_shape {m.batch_shape}.")
            return np.array(m.values, dtype=float)
        if isinstance(m, Mapping):
            return np.array(Mass.from_dict(self.frame, dict(m)).values, dtype=float)
        vals = np.asarray(m, dtype=float)
        if vals.shape != (self.frame.size,):
            raise InvalidMassError(f"The 'mass' parameter of ConstantSource {self.name!r} must have "
                                   f"{self.frame.size} values (2**{len(self.frame)}). Got shape {vals.shape}.")
        return np.array(Mass(self.frame, vals).values, dtype=float)

    def _out(self, shape: tuple[int, ...], mask: Any, owner: str) -> Mass:
        vals = np.broadcast_to(self._values, shape + (self.frame.size,))
        m = as_mask(mask, shape, owner)
        if m is not None and np.any(m):
            vals = mask_values(vals, m)
        else:
            vals = np.array(vals)
        return _mass(self.frame, vals)

    def evaluate(self, x: np.ndarray | None = None, *, mask: np.ndarray | None = None,
                 state: FusionState | None = None) -> Mass:
        """The constant, broadcast to ``(*lead, T)`` (from ``x`` or ``state.batch_shape``)."""
        shape = _batch_shape_of(f"ConstantSource {self.name!r}", x, state)
        return self._out(shape, mask, f"ConstantSource {self.name!r}")

    def reset(self, lead: tuple[int, ...] = ()) -> None:
        """Nothing to forget; present for the streaming interface."""
        self._lead = tuple(lead)

    def step(self, x_t: np.ndarray | None = None, *, dropped: np.ndarray | bool = False,
             state: FusionState | None = None) -> Mass:
        """The constant for one frame, batch ``lead`` (from ``x_t`` or ``state.batch_shape``)."""
        if x_t is not None:
            shape = tuple(np.asarray(x_t).shape[:-1])
        elif state is not None and state.batch_shape is not None:
            shape = tuple(state.batch_shape)
        else:
            shape = getattr(self, "_lead", ())
        return self._out(shape, dropped, f"ConstantSource {self.name!r}.step")

    @classmethod
    def conformance_example(cls) -> tuple[EvidenceSource, dict[str, Any]]:
        """A simple support mass on the paper's frame over 5 frames."""
        from evidence._frame import Frame
        frame = Frame(["operating", "requesting"])
        src = cls("constant", frame, {"requesting": 0.3, ("operating", "requesting"): 0.7})
        return src, {"example_input": None, "state": FusionState(batch_shape=(5,))}
