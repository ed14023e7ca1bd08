"""The control protocol's ``subscribe`` stream: rate, content, and a viewer that stalls.

Same set-up as test_control: a real Unix socket, the daemon on the virtual bus
and clock, so the stream and the control tasks advance only with the clock.
"""

from __future__ import annotations

import asyncio
import itertools
import json
import shutil
import socket
import tempfile
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest

from orion_daemon.control.protocol import QUEUE_MAX
from tests.harness import Harness, load_test_config
from tests.test_control import (
    Conn,
    give_position,
    serving,
    ticks_between,
    until,
)


@pytest.fixture
def sock_path() -> Iterator[Path]:
    # Not tmp_path: a Unix socket address is limited to 107 bytes.
    d = Path(tempfile.mkdtemp(prefix="orion-sub-", dir="/tmp"))
    yield d / "control.sock"
    shutil.rmtree(d, ignore_errors=True)


async def test_subscribe_streams_samples_at_the_clients_rate(
    channel_prefix: str, sock_path: Path
) -> None:
    async with Harness(load_test_config(), channel_prefix) as h, serving(h, sock_path) as server:
        conn = await Conn.open(sock_path)
        for bad in ({"rate_hz": 0}, {"rate_hz": 51}, {"queue": 0}, {"queue": QUEUE_MAX + 1}):
            err = await conn.error("subscribe", **bad)
            assert err["code"] == "bad_args"
        assert (await conn.result("hello"))["limits"]["subscribe_queue"] == [1, QUEUE_MAX]
        give_position(h)
        await h.advance(0.05)
        req = await conn.send("subscribe", rate_hz=8, queue=64)
        assert (await conn.read())["result"] == {"rate_hz": 8.0, "queue": 64}
        await until(lambda: server.stats()["subscriptions"] == 1, "subscription running")
        await h.advance(0.5)
        hold = await conn.send("mode", mode="hold")
        await h.advance(0.5)
        stop = await conn.send("unsubscribe")
        samples: list[dict[str, Any]] = []
        replies: list[dict[str, Any]] = []
        while (msg := await conn.read()).get("id") != stop:
            (samples if msg.get("event") == "sample" else replies).append(msg)
        assert [(r["id"], r["result"]["mode"]) for r in replies] == [(hold, "hold")]
        assert msg["result"]["stopped"] is True
        assert msg["result"]["subscription"]["dropped"] == 0
        # One sample per period on the daemon's clock, the first at once.
        assert [s["seq"] for s in samples] == list(range(9))
        assert all(s["id"] == req and s["dropped"] == 0 for s in samples)
        first, last = samples[0]["result"], samples[-1]["result"]
        assert first["mode"] == "bypass"
        assert last["mode"] == "hold"
        assert last["t"] - first["t"] == 1.0
        assert last["feedback_q"] == [0.1, 0.8, -0.9, 0.0, 0.4, 0.0]
        assert last["nav_pose"] is None  # no navigation frame was sent
        assert "NAV_STALE" in last["faults"]
        messages = [e["message"] for s in samples for e in s["result"]["events"]]
        assert messages[0] == "subscribed in mode bypass"
        assert "mode bypass -> hold" in messages
        assert server.stats()["subscriptions"] == 0
        await conn.close()


async def test_a_stalled_viewer_loses_old_samples_and_never_slows_the_daemon(
    channel_prefix: str, sock_path: Path
) -> None:
    async with Harness(load_test_config(), channel_prefix) as h, serving(h, sock_path) as server:
        give_position(h)
        timing = h.daemon.timing["command"]
        # Baseline: the command task's timing with no viewer at all.
        await h.advance(2.0)
        base_overruns, base_late = timing.overruns, timing.lateness.summary_us()["max_us"]
        stalled = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
        stalled.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4096)
        stalled.connect(str(sock_path))
        stalled.setblocking(False)
        stalled.sendall(b'{"v": 1, "id": 1, "cmd": "subscribe", "rate_hz": 50, "queue": 8}\n')
        await until(lambda: server.stats()["subscriptions"] == 1, "subscription running")
        ticks0, t0 = timing.ticks, h.clock.now()
        dropped_seen = []
        for _ in range(20):
            await h.advance(1.0)
            dropped_seen.append(server.stats()["subscription_dropped"])
        # The viewer was never dropped, its queue stayed bounded, and its losses are counted.
        assert server.stats()["clients"] == 1
        assert server.stats()["dropped_slow"] == 0
        (client,) = server._clients.values()
        assert client.subscription is not None
        assert len(client.subscription.queue) <= 8
        assert client.transport.get_write_buffer_size() <= server.write_high_water // 4 + 8192
        # Once the buffers are full, every new sample pushes out an old one: 50 a second.
        assert dropped_seen[10] > 0
        assert [b - a for a, b in itertools.pairwise(dropped_seen[10:])] == [50] * 9
        # The command task ran every tick, with the baseline's overruns and lateness.
        assert timing.ticks - ticks0 == ticks_between(t0, h.clock.now(), 0.01)
        assert timing.overruns == base_overruns
        assert timing.lateness.summary_us()["max_us"] == base_late
        # Once it reads, the viewer gets the newest samples, the gaps counted in `dropped`.
        stalled.setblocking(True)
        stalled.settimeout(10)
        buf = b""
        for _ in range(1000):  # what was buffered, then samples written since it read
            buf += await asyncio.to_thread(stalled.recv, 1 << 20)
            complete = buf.split(b"\n")[:-1]
            if complete and json.loads(complete[-1]).get("dropped", 0) > 0:
                break
            await h.advance(0.02)
        lines = [json.loads(x) for x in buf.split(b"\n")[:-1]]
        assert lines[0]["ok"] is True
        samples = [m for m in lines[1:] if m.get("event") == "sample"]
        seqs = [m["seq"] for m in samples]
        assert seqs == sorted(seqs)
        assert samples[-1]["dropped"] >= dropped_seen[-1]
        # Every sample missing from the sequence is one the queue counted as dropped
        # (the oldest go first, so a sample's count covers only samples before it).
        assert seqs[-1] + 1 - len(samples) == samples[-1]["dropped"]
        stalled.close()
        await until(lambda: server.stats()["clients"] == 0, "viewer gone")
        assert server.stats()["subscription_dropped"] >= samples[-1]["dropped"]
