"""The survey's Cramer-Rao bound (issue 28, :mod:`qada_gtsam.bounds.survey_bound`): the
survey's own covariance where it converges to the truth, and the spread of its refined maps over
independent logs and surveys."""

from __future__ import annotations

import numpy as np
import scipy.linalg

from qada_gtsam.bounds.survey_bound import survey_bound
from qada_gtsam.rss_log import log_epochs
from qada_gtsam.simulated_logs import office_circle_log
from qada_gtsam.smoothing.map_survey import survey_map

MAP_STD = 0.01


def _log(seed: int, duration_s: float):
    simulated = office_circle_log(np.random.default_rng(seed), duration_s=duration_s)
    true_map = simulated.led_map
    stated = true_map.with_positions(true_map.positions,
                                     np.tile(MAP_STD**2 * np.eye(3), (len(true_map), 1, 1)))
    return simulated, stated


def test_the_bound_at_the_truth_is_the_survey_covariance_of_a_noise_free_log():
    """Exact differences (no noise drawn) weighted as at the office's noise: the survey
    converges to the truth, and its covariance there is the bound."""
    from qada_gtsam.scenarios import load_scenario
    from qada_gtsam.scenarios.trajectory import office_circle_trajectory
    from qada_gtsam.simulation import simulate_observations, simulated_epochs

    office = load_scenario("paper_office")
    rng = np.random.default_rng(4)
    truth = office_circle_trajectory(duration_s=4.0, rng=rng)
    leds = office.led_map(5.0)
    exact_rss = simulate_observations(truth.world_R_rx, truth.world_t_rx, leds, office.receiver,
                                      office.receiver.intrinsics, 1e-30, rng)
    epochs = simulated_epochs(exact_rss, leds, office.receiver, office.noise_std())
    exact = leds.with_positions(leds.positions, np.tile(MAP_STD**2 * np.eye(3), (len(leds), 1, 1)))
    # one solve: the dark-rule guard of the later ones corrects the differences for a selection
    # by noise, which these exact ones did not undergo
    result = survey_map(epochs, truth.stamps_ns, office.receiver, exact, reference_solves=1)
    bound = survey_bound(epochs, truth.stamps_ns, office.receiver, exact, truth.world_R_rx,
                         truth.world_t_rx)
    # the constant-velocity prior holds the wobbling circle 6e-5 m (a fiftieth of a std) off
    np.testing.assert_allclose(result.led_map.positions, exact.positions, atol=1e-4)
    scale = np.sqrt(np.outer(np.diag(result.led_covariance), np.diag(result.led_covariance)))
    positions = np.mean([np.trace(c[3:6, 3:6]) for c in result.pose_covariances])
    assert np.max(np.abs(bound.led_covariance - result.led_covariance) / scale) < 1e-3
    assert np.isclose(bound.position_rms_m**2, positions, rtol=1e-3)
    assert len(bound.gauge) == 7 and bound.led_rms_m < MAP_STD * np.sqrt(3)


def test_the_refined_maps_spread_as_the_bound_says():
    """12 logs of 4 s, each with its own survey error: the refined LEDs' 3-D RMS error over
    them against the bound at the truth (the same logs)."""
    squared, bounds = [], []
    for seed in range(12):
        simulated, stated = _log(40 + seed, 4.0)
        true_positions = stated.positions
        offsets = np.random.default_rng(500 + seed).normal(0.0, MAP_STD, true_positions.shape)
        surveyed = stated.with_positions(true_positions + offsets, stated.position_covariances)
        data = log_epochs(simulated.log, surveyed, simulated.receiver)
        result = survey_map(data.epochs, data.stamps_ns, simulated.receiver, surveyed,
                            min_epochs_seen=1)
        truth = simulated.log.ground_truth
        exact_data = log_epochs(simulated.log, stated, simulated.receiver)
        bound = survey_bound(exact_data.epochs, exact_data.stamps_ns, simulated.receiver,
                             stated, truth.world_R_rx, truth.world_t_rx)
        rows = [row for row, led in enumerate(result.leds) if led.refined]
        error = result.led_map.positions[rows] - true_positions[rows]
        squared.append(np.mean(np.sum(error**2, axis=1)))
        bounds.append(bound.led_rms_m**2)
    ratio = np.sqrt(np.mean(squared) / np.mean(bounds))
    print(f"refined LEDs' RMS error over the bound: {ratio:.3f}")
    assert 0.7 < ratio < 1.35, ratio


