"""A hardened YAML reader for mission files.

``yaml.safe_load`` is safe against code execution but not against files that are merely hostile
or mistaken. :func:`read_mission_yaml` refuses, each with a :class:`~gcs_swarm.errors.MissionError`
naming the file and the line:

* files larger than :data:`MAX_FILE_BYTES`;
* mappings nested deeper than :data:`MAX_DEPTH` (PyYAML's composer would recurse until
  ``RecursionError``);
* alias expansion beyond :data:`MAX_EXPANDED_NODES` nodes (a "billion laughs" file is a few
  hundred bytes that expands to 10^9 strings; anything that later walks or prints it hangs);
* a key given twice in one mapping (YAML says keys are unique; PyYAML keeps the last silently);

and it resolves plain scalars with the YAML 1.2 core schema rather than YAML 1.1: only
``true``/``false`` are booleans and only decimal, ``0o`` / ``0x`` integers and decimal floats
are numbers, so ``yes``, ``on``, ``1:30`` (sexagesimal) or ``0755`` stay strings and the schema
refuses them where a number belongs instead of flying ``speed_mps: yes`` at 1 m/s.

:func:`short_repr` is the one way an error message shows a value: bounded in length, depth and
item count, safe on shared or self-referencing structures (:mod:`reprlib`).
"""

from __future__ import annotations

import re
import reprlib
from typing import Any, ClassVar

import yaml

from ..errors import MissionError

__all__ = ["MAX_DEPTH", "MAX_EXPANDED_NODES", "MAX_FILE_BYTES", "read_mission_yaml", "short_repr"]

#: Largest mission file read [bytes] (the shipped missions are ~2-3 kB).
MAX_FILE_BYTES = 1 << 20
#: Deepest nesting of mappings and sequences (a mission needs 4).
MAX_DEPTH = 32
#: Most nodes the document may have once every alias is expanded.
MAX_EXPANDED_NODES = 100_000

_repr = reprlib.Repr()
_repr.maxlevel = 3
_repr.maxstring = 60
_repr.maxother = 60
_repr.maxlist = _repr.maxtuple = _repr.maxdict = _repr.maxset = 6


def short_repr(value: Any, limit: int = 80) -> str:
    """``repr(value)`` shortened to at most ``limit`` characters (a few items, three levels)."""
    text = _repr.repr(value)
    return text if len(text) <= limit else text[: limit - 3] + "..."


class _Refused(yaml.YAMLError):
    def __init__(self, message: str, mark: Any) -> None:
        super().__init__(message)
        self.message = message
        self.mark = mark


# YAML 1.2 core schema for plain scalars (https://yaml.org/spec/1.2.2/#1032-tag-resolution)
_CORE_RESOLVERS: list[tuple[str, re.Pattern[str], list[str]]] = [
    ("tag:yaml.org,2002:bool", re.compile(r"^(?:true|True|TRUE|false|False|FALSE)$"), list("tTfF")),
    ("tag:yaml.org,2002:int", re.compile(r"^(?:[-+]?[0-9]+|0o[0-7]+|0x[0-9a-fA-F]+)$"),
     list("-+0123456789")),
    ("tag:yaml.org,2002:float", re.compile(
        r"^(?:[-+]?(?:\.[0-9]+|[0-9]+(?:\.[0-9]*)?)(?:[eE][-+]?[0-9]+)?"
        r"|[-+]?\.(?:inf|Inf|INF)|\.(?:nan|NaN|NAN))$"), list("-+.0123456789")),
    ("tag:yaml.org,2002:null", re.compile(r"^(?:~|null|Null|NULL|)$"), ["~", "n", "N", ""]),
    # merge keys (``<<: *defaults``) are YAML 1.1 only but harmless and handy for shared stage fields
    ("tag:yaml.org,2002:merge", re.compile(r"^(?:<<)$"), ["<"]),
]


