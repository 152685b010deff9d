"""The Cramer-Rao bound of a map survey (issue 28): LED positions and trajectory estimated
jointly from one log, with the map's priors (:mod:`~qada_gtsam.smoothing.map_survey`).

The survey's unknowns are every epoch's pose and velocity and every seen LED's position; its
information is that of the normalized differences (eq. 20's ``Sigma``, evaluated at the
predicted ``mu``), of the constant-velocity prior and of the LEDs' survey priors. The bound is the
inverse of that information at the given trajectory and map (the truth in a simulation), from the
survey's own linearization (:meth:`~qada_gtsam.smoothing.survey_problem.SurveyProblem.
linearize_survey`, the model's Jacobians): the LEDs' block by the Schur complement of the banded
trajectory, each pose's marginal with the LEDs' uncertainty added. An unbiased survey from this
log and these priors has no smaller covariance; the LEDs' directions the log does not determine
show as posterior stds at their prior's (:func:`~qada_gtsam.smoothing.survey_gauge.gauge_modes`).
"""

from __future__ import annotations

import itertools
from collections.abc import Sequence
from dataclasses import dataclass, field

import gtsam
import numpy as np
import scipy.linalg
from numpy.typing import NDArray

from qada_gtsam.assessment.dark_rule import weights_mu_at, weights_mu_of_rows
from qada_gtsam.config import LedMap, ReceiverSpec
from qada_gtsam.epoch import EpochObservation
from qada_gtsam.epoch_table import EpochTable, RaggedRows
from qada_gtsam.factors.level_floor import LevelFloor
from qada_gtsam.factors.motion import ConstantVelocityPrior
from qada_gtsam.intrinsics import Intrinsics
from qada_gtsam.smoothing.banded_algebra import arrow_shared_part
from qada_gtsam.smoothing.survey_gauge import GaugeMode, WeakDirection, gauge_report
from qada_gtsam.smoothing.survey_problem import SurveyState, arrow_covariances, survey_setup


@dataclass(frozen=True)
class SurveyBound:
    """:func:`survey_bound`'s result.

    Attributes
    ----------
    led_rms_m : float
        ``sqrt(trace(P_LEDs) / M)``: the bound on the seen LEDs' 3-D RMS error, m.
    position_rms_m : float
        ``sqrt(mean_k trace(P_position,k))``: the bound on the trajectory's position RMS, m.
    led_ids : list of int
        The M LEDs the log saw, in the map's order.
    led_covariance : ndarray, shape (3M, 3M)
        Their joint bound, m^2.
    gauge : list of GaugeMode
        How much of each similarity direction of the map the priors hold.
    weak_directions : list of WeakDirection
        The eigen-directions of the map the log leaves to the priors, weakest first
        (:func:`~qada_gtsam.smoothing.survey_gauge.weak_directions`).
    led_covariance_exact_map : ndarray, shape (3M, 3M); position_rms_exact_map_m : float
        The LEDs' covariance and the position RMS when the map is exact and stated at its
        covariances (the priors ``Lambda`` centred on the truth): the survey's error is then
        only the data's part of the posterior ``P``, ``P - P Lambda P`` (``Lambda`` on the
        LEDs only), and a pose's
        ``A^-1 + X (S^-1 - S^-1 Lambda S^-1) X^T`` (``S^-1`` the LEDs' block of ``P``,
        ``X = A^-1 B``): what refining an exact map costs the trajectory against
        :attr:`position_rms_m` of the known map, m.
    """

    led_rms_m: float
    position_rms_m: float
    led_ids: list[int]
    led_covariance: NDArray[np.float64]
    gauge: list[GaugeMode]
    weak_directions: list[WeakDirection] = field(default_factory=list)
    led_covariance_exact_map: NDArray[np.float64] | None = None
    position_rms_exact_map_m: float | None = None

    @property
    def led_rms_exact_map_m(self) -> float | None:
        """:attr:`led_rms_m` with the map exact (:attr:`led_covariance_exact_map`), m; ``None``
        when not computed."""
        if self.led_covariance_exact_map is None:
            return None
        return self.led_rms_over(self.led_ids, exact_map=True)

    def led_rms_over(self, led_ids: Sequence[int], exact_map: bool = False) -> float:
        """The bound on the 3-D RMS error of the LEDs ``led_ids`` (some of :attr:`led_ids`:
        those the survey refines, say), m; with ``exact_map`` when the map is exact."""
        covariance = self.led_covariance_exact_map if exact_map else self.led_covariance
        if covariance is None:
            raise ValueError("this bound was computed without exact_map=True")
        slots = [self.led_ids.index(int(led_id)) for led_id in led_ids]
        if not slots:
            return 0.0
        return float(np.sqrt(np.mean([np.trace(covariance[3 * slot:3 * slot + 3,
                                                          3 * slot:3 * slot + 3])
                                      for slot in slots])))

    def to_dict(self) -> dict:
        """The numbers (not the covariance), for YAML/JSON."""
        return {"led_rms_m": self.led_rms_m, "position_rms_m": self.position_rms_m,
                "led_rms_exact_map_m": self.led_rms_exact_map_m,
                "position_rms_exact_map_m": self.position_rms_exact_map_m,
                "led_ids": list(self.led_ids), "gauge": [mode.to_dict() for mode in self.gauge],
                "weak_directions": [weak.to_dict() for weak in self.weak_directions]}


