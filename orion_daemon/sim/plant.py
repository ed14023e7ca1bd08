"""The simulated Orion 7P: one hydraulic position servo per joint, plus the jaw.

Each joint is modelled as the arm's own controller sees it (all numbers are
config values in ``hwconfig/sim_plant.yaml``; see
``/work/shared/reference/orion7p-facts.md`` for where they come from)::

    setpoint ─► (+)─ P(+I) ─► valve command u ∈ [-1, 1] ─► deadband ─► × v_max
                 ▲ -                                                    │
                 │                                       first-order lag (τ)
           encoder quantisation                                         │
                 │                                                      ▼
             actuator angle ◄──────────── ∫ ─────────────── actuator velocity
                 │                                       (hard stops at the limits)
              backlash (dead zone of width b)
                 ▼
             link angle  ──► ground truth (``true_q``)

* The valve deadband is the usual dead-zone nonlinearity: no flow while
  ``|u| ≤ deadband``, then flow grows linearly from zero to full at ``|u| = 1``.
  A position error smaller than ``deadband · v_max / kp`` therefore never moves
  the joint (with ``ki = 0``).
* The lag acts on a velocity demand already bounded by ``v_max``, so the joint
  never moves faster than its velocity limit.
* The servo closes on the actuator encoder by default (``encoder: actuator``),
  so backlash is invisible in the feedback, as on an arm whose position sensor
  sits in the cylinder; ``encoder: link`` puts the encoder behind the backlash.
* ``measured()`` is what the arm's telemetry reports: the quantised encoder
  angle delayed by ``feedback_latency_s`` (a delay line of whole sub-steps).
* Command watchdog: when no command has arrived for ``command_timeout_s`` the
  arm holds where it is (setpoint := current encoder angle), as a real arm's
  controller does when its command link goes quiet. A plant that has never been
  commanded holds its initial pose.

Time is explicit: :meth:`ArmPlant.advance` integrates ``dt`` seconds in fixed
sub-steps of ``1 / internal_rate_hz`` (fractions carry over to the next call).
Nothing here reads a clock, draws random numbers or touches a bus.

How it is computed. The model *is* the sub-step recurrence above (the P loop
samples the quantised encoder every sub-step), but a Python loop over it at
1 kHz made the simulator's plant its largest single cost in real time. So
:class:`ArmPlant` integrates a whole call's worth of sub-steps (one feedback
frame, 10-20 sub-steps) at once, for every joint, with numpy:

* given the sequence of encoder angles the servo will read, the valve flows
  follow element-wise (P gain, saturation, deadband), and velocity and angle
  follow from the flows by the lag's exact discrete impulse response and a
  running sum: ``v_k = (1-α)^k v_0 + Σ α v_max (1-α)^(k-i) flow_i``,
  ``a_k = a_{k-1} + v_k dt``;
* that sequence is found by fixed-point iteration: guess it (the current
  angle extrapolated at the current velocity), integrate, quantise, repeat
  until the quantised angles reproduce the guess. The recurrence is causal
  (flow ``i`` reads encoder ``i-1``), so each pass fixes at least one more
  sub-step and the iteration ends in at most ``n + 1`` passes; in practice the
  guess is right or the second pass is. The result is the sub-step recurrence
  itself, not an approximation of it: the same flows, the same quantised
  feedback, only the floating-point summation order differs;
* backlash (a dead zone, applied per sub-step) reduces to one clamp when the
  sub-steps' admissible link intervals ``[a_k - b/2, a_k + b/2]`` share a point
  (always within a frame at these speeds); otherwise, and for a joint that
  reaches a hard stop, for ``encoder: link`` and for ``ki > 0`` (both put state
  into the loop that the scheme above does not carry), the call falls back to
  :class:`HydraulicJoint` sub-step by sub-step: exact, only slower;
* commands can be scheduled ahead (:meth:`ArmPlant.command` ``after_s``): they
  take effect at the sub-step they would have had if the plant had been
  advanced to them first, so a simulator need not integrate at every received
  frame; the watchdog splits the integration where it fires.

``tests/test_sim_models.py`` checks this against the sub-step reference
(:class:`HydraulicJoint` stepped one by one) and ``tools/bench_plant.py``
prints what each costs per simulated second.
"""

