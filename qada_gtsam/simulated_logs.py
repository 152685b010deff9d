"""Simulated logs in the form a bag holds them (:class:`~qada_gtsam.rss_log.RssLog`), with ground
truth: a bench calibration log and the office circle.

The simulated receiver reports the LEDs its demodulator detects: light reaching the aperture from
the front, inside the field of view, with a received SNR of at least :data:`DETECTION_SNR_DB`.
A partly lit QPD still reports all four quadrants, and the importer's usability rules then decide
(a quadrant that receives only noise can read zero or slightly negative). The RSS are the
simulator's, noise and all.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field, replace

import numpy as np
from numpy.typing import NDArray

from qada_gtsam.config import LedMap, ReceiverSpec
from qada_gtsam.faults import FaultSettings, logged_stamps
from qada_gtsam.imu.simulation import SimulatedImu, simulate_imu
from qada_gtsam.imu.spec import ImuSpec
from qada_gtsam.intrinsics import Intrinsics
from qada_gtsam.model.usability import Usability
from qada_gtsam.rss_log import PoseTrack, RssEpoch, RssLog
from qada_gtsam.scenarios import load_scenario
from qada_gtsam.scenarios.ground_robot import ground_robot
from qada_gtsam.scenarios.trajectory import office_circle
from qada_gtsam.simulation import AsBuiltTruth, simulate_observations

#: Geometric reasons under which the receiver does not report an LED at all.
_NOT_DETECTED = (Usability.BEHIND, Usability.OUTSIDE_FOV)
#: Received SNR (eq. 20, dB) below which the simulated receiver does not detect an LED.
DETECTION_SNR_DB = 14.0
#: The office logs' paths (:func:`office_circle_log`).
OFFICE_PATHS = ("circle", "ground-robot")
#: The ground robot's roll and pitch amplitude, degrees (its tilt under 2 degrees).
GROUND_ROBOT_TILT_DEG = 1.4


@dataclass(frozen=True)
class SimulatedLog:
    """A simulated log and what a user of it needs: the LED map, the receiver as the user knows it
    (design intrinsics and the noise level) and the true intrinsics of the simulated receiver."""

    log: RssLog
    led_map: LedMap
    receiver: ReceiverSpec
    true_intrinsics: Intrinsics
    as_built: AsBuiltTruth = field(default_factory=AsBuiltTruth)
    imu: SimulatedImu | None = None


def rss_log_from_poses(stamps_ns: NDArray[np.int64], world_R_rx: NDArray[np.float64],
                       world_t_rx: NDArray[np.float64], led_map: LedMap, receiver: ReceiverSpec,
                       true_intrinsics: Intrinsics, noise_std: float,
                       rng: np.random.Generator, *, power_sigma: float = 0.0,
                       faults: FaultSettings | None = None,
                       fault_rng: np.random.Generator | None = None) -> RssLog:
    """Simulate the RSS at each timed pose; ground truth is the poses themselves.

    ``power_sigma`` and ``faults`` (:mod:`qada_gtsam.faults`, drawn from ``fault_rng``) make a
    faulty log: the RSS carry the faults, the RSS stamps the jitter, and gaps hold no RSS message
    (the ground truth keeps every pose).

    Parameters
    ----------
    stamps_ns : ndarray of int64, shape (K,)
    world_R_rx : ndarray, shape (K, 3, 3)
    world_t_rx : ndarray, shape (K, 3), m
    led_map, receiver, true_intrinsics
        The scene and the simulated receiver.
    noise_std : float
        Per-quadrant noise std, A.
    rng : numpy.random.Generator
    """
    if faults is not None and faults.active and fault_rng is None:
        raise ValueError("faults need their own generator (fault_rng)")
    sim = simulate_observations(world_R_rx, world_t_rx, led_map, receiver, true_intrinsics,
                                noise_std, rng, power_sigma=power_sigma, faults=faults,
                                fault_rng=fault_rng)
    detected = ~np.isin(sim.reasons, _NOT_DETECTED) & (sim.snr >= 10 ** (DETECTION_SNR_DB / 10))
    if sim.faults is not None:  # an LED in outage is still reported (the importer must cope)
        detected |= sim.faults.dark & ~np.isin(sim.reasons, _NOT_DETECTED)
    stamps, kept = np.asarray(stamps_ns, dtype=np.int64), np.ones(len(stamps_ns), dtype=bool)
    if faults is not None and (faults.stamp_jitter_ms > 0 or faults.gaps):
        stamps, kept = logged_stamps(stamps, faults, fault_rng, drop_out_of_order=False)
    epochs = [RssEpoch(int(stamps[index]), led_map.ids[detected[index]].astype(np.int64),
                       sim.rss[index, detected[index]]) for index in np.flatnonzero(kept)]
    truth = PoseTrack(np.asarray(stamps_ns, dtype=np.int64), np.asarray(world_R_rx, float),
                      np.asarray(world_t_rx, float))
    return RssLog(epochs, ground_truth=truth)


def office_circle_log(rng: np.random.Generator, *, power_w: float = 5.0, duration_s: float = 60.0,
                      speed_m_s: float = 0.5, rate_hz: float = 50.0,
                      wobble_deg: float | None = None,
                      receiver: ReceiverSpec | None = None,
                      true_intrinsics: Intrinsics | None = None,
                      start_ns: int = 1_700_000_000_000_000_000, power_sigma: float = 0.0,
                      faults: FaultSettings | None = None,
                      fault_rng: np.random.Generator | None = None,
                      as_built: AsBuiltTruth | None = None,
                      imu: ImuSpec | None = None, lap_phase_rad: float = 0.0,
                      path: str = "circle") -> SimulatedLog:
    """The office circle (:func:`~qada_gtsam.scenarios.trajectory.office_circle_trajectory`) as a
    log; with ``imu``, with an IMU stream (:func:`~qada_gtsam.imu.simulation.simulate_imu`, its
    noise from a generator drawn from ``rng`` after the RSS, which the IMU leaves unchanged).

    ``receiver`` is the receiver as its user knows it (default: the office scenario's, with design
    intrinsics); the simulated one has ``true_intrinsics`` (default: the same values). The noise is
    the receiver's ``noise_std`` (default: the office scenario's). ``power_sigma``, ``faults``
    and ``fault_rng`` as in :func:`rss_log_from_poses`. ``as_built`` gives the simulated receiver
    quadrant gains and a dead cross and the luminaires a radius; the returned map states that
    radius (a luminaire's size is measured, not calibrated), the receiver keeps its design values.
    ``path`` is one of :data:`OFFICE_PATHS`: ``circle``, or ``ground-robot``, a figure eight at
    0.30 m over a level floor (:mod:`~qada_gtsam.scenarios.ground_robot`; ``wobble_deg`` is then
    its roll and pitch, default 1.4 degrees).
    """
    if path not in OFFICE_PATHS:
        raise ValueError(f"path must be one of {', '.join(OFFICE_PATHS)}, got {path!r}")
    as_built = as_built or AsBuiltTruth()
    office = load_scenario("paper_office")
    leds = as_built.luminaires(office.led_map(power_w))
    receiver = receiver or office.receiver
    if receiver.noise_std is None:
        receiver = replace(receiver, noise_std=office.noise_std())
    truth = as_built.receiver_intrinsics(true_intrinsics or receiver.intrinsics)
    if path == "ground-robot":
        trajectory, circle = ground_robot(speed_m_s=speed_m_s, rate_hz=rate_hz,
                                          duration_s=duration_s, rng=rng,
                                          tilt_deg=GROUND_ROBOT_TILT_DEG if wobble_deg is None
                                          else wobble_deg, lap_phase_rad=lap_phase_rad)
    else:
        trajectory, circle = office_circle(speed_m_s=speed_m_s, rate_hz=rate_hz,
                                           duration_s=duration_s, rng=rng,
                                           wobble_deg=10.0 if wobble_deg is None else wobble_deg,
                                           lap_phase_rad=lap_phase_rad)
    log = rss_log_from_poses(trajectory.stamps_ns + start_ns, trajectory.world_R_rx,
                             trajectory.world_t_rx, leds, receiver, truth, receiver.noise_std, rng,
                             power_sigma=power_sigma, faults=faults, fault_rng=fault_rng)
    simulated_imu = None
    if imu is not None:
        simulated_imu = simulate_imu(circle.poses, imu, start_ns, duration_s,
                                     np.random.default_rng(rng.integers(2**63)))
        log = replace(log, imu=simulated_imu.track)
    return SimulatedLog(log, leds, receiver, truth, as_built, simulated_imu)


def hall_log(log: int, *, logs: int = 20, duration_s: float = 120.0, power_w: float = 5.0,
             rate_hz: float = 50.0, start_ns: int = 1_700_000_000_000_000_000,
             noise_seed: Sequence[int] = ()) -> SimulatedLog:
    """Log ``log`` of ``logs`` in the hall (:mod:`~qada_gtsam.scenarios.hall`): its lap, the
    office's receiver and noise, its noise drawn from its own stream ``[28, log, 1,
    *noise_seed]`` (a study's trial adds its seed)."""
    from qada_gtsam.scenarios.hall import hall_lap, hall_led_map

    office = load_scenario("paper_office")
    receiver = replace(office.receiver, noise_std=office.noise_std())
    leds = hall_led_map(power_w)
    lap = hall_lap(log, logs)
    seconds = np.arange(int(np.floor(duration_s * rate_hz)) + 1) / rate_hz
    world_R_rx, world_t_rx = lap.poses(seconds)
    stamps = np.round(seconds * 1e9).astype(np.int64) + start_ns
    rng = np.random.default_rng([28, log, 1, *noise_seed])
    rss = rss_log_from_poses(stamps, world_R_rx, world_t_rx, leds, receiver,
                             receiver.intrinsics, receiver.noise_std, rng)
    return SimulatedLog(rss, leds, receiver, receiver.intrinsics)


@dataclass(frozen=True)
class HallLogSource:
    """Log ``log`` of ``logs`` in the hall as a distributed survey's part reads it: simulated
    where the part is (:func:`hall_log`), so that no log travels."""

    log: int
    logs: int = 20
    duration_s: float = 120.0
    power_w: float = 5.0
    noise_seed: tuple[int, ...] = ()

    def load(self, led_map: LedMap, receiver: ReceiverSpec):
        """The log's epochs built with ``led_map`` (the surveyed map)."""
        from qada_gtsam.rss_log import log_epochs

        simulated = hall_log(self.log, logs=self.logs, duration_s=self.duration_s,
                             power_w=self.power_w, noise_seed=self.noise_seed)
        return log_epochs(simulated.log, led_map, receiver)


def bench_log(rng: np.random.Generator, *, poses: int = 8, epochs_per_pose: int = 5,
              snr_db: float = 55.0, rate_hz: float = 10.0,
              start_ns: int = 1_700_000_000_000_000_000, power_sigma: float = 0.0,
              faults: FaultSettings | None = None,
              fault_rng: np.random.Generator | None = None,
              as_built: AsBuiltTruth | None = None) -> SimulatedLog:
    """A bench calibration log: the paper's bench (section 4.1) with ``poses`` random receiver
    poses, each held for ``epochs_per_pose`` samples at ``rate_hz``, at effective SNR ``snr_db``.
    The receiver as the user knows it has the design intrinsics; the simulated one is misaligned.
    ``power_sigma``, ``faults``, ``fault_rng`` and ``as_built`` as in :func:`rss_log_from_poses`
    and :func:`office_circle_log`."""
    as_built = as_built or AsBuiltTruth()
    bench = load_scenario("paper_bench")
    leds = as_built.luminaires(bench.led_map())
    noise = bench.noise_std(snr_db)
    truth = as_built.receiver_intrinsics(bench.receiver.intrinsics)
    rotation, translation = bench.sample_poses(rng, count=poses)
    rotation = np.repeat(rotation, epochs_per_pose, axis=0)
    translation = np.repeat(translation, epochs_per_pose, axis=0)
    stamps = start_ns + np.round(np.arange(rotation.shape[0]) * 1e9 / rate_hz).astype(np.int64)
    log = rss_log_from_poses(stamps, rotation, translation, leds, bench.receiver, truth, noise, rng,
                             power_sigma=power_sigma, faults=faults, fault_rng=fault_rng)
    user_receiver = replace(bench.receiver, intrinsics=bench.design_intrinsics, noise_std=noise)
    return SimulatedLog(log, leds, user_receiver, truth, as_built)
