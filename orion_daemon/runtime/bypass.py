"""Bypass: raw passthrough, the planned stop and hold, the join back onto the master.

:class:`Bypass` owns bypass's three states: passthrough (master frames go out
as they arrive, as on the stock arm), holding (a planned stop, then hold:
master stale or incomplete, deadman released, a bus in fault, command TX
failing, a stop requested) and returning (joining the master through the
jerk-limited stage). It also owns the reaction to a command TX failure, in
every mode, because a failure turns bypass into holding.

Safety rules kept here:

* The only raw path is passthrough, and only while the master is usable: its
  stream fresh and complete, the deadman pressed, neither the master's nor the
  command bus in fault (error-passive still works), commands going out and no
  stop requested. Each joint is clamped into its limits.
* Every other bypass motion is a planned motion through the jerk-limited
  stage: the stop starts from the command's current state (at the master's
  speed if it was passing a moving master through within the last tick), and
  the join onto the master hands over to passthrough only where passthrough's
  first step stays within one tick of every joint's velocity limit.
* A command frame that fails to go out: the arm holds what it last received,
  so the output stage restarts from that pose at rest and the first command
  that gets through again is one jerk-limited tick from it.
"""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np

from orion_daemon.config.model import Config
from orion_daemon.core.modes import Mode
from orion_daemon.motion.controller import Controller
from orion_daemon.motion.trajectory import TrajectoryStep
from orion_daemon.runtime.inputs import Inputs
from orion_daemon.runtime.output import CommandOutput

#: Bypass join: joint speed per rad of error on top of the master's own speed, 1/s.
JOIN_GAIN_PER_S = 4.0


