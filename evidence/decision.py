"""Decisions from a mass: which hypothesis to act on.

:func:`decide` is the one decision function of the project: the fusion's
:attr:`~evidence.Trace.decision` and :attr:`~evidence.fusion.FrameResult.decision`,
the application's replay, live stream and experiments all call it, so the
same masses give the same decisions through every route. Every rule returns,
per batch position (any ``batch_shape``), the index of a hypothesis in frame
order (a ``batch_shape`` int64 array), with two documented rules:

* **No decision, -1,** where the mass says nothing about which hypothesis
  holds: the vacuous mass ``m(Ω) = 1`` (no evidence: every source dropped, or
  padding) and the totally conflicting mass ``m(∅) = 1`` (only unnormalised
  rules produce it: no hypothesis is left). Both are tested exactly
  (``>= 1``), as the fusion writes the vacuous mass of a dropped source
  exactly. On a frame of one hypothesis Ω is that hypothesis, so
  ``m(Ω) = 1`` chooses it (index 0).
* **Ties go to the first hypothesis in frame order,** so results are
  deterministic (a uniform Bayesian mass chooses index 0). On a frame of two
  hypotheses the pignistic, belief and plausibility rules all reduce to
  ``m({ω1}) > m({ω0})``, which is compared exactly rather than through the
  rounded scores, so a tie there is a tie of the two singleton masses.

:func:`interval_dominance` returns the set of non-dominated hypotheses instead
(a ``batch_shape + (n,)`` bool array).

================================ =====================================================
``"pignistic"``                  argmax of Smets's BetP (the TBM's betting frame)
``"belief"``                     argmax of ``bel({ω})`` (pessimistic)
``"plausibility"``               argmax of ``pl({ω})`` (optimistic)
``"interval"``                   the unique hypothesis not interval-dominated, else -1
================================ =====================================================

The method strings ``"bel"`` and ``"pl"`` (and the functions
``singleton_bel``, ``singleton_pl``) are deprecated aliases of ``"belief"``,
``"plausibility"`` (:func:`singleton_belief`, :func:`singleton_plausibility`):
they warn and give the same result (``docs/decisions.md``).

References
----------
.. [1] P. Smets, "Decision making in the TBM: the necessity of the pignistic
   transformation", Int. J. Approx. Reasoning 38, 2005.
.. [2] T. Denœux, "Analysis of evidence-theoretic decision rules for pattern
   classification", Pattern Recognition 30(7), 1997.
.. [3] M. C. M. Troffaes, "Decision making under uncertainty using imprecise
   probabilities", Int. J. Approx. Reasoning 45, 2007 (interval dominance).

Examples
--------
>>> import evidence as ev
>>> f = ev.Frame(["operating", "requesting"])
>>> m = ev.Mass(f, [[0, 0.2, 0.5, 0.3], [0, 0.6, 0.1, 0.3], [0, 0, 0, 1], [0, 0.5, 0.5, 0]])
>>> ev.decide(m)                          # the third is vacuous, the fourth a tie
array([ 1,  0, -1,  0])
>>> ev.decide(m, names=True)
['requesting', 'operating', None, 'operating']
>>> ev.decision.interval_dominance(m[:2])
array([[ True,  True],
       [ True, False]])
"""

from __future__ import annotations

from typing import Any

import numpy as np

from evidence._deprecation import warn_renamed
from evidence._fmt import popcount
from evidence._mass import Mass
from evidence._sparse import SparseMass

__all__ = ["decide", "max_pignistic", "max_belief", "max_plausibility",
           "interval_dominance", "singleton_belief", "singleton_plausibility", "METHODS"]

#: Deprecated method strings and the names that replace them.
_RENAMED = {"bel": "belief", "pl": "plausibility"}


def _check(m: Any, owner: str) -> Mass | SparseMass:
    if not isinstance(m, (Mass, SparseMass)):
        raise TypeError(f"{owner} takes an evidence.Mass or evidence.SparseMass. Got {type(m).__name__}.")
    return m


def singleton_belief(m: Mass | SparseMass) -> np.ndarray:
    """``bel({ω}) = m({ω})`` of every hypothesis, ``batch_shape + (n,)``."""
    _check(m, "singleton_belief")
    if isinstance(m, SparseMass):
        return m.singleton_belief()
    return np.array(m.values[..., 1 << np.arange(len(m.frame))])


def singleton_plausibility(m: Mass | SparseMass) -> np.ndarray:
    """``pl({ω}) = Σ_{A ∋ ω} m(A)`` of every hypothesis, ``batch_shape + (n,)``."""
    _check(m, "singleton_plausibility")
    if isinstance(m, SparseMass):
        return m.singleton_plausibility()
    return m._singleton_sums(m.values)


def singleton_bel(m: Mass) -> np.ndarray:
    """Deprecated alias of :func:`singleton_belief` (warns, then calls it)."""
    warn_renamed("evidence.decision.singleton_bel()", "evidence.decision.singleton_belief()")
    return singleton_belief(m)


def singleton_pl(m: Mass) -> np.ndarray:
    """Deprecated alias of :func:`singleton_plausibility` (warns, then calls it)."""
    warn_renamed("evidence.decision.singleton_pl()", "evidence.decision.singleton_plausibility()")
    return singleton_plausibility(m)


def max_pignistic(m: Mass) -> np.ndarray:
    """:func:`decide` with ``"pignistic"``: the largest pignistic probability, ``batch_shape``."""
    return _choose(_check(m, "max_pignistic"), "pignistic")


def max_belief(m: Mass) -> np.ndarray:
    """:func:`decide` with ``"belief"``: the largest belief ``bel({ω})``, ``batch_shape``."""
    return _choose(_check(m, "max_belief"), "belief")


