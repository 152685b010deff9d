"""Bounds (section 3.2) and the quick Monte Carlo studies against them."""

from __future__ import annotations

import numpy as np
import pytest

from qada_gtsam.bounds import BoundProblem, compute_bounds
from qada_gtsam.experiments.calibration_study import CalibrationStudy, run_calibration_study
from qada_gtsam.experiments.pose_study import PoseStudy, run_pose_study
from qada_gtsam.model.channel import channel_geometry
from qada_gtsam.model.usability import Usability, geometric_usability
from qada_gtsam.scenarios import load_scenario


def bench_problem(seed: int, estimate_intrinsics: bool = True) -> tuple[BoundProblem, float]:
    bench = load_scenario("paper_bench")
    leds, receiver = bench.led_map(), bench.receiver
    k = receiver.intrinsics.as_vector()
    rotation, translation = bench.sample_poses(np.random.default_rng(seed))
    usable = geometric_usability(channel_geometry(rotation, translation, leds, k, receiver.aperture_radius),
                                 receiver) == Usability.USABLE
    return BoundProblem(rotation, translation, k, leds, receiver, usable, estimate_intrinsics), bench


def assert_loewner_leq(smaller, larger, rtol=1e-6):
    eigenvalues = np.linalg.eigvalsh(larger - smaller)
    assert eigenvalues.min() >= -rtol * np.abs(np.linalg.eigvalsh(larger)).max()


@pytest.mark.parametrize("seed", [0, 1])
def test_bound_orderings_hold(seed):
    problem, bench = bench_problem(seed)
    bounds = compute_bounds(problem, bench.noise_std(55.0), np.random.default_rng(seed), draws=500,
                            exact=False)
    assert bounds.crb.shape == (problem.size, problem.size) == (27, 27)
    # t is a function of the RSS: its information cannot exceed theirs
    assert_loewner_leq(bounds.crb, bounds.mcrb_high_snr)
    # weighted least squares is the best linear unbiased estimator: unweighted can only be worse
    assert_loewner_leq(bounds.mcrb_high_snr, bounds.sandwich)


def test_exact_mcrb_approaches_the_high_snr_form():
    problem, bench = bench_problem(2)
    bounds = compute_bounds(problem, bench.noise_std(65.0), np.random.default_rng(3), draws=4000)
    for exact, approx in ((bounds.mcrb, bounds.mcrb_high_snr), (bounds.mcrb_lsm, bounds.sandwich)):
        np.testing.assert_allclose(np.sqrt(np.diag(exact)[:3]), np.sqrt(np.diag(approx)[:3]),
                                   rtol=0.03)


def test_bounds_scale_with_the_noise():
    problem, bench = bench_problem(4)
    low = compute_bounds(problem, bench.noise_std(45.0), np.random.default_rng(0), exact=False)
    high = compute_bounds(problem, bench.noise_std(65.0), np.random.default_rng(0), exact=False)
    np.testing.assert_allclose(low.mcrb_high_snr, 100.0 * high.mcrb_high_snr, rtol=1e-6,
                               atol=1e-9 * np.abs(low.mcrb_high_snr).max())


def test_quick_calibration_study_meets_its_bound_and_is_reproducible():
    study = CalibrationStudy(snr_db=55.0, trials=30, moment_draws=1000)
    result = run_calibration_study(study)
    assert result["failures"]["count"] == 0
    for quantity in ("km", "h"):
        entry = result[quantity]
        assert set(entry) >= {"rmse", "rmcrb", "rcrb", "rmcrb_lsm"}
        # 30 trials: the RMSE estimate itself scatters by ~15%
        assert 0.65 < entry["rmse"] / entry["rmcrb"] < 1.45
    again = run_calibration_study(study)
    assert again["km"] == result["km"] and again["h"] == result["h"]


def test_quick_pose_study_meets_its_bound():
    result = run_pose_study(PoseStudy(samples=40, trials=2, moment_draws=500))
    assert result["failures"]["count"] == 0
    for quantity in ("position", "orientation"):
        entry = result[quantity]
        assert 0.8 < entry["rmse"] / entry["rmcrb"] < 1.25


def test_bound_only_studies_have_no_rmse():
    result = run_calibration_study(CalibrationStudy(trials=2, moment_draws=300), estimate=False)
    assert "rmse" not in result["km"] and result["km"]["rmcrb"] > 0


def test_noise_free_studies_recover_truth():
    cal = run_calibration_study(CalibrationStudy(trials=3, noise_free=True))
    assert cal["max_relative_error"] < 1e-9
    pose = run_pose_study(PoseStudy(samples=20, trials=1, noise_free=True))
    assert pose["max_abs_tangent_error"] < 1e-9


def test_bad_study_settings_are_rejected():
    with pytest.raises(ValueError, match="method"):
        CalibrationStudy(method="magic")
    with pytest.raises(ValueError, match="intrinsics"):
        PoseStudy(intrinsics="guess")