from __future__ import annotations

import importlib
import math
from collections import deque
from dataclasses import dataclass
from pathlib import Path
from typing import Literal, cast

import numpy as np
from numpy.typing import NDArray

from orion_daemon.schema import Invalid, check_positive, check_range, load_yaml_file

JointVector = tuple[float, ...]
FloatArray = NDArray[np.float64]

#: numpy's clip as a bare ufunc: np.clip's Python wrapper costs more than the clip here.
try:  # numpy ≥ 2
    _clip = cast(np.ufunc, importlib.import_module("numpy._core.umath").clip)
except ImportError:  # pragma: no cover - numpy 1.x keeps it in numpy.core
    _clip = cast(np.ufunc, importlib.import_module("numpy.core.umath").clip)

#: Longest run of sub-steps integrated in one vectorised piece (longer calls are split).
MAX_PIECE_STEPS = 128


@dataclass(frozen=True, slots=True)
class JointPlantParams:
    """One hydraulic joint. Angles rad, velocities rad/s, gains 1/s."""

    name: str
    min: float
    max: float
    max_velocity: float
    kp: float = 5.0  # with tau 0.1 s: damping ratio 0.71 for the linear loop
    ki: float = 0.0
    deadband: float = 0.01  # fraction of full valve command
    tau_s: float = 0.1
    backlash_rad: float = 0.0034906585039886592  # 0.2°
    encoder_counts_per_rev: int = 65536

    def check(self) -> None:
        if not self.name:
            raise Invalid("name", self.name, "a non-empty joint name")
        if not self.min < self.max:
            raise Invalid("max", self.max, f"a value greater than min ({self.min})")
        check_positive("max_velocity", self.max_velocity, "a velocity limit > 0 rad/s")
        check_positive("kp", self.kp, "a position gain > 0 1/s")
        check_range("ki", self.ki, 0.0, 1e3, "1/s²")
        check_range("deadband", self.deadband, 0.0, 0.5, "(fraction of full valve command)")
        check_positive("tau_s", self.tau_s, "a valve-to-velocity time constant > 0 s")
        check_range("backlash_rad", self.backlash_rad, 0.0, 0.1, "rad")
        if self.encoder_counts_per_rev < 1:
            raise Invalid("encoder_counts_per_rev", self.encoder_counts_per_rev, "an integer ≥ 1")

    @property
    def encoder_step_rad(self) -> float:
        return 2.0 * math.pi / self.encoder_counts_per_rev

    @property
    def deadband_error_rad(self) -> float:
        """Largest position error the P loop leaves alone (inside the valve deadband)."""
        return self.deadband * self.max_velocity / self.kp


@dataclass(frozen=True, slots=True)
class JawPlantParams:
    """The parallel jaw: opening in m, rate-limited towards its command."""

    min: float = 0.0
    max: float = 0.097
    speed_mps: float = 0.05  # guess

    def check(self) -> None:
        if not self.min < self.max:
            raise Invalid("max", self.max, f"a value greater than min ({self.min})")
        check_positive("speed_mps", self.speed_mps, "a jaw speed > 0 m/s")


