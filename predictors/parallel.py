"""Run independent jobs (cross-validation folds) in parallel: joblib locally, Dask on a cluster.

One function, :func:`run_folds`, maps ``fn`` over ``items`` and returns the
results in the order of ``items`` whatever order they finish in, so every
backend gives the same list. It is the project's one parallel map with
progress: the folds of ``cross_validate`` and of the experiments, the trials
of the simulator, the recordings that ``segment_dataset``, ``earlyturn info``
and the robustness sets align. (The thread pools inside ``predictors.dtw``
and ``predictors.eknn`` split one numeric kernel over cores and stay there:
``docs/architecture.md``.) ``shared`` is an object every call needs (the
whole segments set, say): it is sent once — memory-mapped by joblib, scattered
(broadcast) to the workers by Dask — instead of once per item.

==========  ===================================================================
backend     where the jobs run
==========  ===================================================================
``joblib``  local processes (joblib's ``loky``) by default, or ``threading``;
            ``n_jobs=1`` runs in this process, one after the other
``dask``    a running ``dask.distributed`` scheduler: ``scheduler`` is its
            address (``'tcp://host:8786'``), a ``Client``, or None for the
            current default client
==========  ===================================================================

Dask is an optional extra (``pip install earlyturn[dask]``); it is imported
only when asked for. This module knows nothing of models or metrics.
"""

from __future__ import annotations

import sys
import warnings

from collections.abc import Callable, Sequence
from typing import Any

__all__ = ["run_folds", "BACKENDS", "Progress", "OnResult"]

#: Backends understood by :func:`run_folds`.
BACKENDS = ("joblib", "dask")

#: A progress callback: ``progress(done, total)`` after each finished job.
Progress = Callable[[int, int], None]

#: A result callback: ``on_result(index, result)`` as each result comes, in item order.
OnResult = Callable[[int, Any], None]

_NO_SHARED = object()


def _call(fn: Callable[..., Any], has_shared: bool, shared: Any, item: Any) -> Any:
    # A flag, not the sentinel: object identity does not survive pickling to a worker.
    return fn(shared, item) if has_shared else fn(item)


#: Seconds between two plain progress lines (stderr not a terminal).
_PLAIN_EVERY = 10.0


def _stderr_is_terminal() -> bool:
    try:
        return bool(sys.stderr.isatty())
    except (AttributeError, ValueError):        # replaced or closed stderr
        return False


def _plain_lines(total: int, label: str) -> Callable[[int, int], None]:
    """Plain progress lines on stderr, at most one per :data:`_PLAIN_EVERY` seconds (the last
    job's always, once any was written): a short run stays silent, a long one is seen in
    its log."""
    import time

    t0 = time.perf_counter()
    last = [t0]

    def line(done: int, _total: int) -> None:
        now = time.perf_counter()
        if now - last[0] < _PLAIN_EVERY and not (done == total and last[0] > t0):
            return
        last[0] = now
        print(f"{label}: {done}/{total} done ({100 * done / max(total, 1):.0f} %), "
              f"{(now - t0) / 60:.1f} min", file=sys.stderr, flush=True)

    return line


def _make_progress(progress: bool | Progress | None, total: int, label: str, transient: bool
                   ) -> tuple[Progress | None, Callable[[], None]]:
    """A callback and a closer; ``True`` draws a rich progress bar. When stderr is not a
    terminal (a log file, CI), where a rich bar shows only its final state, plain lines
    (:func:`_plain_lines`) come beside it."""
    if progress is None or progress is False:
        return None, lambda: None
    if callable(progress):
        return progress, lambda: None
    if progress is True:
        from rich.progress import Progress as RichProgress

        bar = RichProgress(transient=transient)
        task = bar.add_task(label, total=total)
        bar.start()
        plain = None if _stderr_is_terminal() else _plain_lines(total, label)

        def update(done: int, _total: int) -> None:
            bar.update(task, completed=done)
            if plain is not None:
                plain(done, _total)

        return update, bar.stop
    raise TypeError(f"The 'progress' parameter of run_folds must be None, a bool or a callable "
                    f"progress(done, total); got {type(progress).__name__}")


