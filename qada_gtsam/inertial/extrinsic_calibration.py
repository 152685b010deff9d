"""The receiver-IMU extrinsic and time offset from a moving log (Kalibr's camera-IMU job, for a
QADA): ``qada calibrate BAG --imu IMU.yaml --estimate-extrinsic``.

The inertial smoother's graph (:mod:`~qada_gtsam.inertial.graph`) with two more variables:
the extrinsic ``imu_T_rx`` (a ``Pose3``) and the change ``delta`` of the time offset from the
file's (s). The IMU intervals are integrated at the file's offset; an epoch's receiver pose is
then the IMU pose at its node moved back along the body's twist by ``delta``
(``X Exp(-delta [omega, R^T v]) imu_T_rx``, :func:`~qada_gtsam.factors.normdiff_factors.extrinsic_factor`;
``omega`` the gyro at the epoch), which holds to first order in ``delta`` times the motion over it
(a few milliseconds). When the estimate moves the offset by more than :data:`REINTEGRATE_S`, the
intervals are integrated again at the new offset and the graph is solved once more.

Weak priors keep the solve defined where the motion does not excite a direction (the file's
extrinsic, :data:`EXTRINSIC_PRIOR_STD`; the file's offset, :data:`OFFSET_PRIOR_STD`); the
marginal covariance says what the log determined. Each component whose 3-sigma exceeds what the
tracking needs (:data:`OBSERVABILITY_LIMITS`) is named in a warning, with the motion's
excitation: the RMS rotation rate about each receiver axis and the RMS of the specific force's
variation.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, replace

import gtsam
import numpy as np
from numpy.typing import NDArray

from qada_gtsam.config import ReceiverSpec
from qada_gtsam.epoch import EpochObservation
from qada_gtsam.factors.motion import ConstantVelocityPrior, pose_key, velocity_key
from qada_gtsam.factors.normdiff import NormDiffModel
from qada_gtsam.factors.normdiff_factors import extrinsic_factor
from qada_gtsam.imu.spec import ImuSpec
from qada_gtsam.imu.validation import validate_imu
from qada_gtsam.inertial.graph import optimize, prepared, start_values
from qada_gtsam.inertial.preintegration import (
    MAX_IMU_GAP_SAMPLES,
    imu_intervals,
    inertial_factors,
)
from qada_gtsam.intrinsics import Intrinsics
from qada_gtsam.rss_log import ImuTrack

EXTRINSIC_KEY = gtsam.symbol("e", 0)
OFFSET_KEY = gtsam.symbol("d", 0)
#: Std of the weak prior at the file's extrinsic: rotation (rad), translation (m).
EXTRINSIC_PRIOR_STD = (0.2, 0.2)
#: Std of the weak prior at the file's time offset, s.
OFFSET_PRIOR_STD = 0.05
#: Integration steps per IMU sample period here: GTSAM's first-order steps lag the motion by a
#: fraction of a step, which the time offset absorbs (4 steps at 200 Hz: +1.10 ms on a 30 s log
#: whose offset std is 0.52 ms; 16 steps: +0.34 ms).
CALIBRATION_SUBSTEPS = 16
#: Re-integrate the IMU when the offset moved by more than this, s.
REINTEGRATE_S = 1e-3
#: A component whose posterior std exceeds this fraction of its prior's alone is held by the
#: weak priors, not by the log (the log adds less than 3 times their information): the log does
#: not determine the calibration, and no covariance is reported. (The graph's marginals found
#: such systems indeterminate numerically; on the banded path, 2 logs without the wobble gave
#: the lever arm 17.5 of the prior's 20 cm, the rotation about the vertical 7 of its 11.5 deg.)
PRIOR_HELD_FRACTION = 0.5
#: 3-sigma beyond which a component is reported poorly observable: rotation (deg), lever arm
#: (m), time offset (s).
OBSERVABILITY_LIMITS = (0.5, 0.01, 0.002)


@dataclass(frozen=True)
class ExtrinsicCalibration:
    """The estimate and its uncertainty.

    Attributes
    ----------
    spec : ImuSpec
        The IMU file with the estimated ``T_rx_imu`` and ``time_offset``.
    covariance : ndarray, shape (7, 7)
        Over ``[rotation (rad, 3), lever arm (m, 3, receiver frame), time offset (s)]``: the
        rotation as a right perturbation of ``rx_T_imu``.
    rotation_std_deg, lever_arm_std_m : ndarray, shape (3,)
    time_offset_std_s : float
    excitation : dict
        RMS rotation rate about the receiver's x, y, z (rad/s) and RMS specific-force variation
        (m/s^2).
    warnings : list of str
        The poorly observable components, one line each.
    iterations : int
    converged : bool
    """

    spec: ImuSpec
    covariance: NDArray[np.float64]
    rotation_std_deg: NDArray[np.float64]
    lever_arm_std_m: NDArray[np.float64]
    time_offset_std_s: float
    excitation: dict
    warnings: list[str]
    iterations: int
    converged: bool

    def to_dict(self) -> dict:
        return {"T_rx_imu": self.spec.rx_T_imu.tolist(), "time_offset": self.spec.time_offset,
                "rotation_std_deg": self.rotation_std_deg.tolist(),
                "lever_arm_std_m": self.lever_arm_std_m.tolist(),
                "time_offset_std_s": self.time_offset_std_s,
                "covariance": self.covariance.tolist(), "excitation": self.excitation,
                "warnings": self.warnings, "iterations": self.iterations,
                "converged": self.converged}


def _gyro_at(imu: ImuTrack, times_ns: NDArray[np.int64],
             stamps: NDArray[np.int64]) -> NDArray[np.float64]:
    """The gyro interpolated at ``stamps`` (receiver clock), (K, 3)."""
    return np.column_stack([np.interp(stamps, times_ns, imu.angular_velocity[:, axis])
                            for axis in range(3)])


def extrinsic_priors(spec: ImuSpec, prior: ImuSpec
                     ) -> tuple[gtsam.PriorFactorPose3, gtsam.PriorFactorVector]:
    """The weak priors at the file's (``prior``'s) extrinsic and offset, the offset's relative
    to ``spec``'s."""
    sigmas = np.repeat(EXTRINSIC_PRIOR_STD, 3)
    return (gtsam.PriorFactorPose3(EXTRINSIC_KEY, gtsam.Pose3(prior.rx_T_imu).inverse(),
                                   gtsam.noiseModel.Diagonal.Sigmas(sigmas)),
            gtsam.PriorFactorVector(OFFSET_KEY, np.array([prior.time_offset - spec.time_offset]),
                                    gtsam.noiseModel.Isotropic.Sigma(1, OFFSET_PRIOR_STD)))


