"""The hardware configuration as frozen values: buses, streams, arm, tasks, control.

:func:`orion_daemon.config.load.load_config` builds a :class:`Config` from
``hwconfig/orion7p.yaml``; every ``check()`` here is a rule the loader applies.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal

from orion_daemon.config.limits import JointLimit
from orion_daemon.config.motion import CompensationParams, IkParams, PredictorConfig
from orion_daemon.config.schema import Invalid, check_positive

CONFIG_VERSION = 1


@dataclass(frozen=True, slots=True)
class BusConfig:
    """One CAN channel as python-can opens it."""

    interface: str
    channel: str
    bitrate: int = 1_000_000

    def check(self) -> None:
        if not self.interface:
            raise Invalid("interface", self.interface, "a python-can interface name")
        if not self.channel:
            raise Invalid("channel", self.channel, "a channel name such as can0")
        check_positive("bitrate", self.bitrate, "a bitrate > 0 bit/s")


@dataclass(frozen=True, slots=True)
class InputStream:
    """A stream the daemon reads: which bus, how often it should arrive, when it is stale."""

    bus: str
    period_s: float
    timeout_s: float
    #: DBC names of frames of this stream a site may not send (a DVL that is not
    #: fitted: NAV_VELOCITY). Each still has its own age and counter check, and is
    #: reported when missing, but the stream's freshness needs only the others.
    optional_frames: tuple[str, ...] = ()
    #: A timeout that follows a slow sender (0: off, ``timeout_s`` alone). The stream
    #: also stays fresh while its age is within this many of its own frame intervals
    #: (the median of its latest 16, measured on its first required frame), up to
    #: ``max_timeout_s``: one lost fix of a 1 Hz position sensor is then not an outage.
    #: A sender faster than ``timeout_s / timeout_intervals`` keeps ``timeout_s``.
    timeout_intervals: float = 0.0
    #: The longest that timeout grows to, s (used with ``timeout_intervals`` > 0).
    max_timeout_s: float = 0.0

    def check(self) -> None:
        check_positive("period_s", self.period_s, "a frame period > 0 s")
        if not self.timeout_s > self.period_s:
            raise Invalid("timeout_s", self.timeout_s, f"a timeout > period_s ({self.period_s} s)")
        if self.timeout_intervals == 0.0:
            return
        if not self.timeout_intervals >= 1.5:
            raise Invalid(
                "timeout_intervals",
                self.timeout_intervals,
                "0 (off) or at least 1.5 frame intervals (one lost frame must not be an outage)",
            )
        if not self.max_timeout_s >= self.timeout_s:
            raise Invalid(
                "max_timeout_s", self.max_timeout_s, f"a timeout >= timeout_s ({self.timeout_s} s)"
            )


@dataclass(frozen=True, slots=True)
class OutputStream:
    bus: str


@dataclass(frozen=True, slots=True)
class FrameNames:
    """DBC message name for every frame role the daemon reads or writes."""

    master_a: str = "MASTER_ARM_A"
    master_b: str = "MASTER_ARM_B"
    master_aux: str = "MASTER_AUX"
    feedback_a: str = "ARM_FB_A"
    feedback_b: str = "ARM_FB_B"
    feedback_aux: str = "ARM_FB_AUX"
    command_a: str = "ARM_CMD_A"
    command_b: str = "ARM_CMD_B"
    command_aux: str = "ARM_CMD_AUX"
    nav_pos_xy: str = "NAV_POS_XY"
    nav_pos_z: str = "NAV_POS_Z"
    nav_attitude: str = "NAV_ATTITUDE"
    nav_velocity: str = "NAV_VELOCITY"
    status: str = "DAEMON_STATUS"
    status_margin: str = "COMP_MARGIN"
    status_inputs: str = "DAEMON_INPUTS"

    def roles(self) -> dict[str, str]:
        return {f.name: getattr(self, f.name) for f in dataclasses.fields(self)}


#: The daemon's heartbeat frames, all sent on the status bus each status tick, in order.
STATUS_ROLES = ("status", "status_inputs", "status_margin")


@dataclass(frozen=True, slots=True)
class CanConfig:
    dbc: Path
    buses: dict[str, BusConfig]
    master: InputStream
    feedback: InputStream
    nav: InputStream
    command: OutputStream
    status: OutputStream
    frames: FrameNames = field(default_factory=FrameNames)
    #: Optional ID overrides (DBC message name -> 11-bit ID), to remap without editing the DBC.
    frame_ids: dict[str, int] = field(default_factory=dict)
    #: A rejection reason is logged at most once per this interval (counts are always kept).
    reject_log_interval_s: float = 5.0

    def check(self) -> None:
        if not self.buses:
            raise Invalid("buses", self.buses, "at least one bus")
        seen: dict[tuple[str, str], str] = {}
        for name, bus in self.buses.items():
            key = (bus.interface, bus.channel)
            if key in seen:
                raise Invalid(
                    f"buses.{name}.channel",
                    bus.channel,
                    f"a channel not already used by {seen[key]}",
                )
            seen[key] = name
        for stream in ("master", "feedback", "nav", "command", "status"):
            bus = getattr(self, stream).bus
            if bus not in self.buses:
                raise Invalid(f"{stream}.bus", bus, "one of the buses: " + ", ".join(self.buses))
        names = self.frames.roles()
        for stream in ("master", "feedback", "nav"):
            own = [n for role, n in names.items() if role.split("_", 1)[0] == stream]
            for i, name in enumerate(getattr(self, stream).optional_frames):
                if name not in own:
                    raise Invalid(
                        f"{stream}.optional_frames[{i}]", name, "one of " + ", ".join(own)
                    )
            if set(own) <= set(getattr(self, stream).optional_frames):
                raise Invalid(f"{stream}.optional_frames", own, "at least one required frame")
        for name, can_id in self.frame_ids.items():
            if not 0 <= can_id <= 0x7FF:
                raise Invalid(f"frame_ids.{name}", can_id, "an 11-bit CAN ID (0..0x7FF)")
        check_positive("reject_log_interval_s", self.reject_log_interval_s)

    def bus_of_role(self, role: str) -> str:
        """Name of the bus a frame role travels on."""
        stream = role.split("_", 1)[0]  # master_a -> master, nav_pos_xy -> nav, status
        return str(getattr(self, stream).bus)


@dataclass(frozen=True, slots=True)
class JawLimit:
    min: float
    max: float

    def check(self) -> None:
        if not self.min < self.max:
            raise Invalid("max", self.max, f"a value greater than min ({self.min})")

    def clamp(self, jaw: float) -> float:
        return min(max(jaw, self.min), self.max)


@dataclass(frozen=True, slots=True)
class MountPose:
    """``vehicleMarm``: where the arm base sits on the vehicle (m, rad; rpy as records.py)."""

    xyz: tuple[float, float, float]
    rpy: tuple[float, float, float] = (0.0, 0.0, 0.0)


@dataclass(frozen=True, slots=True)
class ArmConfig:
    urdf: Path
    tool_frame: str
    joints: tuple[JointLimit, ...]
    jaw: JawLimit
    home: tuple[float, ...]
    mount: MountPose

    def check(self) -> None:
        if len(self.joints) != 6:
            raise Invalid("joints", [j.name for j in self.joints], "exactly 6 joints")
        names = [j.name for j in self.joints]
        if len(set(names)) != len(names):
            raise Invalid("joints", names, "unique joint names")
        if len(self.home) != len(self.joints):
            raise Invalid("home", self.home, f"{len(self.joints)} joint angles")
        for i, (q, lim) in enumerate(zip(self.home, self.joints, strict=True)):
            if not lim.min <= q <= lim.max:
                raise Invalid(f"home[{i}]", q, f"within {lim.name} limits [{lim.min}, {lim.max}]")

    @property
    def joint_names(self) -> tuple[str, ...]:
        return tuple(j.name for j in self.joints)


@dataclass(frozen=True, slots=True)
class TaskRates:
    """Rates of the independent periodic tasks, Hz."""

    command_hz: float = 100.0
    compensation_hz: float = 50.0
    predictor_hz: float = 50.0
    status_hz: float = 10.0
    #: The workspace-margin walk: MARGIN_STEPS_PER_TICK continuation steps a tick
    #: (runtime/heartbeat.py), its own task so no status tick grows long.
    margin_hz: float = 50.0

    def check(self) -> None:
        check_positive("command_hz", self.command_hz, "a rate > 0 Hz")
        if self.command_hz > 500.0:
            raise Invalid("command_hz", self.command_hz, "a rate <= 500 Hz")
        check_positive("compensation_hz", self.compensation_hz, "a rate > 0 Hz")
        check_positive("predictor_hz", self.predictor_hz, "a rate > 0 Hz")
        check_positive("status_hz", self.status_hz, "a rate > 0 Hz")
        check_positive("margin_hz", self.margin_hz, "a rate > 0 Hz")


@dataclass(frozen=True, slots=True)
class ControlConfig:
    """The local control socket for orionctl."""

    socket: Path = Path("/run/orion-daemon/control.sock")
    socket_mode: int = 0o660
    max_clients: int = 8
    max_request_bytes: int = 4096


@dataclass(frozen=True, slots=True)
class DeadmanConfig:
    """The operator-present (enable) switch on the master arm, MASTER_AUX.Deadman.

    Released: the arm comes to a planned stop and holds, in every mode (see
    docs/can-frames.md, "The deadman").
    """

    #: The site wires a deadman into MASTER_AUX.Deadman. False: the signal is
    #: ignored and the arm moves whenever the master stream is fresh.
    wired: bool = True
    #: The signal level (0 or 1) that means pressed (operator present).
    pressed_level: int = 1

    def check(self) -> None:
        if self.pressed_level not in (0, 1):
            raise Invalid("pressed_level", self.pressed_level, "0 or 1")

    def pressed(self, level: bool) -> bool:
        """Is the switch pressed, given the decoded signal level?"""
        return not self.wired or int(level) == self.pressed_level


@dataclass(frozen=True, slots=True)
class OperatorConfig:
    """What the operator's master-arm switches may do."""

    #: The master's CompRequest switch engages compensation (rising edge) and
    #: returns to bypass (falling edge). Off: only orionctl changes the mode.
    comp_switch: bool = False
    deadman: DeadmanConfig = field(default_factory=DeadmanConfig)


@dataclass(frozen=True, slots=True)
class LoggingConfig:
    level: Literal["debug", "info", "warning", "error"] = "info"


@dataclass(frozen=True, slots=True)
class Config:
    version: int
    arm: ArmConfig
    can: CanConfig
    tasks: TaskRates = field(default_factory=TaskRates)
    predictor: PredictorConfig = field(default_factory=PredictorConfig)
    compensation: CompensationParams = field(default_factory=CompensationParams)
    ik: IkParams = field(default_factory=IkParams)
    control: ControlConfig = field(default_factory=ControlConfig)
    operator: OperatorConfig = field(default_factory=OperatorConfig)
    logging: LoggingConfig = field(default_factory=LoggingConfig)
    #: The file this configuration came from (set by the loader).
    source: Path = Path("<memory>")

    def check(self) -> None:
        if self.version != CONFIG_VERSION:
            raise Invalid("version", self.version, f"config version {CONFIG_VERSION}")
