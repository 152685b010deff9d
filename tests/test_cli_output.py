"""What the commands print (issue 24): user text exactly as given, no wrapping without a terminal,
one line per command in ``qada --help``, choices as enums, and exit codes that tell bad input
(2) from a bug (1) and an interrupt (130); outputs are written before the fit test."""

from __future__ import annotations

import io
import json
import os
import subprocess
import sys
from contextlib import redirect_stderr, redirect_stdout
from pathlib import Path

import numpy as np
import pytest

from qada_gtsam.tools.trajectory_files import covariance_path, read_tum
from tests.helpers import qada

#: A folder whose path holds rich markup, a closing tag ("[/]" is also a path separator: the
#: folder "a [red]b[" holds "] c [/red] d") and spaces.
ODD_FOLDER = "a [red]b[/] c [/red] d"
COMMON_COLUMNS = "40"  # narrower than any message: nothing may be wrapped at it


def run(*args) -> tuple[int, str, str]:
    """``qada *args`` in-process: exit code, stdout, stderr."""
    out, err = io.StringIO(), io.StringIO()
    with redirect_stdout(out), redirect_stderr(err):
        code = qada(*args)
    return code, out.getvalue(), err.getvalue()


@pytest.fixture(autouse=True)
def _narrow(monkeypatch):
    monkeypatch.setenv("COLUMNS", COMMON_COLUMNS)
    monkeypatch.delenv("QADA_DEBUG", raising=False)


@pytest.fixture(scope="module")
def logs(tmp_path_factory) -> dict[str, Path]:
    """An office log and a bench log simulated into the odd folder, with what
    ``qada simulate`` printed."""
    folder = tmp_path_factory.mktemp("out") / ODD_FOLDER
    folder.mkdir(parents=True)
    paths = {"folder": folder, "office": folder / "office [red]log[bold] 1",
             "bench": folder / "bench [red]log[bold] 2"}
    with pytest.MonkeyPatch.context() as patch:
        patch.setenv("COLUMNS", COMMON_COLUMNS)
        code, out, err = run("simulate", "paper_office", "-o", paths["office"], "--duration-s",
                             "2", "--seed", "3")
        assert code == 0, err
        paths["simulate_out"] = out
        assert run("simulate", "paper_bench", "-o", paths["bench"], "--poses", "10",
                   "--epochs-per-pose", "1", "--seed", "4")[0] == 0
    for name in ("office", "bench"):
        stem = paths[name]
        for kind in ("leds", "receiver", "truth"):
            paths[f"{name}_{kind}"] = stem.parent / f"{stem.name}.{kind}.yaml"
    return paths


def _clean(*streams: str) -> None:
    for text in streams:
        assert "Traceback" not in text and "MarkupError" not in text


def test_simulate_prints_the_paths_as_given(logs):
    bag = logs["office"]
    sidecars = ", ".join(str(logs[f"office_{kind}"]) for kind in ("leds", "receiver", "truth"))
    lines = logs["simulate_out"].splitlines()
    assert len(lines) == 1, lines
    assert lines[0].startswith(f"wrote {bag} (") and lines[0].endswith(f" epochs, mcap) and {sidecars}")
    code, out, err = run("simulate", "paper_office", "-o", bag, "--duration-s", "2")
    _clean(out, err)
    assert code == 2 and out == ""
    assert err == (f"error: {bag}, {sidecars} exist(s); choose another output or pass "
                   "--force\n")


def test_track_prints_the_paths_as_given(logs):
    folder, bag = logs["folder"], logs["office"]
    files = ["--leds", logs["office_leds"], "--receiver", logs["office_receiver"]]
    missing = folder / "no [red]such[bold] bag"
    tum = folder / "track [red]one[bold] x.tum"
    code, out, err = run("track", missing, *files, "-o", tum)
    _clean(out, err)
    assert (code, out, err) == (2, "", f"error: no bag at {missing}\n")
    code, out, err = run("track", bag, *files, "-o", tum, "--mode", "ekf")
    _clean(out, err)
    assert code == 0
    assert err.splitlines()[0].startswith(f"{bag}: ")
    assert out.splitlines()[-1].endswith(f"; wrote {tum}, {covariance_path(tum)}")
    assert all(len(line) > int(COMMON_COLUMNS) for line in out.splitlines())  # none wrapped
    code, out, err = run("track", bag, *files, "-o", tum)
    _clean(out, err)
    assert code == 2
    assert err.splitlines()[-1] == f"error: {tum} exists; choose another output or pass --force"


