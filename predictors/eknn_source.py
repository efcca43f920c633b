"""The evidential k-NN on prefix statistics, as a sequence evidence source.

:class:`EKNNSource` is a :class:`predictors.prefix_stats.PrefixSequenceSource`:
at every seen frame the ``5·C`` prefix statistics of the frames seen so far
(plus ``log t``) are standardised with the training samples' statistics and
classified by Denœux's evidential k-NN, :class:`predictors.eknn.EKNN`. Unlike
a probabilistic classifier, the k-NN says how much it does *not* know: its
mass on Ω grows as the nearest training prefixes move away, so a prefix
unlike anything seen in training is close to vacuous. That mass is then
discounted by ``reliability``.

Features, training samples, masking, streaming and files are those of the
base class (see :mod:`predictors.prefix_stats` and ``docs/sources.md``);
``PrefixStatsSource(model="eknn")`` is the same source with the classifier's
default parameters.

Examples
--------
>>> import numpy as np
>>> src, _ = EKNNSource.conformance_example()
>>> m = src.evaluate(np.zeros((6, 3)))
>>> m.batch_shape
(6,)
>>> bool((m.values[:, -1] > 0).all())     # some ignorance at every frame
True
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

from evidence import Frame
from predictors.prefix_stats import (DEFAULT_TAUS, PrefixSequenceSource, _EKNN, toy_segments)

__all__ = ["EKNNSource"]


class EKNNSource(PrefixSequenceSource):
    """Evidential k-NN on the prefix statistics, one mass per frame.

    Parameters
    ----------
    name : str
        Name of the source, used in fusion traces and errors.
    frame : Frame
        Frame of discernment; class label ``k`` <-> ``frame[k]`` (2 to 24 hypotheses).
    k : int, default 10
        Neighbours.
    alpha : float in (0, 1), default 0.95
        The largest support one neighbour gives.
    beta : int or float > 0, default 2
        Exponent of the distance in ``exp(-γ_q d**β)``.
    optimize : bool, default True
        Fit γ by the leave-one-out error (Zouhal and Denœux).
    max_train : int or None, default 5000
        Largest reference set: above it a seeded, class-stratified subsample
        of the training prefixes is kept.
    sample_taus, time_feature, reliability
        As for :class:`predictors.prefix_stats.PrefixStatsSource`.
    seed : int or None, default 0
        Seed of the reference subsample.

    Notes
    -----
    The segment weights of :meth:`fit` weigh the leave-one-out objective;
    they do not change the evidence a neighbour gives.
    :meth:`predict_proba` is the pignistic transform of the (undiscounted)
    masses.
    """

    def __init__(self, name: str, frame: Frame, *, k: int = 10, alpha: float = 0.95,
                 beta: float = 2, optimize: bool = True, max_train: int | None = 5000,
                 sample_taus: Sequence[float] = DEFAULT_TAUS, time_feature: bool = True,
                 reliability: float = 1.0, seed: int | None = 0) -> None:
        self.name = name
        self.frame = frame
        self.k = k
        self.alpha = alpha
        self.beta = beta
        self.optimize = optimize
        self.max_train = max_train
        self.sample_taus = sample_taus
        self.time_feature = time_feature
        self.reliability = reliability
        self.seed = seed
        self._validate_common()
        from predictors.eknn import EKNN, EKNNError
        try:  # the classifier checks its own parameters; the message names this source
            EKNN(len(frame), **self._eknn_params())
        except EKNNError as exc:
            raise type(exc)(str(exc).replace(" parameter of EKNN ",
                                             " parameter of EKNNSource ")) from None

    def _eknn_params(self) -> dict[str, Any]:
        return {"k": self.k, "alpha": self.alpha, "beta": self.beta, "optimize": self.optimize,
                "max_train": self.max_train, "seed": self.seed, "standardize": False}

    def _fit_model(self, Z: np.ndarray, y: np.ndarray, w: np.ndarray, mult: np.ndarray,
                   segments: np.ndarray | None = None) -> Any:
        return _EKNN.fit(Z, y, w, mult, n=self.n_classes, **self._eknn_params())

    @classmethod
    def conformance_example(cls) -> tuple[EKNNSource, dict[str, Any]]:
        """A small fitted source (frame ``{a, b}``, 3 channels, k = 5) and ``check_source`` kwargs."""
        X, y, lengths = toy_segments(n=24, length=8, channels=3, seed=0)
        src = cls("eknn", Frame(["a", "b"]), k=5, reliability=0.9)
        src.fit(X, y, lengths=lengths)
        example = np.random.default_rng(1).normal(size=(2, 6, 3))
        example[1, 2] = np.nan
        return src, {"example_input": example,
                     "fit_data": {"X": X, "y": y, "lengths": lengths}}