def _solve_batched(epochs, stamps, receiver, imu, spec, k, intrinsics, motion, max_iterations,
                   start, prior: ImuSpec):
    """:func:`_solve` on the banded path (:mod:`~qada_gtsam.inertial.banded_extrinsic`): the
    state (an :class:`~qada_gtsam.inertial.banded_extrinsic.ExtrinsicState`), the shared
    unknowns' joint covariance, the iterations and whether it converged."""
    from qada_gtsam.inertial.banded_extrinsic import (
        ExtrinsicBatchProblem,
        ExtrinsicState,
        solve_extrinsic_banded,
    )
    from qada_gtsam.inertial.graph import start_states
    from qada_gtsam.inertial.preintegrated import preintegrated_intervals

    times = imu.stamps_ns + round(spec.time_offset * 1e9)
    intervals = preintegrated_intervals(imu_intervals(imu, spec, stamps, CALIBRATION_SUBSTEPS),
                                        spec)
    imu_T_rx = gtsam.Pose3(spec.rx_T_imu).inverse()
    problem = ExtrinsicBatchProblem(epochs, stamps, receiver, k, intervals, spec, motion,
                                    _gyro_at(imu, times, stamps),
                                    *extrinsic_priors(spec, prior))
    if start is None:
        bodies, velocities = start_states(epochs, stamps, receiver, intrinsics,
                                          imu_T_rx.inverse(), len(epochs))
        start = ExtrinsicState(np.array([body.rotation().matrix() for body in bodies]),
                               np.array([np.asarray(body.translation()) for body in bodies]),
                               np.asarray(velocities, dtype=np.float64).reshape(-1, 3),
                               np.zeros((len(bodies), 6)), imu_T_rx, 0.0)
    else:  # the last solve's estimate, its offset now in ``spec``
        start = replace(start, delta=0.0)
    outcome, covariance = solve_extrinsic_banded(problem, start, max_iterations=max_iterations)
    return outcome.state, covariance, outcome.iterations, outcome.converged