def test_track_follow_prints_the_paths_as_given(logs):
    """``--follow`` on the ROS 2 folder: the mcap in it, the outputs and the refusal verbatim."""
    folder, bag = logs["folder"], logs["office"]
    files = ["--leds", logs["office_leds"], "--receiver", logs["office_receiver"]]
    tum = folder / "follow [red]one[bold] x.tum"
    follow = ["--mode", "ekf", "--follow", "--idle-timeout", "1"]
    code, out, err = run("track", bag, *files, "-o", tum, *follow)
    _clean(out, err)
    assert code == 0, err
    recording = next(bag.glob("*.mcap"))
    assert err.splitlines()[0].startswith(f"following {recording} (ekf): ")
    assert err.splitlines()[1].startswith(f"{recording}: ")
    assert out.splitlines()[-1].endswith(f"; wrote {tum}, {covariance_path(tum)}")
    code, out, err = run("track", bag, *files, "-o", tum, *follow)
    assert (code, err) == (2, f"error: {tum} exists; choose another output or pass --force\n")


def test_calibrate_prints_the_paths_as_given(logs):
    from qada_gtsam.tools.calibration_files import residuals_path

    folder, bag = logs["folder"], logs["bench"]
    files = ["--leds", logs["bench_leds"], "--receiver", logs["bench_receiver"]]
    output = folder / "calibrated [red]rx[bold] 1.yaml"
    missing = folder / "no [red]bench[bold] bag"
    code, out, err = run("calibrate", missing, *files, "-o", output)
    _clean(out, err)
    assert (code, out, err) == (2, "", f"error: no bag at {missing}\n")
    code, out, err = run("calibrate", bag, *files, "-o", output)
    _clean(out, err)
    assert code == 0, err
    assert out.splitlines()[-1] == f"wrote {output} and {residuals_path(output)}"
    assert out.splitlines()[0] == (f"Receiver parameters from {bag.name} (bench, paper model, "
                                   "10 epochs)")  # a table's title: one plain line
    code, out, err = run("calibrate", bag, *files, "-o", output)
    assert code == 2
    assert err == f"error: {output} exists; choose another output or pass --force\n"


def test_survey_prints_the_paths_as_given(logs):
    folder, bag = logs["folder"], logs["office"]
    files = ["--leds", logs["office_leds"], "--receiver", logs["office_receiver"],
             "--position-std", "0.01"]
    output = folder / "refined [red]map[bold] 1.yaml"
    missing = folder / "no [red]survey[bold] bag"
    code, out, err = run("survey", missing, *files, "-o", output)
    _clean(out, err)
    assert (code, out, err) == (2, "", f"error: no bag at {missing}\n")
    code, out, err = run("survey", bag, *files, "-o", output)
    _clean(out, err)
    assert code == 0, err
    assert out.splitlines()[-1] == f"wrote {output}"
    assert err.splitlines()[0].startswith(f"{bag}: ")
    code, out, err = run("survey", bag, *files, "-o", output)
    assert code == 2
    assert err == f"error: {output} exists; choose another output or pass --force\n"


def test_a_message_is_printed_as_written_on_a_terminal_and_off_one(monkeypatch, capsys):
    from qada_gtsam.tools import console

    message = "odd [red]path[/] :rocket: [/red] " + "x" * 100
    console.warning(message)
    console.out(message)
    captured = capsys.readouterr()
    assert captured.err == f"warning: {message}\n" and captured.out == f"{message}\n"
    monkeypatch.setenv("TTY_COMPATIBLE", "1")  # rich takes the stream for a terminal
    console.warning(message)
    err = capsys.readouterr().err
    assert "\x1b[" in err  # coloured prefix, and the message whole on one line
    assert err.endswith(f"{message}\n") and err.count("\n") == 1


def test_a_table_without_a_terminal_keeps_its_width_and_its_text(capsys):
    from qada_gtsam.tools import console
    from qada_gtsam.tools.console import Table

    table = Table(title="from a [red]b[/] c " + "t" * 60)
    for column in ("[bold]name", "value " * 8):
        table.add_column(column)
    table.add_row("[red]x[/]", "y" * 70)
    console.show(table)
    lines = capsys.readouterr().out.splitlines()
    assert lines[0] == "from a [red]b[/] c " + "t" * 60
    assert any("[bold]name" in line and "value " * 7 in line for line in lines)
    assert any("[red]x[/]" in line and "y" * 70 in line for line in lines)
    assert table.title is not None  # the caller's table is left as it was


