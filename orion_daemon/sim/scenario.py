"""Simulation scenarios: what the vehicle does, what the navigation reports, what the operator does.

A scenario is one YAML file in ``orion_daemon/sim/scenarios/`` loaded strictly into the
frozen :class:`Scenario` (unknown keys, wrong types and broken rules are a
:class:`~orion_daemon.core.errors.ConfigError` naming file, key and value). The
``vehicle`` mapping is a tagged union chosen by its ``type`` key
(``sinusoid``, ``sinusoid6dof``, ``drift`` or ``irregular``); ``type`` is read
first so that an error inside the chosen variant names the exact key.

``irregular`` is the general form a real ROV needs: sines on world axes
(x, y, z, roll, pitch, yaw; a heave swell is a sine on z) and on the vehicle's
own axes (surge, sway, heave: displacements along the vehicle's nose, side
and up, turned with its attitude), each with its explicit phase, plus an
optional smooth random walk bounded by a box (:class:`RandomWalkSpec`).

``station_keeping`` (optional mapping, keys of
:class:`~orion_daemon.sim.station_keeping.StationKeepingParams`) adds the
vehicle's station keeping that consumes the daemon's COMP_MARGIN and
re-centres the vehicle; ``enabled: false`` keeps the parameters and turns it off.

Units in scenario files: metres, m/s, seconds; angles of the vehicle's
attitude motion in degrees (``*_deg``), everything else in radians
(``*_rad``). ``table_row`` carries the seed paper's Table I figures in cm for
reference only; nothing in the simulation reads it.

:func:`tool_world_pose` is the ground truth the benchmark scores against:
``worldMvehicle · vehicleMarm · fk(q)`` with the *true* vehicle pose and the
*true* (simulated) link angles.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Literal, Protocol

import numpy as np
import pinocchio as pin

from orion_daemon.config.schema import (
    Invalid,
    check_positive,
    check_range,
    load_dataclass,
    read_yaml,
)
from orion_daemon.core.errors import ConfigError
from orion_daemon.sim.master import MasterArm, MasterParams
from orion_daemon.sim.navsensor import NavSensor, NavSensorParams
from orion_daemon.sim.station_keeping import StationKeepingParams
from orion_daemon.sim.vehicle import (
    PAPER_PHASES,
    IrregularMotion,
    RandomWalk,
    Sinusoid6Dof,
    SinusoidMotion,
    StationKeepingDrift,
    SumOfSines,
    Vec,
    VehicleMotion,
)

Triple = tuple[float, float, float]
_ZERO3: Triple = (0.0, 0.0, 0.0)
AXIS_NAMES = ("x", "y", "z", "roll", "pitch", "yaw")
AxisName = Literal["x", "y", "z", "roll", "pitch", "yaw"]

#: Extra drift generated past the scenario's end, for look-ups slightly past it.
DRIFT_MARGIN_S = 10.0


def _origin(origin_m: Triple, origin_deg: Triple) -> tuple[float, ...]:
    return (*origin_m, *(math.radians(a) for a in origin_deg))


def _check_radius_speed(radius_m: Triple, speed_mps: float) -> None:
    for i, r in enumerate(radius_m):
        check_range(f"radius_m[{i}]", r, 0.0, 5.0, "m")
    check_range("speed_mps", speed_mps, 0.0, 5.0, "m/s")
    if speed_mps > 0 and max(radius_m) == 0:
        raise Invalid("radius_m", radius_m, "a non-zero radius when speed_mps > 0")


@dataclass(frozen=True, slots=True)
class SinusoidVehicle:
    """The paper's gantry sinusoid (reading documented in :mod:`orion_daemon.sim.vehicle`)."""

    type: Literal["sinusoid"]
    radius_m: Triple
    speed_mps: float
    phase_rad: Triple = PAPER_PHASES
    origin_m: Triple = _ZERO3
    origin_deg: Triple = _ZERO3

    def check(self) -> None:
        _check_radius_speed(self.radius_m, self.speed_mps)


