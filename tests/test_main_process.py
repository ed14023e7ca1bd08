"""orion-daemon as an OS process: JSON logs off a terminal, clean exit on SIGINT/SIGTERM."""

from __future__ import annotations

import json
import os
import queue
import signal
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

HW = Path(__file__).resolve().parents[1] / "hwconfig" / "orion7p.yaml"


_lines: dict[int, queue.Queue[str | None]] = {}
_readers: dict[int, threading.Thread] = {}


def _stderr_lines(proc: subprocess.Popen[str]) -> queue.Queue[str | None]:
    """Lines of the process's stderr, read by a thread (None at EOF).

    select() on the pipe cannot be combined with readline(): one read may
    take several lines into the file object's buffer and select() then waits
    on an empty pipe. A reader thread has no such blind spot.
    """
    if proc.pid not in _lines:
        assert proc.stderr is not None
        stream = proc.stderr
        lines: queue.Queue[str | None] = queue.Queue()

        def pump() -> None:
            for line in stream:
                lines.put(line)
            lines.put(None)

        reader = threading.Thread(target=pump, daemon=True)
        reader.start()
        _lines[proc.pid] = lines
        _readers[proc.pid] = reader
    return _lines[proc.pid]


def read_until(
    proc: subprocess.Popen[str], event: str, timeout: float = 90.0
) -> list[dict[str, object]]:
    """Read JSON log lines from stderr until one has ``event``; fail after ``timeout``."""
    lines = _stderr_lines(proc)
    seen: list[dict[str, object]] = []
    deadline = time.monotonic() + timeout
    while (left := deadline - time.monotonic()) > 0:
        try:
            line = lines.get(timeout=left)
        except queue.Empty:
            break
        if line is None:
            break
        rec = json.loads(line)
        seen.append(rec)
        if rec.get("event") == event:
            return seen
    raise AssertionError(f"no {event!r} log line within {timeout} s; saw {seen}")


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


def close(proc: subprocess.Popen[str]) -> None:
    if proc.poll() is None:
        proc.kill()
        proc.wait()
    reader = _readers.pop(proc.pid, None)
    if reader is not None:
        reader.join(timeout=10)  # reads to EOF now that the process is gone
        _lines.pop(proc.pid, None)
    assert proc.stdout is not None
    assert proc.stderr is not None
    proc.stdout.close()
    proc.stderr.close()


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
