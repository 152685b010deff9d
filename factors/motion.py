"""Motion priors between consecutive epochs of a trajectory graph.

Random walk (:class:`RandomWalkPrior`): between epochs ``k-1, k`` a ``BetweenFactorPose3`` with zero
relative motion and covariance ``dt * diag(q_rot^2 I3, q_pos^2 I3)`` in GTSAM's tangent
``[omega, v]`` (the frame of pose ``k-1``). ``q_rot`` (rad/sqrt(s)) and ``q_pos`` (m/sqrt(s)) are
the noise densities. Pose variables only.

Constant velocity (:class:`ConstantVelocityPrior`): every epoch also has a world-frame velocity
variable ``v_k`` (m/s). The position follows white-noise acceleration of density ``q_acc``
(m/s^2/sqrt(Hz), the same in every world axis), the orientation a random walk of density ``q_rot``
(rad/sqrt(s)). The 9-vector error of one step

    e = [Log(R_{k-1}^T R_k),  p_k - p_{k-1} - v_{k-1} dt,  v_k - v_{k-1}]

is zero-mean Gaussian with covariance ``blockdiag(q_rot^2 dt I3, q_acc^2 [[dt^3/3, dt^2/2],
[dt^2/2, dt]] (x) I3)``: the exact discretization of the continuous model (the EKF's motion model,
:mod:`qada_gtsam.online.ekf`). The first velocity gets a weak prior (``initial_speed_std``)
so that a short or unmeasured start stays well posed.

Both bridge epochs with fewer than 3 usable LEDs (or none): those still get poses, with the
covariance the prior allows.
"""

from __future__ import annotations

from dataclasses import dataclass

import gtsam
import numpy as np
from numpy.typing import NDArray

from qada_gtsam.model import so3

MOTION_MODELS = ("random-walk", "constant-velocity")


def pose_key(index: int) -> int:
    """Key of epoch ``index``'s pose ``world_T_rx``."""
    return gtsam.symbol("x", index)


def velocity_key(index: int) -> int:
    """Key of epoch ``index``'s world-frame velocity (constant-velocity prior only)."""
    return gtsam.symbol("v", index)


@dataclass(frozen=True)
class RandomWalkPrior:
    """Noise densities of the SE(3) random walk (module docstring).

    The random walk is not minimized by the true motion (a moving, wobbling receiver), so it pulls
    every pose a little; a shared intrinsics variable absorbs that pull coherently. Measured on a
    noise-free 10 s log with 10 degrees of wobble, the bias of self-calibrated h is 6.5 um at the
    default 0.1, 0.07 um at 1.0 and 0.001 um at 10 (it scales as 1/q^2, against a std of 15 um):
    self-calibrate with densities of 1 or more, or with :class:`ConstantVelocityPrior`.
    """

    rotation_density: float = 0.1
    position_density: float = 0.1

    name = "random-walk"

    def noise(self, dt_s: float) -> gtsam.noiseModel.Base:
        """Noise model of a between factor spanning ``dt_s`` seconds."""
        root = np.sqrt(max(dt_s, 1e-9))
        sigmas = np.r_[np.full(3, self.rotation_density * root),
                       np.full(3, self.position_density * root)]
        return gtsam.noiseModel.Diagonal.Sigmas(sigmas)

    def initial_values(self, index: int) -> gtsam.Values:
        """Variables besides the pose that epoch ``index`` adds (none)."""
        return gtsam.Values()

    def factors(self, index: int, dt_s: float | None) -> gtsam.NonlinearFactorGraph:
        """Motion factor from epoch ``index - 1`` to ``index`` (none for the first epoch)."""
        graph = gtsam.NonlinearFactorGraph()
        if dt_s is not None:
            graph.add(gtsam.BetweenFactorPose3(pose_key(index - 1), pose_key(index),
                                               gtsam.Pose3(), self.noise(dt_s)))
        return graph

    def keys(self, index: int) -> list[int]:
        """Every key epoch ``index`` adds."""
        return [pose_key(index)]


@dataclass(frozen=True)
class ConstantVelocityPrior:
    """Noise densities of the constant-velocity model (module docstring).

    The defaults are sized to the office circle (accelerations of 0.17-0.2 m/s^2 that change over
    about a second, turn and wobble rates of 0.3 rad/s) with some margin; REPRODUCTION.md has the
    measured effect of other values. Tighter densities smooth more but bias a fast manoeuvre.
    """

    acceleration_density: float = 0.3
    rotation_density: float = 0.2
    initial_speed_std: float = 1.0

    name = "constant-velocity"

    def covariance(self, dt_s: float) -> NDArray[np.float64]:
        """Covariance (9 x 9) of the error of a step of ``dt_s`` seconds."""
        dt = max(dt_s, 1e-9)
        qa2 = self.acceleration_density**2
        covariance = np.zeros((9, 9))
        covariance[0:3, 0:3] = self.rotation_density**2 * dt * np.eye(3)
        covariance[3:6, 3:6] = qa2 * dt**3 / 3.0 * np.eye(3)
        covariance[3:6, 6:9] = covariance[6:9, 3:6] = qa2 * dt**2 / 2.0 * np.eye(3)
        covariance[6:9, 6:9] = qa2 * dt * np.eye(3)
        return covariance

    def initial_values(self, index: int) -> gtsam.Values:
        """Epoch ``index``'s velocity variable, starting at rest."""
        values = gtsam.Values()
        values.insert(velocity_key(index), np.zeros(3))
        return values

    def factors(self, index: int, dt_s: float | None) -> gtsam.NonlinearFactorGraph:
        """The step factor from epoch ``index - 1`` to ``index``; for the first epoch the weak
        prior on its velocity."""
        graph = gtsam.NonlinearFactorGraph()
        if dt_s is None:
            graph.add(gtsam.PriorFactorVector(velocity_key(index), np.zeros(3),
                                              gtsam.noiseModel.Isotropic.Sigma(
                                                  3, self.initial_speed_std)))
            return graph
        step = ConstantVelocityStep(dt_s)
        graph.add(gtsam.CustomFactor(
            gtsam.noiseModel.Gaussian.Covariance(self.covariance(dt_s)),
            [pose_key(index - 1), velocity_key(index - 1), pose_key(index), velocity_key(index)],
            step.residual))
        return graph

    def keys(self, index: int) -> list[int]:
        """Every key epoch ``index`` adds."""
        return [pose_key(index), velocity_key(index)]


