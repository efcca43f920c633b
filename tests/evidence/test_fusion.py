"""Fusion: batch = streaming, masked = left out, the vectorised recursion = a plain loop, files."""

from __future__ import annotations

import sys

import numpy as np
import pytest

import evidence as ev
from context.recursion import TemporalRecursion
from context.task_progress import TaskProgress
from evidence._recursion import fast_recursion, scan_reliability
from evidence.dropout import DropoutSchedule
from evidence.fusion import Fusion, Trace
from evidence.sources import ConstantSource, EvidenceSource, FunctionSource, FusionState

F = ev.Frame(["operating", "requesting"])
LEADS = [(), (3,), (2, 3)]


def bayes(p: np.ndarray) -> np.ndarray:
    """p(requesting) in channel 0 -> Bayesian masses (dogmatic, as the paper's softmax)."""
    p = p[..., 0]
    return np.stack([0 * p, 1 - p, p, 0 * p], axis=-1)


def support(p: np.ndarray) -> np.ndarray:
    """A simple support function: 0.8 p on {requesting}, the rest on Ω."""
    p = p[..., 0]
    return np.stack([0 * p, 0 * p, 0.8 * p, 1 - 0.8 * p], axis=-1)


def mixed(p: np.ndarray) -> np.ndarray:
    """Mass on both singletons and Ω."""
    p = p[..., 0]
    return np.stack([0 * p, 0.6 * (1 - p), 0.6 * p, 0.4 + 0 * p], axis=-1)


def sensors() -> list[FunctionSource]:
    return [FunctionSource("epoc", F, bayes), FunctionSource("kinect", F, support),
            FunctionSource("myo", F, mixed)]


def inputs(lead: tuple[int, ...], T: int, seed: int = 0) -> dict[str, np.ndarray]:
    rng = np.random.default_rng(seed)
    return {n: rng.uniform(0.05, 0.95, size=lead + (T, 1)) for n in ("epoc", "kinect", "myo")}


class NoFastRecursion(TemporalRecursion):
    """A recursion that hides ``passthrough`` and ``previous_reliability``, so that fusion loops over time."""

    @property
    def passthrough(self) -> bool:
        return False

    @property
    def previous_reliability(self):
        return None


def oracle(srcs: list, xs: dict, mask: np.ndarray, lengths: np.ndarray | None, T: int) -> np.ndarray:
    """A plain per-frame loop with ev.combine over the present masses (one lead position)."""
    prev = None
    out = []
    for t in range(T):
        ms = []
        for j, s in enumerate(srcs):
            if mask[t, j] or (lengths is not None and t >= lengths):
                continue
            if getattr(s, "recursive", False):
                if prev is not None:
                    ms.append(prev.discount(s.reliability))
            elif s.needs_input:
                ms.append(s.evaluate(xs[s.name][t:t + 1])[0])
            else:
                ms.append(s.evaluate(None, state=FusionState(lengths=lengths, batch_shape=(T,)))[t])
        cur = ev.combine(ms) if len(ms) > 1 else (ms[0] if ms else ev.Mass.vacuous(F))
        out.append(cur.values)
        prev = cur
    return np.array(out)


# -- batch = streaming -----------------------------------------------------------------------
CONFIGS = {
    "sensors": lambda: (sensors(), {}),
    "paper": lambda: (sensors() + [TaskProgress(), TemporalRecursion()], {}),
    "discounted": lambda: (sensors() + [TaskProgress(), TemporalRecursion(reliability=0.7)],
                           {"discount": {"kinect": 0.9}}),
    "two_rules": lambda: (sensors() + [TaskProgress(), TemporalRecursion()],
                          {"topology": {"sensors": ("dempster", ["epoc", "kinect", "myo"]),
                                        "out": ("yager", ["sensors", "context", "previous"])}}),
    "context_after": lambda: (sensors() + [TaskProgress(), TemporalRecursion()],
                              {"topology": {"s": ("dempster", ["epoc", "kinect", "myo", "previous"]),
                                            "out": ("pcr6", ["s", "context"])}}),
}


