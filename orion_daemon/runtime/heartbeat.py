"""The heartbeat: status bits, the status frames on the bus, the operator's snapshot.

:class:`Heartbeat` owns what the status task sends each beat, in this order:
DAEMON_STATUS (mode, condition bits, input ages, rejections since the last
beat), DAEMON_INPUTS (one bit per input frame that is missing) and COMP_MARGIN
(the latest complete workspace margin), each with its own 4-bit counter; it
owns the per-beat baselines ("since the last beat"). The margin itself is
rebuilt by the margin task (:meth:`Heartbeat.margin_tick`), a walk step per
tick: asyncio runs one tick at a time, so a long status tick would delay the
command tick that falls due behind it. :meth:`Heartbeat.snapshot` is the same
state as plain data.

Rules kept here:

* A condition bit reports every beat it holds; the event bits (input rejected,
  TX or bus error, trajectory error, a limit clamp) report the beat in which
  the count changed and clear after it.
* An input age the 8-bit field cannot carry (never received, or older than
  2.55 s) is sent saturated: a stale input never reads as fresh.
* The margin is walked only while the controller holds the tool; otherwise it
  is dropped, so no stale margin is ever sent.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from typing import Any

from orion_daemon.can.codec import INPUT_BITS, Codec
from orion_daemon.can.edge import CanEdge
from orion_daemon.config.model import Config
from orion_daemon.core.modes import Mode, Status, status_names
from orion_daemon.motion.compensation import pose6_to_se3
from orion_daemon.motion.controller import Controller
from orion_daemon.motion.kinematics import ArmKinematics
from orion_daemon.motion.margin import NO_AXIS, IncrementalMargin, Margin
from orion_daemon.runtime.bypass import Bypass
from orion_daemon.runtime.inputs import INPUT_ROLES, Inputs
from orion_daemon.runtime.notify import WatchdogGate
from orion_daemon.runtime.output import CommandOutput
from orion_daemon.runtime.timing import GcPauses, TaskTiming

AGE_SATURATION_S = 2.55  # what the heartbeat's 8-bit age field can carry
#: Margin walk steps per margin tick: each is a few Jacobians, FKs and 6×6 solves
#: (tools/bench_margin.py prints its cost); the twelve walks take some 10-30 steps
#: each, so a complete margin is rebuilt every few seconds at the shipped 50 Hz
#: margin rate (the vehicle's drift is slow).
MARGIN_STEPS_PER_TICK = 1


class Heartbeat:
    """Status bits and frames of each beat, the margin, and the snapshot."""

    def __init__(
        self,
        cfg: Config,
        codec: Codec,
        edge: CanEdge,
        kin: ArmKinematics,
        parts: tuple[Inputs, CommandOutput, Bypass, Controller],
        mode: Callable[[], Mode],
        fault_reason: Callable[[], str | None],
    ) -> None:
        self.cfg = cfg
        self.codec = codec
        self.edge = edge
        self.inputs, self.output, self.bypass, self.controller = parts
        self._mode = mode
        self._fault_reason = fault_reason
        self._status_counter = 0
        self._margin_counter = 0
        self._inputs_counter = 0
        self._rejects_at_last_beat = 0
        self._trajectory_errors_at_beat = 0
        self._bus_errors_at_beat = 0
        self._tx_errors_at_beat = 0
        # Workspace margin for station keeping (motion.margin), built a walk step
        # per margin tick so every tick stays short (see MARGIN_STEPS_PER_TICK).
        self._margin = IncrementalMargin(
            kin, pose6_to_se3((*cfg.arm.mount.xyz, *cfg.arm.mount.rpy))
        )

    def status_bits(self, now: float) -> Status:
        inputs, edge = self.inputs, self.edge
        bits = Status(0)
        if inputs.stale("master", now):
            bits |= Status.MASTER_STALE
        if inputs.stale("feedback", now):
            bits |= Status.FEEDBACK_STALE
        if inputs.stale("nav", now):
            bits |= Status.NAV_STALE
        if edge.stats.rejected_total != self._rejects_at_last_beat:
            bits |= Status.INPUT_REJECTED
        if edge.tx_faults or edge.stats.tx_errors != self._tx_errors_at_beat:
            bits |= Status.TX_ERROR
        if edge.bus_faults or edge.stats.bus_errors != self._bus_errors_at_beat:
            bits |= Status.BUS_ERROR
        if not inputs.deadman_pressed:
            bits |= Status.DEADMAN_RELEASED
        if inputs.arm_fault:
            bits |= Status.ARM_FAULT
        if self._mode() == Mode.FAULT:
            bits |= Status.FAULT_LATCHED
        if self.output.command_q is None:
            bits |= Status.NO_POSITION
        ctl = self.controller
        if not ctl.predictor.ready:
            bits |= Status.PREDICTOR_NOT_READY
        if ctl.engaged and ctl.target is not None:
            if ctl.target.saturated:
                bits |= Status.COMP_SATURATED
            if not ctl.target.converged:
                bits |= Status.IK_NOT_CONVERGED
        if (ctl.engaged and ctl.blend.fading(now)) or self.bypass.returning:
            bits |= Status.COMP_FADING
        if ctl.trajectory_errors != self._trajectory_errors_at_beat:
            bits |= Status.TRAJECTORY_ERROR
        return bits | (Status.LIMIT_CLAMPED if self.output.clamped_since_beat else Status(0))

    def tick(self, now: float) -> None:
        """One beat: DAEMON_STATUS, DAEMON_INPUTS, COMP_MARGIN, then the new baselines."""
        self.edge.supervise()
        bits = self.status_bits(now)
        rejects = self.edge.stats.rejected_total
        ages = [self._age_field(s, now) for s in ("master", "feedback", "nav")]
        frame_id, payload = self.codec.encode(
            "status",
            [
                float(self._mode()),
                float(int(bits) & 0xFFFF),
                *ages,
                float(min(255, rejects - self._rejects_at_last_beat)),
            ],
            self._status_counter,
        )
        self._status_counter = (self._status_counter + 1) % 16
        self.edge.send(self.cfg.can.status.bus, frame_id, payload)
        self._inputs_tick(now)
        self._send_margin()
        self._rejects_at_last_beat = rejects
        self._trajectory_errors_at_beat = self.controller.trajectory_errors
        self._bus_errors_at_beat = self.edge.stats.bus_errors
        self._tx_errors_at_beat = self.edge.stats.tx_errors
        self.output.clamped_since_beat = False

    def _inputs_tick(self, now: float) -> None:
        """Send DAEMON_INPUTS: which input frames are missing, one bit per frame role."""
        missing = {role for role, _ in self.inputs.roles_by_name(self.inputs.stale_frames(now))}
        values = [1.0 if role in missing else 0.0 for role, _ in INPUT_BITS]
        frame_id, payload = self.codec.encode("status_inputs", values, self._inputs_counter)
        self._inputs_counter = (self._inputs_counter + 1) % 16
        self.edge.send(self.cfg.can.status.bus, frame_id, payload)

    @property
    def margin(self) -> Margin | None:
        """The latest complete workspace margin (None when not holding the tool).

        Checked here as well as in :meth:`margin_tick`: the status tick that
        follows a release must not send the margin the next margin tick drops.
        """
        return None if self._held_q() is None else self._margin.margin

    def _held_q(self) -> list[float] | None:
        """The commanded joints while holding the tool (the margin's start), else None."""
        return self.output.command_q if self.controller.engaged else None

    def margin_tick(self, now: float) -> None:
        """One slice of the margin walk while holding the tool; otherwise drop the margin."""
        command_q = self._held_q()
        if command_q is not None:
            self._margin.advance(command_q, MARGIN_STEPS_PER_TICK)
        elif not self._margin.empty:
            self._margin.reset()

    def _send_margin(self) -> None:
        """Send COMP_MARGIN: the latest complete margin, or "none known"."""
        m = self.margin
        values = (
            [0.0] * 6 + [float(NO_AXIS)]
            if m is None
            else [*m.per_axis()[:3], *m.correction_m(), float(m.closest_code())]
        )
        frame_id, payload = self.codec.encode("status_margin", values, self._margin_counter)
        self._margin_counter = (self._margin_counter + 1) % 16
        self.edge.send(self.cfg.can.status.bus, frame_id, payload)

    def _age_field(self, stream: str, now: float) -> float:
        a = self.inputs.age(stream, now)
        return AGE_SATURATION_S if a is None else min(max(a, 0.0), AGE_SATURATION_S)

    def snapshot(
        self,
        now: float,
        watchdog: WatchdogGate,
        sources: Mapping[str, Callable[[], dict[str, Any]]],
        timing: Mapping[str, TaskTiming],
        gc_pauses: GcPauses,
    ) -> dict[str, Any]:
        """Everything an operator wants to see, as plain data (status socket, tests)."""
        inputs, out, edge = self.inputs, self.output, self.edge
        mode = self._mode()
        bits = self.status_bits(now)
        return {
            "mode": mode.name.lower(),
            "faults": status_names(int(bits)),
            "fault_reason": self._fault_reason(),
            "input_age_s": {
                s: (None if (a := inputs.age(s, now)) is None else round(a, 4)) for s in INPUT_ROLES
            },
            "stale_frames": [
                {"frame": name, "id": f"{self.codec.specs[role].frame_id:#05x}"}
                for role, name in inputs.roles_by_name(inputs.stale_frames(now))
            ],
            "deadman": {"wired": inputs.deadman.wired, "pressed": inputs.deadman_pressed},
            "bypass_holding": mode == Mode.BYPASS and self.bypass.hold,
            "command_tx_outage": out.tx_outage,
            "bus_faults": dict(edge.bus_faults),
            "tx_faults": dict(edge.tx_faults),
            "rejected": dict(sorted(edge.stats.rejected.items())),
            "frames": {
                "received": edge.stats.received,
                "accepted": edge.stats.accepted,
                "sent": edge.stats.sent,
                "tx_errors": edge.stats.tx_errors,
                "bus_errors": edge.stats.bus_errors,
            },
            "clamped": dict(zip(self.cfg.arm.joint_names, out.clamp_count, strict=True)),
            "command_q": None if out.command_q is None else [round(q, 5) for q in out.command_q],
            "saturated": Status.COMP_SATURATED.name in status_names(int(bits)),
            "returning_to_master": self.bypass.returning,
            "margin": None if self.margin is None else self.margin.as_dict(),
            "predictor": self.controller.snapshot(now),
            "watchdog_pings": watchdog.pings,
            **{name: source() for name, source in sources.items()},
            "tasks": {name: t.summary() for name, t in timing.items()},
            "gc": gc_pauses.summary(),
        }
