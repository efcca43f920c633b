"""Benchmark of :class:`predictors.lstm.LSTMSource`: training, inference of all τ, streaming.

Three workloads at the paper's size (section VI-A: 2,151 segments of about 40
frames, 12 subjects, leave-one-subject-out):

1. training of one fold: ~1,970 segments × 40 frames × 10 features from 11
   subjects, the paper's hyper-parameters (32 units, Adam 1e-3, batch 128) and
   early stopping on 2 of the 11 subjects;
2. inference of every τ for the held-out subject (~180 segments): one
   batched forward pass, against a loop of one forward pass per segment;
3. the per-frame streaming step of three per-sensor sources (Myo, Epoc,
   Kinect, 10 features each, as ``te_10`` within each sensor), returning the
   three masses, against the same step done by ``torch.nn.LSTMCell`` under
   ``torch.no_grad`` with the same weights.

The data are synthetic (a class-dependent ramp in some channels, a per-subject
gain and offset, AR(1) noise): the timings, not the accuracies, are the point.
Ratios are taken in the same process, side by side. Run::

    .venv/bin/python benchmarks/bench_lstm.py            # writes benchmarks/results/lstm.md
    .venv/bin/python benchmarks/bench_lstm.py --quick    # a smoke run, prints only
    .venv/bin/python benchmarks/bench_lstm.py --segments PATH.npz   # plus one fold of real segments

The ``--segments`` section trains per-sensor ``te_10`` LSTMs on one
leave-one-subject-out fold of a segments file (e.g. the cached simulated
dataset of ``earlyturn run``) and records the epoch counts early stopping gives.
"""

from __future__ import annotations

import argparse
import os
import platform
import statistics
import time
from pathlib import Path

import numpy as np
import torch

from evidence._frame import Frame
from predictors.lstm import LSTMSource
from _machine import cpu_name  # benchmarks/ is on sys.path when a script runs

FRAME = Frame(["operating", "requesting"])
RESULTS = Path(__file__).resolve().parent / "results" / "lstm.md"


def make_dataset(n_subjects: int = 12, n_per_subject: int = 180, length: int = 40,
                 channels: int = 10, seed: int = 0):
    """Synthetic NaN-padded segments ``(N, L_max, C)``, labels, lengths and subjects."""
    rng = np.random.default_rng(seed)
    N = n_subjects * n_per_subject
    subjects = np.repeat(np.arange(n_subjects), n_per_subject)
    y = (rng.random(N) < 846 / 2151).astype(int)  # the paper's class balance
    lengths = np.where(y == 1, rng.integers(30, 51, N), length)
    L = int(lengths.max())
    noise = np.zeros((N, L, channels))
    eps = rng.normal(size=(N, L, channels))
    for t in range(L):  # AR(1) noise, phi = 0.8
        noise[:, t] = (0.8 * noise[:, t - 1] if t else 0.0) + 0.6 * eps[:, t]
    gain = rng.normal(1.0, 0.3, size=(n_subjects, channels))[subjects]
    offset = rng.normal(0.0, 0.5, size=(n_subjects, channels))[subjects]
    ramp = np.clip((np.arange(L)[None, :] - rng.integers(0, 10, N)[:, None]) / 20.0, 0, 1)
    signal = np.zeros((N, L, channels))
    signal[:, :, :4] = (y[:, None] * ramp)[..., None] * np.array([1.0, -0.8, 0.6, 0.5])
    X = gain[:, None, :] * signal + offset[:, None, :] + noise
    X[np.arange(L)[None, :] >= lengths[:, None]] = np.nan
    return X, y, lengths, subjects


def _median_time(fn, repeat: int, inner: int = 1) -> float:
    fn()  # warm-up
    times = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        for _ in range(inner):
            fn()
        times.append((time.perf_counter() - t0) / inner)
    return statistics.median(times)


