"""End-to-end latency of live fusion over loopback LSL (issue 7).

A simulated session: ``earlyturn.live.sim`` plays a simulated recording out in
real time in a *separate process* (the three sensors at their native rates,
the Myo's EMG two samples per push), and a :class:`earlyturn.live.LiveSession`
in this process resolves the eight streams, frames them at 20 Hz, runs the
pipelines, the per-sensor LSTMs and the fusion, and publishes every frame on
its outlet. Both sides stamp with ``pylsl.local_clock()`` (one monotonic clock
for every process on the machine), so times can be compared directly.

Per frame ``k`` (end ``e_k``) three latencies, in milliseconds:

``ready -> published``
    From the moment the frame could go out under the emission policy (the push
    of the sample that completed it: the first sample stamped at or after
    ``e_k`` of the last holding stream, for the slow 2 Hz stream at or after
    ``e_k`` less its look-ahead, as the engine counts it; or ``e_k + grace``
    if that came later)
    to its publication. What this system adds: transport of that sample,
    polling, framing, features, LSTMs, fusion, outlet. Target p99 < 10 ms.
``last sample -> published``
    From the push of the last sample that went into the frame. This adds the
    wait for the data to be complete: a 30 Hz Kinect stream says that frame
    ``k`` is complete only with its next sample, up to 33 ms after ``e_k``.
``frame end -> published``
    The age of the belief when the robot gets it (budget: one frame, 50 ms).

Dropped frames (missing indices: none by construction, counted anyway), frames
emitted by the deadline, and late samples are reported. Run::

    .venv/bin/python benchmarks/bench_live.py [--duration 300] [--models DIR --recording X.xdf]
    .venv/bin/python benchmarks/bench_live.py --stall-probe 30   # the machine's own stalls

It prints a Markdown table (committed in ``benchmarks/results/live.md``).
LSL stays on loopback (``tests/lsl_api.cfg``).
"""

from __future__ import annotations

import os
from pathlib import Path

CFG = Path(__file__).resolve().parents[1] / "tests" / "lsl_api.cfg"
os.environ["LSLAPICFG"] = str(CFG)  # before any pylsl import, here and in the child

import argparse  # noqa: E402
import multiprocessing as mp  # noqa: E402
import platform  # noqa: E402
import resource  # noqa: E402
import shutil  # noqa: E402
import tempfile  # noqa: E402
import time  # noqa: E402

import numpy as np  # noqa: E402


def prepare(work: Path, seed: int) -> tuple[Path, Path]:
    """Simulate 2 subjects, fit the paper's fusion (test budget), return (models, recording).

    The paper's fusion (``fusion_paper``) is the rule-based model that live streams; the
    learned ``fusion`` is refused by the live engine. ``soak_live.py`` uses this too.
    """
    from earlyturn.configs import budget, get_config
    from earlyturn.data.segment import segment_dataset
    from earlyturn.data.simulator import simulate
    from earlyturn.experiments import FusionModel
    from predictors.segments import Segments

    ds = simulate(work / "ds", subjects=2, trials=1, seed=seed)
    seg = Segments.load(segment_dataset(ds, work / "segments.npz"))
    FusionModel(budget(get_config("fusion_paper"), "test")).fit(seg).save(work / "models")
    return work / "models", sorted((ds / "sub-01").glob("**/*.xdf"))[0]


def _play(recording: str, suffix: str, duration: float, lead: float, out: str) -> None:
    """Child process: play the recording in real time and save the push log."""
    os.environ["LSLAPICFG"] = str(CFG)
    from earlyturn.live import StreamSim, load_for_streaming

    sim = StreamSim(load_for_streaming(recording), speed=1.0, suffix=suffix, lead=lead,
                    loop=True)
    sim.open()
    try:
        sim.wait_for_consumers(lead)
        log = sim.play(duration=duration + 1.0)
    finally:
        sim.close()
    log.save(out)


