"""The receiver as built: quadrant gains, dead cross, extended luminaires (model, Jacobians,
simulator against an independent integration, calibration, fit test, files)."""

from __future__ import annotations

import gtsam
import numpy as np
import pytest

from qada_gtsam.assessment.fit_test import fit_test
from qada_gtsam.calibration.bench import calibrate
from qada_gtsam.config import LedMap, ReceiverSpec, load_led_map, load_receiver, save_led_map, save_receiver
from qada_gtsam.epoch import NoiseLevel
from qada_gtsam.factors.normdiff import NormDiffModel
from qada_gtsam.factors.normdiff_factors import pose_intrinsics_factor
from qada_gtsam.intrinsics import Intrinsics, ParameterSelection
from qada_gtsam.model.aperture import overlap_areas
from qada_gtsam.model.channel import channel_gain_jacobians
from qada_gtsam.model.measurement import predict_mu
from qada_gtsam.model.spot_model import Luminaires, predict_areas
from qada_gtsam.scenarios import load_scenario
from qada_gtsam.simulation import AsBuiltTruth, simulate_observations, simulated_epochs

L = 2.5e-3
THETA = np.array([2e-4, -1e-4, 3.1e-3, 1.012, 0.985, 1.02, 40e-6])
LEDS = np.array([[0.5, 0.5, 2.5], [0.0, -0.4, 2.5], [-0.5, 0.2, 2.4], [0.3, -0.2, 2.6]])
DOWN = np.tile([0.0, 0.0, -1.0], (4, 1))


def _pose(xi: np.ndarray | None = None) -> gtsam.Pose3:
    pose = gtsam.Pose3(gtsam.Rot3.RzRyRx(0.1, -0.2, 0.3), gtsam.Point3(0.2, 0.1, 0.0))
    return pose if xi is None else pose.retract(xi)


def _mu(pose: gtsam.Pose3, theta: np.ndarray, luminaires: Luminaires | None) -> np.ndarray:
    return predict_mu(pose.rotation().matrix(), np.asarray(pose.translation()), LEDS, theta, L,
                      luminaires=luminaires).mu


def grid_areas(spot: np.ndarray, radius: float, gap: float, points: int = 2001) -> np.ndarray:
    """Quadrant areas by counting grid points of the aperture disc in each quadrant region
    (independent of the closed form)."""
    u = np.linspace(-radius, radius, points)
    x, y = np.meshgrid(u + spot[0], u + spot[1], indexing="ij")
    cell = (u[1] - u[0]) ** 2
    inside = (x - spot[0]) ** 2 + (y - spot[1]) ** 2 <= radius**2
    half = gap / 2
    regions = [(x > half) & (y > half), (x < -half) & (y > half), (x < -half) & (y < -half),
               (x > half) & (y < -half)]
    return np.array([np.count_nonzero(inside & region) * cell for region in regions])


def test_the_ideal_parameter_vector_is_the_papers_closed_form_exactly():
    rng = np.random.default_rng(0)
    rotation = np.stack([gtsam.Rot3.Expmap(0.2 * rng.standard_normal(3)).matrix()
                         for _ in range(5)])
    translation = 0.3 * rng.standard_normal((5, 3))
    k = np.array([3e-4, -2e-4, 2.9e-3])
    paper = predict_mu(rotation, translation, LEDS, k, L, jacobians=True)
    ideal = predict_mu(rotation, translation, LEDS, np.r_[k, 1.0, 1.0, 1.0, 0.0], L, jacobians=True)
    np.testing.assert_allclose(ideal.mu, paper.mu, atol=1e-14)
    np.testing.assert_allclose(ideal.d_mu_d_pose, paper.d_mu_d_pose, atol=1e-12)
    np.testing.assert_allclose(ideal.d_mu_d_intrinsics[..., :3], paper.d_mu_d_intrinsics,
                               rtol=1e-12, atol=1e-9)
    assert Intrinsics(*k).model_vector().shape == (3,)  # an ideal receiver keeps the closed form


