"""The consistency study (issue 24) in a quick version: every mode on short imported logs."""

from __future__ import annotations

import json

import numpy as np

from qada_gtsam.experiments.consistency_study import (
    ConsistencyStudy,
    passes,
    run_consistency_study,
    track_errors,
)
from tests.helpers import qada


def test_the_quick_study_tracks_every_mode_and_judges_each_entry():
    study = ConsistencyStudy(powers_w=(5.0,), trials=2, seed=31, duration_s=2.0)
    result = run_consistency_study(study)
    entries = result["summary"]["5"]
    assert set(entries) == set(study.modes)
    for mode, entry in entries.items():
        assert entry["failed"] == 0, entry
        assert np.isfinite(entry["nees_mean"]) and 0.8 < entry["coverage"] <= 1.0
        assert entry["position_rmse_cm"] < (5.0 if mode == "epoch" else 3.0)
        assert set(result["acceptance"]["5"][mode]) == {"no_failure", "bias", "nees_mean",
                                                         "nees_in_band"}
    assert passes({"failed": 1}) == {"no_failure": False}


def test_the_boresight_error_is_the_estimate_minus_the_truth_along_its_z():
    import gtsam

    truth = gtsam.Pose3(gtsam.Rot3.Rx(0.3), np.array([1.0, 2.0, 1.0]))
    estimate = truth.compose(gtsam.Pose3(gtsam.Rot3(), np.array([0.0, 0.0, 0.004])))
    covariance = np.diag([1e-4] * 3 + [1e-6, 1e-6, 4e-6])
    errors = track_errors([estimate], [covariance], truth.rotation().matrix()[None],
                          np.asarray(truth.translation())[None])
    np.testing.assert_allclose(errors["boresight"], [0.004], atol=1e-12)
    np.testing.assert_allclose(errors["boresight_std"], [0.002])
    np.testing.assert_allclose(errors["nees"], [4.0], rtol=1e-9)


def test_the_command_prints_json(capsys):
    code = qada("montecarlo", "consistency", "--powers", "5", "--trials", "1",
                "--duration-s", "1", "--modes", "smooth,ekf", "--json")
    captured = capsys.readouterr()
    assert code == 0, captured.err
    payload = json.loads(captured.out)
    assert set(payload["summary"]["5"]) == {"smooth", "ekf"}
