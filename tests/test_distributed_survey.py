"""Building-scale surveys (issue 28, :mod:`qada_gtsam.smoothing.distributed_survey`): the
logs eliminated part by part solve the single process's problem, on Dask as in process, and
``qada survey --jobs``."""

from __future__ import annotations

import numpy as np
import pytest

from qada_gtsam.pipelines.survey import survey_logs
from qada_gtsam.scenarios.hall import hall_led_map
from qada_gtsam.simulated_logs import HallLogSource, hall_log
from qada_gtsam.smoothing.distributed_survey import dask_parts, local_parts, survey_distributed
from tests.helpers import qada

LOGS, DURATION_S = 3, 20.0


def _hall():
    true_map = hall_led_map()
    offsets = np.random.default_rng(5).normal(0.0, 0.01, true_map.positions.shape)
    surveyed = true_map.with_positions(true_map.positions + offsets,
                                       np.tile(1e-4 * np.eye(3), (len(true_map), 1, 1)))
    receiver = hall_log(0, duration_s=0.1).receiver
    sources = [HallLogSource(log, LOGS, DURATION_S) for log in range(LOGS)]
    return true_map, surveyed, receiver, sources


@pytest.fixture(scope="module")
def hall():
    return _hall()


def test_the_survey_in_parts_is_the_single_process_survey(hall):
    """The same problem (no term joins two logs), the same loop: the same steps, the same
    dark-rule selection at the same references, the same answer to rounding (7e-15 m; before
    the joins carried a 1e-18 motion prior and the loops started at other dampings, 2.6e-7 m a
    solve, and one observation at the rule's 0.1 s age flipped: 9e-4 m)."""
    _, surveyed, receiver, sources = hall
    data = [source.load(surveyed, receiver) for source in sources]
    single = survey_logs(data, receiver, surveyed)
    parted = survey_distributed(local_parts(sources, receiver, surveyed), surveyed)
    assert parted.iterations == single.iterations
    assert parted.dark_rule_dropped == single.dark_rule_dropped > 0
    assert np.max(np.abs(single.led_map.positions - parted.led_map.positions)) < 1e-9
    scale = np.abs(single.led_covariance).max()
    assert np.max(np.abs(single.led_covariance - parted.led_covariance)) < 1e-9 * scale
    assert parted.poses == [] and len(parted.gauge) == 7


def test_the_schur_complement_of_joined_logs_is_the_sum_of_theirs():
    """Independent blocks of a band (:attr:`BatchSystem.segments`): each solved for the shared
    variables it couples to, summed, against the whole band solved for every column."""
    import scipy.sparse

    from qada_gtsam.smoothing.banded_algebra import BatchSystem, schur_onto_shared

    rng = np.random.default_rng(3)
    count, block, shared = 30, 4, 12
    roots = rng.normal(size=(count, block, block))
    diagonal = roots @ np.swapaxes(roots, 1, 2) + 3.0 * np.eye(block)
    upper = 0.3 * rng.normal(size=(count - 1, block, block))
    starts = np.array([0, 11, 19])
    upper[starts[1:] - 1] = 0.0  # nothing joins the blocks
    system = BatchSystem.of_blocks(diagonal, upper, np.zeros((count, block)), 0.0)
    coupling = np.zeros((count * block, shared))
    for begin, end, columns in ((0, 11, [0, 1, 2, 5]), (11, 19, [3, 4, 5, 6]),
                                (19, 30, [7, 8, 9, 10, 11, 0])):
        coupling[begin * block:end * block, columns] = rng.normal(size=((end - begin) * block,
                                                                        len(columns)))
    factor = system.factor()
    whole = schur_onto_shared(factor, coupling, 50.0 * np.eye(shared))
    summed = schur_onto_shared(factor, scipy.sparse.csr_matrix(coupling), 50.0 * np.eye(shared),
                               starts, block)
    np.testing.assert_allclose(summed, whole, rtol=1e-12, atol=1e-12 * np.abs(whole).max())


def test_the_survey_on_dask_is_the_survey_in_process(hall):
    from dask.distributed import Client, LocalCluster

    true_map, surveyed, receiver, sources = hall
    here = survey_distributed(local_parts(sources, receiver, surveyed), surveyed)
    with (LocalCluster(n_workers=2, threads_per_worker=1, processes=False,
                       dashboard_address=None) as cluster, Client(cluster) as client):
        there = survey_distributed(dask_parts(client, sources, receiver, surveyed), surveyed)
    # the logs grouped otherwise (one group here, one per worker there): rounding apart
    np.testing.assert_allclose(here.led_map.positions, there.led_map.positions, rtol=0, atol=1e-12)
    refined = [led.refined for led in here.leds]
    before = surveyed.positions[refined] - true_map.positions[refined]
    after = here.led_map.positions[refined] - true_map.positions[refined]
    assert np.sqrt(np.mean(np.sum(after**2, 1))) < np.sqrt(np.mean(np.sum(before**2, 1)))


def test_qada_survey_jobs(tmp_path, capsys):
    bags = []
    for seed in (1, 2):
        assert qada("simulate", "paper_office", "-o", tmp_path / f"o{seed}", "--duration-s", "3",
                    "--seed", str(seed)) == 0
        bags.append(tmp_path / f"o{seed}")
    common = ["--leds", tmp_path / "o1.leds.yaml", "--receiver", tmp_path / "o1.receiver.yaml",
              "--position-std", "0.01"]
    assert qada("survey", *bags, *common, "-o", tmp_path / "one.yaml") == 0
    assert qada("survey", *bags, *common, "-o", tmp_path / "two.yaml", "--jobs", "2") == 0
    from qada_gtsam.config import load_led_map

    one, two = load_led_map(tmp_path / "one.yaml"), load_led_map(tmp_path / "two.yaml")
    std = np.sqrt(np.diagonal(one.position_covariances, axis1=1, axis2=2))
    assert np.max(np.abs(one.positions - two.positions) / std) < 0.05
    capsys.readouterr()
    assert qada("survey", *bags, *common, "-o", tmp_path / "c.yaml", "--jobs", "2",
                "--calibrate") == 2
    assert "without --calibrate" in capsys.readouterr().err
