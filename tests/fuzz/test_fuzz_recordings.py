"""Fuzzing the data doors: XDF files, events tables, dataset directories, `info` and `segment`.

Each reader must answer a malformed file with its documented
:class:`earlyturn.data.DataError` subclass (``XDFError``, ``RecordingError``,
``EventsError``, ``DatasetError``) naming the file and the item, must not
allocate what a corrupt size field declares, and the CLI must exit with
status 2 and one ``error:`` line, leaving no output file behind.
"""

from __future__ import annotations

import json
import struct
import tracemalloc
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings, strategies as st

from earlyturn.data._errors import DataError, DatasetError, EventsError, RecordingError, XDFError
from earlyturn.data.channels import STREAM_ORDER, STREAMS
from earlyturn.data.recordings import (Events, Recording, read_events, read_recording,
                                       write_recording)
from earlyturn.data.xdf import XDFStream, read_xdf, scan_xdf, write_xdf
from tests.fuzz.test_fuzz_inputs import FUZZ, Raw, files_under, run_fails

DURATION = 4.0


def streams(duration: float = DURATION, seed: int = 0) -> list[XDFStream]:
    rng = np.random.default_rng(seed)
    out = []
    for name in STREAM_ORDER:
        spec = STREAMS[name]
        n = int(duration * spec.srate)
        out.append(XDFStream(name, spec.type, spec.srate, spec.labels,
                             np.arange(n) / spec.srate,
                             rng.normal(size=(n, spec.channel_count)).astype(np.float32)))
    return out


EVENTS = Events([0.5, 2.0], [1.0, 1.2], ["requesting", "requesting"], ["scalpel", "needle"])


def write_rec(path: Path, seed: int = 0, **header) -> Path:
    rec = Recording.from_streams(streams(seed=seed), EVENTS, start=0.0, duration=DURATION)
    return write_recording(path, rec, extra_header=header or None)


def write_dataset(root: Path, subjects=("sub-01", "sub-02")) -> Path:
    root.mkdir(parents=True)
    (root / "dataset_description.json").write_text(json.dumps({"Name": "fuzz"}))
    (root / "participants.tsv").write_text("participant_id\n" + "\n".join(subjects) + "\n")
    for k, s in enumerate(subjects):
        write_rec(root / s / f"{s}_run-1_recording.xdf", seed=k)
    return root


@pytest.fixture(scope="module")
def rec_bytes(tmp_path_factory) -> Raw:
    return Raw(write_rec(tmp_path_factory.mktemp("rec") / "r_recording.xdf").read_bytes())


@pytest.fixture(scope="module")
def small_xdf(tmp_path_factory) -> Raw:
    """A small two-stream XDF (fast to fuzz): float32 and double64, clock offsets."""
    s1 = XDFStream("A", "EEG", 10.0, ("a", "b"), np.arange(12) / 10.0,
                   np.arange(24, dtype=np.float32).reshape(12, 2), clock_times=[0.5],
                   clock_values=[0.01])
    s2 = XDFStream("B", "Misc", 5.0, ("c",), np.arange(6) / 5.0, np.ones((6, 1)))
    path = write_xdf(tmp_path_factory.mktemp("xdf") / "small.xdf", [s1, s2],
                     header={"recording_start": 0.0}, chunk_seconds=0.5, boundary_seconds=0.5)
    return Raw(path.read_bytes())


@pytest.fixture
def cli():
    from earlyturn.cli import app

    return app


# ----------------------------------------------------------------------- XDF: the bytes

@FUZZ
@given(data=st.data())
def test_any_truncation_of_an_xdf_file_is_an_xdf_error(tmp_path, small_xdf, data):
    cut = data.draw(st.integers(0, len(small_xdf) - 1), label="cut")
    path = tmp_path / "cut.xdf"
    path.write_bytes(small_xdf[:cut])
    with pytest.raises(XDFError) as info:
        read_xdf(path)
    assert str(path) in str(info.value)


