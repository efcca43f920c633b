"""evidence.SparseMass against the dense core and the frozenset oracle (small frames), and on frames of 64."""

from __future__ import annotations

import pickle
import warnings

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import evidence as ev
from evidence import _jit, _sparse
from evidence.testing import reference as ref
from evidence.testing import strategies as evs

SMALL = evs.frames(1, 6)
SHAPES = evs.batch_shapes()
TOL = dict(rtol=1e-12, atol=1e-12)


def _subsets(frame):
    return range(frame.size)


def _routes():
    """Both routes of the sparse combination: compiled kernels (when numba is there) and numpy."""
    return [True, False]


@pytest.fixture(params=_routes(), ids=["jit", "numpy"])
def route(request, monkeypatch):
    monkeypatch.setattr(_jit, "ENABLED", request.param and _jit.ENABLED)
    return request.param


# ---------------------------------------------------------------------------
# round trips
# ---------------------------------------------------------------------------
@settings(max_examples=60, deadline=None)
@given(st.data())
def test_dense_sparse_dict_round_trips(data):
    frame = data.draw(SMALL)
    shape = data.draw(SHAPES)
    sm = data.draw(evs.sparse_masses(frame, shape, normalized=data.draw(st.booleans())))
    dense = sm.to_dense()
    assert dense.batch_shape == sm.batch_shape == shape
    back = ev.SparseMass.from_dense(dense)
    np.testing.assert_array_equal(back.to_dense().values, dense.values)
    assert dense.to_sparse().allclose(sm) and sm.allclose(dense)
    assert np.allclose(dense.values.sum(axis=-1), 1.0)
    compact = sm.compact()
    assert compact.allclose(sm, **TOL)
    row_f, row_v = compact._rows()
    for f_, v_ in zip(row_f, row_v):   # canonical: ascending, distinct, zeros only at the end
        live = f_[v_ != 0]
        assert np.all(np.diff(live.astype(np.float64)) > 0) and np.all(v_[len(live):] == 0)
    if not shape:
        d = sm.to_dict()
        assert d.keys() == dense.to_dict().keys()
        assert all(np.isclose(d[k], dense.to_dict()[k], rtol=1e-12, atol=0) for k in d)
        assert ev.SparseMass.from_dict(frame, d).allclose(sm, **TOL)
        assert ref.to_mass(frame, d).allclose(dense)


@settings(max_examples=40, deadline=None)
@given(evs.sparse_masses(SMALL, SHAPES, normalized=False))
def test_set_functions_match_the_dense_core(sm):
    dense = sm.to_dense()
    for a in _subsets(sm.frame):
        np.testing.assert_allclose(sm.belief(a), dense.belief(a), **TOL)
        np.testing.assert_allclose(sm.plausibility(a), dense.plausibility(a), **TOL)
        np.testing.assert_allclose(sm.commonality(a), dense.commonality(a), **TOL)
        np.testing.assert_allclose(sm.mass(a), dense.values[..., a], **TOL)
    np.testing.assert_allclose(sm.belief(), dense.belief(), **TOL)       # every subset: through the dense form
    np.testing.assert_allclose(sm.plausibility(), dense.plausibility(), **TOL)
    np.testing.assert_array_equal(sm.is_bayesian(), dense.is_bayesian())
    np.testing.assert_array_equal(sm.is_dogmatic(), dense.is_dogmatic())
    assert sorted(sm.focal_sets(), key=sorted) == sorted(dense.focal_sets(), key=sorted)


