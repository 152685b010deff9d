"""The commands on logged data end to end (issue 7): simulate, calibrate, track, evaluate, report,
demo; evo reads our files and agrees with our APE/RPE; bad input ends with a message."""

from __future__ import annotations

import json

import numpy as np
import pytest

from qada_gtsam.tools.trajectory_files import read_covariances, read_tum, write_tum
from qada_gtsam.trajectory_metrics import evaluate_trajectory
from tests.helpers import qada


@pytest.fixture(scope="module")
def workspace(tmp_path_factory):
    """A bench log and a short office log recorded by the same misaligned receiver."""
    folder = tmp_path_factory.mktemp("logs")
    assert qada("simulate", "paper_bench", "-o", folder / "bench", "--seed", "1") == 0
    assert qada("simulate", "paper_office", "-o", folder / "office.bag", "--format", "ros1",
                "--duration-s", "4", "--receiver", folder / "bench.receiver.yaml",
                "--true-intrinsics", "0.5e-3", "-0.3e-3", "3.0e-3", "--seed", "2") == 0
    return folder


def test_simulate_calibrate_track_evaluate_report(workspace, capsys):
    w = workspace
    capsys.readouterr()
    assert qada("calibrate", w / "bench", "--leds", w / "bench.leds.yaml", "--receiver",
                w / "bench.receiver.yaml", "-o", w / "calibrated.yaml", "--json") == 0
    calibration = json.loads(capsys.readouterr().out)
    assert calibration["kind"] == "bench" and calibration["converged"]
    truth = np.array([0.5e-3, -0.3e-3, 3.0e-3])
    estimate = np.array([calibration["intrinsics"][key] for key in ("um", "vm", "h")])
    assert np.all(np.abs(estimate - truth) < 5 * np.array(calibration["observability"]["std_m"]))
    assert (w / "calibrated.residuals.csv").exists()
    for mode in ("smooth", "ekf"):
        assert qada("track", w / "office.bag", "--leds", w / "office.leds.yaml", "--receiver",
                    w / "calibrated.yaml", "--mode", mode, "-o", w / f"{mode}.tum", "--json") == 0
        summary = json.loads(capsys.readouterr().out)
        # the EKF waits for a start it can trust (start_waited epochs without a pose)
        assert summary["coverage"] == 1.0 - summary["start_waited"] / summary["epochs"]
        if mode == "ekf":  # a streaming mode: its update times, wall and CPU
            latency = summary["latency_ms"]
            assert 0 < latency["cpu"]["median"] <= 2.05 * latency["median"]
            assert set(latency["cpu"]) == set(latency) and latency["cpu"]["cpu"] is None
        assert qada("evaluate", w / f"{mode}.tum", "--ground-truth", w / "office.bag",
                    "--json") == 0
        evaluation = json.loads(capsys.readouterr().out)
        assert evaluation["ape"]["position_m"]["rmse"] < 0.02
        assert evaluation["associated_poses"] == round(summary["coverage"] * summary["epochs"])
    assert len(read_covariances(w / "smooth.cov.csv")) == len(read_tum(w / "smooth.tum"))
    assert qada("report", w / "smooth.tum", "--bag", w / "office.bag", "--leds",
                w / "office.leds.yaml", "--receiver", w / "calibrated.yaml", "--calibration",
                w / "calibrated.yaml", "-o", w / "report") == 0
    names = {path.name for path in (w / "report").iterdir()}
    assert {"report.md", "trajectory.png", "errors.png", "rss_snr.png",
            "calibration_residuals.png"} <= names
    assert "APE position (m)" in (w / "report" / "report.md").read_text()


def test_a_moving_log_self_calibrates(workspace, capsys):
    w = workspace
    capsys.readouterr()
    assert qada("calibrate", w / "office.bag", "--leds", w / "office.leds.yaml", "--receiver",
                w / "office.receiver.yaml", "-o", w / "moving.yaml", "--json") == 0
    calibration = json.loads(capsys.readouterr().out)
    assert calibration["kind"] == "moving" and calibration["converged"]
    assert abs(calibration["intrinsics"]["h"] - 3.0e-3) < 5 * calibration["observability"]["std_m"][2]