def _solve(epochs, stamps, receiver, imu, spec, k, intrinsics, motion, max_iterations,
           start: gtsam.Values | None, prior: ImuSpec):
    """The graph at ``spec``'s offset (``delta`` relative to it), its priors at ``prior``'s
    (the file's) values, solved from ``start`` (default: the smoother's start)."""
    times = imu.stamps_ns + round(spec.time_offset * 1e9)
    intervals = imu_intervals(imu, spec, stamps, CALIBRATION_SUBSTEPS)
    imu_T_rx = gtsam.Pose3(spec.rx_T_imu).inverse()
    omegas = _gyro_at(imu, times, stamps)
    graph = gtsam.NonlinearFactorGraph()
    for index, epoch in enumerate(epochs):
        if len(epoch):
            model = NormDiffModel(epoch, receiver.aperture_radius, receiver.noise_correlation)
            graph.add(extrinsic_factor(pose_key(index), velocity_key(index), EXTRINSIC_KEY,
                                       OFFSET_KEY, model, k, omegas[index]))
    graph.push_back(inertial_factors(intervals, spec, stamps, motion))
    for factor in extrinsic_priors(spec, prior):
        graph.add(factor)
    if start is None:
        values = start_values(epochs, stamps, receiver, intrinsics, imu_T_rx.inverse(),
                              len(epochs))
        values.insert(EXTRINSIC_KEY, imu_T_rx)
        values.insert(OFFSET_KEY, np.zeros(1))
    else:  # the last solve's estimate, its offset now in ``spec``
        values = gtsam.Values(start)
        values.update(OFFSET_KEY, np.zeros(1))
    return graph, *optimize(graph, values, max_iterations)


def calibrate_extrinsic(epochs: Sequence[EpochObservation], stamps_ns: NDArray[np.int64],
                        receiver: ReceiverSpec, imu: ImuTrack, spec: ImuSpec, *,
                        intrinsics: Intrinsics | None = None,
                        motion: ConstantVelocityPrior | None = None,
                        max_iterations: int = 50, solver: str = "auto") -> ExtrinsicCalibration:
    """Estimate ``T_rx_imu`` and ``time_offset`` from a moving log (module docstring); ``spec``
    gives their starting values and the noise model. ``solver``: ``batched`` (the banded path,
    :mod:`~qada_gtsam.inertial.banded_extrinsic`; point sources), ``graph`` (GTSAM's graph, the
    reference) or ``auto`` (batched wherever it applies)."""
    from qada_gtsam.inertial.graph import batched_path

    stamps, intrinsics, k, epochs, motion = prepared(epochs, stamps_ns, receiver, intrinsics,
                                                     motion)
    batched = batched_path(solver, epochs, "calibration")
    imu = validate_imu(imu, spec.update_rate, MAX_IMU_GAP_SAMPLES).track
    current, start, iterations = spec, None, 0
    for _ in range(3):  # re-integrate while the offset moves
        if batched:
            start, joint, used, converged = _solve_batched(
                epochs, stamps, receiver, imu, current, k, intrinsics, motion, max_iterations,
                start, spec)
            delta, imu_T_rx = start.delta, start.extrinsic
        else:
            graph, start, used, converged, _ = _solve(epochs, stamps, receiver, imu, current, k,
                                                      intrinsics, motion, max_iterations, start,
                                                      spec)
            delta = float(start.atVector(OFFSET_KEY)[0])
            imu_T_rx = start.atPose3(EXTRINSIC_KEY)
        iterations += used
        current = replace(current, rx_T_imu=imu_T_rx.inverse().matrix(),
                          time_offset=current.time_offset + delta)
        if abs(delta) <= REINTEGRATE_S:
            break
    if not batched:
        try:
            marginals = gtsam.Marginals(graph, start)
            joint = marginals.jointMarginalCovariance([EXTRINSIC_KEY, OFFSET_KEY]).fullMatrix()
        except RuntimeError:  # indeterminate: some direction only the weak priors hold
            joint = np.full((7, 7), np.nan)
    # imu_T_rx = C; rx_T_imu = C^-1: (C Exp(xi))^-1 = C^-1 Exp(-Ad_C xi)
    to_rx_T_imu = np.zeros((7, 7))
    to_rx_T_imu[:6, :6] = -imu_T_rx.AdjointMap()
    to_rx_T_imu[6, 6] = 1.0
    to_receiver = np.eye(7)
    to_receiver[3:6, 3:6] = current.rx_R_imu  # its translation part is in the IMU frame
    transform = to_receiver @ to_rx_T_imu  # to the right perturbation of rx_T_imu
    covariance = transform @ joint @ transform.T
    priors_alone = transform @ np.diag(np.concatenate([np.repeat(EXTRINSIC_PRIOR_STD, 3),
                                                       [OFFSET_PRIOR_STD]]) ** 2) @ transform.T
    std = np.sqrt(np.diag(covariance))
    if np.any(std > PRIOR_HELD_FRACTION * np.sqrt(np.diag(priors_alone))):
        covariance = np.full((7, 7), np.nan)  # the weak priors, not the log, hold it
        std = np.full(7, np.nan)
    excitation = _excitation(imu, current)
    calibration = ExtrinsicCalibration(current, covariance, np.degrees(std[:3]), std[3:6],
                                       float(std[6]), excitation, [], iterations, converged)
    return replace(calibration, warnings=_observability_warnings(calibration))


