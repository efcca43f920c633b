"""Per-frame fusion of evidence sources, with dropout, in batch or streaming mode.

:class:`Fusion` combines, at every frame, the masses of its sources —
sensors, context, and the temporal recursion of the previous fused mass — by a
combination rule (Dempster's by default), optionally after per-source
discounting. The topology is a :mod:`networkx` DAG::

    source ──► discount:source ──► combination node ──► ... ──► output node

by default every source into one Dempster node; e.g. ``{"sensors":
("dempster", [...]), "fused": ("yager", ["sensors", "context"])}`` fuses the
sensors first and then the context by Yager's rule. :attr:`Fusion.graph`
returns the graph and :meth:`Fusion.draw` writes it as a PNG.

:meth:`Fusion.run` fuses a whole recording ``(T,)`` or a batch of segments
``(N, T)`` at once; :meth:`Fusion.reset` / :meth:`Fusion.step` fuse one frame
at a time, and :meth:`Fusion.run_streaming` runs the steps over a recording;
both give the same :class:`Trace` (to rounding, see Notes of :meth:`run`).

A dropped source (dropout mask True, or a frame past its segment's length)
contributes the vacuous mass, the neutral element of the conjunctive rules;
when every source is dropped the fused mass is vacuous and ``K = 0``.

Large frames: when a source returns an :class:`~evidence.SparseMass` (focal
sets as uint64 bitmasks, the only form a frame of more than about 20
hypotheses can take), the run goes through the sparse engine: the other
sources' dense masses are converted, and the discounting, the combination
nodes (``dempster``, ``conjunctive``, ``disjunctive``, ``yager``,
``average``) and ``K`` work on focal sets; the trace holds sparse masses.
A recursive source runs there frame by frame (each frame's fused focal sets
are the next frame's previous mass; no commonality of every subset is
needed).

This module runs sources; it does not find them (:mod:`evidence._registry`)
or describe dropout (:mod:`evidence.dropout`). Its pieces live beside it:
the result and its files in :mod:`evidence._trace` (re-exported here as
:class:`Trace`), the routes of a batch run with a recursion in
:mod:`evidence._recursion`, the commonality-domain kernels in
:mod:`evidence._commonality` and the scratch memory of the time blocks in
:mod:`evidence._scratch`.

References
----------
.. [1] T. Zhou, J. P. Wachs, "Early prediction for physical human robot
   collaboration in the operating room", Sec. V (DST fusion of sensors,
   context and the previous decision).
.. [2] G. Shafer, *A Mathematical Theory of Evidence*, Princeton, 1976.
.. [3] P. Smets, R. Kennes, "The transferable belief model", Artificial
   Intelligence 66, 1994 (commonalities, the conjunctive rule).
"""

from __future__ import annotations

import os
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import networkx as nx
import numpy as np

from evidence import _fmt, _jit, _recursion
from evidence._commonality import (_commonality, _conflict_from_q, _dempster_from_q, _from_commonality,
                                   _raise_node_conflict)
from evidence._frame import Frame
from evidence._mass import Mass
from evidence._sparse import (SPARSE_LIMIT, SPARSE_RULES, SparseMass, _frame_label, combine_with_conflict,
                              conflict_sparse, vacate)
from evidence._trace import Trace, _wrap
from evidence.decision import _resolve_method, decide
from evidence.dropout import dropout_mask
from evidence.exceptions import FrameMismatchError, InvalidFrameError, InvalidMassError
from evidence.sources import ATTRIBUTES, EvidenceSource, FusionState, mask_values

__all__ = ["Fusion", "Trace", "FrameResult"]

#: Batch runs combine in time blocks of about this many frames x lead positions.
_BLOCK = 16384


def _ordered_preds(g: nx.DiGraph, node: str) -> list[str]:
    """Inputs of a combination node in the order they were given (edge attribute ``position``)."""
    return sorted(g.predecessors(node), key=lambda p: g.edges[p, node].get("position", 0))


# ---------------------------------------------------------------------------
# the result
# ---------------------------------------------------------------------------
class FrameResult:
    """What :meth:`Fusion.step` returns for one frame (batch ``lead``).

    Attributes
    ----------
    t : int
        The frame index.
    fused : Mass
        Batch ``lead``.
    conflict : ndarray, ``lead``
        K of the conjunctive combination of every (discounted) input.
    sources : dict of str to Mass
        Each source's own mass (vacuous when dropped), batch ``lead``.
    present : ndarray of bool, ``lead + (n_sources,)``
    decision : ndarray of int, ``lead``
        :func:`evidence.decide` of ``fused`` by the fusion's ``decision``:
        index into the frame of the chosen hypothesis, -1 when fused is vacuous.
    high_conflict : ndarray of bool, ``lead``
    """

    __slots__ = ("t", "fused", "conflict", "_own", "_frame", "present", "decision", "high_conflict")

    def __init__(self, t: int, fused: Mass, conflict: np.ndarray, sources: Mapping[str, Any],
                 present: np.ndarray, decision: np.ndarray, high_conflict: np.ndarray) -> None:
        self.t = t
        self.fused = fused
        self.conflict = conflict
        # the sources' masses are kept as arrays and wrapped on access: a stream rarely reads them all
        # (sparse masses are kept as they are)
        self._own = {k: (v.values if isinstance(v, Mass) else v) for k, v in sources.items()}
        self._frame = fused.frame
        self.present = present
        self.decision = decision
        self.high_conflict = high_conflict

    @property
    def sources(self) -> dict[str, Mass | SparseMass]:
        """Each source's own mass at this frame (vacuous when dropped), batch ``lead``."""
        return {k: (v if isinstance(v, SparseMass) else _wrap(self._frame, v)) for k, v in self._own.items()}

    def __repr__(self) -> str:
        return (f"FrameResult(t={self.t}, fused={self.fused!r}, conflict={np.round(self.conflict, 4)!r}, "
                f"present={self.present.tolist()!r})")


