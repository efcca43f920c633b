"""XDF files: a writer of our own and a reader over :mod:`pyxdf`.

XDF (Extensible Data Format, https://github.com/sccn/xdf/wiki/Specifications)
is what LSL's LabRecorder writes: a magic ``XDF:`` and a sequence of chunks,
each ``[NumLengthBytes][Length][Tag][Content]``. The tags written here are

====  ============  ==============================================================
tag   chunk         content
====  ============  ==============================================================
1     FileHeader    XML ``<info><version>1.0</version>...</info>``
2     StreamHeader  StreamId (uint32) + XML: name, type, channel_count,
                    nominal_srate, channel_format, ``desc/channels/channel/label``
3     Samples       StreamId + NumSamples (varlen) + per sample
                    ``[8][timestamp float64][values]``, little-endian
4     ClockOffset   StreamId + CollectionTime (float64) + OffsetValue (float64)
5     Boundary      the 16-byte boundary UUID (lets a reader resynchronise)
6     StreamFooter  StreamId + XML: first/last timestamp, sample_count, clock offsets
====  ============  ==============================================================

No PyPI package writes XDF from arrays, hence :func:`write_xdf`; its output is
read back exactly by :func:`pyxdf.load_xdf` (tested). :func:`read_xdf` reads any
XDF file through pyxdf, with pyxdf's clock synchronisation (timestamps plus the
robust linear fit of the ClockOffset chunks), after a structural scan of our own
that turns truncation and corruption into an :class:`~earlyturn.data.XDFError`
that names the file and the chunk, instead of pyxdf's logged warnings and
silently partial data.

This module knows nothing about sensors or the 50 channels; see
:mod:`earlyturn.data.recordings` for that.

Examples
--------
>>> import numpy as np, tempfile, pathlib
>>> ts = np.arange(5) / 10.0
>>> s = XDFStream("Demo", "Misc", 10.0, ("a", "b"), ts, np.ones((5, 2), np.float32))
>>> path = pathlib.Path(tempfile.mkdtemp()) / "demo.xdf"
>>> _ = write_xdf(path, [s])
>>> back = read_xdf(path)
>>> back.streams[0].labels, back.streams[0].values.shape
(('a', 'b'), (5, 2))
"""

from __future__ import annotations

import logging
import os
import struct
import xml.etree.ElementTree as ET
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from evidence.files import atomic_write

from ._errors import XDFError

__all__ = ["XDFStream", "XDFFile", "write_xdf", "read_xdf", "scan_xdf"]

_MAGIC = b"XDF:"
_BOUNDARY = bytes([0x43, 0xA5, 0x46, 0xDC, 0xCB, 0xF5, 0x41, 0x0F,
                   0xB3, 0x0E, 0xD5, 0x46, 0x73, 0x83, 0xCB, 0xE4])
_FORMATS = {"float32": np.dtype("<f4"), "double64": np.dtype("<f8")}
_INT_FORMATS = ("int8", "int16", "int32", "int64")
_TAG_NAMES = {1: "FileHeader", 2: "StreamHeader", 3: "Samples", 4: "ClockOffset",
              5: "Boundary", 6: "StreamFooter"}


