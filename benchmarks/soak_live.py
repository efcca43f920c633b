"""Soak test of live fusion over loopback LSL (issue 14): ``earlyturn live`` for 30 minutes, with faults.

The real command, ``earlyturn live`` (``python -m earlyturn live``, the CLI as a
user runs it, in its own process), fuses the eight streams of a simulated
recording that this process plays out in real time with
:class:`earlyturn.live.StreamSim` (looped: timestamps go on increasing), as
``bench_live.py`` and ``tests/earlyturn/test_live.py`` do. On a seeded schedule the
simulator injects, one at a time, on one sensor (all of its streams):

``stall``
    the streams stop pushing for 2-6 s (outlets stay open);
``restart``
    the outlets are destroyed and, 1-3 s later, created again with the same
    header and source id (a device that restarts; LSL's recovery reconnects);
``jump_forward`` / ``jump_backward``
    the timestamps jump by 0.5-5 s forward or backward for 3-10 s, then jump
    back (a device clock stepped, then corrected).

A consumer in this process reads the belief outlet as a robot would, and a
sampler reads the resident memory of the ``earlyturn live`` process every
``--sample-every`` seconds (psutil when installed, else ``/proc/PID/status``).

Reported (``benchmarks/results/soak_live.json`` and ``.md``, and
``soak_live_rss.png`` with matplotlib):

- frames out (the consumer's count, and the command's own summary: frames,
  by deadline, late samples) against the frames the duration asks for;
- gaps: frame indices missing from the output (count of runs, longest run),
  and the longest time between two beliefs received;
- decision latency: from a frame's end to the consumer's receipt of its belief
  (percentiles; all frames, and the frames away from faults);
- per fault: how long after its end the sensor was back in the fusion
  (``present``), and whether it came back at all (a stuck stream);
- resident memory over time, and whether it is flat: the slope of a linear fit
  of RSS over the second half of the run, in MiB/hour, against ``--threshold``
  (default 1 MiB/h: 12 MiB over a 12-hour day; judged only for runs of at least
  10 minutes, the first half being start-up and warm-up).

Timings come from a machine shared with other jobs: read them as such (the
Markdown says how loaded it was). Run::

    OMP_NUM_THREADS=1 nohup .venv/bin/python benchmarks/soak_live.py --minutes 30 \\
        > /tmp/soak_live.log 2>&1 &
    .venv/bin/python benchmarks/soak_live.py --minutes 0.3 --out /tmp/soak   # a smoke run

LSL stays on loopback (``tests/lsl_api.cfg``). Not run in CI (the smoke run is,
in ``tests/test_benchmarks.py``). Exit status 0 when the report was written (1
with ``--strict`` when a verdict failed), 2 when the live command could not run.
"""

from __future__ import annotations

import os
from pathlib import Path

CFG = Path(__file__).resolve().parents[1] / "tests" / "lsl_api.cfg"
os.environ["LSLAPICFG"] = str(CFG)  # before any pylsl import, here and in the child

import argparse  # noqa: E402
import datetime as dt  # noqa: E402
import json  # noqa: E402
import platform  # noqa: E402
import re  # noqa: E402
import shutil  # noqa: E402
import subprocess  # noqa: E402
import sys  # noqa: E402
import tempfile  # noqa: E402
import threading  # noqa: E402
import time  # noqa: E402
from dataclasses import asdict, dataclass  # noqa: E402

import numpy as np  # noqa: E402

from evidence.files import atomic_write  # noqa: E402

RESULTS = Path(__file__).resolve().parent / "results"
KINDS = ("stall", "restart", "jump_forward", "jump_backward")
RATE = 20.0          # frames per second of the live engine
MIN_JUDGED = 600.0   # seconds: shorter runs report memory but do not judge its slope


# ----------------------------------------------------------------------------- the schedule

@dataclass
class Fault:
    """One injected fault on all the streams of one sensor, in session seconds."""

    kind: str
    sensor: str
    start: float
    duration: float
    shift: float = 0.0   # clock jumps: seconds added to the stamps while it lasts

    @property
    def end(self) -> float:
        return self.start + self.duration