@pytest.mark.parametrize("spot", [(0.0, 0.0), (4e-4, -7e-4), (-1.9e-3, 1.1e-3), (2.2e-3, 2e-4)])
@pytest.mark.parametrize("gap", [0.0, 40e-6, 100e-6])
def test_dead_cross_areas_match_a_numeric_integration_over_the_aperture(spot, gap):
    closed = overlap_areas(np.array(spot), L, gap)
    np.testing.assert_allclose(closed, grid_areas(np.array(spot), L, gap), rtol=3e-3,
                               atol=2e-3 * np.pi * L**2 / 4)


def test_the_simulated_rss_of_an_as_built_receiver_match_a_numeric_integration():
    """The simulator's noiseless quadrant shares against grid areas times the gains: an error in
    the model cannot hide by being copied into the data."""
    bench = load_scenario("paper_bench")
    leds = bench.led_map()
    truth = AsBuiltTruth((1.0, 1.015, 0.99, 1.008), 60e-6)
    intrinsics = truth.receiver_intrinsics(bench.receiver.intrinsics)
    rotation, translation = bench.sample_poses(np.random.default_rng(4), count=2)
    sim = simulate_observations(rotation, translation, leds, bench.receiver, intrinsics, 1e-30,
                                np.random.default_rng(5))
    gains = np.array(truth.quadrant_gains)
    checked = 0
    for pose, led in zip(*np.nonzero(sim.usable), strict=True):
        if checked == 6:
            break
        expected = gains * grid_areas(sim.spots[pose, led], L, truth.quadrant_gap, 1201)
        share = sim.mean_rss[pose, led] / sim.mean_rss[pose, led].sum()
        np.testing.assert_allclose(share, expected / expected.sum(), atol=2e-3)
        checked += 1
    assert checked == 6


def test_the_luminaire_rule_matches_a_fine_average_over_the_emitting_disc():
    radius = np.array([0.05, 0.03, 0.0, 0.08])
    luminaires = Luminaires(radius, DOWN)
    pose = _pose()
    rule = predict_areas(pose.rotation().matrix(), np.asarray(pose.translation()), LEDS, THETA, L,
                         luminaires=luminaires).areas
    # independent: a fine polar grid over each disc, point-source areas averaged by area
    rings, angles = np.meshgrid((np.arange(60) + 0.5) / 60, np.arange(90) * 2 * np.pi / 90)
    weights = rings.ravel() / rings.sum()
    unit = np.stack([rings.ravel() * np.cos(angles.ravel()),
                     rings.ravel() * np.sin(angles.ravel()), 0 * rings.ravel()], axis=-1)
    for row in range(4):
        points = LEDS[row] + radius[row] * unit
        areas = predict_areas(pose.rotation().matrix(), np.asarray(pose.translation()), points,
                              THETA, L).areas
        np.testing.assert_allclose(rule[row], weights @ areas, rtol=2e-5)


@pytest.mark.parametrize("with_luminaires", [False, True])
def test_as_built_mu_jacobians_match_central_differences(with_luminaires):
    luminaires = Luminaires(np.array([0.03, 0.0, 0.05, 0.02]), DOWN) if with_luminaires else None
    pose = _pose()
    prediction = predict_mu(pose.rotation().matrix(), np.asarray(pose.translation()), LEDS, THETA,
                            L, jacobians=True, luminaires=luminaires)
    steps = np.array([1e-7, 1e-7, 1e-7, 1e-6, 1e-6, 1e-6, 1e-7])
    numeric = np.stack([(_mu(pose, THETA + step * np.eye(7)[j], luminaires)
                         - _mu(pose, THETA - step * np.eye(7)[j], luminaires)) / (2 * step)
                        for j, step in enumerate(steps)], axis=-1)
    np.testing.assert_allclose(prediction.d_mu_d_intrinsics, numeric, rtol=1e-5, atol=1e-4)
    numeric_pose = np.stack([(_mu(_pose(1e-6 * np.eye(6)[j]), THETA, luminaires)
                              - _mu(_pose(-1e-6 * np.eye(6)[j]), THETA, luminaires)) / 2e-6
                             for j in range(6)], axis=-1)
    np.testing.assert_allclose(prediction.d_mu_d_pose, numeric_pose, rtol=1e-5, atol=1e-7)