@pytest.mark.parametrize("lead", LEADS)
@pytest.mark.parametrize("config", sorted(CONFIGS))
def test_batch_equals_streaming(config, lead):
    srcs, kw = CONFIGS[config]()
    T = 12
    fusion = Fusion(F, srcs, **kw)
    rng = np.random.default_rng(1)
    mask = rng.random(lead + (T, len(srcs))) < 0.25
    lengths = rng.integers(6, T + 1, size=lead)
    xs = inputs(lead, T)
    batch = fusion.run(xs, dropout=mask, lengths=lengths)
    stream = fusion.run_streaming(xs, dropout=mask, lengths=lengths)
    assert batch.batch_shape == lead + (T,)
    assert batch.allclose(stream, rtol=1e-12, atol=1e-13)
    # decisions are labels: equal as long as no frame is a near-tie; these inputs keep every
    # |m(b) - m(a)| and 1 - m(Ω) above 5e-3, far beyond the 1e-13 the two runs may differ by
    np.testing.assert_array_equal(batch.decision, stream.decision)


@pytest.mark.parametrize("recursion", [TemporalRecursion(), TemporalRecursion(reliability=0.6)])
def test_recursion_equals_plain_loop_oracle(recursion):
    T = 25
    srcs = sensors() + [TaskProgress(), recursion]
    xs = inputs((), T, seed=3)
    mask = np.random.default_rng(4).random((T, 5)) < 0.3
    trace = Fusion(F, srcs).run(xs, dropout=mask, lengths=np.array(20))
    np.testing.assert_allclose(trace.fused.values, oracle(srcs, xs, mask, 20, T), rtol=1e-12, atol=1e-14)


