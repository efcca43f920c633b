"""Fuzzing the doors: malformed segments files, TOML configurations and CLI arguments.

Every door of the application must answer bad input with its documented
exception (or, from the ``earlyturn`` command, exit status 2 and one line
``error: ...``) that names the file and the item, never a traceback or a
numpy/zip/pickle error of its own, and must leave no partial output behind.

Malformations are drawn by hypothesis where there is a space to search (byte
truncation points, byte corruptions, dtypes and shapes of each key, removed
keys, positions of NaN/inf/padding values); the rest are parametrised.
Recordings, events tables and datasets are in ``test_fuzz_recordings.py``,
model directories in ``test_fuzz_models.py``. Nothing here trains a model: the
CLI cases fail before training, and the no-training fixture makes sure.
"""

from __future__ import annotations

import io
import zipfile
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings, strategies as st
from typer.testing import CliRunner

from predictors.segments import KEYS, InvalidSegmentsError, Segments

FUZZ = settings(max_examples=30, deadline=None,
                suppress_health_check=[HealthCheck.function_scoped_fixture,
                                       HealthCheck.too_slow])


# ------------------------------------------------------------------------------- helpers

def good_arrays(n: int = 8, l_max: int = 12, seed: int = 0) -> dict[str, np.ndarray]:
    """A valid segments file's arrays: 2 subjects x 2 classes, sensors myo and kinect."""
    rng = np.random.default_rng(seed)
    lengths = rng.integers(10, l_max + 1, size=n)
    lengths[0] = l_max
    chans = ["myo.emg_1", "myo.emg_2", "kinect.audio", "kinect.lean_x"]
    X = np.full((n, l_max, len(chans)), np.nan, dtype=np.float32)
    for i, L in enumerate(lengths):
        X[i, :L] = rng.normal(size=(L, len(chans)))
    y = np.arange(n) % 2
    return dict(X=X, lengths=lengths.astype(np.int64), y=y.astype(np.int64),
                subject=np.array(["s1", "s2"] * (n // 2))[np.argsort(np.arange(n) % 2 == 0,
                                                                     kind="stable")],
                trial=np.zeros(n, np.int64), instrument=np.where(y == 1, "scalpel", ""),
                channels=np.array(chans), sensors=np.array(["myo", "myo", "kinect", "kinect"]),
                frame_rate=np.asarray(20.0))


def write_npz(path: Path, compress: bool = False, **arrays) -> Path:
    """Write arrays as an .npz exactly as given (object arrays pickled, as numpy does)."""
    with open(path, "wb") as fh:
        (np.savez_compressed if compress else np.savez)(fh, **arrays)
    return path


def check_load_fails(path: Path, key: str | None = None) -> InvalidSegmentsError:
    """Segments.load(path) raises InvalidSegmentsError naming the file (and the key)."""
    with pytest.raises(InvalidSegmentsError) as info:
        Segments.load(path)
    msg = str(info.value)
    assert str(path) in msg, msg
    assert "\n" not in msg, msg
    if key is not None:
        assert info.value.key == key and f"key {key!r}" in msg, msg
    return info.value


def load_or_clear_error(path: Path) -> Segments | None:
    """Either the file loads, or the error is InvalidSegmentsError naming the file."""
    try:
        return Segments.load(path)
    except InvalidSegmentsError as exc:
        assert str(path) in str(exc) and "\n" not in str(exc), str(exc)
        return None


class Raw(bytes):
    """Bytes with a short repr, so that hypothesis reports stay readable."""

    def __repr__(self) -> str:
        return f"<{len(self)} bytes>"


@pytest.fixture(scope="module")
def good_file(tmp_path_factory) -> Path:
    return Segments(**good_arrays()).save(tmp_path_factory.mktemp("good") / "good.npz")


@pytest.fixture(scope="module")
def good_bytes(good_file) -> bytes:
    return Raw(good_file.read_bytes())


@pytest.fixture(scope="module")
def good_plain_bytes(tmp_path_factory) -> bytes:
    path = tmp_path_factory.mktemp("plain") / "plain.npz"
    return Raw(Segments(**good_arrays()).save(path, compress=False).read_bytes())


# ------------------------------------------------------------------ segments: the bytes

@FUZZ
@given(data=st.data(), compressed=st.booleans())
def test_any_truncation_of_a_segments_file_is_a_clear_error(tmp_path, good_bytes,
                                                            good_plain_bytes, data, compressed):
    raw = good_bytes if compressed else good_plain_bytes
    cut = data.draw(st.integers(0, len(raw) - 1), label="cut")
    path = tmp_path / f"cut{cut}.npz"
    path.write_bytes(raw[:cut])
    check_load_fails(path)


