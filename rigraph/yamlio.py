"""Safe YAML reading that remembers where every value came from.

``load_yaml(text, filename)`` returns plain Python data (dicts, lists, scalars) and a map from
each value's path (a tuple of keys and indices) to its 1-based line. It is strict where a rig
file must be: only the standard scalar, sequence and mapping tags (anything that would build an
object is refused), duplicate keys are errors, and alias expansion and nesting depth are bounded
so that a hostile file fails fast instead of exhausting memory.
"""
from __future__ import annotations

import yaml

from .errors import Problem, RigFileError

MAX_DEPTH = 64
MAX_NODES = 200_000

_STANDARD_TAGS = {
    "tag:yaml.org,2002:str",
    "tag:yaml.org,2002:int",
    "tag:yaml.org,2002:float",
    "tag:yaml.org,2002:bool",
    "tag:yaml.org,2002:null",
    "tag:yaml.org,2002:seq",
    "tag:yaml.org,2002:map",
}


class _Builder:
    def __init__(self, filename: str):
        self.filename = filename
        self.lines: dict[tuple, int] = {}
        self.problems: list[Problem] = []
        self.visited = 0
        self.constructor = yaml.SafeLoader("")

    def problem(self, node, path, message):
        self.problems.append(Problem(self.filename, node.start_mark.line + 1, _dotted(path), message))

    def build(self, node, path=(), depth=0):
        self.visited += 1
        if self.visited > MAX_NODES:
            raise _TooLarge(node)
        if depth > MAX_DEPTH:
            raise _TooDeep(node)
        self.lines.setdefault(path, node.start_mark.line + 1)
        if node.tag == "tag:yaml.org,2002:timestamp" and isinstance(node, yaml.ScalarNode):
            return node.value  # a date-like word stays the text it is (a name, a version)
        if node.tag not in _STANDARD_TAGS:
            self.problem(node, path, f"tag {node.tag!r} is not allowed in a rig file (only plain YAML values)")
            return None
        if isinstance(node, yaml.MappingNode):
            result = {}
            for key_node, value_node in node.value:
                if key_node.tag == "tag:yaml.org,2002:merge":
                    self.problem(key_node, path, "merge keys (<<) are not allowed in a rig file")
                    continue
                if not isinstance(key_node, yaml.ScalarNode):
                    self.problem(key_node, path, "mapping keys must be plain scalars")
                    continue
                key = self.constructor.construct_object(key_node)
                if isinstance(key, (list, dict)):
                    self.problem(key_node, path, "mapping keys must be plain scalars")
                    continue
                if key in result:
                    first = self.lines.get(path + (key,))
                    self.problem(key_node, path + (key,), f"duplicate key {key!r} (first given on line {first})")
                    continue
                self.lines[path + (key,)] = key_node.start_mark.line + 1
                result[key] = self.build(value_node, path + (key,), depth + 1)
            return result
        if isinstance(node, yaml.SequenceNode):
            return [self.build(item, path + (index,), depth + 1) for index, item in enumerate(node.value)]
        return self.constructor.construct_object(node)


class _TooLarge(Exception):
    def __init__(self, node):
        self.node = node


class _TooDeep(Exception):
    def __init__(self, node):
        self.node = node


def load_yaml(text: str, filename: str = "<string>"):
    """Parse ``text``; return ``(data, lines)`` or raise :class:`RigFileError` with every problem."""
    try:
        documents = list(yaml.compose_all(text, Loader=yaml.SafeLoader))
    except yaml.YAMLError as error:
        mark = getattr(error, "problem_mark", None) or getattr(error, "context_mark", None)
        line = mark.line + 1 if mark is not None else None
        reason = getattr(error, "problem", None) or str(error)
        raise RigFileError([Problem(filename, line, "", f"not valid YAML: {reason}")]) from None
    except RecursionError:
        raise RigFileError([Problem(filename, None, "", f"nesting is deeper than {MAX_DEPTH} levels")]) from None
    if not documents or documents[0] is None:
        raise RigFileError([Problem(filename, 1, "", "the file is empty: a rig file starts with 'rigraph: 1'")])
    if len(documents) > 1:
        raise RigFileError([Problem(filename, documents[1].start_mark.line + 1, "", "a rig file holds one YAML document")])
    builder = _Builder(filename)
    try:
        data = builder.build(documents[0])
    except _TooLarge as error:
        raise RigFileError([Problem(filename, error.node.start_mark.line + 1, "",
                                    f"the file expands to more than {MAX_NODES} values (aliases?)")]) from None
    except _TooDeep as error:
        raise RigFileError([Problem(filename, error.node.start_mark.line + 1, "",
                                    f"nesting is deeper than {MAX_DEPTH} levels")]) from None
    if builder.problems:
        raise RigFileError(builder.problems)
    return data, builder.lines


def _dotted(path) -> str:
    text = ""
    for part in path:
        if isinstance(part, int):
            text += f"[{part}]"
        else:
            text += f".{part}" if text else str(part)
    return text


dotted = _dotted


def line_of(lines: dict, path) -> int | None:
    """The line of ``path`` or, when it is absent (a missing key), of its nearest parent."""
    path = tuple(path)
    while path:
        if path in lines:
            return lines[path]
        path = path[:-1]
    return lines.get((), None)
