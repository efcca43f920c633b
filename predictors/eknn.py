r"""Denœux's evidential k-nearest-neighbour classifier (EK-NN) on feature vectors.

Each of the ``k`` nearest training vectors :math:`x^i` of a query :math:`x`
(Euclidean distance :math:`d_i` on standardised features, class
:math:`q = y_i`) is a piece of evidence that :math:`x` belongs to
:math:`\omega_q`, the more so the closer it is: a simple mass function

.. math::

    m_i(\{\omega_q\}) = \alpha\,\phi_q(d_i), \qquad
    m_i(\Omega) = 1 - \alpha\,\phi_q(d_i), \qquad
    \phi_q(d) = \exp(-\gamma_q\, d^\beta).

The ``k`` masses are combined by Dempster's rule. In closed form: the
neighbours of class ``q`` together give a simple mass with
:math:`m^q(\Omega) = P_q = \prod_{i: y_i = q} (1 - \alpha\phi_q(d_i))`, and
the ``n`` class-wise masses combine to (``W_q = 1/P_q - 1``)

.. math::

    m(\{\omega_q\}) = \frac{W_q}{1 + \sum_r W_r}, \qquad
    m(\Omega) = \frac{1}{1 + \sum_r W_r},

which is computed stably from :math:`L_q = -\log P_q` (no 2**n arrays are
built except the output of :meth:`EKNN.mass_values`). The output has mass on
the singletons and on Ω only. Because :math:`0 < \alpha < 1`, every
:math:`P_q > 0`: the rule is never in total conflict.

Parameter optimisation (Zouhal and Denœux, 1998). :math:`\gamma_q` starts at
the inverse of the mean of :math:`d^\beta` over pairs of distinct training
vectors of class ``q`` and is then fitted by L-BFGS-B (``scipy.optimize``,
over :math:`\theta_q = \log\gamma_q`, with the analytic gradient) to minimise
the leave-one-out mean squared error

.. math::

    E(\gamma) = \frac{\sum_j w_j \sum_q (\mathrm{BetP}_j(\omega_q) - t_{jq})^2}{\sum_j w_j},
    \qquad \mathrm{BetP}(\omega_q) = m(\{\omega_q\}) + m(\Omega)/n,

where :math:`\mathrm{BetP}_j` is the pignistic probability of training vector
``j`` from its ``k`` nearest neighbours among the *other* training vectors,
:math:`t_j` its 0/1 class indicator and :math:`w_j` its ``sample_weight``
(1 by default). The neighbour sets are found once; the optimisation then only
touches ``(M, k)`` arrays.

Choices made here (each documented where it applies):

* **Reference set.** With ``max_train`` set and more training vectors than
  that, a seeded (``seed``), class-stratified random subsample of
  ``max_train`` vectors is the reference set — both the neighbours of future
  queries and the set the leave-one-out objective runs over. Class sizes are
  kept proportional (largest remainder, every class present keeps at least
  one vector). ``max_train=None`` keeps all.
* **Standardisation** (``standardize=True``): per feature, the mean and
  population standard deviation of *all* training vectors given to
  :meth:`EKNN.fit` (not weighted); a constant feature gets scale 1.
* **Order and ties.** The training rows are first put in a canonical
  (lexicographic) order, so the fitted model and its output do not depend on
  the order of the rows. Neighbours at equal distance are taken in that order.
  Distances are searched with chunked BLAS products
  (:math:`\|a\|^2 + \|b\|^2 - 2a\cdot b`, clipped at 0) and recomputed
  exactly for the ``k`` selected neighbours.
* **Few training vectors.** With fewer than ``k + 1`` reference vectors the
  leave-one-out objective uses all ``M - 1`` others and prediction all ``M``.
* **A class with no training vector** is allowed (a cross-validation fold may
  lack one): it never receives mass, its :math:`\gamma_q` is kept at its
  initial value and plays no role. A class with a single training vector (or
  only identical ones) has no within-class distance; its initial
  :math:`\gamma_q` is the inverse mean :math:`d^\beta` over all pairs of
  distinct training vectors (1 if that is 0 too).

Fitted models serialise to a flat dict of scalars and arrays
(:meth:`EKNN.to_dict` / :meth:`EKNN.from_dict`), and to a ``.npz`` file that
loads with ``allow_pickle=False`` (:meth:`EKNN.save` / :meth:`EKNN.load`).

References
----------
.. [1] T. Denœux, "A k-nearest neighbor classification rule based on
   Dempster-Shafer theory", IEEE Trans. Systems, Man and Cybernetics 25(5),
   804-813, 1995.
.. [2] L. M. Zouhal and T. Denœux, "An evidence-theoretic k-NN rule with
   parameter optimization", IEEE Trans. Systems, Man and Cybernetics C 28(2),
   263-271, 1998.

Examples
--------
>>> import numpy as np
>>> rng = np.random.default_rng(0)
>>> Z = np.vstack([rng.normal(0.0, 1.0, (50, 2)), rng.normal(3.0, 1.0, (50, 2))])
>>> y = np.repeat([0, 1], 50)
>>> model = EKNN(2, k=5).fit(Z, y)
>>> m = model.mass_values(np.array([[0.0, 0.0], [3.0, 3.0], [100.0, 100.0]]))
>>> m.shape                      # subsets by bitmask: ∅, {ω0}, {ω1}, Ω
(3, 4)
>>> bool(m[0, 1] > 0.9 and m[1, 2] > 0.9), m[2].round(6).tolist()   # far away: vacuous
(True, [0.0, 0.0, 0.0, 1.0])
"""

from __future__ import annotations

import json
import numbers
import os
import threading
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path
from typing import Any

import numpy as np

from evidence.files import atomic_write
from evidence.exceptions import NotFittedError
from predictors.exceptions import PredictorError

__all__ = ["EKNN", "EKNNError", "FORMAT", "FORMAT_VERSION"]

