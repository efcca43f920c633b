"""Combination rules: oracle agreement, algebraic laws, batching, numerics, errors."""

from __future__ import annotations

import math
import pickle

import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st

import evidence as ev
from evidence import _fmt, _rules
from evidence.exceptions import (
    DenseLimitError,
    DogmaticSourceError,
    FrameMismatchError,
    InvalidMassError,
    TotalConflictError,
)
from evidence.testing import reference as ref
from evidence.testing import strategies as evs

ALL_RULES = sorted(ev.RULES)
ASSOCIATIVE = ["dempster", "conjunctive", "disjunctive", "cautious"]
VACUOUS_NEUTRAL = ["dempster", "conjunctive", "yager", "dubois_prade", "pcr6"]
SMALL = evs.frames(1, 4)


def dense(frame: ev.Frame, d: dict) -> np.ndarray:
    out = np.zeros(frame.size)
    for s, v in d.items():
        out[frame.mask(s)] += float(v)
    return out


def kwargs_for(rule: str) -> dict:
    return {"nondogmatic": rule == "cautious"}


@st.composite
def sources(draw, rule: str, k: int, batch_shape=(), frame=None):
    frame = draw(SMALL) if frame is None else frame
    opts = kwargs_for(rule)
    normalized = rule in ("pcr6",) or draw(st.booleans())
    return [draw(evs.masses(frame, batch_shape, normalized=normalized, **opts)) for _ in range(k)]


# ---------------------------------------------------------------------------
# oracle
# ---------------------------------------------------------------------------
@pytest.mark.parametrize("rule", ALL_RULES)
@pytest.mark.parametrize("k", [1, 2, 3])
@settings(max_examples=15)
@given(data=st.data())
def test_rule_matches_reference(rule, k, data):
    ms = data.draw(sources(rule, k))
    frame = ms[0].frame
    dicts = [m.to_dict() for m in ms]
    try:
        expected = ref.RULES[rule](dicts, frame.hypotheses)
    except TotalConflictError:
        with pytest.raises(TotalConflictError):
            ev.combine(ms, rule=rule)
        return
    got = ev.combine(ms, rule=rule)
    np.testing.assert_allclose(got.values, dense(frame, expected), atol=1e-9)


@pytest.mark.parametrize("k", [1, 2, 3])
@given(data=st.data())
def test_conflict_and_weight_match_reference(k, data):
    ms = data.draw(sources("conjunctive", k))
    dicts = [m.to_dict() for m in ms]
    K = ref.conflict(dicts)
    assert float(ev.conflict(ms)) == pytest.approx(K, abs=1e-9)
    w = float(ev.weight_of_conflict(ms))
    # the oracle's 1 - K cancels near K = 1; its non-empty mass does not
    s = sum(v for a, v in ref.conjunctive(dicts).items() if a)
    if s == 0:
        assert math.isinf(w)
    else:
        assert w == pytest.approx(-math.log(s), rel=1e-9, abs=1e-12)


# ---------------------------------------------------------------------------
# laws
# ---------------------------------------------------------------------------
@pytest.mark.parametrize("rule", ALL_RULES)
@given(data=st.data())
def test_commutative(rule, data):
    ms = data.draw(sources(rule, 3))
    perm = data.draw(st.permutations(range(3)))
    a = ev.combine(ms, rule=rule, on_total_conflict="nan")
    b = ev.combine([ms[i] for i in perm], rule=rule, on_total_conflict="nan")
    np.testing.assert_allclose(a.values, b.values, atol=1e-9)


@pytest.mark.parametrize("rule", ASSOCIATIVE)
@given(data=st.data())
def test_associative(rule, data):
    a, b, c = data.draw(sources(rule, 3))
    try:
        left = ev.combine([ev.combine([a, b], rule=rule), c], rule=rule)
        right = ev.combine([a, ev.combine([b, c], rule=rule)], rule=rule)
        flat = ev.combine([a, b, c], rule=rule)
    except TotalConflictError:
        assume(False)
    np.testing.assert_allclose(left.values, flat.values, atol=1e-8)
    np.testing.assert_allclose(right.values, flat.values, atol=1e-8)


@pytest.mark.parametrize("rule", VACUOUS_NEUTRAL)
@given(m=evs.masses(SMALL, evs.batch_shapes(), nondogmatic=True))
def test_vacuous_is_neutral(rule, m):
    out = ev.combine([m, ev.Mass.vacuous(m.frame)], rule=rule)
    np.testing.assert_allclose(out.values, m.values, atol=1e-9)


