"""evidence.Fusion on sparse masses: the same traces as on dense masses where both fit, large frames, clear refusals."""

from __future__ import annotations

import numpy as np
import pytest

import evidence as ev
from evidence.sources import EvidenceSource, as_mask


class TopClass(EvidenceSource):
    """A sparse source: ``x[..., 0]`` of support for class ``x[..., 1]`` (an index), ``x[..., 2]`` for it and the
    next class together, the rest on Ω. Optionally dense (``dense=True``: the same masses as ``Mass``)."""

    streaming = True

    def __init__(self, name, frame, dense=False):
        self.name = name
        self.frame = frame
        self.dense = dense

    def _mass(self, x, mask):
        x = np.asarray(x, dtype=np.float64)
        top = x[..., 1].astype(np.uint64)
        nxt = (top + np.uint64(1)) % np.uint64(len(self.frame))
        one = np.uint64(1)
        focal = np.stack([one << top, (one << top) | (one << nxt), np.full(top.shape, self.frame.full, np.uint64)],
                         axis=-1)
        vals = np.stack([x[..., 0], x[..., 2], 1 - x[..., 0] - x[..., 2]], axis=-1)
        if mask is not None:
            vals = np.where(mask[..., None], [0.0, 0.0, 1.0], vals)
        m = ev.SparseMass(self.frame, focal, vals)
        return m.to_dense() if self.dense else m

    def evaluate(self, x, *, mask=None, state=None):
        return self._mass(x, None if mask is None else as_mask(mask, np.shape(x)[:-1], self.name))

    def reset(self, lead=()):
        pass

    def step(self, x_t, *, dropped=False, state=None):
        return self._mass(x_t, as_mask(dropped, np.shape(x_t)[:-1], self.name))


def _inputs(rng, lead, T, n, names):
    out = {}
    for name in names:
        a = rng.uniform(0.05, 0.6, lead + (T,))
        b = rng.uniform(0.0, 0.3, lead + (T,))
        out[name] = np.stack([a, rng.integers(0, n, lead + (T,)), b], axis=-1)
    return out


TOPOLOGIES = [
    None,
    {"sensors": ("dempster", ["a", "b"]), "fused": ("yager", ["sensors", "c"])},
    {"u": ("disjunctive", ["a", "b"]), "fused": ("dempster", ["u", "c"])},
    {"fused": ("conjunctive", ["a", "b", "c"])},
    {"avg": ("average", ["a", "b"]), "fused": ("dempster", ["avg", "c"])},
]


@pytest.mark.parametrize("topology", TOPOLOGIES, ids=["dempster", "dempster+yager", "disjunctive", "conjunctive",
                                                       "average"])