def test_an_xdf_cut_right_after_its_file_header_is_an_xdf_error(tmp_path, small_xdf):
    """Found by the fuzz test above: a cut at a chunk boundary after the file header read as
    a recording with no stream."""
    from earlyturn.data.xdf import read_xdf as read

    raw = bytes(small_xdf)
    end = raw.index(b"</info>") + len(b"</info>")  # the file header chunk ends here
    path = tmp_path / "header_only.xdf"
    path.write_bytes(raw[:end])
    with pytest.raises(XDFError, match="holds no stream") as info:
        read(path)
    assert str(path) in str(info.value)


@FUZZ
@given(data=st.data())
def test_corrupt_xdf_bytes_read_or_give_a_data_error(tmp_path, small_xdf, data):
    raw = bytearray(small_xdf)
    for _ in range(data.draw(st.integers(1, 6), label="n")):
        raw[data.draw(st.integers(0, len(raw) - 1), label="pos")] = \
            data.draw(st.integers(0, 255), label="byte")
    path = tmp_path / "corrupt.xdf"
    path.write_bytes(bytes(raw))
    try:
        xf = read_xdf(path)
    except XDFError as exc:
        assert str(path) in str(exc)
    else:
        assert all(s.values.shape[0] == s.timestamps.shape[0] for s in xf.streams)


@FUZZ
@given(raw=st.binary(max_size=200), magic=st.booleans())
def test_arbitrary_bytes_are_not_an_xdf_file(tmp_path, raw, magic):
    path = tmp_path / "noise.xdf"
    path.write_bytes((b"XDF:" if magic else b"") + raw)
    with pytest.raises(XDFError, match="noise.xdf"):
        read_xdf(path)


def _chunk(tag: int, content: bytes, nbytes: int = 4, length: int | None = None) -> bytes:
    n = len(content) + 2 if length is None else length
    fmt = {1: "<BB", 4: "<BI", 8: "<BQ"}[nbytes]
    return struct.pack(fmt, nbytes, n) + struct.pack("<H", tag) + content


def _header(count: int, fmt: str = "float32", labels: int | None = None) -> bytes:
    chans = "".join(f"<channel><label>c{i}</label></channel>" for i in range(
        count if labels is None else labels))
    return (f"<?xml version='1.0'?><info><name>S</name><type>EEG</type><channel_count>{count}"
            f"</channel_count><nominal_srate>10</nominal_srate><channel_format>{fmt}"
            f"</channel_format><desc><channels>{chans}</channels></desc></info>").encode()


_FILE_HEADER = _chunk(1, b"<?xml version='1.0'?><info><version>1.0</version></info>")
_FOOTER = _chunk(6, struct.pack("<I", 1) + b"<info><sample_count>0</sample_count></info>")


@pytest.mark.parametrize("case, body", [
    ("chunk length 2**62", _chunk(2, struct.pack("<I", 1) + _header(1), 8, 2**62)),
    ("chunk length 2**32-1", _chunk(2, struct.pack("<I", 1) + _header(1), 4, 2**32 - 1)),
    ("chunk length 0", _chunk(2, b"", 1, 0)),
    ("NumLengthBytes 3", b"\x03\x00\x00\x00"),
    ("unknown tag", _chunk(77, b"xx")),
    ("samples before header", _chunk(3, struct.pack("<I", 9) + b"\x01\x00")),
    ("1e9 channels, no samples", _chunk(2, struct.pack("<I", 1) + _header(10**9, labels=1))
     + _chunk(3, struct.pack("<I", 1) + b"\x01\x00") + _FOOTER),
    ("string stream, 2**32-1 samples", _chunk(2, struct.pack("<I", 1) + _header(1, "string"))
     + _chunk(3, struct.pack("<I", 1) + b"\x04" + struct.pack("<I", 2**32 - 1)) + _FOOTER),
    ("string stream, 2**63 samples", _chunk(2, struct.pack("<I", 1) + _header(1, "string"))
     + _chunk(3, struct.pack("<I", 1) + b"\x08" + struct.pack("<Q", 2**63)) + _FOOTER),
    ("float stream, 2**32-1 samples", _chunk(2, struct.pack("<I", 1) + _header(2))
     + _chunk(3, struct.pack("<I", 1) + b"\x04" + struct.pack("<I", 2**32 - 1)) + _FOOTER),
    ("channel_count not a number", _chunk(2, struct.pack("<I", 1) + _header(1).replace(
        b"<channel_count>1", b"<channel_count>x")) + _FOOTER),
    ("header XML garbage", _chunk(2, struct.pack("<I", 1) + b"<info><name>") + _FOOTER),
    ("no file header", b""),
    ("clock offset of 3 bytes", _chunk(2, struct.pack("<I", 1) + _header(1))
     + _chunk(4, struct.pack("<I", 1) + b"abc") + _FOOTER),
])
def test_corrupt_chunks_are_xdf_errors_without_allocating_what_they_declare(tmp_path, case,
                                                                           body):
    path = tmp_path / "crafted.xdf"
    head = b"" if case == "no file header" else _FILE_HEADER
    path.write_bytes(b"XDF:" + head + body)
    tracemalloc.start()
    try:
        with pytest.raises(XDFError) as info:
            read_xdf(path)
        _, peak = tracemalloc.get_traced_memory()
    finally:
        tracemalloc.stop()
    assert str(path) in str(info.value) and "\n" not in str(info.value)
    assert peak < 64 * 2**20, f"{case}: {peak / 2**20:.0f} MiB allocated"


