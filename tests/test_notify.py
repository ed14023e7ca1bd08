"""sd_notify over a real Unix datagram socket, and the watchdog gate on fake time."""

from __future__ import annotations

import itertools
import os
import socket
import tempfile
import threading
import uuid
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
from hypothesis import given
from hypothesis import strategies as st

from orion_daemon.runtime.notify import SystemdNotifier, WatchdogGate


class Receiver:
    """The systemd side: a bound AF_UNIX datagram socket we read from."""

    def __init__(self, sock: socket.socket, env_value: str, path: Path | None) -> None:
        self.sock = sock
        self.env_value = env_value
        self.path = path

    def messages(self) -> list[bytes]:
        """Every datagram queued so far (sendto on AF_UNIX queues synchronously)."""
        out: list[bytes] = []
        while True:
            try:
                out.append(self.sock.recv(4096))
            except BlockingIOError:
                return out


class RecordingLog:
    """Stands in for a structlog logger; records warnings."""

    def __init__(self) -> None:
        self.warnings: list[tuple[str, dict[str, Any]]] = []

    def warning(self, event: str, **fields: Any) -> None:
        self.warnings.append((event, fields))


@pytest.fixture
def short_dir() -> Iterator[Path]:
    # sun_path holds 108 bytes; pytest's tmp_path can be longer than that.
    with tempfile.TemporaryDirectory(prefix="sdn-") as d:
        yield Path(d)


def _path_receiver(directory: Path) -> Receiver:
    path = directory / "notify.sock"
    sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    sock.bind(os.fspath(path))
    sock.setblocking(False)
    return Receiver(sock, os.fspath(path), path)


def _abstract_receiver() -> Receiver:
    name = f"orion-notify-test-{os.getpid()}-{uuid.uuid4().hex}"
    sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    sock.bind("\0" + name)
    sock.setblocking(False)
    return Receiver(sock, "@" + name, None)


@pytest.fixture(params=["path", "abstract"])
def receiver(request: pytest.FixtureRequest, short_dir: Path) -> Iterator[Receiver]:
    r = _path_receiver(short_dir) if request.param == "path" else _abstract_receiver()
    yield r
    r.sock.close()


def _env(r: Receiver, **extra: str) -> dict[str, str]:
    return {"NOTIFY_SOCKET": r.env_value, **extra}


# -- the protocol --------------------------------------------------------------


def test_messages_arrive_in_order(receiver: Receiver) -> None:
    with SystemdNotifier(_env(receiver)) as n:
        assert n.enabled
        assert n.ready(status="buses open")
        assert n.status("compensating")
        assert n.watchdog()
        assert n.reloading()
        assert n.stopping(status="holding position")
        assert n.sent == 5
        assert n.failures == 0
    assert receiver.messages() == [
        b"READY=1\nSTATUS=buses open",
        b"STATUS=compensating",
        b"WATCHDOG=1",
        b"RELOADING=1",
        b"STOPPING=1\nSTATUS=holding position",
    ]


def test_a_newline_in_a_status_cannot_inject_an_assignment(receiver: Receiver) -> None:
    n = SystemdNotifier(_env(receiver))
    assert n.status("bus arm down\nREADY=1")
    n.close()
    assert receiver.messages() == [b"STATUS=bus arm down READY=1"]


def test_status_text_is_sent_as_utf8(receiver: Receiver) -> None:
    n = SystemdNotifier(_env(receiver))
    n.status("tool 12 mm from target, 0.17 rad/s²")
    n.close()
    assert receiver.messages() == ["STATUS=tool 12 mm from target, 0.17 rad/s²".encode()]


def test_without_notify_socket_everything_is_a_no_op() -> None:
    n = SystemdNotifier({})
    assert not n.enabled
    assert not n.ready()
    assert not n.status("x")
    assert not n.watchdog()
    assert not n.stopping()
    assert n.sent == 0
    assert n.failures == 0
    assert n.watchdog_interval() is None
    gate = WatchdogGate(n, 2.0)
    assert not gate.enabled
    assert not gate.kick(0.0)