@dataclass(frozen=True, slots=True)
class Sinusoid6DofVehicle:
    """The gantry sinusoid plus roll/pitch/yaw sinusoids."""

    type: Literal["sinusoid6dof"]
    radius_m: Triple
    speed_mps: float
    angular_amplitude_deg: Triple
    angular_period_s: Triple
    angular_phase_rad: Triple = _ZERO3
    phase_rad: Triple = PAPER_PHASES
    origin_m: Triple = _ZERO3
    origin_deg: Triple = _ZERO3

    def check(self) -> None:
        _check_radius_speed(self.radius_m, self.speed_mps)
        for i, a in enumerate(self.angular_amplitude_deg):
            check_range(f"angular_amplitude_deg[{i}]", a, 0.0, 45.0, "°")
        for i, p in enumerate(self.angular_period_s):
            check_positive(f"angular_period_s[{i}]", p, "a period > 0 s")


@dataclass(frozen=True, slots=True)
class DriftSine:
    """A deterministic sinusoid on one axis; amplitude in m (x, y, z) or ° (roll, pitch, yaw)."""

    axis: AxisName
    amplitude: float
    period_s: float
    phase_rad: float = 0.0

    def check(self) -> None:
        check_range("amplitude", self.amplitude, 0.0, 45.0, "m or °")
        check_positive("period_s", self.period_s, "a period > 0 s")


@dataclass(frozen=True, slots=True)
class DriftVehicle:
    """Station keeping: sines plus a seeded, smooth random drift bounded by a box.

    ``sigma_*``: stationary standard deviation of the random part;
    ``period_s``: its natural period per axis (x, y, z, roll, pitch, yaw);
    ``box_*``: half-width of the station-keeping box per axis.
    """

    type: Literal["drift"]
    sigma_m: Triple
    sigma_deg: Triple
    period_s: tuple[float, float, float, float, float, float]
    box_m: Triple
    box_deg: Triple
    sines: tuple[DriftSine, ...] = ()
    origin_m: Triple = _ZERO3
    origin_deg: Triple = _ZERO3

    def check(self) -> None:
        for i, s in enumerate(self.sigma_m):
            check_range(f"sigma_m[{i}]", s, 0.0, 5.0, "m")
        for i, s in enumerate(self.sigma_deg):
            check_range(f"sigma_deg[{i}]", s, 0.0, 30.0, "°")
        for i, p in enumerate(self.period_s):
            check_range(f"period_s[{i}]", p, 0.5, 3600.0, "s")
        for i, b in enumerate(self.box_m):
            check_positive(f"box_m[{i}]", b, "a box half-width > 0 m")
        for i, b in enumerate(self.box_deg):
            check_positive(f"box_deg[{i}]", b, "a box half-width > 0°")


MotionAxisName = Literal[
    "x", "y", "z", "roll", "pitch", "yaw", "surge", "sway", "heave"
]  # fmt: skip
BODY_AXES = ("surge", "sway", "heave")


@dataclass(frozen=True, slots=True)
class MotionSine:
    """``amplitude·sin(2π t / period_s + phase_rad)`` on one axis.

    World axes x, y, z (m) and roll, pitch, yaw (°); body axes surge, sway,
    heave (m, along the vehicle's own x, y, z). The phase has no default: a
    sum of sines is only defined with its phases.
    """

    axis: MotionAxisName
    amplitude: float
    period_s: float
    phase_rad: float

    def check(self) -> None:
        angle = self.axis in ("roll", "pitch", "yaw")
        if angle:
            check_range("amplitude", self.amplitude, 0.0, 45.0, "°")
        else:
            check_range("amplitude", self.amplitude, 0.0, 5.0, "m")
        check_range("period_s", self.period_s, 0.5, 3600.0, "s")
        check_range("phase_rad", self.phase_rad, -2.0 * math.pi, 2.0 * math.pi, "rad")


@dataclass(frozen=True, slots=True)
class RandomWalkSpec:
    """A smooth random walk on all six world axes (:class:`~orion_daemon.sim.vehicle.RandomWalk`).

    ``sigma_mps`` / ``sigma_dps``: stationary σ of the wander rate (x, y, z in
    m/s; roll, pitch, yaw in °/s); ``tau_s``: its correlation time; ``box_*``:
    the walk's half-width bound per axis (it saturates smoothly there).
    """

    sigma_mps: Triple
    sigma_dps: Triple
    tau_s: float
    box_m: Triple
    box_deg: Triple

    def check(self) -> None:
        for i, v in enumerate(self.sigma_mps):
            check_range(f"sigma_mps[{i}]", v, 0.0, 1.0, "m/s")
        for i, v in enumerate(self.sigma_dps):
            check_range(f"sigma_dps[{i}]", v, 0.0, 10.0, "°/s")
        check_range("tau_s", self.tau_s, 0.1, 3600.0, "s")
        for i, b in enumerate(self.box_m):
            check_range(f"box_m[{i}]", b, 1e-4, 10.0, "m")
        for i, b in enumerate(self.box_deg):
            check_range(f"box_deg[{i}]", b, 1e-3, 45.0, "°")


