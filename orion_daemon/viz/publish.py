"""Telemetry samples as Foxglove messages, on one SDK context (WebSocket and/or MCAP).

Topics (Foxglove's well-known protobuf schemas where one fits, else JSON):

* ``/tf`` (``foxglove.FrameTransforms``): every frame of
  :mod:`orion_daemon.viz.geometry`, each sample;
* ``/scene/arm`` (``foxglove.SceneUpdate``): the arm's links, cylinders
  between the URDF's joint origins and spheres at the joints, from feedback
  (solid) and from the command (ghost), re-sent once a second;
* ``/scene/markers`` (``foxglove.SceneUpdate``): tool target, held point,
  workspace-margin envelope;
* ``/orion/state`` (JSON, schema ``orion.State``): the plot values: mode,
  fault bits, input ages, tip deviation from the held point, predictor
  residuals, blend, saturation, task timing, samples dropped;
* ``/log`` (``foxglove.Log``): the daemon's events (mode changes, status bits,
  rejections);
* ``/can/<bus>/<FRAME_NAME>`` (JSON, schema ``orion.CanFrame``), with
  ``orion-viz --can``: every frame on the buses, its DBC signals decoded
  (``/can/<bus>/unknown``: IDs the DBC does not bind, as raw bytes), stamped
  with its receive time (:mod:`orion_daemon.viz.can_input`).

Message timestamps are the daemon's clock plus one offset fixed at the first
sample (``time_offset_s``; by default it maps the first sample to the wall
clock), so plots keep the daemon's own spacing of samples.
"""

from __future__ import annotations

import math
from typing import Any

import foxglove
from foxglove.channels import FrameTransformsChannel, LogChannel, SceneUpdateChannel
from foxglove.messages import (
    Color,
    CubePrimitive,
    CylinderPrimitive,
    FrameTransform,
    FrameTransforms,
    Log,
    LogLevel,
    Pose,
    Quaternion,
    SceneEntity,
    SceneUpdate,
    SpherePrimitive,
    Timestamp,
    Vector3,
)

from orion_daemon.can.codec import Codec
from orion_daemon.can.logfile import RawFrame
from orion_daemon.can.signals import frame_signals
from orion_daemon.viz.geometry import POSE_AXES, ArmChain, Transform, cylinder_between, view

MODE_CODES = {"bypass": 0, "compensated": 1, "hold": 2, "fault": 3}
LOG_LEVELS = {
    "debug": LogLevel.Debug,
    "info": LogLevel.Info,
    "warning": LogLevel.Warning,
    "error": LogLevel.Error,
}
#: Scene entities are re-sent this often so a viewer that joins late draws them.
SCENE_PERIOD_S = 1.0
LINK_RADIUS_M = 0.035

STATE_SCHEMA: dict[str, Any] = {
    "title": "orion.State",
    "type": "object",
    "properties": {
        "t": {"type": "number", "description": "daemon clock, s"},
        "mode": {"type": "string"},
        "mode_code": {"type": "integer", "description": "0 bypass, 1 compensated, 2 hold, 3 fault"},
        "fault_bits": {"type": "integer"},
        "faults": {"type": "string"},
        "input_age_s": {"type": "object"},
        "tip_deviation_mm": {"type": "object", "description": "feedback tool minus held point"},
        "residual_rms": {"type": "object", "description": "predictor residual RMS per axis"},
        "blend": {"type": "number"},
        "saturated": {"type": "integer"},
        "engaged": {"type": "integer"},
        "margin_mm": {"type": "object"},
        "tasks": {"type": "object", "description": "lateness/compute p99 and max, us"},
        "dropped": {"type": "integer", "description": "samples the daemon's queue dropped"},
        "feedback_q": {"type": ["array", "null"], "description": "joint feedback, rad"},
        "command_q": {"type": ["array", "null"], "description": "joint command, rad"},
        "master_q": {"type": ["array", "null"], "description": "master arm, rad"},
        "nav_pose": {"type": ["array", "null"], "description": "world->vehicle x y z r p y"},
    },
}


CAN_FRAME_SCHEMA: dict[str, Any] = {
    "title": "orion.CanFrame",
    "type": "object",
    "properties": {
        "t": {"type": "number", "description": "receive time, s (SocketCAN: the kernel's)"},
        "bus": {"type": "string"},
        "id": {"type": "string", "description": "frame ID, hex"},
        "name": {"type": ["string", "null"], "description": "DBC message (null: unknown ID)"},
        "crc_ok": {"type": ["boolean", "null"]},
        "signals": {"type": "object", "description": "DBC signals, DBC units"},
        "data": {"type": "string", "description": "payload, hex"},
    },
}


