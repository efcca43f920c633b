"""Fuzzing the model directories: ``load_fusion_model`` and ``earlyturn replay --models DIR``.

A model directory (``manifest.json``, ``<sensor>/pipeline.json``,
``<sensor>/lstm/lstm.json`` + ``lstm.pt``) is built here without training:
feature pipelines fitted on a dozen random segments and LSTMs with random
weights of the right shapes. Each file is then damaged (missing, truncated,
garbled, wrong keys or types), and loading must give a ``ValueError``
subclass (``ExperimentError``, ``ModelFileError``) that names the file; the
CLI exits with status 2 and one ``error:`` line, and writes nothing.
"""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, strategies as st
from typer.testing import CliRunner

from tests.fuzz.test_fuzz_inputs import FUZZ, Raw, files_under, run_fails
from tests.fuzz.test_fuzz_recordings import write_rec

SENSORS = ("myo", "kinect")


def build_models(directory: Path, seed: int = 0) -> Path:
    """A saved fusion_paper model of two sensors, with random (untrained) LSTM weights."""
    from evidence import Frame

    from earlyturn.configs import get_config
    from earlyturn.data.channels import CHANNELS
    from earlyturn.experiments import FusionModel
    from predictors.features import FeaturePipeline
    from predictors.lstm import LSTMSource, _expected_shapes

    rng = np.random.default_rng(seed)
    model = FusionModel(get_config("fusion_paper"))
    frame = Frame(["operating", "requesting"])
    model.frame_, model.sensors_, model.pipelines_, model.sources_ = frame, list(SENSORS), {}, {}
    for s in SENSORS:
        chans = [c for c in CHANNELS if c.startswith(s + ".")][:3]
        X = rng.normal(size=(12, 10, 3))
        pipe = FeaturePipeline("te_2", sample_fraction=0.5).fit(X, np.full(12, 10),
                                                                 np.arange(12) % 2, chans)
        k = len(pipe.selected_)
        src = LSTMSource(s, frame, hidden_size=2)
        src.n_features_in_ = k
        src._set_weights({n: rng.normal(size=sh).astype(np.float32)
                          for n, sh in _expected_shapes(k, 2, 2).items()},
                         reliability=1.0, temperature=1.0)
        model.pipelines_[s], model.sources_[s] = pipe, src
    model.expected_length_, model.frame_rate_, model.info_ = 30.0, 20.0, {}
    return model.save(directory)


@pytest.fixture(scope="module")
def models(tmp_path_factory) -> Path:
    return build_models(tmp_path_factory.mktemp("models") / "fusion")


@pytest.fixture(scope="module")
def recording(tmp_path_factory) -> Path:
    return write_rec(tmp_path_factory.mktemp("rec") / "sub-01_run-1_recording.xdf")


@pytest.fixture(scope="module")
def cli():
    from earlyturn.cli import app

    return app


def copy_models(models: Path, tmp: Path) -> Path:
    return Path(shutil.copytree(models, tmp / "m"))


def check_load_fails(directory: Path, name: str) -> Exception:
    from earlyturn.experiments import load_fusion_model

    with pytest.raises(ValueError) as info:
        load_fusion_model(directory)
    msg = str(info.value)
    assert name in msg and "\n" not in msg, msg
    return info.value


def test_a_valid_model_directory_replays(cli, models, recording, tmp_path):
    from earlyturn.experiments import load_fusion_model

    assert load_fusion_model(models).sensors_ == list(SENSORS)
    res = CliRunner().invoke(
        cli, ["replay", str(recording), "--models", str(models), "--out", str(tmp_path / "o"),
              "--dropout", "myo:intervals=1-2"])
    assert res.exit_code == 0, res.output
    assert files_under(tmp_path / "o") == ["sub-01_run-1_recording_belief.csv",
                                          "sub-01_run-1_recording_belief.png"]


# ------------------------------------------------------------------------ the manifest

def _manifest(models: Path) -> dict:
    return json.loads((models / "manifest.json").read_text())


