"""XDF writer and reader: exact round trip through pyxdf, clock sync, corruption."""

from __future__ import annotations

import os
import struct

import numpy as np
import pytest
import pyxdf
from hypothesis import given, settings, strategies as st

from earlyturn.data._errors import XDFError
from earlyturn.data.xdf import XDFStream, read_xdf, scan_xdf, write_xdf


def _streams(rng, n_streams=3, with_offsets=True):
    out = []
    for i in range(n_streams):
        srate = [200.0, 50.0, 128.0][i % 3]
        n = int(rng.integers(1, 400))
        c = int(rng.integers(1, 9))
        ts = 1000.0 + np.cumsum(rng.uniform(0.5, 1.5, n) / srate)
        dtype = np.float32 if i % 2 == 0 else np.float64
        vals = rng.normal(size=(n, c)).astype(dtype)
        ct = np.arange(1000.0, ts[-1] + 5, 5.0) if with_offsets else np.zeros(0)
        cv = rng.normal(0, 1e-3, ct.shape) + 0.5 * i
        out.append(XDFStream(f"S{i}", "Misc", srate, tuple(f"ch{j}" for j in range(c)),
                             ts, vals, ct, cv, units=("u",) * c, desc={"manufacturer": "X"}))
    return out


def test_pyxdf_reads_our_output_exactly(tmp_path):
    rng = np.random.default_rng(0)
    streams = _streams(rng)
    path = write_xdf(tmp_path / "r.xdf", streams, header={"recording_start": 1000.0},
                     chunk_seconds=0.3)
    raw, header = pyxdf.load_xdf(str(path), synchronize_clocks=False, dejitter_timestamps=False)
    assert header["info"]["recording_start"] == ["1000.0"]
    assert len(raw) == len(streams)
    for s, r in zip(streams, raw):
        assert r["info"]["name"] == [s.name]
        assert int(r["info"]["channel_count"][0]) == len(s.labels)
        labels = [c["label"][0] for c in r["info"]["desc"][0]["channels"][0]["channel"]]
        assert tuple(labels) == s.labels
        np.testing.assert_array_equal(r["time_stamps"], s.timestamps)
        np.testing.assert_array_equal(r["time_series"], s.values)
        assert r["time_series"].dtype == s.values.dtype
        np.testing.assert_array_equal(r["clock_times"], s.clock_times)
        np.testing.assert_array_equal(r["clock_values"], s.clock_values)
        assert int(r["footer"]["info"]["sample_count"][0]) == len(s.timestamps)


@settings(max_examples=15, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), chunk=st.floats(0.05, 20.0))
def test_round_trip_is_exact_for_any_chunking(tmp_path_factory, seed, chunk):
    rng = np.random.default_rng(seed)
    streams = _streams(rng, n_streams=int(rng.integers(1, 4)))
    path = write_xdf(tmp_path_factory.mktemp("x") / "r.xdf", streams, chunk_seconds=chunk,
                     boundary_seconds=chunk * 3)
    back = read_xdf(path, synchronize_clocks=False)
    for s, b in zip(streams, back.streams):
        assert (b.name, b.labels, b.units, b.srate) == (s.name, s.labels, s.units, s.srate)
        np.testing.assert_array_equal(b.timestamps, s.timestamps)
        np.testing.assert_array_equal(b.values, s.values)
        np.testing.assert_array_equal(b.clock_values, s.clock_values)
        assert b.desc == {"manufacturer": "X"}


def test_clock_sync_maps_sender_clock_to_recorder_clock(tmp_path):
    # a sender whose clock runs 3.7 s behind and drifts 20 ppm: offset(t) = 3.7 + 2e-5 t
    true = 50.0 + np.arange(2000) / 100.0
    offset = 3.7 + 2e-5 * true
    sent = true - offset
    ct = np.arange(sent[0], sent[-1] + 5.0, 5.0)
    cv = 3.7 + 2e-5 * (ct + 3.7)
    s = XDFStream("Dev", "Misc", 100.0, ("a",), sent, np.zeros((2000, 1), np.float32), ct, cv)
    path = write_xdf(tmp_path / "c.xdf", [s])
    back = read_xdf(path, synchronize_clocks=True).stream("Dev")
    np.testing.assert_allclose(back.timestamps, true, atol=1e-6)


