"""Estimators on the raw RSS (issue 10): noise-free recovery of the intrinsics, gains, orders and
poses in every graph, a quick Monte Carlo against the RSS bound, and the commands' options."""

from __future__ import annotations

import json
from dataclasses import replace

import numpy as np
import pytest

from qada_gtsam.calibration.bench import calibrate
from qada_gtsam.evaluation import pose_errors
from qada_gtsam.experiments.calibration_study import CalibrationStudy, run_calibration_study
from qada_gtsam.experiments.measurement import true_led_map
from qada_gtsam.graphs.rss_graph import RssSettings
from qada_gtsam.model.channel import led_gains
from qada_gtsam.online.graph_tracker import track_online
from qada_gtsam.per_epoch.estimate import estimate_pose
from qada_gtsam.scenarios import load_scenario
from qada_gtsam.scenarios.trajectory import office_circle_trajectory
from qada_gtsam.simulation import simulate_observations, simulated_epochs
from qada_gtsam.smoothing.trajectory import smooth_trajectory
from tests.helpers import office_log_with_and_without_noise_level, qada

NOISE_FREE = 1e-30
BAGS = "datasets/bags"


def bench_log(true_order: float | None = None, noise_std: float = NOISE_FREE, seed: int = 3,
              noise_known: bool = True):
    """Bench epochs of a misaligned receiver seen from 4 unknown poses, its design receiver
    (``noise_known=False``: the epochs of a log without noise_std)."""
    bench = load_scenario("paper_bench")
    leds = bench.led_map(5)
    simulated = true_led_map(leds, CalibrationStudy(true_lambertian_order=true_order), 0, 0)
    rng = np.random.default_rng(seed)
    rotation, translation = bench.sample_poses(rng, count=4, tilt_rad=np.radians(20))
    sim = simulate_observations(rotation, translation, simulated, bench.receiver,
                                bench.receiver.intrinsics, noise_std, rng)
    design = bench.receiver.with_intrinsics(bench.design_intrinsics)
    if not noise_known:
        design = replace(design, noise_std=None)
    return (bench, leds, simulated_epochs(sim, leds, design, noise_std if noise_known else None),
            design)


def test_noise_free_rss_calibration_recovers_intrinsics_and_gains():
    bench, leds, epochs, design = bench_log()
    result = calibrate(epochs, design, measurement="rss")
    assert result.converged and result.measurement == "rss"
    np.testing.assert_allclose(result.intrinsics.as_vector(),
                               bench.receiver.intrinsics.as_vector(), atol=1e-10)
    truth = dict(zip(leds.ids.tolist(), led_gains(leds, bench.receiver), strict=True))
    np.testing.assert_allclose(result.gains.gains, [truth[led] for led in result.gains.led_ids],
                               rtol=1e-8)
    assert result.to_dict()["gains"]["led_ids"] == result.gains.led_ids.tolist()


def test_a_shared_order_variable_recovers_a_misspecified_led_shape():
    bench, _, epochs, design = bench_log(true_order=1.2)
    fixed = calibrate(epochs, design, measurement="rss")
    shared = calibrate(epochs, design, measurement="rss",
                       rss=RssSettings(lambertian_order="shared"))
    truth = bench.receiver.intrinsics.as_vector()
    assert shared.gains.lambertian_orders["shared"] == pytest.approx(1.2, abs=1e-8)
    np.testing.assert_allclose(shared.intrinsics.as_vector(), truth, atol=1e-10)
    assert np.max(np.abs(fixed.intrinsics.as_vector() - truth)) > 1e-6  # the wrong shape biases


def test_noise_free_rss_pose_and_trajectories_are_recovered():
    office = load_scenario("paper_office")
    rng = np.random.default_rng(0)
    trajectory = office_circle_trajectory(duration_s=1.0, rng=rng)
    leds = office.led_map(5.0)
    sim = simulate_observations(trajectory.world_R_rx, trajectory.world_t_rx, leds,
                                office.receiver, office.receiver.intrinsics, NOISE_FREE, rng)
    epochs = simulated_epochs(sim, leds, office.receiver, NOISE_FREE)
    pose = estimate_pose(epochs[0], office.receiver, measurement="rss")
    assert pose.ok
    position, _ = pose_errors([pose.world_T_rx], trajectory.world_R_rx[:1],
                              trajectory.world_t_rx[:1])
    assert position[0] < 1e-9
    smoothed = smooth_trajectory(epochs, trajectory.stamps_ns, office.receiver, measurement="rss")
    position, orientation = pose_errors(smoothed.poses, trajectory.world_R_rx,
                                        trajectory.world_t_rx)
    assert position.max() < 1e-8 and orientation.max() < 1e-8
    np.testing.assert_allclose(smoothed.gains.gains, led_gains(leds, office.receiver)[
        leds.indices_of(smoothed.gains.led_ids)], rtol=1e-7)
    for mode in ("isam2", "fixed-lag"):
        online = track_online(epochs, trajectory.stamps_ns, office.receiver, mode=mode,
                              measurement="rss", lag_s=0.2)
        position, _ = pose_errors(online.online_poses, trajectory.world_R_rx,
                                  trajectory.world_t_rx)
        # one Gauss-Newton step per update with partial relinearization: the normalized
        # differences' online trackers stop at the same 1e-4 m level on this noise-free log
        assert np.nanmax(position) < 5e-4, mode


