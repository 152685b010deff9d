"""Benchmark machinery (issue 8): the references give our answers, and `qada bench --quick` runs.

Speed targets are measured by `qada bench` (BENCHMARKS.md), never asserted here."""

from __future__ import annotations

import gtsam
import numpy as np
import pytest

from qada_gtsam.assessment.covariance import estimator_covariance
from qada_gtsam.baselines.dense_gauss_newton import dense_gauss_newton_calibration
from qada_gtsam.benchmarks.calibration_scaling import bench_draw
from qada_gtsam.benchmarks.pose_throughput import office_path_epochs
from qada_gtsam.calibration.bench import calibrate, pose_key
from qada_gtsam.model.measurement import predict_mu
from qada_gtsam.per_epoch.batched_pose import estimate_poses_batched
from qada_gtsam.per_epoch.reference_graph import reference_pose_graph


def test_the_dense_reference_reaches_our_calibration():
    epochs, design = bench_draw(12, seed=3)
    ours = calibrate(epochs, design, weighting="unweighted")
    dense = dense_gauss_newton_calibration(epochs, design)
    assert ours.converged and dense.converged
    np.testing.assert_allclose(dense.intrinsics.as_vector(), ours.intrinsics.as_vector(),
                               atol=1e-11)


@pytest.mark.parametrize("weighting", ["sigma", "unweighted"])
def test_the_linear_time_intrinsics_covariance_equals_the_dense_one(weighting):
    from qada_gtsam.factors.normdiff import NormDiffModel, Weighting

    epochs, design = bench_draw(8, seed=4)
    result = calibrate(epochs, design, weighting=weighting)
    graph, values = gtsam.NonlinearFactorGraph(), gtsam.Values()
    from qada_gtsam.calibration.bench import INTRINSICS_KEY
    from qada_gtsam.factors.normdiff_factors import pose_intrinsics_factor

    values.insert(INTRINSICS_KEY, result.intrinsics.as_vector())
    models = []
    for slot, (index, pose) in enumerate(zip(result.used_epochs, result.poses, strict=True)):
        model = NormDiffModel(epochs[index], design.aperture_radius, design.noise_correlation,
                              Weighting(weighting))
        models.append(model)
        values.insert(pose_key(slot), pose)
        graph.add(pose_intrinsics_factor(pose_key(slot), INTRINSICS_KEY, model))
    jacobian, _ = graph.linearize(values).jacobian()
    mus = [predict_mu(p.rotation().matrix(), np.asarray(p.translation()), m.epoch.led_positions,
                      result.intrinsics.as_vector(), design.aperture_radius).mu
           for m, p in zip(models, result.poses, strict=True)]
    dense, _, _ = estimator_covariance(jacobian, models, mus)
    np.testing.assert_allclose(result.covariance, dense[:3, :3], rtol=1e-4,
                               atol=1e-6 * np.max(np.diag(dense[:3, :3])))


def test_batched_poses_equal_the_reference_graphs():
    epochs, receiver = office_path_epochs(60, seed=2)
    batched = estimate_poses_batched(epochs, receiver)
    assert batched.ok.all()
    for index, epoch in enumerate(epochs):
        single = reference_pose_graph(epoch, receiver)
        other = gtsam.Pose3(gtsam.Rot3(batched.world_R_rx[index]),
                            gtsam.Point3(*batched.world_t_rx[index]))
        assert np.max(np.abs(single.world_T_rx.localCoordinates(other))) < 1e-5


@pytest.mark.parametrize("weighting", ["sigma", "unweighted"])
def test_batched_covariances_equal_the_reference_graphs(weighting):
    """The information inverse (sigma) and the sandwich (unweighted, eq. 20's Sigma)."""
    epochs, receiver = office_path_epochs(12, seed=5)
    batched = estimate_poses_batched(epochs, receiver, weighting=weighting, covariances=True)
    for index, epoch in enumerate(epochs):
        single = reference_pose_graph(epoch, receiver, weighting=weighting)
        np.testing.assert_allclose(batched.covariances[index], single.covariance, rtol=1e-4,
                                   atol=1e-8 * np.max(np.diag(single.covariance)))


def test_a_singular_homography_falls_back_to_the_closed_form():
    """4 LEDs of which two coincide (with their observations) leave the plane-to-image
    homography undetermined (a singular system raised LinAlgError before)."""
    from qada_gtsam.per_epoch.batched_pose import homography_poses
    from qada_gtsam.per_epoch.padding import PaddedEpochs

    epochs, receiver = office_path_epochs(1, seed=2)
    epoch = epochs[0].subset(np.arange(4))
    positions, t = epoch.led_positions.copy(), epoch.t.copy()
    positions[3], t[3] = positions[0], t[0]
    degenerate = type(epoch)(epoch.led_ids, positions, t, epoch.snr, epoch.noise_known)
    from qada_gtsam.factors.normdiff import Weighting
    from qada_gtsam.per_epoch.padding import pad_epochs

    padded: PaddedEpochs = pad_epochs([degenerate], receiver.intrinsics.model_vector(), receiver,
                                      Weighting.SIGMA)
    plane = (np.eye(3), positions.mean(axis=0))
    *_, determined = homography_poses(padded, plane)
    assert not determined[0]
    estimate_poses_batched([degenerate, *epochs], receiver)  # no LinAlgError


