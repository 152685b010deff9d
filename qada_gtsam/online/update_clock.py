"""Per-epoch update times of the streaming trackers: wall time and this process's CPU time.

The wall time is the latency a robot sees; the CPU time (all the process's threads) is the
tracker's own cost. On a shared machine the two part when another job takes the core: of four
runs of ISAM2 on the hour-long office log, the last minute's median wall time was 0.93 x to
1.89 x the first minute's. A growth that the CPU time shows too is the tracker's; one that only
the wall time shows is the machine's. A machine that slows down for the whole process (a busy
host, a lower clock) lengthens both; a yardstick, a fixed workload timed between updates
(``yardstick``; ``qada_gtsam.benchmarks.long_logs`` times OpenCV's SQPnP), measures that slowdown
in the same minutes.
"""

from __future__ import annotations

import time
from collections.abc import Callable

import numpy as np
from numpy.typing import NDArray


class UpdateClock:
    """Wall and CPU time of each epoch's update, ms (NaN where an epoch had none).

    Parameters
    ----------
    epochs : int
    yardstick : callable, optional
        A fixed workload, run after every ``every``-th epoch's update (outside the update's
        times) and timed into :attr:`yardstick_ms`.
    every : int

    Attributes
    ----------
    wall_ms, cpu_ms : ndarray, shape (K,)
    yardstick_ms : ndarray, shape (K,)
        Wall time of the yardstick after epoch ``i``, ms (NaN where it did not run).
    """

    def __init__(self, epochs: int, yardstick: Callable[[], object] | None = None,
                 every: int = 50) -> None:
        self.wall_ms: NDArray[np.float64] = np.full(epochs, np.nan)
        self.cpu_ms: NDArray[np.float64] = np.full(epochs, np.nan)
        self.yardstick_ms: NDArray[np.float64] = np.full(epochs, np.nan)
        self.yardstick, self.every = yardstick, every
        self._wall = self._cpu = 0.0

    def start(self) -> None:
        """An epoch's update begins."""
        self._wall, self._cpu = time.perf_counter(), time.process_time()

    def stop(self, index: int) -> None:
        """Epoch ``index``'s update is done: record both times since :meth:`start`."""
        self.cpu_ms[index] = (time.process_time() - self._cpu) * 1e3
        self.wall_ms[index] = (time.perf_counter() - self._wall) * 1e3
        if self.yardstick is not None and index % self.every == 0:
            start = time.perf_counter()
            self.yardstick()
            self.yardstick_ms[index] = (time.perf_counter() - start) * 1e3
