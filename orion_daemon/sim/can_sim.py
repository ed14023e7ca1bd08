"""The simulator process: the pure models of :mod:`orion_daemon.sim` behind CAN frames.

:class:`CanSimulator` plays everything on the daemon's buses that is not the
daemon: the replica master arm, the arm itself (plant + telemetry) and the
navigation system. It owns one :class:`~orion_daemon.can.edge.CanEdge` (python-can
stays in :mod:`orion_daemon.can`) and runs periodic tasks on an injected clock:

* **arm** (``cfg.can.feedback.period_s``): the plant is advanced to ``now``
  (it sub-steps at its own ≥ 1 kHz internally) and ``feedback_a/b/aux`` go out
  from :meth:`ArmPlant.measured`;
* **master** (``cfg.can.master.period_s``): ``master_a/b/aux`` from the
  scenario's :class:`~orion_daemon.sim.master.MasterArm`;
* **nav**: every :class:`~orion_daemon.sim.navsensor.NavOutput` is sent at its
  own delivery time (the task sleeps until exactly that time; the sensor is
  read a short horizon ahead, which its determinism allows) as ``nav_pos_xy``,
  ``nav_pos_z``, ``nav_attitude`` and, for DVL samples, ``nav_velocity``;
  attitudes are wrapped to the DBC ranges (roll ±180°, pitch ±90°, yaw
  0..360°);
* **truth** (``log_rate_hz``, 100 Hz by default): the ground truth — true
  vehicle pose, true link angles, true tool pose in the world
  (``worldMvehicle · vehicleMarm · fk(q_true)``), the master's tool pose in
  the vehicle (``vehicleMarm · fk(q_master)``, what the operator asks for) —
  into a :class:`~orion_daemon.sim.simlog.SimLog`, with every command as the arm received it.

The simulator's configuration is the *truth* of the world it simulates: its
``arm.mount`` is where the arm really sits on the vehicle. It may differ from
the daemon's (a calibration error of the mount pose: the daemon then
compensates with a wrong ``vehicleMarm``), as long as both agree on what is on
the wire (:func:`~orion_daemon.sim.wire.check_same_wire`).

Commands are received like a real arm controller would: the command frames'
CRC and alive counter are checked (a :class:`~orion_daemon.can.codec.CounterCheck`
per frame ID; repeated or skipped counters and bad CRCs are rejected and
counted in ``edge.stats.rejected``), and each accepted half (A: J1..J3,
B: J4..J6) is applied to the plant's setpoint as it arrives, the jaw
separately. When commands stop, the plant's own watchdog holds position.

Time: the scenario runs on *scenario time* ``ts = clock.now() - t0`` where
``t0`` is the clock reading when :meth:`CanSimulator.run` starts, so the same
code runs under a :class:`~orion_daemon.runtime.clock.VirtualClock` (in-process
co-simulation, ``t0 = 0``) and a :class:`~orion_daemon.runtime.clock.MonotonicClock`
(real buses). Every time in a :class:`~orion_daemon.sim.simlog.SimLog` is scenario time.

Beside this module: :mod:`~orion_daemon.sim.wire` (the frames heard and sent,
the edge's setup), :mod:`~orion_daemon.sim.simlog` (the log tables) and
:mod:`~orion_daemon.sim.deviation` (the tip-deviation measure).
"""

from __future__ import annotations

import asyncio
import math
from collections import Counter, deque
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import structlog
from numpy.typing import NDArray

from orion_daemon.can.codec import Codec
from orion_daemon.config.model import BusConfig, Config
from orion_daemon.core.errors import ConfigError
from orion_daemon.core.records import (
    CommandAux,
    CommandHalf,
    InputsRecord,
    MarginRecord,
    Record,
    StatusRecord,
)
from orion_daemon.motion.compensation import pose6_to_se3
from orion_daemon.motion.kinematics import arm_kinematics
from orion_daemon.runtime.clock import Clock
from orion_daemon.runtime.timing import TaskTiming, run_periodic
from orion_daemon.sim.deviation import DeviationTracker
from orion_daemon.sim.master import MasterArm, engage_time
from orion_daemon.sim.navsensor import NavOutput, NavSensor
from orion_daemon.sim.plant import ArmPlant, PlantParams
from orion_daemon.sim.scenario import GroundTruth, Scenario, build_master, build_nav, build_vehicle
from orion_daemon.sim.simlog import SimLog, SimTables
from orion_daemon.sim.vehicle import VehicleMotion
from orion_daemon.sim.wire import FrameSender, sim_edge, wrap_attitude