def test_outputs_are_never_replaced_without_force(workspace, capsys):
    w = workspace
    args = ("track", w / "office.bag", "--leds", w / "office.leds.yaml", "--receiver",
            w / "office.receiver.yaml", "--mode", "ekf", "-o", w / "twice.tum")
    assert qada(*args) == 0
    before = (w / "twice.tum").read_text()
    capsys.readouterr()
    assert qada(*args) == 2
    error = capsys.readouterr().err
    assert "exists" in error and "--force" in error and "Traceback" not in error
    assert (w / "twice.tum").read_text() == before
    assert qada(*args, "--force") == 0
    assert qada("simulate", "paper_bench", "-o", w / "bench") == 2


@pytest.mark.parametrize("args, message", [
    (("--rss-topic", "/nothing"), "its topics are: /ground_truth/pose"),
    (("--leds", "missing.yaml"), "no such file"),
    (("--robust", "tukey"), "'--robust': Value error, 'tukey' is not one of 'none', 'huber', "
                            "'cauchy'"),
    (("--solver", "dense"), "'--solver': Value error, 'dense' is not one of 'auto', 'batched', "
                            "'graph'"),
    (("--solver", "graph", "--mode", "ekf"), "--solver chooses the smoother of --mode smooth"),
    (("--solver", "batched", "--robust", "huber"), "--solver batched takes neither"),
])
def test_bad_input_is_one_clear_line(workspace, capsys, args, message):
    w = workspace
    options = {"--leds": w / "office.leds.yaml", "--rss-topic": "/qada/rss"}
    options.update(dict(zip(args[::2], args[1::2], strict=True)))
    flat = [item for pair in options.items() for item in pair]
    capsys.readouterr()
    code = qada("track", w / "office.bag", "--receiver", w / "office.receiver.yaml",
                "-o", w / "never.tum", *flat)
    error = capsys.readouterr().err
    assert code == 2 and message in error and "Traceback" not in error
    assert not (w / "never.tum").exists()


def test_a_corrupt_bag_is_one_clear_line(tmp_path, capsys):
    bag = tmp_path / "broken.bag"
    bag.write_bytes(b"\x00" * 4096)
    code = qada("evaluate", tmp_path / "x.tum", "--ground-truth", bag)
    assert code == 2
    assert "Traceback" not in capsys.readouterr().err


def test_evo_reads_our_files_and_agrees_with_our_ape_and_rpe(workspace, tmp_path):
    from evo.core import metrics
    from evo.core.sync import associate_trajectories
    from evo.main_ape import ape
    from evo.main_rpe import rpe
    from evo.tools import file_interface

    from qada_gtsam.tools.bags import read_bag

    truth = read_bag(workspace / "office.bag").ground_truth
    rng = np.random.default_rng(3)
    noisy_t = truth.world_t_rx + rng.normal(scale=0.01, size=truth.world_t_rx.shape) + 0.05
    from scipy.spatial.transform import Rotation

    noisy_R = (Rotation.from_matrix(truth.world_R_rx)
               * Rotation.from_rotvec(rng.normal(scale=0.01, size=(len(truth), 3)))).as_matrix()
    from qada_gtsam.rss_log import PoseTrack

    estimate = PoseTrack(truth.stamps_ns[::2], noisy_R[::2], noisy_t[::2])
    write_tum(tmp_path / "est.tum", estimate)
    write_tum(tmp_path / "gt.tum", truth)
    reference = file_interface.read_tum_trajectory_file(str(tmp_path / "gt.tum"))
    estimated = file_interface.read_tum_trajectory_file(str(tmp_path / "est.tum"))
    assert estimated.num_poses == len(estimate)
    reference, estimated = associate_trajectories(reference, estimated, max_diff=0.01)
    for align in (False, True):
        ours = evaluate_trajectory(read_tum(tmp_path / "est.tum"), read_tum(tmp_path / "gt.tum"),
                                   align=align)
        theirs = {
            "ape_position": ape(reference, estimated, metrics.PoseRelation.translation_part,
                                align=align),
            "ape_orientation": ape(reference, estimated, metrics.PoseRelation.rotation_angle_rad,
                                   align=align),
            "rpe_position": rpe(reference, estimated, metrics.PoseRelation.translation_part,
                                delta=1, delta_unit=metrics.Unit.frames, align=align),
            "rpe_orientation": rpe(reference, estimated, metrics.PoseRelation.rotation_angle_rad,
                                   delta=1, delta_unit=metrics.Unit.frames, align=align)}
        for name, result in theirs.items():
            mine = getattr(ours, name)
            for key in ("rmse", "mean", "median", "max"):
                assert getattr(mine, key) == pytest.approx(result.stats[key], rel=1e-6, abs=1e-9), \
                    (name, align, key)


