"""The LED map as installed (issue 17): LED positions as variables, ``qada survey``."""

from __future__ import annotations

import gtsam
import numpy as np
import pytest

from qada_gtsam.config import ConfigError, LedMap
from qada_gtsam.factors.motion import ConstantVelocityPrior, pose_key, velocity_key
from qada_gtsam.factors.normdiff import NormDiffModel
from qada_gtsam.factors.normdiff_factors import pose_led_factor
from qada_gtsam.rss_log import log_epochs
from qada_gtsam.simulated_logs import office_circle_log
from qada_gtsam.smoothing.map_survey import survey_map
from tests.helpers import central_difference


def _surveyed_log(seed: int, duration_s: float, map_std: float):
    simulated = office_circle_log(np.random.default_rng(seed), duration_s=duration_s)
    true_map = simulated.led_map
    offsets = np.random.default_rng(seed + 100).normal(0.0, map_std, true_map.positions.shape)
    surveyed = true_map.with_positions(true_map.positions + offsets,
                                       np.tile(map_std**2 * np.eye(3), (len(true_map), 1, 1)))
    return simulated, surveyed, log_epochs(simulated.log, surveyed, simulated.receiver)


def test_the_led_factor_jacobians_match_central_differences():
    simulated, _, data = _surveyed_log(1, 1.0, 0.01)
    epoch = data.epochs[10]
    receiver = simulated.receiver
    model = NormDiffModel(epoch, receiver.aperture_radius, receiver.noise_correlation)
    keys = [gtsam.symbol("l", int(i)) if row % 2 == 0 else None
            for row, i in enumerate(epoch.led_ids)]
    factor = pose_led_factor(pose_key(0), keys, model, receiver.intrinsics.model_vector())
    values = gtsam.Values()
    pose = simulated.log.ground_truth
    values.insert(pose_key(0), gtsam.Pose3(gtsam.Rot3(pose.world_R_rx[10]), pose.world_t_rx[10]))
    for row, key in enumerate(keys):
        if key is not None:
            values.insert(key, epoch.led_positions[row] + 0.003)
    linear = factor.linearize(values)
    jacobian, _ = linear.jacobian()
    whitened = factor.whitenedError
    column = 6
    for key in keys:
        if key is None:
            continue
        def moved(delta, key=key):
            shifted = gtsam.Values(values)
            shifted.update(key, values.atPoint3(key) + delta)
            return whitened(shifted)
        numeric = central_difference(moved, 3, 1e-7)
        np.testing.assert_allclose(jacobian[:, column:column + 3], numeric,
                                   atol=1e-6 * np.abs(numeric).max())
        column += 3


def test_the_arrow_solver_equals_the_gtsam_graph():
    """The survey's banded + Schur solve against GTSAM's own elimination of the same graph
    (QADA factors with Point3 LEDs, constant-velocity steps, LED priors): poses, LEDs and the
    LEDs' marginal covariances."""
    from qada_gtsam.graphs.solver import levenberg_marquardt

    simulated, surveyed, data = _surveyed_log(2, 1.0, 0.01)
    receiver = simulated.receiver
    # one solve, the weights at the measured t (the graph's own; the later solves' reference
    # is the smoother's, tested there)
    result = survey_map(data.epochs, data.stamps_ns, receiver, surveyed, min_epochs_seen=10,
                        reference_solves=1)
    refined = {led.led_id for led in result.leds if led.epochs_seen > 0}  # the variables
    prior = ConstantVelocityPrior()
    graph, values = gtsam.NonlinearFactorGraph(), gtsam.Values()
    k = receiver.intrinsics.model_vector()
    for index, epoch in enumerate(data.epochs):
        model = NormDiffModel(epoch, receiver.aperture_radius, receiver.noise_correlation)
        keys = [gtsam.symbol("l", int(i)) if int(i) in refined else None for i in epoch.led_ids]
        graph.add(pose_led_factor(pose_key(index), keys, model, k))
        dt = None if index == 0 else (data.stamps_ns[index] - data.stamps_ns[index - 1]) * 1e-9
        graph.push_back(prior.factors(index, dt))
        values.insert(pose_key(index), result.poses[index].retract(np.full(6, 1e-3)))
        values.insert(velocity_key(index), np.zeros(3))
    for row, led_id in enumerate(surveyed.ids):
        if int(led_id) in refined:
            key = gtsam.symbol("l", int(led_id))
            graph.add(gtsam.PriorFactorPoint3(key, surveyed.positions[row],
                                              gtsam.noiseModel.Gaussian.Covariance(
                                                  surveyed.position_covariances[row])))
            values.insert(key, surveyed.positions[row])
    report = levenberg_marquardt(graph, values, max_iterations=50)
    marginals = gtsam.Marginals(graph, report.values)
    slots = [row for row, led_id in enumerate(surveyed.ids) if int(led_id) in refined]
    for slot, row in enumerate(slots):
        key = gtsam.symbol("l", int(surveyed.ids[row]))
        if result.leds[row].refined:
            np.testing.assert_allclose(result.led_map.positions[row],
                                       report.values.atPoint3(key), atol=1e-7)
        np.testing.assert_allclose(result.led_covariance[3 * slot:3 * slot + 3,
                                                         3 * slot:3 * slot + 3],
                                   marginals.marginalCovariance(key), rtol=1e-4, atol=1e-12)
    for index in range(0, len(data.epochs), 10):
        difference = result.poses[index].localCoordinates(report.values.atPose3(pose_key(index)))
        assert np.max(np.abs(difference)) < 1e-6
        np.testing.assert_allclose(result.pose_covariances[index],
                                   marginals.marginalCovariance(pose_key(index)), rtol=1e-3,
                                   atol=1e-12)