def test_a_marker_stream_is_ignored_not_an_error(tmp_path):
    # LabRecorder files usually hold a string Markers stream: docs/data.md says it is ignored
    path = tmp_path / "markers.xdf"
    sample = b"\x08" + struct.pack("<d", 1.0) + b"\x01\x05hello"
    path.write_bytes(b"XDF:" + _FILE_HEADER
                     + _chunk(2, struct.pack("<I", 1) + _header(1, "string"))
                     + _chunk(3, struct.pack("<I", 1) + b"\x01\x01" + sample) + _FOOTER)
    scan_xdf(path)
    assert read_xdf(path).streams == ()


# ------------------------------------------------------------------ recordings, via read

@FUZZ
@given(data=st.data())
def test_a_truncated_recording_is_an_xdf_error_naming_it(tmp_path, rec_bytes, data):
    cut = data.draw(st.integers(0, len(rec_bytes) - 1), label="cut")
    path = tmp_path / "r_recording.xdf"
    path.write_bytes(rec_bytes[:cut])
    (tmp_path / "r_events.tsv").write_text(EVENTS.to_tsv())
    with pytest.raises(XDFError, match="r_recording.xdf"):
        read_recording(path)


@pytest.mark.parametrize("header, match", [
    ({"recording_duration": "1e9"}, "recording_duration|duration"),
    ({"recording_duration": "nan"}, "duration"),
    ({"recording_duration": "-3"}, "duration"),
    ({"recording_start": "soon"}, "recording_start"),
    ({"recording_duration": "inf"}, "duration"),
])
def test_a_bad_recording_header_is_a_recording_error(tmp_path, header, match):
    path = write_rec(tmp_path / "h_recording.xdf", **header)
    tracemalloc.start()
    try:
        with pytest.raises(RecordingError, match=match) as info:
            read_recording(path)
        _, peak = tracemalloc.get_traced_memory()
    finally:
        tracemalloc.stop()
    assert str(path) in str(info.value)
    assert peak < 256 * 2**20, f"{peak / 2**20:.0f} MiB"


@settings(max_examples=10, deadline=None,
          suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow])
@given(data=st.data(), value=st.sampled_from([np.nan, np.inf, -np.inf, 1e300, -1e39, 3e38]))
def test_odd_sample_values_read_or_are_a_recording_error(tmp_path_factory, data, value):
    """NaN is a missing value; inf and values beyond float32 (the segments' dtype) are refused."""
    ss = streams()
    k = data.draw(st.integers(0, len(ss) - 1), label="stream")
    s = ss[k]
    vals = s.values.astype(np.float64)
    i = data.draw(st.integers(0, len(vals) - 1), label="sample")
    j = data.draw(st.integers(0, vals.shape[1] - 1), label="channel")
    vals[i, j] = value
    ss[k] = XDFStream(s.name, s.type, s.srate, s.labels, s.timestamps, vals)
    path = tmp_path_factory.mktemp("val") / "v_recording.xdf"
    write_xdf(path, ss, header={"recording_start": 0.0, "recording_duration": DURATION})
    (path.parent / "v_events.tsv").write_text(EVENTS.to_tsv())
    try:
        rec = read_recording(path)
    except RecordingError as exc:
        assert not (np.isnan(value) or abs(value) < 3.4e38), str(exc)
        assert str(path) in str(exc) and STREAMS[s.name].labels[j] in str(exc)
        return
    from earlyturn.data.framing import align

    assert np.isnan(value) or abs(value) < 3.4e38
    frames = align(rec).filled()
    assert np.all(np.isnan(frames) | (np.abs(frames) <= np.finfo(np.float32).max))


