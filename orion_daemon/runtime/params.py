"""Tunable parameters on the control socket: the config's table, bound to a running daemon.

Each tunable is a :class:`~orion_daemon.config.tunables.TunableSpec` (name,
range or choices, the configuration field it is) plus the functions that read
and apply it in the running daemon; ``set`` validates before anything changes,
so a bad value is refused with a message naming the parameter, the value and
the range, the same range the config loader enforces.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from typing import Any

from orion_daemon.config.tunables import TUNABLES, TunableSpec, Value
from orion_daemon.core.modes import Mode
from orion_daemon.motion.controller import Controller


@dataclass(frozen=True, slots=True)
class Tunable:
    spec: TunableSpec
    get: Callable[[], Value]
    apply: Callable[[Any], None]

    @property
    def name(self) -> str:
        return self.spec.name

    @property
    def doc(self) -> str:
        return self.spec.doc

    @property
    def kind(self) -> type:
        return self.spec.kind

    @property
    def low(self) -> float | None:
        return self.spec.low

    @property
    def high(self) -> float | None:
        return self.spec.high

    @property
    def choices(self) -> tuple[str, ...]:
        return self.spec.choices

    @property
    def unit(self) -> str:
        return self.spec.unit

    def describe(self) -> str:
        return self.spec.describe()

    def validate(self, value: Any) -> Value:
        return self.spec.validate(value)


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


def register_tunables(registry: ParamRegistry, ctl: Controller, mode: Callable[[], Mode]) -> None:
    """Every tunable of the config's table, read from and applied to the live sections.

    A change is applied by replacing the section with ``dataclasses.replace``
    and running its ``check()``, the same validation the config file gets. A
    predictor change builds a new predictor, so it is refused while
    compensating (``mode``: the daemon's current mode).
    """
    sections: dict[str, Callable[[], object]] = {
        "predictor": lambda: ctl.predictor_cfg,
        "predictor.paper": lambda: ctl.predictor_cfg.paper,
        "predictor.kalman": lambda: ctl.predictor_cfg.kalman,
        "compensation": lambda: ctl.params,
    }

    def get(spec: TunableSpec) -> Callable[[], Any]:
        section = sections[spec.section]
        return lambda: getattr(section(), spec.field)

    def apply(spec: TunableSpec) -> Callable[[Any], None]:
        def set_value(value: Any) -> None:
            changes = {spec.field: value}
            if spec.section == "compensation":
                params = dataclasses.replace(ctl.params, **changes)
                params.check()
                ctl.params = params
            elif spec.section == "predictor.paper":
                ctl.set_paper_params(**changes)
            elif mode() == Mode.COMPENSATED:
                raise ValueError(
                    f"{spec.name}: cannot change while compensating (a new predictor "
                    "needs warm-up; bypass first)"
                )
            elif spec.section == "predictor.kalman":
                kalman = dataclasses.replace(ctl.predictor_cfg.kalman, **changes)
                kalman.check()
                ctl.set_predictor(dataclasses.replace(ctl.predictor_cfg, kalman=kalman))
            else:
                cfg = dataclasses.replace(ctl.predictor_cfg, **{spec.field: value})
                cfg.check()
                ctl.set_predictor(cfg)

        return set_value

    for spec in TUNABLES:
        registry.register(Tunable(spec, get(spec), apply(spec)))
