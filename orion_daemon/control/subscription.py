"""One client's ``subscribe`` stream: a bounded queue that drops the oldest.

The control socket's ``telemetry`` stream protects the daemon by dropping a
client that stops reading. A viewer is different: it should survive a stall
(a suspended laptop, a busy renderer) and carry on with fresh data, while the
daemon never waits for it. So samples go into a per-client queue of fixed
length; when the client is behind and the queue is full, the oldest sample is
discarded and counted, and a separate writer moves samples onto the socket
only while the connection's send buffer is below its budget. The producer
(paced on the daemon's clock) never awaits the client; memory per client is
bounded by the queue length and the buffer budget.
"""

from __future__ import annotations

import asyncio
import collections
from collections.abc import Callable
from typing import Any

#: Send-buffer bytes a subscription may fill before its writer waits for the
#: client: a quarter of the connection's high-water mark, so that replies to the
#: client's other requests still fit behind it.
BUFFER_FRACTION = 4


class Subscription:
    """Samples queued for one client, written as the client takes them.

    ``write(line_obj) -> bytes`` encodes a queued item just before it is sent,
    stamped with the drop count at that moment. ``transport`` is the client's
    asyncio transport; ``wait_writable`` resolves when its buffer has drained
    below the low-water mark (``StreamWriter.drain``).
    """

    def __init__(
        self,
        req_id: Any,
        rate_hz: float,
        queue_len: int,
        encode: Callable[[dict[str, Any]], bytes],
        transport: asyncio.WriteTransport,
        wait_writable: Callable[[], Any],
        budget: int,
    ) -> None:
        self.req_id = req_id
        self.rate_hz = rate_hz
        self.queue: collections.deque[dict[str, Any]] = collections.deque()
        self.queue_len = queue_len
        self.dropped = 0
        self.queued = 0
        self.sent = 0
        self._encode = encode
        self._transport = transport
        self._wait_writable = wait_writable
        self._budget = budget
        self._wake = asyncio.Event()
        self.tasks: list[asyncio.Task[None]] = []

    def put(self, item: dict[str, Any]) -> None:
        """Queue one sample; never blocks. A full queue loses its oldest sample."""
        if len(self.queue) >= self.queue_len:
            lost = self.queue.popleft()
            self.dropped += 1
            # Its log events are carried onto the next sample: a viewer that
            # fell behind loses samples, never the record of what happened.
            events = lost.get("result", {}).get("events")
            if events:
                nxt = self.queue[0] if self.queue else item
                nxt["result"]["events"] = [*events, *nxt["result"].get("events", [])]
        self.queue.append(item)
        self.queued += 1
        self._wake.set()

    async def writer(self) -> None:
        """Move queued samples onto the socket while its buffer has room."""
        while True:
            await self._wake.wait()
            self._wake.clear()
            while self.queue:
                if self._transport.is_closing():
                    return
                # The transport pauses above the same mark (its high water is set
                # to the budget), so this wait ends only once the client reads.
                if self._transport.get_write_buffer_size() > self._budget:
                    try:
                        await self._wait_writable()
                    except ConnectionError:
                        return
                    continue
                item = self.queue.popleft()
                item["dropped"] = self.dropped
                self._transport.write(self._encode(item))
                self.sent += 1

    def stop(self) -> bool:
        """Cancel the producer and writer; True if it was running."""
        running = any(not t.done() for t in self.tasks)
        for task in self.tasks:
            if task is not asyncio.current_task():
                task.cancel()
        self.tasks = []
        return running

    def stats(self) -> dict[str, Any]:
        return {
            "rate_hz": self.rate_hz,
            "queue": self.queue_len,
            "queued": self.queued,
            "sent": self.sent,
            "dropped": self.dropped,
            "backlog": len(self.queue),
        }
