"""The command output: what was commanded, what reached the bus, the command sets.

:class:`CommandOutput` owns the command state (the last commanded joint vector
and jaw, per joint the last value that went out, whether commands are failing
to go out) and the framing of commands into sets on the command bus.

Safety rules kept here:

* The command frames of one output set (A, B, AUX of one command tick, or of
  one master cycle in passthrough) share one alive counter; the first set sent
  carries counter 0.
* A passthrough set closes when a role repeats or when a frame comes more than
  half a master period after the set's first: a lost master frame leaves a hole
  in one set (the arm sees it), never a lasting shift of the counters.
* Every joint value that leaves here was clamped into the joint limits
  (:meth:`CommandOutput.clamp` counts each clamp per joint); only what the bus
  accepted counts as delivered, the pose the arm holds through a TX outage.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any

from orion_daemon.can.codec import COUNTER_MODULO, Codec
from orion_daemon.can.edge import CanEdge
from orion_daemon.config.model import Config
from orion_daemon.core.modes import Mode
from orion_daemon.motion.trajectory import TrajectoryStep
from orion_daemon.runtime.clock import Clock
from orion_daemon.runtime.inputs import Inputs

COMMAND_ROLES = ("command_a", "command_b", "command_aux")
COUNTER_LAST = COUNTER_MODULO - 1  # the first set sent carries counter 0


class CommandOutput:
    """Command state and the sets of command frames on the command bus."""

    def __init__(
        self,
        cfg: Config,
        codec: Codec,
        edge: CanEdge,
        clock: Clock,
        mode: Callable[[], Mode],
        log: Any,
    ) -> None:
        self.codec = codec
        self.edge = edge
        self.clock = clock
        self.limits = cfg.arm.joints
        self._bus = cfg.can.command.bus
        self._mode = mode
        self.log = log
        # What was last commanded (None until a position source exists).
        self.command_q: list[float] | None = None
        self.command_jaw: float | None = None
        # Per joint, the last value that went out on the bus (what the arm holds).
        self.delivered: list[float | None] = [None] * 6
        self.tx_outage = False  # a command frame failed to go out: hold what was delivered
        self.commands_sent = 0
        self.clamp_count = [0] * 6
        self.clamped_since_beat = False  # for the heartbeat's LIMIT_CLAMPED bit
        # One alive counter per output set (A, B, AUX of one tick or one master cycle).
        self._set_counter = COUNTER_LAST
        self._set_roles: set[str] = set(COMMAND_ROLES)  # closed: the next send opens a set
        self._set_t = -math.inf
        self._set_gap_s = cfg.can.master.period_s / 2.0

    def clamp(self, i: int, q: float) -> float:
        """Joint ``i``'s value within its limits; a clamp is counted and flagged."""
        c = self.limits[i].clamp(q)
        if c != q:
            self.clamp_count[i] += 1
            self.clamped_since_beat = True
        return c

    def ensure_command(self, inputs: Inputs) -> list[float] | None:
        """The command, first taken (clamped) from the master, else from the feedback."""
        if self.command_q is None:
            src = inputs.master_q if None not in inputs.master_q else inputs.feedback_q
            if None in src:
                return None
            self.command_q = [self.clamp(i, float(q)) for i, q in enumerate(src)]  # type: ignore[arg-type]
        return self.command_q

    # ------------------------------------------------------------ sets
    def send(self, role: str, values: list[float], counter: int) -> bool:
        frame_id, payload = self.codec.encode(role, [*values, float(self._mode())], counter)
        ok = self.edge.send(self._bus, frame_id, payload)
        if ok:
            self.commands_sent += 1
            if role != "command_aux":
                first = 0 if role == "command_a" else 3
                self.delivered[first : first + 3] = values[0:3]
        return ok

    def new_set(self, t: float) -> None:
        self._set_counter = (self._set_counter + 1) % COUNTER_MODULO
        self._set_roles = set()
        self._set_t = t

    def send_in_set(self, role: str, values: list[float], t: float) -> bool:
        """Passthrough: one frame of the current master cycle's set (False: not sent)."""
        if role in self._set_roles or t - self._set_t > self._set_gap_s:
            self.new_set(t)
        self._set_roles.add(role)
        return self.send(role, values, self._set_counter)

    def send_full_command(self, q: list[float], jaw: float | None) -> bool:
        """Send a whole joint vector (both halves, then the jaw) as one set: one counter."""
        self.new_set(self.clock.now())
        ok = self.send("command_a", q[0:3], self._set_counter)
        ok = self.send("command_b", q[3:6], self._set_counter) and ok
        if jaw is not None:
            ok = self.send("command_aux", [jaw], self._set_counter) and ok
        self._set_roles = set(COMMAND_ROLES)  # closed
        return ok

    def send_step(self, step: TrajectoryStep) -> bool:
        """Command one output-stage step as a set (False: a frame did not go out)."""
        self.command_q = list(step.q)
        if self.send_full_command(self.command_q, self.command_jaw):
            if self.tx_outage:
                self.tx_outage = False
                self.log.info("command_tx_resumed", mode=self._mode().name)
            return True
        return False
