"""The compiled binary-frame kernels (evidence._jit) equal the numpy routes they replace.

Every test runs the same call twice, once with the kernels (``MIN_ROWS``
lowered so that small batches use them) and once with them switched off
(``ENABLED = False``), and compares: Dempster's rule to a few ulp and the
conflict to a few ulp of 1 (the same sums, but the numpy route forms the
non-empty mass by a matmul, in BLAS's order: see :func:`assert_same_dempster`),
the conjunctive rule to one rounding, the fusion's recursions against the stream. Also: total conflict,
strided and read-only inputs, and that numba stays optional and lazy.
"""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import evidence as ev
import evidence.fusion as fusion_module
from context.recursion import TemporalRecursion
from context.task_progress import TaskProgress
from evidence import _jit
from evidence.sources import FunctionSource
from evidence.testing.strategies import masses

F2 = ev.Frame(["operating", "requesting"])
SHAPES = [(1,), (7,), (3, 5), (2, 3, 4)]


@pytest.fixture
def compiled(monkeypatch):
    """Kernels for batches of any size; yields a context manager that switches them off."""
    if not _jit.available():
        pytest.skip("numba is not importable here")
    monkeypatch.setattr(_jit, "MIN_ROWS", 1)

    class Off:
        def __enter__(self):
            monkeypatch.setattr(_jit, "ENABLED", False)

        def __exit__(self, *exc):
            monkeypatch.setattr(_jit, "ENABLED", True)

    return Off()


def two_routes(off, fn):
    got = fn()
    with off:
        ref = fn()
    return got, ref


def assert_same_dempster(got, ref, maxulp=8):
    """Dempster masses of the two routes: NaN at the same rows, else within ``maxulp`` ulp.

    Not bit for bit on every CPU: the kernels form ``s = (q(a) + q(b)) - q(Ω)`` in this order,
    the numpy route as ``q @ [1, 1, -1]``, a matmul summed in whatever order the BLAS (or numpy's
    own loop, for strided inputs) takes on that machine. Every other entry is a sum of at most two
    non-zero terms, exact in any order, and ``s >= max(q(a), q(b))`` has no cancellation, so
    ``x / s`` differs by a few ulp at most (one order vs another: < 3 ulp of s, plus the division).
    """
    got, ref = np.asarray(got), np.asarray(ref)
    np.testing.assert_array_equal(np.isnan(got), np.isnan(ref))
    ok = ~np.isnan(ref)
    np.testing.assert_array_max_ulp(got[ok], ref[ok], maxulp=maxulp)


def assert_same_conflict(got, ref):
    """K = 1 - s (or -log s) of the two routes: s as in :func:`assert_same_dempster`, so a few ulp of 1."""
    np.testing.assert_allclose(got, ref, rtol=0, atol=1e-15)


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(data=st.data(), shape=st.sampled_from(SHAPES), k=st.integers(2, 6))
def test_dempster_and_conflict_to_a_few_ulp(compiled, data, shape, k):
    ms = [data.draw(masses(F2, shape, max_focal=3)) for _ in range(k)]
    got, ref = two_routes(compiled, lambda: ev.combine(ms, on_total_conflict="nan").values)
    assert_same_dempster(got, ref)
    got, ref = two_routes(compiled, lambda: ev.conflict(ms))
    assert_same_conflict(got, ref)
    got, ref = two_routes(compiled, lambda: ev.weight_of_conflict(ms))
    assert_same_conflict(got, ref)


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(data=st.data(), shape=st.sampled_from(SHAPES), k=st.integers(2, 5),
       rule=st.sampled_from(["conjunctive", "yager"]))
def test_unnormalised_rules_to_one_rounding(compiled, data, shape, k, rule):
    ms = [data.draw(masses(F2, shape, normalized=False, max_focal=4)) for _ in range(k)]
    got, ref = two_routes(compiled, lambda: ev.combine(ms, rule=rule).values)
    np.testing.assert_allclose(got, ref, rtol=0, atol=4e-16 * k)
    assert got.shape == shape + (4,)


