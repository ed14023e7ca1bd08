"""The daemon core: buses, input ages, modes, bypass, heartbeat, clean shutdown.

All control work happens on the asyncio loop thread: record callbacks from the
CAN edge and periodic tasks on the injected clock. State is shared by
latest-value handoff (plain attributes written by one task, read by another);
there are no queues that can grow and no locks held across awaits.
"""

from __future__ import annotations

import asyncio
import dataclasses
from collections.abc import Callable, Coroutine, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import structlog

from orion_daemon.can.codec import Codec, CounterCheck
from orion_daemon.can.edge import CanEdge
from orion_daemon.config.model import BusConfig, Config
from orion_daemon.config.tunables import TUNABLES, TunableSpec
from orion_daemon.core.modes import INITIAL_MODE, Mode, Status, status_names, transition_refusal
from orion_daemon.core.records import (
    ArmFeedbackAux,
    ArmFeedbackHalf,
    MasterArmHalf,
    MasterAux,
    NavKind,
    NavSample,
    Record,
)
from orion_daemon.motion.compensation import pose6_to_se3
from orion_daemon.motion.controller import Controller
from orion_daemon.motion.kinematics import arm_kinematics
from orion_daemon.motion.margin import NO_AXIS, IncrementalMargin, Margin
from orion_daemon.motion.trajectory import TrajectoryStep
from orion_daemon.runtime.clock import Clock
from orion_daemon.runtime.notify import SystemdNotifier, WatchdogGate
from orion_daemon.runtime.params import ParamRegistry, Tunable
from orion_daemon.runtime.timing import GcPauses, TaskTiming, run_periodic

INPUT_ROLES: Mapping[str, tuple[str, ...]] = {
    "master": ("master_a", "master_b", "master_aux"),
    "feedback": ("feedback_a", "feedback_b", "feedback_aux"),
    "nav": ("nav_pos_xy", "nav_pos_z", "nav_attitude", "nav_velocity"),
}
STAGGER_S = 20e-6  # between the deadlines of consecutive tasks (Daemon.phases)
AGE_SATURATION_S = 2.55  # what the heartbeat's 8-bit age field can carry
#: Margin walk steps per status tick: each is two Jacobians, a few FKs and 6×6
#: solves; the twelve walks take some 10-30 steps each, so a complete margin is
#: rebuilt every few seconds at the 10 Hz status rate (the vehicle's drift is slow).
MARGIN_STEPS_PER_TICK = 6


class _Shutdown(Exception):
    """Raised inside the task group to end it when a stop is requested."""


@dataclass(frozen=True, slots=True)
class ModeResult:
    ok: bool
    mode: Mode
    message: str


