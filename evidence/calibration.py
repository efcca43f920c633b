"""Learned discounting: evidence that knows what it does not know.

Two pieces, both pure numpy/scipy:

- :func:`contextual_discount` — Mercier, Quost and Denœux's *contextual
  discounting*: one reliability per hypothesis (or per context of a
  partition) instead of one per source.
- :class:`FusionCalibrator` — the reliabilities of several sources (per
  source, per class, as a function of how many frames have been seen), and
  optionally the forgetting of a temporal recursion, fitted by minimising the
  negative log-likelihood of the true class under the pignistic probability
  of the **fused** output. A source is trusted exactly as much as trusting it
  helps the fusion.

Contextual discounting
----------------------
With reliabilities ``β_1 … β_n`` (one per hypothesis θ_k), the discounted mass
is the disjunctive combination of ``m`` with the ``n`` masses
``m_k(∅) = β_k``, ``m_k({θ_k}) = 1 - β_k``. In the implicability domain
(``b(A) = Σ_{B ⊆ A} m(B)``) that is one product per subset::

    b'(A) = b(A) · Π_{k : θ_k ∉ A} β_k

followed by a Möbius inversion, ``O(n·2^n)`` per mass. ``β_k = 1`` for every k
keeps ``m``; ``β_k = 0`` for every k gives the vacuous mass; the singleton
plausibilities become ``pl'({θ_k}) = 1 - β_k (1 - pl({θ_k}))``. With a
general partition into contexts ``A_1 … A_L`` the product runs over the
contexts not contained in ``A``; the single context ``{Ω}`` is Shafer's
classical discounting (:meth:`Mass.discount`). On the binary frame the
singleton contexts with equal reliabilities are classical discounting too (for
normalised masses); on three or more hypotheses they are not: the discounted
mass also moves to the unions of pairs, triples, ….

References
----------
.. [1] D. Mercier, B. Quost, T. Denœux, "Refined modeling of sensor
   reliability in the belief function framework using contextual
   discounting", Information Fusion 9(2), 2008, pp. 246–258.
.. [2] P. Smets, "Belief functions: the disjunctive rule of combination and
   the generalized Bayesian theorem", Int. J. Approx. Reasoning 9, 1993.
.. [3] D. C. Liu, J. Nocedal, "On the limited memory BFGS method for large
   scale optimization", Math. Programming 45, 1989 (L-BFGS).
"""

from __future__ import annotations

import math
import numbers
from collections.abc import Iterable, Sequence
from typing import Any

import numpy as np
from scipy.optimize import minimize
from scipy.special import expit, logit

from evidence import _fmt
from evidence._frame import Frame, SubsetLike
from evidence._mass import NEG_TOL, SUM_TOL, Mass, _snap
from evidence.exceptions import InvalidMassError, NotFittedError

__all__ = [
    "contextual_discount",
    "FusionCalibrator",
    "PER_CLASS_LIMIT",
    "RELIABILITY_MARGIN",
    "PROBABILITY_FLOOR",
]

#: Largest frame on which :class:`FusionCalibrator` fits one reliability per
#: class. Per-class (contextual) discounting spreads every focal set over all
#: of its supersets, so each discounted mass is dense (``2**n`` focal sets) and
#: needs a Möbius transform per source, per frame and per objective evaluation;
#: beyond 8 hypotheses (256 focal sets) that is the whole cost of the fit, and
#: ``n`` reliabilities per source would be fitted from the few training rows of
#: each class.
PER_CLASS_LIMIT = 8

#: The fitted reliabilities are ``(1 - RELIABILITY_MARGIN) · sigmoid(z)``: never
#: exactly 1, so every discounted source keeps some mass on Ω and Dempster's
#: rule is defined (``K < 1``) whatever the sources say.
RELIABILITY_MARGIN = 1e-6

#: Probabilities in the objective are floored at this value
#: (``p ↦ ε + (1 - ε) p``), so one confidently wrong frame costs at most
#: ``-log ε ≈ 13.8`` nats and still has a gradient.
PROBABILITY_FLOOR = 1e-6

#: A fused non-empty mass at or below this is treated as total conflict (only
#: floating-point underflow gets there; see :class:`FusionCalibrator`).
_TINY = 1e-300

#: Target size (float64 values) of one block of per-source arrays.
_BLOCK = 1 << 22

#: Frames per block in the recursive objective (rows drop out block by block).
_FRAMES_PER_BLOCK = 8

FORMAT = "evidence.FusionCalibrator/1"


# ---------------------------------------------------------------------------
# contextual discounting
# ---------------------------------------------------------------------------
def _singleton_factor(beta: np.ndarray) -> np.ndarray:
    """``f(A) = Π_{k ∉ A} β_k`` for every subset A: ``(..., n) -> (..., 2**n)``.

    Built by doubling: after step k the last axis covers bits ``0..k``; the
    half with bit k clear (θ_k ∉ A) is multiplied by ``β_k``.
    """
    f = np.ones(beta.shape[:-1] + (1,))
    for k in range(beta.shape[-1]):
        f = np.concatenate([f * beta[..., k:k + 1], f], axis=-1)
    return f


def _context_factor(beta: np.ndarray, masks: Sequence[int], n: int) -> np.ndarray:
    """``f(A) = Π_{l : A_l ⊄ A} β_l`` for contexts ``A_l`` (bitmasks)."""
    idx = np.arange(1 << n)
    f = np.ones(beta.shape[:-1] + (1 << n,))
    for l, c in enumerate(masks):
        inside = (idx & c) == c
        f = f * np.where(inside, 1.0, beta[..., l:l + 1])
    return f


def _check_reliability(x: Any, param: str, owner: str) -> np.ndarray:
    try:
        arr = np.asarray(x, dtype=np.float64)
    except (TypeError, ValueError):
        raise TypeError(
            f"The {param!r} parameter of {owner} must be a number or an array of numbers in "
            f"[0, 1]. Got {type(x).__name__} {x!r}.") from None
    bad = ~np.isfinite(arr) | (arr < 0) | (arr > 1)
    if np.any(bad):
        pos = tuple(int(i) for i in np.argwhere(bad)[0]) if arr.ndim else ()
        where = f" at index {pos}" if arr.ndim else ""
        raise ValueError(
            f"The {param!r} parameter of {owner} must lie in [0, 1] (1 keeps the source, 0 "
            f"makes it vacuous). Got {float(arr[pos])!r}{where}.")
    return arr


def _context_masks(frame: Frame, contexts: Iterable[SubsetLike], owner: str) -> list[int]:
    if isinstance(contexts, (str, bytes)):
        raise TypeError(
            f"The 'contexts' parameter of {owner} must be a sequence of subsets (names, name "
            f"tuples or bitmasks). Got the single string {contexts!r}; did you mean [{contexts!r}]?")
    try:
        masks = [frame.mask(c) for c in contexts]
    except TypeError:
        raise TypeError(
            f"The 'contexts' parameter of {owner} must be a sequence of subsets. Got "
            f"{type(contexts).__name__} {contexts!r}.") from None
    if not masks:
        raise ValueError(f"The 'contexts' parameter of {owner} must hold at least one subset. "
                         "Got an empty sequence.")
    for i, c in enumerate(masks):
        if c == 0:
            raise ValueError(
                f"The 'contexts' parameter of {owner} must hold non-empty subsets. Got ∅ at "
                f"position {i}.")
    return masks