MotionPrior = RandomWalkPrior | ConstantVelocityPrior


def constant_velocity_errors(previous_R: NDArray[np.float64], previous_t: NDArray[np.float64],
                             previous_v: NDArray[np.float64], current_R: NDArray[np.float64],
                             current_t: NDArray[np.float64], current_v: NDArray[np.float64],
                             dt_s: NDArray[np.float64]) -> NDArray[np.float64]:
    """The 9-vector errors of the module docstring for B steps at once, shape (B, 9).

    Rotations (B, 3, 3) and positions (B, 3) of the poses ``world_T_rx`` before and after each
    step, world velocities (B, 3) in m/s, step lengths (B,) in s.
    """
    relative = np.swapaxes(previous_R, -1, -2) @ current_R
    return np.concatenate([so3.log(relative),
                           current_t - previous_t - previous_v * np.asarray(dt_s)[:, None],
                           current_v - previous_v], axis=-1)


def constant_velocity_jacobians(previous_R: NDArray[np.float64], current_R: NDArray[np.float64],
                                errors: NDArray[np.float64], dt_s: NDArray[np.float64]
                                ) -> tuple[NDArray[np.float64], ...]:
    """Jacobians of :func:`constant_velocity_errors` for right perturbations ``[omega, v]`` of the
    poses: (B, 9, 6), (B, 9, 3), (B, 9, 6), (B, 9, 3) for the previous pose and velocity and the
    current pose and velocity."""
    count = errors.shape[0]
    right_inverse = so3.log_derivative(errors[:, :3])
    relative = np.swapaxes(previous_R, -1, -2) @ current_R
    d_previous, d_current = np.zeros((count, 9, 6)), np.zeros((count, 9, 6))
    d_previous[:, 0:3, 0:3] = -right_inverse @ np.swapaxes(relative, -1, -2)
    d_current[:, 0:3, 0:3] = right_inverse
    d_previous[:, 3:6, 3:6] = -previous_R
    d_current[:, 3:6, 3:6] = current_R
    d_previous_velocity, d_current_velocity = np.zeros((count, 9, 3)), np.zeros((count, 9, 3))
    d_previous_velocity[:, 3:6] = -np.asarray(dt_s)[:, None, None] * np.eye(3)
    d_previous_velocity[:, 6:9] = -np.eye(3)
    d_current_velocity[:, 6:9] = np.eye(3)
    return d_previous, d_previous_velocity, d_current, d_current_velocity


@dataclass(frozen=True)
class ConstantVelocityStep:
    """Error of one constant-velocity step and its Jacobians (``CustomFactor`` callback): a batch
    of one of :func:`constant_velocity_errors` and :func:`constant_velocity_jacobians`."""

    dt_s: float

    def error(self, previous: gtsam.Pose3, previous_velocity: NDArray[np.float64],
              current: gtsam.Pose3, current_velocity: NDArray[np.float64]) -> NDArray[np.float64]:
        """The 9-vector error of the module docstring."""
        return constant_velocity_errors(
            previous.rotation().matrix()[None], np.asarray(previous.translation())[None],
            np.asarray(previous_velocity)[None], current.rotation().matrix()[None],
            np.asarray(current.translation())[None], np.asarray(current_velocity)[None],
            np.array([self.dt_s]))[0]

    def jacobians(self, previous: gtsam.Pose3,
                  current: gtsam.Pose3, error: NDArray[np.float64]) -> list[NDArray[np.float64]]:
        """Jacobians (9x6, 9x3, 9x6, 9x3) for right perturbations ``[omega, v]`` of the poses."""
        blocks = constant_velocity_jacobians(previous.rotation().matrix()[None],
                                             current.rotation().matrix()[None], error[None],
                                             np.array([self.dt_s]))
        return [block[0] for block in blocks]

    def residual(self, factor: gtsam.CustomFactor, values: gtsam.Values,
                 jacobians: list[NDArray[np.float64]] | None) -> NDArray[np.float64]:
        """``CustomFactor`` callback; keys (pose k-1, velocity k-1, pose k, velocity k)."""
        keys = factor.keys()
        previous, current = values.atPose3(keys[0]), values.atPose3(keys[2])
        error = self.error(previous, values.atVector(keys[1]), current, values.atVector(keys[3]))
        if jacobians is not None:
            for slot, block in enumerate(self.jacobians(previous, current, error)):
                jacobians[slot] = block
        return error


def motion_prior(name: str) -> MotionPrior:
    """The motion prior called ``name`` (one of :data:`MOTION_MODELS`) with default densities."""
    priors = {RandomWalkPrior.name: RandomWalkPrior, ConstantVelocityPrior.name: ConstantVelocityPrior}
    if name not in priors:
        raise ValueError(f"motion model must be one of {MOTION_MODELS}, got {name!r}")
    return priors[name]()
