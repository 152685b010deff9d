"""The fit test as a step of its own (issue 24): it survives a log that does not determine every
parameter, and computed after the estimate it equals the one computed with it."""

from __future__ import annotations

import gtsam
import numpy as np
import pytest

from qada_gtsam.assessment.fit_test import residual_fit
from qada_gtsam.assessment.score_test import score_statistic
from qada_gtsam.epoch import NoiseLevel
from qada_gtsam.intrinsics import PARAMETER_NAMES

TESTED = [3, 4, 5, 6]
NAMES = [PARAMETER_NAMES[index] for index in TESTED]
LEVEL = NoiseLevel(1.0, "receiver file")


def _projected_statistic(jacobian: np.ndarray, residual: np.ndarray, tested: list[int]) -> float:
    """The score statistic of least squares computed another way: the residual's squared norm
    along the tested columns once projected off the nuisance columns (``lstsq`` copes with
    rank-deficient columns on both sides)."""
    nuisance = [column for column in range(jacobian.shape[1]) if column not in tested]
    others = jacobian[:, nuisance]

    def off_nuisance(matrix):
        return matrix - others @ np.linalg.lstsq(others, matrix, rcond=None)[0]

    tested_part, rest = off_nuisance(jacobian[:, tested]), off_nuisance(residual)
    fitted = tested_part @ np.linalg.lstsq(tested_part, rest, rcond=None)[0]
    return float(fitted @ fitted)


def _sums(jacobian: np.ndarray, residual: np.ndarray):
    return jacobian.T @ jacobian, jacobian.T @ residual, np.sum(jacobian**2, axis=0)


@pytest.fixture
def problem():
    rng = np.random.default_rng(4)
    return rng.normal(size=(60, 7)) * np.array([1e3, 1e3, 1e3, 1.0, 1.0, 1.0, 1e4]), rng.normal(size=60)


def test_a_regular_score_test_is_the_projection_of_the_residual(problem):
    jacobian, residual = problem
    information, gradient, reference = _sums(jacobian, residual)
    test = score_statistic(information, gradient, TESTED, NAMES, LEVEL, reference=reference)
    assert test.dof == 4 and test.computable
    assert test.statistic == pytest.approx(_projected_statistic(jacobian, residual, TESTED),
                                           rel=1e-9)
    # as numpy.linalg.solve gave it before
    nuisance = [0, 1, 2]
    link = np.linalg.solve(information[np.ix_(nuisance, nuisance)],
                           np.column_stack([information[np.ix_(nuisance, TESTED)],
                                            gradient[nuisance]]))
    reduced = information[np.ix_(TESTED, TESTED)] - information[np.ix_(TESTED, nuisance)] @ link[:, :4]
    score = gradient[TESTED] - information[np.ix_(TESTED, nuisance)] @ link[:, 4]
    assert test.statistic == pytest.approx(float(score @ np.linalg.solve(reduced, score)),
                                           rel=1e-9)


def test_a_singular_nuisance_block_is_eliminated_through_a_generalized_inverse(problem):
    jacobian, residual = problem
    jacobian[:, 1] = 2.0 * jacobian[:, 0]  # vm indistinguishable from um
    information, gradient, reference = _sums(jacobian, residual)
    assert np.linalg.matrix_rank(information[:3, :3]) == 2  # numpy.linalg.solve's failure
    test = score_statistic(information, gradient, TESTED, NAMES, LEVEL, reference=reference)
    assert test.dof == 4
    assert test.statistic == pytest.approx(_projected_statistic(jacobian, residual, TESTED),
                                           rel=1e-8)


def test_tested_parameters_the_log_does_not_separate_lose_their_degree_of_freedom(problem):
    jacobian, residual = problem
    jacobian[:, 4] = jacobian[:, 3]  # gain_3 indistinguishable from gain_2
    information, gradient, reference = _sums(jacobian, residual)
    test = score_statistic(information, gradient, TESTED, NAMES, LEVEL, reference=reference)
    assert test.dof == 3 and "(rank 3 of 4)" in test.summary()
    assert test.statistic == pytest.approx(_projected_statistic(jacobian, residual, TESTED),
                                           rel=1e-8)


