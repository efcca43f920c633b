"""Compiled kernels for the binary frame, used when numba is installed.

The binary frame ``{a, b}`` is the application's hot path: every fused frame
of a recording is one Dempster combination of a handful of masses with four
values each. numpy does that in a few passes over column views, which on a
100,000-frame batch is bound by the passes, not by the arithmetic; one
compiled pass over the rows for all the masses is 2.6-3.4x faster
(``benchmarks/bench_evidence.py``). That speed is what the benchmarks of the
core ask for and vectorised numpy cannot reach, so the core uses numba for
these kernels, and only for them: see ``docs/decisions.md``.

numba stays optional for :mod:`evidence`. Without it (or with the environment
variable ``EVIDENCE_JIT=0``, read at import) every function here returns
``None`` and the callers take their numpy route, which computes the same
sums and products in the same order; the test suite runs both routes against
each other. The kernels are compiled on first use (not at ``import
evidence``), without ``fastmath``, and cached on disk where numba finds a
writable cache directory.

Layout: masses have the columns ``[m(∅), m({a}), m({b}), m(Ω)]``. Up to
:data:`UNROLL` masses enter the one-pass kernels as a tuple of ``(rows, 4)``
read-only C arrays; more go mass by mass through ``(L, C, 4)`` views (any
strides) into commonalities ``(L, C, 3)`` or, with the total mass,
``(L, C, 4)``: ``[q({a}), q({b}), q(Ω), Σm]``.
"""

from __future__ import annotations

import os
import threading
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np

__all__ = [
    "ENABLED", "MIN_ROWS", "available", "compile_kernel", "binary_combine", "binary_dempster_conflict",
    "binary_nonempty", "binary_recursion",
]

#: False when ``EVIDENCE_JIT=0`` is set, or after numba failed to import; the
#: numpy routes are then used everywhere. Tests switch it to compare routes.
ENABLED = os.environ.get("EVIDENCE_JIT", "1").strip() not in ("0", "false", "no", "off")

#: Fewest rows for which a batch call uses the kernels (below, numpy's few
#: calls cost less than loading them, and the per-frame stream never does).
MIN_ROWS = 2048

#: Rows per block: the commonality buffer (``BLOCK x 4`` floats) stays in L2.
BLOCK = 16384

#: Up to this many masses are combined in one pass over the rows (a kernel
#: compiled per count, the loop over the masses unrolled: about 2x faster
#: than a pass per mass); more go mass by mass, block by block.
UNROLL = 8

_kernels: dict[str, Any] | None = None
_LOAD_LOCK = threading.Lock()


def compile_kernel(func: Callable[..., Any]) -> tuple[Any, bool]:
    """``numba.njit(nogil=True, fastmath=False)`` of ``func``, cached on disk if possible.

    Returns ``(dispatcher, cached)``. numba looks for a writable
    ``__pycache__`` next to the source, then for a user-wide cache directory
    (``NUMBA_CACHE_DIR`` or the user's cache); where there is none (a
    read-only install in a sandbox) caching raises at decoration time, and
    the kernel is compiled in memory instead (``cached`` False), which costs
    the compile time once per process.
    """
    import numba

    try:
        return numba.njit(cache=True, nogil=True, fastmath=False)(func), True
    except RuntimeError as exc:  # "cannot cache function ...: no locator available"
        if "cannot cache" not in str(exc):
            raise
        return numba.njit(cache=False, nogil=True, fastmath=False)(func), False


# ---------------------------------------------------------------------------
# kernels (plain Python; compiled by _load)
# ---------------------------------------------------------------------------
def _q_first(a, q):  # pragma: no cover - compiled
    """``q = [m(a) + m(Ω), m(b) + m(Ω), m(Ω)(, Σm)]`` of one mass."""
    total = q.shape[2] == 4
    for i in range(a.shape[0]):
        for t in range(a.shape[1]):
            q[i, t, 0] = a[i, t, 1] + a[i, t, 3]
            q[i, t, 1] = a[i, t, 2] + a[i, t, 3]
            q[i, t, 2] = a[i, t, 3]
            if total:
                q[i, t, 3] = ((a[i, t, 0] + a[i, t, 1]) + a[i, t, 2]) + a[i, t, 3]


