"""What the 3-D view shows, computed from one telemetry sample (no Foxglove types).

The daemon sends raw state (joint vectors, navigation and predicted poses, the
latched pose); the viewer does the forward kinematics here, in its own process,
with the same URDF model the daemon uses. Everything is plain numbers so the
tests can check it against the daemon's kinematics independently of how it is
encoded for Foxglove.

Frames (``parent -> child``):

* ``world -> vehicle``: the navigation's measured pose;
* ``world -> vehicle_predicted``: the predictor's pose at the command's effect time;
* ``vehicle -> arm_base``: the arm mount;
* ``arm_base -> fb/<link> -> ...``: the arm's links from joint feedback, one
  transform per URDF joint (``fb/tool_link`` at the end);
* ``arm_base -> cmd/<link> -> ...``: the same from the last command;
* ``arm_base -> target``: the compensation's IK target (FK of ``target_q``);
* ``world -> held``: the point the compensation holds: the latched vehicle
  pose, the mount and the reference tool pose (the hold pose, or the master
  arm's FK while compensating).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import pinocchio as pin

from orion_daemon.config.model import Config
from orion_daemon.motion.compensation import pose6_to_se3
from orion_daemon.motion.kinematics import ArmKinematics, arm_kinematics, load_arm_model

POSE_AXES = ("x", "y", "z", "roll", "pitch", "yaw")


@dataclass(frozen=True, slots=True)
class Transform:
    """``parent -> child``: translation (m) and rotation quaternion ``(x, y, z, w)``."""

    parent: str
    child: str
    translation: tuple[float, float, float]
    rotation: tuple[float, float, float, float]

    @classmethod
    def of(cls, parent: str, child: str, M: pin.SE3) -> Transform:
        q = pin.Quaternion(np.asarray(M.rotation))
        t = np.asarray(M.translation)
        return cls(parent, child, (float(t[0]), float(t[1]), float(t[2])), (q.x, q.y, q.z, q.w))


@dataclass(frozen=True, slots=True)
class Segment:
    """A link drawn as a cylinder from its frame's origin to ``end`` (in that frame)."""

    link: str
    end: tuple[float, float, float]


@dataclass(slots=True)
class View:
    """Everything drawn and plotted for one sample."""

    transforms: list[Transform] = field(default_factory=list)
    tool_world: np.ndarray | None = None  # feedback FK through navigation and mount
    held_world: np.ndarray | None = None
    deviation_m: np.ndarray | None = None  # tool_world - held_world


def se3_from_pose7(p: Sequence[float]) -> pin.SE3:
    x, y, z, qx, qy, qz, qw = (float(v) for v in p)
    R = pin.Quaternion(qw, qx, qy, qz).normalized().toRotationMatrix()
    return pin.SE3(R, np.array([x, y, z]))


class ArmChain:
    """The URDF's joint tree as named frames, and FK through it."""

    def __init__(self, kin: ArmKinematics, model: pin.Model, tool_frame: str) -> None:
        self.kin = kin
        self.model = model
        self.data = model.createData()
        self.root = "arm_base"
        names: dict[int, str] = {}
        for f in model.frames:
            if f.type == pin.FrameType.BODY and f.parentJoint not in names:
                names[int(f.parentJoint)] = str(f.name)
        self.root = names.get(0, "arm_base")
        self.links = [names.get(j, str(model.names[j])) for j in range(1, model.njoints)]
        tool = model.frames[model.getFrameId(tool_frame)]
        self.tool_name = str(tool.name)
        self.tool_parent = int(tool.parentJoint)
        self.tool_placement = pin.SE3(tool.placement)
        segments: list[Segment] = []
        for j in range(1, model.njoints):
            children = [c for c in range(1, model.njoints) if model.parents[c] == j]
            end = (
                model.jointPlacements[children[0]].translation
                if children
                else (self.tool_placement.translation if self.tool_parent == j else np.zeros(3))
            )
            segments.append(Segment(self.links[j - 1], tuple(float(v) for v in end)))  # type: ignore[arg-type]
        self.segments = segments

    @classmethod
    def from_config(cls, cfg: Config) -> ArmChain:
        model = load_arm_model(cfg.arm.urdf, cfg.arm.joint_names, cfg.arm.tool_frame)
        return cls(arm_kinematics(cfg), model, cfg.arm.tool_frame)

    def fk(self, q: Sequence[float]) -> pin.SE3:
        return self.kin.fk(np.asarray(q, dtype=np.float64))

    def transforms(self, prefix: str, q: Sequence[float]) -> list[Transform]:
        """Parent-relative transforms of every link and the tool, named ``prefix/<link>``."""
        pin.forwardKinematics(self.model, self.data, np.asarray(q, dtype=np.float64))
        out = []
        for j in range(1, self.model.njoints):
            parent = (
                self.root if self.model.parents[j] == 0 else self.links[self.model.parents[j] - 1]
            )
            parent_name = self.root if parent == self.root else f"{prefix}/{parent}"
            out.append(
                Transform.of(parent_name, f"{prefix}/{self.links[j - 1]}", self.data.liMi[j])
            )
        tool_parent = self.links[self.tool_parent - 1]
        out.append(
            Transform.of(
                f"{prefix}/{tool_parent}", f"{prefix}/{self.tool_name}", self.tool_placement
            )
        )
        return out