def schedule(seconds: float, seed: int, sensors: tuple[str, ...]) -> list[Fault]:
    """Faults one after another, each kind once per round in a seeded order.

    A warm-up of ``min(20 s, 10 %)`` comes first; after each fault the streams
    have 6-20 s (at most a quarter of the run) to come back before the next.
    No fault ends in the last ``min(10 s, 25 %)`` of the run, so that every
    recovery can be seen.
    """
    rng = np.random.default_rng(seed)
    warmup, settle = min(20.0, 0.1 * seconds), min(10.0, 0.25 * seconds)
    gap = (min(6.0, 0.25 * seconds), min(20.0, 0.25 * seconds))
    out: list[Fault] = []
    t, cycle = warmup, []
    while True:
        if not cycle:
            cycle = [KINDS[i] for i in rng.permutation(len(KINDS))]
        kind = cycle.pop()
        sensor = str(sensors[int(rng.integers(len(sensors)))])
        shift = 0.0
        if kind == "stall":
            dur = rng.uniform(2.0, 6.0)
        elif kind == "restart":
            dur = rng.uniform(1.0, 3.0)
        else:
            dur = rng.uniform(3.0, 10.0)
            shift = rng.uniform(0.5, 5.0) * (1 if kind == "jump_forward" else -1)
        if t + dur > seconds - settle:
            return out
        out.append(Fault(kind, sensor, round(float(t), 3), round(float(dur), 3),
                         round(float(shift), 3)))
        t += dur + rng.uniform(*gap)


class Injector:
    """The ``faults`` hook of :meth:`StreamSim.play`: applies the schedule push by push.

    Pushes come in time order, so one pointer walks the schedule. A restart
    closes the sensor's outlets when it begins and reopens them when it ends.
    """

    def __init__(self, sim, faults: list[Fault]) -> None:
        from earlyturn.data.channels import STREAMS

        self.sim, self.faults, self.i = sim, faults, 0
        self.sensor_of = {n: STREAMS[n].sensor for n in sim.names}
        self.closed = False
        self.log: list[tuple[float, str]] = []

    def _streams(self, sensor: str) -> list[str]:
        return [n for n, s in self.sensor_of.items() if s == sensor]

    def __call__(self, stream: str, t: float) -> float | None:
        while self.i < len(self.faults) and t >= self.faults[self.i].end:
            f = self.faults[self.i]
            if self.closed:
                for n in self._streams(f.sensor):
                    self.sim.set_open(n, True)
                self.closed = False
                self.log.append((t, f"reopened {f.sensor}"))
            self.i += 1
        if self.i == len(self.faults) or t < self.faults[self.i].start:
            return 0.0
        f = self.faults[self.i]
        if f.kind == "restart" and not self.closed:
            for n in self._streams(f.sensor):
                self.sim.set_open(n, False)
            self.closed = True
            self.log.append((t, f"closed {f.sensor}"))
        if self.sensor_of[stream] != f.sensor:
            return 0.0
        if f.kind in ("stall", "restart"):
            return None
        return f.shift


# ----------------------------------------------------------------------------- the run

def _rss_reader(pid: int):
    """A function giving the resident memory of ``pid`` in bytes (psutil, else /proc)."""
    try:
        import psutil

        proc = psutil.Process(pid)
        return lambda: proc.memory_info().rss, "psutil"
    except ImportError:
        path = Path(f"/proc/{pid}/status")

        def read() -> int:
            for line in path.read_text().splitlines():
                if line.startswith("VmRSS:"):
                    return int(line.split()[1]) * 1024
            raise RuntimeError(f"no VmRSS in {path}")

        return read, f"/proc/{pid}/status"


def _cpu_seconds(pid: int) -> float | None:
    try:
        fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
        return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")
    except (OSError, IndexError, ValueError):
        return None


class Consumer(threading.Thread):
    """Reads the belief outlet as a robot would; keeps (frame, stamp, receipt, row)."""

    def __init__(self, pylsl, name: str, stop: threading.Event, wait: float) -> None:
        super().__init__(daemon=True)
        self.pylsl, self.name_, self.stop, self.wait = pylsl, name, stop, wait
        self.labels: tuple[str, ...] = ()
        self.rows: list[list[float]] = []
        self.stamps: list[float] = []
        self.received: list[float] = []
        self.ready = threading.Event()
        self.error: str | None = None

    def run(self) -> None:
        from earlyturn.live import stream_labels

        pylsl = self.pylsl
        try:
            found = pylsl.resolve_bypred(f"name='{self.name_}'", 1, self.wait)
            if not found:
                self.error = f"the belief outlet {self.name_!r} did not appear in {self.wait:g} s"
                return
            inlet = pylsl.StreamInlet(found[0], max_buflen=60, recover=True)
            self.labels = stream_labels(inlet.info(timeout=5.0))
            inlet.open_stream(timeout=5.0)
        finally:
            self.ready.set()
        while not self.stop.is_set():
            row, ts = inlet.pull_sample(timeout=0.2)
            if row is None:
                continue
            self.received.append(pylsl.local_clock())
            self.stamps.append(ts)
            self.rows.append(row)
        inlet.close_stream()