def bench_training(X, y, lengths, subjects, test_subject: int, threads: int, max_epochs: int):
    train = subjects != test_subject
    src = LSTMSource("all", FRAME, max_epochs=max_epochs, patience=10, val_fraction=0.2,
                     seed=0, threads=threads)
    t0 = time.perf_counter()
    src.fit(X[train], y[train], lengths=lengths[train], groups=subjects[train])
    seconds = time.perf_counter() - t0
    return src, seconds


def bench_inference(src, Xte, lte, repeat: int):
    batched = _median_time(lambda: src.predict_proba(Xte, lte), repeat)
    loop = _median_time(lambda: [src.predict_proba(Xte[i:i + 1, :lte[i]]) for i in range(len(lte))],
                        max(1, repeat // 3))
    return batched, loop


def bench_streaming(frames: int, repeat: int, threads: int):
    sensors = {"myo": 10, "epoc": 10, "kinect": 10}
    X, y, lengths, subjects = make_dataset(n_subjects=4, n_per_subject=20, channels=10, seed=1)
    sources = [LSTMSource(s, FRAME, max_epochs=2, seed=i, threads=threads, channels=list(range(c)))
               .fit(X, y, lengths=lengths, groups=subjects) for i, (s, c) in enumerate(sensors.items())]
    stream = np.random.default_rng(2).normal(size=(frames, 10))

    def ours():
        for s in sources:
            s.reset()
        for x_t in stream:
            for s in sources:
                s.step(x_t)

    cells = []
    for s in sources:
        cell = torch.nn.LSTMCell(10, s.hidden_size).double()
        head = torch.nn.Linear(s.hidden_size, 2).double()
        w = s._weights
        with torch.no_grad():
            for name, key in (("weight_ih", "lstm.weight_ih_l0"), ("weight_hh", "lstm.weight_hh_l0"),
                              ("bias_ih", "lstm.bias_ih_l0"), ("bias_hh", "lstm.bias_hh_l0")):
                getattr(cell, name).copy_(torch.from_numpy(w[key]))
            head.weight.copy_(torch.from_numpy(w["head.weight"]))
            head.bias.copy_(torch.from_numpy(w["head.bias"]))
        cells.append((cell, head))
    xs = torch.from_numpy(stream)

    def torch_cells():
        with torch.no_grad():
            state = [(torch.zeros(1, 32, dtype=torch.float64), torch.zeros(1, 32, dtype=torch.float64))
                     for _ in cells]
            for x_t in xs:
                x1 = x_t[None]
                for k, (cell, head) in enumerate(cells):
                    h, c = cell(x1, state[k])
                    state[k] = (h, c)
                    torch.softmax(head(h), -1).numpy()

    old = torch.get_num_threads()
    torch.set_num_threads(threads)
    try:
        t_ours = _median_time(ours, repeat) / frames
        t_torch = _median_time(torch_cells, repeat) / frames
    finally:
        torch.set_num_threads(old)
    # equality check of the two, on the first frames (so the ratio compares equal work)
    sources[0].reset()
    ours_p = np.array([sources[0].step(x).values[[1, 2]] for x in stream[:20]])
    with torch.no_grad():
        cell, head = cells[0]
        h = c = torch.zeros(1, 32, dtype=torch.float64)
        ref = []
        for x in xs[:20]:
            h, c = cell(x[None], (h, c))
            ref.append(torch.softmax(head(h), -1)[0].numpy())
    diff = float(np.abs(ours_p - np.array(ref)).max())
    return t_ours, t_torch, diff


def bench_segments(path: str, test_subject: str | None, threads: int, max_epochs: int,
                   label: str = "") -> str:
    """One leave-one-subject-out fold of a real segments file: per-sensor ``te_10`` LSTMs.

    The features are the paper's pipeline (EWMA, normalisation on the training
    subjects, causal filter bank, top 10 encoded channels by χ² within the
    sensor, fitted on the training fold), one LSTM per sensor with the paper's
    hyper-parameters and early stopping. Returns a Markdown section.
    """
    from predictors.features import FeaturePipeline
    from predictors.segments import Segments

    seg = Segments.load(path)
    X, L, y = np.asarray(seg.X), np.asarray(seg.lengths), np.asarray(seg.y)
    subj = np.asarray(seg.subject)
    test_subject = test_subject or str(np.unique(subj)[0])
    te = subj == test_subject
    names = list(seg.channels)
    rows = ["| sensor | features | feature time | training time | epochs (best) | Adam steps | "
            "test accuracy τ = 10 / 50 / 100 % |", "|---|---|---|---|---|---|---|"]
    sources, test_feats = [], []
    for sensor in (*seg.sensor_names, "all"):
        t0 = time.perf_counter()
        pipe = FeaturePipeline("te_10", channels=None if sensor == "all" else [f"{sensor}.*"])
        ftr = pipe.fit_transform(X[~te], L[~te], y[~te], names)
        fte = pipe.transform(X[te], L[te])
        t1 = time.perf_counter()
        src = LSTMSource(sensor, FRAME, max_epochs=max_epochs, patience=10, seed=0, threads=threads)
        src.fit(ftr, y[~te], lengths=L[~te], groups=subj[~te])
        t2 = time.perf_counter()
        P = src.predict_proba(fte, L[te])
        acc = []
        for tau in (0.1, 0.5, 1.0):
            idx = np.maximum(1, np.ceil(tau * L[te] - 1e-9).astype(int)) - 1
            acc.append(float((P[np.arange(int(te.sum())), idx].argmax(-1) == y[te]).mean()))
        h = src.history_
        rows.append(f"| {sensor} | {ftr.shape[0]} × {ftr.shape[1]} × {ftr.shape[2]} | {t1 - t0:.1f} s "
                    f"| {t2 - t1:.1f} s | {h['epochs']} ({h['best_epoch']}) | {h['iterations']} | "
                    + " / ".join(f"{a:.2f}" for a in acc) + " |")
        print(rows[-1], flush=True)
        if sensor != "all":
            sources.append(src)
            test_feats.append(np.nan_to_num(fte[0, :L[te][0]]))
    T = min(len(f) for f in test_feats)

    def stream() -> None:
        for s in sources:
            s.reset()
        for t in range(T):
            for s, f in zip(sources, test_feats):
                s.step(f[t])

    per_frame = _median_time(stream, 15) / T
    return ("## One fold of a segments file\n\n"
            f"`{Path(path).name}`{' — ' + label if label else ''} ({seg!r}), test subject "
            f"{test_subject}, the other "
            f"{len(np.unique(subj)) - 1} for training (2 of them for validation). Per-sensor "
            "`te_10` features (`FeaturePipeline('te_10', channels=['<sensor>.*'])`, fitted on the "
            "training fold), one LSTM per sensor, and `all`: one LSTM on the top 10 of all "
            "channels (`FeaturePipeline('te_10')`, experiments VI-B/C); paper hyper-parameters, "
            "patience 10, at most "
            f"{max_epochs} epochs, torch threads = {threads}.\n\n" + "\n".join(rows) + "\n\n"
            f"Streaming step of the three trained sources on the test subject's first segment: "
            f"{per_frame * 1e6:.0f} µs per frame (three masses out).\n")


def machine() -> str:
    cpu = cpu_name("unknown CPU")
    return (f"{cpu}, {os.cpu_count()} logical cores (shared with other jobs: noisy), "
            f"Python {platform.python_version()}, torch {torch.__version__}, numpy {np.__version__}")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="small smoke run; prints, writes nothing")
    ap.add_argument("--threads", type=int, default=1, help="torch threads for every workload")
    ap.add_argument("--max-epochs", type=int, default=200)
    ap.add_argument("--segments", help="also train one fold of this segments .npz (per-sensor te_10)")
    ap.add_argument("--test-subject", help="test subject of that fold (default: the first)")
    ap.add_argument("--label", default="", help="what the segments file is (printed with it)")
    args = ap.parse_args()
    if args.quick:
        X, y, lengths, subjects = make_dataset(n_subjects=3, n_per_subject=40)
        max_epochs, repeat, frames = 2, 3, 50
    else:
        X, y, lengths, subjects = make_dataset()
        max_epochs, repeat, frames = args.max_epochs, 15, 400

    test_subject = 0
    src, train_s = bench_training(X, y, lengths, subjects, test_subject, args.threads, max_epochs)
    h = src.history_
    te = subjects == test_subject
    Xte, lte, yte = X[te], lengths[te], y[te]
    P = src.predict_proba(Xte, lte)
    acc = {}
    for tau in (0.1, 0.5, 1.0):
        idx = np.maximum(1, np.ceil(tau * lte - 1e-9).astype(int)) - 1
        acc[tau] = float((P[np.arange(len(lte)), idx].argmax(-1) == yte).mean())
    batched, loop = bench_inference(src, Xte, lte, repeat)
    t_ours, t_torch, diff = bench_streaming(frames, repeat, args.threads)

    n_train = int((~te).sum())
    rows = [
        ("training, one fold", f"{n_train} segments × {X.shape[1]} frames × {X.shape[2]} features, "
         f"{len(np.unique(subjects)) - 1} subjects (2 for validation)",
         f"{train_s:.1f} s", f"{h['epochs']} epochs (best {h['best_epoch']}, "
         f"{'stopped early' if h['stopped_early'] else 'hit max_epochs'}), {h['iterations']} "
         f"Adam steps, {train_s / h['epochs'] * 1e3:.0f} ms/epoch"),
        ("inference of all τ, one fold", f"{len(lte)} segments, one batched forward pass",
         f"{batched * 1e3:.2f} ms", f"{loop / batched:.0f}× faster than one pass per segment "
         f"({loop * 1e3:.1f} ms)"),
        ("streaming step, 3 sensors", "Myo + Epoc + Kinect sources, 10 features each, "
         "one frame in, three masses out", f"{t_ours * 1e6:.0f} µs/frame",
         f"{t_torch / t_ours:.1f}× faster than torch.nn.LSTMCell under no_grad "
         f"({t_torch * 1e6:.0f} µs/frame); max |Δp| = {diff:.1e}"),
    ]
    table = ["| workload | size | time | notes |", "|---|---|---|---|"]
    table += [f"| {a} | {b} | {c} | {d} |" for a, b, c, d in rows]
    extra = (f"Test-subject accuracy (synthetic data) at τ = 10 %, 50 %, 100 %: "
             f"{acc[0.1]:.2f}, {acc[0.5]:.2f}, {acc[1.0]:.2f}; best validation accuracy "
             f"(every frame) {h['val_accuracy'][h['best_epoch'] - 1]:.2f}.")
    text = "## Synthetic fold\n\n" + "\n".join(table) + "\n\n" + extra + "\n"
    print(text)
    if args.segments:
        text += "\n" + bench_segments(args.segments, args.test_subject, args.threads, max_epochs,
                                       args.label)
    if not args.quick:
        RESULTS.parent.mkdir(parents=True, exist_ok=True)
        header = (
            "# LSTMSource benchmark\n\n"
            "Written by `benchmarks/bench_lstm.py` "
            f"(`.venv/bin/python benchmarks/bench_lstm.py --threads {args.threads}"
            + (f" --segments {args.segments}" if args.segments else "")
            + (f" --label '{args.label}'" if args.label else "") + "`), "
            f"{time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime())}.\n\n"
            f"Machine: {machine()}; torch threads = {args.threads}.\n\n"
            "Synthetic data at the paper's size (see the script's docstring); paper "
            "hyper-parameters (32 units, Adam 1e-3, batch 128), early stopping with "
            "patience 10 on a validation split of 2 training subjects, at most "
            f"{max_epochs} epochs. Median of {repeat} repeats for inference and streaming.\n\n")
        tmp = RESULTS.with_suffix(".md.tmp")
        tmp.write_text(header + text, encoding="utf-8")
        os.replace(tmp, RESULTS)
        print(f"wrote {RESULTS}")


if __name__ == "__main__":
    main()
