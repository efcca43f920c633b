"""predictors.eknn: Denœux's evidential k-NN, checked against hand-worked formulas and the core."""

from __future__ import annotations

import io
import json
import math

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp
from scipy.optimize import check_grad

import evidence as ev
from evidence.exceptions import NotFittedError
from predictors.exceptions import PredictorError
from predictors.eknn import EKNN, EKNNError, _LOOObjective, _neighbours, _neighbours_f64

ALPHA = 0.95


def _two_gaussians(rng, m, p_minority=0.05, sep=2.5):
    y = (rng.random(m) < p_minority).astype(int)
    Z = rng.normal(size=(m, 2))
    Z[:, 0] += sep * y
    return Z, y


def _vacuous_row(n):
    row = np.zeros(2**n)
    row[-1] = 1.0
    return row


# ----------------------------------------------------------------- hand-worked example

# Three training points on a line, two classes; standardisation and optimisation off,
# so every number below follows from the formulas of Denœux (1995).
Z3 = np.array([[0.0], [1.0], [3.0]])
Y3 = np.array([0, 0, 1])


def _dempster_two_simple(p0, p1):
    """Dempster's rule of m0 = {ω0}: 1-p0, Ω: p0 and m1 = {ω1}: 1-p1, Ω: p1, by hand.

    Returns (m(∅), m({ω0}), m({ω1}), m(Ω)).
    """
    conflict = (1 - p0) * (1 - p1)
    norm = 1.0 - conflict
    return np.array([0.0, (1 - p0) * p1 / norm, p0 * (1 - p1) / norm, p0 * p1 / norm])


def test_hand_worked_example_mass():
    model = EKNN(2, k=3, alpha=ALPHA, optimize=False, standardize=False).fit(Z3, Y3)
    # initial gamma: class 0 has one pair at d^2 = 1 -> 1/1; class 1 has a single vector,
    # so it falls back to the mean d^2 over all pairs: (1 + 9 + 4) / 3 -> 3/14.
    np.testing.assert_allclose(model.gamma_, [1.0, 3.0 / 14.0], rtol=1e-14)
    g0, g1 = 1.0, 3.0 / 14.0
    x = 1.5                                             # d^2 = 2.25, 0.25, 2.25
    s1, s2 = ALPHA * math.exp(-g0 * 2.25), ALPHA * math.exp(-g0 * 0.25)
    s3 = ALPHA * math.exp(-g1 * 2.25)
    expected = _dempster_two_simple((1 - s1) * (1 - s2), 1 - s3)
    got = model.mass_values(np.array([[x]]))
    np.testing.assert_allclose(got[0], expected, rtol=1e-12, atol=1e-15)
    betp = model.pignistic(np.array([[x]]))[0]
    np.testing.assert_allclose(betp, [expected[1] + expected[3] / 2, expected[2] + expected[3] / 2],
                               rtol=1e-12)
    # k = 1: only the nearest neighbour (x = 1, class 0) speaks
    one = EKNN(2, k=1, alpha=ALPHA, optimize=False, standardize=False).fit(Z3, Y3)
    np.testing.assert_allclose(one.mass_values(np.array([[x]]))[0], [0, s2, 0, 1 - s2], rtol=1e-12)


def test_hand_worked_leave_one_out_loss_with_weights():
    w = np.array([1.0, 2.0, 3.0])
    model = EKNN(2, k=2, alpha=ALPHA, optimize=False, standardize=False).fit(Z3, Y3, w)
    g = [1.0, 3.0 / 14.0]
    phi = lambda q, d2: ALPHA * math.exp(-g[q] * d2)   # noqa: E731
    # each point against the other two: (d^2, class) of its neighbours
    others = {0: [(1.0, 0), (9.0, 1)], 1: [(1.0, 0), (4.0, 1)], 2: [(9.0, 0), (4.0, 0)]}
    errors = []
    for j, neigh in others.items():
        p = [1.0, 1.0]
        for d2, q in neigh:
            p[q] *= 1 - phi(q, d2)
        m = _dempster_two_simple(*p)
        betp = np.array([m[1] + m[3] / 2, m[2] + m[3] / 2])
        errors.append(float(((betp - np.eye(2)[Y3[j]]) ** 2).sum()))
    expected = float(np.dot(w, errors) / w.sum())
    assert model.loss_ == pytest.approx(expected, rel=1e-12)
    assert model.loss_init_ == model.loss_
    unweighted = EKNN(2, k=2, optimize=False, standardize=False).fit(Z3, Y3)
    assert unweighted.loss_ == pytest.approx(float(np.mean(errors)), rel=1e-12)