def test_qada_bound_survey_prints_the_bound_at_the_estimate(tmp_path, capsys):
    import json

    from tests.helpers import qada

    assert qada("simulate", "paper_office", "-o", tmp_path / "office", "--duration-s", "4",
                "--seed", "6") == 0
    common = ["--leds", tmp_path / "office.leds.yaml", "--receiver",
              tmp_path / "office.receiver.yaml"]
    assert qada("bound", "survey", tmp_path / "office", *common) == 2  # no survey std stated
    assert "--position-std" in capsys.readouterr().err
    assert qada("bound", "survey", tmp_path / "office", *common, "--position-std", "0.01",
                "--json") == 0
    answer = json.loads(capsys.readouterr().out)
    bound = answer["bound"]
    assert np.isclose(answer["prior_led_rms_m"], np.sqrt(3) * 0.01)
    assert 0.0 < bound["led_rms_m"] < answer["prior_led_rms_m"]
    assert 0.0 < bound["position_rms_m"] and len(bound["gauge"]) == 7
    assert len(answer["survey"]["leds"]) == 25
    assert qada("bound", "survey", tmp_path / "office", *common, "--position-std", "0.01") == 0
    assert "Cramer-Rao bound at its estimate" in capsys.readouterr().out


def test_the_survey_study_reports_each_error_beside_its_bound():
    from qada_gtsam.experiments.survey_study import SurveyStudy, run_survey_study

    summary = run_survey_study(SurveyStudy(trials=2, duration_s=4.0, map_std=0.01))["summary"]
    assert 0.0 < summary["led_rms_bound"] < summary["led_rms_before"]
    # the survey's covariance at its estimate is the bound at the truth, to first order
    assert abs(summary["led_rms_reported"] / summary["led_rms_bound"] - 1.0) < 0.05
    assert summary["led_error_over_bound"] == summary["led_rms_after"] / summary["led_rms_bound"]
    assert summary["position_rms_bound"] > 0.0 and summary["ape_refined_over_bound"] > 0.0


def _robot_bound(control_std: float | None, floor):
    from qada_gtsam.experiments.survey_study import control_point_rows, seen_rows

    simulated = office_circle_log(np.random.default_rng(9), duration_s=16.0, path="ground-robot")
    true_map = simulated.led_map
    covariances = np.tile(MAP_STD**2 * np.eye(3), (len(true_map), 1, 1))
    control = control_point_rows(true_map.positions, 2 if control_std else 0,
                                 seen_rows(log_epochs(simulated.log, true_map,
                                                      simulated.receiver).epochs, true_map))
    if control_std:
        covariances[control] = control_std**2 * np.eye(3)
    stated = true_map.with_positions(true_map.positions, covariances)
    data = log_epochs(simulated.log, stated, simulated.receiver)
    truth = simulated.log.ground_truth
    bound = survey_bound(data.epochs, data.stamps_ns, simulated.receiver, stated,
                         truth.world_R_rx, truth.world_t_rx, level_floor=floor)
    return bound, [int(true_map.ids[row]) for row in control]


def test_a_level_floor_takes_three_similarity_directions_from_the_priors():
    """A known height over a level floor fixes the scene's height and its tilt (translation z,
    rotation about x and y); translation x, y and rotation about z stay with the priors."""
    from qada_gtsam.factors.level_floor import LevelFloor

    free, _ = _robot_bound(None, None)
    held, _ = _robot_bound(None, LevelFloor(0.30, 0.002))
    assert all(mode.held_by_priors for mode in free.gauge)
    by_name = {mode.name: mode for mode in held.gauge}
    for name in ("translation z", "rotation about x", "rotation about y"):
        assert not by_name[name].held_by_priors, name
    for name in ("translation x", "translation y", "rotation about z"):
        assert by_name[name].held_by_priors, name
    # the log may leave more than the gauge (LEDs seen briefly); the floor takes 3
    assert len(held.weak_directions) == len(free.weak_directions) - 3
    assert held.led_rms_m < free.led_rms_m


def test_two_control_points_hold_the_gauge_but_the_rotation_about_their_line():
    bound, control = _robot_bound(0.001, None)
    assert len(control) == 2
    held = [weak for weak in bound.weak_directions
            if {led_id for led_id, _ in weak.holders} == set(control)]
    # 3 translations, scale and 2 rotations are held by the two points, at about their
    # 1 mm / sqrt(2); the rotation about the line through them by the loosely surveyed LEDs
    assert len(held) == 6 and all(weak.posterior_rms_m < 0.0008 for weak in held)
    loose = [weak for weak in bound.weak_directions if weak.similarity_share > 0.99
             and not set(control) & {led_id for led_id, _ in weak.holders}]
    assert len(loose) == 1 and loose[0].posterior_rms_m > 0.0015
    # the report's seven fixed axes: the points hold those the line's rotation is not part of
    named = [mode.name for mode in bound.gauge if {i for i, _ in mode.holders} == set(control)]
    assert len(named) >= 5 and {"translation x", "translation y", "translation z",
                                "scale"} <= set(named)


