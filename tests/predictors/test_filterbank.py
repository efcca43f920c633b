"""The temporal filter bank: kernels, step and impulse responses, causality, streaming."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from predictors.filterbank import FILTERS, FilterBank, cycles_per_frame, kernel

LEADS = [(), (3,), (2, 3)]
E = math.exp(-0.5)


# -- kernels, hand-computed -----------------------------------------------------
def test_small_kernels_hand_computed():
    assert kernel("identity").tolist() == [1.0]
    assert kernel("sobel").tolist() == [-1.0, 0.0, 1.0]
    # sigma = 1, reach 1: k g(k) / sum(k^2 g) = [-e, 0, e] / 2e
    np.testing.assert_allclose(kernel("dog", sigma=1.0, truncate=1.0), [-0.5, 0.0, 0.5])
    # the 3-tap Laplacian of Gaussian, zero-sum and scaled, is the discrete Laplacian
    np.testing.assert_allclose(kernel("log", sigma=1.0, truncate=1.0), [1.0, -2.0, 1.0])
    # Gabor at a quarter cycle per frame: cos(pi k / 2) and -sin(pi k / 2) under g / sum(g)
    s = 1 + 2 * E + 2 * math.exp(-2.0)
    g = np.array([math.exp(-2), E, 1, E, math.exp(-2)]) / s
    np.testing.assert_allclose(kernel("gabor1", gabor_frequency=0.25, gabor_sigma=1.0,
                                      truncate=2.0), g * np.array([-1, 0, 1, 0, -1]), atol=1e-15)
    np.testing.assert_allclose(kernel("gabor2", gabor_frequency=0.25, gabor_sigma=1.0,
                                      truncate=2.0), g * np.array([0, 1, 0, -1, 0]), atol=1e-15)
    assert kernel("canny").tolist() == kernel("dog").tolist()


def test_default_kernel_lengths_and_moments():
    k = np.arange(-3, 4)
    dog, log = kernel("dog"), kernel("log")
    assert len(dog) == 7 and len(log) == 7 and len(kernel("gabor1")) == 13
    assert abs(dog.sum()) < 1e-15 and abs(np.sum(dog * k) - 1) < 1e-12       # ramp -> 1
    assert abs(log.sum()) < 1e-15 and abs(np.sum(log * k)) < 1e-15          # const, ramp -> 0
    assert abs(np.sum(log * k * k / 2) - 1) < 1e-12                          # t^2/2 -> 1


@pytest.mark.parametrize("name", FILTERS)
def test_centred_impulse_response_is_reversed_kernel(name):
    fb = FilterBank(filters=(name,), causal=False)
    w = fb.kernels[name]
    h = fb.delays[name]
    T, t0 = 31, 15
    x = np.zeros((T, 1)); x[t0] = 1.0
    y = fb.transform(x)[:, 0]
    expected = np.zeros(T)
    for t in range(T):
        if abs(t0 - t) <= h:
            expected[t] = w[t0 - t + h]  # y[t] = w[t0 - t]
    np.testing.assert_allclose(y, expected, atol=1e-15)


@pytest.mark.parametrize("name", FILTERS)
def test_causal_response_is_centred_response_delayed(name):
    rng = np.random.default_rng(0)
    x = rng.normal(size=(40, 2))
    c = FilterBank(filters=(name,), causal=True).transform(x)
    n = FilterBank(filters=(name,), causal=False).transform(x)
    h = kernel(name).size // 2
    np.testing.assert_allclose(c[2 * h:], n[h:40 - h], atol=1e-12)


def test_step_responses_hand_computed():
    x = np.array([0, 0, 0, 0, 1, 1, 1, 1], dtype=float)[:, None]
    sob_c = FilterBank(filters=("sobel",), causal=False).transform(x)[:, 0]
    np.testing.assert_allclose(sob_c, [0, 0, 0, 1, 1, 0, 0, 0])
    sob = FilterBank(filters=("sobel",)).transform(x)[:, 0]
    np.testing.assert_allclose(sob, [0, 0, 0, 0, 1, 1, 0, 0])
    dog = FilterBank(filters=("dog",), truncate=1.0).transform(x)[:, 0]  # w = [-.5, 0, .5]
    np.testing.assert_allclose(dog, [0, 0, 0, 0, 0.5, 0.5, 0, 0])
    log = FilterBank(filters=("log",), truncate=1.0, causal=False).transform(x)[:, 0]
    np.testing.assert_allclose(log, [0, 0, 0, 1, -1, 0, 0, 0], atol=1e-12)
    ident = FilterBank(filters=("identity",)).transform(x)[:, 0]
    np.testing.assert_allclose(ident, x[:, 0])


def test_gabor_step_response_hand_computed():
    # gabor1 with 3 taps at f = 0.25 is [0, g0, 0]: the step scaled by the centre weight
    fb = FilterBank(filters=("gabor1", "gabor2"), gabor_frequency=0.25, gabor_sigma=1.0,
                    truncate=1.0, causal=False)
    x = np.array([0, 0, 1, 1], dtype=float)[:, None]
    y = fb.transform(x)
    g0, g1 = 1 / (1 + 2 * E), E / (1 + 2 * E)
    np.testing.assert_allclose(y[:, 0], [0, 0, g0, g0], atol=1e-15)
    # gabor2 = g * [-sin(-pi/2), 0, -sin(pi/2)] = [g1, 0, -g1] -> y[t] = g1 x[t-1] - g1 x[t+1]
    np.testing.assert_allclose(y[:, 1], [0, -g1, -g1, 0], atol=1e-15)


def test_constant_signal_edges_replicated():
    x = np.full((6, 2), 3.0)
    y = FilterBank(causal=False).transform(x).reshape(6, 2, 6)
    # identity keeps it, the derivative filters give 0, even Gabor gives 3 * sum(w)
    np.testing.assert_allclose(y[..., 0], 3.0)
    np.testing.assert_allclose(y[..., 1:4], 0.0, atol=1e-12)
    np.testing.assert_allclose(y[..., 4], 3.0 * kernel("gabor1").sum())


@settings(max_examples=25, deadline=None)
@given(st.integers(1, 20), st.integers(0, 10**6))
def test_causal_prefix_uses_only_past_frames(k, seed):
    rng = np.random.default_rng(seed)
    x = rng.normal(size=(2, 20, 3))
    fb = FilterBank()
    full = fb.transform(x)
    prefix = fb.transform(x[:, :k])
    np.testing.assert_allclose(prefix, full[:, :k], rtol=1e-12, atol=1e-12)
    future_changed = x.copy(); future_changed[:, k:] = 99.0
    np.testing.assert_allclose(fb.transform(future_changed)[:, :k], full[:, :k], atol=1e-12)


@pytest.mark.parametrize("causal", [True, False])
def test_padding_equals_segment_alone(causal):
    rng = np.random.default_rng(1)
    lengths = np.array([9, 4, 1])
    x = rng.normal(size=(3, 9, 2))
    x_pad = x.copy()
    for i, L in enumerate(lengths):
        x_pad[i, L:] = np.nan
    fb = FilterBank(causal=causal)
    out = fb.transform(x_pad, lengths)
    for i, L in enumerate(lengths):
        np.testing.assert_allclose(out[i, :L], fb.transform(x[i, :L]), atol=1e-12)
        assert np.isnan(out[i, L:]).all()


@pytest.mark.parametrize("lead", LEADS)
def test_streaming_equals_batch(lead):
    rng = np.random.default_rng(2)
    x = rng.normal(size=lead + (25, 3))
    fb = FilterBank()
    fb.reset(lead)
    stream = np.stack([fb.step(x[..., t, :]) for t in range(25)], axis=-2)
    np.testing.assert_allclose(stream, fb.transform(x), rtol=1e-12, atol=1e-12)
    fb.reset(lead)  # reset really forgets
    again = np.stack([fb.step(x[..., t, :]) for t in range(3)], axis=-2)
    np.testing.assert_allclose(again, fb.transform(x[..., :3, :]), atol=1e-12)


def test_shapes_and_names():
    fb = FilterBank(filters=("identity", "gabor2"))
    assert fb.transform(np.zeros((2, 5, 3))).shape == (2, 5, 6)
    assert fb.feature_names(["a.x", "b.y"]) == ["a.x+identity", "a.x+gabor2",
                                                "b.y+identity", "b.y+gabor2"]
    rng = np.random.default_rng(3)
    x = rng.normal(size=(4, 3))
    y = fb.transform(x)
    np.testing.assert_allclose(y[:, 2], x[:, 1])  # channel-major: feature c * Q + q
    assert FilterBank(**fb.get_params()).get_params() == fb.get_params()


def test_errors_name_parameter_and_expectation():
    with pytest.raises(ValueError, match="'filters' parameter of FilterBank must name filters"):
        FilterBank(filters=("sobel", "median"))
    with pytest.raises(ValueError, match="distinct"):
        FilterBank(filters=("sobel", "sobel"))
    with pytest.raises(ValueError, match=r"'gabor_frequency' .* cycles per frame, in \(0, 0.5\)"):
        FilterBank(gabor_frequency=5.0)  # the paper's 100 Hz at 20 Hz frames
    with pytest.raises(ValueError, match="Nyquist limit of 10 Hz"):
        cycles_per_frame(100.0, 20.0)
    assert cycles_per_frame(2.5, 20.0) == 0.125
    with pytest.raises(ValueError, match="causal=False.*cannot stream"):
        FilterBank(causal=False).reset()
    with pytest.raises(ValueError, match="'sigma' parameter of kernel"):
        FilterBank(sigma=0.0)