@dataclass(frozen=True, eq=False)
class XDFStream:
    """One stream of an XDF file: header fields, samples, and clock offsets.

    Parameters
    ----------
    name, type : str
        LSL stream name and content type.
    srate : float
        Nominal sampling rate in Hz (0 for irregular streams).
    labels : tuple of str, shape (C,)
        Channel labels, as ``desc/channels/channel/label``.
    timestamps : ndarray, shape (n,), float64
        Sample times in seconds. As written: the sender's clock. As read with
        clock synchronisation: the recorder's clock.
    values : ndarray, shape (n, C)
        Samples; float32 or float64 (``channel_format`` float32 / double64).
    clock_times, clock_values : ndarray, shape (k,), float64
        ClockOffset measurements: when, and the offset to add to the sender's
        timestamps to reach the recorder's clock.
    units : tuple of str, shape (C,), optional
        Channel units (``desc/channels/channel/unit``); empty strings when unknown.
    source_id : str
        The LSL source id.
    desc : mapping of str to str
        Extra ``desc`` elements (e.g. ``manufacturer``), written as text children.
    """

    name: str
    type: str
    srate: float
    labels: tuple[str, ...]
    timestamps: np.ndarray
    values: np.ndarray
    clock_times: np.ndarray = field(default_factory=lambda: np.zeros(0))
    clock_values: np.ndarray = field(default_factory=lambda: np.zeros(0))
    units: tuple[str, ...] = ()
    source_id: str = ""
    desc: Mapping[str, str] = field(default_factory=dict)

    def __post_init__(self) -> None:
        ts = np.asarray(self.timestamps, dtype=np.float64)
        vals = np.asarray(self.values)
        if vals.dtype not in (np.float32, np.float64):
            vals = vals.astype(np.float32)
        if vals.ndim == 1 and len(self.labels) == 1:
            vals = vals[:, None]
        if ts.ndim != 1 or vals.ndim != 2 or vals.shape[0] != ts.shape[0]:
            raise ValueError(f"XDFStream {self.name!r}: 'values' must have shape (n, C) with "
                             f"n = len(timestamps) = {ts.shape}, got {vals.shape}")
        if vals.shape[1] != len(self.labels):
            raise ValueError(f"XDFStream {self.name!r}: 'values' has {vals.shape[1]} channels "
                             f"but {len(self.labels)} labels were given")
        ct = np.asarray(self.clock_times, dtype=np.float64).reshape(-1)
        cv = np.asarray(self.clock_values, dtype=np.float64).reshape(-1)
        if ct.shape != cv.shape:
            raise ValueError(f"XDFStream {self.name!r}: 'clock_times' and 'clock_values' "
                             f"must have the same length, got {ct.shape} and {cv.shape}")
        units = tuple(self.units) if self.units else ("",) * len(self.labels)
        if len(units) != len(self.labels):
            raise ValueError(f"XDFStream {self.name!r}: 'units' must have one entry per "
                             f"label ({len(self.labels)}), got {len(units)}")
        object.__setattr__(self, "timestamps", ts)
        object.__setattr__(self, "values", vals)
        object.__setattr__(self, "clock_times", ct)
        object.__setattr__(self, "clock_values", cv)
        object.__setattr__(self, "labels", tuple(self.labels))
        object.__setattr__(self, "units", units)
        object.__setattr__(self, "desc", dict(self.desc))

    @property
    def channel_format(self) -> str:
        """``"float32"`` or ``"double64"``, from the dtype of :attr:`values`."""
        return "double64" if self.values.dtype == np.float64 else "float32"

    def __repr__(self) -> str:
        return (f"XDFStream({self.name!r}, type={self.type!r}, srate={self.srate:g}, "
                f"channels={len(self.labels)}, samples={len(self.timestamps)}, "
                f"clock_offsets={len(self.clock_times)})")


@dataclass(frozen=True, eq=False)
class XDFFile:
    """What :func:`read_xdf` returns: the file header and the streams, in file order."""

    path: Path
    header: dict[str, str]
    streams: tuple[XDFStream, ...]

    def stream(self, name: str) -> XDFStream:
        """The stream called ``name``; :class:`XDFError` when there is none or several."""
        hits = [s for s in self.streams if s.name == name]
        if len(hits) != 1:
            have = [s.name for s in self.streams]
            what = "no stream" if not hits else f"{len(hits)} streams"
            raise XDFError(self.path, f"stream {name!r}",
                           f"expected exactly one stream of that name, found {what}; "
                           f"the file has {have}")
        return hits[0]

    def __repr__(self) -> str:
        return f"XDFFile({str(self.path)!r}, streams={[s.name for s in self.streams]})"


# ----------------------------------------------------------------------------- writing

def _varlen(n: int) -> bytes:
    if n < 256:
        return struct.pack("<BB", 1, n)
    if n < 2**32:
        return struct.pack("<BI", 4, n)
    return struct.pack("<BQ", 8, n)


def _chunk(tag: int, content: bytes) -> bytes:
    return _varlen(len(content) + 2) + struct.pack("<H", tag) + content


def _xml(root: ET.Element) -> bytes:
    return b'<?xml version="1.0"?>' + ET.tostring(root, encoding="utf-8")


def _text(parent: ET.Element, tag: str, text: object) -> ET.Element:
    el = ET.SubElement(parent, tag)
    el.text = str(text)
    return el


