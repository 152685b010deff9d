"""Property-based tests of the measurement model (issue 9), seeded by the ``ci`` profile."""

from __future__ import annotations

import gtsam
import numpy as np
from hypothesis import given
from hypothesis import strategies as st

from qada_gtsam.config import LedMap, ReceiverSpec
from qada_gtsam.model.aperture import mu_of_spot, mu_to_spot, overlap_areas, spot_to_mu
from qada_gtsam.model.channel import channel_gains, channel_geometry, expected_rss
from qada_gtsam.model.measurement import predict_mu
from qada_gtsam.model.observation import normalized_differences
from qada_gtsam.model.poses import pose_arrays
from tests.helpers import assert_mu_jacobians_match

L = 2.5e-3

lit = st.floats(-0.999 * L, 0.999 * L)  # every quadrant lit
spot = st.tuples(lit, lit).map(np.array)
anywhere = st.tuples(st.floats(-3 * L, 3 * L), st.floats(-3 * L, 3 * L)).map(np.array)
intrinsics = st.tuples(st.floats(-1e-3, 1e-3), st.floats(-1e-3, 1e-3),
                       st.floats(2e-3, 4e-3)).map(np.array)
rotation_vector = st.tuples(*[st.floats(-0.6, 0.6)] * 3).map(np.array)
position = st.tuples(st.floats(-2, 2), st.floats(-2, 2), st.floats(-1, 1)).map(np.array)


@st.composite
def scenes(draw, valid_fraction: float = 0.9):
    """A pose, intrinsics and 2-6 LEDs whose spots lie inside ``valid_fraction * l``."""
    pose = gtsam.Pose3(gtsam.Rot3.Expmap(draw(rotation_vector)), gtsam.Point3(*draw(position)))
    k = draw(intrinsics)
    count = draw(st.integers(2, 6))
    inside = st.floats(-valid_fraction * L, valid_fraction * L)
    spots = np.array([[draw(inside), draw(inside)] for _ in range(count)])
    depths = np.array([draw(st.floats(0.5, 4.0)) for _ in range(count)])
    p_rx = np.column_stack([(k[:2] - spots) / k[2], np.ones(count)]) * depths[:, None]
    return pose, k, np.asarray(pose.transformFrom(p_rx.T)).T, spots


@given(scenes(), st.floats(0.05, 50.0), st.floats(0.0, 4.0), st.floats(0.05, 50.0),
       st.floats(0.0, 4.0))
def test_t_does_not_depend_on_led_power_or_lambertian_order(scene, power_a, order_a, power_b,
                                                             order_b):
    pose, k, leds, _ = scene
    rotation, translation = pose_arrays(pose)
    normals = translation - leds  # every LED faces the receiver: it is lit
    normals /= np.linalg.norm(normals, axis=1, keepdims=True)
    wide = ReceiverSpec(aperture_radius=L, qpd_radius=5e-3, fov_half_angle=np.pi / 2)
    t = []
    for power, order in ((power_a, order_a), (power_b, order_b)):
        led_map = LedMap(np.arange(len(leds)), leds, normals, np.full(len(leds), order),
                         np.full(len(leds), power))
        geometry = channel_geometry(rotation, translation, led_map, k, wide.aperture_radius)
        t.append(normalized_differences(expected_rss(channel_gains(geometry, led_map, wide),
                                                     led_map, wide)))
    np.testing.assert_allclose(t[0], t[1], atol=1e-12)
    np.testing.assert_allclose(t[0], predict_mu(rotation, translation, leds, k, L).mu, atol=1e-12)


@given(anywhere)
def test_areas_are_non_negative_and_sum_to_the_disc(s):
    areas = overlap_areas(s, L)
    assert np.all(areas >= -1e-20)
    np.testing.assert_allclose(areas.sum(), np.pi * L**2, rtol=1e-12)


@given(anywhere)
def test_mirroring_the_spot_swaps_quadrants_and_negates_mu(s):
    areas = overlap_areas(s, L)
    mirrored_x = overlap_areas(s * [-1, 1], L)
    mirrored_y = overlap_areas(s * [1, -1], L)
    np.testing.assert_allclose(mirrored_x, areas[[1, 0, 3, 2]], atol=1e-18)  # 1<->2, 3<->4
    np.testing.assert_allclose(mirrored_y, areas[[3, 2, 1, 0]], atol=1e-18)  # 1<->4, 2<->3
    mu = spot_to_mu(s, L)
    np.testing.assert_allclose(spot_to_mu(-s, L), -mu, atol=1e-15)
    np.testing.assert_allclose(spot_to_mu(s * [-1, 1], L), mu * [-1, 1], atol=1e-15)


@given(st.floats(-L, L), st.floats(-L, L))
def test_mu_is_monotone_in_its_own_axis(a, b):
    lower, upper = sorted((a, b))
    mu, slope = mu_of_spot(np.array([[lower, 0.0], [upper, 0.0]]), L, derivative=True)
    assert mu[0, 0] <= mu[1, 0]
    assert np.all(slope >= 0)


@given(spot)
def test_mu_to_spot_inverts_spot_to_mu(s):
    np.testing.assert_allclose(mu_to_spot(spot_to_mu(s, L), L), s, atol=1e-12 * L + 1e-15)


@given(scenes())
def test_jacobians_match_numerical_differentiation(scene):
    pose, k, leds, spots = scene
    np.testing.assert_allclose(predict_mu(*pose_arrays(pose), leds, k, L).spots, spots, atol=1e-12)
    assert_mu_jacobians_match(pose, leds, k, L, relative=1e-5)
