"""Injected faults (issue 9): blocked aperture areas, reflections, outages, timestamps."""

from __future__ import annotations

import numpy as np
import pytest

from qada_gtsam.faults import (
    FaultSettings,
    blocked_overlap_areas,
    blocking_offset,
    fault_generator,
    inject_rss_faults,
    logged_stamps,
)
from qada_gtsam.model.aperture import overlap_areas, segment_area
from qada_gtsam.model.usability import Usability
from qada_gtsam.scenarios import load_scenario
from qada_gtsam.simulation import simulate_observations

RADIUS = 2.5e-3


def _grid_areas(spot, fraction, direction, points=1200):
    """Quadrant areas of the blocked spot by counting the cells of a fine grid."""
    axis = (np.arange(points) + 0.5) / points * 2 * RADIUS - RADIUS
    u, w = np.meshgrid(axis, axis)
    inside = u**2 + w**2 < RADIUS**2
    inside &= u * np.cos(direction) + w * np.sin(direction) <= blocking_offset(fraction, RADIUS)
    x, y = u + spot[0], w + spot[1]
    cell = (2 * RADIUS / points) ** 2
    return np.array([np.sum(inside & (x > 0) & (y > 0)), np.sum(inside & (x < 0) & (y > 0)),
                     np.sum(inside & (x < 0) & (y < 0)), np.sum(inside & (x > 0) & (y < 0))]) * cell


def test_blocking_offset_cuts_the_asked_fraction():
    for fraction in (0.01, 0.1, 0.3, 0.5):
        offset = blocking_offset(fraction, RADIUS)
        assert segment_area(np.array(offset), RADIUS) == pytest.approx(
            fraction * np.pi * RADIUS**2, rel=1e-10)


@pytest.mark.parametrize("fraction", [0.05, 0.2, 0.5])
def test_blocked_areas_match_a_fine_grid_and_sum_to_the_open_area(fraction):
    spots = np.array([[0.3e-3, -0.5e-3], [0.0, 0.0], [1.0e-3, 1.2e-3], [-1.5e-3, 0.4e-3]])
    direction = 0.7
    areas = blocked_overlap_areas(spots, RADIUS, fraction, direction)
    np.testing.assert_allclose(areas.sum(axis=1), (1 - fraction) * np.pi * RADIUS**2, rtol=1e-5)
    for spot, row in zip(spots, areas, strict=True):
        np.testing.assert_allclose(row, _grid_areas(spot, fraction, direction),
                                   atol=3e-3 * np.pi * RADIUS**2)


def test_no_blocking_is_the_exact_model():
    spots = np.random.default_rng(0).uniform(-2e-3, 2e-3, size=(50, 2))
    np.testing.assert_array_equal(blocked_overlap_areas(spots, RADIUS, 0.0, 1.0),
                                  overlap_areas(spots, RADIUS))


def test_reflections_keep_the_rss_sum_and_outages_go_dark_mid_run():
    rng = np.random.default_rng(1)
    mean = rng.uniform(1e-6, 2e-6, size=(40, 10, 4))
    spots = rng.uniform(-1e-3, 1e-3, size=(40, 10, 2))
    lit = np.ones((40, 10), dtype=bool)
    faults = FaultSettings(outlier_fraction=0.2, outage_fraction=0.3, outage_start=0.5)
    rss, injected = inject_rss_faults(mean, spots, lit, RADIUS, faults, fault_generator(0, 0))
    assert 0.1 < injected.outliers.mean() < 0.3
    kept = injected.outliers & ~injected.dark
    np.testing.assert_allclose(rss[kept].sum(axis=-1), mean[kept].sum(axis=-1), rtol=1e-12)
    assert not np.allclose(rss[kept], mean[kept])
    assert not injected.dark[:20].any() and injected.dark[20:].sum(axis=1).tolist() == [3] * 20
    assert np.all(rss[injected.dark] == 0.0)


def test_faulty_and_clean_runs_share_the_noise_and_outages_are_caught_as_dark():
    office = load_scenario("paper_office")
    leds, receiver = office.led_map(5.0), office.receiver
    _, rotation, translation = office.path_poses(30, 0.0, np.random.default_rng(0))
    noise = office.noise_std()

    def run(faults):
        return simulate_observations(rotation, translation, leds, receiver, receiver.intrinsics,
                                     noise, np.random.default_rng(5), faults=faults,
                                     fault_rng=fault_generator(0, 0))

    clean, faulty = run(None), run(FaultSettings(outage_fraction=0.4))
    dark = faulty.faults.dark
    np.testing.assert_array_equal(clean.rss[~dark], faulty.rss[~dark])  # same noise draws
    lit_before = clean.reasons[dark] == Usability.USABLE
    assert lit_before.any()
    assert np.all(faulty.reasons[dark][lit_before] == Usability.DARK_QUADRANT)


def test_logged_stamps_have_gaps_and_stay_increasing():
    stamps = np.arange(0, 10_000_000_000, 20_000_000, dtype=np.int64)  # 10 s at 50 Hz
    faults = FaultSettings(stamp_jitter_ms=8.0, gaps=2, gap_s=1.0)
    logged, kept = logged_stamps(stamps, faults, np.random.default_rng(3))
    assert np.all(np.diff(logged[kept]) > 0)
    missing = np.count_nonzero(~kept)
    assert 50 <= missing < 120  # two 1 s gaps (maybe overlapping) plus out-of-order stamps
    assert np.std(logged - stamps) == pytest.approx(8e6, rel=0.15)


@pytest.mark.parametrize("bad", [dict(outlier_fraction=1.0), dict(aperture_block=0.6),
                                 dict(outage_fraction=-0.1), dict(gaps=1, gap_s=0.0)])
def test_bad_fault_settings_are_refused(bad):
    with pytest.raises(ValueError):
        FaultSettings(**bad)


def test_a_fault_needs_its_generator():
    office = load_scenario("paper_office")
    with pytest.raises(ValueError, match="own generator"):
        simulate_observations(np.eye(3)[None], np.array([[1.0, 1.0, 1.0]]), office.led_map(5.0),
                              office.receiver, office.receiver.intrinsics, 1e-9,
                              np.random.default_rng(0), faults=FaultSettings(outlier_fraction=0.1))


def test_a_faulty_log_needs_the_fault_generator_too():
    from qada_gtsam.simulated_logs import office_circle_log

    with pytest.raises(ValueError, match="own generator"):
        office_circle_log(np.random.default_rng(0), duration_s=0.2,
                          faults=FaultSettings(stamp_jitter_ms=1.0))
