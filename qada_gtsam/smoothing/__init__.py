"""smoothing (docstring: see the architecture commit)."""
