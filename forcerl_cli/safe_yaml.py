"""A YAML loader for untrusted files: no alias bombs, no duplicate keys, bounded depth.

``yaml.safe_load`` expands aliases without bound (a 300-byte file of nested aliases grows to
gigabytes), keeps the last of two equal keys silently and recurses without limit.  ``load``
refuses, each with one ``ConfigError`` line naming the file and, where known, the line:

- aliases (``*name``): an experiment never needs them, so they are refused outright;
- a key given twice in one mapping;
- nesting deeper than ``MAX_DEPTH`` and files larger than ``MAX_BYTES``;
- bytes that are not UTF-8.

It sits below ``config`` in the layers, so it imports only ``yaml`` and ``errors``.
"""

from __future__ import annotations

from typing import Any

import yaml
from yaml.composer import Composer
from yaml.constructor import SafeConstructor
from yaml.nodes import MappingNode, Node, SequenceNode
from yaml.parser import Parser
from yaml.reader import Reader
from yaml.resolver import Resolver
from yaml.scanner import Scanner

from forcerl_cli.errors import ConfigError

MAX_DEPTH = 20
MAX_BYTES = 1 << 20


class YamlRefusedError(ConfigError):
    """The YAML parses but is refused (alias, duplicate key, depth, size, encoding)."""


class _Refused(yaml.YAMLError):
    def __init__(self, problem: str, mark: Any = None):
        super().__init__(problem)
        self.problem, self.problem_mark = problem, mark


class _Composer(Composer):
    def compose_node(self, parent: Node | None, index: Any) -> Node:
        if self.check_event(yaml.AliasEvent):
            event = self.peek_event()
            raise _Refused(f"alias *{event.anchor} refused (experiment files use no aliases)",
                           event.start_mark)
        self._depth = getattr(self, "_depth", 0) + 1
        try:
            if self._depth > MAX_DEPTH:
                raise _Refused(f"nested deeper than {MAX_DEPTH} levels",
                               self.peek_event().start_mark)
            return super().compose_node(parent, index)
        finally:
            self._depth -= 1


class _Constructor(SafeConstructor):
    def construct_mapping(self, node: MappingNode, deep: bool = False) -> dict[Any, Any]:
        seen: dict[Any, Any] = {}
        for key_node, _ in node.value:
            if isinstance(key_node, MappingNode | SequenceNode):
                raise _Refused("a mapping or list as a key", key_node.start_mark)
            key = self.construct_object(key_node, deep=True)
            if key in seen:
                raise _Refused(f"duplicate key {key!r} (first given on line "
                               f"{seen[key].line + 1})", key_node.start_mark)
            seen[key] = key_node.start_mark
        return super().construct_mapping(node, deep=deep)


class _Loader(Reader, Scanner, Parser, _Composer, _Constructor, Resolver):
    def __init__(self, stream: str):
        Reader.__init__(self, stream)
        Scanner.__init__(self)
        Parser.__init__(self)
        _Composer.__init__(self)
        _Constructor.__init__(self)
        Resolver.__init__(self)


def loads(text: str, source: str = "<yaml>") -> Any:
    """Parse ``text``; refuse (``ConfigError``, one line) what the module docstring lists."""
    loader = None
    try:
        loader = _Loader(text)
        return loader.get_single_data()
    except RecursionError:
        raise YamlRefusedError(f"{source}: YAML nested too deeply") from None
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        where = f" line {mark.line + 1}, column {mark.column + 1}:" if mark else ""
        what = getattr(exc, "problem", None) or getattr(exc, "reason", None) or \
            " ".join(str(exc).split())
        if isinstance(exc, _Refused):
            raise YamlRefusedError(f"{source}:{where} YAML refused: {what}") from None
        raise ConfigError(f"{source}:{where} YAML syntax error: {what}") from None
    finally:
        if loader is not None:
            loader.dispose()


def decode(data: bytes, source: str) -> str:
    """UTF-8 text of a file's bytes, or one line saying where it is not UTF-8."""
    if len(data) > MAX_BYTES:
        raise YamlRefusedError(f"{source}: {len(data):,} bytes; an experiment file is at most "
                          f"{MAX_BYTES:,}")
    try:
        return data.decode("utf-8")
    except UnicodeDecodeError as exc:
        line = data[: exc.start].count(b"\n") + 1
        raise YamlRefusedError(f"{source}: line {line}: not UTF-8 text (byte "
                          f"0x{data[exc.start]:02x} at offset {exc.start})") from None
