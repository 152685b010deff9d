"""The banded inertial smoother (issue 27): GTSAM's IMU factor error and Jacobians in numpy,
the block-tridiagonal algebra, and the same answer as GTSAM's graph."""

from __future__ import annotations

from dataclasses import replace

import gtsam
import numpy as np
import pytest

from qada_gtsam.assessment.consider import ParameterUncertainty
from qada_gtsam.assessment.dark_rule import (
    DARK_RULE_MARGIN_STDS,
    at_reference,
    clear_epochs,
    weights_mu_at,
)
from qada_gtsam.factors.motion import ConstantVelocityPrior
from qada_gtsam.imu.spec import ImuSpec
from qada_gtsam.imu.validation import validate_imu
from qada_gtsam.inertial.graph import smooth_inertial
from qada_gtsam.inertial.preintegrated import (
    NavigationStates,
    imu_errors,
    preintegrated_intervals,
)
from qada_gtsam.inertial.preintegration import (
    MAX_IMU_GAP_SAMPLES,
    imu_intervals,
    preintegration_parameters,
)
from qada_gtsam.intrinsics import Intrinsics
from qada_gtsam.model import so3
from qada_gtsam.rss_log import ImuTrack, log_epochs
from qada_gtsam.simulated_logs import office_circle_log
from qada_gtsam.smoothing.banded_algebra import BatchSystem, marginal_blocks
from tests.helpers import central_difference


def _spec() -> ImuSpec:
    rx_T_imu = np.eye(4)
    rx_T_imu[:3, :3] = so3.exp(np.array([[0.05, -0.1, 1.2]]))[0]
    rx_T_imu[:3, 3] = [0.03, -0.02, 0.04]
    return ImuSpec(200.0, 2e-4, 2e-3, 2e-5, 3e-4, rx_T_imu, 0.003, gyroscope_bias_std=0.005,
                   accelerometer_bias_std=0.05)


@pytest.fixture(scope="module")
def intervals():
    """A 3 s office log's IMU intervals, GTSAM's and as arrays."""
    spec = _spec()
    simulated = office_circle_log(np.random.default_rng(2), duration_s=3.0, imu=spec)
    stamps = np.array([epoch.stamp_ns for epoch in simulated.log.epochs])
    steps = imu_intervals(validate_imu(simulated.log.imu, spec.update_rate,
                                       MAX_IMU_GAP_SAMPLES).track, spec, stamps)
    return spec, steps, preintegrated_intervals(steps, spec)


def _random_states(rng: np.random.Generator, count: int) -> NavigationStates:
    return NavigationStates(so3.exp(rng.normal(size=(count, 3))), rng.normal(size=(count, 3)),
                            rng.normal(size=(count, 3)), 0.05 * rng.normal(size=(count, 6)))


def test_the_imu_error_and_jacobians_are_gtsams_factor(intervals):
    """At random states and biases (far from the measurement: every term of the error
    matters), for intervals across the log, to 1e-9 of the largest entry."""
    spec, steps, preintegrated = intervals
    params = preintegration_parameters(spec)
    rng = np.random.default_rng(0)
    for index in (0, 40, 149):
        measurements = steps.preintegrate(index, params, gtsam.imuBias.ConstantBias())
        factor = gtsam.CombinedImuFactor(0, 1, 2, 3, 4, 5, measurements)
        before, after = _random_states(rng, 1), _random_states(rng, 1)
        poses = [gtsam.Pose3(gtsam.Rot3(s.rotations[0]), s.positions[0]) for s in (before, after)]
        biases = [gtsam.imuBias.ConstantBias(s.biases[0, :3], s.biases[0, 3:])
                  for s in (before, after)]
        blocks = [np.zeros((15, size), order="F") for size in (6, 3, 6, 3, 6, 6)]
        expected = factor.evaluateError(poses[0], before.velocities[0], poses[1],
                                        after.velocities[0], biases[0], biases[1], *blocks)
        rows = slice(index, index + 1)
        error, d_before, d_after = imu_errors(before, after, preintegrated.zeta[rows],
                                              preintegrated.zeta_d_bias[rows],
                                              preintegrated.dt[rows], preintegrated.gravity,
                                              jacobians=True)
        np.testing.assert_allclose(error[0], expected, atol=1e-12 * np.abs(expected).max())
        for got, want in ((d_before[0], np.hstack([blocks[0], blocks[1], blocks[4]])),
                          (d_after[0], np.hstack([blocks[2], blocks[3], blocks[5]]))):
            np.testing.assert_allclose(got, want, atol=1e-9 * np.abs(want).max())
        np.testing.assert_allclose(preintegrated.whitener(index), factor.noiseModel().R())


