"""The OpenCV baselines (PnP and BAS) and the QADA-to-pinhole mapping."""

from __future__ import annotations

import gtsam
import numpy as np
import pytest

from qada_gtsam import Intrinsics, spot_centers, spot_to_mu
from qada_gtsam.baselines.bas_calibration import bas_calibrate
from qada_gtsam.baselines.camera import camera_matrix, intrinsics_from_camera_matrix, spots_to_image
from qada_gtsam.baselines.pnp import camera_pose
from qada_gtsam.epoch import EpochObservation
from qada_gtsam.scenarios import load_scenario
from tests.helpers import bench_epochs, office_epochs


def test_camera_matrix_projects_leds_onto_the_mapped_spots():
    k = Intrinsics(4e-4, -2e-4, 2.9e-3)
    np.testing.assert_allclose(intrinsics_from_camera_matrix(camera_matrix(k)).as_vector(),
                               k.as_vector(), rtol=1e-12)
    pose = gtsam.Pose3(gtsam.Rot3.RzRyRx(0.1, -0.2, 0.3), gtsam.Point3(0.1, 0.2, 0.0))
    leds = np.asarray(pose.transformFrom(np.array([[0.1, -0.2, 1.5], [0.3, 0.1, 2.0]]).T)).T
    p_rx = np.asarray(pose.transformTo(leds.T)).T
    projected = (p_rx @ camera_matrix(k).T)[:, :2] / p_rx[:, 2:3]
    np.testing.assert_allclose(projected, spots_to_image(spot_centers(pose, leds, k)), atol=1e-9)


@pytest.mark.parametrize(("solver", "refine"), [("sqpnp", False), ("sqpnp", True),
                                                ("iterative", False), ("ippe", False)])
def test_pose_baselines_recover_noise_free_truth(solver, refine):
    office, epochs, rotation, translation = office_epochs(30, noise_free=True)
    checked = 0
    for epoch, r, t in zip(epochs, rotation, translation, strict=True):
        if len(epoch) < 4:
            continue
        result = camera_pose(epoch, office.receiver.intrinsics, office.receiver.aperture_radius,
                             solver=solver, refine=refine)
        assert result.ok, result.reason
        truth = gtsam.Pose3(gtsam.Rot3(r), gtsam.Point3(*t))
        assert np.abs(truth.localCoordinates(result.world_T_rx)).max() < 1e-6
        checked += 1
    assert checked > 20


def test_epnp_recovers_truth_for_non_coplanar_leds():
    rng = np.random.default_rng(3)
    pose = gtsam.Pose3(gtsam.Rot3.RzRyRx(0.2, -0.1, 0.4), gtsam.Point3(0.3, -0.2, 0.1))
    in_rx = np.column_stack([rng.uniform(-0.5, 0.5, (12, 2)), rng.uniform(1.0, 2.0, 12)])
    leds = np.asarray(pose.transformFrom(in_rx.T)).T
    k = Intrinsics(3e-4, 1e-4, 3e-3)
    t = spot_to_mu(spot_centers(pose, leds, k), 2.5e-3)
    epoch = EpochObservation(np.arange(12), leds, t, np.full(12, 1e12), True)
    result = camera_pose(epoch, k, 2.5e-3, solver="epnp")
    assert result.ok, result.reason
    assert np.abs(pose.localCoordinates(result.world_T_rx)).max() < 1e-6


@pytest.mark.parametrize("solver", ["epnp", "sqpnp", "ippe", "iterative"])
def test_no_solver_returns_a_wrong_pose_as_good_on_the_planar_bench(solver):
    """EPnP returns the mirror solution of planar targets; the reprojection check must catch it."""
    bench = load_scenario("paper_bench")
    for seed in range(4):
        epochs, rotation, translation = bench_epochs(seed, snr_db=65.0)
        for epoch, r, t in zip(epochs, rotation, translation, strict=True):
            result = camera_pose(epoch, bench.receiver.intrinsics, bench.receiver.aperture_radius,
                                 solver=solver)
            if result.ok:
                truth = gtsam.Pose3(gtsam.Rot3(r), gtsam.Point3(*t))
                assert np.abs(truth.localCoordinates(result.world_T_rx)).max() < 0.05


