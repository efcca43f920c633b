"""Tests of predictors.dtw: hand-computed cases, a slow reference, laws, equivalences."""

from __future__ import annotations

import pickle

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from predictors import dtw

# The exact (assert_array_equal / ==) comparisons below are exact by construction on every CPU:
# the compiled kernels (scalar, lane, prefix, streaming) do only IEEE adds, subtractions, abs and
# min (correctly rounded, no products to fuse into FMAs), with numba's fastmath off, and sum the
# channels in the same order; c + min(x, y) == min(c + x, c + y) because rounding is monotone.
# Hand-computed cases hold small integers, exact in any order. Comparisons with the numpy
# reference (which sums channels with np.sum) use a tolerance.


def reference_matrix(a: np.ndarray, b: np.ndarray, window: int | None = None) -> np.ndarray:
    """The whole cumulative matrix D, cell by cell, straight from the recurrence."""
    a = np.asarray(a, float).reshape(len(a), -1)
    b = np.asarray(b, float).reshape(len(b), -1)
    n, m = len(a), len(b)
    cost = np.abs(a[:, None, :] - b[None, :, :]).sum(-1)
    d = np.full((n + 1, m + 1), np.inf)
    d[0, 0] = 0.0
    for i in range(n):
        for j in range(m):
            if window is not None and abs(i - j) > window:
                continue
            d[i + 1, j + 1] = cost[i, j] + min(d[i, j + 1], d[i + 1, j], d[i, j])
    return d[1:, 1:]


def reference(a, b, window=None) -> float:
    return float(reference_matrix(a, b, window)[-1, -1])


def seqs(max_len=7, channels=st.integers(1, 3)):
    return channels.flatmap(lambda c: st.tuples(
        arrays(float, st.tuples(st.integers(1, max_len), st.just(c)),
               elements=st.floats(-5, 5, allow_nan=False, width=32)),
        arrays(float, st.tuples(st.integers(1, max_len), st.just(c)),
               elements=st.floats(-5, 5, allow_nan=False, width=32))))


# -- hand-computed ----------------------------------------------------------

A = np.array([[0.0, 0.0], [1.0, 2.0], [3.0, 1.0]])
B = np.array([[0.0, 1.0], [2.0, 2.0], [3.0, 0.0]])


def test_hand_computed_3x2():
    # frame costs c(i, j) = |a_i1 - b_j1| + |a_i2 - b_j2|:
    #         b0  b1  b2
    #   a0     1   4   3
    #   a1     2   1   4
    #   a2     3   2   1
    # cumulative D (min of up, left, diagonal, plus cost):
    #   row 0: 1, 5, 8
    #   row 1: 3, 2, 6
    #   row 2: 6, 4, 3
    expected = np.array([[1, 5, 8], [3, 2, 6], [6, 4, 3]], float)
    np.testing.assert_array_equal(reference_matrix(A, B), expected)
    assert dtw.distance(A, B) == 3.0
    np.testing.assert_array_equal(dtw.prefix_distances(A, B), [8.0, 6.0, 3.0])
    np.testing.assert_array_equal(dtw.prefix_distances(A, B, open_end=True), [1.0, 2.0, 3.0])
    # band of width 0 forces the diagonal: 1 + 1 + 1
    assert dtw.distance(A, B, window=0) == 3.0
    # a band of 0 on unequal lengths has no path
    assert dtw.distance(A, B[:2], window=0) == np.inf


def test_hand_computed_unequal_lengths():
    a = np.array([[1.0], [2.0], [3.0]])
    b = np.array([[1.0], [3.0]])
    # costs [[0,2],[1,1],[2,0]]; D = [[0,2],[1,1],[3,1]]
    assert dtw.distance(a, b) == 1.0
    np.testing.assert_array_equal(dtw.prefix_distances(a, b), [2.0, 1.0, 1.0])
    assert dtw.distance(a, b, window=1) == 1.0


def test_one_dimensional_input_is_one_channel():
    assert dtw.distance([1.0, 2.0, 3.0], [1.0, 3.0]) == 1.0


# -- against the reference ---------------------------------------------------

@settings(max_examples=60, deadline=None)
@given(seqs(), st.one_of(st.none(), st.integers(0, 4)))
def test_distance_equals_reference(pair, window):
    a, b = pair
    assert dtw.distance(a, b, window=window) == pytest.approx(reference(a, b, window), rel=1e-12)


