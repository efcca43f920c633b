"""The mock abdominal incision-and-closure procedure as a graph of steps and instruments.

The paper's surgical task (section III-A, Fig. 2; Martyak & Curtis 1976) is a
sequence of steps, each needing instruments from the scrub nurse: scalpel,
hemostat, forceps, retractor, scissors and needle, "around 14" requests a
trial. Here the procedure is a directed acyclic graph (:mod:`networkx`): a node
is a step with the instruments it requests, in order; an edge ``a -> b`` says
``a`` must be done before ``b``. Steps without a path between them may come in
either order, and optional steps (a second bleeder to clamp, an extra suture)
happen with a probability. The simulator draws each trial's request sequence
from it; a context source may use it to say which instruments can come next.

The step list is our reading of the task (the paper's figure is not in the
text we have): it is documented in ``docs/simulator.md`` and has 13 requests
for sure plus two optional ones (mean 14).

Examples
--------
>>> import numpy as np
>>> proc = abdominal_incision_closure()
>>> proc
Procedure('abdominal incision and closure', steps=14, requests=13..15)
>>> reqs = proc.sample_requests(np.random.default_rng(0))
>>> reqs[0]
('skin_incision', 'scalpel')
>>> proc.is_valid_order(list(dict.fromkeys(s for s, _ in reqs)))
True
>>> sorted(proc.next_steps(["skin_incision"]))
['skin_hemostasis', 'subcutaneous_dissection']
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from dataclasses import dataclass

import networkx as nx
import numpy as np

__all__ = ["INSTRUMENTS", "Step", "Procedure", "abdominal_incision_closure"]

#: The six instruments of the paper, in its order.
INSTRUMENTS: tuple[str, ...] = ("scalpel", "hemostat", "forceps", "retractor", "scissors",
                                "needle")


@dataclass(frozen=True)
class Step:
    """One step of a procedure.

    Parameters
    ----------
    name : str
    instruments : tuple of str
        Requested in this order when the step is performed.
    activity : str
        The operating motion while the step is worked on: ``cutting``,
        ``clamping``, ``dissecting``, ``retracting``, ``suturing`` or ``tying``.
    work : float
        Nominal working time of the step in seconds (before subject pace).
    probability : float
        Chance the step happens in a trial (1 for required steps).
    """

    name: str
    instruments: tuple[str, ...]
    activity: str
    work: float
    probability: float = 1.0


class Procedure:
    """A surgical procedure: a DAG of :class:`Step` nodes.

    Parameters
    ----------
    name : str
    steps : sequence of Step
    before : iterable of (str, str)
        Precedence edges ``(earlier, later)``.

    Raises
    ------
    ValueError
        Unknown step names in ``before``, unknown instruments, or a cycle.
    """

    def __init__(self, name: str, steps: Sequence[Step], before: Iterable[tuple[str, str]]
                 ) -> None:
        self.name = name
        g = nx.DiGraph()
        for s in steps:
            bad = [i for i in s.instruments if i not in INSTRUMENTS]
            if bad:
                raise ValueError(f"Procedure {name!r}: step {s.name!r} requests unknown "
                                 f"instruments {bad}; expected some of {INSTRUMENTS}")
            if not 0.0 < s.probability <= 1.0:
                raise ValueError(f"Procedure {name!r}: step {s.name!r} 'probability' must be in "
                                 f"(0, 1], got {s.probability}")
            g.add_node(s.name, step=s)
        for a, b in before:
            for n in (a, b):
                if n not in g:
                    raise ValueError(f"Procedure {name!r}: precedence ({a!r}, {b!r}) names an "
                                     f"unknown step {n!r}")
            g.add_edge(a, b)
        if not nx.is_directed_acyclic_graph(g):
            raise ValueError(f"Procedure {name!r}: the precedence graph has a cycle: "
                             f"{nx.find_cycle(g)}")
        self.graph = g
        # precedence is transitive: a before b before c means a before c
        self._closure = nx.transitive_closure_dag(g)

    @property
    def steps(self) -> dict[str, Step]:
        """Steps by name, in a topological order."""
        return {n: self.graph.nodes[n]["step"] for n in nx.lexicographical_topological_sort(
            self.graph)}

    def request_range(self) -> tuple[int, int]:
        """Fewest and most requests a trial can have."""
        lo = sum(len(s.instruments) for s in self.steps.values() if s.probability >= 1.0)
        hi = sum(len(s.instruments) for s in self.steps.values())
        return lo, hi

    def expected_requests(self) -> float:
        """Mean number of requests a trial."""
        return float(sum(s.probability * len(s.instruments) for s in self.steps.values()))

    def __repr__(self) -> str:
        lo, hi = self.request_range()
        return f"Procedure({self.name!r}, steps={len(self.graph)}, requests={lo}..{hi})"

    def is_valid_order(self, steps: Sequence[str]) -> bool:
        """Whether ``steps`` (a subset, each once) respects every precedence among them,
        direct or through other steps."""
        pos = {s: i for i, s in enumerate(steps)}
        if len(pos) != len(steps) or any(s not in self.graph for s in steps):
            return False
        return all(pos[a] < pos[b] for a, b in self._closure.edges if a in pos and b in pos)

    def next_steps(self, done: Iterable[str]) -> set[str]:
        """Steps whose predecessors are all in ``done`` (and that are not done)."""
        done = set(done)
        return {n for n in self.graph if n not in done
                and all(p in done for p in self.graph.predecessors(n))}

    def next_instruments(self, done: Iterable[str]) -> set[str]:
        """Instruments the next step may request, given the steps done."""
        return {self.graph.nodes[n]["step"].instruments[0] for n in self.next_steps(done)}

    def next_after(self, delivered: Sequence[str]) -> set[str] | None:
        """Instruments the next request can be for, after ``delivered`` (this trial's
        requests so far, in order); None if no trial of the procedure requests
        that sequence.

        A trial performs its steps one at a time, each requesting its instruments
        in order, in an order that respects the precedences; an optional step may
        be skipped, and a skipped step no longer holds back its successors (as in
        :meth:`sample_steps`). Every reading of ``delivered`` as such a trial is
        followed (an instrument may belong to several steps) and their next
        instruments are pooled; an empty set means every reading has finished
        the procedure.
        """
        steps = self.steps
        preds = {n: set(self.graph.predecessors(n)) for n in steps}

        def can_start(n: str, closed: frozenset) -> bool:
            return n not in closed and all(p in closed or steps[p].probability < 1.0
                                           for p in preds[n])

        # a state: (steps done or skipped, (step in progress, instruments it has had) or None)
        states: set[tuple[frozenset, tuple[str, int] | None]] = {(frozenset(), None)}
        for inst in delivered:
            nxt: set[tuple[frozenset, tuple[str, int] | None]] = set()
            for closed, part in states:
                if part is not None:
                    n, j = part
                    if steps[n].instruments[j] == inst:
                        nxt.add((closed | {n}, None) if j + 1 == len(steps[n].instruments)
                                else (closed, (n, j + 1)))
                    continue
                for n in steps:
                    if can_start(n, closed) and steps[n].instruments[0] == inst:
                        c2 = closed | {p for p in preds[n] if p not in closed}   # skipped
                        nxt.add((c2 | {n}, None) if len(steps[n].instruments) == 1
                                else (c2, (n, 1)))
            if not nxt:
                return None
            states = nxt
        out: set[str] = set()
        for closed, part in states:
            if part is not None:
                out.add(steps[part[0]].instruments[part[1]])
            else:
                out |= {steps[n].instruments[0] for n in steps if can_start(n, closed)}
        return out

    def sample_steps(self, rng: np.random.Generator) -> list[str]:
        """One trial's steps: optional ones drawn by probability, then a random valid order.

        The order is a uniformly chosen available step at each point (a random
        topological sort); skipped optional steps do not block their successors.
        """
        steps = self.steps
        keep = {n for n, s in steps.items() if s.probability >= 1.0 or rng.random() < s.probability}
        done: list[str] = []
        skipped = set(steps) - keep
        while len(done) < len(keep):
            avail = sorted(n for n in self.next_steps(set(done) | skipped) if n in keep)
            done.append(avail[int(rng.integers(len(avail)))])
        return done

    def sample_requests(self, rng: np.random.Generator) -> list[tuple[str, str]]:
        """One trial's requests as ``(step, instrument)`` pairs, in order."""
        steps = self.steps
        return [(n, i) for n in self.sample_steps(rng) for i in steps[n].instruments]


