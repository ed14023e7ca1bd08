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
sub-steps of ``1 / internal_rate_hz`` (fractions carry over to the next call),
1 kHz as shipped, 200 Hz at the coarsest; ``feedback_latency_s`` rounds to whole
sub-steps (none at 250 Hz for the shipped 2 ms).
Nothing here reads a clock, draws random numbers or touches a bus.

The sub-step runs on plain Python floats: with six joints a numpy version
spends more time in per-call overhead of small-array operations than in
arithmetic (measured on the shared 2-core box under load: ~9 µs per 1 ms
sub-step for six joints in pure Python, ~35 µs vectorised with numpy).
Between two commands the joints do not interact, so :meth:`ArmPlant.advance`
runs each joint's sub-steps in one call on local variables
(:meth:`HydraulicJoint.run`), bit for bit what one sub-step after another
(:meth:`HydraulicJoint.step`) gives: 8.0 → 7.2 ms of CPU per simulated second with a command
every 10 ms, 7.9 → 6.4 ms every 100 ms (best of 5 runs of 20 s each, six joints).
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass
from pathlib import Path
from typing import Literal

from orion_daemon.config.schema import Invalid, check_positive, check_range, load_yaml_file

JointVector = tuple[float, ...]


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
        check_range("internal_rate_hz", self.internal_rate_hz, 200.0, 100000.0, "Hz")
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
        return self.run(setpoint, 1, 1)[0]

    def run(self, setpoint: float, n: int, keep: int) -> list[float]:
        """``n`` sub-steps towards one ``setpoint``; the last ``keep`` encoder angles.

        Any split of the ``n`` sub-steps gives the same state bit for bit
        (``tests/test_sim_models.py``); the state lives in local variables
        meanwhile (the saving is in the module docstring).
        """
        vmax, dt, alpha = self._vmax, self._dt, self._alpha
        kp_v, ki_v, db, db_scale = self._kp_v, self._ki_v, self._db, self._db_scale
        qmin, qmax, hb, step = self._qmin, self._qmax, self._half_backlash, self._step
        on_link = self.encoder_on_link
        enc, v, a, link, integral = self.enc, self.velocity, self.actuator, self.link, self.integral
        floor = math.floor
        out: list[float] = []
        first_kept = n - keep
        for k in range(n):
            error = setpoint - enc
            u = kp_v * error
            if ki_v:
                u += ki_v * integral
                if -1.0 < u < 1.0:  # conditional integration: no wind-up against saturation
                    integral += error * dt
            if u > 1.0:
                u = 1.0
            elif u < -1.0:
                u = -1.0
            if u > db:
                flow = (u - db) * db_scale
            elif u < -db:
                flow = (u + db) * db_scale
            else:
                flow = 0.0
            v += alpha * (flow * vmax - v)
            a += v * dt
            if a >= qmax:
                a = qmax
                v = min(v, 0.0)
            elif a <= qmin:
                a = qmin
                v = max(v, 0.0)
            if a - link > hb:
                link = a - hb
            elif link - a > hb:
                link = a + hb
            link = min(max(link, qmin), qmax)
            enc = floor((link if on_link else a) / step + 0.5) * step
            if k >= first_kept:
                out.append(enc)
        self.enc, self.velocity, self.actuator, self.link = enc, v, a, link
        self.integral = integral
        return out

    def hold(self) -> float:
        """Freeze the setpoint where the joint is (watchdog); return that setpoint."""
        self.integral = 0.0
        return self.enc


