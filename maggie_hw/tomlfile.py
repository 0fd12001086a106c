"""Reading TOML with checks whose errors name the file, the key, its line and what was expected.

Both the scenario loader and the service's configuration read their files through
:class:`TomlChecker`: one set of typed getters, one way of finding a key's line, one error
format (``file:line: key: message``).
"""

from __future__ import annotations

import math
import re
import tomllib
from collections.abc import Callable
from pathlib import Path
from typing import Any

from maggie_hw.errors import FileError

_NAME = re.compile(r"^[a-z][a-z0-9_]*$")
_PART = re.compile(r"([^.\[\]]+)|\[(\d+)\]")

ErrorType = Callable[[str, str, str, "int | None"], FileError]


def read_toml(path: Path, error: ErrorType, what: str) -> tuple[dict[str, Any], str]:
    """(parsed table, text) of ``path``; ``error`` builds the exception for a missing,
    unreadable or malformed file (``what`` names the kind of file in the message)."""
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise error(str(path), "", f"no such {what}", None) from None
    except IsADirectoryError:
        raise error(str(path), "", f"is a directory, not a {what}", None) from None
    except (OSError, UnicodeDecodeError) as exc:
        raise error(str(path), "", f"cannot read: {exc}", None) from None
    return parse_toml(text, str(path), error), text


def parse_toml(text: str, source: str, error: ErrorType) -> dict[str, Any]:
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        m = re.search(r"line (\d+)", str(exc))
        seen = int(m.group(1)) if m else len(text.splitlines())
        opened = unclosed_bracket(text, seen)
        if opened is not None and opened != seen:
            # tomllib notices an unclosed [ or { only on a later line: name the line it opened on
            raise error(source, "", f"not valid TOML: a bracket opened here is not closed ({exc})",
                        opened) from None
        raise error(source, "", f"not valid TOML: {exc}", seen if m else None) from None


def unclosed_bracket(text: str, before_line: int) -> int | None:
    """The line of the innermost value bracket ([ or {) still open at ``before_line``
    (strings and comments skipped, table headers ignored), or None."""
    stack: list[int] = []
    quote = ""
    for n, line in enumerate(text.splitlines()[:before_line], start=1):
        i = 0
        if not stack and not quote and re.match(r"^\s*\[", line):
            continue                                  # a table header, not a value
        while i < len(line):
            c = line[i]
            if quote:
                if line.startswith(quote, i):
                    i += len(quote)
                    quote = ""
                    continue
                if c == "\\" and quote in ('"', '"""'):
                    i += 1
            elif c == "#":
                break
            elif line.startswith('"""', i) or line.startswith("'''", i):
                quote = line[i:i + 3]
                i += 3
                continue
            elif c in "\"'":
                quote = c
            elif c in "[{":
                stack.append(n)
            elif c in "]}" and stack:
                stack.pop()
            i += 1
        if quote in ('"', "'"):
            quote = ""                                # a one-line string cannot span lines
    return stack[-1] if stack else None


def key_parts(key: str) -> list[str | int]:
    """``"events[2].mean_s"`` -> ``["events", 2, "mean_s"]``."""
    return [name if name else int(index) for name, index in _PART.findall(key)]


def line_of(lines: list[str], key: str) -> int | None:
    """Best-effort 1-based line of a dotted key: the header of the deepest table (or the
    n-th ``[[array]]`` element) it is in, then the key's own line under that header."""
    parts = key_parts(key)
    headers: list[tuple[int, str, bool]] = []          # (line index, dotted name, is array)
    counts: dict[str, int] = {}
    element: dict[int, int] = {}                        # line index -> element index of [[x]]
    for i, raw in enumerate(lines):
        m = re.match(r"^\s*(\[\[?)\s*([^\]]+?)\s*\]\]?\s*(#.*)?$", raw)
        if m:
            name = re.sub(r"\s*\.\s*", ".", m.group(2))
            array = m.group(1) == "[["
            headers.append((i, name, array))
            if array:
                element[i] = counts.get(name, 0)
                counts[name] = element[i] + 1
    for cut in range(len(parts), 0, -1):
        head = parts[:cut]
        index = head[-1] if isinstance(head[-1], int) else None
        names = [p for p in (head[:-1] if index is not None else head) if isinstance(p, str)]
        if any(isinstance(p, int) for p in (head[:-1] if index is not None else head)):
            continue
        dotted = ".".join(names)
        for i, name, array in headers:
            if name != dotted or (index is not None and (not array or element.get(i) != index)):
                continue
            rest = [p for p in parts[cut:] if isinstance(p, str)]
            if rest:
                kpat = re.compile(r"^\s*" + re.escape(rest[0]) + r"\s*=")
                for j in range(i + 1, len(lines)):
                    if re.match(r"^\s*\[", lines[j]):
                        break
                    if kpat.match(lines[j]):
                        return j + 1
            return i + 1
    names = [p for p in parts if isinstance(p, str)]
    if names:
        kpat = re.compile(r"^\s*" + re.escape(names[-1]) + r"\s*=")
        for i, raw in enumerate(lines):
            if kpat.match(raw):
                return i + 1
    return None


