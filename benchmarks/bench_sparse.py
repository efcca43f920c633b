"""Speed of the sparse core (evidence.SparseMass) against per-mass library loops, side by side in one process.

Workload (issue 12, "Sparse core"): a frame of 32 hypotheses, 4 sources,
each with 16 focal sets per frame, Dempster's rule and the conflict K over
10,000 frames. Every source and frame has Ω and 15 other distinct focal
sets drawn at random: sizes 1, 2, 3, 4 with probabilities 1/2, 1/4, 1/8,
1/8 over random hypotheses (a handful of small sets and the ignorance, as
classifiers' and experts' masses over many classes look), masses from a flat
Dirichlet. The same masses go to every implementation.

Contenders, each giving the Dempster combination and K of every frame:

- earlyturn, one fold: ``c = ev.combine(ms, rule="conjunctive")``,
  ``K = c.mass(())``, ``c.normalize()`` (Dempster's rule is the normalised
  conjunctive rule, and K is its mass on ∅, as the peers' loops compute it);
- earlyturn, two calls: ``ev.combine(ms)`` and ``ev.conflict(ms)`` (``conflict``
  on the masses just combined reads the K of their fold instead of folding
  again: one fold);
- earlyturn ``Fusion.run`` with the four masses as sources (one Dempster
  node: the fused masses and K from one fold, the engine's overhead included);
- the same one fold on the numpy route (``EVIDENCE_JIT=0``: no numba);
- per-frame loops of pybelief (``combine_conjunctive`` three times, K its
  mass on ∅, then the normalisation) and pyds (``combine_conjunctive(...,
  normalization=False)``, K, ``normalize()``): the fastest way each library
  gives both, timed on ``--loop-frames`` frames and scaled linearly;
- "validation included": earlyturn building its ``SparseMass`` objects from
  the raw arrays inside the timed region, against pybelief building its
  per-frame masses from the same arrays.

A peer that is not installed is left out (``pip install -e '.[bench]'``); if
neither is, the loop is a pure-Python frozenset dict fold (the oracle's
algorithm), labelled so. Agreement (not timed): our Dempster masses and K
against each peer on the loop frames, the compiled against the numpy route,
dense ``Mass`` against ``SparseMass`` (the same workload on frames where both
fit, n = 6 ... 20), and the same workload on a frame of 64 hypotheses.

Run:  ``.venv/bin/python benchmarks/bench_sparse.py --out benchmarks/results/sparse.md``
(about a minute; the JSON goes next to the Markdown); ``--quick`` for a smoke run.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _machine import cpu_name  # noqa: E402

import evidence as ev  # noqa: E402
from evidence import _jit, _sparse_jit  # noqa: E402
from evidence.sources import EvidenceSource  # noqa: E402

FRAMES = 10_000
N = 32
SOURCES = 4
FOCAL = 16


def race(fns: dict[str, Callable[[], object]], repeat: int) -> dict[str, float]:
    """Best wall time per contender over ``repeat`` rounds, the contenders interleaved round by round.

    On a shared machine the load drifts; alternating the contenders exposes
    them to the same drift, so their ratio is steadier than their times.
    """
    for fn in fns.values():
        fn()   # warm-up: compilation (cached on disk), imports, the allocator
    times: dict[str, list[float]] = {k: [] for k in fns}
    for _ in range(repeat):
        for name, fn in fns.items():
            t0 = time.perf_counter()
            fn()
            times[name].append(time.perf_counter() - t0)
    return {k: min(v) for k, v in times.items()}


def workload(rng: np.random.Generator, frames: int, n: int = N, sources: int = SOURCES,
             focal: int = FOCAL, agree: float = 0.0) -> tuple[list[np.ndarray], list[np.ndarray]]:
    """Per source, ``focal`` uint64 focal sets ``(frames, F)`` (Ω first, the others distinct) and their masses.

    Sizes 1, 2, 3, 4 with probabilities 1/2, 1/4, 1/8, 1/8, hypotheses drawn
    without replacement; a row's sets are the first ``focal - 1`` distinct
    ones of a batch of candidates (drawn again in the rare row that runs out).
    With ``agree > 0`` each candidate also holds the frame's "true" class
    (one per frame, the same for every source) with that probability: sources
    that agree, so less conflict and more focal sets in the combination.
    """
    full = np.uint64((1 << n) - 1)
    bits = np.uint64(1) << np.arange(n, dtype=np.uint64)
    keys, vals = [], []

    def candidates(rows: int, count: int) -> np.ndarray:
        size = rng.choice([1, 2, 3, 4], p=[0.5, 0.25, 0.125, 0.125], size=(rows, count))
        order = np.argsort(rng.random((rows, count, n)), axis=-1)       # a random permutation per candidate
        take = np.arange(n) < size[..., None]                            # its first `size` hypotheses
        chosen = np.zeros((rows, count, n), dtype=bool)
        np.put_along_axis(chosen, order, take, axis=-1)
        return np.bitwise_or.reduce(np.where(chosen, bits, np.uint64(0)), axis=-1)

    truth = bits[rng.integers(0, n, frames)]
    for _ in range(sources):
        k = np.empty((frames, focal), np.uint64)
        k[:, 0] = full
        cand = candidates(frames, 3 * focal)
        if agree:
            cand = np.where(rng.random(cand.shape) < agree, cand | truth[:, None], cand)
        for t in range(frames):
            row = list(dict.fromkeys(a for a in cand[t].tolist() if a != int(full)))[:focal - 1]
            while len(row) < focal - 1:
                more = candidates(1, 3 * focal)[0].tolist()
                row = list(dict.fromkeys(row + [a for a in more if a != int(full)]))[:focal - 1]
            k[t, 1:] = row
        keys.append(k)
        vals.append(rng.dirichlet(np.ones(focal), size=frames))
    return keys, vals


class _Prebuilt(EvidenceSource):
    """A context-only source that hands the fusion its prebuilt masses (to time the engine on the same masses)."""

    needs_input = False

    def __init__(self, name: str, mass: ev.SparseMass) -> None:
        self.name, self.frame, self._m = name, mass.frame, mass

    def evaluate(self, x, *, mask=None, state=None):
        return self._m


def machine() -> dict[str, str]:
    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
    import numba
    out = {"cpu": cpu_name(), "logical_cpus": str(os.cpu_count()), "load_average_at_start": f"{load:.1f}",
           "python": platform.python_version(), "numpy": np.__version__, "numba": numba.__version__}
    for mod, name in (("pybelief", "pybelief"), ("pyds", "py_dempster_shafer")):
        try:
            from importlib.metadata import version
            __import__(mod)
            out[name] = version(name)
        except Exception:  # noqa: BLE001 - not installed: say so
            out[name] = "not installed"
    return out


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=FRAMES)
    parser.add_argument("--loop-frames", type=int, default=500, help="frames the per-mass loops are timed on")
    parser.add_argument("--repeat", type=int, default=7)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--quick", action="store_true", help="tiny sizes, 2 repeats (smoke test)")
    parser.add_argument("--out", default=None, help="also write the Markdown table here (and .json beside it)")
    args = parser.parse_args(argv)
    frames = 400 if args.quick else args.frames
    loop_frames = min(frames, 40 if args.quick else args.loop_frames)
    repeat = 2 if args.quick else args.repeat
    rng = np.random.default_rng(args.seed)
    mach = machine()
    print(f"machine: {mach}", flush=True)

    frame = ev.Frame([f"h{i}" for i in range(N)])
    keys, vals = workload(rng, frames)
    masses = [ev.SparseMass(frame, k, v) for k, v in zip(keys, vals)]
    fusion = ev.Fusion(frame, [_Prebuilt(f"s{j}", m) for j, m in enumerate(masses)])
    w = f"Dempster + K, {SOURCES} sources x {FOCAL} focal sets, n = {N}, {frames:,} frames"
    rows: list[dict] = []
    ratios: list[dict] = []

    def row(impl: str, seconds: float, note: str = "") -> None:
        rows.append({"workload": w, "implementation": impl, "ms": seconds * 1e3, "note": note})
        print(f"{impl:<78} {seconds * 1e3:11.3f} ms  {note}", flush=True)

    def one_fold(ms=masses):
        c = ev.combine(ms, rule="conjunctive")
        return c.normalize(), c.mass(())

    def two_calls():
        return ev.combine(masses), ev.conflict(masses)

    def built():
        return one_fold([ev.SparseMass(frame, k, v) for k, v in zip(keys, vals)])

    def numpy_route():
        was, _jit.ENABLED = _jit.ENABLED, False
        try:
            return one_fold()
        finally:
            _jit.ENABLED = was

    # -- the peers' per-mass loops ------------------------------------------------------
    sub = range(loop_frames)
    peers: dict[str, Callable[[], object]] = {}
    names = frame.hypotheses
    try:
        import pybelief

        pb = [[pybelief.MassFunction(names, {int(a): float(x) for a, x in zip(k[t], v[t])})
               for k, v in zip(keys, vals)] for t in sub]

        def pybelief_loop(out=None):
            for t, ms in enumerate(pb):
                acc = ms[0]
                for m in ms[1:]:
                    acc = acc.combine_conjunctive(m)
                fm = acc.focal_elements()
                K = fm.pop(0, 0.0)
                fused = {a: x / (1.0 - K) for a, x in fm.items()}
                if out is not None:
                    out.append((fused, K))

        def pybelief_build():
            for t in sub:
                acc = None
                for k, v in zip(keys, vals):
                    m = pybelief.MassFunction(names, {int(a): float(x) for a, x in zip(k[t], v[t])})
                    acc = m if acc is None else acc.combine_conjunctive(m)
                fm = acc.focal_elements()
                K = fm.pop(0, 0.0)
                {a: x / (1.0 - K) for a, x in fm.items()}

        peers["pybelief per-mass loop"] = pybelief_loop
    except ImportError:
        pybelief_loop = pybelief_build = None
    try:
        import pyds

        def fs(a: int) -> frozenset:
            return frozenset(names[i] for i in range(N) if a >> i & 1)

        pd = [[pyds.MassFunction({fs(int(a)): float(x) for a, x in zip(k[t], v[t])}) for k, v in zip(keys, vals)]
              for t in sub]

        def pyds_loop(out=None):
            for ms in pd:
                c = ms[0].combine_conjunctive(ms[1:], normalization=False)
                K = c.get(frozenset(), 0.0)
                c.normalize()
                if out is not None:
                    out.append((c, K))

        peers["pyds per-mass loop"] = pyds_loop
    except ImportError:
        pyds_loop = None
    if not peers:   # neither library here: the oracle's algorithm, a frozenset dict fold in plain Python
        fd = [[{frozenset(names[i] for i in range(N) if int(a) >> i & 1): float(x) for a, x in zip(k[t], v[t])}
               for k, v in zip(keys, vals)] for t in sub]

        def dict_loop(out=None):
            for ms in fd:
                acc = ms[0]
                for m in ms[1:]:
                    nxt: dict = {}
                    for a, x in acc.items():
                        for b, y in m.items():
                            c = a & b
                            nxt[c] = nxt.get(c, 0.0) + x * y
                    acc = nxt
                K = acc.pop(frozenset(), 0.0)
                fused = {a: x / (1.0 - K) for a, x in acc.items()}
                if out is not None:
                    out.append((fused, K))

        peers["pure-Python frozenset dict loop (pybelief and pyds not installed)"] = dict_loop

    contenders = {
        "one": one_fold, "two": two_calls, "fusion": lambda: fusion.run({}, n_frames=frames), "built": built,
        **{name: fn for name, fn in peers.items()},
    }
    if pybelief_build is not None:
        contenders["pybelief+build"] = pybelief_build
    t = race(contenders, repeat)
    t_np = race({"numpy": numpy_route}, max(1, min(repeat, 2)))["numpy"]
    scale = frames / loop_frames
    peer_t = {name: t[name] * scale for name in peers}
    fastest_name = min(peer_t, key=peer_t.get)
    fastest = peer_t[fastest_name]
    jit = _sparse_jit.available()
    row("earlyturn one fold: combine(rule='conjunctive'), K = m(∅), normalize()", t["one"],
        "compiled kernels" if jit else "numpy route (no numba)")
    row("earlyturn two calls: ev.combine (Dempster) + ev.conflict (which reads the fold's K)", t["two"])
    row("earlyturn Fusion.run (one Dempster node: fused masses and K)", t["fusion"])
    row("earlyturn one fold, numpy route (EVIDENCE_JIT=0)", t_np)
    row("earlyturn one fold, SparseMass built from the raw arrays (validation included)", t["built"])
    for name in peers:
        row(name, peer_t[name], f"timed on {loop_frames} frames, scaled")
    if pybelief_build is not None:
        row("pybelief per-mass loop, building its masses from the arrays", t["pybelief+build"] * scale,
            f"timed on {loop_frames} frames, scaled")

    def ratio(what: str, value: float, target: float | None) -> None:
        met = None if target is None else bool(value >= target)
        ratios.append({"workload": w, "ratio": what, "value": value,
                       "target": None if target is None else f">= {target:g}", "met": met})
        print(f"{what:<90} {value:10.1f}   target {'(info)' if target is None else f'>= {target:g}'}", flush=True)

    peer = fastest_name.split(" per-mass")[0]
    ratio(f"fastest per-mass loop ({peer}) / earlyturn two calls (ev.combine + ev.conflict)", fastest / t["two"],
          100)
    ratio(f"fastest per-mass loop ({peer}) / earlyturn one fold (conjunctive, K, normalize)", fastest / t["one"],
          100)
    ratio(f"fastest per-mass loop ({peer}) / earlyturn Fusion.run", fastest / t["fusion"], 100)
    ratio("fastest per-mass loop / earlyturn numpy route (no numba)", fastest / t_np, None)
    if pybelief_build is not None:
        ratio("pybelief loop building its masses / earlyturn building its masses (validation included)",
              t["pybelief+build"] * scale / t["built"], None)
    for name in peers:
        if name != fastest_name:
            ratio(f"{name} / earlyturn one fold", peer_t[name] / t["one"], None)

    # -- sensitivity: sources that agree (less conflict, more focal sets) -----------------------
    ka, va = workload(rng, frames, agree=0.5)
    ma = [ev.SparseMass(frame, k, v) for k, v in zip(ka, va)]
    wa = f"same, sources that agree (a shared class in half their focal sets), {frames:,} frames"
    sens = {"ours": lambda: (ev.combine(ma), ev.conflict(ma))}
    if pybelief_loop is not None:
        pba = [[pybelief.MassFunction(names, {int(a): float(x) for a, x in zip(k[t], v[t])})
                for k, v in zip(ka, va)] for t in sub]

        def pybelief_agree():
            for ms in pba:
                acc = ms[0]
                for m in ms[1:]:
                    acc = acc.combine_conjunctive(m)
                fm = acc.focal_elements()
                K = fm.pop(0, 0.0)
                {a: x / (1.0 - K) for a, x in fm.items()}

        sens["pybelief"] = pybelief_agree
    ts = race(sens, max(1, repeat // 2))
    Ka = ev.conflict(ma)
    rows.append({"workload": wa, "implementation": "earlyturn two calls: ev.combine + ev.conflict",
                 "ms": ts["ours"] * 1e3, "note": f"mean K {float(np.mean(Ka)):.3f} (main workload: "
                                                 f"{float(np.mean(ev.conflict(masses))):.3f}); "
                                                 f"{float(np.mean(np.sum(ev.combine(ma).values > 0, -1))):.0f} "
                                                 "focal sets per fused mass on average"})
    print(f"{wa}: ours {ts['ours'] * 1e3:.3f} ms, mean K {float(np.mean(Ka)):.3f}", flush=True)
    if "pybelief" in ts:
        rows.append({"workload": wa, "implementation": "pybelief per-mass loop", "ms": ts["pybelief"] * scale * 1e3,
                     "note": f"timed on {loop_frames} frames, scaled"})
        ratios.append({"workload": wa, "ratio": "pybelief per-mass loop / earlyturn two calls",
                       "value": ts["pybelief"] * scale / ts["ours"], "target": None, "met": None})
        print(f"  pybelief {ts['pybelief'] * scale * 1e3:.3f} ms, ratio {ts['pybelief'] * scale / ts['ours']:.1f}",
              flush=True)

    # -- agreement (not timed) ------------------------------------------------------------
    agree: dict[str, float] = {}
    fused, K = one_fold()
    d2, K2 = two_calls()
    agree["one fold vs ev.combine + ev.conflict"] = max(
        _diff(fused, d2), float(np.max(np.abs(K - K2))))
    tr = fusion.run({}, n_frames=frames)
    agree["Fusion.run vs one fold"] = max(_diff(tr.fused, fused), float(np.max(np.abs(tr.conflict - K))))
    fnp, Knp = numpy_route()
    agree["compiled vs numpy route"] = max(_diff(fused, fnp), float(np.max(np.abs(K - Knp))))
    for name, loop in (("pybelief", pybelief_loop), ("pyds", pyds_loop)):
        if loop is None:
            continue
        out: list = []
        (loop if name == "pybelief" else loop)(out)
        worst = 0.0
        for tt, (mf, k) in enumerate(out):
            ours = fused[tt].to_dict()
            theirs = ({frame.subset(a): x for a, x in mf.items()} if name == "pybelief" else dict(mf))
            for key in ours.keys() | theirs.keys():
                worst = max(worst, abs(ours.get(key, 0.0) - theirs.get(key, 0.0)))
            worst = max(worst, abs(float(K[tt]) - k))
        agree[f"{name} vs earlyturn on {loop_frames} frames"] = worst
    dense_cases = [(6, 400), (10, 100), (14, 20), (20, 2)] if args.quick else [(6, 2000), (10, 500), (14, 100),
                                                                               (20, 4)]
    for n, fr in dense_cases:
        f = ev.Frame([f"h{i}" for i in range(n)])
        k, v = workload(rng, fr, n=n)
        sm = [ev.SparseMass(f, a, b) for a, b in zip(k, v)]
        dm = [m.to_dense() for m in sm]
        agree[f"dense Mass vs SparseMass, n = {n}, {fr} frames"] = max(
            float(np.max(np.abs(ev.combine(sm).to_dense().values - ev.combine(dm).values))),
            float(np.max(np.abs(ev.conflict(sm) - ev.conflict(dm)))))
    for name, value in agree.items():
        print(f"agreement: {name:<60} {value:.3g}", flush=True)
    worst_dense = max(v for k, v in agree.items() if k.startswith("dense"))
    ratios.append({"workload": "dense Mass vs SparseMass where both fit (n = 6 ... 20)",
                   "ratio": "largest difference of a mass or K", "value": worst_dense, "target": "<= 1e-12",
                   "met": bool(worst_dense <= 1e-12)})

    # -- a frame of 64 hypotheses ----------------------------------------------------------
    f64 = ev.Frame([f"h{i}" for i in range(64)])
    fr64 = 400 if args.quick else 2000
    k64, v64 = workload(rng, fr64, n=64)
    m64 = [ev.SparseMass(f64, a, b) for a, b in zip(k64, v64)]
    t64 = race({"64": lambda: one_fold(m64)}, repeat)["64"]
    f64d, K64 = one_fold(m64)
    rows.append({"workload": f"Dempster + K, {SOURCES} sources x {FOCAL} focal sets, n = 64, {fr64:,} frames",
                 "implementation": "earlyturn one fold", "ms": t64 * 1e3, "note": ""})
    print(f"n = 64, {fr64} frames: {t64 * 1e3:.3f} ms", flush=True)
    if pybelief_loop is not None:
        worst = 0.0
        for tt in range(min(20, fr64)):
            acc = None
            for a, b in zip(k64, v64):
                m = pybelief.MassFunction(f64.hypotheses, {int(x): float(y) for x, y in zip(a[tt], b[tt])})
                acc = m if acc is None else acc.combine_conjunctive(m)
            fm = acc.focal_elements()
            kk = fm.pop(0, 0.0)
            ours = {int(x): y for x, y in zip(f64d.focal[tt].tolist(), f64d.values[tt].tolist()) if y}
            theirs = {a: x / (1.0 - kk) for a, x in fm.items()}
            worst = max([worst, abs(float(K64[tt]) - kk)]
                        + [abs(ours.get(a, 0.0) - theirs.get(a, 0.0)) for a in ours.keys() | theirs.keys()])
        agree["pybelief vs earlyturn, n = 64, 20 frames"] = worst
        print(f"agreement: n = 64 vs pybelief {worst:.3g}", flush=True)

    if args.out:
        _write(Path(args.out), argv, mach, frames, loop_frames, repeat, jit, rows, ratios, agree)
    return 0


def _diff(a: ev.SparseMass, b: ev.SparseMass) -> float:
    """Largest difference of the mass of any subset between two sparse masses of one batch shape."""
    from evidence._sparse import _merge_rows
    fa, va = a._rows()
    fb, vb = b._rows()
    keys = np.concatenate([fa, fb], axis=1)
    _, (x, y) = _merge_rows(keys, np.concatenate([va, 0 * vb], axis=1), np.concatenate([0 * va, vb], axis=1))
    return float(np.max(np.abs(x - y)))


def _write(md: Path, argv, mach, frames, loop_frames, repeat, jit, rows, ratios, agree) -> None:
    from evidence.files import atomic_write_text

    cmd = f".venv/bin/python benchmarks/bench_sparse.py {' '.join(argv if argv is not None else sys.argv[1:])}"
    doc = (__doc__ or "").split("\n\n")
    lines = [
        "# Sparse core benchmark",
        "",
        f"Machine: {mach['cpu']}, {mach['logical_cpus']} logical CPUs (shared), load average "
        f"{mach['load_average_at_start']} at start; Python {mach['python']}, numpy {mach['numpy']}, numba "
        f"{mach['numba']}; pybelief {mach['pybelief']}, pyds (py_dempster_shafer) {mach['py_dempster_shafer']}.",
        "",
        f"Command: `{cmd.strip()}`",
        "",
        f"Every time is the best of {repeat} rounds, the contenders interleaved round by round; the per-mass loops "
        f"were timed on {loop_frames} frames and scaled linearly to {frames:,} (their cost is linear in the frames). "
        f"earlyturn's compiled sparse kernels (numba): {'on' if jit else 'off'}. One thread everywhere.",
        "",
        doc[1].replace("\n", " ") if len(doc) > 1 else "",
        "",
        "| workload | implementation | time (ms) | note |",
        "|---|---|---:|---|",
    ]
    for r in rows:
        lines.append(f"| {r['workload']} | {r['implementation']} | {r['ms']:.3f} | {r['note']} |")
    lines += ["", "| workload | ratio | value | target | met |", "|---|---|---:|---|---|"]
    for r in ratios:
        value = f"{r['value']:.3g}" if r["value"] < 1e-3 else f"{r['value']:.1f}"
        met = "" if r["met"] is None else ("yes" if r["met"] else "**no**")
        lines.append(f"| {r['workload']} | {r['ratio']} | {value} | {r['target'] or '(info)'} | {met} |")
    lines += ["", "Agreement (largest difference of any mass or K; not timed):", ""]
    lines += [f"- {k}: {v:.3g}" for k, v in agree.items()]
    lines += ["", "pybelief normalises by `1 - K`, which loses digits as K nears 1 (the main workload's K is "
              "about 0.99: independent sources over 32 classes rarely agree); earlyturn, like pyds, divides by the "
              "sum of the non-empty masses, hence the 1e-12 against pybelief and 1e-15 against pyds."]
    atomic_write_text(md, "\n".join(lines) + "\n", parents=True)
    atomic_write_text(md.with_suffix(".json"), json.dumps(
        {"command": cmd.strip(), "machine": mach, "frames": frames, "loop_frames": loop_frames, "repeat": repeat,
         "compiled_kernels": jit, "rows": rows, "ratios": ratios, "agreement": agree}, indent=2) + "\n",
        parents=True)


if __name__ == "__main__":
    raise SystemExit(main())
