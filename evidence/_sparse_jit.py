"""Compiled kernels for sparse masses (uint64 focal sets), used when numba is installed.

The conjunctive and disjunctive combinations of sparse masses are, per batch
row, a fold over the sources: every focal set of the running result meets
every focal set of the next source, and equal intersections (or unions) are
summed. numpy does that with a sort per row and step
(:func:`evidence._sparse._fold_numpy`); one compiled pass over the rows with
a small hash table per row does it without sorting, and is what makes the
sparse core fast enough (``benchmarks/bench_sparse.py``).

What the kernel does, per row:

- Only intersections are computed; the disjunctive rule is the same fold on
  the complements (``A ∪ B`` is the complement of ``Ā ∩ B̄``), done by the
  caller.
- ∅ never enters the running list (``∅ ∩ B = ∅``): a product that lands
  there stays there for good, so the mass on ∅ is the row's total minus what
  the list holds, computed once at the end (by the caller).
- Each step tests one focal set against up to 64 of the other side at once
  (a bitmask of the pairs with a non-empty intersection, a loop LLVM
  vectorises) and visits only those pairs, so a pair in conflict costs a
  bit test and no product.
- The surviving products go into an open-addressing hash table (linear
  probing, Fibonacci hashing, load at most 1/2), in first-seen order.

Output is CSR: the row offsets, the focal sets and masses of every row (no
duplicates, none empty, in first-seen order), the sum of each row's masses
(``s``, the non-empty mass) and the product of the
sources' row totals. :func:`pad` turns that into ``(rows, G)`` arrays.

numba stays optional: :func:`fold` returns None without it (or with
``EVIDENCE_JIT=0``, the switch of :mod:`evidence._jit`), and the callers
take the numpy route, which computes the same sums up to round-off (the
order of the additions differs); the tests run both routes against each
other. Compiled on first use, without ``fastmath``, cached on disk where
possible (:func:`evidence._jit.compile_kernel`).
"""

from __future__ import annotations

import threading
from collections.abc import Sequence
from typing import Any

import numpy as np

from evidence import _jit

__all__ = ["fold", "pad", "normalize", "mass_of", "available"]

#: Fibonacci hashing: the top bits of ``key * 2**64 / φ`` spread bitmasks with few bits set.
_GOLD = np.uint64(0x9E3779B97F4A7C15)

_kernels: dict[str, Any] | None = None
_LOAD_LOCK = threading.Lock()

#: The CSR buffers of a thread's last fold, kept (up to :data:`CSR_KEEP` bytes each) for its next one.
#: A fold's CSR lives only until its caller has padded it into the result, within the same call.
_CSR = threading.local()
CSR_KEEP = 64 << 20


# ---------------------------------------------------------------------------
# kernels (plain Python; compiled by _load)
# ---------------------------------------------------------------------------
def _trailing_zeros_py(x):  # pragma: no cover - replaced by numba's intrinsic (or compiled)
    """Index of the lowest set bit of ``x`` (``x != 0``)."""
    i = 0
    while (x >> np.uint64(i)) & np.uint64(1) == np.uint64(0):
        i += 1
    return i


_trailing_zeros = _trailing_zeros_py  # rebound by _load


