"""The error types of the core that callers catch: a problem with an input file (naming the file and the
item), and an unusable checkpoint. Torch-free, so a node can name them before it loads torch."""

from __future__ import annotations


class DataError(ValueError):
    """Malformed or inconsistent R2R-format input. The message names the file and the offending item."""

    def __init__(self, path: object, item: str, problem: str) -> None:
        self.path = str(path)
        self.item = item
        self.problem = problem
        super().__init__(f"{self.path}: {item}: {problem}" if item else f"{self.path}: {problem}")


class CheckpointError(ValueError):
    """A checkpoint that cannot be used: missing, of another kind, or of an incompatible configuration."""
