"""The local control socket: a small versioned JSON-lines protocol for orionctl.

One request per line, one reply per line (docs/control-protocol.md)::

    {"v": 1, "id": 7, "cmd": "status"}
    {"v": 1, "id": 7, "ok": true, "result": {...}}
    {"v": 1, "id": 7, "ok": false, "error": {"code": "...", "message": "..."}}

The server lives on the daemon's event loop next to the control tasks, so it
is built never to disturb them: handlers call only the daemon's quick
synchronous methods, every request yields to the loop once, and replies go
through the transport's buffer without waiting for the client. A client whose
buffer passes a high-water mark (it stopped reading) is dropped, not waited
for. Only a Unix socket is offered; there is no TCP listener.
"""

from __future__ import annotations

import asyncio
import json
import math
import os
import socket
import stat
import struct
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

import structlog

from orion_daemon import __version__
from orion_daemon.config.model import ControlConfig
from orion_daemon.control.protocol import (
    COMMANDS,
    ENVELOPE,
    PROTOCOL_VERSION,
    QUEUE_DEFAULT,
    QUEUE_MAX,
    QUEUE_MIN,
    REJECT_CODES,
    REQUESTABLE_MODES,
    TELEMETRY_DEFAULT_HZ,
    TELEMETRY_MAX_HZ,
    TELEMETRY_MIN_HZ,
    encode_line,
)
from orion_daemon.control.subscription import BUFFER_FRACTION, Subscription
from orion_daemon.core.errors import ConfigError
from orion_daemon.core.modes import Mode
from orion_daemon.runtime.clock import Clock
from orion_daemon.runtime.telemetry import EventDiff, sample

#: Bytes a client may leave unread in our send buffer before it is dropped:
#: a few hundred status lines, far more than a reading client ever lags.
WRITE_HIGH_WATER = 256 * 1024
#: A drain that has not completed in this long means the client stopped reading.
DRAIN_TIMEOUT_S = 1.0
#: Longest path a Unix socket address can carry on Linux (sun_path, with its NUL).
_SUN_PATH_MAX = 107


class ControlSocketError(ConfigError):
    """The configured socket path cannot be used (not a socket, or in use)."""


class RequestError(Exception):
    """A request that gets an ``ok: false`` reply."""

    def __init__(self, code: str, message: str, **extra: Any) -> None:
        super().__init__(message)
        self.code = code
        self.message = message
        self.extra = extra


def _peer_credentials(sock: Any) -> tuple[int, int] | None:
    """(pid, uid) of the connected process, for the audit log."""
    if sock is None:
        return None
    try:
        raw = sock.getsockopt(socket.SOL_SOCKET, socket.SO_PEERCRED, struct.calcsize("3i"))
    except OSError:
        return None
    pid, uid, _gid = struct.unpack("3i", raw)
    return pid, uid


class _Client:
    """One connection: its writer, its telemetry stream, and how it is dropped."""

    def __init__(self, server: ControlServer, number: int, writer: asyncio.StreamWriter) -> None:
        self.server = server
        self.number = number
        self.writer = writer
        self.transport = writer.transport
        self.closed = False
        self.telemetry: asyncio.Task[None] | None = None
        self.subscription: Subscription | None = None
        self.rejects = 0
        pid, uid = _peer_credentials(writer.get_extra_info("socket")) or (None, None)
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