def _step_py(ck, cv, c, bk, bv, nb, tk, tv, used, bits, nk, nv, lives):  # pragma: no cover - compiled
    """One step of the fold: the ``c`` entries ``(ck, cv)`` meet the ``nb`` slots ``(bk, bv)``.

    Writes the merged non-empty intersections to ``(nk, nv)`` and returns
    ``(count, sum of their masses)``; leaves the table empty again (key 0,
    which no stored intersection has, marks a free slot). Both inputs are
    padded with key 0 to a multiple of 4 entries (read, never stored), so the
    vector loops have no scalar tails. Every index is unsigned, so numba emits
    no negative-index wraparound.
    """
    if c < nb:          # the product is symmetric: the shorter list outside, four at a time
        ck, cv, c, bk, bv, nb = bk, bv, nb, ck, cv, c
    mask = np.uint64((1 << bits) - 1)
    shift = np.uint64(64 - bits)
    one = np.uint64(1)
    zero = np.uint64(0)
    w = np.uint64(64)
    four = np.uint64(4)
    nn = zero
    uc = np.uint64((c + 3) & ~3)
    unb = np.uint64((nb + 3) & ~3)
    for j0 in range(zero, unb, four):
        b0 = bk[j0]
        b1 = bk[j0 + one]
        b2 = bk[j0 + np.uint64(2)]
        b3 = bk[j0 + np.uint64(3)]
        for lo in range(zero, uc, w):
            hi = min(uc, lo + w)
            l0 = zero
            l1 = zero
            l2 = zero
            l3 = zero
            for i in range(lo, hi):     # which pairs meet: four bitmasks over up to 64 entries (vectorised)
                a = ck[i]
                sh = i - lo
                l0 |= np.uint64((a & b0) != zero) << sh
                l1 |= np.uint64((a & b1) != zero) << sh
                l2 |= np.uint64((a & b2) != zero) << sh
                l3 |= np.uint64((a & b3) != zero) << sh
            lives[0] = l0
            lives[1] = l1
            lives[2] = l2
            lives[3] = l3
            for q in range(four):
                live = lives[q]
                j = j0 + q
                b = bk[j]
                vb = bv[j]
                while live != zero:
                    i = lo + np.uint64(_trailing_zeros(live))
                    live &= live - one
                    t = ck[i] & b
                    # insert (written out: a call per pair costs more than the probe)
                    h = (t * _GOLD) >> shift
                    kk = tk[h]
                    while (kk != t) & (kk != zero):   # one branch: probe on (rarely taken)
                        h = (h + one) & mask
                        kk = tk[h]
                    used[nn] = h
                    nn += np.uint64(kk == zero)
                    tk[h] = t
                    tv[h] += cv[i] * vb
    s = 0.0
    for i in range(nn):
        h = used[i]
        nk[i] = tk[h]
        x = tv[h]
        nv[i] = x
        s += x
        tk[h] = zero
        tv[h] = 0.0
    return np.int64(nn), s


_step = _step_py  # rebound by _load


def _gather_py(keys, vals, r, out_k, out_v):  # pragma: no cover - compiled
    """Row ``r`` of one source's slots: its non-empty focal sets with non-zero mass into ``(out_k, out_v)``.

    Returns how many it wrote and the row's total mass (every slot, ∅ and zeros included).
    """
    n = 0
    total = 0.0
    for j in range(keys.shape[1]):
        v = vals[r, j]
        total += v
        if v != 0.0 and keys[r, j] != 0:
            out_k[n] = keys[r, j]
            out_v[n] = v
            n += 1
    return n, total


_gather = _gather_py  # rebound by _load


def _fold(keys, vals, off, out_k, out_v, sums, totals):  # pragma: no cover - compiled
    """The fold over the sources (``keys``, ``vals``: tuples of ``(rows, F_j)`` arrays), row by row.

    Fills ``off`` (rows + 1), ``sums`` and ``totals`` (rows) and returns the
    CSR ``(out_k, out_v)``, grown as needed (the arguments are the first
    buffers to try).
    """
    rows = keys[0].shape[0]
    n_src = len(keys)
    fmax = 1
    for s in range(n_src):
        fmax = max(fmax, keys[s].shape[1])
    cap = max(64, fmax)
    # every list buffer has 4 spare entries: the step reads up to a multiple of 4 (padding key 0)
    ck = np.zeros(cap + 4, np.uint64)
    cv = np.zeros(cap + 4)
    nk = np.zeros(cap + 4, np.uint64)
    nv = np.zeros(cap + 4)
    used = np.empty(cap, np.uint64)
    tk = np.zeros(2 * cap, np.uint64)
    tv = np.zeros(2 * cap)
    bk = np.zeros(fmax + 4, np.uint64)
    bv = np.zeros(fmax + 4)
    lives = np.zeros(4, np.uint64)
    zero = np.uint64(0)
    pos = 0
    off[0] = 0
    for r in range(rows):
        c, total = _gather(keys[0], vals[0], r, ck, cv)
        s_row = 0.0
        for s in range(1, n_src):
            nb, tot = _gather(keys[s], vals[s], r, bk, bv)
            for j in range(nb, nb + 4):
                bk[j] = zero
            for i in range(c, c + 4):
                ck[i] = zero
            total *= tot
            need = c * nb
            if need > cap:
                while cap < need:
                    cap *= 2
                ck2 = np.zeros(cap + 4, np.uint64)
                cv2 = np.zeros(cap + 4)
                ck2[:c] = ck[:c]
                cv2[:c] = cv[:c]
                ck = ck2
                cv = cv2
                nk = np.zeros(cap + 4, np.uint64)
                nv = np.zeros(cap + 4)
                used = np.empty(cap, np.uint64)
            bits = 1
            while (1 << bits) < 2 * need:
                bits += 1
            if (1 << bits) > tk.shape[0]:
                tk = np.zeros(1 << bits, np.uint64)
                tv = np.zeros(1 << bits)
            c, s_row = _step(ck, cv, c, bk, bv, nb, tk, tv, used, bits, nk, nv, lives)
            ck, nk = nk, ck
            cv, nv = nv, cv
        if pos + c > out_k.shape[0]:
            size = max(2 * out_k.shape[0], 64)
            while size < pos + c:
                size *= 2
            k2 = np.empty(size, np.uint64)
            v2 = np.empty(size)
            k2[:pos] = out_k[:pos]
            v2[:pos] = out_v[:pos]
            out_k = k2
            out_v = v2
        for i in range(c):
            out_k[pos + i] = ck[i]
            out_v[pos + i] = cv[i]
        pos += c
        off[r + 1] = pos
        sums[r] = s_row
        totals[r] = total
    return out_k, out_v