def test_tracking_a_20_w_bag_matches_the_pose_monte_carlo(tmp_path, capsys):
    """Quick version of the acceptance line (the full one is in REPRODUCTION.md): per-epoch
    tracking of a bag of the office circle at 20 W against `qada montecarlo pose --power-w 20`."""
    assert qada("simulate", "paper_office", "-o", tmp_path / "office20", "--power-w", "20",
                "--wobble-deg", "0", "--duration-s", "19", "--rate-hz", "10", "--seed", "5") == 0
    capsys.readouterr()
    assert qada("track", tmp_path / "office20", "--leds", tmp_path / "office20.leds.yaml",
                "--receiver", tmp_path / "office20.receiver.yaml", "--mode", "epoch", "-o",
                tmp_path / "epoch.tum") == 0
    capsys.readouterr()
    assert qada("evaluate", tmp_path / "epoch.tum", "--ground-truth", tmp_path / "office20",
                "--json") == 0
    tracked = json.loads(capsys.readouterr().out)["ape"]["position_m"]["rmse"]
    assert qada("montecarlo", "pose", "--power-w", "20", "--trials", "2", "--draws", "100",
                "--json") == 0
    simulated = json.loads(capsys.readouterr().out)["position"]["rmse"]
    assert tracked == pytest.approx(simulated, rel=0.25)  # 190 vs 200 samples: loose here


def test_demo_runs_on_the_shipped_bags(tmp_path, capsys):
    assert qada("demo", "--out", tmp_path / "demo", "--json") == 0
    outcome = json.loads(capsys.readouterr().out)
    calibration = outcome["calibration"]
    assert calibration["converged"]
    assert calibration["km_error_m"] < 5 * max(calibration["std_m"][:2])
    tracking = outcome["tracking"]
    calibrated = tracking["calibrated_smooth"]["ape"]["position_m"]["rmse"]
    assert calibrated < 0.1 * tracking["design_smooth"]["ape"]["position_m"]["rmse"]
    assert (tmp_path / "demo" / "report" / "report.md").exists()
    assert qada("demo", "--out", tmp_path / "demo") == 2  # refuses to replace its outputs


@pytest.mark.parametrize("command", [["--help"], ["track", "--help"], ["calibrate", "--help"]])
def test_help_loads_neither_gtsam_nor_scipy_nor_rosbags(command):
    """Start-up: a command imports the library when it runs, so that help is instant (the time
    itself is measured in BENCHMARKS.md, not asserted on a shared machine)."""
    import subprocess
    import sys

    probe = ("import sys; from qada_gtsam.tools.cli import app\n"
             "try:\n    app(" + repr(command) + ")\nexcept SystemExit:\n    pass\n"
             "print(sorted(m for m in ('gtsam', 'scipy', 'rosbags', 'numpy') if m in sys.modules))")
    out = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True, check=True)
    assert out.stdout.strip().splitlines()[-1] == "[]"