def test_as_built_channel_gain_jacobians_match_central_differences():
    leds = LedMap(np.arange(4), LEDS, DOWN, np.ones(4), np.ones(4), radii=np.array([0.03, 0, 0.05, 0]))
    receiver = ReceiverSpec(aperture_radius=L, qpd_radius=5e-3)
    pose = _pose()

    def gains(p, theta):
        return channel_gain_jacobians(p.rotation().matrix(), np.asarray(p.translation()), leds,
                                      theta, receiver).h

    channel = channel_gain_jacobians(pose.rotation().matrix(), np.asarray(pose.translation()),
                                     leds, THETA, receiver)
    scale = np.abs(channel.h).max()
    steps = np.array([1e-7, 1e-7, 1e-7, 1e-6, 1e-6, 1e-6, 1e-7])
    numeric = np.stack([(gains(pose, THETA + s * np.eye(7)[j]) - gains(pose, THETA - s * np.eye(7)[j]))
                        / (2 * s) for j, s in enumerate(steps)], axis=-1)
    np.testing.assert_allclose(channel.d_h_d_intrinsics, numeric, atol=1e-5 * scale / 1e-3)
    numeric_pose = np.stack([(gains(_pose(1e-6 * np.eye(6)[j]), THETA)
                              - gains(_pose(-1e-6 * np.eye(6)[j]), THETA)) / 2e-6
                             for j in range(6)], axis=-1)
    np.testing.assert_allclose(channel.d_h_d_pose, numeric_pose, atol=1e-6 * scale)


def _as_built_bench(seed: int, poses: int, snr_db: float | None, truth: AsBuiltTruth):
    bench = load_scenario("paper_bench")
    leds = bench.led_map()
    intrinsics = truth.receiver_intrinsics(bench.receiver.intrinsics)
    design = bench.receiver.with_intrinsics(bench.design_intrinsics)
    noise = 1e-30 if snr_db is None else bench.noise_std(snr_db)
    rng = np.random.default_rng(seed)
    rotation, translation = bench.sample_poses(rng, count=poses, tilt_rad=np.radians(20))
    sim = simulate_observations(rotation, translation, leds, bench.receiver, intrinsics, noise, rng)
    return simulated_epochs(sim, leds, design, noise), design, intrinsics


def test_the_factor_jacobian_over_a_parameter_selection_matches_central_differences():
    epochs, design, _ = _as_built_bench(1, 2, 55.0, AsBuiltTruth((1.0, 1.01, 0.99, 1.0), 30e-6))
    epoch = max(epochs, key=len)
    selection = ParameterSelection.of(design.intrinsics, "as-built")
    factor = pose_intrinsics_factor(1, 2, NormDiffModel(epoch, L, design.noise_correlation),
                                    selection)
    pose = gtsam.Pose3(gtsam.Rot3.RzRyRx(0.05, 0.3, -0.1), gtsam.Point3(0.1, -0.2, 0.0))
    x = selection.start() + np.array([1e-5, 2e-5, -1e-5, 0.01, -0.01, 0.005, 3e-5])

    def error(p, vector):
        values = gtsam.Values()
        values.insert(1, p)
        values.insert(2, vector)
        return factor.whitenedError(values)

    values = gtsam.Values()
    values.insert(1, pose)
    values.insert(2, x)
    matrix, _ = factor.linearize(values).jacobian()
    numeric = np.column_stack(
        [(error(pose.retract(1e-6 * e), x) - error(pose.retract(-1e-6 * e), x)) / 2e-6
         for e in np.eye(6)]
        + [(error(pose, x + 1e-7 * e) - error(pose, x - 1e-7 * e)) / 2e-7 for e in np.eye(7)])
    np.testing.assert_allclose(matrix, numeric, rtol=1e-5, atol=1e-5 * np.abs(matrix).max())