def test_the_imu_jacobians_match_central_differences(intervals):
    """For the smoother's own chart (:meth:`NavigationStates.retract`)."""
    _, _, preintegrated = intervals
    rng = np.random.default_rng(1)
    before, after = _random_states(rng, 1), _random_states(rng, 1)
    rows = slice(7, 8)
    arguments = (preintegrated.zeta[rows], preintegrated.zeta_d_bias[rows],
                 preintegrated.dt[rows], preintegrated.gravity)
    _, d_before, d_after = imu_errors(before, after, *arguments, jacobians=True)
    numeric_before = central_difference(
        lambda step: imu_errors(before.retract(step[None]), after, *arguments)[0], 15, 1e-6)
    numeric_after = central_difference(
        lambda step: imu_errors(before, after.retract(step[None]), *arguments)[0], 15, 1e-6)
    np.testing.assert_allclose(d_before[0], numeric_before, atol=1e-6)
    np.testing.assert_allclose(d_after[0], numeric_after, atol=1e-6)


def _dense_tridiagonal(diagonal: np.ndarray, upper: np.ndarray) -> np.ndarray:
    """The symmetric block-tridiagonal matrix of blocks (K, b, b) and (K - 1, b, b), dense."""
    count, block = diagonal.shape[:2]
    full = np.zeros((count * block, count * block))
    for index in range(count):
        rows = slice(index * block, (index + 1) * block)
        full[rows, rows] = diagonal[index]
        if index < count - 1:
            columns = slice((index + 1) * block, (index + 2) * block)
            full[rows, columns], full[columns, rows] = upper[index], upper[index].T
    return full


def test_the_band_holds_the_block_tridiagonal_matrix_and_a_damped_factor_consumes_it():
    rng = np.random.default_rng(8)
    count, block = 7, 9
    diagonal = rng.normal(size=(count, block, block))
    diagonal = diagonal @ np.swapaxes(diagonal, 1, 2) + block * np.eye(block)
    upper = 0.3 * rng.normal(size=(count - 1, block, block))
    dense = _dense_tridiagonal(diagonal, upper)
    right = rng.normal(size=(count * block, 3))
    system = BatchSystem.of_blocks(diagonal, upper, np.zeros((count, block)), 0.0)
    np.testing.assert_allclose(system.solve(right), np.linalg.solve(dense, right), atol=1e-12)
    assert system.factor(0.0) is system.factor(0.0)  # the undamped factor is kept
    damped = BatchSystem.of_blocks(diagonal, upper, np.zeros((count, block)), 0.0)
    marquardt = dense + 1e-2 * np.diag(np.diag(dense))
    np.testing.assert_allclose(damped.solve(right, 1e-2), np.linalg.solve(marquardt, right),
                               atol=1e-12)
    with pytest.raises(AssertionError, match="already factored"):
        damped.solve(right, 1e-1)  # in place: a retry needs a new linearization


def test_marginal_blocks_give_the_inverse_in_chunks(monkeypatch):
    from qada_gtsam.smoothing import banded_algebra

    rng = np.random.default_rng(4)
    count, block = 11, 15
    diagonal = rng.normal(size=(count, block, block))
    diagonal = diagonal @ np.swapaxes(diagonal, 1, 2) + block * np.eye(block)
    upper = 0.3 * rng.normal(size=(count - 1, block, block))
    inverse = np.linalg.inv(_dense_tridiagonal(diagonal, upper))
    system = BatchSystem.of_blocks(diagonal, upper, np.zeros((count, block)), 0.0)
    kept = marginal_blocks(system, keep=6)
    monkeypatch.setattr(banded_algebra, "CHUNK_EPOCHS", 4)  # chunks across the recursion
    chunked = marginal_blocks(system, keep=6)  # the undamped factor, kept
    np.testing.assert_array_equal(
        marginal_blocks(BatchSystem.of_blocks(diagonal, upper, np.zeros((count, block)), 0.0),
                        keep=6), chunked)
    for index in range(count):
        start = index * block
        np.testing.assert_allclose(kept[index], inverse[start:start + 6, start:start + 6],
                                   atol=1e-12)
    np.testing.assert_allclose(chunked, kept, atol=1e-14)


