"""orion-daemon as an OS process: JSON logs off a terminal, clean exit on SIGINT/SIGTERM."""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest

from tests.procs import close, read_until

HW = Path(__file__).resolve().parents[1] / "hwconfig" / "orion7p.yaml"


def start_daemon(
    tmp_path: Path, env: dict[str, str] | None = None, *extra: str
) -> subprocess.Popen[str]:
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
            *extra,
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


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGINT])
def test_stderr_is_empty_after_a_clean_exit(sig: signal.Signals, tmp_path: Path) -> None:
    """Nothing but the log on stderr: at level warning a clean run logs nothing at all
    (no nanobind leak report of frozen ruckig objects, no traceback)."""
    proc = start_daemon(tmp_path, None, "--log-level", "warning")
    try:
        sock = tmp_path / "control.sock"
        deadline = time.monotonic() + 90
        while not sock.exists():  # signal handlers are installed before the socket
            assert proc.poll() is None, proc.communicate()
            assert time.monotonic() < deadline, "the control socket never appeared"
            time.sleep(0.05)
        proc.send_signal(sig)
        out, err = proc.communicate(timeout=30)
        assert proc.returncode == 0
        assert err == ""
        assert out == ""
    finally:
        close(proc)