def test_loss_is_the_leave_one_out_error_of_the_public_prediction():
    """loss_ == weighted mean over j of |BetP_j - t_j|^2, BetP_j from the model without row j."""
    rng = np.random.default_rng(4)
    n, m = 3, 30
    Z = rng.normal(size=(m, 2))
    y = rng.integers(0, n, m)
    Z[:, 1] += y
    w = rng.uniform(0.5, 2.0, m)
    model = EKNN(n, k=4).fit(Z, y, w)
    d = model.to_dict()
    ref, lab = model.reference_, model.labels_
    raw = ref * model.scale_ + model.mean_
    order = [int(np.flatnonzero(np.isclose(Z, r, atol=1e-12).all(1))[0]) for r in raw]
    errors = []
    for j in range(m):
        rest = EKNN.from_dict({**d, "reference": np.delete(ref, j, 0), "labels": np.delete(lab, j)})
        betp = rest.pignistic(raw[j:j + 1])[0]
        errors.append(((betp - np.eye(n)[lab[j]]) ** 2).sum())
    assert model.loss_ == pytest.approx(float(np.dot(w[order], errors) / w.sum()), rel=1e-10)
    assert model.loss_ < model.loss_init_


def test_agrees_with_the_core_dempster_rule_over_the_k_neighbour_masses():
    """Closed form == combining the k simple masses one by one with evidence.combine."""
    rng = np.random.default_rng(3)
    n, k, beta = 3, 6, 1
    Z = rng.normal(size=(40, 4))
    y = rng.integers(0, n, 40)
    model = EKNN(n, k=k, beta=beta, alpha=0.8).fit(Z, y)
    frame = ev.Frame(["a", "b", "c"])
    Q = rng.normal(size=(5, 4))
    got = model.mass_values(Q)
    Zs = (Z - Z.mean(0)) / Z.std(0)
    Qs = (Q - Z.mean(0)) / Z.std(0)
    for i, q in enumerate(Qs):
        d = np.sqrt(((Zs - q) ** 2).sum(1))
        near = np.argsort(d)[:k]                  # continuous data: no ties
        masses = [ev.Mass.simple(frame, frame[y[j]],
                                 0.8 * math.exp(-model.gamma_[y[j]] * d[j] ** beta)) for j in near]
        np.testing.assert_allclose(got[i], ev.combine(masses).values, atol=1e-12)


# ----------------------------------------------------------------- validity, limits

def test_output_is_a_valid_mass_on_singletons_and_omega():
    rng = np.random.default_rng(0)
    n = 4
    Z = rng.normal(size=(120, 5))
    y = rng.integers(0, n, 120)
    model = EKNN(n, k=8).fit(Z, y)
    v = model.mass_values(rng.normal(size=(300, 5)) * 2)
    assert v.shape == (300, 2**n) and v.dtype == np.float64
    assert (v >= 0).all()
    np.testing.assert_allclose(v.sum(1), 1.0, atol=1e-12)
    allowed = [1 << q for q in range(n)] + [2**n - 1]
    others = np.setdiff1d(np.arange(2**n), allowed)
    assert (v[:, others] == 0).all()
    ev.Mass(ev.Frame(list("abcd")), v)           # the core accepts it
    assert (v[:, allowed[:-1]] > 0).any(axis=0).all()    # every class gets mass somewhere
    np.testing.assert_allclose(model.pignistic(Z).sum(1), 1.0, atol=1e-12)


def test_far_from_the_training_data_the_mass_is_vacuous():
    rng = np.random.default_rng(1)
    Z = rng.normal(size=(60, 3))
    y = (Z[:, 0] > 0).astype(int)
    model = EKNN(2, k=5).fit(Z, y)
    dists = np.array([0.0, 3.0, 10.0, 100.0])
    v = model.mass_values(dists[:, None] * np.ones((1, 3)))
    omega = v[:, -1]
    assert (np.diff(omega) > 0).all()                          # less and less evidence
    np.testing.assert_allclose(v[-1], _vacuous_row(2), atol=1e-300)
    assert omega[0] < 0.5


