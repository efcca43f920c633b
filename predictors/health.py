"""Sensor health: evidence that a sensor is faulty, frame by frame.

The fused class evidence cannot tell a faulty sensor from a surprising one:
a stuck or noisy sensor moves the class masses about as much as a hard
segment does, and the conflict ``K`` of the fused class evidence flags
injected faults barely better than chance (pooled AUROC 0.59 on the
simulated room, ``docs/results.md``). :class:`SensorHealth` answers the
question on its own frame of discernment, ``Θ = {ok, faulty}`` per
*detector* (one per sensor, and one over all channels together, which sees a
sensor that stops agreeing with the others).

At every frame a detector computes four causal statistics of its channels:

``flat``
    how many frames in a row every channel has held its value exactly (a
    stuck or frozen sensor);
``roughness``
    the Mahalanobis distance of ``log`` of a short exponential average
    (``α = 0.3``) of ``|Δx|`` per channel (noise bursts raise it, a stuck
    sensor lowers it);
``level``
    the Mahalanobis distance of the frame's values (offsets and swapped
    channels break the channels' joint distribution);
``drift``
    the Mahalanobis distance of the values minus their running mean since
    the segment began (forgetting no faster than ``1 / L_ref``), which sees
    a jump against the segment's own past.

Each statistic is turned into a conformal p-value against the frames of
*validation subjects* (training subjects held out of the fit, so that the
p-values carry the spread between people), and the four are combined by
Šidák's correction of their smallest, ``p = 1 - (1 - min_k p_k) ** 4``
(:func:`sidak`). A p-value is read as the plausibility that the sensor is
healthy: the detector's mass is the simple support function ``m({faulty})
= 1 - p``, ``m(Θ) = p``, so belief in a fault is ``1 - p`` and nothing is
ever asserted about health beyond "no evidence against it". The frame's
alarm combines the detectors the same way (they share channels, so they are
not independent and a product would overstate the evidence).

Why Šidák and not Bonferroni, ``min(1, 4 · min_k p_k)``: the two agree in
the tail (Šidák is never larger, and ``4 · p`` to first order), but
Bonferroni gives every frame whose smallest p-value exceeds 1/4 the same
``p = 1``, so the alarm cannot rank those frames at all (on four folds of
the simulated room, pooled fault AUROC 0.868 with Bonferroni, 0.879 ranked
by the smallest p-value). Calibrating the smallest p-value on the validation
frames instead would be exact in the bulk but, with the few subjects a
fold holds out, not in the tail (4 % of new healthy frames below p = 0.01
in the tests' toy data), and the tail is where an alarm is read.

Nothing is trained on faults: the detector only learns what healthy
training data look like, and the same fixed procedure runs on any
sensors, channel counts and frame rates. Masked frames (a dropped sensor,
padding) and frames with a non-finite value give ``p = 1`` and leave the
statistics' state where it was; streaming (:meth:`SensorHealth.step`)
gives the batch result frame for frame.

Examples
--------
>>> import numpy as np
>>> rng = np.random.default_rng(0)
>>> X = rng.standard_normal((40, 30, 4)).cumsum(axis=1)
>>> h = SensorHealth().fit(X, sensors=["a", "a", "b", "b"], groups=np.arange(40) % 8)
>>> h.detectors_
['a', 'b', 'all']
>>> bad = X.copy(); bad[:, 10:, :2] = bad[:, 10:11, :2]        # sensor 'a' stuck from frame 10
>>> p = h.p_values(bad)                                          # (N, L, detectors)
>>> bool(np.median(p[:, 20:, 0]) < 0.05 < np.median(p[:, 20:, 1]))
True
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from predictors.exceptions import PredictorError

__all__ = ["SensorHealth", "HealthError", "STATISTICS", "FAST_ALPHA", "sidak"]

#: The statistics of one detector, in the order of :attr:`SensorHealth.statistic_p`.
STATISTICS = ("flat", "roughness", "level", "drift")

#: Smoothing of ``|Δx|`` for the roughness statistic (about three frames).
FAST_ALPHA = 0.3

_FORMAT = "earlyturn-sensor-health/1"
_MAX_REFERENCE = 20000


class HealthError(PredictorError):
    """Bad input to, or file of, :class:`SensorHealth`."""


def _as_x(X: Any, where: str, channels: int | None = None) -> np.ndarray:
    try:
        x = np.asarray(X, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise HealthError(f"{where}: X must be a numeric array (N, L, C); {exc}.") from None
    if x.ndim == 2:
        x = x[None]
    if x.ndim != 3 or x.shape[1] < 1 or x.shape[2] < 1:
        raise HealthError(f"{where}: X must have shape (N, L, C) with L, C >= 1; got shape "
                          f"{tuple(np.shape(X))}.")
    if channels is not None and x.shape[2] != channels:
        raise HealthError(f"{where}: the detector was fitted on {channels} channels; X has "
                          f"{x.shape[2]}.")
    return x


def _lengths(lengths: Any, x: np.ndarray, where: str) -> np.ndarray:
    n, l_max = x.shape[:2]
    if lengths is None:
        return np.full(n, l_max, dtype=np.int64)
    ln = np.asarray(lengths)
    if ln.shape != (n,) or not np.issubdtype(ln.dtype, np.integer) or (ln < 1).any() \
            or (ln > l_max).any():
        raise HealthError(f"{where}: lengths must be {n} integers in [1, {l_max}]; got "
                          f"{ln.tolist() if ln.size <= 8 else ln.shape}.")
    return ln.astype(np.int64)


def _mask(mask: Any, x: np.ndarray, lengths: np.ndarray, where: str) -> np.ndarray:
    """True where a frame gives no evidence: padding, masked, or any value not finite."""
    n, l_max = x.shape[:2]
    out = np.arange(l_max)[None, :] >= lengths[:, None]
    if mask is not None:
        m = np.asarray(mask)
        if m.dtype != bool or m.shape != (n, l_max):
            raise HealthError(f"{where}: mask must be a boolean array of shape {(n, l_max)}; "
                              f"got {m.dtype} {m.shape}.")
        out = out | m
    return out


def sidak(p: Any) -> np.ndarray:
    """Šidák's combination over the last axis: ``1 - (1 - min p) ** D``.

    Valid for independent or positively dependent p-values, never above
    Bonferroni's ``min(1, D · min p)``, and strictly increasing in ``min p``,
    so that it ranks every frame (Bonferroni ties all frames with
    ``min p >= 1 / D`` at 1).
    """
    p = np.asarray(p, dtype=np.float64)
    m = np.clip(p.min(axis=-1), 0.0, 1.0)
    if p.shape[-1] == 1:
        return m
    with np.errstate(divide="ignore"):          # m = 1: log1p(-1) = -inf, p = 1
        return -np.expm1(p.shape[-1] * np.log1p(-m))   # 1 - (1 - m) ** D, exact for small m


class _Detector:
    """The four statistics over one channel group (fitted state in plain arrays)."""

    def __init__(self, idx: np.ndarray, l_ref: float) -> None:
        self.idx = np.asarray(idx, dtype=np.int64)
        self.l_ref = float(l_ref)
        self.params: dict[str, np.ndarray] = {}
        self.reference: np.ndarray | None = None     # (n_ref, 4), sorted per column

    # -- the causal recursion ----------------------------------------------------------------
    def init_state(self, n: int) -> dict[str, np.ndarray]:
        c = len(self.idx)
        r0 = self.params.get("r0", np.ones(c))
        return {"prev": np.full((n, c), np.nan), "r": np.broadcast_to(r0, (n, c)).copy(),
                "base": np.full((n, c), np.nan), "flat": np.zeros(n), "t": np.zeros(n)}

    def update(self, st: dict[str, np.ndarray], x: np.ndarray, skip: np.ndarray
               ) -> np.ndarray:
        """Advance the state by one frame ``x`` ``(n, C)``; raw features ``(n, 3, C)`` and
        the flat run ``(n,)`` packed as ``(n, 3C + 1)``. Rows in ``skip`` keep their state."""
        live = ~skip
        first = np.isnan(st["prev"][:, 0])
        d = np.abs(x - np.where(first[:, None], x, st["prev"]))
        same = (d == 0).all(axis=1) & ~first
        flat = np.where(same, st["flat"] + 1, 0.0)
        r = np.where(first[:, None], st["r"], st["r"] + FAST_ALPHA * (d - st["r"]))
        base = np.where(first[:, None], x, st["base"])
        drift = x - base
        t = st["t"] + 1
        a = np.maximum(1.0 / t, 1.0 / self.l_ref)[:, None]
        new_base = base + a * (x - base)
        for key, val in (("prev", x), ("r", r), ("base", new_base)):
            st[key] = np.where(live[:, None], val, st[key])
        st["flat"] = np.where(live, flat, st["flat"])
        st["t"] = np.where(live, t, st["t"])
        return np.concatenate([r, x, drift, flat[:, None]], axis=1)

    def raw(self, x: np.ndarray, skip: np.ndarray) -> np.ndarray:
        """Raw features over time: ``(N, L, 3C + 1)`` for ``x`` ``(N, L, C)``."""
        n, l_max, _ = x.shape
        st = self.init_state(n)
        out = np.empty((n, l_max, 3 * len(self.idx) + 1))
        for t in range(l_max):
            out[:, t] = self.update(st, x[:, t], skip[:, t])
        return out

    # -- statistics ---------------------------------------------------------------------------
    def statistics(self, feats: np.ndarray) -> np.ndarray:
        """The four statistics ``(..., 4)`` of raw features ``(..., 3C + 1)``."""
        c = len(self.idx)
        p = self.params
        lr = (np.log(feats[..., :c] + p["eps"]) - p["mu_r"]) / p["sd_r"]
        lv = (feats[..., c:2 * c] - p["mu_x"]) / p["sd_x"]
        dr = feats[..., 2 * c:3 * c] / p["sd_d"]
        out = np.empty(feats.shape[:-1] + (4,))
        out[..., 0] = feats[..., -1]
        for k, (z, prec) in enumerate(((lr, p["P_r"]), (lv, p["P_x"]), (dr, p["P_d"])), 1):
            out[..., k] = np.einsum("...i,ij,...j->...", z, prec, z)
        return out

    def fit(self, x: np.ndarray, keep: np.ndarray, seed: int) -> None:
        from sklearn.covariance import LedoitWolf

        c = len(self.idx)
        skip = ~keep
        prev = x[:, :-1]
        d = np.abs(np.diff(x, axis=1))[keep[:, 1:] & keep[:, :-1] & np.isfinite(prev).all(-1)]
        r0 = np.median(d, axis=0) if len(d) else np.ones(c)
        self.params["r0"] = np.where(np.isfinite(r0), r0, 1.0)
        feats = self.raw(x, skip)[keep]
        if len(feats) < 2:
            raise HealthError(f"SensorHealth.fit: a detector needs at least 2 training frames "
                              f"with finite values; got {len(feats)}.")
        rng = np.random.default_rng(seed)
        sub = feats[rng.permutation(len(feats))[:_MAX_REFERENCE]]
        scale = np.median(sub[:, :c], axis=0)
        eps = 1e-3 * np.where(scale > 0, scale, 1.0)
        self.params["eps"] = eps
        for key, block in (("r", np.log(sub[:, :c] + eps)), ("x", sub[:, c:2 * c]),
                           ("d", sub[:, 2 * c:3 * c])):
            mu = block.mean(axis=0) if key != "d" else np.zeros(c)
            sd = block.std(axis=0)
            sd = np.where(sd > 0, sd, 1.0)
            z = (block - mu) / sd
            prec = LedoitWolf().fit(z).precision_ if c > 1 else np.ones((1, 1))
            self.params["mu_" + key] = mu
            self.params["sd_" + key] = sd
            self.params["P_" + key] = np.asarray(prec, dtype=np.float64)

    def calibrate(self, x: np.ndarray, keep: np.ndarray, seed: int) -> None:
        stats = self.statistics(self.raw(x, ~keep)[keep])
        rng = np.random.default_rng(seed + 1)
        stats = stats[rng.permutation(len(stats))[:_MAX_REFERENCE]]
        self.reference = np.sort(stats, axis=0)

    def p_values(self, stats: np.ndarray) -> np.ndarray:
        """Šidák-combined conformal p-value ``(...)`` of statistics ``(..., 4)``."""
        ref = self.reference
        n = ref.shape[0]
        ps = np.empty(stats.shape)
        for k in range(stats.shape[-1]):
            above = n - np.searchsorted(ref[:, k], stats[..., k], side="left")
            ps[..., k] = (above + 1.0) / (n + 1.0)
        return sidak(ps)

    def to_dict(self) -> dict[str, Any]:
        return {"channels": self.idx.tolist(), "l_ref": self.l_ref,
                "params": {k: np.asarray(v).tolist() for k, v in self.params.items()},
                "reference": None if self.reference is None else self.reference.tolist()}

    @classmethod
    def from_dict(cls, doc: dict[str, Any]) -> _Detector:
        out = cls(np.asarray(doc["channels"], dtype=np.int64), float(doc["l_ref"]))
        out.params = {k: np.asarray(v, dtype=np.float64) for k, v in doc["params"].items()}
        out.reference = np.asarray(doc["reference"], dtype=np.float64)
        return out


class SensorHealth:
    """Per-frame evidence that each sensor is faulty, learned from healthy data only.

    Parameters
    ----------
    validation_fraction : float in (0, 1), default 0.25
        Share of the training subjects (``groups``) held out of the fit to
        calibrate the p-values (at least one subject; without groups, a
        share of the segments).
    joint : bool, default True
        Add a detector over all channels together (only with 2+ sensors).
    seed : int, default 0
        Seeds the choice of validation subjects and the subsamples.

    Attributes
    ----------
    detectors_ : list of str
        The sensors in order of first appearance, then ``"all"`` if joint.
    validation_groups_ : list
        The held-out groups the p-values are calibrated on.
    """

    def __init__(self, validation_fraction: float = 0.25, joint: bool = True,
                 seed: int = 0) -> None:
        if not (isinstance(validation_fraction, (int, float))
                and 0.0 < float(validation_fraction) < 1.0):
            raise HealthError(f"SensorHealth: validation_fraction must be in (0, 1); got "
                              f"{validation_fraction!r}.")
        self.validation_fraction = float(validation_fraction)
        self.joint = bool(joint)
        self.seed = int(seed)
        self._dets: list[_Detector] = []
        self.detectors_: list[str] = []
        self.validation_groups_: list[Any] = []
        self.n_channels_: int | None = None

    # -- fitting ------------------------------------------------------------------------------
    def fit(self, X: Any, sensors: Sequence[str], lengths: Any = None, groups: Any = None,
            mask: Any = None, validation_groups: Any = None) -> SensorHealth:
        """Fit on healthy training segments ``X`` ``(N, L, C)``.

        ``sensors`` names the sensor of each channel; ``groups`` (e.g. the
        subject of each segment) decides the validation split (a seeded
        ``validation_fraction`` of them, or exactly ``validation_groups``);
        ``mask`` ``(N, L)`` marks frames to leave out (e.g. dropped).
        """
        x = _as_x(X, "SensorHealth.fit")
        n, _, c = x.shape
        names = [str(s) for s in np.asarray(sensors, dtype=object).tolist()]
        if len(names) != c:
            raise HealthError(f"SensorHealth.fit: sensors must name each of the {c} channels; "
                              f"got {len(names)} names.")
        ln = _lengths(lengths, x, "SensorHealth.fit")
        skip = _mask(mask, x, ln, "SensorHealth.fit") | ~np.isfinite(x).all(axis=2)
        if groups is None:
            g = np.arange(n)
        else:
            g = np.asarray(groups)
            if g.shape != (n,):
                raise HealthError(f"SensorHealth.fit: groups must have one entry per segment "
                                  f"({n}); got shape {g.shape}.")
        uniq = np.unique(g)
        if len(uniq) < 2:
            raise HealthError(f"SensorHealth.fit: the p-values are calibrated on held-out "
                              f"groups, so at least 2 groups are needed; got {len(uniq)}.")
        if validation_groups is None:
            rng = np.random.default_rng(self.seed)
            n_val = max(1, int(round(self.validation_fraction * len(uniq))))
            n_val = min(n_val, len(uniq) - 1)
            val = np.sort(rng.permutation(uniq)[:n_val])
        else:
            val = np.unique(np.asarray(validation_groups))
            if len(val) == 0 or not np.isin(val, uniq).all() or len(val) >= len(uniq):
                raise HealthError(f"SensorHealth.fit: validation_groups must be some, not all, "
                                  f"of the groups {uniq.tolist()[:12]}; got {val.tolist()[:12]}.")
        is_val = np.isin(g, val)
        order: list[str] = []
        for s in names:
            if s not in order:
                order.append(s)
        groups_idx = [np.flatnonzero(np.asarray(names) == s) for s in order]
        if self.joint and len(order) > 1:
            order = order + ["all"]
            groups_idx.append(np.arange(c))
        l_ref = float(np.median(ln[~is_val]))
        dets = []
        for k, idx in enumerate(groups_idx):
            det = _Detector(idx, max(l_ref, 2.0))
            xs = x[:, :, idx]
            keep = ~(skip | ~np.isfinite(xs).all(axis=2))
            det.fit(xs[~is_val], keep[~is_val], self.seed + 7 * k)
            det.calibrate(xs[is_val], keep[is_val], self.seed + 7 * k)
            if det.reference is None or len(det.reference) == 0:
                raise HealthError(f"SensorHealth.fit: the validation groups {val.tolist()} "
                                  f"have no usable frame for detector {order[k]!r}.")
            dets.append(det)
        self._dets = dets
        self.detectors_ = order
        self.validation_groups_ = [v.item() if hasattr(v, "item") else v for v in val]
        self.n_channels_ = c
        return self

    def _check(self, where: str) -> None:
        if not self._dets:
            from evidence import NotFittedError

            raise NotFittedError(f"SensorHealth.{where}: fit the detector first.")

    # -- batch ------------------------------------------------------------------------------------
    def p_values(self, X: Any, lengths: Any = None, mask: Any = None) -> np.ndarray:
        """Per-frame p-values ``(N, L, D)`` (``D = len(detectors_)``); 1 where masked."""
        self._check("p_values")
        x = _as_x(X, "SensorHealth.p_values", self.n_channels_)
        ln = _lengths(lengths, x, "SensorHealth.p_values")
        skip = _mask(mask, x, ln, "SensorHealth.p_values")
        out = np.ones(x.shape[:2] + (len(self._dets),))
        for k, det in enumerate(self._dets):
            xs = x[:, :, det.idx]
            sk = skip | ~np.isfinite(xs).all(axis=2)
            p = det.p_values(det.statistics(det.raw(xs, sk)))
            out[..., k] = np.where(sk, 1.0, p)
        return out

    def alarm(self, X: Any, lengths: Any = None, mask: Any = None) -> np.ndarray:
        """Belief that some sensor is faulty at each frame, ``(N, L)``: ``1 - p`` of the
        Šidák combination of the detectors' p-values."""
        return 1.0 - self.combine(self.p_values(X, lengths, mask))

    @staticmethod
    def combine(p: np.ndarray) -> np.ndarray:
        """Šidák combination over the last axis (the detectors), :func:`sidak`."""
        return sidak(p)

    def masses(self, X: Any, lengths: Any = None, mask: Any = None) -> Any:
        """Each detector's mass on ``Frame(["ok", "faulty"])``, ``(N, L, D)`` batch:
        ``m({faulty}) = 1 - p``, ``m(Θ) = p``."""
        from evidence import Frame, Mass

        p = self.p_values(X, lengths, mask)
        vals = np.zeros(p.shape + (4,))
        vals[..., 2] = 1.0 - p
        vals[..., 3] = p
        return Mass(Frame(["ok", "faulty"]), vals, validate=False)

    # -- streaming ------------------------------------------------------------------------------
    def reset(self, n: int = 1) -> None:
        """Start ``n`` independent streams (:meth:`step` then takes ``(n, C)`` frames)."""
        self._check("reset")
        self._states = [d.init_state(int(n)) for d in self._dets]

    def step(self, x: Any, mask: Any = None) -> np.ndarray:
        """One frame ``(n, C)`` (or ``(C,)``) of each stream: p-values ``(n, D)``."""
        self._check("step")
        if not hasattr(self, "_states"):
            self.reset(1 if np.ndim(x) == 1 else int(np.shape(x)[0]))
        xv = np.asarray(x, dtype=np.float64)
        xv = xv[None] if xv.ndim == 1 else xv
        n = self._states[0]["t"].shape[0]
        if xv.shape != (n, self.n_channels_):
            raise HealthError(f"SensorHealth.step: expected a frame of shape "
                              f"{(n, self.n_channels_)}; got {xv.shape}.")
        m = np.zeros(n, dtype=bool) if mask is None else np.broadcast_to(
            np.asarray(mask, dtype=bool), (n,))
        out = np.ones((n, len(self._dets)))
        for k, (det, st) in enumerate(zip(self._dets, self._states)):
            xs = xv[:, det.idx]
            sk = m | ~np.isfinite(xs).all(axis=1)
            p = det.p_values(det.statistics(det.update(st, xs, sk)))
            out[:, k] = np.where(sk, 1.0, p)
        return out

    # -- files ------------------------------------------------------------------------------------
    def to_dict(self) -> dict[str, Any]:
        self._check("to_dict")
        return {"format": _FORMAT, "validation_fraction": self.validation_fraction,
                "joint": self.joint, "seed": self.seed, "detectors": self.detectors_,
                "n_channels": self.n_channels_, "validation_groups": self.validation_groups_,
                "fitted": [d.to_dict() for d in self._dets]}

    @classmethod
    def from_dict(cls, doc: Any, where: str = "SensorHealth.from_dict") -> SensorHealth:
        try:
            if doc.get("format") != _FORMAT:
                raise HealthError(f"{where}: not a sensor-health file (format "
                                  f"{doc.get('format')!r}, expected {_FORMAT!r}).")
            out = cls(doc["validation_fraction"], doc["joint"], doc["seed"])
            out._dets = [_Detector.from_dict(d) for d in doc["fitted"]]
            out.detectors_ = [str(s) for s in doc["detectors"]]
            out.n_channels_ = int(doc["n_channels"])
            out.validation_groups_ = list(doc.get("validation_groups", []))
        except HealthError:
            raise
        except (AttributeError, KeyError, TypeError, ValueError) as exc:
            raise HealthError(f"{where}: malformed sensor-health document "
                              f"({type(exc).__name__}: {exc}).") from None
        if len(out._dets) != len(out.detectors_) or not out._dets:
            raise HealthError(f"{where}: {len(out._dets)} fitted detectors for names "
                              f"{out.detectors_}.")
        for d in out._dets:
            if d.reference is None or d.reference.ndim != 2 or d.reference.shape[1] != 4 \
                    or (d.idx < 0).any() or (d.idx >= out.n_channels_).any():
                raise HealthError(f"{where}: a fitted detector is malformed (channels "
                                  f"{d.idx.tolist()[:8]}, reference "
                                  f"{None if d.reference is None else d.reference.shape}).")
        return out

    def save(self, path: str | Path) -> None:
        """Write a JSON file (no code is executed on load)."""
        from evidence.files import atomic_write_text

        atomic_write_text(Path(path), json.dumps(self.to_dict()))

    @classmethod
    def load(cls, path: str | Path) -> SensorHealth:
        p = Path(path)
        try:
            doc = json.loads(p.read_text(encoding="utf-8"))
        except (OSError, ValueError) as exc:
            raise HealthError(f"The sensor-health file {p} cannot be read: {exc}") from None
        return cls.from_dict(doc, where=f"The sensor-health file {p}")
