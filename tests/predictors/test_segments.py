"""The segments file: validation, atomic save, pickle-free load, subsets and groups."""

from __future__ import annotations

import os
import pickle
import zipfile

import numpy as np
import pytest

from predictors.segments import FORMAT, KEYS, InvalidSegmentsError, Segments


def make_arrays(n=6, l_max=5, c=3, seed=0, subjects=("a", "a", "b", "b", "c", "c")):
    rng = np.random.default_rng(seed)
    lengths = rng.integers(1, l_max + 1, size=n)
    lengths[0] = l_max
    X = np.full((n, l_max, c), np.nan, dtype=np.float32)
    for i, L in enumerate(lengths):
        X[i, :L] = rng.normal(size=(L, c))
    y = np.arange(n) % 2
    return dict(X=X, lengths=lengths, y=y, subject=np.array(subjects[:n]),
                trial=np.arange(n) // 3, instrument=np.where(y == 1, "scalpel", ""),
                channels=np.array([f"s{j % 2}.ch{j}" for j in range(c)]),
                sensors=np.array([f"s{j % 2}" for j in range(c)]), frame_rate=20.0)


@pytest.fixture
def seg():
    return Segments(**make_arrays())


def test_fields_are_converted_and_read_only(seg):
    assert seg.X.dtype == np.float32
    assert seg.lengths.dtype == np.int64 and seg.y.dtype == np.int64
    assert seg.subject.dtype.kind == "U" and seg.channels.dtype.kind == "U"
    for key in KEYS[:-1]:
        with pytest.raises(ValueError, match="read-only"):
            getattr(seg, key)[...] = getattr(seg, key)[...]
    with pytest.raises(AttributeError):
        seg.frame_rate = 10.0  # type: ignore[misc]


def test_constructor_copies_its_inputs():
    arrays = make_arrays()
    seg = Segments(**arrays)
    arrays["X"][0, 0, 0] = 123.0
    arrays["lengths"][1] = 99
    assert seg.X[0, 0, 0] != 123.0 and seg.lengths[1] != 99


def test_integer_subjects_are_kept_as_integers():
    seg = Segments(**{**make_arrays(), "subject": [1, 1, 2, 2, 3, 3]})
    assert seg.subject.dtype == np.int64
    assert list(seg.groups("subject")) == [1, 2, 3]


@pytest.mark.parametrize("compress", [True, False])
def test_save_load_round_trip_without_pickle(tmp_path, seg, compress):
    path = seg.save(tmp_path / "seg.npz", compress=compress)
    with np.load(path, allow_pickle=False) as data:
        assert set(data.files) == set(KEYS) | {"format"}
        assert str(data["format"]) == FORMAT
        assert all(data[k].dtype.kind != "O" for k in data.files)
    back = Segments.load(path)
    assert back == seg
    assert back.X.dtype == np.float32 and not back.X.flags.writeable
    assert os.listdir(tmp_path) == ["seg.npz"]  # no temporary left behind


def test_save_is_atomic_when_writing_fails(tmp_path, seg, monkeypatch):
    target = tmp_path / "seg.npz"
    seg.save(target)
    before = target.read_bytes()

    def broken(fh, **arrays):
        fh.write(b"partial")
        raise OSError("disk full")

    monkeypatch.setattr(np, "savez_compressed", broken)
    with pytest.raises(OSError, match="disk full"):
        seg.save(target)
    assert target.read_bytes() == before
    assert os.listdir(tmp_path) == ["seg.npz"]


def test_save_does_not_append_suffix(tmp_path, seg):
    path = seg.save(tmp_path / "sub" / "data.segments")
    assert path.exists() and path.name == "data.segments"
    assert Segments.load(path) == seg


def test_equality_detects_differences(seg):
    other = make_arrays()
    other["y"] = 1 - other["y"]
    assert Segments(**other) != seg
    assert Segments(**make_arrays()) == seg