def _q_times(a, q):  # pragma: no cover - compiled
    """``q *= commonalities of a`` (the conjunctive rule in the q domain)."""
    total = q.shape[2] == 4
    for i in range(a.shape[0]):
        for t in range(a.shape[1]):
            q[i, t, 0] *= a[i, t, 1] + a[i, t, 3]
            q[i, t, 1] *= a[i, t, 2] + a[i, t, 3]
            q[i, t, 2] *= a[i, t, 3]
            if total:
                q[i, t, 3] *= ((a[i, t, 0] + a[i, t, 1]) + a[i, t, 2]) + a[i, t, 3]


def _to_dempster(q, out):  # pragma: no cover - compiled
    """Möbius back from ``q`` and normalisation by ``s = Σ_{A≠∅} m(A)``.

    Rows with ``s <= 0`` (total conflict) are NaN, as on the numpy routes; returns how many.
    """
    bad = 0
    for i in range(q.shape[0]):
        for t in range(q.shape[1]):
            qa = q[i, t, 0]
            qb = q[i, t, 1]
            qo = q[i, t, 2]
            st = (qa + qb) - qo
            if st > 0.0:
                out[i, t, 0] = 0.0
                out[i, t, 1] = (qa - qo) / st
                out[i, t, 2] = (qb - qo) / st
                out[i, t, 3] = qo / st
            else:
                out[i, t, 0] = np.nan
                out[i, t, 1] = np.nan
                out[i, t, 2] = np.nan
                out[i, t, 3] = np.nan
                bad += 1
    return bad


def _to_conjunctive(q, out):  # pragma: no cover - compiled
    """Möbius back from ``[q(a), q(b), q(Ω), Σm]``: ``m(∅) = K`` kept (clipped at 0)."""
    for i in range(q.shape[0]):
        for t in range(q.shape[1]):
            qa = q[i, t, 0]
            qb = q[i, t, 1]
            qo = q[i, t, 2]
            out[i, t, 0] = max(((q[i, t, 3] - qa) - qb) + qo, 0.0)
            out[i, t, 1] = qa - qo
            out[i, t, 2] = qb - qo
            out[i, t, 3] = qo


def literal_unroll(masses):  # pragma: no cover - replaced by numba.literal_unroll before compiling
    """Stand-in, so that the module imports (and reads) without numba."""
    return masses


# One pass over the rows for a few masses: the loop over the masses is unrolled at compile time
# (a kernel per count), about 2x faster than a pass per mass. Same operations, in the same order,
# as _q_first/_q_times and the _to_* kernels. (One kernel with a mode argument ran 2.5x slower, so
# each output has its own small kernel around the shared, inlined row helpers.)
def _row_q_py(masses, r):  # pragma: no cover - compiled
    """``(q({a}), q({b}), q(Ω))`` of the conjunctive combination of ``masses`` at row ``r``."""
    qa = 1.0
    qb = 1.0
    qo = 1.0
    for a in literal_unroll(masses):
        qa *= a[r, 1] + a[r, 3]
        qb *= a[r, 2] + a[r, 3]
        qo *= a[r, 3]
    return qa, qb, qo


def _row_total_py(masses, r):  # pragma: no cover - compiled
    """``Π_j Σ_A m_j(A)`` at row ``r`` (1 for normalised masses; the conjunctive rule's ``q(∅)``)."""
    tot = 1.0
    for a in literal_unroll(masses):
        tot *= ((a[r, 0] + a[r, 1]) + a[r, 2]) + a[r, 3]
    return tot


_row_q = _row_q_py          # rebound to the compiled helpers by _load
_row_total = _row_total_py


def _dempster_pass(masses, out, conflict):  # pragma: no cover - compiled
    """Dempster's rule of ``masses`` (a tuple of ``(rows, 4)``) into ``out``.

    NaN rows where ``s = Σ_{A≠∅} m(A) <= 0``, counted in the return value;
    ``K = 1 - s`` (clipped to [0, 1]) into ``conflict`` unless it has no rows.
    """
    bad = 0
    with_k = conflict.shape[0] == out.shape[0]
    for r in range(out.shape[0]):
        qa, qb, qo = _row_q(masses, r)
        st = (qa + qb) - qo
        if with_k:
            conflict[r] = min(max(1.0 - st, 0.0), 1.0)
        if st > 0.0:
            out[r, 0] = 0.0
            out[r, 1] = (qa - qo) / st
            out[r, 2] = (qb - qo) / st
            out[r, 3] = qo / st
        else:
            out[r, 0] = np.nan
            out[r, 1] = np.nan
            out[r, 2] = np.nan
            out[r, 3] = np.nan
            bad += 1
    return bad


