"""The simulator process: the pure models of :mod:`orion_daemon.sim` behind CAN frames.

:class:`CanSimulator` plays everything on the daemon's buses that is not the
daemon: the replica master arm, the arm itself (plant + telemetry) and the
navigation system. It owns one :class:`~orion_daemon.can.edge.CanEdge` (the only
module that touches python-can) and runs periodic tasks on an injected clock:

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
  into a :class:`SimLog`, with every command as the arm received it.

The simulator's configuration is the *truth* of the world it simulates: its
``arm.mount`` is where the arm really sits on the vehicle. It may differ from
the daemon's (a calibration error of the mount pose: the daemon then
compensates with a wrong ``vehicleMarm``), as long as both agree on what is on
the wire (:func:`check_same_wire`).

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
(real buses). Every time in a :class:`SimLog` is scenario time.
"""

from __future__ import annotations

import asyncio
import csv
import math
from collections import Counter, deque
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import structlog
from numpy.typing import NDArray

from orion_daemon.can.codec import Codec, CounterCheck
from orion_daemon.can.edge import CanEdge
from orion_daemon.config.model import STATUS_ROLES, BusConfig, Config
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
from orion_daemon.sim.master import MasterArm
from orion_daemon.sim.navsensor import NavOutput, NavSensor
from orion_daemon.sim.plant import ArmPlant, PlantParams
from orion_daemon.sim.scenario import GroundTruth, Scenario, build_master, build_nav, build_vehicle
from orion_daemon.sim.vehicle import VehicleMotion, rpy_matrix

FloatArray = NDArray[np.float64]

COMMAND_ROLES = ("command_a", "command_b", "command_aux")
MASTER_ROLES = ("master_a", "master_b", "master_aux")
FEEDBACK_ROLES = ("feedback_a", "feedback_b", "feedback_aux")
NAV_ROLES = ("nav_pos_xy", "nav_pos_z", "nav_attitude", "nav_velocity")

#: How far ahead of ``now`` the nav sensor is read (s). Its output does not depend
#: on how it is polled, so reading ahead only decides how often the task wakes.
NAV_LOOKAHEAD_S = 0.1
#: Ground-truth sampling rate of the log (Hz).
DEFAULT_LOG_RATE_HZ = 100.0
#: Mode value logged before any command has been accepted.
NO_COMMAND = -1

_TWO_PI = 2.0 * math.pi
_HALF_PI = 0.5 * math.pi


def wrap_attitude(roll: float, pitch: float, yaw: float) -> tuple[float, float, float]:
    """The same rotation with roll in [-π, π], pitch in [-π/2, π/2], yaw in [0, 2π).

    A pitch past ±90° is folded to the equivalent ``(roll + π, ±π − pitch, yaw + π)``,
    which is the representation the DBC can carry.
    """
    pitch = math.remainder(pitch, _TWO_PI)
    if pitch > _HALF_PI or pitch < -_HALF_PI:
        pitch = math.copysign(math.pi, pitch) - pitch
        roll += math.pi
        yaw += math.pi
    yaw = yaw % _TWO_PI
    if yaw >= _TWO_PI:  # -tiny % 2π rounds to 2π
        yaw = 0.0
    return math.remainder(roll, _TWO_PI), pitch, yaw


# ------------------------------------------------------------------------------ the log
class _Rows:
    """A growable float table (amortised O(1) append, bounded overhead per row)."""

    def __init__(self, width: int, capacity: int = 1024) -> None:
        self._data = np.empty((capacity, width), dtype=np.float64)
        self._n = 0

    def append(self, row: Sequence[float]) -> None:
        if self._n == len(self._data):
            grown = np.empty((2 * len(self._data), self._data.shape[1]), dtype=np.float64)
            grown[: self._n] = self._data
            self._data = grown
        self._data[self._n] = row
        self._n += 1

    def __len__(self) -> int:
        return self._n

    def array(self) -> FloatArray:
        return self._data[: self._n].copy()


def _cols(spec: Sequence[tuple[str, int]]) -> dict[str, slice]:
    out: dict[str, slice] = {}
    i = 0
    for name, width in spec:
        out[name] = slice(i, i + width)
        i += width
    return out


