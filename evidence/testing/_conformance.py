"""The conformance checks every evidence source must pass: :func:`check_source`.

A plugin author runs one function on their source and an example input and
knows it is right; the project runs every registered source through it in
one parametrised test. The checks are chosen by what the source declares
(``streaming``, ``stochastic``, ``learned``, ``needs_input``, ``recursive``),
and every check that does not apply is *skipped with a reason*:

==========================  =====================================================
check                       what it asserts
==========================  =====================================================
``interface``               the class meets the interface (as the registry checks)
``valid_mass``              ``evaluate`` returns a valid Mass on the source's frame
                            with batch shape ``(*lead, T)``
``input_not_modified``      the input array is neither written nor required writable
``repeatable``              two calls give the same output (no hidden state)
``lead_batch``              a lead batch ``(2,)`` and ``(2, 3)`` of time-rolled
                            copies gives, at every position, that copy's own result
``streaming_equals_batch``  ``reset`` + ``step`` frame by frame equals ``evaluate``
``mask_gives_vacuous``      masked frames (and ``step(dropped=True)``) are vacuous
``pickle_roundtrip``        a pickled copy gives the same output
``equal_seeds``             two sources with the same ``seed`` give the same output
``clone_params``            ``clone()`` keeps every constructor parameter
``clone_unfitted``          a learned source's clone is unfitted (NotFittedError)
``repr``                    ``repr`` works
==========================  =====================================================

This module checks sources; it does not know any particular one.

References
----------
.. [1] scikit-learn, ``utils.estimator_checks.check_estimator``; river,
   ``checks.yield_checks`` (checks chosen by declared abilities).
"""

from __future__ import annotations

import copy
import pickle
import traceback
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from evidence.exceptions import NotFittedError
from evidence.sources import FusionState, interface_problems

__all__ = ["check_source", "CheckResult", "Check"]

PASSED, FAILED, SKIPPED = "passed", "failed", "skipped"


@dataclass(frozen=True)
class Check:
    """The outcome of one conformance check.

    Attributes
    ----------
    name : str
    status : {"passed", "failed", "skipped"}
    detail : str
        Why it failed or was skipped ("" when passed).
    """

    name: str
    status: str
    detail: str = ""


class CheckResult:
    """All conformance checks of one source, in order.

    Attributes
    ----------
    source : str
        ``repr`` of the checked source.
    checks : tuple of Check
    """

    def __init__(self, source: str, checks: tuple[Check, ...]) -> None:
        self.source = source
        self.checks = checks

    def _by(self, status: str) -> dict[str, str]:
        return {c.name: c.detail for c in self.checks if c.status == status}

    @property
    def passed(self) -> list[str]:
        """Names of the checks that passed."""
        return list(self._by(PASSED))

    @property
    def failed(self) -> dict[str, str]:
        """Failed check -> what went wrong."""
        return self._by(FAILED)

    @property
    def skipped(self) -> dict[str, str]:
        """Skipped check -> why it does not apply."""
        return self._by(SKIPPED)

    @property
    def ok(self) -> bool:
        """True when no check failed."""
        return not self.failed

    def __getitem__(self, name: str) -> Check:
        for c in self.checks:
            if c.name == name:
                return c
        raise KeyError(f"no conformance check named {name!r}; checks: {[c.name for c in self.checks]}")

    def __repr__(self) -> str:
        mark = {PASSED: "PASS", FAILED: "FAIL", SKIPPED: "SKIP"}
        lines = [f"CheckResult({self.source}: {len(self.passed)} passed, {len(self.failed)} failed, "
                 f"{len(self.skipped)} skipped)"]
        for c in self.checks:
            lines.append(f"  {mark[c.status]} {c.name}" + (f": {c.detail}" if c.detail else ""))
        return "\n".join(lines)


def _values_equal(a: Any, b: Any, rtol: float, atol: float) -> tuple[bool, str]:
    va, vb = np.asarray(a.values), np.asarray(b.values)
    if va.shape != vb.shape:
        return False, f"shapes differ: {va.shape} vs {vb.shape}"
    if not np.allclose(va, vb, rtol=rtol, atol=atol):
        diff = np.abs(va - vb)
        pos = tuple(int(i) for i in np.unravel_index(int(np.argmax(diff)), diff.shape))
        return False, f"largest difference {float(diff[pos]):.3g} at index {pos} ({va[pos]!r} vs {vb[pos]!r})"
    return True, ""