def test_gross_pnp_failures_are_reported_not_returned_as_good():
    office, epochs, _, _ = office_epochs(5, noise_free=True)
    epoch = epochs[0]
    scrambled = EpochObservation(epoch.led_ids, epoch.led_positions[::-1], epoch.t, epoch.snr, True)
    result = camera_pose(scrambled, office.receiver.intrinsics, office.receiver.aperture_radius)
    assert not result.ok
    assert ("reprojection check failed" in result.reason
            or "puts an LED behind the receiver" in result.reason)
    few = camera_pose(epoch.subset(np.arange(2)), office.receiver.intrinsics,
                      office.receiver.aperture_radius)
    assert not few.ok and "needs 3" in few.reason
    with pytest.raises(ValueError, match="solver"):
        camera_pose(epoch, office.receiver.intrinsics, office.receiver.aperture_radius, solver="x")


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_bas_calibration_recovers_noise_free_truth(seed):
    bench = load_scenario("paper_bench")
    epochs, _, _ = bench_epochs(seed)
    result = bas_calibrate(epochs, bench.receiver.with_intrinsics(bench.design_intrinsics))
    assert result.ok, result.reason
    truth = bench.receiver.intrinsics.as_vector()
    np.testing.assert_allclose(result.intrinsics.as_vector(), truth, atol=1e-9 * truth[2])


def test_bas_calibration_failures_have_reasons():
    bench = load_scenario("paper_bench")
    epochs, _, _ = bench_epochs(0)
    one_view = bas_calibrate(epochs[:1], bench.receiver)
    assert not one_view.ok and "needs 2 views" in one_view.reason
    rng = np.random.default_rng(0)
    lifted = [EpochObservation(e.led_ids, e.led_positions + np.column_stack(
        [np.zeros((len(e), 2)), rng.uniform(0, 0.1, len(e))]), e.t, e.snr, True) for e in epochs]
    assert "coplanar" in bas_calibrate(lifted, bench.receiver).reason


def test_quick_comparison_runs_every_method_on_the_same_draws():
    from qada_gtsam.experiments.comparison import compare_calibration, compare_pose

    calibration = compare_calibration(snrs=(55.0,), trials=4)
    row = calibration["rows"]["55"]
    assert set(row["methods"]) == {"lsm", "lsm-weighted", "bas"}
    assert row["common_draws"] == row["draws"] == 4
    assert set(row["ratios"]) == {"lsm/bas", "lsm-weighted/bas"}
    pose = compare_pose(powers=(5.0,), trials=1, samples=20)
    row = pose["rows"]["5"]
    assert set(row["methods"]) == {"LSM", "LSM-weighted", "LSM-K", "LSM-X", "BAS", "PnP"}
    # the proposed estimator beats PnP on the office path at 5 W (issue 4)
    assert row["ratios"]["LSM/PnP"]["position"] < 1.0
    assert row["ratios"]["LSM/PnP"]["orientation"] < 1.0


def test_study_methods_are_checked_per_study():
    from qada_gtsam.experiments.calibration_study import CalibrationStudy
    from qada_gtsam.experiments.pose_study import PoseStudy

    assert CalibrationStudy(method="bas").method == "bas"
    with pytest.raises(ValueError, match="pnp estimates poses, not intrinsics"):
        CalibrationStudy(method="pnp")
    with pytest.raises(ValueError, match="method must be one of"):
        CalibrationStudy(method="zhang")
    assert PoseStudy(method="pnp", pnp_solver="epnp").pnp_solver == "epnp"
    with pytest.raises(ValueError, match="pnp_solver"):
        PoseStudy(method="pnp", pnp_solver="dlt")
