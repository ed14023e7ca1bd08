"""The vehicle's station keeping, coupled to the daemon's workspace margin (COMP_MARGIN).

The seed paper's proposed coupling: the ROV's station-keeping controller is
told how far the arm is from running out of workspace and re-centres the
vehicle. The daemon sends, with every heartbeat, the latest complete margin
and a *suggested correction*: the vehicle translation (vehicle frame, m) that
centres the arm between its walls (``docs/can-frames.md``, "Workspace
margin"). This module is the simulated vehicle's side of it.

The model (:class:`StationKeeper`), per axis of the world frame:

* **set-point**: the station-keeping controller's own set-point ``s`` (an
  offset from the station the scenario's motion is about) takes the
  correction as an offset, fed in as an integral: ``ds/dt = dz(c) / T_i``
  where ``c`` is the latest correction turned into the world frame with the
  vehicle's attitude when it arrived and ``dz`` a deadband (``|c| <=
  deadband`` per axis counts as 0, beyond it the excess counts). An integral,
  not a jump to ``position + c``: the daemon rebuilds its margin only every
  few seconds (the walks are spread over status ticks) and repeats the latest
  one at 10 Hz, so a correction is stale and seen about 30 times; integrating
  it with ``T_i`` several times that age is a loop that settles (phase
  margin about 55° for the defaults). The set-point stays within
  ``max_offset_m`` of the station per axis (the pilot's leash) and within
  ``max_lead_m`` of the vehicle (anti-windup: while the speed bound holds
  the vehicle back, a stale correction would otherwise keep driving the
  set-point on, and the vehicle overshoots by what it ran ahead).
* **vehicle**: the offset ``o`` follows the set-point as a first-order
  response, ``v_wanted = (s − o) / T_r``, with the speed bounded
  (``|v| <= max_speed_mps``, 3-D) and the acceleration bounded
  (``|a| <= max_accel_mps2``): a work-class ROV's thrusters re-centring it
  slowly, while the arm holds the tool.
* **latency**: a frame acts ``delay_s`` after it arrived (the vehicle
  controller's cycle and the thrusters' response). It also makes the model
  causal with the simulator's navigation look-ahead
  (:data:`~orion_daemon.sim.can_sim.NAV_LOOKAHEAD_S`): the pose up to
  ``delay_s`` ahead depends only on frames already received.
* **no margin**: a frame with ``Closest = 15`` (the daemon does not hold the
  tool, or has no margin yet) or no frame for ``timeout_s`` stops the
  integral: the set-point is held where it is. So does a frame that comes
  while the daemon's heartbeat reports COMP_SATURATED (``hold_when_saturated``):
  the daemon walks its margin from the *commanded* joints, and while the arm
  is saturated those no longer hold the tool, so the correction is not about
  the held point (measured: following it there drove the vehicle on past the
  opposite wall, ``docs/results/station_keeping.md``).

The vehicle's true pose is the scenario's motion plus the offset (world
frame, translation only: the frame carries no rotation correction):
:class:`StationKeptMotion`. The state is integrated lazily on a fixed step
(``step_s``) with constant acceleration inside a step, so ``pose`` and
``velocity`` are exact derivatives of each other and the result does not
depend on when or how often it is asked.

:class:`CouplingRecorder` keeps what the vehicle side heard (heartbeats'
fault bits, margin frames) and the station keeper's offset, for scoring.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import pinocchio as pin
from numpy.typing import NDArray

from orion_daemon.config.schema import Invalid, check_positive, check_range
from orion_daemon.core.modes import Status
from orion_daemon.core.records import MarginRecord, StatusRecord
from orion_daemon.sim.vehicle import Vec, VehicleMotion

FloatArray = NDArray[np.float64]
#: ``Closest`` value of a COMP_MARGIN without a margin (not holding, or not built yet).
NO_MARGIN = 15
#: Steps of history kept for look-ups behind the newest one (s = this × step_s).
HISTORY_STEPS = 1000
#: Offset trace sampling: every this many steps.
TRACE_EVERY = 10


@dataclass(frozen=True, slots=True)
class StationKeepingParams:
    """The station-keeping model's parameters (see the module docstring).

    Scenario key ``station_keeping`` (every key optional, defaults below).
    """

    enabled: bool = True
    #: Integral time of the set-point: the correction moves it at c / T_i (s).
    integral_time_s: float = 8.0
    #: Time constant of the vehicle's first-order response to its set-point (s).
    response_time_s: float = 2.0
    #: Speed bound of the re-centring motion (m/s, 3-D).
    max_speed_mps: float = 0.05
    #: Acceleration bound (m/s², 3-D).
    max_accel_mps2: float = 0.025
    #: Per-axis deadband on the correction (m): smaller corrections are ignored.
    deadband_m: float = 0.01
    #: The set-point stays within this of the station, per axis (m).
    max_offset_m: float = 0.5
    #: ... and within this of the vehicle's offset, per axis (m; anti-windup).
    max_lead_m: float = 0.1
    #: Hold the set-point while the daemon reports COMP_SATURATED.
    hold_when_saturated: bool = True
    #: A frame acts this long after it arrived (s).
    delay_s: float = 0.2
    #: No frame for this long: the set-point is held (s).
    timeout_s: float = 0.5
    #: Integration step (s).
    step_s: float = 0.01

    def check(self) -> None:
        check_range("integral_time_s", self.integral_time_s, 0.5, 600.0, "s")
        check_range("response_time_s", self.response_time_s, 0.05, 120.0, "s")
        check_range("max_speed_mps", self.max_speed_mps, 1e-4, 1.0, "m/s")
        check_range("max_accel_mps2", self.max_accel_mps2, 1e-4, 2.0, "m/s²")
        check_range("deadband_m", self.deadband_m, 0.0, 0.5, "m")
        check_range("max_offset_m", self.max_offset_m, 0.0, 5.0, "m")
        check_range("max_lead_m", self.max_lead_m, 0.0, 5.0, "m")
        check_range("delay_s", self.delay_s, 0.0, 5.0, "s")
        check_positive("timeout_s", self.timeout_s, "a timeout > 0 s")
        check_range("step_s", self.step_s, 1e-4, 0.1, "s")
        if self.timeout_s < self.step_s:
            raise Invalid("timeout_s", self.timeout_s, f"a timeout >= step_s ({self.step_s} s)")


@dataclass(frozen=True, slots=True)
class _Input:
    t_effective: float
    correction_world: FloatArray | None  # None: a frame without a margin
    t_received: float


@dataclass
class StationKeeperStats:
    frames: int = 0
    no_margin_frames: int = 0
    #: Frames ignored because the daemon reported COMP_SATURATED.
    saturated_frames: int = 0
    #: Frames that arrived after the model was integrated past their effect time
    #: (only possible in real time with ``delay_s`` below the nav look-ahead):
    #: applied at the next step.
    late_frames: int = 0


class StationKeeper:
    """The set-point integral and the bounded first-order vehicle response, lazily integrated."""

    def __init__(self, params: StationKeepingParams) -> None:
        params.check()
        self.params = params
        self.stats = StationKeeperStats()
        self._pending: deque[_Input] = deque()
        self._active: _Input | None = None
        # state at the start of step k = self._k: offset, velocity, set-point
        self._k = 0
        self._o = np.zeros(3)
        self._v = np.zeros(3)
        self._s = np.zeros(3)
        # history: step index -> (offset, velocity, acceleration) at the step's start
        self._hist: deque[tuple[int, FloatArray, FloatArray, FloatArray]] = deque(
            maxlen=HISTORY_STEPS
        )
        self.trace: list[tuple[float, float, float, float, float, float, float]] = []

    # ------------------------------------------------------------ input
    def on_margin(
        self, t: float, correction_world: FloatArray | None, saturated: bool = False
    ) -> None:
        """A COMP_MARGIN heard at scenario time ``t`` (correction in the world frame, or None).

        ``saturated``: the daemon's latest heartbeat carried COMP_SATURATED.
        """
        self.stats.frames += 1
        if correction_world is None:
            self.stats.no_margin_frames += 1
        elif saturated and self.params.hold_when_saturated:
            self.stats.saturated_frames += 1
            correction_world = None
        t_eff = t + self.params.delay_s
        first_open = self._k * self.params.step_s  # steps before it are integrated
        if t_eff < first_open:
            self.stats.late_frames += 1
            t_eff = first_open
        self._pending.append(_Input(t_eff, correction_world, t))

    # ------------------------------------------------------------ integration
    def _step(self) -> None:
        """Integrate step ``self._k`` with the inputs effective at its start."""
        p = self.params
        t = self._k * p.step_s
        while self._pending and self._pending[0].t_effective <= t + 1e-12:
            self._active = self._pending.popleft()
        c = self._correction(t)
        if c is not None:
            s = self._s + c * (p.step_s / p.integral_time_s)
            s = np.clip(s, self._o - p.max_lead_m, self._o + p.max_lead_m)
            self._s = np.clip(s, -p.max_offset_m, p.max_offset_m)
        v_want = (self._s - self._o) / p.response_time_s
        speed = float(np.linalg.norm(v_want))
        if speed > p.max_speed_mps:
            v_want *= p.max_speed_mps / speed
        a = (v_want - self._v) / p.step_s
        acc = float(np.linalg.norm(a))
        if acc > p.max_accel_mps2:
            a *= p.max_accel_mps2 / acc
        self._hist.append((self._k, self._o.copy(), self._v.copy(), a))
        if self._k % TRACE_EVERY == 0:
            ox, oy, oz = map(float, self._o)
            sx, sy, sz = map(float, self._s)
            self.trace.append((t, ox, oy, oz, sx, sy, sz))
        h = p.step_s
        self._o = self._o + self._v * h + 0.5 * a * h * h
        self._v = self._v + a * h
        self._k += 1

    def _correction(self, t: float) -> FloatArray | None:
        """The deadbanded correction in force at ``t`` (None: hold the set-point)."""
        inp = self._active
        if inp is None or inp.correction_world is None:
            return None
        if t - self.params.delay_s - inp.t_received > self.params.timeout_s:
            return None
        c = inp.correction_world
        db = self.params.deadband_m
        out: FloatArray = np.sign(c) * np.maximum(np.abs(c) - db, 0.0)
        return out

    def state(self, t: float) -> tuple[FloatArray, FloatArray]:
        """Offset and its velocity at scenario time ``t`` (world frame, m and m/s)."""
        h = self.params.step_s
        k = max(0, math.floor(t / h + 1e-9))
        while self._k <= k:
            self._step()
        k0 = self._hist[0][0]
        if k < k0:
            raise ValueError(f"t = {t} s is older than the kept history (from {k0 * h} s)")
        _, o, v, a = self._hist[k - k0]
        tau = max(0.0, t - k * h)
        return o + v * tau + 0.5 * a * tau * tau, v + a * tau

    def setpoint(self) -> FloatArray:
        """The set-point at the newest integrated step."""
        return self._s.copy()

    def summary(self) -> dict[str, Any]:
        """Counters and the set-point as plain data (the simulator's stats)."""
        k = self.stats
        return {
            "frames": k.frames,
            "no_margin_frames": k.no_margin_frames,
            "saturated_frames": k.saturated_frames,
            "late_frames": k.late_frames,
            "setpoint_m": [round(float(x), 4) for x in self._s],
        }


class StationKeptMotion:
    """The scenario's vehicle motion plus the station keeper's offset (world translation)."""

    def __init__(self, base: VehicleMotion, keeper: StationKeeper) -> None:
        self.base = base
        self.keeper = keeper

    @classmethod
    def build(
        cls, base: VehicleMotion, params: StationKeepingParams | None
    ) -> StationKeptMotion | None:
        """``base`` station-kept by ``params``; None when there are none or they are disabled."""
        if params is None or not params.enabled:
            return None
        return cls(base, StationKeeper(params))

    def pose(self, t: float) -> Vec:
        o, _ = self.keeper.state(t)
        out: Vec = self.base.pose(t).copy()
        out[:3] += o
        return out

    def velocity(self, t: float) -> Vec:
        _, v = self.keeper.state(t)
        out: Vec = self.base.velocity(t).copy()
        out[:3] += v
        return out

    def on_margin(self, t: float, rec: MarginRecord, status: StatusRecord | None = None) -> None:
        """Hand a COMP_MARGIN heard at scenario time ``t`` to the keeper, in the world frame.

        ``status``: the daemon's latest heartbeat (sent just before the margin frame).
        """
        if rec.closest == NO_MARGIN or not all(math.isfinite(c) for c in rec.correction_m):
            self.keeper.on_margin(t, None)
            return
        saturated = status is not None and bool(status.faults & int(Status.COMP_SATURATED))
        att = self.base.pose(t)
        R = np.asarray(pin.rpy.rpyToMatrix(float(att[3]), float(att[4]), float(att[5])))
        self.keeper.on_margin(t, R @ np.asarray(rec.correction_m, dtype=np.float64), saturated)


# ------------------------------------------------------------------------------ recording
@dataclass(frozen=True)
class CouplingLog:
    """What the vehicle side heard, and what its station keeping did (scenario time)."""

    status_t: FloatArray
    status_faults: NDArray[np.int64]
    margin_t: FloatArray
    margin_m: FloatArray  # (n, 3)
    correction_m: FloatArray  # (n, 3), vehicle frame
    closest: NDArray[np.int64]
    #: Station keeper's offset and set-point (world, m), sampled every TRACE_EVERY steps;
    #: empty without station keeping.
    offset_t: FloatArray
    offset_m: FloatArray  # (n, 3)
    setpoint_m: FloatArray  # (n, 3)

    def saturated(self) -> NDArray[np.bool_]:
        """Per heartbeat: the daemon reported COMP_SATURATED."""
        out: NDArray[np.bool_] = (self.status_faults & int(Status.COMP_SATURATED)) != 0
        return out


@dataclass
class CouplingRecorder:
    """Accumulates heartbeats, margin frames and the keeper's trace for a :class:`CouplingLog`."""

    status: list[tuple[float, int]] = field(default_factory=list)
    margins: list[tuple[float, float, float, float, float, float, float, int]] = field(
        default_factory=list
    )

    def on_status(self, t: float, rec: StatusRecord) -> None:
        self.status.append((t, rec.faults))

    def on_margin(self, t: float, rec: MarginRecord) -> None:
        self.margins.append((t, *rec.margin_m, *rec.correction_m, rec.closest))

    def log(self, keeper: StationKeeper | None) -> CouplingLog:
        st = np.array(self.status, dtype=np.float64).reshape(-1, 2)
        mg = np.array(self.margins, dtype=np.float64).reshape(-1, 8)
        tr = np.array(keeper.trace if keeper else [], dtype=np.float64).reshape(-1, 7)
        return CouplingLog(
            status_t=st[:, 0].copy(),
            status_faults=st[:, 1].astype(np.int64),
            margin_t=mg[:, 0].copy(),
            margin_m=mg[:, 1:4].copy(),
            correction_m=mg[:, 4:7].copy(),
            closest=mg[:, 7].astype(np.int64),
            offset_t=tr[:, 0].copy(),
            offset_m=tr[:, 1:4].copy(),
            setpoint_m=tr[:, 4:7].copy(),
        )