class Sampler(threading.Thread):
    """RSS and CPU time of the live process every ``every`` seconds; stops the run if it dies."""

    def __init__(self, proc: subprocess.Popen, every: float, t0: float, clock,
                 stop: threading.Event) -> None:
        super().__init__(daemon=True)
        self.proc, self.every, self.t0, self.clock, self.stop = proc, every, t0, clock, stop
        self.read, self.how = _rss_reader(proc.pid)
        self.samples: list[tuple[float, float, float | None]] = []  # (session s, bytes, cpu s)

    def run(self) -> None:
        nxt = self.clock()
        while not self.stop.is_set():
            if self.proc.poll() is not None:
                self.stop.set()  # the live command ended (or died): stop playing
                return
            try:
                self.samples.append((self.clock() - self.t0, float(self.read()),
                                     _cpu_seconds(self.proc.pid)))
            except Exception:  # noqa: BLE001 - the process went away between poll and read
                pass
            nxt += self.every
            self.stop.wait(max(0.0, nxt - self.clock()))


def run(args: argparse.Namespace) -> dict:
    from earlyturn.data.channels import SENSORS
    from earlyturn.live import StreamSim, import_pylsl, load_for_streaming, unique_suffix

    seconds = float(args.minutes) * 60.0
    work = Path(tempfile.mkdtemp(prefix="soak_live_"))
    try:
        if args.models is None or args.recording is None:
            sys.path.insert(0, str(Path(__file__).resolve().parent))
            from bench_live import prepare

            t = time.perf_counter()
            models, recording = prepare(work, args.seed)
            print(f"prepared models and recording in {time.perf_counter() - t:.1f} s",
                  flush=True)
        else:
            models, recording = args.models, args.recording
        pylsl = import_pylsl()
        faults = schedule(seconds, args.seed, tuple(SENSORS))
        sfx = unique_suffix()
        out_name = "soak-belief" + sfx
        sim = StreamSim(load_for_streaming(recording), speed=1.0, mode="stall", loop=True,
                        suffix=sfx, lead=args.lead)
        sim.open()
        cmd = [sys.executable, "-m", "earlyturn", "live", "--models", str(models), "--suffix",
               sfx, "--output-name", out_name, "--duration", repr(seconds), "--quiet",
               "--lsl-config", str(CFG)]
        log_path = work / "live.log"
        stop = threading.Event()
        with open(log_path, "wb") as log:
            proc = subprocess.Popen(cmd, stdout=log, stderr=subprocess.STDOUT,
                                    cwd=Path(__file__).resolve().parents[1])
            try:
                # the live command may start after frame 0 on a loaded machine: the consumer
                # waits for its outlet past the lead (and then misses the first frames)
                consumer = Consumer(pylsl, out_name, stop, args.lead + 60.0)
                consumer.start()
                consumer.ready.wait(args.lead + 10.0)
                ok = sim.wait_for_consumers(max(0.0, sim.session_start - pylsl.local_clock()))
                late_start = pylsl.local_clock() - sim.session_start
                sampler = Sampler(proc, args.sample_every, sim.session_start, pylsl.local_clock,
                                  stop)
                sampler.start()
                injector = Injector(sim, faults)
                t_wall = time.time()
                cpu0 = _cpu_seconds(proc.pid)
                print(f"playing {seconds:g} s with {len(faults)} faults (consumers "
                      f"{'connected' if ok else 'NOT all connected'}, "
                      f"{max(late_start, 0):.1f} s after the session start)", flush=True)
                # a little past the end, so that the last frames are complete by data
                sim.play(stop=stop, duration=seconds + 2.0, faults=injector)
                try:
                    rc = proc.wait(timeout=60.0)
                except subprocess.TimeoutExpired:
                    proc.terminate()
                    rc = proc.wait(timeout=10.0)
                wall = time.time() - t_wall
            finally:
                stop.set()
                sim.close()
                if proc.poll() is None:
                    proc.kill()
                    proc.wait()
        consumer.join(5.0)
        sampler.join(5.0)
        text = log_path.read_text(errors="replace")
        return _summarise(args, seconds, faults, injector, consumer, sampler, rc, text, cpu0,
                          wall, late_start, ok)
    finally:
        shutil.rmtree(work, ignore_errors=True)