def test_the_dark_rule_reference_brings_a_ground_robot_survey_to_its_bound():
    """At 0.30 m the robot sees LEDs far off its boresight, their spots near the aperture's
    edge and a quadrant near the importer's dark rule: one solve, with every observation and the
    weights at the measured t, is biased; the reference solves are not."""
    squared = {1: [], 3: []}
    bounds = []
    for seed in range(4):
        simulated = office_circle_log(np.random.default_rng([70, seed]), duration_s=16.0,
                                      path="ground-robot")
        true_map = simulated.led_map
        stated = true_map.with_positions(true_map.positions,
                                         np.tile(MAP_STD**2 * np.eye(3), (len(true_map), 1, 1)))
        offsets = np.random.default_rng([71, seed]).normal(0.0, MAP_STD, true_map.positions.shape)
        surveyed = stated.with_positions(true_map.positions + offsets,
                                         stated.position_covariances)
        data = log_epochs(simulated.log, surveyed, simulated.receiver)
        truth = simulated.log.ground_truth
        for solves in squared:
            result = survey_map(data.epochs, data.stamps_ns, simulated.receiver, surveyed,
                                reference_solves=solves)
            rows = [row for row, led in enumerate(result.leds) if led.refined]
            error = result.led_map.positions[rows] - true_map.positions[rows]
            squared[solves].append(np.mean(np.sum(error**2, axis=1)))
        exact = log_epochs(simulated.log, stated, simulated.receiver)
        bound = survey_bound(exact.epochs, exact.stamps_ns, simulated.receiver, stated,
                             truth.world_R_rx, truth.world_t_rx)
        bounds.append(bound.led_rms_over([led.led_id for led in result.leds if led.refined])**2)
    ratios = {solves: np.sqrt(np.mean(values) / np.mean(bounds))
              for solves, values in squared.items()}
    print(f"refined error over the bound: one solve {ratios[1]:.3f}, three {ratios[3]:.3f}")
    assert ratios[3] < 1.25 < ratios[1]


def test_the_exact_map_covariances_are_the_data_part_of_the_dense_posterior():
    """``P - P Lambda P`` from the arrow system against the dense inverse of a 2 s survey's
    whole information (the priors on the LED rows only)."""
    from qada_gtsam.bounds.survey_bound import exact_map_covariances
    from qada_gtsam.factors.motion import ConstantVelocityPrior
    from qada_gtsam.smoothing.survey_problem import SurveyState, arrow_covariances, survey_setup

    simulated, stated = _log(9, 2.0)
    data = log_epochs(simulated.log, stated, simulated.receiver)
    truth = simulated.log.ground_truth
    k = simulated.receiver.intrinsics.model_vector()
    setup = survey_setup(data.epochs, data.stamps_ns, simulated.receiver, stated, k,
                         ConstantVelocityPrior())
    velocities = np.gradient(truth.world_t_rx, data.stamps_ns * 1e-9, axis=0)
    state = SurveyState(truth.world_R_rx, truth.world_t_rx, velocities,
                        stated.positions[setup.free].copy(), k.copy())
    system = setup.problem.linearize_survey(state)
    poses, coupling, shared_block, _ = system
    count, block = poses.count, poses.block
    # the dense information: A from its inverse (the banded solve of the identity), B, C
    band_inverse = poses.solve(np.eye(count * block))
    information = np.block([[np.linalg.inv(band_inverse), coupling.toarray()],
                            [coupling.toarray().T, shared_block]])
    prior_information = np.linalg.inv(setup.survey_covariances[setup.free])
    priors = np.zeros_like(information)
    priors[count * block:, count * block:] = scipy.linalg.block_diag(*prior_information)
    covariance = np.linalg.inv(information)
    exact_dense = covariance - covariance @ priors @ covariance

    shared, conditional, _ = arrow_covariances(system)
    exact_shared, exact_poses = exact_map_covariances(system, shared, conditional,
                                                      prior_information)
    leds = slice(count * block, None)
    scale = np.sqrt(np.outer(np.diag(shared), np.diag(shared)))
    assert np.max(np.abs(exact_shared - exact_dense[leds, leds]) / scale) < 1e-6
    dense_poses = np.array([exact_dense[block * i:block * i + 6, block * i:block * i + 6]
                            for i in range(count)])
    pose_scale = np.sqrt(np.einsum("kii,kjj->kij", dense_poses, dense_poses))
    assert np.max(np.abs(exact_poses - dense_poses) / pose_scale) < 1e-6
    # the data's part is below the posterior, and positive semi-definite (zero along the gauge)
    assert np.trace(exact_shared) < np.trace(shared)
    assert np.linalg.eigvalsh(exact_shared)[0] > -1e-12 * np.trace(shared)
