"""Streaming latency: per-epoch update time of the EKF, ISAM2 and the fixed-lag smoother on one
log with 25 usable LEDs per epoch (a small circle with wobble under the paper's 5x5 bench grid,
55 dB, 100 Hz), and the real-time factor at that rate (sample period / mean update time)."""

from __future__ import annotations

import numpy as np

from qada_gtsam.online.ekf import run_ekf
from qada_gtsam.online.graph_tracker import track_online
from qada_gtsam.scenarios import load_scenario
from qada_gtsam.scenarios.trajectory import office_circle_trajectory
from qada_gtsam.simulation import simulate_observations, simulated_epochs


def bench_circle_log(duration_s: float, rate_hz: float = 100.0, seed: int = 0):
    """Epochs, stamps and receiver of a 5 cm circle 0.65 m under the bench grid."""
    bench = load_scenario("paper_bench")
    leds, noise = bench.led_map(), bench.noise_std(55.0)
    rng = np.random.default_rng(seed)
    trajectory = office_circle_trajectory(speed_m_s=0.05, rate_hz=rate_hz, duration_s=duration_s,
                                          wobble_deg=5.0, centre_m=(0.0, 0.0, 0.0),
                                          radius_m=0.05, z_amplitude_m=0.02, rng=rng)
    sim = simulate_observations(trajectory.world_R_rx, trajectory.world_t_rx, leds,
                                bench.receiver, bench.receiver.intrinsics, noise, rng)
    return (simulated_epochs(sim, leds, bench.receiver, noise), trajectory.stamps_ns,
            bench.receiver)


def _latency(milliseconds: np.ndarray, rate_hz: float) -> dict:
    values = milliseconds[np.isfinite(milliseconds)][1:]  # the first update initializes
    return {"ms_median": float(np.median(values)), "ms_p99": float(np.percentile(values, 99)),
            "ms_mean": float(np.mean(values)),
            "real_time_factor": float(1e3 / rate_hz / np.mean(values))}


def streaming(duration_s: float = 20.0, rate_hz: float = 100.0, *, seed: int = 0) -> dict:
    """Latency statistics per tracker (module docstring)."""
    epochs, stamps, receiver = bench_circle_log(duration_s, rate_hz, seed)
    out = {"epochs": len(epochs), "leds_per_epoch": float(np.mean([len(e) for e in epochs])),
           "rate_hz": rate_hz}
    out["ekf"] = _latency(run_ekf(epochs, stamps, receiver).ms_per_epoch, rate_hz)
    for mode in ("isam2", "fixed-lag"):
        out[mode] = _latency(track_online(epochs, stamps, receiver, mode=mode).ms_per_epoch,
                             rate_hz)
    out["ekf_ms_median"] = out["ekf"]["ms_median"]
    out["isam2_ms_median"] = out["isam2"]["ms_median"]
    out["fixed_lag_ms_median"] = out["fixed-lag"]["ms_median"]
    return out
