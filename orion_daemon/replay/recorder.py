"""Record every bus to one candump log (``orionctl record``): receive-only, all frames."""

import asyncio
import contextlib
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from orion_daemon.can.logfile import BusTap, LogWriter, RawFrame
from orion_daemon.config.model import BusConfig


# ====================================================================== recording
@dataclass(frozen=True, slots=True)
class RecordSummary:
    path: Path
    frames: int
    per_bus: dict[str, int]
    seconds: float  # wall time recorded
    bus_errors: int


class Recorder:
    """Every frame on ``buses`` into one log file; never sends.

    ``log_channels`` names each bus's lines (default: the bus's channel);
    ``stamp`` replaces receive timestamps (virtual time). ``keep`` filters
    frames (e.g. a time window) before they are written.
    """

    def __init__(
        self,
        buses: Mapping[str, BusConfig],
        path: Path,
        *,
        log_channels: Mapping[str, str] | None = None,
        stamp: Callable[[], float] | None = None,
        keep: Callable[[RawFrame], bool] | None = None,
        log: Any = None,
    ) -> None:
        self.path = path
        self._keep = keep
        self._writer: LogWriter | None = None
        self._tap = BusTap(buses, self._on_frame, log_channels=log_channels, stamp=stamp, log=log)
        self._t_open = 0.0
        self._summary: RecordSummary | None = None

    def _on_frame(self, bus: str, frame: RawFrame) -> None:
        if self._writer is None:  # a late delivery after close
            return
        if self._keep is None or self._keep(frame):
            self._writer.write(frame)

    @property
    def frames(self) -> int:
        return 0 if self._writer is None else self._writer.frames

    def open(self) -> None:
        """Open the buses, then the file (BusError / OSError; nothing is left open)."""
        self._tap.open()
        try:
            self._writer = LogWriter(self.path)
        except BaseException:
            self._tap.close()
            raise
        self._t_open = time.monotonic()

    def start(self, loop: asyncio.AbstractEventLoop) -> None:
        """Receive through Notifiers on ``loop`` (real time)."""
        self._tap.start(loop)

    def pump(self) -> int:
        """Drain every bus now (virtual time, and the last frames at close)."""
        return self._tap.pump()

    async def aclose(self) -> RecordSummary:
        """Stop reception, write what is still queued, flush and close."""
        self._tap.close_receivers()
        # Deliveries the Notifier threads handed to the loop before they stopped.
        await asyncio.sleep(0)
        await asyncio.sleep(0)
        return self.close()

    def close(self) -> RecordSummary:
        """Write what is still queued on the buses, flush and close; safe to call twice."""
        if self._summary is not None:
            return self._summary
        if self._writer is not None:
            self._tap.close_receivers()
            self.pump()
        self._tap.close()
        frames = self.frames
        if self._writer is not None:
            self._writer.close()
        self._writer = None
        self._summary = RecordSummary(
            self.path,
            frames,
            dict(self._tap.received),
            time.monotonic() - self._t_open,
            self._tap.errors,
        )
        return self._summary


async def record_until(
    buses: Mapping[str, BusConfig],
    path: Path,
    stop: asyncio.Event,
    *,
    duration_s: float | None = None,
    log_channels: Mapping[str, str] | None = None,
    on_open: Callable[[], None] | None = None,
    log: Any = None,
) -> RecordSummary:
    """Record in real time until ``stop`` is set or ``duration_s`` has passed."""
    rec = Recorder(buses, path, log_channels=log_channels, log=log)
    rec.open()
    loop = asyncio.get_running_loop()
    try:
        rec.start(loop)
        if on_open is not None:
            on_open()
        if duration_s is not None:
            with contextlib.suppress(TimeoutError):
                await asyncio.wait_for(stop.wait(), timeout=duration_s)
        else:
            await stop.wait()
    finally:
        summary = await rec.aclose()
    return summary
