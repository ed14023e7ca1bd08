"""The sd_notify protocol, spoken directly: readiness, status and watchdog for systemd.

systemd (``Type=notify``) passes ``NOTIFY_SOCKET``, the address of a Unix datagram
socket; the service sends newline-separated ``KEY=VALUE`` assignments to it
(sd_notify(3)). With ``WatchdogSec=`` it also passes ``WATCHDOG_USEC`` and
``WATCHDOG_PID`` and expects ``WATCHDOG=1`` more often than that
(sd_watchdog_enabled(3)). The protocol is one ``sendto()``, so it is written here
rather than pulling in a binding.

Two rules shape this module:

* **Notifying never hurts the daemon.** Every send is non-blocking and every
  failure is caught, counted and logged once; a broken notify socket must not
  stop an arm's control loop. Without ``NOTIFY_SOCKET`` (a terminal, a test)
  every call is a cheap no-op.
* **Only the control loop feeds the watchdog.** :class:`WatchdogGate` sends
  ``WATCHDOG=1`` only from :meth:`WatchdogGate.kick`, which the command-output
  task calls every tick with its clock's ``now``; it rate-limits the pings to
  half the watchdog interval. When the loop stalls, the pings stop and systemd
  kills and restarts the service: no timer or thread pings on the loop's behalf.

No asyncio and no CAN here: the daemon decides when it is ready (buses open,
config loaded) and calls :meth:`SystemdNotifier.ready`.
"""

from __future__ import annotations

import contextlib
import os
import socket
from collections.abc import Mapping
from types import TracebackType
from typing import Any

import structlog

__all__ = ["SystemdNotifier", "WatchdogGate"]


def _socket_address(value: str) -> str | None:
    """``NOTIFY_SOCKET`` → a Python AF_UNIX address; None if it is not one.

    A leading ``@`` names a Linux abstract socket (a leading NUL byte on the wire).
    """
    if value.startswith("@") and len(value) > 1:
        return "\0" + value[1:]
    if value.startswith("/"):
        return value
    return None


def _one_line(text: str) -> str:
    """A newline inside a value would start a new assignment: fold it to a space."""
    return " ".join(text.splitlines())


class SystemdNotifier:
    """Sends sd_notify messages to the socket named by ``NOTIFY_SOCKET``.

    ``environ`` and ``pid`` default to the process's own (``os.environ``,
    ``os.getpid()``); tests pass their own. Every method returns True when the
    message was handed to the kernel and False otherwise (disabled or failed);
    none raises.

    Named ``SystemdNotifier`` so it is never confused with ``can.Notifier``.
    """

    def __init__(
        self,
        environ: Mapping[str, str] | None = None,
        *,
        pid: int | None = None,
        log: Any = None,
    ) -> None:
        env = os.environ if environ is None else environ
        self._pid = os.getpid() if pid is None else pid
        self._log = log if log is not None else structlog.get_logger("orion.notify")
        self._raw_socket = env.get("NOTIFY_SOCKET", "")
        self._address = _socket_address(self._raw_socket) if self._raw_socket else None
        self._watchdog_usec = env.get("WATCHDOG_USEC")
        self._watchdog_pid = env.get("WATCHDOG_PID")
        self._sock: socket.socket | None = None
        self._failures = 0
        self._sent = 0
        self._warned: set[str] = set()
        if self._raw_socket and self._address is None:
            self._warn_once("notify_socket_unsupported", notify_socket=self._raw_socket)

    # -- state ---------------------------------------------------------------

    @property
    def enabled(self) -> bool:
        """True when systemd gave us a socket address we can use."""
        return self._address is not None

    @property
    def failures(self) -> int:
        """How many sends failed (each is counted; only the first is logged)."""
        return self._failures

    @property
    def sent(self) -> int:
        """How many messages were handed to the kernel."""
        return self._sent

    def watchdog_interval(self) -> float | None:
        """The watchdog interval in seconds, or None when no watchdog is asked of us.

        As sd_watchdog_enabled(3): ``WATCHDOG_USEC`` must be a positive integer,
        and when ``WATCHDOG_PID`` is set it must be our PID (the variables may have
        been inherited by a process they were not meant for).
        """
        if self._watchdog_usec is None:
            return None
        try:
            usec = int(self._watchdog_usec)
        except ValueError:
            self._warn_once("watchdog_usec_invalid", value=self._watchdog_usec)
            return None
        if usec <= 0:
            self._warn_once("watchdog_usec_invalid", value=self._watchdog_usec)
            return None
        if self._watchdog_pid is not None:
            try:
                wpid = int(self._watchdog_pid)
            except ValueError:
                self._warn_once("watchdog_pid_invalid", value=self._watchdog_pid)
                return None
            if wpid != self._pid:
                return None
        return usec / 1_000_000

    # -- messages ------------------------------------------------------------

    def ready(self, status: str | None = None) -> bool:
        """``READY=1``: start-up is complete (send only once buses and config are up)."""
        return self.notify("READY=1", *self._status_field(status))

    def status(self, text: str) -> bool:
        """``STATUS=…``: one line shown by ``systemctl status``."""
        return self.notify(*self._status_field(text))

    def watchdog(self) -> bool:
        """``WATCHDOG=1``. Prefer :class:`WatchdogGate`, which rate-limits it."""
        return self.notify("WATCHDOG=1")

    def stopping(self, status: str | None = None) -> bool:
        """``STOPPING=1``: shutdown has begun (the arm holds its last command)."""
        return self.notify("STOPPING=1", *self._status_field(status))

    def reloading(self, status: str | None = None) -> bool:
        """``RELOADING=1``: configuration is being reloaded; send ``ready()`` after."""
        return self.notify("RELOADING=1", *self._status_field(status))

    def notify(self, *assignments: str) -> bool:
        """Send ``KEY=VALUE`` assignments as one datagram. Never raises."""
        if self._address is None or not assignments:
            return False
        payload = "\n".join(_one_line(a) for a in assignments).encode("utf-8", "replace")
        try:
            sock = self._socket()
            sock.sendto(payload, self._address)
        except (OSError, ValueError) as exc:
            self._failures += 1
            self._warn_once(
                "notify_send_failed",
                notify_socket=self._raw_socket,
                error=str(exc),
                note="later failures are counted, not logged",
            )
            return False
        self._sent += 1
        return True

    def close(self) -> None:
        """Close the sending socket (a later send opens a new one)."""
        if self._sock is not None:
            self._sock.close()
            self._sock = None

    def __enter__(self) -> SystemdNotifier:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close()

    # -- internals -----------------------------------------------------------

    @staticmethod
    def _status_field(text: str | None) -> tuple[str, ...]:
        return () if text is None else (f"STATUS={text}",)

    def _socket(self) -> socket.socket:
        if self._sock is None:
            # Non-blocking: a full socket buffer is a failed send, never a stall.
            self._sock = socket.socket(
                socket.AF_UNIX, socket.SOCK_DGRAM | socket.SOCK_CLOEXEC | socket.SOCK_NONBLOCK
            )
        return self._sock

    def _warn_once(self, event: str, **fields: Any) -> None:
        # Once per kind of problem: a failing socket fails on every tick.
        if event in self._warned:
            return
        self._warned.add(event)
        # Logging must not break the caller either.
        with contextlib.suppress(Exception):
            self._log.warning(event, **fields)


