"""``qada reproduce``: every figure in quick mode, identical results whatever the job count."""

from __future__ import annotations

import csv
import json

import pytest

from qada_gtsam.experiments.figures import FIGURES, SPECS, compute_figure
from qada_gtsam.tools.figure_output import write_figure
from tests.helpers import qada

EXPECTED_CURVES = {
    "fig5a": {"CAL", "CAL-W", "BAS", "rMCRB", "rCRB"},
    "fig7": {"LSM", "LSM-K", "LSM-X", "BAS", "PnP", "rMCRB", "rCRB"},
    "fig8": {"LSM", "LSM-K", "rMCRB"},
    "fig9": {"LSM", "LSM-K", "BAS", "rMCRB"},
    "fig10": {"LSM (up)", "LSM (tilted)", "BAS (up)", "PnP (tilted)"},
    "fig11": {"LSM (up)", "LSM (tilted)", "BAS (up)", "PnP (tilted)"},
}


@pytest.mark.parametrize("name", FIGURES)
def test_every_figure_runs_quickly_and_writes_csv_png_json(name, tmp_path):
    data = compute_figure(name, quick=True)
    paths = write_figure(data, tmp_path)
    with paths["csv"].open() as stream:
        rows = list(csv.DictReader(stream))
    curves = {row["curve"] for row in rows}
    assert EXPECTED_CURVES.get(name, {"CAL", "BAS", "rMCRB"}) <= curves
    assert {row["panel"] for row in rows} == set(SPECS[name].panels)
    assert paths["png"].stat().st_size > 10_000
    summary = json.loads(paths["json"].read_text())
    assert summary["figure"] == name and summary["settings"]["quick"]


def test_results_do_not_depend_on_the_number_of_processes():
    one = compute_figure("fig5b", quick=True, jobs=1)
    two = compute_figure("fig5b", quick=True, jobs=2)
    assert json.dumps(one.curves) == json.dumps(two.curves)


def test_reproduce_refuses_unknown_figures_and_existing_outputs(tmp_path, capsys):
    assert qada("reproduce", "fig6", "--out", tmp_path) == 2  # the entry point: one line
    error = capsys.readouterr().err
    assert "unknown figure 'fig6'" in error and len(error.splitlines()) == 1
    (tmp_path / "fig8.csv").write_text("keep me")
    assert qada("reproduce", "fig8", "--quick", "--out", tmp_path) == 2
    assert f"{tmp_path / 'fig8.csv'} exist" in capsys.readouterr().err
    assert (tmp_path / "fig8.csv").read_text() == "keep me"


def test_a_dask_local_cluster_gives_the_same_figure():
    distributed = pytest.importorskip("dask.distributed")
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                                  dashboard_address=None) as cluster:
        on_cluster = compute_figure("fig5b", quick=True, scheduler=cluster.scheduler_address)
    local = compute_figure("fig5b", quick=True)
    assert json.dumps(on_cluster.curves) == json.dumps(local.curves)


def test_an_unreachable_scheduler_is_a_clear_error():
    with pytest.raises(ValueError, match="cannot reach the Dask scheduler"):
        compute_figure("fig5b", quick=True, scheduler="tcp://127.0.0.1:9")
