"""LSTM evidence sources (torch): one recurrent network per sensor, or over all channels.

This module is for turning a learned sequence classifier into an evidence
source: :class:`LSTMSource` trains an LSTM on labelled, variable-length segments
and emits one mass per frame on its frame of discernment. It is not a general
deep-learning toolkit (one layer, one architecture, the paper's
hyper-parameters) and it does no feature engineering: preprocessing, the filter
bank and feature selection live in :mod:`predictors.preprocess`,
:mod:`predictors.filterbank` and :mod:`predictors.features`.

The network is the paper's (Zhou & Wachs, section IV-C-1, eq. 5)::

    f_t = σ(W_f [x_t, h_{t-1}] + b_f)      c_t = f_t ⊙ c_{t-1} + i_t ⊙ g_t
    i_t = σ(W_i [x_t, h_{t-1}] + b_i)      h_t = o_t ⊙ tanh(c_t)
    g_t = tanh(W_g [x_t, h_{t-1}] + b_g)   y_t = softmax(W_y h_t + b_y)
    o_t = σ(W_o [x_t, h_{t-1}] + b_o)

with an output at *every* time step, so that one forward pass gives the
prediction at every τ. The softmax output ``y_t`` is a Bayesian mass
(``m({frame[k]}) = y_t[k]``), optionally discounted by a calibrated reliability
``r`` (``m({frame[k]}) = r·y_t[k]``, ``m(Ω) = 1 - r``).

Missing frames. A frame that is masked (``mask`` / ``dropped``) or entirely
non-finite (NaN padding after a segment's end, a sensor that delivered nothing)
gives the vacuous mass, and the recurrent state *skips* it: ``(h, c)`` carry
over unchanged, exactly as if the frame had been left out of the sequence. The
batch pass and the streaming :meth:`LSTMSource.step` do the same. A frame with
only *some* channels non-finite is an error (bridge gaps first, e.g. with
:mod:`predictors.preprocess`).

Importing this module imports torch; ``import predictors`` does not.
"""

from __future__ import annotations

import contextlib
import copy
import json
import math
import numbers
import os
from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import nn

from evidence.files import atomic_write
from evidence import Frame, Mass
from evidence.exceptions import NotFittedError
from predictors._files import read_config
from predictors.exceptions import PredictorError, _FileError
from predictors.preprocess import _fit_lengths
from evidence.sources import EvidenceSource, FusionState

__all__ = ["LSTMSource", "ModelFileError", "RELIABILITY_METHODS", "toy_segments"]

#: Calibrations of the reliability fitted on the validation split (see :class:`LSTMSource`).
RELIABILITY_METHODS = ("accuracy", "elouedi", "temperature", "temperature+accuracy",
                       "temperature+elouedi")
_TARGETS = ("every_step", "last")
_FORMAT = "earlyturn.predictors.lstm"
_FORMAT_VERSION = 1
_WEIGHTS_NAME = "lstm.pt"
_CONFIG_NAME = "lstm.json"
_SINGLETONS = [1 << np.arange(n) for n in range(17)]  # bitmask of {frame[k]} for k < n


class ModelFileError(_FileError, PredictorError):
    """A saved model file is unreadable, corrupted, or does not match its configuration.

    ``ModelFileError(path, message)``.

    Attributes
    ----------
    path : str
        The offending file.
    """


# ---------------------------------------------------------------------------
# parameter checks (messages name the parameter, the owner, what was expected and what came)
# ---------------------------------------------------------------------------

def _bad(param: str, expected: str, got: Any, exc: type[Exception] = ValueError) -> Exception:
    return exc(f"The {param!r} parameter of LSTMSource must be {expected}. Got {got!r} instead.")


def _is_int(v: Any) -> bool:
    return isinstance(v, numbers.Integral) and not isinstance(v, bool)


def _check_pos_int(param: str, v: Any) -> None:
    if not _is_int(v):
        raise _bad(param, "a positive int", v, TypeError)
    if v < 1:
        raise _bad(param, "a positive int", v)


def _resolve_device(device: Any) -> torch.device:
    if not isinstance(device, (str, torch.device)):
        raise _bad("device", "a str such as 'cpu', 'cuda' or 'cuda:1'", device, TypeError)
    try:
        dev = torch.device(device)
    except (RuntimeError, ValueError):
        raise _bad("device", "a torch device string such as 'cpu', 'cuda' or 'cuda:1'", device) from None
    if dev.type not in ("cpu", "cuda"):
        raise _bad("device", "'cpu' or 'cuda[:index]'", device)
    if dev.type == "cuda":
        if not torch.cuda.is_available():
            raise ValueError(
                f"The 'device' parameter of LSTMSource is {device!r}, but CUDA is not available "
                f"here (torch {torch.__version__}, torch.cuda.is_available() is False). "
                "Use device='cpu'.")
        if dev.index is not None and dev.index >= torch.cuda.device_count():
            raise ValueError(
                f"The 'device' parameter of LSTMSource is {device!r}, but only "
                f"{torch.cuda.device_count()} CUDA device(s) are visible.")
    return dev


@contextlib.contextmanager
def _threads(n: int | None) -> Iterator[None]:
    """Run torch with ``n`` intra-op threads, restoring the previous count afterwards."""
    if n is None:
        yield
        return
    old = torch.get_num_threads()
    torch.set_num_threads(n)
    try:
        yield
    finally:
        torch.set_num_threads(old)


# ---------------------------------------------------------------------------
# the network and its numpy twin
# ---------------------------------------------------------------------------

class _Net(nn.Module):
    """One LSTM layer and a linear read-out at every time step (logits)."""

    def __init__(self, n_features: int, hidden_size: int, n_classes: int) -> None:
        super().__init__()
        self.lstm = nn.LSTM(n_features, hidden_size, batch_first=True)
        self.head = nn.Linear(hidden_size, n_classes)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        out, _ = self.lstm(x)
        return self.head(out)


def _split_step(counts: np.ndarray) -> int:
    """Where to cut a batch's time axis so that the frames after the cut run only for the
    sequences that reach them (0: no cut).

    The LSTM runs every sequence of a batch up to the longest, so a batch of
    a few long and many short segments pays for padding. Cut at ``b``, the
    batch costs ``B·b + n_long·(lb − b)`` steps (plus about two full-batch
    steps for the second call) instead of ``B·lb``; the ``b`` with the
    lowest cost is taken when it saves at least a tenth.
    """
    lb, B = int(counts.max()), len(counts)
    best, best_cost = 0, float(B * lb)
    for b in np.unique(counts):
        b = int(b)
        if b >= lb:
            continue
        cost = B * b + int((counts > b).sum()) * (lb - b) + 2 * B
        if cost < best_cost:
            best, best_cost = b, cost
    return best if best_cost <= 0.9 * B * lb else 0