def _conjunctive_pass(masses, out):  # pragma: no cover - compiled
    """The conjunctive rule of ``masses`` into ``out`` (``m(∅) = K``, clipped at 0)."""
    for r in range(out.shape[0]):
        qa, qb, qo = _row_q(masses, r)
        out[r, 0] = max(((_row_total(masses, r) - qa) - qb) + qo, 0.0)
        out[r, 1] = qa - qo
        out[r, 2] = qb - qo
        out[r, 3] = qo


def _nonempty_pass(masses, s):  # pragma: no cover - compiled
    """``s = Σ_{A≠∅} m(A)`` of the conjunctive combination of ``masses``, ``(rows,)``."""
    for r in range(s.shape[0]):
        qa, qb, qo = _row_q(masses, r)
        s[r] = (qa + qb) - qo


def _product_pass(masses, q):  # pragma: no cover - compiled
    """The commonalities ``q`` ``(rows, 3)`` of the conjunctive combination of ``masses``."""
    for r in range(q.shape[0]):
        q[r, 0], q[r, 1], q[r, 2] = _row_q(masses, r)


def _to_nonempty(q, s):  # pragma: no cover - compiled
    for i in range(q.shape[0]):
        for t in range(q.shape[1]):
            s[i, t] = (q[i, t, 0] + q[i, t, 1]) - q[i, t, 2]


def _recursion(qo, reset, prev, fused, conflict, alpha):  # pragma: no cover - compiled
    """``fused_t = disc_α(fused_{t-1}) ⊕ others_t`` (Dempster), frame by frame, as a stream does it.

    ``qo`` (L, C, 3): commonalities of the other inputs' conjunctive
    combination; ``reset`` (L, C): the recursion is dropped (its mass is
    vacuous) at that frame; ``prev`` (L, 4): the fused mass before the block,
    updated in place to the last one; ``alpha``: the reliability the previous
    fused mass is discounted by (1: none; its commonalities become
    ``α q + 1 - α``). Writes ``fused`` (L, C, 4) and, if it
    has C columns, the conflict K of every input, the previous fused mass
    included, into ``conflict`` (L, C). Total conflict writes NaN masses
    (and K = 1), which then carry on until the next reset, as the stream's
    undefined state would; returns how many frames that hit.
    """
    bad = 0
    with_k = conflict.shape[1] == qo.shape[1]
    beta = 1.0 - alpha
    for i in range(qo.shape[0]):
        pa = prev[i, 1] + prev[i, 3]
        pb = prev[i, 2] + prev[i, 3]
        po = prev[i, 3]
        for t in range(qo.shape[1]):
            if reset[i, t]:
                pa = 1.0
                pb = 1.0
                po = 1.0
            else:
                pa = alpha * pa + beta
                pb = alpha * pb + beta
                po = alpha * po + beta
            qa = pa * qo[i, t, 0]
            qb = pb * qo[i, t, 1]
            qc = po * qo[i, t, 2]
            st = (qa + qb) - qc
            ma = max(qa - qc, 0.0)
            mb = max(qb - qc, 0.0)
            if st > 0.0:
                inv = 1.0 / ((ma + mb) + qc)
                ma *= inv
                mb *= inv
                mo = qc * inv
            else:
                ma = np.nan
                mb = np.nan
                mo = np.nan
                bad += 1
            fused[i, t, 0] = 0.0
            fused[i, t, 1] = ma
            fused[i, t, 2] = mb
            fused[i, t, 3] = mo
            if with_k:
                k = 1.0 - st
                conflict[i, t] = min(max(k, 0.0), 1.0) if st == st else 1.0
            pa = ma + mo
            pb = mb + mo
            po = mo
        prev[i, 0] = 0.0
        prev[i, 1] = pa - po
        prev[i, 2] = pb - po
        prev[i, 3] = po
    return bad


