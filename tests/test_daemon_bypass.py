"""The daemon on the virtual bus: bypass, clamping, heartbeat, stale hold, rejections, shutdown."""

from __future__ import annotations

import asyncio
import math
from collections.abc import Sequence
from typing import Any

import can
import numpy as np
import pytest

from orion_daemon.can.codec import Codec
from orion_daemon.can.crc import crc8
from orion_daemon.core.modes import Mode, Status
from orion_daemon.core.records import CommandAux, CommandHalf, MasterArmHalf, StatusRecord
from orion_daemon.runtime.clock import MonotonicClock, VirtualClock
from orion_daemon.runtime.daemon import Daemon
from orion_daemon.runtime.inputs import Inputs
from tests.harness import Harness, Peer, load_test_config, virtual_buses

Q_STEP = 0.0002  # joint resolution on the wire


def commands(h: Harness) -> list[CommandHalf | CommandAux]:
    return [r for r in h.peer.decode_all("arm") if isinstance(r, CommandHalf | CommandAux)]


def split(records: Sequence[object]) -> tuple[list[CommandHalf], list[StatusRecord]]:
    cmds = [r for r in records if isinstance(r, CommandHalf)]
    stats = [r for r in records if isinstance(r, StatusRecord)]
    return cmds, stats


async def test_master_frame_becomes_command_frame_at_once(channel_prefix: str) -> None:
    async with Harness(load_test_config(), channel_prefix) as h:
        await h.passthrough([0.0, 0.8, -0.9, 0.0, 0.2, 0.0])
        h.peer.send("arm", "master_a", [0.1, 0.8, -0.9])
        await h.clock.settle()  # no time passes: the command is produced on receipt
        out = h.peer.drain("arm")
        assert [m.arbitration_id for m in out] == [h.daemon.codec.frame_id("command_a")]
        rec = h.daemon.codec.decode(out[0].arbitration_id, out[0].data, 0.0)
        assert isinstance(rec, CommandHalf)
        assert rec.first_joint == 0
        assert rec.q == pytest.approx((0.1, 0.8, -0.9), abs=Q_STEP)
        assert rec.mode == Mode.BYPASS
        assert out[0].data[7] == crc8(out[0].arbitration_id, out[0].data[:7])


async def test_command_counter_counts_per_set_and_wraps(channel_prefix: str) -> None:
    async with Harness(load_test_config(), channel_prefix) as h:
        await h.passthrough([0.0, 0.2, 0.3, 0.0, 0.2, 0.3])
        seen: list[int] = []
        for i in range(20):
            h.peer.send("arm", "master_b", [0.01 * i, 0.2, 0.3])  # a repeated role: a new set
            await h.clock.settle()
            cmds, _ = split(h.peer.decode_all("arm"))
            seen.extend(c.counter for c in cmds)
        assert seen == [(i + 1) % 16 for i in range(20)]  # set 0 was the passthrough's first


async def test_bypass_clamps_to_position_limits_and_counts(channel_prefix: str) -> None:
    cfg = load_test_config()
    az = cfg.arm.joints[0]
    async with Harness(cfg, channel_prefix) as h:
        await h.passthrough([0.0, 0.0, 0.0, 0.0, 0.0, 0.0])
        h.peer.send("arm", "master_a", [1.15, 0.0, 0.0])  # inside the DBC range, past the limit
        await h.clock.settle()
        (cmd,) = split(h.peer.decode_all("arm"))[0]
        assert cmd.q[0] == pytest.approx(az.max, abs=Q_STEP)
        assert cmd.q[0] <= az.max + 1e-12
        assert h.daemon.clamp_count[0] == 1
        await h.advance(0.1)
        _, beats = split(h.peer.decode_all("arm"))
        assert beats
        assert beats[-1].faults & Status.LIMIT_CLAMPED


async def test_heartbeat_rate_counter_and_ages(channel_prefix: str) -> None:
    async with Harness(load_test_config(), channel_prefix) as h:
        await h.advance(1.0)
        _, beats = split(h.peer.decode_all("arm"))
        assert len(beats) == 10
        assert [b.counter for b in beats] == list(range(10))
        assert all(b.mode == Mode.BYPASS for b in beats)
        # Nothing received yet: every input is stale, its age saturated.
        assert all(b.faults & Status.MASTER_STALE and b.faults & Status.NAV_STALE for b in beats)
        assert beats[-1].age_master == pytest.approx(2.55)
        h.peer.send("arm", "master_a", [0.0, 0.5, -0.5])
        await h.advance(0.05)
        h.peer.send("arm", "master_b", [0.0, 0.5, 0.0])
        h.peer.send("arm", "master_aux", [0.0, 0.0, 1.0])
        await h.advance(0.05)  # the beat at t = 1.1 s
        _, beats = split(h.peer.decode_all("arm"))
        # The stream is as old as its stalest frame: MASTER_ARM_A, 0.1 s.
        assert beats[-1].age_master == pytest.approx(0.1, abs=0.011)