def test_quick_rss_calibration_study_reaches_its_bound_below_the_normdiff_mcrb():
    """30 seeded bench draws at 55 dB (the acceptance run has 300, REPRODUCTION.md)."""
    result = run_calibration_study(CalibrationStudy(trials=30, measurement="rss",
                                                    moment_draws=500))
    assert result["failures"]["count"] == 0
    for quantity, ratio in (("km", 0.8), ("h", 0.6)):
        entry = result[quantity]
        assert 0.75 < entry["rmse"] / entry["rcrb_rss"] < 1.25, quantity
        assert entry["rmse"] < ratio * entry["rmcrb"], quantity
        assert entry["rcrb"] < entry["rcrb_rss"] < entry["rmcrb"], quantity


def test_misspecified_order_study_reports_the_biased_rss_bound():
    result = run_calibration_study(CalibrationStudy(trials=3, measurement="rss",
                                                    true_lambertian_order=1.2, moment_draws=200))
    assert result["h"]["rmcrb_rss"] > result["h"]["rcrb_rss"]
    assert result["settings"]["true_lambertian_order"] == 1.2


def test_rss_commands_on_the_shipped_bags(tmp_path, capsys):
    receiver = tmp_path / "calibrated.yaml"
    assert qada("calibrate", f"{BAGS}/bench_calibration", "--leds",
                f"{BAGS}/bench_calibration.leds.yaml", "--receiver",
                "datasets/receivers/paper_bench.yaml", "-o", receiver, "--measurement", "rss",
                "--json") == 0
    summary = json.loads(capsys.readouterr().out)
    assert summary["measurement"] == "rss" and len(summary["gains"]["gains"]) > 0
    assert "led_gains" in receiver.read_text()
    # the EKF refuses rss before reading the bag
    assert qada("track", f"{BAGS}/office_circle", "--leds", f"{BAGS}/office_circle.leds.yaml",
                "--receiver", receiver, "-o", tmp_path / "x.tum", "--mode", "ekf",
                "--measurement", "rss") == 2
    assert "state has no LED gains" in capsys.readouterr().err
    assert qada("montecarlo", "calibration", "--trials", "2", "--measurement", "rsx") == 2
    assert qada("bound", "pose", "--trials", "1", "--samples", "3", "--draws", "200",
                "--measurement", "rss", "--json") == 0
    bounds = json.loads(capsys.readouterr().out)
    assert bounds["position"]["rcrb"] < bounds["position"]["rcrb_rss"]


def test_measurement_tradeoff_runs_every_cell_on_the_same_draws():
    from qada_gtsam.experiments.measurement_tradeoff import TradeoffStudy, run_tradeoff

    study = TradeoffStudy(trials=2, moment_draws=200, exact_bounds=False)
    result = run_tradeoff(study)
    rows = result["rows"]
    assert set(rows) == {"matched", "order 1.2, assumed 1", "sigma_kappa 0.0667"}
    assert "rss, sigma_kappa ignored" in rows["sigma_kappa 0.0667"]
    assert "rss, sigma_kappa ignored" not in rows["matched"]
    assert rows["order 1.2, assumed 1"]["rss"]["bound_name"] == "rmcrb_rss"
    for cells in rows.values():
        for quantity in ("km", "h"):
            winner = cells["winner"][quantity]
            assert all(cells[winner][quantity]["rmse"] <= cell[quantity]["rmse"]
                       for name, cell in cells.items() if name != "winner")
    # a wrong, fixed order biases the RSS calibration far beyond the normalized differences
    order = rows["order 1.2, assumed 1"]
    assert order["rss"]["h"]["rmse"] > 3 * order["normdiff"]["h"]["rmse"]


def test_an_unknown_noise_level_is_estimated_from_the_normalized_differences():
    """Without noise_std the RSS factors still weigh right against priors: the calibration with
    a gain prior and the smoother with its motion prior match the runs that know sigma_eta."""
    sigma = load_scenario("paper_bench").noise_std(55.0)
    _, leds, known, design = bench_log(noise_std=sigma)
    _, _, unknown, _ = bench_log(noise_std=sigma, noise_known=False)
    assert unknown[0].raw.noise_std is None and not unknown[0].noise_known
    settings = RssSettings(gain_prior=0.05)
    with_sigma = calibrate(known, design, measurement="rss", rss=settings, led_map=leds)
    without = calibrate(unknown, design, measurement="rss", rss=settings, led_map=leds)
    np.testing.assert_allclose(without.intrinsics.as_vector(), with_sigma.intrinsics.as_vector(),
                               atol=0.1 * np.sqrt(with_sigma.covariance[2, 2]))
    np.testing.assert_allclose(np.sqrt(np.diag(without.covariance)),
                               np.sqrt(np.diag(with_sigma.covariance)), rtol=0.25)

    office, trajectory, known, unknown = office_log_with_and_without_noise_level()
    errors = []
    for run in (known, unknown):
        smoothed = smooth_trajectory(run, trajectory.stamps_ns, office.receiver, measurement="rss")
        errors.append(pose_errors(smoothed.poses, trajectory.world_R_rx, trajectory.world_t_rx)[0])
    assert np.sqrt(np.mean(errors[1] ** 2)) < 1.2 * np.sqrt(np.mean(errors[0] ** 2))