def test_the_batched_dark_rule_is_the_guard_in_time_order():
    """At 1 W, where the rule drops LEDs: the same epochs, LEDs and weights as
    :func:`clear_epochs` and :func:`weights_mu_at`."""
    simulated = office_circle_log(np.random.default_rng(8), duration_s=4.0, power_w=1.0)
    data = log_epochs(simulated.log, simulated.led_map, simulated.receiver)
    truth = simulated.log.ground_truth
    poses = [gtsam.Pose3(gtsam.Rot3(rotation), position) if index % 7 else None
             for index, (rotation, position) in enumerate(zip(truth.world_R_rx,
                                                              truth.world_t_rx, strict=True))]
    k, aperture = simulated.receiver.intrinsics.model_vector(), simulated.receiver.aperture_radius
    kept, dropped = clear_epochs(data.epochs, data.stamps_ns, poses, k, aperture)
    batched, weights, batched_dropped = at_reference(data.epochs, data.stamps_ns, poses, k,
                                                     aperture, None, DARK_RULE_MARGIN_STDS)
    assert dropped > 0 and batched_dropped == dropped
    for one, other, weight, pose in zip(kept, batched, weights, poses, strict=True):
        np.testing.assert_array_equal(one.led_ids, other.led_ids)
        np.testing.assert_array_equal(one.t, other.t)
        expected = weights_mu_at(one, pose, k, aperture)
        assert (weight is None) == (expected is None)
        if expected is not None:
            np.testing.assert_allclose(weight, expected, atol=1e-14)


def _stopping_log(power_w: float, seed: int):
    """A 6 s office log whose IMU stream stops after 4 s (about 100 uncovered intervals)."""
    spec = _spec()
    simulated = office_circle_log(np.random.default_rng(seed), duration_s=6.0, imu=spec,
                                  power_w=power_w)
    imu = simulated.log.imu
    keep = imu.stamps_ns < imu.stamps_ns[0] + 4_000_000_000
    cut = ImuTrack(imu.stamps_ns[keep], imu.angular_velocity[keep], imu.linear_acceleration[keep])
    data = log_epochs(replace(simulated.log, imu=cut), simulated.led_map, simulated.receiver)
    return spec, simulated, data, cut


def _assert_same(banded, graph, covariance_tolerance: float):
    positions = max(np.linalg.norm(np.asarray(a.translation()) - np.asarray(b.translation()))
                    for a, b in zip(banded.poses, graph.poses, strict=True))
    rotations = max(np.linalg.norm(gtsam.Rot3.Logmap(a.rotation().between(b.rotation())))
                    for a, b in zip(banded.poses, graph.poses, strict=True))
    assert positions < 1e-6 and rotations < 1e-6
    np.testing.assert_allclose(banded.velocities, graph.velocities, atol=1e-6)
    np.testing.assert_allclose(banded.biases, graph.biases, atol=1e-6)
    for a, b in zip(banded.pose_covariances, graph.pose_covariances, strict=True):
        np.testing.assert_allclose(a, b, atol=covariance_tolerance * np.abs(b).max())


@pytest.mark.parametrize("power_w", [5.0, 1.0])
def test_the_banded_smoother_is_the_graph(power_w):
    """Same poses to 1e-6 m and rad, velocities and biases, and covariances, on a log with
    the dark rule at work (1 W) and an IMU that stops (the motion prior's intervals)."""
    spec, simulated, data, cut = _stopping_log(power_w, seed=6)
    banded = smooth_inertial(data.epochs, data.stamps_ns, simulated.receiver, cut, spec,
                             solver="batched")
    graph = smooth_inertial(data.epochs, data.stamps_ns, simulated.receiver, cut, spec,
                            solver="graph")
    assert banded.converged and graph.converged
    assert banded.uncovered_intervals == graph.uncovered_intervals >= 90
    assert banded.dark_rule_dropped == graph.dark_rule_dropped
    _assert_same(banded, graph, 1e-4)


