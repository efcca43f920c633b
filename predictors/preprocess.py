"""Channel preprocessing: EWMA smoothing, Kalman smoothing with gap bridging, normalisation.

The first stage of the paper's signal pipeline (Zhou & Wachs, section IV-A):
every channel is smoothed by an exponentially weighted moving average (EWMA,
eq. 1) and then normalised to zero mean and unit variance. This module offers
that, plus a constant-velocity Kalman filter as an alternative smoother for
motion channels, and the bridging of missing frames.

Shapes. Every function takes ``x`` of shape ``(*lead, T, C)``: one recording
is ``(T, C)``, a set of segments is ``(N, L_max, C)`` padded with NaN after
``lengths[i]`` frames (``lengths`` has shape ``lead``; None means every frame
is in the segment). The output has the shape of ``x``, NaN after the lengths.
Streaming (``reset(lead)`` then ``step(x_t)`` with ``x_t`` of shape
``(*lead, C)``) gives exactly the batch output, frame by frame.

Missing frames. A value is *missing* when it is not finite or when ``mask``
(True = missing, shape ``(*lead, T)`` or ``(*lead, T, C)``) says so. The
smoothers carry their state across a missing frame without a measurement
(EWMA: the state is held; Kalman: the state is predicted by the motion model)
and output that bridged value for up to ``max_gap`` consecutive missing
frames; from the next missing frame on the output is NaN (still missing) until
a measurement comes back. ``max_gap=0`` bridges nothing but still keeps the
filter going, so one lost frame never poisons the rest of a recording.

Which smoother when:

* **EWMA** (the paper, ``alpha=0.2``): one parameter, any channel, cheap. Its
  lag is ``(1 - alpha) / alpha`` = 4 frames (0.2 s at 20 Hz). Across a gap it
  holds the last value, which is right for slowly varying or noise-like
  channels (EMG envelopes, EEG, audio confidence) and short gaps.
* **Kalman, constant velocity**: for *motion* channels (joint positions,
  orientations, IMU angles), whose values move with momentum. It bridges a
  gap by extrapolating with the estimated velocity, which is much better than
  holding for the few frames a skeleton tracker loses, and much worse for
  long gaps (extrapolation drifts): keep ``max_gap`` small (a few frames).
  With ``rts=True`` it runs the Rauch–Tung–Striebel smoother, which uses
  future frames: offline analysis only, never for early prediction.
* **none**: when the data are already clean, or for the "raw" ablation.

Normalisation. The paper writes ``x = (s - mu) / sigma**2`` (dividing by the
variance); we divide by the standard deviation ``sigma``, which is what "zero
mean and unit variance" requires (dividing by the variance gives a variance of
``1 / sigma**2``). The statistics are fitted on training data only; computing
them on the whole data set, test subjects included, is the paper's "global"
choice, which leaks the test subject's statistics into training
(:class:`Standardizer` does whatever it is fitted on; the choice is made by
:class:`predictors.features.FeaturePipeline`).

This module is array arithmetic; it knows nothing of sensors or surgery.

References
----------
.. [1] T. Zhou and J. P. Wachs, "Early Prediction for Physical Human Robot
   Collaboration in the Operating Room", section IV-A, eq. (1).
.. [2] J. M. Lucas and M. S. Saccucci, "Exponentially weighted moving average
   control schemes", Technometrics 32(1), 1990.
.. [3] R. Labbe, "Kalman and Bayesian Filters in Python" (filterpy), ch. 8
   (constant-velocity model, ``Q_discrete_white_noise``) and ch. 13 (RTS).

Examples
--------
>>> import numpy as np
>>> x = np.array([[0.0], [1.0], [1.0], [np.nan], [1.0]])
>>> ewma(x, alpha=0.5)[:, 0].tolist()
[0.0, 0.5, 0.75, 0.75, 0.875]
>>> ewma(x, alpha=0.5, max_gap=0)[:, 0].tolist()
[0.0, 0.5, 0.75, nan, 0.875]
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np
from scipy.signal import lfilter

from evidence.exceptions import NotFittedError

__all__ = [
    "ewma",
    "kalman_smooth",
    "EWMASmoother",
    "KalmanSmoother",
    "Standardizer",
    "valid_frames",
    "infer_lengths",
]

#: Default number of consecutive missing frames that a smoother bridges.
DEFAULT_MAX_GAP = 5


# ---------------------------------------------------------------------------
# array checks shared by the signal pipeline (private; also used by
# predictors.filterbank and predictors.features)
# ---------------------------------------------------------------------------
def _as_signal(x: Any, owner: str, name: str = "x") -> np.ndarray:
    """``x`` as a float array of at least 2 dimensions ``(*lead, T, C)``."""
    try:
        arr = np.asarray(x, dtype=float)
    except (TypeError, ValueError) as exc:
        raise TypeError(f"The {name!r} parameter of {owner} must be a numeric array of shape "
                        f"(*lead, T, C). Got {type(x).__name__} instead.") from exc
    if arr.ndim < 2:
        raise ValueError(f"The {name!r} parameter of {owner} must have shape (*lead, T, C) "
                         f"with at least 2 dimensions. Got shape {arr.shape} instead.")
    if arr.shape[-2] == 0:
        raise ValueError(f"The {name!r} parameter of {owner} must have at least one frame "
                         f"(T >= 1). Got shape {arr.shape} instead.")
    return arr


def _as_lengths(lengths: Any, lead: tuple[int, ...], T: int, owner: str) -> np.ndarray:
    """``lengths`` as an int array of shape ``lead`` with ``1 <= L <= T`` (None: all T)."""
    if lengths is None:
        return np.full(lead, T, dtype=np.int64)
    arr = np.asarray(lengths)
    if arr.dtype.kind not in "iu":
        if arr.dtype.kind == "f" and np.all(np.isfinite(arr)) and np.all(arr == np.round(arr)):
            arr = arr.astype(np.int64)
        else:
            raise TypeError(f"The 'lengths' parameter of {owner} must be integers. "
                            f"Got dtype {arr.dtype} instead.")
    if arr.shape != lead:
        try:
            arr = np.broadcast_to(arr, lead)
        except ValueError:
            raise ValueError(f"The 'lengths' parameter of {owner} must have shape {lead} "
                             f"(the lead shape of x). Got shape {arr.shape} instead.") from None
    if arr.size and (arr.min() < 1 or arr.max() > T):
        raise ValueError(f"The 'lengths' parameter of {owner} must lie in [1, {T}] (T = frames "
                         f"of x). Got values in [{arr.min()}, {arr.max()}] instead.")
    return arr.astype(np.int64)


def _as_mask(mask: Any, shape: tuple[int, ...], owner: str) -> np.ndarray:
    """Missing-value mask broadcast to ``shape`` = ``(*lead, T, C)`` (None: all False)."""
    if mask is None:
        return np.zeros(shape, dtype=bool)
    m = np.asarray(mask)
    if m.dtype != bool:
        raise TypeError(f"The 'mask' parameter of {owner} must be boolean (True = missing). "
                        f"Got dtype {m.dtype} instead.")
    if m.shape == shape[:-1]:
        m = m[..., None]
    try:
        return np.broadcast_to(m, shape)
    except ValueError:
        raise ValueError(f"The 'mask' parameter of {owner} must have shape {shape[:-1]} "
                         f"(*lead, T) or {shape} (*lead, T, C). Got shape {m.shape} "
                         f"instead.") from None


def _check_max_gap(max_gap: Any, owner: str) -> int:
    if isinstance(max_gap, bool) or not isinstance(max_gap, (int, np.integer)) or max_gap < 0:
        raise ValueError(f"The 'max_gap' parameter of {owner} must be an int >= 0 (frames). "
                         f"Got {max_gap!r} instead.")
    return int(max_gap)


def valid_frames(lengths: Any, T: int) -> np.ndarray:
    """Boolean array ``(*lead, T)``: True for the frames inside each segment.

    Parameters
    ----------
    lengths : array_like of int, shape ``lead``
        Frames of each segment, ``1 <= L <= T``.
    T : int
        Padded length.

    Examples
    --------
    >>> valid_frames([2, 3], 3).astype(int).tolist()
    [[1, 1, 0], [1, 1, 1]]
    """
    lengths = np.asarray(lengths)
    return np.arange(T) < lengths[..., None]


def infer_lengths(x: Any) -> np.ndarray:
    """Segment lengths from NaN padding: one past the last frame with any finite value.

    Parameters
    ----------
    x : array_like, shape ``(*lead, T, C)``

    Returns
    -------
    ndarray of int, shape ``lead``
        At least 1 (a segment that is all NaN gets length 1).

    Examples
    --------
    >>> import numpy as np
    >>> x = np.array([[[1.0], [2.0], [np.nan]], [[1.0], [np.nan], [3.0]]])
    >>> infer_lengths(x).tolist()
    [2, 3]
    """
    arr = _as_signal(x, "infer_lengths")
    any_finite = np.isfinite(arr).any(axis=-1)  # (*lead, T)
    T = arr.shape[-2]
    last = T - np.argmax(any_finite[..., ::-1], axis=-1)
    return np.where(any_finite.any(axis=-1), last, 1).astype(np.int64)


def _fit_lengths(X: np.ndarray, lengths: Any, owner: str,
                 error: type[Exception] = ValueError) -> np.ndarray:
    """The lengths of the training segments ``X`` ``(N, L_max, C)`` of a learned source's ``fit``.

    Given, they must be ints in ``1..L_max`` of shape ``(N,)``; None: one
    past each segment's last frame with a finite value, and a segment with
    none is an error (raised as ``error``, naming ``owner``).
    """
    N, L = X.shape[:2]
    if lengths is None:
        anyfin = np.isfinite(X).any(axis=-1)
        lengths = np.where(anyfin.any(axis=1), L - np.argmax(anyfin[:, ::-1], axis=1), 0)
        if (lengths == 0).any():
            raise error(f"The 'X' argument of {owner} has segment(s) "
                        f"{np.flatnonzero(lengths == 0).tolist()[:10]} with no finite frame.")
    lengths = np.asarray(lengths)
    if lengths.shape != (N,) or not np.issubdtype(lengths.dtype, np.integer) \
            or lengths.min() < 1 or lengths.max() > L:
        got = (f"{lengths.dtype} of shape {lengths.shape}" if lengths.shape != (N,)
               or not np.issubdtype(lengths.dtype, np.integer)
               else f"values in {int(lengths.min())}..{int(lengths.max())}")
        raise error(f"The 'lengths' argument of {owner} must be ints in 1..{L} of shape "
                    f"({N},). Got {got} instead.")
    return lengths


def _missing_and_inside(arr: np.ndarray, lengths: Any, mask: Any, owner: str
                        ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    lead, T = arr.shape[:-2], arr.shape[-2]
    L = _as_lengths(lengths, lead, T, owner)
    inside = valid_frames(L, T)[..., None]  # (*lead, T, 1)
    missing = ~np.isfinite(arr) | _as_mask(mask, arr.shape, owner)
    return L, inside, missing


def _to_columns(a: np.ndarray) -> np.ndarray:
    """``(*lead, T, C)`` -> ``(T, K)`` with ``K = prod(lead) * C`` (a copy, C order)."""
    T = a.shape[-2]
    return np.ascontiguousarray(np.moveaxis(a, -2, 0).reshape(T, -1))


def _from_columns(cols: np.ndarray, shape: tuple[int, ...]) -> np.ndarray:
    T = shape[-2]
    moved = (T,) + shape[:-2] + shape[-1:]
    return np.moveaxis(cols.reshape(moved), 0, -2)


def _gap_lengths(present: np.ndarray) -> np.ndarray:
    """Per (T, K) entry: frames since the last present frame (0 where present; T+1 if none)."""
    T = present.shape[0]
    t = np.arange(T)[:, None]
    last = np.maximum.accumulate(np.where(present, t, -1), axis=0)
    return np.where(last >= 0, t - last, T + 1)


# ---------------------------------------------------------------------------
# EWMA
# ---------------------------------------------------------------------------
def _check_alpha(alpha: Any, owner: str) -> float:
    if isinstance(alpha, bool) or not isinstance(alpha, (int, float, np.floating, np.integer)) \
            or not 0.0 < float(alpha) <= 1.0:
        raise ValueError(f"The 'alpha' parameter of {owner} must be a float in (0, 1]. "
                         f"Got {alpha!r} instead.")
    return float(alpha)


def ewma(x: Any, alpha: float = 0.2, *, lengths: Any = None, mask: Any = None,
         max_gap: int = DEFAULT_MAX_GAP) -> np.ndarray:
    r"""Exponentially weighted moving average along time, per channel (paper eq. 1).

    .. math:: s_t = \alpha r_t + (1 - \alpha) s_{t-1}, \qquad s_0 = r_0

    A missing frame leaves the state unchanged (as if :math:`\alpha = 0` there)
    and outputs the held state for up to ``max_gap`` consecutive missing
    frames, NaN after that. Frames before the first measurement are NaN; the
    recursion starts at the first present frame with ``s = r``.

    Parameters
    ----------
    x : array_like, shape ``(*lead, T, C)``
        Raw signal, NaN-padded after ``lengths``.
    alpha : float in (0, 1]
        Weight of the new measurement (0.2 in the paper; 1 = no smoothing).
    lengths : array_like of int, shape ``lead``, optional
        Valid frames per segment; None means all ``T``.
    mask : array_like of bool, shape ``(*lead, T)`` or ``(*lead, T, C)``, optional
        True marks a missing frame (in addition to non-finite values).
    max_gap : int >= 0
        How many consecutive missing frames are bridged by the held value.

    Returns
    -------
    ndarray, shape of ``x``
        Smoothed signal, NaN after ``lengths`` and where not bridged.

    Notes
    -----
    Vectorised over every segment and channel at once: the present values of
    each (segment, channel) column are moved to the front of the column
    (a stable sort), one :func:`scipy.signal.lfilter` call runs the recursion
    on all columns, and the results are put back in place. No Python loop over
    segments or frames.

    Examples
    --------
    >>> ewma([[1.0], [0.0], [0.0]], alpha=0.2)[:, 0].round(3).tolist()
    [1.0, 0.8, 0.64]
    """
    owner = "ewma()"
    a = _check_alpha(alpha, owner)
    max_gap = _check_max_gap(max_gap, owner)
    arr = _as_signal(x, owner)
    _, inside, missing = _missing_and_inside(arr, lengths, mask, owner)
    present = _to_columns(inside & ~missing)
    cols = _to_columns(arr)
    T = cols.shape[0]
    if present.all():  # nothing missing, no padding
        zi = ((1.0 - a) * cols[0])[None]
        out = lfilter([a], [1.0, a - 1.0], cols, axis=0, zi=zi)[0]
    elif not _to_columns(inside & missing).any():
        # only padding after the lengths: the recursion never reads it (it is causal)
        cols = np.where(present, cols, 0.0)
        zi = ((1.0 - a) * cols[0])[None]
        out = lfilter([a], [1.0, a - 1.0], cols, axis=0, zi=zi)[0]
    else:
        order = np.argsort(~present, axis=0, kind="stable")
        packed = np.take_along_axis(cols, order, axis=0)
        n_present = present.sum(axis=0)
        packed = np.where(np.arange(T)[:, None] < n_present, packed, 0.0)
        zi = ((1.0 - a) * packed[0])[None]
        filt = lfilter([a], [1.0, a - 1.0], packed, axis=0, zi=zi)[0]
        rank = np.cumsum(present, axis=0) - 1  # index of the latest present value
        out = np.take_along_axis(filt, np.maximum(rank, 0), axis=0)
        keep = present | (_gap_lengths(present) <= max_gap) & (rank >= 0)
        out = np.where(keep, out, np.nan)
    out = _from_columns(out, arr.shape)
    return np.where(inside, out, np.nan)


class EWMASmoother:
    """EWMA as an object: batch :meth:`transform` and streaming :meth:`step`.

    Parameters
    ----------
    alpha : float in (0, 1]
        See :func:`ewma`.
    max_gap : int >= 0
        See :func:`ewma`.

    Examples
    --------
    >>> import numpy as np
    >>> sm = EWMASmoother(alpha=0.5)
    >>> x = np.array([[2.0, 0.0], [4.0, np.nan], [4.0, 2.0]])
    >>> sm.reset()
    >>> np.array([sm.step(row) for row in x]).tolist() == sm.transform(x).tolist()
    True
    """

    causal = True

    def __init__(self, alpha: float = 0.2, max_gap: int = DEFAULT_MAX_GAP) -> None:
        self.alpha = _check_alpha(alpha, "EWMASmoother")
        self.max_gap = _check_max_gap(max_gap, "EWMASmoother")
        self._state: np.ndarray | None = None

    def transform(self, x: Any, lengths: Any = None, mask: Any = None) -> np.ndarray:
        """Batch smoothing, ``(*lead, T, C)`` -> same shape (see :func:`ewma`)."""
        return ewma(x, self.alpha, lengths=lengths, mask=mask, max_gap=self.max_gap)

    def reset(self, lead: tuple[int, ...] = ()) -> None:
        """Forget the state; the next :meth:`step` is frame 0."""
        self._state = None
        self._lead = tuple(lead)

    def step(self, x_t: Any, missing: Any = None) -> np.ndarray:
        """One frame ``(*lead, C)`` -> smoothed ``(*lead, C)``, equal to :meth:`transform`."""
        x_t = np.asarray(x_t, dtype=float)
        miss = ~np.isfinite(x_t)
        if missing is not None:
            m = np.asarray(missing, dtype=bool)
            miss = miss | (m[..., None] if m.ndim < x_t.ndim else m)
        if self._state is None:
            self._state = np.full(x_t.shape, np.nan)
            self._gap = np.zeros(x_t.shape, dtype=np.int64)
        s = self._state
        started = np.isfinite(s)
        new = np.where(started, self.alpha * x_t + (1.0 - self.alpha) * s, x_t)
        self._state = np.where(miss, s, new)
        self._gap = np.where(miss, self._gap + 1, 0)
        return np.where(self._gap <= self.max_gap, self._state, np.nan)

    def __repr__(self) -> str:
        return f"EWMASmoother(alpha={self.alpha}, max_gap={self.max_gap})"


# ---------------------------------------------------------------------------
# Kalman (constant velocity), vectorised over columns
# ---------------------------------------------------------------------------
def _cv_process_noise(process_var: float) -> np.ndarray:
    """Q of the constant-velocity model with dt = 1 frame (piecewise white noise)."""
    from filterpy.common import Q_discrete_white_noise

    return np.asarray(Q_discrete_white_noise(dim=2, dt=1.0, var=process_var), dtype=float)


def _check_positive(value: Any, name: str, owner: str) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float, np.floating, np.integer)) \
            or not float(value) > 0 or not np.isfinite(value):
        raise ValueError(f"The {name!r} parameter of {owner} must be a finite float > 0. "
                         f"Got {value!r} instead.")
    return float(value)


def kalman_smooth(x: Any, *, process_var: float = 0.01, measurement_var: float = 1.0,
                  initial_velocity_var: float = 1.0, lengths: Any = None, mask: Any = None,
                  max_gap: int = DEFAULT_MAX_GAP, rts: bool = False) -> np.ndarray:
    r"""Constant-velocity Kalman filter (or RTS smoother) per channel, bridging gaps.

    Each channel is a position :math:`p` with velocity :math:`v`, one frame per
    step: :math:`F = [[1, 1], [0, 1]]`, :math:`H = [1, 0]`, measurement noise
    :math:`R` = ``measurement_var`` and piecewise white-noise acceleration
    :math:`Q` = ``filterpy.common.Q_discrete_white_noise(2, 1, process_var)``.
    The filter starts at the first present frame with :math:`x = [r_0, 0]`,
    :math:`P = diag(R, initial\_velocity\_var)` and outputs :math:`r_0` there
    (as the EWMA does). A missing frame gets the prediction only (no update);
    it is output for up to ``max_gap`` consecutive missing frames, NaN after.

    Parameters
    ----------
    x : array_like, shape ``(*lead, T, C)``
        Raw signal, NaN-padded after ``lengths``.
    process_var, measurement_var, initial_velocity_var : float > 0
        Noise variances in squared signal units per frame. The smoothed values
        are linear in the data, so only the ratios matter: the defaults
        (``Q/R = 0.01``) follow a motion that changes its velocity slowly
        relative to the measurement noise; raise ``process_var`` to follow
        faster motion with less smoothing.
    lengths : array_like of int, shape ``lead``, optional
    mask : array_like of bool, shape ``(*lead, T)`` or ``(*lead, T, C)``, optional
        True marks a missing frame (in addition to non-finite values).
    max_gap : int >= 0
        Consecutive missing frames bridged by the model's prediction.
    rts : bool
        Run the Rauch–Tung–Striebel backward pass: smoothed estimates that use
        *future* frames. Non-causal, so not for early prediction or streaming.

    Returns
    -------
    ndarray, shape of ``x``
        Position estimates, NaN after ``lengths`` and where not bridged.

    Notes
    -----
    The recursion runs one Python iteration per frame, vectorised over every
    (segment, channel) column (2x2 covariances held as three arrays), so a
    batch of segments costs ``T`` numpy steps, not ``N * C * T`` filterpy calls.
    It equals :class:`filterpy.kalman.KalmanFilter` (and its ``rts_smoother``)
    on each column, which the tests check.

    Examples
    --------
    >>> import numpy as np
    >>> x = np.array([[0.0], [1.0], [2.0], [np.nan], [4.0]])
    >>> out = kalman_smooth(x, process_var=1e-4, measurement_var=1e-6,
    ...                     initial_velocity_var=100.0)
    >>> out[:, 0].round(3).tolist()  # the gap is bridged by the velocity
    [0.0, 1.0, 2.0, 3.0, 4.0]
    """
    owner = "kalman_smooth()"
    q = _check_positive(process_var, "process_var", owner)
    r = _check_positive(measurement_var, "measurement_var", owner)
    v0 = _check_positive(initial_velocity_var, "initial_velocity_var", owner)
    max_gap = _check_max_gap(max_gap, owner)
    arr = _as_signal(x, owner)
    _, inside, missing = _missing_and_inside(arr, lengths, mask, owner)
    present = _to_columns(inside & ~missing)
    z = np.where(present, _to_columns(arr), 0.0)
    T, K = z.shape
    Q = _cv_process_noise(q)
    p = np.zeros(K); v = np.zeros(K)
    P11 = np.zeros(K); P12 = np.zeros(K); P22 = np.zeros(K)
    started = np.zeros(K, dtype=bool)
    out = np.full((T, K), np.nan)
    if rts:
        xf = np.full((T, 2, K), np.nan)
        Pf = np.zeros((T, 3, K)); Pp = np.zeros((T, 3, K))
    for t in range(T):
        # predict (columns already started)
        pp = p + v
        pP11 = P11 + 2.0 * P12 + P22 + Q[0, 0]
        pP12 = P12 + P22 + Q[0, 1]
        pP22 = P22 + Q[1, 1]
        # update where a measurement is present
        S = pP11 + r
        K1 = pP11 / S
        K2 = pP12 / S
        resid = z[t] - pp
        upd = present[t] & started
        init = present[t] & ~started
        p = np.where(upd, pp + K1 * resid, np.where(init, z[t], pp))
        v = np.where(upd, v + K2 * resid, np.where(init, 0.0, v))
        P11 = np.where(upd, (1.0 - K1) * pP11, np.where(init, r, pP11))
        P12 = np.where(upd, (1.0 - K1) * pP12, np.where(init, 0.0, pP12))
        P22 = np.where(upd, pP22 - K2 * pP12, np.where(init, v0, pP22))
        started = started | present[t]
        out[t] = np.where(started, p, np.nan)
        if rts:
            xf[t] = (p, v)
            Pp[t] = (pP11, pP12, pP22)
            Pf[t] = (P11, P12, P22)
    if rts:
        out = _rts_backward(xf, Pf, Pp, out, started_at=np.argmax(present, axis=0),
                            any_present=present.any(axis=0))
    gap = _gap_lengths(present)
    out = np.where(present | (gap <= max_gap), out, np.nan)
    return np.where(inside, _from_columns(out, arr.shape), np.nan)


def _rts_backward(xf: np.ndarray, Pf: np.ndarray, Pp: np.ndarray, out: np.ndarray, *,
                  started_at: np.ndarray, any_present: np.ndarray) -> np.ndarray:
    """Rauch–Tung–Striebel pass over filtered means ``xf`` (T, 2, K) and covariances."""
    T = xf.shape[0]
    xs = xf[T - 1].copy()
    res = out.copy()
    res[T - 1] = xs[0]
    for t in range(T - 2, -1, -1):
        f11, f12, f22 = Pf[t]
        n11, n12, n22 = Pp[t + 1]  # predicted covariance of frame t+1
        # C = Pf F^T inv(Pp); F^T = [[1, 0], [1, 1]]
        a11 = f11 + f12; a12 = f12
        a21 = f12 + f22; a22 = f22
        det = n11 * n22 - n12 * n12
        with np.errstate(divide="ignore", invalid="ignore"):
            i11 = n22 / det; i12 = -n12 / det; i22 = n11 / det
        C11 = a11 * i11 + a12 * i12; C12 = a11 * i12 + a12 * i22
        C21 = a21 * i11 + a22 * i12; C22 = a21 * i12 + a22 * i22
        pred_p = xf[t, 0] + xf[t, 1]
        pred_v = xf[t, 1]
        dp = xs[0] - pred_p
        dv = xs[1] - pred_v
        new_p = xf[t, 0] + C11 * dp + C12 * dv
        new_v = xf[t, 1] + C21 * dp + C22 * dv
        active = any_present & (t >= started_at)  # frames after the filter started
        xs = np.where(active, np.stack([new_p, new_v]), xs)
        res[t] = np.where(active, xs[0], np.nan)
    return res


class KalmanSmoother:
    """Constant-velocity Kalman filter as an object: batch and streaming.

    Parameters are those of :func:`kalman_smooth`. Streaming is the forward
    filter; ``rts=True`` is batch only (it needs the future).

    Examples
    --------
    >>> import numpy as np
    >>> ks = KalmanSmoother(process_var=0.1)
    >>> x = np.array([[0.0], [1.0], [np.nan], [2.5], [3.0]])
    >>> ks.reset()
    >>> steps = np.array([ks.step(row) for row in x])
    >>> bool(np.allclose(steps, ks.transform(x)))
    True
    """

    causal = True

    def __init__(self, process_var: float = 0.01, measurement_var: float = 1.0,
                 initial_velocity_var: float = 1.0, max_gap: int = DEFAULT_MAX_GAP,
                 rts: bool = False) -> None:
        owner = "KalmanSmoother"
        self.process_var = _check_positive(process_var, "process_var", owner)
        self.measurement_var = _check_positive(measurement_var, "measurement_var", owner)
        self.initial_velocity_var = _check_positive(initial_velocity_var,
                                                    "initial_velocity_var", owner)
        self.max_gap = _check_max_gap(max_gap, owner)
        self.rts = bool(rts)
        self.causal = not self.rts
        self._x: np.ndarray | None = None

    def transform(self, x: Any, lengths: Any = None, mask: Any = None) -> np.ndarray:
        """Batch smoothing, ``(*lead, T, C)`` -> same shape (see :func:`kalman_smooth`)."""
        return kalman_smooth(x, process_var=self.process_var,
                             measurement_var=self.measurement_var,
                             initial_velocity_var=self.initial_velocity_var,
                             lengths=lengths, mask=mask, max_gap=self.max_gap, rts=self.rts)

    def reset(self, lead: tuple[int, ...] = ()) -> None:
        """Forget the state; the next :meth:`step` is frame 0."""
        if self.rts:
            raise ValueError("KalmanSmoother(rts=True) cannot stream: the RTS smoother needs "
                             "future frames. Use rts=False for streaming.")
        self._x = None

    def step(self, x_t: Any, missing: Any = None) -> np.ndarray:
        """One frame ``(*lead, C)`` -> estimate ``(*lead, C)``, equal to :meth:`transform`."""
        if self.rts:
            self.reset()
        z = np.asarray(x_t, dtype=float)
        miss = ~np.isfinite(z)
        if missing is not None:
            m = np.asarray(missing, dtype=bool)
            miss = miss | (m[..., None] if m.ndim < z.ndim else m)
        if self._x is None:
            shape = z.shape
            self._x = np.zeros((2,) + shape)
            self._P = np.zeros((3,) + shape)
            self._started = np.zeros(shape, dtype=bool)
            self._gap = np.zeros(shape, dtype=np.int64)
            self._Q = _cv_process_noise(self.process_var)
        Q, r = self._Q, self.measurement_var
        p, v = self._x
        P11, P12, P22 = self._P
        pp = p + v
        pP11 = P11 + 2.0 * P12 + P22 + Q[0, 0]
        pP12 = P12 + P22 + Q[0, 1]
        pP22 = P22 + Q[1, 1]
        S = pP11 + r
        K1, K2 = pP11 / S, pP12 / S
        resid = np.where(miss, 0.0, z) - pp
        present = ~miss
        upd = present & self._started
        init = present & ~self._started
        zz = np.where(miss, 0.0, z)
        p = np.where(upd, pp + K1 * resid, np.where(init, zz, pp))
        v = np.where(upd, v + K2 * resid, np.where(init, 0.0, v))
        P11 = np.where(upd, (1.0 - K1) * pP11, np.where(init, r, pP11))
        P12 = np.where(upd, (1.0 - K1) * pP12, np.where(init, 0.0, pP12))
        P22 = np.where(upd, pP22 - K2 * pP12, np.where(init, self.initial_velocity_var, pP22))
        self._x = np.stack([p, v])
        self._P = np.stack([P11, P12, P22])
        self._started = self._started | present
        self._gap = np.where(present, 0, self._gap + 1)
        return np.where(self._started & (self._gap <= self.max_gap), p, np.nan)

    def __repr__(self) -> str:
        return (f"KalmanSmoother(process_var={self.process_var}, "
                f"measurement_var={self.measurement_var}, "
                f"initial_velocity_var={self.initial_velocity_var}, max_gap={self.max_gap}, "
                f"rts={self.rts})")


# ---------------------------------------------------------------------------
# normalisation
# ---------------------------------------------------------------------------
class Standardizer:
    r"""Per-channel zero mean and unit variance: :math:`x = (s - \mu_c) / \sigma_c`.

    The paper divides by :math:`\sigma_c^2`; we divide by :math:`\sigma_c`
    (population standard deviation, ``ddof=0``), which is what unit variance
    means. The statistics are those of the data given to :meth:`fit`: pass
    training data only; fitting on the whole data set is the paper's leaking
    "global" choice. A channel that is constant in the fit data gets
    :math:`\sigma_c = 1` (it is only centred), so that nothing divides by zero.

    Parameters
    ----------
    channels : sequence of str, optional
        Names of the channels, kept for reprs and files.

    Attributes
    ----------
    mean_, scale_ : ndarray, shape ``(C,)``
        Fitted :math:`\mu_c` and :math:`\sigma_c`.

    Examples
    --------
    >>> import numpy as np
    >>> st = Standardizer().fit(np.array([[0.0, 5.0], [2.0, 5.0]]))
    >>> st.mean_.tolist(), st.scale_.tolist()
    ([1.0, 5.0], [1.0, 1.0])
    >>> st.transform(np.array([[3.0, 6.0]])).tolist()
    [[2.0, 1.0]]
    """

    def __init__(self, channels: Sequence[str] | None = None) -> None:
        self.channels = None if channels is None else [str(c) for c in channels]

    def fit(self, x: Any, lengths: Any = None) -> Standardizer:
        """Fit :math:`\\mu_c, \\sigma_c` on the finite values of the valid frames.

        Parameters
        ----------
        x : array_like, shape ``(*lead, T, C)``
        lengths : array_like of int, shape ``lead``, optional
        """
        owner = "Standardizer.fit()"
        arr = _as_signal(x, owner)
        L = _as_lengths(lengths, arr.shape[:-2], arr.shape[-2], owner)
        ok = np.isfinite(arr) & valid_frames(L, arr.shape[-2])[..., None]
        flat_ok = ok.reshape(-1, arr.shape[-1])
        flat = np.where(ok, arr, 0.0).reshape(-1, arr.shape[-1])
        n = flat_ok.sum(axis=0)
        if np.any(n == 0):
            bad = np.flatnonzero(n == 0).tolist()
            raise ValueError(f"The 'x' parameter of {owner} must have at least one finite value "
                             f"per channel. Got none for channel indices {bad}.")
        mean = flat.sum(axis=0) / n
        var = (np.where(flat_ok, flat - mean, 0.0) ** 2).sum(axis=0) / n
        scale = np.sqrt(var)
        self.mean_ = mean
        self.scale_ = np.where(scale > 1e-12 * np.maximum(1.0, np.abs(mean)), scale, 1.0)
        return self

    def _check_fitted(self, owner: str) -> None:
        if not hasattr(self, "mean_"):
            raise NotFittedError(f"{owner}: this Standardizer is not fitted yet; call fit() "
                                 f"first.")

    def transform(self, x: Any, lengths: Any = None) -> np.ndarray:
        """Normalise ``(*lead, T, C)``; NaN after ``lengths`` (the shape of ``x``)."""
        owner = "Standardizer.transform()"
        self._check_fitted(owner)
        arr = _as_signal(x, owner)
        if arr.shape[-1] != self.mean_.shape[0]:
            raise ValueError(f"The 'x' parameter of {owner} must have {self.mean_.shape[0]} "
                             f"channels (as fitted). Got {arr.shape[-1]} instead.")
        out = (arr - self.mean_) / self.scale_
        if lengths is not None:
            L = _as_lengths(lengths, arr.shape[:-2], arr.shape[-2], owner)
            out = np.where(valid_frames(L, arr.shape[-2])[..., None], out, np.nan)
        return out

    def step(self, x_t: Any) -> np.ndarray:
        """Normalise one frame ``(*lead, C)``."""
        self._check_fitted("Standardizer.step()")
        return (np.asarray(x_t, dtype=float) - self.mean_) / self.scale_

    def to_dict(self) -> dict[str, Any]:
        """Plain-JSON state: ``{"mean": [...], "scale": [...], "channels": ...}``."""
        self._check_fitted("Standardizer.to_dict()")
        return {"mean": self.mean_.tolist(), "scale": self.scale_.tolist(),
                "channels": self.channels}

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> Standardizer:
        """Inverse of :meth:`to_dict`."""
        mean = np.asarray(d["mean"], dtype=float)
        scale = np.asarray(d["scale"], dtype=float)
        if mean.ndim != 1 or mean.shape != scale.shape or not np.all(scale > 0):
            raise ValueError("Standardizer.from_dict(): 'mean' and 'scale' must be equal-length "
                             f"lists with scale > 0. Got {mean.shape} and {scale.shape}.")
        st = cls(d.get("channels"))
        st.mean_, st.scale_ = mean, scale
        return st

    def __repr__(self) -> str:
        if not hasattr(self, "mean_"):
            return "Standardizer(unfitted)"
        return f"Standardizer(C={self.mean_.shape[0]})"
