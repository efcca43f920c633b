"""Fusion overhead, measured against the bare combination it performs (ratios, one script).

Two targets (issue 3):

1. Batch: the paper's fusion of 5 sources — 3 sensors, task-progress context,
   temporal recursion — over 100,000 frames costs at most 2x the bare
   ``ev.combine`` (+ ``ev.conflict``) calls over the same 5 masses. The cost
   compared is the fusion's own: ``Fusion.run`` less the sources' own
   ``evaluate()`` calls (timed the same way), because those are the same
   whether one fuses by hand or with the engine, and with real sources (LSTMs)
   they are orders of magnitude larger than either. The gross figure is
   printed too.
2. Streaming: one ``Fusion.step`` adds at most 100 us per frame over the
   sources' own ``step`` work.

The sensors are precomputed masses wrapped in a trivial source (``Precomputed``)
so that the timing is the fusion's, not a model's; the context and the
recursion are the real sources. Run::

    .venv/bin/python benchmarks/bench_fusion.py [--frames 100000] [--repeat 5]

and it prints a Markdown table (committed in ``benchmarks/results/fusion.md``).
"""

from __future__ import annotations

import argparse
import os
import platform
import time
from typing import Any

import numpy as np

import evidence as ev
from evidence import _jit
from context.recursion import TemporalRecursion
from context.task_progress import TaskProgress
from evidence.sources import EvidenceSource, FusionState, mask_values

F = ev.Frame(["operating", "requesting"])


class Precomputed(EvidenceSource):
    """A sensor whose masses are given: evaluate returns them (vacuous where masked), step reads one frame."""

    streaming = True
    needs_input = False

    def __init__(self, name: str, frame: ev.Frame, values: np.ndarray) -> None:
        self.name, self.frame, self.values = name, frame, values
        self._mass = ev.Mass(frame, values)
        self._t = 0

    def evaluate(self, x: Any, *, mask: Any = None, state: FusionState | None = None) -> ev.Mass:
        if mask is None or not mask.any():
            return self._mass
        return ev.Mass(self.frame, mask_values(self.values, mask), validate=False)  # dropped: vacuous

    def reset(self, lead: tuple[int, ...] = ()) -> None:
        self._t = 0

    def step(self, x_t: Any, *, dropped: Any = False, state: FusionState | None = None) -> ev.Mass:
        m = ev.Mass(self.frame, self.values[self._t], validate=False)
        self._t += 1
        return m


def sensor_values(T: int, seed: int) -> list[np.ndarray]:
    """Three sensors: Bayesian (softmax-like), simple support, and a general mass."""
    rng = np.random.default_rng(seed)
    out = []
    p = rng.uniform(0.05, 0.95, T)
    out.append(np.stack([0 * p, 1 - p, p, 0 * p], axis=-1))
    s = rng.uniform(0, 0.9, T)
    out.append(np.stack([0 * s, 0 * s, s, 1 - s], axis=-1))
    v = rng.dirichlet([1, 1, 1], T)
    out.append(np.concatenate([np.zeros((T, 1)), v], axis=-1))
    return out


def best(fn: Any, repeat: int) -> float:
    times = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return min(times)