class TomlChecker:
    """Typed getters over a parsed TOML tree, failing with the file, key and line."""

    def __init__(self, text: str, source: str, error: ErrorType) -> None:
        self.lines = text.splitlines()
        self.source = source
        self._error = error

    def fail(self, key: str, message: str) -> FileError:
        return self._error(self.source, key, message, line_of(self.lines, key) if key else None)

    def table(self, parent: dict[str, Any], name: str, key: str, required: bool = True) -> dict[str, Any]:
        value = parent.get(name)
        if value is None:
            if required:
                raise self.fail(key, "missing table (expected a [" + key + "] table)")
            return {}
        if not isinstance(value, dict):
            raise self.fail(key, f"expected a table, got {type(value).__name__}")
        return value

    def only(self, table: dict[str, Any], key: str, allowed: set[str] | dict[str, Any]) -> None:
        for k in table:
            if k not in allowed:
                raise self.fail(f"{key}.{k}" if key else k,
                                "unknown key (expected one of " + ", ".join(sorted(allowed)) + ")")

    def number(self, table: dict[str, Any], name: str, key: str, default: float | None = None,
               minimum: float | None = None, positive: bool = False,
               maximum: float | None = None) -> float:
        full = f"{key}.{name}" if key else name
        value = table.get(name, default)
        if value is None:
            raise self.fail(full, "missing (expected a number)")
        if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
            raise self.fail(full, f"expected a finite number, {got(value)}")
        if positive and value <= 0:
            raise self.fail(full, f"expected a number > 0, {got(value)}")
        if minimum is not None and value < minimum:
            raise self.fail(full, f"expected a number >= {minimum:g}, {got(value)}")
        if maximum is not None and value > maximum:
            raise self.fail(full, f"expected a number <= {maximum:g}, {got(value)}")
        return float(value)

    def numbers(self, table: dict[str, Any], name: str, key: str, default: tuple[float, ...],
                positive: bool = False) -> tuple[float, ...]:
        """A non-empty list of finite numbers."""
        full = f"{key}.{name}" if key else name
        value = table.get(name, list(default))
        if not isinstance(value, list) or not value:
            raise self.fail(full, f"expected a non-empty list of numbers, {got(value)}")
        return tuple(self.number({name: v}, name, key, positive=positive) for v in value)

    def integer(self, table: dict[str, Any], name: str, key: str, default: int, minimum: int = 0) -> int:
        full = f"{key}.{name}" if key else name
        value = table.get(name, default)
        if isinstance(value, bool) or not isinstance(value, int) or value < minimum:
            raise self.fail(full, f"expected a whole number >= {minimum}, {got(value)}")
        return value

    def boolean(self, table: dict[str, Any], name: str, key: str, default: bool) -> bool:
        full = f"{key}.{name}" if key else name
        value = table.get(name, default)
        if not isinstance(value, bool):
            raise self.fail(full, f"expected true or false, {got(value)}")
        return value

    def string(self, table: dict[str, Any], name: str, key: str, default: str | None = None) -> str:
        full = f"{key}.{name}" if key else name
        value = table.get(name, default)
        if not isinstance(value, str):
            raise self.fail(full, f"expected a string, {got(value)}")
        return value

    def choice(self, table: dict[str, Any], name: str, key: str, choices: tuple[str, ...] | list[str],
               default: str) -> str:
        full = f"{key}.{name}" if key else name
        value = table.get(name, default)
        if value not in choices:
            raise self.fail(full, f"expected one of {', '.join(choices)}, {got(value)}")
        return str(value)

    def ident(self, value: Any, key: str) -> str:
        if not isinstance(value, str) or not _NAME.match(value):
            raise self.fail(key, f"expected a lower-case name (a-z, 0-9, _), {got(value)}")
        return value

    def one_of(self, value: Any, choices: list[str], key: str, what: str) -> int:
        if not isinstance(value, str) or value not in choices:
            raise self.fail(key, f"unknown {what}: {toml_value(value)} "
                                 f"(expected one of {', '.join(choices)})")
        return choices.index(value)


def toml_value(value: Any) -> str:
    """``value`` as TOML writes it (``true``, ``"opn"``, ``[1, 2]``), not as Python does."""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, str):
        return '"' + value.replace("\\", "\\\\").replace('"', '\\"') + '"'
    if isinstance(value, dict):
        return "{ " + ", ".join(f"{k} = {toml_value(v)}" for k, v in value.items()) + " }"
    if isinstance(value, list | tuple):
        return "[" + ", ".join(toml_value(v) for v in value) + "]"
    return repr(value)


def got(value: Any) -> str:
    """What an error says it found: the value in TOML's words, or that the key is missing."""
    return "the key is missing" if value is None else f"got {toml_value(value)}"
