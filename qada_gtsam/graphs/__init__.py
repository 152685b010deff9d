"""graphs (docstring: see the architecture commit)."""
