"""YAML formats (DESIGN section 4), shipped data and the paper's scenarios."""

from __future__ import annotations

import numpy as np
import pytest

from qada_gtsam import (
    ConfigError,
    Intrinsics,
    load_led_map,
    load_receiver,
    save_led_map,
    save_receiver,
)
from qada_gtsam.scenarios import datasets_dir, load_scenario
from qada_gtsam.scenarios.bench import bench_led_map
from qada_gtsam.scenarios.office import office_grid, office_led_map
from qada_gtsam.simulation import simulate_observations


def test_shipped_led_maps_equal_the_generators():
    for name, generated in (("paper_bench_5x5", bench_led_map(5)),
                            ("paper_office_5x5", office_led_map())):
        shipped = load_led_map(datasets_dir() / "leds" / f"{name}.yaml")
        np.testing.assert_array_equal(shipped.ids, generated.ids)
        np.testing.assert_allclose(shipped.positions, generated.positions)
        np.testing.assert_allclose(shipped.powers_w, generated.powers_w)


def test_led_map_and_receiver_round_trip(tmp_path):
    leds = office_led_map()
    path = save_led_map(leds, tmp_path / "leds.yaml")
    again = load_led_map(path)
    np.testing.assert_allclose(again.positions, leds.positions)
    receiver = load_scenario("paper_bench").receiver.with_intrinsics(
        Intrinsics(1e-4, 2e-4, 3e-3), np.diag([1e-10, 1e-10, 4e-10]))
    again_rx = load_receiver(save_receiver(receiver, tmp_path / "rx.yaml"))
    assert again_rx.intrinsics == receiver.intrinsics
    np.testing.assert_allclose(again_rx.intrinsics_covariance, receiver.intrinsics_covariance)
    with pytest.raises(FileExistsError, match="--force"):
        save_led_map(leds, path)


def test_unknown_power_is_allowed_and_written_without_the_key(tmp_path):
    leds = office_led_map().with_powers(np.nan)
    text = save_led_map(leds, tmp_path / "leds.yaml").read_text()
    assert "power_w" not in text
    assert np.all(np.isnan(load_led_map(tmp_path / "leds.yaml").powers_w))


@pytest.mark.parametrize(("text", "message"), [
    ("leds: [{position: [0, 0, 1]}]", "no 'id'"),
    ("leds: [{id: 1, position: [0, 0]}]", "shape"),
    ("leds: [{id: 1, position: [0, 0, 1]}, {id: 1, position: [0, 1, 1]}]", "duplicate"),
    ("frame: world", "list under 'leds'"),
    ("leds: [{id: 1, position: [0, .nan, 1]}]", "non-finite"),
    ("leds: [ {id: 1", "not valid YAML"),
])
def test_bad_led_maps_are_reported_with_the_file(tmp_path, text, message):
    path = tmp_path / "bad.yaml"
    path.write_text(text)
    with pytest.raises(ConfigError, match=message) as info:
        load_led_map(path)
    assert str(path) in str(info.value)


def test_bad_receiver_files_are_reported(tmp_path):
    path = tmp_path / "rx.yaml"
    path.write_text("receiver: {aperture_radius: 2.5e-3, intrinsics: {um: 0, vm: 0, h: 3e-3}}")
    with pytest.raises(ConfigError, match="qpd_radius"):
        load_receiver(path)
    path.write_text("receiver: {aperture_radius: 2.5e-3, qpd_radius: 5e-3, "
                    "intrinsics: {um: 0, vm: 0, h: -3e-3}}")
    with pytest.raises(ConfigError, match="aperture height"):
        load_receiver(path)
    with pytest.raises(ConfigError, match="no such file"):
        load_receiver(tmp_path / "missing.yaml")


def test_bench_poses_aim_at_the_grid_centre_with_the_requested_tilt():
    bench = load_scenario("paper_bench")
    rotation, translation = bench.sample_poses(np.random.default_rng(0), count=50)
    boresight = rotation[:, :, 2]
    np.testing.assert_allclose(np.degrees(np.arccos(boresight[:, 2])), 20.0)
    np.testing.assert_allclose(translation[:, 2], 0.0, atol=1e-15)  # 0.65 m below the LEDs
    to_centre = np.array([0.0, 0.0, 0.65]) - translation
    np.testing.assert_allclose(np.cross(to_centre, boresight), 0.0, atol=1e-12)
    np.testing.assert_allclose(rotation @ np.swapaxes(rotation, 1, 2),
                               np.broadcast_to(np.eye(3), (50, 3, 3)), atol=1e-12)


def test_office_path_and_grid():
    office = load_scenario("paper_office")
    angle, rotation, translation = office.path_poses(samples=100)
    np.testing.assert_allclose(translation[0], [4.0, 2.5, 1.2])
    np.testing.assert_allclose(np.linalg.norm(translation[:, :2] - 2.5, axis=1), 1.5)
    np.testing.assert_allclose(translation[:, 2], 1.2 + 0.2 * np.sin(3 * angle))
    np.testing.assert_allclose(rotation[:, :, 2], np.tile([0, 0, 1.0], (100, 1)), atol=1e-15)
    _, tilted, _ = office.path_poses(samples=100, tilt_max_rad=np.pi / 3,
                                     rng=np.random.default_rng(1))
    tilt = np.arccos(tilted[:, 2, 2])
    assert tilt.max() <= np.pi / 3 + 1e-12 and tilt.max() > 0.8
    grid_rotation, grid_translation = office_grid(2.0, rng=np.random.default_rng(2))
    assert grid_translation.shape == (625, 3)
    np.testing.assert_allclose(grid_translation[:, 2], 1.0)
    np.testing.assert_allclose(grid_rotation[:, 2, 2], 1.0)


def test_simulated_bench_observations_are_mostly_usable_and_reproducible():
    bench = load_scenario("paper_bench")
    leds = bench.led_map()
    k = bench.receiver.intrinsics
    runs = []
    for _ in range(2):
        rng = np.random.default_rng(42)
        rotation, translation = bench.sample_poses(rng)
        runs.append(simulate_observations(rotation, translation, leds, bench.receiver, k,
                                          bench.noise_std(55.0), rng))
    np.testing.assert_array_equal(runs[0].rss, runs[1].rss)
    assert runs[0].rss.shape == (4, 25, 4)
    assert runs[0].usable.mean() > 0.9
    assert np.all(runs[0].snr > 10 ** 4.5)
