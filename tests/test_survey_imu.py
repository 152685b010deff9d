"""The survey with the IMU (issue 28, :mod:`qada_gtsam.inertial.survey`): gravity fixes the
scene's tilt, the refined maps spread as the inertial bound says, and ``qada survey --imu``."""

from __future__ import annotations

import numpy as np

from qada_gtsam.bounds.survey_bound import survey_bound
from qada_gtsam.experiments.survey_study import epoch_biases
from qada_gtsam.imu.spec import load_imu
from qada_gtsam.inertial.survey import survey_map_inertial
from qada_gtsam.rss_log import log_epochs
from qada_gtsam.scenarios.catalog import datasets_dir
from qada_gtsam.simulated_logs import office_circle_log
from tests.helpers import qada

MAP_STD = 0.01


def _imu():
    return load_imu(datasets_dir() / "imu" / "mems_200hz.yaml")


def _surveyed(seed: int, duration_s: float, path: str = "circle"):
    spec = _imu()
    simulated = office_circle_log(np.random.default_rng([80, seed]), duration_s=duration_s,
                                  imu=spec, path=path)
    true_map = simulated.led_map
    stated = true_map.with_positions(true_map.positions,
                                     np.tile(MAP_STD**2 * np.eye(3), (len(true_map), 1, 1)))
    offsets = np.random.default_rng([81, seed]).normal(0.0, MAP_STD, true_map.positions.shape)
    surveyed = stated.with_positions(true_map.positions + offsets, stated.position_covariances)
    return simulated, stated, surveyed, spec


def test_gravity_takes_the_tilt_of_the_scene_from_the_priors():
    simulated, stated, _, spec = _surveyed(0, 6.0)
    data = log_epochs(simulated.log, stated, simulated.receiver)
    truth = simulated.log.ground_truth
    biases = epoch_biases(simulated.imu, data.stamps_ns)
    inertial = survey_bound(data.epochs, data.stamps_ns, simulated.receiver, stated,
                            truth.world_R_rx, truth.world_t_rx,
                            imu=(simulated.log.imu, spec, biases))
    plain = survey_bound(data.epochs, data.stamps_ns, simulated.receiver, stated,
                         truth.world_R_rx, truth.world_t_rx)
    held = {mode.name for mode in inertial.gauge if mode.held_by_priors}
    assert {"rotation about x", "rotation about y"}.isdisjoint(held)
    assert {"translation x", "translation y", "translation z", "rotation about z"} <= held
    assert all(mode.held_by_priors for mode in plain.gauge)
    assert inertial.led_rms_m < plain.led_rms_m and inertial.position_rms_m < plain.position_rms_m


def test_the_inertial_survey_spreads_as_its_bound_says():
    squared, bounds = [], []
    for seed in range(6):
        simulated, stated, surveyed, spec = _surveyed(10 + seed, 6.0)
        data = log_epochs(simulated.log, surveyed, simulated.receiver)
        result = survey_map_inertial(data.epochs, data.stamps_ns, simulated.receiver, surveyed,
                                     simulated.log.imu, spec, covariances=False)
        rows = [row for row, led in enumerate(result.leds) if led.refined]
        error = result.led_map.positions[rows] - stated.positions[rows]
        squared.append(np.mean(np.sum(error**2, axis=1)))
        exact = log_epochs(simulated.log, stated, simulated.receiver)
        truth = simulated.log.ground_truth
        bound = survey_bound(exact.epochs, exact.stamps_ns, simulated.receiver, stated,
                             truth.world_R_rx, truth.world_t_rx,
                             imu=(simulated.log.imu, spec,
                                  epoch_biases(simulated.imu, exact.stamps_ns)))
        bounds.append(bound.led_rms_over([led.led_id for led in result.leds if led.refined])**2)
    ratio = np.sqrt(np.mean(squared) / np.mean(bounds))
    print(f"inertial survey: refined LEDs' RMS error over the bound {ratio:.3f}")
    assert 0.7 < ratio < 1.3, ratio


def test_qada_survey_takes_the_imu(tmp_path, capsys):
    assert qada("simulate", "paper_office", "-o", tmp_path / "office", "--duration-s", "4",
                "--seed", "3", "--imu", datasets_dir() / "imu" / "mems_200hz.yaml") == 0
    common = ["--leds", tmp_path / "office.leds.yaml", "--receiver",
              tmp_path / "office.receiver.yaml", "--position-std", "0.01"]
    imu = ["--imu", datasets_dir() / "imu" / "mems_200hz.yaml"]
    capsys.readouterr()
    assert qada("survey", tmp_path / "office", *common, *imu, "-o", tmp_path / "m.yaml",
                "--json") == 0
    import json

    answer = json.loads(capsys.readouterr().out)
    held = {mode["name"] for mode in answer["gauge"] if mode["held_by_priors"]}
    assert "rotation about x" not in held and "translation x" in held
    assert qada("survey", tmp_path / "office", tmp_path / "office", *common, *imu,
                "-o", tmp_path / "n.yaml") == 2
    assert "one bag at a time" in capsys.readouterr().err
    assert qada("track", tmp_path / "office", "--leds", tmp_path / "office.leds.yaml",
                "--receiver", tmp_path / "office.receiver.yaml", "-o", tmp_path / "t.tum",
                *imu, "--height", "1.2+-0.3") == 0