_MANIFEST_EDITS = {
    "not JSON": lambda m: "{format: 1",
    "not UTF-8": lambda m: b'{"format": "\xff"}',
    "a list": lambda m: [m],
    "a string": lambda m: "earlyturn.models/1",
    "null": lambda m: None,
    "wrong format": lambda m: {**m, "format": "earlyturn.models/2"},
    "no format": lambda m: {k: v for k, v in m.items() if k != "format"},
    "no config": lambda m: {k: v for k, v in m.items() if k != "config"},
    "no frame": lambda m: {k: v for k, v in m.items() if k != "frame"},
    "no sensors": lambda m: {k: v for k, v in m.items() if k != "sensors"},
    "config a list": lambda m: {**m, "config": [1, 2]},
    "config unknown key": lambda m: {**m, "config": {**m["config"], "colour": "red"}},
    "config bad kind": lambda m: {**m, "config": {**m["config"], "kind": "oracle"}},
    "config bad lstm": lambda m: {**m, "config": {**m["config"], "lstm": {"size": 3}}},
    "frame a number": lambda m: {**m, "frame": 3},
    "frame empty": lambda m: {**m, "frame": []},
    "frame duplicates": lambda m: {**m, "frame": ["a", "a"]},
    "sensors a string": lambda m: {**m, "sensors": "myo"},
    "sensors unknown": lambda m: {**m, "sensors": ["myo", "eeg"]},
    "sensors numbers": lambda m: {**m, "sensors": [1, 2]},
    "expected_length text": lambda m: {**m, "expected_length": "long"},
    "expected_length negative": lambda m: {**m, "expected_length": -4},
    "expected_length huge": lambda m: {**m, "expected_length": 1e300},
    "frame_rate text": lambda m: {**m, "frame_rate": "fast"},
    "frame_rate negative": lambda m: {**m, "frame_rate": -20},
}


def _write_manifest(d: Path, value) -> None:
    path = d / "manifest.json"
    if isinstance(value, bytes):
        path.write_bytes(value)
    elif isinstance(value, str) and value.startswith("{"):
        path.write_text(value)
    else:
        path.write_text(json.dumps(value))


@pytest.mark.parametrize("case", list(_MANIFEST_EDITS))
def test_a_damaged_manifest_is_a_clear_error(models, tmp_path, case):
    d = copy_models(models, tmp_path)
    _write_manifest(d, _MANIFEST_EDITS[case](_manifest(models)))
    check_load_fails(d, "eeg" if case == "sensors unknown" else "manifest.json")


@FUZZ
@given(data=st.data())
def test_random_manifest_values_load_or_are_clear_errors(models, tmp_path_factory, data):
    from earlyturn.experiments import load_fusion_model

    m = _manifest(models)
    key = data.draw(st.sampled_from(sorted(m)), label="key")
    m[key] = data.draw(st.none() | st.booleans() | st.integers(-5, 10**12) | st.floats()
                       | st.text(max_size=4) | st.lists(st.text(max_size=3), max_size=3)
                       | st.just({}), label="value")
    d = copy_models(models, tmp_path_factory.mktemp("rnd"))
    (d / "manifest.json").write_text(json.dumps(m))
    try:
        load_fusion_model(d)
    except ValueError as exc:
        assert str(d) in str(exc) and "\n" not in str(exc), str(exc)


# --------------------------------------------------------------------- the model files

def _damage(d: Path, case: str) -> str:
    """Damage one file of a copied model directory; return the name the error must give."""
    pipe, cfg, pt = d / "myo" / "pipeline.json", d / "myo" / "lstm" / "lstm.json", \
        d / "myo" / "lstm" / "lstm.pt"
    if case == "no pipeline":
        pipe.unlink()
        return "pipeline.json"
    if case == "pipeline not JSON":
        pipe.write_text("{")
        return "pipeline.json"
    if case == "pipeline not UTF-8":
        pipe.write_bytes(b"\xff\xfe{}")
        return "pipeline.json"
    if case == "pipeline wrong format":
        pipe.write_text(json.dumps({**json.loads(pipe.read_text()), "format": "x"}))
        return "pipeline.json"
    if case == "pipeline missing key":
        p = json.loads(pipe.read_text())
        del p["standardizer"]
        pipe.write_text(json.dumps(p))
        return "pipeline.json"
    if case == "pipeline inconsistent":
        p = json.loads(pipe.read_text())
        p["used"] = [0, 99]
        pipe.write_text(json.dumps(p))
        return "pipeline.json"
    if case == "no lstm config":
        cfg.unlink()
        return "lstm.json"
    if case == "lstm config garbled":
        cfg.write_text("[]")
        return "lstm.json"
    if case == "no weights":
        pt.unlink()
        return "lstm.pt"
    if case == "empty weights":
        pt.write_bytes(b"")
        return "lstm.pt"
    if case == "weights not torch":
        pt.write_bytes(b"PK\x03\x04 not a torch file")
        return "lstm.pt"
    if case == "no sensor directory":
        shutil.rmtree(d / "myo")
        return "myo"
    raise AssertionError(case)