FloatArray = NDArray[np.float64]

#: How far ahead of ``now`` the nav sensor is read (s). Its output does not depend
#: on how it is polled, so reading ahead only decides how often the task wakes.
NAV_LOOKAHEAD_S = 0.1
#: Ground-truth sampling rate of the log (Hz).
DEFAULT_LOG_RATE_HZ = 100.0
#: Mode value logged before any command has been accepted.
NO_COMMAND = -1


# ------------------------------------------------------------------------------ simulator
@dataclass
class SimCounters:
    """What the simulator did, beyond the edge's own frame counters."""

    sent: Counter[str] = field(default_factory=Counter)
    command_halves_applied: int = 0
    command_aux_applied: int = 0
    status_received: int = 0
    margin_received: int = 0
    watchdog_holds: int = 0  # times the plant's command watchdog started holding
    nav_fixes_sent: int = 0
    dvl_sent: int = 0


def _check_inputs(
    cfg: Config, scenario: Scenario, plant_params: PlantParams, log_rate_hz: float
) -> None:
    """Refuse a plant, scenario or log rate that does not fit the configured arm."""
    if plant_params.joint_names != cfg.arm.joint_names:
        raise ConfigError(
            f"plant joints {list(plant_params.joint_names)} do not match the config's "
            f"{list(cfg.arm.joint_names)}"
        )
    if len(scenario.master.q0) != len(cfg.arm.joints):
        raise ConfigError(
            f"scenario {scenario.name}: master.q0 has {len(scenario.master.q0)} joints, "
            f"the arm has {len(cfg.arm.joints)}"
        )
    if not log_rate_hz > 0:
        raise ValueError(f"log_rate_hz must be > 0, got {log_rate_hz}")


def _task_timing(
    cfg: Config, log_period_s: float, progress_s: float | None
) -> dict[str, TaskTiming]:
    """The periodic tasks' timing records (``progress`` only when asked for)."""
    timing = {
        "arm": TaskTiming("arm", cfg.can.feedback.period_s),
        "master": TaskTiming("master", cfg.can.master.period_s),
        "truth": TaskTiming("truth", log_period_s),
    }
    if progress_s is not None:
        timing["progress"] = TaskTiming("progress", progress_s)
    return timing


class _Shutdown(Exception):
    """Raised inside the task group to end it when a stop is requested."""


