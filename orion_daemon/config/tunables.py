"""The tunable parameters: one table, one range each, for the config loader and the socket.

Each :class:`TunableSpec` names a field of a configuration section
(``predictor``, ``predictor.paper``, ``predictor.kalman``, ``compensation``)
and the range or choices it may take. The config loader checks every listed
field against its range (the section's ``check()`` calls :func:`check_section`),
and the daemon's control socket offers exactly these fields under ``name``
for ``orionctl param get/set``, with the same range; a value the file could not
hold can therefore not be set live either, and vice versa.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

from orion_daemon.config.schema import Invalid

Value = float | int | str | bool


@dataclass(frozen=True, slots=True)
class TunableSpec:
    """One tunable: where it lives in the configuration and what it may be."""

    name: str  # on the control socket
    section: str  # "predictor", "predictor.paper", "predictor.kalman", "compensation"
    field: str  # the section's dataclass field
    doc: str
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
        """``value`` converted to the tunable's type; ValueError names what was wrong."""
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
        if self.kind is int and not float(value).is_integer():
            raise bad
        v: float | int = int(value) if self.kind is int else float(value)
        if not math.isfinite(v):
            raise bad
        if (self.low is not None and v < self.low) or (self.high is not None and v > self.high):
            raise bad
        return v


TUNABLES: tuple[TunableSpec, ...] = (
    TunableSpec("predictor", "predictor", "kind", "vehicle-motion predictor",
                kind=str, choices=("paper", "kalman")),
    TunableSpec("mu", "predictor.paper", "mu", "paper predictor: velocity term weight μ",
                low=0.0, high=5.0),
    TunableSpec("lam", "predictor.paper", "lam", "paper predictor: acceleration term weight λ",
                low=-5.0, high=5.0),
    TunableSpec("paper_horizon_s", "predictor.paper", "horizon_s",
                "paper predictor: prediction horizon Δt", low=0.0, high=3.0, unit="s"),
    TunableSpec("kalman_horizon_s", "predictor.kalman", "horizon_s",
                "kalman predictor: prediction horizon", low=0.0, high=3.0, unit="s"),
    TunableSpec("kalman_latency_s", "predictor.kalman", "latency_s",
                "kalman predictor: command latency", low=0.0, high=1.0, unit="s"),
    TunableSpec("fade_s", "compensation", "fade_s",
                "compensation fade time on navigation loss/return", low=0.05, high=10.0,
                unit="s"),
    TunableSpec("return_tolerance_rad", "compensation", "return_tolerance_rad",
                "compensated->bypass hand-over tolerance", low=1e-4, high=0.05, unit="rad"),
    TunableSpec("feedforward", "compensation", "feedforward",
                "velocity/acceleration feed-forward through J⁺", kind=bool),
    TunableSpec("proportional_gain", "compensation", "proportional_gain",
                "output stage: joint speed per angle delta (proportional output)",
                low=0.1, high=20.0, unit="1/s"),
    TunableSpec("ik_rate_bound", "compensation", "ik_rate_bound",
                "IK step bound, in compensation cycles at the joint velocity limits (0: off)",
                low=0.0, high=10.0),
)  # fmt: skip


def check_section(section: str, obj: object) -> None:
    """Every tunable field of ``obj`` (the ``section`` dataclass) within its range.

    Raises :class:`Invalid` with the field's key, so the loader names
    ``predictor.paper.mu`` and the range, as for any other rule.
    """
    for spec in TUNABLES:
        if spec.section != section:
            continue
        value = getattr(obj, spec.field)
        try:
            spec.validate(value)
        except ValueError:
            raise Invalid(spec.field, value, spec.describe()) from None