@dataclass(frozen=True, slots=True)
class PlantParams:
    """The whole simulated arm, as loaded from ``hwconfig/sim_plant.yaml``."""

    joints: tuple[JointPlantParams, ...]
    jaw: JawPlantParams = JawPlantParams()
    internal_rate_hz: float = 1000.0
    command_timeout_s: float = 0.2
    feedback_latency_s: float = 0.002
    encoder: Literal["actuator", "link"] = "actuator"

    def check(self) -> None:
        if not self.joints:
            raise Invalid("joints", self.joints, "at least one joint")
        names = [j.name for j in self.joints]
        if len(set(names)) != len(names):
            raise Invalid("joints", names, "unique joint names")
        check_range("internal_rate_hz", self.internal_rate_hz, 1000.0, 100000.0, "Hz")
        check_positive("command_timeout_s", self.command_timeout_s, "a timeout > 0 s")
        check_range("feedback_latency_s", self.feedback_latency_s, 0.0, 1.0, "s")
        for i, j in enumerate(self.joints):
            # the lag is integrated exactly, but the P loop is explicit: keep it stable
            if j.kp / self.internal_rate_hz > 0.1:
                raise Invalid(
                    f"joints[{i}].kp", j.kp, f"a gain ≤ {0.1 * self.internal_rate_hz} 1/s"
                )

    @property
    def dt(self) -> float:
        return 1.0 / self.internal_rate_hz

    @property
    def latency_steps(self) -> int:
        return round(self.feedback_latency_s * self.internal_rate_hz)

    @property
    def joint_names(self) -> tuple[str, ...]:
        return tuple(j.name for j in self.joints)


def load_plant_params(path: Path) -> PlantParams:
    """Load and validate ``hwconfig/sim_plant.yaml`` (raises ConfigError)."""
    return load_yaml_file(PlantParams, path)


def _quantise(x: float, step: float) -> float:
    return math.floor(x / step + 0.5) * step


class HydraulicJoint:
    """State and one sub-step of a single joint; see the module docstring."""

    __slots__ = (
        "_alpha",
        "_db",
        "_db_scale",
        "_dt",
        "_half_backlash",
        "_ki_v",
        "_kp_v",
        "_qmax",
        "_qmin",
        "_step",
        "_vmax",
        "actuator",
        "enc",
        "encoder_on_link",
        "integral",
        "link",
        "params",
        "velocity",
    )

    def __init__(self, params: JointPlantParams, q0: float, dt: float, encoder_on_link: bool):
        self.params = params
        self._dt = dt
        self._alpha = -math.expm1(-dt / params.tau_s)  # exact discretisation of the lag
        self._vmax = params.max_velocity
        self._kp_v = params.kp / params.max_velocity  # error (rad) → valve fraction
        self._ki_v = params.ki / params.max_velocity
        self._db = params.deadband
        self._db_scale = 1.0 / (1.0 - params.deadband)
        self._half_backlash = 0.5 * params.backlash_rad
        self._step = params.encoder_step_rad
        self._qmin = params.min
        self._qmax = params.max
        self.encoder_on_link = encoder_on_link
        q = min(max(q0, params.min), params.max)
        self.actuator = q
        self.link = q
        self.velocity = 0.0
        self.integral = 0.0
        self.enc = self.encoder()

    def encoder(self) -> float:
        """The quantised angle the arm's own controller sees (no telemetry delay)."""
        return _quantise(self.link if self.encoder_on_link else self.actuator, self._step)

    def step(self, setpoint: float) -> float:
        """Advance one sub-step towards ``setpoint``; return the new encoder angle."""
        error = setpoint - self.enc
        u = self._kp_v * error
        if self._ki_v:
            u += self._ki_v * self.integral
            if -1.0 < u < 1.0:  # conditional integration: no wind-up against saturation
                self.integral += error * self._dt
        if u > 1.0:
            u = 1.0
        elif u < -1.0:
            u = -1.0
        db = self._db
        if u > db:
            flow = (u - db) * self._db_scale
        elif u < -db:
            flow = (u + db) * self._db_scale
        else:
            flow = 0.0
        v = self.velocity
        v += self._alpha * (flow * self._vmax - v)
        a = self.actuator + v * self._dt
        if a >= self._qmax:
            a = self._qmax
            v = min(v, 0.0)
        elif a <= self._qmin:
            a = self._qmin
            v = max(v, 0.0)
        self.velocity = v
        self.actuator = a
        hb = self._half_backlash
        link = self.link
        if a - link > hb:
            link = a - hb
        elif link - a > hb:
            link = a + hb
        link = min(max(link, self._qmin), self._qmax)
        self.link = link
        enc = math.floor((link if self.encoder_on_link else a) / self._step + 0.5) * self._step
        self.enc = enc
        return enc

    def hold(self) -> float:
        """Freeze the setpoint where the joint is (watchdog); return that setpoint."""
        self.integral = 0.0
        return self.enc


