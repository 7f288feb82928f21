"""Independent runs over a local process pool or an existing Dask cluster.

Experiments (learning curves, batch evaluation) are many independent runs.
:func:`map_tasks` runs a picklable function over a list of argument tuples:
in this process (``workers=1``), on a local process pool (``workers=W``), or
on a Dask cluster when a scheduler address is given, so a lab can spread
thousands of runs over many machines. Results come back in task order.
"""

from __future__ import annotations

import multiprocessing
import os
from collections.abc import Callable, Sequence
from concurrent.futures import ProcessPoolExecutor, as_completed
from typing import Any

from tqdm import tqdm

__all__ = ["map_tasks"]


def _progress(total: int, desc: str, enabled: bool):
    return tqdm(total=total, desc=desc, disable=not enabled, leave=False, unit="run")


def map_tasks(
    fn: Callable[..., Any],
    tasks: Sequence[tuple],
    *,
    workers: int | None = 1,
    scheduler: str | None = None,
    progress: bool = False,
    desc: str = "runs",
    connect_timeout_s: float = 10.0,
    on_result: Callable[[int, Any], None] | None = None,
) -> list[Any]:
    """Returns ``[fn(*t) for t in tasks]``, computed serially, on processes, or on Dask.

    Args:
        fn: a module-level (picklable) function.
        tasks: argument tuples, one per run.
        workers: local processes (1 = in this process; None = one per CPU).
            Ignored when ``scheduler`` is given.
        scheduler: address of a running Dask scheduler (e.g. "tcp://127.0.0.1:8786").
        progress: show a progress bar on stderr.
        desc: the progress bar's label.
        connect_timeout_s: how long to try to reach the scheduler, seconds.
        on_result: called in this process as ``on_result(index, result)`` when each
            run finishes (in completion order), e.g. to print progress.

    Raises:
        ValueError: for a non-positive worker count, or a scheduler address when
            dask.distributed is not installed or the scheduler cannot be reached.
    """
    tasks = list(tasks)
    if scheduler is not None:
        return _map_dask(fn, tasks, scheduler, progress, desc, connect_timeout_s, on_result)
    if workers is None:
        workers = os.cpu_count() or 1
    if int(workers) < 1:
        raise ValueError(f"workers: expected a positive number of processes, got {workers}")
    workers = min(int(workers), max(len(tasks), 1))
    results: list[Any] = [None] * len(tasks)
    with _progress(len(tasks), desc, progress) as bar:
        if workers == 1:
            for i, t in enumerate(tasks):
                results[i] = fn(*t)
                _done(on_result, i, results[i])
                bar.update()
            return results
        # "spawn": each worker starts clean (pydrake and forked threads do not mix).
        context = multiprocessing.get_context("spawn")
        with ProcessPoolExecutor(max_workers=workers, mp_context=context) as pool:
            futures = {pool.submit(fn, *t): i for i, t in enumerate(tasks)}
            for future in as_completed(futures):
                i = futures[future]
                results[i] = future.result()
                _done(on_result, i, results[i])
                bar.update()
    return results


def _done(on_result, index: int, result) -> None:
    if on_result is not None:
        on_result(index, result)


def _map_dask(
    fn, tasks, scheduler: str, progress: bool, desc: str, timeout: float, on_result=None
) -> list[Any]:
    try:
        from dask.distributed import Client
        from dask.distributed import as_completed as dask_completed
    except ImportError as e:
        raise ValueError(
            f"scheduler: {scheduler!r} needs dask.distributed (pip install 'ipm[cluster]')"
        ) from e
    try:
        client = Client(scheduler, timeout=f"{timeout}s")
    except (OSError, TimeoutError) as e:
        raise ValueError(f"scheduler: cannot reach the Dask scheduler at {scheduler!r}: {e}") from e
    try:
        futures = [client.submit(fn, *t, pure=False) for t in tasks]
        index = {f.key: i for i, f in enumerate(futures)}
        results: list[Any] = [None] * len(tasks)
        with _progress(len(tasks), desc, progress) as bar:
            for future in dask_completed(futures):
                i = index[future.key]
                results[i] = future.result()
                _done(on_result, i, results[i])
                bar.update()
        return results
    finally:
        client.close()