@FUZZ
@given(data=st.data(), compressed=st.booleans())
def test_corrupt_bytes_anywhere_load_or_give_a_clear_error(tmp_path, good_bytes,
                                                           good_plain_bytes, data, compressed):
    raw = bytearray(good_bytes if compressed else good_plain_bytes)
    n = data.draw(st.integers(1, 8), label="n_bytes")
    for _ in range(n):
        pos = data.draw(st.integers(0, len(raw) - 1), label="pos")
        raw[pos] = data.draw(st.integers(0, 255), label="byte")
    path = tmp_path / "corrupt.npz"
    path.write_bytes(bytes(raw))
    seg = load_or_clear_error(path)
    if seg is not None:  # a harmless byte (a zip timestamp): the content is still valid
        assert isinstance(seg, Segments)


@FUZZ
@given(raw=st.binary(max_size=300))
def test_arbitrary_bytes_are_not_a_segments_file(tmp_path, raw):
    path = tmp_path / "noise.npz"
    path.write_bytes(raw)
    check_load_fails(path)


def test_a_single_npy_and_a_zip_of_other_files_are_refused(tmp_path):
    npy = tmp_path / "one.npz"
    with open(npy, "wb") as fh:
        np.save(fh, np.zeros(3))
    assert "single .npy" in str(check_load_fails(npy))
    z = tmp_path / "other.npz"
    with zipfile.ZipFile(z, "w") as zf:
        zf.writestr("readme.txt", "hello")
    assert "missing keys" in str(check_load_fails(z, "X"))
    d = tmp_path / "adir.npz"
    d.mkdir()
    check_load_fails(d)
    with pytest.raises(FileNotFoundError, match="absent.npz"):
        Segments.load(tmp_path / "absent.npz")


def test_a_huge_declared_array_is_refused_without_allocating_it(tmp_path):
    # a header that claims 8 TB of X but carries a few bytes: numpy would allocate the
    # declared array before reading (MemoryError); the loader checks sizes first
    arrays = good_arrays()
    path = tmp_path / "huge.npz"
    with zipfile.ZipFile(path, "w") as zf:
        for key, value in arrays.items():
            if key == "X":
                buf = io.BytesIO()
                np.lib.format.write_array_header_1_0(
                    buf, {"descr": "<f4", "fortran_order": False,
                          "shape": (10**6, 10**6, 2)})
                zf.writestr("X.npy", buf.getvalue() + b"\0" * 64)
            else:
                buf = io.BytesIO()
                np.save(buf, value)
                zf.writestr(f"{key}.npy", buf.getvalue())
    err = check_load_fails(path, "X")
    assert "declares" in str(err)


def test_object_arrays_are_never_unpickled(tmp_path):
    marker = tmp_path / "pwned"

    class Evil:
        def __reduce__(self):
            return (Path.touch, (marker,))

    for key in ("subject", "X", "channels"):
        arrays = good_arrays()
        arrays[key] = np.array([Evil()] * len(arrays[key]), dtype=object)
        path = write_npz(tmp_path / f"obj_{key}.npz", **arrays)
        err = check_load_fails(path, key)
        assert "pickle" in str(err)
        assert not marker.exists()


# ------------------------------------------------------------------ segments: the arrays

_DTYPES = ["bool", "int8", "uint8", "int64", "uint64", "float16", "float32", "float64",
           "complex64", "<U3", "S3", "datetime64[s]", "timedelta64[s]"]


@st.composite
def bad_array(draw, n: int) -> np.ndarray:
    """An array of a random dtype and a random, often wrong, shape."""
    dtype = np.dtype(draw(st.sampled_from(_DTYPES)))
    shape = draw(st.sampled_from([(), (0,), (1,), (n - 1,), (n,), (n + 1,), (n, 1), (n, 2, 3),
                                  (2, 3), (n, 12, 4), (n, 12), (1, 1, 1), (n, 0, 4),
                                  (n, 12, 0)]))
    size = int(np.prod(shape))
    kind = dtype.kind
    if kind in "US":
        vals = draw(st.lists(st.sampled_from(["", "a", "myo", "s1", "nan"]), min_size=size,
                             max_size=size))
    elif kind == "b":
        vals = draw(st.lists(st.booleans(), min_size=size, max_size=size))
    elif kind in "iumM":
        info = np.iinfo(np.int8 if kind in "mM" else dtype)
        vals = draw(st.lists(st.integers(int(info.min), int(info.max)), min_size=size,
                             max_size=size))
    else:
        vals = draw(st.lists(st.floats(allow_nan=True, allow_infinity=True, width=16)
                             | st.sampled_from([0.0, 1.0, 1e30, -1e38, 3e38]),
                             min_size=size, max_size=size))
    with np.errstate(all="ignore"):
        return np.array(vals, dtype=dtype).reshape(shape)


