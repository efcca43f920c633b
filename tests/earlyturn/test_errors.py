"""One error base per package, and the command line's exit status 2 for every user error.

Every exception class defined in a module of ``earlyturn`` subclasses
``earlyturn.errors.EarlyturnError`` and every one defined in ``predictors``
subclasses ``predictors.exceptions.PredictorError`` (both ``ValueError``,
and the predictors' no longer ``evidence.EvidenceError``). The packages are
walked module by module, so a new error class cannot miss its base.
"""

from __future__ import annotations

import importlib
import pkgutil
import warnings

import pytest
import typer
from typer.testing import CliRunner

import earlyturn
import predictors
from earlyturn.errors import USER_ERRORS, EarlyturnError
from evidence import EvidenceError
from predictors.exceptions import PredictorError

# modules not to import: importing it runs the command line
SKIP = {"earlyturn.__main__"}


def _error_classes(package) -> dict[str, type]:
    found = {}
    for info in pkgutil.walk_packages(package.__path__, package.__name__ + "."):
        if info.name in SKIP:
            continue
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", DeprecationWarning)   # should a deprecated alias warn on import
            mod = importlib.import_module(info.name)
        for obj in vars(mod).values():
            if (isinstance(obj, type) and issubclass(obj, BaseException) and not issubclass(obj, Warning)
                    and obj.__module__ == mod.__name__):
                found[f"{obj.__module__}.{obj.__qualname__}"] = obj
    return found


APPLICATION = _error_classes(earlyturn)
PREDICTORS = _error_classes(predictors)


def test_the_walk_finds_the_errors_it_must():
    named = {"ReplayError", "ConfigError", "DataError", "StackError", "LiveError", "ExperimentError",
             "XDFError", "RecordingError", "EventsError", "DatasetError", "EarlyturnError"}
    assert named <= {c.__name__ for c in APPLICATION.values()}
    named = {"EvaluationError", "StatsInputError", "ModelFileError", "EKNNError", "PrefixStatsError",
             "PrefixStatsFileError", "InvalidSegmentsError", "PredictorError"}
    assert named <= {c.__name__ for c in PREDICTORS.values()}


@pytest.mark.parametrize("name", sorted(APPLICATION))
def test_every_application_error_subclasses_earlyturn_error(name):
    cls = APPLICATION[name]
    assert issubclass(cls, EarlyturnError), f"{name} derives from {[b.__name__ for b in cls.__mro__]}"
    assert issubclass(cls, ValueError)


@pytest.mark.parametrize("name", sorted(PREDICTORS))
def test_every_predictors_error_subclasses_predictor_error(name):
    cls = PREDICTORS[name]
    assert issubclass(cls, PredictorError), f"{name} derives from {[b.__name__ for b in cls.__mro__]}"
    assert issubclass(cls, ValueError) and not issubclass(cls, EvidenceError)


def test_the_bases_are_separate():
    assert not issubclass(PredictorError, EarlyturnError) and not issubclass(EarlyturnError, PredictorError)
    assert not issubclass(PredictorError, EvidenceError) and not issubclass(EarlyturnError, EvidenceError)
    assert set(USER_ERRORS) == {EarlyturnError, PredictorError}


def _errors():
    from earlyturn.configs import ConfigError
    from earlyturn.data import DataError
    from earlyturn.data._errors import XDFError
    from earlyturn.live import LiveError
    from earlyturn.models import ExperimentError
    from earlyturn.replay import ReplayError
    from earlyturn.stack import StackError
    from predictors.lstm import ModelFileError
    from predictors.segments import InvalidSegmentsError

    return [EarlyturnError("the base: what was wrong"), ConfigError("a config: what was wrong"),
            DataError("rec.xdf", "stream 'myo'", "what was wrong"), XDFError("rec.xdf", "chunk 3", "truncated"),
            ExperimentError("an experiment: what was wrong"), StackError("the stack: what was wrong"),
            ReplayError("a replay: what was wrong"), LiveError("live: what was wrong"),
            ModelFileError("m/lstm.pt", "what was wrong"),
            InvalidSegmentsError("what was wrong", file="s.npz", key="X")]


@pytest.fixture
def raising_session(monkeypatch):
    """``earlyturn live`` whose session raises the error set on it (nothing else runs)."""
    import earlyturn.live

    box = {}

    def session(*args, **kwargs):
        raise box["error"]

    monkeypatch.setattr(earlyturn.live, "LiveSession", session)
    return box


@pytest.mark.parametrize("error", _errors(), ids=lambda e: type(e).__name__)
def test_the_cli_turns_every_user_error_into_exit_status_2(raising_session, error, tmp_path):
    from earlyturn.cli import app

    raising_session["error"] = error
    res = CliRunner().invoke(app, ["live", "--models", str(tmp_path)])
    assert res.exit_code == 2, (res.exit_code, res.output, res.exception)
    assert isinstance(res.exception, SystemExit) and "Traceback" not in res.output
    lines = [ln for ln in res.output.splitlines() if ln.strip()]
    assert lines == [f"error: {' '.join(str(error).split())}"], res.output


def test_a_verb_that_catches_nothing_still_exits_2():
    from earlyturn.cli import exit_2_on_user_errors

    sub = typer.Typer()

    @sub.command()
    def fail(path: str = typer.Option("x.npz", help="A file.")) -> None:
        """A verb whose errors escape."""
        raise EarlyturnError(f"{path}: key 'X':\n  expected (N, L, C), got (3,)")

    @sub.command()
    def crash() -> None:
        raise RuntimeError("a bug, not the user's error")

    exit_2_on_user_errors(sub)
    exit_2_on_user_errors(sub)   # idempotent
    res = CliRunner().invoke(sub, ["fail", "--path", "s.npz"])
    assert res.exit_code == 2 and res.output.strip() == "error: s.npz: key 'X': expected (N, L, C), got (3,)"
    res = CliRunner().invoke(sub, ["crash"])
    assert res.exit_code == 1 and isinstance(res.exception, RuntimeError)   # a bug keeps its traceback