class Bypass:
    """Bypass's passthrough / holding / returning state and its command ticks."""

    def __init__(
        self,
        cfg: Config,
        inputs: Inputs,
        output: CommandOutput,
        controller: Controller,
        mode: Callable[[], Mode],
        stopping: Callable[[], bool],
    ) -> None:
        self.cfg = cfg
        self.inputs = inputs
        self.output = output
        self.controller = controller
        self.edge = output.edge
        self.log = output.log
        self._mode = mode
        self._stopping = stopping
        self.returning = False
        self.hold = True  # nothing usable yet
        self._passthrough_t = -math.inf  # last bypass passthrough send

    def master_usable(self, now: float) -> bool:
        """The master may drive the arm: its stream is fresh, the deadman pressed and
        neither the master's nor the command bus in fault (error-passive still works)."""
        return (
            self.inputs.deadman_pressed
            and not self.inputs.stale("master", now)
            and None not in self.inputs.master_q
            and not any(
                self.edge.bus_faults.get(bus, "error_passive") != "error_passive"
                for bus in (self.cfg.can.master.bus, self.cfg.can.command.bus)
            )
        )

    def passthrough(self, now: float) -> bool:
        """Raw bypass: master frames go out as they arrive."""
        return (
            self._mode() == Mode.BYPASS
            and not self.returning
            and not self.hold
            and not self.output.tx_outage
            and not self._stopping()
            and self.master_usable(now)
        )

    def pass_joints(self, first: int, q: tuple[float, ...], t: float) -> None:
        clamped = [self.output.clamp(first + i, v) for i, v in enumerate(q)]
        cmd = self.output.ensure_command(self.inputs)
        if cmd is not None:
            cmd[first : first + 3] = clamped
        self._passthrough_t = t
        if not self.output.send_in_set("command_a" if first == 0 else "command_b", clamped, t):
            self.note_tx_failure()

    def pass_jaw(self, jaw: float, t: float) -> None:
        out = self.output
        out.command_jaw = self.cfg.arm.jaw.clamp(jaw)
        if not out.send_in_set("command_aux", [out.command_jaw], t):
            self.note_tx_failure()

    def tick(self, now: float) -> None:
        """The command tick in bypass: hold while the master is unusable, else join it."""
        out = self.output
        if not self.master_usable(now) or out.tx_outage:
            if not self.hold:
                self.begin_hold(now)
            if out.command_q is None and out.ensure_command(self.inputs) is not None:
                assert out.command_q is not None
                self.controller.reset_output(np.array(out.command_q), np.zeros(6))
            if out.command_q is not None:
                self.send_step(self.controller.trajectory.step_stop())
            return
        if self.hold:
            # The master is usable again: join it through the jerk-limited stage
            # from where the held command is (raw passthrough only once there).
            self.hold = False
            self.returning = out.command_q is not None
            self.log.info("bypass_joining_master", joining=self.returning)
        if self.returning:
            self._return_to_master(now)

    def begin_hold(self, now: float) -> None:
        """Bypass: from the command's current state to a planned stop, then hold."""
        out = self.output
        self.hold = True
        if self.returning:
            self.returning = False  # the trajectory's state is the command's: brake from it
        elif out.command_q is not None:
            if out.tx_outage and None not in out.delivered:
                q = np.array(out.delivered, dtype=float)
                v = np.zeros(6)
            else:
                q = np.array(out.command_q)
                # Passing through a moving master within the last tick: the command
                # moves at the master's speed, and the stop starts from that speed.
                recent = now - self._passthrough_t <= 1.5 * self.controller.trajectory.dt
                v = self.inputs.master_vel.copy() if recent else np.zeros(6)
            self.controller.reset_output(q, v)
            out.command_q = [float(x) for x in self.controller.trajectory.state[0]]
        self.log.info("bypass_holding", reason=self._hold_reason(now))

    def _hold_reason(self, now: float) -> str:
        if self._stopping():
            return "stop requested"
        if self.output.tx_outage:
            return "command transmission failing"
        if not self.inputs.deadman_pressed:
            return "deadman released"
        if self.edge.bus_faults:
            return "bus fault: " + ", ".join(f"{b} {f}" for b, f in self.edge.bus_faults.items())
        master_names = self.inputs.master_names
        missing = [n for n in self.inputs.stale_frames(now) if n in master_names]
        return "master stale: " + ", ".join(missing) if missing else "master incomplete"

    def _return_to_master(self, now: float) -> None:
        ctl = self.controller
        master = self.inputs.master_vector()
        if master is None or not self.master_usable(now):
            self.send_step(ctl.trajectory.step_stop())
            return
        # Join the master in velocity: its own speed plus a proportional pull on
        # the angle error, through the jerk-limited velocity stage. Unlike a
        # position re-plan every tick towards a moving target (which chases it
        # with time-synchronised bursts), this converges on a master that never
        # stops, and it keeps every limit.
        q_cmd = np.array(ctl.trajectory.state[0])
        master_vel = self.inputs.master_vel
        # The master as it is now: its last frame, carried on at its speed.
        t_master = self.inputs.frame_t["master_b"]
        if t_master is not None:
            master = master + master_vel * max(0.0, now - t_master)
        v = master_vel + JOIN_GAIN_PER_S * (master - q_cmd)
        step = ctl.trajectory.step_velocity(v.tolist())
        if not step.ok:
            ctl.trajectory_errors += 1
        self.send_step(step)
        err = max(abs(a - b) for a, b in zip(step.q, master, strict=True))
        # Hand over to raw passthrough only where its first step (to the master one
        # frame on) stays within one tick of every joint's velocity limit.
        dt = ctl.trajectory.dt
        limits = self.output.limits
        handover_ok = all(
            abs(m + vm * dt - q) <= lim.velocity * dt
            for m, vm, q, lim in zip(master, master_vel, step.q, limits, strict=True)
        )
        if err < ctl.params.return_tolerance_rad and handover_ok:
            self.returning = False
            self.log.info("bypass_passthrough", joint_error_rad=round(err, 5))

    # ------------------------------------------------------------ TX failures
    def send_step(self, step: TrajectoryStep) -> None:
        """Command one output-stage step (any mode); a failed frame is a TX outage."""
        if not self.output.send_step(step):
            self.note_tx_failure()

    def note_tx_failure(self) -> None:
        """A command frame did not go out: the arm holds what it last received.

        The output stage restarts from that pose at rest, so the first command
        that gets through again is one jerk-limited tick from it, not a jump to
        wherever the trajectory went meanwhile.
        """
        out = self.output
        if not out.tx_outage:
            out.tx_outage = True
            self.log.warning("command_tx_outage", mode=self._mode().name)
        if None in out.delivered:
            return
        q = np.array(out.delivered, dtype=float)
        self.controller.reset_output(q, np.zeros(6))
        out.command_q = [float(x) for x in self.controller.trajectory.state[0]]
        if self._mode() == Mode.BYPASS:
            self.returning = False
            self.hold = True