@FUZZ
@given(data=st.data())
def test_any_key_with_a_random_dtype_or_shape_loads_or_is_named(tmp_path, data):
    arrays = good_arrays()
    n = len(arrays["y"])
    keys = data.draw(st.lists(st.sampled_from(KEYS), min_size=1, max_size=3, unique=True),
                     label="keys")
    for key in keys:
        arrays[key] = data.draw(bad_array(n), label=key)
    path = write_npz(tmp_path / "bad.npz", **arrays)
    try:
        seg = Segments.load(path)
    except InvalidSegmentsError as exc:
        assert str(path) in str(exc) and exc.key in KEYS, str(exc)
        assert "\n" not in str(exc)
    else:  # a dtype the format converts (int8 trial, float16 X, ...): the checks held
        assert seg.X.shape[0] == len(seg.lengths) == len(seg.y)
        assert np.isfinite(seg.X[seg.valid]).all() and np.isnan(seg.X[~seg.valid]).all()


@FUZZ
@given(data=st.data(), value=st.sampled_from([np.nan, np.inf, -np.inf, 1e39, -1e300]))
def test_non_finite_or_out_of_float32_values_in_the_valid_part(tmp_path, data, value):
    arrays = good_arrays()
    X = arrays["X"].astype(np.float64)
    i = data.draw(st.integers(0, len(X) - 1), label="segment")
    t = data.draw(st.integers(0, int(arrays["lengths"][i]) - 1), label="frame")
    c = data.draw(st.integers(0, X.shape[2] - 1), label="channel")
    X[i, t, c] = value
    arrays["X"] = X
    err = check_load_fails(write_npz(tmp_path / "nonfinite.npz", **arrays), "X")
    assert f"segment {i}" in str(err) or "every frame" in str(err)


@FUZZ
@given(data=st.data(), value=st.sampled_from([0.0, 1.0, -7.5, np.inf]))
def test_padding_that_is_not_nan(tmp_path, data, value):
    arrays = good_arrays()
    short = np.flatnonzero(arrays["lengths"] < arrays["X"].shape[1])
    i = int(data.draw(st.sampled_from(short.tolist()), label="segment"))
    t = data.draw(st.integers(int(arrays["lengths"][i]), arrays["X"].shape[1] - 1), label="t")
    arrays["X"][i, t, data.draw(st.integers(0, 3), label="channel")] = value
    err = check_load_fails(write_npz(tmp_path / "pad.npz", **arrays), "X")
    assert f"segment {i}" in str(err) and "padding" in str(err)


@pytest.mark.parametrize("key, values", [
    ("lengths", [0, -1, 13, 2**31, 2**63 - 1, -2**63, 1e300, -1e300, 0.5, np.nan, np.inf]),
    ("y", [-1, -2**63, 0.5, 1e300, np.nan, -np.inf]),
])
@FUZZ
@given(data=st.data())
def test_lengths_and_labels_out_of_range_or_not_integers(tmp_path, data, key, values):
    value = data.draw(st.sampled_from(values), label="value")
    arrays = good_arrays()
    a = arrays[key].astype(np.float64 if isinstance(value, float) else np.int64)
    i = data.draw(st.integers(0, len(a) - 1), label="segment")
    a[i] = value
    arrays[key] = a
    err = check_load_fails(write_npz(tmp_path / f"{key}.npz", **arrays), key)
    assert f"{i}" in str(err)


@pytest.mark.parametrize("lengths", [np.array([2**64 - 1] * 8, dtype=np.uint64),
                                     np.array([2**63] * 8, dtype=np.uint64)])
def test_lengths_beyond_int64(tmp_path, lengths):
    arrays = good_arrays()
    arrays["lengths"] = lengths
    check_load_fails(write_npz(tmp_path / "len.npz", **arrays), "lengths")