@given(m=evs.masses(SMALL, evs.batch_shapes(), normalized=False))
def test_empty_set_is_neutral_for_disjunctive(m):
    out = ev.combine([m, ev.Mass.categorical(m.frame, ())], rule="disjunctive")
    np.testing.assert_allclose(out.values, m.values, atol=1e-12)


@given(data=st.data())
def test_vacuous_is_neutral_for_cautious_on_separable_masses(data):
    # Denœux 2008: the vacuous mass is neutral for the cautious rule exactly on
    # the separable masses (every w(A) <= 1), e.g. combinations of simple masses.
    frame = data.draw(SMALL)
    subsets = data.draw(st.lists(st.integers(0, frame.full - 1), min_size=1, max_size=3))
    supports = data.draw(st.lists(st.floats(0.05, 0.95), min_size=len(subsets), max_size=len(subsets)))
    m = ev.combine([ev.Mass.simple(frame, a, s) for a, s in zip(subsets, supports)], rule="conjunctive")
    assert np.all(ev.conjunctive_weights(m) <= 1 + 1e-9)
    out = ev.combine([m, ev.Mass.vacuous(frame)], rule="cautious")
    np.testing.assert_allclose(out.values, m.values, atol=1e-9)


def test_vacuous_is_not_neutral_for_cautious_on_nonseparable_mass():
    f = ev.Frame(["a", "b"])
    m = ev.Mass.from_dict(f, {"a": 1 / 3, "b": 1 / 3, f: 1 / 3})
    assert ev.conjunctive_weights(m)[0] > 1          # w(∅) > 1: not separable
    out = ev.combine([m, ev.Mass.vacuous(f)], rule="cautious")
    np.testing.assert_allclose(out.values, [0.25] * 4, atol=1e-12)


@given(m=evs.masses(SMALL, evs.batch_shapes(), nondogmatic=True))
def test_cautious_is_idempotent(m):
    np.testing.assert_allclose(ev.combine([m, m], rule="cautious").values, m.values, atol=1e-9)


@given(data=st.data())
def test_bayesian_inputs_give_normalised_product(data):
    frame = data.draw(evs.frames(2, 5))
    shape = data.draw(evs.batch_shapes())
    ms = [data.draw(evs.masses(frame, shape, bayesian=True)) for _ in range(3)]
    probs = [m.values[..., 1 << np.arange(len(frame))] for m in ms]
    prod = probs[0] * probs[1] * probs[2]
    total = prod.sum(axis=-1, keepdims=True)
    assume(np.all(total > 0))
    out = ev.combine(ms)
    assert np.all(out.is_bayesian())
    np.testing.assert_allclose(out.pignistic(), prod / total, atol=1e-9)


@given(m=evs.masses(SMALL, (), normalized=True))
def test_dempster_with_categorical_is_conditioning(m):
    c = m.frame.mask(m.frame[0])
    cat = ev.Mass.categorical(m.frame, c)
    if float(m.plausibility(c)) == 0:
        with pytest.raises(TotalConflictError):
            ev.combine([m, cat])
        return
    np.testing.assert_allclose(ev.combine([m, cat]).values, m.condition(c).values, atol=1e-12)


# ---------------------------------------------------------------------------
# batching and broadcasting
# ---------------------------------------------------------------------------
@pytest.mark.parametrize("shape", evs.BATCH_SHAPES)
@pytest.mark.parametrize("rule", ALL_RULES)
@settings(max_examples=8)
@given(data=st.data())
def test_batch_equals_loop(rule, shape, data):
    ms = data.draw(sources(rule, 2, batch_shape=shape))
    ms.append(data.draw(evs.masses(ms[0].frame, (), **kwargs_for(rule),
                                   normalized=rule == "pcr6" or data.draw(st.booleans()))))
    out = ev.combine(ms, rule=rule, on_total_conflict="nan")
    assert out.batch_shape == shape
    for pos in np.ndindex(*shape):
        one = ev.combine([ms[0][pos] if shape else ms[0], ms[1][pos] if shape else ms[1], ms[2]],
                         rule=rule, on_total_conflict="nan")
        np.testing.assert_allclose(out.values[pos], one.values, atol=1e-12)


