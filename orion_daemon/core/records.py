"""Typed records the daemon passes around; nothing here knows about CAN.

Conventions used across the package:

* Joint vectors are tuples in the configured joint order (azimuth, shoulder,
  elbow, roll, pitch, wrist), radians.
* A vehicle pose is a 6-vector ``(x, y, z, roll, pitch, yaw)`` in the world
  frame, metres and radians; the rotation is ``Rz(yaw)·Ry(pitch)·Rx(roll)``
  (pinocchio's ``rpyToMatrix``), i.e. ``worldMvehicle``.
* Every record that came off a bus carries ``t``, the receive timestamp on the
  daemon's clock (``clock.now()``, monotonic), taken by the CAN edge when it
  handles the frame, in seconds. It is not the kernel's receive timestamp
  (which is wall-clock time, on another time base); the edge uses that only
  for its receive-latency figure.
"""

from __future__ import annotations

import enum
from dataclasses import dataclass

JointVector = tuple[float, ...]

#: Indices into a 6-DOF pose vector.
AXES: tuple[str, ...] = ("x", "y", "z", "roll", "pitch", "yaw")
ANGULAR_AXES: tuple[int, ...] = (3, 4, 5)


@dataclass(frozen=True, slots=True)
class MasterArmHalf:
    """Half of the master arm's joint vector (one CAN frame carries three joints)."""

    t: float
    first_joint: int  # index of the first joint this frame carries (0 or 3)
    q: JointVector


@dataclass(frozen=True, slots=True)
class MasterAux:
    """Master-arm jaw and switches."""

    t: float
    jaw: float  # jaw opening, m
    comp_request: bool  # operator's "compensate" switch
    deadman: bool


@dataclass(frozen=True, slots=True)
class ArmFeedbackHalf:
    """Half of the arm's measured joint vector."""

    t: float
    first_joint: int
    q: JointVector


@dataclass(frozen=True, slots=True)
class ArmFeedbackAux:
    t: float
    jaw: float
    arm_fault: int  # fault bits reported by the arm's own controller


@dataclass(frozen=True, slots=True)
class NavSample:
    """One navigation measurement of some pose axes (a frame carries a subset).

    ``axes`` are indices into the 6-DOF pose vector; ``values`` are the measured
    positions (m) or angles (rad) for those axes, in the same order. A DVL frame
    carries velocities instead (``kind == NavKind.VELOCITY``), in the vehicle
    frame for axes 0..2.
    """

    t: float
    kind: NavKind
    axes: tuple[int, ...]
    values: tuple[float, ...]


class NavKind(enum.Enum):
    POSE = "pose"
    VELOCITY = "velocity"


@dataclass(frozen=True, slots=True)
class ArmCommand:
    """A full joint command (6 joints + jaw) as it goes out on the command bus."""

    q: JointVector
    jaw: float


@dataclass(frozen=True, slots=True)
class CommandHalf:
    """A received arm command frame (the simulator and recorders read these)."""

    t: float
    first_joint: int
    q: JointVector
    mode: int
    counter: int


@dataclass(frozen=True, slots=True)
class CommandAux:
    t: float
    jaw: float
    mode: int
    counter: int


@dataclass(frozen=True, slots=True)
class StatusRecord:
    """A received daemon heartbeat."""

    t: float
    mode: int
    faults: int
    age_master: float
    age_feedback: float
    age_nav: float
    rejects: int
    counter: int


@dataclass(frozen=True, slots=True)
class MarginRecord:
    """A received COMP_MARGIN: the arm's workspace margin for station keeping.

    ``margin_m``: how far the vehicle may still move along its x, y, z (the
    nearer wall of each); ``correction_m``: the vehicle translation (vehicle
    frame) that would re-centre the arm; ``closest``: axis*2 + (1 if negative),
    15 = no margin (not holding).
    """

    t: float
    margin_m: tuple[float, float, float]
    correction_m: tuple[float, float, float]
    closest: int
    counter: int


@dataclass(frozen=True, slots=True)
class InputsRecord:
    """A received DAEMON_INPUTS: the input frame roles the daemon reports missing."""

    t: float
    missing: tuple[str, ...]  # frame roles (``master_a``, ``nav_velocity``, …), frame order
    counter: int


Record = (
    MasterArmHalf
    | MasterAux
    | ArmFeedbackHalf
    | ArmFeedbackAux
    | NavSample
    | CommandHalf
    | CommandAux
    | StatusRecord
    | MarginRecord
    | InputsRecord
)
