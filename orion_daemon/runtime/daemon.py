"""The daemon core: the mode machine, the periodic tasks and the lifecycle.

:class:`Daemon` wires its parts together and owns what they share: the mode
(bypass, compensated, hold, fault), the latched fault's reason and a requested
stop. The parts, each owning its own state:

* :class:`~orion_daemon.runtime.inputs.Inputs`: latest input values and per-frame ages;
* :class:`~orion_daemon.runtime.output.CommandOutput`: the command and its sets on the bus;
* :class:`~orion_daemon.runtime.bypass.Bypass`: passthrough, holding, the join, TX failures;
* :class:`~orion_daemon.runtime.heartbeat.Heartbeat`: status bits, status frames, snapshot;
* :class:`~orion_daemon.runtime.stop.PlannedStop`: a requested stop, bounded in time;
* :func:`~orion_daemon.runtime.params.register_tunables`: the live tunables;
* :func:`~orion_daemon.runtime.timing.task_phases`: when each task falls due.

All control work happens on the asyncio loop thread: record callbacks from the
CAN edge and periodic tasks on the injected clock. State is shared by
latest-value handoff (plain attributes written by one task, read by another);
there are no queues that can grow and no locks held across awaits.

Safety rules kept here (docs/can-frames.md has the operator's view; the input,
output and bypass rules are in their modules):

* Every degraded path is a planned motion: a stale master, a released
  deadman, a command TX outage and a stop request bring the command to rest
  through the jerk-limited stage and hold it; every recovery (master fresh
  again, deadman pressed, TX back) joins the master through the same stage.
* A released deadman ends compensation (planned stop, hold); compensation is
  re-entered only on request. An arm reporting fault bits latches FAULT until
  an operator resets it, and a reset is refused while the arm still reports.
* Every mode change starts from the output's current state (bumpless), and
  compensated mode is entered only with a known position, the deadman
  pressed, a fresh master and navigation and a ready predictor.
* A stop request waits at most ``EXIT_STOP_MAX_S`` for the planned stop, then
  sends the last command once more and closes the buses.
"""

from __future__ import annotations

import asyncio
from collections.abc import Callable, Coroutine, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import structlog

from orion_daemon.can.codec import Codec
from orion_daemon.can.edge import CanEdge
from orion_daemon.config.model import BusConfig, Config
from orion_daemon.core.modes import INITIAL_MODE, Mode, Status, transition_refusal
from orion_daemon.core.records import ArmFeedbackAux, MasterArmHalf, MasterAux, NavSample, Record
from orion_daemon.motion.compensation import pose6_to_se3
from orion_daemon.motion.controller import Controller
from orion_daemon.motion.kinematics import arm_kinematics
from orion_daemon.motion.margin import Margin
from orion_daemon.runtime.bypass import Bypass
from orion_daemon.runtime.clock import Clock
from orion_daemon.runtime.heartbeat import MARGIN_STEPS_PER_TICK, Heartbeat
from orion_daemon.runtime.inputs import INPUT_ROLES, Inputs
from orion_daemon.runtime.notify import SystemdNotifier, WatchdogGate
from orion_daemon.runtime.output import CommandOutput
from orion_daemon.runtime.params import ParamRegistry, register_tunables
from orion_daemon.runtime.parts import PartAttr
from orion_daemon.runtime.stop import EXIT_STOP_MAX_S, PlannedStop
from orion_daemon.runtime.timing import GcPauses, run_periodic, task_phases, task_timings

__all__ = ["EXIT_STOP_MAX_S", "INPUT_ROLES", "MARGIN_STEPS_PER_TICK", "Daemon", "ModeResult"]


class _Shutdown(Exception):
    """Raised inside the task group to end it when a stop is requested."""


@dataclass(frozen=True, slots=True)
class ModeResult:
    ok: bool
    mode: Mode
    message: str