def test_broadcasting_batch_shapes():
    f = ev.Frame(["a", "b", "c"])
    rng = np.random.default_rng(1)
    a = ev.Mass(f, _dirichlet(rng, (4, 1), 8))
    b = ev.Mass(f, _dirichlet(rng, (1, 5), 8))
    out = ev.combine(a, b, rule="conjunctive")
    assert out.batch_shape == (4, 5)
    np.testing.assert_allclose(out.values[2, 3], ev.combine(a[2, 0], b[0, 3], rule="conjunctive").values)
    with pytest.raises(ValueError, match=r"batch shapes must broadcast.*\(4, 1\).*\(3, 5\)"):
        ev.combine(a, ev.Mass.vacuous(f, (3, 5)))


def _dirichlet(rng, shape, size, empty=False):
    v = rng.gamma(0.5, size=shape + (size,))
    if not empty:
        v[..., 0] = 0
    return v / v.sum(axis=-1, keepdims=True)


# ---------------------------------------------------------------------------
# routes: binary closed form, sparse and dense agree
# ---------------------------------------------------------------------------
@pytest.mark.parametrize("shape", evs.BATCH_SHAPES)
def test_binary_fast_path_equals_transform(shape):
    rng = np.random.default_rng(2)
    arrays = [_dirichlet(rng, shape, 4, empty=True) for _ in range(4)]
    m_fast = _rules.conjunctive_values(arrays)
    m_fmt, _ = _rules._conjunctive_dense(arrays, 2)
    np.testing.assert_allclose(m_fast, m_fmt, atol=1e-14)
    d_fast = _rules.dempster_values(arrays)
    np.testing.assert_allclose(d_fast, _rules.normalize_values(m_fmt), atol=1e-14)


@pytest.mark.parametrize("combine_fn,dense_rule", [
    (_fmt.sparse_conjunctive, "conjunctive"), (_fmt.sparse_disjunctive, "disjunctive")])
def test_sparse_route_equals_dense_route(combine_fn, dense_rule):
    rng = np.random.default_rng(3)
    arrays = [_dirichlet(rng, (3,), 64) for _ in range(3)]
    masks, vals = combine_fn(arrays)
    sparse = _rules._dense_from_focal(masks, vals, 64)
    if dense_rule == "conjunctive":
        dense_out, _ = _rules._conjunctive_dense(arrays, 6)
    else:
        b = _fmt.zeta_sub(arrays[0]) * _fmt.zeta_sub(arrays[1]) * _fmt.zeta_sub(arrays[2])
        dense_out = _fmt.mobius_sub(b)
    np.testing.assert_allclose(sparse, dense_out, atol=1e-12)


def test_sparse_route_is_taken_for_few_focal_sets_and_matches_reference():
    names = [f"h{i}" for i in range(20)]
    f = ev.Frame(names)
    m1 = ev.Mass.from_dict(f, {("h0", "h1", "h2"): 0.5, ("h2", "h3"): 0.3, f: 0.2})
    m2 = ev.Mass.from_dict(f, {("h1", "h2"): 0.6, "h3": 0.1, f: 0.3})
    assert _rules._use_sparse([m1.values, m2.values], 20)
    out = ev.combine(m1, m2)
    expected = ref.dempster([m1.to_dict(), m2.to_dict()])
    got = out.to_dict()
    assert got.keys() == expected.keys()
    for s in expected:
        assert got[s] == pytest.approx(expected[s], abs=1e-12)


def test_dense_route_at_n12_matches_pairwise_sparse_fold():
    rng = np.random.default_rng(4)
    f = ev.Frame([f"h{i}" for i in range(12)])
    a = ev.Mass(f, _dirichlet(rng, (), f.size))
    b = ev.Mass(f, _dirichlet(rng, (), f.size))
    assert not _rules._use_sparse([a.values, b.values], 12)
    out = ev.combine(a, b, rule="conjunctive")
    q = a.commonality() * b.commonality()
    np.testing.assert_allclose(out.commonality(), q, rtol=1e-9, atol=1e-15)


# ---------------------------------------------------------------------------
# numerics
# ---------------------------------------------------------------------------
def test_near_total_conflict_is_exact():
    f = ev.Frame(["a", "b", "c"])
    m1 = ev.Mass.from_dict(f, {"a": 1e-9, "b": 1 - 1e-9})
    m2 = ev.Mass.from_dict(f, {"a": 1e-9, "c": 1 - 1e-9})
    out = ev.combine(m1, m2)
    assert out.to_dict() == {frozenset({"a"}): 1.0}
    assert float(ev.weight_of_conflict(m1, m2)) == pytest.approx(-math.log(1e-18), rel=1e-12)