def _pad(off, k, v, extra, target, div, out_k, out_v):  # pragma: no cover - compiled
    """CSR rows into ``(rows, G)`` arrays; the slots after a row's entries are padding ``(0, 0.0)``.

    ``extra[r]`` (the absorbed mass, or 0 to leave it out) goes to the subset
    ``target``: added to its entry if the row has one, else appended. Every
    mass of row ``r`` is divided by ``div[r]``. Every slot is written once
    (the outputs come uninitialised: no pass to zero them first).
    """
    rows = off.shape[0] - 1
    width = out_k.shape[1]
    zero = np.uint64(0)
    for r in range(rows):
        lo = off[r]
        c = off[r + 1] - lo
        d = div[r]
        x = extra[r]
        placed = x == 0.0
        for i in range(c):
            key = k[lo + i]
            val = v[lo + i]
            if not placed and key == target:
                val += x
                placed = True
            out_k[r, i] = key
            out_v[r, i] = val / d
        if not placed:
            out_k[r, c] = target
            out_v[r, c] = x / d
            c += 1
        for i in range(c, width):
            out_k[r, i] = zero
            out_v[r, i] = 0.0


def _normalize(focal, vals, out, sums):  # pragma: no cover - compiled
    """Dempster normalisation of ``(rows, F)`` slots in one pass: ``out = vals / s`` off ∅, 0 on ∅.

    ``sums[r]`` is the row's non-empty mass ``s``; a row with ``s <= 0`` is left
    to the caller (its ``out`` is 0 there).
    """
    zero = np.uint64(0)
    for r in range(focal.shape[0]):
        s = 0.0
        for j in range(focal.shape[1]):
            if focal[r, j] != zero:
                s += vals[r, j]
        sums[r] = s
        d = s if s > 0.0 else 1.0
        for j in range(focal.shape[1]):
            out[r, j] = vals[r, j] / d if focal[r, j] != zero else 0.0


def _mass_of(focal, vals, a, out):  # pragma: no cover - compiled
    """``out[r] = Σ_j vals[r, j] [focal[r, j] = a]`` over ``(rows, F)`` slots."""
    for r in range(focal.shape[0]):
        s = 0.0
        for j in range(focal.shape[1]):
            if focal[r, j] == a:
                s += vals[r, j]
        out[r] = s


# ---------------------------------------------------------------------------
# loading and the Python-facing calls
# ---------------------------------------------------------------------------
def _load() -> dict[str, Any] | None:
    """The compiled kernels, or None when numba is unavailable or switched off (``EVIDENCE_JIT=0``)."""
    if not _jit.ENABLED:
        return None
    if _kernels is None:
        with _LOAD_LOCK:
            return _load_once()
    return _kernels


def _load_once() -> dict[str, Any] | None:
    global _kernels, _trailing_zeros, _step, _gather
    if _kernels is None:
        if _jit._load() is None:     # numba missing (or EVIDENCE_JIT=0): the numpy routes
            return None
        tz = _jit.trailing_zeros()   # the tzcnt intrinsic; a plain loop where this numba lacks it
        _trailing_zeros = tz if tz is not None else _jit.compile_kernel(_trailing_zeros_py)[0]
        # the helpers first: the kernel that calls them compiles against these globals
        _step = _jit.compile_kernel(_step_py)[0]
        _gather = _jit.compile_kernel(_gather_py)[0]
        _kernels = {f.__name__[1:]: _jit.compile_kernel(f)[0] for f in (_fold, _pad, _normalize, _mass_of)}
    return _kernels


