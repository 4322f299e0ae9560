"""YAML that remembers lines: a ``yaml.SafeLoader`` whose mappings and sequences know where they
started, so that every later check can blame ``FILE:LINE``.

This module owns layer 1 of mission loading (see ``swarmlink.mission``): YAML syntax, and the
bookkeeping the validator needs (the start line of every mapping, key, value and list item, and
every duplicate key, which YAML would otherwise drop in favour of the last one). It knows nothing
of the mission schema: it must not check fields, apply defaults, log, print or touch files; its
only error is a ``MissionError`` for text that is not YAML, shaped ``SOURCE:LINE: yaml: problem``.
"""

from __future__ import annotations

import re
from collections.abc import Iterator
from typing import Any

import yaml

from swarmlink.errors import MissionError

__all__ = ["LineDict", "LineList", "LineLoader", "load_yaml"]



class LineDict(dict[Any, Any]):
    """A YAML mapping that remembers where it, each key and each value started (1-based)."""

    def __init__(self, line: int) -> None:
        super().__init__()
        self.line = line
        self.key_lines: dict[Any, int] = {}
        self.value_lines: dict[Any, int] = {}
        self.duplicates: list[tuple[Any, int, int]] = []  # (key, line, line of first use)


class LineList(list[Any]):
    """A YAML sequence that remembers where it and each item started (1-based)."""

    def __init__(self, line: int) -> None:
        super().__init__()
        self.line = line
        self.item_lines: list[int] = []


class LineLoader(yaml.SafeLoader):
    """``yaml.SafeLoader`` whose mappings and sequences carry their node start lines."""


def _construct_mapping(loader: LineLoader, node: yaml.MappingNode) -> Iterator[LineDict]:
    data = LineDict(node.start_mark.line + 1)
    yield data  # the two-step form lets anchors and aliases refer to a mapping being built
    first_lines: dict[Any, int] = {}
    for key_node, _ in node.value:
        if key_node.tag == "tag:yaml.org,2002:merge":
            continue  # '<<: *anchor' keys may be overridden by explicit ones, as YAML says
        key = loader.construct_object(key_node, deep=True)
        try:
            hash(key)
        except TypeError as exc:
            raise yaml.constructor.ConstructorError(
                "while constructing a mapping", node.start_mark,
                "found unhashable key", key_node.start_mark,
            ) from exc
        line = key_node.start_mark.line + 1
        if key in first_lines:
            # Not raised here: the validator knows the field path and reports it in order.
            data.duplicates.append((key, line, first_lines[key]))
        else:
            first_lines[key] = line
    loader.flatten_mapping(node)
    for key_node, value_node in node.value:
        key = _construct(loader, key_node, deep=True)
        data[key] = _construct(loader, value_node, deep=False)
        data.key_lines[key] = key_node.start_mark.line + 1
        data.value_lines[key] = value_node.start_mark.line + 1


def _construct_sequence(loader: LineLoader, node: yaml.SequenceNode) -> Iterator[LineList]:
    data = LineList(node.start_mark.line + 1)
    yield data
    for item_node in node.value:
        data.append(_construct(loader, item_node, deep=False))
        data.item_lines.append(item_node.start_mark.line + 1)


def _construct(loader: Any, node: yaml.Node, *, deep: bool) -> Any:
    """``loader.construct_object``, with a short way for scalars: they are immutable and have
    no children, so the bookkeeping for anchors and recursion that containers need is skipped
    (most of a mission's nodes are numbers)."""
    if type(node) is yaml.ScalarNode:
        constructor = loader.yaml_constructors.get(node.tag)
        if constructor is not None:
            return constructor(loader, node)
    return loader.construct_object(node, deep=deep)


# YAML 1.1 (PyYAML) reads a plain 1e3 or 1e-06 as text; YAML 1.2 and every user read it as a
# number. A quoted '1e3' stays text.
LineLoader.add_implicit_resolver(
    "tag:yaml.org,2002:float",
    re.compile(r"^[-+]?(?:[0-9][0-9_]*)(?:\.[0-9_]*)?[eE][-+]?[0-9]+$"),
    list("-+0123456789"),
)
_PLAIN_INT = re.compile(r"[-+]?(?:0|[1-9][0-9]*)")


