"""The recordings .npz (framed whole recordings with events): format, checks, files, the
dataset converter, training segments cut from recordings, the toy generator."""

from __future__ import annotations

import errno
import os
import zipfile

import pickle

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from earlyturn.data import RecordingsError
from earlyturn.data.dataset import open_dataset
from earlyturn.data.framing import align, event_frames
from earlyturn.data.recordings import read_recording
from earlyturn.data.recordings_npz import (FORMAT, KEYS, FramedRecordings, cut_segments,
                                           load_recordings, open_recordings,
                                           recordings_from_dataset, save_recordings,
                                           toy_recordings)
from earlyturn.data.segment import segment_arrays
from earlyturn.data.simulator import SimulatorParams, simulate
from predictors.segments import Segments


def _arrays(**change):
    """Two recordings (5 and 8 frames, 2 channels), three events, three classes."""
    X = np.full((2, 8, 2), np.nan)
    X[0, :5] = np.arange(10).reshape(5, 2)
    X[1, :8] = -np.arange(16).reshape(8, 2)
    a = dict(X=X, lengths=[5, 8], recording=["r0", "r1"], subject=["s1", "s2"],
             channels=["m.a", "m.b"], sensors=["m", "m"], frame_rate=10.0,
             classes=["bg", "one", "two"], event_recording=[1, 0, 1], event_onset=[5, 1, 0],
             event_offset=[8, 3, 2], event_label=[2, 1, 1])
    a.update(change)
    return a


def _error(match, **change):
    with pytest.raises(RecordingsError, match=match) as info:
        FramedRecordings(**_arrays(**change))
    return info.value


# -- the container ------------------------------------------------------------------------------

def test_events_are_sorted_and_the_frames_labelled():
    r = FramedRecordings(**_arrays())
    assert r.event_recording.tolist() == [0, 1, 1]
    assert r.event_onset.tolist() == [1, 0, 5] and r.event_offset.tolist() == [3, 2, 8]
    assert r.event_label.tolist() == [1, 1, 2]
    assert r.frame_labels().tolist() == [[0, 1, 1, 0, 0, -1, -1, -1], [1, 1, 0, 0, 0, 2, 2, 2]]
    assert r.event_index().tolist() == [[-1, 0, 0, -1, -1, -1, -1, -1],
                                        [1, 1, -1, -1, -1, 2, 2, 2]]
    assert r.background_frames().tolist() == [3, 3]
    assert r.X.dtype == np.float32 and not r.X.flags.writeable and not r.lengths.flags.writeable
    assert r.frames(1).shape == (8, 2) and r.row_of("r1") == 1
    assert (r.n_recordings, r.max_length, r.n_channels, r.n_classes, r.n_events) == (2, 8, 2, 3, 3)
    assert r.summary()["events_per_class"] == {"one": 2, "two": 1}


def test_the_callers_arrays_can_change_without_changing_it():
    a = _arrays()
    r = FramedRecordings(**a)
    a["X"][0, 0, 0] = 99.0
    assert r.X[0, 0, 0] == 0.0


def test_abutting_events_are_fine():
    r = FramedRecordings(**_arrays(event_recording=[0, 0], event_onset=[0, 2], event_offset=[2, 5],
                                   event_label=[1, 2]))
    assert r.frame_labels()[0, :5].tolist() == [1, 1, 2, 2, 2]


def test_a_recording_without_events_and_a_subject_with_one_recording_are_allowed():
    r = FramedRecordings(**_arrays(event_recording=[0], event_onset=[1], event_offset=[2],
                                   event_label=[1]))
    assert r.background_frames().tolist() == [4, 8]
    assert r.summary()["recordings_without_events"] == 1
    assert r.subjects == ("s1", "s2")           # one recording each
    none = FramedRecordings(**_arrays(event_recording=[], event_onset=[], event_offset=[],
                                      event_label=[]))
    assert none.n_events == 0 and (none.frame_labels()[none.valid] == 0).all()


def test_missing_values_are_allowed_inside_a_recording():
    X = _arrays()["X"]
    X[0, 2, 1] = np.nan
    r = FramedRecordings(**_arrays(X=X))
    f = r.filled()
    assert f[0, 2, 1] == f[0, 1, 1] and np.isnan(f[0, 5:]).all()


