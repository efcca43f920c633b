"""Measures (nonspecificity, Jousselme distance, conjunctive weights) and decisions."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

import evidence as ev
from evidence import decision
from evidence._measures import from_conjunctive_weights
from evidence.exceptions import DogmaticSourceError
from evidence.testing import reference as ref
from evidence.testing import strategies as evs

SMALL = evs.frames(1, 4)
F2 = ev.Frame(["operating", "requesting"])
F3 = ev.Frame(["a", "b", "c"])


# ---------------------------------------------------------------------------
# nonspecificity
# ---------------------------------------------------------------------------
@given(m=evs.masses(SMALL, evs.batch_shapes()))
def test_nonspecificity_matches_reference_and_bounds(m):
    n = ev.nonspecificity(m)
    assert np.shape(n) == m.batch_shape
    assert np.all(n >= -1e-12) and np.all(n <= math.log2(len(m.frame)) + 1e-12)
    for pos in np.ndindex(*m.batch_shape):
        one = m[pos] if m.batch_shape else m
        assert float(np.asarray(n)[pos]) == pytest.approx(ref.nonspecificity(one.to_dict()), abs=1e-12)


@given(m=evs.masses(SMALL, (), bayesian=True))
def test_bayesian_masses_are_fully_specific(m):
    assert float(ev.nonspecificity(m)) == pytest.approx(0.0, abs=1e-15)


def test_nonspecificity_of_vacuous():
    f = ev.Frame([f"h{i}" for i in range(8)])
    assert float(ev.nonspecificity(ev.Mass.vacuous(f))) == pytest.approx(3.0)


# ---------------------------------------------------------------------------
# Jousselme distance
# ---------------------------------------------------------------------------
@given(data=st.data())
def test_jousselme_matches_reference_and_is_a_metric(data):
    f = data.draw(SMALL)
    a, b, c = (data.draw(evs.masses(f, ())) for _ in range(3))
    d = ev.jousselme_distance
    assert float(d(a, b)) == pytest.approx(ref.jousselme_distance(a.to_dict(), b.to_dict()), abs=1e-9)
    assert float(d(a, a)) == pytest.approx(0.0, abs=1e-7)
    assert float(d(a, b)) == pytest.approx(float(d(b, a)), abs=1e-12)
    assert 0 <= float(d(a, b)) <= 1 + 1e-12
    assert float(d(a, c)) <= float(d(a, b)) + float(d(b, c)) + 1e-9


@pytest.mark.parametrize("shape", evs.BATCH_SHAPES)
def test_jousselme_batched_equals_loop(shape):
    rng = np.random.default_rng(5)
    f = ev.Frame(["a", "b", "c"])
    v = rng.gamma(1.0, size=shape + (8,))
    v[..., 0] = 0
    a = ev.Mass(f, v / v.sum(-1, keepdims=True))
    b = ev.Mass.simple(f, "a", 0.4)
    out = ev.jousselme_distance(a, b)
    assert np.shape(out) == shape
    for pos in np.ndindex(*shape):
        one = a[pos] if shape else a
        assert float(np.asarray(out)[pos]) == pytest.approx(
            ref.jousselme_distance(one.to_dict(), b.to_dict()), abs=1e-12)


def test_jousselme_blocks_on_many_focal_sets(monkeypatch):
    import evidence._measures as meas
    f = ev.Frame([f"h{i}" for i in range(5)])
    rng = np.random.default_rng(6)
    v = rng.random(32)
    v[0] = 0
    a = ev.Mass(f, v / v.sum())
    b = ev.Mass.vacuous(f)
    whole = float(ev.jousselme_distance(a, b))
    monkeypatch.setattr(meas, "_BLOCK", 5)
    assert float(ev.jousselme_distance(a, b)) == pytest.approx(whole, abs=1e-14)
    assert whole == pytest.approx(ref.jousselme_distance(a.to_dict(), b.to_dict()), abs=1e-12)


# ---------------------------------------------------------------------------
# conjunctive weights
# ---------------------------------------------------------------------------
@given(m=evs.masses(SMALL, (), nondogmatic=True, normalized=False))
def test_weights_match_reference_and_round_trip(m):
    w = ev.conjunctive_weights(m)
    f = m.frame
    expected = ref.conjunctive_weights(m.to_dict(), f.hypotheses)
    for s, wa in expected.items():
        assert w[f.mask(s)] == pytest.approx(wa, rel=1e-6)
    assert w[f.full] == 1.0
    np.testing.assert_allclose(from_conjunctive_weights(f, w).values, m.values, atol=1e-9)


@given(data=st.data())
def test_conjunctive_rule_multiplies_weights(data):
    f = data.draw(SMALL)
    a = data.draw(evs.masses(f, (3,), nondogmatic=True))
    b = data.draw(evs.masses(f, (3,), nondogmatic=True))
    both = ev.combine(a, b, rule="conjunctive")
    np.testing.assert_allclose(ev.conjunctive_weights(both),
                               ev.conjunctive_weights(a) * ev.conjunctive_weights(b), rtol=1e-6)


def test_weights_of_dogmatic_mass():
    with pytest.raises(DogmaticSourceError, match=r"dogmatic \(m\(Ω\) = 0\) at batch position\(s\) \(1,\)"):
        ev.conjunctive_weights(ev.Mass.stack([ev.Mass.vacuous(F2), ev.Mass.categorical(F2, "requesting")]))


def test_from_weights_errors():
    with pytest.raises(ValueError, match=r"shape batch_shape \+ \(4,\)"):
        from_conjunctive_weights(F2, [1.0, 0.5])
    with pytest.raises(ValueError, match="positive and finite"):
        from_conjunctive_weights(F2, [1.0, -0.5, 1.0, 1.0])
    with pytest.raises(ev.InvalidMassError):
        from_conjunctive_weights(F2, [1.0, 3.0, 1.0, 1.0])    # too much debt: not a mass


# ---------------------------------------------------------------------------
# decisions
# ---------------------------------------------------------------------------
def test_decisions_by_hand():
    f = ev.Frame(["a", "b", "c"])
    # bel: a .3, b .2, c 0 ; pl: a .3, b .7, c .5 ; BetP: a .3, b .45, c .25
    m = ev.Mass.from_dict(f, {"a": 0.3, "b": 0.2, ("b", "c"): 0.5})
    assert int(ev.decide(m, "belief")) == 0
    assert int(ev.decide(m, "plausibility")) == 1
    assert int(ev.decide(m, "pignistic")) == 1
    assert ev.decide(m, "pignistic", names=True) == "b"
    np.testing.assert_array_equal(decision.interval_dominance(m), [True, True, True])
    assert int(ev.decide(m, "interval")) == -1 and ev.decide(m, "interval", names=True) is None
    sure = ev.Mass.from_dict(f, {"a": 0.7, ("a", "b"): 0.3})
    np.testing.assert_array_equal(decision.interval_dominance(sure), [True, False, False])
    assert int(ev.decide(sure, "interval")) == 0


def test_ties_go_to_the_first_hypothesis():
    # (this test pinned decide(vacuous) == 0 when decide had no vacuous rule; the vacuous mass
    # is now "no decision", -1, as the fusion always documented, and a tie is a real tie)
    for method in ("pignistic", "belief", "plausibility"):
        assert int(ev.decide(ev.Mass.bayesian(F2, [0.5, 0.5]), method)) == 0
        assert int(ev.decide(ev.Mass.from_dict(F3, {"b": 0.4, "c": 0.4, F3: 0.2}), method)) == 1


@pytest.mark.parametrize("method", ["pignistic", "belief", "plausibility", "interval"])
def test_the_vacuous_and_the_totally_conflicting_mass_have_no_decision(method):
    for f in (F2, F3):
        assert int(ev.decide(ev.Mass.vacuous(f), method)) == -1
        assert ev.decide(ev.Mass.vacuous(f), method, names=True) is None
        empty = ev.Mass(f, np.eye(f.size)[0], validate=False)     # m(∅) = 1, as the conjunctive rule gives
        assert int(ev.decide(empty, method)) == -1
    one = ev.Frame(["only"])
    assert int(ev.decide(ev.Mass.vacuous(one), method)) == 0      # Ω is the one hypothesis


@pytest.mark.parametrize("old, new", [("bel", "belief"), ("pl", "plausibility")])
def test_the_short_method_strings_are_deprecated(old, new):
    m = ev.Mass.from_dict(ev.Frame(["a", "b", "c"]), {"a": 0.3, "b": 0.2, ("b", "c"): 0.5})
    with pytest.warns(DeprecationWarning, match=rf"'method' value '{old}' of decide is deprecated.*use '{new}'"):
        got = ev.decide(m, old)
    assert int(got) == int(ev.decide(m, new))
    fn = {"bel": "singleton_bel", "pl": "singleton_pl"}[old]
    with pytest.warns(DeprecationWarning, match=rf"{fn}\(\) is deprecated"):
        vals = getattr(decision, fn)(m)
    np.testing.assert_array_equal(vals, getattr(decision, f"singleton_{new}")(m))   # exact: the alias calls the new name


@given(m=evs.masses(SMALL, evs.batch_shapes()))
def test_decisions_are_consistent(m):
    n = len(m.frame)
    none = ((m.values[..., -1] >= 1.0) & (n > 1)) | (m.values[..., 0] >= 1.0)
    for method in ("pignistic", "belief", "plausibility", "interval"):
        idx = ev.decide(m, method)
        assert np.shape(idx) == m.batch_shape
        assert np.all((idx >= -1 if method == "interval" else idx >= 0) | none) and np.all(idx < n)
        assert np.all(idx[none] == -1)
    keep = decision.interval_dominance(m)
    assert np.all(keep.any(axis=-1))
    # the pignistic choice is never interval-dominated
    choice = ev.decide(m, "pignistic")
    assert np.all(np.take_along_axis(keep, np.maximum(np.asarray(choice), 0)[..., None], axis=-1))


def test_decide_errors():
    with pytest.raises(ValueError, match=r"'method' parameter of decide must be one of .*Got 'vote'"):
        ev.decide(ev.Mass.vacuous(F2), "vote")
    with pytest.raises(TypeError, match="evidence.Mass"):
        ev.decide(np.ones(4) / 4)


def test_decide_names_batched():
    m = ev.Mass.bayesian(F2, [[0.9, 0.1], [0.2, 0.8]])
    assert ev.decide(m, names=True) == ["operating", "requesting"]