def test_the_banded_sensitivities_are_the_graphs():
    """With the receiver file's parameter covariance considered: ``S`` and ``C + S P S^T``."""
    spec, simulated, data, cut = _stopping_log(5.0, seed=9)
    receiver = simulated.receiver.with_intrinsics(Intrinsics(1e-4, -5e-5, 3.0e-3),
                                                  np.diag([1e-5, 1e-5, 2e-5]) ** 2)
    consider = ParameterUncertainty.of(receiver)
    banded, graph = (smooth_inertial(data.epochs, data.stamps_ns, receiver, cut, spec,
                                     consider=consider, solver=solver)
                     for solver in ("batched", "graph"))
    _assert_same(banded, graph, 1e-4)
    np.testing.assert_allclose(banded.parameter_sensitivities, graph.parameter_sensitivities,
                               atol=1e-4 * np.abs(graph.parameter_sensitivities).max())


def test_the_banded_solver_refuses_luminaires():
    spec, simulated, data, cut = _stopping_log(5.0, seed=3)

    class Disc:  # stands for the discs of a map with radii: only its presence is read
        def subset(self, rows):
            return self

    epochs = [replace(epoch, luminaires=Disc()) for epoch in data.epochs]
    with pytest.raises(ValueError, match="--solver graph"):
        smooth_inertial(epochs, data.stamps_ns, simulated.receiver, cut, spec, solver="batched")


def test_the_log_s_intervals_are_the_streaming_engines_bit_for_bit():
    """:func:`imu_intervals` (all at once) against :func:`interval_steps` (one at a time, as
    the streaming engine plans them), with gaps, a stream that starts late and stops early."""
    from itertools import pairwise

    from qada_gtsam.inertial.preintegration import interval_steps

    spec = _spec()
    simulated = office_circle_log(np.random.default_rng(1), duration_s=6.0, imu=spec)
    imu = simulated.log.imu
    keep = np.ones(imu.stamps_ns.size, dtype=bool)
    keep[500:520] = keep[800:803] = keep[-300:] = False
    cut = ImuTrack(imu.stamps_ns[keep], imu.angular_velocity[keep], imu.linear_acceleration[keep])
    stamps = np.array([epoch.stamp_ns for epoch in simulated.log.epochs]) - 3_000_000
    planned = imu_intervals(cut, spec, stamps)
    times = cut.stamps_ns + round(spec.time_offset * 1e9)
    one_by_one = [interval_steps(times, cut.linear_acceleration, cut.angular_velocity, a, b, spec)
                  for a, b in pairwise(stamps)]
    assert planned.uncovered == sum(steps is None for steps in one_by_one) > 60
    for steps, expected in zip(planned.samples, one_by_one, strict=True):
        assert (steps is None) == (expected is None)
        if expected is not None:
            for got, want in zip(steps, expected, strict=True):
                np.testing.assert_array_equal(got, want)


def test_full_and_diagonal_whiteners_whiten_alike(intervals):
    """GTSAM 4.3 gives the IMU factor a diagonal model (kept as its diagonal); a full ``R``
    (another GTSAM) takes the matrix branch, which must agree where both apply."""
    _, _, preintegrated = intervals
    assert preintegrated.whiteners.ndim == 2
    full = replace(preintegrated, whiteners=preintegrated.whiteners[:, :, None] * np.eye(15))
    rng = np.random.default_rng(5)
    rows = slice(3, 9)
    errors, jacobian = rng.normal(size=(6, 15)), rng.normal(size=(6, 15, 15))
    for got, want in zip(full.whiten(rows, errors, (jacobian,)),
                         preintegrated.whiten(rows, errors, (jacobian,)), strict=True):
        np.testing.assert_allclose(got, want, rtol=1e-15)
    np.testing.assert_array_equal(full.whitener(4), preintegrated.whitener(4))