@pytest.mark.parametrize("lead", [(), (3,)])
def test_sparse_fusion_equals_dense_fusion_where_both_fit(topology, lead):
    rng = np.random.default_rng(3)
    f = ev.Frame([f"c{i}" for i in range(5)])
    names = ["a", "b", "c"]
    x = _inputs(rng, lead, 12, len(f), names)
    dropout = rng.random(lead + (12, 3)) < 0.2
    dense = ev.Fusion(f, [TopClass(n, f, dense=True) for n in names], topology=topology, discount={"b": 0.8})
    sparse = ev.Fusion(f, [TopClass(n, f) for n in names], topology=topology, discount={"b": 0.8})
    td = dense.run(x, dropout=dropout)
    ts = sparse.run(x, dropout=dropout)
    assert isinstance(ts.fused, ev.SparseMass) and isinstance(td.fused, ev.Mass)
    assert ts.fused.allclose(td.fused, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(ts.conflict, td.conflict, rtol=1e-12, atol=1e-12)
    # decisions are labels from two routes (sparse and dense arithmetic, equal to ~1e-12): compare
    # them where the pignistic choice is clear; a near-tie (e.g. mass on a union of two classes)
    # may fall either way
    betp = np.sort(td.fused.pignistic(on_total_conflict="nan"), axis=-1)
    clear = (betp[..., -1] - betp[..., -2] > 1e-9) | (td.decision == -1)
    np.testing.assert_array_equal(ts.decision[clear], td.decision[clear])
    assert clear.mean() > 0.5
    np.testing.assert_array_equal(ts.present, td.present)
    np.testing.assert_allclose(ts.belief("c1"), td.belief("c1"), rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(ts.plausibility(), td.plausibility(), rtol=1e-12, atol=1e-12)
    assert ts.allclose(td) and td.allclose(ts)
    stream = sparse.run_streaming(x, dropout=dropout)
    assert isinstance(stream.fused, ev.SparseMass) and stream.allclose(ts, rtol=1e-12, atol=1e-12)
    assert stream.sources["a"].allclose(ts.sources["a"])


def test_one_sparse_source_puts_the_whole_fusion_on_the_sparse_engine():
    rng = np.random.default_rng(4)
    f = ev.Frame([f"c{i}" for i in range(4)])
    x = _inputs(rng, (), 20, len(f), ["a", "b"])
    mixed = ev.Fusion(f, [TopClass("a", f), TopClass("b", f, dense=True)])
    dense = ev.Fusion(f, [TopClass("a", f, dense=True), TopClass("b", f, dense=True)])
    tm, td = mixed.run(x), dense.run(x)
    assert isinstance(tm.fused, ev.SparseMass) and tm.allclose(td, rtol=1e-12, atol=1e-12)
    mixed.reset(())
    r = mixed.step({k: v[0] for k, v in x.items()})
    assert isinstance(r.fused, ev.SparseMass) and isinstance(r.sources["a"], ev.SparseMass)
    assert isinstance(r.sources["b"], ev.SparseMass)   # the dense one, converted
    assert r.fused.allclose(td.fused[0], rtol=1e-12, atol=1e-12)


@pytest.mark.parametrize("n", [30, 64])
def test_fusion_on_frames_too_large_for_dense_masses(n):
    rng = np.random.default_rng(5)
    f = ev.Frame([f"class_{i}" for i in range(n)])
    names = ["a", "b", "c"]
    x = _inputs(rng, (2,), 15, n, names)
    fusion = ev.Fusion(f, [TopClass(k, f) for k in names], discount={"c": 0.9})
    trace = fusion.run(x, lengths=[15, 9])
    assert trace.batch_shape == (2, 15) and isinstance(trace.fused, ev.SparseMass)
    own = [trace.sources[k] for k in names]
    want_K = ev.conflict([own[0], own[1], own[2].discount(0.9)])
    np.testing.assert_allclose(trace.conflict, want_K, rtol=1e-12, atol=1e-15)
    assert trace.fused.allclose(ev.combine([own[0], own[1], own[2].discount(0.9)]), rtol=1e-12, atol=1e-15)
    # padding past a segment's length: every source dropped, the fused mass vacuous, K = 0, no decision
    assert np.all(trace.fused[1, 9:].mass(f) == 1.0) and np.all(trace.conflict[1, 9:] == 0)
    assert np.all(trace.decision[1, 9:] == -1) and np.all(trace.decision[0] >= 0)
    assert trace.allclose(fusion.run_streaming(x, lengths=[15, 9]), rtol=1e-12, atol=1e-12)
    p = trace.fused.pignistic()
    assert p.shape == (2, 15, n) and np.allclose(p.sum(axis=-1), 1.0)


def test_what_the_sparse_engine_cannot_do_is_refused_clearly(tmp_path):
    big = ev.Frame([f"h{i}" for i in range(40)])
    with pytest.raises(ValueError, match=r"node 'fused' uses the rule 'pcr6'.*40 hypotheses.*sparse masses take"):
        ev.Fusion(big, [TopClass("a", big), TopClass("b", big)], rule="pcr6")
    f65 = ev.Frame([f"h{i}" for i in range(65)])
    with pytest.raises(ev.InvalidFrameError, match=r"the frame has 65 hypotheses.*sparse one at 64"):
        ev.Fusion(f65, [TopClass("a", f65)])
    small = ev.Frame(["a", "b", "c"])
    x = {"a": _inputs(np.random.default_rng(0), (), 5, 3, ["a"])["a"]}
    trace = ev.Fusion(small, [TopClass("a", small)]).run(x)
    with pytest.raises(ValueError, match=r"Trace.save: this trace holds sparse masses.*save it as \.npz"):
        trace.save(tmp_path / "t.csv")
    assert not (tmp_path / "t.csv").exists()


@pytest.mark.parametrize("lead", [(), (2,)])
def test_a_sparse_trace_round_trips_through_npz(tmp_path, lead):
    big = ev.Frame([f"h{i}" for i in range(30)])
    fusion = ev.Fusion(big, [TopClass("a", big), TopClass("b", big)])
    x = _inputs(np.random.default_rng(1), lead, 7, 30, ["a", "b"])
    trace = fusion.run(x)
    assert isinstance(trace.fused, ev.SparseMass)
    back = ev.Trace.load(trace.save(tmp_path / "t.npz"))
    assert isinstance(back.fused, ev.SparseMass) and back.batch_shape == trace.batch_shape
    assert back.allclose(trace, rtol=0, atol=0)
    np.testing.assert_array_equal(back.fused.focal, trace.fused.focal)
    np.testing.assert_array_equal(back.decision, trace.decision)


def test_total_conflict_in_a_sparse_node_names_the_sources_and_the_frame():
    f = ev.Frame([f"h{i}" for i in range(30)])

    def source(name, cls):
        class Fixed(EvidenceSource):
            needs_input = False

            def __init__(self):
                self.name, self.frame = name, f

            def evaluate(self, x, *, mask=None, state=None):
                T = state.batch_shape
                return ev.SparseMass(f, np.full(T + (1,), 1 << cls, np.uint64), np.ones(T + (1,)))
        return Fixed()

    fusion = ev.Fusion(f, [source("emg", 1), source("eeg", 2)])
    with pytest.raises(ev.TotalConflictError, match=r"Fusion.run, node 'fused'.*between emg, eeg at \(\*lead, t\) = "
                                                    r"\(0,\), \(1,\)") as err:
        fusion.run({}, n_frames=2)
    assert err.value.sources == ("emg", "eeg")


def test_a_source_that_returns_the_wrong_thing_is_named():
    f = ev.Frame([f"h{i}" for i in range(30)])
    class Wrong(EvidenceSource):
        def __init__(self, name, what):
            self.name, self.frame, self.what = name, f, what

        def evaluate(self, x, *, mask=None, state=None):
            T = np.shape(x)[:-1]
            if self.what == "shape":
                return ev.SparseMass.vacuous(f, T[:-1])
            return ev.SparseMass.vacuous(ev.Frame([f"g{i}" for i in range(30)]), T)

    x = {"a": _inputs(np.random.default_rng(0), (), 4, 30, ["a"])["a"], "w": np.zeros((4, 1))}
    with pytest.raises(ev.InvalidMassError, match=r"source 'w'.evaluate\(\) must return batch shape \(4,\)"):
        ev.Fusion(f, [TopClass("a", f), Wrong("w", "shape")]).run(x)
    with pytest.raises(ev.FrameMismatchError, match=r"source 'w'.evaluate\(\) returned a mass on"):
        ev.Fusion(f, [TopClass("a", f), Wrong("w", "frame")]).run(x)


@pytest.mark.parametrize("lead", [(), (3,)])
@pytest.mark.parametrize("reliability", [1.0, 0.7])
def test_the_recursion_runs_on_sparse_masses_as_on_dense(lead, reliability):
    """A recursion (the previous fused mass, discounted) on the sparse engine: run = run_streaming,
    and on a frame small enough for both, the dense engine's result (its scan / closed form)."""
    from context.recursion import TemporalRecursion

    small = ev.Frame([f"h{i}" for i in range(6)])
    rng = np.random.default_rng(3)
    x = _inputs(rng, lead, 9, 6, ["a", "b"])
    drop = rng.random(lead + (9, 3)) < 0.2
    lengths = None if not lead else np.array([9, 6, 1])

    def fusion(dense):
        return ev.Fusion(small, [TopClass("a", small, dense=dense), TopClass("b", small, dense=dense),
                                 TemporalRecursion("prev", small, reliability=reliability)])
    sparse = fusion(False).run(x, dropout=drop, lengths=lengths)
    assert isinstance(sparse.fused, ev.SparseMass)
    assert sparse.allclose(fusion(False).run_streaming(x, dropout=drop, lengths=lengths), rtol=1e-12, atol=1e-12)
    dense = fusion(True).run(x, dropout=drop, lengths=lengths)
    assert isinstance(dense.fused, ev.Mass)
    np.testing.assert_allclose(sparse.fused.to_dense().values, dense.fused.values, rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(sparse.conflict, dense.conflict, rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(sparse.sources["prev"].to_dense().values, dense.sources["prev"].values,
                               rtol=1e-9, atol=1e-12)


def test_the_recursion_runs_on_a_frame_too_large_for_dense_masses():
    from context.recursion import TemporalRecursion

    big = ev.Frame([f"h{i}" for i in range(40)])
    x = _inputs(np.random.default_rng(4), (2,), 6, 40, ["a"])
    f = ev.Fusion(big, [TopClass("a", big), TemporalRecursion.with_half_life(3.0, "prev", big)])
    tr = f.run(x)
    assert isinstance(tr.fused, ev.SparseMass) and tr.batch_shape == (2, 6)
    assert tr.allclose(f.run_streaming(x), rtol=1e-12, atol=1e-12)
    # the recursion accumulates: the fused mass of frame 5 is not the source's alone
    alone = ev.Fusion(big, [TopClass("a", big)]).run(x)
    assert not tr.fused[:, 5].allclose(alone.fused[:, 5])
