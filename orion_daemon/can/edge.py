"""The CAN edge: where the processes' decoded traffic meets python-can.

It opens the configured buses, receives through one ``can.Notifier`` per bus
on the running asyncio loop (SocketCAN: the socket's descriptor is watched
with ``loop.add_reader``; descriptor-less buses such as python-can's virtual
bus take Notifier's thread path; that lifecycle is
:class:`~orion_daemon.can.buses.BusSet`'s, shared with the raw-frame tap),
decodes each frame with the codec and hands typed records to a sink.
Rejections are counted per reason and logged at a limited rate; nothing raised
by a bad frame or a bus error reaches the loop, and a Notifier whose receive
thread died is restarted.

Bus faults are states, not just counts: a bus whose link is down (receive or
send fails with ENETDOWN/ENODEV/ENXIO), whose controller reports bus-off or
error-passive (SocketCAN error frames), is in :attr:`CanEdge.bus_faults`
until it works again (a frame received or sent, or the controller reporting
"restarted"/"active"); a bus on which a send failed (link down, TX buffer
full: ENOBUFS) is in :attr:`CanEdge.tx_faults` until a send succeeds. Each
state change is logged once, as a JSON event with the errno. When a link goes
down the kernel keeps the frames already queued on the socket and hands them
over after the error: those were received before the outage and prove nothing
about the link, so only a frame the kernel stamped after the link fault began
ends it (otherwise the fault would flap, set by each failing send and cleared
by each stale frame, for as long as the queue lasts).

In virtual time (tests, the in-process simulator) a bus must not deliver from
a thread, so :meth:`CanEdge.pump` drains every bus synchronously instead; the
virtual clock calls it each time the loop settles.

Raw, undecoded frames for recording and replay live beside this module in
:mod:`orion_daemon.can.logfile`.
"""

from __future__ import annotations

import collections
import errno
import time
from collections.abc import Callable, Collection, Iterable, Mapping
from dataclasses import dataclass, field
from typing import Any

import can
import structlog

from orion_daemon.can.buses import BusSet
from orion_daemon.can.codec import Codec, CounterCheck, Reason, Rejected
from orion_daemon.config.model import BusConfig, Config
from orion_daemon.core.records import Record

RecordSink = Callable[[Record], None]


@dataclass
class EdgeStats:
    """Counters of everything that crossed (or failed to cross) the edge."""

    received: int = 0
    accepted: int = 0
    rejected: collections.Counter[str] = field(default_factory=collections.Counter)
    sent: int = 0
    tx_errors: int = 0
    bus_errors: int = 0
    notifier_restarts: int = 0
    #: kernel receive timestamp -> handled, seconds (real time only), last value
    rx_latency_s: float = 0.0

    @property
    def rejected_total(self) -> int:
        return sum(self.rejected.values())


# SocketCAN error-frame classes (linux/can/error.h): the ID bits, and byte 1 for
# the controller state.
CAN_ERR_CRTL = 0x004
CAN_ERR_BUSOFF = 0x040
CAN_ERR_RESTARTED = 0x100
CAN_ERR_CRTL_RX_PASSIVE = 0x10
CAN_ERR_CRTL_TX_PASSIVE = 0x20
CAN_ERR_CRTL_ACTIVE = 0x40
#: python-can interfaces whose received frames carry the kernel's receive timestamp.
KERNEL_STAMPED_INTERFACES = frozenset({"socketcan"})
#: Errnos that mean the link itself is gone, not just one frame.
LINK_ERRNOS = frozenset({errno.ENETDOWN, errno.ENODEV, errno.ENXIO, errno.EBADF})


def error_number(exc: BaseException) -> int | None:
    """The errno behind a python-can error (python-can carries it as ``error_code``)."""
    for e in (exc, exc.__cause__):
        if e is None:
            continue
        code = getattr(e, "error_code", None) or getattr(e, "errno", None)
        if isinstance(code, int):
            return code
    if "buffer full" in str(exc).lower():
        # python-can's socketcan send(timeout=0) found the socket not writable:
        # the kernel's TX queue is full, what a send() would report as ENOBUFS.
        return errno.ENOBUFS
    return None