@settings(max_examples=40, deadline=None)
@given(evs.sparse_masses(SMALL, (), normalized=False))
def test_set_functions_match_the_oracle(sm):
    d = sm.to_dict()
    frame = sm.frame
    for a in _subsets(frame):
        names = frame.subset(a)
        assert np.isclose(float(sm.belief(a)), ref.bel(d, names), rtol=1e-12, atol=1e-12)
        assert np.isclose(float(sm.plausibility(a)), ref.pl(d, names), rtol=1e-12, atol=1e-12)
        assert np.isclose(float(sm.commonality(a)), ref.q(d, names), rtol=1e-12, atol=1e-12)
    if d.get(frozenset(), 0.0) < 1.0:
        np.testing.assert_allclose(sm.pignistic(), ref.pignistic(d, frame.hypotheses), **TOL)
        np.testing.assert_allclose(sm.plausibility_transform(), ref.plausibility_transform(d, frame.hypotheses),
                                   **TOL)


@settings(max_examples=40, deadline=None)
@given(evs.sparse_masses(SMALL, SHAPES, normalized=False))
def test_transforms_and_one_mass_operations_match_the_dense_core(sm):
    dense = sm.to_dense()
    np.testing.assert_allclose(sm.pignistic(on_total_conflict="nan"), dense.pignistic(on_total_conflict="nan"),
                               **TOL)
    np.testing.assert_allclose(sm.plausibility_transform(on_total_conflict="nan"),
                               dense.plausibility_transform(on_total_conflict="nan"), **TOL)
    np.testing.assert_allclose(ev.decision.singleton_belief(sm), ev.decision.singleton_belief(dense), **TOL)
    np.testing.assert_allclose(ev.decision.singleton_plausibility(sm), ev.decision.singleton_plausibility(dense),
                               **TOL)
    for r in (1.0, 0.0, 0.37, np.linspace(0, 1, 3)):
        if np.ndim(r) and sm.batch_shape and sm.batch_shape[-1] != 3:
            continue
        assert sm.discount(r).allclose(dense.discount(r), **TOL)
    nonempty = dense.values[..., 1:].sum(axis=-1) > 0
    if np.all(nonempty):
        assert sm.normalize().allclose(dense.normalize(), **TOL)
    c = sm.frame.full >> 1 or 1
    assert sm.condition(c, normalize=False).allclose(dense.condition(c, normalize=False), **TOL)
    if np.all(dense.plausibility(c) > 0):
        assert sm.condition(c).allclose(dense.condition(c), **TOL)


@settings(max_examples=30, deadline=None)
@given(evs.sparse_masses(SMALL, (), normalized=True))
def test_discount_matches_the_oracle(sm):
    for r in (0.0, 0.25, 1.0):
        got = sm.discount(r).to_dict()
        want = ref.clean(ref.discount(sm.to_dict(), sm.frame.hypotheses, r))
        assert got.keys() == want.keys()
        assert all(np.isclose(got[k], want[k], rtol=1e-12, atol=1e-15) for k in got)


# ---------------------------------------------------------------------------
# combination and conflict
# ---------------------------------------------------------------------------
RULES = ["dempster", "conjunctive", "disjunctive", "yager", "average"]


#: the route fixture holds for the whole test (it switches the kernels on or off), not per example
ROUTED = settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])


@pytest.mark.parametrize("rule", RULES)
@ROUTED
@given(data=st.data())
def test_combine_matches_the_dense_core_over_batch_shapes(route, rule, data):
    frame = data.draw(SMALL)
    k = data.draw(st.integers(1, 4))
    shapes = [data.draw(SHAPES) for _ in range(k)]
    if len({s for s in shapes if s}) > 1:    # broadcasting (): keep one non-trivial shape
        shapes = [s if s == max(shapes, key=len) else () for s in shapes]
    sms = [data.draw(evs.sparse_masses(frame, s, nondogmatic=rule == "dempster")) for s in shapes]
    dense = [m.to_dense() for m in sms]
    got = ev.combine(sms, rule=rule)
    want = ev.combine(dense, rule=rule)
    assert isinstance(got, ev.SparseMass) and got.batch_shape == want.batch_shape
    assert got.allclose(want, **TOL)
    np.testing.assert_allclose(got.to_dense().values, want.values, **TOL)
    if rule != "average":
        np.testing.assert_allclose(ev.conflict(sms), ev.conflict(dense), **TOL)
        np.testing.assert_allclose(ev.weight_of_conflict(sms), ev.weight_of_conflict(dense), rtol=1e-9, atol=1e-12)