_TRUTH = _cols(
    [
        ("t", 1),
        ("vehicle_pose", 6),
        ("q_true", 6),
        ("q_measured", 6),
        ("q_setpoint", 6),
        ("q_master", 6),
        ("jaw", 1),
        ("tool_pos", 3),
        ("tool_rot", 9),
        ("master_tool_pos", 3),
        ("master_tool_rot", 9),
        ("cmd_mode", 1),
        ("holding", 1),
    ]
)
_CMD = _cols([("t", 1), ("q", 6)])
_FIX = _cols([("t_measured", 1), ("t_sent", 1), ("position", 3), ("attitude", 3), ("outlier", 1)])
_DVL = _cols([("t_measured", 1), ("t_sent", 1), ("velocity", 3)])


def _width(cols: Mapping[str, slice]) -> int:
    return max(int(s.stop) for s in cols.values())


@dataclass(frozen=True)
class SimLog:
    """Ground truth and what the simulator sent, as numpy arrays (scenario time, SI units).

    Truth series, one row per sample at the log rate (N rows): ``t`` (N,),
    ``vehicle_pose`` (N, 6) world ``(x, y, z, roll, pitch, yaw)``, ``q_true``
    (N, 6) link angles, ``q_measured`` (N, 6) the telemetry value at that time,
    ``q_setpoint`` (N, 6) what the servos follow, ``q_master`` (N, 6) the
    operator's master arm, ``jaw`` (N,), ``tool_pos`` (N, 3) and ``tool_rot``
    (N, 3, 3) the true tool pose in the world, ``cmd_mode`` (N,) the mode field of
    the last accepted command (-1: none yet), ``holding`` (N,) the plant's
    watchdog hold, ``master_tool_pos`` (N, 3) and ``master_tool_rot`` (N, 3, 3)
    the master's tool pose in the (true) vehicle frame.

    Commands as received (C rows, one per accepted command half): ``cmd_t``
    (C,) receive time, ``cmd_q`` (C, 6) the full joint command after applying
    that half.

    Navigation as sent (M pose fixes, K DVL samples): ``fix_t_measured``,
    ``fix_t_sent`` (M,), ``fix_position`` (M, 3), ``fix_attitude`` (M, 3) wrapped
    as on the wire, ``fix_outlier`` (M,) corrupted on purpose; ``dvl_t_measured``,
    ``dvl_t_sent`` (K,), ``dvl_velocity`` (K, 3) in the vehicle frame.
    """

    joint_names: tuple[str, ...]
    t: FloatArray
    vehicle_pose: FloatArray
    q_true: FloatArray
    q_measured: FloatArray
    q_setpoint: FloatArray
    q_master: FloatArray
    jaw: FloatArray
    tool_pos: FloatArray
    tool_rot: FloatArray
    master_tool_pos: FloatArray
    master_tool_rot: FloatArray
    cmd_mode: NDArray[np.int64]
    holding: NDArray[np.bool_]
    fix_t_measured: FloatArray
    fix_t_sent: FloatArray
    fix_position: FloatArray
    fix_attitude: FloatArray
    fix_outlier: NDArray[np.bool_]
    dvl_t_measured: FloatArray
    dvl_t_sent: FloatArray
    dvl_velocity: FloatArray
    cmd_t: FloatArray
    cmd_q: FloatArray

    @classmethod
    def from_tables(
        cls,
        joint_names: tuple[str, ...],
        truth: FloatArray,
        fixes: FloatArray,
        dvl: FloatArray,
        commands: FloatArray,
    ) -> SimLog:
        def col(table: FloatArray, cols: Mapping[str, slice], name: str) -> FloatArray:
            out: FloatArray = table[:, cols[name]]
            return out[:, 0] if out.shape[1] == 1 else out

        return cls(
            joint_names=joint_names,
            t=col(truth, _TRUTH, "t"),
            vehicle_pose=col(truth, _TRUTH, "vehicle_pose"),
            q_true=col(truth, _TRUTH, "q_true"),
            q_measured=col(truth, _TRUTH, "q_measured"),
            q_setpoint=col(truth, _TRUTH, "q_setpoint"),
            q_master=col(truth, _TRUTH, "q_master"),
            jaw=col(truth, _TRUTH, "jaw"),
            tool_pos=col(truth, _TRUTH, "tool_pos"),
            tool_rot=col(truth, _TRUTH, "tool_rot").reshape(-1, 3, 3),
            master_tool_pos=col(truth, _TRUTH, "master_tool_pos"),
            master_tool_rot=col(truth, _TRUTH, "master_tool_rot").reshape(-1, 3, 3),
            cmd_mode=col(truth, _TRUTH, "cmd_mode").astype(np.int64),
            holding=col(truth, _TRUTH, "holding") > 0.5,
            fix_t_measured=col(fixes, _FIX, "t_measured"),
            fix_t_sent=col(fixes, _FIX, "t_sent"),
            fix_position=col(fixes, _FIX, "position"),
            fix_attitude=col(fixes, _FIX, "attitude"),
            fix_outlier=col(fixes, _FIX, "outlier") > 0.5,
            dvl_t_measured=col(dvl, _DVL, "t_measured"),
            dvl_t_sent=col(dvl, _DVL, "t_sent"),
            dvl_velocity=col(dvl, _DVL, "velocity"),
            cmd_t=col(commands, _CMD, "t"),
            cmd_q=col(commands, _CMD, "q"),
        )

    def arrays(self) -> dict[str, NDArray[Any]]:
        """Every array field by name (for comparisons and saving with ``np.savez``)."""
        return {k: v for k, v in vars(self).items() if isinstance(v, np.ndarray)}

    def truth_columns(self) -> dict[str, FloatArray]:
        """The truth series as flat named columns (what :meth:`to_csv` writes)."""
        axes = ("x", "y", "z", "roll", "pitch", "yaw")
        cols: dict[str, FloatArray] = {"t": self.t}
        for i, a in enumerate(axes):
            cols[f"vehicle_{a}"] = self.vehicle_pose[:, i]
        for prefix, arr in (
            ("q_true", self.q_true),
            ("q_measured", self.q_measured),
            ("q_setpoint", self.q_setpoint),
            ("q_master", self.q_master),
        ):
            for i, name in enumerate(self.joint_names):
                cols[f"{prefix}_{name}"] = arr[:, i]
        cols["jaw"] = self.jaw
        for i, a in enumerate(axes[:3]):
            cols[f"tool_{a}"] = self.tool_pos[:, i]
        for r in range(3):
            for c in range(3):
                cols[f"tool_R{r}{c}"] = self.tool_rot[:, r, c]
        cols["cmd_mode"] = self.cmd_mode.astype(np.float64)
        cols["holding"] = self.holding.astype(np.float64)
        return cols

    def to_csv(self, path: Path) -> None:
        """Write the truth series, one row per sample, a header of column names."""
        cols = self.truth_columns()
        names = list(cols)
        table = np.column_stack([cols[n] for n in names]) if len(self.t) else np.empty((0, 0))
        with Path(path).open("w", newline="") as f:
            w = csv.writer(f)
            w.writerow(names)
            for row in table:
                w.writerow([repr(float(x)) for x in row])


