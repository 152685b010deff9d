"""Running Monte Carlo trials in chunks, serially or on a process pool, with identical results.

Every trial draws from its own random streams (``[seed, trial, ...]``), so a study split into
chunks of trials gives the same trials whatever the chunking or the number of processes; results
come back in trial order. GTSAM's Python factors cannot be pickled, so workers receive only
settings (frozen dataclasses) and build their graphs themselves.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from concurrent.futures import ProcessPoolExecutor, as_completed
from typing import Any

#: Trials per chunk: small enough to balance two processes and update a progress bar.
CHUNK_TRIALS = 10


def trial_chunks(trials: int, chunk: int = CHUNK_TRIALS) -> list[range]:
    """Consecutive ranges covering ``range(trials)``."""
    return [range(start, min(start + chunk, trials)) for start in range(0, trials, chunk)]


def run_chunks(function: Callable[..., Any], tasks: Sequence[tuple], *, jobs: int = 1,
               weights: Sequence[int] | None = None,
               progress: Callable[[int], None] | None = None) -> list[Any]:
    """``[function(*task) for task in tasks]``, on ``jobs`` processes when ``jobs > 1``.

    ``function`` must be a module-level function (it is pickled by name). ``progress`` is called
    with the summed ``weights`` (default 1 per task, e.g. trials per chunk) of the tasks done.
    """
    weights = list(weights) if weights is not None else [1] * len(tasks)
    results: list[Any] = [None] * len(tasks)
    done = 0
    if jobs <= 1:
        for index, task in enumerate(tasks):
            results[index] = function(*task)
            done += weights[index]
            if progress:
                progress(done)
        return results
    with ProcessPoolExecutor(max_workers=jobs) as pool:
        futures = {pool.submit(function, *task): index for index, task in enumerate(tasks)}
        for future in as_completed(futures):
            index = futures[future]
            results[index] = future.result()
            done += weights[index]
            if progress:
                progress(done)
    return results