@pytest.mark.parametrize("rule", ["dempster", "conjunctive", "disjunctive", "yager"])
@ROUTED
@given(data=st.data())
def test_combine_matches_the_oracle(route, rule, data):
    frame = data.draw(SMALL)
    k = data.draw(st.integers(2, 3))
    sms = [data.draw(evs.sparse_masses(frame, (), nondogmatic=rule == "dempster")) for _ in range(k)]
    dicts = [m.to_dict() for m in sms]
    got = ev.combine(sms, rule=rule).to_dict()
    want = ref.clean(ref.yager(dicts, frame.hypotheses) if rule == "yager" else getattr(ref, rule)(dicts))
    for a in got.keys() | want.keys():
        assert np.isclose(got.get(a, 0.0), want.get(a, 0.0), rtol=1e-12, atol=1e-14), a
    assert all(v > 0 for v in got.values())
    assert np.isclose(float(ev.conflict(sms)), ref.conflict(dicts), rtol=1e-12, atol=1e-14)


def test_the_compiled_and_the_numpy_routes_agree_on_large_frames(monkeypatch):
    """n = 48, lists beyond 64 entries (the kernel's 64-wide chunks), tables that grow, broadcasting."""
    rng = np.random.default_rng(7)
    frame = ev.Frame([f"h{i}" for i in range(48)])
    T = 300

    def draw(F, rows):
        focal = rng.integers(1, 2**48, size=(rows, F), dtype=np.uint64) & rng.integers(
            0, 2**48, size=(rows, F), dtype=np.uint64)
        focal[:, 0] = frame.full
        vals = rng.dirichlet(np.ones(F), size=rows) * (rng.random((rows, F)) < 0.9)
        vals[:, 0] += 0.05
        return ev.SparseMass(frame, focal, vals / vals.sum(axis=1, keepdims=True))

    ms = [draw(70, T), draw(9, T), draw(12, 1)[0], draw(3, T)]
    out = {}
    for jit in (True, False):
        monkeypatch.setattr(_jit, "ENABLED", jit and _jit.ENABLED)
        out[jit] = {r: ev.combine(ms, rule=r) for r in ("dempster", "conjunctive", "disjunctive", "yager")}
        out[jit]["K"] = ev.conflict(ms)
        conj = out[jit]["conjunctive"]
        out[jit]["normalized"] = conj.normalize()         # one-pass kernels on large batches
        out[jit]["empty"] = conj.mass(())
    for r in ("dempster", "conjunctive", "disjunctive", "yager"):
        assert out[True][r].allclose(out[False][r], rtol=1e-11, atol=1e-14), r
        assert out[True][r].batch_shape == (T,)
    np.testing.assert_allclose(out[True]["K"], out[False]["K"], rtol=1e-12, atol=1e-14)
    np.testing.assert_allclose(out[True]["empty"], out[True]["K"], rtol=1e-12, atol=1e-14)
    np.testing.assert_allclose(out[False]["empty"], out[False]["K"], rtol=1e-12, atol=1e-14)
    assert out[True]["normalized"].allclose(out[True]["dempster"], rtol=1e-12, atol=1e-15)
    assert out[False]["normalized"].allclose(out[True]["normalized"], rtol=1e-11, atol=1e-14)
    assert out[True]["conjunctive"].values.size >= _sparse._sparse_jit.MIN_SLOTS   # the kernels' size
    assert out[True]["dempster"].compact().slots == out[False]["dempster"].compact().slots


