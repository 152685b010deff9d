"""inertial (docstring: see the architecture commit)."""