@pytest.mark.parametrize("noise_correlation", [None, 0.1])
def test_the_batched_dark_rule_does_not_depend_on_its_chunks(monkeypatch, noise_correlation):
    """Rows predicted in chunks (here 97, across epochs and LEDs) as all at once."""
    import qada_gtsam.assessment.dark_rule as dark_rule

    simulated = office_circle_log(np.random.default_rng(8), duration_s=2.0, power_w=1.0)
    data = log_epochs(simulated.log, simulated.led_map, simulated.receiver)
    truth = simulated.log.ground_truth
    poses = [gtsam.Pose3(gtsam.Rot3(rotation), position)
             for rotation, position in zip(truth.world_R_rx, truth.world_t_rx, strict=True)]
    arguments = (data.epochs, data.stamps_ns, poses, simulated.receiver.intrinsics.model_vector(),
                 simulated.receiver.aperture_radius, noise_correlation, 1.0)
    whole = at_reference(*arguments)
    monkeypatch.setattr(dark_rule, "CHUNK_ROWS", 97)
    chunked = at_reference(*arguments)
    assert whole[2] == chunked[2] > 0
    for one, other in zip(whole[0], chunked[0], strict=True):
        np.testing.assert_array_equal(one.t, other.t)
        np.testing.assert_array_equal(one.raw.rss, other.raw.rss)
    for one, other in zip(whole[1], chunked[1], strict=True):
        np.testing.assert_array_equal(one, other)


def _extrinsic_log(duration_s: float, seed: int):
    from qada_gtsam.benchmarks.inertial import sample_imu

    spec = sample_imu()
    simulated = office_circle_log(np.random.default_rng(seed), duration_s=duration_s,
                                  wobble_deg=10.0, imu=spec)
    guess = spec.rx_T_imu.copy()
    guess[:3, :3] = guess[:3, :3] @ so3.exp(np.radians(3.0) * np.array([[0.6, 0.0, 0.8]]))[0]
    guess[:3, 3] += [0.012, -0.01, 0.011]
    return simulated, log_epochs(simulated.log, simulated.led_map, simulated.receiver), \
        replace(spec, rx_T_imu=guess, time_offset=0.0)


def test_the_extrinsic_factor_jacobians_in_batches_match_central_differences():
    """The banded calibration's QADA Jacobians (pose, velocity, extrinsic, offset), for its
    own chart, at a state away from the solution (a 4 ms offset change)."""
    from qada_gtsam.inertial.banded_extrinsic import ExtrinsicBatchProblem, ExtrinsicState
    from qada_gtsam.inertial.extrinsic_calibration import extrinsic_priors

    simulated, data, spec = _extrinsic_log(1.0, 4)
    steps = imu_intervals(simulated.log.imu, spec, data.stamps_ns)
    k = simulated.receiver.intrinsics.model_vector()
    omegas = np.random.default_rng(2).normal(size=(len(data.epochs), 3))
    problem = ExtrinsicBatchProblem(data.epochs, data.stamps_ns, simulated.receiver, k,
                                    preintegrated_intervals(steps, spec), spec,
                                    ConstantVelocityPrior(), omegas,
                                    *extrinsic_priors(spec, spec))
    truth = simulated.log.ground_truth
    imu_T_rx = gtsam.Pose3(spec.rx_T_imu).inverse()
    rotations = truth.world_R_rx @ spec.rx_T_imu[:3, :3]
    positions = truth.world_t_rx + truth.world_R_rx @ spec.rx_T_imu[:3, 3]
    state = ExtrinsicState(rotations, positions, np.random.default_rng(3).normal(size=(
        len(rotations), 3)), np.zeros((len(rotations), 6)), imu_T_rx, 0.004)
    rows = slice(10, 11)
    _, d_state, d_shared = problem.measurements(state, rows, True)

    def moved(epoch_step, shared_step):
        step = np.zeros((len(rotations), 15))
        step[10, :9] = epoch_step
        return problem.measurements(state.retract((step, shared_step)), rows, False)[0][0]

    numeric_state = central_difference(lambda d: moved(d, np.zeros(7)), 9, 1e-6)
    numeric_shared = central_difference(lambda d: moved(np.zeros(9), d), 7, 1e-6)
    scale = max(np.abs(numeric_state).max(), np.abs(numeric_shared).max())
    # the differences' own error: 3e-6 of an entry at this step (measured)
    np.testing.assert_allclose(d_state[0], numeric_state, rtol=1e-5, atol=1e-6 * scale)
    np.testing.assert_allclose(d_shared[0], numeric_shared, rtol=1e-5, atol=1e-6 * scale)