def contextual_discount(mass: Mass, reliability: Any, *,
                        contexts: Iterable[SubsetLike] | None = None) -> Mass:
    """Contextual discounting: one reliability per hypothesis (Mercier et al. 2008).

    ``β_k`` is the reliability of the source when the truth is ``θ_k``. The
    result is the disjunctive combination of ``mass`` with the masses
    ``m_k(∅) = β_k, m_k({θ_k}) = 1 - β_k``; in closed form
    ``b'(A) = b(A) · Π_{θ_k ∉ A} β_k`` on the implicability, then Möbius-inverted.

    Parameters
    ----------
    mass : Mass
        Any mass (``m(∅) > 0`` allowed), batch shape ``batch_shape``.
    reliability : float or array_like, values in [0, 1]
        Broadcastable to ``batch_shape + (n,)``: the **last axis is always the
        hypothesis axis**, in frame order (a scalar means the same reliability
        for every hypothesis). Leading axes broadcast against ``batch_shape``;
        the result has the broadcast batch shape.
    contexts : sequence of subsets, optional
        Discount by contexts ``A_1 … A_L`` instead of the singletons: the
        masses ``m_l(∅) = β_l, m_l(A_l) = 1 - β_l``, so
        ``b'(A) = b(A) · Π_{A_l ⊄ A} β_l`` and the last axis of
        ``reliability`` has length L. Mercier et al. use a partition of the
        frame; ``contexts=[frame]`` (the coarsest one) is classical
        discounting, :meth:`Mass.discount`.

    Returns
    -------
    Mass
        ``β = 1`` everywhere keeps ``mass``; ``β = 0`` everywhere gives the
        vacuous mass; ``pl'({θ_k}) = 1 - β_k (1 - pl({θ_k}))``.

    Raises
    ------
    ValueError
        A reliability outside [0, 1] (or NaN), a shape that does not
        broadcast, an empty context.

    Notes
    -----
    Equal reliabilities on the singletons are *not* classical discounting on
    three or more hypotheses: ``b'(A) = r^{n-|A|} b(A)`` instead of
    ``r·b(A)``, so part of the mass of ``{a}`` goes to ``{a, b}``, ``{a, c}``
    and not only to Ω. On the binary frame (and for normalised masses) the two
    coincide.

    References
    ----------
    .. [1] D. Mercier, B. Quost, T. Denœux, "Refined modeling of sensor
       reliability in the belief function framework using contextual
       discounting", Information Fusion 9(2), 2008, pp. 246–258.

    Examples
    --------
    >>> from evidence import Frame, Mass
    >>> f = Frame(["operating", "requesting"])
    >>> m = Mass.from_dict(f, {"operating": 0.6, "requesting": 0.4})
    >>> contextual_discount(m, [1.0, 0.5])      # doubt it only when the truth is 'requesting'
    m({operating}=0.3, {requesting}=0.4, Ω=0.3)
    >>> contextual_discount(m, 0.5).allclose(m.discount(0.5))
    True
    """
    owner = "contextual_discount"
    if not isinstance(mass, Mass):
        raise TypeError(f"The 'mass' parameter of {owner} must be an evidence.Mass. "
                        f"Got {type(mass).__name__}.")
    frame = mass.frame
    n = len(frame)
    masks = None if contexts is None else _context_masks(frame, contexts, owner)
    L = n if masks is None else len(masks)
    r = _check_reliability(reliability, "reliability", owner)
    if r.ndim == 0:
        r = np.full(L, float(r))
    target = mass.batch_shape + (L,)
    what = "one per hypothesis, in frame order" if masks is None else "one per context"
    try:
        shape = np.broadcast_shapes(r.shape, target)
    except ValueError:
        shape = None
    if shape is None or shape[-1] != L:
        raise ValueError(
            f"The 'reliability' parameter of {owner} must broadcast to batch_shape + ({L},) = "
            f"{target} (the last axis holds the reliabilities, {what}). Got shape {r.shape}.")
    batch = shape[:-1]
    _fmt.check_dense(n, batch, owner)
    r = np.broadcast_to(r, shape)
    f = _singleton_factor(r) if masks is None else _context_factor(r, masks, n)
    bp = mass._implicability() * f
    if bp.shape != batch + (frame.size,):      # mass batch smaller than the reliability's
        bp = np.broadcast_to(bp, batch + (frame.size,))
    out = _fmt.mobius_sub(bp)
    _snap(out, bp, n, clip=True)
    return Mass._wrap(frame, out)


# ---------------------------------------------------------------------------
# the per-source discounting kernels of the calibrator
# ---------------------------------------------------------------------------
# Internal layout (every per-column, per-source and per-frame slice is then
# contiguous, which is what makes the fit fast on the 3-column binary frame):
#
#   data   (L, d, S, N)     fixed per-source statistics, prepared once
#   beta   (L, C, S, N|1)   reliabilities (C = n per class, or 1)
#   q'     (L, c, S, N)     commonalities of the discounted sources on the
#                           c = 2**n - 1 non-empty subsets (bitmask order)
#   P, q   (L, c, N)        their product over the sources, the fused q
#
# L is the frame axis (T frames, or the P scored positions), N the rows.
# q'(∅) = 1 always and is never needed: the fused normalised mass and its
# pignistic probability are ratios of linear forms in the fused commonalities
# of the non-empty subsets (see _linear_forms). Each kernel gives q' for
# reliabilities β (q) and the vector-Jacobian product from a gradient on q'
# back to β (vjp).
def _to_layout(x: np.ndarray) -> np.ndarray:
    """``(N, L, S, k) -> (L, k, S, N)``, contiguous."""
    return np.ascontiguousarray(x.transpose(1, 3, 2, 0))


def _passes1(x: np.ndarray, op: str) -> np.ndarray:
    """The zeta/Möbius transforms of :mod:`evidence._fmt` along axis 1 of ``(L, 2**n, ...)``."""
    out = np.array(x, dtype=np.float64)
    size = out.shape[1]
    n = size.bit_length() - 1
    head, trail = out.shape[:1], out.shape[2:]
    into, src = (1, 0) if op[:3] == "sub" else (0, 1)
    fn = np.add if op[3] == "+" else np.subtract
    for i in range(n):
        v = out.reshape(head + (size >> (i + 1), 2, 1 << i) + trail)
        dst = v[:, :, into]
        fn(dst, v[:, :, src], out=dst)
    return out


def _factor1(beta: np.ndarray) -> np.ndarray:
    """:func:`_singleton_factor` along axis 1: ``(L, n, ...) -> (L, 2**n, ...)``."""
    f = np.ones(beta.shape[:1] + (1,) + beta.shape[2:])
    for k in range(beta.shape[1]):
        f = np.concatenate([f * beta[:, k:k + 1], f], axis=1)
    return f


class _Classical:
    """One reliability per source: ``q'(A) = 1 - β (1 - q(A))`` (any n)."""

    per_class = False

    def __init__(self, n: int) -> None:
        self.n = n

    def prepare(self, v: np.ndarray) -> np.ndarray:
        return _to_layout(1.0 - _fmt.zeta_sup(v)[..., 1:])

    def q(self, d: np.ndarray, beta: np.ndarray) -> np.ndarray:
        return 1.0 - beta * d                           # beta (L, 1, S, N|1)

    def vjp(self, d: np.ndarray, beta: np.ndarray, g: np.ndarray) -> np.ndarray:
        return -(g * d).sum(axis=1, keepdims=True)


class _BinaryContextual:
    """Binary frame, one reliability per class, written out.

    Data: ``u0 = m(∅) + m({θ1}) = 1 - pl({θ0})``, ``u1 = m(∅) + m({θ0})``,
    ``e = m(∅)``. Discounted commonalities: ``q'({θ0}) = 1 - β0 u0``,
    ``q'({θ1}) = 1 - β1 u1``, ``q'(Ω) = m'(Ω) = 1 - β0 u0 - β1 u1 + e β0 β1``.
    """

    per_class = True
    n = 2

    def prepare(self, v: np.ndarray) -> np.ndarray:
        e = v[..., 0]
        return _to_layout(np.stack([e + v[..., 2], e + v[..., 1], e], axis=-1))

    def q(self, d: np.ndarray, beta: np.ndarray) -> np.ndarray:
        b0, b1 = beta[:, 0], beta[:, 1]
        x0, x1 = b0 * d[:, 0], b1 * d[:, 1]
        out = np.empty(d.shape[:1] + (3,) + np.broadcast_shapes(d.shape[2:], beta.shape[2:]))
        np.subtract(1.0, x0, out=out[:, 0])
        np.subtract(1.0, x1, out=out[:, 1])
        np.subtract(out[:, 0], x1, out=out[:, 2])
        out[:, 2] += d[:, 2] * (b0 * b1)
        return out

    def vjp(self, d: np.ndarray, beta: np.ndarray, g: np.ndarray) -> np.ndarray:
        go = g[:, 2]
        ge = go * d[:, 2]
        out = np.empty(g.shape[:1] + (2,) + g.shape[2:])
        out[:, 0] = ge * beta[:, 1] - (g[:, 0] + go) * d[:, 0]
        out[:, 1] = ge * beta[:, 0] - (g[:, 1] + go) * d[:, 1]
        return out