def test_mixed_dense_and_sparse_masses_combine_sparse():
    f = ev.Frame(["a", "b", "c"])
    d1 = ev.Mass.from_dict(f, {"a": 0.6, ("a", "b"): 0.3, f: 0.1})
    d2 = ev.Mass.from_dict(f, {"b": 0.5, ("b", "c"): 0.2, f: 0.3})
    got = ev.combine(d1, d2.to_sparse())
    assert isinstance(got, ev.SparseMass) and got.allclose(ev.combine(d1, d2), **TOL)
    assert float(ev.conflict([d1.to_sparse(), d2])) == pytest.approx(float(ev.conflict(d1, d2)), abs=1e-15)


def test_total_conflict_raises_naming_the_positions_or_gives_nan_rows():
    f = ev.Frame(["a", "b", "c"])
    a = ev.SparseMass(f, np.array([[1], [1]], np.uint64), [[1.0], [1.0]])
    b = ev.SparseMass(f, np.array([[2, 7], [1, 7]], np.uint64), [[1.0, 0.0], [0.5, 0.5]])
    with pytest.raises(ev.TotalConflictError, match=r"between emg, eeg at batch position\(s\) \(0,\)") as err:
        ev.combine([a, b], names=["emg", "eeg"])
    assert err.value.positions == ((0,),)
    out = ev.combine([a, b], on_total_conflict="nan")
    assert np.isnan(out.values[0]).all() and np.isnan(out.to_dense().values[0]).all()
    assert out[1].allclose(ev.SparseMass.categorical(f, "a"))
    np.testing.assert_allclose(ev.conflict(a, b), [1.0, 0.0])
    assert ev.weight_of_conflict(a, b)[0] == np.inf


def test_zadeh_on_sparse_masses():
    d = ev.Frame(["meningitis", "concussion", "tumour"])
    doc1 = ev.SparseMass.from_dict(d, {"meningitis": 0.99, "tumour": 0.01})
    doc2 = ev.SparseMass.from_dict(d, {"concussion": 0.99, "tumour": 0.01})
    assert ev.combine([doc1, doc2]).to_dict() == {frozenset({"tumour"}): 1.0}
    assert float(ev.conflict([doc1, doc2])) == pytest.approx(0.9999, abs=1e-15)
    assert ev.combine([doc1, doc2], rule="yager").allclose(
        ev.SparseMass.from_dict(d, {"tumour": 0.0001, d: 0.9999}))


def test_vacuous_is_neutral_and_one_mass_combines_to_itself():
    f = ev.Frame([f"h{i}" for i in range(30)])
    m = ev.SparseMass.from_dict(f, {"h1": 0.5, ("h1", "h2"): 0.25, f: 0.25})
    assert ev.combine([m, ev.SparseMass.vacuous(f, (4,))]).allclose(m.broadcast_to((4,)))
    for rule in RULES:
        assert ev.combine([m], rule=rule).allclose(m), rule
    unnorm = ev.SparseMass.from_dict(f, {(): 0.2, "h1": 0.8})
    assert ev.combine([unnorm]).allclose(ev.SparseMass.categorical(f, "h1"))
    assert ev.combine([unnorm], rule="yager").allclose(ev.SparseMass.from_dict(f, {"h1": 0.8, f: 0.2}))


