"""Decisions from a mass: which hypothesis to act on.

Every rule returns, per batch position, the index of a hypothesis in frame
order (``batch_shape`` int array); ties go to the first hypothesis in frame
order, so results are deterministic. :func:`interval_dominance` returns the
set of non-dominated hypotheses instead (a ``batch_shape + (n,)`` bool array).

================================ =====================================================
``"pignistic"``                  argmax of Smets's BetP (the TBM's betting frame)
``"bel"``                        argmax of ``bel({ω})`` (pessimistic)
``"pl"``                         argmax of ``pl({ω})`` (optimistic)
``"interval"``                   the unique hypothesis not interval-dominated, else -1
================================ =====================================================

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
>>> m = ev.Mass(f, [[0, 0.2, 0.5, 0.3], [0, 0.6, 0.1, 0.3]])
>>> ev.decide(m)
array([1, 0])
>>> ev.decide(m, names=True)
['requesting', 'operating']
>>> ev.decision.interval_dominance(m)
array([[ True,  True],
       [ True, False]])
"""

from __future__ import annotations

from typing import Any

import numpy as np

from evidence._mass import Mass

__all__ = ["decide", "max_pignistic", "max_belief", "max_plausibility",
           "interval_dominance", "singleton_bel", "singleton_pl", "METHODS"]


def _check(m: Any, owner: str) -> Mass:
    if not isinstance(m, Mass):
        raise TypeError(f"{owner} takes an evidence.Mass. Got {type(m).__name__}.")
    return m


def singleton_bel(m: Mass) -> np.ndarray:
    """``bel({ω}) = m({ω})`` of every hypothesis, ``batch_shape + (n,)``."""
    _check(m, "singleton_bel")
    return np.array(m.values[..., 1 << np.arange(len(m.frame))])


def singleton_pl(m: Mass) -> np.ndarray:
    """``pl({ω}) = Σ_{A ∋ ω} m(A)`` of every hypothesis, ``batch_shape + (n,)``."""
    _check(m, "singleton_pl")
    return m._singleton_sums(m.values)


def max_pignistic(m: Mass) -> np.ndarray:
    """Index of the hypothesis with the largest pignistic probability, ``batch_shape``."""
    return np.argmax(_check(m, "max_pignistic").pignistic(), axis=-1)


def max_belief(m: Mass) -> np.ndarray:
    """Index of the hypothesis with the largest belief ``bel({ω})``, ``batch_shape``."""
    return np.argmax(singleton_bel(m), axis=-1)


def max_plausibility(m: Mass) -> np.ndarray:
    """Index of the hypothesis with the largest plausibility ``pl({ω})``, ``batch_shape``."""
    return np.argmax(singleton_pl(m), axis=-1)


def interval_dominance(m: Mass) -> np.ndarray:
    """Non-dominated hypotheses, ``batch_shape + (n,)`` bool.

    ``ω`` is dominated if some ``ω'`` has ``bel({ω'}) > pl({ω})``: its whole
    belief interval lies above ω's. At least one hypothesis is always kept.
    """
    b = singleton_bel(m)
    p = singleton_pl(m)
    return ~(b.max(axis=-1, keepdims=True) > p)


def _interval_choice(m: Mass) -> np.ndarray:
    keep = interval_dominance(m)
    return np.where(keep.sum(axis=-1) == 1, np.argmax(keep, axis=-1), -1)


METHODS = {
    "pignistic": max_pignistic,
    "bel": max_belief,
    "pl": max_plausibility,
    "interval": _interval_choice,
}


def decide(m: Mass, method: str = "pignistic", *, names: bool = False) -> Any:
    """Pick a hypothesis per batch position.

    Parameters
    ----------
    m : Mass
    method : {"pignistic", "bel", "pl", "interval"}
        See the module docstring. ``"interval"`` gives -1 where more than one
        hypothesis is non-dominated (no decision).
    names : bool, default False
        Return hypothesis names (a nested list of ``batch_shape``, a str
        when unbatched; ``None`` for -1) instead of indices.

    Returns
    -------
    ndarray of int, ``batch_shape`` (or names)
    """
    _check(m, "decide")
    if method not in METHODS:
        raise ValueError(f"The 'method' parameter of decide must be one of {sorted(METHODS)}. "
                         f"Got {method!r} instead.")
    idx = np.asarray(METHODS[method](m))
    if not names:
        return idx
    frame = m.frame
    lookup = np.array([*frame.hypotheses, None], dtype=object)
    pick = np.where(idx < 0, len(frame), idx)
    if pick.ndim == 0:
        return lookup[int(pick)]
    return lookup[pick].tolist()
