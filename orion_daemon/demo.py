"""``orion-daemon --demo``: the daemon at work with no CAN hardware.

Runs the real daemon in-process on python-can's virtual bus, under a virtual
clock, against a built-in master arm (a slow sweep that runs past the azimuth
limit, then stops) and an arm that reports back what it is commanded. It prints
what goes in and what comes out, once per second of simulated time.
"""

from __future__ import annotations

import asyncio
import dataclasses
import math
import sys
from pathlib import Path

import can

from orion_daemon.clock import VirtualClock
from orion_daemon.codec import Codec
from orion_daemon.config import load_config
from orion_daemon.daemon import Daemon
from orion_daemon.logs import configure_logging
from orion_daemon.modes import status_names
from orion_daemon.records import CommandHalf, StatusRecord

DEFAULT_CONFIG = Path(__file__).resolve().parents[1] / "hwconfig" / "orion7p.yaml"


class _Peer:
    def __init__(self, codec: Codec, channel: str) -> None:
        self.codec = codec
        self.bus = can.Bus(interface="virtual", channel=channel)
        self.counters: dict[str, int] = {}

    def send(self, role: str, values: list[float]) -> None:
        c = self.counters.get(role, 0)
        self.counters[role] = (c + 1) % 16
        fid, data = self.codec.encode(role, values, c)
        self.bus.send(can.Message(arbitration_id=fid, data=data, is_extended_id=False))


async def _run(config: Path, duration: float) -> int:
    cfg = load_config(config)
    buses = {
        n: dataclasses.replace(b, interface="virtual", channel=f"demo-{n}")
        for n, b in cfg.can.buses.items()
    }
    clock = VirtualClock()
    daemon = Daemon(cfg, clock, buses=buses)
    daemon.open()
    clock.add_pump(daemon.edge.pump)
    peer = _Peer(daemon.codec, buses["arm"].channel)
    stop = asyncio.Event()
    task = asyncio.create_task(daemon.run(stop, receive=False))
    home = list(cfg.arm.home)
    az_max = cfg.arm.joints[0].max
    master_stops_at = duration * 0.75
    print(f"orion-daemon demo: bypass mode, virtual bus, {duration:g} s of simulated time")
    print(
        "  master arm sweeps azimuth past its limit, then goes silent at "
        f"t = {master_stops_at:g} s (the daemon must hold the last position)"
    )
    print(f"{'t [s]':>6} {'master az':>10} {'command az':>11} {'clamped':>8} {'sent':>6}  status")
    last_cmd_az = math.nan
    status = "-"
    dt = 0.01
    steps = round(duration / dt)
    try:
        for k in range(steps):
            t = k * dt
            master_az = 1.2 * az_max * math.sin(2 * math.pi * t / duration)
            if t < master_stops_at:
                q = [master_az, *home[1:]]
                peer.send("master_a", q[0:3])
                peer.send("master_b", q[3:6])
            await clock.advance(dt)
            while (msg := peer.bus.recv(0)) is not None:
                rec = daemon.codec.decode(msg.arbitration_id, msg.data, clock.now())
                if isinstance(rec, CommandHalf) and rec.first_joint == 0:
                    last_cmd_az = rec.q[0]
                    peer.send("feedback_a", list(rec.q))  # the arm reports what it was told
                elif isinstance(rec, StatusRecord):
                    status = ",".join(status_names(rec.faults)) or "OK"
            if (k + 1) % round(1.0 / dt) == 0:
                shown_master = f"{master_az:+.4f}" if t < master_stops_at else "   (none)"
                print(
                    f"{t + dt:6.1f} {shown_master:>10} {last_cmd_az:+11.4f} "
                    f"{sum(daemon.clamp_count):8d} {daemon.commands_sent:6d}  {status}"
                )
    finally:
        stop.set()
        await clock.settle()
        await task
        peer.bus.shutdown()
    print(
        f"done: {daemon.commands_sent} command frames, "
        f"{sum(daemon.clamp_count)} clamped at the azimuth limit {az_max:+.4f} rad, "
        f"{daemon.edge.stats.rejected_total} input frames rejected"
    )
    return 0


def run_demo(config: Path | None, duration: float | None) -> int:
    configure_logging("warning")
    return asyncio.run(_run(config or DEFAULT_CONFIG, duration or 8.0))


if __name__ == "__main__":
    sys.exit(run_demo(None, None))