def test_pickle_round_trip_stays_read_only(seg):
    back = pickle.loads(pickle.dumps(seg))
    assert back == seg
    with pytest.raises(ValueError, match="read-only"):
        back.X[0, 0, 0] = 1.0


# -- bad input ---------------------------------------------------------------------


@pytest.mark.parametrize("key, value, message", [
    ("X", np.zeros((6, 5)), r"key 'X': must have shape \(N, L_max, C\); got an array of shape \(6, 5\)"),
    ("X", np.zeros((6, 0, 3)), r"key 'X': must have L_max >= 1 and C >= 1"),
    ("X", np.full((6, 5, 3), "a"), r"key 'X': must hold floats; got dtype <U1"),
    ("lengths", [5, 1, 1, 1, 1], r"key 'lengths': must have shape \(6,\); got an array of shape \(5,\)"),
    ("lengths", [5, 1, 1, 1, 1, 0], r"key 'lengths': must lie in \[1, L_max=5\]; got 0 for segment 5"),
    ("lengths", [5, 1, 1, 1, 1, 6], r"key 'lengths': must lie in \[1, L_max=5\]; got 6 for segment 5"),
    ("lengths", [5, 1, 1, 1, 1, 1.5], r"key 'lengths': must hold integers; got 1.5 at index 5"),
    ("y", [0, 1, 0, 1, 0, -1], r"key 'y': must be class labels 0..K-1; got -1 for segment 5"),
    ("y", [0.0, 1, 0, 1, 0, 0.5], r"key 'y': must hold integers; got 0.5 at index 5"),
    ("y", [True, False] * 3, r"key 'y': must hold integers; got dtype bool"),
    ("subject", [0.5] * 6, r"key 'subject': must hold strings or integers"),
    ("trial", ["x"] * 6, r"key 'trial': must hold integers; got dtype <U1"),
    ("instrument", [1] * 6, r"key 'instrument': must hold strings \(a unicode array\); got dtype int64"),
    ("channels", ["a", "b"], r"key 'channels': must have shape \(3,\)"),
    ("channels", ["a", "a", "b"], r"key 'channels': names must be unique; got duplicates \['a'\]"),
    ("channels", ["a", "", "b"], r"key 'channels': names must be non-empty; got '' at index 1"),
    ("sensors", ["a", "", "b"], r"key 'sensors': names must be non-empty"),
    ("frame_rate", 0.0, r"key 'frame_rate': must be a positive, finite number; got 0.0"),
    ("frame_rate", [20.0, 30.0], r"key 'frame_rate': must be one positive number"),
])
def test_bad_arrays_name_the_key(key, value, message):
    arrays = make_arrays()
    arrays[key] = value
    with pytest.raises(InvalidSegmentsError, match=message) as info:
        Segments(**arrays)
    assert info.value.key == key and info.value.file is None
    assert isinstance(info.value, ValueError)


def test_nan_inside_a_segment_names_segment_frame_and_channel():
    arrays = make_arrays()
    arrays["X"][2, 0, 1] = np.nan
    with pytest.raises(InvalidSegmentsError,
                       match=r"key 'X': must be finite .* segment 2 at frame 0, channel 's1.ch1'"):
        Segments(**arrays)
    arrays = make_arrays()
    arrays["X"][3, 0, 0] = np.inf
    with pytest.raises(InvalidSegmentsError, match="got inf in segment 3"):
        Segments(**arrays)


def test_values_in_the_padding_are_rejected():
    arrays = make_arrays()
    i = int(np.flatnonzero(arrays["lengths"] < 5)[0])
    arrays["X"][i, 4] = 0.0
    with pytest.raises(InvalidSegmentsError, match=rf"must be NaN after .* segment {i} .* frame 4"):
        Segments(**arrays)


def _write_npz(path, **arrays):
    with open(path, "wb") as fh:
        np.savez(fh, **arrays)
    return path