class _DenseContextual:
    """Any n, one reliability per class, through the transforms.

    Data: the implicability ``b``. ``b' = b ⊙ f(β)`` with
    ``f(A) = Π_{θ_k ∉ A} β_k``, and ``q'(A) = Σ_{B ⊆ A} (-1)^{|B|} b'(Ω∖B)``,
    i.e. ``q' = sign ⊙ mobius_sub(b' reversed)`` with ``sign(A) = (-1)^{|A|}``
    (reversing the subset axis maps B to its complement; the identity needs
    ``b'(Ω) = 1``, true of every mass). The adjoint of that map is
    ``g ↦ mobius_sup(sign ⊙ g) reversed``.
    """

    per_class = True

    def __init__(self, n: int) -> None:
        self.n = n
        self.sign = np.where(_fmt.popcount(n) % 2 == 0, 1.0, -1.0)[:, None, None]

    def prepare(self, v: np.ndarray) -> np.ndarray:
        return _to_layout(_fmt.zeta_sub(v))

    def q(self, d: np.ndarray, beta: np.ndarray) -> np.ndarray:
        bp = d * _factor1(beta)
        return (self.sign * _passes1(bp[:, ::-1], "sub-"))[:, 1:]

    def vjp(self, d: np.ndarray, beta: np.ndarray, g: np.ndarray) -> np.ndarray:
        n = self.n
        full = np.zeros(g.shape[:1] + (1 << n,) + g.shape[2:])
        full[:, 1:] = g
        h = _passes1(self.sign * full, "sup-")[:, ::-1] * d      # dL/df
        f = _factor1(beta)
        out = np.empty(g.shape[:1] + (n,) + np.broadcast_shapes(h.shape[2:], f.shape[2:]))
        for k in range(n):                                 # df(A)/dβ_k = f(A ∪ {θ_k}) if θ_k ∉ A
            split = ((1 << n) >> (k + 1), 2, 1 << k)
            hv = h.reshape(h.shape[:1] + split + h.shape[2:])[:, :, 0]
            fv = f.reshape(f.shape[:1] + split + f.shape[2:])[:, :, 1]
            out[:, k] = (hv * fv).sum(axis=(1, 2))
        return out


def _linear_forms(n: int) -> tuple[np.ndarray, np.ndarray]:
    """``U`` (n, 2**n - 1) and ``V`` (2**n - 1,) on the non-empty subsets.

    For an unnormalised mass with commonality q (``q(∅) = 1``):
    ``Σ_{A ≠ ∅} m(A) = V·q`` and ``Σ_{A ∋ θ_k} m(A)/|A| = U_k·q``, so
    ``BetP(θ_k) = U_k·q / V·q`` (both are ``mobius_sub`` of the weights).
    """
    pc = _fmt.popcount(n).astype(np.float64)
    idx = np.arange(1 << n)
    w = np.zeros((n + 1, 1 << n))
    for k in range(n):
        w[k] = np.where((idx >> k) & 1, 1.0 / np.maximum(pc, 1.0), 0.0)
    w[n] = (idx != 0).astype(np.float64)
    forms = _fmt.mobius_sub(w)[:, 1:]
    forms[np.abs(forms) < 1e-12] = 0.0
    return forms[:n].copy(), forms[n].copy()


def _dot1(x: np.ndarray, w: np.ndarray) -> np.ndarray:
    """``Σ_j w[j] x[:, j]`` over axis 1 of ``(L, c, N)`` (or axis 0 of ``(c, N)``), row by row
    in a fixed order, so a batch and one of its rows give the same bits."""
    if x.ndim == 2:
        x = x[None]
        return _dot1(x, w)[0]
    out = x[:, 0] * w[0]
    for j in range(1, x.shape[1]):
        out += x[:, j] * w[j]
    return out


def _prod_except(Q: np.ndarray, g: np.ndarray) -> np.ndarray:
    """``out[:, :, s] = g · Π_{s' ≠ s} Q[:, :, s']`` (axis 2 is the source) without division.

    With ``g`` the gradient on the product ``(L, c, N)``, this is the gradient on each factor.
    """
    S = Q.shape[2]
    out = np.empty(np.broadcast_shapes(Q.shape, g[:, :, None].shape))
    out[:, :, 0] = g
    for s in range(1, S):
        np.multiply(out[:, :, s - 1], Q[:, :, s - 1], out=out[:, :, s])
    suf = Q[:, :, S - 1].copy()
    for s in range(S - 2, -1, -1):
        out[:, :, s] *= suf
        suf *= Q[:, :, s]
    return out


def _product(Q: np.ndarray) -> np.ndarray:
    """``Π_s Q[:, :, s]``, source by source in a fixed order (an extra vacuous
    source, all ones, leaves the product bit for bit unchanged)."""
    P = Q[:, :, 0].copy()
    for s in range(1, Q.shape[2]):
        P *= Q[:, :, s]
    return P


# ---------------------------------------------------------------------------
# input checks
# ---------------------------------------------------------------------------
def _int_array(x: Any, param: str, owner: str, shape_text: str) -> np.ndarray:
    arr = np.asarray(x)
    if arr.dtype == bool or not np.issubdtype(arr.dtype, np.integer):
        raise TypeError(f"The {param!r} parameter of {owner} must be an integer array "
                        f"{shape_text}. Got dtype {arr.dtype}.")
    return arr.astype(np.int64)