@pytest.mark.parametrize("k", [_jit.UNROLL, _jit.UNROLL + 1, 12])
@pytest.mark.parametrize("rule", ["dempster", "conjunctive"])
def test_many_masses_one_pass_or_mass_by_mass(compiled, k, rule, monkeypatch):
    """Up to UNROLL masses go in one pass, more mass by mass in blocks (BLOCK lowered: several)."""
    monkeypatch.setattr(_jit, "BLOCK", 64)
    rng = np.random.default_rng(k)
    ms = [ev.Mass(F2, np.concatenate([np.zeros((300, 1)), rng.dirichlet([2, 2, 1], size=300)], -1))
          for _ in range(k)]
    got, ref = two_routes(compiled, lambda: ev.combine(ms, rule=rule).values)
    np.testing.assert_allclose(got, ref, rtol=0, atol=1e-15)
    if rule == "dempster":
        assert_same_dempster(got, ref)
    got, ref = two_routes(compiled, lambda: ev.conflict(ms))
    assert_same_conflict(got, ref)


@pytest.mark.parametrize("on_total_conflict", ["raise", "nan"])
def test_total_conflict_same_positions_and_message(compiled, on_total_conflict):
    a = np.tile([0.0, 0.6, 0.1, 0.3], (4, 6, 1))
    b = np.tile([0.0, 0.2, 0.5, 0.3], (4, 6, 1))
    a[1, 2] = [0.0, 1.0, 0.0, 0.0]
    b[1, 2] = [0.0, 0.0, 1.0, 0.0]
    a[3, 5] = [0.0, 0.0, 1.0, 0.0]
    b[3, 5] = [0.0, 1.0, 0.0, 0.0]
    ms = [ev.Mass(F2, a), ev.Mass(F2, b)]

    def call():
        try:
            return ev.combine(ms, on_total_conflict=on_total_conflict, names=["myo", "epoc"]).values
        except ev.TotalConflictError as exc:
            return exc
    got, ref = two_routes(compiled, call)
    if on_total_conflict == "raise":
        assert isinstance(got, ev.TotalConflictError) and str(got) == str(ref)
        assert list(got.positions) == list(ref.positions) == [(1, 2), (3, 5)]
        assert "myo" in str(got) and "epoc" in str(got)
    else:
        assert_same_dempster(got, ref)
        assert np.isnan(got[1, 2]).all() and not np.isnan(got[0]).any()
        # exact: q(a) = q(b) = q(Ω) = 0 exactly at total conflict, so s = 0 and K = 1 on any route
        np.testing.assert_array_equal(ev.conflict(ms)[[1, 3], [2, 5]], 1.0)


def test_strided_and_read_only_inputs(compiled):
    rng = np.random.default_rng(0)
    base = rng.dirichlet(np.ones(3), size=(40, 30))
    full = np.concatenate([np.zeros((40, 30, 1)), base], axis=-1)
    strided = full[::2, 1::3]                       # not contiguous
    ro = np.array(full[:20, :10])
    ro.flags.writeable = False
    transposed = np.ascontiguousarray(full[:10, :20].transpose(1, 0, 2))  # (20, 10)
    ms = [ev.Mass(F2, strided), ev.Mass(F2, ro), ev.Mass(F2, transposed)]
    got, ref = two_routes(compiled, lambda: ev.combine(ms).values)
    assert_same_dempster(got, ref)
    assert got.flags.owndata and got.flags.c_contiguous
    assert ev.combine(ms).batch_shape == (20, 10)