def test_truncated_file_is_an_error_naming_file(tmp_path):
    rng = np.random.default_rng(1)
    path = write_xdf(tmp_path / "t.xdf", _streams(rng))
    data = path.read_bytes()
    for cut in (len(data) - 7, len(data) // 2, 30):
        bad = tmp_path / f"cut{cut}.xdf"
        bad.write_bytes(data[:cut])
        with pytest.raises(XDFError, match=rf"cut{cut}\.xdf.*(truncated|runs past)"):
            read_xdf(bad)


def test_not_xdf_and_corrupt_chunk(tmp_path):
    bad = tmp_path / "x.xdf"
    bad.write_bytes(b"PK\x03\x04 definitely a zip")
    with pytest.raises(XDFError, match="magic"):
        read_xdf(bad)
    path = write_xdf(tmp_path / "c.xdf", _streams(np.random.default_rng(2)))
    data = bytearray(path.read_bytes())
    data[4 + 0] = 3  # first chunk's NumLengthBytes: only 1, 4, 8 are legal
    path.write_bytes(bytes(data))
    with pytest.raises(XDFError, match=r"chunk 0 at byte 4.*NumLengthBytes"):
        scan_xdf(path)
    with pytest.raises(XDFError):
        read_xdf(tmp_path / "missing.xdf")


def test_header_channel_count_disagreeing_with_labels(tmp_path):
    s = XDFStream("S", "Misc", 10.0, ("a", "b"), np.arange(3.0), np.zeros((3, 2), np.float32))
    path = write_xdf(tmp_path / "h.xdf", [s])
    good = path.read_bytes()
    path.write_bytes(good.replace(b"<label>b</label>", b"<lxbel>b</lxbel>"))
    with pytest.raises(XDFError, match=r"h\.xdf: stream 'S': channel 2 of the header has no"):
        read_xdf(path)
    # one label fewer than channel_count says (the chunk length is patched to match)
    s1 = XDFStream("S", "Misc", 10.0, ("a",), np.arange(3.0), np.zeros((3, 1), np.float32))
    one = write_xdf(tmp_path / "one.xdf", [s1]).read_bytes()
    path.write_bytes(one.replace(b"<channel_count>1<", b"<channel_count>2<"))
    with pytest.raises(XDFError, match=r"h\.xdf"):
        read_xdf(path)


def test_failed_write_leaves_nothing(tmp_path, monkeypatch):
    s = XDFStream("S", "Misc", 10.0, ("a",), np.arange(3.0), np.zeros((3, 1), np.float32))

    def boom(*a, **k):
        raise OSError("disk full")

    monkeypatch.setattr(os, "replace", boom)
    with pytest.raises(OSError):
        write_xdf(tmp_path / "w.xdf", [s])
    assert list(tmp_path.iterdir()) == []


def test_stream_validation_names_the_stream():
    with pytest.raises(ValueError, match="XDFStream 'S'.*3 channels but 2 labels"):
        XDFStream("S", "Misc", 1.0, ("a", "b"), np.arange(2.0), np.zeros((2, 3)))
    assert "samples=2" in repr(XDFStream("S", "M", 1.0, ("a",), np.arange(2.0), np.zeros((2, 1))))


def test_corrupt_sample_bytes_are_caught(tmp_path):
    s = XDFStream("S", "Misc", 10.0, ("a",), np.arange(50) / 10.0, np.ones((50, 1), np.float32))
    path = write_xdf(tmp_path / "s.xdf", [s])
    good = path.read_bytes()
    i = good.index(struct.pack("<BI", 4, 10))   # NumSamples of the first Samples chunk
    # a sample count that the chunk's bytes cannot hold: caught by our scan
    path.write_bytes(good[:i] + struct.pack("<BI", 4, 11) + good[i + 5:])
    with pytest.raises(XDFError, match=r"s\.xdf: chunk \d+ at byte \d+ \(Samples, stream 1\)"
                                       r": 11 samples of 1 channels cannot fill"):
        read_xdf(path)
    # the first sample's TimeStampBytes flag 8 -> 0: legal on its own, but then the chunk's
    # bytes are read misaligned; pyxdf only logs that and skips ahead, we raise
    data = bytearray(good)
    assert data[i + 5] == 8
    data[i + 5] = 0
    path.write_bytes(bytes(data))
    with pytest.raises(XDFError, match=r"s\.xdf: content: corrupt data reported by pyxdf"):
        read_xdf(path)
