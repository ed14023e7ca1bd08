"""Raw frames for recording and replay: candump logs and buses, undecoded.

Everything above the CAN package sees a recorded frame as a plain
:class:`RawFrame`; this module alone turns candump logs and buses into
RawFrames and back. It shares only the buses' lifecycle
(:class:`~orion_daemon.can.buses.BusSet`) with :class:`~orion_daemon.can.edge.CanEdge`:
a tap never decodes and never sends, a port sends exactly the frames it is given.
"""

from __future__ import annotations

import collections
import dataclasses
import time
from collections.abc import Callable, Iterator, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import can
import structlog

from orion_daemon.can.buses import BusSet
from orion_daemon.config.model import BusConfig


@dataclass(frozen=True, slots=True)
class RawFrame:
    """One CAN frame as it was on a bus (no python-can type above the edge).

    ``t`` is seconds on the log's time base (SocketCAN: the kernel's receive
    time, seconds since the epoch; virtual time: whatever the stamp gave).
    """

    t: float
    channel: str
    frame_id: int
    data: bytes
    is_extended_id: bool = False
    is_remote_frame: bool = False
    is_error_frame: bool = False
    #: received (True) or sent by the process that wrote the log (False): candump's R/T
    is_rx: bool = True


class LogFormatError(ValueError):
    """A log line python-can could not read."""


def _frame_of(msg: can.Message, channel: str, t: float) -> RawFrame:
    return RawFrame(
        t=t,
        channel=channel,
        frame_id=int(msg.arbitration_id),
        data=bytes(msg.data or b""),
        is_extended_id=bool(msg.is_extended_id),
        is_remote_frame=bool(msg.is_remote_frame),
        is_error_frame=bool(msg.is_error_frame),
        is_rx=bool(msg.is_rx),
    )


def _message_of(frame: RawFrame) -> can.Message:
    return can.Message(
        timestamp=frame.t,
        channel=frame.channel,
        arbitration_id=frame.frame_id,
        data=None if frame.is_remote_frame else frame.data,
        dlc=len(frame.data),
        is_extended_id=frame.is_extended_id,
        is_remote_frame=frame.is_remote_frame,
        is_error_frame=frame.is_error_frame,
        is_rx=frame.is_rx,
        check=False,
    )


def _nth_text_line(path: Path, n: int) -> tuple[int, str]:
    """The ``n``-th non-blank line (0-based) of ``path`` and its line number (1-based)."""
    with path.open(errors="replace") as fh:
        seen = 0
        for number, line in enumerate(fh, 1):
            if not line.strip():
                continue
            if seen == n:
                return number, line.rstrip("\n")
            seen += 1
    return 0, ""


def read_log(path: Path) -> Iterator[RawFrame]:
    """Every frame of a log file, in file order, through python-can's ``LogReader``.

    The suffix picks the format as python-can does (``.log``: candump ``-L``,
    also ``.asc``, ``.blf``, ``.trc``...; an unknown suffix is read as candump).
    A line python-can cannot read raises :class:`LogFormatError` naming it.
    """
    try:
        reader: Any = can.LogReader(path)
    except ValueError:  # a suffix python-can does not know: candump is this project's format
        reader = can.CanutilsLogReader(path)
    n = 0
    try:
        for msg in reader:
            channel = msg.channel
            if isinstance(channel, int):
                channel = f"can{channel}"
            yield _frame_of(msg, str(channel), float(msg.timestamp))
            n += 1
    except (ValueError, IndexError) as exc:
        number, line = _nth_text_line(path, n)
        raise LogFormatError(f"{path}:{number}: not a candump log line: {line!r} ({exc})") from exc
    finally:
        reader.stop()


class LogWriter:
    """Frames into one log file through python-can's ``Logger`` (``.log``: candump ``-L``).

    Safe to call from one thread at a time only (every caller here writes from
    the asyncio loop's thread or a virtual-time pump).
    """

    def __init__(self, path: Path) -> None:
        self.path = path
        self._writer: Any = can.Logger(path)
        self.frames = 0

    def write(self, frame: RawFrame) -> None:
        self._writer.on_message_received(_message_of(frame))
        self.frames += 1

    def close(self) -> None:
        """Flush and close; safe to call twice."""
        if self._writer is not None:
            self._writer.stop()
            self._writer = None


FrameSink = Callable[[str, RawFrame], None]


class BusTap(BusSet):
    """Receive every frame on some buses and hand it on as a :class:`RawFrame`; never sends.

    ``log_channels`` names each bus's frames (default: the bus's channel);
    ``stamp`` replaces the frames' own timestamps (virtual time); without it a
    frame carries its receive time (SocketCAN: the kernel's). Reception is a
    ``can.Notifier`` per bus on the asyncio loop (:meth:`start`; SocketCAN
    descriptors are watched by the loop, descriptor-less buses take the
    Notifier's thread and are handed to the loop thread) or, in virtual time,
    :meth:`pump`.
    """

    def __init__(
        self,
        buses: Mapping[str, BusConfig],
        sink: FrameSink,
        *,
        log_channels: Mapping[str, str] | None = None,
        stamp: Callable[[], float] | None = None,
        log: Any = None,
    ) -> None:
        super().__init__(
            buses, log=log or structlog.get_logger("orion.record"), log_prefix="record"
        )
        self._sink = sink
        self._channels = {n: (log_channels or {}).get(n, b.channel) for n, b in buses.items()}
        self._stamp = stamp
        self.received: collections.Counter[str] = collections.Counter()
        self.errors = 0

    # open, start, pump, close: BusSet's
    def _on_frame(self, bus: str, msg: can.Message) -> None:
        self.handle(bus, msg)

    def _on_receive_error(self, bus: str, exc: BaseException) -> None:
        self.note_error(bus, exc)

    def handle(self, bus: str, msg: can.Message) -> None:
        if self._stamp is not None:
            t = self._stamp()
        else:
            t = float(msg.timestamp) if msg.timestamp else time.time()
        self.received[bus] += 1
        self._sink(bus, dataclasses.replace(_frame_of(msg, self._channels[bus], t), is_rx=True))

    def note_error(self, bus: str, exc: BaseException) -> None:
        self.errors += 1
        self._log.warning("record_bus_error", bus=bus, error=str(exc))

    def close_receivers(self) -> None:
        """Stop the Notifiers; the buses stay open, so :meth:`pump` can drain them."""
        self.stop_receivers()


class BusPort(BusTap):
    """A tap that also puts given frames on its buses (replay's side of a virtual bus)."""

    def send(self, bus: str, frame: RawFrame) -> None:
        """Send one frame as recorded (ID, data, flags); the bus's timestamp is its own."""
        msg = _message_of(frame)
        msg.channel = None
        self._buses[bus].send(msg, timeout=0)
