"""Mass: validation, constructors, immutability, indexing, set functions and transforms."""

from __future__ import annotations

import pickle

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

import evidence as ev
from evidence.exceptions import InvalidFrameError, InvalidMassError, TotalConflictError
from evidence.testing import reference as ref
from evidence.testing import strategies as evs

F2 = ev.Frame(["operating", "requesting"])
F3 = ev.Frame(["a", "b", "c"])
SMALL = evs.frames(1, 4)


def dense(frame, d):
    out = np.zeros(frame.size)
    for s, v in d.items():
        out[frame.mask(s)] += float(v)
    return out


# ---------------------------------------------------------------------------
# validation
# ---------------------------------------------------------------------------
@pytest.mark.parametrize("values,match", [
    ([0, -0.1, 0.6, 0.5], r"non-negative. Got -0.1 at index \(1,\) \(subset \{operating\}\)"),
    ([0, np.nan, 0.5, 0.5], r"finite. Got .*nan at index \(1,\)"),
    ([0, np.inf, 0.5, 0.5], r"finite. Got .*inf at index \(1,\)"),
    ([0, 0.2, 0.5, 0.5], r"sum to 1 .*tolerance 1e-06.*Got a sum of 1.2 at batch position \(\)"),
    ([[0, 0.5, 0.5, 0], [0, 0.5, 0.4, 0]], r"Got a sum of 0.9 at batch position \(1,\)"),
    ([0.5, 0.5, 0.0], r"\(\.\.\., 4\) for Frame\(\['operating', 'requesting'\]\).*Got shape \(3,\)"),
    (0.5, r"Got shape \(\)"),
    ("abc", "numeric array"),
])
def test_invalid_values(values, match):
    with pytest.raises(InvalidMassError, match=match):
        ev.Mass(F2, values)


def test_tolerances():
    m = ev.Mass(F2, [0, 0.5, 0.5 + 5e-7, -1e-12])
    assert m.values[3] == 0.0                      # rounding noise is cleaned
    with pytest.raises(InvalidMassError, match="sum to 1"):
        ev.Mass(F2, [0, 0.5, 0.5 + 5e-6, 0])


def test_frame_must_be_a_frame():
    with pytest.raises(TypeError, match="'frame' parameter of Mass must be an evidence.Frame"):
        ev.Mass(["a", "b"], [0, 0, 0, 1])


def test_validated_construction_copies_and_fast_path_does_not():
    arr = np.array([0.0, 0.2, 0.3, 0.5])
    checked = ev.Mass(F2, arr)
    fast = ev.Mass(F2, arr, validate=False)
    assert not np.shares_memory(checked.values, arr)
    assert np.shares_memory(fast.values, arr)
    assert not fast.values.flags.writeable and arr.flags.writeable
    arr[1] = 0.9                                   # the fast path trusts the caller
    assert checked.values[1] == 0.2
    with pytest.raises(InvalidMassError, match=r"Got shape \(3,\)"):
        ev.Mass(F2, np.ones(3) / 3, validate=False)   # but still checks the shape


def test_immutable():
    m = ev.Mass.vacuous(F2, (3,))
    with pytest.raises(ValueError, match="read-only"):
        m.values[0, 0] = 1.0
    with pytest.raises(AttributeError, match="immutable"):
        m.frame = F3
    with pytest.raises(AttributeError, match="immutable"):
        del m._values


@pytest.mark.parametrize("shape", evs.BATCH_SHAPES)
def test_pickle_round_trip(shape):
    m = ev.Mass.simple(F3, ("a", "b"), np.full(shape, 0.3))
    back = pickle.loads(pickle.dumps(m))
    assert back.frame == F3 and back.batch_shape == shape and back.allclose(m)
    assert not back.values.flags.writeable


# ---------------------------------------------------------------------------
# constructors
# ---------------------------------------------------------------------------
def test_from_dict_and_to_dict():
    m = ev.Mass.from_dict(F3, {"a": 0.5, ("b", "c"): 0.3, (): 0.1, F3: 0.1})
    np.testing.assert_allclose(m.values, [0.1, 0.5, 0, 0, 0, 0, 0.3, 0.1])
    assert m.to_dict() == {frozenset(): 0.1, frozenset({"a"}): 0.5,
                           frozenset({"b", "c"}): 0.3, frozenset({"a", "b", "c"}): 0.1}
    assert ev.Mass.from_dict(F3, m.to_dict()).allclose(m)


