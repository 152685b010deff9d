"""The ``qada`` command line."""

from __future__ import annotations

import json

from typer.testing import CliRunner

from qada_gtsam.tools.cli import app

runner = CliRunner()


def test_demo_json_reports_calibration_and_tracking():
    result = runner.invoke(app, ["demo", "--path-samples", "15", "--json"])
    assert result.exit_code == 0, result.output
    data = json.loads(result.output)
    assert data["calibration"]["converged"]
    assert data["calibration"]["km_error_m"] < 5 * max(data["calibration"]["std_m"][:2])
    tracking = data["tracking"]
    assert tracking["self_calibrated"]["position"]["rmse"] < tracking["design"]["position"]["rmse"]
    assert tracking["exact"]["position"]["failures"] == 0


def test_demo_rejects_bad_options_without_traceback():
    result = runner.invoke(app, ["demo", "--weighting", "nope"])
    assert result.exit_code == 2
    assert "weighting must be" in result.output
    assert "Traceback" not in result.output
