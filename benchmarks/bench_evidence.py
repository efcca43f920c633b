"""Speed of the evidence core against its peers, side by side in one process.

Workloads (issue 2, "Speed"):

1. Dempster's rule of 4 sources on a binary frame over 100,000 frames (one
   batched mass per source): earlyturn vs a hand-written numpy closed form,
   torchbelief's batched call, and per-frame loops of pyds and pybelief;
   timed twice, "cold" (each contender's turn starts with the caches full of
   the others' data) and "warm" (the best of six calls in a row per turn, as
   back-to-back calls run). earlyturn uses its compiled kernels where numba is installed
   (``EVIDENCE_JIT=0`` times the numpy route instead).
2. Dempster's rule of two masses with every focal set at n = 12 and n = 20:
   earlyturn vs a plain numpy FMT and torchbelief (n <= 16 only).
3. bel and pl of every subset at n = 10 (one mass, and a batch of 1,000):
   earlyturn vs torchbelief, a plain numpy FMT, pyds and pybelief.

Every figure is the best of ``--repeat`` runs (the machine is shared, so the
minimum is the least noisy estimate); ratios are computed from those minima.
Per-frame library loops are timed on ``--loop-frames`` frames and scaled to
100,000 (their cost is linear in the frames). Inputs are built before timing
for every library, so the times are the combination alone -- except in the
rows labelled "validation included": there earlyturn builds its validated
``Mass(frame, values)`` objects from the raw arrays inside the timed region
(torchbelief is always timed from raw tensors, which it does not validate),
and pybelief builds its per-frame masses from the arrays. Workload 1's
headline ratios are given both ways, each labelled.

Run:  ``.venv/bin/python benchmarks/bench_evidence.py`` (about a minute);
``--quick`` for a smoke run. The table goes to stdout and, with ``--out``, to
a Markdown file.
"""

from __future__ import annotations

import argparse
import os
import platform
import sys
import time
from collections.abc import Callable

import numpy as np

import evidence as ev
from evidence import _jit

FRAMES = 100_000


def best(fn: Callable[[], object], repeat: int, number: int = 1) -> float:
    """Best (minimum) wall time per call of ``number`` calls, over ``repeat`` runs."""
    return race({"_": fn}, repeat, number)["_"]


def race(fns: dict[str, Callable[[], object]], repeat: int, number: int = 1,
         warm: bool = False) -> dict[str, float]:
    """Like :func:`best` for several implementations, interleaved round by round.

    On a shared machine the load drifts; timing the contenders in alternation
    exposes them to the same drift, so their ratio is steadier than if each
    were timed in its own block. The price: each contender starts its turn
    with caches full of the previous one's data ("cold"). With ``warm=True``
    each turn times :data:`WARM_CALLS` calls in a row and keeps the best, as
    back-to-back calls (``timeit``) run: on this VM a memory-bound call gets
    faster over its first four or five repetitions after another workload
    (2.8, 2.5, 1.8, 1.5, 1.2, 1.1 ms), more than one warm-up call shows.
    """
    for fn in fns.values():
        fn()  # warm-up (imports, caches, allocator)
    times: dict[str, list[float]] = {k: [] for k in fns}
    for _ in range(repeat):
        for name, fn in fns.items():
            for _ in range(WARM_CALLS if warm else 1):
                t0 = time.perf_counter()
                for _ in range(number):
                    fn()
                times[name].append((time.perf_counter() - t0) / number)
    return {k: min(v) for k, v in times.items()}


#: Calls in a row per turn of a warm :func:`race`.
WARM_CALLS = 6


# ---------------------------------------------------------------------------
# plain numpy baselines (what one would write by hand)
# ---------------------------------------------------------------------------
def numpy_binary_dempster(ms: list[np.ndarray]) -> np.ndarray:
    """Closed form on [m(∅), m(a), m(b), m(Ω)]: q products, then normalise."""
    qa = ms[0][:, 1] + ms[0][:, 3]
    qb = ms[0][:, 2] + ms[0][:, 3]
    qo = ms[0][:, 3].copy()
    for m in ms[1:]:
        qa *= m[:, 1] + m[:, 3]
        qb *= m[:, 2] + m[:, 3]
        qo *= m[:, 3]
    s = qa + qb - qo
    out = np.empty((ms[0].shape[0], 4))
    out[:, 0] = 0.0
    out[:, 1] = (qa - qo) / s
    out[:, 2] = (qb - qo) / s
    out[:, 3] = qo / s
    return out