# ---------------------------------------------------------------------------
# frames of 64 hypotheses
# ---------------------------------------------------------------------------
def test_frames_of_64_hypotheses_work_end_to_end(route):
    f = ev.Frame([f"class_{i}" for i in range(64)])
    assert f.full == 2**64 - 1
    top = ("class_63", "class_0")
    m1 = ev.SparseMass.from_dict(f, {"class_63": 0.5, top: 0.2, f: 0.3})
    m2 = ev.SparseMass.from_dict(f, {"class_0": [0.4, 0.1], ("class_63", "class_7"): [0.4, 0.1], f: [0.2, 0.8]})
    assert int(m1.focal.max()) == 2**64 - 1 and m1.focal.dtype == np.uint64
    out = ev.combine([m1, m2])
    d0 = out[0].to_dict()
    want = ref.dempster([m1.to_dict(), m2[0].to_dict()])
    assert d0.keys() == ref.clean(want).keys()
    assert all(np.isclose(d0[k], want[k], rtol=1e-12) for k in d0)
    np.testing.assert_allclose(ev.conflict([m1, m2]), [ref.conflict([m1.to_dict(), m2[i].to_dict()]) for i in (0, 1)],
                               rtol=1e-12)
    p = out.pignistic()
    assert p.shape == (2, 64) and np.allclose(p.sum(axis=-1), 1.0)
    assert p[0, 63] == pytest.approx(ref.pignistic(want, f.hypotheses)[63], rel=1e-12)
    assert float(out[0].belief(top)) == pytest.approx(ref.bel(want, top), rel=1e-12)
    assert float(out[0].plausibility("class_7")) == pytest.approx(ref.pl(want, ["class_7"]), rel=1e-12)
    assert out.discount(0.5).mass(f)[0] == pytest.approx(0.5 + 0.5 * out[0].mass(f), rel=1e-12)
    disj = ev.combine([m1, m2], rule="disjunctive")
    for i in (0, 1):
        got, want = disj[i].to_dict(), ref.disjunctive([m1.to_dict(), m2[i].to_dict()])
        assert got.keys() == ref.clean(want).keys()
        assert all(np.isclose(got[k], want[k], rtol=1e-12) for k in got)
    assert ev.decide(out).tolist() == [int(np.argmax(p[0])), int(np.argmax(p[1]))]
    with pytest.raises(ev.DenseLimitError, match="64 hypotheses"):
        out.to_dense()


# ---------------------------------------------------------------------------
# bad input: every error names the item
# ---------------------------------------------------------------------------
def test_a_frame_of_65_hypotheses_is_refused_naming_its_size():
    f65 = ev.Frame([f"h{i}" for i in range(65)])
    for call in (lambda: ev.SparseMass(f65, [1], [1.0]), lambda: ev.SparseMass.from_dict(f65, {"h0": 1.0}),
                 lambda: ev.SparseMass.vacuous(f65)):
        with pytest.raises(ev.InvalidFrameError, match=r"at most 64 hypotheses.*Got a frame of 65 hypotheses"):
            call()


@pytest.mark.parametrize("focal, values, match", [
    (np.array([1.0, 2.0]), [0.5, 0.5], r"'focal'.*uint64.*Got an array of dtype float64 \(floats hold"),
    (np.array([True, False]), [0.5, 0.5], r"'focal'.*Got an array of dtype bool"),
    ([1.5, 2], [0.5, 0.5], r"'focal'.*Got 1.5 \(float\) at index \(0,\)"),
    (np.array([1, -2]), [0.5, 0.5], r"never negative\. Got -2 at index \(1,\)"),
    ([1, -2], [0.5, 0.5], r"lies in \[0, 2\*\*64\)\. Got -2 at index \(1,\)"),
    ([1, 8], [0.5, 0.5], r"bitmask 8 at index \(1,\), which sets bit 3.*3 hypotheses \(bits 0\.\.2"),
    ([1, 2, 4], [0.5, 0.5], r"same shape batch_shape \+ \(F,\).*'focal' of shape \(3,\) and 'values' of shape \(2,\)"),
    ([[1, 2]], [[0.5, 0.5], [0.5, 0.5]], None),           # broadcasts: fine
    ([1], 1.0, r"shape batch_shape \+ \(F,\).*Got a scalar"),
    (np.zeros((2, 0), np.uint64), np.zeros((2, 0)), r"at least one focal slot \(F >= 1\)"),
    ([1, 2], [0.5, -0.5], r"non-negative\. Got -0.5 at index \(1,\) \(focal set \{b\}\)"),
    ([1, 2], [0.5, 0.6], r"sum to 1 over the last axis \(the focal slots.*Got a sum of 1.1 at batch position \(\)"),
    ([[1, 2], [1, 2]], [[0.5, 0.5], [0.5, 0.4]], r"Got a sum of 0.9 at batch position \(1,\)"),
    ([1, 2], [0.5, np.nan], r"must be finite\. Got nan at index \(1,\)"),
    ([1, 2], ["a", "b"], r"'values' parameter of SparseMass must be a numeric array"),
])
def test_bad_input_is_refused_naming_the_item(focal, values, match):
    f = ev.Frame(["a", "b", "c"])
    if match is None:
        assert ev.SparseMass(f, focal, values).batch_shape == (2,)
        return
    with pytest.raises(ev.InvalidMassError, match=match):
        ev.SparseMass(f, focal, values)


