"""The IMU (issue 18): its file, its simulation, the body-frame QADA factor and the inertial
smoother."""

from __future__ import annotations

import re

import gtsam
import numpy as np
import pytest

from qada_gtsam.config import ConfigError
from qada_gtsam.experiments.imu_study import blackout_log
from qada_gtsam.imu.simulation import imu_poses, simulate_imu, true_imu_measurements
from qada_gtsam.imu.spec import ImuSpec, load_imu
from qada_gtsam.model import so3
from qada_gtsam.scenarios.trajectory import office_circle
from tests.helpers import central_difference


def _spec(rate: float = 200.0, offset: float = 0.003) -> ImuSpec:
    rx_T_imu = np.eye(4)
    rx_T_imu[:3, :3] = so3.exp(np.array([[0.05, -0.1, 1.2]]))[0]
    rx_T_imu[:3, 3] = [0.03, -0.02, 0.04]
    return ImuSpec(rate, 2e-4, 2e-3, 2e-5, 3e-4, rx_T_imu, offset, gyroscope_bias_std=0.005,
                   accelerometer_bias_std=0.05)


def test_the_imu_file_reads_kalibr_keys_and_refuses_bad_ones(tmp_path):
    import yaml

    spec = _spec()
    path = tmp_path / "imu.yaml"
    path.write_text(yaml.safe_dump(spec.to_dict()))
    again = load_imu(path)
    np.testing.assert_allclose(again.rx_T_imu, spec.rx_T_imu)
    assert again.time_offset == spec.time_offset
    for bad in ({"update_rate": -1}, {"T_rx_imu": np.diag([1.0, 1.0, -1.0, 1.0]).tolist()},
                {"time_offset": 5.0}, {"gyroscope_noise_density": float("nan")}):
        path.write_text(yaml.safe_dump({**spec.to_dict(), **bad}))
        with pytest.raises(ConfigError, match=re.escape(str(path))):  # a path is no regex
            load_imu(path)
    path.write_text(yaml.safe_dump({"update_rate": 200.0}))
    with pytest.raises(ConfigError, match="missing"):
        load_imu(path)


def _integrate(rate: float, seconds: float = 2.0):
    """Integrate the noise-free stream (sampled at the middle of each hold) with GTSAM's
    preintegration from the true state; the error at the end (m, rad)."""
    _, circle = office_circle(duration_s=10.0, rng=np.random.default_rng(1))
    spec = _spec(rate)
    params = gtsam.PreintegrationCombinedParams.MakeSharedU(spec.gravity)
    for setter in ("setGyroscopeCovariance", "setAccelerometerCovariance",
                   "setIntegrationCovariance"):
        getattr(params, setter)(1e-8 * np.eye(3))
    measurements = gtsam.PreintegratedCombinedMeasurements(params, gtsam.imuBias.ConstantBias())
    count = int(seconds * rate)
    start = np.arange(count + 1) / rate + spec.time_offset
    rotation, position = imu_poses(circle.poses, spec, start)
    _, ahead = imu_poses(circle.poses, spec, start[:1] + 1e-4)
    _, behind = imu_poses(circle.poses, spec, start[:1] - 1e-4)
    state = gtsam.NavState(gtsam.Rot3(rotation[0]), position[0], (ahead[0] - behind[0]) / 2e-4)
    rate_at, force_at = true_imu_measurements(circle.poses, spec, start[:-1] + 0.5 / rate)
    for omega, force in zip(rate_at, force_at, strict=True):
        measurements.integrateMeasurement(force, omega, 1.0 / rate)
    predicted = measurements.predict(state, gtsam.imuBias.ConstantBias())
    return (np.linalg.norm(predicted.position() - position[-1]),
            np.linalg.norm(gtsam.Rot3.Logmap(predicted.attitude().between(
                gtsam.Rot3(rotation[-1])))))


def test_a_noise_free_stream_integrates_back_onto_the_trajectory():
    """Lever arm, rotation and time offset included: GTSAM's preintegration of the stream lands
    on the true pose, up to its own first-order hold, which falls with the sample period."""
    slow, fast = _integrate(200.0), _integrate(1000.0)
    assert fast[0] < 2.5e-3 and fast[1] < 1e-5
    assert slow[0] / fast[0] > 4.0 and slow[1] / fast[1] > 4.0  # first order in the period