def _stall_probe(seconds: float, threshold: float = 0.005) -> None:
    """Print how often a trivial loop (no allocation, no I/O) stops making progress.

    The loop reads the wall clock and its thread's CPU clock; a gap over
    ``threshold`` between two reads is a stall of the machine, not of our
    code. Wall ~= CPU: the thread was charged for time it did not run (the
    virtual CPU was held by the host); CPU ~= 0: it was preempted in the guest.
    """
    end = time.perf_counter() + seconds
    last, last_c = time.perf_counter(), time.thread_time()
    gaps = []
    while last < end:
        t, c = time.perf_counter(), time.thread_time()
        if t - last > threshold:
            gaps.append((t - last, c - last_c))
        last, last_c = t, c
    g = np.array(gaps).reshape(-1, 2) * 1e3
    charged = g[:, 1] > 0.5 * g[:, 0]
    print(f"stall probe, {seconds:g} s: {len(g)} gaps over {threshold * 1e3:g} ms "
          f"({len(g) / seconds:.1f}/s), {int(charged.sum())} of them charged to the thread as "
          f"CPU time; longest {g[:, 0].max() if len(g) else 0:.1f} ms; share of the time "
          f"stalled {g[:, 0].sum() / (seconds * 1e3) * 100:.1f} %; gaps over 10 ms "
          f"{int((g[:, 0] > 10).sum())}")


def _stats(x: np.ndarray) -> tuple[float, float, float]:
    x = np.asarray(x) * 1e3
    return float(np.median(x)), float(np.percentile(x, 99)), float(np.max(x))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--duration", type=float, default=300.0, help="session seconds (5 min)")
    ap.add_argument("--models", type=Path, default=None)
    ap.add_argument("--recording", type=Path, default=None)
    ap.add_argument("--grace", type=float, default=0.05)
    ap.add_argument("--timeout", type=float, default=0.5)
    ap.add_argument("--seed", type=int, default=3)
    ap.add_argument("--stall-probe", type=float, default=None, metavar="SECONDS",
                    help="only run a trivial loop this long and report the machine's stalls")
    args = ap.parse_args()
    if args.stall_probe is not None:
        _stall_probe(args.stall_probe)
        return

    from earlyturn.live import LiveConfig, LiveSession, unique_suffix

    work = Path(tempfile.mkdtemp(prefix="bench_live_"))
    try:
        if args.models is None or args.recording is None:
            t = time.perf_counter()
            models, recording = prepare(work, args.seed)
            print(f"prepared models and recording in {time.perf_counter() - t:.1f} s")
        else:
            models, recording = args.models, args.recording
        suffix = unique_suffix()
        cfg = LiveConfig(timeout=args.timeout, grace=args.grace, resolve_timeout=10.0,
                         output_name="bench-belief" + suffix).with_suffix(suffix)
        session = LiveSession(models, cfg, keep_frames=True)
        log_path = work / "sim_log.npz"
        lead = 4.0
        child = mp.get_context("spawn").Process(
            target=_play, args=(str(recording), suffix, args.duration, lead, str(log_path)))
        child.start()
        with session:
            missing = session.connect(timeout=10.0)
            if missing:
                raise SystemExit(f"streams not found: {missing}")
            eng = session.start()
            compute: list[tuple[float, int, float]] = []
            poll = eng.poll

            def timed_poll(now, limit=None):  # the engine's own work, apart from scheduling
                t, c = time.perf_counter(), time.thread_time()
                out = poll(now, limit)
                if out:
                    compute.append((time.perf_counter() - t, len(out), time.thread_time() - c))
                return out

            eng.poll = timed_poll
            ru0, w0 = resource.getrusage(resource.RUSAGE_SELF), time.perf_counter()
            summary = session.run(duration=args.duration)
            ru1, w1 = resource.getrusage(resource.RUSAGE_SELF), time.perf_counter()
        child.join(args.duration + 60.0)
        ruc = resource.getrusage(resource.RUSAGE_CHILDREN)
        cpu = {"engine": (ru1.ru_utime + ru1.ru_stime - ru0.ru_utime - ru0.ru_stime) / (w1 - w0),
               "engine_invol": ru1.ru_nivcsw - ru0.ru_nivcsw,
               "sim": (ruc.ru_utime + ruc.ru_stime) / (w1 - w0)}
        log = np.load(log_path)
        _report(args, summary, eng, log, compute, cpu)
    finally:
        shutil.rmtree(work, ignore_errors=True)


