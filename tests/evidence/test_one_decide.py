"""One decision function: the same masses give the same decisions through every route.

``evidence.decide`` is the one implementation; ``Trace.decision`` (a batch
run), ``FrameResult.decision`` (a stream, what the live engine emits),
``earlyturn.models.decisions`` (experiments, replay of the learned fusion)
and the rule functions of :mod:`evidence.decision` all go through it. The
masses here hold every case the rule names: clear winners, vacuous rows
(-1), exact ties (the first hypothesis) and, for the batch routes, a
totally conflicting row (-1).

Every mass value is a multiple of 1/8, so the one-source fusion returns the
input exactly and the decisions must be equal, not just close.
"""

from __future__ import annotations

import numpy as np
import pytest

import evidence as ev
from evidence import decision
from evidence.sources import FunctionSource

F2 = ev.Frame(["operating", "requesting"])
F3 = ev.Frame(["a", "b", "c"])
METHODS = ("pignistic", "belief", "plausibility", "interval")

# (values, pignistic decision) on the binary frame
BINARY = [
    ([0, 0.25, 0.5, 0.25], 1),
    ([0, 0.5, 0.25, 0.25], 0),
    ([0, 0, 0, 1], -1),          # vacuous: no decision
    ([0, 0.5, 0.5, 0], 0),       # tie: the first hypothesis
    ([0, 0.25, 0.25, 0.5], 0),   # tie with mass on Ω
    ([0, 0, 1, 0], 1),
    ([0, 0.125, 0, 0.875], 0),
]
# on three hypotheses: {a}, {b}, {c}, {a,b}=3, {a,c}=5, {b,c}=6, Ω=7
THREE = [
    ({1: 0.25, 6: 0.625, 7: 0.125}, 1),       # BetP a .29, b .35, c .35 -> b (tie of b, c)
    ({7: 1.0}, -1),                           # vacuous
    ({1: 0.25, 2: 0.25, 4: 0.25, 7: 0.25}, 0),  # three-way tie
    ({2: 0.375, 4: 0.375, 1: 0.25}, 1),       # tie of b and c: b
    ({4: 0.5, 3: 0.5}, 2),                    # c .5, a .25, b .25
]


def _values(frame, cases):
    out = []
    for v, _ in cases:
        if isinstance(v, dict):
            row = np.zeros(frame.size)
            for k, x in v.items():
                row[k] = x
            out.append(row)
        else:
            out.append(np.asarray(v, dtype=float))
    return np.array(out)


def _bank(frame):
    cases = BINARY if len(frame) == 2 else THREE
    return _values(frame, cases), np.array([d for _, d in cases])


def _tile(values, shape):
    """Values of batch ``shape`` drawn from the bank in order (every case appears if it fits)."""
    n = int(np.prod(shape, dtype=int))
    idx = np.arange(n) % len(values)
    return values[idx].reshape(tuple(shape) + (values.shape[-1],))


SHAPES = [(), (7,), (2, 7), (3, 2, 5)]


@pytest.mark.parametrize("frame", [F2, F3], ids=["binary", "three"])
@pytest.mark.parametrize("shape", SHAPES, ids=str)
def test_decide_is_batched_and_keeps_the_rules(frame, shape):
    values, want = _bank(frame)
    v = _tile(values, shape)
    m = ev.Mass(frame, v)
    got = ev.decide(m)
    assert got.shape == shape and got.dtype == np.int64
    idx = np.arange(int(np.prod(shape, dtype=int))) % len(values)
    np.testing.assert_array_equal(got.reshape(-1), want[idx])
    # each position decides as it does alone
    flat = m.values.reshape(-1, frame.size)
    for i, row in enumerate(flat):
        for method in METHODS:
            assert int(ev.decide(ev.Mass(frame, row), method)) == int(ev.decide(m, method).reshape(-1)[i])