def test_as_built_calibration_recovers_every_parameter_from_noise_free_data():
    truth = AsBuiltTruth((1.0, 1.012, 0.99, 1.005), 40e-6)
    epochs, design, intrinsics = _as_built_bench(2, 30, None, truth)
    result = calibrate(epochs, design, model="as-built")
    assert result.converged and result.model == "as-built"
    assert result.observability.names == ["um", "vm", "h", "gain_2", "gain_3", "gain_4", "gap"]
    np.testing.assert_allclose(result.intrinsics.parameter_vector(), intrinsics.parameter_vector(),
                               rtol=1e-7, atol=1e-10)
    assert result.parameter_covariance.shape == (7, 7)


def test_the_fit_test_fires_on_the_paper_model_of_an_as_built_receiver_and_not_on_its_own():
    epochs, design, intrinsics = _as_built_bench(3, 100, 55.0,
                                                 AsBuiltTruth((1.0, 1.01, 0.99, 1.005), 40e-6))
    paper = calibrate(epochs, design)
    as_built = calibrate(epochs, design, model="as-built")
    assert paper.fit.flagged and paper.fit.noise_source == "receiver file"
    assert "--model as-built" in paper.fit.summary()
    assert not as_built.fit.flagged and as_built.fit.p_value > 1e-3
    errors = (as_built.intrinsics.parameter_vector() - intrinsics.parameter_vector())
    assert np.all(np.abs(errors) < 4 * as_built.observability.std)


def test_the_fit_test_stays_quiet_on_an_ideal_receiver():
    epochs, design, _ = _as_built_bench(4, 100, 55.0, AsBuiltTruth())
    result = calibrate(epochs, design)
    assert not result.fit.flagged and 0.9 < result.fit.chi2_per_dof < 1.1


def test_a_dark_quadrant_noise_level_is_tested_with_its_own_uncertainty():
    rng = np.random.default_rng(0)
    residual = rng.standard_normal(20000)
    exact = fit_test(residual * 1.02, 10, NoiseLevel(1.0, "receiver file"), None)
    estimated = fit_test(residual * 1.02, 10, NoiseLevel(1.0, "dark quadrants", 2000), None)
    assert exact.flagged  # 4% too much variance over 20000 residuals: significant
    assert not estimated.flagged  # not against a level known to +-2.5% (2000 dark readings)
    assert fit_test(residual, 10, None, None).noise_source == "unknown"


def test_as_built_receiver_and_luminaire_map_files_round_trip(tmp_path):
    receiver = ReceiverSpec(aperture_radius=L, qpd_radius=5e-3,
                            intrinsics=Intrinsics(1e-4, 2e-4, 3e-3, (1.0, 1.01, 0.99, 1.02), 4e-5),
                            parameter_covariance=np.diag(np.arange(1.0, 8.0)) * 1e-12)
    save_receiver(receiver, tmp_path / "rx.yaml")
    loaded = load_receiver(tmp_path / "rx.yaml")
    assert loaded.intrinsics == receiver.intrinsics
    np.testing.assert_allclose(loaded.parameter_covariance, receiver.parameter_covariance)
    leds = LedMap(np.arange(4), LEDS, DOWN, np.ones(4), np.ones(4), radii=np.array([0.03, 0, 0, 0]))
    save_led_map(leds, tmp_path / "leds.yaml")
    np.testing.assert_allclose(load_led_map(tmp_path / "leds.yaml").radii, leds.radii)