def _predicted_mu(epochs: Sequence[EpochObservation], world_R_rx: NDArray[np.float64],
                  world_t_rx: NDArray[np.float64], k: NDArray[np.float64],
                  aperture_radius: float) -> RaggedRows | list[NDArray[np.float64] | None]:
    """Each observation's ``mu`` at its epoch's pose: where the bound evaluates ``Sigma``
    (:func:`~qada_gtsam.assessment.dark_rule.weights_mu_at`, for a table all rows at once)."""
    if isinstance(epochs, EpochTable):
        present = epochs.sizes() > 0
        weights, _ = weights_mu_of_rows(epochs, world_R_rx, world_t_rx, present, k,
                                        aperture_radius)
        return RaggedRows(weights, epochs.bounds - epochs.rows.start, present)
    return [weights_mu_at(epoch, gtsam.Pose3(gtsam.Rot3(world_R_rx[index]), world_t_rx[index]),
                          k, aperture_radius) for index, epoch in enumerate(epochs)]


def survey_bound(epochs: Sequence[EpochObservation], stamps_ns: NDArray[np.int64],
                 receiver: ReceiverSpec, led_map: LedMap, world_R_rx: NDArray[np.float64],
                 world_t_rx: NDArray[np.float64], *,
                 velocities: NDArray[np.float64] | None = None,
                 intrinsics: Intrinsics | None = None,
                 prior: ConstantVelocityPrior | None = None,
                 position_std: float | None = None,
                 ground_truth: tuple[NDArray[np.float64], float] | None = None,
                 level_floor: LevelFloor | None = None, imu=None,
                 log_starts: Sequence[int] = (0,), exact_map: bool = False) -> SurveyBound:
    """The bound of the module docstring at the trajectory ``world_R_rx`` (K, 3, 3),
    ``world_t_rx`` (K, 3) m and ``velocities`` (K, 3) m/s (default: the positions' finite
    differences) and at the map ``led_map`` (its positions and survey covariances, or
    ``position_std`` for LEDs that state none), for the LEDs ``epochs`` hold (one per stamp of
    ``stamps_ns`` (K,), the receiver ``intrinsics`` fixed, the motion ``prior`` the survey's);
    ``ground_truth`` (positions (K, 3) m, NaN rows for none, and their std) adds the survey's
    position priors of ``--use-ground-truth``, ``level_floor`` the survey's ``--height``.
    ``imu`` = ``(ImuTrack, ImuSpec, biases (K, 6))`` bounds ``qada survey --imu`` instead
    (:mod:`~qada_gtsam.inertial.survey`), at the IMU's biases (accelerometer then gyroscope,
    m/s^2 and rad/s) at each epoch. ``log_starts`` are the first epochs of logs joined as
    :func:`~qada_gtsam.pipelines.survey.survey_logs` joins them (the default velocities then
    each log's own differences). ``exact_map`` also computes the bound's covariances for an
    exact map stated at the same priors (:func:`exact_map_covariances`: one more pass over the
    epochs).
    """
    prior = prior or ConstantVelocityPrior()
    k = (intrinsics or receiver.intrinsics).model_vector()
    world_R_rx = np.asarray(world_R_rx, dtype=np.float64)
    world_t_rx = np.asarray(world_t_rx, dtype=np.float64)
    weights = _predicted_mu(epochs, world_R_rx, world_t_rx, k, receiver.aperture_radius)
    adjoint = None
    if imu is None:
        if velocities is None:
            bounds = [*(int(start) for start in log_starts), len(world_t_rx)]
            seconds = np.asarray(stamps_ns, dtype=np.int64) * 1e-9
            velocities = np.concatenate([
                np.gradient(world_t_rx[start:stop], seconds[start:stop], axis=0)
                if stop - start > 1 else np.zeros((stop - start, 3))
                for start, stop in itertools.pairwise(bounds)])
        setup = survey_setup(epochs, stamps_ns, receiver, led_map, k, prior, position_std,
                             ground_truth, weights_mu=weights, level_floor=level_floor,
                             log_starts=log_starts)
        state = SurveyState(world_R_rx, world_t_rx, np.asarray(velocities, dtype=np.float64),
                            led_map.positions[setup.free].copy(), k.copy())
    else:
        if ground_truth is not None:
            raise ValueError("the inertial survey takes no ground-truth priors")
        setup, state, adjoint = _inertial_setup(epochs, stamps_ns, receiver, led_map, k,
                                                world_R_rx, world_t_rx, imu, position_std,
                                                weights, level_floor)
    free = setup.free
    system = setup.problem.linearize_survey(state)
    shared, conditional, poses = arrow_covariances(system)
    led_covariance = shared[:3 * free.size, :3 * free.size]
    exact_leds = exact_position_rms = None
    if exact_map:
        exact_covariance, exact_poses = exact_map_covariances(
            system, shared, conditional, np.linalg.inv(setup.survey_covariances[free]))
        exact_leds = exact_covariance[:3 * free.size, :3 * free.size]
        if adjoint is not None:
            exact_poses = adjoint @ exact_poses @ adjoint.T
        exact_position_rms = _position_rms(exact_poses)
    system = None
    if adjoint is not None:  # the IMU poses' marginals as the receiver's
        poses = adjoint @ poses @ adjoint.T
    gauge, weak = gauge_report(led_map.positions[free], led_covariance,
                               setup.survey_covariances[free], led_map.ids[free],
                               with_gauge=ground_truth is None)  # what survey_map reports
    return SurveyBound(float(np.sqrt(np.trace(led_covariance) / max(free.size, 1))),
                       _position_rms(poses), [int(led_map.ids[row]) for row in free],
                       led_covariance, gauge, weak, exact_leds, exact_position_rms)