class Daemon:
    """One orion-daemon instance. ``run()`` until ``stop`` is set."""

    def __init__(
        self,
        cfg: Config,
        clock: Clock,
        *,
        buses: Mapping[str, BusConfig] | None = None,
        log: Any = None,
        notifier: SystemdNotifier | None = None,
        stagger: bool = False,
    ) -> None:
        self.cfg = cfg
        self.stagger = stagger
        self.clock = clock
        self.log = log or structlog.get_logger("orion.daemon")
        self.codec = Codec.from_config(cfg)
        self.limits = cfg.arm.joints
        streams = {"master": cfg.can.master, "feedback": cfg.can.feedback, "nav": cfg.can.nav}
        self.timeouts = {name: s.timeout_s for name, s in streams.items()}
        resync = {
            self.codec.frame_id(role): self.timeouts[stream]
            for stream, roles in INPUT_ROLES.items()
            for role in roles
        }
        listen: dict[str, list[str]] = {}
        for stream, roles in INPUT_ROLES.items():
            listen.setdefault(streams[stream].bus, []).extend(roles)
        self.edge = CanEdge(
            buses if buses is not None else cfg.can.buses,
            self.codec,
            clock.now,
            self.on_record,
            listen,
            counters=CounterCheck(resync),
            reject_log_interval_s=cfg.can.reject_log_interval_s,
            log=self.log.bind(component="can"),
        )
        self.mode = INITIAL_MODE
        # Latest inputs (None until first received).
        self.last_input_t: dict[str, float | None] = {"master": None, "feedback": None, "nav": None}
        self.master_q: list[float | None] = [None] * 6
        self.master_jaw: float | None = None
        self.master_comp_request = False
        self.feedback_q: list[float | None] = [None] * 6
        self.feedback_jaw: float | None = None
        self.arm_fault = 0
        # Latest measured world->vehicle pose axes, for viewers (telemetry.sample).
        self.nav_pose: list[float | None] = [None] * 6
        # What was last commanded (None until a position source exists).
        self.command_q: list[float] | None = None
        self.command_jaw: float | None = None
        self._tx_counter: dict[str, int] = {"command_a": 0, "command_b": 0, "command_aux": 0}
        self._status_counter = 0
        self._margin_counter = 0
        # Counters and per-beat condition bits.
        self.clamp_count = [0] * 6
        self.commands_sent = 0
        self._beat_bits = Status(0)
        self._rejects_at_last_beat = 0
        self.fault_reason: str | None = None
        self.timing = {
            "predictor": TaskTiming("predictor", 1.0 / cfg.tasks.predictor_hz),
            "compensation": TaskTiming("compensation", 1.0 / cfg.tasks.compensation_hz),
            "command": TaskTiming("command", 1.0 / cfg.tasks.command_hz),
            "status": TaskTiming("status", 1.0 / cfg.tasks.status_hz),
        }
        self.gc_pauses = GcPauses()
        self.nav_samples = 0
        self.started = False
        self.kin = arm_kinematics(cfg)
        # Workspace margin for station keeping (motion.margin), built a few walk
        # steps per status tick so the tick stays short (see MARGIN_STEPS_PER_TICK).
        self._margin = IncrementalMargin(
            self.kin, pose6_to_se3((*cfg.arm.mount.xyz, *cfg.arm.mount.rpy))
        )
        mount = cfg.arm.mount
        self.controller = Controller(
            self.kin,
            cfg.arm.joints,
            pose6_to_se3((*mount.xyz, *mount.rpy)),
            cfg.predictor,
            cfg.compensation,
            1.0 / cfg.tasks.command_hz,
            1.0 / cfg.tasks.compensation_hz,
        )
        # compensated -> bypass: converging on the master before passing it through.
        self.returning = False
        self._master_prev: tuple[float, np.ndarray] | None = None  # (t, q) for a velocity
        self._master_vel = np.zeros(6)
        self._trajectory_errors_at_beat = 0
        self._bus_errors_at_beat = 0
        self._params = ParamRegistry()
        self._register_params()
        # systemd: READY once running, STATUS on mode changes, WATCHDOG only from
        # the command-output task (a stalled control loop stops the pings).
        self.notifier = notifier if notifier is not None else SystemdNotifier({})
        self.watchdog = WatchdogGate(self.notifier)
        self.snapshot_sources: dict[str, Callable[[], dict[str, Any]]] = {}

    # ------------------------------------------------------------ inputs
    def age(self, stream: str, now: float | None = None) -> float | None:
        t = self.last_input_t[stream]
        if t is None:
            return None
        return (self.clock.now() if now is None else now) - t

    def stale(self, stream: str, now: float | None = None) -> bool:
        a = self.age(stream, now)
        return a is None or a > self.timeouts[stream]

    def on_record(self, rec: Record) -> None:
        """Sink for the CAN edge: called on the loop thread for every accepted frame."""
        if isinstance(rec, MasterArmHalf):
            self.last_input_t["master"] = rec.t
            self.master_q[rec.first_joint : rec.first_joint + 3] = rec.q
            if rec.first_joint == 3:
                self._note_master_velocity(rec.t)
            if self.mode == Mode.BYPASS and not self.returning:
                self._bypass_joints(rec.first_joint, rec.q)
        elif isinstance(rec, MasterAux):
            self.last_input_t["master"] = rec.t
            self.master_jaw = rec.jaw
            switched = rec.comp_request != self.master_comp_request
            self.master_comp_request = rec.comp_request
            if switched and self.cfg.operator.comp_switch:
                self._on_comp_switch(rec.comp_request)
            self._bypass_jaw(rec.jaw)  # the jaw follows the master in every mode
        elif isinstance(rec, ArmFeedbackHalf):
            self.last_input_t["feedback"] = rec.t
            self.feedback_q[rec.first_joint : rec.first_joint + 3] = rec.q
        elif isinstance(rec, ArmFeedbackAux):
            self.last_input_t["feedback"] = rec.t
            self.feedback_jaw = rec.jaw
            self.arm_fault = rec.arm_fault
            if rec.arm_fault and self.mode != Mode.FAULT:
                # The arm's own controller is in fault: stop planning motion for it
                # (a planned stop, then hold) until an operator resets.
                self.latch_fault(f"arm reports fault bits {rec.arm_fault:#x}")
        elif isinstance(rec, NavSample):
            self.last_input_t["nav"] = rec.t
            self.nav_samples += 1
            if rec.kind is NavKind.POSE:
                for axis, value in zip(rec.axes, rec.values, strict=True):
                    self.nav_pose[axis] = value
            self.on_nav(rec)

    def on_nav(self, sample: NavSample) -> None:
        self.controller.nav_in(sample)

    def _on_comp_switch(self, on: bool) -> None:
        if on and self.mode == Mode.BYPASS:
            self.request_mode(Mode.COMPENSATED)
        elif not on and self.mode == Mode.COMPENSATED:
            self.request_mode(Mode.BYPASS)

    def master_vector(self) -> np.ndarray | None:
        """The master arm's joint vector clamped into the limits, or None if incomplete."""
        if None in self.master_q:
            return None
        return np.array(
            [lim.clamp(float(q)) for lim, q in zip(self.limits, self.master_q, strict=True)]  # type: ignore[arg-type]
        )

    def _note_master_velocity(self, t: float) -> None:
        q = self.master_vector()
        if q is None:
            return
        if self._master_prev is not None and t > self._master_prev[0]:
            v = (q - self._master_prev[1]) / (t - self._master_prev[0])
            vmax = np.array([lim.velocity for lim in self.limits])
            self._master_vel = np.clip(v, -vmax, vmax)
        self._master_prev = (t, q)

    # ------------------------------------------------------------ bypass
    def _clamp(self, i: int, q: float) -> float:
        lim = self.limits[i]
        c = lim.clamp(q)
        if c != q:
            self.clamp_count[i] += 1
            self._beat_bits |= Status.LIMIT_CLAMPED
        return c

    def _ensure_command(self) -> list[float] | None:
        if self.command_q is None:
            src = self.master_q if None not in self.master_q else self.feedback_q
            if None in src:
                return None
            self.command_q = [self._clamp(i, float(q)) for i, q in enumerate(src)]  # type: ignore[arg-type]
        return self.command_q

    def _bypass_joints(self, first: int, q: tuple[float, ...]) -> None:
        clamped = [self._clamp(first + i, v) for i, v in enumerate(q)]
        cmd = self._ensure_command()
        if cmd is None:
            # Only part of the vector is known: send this half, keep the rest unknown.
            role = "command_a" if first == 0 else "command_b"
            self._send(role, clamped)
            return
        cmd[first : first + 3] = clamped
        self._send("command_a" if first == 0 else "command_b", clamped)

    def _bypass_jaw(self, jaw: float) -> None:
        self.command_jaw = self.cfg.arm.jaw.clamp(jaw)
        self._send("command_aux", [self.command_jaw])

    # ------------------------------------------------------------ output
    def _send(self, role: str, values: list[float]) -> None:
        counter = self._tx_counter[role]
        self._tx_counter[role] = (counter + 1) % 16
        frame_id, payload = self.codec.encode(role, [*values, float(self.mode)], counter)
        self.edge.send(self.cfg.can.command.bus, frame_id, payload)
        self.commands_sent += 1

    def send_full_command(self, q: list[float], jaw: float | None) -> None:
        """Send a whole joint vector (both halves, then the jaw) in one tick."""
        self._send("command_a", q[0:3])
        self._send("command_b", q[3:6])
        if jaw is not None:
            self._send("command_aux", [jaw])

    def command_tick(self, now: float) -> None:
        """Command-output task at the command rate.

        Bypass: nothing while master frames flow (they are passed on as they
        arrive), the last position when the master is stale, and after leaving
        compensation a jerk-limited return onto the master before passthrough.
        Compensated and hold: one ruckig step. Fault: a planned stop, then hold.
        """
        self.watchdog.kick(now)
        if self.mode == Mode.BYPASS:
            if self.returning:
                self._return_to_master(now)
                return
            if not self.stale("master", now):
                return  # bypass commands go out as master frames arrive
            cmd = self._ensure_command()
            if cmd is not None:
                self.send_full_command(cmd, self.command_jaw)
            return
        if self.command_q is None:
            return
        if self.mode in (Mode.COMPENSATED, Mode.HOLD):
            self._send_step(self.controller.output_tick(now))
        else:  # FAULT
            self._send_step(self.controller.trajectory.step_stop())

    def _send_step(self, step: TrajectoryStep) -> None:
        self.command_q = list(step.q)
        self.send_full_command(self.command_q, self.command_jaw)

    def _return_to_master(self, now: float) -> None:
        master = self.master_vector()
        if master is None or self.stale("master", now):
            self._send_step(self.controller.trajectory.step_stop())
            return
        step = self.controller.track(master)
        self._send_step(step)
        err = max(abs(a - b) for a, b in zip(step.q, master, strict=True))
        still = max(abs(v) for v in step.v) < 1e-4
        if err < self.controller.params.return_tolerance_rad and still:
            self.returning = False
            self.log.info("bypass_passthrough", joint_error_rad=round(err, 5))

    # ------------------------------------------------------------ status
    def status_bits(self, now: float) -> Status:
        bits = Status(0)
        if self.stale("master", now):
            bits |= Status.MASTER_STALE
        if self.stale("feedback", now):
            bits |= Status.FEEDBACK_STALE
        if self.stale("nav", now):
            bits |= Status.NAV_STALE
        if self.edge.stats.rejected_total != self._rejects_at_last_beat:
            bits |= Status.INPUT_REJECTED
        if self.edge.stats.tx_errors:
            bits |= Status.TX_ERROR
        if self.edge.stats.bus_errors != self._bus_errors_at_beat:
            bits |= Status.BUS_ERROR
        if self.arm_fault:
            bits |= Status.ARM_FAULT
        if self.mode == Mode.FAULT:
            bits |= Status.FAULT_LATCHED
        if self.command_q is None:
            bits |= Status.NO_POSITION
        ctl = self.controller
        if not ctl.predictor.ready:
            bits |= Status.PREDICTOR_NOT_READY
        if ctl.engaged and ctl.target is not None:
            if ctl.target.saturated:
                bits |= Status.COMP_SATURATED
            if not ctl.target.converged:
                bits |= Status.IK_NOT_CONVERGED
        if (ctl.engaged and ctl.blend.fading(now)) or self.returning:
            bits |= Status.COMP_FADING
        if ctl.trajectory_errors != self._trajectory_errors_at_beat:
            bits |= Status.TRAJECTORY_ERROR
        return bits | self._beat_bits

    def status_tick(self, now: float) -> None:
        self.edge.supervise()
        bits = self.status_bits(now)
        rejects = self.edge.stats.rejected_total
        ages = [self._age_field(s, now) for s in ("master", "feedback", "nav")]
        frame_id, payload = self.codec.encode(
            "status",
            [
                float(self.mode),
                float(int(bits) & 0xFFFF),
                *ages,
                float(min(255, rejects - self._rejects_at_last_beat)),
            ],
            self._status_counter,
        )
        self._status_counter = (self._status_counter + 1) % 16
        self.edge.send(self.cfg.can.status.bus, frame_id, payload)
        self._margin_tick()
        self._rejects_at_last_beat = rejects
        self._trajectory_errors_at_beat = self.controller.trajectory_errors
        self._bus_errors_at_beat = self.edge.stats.bus_errors
        self._beat_bits = Status(0)

    @property
    def margin(self) -> Margin | None:
        """The latest complete workspace margin (None when not holding the tool)."""
        return self._margin.margin

    def _margin_tick(self) -> None:
        """Refresh one axis of the workspace margin and send COMP_MARGIN."""
        if self.controller.engaged and self.command_q is not None:
            self._margin.advance(self.command_q, MARGIN_STEPS_PER_TICK)
        elif self._margin.margin is not None or self._margin._walk is not None:
            self._margin.reset()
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
        a = self.age(stream, now)
        return AGE_SATURATION_S if a is None else min(max(a, 0.0), AGE_SATURATION_S)

    def snapshot(self) -> dict[str, Any]:
        """Everything an operator wants to see, as plain data (status socket, tests)."""
        now = self.clock.now()
        bits = self.status_bits(now)
        return {
            "mode": self.mode.name.lower(),
            "faults": status_names(int(bits)),
            "fault_reason": self.fault_reason,
            "input_age_s": {
                s: (None if (a := self.age(s, now)) is None else round(a, 4))
                for s in self.last_input_t
            },
            "rejected": dict(sorted(self.edge.stats.rejected.items())),
            "frames": {
                "received": self.edge.stats.received,
                "accepted": self.edge.stats.accepted,
                "sent": self.edge.stats.sent,
                "tx_errors": self.edge.stats.tx_errors,
                "bus_errors": self.edge.stats.bus_errors,
            },
            "clamped": dict(zip(self.cfg.arm.joint_names, self.clamp_count, strict=True)),
            "command_q": None if self.command_q is None else [round(q, 5) for q in self.command_q],
            "saturated": Status.COMP_SATURATED.name in status_names(int(bits)),
            "returning_to_master": self.returning,
            "margin": None if self.margin is None else self.margin.as_dict(),
            "predictor": self.controller.snapshot(now),
            "watchdog_pings": self.watchdog.pings,
            **{name: source() for name, source in self.snapshot_sources.items()},
            "tasks": {name: t.summary() for name, t in self.timing.items()},
            "gc": self.gc_pauses.summary(),
        }

    # ------------------------------------------------------------ modes
    def request_mode(self, target: Mode) -> ModeResult:
        refusal = transition_refusal(self.mode, target)
        if refusal is None:
            refusal = self.guard(target)
        if refusal is not None:
            self.log.info("mode_refused", mode=self.mode.name, target=target.name, reason=refusal)
            return ModeResult(False, self.mode, refusal)
        previous = self.mode
        self.mode = target
        self.on_mode_change(previous, target)
        self.log.info("mode_changed", previous=previous.name, mode=target.name)
        self.notifier.status(f"mode {target.name.lower()}")
        return ModeResult(True, self.mode, f"{previous.name.lower()} -> {target.name.lower()}")

    def guard(self, target: Mode) -> str | None:
        """Conditions beyond the transition table."""
        now = self.clock.now()
        if target in (Mode.COMPENSATED, Mode.HOLD) and self._ensure_command() is None:
            return "no arm position known yet (no master or feedback frames)"
        if target == Mode.COMPENSATED:
            if self.master_vector() is None or self.stale("master", now):
                return "master arm is stale"
            if self.stale("nav", now):
                return "navigation is stale"
            if not self.controller.predictor.ready or self.controller.prediction is None:
                return "predictor not ready (too few navigation fixes)"
        return None

    def on_mode_change(self, previous: Mode, target: Mode) -> None:
        """Entry actions: every one starts from the output's current state (bumpless)."""
        ctl = self.controller
        now = self.clock.now()
        if self.command_q is None:
            return
        was_tracking = ctl.engaged or self.returning or previous in (Mode.HOLD, Mode.FAULT)
        if was_tracking:
            q, v = ctl.trajectory.state[0], ctl.trajectory.state[1]
            q_now, v_now = np.array(q), np.array(v)
        else:
            q_now, v_now = np.array(self.command_q), self._master_vel.copy()
        if target == Mode.COMPENSATED:
            self.returning = False
            ctl.engage(now, q_now, v_now, hold=False)
        elif target == Mode.HOLD:
            self.returning = False
            if not self.stale("nav", now) and ctl.predicted_vehicle() is not None:
                ctl.engage(now, q_now, v_now, hold=True)
            else:
                ctl.engage_joint_hold(q_now, v_now)
        elif target == Mode.BYPASS:
            ctl.disengage()
            self.returning = previous != Mode.BYPASS
            if self.returning and not was_tracking:
                ctl.reset_output(q_now, v_now)
        elif target == Mode.FAULT:
            ctl.disengage()
            self.returning = False
            if not was_tracking:
                ctl.reset_output(q_now, v_now)

    def relatch(self) -> ModeResult:
        """Re-latch ``P_0`` to the current prediction; the target moves back onto the master."""
        if self.mode != Mode.COMPENSATED:
            return ModeResult(False, self.mode, "not in compensated mode")
        if not self.controller.relatch():
            return ModeResult(False, self.mode, "no vehicle prediction to latch")
        self.log.info("compensation_relatched")
        return ModeResult(True, self.mode, "compensation reference re-latched")

    def params(self) -> ParamRegistry:
        """The tunable parameters (see orion_daemon.runtime.params)."""
        return self._params

    def latch_fault(self, reason: str) -> None:
        previous = self.mode
        self.mode = Mode.FAULT
        self.fault_reason = reason
        self.on_mode_change(previous, Mode.FAULT)
        self.log.error("fault_latched", reason=reason, previous=previous.name)
        self.notifier.status(f"mode fault: {reason}")

    def reset_fault(self) -> ModeResult:
        if self.mode != Mode.FAULT:
            return ModeResult(False, self.mode, "no fault is latched")
        if self.arm_fault:
            return ModeResult(
                False, self.mode, f"the arm still reports fault bits {self.arm_fault:#x}"
            )
        self.mode = Mode.HOLD
        self.fault_reason = None
        self.on_mode_change(Mode.FAULT, Mode.HOLD)
        self.log.info("fault_reset", mode=self.mode.name)
        self.notifier.status("mode hold")
        return ModeResult(True, self.mode, "fault reset; holding")

    # ------------------------------------------------------------ lifecycle
    def open(self) -> None:
        """Open every bus (BusError on failure)."""
        self.edge.open()

    def predictor_tick(self, now: float) -> None:
        self.controller.predictor_tick(now, not self.stale("nav", now))

    def compensation_tick(self, now: float) -> None:
        master = self.master_vector()
        fresh = master is not None and not self.stale("master", now)
        self.controller.compensation_tick(
            now, master, not self.stale("nav", now), self._master_vel if fresh else None
        )

    def tasks(self) -> dict[str, Any]:
        """Periodic tasks on independent timers: name -> tick function."""
        return {
            "predictor": self.predictor_tick,
            "compensation": self.compensation_tick,
            "command": self.command_tick,
            "status": self.status_tick,
        }

    def phases(self) -> dict[str, float]:
        """Offset of each task's deadlines from the shared origin, seconds.

        Staggered (the real daemon): the tasks fall due a few microseconds
        apart, command first, then predictor, compensation (it reads the fresh
        prediction) and status. Ties between equal deadlines are broken by the
        loop's timer heap in no particular order, so with equal deadlines a
        command tick could wait behind the IK solve; microsecond offsets fix
        the order and still let one wake-up serve them all (offsets of a
        fraction of the period cost a wake-up per task: with no inputs, at
        SCHED_FIFO, 10 s from /proc on a busy 2-core machine, 1.8-1.9 % of one
        core against 2.2-2.7 %; ``tools/bench_realtime.py`` prints it as
        ``no_inputs``). Unstaggered (virtual time, where a
        tick takes no time, and replay, which counts ``k·period`` from the
        origin) every task falls due at ``k·period``.
        """
        order = ("command", "predictor", "compensation", "status")
        return {name: (i * STAGGER_S if self.stagger else 0.0) for i, name in enumerate(order)}

    def _register_params(self) -> None:
        """Every tunable of the config's table, read from and applied to the live sections.

        A change is applied by replacing the section with ``dataclasses.replace``
        and running its ``check()``, the same validation the config file gets.
        """
        ctl = self.controller

        sections: dict[str, Callable[[], object]] = {
            "predictor": lambda: ctl.predictor_cfg,
            "predictor.paper": lambda: ctl.predictor_cfg.paper,
            "predictor.kalman": lambda: ctl.predictor_cfg.kalman,
            "compensation": lambda: ctl.params,
        }

        def get(spec: TunableSpec) -> Callable[[], Any]:
            section = sections[spec.section]
            return lambda: getattr(section(), spec.field)

        def apply(spec: TunableSpec) -> Callable[[Any], None]:
            def set_value(value: Any) -> None:
                changes = {spec.field: value}
                if spec.section == "compensation":
                    params = dataclasses.replace(ctl.params, **changes)
                    params.check()
                    ctl.params = params
                elif spec.section == "predictor.paper":
                    ctl.set_paper_params(**changes)
                elif self.mode == Mode.COMPENSATED:
                    raise ValueError(
                        f"{spec.name}: cannot change while compensating (a new predictor "
                        "needs warm-up; bypass first)"
                    )
                elif spec.section == "predictor.kalman":
                    kalman = dataclasses.replace(ctl.predictor_cfg.kalman, **changes)
                    kalman.check()
                    ctl.set_predictor(dataclasses.replace(ctl.predictor_cfg, kalman=kalman))
                else:
                    cfg = dataclasses.replace(ctl.predictor_cfg, **{spec.field: value})
                    cfg.check()
                    ctl.set_predictor(cfg)

            return set_value

        for spec in TUNABLES:
            self._params.register(Tunable(spec, get(spec), apply(spec)))

    async def run(
        self,
        stop: asyncio.Event,
        *,
        receive: bool = True,
        services: Sequence[Callable[[], Coroutine[Any, Any, None]]] = (),
    ) -> None:
        """Run every task until ``stop`` is set; any task error ends the daemon.

        With ``receive=False`` the caller delivers frames (virtual time: pump).
        ``services`` (e.g. the control socket) run in the same task group: they
        end with the daemon, and a crash of one ends the daemon.
        """
        if not self.edge.is_open:
            self.open()
        if receive:
            self.edge.start(asyncio.get_running_loop())
        self.started = True
        self.gc_pauses.install()
        # Config valid (we were built from it), every bus open and receiving.
        self.notifier.ready(f"mode {self.mode.name.lower()}")
        self.log.info(
            "daemon_started",
            mode=self.mode.name,
            buses={n: f"{b.interface}:{b.channel}" for n, b in self.edge.bus_configs.items()},
        )
        try:
            origin = self.clock.now()
            phases = self.phases()
            async with asyncio.TaskGroup() as tg:
                for name, tick in self.tasks().items():
                    periodic = run_periodic(
                        self.clock, self.timing[name], tick, origin=origin, phase_s=phases[name]
                    )
                    tg.create_task(periodic, name=name)
                for service in services:
                    tg.create_task(service())
                tg.create_task(self._wait_stop(stop), name="stop")
        except* _Shutdown:
            pass
        finally:
            self.gc_pauses.remove()
            self.shutdown()

    async def _wait_stop(self, stop: asyncio.Event) -> None:
        await stop.wait()
        raise _Shutdown

    def shutdown(self) -> None:
        """Last command holds position, buses closed. Idempotent."""
        if not self.edge.is_open:
            return
        self.notifier.stopping(f"stopping in mode {self.mode.name.lower()}")
        cmd = self._ensure_command()
        if cmd is not None:
            self.send_full_command(cmd, self.command_jaw)
        self.log.info("daemon_stopped", mode=self.mode.name, commands_sent=self.commands_sent)
        self.edge.close()