def test_the_simulated_noise_has_the_files_densities():
    _, circle = office_circle(duration_s=20.0, rng=np.random.default_rng(2))
    spec = _spec()
    noisy = simulate_imu(circle.poses, spec, 0, 20.0, np.random.default_rng(3))
    white = noisy.track.angular_velocity - noisy.angular_velocity - noisy.biases[:, :3]
    assert np.std(white) == pytest.approx(spec.gyroscope_noise_density * np.sqrt(200.0), rel=0.05)
    white = noisy.track.linear_acceleration - noisy.specific_force - noisy.biases[:, 3:]
    assert np.std(white) == pytest.approx(spec.accelerometer_noise_density * np.sqrt(200.0),
                                          rel=0.05)
    assert np.diff(noisy.track.stamps_ns).min() == np.diff(noisy.track.stamps_ns).max() == 5_000_000


def test_the_body_factor_jacobian_matches_central_differences():
    from qada_gtsam.factors.motion import pose_key
    from qada_gtsam.factors.normdiff import NormDiffModel
    from qada_gtsam.factors.normdiff_factors import body_pose_factor
    from qada_gtsam.rss_log import log_epochs
    from qada_gtsam.simulated_logs import office_circle_log

    simulated = office_circle_log(np.random.default_rng(4), duration_s=1.0)
    data = log_epochs(simulated.log, simulated.led_map, simulated.receiver)
    receiver = simulated.receiver
    model = NormDiffModel(data.epochs[5], receiver.aperture_radius, receiver.noise_correlation)
    imu_T_rx = gtsam.Pose3(_spec().rx_T_imu).inverse()
    factor = body_pose_factor(pose_key(0), model, receiver.intrinsics.model_vector(), imu_T_rx)
    truth = simulated.log.ground_truth
    world_T_rx = gtsam.Pose3(gtsam.Rot3(truth.world_R_rx[5]), truth.world_t_rx[5])
    values = gtsam.Values()
    values.insert(pose_key(0), world_T_rx.compose(imu_T_rx.inverse()))
    jacobian, _ = factor.linearize(values).jacobian()

    def moved(delta):
        shifted = gtsam.Values()
        shifted.insert(pose_key(0), values.atPose3(pose_key(0)).retract(delta))
        return factor.whitenedError(shifted)

    numeric = central_difference(moved, 6, 1e-7)
    np.testing.assert_allclose(jacobian, numeric, atol=1e-6 * np.abs(numeric).max())


def test_the_inertial_smoother_carries_a_blackout_and_finds_the_biases():
    from qada_gtsam.evaluation import pose_errors
    from qada_gtsam.inertial.graph import smooth_inertial
    from qada_gtsam.smoothing.trajectory import smooth_trajectory

    spec = _spec()
    log = blackout_log(np.random.default_rng(5), spec, 8.0, (4.0, 5.5))
    simulated, data, epochs, dark = log.simulated, log.data, log.epochs, log.dark

    def errors(poses):
        return pose_errors(list(poses), log.rotations, log.positions)[0]

    plain = errors(smooth_trajectory(epochs, data.stamps_ns, simulated.receiver).poses)
    inertial = smooth_inertial(epochs, data.stamps_ns, simulated.receiver, simulated.log.imu,
                               spec)
    with_imu = errors(inertial.poses)
    assert inertial.converged and inertial.uncovered_intervals == 0
    assert np.sqrt(np.mean(with_imu[dark] ** 2)) < 0.5 * np.sqrt(np.mean(plain[dark] ** 2))
    assert np.sqrt(np.mean(with_imu[~dark] ** 2)) <= np.sqrt(np.mean(plain[~dark] ** 2))
    gyro_truth = simulated.imu.biases[-1, :3]
    np.testing.assert_allclose(inertial.biases[-1, 3:], gyro_truth, atol=2e-3)


