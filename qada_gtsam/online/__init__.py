"""online (docstring: see the architecture commit)."""