# ----------------------------------------------------------------------------- the figures

def _runs(missing: np.ndarray) -> list[tuple[int, int]]:
    """(first, length) of each run of consecutive missing indices."""
    if not missing.size:
        return []
    cut = np.flatnonzero(np.diff(missing) != 1) + 1
    return [(int(r[0]), len(r)) for r in np.split(missing, cut)]


def _pct(x: np.ndarray) -> dict:
    if not x.size:
        return {"n": 0}
    q = np.percentile(x, [50, 90, 99, 99.9])
    return {"n": int(x.size), "p50": float(q[0]), "p90": float(q[1]), "p99": float(q[2]),
            "p99.9": float(q[3]), "max": float(x.max())}


def _slope_mib_per_hour(t: np.ndarray, rss: np.ndarray) -> dict:
    """Linear fit of RSS (MiB) over the second half of the samples, slope in MiB/hour."""
    half = t >= t[-1] / 2 if t.size else t.astype(bool)
    th, rh = t[half] / 3600.0, rss[half] / 2**20
    if th.size < 3 or np.ptp(th) <= 0:
        return {"n": int(th.size), "slope": None}
    a, b = np.polyfit(th, rh, 1)
    resid = rh - (a * th + b)
    se = float(np.sqrt(resid @ resid / (th.size - 2) / ((th - th.mean()) @ (th - th.mean()))))
    return {"n": int(th.size), "slope": float(a), "stderr": se, "from_s": float(t[half][0]),
            "intercept_mib": float(b)}