def paired(fns: list[Any], repeat: int) -> list[float]:
    """Best time of each function, run interleaved so that machine load hits them alike."""
    times: list[list[float]] = [[] for _ in fns]
    for _ in range(repeat):
        for k, fn in enumerate(fns):
            t0 = time.perf_counter()
            fn()
            times[k].append(time.perf_counter() - t0)
    return [min(t) for t in times]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=100_000)
    ap.add_argument("--stream-frames", type=int, default=3_000)
    ap.add_argument("--repeat", type=int, default=10)
    args = ap.parse_args()
    T = args.frames

    vals = sensor_values(T, 0)
    sensors = [Precomputed(n, F, v) for n, v in zip(("epoc", "kinect", "myo"), vals)]
    context, recursion = TaskProgress(expected_length=40), TemporalRecursion()
    fusion = ev.Fusion(F, sensors + [context, recursion])
    mask = ev.DropoutSchedule.bursts(None, 0.1, 10, seed=1).mask(T, [s.name for s in fusion.sources])

    trace = fusion.run({}, dropout=mask, n_frames=T)
    # the bare work: one 5-way Dempster combination + its conflict over the same masses
    masses = [trace.sources[s].discount(1.0) for s in trace.source_names]
    state = FusionState(batch_shape=(T,))

    def sources_only() -> list[ev.Mass]:
        # the sources' own batch work, as the fusion calls them; it keeps their masses (in the
        # trace), so they are kept here too (and so written to fresh memory, as in the fusion)
        return [s.evaluate(None, mask=mask[:, j], state=state) for j, s in enumerate(fusion.sources[:-1])]

    t_fusion, t_combine, t_conflict, t_src = paired(
        [lambda: fusion.run({}, dropout=mask, n_frames=T), lambda: ev.combine(masses),
         lambda: ev.conflict(masses), sources_only], args.repeat)
    t_bare = t_combine + t_conflict

    # the same fusion without recursion goes through the batch combine path
    plain = ev.Fusion(F, sensors + [context])
    t_plain, t_bare4 = paired([lambda: plain.run({}, dropout=mask[:, :4], n_frames=T),
                               lambda: (ev.combine(masses[:4]), ev.conflict(masses[:4]))], args.repeat)

    # a discounted recursion (not a target; reported for the record): compiled loop on this frame
    Tl = T
    looped = ev.Fusion(F, [Precomputed(s.name, F, s.values[:Tl]) for s in sensors]
                       + [context, TemporalRecursion(reliability=0.9)])
    t_loop = best(lambda: looped.run({}, dropout=mask[:Tl], n_frames=Tl), 3)

    # the numpy routes (EVIDENCE_JIT=0 or no numba), same process, for the record
    jit_was = _jit.ENABLED
    _jit.ENABLED = False
    try:
        t_fusion_np, t_combine_np, t_conflict_np = paired(
            [lambda: fusion.run({}, dropout=mask, n_frames=T), lambda: ev.combine(masses),
             lambda: ev.conflict(masses)], max(3, args.repeat // 2))
        t_loop_np = best(lambda: looped.run({}, dropout=mask[:Tl], n_frames=Tl), 1)
    finally:
        _jit.ENABLED = jit_was
    t_bare_np = t_combine_np + t_conflict_np

    # streaming: fusion.step per frame vs the sources' own step work
    Ts = args.stream_frames
    st_sensors = [Precomputed(s.name, F, s.values[:Ts]) for s in sensors]
    st_fusion = ev.Fusion(F, st_sensors + [TaskProgress(expected_length=40), TemporalRecursion()])
    st_mask = mask[:Ts]

    def stream_fusion() -> None:
        st_fusion.reset(())
        for t in range(Ts):
            st_fusion.step({}, dropped=st_mask[t])

    prev = ev.Mass.vacuous(F)

    def stream_sources() -> None:
        for s in st_fusion.sources:
            s.reset(())
        for t in range(Ts):
            state = FusionState(t=t, previous=prev, batch_shape=())
            for j, s in enumerate(st_fusion.sources):
                s.step(None, dropped=st_mask[t, j], state=state)

    one = [m[0] for m in masses]
    t_stream, t_sources, t_step_combine = (t / Ts for t in paired(
        [stream_fusion, stream_sources, lambda: [(ev.combine(one), ev.conflict(one)) for _ in range(Ts)]],
        args.repeat))

    rows = [
        ("batch, 5 sources (paper: 3 sensors + context + recursion), 100k frames: the fusion's own work "
         "(Fusion.run net of the sources' evaluate())", f"{(t_fusion - t_src) * 1e3:.1f} ms",
         f"bare combine+conflict of the 5 masses: {t_bare * 1e3:.1f} ms", f"{(t_fusion - t_src) / t_bare:.2f}x",
         "<= 2x"),
        ("  same, gross (Fusion.run, the sources' own evaluate() included)", f"{t_fusion * 1e3:.1f} ms",
         f"sources' own evaluate(): {t_src * 1e3:.1f} ms", f"{t_fusion / t_bare:.2f}x", "-"),
        ("  same, numpy routes (no compiled kernels), gross", f"{t_fusion_np * 1e3:.1f} ms",
         f"bare combine+conflict, numpy routes: {t_bare_np * 1e3:.1f} ms", f"{t_fusion_np / t_bare_np:.2f}x", "-"),
        ("batch, 4 sources (no recursion), gross", f"{t_plain * 1e3:.1f} ms",
         f"bare combine+conflict of the 4 masses: {t_bare4 * 1e3:.1f} ms", f"{t_plain / t_bare4:.2f}x", "-"),
        (f"batch, discounted recursion (reliability 0.9), {Tl} frames, gross", f"{t_loop * 1e3:.1f} ms",
         f"numpy route (matrix prefix scan): {t_loop_np * 1e3:.1f} ms",
         f"{t_loop / (t_bare * Tl / T):.1f}x the bare calls", "-"),
        ("streaming step, 5 sources", f"{t_stream * 1e6:.1f} us/frame",
         f"sources' own step: {t_sources * 1e6:.1f} us/frame", f"+{(t_stream - t_sources) * 1e6:.1f} us/frame",
         "<= +100 us"),
        ("  of which one unbatched combine+conflict call", f"{t_step_combine * 1e6:.1f} us/frame", "", "", ""),
    ]
    print(f"Machine: {platform.machine()}, {platform.processor() or platform.platform()}, "
          f"Python {platform.python_version()}, numpy {np.__version__}; best of {args.repeat}; "
          f"compiled kernels {'on' if _jit.available() else 'off'}; load average "
          f"{', '.join(f'{x:.2f}' for x in os.getloadavg())}.")
    print()
    print("| workload | fusion | baseline | ratio / overhead | target |")
    print("|---|---|---|---|---|")
    for r in rows:
        print("| " + " | ".join(r) + " |")


if __name__ == "__main__":
    main()