class CanSimulator:
    """Master arm, arm and navigation on CAN; see the module docstring.

    ``cfg`` is the simulated world's configuration (its mount pose is the true
    one; the daemon's may differ). ``buses`` replaces ``cfg.can.buses`` (e.g.
    virtual channels, or real ones remapped); ``seed`` defaults to the
    scenario's. ``plant_params`` must name the configured joints in order.
    """

    def __init__(
        self,
        cfg: Config,
        scenario: Scenario,
        plant_params: PlantParams,
        clock: Clock,
        buses: Mapping[str, BusConfig] | None = None,
        seed: int | None = None,
        *,
        log_rate_hz: float = DEFAULT_LOG_RATE_HZ,
        progress_s: float | None = None,
        log: Any = None,
    ) -> None:
        _check_inputs(cfg, scenario, plant_params, log_rate_hz)
        self.cfg = cfg
        self.scenario = scenario
        self.seed = scenario.seed if seed is None else seed
        self.clock = clock
        self.log = log or structlog.get_logger("orion.sim")
        self.codec = Codec.from_config(cfg)
        # the world
        self.motion: VehicleMotion = build_vehicle(scenario, self.seed)
        self.nav: NavSensor = build_nav(scenario, self.seed, self.motion)
        self.master: MasterArm = build_master(scenario)
        self.plant = ArmPlant(plant_params, scenario.master.q0, scenario.master.jaw)
        self.kinematics = arm_kinematics(cfg)  # forward kinematics only: the ground truth
        mount = cfg.arm.mount
        self.vehicleMarm = pose6_to_se3((*mount.xyz, *mount.rpy))
        self.truth = GroundTruth(self.motion, self.vehicleMarm, self.kinematics)
        # the wire
        self.edge = sim_edge(
            cfg, self.codec, clock.now, self.on_record, plant_params.command_timeout_s,
            buses=buses, log=self.log,
        )  # fmt: skip
        self.counters = SimCounters()
        self._sender = FrameSender(cfg, self.codec, self.edge, self.counters.sent)
        # state
        self.arm_fault = 0  # fault bits the simulated arm controller reports
        self._cmd_q = list(self.plant.setpoint())
        self._cmd_jaw = self.plant.jaw()
        self._cmd_mode = NO_COMMAND
        self._was_holding = self.plant.timed_out
        self.last_status: StatusRecord | None = None
        self.last_margin: MarginRecord | None = None
        self.last_inputs: InputsRecord | None = None
        self._t0: float | None = None
        self._t_synced = 0.0
        self._nav_buffer: deque[NavOutput] = deque()
        self._nav_horizon = 0.0
        self._log_period_s = 1.0 / log_rate_hz
        self.timing = _task_timing(cfg, self._log_period_s, progress_s)
        self._tables = SimTables()
        self._master_key: bytes | None = None
        self._master_tool: tuple[FloatArray, FloatArray] = (np.zeros(3), np.eye(3))
        self.t_engage = engage_time(self.master, math.inf)
        self.deviation = DeviationTracker(self.t_engage if self.t_engage is not None else 0.0)

    # ------------------------------------------------------------ time
    @property
    def started(self) -> bool:
        return self._t0 is not None

    def scenario_time(self, now: float | None = None) -> float:
        """Seconds since :meth:`run` started (0 before)."""
        if self._t0 is None:
            return 0.0
        return (self.clock.now() if now is None else now) - self._t0

    def _sync(self, now: float) -> None:
        """Integrate the plant up to clock time ``now``."""
        dt = now - self._t_synced
        if dt > 0.0:
            self.plant.advance(dt)
            self._t_synced = now

    # ------------------------------------------------------------ receive
    def on_record(self, rec: Record) -> None:
        """Sink for the edge: apply accepted command halves, keep the daemon's heartbeat."""
        if self._t0 is None:
            return
        if isinstance(rec, CommandHalf | CommandAux):
            self._sync(rec.t)
            if self.plant.timed_out:
                # the arm was holding: the half not in this frame stays where it is held
                self._cmd_q = list(self.plant.setpoint())
                self._cmd_jaw = self.plant.jaw()
            if isinstance(rec, CommandHalf):
                self._cmd_q[rec.first_joint : rec.first_joint + 3] = rec.q
                self.counters.command_halves_applied += 1
                self._tables.commands.append((self.scenario_time(rec.t), *self._cmd_q))
            else:
                self._cmd_jaw = rec.jaw
                self.counters.command_aux_applied += 1
            self._cmd_mode = rec.mode
            self.plant.command(tuple(self._cmd_q), self._cmd_jaw)
        elif isinstance(rec, StatusRecord):
            self.last_status = rec
            self.counters.status_received += 1
        elif isinstance(rec, MarginRecord):
            self.last_margin = rec
            self.counters.margin_received += 1
        elif isinstance(rec, InputsRecord):
            self.last_inputs = rec

    # ------------------------------------------------------------ send
    def _send(self, role: str, values: Sequence[float]) -> None:
        self._sender.send(role, values)

    def arm_tick(self, now: float) -> None:
        """Advance the plant to ``now`` and report its telemetry."""
        self._sync(now)
        q, jaw = self.plant.measured()
        self._send("feedback_a", q[0:3])
        self._send("feedback_b", q[3:6])
        self._send("feedback_aux", (jaw, float(self.arm_fault)))
        holding = self.plant.timed_out
        if holding and not self._was_holding:
            self.counters.watchdog_holds += 1
            self.log.info("arm_watchdog_hold", t=round(self.scenario_time(now), 3))
        self._was_holding = holding

    def master_tick(self, now: float) -> None:
        """The operator's master arm at scenario time."""
        ts = self.scenario_time(now)
        q = self.master.q(ts)
        self._send("master_a", q[0:3])
        self._send("master_b", q[3:6])
        comp = 1.0 if self.master.comp_request(ts) else 0.0
        deadman = 1.0 if self.master.deadman(ts) else 0.0
        self._send("master_aux", (self.master.jaw(ts), comp, deadman))

    def send_nav(self, out: NavOutput, t_sent: float) -> None:
        """One navigation sample as its frames; logged with the time it was sent."""
        if out.position is not None:
            x, y, z = out.position
            self._send("nav_pos_xy", (x, y))
            self._send("nav_pos_z", (z,))
        attitude = None
        if out.attitude is not None:
            attitude = wrap_attitude(*out.attitude)
            self._send("nav_attitude", attitude)
        if out.position is not None or attitude is not None:
            pos = out.position or (math.nan,) * 3
            att = attitude or (math.nan,) * 3
            self._tables.fixes.append(
                (out.t_measured, t_sent, *pos, *att, 1.0 if out.outlier else 0.0)
            )
            self.counters.nav_fixes_sent += 1
        if out.velocity is not None:
            self._send("nav_velocity", out.velocity)
            self._tables.dvl.append((out.t_measured, t_sent, *out.velocity))
            self.counters.dvl_sent += 1

    async def _nav_task(self) -> None:
        """Send every nav sample at its delivery time, forever."""
        assert self._t0 is not None
        t0 = self._t0
        buffer = self._nav_buffer
        while True:
            ts = self.clock.now() - t0
            if not buffer:
                self._nav_horizon = ts + NAV_LOOKAHEAD_S
                buffer.extend(self.nav.due(self._nav_horizon))
            while buffer and buffer[0].t_delivered <= ts:
                self.send_nav(buffer.popleft(), ts)
            wake = buffer[0].t_delivered if buffer else self._nav_horizon
            await self.clock.sleep_until(t0 + wake)

    def truth_tick(self, now: float) -> None:
        """One ground-truth sample."""
        self._sync(now)
        ts = self.scenario_time(now)
        q_true = self.plant.true_q()
        tool = self.truth.tool_pose(ts, q_true)
        tip = np.asarray(tool.translation, dtype=np.float64)
        rot = np.asarray(tool.rotation, dtype=np.float64)
        vehicle = self.motion.pose(ts)
        q_master = self.master.q(ts)
        m_pos, m_rot = self._master_tool_pose(q_master)
        self.deviation.add(ts, tip, rot, vehicle, m_pos, m_rot)
        self._tables.truth.append(
            (
                ts,
                *vehicle,
                *q_true,
                *self.plant.measured()[0],
                *self.plant.setpoint(),
                *q_master,
                self.plant.jaw(),
                *tip,
                *rot.ravel(),
                *m_pos,
                *m_rot.ravel(),
                float(self._cmd_mode),
                1.0 if self.plant.timed_out else 0.0,
            )
        )

    def _master_tool_pose(self, q_master: Sequence[float]) -> tuple[FloatArray, FloatArray]:
        """``vehicleMarm · fk(q_master)``, recomputed only when the master moved."""
        q = np.asarray(q_master, dtype=np.float64)
        key = q.tobytes()
        if key != self._master_key:
            m = self.vehicleMarm * self.kinematics.fk(q)
            self._master_tool = (
                np.asarray(m.translation, dtype=np.float64).copy(),
                np.asarray(m.rotation, dtype=np.float64).copy(),
            )
            self._master_key = key
        return self._master_tool

    def progress_tick(self, now: float) -> None:
        """A periodic log line: the true tip deviation so far and the traffic."""
        dev = self.deviation.result()
        status = self.last_status
        self.log.info(
            "sim_progress",
            t=round(self.scenario_time(now), 2),
            tip_rms_cm=None if dev is None else [round(x, 3) for x in dev.rms_cm],
            tip_max_cm=None if dev is None else [round(x, 3) for x in dev.max_cm],
            deviation_since_s=self.deviation.t_from,
            commands=self.counters.command_halves_applied + self.counters.command_aux_applied,
            rejected=dict(self.edge.stats.rejected),
            holding=self.plant.timed_out,
            daemon_mode=None if status is None else status.mode,
        )

    # ------------------------------------------------------------ results
    def sim_log(self) -> SimLog:
        """Everything logged so far (copies; the simulator may go on)."""
        return self._tables.sim_log(self.cfg.arm.joint_names)

    def stats(self) -> dict[str, Any]:
        """Counters as plain data."""
        c = self.counters
        e = self.edge.stats
        return {
            "sent": dict(sorted(c.sent.items())),
            "received": e.received,
            "accepted": e.accepted,
            "rejected": dict(sorted(e.rejected.items())),
            "tx_errors": e.tx_errors,
            "command_halves_applied": c.command_halves_applied,
            "command_aux_applied": c.command_aux_applied,
            "status_received": c.status_received,
            "margin_received": c.margin_received,
            "margin_last": None
            if self.last_margin is None
            else {
                "margin_m": list(self.last_margin.margin_m),
                "correction_m": list(self.last_margin.correction_m),
                "closest": self.last_margin.closest,
            },
            "watchdog_holds": c.watchdog_holds,
            "nav_fixes_sent": c.nav_fixes_sent,
            "nav_fixes_dropped": self.nav.dropped,
            "dvl_sent": c.dvl_sent,
            "truth_samples": len(self._tables.truth),
        }

    # ------------------------------------------------------------ lifecycle
    def open(self) -> None:
        """Open the buses (BusError on failure)."""
        self.edge.open()

    def close(self) -> None:
        self.edge.close()

    def tasks(self) -> dict[str, Callable[[float], None]]:
        ticks: dict[str, Callable[[float], None]] = {
            "arm": self.arm_tick,
            "master": self.master_tick,
            "truth": self.truth_tick,
        }
        if "progress" in self.timing:
            ticks["progress"] = self.progress_tick
        return ticks

    async def run(
        self, stop: asyncio.Event, *, receive: bool = True, until_s: float | None = None
    ) -> None:
        """Run every task until ``stop`` is set (or scenario time ``until_s``); buses closed after.

        With ``receive=False`` the caller delivers frames (virtual time: register
        ``edge.pump`` with the clock).
        """
        if not self.edge.is_open:
            self.open()
        self._t0 = self.clock.now()
        self._t_synced = self._t0
        if receive:
            self.edge.start(asyncio.get_running_loop())
        self.log.info(
            "sim_started",
            scenario=self.scenario.name,
            seed=self.seed,
            buses={n: f"{b.interface}:{b.channel}" for n, b in self.edge.bus_configs.items()},
        )
        try:
            async with asyncio.TaskGroup() as tg:
                for name, tick in self.tasks().items():
                    tg.create_task(run_periodic(self.clock, self.timing[name], tick), name=name)
                tg.create_task(self._nav_task(), name="nav")
                tg.create_task(self._wait_stop(stop, until_s), name="stop")
        except* _Shutdown:
            pass
        finally:
            self.log.info("sim_stopped", t=round(self.scenario_time(), 3), **self.stats())
            self.close()

    async def _wait_stop(self, stop: asyncio.Event, until_s: float | None) -> None:
        if until_s is None:
            await stop.wait()
            raise _Shutdown
        assert self._t0 is not None
        deadline = asyncio.ensure_future(self.clock.sleep_until(self._t0 + until_s))
        stopped = asyncio.ensure_future(stop.wait())
        try:
            await asyncio.wait({deadline, stopped}, return_when=asyncio.FIRST_COMPLETED)
        finally:
            deadline.cancel()
            stopped.cancel()
        raise _Shutdown
