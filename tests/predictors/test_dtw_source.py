"""Tests of predictors.dtw_source.DTWSource."""

from __future__ import annotations

import math
import pickle

import numpy as np
import pytest

from evidence import Frame
from evidence.exceptions import NotFittedError
from evidence.testing import check_source
from predictors import dtw
from predictors.dtw_source import DTWSource, _fit_temperature

FRAME = Frame(["operating", "requesting"])

# Masses of one query computed in batches of other shapes (batch vs one by one, masked vs
# removed frames, padded vs unpadded, streaming vs batch) are compared to 1e-14, not bit for bit:
# the DTW distances themselves are bit-for-bit equal (numba, adds/abs/min only, in a fixed
# order: see tests/predictors/test_dtw.py), but the mapping to a mass runs numpy's exp on arrays of
# other shapes and layouts, and numpy may pick its SIMD (AVX-512) or scalar loop by layout, so
# the last bit can differ between machines. Masses lie in [0, 1]: 1e-14 is ~50 ulp of 1.
MASS_ATOL = 1e-14


def toy(n=16, length=10, channels=2, seed=0):
    """NaN-padded segments whose class shows as a ramp up or down in channel 0."""
    rng = np.random.default_rng(seed)
    y = np.arange(n) % 2
    t = np.linspace(0.0, 1.0, length)
    X = rng.normal(scale=0.3, size=(n, length, channels))
    X[:, :, 0] += np.where(y == 1, 2.0, -2.0)[:, None] * t
    lengths = rng.integers(length // 2, length + 1, size=n)
    X[np.arange(length)[None, :] >= lengths[:, None]] = np.nan
    return X, y, lengths


@pytest.fixture(scope="module")
def fitted():
    X, y, lengths = toy()
    return DTWSource("dtw", FRAME, n_jobs=1).fit(X, y, lengths), (X, y, lengths)


# -- conformance -------------------------------------------------------------------

def test_conformance_example_passes_check_source():
    src, kwargs = DTWSource.conformance_example()
    result = check_source(src, **kwargs)
    assert result.ok


@pytest.mark.parametrize("params", [{"mode": "open_end"}, {"window": 2},
                                    {"temperature": 0.3, "scale": 0.1}])
def test_variants_pass_check_source(params):
    X, y, lengths = toy(seed=1)
    src = DTWSource("dtw", FRAME, n_jobs=1, **params).fit(X, y, lengths)
    assert check_source(src, np.random.default_rng(2).normal(size=(6, 2))).ok


# -- template selection (eq. 2) --------------------------------------------------------

def test_template_is_least_summed_distance_hand_matrix():
    X = np.zeros((5, 3, 1))
    y = np.array([0, 0, 0, 1, 1])
    D = np.array([[0, 4, 1, 9, 9],
                  [4, 0, 2, 9, 9],
                  [1, 2, 0, 9, 9],
                  [9, 9, 9, 0, 5],
                  [9, 9, 9, 5, 0]], float)
    # class 0 sums: 5, 6, 3 -> segment 2; class 1 ties (5, 5) -> the first, segment 3
    src = DTWSource("dtw", FRAME, temperature=1.0, scale=1.0).fit(X, y, distances=D)
    np.testing.assert_array_equal(src.template_index_, [2, 3])


def test_distances_matrix_equals_computed_and_submatrix(fitted):
    src, (X, y, lengths) = fitted
    full = dtw.pairwise(X, lengths)
    again = DTWSource("dtw", FRAME, n_jobs=1).fit(X, y, lengths, distances=full)
    np.testing.assert_array_equal(again.template_index_, src.template_index_)
    # a fold: the sub-matrix of its training segments gives the fold's own templates
    train = np.arange(3, 16)
    sub = DTWSource("dtw", FRAME).fit(X[train], y[train], lengths[train],
                                      distances=full[np.ix_(train, train)])
    own = DTWSource("dtw", FRAME).fit(X[train], y[train], lengths[train])
    np.testing.assert_array_equal(sub.template_index_, own.template_index_)
    for k in range(2):
        members = np.flatnonzero(y == k)
        sums = full[np.ix_(members, members)].sum(axis=1)
        assert src.template_index_[k] == members[np.argmin(sums)]
        np.testing.assert_array_equal(src.templates_[k], X[src.template_index_[k],
                                                           : lengths[src.template_index_[k]]])


# -- the mapping ------------------------------------------------------------------------

def test_mass_matches_documented_mapping(fitted):
    src, (X, _, _) = fitted
    q = X[1, :5]
    d = np.stack([dtw.prefix_distances(q, t) for t in src.templates_], axis=-1)  # (T, K)
    mbar = np.mean([len(t) for t in src.templates_])
    delta = d / (np.arange(1, 6) + mbar)[:, None]
    p = np.exp(-delta / src.temperature_)
    p /= p.sum(-1, keepdims=True)
    omega = np.exp(-np.abs(delta[:, 0] - delta[:, 1]) / src.scale_)
    v = src.evaluate(q).values
    np.testing.assert_allclose(v[:, 3], omega, rtol=1e-12)
    np.testing.assert_allclose(v[:, 1], (1 - omega) * p[:, 0], rtol=1e-12)
    np.testing.assert_allclose(v[:, 2], (1 - omega) * p[:, 1], rtol=1e-12)
    assert (v[:, 0] == 0).all()


def test_equal_distances_give_vacuous_and_decision_is_the_papers(fitted):
    src, (X, _, lengths) = fitted
    # a query equidistant from both templates abstains entirely
    t0, t1 = src.templates_
    if len(t0) == len(t1):
        mid = (t0 + t1) / 2
        d = [dtw.distance(mid, t) for t in (t0, t1)]
        if d[0] == d[1]:
            assert src.evaluate(mid).values[-1, 3] == pytest.approx(1.0)
    # the singleton with more mass is the nearest template (eq. 8) at every frame
    m = src.evaluate(X)
    v = m.values
    labels = src.predict(X, lengths)
    kept = labels >= 0
    np.testing.assert_array_equal(np.argmax(v[..., 1:3], axis=-1)[kept], labels[kept])
    raw = src.prefix_distances(X, lengths)
    np.testing.assert_array_equal(np.argmin(raw, axis=-1)[kept], labels[kept])


def test_fitted_scale_is_median_margin_and_temperature_is_mle(fitted):
    src, (X, y, lengths) = fitted
    rest = np.setdiff1d(np.arange(len(y)), src.template_index_)
    raw = src.prefix_distances(X[rest], lengths[rest])
    mbar = np.mean([len(t) for t in src.templates_])
    delta = raw / (np.arange(1, X.shape[1] + 1)[None, :, None] + mbar)
    ok = ~np.isnan(delta).any(-1)
    delta, labels = delta[ok], np.broadcast_to(y[rest, None], ok.shape)[ok]
    assert src.scale_ == pytest.approx(np.median(np.abs(delta[:, 0] - delta[:, 1])), rel=1e-12)

    def nll(T):
        z = -delta / T
        return np.mean(np.logaddexp(z[:, 0], z[:, 1]) - z[np.arange(len(labels)), labels])

    T = src.temperature_
    assert nll(T) <= nll(T * 1.2) and nll(T) <= nll(T / 1.2)


def test_fit_temperature_recovers_a_known_temperature():
    rng = np.random.default_rng(3)
    delta = rng.uniform(0, 1, size=(20000, 2))
    true_t = 0.25
    p1 = 1 / (1 + np.exp(-(delta[:, 0] - delta[:, 1]) / true_t))
    labels = (rng.uniform(size=20000) < p1).astype(int)
    assert _fit_temperature(delta, labels, 0.3) == pytest.approx(true_t, rel=0.1)


def test_given_temperature_and_scale_are_kept():
    X, y, lengths = toy()
    src = DTWSource("dtw", FRAME, temperature=2.0, scale=0.5).fit(X, y, lengths)
    assert (src.temperature_, src.scale_) == (2.0, 0.5)


# -- modes ---------------------------------------------------------------------------------

def test_open_end_mode_uses_open_end_distances(fitted):
    src, (X, y, lengths) = fitted
    oe = DTWSource("dtw", FRAME, mode="open_end").fit(X, y, lengths)
    np.testing.assert_array_equal(oe.template_index_, src.template_index_)  # same templates
    q = X[5, : lengths[5]]
    got = oe.prefix_distances(q)
    want = np.stack([dtw.prefix_distances(q, t, open_end=True) for t in oe.templates_], -1)
    np.testing.assert_array_equal(got, want)  # exact: DTW kernels, same adds in the same order
    assert (got <= src.prefix_distances(q)).all()
    assert (got[:-1] < src.prefix_distances(q)[:-1]).any()


def test_early_accuracy_on_separable_toy_data(fitted):
    src, _ = fitted
    X, y, lengths = toy(n=40, seed=7)
    labels = src.predict(X, lengths)
    last = labels[np.arange(40), lengths - 1]
    assert (last == y).mean() >= 0.9


# -- missing frames, batches, streaming -------------------------------------------------------

@pytest.mark.parametrize("lead", [(), (3,), (2, 2)])
def test_batch_equals_one_by_one(fitted, lead):
    src, _ = fitted
    x = np.random.default_rng(4).normal(size=lead + (6, 2))
    out = src.evaluate(x).values
    flat = x.reshape(-1, 6, 2)
    for i, xi in enumerate(flat):
        np.testing.assert_allclose(out.reshape(-1, 6, 4)[i], src.evaluate(xi).values,
                                   rtol=0, atol=MASS_ATOL)


def test_masked_frames_are_vacuous_and_left_out(fitted):
    src, _ = fitted
    x = np.random.default_rng(5).normal(size=(8, 2))
    mask = np.zeros(8, bool)
    mask[[0, 3, 4]] = True
    v = src.evaluate(x, mask=mask).values
    np.testing.assert_array_equal(v[mask], np.tile([0, 0, 0, 1.0], (3, 1)))  # set, not computed
    np.testing.assert_allclose(v[~mask], src.evaluate(x[~mask]).values, rtol=0, atol=MASS_ATOL)


def test_nan_padding_is_vacuous_and_equals_the_unpadded_segment(fitted):
    src, (X, _, lengths) = fitted
    v = src.evaluate(X).values
    for i in range(3):
        n = lengths[i]
        np.testing.assert_allclose(v[i, :n], src.evaluate(X[i, :n]).values, rtol=0, atol=MASS_ATOL)
        assert (v[i, n:, 3] == 1.0).all()


def test_streaming_equals_batch_with_drops(fitted):
    src, _ = fitted
    rng = np.random.default_rng(6)
    x = rng.normal(size=(3, 7, 2))
    dropped = rng.random((3, 7)) < 0.3
    x[1, 2] = np.nan
    batch = src.evaluate(x, mask=dropped).values
    s = pickle.loads(pickle.dumps(src))
    s.reset((3,))
    steps = np.stack([s.step(x[:, t], dropped=dropped[:, t]).values for t in range(7)], axis=1)
    np.testing.assert_allclose(steps, batch, rtol=0, atol=MASS_ATOL)


def test_step_starts_a_stream_and_pickles_mid_stream(fitted):
    src, _ = fitted
    s = pickle.loads(pickle.dumps(src))
    s._stream = None
    x = np.random.default_rng(8).normal(size=(4, 2))
    s.step(x[0])
    s.step(x[1])
    twin = pickle.loads(pickle.dumps(s))
    # exact: the twin is a copy of the same state and takes the same step
    np.testing.assert_array_equal(twin.step(x[2]).values, s.step(x[2]).values)
    np.testing.assert_allclose(s.step(x[3]).values, src.evaluate(x).values[3], rtol=0, atol=MASS_ATOL)


def test_predict_proba_is_pignistic(fitted):
    src, (X, _, lengths) = fitted
    p = src.predict_proba(X, lengths)
    v = src.evaluate(X).values
    kept = np.arange(X.shape[1])[None] < lengths[:, None]
    np.testing.assert_allclose(p[kept], v[kept][:, 1:3] + v[kept][:, 3:] / 2, rtol=1e-12)
    assert np.isnan(p[~kept]).all()
    np.testing.assert_allclose(p[kept].sum(-1), 1.0)


# -- errors ------------------------------------------------------------------------------------

def test_constructor_errors():
    with pytest.raises(ValueError, match=r"'mode' parameter of DTWSource must be one of"):
        DTWSource("dtw", FRAME, mode="sliding")
    with pytest.raises(ValueError, match=r"'frame' parameter .* at least two hypotheses"):
        DTWSource("dtw", Frame(["only"]))
    with pytest.raises(ValueError, match=r"'temperature' parameter .* > 0. Got -1"):
        DTWSource("dtw", FRAME, temperature=-1)
    with pytest.raises(ValueError, match=r"'window' parameter"):
        DTWSource("dtw", FRAME, window=1.5)


def test_fit_and_use_errors(fitted):
    src, (X, y, lengths) = fitted
    with pytest.raises(NotFittedError, match=r"'dtw' must be fitted before evaluate"):
        DTWSource("dtw", FRAME).evaluate(X[0])
    with pytest.raises(ValueError, match=r"must contain every class.*\[1\].*requesting"):
        DTWSource("dtw", FRAME).fit(X, np.zeros_like(y), lengths)
    with pytest.raises(ValueError, match=r"labels 0..1"):
        DTWSource("dtw", FRAME).fit(X, y + 1, lengths)
    with pytest.raises(ValueError, match=r"'distances' parameter .* \(16, 16\).*\(3, 3\)"):
        DTWSource("dtw", FRAME).fit(X, y, lengths, distances=np.zeros((3, 3)))
    with pytest.raises(ValueError, match=r"needs at least one training segment that is not a"):
        DTWSource("dtw", FRAME).fit(X[:2], y[:2], lengths[:2])
    with pytest.raises(ValueError, match=r"'x' parameter of DTWSource.evaluate must have shape "
                                         r"\(\*lead, T, 2\)"):
        src.evaluate(np.zeros((4, 3)))
    s = pickle.loads(pickle.dumps(src))
    s.reset((2,))
    with pytest.raises(ValueError, match=r"lead shape \(2,\)"):
        s.step(np.zeros(2))
    with pytest.raises(ValueError, match=r"'mask' parameter .* \(5,\)"):
        src.evaluate(np.zeros((5, 2)), mask=np.zeros(4, bool))


def test_repr_shows_fitted_state(fitted):
    src, _ = fitted
    r = repr(src)
    assert r.startswith("DTWSource(name='dtw'") and "fitted: templates" in r
    assert "fitted" not in repr(src.clone())
    assert math.isfinite(src.temperature_)


def test_registered_under_dtw():
    import evidence

    if "dtw" not in evidence.available_sources():
        pytest.skip("entry point metadata not reinstalled yet")
    src = evidence.load_source("dtw", name="d", frame=FRAME)
    assert isinstance(src, DTWSource)


# -- the mapping as a law -------------------------------------------------------------------------

from hypothesis import given, settings  # noqa: E402
from hypothesis import strategies as st  # noqa: E402
from hypothesis.extra.numpy import arrays  # noqa: E402


@settings(max_examples=80, deadline=None)
@given(arrays(float, st.tuples(st.integers(1, 6), st.integers(2, 4)),
              elements=st.one_of(st.floats(0, 50), st.just(np.inf))),
       st.floats(0.01, 10), st.floats(0.01, 10))
def test_mapping_gives_valid_masses_and_keeps_the_nearest(delta, temperature, scale):
    from evidence import Mass

    k = delta.shape[1]
    frame = Frame([f"c{i}" for i in range(k)])
    src = DTWSource("d", frame, temperature=temperature, scale=scale)
    src.temperature_, src.scale_ = temperature, scale
    keep = np.ones(delta.shape[0], bool)
    v = src._values(delta, keep)
    Mass(frame, v)  # validates: non-negative, sums to 1
    singles = v[:, 1 << np.arange(k)]
    nonempty = [m for m in range(1, frame.size) if m not in (1 << np.arange(k)).tolist()
                and m != frame.full]
    assert (v[:, [0] + nonempty] == 0).all()
    finite = np.isfinite(delta).any(axis=1)
    assert (v[~finite, frame.full] == 1.0).all()  # no template reachable: vacuous
    srt = np.sort(delta, axis=1)
    tie = finite & (srt[:, 0] == srt[:, 1])
    np.testing.assert_allclose(v[tie, frame.full], 1.0)  # two nearest equally close: abstain
    # wherever the mass commits to anything (m(Omega) < 1), it backs the nearest template;
    # a margin so small that exp(-margin/s) rounds to 1 abstains row by row
    committed = finite & (srt[:, 0] < srt[:, 1]) & (v[:, frame.full] < 1.0)
    if committed.any():
        best = np.argmin(delta[committed], axis=1)
        assert (np.argmax(singles[committed], axis=1) == best).all()


def test_three_classes():
    rng = np.random.default_rng(12)
    n, length = 18, 8
    y = np.arange(n) % 3
    X = rng.normal(scale=0.2, size=(n, length, 1))
    X[:, :, 0] += (y - 1)[:, None] * np.linspace(0, 2, length)
    frame = Frame(["down", "flat", "up"])
    src = DTWSource("dtw", frame).fit(X, y)
    assert len(src.templates_) == 3 and [y[i] for i in src.template_index_] == [0, 1, 2]
    assert (src.predict(X)[:, -1] == y).mean() >= 0.9
    m = src.evaluate(X)
    assert m.batch_shape == (n, length) and m.values.shape[-1] == 8
    assert check_source(src, X[0]).ok


def test_window_without_a_path_is_vacuous():
    X, y, lengths = toy(length=10)
    X = np.nan_to_num(X)
    src = DTWSource("dtw", FRAME, window=1, temperature=1.0, scale=1.0).fit(X, y)
    q = np.random.default_rng(13).normal(size=(10, 2))
    d = src.prefix_distances(q)
    v = src.evaluate(q).values
    unreachable = np.isinf(d).all(axis=-1)
    assert unreachable[:7].all() and not unreachable[-1]  # |k - 10| > 1 for k < 9
    assert (v[unreachable, 3] == 1.0).all()
