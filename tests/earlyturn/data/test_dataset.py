"""Dataset layout, segmentation counts and lengths, the cache, the data CLI, bad input."""

from __future__ import annotations

import json
import zipfile

import numpy as np
import pytest
import typer
from typer.testing import CliRunner

from earlyturn.data import cache as dsmod
from earlyturn.data._errors import DatasetError
from earlyturn.data.framing import align, event_frames
from earlyturn.data.channels import CHANNELS
from earlyturn.data.cache import default_dataset, default_segments
from earlyturn.data.dataset import open_dataset
from earlyturn.data.recordings import read_recording
from earlyturn.data.segment import (PAPER_OPERATING_RATIO, operating_windows, segment_arrays,
                                    segment_dataset)
from earlyturn.data.simulator import SimulatorParams, simulate
from predictors.segments import InvalidSegmentsError, Segments

SHORT = SimulatorParams(trial_min_s=30.0, trial_max_s=40.0)


@pytest.fixture(scope="module")
def small(tmp_path_factory):
    root = tmp_path_factory.mktemp("ds") / "sim"
    return simulate(root, subjects=2, trials=2, seed=4, params=SHORT)


@pytest.fixture(scope="module")
def aligned(small):
    ds = open_dataset(small)
    return [(e.subject, e.run, align(read_recording(e.path))) for e in ds]


@pytest.fixture(scope="module")
def segfile(small, tmp_path_factory):
    return segment_dataset(small, tmp_path_factory.mktemp("seg") / "seg.npz")


def test_layout_and_description(small):
    desc = json.loads((small / "dataset_description.json").read_text())
    assert desc["simulated"] is True and desc["channels"] == list(CHANNELS)
    assert desc["sensors"] == ["myo", "epoc", "kinect"]
    assert desc["parameters_key"] == SHORT.key()
    ds = open_dataset(small)
    assert ds.subjects == ("sub-01", "sub-02") and len(ds) == 4 and ds.simulated
    assert [(e.subject, e.run) for e in ds] == [("sub-01", 1), ("sub-01", 2), ("sub-02", 1),
                                                ("sub-02", 2)]
    assert "simulated" in repr(ds)
    part = (small / "participants.tsv").read_text().splitlines()
    assert part[0].split("\t")[:2] == ["participant_id", "age"] and len(part) == 3
    assert not list(small.parent.glob(".sim.*"))          # no temporary left behind


def _expected(aligned, per_period=None, ratio=PAPER_OPERATING_RATIO):
    al = [a for _, _, a in aligned]
    req = []
    for a in al:
        s, t = event_frames(a.events)
        req.append([b - c for c, b, st in zip(s, t, a.events.state) if st == "requesting"])
    L = int(round(float(np.median(np.concatenate(req)))))
    n_op = 0
    for a, r in zip(al, req):
        s, t = event_frames(a.events)
        cand = sum(len(operating_windows(c, b, L, per_period))
                   for c, b, st in zip(s, t, a.events.state) if st == "operating")
        n_op += cand if ratio is None else min(cand, int(round(ratio * len(r))))
    return req, L, n_op


def test_segment_counts_and_lengths(aligned, segfile):
    req, L, n_op = _expected(aligned)
    seg = Segments.load(segfile)
    y = seg.y
    assert int((y == 1).sum()) == sum(len(r) for r in req)
    assert sorted(seg.lengths[y == 1].tolist()) == sorted(np.concatenate(req).tolist())
    assert int((y == 0).sum()) == n_op and set(seg.lengths[y == 0].tolist()) == {L}
    assert seg.channels.tolist() == list(CHANNELS)
    assert set(seg.instrument[y == 0].tolist()) == {""}
    assert set(seg.subject.tolist()) == {"sub-01", "sub-02"} and set(seg.trial.tolist()) == {1, 2}
    for i in range(len(y)):                                  # finite inside, NaN padding
        assert np.isfinite(seg.X[i, : seg.lengths[i]]).all()
        assert np.isnan(seg.X[i, seg.lengths[i]:]).all()
    with np.load(segfile, allow_pickle=False) as z:
        assert {"X", "lengths", "y", "frame_rate"} <= set(z.files)
    # the file is segment_arrays of the aligned recordings, exactly
    arr = segment_arrays(aligned)
    np.testing.assert_array_equal(arr["X"], seg.X)


def test_segment_all_windows_and_per_period_cap(aligned):
    for per, ratio in ((None, None), (1, None), (2, 1.0)):
        _, L, n_op = _expected(aligned, per, ratio)
        arr = segment_arrays(aligned, operating_ratio=ratio, operating_per_period=per)
        assert int((arr["y"] == 0).sum()) == n_op
        assert set(arr["lengths"][arr["y"] == 0].tolist()) == {L}
    arr = segment_arrays(aligned, operating_length=7)
    assert set(arr["lengths"][arr["y"] == 0].tolist()) == {7}
    with pytest.raises(ValueError, match="'items' must hold at least one"):
        segment_arrays([])


def test_operating_windows_are_inside_and_disjoint():
    for start, stop, L, k in [(0, 100, 40, 2), (5, 500, 37, 3), (3, 42, 39, 5), (0, 7, 3, None)]:
        w = operating_windows(start, stop, L, k)
        assert all(start <= s and s + L <= stop for s in w)
        assert all(b - a >= L for a, b in zip(w, w[1:]))
    with pytest.raises(ValueError, match="'length' must be >= 1"):
        operating_windows(0, 10, 0, 1)


