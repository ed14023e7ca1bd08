"""One connection to the control socket: its writer, its streams, and how it is dropped.

A reply is queued on the transport; a client whose buffer passes the
server's high-water mark, or whose drain stalls past the server's timeout, is
dropped rather than waited for, so the daemon's loop never waits on a reader.
"""

from __future__ import annotations

import asyncio
import socket
import struct
from collections.abc import Mapping
from typing import Any, Protocol

from orion_daemon.control.protocol import encode_line
from orion_daemon.control.subscription import Subscription


class ClientHost(Protocol):
    """What a client needs of its server: the drop limits, the counters and the log."""

    counters: dict[str, int]
    write_high_water: int
    drain_timeout_s: float
    log: Any


def peer_credentials(sock: Any) -> tuple[int, int] | None:
    """(pid, uid) of the connected process, for the audit log."""
    if sock is None:
        return None
    try:
        raw = sock.getsockopt(socket.SOL_SOCKET, socket.SO_PEERCRED, struct.calcsize("3i"))
    except OSError:
        return None
    pid, uid, _gid = struct.unpack("3i", raw)
    return pid, uid


class Client:
    """One connection: its writer, its telemetry stream, and how it is dropped."""

    def __init__(self, server: ClientHost, number: int, writer: asyncio.StreamWriter) -> None:
        self.server = server
        self.number = number
        self.writer = writer
        self.transport = writer.transport
        self.closed = False
        self.telemetry: asyncio.Task[None] | None = None
        self.subscription: Subscription | None = None
        self.rejects = 0
        pid, uid = peer_credentials(writer.get_extra_info("socket")) or (None, None)
        self.log = server.log.bind(client=number, peer_pid=pid, peer_uid=uid)

    async def send(self, obj: Mapping[str, Any]) -> bool:
        """Queue one line; drop the client instead of waiting for it. False if dropped."""
        if self.closed:
            return False
        self.transport.write(encode_line(obj))
        if self.transport.get_write_buffer_size() > self.server.write_high_water:
            self.drop("send buffer above high-water mark")
            return False
        try:
            # Returns at once unless the transport paused writing; a client that
            # keeps it paused this long is not reading.
            await asyncio.wait_for(self.writer.drain(), self.server.drain_timeout_s)
        except TimeoutError:
            self.drop("drain timed out")
            return False
        except ConnectionError:
            self.close()
            return False
        return True

    def drop(self, why: str) -> None:
        if self.closed:
            return
        self.server.counters["dropped_slow"] += 1
        self.log.warning(
            "control_client_dropped", reason=why, buffered=self.transport.get_write_buffer_size()
        )
        self.close(abort=True)

    def close(self, *, abort: bool = False) -> None:
        if self.closed:
            return
        self.closed = True
        self.stop_telemetry()
        self.stop_subscription()
        if abort:
            self.transport.abort()
        else:
            self.transport.close()

    def stop_subscription(self) -> bool:
        sub, self.subscription = self.subscription, None
        if sub is None:
            return False
        self.server.counters["subscription_dropped"] += sub.dropped
        self.log.info("control_unsubscribed", **sub.stats())
        return sub.stop()

    def stop_telemetry(self) -> bool:
        task, self.telemetry = self.telemetry, None
        if task is None or task.done():
            return False
        if task is not asyncio.current_task():
            task.cancel()
        return True