def test_no_information_at_all_is_not_computable_and_not_flagged():
    for information in (np.zeros((7, 7)), np.full((7, 7), np.nan)):
        test = score_statistic(information, np.zeros(7), TESTED, NAMES, LEVEL)
        assert test.dof == 0 and not test.computable and np.isnan(test.statistic)
        assert "not computable" in test.summary()


def test_a_log_with_one_epoch_of_four_leds_gets_its_fit_test():
    """The 1 W office log of issue 24: every epoch but one of three LEDs (the score test needs
    four); numpy.linalg.solve raised Singular matrix and the run was lost."""
    from tests.helpers import office_epochs

    office, epochs, rotations, translations = office_epochs(40, seed=1)
    poses = [gtsam.Pose3(gtsam.Rot3(r), t) for r, t in zip(rotations, translations, strict=True)]
    few = [epoch.subset(np.arange(min(len(epoch), 4 if index == 0 else 3)))
           for index, epoch in enumerate(epochs)]
    receiver = office.receiver
    fit = residual_fit(few, poses, None, receiver.intrinsics, [], receiver.aperture_radius,
                       receiver.noise_correlation, None)
    assert np.isfinite(fit.chi2) and not fit.flagged
    assert fit.model_test is not None and not fit.model_test.computable
    assert "score test not computable" in fit.summary()
    full = residual_fit(epochs, poses, None, receiver.intrinsics, [], receiver.aperture_radius,
                        receiver.noise_correlation, None)
    assert full.model_test.dof == 4 and np.isfinite(full.model_test.statistic)


def _office(noise_stated: bool = True, seconds: float = 3.0):
    """A simulated office log, with its receiver file (``noise_std`` stated, or not: then the
    log's dark quadrants give the level)."""
    from dataclasses import replace

    from qada_gtsam.rss_log import log_epochs
    from qada_gtsam.scenarios import load_scenario
    from qada_gtsam.simulated_logs import office_circle_log

    office = load_scenario("paper_office")
    simulated = office_circle_log(np.random.default_rng(3), duration_s=seconds,
                                  receiver=office.receiver)
    receiver = simulated.receiver if noise_stated else replace(simulated.receiver, noise_std=None)
    return receiver, log_epochs(simulated.log, simulated.led_map, receiver)


def _same_fit(one, other) -> None:
    assert one is not None and other is not None
    assert one.chi2 == pytest.approx(other.chi2, rel=1e-12)
    assert one.dof == pytest.approx(other.dof, rel=1e-12)
    assert one.model_test.statistic == pytest.approx(other.model_test.statistic, rel=1e-9)


@pytest.mark.parametrize("mode, noise_stated", [("smooth", True), ("ekf", True),
                                                ("smooth", False)])
def test_the_tracking_fit_as_its_own_step_equals_the_one_with_the_estimate(mode, noise_stated):
    from qada_gtsam.pipelines.track import track_fit, track_log

    receiver, data = _office(noise_stated)
    assert all(epoch.noise_known for epoch in data.epochs) == noise_stated
    without = track_log(data, receiver, mode=mode, with_fit=False)
    assert without.fit is None
    _same_fit(track_fit(data, receiver, without), track_log(data, receiver, mode=mode).fit)


def test_the_calibration_fit_as_its_own_step_equals_the_one_with_the_estimate():
    from qada_gtsam.calibration.bench import calibrate
    from qada_gtsam.pipelines.calibrate import calibrate_log, calibration_fit
    from qada_gtsam.rss_log import log_epochs
    from qada_gtsam.simulated_logs import bench_log

    bench = bench_log(np.random.default_rng(2), poses=12, epochs_per_pose=1, snr_db=55.0)
    data = log_epochs(bench.log, bench.led_map, bench.receiver)
    without = calibrate_log(data, bench.receiver, kind="bench", with_fit=False)
    assert without.fit is None and without.converged
    after = calibration_fit(data, bench.receiver, without)
    _same_fit(after, calibrate_log(data, bench.receiver, kind="bench").fit)
    # the estimator's own fit test, which the pipeline used to report
    _same_fit(after, calibrate(data.epochs, bench.receiver, led_map=data.led_map,
                               fit_noise=data.noise_level).fit)
    receiver, office = _office(noise_stated=False)
    moving = calibrate_log(office, receiver, kind="moving", with_fit=False)
    assert moving.fit is None
    _same_fit(calibration_fit(office, receiver, moving),
              calibrate_log(office, receiver, kind="moving").fit)
