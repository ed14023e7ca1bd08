"""Child processes in tests: their JSON log lines, read without blind spots."""

from __future__ import annotations

import json
import queue
import subprocess
import threading
import time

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
