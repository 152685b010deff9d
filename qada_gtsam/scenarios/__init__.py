"""Scenarios of the paper (bench, office) as data and generators. It imports the model layer
only."""

from qada_gtsam.scenarios.catalog import BenchScenario, OfficeScenario, datasets_dir, load_scenario

__all__ = ["BenchScenario", "OfficeScenario", "datasets_dir", "load_scenario"]
