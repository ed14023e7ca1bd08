"""In-process harness: a daemon on python-can's virtual bus under a virtual clock."""

from __future__ import annotations

import asyncio
import dataclasses
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import can

from orion_daemon.can.codec import Codec
from orion_daemon.config.load import load_config
from orion_daemon.config.model import BusConfig, Config
from orion_daemon.core.records import Record
from orion_daemon.runtime.clock import VirtualClock
from orion_daemon.runtime.daemon import Daemon

REPO = Path(__file__).resolve().parents[1]
HWCONFIG = REPO / "hwconfig" / "orion7p.yaml"


def load_test_config(path: Path = HWCONFIG, **changes: Any) -> Config:
    cfg = load_config(path)
    return dataclasses.replace(cfg, **changes) if changes else cfg


def virtual_buses(cfg: Config, prefix: str) -> dict[str, BusConfig]:
    return {
        name: dataclasses.replace(b, interface="virtual", channel=f"{prefix}-{name}")
        for name, b in cfg.can.buses.items()
    }


class Peer:
    """The other side of the daemon's buses: sends inputs, collects outputs."""

    def __init__(self, codec: Codec, buses: dict[str, BusConfig]) -> None:
        self.codec = codec
        self.buses = {
            name: can.Bus(interface="virtual", channel=b.channel) for name, b in buses.items()
        }
        self.counters: dict[str, int] = {}

    def send(
        self, bus: str, role: str, values: Sequence[float], counter: int | None = None
    ) -> None:
        if counter is None:
            counter = self.counters.get(role, 0)
            self.counters[role] = (counter + 1) % 16
        frame_id, data = self.codec.encode(role, values, counter)
        self.send_raw(bus, frame_id, data)

    def send_raw(self, bus: str, frame_id: int, data: bytes, **kw: Any) -> None:
        self.buses[bus].send(
            can.Message(
                arbitration_id=frame_id,
                data=data,
                is_extended_id=kw.pop("is_extended_id", False),
                **kw,
            )
        )

    def drain(self, bus: str) -> list[can.Message]:
        out = []
        while (msg := self.buses[bus].recv(0)) is not None:
            out.append(msg)
        return out

    def decode_all(self, bus: str) -> list[Record]:
        recs = []
        for m in self.drain(bus):
            r = self.codec.decode(m.arbitration_id, m.data, 0.0)
            assert not hasattr(r, "reason"), f"daemon sent an undecodable frame: {r}"
            recs.append(r)
        return recs

    def close(self) -> None:
        for b in self.buses.values():
            b.shutdown()


class Harness:
    """Daemon + peer on virtual buses and a virtual clock; use as an async context."""

    def __init__(
        self, cfg: Config, prefix: str, daemon_cls: type[Daemon] = Daemon, **daemon_kw: Any
    ) -> None:
        self.cfg = cfg
        self.clock = VirtualClock()
        self.buses = virtual_buses(cfg, prefix)
        self.daemon = daemon_cls(cfg, self.clock, buses=self.buses, **daemon_kw)
        self.peer = Peer(self.daemon.codec, self.buses)
        self.stop = asyncio.Event()
        self._task: asyncio.Task[None] | None = None

    async def __aenter__(self) -> Harness:
        self.daemon.open()
        self.clock.add_pump(self.daemon.edge.pump)
        self._task = asyncio.create_task(self.daemon.run(self.stop, receive=False))
        await self.clock.settle()
        return self

    async def __aexit__(self, *exc: object) -> None:
        await self.shutdown()
        self.peer.close()

    async def shutdown(self) -> None:
        if self._task is None:
            return
        self.stop.set()
        # A stop request is a planned stop: virtual time must pass for it to end.
        dt = 1.0 / self.cfg.tasks.command_hz
        for _ in range(round(5.0 / dt)):
            await self.clock.settle()
            if self._task.done():
                break
            await self.clock.advance(dt)
        await asyncio.wait_for(self._task, timeout=5)
        self._task = None

    async def passthrough(self, q: Sequence[float], jaw: float = 0.02) -> None:
        """Bring bypass to raw passthrough: a master cycle, one command tick, outputs drained."""
        await self.master_cycle(q, jaw)
        await self.advance(1.0 / self.cfg.tasks.command_hz)
        await self.master_cycle(q, jaw)
        assert not self.daemon.bypass_hold
        assert not self.daemon.returning
        self.peer.drain("arm")

    async def master_cycle(
        self, q: Sequence[float], jaw: float = 0.02, comp: bool = False, deadman: bool = True
    ) -> None:
        """One master cycle (A, B, AUX, as the replica sends them), delivered at once."""
        self.peer.send("arm", "master_a", q[0:3])
        self.peer.send("arm", "master_b", q[3:6])
        self.peer.send("arm", "master_aux", [jaw, float(comp), float(deadman)])
        await self.clock.settle()

    async def advance(self, dt: float) -> None:
        await self.clock.advance(dt)
