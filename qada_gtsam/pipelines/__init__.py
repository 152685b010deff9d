"""pipelines (docstring: see the architecture commit)."""
