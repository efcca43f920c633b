"""Every writer of the application goes through ``evidence.files.atomic_write``: a disk that
fills up in the middle of a write leaves the old file (or none) and no temporary file.

The disk is made to fill up after a few bytes by wrapping the binary file that
``atomic_write`` opens, so each writer's own code runs up to the failure.
"""

from __future__ import annotations

import errno
import os
from pathlib import Path

import numpy as np
import pytest

import evidence.files


class _DiskFull:
    """A binary file that takes ``budget`` bytes and then raises ENOSPC."""

    def __init__(self, f, budget: int) -> None:
        self._f, self._left = f, budget

    def write(self, b) -> int:
        b = bytes(b)
        if len(b) > self._left:
            self._f.write(b[:self._left])
            self._left = 0
            raise OSError(errno.ENOSPC, "No space left on device")
        self._left -= len(b)
        return self._f.write(b)

    def writelines(self, lines) -> None:
        for x in lines:
            self.write(x)

    def __getattr__(self, name):
        return getattr(self._f, name)

    def __enter__(self):
        return self

    def __exit__(self, *exc) -> None:
        self._f.close()


@pytest.fixture
def disk_full(monkeypatch):
    """Call ``disk_full()`` to make the next binary writes fail after 64 bytes."""
    real = os.fdopen

    def arm(budget: int = 64) -> None:
        def fdopen(fd, mode="r", *a, **k):
            f = real(fd, mode, *a, **k)
            return _DiskFull(f, budget) if "w" in mode else f

        monkeypatch.setattr(evidence.files.os, "fdopen", fdopen)

    return arm


def _only(folder: Path, *names: str) -> None:
    """No temporary (``.NAME.*.tmp``) nor any other file but ``names`` in ``folder``."""
    assert sorted(os.listdir(folder)) == sorted(names)


def _recording():
    from earlyturn.data.channels import STREAM_ORDER
    from earlyturn.data.recordings import Events, Recording
    from earlyturn.data.xdf import XDFStream

    t = np.arange(0, 2, 1 / 30)
    s = XDFStream("Kinect-Audio", "Audio", 30.0, ("audio",), t,
                  np.random.default_rng(0).random((len(t), 1)).astype(np.float32))
    return Recording({"Kinect-Audio": s}, Events([0.5], [0.5], ["requesting"], ["scalpel"]),
                     start=0.0, duration=2.0,
                     missing=tuple(n for n in STREAM_ORDER if n != "Kinect-Audio"))


def test_xdf_writer(tmp_path, disk_full):
    from earlyturn.data.xdf import write_xdf

    rec = _recording()
    target = write_xdf(tmp_path / "r.xdf", list(rec.streams.values()))
    before = target.read_bytes()
    disk_full()
    with pytest.raises(OSError, match="No space"):
        write_xdf(target, list(rec.streams.values()), header={"x": "1"})
    assert target.read_bytes() == before
    with pytest.raises(OSError, match="No space"):
        write_xdf(tmp_path / "new.xdf", list(rec.streams.values()))
    _only(tmp_path, "r.xdf")


def test_recording_and_events_writers(tmp_path, disk_full):
    from earlyturn.data.recordings import events_path_for, write_events, write_recording

    rec = _recording()
    disk_full()
    with pytest.raises(OSError, match="No space"):
        write_recording(tmp_path / "sub" / "r.xdf", rec)
    with pytest.raises(OSError, match="No space"):
        write_events(events_path_for(tmp_path / "e.xdf"), rec.events)
    assert [p.name for p in tmp_path.rglob("*") if p.is_file()] == []


def test_dataset_metadata_writers(tmp_path, disk_full):
    from earlyturn.data.dataset import write_description, write_participants

    disk_full(8)
    with pytest.raises(OSError, match="No space"):
        write_description(tmp_path, name="x", simulated=True)
    with pytest.raises(OSError, match="No space"):
        write_participants(tmp_path / "participants.tsv",
                           [{"participant_id": "sub-01", "age": 30}])
    _only(tmp_path)


