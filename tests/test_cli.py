"""The ``qada`` command line."""

from __future__ import annotations

import json

from typer.testing import CliRunner

from qada_gtsam.tools.cli import app

runner = CliRunner()


def test_montecarlo_calibration_json_layout():
    result = runner.invoke(app, ["montecarlo", "calibration", "--trials", "2", "--draws", "200",
                                 "--json"])
    assert result.exit_code == 0, result.output
    data = json.loads(result.output)
    for quantity in ("km", "h"):
        assert {"rmse", "rmcrb", "rcrb"} <= set(data[quantity])
    assert data["failures"] == {"count": 0, "reasons": {}}


def test_bound_pose_json_has_no_rmse():
    result = runner.invoke(app, ["bound", "pose", "--trials", "1", "--samples", "5", "--draws",
                                 "200", "--json"])
    assert result.exit_code == 0, result.output
    data = json.loads(result.output)
    assert "rmse" not in data["position"] and data["position"]["rmcrb"] > 0


def test_library_errors_end_with_a_message_and_exit_code_2():
    import subprocess
    import sys

    completed = subprocess.run(
        [sys.executable, "-c", "from qada_gtsam.tools.cli import main; main()", "montecarlo",
         "calibration", "--method", "pnp"], capture_output=True, text=True, check=False)
    assert completed.returncode == 2
    assert "pnp estimates poses, not intrinsics" in completed.stderr
    assert "Traceback" not in completed.stderr + completed.stdout