def test_from_dict_batched():
    m = ev.Mass.from_dict(F2, {"requesting": np.array([[0.1, 0.2, 0.3]]), F2: np.array([[0.9, 0.8, 0.7]])})
    assert m.batch_shape == (1, 3)
    np.testing.assert_allclose(m[0, 2].values, [0, 0, 0.3, 0.7])


@pytest.mark.parametrize("d,exc,match", [
    ({("a", "b"): 0.5, ("b", "a"): 0.5}, InvalidMassError, r"both denote the subset \{a, b\}"),
    ({"z": 1.0}, InvalidFrameError, "'z' is not in"),
    ({}, InvalidMassError, "at least one focal set"),
    ({"a": [0.5, 0.5], "b": [0.5, 0.5, 0.5]}, InvalidMassError, "broadcast"),
    ({"a": 0.5}, InvalidMassError, "'masses' parameter of Mass.from_dict must sum to 1"),
])
def test_from_dict_errors(d, exc, match):
    with pytest.raises(exc, match=match):
        ev.Mass.from_dict(F3, d)


@pytest.mark.parametrize("shape", evs.BATCH_SHAPES)
def test_simple_constructors(shape):
    v = ev.Mass.vacuous(F3, shape)
    assert v.batch_shape == shape and np.all(v.values[..., 7] == 1) and v.values.sum() == max(1, np.prod(shape))
    c = ev.Mass.categorical(F3, ["a", "c"], shape)
    assert np.all(c.values[..., 5] == 1)
    b = ev.Mass.bayesian(F3, np.broadcast_to([0.2, 0.3, 0.5], shape + (3,)))
    np.testing.assert_allclose(b.values[..., [1, 2, 4]], np.broadcast_to([0.2, 0.3, 0.5], shape + (3,)))
    assert np.all(b.is_bayesian()) and np.all(b.is_dogmatic()) and not np.any(v.is_dogmatic())


def test_constructor_errors():
    with pytest.raises(InvalidMassError, match=r"'probs' parameter of Mass.bayesian must have shape batch_shape \+ \(3,\)"):
        ev.Mass.bayesian(F3, [0.5, 0.5])
    with pytest.raises(InvalidMassError, match="'probs' parameter of Mass.bayesian must sum to 1"):
        ev.Mass.bayesian(F3, [0.5, 0.5, 0.5])
    with pytest.raises(ValueError, match=r"'support' parameter of Mass.simple must lie in \[0, 1\]. Got 1.5"):
        ev.Mass.simple(F3, "a", 1.5)
    with pytest.raises(ValueError, match="'batch_shape' parameter of Mass.categorical must be non-negative"):
        ev.Mass.categorical(F3, "a", (-1,))


def test_stack_and_broadcast():
    a, b = ev.Mass.simple(F2, "operating", 0.2), ev.Mass.simple(F2, "requesting", 0.7)
    s = ev.Mass.stack([a, b])
    assert s.batch_shape == (2,) and s[1].allclose(b)
    t = ev.Mass.stack([s, s], axis=-1)
    assert t.batch_shape == (2, 2) and t[1, 0].allclose(b)
    assert a.broadcast_to((3, 2)).batch_shape == (3, 2)
    with pytest.raises(ev.FrameMismatchError):
        ev.Mass.stack([a, ev.Mass.vacuous(F3)])


