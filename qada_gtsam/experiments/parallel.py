"""Running Monte Carlo trials in chunks: serially, on a process pool, or on a Dask cluster, with
identical results.

Every trial draws from its own random streams (``[seed, trial, ...]``), so a study split into
chunks of trials gives the same trials whatever the chunking or the number of processes; results
come back in trial order. GTSAM's Python factors cannot be pickled, so workers receive only
settings (frozen dataclasses) and build their graphs themselves.

BLAS runs on one thread per process, serial runs included: a trial's matrices are small, and with
two processes on two cores OpenBLAS's own threads oversubscribe them (100 calibration trials ran
0.98x as fast on 2 processes as on 1 with OpenBLAS's default threads, 1.75x with one thread per
process; the serial run gained nothing from its threads).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from concurrent.futures import ProcessPoolExecutor, as_completed
from typing import Any

from threadpoolctl import threadpool_limits

#: Trials per chunk: small enough to balance two processes and update a progress bar.
CHUNK_TRIALS = 10


def trial_chunks(trials: int, chunk: int = CHUNK_TRIALS) -> list[range]:
    """Consecutive ranges covering ``range(trials)``."""
    return [range(start, min(start + chunk, trials)) for start in range(0, trials, chunk)]


def _single_blas_thread() -> None:
    """Process-pool initializer (module docstring)."""
    threadpool_limits(limits=1)


def run_chunks(function: Callable[..., Any], tasks: Sequence[tuple], *, jobs: int = 1,
               weights: Sequence[int] | None = None,
               progress: Callable[[int], None] | None = None,
               scheduler: str | None = None) -> list[Any]:
    """``[function(*task) for task in tasks]``, on ``jobs`` processes when ``jobs > 1``, or on the
    Dask distributed cluster whose scheduler listens at ``scheduler`` (e.g. ``tcp://host:8786``).

    ``function`` must be a module-level function (it is pickled by name). ``progress`` is called
    with the summed ``weights`` (default 1 per task, e.g. trials per chunk) of the tasks done. On
    Ctrl-C the pool's pending tasks are cancelled before ``KeyboardInterrupt`` propagates.
    """
    weights = list(weights) if weights is not None else [1] * len(tasks)
    if scheduler is not None:
        return _run_on_dask(function, tasks, weights, progress, scheduler)
    results: list[Any] = [None] * len(tasks)
    done = 0
    if jobs <= 1:
        with threadpool_limits(limits=1):
            for index, task in enumerate(tasks):
                results[index] = function(*task)
                done += weights[index]
                if progress:
                    progress(done)
        return results
    pool = ProcessPoolExecutor(max_workers=jobs, initializer=_single_blas_thread)
    try:
        futures = {pool.submit(function, *task): index for index, task in enumerate(tasks)}
        for future in as_completed(futures):
            index = futures[future]
            results[index] = future.result()
            done += weights[index]
            if progress:
                progress(done)
    except KeyboardInterrupt:
        pool.shutdown(wait=False, cancel_futures=True)
        raise
    pool.shutdown()
    return results


def _run_on_dask(function: Callable[..., Any], tasks: Sequence[tuple], weights: list[int],
                 progress: Callable[[int], None] | None, scheduler: str) -> list[Any]:
    try:
        from dask.distributed import Client
        from dask.distributed import as_completed as dask_as_completed
    except ImportError:
        raise ValueError("--scheduler needs dask.distributed: pip install 'qada-gtsam[cluster]'") from None
    try:
        client = Client(scheduler, timeout=10)
    except OSError as exc:
        raise ValueError(f"cannot reach the Dask scheduler at {scheduler}: {exc}") from None
    try:
        futures = [client.submit(function, *task, pure=False) for task in tasks]
        index_of = {future.key: index for index, future in enumerate(futures)}
        results: list[Any] = [None] * len(tasks)
        done = 0
        for future in dask_as_completed(futures):
            index = index_of[future.key]
            results[index] = future.result()
            done += weights[index]
            if progress:
                progress(done)
        return results
    except KeyboardInterrupt:
        client.cancel(futures)
        raise
    finally:
        client.close()
