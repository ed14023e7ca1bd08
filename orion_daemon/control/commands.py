"""The control socket's commands: what each request does to the daemon, and the streams.

Handlers call only the daemon's quick synchronous methods (``snapshot()``,
``request_mode()``, ``reset_fault()``, ``relatch()``, ``params()``), so a request
never holds the loop while the control tasks are due; the telemetry and
subscription streams are paced on the injected clock.
"""

from __future__ import annotations

import asyncio
import math
from collections.abc import Callable
from typing import Any

from orion_daemon import __version__
from orion_daemon.config.model import ControlConfig
from orion_daemon.control.connection import Client
from orion_daemon.control.protocol import (
    COMMANDS,
    PROTOCOL_VERSION,
    QUEUE_DEFAULT,
    QUEUE_MAX,
    QUEUE_MIN,
    REJECT_CODES,
    REQUESTABLE_MODES,
    TELEMETRY_MAX_HZ,
    TELEMETRY_MIN_HZ,
    encode_line,
)
from orion_daemon.control.requests import RequestError, error_reply, rate_arg, string_arg
from orion_daemon.control.subscription import BUFFER_FRACTION, Subscription
from orion_daemon.core.modes import Mode
from orion_daemon.runtime.clock import Clock
from orion_daemon.runtime.telemetry import EventDiff, sample