def _errno_name(code: int | None) -> str | None:
    return None if code is None else errno.errorcode.get(code, str(code))


#: Frames read from a bus per wake-up of the loop, at most: a flood holds the
#: loop for no longer than this many frames before timers and the other bus run.
RX_BATCH = 8


class _GuardedNotifier(can.Notifier):
    """python-can's Notifier, with its event-loop receive path made failure-proof
    and batched.

    On a bus with a descriptor the Notifier reads from ``loop.add_reader``'s
    callback, which lets a receive error (``OSError: [Errno 100] Network is
    down`` when the link goes down) escape into the event loop: asyncio prints
    it as a traceback on stderr and nobody counts it. Here the error goes to
    the listeners' ``on_error`` like the thread path's does.
    """

    def _on_message_available(self, bus: can.BusABC) -> None:
        # Up to RX_BATCH frames per wake-up (python-can reads one): the frames of
        # one master or feedback cycle arrive back to back. Compensated at 100 Hz
        # (tools/bench_realtime.py) the daemon took 15.6-17.1 % of a core
        # against 16.2-19.4 % reading one frame per wake-up.
        try:
            for _ in range(RX_BATCH):
                msg = bus.recv(0)
                if msg is None:
                    return
                self._on_message_received(msg)
        except Exception as exc:  # every receive failure is a bus state, never a crash
            self._on_error(exc)