def test_other_bad_calls_name_what_was_wrong():
    f = ev.Frame(["a", "b", "c"])
    m = ev.SparseMass.from_dict(f, {"a": 0.5, f: 0.5})
    with pytest.raises(ev.InvalidMassError, match=r"validate=False\) must already be a uint64 array.*int64"):
        ev.SparseMass(f, np.array([1, 7]), [0.5, 0.5], validate=False)
    with pytest.raises(TypeError, match="'frame' parameter of SparseMass must be an evidence.Frame"):
        ev.SparseMass(["a"], [1], [1.0])
    with pytest.raises(ev.InvalidMassError, match=r"keys 'a' and \('a',\) both denote the subset \{a\}"):
        ev.SparseMass.from_dict(f, {"a": 0.5, ("a",): 0.5})
    with pytest.raises(ev.InvalidFrameError, match="'d' is not in"):
        ev.SparseMass.from_dict(f, {"d": 1.0})
    with pytest.raises(ValueError, match=r"rule='pcr6'\) is not available for sparse masses.*to_dense"):
        ev.combine([m, m], rule="pcr6")
    with pytest.raises(ValueError, match=r"'rule' parameter of combine must be one of"):
        ev.combine([m, m], rule="nope")
    with pytest.raises(ev.FrameMismatchError, match=r"Mass 0 is on .* but mass 1 is on"):
        ev.combine([m, ev.SparseMass.vacuous(ev.Frame(["x", "y"]))])
    with pytest.raises(TypeError, match=r"item 1 must be an evidence.Mass or evidence.SparseMass"):
        ev.combine([m, 3])
    with pytest.raises(TypeError, match="decombine works on dense masses"):
        ev.decombine(m, m)
    with pytest.raises(ValueError, match=r"'weights' parameter of combine\(rule='average'\) must be 2"):
        ev.combine([m, m], rule="average", weights=[1.0])
    with pytest.raises(ValueError, match="'reliability' parameter of SparseMass.discount must lie in"):
        m.discount(1.5)
    with pytest.raises(ValueError, match="to_dict works on a single mass"):
        m.broadcast_to((2,)).to_dict()
    with pytest.raises(ev.TotalConflictError, match="SparseMass.pignistic"):
        ev.SparseMass.categorical(f, ()).pignistic()
    with pytest.raises(ev.InvalidMassError, match=r"'probs' parameter of SparseMass.bayesian must have shape"):
        ev.SparseMass.bayesian(f, [0.5, 0.5])


# ---------------------------------------------------------------------------
# the object
# ---------------------------------------------------------------------------
def test_duplicates_are_summed_and_padding_is_ignored():
    f = ev.Frame(["a", "b", "c"])
    m = ev.SparseMass(f, np.array([1, 7, 1, 4, 2], np.uint64), [0.25, 0.5, 0.25, 0.0, 0.0])
    assert m.to_dict() == {frozenset({"a"}): 0.5, frozenset({"a", "b", "c"}): 0.5}
    assert float(m.mass("a")) == 0.5 and float(m.mass("c")) == 0.0 and m.slots == 5
    c = m.compact()
    assert c.focal.tolist() == [1, 7] and c.values.tolist() == [0.5, 0.5]
    assert repr(m) == "SparseMass({a}=0.5, Ω=0.5)"