class _Problem:
    """The fit's data, frozen, and its objective with an analytic gradient."""

    def __init__(self, cal: FusionCalibrator, clean: np.ndarray, y: np.ndarray,
                 at: np.ndarray) -> None:
        self.cal = cal
        self.kernel = cal._kernel
        N, T, S = clean.shape[:3]
        self.N, self.S = N, S
        self.widths = None
        if cal.recursion:
            # Rows by their last scored frame, latest first: at frame t only the rows
            # scored at t or later matter, a prefix of widths[t] rows (the mean is
            # over positions, so the order of the rows does not change it).
            last = at.max(axis=1)
            order = np.argsort(-last, kind="stable")
            clean, y, at = clean[order], y[order], at[order]
            Tm = int(last.max()) + 1
            self.widths = np.searchsorted(-last[order], -np.arange(Tm), side="right")
        self.atT = np.ascontiguousarray(at.T)                       # (P, N)
        self.rowsT = np.broadcast_to(np.arange(N), self.atT.shape)
        self.Uy = np.ascontiguousarray(cal._U[y].T)                 # (c, N)
        self.count = at.size
        if cal.recursion:
            self.Tm = int(at.max()) + 1
            self.data = self.kernel.prepare(clean[:, :self.Tm])     # (Tm, d, S, N)
            self.phi = cal._phi(np.arange(1, self.Tm + 1))[:, None]  # (Tm, 1)
        else:
            rows = np.arange(N)[:, None]
            self.data = self.kernel.prepare(clean[rows, at])        # (P, d, S, N)
            self.phi = cal._phi(self.atT + 1.0)                     # (P, N)
        self.theta0 = cal._theta_init(S)

    def value_and_grad(self, theta: np.ndarray) -> tuple[float, np.ndarray]:
        cal = self.cal
        w, zr = cal._unpack(theta, self.S)
        z = cal._z(w, self.phi)                               # (L, C, S, N|1)
        s = expit(z)
        scale = 1.0 - RELIABILITY_MARGIN
        beta = scale * s
        if cal.recursion:
            loss, g_beta, g_rho = self._recursive(beta, _reliability(zr))
        else:
            loss, g_beta = self._positions(beta)
            g_rho = 0.0
        gz = g_beta * (beta * (1.0 - s))
        gw = np.empty_like(w)
        gw[..., 0] = gz.sum(axis=(0, 3)).T
        if w.shape[-1] == 2:
            gw[..., 1] = (gz * self.phi[:, None, None, :]).sum(axis=(0, 3)).T
        grad = cal._pack(gw, None if zr is None else g_rho * _dreliability(zr))
        diff = theta - self.theta0
        loss = loss + cal.l2 * float(diff @ diff)
        grad = grad + 2.0 * cal.l2 * diff
        return float(loss), grad

    def _score(self, q: np.ndarray, Z: np.ndarray, ok: np.ndarray) -> tuple[float, np.ndarray]:
        """Mean floored NLL at q ``(P, c, N)`` and its gradient on q."""
        V = self.cal._V
        Zs = np.where(ok, Z, 1.0)
        num = (q * self.Uy).sum(axis=1)
        p = np.where(ok, num / Zs, 1.0 / self.cal.n)
        eps = PROBABILITY_FLOOR
        pf = eps + (1.0 - eps) * p
        loss = float(-np.log(pf).sum() / self.count)
        gp = np.where(ok, -(1.0 - eps) / (pf * self.count), 0.0)
        gq = (gp / Zs)[:, None, :] * (self.Uy - p[:, None, :] * V[:, None])
        return loss, gq

    def _positions(self, beta: np.ndarray) -> tuple[float, np.ndarray]:
        Q = self.kernel.q(self.data, beta)
        P = _product(Q)
        Z = _dot1(P, self.cal._V)
        loss, gP = self._score(P, Z, Z > _TINY)
        return loss, self.kernel.vjp(self.data, beta, _prod_except(Q, gP))

    def _recursive(self, beta: np.ndarray, rho: float) -> tuple[float, np.ndarray, float]:
        cal, kernel, data = self.cal, self.kernel, self.data
        V = cal._V
        Vc = V[:, None]
        wid = self.widths
        blocks = cal._blocks(data.shape, self.Tm, _FRAMES_PER_BLOCK)
        P = np.zeros((self.Tm, V.size, self.N))
        kept = []
        for blk in blocks:
            r = wid[blk.start]
            Q = kernel.q(data[blk, :, :, :r], beta[blk])
            P[blk, :, :r] = _product(Q)
            kept.append(Q if data.size <= _BLOCK else None)     # reused by the backward pass
        q, Z, ok, qn, carry = cal._recurse(P, rho, wid)
        idx = (self.atT, slice(None), self.rowsT)                    # -> (P, N, c)
        loss, gq_pos = self._score(q[idx].transpose(0, 2, 1), Z[self.atT, self.rowsT],
                                   ok[self.atT, self.rowsT])
        G = np.zeros_like(q)
        np.add.at(G, idx, gq_pos.transpose(0, 2, 1))
        gP = np.zeros_like(P)
        g_rho = 0.0
        for t in range(self.Tm - 1, -1, -1):
            r = wid[t]
            Gt = G[t, :, :r]
            np.multiply(Gt, carry[t, :, :r], out=gP[t, :, :r])
            if t == 0:
                break
            h = Gt * P[t, :, :r]               # dL/d carry_t, carry_t = ρ q̃_{t-1} + 1 - ρ
            qp = qn[t - 1, :, :r]
            g_rho += float((h * qp).sum() - h.sum())
            h *= rho                           # dL/d q̃_{t-1}
            proj = (h * qp).sum(axis=0)
            Zp = np.where(ok[t - 1, :r], Z[t - 1, :r], np.inf)   # no gradient through the vacuous stand-in
            G[t - 1, :, :r] += (h - proj * Vc) / Zp
        g_beta = np.empty(beta.shape)
        for blk, Q in zip(blocks, kept):
            r = wid[blk.start]
            d = data[blk, :, :, :r]
            if Q is None:
                Q = kernel.q(d, beta[blk])
            gQ = _prod_except(Q, gP[blk, :, :r])
            g_beta[blk] = kernel.vjp(d, beta[blk], gQ).sum(axis=-1, keepdims=True)
        return loss, g_beta, g_rho


def _reliability(z: float) -> float:
    return float((1.0 - RELIABILITY_MARGIN) * expit(z))


def _dreliability(z: float) -> float:
    s = float(expit(z))
    return (1.0 - RELIABILITY_MARGIN) * s * (1.0 - s)


def _logit_reliability(r: float) -> float:
    return float(logit(r / (1.0 - RELIABILITY_MARGIN)))


