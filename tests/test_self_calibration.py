"""Self-calibration from a moving log, then tracking with the receiver file it writes (issue 24):
``qada calibrate --kind moving`` then ``qada track`` end to end, and ``qada montecarlo
self-calibration`` in a quick version."""

from __future__ import annotations

import json

import gtsam
import numpy as np
import yaml

from qada_gtsam.evaluation import pose_nees
from qada_gtsam.tools.bags import read_bag
from qada_gtsam.tools.trajectory_files import read_covariances, read_tum
from tests.helpers import qada


def _nees(tum, truth) -> np.ndarray:
    track, covariances = read_tum(tum), read_covariances(tum.with_name(tum.stem + ".cov.csv"))
    index = np.searchsorted(truth.stamps_ns, track.stamps_ns)
    poses = [gtsam.Pose3(gtsam.Rot3(r), t) for r, t in zip(track.world_R_rx, track.world_t_rx,
                                                          strict=True)]
    return pose_nees(poses, covariances, truth.world_R_rx[index], truth.world_t_rx[index])


def test_calibrate_moving_then_track_carries_the_calibration(tmp_path, capsys):
    """A 10 s office log of a receiver with h = 3.1 mm against a design of 3.0 mm: the moving
    calibration's h within 3 std, and every mode's poses consistent with the truth only with the
    file's covariance carried (measured on this log: mean NEES 4.6-4.7 with it; 32-34 with the
    parameters taken as exact, the file without its covariance)."""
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
    del exact["receiver"]["intrinsics_covariance"]
    (tmp_path / "exact.yaml").write_text(yaml.safe_dump(exact))
    truth = read_bag(tmp_path / "office").ground_truth
    for mode in ("smooth", "isam2", "ekf"):
        means = {}
        for receiver in ("moving", "exact"):
            out = tmp_path / f"{mode}-{receiver}.tum"
            assert qada("track", tmp_path / "office", "--leds", leds, "--receiver",
                        tmp_path / f"{receiver}.yaml", "--mode", mode, "-o", out, "--json") == 0
            summary = json.loads(capsys.readouterr().out)
            assert summary["considered_parameters"] == (["um", "vm", "h"]
                                                        if receiver == "moving" else [])
            means[receiver] = float(np.nanmean(_nees(out, truth)))
        assert 3.0 < means["moving"] < 9.0, (mode, means)
        assert means["exact"] > 3 * means["moving"], (mode, means)


def test_quick_self_calibration_study(capsys):
    """``qada montecarlo self-calibration`` on one short log per model (the REPRODUCTION.md table
    runs 10 logs of 20 s and 60 s)."""
    for model in ("paper", "as-built"):
        capsys.readouterr()
        assert qada("montecarlo", "self-calibration", "--trials", "1", "--duration-s", "6",
                    "--model", model, "--modes", "smooth,ekf", "--no-exact", "--seed", "5",
                    "--json") == 0
        result = json.loads(capsys.readouterr().out)
        trial = result["trials"][0]
        assert trial["calibration"]["converged"]
        assert abs(trial["calibration"]["h_error_over_std"]) < 4.0
        for mode in ("smooth", "ekf"):
            row = trial["modes"][mode]
            assert row["considered"][:3] == ["um", "vm", "h"]
            assert row["coverage"] == 1.0 and row["gross_epochs"] == 0
            assert 2.0 < row["nees_mean"] < 12.0, (model, mode, row)
        assert len(trial["modes"]["smooth"]["considered"]) == (3 if model == "paper" else 7)
