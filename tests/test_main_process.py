"""orion-daemon as an OS process: JSON logs off a terminal, clean exit on SIGINT/SIGTERM."""

from __future__ import annotations

import json
import selectors
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

HW = Path(__file__).resolve().parents[1] / "hwconfig" / "orion7p.yaml"


def read_until(
    proc: subprocess.Popen[str], event: str, timeout: float = 30.0
) -> list[dict[str, object]]:
    """Read JSON log lines from stderr until one has ``event``; fail after ``timeout``."""
    assert proc.stderr is not None
    sel = selectors.DefaultSelector()
    sel.register(proc.stderr, selectors.EVENT_READ)
    seen: list[dict[str, object]] = []
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if not sel.select(timeout=deadline - time.monotonic()):
            break
        line = proc.stderr.readline()
        if not line:
            break
        rec = json.loads(line)
        seen.append(rec)
        if rec.get("event") == event:
            return seen
    raise AssertionError(f"no {event!r} log line within {timeout} s; saw {seen}")


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGINT])
def test_signal_stops_cleanly(sig: signal.Signals) -> None:
    proc = subprocess.Popen(
        [sys.executable, "-m", "orion_daemon.main", "--config", str(HW), "--virtual"],
        stdin=subprocess.DEVNULL,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        started = read_until(proc, "daemon_started")
        assert started[-1]["mode"] == "BYPASS"
        assert started[-1]["level"] == "info"
        proc.send_signal(sig)
        logs = read_until(proc, "daemon_stopped")
        assert any(r["event"] == "signal_received" and r["signal"] == sig.name for r in logs)
        assert proc.wait(timeout=30) == 0
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
        assert proc.stdout is not None
        assert proc.stderr is not None
        proc.stdout.close()
        proc.stderr.close()
