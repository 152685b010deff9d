"""per_epoch (docstring: see the architecture commit)."""