def exact_map_covariances(system, shared_covariance: NDArray[np.float64],
                          conditional: NDArray[np.float64],
                          prior_information: NDArray[np.float64]
                          ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """The survey's error covariances when the map is exact and its priors centred on it.

    The survey's estimate then errs only by the data's part of its posterior: with ``H`` the
    whole information and ``Lambda`` the LED priors' (on the LED rows only), the error is
    ``P g`` for the data's score ``g`` (covariance ``H - Lambda``), so its covariance is
    ``P (H - Lambda) P = P - P Lambda P``. On the arrow system: the shared block
    ``S^-1 - S^-1 Lambda S^-1`` and each pose's ``A^-1 + X (S^-1 - S^-1 Lambda S^-1) X^T``.

    Parameters
    ----------
    system
        The arrow system at the truth (:meth:`~qada_gtsam.smoothing.survey_problem.
        SurveyProblem.linearize_survey`).
    shared_covariance : ndarray, shape (S, S)
        ``S^-1``, the shared variables' (the LEDs' 3M first).
    conditional : ndarray, shape (K, 6, 6)
        Each pose's block of ``A^-1`` (:func:`~qada_gtsam.smoothing.survey_problem.
        arrow_covariances`).
    prior_information : ndarray, shape (M, 3, 3)
        The LED priors' information, m^-2.

    Returns
    -------
    shared : ndarray, shape (S, S)
    poses : ndarray, shape (K, 6, 6)
    """
    led_columns = shared_covariance[:, :3 * prior_information.shape[0]]
    exact = shared_covariance - led_columns @ scipy.linalg.block_diag(*prior_information) \
        @ led_columns.T
    exact = 0.5 * (exact + exact.T)
    return exact, conditional + arrow_shared_part(system, exact, keep=6)


def _position_rms(pose_covariances: NDArray[np.float64]) -> float:
    """``sqrt(mean_k trace(P_position,k))`` of pose covariances (K, 6, 6), tangent
    ``[omega, v]``: a trajectory's 3-D position RMS, m."""
    return float(np.sqrt(np.mean(np.trace(pose_covariances[:, 3:6, 3:6], axis1=1, axis2=2))))


def _inertial_setup(epochs, stamps_ns, receiver: ReceiverSpec, led_map: LedMap, k, world_R_rx,
                    world_t_rx, imu, position_std, weights, level_floor):
    """The inertial survey's problem (:mod:`~qada_gtsam.inertial.survey`) and its state at the
    truth: the IMU's poses and velocities from the receiver's, its biases given; and the
    adjoint that maps the IMU poses' covariances to the receiver's."""
    from qada_gtsam.imu.validation import validate_imu
    from qada_gtsam.inertial.graph import MAX_IMU_GAP_SAMPLES
    from qada_gtsam.inertial.preintegrated import preintegrated_intervals
    from qada_gtsam.inertial.preintegration import imu_intervals
    from qada_gtsam.inertial.survey import InertialSurveyProblem, InertialSurveyState

    track, spec, biases = imu
    stamps = np.asarray(stamps_ns, dtype=np.int64)
    intervals = preintegrated_intervals(imu_intervals(
        validate_imu(track, spec.update_rate, MAX_IMU_GAP_SAMPLES).track, spec, stamps), spec)
    rx_T_imu = gtsam.Pose3(spec.rx_T_imu)
    imu_T_rx = rx_T_imu.inverse()
    world_R_imu = world_R_rx @ rx_T_imu.rotation().matrix()
    world_t_imu = world_t_rx + world_R_rx @ np.asarray(rx_T_imu.translation())
    velocities = np.gradient(world_t_imu, stamps * 1e-9, axis=0)
    motion = ConstantVelocityPrior()

    def problem_of(solved_epochs, leds, weights_mu):
        return InertialSurveyProblem(solved_epochs, stamps, receiver, k, imu_T_rx, intervals,
                                     spec, motion, leds, weights_mu, level_floor)

    setup = survey_setup(epochs, stamps, receiver, led_map, k, motion, position_std,
                         weights_mu=weights, problem_of=problem_of)
    state = InertialSurveyState(world_R_imu, world_t_imu, velocities,
                                np.asarray(biases, dtype=np.float64),
                                led_map.positions[setup.free].copy())
    return setup, state, imu_T_rx.inverse().AdjointMap()
