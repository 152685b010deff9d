"""A level floor (issue 28, :mod:`qada_gtsam.factors.level_floor`): the prior on each pose's
height and the bound on its tilt, their Jacobians, the same prior in the GTSAM graphs and the
batched smoother, and ``--height`` on the command line."""

from __future__ import annotations

import gtsam
import numpy as np
import pytest

from qada_gtsam.factors.level_floor import LevelFloor, level_floor_errors
from qada_gtsam.rss_log import log_epochs
from qada_gtsam.simulated_logs import office_circle_log
from tests.helpers import central_difference, qada


def _tilted(tilt_deg: float, heading: float = 0.7, azimuth: float = 0.3) -> gtsam.Pose3:
    """A pose with its boresight ``tilt_deg`` from the world's up, at 0.31 m."""
    axis = np.array([np.cos(azimuth), np.sin(azimuth), 0.0])
    rotation = gtsam.Rot3.Rodrigues(axis * np.radians(tilt_deg)).compose(gtsam.Rot3.Rz(heading))
    return gtsam.Pose3(rotation, np.array([1.0, 2.0, 0.31]))


@pytest.mark.parametrize("floor", [LevelFloor(0.30, 0.004), LevelFloor(0.30, 0.004, np.radians(3.0))])
@pytest.mark.parametrize("tilt_deg", [0.5, 7.0, 30.0])
def test_the_jacobians_are_the_numerical_ones(floor, tilt_deg):
    pose = _tilted(tilt_deg)

    def error(delta):
        moved = pose.retract(delta)
        return floor.errors(moved.rotation().matrix()[None], np.asarray(moved.translation())[None],
                            False)[0][0]

    _, jacobian = floor.errors(pose.rotation().matrix()[None], np.asarray(pose.translation())[None])
    np.testing.assert_allclose(jacobian[0], central_difference(error, 6, 1e-7), atol=1e-6)


def test_the_tilt_bound_pulls_only_beyond_it():
    floor = LevelFloor(0.31, 0.004, np.radians(3.0))
    errors = [floor.errors(_tilted(t).rotation().matrix()[None], np.array([[0, 0, 0.31]]))[0][0]
              for t in (0.0, 2.9, 3.3, 10.0)]
    assert errors[0][1] == 0.0 and errors[1][1] == 0.0
    assert 0.5 < errors[2][1] < errors[3][1]  # 0.3 degree past a 3 degree bound: over 1 std
    assert all(e[0] == 0.0 for e in errors)


def test_parse_and_refuse():
    assert LevelFloor.parse("0.30+-0.005") == LevelFloor(0.30, 0.005)
    assert LevelFloor.parse(" 1.2 ± 1e-3", 2.0) == LevelFloor(1.2, 1e-3, np.radians(2.0))
    assert LevelFloor.parse("0.3+/-.01").height_std_m == 0.01
    for text in ("0.30", "0.30+-0", "0.30+--0.1", "z+-0.1"):
        with pytest.raises(ValueError):
            LevelFloor.parse(text)
    with pytest.raises(ValueError, match="tilt bound"):
        LevelFloor(0.3, 0.01, np.radians(95.0))


def test_the_factor_is_the_batched_function():
    floor = LevelFloor(0.30, 0.002, np.radians(2.0))
    pose = _tilted(6.0)
    values = gtsam.Values()
    values.insert(7, pose)
    factor = floor.factor(7)
    error, _ = level_floor_errors(floor, pose.rotation().matrix()[None],
                                  np.asarray(pose.translation())[None])
    assert np.isclose(factor.error(values), 0.5 * np.sum(error**2))
    assert factor.linearize(values).jacobian()[0].shape == (2, 6)


def _ground_robot(seed: int, duration_s: float, power_w: float = 5.0):
    simulated = office_circle_log(np.random.default_rng(seed), duration_s=duration_s,
                                  power_w=power_w, path="ground-robot")
    return simulated, log_epochs(simulated.log, simulated.led_map, simulated.receiver)