def test_segments_writer_fails_mid_write_without_a_trace(tmp_path, disk_full):
    from predictors.segments import Segments

    from tests.predictors.test_segments import make_arrays

    seg = Segments(**make_arrays())
    target = seg.save(tmp_path / "seg.npz")
    before = target.read_bytes()
    disk_full(200)
    with pytest.raises(OSError, match="No space"):
        seg.save(target, compress=False)
    assert target.read_bytes() == before
    _only(tmp_path, "seg.npz")


def test_stream_sim_log_writer(tmp_path, disk_full):
    from earlyturn.live.sim import SimLog

    log = SimLog(1.0, 1.0, ("Myo-EMG",), np.zeros(3, np.int64), np.arange(3.0),
                 np.arange(3.0), np.arange(3.0), 0, [])
    assert log.save(tmp_path / "log").name == "log"  # written as given
    disk_full()
    with pytest.raises(OSError, match="No space"):
        log.save(tmp_path / "log2.npz")
    _only(tmp_path, "log")


def test_report_writers(tmp_path, disk_full):
    import matplotlib

    matplotlib.use("Agg", force=True)
    import matplotlib.pyplot as plt

    from earlyturn import report

    assert report.write_results({"a": 1}, tmp_path).name == "results.json"
    before = (tmp_path / "results.json").read_bytes()
    disk_full(4)
    with pytest.raises(OSError, match="No space"):
        report.write_results({"a": 2, "b": list(range(50))}, tmp_path)
    with pytest.raises(OSError, match="No space"):
        report.write_predictions({"taus": [0.5, 1.0], "configs": {}}, tmp_path, 3)
    fig = plt.figure()
    plt.plot([0, 1])
    with pytest.raises(OSError, match="No space"):
        report._save(fig, tmp_path / "f1.png")
    assert not plt.fignum_exists(fig.number)  # closed all the same
    assert (tmp_path / "results.json").read_bytes() == before
    _only(tmp_path, "results.json")


def test_replay_csv_writer(tmp_path, disk_full):
    from earlyturn.replay import ReplayResult

    T = 40
    res = ReplayResult(times=np.arange(T) / 20, belief={"operating": np.zeros(T),
                                                       "requesting": np.ones(T)},
                       plausibility={"operating": np.zeros(T), "requesting": np.ones(T)},
                       conflict=np.zeros(T), decision=np.ones(T, int), truth=np.ones(T, int),
                       dropped={"myo": np.zeros(T, bool)}, sensors=["myo"], recording="r")
    text = res.to_csv(tmp_path / "out" / "r.csv").read_bytes()
    assert text.startswith(b"time,truth,decision,conflict,") and text.count(b"\r\n") == T + 1
    disk_full(100)
    with pytest.raises(OSError, match="No space"):
        res.to_csv(tmp_path / "out" / "r.csv")
    assert (tmp_path / "out" / "r.csv").read_bytes() == text
    _only(tmp_path / "out", "r.csv")


def test_the_models_old_writer_name_is_the_one_writer():
    # earlyturn.experiments re-exports this name (earlyturn.stack uses evidence.files directly)
    from earlyturn.models import _atomic_write

    assert _atomic_write is evidence.files.atomic_write_text


def test_the_fusion_topology_drawing(tmp_path, disk_full):
    import evidence as ev

    f = ev.Frame(["operating", "requesting"])
    fusion = ev.Fusion(f, [ev.ConstantSource("a", f, {"requesting": 0.3, f: 0.7}),
                           ev.ConstantSource("b", f, {"operating": 0.2, f: 0.8})])
    assert fusion.draw(tmp_path / "t.png").read_bytes()[:4] == b"\x89PNG"
    disk_full(16)
    with pytest.raises(OSError, match="No space"):
        fusion.draw(tmp_path / "u.png")
    _only(tmp_path, "t.png")
