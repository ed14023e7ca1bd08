"""Recorded co-simulations: the replay regression's fixture (tests/data/*.log).

:func:`record_cosim` runs an in-process co-simulation with a
:class:`~orion_daemon.replay.recorder.Recorder` on its buses, in virtual time,
stamping each frame ``epoch + clock.now()`` so the daemon started at exactly
``epoch`` on the log's time base (``tools/make_replay_fixture.py``).
"""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path

from orion_daemon.can.logfile import RawFrame
from orion_daemon.config.model import BusConfig, Config
from orion_daemon.replay.log import FIXTURE_EPOCH
from orion_daemon.replay.recorder import Recorder
from orion_daemon.runtime.clock import Clock, VirtualClock
from orion_daemon.runtime.daemon import Daemon
from orion_daemon.sim.cosim import Controller, CosimResult, default_daemon, run_cosim
from orion_daemon.sim.scenario import Scenario


def record_cosim(
    cfg: Config,
    scenario: Scenario,
    path: Path,
    *,
    duration_s: float,
    controller: Controller = "ours",
    engage_at_s: float | None = None,
    epoch: float = FIXTURE_EPOCH,
    seed: int | None = None,
) -> CosimResult:
    """Run :func:`~orion_daemon.sim.cosim.run_cosim` with a recorder on its buses.

    Frames are stamped ``epoch + clock.now()`` (the daemon starts at
    ``epoch``) and named by the configuration's channels (``can0``, ``can1``),
    as a recording on the vehicle would be. Frames of the final instant
    (``t == duration_s``, when the run stops and the daemon's shutdown frames go
    out) are left out, so the log ends with the last complete tick.
    Returns the :class:`~orion_daemon.sim.cosim.CosimResult`.
    """
    recorders: list[Recorder] = []
    names = {name: b.channel for name, b in cfg.can.buses.items()}

    def factory(c: Config, clock: Clock, buses: Mapping[str, BusConfig]) -> Daemon:
        assert isinstance(clock, VirtualClock)

        def keep(frame: RawFrame) -> bool:
            return bool(clock.now() < duration_s)

        rec = Recorder(
            buses, path, log_channels=names, stamp=lambda: epoch + clock.now(), keep=keep
        )
        rec.open()
        recorders.append(rec)
        clock.add_pump(rec.pump)  # before the daemon's: inputs are logged as they arrive
        return default_daemon(c, clock, buses)

    try:
        result = run_cosim(
            cfg,
            scenario,
            controller=controller,
            duration_s=duration_s,
            seed=seed,
            engage_at_s=engage_at_s,
            daemon_factory=factory,
        )
    finally:
        for rec in recorders:
            rec.close()
    return result