def test_help_lists_one_line_per_command_in_30_lines_at_100_columns():
    from qada_gtsam.tools.cli import app

    env = {key: value for key, value in os.environ.items() if key != "TERMINAL_WIDTH"}
    env["COLUMNS"] = "100"
    completed = subprocess.run([sys.executable, "-c", "from qada_gtsam.tools.cli import main; "
                                "main()", "--help"], capture_output=True, text=True, env=env,
                               check=False)
    assert completed.returncode == 0, completed.stderr
    lines = completed.stdout.rstrip("\n").splitlines()
    assert len(lines) <= 30 and max(len(line) for line in lines) <= 100, completed.stdout
    import typer

    commands = list(typer.main.get_command(app).commands)
    start = next(index for index, line in enumerate(lines) if "Commands" in line)
    panel = lines[start + 1:start + 1 + len(commands)]
    assert [line.split()[1] for line in panel] == commands  # one line each, in order
    assert "─" in lines[start + 1 + len(commands)]  # and the panel ends there
    assert "--debug" in completed.stdout and "QADA_DEBUG=1" in completed.stdout


def test_the_choice_options_list_and_validate_their_choices(capsys, monkeypatch):
    monkeypatch.setenv("COLUMNS", "250")
    assert qada("track", "--help") == 0
    assert "epoch|smooth|isam2|fixed-lag|ekf" in capsys.readouterr().out
    monkeypatch.setenv("COLUMNS", COMMON_COLUMNS)
    code = qada("track", "no-bag", "--leds", "x", "--receiver", "y", "-o", "z.tum", "--mode",
                "bogus")
    err = capsys.readouterr().err
    assert code == 2 and len(err.splitlines()) == 1 and "Traceback" not in err
    assert ("'--mode': Value error, 'bogus' is not one of 'epoch', 'smooth', 'isam2', "
            "'fixed-lag', 'ekf'") in err


@pytest.mark.parametrize("command, option, choices", [
    (["calibrate", "b", "--leds", "x", "--receiver", "y", "-o", "z"], "--kind", "'auto', 'bench', 'moving'"),
    (["calibrate", "b", "--leds", "x", "--receiver", "y", "-o", "z"], "--model", "'paper', 'as-built'"),
    (["simulate", "paper_office", "-o", "z"], "--format", "'mcap', 'sqlite3', 'ros1'"),
    (["track", "b", "--leds", "x", "--receiver", "y", "-o", "z"], "--measurement", "'normdiff', 'rss'"),
    (["montecarlo", "pose"], "--pnp-solver", "'sqpnp', 'ippe', 'epnp', 'iterative'"),
    (["montecarlo", "trajectory"], "--motion", "'constant-velocity', 'random-walk'"),
    (["compare"], "--only", "'fig5a', 'fig7', 'both'"),
])
def test_every_choice_option_refuses_what_it_does_not_list(capsys, command, option, choices):
    assert qada(*command, option, "bogus") == 2
    err = capsys.readouterr().err
    assert f"'bogus' is not one of {choices}" in err and len(err.splitlines()) == 1


def test_the_enums_hold_the_choices_the_library_accepts():
    from qada_gtsam.baselines.pnp import PNP_SOLVERS
    from qada_gtsam.experiments.calibration_study import CalibrationStudy
    from qada_gtsam.experiments.pose_study import INTRINSICS_MODES, PoseStudy
    from qada_gtsam.experiments.trajectory_study import TrajectoryStudy
    from qada_gtsam.factors.motion import MOTION_MODELS
    from qada_gtsam.factors.normdiff import Robust, Weighting
    from qada_gtsam.graphs.rss_graph import Measurement, OrderMode
    from qada_gtsam.intrinsics import ReceiverModel
    from qada_gtsam.pipelines.calibrate import CALIBRATION_KINDS
    from qada_gtsam.pipelines.common import TRACK_MODES
    from qada_gtsam.scenarios import load_scenario
    from qada_gtsam.smoothing.trajectory import SOLVERS
    from qada_gtsam.tools import choices
    from qada_gtsam.tools.bags import BAG_FORMATS

    def values(kind) -> list[str]:
        return sorted(str(member) for member in kind)

    assert [mode.value for mode in choices.TrackMode] == list(TRACK_MODES)  # the help's order
    assert values(choices.Motion) == values(MOTION_MODELS)
    assert values(choices.Weighting) == values(Weighting)
    assert values(choices.Robust) == values(Robust)
    assert values(choices.Measurement) == values(Measurement)
    assert values(choices.LambertianOrder) == values(OrderMode)
    assert values(choices.Solver) == values(SOLVERS)
    assert values(choices.CalibrationKind) == values(CALIBRATION_KINDS)
    assert values(choices.Model) == values(ReceiverModel)
    assert values(choices.BagFormat) == values(BAG_FORMATS)
    assert values(choices.PnpSolver) == values(PNP_SOLVERS)
    assert values(choices.StudyIntrinsics) == values(INTRINSICS_MODES)
    assert values(choices.StudyMethod) == values(PoseStudy.allowed_methods)
    assert set(CalibrationStudy.allowed_methods) <= set(values(choices.StudyMethod))
    assert values(choices.TrajectoryMethod) == values(TrajectoryStudy.allowed_methods)
    for scenario in choices.Scenario:
        load_scenario(scenario.value)