def _header_xml(s: XDFStream) -> bytes:
    info = ET.Element("info")
    _text(info, "name", s.name)
    _text(info, "type", s.type)
    _text(info, "channel_count", len(s.labels))
    _text(info, "channel_format", s.channel_format)
    _text(info, "source_id", s.source_id or s.name)
    _text(info, "nominal_srate", repr(float(s.srate)))
    _text(info, "version", "1.1")
    _text(info, "created_at", repr(float(s.timestamps[0]) if len(s.timestamps) else 0.0))
    desc = ET.SubElement(info, "desc")
    chans = ET.SubElement(desc, "channels")
    for lab, unit in zip(s.labels, s.units):
        ch = ET.SubElement(chans, "channel")
        _text(ch, "label", lab)
        _text(ch, "unit", unit)
        _text(ch, "type", s.type)
    for k, v in s.desc.items():
        _text(desc, k, v)
    return _xml(info)


def _footer_xml(s: XDFStream) -> bytes:
    info = ET.Element("info")
    n = len(s.timestamps)
    _text(info, "first_timestamp", repr(float(s.timestamps[0])) if n else "0")
    _text(info, "last_timestamp", repr(float(s.timestamps[-1])) if n else "0")
    _text(info, "sample_count", n)
    offs = ET.SubElement(info, "clock_offsets")
    for t, v in zip(s.clock_times, s.clock_values):
        o = ET.SubElement(offs, "offset")
        _text(o, "time", repr(float(t)))
        _text(o, "value", repr(float(v)))
    return _xml(info)


def _samples_chunk(sid: int, ts: np.ndarray, vals: np.ndarray) -> bytes:
    # One packed record per sample: [TimeStampBytes=8][float64][C values], built at once.
    c = vals.shape[1]
    rec = np.dtype([("n", "u1"), ("t", "<f8"), ("v", vals.dtype.newbyteorder("<"), (c,))])
    arr = np.empty(len(ts), dtype=rec)
    arr["n"] = 8
    arr["t"] = ts
    arr["v"] = vals
    content = (struct.pack("<I", sid) + struct.pack("<BI", 4, len(ts)) + arr.tobytes())
    return _chunk(3, content)


def write_xdf(path: str | os.PathLike, streams: Sequence[XDFStream], *,
              header: Mapping[str, object] | None = None, chunk_seconds: float = 1.0,
              boundary_seconds: float = 10.0) -> Path:
    """Write streams to one XDF file, as LabRecorder lays it out.

    Stream headers come first; then Samples and ClockOffset chunks of all streams
    interleaved in time order (``chunk_seconds`` of samples per chunk), with a
    Boundary chunk every ``boundary_seconds``; then the stream footers. The file
    is written under a temporary name in the same directory and renamed, so a
    crash leaves no partial ``path`` behind.

    Parameters
    ----------
    path : path-like
        Destination ``.xdf`` file.
    streams : sequence of XDFStream
        Stream ids are assigned 1, 2, ... in this order.
    header : mapping, optional
        Extra FileHeader elements (text), e.g. ``{"recording_start": 0.0}``.
    chunk_seconds, boundary_seconds : float
        Chunking of the sample data; any positive values give the same content.

    Returns
    -------
    Path
        ``path``.
    """
    path = Path(path)
    if not streams:
        raise ValueError(f"write_xdf: 'streams' must hold at least one stream, got none "
                         f"(writing {path})")
    if chunk_seconds <= 0 or boundary_seconds <= 0:
        raise ValueError(f"write_xdf: 'chunk_seconds' and 'boundary_seconds' must be > 0, "
                         f"got {chunk_seconds} and {boundary_seconds}")
    fh = ET.Element("info")
    _text(fh, "version", "1.0")
    for k, v in (header or {}).items():
        _text(fh, k, v)

    parts: list[bytes] = [_MAGIC, _chunk(1, _xml(fh))]
    timed: list[tuple[float, int, bytes]] = []  # (time, order, chunk) for interleaving
    for sid, s in enumerate(streams, start=1):
        parts.append(_chunk(2, struct.pack("<I", sid) + _header_xml(s)))
        ts, vals = s.timestamps, s.values
        if len(ts):
            # chunk boundaries by time, so every stream is cut at the same instants
            edges = np.floor((ts - ts[0]) / chunk_seconds).astype(np.int64)
            cuts = np.flatnonzero(np.diff(edges)) + 1
            for lo, hi in zip(np.r_[0, cuts], np.r_[cuts, len(ts)]):
                timed.append((float(ts[hi - 1]), sid, _samples_chunk(sid, ts[lo:hi],
                                                                     vals[lo:hi])))
        for t, v in zip(s.clock_times, s.clock_values):
            timed.append((float(t), sid, _chunk(4, struct.pack("<Idd", sid, t, v))))
    timed.sort(key=lambda x: (x[0], x[1]))
    next_boundary = timed[0][0] + boundary_seconds if timed else 0.0
    for t, _, ch in timed:
        if t >= next_boundary:
            parts.append(_chunk(5, _BOUNDARY))
            next_boundary = t + boundary_seconds
        parts.append(ch)
    for sid, s in enumerate(streams, start=1):
        parts.append(_chunk(6, struct.pack("<I", sid) + _footer_xml(s)))

    return atomic_write(path, lambda f: f.writelines(parts), parents=True)


