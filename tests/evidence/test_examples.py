"""Published worked examples, each with its source, checked to the printed digits.

Sources
-------
[Zadeh86]  L. A. Zadeh, "A simple view of the Dempster–Shafer theory of evidence
           and its implication for the rule of combination", AI Magazine 7(2), 1986,
           pp. 85–90 (the two doctors; first in his 1984 review of Shafer's book).
[SK94]     P. Smets, R. Kennes, "The transferable belief model", Artificial
           Intelligence 66, 1994, §3 (the murder of Mr Jones).
[Den08]    T. Denœux, "Conjunctive and disjunctive combination of belief functions
           induced by nondistinct bodies of evidence", Artificial Intelligence 172,
           2008, pp. 234–264 (weights and cautious rule, Example 1 / §4).
[pyds]     T. Reineking, py-dempster-shafer, ``pyds_test.py`` (library test cases:
           m1 = {a: .4, b: .2, ad: .1, abcd: .3}, m2 = {b: .5, c: .2, ac: .3},
           m3 = {∅: .4, c: .2, ac: .3, ab: .1}).
Hand-computed values (from the definitions) are marked as such.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

import evidence as ev
from evidence.testing import reference as ref

DOCTORS = ev.Frame(["meningitis", "concussion", "tumour"])


@pytest.fixture
def doctors():
    d1 = ev.Mass.from_dict(DOCTORS, {"meningitis": 0.99, "tumour": 0.01})
    d2 = ev.Mass.from_dict(DOCTORS, {"concussion": 0.99, "tumour": 0.01})
    return d1, d2


def approx_dict(got: dict, expected: dict, abs_=1e-12):
    assert set(got) == set(expected), (got, expected)
    for k, v in expected.items():
        assert got[k] == pytest.approx(v, abs=abs_), k


def fs(*names):
    return frozenset(names)


# ---------------------------------------------------------------------------
# [Zadeh86]
# ---------------------------------------------------------------------------
def test_zadeh_dempster_makes_the_unlikely_certain(doctors):
    out = ev.combine(doctors)
    assert out.to_dict() == {fs("tumour"): 1.0}
    assert float(ev.conflict(doctors)) == pytest.approx(0.9999, abs=1e-15)
    assert float(ev.weight_of_conflict(doctors)) == pytest.approx(-math.log(1e-4), rel=1e-9)


def test_zadeh_with_the_other_rules(doctors):
    # Yager and Dubois–Prade hand-computed from their definitions.
    approx_dict(ev.combine(doctors, rule="yager").to_dict(),
                {fs("tumour"): 0.0001, fs(*DOCTORS): 0.9999})
    approx_dict(ev.combine(doctors, rule="dubois_prade").to_dict(),
                {fs("tumour"): 0.0001, fs("meningitis", "concussion"): 0.9801,
                 fs("meningitis", "tumour"): 0.0099, fs("concussion", "tumour"): 0.0099})
    # PCR5/PCR6, hand-computed: the (meningitis, concussion) conflict 0.9801 is
    # split evenly; each (disease, tumour) conflict 0.0099 goes 0.99 : 0.01.
    approx_dict(ev.combine(doctors, rule="pcr6").to_dict(),
                {fs("meningitis"): 0.49005 + 0.009801, fs("concussion"): 0.49005 + 0.009801,
                 fs("tumour"): 0.0001 + 2 * 0.000099})
    approx_dict(ev.combine(doctors, rule="conjunctive").to_dict(),
                {fs(): 0.9999, fs("tumour"): 0.0001})
    approx_dict(ev.combine(doctors, rule="average").to_dict(),
                {fs("meningitis"): 0.495, fs("concussion"): 0.495, fs("tumour"): 0.01})


def test_zadeh_batched_over_many_frames(doctors):
    # the same two doctors at 1000 time steps: batch and loop agree exactly (by construction:
    # every row is the same numbers through the same per-row operations, and the normalising
    # sum runs over the same seven entries in the same order; nothing is summed across rows)
    d1, d2 = (d.broadcast_to((1000,)) for d in doctors)
    out = ev.combine(d1, d2, rule="dempster")
    np.testing.assert_array_equal(out.values, np.broadcast_to(ev.combine(doctors).values, (1000, 8)))


# ---------------------------------------------------------------------------
# [SK94] the murder of Mr Jones: a fair coin chose a male or a female killer
# ---------------------------------------------------------------------------
def test_smets_mr_jones():
    f = ev.Frame(["Peter", "Paul", "Mary"])
    m = ev.Mass.from_dict(f, {"Mary": 0.5, ("Peter", "Paul"): 0.5})
    assert float(m.belief("Peter")) == 0.0 and float(m.plausibility("Peter")) == 0.5
    np.testing.assert_allclose(m.pignistic(), [0.25, 0.25, 0.5])
    # Peter has an alibi: condition on {Paul, Mary}; the TBM gives Paul 0.5
    # (a Bayesian with a uniform prior on Peter/Paul would give 1/3).
    alibi = m.condition(["Paul", "Mary"])
    assert alibi.to_dict() == {fs("Paul"): 0.5, fs("Mary"): 0.5}
    np.testing.assert_allclose(alibi.pignistic(), [0.0, 0.5, 0.5])


# ---------------------------------------------------------------------------
# [Den08] conjunctive weights and the cautious rule
# ---------------------------------------------------------------------------
F_ABC = ev.Frame(["a", "b", "c"])


def test_denoeux_weights():
    m1 = ev.Mass.from_dict(F_ABC, {("a", "b"): 0.3, ("b", "c"): 0.5, F_ABC: 0.2})
    m2 = ev.Mass.from_dict(F_ABC, {"b": 0.3, ("b", "c"): 0.4, F_ABC: 0.3})
    w1 = ev.conjunctive_weights(m1)
    w2 = ev.conjunctive_weights(m2)
    mask = F_ABC.mask
    expected1 = {(): 1, ("a",): 1, ("b",): 7 / 4, ("a", "b"): 2 / 5, ("c",): 1, ("a", "c"): 1,
                 ("b", "c"): 2 / 7}
    expected2 = {(): 1, ("a",): 1, ("b",): 0.7, ("a", "b"): 1, ("c",): 1, ("a", "c"): 1,
                 ("b", "c"): 3 / 7}
    for s, w in expected1.items():
        assert w1[mask(s)] == pytest.approx(w, abs=1e-12), s
    for s, w in expected2.items():
        assert w2[mask(s)] == pytest.approx(w, abs=1e-12), s
    # the weights give the mass back
    from evidence._measures import from_conjunctive_weights
    assert from_conjunctive_weights(F_ABC, w1).allclose(m1)


def test_denoeux_cautious_rule():
    m1 = ev.Mass.from_dict(F_ABC, {("a", "b"): 0.3, ("b", "c"): 0.5, F_ABC: 0.2})
    m2 = ev.Mass.from_dict(F_ABC, {"b": 0.3, ("b", "c"): 0.4, F_ABC: 0.3})
    out = ev.combine(m1, m2, rule="cautious")
    approx_dict(out.to_dict(), {fs("b"): 0.6, fs("a", "b"): 0.12, fs("b", "c"): 0.2,
                                fs("a", "b", "c"): 0.08})
    # cautious is idempotent, Dempster is not
    assert ev.combine(m1, m1, rule="cautious").allclose(m1)
    assert not ev.combine(m1, m1, rule="conjunctive").allclose(m1)


# ---------------------------------------------------------------------------
# [pyds] library test cases
# ---------------------------------------------------------------------------
F_ABCD = ev.Frame(["a", "b", "c", "d"])


@pytest.fixture
def pyds_masses():
    m1 = ev.Mass.from_dict(F_ABCD, {"a": 0.4, "b": 0.2, ("a", "d"): 0.1, F_ABCD: 0.3})
    m2 = ev.Mass.from_dict(F_ABCD, {"b": 0.5, "c": 0.2, ("a", "c"): 0.3})
    m3 = ev.Mass.from_dict(F_ABCD, {(): 0.4, "c": 0.2, ("a", "c"): 0.3, ("a", "b"): 0.1})
    return m1, m2, m3


def test_pyds_set_functions(pyds_masses):
    m1, _, m3 = pyds_masses
    assert float(m1.belief("a")) == pytest.approx(0.4) and float(m1.belief(("a", "d"))) == pytest.approx(0.5)
    assert float(m1.belief(F_ABCD)) == pytest.approx(1.0)
    assert float(m3.belief(())) == 0.0 and float(m3.belief("a")) == 0.0
    assert float(m3.belief(("a", "c"))) == pytest.approx(0.5) and float(m3.belief(("a", "b", "c"))) == pytest.approx(0.6)
    assert float(m1.plausibility("a")) == pytest.approx(0.8) and float(m1.plausibility("b")) == pytest.approx(0.5)
    assert float(m3.plausibility(())) == 0.0 and float(m3.plausibility("b")) == pytest.approx(0.1)
    assert float(m3.plausibility(("a", "b", "c"))) == pytest.approx(0.6)
    assert float(m1.commonality("a")) == pytest.approx(0.8) and float(m1.commonality(("a", "d"))) == pytest.approx(0.4)
    assert float(m3.commonality(())) == pytest.approx(1.0) and float(m3.commonality(("a", "c"))) == pytest.approx(0.3)


def test_pyds_conjunctive_and_dempster(pyds_masses):
    m1, m2, _ = pyds_masses
    unnorm = ev.combine(m1, m2, rule="conjunctive")
    approx_dict(unnorm.to_dict(), {fs(): 0.45, fs("a"): 0.15, fs("b"): 0.25, fs("c"): 0.06,
                                   fs("a", "c"): 0.09})
    norm = ev.combine(m1, m2)
    approx_dict(norm.to_dict(), {fs("a"): 0.15 / 0.55, fs("b"): 0.25 / 0.55, fs("c"): 0.06 / 0.55,
                                 fs("a", "c"): 0.09 / 0.55})
    assert float(ev.weight_of_conflict(m1, m2)) == pytest.approx(-math.log(0.55))
    e = ev.Mass.categorical(ev.Frame(["a", "b", "c", "d", "e"]), "e")
    with pytest.raises(ev.FrameMismatchError):
        ev.combine(m1, e)


def test_pyds_disjunctive(pyds_masses):
    m1, m2, _ = pyds_masses
    approx_dict(ev.combine(m1, m2, rule="disjunctive").to_dict(),
                {fs("a", "b"): 0.2, fs("a", "c"): 0.2, fs("b"): 0.1, fs("b", "c"): 0.04,
                 fs("a", "b", "c"): 0.06, fs("a", "b", "d"): 0.05, fs("a", "c", "d"): 0.05,
                 fs(*F_ABCD): 0.3})


def test_pyds_conditioning(pyds_masses):
    m1, _, m3 = pyds_masses
    approx_dict(m1.condition(("a", "d")).to_dict(), {fs("a"): 0.5, fs("a", "d"): 0.5})
    approx_dict(m1.condition(("a", "d"), normalize=False).to_dict(),
                {fs(): 0.2, fs("a"): 0.4, fs("a", "d"): 0.4})
    approx_dict(m3.condition(("a", "c")).to_dict(),
                {fs("a", "c"): 0.5, fs("c"): 1 / 3, fs("a"): 1 / 6})
    approx_dict(m3.condition(("a", "b"), normalize=False).to_dict(),
                {fs(): 0.6, fs("a"): 0.3, fs("a", "b"): 0.1})


def test_pyds_pignistic_and_hartley(pyds_masses):
    m1, _, m3 = pyds_masses
    np.testing.assert_allclose(m1.pignistic(), [0.525, 0.275, 0.075, 0.125], atol=1e-15)
    np.testing.assert_allclose(m3.pignistic(), [0.2 / 0.6, 0.05 / 0.6, 0.35 / 0.6, 0.0], atol=1e-15)
    assert float(ev.nonspecificity(m1)) == pytest.approx(0.1 + 0.3 * math.log2(4))


def test_pyds_inverse_constructors(pyds_masses):
    for m in pyds_masses:
        assert ev.Mass.from_belief(F_ABCD, m.belief()).allclose(m)
        assert ev.Mass.from_plausibility(F_ABCD, m.plausibility()).allclose(m)
        assert ev.Mass.from_commonality(F_ABCD, m.commonality()).allclose(m)


def test_all_examples_agree_with_the_reference(doctors, pyds_masses):
    for ms in (list(doctors), list(pyds_masses[:2])):
        dicts = [m.to_dict() for m in ms]
        frame = ms[0].frame
        for rule in ("dempster", "conjunctive", "disjunctive", "yager", "dubois_prade", "pcr6"):
            got = ev.combine(ms, rule=rule).to_dict()
            approx_dict(got, ref.clean(ref.RULES[rule](dicts, frame.hypotheses)), abs_=1e-12)