def max_plausibility(m: Mass) -> np.ndarray:
    """:func:`decide` with ``"plausibility"``: the largest ``pl({ω})``, ``batch_shape``."""
    return _choose(_check(m, "max_plausibility"), "plausibility")


def interval_dominance(m: Mass) -> np.ndarray:
    """Non-dominated hypotheses, ``batch_shape + (n,)`` bool.

    ``ω`` is dominated if some ``ω'`` has ``bel({ω'}) > pl({ω})``: its whole
    belief interval lies above ω's. At least one hypothesis is always kept.
    """
    b = singleton_belief(m)
    p = singleton_plausibility(m)
    return ~(b.max(axis=-1, keepdims=True) > p)


def _interval_choice(m: Mass) -> np.ndarray:
    """:func:`decide` with ``"interval"``, ``batch_shape``."""
    return _choose(_check(m, "interval"), "interval")


METHODS = {
    "pignistic": max_pignistic,
    "belief": max_belief,
    "plausibility": max_plausibility,
    "interval": _interval_choice,
}


def _resolve_method(method: Any, owner: str, param: str = "method") -> str:
    """The canonical name of a decision method; the deprecated ``"bel"``/``"pl"`` warn.

    Shared by :func:`decide`, :class:`evidence.Fusion` (``decision=``) and
    :class:`evidence.Trace` (``decision_method=``), so all accept the same strings.
    """
    if isinstance(method, str) and method in _RENAMED:
        warn_renamed(f"The {param!r} value {method!r} of {owner}", repr(_RENAMED[method]),
                     stacklevel=4, same="same decisions")
        return _RENAMED[method]
    if not isinstance(method, str) or method not in METHODS:
        raise ValueError(f"The {param!r} parameter of {owner} must be one of {sorted(METHODS)}. "
                         f"Got {method!r} instead.")
    return method


def _choose(m: Mass | SparseMass, method: str) -> np.ndarray:
    """The one implementation behind :func:`decide` (``method`` already canonical)."""
    if isinstance(m, SparseMass):
        return _choose_sparse(m, method)
    v = m.values
    n = len(m.frame)
    if method == "interval":
        keep = interval_dominance(m)
        out = np.where(keep.sum(axis=-1) == 1, np.argmax(keep, axis=-1), -1)
    elif n == 2:
        # pignistic, belief and plausibility all pick the singleton with the larger mass
        # (BetP, bel and pl of each singleton differ from its mass by the same m(Ω) terms)
        out = (v[..., 2] > v[..., 1]).astype(np.int64)
    else:
        if method == "pignistic":
            # BetP without its positive factor 1 / (1 - m(∅)), which leaves the arg-max as it is
            # and keeps the totally conflicting mass defined (it is -1 below)
            card = popcount(n).astype(np.float64)
            card[0] = 1.0
            score = m._singleton_sums(v / card)
        elif method == "belief":
            score = v[..., 1 << np.arange(n)]
        else:
            score = m._singleton_sums(v)
        out = np.argmax(score, axis=-1)
    none = v[..., 0] >= 1.0
    if n > 1:
        none = none | (v[..., -1] >= 1.0)
    return np.where(none, -1, out).astype(np.int64)


def _choose_sparse(m: SparseMass, method: str) -> np.ndarray:
    """:func:`_choose` on a sparse mass: the same rules, scores summed over the focal slots."""
    n = len(m.frame)
    if method == "interval":
        keep = interval_dominance(m)
        out = np.where(keep.sum(axis=-1) == 1, np.argmax(keep, axis=-1), -1)
    elif n == 2:
        out = (m.mass(2) > m.mass(1)).astype(np.int64)
    else:
        if method == "pignistic":
            score = m._pignistic_scores()
        elif method == "belief":
            score = m.singleton_belief()
        else:
            score = m.singleton_plausibility()
        out = np.argmax(score, axis=-1)
    none = m.mass(()) >= 1.0
    if n > 1:
        none = none | (m.mass(m.frame.full) >= 1.0)
    return np.where(none, -1, out).astype(np.int64)


def decide(m: Mass | SparseMass, method: str = "pignistic", *, names: bool = False) -> Any:
    """Pick a hypothesis per batch position: the project's one decision function.

    Parameters
    ----------
    m : Mass or SparseMass
        Any ``batch_shape``.
    method : {"pignistic", "belief", "plausibility", "interval"}
        See the module docstring. ``"bel"`` and ``"pl"`` are deprecated
        spellings of ``"belief"`` and ``"plausibility"`` (they warn).
    names : bool, default False
        Return hypothesis names (a nested list of ``batch_shape``, a str
        when unbatched; ``None`` for -1) instead of indices.

    Returns
    -------
    ndarray of int64, ``batch_shape`` (or names)
        The index in frame order; -1 (no decision) where the mass is vacuous
        (``m(Ω) = 1``) or totally conflicting (``m(∅) = 1``), and for
        ``"interval"`` where more than one hypothesis is non-dominated. Ties
        go to the first hypothesis in frame order.

    Raises
    ------
    TypeError
        ``m`` is not an :class:`evidence.Mass` or :class:`evidence.SparseMass`.
    ValueError
        An unknown ``method`` (the known ones named).
    """
    _check(m, "decide")
    idx = _choose(m, _resolve_method(method, "decide"))
    if not names:
        return idx
    frame = m.frame
    lookup = np.array([*frame.hypotheses, None], dtype=object)
    pick = np.where(idx < 0, len(frame), idx)
    if pick.ndim == 0:
        return lookup[int(pick)]
    return lookup[pick].tolist()
