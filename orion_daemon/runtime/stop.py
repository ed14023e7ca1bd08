"""A requested stop (SIGTERM/SIGINT): the planned stop before the buses close.

:class:`PlannedStop` owns whether a stop was requested, when, and whether the
command has come to rest. The daemon's lifecycle asks it to begin, hands it the
command ticks from then on, and waits on it before closing the buses.

Safety rules kept here:

* A stop request brings the command to rest through the jerk-limited stage,
  the same planned stop as FAULT's (in bypass it first turns passthrough into
  holding), and holds it: the daemon never exits on a moving command.
* The wait is bounded by ``EXIT_STOP_MAX_S`` on the daemon's clock, whether or
  not the command task still runs: a stalled loop cannot keep the daemon up.
"""

from __future__ import annotations

import asyncio
from collections.abc import Callable
from typing import Any

from orion_daemon.core.modes import Mode
from orion_daemon.motion.controller import Controller
from orion_daemon.motion.trajectory import STOPPED
from orion_daemon.runtime.bypass import Bypass
from orion_daemon.runtime.clock import Clock
from orion_daemon.runtime.output import CommandOutput

#: A stop request (SIGTERM/SIGINT) waits at most this long for the planned stop to
#: reach rest before the buses close; the longest stop the shipped limits allow
#: (full speed to rest, v/a + a/j) is 0.51 s.
EXIT_STOP_MAX_S = 1.5


class PlannedStop:
    """The stop request's planned stop: begun once, ticked, awaited with a bound."""

    def __init__(
        self,
        clock: Clock,
        output: CommandOutput,
        bypass: Bypass,
        controller: Controller,
        mode: Callable[[], Mode],
        log: Any,
    ) -> None:
        self.clock = clock
        self.output = output
        self.bypass = bypass
        self.controller = controller
        self._mode = mode
        self.log = log
        self.t: float | None = None  # set when a stop was requested
        self._done = asyncio.Event()

    @property
    def requested(self) -> bool:
        return self.t is not None

    def begin(self) -> None:
        """A stop was requested: the same planned stop as FAULT's, then hold."""
        if self.t is not None:
            return
        now = self.clock.now()
        self.t = now
        mode = self._mode()
        self.log.info("planned_stop", reason="stop requested", mode=mode.name)
        if mode == Mode.BYPASS and not self.bypass.hold:
            self.bypass.begin_hold(now)
        if self.output.command_q is None:
            self._done.set()

    def tick(self, now: float) -> None:
        """The command tick once a stop was requested: one step of the planned stop."""
        assert self.t is not None
        if self.output.command_q is None:
            self._done.set()
            return
        step = self.controller.trajectory.step_stop()
        self.bypass.send_step(step)
        if step.result == STOPPED or now - self.t >= EXIT_STOP_MAX_S:
            self._done.set()

    async def wait(self) -> None:
        """Until the command is at rest, or EXIT_STOP_MAX_S on the clock at most."""
        done = asyncio.ensure_future(self._done.wait())
        # The command task may be stalled: the clock bounds the wait regardless.
        late = asyncio.ensure_future(self.clock.sleep_until(self.clock.now() + EXIT_STOP_MAX_S))
        try:
            await asyncio.wait({done, late}, return_when=asyncio.FIRST_COMPLETED)
        finally:
            done.cancel()
            late.cancel()