class CanEdge(BusSet):
    """Buses, reception and transmission for one process."""

    _notifier_type = _GuardedNotifier

    def __init__(
        self,
        buses: Mapping[str, BusConfig],
        codec: Codec,
        now: Callable[[], float],
        sink: RecordSink,
        listen: Mapping[str, Collection[str]],
        *,
        counters: CounterCheck | None = None,
        reject_log_interval_s: float = 5.0,
        log: Any = None,
    ) -> None:
        super().__init__(buses, log=log or structlog.get_logger("orion.can"), log_prefix="can")
        self._codec = codec
        self._now = now
        self._sink = sink
        self._counters = counters
        self._reject_log_interval_s = reject_log_interval_s
        self._last_reject_log: dict[Reason, float] = {}
        self._suppressed: collections.Counter[Reason] = collections.Counter()
        # Per bus: frame ID -> accepted (a role this process listens to on that bus).
        self._accept: dict[str, frozenset[int]] = {
            bus: frozenset(codec.frame_id(role) for role in roles) for bus, roles in listen.items()
        }
        # Buses whose frames carry the kernel's receive timestamp (SocketCAN): the
        # alive-counter check times silences on it, not on when the loop got to
        # the frame, so a stall of this process (a backlog read late) never
        # looks like a sender that went quiet and restarted, which would let
        # one repeated frame through as fresh.
        self._kernel_stamped = frozenset(
            name for name, b in buses.items() if b.interface in KERNEL_STAMPED_INTERFACES
        )
        self.stats = EdgeStats()
        #: bus -> what is wrong with it (errno name or controller state), while it lasts.
        self.bus_faults: dict[str, str] = {}
        #: bus -> errno name of the failing send, until a send on it succeeds.
        self.tx_faults: dict[str, str] = {}
        self._tx_failed_since: collections.Counter[str] = collections.Counter()
        #: bus -> wall time its link fault began (the clock of the kernel's receive
        #: timestamps): frames stamped before it were queued before the outage.
        self._link_fault_t: dict[str, float] = {}

    @classmethod
    def from_config(
        cls,
        cfg: Config,
        codec: Codec,
        now: Callable[[], float],
        sink: RecordSink,
        listen: Iterable[tuple[str, Iterable[str]]],
        resync_s: Mapping[int, float],
        *,
        buses: Mapping[str, BusConfig] | None = None,
        log: Any,
    ) -> CanEdge:
        """The edge a process on ``cfg``'s buses needs, set up one way for every process.

        ``listen``: ``(bus, roles)`` pairs, merged per bus (several streams may
        share a bus); ``resync_s``: frame ID -> silence after which its alive
        counter starts afresh (:class:`~orion_daemon.can.codec.CounterCheck`);
        ``buses`` replaces ``cfg.can.buses`` (virtual or remapped channels);
        ``log`` is the process's logger, bound here to ``component="can"``.
        """
        by_bus: dict[str, list[str]] = {}
        for bus, roles in listen:
            by_bus.setdefault(bus, []).extend(roles)
        return cls(
            buses if buses is not None else cfg.can.buses,
            codec,
            now,
            sink,
            by_bus,
            counters=CounterCheck(resync_s),
            reject_log_interval_s=cfg.can.reject_log_interval_s,
            log=log.bind(component="can"),
        )

    # --------------------------------------------------------------- lifecycle
    # open, start, pump, close, bus_configs, is_open: BusSet's
    def _on_frame(self, bus: str, msg: can.Message) -> None:
        self.handle_message(bus, msg)

    def _on_receive_error(self, bus: str, exc: BaseException) -> None:
        self.note_bus_error(bus, exc)

    def supervise(self) -> None:
        """Restart any Notifier whose receive thread died on a bus error."""
        for name, notifier in list(self._notifiers.items()):
            if notifier.exception is not None:
                notifier.stop(timeout=0.5)
                self.stats.notifier_restarts += 1
                self._log.warning("can_receive_restarted", bus=name, error=str(notifier.exception))
                self._start_notifier(name)

    # ----------------------------------------------------------------- receive
    def handle_message(self, bus: str, msg: can.Message) -> None:
        """Decode one received frame and pass the record on; never raises."""
        self.stats.received += 1
        try:
            if msg.is_error_frame:
                self._controller_state(bus, msg)
            elif self.bus_faults.get(bus, "error_passive") != "error_passive" and (
                self._received_since_link_fault(bus, msg)
            ):
                # An error-passive controller still receives; anything else is over.
                self._bus_recovered(bus, "frame received")
            result = self._decode(bus, msg)
            if isinstance(result, Rejected):
                self._reject(bus, result)
                return
            self.stats.accepted += 1
            self._sink(result)
        except Exception as exc:  # a bug above the edge must not stop reception
            self.stats.rejected["internal_error"] += 1
            self._log.exception("can_record_handler_failed", bus=bus, error=str(exc))

    def _decode(self, bus: str, msg: can.Message) -> Record | Rejected:
        fid = int(msg.arbitration_id)
        if msg.is_error_frame:
            return Rejected(Reason.ERROR_FRAME, fid, "error frame")
        if msg.is_remote_frame:
            return Rejected(Reason.REMOTE_FRAME, fid, "remote frame")
        if msg.is_extended_id or fid not in self._accept.get(bus, ()):
            return Rejected(Reason.UNKNOWN_ID, fid, f"ID {fid:#x} not expected on bus {bus}")
        stamp: float | None = None
        if msg.timestamp:
            self.stats.rx_latency_s = time.time() - float(msg.timestamp)
            if bus in self._kernel_stamped:
                stamp = float(msg.timestamp)
        return self._codec.decode(fid, msg.data, self._now(), self._counters, stamp)

    def _reject(self, bus: str, rej: Rejected) -> None:
        self.stats.rejected[rej.reason.value] += 1
        now = self._now()
        last = self._last_reject_log.get(rej.reason)
        if last is not None and now - last < self._reject_log_interval_s:
            self._suppressed[rej.reason] += 1
            return
        self._last_reject_log[rej.reason] = now
        suppressed = self._suppressed.pop(rej.reason, 0)
        self._log.warning(
            "can_frame_rejected",
            bus=bus,
            reason=rej.reason.value,
            frame_id=f"{rej.frame_id:#x}",
            detail=rej.detail,
            suppressed_since_last=suppressed,
            total=self.stats.rejected[rej.reason.value],
        )

    def note_bus_error(self, bus: str, exc: BaseException) -> None:
        """A receive failed: the bus is in fault until it carries a frame again."""
        self.stats.bus_errors += 1
        code = error_number(exc)
        self._bus_fault(bus, _errno_name(code) or "receive_error", code, str(exc))

    def _received_since_link_fault(self, bus: str, msg: can.Message) -> bool:
        """Whether ``msg`` reached the socket after the bus's link fault began.

        A frame without a kernel timestamp counts as new.
        """
        began = self._link_fault_t.get(bus)
        return began is None or not msg.timestamp or float(msg.timestamp) > began

    def _bus_fault(self, bus: str, what: str, code: int | None, error: str) -> None:
        if bus in self.bus_faults:
            return
        self.bus_faults[bus] = what
        if code in LINK_ERRNOS:
            self._link_fault_t[bus] = time.time()
        self._log.warning(
            "can_bus_fault", bus=bus, fault=what, errno=code, errno_name=_errno_name(code),
            error=error,
        )  # fmt: skip

    def _bus_recovered(self, bus: str, how: str) -> None:
        what = self.bus_faults.pop(bus, None)
        self._link_fault_t.pop(bus, None)
        if what is not None:
            self._log.info("can_bus_recovered", bus=bus, fault=what, by=how)

    def _controller_state(self, bus: str, msg: can.Message) -> None:
        """SocketCAN error frames: bus-off and error-passive are faults while they last."""
        cls = int(msg.arbitration_id)
        state = msg.data[1] if len(msg.data) > 1 else 0
        if cls & CAN_ERR_BUSOFF:
            self.stats.bus_errors += 1
            self._bus_fault(bus, "bus_off", None, "controller is bus-off")
        elif cls & CAN_ERR_CRTL and state & (CAN_ERR_CRTL_RX_PASSIVE | CAN_ERR_CRTL_TX_PASSIVE):
            self.stats.bus_errors += 1
            self._bus_fault(bus, "error_passive", None, "controller is error-passive")
        elif cls & CAN_ERR_RESTARTED or (cls & CAN_ERR_CRTL and state & CAN_ERR_CRTL_ACTIVE):
            self._bus_recovered(bus, "controller active again")

    # -------------------------------------------------------------------- send
    def send(self, bus: str, frame_id: int, data: bytes) -> bool:
        """Send one frame without blocking; a failure is counted, not raised."""
        msg = can.Message(arbitration_id=frame_id, data=data, is_extended_id=False)
        try:
            self._buses[bus].send(msg, timeout=0)
        except Exception as exc:  # tx queue full, bus down: a state, counted, never raised
            self.stats.tx_errors += 1
            self._tx_failed_since[bus] += 1
            code = error_number(exc)
            name = _errno_name(code) or "send_error"
            if bus not in self.tx_faults:
                self.tx_faults[bus] = name
                self._log.warning(
                    "can_tx_fault", bus=bus, frame_id=f"{frame_id:#x}", errno=code,
                    errno_name=_errno_name(code), error=str(exc),
                )  # fmt: skip
            if code in LINK_ERRNOS:
                self._bus_fault(bus, name, code, str(exc))
            return False
        self.stats.sent += 1
        if bus in self.tx_faults:
            what = self.tx_faults.pop(bus)
            failed = self._tx_failed_since.pop(bus, 0)
            self._log.info("can_tx_recovered", bus=bus, fault=what, frames_failed=failed)
        if bus in self.bus_faults and self.bus_faults[bus] not in ("bus_off", "error_passive"):
            self._bus_recovered(bus, "frame sent")
        return True
