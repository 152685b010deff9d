"""Shared fixtures: reference vectors copied from ../shared/reference into tests/data."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

DATA = Path(__file__).parent / "data"


@pytest.fixture(scope="session")
def reference() -> dict:
    """``tests/data/qada_model_vectors.json`` (a copy of the shared reference values)."""
    return json.loads((DATA / "qada_model_vectors.json").read_text())
