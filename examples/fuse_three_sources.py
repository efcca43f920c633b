"""Fuse three simulated sensors with dropout and plot belief, plausibility and conflict.

A surgeon operates, then starts to request an instrument halfway through the
recording. Three simulated sensors report p(requesting) with noise; the
Kinect is lost for good at 60 % of the recording, and the Myo drops out in
random bursts. The three are fused per frame by Dempster's rule with the
temporal recursion (discounted, so that it follows the change), and the
figure shows bel and pl of "requesting", the conflict K, and when each
sensor was present.

Run::

    .venv/bin/python examples/fuse_three_sources.py --frames 400 --out fusion.png

SIMULATED data: nothing here comes from a real sensor.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

import evidence as ev
from context.recursion import TemporalRecursion
from evidence.dropout import DropoutSchedule
from evidence.sources import FunctionSource

FRAME = ev.Frame(["operating", "requesting"])


def bayesian(p: np.ndarray) -> np.ndarray:
    """p(requesting) (T, 1) -> Bayesian masses (T, 4), as from a softmax."""
    p = p[..., 0]
    return np.stack([0 * p, 1 - p, p, 0 * p], axis=-1)


def cautious(p: np.ndarray) -> np.ndarray:
    """p(requesting) (T, 1) -> a mass that keeps 30 % on Ω (an unsure sensor)."""
    p = p[..., 0]
    return np.stack([0 * p, 0.7 * (1 - p), 0.7 * p, 0.3 + 0 * p], axis=-1)


def simulate(frames: int, seed: int) -> dict[str, np.ndarray]:
    """Noisy p(requesting) per sensor: low while operating, high once the request starts."""
    rng = np.random.default_rng(seed)
    truth = (np.arange(frames) >= frames // 2).astype(float)
    out = {}
    for name, noise in (("epoc", 0.25), ("kinect", 0.12), ("myo", 0.18)):
        logit = 2.5 * (2 * truth - 1) + rng.normal(0, 1 / noise * 0.3, frames)
        out[name] = (1 / (1 + np.exp(-logit)))[:, None]
    return out


def main(argv: list[str] | None = None) -> Path:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=400)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", type=Path, default=Path("fusion.png"))
    args = ap.parse_args(argv)
    T = args.frames

    sources = [FunctionSource("epoc", FRAME, cautious), FunctionSource("kinect", FRAME, bayesian),
               FunctionSource("myo", FRAME, bayesian), TemporalRecursion(reliability=0.8)]
    fusion = ev.Fusion(FRAME, sources, conflict_threshold=0.8)
    dropout = (DropoutSchedule.permanent("kinect", start=int(0.6 * T))
               | DropoutSchedule.bursts("myo", rate=0.2, mean_length=max(1.0, T / 40), seed=args.seed))
    trace = fusion.run(simulate(T, args.seed), dropout=dropout)

    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    t = np.arange(T)
    fig, (ax1, ax2, ax3) = plt.subplots(3, 1, figsize=(9, 7), sharex=True,
                                        gridspec_kw={"height_ratios": [3, 2, 1]})
    ax1.fill_between(t, trace.belief("requesting"), trace.plausibility("requesting"),
                     color="tab:orange", alpha=0.3, label="[bel, pl] of requesting")
    ax1.plot(t, trace.belief("requesting"), color="tab:orange", label="bel(requesting)")
    ax1.plot(t, trace.plausibility("requesting"), color="tab:red", lw=0.8, label="pl(requesting)")
    ax1.axvline(T // 2, color="k", ls=":", label="request starts")
    ax1.set_ylabel("fused")
    ax1.set_ylim(-0.02, 1.02)
    ax1.legend(loc="upper left", fontsize=8)
    ax1.set_title("Per-frame Dempster fusion of three simulated sensors with dropout (SIMULATED)")
    ax2.plot(t, trace.conflict, color="tab:purple", label="conflict K")
    ax2.axhline(fusion.conflict_threshold, color="tab:purple", ls="--", lw=0.8, label="threshold")
    hc = trace.high_conflict
    ax2.scatter(t[hc], trace.conflict[hc], s=6, color="tab:red", label="high conflict")
    ax2.set_ylabel("K")
    ax2.set_ylim(-0.02, 1.02)
    ax2.legend(loc="upper left", fontsize=8)
    for k, name in enumerate(("epoc", "kinect", "myo")):
        present = trace.present[:, trace.source_names.index(name)]
        ax3.fill_between(t, k + 0.1, k + 0.9, where=present, step="mid", color=f"C{k}")
    ax3.set_yticks([0.5, 1.5, 2.5], ["epoc", "kinect", "myo"])
    ax3.set_xlabel("frame (20 Hz)")
    ax3.set_ylabel("present")
    fig.tight_layout()
    args.out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(args.out, format="png", dpi=100)
    plt.close(fig)
    print(f"{trace!r}\nwrote {args.out}")
    return args.out


if __name__ == "__main__":
    main()
