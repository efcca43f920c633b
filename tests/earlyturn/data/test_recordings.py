"""Recordings and events tables: round trip and every bad-input error."""

from __future__ import annotations

import numpy as np
import pytest

from earlyturn.data._errors import EventsError, RecordingError, XDFError
from earlyturn.data.channels import STREAM_ORDER, STREAMS
from earlyturn.data.recordings import (Events, Recording, events_path_for, read_events,
                                       read_recording, write_events, write_recording)
from earlyturn.data.xdf import XDFStream, read_xdf, write_xdf


def _streams(duration=3.0, skip=(), relabel=None):
    out = []
    for name in STREAM_ORDER:
        if name in skip:
            continue
        spec = STREAMS[name]
        n = int(duration * spec.srate)
        labels = spec.labels if name != relabel else spec.labels[::-1]
        out.append(XDFStream(name, spec.type, spec.srate, labels, np.arange(n) / spec.srate,
                             np.tile(np.arange(spec.channel_count, dtype=np.float32), (n, 1))))
    return out


EV = Events([0.5], [1.0], ["requesting"], ["scalpel"])


def test_events_round_trip(tmp_path):
    ev = Events([2.0, 0.5, 1.5], [1.0, 1.0, 0.5], ["requesting", "requesting", "operating"],
                ["needle", "scalpel", "n/a"])
    assert ev.onset.tolist() == [0.5, 1.5, 2.0]          # sorted by onset
    back = read_events(write_events(tmp_path / "e_events.tsv", ev))
    assert back.onset.tolist() == ev.onset.tolist() and back.state == ev.state
    assert back.instrument == ("scalpel", "", "needle")
    assert "n/a" in (tmp_path / "e_events.tsv").read_text()
    assert ev.select("requesting").instrument == ("scalpel", "needle")


@pytest.mark.parametrize("rows, match", [
    ("onset\tduration\tstate\tinstrument\n1\t1\tresting\tn/a\n", r"row 1: unknown state 'resting'"),
    ("onset\tduration\tstate\tinstrument\n1\t2\trequesting\tscalpel\n2\t1\trequesting\tneedle\n",
     r"event rows 1 and 2: overlap"),
    ("onset\tduration\tstate\tinstrument\n1\t0\trequesting\tscalpel\n", r"duration must be > 0"),
    ("onset\tduration\tstate\tinstrument\n-1\t1\trequesting\tscalpel\n", r"onset must be"),
    ("onset\tduration\tstate\n1\t1\trequesting\n", r"header: missing columns \['instrument'\]"),
    ("onset\tduration\tstate\tinstrument\nx\t1\trequesting\tscalpel\n", r"line 2: onset and"),
    ("onset\tduration\tstate\tinstrument\n1\t1\trequesting\tn/a\n", r"must name the instrument"),
    ("onset\tduration\tstate\tinstrument\n1\t1\trequesting\tscalpel\n9\t2\toperating\tn/a\n",
     r"ends at 11\.000 s, after the end of the recording \(10\.000 s\)"),
])
def test_bad_events_tables(tmp_path, rows, match):
    p = tmp_path / "bad_events.tsv"
    p.write_text(rows)
    with pytest.raises(EventsError, match=r"bad_events\.tsv: .*" + match):
        read_events(p, duration=10.0)


def test_recording_round_trip(tmp_path):
    rec = Recording.from_streams(_streams(), EV, start=0.0, duration=3.0)
    path = write_recording(tmp_path / "sub-01_run-1_recording.xdf", rec)
    assert events_path_for(path).name == "sub-01_run-1_events.tsv"
    back = read_recording(path)
    assert back.start == 0.0 and back.duration == 3.0
    assert list(back.streams) == list(STREAM_ORDER)
    for n in STREAM_ORDER:
        np.testing.assert_array_equal(back.streams[n].values, rec.streams[n].values)
    assert "3.0 s" in repr(back)


def test_missing_stream_channel_and_count(tmp_path):
    with pytest.raises(RecordingError, match=r"stream 'Epoc-EEG': missing"):
        Recording.from_streams(_streams(skip=("Epoc-EEG",)), EV)
    rec = Recording.from_streams(_streams(skip=("Epoc-EEG",)), EV, allow_missing=True)
    assert rec.missing == ("Epoc-EEG",)
    # labels in another order are put in spec order, values follow them
    rec = Recording.from_streams(_streams(relabel="Myo-IMU"), EV)
    assert rec.streams["Myo-IMU"].values[0, 0] == 8.0
    bad = _streams()
    imu = bad[0]
    bad[0] = XDFStream(imu.name, imu.type, imu.srate, imu.labels[:-1] + ("roll",),
                       imu.timestamps, imu.values)
    with pytest.raises(RecordingError, match=r"channel myo\.gyroscope_z: missing from stream "
                                             r"'Myo-IMU'"):
        Recording.from_streams(bad, EV)
    short = XDFStream(imu.name, imu.type, imu.srate, imu.labels[:-1], imu.timestamps,
                      imu.values[:, :-1])
    with pytest.raises(RecordingError, match=r"stream 'Myo-IMU': expected 9 channels"):
        Recording({**{s.name: s for s in _streams()}, "Myo-IMU": short}, EV, 0.0, 3.0)
    path = write_xdf(tmp_path / "x_recording.xdf", _streams(skip=("Kinect-Audio",)))
    write_events(events_path_for(path), EV)
    with pytest.raises(RecordingError, match=r"x_recording\.xdf: stream 'Kinect-Audio': missing"):
        read_recording(path)
    assert read_xdf(path).stream("Myo-EMG").values.shape[1] == 8
    with pytest.raises(XDFError, match="no stream"):
        read_xdf(path).stream("Kinect-Audio")


def test_events_outside_recording_names_events_file(tmp_path):
    ev = read_events(write_events(tmp_path / "r_events.tsv",
                                  Events([2.5], [1.0], ["requesting"], ["needle"])))
    with pytest.raises(EventsError, match=r"r_events\.tsv: .*after the end of the recording"):
        Recording.from_streams(_streams(), ev, start=0.0, duration=3.0)
