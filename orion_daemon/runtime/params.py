"""Tunable parameters: names, ranges, and validated get/set, for the control socket.

Each tunable is registered once with its range (or choices) and the functions
that read and apply it; ``set`` validates before anything changes, so a bad
value is refused with a message naming the parameter, the value and the range.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from typing import Any

Value = float | int | str | bool


@dataclass(frozen=True, slots=True)
class Tunable:
    name: str
    doc: str
    get: Callable[[], Value]
    apply: Callable[[Any], None]
    kind: type = float
    low: float | None = None
    high: float | None = None
    choices: tuple[str, ...] = ()
    unit: str = ""

    def describe(self) -> str:
        if self.choices:
            return "one of " + ", ".join(self.choices)
        if self.kind is bool:
            return "true or false"
        kind = "an integer" if self.kind is int else "a number"
        return f"{kind} in [{self.low}, {self.high}]" + (f" {self.unit}" if self.unit else "")

    def validate(self, value: Any) -> Value:
        """The value converted to the parameter's type; ValueError names what was wrong."""
        bad = ValueError(f"{self.name}: got {value!r}, expected {self.describe()}")
        if self.choices:
            if not isinstance(value, str) or value not in self.choices:
                raise bad
            return value
        if self.kind is bool:
            if not isinstance(value, bool):
                raise bad
            return value
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise bad
        if self.kind is int and (not float(value).is_integer()):
            raise bad
        v: float | int = int(value) if self.kind is int else float(value)
        if not math.isfinite(v):
            raise bad
        if (self.low is not None and v < self.low) or (self.high is not None and v > self.high):
            raise bad
        return v


class ParamRegistry:
    def __init__(self) -> None:
        self._items: dict[str, Tunable] = {}

    def register(self, tunable: Tunable) -> None:
        if tunable.name in self._items:
            raise KeyError(f"tunable {tunable.name!r} registered twice")
        self._items[tunable.name] = tunable

    def __iter__(self) -> Iterator[Tunable]:
        return iter(self._items.values())

    def __contains__(self, name: object) -> bool:
        return name in self._items

    def names(self) -> list[str]:
        return sorted(self._items)

    def get(self, name: str) -> Value:
        return self._lookup(name).get()

    def values(self) -> dict[str, Value]:
        return {name: self._items[name].get() for name in self.names()}

    def set(self, name: str, value: Any) -> Value:
        """Validate and apply; raises ValueError (unknown name or bad value) before any change."""
        tunable = self._lookup(name)
        v = tunable.validate(value)
        tunable.apply(v)
        return tunable.get()

    def _lookup(self, name: str) -> Tunable:
        try:
            return self._items[name]
        except KeyError:
            raise ValueError(
                f"{name}: no such parameter (known: {', '.join(self.names()) or 'none'})"
            ) from None