def _selected_logits(net: _Net, xt: torch.Tensor, yt: torch.Tensor, ct: torch.Tensor,
                     loss_mask: torch.Tensor, idx: torch.Tensor
                     ) -> tuple[torch.Tensor, torch.Tensor]:
    """The logits and labels of the batch ``idx`` at its ``loss_mask`` steps.

    The LSTM is causal, so the steps after a sequence's end change nothing
    before it: the batch runs to :func:`_split_step` for all its sequences,
    then on, from their carried state, for those that are longer. The same
    logits as one padded call, rows in another order (the loss is a sum).
    """
    counts = ct[idx]
    lb = int(counts.max())
    b = _split_step(counts.cpu().numpy())
    if b == 0:
        logits = net(xt[idx, :lb])
        m = loss_mask[idx, :lb]
        return logits[m], yt[idx][:, None].expand(-1, lb)[m]
    out1, (h, c) = net.lstm(xt[idx, :b])
    m1 = loss_mask[idx, :b]
    longer = counts > b
    rest = idx[longer]
    out2, _ = net.lstm(xt[rest, b:lb], (h[:, longer], c[:, longer]))
    m2 = loss_mask[rest, b:lb]
    logits = torch.cat([net.head(out1)[m1], net.head(out2)[m2]])
    target = torch.cat([yt[idx][:, None].expand(-1, b)[m1],
                        yt[rest][:, None].expand(-1, lb - b)[m2]])
    return logits, target


def _expected_shapes(n_features: int, hidden_size: int, n_classes: int) -> dict[str, tuple[int, ...]]:
    h4 = 4 * hidden_size
    return {
        "lstm.weight_ih_l0": (h4, n_features),
        "lstm.weight_hh_l0": (h4, hidden_size),
        "lstm.bias_ih_l0": (h4,),
        "lstm.bias_hh_l0": (h4,),
        "head.weight": (n_classes, hidden_size),
        "head.bias": (n_classes,),
    }


def _softmax(z: np.ndarray) -> np.ndarray:
    e = np.exp(z - z.max(axis=-1, keepdims=True))
    return e / e.sum(axis=-1, keepdims=True)