@dataclass(frozen=True, slots=True)
class IrregularVehicle:
    """World- and body-frame sines with explicit phases, plus an optional random walk."""

    type: Literal["irregular"]
    sines: tuple[MotionSine, ...] = ()
    random_walk: RandomWalkSpec | None = None
    origin_m: Triple = _ZERO3
    origin_deg: Triple = _ZERO3

    def check(self) -> None:
        if not self.sines and self.random_walk is None:
            raise Invalid("sines", self.sines, "at least one sine or a random_walk")


VehicleSpec = SinusoidVehicle | Sinusoid6DofVehicle | DriftVehicle | IrregularVehicle
_VEHICLE_TYPES: dict[
    str, type[SinusoidVehicle | Sinusoid6DofVehicle | DriftVehicle | IrregularVehicle]
] = {
    "sinusoid": SinusoidVehicle,
    "sinusoid6dof": Sinusoid6DofVehicle,
    "drift": DriftVehicle,
    "irregular": IrregularVehicle,
}


@dataclass(frozen=True, slots=True)
class TableRow:
    """The seed paper's Table I row this scenario reproduces (reference only, cm and cm/s)."""

    radius_cm: Triple
    speed_cm_s: float
    deviation_cm: Triple  # x, y, z (the paper's table labels the third "y": a typo for z)

    def check(self) -> None:
        check_positive("speed_cm_s", self.speed_cm_s, "a speed > 0 cm/s")


@dataclass(frozen=True, slots=True)
class Scenario:
    name: str
    duration_s: float
    seed: int
    vehicle: VehicleSpec
    master: MasterParams
    nav: NavSensorParams = NavSensorParams()
    description: str = ""
    table_row: TableRow | None = None
    #: The vehicle's station keeping consuming COMP_MARGIN (None or ``enabled: false``: none).
    station_keeping: StationKeepingParams | None = None

    def check(self) -> None:
        if not self.name:
            raise Invalid("name", self.name, "a non-empty scenario name")
        check_range("duration_s", self.duration_s, 0.001, 86400.0, "s")
        if self.seed < 0:
            raise Invalid("seed", self.seed, "an integer ≥ 0")


def _precheck_vehicle(data: object, source: str) -> None:
    """Pick the vehicle variant by ``type`` and validate it alone, for exact error keys."""
    if not isinstance(data, Mapping) or "vehicle" not in data:
        return  # the full load reports it
    vehicle = data["vehicle"]
    choices = ", ".join(repr(k) for k in _VEHICLE_TYPES)
    if not isinstance(vehicle, Mapping):
        raise ConfigError(f"{source}: vehicle: got {vehicle!r}, expected a mapping with a type key")
    kind = vehicle.get("type")
    cls = _VEHICLE_TYPES.get(kind) if isinstance(kind, str) else None
    if cls is None:
        shown = "<missing>" if "type" not in vehicle else repr(kind)
        raise ConfigError(f"{source}: vehicle.type: got {shown}, expected one of {choices}")
    load_dataclass(cls, vehicle, source, "vehicle")


def load_scenario(path: Path) -> Scenario:
    """Read and validate one scenario file (raises ConfigError naming file and key)."""
    return scenario_from_dict(read_yaml(path), str(path))


def scenario_from_dict(data: object, source: str) -> Scenario:
    """Validate parsed scenario data exactly as a file is (``source`` names it in errors)."""
    _precheck_vehicle(data, source)
    return load_dataclass(Scenario, data, source)


def list_scenarios(directory: Path) -> list[Path]:
    """The scenario files in ``directory``, sorted by name."""
    return sorted(p for p in directory.glob("*.yaml") if p.is_file())


