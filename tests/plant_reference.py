"""The simulated arm integrated one sub-step at a time: the reference for ``ArmPlant``.

This is ``orion_daemon.sim.plant.ArmPlant`` as it was before the plant was
vectorised (commit 173883f), unchanged but for its name: every sub-step of every
joint runs :class:`~orion_daemon.sim.plant.HydraulicJoint.step` in a Python
loop. ``tests/test_sim_models.py`` compares the two plants' trajectories and
``tools/bench_plant.py`` their cost.
"""

from __future__ import annotations

import math
from collections import deque

from orion_daemon.sim.plant import HydraulicJoint, JointVector, PlantParams


class ReferenceArmPlant:
    """The plant as it was integrated before: every sub-step in a Python loop."""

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
        """Integrate ``dt`` seconds in whole sub-steps; a remainder carries over."""
        if dt < 0:
            raise ValueError(f"dt must be ≥ 0, got {dt}")
        self._residual += dt * self._rate
        n = int(self._residual + 1e-6)
        self._residual -= n
        joints = self._joints
        delay = self._delay
        for _ in range(n):
            self._steps += 1
            if not self._timed_out and self._steps - self._last_command_step > self._timeout_steps:
                self._timed_out = True
                self._setpoint = [j.hold() for j in joints]
                self._jaw_setpoint = self._jaw
            sp = self._setpoint
            enc = tuple([j.step(s) for j, s in zip(joints, sp)])  # noqa: B905 (hot loop)
            jaw_err = self._jaw_setpoint - self._jaw
            if jaw_err > self._jaw_step:
                self._jaw += self._jaw_step
            elif jaw_err < -self._jaw_step:
                self._jaw -= self._jaw_step
            else:
                self._jaw = self._jaw_setpoint
            delay.append((enc, self._jaw))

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