def _load() -> dict[str, Any] | None:
    """The compiled kernels, or None when numba is unavailable or switched off."""
    if not ENABLED:
        return None
    if _kernels is None:
        with _LOAD_LOCK:  # one thread rebinds the helpers and builds the table; the others wait
            return _load_once()
    return _kernels


def _load_once() -> dict[str, Any] | None:
    global _kernels, ENABLED, literal_unroll, _row_q, _row_total
    if _kernels is None:
        try:
            import numba  # noqa: F401
        except ImportError:
            ENABLED = False
            return None
        from numba import literal_unroll  # the name the row helpers compile against
        _row_q = compile_kernel(_row_q_py)[0]
        _row_total = compile_kernel(_row_total_py)[0]
        _kernels = {f.__name__[1:]: compile_kernel(f)[0]
                    for f in (_q_first, _q_times, _to_dempster, _to_conjunctive, _to_nonempty, _recursion,
                              _dempster_pass, _conjunctive_pass, _nonempty_pass, _product_pass)}
    return _kernels


def trailing_zeros() -> Any:
    """numba's ``trailing_zeros`` intrinsic (one ``tzcnt``) for the sparse kernels of :mod:`evidence._sparse_jit`.

    None where numba is missing or switched off, or lacks it; numba is
    imported here only, as everywhere in the core.
    """
    if _load() is None:
        return None
    try:
        from numba.cpython.unsafe.numbers import trailing_zeros as tz
    except ImportError:  # pragma: no cover - a numba without it
        return None
    return tz


def available() -> bool:
    """Whether the compiled kernels are in use (numba importable and not switched off); loads them."""
    return _load() is not None


_NO_ROWS = np.empty(0)


def _tuple(arrays: Sequence[np.ndarray]) -> tuple[np.ndarray, ...]:
    """The masses as ``(rows, 4)`` read-only C arrays: one numba type, so one compiled kernel per count."""
    out = []
    for a in arrays:
        v = np.ascontiguousarray(a.reshape(-1, 4)).view()
        v.flags.writeable = False
        out.append(v)
    return tuple(out)


def _rows3(a: np.ndarray) -> np.ndarray:
    """``(..., 4)`` as ``(1, rows, 4)``, a view when the rows are contiguous."""
    return a.reshape(1, -1, 4)


def _product_q(k: dict[str, Any], arrays: Sequence[np.ndarray], q: np.ndarray, lo: int, hi: int) -> None:
    k["q_first"](arrays[0][:, lo:hi], q)
    for a in arrays[1:]:
        k["q_times"](a[:, lo:hi], q)


def _kernels_for(arrays: Sequence[np.ndarray]) -> dict[str, Any] | None:
    """The kernels, if they are on and apply to ``arrays`` (see :func:`binary_combine`), else None."""
    return _load() if _usable(arrays) else None


def _blockwise(k: dict[str, Any], arrays: Sequence[np.ndarray], cols: int) -> Any:
    """Blocks of :data:`BLOCK` rows: yields ``(lo, hi, q)``, ``q`` the block's commonality product ``(1, hi-lo, cols)``."""
    flat = [_rows3(a) for a in arrays]
    rows = flat[0].shape[1]
    buf = np.empty((1, min(BLOCK, rows), cols))
    for lo in range(0, rows, BLOCK):
        hi = min(rows, lo + BLOCK)
        q = buf[:, : hi - lo]
        _product_q(k, flat, q, lo, hi)
        yield lo, hi, q


def _usable(arrays: Sequence[np.ndarray]) -> bool:
    first = arrays[0]
    if first.size < 4 * MIN_ROWS or len(arrays) < 2 or not ENABLED:   # the stream's frames: leave at once
        return False
    shape = first.shape
    return shape[-1] == 4 and all(a.shape == shape and a.dtype == np.float64 for a in arrays)