def test_a_surveyed_map_is_refined_and_its_std_is_honest():
    simulated, surveyed, data = _surveyed_log(3, 10.0, 0.01)
    result = survey_map(data.epochs, data.stamps_ns, simulated.receiver, surveyed)
    rows = [row for row, led in enumerate(result.leds) if led.refined]
    before = surveyed.positions[rows] - simulated.led_map.positions[rows]
    after = result.led_map.positions[rows] - simulated.led_map.positions[rows]
    assert np.sqrt(np.mean(after**2)) < 0.8 * np.sqrt(np.mean(before**2))
    reported = np.sqrt(np.mean([np.trace(result.led_map.position_covariances[r]) for r in rows]))
    actual = np.sqrt(np.mean(np.sum(after**2, axis=1)))
    assert 0.5 < actual / reported < 2.0
    assert len(result.gauge) == 7 and all(mode.held_by_priors for mode in result.gauge)


def test_leds_seen_too_little_keep_their_surveyed_position():
    """They are variables of the solve (held, they would anchor the gauge at their survey error
    as if it were exact) but the refined map keeps their survey."""
    simulated, surveyed, data = _surveyed_log(4, 1.0, 0.01)
    result = survey_map(data.epochs, data.stamps_ns, simulated.receiver, surveyed,
                        min_epochs_seen=40)
    kept = [row for row, led in enumerate(result.leds) if not led.refined]
    assert kept and result.kept_led_ids
    np.testing.assert_array_equal(result.led_map.positions[kept], surveyed.positions[kept])


def test_the_map_states_its_survey_uncertainty(tmp_path):
    from qada_gtsam.config import load_led_map, save_led_map

    data = {"leds": [{"id": 1, "position": [0, 0, 3], "position_std": 0.005},
                     {"id": 2, "position": [1, 0, 3],
                      "position_covariance": [[1e-4, 0, 0], [0, 4e-4, 0], [0, 0, 9e-4]]},
                     {"id": 3, "position": [0, 1, 3]}]}
    led_map = LedMap.from_dict(data)
    np.testing.assert_allclose(led_map.position_covariances[0], 25e-6 * np.eye(3))
    assert np.isnan(led_map.position_covariances[2]).all()
    with pytest.raises(ValueError, match="--position-std"):
        led_map.survey_covariances()
    np.testing.assert_allclose(led_map.survey_covariances(0.01)[2], 1e-4 * np.eye(3))
    path = save_led_map(led_map, tmp_path / "map.yaml")
    again = load_led_map(path)
    np.testing.assert_allclose(again.position_covariances[:2], led_map.position_covariances[:2])
    for bad in ({"position_std": -1.0}, {"position_covariance": [[1, 0], [0, 1]]},
                {"position_covariance": [[1, 0, 0], [0, -1, 0], [0, 0, 1]]},
                {"position_std": 0.01, "position_covariance": np.eye(3).tolist()}):
        with pytest.raises(ConfigError):
            LedMap.from_dict({"leds": [{"id": 1, "position": [0, 0, 3], **bad}]})