def test_batched_poses_flag_epochs_without_enough_leds():
    epochs, receiver = office_path_epochs(10, seed=2)
    epochs = [epochs[0].subset(np.arange(2)), *epochs[1:], epochs[0].subset(np.arange(0))]
    batched = estimate_poses_batched(epochs, receiver)
    assert not batched.ok[0] and not batched.ok[-1] and batched.ok[1:-1].all()


def test_quick_bench_reports_every_key_and_target(capsys):
    import json

    from typer.testing import CliRunner

    from qada_gtsam.tools.cli import app

    result = CliRunner().invoke(app, ["bench", "--quick", "--json"])
    assert result.exit_code == 0, result.output
    data = json.loads(result.output)
    for section, key in (("calibration_scaling", "speedup_at_max_nt"),
                         ("calibration_scaling", "exponent_ours"),
                         ("calibration_scaling", "exponent_dense"),
                         ("pose_throughput", "ours_per_s"), ("pose_throughput", "batched_per_s"),
                         ("pose_throughput", "sqpnp_per_s"), ("streaming", "ekf_ms_median"),
                         ("streaming", "isam2_ms_median"), ("streaming", "fixed_lag_ms_median"),
                         ("montecarlo", "speedup_2proc"), ("as_built_calibration", "paper_s"),
                         ("as_built_calibration", "as_built_s")):
        assert data[section][key] > 0, (section, key)
    assert data["pose_throughput"]["batched_vs_ours_max_difference"] < 1e-5
    assert data["montecarlo"]["same_results"]
    assert all(row["max_intrinsics_difference_m"] < 1e-10
               for row in data["calibration_scaling"]["rows"] if "dense_s" in row)
    assert data["as_built_calibration"]["as_built_max_error_in_std"] < 5
    assert data["as_built_calibration"]["paper_fit_flagged"]
    long = data["long_logs"]
    for row in long["rows"]:
        assert row["import"]["epochs"] == row["epochs"]
        assert row["smooth_graph"]["difference"]["max_position_m"] < 1e-6
        assert row["smooth_graph"]["difference"]["max_rotation_rad"] < 1e-6
        for mode in ("isam2", "fixed-lag", "ekf"):
            assert row[mode]["latency_ms"]["median"] > 0
            # CPU time of the update: at most the wall time on each of the 2 cores
            cpu = row[mode]["latency_ms"]["cpu"]
            assert 0 < cpu["median"] <= 2.05 * row[mode]["latency_ms"]["median"]
    assert long["cut_off"]["fraction_read"] >= 0.4 and long["cut_off"]["unreadable_counted"] > 0
    assert data["inertial"]["isam2_imu_ms_median"] > 0
    assert data["inertial"]["ekf_imu_real_time_factor"] > 0
    scale = data["imu_scale"]  # issue 27: the banded inertial smoother is the graph's answer
    assert scale["inertial_graph_max_position_m"] < 1e-6
    assert scale["inertial_graph_max_rotation_rad"] < 1e-6
    assert scale["sqpnp_per_s_before"] > 0 and scale["sqpnp_per_s_after"] > 0
    for row in scale["rows"]:
        for name in ("inertial", "smooth"):
            assert row[name]["seconds"] > 0 and row[name]["peak_mb"] > 0
    assert scale["extrinsic_difference_in_std_max"] < 0.01
    assert all(row["survey"]["refined_rms_error_m"] > 0 for row in scale["rows"])
    assert len(data["targets"]) == 36
    hall = data["hall_survey"]
    for name in ("single", "dask_1", "dask_2"):
        assert hall["rows"][name]["seconds"] > 0 and hall["rows"][name]["peak_mb"] > 0
    # the same problem in parts and joined: the same map to rounding
    assert hall["max_led_difference_m"] < 1e-9
    assert hall["led_system_mb"] > 0
    for row in long["rows"]:
        for mode in ("isam2", "fixed-lag"):
            drift = row["drift"][mode]
            assert drift["yardstick_ms"]["median"] > 0
            assert drift["drift_corrected_last_over_first"] == pytest.approx(
                drift["update_last_over_first"] / drift["yardstick_last_over_first"])


def test_the_update_clock_times_its_yardstick_between_updates():
    from qada_gtsam.online.update_clock import UpdateClock

    calls = []
    clock = UpdateClock(5, yardstick=lambda: calls.append(sum(range(10_000))), every=2)
    for index in range(5):
        clock.start()
        sum(range(10_000))
        clock.stop(index)
    assert len(calls) == 3
    np.testing.assert_array_equal(np.isfinite(clock.yardstick_ms), [1, 0, 1, 0, 1])
    assert np.all(clock.wall_ms > 0) and np.all(clock.cpu_ms >= 0)