@pytest.mark.parametrize("change, item, match", [
    (dict(event_offset=[9, 3, 2]), "event 0", r"outside its recording 'r1': frames \[5, 9\) but "
                                              r"the recording has 8 frames"),
    (dict(event_offset=[8, 3, 6]), "events 2 and 0", r"overlap in recording 'r1': frames "
                                                     r"\[0, 6\) and \[5, 8\)"),
    (dict(event_onset=[5, 3, 0]), "event 1", r"0 <= event_onset < event_offset"),
    (dict(event_onset=[-1, 1, 0]), "event 0", r"0 <= event_onset"),
    (dict(event_label=[3, 1, 1]), "event 0", r"unknown label 3 in recording 'r1'; event labels "
                                             r"are 1 \.\. 2"),
    (dict(event_label=[2, 0, 1]), "event 1", r"unknown label 0"),
    (dict(event_recording=[2, 0, 1]), "event 0", r"event_recording must be a row of X, 0 \.\. 1"),
    (dict(event_label=[2, 1]), "events", r"must have one length"),
    (dict(event_onset=[5.5, 1, 0]), "key 'event_onset'", r"must hold integers; got 5\.5"),
    (dict(lengths=[5, 9]), "key 'lengths'", r"\[1, T_max=8\]; got 9"),
    (dict(lengths=[4, 8]), "key 'X'", r"NaN after each recording's length"),
    (dict(lengths=[5]), "key 'lengths'", r"shape \(2,\)"),
    (dict(recording=["r0", "r0"]), "key 'recording'", r"unique; got duplicates \['r0'\]"),
    (dict(recording=["r0", ""]), "key 'recording'", r"non-empty"),
    (dict(channels=["m.a", "m.a"]), "key 'channels'", r"unique"),
    (dict(classes=["bg"]), "key 'classes'", r"at least two classes"),
    (dict(frame_rate=0.0), "key 'frame_rate'", r"positive"),
    (dict(frame_rate=[1.0, 2.0]), "key 'frame_rate'", r"one positive number"),
    (dict(X=np.zeros((2, 8))), "key 'X'", r"\(R, T_max, C\)"),
    (dict(subject=[1.5, 2.5]), "key 'subject'", r"strings or integers"),
])
def test_bad_arrays_are_named(change, item, match):
    err = _error(match, **change)
    assert err.item.startswith(item.split()[0]) and item in str(err)


def test_infinite_values_are_refused():
    X = _arrays()["X"]
    X[1, 3, 0] = np.inf
    _error(r"finite and fit float32 .* got inf in recording 1 at frame 3, channel 0", X=X)
    X[1, 3, 0] = 1e39
    _error(r"got 1e\+39", X=X)


def test_subset_remaps_events_and_select_channels_keeps_them():
    r = FramedRecordings(**_arrays())
    s = r.subset([1])
    assert s.recording.tolist() == ["r1"] and s.event_recording.tolist() == [0, 0]
    assert s.event_onset.tolist() == [0, 5] and s.max_length == 8
    s = r.subset(np.array([False, True]))
    assert s.n_events == 2
    s = r.subset([0])
    assert s.max_length == 5 and s.n_events == 1
    assert r.subset([1, 0]).recording.tolist() == ["r1", "r0"]
    with pytest.raises(RecordingsError, match="distinct rows"):
        r.subset([0, 0])
    with pytest.raises(RecordingsError, match="at least one"):
        r.subset([])
    c = r.select_channels(["m.b"])
    assert c.channels.tolist() == ["m.b"] and c.n_events == 3
    assert np.array_equal(c.X[..., 0], r.X[..., 1], equal_nan=True)
    with pytest.raises(RecordingsError, match="unknown: \\['zz'\\]"):
        r.select_channels(["zz"])


@st.composite
def valid_recordings(draw):
    """Valid recordings with random, non-overlapping events, given in any order."""
    R = draw(st.integers(1, 4))
    lengths = draw(st.lists(st.integers(1, 30), min_size=R, max_size=R))
    k = draw(st.integers(2, 4))
    ev = []
    for r, T in enumerate(lengths):
        cuts = sorted(draw(st.sets(st.integers(0, T), max_size=6)))
        ev += [(r, a, b, draw(st.integers(1, k - 1))) for a, b in zip(cuts[::2], cuts[1::2])]
    ev = draw(st.permutations(ev))
    X = np.full((R, max(lengths), 2), np.nan)
    for r, T in enumerate(lengths):
        X[r, :T] = r + np.arange(2 * T).reshape(T, 2)
    e = np.array(ev, dtype=np.int64).reshape(-1, 4)
    return FramedRecordings(X=X, lengths=lengths, recording=[f"r{r}" for r in range(R)],
                            subject=[r % 2 for r in range(R)], channels=["a.x", "a.y"],
                            sensors=["a", "a"], frame_rate=5.0,
                            classes=[f"c{j}" for j in range(k)], event_recording=e[:, 0],
                            event_onset=e[:, 1], event_offset=e[:, 2], event_label=e[:, 3])