def test_near_total_conflict_is_exact_on_binary_frame_and_batched():
    f = ev.Frame(["a", "b"])
    tiny = np.array([1e-9, 1e-12, 0.5])
    m1 = ev.Mass(f, np.stack([0 * tiny, tiny, 1 - tiny, 0 * tiny], -1))
    m2 = ev.Mass(f, np.stack([0 * tiny, 1 - tiny, tiny, 0 * tiny], -1))
    out = ev.combine(m1, m2)
    np.testing.assert_allclose(out.values[:, 1], 0.5, rtol=1e-12)
    np.testing.assert_allclose(out.values[:, 2], 0.5, rtol=1e-12)


def test_structural_zeros_stay_exact_after_transform():
    f = ev.Frame(list("abcde"))
    m1 = ev.Mass.from_dict(f, {("a", "b"): 0.3, ("b", "c", "d"): 0.3, f: 0.4})
    m2 = ev.Mass.from_dict(f, {("a", "c"): 0.7, f: 0.3})
    out = ev.combine(m1, m2, rule="conjunctive")
    expected = ref.clean(ref.conjunctive([m1.to_dict(), m2.to_dict()]))
    assert set(out.to_dict()) == set(expected)


# ---------------------------------------------------------------------------
# errors
# ---------------------------------------------------------------------------
def test_total_conflict_raises_with_positions_and_names():
    f = ev.Frame(["a", "b"])
    a = ev.Mass(f, [[0, 1, 0, 0], [0, 0.5, 0, 0.5], [0, 1, 0, 0]])
    b = ev.Mass.categorical(f, "b")
    with pytest.raises(TotalConflictError) as info:
        ev.combine([a, b], names=["emg", "eeg"])
    err = info.value
    assert isinstance(err, ValueError)
    assert err.positions == ((0,), (2,))
    assert err.sources == ("emg", "eeg")
    assert "emg, eeg" in str(err) and "(0,), (2,)" in str(err) and "on_total_conflict='nan'" in str(err)
    out = ev.combine([a, b], on_total_conflict="nan")
    assert np.isnan(out.values[[0, 2]]).all()
    np.testing.assert_allclose(out.values[1], [0, 0, 1, 0])


@pytest.mark.parametrize("n", [2, 3])
def test_total_conflict_unbatched(n):
    f = ev.Frame([f"h{i}" for i in range(n)])
    with pytest.raises(TotalConflictError, match=r"between masses\[0\], masses\[1\] at batch position\(s\) \(\)") as info:
        ev.combine(ev.Mass.categorical(f, "h0"), ev.Mass.categorical(f, "h1"))
    assert info.value.positions == ((),) and info.value.sources == ("masses[0]", "masses[1]")
    assert float(ev.conflict(ev.Mass.categorical(f, "h0"), ev.Mass.categorical(f, "h1"))) == 1.0
    assert math.isinf(float(ev.weight_of_conflict(ev.Mass.categorical(f, "h0"),
                                                   ev.Mass.categorical(f, "h1"))))


def test_frame_mismatch_names_both_frames():
    a = ev.Mass.vacuous(ev.Frame(["a", "b"]))
    b = ev.Mass.vacuous(ev.Frame(["b", "a"]))
    with pytest.raises(FrameMismatchError, match=r"Frame\(\['a', 'b'\]\).*Frame\(\['b', 'a'\]\).*order"):
        ev.combine(a, b)


def test_bad_arguments():
    f = ev.Frame(["a", "b"])
    m = ev.Mass.vacuous(f)
    with pytest.raises(ValueError, match=r"'rule' parameter of combine must be one of .*'dempster'.*Got 'murphy'"):
        ev.combine(m, m, rule="murphy")
    with pytest.raises(ValueError, match="on_total_conflict"):
        ev.combine(m, m, on_total_conflict="ignore")
    with pytest.raises(ValueError, match="at least one mass"):
        ev.combine([])
    with pytest.raises(TypeError, match="item 1 must be an evidence.Mass"):
        ev.combine([m, np.ones(4) / 4])
    with pytest.raises(ValueError, match="for rule='average' only"):
        ev.combine(m, m, weights=[1, 2])
    with pytest.raises(ValueError, match="2 non-negative"):
        ev.combine(m, m, rule="average", weights=[1, -1])
    with pytest.raises(ValueError, match="name each of the 2 masses"):
        ev.combine(m, m, names=["x"])


