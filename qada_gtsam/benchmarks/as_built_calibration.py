"""Bench calibration of a receiver as built: the as-built model (km, h, quadrant gains, dead
cross) against the paper's (km, h) on the same log, each timed as the minimum of repeats."""

from __future__ import annotations

import numpy as np

from qada_gtsam.benchmarks.timing import timed
from qada_gtsam.calibration.bench import calibrate
from qada_gtsam.scenarios import load_scenario
from qada_gtsam.simulation import AsBuiltTruth, simulate_observations, simulated_epochs

#: The receiver of the benchmark: gains within 1.5%, a 40 um dead cross.
BENCH_BUILD = AsBuiltTruth((1.0, 1.012, 0.99, 1.005), 40e-6)


def as_built_calibration(poses: int = 200, repeats: int = 3, *, seed: int = 0) -> dict:
    """Seconds per calibration of each model and their ratio, on one bench log of ``poses``
    poses at 55 dB; also the as-built model's largest parameter error in its own std."""
    bench = load_scenario("paper_bench")
    leds = bench.led_map()
    truth = BENCH_BUILD.receiver_intrinsics(bench.receiver.intrinsics)
    design = bench.receiver.with_intrinsics(bench.design_intrinsics)
    noise = bench.noise_std(55.0)
    rng = np.random.default_rng(seed)
    rotation, translation = bench.sample_poses(rng, count=poses, tilt_rad=np.radians(20))
    sim = simulate_observations(rotation, translation, leds, bench.receiver, truth, noise, rng)
    epochs = simulated_epochs(sim, leds, design, noise)
    seconds, results = {}, {}
    for model in ("paper", "as-built"):
        runs = [timed(lambda model=model: calibrate(epochs, design, model=model))
                for _ in range(repeats)]
        results[model] = runs[0][0]
        seconds[model] = min(run[1] for run in runs)
    as_built = results["as-built"]
    error = (as_built.intrinsics.parameter_vector() - truth.parameter_vector()) / as_built.observability.std
    return {"poses": poses, "repeats": repeats, "paper_s": seconds["paper"],
            "as_built_s": seconds["as-built"],
            "time_ratio": seconds["as-built"] / seconds["paper"],
            "iterations": {model: result.iterations for model, result in results.items()},
            "as_built_max_error_in_std": float(np.max(np.abs(error))),
            "paper_fit_flagged": bool(results["paper"].fit.flagged),
            "as_built_fit_flagged": bool(as_built.fit.flagged)}