def _num(x: Any) -> float | None:
    return float(x) if isinstance(x, int | float) and math.isfinite(x) else None


def _pose(translation: tuple[float, ...], rotation: tuple[float, ...]) -> Pose:
    x, y, z = translation
    qx, qy, qz, qw = rotation
    return Pose(position=Vector3(x=x, y=y, z=z), orientation=Quaternion(x=qx, y=qy, z=qz, w=qw))


IDENTITY = _pose((0.0, 0.0, 0.0), (0.0, 0.0, 0.0, 1.0))


class Publisher:
    """Turns telemetry samples into messages on ``context``'s channels."""

    def __init__(
        self,
        chain: ArmChain,
        context: foxglove.Context,
        time_offset_s: float | None = None,
        codec: Codec | None = None,
    ) -> None:
        self.chain = chain
        self.context = context
        self.time_offset_s = time_offset_s
        self.tf = FrameTransformsChannel("/tf", context=context)
        self.arm = SceneUpdateChannel("/scene/arm", context=context)
        self.markers = SceneUpdateChannel("/scene/markers", context=context)
        self.state = foxglove.Channel("/orion/state", schema=STATE_SCHEMA, context=context)
        self.log = LogChannel("/log", context=context)
        self._scene_t: float | None = None
        self.published = 0
        self.codec = codec  # decodes CAN frames (publish_frame); None: raw bytes only
        self._can: dict[str, foxglove.Channel] = {}

    def _time_ns(self, t: float) -> int:
        if self.time_offset_s is None:
            import time

            self.time_offset_s = time.time() - t
        return round((t + self.time_offset_s) * 1e9)

    def publish(self, msg: dict[str, Any]) -> None:
        """One ``sample`` event line of the control protocol."""
        s = msg["result"]
        ns = self._time_ns(float(s["t"]))
        stamp = Timestamp(sec=ns // 1_000_000_000, nsec=ns % 1_000_000_000)
        v = view(self.chain, s)
        self.tf.log(
            FrameTransforms(transforms=[self._tf(t, stamp) for t in v.transforms]), log_time=ns
        )
        if self._scene_t is None or s["t"] - self._scene_t >= SCENE_PERIOD_S:
            self._scene_t = s["t"]
            self.arm.log(SceneUpdate(entities=self._arm_entities(stamp)), log_time=ns)
        self.markers.log(SceneUpdate(entities=self._markers(s, stamp)), log_time=ns)
        self.state.log(self._state(msg, v.deviation_m), log_time=ns)
        for event in s.get("events", []):
            self.log.log(
                Log(
                    timestamp=stamp,
                    level=LOG_LEVELS.get(event.get("level", "info"), LogLevel.Info),
                    message=str(event.get("message", "")),
                    name="orion-daemon",
                ),
                log_time=ns,
            )
        self.published += 1

    def publish_frame(self, bus: str, frame: RawFrame) -> None:
        """One received CAN frame (``orion-viz --can``), decoded with :attr:`codec`."""
        decoded = (
            None if self.codec is None else frame_signals(self.codec, frame.frame_id, frame.data)
        )
        topic = f"/can/{bus}/{'unknown' if decoded is None else decoded.name}"
        channel = self._can.get(topic)
        if channel is None:
            channel = foxglove.Channel(topic, schema=CAN_FRAME_SCHEMA, context=self.context)
            self._can[topic] = channel
        channel.log(
            {
                "t": frame.t,
                "bus": bus,
                "id": f"{frame.frame_id:#05x}",
                "name": None if decoded is None else decoded.name,
                "crc_ok": None if decoded is None else decoded.crc_ok,
                "signals": {} if decoded is None else decoded.values,
                "data": frame.data.hex(),
            },
            log_time=round(frame.t * 1e9),
        )

    @staticmethod
    def _tf(t: Transform, stamp: Timestamp) -> FrameTransform:
        x, y, z = t.translation
        qx, qy, qz, qw = t.rotation
        return FrameTransform(
            timestamp=stamp,
            parent_frame_id=t.parent,
            child_frame_id=t.child,
            translation=Vector3(x=x, y=y, z=z),
            rotation=Quaternion(x=qx, y=qy, z=qz, w=qw),
        )

    def _arm_entities(self, stamp: Timestamp) -> list[SceneEntity]:
        out = []
        for prefix, color in (
            ("fb", Color(r=0.95, g=0.6, b=0.1, a=1.0)),
            ("cmd", Color(r=0.3, g=0.6, b=1.0, a=0.35)),
        ):
            for seg in self.chain.segments:
                centre, rot, length = cylinder_between(seg.end)
                d = 2 * LINK_RADIUS_M
                out.append(
                    SceneEntity(
                        timestamp=stamp,
                        frame_id=f"{prefix}/{seg.link}",
                        id=f"{prefix}/{seg.link}",
                        frame_locked=True,
                        cylinders=[
                            CylinderPrimitive(
                                pose=_pose(centre, rot),
                                size=Vector3(x=d, y=d, z=length),
                                bottom_scale=1.0,
                                top_scale=1.0,
                                color=color,
                            )
                        ],
                        spheres=[
                            SpherePrimitive(
                                pose=IDENTITY,
                                size=Vector3(x=d * 1.3, y=d * 1.3, z=d * 1.3),
                                color=color,
                            )
                        ],
                    )
                )
        return out

    def _markers(self, s: dict[str, Any], stamp: Timestamp) -> list[SceneEntity]:
        out = []
        ball = Vector3(x=0.04, y=0.04, z=0.04)
        if s.get("target_q") is not None:
            out.append(
                SceneEntity(
                    timestamp=stamp, frame_id="target", id="target", frame_locked=True,
                    spheres=[SpherePrimitive(pose=IDENTITY, size=ball,
                                             color=Color(r=0.2, g=0.9, b=0.3, a=0.8))],
                )
            )  # fmt: skip
        if s.get("latched") is not None:
            out.append(
                SceneEntity(
                    timestamp=stamp, frame_id="held", id="held", frame_locked=True,
                    spheres=[SpherePrimitive(pose=IDENTITY, size=ball,
                                             color=Color(r=1.0, g=0.1, b=0.1, a=0.9))],
                )
            )  # fmt: skip
        margin = s.get("margin")
        if margin is not None and margin.get("envelope_m") is not None:
            lo, hi = margin["envelope_m"]
            centre = tuple((a + b) / 2.0 for a, b in zip(lo, hi, strict=True))
            size = [max(b - a, 1e-3) for a, b in zip(lo, hi, strict=True)]
            out.append(
                SceneEntity(
                    timestamp=stamp, frame_id="vehicle", id="margin", frame_locked=True,
                    cubes=[CubePrimitive(pose=_pose(centre, (0.0, 0.0, 0.0, 1.0)),
                                         size=Vector3(x=size[0], y=size[1], z=size[2]),
                                         color=Color(r=0.9, g=0.9, b=0.2, a=0.15))],
                )
            )  # fmt: skip
        return out

    def _state(self, msg: dict[str, Any], dev: Any) -> dict[str, Any]:
        s = msg["result"]
        deviation = None
        if dev is not None:
            mm = [float(x) * 1000.0 for x in dev]
            deviation = {
                "x": mm[0],
                "y": mm[1],
                "z": mm[2],
                "norm": math.sqrt(sum(x * x for x in mm)),
            }
        margin = s.get("margin")
        return {
            "t": s["t"],
            "mode": s["mode"],
            "mode_code": MODE_CODES.get(s["mode"], -1),
            "fault_bits": s["fault_bits"],
            "faults": ",".join(s["faults"]) or "OK",
            "input_age_s": {k: _num(v) for k, v in s["input_age_s"].items()},
            "tip_deviation_mm": deviation,
            "residual_rms": {a: _num(x) for a, x in zip(POSE_AXES, s["residual_rms"], strict=True)},
            "blend": s["blend"],
            "saturated": int(bool(s["saturated"])),
            "engaged": int(bool(s["engaged"])),
            "margin_mm": None if margin is None else margin.get("margin_mm"),
            "tasks": s["tasks"],
            "dropped": msg.get("dropped", 0),
            "feedback_q": s.get("feedback_q"),
            "command_q": s.get("command_q"),
            "master_q": s.get("master_q"),
            "nav_pose": s.get("nav_pose"),
        }
