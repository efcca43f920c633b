"""evidence.calibration: contextual discounting and the fitted fusion calibrator.

The calibrator is checked against the core's own primitives (contextual_discount
or Mass.discount, then Dempster's rule by evidence.combine), its gradient against
finite differences, and its fitted behaviour on synthetic sources whose
reliability is known.
"""

from __future__ import annotations

import itertools
import json
import math

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

import evidence as ev
from evidence import Frame, Mass
from evidence.calibration import (
    PER_CLASS_LIMIT,
    RELIABILITY_MARGIN,
    FusionCalibrator,
    _BinaryContextual,
    _DenseContextual,
    contextual_discount,
)
from evidence.exceptions import InvalidMassError, NotFittedError
from evidence.testing import strategies as evs

BIN = Frame(["operating", "requesting"])
TRI = Frame(["a", "b", "c"])


# ---------------------------------------------------------------------------
# contextual discounting
# ---------------------------------------------------------------------------
@st.composite
def mass_and_reliability(draw, normalized=True, batch=evs.batch_shapes()):
    m = draw(evs.masses(batch_shape=batch, normalized=normalized, max_size=4))
    n = len(m.frame)
    r = draw(st.lists(st.floats(0.0, 1.0), min_size=n, max_size=n))
    return m, np.asarray(r)


@given(evs.masses(batch_shape=evs.batch_shapes(), normalized=False))
def test_reliability_one_keeps_the_mass(m):
    out = contextual_discount(m, np.ones(len(m.frame)))
    assert out.batch_shape == m.batch_shape
    assert out.allclose(m, atol=1e-12)


@given(evs.masses(batch_shape=evs.batch_shapes(), normalized=False))
def test_reliability_zero_gives_the_vacuous_mass(m):
    out = contextual_discount(m, 0.0)
    assert out.allclose(Mass.vacuous(m.frame, m.batch_shape), atol=1e-12)


@given(evs.masses(frame=st.sampled_from([Frame(["x"]), BIN]), batch_shape=evs.batch_shapes()),
       st.floats(0.0, 1.0))
def test_equal_reliabilities_are_classical_discounting_on_a_binary_frame(m, r):
    assert contextual_discount(m, r).allclose(m.discount(r), atol=1e-12)
    assert contextual_discount(m, [r] * len(m.frame)).allclose(m.discount(r), atol=1e-12)


@given(evs.masses(batch_shape=evs.batch_shapes(), normalized=False), st.floats(0.0, 1.0))
def test_the_context_omega_is_classical_discounting_on_any_frame(m, r):
    out = contextual_discount(m, [r], contexts=[m.frame])
    assert out.allclose(m.discount(r), atol=1e-12)


def test_equal_singleton_reliabilities_differ_from_classical_on_three_hypotheses():
    # b'(A) = r^(n-|A|) b(A): part of {a} goes to {a, b} and {a, c}, not all to Ω
    m = Mass.categorical(TRI, "a")
    out = contextual_discount(m, 0.5)
    assert out.to_dict() == pytest.approx({frozenset("a"): 0.25, frozenset("ab"): 0.25,
                                           frozenset("ac"): 0.25, frozenset("abc"): 0.25})
    assert not out.allclose(m.discount(0.5))


@given(mass_and_reliability(normalized=False))
def test_singleton_plausibility_formula(case):
    m, r = case
    out = contextual_discount(m, r)
    for k, h in enumerate(m.frame):
        np.testing.assert_allclose(out.plausibility(h), 1.0 - r[k] * (1.0 - m.plausibility(h)), atol=1e-12)


@given(mass_and_reliability(normalized=False, batch=st.just(())))
def test_it_is_the_disjunctive_combination_with_the_context_masses(case):
    m, r = case
    f = m.frame
    parts = [Mass.from_dict(f, {(): r[k], h: 1.0 - r[k]}) if 0 < r[k] < 1 else
             Mass.categorical(f, () if r[k] == 1 else h) for k, h in enumerate(f)]
    expected = ev.combine([m, *parts], rule="disjunctive")
    assert contextual_discount(m, r).allclose(expected, atol=1e-12)