def test_load_missing_key_names_file_and_key(tmp_path):
    arrays = make_arrays()
    del arrays["sensors"]
    arrays["sensor"] = np.array(["x"] * 3)
    path = _write_npz(tmp_path / "bad.npz", **arrays)
    with pytest.raises(InvalidSegmentsError) as info:
        Segments.load(path)
    msg = str(info.value)
    assert f"segments file {str(path)!r}" in msg
    assert "key 'sensors'" in msg and "missing keys ['sensors']" in msg
    assert "unexpected keys present: ['sensor']" in msg
    assert info.value.file == str(path) and info.value.key == "sensors"


def test_load_mis_shaped_key_names_file_and_key(tmp_path):
    arrays = make_arrays()
    arrays["y"] = arrays["y"][:3]
    path = _write_npz(tmp_path / "bad.npz", **arrays)
    with pytest.raises(InvalidSegmentsError,
                       match=r"segments file '.*bad.npz': key 'y': must have shape \(6,\)"):
        Segments.load(path)


def test_load_nan_channel_names_file_and_channel(tmp_path):
    arrays = make_arrays()
    arrays["X"][:, :, 2] = np.nan
    path = _write_npz(tmp_path / "nan.npz", **arrays)
    with pytest.raises(InvalidSegmentsError, match=r"nan.npz': key 'X': .*channels \['s0.ch2'\] non-finite \(NaN\) in every frame"):
        Segments.load(path)


def test_load_refuses_object_arrays(tmp_path):
    arrays = make_arrays()
    arrays["subject"] = np.array(["a", "a", "b", "b", "c", "c"], dtype=object)
    path = _write_npz(tmp_path / "obj.npz", **arrays)
    with pytest.raises(InvalidSegmentsError, match=r"key 'subject': cannot be read without pickle"):
        Segments.load(path)


