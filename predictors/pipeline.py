"""An evidence source that featurises its raw input first: :class:`Featurized`.

``Featurized(pipeline, source)`` puts a :class:`~predictors.features.FeaturePipeline`
in front of any :class:`evidence.EvidenceSource` (typically a
:class:`predictors.lstm.LSTMSource`): it receives raw frames
``(*lead, T, C_raw)``, turns them into the pipeline's features
``(*lead, T, m)`` and hands those to the inner source, whose masses it
returns unchanged. So the fusion engine can feed every sensor source the raw
channels of its sensor, and each source carries its own, fitted, preprocessing.

What it does with

* **fit** — fits the pipeline on the raw training segments (normalisation,
  chi-squared selection), transforms them, and fits the inner source on the
  features. With ``selection="sample"`` the selection sample is left out of
  the inner source's training, as the paper requires.
* **evaluate / step / reset** — featurise, then delegate. Streaming is
  available when the pipeline is causal and the inner source streams; the
  stream of features equals the batch features, so streaming equals batch
  whenever it does for the inner source.
* **mask / dropped** — passed to the inner source, which makes those frames
  vacuous. Featurisation sees the data as given: mark samples that were never
  recorded with NaN, so that the smoother bridges them.
* **missing frames** — a frame whose raw input is entirely non-finite (the
  padding after a segment's end, a sensor that delivered nothing) and a frame
  where some feature is not finite (a gap longer than the pipeline's
  ``max_gap``) are handed on entirely NaN *and* masked, so the inner source
  gives them the vacuous mass (an LSTM also skips them in its recurrent
  state): a missing source is vacuous, never bridged into evidence. A frame
  with only *some* raw channels missing is bridged by the smoother (up to
  ``max_gap`` frames) and counts as present. The stream does the same frame
  by frame, so streaming equals batch also across padding and dropouts.

Segment lengths come from ``state.lengths`` when the fusion engine provides
them, and otherwise from the NaN padding.

This module only composes; the signal processing is in
:mod:`predictors.preprocess`, :mod:`predictors.filterbank` and
:mod:`predictors.features`.

Examples
--------
>>> import numpy as np
>>> from evidence import ConstantSource, Frame
>>> from predictors.features import FeaturePipeline
>>> frame = Frame(["operating", "requesting"])
>>> inner = ConstantSource("myo", frame, [0.0, 0.3, 0.5, 0.2])
>>> src = Featurized(FeaturePipeline("te_2", filters=("identity", "sobel")), inner)
>>> rng = np.random.default_rng(0)
>>> X, y = rng.normal(size=(6, 8, 2)), np.array([0, 1] * 3)
>>> _ = src.fit(X, y, channels=["myo.a", "myo.b"])
>>> src.evaluate(X).batch_shape
(6, 8)
>>> src.streaming, src.pipeline.selected[0].startswith("myo.")
(True, True)
"""

from __future__ import annotations

import inspect
from typing import Any

import numpy as np

from evidence.sources import EvidenceSource, FusionState
from predictors.features import FeaturePipeline
from predictors.preprocess import infer_lengths

__all__ = ["Featurized"]


