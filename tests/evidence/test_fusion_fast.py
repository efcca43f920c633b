"""The batch closed form of the undiscounted recursion equals the general paths.

``Fusion.run`` computes the paper's recursion (undiscounted, into a Dempster
output) for all frames at once, in time blocks, from cumulative sums of
log-commonalities; these tests hold it against the loop over time
(``NoFastRecursion`` hides the closed form) and against the stream, on random
masses with zero commonalities (Bayesian, categorical, simple support),
dropout, padding, lead shapes, block edges, near-total and total conflict, a
staged topology, threads and pickling.
"""

from __future__ import annotations

import pickle
from concurrent.futures import ThreadPoolExecutor

import numpy as np
import pytest

import evidence as ev
import evidence.fusion as fusion_module
from context.recursion import TemporalRecursion
from context.task_progress import TaskProgress
from evidence._recursion import fast_recursion
from evidence.fusion import Fusion
from evidence.sources import FunctionSource
from tests.evidence.test_fusion import NoFastRecursion  # the shared test double: the loop over time

F2 = ev.Frame(["operating", "requesting"])
F3 = ev.Frame(["idle", "operating", "requesting"])
LEADS = [(), (3,), (2, 3)]


def identity(values):
    return values


def random_masses(frame: ev.Frame, shape: tuple[int, ...], rng: np.random.Generator) -> np.ndarray:
    """Masses of every kind per position: general, Bayesian, categorical, simple support (zeros in q)."""
    size = frame.size
    out = rng.dirichlet(np.ones(size - 1), size=shape)
    out = np.concatenate([np.zeros(shape + (1,)), out], axis=-1)
    kind = rng.integers(0, 4, size=shape)
    singles = [1 << i for i in range(len(frame))]
    bayes = np.zeros(shape + (size,))
    bayes[..., singles] = rng.dirichlet(np.ones(len(frame)), size=shape)
    cat = np.zeros(shape + (size,))
    np.put_along_axis(cat, rng.integers(1, size, size=shape)[..., None], 1.0, axis=-1)
    simple = np.zeros(shape + (size,))
    w = rng.uniform(0.1, 0.9, size=shape)
    np.put_along_axis(simple, rng.integers(1, size - 1, size=shape)[..., None], w[..., None], axis=-1)
    simple[..., -1] += 1.0 - w
    for k, alt in ((1, bayes), (2, cat), (3, simple)):
        out[kind == k] = alt[kind == k]
    return out


def safe_masses(frame, shape, rng):
    """As :func:`random_masses`, but never categorical (no total conflict possible)."""
    v = random_masses(frame, shape, rng)
    cat = v.max(axis=-1) >= 1.0
    v[cat] = 0.5 * v[cat]
    v[cat, -1] += 0.5
    return v


def build(frame, n, recursion_cls=TemporalRecursion, **kw):
    srcs = [FunctionSource(f"s{i}", frame, identity, vectorized=True, event_ndim=1) for i in range(n)]
    return Fusion(frame, srcs + [recursion_cls(frame=frame)], **kw)


def assert_same(a, b, rtol=1e-10, atol=1e-12):
    """Equal traces; decisions equal wherever the pignistic choice is not a tie (within rounding)."""
    assert a.allclose(b, rtol=rtol, atol=atol)
    np.testing.assert_allclose(a.sources["previous"].values, b.sources["previous"].values, rtol=rtol, atol=atol)
    betp = np.sort(b.fused.pignistic(on_total_conflict="nan"), axis=-1)
    clear = (betp[..., -1] - betp[..., -2] > 1e-9) | (b.decision == -1)
    np.testing.assert_array_equal(a.decision[clear], b.decision[clear])
    assert clear.mean() > 0.8