class _MissionLoader(yaml.SafeLoader):
    """SafeLoader with the core schema, unique keys and bounded depth and expansion."""

    yaml_implicit_resolvers: ClassVar[dict[str, list[tuple[str, re.Pattern[str]]]]] = {}

    def __init__(self, stream: str) -> None:
        super().__init__(stream)
        self._depth = 0

    def compose_node(self, parent: Any, index: Any) -> Any:
        self._depth += 1
        if self._depth > MAX_DEPTH:
            raise _Refused(f"nested deeper than {MAX_DEPTH} levels", self.peek_event().start_mark)
        try:
            return super().compose_node(parent, index)
        finally:
            self._depth -= 1

    def construct_mapping(self, node: Any, deep: bool = False) -> Any:
        seen: dict[Any, Any] = {}
        if isinstance(node, yaml.MappingNode):
            for key_node, _ in node.value:
                if key_node.tag == "tag:yaml.org,2002:merge":
                    continue
                key = self.construct_object(key_node, deep=True)
                try:
                    first = seen.setdefault(key, key_node)
                except TypeError:  # an unhashable key: SafeLoader's own error follows
                    continue
                if first is not key_node:
                    raise _Refused(f"key {short_repr(key)} given twice (first at line "
                                   f"{first.start_mark.line + 1}); a key may appear once",
                                   key_node.start_mark)
        return super().construct_mapping(node, deep=deep)


_MissionLoader.yaml_implicit_resolvers = {}
for _tag, _regexp, _first in _CORE_RESOLVERS:
    _MissionLoader.add_implicit_resolver(_tag, _regexp, _first)


def _core_int(loader: yaml.SafeLoader, node: Any) -> int:
    text = str(loader.construct_scalar(node))
    if text.startswith("0o"):
        return int(text[2:], 8)
    if text.startswith("0x"):
        return int(text[2:], 16)
    return int(text)


_MissionLoader.add_constructor("tag:yaml.org,2002:int", _core_int)


def _expanded_size(root: Any) -> tuple[int, Any]:
    """Number of nodes of ``root`` with every alias expanded (stops past the bound)."""
    memo: dict[int, int] = {}
    # iterative post-order walk over the node graph (shared nodes are counted once per use)
    stack: list[tuple[Any, bool]] = [(root, False)]
    while stack:
        node, done = stack.pop()
        key = id(node)
        if key in memo:
            continue
        children: list[Any] = []
        if isinstance(node, yaml.SequenceNode):
            children = list(node.value)
        elif isinstance(node, yaml.MappingNode):
            children = [n for pair in node.value for n in pair]
        if done or not children:
            total = 1 + sum(memo[id(c)] for c in children)
            memo[key] = min(total, MAX_EXPANDED_NODES + 1)
            if memo[key] > MAX_EXPANDED_NODES:
                return memo[key], node
            continue
        stack.append((node, True))
        stack.extend((c, False) for c in children if id(c) not in memo)
    return memo[id(root)], None


def read_mission_yaml(text: str, *, path: str) -> Any:
    """Parse a mission file's text into plain data (dicts, lists, str, int, float, bool, None).

    Raises
    ------
    MissionError
        The text is too large, not YAML, nested too deep, expands too far through aliases, or
        repeats a key; the message names the file and the line.
    """
    size = len(text.encode("utf-8"))
    if size > MAX_FILE_BYTES:
        raise MissionError(f"the mission file is {size:,} bytes, more than the {MAX_FILE_BYTES:,} a "
                           "mission may have", path=path)
    loader = _MissionLoader(text)
    try:
        node = loader.get_single_node()
        if node is None:
            return None
        total, where = _expanded_size(node)
        if total > MAX_EXPANDED_NODES:
            raise _Refused(f"aliases expand to more than {MAX_EXPANDED_NODES:,} nodes", where.start_mark)
        return loader.construct_document(node)
    except _Refused as exc:
        mark = exc.mark
        raise MissionError(f"refused at line {mark.line + 1}, column {mark.column + 1}: {exc.message}",
                           path=path) from None
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        where = f" at line {mark.line + 1}, column {mark.column + 1}" if mark else ""
        raise MissionError(f"not valid YAML{where}: {getattr(exc, 'problem', None) or exc}",
                           path=path) from None
    finally:
        loader.dispose()