def test_the_ground_robot_stays_at_its_height_and_under_two_degrees():
    simulated, _ = _ground_robot(1, 30.0)
    truth = simulated.log.ground_truth
    tilt = np.degrees(np.arccos(truth.world_R_rx[:, 2, 2]))
    assert np.all(truth.world_t_rx[:, 2] == 0.30) and tilt.max() < 2.0
    speed = np.linalg.norm(np.diff(truth.world_t_rx, axis=0), axis=1) * 50.0
    assert abs(speed.mean() - 0.5) < 0.02


def test_the_batched_smoother_solves_the_graph_with_the_floor():
    from qada_gtsam.smoothing.trajectory import smooth_trajectory

    simulated, data = _ground_robot(2, 3.0)
    floor = LevelFloor(0.30, 0.003, np.radians(4.0))
    answers = {solver: smooth_trajectory(data.epochs, data.stamps_ns, simulated.receiver,
                                         solver=solver, pose_covariances=True,
                                         level_floor=floor, reference_tolerance=1e-12)
               for solver in ("batched", "graph")}
    batched, graph = answers["batched"], answers["graph"]
    for one, other in zip(batched.poses, graph.poses, strict=True):
        assert np.linalg.norm(one.translation() - other.translation()) < 1e-6
    np.testing.assert_allclose(np.array(batched.pose_covariances),
                               np.array(graph.pose_covariances), rtol=1e-4, atol=1e-12)


def test_the_height_prior_holds_the_height_and_its_std():
    from qada_gtsam.smoothing.trajectory import smooth_trajectory

    simulated, data = _ground_robot(3, 6.0, power_w=1.0)
    floor = LevelFloor(0.30, 0.002)
    free = smooth_trajectory(data.epochs, data.stamps_ns, simulated.receiver,
                             pose_covariances=True)
    held = smooth_trajectory(data.epochs, data.stamps_ns, simulated.receiver,
                             pose_covariances=True, level_floor=floor)

    def z_std(estimate):
        # the world z variance of the position: R Sigma_v R^T
        return np.sqrt(np.mean([(p.rotation().matrix() @ c[3:6, 3:6] @ p.rotation().matrix().T)[2, 2]
                                for p, c in zip(estimate.poses, estimate.pose_covariances,
                                                strict=True)]))

    heights = np.array([p.translation()[2] for p in held.poses])
    assert z_std(held) < 0.0021 < z_std(free)
    assert np.sqrt(np.mean((heights - 0.30) ** 2)) < 3 * z_std(held)


def test_qada_track_and_survey_take_height(tmp_path, capsys):
    assert qada("simulate", "paper_office", "--path", "ground-robot", "-o", tmp_path / "robot",
                "--duration-s", "3", "--seed", "4") == 0
    common = [tmp_path / "robot", "--leds", tmp_path / "robot.leds.yaml", "--receiver",
              tmp_path / "robot.receiver.yaml"]
    capsys.readouterr()
    assert qada("track", *common, "-o", tmp_path / "t.tum", "--height", "0.30+-0.003",
                "--tilt-max", "3") == 0
    assert qada("track", *common, "-o", tmp_path / "e.tum", "--height", "0.30+-0.003",
                "--mode", "ekf") == 2
    assert "--mode ekf does not take it" in capsys.readouterr().err
    assert qada("track", *common, "-o", tmp_path / "u.tum", "--tilt-max", "3") == 2
    assert "--tilt-max goes with --height" in capsys.readouterr().err
    assert qada("track", *common, "-o", tmp_path / "b.tum", "--height", "0.30") == 2
    assert "Z+-S" in capsys.readouterr().err
    assert qada("bound", "survey", *common, "--position-std", "0.01", "--height",
                "0.30+-0.002", "--json") == 0
    assert qada("survey", *common, "--position-std", "0.01", "--height", "0.30+-0.002",
                "-o", tmp_path / "refined.yaml") == 0
    assert (tmp_path / "refined.yaml").exists()
