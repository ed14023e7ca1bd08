"""Per-joint stopping math for the trajectory stage: how far a joint needs to stop,
and how to cut a target so that it still can.

Pure functions of one joint's limits and the tick (no planner state), so that
:mod:`orion_daemon.motion.trajectory` keeps only the planning itself; the
invariant they serve is the one that module states: *the current state can
always be brought to rest inside the position limits*.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from ruckig import (
    Bound,
    ControlInterface,
    InputParameter,
    Result,
    Ruckig,
    RuckigError,
    Trajectory,
)

from orion_daemon.config.limits import JointLimit

#: Absolute slack, rad, on position limits (ruckig's extrema are floating-point).
POSITION_TOLERANCE = 1e-9

OK_RESULTS = (Result.Working, Result.Finished)


def stopping_distance(v: float, a_max: float, j_max: float) -> float:
    """Shortest jerk-limited distance to rest from speed ``|v|`` at zero acceleration."""
    v = abs(v)
    if v * j_max <= a_max * a_max:
        # Triangular acceleration profile: two jerk phases of sqrt(v/j) each.
        return v * math.sqrt(v / j_max)
    return v * v / (2.0 * a_max) + v * a_max / (2.0 * j_max)


def max_stoppable_speed(distance: float, a_max: float, j_max: float, dt: float) -> float:
    """Largest speed v with ``v·dt + stopping_distance(v) <= distance`` (0 if distance <= 0)."""
    if distance <= 0.0:
        return 0.0
    lo, hi = 0.0, 1.0
    while hi * dt + stopping_distance(hi, a_max, j_max) <= distance:
        hi *= 2.0
    for _ in range(60):
        mid = 0.5 * (lo + hi)
        if mid * dt + stopping_distance(mid, a_max, j_max) <= distance:
            lo = mid
        else:
            hi = mid
    return lo


def worst_stop_reach(vmax: float, amax: float, jmax: float, dt: float) -> float:
    """Upper bound of the drift-then-stop distance of any in-limit target state."""
    v_peak = vmax + amax * dt + amax * amax / (2.0 * jmax)
    drift = vmax * dt + amax * dt * dt / 2.0
    return drift + v_peak * amax / jmax + stopping_distance(v_peak, amax, jmax)


def cap_stoppable_speed(v: float, room: float, amax: float, jmax: float, dt: float) -> float:
    """``v`` cut so that one tick at it, then the shortest stop, stays within ``room``."""
    if abs(v) * dt + stopping_distance(v, amax, jmax) > room:
        cap = max_stoppable_speed(room, amax, jmax, dt)
        if abs(v) > cap:
            v = math.copysign(cap, v)
    return v


@dataclass(frozen=True, slots=True)
class JointBounds:
    """One joint's limits, with the distances derived from them once for its tick."""

    lo: float
    hi: float
    vmax: float
    amax: float
    jmax: float
    dt: float
    #: Beyond this distance from both limits no target motion within the limits
    #: needs the (per-tick, pure-Python) stoppability checks.
    far: float
    #: Below this target speed no target acceleration within ±a_max needs cutting.
    v_easy: float

    @classmethod
    def of(cls, lim: JointLimit, dt: float) -> JointBounds:
        return cls(
            lo=lim.min,
            hi=lim.max,
            vmax=lim.velocity,
            amax=lim.acceleration,
            jmax=lim.jerk,
            dt=dt,
            far=worst_stop_reach(lim.velocity, lim.acceleration, lim.jerk, dt),
            v_easy=lim.velocity
            - lim.acceleration * dt
            - lim.acceleration * lim.acceleration / (2.0 * lim.jerk),
        )

    def clamp_state(self, q: float, v: float, a: float) -> tuple[float, float, float]:
        """(q, v, a) cut into the box, and a dropped where it would overshoot v_max."""
        q = min(max(q, self.lo), self.hi)
        v = min(max(v, -self.vmax), self.vmax)
        a = min(max(a, -self.amax), self.amax)
        # Velocity reached if acceleration is ramped to zero right away.
        v_peak = v + a * abs(a) / (2.0 * self.jmax)
        if abs(v_peak) > self.vmax:
            a = 0.0
        return q, v, a

    def cut_to_stop(self, q: float, v: float) -> float:
        """``v`` cut to a speed that, at zero acceleration, stops inside the limits now."""
        room = self.hi - q if v > 0 else q - self.lo
        cap = max_stoppable_speed(room, self.amax, self.jmax, 0.0)
        return math.copysign(min(abs(v), cap), v)

    def near(self, q: float) -> bool:
        """Is ``q`` within reach of a limit (where the stoppability checks matter)?"""
        return self.hi - q <= self.far or q - self.lo <= self.far

    def cap_speed(self, q: float, v: float) -> float:
        """``v`` cut to what can still stop inside the limit it moves towards."""
        room = self.hi - q if v > 0.0 else q - self.lo
        return cap_stoppable_speed(v, room, self.amax, self.jmax, self.dt)

    def shape_target_motion(self, q: float, v: float, a: float) -> tuple[float, float]:
        """Cut a target velocity/acceleration to a state the limits can hold.

        A plan shorter than a tick is sampled past its end, where ruckig
        extrapolates the target state at constant acceleration; the target is
        therefore cut so that even one tick of that extrapolation ends in a
        state that respects the velocity limit and can still stop inside the
        position limits.
        """
        vmax, amax, jmax = self.vmax, self.amax, self.jmax
        far = self.far
        if abs(v) <= self.v_easy and abs(a) <= amax and self.hi - q > far and q - self.lo > far:
            return v, a  # the common case: nothing below can cut anything
        dt = self.dt
        v = min(max(v, -vmax), vmax)
        if a != 0.0:
            a = min(max(a, -amax), amax)
            # Velocity headroom in the direction a pushes; after up to dt of
            # constant a, ramping a to zero must stay within v_max:
            # |a|·dt + a²/(2j) <= headroom.
            along = v if a > 0.0 else -v
            headroom = vmax - along
            a_cap = jmax * (-dt + math.sqrt(dt * dt + 2.0 * max(headroom, 0.0) / jmax))
            # And the state must be reachable: ramping a up from zero started
            # from v ∓ a²/(2j), which must have been within v_max too.
            a_cap = min(a_cap, math.sqrt(2.0 * jmax * max(vmax + along, 0.0)))
            if abs(a) > a_cap:
                a = math.copysign(a_cap, a)
            if self.hi - q > far and q - self.lo > far:
                return v, a
            if not self.target_stoppable(q, v, a):
                a = 0.0  # only tracking smoothness is lost; the velocity check follows
        if v != 0.0:
            v = self.cap_speed(q, v)
        return v, a

    def target_stoppable(self, q: float, v: float, a: float) -> bool:
        """Conservative: can (q, v, a), extrapolated for up to dt, still stop inside?"""
        dt = self.dt
        amax, jmax = self.amax, self.jmax
        for direction, room in ((1.0, self.hi - q), (-1.0, q - self.lo)):
            u = direction * v  # outward velocity
            b = direction * a  # outward acceleration
            if u <= 0.0 and b <= 0.0:
                continue
            drift = max(u, 0.0) * dt + max(b, 0.0) * dt * dt / 2.0
            u_after = max(u, 0.0) + max(b, 0.0) * dt
            # Ramp a to zero (≤ |a|/j s at ≤ v_peak), then the a = 0 stop.
            v_peak = u_after + max(b, 0.0) ** 2 / (2.0 * jmax)
            brake = v_peak * abs(a) / jmax + stopping_distance(v_peak, amax, jmax)
            if drift + brake > room:
                return False
        return True

    def brake_leaves(self, q: float, v: float, a: float) -> bool:
        """Would this joint's own shortest stop from (q, v, a) leave its limits?"""
        one = InputParameter(1)
        one.control_interface = ControlInterface.Velocity
        one.current_position, one.current_velocity, one.current_acceleration = [q], [v], [a]
        one.target_velocity, one.target_acceleration = [0.0], [0.0]
        one.max_velocity, one.max_acceleration, one.max_jerk = [self.vmax], [self.amax], [self.jmax]
        trajectory = Trajectory(1)
        try:
            result = Ruckig(1).calculate(one, trajectory)
        except RuckigError:
            return True
        if result not in OK_RESULTS:
            return True
        return self.leaves(trajectory.position_extrema[0])

    def leaves(self, extremum: Bound) -> bool:
        """Does a planned trajectory's position extremum leave the limits?"""
        return bool(
            extremum.min < self.lo - POSITION_TOLERANCE
            or extremum.max > self.hi + POSITION_TOLERANCE
        )


def ruckig_error_name(exc: RuckigError) -> str:
    """Name a raised ruckig error like the Result its non-throwing build returns."""
    text = str(exc)
    if "error in step 1" in text:
        return str(Result.ErrorExecutionTimeCalculation.name)
    if "error in step 2" in text:
        return str(Result.ErrorSynchronizationCalculation.name)
    if "valid number" in text or "exceeds" in text or "should be" in text:
        return str(Result.ErrorInvalidInput.name)
    return str(Result.Error.name)
