"""A slow, obviously correct reference implementation of every rule.

Masses here are plain dicts ``{frozenset of names: mass}`` and every formula is
written as it is printed in the papers: sums over pairs (or tuples) of focal
sets, sums over subsets. Nothing is vectorised and nothing is clever, so the
code can be checked by reading it; the test suite uses it as the oracle for
the fast array code in :mod:`evidence`. It also works with
:class:`fractions.Fraction` values for the rules that need no logarithm, which
gives exact hand-checkable results.

The names follow the textbook notation, not the public API: ``bel``, ``pl``
and ``q`` here are :meth:`evidence.Mass.belief`, :meth:`~evidence.Mass.plausibility`
and :meth:`~evidence.Mass.commonality` there (whose short method names are
deprecated). They are kept short on purpose, so that each function reads as
the formula it transcribes; they are plain functions, not deprecated aliases.

Not for production use: the cost is exponential in the number of sources.

References
----------
.. [1] G. Shafer, *A Mathematical Theory of Evidence*, Princeton, 1976.
.. [2] P. Smets, R. Kennes, "The transferable belief model", Artificial
   Intelligence 66, 1994.
.. [3] T. Denœux, "Conjunctive and disjunctive combination of belief
   functions induced by nondistinct bodies of evidence", Artificial
   Intelligence 172, 2008.
.. [4] A. Martin, C. Osswald, "A new generalization of the proportional
   conflict redistribution rule stable in terms of decision", *Advances and
   Applications of DSmT* vol. 2, 2006.
.. [5] A.-L. Jousselme, D. Grenier, É. Bossé, "A new distance between two
   bodies of evidence", Information Fusion 2, 2001.

Examples
--------
>>> from evidence.testing import reference as ref
>>> a, b, t = "meningitis", "concussion", "tumour"
>>> d1 = {frozenset({a}): 0.99, frozenset({t}): 0.01}
>>> d2 = {frozenset({b}): 0.99, frozenset({t}): 0.01}
>>> ref.dempster([d1, d2])
{frozenset({'tumour'}): 1.0}
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Iterable, Sequence
from typing import Any

from evidence.exceptions import DogmaticSourceError, TotalConflictError

__all__ = [
    "Dict", "powerset", "from_mass", "to_mass", "clean",
    "bel", "pl", "q", "pignistic", "plausibility_transform",
    "discount", "condition", "normalize",
    "conjunctive", "dempster", "disjunctive", "yager", "dubois_prade", "pcr6",
    "cautious", "average", "conflict", "weight_of_conflict",
    "conjunctive_weights", "decombine", "nonspecificity", "jousselme_distance",
    "RULES",
]

Dict = dict[frozenset[str], Any]
EMPTY: frozenset[str] = frozenset()


def powerset(omega: Iterable[str]) -> list[frozenset[str]]:
    """Every subset of ``omega``, smallest first."""
    items = list(omega)
    return [frozenset(c) for r in range(len(items) + 1) for c in itertools.combinations(items, r)]


def from_mass(m: Any) -> Dict:
    """The dict of an unbatched :class:`evidence.Mass` (its focal sets)."""
    return m.to_dict()


def to_mass(frame: Any, d: Dict) -> Any:
    """An :class:`evidence.Mass` from a dict (keys are frozensets of names)."""
    from evidence._mass import Mass
    import numpy as np

    values = np.zeros(frame.size)
    for s, v in d.items():
        values[frame.mask(s)] += float(v)
    return Mass(frame, values)


def clean(d: Dict) -> Dict:
    """Drop the zero entries."""
    return {s: v for s, v in d.items() if v != 0}


def _add(out: Dict, s: frozenset[str], v: Any) -> None:
    out[s] = out.get(s, 0) + v


# -- set functions ---------------------------------------------------------------
def bel(m: Dict, a: Iterable[str]) -> Any:
    """``bel(A) = Σ_{∅ ≠ B ⊆ A} m(B)``."""
    a = frozenset(a)
    return sum((v for s, v in m.items() if s and s <= a), 0)


def pl(m: Dict, a: Iterable[str]) -> Any:
    """``pl(A) = Σ_{B ∩ A ≠ ∅} m(B)``."""
    a = frozenset(a)
    return sum((v for s, v in m.items() if s & a), 0)


def q(m: Dict, a: Iterable[str]) -> Any:
    """``q(A) = Σ_{B ⊇ A} m(B)``."""
    a = frozenset(a)
    return sum((v for s, v in m.items() if s >= a), 0)


def pignistic(m: Dict, omega: Sequence[str]) -> list[Any]:
    """``BetP(ω) = Σ_{A ∋ ω} m(A) / (|A| (1 - m(∅)))``, in the order of ``omega``."""
    k = 1 - m.get(EMPTY, 0)
    return [sum((v / len(s) for s, v in m.items() if w in s), 0) / k for w in omega]


def plausibility_transform(m: Dict, omega: Sequence[str]) -> list[Any]:
    """``pl({ω}) / Σ pl({ω'})``, in the order of ``omega``."""
    p = [pl(m, {w}) for w in omega]
    return [x / sum(p) for x in p]


# -- one-mass operations ------------------------------------------------------------
def discount(m: Dict, omega: Iterable[str], r: Any) -> Dict:
    """``r·m`` plus ``1 - r`` on Ω."""
    out = {s: r * v for s, v in m.items()}
    _add(out, frozenset(omega), 1 - r)
    return out


def condition(m: Dict, c: Iterable[str], normalize_: bool = True) -> Dict:
    """Each focal set's mass moves to its intersection with ``c``; then normalise."""
    c = frozenset(c)
    out: Dict = {}
    for s, v in m.items():
        _add(out, s & c, v)
    return normalize(out) if normalize_ else out


def normalize(m: Dict) -> Dict:
    """Remove ``m(∅)`` and rescale by the sum of the non-empty masses."""
    total = sum((v for s, v in m.items() if s), 0)
    if total == 0:
        raise TotalConflictError("reference.normalize: total conflict")
    return {s: v / total for s, v in m.items() if s}


# -- rules ----------------------------------------------------------------------------
def _tuples(ms: Sequence[Dict]):
    for combo in itertools.product(*(list(m.items()) for m in ms)):
        sets = [s for s, _ in combo]
        prod = 1
        for _, v in combo:
            prod = prod * v
        yield sets, [v for _, v in combo], prod


def conjunctive(ms: Sequence[Dict]) -> Dict:
    """``m(A) = Σ_{X_1 ∩ … ∩ X_k = A} Π m_j(X_j)`` (unnormalised; ``m(∅) = K``)."""
    out: Dict = {}
    for sets, _, prod in _tuples(ms):
        _add(out, frozenset.intersection(*sets), prod)
    return out


def dempster(ms: Sequence[Dict]) -> Dict:
    """The conjunctive rule normalised by ``1 - K``."""
    return normalize(conjunctive(ms))


def disjunctive(ms: Sequence[Dict]) -> Dict:
    """``m(A) = Σ_{X_1 ∪ … ∪ X_k = A} Π m_j(X_j)``."""
    out: Dict = {}
    for sets, _, prod in _tuples(ms):
        _add(out, frozenset.union(*sets), prod)
    return out


def yager(ms: Sequence[Dict], omega: Iterable[str]) -> Dict:
    """The conjunctive rule with ``m(∅)`` moved to Ω."""
    out = conjunctive(ms)
    k = out.pop(EMPTY, 0)
    _add(out, frozenset(omega), k)
    return out


def dubois_prade(ms: Sequence[Dict]) -> Dict:
    """Each tuple's product goes to the intersection, or to the union if that is empty."""
    out: Dict = {}
    for sets, _, prod in _tuples(ms):
        inter = frozenset.intersection(*sets)
        _add(out, inter if inter else frozenset.union(*sets), prod)
    return out


def pcr6(ms: Sequence[Dict]) -> Dict:
    """PCR6: a conflicting product goes back to each ``X_j`` in proportion to ``m_j(X_j)``."""
    out: Dict = {}
    for sets, vals, prod in _tuples(ms):
        inter = frozenset.intersection(*sets)
        if inter:
            _add(out, inter, prod)
        else:
            total = sum(vals)
            if total:
                for s, v in zip(sets, vals):
                    _add(out, s, prod * v / total)
    return out


def average(ms: Sequence[Dict], weights: Sequence[Any] | None = None) -> Dict:
    """The weighted mean of the masses."""
    w = [1] * len(ms) if weights is None else list(weights)
    total = sum(w)
    out: Dict = {}
    for m, wj in zip(ms, w):
        for s, v in m.items():
            _add(out, s, v * wj / total)
    return out


def conflict(ms: Sequence[Dict]) -> Any:
    """``K = Σ_{∩ X_j = ∅} Π m_j(X_j)``."""
    return sum((prod for sets, _, prod in _tuples(ms) if not frozenset.intersection(*sets)), 0)


def weight_of_conflict(ms: Sequence[Dict]) -> float:
    """``-log(1 - K)``."""
    k = conflict(ms)
    return math.inf if k >= 1 else -math.log(1 - k)


def conjunctive_weights(m: Dict, omega: Iterable[str]) -> Dict:
    """Denœux's weights ``w(A) = Π_{B ⊇ A} q(B)^{(-1)^{|B|-|A|+1}}`` for ``A ⊊ Ω``."""
    omega = frozenset(omega)
    out: Dict = {}
    for a in powerset(sorted(omega)):
        if a == omega:
            continue
        lw = 0.0
        for b in powerset(sorted(omega)):
            if b >= a:
                qb = q(m, b)
                if qb <= 0:
                    raise DogmaticSourceError("reference.conjunctive_weights: q(B) = 0")
                lw += (-1) ** (len(b) - len(a) + 1) * math.log(qb)
        out[a] = math.exp(lw)
    return out


def _from_weights(w: Dict, omega: frozenset[str]) -> Dict:
    """The conjunctive combination of the (generalised) simple masses ``A^{w(A)}``.

    ``A^{w}`` has commonality 1 on the subsets of A and ``w`` elsewhere, so the
    combination has ``q(B) = Π_{A ⊉ B} w(A)``; ``m`` is its Möbius inverse.
    (Multiplying commonalities avoids the huge cancelling masses that
    combining the generalised simple masses one by one would produce.)
    """
    subsets = powerset(sorted(omega))
    qq = {}
    for b in subsets:
        prod = 1.0
        for a, wa in w.items():
            if not b <= a:
                prod *= wa
        qq[b] = prod
    return {a: sum((-1) ** (len(b) - len(a)) * qq[b] for b in subsets if b >= a) for a in subsets}


def cautious(ms: Sequence[Dict], omega: Iterable[str]) -> Dict:
    """Denœux's cautious rule: ``w(A) = min_j w_j(A)``, then ``∩_A A^{w(A)}``."""
    omega = frozenset(omega)
    ws = [conjunctive_weights(m, omega) for m in ms]
    return _from_weights({a: min(w[a] for w in ws) for a in ws[0]}, omega)


def decombine(m12: Dict, m2: Dict, omega: Iterable[str]) -> Dict:
    """``q = q12 / q2`` and its Möbius inverse, subset by subset."""
    omega = frozenset(omega)
    subsets = powerset(sorted(omega))
    qq = {}
    for a in subsets:
        q2 = q(m2, a)
        if q2 <= 0:
            raise DogmaticSourceError("reference.decombine: q2(A) = 0")
        qq[a] = q(m12, a) / q2
    out: Dict = {}
    for a in subsets:
        out[a] = sum((-1) ** (len(b) - len(a)) * qq[b] for b in subsets if b >= a)
    return out


def nonspecificity(m: Dict) -> float:
    """Dubois–Prade nonspecificity ``Σ_{A ≠ ∅} m(A) log2 |A|``."""
    return sum(v * math.log2(len(s)) for s, v in m.items() if s)


def jousselme_distance(m1: Dict, m2: Dict) -> float:
    """``sqrt(½ (m1 - m2)ᵀ D (m1 - m2))`` with ``D(A, B) = |A ∩ B| / |A ∪ B|`` (``D(∅, ∅) = 1``)."""
    keys = set(m1) | set(m2)
    diff = {s: m1.get(s, 0) - m2.get(s, 0) for s in keys}
    total = 0.0
    for a, da in diff.items():
        for b, db in diff.items():
            union = a | b
            sim = 1.0 if not union else len(a & b) / len(union)
            total += da * db * sim
    return math.sqrt(max(total / 2, 0.0))


#: rule name -> ``f(masses, omega)`` giving the dict of the combination
RULES = {
    "dempster": lambda ms, omega: dempster(ms),
    "conjunctive": lambda ms, omega: conjunctive(ms),
    "disjunctive": lambda ms, omega: disjunctive(ms),
    "yager": yager,
    "dubois_prade": lambda ms, omega: dubois_prade(ms),
    "pcr6": lambda ms, omega: pcr6(ms),
    "cautious": cautious,
    "average": lambda ms, omega: average(ms),
}
