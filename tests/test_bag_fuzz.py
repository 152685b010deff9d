"""Fuzzing of the bag import (issue 9): truncated and bit-flipped bags of every format, seeded and
bounded. Reading never raises anything but a ``BagError`` (a clear message), or returns a
(possibly partial) log whose unreadable parts are counted; validation and the command line then
never show a traceback."""

from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np
import pytest

from qada_gtsam.rss_log import log_epochs
from qada_gtsam.simulated_logs import office_circle_log
from qada_gtsam.tools.bags import BAG_FORMATS, BagError, read_bag, write_bag
from tests.helpers import qada

#: Mutations per format (half truncations, half bit flips); raise locally to fuzz longer.
MUTATIONS = 24


@pytest.fixture(scope="module")
def simulated():
    return office_circle_log(np.random.default_rng(4), duration_s=1.0)


@pytest.fixture(scope="module")
def bags(tmp_path_factory, simulated):
    folder = tmp_path_factory.mktemp("fuzz_sources")
    return {storage: write_bag(folder / ("log.bag" if storage == "ros1" else storage),
                               simulated.log, storage=storage) for storage in BAG_FORMATS}


def _data_file(bag: Path) -> Path:
    if bag.is_file():
        return bag
    return next(p for p in bag.iterdir() if p.suffix in (".mcap", ".db3"))


def mutate(source: Path, target: Path, seed: int) -> Path:
    """A copy of the bag at ``source`` with its data file truncated (even seeds) or 1-20 bits
    flipped (odd seeds)."""
    rng = np.random.default_rng(seed)
    if source.is_dir():
        shutil.copytree(source, target)
        data_file = target / _data_file(source).name
    else:
        target = target.with_suffix(".bag")
        shutil.copy(source, target)
        data_file = target
    data = bytearray(data_file.read_bytes())
    if seed % 2 == 0:
        data = data[:int(rng.integers(0, len(data)))]
    else:
        for position in rng.integers(0, len(data), size=int(rng.integers(1, 21))):
            data[position] ^= 1 << int(rng.integers(0, 8))
    data_file.write_bytes(bytes(data))
    return target


@pytest.mark.parametrize("storage", BAG_FORMATS)
def test_corrupt_bags_give_a_bag_error_or_a_counted_partial_log(tmp_path, bags, simulated,
                                                                storage):
    outcomes = {"error": 0, "complete": 0, "partial": 0}
    for seed in range(MUTATIONS):
        bag = mutate(bags[storage], tmp_path / f"m{seed}", seed)
        try:
            log = read_bag(bag)
        except BagError as error:
            assert str(error)
            outcomes["error"] += 1
            continue
        complete = len(log) == len(simulated.log) and not log.skipped
        outcomes["complete" if complete else "partial"] += 1
        try:
            data = log_epochs(log, simulated.led_map, simulated.receiver)
        except ValueError as error:  # nothing usable left: a clear message too
            assert str(error)
            continue
        assert len(data.epochs) == data.stamps_ns.size
        assert np.all(np.diff(data.stamps_ns) > 0)
    assert outcomes["error"] >= MUTATIONS // 4  # truncations mostly break a bag
    assert sum(outcomes.values()) == MUTATIONS


def test_the_command_line_reports_corrupt_bags_without_a_traceback(tmp_path, bags, simulated,
                                                                   capsys):
    from qada_gtsam.config import save_led_map, save_receiver

    leds, receiver = tmp_path / "leds.yaml", tmp_path / "rx.yaml"
    save_led_map(simulated.led_map, leds)
    save_receiver(simulated.receiver, receiver)
    for seed in range(6):
        bag = mutate(bags[BAG_FORMATS[seed % len(BAG_FORMATS)]], tmp_path / f"c{seed}", seed)
        code = qada("track", bag, "--leds", leds, "--receiver", receiver, "--mode", "epoch",
                    "-o", tmp_path / f"c{seed}.tum")  # an unhandled exception fails the test
        assert code in (0, 2)
        if code == 2:
            assert "error:" in capsys.readouterr().err
