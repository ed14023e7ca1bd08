"""Injected time: every periodic task reads ``now()`` and waits with ``sleep_until()``.

The real daemon uses :class:`MonotonicClock`; tests and the in-process simulator
use :class:`VirtualClock`, on which a 60 s run completes as fast as the CPU
allows. Deadlines are absolute (``next += period``) so timers do not drift.
"""

from __future__ import annotations

import asyncio
import heapq
import itertools
import selectors
import time
from collections.abc import Callable
from typing import Protocol


class Clock(Protocol):
    """Monotonic time source with absolute-deadline sleeping."""

    def now(self) -> float:
        """Seconds on a monotonic time base."""
        ...

    async def sleep_until(self, deadline: float) -> None:
        """Return once ``now() >= deadline``."""
        ...


class MonotonicClock:
    """Wall-clock-free monotonic time (``time.monotonic``), for the real daemon."""

    def now(self) -> float:
        return time.monotonic()

    async def sleep_until(self, deadline: float) -> None:
        delay = deadline - time.monotonic()
        if delay > 0:
            await asyncio.sleep(delay)
        else:
            await asyncio.sleep(0)


def precise_event_loop() -> asyncio.AbstractEventLoop:
    """An asyncio loop whose timers wake at their deadline, not up to 1 ms after.

    The default loop waits in ``epoll_wait``, whose timeout is whole
    milliseconds: asyncio (and CPython again) round every timer's remaining
    time *up*, so a periodic task wakes 0-1 ms late plus scheduling, a
    sawtooth against its period. ``select()`` takes microseconds. The daemon
    watches a handful of descriptors (its CAN sockets, the control socket and
    its clients), far below ``FD_SETSIZE``, where ``select`` costs the same
    as ``epoll``.
    """
    return asyncio.SelectorEventLoop(selectors.SelectSelector())


class VirtualClock:
    """Discrete-event clock: time jumps to the next deadline once every task waits.

    ``run_until(t)`` advances time, waking sleepers in deadline order and letting
    the event loop settle (all ready callbacks run) between wake-ups, so the
    result does not depend on the machine's speed. Nothing else advances time.
    """

    def __init__(self, start: float = 0.0) -> None:
        self._now = start
        self._sleepers: list[tuple[float, int, asyncio.Future[None]]] = []
        self._seq = itertools.count()
        self._pumps: list[Callable[[], int]] = []

    def add_pump(self, pump: Callable[[], int]) -> None:
        """Register a synchronous receive pump (returns how many items it handled).

        In virtual time nothing may arrive from another thread, so a bus without
        a file descriptor is drained by its pump each time the loop settles.
        """
        self._pumps.append(pump)

    def now(self) -> float:
        return self._now

    async def sleep_until(self, deadline: float) -> None:
        if deadline <= self._now:
            await asyncio.sleep(0)
            return
        fut: asyncio.Future[None] = asyncio.get_running_loop().create_future()
        heapq.heappush(self._sleepers, (deadline, next(self._seq), fut))
        await fut

    async def settle(self) -> None:
        """Let every ready task and callback run until the loop is idle."""
        # Zero-sleeps drain chains of callbacks (future -> task -> future); pumps
        # deliver frames sent meanwhile; repeat until neither has anything left.
        while True:
            for _ in range(8):
                await asyncio.sleep(0)
            if sum(pump() for pump in self._pumps) == 0:
                return

    async def run_down(self, done: Callable[[], bool], step: float, limit_s: float = 5.0) -> None:
        """Advance time in ``step`` increments until ``done()``, for at most ``limit_s``.

        A stopping daemon makes a planned stop before its ``run()`` returns, and
        that stop takes (virtual) time: whoever stops one in virtual time runs
        the clock down with this instead of waiting for a time that never comes.
        """
        t_end = self._now + limit_s
        await self.settle()
        while not done() and self._now < t_end:
            await self.advance(step)

    async def advance(self, dt: float) -> None:
        """Advance virtual time by ``dt`` seconds."""
        await self.run_until(self._now + dt)

    async def run_until(self, t_end: float) -> None:
        """Advance to ``t_end``, waking each sleeper at its own deadline."""
        await self.settle()
        while self._sleepers and self._sleepers[0][0] <= t_end:
            deadline, _, fut = heapq.heappop(self._sleepers)
            self._now = max(self._now, deadline)
            if not fut.done():
                fut.set_result(None)
            # Wake everything else due at the same instant before settling.
            while self._sleepers and self._sleepers[0][0] <= self._now:
                _, _, other = heapq.heappop(self._sleepers)
                if not other.done():
                    other.set_result(None)
            await self.settle()
        self._now = max(self._now, t_end)
        await self.settle()