def test_contexts_of_a_partition_are_the_disjunction_with_their_masses():
    f = Frame(["a", "b", "c", "d"])
    m = Mass.from_dict(f, {"a": 0.3, ("b", "c"): 0.4, "d": 0.1, f: 0.2})
    ctx, r = [("a", "b"), ("c", "d")], [0.7, 0.4]
    parts = [Mass.from_dict(f, {(): r[i], c: 1 - r[i]}) for i, c in enumerate(ctx)]
    expected = ev.combine([m, *parts], rule="disjunctive")
    assert contextual_discount(m, r, contexts=ctx).allclose(expected, atol=1e-12)


@pytest.mark.parametrize("mass_batch, rel_shape, out_batch", [
    ((), (3,), ()),
    ((5,), (3,), (5,)),
    ((5,), (5, 3), (5,)),
    ((2, 5), (5, 3), (2, 5)),
    ((2, 1), (1, 4, 3), (2, 4)),
    ((), (4, 3), (4,)),
])
def test_batch_shapes_broadcast_and_the_result_is_a_valid_mass(mass_batch, rel_shape, out_batch):
    rng = np.random.default_rng(0)
    m = Mass(TRI, rng.dirichlet(np.ones(8), size=mass_batch) if mass_batch else rng.dirichlet(np.ones(8)))
    r = rng.uniform(size=rel_shape)
    out = contextual_discount(m, r)
    assert out.batch_shape == out_batch
    Mass(TRI, out.values)                        # validates: non-negative, sums to 1
    # position by position, the same as discounting each mass alone
    mb = np.broadcast_to(m.values, out_batch + (8,))
    rb = np.broadcast_to(r, out_batch + (3,))
    for idx in np.ndindex(*out_batch):
        one = contextual_discount(Mass(TRI, mb[idx]), rb[idx])
        np.testing.assert_allclose(out.values[idx], one.values, atol=1e-14)


@pytest.mark.parametrize("bad, match", [
    (-0.1, r"'reliability' parameter of contextual_discount must lie in \[0, 1\].*Got -0.1"),
    ([0.5, 1.5, 0.2], r"must lie in \[0, 1\].*Got 1.5 at index \(1,\)"),
    ([0.5, np.nan, 0.2], r"must lie in \[0, 1\].*Got nan"),
    ([0.5, 0.5], r"must broadcast to batch_shape \+ \(3,\) = \(3, 3\).*Got shape \(2,\)"),
])
def test_contextual_discount_errors_name_parameter_expected_and_got(bad, match):
    m = Mass.vacuous(TRI, (3,))
    with pytest.raises(ValueError, match=match):
        contextual_discount(m, bad)


def test_contextual_discount_rejects_other_inputs():
    with pytest.raises(TypeError, match="'mass' parameter of contextual_discount must be an evidence.Mass"):
        contextual_discount(np.ones(4), 0.5)
    with pytest.raises(ValueError, match="'contexts' .* non-empty subsets. Got ∅ at position 1"):
        contextual_discount(Mass.vacuous(TRI), [1.0, 1.0], contexts=["a", ()])
    with pytest.raises(TypeError, match="'contexts' .* single string 'a'"):
        contextual_discount(Mass.vacuous(TRI), [1.0], contexts="a")


def test_exported_from_evidence():
    assert ev.contextual_discount is contextual_discount
    assert ev.FusionCalibrator is FusionCalibrator


# ---------------------------------------------------------------------------
# synthetic data for the calibrator
# ---------------------------------------------------------------------------
def simple(frame, label, support):
    """(..., 2**n) masses: `support` on the singleton `label`, the rest on Ω."""
    v = np.zeros(np.shape(label) + (frame.size,))
    np.put_along_axis(v, (1 << np.asarray(label))[..., None], np.asarray(support)[..., None], -1)
    v[..., -1] += 1.0 - np.asarray(support)
    return v


def random_masses(rng, shape, n, normalized=True):
    v = rng.dirichlet(np.full(1 << n, 0.6), size=shape)
    if normalized:
        v[..., 0] = 0.0
        v /= v.sum(-1, keepdims=True)
    return v


