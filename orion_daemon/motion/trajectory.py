"""Jerk-limited joint trajectory stage: every command the arm gets comes out of here.

One :class:`JointTrajectory` runs ruckig's online generator once per output
tick towards the latest joint target (optionally with target velocity and
acceleration, for feed-forward). Whatever the targets — far outside the
limits, NaN, jumping every tick — each output ``(q, v, a)`` stays inside the
per-joint position, velocity and acceleration limits, and
``(a_k − a_{k−1}) / dt`` stays inside the jerk limit.

Joints are time-synchronised (``Synchronization.Time``) by default: they
arrive together, so the joint-space path stays a coordinated one instead of one
joint finishing early while the others go on. The price: a joint whose target
runs away at its full speed slows every other joint down with it
(``synchronized=False`` plans each joint on its own).

:meth:`JointTrajectory.step_velocity` is the velocity interface for a speed
controller above this stage (the seed paper's "joint speed proportional to the
angle delta"): the same limits and the same stop-inside invariant.

How the limits are kept:

* velocity, acceleration, jerk: ruckig's trajectories respect them from any
  state that respects them, and every state we start from is one of our own
  previous outputs (or a :meth:`JointTrajectory.reset` state made consistent).
  Sampling a continuous trajectory cannot break them, and each new plan starts
  exactly at the last sample, so switching plans does not either.
* position: the community ruckig build ignores ``min_position`` /
  ``max_position`` (checked with ruckig 0.19: a plan that crosses them still
  returns ``Working``), so this module keeps them itself with one invariant —
  *the current state can always be brought to rest inside the limits*.
  Targets are clamped into the limits; target velocity and acceleration are
  cut to what can still be stopped before the limit, with one tick's margin
  for ruckig's extrapolation past the end of a plan shorter than a tick; a
  plan whose position extrema leave the limits is refused (then the same
  target at rest is tried, then joints planned one by one) and if nothing fits
  the arm brakes: a time-optimal velocity-interface stop with
  ``Synchronization.No``, so each joint stops in its shortest distance. Output
  positions are never clamped: that would be a velocity step.
* a stale target with non-zero target velocity would make ruckig coast on at
  that velocity forever once the plan is finished; a target that has been
  reached is therefore re-planned to rest at its position.

Every ruckig result is checked on every tick; errors (raised or returned) end
in the brake, never in a garbage output.

Numeric tolerance: outputs meet the limits to within ``POSITION_TOLERANCE``
rad and a relative ``RELATIVE_TOLERANCE`` on velocity, acceleration and jerk
(floating-point noise of ruckig's profiles).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

from ruckig import (
    ControlInterface,
    InputParameter,
    OutputParameter,
    Result,
    Ruckig,
    RuckigError,
    Synchronization,
    Trajectory,
)

from orion_daemon.config.limits import JointLimit
from orion_daemon.core.records import JointVector

#: Absolute slack, rad, on position limits (ruckig's extrema are floating-point).
POSITION_TOLERANCE = 1e-9
#: Relative slack on velocity, acceleration and jerk limits.
RELATIVE_TOLERANCE = 1e-6

# Result names beyond ruckig's own ("Working", "Finished", "Error…").
FEED_FORWARD_DROPPED = "FeedForwardDropped"  # plan with target velocity refused; went to rest
POSITION_LIMIT_BRAKE = "PositionLimitBrake"  # no plan stayed inside the position limits
UNSYNCHRONIZED = "Unsynchronized"  # synchronised plan failed; joints planned one by one
REJECTED_TARGET = "RejectedTarget"  # NaN/inf target: braking
STOPPING = "Stopping"  # planned stop under way
STOPPED = "Stopped"  # planned stop finished: at rest
HOLD = "Hold"  # even the brake failed: state held unchanged (should not happen)

_OK_RESULTS = (Result.Working, Result.Finished)
_FLUSH = 1e-15  # |target v or a| below this is taken as zero


@dataclass(frozen=True, slots=True)
class TrajectoryStep:
    """One output tick.

    ``ok`` is False only when a target was unusable or ruckig reported an
    error; the output is limit-respecting either way. ``result`` names what
    produced the output (a ruckig result name or one of this module's names).
    ``clamped`` says a target position or velocity was cut to the limits.
    """

    q: JointVector
    v: JointVector
    a: JointVector
    ok: bool
    result: str
    clamped: bool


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


def _worst_stop_reach(vmax: float, amax: float, jmax: float, dt: float) -> float:
    """Upper bound of the drift-then-stop distance of any in-limit target state."""
    v_peak = vmax + amax * dt + amax * amax / (2.0 * jmax)
    drift = vmax * dt + amax * dt * dt / 2.0
    return drift + v_peak * amax / jmax + stopping_distance(v_peak, amax, jmax)


class JointTrajectory:
    """Online jerk-limited trajectory at a fixed tick ``dt``; no clock reads.

    Call :meth:`reset` with the arm's state first, then :meth:`step` (track a
    target) or :meth:`step_stop` (planned stop) once per tick.
    """

    def __init__(
        self, limits: Sequence[JointLimit], dt: float, *, synchronized: bool = True
    ) -> None:
        if not limits:
            raise ValueError("at least one joint limit is needed")
        if not (math.isfinite(dt) and dt > 0.0):
            raise ValueError(f"dt: got {dt!r}, expected a tick > 0 s")
        for limit in limits:
            limit.check()
        self._limits = tuple(limits)
        self._n = n = len(limits)
        self._dt = dt
        self._lo = [lim.min for lim in limits]
        self._hi = [lim.max for lim in limits]
        self._vmax = [lim.velocity for lim in limits]
        self._amax = [lim.acceleration for lim in limits]
        self._jmax = [lim.jerk for lim in limits]
        self._zeros = [0.0] * n
        # Beyond this distance from both limits no target motion within the
        # limits needs the (per-tick, pure-Python) stoppability checks.
        self._far = [
            _worst_stop_reach(lim.velocity, lim.acceleration, lim.jerk, dt) for lim in limits
        ]
        # Below this target speed no target acceleration within ±a_max needs cutting.
        self._v_easy = [
            lim.velocity
            - lim.acceleration * dt
            - lim.acceleration * lim.acceleration / (2.0 * lim.jerk)
            for lim in limits
        ]

        self._otg = Ruckig(n, dt)
        self._inp = InputParameter(n)
        self._out = OutputParameter(n)
        self._configure(self._inp)
        self._sync = Synchronization.Time if synchronized else Synchronization.No
        self._inp.synchronization = self._sync

        self._brake_otg = Ruckig(n, dt)
        self._brake_inp = InputParameter(n)
        self._brake_out = OutputParameter(n)
        self._configure(self._brake_inp)
        self._brake_inp.control_interface = ControlInterface.Velocity
        # Each joint stops in its own shortest distance; synchronising would
        # stretch some stops and could carry them past a position limit.
        self._brake_inp.synchronization = Synchronization.No
        self._brake_inp.target_velocity = self._zeros
        self._brake_inp.target_acceleration = self._zeros

        self._vel_otg = Ruckig(n, dt)
        self._vel_inp = InputParameter(n)
        self._vel_out = OutputParameter(n)
        self._configure(self._vel_inp)
        self._vel_inp.control_interface = ControlInterface.Velocity
        self._vel_inp.synchronization = Synchronization.No
        self._vel_inp.target_acceleration = self._zeros

        self._q: list[float] = []
        self._v: list[float] = []
        self._a: list[float] = []
        self._initialised = False
        # Caller target (clamped) whose plan has finished: repeated, it means rest.
        self._reached: tuple[tuple[float, ...], ...] | None = None

    def _configure(self, inp: InputParameter) -> None:
        inp.max_velocity = self._vmax
        inp.max_acceleration = self._amax
        inp.max_jerk = self._jmax

    # --- state --------------------------------------------------------------

    @property
    def dt(self) -> float:
        return self._dt

    @property
    def limits(self) -> tuple[JointLimit, ...]:
        return self._limits

    @property
    def state(self) -> tuple[JointVector, JointVector, JointVector]:
        """The last output ``(q, v, a)``."""
        self._require_initialised()
        return tuple(self._q), tuple(self._v), tuple(self._a)

    @property
    def at_rest(self) -> bool:
        self._require_initialised()
        return all(v == 0.0 for v in self._v) and all(a == 0.0 for a in self._a)

    def _require_initialised(self) -> None:
        if not self._initialised:
            raise RuntimeError("JointTrajectory.reset() must be called first")

    def reset(
        self,
        q: Sequence[float],
        v: Sequence[float] | None = None,
        a: Sequence[float] | None = None,
    ) -> bool:
        """Set the current state (arm feedback, or the last command sent).

        A state the limits cannot hold — outside the position box, or moving so
        that it can no longer stop inside it, or with more acceleration than
        the velocity limit leaves room for — is made consistent: positions are
        clamped into the limits and the offending joint's velocity and
        acceleration are cut. Returns True if anything was changed.
        """
        n = self._n
        v = self._zeros if v is None else v
        a = self._zeros if a is None else a
        if not (len(q) == len(v) == len(a) == n):
            raise ValueError(f"reset needs {n} values per vector")
        values = [float(x) for x in (*q, *v, *a)]
        if not all(math.isfinite(x) for x in values):
            raise ValueError(f"reset state must be finite, got q={q!r} v={v!r} a={a!r}")
        qs, vs, accs = values[:n], values[n : 2 * n], values[2 * n :]
        adjusted = False
        for i in range(n):
            lo, hi = self._lo[i], self._hi[i]
            vmax, amax, jmax = self._vmax[i], self._amax[i], self._jmax[i]
            qi = min(max(qs[i], lo), hi)
            vi = min(max(vs[i], -vmax), vmax)
            ai = min(max(accs[i], -amax), amax)
            # Velocity reached if acceleration is ramped to zero right away.
            v_peak = vi + ai * abs(ai) / (2.0 * jmax)
            if abs(v_peak) > vmax:
                ai = 0.0
            if (qi, vi, ai) != (qs[i], vs[i], accs[i]):
                adjusted = True
            qs[i], vs[i], accs[i] = qi, vi, ai
        self._q, self._v, self._a = qs, vs, accs
        if not self._brake_stays_inside():
            # Cut the joints whose stop would leave the box to a speed that can
            # still stop, with no acceleration (a re-initialisation, not a tick).
            for i in range(n):
                if self._single_brake_leaves(i):
                    room = self._hi[i] - self._q[i] if self._v[i] > 0 else self._q[i] - self._lo[i]
                    cap = max_stoppable_speed(room, self._amax[i], self._jmax[i], 0.0)
                    self._v[i] = math.copysign(min(abs(self._v[i]), cap), self._v[i])
                    self._a[i] = 0.0
                    adjusted = True
        self._initialised = True
        self._reached = None
        return adjusted

    def _single_brake_leaves(self, i: int) -> bool:
        """Would joint i's own shortest stop leave its limits?"""
        q, v, a = self._q[i], self._v[i], self._a[i]
        vmax, amax, jmax = self._vmax[i], self._amax[i], self._jmax[i]
        one = InputParameter(1)
        one.control_interface = ControlInterface.Velocity
        one.current_position, one.current_velocity, one.current_acceleration = [q], [v], [a]
        one.target_velocity, one.target_acceleration = [0.0], [0.0]
        one.max_velocity, one.max_acceleration, one.max_jerk = [vmax], [amax], [jmax]
        trajectory = Trajectory(1)
        try:
            result = Ruckig(1).calculate(one, trajectory)
        except RuckigError:
            return True
        if result not in _OK_RESULTS:
            return True
        extremum = trajectory.position_extrema[0]
        return bool(
            extremum.min < self._lo[i] - POSITION_TOLERANCE
            or extremum.max > self._hi[i] + POSITION_TOLERANCE
        )

    def _brake_stays_inside(self) -> bool:
        return not any(self._single_brake_leaves(i) for i in range(self._n))

    # --- ticks ----------------------------------------------------------------

    def step(
        self,
        target_q: Sequence[float],
        target_v: Sequence[float] | None = None,
        target_a: Sequence[float] | None = None,
    ) -> TrajectoryStep:
        """One tick towards ``target_q``, arriving with ``target_v`` and ``target_a``.

        Both default to zero (come to rest at the target). A moving target is
        followed much more smoothly with its acceleration given too: without it
        every re-plan aims to arrive with zero acceleration, and the output
        catches up in jerk-limited bursts (mm-level ripple on a slow sinusoid).
        """
        self._require_initialised()
        n = self._n
        if (
            len(target_q) != n
            or (target_v is not None and len(target_v) != n)
            or (target_a is not None and len(target_a) != n)
        ):
            raise ValueError(f"targets need {n} values")
        tq = [float(x) for x in target_q]
        tv = self._zeros if target_v is None else [float(x) for x in target_v]
        ta = self._zeros if target_a is None else [float(x) for x in target_a]
        if not all(map(math.isfinite, (*tq, *tv, *ta))):
            self._reached = None
            return self._brake(ok=False, result=REJECTED_TARGET, clamped=False)

        clamped = False
        if target_v is not None or target_a is not None:
            tv, ta = list(tv), list(ta)
        for i in range(n):
            lo, hi = self._lo[i], self._hi[i]
            if tq[i] < lo or tq[i] > hi:
                tq[i] = lo if tq[i] < lo else hi
                clamped = True
            if tv[i] != 0.0 or ta[i] != 0.0:
                # Sub-femto values are noise to us but have failed ruckig's
                # profile search (denormal target acceleration): flush them.
                if abs(tv[i]) < _FLUSH:
                    tv[i] = 0.0
                if abs(ta[i]) < _FLUSH:
                    ta[i] = 0.0
                vi, ai = self._shape_target_motion(i, tq[i], tv[i], ta[i])
                if (vi, ai) != (tv[i], ta[i]):
                    tv[i], ta[i] = vi, ai
                    clamped = True

        key = (tuple(tq), tuple(tv), tuple(ta))
        moving = any(tv) or any(ta)
        if self._reached == key and moving:
            # Reached already: coasting on at the target velocity is what a
            # stale command must never do. Come back to the target and rest.
            tv = ta = self._zeros
            moving = False

        result = self._plan(tq, tv, ta)
        name: str | None = None
        if not isinstance(result, Result) and moving:
            result = self._plan(tq, self._zeros, self._zeros)
            name = FEED_FORWARD_DROPPED
        if isinstance(result, str):
            # ruckig occasionally fails to synchronise a valid input; each joint
            # on its own time-optimal plan is still a safe way to the target.
            self._inp.synchronization = Synchronization.No
            result = self._plan(tq, self._zeros, self._zeros)
            self._inp.synchronization = self._sync
            name = UNSYNCHRONIZED
        if result is None:
            self._reached = None
            return self._brake(ok=True, result=POSITION_LIMIT_BRAKE, clamped=clamped)
        if isinstance(result, str):
            self._reached = None
            return self._brake(ok=False, result=result, clamped=clamped)

        out = self._out
        self._brake_otg.reset()  # its last plan is no longer where we are
        self._vel_otg.reset()
        self._q, self._v, self._a = (
            list(out.new_position),
            list(out.new_velocity),
            list(out.new_acceleration),
        )
        if result == Result.Finished:
            self._reached = key
        elif self._reached != key:
            self._reached = None
        return TrajectoryStep(
            tuple(self._q),
            tuple(self._v),
            tuple(self._a),
            True,
            name or result.name,
            clamped,
        )

    def _shape_target_motion(self, i: int, q: float, v: float, a: float) -> tuple[float, float]:
        """Cut joint i's target velocity/acceleration to a state the limits can hold.

        A plan shorter than a tick is sampled past its end, where ruckig
        extrapolates the target state at constant acceleration; the target is
        therefore cut so that even one tick of that extrapolation ends in a
        state that respects the velocity limit and can still stop inside the
        position limits.
        """
        vmax, amax, jmax = self._vmax[i], self._amax[i], self._jmax[i]
        far = self._far[i]
        if (
            abs(v) <= self._v_easy[i]
            and abs(a) <= amax
            and self._hi[i] - q > far
            and q - self._lo[i] > far
        ):
            return v, a  # the common case: nothing below can cut anything
        dt = self._dt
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
            if self._hi[i] - q > far and q - self._lo[i] > far:
                return v, a
            if not self._target_stoppable(i, q, v, a):
                a = 0.0  # only tracking smoothness is lost; the velocity check follows
        if v != 0.0:
            room = self._hi[i] - q if v > 0.0 else q - self._lo[i]
            if abs(v) * dt + stopping_distance(v, amax, jmax) > room:
                cap = max_stoppable_speed(room, amax, jmax, dt)
                if abs(v) > cap:
                    v = math.copysign(cap, v)
        return v, a

    def _target_stoppable(self, i: int, q: float, v: float, a: float) -> bool:
        """Conservative: can (q, v, a), extrapolated for up to dt, still stop inside?"""
        dt = self._dt
        amax, jmax = self._amax[i], self._jmax[i]
        for direction, room in ((1.0, self._hi[i] - q), (-1.0, q - self._lo[i])):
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

    def _plan(self, tq: list[float], tv: list[float], ta: list[float]) -> Result | str | None:
        """One ruckig tick from the current state.

        Returns the ruckig result if the plan is usable (output left in
        ``self._out``), None if it would leave the position limits, or the
        error name.
        """
        inp = self._inp
        inp.current_position = self._q
        inp.current_velocity = self._v
        inp.current_acceleration = self._a
        inp.target_position = tq
        inp.target_velocity = tv
        inp.target_acceleration = ta
        # ruckig skips re-planning when the input equals its last one and just
        # samples on; after a refused or failed call that trajectory is not the
        # one we follow (a throwing calculate may even have half-written it), so
        # every such call forgets its input and the next one plans afresh.
        try:
            result = self._otg.update(inp, self._out)
        except RuckigError as exc:
            self._otg.reset()
            return _error_name(exc)
        if result not in _OK_RESULTS:
            self._otg.reset()
            return str(result.name)
        for i, extremum in enumerate(self._out.trajectory.position_extrema):
            if (
                extremum.min < self._lo[i] - POSITION_TOLERANCE
                or extremum.max > self._hi[i] + POSITION_TOLERANCE
            ):
                self._otg.reset()
                return None
        return result

    def step_velocity(self, target_v: Sequence[float]) -> TrajectoryStep:
        """One tick of ruckig's velocity interface towards ``target_v``, every limit kept.

        For a speed controller above this stage (each joint commanded at a
        speed, e.g. proportional to its remaining angle). Each joint reaches
        its target speed on its own time-optimal, jerk-limited profile
        (unsynchronised: a speed target has no common arrival). The target
        speed is cut to the velocity limit and, near a position limit, to what
        can still stop inside it; a new state from which the joint's shortest
        stop would leave the limits is refused in favour of the brake. The
        invariant of :meth:`step` holds: the state can always stop inside.
        """
        self._require_initialised()
        n = self._n
        if len(target_v) != n:
            raise ValueError(f"targets need {n} values")
        tv = [float(x) for x in target_v]
        self._reached = None
        if not all(map(math.isfinite, tv)):
            return self._brake(ok=False, result=REJECTED_TARGET, clamped=False)
        clamped = False
        dt = self._dt
        near: list[int] = []
        for i in range(n):
            vmax = self._vmax[i]
            v = min(max(tv[i], -vmax), vmax)
            q = self._q[i]
            if self._hi[i] - q <= self._far[i] or q - self._lo[i] <= self._far[i]:
                near.append(i)
                if v != 0.0:
                    room = self._hi[i] - q if v > 0.0 else q - self._lo[i]
                    amax, jmax = self._amax[i], self._jmax[i]
                    if abs(v) * dt + stopping_distance(v, amax, jmax) > room:
                        cap = max_stoppable_speed(room, amax, jmax, dt)
                        if abs(v) > cap:
                            v = math.copysign(cap, v)
            if abs(v) < _FLUSH:
                v = 0.0
            if v != tv[i]:
                clamped = True
            tv[i] = v
        inp = self._vel_inp
        inp.current_position = self._q
        inp.current_velocity = self._v
        inp.current_acceleration = self._a
        inp.target_velocity = tv
        try:
            res = self._vel_otg.update(inp, self._vel_out)
        except RuckigError as exc:
            res = _error_name(exc)
        if isinstance(res, str) or res not in _OK_RESULTS:
            self._vel_otg.reset()
            name = res if isinstance(res, str) else str(res.name)
            return self._brake(ok=False, result=name, clamped=clamped)
        out = self._vel_out
        previous = self._q, self._v, self._a
        self._q = list(out.new_position)
        self._v = list(out.new_velocity)
        self._a = list(out.new_acceleration)
        if any(self._single_brake_leaves(i) for i in near):
            self._q, self._v, self._a = previous
            self._vel_otg.reset()
            return self._brake(ok=True, result=POSITION_LIMIT_BRAKE, clamped=clamped)
        self._otg.reset()  # the position tracker's last plan is no longer where we are
        self._brake_otg.reset()
        return TrajectoryStep(
            tuple(self._q), tuple(self._v), tuple(self._a), True, res.name, clamped
        )

    def step_stop(self) -> TrajectoryStep:
        """One tick of a planned, jerk-limited stop (ruckig's velocity interface)."""
        self._require_initialised()
        self._reached = None
        return self._brake(ok=True, result=None, clamped=False)

    def stop(self, max_ticks: int | None = None) -> list[TrajectoryStep]:
        """Run :meth:`step_stop` until at rest; returns every tick, for the caller to pace.

        ``max_ticks`` defaults to a bound well above the longest stop the
        limits allow.
        """
        self._require_initialised()
        if max_ticks is None:
            longest = max(
                v / a + 2.0 * a / j
                for v, a, j in zip(self._vmax, self._amax, self._jmax, strict=True)
            )
            max_ticks = math.ceil(4.0 * longest / self._dt) + 10
        steps: list[TrajectoryStep] = []
        for _ in range(max_ticks):
            step = self.step_stop()
            steps.append(step)
            if step.result != STOPPING:
                break
        return steps

    def _brake(self, *, ok: bool, result: str | None, clamped: bool) -> TrajectoryStep:
        self._otg.reset()  # this tick's output is not the tracker's
        self._vel_otg.reset()
        inp = self._brake_inp
        inp.current_position = self._q
        inp.current_velocity = self._v
        inp.current_acceleration = self._a
        try:
            res = self._brake_otg.update(inp, self._brake_out)
        except RuckigError as exc:
            res = _error_name(exc)
        if isinstance(res, str) or res not in _OK_RESULTS:
            self._brake_otg.reset()
            # Only a state the brake cannot handle lands here; holding it
            # unchanged keeps every limit (zero jerk) until the next tick.
            name = res if isinstance(res, str) else str(res.name)
            return TrajectoryStep(
                tuple(self._q), tuple(self._v), tuple(self._a), False, f"{HOLD}:{name}", clamped
            )
        out = self._brake_out
        self._q = list(out.new_position)
        self._v = list(out.new_velocity)
        self._a = list(out.new_acceleration)
        if result is None:
            result = STOPPED if res == Result.Finished else STOPPING
        if res == Result.Finished:
            # At rest exactly: no residue for the next plan to start from.
            self._v = list(self._zeros)
            self._a = list(self._zeros)
        return TrajectoryStep(tuple(self._q), tuple(self._v), tuple(self._a), ok, result, clamped)


def _error_name(exc: RuckigError) -> str:
    """Name a raised ruckig error like the Result its non-throwing build returns."""
    text = str(exc)
    if "error in step 1" in text:
        return str(Result.ErrorExecutionTimeCalculation.name)
    if "error in step 2" in text:
        return str(Result.ErrorSynchronizationCalculation.name)
    if "valid number" in text or "exceeds" in text or "should be" in text:
        return str(Result.ErrorInvalidInput.name)
    return str(Result.Error.name)


__all__ = [
    "FEED_FORWARD_DROPPED",
    "HOLD",
    "POSITION_LIMIT_BRAKE",
    "POSITION_TOLERANCE",
    "REJECTED_TARGET",
    "RELATIVE_TOLERANCE",
    "STOPPED",
    "STOPPING",
    "UNSYNCHRONIZED",
    "JointTrajectory",
    "TrajectoryStep",
    "max_stoppable_speed",
    "stopping_distance",
]
