"""Generic checks of values read by ``swarmlink.yaml_lines``, each failing with the message shape
``FILE:LINE: field.path: rule; got VALUE``.

This module owns layer 2's vocabulary (see ``swarmlink.mission``): a ``Checker`` that knows how to
check a mapping (duplicate, unknown and missing keys), a finite number (and its sign), a 3-vector,
a string and a choice among strings, and that collects warnings; plus the helpers that show a
value the way the user wrote it. It knows no mission field: the schema (which keys, which rules,
which defaults) lives in ``swarmlink.mission_schema``. It must not log, print or read files.
"""

from __future__ import annotations

import difflib
import math
from collections.abc import Sequence
from typing import Any, NoReturn

from swarmlink.errors import MissionError
from swarmlink.yaml_lines import LineDict, LineList

__all__ = [
    "AXES",
    "Checker",
    "is_exponent_number",
    "join_path",
    "show",
    "show_vec",
    "suggest",
]

AXES = "(north, east, down)"
"""How a 3-vector's components are named in messages (mission-frame NED)."""


def show(value: Any, depth: int = 0) -> str:
    """A value the way the user wrote it (roughly), shortened for messages."""
    if depth > 3:
        text = "..."  # deep nesting, or an alias that contains itself
    elif value is None:
        text = "null"
    elif isinstance(value, bool):
        text = "true" if value else "false"
    elif isinstance(value, LineList):
        text = "[" + ", ".join(show(v, depth + 1) for v in value[:10]) + "]"
    elif isinstance(value, LineDict):
        text = "{" + ", ".join(f"{k}: {show(v, depth + 1)}" for k, v in value.items()) + "}"
    else:
        text = repr(value)
    return text if len(text) <= 80 else text[:77] + "..."


def show_vec(vec: Sequence[float]) -> str:
    """A vector as ``[x, y, z]`` with up to 10 significant digits."""
    return "[" + ", ".join(f"{x:.10g}" for x in vec) + "]"


def join_path(prefix: str, key: str) -> str:
    """``prefix.key``, or ``key`` at the top level (empty ``prefix``)."""
    return f"{prefix}.{key}" if prefix else key


def suggest(word: str, choices: Sequence[str]) -> str:
    """The closest known key as ``did you mean 'KEY'?``, else the list of known keys."""
    close = difflib.get_close_matches(word, choices, n=1)
    if close:
        return f"did you mean {close[0]!r}?"
    return "known keys: " + ", ".join(choices)