def view(chain: ArmChain, s: dict[str, Any]) -> View:
    """The frames and derived points of one telemetry sample."""
    v = View()
    mount = pose6_to_se3(s["mount"])
    v.transforms.append(Transform.of("vehicle", chain.root, mount))
    nav = s.get("nav_pose")
    worldMvehicle = None if nav is None else pose6_to_se3(nav)
    if worldMvehicle is not None:
        v.transforms.append(Transform.of("world", "vehicle", worldMvehicle))
    pred = s.get("predicted")
    if pred is not None and pred.get("pose") is not None:
        v.transforms.append(Transform.of("world", "vehicle_predicted", pose6_to_se3(pred["pose"])))
    for prefix, key in (("fb", "feedback_q"), ("cmd", "command_q")):
        if s.get(key) is not None:
            v.transforms.extend(chain.transforms(prefix, s[key]))
    if s.get("target_q") is not None:
        v.transforms.append(Transform.of(chain.root, "target", chain.fk(s["target_q"])))
    held = held_point(chain, s)
    if held is not None:
        v.transforms.append(Transform.of("world", "held", held))
        v.held_world = np.asarray(held.translation).copy()
    if worldMvehicle is not None and s.get("feedback_q") is not None:
        tool = worldMvehicle * mount * chain.fk(s["feedback_q"])
        v.tool_world = np.asarray(tool.translation).copy()
    if v.tool_world is not None and v.held_world is not None:
        v.deviation_m = v.tool_world - v.held_world
    return v


def held_point(chain: ArmChain, s: dict[str, Any]) -> pin.SE3 | None:
    """The world pose the compensation holds the tool at, or None when not engaged."""
    latched = s.get("latched")
    if latched is None:
        return None
    if s.get("hold_pose") is not None:
        reference = se3_from_pose7(s["hold_pose"])
    elif s.get("master_q") is not None:
        reference = chain.fk(s["master_q"])
    else:
        return None
    result: pin.SE3 = pose6_to_se3(latched) * pose6_to_se3(s["mount"]) * reference
    return result


def cylinder_between(end: Sequence[float]) -> tuple[tuple[float, ...], tuple[float, ...], float]:
    """Centre, orientation (x, y, z, w) and length of a cylinder from the origin to ``end``.

    A Foxglove cylinder's axis is its local z.
    """
    e = np.asarray(end, dtype=np.float64)
    length = float(np.linalg.norm(e))
    if length < 1e-9:
        return (0.0, 0.0, 0.0), (0.0, 0.0, 0.0, 1.0), 0.0
    axis = e / length
    z = np.array([0.0, 0.0, 1.0])
    c = float(z @ axis)
    if c < -1.0 + 1e-9:
        rot = (1.0, 0.0, 0.0, 0.0)  # half a turn about x
    else:
        w = np.cross(z, axis)
        q = np.array([w[0], w[1], w[2], 1.0 + c])
        q /= np.linalg.norm(q)
        rot = (float(q[0]), float(q[1]), float(q[2]), float(q[3]))
    centre = tuple(float(x) for x in e / 2.0)
    return centre, rot, length


def finite_or_nan(x: Any) -> float:
    return float(x) if isinstance(x, int | float) and math.isfinite(x) else math.nan