def test_trackers_use_the_as_built_parameters_of_a_receiver_file():
    from qada_gtsam.online.ekf import run_ekf
    from qada_gtsam.online.graph_tracker import track_online
    from qada_gtsam.rss_log import log_epochs
    from qada_gtsam.simulated_logs import office_circle_log

    truth = AsBuiltTruth((1.0, 1.012, 0.99, 1.005), 40e-6, 0.03)
    simulated = office_circle_log(np.random.default_rng(6), duration_s=2.0, as_built=truth)
    knowing = simulated.receiver.with_intrinsics(simulated.true_intrinsics)
    data = log_epochs(simulated.log, simulated.led_map, knowing)
    assert data.epochs[0].luminaires is not None
    truth_t = simulated.log.ground_truth.world_t_rx
    errors = {}
    for name, receiver in (("ideal", simulated.receiver), ("as-built", knowing)):
        ekf = run_ekf(data.epochs, data.stamps_ns, receiver)
        isam = track_online(data.epochs, data.stamps_ns, receiver,
                            intrinsics_covariance=np.diag([1e-10, 1e-10, 1e-10, 1e-6, 1e-6, 1e-6,
                                                           1e-10]))
        errors[name] = [np.sqrt(np.mean([np.sum((np.asarray(p.translation()) - t) ** 2)
                                         for p, t in zip(poses, truth_t, strict=True)
                                         if p is not None]))
                        for poses in (ekf.poses, isam.online_poses)]
    assert max(errors["as-built"]) < 0.5 * min(errors["ideal"]), errors


def test_the_score_test_agrees_with_the_likelihood_ratio_against_the_as_built_model():
    """Independent check of the score statistic: the chi-square drop of the as-built fit."""
    epochs, design, _ = _as_built_bench(7, 60, 55.0, AsBuiltTruth((1.0, 1.004, 0.998, 1.003), 20e-6))
    paper = calibrate(epochs, design)
    as_built = calibrate(epochs, design, model="as-built")
    ratio = paper.fit.chi2 - as_built.fit.chi2
    score = paper.fit.model_test
    assert score.parameters == ["gain_2", "gain_3", "gain_4", "gap"] and score.dof == 4
    assert ratio > 30 and abs(score.statistic - ratio) < 0.1 * ratio


def test_the_commands_calibrate_an_as_built_receiver_and_report_the_fit(tmp_path, capsys):
    import json

    import yaml

    from tests.helpers import qada

    build = ["--quadrant-gains", "1.0", "1.012", "0.99", "1.005", "--quadrant-gap", "40e-6"]
    assert qada("simulate", "paper_bench", "-o", tmp_path / "bench", "--poses", "60",
                "--epochs-per-pose", "1", "--seed", "3", *build) == 0
    assert qada("simulate", "paper_office", "-o", tmp_path / "office", "--duration-s", "2",
                "--receiver", tmp_path / "bench.receiver.yaml", "--true-intrinsics", "0.5e-3",
                "-0.3e-3", "3.0e-3", "--led-radius", "0.03", "--seed", "4", *build) == 0
    truth = yaml.safe_load((tmp_path / "bench.truth.yaml").read_text())
    assert truth["true_parameters"]["gap"] == pytest.approx(40e-6)
    assert "radius" in (tmp_path / "office.leds.yaml").read_text()
    common = ["--leds", tmp_path / "bench.leds.yaml", "--receiver", tmp_path / "bench.receiver.yaml",
              "--kind", "bench", "--json"]
    capsys.readouterr()
    fits = {}
    for model in ("paper", "as-built"):
        assert qada("calibrate", tmp_path / "bench", "-o", tmp_path / f"{model}.yaml",
                    "--model", model, *common) == 0
        out = json.loads(capsys.readouterr().out)
        assert {"chi2", "dof", "chi2_per_dof", "p_value", "flagged"} <= set(out["fit"])
        fits[model] = out["fit"]
    assert fits["paper"]["flagged"] and not fits["as-built"]["flagged"]
    written = yaml.safe_load((tmp_path / "as-built.yaml").read_text())["receiver"]
    assert len(written["quadrant_gains"]) == 4 and len(written["parameter_covariance"]) == 7
    assert load_receiver(tmp_path / "as-built.yaml").parameter_covariance.shape == (7, 7)
    header = (tmp_path / "as-built.residuals.csv").read_text().splitlines()[0]
    assert header == "stamp_ns,led_id,r_x,r_y,s_x,s_y,q1,q2,q3,q4"
    assert qada("track", tmp_path / "office", "--leds", tmp_path / "office.leds.yaml",
                "--receiver", tmp_path / "as-built.yaml", "-o", tmp_path / "office.tum",
                "--json") == 0
    assert "fit" in json.loads(capsys.readouterr().out)
    assert qada("calibrate", tmp_path / "bench", "-o", tmp_path / "prior.yaml", "--model", "paper",
                "--prior", "gap=1e-5", *common) == 2
    assert "does not estimate" in capsys.readouterr().err
    assert qada("report", tmp_path / "office.tum", "--bag", tmp_path / "office", "--leds",
                tmp_path / "office.leds.yaml", "--receiver", tmp_path / "as-built.yaml",
                "--calibration", tmp_path / "as-built.yaml", "-o", tmp_path / "report") == 0
    report = (tmp_path / "report" / "report.md").read_text()
    assert "Quadrant gains" in report and "Fit test passes" in report