@pytest.mark.parametrize("frame", [F2, F3], ids=["binary", "three"])
@pytest.mark.parametrize("shape", SHAPES, ids=str)
@pytest.mark.parametrize("method", METHODS)
def test_every_function_of_the_decision_module_agrees(frame, shape, method):
    values, _ = _bank(frame)
    v = _tile(values, shape)
    if v.ndim > 1:
        v = v.copy()
        v.reshape(-1, frame.size)[-1] = np.eye(frame.size)[0]   # one totally conflicting row: -1
    m = ev.Mass(frame, v, validate=False)
    want = ev.decide(m, method)
    np.testing.assert_array_equal(decision.METHODS[method](m), want)
    if method != "interval":
        rule = {"pignistic": decision.max_pignistic, "belief": decision.max_belief,
                "plausibility": decision.max_plausibility}[method]
        np.testing.assert_array_equal(rule(m), want)
    assert np.all(want.reshape(-1)[(v[..., -1] >= 1).reshape(-1) | (v[..., 0] >= 1).reshape(-1)] == -1)


def _identity(x):
    return x


@pytest.mark.parametrize("frame", [F2, F3], ids=["binary", "three"])
@pytest.mark.parametrize("lead", [(), (2,), (2, 3)], ids=str)
@pytest.mark.parametrize("method", METHODS)
def test_trace_stream_and_application_decide_as_decide(frame, lead, method):
    from earlyturn.models import decisions

    values, _ = _bank(frame)
    T = 2 * len(values) + 1
    x = _tile(values, lead + (T,))
    src = FunctionSource("s", frame, _identity, vectorized=True)
    fusion = ev.Fusion(frame, [src], decision=method)
    trace = fusion.run({"s": x})
    np.testing.assert_array_equal(trace.fused.values, x)          # exact: dyadic values, one source
    want = ev.decide(ev.Mass(frame, x), method)
    np.testing.assert_array_equal(trace.decision, want)           # Fusion.run -> Trace.decision
    np.testing.assert_array_equal(fusion.run_streaming({"s": x}).decision, want)   # Fusion.step
    fusion.reset(lead)
    for t in range(T):
        res = fusion.step({"s": x[..., t, :]})                    # what the live engine emits
        np.testing.assert_array_equal(res.decision, want[..., t])
    loaded = ev.Trace(frame, ["s"], trace.fused, trace.conflict, trace.sources, trace.present, None,
                      0.5, method)
    np.testing.assert_array_equal(loaded.decision, want)          # a trace derives it from fused
    if method == "pignistic":                                     # the application's labels
        np.testing.assert_array_equal(decisions(trace.fused), want)


@pytest.mark.parametrize("lead", [(), (3,)], ids=str)
def test_dropped_sources_are_vacuous_and_no_decision_everywhere(lead):
    from earlyturn.models import decisions

    values, _ = _bank(F2)
    T = len(values)
    x = _tile(values[[0, 1, 5]], lead + (T,))           # clear decisions only
    mask = np.zeros(lead + (T, 1), dtype=bool)
    mask[..., 1::2, 0] = True
    fusion = ev.Fusion(F2, [FunctionSource("s", F2, _identity, vectorized=True)])
    trace = fusion.run({"s": x}, dropout=mask)
    assert np.all(trace.decision[..., 1::2] == -1) and np.all(trace.decision[..., ::2] >= 0)
    np.testing.assert_array_equal(decisions(trace.fused), trace.decision)
    np.testing.assert_array_equal(fusion.run_streaming({"s": x}, dropout=mask).decision, trace.decision)


@pytest.mark.parametrize("old, new", [("bel", "belief"), ("pl", "plausibility")])
def test_the_fusion_takes_the_same_method_strings_as_decide(old, new):
    src = FunctionSource("s", F3, _identity, vectorized=True)
    with pytest.warns(DeprecationWarning, match=rf"'decision' value '{old}' of Fusion is deprecated.*'{new}'"):
        fusion = ev.Fusion(F3, [src], decision=old)
    assert fusion.decision == new
    with pytest.raises(ValueError, match=r"'decision' parameter of Fusion must be one of "
                                         r"\['belief', 'interval', 'pignistic', 'plausibility'\]\. Got 'vote'"):
        ev.Fusion(F3, [src], decision="vote")
