"""calibration (docstring: see the architecture commit)."""