class ArmPlant:
    """The simulated arm: six :class:`HydraulicJoint` s and a rate-limited jaw."""

    def __init__(self, params: PlantParams, q0: JointVector, jaw0: float = 0.0) -> None:
        if len(q0) != len(params.joints):
            raise ValueError(f"q0 has {len(q0)} joints, the plant has {len(params.joints)}")
        self.params = params
        dt = params.dt
        on_link = params.encoder == "link"
        self._joints = [
            HydraulicJoint(p, q, dt, on_link) for p, q in zip(params.joints, q0, strict=True)
        ]
        self._dt = dt
        self._rate = params.internal_rate_hz
        self._jaw_p = params.jaw
        self._jaw = min(max(jaw0, params.jaw.min), params.jaw.max)
        self._jaw_step = params.jaw.speed_mps * dt
        self._jaw_setpoint = self._jaw
        self._steps = 0  # sub-steps done; time is steps * dt, free of float drift
        self._residual = 0.0
        self._timeout_steps = params.command_timeout_s * params.internal_rate_hz
        self._last_command_step: float = -math.inf
        self._timed_out = True
        self._setpoint: list[float] = [j.hold() for j in self._joints]
        first = (tuple(j.encoder() for j in self._joints), self._jaw)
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

    def command(self, q_setpoint: JointVector, jaw: float) -> None:
        """A new joint setpoint (rad) and jaw opening (m), as received at :attr:`time`."""
        if len(q_setpoint) != len(self._joints):
            raise ValueError(f"command has {len(q_setpoint)} joints, expected {len(self._joints)}")
        self._setpoint = list(q_setpoint)
        self._jaw_setpoint = min(max(jaw, self._jaw_p.min), self._jaw_p.max)
        self._last_command_step = self._steps
        self._timed_out = False

    def advance(self, dt: float) -> None:
        """Integrate ``dt`` seconds in whole sub-steps; a remainder carries over.

        The joints are independent between two commands, so each runs its
        sub-steps in one call (:meth:`HydraulicJoint.run`); the interval is
        split where the watchdog fires.
        """
        if dt < 0:
            raise ValueError(f"dt must be ≥ 0, got {dt}")
        self._residual += dt * self._rate
        n = int(self._residual + 1e-6)
        self._residual -= n
        if n == 0:
            return
        if not self._timed_out:
            # the first sub-step s with s - last_command > timeout
            fires = math.floor(self._last_command_step + self._timeout_steps) + 1
            before = fires - self._steps - 1  # sub-steps before the one it fires at
            if before < n:
                self._run(before)
                self._timed_out = True
                self._setpoint = [j.hold() for j in self._joints]
                self._jaw_setpoint = self._jaw
                n -= before
        self._run(n)

    def _run(self, n: int) -> None:
        """``n`` sub-steps towards the present setpoints; the delay line keeps its tail."""
        if n <= 0:
            return
        self._steps += n
        delay = self._delay
        keep = min(n, delay.maxlen or 1)
        encs = [j.run(s, n, keep) for j, s in zip(self._joints, self._setpoint, strict=True)]
        jaws = self._run_jaw(n, keep)
        delay.extend(zip(zip(*encs, strict=True), jaws, strict=True))

    def _run_jaw(self, n: int, keep: int) -> list[float]:
        """The jaw's rate limit over ``n`` sub-steps; its last ``keep`` openings."""
        jaw, target, step = self._jaw, self._jaw_setpoint, self._jaw_step
        if jaw == target:
            return [jaw] * keep
        out: list[float] = []
        first_kept = n - keep
        for k in range(n):
            err = target - jaw
            if err > step:
                jaw += step
            elif err < -step:
                jaw -= step
            else:
                jaw = target
            if k >= first_kept:
                out.append(jaw)
        self._jaw = jaw
        return out

    def measured(self) -> tuple[JointVector, float]:
        """Telemetry: quantised encoder angles and jaw, ``feedback_latency_s`` old."""
        return self._delay[0]

    def true_q(self) -> JointVector:
        """Link angles (after backlash), unquantised and undelayed: the ground truth."""
        return tuple(j.link for j in self._joints)

    def true_velocity(self) -> JointVector:
        """Actuator velocities, rad/s."""
        return tuple(j.velocity for j in self._joints)

    def jaw(self) -> float:
        """True jaw opening, m."""
        return self._jaw

    def setpoint(self) -> JointVector:
        """The setpoint the servos are following (the held pose after a timeout)."""
        return tuple(self._setpoint)
