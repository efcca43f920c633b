"""Multi-dimensional dynamic time warping (MD-DTW) with the L1 frame distance.

The distance of ten Holt et al. (2007) that the paper (Zhou & Wachs, section
IV-C-2) uses as its baseline: two sequences ``a`` ``(n, C)`` and ``b``
``(m, C)`` are aligned by the cumulative cost

.. math::

    D(i, j) = c(i, j) + \\min\\{D(i-1, j),\\ D(i, j-1),\\ D(i-1, j-1)\\},
    \\qquad c(i, j) = \\sum_{k=1}^{C} |a_{ik} - b_{jk}|,

with :math:`D(-1, -1) = 0` and every other cell outside the matrix at
:math:`+\\infty`; ``DTW(a, b) = D(n-1, m-1)``. The step pattern is the standard
symmetric one without weights, and there is no window unless a Sakoe–Chiba
band ``window=w`` is given (only cells with ``|i - j| <= w`` are allowed; when
the lengths differ by more than ``w`` no path exists and the distance is
``inf``).

What this module is for:

- :func:`distance` -- one pair.
- :func:`prefix_distances` -- ``DTW(query[:k], template)`` for every ``k`` from
  ONE dynamic programme (the last column of ``D``: row ``k-1`` of ``D`` is the
  same whatever frames follow), and the open-end variant
  ``min_j DTW(query[:k], template[:j])`` (the minimum of row ``k-1``).
- :func:`pairwise` -- the symmetric all-pairs matrix of a set of segments
  (template selection, eq. 2 of the paper), parallel over pairs.
- :func:`prefix_distances_many` -- every prefix of many queries against a few
  templates, parallel over queries.
- :class:`PrefixState` -- the same programme one query frame at a time
  (streaming), bit-for-bit equal to the batch functions.

The kernels are compiled with numba (``nogil``, no ``fastmath``, so the sums
run in channel order and results are reproducible) and cached on disk where
numba finds a writable cache directory; on a read-only install without one
they are compiled in memory instead. Parallelism is over pairs, by Python
threads running the GIL-free kernels, so the functions are safe to call from
any number of threads (numba's own ``prange`` layers are not).

This module is not a classifier: the nearest-template evidence source built on
it is :class:`predictors.dtw_source.DTWSource`.

References
----------
.. [1] G. A. ten Holt, M. J. T. Reinders, E. A. Hendriks, "Multi-dimensional
   dynamic time warping for gesture recognition", ASCI conference, 2007.
.. [2] H. Sakoe, S. Chiba, "Dynamic programming algorithm optimization for
   spoken word recognition", IEEE Trans. ASSP 26(1), 1978.
.. [3] T. Zhou, J. P. Wachs, "Early prediction for physical human robot
   collaboration in the operating room", Autonomous Robots, 2018 (section
   IV-C-2, eq. 2-4 and 8).

Examples
--------
>>> import numpy as np
>>> from predictors import dtw
>>> a = np.array([[0.0, 0.0], [1.0, 1.0], [2.0, 0.0]])
>>> b = np.array([[0.0, 0.0], [2.0, 1.0]])
>>> float(dtw.distance(a, b))
2.0
>>> dtw.prefix_distances(a, b)
array([3., 1., 2.])
>>> dtw.prefix_distances(a, b, open_end=True)
array([0., 1., 2.])
"""

from __future__ import annotations

import math
import os
from collections.abc import Callable, Sequence
from concurrent.futures import ThreadPoolExecutor
from typing import Any

import numpy as np

from evidence.kernels import compile_kernel

__all__ = [
    "distance",
    "prefix_distances",
    "prefix_distances_many",
    "pairwise",
    "PrefixState",
    "CACHE_ENABLED",
]

#: True when the compiled kernels are cached on disk (a writable cache
#: directory was found); False when they are compiled in memory each session.
CACHE_ENABLED = True


def _jit(func: Callable[..., Any]) -> Any:
    """``numba.njit(cache=True, nogil=True, fastmath=False)``, or without the cache.

    See :func:`evidence.kernels.compile_kernel`: where numba finds no writable
    cache directory (a read-only install in a sandbox) the kernel is
    compiled in memory, once per process, and :data:`CACHE_ENABLED` says so.
    """
    global CACHE_ENABLED
    kernel, cached = compile_kernel(func)
    if not cached:
        CACHE_ENABLED = False
    return kernel


# ---------------------------------------------------------------------------
# kernels
# ---------------------------------------------------------------------------