class Daemon:
    """One orion-daemon instance. ``run()`` until ``stop`` is set."""

    # Inputs (orion_daemon.runtime.inputs)
    timeouts = PartAttr[dict[str, float]]("inputs")
    master_q = PartAttr[list[float | None]]("inputs")
    feedback_q = PartAttr[list[float | None]]("inputs")
    arm_fault = PartAttr[int]("inputs")
    deadman_pressed = PartAttr[bool]("inputs")
    nav_pose = PartAttr[list[float | None]]("inputs")
    # Command output (orion_daemon.runtime.output)
    command_q = PartAttr[list[float] | None]("output")
    command_jaw = PartAttr[float | None]("output")
    tx_outage = PartAttr[bool]("output")
    commands_sent = PartAttr[int]("output")
    clamp_count = PartAttr[list[int]]("output")
    # Bypass (orion_daemon.runtime.bypass)
    returning = PartAttr[bool]("bypass")
    bypass_hold = PartAttr[bool]("bypass", "hold")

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
        self.deadman = cfg.operator.deadman
        self.inputs = Inputs(cfg, self.codec, clock)
        self.edge = CanEdge.from_config(
            cfg,
            self.codec,
            clock.now,
            self.on_record,
            self.inputs.listen().items(),
            self.inputs.resync(),
            buses=buses,
            log=self.log,
        )
        self.mode = INITIAL_MODE
        self.fault_reason: str | None = None
        self.timing = task_timings(cfg.tasks)
        self.gc_pauses = GcPauses()
        self.started = False
        self.kin = arm_kinematics(cfg)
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
        mode = self._current_mode
        self.output = CommandOutput(cfg, self.codec, self.edge, clock, mode, self.log)
        self.bypass = Bypass(cfg, self.inputs, self.output, self.controller, mode, self._stopping)
        self.planned_stop = PlannedStop(
            clock, self.output, self.bypass, self.controller, mode, self.log
        )
        parts = (self.inputs, self.output, self.bypass, self.controller)
        self.heartbeat = Heartbeat(
            cfg, self.codec, self.edge, self.kin, parts, mode, lambda: self.fault_reason
        )
        self._params = ParamRegistry()
        register_tunables(self._params, self.controller, mode)
        # systemd: READY once running, STATUS on mode changes, WATCHDOG only from
        # the command-output task (a stalled control loop stops the pings).
        self.notifier = notifier if notifier is not None else SystemdNotifier({})
        self.watchdog = WatchdogGate(self.notifier)
        self.snapshot_sources: dict[str, Callable[[], dict[str, Any]]] = {}

    def _current_mode(self) -> Mode:
        return self.mode

    def _stopping(self) -> bool:
        return self.planned_stop.requested

    # ------------------------------------------------------------ inputs
    def age(self, stream: str, now: float | None = None) -> float | None:
        """Age of the stream's stalest required frame ID (None if one was never received)."""
        return self.inputs.age(stream, now)

    def stale(self, stream: str, now: float | None = None) -> bool:
        return self.inputs.stale(stream, now)

    def stale_frames(self, now: float | None = None) -> list[str]:
        """DBC names of the input frames missing (older than their stream's timeout)."""
        return self.inputs.stale_frames(now)

    def master_vector(self) -> np.ndarray | None:
        """The master arm's joint vector clamped into the limits, or None if incomplete."""
        return self.inputs.master_vector()

    def on_record(self, rec: Record) -> None:
        """Sink for the CAN edge: called on the loop thread for every accepted frame."""
        inputs = self.inputs
        comp_request_before = inputs.master_comp_request
        inputs.accept(rec)
        if isinstance(rec, MasterArmHalf):
            if self.bypass.passthrough(rec.t):
                self.bypass.pass_joints(rec.first_joint, rec.q, rec.t)
        elif isinstance(rec, MasterAux):
            pressed = inputs.deadman.pressed(rec.deadman)
            if pressed != inputs.deadman_pressed:
                self._on_deadman(pressed)
            switched = rec.comp_request != comp_request_before
            if switched and self.cfg.operator.comp_switch:
                self._on_comp_switch(rec.comp_request)
            if self.bypass.passthrough(rec.t):
                self.bypass.pass_jaw(rec.jaw, rec.t)
            elif inputs.deadman_pressed and not (self.mode == Mode.BYPASS and self.bypass.hold):
                # The jaw follows the master in every mode, in the tick's AUX frame.
                self.output.command_jaw = self.cfg.arm.jaw.clamp(rec.jaw)
        elif isinstance(rec, ArmFeedbackAux):
            if rec.arm_fault and self.mode != Mode.FAULT:
                # The arm's own controller is in fault: stop planning motion for it
                # (a planned stop, then hold) until an operator resets.
                self.latch_fault(f"arm reports fault bits {rec.arm_fault:#x}")
        elif isinstance(rec, NavSample):
            self.on_nav(rec)

    def _on_deadman(self, pressed: bool) -> None:
        """Released: planned stop and hold in every mode; compensation ends (re-entered
        only on request). Pressed again: bypass joins the master through the
        jerk-limited stage (the command tick does both)."""
        self.inputs.deadman_pressed = pressed
        if pressed:
            self.log.info("deadman_pressed", mode=self.mode.name)
            return
        self.log.warning("deadman_released", mode=self.mode.name)
        if self.mode in (Mode.COMPENSATED, Mode.HOLD):
            self.request_mode(Mode.BYPASS)

    def on_nav(self, sample: NavSample) -> None:
        self.controller.nav_in(sample)

    def _on_comp_switch(self, on: bool) -> None:
        if on and self.mode == Mode.BYPASS:
            self.request_mode(Mode.COMPENSATED)
        elif not on and self.mode == Mode.COMPENSATED:
            self.request_mode(Mode.BYPASS)

    # ------------------------------------------------------------ output
    def send_full_command(self, q: list[float], jaw: float | None) -> bool:
        """Send a whole joint vector (both halves, then the jaw) as one set: one counter."""
        return self.output.send_full_command(q, jaw)

    def command_tick(self, now: float) -> None:
        """Command-output task at the command rate.

        Bypass: nothing while master frames flow (they are passed on as they
        arrive); a planned stop and hold while the master is unusable (stale,
        deadman released) or commands fail to go out; then a jerk-limited join
        onto the master before passthrough resumes. Compensated and hold: one
        output-stage step. Fault and a requested stop: a planned stop, then hold.
        """
        self.watchdog.kick(now)
        if self.planned_stop.requested:
            self.planned_stop.tick(now)
            return
        if self.mode == Mode.BYPASS:
            self.bypass.tick(now)
            return
        if self.command_q is None:
            return
        if self.mode in (Mode.COMPENSATED, Mode.HOLD):
            self.bypass.send_step(self.controller.output_tick(now))
        else:  # FAULT
            self.bypass.send_step(self.controller.trajectory.step_stop())

    def begin_exit(self) -> None:
        """A stop was requested: the same planned stop as FAULT's, then hold."""
        self.planned_stop.begin()

    # ------------------------------------------------------------ status
    def status_bits(self, now: float) -> Status:
        return self.heartbeat.status_bits(now)

    def status_tick(self, now: float) -> None:
        """The status task: DAEMON_STATUS, DAEMON_INPUTS, COMP_MARGIN (Heartbeat.tick)."""
        self.heartbeat.tick(now)

    def margin_tick(self, now: float) -> None:
        """The margin task: one slice of the workspace-margin walk (Heartbeat.margin_tick)."""
        self.heartbeat.margin_tick(now)

    @property
    def margin(self) -> Margin | None:
        """The latest complete workspace margin (None when not holding the tool)."""
        return self.heartbeat.margin

    def snapshot(self) -> dict[str, Any]:
        """Everything an operator wants to see, as plain data (status socket, tests)."""
        return self.heartbeat.snapshot(
            self.clock.now(), self.watchdog, self.snapshot_sources, self.timing, self.gc_pauses
        )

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
        if (
            target in (Mode.COMPENSATED, Mode.HOLD)
            and self.output.ensure_command(self.inputs) is None
        ):
            return "no arm position known yet (no master or feedback frames)"
        if target in (Mode.COMPENSATED, Mode.HOLD) and not self.deadman_pressed:
            return "deadman released"
        if target == Mode.COMPENSATED:
            if self.master_vector() is None or self.stale("master", now):
                missing = [n for n in self.stale_frames(now) if n in self.inputs.master_names]
                return "master arm is stale" + (f" ({', '.join(missing)})" if missing else "")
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
        was_tracking = (
            ctl.engaged
            or self.returning
            or previous in (Mode.HOLD, Mode.FAULT)
            or (previous == Mode.BYPASS and self.bypass_hold)
        )
        if was_tracking:
            q, v = ctl.trajectory.state[0], ctl.trajectory.state[1]
            q_now, v_now = np.array(q), np.array(v)
        else:
            q_now, v_now = np.array(self.command_q), self.inputs.master_vel.copy()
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
            self.bypass_hold = False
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
        feedback: tuple[float, ...] | None = None
        if None not in self.inputs.feedback_q and not self.stale("feedback", now):
            feedback = tuple(self.inputs.feedback_q)  # type: ignore[arg-type]
        self.controller.compensation_tick(
            now,
            master,
            not self.stale("nav", now),
            self.inputs.master_vel if fresh else None,
            feedback,
        )

    def tasks(self) -> dict[str, Any]:
        """Periodic tasks on independent timers: name -> tick function."""
        return {
            "predictor": self.predictor_tick,
            "compensation": self.compensation_tick,
            "command": self.command_tick,
            "status": self.status_tick,
            "margin": self.margin_tick,
        }

    def phases(self) -> dict[str, float]:
        """Offset of each task's deadlines from the shared origin (timing.task_phases)."""
        return task_phases(self.stagger)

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
        """On a stop request: the planned stop, bounded by EXIT_STOP_MAX_S, then end."""
        await stop.wait()
        self.notifier.stopping(f"stopping in mode {self.mode.name.lower()}")
        self.begin_exit()
        await self.planned_stop.wait()
        raise _Shutdown

    def shutdown(self) -> None:
        """Last command (at rest after the planned stop) once more, buses closed. Idempotent."""
        if not self.edge.is_open:
            return
        if not self.planned_stop.requested:
            self.notifier.stopping(f"stopping in mode {self.mode.name.lower()}")
        cmd = self.command_q
        if cmd is not None:
            self.send_full_command(cmd, self.command_jaw)
        self.log.info("daemon_stopped", mode=self.mode.name, commands_sent=self.commands_sent)
        self.edge.close()
