"""Speed of the EK-NN neighbour search: the float64 search against the certified float32 one, side by side.

Workload (the main job's calls, one fold): queries ``Q`` (5500, 251) against
references ``R`` (5000, 251), ``k = 10``, float64, on two kinds of data:

- ``gaussian``: standard normal features (already standardised);
- ``prefix-stats``: :func:`predictors.prefix_stats.prefix_statistics` of
  50-channel random walks (5 statistics per channel) plus ``log t``, frames
  of 100 training and 110 test sequences, standardised with the training
  rows' mean and standard deviation as :class:`predictors.eknn.EKNN` does.

Contenders: ``predictors.eknn._neighbours_f64`` (every key from a float64
BLAS product, the search before the float32 one) and
``predictors.eknn._neighbours`` (float32 keys, certified per query, float64
for the rows that are not certified). The outputs are asserted equal (indices
and float64 distances, bit for bit). Median of ``--repeat`` runs (5), the
contenders interleaved run by run; the fallback counts are those of the
certified search.

Run:  ``OMP_NUM_THREADS=1 .venv/bin/python benchmarks/bench_eknn_search.py``
(about half a minute); ``--quick`` for a smoke run.
"""

from __future__ import annotations

import argparse
import os
import platform
import statistics
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
sys.path.insert(0, str(Path(__file__).resolve().parent.parent))
from _machine import cpu_name  # noqa: E402

from predictors.eknn import _neighbours, _neighbours_f64  # noqa: E402
from predictors.prefix_stats import prefix_statistics  # noqa: E402


def gaussian(rng: np.random.Generator, nq: int, nr: int, d: int) -> tuple[np.ndarray, np.ndarray]:
    return rng.normal(size=(nq, d)), rng.normal(size=(nr, d))


def prefix_like(rng: np.random.Generator, nq: int, nr: int, d: int) -> tuple[np.ndarray, np.ndarray]:
    """Prefix statistics of random walks at random frames, plus log t; standardised on R."""
    channels = (d - 1) // 5
    frames = 100

    def rows(n_seq: int, n_rows: int) -> np.ndarray:
        x = np.cumsum(rng.normal(size=(n_seq, frames, channels)), axis=1)
        x += rng.normal(0.0, 3.0, size=(n_seq, 1, channels))       # per-sequence offsets
        f = prefix_statistics(x)                                     # (n_seq, frames, 5 C)
        t = np.broadcast_to(np.log1p(np.arange(frames))[None, :, None], (n_seq, frames, 1))
        f = np.concatenate([f, t], axis=2).reshape(-1, 5 * channels + 1)
        return f[np.sort(rng.choice(len(f), n_rows, replace=False))]

    R = rows(100, nr)
    Q = rows(110, nq)
    mean, scale = R.mean(0), R.std(0)
    scale[~(scale > 0)] = 1.0
    return (Q - mean) / scale, (R - mean) / scale


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--repeat", type=int, default=5)
    ap.add_argument("--quick", action="store_true", help="smaller problem, 2 runs")
    args = ap.parse_args()
    nq, nr, d, k = (5500, 5000, 251, 10) if not args.quick else (1100, 1000, 251, 10)
    repeat = 2 if args.quick else args.repeat

    rng = np.random.default_rng(0)
    results = []
    for name, make in (("gaussian", gaussian), ("prefix-stats", prefix_like)):
        Q, R = make(rng, nq, nr, d)
        old_idx, old_d2 = _neighbours_f64(Q, R, k)          # warm-up and reference
        stats: dict = {}
        new_idx, new_d2 = _neighbours(Q, R, k, stats=stats)
        assert np.array_equal(old_idx, new_idx) and np.array_equal(old_d2, new_d2), name
        times: dict[str, list[float]] = {"float64": [], "certified float32": []}
        for _ in range(repeat):
            for label, fn in (("float64", _neighbours_f64), ("certified float32", _neighbours)):
                t0 = time.perf_counter()
                idx, d2 = fn(Q, R, k)
                times[label].append(time.perf_counter() - t0)
                assert np.array_equal(idx, old_idx) and np.array_equal(d2, old_d2), (name, label)
        t64 = statistics.median(times["float64"])
        t32 = statistics.median(times["certified float32"])
        results.append((name, t64, t32, stats))

    print(f"EK-NN neighbour search, Q ({nq}, {d}) x R ({nr}, {d}), k = {k}, float64; "
          f"median of {repeat} runs")
    print(f"Machine: {cpu_name()}, {os.cpu_count()} CPUs, Python {platform.python_version()}, "
          f"numpy {np.__version__}, OMP_NUM_THREADS={os.environ.get('OMP_NUM_THREADS', 'unset')}")
    print()
    print("| data | float64 search (s) | certified float32 (s) | ratio | certified by float32 keys "
          "| certified on candidates | float64 fallback rows (blocks) |")
    print("|---|---:|---:|---:|---:|---:|---:|")
    for name, t64, t32, st in results:
        rows = st["rows"]
        print(f"| {name} | {t64:.3f} | {t32:.3f} | {t64 / t32:.2f}x "
              f"| {st.get('float32_rows', 0)} / {rows} | {st.get('candidate_rows', 0)} "
              f"| {st.get('fallback_rows', 0)} ({st.get('fallback_blocks', 0)}) |")
    print()
    print("Outputs equal (indices and float64 distances, bit for bit): yes")


if __name__ == "__main__":
    main()