def test_a_class_without_training_vectors_gets_no_mass_and_keeps_its_gamma():
    rng = np.random.default_rng(2)
    Z = rng.normal(size=(50, 2))
    y = rng.integers(0, 2, 50)                                  # class 2 never seen
    model = EKNN(3, k=5).fit(Z, y)
    v = model.mass_values(rng.normal(size=(20, 2)))
    assert (v[:, 0b100] == 0).all()
    assert model.gamma_[2] == model.gamma_init_[2]
    assert model.class_counts_.tolist() == [int((y == 0).sum()), int((y == 1).sum()), 0]


def test_fewer_training_vectors_than_k():
    model = EKNN(2, k=10, optimize=False, standardize=False).fit(Z3, Y3)
    same = EKNN(2, k=3, optimize=False, standardize=False).fit(Z3, Y3)
    Q = np.array([[-1.0], [2.0]])
    # exact by construction: k is clipped to the 3 training vectors, so both take the same k
    np.testing.assert_array_equal(model.mass_values(Q), same.mass_values(Q))


def test_ties_go_to_the_canonical_order_and_row_order_does_not_matter():
    # two training vectors at the same distance from the query, different classes, k = 1
    Z = np.array([[-1.0], [1.0], [5.0]])
    y = np.array([1, 0, 0])
    model = EKNN(2, k=1, optimize=False, standardize=False).fit(Z, y)
    flipped = EKNN(2, k=1, optimize=False, standardize=False).fit(Z[::-1], y[::-1])
    v = model.mass_values(np.array([[0.0]]))
    # exact by construction: one feature of small integers (distances exact in any order), k = 1
    np.testing.assert_array_equal(v, flipped.mass_values(np.array([[0.0]])))
    assert v[0, 0b10] > 0 and v[0, 0b01] == 0      # the lexicographically first (-1, class 1)


# ----------------------------------------------------------------- optimisation

def test_optimisation_lowers_the_loo_loss_and_improves_accuracy():
    rng = np.random.default_rng(0)
    Z, y = _two_gaussians(rng, 300)
    Zt, yt = _two_gaussians(rng, 5000)
    init = EKNN(2, k=30, optimize=False).fit(Z, y)
    fitted = EKNN(2, k=30).fit(Z, y)
    np.testing.assert_array_equal(fitted.gamma_init_, init.gamma_)   # exact: the same initialisation code on the same data
    assert fitted.loss_init_ == pytest.approx(init.loss_, rel=1e-12)
    assert fitted.loss_ < 0.7 * init.loss_
    assert fitted.n_iter_ > 0 and not np.allclose(fitted.gamma_, init.gamma_)
    acc_init = float((init.predict(Zt) == yt).mean())
    acc_fit = float((fitted.predict(Zt) == yt).mean())
    assert acc_fit > acc_init + 0.005, (acc_init, acc_fit)


@pytest.mark.parametrize("n, beta", [(2, 2), (3, 1), (4, 1.5)])
def test_analytic_gradient_matches_finite_differences(n, beta):
    rng = np.random.default_rng(n)
    m, k = 90, 7
    Z = rng.normal(size=(m, 3)) + rng.integers(0, n, m)[:, None] * 0.5
    y = rng.integers(0, n, m)
    idx, d2 = _neighbours(Z, Z, k, loo=True)
    w = rng.uniform(0, 2, m)
    obj = _LOOObjective(d2 ** (beta / 2), y[idx], np.eye(n)[y], w / w.sum(), 0.9, n)
    for _ in range(3):
        theta = rng.normal(size=n) - 1.0
        grad = obj(theta)[1]
        assert np.abs(grad).max() > 1e-4                       # not trivially flat
        err = check_grad(lambda t: obj(t)[0], lambda t: obj(t)[1], theta, epsilon=1e-7)
        assert err < 1e-6 * max(1.0, np.linalg.norm(grad)), err
        assert obj(theta)[0] == pytest.approx(obj.value(theta), rel=1e-15)


# ----------------------------------------------------------------- persistence, determinism

def _fitted(seed=0, **kw):
    rng = np.random.default_rng(seed)
    Z = rng.normal(size=(200, 4))
    y = rng.integers(0, 3, 200)
    Z[:, 0] += y
    return EKNN(3, k=7, **kw).fit(Z, y), rng.normal(size=(50, 4))


