"""Names in a scenario file resolved as they are read: an object, a state of it, a level, a
condition (object = state(s)), transitions (object = state, or { from, to }) — each a
clear error at its key's line when it names nothing, and an error in a key an override set
(a configuration's ``[personality]``, a sweep's grid) reported at the override's own line.
"""

from __future__ import annotations

from typing import Any

from maggie_hw.errors import FileError, ScenarioError
from maggie_hw.scenario.model import Condition, Transition
from maggie_hw.tomlfile import TomlChecker, got, key_parts


class FileRefs(TomlChecker):
    """A scenario file's checker that knows the names read so far."""

    def __init__(self, raw: dict[str, Any], text: str, source: str,
                 overrides: tuple[dict[str, Any], str, TomlChecker] | None = None) -> None:
        super().__init__(text, source, ScenarioError)
        self.text = text
        self.raw = raw
        self.overrides = overrides
        self.object_names: list[str] = []
        self.object_states: list[tuple[str, ...]] = []
        self.drive_names: list[str] = []
        self.level_names: list[str] = []

    def fail(self, key: str, message: str) -> FileError:
        """An error in a key that an override set is the override's, at its own line."""
        if self.overrides is not None:
            table, prefix, checker = self.overrides
            node: Any = table
            for part in key_parts(key):
                node = node.get(part) if isinstance(node, dict) and isinstance(part, str) else None
            if node is not None:
                return checker.fail(prefix + key, message)
        return super().fail(key, message)

    def object_ref(self, name: Any, key: str) -> int:
        return self.one_of(name, self.object_names, key, "object")

    def state_ref(self, obj: int, name: Any, key: str) -> int:
        return self.one_of(name, list(self.object_states[obj]),
                           key, f"state of object '{self.object_names[obj]}'")

    def state_list(self, obj: int, value: Any, key: str) -> frozenset[int]:
        items = [value] if isinstance(value, str) else value
        if not isinstance(items, list) or not items:
            raise self.fail(key, f"expected a state name or a non-empty list of them, {got(value)}")
        return frozenset(self.state_ref(obj, v, key) for v in items)

    def condition(self, value: Any, key: str) -> Condition:
        if value is None:
            return Condition()
        if not isinstance(value, dict):
            raise self.fail(key, "expected a table of object = state(s), e.g. { music = \"listening\" }")
        terms = []
        for name, states in value.items():
            obj = self.object_ref(name, f"{key}.{name}")
            terms.append((obj, self.state_list(obj, states, f"{key}.{name}")))
        return Condition(tuple(terms))

    def transitions(self, value: Any, key: str) -> tuple[Transition, ...]:
        if value is None:
            return ()
        if not isinstance(value, dict):
            raise self.fail(key, "expected a table of object = state, "
                                 "or object = { from = [...], to = state }")
        out = []
        for name, target in value.items():
            k = f"{key}.{name}"
            obj = self.object_ref(name, k)
            if isinstance(target, dict):
                self.only(target, k, {"from", "to"})
                if "to" not in target:
                    raise self.fail(k, "missing 'to' (the state to set)")
                out.append(Transition(obj, self.state_ref(obj, target["to"], k + ".to"),
                                      self.state_list(obj, target.get("from"), k + ".from")
                                      if "from" in target else None))
            else:
                out.append(Transition(obj, self.state_ref(obj, target, k)))
        return tuple(out)

    def level_ref(self, name: Any, key: str) -> int:
        return self.one_of(name, self.level_names, key, "level")