def abdominal_incision_closure() -> Procedure:
    """The mock abdominal incision and closure of the paper's data collection.

    Returns
    -------
    Procedure
        14 steps, 13 to 15 requests (mean 14.0): incise skin, control bleeders,
        dissect the subcutaneous layer, retract, incise the fascia, open the
        peritoneum, explore, then close peritoneum, fascia and skin with
        sutures, cutting the threads.

    References
    ----------
    Martyak, S. N. & Curtis, L. E. (1976). Abdominal incision and closure.
    *American Journal of Surgery* 131(4), 476-480. Zhou & Wachs, section III-A.
    """
    S = Step
    steps = [
        S("skin_incision", ("scalpel",), "cutting", 14.0),
        S("skin_hemostasis", ("hemostat",), "clamping", 12.0),
        S("extra_hemostasis", ("hemostat",), "clamping", 9.0, probability=0.5),
        S("subcutaneous_dissection", ("scissors",), "dissecting", 16.0),
        S("wound_retraction", ("retractor",), "retracting", 12.0),
        S("fascia_incision", ("scalpel",), "cutting", 12.0),
        S("peritoneum_grasp", ("forceps",), "clamping", 10.0),
        S("peritoneum_opening", ("scissors",), "dissecting", 14.0),
        S("exploration", ("retractor",), "retracting", 18.0),
        S("peritoneum_closure", ("needle", "forceps"), "suturing", 30.0),
        S("fascia_closure", ("needle",), "suturing", 28.0),
        S("extra_suture", ("needle",), "suturing", 16.0, probability=0.5),
        S("thread_cutting", ("scissors",), "tying", 12.0),
        S("skin_closure", ("needle",), "suturing", 30.0),
    ]
    before = [
        ("skin_incision", "skin_hemostasis"), ("skin_incision", "subcutaneous_dissection"),
        ("skin_hemostasis", "extra_hemostasis"),
        ("skin_hemostasis", "wound_retraction"), ("subcutaneous_dissection", "wound_retraction"),
        ("wound_retraction", "fascia_incision"), ("fascia_incision", "peritoneum_grasp"),
        ("peritoneum_grasp", "peritoneum_opening"), ("peritoneum_opening", "exploration"),
        ("extra_hemostasis", "exploration"),
        ("exploration", "peritoneum_closure"), ("peritoneum_closure", "fascia_closure"),
        ("fascia_closure", "extra_suture"), ("fascia_closure", "thread_cutting"),
        ("extra_suture", "skin_closure"), ("thread_cutting", "skin_closure"),
    ]
    return Procedure("abdominal incision and closure", steps, before)