# ---------------------------------------------------------------------------
# indexing and display
# ---------------------------------------------------------------------------
def test_batch_indexing():
    vals = np.zeros((2, 3, 4))
    vals[..., 3] = 1.0
    vals[1, 2] = [0, 0.62, 0, 0.38]
    m = ev.Mass(F2, vals)
    assert m[1, 2].batch_shape == () and m[1].batch_shape == (3,) and m[:, 1:].batch_shape == (2, 2)
    assert m[..., 2].batch_shape == (2,)
    assert m[np.array([True, False])].batch_shape == (1, 3)
    np.testing.assert_array_equal(m[1, 2].values, [0, 0.62, 0, 0.38])
    assert len(m) == 2 and [x.batch_shape for x in m] == [(3,), (3,)]
    with pytest.raises(IndexError, match=r"does not fit batch_shape \(2, 3\)"):
        m[0, 0, 0]
    with pytest.raises(IndexError, match="unbatched"):
        m[0, 0][0]
    with pytest.raises(TypeError, match="unbatched"):
        len(m[0, 0])


def test_reprs():
    m = ev.Mass.from_dict(F2, {"requesting": 0.62, F2: 0.38})
    assert repr(m) == "m({requesting}=0.62, Ω=0.38)"
    assert repr(ev.Mass(F2, [0.1, 0.2, 0.3, 0.4])) == "m(∅=0.1, {operating}=0.2, {requesting}=0.3, Ω=0.4)"
    batch = ev.Mass.stack([m, ev.Mass.vacuous(F2)])
    assert repr(batch) == ("Mass(batch_shape=(2,), frame=Frame(['operating', 'requesting']), "
                           "focal={requesting}, Ω)")
    big = ev.Frame([f"h{i}" for i in range(5)])
    many = ev.Mass(big, np.full(32, 1 / 32))
    assert repr(many).endswith("... 20 more)")


def test_to_dict_needs_unbatched():
    with pytest.raises(ValueError, match=r"batch_shape \(3,\). Index it first"):
        ev.Mass.vacuous(F2, (3,)).to_dict()


# ---------------------------------------------------------------------------
# set functions and their inverses
# ---------------------------------------------------------------------------
@given(m=evs.masses(SMALL, (), normalized=False))
def test_bel_pl_q_match_reference(m):
    d = m.to_dict()
    f = m.frame
    bel, pl, q = m.belief(), m.plausibility(), m.commonality()
    for a in range(f.size):
        s = f.subset(a)
        assert bel[a] == pytest.approx(ref.bel(d, s), abs=1e-12)
        assert pl[a] == pytest.approx(ref.pl(d, s), abs=1e-12)
        assert q[a] == pytest.approx(ref.q(d, s), abs=1e-12)
        assert float(m.belief(s)) == pytest.approx(bel[a], abs=1e-12)
        assert float(m.plausibility(s)) == pytest.approx(pl[a], abs=1e-12)
        assert float(m.commonality(s)) == pytest.approx(q[a], abs=1e-12)


@given(m=evs.masses(SMALL, evs.batch_shapes(), normalized=False))
def test_bel_below_pl_and_bounds(m):
    bel, pl = m.belief(), m.plausibility()
    assert bel.shape == pl.shape == m.batch_shape + (m.frame.size,)
    assert np.all(bel <= pl + 1e-12)
    np.testing.assert_allclose(bel[..., -1], 1 - m.values[..., 0], atol=1e-12)
    assert np.all(bel[..., 0] == 0) and np.all(np.abs(pl[..., 0]) <= 1e-12)
    np.testing.assert_allclose(m.implicability(), bel + m.values[..., :1], atol=1e-12)
    for a in (0, m.frame.full):
        assert np.shape(m.belief(a)) == m.batch_shape


@given(m=evs.masses(SMALL, evs.batch_shapes(), normalized=False))
def test_transforms_invert_each_other(m):
    f = m.frame
    np.testing.assert_allclose(ev.Mass.from_belief(f, m.belief()).values, m.values, atol=1e-12)
    np.testing.assert_allclose(ev.Mass.from_plausibility(f, m.plausibility()).values, m.values, atol=1e-12)
    np.testing.assert_allclose(ev.Mass.from_commonality(f, m.commonality()).values, m.values, atol=1e-12)