# ---------------------------------------------------------------------------
# the engine
# ---------------------------------------------------------------------------
class Fusion:
    """Fuse evidence sources frame by frame through a DAG of combination rules.

    Parameters
    ----------
    frame : Frame
        Every source must be on this frame.
    sources : sequence of EvidenceSource
        Distinct names; the order is the order of dropout columns and of
        :attr:`Trace.source_names`. At most the recursive ones
        (``recursive = True``, e.g. :class:`context.recursion.TemporalRecursion`)
        read the previous fused mass; they must be streaming. The engine
        reads from a source only the attributes of
        :data:`evidence.sources.ATTRIBUTES`, declared with their defaults
        on :class:`~evidence.sources.EvidenceSource`.
    rule : str, default "dempster"
        The rule of the default single combination node (one of
        :data:`evidence.RULES`). Ignored when ``topology`` is given.
    discount : mapping of str to float, optional
        Reliability per source name (1 keeps the mass, 0 makes it vacuous);
        unnamed sources are not discounted.
    topology : mapping or networkx.DiGraph, optional
        Combination nodes as ``{node: (rule, [inputs])}``, inputs being source
        names or other nodes; exactly one node (the output) feeds no other.
        Every source must feed exactly one node. Or a DiGraph as returned by
        :attr:`graph`.
    conflict_threshold : float, default 0.5
        Frames with ``K`` above it are flagged in :attr:`Trace.high_conflict`.
    decision : {"pignistic", "belief", "plausibility", "interval"}, default "pignistic"
        How :attr:`Trace.decision` and :attr:`FrameResult.decision` pick a
        hypothesis, by :func:`evidence.decide`: the largest pignistic
        probability, belief or plausibility of a singleton, or the one
        hypothesis not interval-dominated; -1 where the fused mass is vacuous,
        ties to the first hypothesis. ``"bel"`` and ``"pl"`` are deprecated
        spellings of ``"belief"`` and ``"plausibility"`` (they warn).

    Raises
    ------
    FrameMismatchError
        A source on another frame (both frames named).
    ValueError, TypeError
        Duplicate names, an unknown rule, a bad topology (named), a
        recursive source that cannot stream, an object that is not an
        evidence source (the attributes it lacks named).

    Notes
    -----
    With one undiscounted recursive source feeding a Dempster output node
    (the paper's ``TE_10 + prev + context``), the recursion
    ``fused_t = fused_{t-1} ⊕ others_t`` is a running product of
    commonalities, ``Q_t(A) ∝ Π_{s ≤ t} q_s(A)`` for ``A ≠ ∅``, and
    :meth:`run` computes it for all frames at once as a cumulative sum of
    log-commonalities, restarted where the recursion is dropped and
    normalised per frame. A constant discount of the recursion makes it
    linear in the commonalities up to scale, and :meth:`run` computes it as a
    parallel prefix product of ``(2**n - 1)``-square matrices (frames of up to
    four hypotheses). Any other recursion (another rule, a source that is not
    a constant discount) loops over time, vectorised over the lead batch.

    **Sparse masses.** If any source returns an :class:`~evidence.SparseMass`,
    :meth:`run` and :meth:`step` use the sparse engine (dense outputs of the
    other sources are converted): discounting, every node by its rule, and K
    from the output node's conjunctive fold (or one more fold over every
    input); the trace's masses are sparse. The nodes may use ``dempster``,
    ``conjunctive``, ``disjunctive``, ``yager`` and ``average``. A frame too
    large for even one dense mass (``2**n`` over ``evidence._fmt.DENSE_LIMIT``)
    can only run so: another rule is refused when the fusion is built; more
    than 64 hypotheses (the width of a focal set) too. A recursive source runs
    on sparse masses one frame at a time, in :meth:`run` as in :meth:`step`
    (the dense engine's closed-form and scan routes need the commonality of
    every subset; the sparse loop does not).

    Examples
    --------
    >>> import numpy as np, evidence as ev
    >>> from evidence.sources import FunctionSource
    >>> f = ev.Frame(["operating", "requesting"])
    >>> def bayes(p):                        # p(requesting) per frame -> Bayesian masses
    ...     return np.stack([0 * p[:, 0], 1 - p[:, 0], p[:, 0], 0 * p[:, 0]], axis=-1)
    >>> myo = FunctionSource("myo", f, bayes)
    >>> kinect = FunctionSource("kinect", f, bayes)
    >>> fusion = ev.Fusion(f, [myo, kinect])
    >>> trace = fusion.run({"myo": np.array([[0.7], [0.6]]), "kinect": np.array([[0.6], [0.2]])})
    >>> np.round(trace.belief("requesting"), 3).tolist()
    [0.778, 0.273]
    >>> mask = np.array([[False, True], [False, False]])     # kinect lost at frame 0
    >>> np.round(fusion.run({"myo": np.array([[0.7], [0.6]]), "kinect": np.array([[0.6], [0.2]])},
    ...                     dropout=mask).belief("requesting"), 3).tolist()
    [0.7, 0.273]
    """

    def __init__(self, frame: Frame, sources: Sequence[EvidenceSource], rule: str = "dempster", *,
                 discount: Mapping[str, float] | None = None, topology: Any = None,
                 conflict_threshold: float = 0.5, decision: str = "pignistic") -> None:
        from evidence._rules import RULES
        if not isinstance(frame, Frame):
            raise TypeError(f"The 'frame' parameter of Fusion must be an evidence.Frame. Got {frame!r}.")
        srcs = list(sources)
        if not srcs:
            raise ValueError("The 'sources' parameter of Fusion must name at least one source. Got none.")
        names: list[str] = []
        for s in srcs:
            # the whole contract is declared on EvidenceSource: an object that is not one must
            # carry every attribute itself, since the engine reads them as plain attributes
            missing = [a for a in ATTRIBUTES if not hasattr(s, a)] + ([] if hasattr(s, "evaluate") else ["evaluate"])
            if missing:
                raise TypeError(f"Fusion sources must be evidence sources. Got {s!r}, which lacks "
                                f"{', '.join(missing)} (subclass evidence.EvidenceSource, which declares the "
                                "defaults of every attribute the fusion reads).")
            if s.frame != frame:
                raise FrameMismatchError(f"Fusion: source {s.name!r} is on {s.frame!r}, but the fusion frame is "
                                         f"{frame!r}.")
            if s.name in names:
                raise ValueError(f"Fusion sources must have distinct names. Got {s.name!r} twice.")
            if s.recursive and not s.streaming:
                raise ValueError(f"Fusion: the recursive source {s.name!r} must be streaming (it is fed the "
                                 "previous fused mass frame by frame).")
            names.append(s.name)
        if not isinstance(rule, str) or rule not in RULES:
            raise ValueError(f"The 'rule' parameter of Fusion must be one of {sorted(RULES)}. Got {rule!r}.")
        decision = _resolve_method(decision, "Fusion", "decision")
        if isinstance(conflict_threshold, bool) or not isinstance(conflict_threshold, (int, float)) \
                or not 0.0 <= conflict_threshold <= 1.0:
            raise ValueError("The 'conflict_threshold' parameter of Fusion must be a number in [0, 1]. "
                             f"Got {conflict_threshold!r}.")
        disc = dict(discount or {})
        for k, r in disc.items():
            if k not in names:
                raise ValueError(f"The 'discount' parameter of Fusion names {k!r}, which is not a source "
                                 f"({names!r}).")
            if isinstance(r, bool) or not isinstance(r, (int, float, np.floating)) or not 0.0 <= r <= 1.0:
                raise ValueError(f"The 'discount' reliability of source {k!r} must be in [0, 1]. Got {r!r}.")
        self.frame = frame
        self.sources = srcs
        self.rule = rule
        self.discount = disc
        self.topology = topology
        self.conflict_threshold = float(conflict_threshold)
        self.decision = decision
        self._names = names
        self._graph = self._build_graph(topology, rule, RULES)
        self._order = [n for n in nx.topological_sort(self._graph) if self._graph.nodes[n]["kind"] == "combine"]
        self._output = next(n for n in self._order if self._graph.out_degree(n) == 0)
        self._recursive = [s.name for s in srcs if s.recursive]
        self._stream: dict[str, Any] | None = None
        self._keys = {n: _ordered_preds(self._graph, n) for n in self._order}
        self._rules = {n: self._graph.nodes[n]["rule"] for n in self._order}
        self._plan = [(s, s.name, f"discount:{s.name}", bool(s.needs_input)) for s in srcs]
        self._labels = {n: self._inputs(n) for n in self._order}
        self._check_large_frame()

    def _check_large_frame(self) -> None:
        """Frames too large for one dense mass run sparse only: refuse what the sparse engine cannot do, now."""
        n = len(self.frame)
        if n > SPARSE_LIMIT:
            raise InvalidFrameError(
                f"Fusion: the frame has {n} hypotheses ({_frame_label(self.frame)}); a dense mass stops at about 20 "
                f"(evidence._fmt.DENSE_LIMIT) and a sparse one at {SPARSE_LIMIT} (one bit of a uint64 focal set per "
                "hypothesis), so no mass of this frame can be fused.")
        if (1 << n) <= _fmt.DENSE_LIMIT:
            return
        for node in self._order:
            if self._rules[node] not in SPARSE_RULES:
                raise ValueError(
                    f"Fusion: node {node!r} uses the rule {self._rules[node]!r}, but a frame of {n} hypotheses is too "
                    f"large for dense masses and the sparse masses take the rules {list(SPARSE_RULES)} only.")

    # -- topology ----------------------------------------------------------------
    def _build_graph(self, topology: Any, rule: str, rules: Mapping[str, Any]) -> nx.DiGraph:
        g = nx.DiGraph()
        for s in self.sources:
            g.add_node(s.name, kind="source", source=s)
            d = f"discount:{s.name}"
            g.add_node(d, kind="discount", reliability=float(self.discount.get(s.name, 1.0)))
            g.add_edge(s.name, d)
        if topology is None:
            spec: dict[str, tuple[str, list[str]]] = {"fused": (rule, list(self._names))}
        elif isinstance(topology, nx.DiGraph):
            spec = {n: (a["rule"], [p if topology.nodes[p].get("kind") != "discount"
                                    else topology.nodes[p].get("source_name", p.split(":", 1)[1])
                                    for p in _ordered_preds(topology, n)])
                    for n, a in topology.nodes(data=True) if a.get("kind") == "combine"}
        elif isinstance(topology, Mapping):
            spec = {}
            for node, v in topology.items():
                try:
                    r, inputs = v
                except (TypeError, ValueError):
                    raise ValueError(f"The 'topology' entry {node!r} of Fusion must be (rule, [inputs]). "
                                     f"Got {v!r}.") from None
                spec[node] = (r, list(inputs))
        else:
            raise TypeError("The 'topology' parameter of Fusion must be None, a mapping {node: (rule, inputs)} "
                            f"or a networkx.DiGraph. Got {type(topology).__name__}.")
        fed: dict[str, str] = {}
        for node, (r, inputs) in spec.items():
            if node in self._names or node.startswith("discount:"):
                raise ValueError(f"Fusion topology: the node name {node!r} clashes with a source or discount node.")
            if r not in rules:
                raise ValueError(f"Fusion topology: node {node!r} has the unknown rule {r!r}; "
                                 f"expected one of {sorted(rules)}.")
            if not inputs:
                raise ValueError(f"Fusion topology: node {node!r} has no inputs.")
            g.add_node(node, kind="combine", rule=r)
        for node, (r, inputs) in spec.items():
            for pos, inp in enumerate(inputs):
                if inp in self._names:
                    if inp in fed:
                        raise ValueError(f"Fusion topology: source {inp!r} feeds both {fed[inp]!r} and {node!r}; "
                                         "each source must be fused once (evidence must be distinct).")
                    fed[inp] = node
                    g.add_edge(f"discount:{inp}", node, position=pos)
                elif inp in spec:
                    g.add_edge(inp, node, position=pos)
                else:
                    raise ValueError(f"Fusion topology: node {node!r} reads {inp!r}, which is neither a source "
                                     f"({self._names!r}) nor a node ({sorted(spec)!r}).")
        missing = [s for s in self._names if s not in fed]
        if missing:
            raise ValueError(f"Fusion topology: the sources {missing!r} feed no combination node.")
        if not nx.is_directed_acyclic_graph(g):
            raise ValueError(f"Fusion topology must be acyclic. Got the cycle {nx.find_cycle(g)!r}.")
        sinks = [n for n in spec if g.out_degree(n) == 0]
        if len(sinks) != 1:
            raise ValueError(f"Fusion topology must have exactly one output node. Got {sinks!r}.")
        for n in g.nodes:
            if g.nodes[n]["kind"] == "discount":
                g.nodes[n]["source_name"] = n.split(":", 1)[1]
        return g

    @property
    def graph(self) -> nx.DiGraph:
        """The topology (a copy): node attribute ``kind`` is source, discount or combine."""
        return self._graph.copy()

    @property
    def output(self) -> str:
        """Name of the output combination node."""
        return self._output

    def draw(self, path: str | os.PathLike[str]) -> Path:
        """Draw the topology to a PNG file (needs matplotlib; imported only here)."""
        import matplotlib
        matplotlib.use("Agg", force=False)
        import matplotlib.pyplot as plt

        g = self._graph
        depth: dict[str, int] = {}
        for n in nx.topological_sort(g):
            preds = list(g.predecessors(n))
            depth[n] = 0 if not preds else 1 + max(depth[p] for p in preds)
        h = g.copy()
        for n in h.nodes:
            h.nodes[n]["layer"] = depth[n]
        pos = nx.multipartite_layout(h, subset_key="layer")
        colours = {"source": "#8ecae6", "discount": "#ffb703", "combine": "#fb8500"}
        labels = {}
        for n, a in g.nodes(data=True):
            if a["kind"] == "discount":
                labels[n] = f"r={a['reliability']:g}"
            elif a["kind"] == "combine":
                labels[n] = f"{n}\n{a['rule']}"
            else:
                labels[n] = n
        fig, ax = plt.subplots(figsize=(2.2 * (max(depth.values()) + 1), 0.9 * len(self.sources) + 1.5))
        nx.draw_networkx(g, pos, ax=ax, labels=labels, node_size=1800, font_size=8,
                         node_color=[colours[g.nodes[n]["kind"]] for n in g.nodes], arrows=True)
        ax.set_axis_off()
        fig.tight_layout()
        from evidence.files import atomic_write

        try:
            return atomic_write(path, lambda f: fig.savefig(f, format="png", dpi=100))
        finally:
            plt.close(fig)

    def __repr__(self) -> str:
        nodes = ", ".join(f"{n}={self._graph.nodes[n]['rule']}({', '.join(self._inputs(n))})" for n in self._order)
        disc = f", discount={self.discount!r}" if self.discount else ""
        return f"Fusion({nodes}{disc})"

    def _inputs(self, node: str) -> list[str]:
        out = []
        for p in _ordered_preds(self._graph, node):
            a = self._graph.nodes[p]
            out.append(a["source_name"] if a["kind"] == "discount" else p)
        return out

    # -- helpers -------------------------------------------------------------------
    def _check_mass(self, src: EvidenceSource, m: Any, shape: tuple[int, ...], where: str) -> np.ndarray:
        if not isinstance(m, Mass):
            raise InvalidMassError(f"Fusion: source {src.name!r}.{where} must return an evidence.Mass (or an "
                                   f"evidence.SparseMass). Got {type(m).__name__}.")
        self._check_frame_and_shape(src, m, shape, where)
        return m.values

    def _check_frame_and_shape(self, src: EvidenceSource, m: Mass | SparseMass, shape: tuple[int, ...],
                               where: str) -> None:
        """A source's mass (dense or sparse) is on the fusion's frame, with the batch shape asked for."""
        if m.frame != self.frame:
            raise FrameMismatchError(f"Fusion: source {src.name!r}.{where} returned a mass on "
                                     f"{_frame_label(m.frame)}; expected {_frame_label(self.frame)}.")
        if m.batch_shape != shape:
            raise InvalidMassError(f"Fusion: source {src.name!r}.{where} must return batch shape {shape}. "
                                   f"Got {m.batch_shape}.")

    def _check_sparse(self, src: EvidenceSource, m: Any, shape: tuple[int, ...], where: str,
                      mask: np.ndarray) -> SparseMass:
        """A source's output for the sparse engine: checked, dense converted, dropped positions vacuous."""
        if isinstance(m, Mass):
            self._check_mass(src, m, shape, where)
            m = SparseMass.from_dense(m)
        elif not isinstance(m, SparseMass):
            raise InvalidMassError(f"Fusion: source {src.name!r}.{where} must return an evidence.Mass or an "
                                   f"evidence.SparseMass. Got {type(m).__name__}.")
        else:
            self._check_frame_and_shape(src, m, shape, where)
        if np.any(mask) and not np.all(m.mass(self.frame.full)[mask] == 1.0):
            m = vacate(m, mask)   # the source ignored its mask: dropped positions are vacuous anyway
        return m

    def _discounted_sparse(self, name: str, m: SparseMass) -> SparseMass:
        r = self.discount.get(name, 1.0)
        return m if r == 1.0 else m.discount(r)

    def _combine_sparse(self, node: str, masses: Mapping[str, SparseMass], where: str,
                        t0: int | None) -> tuple[SparseMass, np.ndarray | None]:
        """One combination node on sparse masses: (mass, K of its conjunctive combination or None)."""
        labels = self._labels[node]
        what = f"{where}, node {node!r}"

        def raise_at(zero: np.ndarray) -> None:
            _raise_node_conflict(zero, labels, what, t0)

        return combine_with_conflict([masses[k] for k in self._keys[node]], self._rules[node], sources=labels,
                                     owner=what, with_conflict=True, where=raise_at)

    def _fuse_sparse(self, own: Mapping[str, SparseMass], where: str,
                     t0: int | None) -> tuple[SparseMass, np.ndarray]:
        """Discount, every node in order, and K: the sparse engine of one batch (a run, or a step)."""
        vals: dict[str, SparseMass] = {f"discount:{n}": self._discounted_sparse(n, m) for n, m in own.items()}
        Ks: dict[str, Any] = {}
        for node in self._order:
            vals[node], Ks[node] = self._combine_sparse(node, vals, where, t0)
        if len(self._order) == 1 and Ks[self._output] is not None:
            conflict = Ks[self._output]
        else:
            conflict = conflict_sparse([vals[f"discount:{n}"] for n in self._names], where)
        return vals[self._output], conflict

    def _shape(self, inputs: Mapping[str, Any], n_frames: int | None,
               lengths: Any) -> tuple[tuple[int, ...], int, dict[str, np.ndarray]]:
        arrays: dict[str, np.ndarray] = {}
        shape: tuple[int, ...] | None = None
        who = None
        unknown = [k for k in inputs if k not in self._names]
        if unknown:
            raise ValueError(f"Fusion.run: inputs given for {unknown!r}, which are not sources ({self._names!r}).")
        for s in self.sources:
            if not s.needs_input:
                continue
            if s.name not in inputs:
                raise ValueError(f"Fusion.run: the source {s.name!r} needs an input; pass inputs[{s.name!r}] of "
                                 "shape (*lead, T, C).")
            x = np.asarray(inputs[s.name])
            k = int(s.event_ndim) + 1
            if x.ndim < k:
                raise ValueError(f"Fusion.run: inputs[{s.name!r}] must have shape (*lead, T, C). Got {x.shape}.")
            sh = tuple(x.shape[:x.ndim - k + 1])
            if shape is None:
                shape, who = sh, s.name
            elif sh != shape:
                raise ValueError(f"Fusion.run: inputs[{s.name!r}] has batch (*lead, T) = {sh}, but "
                                 f"inputs[{who!r}] has {shape}; all sources must cover the same frames.")
            arrays[s.name] = x
        if shape is None:
            if n_frames is None:
                raise ValueError("Fusion.run: no source takes an input, so pass n_frames (and lengths for "
                                 "segments) to say how many frames to fuse.")
            lead = () if lengths is None else tuple(np.shape(lengths))
            shape = lead + (int(n_frames),)
        elif n_frames is not None and int(n_frames) != shape[-1]:
            raise ValueError(f"Fusion.run: n_frames={n_frames} but the inputs have T = {shape[-1]}.")
        if len(shape) < 1:
            raise ValueError("Fusion.run: the inputs need a time axis.")
        return shape[:-1], shape[-1], arrays

    def _lengths(self, lengths: Any, lead: tuple[int, ...], T: int) -> np.ndarray | None:
        if lengths is None:
            return None
        arr = np.asarray(lengths)
        if not np.issubdtype(arr.dtype, np.integer):
            if np.any(arr != np.round(arr)):
                raise ValueError(f"The 'lengths' parameter of Fusion.run must be integers. Got {lengths!r}.")
            arr = arr.astype(np.int64)
        if arr.shape != lead:
            raise ValueError(f"The 'lengths' parameter of Fusion.run must have the lead shape {lead}. "
                             f"Got shape {arr.shape}.")
        if np.any(arr < 0):
            raise ValueError(f"The 'lengths' parameter of Fusion.run must be >= 0. Got {lengths!r}.")
        return arr

    def _combine(self, node: str, masses: dict[str, np.ndarray], where: str = "Fusion.run",
                 t0: int | None = 0) -> tuple[np.ndarray, np.ndarray | None]:
        """One combination node: (values, K of its conjunctive combination or None)."""
        from evidence._rules import combine
        keys = self._keys[node]
        rule = self._rules[node]
        if rule == "dempster" and self.frame.size == 4 and len(keys) > 1:
            compiled = _jit.binary_dempster_conflict([masses[k] for k in keys])
            if compiled is not None:
                m, K, bad = compiled
                if bad:
                    _raise_node_conflict(np.isnan(m[..., -1]), self._labels[node], f"{where}, node {node!r}", t0)
                return m, K
        if rule in ("dempster", "conjunctive"):
            # the conjunctive rules are products of commonalities: one pass, K comes with it
            first = masses[keys[0]]
            if first.size <= 256 and len(keys) > 2:
                # one frame of a stream: a single transform of the stacked inputs costs fewer calls
                q = _commonality(np.stack(np.broadcast_arrays(*(masses[k] for k in keys)))).prod(axis=0)
            else:
                q = _commonality(first)
                for k in keys[1:]:
                    q = q * _commonality(masses[k])
            if rule == "dempster":
                return _dempster_from_q(q, self._labels[node], f"{where}, node {node!r}", t0)
            m = _from_commonality(q)
            m[..., 0] = 0.0
            np.maximum(m, 0.0, out=m)
            K = np.clip(1.0 - m.sum(axis=-1), 0.0, 1.0)
            m[..., 0] = K
            return m, K
        ms = [_wrap(self.frame, masses[k]) for k in keys]
        return combine(ms, rule=rule, names=self._labels[node]).values, None

    def _discounted(self, name: str, values: np.ndarray) -> np.ndarray:
        r = self.discount.get(name, 1.0)
        if r == 1.0:
            return values
        out = values * r
        out[..., -1] += 1.0 - r
        return out

    def _conflict(self, arrays: list[np.ndarray], Ks: dict[str, Any]) -> np.ndarray:
        """K of the conjunctive combination of every (discounted) input."""
        if len(self._order) == 1 and Ks.get(self._output) is not None:
            return Ks[self._output]  # one node reads every source: its K is the overall K
        s = _jit.binary_nonempty(arrays) if self.frame.size == 4 else None
        if s is not None:
            return np.clip(1.0 - s, 0.0, 1.0)
        q = _commonality(arrays[0])
        for a in arrays[1:]:
            q *= _commonality(a)
        return _conflict_from_q(q)

    # -- batch ---------------------------------------------------------------------
    def run(self, inputs: Mapping[str, Any], dropout: Any = None, lengths: Any = None, *,
            n_frames: int | None = None, offset: int = 0, initial: Mass | None = None,
            seed: int | None = None) -> Trace:
        """Fuse every frame of a recording or a batch of segments at once.

        Parameters
        ----------
        inputs : mapping of str to array
            ``inputs[name]`` of shape ``(*lead, T, C)`` for every source that
            takes input; context-only sources take none.
        dropout : bool array, mapping, DropoutSchedule or None
            Bool ``(T, n_sources)`` or ``(*lead, T, n_sources)``, True =
            dropped, sources in fusion order; or any form
            :func:`evidence.dropout.dropout_mask` accepts.
        lengths : array of int, shape ``lead``, optional
            True segment lengths: frames ``t >= lengths`` are padding, every
            source is dropped there (vacuous fused mass, K = 0), and sources
            that need the state (task progress) read them.
        n_frames : int, optional
            T, when no source takes input.
        offset : int, default 0
            Index of the first frame within its stream (for time-dependent sources).
        initial : Mass, optional
            The fused mass before the first frame (batch ``lead``), to continue
            a recursion across chunks; default: none (vacuous).
        seed : int, optional
            For random dropout schedules without their own seed.

        Returns
        -------
        Trace
            Batch ``(*lead, T)``.

        Raises
        ------
        TotalConflictError
            Where the output node's Dempster rule meets total conflict (names
            the sources and positions).

        Notes
        -----
        Equal to :meth:`run_streaming` within floating-point rounding
        (``1e-12`` in the tests): the vectorised recursion sums logarithms
        where the stream multiplies, so they agree while no fused mass
        underflows (a likelihood ratio beyond ``1e300``).
        """
        lead, T, arrays = self._shape(inputs, n_frames, lengths)
        L = self._lengths(lengths, lead, T)
        mask = dropout_mask(dropout, T, self._names, lead, seed=seed)
        if L is not None:
            mask |= (np.arange(T) >= L[..., None])[..., None]
        shape = lead + (T,)
        size = self.frame.size
        own: dict[str, np.ndarray] = {}
        vals: dict[str, np.ndarray] = {}
        state = FusionState(t=None, lengths=L, previous=None, offset=int(offset), batch_shape=shape)
        columns = np.moveaxis(mask, -1, 0)  # columns[j]: source j's mask, (*lead, T)
        raw = {s.name: s.evaluate(arrays.get(s.name), mask=columns[j], state=state)
               for j, s in enumerate(self.sources) if s.name not in self._recursive}
        if any(isinstance(m, SparseMass) for m in raw.values()):
            return self._run_sparse(raw, mask, columns, shape, lead, L, initial, int(offset))
        for j, s in enumerate(self.sources):
            if s.name in self._recursive:
                continue
            mj = columns[j]
            m = raw[s.name]
            v = self._check_mass(s, m, shape, "evaluate()")
            # read only the dropped frames' m(Ω), not the whole array again
            if not np.all(v[np.nonzero(mj) + (-1,)] == 1.0):
                v = mask_values(v, mj)  # the source ignored its mask: dropped frames are vacuous anyway
            own[s.name] = v
            vals[f"discount:{s.name}"] = self._discounted(s.name, v)
        if initial is not None:
            if not isinstance(initial, Mass) or initial.frame != self.frame or initial.batch_shape != lead:
                raise ValueError(f"The 'initial' parameter of Fusion.run must be a Mass on {self.frame!r} with "
                                 f"batch shape {lead}. Got {initial!r}.")
        # nodes that do not depend on a recursive source run in batch
        downstream: set[str] = set()
        for r in self._recursive:
            downstream |= nx.descendants(self._graph, r) | {r}
        names = self._names
        # time blocks of about _BLOCK values keep the temporaries in cache
        block = max(64, _BLOCK // max(1, int(np.prod(lead, dtype=int))))
        if self._recursive and not _recursion.fast_recursion(self):
            for node in self._order:
                if node not in downstream:
                    vals[node] = self._combine(node, vals)[0]
            alpha = _recursion.scan_reliability(self)
            if alpha is not None:
                fused = _recursion.run_scan(self, vals, own, mask, initial, alpha)
            else:
                fused = _recursion.run_loop(self, vals, own, mask, L, int(offset), lead, T, initial)
            conflict = self._conflict([vals[f"discount:{s}"] for s in names], {})
            sources: Mapping[str, Mass] = {s: _wrap(self.frame, own[s]) for s in names}
        elif not self._recursive:
            fused = np.empty(shape + (size,))
            conflict = np.empty(shape)
            for c0 in range(0, T, block):
                c1 = min(T, c0 + block)
                sl = {k: v[..., c0:c1, :] for k, v in vals.items()}
                Ks: dict[str, Any] = {}
                for node in self._order:
                    sl[node], Ks[node] = self._combine(node, sl, "Fusion.run", c0)
                fused[..., c0:c1, :] = sl[self._output]
                conflict[..., c0:c1] = self._conflict([sl[f"discount:{s}"] for s in names], Ks)
            sources = {s: _wrap(self.frame, own[s]) for s in names}
        else:
            fused, conflict, sources = _recursion.run_fast(self, vals, own, mask, lead, T, initial, downstream,
                                                           block)
        return Trace._of_run(mask, self.frame, names, _wrap(self.frame, fused), conflict, sources, None, None,
                             self.conflict_threshold, self.decision, L)

    def _run_sparse_recursion(self, own: dict[str, SparseMass], columns: np.ndarray, lead: tuple[int, ...],
                              T: int, L: np.ndarray | None, offset: int, initial: Any
                              ) -> tuple[SparseMass, np.ndarray]:
        """The sparse engine with a recursion: one frame at a time, as :meth:`step` does; the
        recursive sources' outputs join ``own`` (batch ``(*lead, T)``)."""
        prev = None if initial is None else (initial if isinstance(initial, SparseMass)
                                             else SparseMass.from_dense(initial))
        ax = len(lead)
        fused_t, k_t = [], []
        rec: dict[str, list[SparseMass]] = {r: [] for r in self._recursive}
        for t in range(T):
            at = (Ellipsis, t)
            frame_own = {n: m[at] for n, m in own.items()}
            state = FusionState(t=int(offset) + t, lengths=L, previous=prev, offset=0, batch_shape=lead)
            for j, s in enumerate(self.sources):
                if s.name in rec:
                    d = columns[j][at]
                    m = self._check_sparse(s, s.step(None, dropped=d, state=state), lead, "step()", d)
                    frame_own[s.name] = m
                    rec[s.name].append(m)
            f, k = self._fuse_sparse(frame_own, f"Fusion.run, frame {t}", None)
            fused_t.append(f)
            k_t.append(np.asarray(k))
            prev = f
        own.update({r: SparseMass.stack(v, axis=ax) for r, v in rec.items()})
        return SparseMass.stack(fused_t, axis=ax), np.stack(k_t, axis=-1)

    def _run_sparse(self, raw: Mapping[str, Any], mask: np.ndarray, columns: np.ndarray, shape: tuple[int, ...],
                    lead: tuple[int, ...], L: np.ndarray | None, initial: Any, offset: int = 0) -> Trace:
        """:meth:`run` on sparse masses (some source returned a :class:`SparseMass`): the sparse engine."""
        if initial is not None and (not isinstance(initial, (Mass, SparseMass)) or initial.frame != self.frame
                                    or initial.batch_shape != lead):
            raise ValueError(f"The 'initial' parameter of Fusion.run must be a mass on {_frame_label(self.frame)} "
                             f"with batch shape {lead}. Got {initial!r}.")
        own = {s.name: self._check_sparse(s, raw[s.name], shape, "evaluate()", columns[j])
               for j, s in enumerate(self.sources) if s.name in raw}
        if self._recursive:
            fused, conflict = self._run_sparse_recursion(own, columns, lead, shape[-1], L, offset, initial)
        else:
            fused, conflict = self._fuse_sparse(own, "Fusion.run", 0)
        names = self._names
        return Trace._of_run(mask, self.frame, names, fused, conflict, {s: own[s] for s in names}, None, None,
                             self.conflict_threshold, self.decision, L)

    # -- streaming -----------------------------------------------------------------
    def reset(self, lead: tuple[int, ...] = (), lengths: Any = None, *, offset: int = 0,
              initial: Mass | None = None) -> None:
        """Start a stream: reset every source; the next :meth:`step` is frame ``offset``.

        Parameters
        ----------
        lead : tuple of int
            Lead batch shape of the frames to come.
        lengths : array of int, shape ``lead``, optional
            Segment lengths (frames at or past them are dropped for all sources).
        offset : int
            Index of the next frame.
        initial : Mass, optional
            The fused mass before the next frame (batch ``lead``).

        Raises
        ------
        ValueError
            If a source cannot stream (it names the source).
        """
        not_streaming = [s.name for s in self.sources if not s.streaming]
        if not_streaming:
            raise ValueError(f"Fusion.reset: the sources {not_streaming!r} are not streaming (streaming=False); "
                             "use Fusion.run for them.")
        lead = tuple(int(x) for x in lead)
        for s in self.sources:
            s.reset(lead)
        self._stream = {"lead": lead, "t": int(offset), "previous": initial,
                        "lengths": None if lengths is None else self._lengths(lengths, lead, 0)}

    def step(self, inputs: Mapping[str, Any] | None = None, dropped: Any = None) -> FrameResult:
        """Fuse one frame.

        Parameters
        ----------
        inputs : mapping of str to array
            ``inputs[name]`` of shape ``(*lead, C)`` for every source that takes input.
        dropped : bool array ``(n_sources,)`` or ``lead + (n_sources,)``, or mapping name -> bool, optional
            True = that source is missing at this frame.

        Returns
        -------
        FrameResult
        """
        if self._stream is None:
            raise RuntimeError("Fusion.step: call Fusion.reset(lead, lengths) first to start a stream.")
        st = self._stream
        lead, t, L = st["lead"], st["t"], st["lengths"]
        inputs = {} if inputs is None else inputs
        n_src = len(self._names)
        if dropped is None:
            d = np.zeros(lead + (n_src,), dtype=bool)
        elif isinstance(dropped, np.ndarray) and dropped.dtype == bool and dropped.shape == lead + (n_src,):
            d = dropped
        else:
            d = dropout_mask({k: np.asarray(v)[..., None] for k, v in dropped.items()}
                             if isinstance(dropped, Mapping) else np.asarray(dropped)[..., None, :],
                             1, self._names, lead)[..., 0, :]
        if L is not None:
            d = d | (t >= L)[..., None]
        state = FusionState(t=t, lengths=L, previous=st["previous"], offset=0, batch_shape=lead)
        own: dict[str, np.ndarray] = {}
        vals: dict[str, np.ndarray] = {}
        raw = []
        for j, (s, name, key, takes_input) in enumerate(self._plan):
            x = None
            if takes_input:
                if name not in inputs:
                    raise ValueError(f"Fusion.step: the source {name!r} needs an input x_t of shape (*lead, C).")
                x = np.asarray(inputs[name])
            raw.append(s.step(x, dropped=d[..., j], state=state))
        if any(isinstance(m, SparseMass) for m in raw):
            return self._step_sparse(raw, d, lead, t)
        for j, (s, name, key, takes_input) in enumerate(self._plan):
            dj = d[..., j]
            v = self._check_mass(s, raw[j], lead, "step()")
            if dj.any():
                v = mask_values(v, dj)
            own[name] = v
            vals[key] = self._discounted(name, v)
        Ks: dict[str, Any] = {}
        for n in self._order:
            vals[n], Ks[n] = self._combine(n, vals, f"Fusion.step, frame {t}", None)
        fused = _wrap(self.frame, vals[self._output])
        conflict = self._conflict([vals[k] for _, _, k, _ in self._plan], Ks)
        st["previous"] = fused
        st["t"] = t + 1
        return FrameResult(t, fused, conflict, own, ~d, decide(fused, self.decision),
                           conflict > self.conflict_threshold)

    def _step_sparse(self, raw: Sequence[Any], d: np.ndarray, lead: tuple[int, ...], t: int) -> FrameResult:
        """:meth:`step` on sparse masses (some source returned a :class:`SparseMass`)."""
        st = self._stream
        own = {name: self._check_sparse(s, raw[j], lead, "step()", d[..., j])
               for j, (s, name, _, _) in enumerate(self._plan)}
        fused, conflict = self._fuse_sparse(own, f"Fusion.step, frame {t}", None)
        st["previous"] = fused
        st["t"] = t + 1
        return FrameResult(t, fused, conflict, own, ~d, decide(fused, self.decision),
                           conflict > self.conflict_threshold)

    def run_streaming(self, inputs: Mapping[str, Any], dropout: Any = None, lengths: Any = None, *,
                      n_frames: int | None = None, offset: int = 0, initial: Mass | None = None,
                      seed: int | None = None) -> Trace:
        """:meth:`run`, computed by :meth:`reset` and one :meth:`step` per frame (same arguments)."""
        lead, T, arrays = self._shape(inputs, n_frames, lengths)
        mask = dropout_mask(dropout, T, self._names, lead, seed=seed)
        self.reset(lead, lengths, offset=offset, initial=initial)
        results = []
        for t in range(T):
            x_t = {}
            for s in self.sources:
                if s.name in arrays:
                    k = int(s.event_ndim)
                    x = arrays[s.name]
                    x_t[s.name] = x[(Ellipsis, t) + (slice(None),) * k]
            results.append(self.step(x_t, dropped=mask[..., t, :]))
        L = None if lengths is None else self._lengths(lengths, lead, T)
        return Trace.from_frames(results, self.frame, self._names, self.conflict_threshold, self.decision, L)