class WatchdogGate:
    """Feeds the systemd watchdog from the control loop, and only from there.

    The command-output task calls :meth:`kick` with its clock's ``now()`` every
    tick. A ping goes out on the first kick and then whenever at least
    ``fraction × interval`` (default half the interval) has passed since the last
    one, so with a tick of ``T`` the gap between pings is below
    ``interval/2 + T``: well inside the interval while the loop runs, and no ping
    at all once it stops calling.

    ``interval`` defaults to ``notifier.watchdog_interval()``; with no watchdog
    (or no notify socket) the gate is disabled and :meth:`kick` is a no-op.
    """

    def __init__(
        self,
        notifier: SystemdNotifier,
        interval: float | None = None,
        *,
        fraction: float = 0.5,
    ) -> None:
        if not 0.0 < fraction <= 0.5:
            raise ValueError(f"fraction: got {fraction!r}, expected 0 < fraction <= 0.5")
        if interval is not None and interval <= 0.0:
            raise ValueError(f"interval: got {interval!r}, expected a positive number of seconds")
        self._notifier = notifier
        self._interval = notifier.watchdog_interval() if interval is None else interval
        self._period = None if self._interval is None else self._interval * fraction
        self._last: float | None = None
        self._pings = 0

    @property
    def enabled(self) -> bool:
        """True when kicks will produce pings."""
        return self._period is not None and self._notifier.enabled

    @property
    def interval(self) -> float | None:
        """systemd's watchdog interval in seconds (None: no watchdog)."""
        return self._interval

    @property
    def period(self) -> float | None:
        """Least time between two pings."""
        return self._period

    @property
    def pings(self) -> int:
        """Pings attempted so far (sent or failed)."""
        return self._pings

    def kick(self, now: float) -> bool:
        """The control loop is alive at ``now``; ping if one is due. True if a ping was sent."""
        if self._period is None or not self._notifier.enabled:
            return False
        last = self._last
        # A clock that went backwards (a new virtual clock) restarts the schedule.
        if last is not None and last <= now < last + self._period:
            return False
        # Counted as a ping even if the send fails: a dead socket is not retried
        # every tick, and its failures are counted by the notifier.
        self._last = now
        self._pings += 1
        return self._notifier.watchdog()