@settings(max_examples=60, deadline=None)
@given(seqs())
def test_symmetric_bit_for_bit(pair):
    a, b = pair
    assert dtw.distance(a, b) == dtw.distance(b, a)


@settings(max_examples=50, deadline=None)
@given(seqs(), st.one_of(st.none(), st.integers(0, 3)))
def test_prefix_distances_equal_separate_calls(pair, window):
    q, t = pair
    got = dtw.prefix_distances(q, t, window=window)
    want = [dtw.distance(q[:k], t, window=window) for k in range(1, len(q) + 1)]
    np.testing.assert_array_equal(got, want)


@settings(max_examples=50, deadline=None)
@given(seqs(), st.one_of(st.none(), st.integers(0, 3)))
def test_open_end_is_min_over_template_prefixes(pair, window):
    q, t = pair
    got = dtw.prefix_distances(q, t, open_end=True, window=window)
    want = [min(reference(q[:k], t[:j], window) for j in range(1, len(t) + 1))
            for k in range(1, len(q) + 1)]
    np.testing.assert_allclose(got, want, rtol=1e-12)
    # never more than the whole-template distance
    assert (got <= dtw.prefix_distances(q, t, window=window)).all()


def test_zero_on_identity_and_on_time_stretch():
    rng = np.random.default_rng(0)
    a = rng.normal(size=(9, 3))
    assert dtw.distance(a, a) == 0.0
    # time stretching costs nothing: every frame repeated twice
    assert dtw.distance(a, np.repeat(a, 2, axis=0)) == 0.0


# -- batched -----------------------------------------------------------------

def _ragged(rng, n, c, lo=2, hi=9):
    return [rng.normal(size=(int(rng.integers(lo, hi)), c)) for _ in range(n)]


def _padded(segs):
    """The ragged segments as one NaN-padded ``(N, L_max, C)`` array, and their lengths."""
    lens = np.array([len(s) for s in segs])
    pad = np.full((len(segs), lens.max(), segs[0].shape[1]), np.nan)
    for i, s in enumerate(segs):
        pad[i, : len(s)] = s
    return pad, lens


@pytest.mark.parametrize("n_jobs", [1, 2, 3])
def test_pairwise_equals_distance_for_ragged_list(n_jobs):
    rng = np.random.default_rng(1)
    segs = _ragged(rng, 7, 2)
    got = dtw.pairwise(segs, n_jobs=n_jobs)
    want = np.array([[dtw.distance(a, b) for b in segs] for a in segs])
    np.testing.assert_array_equal(got, want)
    np.testing.assert_array_equal(got, got.T)
    np.testing.assert_array_equal(np.diag(got), 0.0)


def test_pairwise_padded_equals_list():
    rng = np.random.default_rng(2)
    segs = _ragged(rng, 6, 3)
    pad, lens = _padded(segs)
    np.testing.assert_array_equal(dtw.pairwise(pad, lens), dtw.pairwise(segs))
    np.testing.assert_array_equal(dtw.pairwise(pad, lens, window=3), dtw.pairwise(segs, window=3))


def test_pairwise_small_inputs():
    assert dtw.pairwise([]).shape == (0, 0)
    np.testing.assert_array_equal(dtw.pairwise([np.ones((3, 2))]), [[0.0]])


@pytest.mark.parametrize("open_end", [False, True])
@pytest.mark.parametrize("n_jobs", [1, 2])
def test_prefix_distances_many_equals_single(open_end, n_jobs):
    rng = np.random.default_rng(3)
    segs = _ragged(rng, 5, 2)
    pad, lens = _padded(segs)
    templates = _ragged(rng, 3, 2)
    got = dtw.prefix_distances_many(pad, lens, templates, open_end=open_end, n_jobs=n_jobs)
    assert got.shape == (5, 3, lens.max())
    for i, s in enumerate(segs):
        for k, t in enumerate(templates):
            np.testing.assert_array_equal(got[i, k, : lens[i]],
                                          dtw.prefix_distances(s, t, open_end=open_end))
            assert np.isnan(got[i, k, lens[i]:]).all()


def test_prefix_distances_many_template_array_and_no_lengths():
    rng = np.random.default_rng(4)
    q = rng.normal(size=(3, 4, 2))
    t = rng.normal(size=(2, 5, 2))
    got = dtw.prefix_distances_many(q, None, t)
    np.testing.assert_array_equal(got[2, 1], dtw.prefix_distances(q[2], t[1]))


# -- streaming ---------------------------------------------------------------

