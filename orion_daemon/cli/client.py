"""A blocking client for the control socket (protocol v1, docs/control-protocol.md).

Every failure is a :class:`CliError` carrying the exit code orionctl ends with,
so the command line can report it in one line.
"""

from __future__ import annotations

import contextlib
import errno
import json
import socket
from collections.abc import Iterator
from pathlib import Path
from types import TracebackType
from typing import Any

from orion_daemon.control.protocol import PROTOCOL_VERSION

#: A reply longer than this is not something the daemon sends: stop reading.
MAX_REPLY_BYTES = 4 * 1024 * 1024

EXIT_OK = 0
EXIT_REFUSED = 1  # the daemon answered and said no (refused transition, bad value, ...)
EXIT_USAGE = 2  # bad command line (argparse)
EXIT_NOT_RUNNING = 3  # no socket, or nothing listening on it
EXIT_PERMISSION = 4  # the socket exists but this user may not connect
EXIT_PROTOCOL = 5  # no reply in time, connection lost, or a reply that is not protocol v1


class CliError(Exception):
    """Ends orionctl with ``orionctl: error: <message>`` and ``exit_code``."""

    exit_code = EXIT_REFUSED

    def __init__(self, message: str) -> None:
        super().__init__(message)
        self.message = message


class NotRunning(CliError):
    exit_code = EXIT_NOT_RUNNING


class PermissionDenied(CliError):
    exit_code = EXIT_PERMISSION


class ProtocolFailure(CliError):
    exit_code = EXIT_PROTOCOL


class RequestFailed(CliError):
    """The daemon replied ``ok: false``; ``code`` is the protocol's error code."""

    exit_code = EXIT_REFUSED

    def __init__(self, code: str, message: str) -> None:
        super().__init__(f"refused: {message}" if code == "refused" else message)
        self.code = code
        self.reason = message


class ControlClient:
    """One connection to the daemon; use as a context manager."""

    def __init__(self, path: Path, timeout: float) -> None:
        self.path = Path(path)
        self.timeout = timeout
        self._sock: socket.socket | None = None
        self._buf = bytearray()
        self._next_id = 1

    def __enter__(self) -> ControlClient:
        self.connect()
        return self

    def __exit__(
        self, t: type[BaseException] | None, e: BaseException | None, tb: TracebackType | None
    ) -> None:
        self.close()

    def connect(self) -> None:
        sock = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
        sock.settimeout(self.timeout)
        try:
            sock.connect(str(self.path))
        except OSError as exc:
            sock.close()
            raise self._connect_error(exc) from exc
        self._sock = sock

    def _connect_error(self, exc: OSError) -> CliError:
        if isinstance(exc, FileNotFoundError) or exc.errno == errno.ENOTDIR:
            return NotRunning(f"daemon not running (no socket at {self.path})")
        if isinstance(exc, ConnectionRefusedError):
            return NotRunning(f"daemon not running (nothing listening on {self.path})")
        if isinstance(exc, PermissionError):
            return PermissionDenied(
                f"permission denied on {self.path} (are you in the orion group?)"
            )
        if isinstance(exc, TimeoutError):
            return ProtocolFailure(f"timed out connecting to {self.path}")
        return ProtocolFailure(f"cannot connect to {self.path}: {exc.strerror}")

    def close(self) -> None:
        if self._sock is not None:
            self._sock.close()
            self._sock = None

    # ------------------------------------------------------------ requests
    def request(self, cmd: str, **fields: Any) -> dict[str, Any]:
        """Send one request and return its ``result``; RequestFailed if ``ok`` is false."""
        req_id = self.send(cmd, **fields)
        reply = self.read_message()
        return self._result(reply, req_id)

    def send(self, cmd: str, **fields: Any) -> int:
        if self._sock is None:
            self.connect()
        assert self._sock is not None
        req_id = self._next_id
        self._next_id += 1
        line = json.dumps({"v": PROTOCOL_VERSION, "id": req_id, "cmd": cmd, **fields})
        try:
            self._sock.sendall(line.encode() + b"\n")
        except TimeoutError:
            raise ProtocolFailure(f"timed out sending to {self.path}") from None
        except OSError as exc:
            # The daemon may have said why before closing (busy): report that.
            with contextlib.suppress(ProtocolFailure):
                self._result(self.read_message(), req_id)
            raise ProtocolFailure(f"connection to {self.path} lost: {exc.strerror}") from exc
        return req_id

    def telemetry(self, rate_hz: float) -> Iterator[dict[str, Any]]:
        """Start a telemetry stream and yield each event line (``seq``, ``result``)."""
        req_id = self.send("telemetry", rate_hz=rate_hz)
        self._result(self.read_message(), req_id)
        assert self._sock is not None
        # Lines come once a period: wait that long on top of the usual timeout.
        self._sock.settimeout(self.timeout + 1.0 / rate_hz)
        while True:
            msg = self.read_message()
            if msg.get("event") != "telemetry" or msg.get("id") != req_id:
                self._result(msg, req_id)  # an error line ends the stream
                raise ProtocolFailure(f"unexpected line in the telemetry stream: {msg}")
            yield msg

    def _result(self, reply: dict[str, Any], req_id: int) -> dict[str, Any]:
        if reply.get("ok") is False:
            # An error before any request was read (busy, too_large) carries id null.
            if reply.get("id") not in (req_id, None):
                raise ProtocolFailure(f"reply for request {reply.get('id')!r}, sent {req_id}")
            err = reply.get("error")
            if not isinstance(err, dict):
                raise ProtocolFailure(f"error reply without an error object: {reply}")
            raise RequestFailed(str(err.get("code")), str(err.get("message")))
        if reply.get("ok") is not True or reply.get("id") != req_id:
            raise ProtocolFailure(f"unexpected reply to request {req_id}: {reply}")
        result = reply.get("result")
        if not isinstance(result, dict):
            raise ProtocolFailure(f"reply without a result object: {reply}")
        return result

    # ------------------------------------------------------------ lines
    def read_message(self) -> dict[str, Any]:
        line = self._read_line()
        try:
            msg = json.loads(line)
        except (UnicodeDecodeError, json.JSONDecodeError):
            raise ProtocolFailure(f"not a protocol reply: {line[:80]!r}") from None
        if not isinstance(msg, dict) or msg.get("v") != PROTOCOL_VERSION:
            raise ProtocolFailure(f"not a protocol v{PROTOCOL_VERSION} reply: {line[:80]!r}")
        return msg

    def _read_line(self) -> bytes:
        assert self._sock is not None
        while True:
            end = self._buf.find(b"\n")
            if end >= 0:
                line = bytes(self._buf[:end])
                del self._buf[: end + 1]
                return line
            if len(self._buf) > MAX_REPLY_BYTES:
                raise ProtocolFailure(f"reply longer than {MAX_REPLY_BYTES} bytes")
            try:
                chunk = self._sock.recv(65536)
            except TimeoutError:
                raise ProtocolFailure(
                    f"no reply from the daemon within {self.timeout:g} s"
                ) from None
            except OSError as exc:
                raise ProtocolFailure(f"connection to {self.path} lost: {exc.strerror}") from None
            if not chunk:
                raise ProtocolFailure("the daemon closed the connection")
            self._buf += chunk