def _singular(*args, **kwargs):
    """What numpy raised in the fit test of a 1 W log."""
    return np.linalg.solve(np.zeros((3, 3)), np.ones(3))


def _invalid_norm(*args, **kwargs):
    """A ValueError raised inside numpy."""
    return np.linalg.norm(np.ones(3), ord="bogus")


def _boom(*args, **kwargs):
    raise RuntimeError("boom")


@pytest.mark.parametrize("function, command, expected", [
    ("track_log", "track", "numpy.linalg.LinAlgError: Singular matrix (raised in "
                           "numpy.linalg._linalg, called from qada_gtsam.tools.log_commands:track:"),
    ("track_log", "track", "ValueError: Invalid norm order 'bogus' for vectors (raised in "
                           "numpy.linalg._linalg, called from qada_gtsam.tools.log_commands:track:"),
    ("calibrate_log", "calibrate", "RuntimeError: boom (raised in tests.test_cli_output, called "
                                   "from qada_gtsam.tools.log_commands:calibrate:"),
])
def test_an_internal_error_is_one_line_saying_it_is_a_bug(logs, monkeypatch, function, command,
                                                          expected):
    from qada_gtsam.pipelines import calibrate, track

    fake = {"Singular": _singular, "Invalid": _invalid_norm, "boom": _boom}
    monkeypatch.setattr(track if command == "track" else calibrate, function,
                        next(f for key, f in fake.items() if key in expected))
    name = "office" if command == "track" else "bench"
    output = logs["folder"] / f"never [red]{command}[bold].out"
    args = [command, logs[name], "--leds", logs[f"{name}_leds"], "--receiver",
            logs[f"{name}_receiver"], "-o", output]
    code, out, err = run(*args)
    lines = err.splitlines()
    assert code == 1 and "Traceback" not in err and out == "", err
    assert lines[-1].startswith("error: internal error, a bug in qada-gtsam: " + expected), err
    assert lines[-1].endswith("; run with qada --debug (or QADA_DEBUG=1) for the traceback, "
                              "and please report it")
    assert not output.exists()
    for debug_args, environment in ((["--debug"], None), ([], "1")):
        if environment:
            monkeypatch.setenv("QADA_DEBUG", environment)
        code, _, debug_err = run(*debug_args, *args)
        assert code == 1 and "Traceback (most recent call last)" in debug_err
        assert debug_err.splitlines()[-1] == lines[-1]
    monkeypatch.delenv("QADA_DEBUG")
    assert "Traceback" not in run(*args)[2]  # --debug does not outlive its run


def test_the_rule_between_bad_input_and_a_bug():
    from qada_gtsam.config import ConfigError
    from qada_gtsam.tools.failures import is_bad_input, location

    project = {"__name__": "qada_gtsam.synthetic", "np": np}  # code that counts as ours
    exec("def validate():\n    raise ValueError('--lag must be > 0')\n"
         "def parse():\n    return float('seven')\n"
         "def solve():\n    raise np.linalg.LinAlgError('Singular matrix')\n", project)

    def raised(function) -> BaseException:
        try:
            function()
        except BaseException as exc:  # the exceptions under test
            return exc
        raise AssertionError("nothing raised")

    validation = raised(project["validate"])
    assert is_bad_input(validation)  # the project's own raise: its validation
    assert location(validation) == "qada_gtsam.synthetic:validate:2"
    assert not is_bad_input(raised(project["parse"]))  # a built-in's ValueError: a check missing
    assert not is_bad_input(raised(project["solve"]))  # linear algebra: never the input's
    assert not is_bad_input(raised(_invalid_norm))  # raised inside numpy
    assert not is_bad_input(raised(_boom))
    assert is_bad_input(ConfigError("x.yaml: not valid YAML"))
    assert is_bad_input(FileExistsError("out.tum exists"))
    assert is_bad_input(PermissionError(13, "Permission denied", "/root/x"))
    assert is_bad_input(OSError(28, "No space left on device", "out.tum"))
    assert not is_bad_input(OSError(5, "Input/output error"))