@pytest.mark.parametrize("lead", [(), (3,), (2, 2)])
@pytest.mark.parametrize("open_end", [False, True])
def test_streaming_equals_batch(lead, open_end):
    rng = np.random.default_rng(5)
    templates = _ragged(rng, 2, 3)
    x = rng.normal(size=lead + (6, 3))
    state = dtw.PrefixState(templates, lead, open_end=open_end, window=4)
    got = np.stack([state.step(x[..., t, :]) for t in range(6)], axis=-1)  # lead + (K, T)
    flat = x.reshape(-1, 6, 3)
    want = dtw.prefix_distances_many(flat, None, templates, open_end=open_end, window=4)
    np.testing.assert_array_equal(got.reshape(want.shape), want)
    np.testing.assert_array_equal(state.counts, np.full(lead, 6))


def test_streaming_skipped_frame_leaves_programme_unchanged():
    rng = np.random.default_rng(6)
    templates = _ragged(rng, 2, 2)
    x = rng.normal(size=(2, 5, 2))
    state = dtw.PrefixState(templates, (2,))
    outs = []
    for t in range(5):
        keep = np.array([True, t != 2])
        outs.append(state.step(np.where(keep[:, None], x[:, t], np.nan), keep))
    assert np.isnan(outs[2][1]).all()
    # stream 1 equals the query with frame 2 left out
    left_out = np.delete(x[1], 2, axis=0)
    want = dtw.prefix_distances_many(left_out[None], None, templates)[0]
    got = np.stack([outs[t][1] for t in (0, 1, 3, 4)], axis=-1)
    np.testing.assert_array_equal(got, want)


def test_prefix_state_pickles_mid_stream():
    rng = np.random.default_rng(7)
    templates = _ragged(rng, 2, 2)
    state = dtw.PrefixState(templates)
    state.step(rng.normal(size=2))
    clone = pickle.loads(pickle.dumps(state))
    frame = rng.normal(size=2)
    np.testing.assert_array_equal(clone.step(frame), state.step(frame))
    assert "n_templates=2" in repr(state)


# -- agreement with a peer ---------------------------------------------------

def test_equals_dtw_python_cityblock():
    dtw_python = pytest.importorskip("dtw")
    rng = np.random.default_rng(8)
    for _ in range(5):
        a = rng.normal(size=(int(rng.integers(3, 12)), 4))
        b = rng.normal(size=(int(rng.integers(3, 12)), 4))
        # symmetric1 is the unweighted step pattern; dtw-python's default
        # (symmetric2) weights the diagonal step twice
        peer = dtw_python.dtw(a, b, dist_method="cityblock", step_pattern="symmetric1",
                              distance_only=True).distance
        assert dtw.distance(a, b) == pytest.approx(peer, rel=1e-12)


# -- errors ------------------------------------------------------------------

def test_errors_name_the_parameter():
    with pytest.raises(ValueError, match=r"'b' parameter of predictors.dtw.distance must have 2 "
                                         r"channels.*Got 3"):
        dtw.distance(np.zeros((3, 2)), np.zeros((3, 3)))
    with pytest.raises(ValueError, match=r"'a' parameter .* must be finite"):
        dtw.distance([np.nan, 1.0], [1.0])
    with pytest.raises(ValueError, match=r"'window' parameter .* None or an int >= 0. Got -1"):
        dtw.distance([1.0], [1.0], window=-1)
    with pytest.raises(ValueError, match=r"'query' parameter .* \(frames, channels\).*\(2, 2, 2\)"):
        dtw.prefix_distances(np.zeros((2, 2, 2)), np.zeros((2, 2)))
    with pytest.raises(ValueError, match=r"'a' parameter .* at least one frame"):
        dtw.distance(np.zeros((0, 2)), np.zeros((1, 2)))
    with pytest.raises(ValueError, match=r"'lengths' parameter of predictors.dtw.pairwise must lie"):
        dtw.pairwise(np.zeros((2, 3, 1)), np.array([1, 4]))
    with pytest.raises(ValueError, match=r"'lengths' parameter .* only for a padded"):
        dtw.pairwise([np.zeros((2, 1))], [2])
    with pytest.raises(ValueError, match=r"'segments\[1\]' parameter .* must have 1 channels"):
        dtw.pairwise([np.zeros((2, 1)), np.zeros((2, 2))])
    with pytest.raises(ValueError, match=r"'n_jobs' parameter .* Got 0"):
        dtw.pairwise([np.zeros((2, 1))] * 2, n_jobs=0)
    with pytest.raises(ValueError, match=r"'queries' parameter .* finite within each query"):
        dtw.prefix_distances_many(np.full((1, 3, 1), np.nan), [2], [np.zeros((2, 1))])
    with pytest.raises(ValueError, match=r"'templates' parameter .* 2 channels like the queries"):
        dtw.prefix_distances_many(np.zeros((1, 3, 2)), None, [np.zeros((2, 1))])
    state = dtw.PrefixState([np.zeros((2, 2))], (3,))
    with pytest.raises(ValueError, match=r"'frame' parameter .* shape \(3, 2\). Got \(2,\)"):
        state.step(np.zeros(2))