def _report(args: argparse.Namespace, summary, eng, log, compute, cpu) -> None:
    from earlyturn.data.channels import STREAMS
    from earlyturn.live import lookahead

    names = [str(n) for n in log["streams"]]
    t0, rate = float(eng.start), float(eng.rate)
    pub = summary.published
    n = len(pub)
    idx = np.array([f.index for f in summary.frames])
    ends = t0 + (idx + 1) / rate
    ready = np.full(n, -np.inf)
    last_in = np.full(n, -np.inf)
    for j, name in enumerate(names):
        sel = log["stream"] == j
        first, last, pushed = log["first"][sel], log["last"][sel], log["pushed"][sel]
        # the push that completes frame k for this stream under the engine's rule: the first
        # with a sample >= e_k, or, for the slow stream, >= e_k - its look-ahead (it holds
        # only the frame its next sample is due in: earlyturn.live.lookahead)
        pos = np.searchsorted(last, ends - lookahead(STREAMS[name]), side="left")
        ok = pos < len(last)
        done = np.where(ok, pushed[np.minimum(pos, len(last) - 1)], np.inf)
        ready = np.maximum(ready, done)
        if "slow" in STREAMS[name].kinds:
            continue  # a 2 Hz value held across frames is not "the last sample inside" one
        # the last push with a sample inside frame k (first stamp < e_k)
        q = np.searchsorted(first, ends, side="left") - 1
        has = (q >= 0) & (last[np.maximum(q, 0)] >= ends - 1 / rate)
        last_in = np.maximum(last_in, np.where(has, pushed[np.maximum(q, 0)], -np.inf))
    ready = np.maximum(ends, np.minimum(ready, ends + args.grace))
    lat_ready = pub - ready
    lat_last = pub - last_in
    age = pub - ends
    skip = 1 * int(rate)  # the first second: streams connecting
    rows = [("ready -> published", lat_ready[skip:]), ("last sample -> published",
                                                       lat_last[skip:]),
            ("frame end -> published", age[skip:])]
    gaps = int(np.sum(np.diff(idx) != 1)) if n > 1 else 0
    expected = int(np.floor(args.duration * rate + 1e-9))
    late = sum(summary.late.values())
    push_lag = log["pushed"] - log["last"]  # speed 1: a push is due at its last stamp
    print()
    print(f"## Live fusion latency, loopback LSL, {args.duration:g} s session at 20 Hz "
          f"(simulated data)")
    print()
    print(f"{platform.processor() or platform.machine()}, {os.cpu_count()} cores, Python "
          f"{platform.python_version()}; sim in a separate process at native rates; grace "
          f"{args.grace * 1e3:g} ms, timeout {args.timeout:g} s; first second left out of "
          f"the statistics.")
    print()
    print("| latency | median (ms) | p99 (ms) | max (ms) |")
    print("|---|---:|---:|---:|")
    for label, x in rows:
        m, p, mx = _stats(x[np.isfinite(x)])
        print(f"| {label} | {m:.2f} | {p:.2f} | {mx:.2f} |")
    by = np.array([f.by for f in summary.frames])[skip:]
    for kind in ("data", "deadline"):
        x = lat_ready[skip:][by == kind]
        x = x[np.isfinite(x)]
        if x.size:
            m, p, mx = _stats(x)
            print(f"| ready -> published, the {x.size} frames emitted by {kind} | {m:.2f} | {p:.2f} | "
                  f"{mx:.2f} |")
    one = np.array([(w, c) for w, k, c in compute[skip:] if k == 1]).reshape(-1, 2)
    if one.size:
        m, p, mx = _stats(one[:, 0])
        print(f"| engine work for one frame (framing, features, LSTMs, fusion), wall clock | "
              f"{m:.2f} | {p:.2f} | {mx:.2f} |")
        m, p, mx = _stats(one[:, 1])
        print(f"| the same, CPU time of the engine's thread | {m:.2f} | {p:.2f} | {mx:.2f} |")
        m, p, mx = _stats(one[:, 0] - one[:, 1])
        print(f"| the same, time off the CPU (wall - CPU: preempted) | {m:.2f} | {p:.2f} | "
              f"{mx:.2f} |")
    load = os.getloadavg()
    print()
    print(f"CPU use during the session (share of one core): engine process (loop, pylsl "
          f"threads) {cpu['engine'] * 100:.0f} %, {cpu['engine_invol']} involuntary context "
          f"switches; simulator process {cpu['sim'] * 100:.0f} % (including its start-up)")
    print()
    print(f"load average during the run (1/5/15 min, 2 cores shared with other work): "
          f"{load[0]:.1f} / {load[1]:.1f} / {load[2]:.1f}")
    print()
    print(f"frames: {n} of {expected} expected, {gaps} gaps in the frame index (dropped "
          f"frames), {summary.n_deadline} emitted by deadline, {late} late samples "
          f"({summary.late}); sim push lag median {np.median(push_lag) * 1e3:.2f} ms, p99 "
          f"{np.percentile(push_lag, 99) * 1e3:.2f} ms")


if __name__ == "__main__":
    main()