def test_inverse_constructor_errors():
    with pytest.raises(InvalidMassError, match=r"bel\(∅\) must be 0"):
        ev.Mass.from_belief(F2, [0.5, 0.5, 0.5, 1])
    with pytest.raises(InvalidMassError,
                       match="'belief' parameter of Mass.from_belief must be non-negative"):
        ev.Mass.from_belief(F2, [0, 0.7, 0.7, 1])      # not monotone: m(Ω) = -0.4
    with pytest.raises(InvalidMassError, match=r"'commonality' parameter of Mass.from_commonality must have shape"):
        ev.Mass.from_commonality(F2, [1, 0.5])


@pytest.mark.parametrize("old, new, args", [
    ("bel", "belief", ("requesting",)), ("pl", "plausibility", ("requesting",)),
    ("q", "commonality", ("requesting",)), ("bel", "belief", ()), ("pl", "plausibility", ()),
    ("q", "commonality", ())])
def test_the_short_set_function_names_are_deprecated_aliases(old, new, args):
    m = ev.Mass(F2, [[0, 0.2, 0.5, 0.3], [0, 0.6, 0.1, 0.3]])
    with pytest.warns(DeprecationWarning, match=rf"Mass\.{old}\(\) is deprecated .* use Mass\.{new}\(\)"):
        got = getattr(m, old)(*args)
    np.testing.assert_array_equal(got, getattr(m, new)(*args))   # exact: the alias calls the new name


@pytest.mark.parametrize("old, new", [("from_bel", "from_belief"), ("from_pl", "from_plausibility"),
                                      ("from_q", "from_commonality")])
def test_the_short_inverse_constructors_are_deprecated_aliases(old, new):
    m = ev.Mass(F2, [0, 0.2, 0.5, 0.3])
    fn = {"from_belief": m.belief, "from_plausibility": m.plausibility, "from_commonality": m.commonality}[new]()
    with pytest.warns(DeprecationWarning, match=rf"Mass\.{old}\(\) is deprecated .* use Mass\.{new}\(\)"):
        got = getattr(ev.Mass, old)(F2, fn)
    np.testing.assert_array_equal(got.values, getattr(ev.Mass, new)(F2, fn).values)  # exact: the alias calls the new name


# ---------------------------------------------------------------------------
# probability transforms
# ---------------------------------------------------------------------------
@given(m=evs.masses(SMALL, (), normalized=False))
def test_pignistic_and_plausibility_transform_match_reference(m):
    d = m.to_dict()
    if d.get(frozenset(), 0) >= 1:
        with pytest.raises(TotalConflictError):
            m.pignistic()
        return
    np.testing.assert_allclose(m.pignistic(), ref.pignistic(d, m.frame.hypotheses), atol=1e-12)
    np.testing.assert_allclose(m.plausibility_transform(),
                               ref.plausibility_transform(d, m.frame.hypotheses), atol=1e-12)


@given(m=evs.masses(SMALL, evs.batch_shapes()))
def test_pignistic_is_a_probability_between_bel_and_pl(m):
    p = m.pignistic()
    n = len(m.frame)
    assert p.shape == m.batch_shape + (n,)
    np.testing.assert_allclose(p.sum(-1), 1, atol=1e-12)
    singles = 1 << np.arange(n)
    assert np.all(p >= m.belief()[..., singles] - 1e-12) and np.all(p <= m.plausibility()[..., singles] + 1e-12)


def test_pignistic_on_a_large_frame_uses_the_bitwise_route():
    f = ev.Frame([f"h{i}" for i in range(12)])
    m = ev.Mass.from_dict(f, {("h0", "h11"): 0.5, "h3": 0.25, f: 0.25})
    expected = np.full(12, 0.25 / 12)
    expected[[0, 11]] += 0.25
    expected[3] += 0.25
    np.testing.assert_allclose(m.pignistic(), expected, atol=1e-15)


def test_pignistic_of_total_conflict():
    m = ev.Mass(F2, [[1, 0, 0, 0], [0, 0, 0, 1]])
    with pytest.raises(TotalConflictError, match=r"Mass.pignistic.*\(0,\)"):
        m.pignistic()
    out = m.pignistic(on_total_conflict="nan")
    assert np.isnan(out[0]).all() and np.allclose(out[1], 0.5)
    with pytest.raises(TotalConflictError):
        m.plausibility_transform()