async def test_stale_master_holds_last_position(channel_prefix: str) -> None:
    cfg = load_test_config()
    async with Harness(cfg, channel_prefix) as h:
        await h.passthrough([0.2, 0.5, -0.5, 0.1, 0.3, 1.0], jaw=0.05)
        # Within the timeout nothing is re-sent: bypass follows master frames only.
        await h.advance(cfg.can.master.timeout_s * 0.9)
        assert split(h.peer.decode_all("arm"))[0] == []
        await h.advance(1.0)
        records = h.peer.decode_all("arm")
        cmds, beats = split(records)
        # Holding at the command rate with the last position, both halves.
        assert len(cmds) >= 2 * 0.9 * cfg.tasks.command_hz * 0.9
        for c in cmds:
            want = (0.2, 0.5, -0.5) if c.first_joint == 0 else (0.1, 0.3, 1.0)
            assert c.q == pytest.approx(want, abs=Q_STEP)
        jaws = [r for r in records if isinstance(r, CommandAux)]
        assert jaws
        assert all(j.jaw == pytest.approx(0.05, abs=1e-4) for j in jaws)
        assert beats[-1].faults & Status.MASTER_STALE
        assert h.daemon.snapshot()["faults"].count("MASTER_STALE") == 1


def _reject_cases(h: Harness) -> list[tuple[str, can.Message]]:
    codec = h.daemon.codec
    fid, good = codec.encode("master_a", [0.1, 0.1, 0.1], 0)
    bad_crc = bytearray(good)
    bad_crc[7] ^= 0xFF
    # Out of DBC range: raw 32000 * 0.0002 = 6.4 rad > 1.2 rad for J1, with a valid CRC.
    oor = bytearray(good)
    oor[0:2] = (32000).to_bytes(2, "little", signed=True)
    oor[7] = crc8(fid, oor[:7])

    def std(**kw: Any) -> can.Message:
        return can.Message(is_extended_id=False, **kw)  # python-can defaults to extended IDs

    return [
        ("unknown_id", std(arbitration_id=0x555, data=good)),
        ("unknown_id", can.Message(arbitration_id=fid, data=good, is_extended_id=True)),
        ("bad_length", std(arbitration_id=fid, data=good[:6])),
        ("bad_crc", std(arbitration_id=fid, data=bytes(bad_crc))),
        ("out_of_range", std(arbitration_id=fid, data=bytes(oor))),
        ("error_frame", std(arbitration_id=0, is_error_frame=True)),
        ("remote_frame", std(arbitration_id=fid, is_remote_frame=True, dlc=8)),
    ]


async def test_every_rejection_reason_is_counted_and_nothing_passes(channel_prefix: str) -> None:
    async with Harness(load_test_config(), channel_prefix) as h:
        for reason, msg in _reject_cases(h):
            before = h.daemon.edge.stats.rejected[reason]
            h.peer.buses["arm"].send(msg)
            await h.clock.settle()
            assert h.daemon.edge.stats.rejected[reason] == before + 1, reason
            assert split(h.peer.decode_all("arm"))[0] == [], f"{reason} frame was passed on"
        # Counter supervision: 0 accepted, 0 again is a repeat, 2 is a skip.
        cases: list[tuple[int, str | None]] = [
            (0, None),
            (0, "counter_repeat"),
            (2, "counter_skip"),
            (3, None),
        ]
        for counter, expected in cases:
            accepted = h.daemon.edge.stats.accepted
            h.peer.send("arm", "master_b", [0.1, 0.1, 0.1], counter=counter)
            await h.clock.settle()
            cmds, _ = split(h.peer.decode_all("arm"))
            if expected is None:
                assert h.daemon.edge.stats.accepted == accepted + 1
            else:
                assert cmds == []
                assert h.daemon.edge.stats.rejected[expected] == 1
        await h.advance(0.1)
        _, beats = split(h.peer.decode_all("arm"))
        assert beats[-1].faults & Status.INPUT_REJECTED
        assert beats[-1].rejects == 9
        assert h.daemon.master_q[0:3] == [None, None, None]  # nothing rejected was stored


