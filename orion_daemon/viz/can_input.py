"""orion-viz's optional CAN input: the configured buses, received and never written.

A :class:`~orion_daemon.can.logfile.BusTap` (it has no send path) on every
configured bus hands each frame to the publisher, which decodes it against
the DBC (:func:`~orion_daemon.can.signals.frame_signals`) and publishes it on
``/can/<bus>/<FRAME_NAME>`` (``/can/<bus>/unknown`` for IDs the DBC does not
bind). The viewer thus shows the bus as it is, including frames the daemon
rejects, at the frames' own rate and kernel receive times, independent of the
daemon's telemetry stream.
"""

from __future__ import annotations

import asyncio
from collections.abc import Callable, Mapping
from typing import Any

from orion_daemon.can.logfile import BusTap, RawFrame
from orion_daemon.config.model import BusConfig


class CanInput:
    """Receive-only buses feeding ``on_frame(bus, frame)`` on the asyncio loop."""

    def __init__(
        self,
        buses: Mapping[str, BusConfig],
        on_frame: Callable[[str, RawFrame], None],
        log: Any,
    ) -> None:
        self._tap = BusTap(buses, on_frame, log=log)

    @property
    def received(self) -> dict[str, int]:
        return dict(self._tap.received)

    def start(self, loop: asyncio.AbstractEventLoop) -> None:
        """Open every bus (all or none: a BusError names the one that failed), then receive."""
        self._tap.open()
        self._tap.start(loop)

    def close(self) -> None:
        """Stop receiving, publish what the buses still hold, then close them.

        Every frame the kernel queued for the viewer before the stop is published:
        a recording ends with the last frame on the bus, not a few frames short.
        """
        self._tap.close_receivers()
        self._tap.pump()
        self._tap.close()