def _fmt(x: np.ndarray, sup: bool, inverse: bool) -> np.ndarray:
    x = x.copy()
    size = x.shape[-1]
    n = size.bit_length() - 1
    for i in range(n):
        v = x.reshape(x.shape[:-1] + (size >> (i + 1), 2, 1 << i))
        a, b = (v[..., 0, :], v[..., 1, :]) if sup else (v[..., 1, :], v[..., 0, :])
        if inverse:
            a -= b
        else:
            a += b
    return x


def numpy_fmt_dempster(m1: np.ndarray, m2: np.ndarray) -> np.ndarray:
    q = _fmt(m1, True, False) * _fmt(m2, True, False)
    m = _fmt(q, True, True)
    m[..., 0] = 0.0
    m /= m.sum(axis=-1, keepdims=True)
    return m


def numpy_bel_pl(m: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    b = _fmt(m, False, False)
    return b - m[..., :1], b[..., -1:] - b[..., ::-1]


# ---------------------------------------------------------------------------
def random_masses(rng: np.random.Generator, shape: tuple[int, ...], size: int) -> np.ndarray:
    v = rng.gamma(1.0, size=shape + (size,))
    v[..., 0] = 0.0
    return v / v.sum(axis=-1, keepdims=True)


def machine() -> str:
    cpu = platform.processor() or platform.machine()
    try:
        with open("/proc/cpuinfo") as fh:
            for line in fh:
                if line.startswith("model name"):
                    cpu = line.split(":", 1)[1].strip()
                    break
    except OSError:
        pass
    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
    import torch
    return (f"{cpu}, {os.cpu_count()} logical CPUs, load average {load:.1f} at start; "
            f"Python {platform.python_version()}, numpy {np.__version__}, torch {torch.__version__} "
            f"({torch.get_num_threads()} threads)")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeat", type=int, default=7)
    parser.add_argument("--loop-frames", type=int, default=2000)
    parser.add_argument("--quick", action="store_true", help="tiny sizes, 2 repeats (smoke test)")
    parser.add_argument("--out", default=None, help="also write the Markdown table here")
    args = parser.parse_args(argv)

    import pybelief
    import pyds
    import torch
    import torchbelief as tb

    repeat = 2 if args.quick else args.repeat
    frames = 2000 if args.quick else FRAMES
    loop_frames = 200 if args.quick else args.loop_frames
    rng = np.random.default_rng(0)
    rows: list[tuple[str, str, float, str]] = []

    def row(workload: str, impl: str, seconds: float, note: str = "") -> None:
        rows.append((workload, impl, seconds, note))
        print(f"{workload:<44} {impl:<34} {seconds * 1e3:10.3f} ms  {note}", flush=True)

    # -- 1. binary frame, 4 sources, 100k frames --------------------------------------
    w1 = f"Dempster, 4 sources, binary frame, {frames:,} frames"
    f2 = ev.Frame(["operating", "requesting"])
    arrays = [random_masses(rng, (frames,), 4) for _ in range(4)]
    masses = [ev.Mass(f2, a) for a in arrays]
    tframe = tb.Frame(2, ["operating", "requesting"])
    tens = [torch.from_numpy(a) for a in arrays]
    names = {1: ("operating",), 2: ("requesting",), 3: ("operating", "requesting")}
    sub = [a[:loop_frames] for a in arrays]
    pyds_ms = [[pyds.MassFunction({names[j]: float(a[t, j]) for j in (1, 2, 3) if a[t, j] > 0})
                for a in sub] for t in range(loop_frames)]
    pb_ms = [[pybelief.MassFunction(["operating", "requesting"],
                                    {j: float(a[t, j]) for j in (1, 2, 3) if a[t, j] > 0})
              for a in sub] for t in range(loop_frames)]

    def pyds_loop() -> None:
        for ms in pyds_ms:
            ms[0].combine_conjunctive(ms[1:])

    def pybelief_loop() -> None:
        for ms in pb_ms:
            acc = ms[0]
            for m in ms[1:]:
                acc = acc.combine_dempster(m)

    def pybelief_loop_from_arrays() -> None:
        # what a per-frame user pays: build the masses from the arrays, then combine
        for t in range(loop_frames):
            acc = None
            for a in sub:
                m = pybelief.MassFunction(["operating", "requesting"],
                                          {j: float(a[t, j]) for j in (1, 2, 3) if a[t, j] > 0})
                acc = m if acc is None else acc.combine_dempster(m)

    # all in one interleaved race, so that every ratio sees the same load; twice: cold
    # (each turn starts after the others trashed the caches) and warm (best of calls in a row)
    def ours_numpy() -> None:
        was, _jit.ENABLED = _jit.ENABLED, False   # what EVIDENCE_JIT=0 (or no numba) runs
        try:
            ev.combine(masses)
        finally:
            _jit.ENABLED = was

    contenders = {
        "ours": lambda: ev.combine(masses),
        "ours_numpy": ours_numpy,
        "numpy": lambda: numpy_binary_dempster(arrays),
        "build": lambda: ev.combine([ev.Mass(f2, a) for a in arrays]),
        "torch": lambda: tb.combine(tens, tframe, rule="dempster"),
        "pyds": pyds_loop,
        "pybelief": pybelief_loop,
        "pybelief+build": pybelief_loop_from_arrays,
    }
    scale = frames / loop_frames
    ratios = []
    for mode in ("cold", "warm"):
        t = race(contenders, repeat * 2, warm=mode == "warm")
        t_ours, t_np, t_tb = t["ours"], t["numpy"], t["torch"]
        t_pyds, t_pb = t["pyds"] * scale, t["pybelief"] * scale
        t_pbb = t["pybelief+build"] * scale
        w = f"{w1} ({mode})"
        t_build = t["build"]
        row(w, "earlyturn ev.combine (pre-validated Mass objects)", t_ours)
        row(w, "earlyturn ev.combine, numpy routes (EVIDENCE_JIT=0)", t["ours_numpy"])
        row(w, "numpy closed form (hand-written)", t_np)
        row(w, "earlyturn Mass(frame, values) from raw arrays + ev.combine (validation included)",
            t_build)
        row(w, "torchbelief combine (batched)", t_tb)
        row(w, "pyds per-frame loop", t_pyds, f"timed on {loop_frames} frames, scaled")
        row(w, "pybelief per-frame loop", t_pb, f"timed on {loop_frames} frames, scaled")
        row(w, "pybelief per-frame loop, building masses from arrays", t_pbb,
            f"timed on {loop_frames} frames, scaled")
        ratios += [
            (w, "earlyturn / numpy closed form (pre-validated)", t_ours / t_np, "<= 2"),
            (w, "earlyturn / numpy closed form (validation included)", t_build / t_np, "<= 2"),
            (w, "earlyturn's numpy routes / numpy closed form", t["ours_numpy"] / t_np, "(info)"),
            (w, "torchbelief / earlyturn (pre-validated)", t_tb / t_ours, ">= 25"),
            (w, "torchbelief / earlyturn (validation included)", t_tb / t_build, ">= 25"),
            (w, "fastest per-frame loop / earlyturn (pre-validated)", min(t_pyds, t_pb) / t_ours,
             ">= 500"),
            (w, "pybelief loop building its masses / earlyturn (validation included)",
             t_pbb / t_build, ">= 500"),
            (w, "torchbelief / numpy closed form", t_tb / t_np, "(info)"),
            (w, "fastest per-frame loop / numpy closed form", min(t_pyds, t_pb) / t_np, "(info)"),
        ]
    # agreement (not timed)
    ours = ev.combine(masses).values
    np.testing.assert_allclose(ours, numpy_binary_dempster(arrays), atol=1e-12)
    np.testing.assert_allclose(ours, tb.combine(tens, tframe, rule="dempster")[0].numpy(), atol=1e-12)

    # -- 2. two dense masses, n = 12 and n = 20 -----------------------------------------
    for n in (12, 20):
        w2 = f"Dempster, 2 masses, every focal set, n = {n}"
        frame = ev.Frame([f"h{i}" for i in range(n)])
        a, b = random_masses(rng, (), 1 << n), random_masses(rng, (), 1 << n)
        ma, mb = ev.Mass(frame, a), ev.Mass(frame, b)
        # short calls: many interleaved rounds, so that each contender meets a quiet moment
        reps, number = (repeat * 6, 20) if n == 12 else (max(3, repeat), 1)
        fns = {"ours": lambda: ev.combine(ma, mb), "numpy": lambda: numpy_fmt_dempster(a, b)}
        if n <= 16:
            fr = tb.Frame(n)
            ta, tb_ = torch.from_numpy(a), torch.from_numpy(b)
            fns["torch"] = lambda: tb.dempster(ta, tb_, fr)
        t = race(fns, reps, number)
        t_o, t_n = t["ours"], t["numpy"]
        row(w2, "earlyturn ev.combine", t_o)
        row(w2, "plain numpy FMT", t_n)
        np.testing.assert_allclose(ev.combine(ma, mb).values, numpy_fmt_dempster(a, b), atol=1e-12)
        ratios.append((w2, "earlyturn / numpy FMT", t_o / t_n, "<= 1.5"))
        if "torch" in t:
            row(w2, "torchbelief dempster", t["torch"])
            ratios.append((w2, "torchbelief / earlyturn", t["torch"] / t_o, "> 1"))
        else:
            row(w2, "torchbelief dempster", float("nan"), "not supported (frames of n <= 16 only)")

    # -- 3. bel and pl of every subset, n = 10 -------------------------------------------
    n = 10
    frame = ev.Frame([f"h{i}" for i in range(n)])
    fr = tb.Frame(n)
    for batch in ((), (1000,)):
        w3 = f"bel + pl of every subset, n = 10, batch {batch or '()'}"
        x = random_masses(rng, batch, 1 << n)
        m = ev.Mass(frame, x)
        tx = torch.from_numpy(x)
        number = 50 if not batch else 1
        t = race({
            # a fresh Mass per call: a Mass caches its implicability, which
            # would otherwise make every call after the first free
            "ours": lambda: (lambda mm: (mm.belief(), mm.plausibility()))(ev.Mass(frame, x, validate=False)),
            "torch": lambda: (tb.belief(tx, fr), tb.plausibility(tx, fr)),
            "numpy": lambda: numpy_bel_pl(x),
        }, repeat * (6 if not batch else 2), number)
        t_o, t_t, t_n = t["ours"], t["torch"], t["numpy"]
        row(w3, "earlyturn m.belief(), m.plausibility() (fresh Mass each call)", t_o)
        row(w3, "torchbelief belief, plausibility", t_t)
        row(w3, "plain numpy FMT (one transform for both)", t_n)
        bo, po = m.belief(), m.plausibility()
        np.testing.assert_allclose(bo, tb.belief(tx, fr).numpy(), atol=1e-12)
        np.testing.assert_allclose(po, tb.plausibility(tx, fr).numpy(), atol=1e-12)
        ratios.append((w3, "torchbelief / earlyturn", t_t / t_o, "> 1"))
        ratios.append((w3, "earlyturn / numpy FMT", t_o / t_n, "(info)"))
        if not batch:
            hyps = frame.hypotheses
            pm = pyds.MassFunction({frame.names(a): float(x[a]) for a in range(1, 1 << n) if x[a] > 0})
            t_p = best(lambda: (pm.bel(), pm.pl()), 1)
            row(w3, "pyds bel(), pl()", t_p, "1 run")
            pbm = pybelief.MassFunction(list(hyps), {a: float(x[a]) for a in range(1, 1 << n) if x[a] > 0})
            t_b = best(lambda: (pbm.belief_function(), pbm.plausibility_function()), 1)
            row(w3, "pybelief belief/plausibility_function", t_b, "1 run")
            ratios.append((w3, "fastest pure-Python library / earlyturn", min(t_p, t_b) / t_o, "(info)"))

    print()
    for workload, what, r, target in ratios:
        print(f"{workload:<44} {what:<40} {r:9.2f}   target {target}")

    if args.out:
        lines = [
            "# Evidence core benchmarks",
            "",
            f"Machine: {machine()}.",
            "",
            "Shared machine (about 8 engineers on 2 cores): every time is the best of "
            f"{repeat} runs and still noisy; compare ratios from one run, not absolute times "
            "across runs. Per-frame library loops were timed on "
            f"{loop_frames} frames and scaled linearly to {frames:,}.",
            "",
            "earlyturn's compiled binary-frame kernels (evidence._jit, numba): "
            f"{'on' if _jit.available() else 'off (numpy routes)'}. Workload 1 is timed cold (contenders "
            "interleaved call by call, so each starts with the caches full of the others' data) and "
            "warm (the best of six calls in a row per turn, as back-to-back calls run).",
            "",
            "Workload 1's headline ratios are given twice, labelled: \"pre-validated\" times "
            "`ev.combine` on `Mass` objects built (and validated) before the timed region; "
            "\"validation included\" builds `Mass(frame, values)` from the raw arrays inside it, "
            "as torchbelief is timed from raw tensors (which it does not validate).",
            "",
            f"Command: `.venv/bin/python benchmarks/bench_evidence.py {' '.join(argv or sys.argv[1:])}`",
            "",
            "| workload | implementation | time (ms) | note |",
            "|---|---|---:|---|",
        ]
        for workload, impl, sec, note in rows:
            t = "n/a" if np.isnan(sec) else f"{sec * 1e3:.3f}"
            lines.append(f"| {workload} | {impl} | {t} | {note} |")
        lines += ["", "| workload | ratio | value | target |", "|---|---|---:|---|"]
        for workload, what, r, target in ratios:
            lines.append(f"| {workload} | {what} | {r:.2f} | {target} |")
        tmp = args.out + ".tmp"
        with open(tmp, "w") as fh:
            fh.write("\n".join(lines) + "\n")
        os.replace(tmp, args.out)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
