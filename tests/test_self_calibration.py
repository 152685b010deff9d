"""Self-calibration from a moving log, then tracking with the receiver file it writes (issue 24):
``qada calibrate --kind moving`` then ``qada track`` end to end, and ``qada montecarlo
self-calibration`` in a quick version."""

from __future__ import annotations

import json

import gtsam
import numpy as np
import yaml

from qada_gtsam.evaluation import pose_errors, pose_nees
from qada_gtsam.tools.bags import read_bag
from qada_gtsam.tools.trajectory_files import read_covariances, read_tum
from tests.helpers import qada


def _nees(tum, truth) -> tuple[np.ndarray, np.ndarray]:
    """Each written pose's NEES against the truth, and whether its attitude is off by more than
    0.5 rad (a gross failure: a wrong minimum, whose NEES says nothing of the covariance)."""
    track, covariances = read_tum(tum), read_covariances(tum.with_name(tum.stem + ".cov.csv"))
    index = np.searchsorted(truth.stamps_ns, track.stamps_ns)
    assert np.array_equal(truth.stamps_ns[index], track.stamps_ns)
    poses = [gtsam.Pose3(gtsam.Rot3(r), t) for r, t in zip(track.world_R_rx, track.world_t_rx,
                                                          strict=True)]
    _, attitude = pose_errors(poses, truth.world_R_rx[index], truth.world_t_rx[index])
    return (pose_nees(poses, covariances, truth.world_R_rx[index], truth.world_t_rx[index]),
            attitude > 0.5)


def test_calibrate_moving_then_track_carries_the_calibration(tmp_path, capsys):
    """A 10 s office log of a receiver with h = 3.1 mm against a design of 3.0 mm: the moving
    calibration's h within 3 std, and every mode's poses consistent with the truth only with the
    file's covariance carried. One log's parameter error ``d`` is common to all its poses, so
    its NEES is about ``3 + d^T P^-1 d`` (the noise in the 3 other directions, where the file's
    covariance dominates its own 3): 11.5 on this log, whose calibrated h is 2.5 std off
    (measured, median NEES over the epochs with and without the covariance: smooth 12.2 and
    193, isam2 10.2 and 71.0, ekf 10.2 and 71.1).
    The median, not the mean: the smoother starts 5 epochs of this log (0.1 s) at a mirrored
    pose and stays there (attitude off by 2.4 rad, its neighbours pulled along; with or without
    the file's covariance: its start, not this part of the issue), which puts its mean NEES at
    3e4; such epochs are counted (under 2% of the log)."""
    design = tmp_path / "design.yaml"
    office = yaml.safe_load(open("datasets/receivers/paper_office.yaml"))
    office["receiver"]["intrinsics"]["h"] = 3.0e-3
    design.write_text(yaml.safe_dump(office))
    assert qada("simulate", "paper_office", "-o", tmp_path / "office", "--duration-s", "10",
                "--receiver", design, "--true-intrinsics", "0.2e-3", "-0.1e-3", "3.1e-3",
                "--seed", "11") == 0
    leds = tmp_path / "office.leds.yaml"
    capsys.readouterr()
    assert qada("calibrate", tmp_path / "office", "--leds", leds, "--receiver", design,
                "--kind", "moving", "-o", tmp_path / "moving.yaml", "--json") == 0
    calibration = json.loads(capsys.readouterr().out)
    std_h = calibration["observability"]["std_m"][2]
    assert abs(calibration["intrinsics"]["h"] - 3.1e-3) < 3 * std_h
    assert calibration["observability"]["weak_direction"] == "h with the distance to the LEDs"
    exact = yaml.safe_load(open(tmp_path / "moving.yaml"))
    covariance = np.array(exact["receiver"]["intrinsics_covariance"])
    error = (np.array([exact["receiver"]["intrinsics"][key] for key in ("um", "vm", "h")])
             - np.array([0.2e-3, -0.1e-3, 3.1e-3]))
    # the NEES to expect when the file's parameter error dominates 3 of the 6 directions
    expected = 3.0 + error @ np.linalg.solve(covariance, error)
    del exact["receiver"]["intrinsics_covariance"]
    (tmp_path / "exact.yaml").write_text(yaml.safe_dump(exact))
    truth = read_bag(tmp_path / "office").ground_truth
    for mode in ("smooth", "isam2", "ekf"):
        medians = {}
        for receiver in ("moving", "exact"):
            out = tmp_path / f"{mode}-{receiver}.tum"
            assert qada("track", tmp_path / "office", "--leds", leds, "--receiver",
                        tmp_path / f"{receiver}.yaml", "--mode", mode, "-o", out, "--json") == 0
            summary = json.loads(capsys.readouterr().out)
            assert summary["considered_parameters"] == (["um", "vm", "h"]
                                                        if receiver == "moving" else [])
            nees, gross = _nees(out, truth)
            assert gross.mean() < 0.02, (mode, receiver, int(gross.sum()))
            medians[receiver] = float(np.nanmedian(nees))
        assert 0.6 * expected < medians["moving"] < 1.6 * expected, (mode, medians, expected)
        assert medians["exact"] > 5 * medians["moving"], (mode, medians)


def test_quick_self_calibration_study(capsys):
    """``qada montecarlo self-calibration`` on one short log (the REPRODUCTION.md table runs 10
    logs of 20 s and 60 s per model; the as-built model's seven parameters are carried in
    ``tests/test_consider.py``, and its calibration takes minutes on a short log)."""
    for model, duration, modes in (("paper", "6", ("smooth", "ekf")),):
        capsys.readouterr()
        assert qada("montecarlo", "self-calibration", "--trials", "1", "--duration-s", duration,
                    "--model", model, "--modes", ",".join(modes), "--no-exact", "--seed", "5",
                    "--json") == 0
        result = json.loads(capsys.readouterr().out)
        trial = result["trials"][0]
        assert trial["calibration"]["converged"]
        assert abs(trial["calibration"]["h_error_over_std"]) < 4.0
        for mode in modes:
            row = trial["modes"][mode]
            assert row["considered"][:3] == ["um", "vm", "h"]
            # the online trackers wait at the start gate (a few epochs; start_waited)
            assert row["coverage"] >= (1.0 if mode == "smooth" else 0.95)
            assert row["gross_epochs"] == 0
            assert 2.0 < row["nees_mean"] < 12.0, (model, mode, row)
        assert len(trial["modes"][modes[0]]["considered"]) == (3 if model == "paper" else 7)