# ----------------------------------------------------------------------------- reading

def scan_xdf(path: str | os.PathLike) -> dict[int, dict[str, int]]:
    """Check the chunk structure of an XDF file without reading its samples.

    Verifies the magic, that every chunk's length fits in the file, that tags
    are known, that Samples/ClockOffset/Footer chunks refer to a stream whose
    header came before, and that every stream has a footer (LabRecorder writes
    footers when it stops; a file without them was cut off).

    Parameters
    ----------
    path : path-like

    Returns
    -------
    dict
        ``{stream_id: {"samples_chunks": n, "offsets": k}}``.

    Raises
    ------
    XDFError
        Naming the file, the chunk (index, byte offset, tag) and what is wrong.
    """
    path = Path(path)
    try:
        size = path.stat().st_size
        f = open(path, "rb")
    except OSError as e:
        raise XDFError(path, "file", f"cannot open: {e.strerror}") from None
    seen: dict[int, dict[str, int]] = {}
    layout: dict[int, tuple[int, int]] = {}  # stream id -> (channels, bytes per value)
    footers: set[int] = set()
    with f:
        if f.read(4) != _MAGIC:
            raise XDFError(path, "magic", "expected the 4 bytes 'XDF:' at the start, "
                           "this is not an XDF file")
        index = 0
        has_header = False
        while True:
            pos = f.tell()
            nb = f.read(1)
            if not nb:
                break
            where = f"chunk {index} at byte {pos}"
            if nb[0] not in (1, 4, 8):
                raise XDFError(path, where, f"NumLengthBytes must be 1, 4 or 8, got "
                               f"{nb[0]} (corrupt file)")
            raw = f.read(nb[0])
            if len(raw) < nb[0]:
                raise XDFError(path, where, "file ends inside a chunk length (truncated)")
            length = int.from_bytes(raw, "little")
            start = f.tell()
            if length < 2 or start + length > size:
                raise XDFError(path, where, f"chunk length {length} runs past the end of "
                               f"the file ({size} bytes): truncated or corrupt")
            tag = struct.unpack("<H", f.read(2))[0]
            if tag not in _TAG_NAMES:
                raise XDFError(path, where, f"unknown chunk tag {tag}; expected one of "
                               f"{sorted(_TAG_NAMES)}")
            if tag == 1:
                has_header = True
            if tag in (2, 3, 4, 6):
                if length < 6:
                    raise XDFError(path, where, f"{_TAG_NAMES[tag]} chunk too short "
                                   f"({length} bytes) for a stream id")
                sid = struct.unpack("<I", f.read(4))[0]
                if tag == 2:
                    if sid in seen:
                        raise XDFError(path, f"{where} (stream {sid})",
                                       "a second StreamHeader for the same stream id")
                    seen[sid] = {"samples_chunks": 0, "offsets": 0}
                    layout[sid] = _header_layout(f.read(length - 6), path, where)
                elif sid not in seen:
                    raise XDFError(path, f"{where} ({_TAG_NAMES[tag]})",
                                   f"refers to stream id {sid} before its StreamHeader")
                elif tag == 3:
                    seen[sid]["samples_chunks"] += 1
                    _check_samples(f, length - 6, layout[sid], path, f"{where} (Samples, "
                                   f"stream {sid})")
                elif tag == 4:
                    if length != 2 + 4 + 16:
                        raise XDFError(path, f"{where} (ClockOffset, stream {sid})",
                                       f"expected 22 bytes of content, got {length}")
                    seen[sid]["offsets"] += 1
                else:
                    footers.add(sid)
            f.seek(start + length)
            index += 1
    if not has_header:
        raise XDFError(path, "FileHeader", "the file has no FileHeader chunk")
    missing = sorted(set(seen) - footers)
    if missing:
        raise XDFError(path, f"StreamFooter of stream ids {missing}",
                       "missing: the recording was cut off before it was closed (truncated)")
    return seen


