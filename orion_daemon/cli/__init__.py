"""``orionctl``: the operator's command line for a running orion-daemon.

One module per subcommand (``status``, ``mode``, ``watch``, ``param``,
``reset``, ``relatch``, ``record``), each with ``add_subparser(subparsers)``
setting a ``func(args, ctx) -> exit code``; :mod:`orion_daemon.cli.main`
discovers them. The socket commands import only the standard library, so they
start quickly and run on a machine without the daemon's numerical stack;
``record`` opens the CAN buses itself and imports the daemon's edge when run.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import TextIO

from orion_daemon.cli.client import (
    EXIT_NOT_RUNNING,
    EXIT_OK,
    EXIT_PERMISSION,
    EXIT_PROTOCOL,
    EXIT_REFUSED,
    EXIT_USAGE,
    CliError,
    ControlClient,
    NotRunning,
    PermissionDenied,
    ProtocolFailure,
    RequestFailed,
)

__all__ = [
    "DEFAULT_SOCKET",
    "EXIT_NOT_RUNNING",
    "EXIT_OK",
    "EXIT_PERMISSION",
    "EXIT_PROTOCOL",
    "EXIT_REFUSED",
    "EXIT_USAGE",
    "CliError",
    "Context",
    "ControlClient",
    "NotRunning",
    "PermissionDenied",
    "ProtocolFailure",
    "RequestFailed",
    "default_socket",
]

#: Where the daemon listens (ControlConfig.socket's default; a test checks they agree).
DEFAULT_SOCKET = Path("/run/orion-daemon/control.sock")
SOCKET_ENV = "ORION_SOCKET"
DEFAULT_TIMEOUT_S = 5.0


def default_socket() -> Path:
    return Path(os.environ.get(SOCKET_ENV) or DEFAULT_SOCKET)


class Context:
    """What every subcommand gets: where to connect and where to print.

    A plain class, not a dataclass: every ``orionctl`` call would pay for
    importing ``dataclasses`` (and ``inspect``; see ``SUBCOMMANDS``).
    """

    __slots__ = ("debug", "err", "out", "socket", "timeout")

    def __init__(
        self, socket: Path, timeout: float, out: TextIO, err: TextIO, debug: bool = False
    ) -> None:
        self.socket = socket
        self.timeout = timeout
        self.out = out
        self.err = err
        self.debug = debug

    def client(self) -> ControlClient:
        return ControlClient(self.socket, self.timeout)

    def print(self, *lines: str) -> None:
        for line in lines:
            self.out.write(line + "\n")
        self.out.flush()
