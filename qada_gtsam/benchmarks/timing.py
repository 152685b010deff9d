"""Small helpers shared by the benchmarks."""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import Any

import numpy as np


def timed(function: Callable[[], Any]) -> tuple[Any, float]:
    """``(function(), wall seconds)``."""
    start = time.perf_counter()
    result = function()
    return result, time.perf_counter() - start


def timed_min(function: Callable[[], Any], repeats: int) -> tuple[Any, float]:
    """``function()`` and the least wall time of ``repeats`` runs, s: the machine's speed
    without the interruptions of a shared machine (which only ever add time)."""
    result, best = timed(function)
    for _ in range(repeats - 1):
        result, seconds = timed(function)
        best = min(best, seconds)
    return result, best


def power_law_exponent(sizes, seconds) -> float:
    """Slope of ``log(seconds)`` against ``log(size)`` (least squares)."""
    slope, _ = np.polyfit(np.log(np.asarray(sizes, float)), np.log(np.asarray(seconds, float)), 1)
    return float(slope)


def extrapolate(sizes, seconds, size: float) -> float:
    """The power law fitted to ``(sizes, seconds)`` evaluated at ``size``."""
    slope, intercept = np.polyfit(np.log(np.asarray(sizes, float)),
                                  np.log(np.asarray(seconds, float)), 1)
    return float(np.exp(intercept + slope * np.log(size)))


def sqpnp_rate(seconds: float = 1.0) -> float:
    """OpenCV SQPnP solves per second on the yardstick's office epochs (``seconds`` of work)."""
    from qada_gtsam.benchmarks.long_logs import sqpnp_yardstick

    work, problems, runs = sqpnp_yardstick(), 20, 0
    start = time.perf_counter()
    while time.perf_counter() - start < seconds:
        work()
        runs += 1
    return problems * runs / (time.perf_counter() - start)
