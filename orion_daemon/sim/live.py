"""``orion-sim --live SOCKET``: the daemon and the simulator in one process, in real time.

For watching the daemon at work with no CAN hardware and no vcan: both run on
python-can's in-process virtual bus under the monotonic clock, and the
daemon's control socket is served at ``SOCKET`` as in production, so
``orionctl`` and ``orion-viz`` connect to it as they would to the real
daemon. Compensation is requested at the scenario operator's switch time
(or ``--engage-at``), as in the in-process co-simulation.
"""

from __future__ import annotations

import asyncio
import dataclasses
import signal
from pathlib import Path
from typing import Any

import structlog

from orion_daemon.config.model import Config
from orion_daemon.control.server import ControlServer
from orion_daemon.core.modes import Mode
from orion_daemon.runtime.clock import MonotonicClock
from orion_daemon.runtime.daemon import Daemon
from orion_daemon.sim.can_sim import CanSimulator
from orion_daemon.sim.cosim import unique_virtual_buses
from orion_daemon.sim.master import engage_time
from orion_daemon.sim.plant import PlantParams
from orion_daemon.sim.scenario import Scenario, build_master


async def run_live(
    cfg: Config,
    scenario: Scenario,
    plant: PlantParams,
    socket: Path,
    *,
    duration_s: float | None = None,
    seed: int | None = None,
    engage_at_s: float | None = None,
    log: Any = None,
) -> int:
    log = log or structlog.get_logger("orion.sim")
    duration = duration_s or scenario.duration_s
    clock = MonotonicClock()
    buses = unique_virtual_buses(cfg, "live")
    daemon = Daemon(cfg, clock, buses=buses, log=log.bind(component="daemon"))
    sim = CanSimulator(
        cfg, scenario, plant, clock, buses, scenario.seed if seed is None else seed, log=log
    )
    server = ControlServer(
        daemon,
        dataclasses.replace(cfg.control, socket=socket),
        clock,
        log.bind(component="control"),
    )
    daemon.snapshot_sources["control"] = server.stats
    stop = asyncio.Event()
    loop = asyncio.get_running_loop()
    for sig in (signal.SIGINT, signal.SIGTERM):
        loop.add_signal_handler(sig, stop.set)
    t0 = clock.now()
    t_engage = (
        engage_at_s if engage_at_s is not None else engage_time(build_master(scenario), duration)
    )

    async def engage() -> None:
        if t_engage is None:
            return
        await clock.sleep_until(t0 + t_engage)
        res = daemon.request_mode(Mode.COMPENSATED)
        log.info("live_engage", ok=res.ok, mode=res.mode.name.lower(), message=res.message)

    daemon.open()
    sim.open()
    await server.start()
    log.info("live_ready", socket=str(socket), scenario=scenario.name, duration_s=duration)
    loop.call_later(duration, stop.set)
    engager = asyncio.create_task(engage())
    try:
        await asyncio.gather(
            daemon.run(stop, services=[server.serve]), sim.run(stop, receive=True, until_s=None)
        )
    finally:
        engager.cancel()
        stop.set()
    return 0