class Featurized(EvidenceSource):
    """A source that applies a :class:`FeaturePipeline` to its input, then an inner source.

    Parameters
    ----------
    pipeline : FeaturePipeline
        Fitted or not; :meth:`fit` fits it.
    source : EvidenceSource
        The inner source; it receives features ``(*lead, T, m)``.
    name : str, optional
        The source's name; default the inner source's name.

    Notes
    -----
    The optional abilities are those of the inner source (``stochastic``,
    ``needs_state``, ``recursive``), ``streaming`` only when the pipeline is
    causal too, and ``learned`` always (the pipeline learns). They are set on
    the instance, since they depend on what it wraps.
    """

    learned = True

    def __init__(self, pipeline: FeaturePipeline, source: EvidenceSource,
                 name: str | None = None) -> None:
        if not isinstance(pipeline, FeaturePipeline):
            raise TypeError(f"The 'pipeline' parameter of Featurized must be a FeaturePipeline. "
                            f"Got {type(pipeline).__name__} instead.")
        if not isinstance(source, EvidenceSource):
            raise TypeError(f"The 'source' parameter of Featurized must be an EvidenceSource. "
                            f"Got {type(source).__name__} instead.")
        if name is not None and (not isinstance(name, str) or not name):
            raise ValueError(f"The 'name' parameter of Featurized must be a non-empty str or "
                             f"None. Got {name!r} instead.")
        self.pipeline = pipeline
        self.source = source
        self.name = source.name if name is None else name
        self.frame = source.frame
        self.streaming = bool(pipeline.causal and source.streaming)
        self.stochastic = bool(source.stochastic)
        self.needs_state = bool(source.needs_state)
        self.recursive = bool(source.recursive)

    # -- helpers ------------------------------------------------------------------------
    def _features(self, x: Any, lengths: Any) -> tuple[np.ndarray, np.ndarray]:
        """Features ``(*lead, T, m)`` and the incomplete-frame mask ``(*lead, T)``."""
        if x is None:
            raise ValueError(f"Featurized source {self.name!r} needs an input array x; got None.")
        arr = np.asarray(x, dtype=float)
        if arr.ndim < 2:
            raise ValueError(f"The 'x' argument of Featurized source {self.name!r} must have "
                             f"shape (*lead, T, C). Got shape {arr.shape} instead.")
        lead, T, C = arr.shape[:-2], arr.shape[-2], arr.shape[-1]
        flat = arr.reshape((-1, T, C))
        if lengths is None:
            L = infer_lengths(flat)
        else:
            L = np.broadcast_to(np.asarray(lengths), lead).reshape(-1)
        F = self.pipeline.transform(flat, L)
        incomplete = ~np.isfinite(F).all(axis=-1) | ~np.isfinite(flat).any(axis=-1)
        F = np.where(incomplete[..., None], np.nan, F)
        return F.reshape(lead + (T, F.shape[-1])), incomplete.reshape(lead + (T,))

    @staticmethod
    def _lengths_from(state: FusionState | None) -> Any:
        return None if state is None else getattr(state, "lengths", None)

    # -- the interface --------------------------------------------------------------------
    def evaluate(self, x: np.ndarray | None, *, mask: np.ndarray | None = None,
                 state: FusionState | None = None) -> Any:
        """Featurise ``x`` ``(*lead, T, C_raw)`` and evaluate the inner source: batch ``(*lead, T)``."""
        F, incomplete = self._features(x, self._lengths_from(state))
        m = incomplete if mask is None else (np.asarray(mask, dtype=bool) | incomplete)
        return self.source.evaluate(F, mask=m, state=state)

    def fit(self, x: np.ndarray, y: np.ndarray, *, lengths: Any = None,
            channels: Any = None, sensors: Any = None, global_data: Any = None,
            groups: Any = None, **kwargs: Any) -> Featurized:
        """Fit the pipeline on raw segments, then the inner source on their features.

        Parameters
        ----------
        x : ndarray, shape ``(N, L_max, C_raw)``
            Raw training segments, NaN after ``lengths``.
        y : ndarray of int, shape ``(N,)``
            Segment labels.
        lengths : ndarray of int, shape ``(N,)``, optional
        channels, sensors, global_data
            Passed to :meth:`FeaturePipeline.fit`.
        groups : ndarray, shape ``(N,)``, optional
            Passed (subset like ``y``) to the inner source's ``fit`` when it
            accepts it, e.g. the subjects for the LSTM's early stopping.
        **kwargs
            Passed on to the inner source's ``fit``.

        Returns
        -------
        self
        """
        X = np.asarray(x, dtype=float)
        self.pipeline.fit(X, lengths, y, channels, sensors=sensors, global_data=global_data)
        L = infer_lengths(X) if lengths is None else np.asarray(lengths)
        keep = self.pipeline.training_indices_  # all, or all but the selection sample
        if self.source.learned:
            F = self.pipeline.transform(X[keep], L[keep])
            params = inspect.signature(self.source.fit).parameters
            accepts_any = any(p.kind is p.VAR_KEYWORD for p in params.values())
            extra = dict(kwargs)
            if "lengths" in params or accepts_any:
                extra["lengths"] = L[keep]
            if groups is not None:
                extra["groups"] = np.asarray(groups)[keep]
            self.source.fit(F, np.asarray(y)[keep], **extra)
        return self

    def reset(self, lead: tuple[int, ...] = ()) -> None:
        """Start a stream in both the pipeline and the inner source."""
        if not self.streaming:
            raise NotImplementedError(f"Featurized source {self.name!r} cannot stream: "
                                      f"pipeline causal={self.pipeline.causal}, inner source "
                                      f"streaming={self.source.streaming}.")
        self.pipeline.reset(tuple(lead))
        self.source.reset(tuple(lead))

    def step(self, x_t: np.ndarray | None, *, dropped: np.ndarray | bool = False,
             state: FusionState | None = None) -> Any:
        """Featurise one raw frame ``(*lead, C_raw)`` and step the inner source: batch ``lead``."""
        if not self.streaming:
            self.reset()
        if x_t is None:
            raise ValueError(f"Featurized source {self.name!r} needs an input frame; got None.")
        raw = np.asarray(x_t, dtype=float)
        f = self.pipeline.step(raw)
        incomplete = ~np.isfinite(f).all(axis=-1) | ~np.isfinite(raw).any(axis=-1)
        f = np.where(incomplete[..., None], np.nan, f)
        d = np.asarray(dropped, dtype=bool) | incomplete
        return self.source.step(f, dropped=d, state=state)

    def clone(self) -> Featurized:
        """A new, unfitted copy: cloned pipeline and cloned inner source."""
        return type(self)(self.pipeline.clone(), self.source.clone(),
                          None if self.name == self.source.name else self.name)

    def __repr__(self) -> str:
        return f"Featurized({self.pipeline!r}, {self.source!r}, name={self.name!r})"
