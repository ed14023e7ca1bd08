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
  positions are never clamped: that would be a velocity step. (The per-joint
  stopping math is :mod:`orion_daemon.motion.stopping`.)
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

from ruckig import (
    ControlInterface,
    InputParameter,
    OutputParameter,
    Result,
    Ruckig,
    RuckigError,
    Synchronization,
)

from orion_daemon.config.limits import JointLimit
from orion_daemon.core.records import JointVector
from orion_daemon.motion.stopping import (
    OK_RESULTS,
    POSITION_TOLERANCE,
    JointBounds,
    max_stoppable_speed,
    ruckig_error_name,
    stopping_distance,
)
from orion_daemon.motion.trajectory_step import (
    FEED_FORWARD_DROPPED,
    HOLD,
    POSITION_LIMIT_BRAKE,
    REJECTED_TARGET,
    RELATIVE_TOLERANCE,
    STOPPED,
    STOPPING,
    UNSYNCHRONIZED,
    TrajectoryStep,
)

_FLUSH = 1e-15  # |target v or a| below this is taken as zero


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
        self._bounds = tuple(JointBounds.of(lim, dt) for lim in limits)

        self._sync = Synchronization.Time if synchronized else Synchronization.No
        self._otg, self._inp, self._out = self._generator(self._sync, velocity=False)
        # Each joint stops in its own shortest distance; synchronising would
        # stretch some stops and could carry them past a position limit.
        self._brake_otg, self._brake_inp, self._brake_out = self._generator(
            Synchronization.No, velocity=True
        )
        self._brake_inp.target_velocity = self._zeros
        self._brake_inp.target_acceleration = self._zeros
        self._vel_otg, self._vel_inp, self._vel_out = self._generator(
            Synchronization.No, velocity=True
        )
        self._vel_inp.target_acceleration = self._zeros

        self._q: list[float] = []
        self._v: list[float] = []
        self._a: list[float] = []
        self._initialised = False
        # Caller target (clamped) whose plan has finished: repeated, it means rest.
        self._reached: tuple[tuple[float, ...], ...] | None = None

    def _generator(
        self, sync: Synchronization, *, velocity: bool
    ) -> tuple[Ruckig, InputParameter, OutputParameter]:
        """A ruckig generator at this stage's tick and limits, its input and its output."""
        inp = InputParameter(self._n)
        inp.max_velocity = self._vmax
        inp.max_acceleration = self._amax
        inp.max_jerk = self._jmax
        if velocity:
            inp.control_interface = ControlInterface.Velocity
        inp.synchronization = sync
        return Ruckig(self._n, self._dt), inp, OutputParameter(self._n)

    def _take(self, out: OutputParameter) -> None:
        """Make a generator's new sample the current state."""
        self._q = list(out.new_position)
        self._v = list(out.new_velocity)
        self._a = list(out.new_acceleration)

    def _output(self, ok: bool, result: str, clamped: bool) -> TrajectoryStep:
        return TrajectoryStep(tuple(self._q), tuple(self._v), tuple(self._a), ok, result, clamped)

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
            qi, vi, ai = self._bounds[i].clamp_state(qs[i], vs[i], accs[i])
            if (qi, vi, ai) != (qs[i], vs[i], accs[i]):
                adjusted = True
            qs[i], vs[i], accs[i] = qi, vi, ai
        self._q, self._v, self._a = qs, vs, accs
        if any(self._single_brake_leaves(i) for i in range(n)):
            # Cut the joints whose stop would leave the box to a speed that can
            # still stop, with no acceleration (a re-initialisation, not a tick).
            for i in range(n):
                if self._single_brake_leaves(i):
                    self._v[i] = self._bounds[i].cut_to_stop(self._q[i], self._v[i])
                    self._a[i] = 0.0
                    adjusted = True
        self._initialised = True
        self._reached = None
        return adjusted

    def _single_brake_leaves(self, i: int) -> bool:
        """Would joint i's own shortest stop leave its limits?"""
        return self._bounds[i].brake_leaves(self._q[i], self._v[i], self._a[i])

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

        if target_v is not None or target_a is not None:
            tv, ta = list(tv), list(ta)
        clamped = self._clamp_targets(tq, tv, ta)

        key = (tuple(tq), tuple(tv), tuple(ta))
        moving = any(tv) or any(ta)
        if self._reached == key and moving:
            # Reached already: coasting on at the target velocity is what a
            # stale command must never do. Come back to the target and rest.
            tv = ta = self._zeros
            moving = False

        result, name = self._plan_with_fallbacks(tq, tv, ta, moving=moving)
        if result is None:
            self._reached = None
            return self._brake(ok=True, result=POSITION_LIMIT_BRAKE, clamped=clamped)
        if isinstance(result, str):
            self._reached = None
            return self._brake(ok=False, result=result, clamped=clamped)

        out = self._out
        self._brake_otg.reset()  # its last plan is no longer where we are
        self._vel_otg.reset()
        self._take(out)
        if result == Result.Finished:
            self._reached = key
        elif self._reached != key:
            self._reached = None
        return self._output(True, name or result.name, clamped)

    def _clamp_targets(self, tq: list[float], tv: list[float], ta: list[float]) -> bool:
        """Clamp the targets in place into what the limits can hold; True if any was cut.

        ``tv`` and ``ta`` are only written where a joint has target motion, so
        the shared zero vector may be passed for either.
        """
        clamped = False
        for i in range(self._n):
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
                vi, ai = self._bounds[i].shape_target_motion(tq[i], tv[i], ta[i])
                if (vi, ai) != (tv[i], ta[i]):
                    tv[i], ta[i] = vi, ai
                    clamped = True
        return clamped

    def _plan_with_fallbacks(
        self, tq: list[float], tv: list[float], ta: list[float], *, moving: bool
    ) -> tuple[Result | str | None, str | None]:
        """Plan towards the target; if refused, to rest at it; then joints one by one.

        Returns :meth:`_plan`'s result and the name of the fallback taken (None
        for the plan asked for).
        """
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
        return result, name

    def _update_from_here(
        self, otg: Ruckig, inp: InputParameter, out: OutputParameter
    ) -> Result | str:
        """One ruckig update from the current state: its result, or the error's name.

        ruckig skips re-planning when the input equals its last one and just
        samples on; after a refused or failed call that trajectory is not the
        one we follow (a throwing calculate may even have half-written it), so
        every such call forgets its input and the next one plans afresh.
        """
        inp.current_position = self._q
        inp.current_velocity = self._v
        inp.current_acceleration = self._a
        try:
            result = otg.update(inp, out)
        except RuckigError as exc:
            otg.reset()
            return ruckig_error_name(exc)
        if result not in OK_RESULTS:
            otg.reset()
            return str(result.name)
        return result

    def _plan(self, tq: list[float], tv: list[float], ta: list[float]) -> Result | str | None:
        """One ruckig tick from the current state.

        Returns the ruckig result if the plan is usable (output left in
        ``self._out``), None if it would leave the position limits, or the
        error name.
        """
        inp = self._inp
        inp.target_position = tq
        inp.target_velocity = tv
        inp.target_acceleration = ta
        result = self._update_from_here(self._otg, inp, self._out)
        if isinstance(result, str):
            return result
        for i, extremum in enumerate(self._out.trajectory.position_extrema):
            if self._bounds[i].leaves(extremum):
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
        near: list[int] = []
        for i in range(n):
            vmax = self._vmax[i]
            v = min(max(tv[i], -vmax), vmax)
            if self._bounds[i].near(self._q[i]):
                near.append(i)
                if v != 0.0:
                    v = self._bounds[i].cap_speed(self._q[i], v)
            if abs(v) < _FLUSH:
                v = 0.0
            if v != tv[i]:
                clamped = True
            tv[i] = v
        self._vel_inp.target_velocity = tv
        res = self._update_from_here(self._vel_otg, self._vel_inp, self._vel_out)
        if isinstance(res, str):
            return self._brake(ok=False, result=res, clamped=clamped)
        out = self._vel_out
        previous = self._q, self._v, self._a
        self._take(out)
        if any(self._single_brake_leaves(i) for i in near):
            self._q, self._v, self._a = previous
            self._vel_otg.reset()
            return self._brake(ok=True, result=POSITION_LIMIT_BRAKE, clamped=clamped)
        self._otg.reset()  # the position tracker's last plan is no longer where we are
        self._brake_otg.reset()
        return self._output(True, res.name, clamped)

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
        res = self._update_from_here(self._brake_otg, self._brake_inp, self._brake_out)
        if isinstance(res, str):
            # Only a state the brake cannot handle lands here; holding it
            # unchanged keeps every limit (zero jerk) until the next tick.
            return self._output(False, f"{HOLD}:{res}", clamped)
        out = self._brake_out
        self._take(out)
        if result is None:
            result = STOPPED if res == Result.Finished else STOPPING
        if res == Result.Finished:
            # At rest exactly: no residue for the next plan to start from.
            self._v = list(self._zeros)
            self._a = list(self._zeros)
        return self._output(ok, result, clamped)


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