# ------------------------------------------------------------------------------ deviation
@dataclass(frozen=True, slots=True)
class TipDeviation:
    """The tool tip's world-frame displacement from where it was at ``t_from``.

    ``d(t) = p_tip(t) − p_tip(t_ref)`` for every logged sample with
    ``t_from ≤ t ≤ t_to``, where ``t_ref`` is the first logged sample at or after
    ``t_from`` (the moment compensation engaged). Per axis (x, y, z) the RMS and
    the largest absolute value of ``d`` in cm; ``*_norm_cm`` the same for ``|d|``.
    This is the seed paper's "deviation": how far the tip wandered in the world
    while it was meant to stay put.

    With a moving master the tool is *meant* to move: ``d`` is then measured
    from where the operator puts it, ``p_tip(t) − W_ref·M(t)`` (``W_ref`` the
    true vehicle pose at ``t_ref``, ``M(t)`` the master's tool pose in the
    vehicle), less its value at ``t_ref``; for a still master this is the
    displacement above. ``orient_*_deg``: the same for the tool's orientation,
    the angle of ``R_err(t)·R_err(t_ref)ᵀ`` with ``R_err = R_tip·(W_ref·M)ᵀ``
    (for a still master: the rotation away from the held orientation), RMS and
    max in degrees.
    """

    t_from: float
    t_to: float
    samples: int
    rms_cm: tuple[float, float, float]
    max_cm: tuple[float, float, float]
    rms_norm_cm: float
    max_norm_cm: float
    orient_rms_deg: float = math.nan
    orient_max_deg: float = math.nan

    def as_dict(self) -> dict[str, Any]:
        return {
            "t_from": self.t_from,
            "t_to": self.t_to,
            "samples": self.samples,
            "rms_cm": list(self.rms_cm),
            "max_cm": list(self.max_cm),
            "rms_norm_cm": self.rms_norm_cm,
            "max_norm_cm": self.max_norm_cm,
            "orient_rms_deg": self.orient_rms_deg,
            "orient_max_deg": self.orient_max_deg,
        }