def test_an_imu_stream_that_stops_falls_back_to_the_motion_prior():
    from dataclasses import replace

    from qada_gtsam.inertial.graph import smooth_inertial
    from qada_gtsam.rss_log import ImuTrack, log_epochs
    from qada_gtsam.simulated_logs import office_circle_log

    spec = _spec()
    simulated = office_circle_log(np.random.default_rng(6), duration_s=4.0, imu=spec)
    imu = simulated.log.imu
    keep = imu.stamps_ns < imu.stamps_ns[0] + 2_000_000_000  # the stream stops after 2 s
    cut = ImuTrack(imu.stamps_ns[keep], imu.angular_velocity[keep], imu.linear_acceleration[keep])
    data = log_epochs(replace(simulated.log, imu=cut), simulated.led_map, simulated.receiver)
    result = smooth_inertial(data.epochs, data.stamps_ns, simulated.receiver, cut, spec)
    assert 90 <= result.uncovered_intervals <= 101 and result.converged
    truth = simulated.log.ground_truth
    index = np.searchsorted(truth.stamps_ns, data.stamps_ns)
    positions = np.array([np.asarray(pose.translation()) for pose in result.poses])
    assert np.sqrt(np.mean(np.sum((positions - truth.world_t_rx[index]) ** 2, axis=1))) < 0.02


def _simulated_office_with_imu(tmp_path, duration_s: str, seed: str):
    """``qada simulate paper_office --imu`` with the shipped IMU file: the bag, the map and
    receiver options, the IMU file."""
    from pathlib import Path

    from tests.helpers import qada

    imu_file = Path(__file__).resolve().parents[1] / "datasets" / "imu" / "mems_200hz.yaml"
    bag = tmp_path / "office"
    assert qada("simulate", "paper_office", "-o", bag, "--duration-s", duration_s, "--seed",
                seed, "--imu", imu_file) == 0
    common = ["--leds", tmp_path / "office.leds.yaml", "--receiver",
              tmp_path / "office.receiver.yaml"]
    return bag, common, imu_file


def test_qada_simulate_and_track_with_an_imu(tmp_path, capsys):
    import json

    from tests.helpers import qada

    bag, common, imu_file = _simulated_office_with_imu(tmp_path, "4", "3")
    capsys.readouterr()
    assert qada("track", bag, *common, "--imu", imu_file, "-o", tmp_path / "t.tum",
                "--json") == 0
    summary = json.loads(capsys.readouterr().out)
    assert summary["coverage"] == 1.0 and summary["warnings"] == []
    assert summary["dark_rule_dropped"] > 0  # the office at 5 W has LEDs near the rule
    for mode in ("isam2", "fixed-lag", "ekf"):
        assert qada("track", bag, *common, "--imu", imu_file, "--mode", mode, "-o",
                    tmp_path / f"{mode}.tum") == 0
        assert "LED observations left out" in capsys.readouterr().out
    assert qada("track", bag, *common, "--imu", imu_file, "--solver", "graph", "-o",
                tmp_path / "graph.tum") == 0  # GTSAM's graph, the reference: the same poses
    batched, graph = (np.loadtxt(tmp_path / name) for name in ("t.tum", "graph.tum"))
    np.testing.assert_allclose(batched[:, 1:4], graph[:, 1:4], atol=1e-6)
    for refused in (["--mode", "epoch"], ["--motion", "random-walk"],
                    ["--mode", "isam2", "--solver", "graph"], ["--robust", "huber"]):
        assert qada("track", bag, *common, "--imu", imu_file, *refused, "-o",
                    tmp_path / "e.tum") == 2
    assert qada("simulate", "paper_office", "-o", tmp_path / "plain", "--duration-s", "2") == 0
    assert qada("track", tmp_path / "plain", "--leds", tmp_path / "plain.leds.yaml",
                "--receiver", tmp_path / "plain.receiver.yaml", "--imu", imu_file, "-o",
                tmp_path / "p.tum") == 2
    assert "no IMU messages" in capsys.readouterr().err


def test_bad_imu_samples_are_skipped_and_counted():
    from qada_gtsam.imu.validation import validate_imu
    from qada_gtsam.rss_log import ImuTrack

    stamps = np.arange(20, dtype=np.int64) * 5_000_000
    stamps = np.concatenate([stamps[:10], stamps[15:]])  # a gap of 6 periods
    rates, forces = np.zeros((15, 3)), np.tile([0.0, 0.0, 9.81], (15, 1))
    rates[3, 1] = np.nan
    stamps = np.insert(stamps, 5, stamps[4])  # a duplicate
    stamps = np.insert(stamps, 8, stamps[2])  # out of order
    rates = np.insert(np.insert(rates, 5, 0.0, axis=0), 8, 0.0, axis=0)
    forces = np.insert(np.insert(forces, 5, 9.0, axis=0), 8, 9.0, axis=0)
    checked = validate_imu(ImuTrack(stamps, rates, forces), 200.0)
    assert checked.skipped == {"non-finite": 1, "duplicate": 1, "out of order": 1}
    assert checked.gaps == 1 and checked.gap_seconds == pytest.approx(0.025)
    assert np.all(np.diff(checked.track.stamps_ns) > 0) and len(checked.track.stamps_ns) == 14
    assert "1 duplicate" in checked.summary() and "1 gap(s)" in checked.summary()


