"""assessment (docstring: see the architecture commit)."""