def _summarise(args, seconds, faults, injector, consumer, sampler, rc, text, cpu0, wall,
               late_start, consumers_ok) -> dict:
    from earlyturn.data.channels import SENSORS

    # no row at all (a session that delivered nothing) is a result to report, not a crash
    rows = np.asarray(consumer.rows, dtype=np.float64).reshape(len(consumer.rows),
                                                               max(1, len(consumer.labels)))
    col = {lab: i for i, lab in enumerate(consumer.labels)}
    idx = rows[:, col["frame"]].astype(np.int64) if len(rows) else np.zeros(0, np.int64)
    stamps = np.asarray(consumer.stamps)
    recv = np.asarray(consumer.received)
    expected = int(np.floor(seconds * RATE + 1e-9))
    got = np.unique(idx)
    missing = np.setdiff1d(np.arange(expected), got)
    runs = _runs(missing)
    # decision latency: frame end (stamp = frame start) -> the consumer has the belief
    lat = (recv - (stamps + 1.0 / RATE)) * 1e3
    spacing = np.diff(recv) * 1e3 if recv.size > 1 else np.zeros(0)
    t_frame = idx / RATE  # session seconds of each received frame's start
    quiet = np.ones(len(idx), bool)
    for f in faults:  # away from faults: not during one nor in the 2 s after it
        quiet &= ~((t_frame >= f.start) & (t_frame < f.end + 2.0))
    warm = t_frame >= 1.0  # the first second (streams connecting) is left out
    present = {s: rows[:, col[f"present_{s}"]] > 0.5 for s in SENSORS} if len(rows) else {}
    per_fault = []
    for j, f in enumerate(faults):
        nxt = faults[j + 1].start if j + 1 < len(faults) else seconds
        after = (t_frame >= f.end) & (t_frame < nxt)
        during = (t_frame >= f.start) & (t_frame < f.end)
        back = np.flatnonzero(after & present[f.sensor]) if len(rows) else np.zeros(0, int)
        rec = float(t_frame[back[0]] - f.end) if back.size else None
        per_fault.append({**asdict(f), "recovered_after_s": rec,
                          "present_during": (float(present[f.sensor][during].mean())
                                             if during.any() else None),
                          "present_after": (float(present[f.sensor][after].mean())
                                            if after.any() else None)})
    stuck = [p for p in per_fault if p["recovered_after_s"] is None]
    m = re.search(r"(\d+) frames, (\d+) by deadline, (\d+) late samples", text)
    cli = ({"frames": int(m[1]), "by_deadline": int(m[2]), "late_samples": int(m[3])}
           if m else None)
    samp = np.asarray([(t, b) for t, b, _ in sampler.samples]).reshape(-1, 2)
    t_rss, rss = samp[:, 0], samp[:, 1]
    fit = _slope_mib_per_hour(t_rss, rss)
    judged = seconds >= MIN_JUDGED and fit["slope"] is not None
    flat = (fit["slope"] <= args.threshold) if judged else None
    cpus = [c for _, _, c in sampler.samples if c is not None]
    cpu_share = ((cpus[-1] - cpu0) / max(wall, 1e-9)) if cpus and cpu0 is not None else None
    recovered = [p["recovered_after_s"] for p in per_fault if p["recovered_after_s"] is not None]
    by_kind = {k: [p["recovered_after_s"] for p in per_fault
                   if p["kind"] == k and p["recovered_after_s"] is not None] for k in KINDS}
    verdicts = {
        "live command exited 0": rc == 0,
        "every frame out (no gap)": not missing.size and cli is not None
        and cli["frames"] == expected,
        "every faulted sensor came back (no stuck stream)": not stuck,
        "memory flat": flat,
    }
    return {
        "script": "benchmarks/soak_live.py",
        "command": " ".join(["OMP_NUM_THREADS=" + os.environ.get("OMP_NUM_THREADS", "(unset)"),
                             ".venv/bin/python", "benchmarks/soak_live.py"] + sys.argv[1:]),
        "date_utc": dt.datetime.now(dt.UTC).strftime("%Y-%m-%d %H:%M"),
        "machine": {"processor": platform.processor() or platform.machine(),
                    "cores": os.cpu_count(), "python": platform.python_version(),
                    "load_average_at_end": list(os.getloadavg())},
        "minutes": args.minutes, "seed": args.seed, "lead_s": args.lead,
        "consumers_connected_before_start": bool(consumers_ok),
        "started_late_by_s": max(float(late_start), 0.0),
        "live_exit_status": rc,
        "live_summary": cli,
        "live_log_tail": text[-3000:] if rc != 0 or cli is None else text[-400:],
        "frames": {"expected": expected, "received": int(got.size),
                   "duplicates": int(idx.size - got.size), "missing": int(missing.size),
                   "gaps": len(runs), "longest_gap_frames": max((n for _, n in runs),
                                                                default=0),
                   "gap_runs": runs[:50],
                   "longest_between_beliefs_ms": float(spacing.max()) if spacing.size else None,
                   "beliefs_more_than_200ms_apart": int((spacing > 200).sum())},
        "latency_ms": {"definition": "frame end -> belief received by a consumer on the "
                                     "outlet (same host, one monotonic LSL clock)",
                       "all": _pct(lat[warm]), "away_from_faults": _pct(lat[warm & quiet])},
        "faults": {"n": len(faults), "by_kind": {k: sum(f.kind == k for f in faults)
                                                 for k in KINDS},
                   "stuck": len(stuck),
                   "recovery_s": _pct(np.asarray(recovered)),
                   "recovery_max_s_by_kind": {k: (max(v) if v else None)
                                              for k, v in by_kind.items()},
                   "each": per_fault, "injector_log": injector.log[:400]},
        "rss": {"how": sampler.how, "every_s": args.sample_every,
                "samples": [[round(t, 2), round(b / 2**20, 3)] for t, b in zip(t_rss, rss)],
                "start_mib": float(rss[0] / 2**20) if rss.size else None,
                "end_mib": float(rss[-1] / 2**20) if rss.size else None,
                "max_mib": float(rss.max() / 2**20) if rss.size else None,
                "second_half_fit": fit, "threshold_mib_per_hour": args.threshold,
                "judged": judged, "flat": flat},
        "cpu_share_of_one_core": cpu_share,
        "verdicts": verdicts,
    }


# ----------------------------------------------------------------------------- the files

def _fmt(x, spec=".1f") -> str:
    return "—" if x is None else format(x, spec)