def test_the_banded_extrinsic_calibration_is_the_graphs():
    """The same extrinsic and offset, to 1e-3 of their std, and the same covariance, from a
    guess 3 deg and 2 cm off and an offset of 0 (the truth 3 ms)."""
    from qada_gtsam.inertial.extrinsic_calibration import calibrate_extrinsic

    simulated, data, guess = _extrinsic_log(8.0, 4)
    batched, graph = (calibrate_extrinsic(data.epochs, data.stamps_ns, simulated.receiver,
                                          simulated.log.imu, guess, solver=solver)
                      for solver in ("batched", "graph"))
    assert batched.converged and graph.converged
    rotation = so3.log((batched.spec.rx_R_imu.T @ graph.spec.rx_R_imu)[None])[0]
    difference = np.concatenate([rotation, batched.spec.rx_t_imu - graph.spec.rx_t_imu,
                                 [batched.spec.time_offset - graph.spec.time_offset]])
    assert np.all(np.abs(difference) < 1e-3 * np.sqrt(np.diag(graph.covariance)))
    np.testing.assert_allclose(batched.covariance, graph.covariance,
                               atol=1e-4 * np.abs(graph.covariance).max())
    assert batched.warnings == graph.warnings


def test_a_log_that_does_not_excite_the_extrinsic_says_so_without_a_covariance():
    """Without the wobble (the receiver turns about the vertical only) the weak priors hold the
    lever arm: no covariance is claimed, one line says why and what to record."""
    from qada_gtsam.benchmarks.inertial import sample_imu
    from qada_gtsam.inertial.extrinsic_calibration import calibrate_extrinsic

    spec = sample_imu()
    simulated = office_circle_log(np.random.default_rng(5), duration_s=8.0, wobble_deg=0.0,
                                  imu=spec)
    data = log_epochs(simulated.log, simulated.led_map, simulated.receiver)
    result = calibrate_extrinsic(data.epochs, data.stamps_ns, simulated.receiver,
                                 simulated.log.imu, replace(spec, time_offset=0.0))
    assert np.all(np.isnan(result.covariance))
    assert len(result.warnings) == 1 and "not determined by this log" in result.warnings[0]
    assert "rotates about every axis" in result.warnings[0]


def test_the_arrow_step_is_the_same_with_a_sparse_and_a_dense_coupling(monkeypatch):
    """The survey's sparse coupling (solved a few columns at a time) against the same matrix
    dense, and the poses' shared covariance part against ``X P X^T`` formed whole."""
    import scipy.sparse

    from qada_gtsam.smoothing import banded_algebra

    rng = np.random.default_rng(11)
    count, block, shared_size = 9, 9, 21
    diagonal = rng.normal(size=(count, block, block))
    diagonal = diagonal @ np.swapaxes(diagonal, 1, 2) + 3 * block * np.eye(block)
    upper = 0.3 * rng.normal(size=(count - 1, block, block))
    dense = rng.normal(size=(count * block, shared_size)) * (rng.random(
        (count * block, shared_size)) < 0.2)
    shared = dense.T @ dense + 50.0 * np.eye(shared_size)
    pose_gradient = rng.normal(size=(count, block))

    def system():  # a damped step factors the band in place
        return BatchSystem.of_blocks(diagonal, upper, pose_gradient, 0.0)

    gradient = rng.normal(size=shared_size)
    monkeypatch.setattr(banded_algebra, "ARROW_COLUMNS", 4)  # chunks across the columns
    (steps_d, shared_d), schur_d = banded_algebra.arrow_step((system(), dense, shared, gradient),
                                                             1e-3)
    (steps_s, shared_s), schur_s = banded_algebra.arrow_step(
        (system(), scipy.sparse.csc_matrix(dense), shared, gradient), 1e-3)
    np.testing.assert_allclose(steps_s, steps_d, atol=1e-12)
    np.testing.assert_allclose(shared_s, shared_d, atol=1e-12)
    np.testing.assert_allclose(schur_s, schur_d, atol=1e-10)
    covariance = np.linalg.inv(schur_d)
    x = np.linalg.solve(_dense_tridiagonal(diagonal, upper), dense)
    whole = x @ covariance @ x.T
    part = banded_algebra.arrow_shared_part((system(), scipy.sparse.csc_matrix(dense), shared,
                                             gradient), covariance, keep=6)
    for index in range(count):
        start = index * block
        np.testing.assert_allclose(part[index], whole[start:start + 6, start:start + 6],
                                   atol=1e-12)