@_jit
def _band(cur, cells, i, m, window):  # pragma: no cover - compiled
    """Columns ``lo .. hi-1`` of row ``i`` inside the band ``|i - j| <= window`` of ``m`` columns.

    ``window < 0`` (no window): every column. With a window, the first
    ``cells`` cells of the row buffer ``cur`` are set to inf first, so those
    outside the band stay inf.
    """
    if window < 0:
        return 0, m
    for j in range(cells):
        cur[j] = np.inf
    return max(0, i - window), min(m, i + window + 1)


@_jit
def _advance_row(prev, cur, q, tT, t0, m, i, window):  # pragma: no cover - compiled
    """Row ``i`` of the cumulative matrix from row ``i-1`` (``prev``) into ``cur``.

    ``q`` is query frame ``i`` ``(C,)``; the template is columns
    ``t0 .. t0+m-1`` of ``tT`` ``(C, total)`` (channels first, so the cost of a
    whole row is computed with unit stride). ``window < 0`` means no window.
    """
    inf = np.inf
    lo, hi = _band(cur, m, i, m, window)
    for j in range(lo, hi):
        cur[j] = 0.0
    n_ch = q.shape[0]
    for c in range(n_ch):
        qc = q[c]
        for j in range(lo, hi):
            cur[j] += abs(qc - tT[c, t0 + j])
    if i == 0:
        # D(0, j) = c(0, j) + D(0, j-1), with D(-1, -1) = 0
        acc = 0.0
        for j in range(lo, hi):
            acc = cur[j] + acc
            cur[j] = acc
    else:
        left = inf
        for j in range(lo, hi):
            best = prev[j]
            if j > 0 and prev[j - 1] < best:
                best = prev[j - 1]
            if left < best:
                best = left
            left = cur[j] + best
            cur[j] = left
    return lo, hi


@_jit
def _row_value(cur, m, lo, hi, open_end):  # pragma: no cover - compiled
    """What a finished row reports: ``D(i, m-1)``, or ``min_j D(i, j)`` (open end)."""
    if not open_end:
        return cur[m - 1]
    best = np.inf
    for j in range(lo, hi):
        if cur[j] < best:
            best = cur[j]
    return best


@_jit
def _pair_kernel(data, dataT, offsets, lengths, ii, jj, start, stride, window, out):  # pragma: no cover
    """``out[p] = DTW(segment ii[p], segment jj[p])`` for ``p = start, start+stride, ...``."""
    max_len = 1
    for k in range(lengths.shape[0]):
        if lengths[k] > max_len:
            max_len = lengths[k]
    buf = np.empty((2, max_len))
    for p in range(start, ii.shape[0], stride):
        a = ii[p]
        b = jj[p]
        oa = offsets[a]
        n = lengths[a]
        ob = offsets[b]
        m = lengths[b]
        prev = buf[0]
        cur = buf[1]
        for i in range(n):
            _advance_row(prev, cur, data[oa + i], dataT, ob, m, i, window)
            prev, cur = cur, prev
        out[p] = prev[m - 1]


@_jit
def _prefix_kernel(queries, keep, tT, t_off, t_len, window, open_end, start, stride, out):  # pragma: no cover
    """Every prefix of ``queries[n]`` against every template, for ``n = start, start+stride, ...``.

    ``queries`` ``(N, L, C)``; ``keep`` ``(N, L)`` says which frames enter the
    programme (a frame that does not is skipped: its output is NaN and the next
    kept frame continues from the last kept row). ``out`` ``(N, K, L)``.
    """
    n_q = queries.shape[0]
    n_t = t_len.shape[0]
    n_frames = queries.shape[1]
    max_len = 1
    for k in range(n_t):
        if t_len[k] > max_len:
            max_len = t_len[k]
    buf = np.empty((2, max_len))
    for n in range(start, n_q, stride):
        for k in range(n_t):
            m = t_len[k]
            t0 = t_off[k]
            prev = buf[0]
            cur = buf[1]
            i = 0
            for t in range(n_frames):
                if not keep[n, t]:
                    out[n, k, t] = np.nan
                    continue
                lo, hi = _advance_row(prev, cur, queries[n, t], tT, t0, m, i, window)
                out[n, k, t] = _row_value(cur, m, lo, hi, open_end)
                prev, cur = cur, prev
                i += 1