def test_to_dict_json_round_trip_gives_identical_output():
    model, Q = _fitted()
    d = model.to_dict()
    text = json.dumps({key: v.tolist() if isinstance(v, np.ndarray) else v for key, v in d.items()})
    back = EKNN.from_dict(json.loads(text))
    # exact by construction: floats round-trip through JSON unchanged, then the same code and shapes
    np.testing.assert_array_equal(back.mass_values(Q), model.mass_values(Q))
    np.testing.assert_array_equal(back.gamma_, model.gamma_)
    assert back.loss_ == model.loss_ and back.get_params() == model.get_params()


def test_npz_round_trip_needs_no_pickle(tmp_path):
    model, Q = _fitted(max_train=150)
    path = model.save(tmp_path / "eknn.npz")
    with np.load(path, allow_pickle=False) as f:            # would raise on an object array
        assert all(f[key].dtype != object for key in f.files)
    back = EKNN.load(path)
    # exact by construction (here and below): the stored arrays come back unchanged, same code and shapes
    np.testing.assert_array_equal(back.mass_values(Q), model.mass_values(Q))
    # the dict itself goes through np.savez once None is kept out of it
    d = model.to_dict()
    buf = io.BytesIO()
    np.savez(buf, **{key: v for key, v in d.items() if v is not None})
    buf.seek(0)
    with np.load(buf, allow_pickle=False) as f:
        loaded = {key: f[key] for key in f.files}
    loaded = {key: (v.item() if v.ndim == 0 else v) for key, v in loaded.items()}
    loaded["seed"] = d["seed"]
    np.testing.assert_array_equal(EKNN.from_dict(loaded).mass_values(Q), model.mass_values(Q))


def test_deterministic_under_a_seed_and_stratified_subsample():
    rng = np.random.default_rng(5)
    Z = rng.normal(size=(400, 3))
    y = (rng.random(400) < 0.25).astype(int)
    Q = rng.normal(size=(30, 3))
    a = EKNN(2, k=5, max_train=100, seed=7).fit(Z, y)
    b = EKNN(2, k=5, max_train=100, seed=7).fit(Z, y)
    c = EKNN(2, k=5, max_train=100, seed=8).fit(Z, y)
    np.testing.assert_array_equal(a.mass_values(Q), b.mass_values(Q))   # exact: the same fit twice, same shapes
    np.testing.assert_array_equal(a.reference_, b.reference_)
    assert not np.array_equal(a.reference_, c.reference_)
    assert len(a.reference_) == 100
    n1 = int(y.sum())
    assert a.class_counts_[1] in (math.floor(100 * n1 / 400), math.ceil(100 * n1 / 400))
    assert a.class_counts_.sum() == 100
    # the reference vectors are training vectors (standardised with all 400)
    raw = a.reference_ * a.scale_ + a.mean_
    assert all(np.isclose(Z, r, atol=1e-12).all(1).any() for r in raw)
    np.testing.assert_allclose(a.mean_, Z.mean(0), atol=1e-14)
    full = EKNN(2, k=5, max_train=None).fit(Z, y)
    assert len(full.reference_) == 400


def test_chunked_prediction_equals_unchunked():
    model, _ = _fitted()
    Q = np.random.default_rng(9).normal(size=(257, 4))
    whole = model.mass_values(Q, chunk_size=10_000)
    for chunk in (1, 7, 64):
        np.testing.assert_allclose(model.mass_values(Q, chunk_size=chunk), whole, rtol=0,
                                   atol=1e-12)
    np.testing.assert_allclose(model.mass_values(Q), whole, rtol=0, atol=1e-12)
    assert model.mass_values(np.empty((0, 4))).shape == (0, 8)


def test_threaded_search_equals_single_thread_and_the_model_pickles(monkeypatch):
    import pickle

    from predictors import eknn

    model, _ = _fitted()
    Q = np.random.default_rng(10).normal(size=(700, 4))
    monkeypatch.setattr(eknn, "SEARCH_THREADS", 4)
    threaded = model.mass_values(Q)
    monkeypatch.setattr(eknn, "SEARCH_THREADS", 1)
    # exact by construction: the threads only split the per-row selection (argpartition) of the
    # same BLAS blocks; every float is computed by the same operations on the same shapes
    np.testing.assert_array_equal(model.mass_values(Q), threaded)
    np.testing.assert_array_equal(pickle.loads(pickle.dumps(model)).mass_values(Q), threaded)


# ----------------------------------------------------------------- certified float32 search