def test_broadcasting_shapes_take_the_numpy_route(compiled):
    rng = np.random.default_rng(1)
    a = ev.Mass.bayesian(F2, rng.dirichlet([1, 1], size=(5, 1)))
    b = ev.Mass.simple(F2, "requesting", rng.uniform(0, 1, size=(1, 7)))
    got, ref = two_routes(compiled, lambda: ev.combine(a, b).values)
    np.testing.assert_array_equal(got, ref)  # exact: the kernels decline, so both calls are the numpy route
    assert got.shape == (5, 7, 4)


def test_agrees_with_the_reference_oracle(compiled):
    from evidence.testing import reference as ref
    rng = np.random.default_rng(2)
    ms = [ev.Mass(F2, np.concatenate([np.zeros((9, 1)), rng.dirichlet([1, 1, 1], size=9)], -1)) for _ in range(4)]
    got = ev.combine(ms)
    for i in range(9):
        want = ref.to_mass(F2, ref.dempster([ref.from_mass(m[i]) for m in ms]))
        np.testing.assert_allclose(got[i].values, want.values, rtol=1e-12, atol=1e-15)


# ---------------------------------------------------------------------------
# the fusion's recursions
# ---------------------------------------------------------------------------
def identity(values):
    return values


def safe(shape, rng):
    v = rng.dirichlet(np.ones(3), size=shape)
    v = np.concatenate([np.zeros(shape + (1,)), v], axis=-1)
    kind = rng.integers(0, 3, size=shape)
    v[kind == 1] = [0.0, 0.3, 0.7, 0.0]             # Bayesian: q(Ω) = 0
    v[kind == 2] = [0.0, 0.0, 0.4, 0.6]             # simple support
    return v