@dataclass(frozen=True, slots=True)
class _Scheduled:
    """A command that takes effect after sub-step ``step`` (see :meth:`ArmPlant.command`)."""

    step: int
    q: tuple[float, ...]
    jaw: float


class ArmPlant:
    """The simulated arm: six hydraulic joints and a rate-limited jaw (see the module docstring)."""

    def __init__(self, params: PlantParams, q0: JointVector, jaw0: float = 0.0) -> None:
        if len(q0) != len(params.joints):
            raise ValueError(f"q0 has {len(q0)} joints, the plant has {len(params.joints)}")
        self.params = params
        dt = params.dt
        on_link = params.encoder == "link"
        # The exact sub-step, kept for the cases the vectorised scheme does not cover.
        self._joints = [
            HydraulicJoint(p, q, dt, on_link) for p, q in zip(params.joints, q0, strict=True)
        ]
        self._dt = dt
        self._rate = params.internal_rate_hz
        self._stepwise = on_link or any(j.ki > 0.0 for j in params.joints)
        js = self._joints

        def col(values: list[float]) -> FloatArray:
            return np.array(values, dtype=np.float64)[:, None]

        self._kp_v = col([j._kp_v for j in js])
        self._db = col([j._db for j in js])
        self._neg_db = -self._db
        self._db_scale = col([j._db_scale for j in js])
        self._step = col([j._step for j in js])
        self._qmin = [j._qmin for j in js]
        self._qmax = [j._qmax for j in js]
        self._hb = [j._half_backlash for j in js]
        alpha = np.array([j._alpha for j in js])
        vmax = np.array([j._vmax for j in js])
        k = np.arange(MAX_PIECE_STEPS + 1, dtype=np.float64)
        self._ramp = k * dt
        self._tail = params.latency_steps + 1
        # Row k (sub-step k+1 of a piece) of [(1-α)^(k+1) | α v_max (1-α)^(k-i), i ≤ k] · dt:
        # times [v0; flow_1..flow_n] it gives that sub-step's angle increment v_(k+1) dt.
        decay = (1.0 - alpha)[:, None] ** (k[None, 1:])
        lags = np.subtract.outer(k[:-1], k[:-1])
        gain = (alpha * vmax)[:, None, None] * (1.0 - alpha)[:, None, None] ** np.maximum(lags, 0)
        impulse = np.empty((len(js), MAX_PIECE_STEPS, MAX_PIECE_STEPS + 1))
        impulse[:, :, 0] = decay
        impulse[:, :, 1:] = np.where(lags >= 0, gain, 0.0)
        # the deadband's rescaling of the valve command folded in: flows enter unscaled
        impulse[:, :, 1:] *= np.array([j._db_scale for j in js])[:, None, None]
        self._impulse_dt = impulse * dt
        # state: actuator angle, velocity and encoder as arrays, link angles as floats
        self._a = np.array([j.actuator for j in js])
        self._v = np.zeros(len(js))
        self._enc = np.array([j.enc for j in js])
        self._link = [j.link for j in js]
        self._jaw_p = params.jaw
        self._jaw = min(max(jaw0, params.jaw.min), params.jaw.max)
        self._jaw_step = params.jaw.speed_mps * dt
        self._jaw_setpoint = self._jaw
        self._steps = 0  # sub-steps done; time is steps * dt, free of float drift
        self._residual = 0.0
        self._timeout_steps = params.command_timeout_s * params.internal_rate_hz
        self._last_command_step: float = -math.inf
        self._timed_out = True
        self._setpoint: list[float] = [j.hold() for j in js]
        self._schedule: deque[_Scheduled] = deque()
        self._pending_enc: list[tuple[float, ...]] = []
        first = (tuple(self._enc.tolist()), self._jaw)
        self._delay: deque[tuple[JointVector, float]] = deque(
            [first] * (params.latency_steps + 1), maxlen=params.latency_steps + 1
        )

    @property
    def time(self) -> float:
        """Simulated seconds integrated so far."""
        return self._steps * self._dt

    @property
    def timed_out(self) -> bool:
        """True while the command watchdog holds the arm."""
        return self._timed_out

    def steps_in(self, dt: float) -> int:
        """How many whole sub-steps :meth:`advance` ``(dt)`` would integrate now."""
        return int(self._residual + max(dt, 0.0) * self._rate + 1e-6)

    def holds_after(self, after_s: float) -> bool:
        """Whether the watchdog will be holding the arm ``after_s`` seconds from now.

        Counts commands already scheduled. A caller that merges a partial command
        with the held pose must advance to that moment first (the held pose is the
        encoder angle when the watchdog fired).
        """
        at = self._steps + self.steps_in(after_s)
        if self._schedule:
            return at - self._schedule[-1].step > self._timeout_steps
        return self._timed_out or at - self._last_command_step > self._timeout_steps

    def command(self, q_setpoint: JointVector, jaw: float, after_s: float = 0.0) -> None:
        """A new joint setpoint (rad) and jaw opening (m), received ``after_s`` s from now.

        ``after_s = 0``: at :attr:`time`. Later: the command takes effect at the
        sub-step it would have if :meth:`advance` ``(after_s)`` had been called
        first, when a later :meth:`advance` gets there; scheduled commands must
        come in time order and while :meth:`holds_after` is False for them.
        """
        if len(q_setpoint) != len(self._joints):
            raise ValueError(f"command has {len(q_setpoint)} joints, expected {len(self._joints)}")
        jaw_sp = min(max(jaw, self._jaw_p.min), self._jaw_p.max)
        step = self._steps + self.steps_in(after_s) if after_s > 0.0 else self._steps
        if step <= self._steps and not self._schedule:
            self._apply(tuple(q_setpoint), jaw_sp)
            return
        if self._schedule and step < self._schedule[-1].step:
            raise ValueError("scheduled commands must come in time order")
        if self.holds_after(after_s):
            raise ValueError("a command scheduled while the watchdog holds: advance first")
        self._schedule.append(_Scheduled(step, tuple(q_setpoint), jaw_sp))

    def _apply(self, q: tuple[float, ...], jaw: float) -> None:
        self._setpoint = list(q)
        self._jaw_setpoint = jaw
        self._last_command_step = self._steps
        self._timed_out = False

    def advance(self, dt: float) -> None:
        """Integrate ``dt`` seconds in whole sub-steps; a remainder carries over."""
        if dt < 0:
            raise ValueError(f"dt must be ≥ 0, got {dt}")
        self._residual += dt * self._rate
        n = int(self._residual + 1e-6)
        self._residual -= n
        end = self._steps + n
        schedule = self._schedule
        while self._steps < end:
            while schedule and schedule[0].step <= self._steps:
                cmd = schedule.popleft()
                self._apply(cmd.q, cmd.jaw)
            stop = end
            if not self._timed_out:
                last = schedule[-1].step if schedule else self._last_command_step
                fires = math.floor(last + self._timeout_steps) + 1  # first held sub-step
                if fires <= self._steps + 1 and not schedule:
                    self._timed_out = True
                    self._setpoint = list(self._enc.tolist())
                    self._jaw_setpoint = self._jaw
                    for j in self._joints:
                        j.integral = 0.0
                else:
                    stop = min(stop, fires - 1)
            stop = min(stop, self._steps + MAX_PIECE_STEPS)
            self._piece(stop - self._steps)

    # ------------------------------------------------------------------ integration
    def _piece(self, n: int) -> None:
        """Integrate ``n`` sub-steps, applying scheduled commands inside them."""
        s0 = self._steps
        targets = [self._setpoint]
        counts = []
        jaw_segments = [(0, self._jaw_setpoint)]
        start = 0
        for cmd in self._schedule:
            if cmd.step >= s0 + n:
                break
            counts.append(cmd.step - s0 - start)
            start = cmd.step - s0
            targets.append(list(cmd.q))
            jaw_segments.append((start, cmd.jaw))
        counts.append(n - start)
        # the setpoint each sub-step follows, (joints, n)
        sp = np.repeat(np.array(targets).T, counts, axis=1)
        done = False
        if not self._stepwise:
            done = self._piece_vectorised(n, sp)
        if not done:
            self._piece_stepwise(n, sp)
        self._jaw_piece(n, jaw_segments)
        self._steps = s0 + n
        while self._schedule and self._schedule[0].step <= self._steps:
            cmd = self._schedule.popleft()
            self._setpoint = list(cmd.q)
            self._jaw_setpoint = cmd.jaw
            self._last_command_step = cmd.step
            self._timed_out = False

    def _piece_vectorised(self, n: int, sp: FloatArray) -> bool:
        """The fixed-point scheme of the module docstring; False where it does not apply.

        Written with bare ufuncs, ``out=`` and few temporaries: at six joints and
        ten sub-steps numpy's per-call overhead, not arithmetic, is the cost.
        """
        a0, v0 = self._a, self._v
        step = self._step
        nj = len(a0)
        # guess: the encoder extrapolated at the current velocity
        guess = np.multiply.outer(v0, self._ramp[:n])
        guess += a0[:, None]
        guess /= step
        guess += 0.5
        np.floor(guess, out=guess)
        guess *= step
        guess[:, 0] = self._enc
        ksp = sp * self._kp_v
        # [impulse response / (1 - deadband) | (1-α)^k] · [flows; v0] · dt = angle increments
        impulse = self._impulse_dt[:, :n, : n + 1]
        flow = np.empty((nj, n + 1))
        flow[:, 0] = v0
        flow_n = flow[:, 1:]
        cum = np.empty((nj, n + 1))
        cum[:, 0] = a0
        increments = cum[:, 1:, None]
        kp_v, db, neg_db = self._kp_v, self._db, self._neg_db
        for _ in range(n + 1):
            u = guess * kp_v
            np.subtract(ksp, u, out=u)
            _clip(u, -1.0, 1.0, out=u)
            np.subtract(u, _clip(u, neg_db, db), out=flow_n)  # (the deadband's scale: below)
            np.matmul(impulse, flow[:, :, None], out=increments)
            a = np.add.accumulate(cum, axis=1)[:, 1:]
            enc = a / step
            enc += 0.5
            np.floor(enc, out=enc)
            enc *= step
            # equal bytes: equal floats (floor(x + 0.5) · step is never -0.0)
            if enc[:, :-1].tobytes() == guess[:, 1:].tobytes():
                break
            guess[:, 1:] = enc[:, :-1]
        else:  # pragma: no cover - causality bounds the passes by n + 1
            return False
        a_max = np.maximum.reduce(a, axis=1).tolist()
        a_min = np.minimum.reduce(a, axis=1).tolist()
        link = self._link
        fold = []
        for j, (hi_a, lo_a, qmin, qmax, hb) in enumerate(
            zip(a_max, a_min, self._qmin, self._qmax, self._hb, strict=True)
        ):
            if hi_a >= qmax or lo_a <= qmin:
                return False  # a hard stop inside the piece: clamp sub-step by sub-step
            # max_k of max(a_k - b/2, qmin) and min_k of min(a_k + b/2, qmax)
            lo = max(hi_a - hb, qmin)
            hi = min(lo_a + hb, qmax)
            if lo <= hi:
                fold.append(min(max(link[j], lo), hi))
            else:  # the link crossed the dead zone inside the piece: sub-step by sub-step
                lj = link[j]
                for aj in a[j].tolist():
                    lj = min(max(min(max(lj, aj - hb), aj + hb), qmin), qmax)
                fold.append(lj)
        self._link = fold
        self._a = a[:, -1]
        # v_n = (a_n - a_(n-1)) / dt would round differently: take it from the increments
        self._v = cum[:, -1] / self._dt
        self._enc = enc[:, -1]
        tail = min(n, self._tail)
        self._pending_enc = [tuple(row) for row in enc[:, n - tail :].T.tolist()]
        return True

    def _piece_stepwise(self, n: int, sp: FloatArray) -> None:
        """The reference: every joint's exact sub-step, one by one."""
        joints = self._joints
        for j, a, v, link, enc in zip(
            joints,
            self._a.tolist(),
            self._v.tolist(),
            self._link,
            self._enc.tolist(),
            strict=True,
        ):
            j.actuator, j.velocity, j.link, j.enc = a, v, link, enc
        rows = sp.T.tolist()
        tail = min(n, self._tail)
        pending = []
        for k, row in enumerate(rows):
            enc_k = tuple([j.step(s) for j, s in zip(joints, row)])  # noqa: B905 (hot loop)
            if k >= n - tail:
                pending.append(enc_k)
        self._pending_enc = pending
        self._a = np.array([j.actuator for j in joints])
        self._v = np.array([j.velocity for j in joints])
        self._link = [j.link for j in joints]
        self._enc = np.array([j.enc for j in joints])

    def _jaw_piece(self, n: int, segments: list[tuple[int, float]]) -> None:
        """The jaw over the piece (rate-limited, closed form) and the telemetry delay line."""
        tail = len(self._pending_enc)
        first_tail = n - tail
        jaw = self._jaw
        step = self._jaw_step
        tail_jaw: list[float] = []
        bounds = [s for s, _ in segments[1:]] + [n]
        for (start, target), stop in zip(segments, bounds, strict=True):
            # sub-steps start+1 .. stop (1-based within the piece) follow ``target``
            for k in range(max(start, first_tail), stop):
                m = k + 1 - start
                tail_jaw.append(_jaw_after(jaw, target, step, m))
            jaw = _jaw_after(jaw, target, step, stop - start)
        self._jaw = jaw
        for enc, jw in zip(self._pending_enc, tail_jaw, strict=True):
            self._delay.append((enc, jw))

    # ------------------------------------------------------------------ outputs
    def measured(self) -> tuple[JointVector, float]:
        """Telemetry: quantised encoder angles and jaw, ``feedback_latency_s`` old."""
        return self._delay[0]

    def true_q(self) -> JointVector:
        """Link angles (after backlash), unquantised and undelayed: the ground truth."""
        return tuple(self._link)

    def true_velocity(self) -> JointVector:
        """Actuator velocities, rad/s."""
        return tuple(self._v.tolist())

    def jaw(self) -> float:
        """True jaw opening, m."""
        return self._jaw

    def setpoint(self) -> JointVector:
        """The setpoint the servos are following (the held pose after a timeout)."""
        return tuple(self._setpoint)


def _jaw_after(jaw: float, target: float, step: float, m: int) -> float:
    """The jaw ``m`` sub-steps after ``jaw``, moving at most ``step`` per sub-step to ``target``."""
    err = target - jaw
    reach = m * step
    if err > reach:
        return jaw + reach
    if err < -reach:
        return jaw - reach
    return target