def build_vehicle(s: Scenario, seed: int | None = None) -> VehicleMotion:
    """The true vehicle motion of ``s`` (``seed`` defaults to ``s.seed``; drift and
    the random walk use it)."""
    v = s.vehicle
    origin = _origin(v.origin_m, v.origin_deg)
    if isinstance(v, IrregularVehicle):
        return _irregular(v, origin, s.duration_s, s.seed if seed is None else seed)
    if isinstance(v, SinusoidVehicle):
        return SinusoidMotion(v.radius_m, v.speed_mps, v.phase_rad, origin)
    if isinstance(v, Sinusoid6DofVehicle):
        return Sinusoid6Dof(
            v.radius_m,
            v.speed_mps,
            [math.radians(a) for a in v.angular_amplitude_deg],
            v.angular_period_s,
            v.angular_phase_rad,
            v.phase_rad,
            origin,
        )
    terms = []
    for sine in v.sines:
        axis = AXIS_NAMES.index(sine.axis)
        amplitude = sine.amplitude if axis < 3 else math.radians(sine.amplitude)
        terms.append((axis, amplitude, 2.0 * math.pi / sine.period_s, sine.phase_rad))
    return StationKeepingDrift(
        SumOfSines(terms, origin),
        sigma=(*v.sigma_m, *(math.radians(a) for a in v.sigma_deg)),
        period=v.period_s,
        box=(*v.box_m, *(math.radians(a) for a in v.box_deg)),
        duration=s.duration_s + DRIFT_MARGIN_S,
        seed=s.seed if seed is None else seed,
    )


def _irregular(
    v: IrregularVehicle, origin: tuple[float, ...], duration_s: float, seed: int
) -> IrregularMotion:
    world: list[tuple[int, float, float, float]] = []
    body: list[tuple[int, float, float, float]] = []
    for sine in v.sines:
        omega = 2.0 * math.pi / sine.period_s
        if sine.axis in BODY_AXES:
            body.append((BODY_AXES.index(sine.axis), sine.amplitude, omega, sine.phase_rad))
            continue
        axis = AXIS_NAMES.index(sine.axis)
        amplitude = sine.amplitude if axis < 3 else math.radians(sine.amplitude)
        world.append((axis, amplitude, omega, sine.phase_rad))
    walk = None
    if v.random_walk is not None:
        w = v.random_walk
        walk = RandomWalk(
            sigma_rate=(*w.sigma_mps, *(math.radians(a) for a in w.sigma_dps)),
            tau=w.tau_s,
            box=(*w.box_m, *(math.radians(a) for a in w.box_deg)),
            duration=duration_s + DRIFT_MARGIN_S,
            seed=seed,
        )
    return IrregularMotion(SumOfSines(world, origin), SumOfSines(body) if body else None, walk)


def build_nav(
    s: Scenario, seed: int | None = None, motion: VehicleMotion | None = None
) -> NavSensor:
    """The navigation sensor of ``s`` watching ``motion`` (default: a fresh
    :func:`build_vehicle` with the same seed)."""
    seed = s.seed if seed is None else seed
    if motion is None:
        motion = build_vehicle(s, seed)
    return NavSensor(motion, s.nav, seed)


def build_master(s: Scenario) -> MasterArm:
    return MasterArm(s.master)


# --- ground truth --------------------------------------------------------------------------


class ForwardKinematics(Protocol):
    def fk(self, q: np.ndarray) -> pin.SE3:
        """Tool pose in the arm base frame."""
        ...


def pose_to_se3(pose: Vec | tuple[float, ...]) -> pin.SE3:
    """A 6-vector ``(x, y, z, roll, pitch, yaw)`` as ``worldMvehicle``."""
    p = np.asarray(pose, dtype=np.float64)
    return pin.SE3(pin.rpy.rpyToMatrix(float(p[3]), float(p[4]), float(p[5])), p[:3].copy())


def tool_world_pose(
    worldMvehicle: pin.SE3, vehicleMarm: pin.SE3, q: np.ndarray, kin: ForwardKinematics
) -> pin.SE3:
    """True world-frame tool pose: ``worldMvehicle · vehicleMarm · kin.fk(q)``."""
    return worldMvehicle * vehicleMarm * kin.fk(np.asarray(q, dtype=np.float64))


class GroundTruth:
    """Tool pose in the world from the true vehicle motion and the true link angles."""

    def __init__(self, motion: VehicleMotion, vehicleMarm: pin.SE3, kin: ForwardKinematics) -> None:
        self.motion = motion
        self.vehicleMarm = vehicleMarm
        self.kin = kin

    def tool_pose(self, t: float, q: np.ndarray | tuple[float, ...]) -> pin.SE3:
        return tool_world_pose(
            pose_to_se3(self.motion.pose(t)), self.vehicleMarm, np.asarray(q), self.kin
        )