@st.composite
def _search_problems(draw):
    kind = draw(st.sampled_from(["gauss", "integer", "duplicated", "offset", "tiny"]))
    nr = draw(st.integers(2, 90))
    nq = draw(st.integers(1, 40))
    d = draw(st.integers(1, 12))
    loo = draw(st.booleans())
    seed = draw(st.integers(0, 2**32 - 1))
    rng = np.random.default_rng(seed)
    if kind == "integer":
        R = rng.integers(-3, 4, (nr, d)).astype(float)     # many exact ties
    elif kind == "offset":
        R = 1e4 + 1e-3 * rng.normal(size=(nr, d))          # float32 cannot rank these
    elif kind == "tiny":
        R = 1e-30 * rng.normal(size=(nr, d))
    else:
        R = rng.normal(size=(nr, d))
    if kind == "duplicated":
        R = R[rng.integers(0, max(1, nr // 3), nr)]       # duplicated rows
    Q = R if loo else np.vstack([R[rng.integers(0, nr, nq // 2)],
                                 R[:1] + rng.normal(size=(nq - nq // 2, d)) * R.std()])
    n_cand = nr - 1 if loo else nr
    k = min(draw(st.integers(1, 30)), max(n_cand, 1))     # k >= n_cand included
    chunk = draw(st.sampled_from([None, 1, 3, 17]))
    return Q, R, k, loo, chunk


@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(_search_problems())
def test_certified_search_equals_the_float64_search(problem):
    Q, R, k, loo, chunk = problem
    if loo and len(R) < 2:
        return
    stats: dict = {}
    idx, d2 = _neighbours(Q, R, k, loo=loo, chunk_size=chunk, stats=stats)
    ref_idx, ref_d2 = _neighbours_f64(Q, R, k, loo=loo, chunk_size=chunk)
    # exact by construction (the documented equivalence, also in the tests below): a certified
    # row's k neighbours are those of the float64 search (a rigorous bound, not a tolerance),
    # an uncertified row takes the very BLAS product of the very block _neighbours_f64 forms,
    # and both routes give the selected rows their distances by the same _finish (an einsum over
    # the d features of each row, in the same order whatever the number of rows)
    np.testing.assert_array_equal(idx, ref_idx)
    np.testing.assert_array_equal(d2, ref_d2)
    assert d2.dtype == np.float64 and idx.dtype == np.int64
    assert stats["rows"] == len(Q)
    assert (stats.get("float32_rows", 0) + stats.get("candidate_rows", 0)
            + stats["fallback_rows"]) == len(Q)
    if loo:
        assert not (idx == np.arange(len(Q))[:, None]).any()


def test_certified_search_on_a_larger_problem_with_both_certificates():
    rng = np.random.default_rng(3)
    R = rng.normal(size=(600, 20))
    Q = rng.normal(size=(300, 20))
    for loo, QQ in ((False, Q), (True, R)):
        stats: dict = {}
        got = _neighbours(QQ, R, 7, loo=loo, stats=stats)
        ref = _neighbours_f64(QQ, R, 7, loo=loo)
        np.testing.assert_array_equal(got[0], ref[0])
        np.testing.assert_array_equal(got[1], ref[1])
        assert stats["float32_rows"] > 0 and stats["fallback_rows"] == 0


def _naive_float32_top(Q, R, k):
    """The k smallest float32 keys, taken without any certificate (what a skipped check returns)."""
    rn = np.einsum("ij,ij->i", R, R)
    t = (np.hstack([Q, np.ones((len(Q), 1))]).astype(np.float32)
         @ np.hstack([-2.0 * R, rn[:, None]]).astype(np.float32).T)
    return np.sort(np.argsort(t, axis=1, kind="stable")[:, :k], axis=1)


def test_near_ties_below_float32_resolution_take_the_float64_search():
    # 200 references on a thin shell around a query far from the origin: their
    # distances differ by 1e-6 relative, far below the float32 key's error there
    rng = np.random.default_rng(5)
    d, k = 16, 10
    q = np.full((1, d), 50.0)
    v = rng.normal(size=(200, d))
    v /= np.linalg.norm(v, axis=1, keepdims=True)
    R = q + v * (1.0 + 1e-6 * rng.permutation(200))[:, None]
    R = np.vstack([R, rng.normal(size=(300, d)) * 5.0])      # and far-away others
    stats: dict = {}
    idx, d2 = _neighbours(q, R, k, stats=stats)
    ref_idx, ref_d2 = _neighbours_f64(q, R, k)
    np.testing.assert_array_equal(idx, ref_idx)
    np.testing.assert_array_equal(d2, ref_d2)
    assert stats["fallback_rows"] == 1 and stats["fallback_blocks"] == 1
    # the float32 ranking alone is wrong here: without the certificate the result would differ
    assert not np.array_equal(_naive_float32_top(q, R, k), np.sort(ref_idx, axis=1))


def test_an_exact_tie_at_the_kth_place_is_not_certified_and_goes_to_the_lowest_index():
    rng = np.random.default_rng(6)
    R = rng.normal(size=(100, 5)) + 10.0                      # all far from the queries
    R[[40, 7, 90]] = [[1.0, 0, 0, 0, 0], [0, 1.0, 0, 0, 0], [0, 0, 1.0, 0, 0]]
    Q = np.zeros((1, 5))                                     # rows 7, 40, 90 tie at d2 = 1
    stats: dict = {}
    idx, d2 = _neighbours(Q, R, 2, stats=stats)
    np.testing.assert_array_equal(idx, [[7, 40]])
    np.testing.assert_array_equal(d2, [[1.0, 1.0]])
    assert stats["fallback_rows"] == 1
    ref = _neighbours_f64(Q, R, 2)
    np.testing.assert_array_equal(idx, ref[0])


def test_on_block_and_non_finite_inputs_keep_the_float64_search():
    rng = np.random.default_rng(7)
    R = rng.normal(size=(80, 3))
    seen = []
    stats: dict = {}
    got = _neighbours(R, R, 4, loo=True, on_block=lambda a, b, d2: seen.append((a, b)),
                      stats=stats)
    ref = _neighbours_f64(R, R, 4, loo=True)
    np.testing.assert_array_equal(got[0], ref[0])
    assert seen == [(0, 80)] and stats == {"rows": 80, "fallback_rows": 80}
    Q = np.array([[np.inf, 0.0, 0.0], [0.0, 0.0, 0.0]])
    stats = {}
    _neighbours(Q, R, 3, stats=stats)
    assert stats["fallback_rows"] == 2


@st.composite
def _problems(draw):
    n = draw(st.integers(2, 4))
    m = draw(st.integers(2, 14))
    d = draw(st.integers(1, 3))
    elements = st.floats(-50, 50, allow_nan=False, allow_subnormal=False)
    Z = draw(hnp.arrays(np.float64, (m, d), elements=elements))
    y = draw(hnp.arrays(np.int64, (m,), elements=st.integers(0, n - 1)))
    Q = draw(hnp.arrays(np.float64, (3, d), elements=elements))
    perm = draw(st.permutations(range(m)))
    k = draw(st.integers(1, 5))
    beta = draw(st.sampled_from([1, 2]))
    optimize = draw(st.booleans())
    return n, Z, y, Q, np.array(perm), k, beta, optimize


@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(_problems())
def test_property_valid_masses_and_row_order_invariance(problem):
    n, Z, y, Q, perm, k, beta, optimize = problem
    a = EKNN(n, k=k, beta=beta, optimize=optimize).fit(Z, y)
    b = EKNN(n, k=k, beta=beta, optimize=optimize).fit(Z[perm], y[perm])
    va = a.mass_values(np.vstack([Q, Z]))
    assert (va >= 0).all()
    np.testing.assert_allclose(va.sum(1), 1.0, atol=1e-12)
    allowed = np.zeros(2**n, dtype=bool)
    allowed[[1 << q for q in range(n)] + [2**n - 1]] = True
    assert (va[:, ~allowed] == 0).all()
    np.testing.assert_allclose(b.mass_values(np.vstack([Q, Z])), va, rtol=0, atol=1e-12)
    assert abs(a.loss_ - b.loss_) <= 1e-12
    assert np.isfinite(a.gamma_).all() and (a.gamma_ > 0).all()


# ----------------------------------------------------------------- errors

@pytest.mark.parametrize("kwargs, words", [
    ({"n_classes": 1}, ["'n_classes'", "EKNN", ">= 2", "1"]),
    ({"n_classes": 2, "k": 0}, ["'k'", "EKNN", ">= 1", "Got 0"]),
    ({"n_classes": 2, "alpha": 1.0}, ["'alpha'", "(0, 1)", "Got 1.0"]),
    ({"n_classes": 2, "alpha": 0}, ["'alpha'", "(0, 1)", "Got 0"]),
    ({"n_classes": 2, "beta": -1}, ["'beta'", "positive", "Got -1"]),
    ({"n_classes": 2, "max_train": 1}, ["'max_train'", ">= 2", "Got 1"]),
    ({"n_classes": 2, "seed": 1.5}, ["'seed'", "integer or None", "1.5"]),
    ({"n_classes": 2, "optimize": "yes"}, ["'optimize'", "True or False", "'yes'"]),
])
def test_constructor_errors_name_parameter_and_values(kwargs, words):
    with pytest.raises(EKNNError) as info:
        EKNN(**kwargs)
    for word in words:
        assert word in str(info.value)
    assert isinstance(info.value, ValueError) and isinstance(info.value, PredictorError)


@pytest.mark.parametrize("Z, y, w, words", [
    (np.zeros(5), [0] * 5, None, ["'Z'", "EKNN.fit", "2-D", "(5,)"]),
    (np.zeros((1, 2)), [0], None, ["'Z'", "EKNN.fit", "at least 2", "(1, 2)"]),
    (np.array([[0.0], [np.nan], [1.0]]), [0, 1, 0], None, ["'Z'", "finite", "nan", "row 1"]),
    (np.zeros((3, 1)), [0, 1], None, ["'y'", "EKNN.fit", "(3,)", "(2,)"]),
    (np.zeros((3, 1)), [0, 1, 2], None, ["'y'", "0..1", "Got 2 at index 2"]),
    (np.zeros((3, 1)), [0, -1, 1], None, ["'y'", "0..1", "Got -1 at index 1"]),
    (np.zeros((3, 1)), [0.0, 0.5, 1.0], None, ["'y'", "integer", "0.5"]),
    (np.zeros((3, 1)), ["a", "b", "a"], None, ["'y'", "integer", "dtype"]),
    (np.zeros((3, 1)), [0, 1, 0], [1, -1, 1], ["'sample_weight'", "non-negative", "-1.0"]),
    (np.zeros((3, 1)), [0, 1, 0], [1, 1], ["'sample_weight'", "(3,)", "(2,)"]),
    (np.zeros((3, 1)), [0, 1, 0], [0, 0, 0], ["'sample_weight'", "positive sum"]),
])
def test_fit_errors_name_parameter_owner_and_values(Z, y, w, words):
    with pytest.raises(EKNNError) as info:
        EKNN(2).fit(Z, y, w)
    for word in words:
        assert word in str(info.value), (word, str(info.value))


def test_prediction_errors():
    model = EKNN(2)
    with pytest.raises(NotFittedError, match="EKNN.mass_values.*not fitted"):
        model.mass_values(np.zeros((1, 2)))
    for method in (model.pignistic, model.predict, model.focal_masses):
        with pytest.raises(NotFittedError):
            method(np.zeros((1, 2)))
    with pytest.raises(NotFittedError):
        model.to_dict()
    model.fit(np.arange(8.0).reshape(4, 2), [0, 1, 0, 1])
    with pytest.raises(ValueError, match=r"'Z'.*EKNN.mass_values.*finite.*nan at row 1, column 0"):
        model.mass_values(np.array([[0.0, 0.0], [np.nan, 1.0]]))
    with pytest.raises(EKNNError, match=r"'Z'.*2 features.*\(3, 3\)"):
        model.mass_values(np.zeros((3, 3)))
    with pytest.raises(EKNNError, match=r"'chunk_size'.*>= 1.*Got 0"):
        model.mass_values(np.zeros((3, 2)), chunk_size=0)


def test_from_dict_and_load_errors(tmp_path):
    model, _ = _fitted()
    d = model.to_dict()
    with pytest.raises(EKNNError, match="format 'earlyturn.eknn' version 1"):
        EKNN.from_dict({**d, "version": 99})
    with pytest.raises(EKNNError, match=r"lacks the entries \['gamma'\]"):
        EKNN.from_dict({key: v for key, v in d.items() if key != "gamma"})
    with pytest.raises(EKNNError, match=r"'gamma' entry.*shape \(3,\).*\(2,\)"):
        EKNN.from_dict({**d, "gamma": d["gamma"][:2]})
    with pytest.raises(EKNNError, match="'labels'.*0..2"):
        EKNN.from_dict({**d, "labels": d["labels"] + 5})
    bad = tmp_path / "bad.npz"
    bad.write_bytes(b"not a model")
    with pytest.raises(EKNNError, match="'path'.*EKNN.load"):
        EKNN.load(bad)
