"""The systemd watchdog is fed by the command-output task only: a stall stops the pings."""

from __future__ import annotations

import asyncio
import socket
from pathlib import Path

from orion_daemon.core.records import StatusRecord
from orion_daemon.runtime.notify import SystemdNotifier
from tests.harness import Harness, load_test_config


def drain(sock: socket.socket) -> list[str]:
    out: list[str] = []
    while True:
        try:
            out.extend(sock.recv(4096).decode().splitlines())
        except BlockingIOError:
            return out


async def test_stalled_output_task_stops_watchdog_pings(
    channel_prefix: str, tmp_path: Path
) -> None:
    path = tmp_path / "notify.sock"
    sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    sock.bind(str(path))
    sock.setblocking(False)
    try:
        env = {"NOTIFY_SOCKET": str(path), "WATCHDOG_USEC": "1000000"}
        notifier = SystemdNotifier(env)
        async with Harness(load_test_config(), channel_prefix, notifier=notifier) as h:
            assert drain(sock)[0] == "READY=1"
            await h.advance(5.0)
            pings = drain(sock).count("WATCHDOG=1")
            # Every half interval (0.5 s) while the loop runs: 10 in 5 s, give or take one.
            assert 9 <= pings <= 11
            command = next(t for t in asyncio.all_tasks() if t.get_name() == "command")
            command.cancel()  # the control loop stops; the process and heartbeat live on
            await h.advance(5.0)
            assert drain(sock).count("WATCHDOG=1") == 0
            beats = [r for r in h.peer.decode_all("arm") if isinstance(r, StatusRecord)]
            assert len(beats) >= 90, "the heartbeat must go on: only the watchdog notices"
            h.stop.set()
            await h.clock.settle()
        assert "STOPPING=1" in drain(sock)
    finally:
        sock.close()