@given(valid_recordings())
def test_the_per_frame_views_agree_with_the_events(r):
    labels, index = r.frame_labels(), r.event_index()
    assert ((labels == -1) == ~r.valid).all()
    assert ((index >= 0) == (labels > 0)).all()
    assert (labels[index >= 0] == r.event_label[index[index >= 0]]).all()
    assert r.background_frames().tolist() == (labels == 0).sum(axis=1).tolist()
    assert np.all(np.diff(r.event_recording * 1000 + r.event_onset) > 0)
    for rows in ([r.n_recordings - 1], list(range(r.n_recordings))[::-1]):
        s = r.subset(rows)
        assert np.array_equal(s.frame_labels(), r.frame_labels()[rows][:, : s.max_length])


def test_it_pickles_and_stays_read_only():
    r = FramedRecordings(**_arrays())
    back = pickle.loads(pickle.dumps(r))
    assert back == r and not back.X.flags.writeable and not back.event_onset.flags.writeable


# -- files --------------------------------------------------------------------------------------

def test_save_and_load_round_trip(tmp_path):
    r = FramedRecordings(**_arrays())
    p = save_recordings(tmp_path / "sub" / "r.npz", r)
    back = load_recordings(p)
    assert back == r and back.path == str(p)
    with np.load(p, allow_pickle=False) as z:
        assert set(z.files) == set(KEYS) | {"format"} and str(z["format"]) == FORMAT
    assert [f.name for f in (tmp_path / "sub").iterdir()] == ["r.npz"]
    assert open_recordings(p) == r


def test_a_file_written_with_numpy_alone_loads(tmp_path):
    a = {k: np.asarray(v) for k, v in _arrays().items()}
    np.savez(tmp_path / "lab.npz", **a)
    assert load_recordings(tmp_path / "lab.npz") == FramedRecordings(**_arrays())


def test_errors_in_a_file_name_the_file_and_the_event(tmp_path):
    a = {k: np.asarray(v) for k, v in _arrays(event_offset=[9, 3, 2]).items()}
    np.savez(tmp_path / "bad.npz", **a)
    with pytest.raises(RecordingsError) as info:
        load_recordings(tmp_path / "bad.npz")
    assert str(info.value).startswith(f"{tmp_path / 'bad.npz'}: event 0: lies outside")
    assert info.value.path == str(tmp_path / "bad.npz")


