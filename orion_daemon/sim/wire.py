"""The simulator's side of the wire: which frames it hears and sends, and how.

It hears the daemon's commands (CRC and alive counter checked per frame ID,
as a real arm controller would) and its heartbeat
(:data:`~orion_daemon.config.model.STATUS_ROLES`); it sends the master arm,
the arm's telemetry and the navigation frames, each role with its own alive
counter. Attitudes go out wrapped to the DBC's ranges (:func:`wrap_attitude`),
and the simulator's and the daemon's configurations must describe the same
wire (:func:`check_same_wire`) though their worlds may differ.
"""

from __future__ import annotations

import math
from collections import Counter
from collections.abc import Callable, Mapping, Sequence
from typing import Any

from orion_daemon.can.codec import Codec
from orion_daemon.can.edge import CanEdge, RecordSink
from orion_daemon.config.model import STATUS_ROLES, BusConfig, Config
from orion_daemon.core.errors import ConfigError

COMMAND_ROLES = ("command_a", "command_b", "command_aux")
MASTER_ROLES = ("master_a", "master_b", "master_aux")
FEEDBACK_ROLES = ("feedback_a", "feedback_b", "feedback_aux")
NAV_ROLES = ("nav_pos_xy", "nav_pos_z", "nav_attitude", "nav_velocity")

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


def sim_edge(
    cfg: Config,
    codec: Codec,
    now: Callable[[], float],
    sink: RecordSink,
    command_timeout_s: float,
    *,
    buses: Mapping[str, BusConfig] | None,
    log: Any,
) -> CanEdge:
    """The simulator's edge: commands and the daemon's heartbeat in, everything else out.

    A command frame's alive counter starts afresh after the plant's command
    timeout (the arm then holds and takes the next command as new); the
    heartbeat's after three of its periods.
    """
    status_s = 1.0 / cfg.tasks.status_hz
    resync = {codec.frame_id(r): command_timeout_s for r in COMMAND_ROLES}
    for role in STATUS_ROLES:
        resync[codec.frame_id(role)] = 3.0 * status_s
    listen = ((cfg.can.command.bus, COMMAND_ROLES), (cfg.can.status.bus, STATUS_ROLES))
    return CanEdge.from_config(cfg, codec, now, sink, listen, resync, buses=buses, log=log)


class FrameSender:
    """The simulator's outgoing frames: each role with its own alive counter, on its bus.

    ``sent`` counts the frames the edge took, per role.
    """

    def __init__(self, cfg: Config, codec: Codec, edge: CanEdge, sent: Counter[str]) -> None:
        self._codec = codec
        self._edge = edge
        self._sent = sent
        self._counter: dict[str, int] = dict.fromkeys(
            (*MASTER_ROLES, *FEEDBACK_ROLES, *NAV_ROLES), 0
        )
        self._bus_of = {role: cfg.can.bus_of_role(role) for role in self._counter}

    def send(self, role: str, values: Sequence[float]) -> None:
        counter = self._counter[role]
        self._counter[role] = (counter + 1) % 16
        frame_id, payload = self._codec.encode(role, values, counter)
        if self._edge.send(self._bus_of[role], frame_id, payload):
            self._sent[role] += 1