@settings(max_examples=10, deadline=None,
          suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow])
@given(data=st.data(), header=st.booleans(),
       where=st.sampled_from(["timestamp", "clock offset"]),
       value=st.sampled_from([1e300, -1e300, 1e12, -1e12, np.nan, 1e7]))
def test_outlier_times_read_or_are_an_error_without_allocating_them(tmp_path_factory, data,
                                                                    header, where, value):
    """One timestamp (or one clock offset) far away: no frames are allocated up to it."""
    from earlyturn.data.framing import align

    ss = streams()
    k = data.draw(st.integers(0, len(ss) - 1), label="stream")
    s = ss[k]
    ts, ct, cv = s.timestamps.copy(), np.array([1.0]), np.array([0.0])
    if where == "timestamp":
        ts[data.draw(st.integers(0, len(ts) - 1), label="sample")] = value
    else:
        cv[0] = value
    ss[k] = XDFStream(s.name, s.type, s.srate, s.labels, ts, s.values, ct, cv)
    path = tmp_path_factory.mktemp("t") / "t_recording.xdf"
    with np.errstate(invalid="ignore"):  # the writer chunks by time: keep it to one chunk
        write_xdf(path, ss, header={"recording_start": 0.0, "recording_duration": DURATION}
                  if header else None, chunk_seconds=1e308, boundary_seconds=1e308)
    (path.parent / "t_events.tsv").write_text(EVENTS.to_tsv())
    tracemalloc.start()
    try:
        try:
            align(read_recording(path))
        except DataError as exc:
            assert str(path) in str(exc)
        _, peak = tracemalloc.get_traced_memory()
    finally:
        tracemalloc.stop()
    assert peak < 256 * 2**20, f"{peak / 2**20:.0f} MiB"


def test_a_recording_without_its_events_table(tmp_path):
    path = write_rec(tmp_path / "x_recording.xdf")
    (tmp_path / "x_events.tsv").unlink()
    with pytest.raises(EventsError, match="x_events.tsv"):
        read_recording(path)


# ----------------------------------------------------------------------- events tables

_CELLS = st.sampled_from(["1.5", "0", "-1", "nan", "inf", "1e400", "x", "", " 2 ", "1e308",
                          "requesting", "operating", "resting", "n/a", "scalpel", '"', "\0",
                          "\r", "1,5", "\ufeff"])


@FUZZ
@given(header=st.permutations(["onset", "duration", "state", "instrument"]).map(list)
       | st.lists(st.sampled_from(["onset", "duration", "state", "instrument", "extra"]),
                  max_size=5),
       rows=st.lists(st.lists(_CELLS, min_size=0, max_size=6), max_size=6))
def test_any_events_table_reads_or_is_an_events_error(tmp_path, header, rows):
    path = tmp_path / "f_events.tsv"
    path.write_text("\t".join(header) + "\n" + "".join("\t".join(r) + "\n" for r in rows),
                    encoding="utf-8", newline="")
    try:
        ev = read_events(path, duration=100.0)
    except EventsError as exc:
        assert str(path) in str(exc)
    else:
        assert np.isfinite(ev.onset).all() and (ev.duration > 0).all()
        assert np.isfinite(ev.end).all() and (ev.end <= 100.0 + 1e-3).all()
        assert set(ev.state) <= {"requesting", "operating"}


