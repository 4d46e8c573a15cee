"""Errors that name where a problem is and how to fix it."""
from __future__ import annotations

from dataclasses import dataclass


class RigError(Exception):
    """Base of rigraph's errors: the message says what, where and how to fix it."""


class GraphError(RigError, ValueError):
    """A graph edit that cannot be made (unknown plug, type mismatch, cycle...)."""


class ComputeError(RigError):
    """A node's compute failed; the message starts with ``node.plug`` and ``__cause__`` keeps
    the original exception."""


@dataclass(frozen=True)
class Problem:
    """One problem of a rig file: ``file:line: dotted.path: message``."""

    file: str
    line: int | None
    path: str
    message: str

    def __str__(self):
        where = f"{self.file}:{self.line}" if self.line else self.file
        return f"{where}: {self.path}: {self.message}" if self.path else f"{where}: {self.message}"


class RigFileError(RigError, ValueError):
    """Everything wrong with a rig file, all at once (``problems`` lists them)."""

    def __init__(self, problems):
        self.problems = list(problems)
        super().__init__("\n".join(str(p) for p in self.problems))