def _excitation(imu: ImuTrack, spec: ImuSpec) -> dict:
    """RMS rotation rate about the receiver's axes and RMS specific-force variation."""
    rates = np.asarray(imu.angular_velocity) @ spec.rx_R_imu.T  # in the receiver frame
    force = np.asarray(imu.linear_acceleration)
    return {"rotation_rate_rms_rad_s": np.sqrt(np.mean(rates**2, axis=0)).tolist(),
            "specific_force_variation_rms_m_s2": float(np.sqrt(np.mean(
                np.sum((force - force.mean(axis=0)) ** 2, axis=1))))}


def _observability_warnings(calibration: ExtrinsicCalibration) -> list[str]:
    """One line per component whose 3-sigma exceeds :data:`OBSERVABILITY_LIMITS`; one line for
    all when GTSAM found the system indeterminate (the covariance is NaN)."""
    rotation_limit, lever_limit, offset_limit = OBSERVABILITY_LIMITS
    rates = calibration.excitation["rotation_rate_rms_rad_s"]
    motion = ("rotation rate RMS about the receiver's x, y, z: "
              + ", ".join(f"{rate:.3f}" for rate in rates) + " rad/s; specific-force variation "
              f"{calibration.excitation['specific_force_variation_rms_m_s2']:.3f} m/s^2")
    if not np.all(np.isfinite(calibration.covariance)):
        return [f"the extrinsic and time offset are not determined by this log: the weak priors "
                f"hold some of it (a component's std above half the prior's, or GTSAM found the "
                f"system indeterminate), so no covariance is reported ({motion}); record a log "
                f"that rotates about every axis"]
    warnings = []
    for axis, name in enumerate("xyz"):
        if 3 * calibration.lever_arm_std_m[axis] > lever_limit:
            warnings.append(f"the lever arm along the receiver's {name} is poorly observable "
                            f"(std {calibration.lever_arm_std_m[axis] * 100:.2f} cm): the motion "
                            f"does not excite it ({motion}); rotate about the other axes")
    if 3 * np.max(calibration.rotation_std_deg) > rotation_limit:
        warnings.append(f"the IMU's rotation is poorly observable (std up to "
                        f"{np.max(calibration.rotation_std_deg):.2f} deg; {motion})")
    if 3 * calibration.time_offset_std_s > offset_limit:
        warnings.append(f"the time offset is poorly observable (std "
                        f"{calibration.time_offset_std_s * 1e3:.2f} ms): move faster or turn "
                        f"more ({motion})")
    return warnings