def _construct_float(loader: LineLoader, node: yaml.ScalarNode) -> float:
    """PyYAML's float, without its string surgery for the common case: a value with no '_'
    or ':' (YAML 1.1's digit separators and base 60) that Python reads is the same number
    (PyYAML ends in float() too); '.inf', '.nan' and the rest take PyYAML's way."""
    value = node.value
    if "_" not in value and ":" not in value:
        try:
            return float(value)
        except ValueError:
            pass
    return yaml.constructor.SafeConstructor.construct_yaml_float(loader, node)


def _construct_int(loader: LineLoader, node: yaml.ScalarNode) -> int:
    """PyYAML's int, likewise: plain decimals go straight to int(); a leading 0 (YAML 1.1's
    octal), 0x, 0b, '_' and base 60 take PyYAML's way."""
    value = node.value
    if _PLAIN_INT.fullmatch(value):
        return int(value)
    return yaml.constructor.SafeConstructor.construct_yaml_int(loader, node)


def _construct_str(loader: LineLoader, node: yaml.ScalarNode) -> str:
    """PyYAML's str (``construct_yaml_str``: a scalar node's value), without its two calls."""
    return node.value


LineLoader.add_constructor("tag:yaml.org,2002:map", _construct_mapping)
LineLoader.add_constructor("tag:yaml.org,2002:str", _construct_str)
LineLoader.add_constructor("tag:yaml.org,2002:seq", _construct_sequence)
LineLoader.add_constructor("tag:yaml.org,2002:float", _construct_float)
LineLoader.add_constructor("tag:yaml.org,2002:int", _construct_int)

try:
    from yaml.cyaml import CParser
except ImportError:  # PyYAML built without libyaml: the pure loader does it all
    CParser = None

if CParser is not None:
    class _CLineLoader(CParser, yaml.constructor.SafeConstructor, yaml.resolver.Resolver):
        """``LineLoader`` on libyaml's parser: the same constructors and resolvers (so the same
        containers, lines and scalars), 4-6x faster on a 1000-vehicle mission. libyaml keeps
        each node's start mark, which is all the constructors read."""

        def __init__(self, stream: str) -> None:
            CParser.__init__(self, stream)
            yaml.constructor.SafeConstructor.__init__(self)
            yaml.resolver.Resolver.__init__(self)
            self._resolved: dict[tuple[str, Any], str] = {}

        def resolve(self, kind: Any, value: Any, implicit: Any) -> str:
            # A mission repeats its scalars (every down, every radius): resolve each once.
            if kind is not yaml.ScalarNode:
                return super().resolve(kind, value, implicit)
            key = (value, implicit)  # (libyaml passes implicit as a tuple of two bools)
            tag = self._resolved.get(key)
            if tag is None:
                tag = self._resolved[key] = super().resolve(kind, value, implicit)
            return tag

    _CLineLoader.yaml_constructors = LineLoader.yaml_constructors
    _CLineLoader.yaml_implicit_resolvers = LineLoader.yaml_implicit_resolvers

_NON_PRINTABLE = yaml.reader.Reader.NON_PRINTABLE
"""What PyYAML's reader refuses; libyaml's own check differs, so such text goes to the pure
loader, whose message the tests pin."""


class _NotPlain(Exception):
    """A node ``_build_plain`` leaves to PyYAML's constructor machinery (a merge key, a key
    that is a container)."""


_MERGE_TAG = "tag:yaml.org,2002:merge"