def test_an_interrupt_is_one_line_and_keeps_what_was_written(logs, monkeypatch, tmp_path):
    from qada_gtsam.config import load_receiver
    from qada_gtsam.pipelines import calibrate, track
    from qada_gtsam.tools.calibration_files import residuals_path

    def interrupt(*args, **kwargs):
        raise KeyboardInterrupt

    # in the fit test, which runs once the outputs are written
    monkeypatch.setattr(track, "track_fit", interrupt)
    monkeypatch.setattr(calibrate, "calibration_fit", interrupt)
    tum = tmp_path / "interrupted [red]t[bold].tum"
    code, _, err = run("track", logs["office"], "--leds", logs["office_leds"], "--receiver",
                       logs["office_receiver"], "-o", tum, "--mode", "ekf")
    assert code == 130 and "Traceback" not in err
    assert err.splitlines()[-1] == "interrupted: the files written before it are kept"
    assert len(read_tum(tum)) > 0 and covariance_path(tum).exists()
    calibrated = tmp_path / "interrupted [red]c[bold].yaml"
    code, _, err = run("calibrate", logs["bench"], "--leds", logs["bench_leds"], "--receiver",
                       logs["bench_receiver"], "-o", calibrated)
    assert code == 130 and err.splitlines()[-1].startswith("interrupted:")
    assert load_receiver(calibrated).intrinsics is not None and residuals_path(calibrated).exists()


def test_a_fit_test_that_fails_loses_nothing(logs, monkeypatch):
    from qada_gtsam.pipelines import track

    monkeypatch.setattr(track, "track_fit", _singular)
    tum = logs["folder"] / "unfitted [red]t[bold].tum"
    args = ["track", logs["office"], "--leds", logs["office_leds"], "--receiver",
            logs["office_receiver"], "-o", tum, "--mode", "ekf"]
    code, out, err = run(*args, "--json")
    assert code == 0 and "Traceback" not in err
    summary = json.loads(out)
    reason = summary["fit"]["error"]
    assert reason.startswith("numpy.linalg.LinAlgError: Singular matrix (raised in numpy.linalg.")
    assert [line for line in err.splitlines() if "fit test" in line] == [
        f"warning: fit test not computed: {reason}; the outputs are written"]
    assert len(read_tum(tum)) == round(summary["coverage"] * summary["epochs"])
    code, out, err = run(*args, "--force")
    assert code == 0 and "fit test not computed" in err and "wrote" in out


def test_a_calibration_whose_fit_test_fails_is_written_and_says_so(logs, monkeypatch, tmp_path):
    import yaml

    from qada_gtsam.config import load_receiver
    from qada_gtsam.pipelines import calibrate
    from qada_gtsam.tools.calibration_files import residuals_path

    monkeypatch.setattr(calibrate, "calibration_fit", _singular)
    output = tmp_path / "cal [red]x[bold].yaml"
    code, out, err = run("calibrate", logs["bench"], "--leds", logs["bench_leds"], "--receiver",
                         logs["bench_receiver"], "-o", output)
    assert code == 0 and "Traceback" not in err
    assert "warning: fit test not computed: numpy.linalg.LinAlgError: Singular matrix" in err
    assert out.splitlines()[-1] == f"wrote {output} and {residuals_path(output)}"
    assert load_receiver(output).intrinsics is not None and residuals_path(output).exists()
    recorded = yaml.safe_load(output.read_text())["calibration"]["fit"]
    assert recorded["error"].startswith("numpy.linalg.LinAlgError: Singular matrix")
    assert not any(path.name.endswith(".partial") for path in tmp_path.iterdir())
    monkeypatch.undo()
    monkeypatch.setenv("COLUMNS", COMMON_COLUMNS)
    assert run("calibrate", logs["bench"], "--leds", logs["bench_leds"], "--receiver",
               logs["bench_receiver"], "-o", output, "--force")[0] == 0
    recorded = yaml.safe_load(output.read_text())["calibration"]["fit"]
    assert {"chi2", "dof", "flagged", "model_test"} <= set(recorded)  # the fit, after the file


def test_compare_passes_its_job_count_on(monkeypatch, capsys):
    """``--jobs`` reached the sweeps as the list of figures to run (a TypeError in run_chunks)."""
    from qada_gtsam.experiments import comparison

    seen = {}

    def calibration(*, jobs, progress, **options):
        seen["jobs"] = jobs
        return {"rows": {}}

    monkeypatch.setattr(comparison, "compare_calibration", calibration)
    assert qada("compare", "--only", "fig5a", "--quick", "--jobs", "2", "--json") == 0
    assert seen == {"jobs": 2} and json.loads(capsys.readouterr().out) == {"fig5a": {"rows": {}}}