@FUZZ
@given(removed=st.lists(st.sampled_from(KEYS), min_size=1, unique=True))
def test_missing_keys_are_named(tmp_path, removed):
    arrays = {k: v for k, v in good_arrays().items() if k not in removed}
    err = check_load_fails(write_npz(tmp_path / "missing.npz", **arrays),
                           next(k for k in KEYS if k in removed))
    assert "missing keys" in str(err)


@pytest.mark.parametrize("value", [np.asarray("other/1"), np.asarray(3), np.zeros(2)])
def test_a_wrong_format_key(tmp_path, value):
    path = write_npz(tmp_path / "fmt.npz", **good_arrays(), format=value)
    check_load_fails(path, "format")


@pytest.mark.parametrize("key, value", [
    ("frame_rate", np.asarray(0.0)), ("frame_rate", np.asarray(-20.0)),
    ("frame_rate", np.asarray(np.inf)), ("frame_rate", np.asarray(np.nan)),
    ("frame_rate", np.asarray("fast")), ("frame_rate", np.zeros(2)),
    ("frame_rate", np.zeros(0)), ("channels", np.array(["a", "a", "b", "c"])),
    ("channels", np.array(["a", "", "b", "c"])), ("sensors", np.array(["", "m", "m", "k"])),
    ("subject", np.arange(8.0)), ("instrument", np.zeros(8, bool)),
])
def test_bad_bookkeeping_keys(tmp_path, key, value):
    arrays = good_arrays()
    arrays[key] = value
    check_load_fails(write_npz(tmp_path / "keys.npz", **arrays), key)


def test_empty_arrays(tmp_path):
    arrays = good_arrays()
    for k in ("X", "lengths", "y", "subject", "trial", "instrument"):
        arrays[k] = arrays[k][:0]
    empty = Segments.load(write_npz(tmp_path / "empty.npz", **arrays))  # a valid, empty set
    assert len(empty) == 0
    arrays = good_arrays()
    arrays["X"] = arrays["X"][:, :, :0]
    check_load_fails(write_npz(tmp_path / "nochan.npz", **arrays), "X")
    arrays = good_arrays()
    arrays["X"] = arrays["X"][:, :0]
    check_load_fails(write_npz(tmp_path / "noframes.npz", **arrays), "X")


# ----------------------------------------------------------------------- the CLI: helpers

@pytest.fixture(scope="module")
def cli():
    from earlyturn.cli import app

    return app


def files_under(path: Path) -> list[str]:
    """Every file (not directory) under ``path``; [] when it does not exist."""
    if not path.exists():
        return []
    return sorted(str(p.relative_to(path)) for p in path.rglob("*") if not p.is_dir())


def run_fails(app, args: list[str], *names: str) -> str:
    """Invoke the CLI: exit 2, no traceback, one ``error:`` line that names ``names``."""
    res = CliRunner().invoke(app, [str(a) for a in args])
    out = res.output
    assert res.exit_code == 2, (res.exit_code, out, res.exception)
    assert isinstance(res.exception, SystemExit), repr(res.exception)
    assert "Traceback" not in out, out
    lines = [ln for ln in out.strip().splitlines() if ln.strip()]
    if lines and lines[-1].startswith(("Try '", "Error")) or "Usage:" in out:
        # click's own usage errors (an option's type or range): exit 2 and the option named
        body = " ".join(out.split())
    else:
        assert len(lines) == 1 and lines[0].startswith("error: "), out
        body = lines[0]
    for name in names:
        assert str(name) in body, (name, out)
    return body


# -------------------------------------------------- the CLI: evaluate --segments FILE