#: The ``format`` entry of :meth:`EKNN.to_dict` and of saved files.
FORMAT = "earlyturn.eknn"
#: Version of that layout; :meth:`EKNN.from_dict` refuses others.
FORMAT_VERSION = 1

#: Largest distance block (queries × references) held at once, in values.
BLOCK_VALUES = 2**21

#: L-BFGS-B settings of the γ optimisation; θ = log γ stays within this
#: distance of its starting value (a factor of about 5·10^8 either way).
MAX_ITER = 200
THETA_RANGE = 20.0

#: Threads that share the neighbour selection of a distance block (numpy's
#: ``argpartition`` releases the GIL); the BLAS product has its own threads.
#: Set to 1 to keep the search on the calling thread.
SEARCH_THREADS = max(1, min(4, os.cpu_count() or 1))

#: Largest number of classes (the output has 2**n_classes columns).
MAX_CLASSES = 24

_PARAMS = ("n_classes", "k", "alpha", "beta", "optimize", "max_train", "seed", "standardize")


class EKNNError(PredictorError):
    """Input the EK-NN classifier cannot work with (bad shapes, values, labels, files)."""


# --------------------------------------------------------------------------- checks

def _is_int(v: Any) -> bool:
    return isinstance(v, numbers.Integral) and not isinstance(v, bool)


def _check_int(v: Any, name: str, owner: str, minimum: int) -> int:
    if not _is_int(v) or v < minimum:
        raise EKNNError(f"The {name!r} parameter of {owner} must be an integer >= {minimum}. "
                        f"Got {v!r} instead.")
    return int(v)


