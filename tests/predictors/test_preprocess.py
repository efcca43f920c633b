"""EWMA, Kalman smoothing with gap bridging, and normalisation (predictors.preprocess)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from evidence.exceptions import NotFittedError
from predictors.preprocess import (
    EWMASmoother,
    KalmanSmoother,
    Standardizer,
    ewma,
    infer_lengths,
    kalman_smooth,
    valid_frames,
)

LEADS = [(), (3,), (2, 3)]


# -- oracles: one column at a time, the obvious way -------------------------
def naive_ewma(col, alpha, max_gap):
    s, gap, out = None, 0, []
    for r in col:
        if np.isfinite(r):
            s = r if s is None else alpha * r + (1 - alpha) * s
            gap = 0
            out.append(s)
        else:
            gap += 1
            out.append(s if s is not None and gap <= max_gap else np.nan)
    return np.array(out, dtype=float)


def filterpy_cv(col, q, r, v0, rts=False):
    from filterpy.common import Q_discrete_white_noise
    from filterpy.kalman import KalmanFilter

    kf = KalmanFilter(dim_x=2, dim_z=1)
    kf.F = np.array([[1.0, 1.0], [0.0, 1.0]])
    kf.H = np.array([[1.0, 0.0]])
    kf.R = np.array([[r]])
    kf.Q = Q_discrete_white_noise(dim=2, dt=1.0, var=q)
    first = int(np.flatnonzero(np.isfinite(col))[0])
    kf.x = np.array([[col[first]], [0.0]])
    kf.P = np.diag([r, v0])
    xs, Ps = [kf.x.copy()], [kf.P.copy()]
    for z in col[first + 1:]:
        kf.predict()
        kf.update(None if not np.isfinite(z) else np.array([[z]]))
        xs.append(kf.x.copy()); Ps.append(kf.P.copy())
    xs, Ps = np.array(xs), np.array(Ps)
    if rts:
        xs, _, _, _ = kf.rts_smoother(xs, Ps)
    out = np.full(len(col), np.nan)
    out[first:] = xs[:, 0, 0]
    return out


def random_signal(rng, lead, T, C, p_missing=0.0):
    x = rng.normal(size=lead + (T, C)).cumsum(axis=-2)
    if p_missing:
        x[rng.random(x.shape) < p_missing] = np.nan
    return x


# -- EWMA --------------------------------------------------------------------
def test_ewma_step_and_impulse_hand_computed():
    step = np.array([[0.0], [1.0], [1.0], [1.0]])
    assert np.allclose(ewma(step, 0.2)[:, 0], [0.0, 0.2, 0.36, 0.488])
    impulse = np.array([[1.0], [0.0], [0.0], [0.0]])
    assert np.allclose(ewma(impulse, 0.2)[:, 0], [1.0, 0.8, 0.64, 0.512])


def test_ewma_starts_at_first_value():
    x = np.array([[5.0, -3.0], [5.0, -3.0]])
    np.testing.assert_allclose(ewma(x, 0.2), x, rtol=1e-15)


def test_ewma_alpha_one_is_identity():
    rng = np.random.default_rng(0)
    x = rng.normal(size=(4, 7, 3))
    assert np.allclose(ewma(x, 1.0), x)


@pytest.mark.parametrize("lead", LEADS)
def test_ewma_equals_loop_over_columns_with_gaps(lead):
    rng = np.random.default_rng(1)
    x = random_signal(rng, lead, 12, 2, p_missing=0.3)
    out = ewma(x, 0.3, max_gap=2)
    assert out.shape == x.shape
    cols_x = np.moveaxis(x, -2, -1).reshape(-1, 12)
    cols_o = np.moveaxis(out, -2, -1).reshape(-1, 12)
    for cx, co in zip(cols_x, cols_o):
        np.testing.assert_allclose(co, naive_ewma(cx, 0.3, 2), equal_nan=True)


@settings(max_examples=40, deadline=None)
@given(st.integers(1, 15), st.integers(0, 4), st.floats(0.05, 1.0), st.integers(0, 10**6),
       st.floats(0.0, 0.6))
def test_ewma_law_equals_recursion(T, max_gap, alpha, seed, p_missing):
    rng = np.random.default_rng(seed)
    x = random_signal(rng, (2,), T, 3, p_missing)
    out = ewma(x, alpha, max_gap=max_gap)
    for i in range(2):
        for c in range(3):
            np.testing.assert_allclose(out[i, :, c], naive_ewma(x[i, :, c], alpha, max_gap),
                                       rtol=1e-10, atol=1e-10, equal_nan=True)


def test_ewma_mask_equals_nan():
    rng = np.random.default_rng(2)
    x = random_signal(rng, (3,), 10, 2)
    mask = rng.random((3, 10)) < 0.3
    x_nan = np.where(mask[..., None], np.nan, x)
    np.testing.assert_allclose(ewma(x, mask=mask), ewma(x_nan), equal_nan=True)
    # a per-entry mask drops only that channel
    m2 = np.zeros(x.shape, dtype=bool); m2[0, 3, 1] = True
    out = ewma(x, mask=m2, max_gap=0)
    assert np.isnan(out[0, 3, 1]) and np.isfinite(out[0, 3, 0])


def test_ewma_padding_after_lengths_is_ignored_and_nan():
    rng = np.random.default_rng(3)
    x = random_signal(rng, (3,), 8, 2)
    lengths = np.array([8, 3, 5])
    garbage = x.copy()
    x_pad = x.copy()
    for i, L in enumerate(lengths):
        x_pad[i, L:] = np.nan
        garbage[i, L:] = 1e6
    a, b = ewma(x_pad, lengths=lengths), ewma(garbage, lengths=lengths)
    np.testing.assert_array_equal(a, b)  # exact: frames after lengths never enter the recursion
    assert np.isnan(a[1, 3:]).all() and np.isfinite(a[1, :3]).all()
    # each segment equals its own unpadded EWMA
    for i, L in enumerate(lengths):
        np.testing.assert_allclose(a[i, :L], ewma(x[i, :L]))


def test_ewma_gap_bridging_limit():
    x = np.array([[1.0], [np.nan], [np.nan], [np.nan], [3.0]])
    out = ewma(x, 0.5, max_gap=2)[:, 0]
    np.testing.assert_allclose(out, [1.0, 1.0, 1.0, np.nan, 2.0], equal_nan=True)


def test_ewma_leading_missing_is_nan_then_starts_at_first_value():
    x = np.array([[np.nan], [4.0], [0.0]])
    np.testing.assert_allclose(ewma(x, 0.5)[:, 0], [np.nan, 4.0, 2.0], equal_nan=True)


@pytest.mark.parametrize("lead", LEADS)
@pytest.mark.parametrize("make, seed, T, C, p, tol", [
    (lambda: EWMASmoother(alpha=0.2, max_gap=1), 4, 15, 3, 0.25, dict(rtol=1e-12)),
    (lambda: KalmanSmoother(process_var=0.2, max_gap=1), 7, 12, 2, 0.2,
     dict(rtol=1e-10, atol=1e-12)),
], ids=["ewma", "kalman"])
def test_smoother_streaming_equals_batch(lead, make, seed, T, C, p, tol):
    x = random_signal(np.random.default_rng(seed), lead, T, C, p_missing=p)
    sm = make()
    sm.reset(lead)
    stream = np.stack([sm.step(x[..., t, :]) for t in range(T)], axis=-2)
    np.testing.assert_allclose(stream, sm.transform(x), equal_nan=True, **tol)


@pytest.mark.parametrize("bad", [0.0, -0.1, 1.5, "a", True])
def test_ewma_alpha_errors_name_parameter(bad):
    with pytest.raises(ValueError, match=r"'alpha' parameter of ewma\(\) must be a float in "
                                         r"\(0, 1\]"):
        ewma(np.zeros((3, 1)), bad)


def test_shape_and_lengths_errors():
    with pytest.raises(ValueError, match="'x' parameter of ewma.*at least 2 dimensions"):
        ewma(np.zeros(5))
    with pytest.raises(ValueError, match=r"'lengths' parameter of ewma\(\) must lie in \[1, 4\]"):
        ewma(np.zeros((2, 4, 1)), lengths=[5, 1])
    with pytest.raises(ValueError, match=r"'lengths' parameter .* shape \(2,\)"):
        ewma(np.zeros((2, 4, 1)), lengths=[1, 2, 3])
    with pytest.raises(ValueError, match="'max_gap' parameter"):
        ewma(np.zeros((2, 1)), max_gap=-1)
    with pytest.raises(TypeError, match="'mask' parameter .* boolean"):
        ewma(np.zeros((2, 1)), mask=np.zeros(2))


# -- Kalman ------------------------------------------------------------------
@pytest.mark.parametrize("rts", [False, True])
def test_kalman_equals_filterpy_per_column(rts):
    rng = np.random.default_rng(5)
    x = random_signal(rng, (2,), 14, 2, p_missing=0.2)
    x[:, 0] = rng.normal(size=(2, 2))  # a measurement at frame 0 in every column
    q, r, v0 = 0.05, 0.5, 2.0
    out = kalman_smooth(x, process_var=q, measurement_var=r, initial_velocity_var=v0,
                        max_gap=100, rts=rts)
    for i in range(2):
        for c in range(2):
            np.testing.assert_allclose(out[i, :, c], filterpy_cv(x[i, :, c], q, r, v0, rts),
                                       rtol=1e-8, atol=1e-8)


def test_kalman_late_start_equals_filterpy():
    x = np.array([[np.nan], [np.nan], [1.0], [2.0], [np.nan], [3.5], [5.0]])
    out = kalman_smooth(x, process_var=0.1, measurement_var=0.2, max_gap=10)[:, 0]
    ref = filterpy_cv(x[:, 0], 0.1, 0.2, 1.0)
    np.testing.assert_allclose(out, ref, equal_nan=True)


def test_kalman_bridges_a_gap_by_velocity_not_by_holding():
    ramp = np.arange(10.0)[:, None]
    gap = ramp.copy(); gap[6:8] = np.nan
    k = kalman_smooth(gap, process_var=1e-4, measurement_var=1e-6,
                      initial_velocity_var=100.0, max_gap=2)
    e = ewma(gap, 0.99, max_gap=2)
    assert abs(k[7, 0] - 7.0) < 1e-3      # extrapolated along the ramp
    assert abs(e[7, 0] - 5.0) < 0.02      # the EWMA holds the last value
    k1 = kalman_smooth(gap, max_gap=1)
    assert np.isfinite(k1[6, 0]) and np.isnan(k1[7, 0])


def test_kalman_smooths_noise():
    rng = np.random.default_rng(6)
    truth = np.linspace(0, 5, 200)[:, None]
    noisy = truth + rng.normal(scale=0.5, size=truth.shape)
    err_raw = np.abs(noisy - truth)[20:].mean()
    err_k = np.abs(kalman_smooth(noisy, process_var=1e-4, measurement_var=0.25) - truth)[20:].mean()
    assert err_k < 0.5 * err_raw


def test_kalman_rts_cannot_stream_and_padding():
    with pytest.raises(ValueError, match="rts=True.*cannot stream"):
        KalmanSmoother(rts=True).reset()
    x = np.ones((2, 5, 1)); x[1, 2:] = np.nan
    out = kalman_smooth(x, lengths=[5, 2], rts=True)
    assert np.isnan(out[1, 2:]).all() and np.allclose(out[0], 1.0)
    with pytest.raises(ValueError, match="'process_var' parameter of kalman_smooth"):
        kalman_smooth(x, process_var=0)


# -- normalisation ------------------------------------------------------------
@pytest.mark.parametrize("lead", LEADS)
def test_standardizer_zero_mean_unit_variance(lead):
    rng = np.random.default_rng(8)
    x = rng.normal(loc=3.0, scale=2.0, size=lead + (20, 3))
    z = Standardizer().fit(x).transform(x).reshape(-1, 3)
    np.testing.assert_allclose(z.mean(axis=0), 0.0, atol=1e-12)
    np.testing.assert_allclose(z.std(axis=0), 1.0, rtol=1e-12)  # sigma, not sigma**2


def test_standardizer_divides_by_sigma_not_variance():
    x = np.array([[0.0], [4.0]])  # mean 2, sigma 2, variance 4
    st = Standardizer().fit(x)
    assert st.transform(np.array([[4.0]]))[0, 0] == 1.0


def test_standardizer_uses_only_valid_frames_and_train_statistics():
    train = np.array([[[1.0], [3.0], [np.nan]], [[1.0], [3.0], [np.nan]]])
    st = Standardizer().fit(train, lengths=[2, 2])
    assert st.mean_.tolist() == [2.0] and st.scale_.tolist() == [1.0]
    test = np.array([[[10.0], [12.0], [np.nan]]])
    out = st.transform(test, lengths=[2])
    np.testing.assert_allclose(out[0, :, 0], [8.0, 10.0, np.nan], equal_nan=True)


def test_standardizer_constant_channel_round_trip_and_errors():
    st = Standardizer(["a", "b"]).fit(np.array([[1.0, 7.0], [3.0, 7.0]]))
    assert st.scale_[1] == 1.0
    st2 = Standardizer.from_dict(st.to_dict())
    x = np.array([[5.0, 8.0]])
    assert np.array_equal(st2.transform(x), st.transform(x)) and st2.channels == ["a", "b"]
    assert np.array_equal(st.step(x[0]), st.transform(x)[0])  # exact: elementwise (x - mean) / scale
    with pytest.raises(NotFittedError, match="not fitted"):
        Standardizer().transform(x)
    with pytest.raises(ValueError, match="must have 2 channels .* Got 3"):
        st.transform(np.zeros((1, 3)))
    with pytest.raises(ValueError, match="at least one finite value per channel"):
        Standardizer().fit(np.array([[np.nan, 1.0]]))


def test_valid_frames_and_infer_lengths():
    assert valid_frames([1, 3], 3).tolist() == [[True, False, False], [True, True, True]]
    x = np.full((3, 4, 2), np.nan)
    x[0, :4] = 1; x[1, :2] = 1; x[2, 0, 1] = 1
    assert infer_lengths(x).tolist() == [4, 2, 1]
    assert math.isnan(ewma(x, lengths=[4, 2, 1])[1, 3, 0])
