"""The live configuration: how to find each device stream, and the session's options.

:class:`LiveConfig` is the ``[live]`` table of ``earlyturn live --config FILE.toml``
(``docs/live.md``, "Which streams, which channels"); it holds one
:class:`StreamSelector` per device stream that is not found by its spec name.
:class:`LiveError` is the error of the whole live path. Nothing here imports pylsl.
"""

from __future__ import annotations

import math
import os
import tomllib
from collections.abc import Mapping
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

from earlyturn.data.channels import STREAM_ORDER, STREAMS, StreamSpec
from earlyturn.errors import EarlyturnError

__all__ = ["OUTPUT_NAME", "LiveError", "StreamSelector", "LiveConfig"]

#: Default name of the belief outlet.
OUTPUT_NAME: str = "earlyturn-belief"


class LiveError(EarlyturnError):
    """The live path cannot run: a stream that does not match its spec, a bad option.

    Raised for what a user can fix (stream names, channel labels, config file);
    a stream that misbehaves while running (stalls, late or non-monotonic
    samples) is handled and counted instead (``docs/live.md``, "Malformed streams").
    """


# ----------------------------------------------------------------------------- selection

@dataclass(frozen=True)
class StreamSelector:
    """How to find one device stream on the network and which of its channels to take.

    Parameters
    ----------
    stream : str
        The spec stream it provides, a key of :data:`~earlyturn.data.channels.STREAMS`.
    name : str, optional
        LSL stream name to resolve; default the spec's name (e.g. ``"Epoc-EEG"``).
    type : str, optional
        LSL content type to resolve instead of (or with) the name, e.g. ``"EEG"``.
    source_id : str, optional
        Also require this source id (to tell apart two devices of one type).
    labels : sequence of str, optional
        The stream's labels of the spec's channels, in spec order, when the
        device names them otherwise (e.g. ``"EEG.AF3"`` for ``"AF3"``).
        Default: the spec's labels.
    layout : StreamSpec, optional
        The stream's layout when it is not one of the paper's device streams
        (a continuous model's per-sensor stream,
        :func:`earlyturn.live.engine.model_streams`); ``stream`` is then its name.
    """

    stream: str
    name: str | None = None
    type: str | None = None
    source_id: str | None = None
    labels: tuple[str, ...] | None = None
    layout: StreamSpec | None = field(default=None, compare=False, repr=False)

    def __post_init__(self) -> None:
        if self.layout is not None:
            if not isinstance(self.layout, StreamSpec) or self.layout.name != self.stream:
                raise LiveError(f"The layout parameter of StreamSelector({self.stream!r}) must "
                                f"be the StreamSpec named {self.stream!r}; got {self.layout!r}.")
        elif self.stream not in STREAMS:
            raise LiveError(f"The stream parameter of StreamSelector must be one of "
                            f"{list(STREAM_ORDER)}; got {self.stream!r} instead.")
        if self.labels is not None:
            labels = tuple(str(x) for x in self.labels)
            n = self.spec.channel_count
            if len(labels) != n:
                raise LiveError(f"The labels parameter of StreamSelector({self.stream!r}) must "
                                f"name {n} channels (one per spec channel "
                                f"{self.spec.labels}); got {len(labels)} instead.")
            object.__setattr__(self, "labels", labels)
        for k in ("name", "type", "source_id"):
            v = getattr(self, k)
            if v is not None and ("'" in str(v) or not str(v)):
                raise LiveError(f"The {k} parameter of StreamSelector({self.stream!r}) must be a "
                                f"non-empty string without quotes; got {v!r} instead.")

    @property
    def spec(self) -> StreamSpec:
        return self.layout if self.layout is not None else STREAMS[self.stream]

    @property
    def wanted(self) -> tuple[str, ...]:
        """The stream labels to pick, in spec order."""
        return self.labels if self.labels is not None else self.spec.labels

    def matches(self, info: Any) -> bool:
        """Whether an LSL ``StreamInfo`` is the stream this selector asks for."""
        if self.type is not None and info.type() != self.type:
            return False
        if (self.name is not None or self.type is None) and \
                info.name() != (self.name or self.spec.name):
            return False
        return self.source_id is None or info.source_id() == self.source_id

    def predicate(self) -> str:
        """The XPath predicate for :func:`pylsl.resolve_bypred`."""
        parts = []
        if self.type is not None:
            parts.append(f"type='{self.type}'")
        if self.name is not None or self.type is None:
            parts.append(f"name='{self.name or self.spec.name}'")
        if self.source_id is not None:
            parts.append(f"source_id='{self.source_id}'")
        return " and ".join(parts)


# ----------------------------------------------------------------------------- config