def test_the_as_built_bounds_match_the_as_built_calibration_covariance():
    from qada_gtsam.bounds import BoundProblem, compute_bounds
    from qada_gtsam.model.usability import Usability

    truth = AsBuiltTruth((1.0, 1.01, 0.99, 1.005), 40e-6)
    bench = load_scenario("paper_bench")
    leds = bench.led_map()
    intrinsics = truth.receiver_intrinsics(bench.receiver.intrinsics)
    rng = np.random.default_rng(8)
    rotation, translation = bench.sample_poses(rng, count=40, tilt_rad=np.radians(20))
    noise = bench.noise_std(55.0)
    sim = simulate_observations(rotation, translation, leds, bench.receiver, intrinsics, noise, rng)
    epochs = simulated_epochs(sim, leds, bench.receiver.with_intrinsics(bench.design_intrinsics),
                              noise)
    result = calibrate(epochs, bench.receiver.with_intrinsics(bench.design_intrinsics),
                       model="as-built")
    used = sim.reasons == Usability.USABLE
    problem = BoundProblem(rotation, translation, intrinsics.parameter_vector(), leds,
                           bench.receiver, used, True)
    bounds = compute_bounds(problem, noise, np.random.default_rng(0), exact=False)
    np.testing.assert_allclose(np.sqrt(np.diag(result.covariance)),
                               np.sqrt(np.diag(bounds.mcrb_high_snr[:7, :7])), rtol=0.1)


def test_spots_are_recovered_from_as_built_normalized_differences():
    from qada_gtsam.model.aperture import quadrant_areas
    from qada_gtsam.model.spot_model import differences_of_areas, spot_from_differences

    spots = np.random.default_rng(9).uniform(-0.8 * L, 0.8 * L, size=(200, 2))
    gains = np.array([1.0, *THETA[3:6]])
    t, _ = differences_of_areas(gains * quadrant_areas(spots, L, THETA[6])[0])
    np.testing.assert_allclose(spot_from_differences(t, THETA, L), spots, atol=1e-12)
    # the paper's inverse misplaces them by the gains' and the dead cross's effect
    assert np.max(np.abs(spot_from_differences(t, THETA[:3], L) - spots)) > 5e-6


def test_the_camera_baseline_uses_the_as_built_inverse():
    """Noise-free: with the receiver's gains and dead cross the PnP pose is exact; with km and h
    alone (the paper's inverse) it is not."""
    from qada_gtsam.baselines.pnp import camera_pose

    truth = AsBuiltTruth((1.0, 1.015, 0.985, 1.01), 60e-6)
    epochs, _, intrinsics = _as_built_bench(10, 3, None, truth)
    bench = load_scenario("paper_bench")
    rotation, translation = bench.sample_poses(np.random.default_rng(10), count=3,
                                               tilt_rad=np.radians(20))
    index = int(np.argmax([len(epoch) for epoch in epochs]))
    true_pose = gtsam.Pose3(gtsam.Rot3(rotation[index]), gtsam.Point3(*translation[index]))
    errors = [np.linalg.norm(true_pose.localCoordinates(
        camera_pose(epochs[index], known, L, max_reprojection_rms=1.0).world_T_rx))
        for known in (intrinsics, Intrinsics(intrinsics.um, intrinsics.vm, intrinsics.h))]
    assert errors[0] < 1e-6 < 1e-4 < errors[1], errors


