"""Compiled kernels for the binary frame, used when numba is installed.

The binary frame ``{a, b}`` is the application's hot path: every fused frame
of a recording is one Dempster combination of a handful of masses with four
values each. numpy does that in a few passes over column views, which on a
100,000-frame batch is bound by the passes, not by the arithmetic; one
compiled pass per source over a cache-sized block of rows is 2-5x faster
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

Layout: masses enter as ``(L, C, 4)`` arrays (any strides), columns
``[m(∅), m({a}), m({b}), m(Ω)]``; commonalities are ``(L, C, 3)`` or, with
the total mass, ``(L, C, 4)``: ``[q({a}), q({b}), q(Ω), Σm]``.
"""

from __future__ import annotations

import os
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np

__all__ = ["ENABLED", "MIN_ROWS", "available", "compile_kernel", "binary_combine", "binary_nonempty", "binary_recursion"]

#: False when ``EVIDENCE_JIT=0`` is set, or after numba failed to import; the
#: numpy routes are then used everywhere. Tests switch it to compare routes.
ENABLED = os.environ.get("EVIDENCE_JIT", "1").strip() not in ("0", "false", "no", "off")

#: Fewest rows for which a batch call uses the kernels (below, numpy's few
#: calls cost less than loading them, and the per-frame stream never does).
MIN_ROWS = 2048

#: Rows per block: the commonality buffer (``BLOCK x 4`` floats) stays in L2.
BLOCK = 16384

_kernels: dict[str, Any] | None = None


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
    global _kernels, ENABLED
    if not ENABLED:
        return None
    if _kernels is None:
        try:
            import numba  # noqa: F401
        except ImportError:
            ENABLED = False
            return None
        _kernels = {f.__name__[1:]: compile_kernel(f)[0]
                    for f in (_q_first, _q_times, _to_dempster, _to_conjunctive, _to_nonempty, _recursion)}
    return _kernels


def available() -> bool:
    """Whether the compiled kernels are in use (numba importable and not switched off); loads them."""
    return _load() is not None


def _rows3(a: np.ndarray) -> np.ndarray:
    """``(..., 4)`` as ``(1, rows, 4)``, a view when the rows are contiguous."""
    return a.reshape(1, -1, 4)


def _product_q(k: dict[str, Any], arrays: Sequence[np.ndarray], q: np.ndarray, lo: int, hi: int) -> None:
    k["q_first"](arrays[0][:, lo:hi], q)
    for a in arrays[1:]:
        k["q_times"](a[:, lo:hi], q)


def _usable(arrays: Sequence[np.ndarray]) -> bool:
    shape = arrays[0].shape
    return (len(arrays) > 1 and shape[-1] == 4 and all(a.shape == shape for a in arrays[1:])
            and all(a.dtype == np.float64 for a in arrays)
            and int(np.prod(shape[:-1], dtype=np.int64)) >= MIN_ROWS)


def binary_combine(arrays: Sequence[np.ndarray], normalized: bool) -> tuple[np.ndarray, int] | None:
    """Conjunctive (``normalized=False``) or Dempster combination of equal-shape binary masses.

    Returns ``(out, bad)``: the combined values, shape of the inputs, and for
    Dempster the number of rows in total conflict (NaN rows; 0 for the
    conjunctive rule); None where the kernels do not apply (numba absent or
    off, broadcasting shapes, fewer than :data:`MIN_ROWS` rows, one mass).
    """
    if not _usable(arrays):
        return None
    k = _load()
    if k is None:
        return None
    shape = arrays[0].shape
    flat = [_rows3(a) for a in arrays]
    rows = flat[0].shape[1]
    result = np.empty(shape)            # owns its data (the caller wraps it as it is)
    out = result.reshape(1, rows, 4)
    q = np.empty((1, min(BLOCK, rows), 3 if normalized else 4))
    bad = 0
    for lo in range(0, rows, BLOCK):
        hi = min(rows, lo + BLOCK)
        qq = q[:, : hi - lo]
        _product_q(k, flat, qq, lo, hi)
        if normalized:
            bad += k["to_dempster"](qq, out[:, lo:hi])
        else:
            k["to_conjunctive"](qq, out[:, lo:hi])
    return result, int(bad)


def binary_nonempty(arrays: Sequence[np.ndarray]) -> np.ndarray | None:
    """``Σ_{A≠∅} m(A)`` of the conjunctive combination (``1 - K``), batch shape; or None (see :func:`binary_combine`)."""
    if not _usable(arrays):
        return None
    k = _load()
    if k is None:
        return None
    shape = arrays[0].shape
    flat = [_rows3(a) for a in arrays]
    rows = flat[0].shape[1]
    result = np.empty(shape[:-1])
    s = result.reshape(1, rows)
    q = np.empty((1, min(BLOCK, rows), 3))
    for lo in range(0, rows, BLOCK):
        hi = min(rows, lo + BLOCK)
        qq = q[:, : hi - lo]
        _product_q(k, flat, qq, lo, hi)
        k["to_nonempty"](qq, s[:, lo:hi])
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
    if arrays:
        _product_q(k, [a.reshape(L, C, 4) for a in arrays], qo, 0, C)
    else:
        qo[...] = 1.0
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