def write_markdown(r: dict, path: Path) -> None:
    fr, lat, fa, rss = r["frames"], r["latency_ms"], r["faults"], r["rss"]
    cli = r["live_summary"] or {}
    fit = rss["second_half_fit"]
    lines = [
        "# Soak: `earlyturn live` with stalls, restarts and clock jumps (simulated data)",
        "",
        f"Produced by `benchmarks/soak_live.py` (issue 14) on {r['date_utc']} UTC: `"
        f"{r['command']}`. The real `earlyturn live` command (its own process, the CLI's "
        f"defaults: grace 50 ms, timeout 0.5 s) fused the eight streams of a simulated "
        f"recording (2 simulated subjects, seed {r['seed']}; the paper's fusion fitted with "
        f"the `test` budget) that the soak played in real time, looped, for "
        f"{r['minutes']:g} minutes over loopback LSL, and injected {fa['n']} faults on a "
        f"seeded schedule, one sensor at a time: {fa['by_kind']['stall']} stalls (2-6 s "
        f"without pushes), {fa['by_kind']['restart']} restarts (outlets destroyed, recreated "
        f"1-3 s later with the same source ids), {fa['by_kind']['jump_forward']} forward and "
        f"{fa['by_kind']['jump_backward']} backward clock jumps (0.5-5 s for 3-10 s, then "
        f"back).",
        "",
        f"**Machine: {r['machine']['processor']}, {r['machine']['cores']} cores shared with "
        f"other engineers' jobs** (load average at the end: "
        f"{' / '.join(f'{x:.1f}' for x in r['machine']['load_average_at_end'])}, 1/5/15 "
        f"min). The latencies are noisy: they include every stall of a shared machine, and "
        f"other work ran during the soak; the frame counts, gaps, recoveries and memory are "
        f"the figures to read.",
        "",
        "| what | result |",
        "|---|---|",
        f"| live command | exit status {r['live_exit_status']}; its summary: "
        f"{cli.get('frames', '—')} frames, {cli.get('by_deadline', '—')} by deadline, "
        f"{cli.get('late_samples', '—')} late samples |",
        f"| frames out (received by a consumer) | {fr['received']} of {fr['expected']}; "
        f"{fr['missing']} missing in {fr['gaps']} gaps (longest {fr['longest_gap_frames']} "
        f"frames); {fr['duplicates']} duplicates |",
        f"| longest time between two beliefs received | {_fmt(fr['longest_between_beliefs_ms'])}"
        f" ms ({fr['beliefs_more_than_200ms_apart']} intervals over 200 ms) |",
    ]
    for key, label in (("all", "all frames after the first second"),
                       ("away_from_faults", "frames away from faults (not during one nor "
                                            "2 s after)")):
        p = lat[key]
        if p.get("n"):
            lines.append(f"| decision latency, {label} (frame end -> belief at the consumer) |"
                         f" p50 {p['p50']:.1f} ms, p90 {p['p90']:.1f}, p99 {p['p99']:.1f}, "
                         f"p99.9 {p['p99.9']:.1f}, max {p['max']:.1f} ({p['n']} frames) |")
    rec = fa["recovery_s"]
    byk = ", ".join(f"{k} {_fmt(v, '.2f')} s" for k, v in fa["recovery_max_s_by_kind"].items())
    lines += [
        "| faults: sensor back in the fusion after the fault's end | "
        + (f"median {rec['p50']:.2f} s, max {rec['max']:.2f} s; max by kind: {byk}"
           if rec.get("n") else "—")
        + f"; **{fa['stuck']} stuck** (never back before the next fault) |",
        f"| resident memory of the live process ({rss['how']}, every {rss['every_s']:g} s) | "
        f"start {_fmt(rss['start_mib'])} MiB, end {_fmt(rss['end_mib'])} MiB, max "
        f"{_fmt(rss['max_mib'])} MiB |",
        f"| memory slope, linear fit over the second half ({fit['n']} samples) | "
        + (f"{fit['slope']:+.2f} ± {fit['stderr']:.2f} MiB/hour (threshold "
           f"{rss['threshold_mib_per_hour']:g} MiB/hour): "
           + ("**flat**" if rss["flat"] else "**not flat**" if rss["judged"] else
              "not judged (a run under 10 minutes)")
           if fit.get("slope") is not None else "—") + " |",
        f"| CPU of the live process | "
        f"{_fmt(None if r['cpu_share_of_one_core'] is None else 100 * r['cpu_share_of_one_core'], '.0f')}"
        f" % of one core |",
        "",
        "Verdicts: " + "; ".join(f"{k}: {'yes' if v else 'no' if v is not None else 'not judged'}"
                                 for k, v in r["verdicts"].items()) + ".",
        "",
        "Latency is measured where the robot stands: a consumer in the soak's process reads "
        "the belief outlet, and the latency of frame k is its receipt minus the frame's end "
        "(both on the one monotonic LSL clock of the machine). A frame can go out no sooner "
        "than its end and waits for its data (the 30 Hz Kinect shows that a frame is over "
        "only with its next sample) or for the grace of 50 ms; during a fault the sensor's "
        "frames wait for the grace until its timeout (0.5 s).",
    ]
    if rss.get("samples"):
        lines += ["", "RSS over time (MiB; every tenth sample):", "",
                  "| session s | RSS (MiB) |", "|---:|---:|"]
        for t, m in rss["samples"][::10]:
            lines.append(f"| {t:.0f} | {m:.1f} |")
    if any(p["recovered_after_s"] is None for p in fa["each"]):
        lines += ["", "Stuck: " + "; ".join(f"{p['kind']} of {p['sensor']} at {p['start']:.1f} s"
                                            for p in fa["each"]
                                            if p["recovered_after_s"] is None) + "."]
    text = "\n".join(lines) + "\n"
    atomic_write(path, lambda f: f.write(text.encode("utf-8")))