class ControlServer:
    """The control socket for one daemon.

    ``daemon`` needs ``snapshot()``, ``request_mode(Mode)``, ``reset_fault()``,
    ``relatch()`` (each returning a ``ModeResult``-like ``ok/mode/message``) and
    ``params()`` (a ``ParamRegistry``). ``clock`` paces telemetry, so the stream
    follows virtual time in tests.
    """

    def __init__(
        self,
        daemon: Any,
        cfg: ControlConfig,
        clock: Clock,
        log: Any = None,
        *,
        write_high_water: int = WRITE_HIGH_WATER,
        drain_timeout_s: float = DRAIN_TIMEOUT_S,
    ) -> None:
        self.daemon = daemon
        self.cfg = cfg
        self.path = Path(cfg.socket)
        self.clock = clock
        self.log = log if log is not None else structlog.get_logger("orion.control")
        self.write_high_water = write_high_water
        self.drain_timeout_s = drain_timeout_s
        self.counters: dict[str, int] = {
            "connections": 0,
            "requests": 0,
            **dict.fromkeys(REJECT_CODES, 0),
            "internal_errors": 0,
            "refused_busy": 0,
            "dropped_slow": 0,
            "subscription_dropped": 0,
        }
        self._clients: dict[int, _Client] = {}
        self._handlers: set[asyncio.Task[Any]] = set()
        self._server: asyncio.AbstractServer | None = None
        self._inode: tuple[int, int] | None = None
        self._commands: dict[str, Callable[[_Client, dict[str, Any]], dict[str, Any]]] = {
            "hello": self._hello,
            "status": self._status,
            "mode": self._mode,
            "param_list": self._param_list,
            "param_get": self._param_get,
            "param_set": self._param_set,
            "reset": self._reset,
            "relatch": self._relatch,
            "telemetry": self._telemetry,
            "telemetry_stop": self._telemetry_stop,
            "subscribe": self._subscribe,
            "unsubscribe": self._unsubscribe,
        }

    # ------------------------------------------------------------ lifecycle
    @property
    def serving(self) -> bool:
        return self._server is not None

    async def start(self) -> None:
        """Bind and listen. Call before READY=1 so a bad path fails start-up cleanly.

        Raises :class:`ControlSocketError` if the path holds something other
        than a stale socket, or another process is listening on it.
        """
        if self._server is not None:
            return
        sock = self._bind()
        try:
            self._server = await asyncio.start_unix_server(
                self._on_connect, sock=sock, limit=self.cfg.max_request_bytes
            )
        except BaseException:
            sock.close()
            self._unlink()
            raise
        self.log.info("control_listening", path=str(self.path), mode=oct(self.cfg.socket_mode))

    async def serve(self) -> None:
        """Serve until cancelled (a daemon service); then close every client and unlink."""
        await self.start()
        try:
            await asyncio.Future()  # only cancellation ends this
        finally:
            await self.close()

    async def close(self) -> None:
        server, self._server = self._server, None
        if server is None:
            return
        server.close()
        for client in list(self._clients.values()):
            client.close(abort=True)
        # Aborted transports end each session's read at once; cancel only a
        # straggler (asyncio logs a cancelled connection task as an error).
        handlers = [t for t in self._handlers if t is not asyncio.current_task()]
        if handlers:
            _, pending = await asyncio.wait(handlers, timeout=1.0)
            for task in pending:
                task.cancel()
            await asyncio.gather(*pending, return_exceptions=True)
        await server.wait_closed()
        self._unlink()
        self.log.info("control_closed", path=str(self.path))

    def _bind(self) -> socket.socket:
        path = self.path
        if len(os.fsencode(path)) > _SUN_PATH_MAX:
            raise ControlSocketError(
                f"control.socket: got {str(path)!r}, expected a path of at most "
                f"{_SUN_PATH_MAX} bytes (a Unix socket address)"
            )
        self._remove_stale(path)
        sock = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
        try:
            # The socket file is created with 0777 & ~umask: set the umask so it
            # is born with the configured mode and never exists more open than
            # that. The umask is process-wide, but only ever narrowed here, for
            # the duration of one bind() call.
            old = os.umask(0o777 & ~self.cfg.socket_mode)
            try:
                sock.bind(os.fspath(path))
            finally:
                os.umask(old)
            os.chmod(path, self.cfg.socket_mode)
            st = os.stat(path)
            self._inode = (st.st_dev, st.st_ino)
            sock.setblocking(False)
        except BaseException:
            sock.close()
            raise
        return sock

    def _remove_stale(self, path: Path) -> None:
        try:
            st = os.lstat(path)
        except FileNotFoundError:
            return
        if not stat.S_ISSOCK(st.st_mode):
            raise ControlSocketError(
                f"control.socket: {path} exists and is not a socket; refusing to remove it"
            )
        probe = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
        probe.setblocking(False)
        try:
            probe.connect(os.fspath(path))
        except ConnectionRefusedError:
            pass  # nobody listening: a leftover from a daemon that did not exit cleanly
        except BlockingIOError:
            raise ControlSocketError(
                f"control.socket: another process is listening on {path} (backlog full)"
            ) from None
        else:
            raise ControlSocketError(f"control.socket: another process is listening on {path}")
        finally:
            probe.close()
        self.log.info("control_stale_socket_removed", path=str(path))
        path.unlink()

    def _unlink(self) -> None:
        """Remove our socket file, unless something else has replaced it meanwhile."""
        try:
            st = os.lstat(self.path)
        except FileNotFoundError:
            return
        if (st.st_dev, st.st_ino) == self._inode:
            self.path.unlink()
        self._inode = None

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

    # ------------------------------------------------------------ connections
    async def _on_connect(self, reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
        task = asyncio.current_task()
        if task is not None:
            self._handlers.add(task)
        try:
            await self._session(reader, writer)
        finally:
            if task is not None:
                self._handlers.discard(task)

    async def _session(self, reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
        self.counters["connections"] += 1
        number = self.counters["connections"]
        if len(self._clients) >= self.cfg.max_clients:
            self.counters["refused_busy"] += 1
            writer.write(
                encode_line(
                    self._error_reply(
                        None, "busy", f"too many clients (at most {self.cfg.max_clients})"
                    )
                )
            )
            writer.close()
            self.log.warning("control_client_refused", clients=len(self._clients))
            return
        writer.transport.set_write_buffer_limits(high=self.write_high_water)
        client = _Client(self, number, writer)
        self._clients[number] = client
        client.log.debug("control_client_connected")
        try:
            while not client.closed:
                try:
                    line = await reader.readuntil(b"\n")
                except asyncio.IncompleteReadError as exc:
                    if exc.partial.strip():
                        await self._handle_line(client, exc.partial)  # last line, no newline
                    break
                except asyncio.LimitOverrunError:
                    self._count_reject(client, "too_large")
                    await client.send(
                        self._error_reply(
                            None,
                            "too_large",
                            f"request longer than {self.cfg.max_request_bytes} bytes; closing",
                        )
                    )
                    break
                except ConnectionError:
                    break
                if line.strip():
                    await self._handle_line(client, line)
                # One request per loop turn: a client flooding requests cannot
                # hold the loop while the control tasks are due.
                await asyncio.sleep(0)
        finally:
            client.close()
            del self._clients[number]
            client.log.debug("control_client_closed", rejected=client.rejects)

    # ------------------------------------------------------------ requests
    async def _handle_line(self, client: _Client, line: bytes) -> None:
        self.counters["requests"] += 1
        req_id: Any = None
        try:
            req = self._decode(line)
            req_id = req.get("id")
            cmd = self._validate(req)
            result = self._commands[cmd](client, req)
        except RequestError as exc:
            if exc.code in REJECT_CODES:
                self._count_reject(client, exc.code, exc.message)
            reply = self._error_reply(req_id, exc.code, exc.message, **exc.extra)
        except Exception as exc:
            self.counters["internal_errors"] += 1
            client.log.exception("control_internal_error")
            reply = self._error_reply(req_id, "internal", f"internal error: {exc}")
        else:
            reply = {"v": PROTOCOL_VERSION, "id": req_id, "ok": True, "result": result}
        await client.send(reply)

    @staticmethod
    def _decode(line: bytes) -> dict[str, Any]:
        try:
            req = json.loads(line)
        except (UnicodeDecodeError, json.JSONDecodeError) as exc:
            raise RequestError("malformed", f"not JSON: {exc}") from None
        if not isinstance(req, dict):
            raise RequestError("malformed", f"expected a JSON object, got {type(req).__name__}")
        return req

    @staticmethod
    def _validate(req: dict[str, Any]) -> str:
        """The command name, once the envelope and the command's fields check out."""
        v = req.get("v", PROTOCOL_VERSION)
        if v != PROTOCOL_VERSION or isinstance(v, bool):
            raise RequestError(
                "unsupported_version",
                f"v: got {v!r}, expected {PROTOCOL_VERSION}",
                supported=[PROTOCOL_VERSION],
            )
        if "cmd" not in req:
            raise RequestError("malformed", "missing 'cmd'")
        cmd = req["cmd"]
        if not isinstance(cmd, str):
            raise RequestError("malformed", f"cmd: got {cmd!r}, expected a string")
        if cmd not in COMMANDS:
            raise RequestError(
                "unknown_command", f"cmd: got {cmd!r}, expected one of {', '.join(COMMANDS)}"
            )
        fields = COMMANDS[cmd]
        for key in req:
            if key not in ENVELOPE and key not in fields:
                allowed = ", ".join(fields) or "none"
                raise RequestError("bad_args", f"{cmd}: unknown field {key!r} (fields: {allowed})")
        for key, required in fields.items():
            if required and key not in req:
                raise RequestError("bad_args", f"{cmd}: missing field {key!r}")
        return cmd

    def _count_reject(self, client: _Client, code: str, message: str = "") -> None:
        self.counters[code] += 1
        client.rejects += 1
        if client.rejects == 1:  # once per connection: a garbage flood must not flood the log
            client.log.info("control_request_rejected", code=code, message=message)

    @staticmethod
    def _error_reply(req_id: Any, code: str, message: str, **extra: Any) -> dict[str, Any]:
        return {
            "v": PROTOCOL_VERSION,
            "id": req_id,
            "ok": False,
            "error": {"code": code, "message": message, **extra},
        }

    @staticmethod
    def _string_arg(req: dict[str, Any], key: str) -> str:
        value = req[key]
        if not isinstance(value, str):
            raise RequestError("bad_args", f"{key}: got {value!r}, expected a string")
        return value

    # ------------------------------------------------------------ commands
    def _hello(self, client: _Client, req: dict[str, Any]) -> dict[str, Any]:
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

    def _status(self, client: _Client, req: dict[str, Any]) -> dict[str, Any]:
        return self._snapshot()

    def _mode(self, client: _Client, req: dict[str, Any]) -> dict[str, Any]:
        name = self._string_arg(req, "mode")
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

    def _outcome(self, client: _Client, what: str, res: Any) -> dict[str, Any]:
        client.log.info(f"control_{what}", ok=res.ok, message=res.message)
        if not res.ok:
            raise RequestError("refused", res.message, mode=res.mode.name.lower())
        return {"mode": res.mode.name.lower(), "message": res.message}

    def _reset(self, client: _Client, req: dict[str, Any]) -> dict[str, Any]:
        return self._outcome(client, "reset", self.daemon.reset_fault())

    def _relatch(self, client: _Client, req: dict[str, Any]) -> dict[str, Any]:
        return self._outcome(client, "relatch", self.daemon.relatch())

    def _param_list(self, client: _Client, req: dict[str, Any]) -> dict[str, Any]:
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
        name = self._string_arg(req, "name")
        registry = self.daemon.params()
        if name not in registry:
            known = ", ".join(registry.names()) or "none"
            raise RequestError("unknown_param", f"{name}: no such parameter (known: {known})")
        return name

    def _param_get(self, client: _Client, req: dict[str, Any]) -> dict[str, Any]:
        name = self._lookup_param(req)
        return {"name": name, "value": self.daemon.params().get(name)}

    def _param_set(self, client: _Client, req: dict[str, Any]) -> dict[str, Any]:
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

    @staticmethod
    def _rate_arg(req: dict[str, Any]) -> float:
        rate = req.get("rate_hz", TELEMETRY_DEFAULT_HZ)
        if (
            isinstance(rate, bool)
            or not isinstance(rate, int | float)
            or not TELEMETRY_MIN_HZ <= rate <= TELEMETRY_MAX_HZ
        ):
            raise RequestError(
                "bad_args",
                f"rate_hz: got {rate!r}, expected a number in "
                f"[{TELEMETRY_MIN_HZ}, {TELEMETRY_MAX_HZ}] Hz",
            )
        return float(rate)

    def _telemetry(self, client: _Client, req: dict[str, Any]) -> dict[str, Any]:
        rate = self._rate_arg(req)
        client.stop_telemetry()
        client.telemetry = asyncio.get_running_loop().create_task(
            self._stream(client, req.get("id"), float(rate)), name=f"telemetry-{client.number}"
        )
        return {"rate_hz": float(rate)}

    def _telemetry_stop(self, client: _Client, req: dict[str, Any]) -> dict[str, Any]:
        return {"stopped": client.stop_telemetry()}

    def _subscribe(self, client: _Client, req: dict[str, Any]) -> dict[str, Any]:
        rate = self._rate_arg(req)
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

    def _end_subscription(self, client: _Client) -> bool:
        sub = client.subscription
        if sub is None:
            return False
        client.transport.set_write_buffer_limits(high=self.write_high_water)
        return client.stop_subscription()

    def _unsubscribe(self, client: _Client, req: dict[str, Any]) -> dict[str, Any]:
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

    async def _stream(self, client: _Client, req_id: Any, rate_hz: float) -> None:
        """Snapshots at ``rate_hz``, sent directly (a client that stops reading is dropped)."""

        async def emit(k: int) -> bool:
            try:
                snap = self._snapshot()
            except Exception as exc:
                self.counters["internal_errors"] += 1
                client.log.exception("control_telemetry_error")
                await client.send(self._error_reply(req_id, "internal", f"internal error: {exc}"))
                return False
            line = {"v": PROTOCOL_VERSION, "id": req_id, "event": "telemetry", "seq": k}
            return await client.send({**line, "result": snap})

        await self._paced(rate_hz, lambda: not client.closed, emit)

    async def _produce(self, client: _Client, sub: Subscription) -> None:
        """Samples at the subscription's rate into its queue; never waits for the client."""
        diff = EventDiff()

        async def emit(k: int) -> bool:
            try:
                s = sample(self.daemon)
            except Exception as exc:
                self.counters["internal_errors"] += 1
                client.log.exception("control_subscribe_error")
                await client.send(
                    self._error_reply(sub.req_id, "internal", f"internal error: {exc}")
                )
                return False
            s["events"] = diff.events(s)
            line = {"v": PROTOCOL_VERSION, "id": sub.req_id, "event": "sample", "seq": k}
            sub.put({**line, "dropped": 0, "result": s})  # dropped: stamped when written
            return True

        await self._paced(sub.rate_hz, lambda: client.subscription is sub, emit)