@pytest.mark.parametrize("text, match", [
    (b"\xff\xfeo\x00n\x00", "UTF-8|utf-8|decode"),
    ("onset\tduration\tstate\tinstrument\n" + "1\t1\trequesting\t" + "x" * 200_000 + "\n",
     "line 2|field"),
    ("onset\tduration\tstate\tinstrument\n1e308\t1e308\trequesting\tscalpel\n", "row 1"),
    ("onset\tduration\tstate\n1\t1\trequesting\n", "instrument"),
    ("onset\tduration\tstate\tinstrument\nsoon\t1\trequesting\tscalpel\n", "line 2"),
    ("onset\tduration\tstate\tinstrument\n1\t-1\trequesting\tscalpel\n", "duration"),
    ("onset\tduration\tstate\tinstrument\n1\t1\tdreaming\tn/a\n", "unknown state"),
    ("", "header"),
])
def test_bad_events_tables_name_the_file(tmp_path, text, match):
    path = tmp_path / "b_events.tsv"
    path.write_bytes(text if isinstance(text, bytes) else text.encode())
    with pytest.raises(EventsError, match=match) as info:
        read_events(path, duration=10.0)
    assert str(path) in str(info.value)


def test_an_events_table_that_is_a_directory(tmp_path):
    (tmp_path / "d_events.tsv").mkdir()
    with pytest.raises(EventsError, match="d_events.tsv"):
        read_events(tmp_path / "d_events.tsv")


# -------------------------------------------------------------------- dataset directories

@pytest.fixture(scope="module")
def dataset(tmp_path_factory) -> Path:
    return write_dataset(tmp_path_factory.mktemp("ds") / "good")


def _broken(root: Path, good: Path, case: str) -> Path:
    import shutil

    shutil.copytree(good, root)
    rec = root / "sub-01" / "sub-01_run-1_recording.xdf"
    if case == "no description":
        (root / "dataset_description.json").unlink()
    elif case == "description not JSON":
        (root / "dataset_description.json").write_text("{name: fuzz")
    elif case == "description not UTF-8":
        (root / "dataset_description.json").write_bytes(b'{"Name": "\xff\xfe"}')
    elif case == "description a list":
        (root / "dataset_description.json").write_text("[1, 2]")
    elif case == "description a directory":
        (root / "dataset_description.json").unlink()
        (root / "dataset_description.json").mkdir()
    elif case == "no participants":
        (root / "participants.tsv").unlink()
    elif case == "participants not UTF-8":
        (root / "participants.tsv").write_bytes(b"participant_id\nsub-\xff1\n")
    elif case == "participants without the column":
        (root / "participants.tsv").write_text("subject\nsub-01\nsub-02\n")
    elif case == "participants a directory":
        (root / "participants.tsv").unlink()
        (root / "participants.tsv").mkdir()
    elif case == "participants field too large":
        (root / "participants.tsv").write_text("participant_id\tnote\nsub-01\t" + "x" * 200_000
                                               + "\nsub-02\tok\n")
    elif case == "subject not in participants":
        (root / "participants.tsv").write_text("participant_id\nsub-02\n")
    elif case == "bad recording name":
        rec.rename(rec.with_name("sub-01_run-one_recording.xdf"))
    elif case == "recording of another subject":
        rec.rename(rec.with_name("sub-02_run-1_recording.xdf"))
    elif case == "recording without events":
        (root / "sub-01" / "sub-01_run-1_events.tsv").unlink()
    elif case == "truncated recording":
        rec.write_bytes(rec.read_bytes()[:5000])
    elif case == "not an XDF recording":
        rec.write_bytes(b"PK\x03\x04 a zip, not XDF")
    elif case == "bad events":
        (root / "sub-01" / "sub-01_run-1_events.tsv").write_text(
            "onset\tduration\tstate\tinstrument\n1\tlong\trequesting\tscalpel\n")
    elif case == "events past the end":
        (root / "sub-01" / "sub-01_run-1_events.tsv").write_text(
            "onset\tduration\tstate\tinstrument\n1\t100\trequesting\tscalpel\n")
    elif case == "events not UTF-8":
        (root / "sub-01" / "sub-01_run-1_events.tsv").write_bytes(
            b"onset\tduration\tstate\tinstrument\n1\t1\trequesting\tscalp\xe9l\n")
    elif case == "stream missing":
        r = read_recording(rec)
        s = [x for n, x in r.streams.items() if n != "Epoc-EEG"]
        write_xdf(rec, s, header={"recording_start": 0.0, "recording_duration": DURATION})
    elif case == "no requests":
        for sub in ("sub-01", "sub-02"):
            (root / sub / f"{sub}_run-1_events.tsv").write_text(
                "onset\tduration\tstate\tinstrument\n0.5\t2\toperating\tn/a\n")
    else:
        raise AssertionError(case)
    return root