def write_plot(r: dict, path: Path) -> bool:
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        return False
    s = np.asarray(r["rss"]["samples"]).reshape(-1, 2)
    if not s.size:
        return False
    fig, ax = plt.subplots(figsize=(8, 3.5))
    ax.plot(s[:, 0] / 60, s[:, 1], lw=1, label="RSS of `earlyturn live`")
    fit = r["rss"]["second_half_fit"]
    if fit.get("slope") is not None:
        t = s[s[:, 0] >= fit["from_s"], 0]
        ax.plot(t / 60, fit["intercept_mib"] + fit["slope"] * t / 3600, "k--", lw=1,
                label=f"second-half fit {fit['slope']:+.2f} MiB/h")
    for f in r["faults"]["each"]:
        ax.axvline(f["start"] / 60, color="0.85", lw=0.5, zorder=0)
    ax.set_xlabel("session minutes (grey: faults)")
    ax.set_ylabel("MiB")
    ax.set_title("Soak of earlyturn live (simulated streams, loopback LSL)")
    ax.legend(loc="lower right")
    fig.tight_layout()
    atomic_write(path, lambda f: fig.savefig(f, format="png", dpi=110))
    plt.close(fig)
    return True


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--minutes", type=float, default=30.0, help="session minutes (30)")
    ap.add_argument("--seed", type=int, default=3, help="data and fault schedule seed")
    ap.add_argument("--sample-every", type=float, default=10.0, metavar="S",
                    help="seconds between RSS samples (10)")
    ap.add_argument("--threshold", type=float, default=1.0, metavar="MIB_PER_HOUR",
                    help="largest second-half RSS slope that counts as flat (1 MiB/hour)")
    ap.add_argument("--lead", type=float, default=20.0,
                    help="seconds for `earlyturn live` to start and connect before frame 0")
    ap.add_argument("--models", type=Path, default=None)
    ap.add_argument("--recording", type=Path, default=None)
    ap.add_argument("--out", type=Path, default=RESULTS, help="folder of the results files")
    ap.add_argument("--strict", action="store_true", help="exit 1 when a verdict fails")
    args = ap.parse_args()
    if not args.minutes > 0:
        ap.error("--minutes must be > 0")
    r = run(args)
    args.out.mkdir(parents=True, exist_ok=True)
    atomic_write(args.out / "soak_live.json",
                 lambda f: f.write(json.dumps(r, indent=1).encode()))
    write_markdown(r, args.out / "soak_live.md")
    plotted = write_plot(r, args.out / "soak_live_rss.png")
    print((args.out / "soak_live.md").read_text())
    print(f"wrote {args.out / 'soak_live.json'}, soak_live.md"
          + (", soak_live_rss.png" if plotted else ""))
    if r["live_summary"] is None and r["frames"]["received"] == 0:
        sys.exit(2)
    if args.strict and not all(v is not False for v in r["verdicts"].values()):
        sys.exit(1)


if __name__ == "__main__":
    main()