@pytest.mark.parametrize("lead", LEADS)
@pytest.mark.parametrize("frame", [F2, F3], ids=["binary", "three"])
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_closed_form_equals_loop_and_stream(lead, frame, seed, monkeypatch):
    rng = np.random.default_rng(seed)
    T, n = 150, 3
    xs = {f"s{i}": safe_masses(frame, lead + (T,), rng) for i in range(n)}
    mask = rng.random(lead + (T, n + 1)) < 0.3
    lengths = rng.integers(0, T + 1, size=lead)
    # blocks of 64 frames (the least) x lead: recursions carried over block edges
    monkeypatch.setattr(fusion_module, "_BLOCK", 1)
    fast = build(frame, n)
    assert fast_recursion(fast)
    got = fast.run(xs, dropout=mask, lengths=lengths)
    loop = build(frame, n, NoFastRecursion).run(xs, dropout=mask, lengths=lengths)
    assert_same(got, loop)
    assert_same(got, fast.run_streaming(xs, dropout=mask, lengths=lengths))
    # masked = left out, also in the closed form: padding frames are vacuous with K = 0
    pad = np.arange(T) >= lengths[..., None]
    np.testing.assert_array_equal(got.fused.values[pad], np.tile([0.0] * (frame.size - 1) + [1.0], (pad.sum(), 1)))
    np.testing.assert_array_equal(got.conflict[pad], 0.0)


@pytest.mark.parametrize("lead", [(), (4,)])
def test_long_windows_with_zero_commonalities(lead, monkeypatch):
    """Bayesian context (q(Ω) = 0) in most frames, the recursion rarely dropped: long windows."""
    rng = np.random.default_rng(7)
    T = 300
    srcs = [FunctionSource(f"s{i}", F2, identity, vectorized=True, event_ndim=1) for i in range(3)]
    xs = {f"s{i}": safe_masses(F2, lead + (T,), rng) for i in range(3)}
    mask = rng.random(lead + (T, 5)) < 0.05
    monkeypatch.setattr(fusion_module, "_BLOCK", 1)  # blocks of 64 frames
    fast = Fusion(F2, srcs + [TaskProgress(expected_length=100), TemporalRecursion()])
    loop = Fusion(F2, srcs + [TaskProgress(expected_length=100), NoFastRecursion()])
    assert_same(fast.run(xs, dropout=mask), loop.run(xs, dropout=mask), rtol=1e-9, atol=1e-12)


@pytest.mark.parametrize("eps", [1e-6, 1e-10])
def test_near_total_conflict_stays_exact(eps):
    """Two almost categorical, opposite sources: K = 1 - O(eps), the fused mass still exact."""
    T = 12
    a = np.tile([0.0, 1.0 - eps, 0.0, eps], (T, 1))
    b = np.tile([0.0, 0.0, 1.0 - eps, eps], (T, 1))
    b[::3] = a[::3]  # agreement now and then
    xs = {"s0": a, "s1": b}
    mask = np.zeros((T, 3), dtype=bool)
    mask[5, 2] = True
    fast = build(F2, 2).run(xs, dropout=mask)
    loop = build(F2, 2, NoFastRecursion).run(xs, dropout=mask)
    assert fast.conflict.max() > 1.0 - 10 * eps
    assert_same(fast, loop, rtol=1e-9, atol=1e-15)
    # 1 - K, the non-empty mass, to relative precision
    np.testing.assert_allclose(1.0 - fast.conflict, 1.0 - loop.conflict, rtol=1e-5)


def test_total_conflict_names_the_position_across_blocks(monkeypatch):
    T = 100
    rng = np.random.default_rng(3)
    xs = {"s0": safe_masses(F2, (2, T), rng), "s1": safe_masses(F2, (2, T), rng)}
    xs["s0"][1, 70] = [0.0, 1.0, 0.0, 0.0]
    xs["s1"][1, 70] = [0.0, 0.0, 1.0, 0.0]
    monkeypatch.setattr(fusion_module, "_BLOCK", 1)  # blocks of 64 frames: frame 70 is in the second
    with pytest.raises(ev.TotalConflictError, match="s0, s1, previous") as info:
        build(F2, 2).run(xs)
    # undefined from there on (the recursion carries it) until the recursion is dropped
    assert info.value.positions == tuple((1, t) for t in range(70, T))
    with pytest.raises(ev.TotalConflictError):
        build(F2, 2, NoFastRecursion).run(xs)
    # with one of the two out at that frame, it is fine in both
    mask = np.zeros((2, T, 3), dtype=bool)
    mask[1, 70, 1] = True
    assert_same(build(F2, 2).run(xs, dropout=mask), build(F2, 2, NoFastRecursion).run(xs, dropout=mask))


