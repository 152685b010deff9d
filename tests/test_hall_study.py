"""``qada montecarlo survey --scenario hall`` (:mod:`qada_gtsam.experiments.hall_study`): the
hall's map surveyed from several logs per trial, beside the bound of the joined problem."""

from __future__ import annotations

import json

from tests.helpers import qada


def test_qada_montecarlo_survey_hall(capsys):
    assert qada("montecarlo", "survey", "--scenario", "hall", "--trials", "1", "--logs", "2",
                "--duration-s", "20", "--map-std", "0.01", "--json") == 0
    result = json.loads(capsys.readouterr().out)
    summary, (trial,) = result["summary"], result["trials"]
    assert result["study"]["logs"] == 2 and trial["epochs"] == 2 * 1001
    # the survey helps, and stays near its bound (one trial: a loose band)
    assert summary["led_rms_after"] < summary["led_rms_before"]
    assert 0.6 < summary["led_error_over_bound"] < 1.6
    assert 0.6 < summary["ape_refined_over_bound"] < 1.6
    assert summary["led_rms_bound"] < summary["led_rms_before"]


def test_the_hall_refuses_the_office_options(capsys):
    assert qada("montecarlo", "survey", "--scenario", "hall", "--control-points", "2") == 2
    assert "office scenario's" in capsys.readouterr().err
    assert qada("montecarlo", "survey", "--scenario", "attic") == 2
    assert "office or hall" in capsys.readouterr().err