def test_weighted_average():
    f = ev.Frame(["a", "b"])
    a, b = ev.Mass.categorical(f, "a"), ev.Mass.categorical(f, "b")
    out = ev.combine(a, b, rule="average", weights=[3, 1])
    assert out.to_dict() == {frozenset({"a"}): 0.75, frozenset({"b"}): 0.25}


def test_pcr6_rejects_unnormalised_input():
    f = ev.Frame(["a", "b"])
    m = ev.Mass(f, [0.1, 0.4, 0.5, 0.0])
    with pytest.raises(InvalidMassError, match=r"pcr6.*m\(∅\) = 0.1"):
        ev.combine(m, m, rule="pcr6")


def test_cautious_rejects_dogmatic_source():
    f = ev.Frame(["a", "b"])
    with pytest.raises(DogmaticSourceError, match=r"eeg is dogmatic.*discount"):
        ev.combine(ev.Mass.vacuous(f), ev.Mass.categorical(f, "a"), rule="cautious",
                   names=["emg", "eeg"])


def test_dense_limit_is_an_error_not_a_crash(monkeypatch):
    f = ev.Frame([f"h{i}" for i in range(40)])
    with pytest.raises(DenseLimitError, match=r"40 hypotheses.*GiB.*DENSE_LIMIT"):
        ev.Mass.vacuous(f)
    monkeypatch.setattr(_fmt, "DENSE_LIMIT", 2**20)
    g = ev.Frame([f"h{i}" for i in range(10)])
    a = ev.Mass.vacuous(g, (100, 1))
    b = ev.Mass.vacuous(g, (1, 100))
    with pytest.raises(DenseLimitError, match=r"combine: .*batch shape \(100, 100\)"):
        ev.combine(a, b)


def test_enumerating_rules_refuse_huge_tuple_counts(monkeypatch):
    monkeypatch.setattr(_rules, "TUPLE_LIMIT", 10)
    f = ev.Frame(["a", "b", "c"])
    m = ev.Mass.bayesian(f, [0.2, 0.3, 0.5])
    with pytest.raises(ValueError, match=r"3 x 3 x 3 = 27 tuples"):
        ev.combine(m, m, m, rule="pcr6")


# ---------------------------------------------------------------------------
# decombination
# ---------------------------------------------------------------------------
@given(data=st.data())
def test_decombine_inverts_conjunctive(data):
    frame = data.draw(SMALL)
    shape = data.draw(evs.batch_shapes())
    a = data.draw(evs.masses(frame, shape, normalized=False))
    b = data.draw(evs.masses(frame, shape, nondogmatic=True))
    back = ev.decombine(ev.combine(a, b, rule="conjunctive"), b)
    np.testing.assert_allclose(back.values, a.values, atol=1e-7)


@given(data=st.data())
def test_decombine_inverts_dempster(data):
    frame = data.draw(SMALL)
    a = data.draw(evs.masses(frame, (3,)))
    b = data.draw(evs.masses(frame, (3,), nondogmatic=True))
    back = ev.decombine(ev.combine(a, b), b, rule="dempster")
    np.testing.assert_allclose(back.values, a.values, atol=1e-7)


def test_decombine_matches_reference():
    f = ev.Frame(["a", "b", "c"])
    m1 = ev.Mass.from_dict(f, {"a": 0.3, ("a", "b"): 0.3, f: 0.4})
    m2 = ev.Mass.from_dict(f, {"b": 0.5, ("b", "c"): 0.2, f: 0.3})
    m12 = ev.combine(m1, m2, rule="conjunctive")
    expected = ref.decombine(m12.to_dict(), m2.to_dict(), f.hypotheses)
    np.testing.assert_allclose(ev.decombine(m12, m2).values, dense(f, expected), atol=1e-12)