class Checker:
    """Collects warnings and raises the first error, both shaped ``FILE:LINE: path: text``."""

    def __init__(self, source: str) -> None:
        self.source = source
        self.warnings: list[str] = []

    def fail(self, line: int, path: str, rule: str, got: str | None = None) -> NoReturn:
        tail = "" if got is None else f"; got {got}"
        raise MissionError(f"{self.source}:{line}: {path}: {rule}{tail}")

    def warn(self, line: int, path: str, text: str) -> None:
        self.warnings.append(f"{self.source}:{line}: {path}: {text}")

    def mapping(
        self, value: Any, path: str, line: int, allowed: Sequence[str], required: Sequence[str]
    ) -> LineDict:
        """Check a mapping: its type, then duplicate keys, unknown keys, missing keys."""
        if not isinstance(value, LineDict):
            keys = ", ".join(allowed)
            self.fail(line, path, f"must be a mapping with keys {keys}", show(value))
        for key, dup_line, first_line in value.duplicates:
            self.fail(
                dup_line, join_path(path, str(key)),
                f"duplicate key (first given on line {first_line}); a key may appear only once",
                show(value[key]),
            )
        for key in value:
            if key not in allowed:
                where = path or "mission"
                shown = repr(key) if isinstance(key, str) else show(key)
                hint = suggest(str(key), allowed)
                self.fail(value.key_lines[key], where, f"unknown key {shown}; {hint}")
        for key in required:
            if key not in value:
                self.fail(line, join_path(path, key), "required key is missing")
        return value

    def number(
        self, m: LineDict, key: str, path: str, default: float | None = None,
        *, positive: bool = False, nonneg: bool = False,
    ) -> float:
        """A finite number from ``m[key]`` (``default`` when absent), optionally > 0 or >= 0."""
        if key not in m:
            assert default is not None, key
            return default
        return self.number_value(m[key], join_path(path, key), m.key_lines[key],
                                 positive=positive, nonneg=nonneg)

    def number_value(
        self, value: Any, path: str, line: int, *, positive: bool = False, nonneg: bool = False
    ) -> float:
        if isinstance(value, bool):
            self.fail(line, path, "must be a number",
                      f"{show(value)} (YAML reads yes/no/on/off/true/false as booleans)")
        if not isinstance(value, (int, float)):
            got = show(value)
            if isinstance(value, str) and is_exponent_number(value):
                got += " (quoted, so it is text; write the number without quotes)"
            self.fail(line, path, "must be a number", got)
        try:
            number = float(value)
        except OverflowError:
            number = math.inf
        if not math.isfinite(number):
            self.fail(line, path, "must be a finite number", show(number))
        if positive and not number > 0:
            self.fail(line, path, "must be > 0", show(value))
        if nonneg and number < 0:
            self.fail(line, path, "must be >= 0", show(value))
        return number

    def vector3(self, value: Any, path: str, line: int) -> tuple[float, float, float]:
        """A list of 3 finite numbers (north, east, down)."""
        if not isinstance(value, LineList):
            self.fail(line, path, f"must be a list of 3 numbers {AXES}", show(value))
        if len(value) != 3:
            self.fail(line, path, f"must have 3 numbers {AXES}", str(len(value)))
        x, y, z = value
        if type(x) is float and type(y) is float and type(z) is float and math.isfinite(x + y + z):
            return (x, y, z)  # (the usual case: a sum is finite only if each term is)
        x, y, z = (self.number_value(item, f"{path}[{k}]", value.item_lines[k])
                   for k, item in enumerate(value))
        return (x, y, z)

    def string(self, m: LineDict, key: str, path: str) -> str:
        value = m[key]
        if not isinstance(value, str):
            self.fail(m.key_lines[key], join_path(path, key), "must be a string", show(value))
        return value

    def choice(self, m: LineDict, key: str, path: str, choices: Sequence[str],
               default: str | None = None) -> str:
        if key not in m:
            assert default is not None, key
            return default
        value = self.string(m, key, path)
        if value not in choices:
            close = difflib.get_close_matches(value, choices, n=1)
            hint = f" (did you mean {close[0]!r}?)" if close else ""
            self.fail(m.key_lines[key], join_path(path, key),
                      "must be one of " + ", ".join(choices), show(value) + hint)
        return value

    def boolean(self, m: LineDict, key: str, path: str, default: bool) -> bool:
        """``true`` or ``false`` (YAML 1.1's yes/no/on/off too, as PyYAML reads them)."""
        if key not in m:
            return default
        value = m[key]
        if not isinstance(value, bool):
            self.fail(m.key_lines[key], join_path(path, key), "must be true or false", show(value))
        return bool(value)

    def optional_mapping(self, root: LineDict, key: str, allowed: Sequence[str],
                         required: Sequence[str] = ()) -> LineDict | None:
        """An optional section; ``key:`` with no value counts as absent."""
        if root.get(key) is None:
            return None
        return self.mapping(root[key], key, root.key_lines[key], allowed, required)

    def item_lines(self, value: Any, path: str, line: int, what: str) -> LineList:
        if not isinstance(value, LineList):
            self.fail(line, path, f"must be a list of {what}", show(value))
        return value


def is_exponent_number(text: str) -> bool:
    """Whether ``text`` reads as a number although YAML kept it as a string (it was quoted)."""
    try:
        number = float(text)
    except ValueError:
        return False
    return math.isfinite(number) and "e" in text.lower()
