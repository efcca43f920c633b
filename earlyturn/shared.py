"""Helpers below both the models and the learned fusion.

:mod:`earlyturn.models` builds the learned fusion (:mod:`earlyturn.stack`), and
the learned fusion needs a few of the models' helpers: the frame's event set,
the τ positions of a prefix, the imputation of a dropped sensor and a JSON
converter. They live here, so that neither imports the other to get them
(``earlyturn.models`` re-exports them under their old names).
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

__all__ = ["event_hypotheses", "prefix_positions", "at_taus", "impute_dropped", "channel_means"]


def event_hypotheses(frame: Any) -> tuple[str, ...]:
    """The hypotheses of a frame but its first, the background: what the task-progress
    context puts its growing mass on (``('requesting',)`` on the paper's frame)."""
    return tuple(frame)[1:]


def prefix_positions(lengths: np.ndarray, taus: Sequence[float]) -> np.ndarray:
    """Frame index of the prediction at each τ, shape ``(N, n_taus)``.

    ``max(1, ceil(τ L - 1e-9)) - 1`` (docs/architecture.md), as
    :func:`predictors.evaluation.prefix_index`.
    """
    from predictors.evaluation import prefix_index

    return np.asarray(prefix_index(np.asarray(lengths), tuple(taus)), dtype=np.int64)


def at_taus(per_frame: np.ndarray, lengths: np.ndarray, taus: Sequence[float]) -> np.ndarray:
    """Pick per-frame values ``(N, L_max, ...)`` at the τ prefixes: ``(N, n_taus, ...)``."""
    idx = prefix_positions(lengths, taus)
    rows = np.arange(per_frame.shape[0])[:, None]
    return per_frame[rows, idx]


def _padding_mask(lengths: np.ndarray, l_max: int) -> np.ndarray:
    return np.arange(l_max)[None, :] >= np.asarray(lengths)[:, None]


def impute_dropped(test: Any, drop: np.ndarray, sensors: Sequence[str],
                   mean: np.ndarray) -> np.ndarray:
    """All channels of ``test`` with each sensor's dropped frames filled in, ``(N, L_max, C)``.

    ``drop`` ``(N, L_max, len(sensors))``: True where the sensor delivered
    nothing. A dropped frame holds the sensor's last delivered values, and its
    training-fold means (``mean``, per channel) before the first (so a sensor
    lost for the whole segment reads its means) — what a recorder does over a
    gap. Padding stays NaN.
    """
    X = np.array(test.X, dtype=np.float64)
    l_max = X.shape[1]
    pad = _padding_mask(test.lengths, l_max)
    for j, s in enumerate(sensors):
        idx = test.channel_indices(list(test.sensor_channels(s)))
        d = np.asarray(drop[:, :, j], dtype=bool) & ~pad
        if not d.any():
            continue
        xs = X[:, :, idx]
        t_idx = np.where(~d, np.arange(l_max)[None, :], -1)
        last = np.maximum.accumulate(t_idx, axis=1)
        held = np.take_along_axis(xs, np.maximum(last, 0)[..., None], axis=1)
        held = np.where((last < 0)[..., None], mean[idx], held)
        xs = np.where(d[..., None], held, xs)
        X[:, :, idx] = np.where(pad[..., None], np.nan, xs)
    return X


def channel_means(train: Any) -> np.ndarray:
    """Per-channel means over the valid frames of ``train``, ``(C,)``."""
    X = np.asarray(train.X, dtype=np.float64)
    valid = np.arange(X.shape[1])[None, :] < np.asarray(train.lengths)[:, None]
    return np.array([X[..., c][valid].mean() for c in range(X.shape[2])])


def _jsonable(o: Any) -> Any:
    if isinstance(o, np.generic):
        return o.item()
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, Path):
        return str(o)
    if isinstance(o, tuple):
        return list(o)
    raise TypeError(f"not JSON-serialisable: {type(o).__name__}")