def test_bad_files(tmp_path):
    a = {k: np.asarray(v) for k, v in _arrays().items()}
    with pytest.raises(RecordingsError, match="does not exist"):
        load_recordings(tmp_path / "none.npz")
    np.savez(tmp_path / "miss.npz", **{k: v for k, v in a.items() if k != "event_label"})
    with pytest.raises(RecordingsError, match="key 'event_label': missing"):
        load_recordings(tmp_path / "miss.npz")
    np.savez(tmp_path / "obj.npz", **{**a, "recording": np.array(["r0", "r1"], dtype=object)})
    with pytest.raises(RecordingsError, match="key 'recording': holds Python objects"):
        load_recordings(tmp_path / "obj.npz")
    np.save(tmp_path / "one.npy", a["X"])
    with pytest.raises(RecordingsError, match="single .npy"):
        load_recordings(tmp_path / "one.npy")
    (tmp_path / "text.npz").write_text("hello")
    with pytest.raises(RecordingsError, match="not a readable .npz"):
        load_recordings(tmp_path / "text.npz")
    np.savez(tmp_path / "fmt.npz", **a, format=np.asarray("earlyturn.segments/1"))
    with pytest.raises(RecordingsError, match="key 'format'"):
        load_recordings(tmp_path / "fmt.npz")
    good = tmp_path / "good.npz"
    np.savez(good, **a)
    raw = good.read_bytes()
    (tmp_path / "cut.npz").write_bytes(raw[: len(raw) // 2])
    with pytest.raises(RecordingsError, match="cut.npz"):
        load_recordings(tmp_path / "cut.npz")
    with pytest.raises(RecordingsError, match="already framed"):
        open_recordings(good, rate=10.0)
    with pytest.raises(RecordingsError, match="dataset directory .* or a recordings .npz"):
        open_recordings(tmp_path / "nothing")


def test_a_header_that_declares_more_than_is_stored_is_refused(tmp_path):
    a = {k: np.asarray(v) for k, v in _arrays().items()}
    p = tmp_path / "big.npz"
    np.savez(p, **a)
    with zipfile.ZipFile(p) as z:
        members = {n: z.read(n) for n in z.namelist()}
    members["X.npy"] = members["X.npy"].replace(b"'shape': (2, 8, 2)", b"'shape': (9, 8, 2)")
    with zipfile.ZipFile(p, "w") as z:
        for n, b in members.items():
            z.writestr(n, b)
    with pytest.raises(RecordingsError, match="key 'X': declares shape \\(9, 8, 2\\)"):
        load_recordings(p)


def test_a_failed_write_leaves_the_old_file_and_no_temporary(tmp_path, monkeypatch):
    p = tmp_path / "r.npz"
    old = FramedRecordings(**_arrays())
    old.save(p)
    before = p.read_bytes()

    def full(fh, **arrays):
        fh.write(b"PK\x03\x04 partial")
        raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr(np, "savez_compressed", full)
    with pytest.raises(OSError, match="No space"):
        FramedRecordings(**_arrays(frame_rate=5.0)).save(p)
    assert p.read_bytes() == before and os.listdir(tmp_path) == ["r.npz"]


# -- from a dataset directory -----------------------------------------------------------------

@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    root = tmp_path_factory.mktemp("rec") / "sim"
    return simulate(root, subjects=2, trials=2, seed=4,
                    params=SimulatorParams(trial_min_s=30.0, trial_max_s=40.0))


@pytest.fixture(scope="module")
def framed(dataset):
    return recordings_from_dataset(dataset)


def test_a_dataset_becomes_recordings_framed_like_the_segmenter(dataset, framed):
    ds = open_dataset(dataset)
    assert framed.recording.tolist() == [f"{e.subject}_run-{e.run}" for e in ds]
    assert framed.subject.tolist() == [e.subject for e in ds]
    assert framed.frame_rate == 20.0 and framed.classes.tolist() == ["operating", "requesting"]
    assert framed.path == os.fspath(dataset)
    for r, e in enumerate(ds):
        al = align(read_recording(e.path))
        assert framed.lengths[r] == al.frames.shape[0]
        assert np.array_equal(framed.frames(r), al.frames, equal_nan=True)
        assert framed.channels.tolist() == list(al.channels)
        req = al.events.select("requesting")
        a, b = event_frames(req, 20.0)
        mine = framed.event_recording == r
        assert framed.event_onset[mine].tolist() == a.tolist()
        assert framed.event_offset[mine].tolist() == np.minimum(b, al.frames.shape[0]).tolist()
        assert ((framed.frame_labels()[r, : al.frames.shape[0]] == 1) == (al.labels == 1)).all()


def test_event_segments_equal_the_segmenters_requesting_segments(dataset, framed):
    ds = open_dataset(dataset)
    items = [(e.subject, e.run, align(read_recording(e.path))) for e in ds]
    ref = segment_arrays(items)
    seg = cut_segments(framed, n_background=0)
    req = ref["y"] == 1
    assert seg.n_segments == int(req.sum())
    assert seg.lengths.tolist() == ref["lengths"][req].tolist()
    assert np.array_equal(seg.X, ref["X"][req][:, : seg.max_length], equal_nan=True)
    assert seg.subject.tolist() == ref["subject"][req].tolist()
    assert seg.trial.tolist() == (ref["trial"][req] - 1).tolist()   # rank, 0-based; runs from 1


def test_labels_by_instrument_and_other_rates(dataset, framed):
    by = open_recordings(dataset, label_by="instrument", rate=10.0)
    assert by.classes[0] == "operating" and by.n_classes > 2 and by.frame_rate == 10.0
    assert by.n_events == framed.n_events and abs(by.max_length - framed.max_length / 2) <= 1
    assert np.abs(by.event_onset - framed.event_onset / 2).max() <= 1
    ds = open_dataset(dataset)
    for r, e in enumerate(ds):
        req = read_recording(e.path).events.select("requesting")
        names = [by.classes[j] for j in by.event_label[by.event_recording == r]]
        assert names == list(req.instrument)
    with pytest.raises(RecordingsError, match="label_by: must be one of"):
        recordings_from_dataset(dataset, label_by="colour")
    with pytest.raises(RecordingsError, match="rate: must be a positive"):
        recordings_from_dataset(dataset, rate=-1.0)


def test_a_dataset_round_trips_through_a_file(framed, tmp_path):
    p = framed.save(tmp_path / "ds.npz")
    assert load_recordings(p) == framed


# -- training segments --------------------------------------------------------------------------

@pytest.fixture(scope="module")
def toy():
    return toy_recordings(subjects=3, per_subject=2, missing=0.02, seed=3)


def test_cut_segments_events_and_background(toy):
    seg, rows, starts = cut_segments(toy, seed=1, return_origin=True)
    assert isinstance(seg, Segments)
    assert seg.n_segments == 2 * toy.n_events
    assert np.bincount(seg.y).tolist()[0] == toy.n_events
    labels, filled = toy.frame_labels(), toy.filled()
    pool = set(toy.event_lengths.tolist())
    for i in range(seg.n_segments):
        L = int(seg.lengths[i])
        span = labels[rows[i], starts[i]: starts[i] + L]
        assert span.size == L
        assert np.array_equal(seg.X[i, :L], filled[rows[i], starts[i]: starts[i] + L])
        if seg.y[i] == 0:
            assert (span == 0).all() and L in pool and seg.instrument[i] == ""
        else:
            assert (span == seg.y[i]).all() and seg.instrument[i] == toy.classes[seg.y[i]]
        assert seg.subject[i] == toy.subject[rows[i]]
    assert seg.frame_rate == toy.frame_rate and seg.channels.tolist() == toy.channels.tolist()
    assert np.all(np.diff(rows) >= 0)


def test_cut_segments_is_seeded(toy):
    a = cut_segments(toy, seed=5)
    assert a == cut_segments(toy, seed=5)
    assert a != cut_segments(toy, seed=6)
    assert cut_segments(toy, seed=np.random.default_rng(5)) == a


def test_cut_segments_counts_and_lengths(toy):
    assert cut_segments(toy, n_background=0).n_segments == toy.n_events
    assert (cut_segments(toy, background_ratio=2.5).y == 0).sum() == round(2.5 * toy.n_events)
    seg = cut_segments(toy, n_background=7, background_lengths=[10])
    assert (seg.lengths[seg.y == 0] == 10).all()
    with pytest.raises(RecordingsError, match="no stretch of background is as long"):
        cut_segments(toy, background_lengths=[10**6])
    with pytest.raises(RecordingsError, match="background_ratio"):
        cut_segments(toy, background_ratio=-1)
    with pytest.raises(RecordingsError, match="n_background"):
        cut_segments(toy, n_background=1.5)


def test_recordings_without_events_give_background_only(toy):
    none = FramedRecordings(**{**toy.arrays(), "event_recording": [], "event_onset": [],
                               "event_offset": [], "event_label": []})
    with pytest.raises(RecordingsError, match="no events to draw background lengths from"):
        cut_segments(none, n_background=3)
    with pytest.raises(RecordingsError, match="nothing to cut"):
        cut_segments(none)
    seg = cut_segments(none, n_background=4, background_lengths=[20, 30])
    assert seg.y.tolist() == [0] * 4 and set(seg.lengths.tolist()) <= {20, 30}


# -- the toy generator --------------------------------------------------------------------------

def test_toy_recordings_are_deterministic_and_carry_events_on_their_channels():
    a = toy_recordings(seed=2)
    assert a == toy_recordings(seed=2) and a != toy_recordings(seed=3)
    lab = a.frame_labels()
    for label in (1, 2):
        ch = label - 1
        inside = np.nanmean(a.X[..., ch][lab == label])
        outside = np.nanmean(a.X[..., ch][lab == 0])
        assert inside - outside > 0.5
    assert not np.isnan(a.X[a.valid]).any()
    b = toy_recordings(seed=2, missing=0.1)
    assert np.isnan(b.X[b.valid]).any() and np.array_equal(b.lengths, a.lengths)