def test_vectorised_recursion_equals_loop_over_long_run():
    T = 400
    xs = inputs((2,), T, seed=5)
    mask = DropoutSchedule.bursts(None, 0.2, 6, seed=1).mask(T, ["epoc", "kinect", "myo", "context", "previous"], (2,))
    fast = Fusion(F, sensors() + [TaskProgress(expected_length=40), TemporalRecursion()])
    slow = Fusion(F, sensors() + [TaskProgress(expected_length=40), NoFastRecursion()])
    assert fast_recursion(fast) and not fast_recursion(slow)
    a, b = fast.run(xs, dropout=mask), slow.run(xs, dropout=mask)
    np.testing.assert_allclose(a.fused.values, b.fused.values, rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(a.conflict, b.conflict, rtol=1e-9, atol=1e-12)


@pytest.mark.parametrize("reliability", [1.0, 0.8])
def test_chunks_with_offset_and_initial_equal_one_run(reliability):
    T, cut = 30, 13
    srcs = sensors() + [TaskProgress(expected_length=20), TemporalRecursion(reliability=reliability)]
    fusion = Fusion(F, srcs)
    xs = inputs((2,), T)
    mask = np.random.default_rng(2).random((2, T, 5)) < 0.2
    whole = fusion.run(xs, dropout=mask)
    first = fusion.run({k: v[:, :cut] for k, v in xs.items()}, dropout=mask[:, :cut])
    second = fusion.run({k: v[:, cut:] for k, v in xs.items()}, dropout=mask[:, cut:], offset=cut,
                        initial=first.fused[:, -1])
    np.testing.assert_allclose(np.concatenate([first.fused.values, second.fused.values], axis=1),
                               whole.fused.values, rtol=1e-12, atol=1e-14)


# -- dropout ---------------------------------------------------------------------------------
@pytest.mark.parametrize("lead", LEADS)
@pytest.mark.parametrize("dropped", ["kinect", "context", "previous"])
def test_masking_a_source_equals_leaving_it_out(dropped, lead):
    T = 10
    srcs = sensors() + [TaskProgress(), TemporalRecursion()]
    names = [s.name for s in srcs]
    mask = np.zeros(lead + (T, len(srcs)), dtype=bool)
    mask[..., names.index(dropped)] = True
    xs = inputs(lead, T)
    lengths = np.full(lead, T)
    masked = Fusion(F, srcs).run(xs, dropout=mask, lengths=lengths)
    kept = [s for s in srcs if s.name != dropped]
    left_out = Fusion(F, kept).run({k: v for k, v in xs.items() if k != dropped}, lengths=lengths)
    np.testing.assert_allclose(masked.fused.values, left_out.fused.values, rtol=1e-12, atol=1e-14)
    np.testing.assert_allclose(masked.conflict, left_out.conflict, rtol=1e-12, atol=1e-14)
    assert not masked.present[..., names.index(dropped)].any()
    assert np.all(masked.sources[dropped].values[..., -1] == 1.0)


@pytest.mark.parametrize("lead", LEADS)
def test_all_sources_dropped_gives_vacuous_and_zero_conflict(lead):
    T = 6
    srcs = sensors() + [TaskProgress(), TemporalRecursion()]
    mask = np.zeros(lead + (T, 5), dtype=bool)
    mask[..., 2:4, :] = True
    trace = Fusion(F, srcs).run(inputs(lead, T), dropout=mask, lengths=np.full(lead, T))
    vac = trace.fused.values[..., 2:4, :]
    np.testing.assert_array_equal(vac, np.broadcast_to([0.0, 0.0, 0.0, 1.0], vac.shape))
    np.testing.assert_array_equal(trace.conflict[..., 2:4], 0.0)
    np.testing.assert_array_equal(trace.decision[..., 2:4], -1)
    assert np.all(trace.decision[..., :2] >= 0)


def test_padding_past_lengths_is_dropped_for_every_source():
    T = 8
    trace = Fusion(F, sensors() + [TaskProgress()]).run(inputs((2,), T), lengths=np.array([8, 5]))
    assert trace.present[0].all() and trace.present[1, :5].all() and not trace.present[1, 5:].any()
    np.testing.assert_array_equal(trace.fused.values[1, 5:], np.tile([0, 0, 0, 1.0], (3, 1)))


def test_schedule_dropout_is_reproducible_from_seed():
    T = 50
    fusion = Fusion(F, sensors())
    sched = DropoutSchedule.bursts("myo", 0.3, 4)
    a = fusion.run(inputs((), T), dropout=sched, seed=7)
    b = fusion.run(inputs((), T), dropout=sched, seed=7)
    np.testing.assert_array_equal(a.present, b.present)
    assert a.present[:, :2].all() and not a.present[:, 2].all()


# -- hand-computed values ----------------------------------------------------------------------
def test_two_constant_sources_hand_computed():
    a = ConstantSource("a", F, {"requesting": 0.6, ("operating", "requesting"): 0.4})
    b = ConstantSource("b", F, {"operating": 0.5, ("operating", "requesting"): 0.5})
    trace = Fusion(F, [a, b], conflict_threshold=0.25).run({}, n_frames=2)
    # K = 0.6 * 0.5 = 0.3; m(r) = 0.3/0.7, m(o) = 0.2/0.7, m(Ω) = 0.2/0.7
    np.testing.assert_allclose(trace.conflict, [0.3, 0.3])
    np.testing.assert_allclose(trace.fused.values[0], [0, 0.2 / 0.7, 0.3 / 0.7, 0.2 / 0.7])
    np.testing.assert_allclose(trace.belief("requesting"), [0.3 / 0.7] * 2)
    np.testing.assert_allclose(trace.plausibility("operating"), [0.4 / 0.7] * 2)
    np.testing.assert_allclose(trace.belief()[0], [0.2 / 0.7, 0.3 / 0.7])
    np.testing.assert_allclose(trace.plausibility()[0], [0.4 / 0.7, 0.5 / 0.7])
    assert trace.high_conflict.all()
    np.testing.assert_array_equal(trace.decision, [1, 1])
    assert trace.sources["a"].values[0, 2] == 0.6


def test_paper_recursion_accumulates_evidence():
    # two agreeing Bayesian frames: fused_1 = normalised product of the three masses
    src = FunctionSource("s", F, bayes)
    trace = Fusion(F, [src, TemporalRecursion()]).run({"s": np.array([[0.7], [0.7]])})
    p = 0.7 * 0.7 / (0.7 * 0.7 + 0.3 * 0.3)
    np.testing.assert_allclose(trace.belief("requesting"), [0.7, p])
    np.testing.assert_allclose(trace.sources["previous"].values[1], [0, 0.3, 0.7, 0])


def test_total_conflict_raises_naming_sources():
    a = ConstantSource("a", F, {"requesting": 1.0})
    b = ConstantSource("b", F, {"operating": 1.0})
    with pytest.raises(ev.TotalConflictError, match="a, b"):
        Fusion(F, [a, b]).run({}, n_frames=3)
    rec = Fusion(F, [a, b, TemporalRecursion()])
    with pytest.raises(ev.TotalConflictError) as info:
        rec.run({}, n_frames=3)
    assert info.value.positions[0] == (0,)


# -- topology -----------------------------------------------------------------------------------
def test_graph_is_inspectable_and_drawable(tmp_path):
    fusion = Fusion(F, sensors() + [TaskProgress()], discount={"myo": 0.8},
                    topology={"sensors": ("dempster", ["epoc", "kinect", "myo"]),
                              "fused": ("yager", ["sensors", "context"])})
    g = fusion.graph
    assert g.nodes["discount:myo"]["reliability"] == 0.8
    assert set(g.predecessors("sensors")) == {"discount:epoc", "discount:kinect", "discount:myo"}
    assert set(g.predecessors("fused")) == {"sensors", "discount:context"}
    assert fusion.output == "fused"
    assert repr(fusion) == ("Fusion(sensors=dempster(epoc, kinect, myo), fused=yager(sensors, context), "
                            "discount={'myo': 0.8})")
    png = fusion.draw(tmp_path / "topology.png")
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    # the graph round-trips as a topology
    again = Fusion(F, sensors() + [TaskProgress()], topology=g, discount={"myo": 0.8})
    assert repr(again) == repr(fusion)


def test_discount_node_is_applied():
    xs = inputs((), 5)
    a = Fusion(F, sensors(), discount={"epoc": 0.5}).run(xs)
    epoc = FunctionSource("epoc", F, bayes).evaluate(xs["epoc"]).discount(0.5)
    b = Fusion(F, [ConstantSource("dummy", F, [0, 0, 0, 1.0])] + sensors()[1:]).run({k: xs[k] for k in ("kinect", "myo")})
    expected = ev.combine([epoc, b.fused])
    np.testing.assert_allclose(a.fused.values, expected.values, rtol=1e-12)


@pytest.mark.parametrize("topology, match", [
    ({"n": ("dempster", ["epoc", "nope"])}, "neither a source"),
    ({"n": ("dempster", ["epoc", "kinect"]), "m": ("dempster", ["epoc", "myo"])}, "feeds both"),
    ({"n": ("dempster", ["epoc", "kinect"])}, "feed no combination node"),
    ({"n": ("magic", ["epoc", "kinect", "myo"])}, "unknown rule 'magic'"),
    ({"a": ("dempster", ["epoc", "b"]), "b": ("dempster", ["kinect", "myo", "a"])}, "acyclic"),
    ({"a": ("dempster", ["epoc"]), "b": ("dempster", ["kinect", "myo"])}, "exactly one output"),
    ({"epoc": ("dempster", ["epoc", "kinect", "myo"])}, "clashes"),
])
def test_bad_topologies_are_refused(topology, match):
    with pytest.raises(ValueError, match=match):
        Fusion(F, sensors(), topology=topology)


def test_construction_errors_name_the_problem():
    with pytest.raises(ev.FrameMismatchError, match="'x' is on Frame"):
        Fusion(F, [ConstantSource("x", ev.Frame(["a", "b"]), [0, 0.5, 0.5, 0])])
    with pytest.raises(ValueError, match="distinct names"):
        Fusion(F, [ConstantSource("x", F, [0, 0, 0, 1.0])] * 2)
    with pytest.raises(ValueError, match="'rule' parameter of Fusion"):
        Fusion(F, sensors(), rule="dempstr")
    with pytest.raises(ValueError, match="names 'nope'"):
        Fusion(F, sensors(), discount={"nope": 0.5})
    with pytest.raises(ValueError, match="reliability of source 'myo'"):
        Fusion(F, sensors(), discount={"myo": 1.5})


class Reads(EvidenceSource):
    """A source that records every attribute the evidence package reads from it."""

    streaming = True

    def __init__(self, name, frame, inner):
        self.name, self.frame, self.inner = name, frame, inner

    def __getattribute__(self, attr):
        caller = sys._getframe(1).f_globals.get("__name__", "")
        if caller.startswith("evidence") and not attr.startswith("__"):
            object.__getattribute__(self, "__dict__").setdefault("_read", set()).add(attr)
        return object.__getattribute__(self, attr)

    def evaluate(self, x, *, mask=None, state=None):
        return self.inner.evaluate(x, mask=mask, state=state)

    def reset(self, lead=()):
        self.inner.reset(lead)

    def step(self, x_t, *, dropped=False, state=None):
        return self.inner.step(x_t, dropped=dropped, state=state)


class ReadsRecursion(Reads):
    recursive = True
    needs_input = False
    needs_state = True

    @property
    def passthrough(self):
        return self.inner.passthrough

    @property
    def previous_reliability(self):
        return self.inner.previous_reliability


@pytest.mark.parametrize("reliability", [1.0, 0.8])
def test_fusion_reads_only_the_declared_attributes_of_a_source(reliability):
    """The whole contract is on EvidenceSource: the engine reads nothing that ATTRIBUTES does not name."""
    from evidence.sources import ATTRIBUTES
    srcs = [Reads(s.name, F, s) for s in sensors()] + [
        Reads("context", F, TaskProgress(expected_length=10)),
        ReadsRecursion("previous", F, TemporalRecursion(reliability=reliability))]
    srcs[3].needs_input = False
    srcs[3].needs_state = True
    for looped in (False, True):
        srcs[-1].inner = (NoFastRecursion if looped else TemporalRecursion)(reliability=reliability)
        fusion = Fusion(F, srcs)
        xs = inputs((2,), 5)
        fusion.run(xs)
        fusion.run_streaming(xs)
    methods = {"evaluate", "step", "reset"}
    for s in srcs:
        read = s.__dict__["_read"] - methods
        assert read <= set(ATTRIBUTES), (s.name, sorted(read - set(ATTRIBUTES)))


def test_fusion_refuses_an_object_without_the_contract_naming_what_it_lacks():
    class Duck:
        name, frame = "duck", F

        def evaluate(self, x, *, mask=None, state=None):  # pragma: no cover - never run
            raise AssertionError

    with pytest.raises(TypeError, match="lacks streaming, learned, .*previous_reliability .*subclass "
                                        "evidence.EvidenceSource"):
        Fusion(F, [Duck()])
    with pytest.raises(TypeError, match="lacks name, frame, .*evaluate"):
        Fusion(F, [object()])


def test_run_errors_name_the_input():
    fusion = Fusion(F, sensors())
    xs = inputs((), 4)
    with pytest.raises(ValueError, match="'myo' needs an input"):
        fusion.run({k: v for k, v in xs.items() if k != "myo"})
    with pytest.raises(ValueError, match="inputs\\['myo'\\] has batch"):
        fusion.run({**xs, "myo": xs["myo"][:3]})
    with pytest.raises(ValueError, match="not sources"):
        fusion.run({**xs, "eeg": xs["myo"]})
    with pytest.raises(ValueError, match="mask must have shape"):
        fusion.run(xs, dropout=np.zeros((4, 2), dtype=bool))
    with pytest.raises(RuntimeError, match="reset"):
        Fusion(F, sensors()).step({})


# -- files --------------------------------------------------------------------------------------
@pytest.mark.parametrize("suffix", [".npz", ".csv"])
@pytest.mark.parametrize("lead", [(), (2,)])
def test_trace_save_load_round_trip(tmp_path, suffix, lead):
    T = 7
    srcs = sensors() + [TaskProgress(), TemporalRecursion()]
    mask = np.random.default_rng(0).random(lead + (T, 5)) < 0.3
    trace = Fusion(F, srcs, conflict_threshold=0.3).run(inputs(lead, T), dropout=mask, lengths=np.full(lead, 6))
    path = trace.save(tmp_path / f"trace{suffix}")
    back = Trace.load(path)
    # exact: a round trip through the file (.npz binary, .csv written with 17 significant digits)
    assert back.source_names == trace.source_names and back.frame == trace.frame
    np.testing.assert_array_equal(back.fused.values, trace.fused.values)
    np.testing.assert_array_equal(back.conflict, trace.conflict)
    np.testing.assert_array_equal(back.present, trace.present)
    np.testing.assert_array_equal(back.decision, trace.decision)
    np.testing.assert_array_equal(back.high_conflict, trace.high_conflict)
    for s in trace.source_names:
        np.testing.assert_array_equal(back.sources[s].values, trace.sources[s].values)
    np.testing.assert_array_equal(back.lengths, trace.lengths)
    assert not list(tmp_path.glob("*.tmp"))


def test_csv_is_readable_and_load_refuses_other_files(tmp_path):
    trace = Fusion(F, sensors()).run(inputs((), 3))
    text = trace.save(tmp_path / "t.csv").read_text(encoding="utf-8")
    header = text.splitlines()[1]
    assert header.startswith("t,present:epoc,present:kinect,present:myo,conflict,high_conflict,decision,fused:∅")
    assert "fused:{requesting}" in header and "myo:Ω" in header
    bad = tmp_path / "bad.csv"
    bad.write_text("a,b\n1,2\n", encoding="utf-8")
    with pytest.raises(ValueError, match="not an earlyturn trace"):
        Trace.load(bad)
    with pytest.raises(ValueError, match="must end in .npz or .csv"):
        trace.save(tmp_path / "t.json")


def test_streaming_step_result():
    fusion = Fusion(F, sensors() + [TemporalRecursion()])
    fusion.reset(())
    r0 = fusion.step({"epoc": np.array([0.9]), "kinect": np.array([0.5]), "myo": np.array([0.5])},
                     dropped={"kinect": True})
    assert r0.t == 0 and r0.present.tolist() == [True, False, True, True]
    r1 = fusion.step({"epoc": np.array([0.9]), "kinect": np.array([0.5]), "myo": np.array([0.5])})
    assert r1.t == 1
    assert float(r1.fused.belief("requesting")) > float(r0.fused.belief("requesting"))
    assert "FrameResult(t=1" in repr(r1)


@pytest.mark.parametrize("lead", [(), (2,)])
def test_time_blocks_carry_the_recursion_exactly(monkeypatch, lead):
    import evidence.fusion as fusion_module
    T = 90
    srcs = sensors() + [TaskProgress(expected_length=30), TemporalRecursion()]
    xs = inputs(lead, T, seed=8)
    mask = np.random.default_rng(9).random(lead + (T, 5)) < 0.15
    mask[..., 40:47, 4] = True  # a burst of lost recursion straddling a block edge
    whole = Fusion(F, srcs).run(xs, dropout=mask)
    monkeypatch.setattr(fusion_module, "_BLOCK", 7 * max(1, int(np.prod(lead))))
    blocked = Fusion(F, srcs).run(xs, dropout=mask)
    looped = Fusion(F, srcs[:-1] + [NoFastRecursion()]).run(xs, dropout=mask)
    assert blocked.allclose(whole, rtol=1e-12, atol=1e-13)
    assert blocked.allclose(looped, rtol=1e-10, atol=1e-12)


class IgnoresMask(FunctionSource):
    """A sloppy source that returns its opinion even for dropped frames."""

    def evaluate(self, x, *, mask=None, state=None):
        return super().evaluate(x)

    def step(self, x_t, *, dropped=False, state=None):
        return super().step(x_t)


def test_fusion_makes_dropped_frames_vacuous_even_if_the_source_does_not():
    T = 8
    xs = inputs((), T)
    mask = np.zeros((T, 3), dtype=bool)
    mask[2:5, 1] = True
    srcs = [FunctionSource("epoc", F, bayes), IgnoresMask("kinect", F, support), FunctionSource("myo", F, mixed)]
    for run in ("run", "run_streaming"):
        trace = getattr(Fusion(F, srcs), run)(xs, dropout=mask)
        np.testing.assert_array_equal(trace.sources["kinect"].values[2:5], np.tile([0, 0, 0, 1.0], (3, 1)))
        out = Fusion(F, [srcs[0], srcs[2]]).run({"epoc": xs["epoc"][2:5], "myo": xs["myo"][2:5]})
        np.testing.assert_allclose(trace.fused.values[2:5], out.fused.values, rtol=1e-12)


@pytest.mark.parametrize("config", sorted(CONFIGS))
def test_conflict_is_the_core_conflict_of_the_discounted_inputs(config):
    srcs, kw = CONFIGS[config]()
    T = 15
    mask = np.random.default_rng(3).random((2, T, len(srcs))) < 0.2
    trace = Fusion(F, srcs, **kw).run(inputs((2,), T), dropout=mask, lengths=np.array([15, 11]))
    disc = kw.get("discount", {})
    # a source's own mass already includes its own discount (the recursion's reliability)
    masses = [trace.sources[s].discount(disc.get(s, 1.0)) for s in trace.source_names]
    np.testing.assert_allclose(trace.conflict, ev.conflict(masses), rtol=1e-10, atol=1e-12)


@pytest.mark.parametrize("lead", [(), (2,)])
def test_recursion_on_a_three_hypothesis_frame(lead, monkeypatch):
    import evidence.fusion as fusion_module
    f3 = ev.Frame(["idle", "operating", "requesting"])
    rng = np.random.default_rng(12)
    T = 30

    def dirichlet_mass(x):
        v = np.abs(x[..., :8]) + 1e-3
        v[..., 0] = 0.0
        return v / v.sum(axis=-1, keepdims=True)

    srcs = [FunctionSource("a", f3, dirichlet_mass), FunctionSource("b", f3, dirichlet_mass),
            TemporalRecursion(frame=f3)]
    xs = {"a": rng.normal(size=lead + (T, 8)), "b": rng.normal(size=lead + (T, 8))}
    mask = rng.random(lead + (T, 3)) < 0.2
    monkeypatch.setattr(fusion_module, "_BLOCK", 8 * max(1, int(np.prod(lead))))
    fast = Fusion(f3, srcs).run(xs, dropout=mask)
    slow = Fusion(f3, srcs[:2] + [NoFastRecursion(frame=f3)]).run(xs, dropout=mask)
    assert fast.allclose(slow, rtol=1e-10, atol=1e-12)
    assert fast.allclose(Fusion(f3, srcs).run_streaming(xs, dropout=mask), rtol=1e-10, atol=1e-12)


@pytest.mark.parametrize("reliability, lead", [(0.95, ()), (0.5, (2,)), (0.999, ())])
def test_discounted_recursion_scan_equals_loop(reliability, lead):
    T = 600
    xs = inputs(lead, T, seed=21)
    mask = DropoutSchedule.bursts(None, 0.15, 5, seed=2).mask(T, ["epoc", "kinect", "myo", "context", "previous"], lead)
    scan = Fusion(F, sensors() + [TaskProgress(expected_length=50), TemporalRecursion(reliability=reliability)],
                  discount={"previous": 0.9})
    loop = Fusion(F, sensors() + [TaskProgress(expected_length=50), NoFastRecursion(reliability=reliability)],
                  discount={"previous": 0.9})
    assert scan_reliability(scan) == pytest.approx(0.9 * reliability) and scan_reliability(loop) is None
    a, b = scan.run(xs, dropout=mask), loop.run(xs, dropout=mask)
    assert a.allclose(b, rtol=1e-9, atol=1e-11)


@pytest.mark.parametrize("recursion", [TemporalRecursion(), TemporalRecursion(reliability=0.5)])
def test_empty_segment_in_a_batch_is_all_padding(recursion):
    srcs = sensors() + [TaskProgress(), recursion]
    xs = inputs((2,), 4)
    for run in ("run", "run_streaming"):
        trace = getattr(Fusion(F, srcs), run)(xs, lengths=np.array([0, 3]))
        np.testing.assert_array_equal(trace.decision[0], [-1, -1, -1, -1])
        assert not trace.present[0].any() and trace.present[1, :3].all()
        np.testing.assert_array_equal(trace.conflict[0], 0.0)