# ---------------------------------------------------------------------------
# discounting, conditioning, normalisation
# ---------------------------------------------------------------------------
@given(m=evs.masses(SMALL, (), normalized=False), r=st.floats(0, 1))
def test_discount_matches_reference(m, r):
    expected = ref.discount(m.to_dict(), m.frame.hypotheses, r)
    np.testing.assert_allclose(m.discount(r).values, dense(m.frame, expected), atol=1e-12)


@given(m=evs.masses(SMALL, evs.batch_shapes()))
def test_discount_ends(m):
    np.testing.assert_allclose(m.discount(1.0).values, m.values)
    np.testing.assert_allclose(m.discount(0.0).values, ev.Mass.vacuous(m.frame, m.batch_shape).values)


def test_batched_reliability_broadcasts():
    m = ev.Mass.categorical(F2, "requesting")
    out = m.discount(np.array([1.0, 0.5, 0.0]))
    assert out.batch_shape == (3,)
    np.testing.assert_allclose(out.values[:, 2], [1, 0.5, 0])
    np.testing.assert_allclose(out.values[:, 3], [0, 0.5, 1])
    with pytest.raises(ValueError, match=r"'reliability' parameter of Mass.discount must broadcast.*\(2,\)"):
        ev.Mass.vacuous(F2, (3,)).discount([0.5, 0.5])
    with pytest.raises(ValueError, match=r"'reliability' parameter of Mass.discount must lie in \[0, 1\]. Got -0.5"):
        m.discount(-0.5)


@given(m=evs.masses(SMALL, (), normalized=False), data=st.data())
def test_condition_matches_reference(m, data):
    c = data.draw(st.integers(0, m.frame.full))
    s = m.frame.subset(c)
    raw = ref.condition(m.to_dict(), s, normalize_=False)
    np.testing.assert_allclose(m.condition(c, normalize=False).values, dense(m.frame, raw), atol=1e-12)
    if sum(v for k, v in raw.items() if k) == 0:
        with pytest.raises(TotalConflictError):
            m.condition(c)
        assert np.isnan(m.condition(c, on_total_conflict="nan").values).all()
    else:
        np.testing.assert_allclose(m.condition(c).values, dense(m.frame, ref.normalize(raw)), atol=1e-12)


@given(m=evs.masses(SMALL, evs.batch_shapes(), normalized=False))
def test_normalize(m):
    nonempty = m.values[..., 1:].sum(-1)
    out = m.normalize(on_total_conflict="nan")
    ok = nonempty > 0
    np.testing.assert_allclose(out.values[ok][..., 1:], m.values[ok][..., 1:] / nonempty[ok][..., None])
    assert np.all(out.values[ok][..., 0] == 0)
    assert np.isnan(out.values[~ok]).all()


def test_bad_on_total_conflict():
    with pytest.raises(ValueError, match="'on_total_conflict' parameter of Mass.normalize must be 'raise' or 'nan'"):
        ev.Mass.vacuous(F2).normalize(on_total_conflict="zero")


def test_allclose():
    m = ev.Mass.vacuous(F2)
    assert m.allclose(ev.Mass(F2, [0, 0, 1e-13, 1 - 1e-13]))
    assert not m.allclose(ev.Mass.vacuous(ev.Frame(["x", "y"])))
    assert m.allclose(ev.Mass.categorical(F2, 'operating', (2,)).discount(np.array([0.0, 0.0])))
    assert not m.allclose(ev.Mass.categorical(F2, 'operating', (2,)).discount(np.array([0.0, 0.5])))
    with pytest.raises(TypeError):
        m.allclose(m.values)


def test_cached_transform_cannot_be_corrupted_by_callers():
    m = ev.Mass.from_dict(F3, {"a": 0.5, ("b", "c"): 0.3, F3: 0.2})
    pl = m.plausibility().copy()
    for out in (m.implicability(), m.belief(), m.plausibility()):
        out[...] = -1.0                       # callers own what they get back
    np.testing.assert_array_equal(m.plausibility(), pl)   # exact: the same call on the same mass
    np.testing.assert_allclose(m.belief()[F3.full], 1.0)