def test_isam2_with_the_imu_carries_a_blackout_across_its_restarts():
    """14 s: ISAM2 restarts from its anchor's marginal (bias included) at 10 s."""
    from qada_gtsam.evaluation import pose_errors
    from qada_gtsam.inertial.online import track_online_inertial
    from qada_gtsam.online.graph_tracker import track_online

    spec = _spec()
    log = blackout_log(np.random.default_rng(7), spec, 14.0, (11.0, 13.0))
    simulated, data, epochs, dark = log.simulated, log.data, log.epochs, log.dark
    seconds = (data.stamps_ns - data.stamps_ns[0]) * 1e-9
    errors = {}
    for name, result in (
            ("cv", track_online(epochs, data.stamps_ns, simulated.receiver, mode="isam2")),
            ("imu", track_online_inertial(epochs, data.stamps_ns, simulated.receiver,
                                          simulated.log.imu, spec, mode="isam2")),
            ("lag", track_online_inertial(epochs, data.stamps_ns, simulated.receiver,
                                          simulated.log.imu, spec, mode="fixed-lag"))):
        errors[name], _ = pose_errors(result.online_poses, log.rotations, log.positions)
        assert result.restarts == 0
    rms = {name: np.sqrt(np.nanmean(error[dark] ** 2)) for name, error in errors.items()}
    assert rms["imu"] < 0.2 * rms["cv"] and rms["lag"] < 0.2 * rms["cv"]
    assert np.nanmax(errors["imu"][seconds > 2.0]) < 0.03


def test_isam2_with_the_imu_is_consistent_at_1_w():
    """At 1 W the dark rule's selection biased the LEDs near it: NEES in band on 15% of this
    log's epochs (mean 21) when they were used; left out at the prediction, 93% (mean 9.2)."""
    from qada_gtsam.evaluation import nees_in_band, pose_nees
    from qada_gtsam.inertial.online import track_online_inertial

    spec = _spec()
    log = blackout_log(np.random.default_rng(2), spec, 14.0, (8.0, 9.0), power_w=1.0)
    result = track_online_inertial(log.epochs, log.data.stamps_ns, log.simulated.receiver,
                                   log.simulated.log.imu, spec, mode="isam2", covariances=True)
    nees = pose_nees(result.online_poses, result.online_covariances, log.rotations,
                     log.positions)
    assert result.dark_rule_dropped > 0
    assert nees_in_band(nees) > 0.8 and np.nanmean(nees) < 15.0


def test_the_inertial_ekf_carries_a_blackout_and_is_consistent():
    from qada_gtsam.evaluation import nees_in_band, pose_errors, pose_nees
    from qada_gtsam.inertial.ekf import run_inertial_ekf
    from qada_gtsam.online.ekf import run_ekf

    spec = _spec()
    log = blackout_log(np.random.default_rng(9), spec, 8.0, (4.0, 6.0))
    simulated, data, epochs, dark = log.simulated, log.data, log.epochs, log.dark
    rotations, positions = log.rotations, log.positions
    plain = run_ekf(epochs, data.stamps_ns, simulated.receiver)
    inertial = run_inertial_ekf(epochs, data.stamps_ns, simulated.receiver, simulated.log.imu,
                                spec)
    plain_error, _ = pose_errors(plain.poses, rotations, positions)
    error, _ = pose_errors(inertial.poses, rotations, positions)
    assert np.sqrt(np.mean(error[dark] ** 2)) < 0.2 * np.sqrt(np.mean(plain_error[dark] ** 2))
    nees = pose_nees(inertial.poses, inertial.covariances, rotations, positions)
    assert nees_in_band(nees) > 0.8
    np.testing.assert_allclose(inertial.biases[-1, 3:], simulated.imu.biases[-1, :3], atol=3e-3)