def test_immutable_picklable_indexable_stackable():
    f = ev.Frame([f"h{i}" for i in range(33)])
    m = ev.SparseMass.from_dict(f, {"h32": [0.1, 0.2, 0.3], f: [0.9, 0.8, 0.7]})
    with pytest.raises(ValueError):
        m.values[0, 0] = 1.0
    with pytest.raises(AttributeError, match="immutable"):
        m.frame = f
    back = pickle.loads(pickle.dumps(m))
    assert back.allclose(m) and back.frame == f
    assert m[1].to_dict() == {frozenset({"h32"}): 0.2, frozenset(f): 0.8}
    assert len(m) == 3 and [x.batch_shape for x in m] == [(), (), ()]
    s = ev.SparseMass.stack([m[0], ev.SparseMass.vacuous(f), m[2]])
    assert s.batch_shape == (3,) and s[1].allclose(ev.SparseMass.vacuous(f)) and s[2].allclose(m[2])
    assert ev.SparseMass.stack([m, m], axis=-1).batch_shape == (3, 2)
    assert "batch_shape=(3,)" in repr(m) and "33 hypotheses" in repr(m)
    with pytest.raises(IndexError):
        m[0][0]


def test_constructors():
    f = ev.Frame(["a", "b", "c"])
    assert ev.SparseMass.vacuous(f, 2).allclose(ev.Mass.vacuous(f, 2))
    assert ev.SparseMass.categorical(f, ("a", "c")).allclose(ev.Mass.categorical(f, ("a", "c")))
    assert ev.SparseMass.simple(f, "b", [0.2, 0.7]).allclose(ev.Mass.simple(f, "b", [0.2, 0.7]))
    assert ev.SparseMass.bayesian(f, [0.2, 0.3, 0.5]).allclose(ev.Mass.bayesian(f, [0.2, 0.3, 0.5]))
    assert ev.SparseMass.from_dict(f, {(): 0.1, f: 0.9}).to_dense().values.tolist() == [0.1, 0, 0, 0, 0, 0, 0, 0.9]
    assert not ev.SparseMass.vacuous(f).allclose(ev.SparseMass.vacuous(ev.Frame(["a", "b"])))


def test_deprecated_short_names_warn_and_agree():
    f = ev.Frame(["a", "b", "c"])
    m = ev.SparseMass.from_dict(f, {"a": 0.5, ("b", "c"): 0.3, f: 0.2})
    for old, new in (("bel", "belief"), ("pl", "plausibility"), ("q", "commonality")):
        with pytest.warns(DeprecationWarning, match=rf"SparseMass.{old}\(\) is deprecated.*SparseMass.{new}\(\)"):
            got = getattr(m, old)("b")
        assert got == getattr(m, new)("b")
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        m.belief("b")


@settings(max_examples=30, deadline=None)
@given(evs.sparse_masses(SMALL, SHAPES, normalized=False))
def test_decide_on_sparse_equals_decide_on_dense(sm):
    """The same decisions, except at ties within round-off (the two sum the scores in another order)."""
    dense = sm.to_dense()
    n = len(sm.frame)
    card = np.maximum(np.array([bin(a).count("1") for a in range(sm.frame.size)]), 1)
    scores = {"pignistic": ev.decision.singleton_plausibility(ev.Mass(sm.frame, dense.values / card
                                                                      * (np.arange(sm.frame.size) > 0),
                                                                      validate=False)),
              "belief": ev.decision.singleton_belief(dense), "plausibility": ev.decision.singleton_plausibility(dense)}
    bel, pl = ev.decision.singleton_belief(dense), ev.decision.singleton_plausibility(dense)
    interval_clear = np.abs(bel.max(axis=-1, keepdims=True) - pl) > 1e-12
    for method in ("pignistic", "belief", "plausibility", "interval"):
        got, want = ev.decide(sm, method), ev.decide(dense, method)
        if method == "interval":
            clear = interval_clear.all(axis=-1)
        elif n > 1:
            top2 = np.sort(scores[method], axis=-1)[..., -2:]
            clear = top2[..., 1] - top2[..., 0] > 1e-12
        else:
            clear = np.ones(got.shape, bool)
        np.testing.assert_array_equal(got[clear], want[clear])
    np.testing.assert_array_equal(ev.decision.interval_dominance(sm)[interval_clear],
                                  ev.decision.interval_dominance(dense)[interval_clear])