class Commands:
    """The command handlers and streams of :class:`~orion_daemon.control.server.ControlServer`.

    A base class of the server, kept apart from its socket lifecycle; it uses
    the attributes below, which the server sets.
    """

    daemon: Any
    cfg: ControlConfig
    clock: Clock
    counters: dict[str, int]
    write_high_water: int
    _clients: dict[int, Client]

    # ------------------------------------------------------------ stats
    def stats(self) -> dict[str, Any]:
        """Counters for the status snapshot (``control``)."""
        c = self.counters
        return {
            "clients": len(self._clients),
            "connections": c["connections"],
            "requests": c["requests"],
            "rejected": {code: c[code] for code in REJECT_CODES},
            "internal_errors": c["internal_errors"],
            "refused_busy": c["refused_busy"],
            "dropped_slow": c["dropped_slow"],
            "telemetry_streams": sum(
                1 for cl in self._clients.values() if cl.telemetry and not cl.telemetry.done()
            ),
            "subscriptions": sum(1 for cl in self._clients.values() if cl.subscription),
            "subscription_dropped": c["subscription_dropped"]
            + sum(cl.subscription.dropped for cl in self._clients.values() if cl.subscription),
        }

    # ------------------------------------------------------------ commands
    def _hello(self, client: Client, req: dict[str, Any]) -> dict[str, Any]:
        return {
            "protocol": PROTOCOL_VERSION,
            "daemon": "orion-daemon",
            "version": __version__,
            "commands": list(COMMANDS),
            "limits": {
                "max_request_bytes": self.cfg.max_request_bytes,
                "max_clients": self.cfg.max_clients,
                "telemetry_hz": [TELEMETRY_MIN_HZ, TELEMETRY_MAX_HZ],
                "subscribe_queue": [QUEUE_MIN, QUEUE_MAX],
            },
        }

    def _snapshot(self) -> dict[str, Any]:
        snap = dict(self.daemon.snapshot())
        snap["control"] = self.stats()
        return snap

    def _status(self, client: Client, req: dict[str, Any]) -> dict[str, Any]:
        return self._snapshot()

    def _mode(self, client: Client, req: dict[str, Any]) -> dict[str, Any]:
        name = string_arg(req, "mode")
        if name not in REQUESTABLE_MODES:
            raise RequestError(
                "bad_args", f"mode: got {name!r}, expected one of {', '.join(REQUESTABLE_MODES)}"
            )
        previous = self.daemon.mode.name.lower()
        res = self.daemon.request_mode(Mode[name.upper()])
        client.log.info("control_mode", target=name, ok=res.ok, message=res.message)
        if not res.ok:
            raise RequestError("refused", res.message, mode=res.mode.name.lower())
        return {"mode": res.mode.name.lower(), "previous": previous, "message": res.message}

    def _outcome(self, client: Client, what: str, res: Any) -> dict[str, Any]:
        client.log.info(f"control_{what}", ok=res.ok, message=res.message)
        if not res.ok:
            raise RequestError("refused", res.message, mode=res.mode.name.lower())
        return {"mode": res.mode.name.lower(), "message": res.message}

    def _reset(self, client: Client, req: dict[str, Any]) -> dict[str, Any]:
        return self._outcome(client, "reset", self.daemon.reset_fault())

    def _relatch(self, client: Client, req: dict[str, Any]) -> dict[str, Any]:
        return self._outcome(client, "relatch", self.daemon.relatch())

    def _param_list(self, client: Client, req: dict[str, Any]) -> dict[str, Any]:
        registry = self.daemon.params()
        return {
            "params": [
                {
                    "name": t.name,
                    "value": t.get(),
                    "range": t.describe(),
                    "unit": t.unit,
                    "doc": t.doc,
                }
                for t in sorted(registry, key=lambda t: t.name)
            ]
        }

    def _lookup_param(self, req: dict[str, Any]) -> str:
        name = string_arg(req, "name")
        registry = self.daemon.params()
        if name not in registry:
            known = ", ".join(registry.names()) or "none"
            raise RequestError("unknown_param", f"{name}: no such parameter (known: {known})")
        return name

    def _param_get(self, client: Client, req: dict[str, Any]) -> dict[str, Any]:
        name = self._lookup_param(req)
        return {"name": name, "value": self.daemon.params().get(name)}

    def _param_set(self, client: Client, req: dict[str, Any]) -> dict[str, Any]:
        name = self._lookup_param(req)
        registry = self.daemon.params()
        previous = registry.get(name)
        try:
            value = registry.set(name, req["value"])
        except ValueError as exc:
            client.log.info("control_param_refused", name=name, value=req["value"], error=str(exc))
            raise RequestError("invalid_value", str(exc)) from None
        client.log.info("control_param_set", name=name, previous=previous, value=value)
        return {"name": name, "previous": previous, "value": value}

    def _telemetry(self, client: Client, req: dict[str, Any]) -> dict[str, Any]:
        rate = rate_arg(req)
        client.stop_telemetry()
        client.telemetry = asyncio.get_running_loop().create_task(
            self._stream(client, req.get("id"), float(rate)), name=f"telemetry-{client.number}"
        )
        return {"rate_hz": float(rate)}

    def _telemetry_stop(self, client: Client, req: dict[str, Any]) -> dict[str, Any]:
        return {"stopped": client.stop_telemetry()}

    def _subscribe(self, client: Client, req: dict[str, Any]) -> dict[str, Any]:
        rate = rate_arg(req)
        queue = req.get("queue", QUEUE_DEFAULT)
        if (
            isinstance(queue, bool)
            or not isinstance(queue, int)
            or not (QUEUE_MIN <= queue <= QUEUE_MAX)
        ):
            raise RequestError(
                "bad_args",
                f"queue: got {queue!r}, expected an integer in [{QUEUE_MIN}, {QUEUE_MAX}]",
            )
        self._end_subscription(client)
        budget = self.write_high_water // BUFFER_FRACTION
        # The transport pauses (and the writer waits) above the subscription's
        # budget; the drop-the-client mark for replies stays where it was.
        client.transport.set_write_buffer_limits(high=budget)
        sub = Subscription(
            req.get("id"), rate, queue, encode_line, client.transport, client.writer.drain, budget
        )
        client.subscription = sub
        loop = asyncio.get_running_loop()
        sub.tasks = [
            loop.create_task(self._produce(client, sub), name=f"subscribe-{client.number}"),
            loop.create_task(sub.writer(), name=f"subscribe-writer-{client.number}"),
        ]
        client.log.info("control_subscribed", rate_hz=rate, queue=queue)
        return {"rate_hz": rate, "queue": queue}

    def _end_subscription(self, client: Client) -> bool:
        sub = client.subscription
        if sub is None:
            return False
        client.transport.set_write_buffer_limits(high=self.write_high_water)
        return client.stop_subscription()

    def _unsubscribe(self, client: Client, req: dict[str, Any]) -> dict[str, Any]:
        sub = client.subscription
        stats = sub.stats() if sub is not None else None
        return {"stopped": self._end_subscription(client), "subscription": stats}

    async def _paced(self, rate_hz: float, alive: Callable[[], bool], emit: Any) -> None:
        """Call ``await emit(k)`` at ``rate_hz`` on the injected clock, on absolute deadlines.

        ``k`` is the index of the period; a stall past a deadline skips it (no
        burst to catch up). Ends when ``alive()`` is false or ``emit`` returns False.
        """
        # Let the request's own ok-reply go out first.
        await asyncio.sleep(0)
        period = 1.0 / rate_hz
        origin = self.clock.now()
        k = 0
        while alive():
            if not await emit(k):
                return
            k += 1
            behind = self.clock.now() - (origin + k * period)
            if behind > 0:  # the loop stalled past a deadline: skip it, do not burst
                k += math.floor(behind / period) + 1
            await self.clock.sleep_until(origin + k * period)

    async def _stream(self, client: Client, req_id: Any, rate_hz: float) -> None:
        """Snapshots at ``rate_hz``, sent directly (a client that stops reading is dropped)."""

        async def emit(k: int) -> bool:
            try:
                snap = self._snapshot()
            except Exception as exc:
                self.counters["internal_errors"] += 1
                client.log.exception("control_telemetry_error")
                await client.send(error_reply(req_id, "internal", f"internal error: {exc}"))
                return False
            line = {"v": PROTOCOL_VERSION, "id": req_id, "event": "telemetry", "seq": k}
            return await client.send({**line, "result": snap})

        await self._paced(rate_hz, lambda: not client.closed, emit)

    async def _produce(self, client: Client, sub: Subscription) -> None:
        """Samples at the subscription's rate into its queue; never waits for the client."""
        diff = EventDiff()

        async def emit(k: int) -> bool:
            try:
                s = sample(self.daemon)
            except Exception as exc:
                self.counters["internal_errors"] += 1
                client.log.exception("control_subscribe_error")
                await client.send(error_reply(sub.req_id, "internal", f"internal error: {exc}"))
                return False
            s["events"] = diff.events(s)
            line = {"v": PROTOCOL_VERSION, "id": sub.req_id, "event": "sample", "seq": k}
            sub.put({**line, "dropped": 0, "result": s})  # dropped: stamped when written
            return True

        await self._paced(sub.rate_hz, lambda: client.subscription is sub, emit)