_DATASET_CASES = {
    "no description": "dataset_description.json",
    "description not JSON": "dataset_description.json",
    "description not UTF-8": "dataset_description.json",
    "description a list": "dataset_description.json",
    "description a directory": "dataset_description.json",
    "no participants": "participants.tsv",
    "participants not UTF-8": "participants.tsv",
    "participants without the column": "participants.tsv",
    "participants a directory": "participants.tsv",
    "participants field too large": "participants.tsv",
    "subject not in participants": "sub-01",
    "bad recording name": "sub-01_run-one_recording.xdf",
    "recording of another subject": "sub-02_run-1_recording.xdf",
    "recording without events": "sub-01_run-1_events.tsv",
}
_CONTENT_CASES = {
    "truncated recording": "sub-01_run-1_recording.xdf",
    "not an XDF recording": "sub-01_run-1_recording.xdf",
    "bad events": "sub-01_run-1_events.tsv",
    "events past the end": "sub-01_run-1_events.tsv",
    "events not UTF-8": "sub-01_run-1_events.tsv",
    "stream missing": "Epoc-EEG",
}


@pytest.mark.parametrize("case", list(_DATASET_CASES))
def test_open_dataset_refuses_a_bad_layout_naming_the_file(tmp_path, dataset, case):
    from earlyturn.data.dataset import open_dataset

    root = _broken(tmp_path / "ds", dataset, case)
    with pytest.raises(DatasetError) as info:
        open_dataset(root)
    assert _DATASET_CASES[case] in str(info.value), str(info.value)


@pytest.mark.parametrize("case", list(_DATASET_CASES) + list(_CONTENT_CASES))
def test_info_exits_2_naming_the_file(cli, tmp_path, dataset, case):
    root = _broken(tmp_path / "ds", dataset, case)
    run_fails(cli, ["info", root], {**_DATASET_CASES, **_CONTENT_CASES}[case])


@pytest.mark.parametrize("case", list(_DATASET_CASES) + list(_CONTENT_CASES) + ["no requests"])
def test_segment_exits_2_and_writes_nothing(cli, tmp_path, dataset, case):
    root = _broken(tmp_path / "ds", dataset, case)
    out = tmp_path / "out" / "seg.npz"
    what = {**_DATASET_CASES, **_CONTENT_CASES, "no requests": "requesting"}[case]
    run_fails(cli, ["segment", root, out, "--jobs", "1"], what)
    assert files_under(tmp_path / "out") == []


def test_info_and_segment_on_paths_that_are_not_datasets(cli, tmp_path, dataset):
    run_fails(cli, ["info", tmp_path / "absent"], "absent")
    (tmp_path / "file").write_text("x")
    run_fails(cli, ["info", tmp_path / "file"], "file")
    run_fails(cli, ["segment", tmp_path / "absent", tmp_path / "o.npz"], "absent")
    # markup-looking and very long names are printed as they are, on one line
    odd = tmp_path / "x[" / ("y][red]" + "n" * 120)  # rich would read '[/y]' as a tag
    odd.mkdir(parents=True)
    run_fails(cli, ["info", odd], odd.name)


@pytest.mark.parametrize("args, what", [
    (["--operating-ratio", "nan"], "operating"),
    (["--operating-ratio", "-1"], "operating"),
    (["--operating-ratio", "inf"], "operating"),
    (["--jobs", "0"], "jobs"),
    (["--jobs", "many"], "--jobs"),
])
def test_segment_bad_options(cli, tmp_path, dataset, args, what):
    out = tmp_path / "out" / "seg.npz"
    run_fails(cli, ["segment", dataset, out, *args], what)
    assert files_under(tmp_path / "out") == []


def test_segment_to_an_unwritable_place(cli, tmp_path, dataset):
    (tmp_path / "afile").write_text("x")
    run_fails(cli, ["segment", dataset, tmp_path / "afile" / "seg.npz", "--jobs", "1"],
              "afile")
    (tmp_path / "adir.npz").mkdir()
    run_fails(cli, ["segment", dataset, tmp_path / "adir.npz", "--jobs", "1"], "adir.npz")
    assert files_under(tmp_path / "adir.npz") == []
