"""Fold runners: joblib (in process, loky processes, threads) and Dask give the same results."""

from __future__ import annotations

import functools
import json
import operator

import numpy as np
import pytest

from predictors.evaluation import NearestCentroid, cross_validate
from predictors.parallel import run_folds
from tests.predictors.test_evaluation import synthetic

distributed = pytest.importorskip("distributed")


def _square_plus(shared, item):
    return item * item + shared["offset"]


@pytest.fixture(scope="module")
def cluster():
    """A two-worker cluster on the loopback interface only, closed cleanly afterwards."""
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=False,
                                  protocol="tcp", host="127.0.0.1",
                                  dashboard_address=None) as c:
        yield c


def test_run_folds_in_process_keeps_order():
    assert run_folds(operator.neg, [3, 1, 2]) == [-3, -1, -2]
    assert run_folds(_square_plus, range(4), shared={"offset": 1}) == [1, 2, 5, 10]


@pytest.mark.parametrize("prefer", ["processes", "threads"])
def test_run_folds_joblib_parallel_equals_serial(prefer):
    items = list(range(7))
    serial = run_folds(_square_plus, items, shared={"offset": 3})
    assert run_folds(_square_plus, items, n_jobs=2, prefer=prefer, shared={"offset": 3}) == serial


@pytest.mark.parametrize("n_jobs, prefer", [(1, "processes"), (2, "processes"), (2, "threads")])
def test_run_folds_streams_results_and_progress_in_item_order(n_jobs, prefer):
    seen, ticks = [], []
    got = run_folds(_square_plus, range(5), n_jobs=n_jobs, prefer=prefer, shared={"offset": 1},
                    on_result=lambda i, r: seen.append((i, r)),
                    progress=lambda d, t: ticks.append((d, t, len(seen))))
    assert got == [1, 2, 5, 10, 17] and seen == list(enumerate(got))
    assert ticks == [(d, 5, d) for d in range(1, 6)]  # each result is handed out first


def test_run_folds_progress_bar_can_be_transient(capsys):
    assert run_folds(abs, [-1, -2], progress=True, label="aligning", transient=True) == [1, 2]
    assert run_folds(abs, [], progress=True) == []


def test_run_folds_dask_equals_joblib(cluster):
    items = list(range(9))
    expected = run_folds(_square_plus, items, shared={"offset": 2})
    ticks = []
    seen = []
    got = run_folds(_square_plus, items, backend="dask", scheduler=cluster.scheduler_address,
                    shared={"offset": 2}, progress=lambda d, t: ticks.append(d),
                    on_result=lambda i, r: seen.append(i))
    assert got == expected and ticks == list(range(1, 10)) and seen == list(range(9))
    with distributed.Client(cluster.scheduler_address, set_as_default=False) as client:
        assert run_folds(operator.neg, [1, 2], backend="dask", scheduler=client) == [-1, -2]
        # The caller's client stays open.
        assert client.status == "running"


def test_cross_validate_identical_on_every_backend(cluster):
    seg = synthetic(n_subjects=3, per_class=3)
    model = functools.partial(NearestCentroid, channels=["s0.c0"])
    serial = cross_validate(model, seg).to_dict()
    loky = cross_validate(model, seg, n_jobs=2).to_dict()
    dask = cross_validate(model, seg, backend="dask", scheduler=cluster.scheduler_address
                          ).to_dict()
    assert json.dumps(serial, sort_keys=True) == json.dumps(loky, sort_keys=True)
    assert json.dumps(serial, sort_keys=True) == json.dumps(dask, sort_keys=True)


def test_run_folds_argument_errors():
    with pytest.raises(ValueError, match=r"'backend' parameter of run_folds must be one of \['joblib', 'dask'\]; got 'ray'"):
        run_folds(abs, [1], backend="ray")
    with pytest.raises(ValueError, match="'scheduler' parameter of run_folds is for backend='dask'"):
        run_folds(abs, [1], scheduler="tcp://127.0.0.1:1")
    with pytest.raises(ValueError, match="'prefer' parameter"):
        run_folds(abs, [1], prefer="gpus")
    with pytest.raises(TypeError, match="'progress' parameter of run_folds"):
        run_folds(abs, [1], progress="yes")
    with pytest.raises(ValueError, match="'scheduler' parameter of run_folds must be an address"):
        run_folds(abs, [1], backend="dask", scheduler=42)


def test_dask_without_a_scheduler_is_a_clear_error():
    with pytest.raises(ValueError, match="backend='dask' needs a scheduler"):
        run_folds(abs, [1], backend="dask")


def test_errors_in_a_fold_reach_the_caller(cluster):
    with pytest.raises(TypeError):
        run_folds(abs, ["x"], backend="dask", scheduler=cluster.scheduler_address)
    with pytest.raises(TypeError):
        run_folds(abs, ["x", "y"], n_jobs=2)


@pytest.mark.slow
def test_cross_validate_on_a_process_cluster():
    seg = synthetic(n_subjects=3, per_class=3)
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                                  host="127.0.0.1", dashboard_address=None) as c:
        got = cross_validate(NearestCentroid, seg, backend="dask", scheduler=c.scheduler_address)
    np.testing.assert_array_equal(got.predictions(len(seg)),
                                  cross_validate(NearestCentroid, seg).predictions(len(seg)))


def test_progress_without_a_terminal_writes_plain_lines_at_most_every_few_seconds(capsys, monkeypatch):
    # pytest's captured stderr is not a terminal: a rich bar would print nothing until the end
    import predictors.parallel as par

    assert run_folds(abs, [-1, -2, -3], progress=True, label="folds") == [1, 2, 3]
    assert "folds:" not in capsys.readouterr().err          # a short run stays silent
    monkeypatch.setattr(par, "_PLAIN_EVERY", 0.0)
    assert run_folds(abs, [-1, -2, -3], progress=True, label="folds") == [1, 2, 3]
    lines = [ln for ln in capsys.readouterr().err.splitlines() if ln.startswith("folds:")]
    assert [ln.split(" done")[0] for ln in lines] == ["folds: 1/3", "folds: 2/3", "folds: 3/3"]
    assert lines[-1].split("(")[1].startswith("100 %")
