"""Scenarios of the paper (bench, office) as data and generators."""

from qada_gtsam.scenarios.catalog import BenchScenario, OfficeScenario, datasets_dir, load_scenario

__all__ = ["BenchScenario", "OfficeScenario", "datasets_dir", "load_scenario"]