def _params_equal(a: Any, b: Any) -> bool:
    from evidence._mass import Mass
    if isinstance(a, np.ndarray) or isinstance(b, np.ndarray):
        return isinstance(a, np.ndarray) and isinstance(b, np.ndarray) and a.shape == b.shape \
            and bool(np.array_equal(a, b, equal_nan=a.dtype.kind == "f"))
    if isinstance(a, Mass) and isinstance(b, Mass):
        return a.frame == b.frame and bool(np.array_equal(a.values, b.values))
    if isinstance(a, dict) and isinstance(b, dict):
        return a.keys() == b.keys() and all(_params_equal(a[k], b[k]) for k in a)
    if isinstance(a, (list, tuple)) and isinstance(b, (list, tuple)):
        return type(a) is type(b) and len(a) == len(b) and all(_params_equal(x, y) for x, y in zip(a, b))
    if hasattr(a, "get_params") and hasattr(b, "get_params") and not isinstance(a, type):
        # nested estimators (a wrapper's inner source or pipeline) compare by
        # type and parameters, as scikit-learn's clone does, not by identity
        return type(a) is type(b) and _params_equal(a.get_params(), b.get_params())
    if callable(a) and callable(b) and not isinstance(a, type):
        return a is b or getattr(a, "__qualname__", None) == getattr(b, "__qualname__", None)
    try:
        return bool(a == b)
    except Exception:  # noqa: BLE001 - an incomparable parameter is a difference
        return a is b


def _slice_t(x: np.ndarray, t: int, event_ndim: int) -> np.ndarray:
    return x[(Ellipsis, t) + (slice(None),) * event_ndim]


def _lead_state(state: FusionState | None, lead: tuple[int, ...]) -> FusionState | None:
    if state is None:
        return None
    lengths = state.lengths
    if lengths is not None:
        lengths = np.broadcast_to(np.asarray(lengths), lead + np.shape(lengths)).copy()
    prev = state.previous
    if prev is not None:
        prev = prev.broadcast_to(lead + tuple(prev.batch_shape))
    bs = None if state.batch_shape is None else lead + tuple(state.batch_shape)
    return FusionState(t=state.t, lengths=lengths, previous=prev, offset=state.offset, batch_shape=bs)