# -- the cache fallback --------------------------------------------------------

def test_jit_falls_back_without_a_cache_locator():
    # A function compiled from a string has no source file, so numba has no cache
    # locator for it: exactly the situation of a read-only install without a
    # user cache directory. The decorator must still give a working kernel.
    namespace: dict = {}
    exec("def f(x):\n    return x + 1.0\n", namespace)
    was = dtw.CACHE_ENABLED
    try:
        kernel = dtw._jit(namespace["f"])
        assert kernel(1.0) == 2.0
        assert dtw.CACHE_ENABLED is False
    finally:
        dtw.CACHE_ENABLED = was


# -- lane kernels: many groups, ragged lengths, windows ---------------------------

@pytest.mark.parametrize("window", [None, 2])
def test_pairwise_many_lane_groups_equal_scalar_distance(window):
    rng = np.random.default_rng(9)
    segs = _ragged(rng, 21, 3, lo=1, hi=12)  # three lane groups, ragged
    got = dtw.pairwise(segs, window=window, n_jobs=2)
    want = np.array([[dtw.distance(a, b, window=window) for b in segs] for a in segs])
    np.testing.assert_array_equal(got, want)


@pytest.mark.parametrize("open_end", [False, True])
@pytest.mark.parametrize("window", [None, 1])
def test_prefix_many_lane_groups_equal_scalar_kernel(open_end, window):
    rng = np.random.default_rng(10)
    segs = _ragged(rng, 19, 2, lo=1, hi=10)
    pad, lens = _padded(segs)
    templates = _ragged(rng, 3, 2, lo=1, hi=8)
    got = dtw.prefix_distances_many(pad, lens, templates, open_end=open_end, window=window)
    for i, s in enumerate(segs):
        for k, t in enumerate(templates):
            np.testing.assert_array_equal(
                got[i, k, : lens[i]], dtw.prefix_distances(s, t, open_end=open_end, window=window))


def test_left_out_frames_equal_removed_frames():
    rng = np.random.default_rng(11)
    x = rng.normal(size=(12, 6, 2))
    keep = rng.random((12, 6)) > 0.3
    keep[:, 0] = True
    templates = _ragged(rng, 2, 2)
    got = dtw._prefix_many(x, keep, templates, False, -1, 2)
    assert np.isnan(got.transpose(0, 2, 1)[~keep]).all()
    for i in range(12):
        want = dtw.prefix_distances_many(x[i][keep[i]][None], None, templates)[0]
        np.testing.assert_array_equal(got[i][:, keep[i]], want)


@pytest.mark.slow
def test_no_cache_locator_compiles_in_memory():
    # On a read-only install numba finds no cache locator at all (no writable
    # __pycache__, no writable user cache). Restricting numba to the IPython
    # locator, which never applies outside IPython, gives exactly that state
    # (chmod cannot: the tests may run as root). The module must import, compile
    # in memory and agree.
    import os
    import subprocess
    import sys

    env = dict(os.environ, NUMBA_CACHE_LOCATOR_CLASSES="IPythonCacheLocator")
    env.pop("NUMBA_CACHE_DIR", None)
    code = ("import numpy as np; from predictors import dtw; "
            "a = np.array([[0., 0.], [1., 2.], [3., 1.]]); b = np.array([[0., 1.], [2., 2.], [3., 0.]]); "
            "print(dtw.CACHE_ENABLED, dtw.distance(a, b), dtw.pairwise([a, b])[0, 1], "
            "dtw.prefix_distances_many(a[None], None, [b])[0, 0, -1])")
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True,
                         timeout=600)
    assert out.returncode == 0, out.stderr
    assert out.stdout.split() == ["False", "3.0", "3.0", "3.0"]