def test_staged_topology_with_the_recursion_at_the_output():
    """Sensors combined first, then with the recursion: the closed form, K over every source."""
    rng = np.random.default_rng(5)
    T = 30
    xs = {f"s{i}": safe_masses(F2, (2, T), rng) for i in range(3)}
    mask = rng.random((2, T, 4)) < 0.25
    topo = {"sensors": ("dempster", ["s0", "s1"]), "out": ("dempster", ["sensors", "s2", "previous"])}
    fast = build(F2, 3, topology=topo)
    assert fast_recursion(fast)
    got = fast.run(xs, dropout=mask)
    assert_same(got, build(F2, 3, NoFastRecursion, topology=topo).run(xs, dropout=mask))
    masses = [got.sources[s] for s in got.source_names]
    np.testing.assert_allclose(got.conflict, ev.conflict(masses), rtol=1e-10, atol=1e-12)


def test_initial_mass_and_chunks(monkeypatch):
    rng = np.random.default_rng(11)
    T = 140
    xs = {f"s{i}": safe_masses(F3, (T,), rng) for i in range(2)}
    mask = rng.random((T, 3)) < 0.2
    mask[70, 2] = False
    monkeypatch.setattr(fusion_module, "_BLOCK", 1)
    fusion = build(F3, 2)
    whole = fusion.run(xs, dropout=mask)
    first = fusion.run({k: v[:70] for k, v in xs.items()}, dropout=mask[:70])
    second = fusion.run({k: v[70:] for k, v in xs.items()}, dropout=mask[70:], offset=70, initial=first.fused[-1])
    np.testing.assert_allclose(second.fused.values, whole.fused.values[70:], rtol=1e-12, atol=1e-14)
    np.testing.assert_allclose(second.sources["previous"].values, whole.sources["previous"].values[70:],
                               rtol=1e-12, atol=1e-14)
    np.testing.assert_allclose(second.conflict, whole.conflict[70:], rtol=1e-12, atol=1e-14)


def test_trace_builds_the_recursions_mass_and_decision_on_demand():
    rng = np.random.default_rng(2)
    T = 9
    xs = {f"s{i}": safe_masses(F2, (T,), rng) for i in range(2)}
    mask = np.zeros((T, 3), dtype=bool)
    mask[4, 2] = True
    trace = build(F2, 2).run(xs, dropout=mask)
    assert list(trace.sources) == ["s0", "s1", "previous"] and len(trace.sources) == 3
    prev = trace.sources["previous"].values
    np.testing.assert_array_equal(prev[0], [0, 0, 0, 1.0])
    np.testing.assert_array_equal(prev[4], [0, 0, 0, 1.0])  # dropped: vacuous
    np.testing.assert_array_equal(prev[5:], trace.fused.values[4:-1])  # exact: a shifted copy
    assert trace.sources["previous"] is trace.sources["previous"]  # built once
    assert "'previous': Mass(" in repr(trace.sources)
    expected = (trace.fused.values[:, 2] > trace.fused.values[:, 1]).astype(int)
    np.testing.assert_array_equal(trace.decision, expected)  # exact: the same comparison of the same values
    back = pickle.loads(pickle.dumps(trace))
    assert back.allclose(trace, rtol=0, atol=0)
    np.testing.assert_array_equal(back.sources["previous"].values, prev)
    with pytest.raises(KeyError):
        trace.sources["nope"]


def test_threads_do_not_share_scratch_space():
    """The block workspace is per thread: concurrent runs of different shapes equal sequential ones."""
    rng = np.random.default_rng(4)
    jobs = []
    for lead, T, frame in [((), 400, F2), ((3,), 150, F2), ((), 200, F3), ((2,), 300, F2)]:
        xs = {f"s{i}": safe_masses(frame, lead + (T,), rng) for i in range(2)}
        mask = rng.random(lead + (T, 3)) < 0.2
        jobs.append((build(frame, 2), xs, mask))
    sequential = [f.run(xs, dropout=m) for f, xs, m in jobs]
    with ThreadPoolExecutor(4) as pool:
        concurrent = list(pool.map(lambda job: job[0].run(job[1], dropout=job[2]), jobs * 2))
    for i, trace in enumerate(concurrent):
        # exact by construction: the same job (same fusion, inputs and shapes) run twice; any
        # difference could only come from a shared workspace
        assert trace.allclose(sequential[i % len(jobs)], rtol=0, atol=0)