def test_exact_ties_on_sparse_masses_go_to_the_first_hypothesis():
    f = ev.Frame(["a", "b", "c"])
    uniform = ev.SparseMass.bayesian(f, [1 / 4, 1 / 4, 1 / 2]).discount(1.0)
    assert ev.decide(ev.SparseMass.bayesian(f, [0.5, 0.5, 0.0])).item() == 0
    assert ev.decide(ev.SparseMass.from_dict(f, {("a", "b"): 0.5, "c": 0.25, "b": 0.25}), "belief").item() == 1
    assert ev.decide(uniform).item() == 2


def test_decide_rules_hold_on_sparse_masses():
    f = ev.Frame([f"h{i}" for i in range(40)])
    vac = ev.SparseMass.vacuous(f, (2,))
    assert ev.decide(vac).tolist() == [-1, -1]
    assert ev.decide(ev.SparseMass.categorical(f, ())).item() == -1
    assert ev.decide(ev.SparseMass.from_dict(f, {"h3": 0.5, "h7": 0.5}), names=True) == "h3"


def test_the_kernels_module_reports_what_it_can():
    assert isinstance(_sparse._sparse_jit.available(), bool)


def test_conflict_right_after_combine_reads_the_same_fold_and_only_for_the_same_masses(monkeypatch):
    f = ev.Frame([f"h{i}" for i in range(30)])
    a = ev.SparseMass.from_dict(f, {"h1": [0.5, 0.2], f: [0.5, 0.8]})
    b = ev.SparseMass.from_dict(f, {"h2": 0.6, f: 0.4})
    c = ev.SparseMass.from_dict(f, {"h1": 0.3, f: 0.7})
    fresh = {k: ev.conflict(*ms) for k, ms in {"ab": (a, b), "ac": (a, c), "ba": (b, a)}.items()}
    calls = []
    real = _sparse._fold
    monkeypatch.setattr(_sparse, "_fold", lambda *x, **k: calls.append(1) or real(*x, **k))
    ev.combine([a, b])
    assert len(calls) == 1
    # exact by construction: every value is the same fold (_fold) of the same masses in the same order
    np.testing.assert_array_equal(ev.conflict([a, b]), fresh["ab"])
    assert len(calls) == 1                                  # read, not folded again
    np.testing.assert_array_equal(ev.conflict([a, c]), fresh["ac"])
    np.testing.assert_array_equal(ev.conflict([b, a]), fresh["ba"])
    assert len(calls) == 3                                  # other masses, another order: folded
    copy = ev.SparseMass(f, np.array(a.focal), np.array(a.values))
    np.testing.assert_array_equal(ev.conflict([copy, b]), fresh["ab"])
    assert len(calls) == 4


@pytest.mark.parametrize("shape", [(0,), (2, 0)])
def test_empty_batches_go_through_every_operation(route, shape):
    f = ev.Frame(["a", "b", "c"])
    e = ev.SparseMass(f, np.zeros(shape + (2,), np.uint64), np.zeros(shape + (2,)))
    for rule in RULES:
        assert ev.combine([e, e], rule=rule).batch_shape == shape, rule
    assert ev.conflict([e, e]).shape == shape and e.pignistic().shape == shape + (3,)
    assert e.normalize().batch_shape == e.compact().batch_shape == e.discount(0.5).batch_shape == shape
    assert e.to_dense().batch_shape == shape and ev.decide(e).shape == shape and e.allclose(e)
    assert ev.SparseMass.from_dense(ev.Mass.vacuous(f, shape)).batch_shape == shape
