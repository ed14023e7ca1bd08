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
import os
import socket
import stat
from collections.abc import Callable
from pathlib import Path
from typing import Any

import structlog

from orion_daemon.config.model import ControlConfig
from orion_daemon.control.commands import Commands
from orion_daemon.control.connection import Client
from orion_daemon.control.protocol import (
    PROTOCOL_VERSION,
    REJECT_CODES,
    encode_line,
)
from orion_daemon.control.requests import RequestError, decode, error_reply, validate
from orion_daemon.core.errors import ConfigError
from orion_daemon.runtime.clock import Clock

#: Bytes a client may leave unread in our send buffer before it is dropped:
#: a few hundred status lines, far more than a reading client ever lags.
WRITE_HIGH_WATER = 256 * 1024
#: A drain that has not completed in this long means the client stopped reading.
DRAIN_TIMEOUT_S = 1.0
#: Longest path a Unix socket address can carry on Linux (sun_path, with its NUL).
_SUN_PATH_MAX = 107


class ControlSocketError(ConfigError):
    """The configured socket path cannot be used (not a socket, or in use)."""


class ControlServer(Commands):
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
        self._clients: dict[int, Client] = {}
        self._handlers: set[asyncio.Task[Any]] = set()
        self._server: asyncio.AbstractServer | None = None
        self._inode: tuple[int, int] | None = None
        self._commands: dict[str, Callable[[Client, dict[str, Any]], dict[str, Any]]] = {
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
                    error_reply(None, "busy", f"too many clients (at most {self.cfg.max_clients})")
                )
            )
            writer.close()
            self.log.warning("control_client_refused", clients=len(self._clients))
            return
        writer.transport.set_write_buffer_limits(high=self.write_high_water)
        client = Client(self, number, writer)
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
                        error_reply(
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
    async def _handle_line(self, client: Client, line: bytes) -> None:
        self.counters["requests"] += 1
        req_id: Any = None
        try:
            req = decode(line)
            req_id = req.get("id")
            cmd = validate(req)
            result = self._commands[cmd](client, req)
        except RequestError as exc:
            if exc.code in REJECT_CODES:
                self._count_reject(client, exc.code, exc.message)
            reply = error_reply(req_id, exc.code, exc.message, **exc.extra)
        except Exception as exc:
            self.counters["internal_errors"] += 1
            client.log.exception("control_internal_error")
            reply = error_reply(req_id, "internal", f"internal error: {exc}")
        else:
            reply = {"v": PROTOCOL_VERSION, "id": req_id, "ok": True, "result": result}
        await client.send(reply)

    def _count_reject(self, client: Client, code: str, message: str = "") -> None:
        self.counters[code] += 1
        client.rejects += 1
        if client.rejects == 1:  # once per connection: a garbage flood must not flood the log
            client.log.info("control_request_rejected", code=code, message=message)