def test_qada_survey_track_refine_map_and_report(tmp_path, capsys):
    import json

    import yaml

    from qada_gtsam.config import load_led_map
    from tests.helpers import qada

    assert qada("simulate", "paper_office", "-o", tmp_path / "office", "--duration-s", "6",
                "--seed", "5") == 0
    document = yaml.safe_load((tmp_path / "office.leds.yaml").read_text())
    rng = np.random.default_rng(9)
    for led in document["leds"]:
        led["position"] = [float(v) for v in np.add(led["position"], rng.normal(0, 0.01, 3))]
    unstated = tmp_path / "unstated.yaml"
    unstated.write_text(yaml.safe_dump(document))
    receiver = tmp_path / "office.receiver.yaml"
    common = ["--receiver", receiver]
    # no survey std stated and none given: a message, before any work
    assert qada("survey", tmp_path / "office", "--leds", unstated, *common, "-o",
                tmp_path / "refined.yaml") == 2
    assert "--position-std" in capsys.readouterr().err
    capsys.readouterr()
    assert qada("survey", tmp_path / "office", "--leds", unstated, *common, "-o",
                tmp_path / "refined.yaml", "--position-std", "0.01", "--json") == 0
    summary = json.loads(capsys.readouterr().out)
    assert len(summary["leds"]) == 25 and len(summary["gauge"]) == 7
    refined = load_led_map(tmp_path / "refined.yaml")
    assert refined.position_covariances is not None
    assert qada("survey", tmp_path / "office", "--leds", unstated, *common, "-o",
                tmp_path / "refined.yaml", "--position-std", "0.01") == 2  # never overwritten
    assert qada("survey", tmp_path / "office", "--leds", unstated, *common, "-o",
                tmp_path / "other.yaml", "--position-std", "0.01", "--calibrate") == 0
    assert "receiver, estimated along" in capsys.readouterr().out
    assert qada("survey", tmp_path / "office", tmp_path / "office", "--leds", unstated, *common,
                "-o", tmp_path / "two.yaml", "--position-std", "0.01",
                "--use-ground-truth") == 0  # two bags of one installation, with motion capture
    assert qada("track", tmp_path / "office", "--leds", unstated, *common, "--mode", "isam2",
                "--refine-map", "-o", tmp_path / "t.tum") == 2
    capsys.readouterr()
    assert qada("track", tmp_path / "office", "--leds", unstated, *common, "--refine-map",
                "--position-std", "0.01", "-o", tmp_path / "t.tum", "--json") == 0
    tracked = json.loads(capsys.readouterr().out)
    assert tracked["coverage"] == 1.0 and "survey" in tracked
    assert (tmp_path / "t.refined-leds.yaml").exists()
    assert qada("report", tmp_path / "t.tum", "--bag", tmp_path / "office", "--leds",
                tmp_path / "t.refined-leds.yaml", *common, "-o", tmp_path / "report") == 0
    assert (tmp_path / "report" / "map.png").exists()
    assert "LED map survey" in (tmp_path / "report" / "report.md").read_text()


def test_the_fit_test_catches_a_bad_map_and_names_the_survey():
    from qada_gtsam.pipelines.track import track_log

    simulated, _, data = _surveyed_log(6, 6.0, 0.01)
    tracked = track_log(data, simulated.receiver, mode="smooth")
    assert tracked.fit.flagged and "qada survey" in tracked.fit.summary()
    exact = track_log(log_epochs(simulated.log, simulated.led_map, simulated.receiver),
                      simulated.receiver, mode="smooth")
    assert not exact.fit.flagged


def test_the_survey_calibrates_a_misaligned_receiver_along():
    from qada_gtsam.intrinsics import Intrinsics

    truth = Intrinsics.from_vector(np.array([0.4e-3, -0.3e-3, 2.95e-3]))
    simulated = office_circle_log(np.random.default_rng(8), duration_s=10.0,
                                  true_intrinsics=truth)
    true_map = simulated.led_map
    offsets = np.random.default_rng(108).normal(0.0, 0.005, true_map.positions.shape)
    surveyed = true_map.with_positions(true_map.positions + offsets,
                                       np.tile(0.005**2 * np.eye(3), (len(true_map), 1, 1)))
    data = log_epochs(simulated.log, surveyed, simulated.receiver)
    result = survey_map(data.epochs, data.stamps_ns, simulated.receiver, surveyed, calibrate=True)
    error = result.intrinsics.as_vector() - truth.as_vector()
    std = np.sqrt(np.diag(result.intrinsics_covariance))
    assert np.all(np.abs(error) < 4 * std), (error, std)
    assert np.all(std < 50e-6)