def _as_matrix(Z: Any, name: str, owner: str, n_features: int | None = None,
               kind: str = "argument") -> np.ndarray:
    try:
        a = np.asarray(Z, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise EKNNError(f"The {name!r} {kind} of {owner} must be a 2-D array of numbers "
                        f"(rows = vectors, columns = features). Got {type(Z).__name__} that "
                        f"does not convert to float: {exc}") from None
    if a.ndim != 2:
        raise EKNNError(f"The {name!r} {kind} of {owner} must be a 2-D array of shape "
                        f"(M, D) (rows = vectors, columns = features). Got shape {a.shape}.")
    if n_features is not None and a.shape[1] != n_features:
        raise EKNNError(f"The {name!r} {kind} of {owner} must have {n_features} features "
                        f"(columns), as in the training data. Got shape {a.shape}.")
    if a.shape[1] < 1:
        raise EKNNError(f"The {name!r} {kind} of {owner} must have at least one feature "
                        f"(column). Got shape {a.shape}.")
    if not np.isfinite(a).all():
        row, col = (int(i) for i in np.argwhere(~np.isfinite(a))[0])
        raise EKNNError(f"The {name!r} {kind} of {owner} must be finite everywhere (handle "
                        f"missing frames before calling). Got {a[row, col].item()!r} at row {row}, "
                        f"column {col}.")
    return a


def _weights(w: Any, m: int, owner: str) -> np.ndarray:
    if w is None:
        return np.ones(m)
    try:
        a = np.asarray(w, dtype=np.float64)
    except (TypeError, ValueError):
        raise EKNNError(f"The 'sample_weight' argument of {owner} must be an array of numbers. "
                        f"Got {type(w).__name__}.") from None
    if a.shape != (m,):
        raise EKNNError(f"The 'sample_weight' argument of {owner} must have shape ({m},), one "
                        f"weight per training vector. Got shape {a.shape}.")
    bad = ~np.isfinite(a) | (a < 0)
    if bad.any():
        i = int(np.flatnonzero(bad)[0])
        raise EKNNError(f"The 'sample_weight' argument of {owner} must be finite and "
                        f"non-negative. Got {a[i].item()!r} at index {i}.")
    if not a.sum() > 0:
        raise EKNNError(f"The 'sample_weight' argument of {owner} must have a positive sum. "
                        f"Got all zeros.")
    return a


def _labels(y: Any, m: int, n_classes: int, owner: str, name: str = "y",
            kind: str = "argument") -> np.ndarray:
    a = np.asarray(y)
    if a.shape != (m,):
        raise EKNNError(f"The {name!r} {kind} of {owner} must have shape ({m},), one label per "
                        f"vector. Got shape {a.shape}.")
    if a.dtype == bool or not (np.issubdtype(a.dtype, np.integer)
                               or np.issubdtype(a.dtype, np.floating)):
        raise EKNNError(f"The {name!r} {kind} of {owner} must hold integer class labels "
                        f"0..{n_classes - 1}. Got dtype {a.dtype}.")
    if np.issubdtype(a.dtype, np.floating):
        frac = ~np.isfinite(a) | (a != np.round(a))
        if frac.any():
            i = int(np.flatnonzero(frac)[0])
            raise EKNNError(f"The {name!r} {kind} of {owner} must hold integer class labels "
                            f"0..{n_classes - 1}. Got {a[i].item()!r} at index {i}.")
    out = (a < 0) | (a > n_classes - 1)
    if out.any():
        i = int(np.flatnonzero(out)[0])
        raise EKNNError(f"The {name!r} {kind} of {owner} must hold class labels in "
                        f"0..{n_classes - 1} (n_classes={n_classes}). "
                        f"Got {a[i].item()!r} at index {i}.")
    return a.astype(np.int64)


# --------------------------------------------------------------------------- kernels

#: Extra float32 candidates per query beyond ``k`` (the margin of the certified search).
F32_MARGIN = 8
#: References per group in the float32 candidate pre-selection (see :func:`_neighbours`).
F32_GROUP = 8
#: Largest absolute value for which the float32 search is tried (squares stay far
#: from float32 overflow); larger inputs take the float64 search.
F32_MAX_ABS = 2.0**50

_U32 = 2.0**-24                 # unit roundoff of float32
_U64 = 2.0**-53                 # unit roundoff of float64


def _gamma(n: int, u: float) -> float:
    """Higham's γ_n = n u / (1 - n u): the relative error bound of an n-term dot product."""
    return n * u / (1.0 - n * u)


def _reference_setup(Q: np.ndarray, R: np.ndarray, chunk_size: int | None):
    """The augmented matrices of the float64 key ``||r||^2 - 2 q.r`` and the block size."""
    nq, nr = len(Q), len(R)
    rn = np.einsum("ij,ij->i", R, R)
    # ranking key ||r||^2 - 2 q.r (the query's own ||q||^2 does not change the order),
    # as one product of augmented matrices: [q, 1] . [-2r, ||r||^2]
    Ra = np.hstack([-2.0 * R, rn[:, None]])
    Qa = np.hstack([Q, np.ones((nq, 1))])
    step = chunk_size if chunk_size is not None else max(1, BLOCK_VALUES // max(nr, 1))
    return rn, Ra, Qa, step


def _select_f64(d2: np.ndarray, k: int, n_cand: int) -> np.ndarray:
    """Columns of the ``k`` smallest keys per row of ``d2``, ties at the k-th place to the lowest."""
    if k < n_cand:
        sel = _smallest(d2, k)
        kth = np.take_along_axis(d2, sel, axis=1).max(axis=1)
        tied = np.flatnonzero((d2 <= kth[:, None]).sum(axis=1) > k)
        for r in tied:                  # lowest indices among the tie at the k-th place
            row = d2[r]
            below = np.flatnonzero(row < kth[r])
            at = np.flatnonzero(row == kth[r])[: k - len(below)]
            sel[r] = np.concatenate([below, at])
        return sel
    order = np.argsort(d2, axis=1, kind="stable")   # every candidate is a neighbour
    return order[:, :k]


def _finish(q: np.ndarray, R: np.ndarray, sel: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Exact squared distances of the selected rows, sorted by (distance, index)."""
    diff = R[sel]
    diff -= q[:, None, :]
    exact = np.einsum("ckd,ckd->ck", diff, diff)
    order = np.lexsort((sel, exact), axis=-1)
    return np.take_along_axis(sel, order, axis=1), np.take_along_axis(exact, order, axis=1)


def _count(stats: dict | None, **counts: int) -> None:
    if stats is not None:
        for key, v in counts.items():
            stats[key] = stats.get(key, 0) + int(v)


def _neighbours_f64(Q: np.ndarray, R: np.ndarray, k: int, *, loo: bool = False,
                    chunk_size: int | None = None, on_block=None,
                    stats: dict | None = None) -> tuple[np.ndarray, np.ndarray]:
    """The float64 search: every key from a float64 BLAS product (the reference of :func:`_neighbours`).

    Candidates are ranked on the chunked BLAS form of the distance
    (``||r||^2 - 2 q.r``, which orders the rows of ``R`` as the distance to
    ``q`` does); ties at the ``k``-th place go to the lowest index of ``R``;
    the ``k`` selected rows get their exact squared distance and are sorted
    by (exact squared distance, index). With ``loo`` (``Q is R``) a row is
    never its own neighbour. ``on_block(a, b, d2)`` sees every block of
    clipped squared distances (diagonal of the LOO blocks set to 0) before
    the search.
    """
    nq, nr = len(Q), len(R)
    idx = np.empty((nq, k), dtype=np.int64)
    dist = np.empty((nq, k))
    if nq == 0:
        return idx, dist
    rn, Ra, Qa, step = _reference_setup(Q, R, chunk_size)
    n_cand = nr - 1 if loo else nr
    for a in range(0, nq, step):
        b = min(nq, a + step)
        q = Q[a:b]
        d2 = Qa[a:b] @ Ra.T
        rows = np.arange(b - a)
        if on_block is not None:
            full = d2 + rn[a:b, None] if loo else d2 + np.einsum("ij,ij->i", q, q)[:, None]
            np.maximum(full, 0.0, out=full)
            if loo:
                full[rows, a + rows] = 0.0
            on_block(a, b, full)
        if loo:
            d2[rows, a + rows] = np.inf
        idx[a:b], dist[a:b] = _finish(q, R, _select_f64(d2, k, n_cand))
    _count(stats, rows=nq, fallback_rows=nq)
    return idx, dist


def _neighbours(Q: np.ndarray, R: np.ndarray, k: int, *, loo: bool = False,
                chunk_size: int | None = None, on_block=None,
                stats: dict | None = None) -> tuple[np.ndarray, np.ndarray]:
    r"""The ``k`` nearest rows of ``R`` to each row of ``Q``: indices and squared distances.

    The result is that of :func:`_neighbours_f64` (same indices, same float64
    distances, same tie rule: sorted by (exact squared distance, index), ties
    at the ``k``-th place to the lowest index, ``loo`` excludes the row
    itself), found by a *certified float32 candidate search*:

    1. The key :math:`t_j = \|r_j\|^2 - 2 q\cdot r_j` is computed for every
       reference by a float32 BLAS product (about twice as fast as float64),
       giving :math:`\tilde t_j`. The references are split into groups of
       ``F32_GROUP``; the ``k' = k + F32_MARGIN`` groups of smallest minimum
       hold the ``k'`` smallest :math:`\tilde t` (a group without any of
       them has its minimum above each of the ``k'`` chosen groups' minima),
       so only those groups are searched. With :math:`s_i` the ``i``-th
       smallest :math:`\tilde t`, every reference outside the ``i`` smallest
       has :math:`\tilde t \ge s_i`.
    2. Error bound. With :math:`u = 2^{-24}`, :math:`\gamma_n = nu/(1-nu)`,
       ``d`` features, the rounding of the inputs to float32, of
       :math:`\|r\|^2` (float64, then float32) and the standard bound of an
       ``n = d + 1`` term float32 dot product give, for every ``j``,

       .. math::

           |\tilde t_j - t_j| \le E = A\,\max_j\|r_j\|^2
               + B\,2\|q\|\max_j\|r_j\|,

       :math:`A = u + \gamma^{64}_d(1+u) + \gamma_n(1+u)(1+\gamma^{64}_d)`,
       :math:`B = 2u + u^2 + \gamma_n(1+u)^2` (Cauchy-Schwarz:
       :math:`\sum_i|q_i r_{ji}| \le \|q\|\|r_j\|`), plus a term for
       float32 underflow, all enlarged by 1 %. The float64 product that
       :func:`_neighbours_f64` ranks on has its own error, bounded the same
       way with float64's :math:`u = 2^{-53}`: :math:`e`.
    3. Certificate. That search takes the ``k`` smallest float64 keys. They
       are the ``k`` smallest :math:`\tilde t` if
       :math:`s_k + E + e < s_{k+1} - E - e`: every one of those is then
       strictly below every other reference in float64 too (no tie to
       break). Otherwise the ``k'`` candidates get their exact squared
       distances :math:`D` (the float64 difference form, relative error
       :math:`\le \gamma^{64}_{d+3}`, :math:`e_D`); sorted by (``D``, index),
       the first ``k`` are certified if
       :math:`D_k + e_D + 2e < D_{k+1} - e_D` (the other candidates) and
       :math:`D_k + e_D + 2e + E < s_{k'} + \|q\|^2` (every non-candidate).
       Both are strict and checked with a margin for their own float64
       rounding: a tie, or a near-tie closer than the bounds, is not
       certified. NaN fails every comparison.
    4. Rows that are not certified take the float64 search of their block
       (the same BLAS product of the same block as :func:`_neighbours_f64`,
       so the same keys bit for bit). The certified rows' ``k`` neighbours
       then get their exact distances and sorting exactly as there.

    The whole call takes the float64 search when ``on_block`` is given (it
    needs the float64 distance block), when ``k'`` is not below the number
    of candidates, or when an input is non-finite or larger than
    ``F32_MAX_ABS``. ``stats``, a dict, is incremented by ``rows`` (queries),
    ``float32_rows`` (certified from the float32 keys alone),
    ``candidate_rows`` (certified on the candidates' exact distances),
    ``fallback_rows`` and ``fallback_blocks`` (float64 searches).
    """
    nq, nr = len(Q), len(R)
    d = Q.shape[1] if Q.ndim == 2 else 0
    n_cand = nr - 1 if loo else nr
    kp = k + F32_MARGIN
    if (on_block is not None or nq == 0 or kp >= n_cand
            or not (np.isfinite(Q).all() and np.isfinite(R).all())
            or max(np.abs(Q).max(initial=0.0), np.abs(R).max(initial=0.0)) > F32_MAX_ABS):
        return _neighbours_f64(Q, R, k, loo=loo, chunk_size=chunk_size, on_block=on_block,
                               stats=stats)
    idx = np.empty((nq, k), dtype=np.int64)
    dist = np.empty((nq, k))
    rn, Ra, Qa, step = _reference_setup(Q, R, chunk_size)

    # error bounds (step 2): per query, uniform over the references
    g64d, g64n, g32n = _gamma(d, _U64), _gamma(d + 1, _U64), _gamma(d + 1, _U32)
    rn_max = float(rn.max()) * (1.0 + g64d)
    r_max = np.sqrt(rn_max)
    qnorm2 = np.einsum("ij,ij->i", Q, Q)
    qnorm = np.sqrt(qnorm2)
    u = _U32
    A = u + g64d * (1 + u) + g32n * (1 + u) * (1 + g64d)
    B = 2 * u + u * u + g32n * (1 + u) ** 2
    E = 1.01 * (A * rn_max + B * 2.0 * qnorm * r_max
                + 2.0**-146 * (np.sqrt(d) * (qnorm + r_max) + d + 2))
    e64 = 1.01 * (g64d * rn_max + g64n * ((1 + g64d) * rn_max + 2.0 * qnorm * r_max)
                  + 2.0**-1070 * (np.sqrt(d) * (qnorm + r_max) + d + 2))
    gD = 1.01 * _gamma(d + 3, _U64)
    tiny = (2 * d + 8) * 2.0**-1070                 # float64 underflow in D

    # float32 references, padded to whole groups (step 1)
    group = max(1, min(F32_GROUP, nr // (4 * kp)))
    n_groups = -(-nr // group)
    Ra32 = np.zeros((group * n_groups, d + 1), dtype=np.float32)
    Ra32[:nr] = Ra
    Qa32 = Qa.astype(np.float32)
    offsets = n_groups * np.arange(group)           # group t = columns t, t + n_groups, ...

    for a in range(0, nq, step):
        b = min(nq, a + step)
        rows = np.arange(b - a)
        q = Q[a:b]
        t32 = Qa32[a:b] @ Ra32.T
        t32[:, nr:] = np.inf
        if loo:
            t32[rows, a + rows] = np.inf
        minima = t32.reshape(b - a, group, n_groups).min(axis=1)
        cols = (_smallest(minima, kp)[:, :, None] + offsets).reshape(b - a, -1)
        vals = t32[rows[:, None], cols]
        # the k' smallest t32 first, with s[:, i] the (i+1)-th smallest for i = k-1, k, k'-1
        order = np.argpartition(vals, [k - 1, k, kp - 1], axis=1)[:, :kp]
        cand = cols[rows[:, None], order]
        s = vals[rows[:, None], order].astype(np.float64)
        Eq, eq = E[a:b], e64[a:b]

        # step 3, float32 keys alone
        gap = s[:, k] - s[:, k - 1]
        margin = 2.0 * (Eq + eq) + 4 * _U64 * (np.abs(s[:, k]) + np.abs(s[:, k - 1]))
        ok32 = gap > margin
        sel = cand[:, :k].copy()

        # step 3, exact distances of the candidates of the other rows
        rest = np.flatnonzero(~ok32)
        okD = np.zeros(b - a, dtype=bool)
        if len(rest):
            c = cand[rest]
            diff = R[c] - q[rest, None, :]
            D = np.einsum("ckd,ckd->ck", diff, diff)
            o = np.lexsort((c, D), axis=-1)
            c, D = np.take_along_axis(c, o, axis=1), np.take_along_axis(D, o, axis=1)
            Dk, Dk1 = D[:, k - 1], D[:, k]
            upper = Dk + gD * Dk + tiny + 2.0 * eq[rest]
            inside = upper + 4 * _U64 * (Dk + Dk1) < Dk1 - gD * Dk1 - tiny
            qn = qnorm2[a:b][rest]
            lower = s[rest, kp - 1] + qn - g64d * qn
            outside = (upper + Eq[rest]
                       + 8 * _U64 * (upper + Eq[rest] + np.abs(s[rest, kp - 1]) + qn)) < lower
            good = inside & outside
            okD[rest[good]] = True
            sel[rest[good]] = c[good, :k]
        ok = ok32 | okD
        idx[a:b], dist[a:b] = _finish(q, R, sel)

        # step 4: the float64 search of this block for the rows left
        bad = np.flatnonzero(~ok)
        if len(bad):
            d2 = Qa[a:b] @ Ra.T
            if loo:
                d2[rows, a + rows] = np.inf
            idx[a + bad], dist[a + bad] = _finish(q[bad], R, _select_f64(d2[bad], k, n_cand))
        _count(stats, rows=b - a, float32_rows=ok32.sum(), candidate_rows=okD.sum(),
               fallback_rows=len(bad), fallback_blocks=bool(len(bad)))
    return idx, dist


_POOLS: dict[int, ThreadPoolExecutor] = {}
_POOLS_LOCK = threading.Lock()
# a forked child has none of the parent's worker threads: it starts its own pools
os.register_at_fork(after_in_child=_POOLS.clear)


def _argpartition_rows(d2: np.ndarray, a: int, b: int, k: int) -> np.ndarray:
    return np.argpartition(d2[a:b], k - 1, axis=1)[:, :k]


def _smallest(d2: np.ndarray, k: int) -> np.ndarray:
    """Column indices of the ``k`` smallest values per row (unordered), rows split over threads."""
    threads = min(SEARCH_THREADS, d2.shape[0] // 64)
    if threads <= 1:
        return _argpartition_rows(d2, 0, d2.shape[0], k)
    with _POOLS_LOCK:
        pool = _POOLS.get(threads)
        if pool is None:
            pool = _POOLS[threads] = ThreadPoolExecutor(threads, thread_name_prefix="eknn")
    bounds = np.linspace(0, d2.shape[0], threads + 1).astype(int)
    parts = [pool.submit(_argpartition_rows, d2, int(a), int(b), k)
             for a, b in zip(bounds[:-1], bounds[1:])]
    return np.concatenate([f.result() for f in parts])


def _powered(d2: np.ndarray, beta: float) -> np.ndarray:
    """``d**beta`` from squared distances."""
    return d2 if beta == 2 else d2 ** (beta / 2.0)


def _class_weights(s: np.ndarray, cls: np.ndarray, n: int) -> np.ndarray:
    """``L[j, q] = -sum over the neighbours i of class q of log(1 - s[j, i])``, shape (rows, n)."""
    rows = s.shape[0]
    flat = (np.arange(rows)[:, None] * n + cls).ravel()
    ell = -np.log1p(-s)
    return np.bincount(flat, weights=ell.ravel(), minlength=rows * n).reshape(rows, n)


def _combine(L: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Dempster combination of the class-wise simple masses, from ``L = -log m^q(Ω)``.

    Returns ``(singletons (rows, n), omega (rows,))``. With ``Lmax = max_q L_q``
    the unnormalised masses are scaled by ``exp(-sum L + Lmax)``:
    ``a_q = exp(L_q - Lmax) (1 - exp(-L_q))`` and ``a_Ω = exp(-Lmax)``, all in
    [0, 1] and summing to at least 1, so nothing overflows or cancels.
    """
    lmax = L.max(axis=1, keepdims=True)
    a = np.exp(L - lmax) * -np.expm1(-L)
    a_omega = np.exp(-lmax[:, 0])
    total = a.sum(axis=1) + a_omega
    return a / total[:, None], a_omega / total


# --------------------------------------------------------------------------- the classifier

class EKNN:
    """Evidential k-NN classifier: feature vectors -> masses on singletons and Ω.

    Parameters
    ----------
    n_classes : int
        Number of classes ``n`` (>= 2, at most ``MAX_CLASSES``); label ``q``
        is hypothesis ``q`` of the frame, bit ``q`` of the subset masks.
    k : int
        Number of neighbours (>= 1).
    alpha : float
        The largest support one neighbour gives, in the open interval (0, 1).
    beta : int or float
        Exponent of the distance in :math:`\\phi_q(d) = \\exp(-\\gamma_q d^\\beta)` (> 0).
    optimize : bool
        Fit γ by minimising the leave-one-out error; False keeps the initial γ.
    max_train : int or None
        Largest reference set (>= n_classes); above it a seeded class-stratified
        random subsample is kept. None keeps every training vector.
    seed : int or None
        Seed of that subsample (the only randomness). None: not reproducible.
    standardize : bool
        Scale every feature to zero mean and unit variance (training statistics).

    Attributes
    ----------
    gamma_ : ndarray, shape (n_classes,)
        Fitted :math:`\\gamma_q`.
    gamma_init_ : ndarray, shape (n_classes,)
        Their initial values.
    loss_ : float
        The leave-one-out objective at ``gamma_`` (at the initial γ without optimisation).
    loss_init_ : float
        The objective at ``gamma_init_``.
    mean_, scale_ : ndarray, shape (D,)
        Standardisation (0 and 1 with ``standardize=False``).
    reference_ : ndarray, shape (M_ref, D)
        The standardised reference vectors, in canonical order.
    labels_ : ndarray of int, shape (M_ref,)
    class_counts_ : ndarray of int, shape (n_classes,)
        Reference vectors per class.
    n_iter_ : int
        L-BFGS-B iterations (0 without optimisation).
    """

    def __init__(self, n_classes: int, *, k: int = 10, alpha: float = 0.95, beta: int = 2,
                 optimize: bool = True, max_train: int | None = 5000, seed: int | None = 0,
                 standardize: bool = True) -> None:
        owner = "EKNN"
        _check_int(n_classes, "n_classes", owner, 2)
        if n_classes > MAX_CLASSES:
            raise EKNNError(f"The 'n_classes' parameter of {owner} must be at most {MAX_CLASSES} "
                            f"(the mass has 2**n_classes columns). Got {n_classes!r}.")
        _check_int(k, "k", owner, 1)
        if not (isinstance(alpha, numbers.Real) and not isinstance(alpha, bool)
                and 0.0 < float(alpha) < 1.0):
            raise EKNNError(f"The 'alpha' parameter of {owner} must be a number in the open "
                            f"interval (0, 1). Got {alpha!r} instead.")
        if not (isinstance(beta, numbers.Real) and not isinstance(beta, bool)
                and np.isfinite(float(beta)) and float(beta) > 0):
            raise EKNNError(f"The 'beta' parameter of {owner} must be a positive number. "
                            f"Got {beta!r} instead.")
        for name, v in (("optimize", optimize), ("standardize", standardize)):
            if not isinstance(v, (bool, np.bool_)):
                raise EKNNError(f"The {name!r} parameter of {owner} must be True or False. "
                                f"Got {v!r} instead.")
        if max_train is not None:
            _check_int(max_train, "max_train", owner, max(2, int(n_classes)))
        if seed is not None and not _is_int(seed):
            raise EKNNError(f"The 'seed' parameter of {owner} must be an integer or None. "
                            f"Got {seed!r} instead.")
        self.n_classes = int(n_classes)
        self.k = int(k)
        self.alpha = float(alpha)
        self.beta = int(beta) if isinstance(beta, numbers.Integral) else float(beta)
        self.optimize = bool(optimize)
        self.max_train = None if max_train is None else int(max_train)
        self.seed = None if seed is None else int(seed)
        self.standardize = bool(standardize)

    # ---------------------------------------------------------------- params, repr

    def get_params(self) -> dict[str, Any]:
        """The constructor parameters, as given."""
        return {name: getattr(self, name) for name in _PARAMS}

    def __repr__(self) -> str:
        args = ", ".join(f"{name}={getattr(self, name)!r}" for name in _PARAMS)
        return f"EKNN({args})"

    @property
    def fitted(self) -> bool:
        return hasattr(self, "gamma_")

    def _require_fitted(self, what: str) -> None:
        if not self.fitted:
            raise NotFittedError(f"EKNN.{what}: the classifier is not fitted; call fit(Z, y) "
                                 f"first (or EKNN.from_dict / EKNN.load).")

    # ---------------------------------------------------------------- fit

    def fit(self, Z: Any, y: Any, sample_weight: Any = None) -> EKNN:
        """Fit the reference set, the standardisation and γ.

        Parameters
        ----------
        Z : array_like, shape (M, D)
            Training vectors, finite, at least two.
        y : array_like of int, shape (M,)
            Their classes, in ``0 .. n_classes - 1``.
        sample_weight : array_like, shape (M,), optional
            Non-negative weights of the vectors in the leave-one-out objective
            (they do not change the neighbour evidence itself).

        Returns
        -------
        self
        """
        owner = "EKNN.fit"
        Z = _as_matrix(Z, "Z", owner)
        m, d = Z.shape
        if m < 2:
            raise EKNNError(f"The 'Z' argument of {owner} must have at least 2 training vectors "
                            f"(the leave-one-out objective needs another one). "
                            f"Got shape {Z.shape}.")
        y = _labels(y, m, self.n_classes, owner)
        w = _weights(sample_weight, m, owner)
        n = self.n_classes

        # Canonical order: features first, then label, then weight (lexsort: last key first).
        order = np.lexsort((w, y) + tuple(Z[:, j] for j in range(d - 1, -1, -1)))
        Z, y, w = Z[order], y[order], w[order]

        if self.standardize:
            mean = Z.mean(axis=0)
            scale = Z.std(axis=0)
            scale[~(scale > 0)] = 1.0
        else:
            mean, scale = np.zeros(d), np.ones(d)

        if self.max_train is not None and m > self.max_train:
            keep = self._subsample(y)
            Z, y, w = Z[keep], y[keep], w[keep]
        if not w.sum() > 0:
            raise EKNNError(f"The 'sample_weight' argument of {owner} must give the reference "
                            f"subsample (max_train={self.max_train}) a positive total weight. "
                            f"Got all zeros there.")
        R = (Z - mean) / scale
        mr = len(R)
        counts = np.bincount(y, minlength=n)

        # One pass over the pairwise distances: the LOO neighbour sets and the
        # within-class sums of d**beta behind the initial gamma.
        onehot = np.zeros((mr, n))
        onehot[np.arange(mr), y] = 1.0
        within = np.zeros(n)
        total = [0.0]

        def on_block(a: int, b: int, d2: np.ndarray) -> None:
            p = _powered(d2, self.beta)
            sums = p @ onehot
            within[:] += np.bincount(y[a:b], weights=sums[np.arange(b - a), y[a:b]], minlength=n)
            total[0] += float(sums.sum())

        k_loo = min(self.k, mr - 1)
        idx, d2 = _neighbours(R, R, k_loo, loo=True, on_block=on_block)

        pairs = counts * (counts - 1.0)
        all_pairs = mr * (mr - 1.0)
        fallback = 1.0 / (total[0] / all_pairs) if total[0] > 0 else 1.0
        gamma0 = np.full(n, fallback)
        ok = (pairs > 0) & (within > 0)
        gamma0[ok] = pairs[ok] / within[ok]

        cls = y[idx]
        u = _powered(d2, self.beta)
        target = np.zeros((mr, n))
        target[np.arange(mr), y] = 1.0
        wn = w / w.sum()
        objective = _LOOObjective(u, cls, target, wn, self.alpha, n)

        theta0 = np.log(gamma0)
        loss0 = objective.value(theta0)
        theta, n_iter = theta0, 0
        if self.optimize:
            from scipy.optimize import minimize

            res = minimize(objective, theta0, jac=True, method="L-BFGS-B",
                           bounds=[(t - THETA_RANGE, t + THETA_RANGE) for t in theta0],
                           options={"maxiter": MAX_ITER})
            if np.all(np.isfinite(res.x)) and objective.value(res.x) <= loss0:
                theta = res.x
            n_iter = int(res.nit)

        self.mean_ = mean
        self.scale_ = scale
        self.reference_ = np.ascontiguousarray(R)
        self.labels_ = y
        self.class_counts_ = counts.astype(np.int64)
        self.gamma_init_ = gamma0
        self.gamma_ = np.exp(theta)
        self.loss_init_ = float(loss0)
        self.loss_ = float(objective.value(theta))
        self.n_iter_ = n_iter
        return self

    def _subsample(self, y: np.ndarray) -> np.ndarray:
        """Indices (sorted) of a seeded class-stratified subsample of ``max_train`` rows."""
        n, size, m = self.n_classes, self.max_train, len(y)
        counts = np.bincount(y, minlength=n)
        num = size * counts
        alloc = num // m
        rem = num % m
        short = size - int(alloc.sum())
        # largest remainder first, ties to the lower class
        for q in sorted(range(n), key=lambda c: (-int(rem[c]), c))[:short]:
            alloc[q] += 1
        present = counts > 0
        alloc[present & (alloc == 0)] = 1
        while alloc.sum() > size:               # the bumps above took a few from the largest
            q = int(np.argmax(alloc))
            alloc[q] -= 1
        rng = np.random.default_rng(self.seed)
        keep = [rng.choice(np.flatnonzero(y == q), size=int(alloc[q]), replace=False)
                for q in range(n) if alloc[q] > 0]
        return np.sort(np.concatenate(keep))

    # ---------------------------------------------------------------- predict

    def focal_masses(self, Z: Any, *, chunk_size: int | None = None) -> np.ndarray:
        """Compact masses, shape (M, n_classes + 1): ``m({ω_0}) .. m({ω_{n-1}}), m(Ω)``.

        ``chunk_size`` is the number of queries per distance block (default:
        as many as keep a block under ``BLOCK_VALUES`` values).
        """
        self._require_fitted("focal_masses")
        owner = "EKNN.mass_values"
        Z = _as_matrix(Z, "Z", owner, n_features=len(self.mean_))
        if chunk_size is not None:
            _check_int(chunk_size, "chunk_size", owner, 1)
        Q = (Z - self.mean_) / self.scale_
        k = min(self.k, len(self.reference_))
        idx, d2 = _neighbours(Q, self.reference_, k, chunk_size=chunk_size)
        cls = self.labels_[idx]
        s = self.alpha * np.exp(-self.gamma_[cls] * _powered(d2, self.beta))
        single, omega = _combine(_class_weights(s, cls, self.n_classes))
        return np.concatenate([single, omega[:, None]], axis=1)

    def mass_values(self, Z: Any, *, chunk_size: int | None = None) -> np.ndarray:
        """The combined mass of each row of ``Z``, shape (M, 2**n_classes).

        Subsets by bitmask (bit q <-> class q): mass on the singletons
        ``1 << q`` and on Ω (``2**n - 1``) only; rows sum to 1. ``Z`` must
        be finite (a NaN row raises :class:`EKNNError`, a ``ValueError``).
        """
        self._require_fitted("mass_values")
        f = self.focal_masses(Z, chunk_size=chunk_size)
        n = self.n_classes
        out = np.zeros((len(f), 1 << n))
        out[:, 1 << np.arange(n)] = f[:, :n]
        out[:, (1 << n) - 1] = f[:, n]
        return out

    def pignistic(self, Z: Any, *, chunk_size: int | None = None) -> np.ndarray:
        """BetP(ω_q) = m({ω_q}) + m(Ω)/n, shape (M, n_classes)."""
        self._require_fitted("pignistic")
        f = self.focal_masses(Z, chunk_size=chunk_size)
        return f[:, :-1] + f[:, -1:] / self.n_classes

    def predict(self, Z: Any, *, chunk_size: int | None = None) -> np.ndarray:
        """The class of largest pignistic probability (ties: the lower class)."""
        self._require_fitted("predict")
        return np.argmax(self.pignistic(Z, chunk_size=chunk_size), axis=1)

    # ---------------------------------------------------------------- persistence

    def to_dict(self) -> dict[str, Any]:
        """Everything needed to predict, as a flat dict of plain scalars and arrays.

        Scalars are ``str``/``int``/``float``/``bool``/``None``; arrays are
        ``numpy`` arrays (``.tolist()`` them for JSON). No pickle is needed to
        store or load it.
        """
        self._require_fitted("to_dict")
        d: dict[str, Any] = {"format": FORMAT, "version": FORMAT_VERSION}
        d.update(self.get_params())
        d.update({
            "loss": self.loss_, "loss_init": self.loss_init_, "n_iter": self.n_iter_,
            "mean": self.mean_.copy(), "scale": self.scale_.copy(),
            "reference": self.reference_.copy(), "labels": self.labels_.copy(),
            "gamma": self.gamma_.copy(), "gamma_init": self.gamma_init_.copy(),
        })
        return d

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> EKNN:
        """Rebuild a fitted classifier from :meth:`to_dict` output (arrays may be lists)."""
        owner = "EKNN.from_dict"
        if not isinstance(d, dict):
            raise EKNNError(f"The 'd' argument of {owner} must be a dict from EKNN.to_dict. "
                            f"Got {type(d).__name__}.")
        if d.get("format") != FORMAT or d.get("version") != FORMAT_VERSION:
            raise EKNNError(f"The 'd' argument of {owner} must have format {FORMAT!r} version "
                            f"{FORMAT_VERSION}. Got format {d.get('format')!r} version "
                            f"{d.get('version')!r}.")
        missing = [key for key in _PARAMS + ("loss", "loss_init", "n_iter", "mean", "scale",
                                             "reference", "labels", "gamma", "gamma_init")
                   if key not in d]
        if missing:
            raise EKNNError(f"The 'd' argument of {owner} lacks the entries {missing}.")
        model = cls(**{name: d[name] for name in _PARAMS})
        n = model.n_classes
        mean = np.asarray(d["mean"], dtype=np.float64)
        scale = np.asarray(d["scale"], dtype=np.float64)
        dim = mean.shape[0] if mean.ndim == 1 else -1
        ref = _as_matrix(d["reference"], "reference", owner, n_features=dim if dim > 0 else None,
                         kind="entry")
        checks = [
            ("mean", mean, (dim,), np.isfinite(mean).all()),
            ("scale", scale, (dim,), np.isfinite(scale).all() and (scale > 0).all()),
            ("gamma", np.asarray(d["gamma"], dtype=np.float64), (n,), None),
            ("gamma_init", np.asarray(d["gamma_init"], dtype=np.float64), (n,), None),
        ]
        for key, arr, shape, good in checks:
            if good is None:
                good = bool(np.isfinite(arr).all() and (arr > 0).all())
            if dim < 1 or arr.shape != shape or not good:
                raise EKNNError(f"The {key!r} entry of {owner} must be a finite (positive for "
                                f"scale and gamma) array of shape {shape}. Got shape {arr.shape}.")
        if len(ref) < 1:
            raise EKNNError(f"The 'reference' entry of {owner} must have at least one vector. "
                            f"Got shape {ref.shape}.")
        labels = _labels(d["labels"], len(ref), n, owner, name="labels", kind="entry")
        model.mean_, model.scale_ = mean, scale
        model.reference_ = np.ascontiguousarray(ref)
        model.labels_ = labels
        model.class_counts_ = np.bincount(labels, minlength=n).astype(np.int64)
        model.gamma_ = checks[2][1]
        model.gamma_init_ = checks[3][1]
        model.loss_ = float(d["loss"])
        model.loss_init_ = float(d["loss_init"])
        model.n_iter_ = int(d["n_iter"])
        return model

    def save(self, path: str | os.PathLike) -> Path:
        """Write :meth:`to_dict` to a ``.npz`` file (arrays + one JSON string), atomically.

        The file loads with ``numpy.load(allow_pickle=False)``: nothing in it is executed.
        """
        d = self.to_dict()
        arrays = {key: v for key, v in d.items() if isinstance(v, np.ndarray)}
        meta = {key: v for key, v in d.items() if not isinstance(v, np.ndarray)}
        path = Path(path)
        return atomic_write(path, lambda fh: np.savez(fh, meta=np.array(json.dumps(meta)),
                                                      **arrays))

    @classmethod
    def load(cls, path: str | os.PathLike) -> EKNN:
        """Read a file written by :meth:`save` (``allow_pickle=False``)."""
        try:
            with np.load(path, allow_pickle=False) as f:
                d = json.loads(str(f["meta"]))
                d.update({key: f[key] for key in f.files if key != "meta"})
        except (OSError, ValueError, KeyError) as exc:
            raise EKNNError(f"The 'path' argument of EKNN.load must be an EK-NN model file "
                            f"written by EKNN.save. Could not read {str(path)!r}: {exc}") from None
        return cls.from_dict(d)


class _LOOObjective:
    """The leave-one-out error ``E(θ)`` (γ = exp θ) and its gradient, on (M, k) arrays.

    With ``s = α exp(-γ_c u)`` per neighbour, ``L_q = -Σ log(1 - s)`` over the
    neighbours of class q, ``BetP`` from :func:`_combine` and ``ρ_q = m_q + m_Ω``:

    * ``∂BetP_r/∂L_q = ρ_q (δ_rq - BetP_r)``,
    * ``∂e_j/∂L_q = 2 ρ_q ((BetP_q - t_q) - Σ_r (BetP_r - t_r) BetP_r)``,
    * ``∂L_q/∂γ_q = -Σ_{i of class q} u_i s_i / (1 - s_i)``,
    * ``∂E/∂θ_q = γ_q Σ_j w_j ∂e_j/∂L_q ∂L_q/∂γ_q``.
    """

    def __init__(self, u: np.ndarray, cls: np.ndarray, target: np.ndarray, weights: np.ndarray,
                 alpha: float, n: int) -> None:
        self.u, self.cls, self.target, self.w = u, cls, target, weights
        self.alpha, self.n = alpha, n
        rows = u.shape[0]
        self.flat = (np.arange(rows)[:, None] * n + cls).ravel()
        self.size = rows * n

    def _sum(self, v: np.ndarray) -> np.ndarray:
        return np.bincount(self.flat, weights=v.ravel(), minlength=self.size).reshape(-1, self.n)

    def _forward(self, theta: np.ndarray):
        gamma = np.exp(theta)
        s = self.alpha * np.exp(-gamma[self.cls] * self.u)
        single, omega = _combine(self._sum(-np.log1p(-s)))
        betp = single + omega[:, None] / self.n
        resid = betp - self.target
        return gamma, s, single, omega, betp, resid

    def value(self, theta: np.ndarray) -> float:
        resid = self._forward(np.asarray(theta, dtype=np.float64))[-1]
        return float(self.w @ np.einsum("ij,ij->i", resid, resid))

    def __call__(self, theta: np.ndarray) -> tuple[float, np.ndarray]:
        gamma, s, single, omega, betp, resid = self._forward(np.asarray(theta, dtype=np.float64))
        loss = float(self.w @ np.einsum("ij,ij->i", resid, resid))
        rho = single + omega[:, None]
        inner = np.einsum("ij,ij->i", resid, betp)
        de_dl = 2.0 * rho * (resid - inner[:, None])
        dl_dg = self._sum(-self.u * s / (1.0 - s))
        grad = gamma * (self.w @ (de_dl * dl_dg))
        return loss, grad