def binary_combine(arrays: Sequence[np.ndarray], normalized: bool) -> tuple[np.ndarray, int] | None:
    """Conjunctive (``normalized=False``) or Dempster combination of equal-shape binary masses.

    Returns ``(out, bad)``: the combined values, shape of the inputs, and for
    Dempster the number of rows in total conflict (NaN rows; 0 for the
    conjunctive rule); None where the kernels do not apply (numba absent or
    off, broadcasting shapes, fewer than :data:`MIN_ROWS` rows, one mass).
    """
    k = _kernels_for(arrays)
    if k is None:
        return None
    result = np.empty(arrays[0].shape)  # owns its data (the caller wraps it as it is)
    if len(arrays) <= UNROLL:
        if normalized:
            return result, int(k["dempster_pass"](_tuple(arrays), result.reshape(-1, 4), _NO_ROWS))
        k["conjunctive_pass"](_tuple(arrays), result.reshape(-1, 4))
        return result, 0
    out = result.reshape(1, -1, 4)
    bad = 0
    for lo, hi, q in _blockwise(k, arrays, 3 if normalized else 4):
        if normalized:
            bad += k["to_dempster"](q, out[:, lo:hi])
        else:
            k["to_conjunctive"](q, out[:, lo:hi])
    return result, int(bad)


def binary_dempster_conflict(arrays: Sequence[np.ndarray]) -> tuple[np.ndarray, np.ndarray, int] | None:
    """Dempster's rule and its conflict K in one pass: ``(out, K, bad)``, or None (see :func:`binary_combine`).

    ``bad`` counts the rows in total conflict (NaN in ``out``, K = 1 there).
    Up to :data:`UNROLL` masses only.
    """
    k = _kernels_for(arrays) if len(arrays) <= UNROLL else None
    if k is None:
        return None
    shape = arrays[0].shape
    out = np.empty(shape)
    conflict = np.empty(shape[:-1])
    bad = k["dempster_pass"](_tuple(arrays), out.reshape(-1, 4), conflict.reshape(-1))
    return out, conflict, int(bad)


def binary_nonempty(arrays: Sequence[np.ndarray]) -> np.ndarray | None:
    """``Σ_{A≠∅} m(A)`` of the conjunctive combination (``1 - K``), batch shape; or None (see :func:`binary_combine`)."""
    k = _kernels_for(arrays)
    if k is None:
        return None
    result = np.empty(arrays[0].shape[:-1])
    if len(arrays) <= UNROLL:
        k["nonempty_pass"](_tuple(arrays), result.reshape(-1))
        return result
    s = result.reshape(1, -1)
    for lo, hi, q in _blockwise(k, arrays, 3):
        k["to_nonempty"](q, s[:, lo:hi])
    return result


def binary_recursion(arrays: Sequence[np.ndarray], reset: np.ndarray, prev: np.ndarray,
                     fused: np.ndarray, conflict: np.ndarray | None, alpha: float = 1.0) -> int | None:
    """One block of the recursion into Dempster's rule, binary frame (see ``_recursion``).

    ``arrays``: the output node's other inputs, each ``(*lead, C, 4)``;
    ``reset`` ``(*lead, C)``; ``prev`` ``(*lead, 4)`` the fused mass before
    the block, overwritten with the last one; writes ``fused`` ``(*lead, C,
    4)`` and, unless None, ``conflict`` ``(*lead, C)``. Returns the number of
    frames in total conflict (NaN there), or None where the kernels are not
    available (then nothing is written).
    """
    k = _load()
    if k is None:
        return None
    lead, C = reset.shape[:-1], reset.shape[-1]
    L = int(np.prod(lead, dtype=np.int64))
    qo = np.empty((L, C, 3))
    if not arrays:
        qo[...] = 1.0
    elif len(arrays) <= UNROLL:
        k["product_pass"](_tuple(arrays), qo.reshape(L * C, 3))
    else:
        _product_q(k, [a.reshape(L, C, 4) for a in arrays], qo, 0, C)
    direct = not lead
    f = fused.reshape(1, C, 4) if direct else np.empty((L, C, 4))
    kk = (conflict.reshape(1, C) if direct else np.empty((L, C))) if conflict is not None else np.empty((L, 0))
    p = np.ascontiguousarray(prev.reshape(L, 4))
    bad = k["recursion"](qo, np.ascontiguousarray(reset.reshape(L, C)), p, f, kk, float(alpha))
    if not direct:
        fused[...] = f.reshape(lead + (C, 4))
        if conflict is not None:
            conflict[...] = kk.reshape(lead + (C,))
    prev[...] = p.reshape(prev.shape)
    return int(bad)