@pytest.mark.parametrize("lead", [(), (3,), (2, 3)])
@pytest.mark.parametrize("reliability", [1.0, 0.7])
@pytest.mark.parametrize("block", [1, None], ids=["blocks-of-64", "one-block"])
def test_recursion_kernel_equals_the_stream_and_the_numpy_route(compiled, lead, reliability, block, monkeypatch):
    rng = np.random.default_rng(11)
    T, n = 150, 3
    xs = {f"s{i}": safe(lead + (T,), rng) for i in range(n)}
    mask = rng.random(lead + (T, n + 2)) < 0.25
    lengths = rng.integers(0, T + 1, size=lead)
    if block:
        monkeypatch.setattr(fusion_module, "_BLOCK", block)
    srcs = [FunctionSource(f"s{i}", F2, identity, vectorized=True, event_ndim=1) for i in range(n)]
    fusion = ev.Fusion(F2, srcs + [TaskProgress(), TemporalRecursion(reliability=reliability)])
    got, ref = two_routes(compiled, lambda: fusion.run(xs, dropout=mask, lengths=lengths))
    stream = fusion.run_streaming(xs, dropout=mask, lengths=lengths)
    # the kernel is the stream's own arithmetic: equal to rounding (the numpy routes sum logs or scan)
    assert got.allclose(stream, rtol=1e-14, atol=1e-15)
    assert got.allclose(ref, rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(got.sources["previous"].values, stream.sources["previous"].values, atol=1e-15)
    pad = np.arange(T) >= lengths[..., None]
    np.testing.assert_array_equal(got.fused.values[pad], np.tile([0.0, 0.0, 0.0, 1.0], (int(pad.sum()), 1)))
    np.testing.assert_array_equal(got.conflict[pad], 0.0)


@pytest.mark.parametrize("reliability", [1.0, 0.5])
def test_recursion_kernel_total_conflict_names_the_positions(compiled, reliability):
    T = 30
    rng = np.random.default_rng(3)
    xs = {"s0": safe((2, T), rng), "s1": safe((2, T), rng)}
    xs["s0"][1, 20] = [0.0, 1.0, 0.0, 0.0]
    xs["s1"][1, 20] = [0.0, 0.0, 1.0, 0.0]
    srcs = [FunctionSource(f"s{i}", F2, identity, vectorized=True, event_ndim=1) for i in range(2)]
    fusion = ev.Fusion(F2, srcs + [TemporalRecursion(reliability=reliability)])

    def call():
        with pytest.raises(ev.TotalConflictError) as info:
            fusion.run(xs)
        return info.value
    got, ref = two_routes(compiled, call)
    assert got.positions[0] == ref.positions[0] == (1, 20)
    assert str(got).split(" at ")[0] == str(ref).split(" at ")[0]


def test_initial_mass_continues_the_recursion_across_chunks(compiled):
    rng = np.random.default_rng(5)
    T = 80
    xs = {"s0": safe((T,), rng), "s1": safe((T,), rng)}
    srcs = [FunctionSource(f"s{i}", F2, identity, vectorized=True, event_ndim=1) for i in range(2)]
    for rel in (1.0, 0.8):
        fusion = ev.Fusion(F2, srcs + [TemporalRecursion(reliability=rel)])
        whole = fusion.run(xs)
        first = fusion.run({k: v[:50] for k, v in xs.items()})
        rest = fusion.run({k: v[50:] for k, v in xs.items()}, initial=first.fused[-1], offset=50)
        np.testing.assert_allclose(rest.fused.values, whole.fused.values[50:], atol=1e-15)
        np.testing.assert_allclose(rest.conflict, whole.conflict[50:], atol=1e-15)


@pytest.mark.parametrize("topology", [None, {"sensors": ("dempster", ["s0", "s1"]),
                                               "out": ("dempster", ["sensors", "s2", "context"])}],
                         ids=["one-node", "staged"])
@pytest.mark.parametrize("lead", [(), (4,)])
def test_fusion_without_recursion_both_routes(compiled, topology, lead):
    rng = np.random.default_rng(13)
    T = 90
    xs = {f"s{i}": safe(lead + (T,), rng) for i in range(3)}
    mask = rng.random(lead + (T, 4)) < 0.3
    srcs = [FunctionSource(f"s{i}", F2, identity, vectorized=True, event_ndim=1) for i in range(3)]
    fusion = ev.Fusion(F2, srcs + [TaskProgress(expected_length=30)], topology=topology)
    got, ref = two_routes(compiled, lambda: fusion.run(xs, dropout=mask))
    assert got.allclose(ref, rtol=1e-14, atol=1e-15)
    assert got.allclose(fusion.run_streaming(xs, dropout=mask), rtol=1e-13, atol=1e-15)
    np.testing.assert_allclose(got.conflict, ev.conflict([got.sources[s] for s in got.source_names]), atol=1e-15)
    # total conflict in a node: same error on both routes
    xs["s0"][(0,) * len(lead) + (40,)] = [0.0, 1.0, 0.0, 0.0]
    xs["s1"][(0,) * len(lead) + (40,)] = [0.0, 0.0, 1.0, 0.0]

    def call():
        with pytest.raises(ev.TotalConflictError) as info:
            fusion.run(xs)
        return info.value
    got, ref = two_routes(compiled, call)
    assert str(got) == str(ref) and list(got.positions) == [(0,) * len(lead) + (40,)]


# ---------------------------------------------------------------------------
# optional and lazy
# ---------------------------------------------------------------------------
def test_numba_missing_falls_back_to_numpy(monkeypatch):
    monkeypatch.setattr(_jit, "_kernels", None)
    monkeypatch.setattr(_jit, "ENABLED", True)
    monkeypatch.setattr(_jit, "MIN_ROWS", 1)
    monkeypatch.setitem(sys.modules, "numba", None)        # import numba -> ImportError
    ms = [ev.Mass.bayesian(F2, [[0.3, 0.7]] * 3), ev.Mass.simple(F2, "requesting", [0.5, 0.2, 0.9])]
    out = ev.combine(ms).values
    assert not _jit.available() and _jit.ENABLED is False
    assert _jit.binary_combine([m.values for m in ms], True) is None
    # Bayesian (0.3, 0.7) with a simple support s for "requesting": m(requesting) = 0.7 / (1 - 0.3 s)
    s = np.array([0.5, 0.2, 0.9])
    np.testing.assert_allclose(out[:, 2], 0.7 / (1.0 - 0.3 * s), rtol=1e-15)


@pytest.mark.parametrize("env, expect", [("0", "False"), ("1", "True")])
def test_switch_and_lazy_import(env, expect):
    code = ("import sys, numpy as np, evidence as ev\n"
            "assert 'numba' not in sys.modules, 'import evidence loaded numba'\n"
            "f = ev.Frame(['a', 'b'])\n"
            "ev.combine(ev.Mass.bayesian(f, [0.4, 0.6]), ev.Mass.bayesian(f, [0.5, 0.5]))\n"
            "assert 'numba' not in sys.modules, 'a single frame loaded numba'\n"
            "m = ev.Mass.bayesian(f, np.tile([0.4, 0.6], (5000, 1)))\n"
            "ev.combine(m, m)\n"
            "from evidence import _jit\n"
            "print(_jit.available())\n")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300,
                         env={**__import__("os").environ, "EVIDENCE_JIT": env})
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == expect