def _build_plain(loader: Any, node: yaml.Node) -> Any:
    """The value of a node of a document without aliases, built as ``_construct_mapping``,
    ``_construct_sequence`` and ``_construct`` build it (the same containers, lines, duplicates
    and scalars), in plain recursion: a node without aliases is reached once, so the anchors
    and recursion bookkeeping of ``construct_object`` (a generator per container) buys nothing,
    and on a 1000-vehicle mission it is half the construction's time."""
    kind = type(node)
    if kind is yaml.ScalarNode:
        constructor = loader.yaml_constructors.get(node.tag)
        if constructor is not None:
            return constructor(loader, node)
        return loader.construct_object(node, deep=True)  # (an unknown tag: PyYAML's error)
    if kind is yaml.SequenceNode and node.tag == "tag:yaml.org,2002:seq":
        items = LineList(node.start_mark.line + 1)
        items.extend([_build_plain(loader, item) for item in node.value])
        items.item_lines = [item.start_mark.line + 1 for item in node.value]
        return items
    if kind is yaml.MappingNode and node.tag == "tag:yaml.org,2002:map":
        data = LineDict(node.start_mark.line + 1)
        first_lines: dict[Any, int] = {}
        key_lines, value_lines = data.key_lines, data.value_lines
        for key_node, value_node in node.value:
            if type(key_node) is not yaml.ScalarNode or key_node.tag == _MERGE_TAG:
                raise _NotPlain
            key = _build_plain(loader, key_node)
            try:
                hash(key)
            except TypeError:
                raise _NotPlain from None  # (PyYAML's own error, from its machinery)
            line = key_node.start_mark.line + 1
            if key in first_lines:
                data.duplicates.append((key, line, first_lines[key]))
            else:
                first_lines[key] = line
            data[key] = _build_plain(loader, value_node)
            key_lines[key] = line
            value_lines[key] = value_node.start_mark.line + 1
        return data
    raise _NotPlain


def _load_fast(text: str) -> Any:
    """The document by libyaml, or None when the pure loader must read it: no libyaml, a
    character PyYAML refuses, or any YAML error (the pure loader then says what and where, in
    the words every message test expects: libyaml's differ). A document with no '*' has no
    alias, and is built by ``_build_plain`` unless it has a merge key or a container as a key."""
    if CParser is None or _NON_PRINTABLE.search(text):
        return None
    loader = _CLineLoader(text)
    try:
        node = loader.get_single_node()
        if node is None:
            return None
        if "*" not in text:
            try:
                return _build_plain(loader, node)
            except _NotPlain:
                pass
        return loader.construct_document(node)
    except yaml.YAMLError:
        return None
    finally:
        loader.dispose()


def load_yaml(text: str, source: str) -> Any:
    """Parse one YAML document into ``LineDict``/``LineList`` containers and plain scalars.

    Raises:
        MissionError: the text is not one valid YAML document, as ``SOURCE:LINE: yaml: ...``.
    """
    fast = _load_fast(text)
    if fast is not None:
        return fast
    loader: LineLoader | None = None
    try:
        loader = LineLoader(text)  # the reader already refuses unprintable characters here
        return loader.get_single_data()
    except yaml.MarkedYAMLError as exc:
        mark = exc.problem_mark or exc.context_mark
        line = mark.line + 1 if mark is not None else 1
        problem = exc.problem or exc.context or "invalid YAML"
        if exc.context and exc.problem and exc.context_mark is not None:
            at = exc.context_mark.line + 1
            if exc.problem.startswith("but "):  # "expected a single document..., but found..."
                problem = f"{exc.context} (line {at}), {exc.problem}"
            else:
                problem += f" ({exc.context} on line {at})"
        raise MissionError(f"{source}:{line}: yaml: {problem}") from exc
    except yaml.reader.ReaderError as exc:
        line = text[: exc.position].count("\n") + 1
        char = exc.character
        shown = f"#x{char:04x}" if isinstance(char, int) else repr(char)
        raise MissionError(
            f"{source}:{line}: yaml: unacceptable character {shown}: {exc.reason}") from exc
    except yaml.YAMLError as exc:
        raise MissionError(f"{source}:1: yaml: {exc}") from exc
    finally:
        if loader is not None:
            loader.dispose()