def test_decombine_errors():
    f = ev.Frame(["a", "b"])
    m = ev.Mass.simple(f, "a", 0.5)
    with pytest.raises(DogmaticSourceError, match="removed mass is dogmatic"):
        ev.decombine(m, ev.Mass.categorical(f, "a"))
    with pytest.raises(InvalidMassError, match="not combined into"):
        ev.decombine(ev.Mass.vacuous(f), m)
    with pytest.raises(ValueError, match="'rule' parameter of decombine"):
        ev.decombine(m, m, rule="cautious")


def test_combined_mass_pickles_and_is_read_only():
    f = ev.Frame(["a", "b", "c"])
    out = ev.combine(ev.Mass.simple(f, "a", 0.5), ev.Mass.simple(f, ("a", "b"), 0.5))
    assert not out.values.flags.writeable
    back = pickle.loads(pickle.dumps(out))
    assert back.frame == f and back.allclose(out)


# ---------------------------------------------------------------------------
# block-wise processing of large binary batches equals whole-batch processing
# ---------------------------------------------------------------------------
@pytest.mark.parametrize("rule", ["dempster", "conjunctive"])
@pytest.mark.parametrize("shape", [(9,), (3, 7)])
def test_binary_blocks_equal_whole_batch(monkeypatch, rule, shape):
    rng = np.random.default_rng(7)
    f = ev.Frame(["a", "b"])
    ms = [ev.Mass(f, _dirichlet(rng, shape, 4, empty=True)) for _ in range(3)]
    whole = ev.combine(ms, rule=rule).values
    monkeypatch.setattr(_rules, "BINARY_BLOCK", 2)
    assert _rules._binary_blocked([m.values for m in ms], rule == "dempster") is not None
    np.testing.assert_allclose(ev.combine(ms, rule=rule).values, whole, atol=1e-15)
    # broadcasting inputs are not blocked, and still agree
    mixed = ms[:2] + [ms[2][(0,) * len(shape)]]
    assert _rules._binary_blocked([m.values for m in mixed], True) is None
    np.testing.assert_allclose(ev.combine(mixed, rule=rule).values[(0,) * len(shape)],
                               whole[(0,) * len(shape)], atol=1e-15)


def test_blockwise_total_conflict_reports_global_positions(monkeypatch):
    monkeypatch.setattr(_rules, "BINARY_BLOCK", 2)
    f = ev.Frame(["a", "b"])
    a = np.tile([0.0, 0.5, 0.0, 0.5], (9, 1))
    a[[1, 6]] = [0, 1, 0, 0]
    with pytest.raises(TotalConflictError) as info:
        ev.combine(ev.Mass(f, a), ev.Mass.categorical(f, "b", (9,)))
    assert info.value.positions == ((1,), (6,))
    out = ev.combine(ev.Mass(f, a), ev.Mass.categorical(f, "b", (9,)), on_total_conflict="nan")
    assert np.isnan(out.values[[1, 6]]).all() and not np.isnan(out.values[[0, 2, 3, 4, 5, 7, 8]]).any()


@pytest.mark.parametrize("rule", ["pcr6", "dubois_prade"])
def test_enumerating_rules_in_row_chunks_equal_whole_batch(monkeypatch, rule):
    rng = np.random.default_rng(8)
    f = ev.Frame(["a", "b", "c"])
    ms = [ev.Mass(f, _dirichlet(rng, (5, 3), 8)) for _ in range(2)] + [ev.Mass(f, _dirichlet(rng, (3,), 8))]
    whole = ev.combine(ms, rule=rule).values
    monkeypatch.setattr(_rules, "CHUNK_VALUES", 1)        # one batch row per chunk
    np.testing.assert_allclose(ev.combine(ms, rule=rule).values, whole, atol=1e-15)


def test_dense_twenty_hypotheses():
    # a dense mass on 20 hypotheses (2**20 focal sets) with a simple support:
    # the conjunctive combination multiplies commonalities subset by subset
    rng = np.random.default_rng(9)
    f = ev.Frame([f"h{i}" for i in range(20)])
    a = ev.Mass(f, _dirichlet(rng, (), f.size))
    b = ev.Mass.simple(f, ("h0", "h1", "h2"), 0.4)
    out = ev.combine(a, b, rule="conjunctive")
    for s in [("h0",), ("h0", "h1"), ("h3",), ("h5", "h7"), ()]:
        assert float(out.commonality(s)) == pytest.approx(float(a.commonality(s)) * float(b.commonality(s)), rel=1e-9, abs=1e-15)
    assert float(out.values.sum()) == pytest.approx(1.0, abs=1e-9)
