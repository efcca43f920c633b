"""The MD-DTW nearest-template classifier as an evidence source.

:class:`DTWSource` is the paper's baseline (Zhou & Wachs, section IV-C-2 and
VI-C): one *template* per class, the training segment with the least summed
DTW distance to the other members of its class (eq. 2),

.. math::

    X_*^k = \\arg\\min_{i:\\,y_i = k} \\sum_{j \\ne i,\\, y_j = k} DTW(X_i, X_j),

and a query is given the label of the nearest template (eq. 3-4). For early
prediction (eq. 8) the first τ of the query is compared with the templates,
in one of two modes:

``mode="paper"``
    ``DTW(X[:t+1], X_*^k)``, the prefix against the *whole* template, as the
    paper does. A short prefix must still be warped onto the entire template,
    so early distances are dominated by the unseen part of the template.
``mode="open_end"``
    ``min_j DTW(X[:t+1], X_*^k[:j])``, the prefix against the best-matching
    template *prefix* (open-end DTW): the part of the template that the query
    has not reached yet costs nothing.

Both modes cost one dynamic programme per query-template pair for all frames
(:func:`predictors.dtw.prefix_distances_many`); the streaming :meth:`step`
adds one row per frame and template (:class:`predictors.dtw.PrefixState`) and
equals the batch pass bit for bit.

From distances to a mass. With ``d_k`` the prefix distance to template ``k``
after ``n`` frames, the distances are put on a per-step scale,
``δ_k = d_k / (n + m̄)`` (``m̄`` the mean template length; ``n + m̄`` bounds
the warping path length, and the factor is common to all classes, so the
nearest template is still the paper's decision), and

.. math::

    p_k = \\operatorname{softmax}_k(-δ_k / T), \\qquad
    m(Ω) = \\exp\\bigl(-(δ_{(2)} - δ_{(1)}) / s\\bigr), \\qquad
    m(\\{k\\}) = (1 - m(Ω))\\, p_k,

where ``δ_(1) <= δ_(2)`` are the two smallest. The softmax says *which* class
the prefix resembles; the Ω term says *how sure* that is: when the two nearest
templates are equally close the source abstains (``m(Ω) = 1``), and a clear
margin commits its mass. The temperature ``T`` is fitted by maximum likelihood
of the training labels under ``p`` (a one-dimensional convex problem), and the
scale ``s`` is the median training margin, so a typically decisive prefix
keeps ``e^{-1} ≈ 0.37`` of its mass on Ω. Both use every frame of the training
segments that are not templates (a template's distance to itself is 0, which
would make the fit overconfident). Either can be fixed by the constructor.

Missing frames. A masked frame (``mask`` / ``dropped``) or one with any
non-finite value (NaN padding after a segment's end, a sensor that delivered
nothing) gives the vacuous mass and is left out of the programme: the next
frame continues from the last kept row, exactly as if the frame had not been
recorded.

References
----------
.. [1] T. Zhou, J. P. Wachs, "Early prediction for physical human robot
   collaboration in the operating room", Autonomous Robots, 2018 (section
   IV-C-2, eq. 2-4 and 8).
.. [2] G. A. ten Holt, M. J. T. Reinders, E. A. Hendriks, "Multi-dimensional
   dynamic time warping for gesture recognition", 2007.
.. [3] M. Müller, "Information Retrieval for Music and Motion", Springer,
   2007, section 4.4 (subsequence and open-end DTW).

Examples
--------
>>> import numpy as np
>>> from evidence import Frame
>>> from predictors.dtw_source import DTWSource
>>> X = np.array([[[0.0], [0.0], [0.0]], [[0.0], [0.1], [0.0]],
...               [[1.0], [2.0], [3.0]], [[1.0], [2.1], [3.0]]])
>>> src = DTWSource("dtw", Frame(["flat", "rising"]), temperature=0.5, scale=0.5)
>>> src = src.fit(X, np.array([0, 0, 1, 1]))
>>> src.template_index_
array([0, 2])
>>> query = np.array([[0.0], [2.5], [3.0]])
>>> src.prefix_distances(query)          # (T, K): the prefix against each whole template
array([[0. , 6. ],
       [2.5, 2. ],
       [5.5, 1.5]])
>>> src.predict(query[None])
array([[0, 1, 1]])
>>> m = src.evaluate(query)              # one mass per frame
>>> m[1]                                 # close call: most of the mass stays on Ω
m({flat}=0.0816, {rising}=0.09967, Ω=0.8187)
>>> m[2]                                 # a clear margin commits it
m({flat}=0.1536, {rising}=0.5828, Ω=0.2636)
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from evidence import Frame, Mass
from evidence.exceptions import NotFittedError
from evidence.sources import EvidenceSource, FusionState
from predictors import dtw

__all__ = ["DTWSource", "MODES"]

#: Early-prediction modes: the prefix against the whole template (the paper, eq. 8)
#: or against the best-matching template prefix (open-end DTW).
MODES = ("paper", "open_end")


def _positive_or_none(value: Any, name: str, owner: str) -> None:
    if value is None:
        return
    if isinstance(value, bool) or not isinstance(value, (int, float, np.integer, np.floating)) \
            or not math.isfinite(float(value)) or float(value) <= 0:
        raise ValueError(f"The {name!r} parameter of {owner} must be None (fitted) or a finite "
                         f"number > 0. Got {value!r} instead.")


class DTWSource(EvidenceSource):
    """MD-DTW nearest-template evidence source (one template per class).

    Parameters
    ----------
    name : str
        Name of the source in a fusion.
    frame : Frame
        Frame of discernment, at least two hypotheses; class label ``k`` is
        ``frame[k]``.
    mode : {"paper", "open_end"}, default "paper"
        Early-prediction mode (see the module docstring).
    temperature : float or None, default None
        Softmax temperature ``T`` on the per-step distances; None fits it on
        the training data (``temperature_``).
    scale : float or None, default None
        Margin scale ``s`` of ``m(Ω)``; None fits it (``scale_``, the median
        training margin).
    window : int or None, default None
        Sakoe–Chiba band of every DTW (:func:`predictors.dtw.distance`).
    n_jobs : int or None, default None
        Threads for the dynamic programmes (None: all cores). Results do not
        depend on it.

    Attributes
    ----------
    templates_ : list of ndarray, each ``(m_k, C)``
        The template of each class, in frame order.
    template_index_ : ndarray of int, shape ``(K,)``
        Index of each template among the training segments.
    temperature_, scale_ : float
        The mapping's parameters (fitted or as given).
    n_channels_ : int
        Channels C of the training data.

    Notes
    -----
    Input ``x`` of :meth:`evaluate` is ``(*lead, T, C)``, output a Mass with
    batch ``(*lead, T)``; :meth:`step` takes ``(*lead, C)`` and returns batch
    ``lead``. The mass at frame t uses frames ``0..t`` only.
    """

    streaming = True
    learned = True

    def __init__(self, name: str, frame: Frame, mode: str = "paper", temperature: float | None = None,
                 scale: float | None = None, window: int | None = None,
                 n_jobs: int | None = None) -> None:
        owner = "DTWSource"
        if not isinstance(name, str) or not name:
            raise ValueError(f"The 'name' parameter of {owner} must be a non-empty str. "
                             f"Got {name!r} instead.")
        if not isinstance(frame, Frame) or len(frame) < 2:
            raise ValueError(f"The 'frame' parameter of {owner} must be an evidence.Frame with at "
                             f"least two hypotheses (one template per class). Got {frame!r} instead.")
        if mode not in MODES:
            raise ValueError(f"The 'mode' parameter of {owner} must be one of {MODES}. "
                             f"Got {mode!r} instead.")
        _positive_or_none(temperature, "temperature", owner)
        _positive_or_none(scale, "scale", owner)
        dtw._window(window, owner)
        dtw._n_jobs(n_jobs, 1, owner)
        self.name = name
        self.frame = frame
        self.mode = mode
        self.temperature = temperature
        self.scale = scale
        self.window = window
        self.n_jobs = n_jobs
        self._stream: dtw.PrefixState | None = None

    # -- fitting ------------------------------------------------------------------
    def fit(self, X: np.ndarray, y: np.ndarray, lengths: np.ndarray | None = None,
            distances: np.ndarray | None = None, **kwargs: Any) -> DTWSource:
        """Choose one template per class (eq. 2) and fit the distance-to-mass mapping.

        Parameters
        ----------
        X : ndarray, shape ``(N, L_max, C)``
            Training segments, NaN-padded after ``lengths[i]`` frames.
        y : ndarray of int, shape ``(N,)``
            Labels ``0 .. K-1`` (``K = len(frame)``); every class must occur.
        lengths : ndarray of int, shape ``(N,)``, optional
            True lengths (None: every segment is ``L_max`` long).
        distances : ndarray, shape ``(N, N)``, optional
            Precomputed DTW distances between these segments (e.g. the
            sub-matrix of a dataset's :func:`predictors.dtw.pairwise` for one
            fold's training segments); only within-class entries are read.
            None computes the within-class distances.
        **kwargs
            Accepted and ignored (e.g. ``groups`` from a fold runner).

        Returns
        -------
        DTWSource
            ``self``, fitted.
        """
        owner = "DTWSource.fit"
        X = dtw._padded(X, "X", owner)
        n, l_max, _ = X.shape
        y = np.asarray(y)
        k_classes = len(self.frame)
        if y.shape != (n,) or not np.issubdtype(y.dtype, np.integer):
            raise ValueError(f"The 'y' parameter of {owner} must be {n} integer labels. "
                             f"Got {y.dtype} array of shape {y.shape} instead.")
        if ((y < 0) | (y >= k_classes)).any():
            raise ValueError(f"The 'y' parameter of {owner} must hold labels 0..{k_classes - 1} "
                             f"for {self.frame!r}. Got values {sorted(set(y.tolist()))} instead.")
        missing = sorted(set(range(k_classes)) - set(y.tolist()))
        if missing:
            raise ValueError(f"The 'y' parameter of {owner} must contain every class (one template "
                             f"each). Got no segment of class {missing} "
                             f"({[self.frame[k] for k in missing]}).")
        lens = np.full(n, l_max, dtype=np.int64) if lengths is None else np.asarray(lengths)
        segs = dtw._segments(X, lens, "X", owner)
        if distances is not None:
            D = np.asarray(distances, dtype=np.float64)
            if D.shape != (n, n):
                raise ValueError(f"The 'distances' parameter of {owner} must be the ({n}, {n}) "
                                 f"matrix of these segments. Got shape {D.shape} instead.")
            if np.isnan(D).any() or (D < 0).any():
                raise ValueError(f"The 'distances' parameter of {owner} must hold non-negative "
                                 f"distances (inf allowed). Got NaN or negative values instead.")
        index = np.empty(k_classes, dtype=np.int64)
        for k in range(k_classes):
            members = np.flatnonzero(y == k)
            if distances is None:
                sub = dtw.pairwise([segs[i] for i in members], window=self.window,
                                   n_jobs=self.n_jobs)
            else:
                sub = D[np.ix_(members, members)]
            # eq. 2: least summed distance to the *other* members (diagonal left out)
            sums = sub.sum(axis=1) - np.diag(sub)
            index[k] = members[int(np.argmin(sums))]
        self.template_index_ = index
        self.templates_ = [segs[i].copy() for i in index]
        self.n_channels_ = int(X.shape[2])
        self._mean_len = float(np.mean([len(t) for t in self.templates_]))
        self._stream = None
        self._fit_mapping(X, y, lens)
        return self

    def _fit_mapping(self, X: np.ndarray, y: np.ndarray, lens: np.ndarray) -> None:
        """Temperature by maximum likelihood, scale as the median margin (non-templates only)."""
        need = self.temperature is None or self.scale is None
        self.temperature_ = None if self.temperature is None else float(self.temperature)
        self.scale_ = None if self.scale is None else float(self.scale)
        if not need:
            return
        rest = np.setdiff1d(np.arange(len(y)), self.template_index_)
        if rest.size == 0:
            raise ValueError("DTWSource.fit needs at least one training segment that is not a "
                             "template to fit the temperature and scale; got only templates. "
                             "Pass temperature= and scale= to the constructor instead.")
        keep = np.arange(X.shape[1])[None, :] < lens[rest, None]
        delta, ok = self._scaled(X[rest], keep)
        delta, labels = delta[ok], np.broadcast_to(y[rest, None], ok.shape)[ok]
        finite = np.isfinite(delta).all(axis=-1)
        delta, labels = delta[finite], labels[finite]
        if delta.shape[0] == 0:
            raise ValueError("DTWSource.fit found no finite training distances to fit the mapping "
                             f"(window={self.window!r} admits no warping path?). Pass temperature= "
                             "and scale= or widen the window.")
        srt = np.sort(delta, axis=-1)
        margin = srt[:, 1] - srt[:, 0]
        if self.scale_ is None:
            s = float(np.median(margin))
            if not s > 0:
                s = float(margin.mean())
            self.scale_ = s if s > 0 else 1.0
        if self.temperature_ is None:
            self.temperature_ = _fit_temperature(delta, labels, self.scale_)

    # -- distances ----------------------------------------------------------------
    def _require_fitted(self, what: str) -> None:
        if not hasattr(self, "templates_"):
            raise NotFittedError(f"DTWSource {self.name!r} must be fitted before {what}(); "
                                 f"call fit(X, y, lengths) first.")

    def _check_x(self, x: Any, what: str) -> np.ndarray:
        arr = np.asarray(x, dtype=np.float64)
        if arr.ndim < 2 or arr.shape[-1] != self.n_channels_:
            raise ValueError(f"The 'x' parameter of DTWSource.{what} must have shape (*lead, T, "
                             f"{self.n_channels_}) (the training channels). Got {arr.shape} instead.")
        return arr

    def _raw(self, x: np.ndarray, keep: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Prefix distances ``(B, T, K)`` of ``(B, T, C)``, the frames kept, and their running count."""
        keep = keep & np.isfinite(x).all(axis=-1)
        d = dtw._prefix_many(x, keep, self.templates_, self.mode == "open_end",
                             dtw._window(self.window, "DTWSource"),
                             dtw._n_jobs(self.n_jobs, max(1, x.shape[0]), "DTWSource"))
        return d.transpose(0, 2, 1), keep, np.cumsum(keep, axis=1)

    def _scaled(self, x: np.ndarray, keep: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Per-step distances ``δ = d / (n + m̄)`` ``(B, T, K)`` and the frames kept."""
        d, keep, count = self._raw(x, keep)
        return d / (count + self._mean_len)[..., None], keep

    def prefix_distances(self, x: Any, lengths: Any = None, mask: Any = None) -> np.ndarray:
        """Raw prefix distances to every template.

        Parameters
        ----------
        x : array_like, shape ``(*lead, T, C)``
        lengths : array_like of int, shape ``lead``, optional
            Frames from ``lengths`` on are left out.
        mask : array_like of bool, shape ``(*lead, T)``, optional
            True = frame left out.

        Returns
        -------
        ndarray, shape ``(*lead, T, K)``
            ``DTW`` of the kept frames up to t against each template (``mode``
            decides whole template or open end); NaN at frames left out.
        """
        self._require_fitted("prefix_distances")
        arr = self._check_x(x, "prefix_distances")
        lead, t_len = arr.shape[:-2], arr.shape[-2]
        keep = self._keep(lead, t_len, lengths, mask, "prefix_distances")
        flat = arr.reshape((-1, t_len, self.n_channels_))
        raw, _, _ = self._raw(flat, keep.reshape(-1, t_len))
        return raw.reshape(lead + (t_len, len(self.frame)))

    def _keep(self, lead: tuple[int, ...], t_len: int, lengths: Any, mask: Any,
              what: str) -> np.ndarray:
        keep = np.ones(lead + (t_len,), dtype=bool)
        if mask is not None:
            m = np.asarray(mask, dtype=bool)
            if m.shape != keep.shape:
                raise ValueError(f"The 'mask' parameter of DTWSource.{what} must have shape "
                                 f"{keep.shape} (*lead, T). Got {m.shape} instead.")
            keep &= ~m
        if lengths is not None:
            ln = np.asarray(lengths)
            if ln.shape != lead or not np.issubdtype(ln.dtype, np.integer):
                raise ValueError(f"The 'lengths' parameter of DTWSource.{what} must be integers of "
                                 f"shape {lead}. Got {ln.dtype} array of shape {ln.shape} instead.")
            keep &= np.arange(t_len) < ln[..., None]
        return keep

    # -- the mapping ----------------------------------------------------------------
    def _values(self, delta: np.ndarray, keep: np.ndarray) -> np.ndarray:
        """Mass values ``(..., 2**K)`` from per-step distances ``(..., K)``; vacuous where not kept."""
        k = len(self.frame)
        values = np.zeros(delta.shape[:-1] + (self.frame.size,))
        z = -delta / self.temperature_
        top = z.max(axis=-1, keepdims=True)
        ok = keep & np.isfinite(top[..., 0])
        with np.errstate(invalid="ignore", over="ignore"):
            e = np.exp(np.where(ok[..., None], z - top, 0.0))
            p = e / e.sum(axis=-1, keepdims=True)
            srt = np.sort(np.where(ok[..., None], delta, 0.0), axis=-1)
            margin = srt[..., 1] - srt[..., 0]
            omega = np.where(np.isfinite(margin), np.exp(-margin / self.scale_), 0.0)
        omega = np.where(ok, omega, 1.0)
        values[..., 1 << np.arange(k)] = np.where(ok[..., None], (1.0 - omega)[..., None] * p, 0.0)
        values[..., self.frame.full] += omega
        return values

    # -- the source interface ----------------------------------------------------------
    def evaluate(self, x: np.ndarray | None, *, mask: np.ndarray | None = None,
                 state: FusionState | None = None) -> Mass:
        """One mass per frame: ``x`` ``(*lead, T, C)`` -> Mass with batch ``(*lead, T)``.

        One dynamic programme per query and template gives every frame.
        Masked or non-finite frames are vacuous and left out of the programme.
        ``state`` is accepted for the interface and not read.
        """
        self._require_fitted("evaluate")
        arr = self._check_x(x, "evaluate")
        lead, t_len = arr.shape[:-2], arr.shape[-2]
        keep = self._keep(lead, t_len, None, mask, "evaluate")
        flat = arr.reshape((-1, t_len, self.n_channels_))
        delta, kept = self._scaled(flat, keep.reshape(-1, t_len))
        values = self._values(delta, kept)
        return Mass(self.frame, values.reshape(lead + (t_len, self.frame.size)))

    def reset(self, lead: tuple[int, ...] = ()) -> None:
        """Start new streams of batch shape ``lead`` (empty programmes)."""
        self._require_fitted("reset")
        self._stream = dtw.PrefixState(self.templates_, tuple(lead),
                                       open_end=self.mode == "open_end", window=self.window)

    def step(self, x_t: np.ndarray | None, *, dropped: np.ndarray | bool = False,
             state: FusionState | None = None) -> Mass:
        """The mass of the next frame: ``x_t`` ``(*lead, C)`` -> Mass with batch ``lead``.

        Adds one row to each stream's programme against each template; equal
        to :meth:`evaluate` on the whole stream. A dropped or non-finite frame
        is vacuous and leaves the programmes unchanged. Without a prior
        :meth:`reset` the streams start here, with ``lead = x_t.shape[:-1]``.
        """
        self._require_fitted("step")
        arr = np.asarray(x_t, dtype=np.float64)
        if arr.ndim < 1 or arr.shape[-1] != self.n_channels_:
            raise ValueError(f"The 'x_t' parameter of DTWSource.step must have shape (*lead, "
                             f"{self.n_channels_}). Got {arr.shape} instead.")
        lead = arr.shape[:-1]
        if self._stream is None:
            self.reset(lead)
        if self._stream.lead != lead:
            raise ValueError(f"The 'x_t' parameter of DTWSource.step must have lead shape "
                             f"{self._stream.lead} (as at reset()). Got {lead} instead.")
        keep = ~np.broadcast_to(np.asarray(dropped, dtype=bool), lead) & np.isfinite(arr).all(-1)
        d = self._stream.step(np.where(keep[..., None], arr, 0.0), keep)
        delta = d / (self._stream.counts + self._mean_len)[..., None]
        return Mass(self.frame, self._values(delta, keep))

    # -- convenience ------------------------------------------------------------------
    def predict(self, X: Any, lengths: Any = None) -> np.ndarray:
        """Nearest-template label at every frame (eq. 8), ``-1`` where the frame is left out.

        Parameters
        ----------
        X : array_like, shape ``(*lead, T, C)``
            NaN-padded segments (``(N, L_max, C)``) or streams.
        lengths : array_like of int, shape ``lead``, optional

        Returns
        -------
        ndarray of int64, shape ``(*lead, T)``
            ``argmin_k`` of the prefix distances (ties to the lower label).
        """
        d = self.prefix_distances(X, lengths)
        kept = ~np.isnan(d).any(axis=-1)
        return np.where(kept, np.argmin(np.nan_to_num(d, nan=np.inf), axis=-1), -1).astype(np.int64)

    def predict_proba(self, X: Any, lengths: Any = None) -> np.ndarray:
        """Pignistic probabilities of the masses at every frame, ``(*lead, T, K)``; NaN where left out."""
        self._require_fitted("predict_proba")
        arr = self._check_x(X, "predict_proba")
        lead, t_len = arr.shape[:-2], arr.shape[-2]
        keep = self._keep(lead, t_len, lengths, None, "predict_proba")
        flat = arr.reshape((-1, t_len, self.n_channels_))
        delta, kept = self._scaled(flat, keep.reshape(-1, t_len))
        v = self._values(delta, kept)
        k = len(self.frame)
        p = v[..., 1 << np.arange(k)] + v[..., [self.frame.full]] / k
        p[~kept] = np.nan
        return p.reshape(lead + (t_len, k))

    @classmethod
    def conformance_example(cls) -> tuple[DTWSource, dict[str, Any]]:
        """A small fitted source (frame ``{a, b}``, 2 channels) and ``check_source`` kwargs."""
        rng = np.random.default_rng(0)
        n, length = 12, 8
        y = np.arange(n) % 2
        t = np.linspace(0.0, 1.0, length)
        X = rng.normal(scale=0.3, size=(n, length, 2))
        X[:, :, 0] += np.where(y == 1, 1.0, -1.0)[:, None] * t
        lengths = rng.integers(5, length + 1, size=n)
        X[np.arange(length)[None, :] >= lengths[:, None]] = np.nan
        src = cls("dtw", Frame(["a", "b"]), n_jobs=1).fit(X, y, lengths)
        example = rng.normal(size=(7, 2))
        return src, {"example_input": example}

    def __repr__(self) -> str:
        fitted = "" if not hasattr(self, "templates_") else (
            f", fitted: templates {self.template_index_.tolist()}, "
            f"T={self.temperature_:.4g}, s={self.scale_:.4g}")
        return (f"DTWSource(name={self.name!r}, frame={list(self.frame)}, mode={self.mode!r}, "
                f"temperature={self.temperature!r}, scale={self.scale!r}, window={self.window!r}, "
                f"n_jobs={self.n_jobs!r}{fitted})")


def _fit_temperature(delta: np.ndarray, labels: np.ndarray, margin_scale: float) -> float:
    """Maximum-likelihood temperature of ``softmax(-delta / T)`` for the given labels.

    The negative log-likelihood is convex in ``β = 1/T``; it is minimised over
    ``log β`` within six decades around ``1 / margin_scale``. Perfectly separated
    training data drive ``T`` to the lower bound (the data cannot say how
    confident to be; the Ω term still tempers the mass).
    """
    from scipy.optimize import minimize_scalar

    rows = np.arange(labels.shape[0])

    def nll(log_beta: float) -> float:
        z = -delta * math.exp(log_beta)
        top = z.max(axis=-1, keepdims=True)
        lse = np.log(np.exp(z - top).sum(axis=-1)) + top[:, 0]
        return float(np.mean(lse - z[rows, labels]))

    centre = -math.log(margin_scale)
    res = minimize_scalar(nll, bounds=(centre - 3 * math.log(10), centre + 3 * math.log(10)),
                          method="bounded", options={"xatol": 1e-6})
    return float(math.exp(-res.x))