def test_bad_npz_keys_are_named(segfile, tmp_path):
    path = segfile
    with np.load(path, allow_pickle=False) as z:
        arrays = {k: z[k] for k in z.files}
    broken = dict(arrays)
    del broken["lengths"]
    np.savez(tmp_path / "missing.npz", **broken)
    with pytest.raises(InvalidSegmentsError, match=r"missing\.npz.*lengths"):
        Segments.load(tmp_path / "missing.npz")
    broken = dict(arrays, y=arrays["y"][:-1])
    np.savez(tmp_path / "shape.npz", **broken)
    with pytest.raises(InvalidSegmentsError, match=r"shape\.npz.*y"):
        Segments.load(tmp_path / "shape.npz")
    assert zipfile.is_zipfile(path)


def test_dataset_errors(small, tmp_path):
    import shutil

    bad = tmp_path / "bad"
    shutil.copytree(small, bad)
    (bad / "sub-02" / "sub-02_run-2_events.tsv").unlink()
    with pytest.raises(DatasetError, match=r"sub-02_run-2_events\.tsv: file: missing"):
        open_dataset(bad)
    (bad / "participants.tsv").write_text("participant_id\nsub-01\n")
    with pytest.raises(DatasetError, match=r"participants\.tsv: sub-02: has a folder but is not"):
        open_dataset(bad)
    (bad / "dataset_description.json").write_text("{not json")
    with pytest.raises(DatasetError, match=r"dataset_description\.json: file: not valid JSON"):
        open_dataset(bad)
    with pytest.raises(DatasetError, match="not a directory"):
        open_dataset(tmp_path / "nope")


def test_simulate_refuses_to_overwrite_and_leaves_nothing_on_failure(small, tmp_path,
                                                                     monkeypatch):
    with pytest.raises(FileExistsError, match="'out'.*exists"):
        simulate(small, subjects=1, trials=1, params=SHORT)
    with pytest.raises(ValueError, match="'subjects' must be a positive integer"):
        simulate(tmp_path / "z", subjects=0)
    from earlyturn.data import simulator

    calls = []

    def failing(*a, **k):
        calls.append(1)
        if len(calls) == 2:
            raise RuntimeError("power cut")
        return real(*a, **k)

    real = simulator._run_one
    monkeypatch.setattr(simulator, "_run_one", failing)
    with pytest.raises(RuntimeError, match="power cut"):
        simulate(tmp_path / "half", subjects=1, trials=2, params=SHORT)
    assert list(tmp_path.iterdir()) == []


def test_default_dataset_is_cached(tmp_path, monkeypatch):
    monkeypatch.setenv("EARLYTURN_CACHE", str(tmp_path / "cache"))
    first = default_dataset(progress=False, subjects=1, trials=1, params=SHORT, n_jobs=1)
    assert first.parent == tmp_path / "cache" and "sim-v" in first.name
    from earlyturn.data import simulator

    monkeypatch.setattr(simulator, "simulate", lambda *a, **k: pytest.fail("simulated twice"))
    assert default_dataset(progress=False, subjects=1, trials=1, params=SHORT) == first
    seg = default_segments(progress=False, subjects=1, trials=1, params=SHORT, n_jobs=1)
    assert seg.name.endswith(".segments.npz") and len(Segments.load(seg)) > 10
    other = dsmod._default_path(None, 1, 1, 0, SimulatorParams(trial_min_s=46.0,
                                                               trial_max_s=70.0))
    assert other != first                                   # keyed by the parameters


def test_cli_verbs(small, tmp_path):
    from earlyturn.commands.data import register

    app = typer.Typer()
    register(app)
    runner = CliRunner()
    r = runner.invoke(app, ["info", str(small)])
    assert r.exit_code == 0, r.output
    assert "SIMULATED" in r.output and "myo 17, epoc 21, kinect 12 (total 50)" in r.output
    assert "dropout" in r.output
    r = runner.invoke(app, ["segment", str(small), str(tmp_path / "c.npz"), "--jobs", "1"])
    assert r.exit_code == 0, r.output
    assert len(Segments.load(tmp_path / "c.npz")) > 0
    r = runner.invoke(app, ["simulate", str(small), "--subjects", "1", "--trials", "1"])
    assert r.exit_code == 2 and "exists" in r.output
    r = runner.invoke(app, ["info", str(tmp_path)])
    assert r.exit_code == 2 and "dataset_description.json" in r.output.replace("\n", "")  # rich wraps paths


def test_trials_and_recordings_in_parallel_equal_the_serial_run(small, segfile, tmp_path):
    """simulate and segment_dataset map through predictors.parallel.run_folds: two loky
    processes give the files of one process, and on_trial still sees every trial."""
    seen = []
    par = simulate(tmp_path / "par", subjects=2, trials=2, seed=4, params=SHORT, n_jobs=2,
                   on_trial=seen.append)
    assert [(t["subject"], t["run"]) for t in seen] == [("sub-01", 1), ("sub-01", 2),
                                                         ("sub-02", 1), ("sub-02", 2)]
    for e in open_dataset(small):
        rel = e.path.relative_to(small)
        assert (par / rel).read_bytes() == e.path.read_bytes(), rel
    seg2 = segment_dataset(par, tmp_path / "seg2.npz", n_jobs=2)
    assert Segments.load(seg2) == Segments.load(segfile)


def test_info_without_dropout_reads_only_the_events(small):
    from earlyturn.commands.data import dataset_info

    full, quick = dataset_info(small), dataset_info(small, dropout=False)
    assert "dropout_percent" in full and "dropout_percent" not in quick
    # durations: the recording's own without --no-dropout, the events' last end with it
    other = ("dropout_percent", "trial_minutes")
    assert {k: v for k, v in full.items() if k not in other} == {
        k: v for k, v in quick.items() if k not in other}
    assert set(full["dropout_percent"]) == {"myo", "epoc", "kinect"}