_FILE_CASES = ["no pipeline", "pipeline not JSON", "pipeline not UTF-8", "pipeline wrong format",
               "pipeline missing key", "pipeline inconsistent", "no lstm config",
               "lstm config garbled", "no weights", "empty weights", "weights not torch",
               "no sensor directory"]


@pytest.mark.parametrize("case", _FILE_CASES)
def test_a_damaged_model_file_is_a_clear_error(models, tmp_path, case):
    d = copy_models(models, tmp_path)
    check_load_fails(d, _damage(d, case))


@pytest.fixture(scope="module")
def weights(models) -> Raw:
    return Raw((models / "myo" / "lstm" / "lstm.pt").read_bytes())


@FUZZ
@given(data=st.data())
def test_any_truncation_of_the_weights_is_a_model_file_error(models, tmp_path_factory, weights,
                                                             data):
    from predictors.lstm import ModelFileError

    from earlyturn.experiments import load_fusion_model

    cut = data.draw(st.integers(0, len(weights) - 1), label="cut")
    d = copy_models(models, tmp_path_factory.mktemp("cut"))
    (d / "myo" / "lstm" / "lstm.pt").write_bytes(weights[:cut])
    with pytest.raises(ModelFileError, match="lstm.pt"):
        load_fusion_model(d)


@FUZZ
@given(data=st.data())
def test_corrupt_weight_bytes_load_or_are_model_file_errors(models, tmp_path_factory, weights,
                                                            data):
    from predictors.lstm import ModelFileError

    from earlyturn.experiments import load_fusion_model

    raw = bytearray(weights)
    for _ in range(data.draw(st.integers(1, 6), label="n")):
        raw[data.draw(st.integers(0, len(raw) - 1), label="pos")] = \
            data.draw(st.integers(0, 255), label="byte")
    d = copy_models(models, tmp_path_factory.mktemp("flip"))
    (d / "myo" / "lstm" / "lstm.pt").write_bytes(bytes(raw))
    try:
        model = load_fusion_model(d)
    except ModelFileError as exc:
        assert "lstm.pt" in str(exc)
    else:  # a harmless byte: the weights are still finite and of the right shapes
        assert all(np.isfinite(w).all() for w in model.sources_["myo"]._weights.values())


# ------------------------------------------------------------------------- the CLI door

@pytest.mark.parametrize("case", ["no manifest", "a list", "no config", "expected_length huge",
                                  "expected_length negative", "sensors unknown"]
                         + _FILE_CASES)
def test_replay_with_a_damaged_model_exits_2_and_writes_nothing(cli, models, recording,
                                                                tmp_path, case):
    d = copy_models(models, tmp_path)
    if case == "no manifest":
        (d / "manifest.json").unlink()
        name = "manifest.json"
    elif case in _MANIFEST_EDITS:
        _write_manifest(d, _MANIFEST_EDITS[case](_manifest(models)))
        name = "eeg" if case == "sensors unknown" else "manifest.json"
    else:
        name = _damage(d, case)
    out = tmp_path / "out"
    run_fails(cli, ["replay", recording, "--models", d, "--out", out], name)
    assert files_under(out) == []


@pytest.mark.parametrize("args, name", [
    (["--dropout", "myo:permanent@1e400"], "myo:permanent@1e400"),
    (["--dropout", "eeg:permanent@1"], "eeg"),
    (["--dropout", "myo:intervals=5-1"], "myo:intervals=5-1"),
    (["--dropout", "myo:bursts:rate=3"], "myo:bursts:rate=3"),
    (["--dropout", "nonsense"], "nonsense"),
    (["--seed", "x"], "--seed"),
])
def test_replay_bad_options_exit_2(cli, models, recording, tmp_path, args, name):
    out = tmp_path / "out"
    run_fails(cli, ["replay", recording, "--models", models, "--out", out, *args], name)
    assert files_under(out) == []


def test_replay_bad_paths_exit_2(cli, models, recording, tmp_path):
    out = tmp_path / "out"
    run_fails(cli, ["replay", tmp_path / "absent.xdf", "--models", models, "--out", out],
              "absent.xdf")
    run_fails(cli, ["replay", recording, "--models", tmp_path / "nomodels", "--out", out],
              "nomodels")
    (tmp_path / "noise_recording.xdf").write_bytes(b"noise")
    run_fails(cli, ["replay", tmp_path / "noise_recording.xdf", "--models", models, "--out",
                    out], "noise_recording.xdf")
    assert files_under(out) == []
    (tmp_path / "taken").write_text("keep")
    run_fails(cli, ["replay", recording, "--models", models, "--out", tmp_path / "taken"],
              "taken")
    assert (tmp_path / "taken").read_text() == "keep"
