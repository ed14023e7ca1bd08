"""The control socket against an in-process daemon on the virtual bus and clock.

The socket is real (a Unix socket in a temporary directory); the daemon's
time is virtual, so telemetry and the control tasks advance only when a test
advances the clock, while socket I/O is served by the event loop meanwhile.
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import os
import shutil
import socket
import stat
import tempfile
from collections.abc import AsyncIterator, Callable, Iterator
from pathlib import Path
from typing import Any

import pytest

from orion_daemon.config.model import ControlConfig
from orion_daemon.config.tunables import TunableSpec
from orion_daemon.control.protocol import PROTOCOL_VERSION, encode_line
from orion_daemon.control.server import ControlServer, ControlSocketError
from orion_daemon.core.modes import Mode
from orion_daemon.core.records import CommandHalf
from orion_daemon.runtime.params import Tunable
from tests.harness import Harness, load_test_config


@pytest.fixture
def sock_path() -> Iterator[Path]:
    # Not tmp_path: a Unix socket address is limited to 107 bytes.
    d = Path(tempfile.mkdtemp(prefix="orion-ctl-", dir="/tmp"))
    yield d / "control.sock"
    shutil.rmtree(d, ignore_errors=True)


@contextlib.asynccontextmanager
async def serving(
    h: Harness, path: Path, *, cfg: dict[str, Any] | None = None, **kw: Any
) -> AsyncIterator[ControlServer]:
    server = ControlServer(h.daemon, ControlConfig(socket=path, **(cfg or {})), h.clock, **kw)
    await server.start()
    task = asyncio.create_task(server.serve())
    try:
        yield server
    finally:
        task.cancel()
        with contextlib.suppress(asyncio.CancelledError):
            await task


class Conn:
    """A test client speaking the protocol over asyncio streams."""

    def __init__(self, reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
        self.reader = reader
        self.writer = writer
        self.next_id = 1

    @classmethod
    async def open(cls, path: Path) -> Conn:
        reader, writer = await asyncio.open_unix_connection(str(path), limit=1 << 20)
        return cls(reader, writer)

    async def send_raw(self, data: bytes) -> None:
        self.writer.write(data)
        await self.writer.drain()

    async def send(self, cmd: str, **fields: Any) -> int:
        req_id = self.next_id
        self.next_id += 1
        await self.send_raw(encode_line({"v": 1, "id": req_id, "cmd": cmd, **fields}))
        return req_id

    async def read(self) -> dict[str, Any]:
        line = await asyncio.wait_for(self.reader.readline(), 10)
        assert line.endswith(b"\n"), f"connection ended: {line!r}"
        msg: dict[str, Any] = json.loads(line)
        assert msg["v"] == PROTOCOL_VERSION
        return msg

    async def request(self, cmd: str, **fields: Any) -> dict[str, Any]:
        req_id = await self.send(cmd, **fields)
        reply = await self.read()
        assert reply["id"] == req_id
        return reply

    async def result(self, cmd: str, **fields: Any) -> dict[str, Any]:
        reply = await self.request(cmd, **fields)
        assert reply["ok"] is True, reply
        result: dict[str, Any] = reply["result"]
        return result

    async def error(self, cmd: str, **fields: Any) -> dict[str, Any]:
        reply = await self.request(cmd, **fields)
        assert reply["ok"] is False, reply
        err: dict[str, Any] = reply["error"]
        return err

    async def at_eof(self) -> bool:
        try:
            data = await asyncio.wait_for(self.reader.read(), 10)
        except ConnectionResetError:
            return True
        return data == b""

    async def close(self) -> None:
        self.writer.close()
        with contextlib.suppress(ConnectionError):
            await self.writer.wait_closed()


async def until(cond: Callable[[], bool], what: str) -> None:
    """Let the loop run (socket I/O included) until ``cond()`` holds."""
    for _ in range(100_000):
        if cond():
            return
        await asyncio.sleep(0)
    raise AssertionError(f"never happened: {what}")


def ticks_between(t0: float, t1: float, period: float) -> int:
    """Deadlines of a periodic task started at 0 (k * period) in ``(t0, t1]``."""
    return sum(1 for k in range(1, int(t1 / period) + 2) if t0 < k * period <= t1)


def mode_of(h: Harness) -> Mode:
    return h.daemon.mode


def give_position(h: Harness) -> None:
    """Feedback frames, so the daemon knows where the arm is, and the deadman pressed
    (MASTER_AUX), so hold may be requested (docs/can-frames.md, the deadman)."""
    h.peer.send("arm", "feedback_a", [0.1, 0.8, -0.9])
    h.peer.send("arm", "feedback_b", [0.0, 0.4, 0.0])
    h.peer.send("arm", "feedback_aux", [0.02, 0.0])
    h.peer.send("arm", "master_aux", [0.02, 0.0, 1.0])


def probe_tunable(store: dict[str, float]) -> Tunable:
    spec = TunableSpec("probe_gain", "test", "v", "a test probe", low=0.0, high=1.0)
    return Tunable(spec, get=lambda: store["v"], apply=lambda v: store.__setitem__("v", v))


# ---------------------------------------------------------------- socket file
@pytest.mark.parametrize("mode", [0o660, 0o600])
async def test_socket_has_configured_mode_and_is_removed_on_exit(
    channel_prefix: str, sock_path: Path, mode: int
) -> None:
    umask_before = os.umask(0o022)
    os.umask(umask_before)
    async with Harness(load_test_config(), channel_prefix) as h:
        async with serving(h, sock_path, cfg={"socket_mode": mode}) as server:
            st = os.stat(sock_path)
            assert stat.S_ISSOCK(st.st_mode)
            assert stat.S_IMODE(st.st_mode) == mode
            assert all(s.family == socket.AF_UNIX for s in server._server.sockets)  # type: ignore[union-attr]
            conn = await Conn.open(sock_path)
            assert (await conn.result("hello"))["protocol"] == 1
        # Closing the server ends live connections and removes the file.
        assert await conn.at_eof()
        await conn.close()
        assert not exists(sock_path)
    umask_after = os.umask(0o022)
    os.umask(umask_after)
    assert umask_after == umask_before


async def test_stale_socket_file_is_replaced(channel_prefix: str, sock_path: Path) -> None:
    leftover = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
    leftover.bind(str(sock_path))
    leftover.close()  # bound, never unlinked: what a killed daemon leaves
    os.chmod(sock_path, 0o777)
    async with Harness(load_test_config(), channel_prefix) as h, serving(h, sock_path):
        # A new socket (the inode number may be reused, the mode is ours).
        assert stat.S_IMODE(os.stat(sock_path).st_mode) == 0o660
        conn = await Conn.open(sock_path)
        assert (await conn.result("status"))["mode"] == "bypass"
        await conn.close()


async def test_socket_in_use_by_another_listener_is_refused(
    channel_prefix: str, sock_path: Path
) -> None:
    other = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
    other.bind(str(sock_path))
    other.listen()
    try:
        async with Harness(load_test_config(), channel_prefix) as h:
            server = ControlServer(h.daemon, ControlConfig(socket=sock_path), h.clock)
            with pytest.raises(ControlSocketError, match="another process is listening"):
                await server.start()
        assert stat.S_ISSOCK(os.stat(sock_path).st_mode)  # left alone
    finally:
        other.close()


def exists(path: Path) -> bool:
    return os.path.lexists(path)


def make_obstacle(path: Path, kind: str) -> None:
    if kind == "file":
        path.write_text("operator notes\n")
    else:
        path.mkdir()


def obstacle_intact(path: Path, kind: str) -> bool:
    if kind == "file":
        return path.read_text() == "operator notes\n"
    return path.is_dir()


@pytest.mark.parametrize("kind", ["file", "directory"])
async def test_non_socket_at_the_path_is_refused_and_kept(
    channel_prefix: str, sock_path: Path, kind: str
) -> None:
    make_obstacle(sock_path, kind)
    async with Harness(load_test_config(), channel_prefix) as h:
        server = ControlServer(h.daemon, ControlConfig(socket=sock_path), h.clock)
        with pytest.raises(ControlSocketError, match="is not a socket; refusing to remove it"):
            await server.start()
        assert not server.serving
    assert obstacle_intact(sock_path, kind)


async def test_overlong_socket_path_is_a_clear_error(channel_prefix: str) -> None:
    path = Path("/tmp") / ("x" * 120) / "control.sock"
    async with Harness(load_test_config(), channel_prefix) as h:
        server = ControlServer(h.daemon, ControlConfig(socket=path), h.clock)
        with pytest.raises(ControlSocketError, match="at most 107 bytes"):
            await server.start()


# ---------------------------------------------------------------- commands
async def test_hello_and_status(channel_prefix: str, sock_path: Path) -> None:
    from orion_daemon import __version__

    async with Harness(load_test_config(), channel_prefix) as h, serving(h, sock_path):
        await h.advance(0.5)
        conn = await Conn.open(sock_path)
        hello = await conn.result("hello")
        assert hello["protocol"] == PROTOCOL_VERSION
        assert hello["version"] == __version__
        assert "telemetry" in hello["commands"]
        assert hello["limits"]["max_request_bytes"] == 4096
        # String ids are echoed too; v may be omitted (it defaults to 1).
        await conn.send_raw(b'{"id": "abc", "cmd": "status"}\n')
        reply = await conn.read()
        assert reply["id"] == "abc"
        assert reply["ok"] is True
        status = reply["result"]
        # No virtual time passed since: identical apart from "control" and "gc"
        # (the collector runs on real allocations, whenever its thresholds trip).
        snap = h.daemon.snapshot()
        live = ("control", "gc")
        assert {k: v for k, v in status.items() if k not in live} == {
            k: v for k, v in json.loads(encode_line(snap)).items() if k not in live
        }
        assert set(status["gc"]) == {"collections", "frozen", "pause"}
        assert status["control"]["clients"] == 1
        assert status["control"]["requests"] == 2
        assert status["tasks"]["command"]["ticks"] == 50
        # Every task on its own timer, the margin walk too (50 Hz shipped).
        assert set(status["tasks"]) == {"command", "predictor", "compensation", "status", "margin"}
        assert status["tasks"]["margin"]["ticks"] == 25
        await conn.close()


async def test_mode_transitions_and_refusals(channel_prefix: str, sock_path: Path) -> None:
    async with Harness(load_test_config(), channel_prefix) as h, serving(h, sock_path):
        conn = await Conn.open(sock_path)
        # No position known yet: the daemon's own guard refuses hold.
        refusal = h.daemon.guard(Mode.HOLD)
        assert refusal is not None
        err = await conn.error("mode", mode="hold")
        assert err == {"code": "refused", "message": refusal, "mode": "bypass"}
        give_position(h)
        await h.advance(0.05)
        assert await conn.result("mode", mode="hold") == {
            "mode": "hold",
            "previous": "bypass",
            "message": "bypass -> hold",
        }
        assert mode_of(h) == Mode.HOLD
        # Navigation was never received: compensated is refused with the daemon's reason.
        reason = h.daemon.guard(Mode.COMPENSATED)
        assert reason is not None
        err = await conn.error("mode", mode="compensated")
        assert err == {"code": "refused", "message": reason, "mode": "hold"}
        assert mode_of(h) == Mode.HOLD
        assert (await conn.result("mode", mode="bypass"))["mode"] == "bypass"
        for bad in ("fault", "BYPASS", 1):
            err = await conn.error("mode", mode=bad)
            assert err["code"] == "bad_args"
            assert repr(bad) in err["message"]
        assert (await conn.error("mode"))["message"] == "mode: missing field 'mode'"
        assert mode_of(h) == Mode.BYPASS
        await conn.close()


async def test_reset_and_relatch(channel_prefix: str, sock_path: Path) -> None:
    async with Harness(load_test_config(), channel_prefix) as h, serving(h, sock_path):
        conn = await Conn.open(sock_path)
        err = await conn.error("reset")
        assert err == {"code": "refused", "message": "no fault is latched", "mode": "bypass"}
        give_position(h)
        await h.advance(0.05)
        h.daemon.latch_fault("test fault")
        assert (await conn.result("status"))["fault_reason"] == "test fault"
        err = await conn.error("mode", mode="bypass")
        assert err["code"] == "refused"
        assert err["mode"] == "fault"
        assert await conn.result("reset") == {"mode": "hold", "message": "fault reset; holding"}
        assert mode_of(h) == Mode.HOLD
        expected = h.daemon.relatch()  # not compensated: refused, nothing changes
        assert not expected.ok
        err = await conn.error("relatch")
        assert err == {"code": "refused", "message": expected.message, "mode": "hold"}
        await conn.close()


async def test_param_get_set_list(channel_prefix: str, sock_path: Path) -> None:
    store = {"v": 0.25}
    async with Harness(load_test_config(), channel_prefix) as h, serving(h, sock_path):
        registry = h.daemon.params()
        registry.register(probe_tunable(store))
        conn = await Conn.open(sock_path)
        listed = (await conn.result("param_list"))["params"]
        assert [p["name"] for p in listed] == registry.names()
        probe = next(p for p in listed if p["name"] == "probe_gain")
        assert probe == {
            "name": "probe_gain",
            "value": 0.25,
            "range": "a number in [0.0, 1.0]",
            "unit": "",
            "doc": "a test probe",
        }
        assert await conn.result("param_get", name="probe_gain") == {
            "name": "probe_gain",
            "value": 0.25,
        }
        assert await conn.result("param_set", name="probe_gain", value=0.75) == {
            "name": "probe_gain",
            "previous": 0.25,
            "value": 0.75,
        }
        assert store["v"] == 0.75
        for bad in (1.5, "high", True, None):
            err = await conn.error("param_set", name="probe_gain", value=bad)
            assert err == {
                "code": "invalid_value",
                "message": f"probe_gain: got {bad!r}, expected a number in [0.0, 1.0]",
            }
        assert store["v"] == 0.75  # nothing applied
        err = await conn.error("param_get", name="nope")
        assert err["code"] == "unknown_param"
        assert err["message"].startswith("nope: no such parameter (known: ")
        assert "probe_gain" in err["message"]
        assert (await conn.error("param_set", name="nope", value=1))["code"] == "unknown_param"
        assert (await conn.error("param_set", name="probe_gain"))["code"] == "bad_args"
        assert (await conn.error("param_get", name=7))["code"] == "bad_args"
        await conn.close()


# ---------------------------------------------------------------- bad requests
BAD_REQUESTS: list[tuple[bytes, str]] = [
    (b"this is not json\n", "malformed"),
    (b"\xff\xfe\n", "malformed"),
    (b"[1, 2, 3]\n", "malformed"),
    (b'{"v": 1, "id": 9}\n', "malformed"),
    (b'{"v": 1, "id": 9, "cmd": 42}\n', "malformed"),
    (b'{"v": 1, "id": 9, "cmd": "launch"}\n', "unknown_command"),
    (b'{"v": 2, "id": 9, "cmd": "status"}\n', "unsupported_version"),
    (b'{"v": 1, "id": 9, "cmd": "status", "verbose": true}\n', "bad_args"),
]


async def test_bad_requests_get_errors_are_counted_and_control_keeps_ticking(
    channel_prefix: str, sock_path: Path
) -> None:
    async with Harness(load_test_config(), channel_prefix) as h, serving(h, sock_path) as server:
        give_position(h)
        await h.advance(0.05)
        h.peer.drain("arm")
        ticks0 = h.daemon.timing["command"].ticks
        t0 = h.clock.now()
        conn = await Conn.open(sock_path)
        for _ in range(10):  # 1 s of virtual time, garbage in every 0.1 s of it
            for raw, code in BAD_REQUESTS:
                await conn.send_raw(raw)
                reply = await conn.read()
                assert reply["ok"] is False
                assert reply["error"]["code"] == code, raw
                assert reply["id"] == (None if b'"id"' not in raw else 9)
            await h.advance(0.1)
        # The connection survives bad requests and still answers good ones.
        status = await conn.result("status")
        rejected = status["control"]["rejected"]
        assert rejected == {
            "malformed": 50,
            "too_large": 0,
            "unsupported_version": 10,
            "unknown_command": 10,
            "bad_args": 10,
        }
        assert server.stats()["requests"] == 81
        # The command task ran every period and the hold commands went out.
        ticks = h.daemon.timing["command"].ticks - ticks0
        assert ticks == ticks_between(t0, h.clock.now(), 0.01)
        assert 99 <= ticks <= 101
        assert h.daemon.timing["command"].overruns == 0
        halves = [r for r in h.peer.decode_all("arm") if isinstance(r, CommandHalf)]
        assert len(halves) == 2 * ticks
        await conn.close()


async def test_oversized_request_gets_an_error_and_the_connection_closes(
    channel_prefix: str, sock_path: Path
) -> None:
    async with (
        Harness(load_test_config(), channel_prefix) as h,
        serving(h, sock_path, cfg={"max_request_bytes": 256}) as server,
    ):
        conn = await Conn.open(sock_path)
        fits = encode_line({"v": 1, "id": "x" * 200, "cmd": "hello"})
        assert len(fits) <= 257
        await conn.send_raw(fits)
        assert (await conn.read())["ok"] is True
        await conn.send_raw(b'{"v": 1, "cmd": "status", "pad": "' + b"x" * 1000 + b'"}\n')
        reply = await conn.read()
        assert reply["error"] == {
            "code": "too_large",
            "message": "request longer than 256 bytes; closing",
        }
        assert await conn.at_eof()
        await conn.close()
        # Without a newline at all: the limit applies to what is buffered.
        conn = await Conn.open(sock_path)
        await conn.send_raw(b"y" * 2000)
        assert (await conn.read())["error"]["code"] == "too_large"
        assert await conn.at_eof()
        await conn.close()
        assert server.stats()["rejected"]["too_large"] == 2
        await until(lambda: server.stats()["clients"] == 0, "both connections closed")


# ---------------------------------------------------------------- telemetry
async def test_telemetry_streams_at_rate_on_the_injected_clock(
    channel_prefix: str, sock_path: Path
) -> None:
    async with Harness(load_test_config(), channel_prefix) as h, serving(h, sock_path) as server:
        conn = await Conn.open(sock_path)
        for bad in (0.05, 51, "fast", True):
            err = await conn.error("telemetry", rate_hz=bad)
            assert err == {
                "code": "bad_args",
                "message": f"rate_hz: got {bad!r}, expected a number in [0.1, 50.0] Hz",
            }
        req = await conn.send("telemetry", rate_hz=8)  # period 0.125 s, exact in binary
        assert (await conn.read()) == {"v": 1, "id": req, "ok": True, "result": {"rate_hz": 8.0}}
        await h.advance(2.0)
        stop = await conn.send("telemetry_stop")
        events = []
        while (msg := await conn.read()).get("event") == "telemetry":
            events.append(msg)
        assert msg == {"v": 1, "id": stop, "ok": True, "result": {"stopped": True}}
        assert [e["seq"] for e in events] == list(range(17))  # t = 0, 0.125, ..., 2.0
        assert all(e["id"] == req for e in events)
        # Each snapshot was taken at its deadline k * 0.125 s of virtual time (the
        # command tick due at the same instant may run just before or after it).
        for k, e in enumerate(events):
            due = ticks_between(0.0, k * 0.125, 0.01)
            assert due - 1 <= e["result"]["tasks"]["command"]["ticks"] <= due
        assert events[-1]["result"]["control"]["telemetry_streams"] == 1
        # Stopped: time passes, nothing more arrives before the next reply.
        await h.advance(1.0)
        assert (await conn.request("hello"))["ok"] is True
        assert server.stats()["telemetry_streams"] == 0
        assert (await conn.result("telemetry_stop")) == {"stopped": False}
        # A stream ends when its client goes away.
        await conn.send("telemetry", rate_hz=50)
        await conn.read()
        await conn.close()
        await until(lambda: server.stats()["clients"] == 0, "client gone")
        assert server.stats()["telemetry_streams"] == 0
        await h.advance(0.5)


async def test_several_clients_at_once(channel_prefix: str, sock_path: Path) -> None:
    async with Harness(load_test_config(), channel_prefix) as h, serving(h, sock_path) as server:
        give_position(h)
        await h.advance(0.05)
        conns = [await Conn.open(sock_path) for _ in range(6)]
        watcher = conns[0]
        await watcher.send("telemetry", rate_hz=4)
        await watcher.read()

        async def session(conn: Conn, k: int) -> list[str]:
            modes = []
            for _ in range(5):
                modes.append((await conn.result("status"))["mode"])
                assert (await conn.result("hello"))["protocol"] == 1
            return modes

        results = await asyncio.gather(*(session(c, k) for k, c in enumerate(conns[1:])))
        assert results == [["bypass"] * 5] * 5
        assert server.stats()["clients"] == 6
        assert server.stats()["requests"] == 1 + 5 * 10
        await h.advance(1.0)
        seqs = [(await watcher.read())["seq"] for _ in range(5)]
        assert seqs == [0, 1, 2, 3, 4]
        for c in conns:
            await c.close()


async def test_a_client_that_stops_reading_is_dropped_and_others_carry_on(
    channel_prefix: str, sock_path: Path
) -> None:
    async with Harness(load_test_config(), channel_prefix) as h, serving(h, sock_path) as server:
        slow = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
        slow.connect(str(sock_path))
        slow.setblocking(False)
        slow.sendall(b'{"v": 1, "id": 1, "cmd": "telemetry", "rate_hz": 50}\n')
        fast = await Conn.open(sock_path)
        req = await fast.send("telemetry", rate_hz=8)
        assert (await fast.read())["ok"] is True
        await until(lambda: server.stats()["telemetry_streams"] == 2, "both streams running")
        ticks0 = h.daemon.timing["command"].ticks
        t0 = h.clock.now()
        elapsed = 0.0
        while server.stats()["dropped_slow"] == 0 and elapsed < 60.0:
            await h.advance(0.5)  # the fast client's lines stay in its reader meanwhile
            elapsed += 0.5
        assert server.stats()["dropped_slow"] == 1, "the slow client was never dropped"
        assert server.stats()["clients"] == 1
        await h.advance(0.5)
        elapsed += 0.5
        # The command task never waited for the slow client.
        assert h.daemon.timing["command"].ticks - ticks0 == ticks_between(t0, h.clock.now(), 0.01)
        # The other client got every frame of its stream.
        await fast.send("telemetry_stop")
        events = []
        while (msg := await fast.read()).get("event") == "telemetry":
            events.append(msg)
        assert msg["result"] == {"stopped": True}
        assert [e["seq"] for e in events] == list(range(round(elapsed * 8) + 1))
        assert all(e["id"] == req for e in events)
        # The slow client finds its connection ended once it reads what was delivered.
        slow.setblocking(True)
        slow.settimeout(10)
        got = b""
        with contextlib.suppress(ConnectionResetError):
            while chunk := await asyncio.to_thread(slow.recv, 1 << 20):
                got += chunk
        slow.close()
        assert got.startswith(b'{"v":1,"id":1,"ok":true')
        await fast.close()


async def test_max_clients_is_enforced(channel_prefix: str, sock_path: Path) -> None:
    async with (
        Harness(load_test_config(), channel_prefix) as h,
        serving(h, sock_path, cfg={"max_clients": 2}) as server,
    ):
        a, b = await Conn.open(sock_path), await Conn.open(sock_path)
        assert (await a.result("hello"))["protocol"] == 1
        assert (await b.result("hello"))["protocol"] == 1
        extra = await Conn.open(sock_path)
        msg = await extra.read()
        assert msg == {
            "v": 1,
            "id": None,
            "ok": False,
            "error": {"code": "busy", "message": "too many clients (at most 2)"},
        }
        assert await extra.at_eof()
        await extra.close()
        assert server.stats()["refused_busy"] == 1
        assert (await a.result("status"))["control"]["clients"] == 2
        await a.close()
        await until(lambda: server.stats()["clients"] == 1, "a's slot freed")
        c = await Conn.open(sock_path)
        assert (await c.result("hello"))["protocol"] == 1
        await b.close()
        await c.close()