def _triple(a: FloatArray) -> tuple[float, float, float]:
    return (float(a[0]), float(a[1]), float(a[2]))


def rotation_angle_deg(R: FloatArray) -> FloatArray:
    """The rotation angle of each matrix in ``R`` (..., 3, 3), degrees (robust near 0 and π)."""
    # angle = atan2(|axis·sinθ|·2, trace − 1): well conditioned at both ends
    w = np.stack(
        (R[..., 2, 1] - R[..., 1, 2], R[..., 0, 2] - R[..., 2, 0], R[..., 1, 0] - R[..., 0, 1]),
        axis=-1,
    )
    s = np.linalg.norm(w, axis=-1)
    c = np.trace(R, axis1=-2, axis2=-1) - 1.0
    out: FloatArray = np.degrees(np.arctan2(s, c))
    return out


def intended_tool(
    vehicle_ref: FloatArray, master_pos: FloatArray, master_rot: FloatArray
) -> tuple[FloatArray, FloatArray]:
    """Where the operator puts the tool in the world: ``W_ref·M``.

    Position (..., 3) and rotation (..., 3, 3), for the master's tool pose ``M``
    in the vehicle and the vehicle pose ``vehicle_ref`` (6-vector).
    """
    v = np.asarray(vehicle_ref, dtype=np.float64)
    Rw = rpy_matrix(float(v[3]), float(v[4]), float(v[5]))
    pos: FloatArray = master_pos @ Rw.T + v[:3]
    rot: FloatArray = np.einsum("ij,...jk->...ik", Rw, master_rot)
    return pos, rot


class DeviationTracker:
    """:class:`TipDeviation` computed online, one sample at a time (constant memory)."""

    def __init__(self, t_from: float) -> None:
        self.t_from = t_from
        self._ref: FloatArray | None = None
        self._vehicle_ref: FloatArray | None = None
        self._rot_ref: FloatArray | None = None
        self._sum_sq_angle = 0.0
        self._max_angle = 0.0
        self._n = 0
        self._t_last = t_from
        self._sum_sq = np.zeros(3)
        self._max = np.zeros(3)
        self._sum_sq_norm = 0.0
        self._max_norm = 0.0

    def add(
        self,
        t: float,
        tip: FloatArray,
        rot: FloatArray | None = None,
        vehicle: FloatArray | None = None,
        master_pos: FloatArray | None = None,
        master_rot: FloatArray | None = None,
    ) -> None:
        """One sample: the tip (and, for orientation and a moving master, the tool's
        rotation, the true vehicle pose and the master's tool pose in the vehicle)."""
        if t < self.t_from:
            return
        err = np.asarray(tip, dtype=np.float64)
        err_rot = None if rot is None else np.asarray(rot, dtype=np.float64)
        if vehicle is not None and master_pos is not None and master_rot is not None:
            if self._vehicle_ref is None:
                self._vehicle_ref = np.array(vehicle, dtype=np.float64)
            p_int, r_int = intended_tool(self._vehicle_ref, master_pos, master_rot)
            err = err - p_int
            if err_rot is not None:
                err_rot = err_rot @ r_int.T
        if self._ref is None:
            self._ref = err.copy()
            self._rot_ref = None if err_rot is None else err_rot.copy()
        if err_rot is not None and self._rot_ref is not None:
            angle = float(rotation_angle_deg(err_rot @ self._rot_ref.T))
            self._sum_sq_angle += angle * angle
            self._max_angle = max(self._max_angle, angle)
        d = (err - self._ref) * 100.0
        self._n += 1
        self._t_last = t
        self._sum_sq += d * d
        np.maximum(self._max, np.abs(d), out=self._max)
        norm2 = float(d @ d)
        self._sum_sq_norm += norm2
        self._max_norm = max(self._max_norm, math.sqrt(norm2))

    @property
    def started(self) -> bool:
        return self._ref is not None

    def result(self) -> TipDeviation | None:
        """The deviation so far; None before the first sample at or after ``t_from``."""
        if self._n == 0:
            return None
        return TipDeviation(
            t_from=self.t_from,
            t_to=self._t_last,
            samples=self._n,
            rms_cm=_triple(np.sqrt(self._sum_sq / self._n)),
            max_cm=_triple(self._max),
            rms_norm_cm=math.sqrt(self._sum_sq_norm / self._n),
            max_norm_cm=self._max_norm,
            orient_rms_deg=(
                math.sqrt(self._sum_sq_angle / self._n) if self._rot_ref is not None else math.nan
            ),
            orient_max_deg=self._max_angle if self._rot_ref is not None else math.nan,
        )