def available() -> bool:
    """Whether the compiled sparse kernels can be used (numba present, ``EVIDENCE_JIT`` not 0)."""
    return _load() is not None


def _read_only(a: np.ndarray, dtype: Any) -> np.ndarray:
    """A C-contiguous read-only view: the kernels take tuples of arrays, which must all have one numba type."""
    a = np.ascontiguousarray(a, dtype=dtype).view()
    a.flags.writeable = False
    return a


def fold(keys: Sequence[np.ndarray], vals: Sequence[np.ndarray]
         ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray] | None:
    """The compiled conjunctive fold of ``len(keys) >= 2`` sources, each ``(rows, F_j)``; None without numba.

    Returns ``(off, k, v, sums, totals)``: the CSR rows of the non-empty
    intersections (offsets ``rows + 1``, focal sets, masses), the sum of each
    row's masses and the product of the sources' row totals; the mass on ∅
    is ``totals - sums``, left to the caller. (The disjunctive rule is this
    fold on the complements: ``A ∪ B`` is the complement of ``Ā ∩ B̄``.)
    ``k`` and ``v`` are views of this thread's reused buffers: valid until
    its next fold, so the caller copies them out (:func:`pad`) first.
    """
    kern = _load()
    if kern is None:
        return None
    rows = keys[0].shape[0]
    kt = tuple(_read_only(a, np.uint64) for a in keys)
    vt = tuple(_read_only(a, np.float64) for a in vals)
    off = np.empty(rows + 1, np.int64)
    sums = np.empty(rows)
    totals = np.empty(rows)
    guess = max(64, rows * sum(a.shape[1] for a in kt))
    buf_k, buf_v = getattr(_CSR, "bufs", (None, None))
    if buf_k is None or buf_k.size < guess:
        buf_k, buf_v = np.empty(guess, np.uint64), np.empty(guess)
    out_k, out_v = kern["fold"](kt, vt, off, buf_k, buf_v, sums, totals)
    if out_k.nbytes <= CSR_KEEP:     # reused by the next fold of this thread: no fresh pages to fault in
        _CSR.bufs = (out_k, out_v)
    return off, out_k[:off[-1]], out_v[:off[-1]], sums, totals


def pad(off: np.ndarray, k: np.ndarray, v: np.ndarray, extra: np.ndarray, target: int,
        div: np.ndarray, width: int) -> tuple[np.ndarray, np.ndarray] | None:
    """CSR rows as ``(rows, width)`` focal and mass arrays (see :func:`_pad`); None without numba."""
    kk = _load()
    if kk is None:
        return None
    rows = off.shape[0] - 1
    out_k = np.empty((rows, width), np.uint64)
    out_v = np.empty((rows, width))
    kk["pad"](off, k, v, np.ascontiguousarray(extra, dtype=np.float64), np.uint64(target),
              np.ascontiguousarray(div, dtype=np.float64), out_k, out_v)
    return out_k, out_v


#: Fewest slots (rows x F) for which the one-pass kernels below beat numpy's few calls.
MIN_SLOTS = 4096


def normalize(focal: np.ndarray, vals: np.ndarray) -> tuple[np.ndarray, np.ndarray] | None:
    """``(values / s with ∅ at 0, s)`` of ``(rows, F)`` slots in one pass; None without numba or for small inputs."""
    if vals.size < MIN_SLOTS:
        return None
    kern = _load()
    if kern is None:
        return None
    out = np.empty(vals.shape)
    sums = np.empty(vals.shape[0])
    kern["normalize"](_read_only(focal, np.uint64), _read_only(vals, np.float64), out, sums)
    return out, sums


def mass_of(focal: np.ndarray, vals: np.ndarray, a: int) -> np.ndarray | None:
    """``m(A)`` per row of ``(rows, F)`` slots in one pass; None without numba or for small inputs."""
    if vals.size < MIN_SLOTS:
        return None
    kern = _load()
    if kern is None:
        return None
    out = np.empty(vals.shape[0])
    kern["mass_of"](_read_only(focal, np.uint64), _read_only(vals, np.float64), np.uint64(a), out)
    return out