def _header_layout(xml: bytes, path: Path, where: str) -> tuple[int, int]:
    """(channel count, bytes per value) from a StreamHeader; size 0: strings (variable)."""
    try:
        root = ET.fromstring(xml)
    except ET.ParseError as e:
        raise XDFError(path, f"{where} (StreamHeader)", f"XML does not parse: {e}") from None
    try:
        count = int(root.findtext("channel_count", "-1"))
    except ValueError:
        raise XDFError(path, f"{where} (StreamHeader)", "channel_count is not an integer") \
            from None
    if count > len(xml):
        # pyxdf allocates a buffer of channel_count values per Samples chunk: a corrupt count
        # must not become gigabytes (a real header spends bytes on every channel's label)
        raise XDFError(path, f"{where} (StreamHeader)", f"channel_count {count} cannot be right "
                       f"for a header of {len(xml)} bytes (corrupt header)")
    fmt = root.findtext("channel_format", "")
    size = {"float32": 4, "double64": 8, "int8": 1, "int16": 2, "int32": 4,
            "int64": 8}.get(fmt, 0)
    return (count, size) if count >= 0 else (0, 0)


def _check_samples(f, content: int, layout: tuple[int, int], path: Path, where: str) -> None:
    """A Samples chunk's byte count must fit its sample count (timestamps optional).

    pyxdf allocates the declared number of samples before reading them, so the count
    is checked against the bytes the chunk holds: numbers have a fixed size, a string
    takes at least 2 bytes (its length's NumLengthBytes and length).
    """
    count, size = layout
    nb = f.read(1)
    if not nb or nb[0] not in (1, 4, 8):
        raise XDFError(path, where, "bad NumSampleBytes (corrupt chunk)")
    n = int.from_bytes(f.read(nb[0]), "little")
    rest = content - 1 - nb[0]
    if not size:  # strings (markers): variable length, at least the sizes of each value
        if n * (1 + 2 * count) > rest:
            raise XDFError(path, where, f"{n} samples of {count} string channels cannot fit in "
                           f"{rest} bytes (corrupt chunk)")
        return
    full = n * (1 + 8 + count * size)
    least = n * (1 + count * size)
    if not (least <= rest <= full and (full - rest) % 8 == 0):
        raise XDFError(path, where, f"{n} samples of {count} channels cannot fill {rest} bytes "
                       "(corrupt chunk or wrong channel_count)")


class _Capture(logging.Handler):
    def __init__(self) -> None:
        super().__init__(level=logging.ERROR)
        self.messages: list[str] = []

    def emit(self, record: logging.LogRecord) -> None:
        self.messages.append(record.getMessage())


def _first(d: Mapping, key: str, default: object = None) -> object:
    v = d.get(key)
    if not v:
        return default
    return v[0]