def check_same_wire(daemon_cfg: Config, sim_cfg: Config) -> None:
    """Raise :class:`ConfigError` unless the simulator's and the daemon's configurations
    describe the same buses, frames and joints (the world may differ: the mount pose)."""
    if daemon_cfg.can != sim_cfg.can:
        raise ConfigError("simulator and daemon configs differ in can: (buses, frames, periods)")
    if daemon_cfg.arm.joint_names != sim_cfg.arm.joint_names:
        raise ConfigError(
            f"simulator joints {list(sim_cfg.arm.joint_names)} differ from the daemon's "
            f"{list(daemon_cfg.arm.joint_names)}"
        )


def engage_time(master: MasterArm, duration_s: float) -> float | None:
    """When the scenario's operator first asks for compensation (None: never, in time)."""
    p = master.params
    if p.comp:
        return 0.0
    for event in p.switches:
        if event.comp and event.t_s <= duration_s:
            return event.t_s
    return None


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
        # the edge: commands and the daemon's heartbeat in, everything else out
        status_s = 1.0 / cfg.tasks.status_hz
        resync = {self.codec.frame_id(r): plant_params.command_timeout_s for r in COMMAND_ROLES}
        for role in STATUS_ROLES:
            resync[self.codec.frame_id(role)] = 3.0 * status_s
        listen: dict[str, list[str]] = {}
        listen.setdefault(cfg.can.command.bus, []).extend(COMMAND_ROLES)
        listen.setdefault(cfg.can.status.bus, []).extend(STATUS_ROLES)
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
        self._tx_counter: dict[str, int] = dict.fromkeys(
            (*MASTER_ROLES, *FEEDBACK_ROLES, *NAV_ROLES), 0
        )
        self._bus_of = {role: cfg.can.bus_of_role(role) for role in self._tx_counter}
        # state
        self.arm_fault = 0  # fault bits the simulated arm controller reports
        self._cmd_q = list(self.plant.setpoint())
        self._cmd_jaw = self.plant.jaw()
        self._cmd_mode = NO_COMMAND
        self._was_holding = self.plant.timed_out
        self.last_status: StatusRecord | None = None
        self.last_margin: MarginRecord | None = None
        self.last_inputs: InputsRecord | None = None
        self.counters = SimCounters()
        self._t0: float | None = None
        self._t_synced = 0.0
        self._nav_buffer: deque[NavOutput] = deque()
        self._nav_horizon = 0.0
        self._log_period_s = 1.0 / log_rate_hz
        self.timing = {
            "arm": TaskTiming("arm", cfg.can.feedback.period_s),
            "master": TaskTiming("master", cfg.can.master.period_s),
            "truth": TaskTiming("truth", self._log_period_s),
        }
        if progress_s is not None:
            self.timing["progress"] = TaskTiming("progress", progress_s)
        self._truth_rows = _Rows(_width(_TRUTH))
        self._fix_rows = _Rows(_width(_FIX), 256)
        self._dvl_rows = _Rows(_width(_DVL), 256)
        self._cmd_rows = _Rows(_width(_CMD), 4096)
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
                self._cmd_rows.append((self.scenario_time(rec.t), *self._cmd_q))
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
        counter = self._tx_counter[role]
        self._tx_counter[role] = (counter + 1) % 16
        frame_id, payload = self.codec.encode(role, values, counter)
        if self.edge.send(self._bus_of[role], frame_id, payload):
            self.counters.sent[role] += 1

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
            self._fix_rows.append((out.t_measured, t_sent, *pos, *att, 1.0 if out.outlier else 0.0))
            self.counters.nav_fixes_sent += 1
        if out.velocity is not None:
            self._send("nav_velocity", out.velocity)
            self._dvl_rows.append((out.t_measured, t_sent, *out.velocity))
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
        self._truth_rows.append(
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
        return SimLog.from_tables(
            self.cfg.arm.joint_names,
            self._truth_rows.array(),
            self._fix_rows.array(),
            self._dvl_rows.array(),
            self._cmd_rows.array(),
        )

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
            "truth_samples": len(self._truth_rows),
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