def test_load_truncated_and_corrupt_files(tmp_path, seg):
    good = seg.save(tmp_path / "good.npz").read_bytes()
    truncated = tmp_path / "truncated.npz"
    truncated.write_bytes(good[: len(good) // 2])
    with pytest.raises(InvalidSegmentsError, match=r"truncated.npz': is not a readable .npz"):
        Segments.load(truncated)
    garbage = tmp_path / "garbage.npz"
    garbage.write_bytes(b"this is not a zip file at all")
    with pytest.raises(InvalidSegmentsError, match=r"garbage.npz': is not a readable .npz"):
        Segments.load(garbage)
    single = tmp_path / "single.npy"
    np.save(single, np.zeros(3))
    with pytest.raises(InvalidSegmentsError, match="got a single .npy array"):
        Segments.load(single)
    with pytest.raises(FileNotFoundError, match="does not exist"):
        Segments.load(tmp_path / "absent.npz")


def test_load_rejects_a_foreign_format_tag(tmp_path):
    path = _write_npz(tmp_path / "f.npz", **make_arrays(), format=np.asarray("other/2"))
    with pytest.raises(InvalidSegmentsError, match="key 'format'"):
        Segments.load(path)


def test_a_zip_that_is_not_numpy(tmp_path):
    path = tmp_path / "zip.npz"
    with zipfile.ZipFile(path, "w") as zf:
        zf.writestr("X.npy", b"not an npy header")
    with pytest.raises(InvalidSegmentsError, match="zip.npz'"):
        Segments.load(path)


# -- views -------------------------------------------------------------------------


def test_subset_keeps_rows_and_trims_padding(seg):
    idx = np.flatnonzero(seg.lengths < seg.max_length)
    sub = seg.subset(idx)
    assert sub.max_length == int(seg.lengths[idx].max())
    np.testing.assert_array_equal(sub.y, seg.y[idx])
    np.testing.assert_array_equal(sub.X, seg.X[idx, : sub.max_length])
    mask = np.zeros(len(seg), bool)
    mask[idx] = True
    assert seg.subset(mask) == sub
    assert len(seg.subset([])) == 0


def test_subset_errors(seg):
    with pytest.raises(InvalidSegmentsError, match=r"'indices' must lie in \[0, 6\)"):
        seg.subset([0, 6])
    with pytest.raises(InvalidSegmentsError, match="boolean 'indices' must have shape"):
        seg.subset(np.ones(3, bool))
    with pytest.raises(InvalidSegmentsError, match="1-D integer or boolean"):
        seg.subset([0.5])


def test_channels_and_sensors(seg):
    assert seg.sensor_names == ("s0", "s1")
    assert seg.sensor_channels("s0") == ("s0.ch0", "s0.ch2")
    part = seg.select_channels(["s0.ch2", "s1.ch1"])
    np.testing.assert_array_equal(part.X, seg.X[:, :, [2, 1]], strict=False)
    assert part.sensors.tolist() == ["s0", "s1"]
    assert seg.select_sensor("s1").channels.tolist() == ["s1.ch1"]
    with pytest.raises(InvalidSegmentsError, match=r"'sensor' must be one of \['s0', 's1'\]; got 'x'"):
        seg.sensor_channels("x")
    with pytest.raises(InvalidSegmentsError, match=r"unknown channel names \['nope'\]"):
        seg.select_channels(["nope"])
    with pytest.raises(InvalidSegmentsError, match="must be unique"):
        seg.select_channels(["s0.ch0", "s0.ch0"])
    with pytest.raises(InvalidSegmentsError, match="at least one"):
        seg.select_channels([])


def test_groups_and_summary(seg):
    groups = seg.groups("subject")
    assert {k: v.tolist() for k, v in groups.items()} == {"a": [0, 1], "b": [2, 3], "c": [4, 5]}
    assert {k: v.tolist() for k, v in seg.groups("y").items()} == {0: [0, 2, 4], 1: [1, 3, 5]}
    with pytest.raises(InvalidSegmentsError, match="'column' must be one of"):
        seg.groups("colour")
    s = seg.summary()
    assert s["n_segments"] == 6 and s["per_class"] == {0: 3, 1: 3}
    assert s["n_subjects"] == 3 and s["n_trials"] == 4
    assert s["length_frames"]["max"] == 5.0
    assert s["length_seconds"]["max"] == pytest.approx(0.25)
    assert s["channels_per_sensor"] == {"s0": 2, "s1": 1}
    assert s["instruments"] == {"scalpel": 3}
    import json
    json.dumps(s)
    assert repr(seg).startswith("Segments(N=6, L_max=5, C=3, classes={0: 3, 1: 3}, subjects=3")


from hypothesis import given, settings  # noqa: E402
from hypothesis import strategies as st  # noqa: E402


@settings(max_examples=15)
@given(st.integers(1, 6), st.integers(1, 7), st.integers(1, 4), st.integers(0, 2**31 - 1),
       st.booleans())
def test_round_trip_property(n, l_max, c, seed, int_subjects):
    rng = np.random.default_rng(seed)
    lengths = rng.integers(1, l_max + 1, n)
    X = np.full((n, l_max, c), np.nan, dtype=np.float32)
    for i, L in enumerate(lengths):
        X[i, :L] = rng.normal(size=(L, c)).astype(np.float32)
    subject = rng.integers(0, 3, n) if int_subjects else rng.choice(["ä", "b", "sub-ç"], n)
    seg = Segments(X=X, lengths=lengths, y=rng.integers(0, 3, n), subject=subject,
                   trial=rng.integers(0, 5, n), instrument=rng.choice(["", "needle"], n),
                   channels=[f"ch{j}" for j in range(c)], sensors=rng.choice(["a", "b"], c),
                   frame_rate=float(rng.uniform(1, 100)))
    import tempfile
    with tempfile.TemporaryDirectory() as d:
        back = Segments.load(seg.save(f"{d}/s.npz"))
    assert back == seg
    assert back.subject.dtype.kind == ("i" if int_subjects else "U")
    assert back.subset(np.arange(n)[::-1]).subset(np.arange(n)[::-1]) == seg.subset(np.arange(n))