def check_source(source: Any, example_input: Any = None, *, state: FusionState | None = None,
                 fit_data: Any = None, rtol: float = 1e-9, atol: float = 1e-12,
                 raise_on_failure: bool = True) -> CheckResult:
    """Run the conformance checks on ``source`` with an example input.

    Parameters
    ----------
    source : EvidenceSource
        Ready to evaluate (a learned source must already be fitted).
    example_input : ndarray or None
        Example input ``(*lead, T, C)`` (``C`` may be several feature axes,
        the source's ``event_ndim``); None for sources that take no input.
        Keep it small: it is evaluated a few dozen times.
    state : FusionState, optional
        What the fusion would pass (lengths of shape ``lead``, previous
        masses of batch ``(*lead, T)``, ``batch_shape``) for sources that
        need it.
    fit_data : (X, y) or mapping, optional
        Training data for learned stochastic sources: the ``equal_seeds``
        check then fits two seeded clones with ``fit(*fit_data)`` (a tuple)
        or ``fit(**fit_data)`` (a mapping).
    rtol, atol : float
        Tolerance of every equality between two outputs.
    raise_on_failure : bool, default True
        Raise :class:`AssertionError` listing every failed check.

    Returns
    -------
    CheckResult

    Examples
    --------
    >>> import evidence as ev
    >>> from evidence.sources import FunctionSource
    >>> src, kwargs = FunctionSource.conformance_example()
    >>> result = check_source(src, **kwargs)
    >>> result.ok, sorted(result.skipped)
    (True, ['clone_unfitted', 'equal_seeds'])
    >>> result.skipped["equal_seeds"]
    'the source is not stochastic (stochastic = False)'
    """
    checks: list[Check] = []
    cls = type(source)
    event_ndim = int(getattr(source, "event_ndim", 1))
    needs_input = bool(getattr(source, "needs_input", True))
    arr = None if example_input is None else np.asarray(example_input)
    try:
        snapshot = pickle.dumps(source)
        pickle_error = ""
    except Exception as exc:  # noqa: BLE001 - reported by the pickle check
        snapshot, pickle_error = None, f"{type(exc).__name__}: {exc}"

    def fresh() -> Any:
        return pickle.loads(snapshot) if snapshot is not None else copy.deepcopy(source)

    outputs: dict[str, Any] = {}

    def run(name: str, fn: Callable[[], tuple[str, str]]) -> None:
        try:
            status, detail = fn()
        except Exception as exc:  # noqa: BLE001 - any error is a failed check
            tb = traceback.extract_tb(exc.__traceback__)
            where = f" (at {tb[-1].filename.rsplit('/', 1)[-1]}:{tb[-1].lineno})" if tb else ""
            status, detail = FAILED, f"raised {type(exc).__name__}: {exc}{where}"
        checks.append(Check(name, status, detail))

    def expected_shape(a: np.ndarray | None, st: FusionState | None) -> tuple[int, ...]:
        if a is not None:
            return tuple(a.shape[:a.ndim - event_ndim])
        if st is not None and st.batch_shape is not None:
            return tuple(st.batch_shape)
        if st is not None and st.previous is not None:
            return tuple(st.previous.batch_shape)
        raise ValueError("check_source: with example_input=None, pass a state with batch_shape (or previous)")

    def evaluate(src: Any, a: np.ndarray | None = None, st: FusionState | None = state, **kw: Any) -> Any:
        return src.evaluate(None if a is None else a, state=st, **kw)

    # 1. interface -----------------------------------------------------------------
    def c_interface() -> tuple[str, str]:
        from evidence._frame import Frame
        problems = interface_problems(cls)
        if not isinstance(getattr(source, "name", None), str) or not source.name:
            problems.append(f"name must be a non-empty str, got {getattr(source, 'name', None)!r}")
        if not isinstance(getattr(source, "frame", None), Frame):
            problems.append(f"frame must be an evidence.Frame, got {getattr(source, 'frame', None)!r}")
        if needs_input and arr is None:
            problems.append("the source needs input (needs_input = True) but example_input is None")
        return (FAILED, "; ".join(problems)) if problems else (PASSED, "")
    run("interface", c_interface)

    # 2. valid mass ------------------------------------------------------------------
    def c_valid() -> tuple[str, str]:
        from evidence._mass import NEG_TOL, SUM_TOL, Mass
        out = evaluate(source, None if arr is None else arr.copy())
        outputs["base"] = out
        if not isinstance(out, Mass):
            return FAILED, f"evaluate() returned {type(out).__name__}, expected an evidence.Mass"
        if out.frame != source.frame:
            return FAILED, f"mass on {out.frame!r}, but the source's frame is {source.frame!r}"
        want = expected_shape(arr, state)
        if out.batch_shape != want:
            return FAILED, f"batch shape {out.batch_shape}, expected (*lead, T) = {want}"
        v = np.asarray(out.values)
        if not np.all(np.isfinite(v)):
            return FAILED, "values contain NaN or inf"
        if np.any(v < -NEG_TOL):
            return FAILED, f"negative mass {float(v.min())!r}"
        s = v.sum(axis=-1)
        if np.any(np.abs(s - 1.0) > SUM_TOL):
            return FAILED, f"masses sum to {float(s.flat[int(np.argmax(np.abs(s - 1)))])!r}, not 1"
        return PASSED, ""
    run("valid_mass", c_valid)
    base = outputs.get("base")

    def need_base() -> tuple[str, str] | None:
        return (SKIPPED, "valid_mass failed, nothing to compare with") if base is None else None

    # 3. input not modified --------------------------------------------------------------
    def c_input() -> tuple[str, str]:
        if arr is None:
            return SKIPPED, "the source takes no input (example_input is None)"
        ro = np.array(arr, copy=True)
        ro.flags.writeable = False
        try:
            evaluate(fresh(), ro)
        except ValueError as exc:
            if "read-only" in str(exc):
                return FAILED, f"evaluate() writes into its input: {exc}"
            raise
        rw = np.array(arr, copy=True)
        evaluate(fresh(), rw)
        if not np.array_equal(rw, arr, equal_nan=True):
            return FAILED, "evaluate() changed the values of its input array"
        if getattr(source, "streaming", False) and base is not None:
            src = fresh()
            lead, T = tuple(base.batch_shape[:-1]), base.batch_shape[-1]
            src.reset(lead)
            rw = np.array(arr, copy=True)
            for t in range(T):
                x_t = _slice_t(rw, t, event_ndim)
                x_t.flags.writeable = False
                p = None if state is None or state.previous is None or t == 0 else state.previous[(Ellipsis, t)]
                try:
                    src.step(x_t, dropped=False, state=FusionState(
                        t=(0 if state is None else state.offset) + t,
                        lengths=None if state is None else state.lengths, previous=p, batch_shape=lead))
                except ValueError as exc:
                    if "read-only" in str(exc):
                        return FAILED, f"step() writes into its input: {exc}"
                    raise
            if not np.array_equal(rw, arr, equal_nan=True):
                return FAILED, "step() changed the values of its input"
        return PASSED, ""
    run("input_not_modified", c_input)

    # 4. repeatable ---------------------------------------------------------------------
    def c_repeat() -> tuple[str, str]:
        if getattr(source, "stochastic", False):
            return SKIPPED, "the source is stochastic; see equal_seeds"
        if (r := need_base()) is not None:
            return r
        ok, why = _values_equal(evaluate(source, None if arr is None else arr.copy()), base, rtol, atol)
        return (PASSED, "") if ok else (FAILED, f"a second evaluate() differs: {why}")
    run("repeatable", c_repeat)

    # 5. lead batch -----------------------------------------------------------------------
    def c_lead() -> tuple[str, str]:
        from evidence._mass import Mass
        if (r := need_base()) is not None:
            return r
        if getattr(source, "stochastic", False):
            return SKIPPED, "the source is stochastic: batch positions need not repeat each other"
        base_lead = base.ndim - 1
        for lead in ((2,), (2, 3)):
            # position k holds the example rolled by k frames, so that a source that reads
            # the wrong position (or only the first) is caught
            n = int(np.prod(lead))
            xs, prevs = [], []
            for k in range(n):
                xs.append(None if arr is None else np.roll(arr, k, axis=base_lead))
                p = None if state is None or state.previous is None else state.previous
                prevs.append(None if p is None else Mass(p.frame, np.roll(p.values, k, axis=base_lead)))
            a = None if arr is None else np.stack(xs).reshape(lead + arr.shape)
            st = _lead_state(state, lead)
            if st is not None and st.previous is not None:
                pv = np.stack([q.values for q in prevs]).reshape(lead + tuple(state.previous.values.shape))
                st = FusionState(t=st.t, lengths=st.lengths, previous=Mass(source.frame, pv),
                                 offset=st.offset, batch_shape=st.batch_shape)
            out = evaluate(fresh(), a, st)
            want = lead + tuple(base.batch_shape)
            if out.batch_shape != want:
                return FAILED, f"lead {lead}: batch shape {out.batch_shape}, expected {want}"
            for k, idx in enumerate(np.ndindex(*lead)):
                sk = state if prevs[k] is None else FusionState(
                    t=state.t, lengths=state.lengths, previous=prevs[k], offset=state.offset,
                    batch_shape=state.batch_shape)
                ref = base if k == 0 else evaluate(fresh(), xs[k], sk)
                ok, why = _values_equal(out[idx], ref, rtol, atol)
                if not ok:
                    return FAILED, (f"lead {lead}, position {idx} differs from evaluating its own input "
                                    f"unbatched: {why}")
        return PASSED, ""
    run("lead_batch", c_lead)

    # 6. streaming equals batch ------------------------------------------------------------
    def stream(src: Any, dropped: np.ndarray | None = None) -> Any:
        from evidence._mass import Mass
        lead, T = tuple(base.batch_shape[:-1]), base.batch_shape[-1]
        src.reset(lead)
        prev = None if state is None else state.previous
        out = []
        for t in range(T):
            p = None
            if prev is not None:
                p = prev[(Ellipsis, t)]
                if t == 0 and np.all(np.asarray(p.values)[..., -1] == 1.0):
                    p = None  # no frame before the first: the fusion passes None
            st = FusionState(t=(0 if state is None else state.offset) + t,
                             lengths=None if state is None else state.lengths,
                             previous=p, offset=0, batch_shape=lead)
            x_t = None if arr is None else _slice_t(arr.copy(), t, event_ndim)
            d = False if dropped is None else dropped[..., t]
            out.append(src.step(x_t, dropped=d, state=st))
        return Mass.stack(out, axis=len(lead))

    def c_stream() -> tuple[str, str]:
        if not getattr(source, "streaming", False):
            return SKIPPED, "the source is not streaming (streaming = False)"
        if (r := need_base()) is not None:
            return r
        if getattr(source, "stochastic", False):
            src, ref = fresh(), evaluate(fresh(), None if arr is None else arr.copy())
        else:
            src, ref = fresh(), base
        ok, why = _values_equal(stream(src), ref, rtol, atol)
        return (PASSED, "") if ok else (FAILED, f"step() frame by frame differs from evaluate(): {why}")
    run("streaming_equals_batch", c_stream)

    # 7. masked frames are vacuous -----------------------------------------------------------
    def c_mask() -> tuple[str, str]:
        if (r := need_base()) is not None:
            return r
        shape = tuple(base.batch_shape)
        mask = np.zeros(shape, dtype=bool)
        mask[..., ::2] = True
        out = evaluate(fresh(), None if arr is None else arr.copy(), mask=mask)
        v = np.asarray(out.values)[mask]
        vac = np.zeros(source.frame.size)
        vac[-1] = 1.0
        if not np.allclose(v, vac, rtol=0, atol=atol):
            return FAILED, "evaluate(mask=...) does not give the vacuous mass at masked frames"
        if getattr(source, "streaming", False):
            sv = np.asarray(stream(fresh(), dropped=mask).values)
            if not np.allclose(sv[mask], vac, rtol=0, atol=atol):
                return FAILED, "step(dropped=True) does not give the vacuous mass"
        return PASSED, ""
    run("mask_gives_vacuous", c_mask)

    # 8. pickling ------------------------------------------------------------------------
    def c_pickle() -> tuple[str, str]:
        if snapshot is None:
            return FAILED, f"the source does not pickle: {pickle_error}"
        if (r := need_base()) is not None:
            return r
        again = pickle.loads(pickle.dumps(fresh()))
        ref = evaluate(fresh(), None if arr is None else arr.copy()) if getattr(source, "stochastic", False) else base
        ok, why = _values_equal(evaluate(again, None if arr is None else arr.copy()), ref, rtol, atol)
        return (PASSED, "") if ok else (FAILED, f"the unpickled source gives another output: {why}")
    run("pickle_roundtrip", c_pickle)

    # 9. equal seeds ---------------------------------------------------------------------
    def c_seed() -> tuple[str, str]:
        if not getattr(source, "stochastic", False):
            return SKIPPED, "the source is not stochastic (stochastic = False)"
        if (r := need_base()) is not None:
            return r
        outs = []
        for _ in range(2):
            if getattr(source, "learned", False):
                if fit_data is None:
                    return SKIPPED, "learned and stochastic: pass fit_data=(X, y) to fit two seeded clones"
                c = type(source)(**{**copy.deepcopy(source.get_params()), "seed": 1234})
                if isinstance(fit_data, dict):
                    c.fit(**fit_data)
                else:
                    c.fit(*fit_data)
            else:
                c = type(source)(**{**copy.deepcopy(source.get_params()), "seed": 1234})
            outs.append(evaluate(c, None if arr is None else arr.copy()))
        ok, why = _values_equal(outs[0], outs[1], rtol, atol)
        return (PASSED, "") if ok else (FAILED, f"two sources with seed=1234 differ: {why}")
    run("equal_seeds", c_seed)

    # 10. clone keeps the parameters --------------------------------------------------------
    def c_clone() -> tuple[str, str]:
        params = source.get_params()
        c = source.clone()
        if type(c) is not cls:
            return FAILED, f"clone() returned {type(c).__name__}, expected {cls.__name__}"
        cp = c.get_params()
        diff = [k for k in params if not _params_equal(params[k], cp.get(k))]
        if diff:
            return FAILED, f"clone() changed the parameters {diff!r}"
        if not getattr(source, "learned", False) and not getattr(source, "stochastic", False) and base is not None:
            ok, why = _values_equal(evaluate(c, None if arr is None else arr.copy()), base, rtol, atol)
            if not ok:
                return FAILED, f"the clone gives another output: {why}"
        return PASSED, ""
    run("clone_params", c_clone)

    def c_unfitted() -> tuple[str, str]:
        if not getattr(source, "learned", False):
            return SKIPPED, "the source does not learn (learned = False)"
        c = source.clone()
        try:
            evaluate(c, None if arr is None else arr.copy())
        except NotFittedError:
            return PASSED, ""
        return FAILED, "the clone of a learned source evaluates without fit(); it must raise NotFittedError"
    run("clone_unfitted", c_unfitted)

    def c_repr() -> tuple[str, str]:
        r = repr(source)
        return (PASSED, "") if isinstance(r, str) and r else (FAILED, f"repr() gave {r!r}")
    run("repr", c_repr)

    result = CheckResult(_safe_repr(source), tuple(checks))
    if raise_on_failure and not result.ok:
        raise AssertionError(f"{result.source} fails the evidence-source conformance checks:\n{result!r}")
    return result


def _safe_repr(obj: Any) -> str:
    try:
        return repr(obj)
    except Exception:  # noqa: BLE001 - repr failures are reported by the repr check
        return f"<{type(obj).__name__}>"
