"""Calibration scaling: GTSAM's sparse solver against the paper's dense Gauss-Newton with the
pseudo-inverse (eq. 27) on the same bench draws, NT poses each, both on the paper's cost (eq. 26,
``unweighted``) from the same start. The dense solver is cubic in NT; beyond ``dense_max_nt`` it
is not run (NT = 1024 would take hours and 2.5 GB per Jacobian) and its time there is extrapolated
from the power law fitted to the sizes it ran, which the result says."""

from __future__ import annotations

import numpy as np

from qada_gtsam.baselines.dense_gauss_newton import dense_gauss_newton_calibration
from qada_gtsam.benchmarks.timing import extrapolate, power_law_exponent, timed_min
from qada_gtsam.calibration.bench import calibrate
from qada_gtsam.per_epoch.start import initial_pose
from qada_gtsam.scenarios import load_scenario
from qada_gtsam.simulation import simulate_observations, simulated_epochs

#: Runs per point, of which the fastest counts: single runs gave a speedup at NT = 1024 of 93x
#: and of 302x on one day (the dense time is extrapolated from the sizes it ran).
REPEATS = 3


def bench_draw(poses: int, seed: int, snr_db: float = 55.0):
    """Epochs of ``poses`` random bench poses and the receiver with design intrinsics."""
    bench = load_scenario("paper_bench")
    design = bench.receiver.with_intrinsics(bench.design_intrinsics)
    leds, noise = bench.led_map(), bench.noise_std(snr_db)
    rng = np.random.default_rng([seed, poses])
    rotation, translation = bench.sample_poses(rng, count=poses)
    sim = simulate_observations(rotation, translation, leds, bench.receiver,
                                bench.receiver.intrinsics, noise, rng)
    return simulated_epochs(sim, leds, design, noise), design


def calibration_scaling(sizes=(4, 16, 64, 256, 1024), *, dense_max_nt: int = 256,
                        seed: int = 0, repeats: int = REPEATS) -> dict:
    """Seconds per solve of both solvers at each NT (the least of ``repeats`` runs), their
    exponents and the speedup at the largest NT (module docstring)."""
    rows = []
    for poses in sizes:
        epochs, design = bench_draw(poses, seed)
        start = [initial_pose(epoch, design.intrinsics.as_vector(), design.aperture_radius)[0]
                 for epoch in epochs]
        ours, ours_s = timed_min(lambda e=epochs, d=design, s=start: calibrate(
            e, d, weighting="unweighted", initial_poses=s), repeats)
        row = {"nt": poses, "ours_s": ours_s, "ours_iterations": ours.iterations,
               "ours_converged": ours.converged}
        if poses <= dense_max_nt:
            dense, dense_s = timed_min(lambda e=epochs, d=design, s=start:
                                       dense_gauss_newton_calibration(e, d, initial_poses=s),
                                       repeats)
            row.update(dense_s=dense_s, dense_iterations=dense.iterations,
                       dense_converged=dense.converged,
                       max_intrinsics_difference_m=float(np.max(np.abs(
                           dense.intrinsics.as_vector() - ours.intrinsics.as_vector()))))
        rows.append(row)
    measured = [row for row in rows if "dense_s" in row]
    largest = rows[-1]
    dense_at_max = largest.get("dense_s")
    extrapolated = dense_at_max is None
    if extrapolated:
        dense_at_max = extrapolate([r["nt"] for r in measured], [r["dense_s"] for r in measured],
                                   largest["nt"])
    return {"rows": rows, "repeats": repeats,
            "exponent_ours": power_law_exponent([r["nt"] for r in rows], [r["ours_s"] for r in rows]),
            "exponent_dense": power_law_exponent([r["nt"] for r in measured],
                                                 [r["dense_s"] for r in measured]),
            "max_nt": largest["nt"], "dense_s_at_max_nt": dense_at_max,
            "dense_extrapolated": extrapolated,
            "speedup_at_max_nt": dense_at_max / largest["ours_s"]}