@_jit
def _step_kernel(rows, counts, frames, keep, tT, t_off, t_len, window, open_end, out):  # pragma: no cover
    """One streaming step: advance ``rows[b, k]`` by ``frames[b]`` where ``keep[b]``.

    ``rows`` ``(B, K, max_len)`` holds the last row of each programme and
    ``counts`` ``(B,)`` how many frames each has consumed; ``out`` ``(B, K)``.
    """
    n_b = rows.shape[0]
    n_t = t_len.shape[0]
    cur = np.empty(rows.shape[2])
    for b in range(n_b):
        if not keep[b]:
            for k in range(n_t):
                out[b, k] = np.nan
            continue
        i = counts[b]
        for k in range(n_t):
            m = t_len[k]
            lo, hi = _advance_row(rows[b, k], cur, frames[b], tT, t_off[k], m, i, window)
            out[b, k] = _row_value(cur, m, lo, hi, open_end)
            for j in range(m):
                rows[b, k, j] = cur[j]
        counts[b] = i + 1


# Lanes. Along a row the recurrence is a chain of dependent min-and-add steps,
# so one programme at a time runs at the latency of that chain. Here _W
# programmes that share their row sequence run side by side, column j of
# programme l at index j * _W + l: the frame costs and the up/diagonal minimum
# are long unit-stride loops (SIMD), and the left-neighbour chain has _W
# independent strands. Each lane does the operations of _advance_row in the
# same order (cost summed in channel order; c + min(x, y, z) computed as
# min(c + min(x, y), c + z), which rounds identically because rounding is
# monotone), so every result is bit-for-bit the scalar one.
_W = 8


