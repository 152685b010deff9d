"""Simulation helpers shared by the estimator tests."""

from __future__ import annotations

import numpy as np

from qada_gtsam.epoch import EpochObservation
from qada_gtsam.scenarios import load_scenario
from qada_gtsam.simulation import simulate_observations, simulated_epochs

NOISE_FREE = 1e-30


def bench_epochs(seed: int, snr_db: float | None = None, poses: int | None = None
                 ) -> tuple[list[EpochObservation], np.ndarray, np.ndarray]:
    """Epochs of the paper's bench, with the true rotations and positions."""
    bench = load_scenario("paper_bench")
    rng = np.random.default_rng(seed)
    rotation, translation = bench.sample_poses(rng, count=poses)
    noise = NOISE_FREE if snr_db is None else bench.noise_std(snr_db)
    leds = bench.led_map()
    sim = simulate_observations(rotation, translation, leds, bench.receiver,
                                bench.receiver.intrinsics, noise, rng)
    return simulated_epochs(sim, leds, bench.receiver, noise), rotation, translation


def office_epochs(samples: int, seed: int = 0, noise_free: bool = False):
    """Epochs along the office path with exact intrinsics, with the true poses."""
    office = load_scenario("paper_office")
    _, rotation, translation = office.path_poses(samples=samples)
    leds = office.led_map()
    noise = NOISE_FREE if noise_free else office.noise_std()
    sim = simulate_observations(rotation, translation, leds, office.receiver,
                                office.receiver.intrinsics, noise, np.random.default_rng(seed))
    return office, simulated_epochs(sim, leds, office.receiver, noise), rotation, translation


def central_difference(function, dim: int, step: float) -> np.ndarray:
    """Numerical Jacobian of ``function(delta)`` at ``delta = 0``: shape (*output, dim)."""
    columns = []
    for axis in range(dim):
        delta = np.zeros(dim)
        delta[axis] = step
        columns.append((function(delta) - function(-delta)) / (2 * step))
    return np.stack(columns, axis=-1)
