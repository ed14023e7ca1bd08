"""Per-joint limits: the one place every command is checked against."""

from __future__ import annotations

from dataclasses import dataclass

from orion_daemon.config.schema import Invalid, check_positive


@dataclass(frozen=True, slots=True)
class JointLimit:
    """Limits of one joint, in rad, rad/s, rad/s², rad/s³."""

    name: str
    min: float
    max: float
    velocity: float
    acceleration: float
    jerk: float

    def check(self) -> None:
        if not self.min < self.max:
            raise Invalid("max", self.max, f"a value greater than min ({self.min})")
        check_positive("velocity", self.velocity, "a velocity limit > 0 rad/s")
        check_positive("acceleration", self.acceleration, "an acceleration limit > 0 rad/s²")
        check_positive("jerk", self.jerk, "a jerk limit > 0 rad/s³")

    def clamp(self, q: float) -> float:
        return min(max(q, self.min), self.max)