def run_folds(fn: Callable[..., Any], items: Sequence[Any], backend: str = "joblib",
              n_jobs: int | None = 1, scheduler: Any = None, *, shared: Any = _NO_SHARED,
              prefer: str = "processes", progress: bool | Progress | None = None,
              label: str = "folds", transient: bool = False,
              on_result: OnResult | None = None) -> list[Any]:
    """Apply ``fn`` to every item, in parallel, and return the results in item order.

    Parameters
    ----------
    fn : callable
        ``fn(item)``, or ``fn(shared, item)`` when ``shared`` is given. Must
        be picklable (a module-level function) for process and Dask backends.
    items : sequence
        One job per item; each item must pickle.
    backend : {'joblib', 'dask'}
        Where to run (see the module docstring).
    n_jobs : int or None
        joblib's ``n_jobs`` (``1``: in this process; ``-1``: all cores).
        Ignored by Dask, whose workers decide.
    scheduler : str or distributed.Client or None
        Dask only: the scheduler's address, a client, or None for the default
        client. Giving it with ``backend='joblib'`` is an error.
    shared : object, optional
        Passed as the first argument of every call, transferred once.
    prefer : {'processes', 'threads'}
        joblib only: ``loky`` processes (default) or threads.
    progress : bool or callable or None
        ``True`` for a rich progress bar, or ``progress(done, total)``.
    label : str
        Text of the progress bar.
    transient : bool
        Remove the progress bar when done (default: it stays on the screen).
    on_result : callable, optional
        ``on_result(index, result)`` for each result as it comes, in item
        order, before ``progress`` is told (to stream results somewhere).

    Returns
    -------
    list
        ``[fn(item) for item in items]`` (with ``shared``), in that order.

    Raises
    ------
    ValueError
        For an unknown backend or an inconsistent argument, naming it.
    ImportError
        When ``backend='dask'`` and ``dask.distributed`` is not installed.

    Examples
    --------
    >>> run_folds(abs, [-3, 1, -2])
    [3, 1, 2]
    >>> run_folds(pow, [1, 2, 3], shared=2)
    [2, 4, 8]
    >>> run_folds(abs, [-1, -2], on_result=lambda i, r: print(i, r))
    0 1
    1 2
    [1, 2]
    """
    if backend not in BACKENDS:
        raise ValueError(f"The 'backend' parameter of run_folds must be one of {list(BACKENDS)}; "
                         f"got {backend!r}")
    if prefer not in ("processes", "threads"):
        raise ValueError(f"The 'prefer' parameter of run_folds must be 'processes' or 'threads'; "
                         f"got {prefer!r}")
    if backend == "joblib" and scheduler is not None:
        raise ValueError("The 'scheduler' parameter of run_folds is for backend='dask'; got "
                         f"scheduler={scheduler!r} with backend='joblib'")
    items = list(items)
    has_shared = shared is not _NO_SHARED
    if not has_shared:
        shared = None
    ticks, close = _make_progress(progress, len(items), label, transient)
    total = len(items)

    def done(i: int, result: Any) -> None:
        if on_result is not None:
            on_result(i, result)
        if ticks is not None:
            ticks(i + 1, total)

    try:
        if backend == "joblib":
            return _run_joblib(fn, items, n_jobs, has_shared, shared, prefer, done)
        return _run_dask(fn, items, scheduler, has_shared, shared, done)
    finally:
        close()


def _run_joblib(fn: Callable[..., Any], items: list[Any], n_jobs: int | None,
                has_shared: bool, shared: Any,
                prefer: str, done: OnResult) -> list[Any]:
    if n_jobs == 1 or len(items) <= 1:
        out = []
        for i, item in enumerate(items):
            out.append(_call(fn, has_shared, shared, item))
            done(i, out[-1])
        return out
    from joblib import Parallel, delayed

    parallel = Parallel(n_jobs=n_jobs, prefer=prefer, return_as="generator")
    out = []
    with warnings.catch_warnings():
        # loky replaces a worker whose memory grew by more than 300 MB since its
        # first task (torch training does that) and warns; the task is not lost
        # and results are unchanged, so the warning would only alarm users.
        warnings.filterwarnings("ignore", message="A worker stopped while some jobs were given",
                                category=UserWarning)
        for i, result in enumerate(parallel(delayed(_call)(fn, has_shared, shared, item)
                                            for item in items)):
            out.append(result)
            done(i, result)
    return out


def _run_dask(fn: Callable[..., Any], items: list[Any], scheduler: Any, has_shared: bool,
              shared: Any, done: OnResult) -> list[Any]:
    try:
        from distributed import Client, get_client
    except ImportError as exc:  # pragma: no cover - depends on the environment
        raise ImportError("backend='dask' needs dask.distributed: pip install "
                          "'earlyturn[dask]'") from exc
    own = False
    if scheduler is None:
        try:
            client = get_client()
        except ValueError:
            raise ValueError("backend='dask' needs a scheduler: pass scheduler='tcp://host:port' "
                             "(or a distributed.Client); no default client is running") from None
    elif isinstance(scheduler, Client):
        client = scheduler
    elif isinstance(scheduler, str):
        client = Client(scheduler, set_as_default=False)
        own = True
    else:
        raise ValueError(f"The 'scheduler' parameter of run_folds must be an address string, a "
                         f"distributed.Client or None; got {type(scheduler).__name__}")
    try:
        shared_ref = client.scatter(shared, broadcast=True) if has_shared else None
        futures = [client.submit(_call, fn, has_shared, shared_ref, item, pure=False)
                   for item in items]
        results: list[Any] = []
        # Collected in item order (the progress bar advances in that order too).
        for i, future in enumerate(futures):
            results.append(future.result())
            done(i, results[-1])
        return results
    finally:
        if own:
            client.close()