def test_first_use_from_many_threads_at_once():
    """The first calls of a process, from four threads together, all get the kernels and the same answer."""
    code = ("import numpy as np, evidence as ev\n"
            "from concurrent.futures import ThreadPoolExecutor\n"
            "from evidence import _jit\n"
            "f = ev.Frame(['a', 'b'])\n"
            "rng = np.random.default_rng(0)\n"
            "ms = [ev.Mass(f, np.concatenate([np.zeros((5000, 1)), rng.dirichlet([1, 1, 1], 5000)], -1))"
            " for _ in range(3)]\n"
            "with ThreadPoolExecutor(4) as pool:\n"
            "    outs = list(pool.map(lambda _: ev.combine(ms).values, range(4)))\n"
            "assert _jit.available()\n"
            "_jit.ENABLED = False\n"
            "ref = ev.combine(ms).values\n"
            # the threads' results bit for bit alike (the same kernel on the same rows); the numpy
            # route's s = q @ [1, 1, -1] is summed in BLAS's order, so to a few ulp (as above)
            "assert all(np.array_equal(o, outs[0]) for o in outs)\n"
            "np.testing.assert_array_max_ulp(outs[0], ref, maxulp=8)\n"
            "print('ok')\n")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "ok"


@pytest.mark.parametrize("kernels", [True, False], ids=["compiled", "numpy-blocked"])
def test_large_batch_total_conflict_is_found_on_both_blocked_routes(kernels, monkeypatch):
    """Past 2 x BINARY_BLOCK rows the numpy route is blocked too; each reports its own total conflict."""
    from evidence._rules import BINARY_BLOCK
    monkeypatch.setattr(_jit, "ENABLED", kernels and _jit.available())
    rows = 2 * BINARY_BLOCK + 123
    a = np.tile([0.0, 0.6, 0.1, 0.3], (rows, 1))
    b = np.tile([0.0, 0.2, 0.5, 0.3], (rows, 1))
    a[rows - 5], b[rows - 5] = [0.0, 1.0, 0.0, 0.0], [0.0, 0.0, 1.0, 0.0]
    ms = [ev.Mass(F2, a), ev.Mass(F2, b)]
    with pytest.raises(ev.TotalConflictError) as info:
        ev.combine(ms, names=["myo", "epoc"])
    assert list(info.value.positions) == [(rows - 5,)]
    out = ev.combine(ms, on_total_conflict="nan").values
    assert np.isnan(out[rows - 5]).all() and not np.isnan(np.delete(out, rows - 5, axis=0)).any()
    clean = [ev.Mass(F2, np.delete(a, rows - 5, axis=0)), ev.Mass(F2, np.delete(b, rows - 5, axis=0))]
    np.testing.assert_allclose(ev.combine(clean).values, out[np.arange(rows) != rows - 5], atol=1e-15)