@_jit
def _lane_block(a, bp, m_pad, window, open_end, cost, tmp, prev, cur, colmin):  # pragma: no cover
    """All rows of ``_W`` programmes with rows ``a`` ``(n, C)`` and lane-packed columns.

    ``bp`` ``(C, >= m_pad * _W)`` holds the column sequences, channels first,
    column ``j`` of lane ``l`` at ``j * _W + l``. Returns the buffer that holds
    the last row; with ``open_end`` ``colmin`` receives the minimum of every
    column over all rows.
    """
    n, n_ch = a.shape
    inf = np.inf
    width_all = m_pad * _W
    if open_end:
        for idx in range(width_all):
            colmin[idx] = inf
    for r in range(n):
        lo, hi = _band(cur, width_all, r, m_pad, window)
        a0 = lo * _W
        a1 = hi * _W
        width = a1 - a0
        if width > 0:
            cs = cost[a0:a1]
            for idx in range(width):
                cs[idx] = 0.0
            c = 0
            while c + 4 <= n_ch:  # four channels per pass, still summed in channel order
                q0 = a[r, c]
                q1 = a[r, c + 1]
                q2 = a[r, c + 2]
                q3 = a[r, c + 3]
                r0 = bp[c, a0:a1]
                r1 = bp[c + 1, a0:a1]
                r2 = bp[c + 2, a0:a1]
                r3 = bp[c + 3, a0:a1]
                for idx in range(width):
                    s = cs[idx]
                    s += abs(q0 - r0[idx])
                    s += abs(q1 - r1[idx])
                    s += abs(q2 - r2[idx])
                    s += abs(q3 - r3[idx])
                    cs[idx] = s
                c += 4
            while c < n_ch:
                qc = a[r, c]
                rc = bp[c, a0:a1]
                for idx in range(width):
                    cs[idx] += abs(qc - rc[idx])
                c += 1
            if r == 0:  # lo == 0 here: D(0, j) = c(0, j) + D(0, j-1)
                for idx in range(_W):
                    cur[idx] = cost[idx]
                for j in range(1, hi):
                    base = j * _W
                    for ln in range(_W):
                        cur[base + ln] = cost[base + ln] + cur[base - _W + ln]
            else:
                start = a0
                if lo == 0:
                    for idx in range(_W):
                        cur[idx] = cost[idx] + prev[idx]
                    start = _W
                if a1 > start:
                    k = a1 - start
                    cc = cost[start:a1]
                    tt = tmp[start:a1]
                    pu = prev[start:a1]
                    pd = prev[start - _W:a1 - _W]
                    for idx in range(k):
                        x = pu[idx]
                        y = pd[idx]
                        if y < x:
                            x = y
                        tt[idx] = cc[idx] + x
                    for j in range(start // _W, hi):
                        base = j * _W
                        for ln in range(_W):
                            u = tmp[base + ln]
                            v = cost[base + ln] + cur[base - _W + ln]
                            if v < u:
                                u = v
                            cur[base + ln] = u
        if open_end:
            for idx in range(width_all):
                if cur[idx] < colmin[idx]:
                    colmin[idx] = cur[idx]
        prev, cur = cur, prev
    return prev


@_jit
def _pairwise_lanes(data, offsets, lens, order, bp, m_pad, window, start, stride, out):  # pragma: no cover
    """Upper triangle of the pairwise matrix, row ``i = start, start+stride, ...`` at a time.

    Segments are sorted by length (``order``); lane group ``g`` holds sorted
    segments ``_W g .. _W g + _W - 1`` in ``bp[g]``. Row ``i`` (sorted) is
    compared with every lane group holding a sorted index above ``i``;
    ``out[order[i], order[s]]`` for sorted ``i < s``.
    """
    n = order.shape[0]
    width = bp.shape[2]
    cost = np.empty(width)
    tmp = np.empty(width)
    b0 = np.full(width, np.inf)
    b1 = np.full(width, np.inf)
    colmin = np.empty(1)
    for i in range(start, n, stride):
        a = order[i]
        rows = data[offsets[a]: offsets[a] + lens[a]]
        for g in range((i + 1) // _W, bp.shape[0]):
            last = _lane_block(rows, bp[g], m_pad[g], window, False, cost, tmp, b0, b1, colmin)
            for ln in range(_W):
                s = g * _W + ln
                if s >= n:
                    break
                if s > i:
                    b = order[s]
                    out[a, b] = last[(lens[b] - 1) * _W + ln]


@_jit
def _prefix_lanes(tdata, t_off, t_len, bp, m_pad, counts, window, open_end, start, stride, out):  # pragma: no cover
    """Every prefix of every query against every template; work item ``w = g * K + k``.

    The programme is run transposed -- template frames as rows, the lane group
    ``g`` of queries as columns -- so that its last row holds
    ``DTW(query[:p], template)`` for every prefix length ``p`` (and, open end,
    the column minima hold ``min_i DTW(query[:p], template[:i])``).
    ``out[_W g + l, k, p - 1]`` for ``p = 1 .. counts[_W g + l]``.
    """
    n_t = t_len.shape[0]
    n_q = counts.shape[0]
    width = bp.shape[2]
    cost = np.empty(width)
    tmp = np.empty(width)
    b0 = np.full(width, np.inf)
    b1 = np.full(width, np.inf)
    colmin = np.empty(width)
    for w in range(start, bp.shape[0] * n_t, stride):
        g = w // n_t
        k = w % n_t
        rows = tdata[t_off[k]: t_off[k] + t_len[k]]
        last = _lane_block(rows, bp[g], m_pad[g], window, open_end, cost, tmp, b0, b1, colmin)
        src = colmin if open_end else last
        for ln in range(_W):
            q = g * _W + ln
            if q >= n_q:
                break
            for p in range(counts[q]):
                out[q, k, p] = src[p * _W + ln]


# ---------------------------------------------------------------------------
# validation helpers
# ---------------------------------------------------------------------------

def _sequence(x: Any, name: str, owner: str, channels: int | None = None) -> np.ndarray:
    """A finite, non-empty ``(frames, channels)`` float64 array (1-D means one channel)."""
    arr = np.asarray(x, dtype=np.float64)
    if arr.ndim == 1:
        arr = arr[:, None]
    if arr.ndim != 2:
        raise ValueError(f"The {name!r} parameter of {owner} must be a (frames, channels) array. "
                         f"Got an array of shape {arr.shape} instead.")
    if arr.shape[0] == 0 or arr.shape[1] == 0:
        raise ValueError(f"The {name!r} parameter of {owner} must have at least one frame and one "
                         f"channel. Got shape {arr.shape} instead.")
    if channels is not None and arr.shape[1] != channels:
        raise ValueError(f"The {name!r} parameter of {owner} must have {channels} channels like the "
                         f"other sequences. Got {arr.shape[1]} instead.")
    if not np.isfinite(arr).all():
        raise ValueError(f"The {name!r} parameter of {owner} must be finite (no NaN or inf). "
                         f"Got {int((~np.isfinite(arr)).sum())} non-finite values instead.")
    return np.ascontiguousarray(arr)


def _window(window: Any, owner: str) -> int:
    """``None`` -> -1 (no window); otherwise a non-negative int."""
    if window is None:
        return -1
    if isinstance(window, bool) or not isinstance(window, (int, np.integer)) or window < 0:
        raise ValueError(f"The 'window' parameter of {owner} must be None or an int >= 0. "
                         f"Got {window!r} instead.")
    return int(window)


def _n_jobs(n_jobs: Any, work: int, owner: str) -> int:
    """Threads to use: ``None`` or ``-1`` = all cores; never more than the work items."""
    if n_jobs is None or n_jobs == -1:
        try:
            n = len(os.sched_getaffinity(0))  # the cores this process may use
        except AttributeError:  # pragma: no cover - not on Linux
            n = os.cpu_count() or 1
    elif isinstance(n_jobs, (int, np.integer)) and not isinstance(n_jobs, bool) and n_jobs >= 1:
        n = int(n_jobs)
    else:
        raise ValueError(f"The 'n_jobs' parameter of {owner} must be None, -1 or an int >= 1. "
                         f"Got {n_jobs!r} instead.")
    return max(1, min(n, work))


def _run_strided(kernel: Callable[..., None], args: tuple, n_items: int, n_threads: int,
                 tail: tuple) -> None:
    """Run ``kernel(*args, start, stride, *tail)`` over ``n_threads`` GIL-free threads."""
    if n_threads <= 1 or n_items < 2:
        kernel(*args, 0, 1, *tail)
        return
    with ThreadPoolExecutor(max_workers=n_threads) as pool:
        futures = [pool.submit(kernel, *args, s, n_threads, *tail) for s in range(n_threads)]
        for f in futures:
            f.result()


def _padded(x: Any, name: str, owner: str) -> np.ndarray:
    """``x`` as a non-empty float64 ``(N, L_max, C)`` array of NaN-padded sequences (not yet checked finite)."""
    a = np.asarray(x, dtype=np.float64)
    if a.ndim != 3 or 0 in a.shape:
        raise ValueError(f"The {name!r} parameter of {owner} must be a non-empty (N, L_max, C) "
                         f"array. Got shape {a.shape} instead.")
    return a


def _lengths(lengths: Any, n: int, l_max: int, owner: str, item: str) -> np.ndarray:
    """Validated lengths of ``n`` padded sequences (all ``l_max`` when None)."""
    if lengths is None:
        return np.full(n, l_max, dtype=np.int64)
    lens = np.asarray(lengths)
    if lens.shape != (n,) or not np.issubdtype(lens.dtype, np.integer):
        raise ValueError(f"The 'lengths' parameter of {owner} must be {n} integers, one per "
                         f"{item}. Got {lens.dtype} array of shape {lens.shape} instead.")
    if (lens < 1).any() or (lens > l_max).any():
        raise ValueError(f"The 'lengths' parameter of {owner} must lie in 1..{l_max}. "
                         f"Got values from {lens.min()} to {lens.max()} instead.")
    return lens


def _segments(segments: Any, lengths: Any, name: str, owner: str) -> list[np.ndarray]:
    """A list of finite ``(L_i, C)`` arrays from a list or a NaN-padded ``(N, L_max, C)`` array."""
    if isinstance(segments, np.ndarray) and segments.ndim == 3:
        arr = np.asarray(segments, dtype=np.float64)
        n, l_max = arr.shape[:2]
        lens = _lengths(lengths, n, l_max, owner, "segment")
        seqs = [arr[i, : int(lens[i])] for i in range(n)]
        channels = arr.shape[2]
    else:
        if lengths is not None:
            raise ValueError(f"The 'lengths' parameter of {owner} is only for a padded "
                             f"(N, L_max, C) array. Got lengths with a list of segments instead.")
        seqs = list(segments)
        channels = None
    out = []
    for i, s in enumerate(seqs):
        s = _sequence(s, f"{name}[{i}]", owner, channels)
        if channels is None:
            channels = s.shape[1]
        out.append(s)
    return out


def _pack(seqs: Sequence[np.ndarray]) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Concatenate sequences: data ``(total, C)``, its transpose ``(C, total)``, offsets, lengths."""
    lens = np.array([s.shape[0] for s in seqs], dtype=np.int64)
    offsets = np.zeros(len(seqs), dtype=np.int64)
    if len(seqs) > 1:
        offsets[1:] = np.cumsum(lens)[:-1]
    data = np.ascontiguousarray(np.concatenate(seqs, axis=0))
    return data, np.ascontiguousarray(data.T), offsets, lens


# ---------------------------------------------------------------------------
# public functions
# ---------------------------------------------------------------------------

def distance(a: Any, b: Any, *, window: int | None = None) -> float:
    """L1 MD-DTW distance of two sequences.

    Parameters
    ----------
    a : array_like, shape (n, C)
        First sequence (a 1-D array is one channel).
    b : array_like, shape (m, C)
        Second sequence, same number of channels.
    window : int or None, default None
        Sakoe–Chiba band: only cells with ``|i - j| <= window``. None: no band.

    Returns
    -------
    float
        ``D(n-1, m-1)``; ``inf`` when the band admits no path
        (``|n - m| > window``). Symmetric: ``distance(a, b) == distance(b, a)``.

    Examples
    --------
    >>> import numpy as np
    >>> from predictors.dtw import distance
    >>> float(distance([0.0, 1.0, 2.0], [0.0, 2.0]))
    1.0
    >>> float(distance(np.zeros((3, 2)), np.zeros((1, 2)), window=1))
    inf
    """
    owner = "predictors.dtw.distance"
    a = _sequence(a, "a", owner)
    b = _sequence(b, "b", owner, a.shape[1])
    w = _window(window, owner)
    data, dataT, offsets, lens = _pack([a, b])
    out = np.empty(1)
    _pair_kernel(data, dataT, offsets, lens, np.array([0]), np.array([1]), 0, 1, w, out)
    return float(out[0])


def prefix_distances(query: Any, template: Any, *, open_end: bool = False,
                     window: int | None = None) -> np.ndarray:
    """DTW of every prefix of ``query`` against ``template``, from one programme.

    Parameters
    ----------
    query : array_like, shape (n, C)
        The sequence whose prefixes ``query[:k]``, ``k = 1 .. n``, are compared.
    template : array_like, shape (m, C)
        The reference sequence.
    open_end : bool, default False
        False (the paper's eq. 8): ``DTW(query[:k], template)``, the prefix
        against the *whole* template. True: ``min_j DTW(query[:k], template[:j])``,
        the prefix against the best-matching template prefix.
    window : int or None, default None
        Sakoe–Chiba band, as in :func:`distance`.

    Returns
    -------
    ndarray, shape (n,)
        Element ``k-1`` is the distance for ``query[:k]``; equal to
        ``distance(query[:k], template)`` (``open_end=False``).

    Examples
    --------
    >>> import numpy as np
    >>> from predictors.dtw import prefix_distances
    >>> prefix_distances([0.0, 1.0, 5.0], [0.0, 1.0])
    array([1., 0., 4.])
    >>> prefix_distances([0.0, 1.0, 5.0], [0.0, 1.0], open_end=True)
    array([0., 0., 4.])
    """
    owner = "predictors.dtw.prefix_distances"
    q = _sequence(query, "query", owner)
    t = _sequence(template, "template", owner, q.shape[1])
    out = _prefix_many(q[None], np.ones((1, q.shape[0]), dtype=bool), [t], bool(open_end),
                       _window(window, owner), 1, lanes=False)
    return out[0, 0]


def _pack_lanes(padded: np.ndarray, lens: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Lane layout of ``(N, L, C)`` zero-padded sequences: ``(G, C, L * _W)`` and columns per group.

    Frame ``j`` of sequence ``_W g + l`` is at ``[g, :, j * _W + l]``.
    """
    n, l_max, channels = padded.shape
    groups = -(-n // _W)
    buf = np.zeros((groups * _W, l_max, channels))
    buf[:n] = padded
    bp = buf.reshape(groups, _W, l_max, channels).transpose(0, 3, 2, 1)
    bp = np.ascontiguousarray(bp.reshape(groups, channels, l_max * _W))
    cols = np.zeros(groups * _W, dtype=np.int64)
    cols[:n] = lens
    return bp, cols.reshape(groups, _W).max(axis=1)


def _prefix_many(queries: np.ndarray, keep: np.ndarray, templates: list[np.ndarray],
                 open_end: bool, window: int, n_threads: int, lanes: bool = True) -> np.ndarray:
    """``(N, K, L)`` prefix distances; frames not kept are left out of the programme (NaN).

    ``lanes=False`` runs the one-programme-at-a-time kernel (the streaming
    arithmetic); both give the same bits.
    """
    n, l_max, _ = queries.shape
    if not lanes:
        _, tT, t_off, t_len = _pack(templates)
        out = np.empty((n, len(templates), l_max))
        _run_strided(_prefix_kernel, (np.ascontiguousarray(queries), np.ascontiguousarray(keep),
                                      tT, t_off, t_len, window, open_end),
                     n, n_threads, (out,))
        return out
    tdata, _, t_off, t_len = _pack(templates)
    # leaving a frame out = running the programme on the kept frames only:
    # compact each query's kept frames to the front, run, scatter back
    counts = keep.sum(axis=1)
    compact_mask = np.arange(l_max)[None, :] < counts[:, None]
    compact = np.zeros(queries.shape)
    compact[compact_mask] = queries[keep]
    order = np.argsort(counts, kind="stable")  # similar lengths share a lane group
    bp, m_pad = _pack_lanes(compact[order], counts[order])
    res = np.empty((n, len(templates), l_max))
    _run_strided(_prefix_lanes, (tdata, t_off, t_len, bp, m_pad, counts[order], window, open_end),
                 bp.shape[0] * len(templates), n_threads, (res,))
    unsorted = np.empty_like(res)
    unsorted[order] = res
    out = np.full((n, l_max, len(templates)), np.nan)
    out[keep] = unsorted.transpose(0, 2, 1)[compact_mask]
    return np.ascontiguousarray(out.transpose(0, 2, 1))


def prefix_distances_many(queries: Any, lengths: Any, templates: Any, *, open_end: bool = False,
                          window: int | None = None, n_jobs: int | None = None) -> np.ndarray:
    """Every prefix of many queries against every template (one programme per pair).

    Parameters
    ----------
    queries : array_like, shape (N, L_max, C)
        Queries, NaN-padded after ``lengths[i]`` frames (the padding is ignored).
    lengths : array_like of int, shape (N,) or None
        True lengths, ``1 <= lengths[i] <= L_max``; None means all ``L_max``.
    templates : sequence of array_like, each (m_k, C), or array (K, m, C)
        The templates, of any lengths.
    open_end : bool, default False
        As in :func:`prefix_distances`.
    window : int or None, default None
        Sakoe–Chiba band, as in :func:`distance`.
    n_jobs : int or None, default None
        Threads (None or -1: all cores). The result does not depend on it.

    Returns
    -------
    ndarray, shape (N, K, L_max)
        ``out[i, k, t] = prefix_distances(queries[i, :lengths[i]], templates[k])[t]``
        for ``t < lengths[i]``, NaN after.

    Examples
    --------
    >>> import numpy as np
    >>> from predictors.dtw import prefix_distances_many
    >>> q = np.array([[[0.0], [1.0], [np.nan]], [[1.0], [1.0], [1.0]]])
    >>> prefix_distances_many(q, [2, 3], [np.array([[1.0]])])
    array([[[ 1.,  1., nan]],
    <BLANKLINE>
           [[ 0.,  0.,  0.]]])
    """
    owner = "predictors.dtw.prefix_distances_many"
    q = _padded(queries, "queries", owner)
    n, l_max, channels = q.shape
    lens = _lengths(lengths, n, l_max, owner, "query")
    keep = np.arange(l_max)[None, :] < lens[:, None]
    if not np.isfinite(q[keep]).all():
        raise ValueError(f"The 'queries' parameter of {owner} must be finite within each query's "
                         f"length (NaN only as padding). Got non-finite values inside instead.")
    q = np.where(keep[..., None], q, 0.0)  # padding never enters the programme
    tmpl = _segments(templates, None, "templates", owner)
    if not tmpl:
        raise ValueError(f"The 'templates' parameter of {owner} must hold at least one template. "
                         f"Got none instead.")
    if tmpl[0].shape[1] != channels:
        raise ValueError(f"The 'templates' parameter of {owner} must have {channels} channels like "
                         f"the queries. Got {tmpl[0].shape[1]} instead.")
    return _prefix_many(q, keep, tmpl, bool(open_end), _window(window, owner),
                        _n_jobs(n_jobs, n, owner))


def pairwise(segments: Any, lengths: Any = None, *, window: int | None = None,
             n_jobs: int | None = None) -> np.ndarray:
    """The symmetric matrix of DTW distances between all pairs of segments.

    Only the ``N (N - 1) / 2`` pairs above the diagonal are computed (DTW is
    symmetric, bit for bit, with this step pattern); the diagonal is 0.

    Parameters
    ----------
    segments : sequence of array_like, each (L_i, C), or array (N, L_max, C)
        The segments, of any lengths; a 3-D array is NaN-padded after
        ``lengths[i]`` frames.
    lengths : array_like of int, shape (N,), optional
        True lengths for a padded array (None: every segment is ``L_max`` long).
    window : int or None, default None
        Sakoe–Chiba band, as in :func:`distance`.
    n_jobs : int or None, default None
        Threads (None or -1: all cores). The result does not depend on it.

    Returns
    -------
    ndarray, shape (N, N)
        ``out[i, j] = distance(segments[i], segments[j])``.

    Examples
    --------
    >>> import numpy as np
    >>> from predictors.dtw import pairwise
    >>> pairwise([np.array([0.0, 1.0]), np.array([0.0, 1.0, 1.0]), np.array([3.0])])
    array([[0., 0., 5.],
           [0., 0., 7.],
           [5., 7., 0.]])
    """
    owner = "predictors.dtw.pairwise"
    seqs = _segments(segments, lengths, "segments", owner)
    n = len(seqs)
    out = np.zeros((n, n))
    if n < 2:
        return out
    w = _window(window, owner)
    data, _, offsets, lens = _pack(seqs)
    order = np.argsort(lens, kind="stable")  # similar lengths share a lane group
    padded = np.zeros((n, int(lens.max()), data.shape[1]))
    for rank, i in enumerate(order):
        padded[rank, : lens[i]] = seqs[i]
    bp, m_pad = _pack_lanes(padded, lens[order])
    _run_strided(_pairwise_lanes, (data, offsets, lens, order.astype(np.int64), bp, m_pad, w),
                 n, _n_jobs(n_jobs, n, owner), (out,))
    # each pair was written once, on one side of the diagonal; the other side is 0
    return out + out.T


class PrefixState:
    """Streaming prefix DTW: one new row of each programme per query frame.

    Holds, for a batch of ``lead`` streams and ``K`` templates, the last row of
    each cumulative matrix. :meth:`step` consumes one frame per stream and
    returns the distances of the prefix seen so far, equal bit for bit to
    :func:`prefix_distances` on the whole query.

    Parameters
    ----------
    templates : sequence of array_like, each (m_k, C)
        The templates.
    lead : tuple of int, default ()
        Batch shape of the streams.
    open_end : bool, default False
        As in :func:`prefix_distances`.
    window : int or None, default None
        Sakoe–Chiba band, as in :func:`distance`.

    Examples
    --------
    >>> import numpy as np
    >>> from predictors.dtw import PrefixState
    >>> s = PrefixState([np.array([[0.0], [1.0]])])
    >>> [float(s.step(np.array([x]))[0]) for x in (0.0, 1.0, 5.0)]
    [1.0, 0.0, 4.0]
    """

    def __init__(self, templates: Any, lead: tuple[int, ...] = (), *, open_end: bool = False,
                 window: int | None = None) -> None:
        owner = "predictors.dtw.PrefixState"
        tmpl = _segments(templates, None, "templates", owner)
        if not tmpl:
            raise ValueError(f"The 'templates' parameter of {owner} must hold at least one "
                             f"template. Got none instead.")
        self._channels = tmpl[0].shape[1]
        _, self._tT, self._t_off, self._t_len = _pack(tmpl)
        self._window = _window(window, owner)
        self.open_end = bool(open_end)
        self.lead = tuple(int(d) for d in lead)
        size = int(np.prod(self.lead, dtype=np.int64))
        self._rows = np.full((size, len(tmpl), int(self._t_len.max())), np.inf)
        self._counts = np.zeros(size, dtype=np.int64)

    @property
    def n_templates(self) -> int:
        """Number of templates K."""
        return int(self._t_len.shape[0])

    @property
    def counts(self) -> np.ndarray:
        """Frames consumed so far by each stream, shape ``lead``."""
        return self._counts.reshape(self.lead).copy()

    def step(self, frame: Any, keep: Any = True) -> np.ndarray:
        """Consume one frame per stream.

        Parameters
        ----------
        frame : array_like, shape (*lead, C)
            The new frame of every stream.
        keep : bool or array_like of bool, shape lead
            Streams whose frame enters the programme; a stream that does not
            keep its frame reports NaN and its programme is unchanged.

        Returns
        -------
        ndarray, shape (*lead, K)
            Distance of each stream's prefix so far to each template (NaN where
            not kept).
        """
        owner = "predictors.dtw.PrefixState.step"
        x = np.asarray(frame, dtype=np.float64)
        if x.shape != self.lead + (self._channels,):
            raise ValueError(f"The 'frame' parameter of {owner} must have shape "
                             f"{self.lead + (self._channels,)}. Got {x.shape} instead.")
        k = np.broadcast_to(np.asarray(keep, dtype=bool), self.lead).reshape(-1)
        flat = x.reshape(-1, self._channels)
        if not np.isfinite(flat[k]).all():
            raise ValueError(f"The 'frame' parameter of {owner} must be finite where kept. "
                             f"Got NaN or inf instead.")
        flat = np.ascontiguousarray(np.where(k[:, None], flat, 0.0))
        out = np.empty((flat.shape[0], self.n_templates))
        _step_kernel(self._rows, self._counts, flat, np.ascontiguousarray(k), self._tT,
                     self._t_off, self._t_len, self._window, self.open_end, out)
        return out.reshape(self.lead + (self.n_templates,))

    def __repr__(self) -> str:
        return (f"PrefixState(n_templates={self.n_templates}, lead={self.lead}, "
                f"open_end={self.open_end}, window={None if self._window < 0 else self._window})")
