"""Fusion laws, property-based: batch = stream = a plain loop of ev.combine; masked = left out."""

from __future__ import annotations

import numpy as np
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import evidence as ev
from context.recursion import TemporalRecursion
from evidence.fusion import Fusion
from evidence.sources import FunctionSource
from evidence.testing.strategies import frames, masses

SETTINGS = settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.too_slow])


def identity(values):
    return values


@st.composite
def scenes(draw):
    """A frame, 1-3 sources' non-dogmatic masses over T frames, a dropout mask, a recursion or not."""
    frame = draw(frames(1, 3))
    T = draw(st.integers(1, 9))
    k = draw(st.integers(1, 3))
    vals = [draw(masses(frame, (T,), nondogmatic=True)).values for _ in range(k)]
    recursion = draw(st.sampled_from([None, 1.0, 0.6]))
    n = k + (recursion is not None)
    mask = np.array(draw(st.lists(st.booleans(), min_size=T * n, max_size=T * n))).reshape(T, n)
    return frame, vals, recursion, mask


def build(frame, k, recursion):
    srcs = [FunctionSource(f"s{i}", frame, identity, vectorized=True, event_ndim=1) for i in range(k)]
    if recursion is not None:
        srcs.append(TemporalRecursion(frame=frame, reliability=recursion))
    return Fusion(frame, srcs)


def loop_oracle(frame, vals, recursion, mask):
    prev, out = None, []
    for t in range(mask.shape[0]):
        ms = [ev.Mass(frame, v[t]) for j, v in enumerate(vals) if not mask[t, j]]
        if recursion is not None and prev is not None and not mask[t, -1]:
            ms.append(prev.discount(recursion))
        cur = ev.combine(ms) if len(ms) > 1 else (ms[0] if ms else ev.Mass.vacuous(frame))
        out.append(cur.values)
        prev = cur
    return np.array(out)


@SETTINGS
@given(scenes())
def test_batch_equals_stream_equals_plain_loop(scene):
    frame, vals, recursion, mask = scene
    fusion = build(frame, len(vals), recursion)
    inputs = {f"s{i}": v for i, v in enumerate(vals)}
    batch = fusion.run(inputs, dropout=mask)
    assert batch.allclose(fusion.run_streaming(inputs, dropout=mask), rtol=1e-9, atol=1e-11)
    np.testing.assert_allclose(batch.fused.values, loop_oracle(frame, vals, recursion, mask),
                               rtol=1e-9, atol=1e-11)
    assert np.all((batch.conflict >= 0) & (batch.conflict <= 1))
    assert np.all(batch.belief() <= batch.plausibility() + 1e-12)


@SETTINGS
@given(scenes(), st.data())
def test_masking_a_source_is_leaving_it_out(scene, data):
    frame, vals, _, _ = scene
    if len(vals) < 2:
        return
    j = data.draw(st.integers(0, len(vals) - 1))
    T = vals[0].shape[0]
    mask = np.zeros((T, len(vals)), dtype=bool)
    mask[:, j] = True
    inputs = {f"s{i}": v for i, v in enumerate(vals)}
    masked = build(frame, len(vals), None).run(inputs, dropout=mask)
    kept = [v for i, v in enumerate(vals) if i != j]
    left_out = build(frame, len(kept), None).run({f"s{i}": v for i, v in enumerate(kept)})
    np.testing.assert_allclose(masked.fused.values, left_out.fused.values, rtol=1e-12, atol=1e-14)
    np.testing.assert_allclose(masked.conflict, left_out.conflict, rtol=1e-12, atol=1e-14)