def test_a_moving_log_calibrates_the_as_built_model_and_the_fit_test_tells_the_models_apart():
    from qada_gtsam.pipelines.calibrate import calibrate_log
    from qada_gtsam.rss_log import log_epochs
    from qada_gtsam.simulated_logs import office_circle_log

    truth = AsBuiltTruth((1.0, 1.015, 0.985, 1.01), 40e-6)
    office = load_scenario("paper_office")
    simulated = office_circle_log(np.random.default_rng(11), duration_s=6.0, power_w=20.0,
                                  receiver=office.receiver,
                                  true_intrinsics=Intrinsics(3e-4, -2e-4, 2.9e-3), as_built=truth)
    data = log_epochs(simulated.log, simulated.led_map, simulated.receiver)
    paper = calibrate_log(data, simulated.receiver, kind="moving")
    as_built = calibrate_log(data, simulated.receiver, kind="moving", model="as-built")
    assert paper.fit.flagged and as_built.converged and not as_built.fit.flagged
    assert as_built.observability.names[-1] == "gap"
    error = as_built.intrinsics.parameter_vector() - simulated.true_intrinsics.parameter_vector()
    assert np.all(np.abs(error) < 4 * as_built.observability.std), (error, as_built.observability.std)


def test_the_as_built_study_command_runs_small(capsys):
    import json

    from tests.helpers import qada

    assert qada("montecarlo", "as-built", "--seeds", "1", "--office-seeds", "0", "--ideal-logs",
                "1", "--ideal-office-logs", "0", "--bench-poses", "30", "--json") == 0
    result = json.loads(capsys.readouterr().out)
    assert result["as_built"]["fit_bench"]["paper"]["flagged"] == 1
    assert set(result["as_built"]["parameters"]["as-built"]) == {
        "um", "vm", "h", "gain_2", "gain_3", "gain_4", "gap"}
    assert result["ideal"]["false_alarms_receiver_file"]["logs"] == 1


@pytest.mark.parametrize("noise_known", [True, False])
def test_the_track_fit_test_is_quiet_on_an_ideal_receiver_and_fires_on_one_as_built(noise_known):
    """Guards the office track's fit: without the importer's selection kept out, the score test
    read 20-40 on 4 dof on an ideal receiver; without the dark-quadrant level shared with the
    trackers, chi2/dof read 0.82."""
    from dataclasses import replace

    from qada_gtsam.pipelines.track import track_log
    from qada_gtsam.rss_log import log_epochs
    from qada_gtsam.simulated_logs import office_circle_log

    office = load_scenario("paper_office")
    receiver = office.receiver.with_intrinsics(Intrinsics(5e-4, -3e-4, 3e-3))
    flagged = {}
    for name, truth in (("ideal", AsBuiltTruth()),
                        ("as-built", AsBuiltTruth((1.0, 1.015, 0.985, 1.01), 40e-6))):
        simulated = office_circle_log(np.random.default_rng(12), duration_s=10.0,
                                      receiver=receiver, as_built=truth)
        known = receiver if noise_known else replace(receiver, noise_std=None)
        data = log_epochs(simulated.log, simulated.led_map, known)
        fit = track_log(data, known, mode="smooth").fit
        assert fit.noise_source == ("receiver file" if noise_known else "dark quadrants")
        flagged[name] = fit.flagged
        if name == "ideal":
            assert 0.9 < fit.chi2_per_dof < 1.1 and fit.model_test.statistic < 18.5, fit
    assert flagged == {"ideal": False, "as-built": True}


def test_the_estimators_refuse_the_rss_measurement_with_the_as_built_model():
    epochs, design, _ = _as_built_bench(13, 4, 55.0, AsBuiltTruth())
    with pytest.raises(ValueError, match="paper's parameters only"):
        calibrate(epochs, design, model="as-built", measurement="rss")
