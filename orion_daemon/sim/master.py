"""The simulated operator at the replica master arm.

The Orion 7P "P" variant is driven by a joint-space replica: the operator's
master-arm joint angles *are* the command. :class:`MasterArm` plays one of:

* a held pose (``q0``), the usual case while compensation keeps the tool still;
* a scripted path: waypoints ``(t, q)`` interpolated linearly or smoothly
  (smoothstep between waypoints: zero velocity at each waypoint, continuous
  velocity, like an operator moving from pose to pose);
* small sinusoids on chosen joints added on top (a hand that is not quite
  still).

Switches (the "compensate" request and the deadman) follow an optional
schedule of events. All of it is a pure function of ``t``.
"""

from __future__ import annotations

import bisect
import math
from dataclasses import dataclass
from typing import Literal

from orion_daemon.config.schema import Invalid, check_positive, check_range

JointVector = tuple[float, ...]


@dataclass(frozen=True, slots=True)
class Waypoint:
    t_s: float
    q: tuple[float, ...]
    jaw: float | None = None  # None: keep the previous jaw value

    def check(self) -> None:
        check_range("t_s", self.t_s, 0.0, math.inf, "s")


@dataclass(frozen=True, slots=True)
class JointSine:
    """``amplitude_rad · sin(2π t / period_s + phase_rad)`` added to one joint."""

    joint: int
    amplitude_rad: float
    period_s: float
    phase_rad: float = 0.0

    def check(self) -> None:
        if not 0 <= self.joint < 16:
            raise Invalid("joint", self.joint, "a joint index ≥ 0")
        check_range("amplitude_rad", self.amplitude_rad, 0.0, 1.0, "rad")
        check_positive("period_s", self.period_s, "a period > 0 s")


@dataclass(frozen=True, slots=True)
class SwitchEvent:
    """At ``t_s`` the operator sets the switches named here (None: unchanged)."""

    t_s: float
    comp: bool | None = None
    deadman: bool | None = None

    def check(self) -> None:
        check_range("t_s", self.t_s, 0.0, math.inf, "s")


@dataclass(frozen=True, slots=True)
class MasterParams:
    q0: tuple[float, ...]
    jaw: float = 0.05
    waypoints: tuple[Waypoint, ...] = ()
    interpolation: Literal["linear", "smooth"] = "smooth"
    sines: tuple[JointSine, ...] = ()
    comp: bool = False  # switch states before the first event
    deadman: bool = True
    switches: tuple[SwitchEvent, ...] = ()

    def check(self) -> None:
        if not self.q0:
            raise Invalid("q0", self.q0, "a joint vector")
        n = len(self.q0)
        last = -math.inf
        for i, w in enumerate(self.waypoints):
            if len(w.q) != n:
                raise Invalid(f"waypoints[{i}].q", w.q, f"{n} joint values (like q0)")
            if not w.t_s > last:
                raise Invalid(f"waypoints[{i}].t_s", w.t_s, f"a time after {last} s")
            last = w.t_s
        for i, s in enumerate(self.sines):
            if s.joint >= n:
                raise Invalid(f"sines[{i}].joint", s.joint, f"a joint index 0..{n - 1}")
        last = -math.inf
        for i, e in enumerate(self.switches):
            if not e.t_s >= last:
                raise Invalid(f"switches[{i}].t_s", e.t_s, f"a time ≥ {last} s")
            last = e.t_s


def _smoothstep(s: float) -> float:
    return s * s * (3.0 - 2.0 * s)


class MasterArm:
    """``q(t)``, ``jaw(t)``, ``comp_request(t)``, ``deadman(t)``; see the module docstring.

    Before the first waypoint the arm sits at ``q0`` and moves to the first
    waypoint over the interval ``[0, t_first]``; after the last it holds.
    """

    def __init__(self, params: MasterParams) -> None:
        self.params = params
        times: list[float] = []
        knots_q: list[JointVector] = []
        knots_jaw: list[float] = []
        jaw = params.jaw
        for w in params.waypoints:
            if not times and w.t_s > 0:  # start from q0 at t = 0
                times.append(0.0)
                knots_q.append(params.q0)
                knots_jaw.append(jaw)
            jaw = jaw if w.jaw is None else w.jaw
            times.append(w.t_s)
            knots_q.append(w.q)
            knots_jaw.append(jaw)
        self._times = times
        self._q = knots_q
        self._jaw = knots_jaw
        self._smooth = params.interpolation == "smooth"
        self._switch_t = [e.t_s for e in params.switches]

    def _segment(self, t: float) -> tuple[int, float] | None:
        """(index of the segment's first knot, blend 0..1), or None with no path."""
        times = self._times
        if not times:
            return None
        if t <= times[0]:
            return 0, 0.0
        if t >= times[-1]:
            return len(times) - 1, 0.0
        i = bisect.bisect_right(times, t) - 1
        s = (t - times[i]) / (times[i + 1] - times[i])
        return i, _smoothstep(s) if self._smooth else s

    def q(self, t: float) -> JointVector:
        seg = self._segment(t)
        if seg is None:
            q = list(self.params.q0)
        else:
            i, s = seg
            a = self._q[i]
            if s == 0.0:
                q = list(a)
            else:
                b = self._q[i + 1]
                q = [x + s * (y - x) for x, y in zip(a, b, strict=True)]
        for sine in self.params.sines:
            q[sine.joint] += sine.amplitude_rad * math.sin(
                2.0 * math.pi * t / sine.period_s + sine.phase_rad
            )
        return tuple(q)

    def jaw(self, t: float) -> float:
        seg = self._segment(t)
        if seg is None:
            return self.params.jaw
        i, s = seg
        if s == 0.0:
            return self._jaw[i]
        return self._jaw[i] + s * (self._jaw[i + 1] - self._jaw[i])

    def _switch_state(self, t: float) -> tuple[bool, bool]:
        comp, deadman = self.params.comp, self.params.deadman
        n = bisect.bisect_right(self._switch_t, t)
        for e in self.params.switches[:n]:
            comp = comp if e.comp is None else e.comp
            deadman = deadman if e.deadman is None else e.deadman
        return comp, deadman

    def comp_request(self, t: float) -> bool:
        """The operator's "compensate" switch at ``t``."""
        return self._switch_state(t)[0]

    def deadman(self, t: float) -> bool:
        return self._switch_state(t)[1]


def engage_time(master: MasterArm, duration_s: float) -> float | None:
    """When the scenario's operator first asks for compensation (None: never, in time)."""
    p = master.params
    if p.comp:
        return 0.0
    for event in p.switches:
        if event.comp and event.t_s <= duration_s:
            return event.t_s
    return None
