"""Shared fixtures: reference vectors copied from ../shared/reference into tests/data."""

from __future__ import annotations

import json
import os
from pathlib import Path

import pytest
from hypothesis import HealthCheck, settings

DATA = Path(__file__).parent / "data"


@pytest.fixture(scope="session")
def reference() -> dict:
    """``tests/data/qada_model_vectors.json`` (a copy of the shared reference values)."""
    return json.loads((DATA / "qada_model_vectors.json").read_text())


# Property tests are seeded (derandomized) so that CI runs are reproducible; deadlines are off on
# these shared, noisy machines. HYPOTHESIS_PROFILE=explore draws fresh examples, more of them.
settings.register_profile("ci", derandomize=True, deadline=None, max_examples=60,
                          suppress_health_check=[HealthCheck.too_slow])
settings.register_profile("explore", deadline=None, max_examples=1000)
settings.load_profile(os.environ.get("HYPOTHESIS_PROFILE", "ci"))
