"""The batched SO(3) maps against GTSAM's ``Rot3`` (one rotation at a time)."""

from __future__ import annotations

import gtsam
import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from qada_gtsam.model import so3

_axis = st.tuples(*(st.floats(-1.0, 1.0) for _ in range(3))).filter(
    lambda v: np.linalg.norm(v) > 1e-3)
_angle = st.one_of(st.floats(0.0, 1e-6), st.floats(1e-6, 1.0), st.floats(1.0, np.pi - 1e-2),
                   st.floats(np.pi - 1e-2, np.pi))


@settings(max_examples=300, deadline=None)
@given(_axis, _angle)
def test_log_is_gtsams_logmap_at_every_angle(axis, angle):
    """Tiny, ordinary and near-pi angles (where the skew part vanishes) alike, to 1e-9 rad."""
    omega = np.asarray(axis) / np.linalg.norm(axis) * angle
    rotation = gtsam.Rot3.Expmap(omega).matrix()
    expected = gtsam.Rot3.Logmap(gtsam.Rot3(rotation))
    got = so3.log(rotation[None])[0]
    if angle > np.pi - 1e-6:  # omega and -omega are the same rotation at pi
        assert np.allclose(got, expected, atol=1e-6) or np.allclose(got, -expected, atol=1e-6)
    else:
        np.testing.assert_allclose(got, expected, atol=1e-9)
    np.testing.assert_allclose(so3.exp(got[None])[0], rotation, atol=1e-9)


def test_log_keeps_a_stacks_shape():
    rotations = np.stack([gtsam.Rot3.Expmap(np.array([0.1 * i, -0.2, 0.3])).matrix()
                          for i in range(6)]).reshape(2, 3, 3, 3)
    assert so3.log(rotations).shape == (2, 3, 3)


@settings(max_examples=200, deadline=None)
@given(_axis, st.one_of(st.floats(0.0, 1e-6), st.floats(1e-6, 1e-3), st.floats(1e-3, 3.0)))
def test_exp_derivative_is_gtsams_and_inverts_the_log_derivative(axis, angle):
    """``J_r`` as ``Rot3.ExpmapDerivative``, and ``J_r J_r^-1 = I``, at tiny and large angles."""
    omega = np.asarray(axis) / np.linalg.norm(axis) * angle
    got = so3.exp_derivative(omega[None])[0]
    np.testing.assert_allclose(got, gtsam.Rot3.ExpmapDerivative(omega), atol=1e-12)
    np.testing.assert_allclose(got @ so3.log_derivative(omega[None])[0], np.eye(3), atol=1e-10)


@settings(max_examples=150, deadline=None)
@given(_axis, st.one_of(st.floats(0.0, 1e-6), st.floats(1e-6, 0.05), st.floats(0.05, 3.0)),
       st.tuples(*(st.floats(-2.0, 2.0) for _ in range(3))))
def test_se3_exp_and_its_right_jacobian_are_gtsams(axis, angle, v):
    """``Pose3.Expmap`` and ``Pose3.ExpmapDerivative`` at tiny, small (the series' range) and
    large angles."""
    from qada_gtsam.model import se3

    xi = np.concatenate([np.asarray(axis) / np.linalg.norm(axis) * angle, v])
    rotation, translation = se3.exp(xi[None])
    expected = gtsam.Pose3.Expmap(xi)
    np.testing.assert_allclose(rotation[0], expected.rotation().matrix(), atol=1e-12)
    np.testing.assert_allclose(translation[0], expected.translation(), atol=1e-12)
    np.testing.assert_allclose(se3.exp_derivative(xi[None])[0],
                               gtsam.Pose3.ExpmapDerivative(xi), atol=1e-10)