def test_the_extrinsic_factor_jacobians_match_central_differences():
    from qada_gtsam.factors.normdiff import NormDiffModel
    from qada_gtsam.factors.normdiff_factors import extrinsic_factor
    from qada_gtsam.rss_log import log_epochs
    from qada_gtsam.simulated_logs import office_circle_log

    simulated = office_circle_log(np.random.default_rng(4), duration_s=1.0)
    data = log_epochs(simulated.log, simulated.led_map, simulated.receiver)
    receiver = simulated.receiver
    model = NormDiffModel(data.epochs[5], receiver.aperture_radius, receiver.noise_correlation)
    imu_T_rx = gtsam.Pose3(_spec().rx_T_imu).inverse()
    keys = [gtsam.symbol("x", 0), gtsam.symbol("v", 0), gtsam.symbol("e", 0),
            gtsam.symbol("d", 0)]
    factor = extrinsic_factor(*keys, model, receiver.intrinsics.model_vector(),
                              np.array([0.1, -0.2, 0.3]))
    truth = simulated.log.ground_truth
    world_T_rx = gtsam.Pose3(gtsam.Rot3(truth.world_R_rx[5]), truth.world_t_rx[5])
    values = gtsam.Values()
    values.insert(keys[0], world_T_rx.compose(imu_T_rx.inverse()))
    values.insert(keys[1], np.array([0.4, -0.2, 0.05]))
    values.insert(keys[2], imu_T_rx)
    values.insert(keys[3], np.array([0.004]))
    jacobian, _ = factor.linearize(values).jacobian()
    columns = 0
    for key, dim, step in ((keys[0], 6, 1e-7), (keys[1], 3, 1e-6), (keys[2], 6, 1e-7),
                           (keys[3], 1, 1e-7)):
        def moved(delta, key=key):
            shifted = gtsam.Values(values)
            if key in (keys[0], keys[2]):
                shifted.update(key, values.atPose3(key).retract(delta))
            else:
                shifted.update(key, values.atVector(key) + delta)
            return factor.whitenedError(shifted)

        numeric = central_difference(moved, dim, step)
        tolerance = 1e-6
        np.testing.assert_allclose(jacobian[:, columns:columns + dim], numeric,
                                   atol=tolerance * max(np.abs(numeric).max(), 1e-9))
        columns += dim


def test_the_extrinsic_and_time_offset_are_recovered_from_a_moving_log():
    from qada_gtsam.experiments.imu_study import ExtrinsicStudy, extrinsic_trial

    trial = extrinsic_trial(ExtrinsicStudy(_spec(offset=0.004), trials=1, duration_s=12.0), 0)
    assert trial["converged"]
    assert np.linalg.norm(trial["rotation_error_deg"]) < 0.5  # from a guess 3 deg off
    assert abs(trial["time_offset_error_s"]) < 4 * trial["time_offset_std_s"] + 1e-4
    assert np.all(np.abs(trial["lever_arm_error_m"]) < 4 * np.asarray(trial["lever_arm_std_m"]))


def test_qada_calibrate_estimates_the_extrinsic(tmp_path, capsys):
    from qada_gtsam.imu.spec import load_imu
    from tests.helpers import qada

    bag, common, imu_file = _simulated_office_with_imu(tmp_path, "6", "4")
    assert qada("calibrate", bag, *common, "--imu", imu_file, "-o", tmp_path / "x.yaml") == 2
    assert qada("calibrate", bag, *common, "--imu", imu_file, "--estimate-extrinsic", "-o",
                tmp_path / "imu.yaml") == 0
    estimated = load_imu(tmp_path / "imu.yaml")
    assert abs(estimated.time_offset - load_imu(imu_file).time_offset) < 0.005
    assert "warning" in capsys.readouterr().err  # 6 s of a slow circle excite little


@pytest.mark.parametrize("storage", ["ros1", "sqlite3", "mcap"])
def test_the_imu_stream_round_trips_through_every_bag_format(tmp_path, storage):
    from qada_gtsam.simulated_logs import office_circle_log
    from qada_gtsam.tools.bags import Topics, read_bag, write_bag

    simulated = office_circle_log(np.random.default_rng(2), duration_s=1.0, imu=_spec())
    path = tmp_path / ("log.bag" if storage == "ros1" else "log")
    write_bag(path, simulated.log, storage=storage)
    imu = read_bag(path, Topics()).imu
    np.testing.assert_array_equal(imu.stamps_ns, simulated.log.imu.stamps_ns)
    np.testing.assert_allclose(imu.angular_velocity, simulated.log.imu.angular_velocity)
    np.testing.assert_allclose(imu.linear_acceleration, simulated.log.imu.linear_acceleration)