@dataclass(frozen=True)
class LiveConfig:
    """Options of a live session (the ``[live]`` table of ``--config FILE.toml``).

    Parameters
    ----------
    timeout : float
        Seconds without a chunk after which a stream counts as disconnected and
        stops holding frames (``docs/live.md``, "When a frame goes out"). Default 0.5.
    grace : float
        Seconds after a frame's end that a connected stream may take to
        deliver its samples before the frame is emitted without them.
        Default 0.05 (one frame).
    resolve_timeout : float
        Seconds to wait for the streams at start; the ones not found by then
        are dropped and looked for again while running. Default 5.
    window : int, optional
        Frames after which the context and the recursion restart; default the
        model's expected segment length (as replay).
    output_name, output_source_id : str
        The belief outlet. ``output_source_id`` default: ``output_name`` plus
        the host name.
    name_suffix : str
        Appended to the name of every stream that is found by its own name:
        set by :meth:`with_suffix` (the simulator's ``--suffix``); it is how a
        continuous model's per-sensor streams are found (named by the sensor).
    streams : mapping of str to StreamSelector
        Per spec stream, how to find it; missing entries resolve by the spec's name.

    Examples
    --------
    The TOML file::

        [live]
        timeout = 1.0
        grace = 0.05

        [live.streams.Epoc-EEG]        # an EmotivPRO stream with extra channels
        type = "EEG"
        labels = ["EEG.AF3", "EEG.F7", ...]   # the 14 wanted, in spec order
    """

    timeout: float = 0.5
    grace: float = 0.05
    resolve_timeout: float = 5.0
    window: int | None = None
    output_name: str = OUTPUT_NAME
    output_source_id: str | None = None
    streams: Mapping[str, StreamSelector] = field(default_factory=dict)
    name_suffix: str = ""

    def __post_init__(self) -> None:
        for k in ("timeout", "grace", "resolve_timeout"):
            v = getattr(self, k)
            if not isinstance(v, int | float) or isinstance(v, bool) or not math.isfinite(v) \
                    or v < 0 or (k == "timeout" and v == 0):
                raise LiveError(f"The {k} parameter of LiveConfig must be a "
                                f"{'positive' if k == 'timeout' else 'non-negative'} number of "
                                f"seconds; got {v!r} instead.")
        if self.window is not None and (not isinstance(self.window, int) or self.window < 1):
            raise LiveError(f"The window parameter of LiveConfig must be a positive number of "
                            f"frames; got {self.window!r} instead.")
        streams = {}
        for k, v in dict(self.streams).items():
            if not isinstance(v, StreamSelector) or v.stream != k:
                raise LiveError(f"The streams parameter of LiveConfig must map each spec stream "
                                f"name to its StreamSelector; got {k!r}: {v!r} instead.")
            streams[k] = v
        object.__setattr__(self, "streams", streams)

    def selector(self, stream: str) -> StreamSelector:
        """The selector of a spec stream (default: by the spec's name)."""
        return self.streams.get(stream) or StreamSelector(stream)

    @classmethod
    def from_dict(cls, d: Mapping[str, Any], where: str = "the live config") -> LiveConfig:
        """Build from the ``[live]`` table (a dict); unknown keys are errors."""
        d = dict(d)
        known = {"timeout", "grace", "resolve_timeout", "window", "output_name",
                 "output_source_id", "streams"}
        bad = sorted(set(d) - known)
        if bad:
            raise LiveError(f"The [live] table of {where} has unknown keys {bad}; expected "
                            f"some of {sorted(known)}.")
        raw = d.pop("streams", {}) or {}
        if not isinstance(raw, Mapping):
            raise LiveError(f"[live.streams] of {where} must be a table of stream tables; got "
                            f"{raw!r} instead.")
        sels = {}
        for name, t in raw.items():
            if not isinstance(t, Mapping):
                raise LiveError(f"[live.streams.{name}] of {where} must be a table; got {t!r}.")
            extra = sorted(set(t) - {"name", "type", "source_id", "labels"})
            if extra:
                raise LiveError(f"[live.streams.{name}] of {where} has unknown keys {extra}; "
                                f"expected some of ['labels', 'name', 'source_id', 'type'].")
            labels = t.get("labels")
            sels[name] = StreamSelector(name, t.get("name"), t.get("type"), t.get("source_id"),
                                        None if labels is None else tuple(labels))
        return cls(streams=sels, **d)

    @classmethod
    def from_toml(cls, path: str | os.PathLike) -> LiveConfig:
        """Read the ``[live]`` table of a TOML file (the whole file if it has none)."""
        path = Path(path)
        try:
            doc = tomllib.loads(path.read_text(encoding="utf-8"))
        except OSError as exc:
            raise LiveError(f"The config parameter of earlyturn live must be a readable TOML "
                            f"file; {path}: {exc.strerror}.") from None
        except tomllib.TOMLDecodeError as exc:
            raise LiveError(f"The live config {path} is not valid TOML: {exc}.") from None
        return cls.from_dict(doc.get("live", doc), where=str(path))

    def with_suffix(self, suffix: str) -> LiveConfig:
        """Every stream resolved by ``spec name + suffix`` (the simulator's ``--suffix``)."""
        sels = {n: replace(self.selector(n), name=(self.selector(n).name or n) + suffix)
                for n in STREAM_ORDER}
        return replace(self, streams=sels, name_suffix=self.name_suffix + suffix)