async def test_clean_shutdown_sends_hold_and_closes_buses(channel_prefix: str) -> None:
    h = Harness(load_test_config(), channel_prefix)
    await h.__aenter__()
    await h.passthrough([0.3, 0.4, -0.4, 0.0, 0.2, 0.0])
    await h.shutdown()
    cmds, _ = split(h.peer.decode_all("arm"))
    # The master stood still: the planned stop is at rest at once, then the hold goes out.
    assert {c.first_joint for c in cmds} == {0, 3}
    assert all(
        c.q == pytest.approx((0.3, 0.4, -0.4), abs=Q_STEP) for c in cmds if c.first_joint == 0
    )
    assert not h.daemon.edge.is_open
    h.peer.close()


async def test_virtual_time_runs_a_minute_fast(channel_prefix: str) -> None:
    loop = asyncio.get_running_loop()
    async with Harness(load_test_config(), channel_prefix) as h:
        t0 = loop.time()
        await h.advance(60.0)
        elapsed = loop.time() - t0
        assert h.daemon.timing["status"].ticks == 600
        assert h.daemon.timing["command"].ticks == 6000
    assert elapsed < 10.0  # generous: the point is that no real minute passes


async def test_notifier_path_in_real_time(channel_prefix: str) -> None:
    """Through python-can's Notifier on the running loop (thread path for the virtual bus)."""
    cfg = load_test_config()
    buses = virtual_buses(cfg, channel_prefix)
    daemon = Daemon(cfg, MonotonicClock(), buses=buses)
    peer = Peer(daemon.codec, buses)
    stop = asyncio.Event()
    daemon.open()
    task = asyncio.create_task(daemon.run(stop))
    try:
        await asyncio.sleep(0)  # let run() reach its first await: the Notifier is running
        assert daemon.started
        peer.send("arm", "master_a", [0.05, 0.6, -0.6])
        peer.send("arm", "master_b", [0.0, 0.2, 0.0])
        peer.send("arm", "master_aux", [0.02, 0.0, 1.0])

        def wait_command() -> can.Message | None:
            deadline = 50
            while deadline:
                msg = peer.buses["arm"].recv(timeout=0.1)
                if msg is not None and msg.arbitration_id == daemon.codec.frame_id("command_a"):
                    return msg
                deadline -= 1
            return None

        msg = await asyncio.to_thread(wait_command)
        assert msg is not None
        rec = daemon.codec.decode(msg.arbitration_id, msg.data, 0.0)
        assert isinstance(rec, CommandHalf)
        assert rec.q[0] == pytest.approx(0.05, abs=Q_STEP)
    finally:
        stop.set()
        await asyncio.wait_for(task, 5)
        peer.close()
    assert not daemon.edge.is_open
    assert math.isfinite(daemon.edge.stats.rx_latency_s)


def test_task_histograms_are_plain_json() -> None:
    import json

    from orion_daemon.runtime.timing import Histogram

    h = Histogram()
    for x in (3e-6, 5e-6, 5e-6, 9e-5, 20.0):
        h.add(x)
    summary = json.loads(json.dumps(h.summary_us(), allow_nan=False))
    assert summary["histogram_us"] == [[3.2, 1], [5.0, 2], [100.0, 1], [20000000.0, 1]]
    assert summary["p50_us"] == 5.0
    assert sum(c for _, c in summary["histogram_us"]) == summary["n"] == 5


def test_master_velocity_does_not_follow_the_receive_jitter() -> None:
    """The master's speed (bypass joins, planned stops) from whole sender periods.

    The master samples one pose per period; its frames arrive on time, late by up to
    half a period, back to back after a late one, or two periods apart after a lost
    one. Each estimate is the master's true speed; dividing by the raw receive
    interval gives 1/1.45 of it for the late frame.
    """
    cfg = load_test_config()
    inputs = Inputs(cfg, Codec.from_config(cfg), VirtualClock())
    period = cfg.can.master.period_s
    q0 = np.array([(j.min + j.max) / 2 for j in cfg.arm.joints])
    speed = np.array([0.05, -0.04, 0.03, 0.02, -0.01, 0.015])
    assert (np.abs(speed) < [j.velocity for j in cfg.arm.joints]).all()
    # (sender cycle, receive delay in periods)
    arrivals = [(0, 0.0), (1, 0.0), (2, 0.45), (3, 0.0), (4, 0.05), (6, 0.0), (7, -0.3)]
    for k, late in arrivals:
        t = (k + late) * period
        q = q0 + speed * k * period
        inputs.accept(MasterArmHalf(t, 0, (q[0], q[1], q[2])))
        inputs.accept(MasterArmHalf(t, 3, (q[3], q[4], q[5])))
        if k > 0:
            np.testing.assert_allclose(inputs.master_vel, speed, rtol=1e-9, err_msg=f"cycle {k}")