def informative_and_noise(N=200, T=20, seed=0):
    """Source 0 always says the truth (support 0.6); source 1 is a random Bayesian mass."""
    rng = np.random.default_rng(seed)
    y = rng.integers(0, 2, N)
    good = simple(BIN, np.repeat(y[:, None], T, 1), np.full((N, T), 0.6))
    p = rng.uniform(size=(N, T))
    noise = np.stack([0 * p, p, 1 - p, 0 * p], axis=-1)
    values = np.stack([good, noise], axis=2)
    lengths = rng.integers(T // 2, T + 1, N)
    at = np.stack([[0, (l - 1) // 2, l - 1] for l in lengths])
    return values, y, lengths, at


def small_problem(n, seed, N=8, T=6, S=3, normalized=False):
    rng = np.random.default_rng(seed)
    values = random_masses(rng, (N, T, S), n, normalized)
    y = rng.integers(0, n, N)
    lengths = rng.integers(1, T + 1, N)
    at = np.stack([rng.integers(0, l, 3) for l in lengths])
    return values, y, lengths, at


CONFIGS = list(itertools.product([2, 3], [True, False], [True, False], [True, False]))


# ---------------------------------------------------------------------------
# the model is what it says
# ---------------------------------------------------------------------------
@pytest.mark.parametrize("n, per_class, time_dependent, recursion", CONFIGS)
def test_gradient_matches_finite_differences(n, per_class, time_dependent, recursion):
    values, y, lengths, at = small_problem(n, seed=n + 2 * per_class + 4 * recursion)
    frame = Frame([f"h{i}" for i in range(n)])
    cal = FusionCalibrator(frame, per_class=per_class, time_dependent=time_dependent,
                           recursion=recursion, t_ref=3.0, l2=1e-3)
    problem = cal._problem(values, y, lengths, at)
    theta = problem.theta0 + np.random.default_rng(1).normal(size=problem.theta0.shape)
    _, grad = problem.value_and_grad(theta)
    h = 1e-6
    num = np.array([(problem.value_and_grad(theta + h * e)[0]
                     - problem.value_and_grad(theta - h * e)[0]) / (2 * h)
                    for e in np.eye(theta.size)])
    np.testing.assert_allclose(grad, num, atol=1e-8, rtol=1e-6)


def reference_fusion(cal, values, lengths):
    """The fitted model rebuilt from the core: discount each source, Dempster, recursion."""
    frame = cal.frame
    N, T = values.shape[:2]
    out = np.zeros((N, T, frame.size))
    K = np.zeros((N, T))
    out[..., -1] = 1.0
    rho = cal.recursion_reliability_
    for j in range(N):
        prev = None
        for i in range(lengths[j]):
            beta = cal.reliabilities(i + 1)
            masses = [contextual_discount(Mass(frame, values[j, i, s]), beta[s]) if cal.per_class
                      else Mass(frame, values[j, i, s]).discount(beta[s, 0])
                      for s in range(values.shape[2])]
            if cal.recursion and prev is not None:
                masses.append(prev.discount(rho))
            prev = ev.combine(masses)
            out[j, i] = prev.values
            K[j, i] = ev.conflict(masses)
    return out, K


@pytest.mark.parametrize("n, per_class, time_dependent, recursion",
                         [c for c in CONFIGS if c[2]] + [(2, True, False, True)])
def test_transform_is_discounting_then_dempster_as_the_core_does_it(n, per_class, time_dependent,
                                                                    recursion):
    values, y, lengths, at = small_problem(n, seed=7 + n, N=5, T=5, normalized=True)
    lengths[0] = 5
    frame = Frame([f"h{i}" for i in range(n)])
    cal = FusionCalibrator(frame, per_class=per_class, time_dependent=time_dependent,
                           recursion=recursion).fit(values, y, lengths, at)
    fused, K = cal.transform(values, lengths)
    ref, ref_K = reference_fusion(cal, values, lengths)
    np.testing.assert_allclose(fused, ref, atol=1e-12)
    np.testing.assert_allclose(K, ref_K, atol=1e-12)


@pytest.mark.parametrize("recursion", [False, True])
def test_fitted_nll_is_the_nll_of_the_transform_output(recursion):
    values, y, lengths, at = informative_and_noise(N=60, T=12)
    cal = FusionCalibrator(BIN, recursion=recursion).fit(values, y, lengths, at)
    fused, _ = cal.transform(values, lengths)
    rows = np.arange(len(y))[:, None]
    p = Mass(BIN, fused[rows, at]).pignistic()                    # (N, P, n)
    p_true = np.take_along_axis(p, np.broadcast_to(y[:, None, None], at.shape + (1,)), -1)[..., 0]
    nll = -np.log(1e-6 + (1 - 1e-6) * p_true).mean()
    assert cal.data_nll_ == pytest.approx(nll, abs=1e-9)
    theta = cal._pack(cal.weights_, cal.recursion_weight_)
    theta0 = cal._theta_init(values.shape[2])
    assert cal.nll_ == pytest.approx(nll + cal.l2 * np.sum((theta - theta0) ** 2), abs=1e-9)


def test_dense_kernel_equals_the_written_out_binary_kernel():
    rng = np.random.default_rng(3)
    v = rng.dirichlet(np.ones(4), size=(5, 4, 3))                  # (N, L, S, 4), m(∅) > 0
    beta = rng.uniform(size=(4, 2, 3, 1))                          # (L, C, S, 1)
    a, b = _BinaryContextual(), _DenseContextual(2)
    da, db = a.prepare(v), b.prepare(v)
    np.testing.assert_allclose(a.q(da, beta), b.q(db, beta), atol=1e-15)
    g = rng.normal(size=(4, 3, 3, 5))
    np.testing.assert_allclose(a.vjp(da, beta, g), b.vjp(db, beta, g), atol=1e-14)


# ---------------------------------------------------------------------------
# what the fit learns
# ---------------------------------------------------------------------------
@pytest.mark.parametrize("per_class, recursion", [(True, False), (False, False), (True, True)])
def test_informative_source_trusted_noise_source_not(per_class, recursion):
    values, y, lengths, at = informative_and_noise()
    cal = FusionCalibrator(BIN, per_class=per_class, recursion=recursion,
                           time_dependent=False).fit(values, y, lengths, at)
    beta = cal.reliabilities(10)
    assert beta[0].min() > 0.95, beta
    assert beta[1].max() < 0.2, beta
    assert cal.converged_, cal.message_


def test_fitted_reliabilities_lie_in_the_unit_interval():
    # an always-right source and a dogmatic always-wrong one push the weights to the
    # extremes (without penalty)
    rng = np.random.default_rng(5)
    N, T = 100, 10
    y = rng.integers(0, 2, N)
    right = simple(BIN, np.repeat(y[:, None], T, 1), np.full((N, T), 0.7))
    wrong = simple(BIN, np.repeat(1 - y[:, None], T, 1), np.ones((N, T)))
    values = np.stack([right, wrong, random_masses(rng, (N, T), 2)], axis=2)
    lengths = np.full(N, T)
    at = np.tile(np.arange(T), (N, 1))
    for per_class, recursion in [(True, False), (False, True)]:
        cal = FusionCalibrator(BIN, per_class=per_class, recursion=recursion,
                               l2=0.0).fit(values, y, lengths, at)
        beta = cal.reliabilities(np.arange(1, 1000))       # extrapolated far beyond T too
        assert np.all(beta >= 0) and np.all(beta <= 1 - RELIABILITY_MARGIN)
        seen = beta[:T]
        assert seen[:, 0].min() > 0.9 and seen[:, 1].max() < 0.1, seen
        fused, K = cal.transform(values, lengths)
        assert np.all(np.isfinite(fused)) and np.all((K >= 0) & (K < 1))
        if recursion:
            assert 0 <= cal.recursion_reliability_ <= 1 - RELIABILITY_MARGIN


@pytest.mark.parametrize("per_class, recursion", [(True, False), (False, True)])
def test_a_vacuous_source_never_raises_the_fitted_nll(per_class, recursion):
    values, y, lengths, at = informative_and_noise(N=120, T=15)
    cal = FusionCalibrator(BIN, per_class=per_class, recursion=recursion).fit(values, y, lengths, at)
    vac = np.zeros(values.shape[:2] + (1, 4))
    vac[..., 3] = 1.0
    for where in (0, 2):                                    # first or last source
        more = np.concatenate([vac, values] if where == 0 else [values, vac], axis=2)
        cal2 = FusionCalibrator(BIN, per_class=per_class, recursion=recursion).fit(
            more, y, lengths, at)
        assert cal2.nll_ <= cal.nll_ + 1e-6
        assert cal2.nll_ == pytest.approx(cal.nll_, abs=1e-6)
        # nothing to learn from it: its weights stay where they started
        start = cal2._theta_init(3)[:cal2.weights_[where].size]
        np.testing.assert_allclose(cal2.weights_[where].ravel(), start, atol=1e-9)


def test_a_source_informative_only_late_gains_reliability_with_frames_seen():
    rng = np.random.default_rng(11)
    N, T = 200, 30
    y = rng.integers(0, 2, N)
    t = np.arange(T)[None, :]
    # right with probability 0.5 for the first 5 frames, then 0.95; always confident
    right = rng.uniform(size=(N, T)) < np.where(t < 5, 0.5, 0.95)
    late = simple(BIN, np.where(right, y[:, None], 1 - y[:, None]), np.full((N, T), 0.9))
    steady = simple(BIN, np.repeat(y[:, None], T, 1), np.full((N, T), 0.3))
    values = np.stack([late, steady], axis=2)
    lengths = np.full(N, T)
    at = np.tile(np.arange(T), (N, 1))
    cal = FusionCalibrator(BIN, t_ref=10.0).fit(values, y, lengths, at)
    beta = cal.reliabilities(np.array([1, 3, 20]))[:, 0]
    assert beta[0].max() < beta[2].min() - 0.3, beta
    assert cal.t_ref_ == 10.0


def test_recursion_learns_a_memory_when_evidence_comes_and_goes():
    # one constant label per row, the source drops out (vacuous) 70 % of the frames
    rng = np.random.default_rng(2)
    N, T = 150, 20
    y = rng.integers(0, 2, N)
    support = np.where(rng.uniform(size=(N, T)) < 0.3, 0.5, 0.0)
    values = simple(BIN, np.repeat(y[:, None], T, 1), support)[:, :, None]
    lengths = np.full(N, T)
    at = np.tile([5, 10, 19], (N, 1))
    plain = FusionCalibrator(BIN, time_dependent=False).fit(values, y, lengths, at)
    rec = FusionCalibrator(BIN, time_dependent=False, recursion=True).fit(values, y, lengths, at)
    assert rec.data_nll_ < plain.data_nll_ - 0.1
    assert rec.half_life_ > 5
    assert rec.half_life_ == pytest.approx(math.log(0.5) / math.log(rec.recursion_reliability_))
    assert plain.half_life_ is None and plain.recursion_reliability_ is None


# ---------------------------------------------------------------------------
# causality, streaming, padding, total conflict
# ---------------------------------------------------------------------------
@pytest.fixture(scope="module")
def fitted():
    values, y, lengths, at = informative_and_noise(N=40, T=12, seed=4)
    rng = np.random.default_rng(9)
    values = np.concatenate([values, random_masses(rng, values.shape[:2] + (1,), 2)], axis=2)
    cal = FusionCalibrator(BIN, recursion=True, sources=["good", "noise", "random"]).fit(
        values, y, lengths, at)
    return cal, values, y, lengths, at


@pytest.mark.parametrize("i", [0, 3, 10])
def test_the_fitted_model_is_causal(fitted, i):
    cal, values, _, _, _ = fitted
    fused, K = cal.transform(values)
    changed = values.copy()
    rng = np.random.default_rng(i)
    changed[:, i + 1:] = random_masses(rng, changed[:, i + 1:].shape[:-1], 2)
    fused2, K2 = cal.transform(changed)
    # exact by construction: the same transform on the same shapes (only values after frame i
    # differ), so frames 0..i go through the very same operations in the same order
    np.testing.assert_array_equal(fused2[:, :i + 1], fused[:, :i + 1])
    np.testing.assert_array_equal(K2[:, :i + 1], K[:, :i + 1])
    assert not np.allclose(fused2[:, i + 1:], fused[:, i + 1:])


def test_step_equals_transform(fitted):
    cal, values, _, _, _ = fitted
    fused, K = cal.transform(values)
    cal.reset()
    steps = [cal.step(values[:, i], return_conflict=True) for i in range(values.shape[1])]
    np.testing.assert_allclose(np.stack([s[0] for s in steps], 1), fused, rtol=1e-13, atol=1e-15)
    np.testing.assert_allclose(np.stack([s[1] for s in steps], 1), K, rtol=1e-13, atol=1e-15)
    # t = 0 starts the streams afresh, here with one row only
    first = cal.step(values[:1, 0], 0)
    np.testing.assert_allclose(first, fused[:1, 0], rtol=1e-13, atol=1e-15)


def test_step_without_its_previous_frame_is_refused(fitted):
    cal = fitted[0]
    values = fitted[1]
    cal.reset()
    with pytest.raises(ValueError, match=r"'t' parameter of FusionCalibrator.step must follow "
                                         r"the frames already stepped.*Expected frame 0 first. Got t = 3"):
        cal.step(values[:, 3], 3)
    cal.step(values[:, 0], 0)
    with pytest.raises(ValueError, match="Expected frame 1. Got t = 2"):
        cal.step(values[:, 2], 2)
    with pytest.raises(ValueError, match="must hold the 40 streams"):
        cal.step(values[:3, 1], 1)
    cal.reset()


def test_frames_after_the_length_are_ignored_and_come_out_vacuous(fitted):
    cal, values, y, lengths, at = fitted
    padded = values.copy()
    valid = np.arange(values.shape[1])[None, :] < lengths[:, None]
    padded[~valid] = np.nan
    fused, K = cal.transform(padded, lengths)
    assert np.all(fused[~valid] == [0, 0, 0, 1]) and np.all(K[~valid] == 0)
    full, fullK = cal.transform(values)
    # exact by construction: the same shapes through the same code; the padding (after every
    # valid frame of its row) is replaced before the arithmetic and the model is causal
    np.testing.assert_array_equal(fused[valid], full[valid])
    refit = FusionCalibrator(BIN, recursion=True, sources=cal.sources).fit(padded, y, lengths, at)
    np.testing.assert_array_equal(refit.weights_, cal.weights_)     # the same objective, same shapes


def test_total_conflict_by_underflow_is_the_vacuous_mass_with_k_one():
    # 60 dogmatic sources for each hypothesis at reliability 1 - 1e-6: every fused
    # commonality underflows to 0 in float64 (K = 1 numerically)
    S = 120
    cal = FusionCalibrator(BIN, per_class=False, time_dependent=False, recursion=True)
    d = cal.__class__.from_dict({**_fitted_dict(cal, S), "weights": [[[40.0]]] * S})
    values = np.zeros((1, 3, S, 4))
    values[0, :, :60, 1] = 1.0
    values[0, :, 60:, 2] = 1.0
    values[0, 2] = [0, 0, 0, 1]                                   # all sources drop out
    fused, K = d.transform(values)
    assert np.all(np.isfinite(fused))
    np.testing.assert_array_equal(fused[0, :2], [[0, 0, 0, 1]] * 2)
    np.testing.assert_array_equal(K[0], [1.0, 1.0, 0.0])
    # two contradicting dogmatic sources stay defined: K < 1, no NaN
    two = FusionCalibrator.from_dict({**_fitted_dict(cal, 2), "weights": [[[40.0]]] * 2})
    fused, K = two.transform(values[:, :, 59:61])
    assert np.all(np.isfinite(fused)) and np.all(K[0, :2] < 1)
    np.testing.assert_allclose(fused[0, :2, 1:3], 0.5, atol=1e-6)


def _fitted_dict(cal, S):
    return {"format": "evidence.FusionCalibrator/1", "frame": list(cal.frame),
            "params": cal.get_params(), "source_names": [f"s{i}" for i in range(S)],
            "t_ref": 10.0, "weights": [[[0.0]]] * S,
            "recursion_weight": 0.0 if cal.recursion else None, "nll": 0.0, "data_nll": 0.0,
            "n_iter": 0, "converged": True, "message": ""}


# ---------------------------------------------------------------------------
# state: files, determinism
# ---------------------------------------------------------------------------
def test_to_dict_from_dict_round_trips_through_plain_json(fitted):
    cal, values, *_ = fitted
    text = json.dumps(cal.to_dict())
    back = FusionCalibrator.from_dict(json.loads(text))
    np.testing.assert_array_equal(back.weights_, cal.weights_)
    assert back.recursion_weight_ == cal.recursion_weight_
    assert back.t_ref_ == cal.t_ref_ and back.nll_ == cal.nll_ and back.source_names_ == cal.source_names_
    assert back.half_life_ == cal.half_life_
    for a, b in zip(back.transform(values), cal.transform(values)):
        np.testing.assert_array_equal(a, b)   # exact: the same weights through the same code and shapes
    params = back.params_
    assert set(params) == {"weights", "recursion_weight"}
    assert params["weights"].shape == (3, 2, 2)


def test_from_dict_rejects_malformed_state(fitted):
    d = fitted[0].to_dict()
    with pytest.raises(ValueError, match="'d' parameter of FusionCalibrator.from_dict must be a dict "
                                         "with format 'evidence.FusionCalibrator/1'.*Got 'x'"):
        FusionCalibrator.from_dict({**d, "format": "x"})
    with pytest.raises(ValueError, match=r"inconsistent: weights of shape \(3, 2, 2\).*Got shape \(3, 2\)"):
        FusionCalibrator.from_dict({**d, "weights": np.zeros((3, 2)).tolist()})
    with pytest.raises(ValueError, match="malformed calibrator"):
        FusionCalibrator.from_dict({k: v for k, v in d.items() if k != "t_ref"})


def test_fit_is_deterministic_and_uses_only_the_data_given():
    a = informative_and_noise(N=80, T=10, seed=1)
    b = informative_and_noise(N=50, T=8, seed=2)
    cal = FusionCalibrator(BIN, recursion=True)
    first = cal.fit(*a).to_dict()
    cal.fit(*b)
    assert cal.to_dict()["weights"] != first["weights"]
    again = cal.fit(*a).to_dict()
    assert again == first
    assert FusionCalibrator(BIN, recursion=True).fit(*a).to_dict() == first


# ---------------------------------------------------------------------------
# errors
# ---------------------------------------------------------------------------
@pytest.fixture(scope="module")
def data():
    return informative_and_noise(N=10, T=6, seed=3)


def test_transform_before_fit_is_not_fitted_error(data):
    cal = FusionCalibrator(BIN)
    for call in (lambda: cal.transform(data[0]), lambda: cal.step(data[0][:, 0]),
                 lambda: cal.reliabilities(1), lambda: cal.to_dict(), lambda: cal.half_life_):
        with pytest.raises(NotFittedError, match="this FusionCalibrator is not fitted yet; call "
                                                 r"fit\(values, y, lengths, at\) first"):
            call()


@pytest.mark.parametrize("change, exc, match", [
    (lambda v, y, L, a: (v[0], y, L, a), InvalidMassError,
     r"'values' parameter of FusionCalibrator.fit must have shape \(N, T, S, 2\*\*n\).*Got shape \(6, 2, 4\)"),
    (lambda v, y, L, a: (v[..., :3], y, L, a), InvalidMassError,
     r"must have shape \(N, T, S, 2\*\*n\) = \(N, T, S, 4\).*Got shape \(10, 6, 2, 3\)"),
    (lambda v, y, L, a: (v, y[:5], L, a), ValueError,
     r"'y' parameter of FusionCalibrator.fit must have shape \(N,\) = \(10,\).*Got shape \(5,\)"),
    (lambda v, y, L, a: (v, np.where(np.arange(10) == 4, 2, y), L, a), ValueError,
     r"'y' parameter .* labels in 0..1 .*Got 2 at row 4"),
    (lambda v, y, L, a: (v, y.astype(float), L, a), TypeError,
     r"'y' parameter of FusionCalibrator.fit must be an integer array.*Got dtype float64"),
    (lambda v, y, L, a: (v, y, np.where(np.arange(10) == 1, 7, L), a), ValueError,
     r"'lengths' parameter .* must lie in \[1, T\] = \[1, 6\].*Got 7 at row 1"),
    (lambda v, y, L, a: (v, y, L, a[:, 0]), ValueError,
     r"'at' parameter of FusionCalibrator.fit must have shape \(N, P\) = \(10, P\).*Got shape \(10,\)"),
    (lambda v, y, L, a: (v, y, L, np.where(np.arange(10)[:, None] == 2, L[:, None], a)), ValueError,
     r"'at' parameter .* in \[0, lengths\[j\]\).*at row 2, position 0, where lengths\[2\] ="),
    (lambda v, y, L, a: (np.where(np.arange(6)[None, :, None, None] == 0, np.nan, v), y, L, a),
     InvalidMassError,
     r"'values' parameter of FusionCalibrator.fit must be finite in the valid frames.*Got nan at "
     r"row 0, frame 0, source 0, subset ∅"),
    (lambda v, y, L, a: (v * 1.1, y, L, a), InvalidMassError,
     r"must sum to 1 over the last axis.*Got a sum of 1.1.* at row 0, frame 0, source 0"),
    (lambda v, y, L, a: (v - 0.01, y, L, a), InvalidMassError,
     r"must be non-negative in the valid frames.*Got -0.01"),
])
def test_fit_errors_name_parameter_owner_expected_and_got(data, change, exc, match):
    with pytest.raises(exc, match=match):
        FusionCalibrator(BIN).fit(*change(*data))


def test_transform_and_step_check_their_input(data):
    cal = FusionCalibrator(BIN, sources=["good", "noise"]).fit(*data)
    values = data[0]
    with pytest.raises(ValueError, match="'values' parameter of FusionCalibrator.transform must "
                                         "hold the 2 sources the calibrator was fitted on.*Got 1"):
        cal.transform(values[:, :, :1])
    bad = values.copy()
    bad[3, 2, 1, 0] = np.inf
    with pytest.raises(InvalidMassError, match="must be finite.*Got inf at row 3, frame 2, source 'noise'"):
        cal.transform(bad)
    with pytest.raises(InvalidMassError, match=r"'values_t' parameter of FusionCalibrator.step must "
                                               r"have shape \(M, S, 2\*\*n\)"):
        cal.step(values[0, 0])
    with pytest.raises(ValueError, match="'t' parameter of FusionCalibrator.step must be a frame index >= 0"):
        cal.step(values[:, 0], -1)
    with pytest.raises(ValueError, match="'t' parameter of FusionCalibrator.reliabilities must be a "
                                         "number of frames seen, >= 1. Got 0"):
        cal.reliabilities(0)
    with pytest.raises(ValueError, match=r"must hold one source per name in 'sources' \(2"):
        FusionCalibrator(BIN, sources=["good", "noise"]).fit(values[:, :, :1], *data[1:])


def test_per_class_limit():
    big = Frame([f"h{i}" for i in range(PER_CLASS_LIMIT + 1)])
    assert FusionCalibrator(big).per_class is False
    assert FusionCalibrator(Frame([f"h{i}" for i in range(PER_CLASS_LIMIT)])).per_class is True
    with pytest.raises(ValueError, match=r"'per_class' parameter of FusionCalibrator must be False on "
                                         r"a frame of more than 8 hypotheses.*Got per_class=True on 9"):
        FusionCalibrator(big, per_class=True)


@pytest.mark.parametrize("kwargs, match", [
    ({"l2": -1.0}, r"'l2' parameter of FusionCalibrator must be a finite number >= 0. Got -1.0"),
    ({"t_ref": 0}, r"'t_ref' parameter of FusionCalibrator must be a finite number > 0. Got 0"),
    ({"init_reliability": 1.0}, r"'init_reliability' parameter .* in \(0, 1\). Got 1.0"),
    ({"max_iter": 0}, r"'max_iter' parameter .* positive int. Got 0"),
])
def test_constructor_errors(kwargs, match):
    with pytest.raises(ValueError, match=match):
        FusionCalibrator(BIN, **kwargs)