def _bad_segment_files(tmp: Path) -> dict[str, tuple[Path, str]]:
    """name -> (file, what the message must name besides the file)."""
    out: dict[str, tuple[Path, str]] = {}
    good = Segments(**good_arrays()).save(tmp / "good.npz")
    raw = good.read_bytes()
    (tmp / "truncated.npz").write_bytes(raw[: len(raw) // 3])
    out["truncated"] = (tmp / "truncated.npz", "not a readable")
    (tmp / "notzip.npz").write_bytes(b"hello, this is not a zip")
    out["not a zip"] = (tmp / "notzip.npz", "not a readable")
    arrays = good_arrays()
    arrays["X"][1, 0, 2] = np.nan
    out["nan in segment"] = (write_npz(tmp / "nan.npz", **arrays), "'X'")
    arrays = good_arrays()
    del arrays["lengths"]
    out["missing key"] = (write_npz(tmp / "nolengths.npz", **arrays), "'lengths'")
    arrays = good_arrays()
    arrays["subject"] = np.array(["s1"] * 8)
    out["one subject"] = (write_npz(tmp / "onesubject.npz", **arrays), "two groups")
    arrays = good_arrays()
    arrays["y"] = np.where(arrays["y"] == 1, 10**9, 0)
    out["huge label"] = (write_npz(tmp / "hugelabel.npz", **arrays), "'y'")
    arrays = good_arrays()
    arrays["y"] = np.where(arrays["y"] == 1, 2, 0)
    out["label gap"] = (write_npz(tmp / "labelgap.npz", **arrays), "'y'")
    arrays = good_arrays()
    for k in ("X", "lengths", "y", "subject", "trial", "instrument"):
        arrays[k] = arrays[k][:0]
    out["empty"] = (write_npz(tmp / "empty.npz", **arrays), "empty")
    arrays = good_arrays()
    arrays["subject"] = np.array([object()] * 8, dtype=object)
    out["object array"] = (write_npz(tmp / "object.npz", **arrays), "pickle")
    arrays = good_arrays()
    arrays["lengths"] = np.full(8, 3)
    out["short segments"] = (write_npz(tmp / "short.npz", **arrays), "'X'")
    (tmp / "adir.npz").mkdir()
    out["a directory"] = (tmp / "adir.npz", "adir.npz")
    out["absent"] = (tmp / "absent.npz", "absent.npz")
    return out


_SEGMENT_CASES = ["truncated", "not a zip", "nan in segment", "missing key", "one subject",
                  "huge label", "label gap", "empty", "object array", "short segments",
                  "a directory", "absent"]


@pytest.mark.parametrize("case", _SEGMENT_CASES)
def test_evaluate_refuses_a_bad_segments_file_before_training_and_writes_nothing(
        cli, no_training, tmp_path, case):
    path, what = _bad_segment_files(tmp_path)[case]
    out = tmp_path / "out"
    run_fails(cli, ["evaluate", "--segments", path, "--out", out, "--jobs", "1", "--preset",
                    "test", "--configs", "lstm,dtw"], path.name, what)
    assert files_under(out) == []


@pytest.mark.parametrize("case", ["huge label", "label gap"])
def test_labels_beyond_the_classes_present_are_refused_by_the_evaluation(tmp_path, case):
    from predictors.evaluation import EvaluationError, validate_for_evaluation

    from predictors.segments import InvalidSegmentsError

    path, _ = _bad_segment_files(tmp_path)[case]
    if case == "huge label":
        # beyond the 64 classes a frame can hold, the file itself is refused, before any
        # per-class work (naming 10**9 classes would need gigabytes)
        with pytest.raises(InvalidSegmentsError, match=r"'y'.*0\.\.K-1 with K <= 64"):
            Segments.load(path)
        return
    with pytest.raises(EvaluationError, match=r"'y'.*0\.\.K-1"):
        validate_for_evaluation(Segments.load(path))


# ------------------------------------------------------------------ TOML configurations

_BAD_TOML = {
    "not toml": "this is = = not toml\n",
    "unclosed table": "[evaluation\nconfigs = ['lstm']\n",
    "binary": b"\xff\xfe\x00[evaluation]\n",
    "unknown table": "[evaluaton]\nconfigs = ['lstm']\n",
    "unknown key": "[evaluation]\nconfig = ['lstm']\n",
    "unknown fusion key": "[fusion]\nsoruces = ['myo']\n",
    "unknown training key": "[training]\nepochs = 3\n",
    "evaluation not a table": "evaluation = 3\n",
    "training not a table": "training = 'fast'\n",
    "config table not a table": "lstm = [1, 2]\n",
    "configs not a list": "[evaluation]\nconfigs = 'lstm'\n",
    "configs empty": "[evaluation]\nconfigs = []\n",
    "configs unknown": "[evaluation]\nconfigs = ['lstm', 'fusoin']\n",
    "configs nested": "[evaluation]\nconfigs = [['lstm']]\n",
    "taus not numbers": "[evaluation]\ntaus = ['a', 'b']\n",
    "taus a string": "[evaluation]\ntaus = '0.5'\n",
    "taus out of range": "[evaluation]\ntaus = [0.0, 0.5]\n",
    "taus above one": "[evaluation]\ntaus = [0.5, 1.5]\n",
    "taus decreasing": "[evaluation]\ntaus = [0.5, 0.2]\n",
    "taus nan": "[evaluation]\ntaus = [nan]\n",
    "preset unknown": "[evaluation]\npreset = 'quick'\n",
    "preset a number": "[evaluation]\npreset = 3\n",
    "seed a string": "[evaluation]\nseed = 'abc'\n",
    "seed a float": "[evaluation]\nseed = 1.5\n",
    "seed a table": "[evaluation]\nseed = {a = 1}\n",
    "hidden_size a string": "[training]\nhidden_size = 'x'\n",
    "hidden_size zero": "[training]\nhidden_size = 0\n",
    "max_epochs a float": "[training]\nmax_epochs = 2.5\n",
    "lr a string": "[training]\nlr = 'fast'\n",
    "lr negative": "[training]\nlr = -0.1\n",
    "patience negative": "[training]\npatience = -1\n",
    "val_fraction above one": "[training]\nval_fraction = 1.5\n",
    "batch_size a bool": "[training]\nbatch_size = true\n",
    "feature_set unknown": "[lstm]\nfeature_set = 'te10'\n",
    "feature_set a number": "[lstm]\nfeature_set = 10\n",
    "normalization unknown": "[lstm]\nnormalization = 'none'\n",
    "rule unknown": "[fusion_paper]\nrule = 'majority'\n",
    "sources a string": "[fusion_paper]\nsources = 'myo'\n",
    "sources empty": "[fusion_paper]\nsources = []\n",
    "sources numbers": "[fusion_paper]\nsources = [1, 2]\n",
    "context not a table": "[fusion_paper]\ncontext = 3\n",
    "context unknown key": "[fusion_paper]\ncontext = { enabld = true }\n",
    "context a a string": "[fusion_paper]\ncontext = { a = 'x' }\n",
    "context enabled a string": "[fusion_paper]\ncontext = { enabled = 'yes' }\n",
    "context length unknown": "[fusion_paper]\ncontext = { length = 'guess' }\n",
    "prev discount a string": "[fusion_paper]\nprev = { discount = 'x' }\n",
    "prev discount out of range": "[fusion_paper]\nprev = { discount = 2.0 }\n",
    "stack candidates unknown": "[fusion]\nstack = { candidates = ['oracle'] }\n",
    "stack val_fraction a string": "[fusion]\nstack = { val_fraction = 'x' }\n",
    "stack val_fraction out of range": "[fusion]\nstack = { val_fraction = 1.0 }\n",
    "dtw mode unknown": "[dtw]\nmode = 'closed'\n",
    "dtw max_candidates negative": "[dtw]\nmax_candidates = -5\n",
    "dtw window a string": "[dtw]\nwindow = 'wide'\n",
    "dtw key in lstm": "[lstm]\nmode = 'paper'\n",
}


def _write_toml(tmp: Path, text: str | bytes) -> Path:
    path = tmp / "config.toml"
    path.write_bytes(text if isinstance(text, bytes) else text.encode())
    return path


@pytest.mark.parametrize("case", list(_BAD_TOML))
def test_load_config_refuses_a_bad_toml_file_naming_it(tmp_path, case):
    from earlyturn.configs import ConfigError, load_config

    path = _write_toml(tmp_path, _BAD_TOML[case])
    with pytest.raises(ConfigError) as info:
        load_config(path)
    assert str(path) in str(info.value), str(info.value)


def test_load_config_missing_file_and_directory(tmp_path):
    from earlyturn.configs import ConfigError, load_config

    for path in (tmp_path / "absent.toml", tmp_path):
        with pytest.raises(ConfigError, match=str(path)):
            load_config(path)


@pytest.mark.parametrize("case", ["not toml", "binary", "unknown table", "seed a string",
                                  "lr a string", "prev discount a string", "sources a string",
                                  "context not a table", "evaluation not a table"])
def test_evaluate_with_a_bad_config_exits_2_before_reading_the_segments(cli, no_training,
                                                                         tmp_path, case):
    path = _write_toml(tmp_path, _BAD_TOML[case])
    out = tmp_path / "out"
    run_fails(cli, ["evaluate", "--segments", tmp_path / "absent.npz", "--out", out,
                    "--config", path], "config.toml")
    assert not out.exists()


_TOML_VALUES = (st.integers(-2**63, 2**63 - 1) | st.floats() | st.booleans()
                | st.text(max_size=5) | st.lists(st.integers(-3, 3), max_size=3)
                | st.just({"a": 1}))
_TOML_SLOTS = [("evaluation", "configs"), ("evaluation", "taus"), ("evaluation", "preset"),
               ("evaluation", "seed"), ("training", "hidden_size"), ("training", "lr"),
               ("training", "max_epochs"), ("training", "patience"),
               ("training", "val_fraction"), ("training", "batch_size"),
               ("training", "threads"), ("fusion_paper", "sources"),
               ("fusion_paper", "feature_set"), ("fusion_paper", "rule"),
               ("fusion_paper", "context"), ("fusion_paper", "prev"), ("fusion", "stack"),
               ("dtw", "mode"), ("dtw", "window"), ("dtw", "max_candidates"),
               ("lstm", "normalization")]


def _toml_value(v) -> str:
    import json
    import math

    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, float):
        return "nan" if math.isnan(v) else ("inf" if v > 0 else "-inf") if math.isinf(v) \
            else repr(v)
    if isinstance(v, dict):
        return "{ " + ", ".join(f"{k} = {_toml_value(x)}" for k, x in v.items()) + " }"
    if isinstance(v, list):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    return json.dumps(v) if isinstance(v, str) else str(v)


@FUZZ
@given(slots=st.lists(st.sampled_from(_TOML_SLOTS), min_size=1, max_size=3, unique=True),
       data=st.data())
def test_any_value_in_any_key_loads_or_is_a_config_error(tmp_path, slots, data):
    """Random values in random keys: the result is valid settings or a ConfigError."""
    from earlyturn.configs import ConfigError, load_config

    tables: dict[str, list[str]] = {}
    for table, key in slots:
        tables.setdefault(table, []).append(
            f"{key} = {_toml_value(data.draw(_TOML_VALUES, label=f'{table}.{key}'))}")
    text = "".join(f"[{t}]\n" + "\n".join(lines) + "\n" for t, lines in tables.items())
    path = _write_toml(tmp_path, text)
    try:
        ev = load_config(path)
    except ConfigError as exc:
        assert str(path) in str(exc), str(exc)
        return
    for cfg in ev.configs:  # what loads is well-typed
        lstm = cfg.lstm
        for name in ("hidden_size", "max_epochs", "patience", "batch_size"):
            v = getattr(lstm, name)
            assert isinstance(v, int) and not isinstance(v, bool) and v >= 0, (name, v)
        assert isinstance(lstm.lr, (int, float)) and lstm.lr > 0
        assert 0 <= lstm.val_fraction < 1
        assert isinstance(cfg.seed, int)
        assert all(isinstance(s, str) and len(s) > 1 for s in (cfg.sources or ("ok",)))
        assert isinstance(cfg.context.enabled, bool) and isinstance(cfg.prev.enabled, bool)
        assert all(isinstance(v, (int, float)) and not isinstance(v, bool)
                   for v in (cfg.context.a, cfg.context.step, cfg.prev.discount))
        mc = cfg.dtw.max_candidates
        assert mc is None or (isinstance(mc, int) and mc >= 1)
        w = cfg.dtw.window
        assert w is None or (isinstance(w, int) and w >= 0)


# -------------------------------------------------------------------------- CLI arguments

@pytest.fixture(scope="module")
def segments_file(tmp_path_factory) -> Path:
    return Segments(**good_arrays()).save(tmp_path_factory.mktemp("cli") / "seg.npz")


@pytest.mark.parametrize("args, names", [
    (["--jobs", "0"], ["--jobs"]),
    (["--jobs", "-2"], ["--jobs"]),
    (["--jobs", "many"], ["--jobs"]),
    (["--preset", "quick"], ["preset", "'quick'"]),
    (["--preset", ""], ["preset"]),
    (["--configs", ""], ["--configs"]),
    (["--configs", ","], ["--configs"]),
    (["--configs", "lstm,fusoin"], ["--configs", "fusoin"]),
    (["--configs", "lstm,lstm"], ["lstm"]),
    (["--backend", "spark"], ["--backend"]),
    (["--scheduler", "tcp://x:1"], ["--scheduler"]),
    (["--config", "absent.toml"], ["absent.toml"]),
    (["--bogus"], ["--bogus"]),
])
def test_evaluate_bad_arguments_exit_2_and_write_nothing(cli, no_training, tmp_path,
                                                         segments_file, args, names):
    out = tmp_path / "out"
    args = [str(tmp_path / a) if a.endswith(".toml") else a for a in args]
    run_fails(cli, ["evaluate", "--segments", segments_file, "--out", out, *args], *names)
    assert files_under(out) == []


def test_evaluate_without_segments_or_out(cli, tmp_path, segments_file):
    run_fails(cli, ["evaluate", "--out", tmp_path / "o"], "--segments")
    run_fails(cli, ["evaluate", "--segments", segments_file], "--out")


def test_evaluate_to_an_out_that_is_a_file(cli, no_training, tmp_path, segments_file):
    (tmp_path / "taken").write_text("keep me")
    run_fails(cli, ["evaluate", "--segments", segments_file, "--out", tmp_path / "taken",
                    "--jobs", "1", "--configs", "lstm"], "taken")
    assert (tmp_path / "taken").read_text() == "keep me"
    run_fails(cli, ["evaluate", "--segments", segments_file, "--out",
                    tmp_path / "taken" / "sub", "--jobs", "1", "--configs", "lstm"], "taken")


@pytest.mark.parametrize("args, names", [
    (["--preset", "quick"], ["preset", "'quick'"]),
    (["--jobs", "0"], ["--jobs"]),
    (["--backend", "spark"], ["--backend"]),
])
def test_run_bad_arguments_fail_before_simulating(cli, no_training, tmp_path, monkeypatch,
                                                  args, names):
    from earlyturn.data import cache as D

    def no_data(*a, **k):
        raise AssertionError("data simulated")

    monkeypatch.setattr(D, "default_dataset", no_data)
    run_fails(cli, ["run", "--out", tmp_path / "out", *args], *names)
    assert files_under(tmp_path / "out") == []


@pytest.mark.parametrize("args, names", [
    (["--experiment", "feature_set"], ["--experiment", "feature_set"]),
    (["--segments", "absent.npz"], ["absent.npz"]),
    (["--segments", "adir"], ["adir"]),
    (["--segments", "noise.npz"], ["noise.npz"]),
    (["--jobs", "0"], ["--jobs"]),
])
def test_reproduce_bad_arguments(cli, no_training, tmp_path, args, names):
    (tmp_path / "adir").mkdir()
    (tmp_path / "noise.npz").write_bytes(b"noise")
    args = [str(tmp_path / a) if a.endswith((".npz", "adir")) else a for a in args]
    run_fails(cli, ["reproduce", "--out", tmp_path / "out", *args], *names)
    assert files_under(tmp_path / "out") == []


@pytest.mark.parametrize("args, names", [
    (["--subjects", "0"], ["--subjects"]),
    (["--trials", "-1"], ["--trials"]),
    (["--jobs", "0"], ["jobs"]),
    (["--seed", "x"], ["--seed"]),
])
def test_simulate_bad_arguments_leave_nothing(cli, tmp_path, args, names):
    run_fails(cli, ["simulate", tmp_path / "sim", *args], *names)
    assert not (tmp_path / "sim").exists()


# ----------------------------------------------------------------------- dropout SPECs

_SPEC_PARTS = st.sampled_from(["myo", "epoc", "kinect", "all", "eeg", "", ":", ";", ",", "=",
                               "-", "@", "permanent", "bursts", "intervals", "rate", "mean",
                               "0", "1", "0.5", "1e400", "nan", "inf", "-1", "10-20", "5-",
                               "rate=0.1", "mean=20", "rate=nan", "rate=2", "mean=0", " "])


@FUZZ
@given(parts=st.lists(_SPEC_PARTS, max_size=8))
def test_any_dropout_spec_parses_or_is_a_replay_error(parts):
    from evidence.dropout import DropoutSchedule
    from earlyturn.replay import ReplayError, parse_dropout

    spec = "".join(parts)
    try:
        sched = parse_dropout(spec, frame_rate=20.0, sensors=["myo", "epoc", "kinect"])
    except ReplayError as exc:
        assert "\n" not in str(exc)
        return
    assert isinstance(sched, DropoutSchedule)
    mask = sched.mask(100, ["myo", "epoc", "kinect"])
    assert mask.shape == (100, 3)


@pytest.mark.parametrize("spec", ["myo:permanent@1e400", "myo:intervals=0-inf",
                                  "myo:intervals=nan-1", "myo:intervals=0-1e400",
                                  "myo:bursts:rate=nan", "myo:bursts:rate=0.1,mean=inf",
                                  "myo:bursts:rate=1.5", "foo:permanent@1", "myo",
                                  "myo:sometimes", "myo:bursts:mean=3"])
def test_bad_dropout_specs_name_the_spec(spec):
    from earlyturn.replay import ReplayError, parse_dropout

    with pytest.raises(ReplayError) as info:
        parse_dropout(spec, frame_rate=20.0, sensors=["myo", "epoc", "kinect"])
    assert spec.split(":")[0] in str(info.value)