# ---------------------------------------------------------------------------
# the calibrator
# ---------------------------------------------------------------------------
class FusionCalibrator:
    r"""Learned discounting of S evidence sources, fitted on their fused output.

    Every source ``s`` is discounted, at every frame, by reliabilities that
    depend on the class and on how many frames ``t = i + 1`` of the segment
    or stream have been seen (never on its true length)::

        β_{s,k}(t) = (1 - 1e-6) · sigmoid(w_{s,k,0} + w_{s,k,1} · log(t / t_ref))

    — per-class contextual discounting (:func:`contextual_discount`) with
    ``per_class=True``, classical discounting (one ``β_s(t)``) with
    ``per_class=False``; without ``time_dependent`` the slope ``w_{s,k,1}`` is
    left out. The discounted sources are combined frame by frame by
    Dempster's rule. With ``recursion=True`` the fused mass of frame ``t-1``
    (vacuous at a row's first frame), classically discounted by a fitted
    ``ρ = (1 - 1e-6)·sigmoid(w_ρ)``, is one more source at frame ``t``: a
    forgetting with half-life ``ln 0.5 / ln ρ`` frames.

    The weights minimise the mean negative log-likelihood of the true class
    under the pignistic probability of the fused mass at the scored frames
    ``at``, probabilities floored at ``PROBABILITY_FLOOR`` (``p ↦ 1e-6 +
    (1 - 1e-6) p``), plus ``l2 · ||w - w_0||²`` over every weight: a
    Gaussian prior centred at the starting point ``w_0`` (every source at
    ``init_reliability`` at every t, the recursion at ``init_recursion``).
    L-BFGS-B with the analytic gradient; deterministic (no random start).

    Shapes
    ------
    ``values``: ``(N, T, S, 2**n)`` — the per-frame masses of the S sources
    (``N`` rows: segments or recordings; a dropped source frame is the vacuous
    mass); frames at and after ``lengths[j]`` are ignored (they may hold NaN
    padding). ``y``: ``(N,)`` class labels, label k <-> ``frame[k]``.
    ``at``: ``(N, P)`` frame indices scored in the objective (e.g. the τ
    prefixes of ``predictors.evaluation.prefix_index``), each
    ``< lengths[j]``. Fused output: ``(N, T, 2**n)`` and the conflict
    ``(N, T)``.

    Parameters
    ----------
    frame : Frame or sequence of str
        The common frame of the sources (n hypotheses).
    sources : sequence of str, optional
        Names of the S sources, for messages and :meth:`to_dict`
        (default ``"source 0"``, …).
    per_class : bool, optional
        One reliability per class (contextual discounting) or one per source
        (classical discounting). Default: per class when
        ``n <= PER_CLASS_LIMIT`` (8); beyond that it is refused (dense
        ``2**n`` focal sets per discounted mass, see :data:`PER_CLASS_LIMIT`).
    time_dependent : bool, default True
        Let the reliabilities change with ``log(t / t_ref)``.
    recursion : bool, default False
        Fuse the discounted previous fused mass as one more source.
    t_ref : float > 0, optional
        The frame count at which ``w_{s,k,0}`` alone sets the reliability,
        e.g. the median training length. Default: the median of the
        ``lengths`` given to :meth:`fit` (a constant of the model, stored as
        ``t_ref_``; it never varies with the row).
    l2 : float >= 0, default 1e-4
        Weight of the penalty ``||w - w_0||²`` (added to a *mean* NLL, so it
        weighs more, relative to the data, the fewer rows there are). It keeps
        the weights finite for a source that is always right (whose
        reliability would otherwise run to 1) and leaves unused parameters (a
        vacuous source) where they start. ``1e-3`` is too strong for ~10,000
        scored positions: it held pure-noise sources at reliability ≈ 0.4
        late in the segments (``1e-4``: ≈ 0.17, ``0``: ≈ 0) in a synthetic
        check with six sources.
    init_reliability : float in (0, 1), default 0.9
        Starting reliability of every source: mostly trusted, not dogmatic,
        near the paper's undiscounted fusion, and where the sigmoid still has
        slope (0.09) to move either way.
    init_recursion : float in (0, 1), default 0.5
        Starting ``ρ`` (half-life 1 frame), where the sigmoid is steepest.
    max_iter : int, default 1000
        L-BFGS-B iterations.
    tol : float, default 1e-9
        L-BFGS-B ``ftol`` (relative decrease); ``gtol`` is ``tol * 1e4``.

    Attributes (after :meth:`fit` or :meth:`from_dict`)
    ----------------------------------------------------
    weights_ : ndarray ``(S, C, D)``
        ``C = n`` (per class) or 1, ``D = 2`` (intercept, slope) or 1.
    recursion_weight_ : float or None
    recursion_reliability_ : float or None
        ``ρ``.
    half_life_ : float or None
        ``ln 0.5 / ln ρ`` frames (None without recursion).
    params_ : dict
        ``{"weights": weights_, "recursion_weight": recursion_weight_}``.
    t_ref_ : float
    nll_ : float
        The fitted objective (mean floored NLL + penalty); ``data_nll_`` is
        the mean NLL alone.
    n_iter_, converged_, message_ :
        What L-BFGS-B reported.

    Notes
    -----
    Total conflict. Every fitted reliability is below 1, so every discounted
    source keeps mass on Ω and Dempster's rule is defined (``K < 1``) in exact
    arithmetic. Only a floating-point underflow of the fused non-empty mass
    (≤ 1e-300, e.g. many dogmatic, contradicting sources at reliabilities
    within 1e-6 of 1) can still reach ``K = 1``: there the fused mass is the
    vacuous one and ``K`` is reported as 1, the objective uses ``BetP = 1/n``
    without gradient, and the recursion carries the vacuous mass on.

    Examples
    --------
    >>> import numpy as np
    >>> from evidence import Frame
    >>> rng = np.random.default_rng(0)
    >>> N, T = 200, 20
    >>> y = rng.integers(0, 2, N)
    >>> good = np.zeros((N, T, 4)); good[np.arange(N), :, 1 + y] = 0.7; good[..., 3] = 0.3
    >>> p = rng.uniform(size=(N, T)); noise = np.stack([0 * p, p, 1 - p, 0 * p], -1)
    >>> values = np.stack([good, noise], axis=2)              # (N, T, S=2, 4)
    >>> lengths = np.full(N, T); at = np.tile([4, 9, 19], (N, 1))
    >>> cal = FusionCalibrator(Frame(["operating", "requesting"]), sources=["good", "noise"],
    ...                        time_dependent=False).fit(values, y, lengths, at)
    >>> beta = cal.reliabilities(10)           # (S, n): source by class, after 10 frames
    >>> bool(beta[0].min() > 0.99), bool(beta[1].max() < 0.1)
    (True, True)
    >>> fused, K = cal.transform(values, lengths)
    >>> fused.shape, K.shape
    ((200, 20, 4), (200, 20))
    """

    def __init__(self, frame: Frame | Sequence[str], *, sources: Sequence[str] | None = None,
                 per_class: bool | None = None, time_dependent: bool = True,
                 recursion: bool = False, t_ref: float | None = None, l2: float = 1e-4,
                 init_reliability: float = 0.9, init_recursion: float = 0.5,
                 max_iter: int = 1000, tol: float = 1e-9) -> None:
        owner = "FusionCalibrator"
        if not isinstance(frame, Frame):
            try:
                frame = Frame(frame)
            except Exception as exc:
                raise TypeError(f"The 'frame' parameter of {owner} must be an evidence.Frame or "
                                f"a sequence of hypothesis names. Got {frame!r} ({exc}).") from None
        self.frame = frame
        self.n = n = len(frame)
        self.sources = None if sources is None else self._names(sources, owner)
        for name, val in (("time_dependent", time_dependent), ("recursion", recursion)):
            if not isinstance(val, (bool, np.bool_)):
                raise TypeError(f"The {name!r} parameter of {owner} must be a bool. Got {val!r}.")
        if per_class is None:
            per_class = n <= PER_CLASS_LIMIT
        elif not isinstance(per_class, (bool, np.bool_)):
            raise TypeError(f"The 'per_class' parameter of {owner} must be a bool or None. "
                            f"Got {per_class!r}.")
        if per_class and n > PER_CLASS_LIMIT:
            raise ValueError(
                f"The 'per_class' parameter of {owner} must be False on a frame of more than "
                f"{PER_CLASS_LIMIT} hypotheses (PER_CLASS_LIMIT). Got per_class=True on {n} "
                f"hypotheses: per-class discounting makes every discounted mass dense (2**{n} = "
                f"{1 << n} focal sets, a Möbius transform per source and frame at every step of "
                "the fit). Use per_class=False (one reliability per source, classical discounting).")
        self.per_class = bool(per_class)
        self.time_dependent = bool(time_dependent)
        self.recursion = bool(recursion)
        if t_ref is not None:
            t_ref = self._positive(t_ref, "t_ref", owner)
        self.t_ref = t_ref
        self.l2 = self._nonnegative(l2, "l2", owner)
        self.init_reliability = self._open_unit(init_reliability, "init_reliability", owner)
        self.init_recursion = self._open_unit(init_recursion, "init_recursion", owner)
        if isinstance(max_iter, bool) or not isinstance(max_iter, numbers.Integral) or max_iter < 1:
            raise ValueError(f"The 'max_iter' parameter of {owner} must be a positive int. "
                             f"Got {max_iter!r}.")
        self.max_iter = int(max_iter)
        self.tol = self._positive(tol, "tol", owner)
        if n == 2 and self.per_class:
            self._kernel: Any = _BinaryContextual()
        elif self.per_class:
            self._kernel = _DenseContextual(n)
        else:
            self._kernel = _Classical(n)
        self._U, self._V = _linear_forms(n)
        self._C = n if self.per_class else 1
        self._D = 2 if self.time_dependent else 1
        self._carry: np.ndarray | None = None
        self._next_t = 0

    # -- small checks ----------------------------------------------------------------
    @staticmethod
    def _names(sources: Any, owner: str) -> list[str]:
        if isinstance(sources, str):
            raise TypeError(f"The 'sources' parameter of {owner} must be a sequence of names. "
                            f"Got the single string {sources!r}.")
        names = [str(s) for s in sources]
        if len(set(names)) != len(names):
            raise ValueError(f"The 'sources' parameter of {owner} must hold distinct names. "
                             f"Got {names!r}.")
        return names

    @staticmethod
    def _real(x: Any, param: str, owner: str, what: str, ok: Any = None) -> float:
        """``x`` as a float if it is a finite real number (not a bool) and ``ok(x)``; else an error saying ``what``."""
        if isinstance(x, bool) or not isinstance(x, numbers.Real) or not math.isfinite(float(x)) or (
                ok is not None and not ok(float(x))):
            raise ValueError(f"The {param!r} parameter of {owner} must be {what}. Got {x!r}.")
        return float(x)

    @classmethod
    def _positive(cls, x: Any, param: str, owner: str) -> float:
        return cls._real(x, param, owner, "a finite number > 0", lambda v: v > 0)

    @classmethod
    def _nonnegative(cls, x: Any, param: str, owner: str) -> float:
        return cls._real(x, param, owner, "a finite number >= 0", lambda v: v >= 0)

    @classmethod
    def _open_unit(cls, x: Any, param: str, owner: str) -> float:
        return cls._real(x, param, owner, "a number in (0, 1)", lambda v: 0 < v < 1 - RELIABILITY_MARGIN)

    def _check_fitted(self, owner: str) -> None:
        if not hasattr(self, "weights_"):
            raise NotFittedError(
                f"{owner}: this FusionCalibrator is not fitted yet; call fit(values, y, lengths, "
                "at) first, or load a fitted one with FusionCalibrator.from_dict().")

    def _source_name(self, s: int) -> str:
        names = self.sources or getattr(self, "source_names_", None)
        return f"source {names[s]!r}" if names and s < len(names) else f"source {s}"

    def _check_values(self, values: Any, owner: str, valid: np.ndarray | None,
                      param: str = "values", stream: bool = False,
                      fitted: bool = True) -> np.ndarray:
        """A float64 copy with invalid frames made vacuous; checks the valid ones."""
        size = self.frame.size
        expect = "(M, S, 2**n)" if stream else "(N, T, S, 2**n)"
        try:
            arr = np.array(values, dtype=np.float64, copy=True)
        except (TypeError, ValueError) as exc:
            raise InvalidMassError(f"The {param!r} parameter of {owner} must be a numeric array "
                                   f"{expect}. Got {type(values).__name__}: {exc}") from None
        ndim = 3 if stream else 4
        if arr.ndim != ndim or arr.shape[-1] != size or arr.shape[-2] < 1 or 0 in arr.shape[:-2]:
            raise InvalidMassError(
                f"The {param!r} parameter of {owner} must have shape {expect} = "
                f"({'M' if stream else 'N, T'}, S, {size}) for {self.frame!r} (per-frame masses "
                f"of S >= 1 sources, subset bitmask on the last axis). Got shape {arr.shape}.")
        S = arr.shape[-2]
        if fitted and hasattr(self, "weights_") and S != self.weights_.shape[0]:
            raise ValueError(
                f"The {param!r} parameter of {owner} must hold the {self.weights_.shape[0]} "
                f"sources the calibrator was fitted on (axis -2). Got {S}.")
        if valid is not None:
            arr[~valid] = 0.0
            arr[~valid, :, -1] = 1.0                   # ignored frames: vacuous
        where = "" if stream else " in the valid frames (index < lengths)"
        finite = np.isfinite(arr)
        if not finite.all():
            pos = tuple(int(i) for i in np.argwhere(~finite)[0])
            raise InvalidMassError(
                f"The {param!r} parameter of {owner} must be finite{where}. Got "
                f"{float(arr[pos])!r} {self._at(pos, stream)}.")
        worst = arr.min()
        if worst < 0:
            if worst < -NEG_TOL:
                pos = tuple(int(i) for i in np.argwhere(arr == worst)[0])
                raise InvalidMassError(
                    f"The {param!r} parameter of {owner} must be non-negative{where}. Got "
                    f"{float(worst)!r} {self._at(pos, stream)}.")
            arr[arr < 0] = 0.0
        sums = arr.sum(axis=-1)
        bad = np.abs(sums - 1.0) > SUM_TOL
        if bad.any():
            pos = tuple(int(i) for i in np.argwhere(bad)[0])
            raise InvalidMassError(
                f"The {param!r} parameter of {owner} must sum to 1 over the last axis (tolerance "
                f"{SUM_TOL:g}){where}. Got a sum of {float(sums[pos])!r} {self._at(pos, stream)}.")
        return arr

    def _at(self, pos: tuple[int, ...], stream: bool) -> str:
        lead = f"row {pos[0]}" if stream else f"row {pos[0]}, frame {pos[1]}"
        s = pos[-2] if len(pos) == (3 if stream else 4) else pos[-1]
        text = f"at {lead}, {self._source_name(s)}"
        if len(pos) == (3 if stream else 4):
            text += f", subset {self.frame.format(pos[-1])}"
        return text

    def _check_lengths(self, lengths: Any, N: int, T: int, owner: str) -> np.ndarray:
        L = _int_array(lengths, "lengths", owner, f"of shape (N,) = ({N},)")
        if L.shape != (N,):
            raise ValueError(f"The 'lengths' parameter of {owner} must have shape (N,) = ({N},), "
                             f"one length per row of 'values'. Got shape {L.shape}.")
        bad = (L < 1) | (L > T)
        if bad.any():
            j = int(np.flatnonzero(bad)[0])
            raise ValueError(f"The 'lengths' parameter of {owner} must lie in [1, T] = [1, {T}] "
                             f"(frames of 'values'). Got {int(L[j])} at row {j}.")
        return L

    # -- model pieces ------------------------------------------------------------------
    def _phi(self, t: np.ndarray) -> np.ndarray:
        return np.log(np.asarray(t, dtype=np.float64) / self.t_ref_)

    def _theta_init(self, S: int) -> np.ndarray:
        w = np.zeros((S, self._C, self._D))
        w[..., 0] = _logit_reliability(self.init_reliability)
        zr = _logit_reliability(self.init_recursion) if self.recursion else None
        return self._pack(w, zr)

    def _pack(self, w: np.ndarray, zr: float | None) -> np.ndarray:
        flat = w.ravel()
        return flat.copy() if zr is None else np.append(flat, zr)

    def _unpack(self, theta: np.ndarray, S: int) -> tuple[np.ndarray, float | None]:
        k = S * self._C * self._D
        w = theta[:k].reshape(S, self._C, self._D)
        return w, (float(theta[k]) if self.recursion else None)

    def _z(self, w: np.ndarray, phi: np.ndarray) -> np.ndarray:
        """Sigmoid arguments ``(L, C, S, N|1)`` for weights ``(S, C, D)`` and ``φ`` ``(L, N|1)``."""
        z0 = w[..., 0].T[None, :, :, None]
        if w.shape[-1] == 2:
            return z0 + w[..., 1].T[None, :, :, None] * phi[:, None, None, :]
        return np.broadcast_to(z0, (phi.shape[0],) + z0.shape[1:3] + (1,))

    def _beta_layout(self, t: np.ndarray) -> np.ndarray:
        """Reliabilities after ``t`` frames seen, ``(len(t), C, S, 1)``, as the fusion uses them."""
        phi = self._phi(np.asarray(t, dtype=np.float64))[:, None]
        return (1.0 - RELIABILITY_MARGIN) * expit(self._z(self.weights_, phi))

    def _blocks(self, shape: tuple[int, ...], T: int, most: int | None = None) -> list[slice]:
        per_t = max(1, shape[2] * shape[3] * (1 << self.n))      # data (T, d, S, N)
        step = max(1, _BLOCK // per_t)
        if most is not None:
            step = min(step, most)
        return [slice(a, min(a + step, T)) for a in range(0, T, step)]

    def _recurse(self, P: np.ndarray, rho: float | None,
                 widths: np.ndarray | None = None) -> tuple[Any, ...]:
        """Forward pass over the frames of ``P`` ``(T, c, N)``: ``q_t = P_t ⊙ (ρ q̃_{t-1} + 1 - ρ)``.

        Returns the fused q, Z (non-empty mass), ok (Z above underflow), the
        normalised q̃ and the carry used at each frame (None, None without
        recursion). With ``widths`` (non-increasing), frame t is computed for
        the first ``widths[t]`` rows only (the rest stay 0).
        """
        V = self._V
        if rho is None:
            Z = _dot1(P, V)
            return P, Z, Z > _TINY, None, None
        T, c, N = P.shape
        q = np.zeros_like(P)
        qn = np.zeros_like(P)
        carry = np.zeros_like(P)
        Z = np.zeros((T, N))
        ok = np.zeros((T, N), dtype=bool)
        cur = np.ones((c, N))
        for t in range(T):
            r = N if widths is None else widths[t]
            cur = cur[:, :r]
            q[t, :, :r], carry[t, :, :r], cur, Z[t, :r], ok[t, :r], qn[t, :, :r] = \
                self._advance(P[t, :, :r], cur, rho)
        return q, Z, ok, qn, carry

    def _advance(self, Pt: np.ndarray, carry: np.ndarray, rho: float) -> tuple[np.ndarray, ...]:
        """One frame of the recursion on ``(c, M)``: fused q, the carry used, the next carry,
        Z, ok, q̃ (the vacuous q̃ = 1 where the fused mass underflowed)."""
        qt = Pt * carry
        Zt = _dot1(qt, self._V)
        okt = Zt > _TINY
        qnt = qt / np.where(okt, Zt, 1.0)
        if not okt.all():
            qnt[:, ~okt] = 1.0
        nxt = rho * qnt
        nxt += 1.0 - rho
        return qt, carry, nxt, Zt, okt, qnt

    def _masses(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Normalised fused masses and K from the fused commonalities (non-empty sets)."""
        n = self.n
        full = np.empty(q.shape[:-1] + (1 << n,))
        full[..., 0] = 1.0
        full[..., 1:] = q
        if n == 2:
            m = np.empty_like(full)
            m[..., 0] = 0.0
            m[..., 1] = q[..., 0] - q[..., 2]
            m[..., 2] = q[..., 1] - q[..., 2]
            m[..., 3] = q[..., 2]
        else:
            m = _fmt.mobius_sup(full)
            m[..., 0] = 0.0
        _snap(m, full, n, clip=True)
        s = m[..., 1:].sum(axis=-1)
        ok = s > _TINY
        m /= np.where(ok, s, 1.0)[..., None]
        if not ok.all():
            m[~ok] = 0.0
            m[~ok, -1] = 1.0
        K = np.where(ok, np.clip(1.0 - s, 0.0, 1.0), 1.0)
        return m, K

    def _fused_P(self, data: np.ndarray, T: int) -> np.ndarray:
        """Product over the sources of the discounted commonalities, ``(T, c, N)``."""
        beta = self._beta_layout(np.arange(1, T + 1))
        P = np.empty((T, self._V.size, data.shape[-1]))
        for blk in self._blocks(data.shape, T):
            P[blk] = _product(self._kernel.q(data[blk], beta[blk]))
        return P

    # -- public API --------------------------------------------------------------------
    def fit(self, values: Any, y: Any, lengths: Any, at: Any) -> FusionCalibrator:
        """Fit the weights on ``values`` ``(N, T, S, 2**n)``, labels ``y`` ``(N,)``.

        ``lengths`` ``(N,)``: valid frames per row; ``at`` ``(N, P)``: the
        frame indices scored (``0 <= at < lengths``). Refitting starts again
        from the initial weights: the result depends only on the arguments.
        """
        owner = "FusionCalibrator.fit"
        arr = np.asarray(values) if not isinstance(values, np.ndarray) else values
        if arr.ndim != 4:
            raise InvalidMassError(
                f"The 'values' parameter of {owner} must have shape (N, T, S, 2**n) = "
                f"(N, T, S, {self.frame.size}) for {self.frame!r}. Got shape {arr.shape}.")
        N, T, S = arr.shape[:3]
        if self.sources is not None and len(self.sources) != S:
            raise ValueError(f"The 'values' parameter of {owner} must hold one source per name in "
                             f"'sources' ({len(self.sources)}: {self.sources!r}) on axis 2. "
                             f"Got {S}.")
        L = self._check_lengths(lengths, N, T, owner)
        labels = _int_array(y, "y", owner, f"of shape (N,) = ({N},)")
        if labels.shape != (N,):
            raise ValueError(f"The 'y' parameter of {owner} must have shape (N,) = ({N},), one "
                             f"label per row. Got shape {labels.shape}.")
        bad = (labels < 0) | (labels >= self.n)
        if bad.any():
            j = int(np.flatnonzero(bad)[0])
            raise ValueError(f"The 'y' parameter of {owner} must hold labels in 0..{self.n - 1} "
                             f"(label k <-> frame[k] of {self.frame!r}). Got {int(labels[j])} at "
                             f"row {j}.")
        pos = _int_array(at, "at", owner, f"of shape (N, P) = ({N}, P)")
        if pos.ndim != 2 or pos.shape[0] != N or pos.shape[1] < 1:
            raise ValueError(f"The 'at' parameter of {owner} must have shape (N, P) = ({N}, P) "
                             f"with P >= 1 (frame indices scored per row). Got shape {pos.shape}.")
        bad = (pos < 0) | (pos >= L[:, None])
        if bad.any():
            j, p = (int(i) for i in np.argwhere(bad)[0])
            raise ValueError(f"The 'at' parameter of {owner} must hold frame indices in "
                             f"[0, lengths[j]) of each row. Got {int(pos[j, p])} at row {j}, "
                             f"position {p}, where lengths[{j}] = {int(L[j])}.")
        valid = np.arange(T)[None, :] < L[:, None]
        clean = self._check_values(arr, owner, valid, fitted=False)
        self.t_ref_ = float(self.t_ref) if self.t_ref is not None else float(np.median(L))
        self.source_names_ = list(self.sources) if self.sources is not None \
            else [f"source {s}" for s in range(S)]
        problem = _Problem(self, clean, labels, pos)
        res = minimize(problem.value_and_grad, problem.theta0, jac=True, method="L-BFGS-B",
                       options={"maxiter": self.max_iter, "ftol": self.tol,
                                "gtol": self.tol * 1e4})
        w, zr = self._unpack(np.asarray(res.x, dtype=np.float64), S)
        self.weights_ = w.copy()
        self.recursion_weight_ = zr
        value = float(res.fun)
        diff = res.x - problem.theta0
        self.nll_ = value
        self.data_nll_ = value - self.l2 * float(diff @ diff)
        self.n_iter_ = int(res.nit)
        self.converged_ = bool(res.success)
        self.message_ = str(res.message)
        self.reset()
        return self

    def _problem(self, values: Any, y: Any, lengths: Any, at: Any) -> _Problem:
        """The objective of :meth:`fit` on these data (for tests and diagnostics)."""
        arr = np.asarray(values, dtype=np.float64)
        N, T, S = arr.shape[:3]
        L = np.asarray(lengths, dtype=np.int64)
        valid = np.arange(T)[None, :] < L[:, None]
        if self.t_ref is None and not hasattr(self, "t_ref_"):
            self.t_ref_ = float(np.median(L))
        elif self.t_ref is not None:
            self.t_ref_ = float(self.t_ref)
        clean = self._check_values(arr, "FusionCalibrator._problem", valid, fitted=False)
        return _Problem(self, clean, np.asarray(y, dtype=np.int64), np.asarray(at, dtype=np.int64))

    def transform(self, values: Any, lengths: Any = None) -> tuple[np.ndarray, np.ndarray]:
        """Fused masses ``(N, T, 2**n)`` and conflict K ``(N, T)``, frame by frame.

        Causal: the output at frame i depends on frames ``0..i`` only. Frames
        at and after ``lengths[j]`` (default: all T frames valid) are the
        vacuous mass with ``K = 0``. K is the conflict between all the inputs
        of the frame (the discounted sources, and the discounted previous
        fused mass with ``recursion``).
        """
        owner = "FusionCalibrator.transform"
        self._check_fitted(owner)
        arr = np.asarray(values) if not isinstance(values, np.ndarray) else values
        if arr.ndim != 4:
            raise InvalidMassError(
                f"The 'values' parameter of {owner} must have shape (N, T, S, 2**n) = "
                f"(N, T, S, {self.frame.size}) for {self.frame!r}. Got shape {arr.shape}.")
        N, T = arr.shape[:2]
        if lengths is None:
            L = np.full(N, T, dtype=np.int64)
            valid = None
        else:
            L = self._check_lengths(lengths, N, T, owner)
            valid = np.arange(T)[None, :] < L[:, None]
        clean = self._check_values(arr, owner, valid)
        P = self._fused_P(self._kernel.prepare(clean), T)
        q = self._recurse(P, self.recursion_reliability_)[0]
        m, K = self._masses(q.transpose(2, 0, 1))
        if valid is not None and not valid.all():
            m[~valid] = 0.0
            m[~valid, -1] = 1.0
            K[~valid] = 0.0
        return m, K

    def reset(self) -> None:
        """Forget the streaming state: the next :meth:`step` starts a new stream."""
        self._carry = None
        self._next_t = 0

    def step(self, values_t: Any, t: int | None = None, *,
             return_conflict: bool = False) -> np.ndarray | tuple[np.ndarray, np.ndarray]:
        """One frame of M streams: ``values_t`` ``(M, S, 2**n)`` -> fused ``(M, 2**n)``.

        ``t`` is the frame index of ``values_t`` in its streams (0 at the
        first frame, so ``t + 1`` frames have been seen; the project's
        ``FusionState.t``); by default the frame after the last one stepped
        (0 after :meth:`reset`). ``t = 0`` starts the streams afresh. With
        ``recursion``, a frame ``t > 0`` needs the step of frame ``t - 1``
        before it. Stepping frames ``0, 1, …`` equals :meth:`transform`.
        With ``return_conflict`` also K ``(M,)``.
        """
        owner = "FusionCalibrator.step"
        self._check_fitted(owner)
        if t is None:
            t = self._next_t
        if isinstance(t, bool) or not isinstance(t, numbers.Integral) or t < 0:
            raise ValueError(f"The 't' parameter of {owner} must be a frame index >= 0 (an int). "
                             f"Got {t!r}.")
        t = int(t)
        clean = self._check_values(values_t, owner, None, "values_t", stream=True)
        M = clean.shape[0]
        if t == 0:
            self._carry = None
        if self.recursion:
            if t > 0 and (self._carry is None or self._next_t != t):
                expected = "frame 0 first" if self._carry is None else f"frame {self._next_t}"
                raise ValueError(
                    f"The 't' parameter of {owner} must follow the frames already stepped (the "
                    f"recursion needs the fused mass of frame t - 1). Expected {expected}. Got "
                    f"t = {t}.")
            if self._carry is not None and self._carry.shape[1] != M:
                raise ValueError(
                    f"The 'values_t' parameter of {owner} must hold the {self._carry.shape[1]} "
                    f"streams of the frames before (axis 0). Got {M}; call reset() to start new "
                    "streams.")
        beta = self._beta_layout(np.array([t + 1]))
        Pt = _product(self._kernel.q(self._kernel.prepare(clean[:, None]), beta))[0]   # (c, M)
        if self.recursion:
            carry = np.ones_like(Pt) if self._carry is None else self._carry
            qt, _, nxt, _, _, _ = self._advance(Pt, carry, self.recursion_reliability_)
            self._carry = nxt
        else:
            qt = Pt
        self._next_t = t + 1
        m, K = self._masses(qt.T)
        return (m, K) if return_conflict else m

    def reliabilities(self, t: Any) -> np.ndarray:
        """The reliabilities ``β`` used after ``t`` frames have been seen (``t >= 1``).

        Shape ``(S, n)`` for a scalar ``t`` (``t.shape + (S, n)`` for an
        array). With ``per_class=False`` each row repeats the source's single
        reliability (classical discounting: on three or more hypotheses not
        the same as contextual discounting with equal reliabilities).
        """
        owner = "FusionCalibrator.reliabilities"
        self._check_fitted(owner)
        tt = np.asarray(t, dtype=np.float64)
        if not np.all(np.isfinite(tt)) or np.any(tt < 1):
            raise ValueError(f"The 't' parameter of {owner} must be a number of frames seen, >= 1. "
                             f"Got {t!r}.")
        flat = tt.reshape(-1)
        beta = self._beta_layout(flat)[..., 0].transpose(0, 2, 1)      # (M, S, C)
        beta = np.broadcast_to(beta, beta.shape[:2] + (self.n,)).copy()
        return beta.reshape(tt.shape + beta.shape[1:])

    @property
    def recursion_reliability_(self) -> float | None:
        """``ρ``, the reliability of the previous fused mass (None without recursion)."""
        self._check_fitted("FusionCalibrator.recursion_reliability_")
        zr = self.recursion_weight_
        return None if zr is None else _reliability(zr)

    @property
    def half_life_(self) -> float | None:
        """``ln 0.5 / ln ρ`` frames: evidence that old weighs half (None without recursion)."""
        rho = self.recursion_reliability_
        if rho is None:
            return None
        return 0.0 if rho <= 0 else float(math.log(0.5) / math.log(rho))

    @property
    def params_(self) -> dict[str, Any]:
        """``{"weights": (S, C, D) array, "recursion_weight": float or None}``."""
        self._check_fitted("FusionCalibrator.params_")
        return {"weights": self.weights_.copy(), "recursion_weight": self.recursion_weight_}

    def get_params(self) -> dict[str, Any]:
        """The constructor parameters (plain values)."""
        return {"sources": None if self.sources is None else list(self.sources),
                "per_class": self.per_class, "time_dependent": self.time_dependent,
                "recursion": self.recursion, "t_ref": self.t_ref, "l2": self.l2,
                "init_reliability": self.init_reliability, "init_recursion": self.init_recursion,
                "max_iter": self.max_iter, "tol": self.tol}

    def to_dict(self) -> dict[str, Any]:
        """Plain-JSON state (parameters and everything fitted); :meth:`from_dict` inverts it."""
        self._check_fitted("FusionCalibrator.to_dict")
        return {
            "format": FORMAT,
            "frame": list(self.frame.hypotheses),
            "params": self.get_params(),
            "source_names": list(self.source_names_),
            "t_ref": self.t_ref_,
            "weights": self.weights_.tolist(),
            "recursion_weight": self.recursion_weight_,
            "nll": self.nll_,
            "data_nll": self.data_nll_,
            "n_iter": self.n_iter_,
            "converged": self.converged_,
            "message": self.message_,
        }

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> FusionCalibrator:
        """A fitted calibrator from :meth:`to_dict`'s output (checks format and shapes)."""
        owner = "FusionCalibrator.from_dict"
        if not isinstance(d, dict) or d.get("format") != FORMAT:
            got = d.get("format") if isinstance(d, dict) else type(d).__name__
            raise ValueError(f"The 'd' parameter of {owner} must be a dict with format "
                             f"{FORMAT!r} (from FusionCalibrator.to_dict). Got {got!r}.")
        try:
            cal = cls(Frame(d["frame"]), **d["params"])
            w = np.asarray(d["weights"], dtype=np.float64)
            names = [str(s) for s in d["source_names"]]
            zr = d["recursion_weight"]
            cal.t_ref_ = float(d["t_ref"])
            cal.nll_ = float(d["nll"])
            cal.data_nll_ = float(d["data_nll"])
            cal.n_iter_ = int(d["n_iter"])
            cal.converged_ = bool(d["converged"])
            cal.message_ = str(d["message"])
        except (KeyError, TypeError, ValueError) as exc:
            raise ValueError(f"The 'd' parameter of {owner} is a malformed calibrator "
                             f"({exc!r}).") from None
        expect = (len(names), cal._C, cal._D)
        if w.shape != expect or not np.all(np.isfinite(w)) or (zr is None) == cal.recursion:
            raise ValueError(
                f"The 'd' parameter of {owner} is inconsistent: weights of shape {expect} "
                f"(sources, classes, terms) and a recursion weight {'' if cal.recursion else 'not '}"
                f"expected. Got shape {w.shape} and recursion_weight={zr!r}.")
        cal.weights_ = w
        cal.recursion_weight_ = None if zr is None else float(zr)
        cal.source_names_ = names
        return cal

    def __repr__(self) -> str:
        state = "fitted" if hasattr(self, "weights_") else "unfitted"
        return (f"FusionCalibrator({self.frame!r}, per_class={self.per_class}, "
                f"time_dependent={self.time_dependent}, recursion={self.recursion}, {state})")