def read_xdf(path: str | os.PathLike, *, synchronize_clocks: bool = True,
             dejitter: bool = False) -> XDFFile:
    """Read an XDF file through :func:`pyxdf.load_xdf`, strictly.

    Parameters
    ----------
    path : path-like
    synchronize_clocks : bool
        Apply pyxdf's clock synchronisation: add the robust linear fit of each
        stream's ClockOffset measurements to its timestamps, so that all streams
        are on the recorder's clock. Default True.
    dejitter : bool
        Apply pyxdf's jitter removal (a linear fit of timestamps against sample
        index). Default False: it assumes no samples were lost, and Myo packet
        loss or Kinect tracking loss shorter than pyxdf's break threshold (1 s)
        would then shift every later timestamp of the segment. The 20 Hz aligner
        bins by timestamp and tolerates jitter.

    Returns
    -------
    XDFFile
        The numeric streams (integer samples as float64); string streams
        (markers) are left out.

    Raises
    ------
    XDFError
        For a file that is not XDF, truncated, corrupt (also where pyxdf would
        only log and skip ahead, or would allocate what a corrupt size field
        declares), or whose stream header disagrees with its data (channel
        count, labels, channel format).
    """
    import pyxdf

    path = Path(path)
    scan_xdf(path)
    cap = _Capture()
    log = logging.getLogger("pyxdf.pyxdf")
    log.addHandler(cap)
    try:
        raw, header = pyxdf.load_xdf(os.fspath(path), synchronize_clocks=synchronize_clocks,
                                     dejitter_timestamps=dejitter)
    except Exception as e:  # pyxdf raises bare Exception/struct.error on odd input
        raise XDFError(path, "content", f"pyxdf could not read it: {e}") from e
    finally:
        log.removeHandler(cap)
    if cap.messages:
        raise XDFError(path, "content", f"corrupt data reported by pyxdf: {cap.messages[0]}")
    if not raw:
        # a recording with no stream at all: what a file cut right after its header reads as
        raise XDFError(path, "content", "holds no stream (expected at least one StreamHeader "
                       "chunk; is the file truncated after its file header?)")
    streams = []
    for st in raw:
        info = st["info"]
        name = str(_first(info, "name", ""))
        item = f"stream {name!r}"
        fmt = str(_first(info, "channel_format", ""))
        if fmt == "string":
            continue  # markers and other text streams: not sensor data, ignored (docs/data.md)
        if fmt not in _FORMATS and fmt not in _INT_FORMATS:
            raise XDFError(path, item, f"channel_format must be one of "
                           f"{tuple(_FORMATS) + _INT_FORMATS} or string, got {fmt!r}")
        try:
            count = int(_first(info, "channel_count", -1))
            srate = float(_first(info, "nominal_srate", 0.0))
        except (TypeError, ValueError) as e:
            raise XDFError(path, item, f"bad channel_count or nominal_srate: {e}") from None
        labels: list[str] = []
        units: list[str] = []
        desc = _first(info, "desc")
        if isinstance(desc, dict):
            chans = _first(desc, "channels")
            if isinstance(chans, dict):
                for k, ch in enumerate(chans.get("channel", [])):
                    lab = _first(ch, "label", None) if isinstance(ch, dict) else None
                    if not lab:
                        raise XDFError(path, item, f"channel {k + 1} of the header has no "
                                       "<label>")
                    labels.append(str(lab))
                    units.append(str(_first(ch, "unit", "") or ""))
        if len(labels) != count:
            raise XDFError(path, item, f"the header says channel_count={count} but lists "
                           f"{len(labels)} channel labels")
        values = np.asarray(st["time_series"])
        if values.ndim != 2 or values.shape[1] != count:
            raise XDFError(path, item, f"samples have shape {values.shape}, expected "
                           f"(n, {count})")
        streams.append(XDFStream(
            name=name, type=str(_first(info, "type", "")), srate=srate, labels=tuple(labels),
            timestamps=np.asarray(st["time_stamps"], dtype=np.float64),
            values=values.astype(_FORMATS.get(fmt, np.dtype("<f8")).newbyteorder("="),
                                 copy=False),  # integer samples (int8 EMG) as float64
            clock_times=np.asarray(st["clock_times"], dtype=np.float64),
            clock_values=np.asarray(st["clock_values"], dtype=np.float64),
            units=tuple(units), source_id=str(_first(info, "source_id", "") or ""),
            desc={k: str(v[0]) for k, v in (desc or {}).items()
                  if k != "channels" and v and isinstance(v[0], str)}
            if isinstance(desc, dict) else {},
        ))
    hdr = {}
    if header and isinstance(header.get("info"), dict):
        hdr = {k: str(v[0]) for k, v in header["info"].items() if v and isinstance(v[0], str)}
    return XDFFile(path=path, header=hdr, streams=tuple(streams))
