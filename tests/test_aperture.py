"""Overlap areas, mu and its inverse (paper eq. 10, 19-21, 29)."""

from __future__ import annotations

import numpy as np
import pytest

from qada_gtsam import mu_to_spot, normalized_differences, overlap_areas, spot_to_mu
from qada_gtsam.model.aperture import mu_of_spot

L = 2.5e-3


def monte_carlo_areas(spot: np.ndarray, radius: float, samples: int,
                      rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """Independent estimate: uniform points in the disc, counted per quadrant (area, std)."""
    r = radius * np.sqrt(rng.uniform(size=samples))
    angle = rng.uniform(0, 2 * np.pi, samples)
    x = spot[0] + r * np.cos(angle)
    y = spot[1] + r * np.sin(angle)
    hits = np.stack([(x > 0) & (y > 0), (x < 0) & (y > 0), (x < 0) & (y < 0), (x > 0) & (y < 0)])
    fraction = hits.mean(axis=1)
    area = np.pi * radius**2
    return fraction * area, np.sqrt(fraction * (1 - fraction) / samples) * area


@pytest.mark.parametrize("spot_over_l", [(0.0, 0.0), (0.3, -0.6), (-0.9, 0.2), (0.96, 0.96),
                                         (-0.7, -0.7), (1.3, 0.4), (0.5, -1.2), (2.0, 2.0)])
def test_areas_match_monte_carlo_integration(spot_over_l):
    spot = np.array(spot_over_l) * L
    expected, std = monte_carlo_areas(spot, L, 400_000, np.random.default_rng(7))
    areas = overlap_areas(spot, L)
    assert np.all(np.abs(areas - expected) <= 5 * std + 1e-15)


def test_areas_are_non_negative_and_sum_to_disc():
    spots = np.random.default_rng(1).uniform(-2 * L, 2 * L, size=(5000, 2))
    areas = overlap_areas(spots, L)
    assert np.all(areas >= -1e-20)
    np.testing.assert_allclose(areas.sum(axis=-1), np.pi * L**2, rtol=1e-12)


def test_mu_is_the_normalized_difference_of_the_areas():
    spots = np.random.default_rng(2).uniform(-0.999 * L, 0.999 * L, size=(2000, 2))
    np.testing.assert_allclose(normalized_differences(overlap_areas(spots, L)),
                               spot_to_mu(spots, L), atol=1e-13)


def test_reference_areas_and_mu(reference):
    radius = reference["aperture_radius_m"]
    for case in reference["overlap_areas"]:
        spot = np.array(case["spot_m"])
        np.testing.assert_allclose(spot_to_mu(spot, radius), case["mu"], atol=1e-13)
        if np.linalg.norm(spot) < radius:  # eq. 10's domain: the disc covers the QPD centre
            np.testing.assert_allclose(overlap_areas(spot, radius), case["areas_m2"],
                                       atol=1e-13 * radius**2)
        else:
            # The reference extrapolates eq. 10 and gets negative areas; the exact areas are
            # non-negative and still give the reference mu.
            assert min(case["areas_m2"]) < 0
            areas = overlap_areas(spot, radius)
            assert np.all(areas >= 0)
            np.testing.assert_allclose(normalized_differences(areas), case["mu"], atol=1e-13)


def test_mu_to_spot_inverts_spot_to_mu_to_machine_precision():
    s = np.concatenate([np.random.default_rng(3).uniform(-0.999 * L, 0.999 * L, size=(4000, 2)),
                        np.array([[0.0, 0.0], [1e-9 * L, -1e-12 * L], [0.5 * L, -0.5 * L]])])
    np.testing.assert_allclose(mu_to_spot(spot_to_mu(s, L), L), s, rtol=0, atol=1e-13 * L)


def test_mu_to_spot_is_exact_near_the_edge():
    """Backward error at machine precision; forward error within the conditioning of mu(s)."""
    s = L * (1.0 - np.logspace(-12, -0.3, 60))
    spots = np.column_stack([s, -s])
    mu = spot_to_mu(spots, L)
    recovered = mu_to_spot(mu, L)
    eps = np.finfo(float).eps
    np.testing.assert_allclose(spot_to_mu(recovered, L), mu, rtol=0, atol=4 * eps)
    slope = mu_of_spot(spots, L, derivative=True)[1]
    assert np.all(np.abs(recovered - spots) <= 4 * eps / slope + 1e-13 * L)


def test_mu_to_spot_of_unit_mu_is_the_edge():
    np.testing.assert_allclose(mu_to_spot([[1.0, -1.0], [0.0, 0.5]], L),
                               [[L, -L], [0.0, mu_to_spot([[0.5, 0.5]], L)[0, 0]]], atol=1e-18)


def test_mu_is_monotone_and_derivative_matches_central_differences():
    s = np.linspace(-0.999 * L, 0.999 * L, 2001)
    spots = np.column_stack([s, s[::-1]])
    mu, slope = mu_of_spot(spots, L, derivative=True)
    assert np.all(np.diff(mu[:, 0]) > 0)
    step = 1e-9
    numeric = (mu_of_spot(spots + step, L)[0] - mu_of_spot(spots - step, L)[0]) / (2 * step)
    np.testing.assert_allclose(slope, numeric, rtol=1e-6)


def test_mu_to_spot_rejects_values_outside_unit_interval_unless_clipped():
    with pytest.raises(ValueError, match="outside"):
        mu_to_spot([[1.2, 0.0]], L)
    np.testing.assert_allclose(mu_to_spot([[1.2, -3.0]], L, clip=True), [[L, -L]])


@pytest.mark.parametrize("bad", [[[np.nan, 0.0]], [[0.0, np.inf]], [[0.0, 0.0, 0.0]], "x"])
def test_bad_spot_input_raises_value_error(bad):
    with pytest.raises(ValueError):
        overlap_areas(bad, L)
    with pytest.raises(ValueError):
        spot_to_mu(bad, L)


def test_bad_radius_raises_value_error():
    with pytest.raises(ValueError, match="aperture_radius"):
        overlap_areas([0.0, 0.0], -1.0)


def test_normalized_differences_reference_and_errors(reference):
    for case in reference["normalized_differences"]:
        np.testing.assert_allclose(normalized_differences(case["rss"]), case["t"], atol=1e-15)
    with pytest.raises(ValueError, match="non-positive sum"):
        normalized_differences([[1.0, -1.0, 0.0, 0.0]])
    with pytest.raises(ValueError, match="non-finite"):
        normalized_differences([[1.0, np.nan, 1.0, 1.0]])
    with pytest.raises(ValueError, match=r"\(\.\.\., 4\)"):
        normalized_differences([[1.0, 1.0, 1.0]])