@pytest.mark.parametrize("value", ["vsock:2:1234", "relative/notify.sock", "@"])
def test_an_unusable_address_disables_and_warns_once(value: str) -> None:
    log = RecordingLog()
    n = SystemdNotifier({"NOTIFY_SOCKET": value}, log=log)
    assert not n.enabled
    assert not n.ready()
    assert [w[0] for w in log.warnings] == ["notify_socket_unsupported"]


def test_reads_the_process_environment_by_default(
    receiver: Receiver, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setenv("NOTIFY_SOCKET", receiver.env_value)
    monkeypatch.setenv("WATCHDOG_USEC", "2000000")
    monkeypatch.setenv("WATCHDOG_PID", str(os.getpid()))
    n = SystemdNotifier()
    assert n.ready()
    assert n.watchdog_interval() == 2.0
    n.close()
    assert receiver.messages() == [b"READY=1"]


# -- failures never reach the caller --------------------------------------------


def test_send_failure_after_socket_removed_does_not_raise(short_dir: Path) -> None:
    r = _path_receiver(short_dir)
    log = RecordingLog()
    n = SystemdNotifier(_env(r), log=log)
    assert n.ready()
    r.sock.close()
    assert r.path is not None
    r.path.unlink()
    assert not n.status("after the socket went away")
    assert not n.watchdog()
    assert not n.stopping()
    assert n.failures == 3
    assert n.sent == 1
    # Logged once, counted every time.
    assert [w[0] for w in log.warnings] == ["notify_send_failed"]
    assert log.warnings[0][1]["notify_socket"] == r.env_value
    n.close()


def test_an_address_too_long_for_sun_path_is_a_counted_failure() -> None:
    n = SystemdNotifier({"NOTIFY_SOCKET": "/" + "x" * 200}, log=RecordingLog())
    assert n.enabled
    assert not n.ready()
    assert n.failures == 1


def test_a_full_socket_buffer_fails_the_send_instead_of_blocking(short_dir: Path) -> None:
    r = _path_receiver(short_dir)
    n = SystemdNotifier(_env(r), log=RecordingLog())
    # Nobody reads: the queue fills (net.unix.max_dgram_qlen or the buffers).
    # A blocking send would hang here; a non-blocking one reports False.
    results = [n.status(f"message {i}") for i in range(20_000)]
    assert False in results
    first_failure = results.index(False)
    assert all(results[:first_failure])
    assert n.failures == results.count(False)
    assert len(r.messages()) == results.count(True)
    n.close()
    r.sock.close()


# -- watchdog interval (sd_watchdog_enabled(3)) ------------------------------------


@pytest.mark.parametrize(
    ("env", "expected"),
    [
        ({"WATCHDOG_USEC": "2000000"}, 2.0),
        ({"WATCHDOG_USEC": "2000000", "WATCHDOG_PID": "4242"}, 2.0),
        ({"WATCHDOG_USEC": "500000", "WATCHDOG_PID": "4242"}, 0.5),
        ({"WATCHDOG_USEC": "2000000", "WATCHDOG_PID": "4243"}, None),
        ({"WATCHDOG_USEC": "2000000", "WATCHDOG_PID": "me"}, None),
        ({"WATCHDOG_USEC": "0"}, None),
        ({"WATCHDOG_USEC": "-1"}, None),
        ({"WATCHDOG_USEC": "2s"}, None),
        ({"WATCHDOG_PID": "4242"}, None),
        ({}, None),
    ],
)
def test_watchdog_interval(env: dict[str, str], expected: float | None) -> None:
    n = SystemdNotifier({"NOTIFY_SOCKET": "@unused", **env}, pid=4242, log=RecordingLog())
    assert n.watchdog_interval() == expected


def test_watchdog_pid_mismatch_disables_the_gate(receiver: Receiver) -> None:
    # WATCHDOG_* inherited by a process they were not meant for.
    n = SystemdNotifier(_env(receiver, WATCHDOG_USEC="2000000", WATCHDOG_PID="1"), pid=4242)
    gate = WatchdogGate(n)
    assert gate.interval is None
    assert not gate.enabled
    assert not any(gate.kick(k * 0.01) for k in range(500))
    n.close()
    assert receiver.messages() == []


# -- the watchdog gate ---------------------------------------------------------------


def test_gate_takes_the_interval_from_the_environment(receiver: Receiver) -> None:
    n = SystemdNotifier(_env(receiver, WATCHDOG_USEC="2000000", WATCHDOG_PID="4242"), pid=4242)
    gate = WatchdogGate(n)
    assert gate.enabled
    assert gate.interval == 2.0
    assert gate.period == 1.0
    n.close()


def test_pings_are_rate_limited_to_half_the_interval(receiver: Receiver) -> None:
    n = SystemdNotifier(_env(receiver, WATCHDOG_USEC="2000000"))
    gate = WatchdogGate(n)
    tick = 0.01  # a 100 Hz command task
    ping_times = [k * tick for k in range(1001) if gate.kick(k * tick)]
    n.close()
    # 10 s of ticks at a 1 s period: one ping per period plus the first.
    assert len(ping_times) == 11
    assert ping_times[0] == 0.0
    gaps = [b - a for a, b in itertools.pairwise(ping_times)]
    assert all(1.0 - 1e-9 <= g < 1.0 + tick for g in gaps)
    assert receiver.messages() == [b"WATCHDOG=1"] * 11
    assert gate.pings == 11


def test_a_stalled_caller_sends_no_pings(receiver: Receiver) -> None:
    n = SystemdNotifier(_env(receiver, WATCHDOG_USEC="2000000"))
    gate = WatchdogGate(n)
    threads_before = threading.active_count()
    for k in range(51):  # 0.5 s of healthy loop
        gate.kick(k * 0.01)
    assert receiver.messages() == [b"WATCHDOG=1"]
    # The loop now stalls: nothing calls kick(). Nothing in the module pings on
    # its behalf (no thread, no timer), so nothing more reaches systemd.
    assert threading.active_count() == threads_before
    assert receiver.messages() == []
    # When the loop comes back (systemd may already have killed it) it pings
    # once, not once per missed period.
    assert gate.kick(10.0)
    assert not gate.kick(10.01)
    n.close()
    assert receiver.messages() == [b"WATCHDOG=1"]


def test_a_clock_going_backwards_restarts_the_schedule(receiver: Receiver) -> None:
    n = SystemdNotifier(_env(receiver))
    gate = WatchdogGate(n, 2.0)
    assert gate.kick(100.0)
    assert not gate.kick(100.5)
    assert gate.kick(0.0)
    assert not gate.kick(0.5)
    n.close()


def test_a_failing_socket_is_not_retried_every_tick(short_dir: Path) -> None:
    r = _path_receiver(short_dir)
    n = SystemdNotifier(_env(r), log=RecordingLog())
    gate = WatchdogGate(n, 2.0)
    r.sock.close()
    assert r.path is not None
    r.path.unlink()
    for k in range(300):  # 3 s at 100 Hz
        assert not gate.kick(k * 0.01)
    assert gate.pings == 3
    assert n.failures == 3


@pytest.mark.parametrize("fraction", [0.0, -0.1, 0.6])
def test_gate_rejects_a_fraction_that_could_miss_the_deadline(fraction: float) -> None:
    with pytest.raises(ValueError, match="fraction"):
        WatchdogGate(SystemdNotifier({}), 2.0, fraction=fraction)


def test_gate_rejects_a_non_positive_interval() -> None:
    with pytest.raises(ValueError, match="interval"):
        WatchdogGate(SystemdNotifier({}), 0.0)


class _CountingNotifier(SystemdNotifier):
    """Enabled without a socket; records when watchdog() was called."""

    def __init__(self) -> None:
        super().__init__({"NOTIFY_SOCKET": "@counting"})
        self.calls = 0

    def watchdog(self) -> bool:
        self.calls += 1
        return True


@given(
    interval=st.floats(min_value=0.05, max_value=30.0),
    steps=st.lists(st.floats(min_value=0.0, max_value=5.0), min_size=1, max_size=200),
)
def test_gate_invariants_on_any_increasing_kick_times(interval: float, steps: list[float]) -> None:
    n = _CountingNotifier()
    gate = WatchdogGate(n, interval)
    now = 0.0
    last_ping: float | None = None
    for step in steps:
        now += step
        pinged = gate.kick(now)
        if pinged:
            # Never more often than half the interval...
            assert last_ping is None or now - last_ping >= interval / 2
            last_ping = now
        else:
            # ...and never skipped when one is due.
            assert last_ping is not None
            assert now - last_ping < interval / 2
    assert n.calls == gate.pings
