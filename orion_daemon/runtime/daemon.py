"""The daemon core: buses, input ages, modes, bypass, heartbeat, clean shutdown.

All control work happens on the asyncio loop thread: record callbacks from the
CAN edge and periodic tasks on the injected clock. State is shared by
latest-value handoff (plain attributes written by one task, read by another);
there are no queues that can grow and no locks held across awaits.

Safety rules kept here (docs/can-frames.md has the operator's view):

* Freshness is per frame ID: a stream is fresh only while every one of its
  frames is younger than the stream's timeout; only accepted frames refresh
  (a repeated alive counter is rejected by the codec and refreshes nothing).
* The command frames of one output set share one alive counter.
* Every degraded path is a planned motion: a stale master, a released
  deadman, a command TX outage and a stop request bring the command to rest
  through the jerk-limited stage and hold it; every recovery (master fresh
  again, deadman pressed, TX back) joins the master through the same stage.
  The only raw path is bypass passthrough while the master stream is
  continuous, as on the stock arm.
"""

from __future__ import annotations

import asyncio
import dataclasses
import math
from collections.abc import Callable, Coroutine, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import structlog

from orion_daemon.can.codec import COUNTER_MODULO, INPUT_BITS, Codec, CounterCheck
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
from orion_daemon.motion.trajectory import STOPPED, TrajectoryStep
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
COMMAND_ROLES = ("command_a", "command_b", "command_aux")
#: A stop request (SIGTERM/SIGINT) waits at most this long for the planned stop to
#: reach rest before the buses close; the longest stop the shipped limits allow
#: (full speed to rest, v/a + a/j) is 0.51 s.
EXIT_STOP_MAX_S = 1.5
#: Bypass join: joint speed per rad of error on top of the master's own speed, 1/s.
JOIN_GAIN_PER_S = 4.0
COUNTER_LAST = COUNTER_MODULO - 1  # the first set sent carries counter 0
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
        #: The frames each stream's freshness needs (all but its optional ones).
        self.required = {
            stream: tuple(
                r for r in roles if self.codec.specs[r].name not in streams[stream].optional_frames
            )
            for stream, roles in INPUT_ROLES.items()
        }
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
        # Time of the last accepted frame of each input role (None until received).
        self.frame_t: dict[str, float | None] = {
            role: None for roles in INPUT_ROLES.values() for role in roles
        }
        self.master_q: list[float | None] = [None] * 6
        self.master_jaw: float | None = None
        self.master_comp_request = False
        self.feedback_q: list[float | None] = [None] * 6
        self.feedback_jaw: float | None = None
        self.arm_fault = 0
        self.deadman = cfg.operator.deadman
        # Unknown until the first MASTER_AUX: a wired deadman counts as released.
        self.deadman_pressed = not self.deadman.wired
        # Latest measured world->vehicle pose axes, for viewers (telemetry.sample).
        self.nav_pose: list[float | None] = [None] * 6
        # What was last commanded (None until a position source exists).
        self.command_q: list[float] | None = None
        self.command_jaw: float | None = None
        # Per joint, the last value that went out on the bus (what the arm holds).
        self._delivered: list[float | None] = [None] * 6
        self.tx_outage = False  # a command frame failed to go out: hold what was delivered
        # One alive counter per output set (A, B, AUX of one tick or one master cycle).
        self._set_counter = COUNTER_LAST
        self._set_roles: set[str] = set(COMMAND_ROLES)  # closed: the next send opens a set
        self._set_t = -math.inf
        self._set_gap_s = cfg.can.master.period_s / 2.0
        self._passthrough_t = -math.inf  # last bypass passthrough send
        self._status_counter = 0
        self._margin_counter = 0
        self._inputs_counter = 0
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
        # Bypass has three states: passthrough (raw, master frames as they arrive),
        # returning (joining the master through the jerk-limited stage) and
        # holding (planned stop, then hold: master stale, deadman released, TX outage).
        self.returning = False
        self.bypass_hold = True  # nothing usable yet
        self._exit_t: float | None = None  # set when a stop was requested
        self._exit_done = asyncio.Event()
        self._master_prev: tuple[float, np.ndarray] | None = None  # (t, q) for a velocity
        self._master_vel = np.zeros(6)
        self._trajectory_errors_at_beat = 0
        self._bus_errors_at_beat = 0
        self._tx_errors_at_beat = 0
        self._params = ParamRegistry()
        self._register_params()
        # systemd: READY once running, STATUS on mode changes, WATCHDOG only from
        # the command-output task (a stalled control loop stops the pings).
        self.notifier = notifier if notifier is not None else SystemdNotifier({})
        self.watchdog = WatchdogGate(self.notifier)
        self.snapshot_sources: dict[str, Callable[[], dict[str, Any]]] = {}

    # ------------------------------------------------------------ inputs
    def frame_age(self, role: str, now: float | None = None) -> float | None:
        t = self.frame_t[role]
        if t is None:
            return None
        return (self.clock.now() if now is None else now) - t

    def age(self, stream: str, now: float | None = None) -> float | None:
        """Age of the stream's stalest required frame ID (None if one was never received)."""
        ts = [self.frame_t[role] for role in self.required[stream]]
        if any(t is None for t in ts):
            return None
        oldest = min(t for t in ts if t is not None)
        return (self.clock.now() if now is None else now) - oldest

    def stale(self, stream: str, now: float | None = None) -> bool:
        a = self.age(stream, now)
        return a is None or a > self.timeouts[stream]

    def stale_frames(self, now: float | None = None) -> list[str]:
        """DBC names of the input frames missing (older than their stream's timeout)."""
        now = self.clock.now() if now is None else now
        out = []
        for stream, roles in INPUT_ROLES.items():
            for role in roles:
                a = self.frame_age(role, now)
                if a is None or a > self.timeouts[stream]:
                    out.append(self.codec.specs[role].name)
        return out

    def on_record(self, rec: Record) -> None:
        """Sink for the CAN edge: called on the loop thread for every accepted frame."""
        if isinstance(rec, MasterArmHalf):
            self.frame_t["master_a" if rec.first_joint == 0 else "master_b"] = rec.t
            self.master_q[rec.first_joint : rec.first_joint + 3] = rec.q
            if rec.first_joint == 3:
                self._note_master_velocity(rec.t)
            if self._passthrough(rec.t):
                self._bypass_joints(rec.first_joint, rec.q, rec.t)
        elif isinstance(rec, MasterAux):
            self.frame_t["master_aux"] = rec.t
            self.master_jaw = rec.jaw
            pressed = self.deadman.pressed(rec.deadman)
            if pressed != self.deadman_pressed:
                self._on_deadman(pressed)
            switched = rec.comp_request != self.master_comp_request
            self.master_comp_request = rec.comp_request
            if switched and self.cfg.operator.comp_switch:
                self._on_comp_switch(rec.comp_request)
            if self._passthrough(rec.t):
                self._bypass_jaw(rec.jaw, rec.t)
            elif self.deadman_pressed and not (self.mode == Mode.BYPASS and self.bypass_hold):
                # The jaw follows the master in every mode, in the tick's AUX frame.
                self.command_jaw = self.cfg.arm.jaw.clamp(rec.jaw)
        elif isinstance(rec, ArmFeedbackHalf):
            self.frame_t["feedback_a" if rec.first_joint == 0 else "feedback_b"] = rec.t
            self.feedback_q[rec.first_joint : rec.first_joint + 3] = rec.q
        elif isinstance(rec, ArmFeedbackAux):
            self.frame_t["feedback_aux"] = rec.t
            self.feedback_jaw = rec.jaw
            self.arm_fault = rec.arm_fault
            if rec.arm_fault and self.mode != Mode.FAULT:
                # The arm's own controller is in fault: stop planning motion for it
                # (a planned stop, then hold) until an operator resets.
                self.latch_fault(f"arm reports fault bits {rec.arm_fault:#x}")
        elif isinstance(rec, NavSample):
            self.frame_t[_nav_role(rec)] = rec.t
            self.nav_samples += 1
            if rec.kind is NavKind.POSE:
                for axis, value in zip(rec.axes, rec.values, strict=True):
                    self.nav_pose[axis] = value
            self.on_nav(rec)

    def _on_deadman(self, pressed: bool) -> None:
        """Released: planned stop and hold in every mode; compensation ends (re-entered
        only on request). Pressed again: bypass joins the master through the
        jerk-limited stage (the command tick does both)."""
        self.deadman_pressed = pressed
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

    def master_usable(self, now: float) -> bool:
        """The master may drive the arm: its stream is fresh, the deadman pressed and
        neither the master's nor the command bus in fault (error-passive still works)."""
        return (
            self.deadman_pressed
            and not self.stale("master", now)
            and None not in self.master_q
            and not any(
                self.edge.bus_faults.get(bus, "error_passive") != "error_passive"
                for bus in (self.cfg.can.master.bus, self.cfg.can.command.bus)
            )
        )

    def _passthrough(self, now: float) -> bool:
        """Raw bypass: master frames go out as they arrive."""
        return (
            self.mode == Mode.BYPASS
            and not self.returning
            and not self.bypass_hold
            and not self.tx_outage
            and self._exit_t is None
            and self.master_usable(now)
        )

    def _bypass_joints(self, first: int, q: tuple[float, ...], t: float) -> None:
        clamped = [self._clamp(first + i, v) for i, v in enumerate(q)]
        cmd = self._ensure_command()
        if cmd is not None:
            cmd[first : first + 3] = clamped
        self._passthrough_t = t
        self._send_in_set("command_a" if first == 0 else "command_b", clamped, t)

    def _bypass_jaw(self, jaw: float, t: float) -> None:
        self.command_jaw = self.cfg.arm.jaw.clamp(jaw)
        self._send_in_set("command_aux", [self.command_jaw], t)

    def _bypass_tick(self, now: float) -> None:
        if not self.master_usable(now) or self.tx_outage:
            if not self.bypass_hold:
                self._begin_hold(now)
            if self.command_q is None and self._ensure_command() is not None:
                assert self.command_q is not None
                self.controller.reset_output(np.array(self.command_q), np.zeros(6))
            if self.command_q is not None:
                self._send_step(self.controller.trajectory.step_stop())
            return
        if self.bypass_hold:
            # The master is usable again: join it through the jerk-limited stage
            # from where the held command is (raw passthrough only once there).
            self.bypass_hold = False
            self.returning = self.command_q is not None
            self.log.info("bypass_joining_master", joining=self.returning)
        if self.returning:
            self._return_to_master(now)

    def _begin_hold(self, now: float) -> None:
        """Bypass: from the command's current state to a planned stop, then hold."""
        self.bypass_hold = True
        if self.returning:
            self.returning = False  # the trajectory's state is the command's: brake from it
        elif self.command_q is not None:
            if self.tx_outage and None not in self._delivered:
                q = np.array(self._delivered, dtype=float)
                v = np.zeros(6)
            else:
                q = np.array(self.command_q)
                # Passing through a moving master within the last tick: the command
                # moves at the master's speed, and the stop starts from that speed.
                recent = now - self._passthrough_t <= 1.5 * self.controller.trajectory.dt
                v = self._master_vel.copy() if recent else np.zeros(6)
            self.controller.reset_output(q, v)
            self.command_q = [float(x) for x in self.controller.trajectory.state[0]]
        self.log.info("bypass_holding", reason=self._hold_reason(now))

    def _hold_reason(self, now: float) -> str:
        if self._exit_t is not None:
            return "stop requested"
        if self.tx_outage:
            return "command transmission failing"
        if not self.deadman_pressed:
            return "deadman released"
        if self.edge.bus_faults:
            return "bus fault: " + ", ".join(f"{b} {f}" for b, f in self.edge.bus_faults.items())
        missing = [n for n in self.stale_frames(now) if n in self._master_names]
        return "master stale: " + ", ".join(missing) if missing else "master incomplete"

    @property
    def _master_names(self) -> tuple[str, ...]:
        return tuple(self.codec.specs[r].name for r in INPUT_ROLES["master"])

    # ------------------------------------------------------------ output
    def _send(self, role: str, values: list[float], counter: int) -> bool:
        frame_id, payload = self.codec.encode(role, [*values, float(self.mode)], counter)
        ok = self.edge.send(self.cfg.can.command.bus, frame_id, payload)
        if ok:
            self.commands_sent += 1
            if role != "command_aux":
                first = 0 if role == "command_a" else 3
                self._delivered[first : first + 3] = values[0:3]
        return ok

    def _new_set(self, t: float) -> None:
        self._set_counter = (self._set_counter + 1) % COUNTER_MODULO
        self._set_roles = set()
        self._set_t = t

    def _send_in_set(self, role: str, values: list[float], t: float) -> None:
        """Passthrough: one frame of the current master cycle's set.

        A set closes when a role repeats or when the next frame comes more than
        half a master period after the set's first: a lost master frame leaves a
        hole in one set (the arm sees it), never a lasting shift of the counters.
        """
        if role in self._set_roles or t - self._set_t > self._set_gap_s:
            self._new_set(t)
        self._set_roles.add(role)
        if not self._send(role, values, self._set_counter):
            self._note_tx_failure()

    def send_full_command(self, q: list[float], jaw: float | None) -> bool:
        """Send a whole joint vector (both halves, then the jaw) as one set: one counter."""
        self._new_set(self.clock.now())
        ok = self._send("command_a", q[0:3], self._set_counter)
        ok = self._send("command_b", q[3:6], self._set_counter) and ok
        if jaw is not None:
            ok = self._send("command_aux", [jaw], self._set_counter) and ok
        self._set_roles = set(COMMAND_ROLES)  # closed
        return ok

    def command_tick(self, now: float) -> None:
        """Command-output task at the command rate.

        Bypass: nothing while master frames flow (they are passed on as they
        arrive); a planned stop and hold while the master is unusable (stale,
        deadman released) or commands fail to go out; then a jerk-limited join
        onto the master before passthrough resumes. Compensated and hold: one
        output-stage step. Fault and a requested stop: a planned stop, then hold.
        """
        self.watchdog.kick(now)
        if self._exit_t is not None:
            self._exit_tick(now)
            return
        if self.mode == Mode.BYPASS:
            self._bypass_tick(now)
            return
        if self.command_q is None:
            return
        if self.mode in (Mode.COMPENSATED, Mode.HOLD):
            self._send_step(self.controller.output_tick(now))
        else:  # FAULT
            self._send_step(self.controller.trajectory.step_stop())

    def _send_step(self, step: TrajectoryStep) -> None:
        self.command_q = list(step.q)
        if self.send_full_command(self.command_q, self.command_jaw):
            if self.tx_outage:
                self.tx_outage = False
                self.log.info("command_tx_resumed", mode=self.mode.name)
            return
        self._note_tx_failure()

    def _note_tx_failure(self) -> None:
        """A command frame did not go out: the arm holds what it last received.

        The output stage restarts from that pose at rest, so the first command
        that gets through again is one jerk-limited tick from it, not a jump to
        wherever the trajectory went meanwhile.
        """
        if not self.tx_outage:
            self.tx_outage = True
            self.log.warning("command_tx_outage", mode=self.mode.name)
        if None in self._delivered:
            return
        q = np.array(self._delivered, dtype=float)
        self.controller.reset_output(q, np.zeros(6))
        self.command_q = [float(x) for x in self.controller.trajectory.state[0]]
        if self.mode == Mode.BYPASS:
            self.returning = False
            self.bypass_hold = True

    def _return_to_master(self, now: float) -> None:
        master = self.master_vector()
        if master is None or not self.master_usable(now):
            self._send_step(self.controller.trajectory.step_stop())
            return
        # Join the master in velocity: its own speed plus a proportional pull on
        # the angle error, through the jerk-limited velocity stage. Unlike a
        # position re-plan every tick towards a moving target (which chases it
        # with time-synchronised bursts), this converges on a master that never
        # stops, and it keeps every limit.
        q_cmd = np.array(self.controller.trajectory.state[0])
        # The master as it is now: its last frame, carried on at its speed.
        t_master = self.frame_t["master_b"]
        if t_master is not None:
            master = master + self._master_vel * max(0.0, now - t_master)
        v = self._master_vel + JOIN_GAIN_PER_S * (master - q_cmd)
        step = self.controller.trajectory.step_velocity(v.tolist())
        if not step.ok:
            self.controller.trajectory_errors += 1
        self._send_step(step)
        err = max(abs(a - b) for a, b in zip(step.q, master, strict=True))
        # Hand over to raw passthrough only where its first step (to the master one
        # frame on) stays within one tick of every joint's velocity limit.
        dt = self.controller.trajectory.dt
        handover_ok = all(
            abs(m + vm * dt - q) <= lim.velocity * dt
            for m, vm, q, lim in zip(master, self._master_vel, step.q, self.limits, strict=True)
        )
        if err < self.controller.params.return_tolerance_rad and handover_ok:
            self.returning = False
            self.log.info("bypass_passthrough", joint_error_rad=round(err, 5))

    def begin_exit(self) -> None:
        """A stop was requested: the same planned stop as FAULT's, then hold."""
        if self._exit_t is not None:
            return
        now = self.clock.now()
        self._exit_t = now
        self.log.info("planned_stop", reason="stop requested", mode=self.mode.name)
        if self.mode == Mode.BYPASS and not self.bypass_hold:
            self._begin_hold(now)
        if self.command_q is None:
            self._exit_done.set()

    def _exit_tick(self, now: float) -> None:
        assert self._exit_t is not None
        if self.command_q is None:
            self._exit_done.set()
            return
        step = self.controller.trajectory.step_stop()
        self._send_step(step)
        if step.result == STOPPED or now - self._exit_t >= EXIT_STOP_MAX_S:
            self._exit_done.set()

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
        if self.edge.tx_faults or self.edge.stats.tx_errors != self._tx_errors_at_beat:
            bits |= Status.TX_ERROR
        if self.edge.bus_faults or self.edge.stats.bus_errors != self._bus_errors_at_beat:
            bits |= Status.BUS_ERROR
        if not self.deadman_pressed:
            bits |= Status.DEADMAN_RELEASED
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
        self._inputs_tick(now)
        self._margin_tick()
        self._rejects_at_last_beat = rejects
        self._trajectory_errors_at_beat = self.controller.trajectory_errors
        self._bus_errors_at_beat = self.edge.stats.bus_errors
        self._tx_errors_at_beat = self.edge.stats.tx_errors
        self._beat_bits = Status(0)

    def _inputs_tick(self, now: float) -> None:
        """Send DAEMON_INPUTS: which input frames are missing, one bit per frame role."""
        missing = {role for role, _ in self._roles_by_name(self.stale_frames(now))}
        values = [1.0 if role in missing else 0.0 for role, _ in INPUT_BITS]
        frame_id, payload = self.codec.encode("status_inputs", values, self._inputs_counter)
        self._inputs_counter = (self._inputs_counter + 1) % 16
        self.edge.send(self.cfg.can.status.bus, frame_id, payload)

    def _roles_by_name(self, names: Sequence[str]) -> list[tuple[str, str]]:
        by_name = {spec.name: role for role, spec in self.codec.specs.items()}
        return [(by_name[n], n) for n in names]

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
                s: (None if (a := self.age(s, now)) is None else round(a, 4)) for s in INPUT_ROLES
            },
            "stale_frames": [
                {"frame": name, "id": f"{self.codec.specs[role].frame_id:#05x}"}
                for role, name in self._roles_by_name(self.stale_frames(now))
            ],
            "deadman": {"wired": self.deadman.wired, "pressed": self.deadman_pressed},
            "bypass_holding": self.mode == Mode.BYPASS and self.bypass_hold,
            "command_tx_outage": self.tx_outage,
            "bus_faults": dict(self.edge.bus_faults),
            "tx_faults": dict(self.edge.tx_faults),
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
        if target in (Mode.COMPENSATED, Mode.HOLD) and not self.deadman_pressed:
            return "deadman released"
        if target == Mode.COMPENSATED:
            if self.master_vector() is None or self.stale("master", now):
                missing = [n for n in self.stale_frames(now) if n in self._master_names]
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
        """On a stop request: the planned stop, bounded by EXIT_STOP_MAX_S, then end."""
        await stop.wait()
        self.notifier.stopping(f"stopping in mode {self.mode.name.lower()}")
        self.begin_exit()
        done = asyncio.ensure_future(self._exit_done.wait())
        # The command task may be stalled: the clock bounds the wait regardless.
        late = asyncio.ensure_future(self.clock.sleep_until(self.clock.now() + EXIT_STOP_MAX_S))
        try:
            await asyncio.wait({done, late}, return_when=asyncio.FIRST_COMPLETED)
        finally:
            done.cancel()
            late.cancel()
        raise _Shutdown

    def shutdown(self) -> None:
        """Last command (at rest after the planned stop) once more, buses closed. Idempotent."""
        if not self.edge.is_open:
            return
        if self._exit_t is None:
            self.notifier.stopping(f"stopping in mode {self.mode.name.lower()}")
        cmd = self.command_q
        if cmd is not None:
            self.send_full_command(cmd, self.command_jaw)
        self.log.info("daemon_stopped", mode=self.mode.name, commands_sent=self.commands_sent)
        self.edge.close()


def _nav_role(rec: NavSample) -> str:
    if rec.kind == NavKind.VELOCITY:
        return "nav_velocity"
    return {0: "nav_pos_xy", 2: "nav_pos_z", 3: "nav_attitude"}[rec.axes[0]]
