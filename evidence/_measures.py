"""Measures on masses: nonspecificity, the Jousselme distance, conjunctive weights.

Each takes :class:`~evidence.Mass` objects and returns plain arrays with the
batch shape (weights: ``batch_shape + (2**n,)``).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from evidence import _fmt
from evidence._frame import Frame
from evidence._mass import Mass, _common_frame, validate_values
from evidence._rules import _check_nondogmatic, from_log_weights, log_weights

__all__ = ["nonspecificity", "jousselme_distance", "conjunctive_weights",
           "from_conjunctive_weights"]

#: Focal sets per block when the Jousselme similarity matrix is built.
_BLOCK = 1024


def nonspecificity(m: Mass) -> np.ndarray:
    """Dubois–Prade nonspecificity ``N(m) = Σ_{A ≠ ∅} m(A) log2 |A|`` (bits), ``batch_shape``.

    The Hartley measure generalised to belief functions: 0 for a Bayesian
    mass, ``log2 n`` for the vacuous mass. ``m(∅)`` contributes nothing.

    References
    ----------
    .. [1] D. Dubois, H. Prade, "A note on measures of specificity for fuzzy
       sets", Int. J. General Systems 10, 1985.
    .. [2] G. J. Klir, *Uncertainty and Information*, Wiley, 2006, §5.2.

    Examples
    --------
    >>> import evidence as ev
    >>> f = ev.Frame(["a", "b", "c", "d"])
    >>> float(ev.nonspecificity(ev.Mass.vacuous(f)))
    2.0
    >>> float(ev.nonspecificity(ev.Mass.from_dict(f, {"a": 0.5, ("a", "b"): 0.5})))
    0.5
    """
    if not isinstance(m, Mass):
        raise TypeError(f"nonspecificity takes an evidence.Mass. Got {type(m).__name__}.")
    pc = _fmt.popcount(len(m.frame)).astype(np.float64)
    pc[0] = 1.0
    return m.values @ np.log2(pc)


def jousselme_distance(m1: Mass, m2: Mass) -> np.ndarray:
    """Jousselme's distance ``d = sqrt(½ (m1 - m2)ᵀ D (m1 - m2))``, ``batch_shape`` (broadcast).

    ``D(A, B) = |A ∩ B| / |A ∪ B|`` (Jaccard), with ``D(∅, ∅) = 1``. In
    [0, 1]; 0 iff the masses are equal. Only the focal sets of either mass
    enter, so the cost is ``O(F²)`` per batch position, not ``O(4^n)``.

    References
    ----------
    .. [1] A.-L. Jousselme, D. Grenier, É. Bossé, "A new distance between two
       bodies of evidence", Information Fusion 2, 2001, pp. 91–101.

    Examples
    --------
    >>> import evidence as ev
    >>> f = ev.Frame(["a", "b"])
    >>> float(ev.jousselme_distance(ev.Mass.categorical(f, "a"), ev.Mass.categorical(f, "b")))
    1.0
    >>> round(float(ev.jousselme_distance(ev.Mass.categorical(f, "a"), ev.Mass.vacuous(f))), 6)
    0.707107
    """
    frame = _common_frame([m1, m2], "jousselme_distance")
    try:
        np.broadcast_shapes(m1.batch_shape, m2.batch_shape)
    except ValueError:
        raise ValueError(
            f"jousselme_distance: the batch shapes must broadcast. Got {m1.batch_shape} and "
            f"{m2.batch_shape}.") from None
    diff = m1.values - m2.values
    focal = _fmt.focal_columns(diff)
    d = diff[..., focal]
    pc = _fmt.popcount(len(frame))
    total = np.zeros(d.shape[:-1])
    for start in range(0, focal.size, _BLOCK):
        rows = focal[start:start + _BLOCK]
        inter = pc[rows[:, None] & focal[None, :]]
        union = pc[rows[:, None] | focal[None, :]]
        with np.errstate(invalid="ignore", divide="ignore"):
            sim = np.where(union > 0, inter / np.maximum(union, 1), 1.0)
        total += np.einsum("...i,ij,...j->...", d[..., start:start + _BLOCK], sim, d)
    return np.sqrt(np.clip(total / 2.0, 0.0, None))


def conjunctive_weights(m: Mass) -> np.ndarray:
    """Denœux's conjunctive weights ``w(A)`` of a non-dogmatic mass, ``batch_shape + (2**n,)``.

    ``m`` is the conjunctive combination of the (generalised) simple masses
    ``A^{w(A)}`` (``m(A) = 1 - w(A)``, ``m(Ω) = w(A)``) over ``A ⊊ Ω``, with
    ``ln w(A) = -Σ_{B ⊇ A} (-1)^{|B|-|A|} ln q(B)``. ``w(A) < 1`` is support
    for A, ``w(A) > 1`` is "debt". The entry for Ω is 1 (the vacuous factor).
    Conjunctive combination multiplies weights; the cautious rule takes their
    minimum.

    Raises
    ------
    DogmaticSourceError
        If ``m(Ω) = 0`` at some batch position (the weights are undefined there).

    References
    ----------
    .. [1] T. Denœux, Artificial Intelligence 172, 2008, §2.3.
    .. [2] P. Smets, "The canonical decomposition of a weighted belief", IJCAI 1995.

    Examples
    --------
    >>> import evidence as ev
    >>> f = ev.Frame(["a", "b"])
    >>> ev.conjunctive_weights(ev.Mass.simple(f, "a", 0.3)).round(6)
    array([1. , 0.7, 1. , 1. ])
    """
    if not isinstance(m, Mass):
        raise TypeError(f"conjunctive_weights takes an evidence.Mass. Got {type(m).__name__}.")
    _check_nondogmatic([m.values], "conjunctive_weights", ["the mass"])
    return np.exp(log_weights(m.values))


def from_conjunctive_weights(frame: Frame, weights: Any) -> Mass:
    """The mass with conjunctive weights ``weights`` (``batch_shape + (2**n,)``; entry Ω ignored).

    The inverse of :func:`conjunctive_weights`; raises
    :class:`~evidence.InvalidMassError` if the weights do not give a mass
    (e.g. too much "debt").
    """
    w = np.asarray(weights, dtype=np.float64)
    if w.ndim == 0 or w.shape[-1] != frame.size:
        raise ValueError(
            f"The 'weights' parameter of from_conjunctive_weights must have shape batch_shape + "
            f"({frame.size},) for {frame!r}. Got shape {w.shape}.")
    if np.any(~np.isfinite(w[..., :-1]) | (w[..., :-1] <= 0)):
        raise ValueError("The 'weights' parameter of from_conjunctive_weights must be positive and finite.")
    lw = np.log(np.where(np.arange(frame.size) == frame.full, 1.0, w))
    m = from_log_weights(lw, len(frame))
    return Mass._wrap(frame, validate_values(m, frame, "from_conjunctive_weights", "weights"))
