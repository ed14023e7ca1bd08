"""orion-daemon as an OS process: JSON logs off a terminal, clean exit on SIGINT/SIGTERM."""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
from pathlib import Path

import pytest

from tests.procs import close, read_until

HW = Path(__file__).resolve().parents[1] / "hwconfig" / "orion7p.yaml"


def start_daemon(tmp_path: Path, env: dict[str, str] | None = None) -> subprocess.Popen[str]:
    return subprocess.Popen(
        [
            sys.executable,
            "-m",
            "orion_daemon.main",
            "--config",
            str(HW),
            "--virtual",
            "--socket",
            str(tmp_path / "control.sock"),
        ],
        stdin=subprocess.DEVNULL,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env=None if env is None else {**os.environ, **env},
    )


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGINT])
def test_signal_stops_cleanly(sig: signal.Signals, tmp_path: Path) -> None:
    proc = start_daemon(tmp_path)
    try:
        started = read_until(proc, "daemon_started")
        assert started[-1]["mode"] == "BYPASS"
        assert started[-1]["level"] == "info"
        proc.send_signal(sig)
        logs = read_until(proc, "daemon_stopped")
        assert any(r["event"] == "signal_received" and r["signal"] == sig.name for r in logs)
        assert proc.wait(timeout=30) == 0
    finally:
        close(proc)


def test_notify_messages_arrive_in_order(tmp_path: Path) -> None:
    """READY only once running, WATCHDOG from the command task, STOPPING on SIGTERM."""
    path = tmp_path / "notify.sock"
    sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    sock.bind(str(path))
    sock.settimeout(90)
    proc = start_daemon(tmp_path, {"NOTIFY_SOCKET": str(path), "WATCHDOG_USEC": "400000"})
    try:
        messages: list[str] = []

        def receive_until(key: str) -> None:
            while not any(m.startswith(key) for m in messages):
                messages.extend(sock.recv(4096).decode().splitlines())

        receive_until("READY=1")
        assert (tmp_path / "control.sock").exists(), "READY before the control socket was up"
        receive_until("WATCHDOG=1")
        proc.send_signal(signal.SIGTERM)
        receive_until("STOPPING=1")
        assert proc.wait(timeout=30) == 0
        keys = [m.split("=", 1)[0] for m in messages]
        assert keys.index("READY") < keys.index("WATCHDOG") < keys.index("STOPPING")
        assert "STATUS=mode bypass" in messages
    finally:
        close(proc)
        sock.close()