class _Cell:
    """The LSTM cell and read-out in float64 numpy, for the per-frame streaming step.

    A torch call costs tens of microseconds of dispatch for a 32-unit cell; a
    dozen small numpy operations cost a few each. Two exact rewrites make it
    cheap: the gate rows are reordered from torch's (i, f, g, o) to
    (i, f, o, g), and the rows of the three sigmoid gates are scaled by 1/2
    (exact in binary floating point), so that one ``tanh`` over all ``4H``
    pre-activations gives every gate through ``σ(z) = (1 + tanh(z/2)) / 2``.
    """

    __slots__ = ("w_x", "w_h", "b", "w_y", "b_y", "hidden")

    def __init__(self, weights: dict[str, np.ndarray], temperature: float) -> None:
        H = weights["lstm.weight_hh_l0"].shape[1]
        order = np.r_[0:2 * H, 3 * H:4 * H, 2 * H:3 * H]  # (i, f, g, o) -> (i, f, o, g)
        scale = np.r_[np.full(3 * H, 0.5), np.ones(H)]
        w_ih = weights["lstm.weight_ih_l0"].astype(np.float64)[order] * scale[:, None]
        w_hh = weights["lstm.weight_hh_l0"].astype(np.float64)[order] * scale[:, None]
        b = (weights["lstm.bias_ih_l0"].astype(np.float64)
             + weights["lstm.bias_hh_l0"].astype(np.float64))[order] * scale
        self.w_x = np.ascontiguousarray(w_ih.T)
        self.w_h = np.ascontiguousarray(w_hh.T)
        self.b = b
        # the temperature divides the logits: fold it into the read-out
        self.w_y = np.ascontiguousarray(weights["head.weight"].astype(np.float64).T) / temperature
        self.b_y = weights["head.bias"].astype(np.float64) / temperature
        self.hidden = H

    def __call__(self, x: np.ndarray, h: np.ndarray, c: np.ndarray
                 ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """One step: ``x`` ``(*lead, C)``, ``h``, ``c`` ``(*lead, H)`` -> ``(h, c, p)``."""
        H3 = 3 * self.hidden
        z = x @ self.w_x
        z += h @ self.w_h
        z += self.b
        np.tanh(z, out=z)
        gates = z[..., :H3]
        gates *= 0.5
        gates += 0.5
        c_new = z[..., self.hidden:2 * self.hidden] * c
        c_new += z[..., :self.hidden] * z[..., H3:]
        h_new = np.tanh(c_new)
        h_new *= z[..., 2 * self.hidden:H3]
        logits = h_new @ self.w_y
        logits += self.b_y
        logits -= logits.max(axis=-1, keepdims=True)
        np.exp(logits, out=logits)
        logits /= logits.sum(axis=-1, keepdims=True)
        return h_new, c_new, logits


# ---------------------------------------------------------------------------
# input handling shared by fit, predict_proba, evaluate and step
# ---------------------------------------------------------------------------

def _missing_frames(x: np.ndarray, param: str) -> np.ndarray:
    """Frames (all but the last axis) whose channels are all non-finite; error on partial ones."""
    finite = np.isfinite(x)
    if finite.all():
        return np.zeros(x.shape[:-1], dtype=bool)
    none = ~finite.any(axis=-1)
    partial = ~finite.all(axis=-1) & ~none
    if partial.any():
        where = tuple(int(i) for i in np.argwhere(partial)[0])
        raise ValueError(
            f"The {param!r} argument of LSTMSource has a frame with some but not all channels "
            f"non-finite (first at index {where}). A frame is either complete or entirely missing "
            "(all NaN); bridge partial gaps before the LSTM (see predictors.preprocess).")
    return none


def _compact(x: np.ndarray, missing: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Move each row's present frames to the front, in order.

    Parameters
    ----------
    x : ndarray, shape ``(B, T, C)``
    missing : ndarray of bool, shape ``(B, T)``

    Returns
    -------
    xc : ndarray, shape ``(B, T, C)``
        Present frames first (zeros after them).
    order : ndarray of int, shape ``(B, T)``
        ``xc[b, j] = x[b, order[b, j]]``.
    counts : ndarray of int, shape ``(B,)``
        Number of present frames per row.
    """
    order = np.argsort(missing, axis=1, kind="stable")
    counts = (~missing).sum(axis=1)
    xc = np.take_along_axis(x, order[..., None], axis=1)
    xc[np.arange(x.shape[1])[None, :] >= counts[:, None]] = 0.0
    return xc, order, counts


# ---------------------------------------------------------------------------
# the source
# ---------------------------------------------------------------------------

class LSTMSource(EvidenceSource):
    """An LSTM over a set of channels, as an evidence source with one mass per frame.

    Parameters
    ----------
    name : str
        Name of the source (e.g. ``"myo"``), used in fusion traces and errors.
    frame : Frame
        Its frame of discernment; class label ``k`` <-> ``frame[k]``. At least
        two hypotheses; the network has ``len(frame)`` outputs.
    hidden_size : int, default 32
        LSTM units (the paper: 32).
    lr : float, default 1e-3
        Adam learning rate (the paper: 0.001).
    batch_size : int, default 128
        Segments per gradient step (the paper: 128).
    max_epochs : int, default 200
        Upper bound on passes over the training segments.
    patience : int, default 10
        Early stopping: training stops when the validation loss has not
        improved for this many epochs; the weights of the best epoch are kept.
        This replaces the paper's fixed 100,000 training iterations (see
        ``docs/lstm.md`` for the epoch counts it gives).
    val_fraction : float, default 0.2
        Fraction of the training *groups* (subjects) held out for early
        stopping and calibration; at least one group when > 0 and there are
        two or more groups. 0 trains for ``max_epochs`` without validation.
    seed : int or None, default 0
        Seeds the weight initialisation (``torch.manual_seed`` inside a forked
        RNG, so the global torch RNG is untouched) and the shuffling and split
        (a numpy ``Generator``). Equal seeds give equal weights on CPU; None
        draws a fresh seed from the operating system's entropy.
    threads : int or None, default None
        Torch intra-op threads inside :meth:`fit` and the batch forward pass
        (restored afterwards); None leaves torch's setting alone.
    device : str, default "cpu"
        ``"cpu"``, or ``"cuda"`` / ``"cuda:i"`` (an error when CUDA is absent).
        The per-frame :meth:`step` always runs on the CPU in numpy.
    reliability : None, float, or one of :data:`RELIABILITY_METHODS`, default None
        None: the softmax is a Bayesian mass (the paper). A float ``r`` in
        [0, 1]: a fixed discount. ``"accuracy"``: ``r`` is the chance-corrected
        accuracy on the validation split, ``(acc - 1/n) / (1 - 1/n)`` clipped to
        [0, 1]. ``"elouedi"``: ``r`` minimises the squared distance between the
        discounted pignistic probabilities and the true labels on the
        validation split (Elouedi et al. 2004; closed form). ``"temperature"``:
        a temperature ``T`` minimising the validation negative log-likelihood
        of ``softmax(z / T)``; the mass stays Bayesian.
        ``"temperature+accuracy"`` / ``"temperature+elouedi"``: that
        temperature, then that discount fitted on the tempered probabilities.
        The fitted values are ``reliability_`` and ``temperature_``.
    channels : sequence of int or None, default None
        Indices of the input channels this source reads (e.g. one sensor's
        columns of a recording with all sensors); None reads them all.
    target : {"every_step", "last"}, default "every_step"
        Training target. ``"every_step"``: the segment's label at every valid
        frame, padding masked out, so that the output at every τ is trained.
        ``"last"``: the paper's choice, only the output at the last frame.

    Attributes
    ----------
    n_features_in_ : int
        Channels the network reads (after ``channels``).
    history_ : dict
        Training record: ``epochs`` run, ``best_epoch`` (1-based), ``stopped_early``,
        ``iterations`` (gradient steps), per-epoch ``train_loss``, ``val_loss``,
        ``val_accuracy``, the held-out ``val_groups``, ``n_train``, ``n_val``.
    reliability_ : float
        Discount applied to every mass (1 = none).
    temperature_ : float
        Softmax temperature (1 = none).

    Notes
    -----
    Shapes: :meth:`evaluate` takes ``x`` ``(*lead, T, C)`` and returns a mass
    with ``batch_shape == (*lead, T)``; :meth:`step` takes ``(*lead, C)`` and
    returns ``(*lead,)``; :meth:`predict_proba` takes ``(N, L_max, C)`` and
    returns ``(N, L_max, n_classes)``. Inference runs in float64 (weights
    trained in float32, cast exactly), so the batch pass and the numpy
    streaming step agree to rounding (~1e-15), not just to float32 precision.

    References
    ----------
    .. [1] S. Hochreiter and J. Schmidhuber, "Long short-term memory", Neural
       Computation 9(8), 1997.
    .. [2] T. Zhou and J. P. Wachs, "Early prediction for physical human robot
       collaboration in the operating room", section IV-C-1 and V-B.
    .. [3] Z. Elouedi, K. Mercier and P. Smets, "Assessing sensor reliability
       for multisensor data fusion within the transferable belief model",
       IEEE Trans. SMC-B 34(1), 2004.
    .. [4] C. Guo, G. Pleiss, Y. Sun and K. Q. Weinberger, "On calibration of
       modern neural networks", ICML 2017 (temperature scaling).

    Examples
    --------
    >>> import numpy as np
    >>> src, _ = LSTMSource.conformance_example()
    >>> src.predict_proba(np.zeros((2, 5, 3))).shape
    (2, 5, 2)
    >>> src.evaluate(np.zeros((4, 3))).batch_shape
    (4,)
    """

    streaming = True
    learned = True
    stochastic = True

    def __init__(self, name: str, frame: Frame, *, hidden_size: int = 32, lr: float = 1e-3,
                 batch_size: int = 128, max_epochs: int = 200, patience: int = 10,
                 val_fraction: float = 0.2, seed: int | None = 0, threads: int | None = None,
                 device: str = "cpu", reliability: float | str | None = None,
                 channels: Sequence[int] | None = None, target: str = "every_step") -> None:
        self.name = name
        self.frame = frame
        self.hidden_size = hidden_size
        self.lr = lr
        self.batch_size = batch_size
        self.max_epochs = max_epochs
        self.patience = patience
        self.val_fraction = val_fraction
        self.seed = seed
        self.threads = threads
        self.device = device
        self.reliability = reliability
        self.channels = channels
        self.target = target
        self._validate_params()
        self._weights: dict[str, np.ndarray] | None = None
        self._net64: _Net | None = None
        self._cell: _Cell | None = None
        self._h: np.ndarray | None = None
        self._c: np.ndarray | None = None

    # -- parameters -------------------------------------------------------------
    def _validate_params(self) -> None:
        if not isinstance(self.name, str) or not self.name:
            raise _bad("name", "a non-empty str", self.name, TypeError)
        if not isinstance(self.frame, Frame):
            raise _bad("frame", "an evidence.Frame", self.frame, TypeError)
        if len(self.frame) < 2:
            raise _bad("frame", "a Frame of at least 2 hypotheses (one per class)", self.frame)
        for p in ("hidden_size", "batch_size", "max_epochs", "patience"):
            _check_pos_int(p, getattr(self, p))
        if not isinstance(self.lr, numbers.Real) or isinstance(self.lr, bool):
            raise _bad("lr", "a positive float", self.lr, TypeError)
        if not (math.isfinite(self.lr) and self.lr > 0):
            raise _bad("lr", "a positive float", self.lr)
        vf = self.val_fraction
        if not isinstance(vf, numbers.Real) or isinstance(vf, bool) or not (0 <= vf < 1):
            raise _bad("val_fraction", "a float in [0, 1)", vf)
        if self.seed is not None and not _is_int(self.seed):
            raise _bad("seed", "an int or None", self.seed, TypeError)
        if self.threads is not None:
            _check_pos_int("threads", self.threads)
        _resolve_device(self.device)
        r = self.reliability
        if r is None or (isinstance(r, str) and r in RELIABILITY_METHODS):
            pass
        elif isinstance(r, numbers.Real) and not isinstance(r, bool):
            if not 0 <= r <= 1:
                raise _bad("reliability", "None, a float in [0, 1] or one of "
                           f"{RELIABILITY_METHODS}", r)
        else:
            raise _bad("reliability", f"None, a float in [0, 1] or one of {RELIABILITY_METHODS}", r)
        if self.channels is not None:
            ch = self.channels
            if isinstance(ch, (str, bytes)) or not isinstance(ch, Sequence) or len(ch) == 0 \
                    or not all(_is_int(c) and c >= 0 for c in ch) or len(set(ch)) != len(ch):
                raise _bad("channels", "None or a non-empty sequence of distinct non-negative ints", ch)
        if self.target not in _TARGETS:
            raise _bad("target", f"one of {_TARGETS}", self.target)

    @property
    def n_classes(self) -> int:
        """Number of classes: ``len(frame)``."""
        return len(self.frame)

    @property
    def is_fitted(self) -> bool:
        """True once :meth:`fit` or :meth:`load` has given the source weights."""
        return self._weights is not None

    def _require_fitted(self, what: str) -> None:
        if self._weights is None:
            raise NotFittedError(
                f"LSTMSource {self.name!r} is not fitted yet: call fit(X, y, ...) or "
                f"LSTMSource.load(path) before {what}().")

    def _select(self, x: np.ndarray, param: str) -> np.ndarray:
        """Pick this source's channels from the last axis and check their number."""
        if self.channels is not None:
            if max(self.channels) >= x.shape[-1]:
                raise ValueError(
                    f"The {param!r} argument of LSTMSource {self.name!r} has {x.shape[-1]} channels "
                    f"on its last axis, but the source reads channels {list(self.channels)}.")
            x = x[..., list(self.channels)]
        n_in = getattr(self, "n_features_in_", None)
        if n_in is not None and x.shape[-1] != n_in:
            raise ValueError(
                f"The {param!r} argument of LSTMSource {self.name!r} must have {n_in} channels on its "
                f"last axis (as in fit). Got shape {x.shape} instead.")
        return x

    # -- training -----------------------------------------------------------------
    def fit(self, X: np.ndarray, y: np.ndarray, *, lengths: np.ndarray | None = None,
            groups: np.ndarray | None = None, val_groups: Sequence[Any] | None = None
            ) -> LSTMSource:
        """Train on labelled segments, with early stopping on held-out groups.

        Parameters
        ----------
        X : ndarray, shape ``(N, L_max, C)``
            Segments, padded with NaN after ``lengths[i]`` frames. Entirely
            non-finite frames inside a segment are skipped (as in inference).
        y : ndarray of int, shape ``(N,)``
            Labels in ``0 .. len(frame) - 1``.
        lengths : ndarray of int, shape ``(N,)``, optional
            Segment lengths; by default each segment ends after its last frame
            with a finite value.
        groups : ndarray, shape ``(N,)``, optional
            Group (subject) of each segment. The validation split holds out
            whole groups, so early stopping measures generalisation to unseen
            subjects, as the leave-one-subject-out test does. Without groups
            each segment is its own group.
        val_groups : sequence, optional
            The groups to hold out for early stopping (and the reliability
            calibration), instead of a seeded random ``val_fraction`` of them:
            a fusion passes the same held-out subjects to all its sources, so
            that their validation outputs can be calibrated together. Every
            one must occur in ``groups``, and at least one group must be left
            for training.

        Returns
        -------
        LSTMSource
            ``self``, fitted: ``history_``, ``reliability_``, ``temperature_``.
        """
        X = np.asarray(X, dtype=np.float64)
        if X.ndim != 3:
            raise ValueError(f"The 'X' argument of LSTMSource.fit must have shape (N, L_max, C). "
                             f"Got shape {X.shape} instead.")
        N, L, _ = X.shape
        if N == 0 or L == 0:
            raise ValueError(f"The 'X' argument of LSTMSource.fit must hold at least one segment "
                             f"of one frame. Got shape {X.shape} instead.")
        self.__dict__.pop("n_features_in_", None)  # refit: the channel count may change
        X = self._select(X, "X")
        y = np.asarray(y)
        if y.shape != (N,) or not np.issubdtype(y.dtype, np.integer):
            raise ValueError(f"The 'y' argument of LSTMSource.fit must be integer labels of shape "
                             f"({N},). Got {y.dtype} of shape {y.shape} instead.")
        if y.min() < 0 or y.max() >= self.n_classes:
            raise ValueError(f"The 'y' argument of LSTMSource.fit must hold labels in 0..{self.n_classes - 1} "
                             f"(one per hypothesis of {self.frame!r}). Got labels {np.unique(y).tolist()}.")
        t_idx = np.arange(L)
        lengths = _fit_lengths(X, lengths, "LSTMSource.fit")
        pad = t_idx[None, :] >= lengths[:, None]
        X = np.where(pad[..., None], np.nan, X)
        missing = _missing_frames(X, "X") | pad
        Xc, _, counts = _compact(np.nan_to_num(X, nan=0.0), missing)
        if counts.min() < 1:
            raise ValueError(f"The 'X' argument of LSTMSource.fit has segment(s) "
                             f"{np.flatnonzero(counts < 1).tolist()} with no finite frame.")
        if groups is None:
            groups = np.arange(N)
        groups = np.asarray(groups)
        if groups.shape != (N,):
            raise ValueError(f"The 'groups' argument of LSTMSource.fit must have shape ({N},). "
                             f"Got shape {groups.shape} instead.")
        if self.reliability in RELIABILITY_METHODS:
            n_groups = len(np.unique(groups))
            if self.val_fraction == 0 or n_groups < 2:
                raise ValueError(
                    f"LSTMSource {self.name!r}: reliability={self.reliability!r} is calibrated on the "
                    f"validation split, which needs val_fraction > 0 and at least 2 groups. "
                    f"Got val_fraction={self.val_fraction!r} and {n_groups} group(s).")

        self.n_features_in_ = int(Xc.shape[-1])
        dev = _resolve_device(self.device)
        rng = np.random.default_rng(self.seed)
        if val_groups is None:
            train_idx, val_idx, val_groups = self._split(groups, rng)
        else:
            train_idx, val_idx, val_groups = self._explicit_split(groups, val_groups)
        with _threads(self.threads), torch.random.fork_rng(
                devices=[dev] if dev.type == "cuda" else []):
            # seed None: a fresh draw from the OS entropy behind ``rng`` (the forked global
            # RNG is restored afterwards, so it alone would repeat the same init every time)
            torch.manual_seed(self.seed if self.seed is not None else int(rng.integers(2**62)))
            net = _Net(self.n_features_in_, self.hidden_size, self.n_classes).to(dev)
            weights, history = self._train(net, Xc, y, counts, train_idx, val_idx, rng, dev)
        history["val_groups"] = [g.item() if hasattr(g, "item") else g for g in val_groups]
        self._set_weights(weights, reliability=1.0, temperature=1.0)
        self.history_ = history
        self._calibrate(Xc[val_idx], y[val_idx], counts[val_idx])
        return self

    def _explicit_split(self, groups: np.ndarray, val_groups: Sequence[Any]
                        ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        vg = np.asarray(list(val_groups))
        uniq = np.unique(groups)
        unknown = [v for v in vg.tolist() if v not in set(uniq.tolist())]
        if vg.size == 0 or unknown or set(uniq.tolist()) <= set(vg.tolist()):
            raise ValueError(f"The 'val_groups' argument of LSTMSource.fit must name one or more "
                             f"of the groups {uniq.tolist()} and leave at least one for "
                             f"training. Got {vg.tolist()} (unknown: {unknown}).")
        is_val = np.isin(groups, vg)
        return np.flatnonzero(~is_val), np.flatnonzero(is_val), np.sort(vg)

    def _split(self, groups: np.ndarray, rng: np.random.Generator
               ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        uniq = np.unique(groups)
        n_val = 0
        if self.val_fraction > 0 and len(uniq) >= 2:
            n_val = min(len(uniq) - 1, max(1, int(round(self.val_fraction * len(uniq)))))
        val_groups = np.sort(rng.permutation(uniq)[:n_val])
        is_val = np.isin(groups, val_groups)
        return np.flatnonzero(~is_val), np.flatnonzero(is_val), val_groups

    def _train(self, net: _Net, Xc: np.ndarray, y: np.ndarray, counts: np.ndarray,
               train_idx: np.ndarray, val_idx: np.ndarray, rng: np.random.Generator,
               dev: torch.device) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
        L = Xc.shape[1]
        xt = torch.tensor(Xc, dtype=torch.float32, device=dev)  # copies: inputs may be read-only
        yt = torch.tensor(y, dtype=torch.long, device=dev)
        ct = torch.tensor(counts, dtype=torch.long, device=dev)
        steps = torch.arange(L, device=dev)[None, :]
        if self.target == "every_step":
            loss_mask = steps < ct[:, None]
        else:
            loss_mask = steps == (ct[:, None] - 1)
        opt = torch.optim.Adam(net.parameters(), lr=self.lr)
        loss_fn = nn.CrossEntropyLoss(reduction="sum")

        def masked_loss(idx: torch.Tensor) -> tuple[torch.Tensor, int, torch.Tensor, torch.Tensor]:
            sel_logits, sel_target = _selected_logits(net, xt, yt, ct, loss_mask, idx)
            return loss_fn(sel_logits, sel_target), int(len(sel_target)), sel_logits, sel_target

        val_t = torch.as_tensor(val_idx, device=dev)
        history: dict[str, Any] = {"train_loss": [], "val_loss": [], "val_accuracy": [],
                                   "n_train": int(len(train_idx)), "n_val": int(len(val_idx))}
        best_loss, best_epoch, best_state = math.inf, 0, None
        iterations, epoch, stopped = 0, 0, False
        for epoch in range(1, self.max_epochs + 1):
            net.train()
            perm = rng.permutation(train_idx)
            total, n_steps = 0.0, 0
            for start in range(0, len(perm), self.batch_size):
                idx = torch.as_tensor(perm[start:start + self.batch_size], device=dev)
                loss, k, _, _ = masked_loss(idx)
                opt.zero_grad(set_to_none=True)
                (loss / k).backward()
                opt.step()
                total += float(loss.detach())
                n_steps += k
                iterations += 1
            history["train_loss"].append(total / n_steps)
            if len(val_idx) == 0:
                best_epoch = epoch
                continue
            net.eval()
            with torch.no_grad():
                vloss, k, vlogits, vtarget = masked_loss(val_t)
                vl = float(vloss) / k
                acc = float((vlogits.argmax(-1) == vtarget).float().mean())
            history["val_loss"].append(vl)
            history["val_accuracy"].append(acc)
            if vl < best_loss:
                best_loss, best_epoch = vl, epoch
                best_state = {k_: v.detach().cpu().clone() for k_, v in net.state_dict().items()}
            elif epoch - best_epoch >= self.patience:
                stopped = True
                break
        if best_state is None:
            best_state = {k_: v.detach().cpu().clone() for k_, v in net.state_dict().items()}
        history.update(epochs=epoch, best_epoch=best_epoch, stopped_early=stopped,
                       iterations=iterations)
        return {k_: v.numpy().astype(np.float32) for k_, v in best_state.items()}, history

    def _calibrate(self, Xv: np.ndarray, yv: np.ndarray, counts: np.ndarray) -> None:
        """Fit ``temperature_`` and/or ``reliability_`` on the validation segments (every valid frame)."""
        r = self.reliability
        if r is None:
            return
        if not isinstance(r, str):
            self.reliability_ = float(r)
            return
        L = Xv.shape[1]
        present = np.arange(L)[None, :] < counts[:, None]
        logits = self._forward64(Xv, want="logits")[present]  # (S, n)
        labels = np.broadcast_to(yv[:, None], present.shape)[present]
        n = self.n_classes
        temperature, discount = 1.0, r
        if r.startswith("temperature"):
            from scipy.optimize import minimize_scalar

            def nll(log_t: float) -> float:
                z = logits / math.exp(log_t)
                z = z - z.max(axis=1, keepdims=True)
                logp = z - np.log(np.exp(z).sum(axis=1, keepdims=True))
                return float(-logp[np.arange(len(labels)), labels].mean())

            res = minimize_scalar(nll, bounds=(math.log(0.05), math.log(20.0)), method="bounded")
            temperature = math.exp(res.x)
            discount = r.partition("+")[2]
        rel = 1.0
        if discount:
            p = _softmax(logits / temperature)
            if discount == "accuracy":
                acc = float((p.argmax(axis=1) == labels).mean())
                rel = (acc - 1.0 / n) / (1.0 - 1.0 / n)
            else:  # elouedi: argmin_r sum ||r p + (1 - r) u - e_y||^2, u uniform
                a = p - 1.0 / n
                b = np.eye(n)[labels] - 1.0 / n
                den = float((a * a).sum())
                rel = float((a * b).sum()) / den if den > 0 else 0.0
        self._set_weights(self._weights, reliability=float(np.clip(rel, 0.0, 1.0)),
                          temperature=temperature)

    def _set_weights(self, weights: dict[str, np.ndarray], *, reliability: float,
                     temperature: float) -> None:
        self._weights = weights
        self.reliability_ = float(reliability)
        self.temperature_ = float(temperature)
        self._net64 = None
        self._cell = _Cell(weights, temperature)
        self._h = self._c = None

    # -- inference -----------------------------------------------------------------
    def _get_net64(self) -> _Net:
        if self._net64 is None:
            H, C, n = self.hidden_size, self.n_features_in_, self.n_classes
            with torch.random.fork_rng(devices=[]):  # the init is overwritten: spare the global RNG
                net = _Net(C, H, n).to(dtype=torch.float64)
            net.load_state_dict({k: torch.from_numpy(v.astype(np.float64))
                                 for k, v in self._weights.items()})
            net.eval()
            self._net64 = net.to(_resolve_device(self.device))
        return self._net64

    def _forward64(self, xc: np.ndarray, want: str = "proba") -> np.ndarray:
        """One float64 forward pass over compacted rows ``(B, T, C)`` -> ``(B, T, n)``."""
        if xc.shape[0] == 0 or xc.shape[1] == 0:
            return np.zeros(xc.shape[:2] + (self.n_classes,))
        net = self._get_net64()
        dev = next(net.parameters()).device
        with _threads(self.threads), torch.no_grad():
            logits = net(torch.tensor(xc, dtype=torch.float64, device=dev))
            if want == "logits":
                return logits.cpu().numpy()
            return torch.softmax(logits / self.temperature_, dim=-1).cpu().numpy()

    def _proba_and_missing(self, x: np.ndarray, mask: np.ndarray | None,
                           param: str) -> tuple[np.ndarray, np.ndarray]:
        """Probabilities ``(*lead, T, n)`` (NaN where missing) and the missing mask ``(*lead, T)``."""
        x = np.asarray(x, dtype=np.float64)
        if x.ndim < 2:
            raise ValueError(f"The {param!r} argument of LSTMSource {self.name!r} must have shape "
                             f"(*lead, T, C). Got shape {x.shape} instead.")
        x = self._select(x, param)
        lead_t = x.shape[:-1]
        missing = _missing_frames(x, param)
        if mask is not None:
            mask = np.asarray(mask)
            if mask.dtype != bool:
                raise TypeError(f"The 'mask' argument of LSTMSource {self.name!r} must be a bool array. "
                                f"Got dtype {mask.dtype} instead.")
            try:
                missing = missing | np.broadcast_to(mask, lead_t)
            except ValueError:
                raise ValueError(f"The 'mask' argument of LSTMSource {self.name!r} must broadcast to "
                                 f"{lead_t} (x without its channel axis). Got shape {mask.shape} "
                                 "instead.") from None
        T, C = x.shape[-2:]
        B = math.prod(x.shape[:-2])
        xb = np.where(missing[..., None], 0.0, x).reshape(B, T, C)
        mb = missing.reshape(B, T)
        n = self.n_classes
        if not mb.any():
            proba = self._forward64(xb)
        elif (mb[:, 1:] >= mb[:, :-1]).all():
            # only trailing frames missing (padding): the rows are compact already
            counts = (~mb).sum(axis=1)
            tmax = int(counts.max()) if counts.size else 0
            proba = np.full((xb.shape[0], T, n), np.nan)
            proba[:, :tmax] = self._forward64(xb[:, :tmax])
            proba[mb] = np.nan
        else:
            xc, order, counts = _compact(xb, mb)
            tmax = int(counts.max()) if counts.size else 0
            pc = self._forward64(xc[:, :tmax])
            proba = np.full((xb.shape[0], T, n), np.nan)
            bi, ji = np.nonzero(np.arange(tmax)[None, :] < counts[:, None])
            proba[bi, order[bi, ji]] = pc[bi, ji]
        return proba.reshape(lead_t + (n,)), missing

    def predict_proba(self, X: np.ndarray, lengths: np.ndarray | None = None) -> np.ndarray:
        """Class probabilities at every frame, from one batched forward pass.

        Parameters
        ----------
        X : ndarray, shape ``(N, L_max, C)``
            Segments (or any ``(*lead, T, C)``), NaN-padded.
        lengths : ndarray of int, shape ``(N,)``, optional
            Frames at or after ``lengths[i]`` are padding whatever they hold.

        Returns
        -------
        ndarray, shape ``(N, L_max, n_classes)``
            ``softmax(W_y h_t / T)`` at each present frame; NaN at padding and
            missing frames. The prediction at fraction τ is row
            ``predictors.evaluation.prefix_index(τ, L)``.
        """
        self._require_fitted("predict_proba")
        mask = None
        if lengths is not None:
            X = np.asarray(X)
            lengths = np.asarray(lengths)
            if X.ndim < 2 or lengths.shape != X.shape[:-2]:
                raise ValueError(f"The 'lengths' argument of LSTMSource.predict_proba must have shape "
                                 f"{X.shape[:-2]} (X's lead axes). Got shape {lengths.shape} instead.")
            mask = np.arange(X.shape[-2]) >= lengths[..., None]
        return self._proba_and_missing(X, mask, "X")[0]

    def _mass(self, proba: np.ndarray, missing: np.ndarray | None) -> Mass:
        """Bayesian (or discounted) mass from probabilities ``(..., n)``; vacuous where missing."""
        n = self.n_classes
        r = self.reliability_
        values = np.zeros(proba.shape[:-1] + (1 << n,))
        singletons = _SINGLETONS[n] if n < len(_SINGLETONS) else 1 << np.arange(n)
        if r == 1.0:
            values[..., singletons] = proba
        else:
            values[..., singletons] = r * proba
            values[..., -1] = 1.0 - r
        if missing is not None and missing.any():
            values[missing] = 0.0
            values[missing, -1] = 1.0
        return Mass(self.frame, values, validate=False)  # valid by construction: softmax, r in [0, 1]

    def evaluate(self, x: np.ndarray | None, *, mask: np.ndarray | None = None,
                 state: FusionState | None = None) -> Mass:
        """One mass per frame: ``x`` ``(*lead, T, C)`` -> ``Mass`` with batch ``(*lead, T)``.

        The mass at frame t uses frames ``0..t`` only. Masked or entirely
        non-finite frames are vacuous and skipped by the recurrent state.
        ``state`` is accepted for the interface and not read.
        """
        self._require_fitted("evaluate")
        if x is None:
            raise ValueError(f"LSTMSource {self.name!r} needs an input array; got x=None.")
        proba, missing = self._proba_and_missing(x, mask, "x")
        return self._mass(proba, missing)

    # -- streaming ------------------------------------------------------------------
    def reset(self, lead: tuple[int, ...] = ()) -> None:
        """Start a new stream of batch shape ``lead``: ``(h, c) = 0``."""
        self._require_fitted("reset")
        lead = tuple(int(i) for i in lead)
        self._h = np.zeros(lead + (self.hidden_size,))
        self._c = np.zeros(lead + (self.hidden_size,))

    def step(self, x_t: np.ndarray | None, *, dropped: np.ndarray | bool = False,
             state: FusionState | None = None) -> Mass:
        """The mass of the next frame: ``x_t`` ``(*lead, C)`` -> ``Mass`` with batch ``lead``.

        Carries ``(h, c)`` across calls (float64 numpy, equal to the batch pass).
        A dropped or entirely non-finite frame gives the vacuous mass and leaves
        ``(h, c)`` unchanged. Without a prior :meth:`reset` the stream starts
        with the lead shape of the first ``x_t``.
        """
        self._require_fitted("step")
        if x_t is None:
            raise ValueError(f"LSTMSource {self.name!r} needs an input frame; got x_t=None.")
        x = np.asarray(x_t, dtype=np.float64)
        if x.ndim < 1:
            raise ValueError(f"The 'x_t' argument of LSTMSource {self.name!r} must have shape "
                             f"(*lead, C). Got shape {x.shape} instead.")
        x = self._select(x, "x_t")
        lead = x.shape[:-1]
        if self._h is None:
            self.reset(lead)
        elif self._h.shape[:-1] != lead:
            raise ValueError(f"The 'x_t' argument of LSTMSource {self.name!r} has lead shape {lead}, "
                             f"but the stream was reset with lead {self._h.shape[:-1]}; call "
                             "reset(lead) first.")
        if np.isfinite(x).all() and (dropped is False or not np.any(dropped)):
            # the common case, kept lean: one frame per sensor must cost microseconds
            self._h, self._c, p = self._cell(x, self._h, self._c)
            return self._mass(p, None)
        missing = _missing_frames(x, "x_t")
        if not (dropped is False or (np.ndim(dropped) == 0 and not dropped)):
            try:
                missing = missing | np.broadcast_to(np.asarray(dropped, dtype=bool), lead)
            except ValueError:
                raise ValueError(f"The 'dropped' argument of LSTMSource {self.name!r} must broadcast "
                                 f"to the lead shape {lead}. Got shape {np.shape(dropped)} "
                                 "instead.") from None
        h, c, p = self._cell(np.where(missing[..., None], 0.0, x), self._h, self._c)
        keep = missing[..., None]
        self._h = np.where(keep, self._h, h)
        self._c = np.where(keep, self._c, c)
        return self._mass(p, missing)

    # -- persistence -----------------------------------------------------------------
    def _config(self, weights_name: str) -> dict[str, Any]:
        params = self.get_params()
        params["frame"] = list(self.frame)
        if params["channels"] is not None:
            params["channels"] = [int(c) for c in params["channels"]]
        return {
            "format": _FORMAT,
            "version": _FORMAT_VERSION,
            "weights": weights_name,
            "params": params,
            "fitted": {
                "n_features_in_": self.n_features_in_,
                "n_classes": self.n_classes,
                "reliability_": self.reliability_,
                "temperature_": self.temperature_,
                "history_": getattr(self, "history_", None),
            },
            "torch_version": torch.__version__,
        }

    def save(self, path: str | os.PathLike[str]) -> Path:
        """Write the weights (``torch.save`` of the ``state_dict``) and a JSON config.

        Parameters
        ----------
        path : path-like
            A file name ending in ``.pt`` (the config goes next to it, same stem,
            ``.json``), or a directory (created; files ``lstm.pt`` and
            ``lstm.json``). Each file is written to a temporary name and renamed.

        Returns
        -------
        Path
            The config file, which :meth:`load` accepts (as it accepts the
            ``.pt`` file or the directory).
        """
        self._require_fitted("save")
        path = Path(path)
        if path.suffix == ".pt":
            weights_path, config_path = path, path.with_suffix(".json")
        else:
            weights_path, config_path = path / _WEIGHTS_NAME, path / _CONFIG_NAME
        weights_path.parent.mkdir(parents=True, exist_ok=True)
        try:
            config_text = json.dumps(self._config(weights_path.name), indent=2)
        except TypeError as exc:
            raise TypeError(f"LSTMSource {self.name!r} cannot be saved: its parameters must be "
                            f"JSON-serialisable (frame hypotheses as str or numbers): {exc}") from None
        state = {k: torch.from_numpy(v.copy()) for k, v in self._weights.items()}
        atomic_write(weights_path, lambda f: torch.save(state, f))
        atomic_write(config_path, lambda f: f.write(config_text.encode("utf-8")))
        return config_path

    @classmethod
    def load(cls, path: str | os.PathLike[str], *, device: str | None = None,
             threads: int | None = None) -> LSTMSource:
        """Load a source written by :meth:`save`, without executing code from the files.

        Parameters
        ----------
        path : path-like
            The directory, the ``.pt`` weights file or the ``.json`` config.
        device, threads : optional
            Override the saved ``device`` / ``threads`` (e.g. load a CUDA-trained
            model on a CPU machine).

        Raises
        ------
        ModelFileError
            A file is missing, unreadable, corrupted, of another format, or its
            tensor shapes do not match the configuration; the message names the file.
        """
        path = Path(path)
        if path.is_dir():
            config_path = path / _CONFIG_NAME
        elif path.suffix == ".pt":
            config_path = path.with_suffix(".json")
        else:
            config_path = path
        config = read_config(config_path, ModelFileError, _FORMAT, _FORMAT_VERSION, "an LSTMSource config",
                             "LSTMSource.save writes one next to the weights")
        try:
            params = dict(config["params"])
            fitted = config["fitted"]
            weights_path = config_path.parent / config["weights"]
            params["frame"] = Frame(params["frame"])
            if params.get("channels") is not None:
                params["channels"] = tuple(params["channels"])
            if device is not None:
                params["device"] = device
            if threads is not None:
                params["threads"] = threads
            n_in, n_cls = int(fitted["n_features_in_"]), int(fitted["n_classes"])
        except (KeyError, TypeError, ValueError) as exc:
            raise ModelFileError(config_path, f"incomplete or invalid config "
                                 f"({type(exc).__name__}: {exc})") from None
        try:
            src = cls(**params)
        except (TypeError, ValueError) as exc:
            if device is None and "CUDA is not available" in str(exc):
                raise  # a model saved on a GPU machine: the message says to pass device='cpu'
            raise ModelFileError(config_path, f"its parameters do not make an LSTMSource "
                                 f"({type(exc).__name__}: {exc})") from None
        if n_cls != src.n_classes:
            raise ModelFileError(config_path, f"n_classes is {n_cls} but the frame has "
                                 f"{src.n_classes} hypotheses")
        try:
            state = torch.load(weights_path, map_location="cpu", weights_only=True)
        except FileNotFoundError:
            raise ModelFileError(weights_path, "no such weights file") from None
        except Exception as exc:  # torch raises many types for a damaged zip/pickle
            raise ModelFileError(weights_path, f"cannot be read as a torch state_dict; it is "
                                 f"corrupted or not written by LSTMSource.save "
                                 f"({type(exc).__name__}: {str(exc).splitlines()[0] if str(exc) else ''})"
                                 ) from None
        expected = _expected_shapes(n_in, src.hidden_size, n_cls)
        if not isinstance(state, dict) or set(state) != set(expected):
            got = sorted(state) if isinstance(state, dict) else type(state).__name__
            raise ModelFileError(weights_path, f"expected tensors {sorted(expected)}, got {got}")
        weights = {}
        for key, shape in expected.items():
            t = state[key]
            if not isinstance(t, torch.Tensor) or tuple(t.shape) != shape:
                got = tuple(t.shape) if isinstance(t, torch.Tensor) else type(t).__name__
                raise ModelFileError(weights_path, f"tensor {key!r} has shape {got}, but the config "
                                     f"(n_features_in_={n_in}, hidden_size={src.hidden_size}, "
                                     f"n_classes={n_cls}) requires {shape}")
            arr = t.detach().cpu().numpy().astype(np.float32)
            if not np.isfinite(arr).all():
                raise ModelFileError(weights_path, f"tensor {key!r} holds non-finite values")
            weights[key] = arr
        src.n_features_in_ = n_in
        src._set_weights(weights, reliability=float(fitted["reliability_"]),
                         temperature=float(fitted["temperature_"]))
        if fitted.get("history_") is not None:
            src.history_ = fitted["history_"]
        return src

    # -- pickling (joblib) ----------------------------------------------------------------
    def __getstate__(self) -> dict[str, Any]:
        state = self.__dict__.copy()
        state["_net64"] = None  # a torch module (maybe on CUDA): rebuilt from _weights on use
        return state

    def __setstate__(self, state: dict[str, Any]) -> None:
        self.__dict__.update(state)

    def __deepcopy__(self, memo: dict[int, Any]) -> LSTMSource:
        new = type(self).__new__(type(self))
        memo[id(self)] = new
        new.__setstate__(copy.deepcopy(self.__getstate__(), memo))
        return new

    # -- conformance -------------------------------------------------------------------
    @classmethod
    def conformance_example(cls) -> tuple[LSTMSource, dict[str, Any]]:
        """A small fitted source (frame ``{a, b}``, 3 channels) and ``check_source`` kwargs.

        Trains for a few epochs on 24 synthetic segments (4 groups) whose
        class shows in the sign of channel 0; fast (well under a second). The
        kwargs carry ``fit_data`` (keyword arguments of :meth:`fit`) so that the
        ``equal_seeds`` check can fit two seeded clones.
        """
        X, y, lengths, groups = toy_segments(n=24, length=8, channels=3, seed=0)
        src = cls("lstm", Frame(["a", "b"]), hidden_size=8, max_epochs=3, patience=2,
                  val_fraction=0.25, seed=0, threads=1)
        src.fit(X, y, lengths=lengths, groups=groups)
        example = np.random.default_rng(1).normal(size=(2, 6, 3))
        fit_data = {"X": X, "y": y, "lengths": lengths, "groups": groups}
        return src, {"example_input": example, "fit_data": fit_data}


def toy_segments(n: int, length: int, channels: int, seed: int
                 ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Synthetic NaN-padded segments whose label shows in channel 0 (tests, docs), with groups.

    ``X, y, lengths`` are :func:`predictors.prefix_stats.toy_segments`'s (the
    same draws); ``groups`` are four, ``i % 4``.
    """
    from predictors.prefix_stats import toy_segments as segments

    X, y, lengths = segments(n, length, channels, seed)
    return X, y, lengths, np.arange(n) % 4

