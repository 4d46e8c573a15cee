"""Errors that name where a problem is and how to fix it."""
from __future__ import annotations

from dataclasses import dataclass


class RigError(Exception):
    """Base of rigraph's errors: the message says what, where and how to fix it."""


class GraphError(RigError, ValueError):
    """A graph edit that cannot be made (unknown plug, type mismatch, cycle...)."""


class ComputeError(RigError):
    """A node's compute failed.

    Fields: ``node`` (the graph node's name), ``plug`` (the output that was pulled, or the input
    that could not be read), ``frame``, ``cause`` (the original exception, also ``__cause__``)
    and ``message`` (what went wrong, as the node said it). ``str()`` gives
    ``node.plug: message``; front ends add the frame and the rig-file location once.
    """

    def __init__(self, node: str, plug: str, frame: float | None, cause: BaseException):
        self.node = node
        self.plug = plug
        self.frame = frame
        self.cause = cause
        self.message = describe_cause(cause)
        super().__init__(f"{node}.{plug}: {self.message}")

    def __reduce__(self):  # picklable (farm workers send errors back)
        return (_rebuild_compute_error, (self.node, self.plug, self.frame, self.message))


def describe_cause(cause: BaseException) -> str:
    """A cause as users read it: a ``ValueError`` is a node's own message about bad data; any
    other exception is unexpected, and its type is part of the news."""
    text = str(cause) or type(cause).__name__
    if isinstance(cause, ValueError) and type(cause).__module__ != "builtins" or type(cause) is ValueError:
        return text
    return f"{type(cause).__name__}: {text}"


def _rebuild_compute_error(node, plug, frame, message):
    error = ComputeError(node, plug, frame, ValueError(message))
    return error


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
