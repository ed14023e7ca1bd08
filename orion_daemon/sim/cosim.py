"""In-process co-simulation: the daemon and the simulator on one virtual bus, in virtual time.

:func:`run_cosim` builds one :class:`~orion_daemon.runtime.clock.VirtualClock`, a
daemon (``daemon_factory``; :class:`~orion_daemon.runtime.daemon.Daemon` by default)
and a :class:`~orion_daemon.sim.can_sim.CanSimulator` on the same python-can
virtual channels (named uniquely per run, so concurrent or successive runs
never hear each other), registers both edges' pumps with the clock and runs
both under one asyncio loop for the scenario's duration. Everything is
deterministic for a seed: nothing depends on the machine's speed, so two runs
give identical logs.

The simulator may run a different configuration from the daemon's
(``sim_cfg``: the true world, e.g. the arm's real mount pose against the
daemon's calibrated one); both must agree on the wire.

The ``oracle`` controller is ``ours`` fed the true future vehicle pose
(:class:`~orion_daemon.sim.oracle.TruthPredictor`, wired to the simulator's
vehicle motion) and trusting it in full: the arm's own limit on that motion.

Compensation is engaged by calling ``daemon.request_mode(Mode.COMPENSATED)``
at the time the scenario's operator flips the "compensate" switch (or at
``engage_at_s``), for every controller but ``"uncompensated"``. The daemon may
refuse (a build without compensated mode does); the refusal is recorded in
:attr:`CosimResult.engage` and the run carries on.

:func:`tip_deviation` scores a run: the tool tip's world-frame displacement
from where it was when compensation engaged (see
:class:`~orion_daemon.sim.deviation.TipDeviation`).
"""

from __future__ import annotations

import asyncio
import dataclasses
import itertools
import math
import os
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any, Literal

import numpy as np

from orion_daemon.config.model import BusConfig, Config
from orion_daemon.core.modes import Mode
from orion_daemon.runtime.clock import Clock, VirtualClock
from orion_daemon.runtime.daemon import Daemon
from orion_daemon.sim.can_sim import CanSimulator
from orion_daemon.sim.deviation import TipDeviation, intended_tool, rotation_angle_deg
from orion_daemon.sim.master import engage_time
from orion_daemon.sim.oracle import TruthPredictor
from orion_daemon.sim.paths import DEFAULT_PLANT
from orion_daemon.sim.plant import PlantParams, load_plant_params
from orion_daemon.sim.scenario import Scenario, build_master
from orion_daemon.sim.simlog import SimLog
from orion_daemon.sim.station_keeping import CouplingLog, StationKeepingParams
from orion_daemon.sim.wire import check_same_wire

ControllerName = Literal["uncompensated", "paper", "ours", "oracle"]
#: Turns the hardware configuration into the one a controller variant runs with.
ConfigOverride = Callable[[Config], Config]
Controller = ControllerName | ConfigOverride
DaemonFactory = Callable[[Config, Clock, Mapping[str, BusConfig]], Daemon]


def _unchanged(cfg: Config) -> Config:
    return cfg


def _full_trust(cfg: Config) -> Config:
    """``ours`` with the trust in the prediction off (full trust): for the truth.

    The trust gain judges a prediction by the fixes that arrive later; fed the
    truth, what it sees is the sensor's own error, stamps off by the
    latency's jitter included, and a gain below 1 there would make the
    oracle a weaker reference than the arm allows.
    """
    return dataclasses.replace(
        cfg, compensation=dataclasses.replace(cfg.compensation, trust_margin=0.0)
    )


@dataclass(frozen=True, slots=True)
class PaperTuning:
    """The seed paper's controller: equation 1's μ/λ and its speed controller's gains.

    One set for every scenario, as in the paper ("the same, previously
    optimized set of μ/λ parameters"); found by ``tools/bench_compensation.py
    --tune-paper`` (a grid search on the benchmark's own objective).
    """

    mu: float
    lam: float
    #: Speed per angle delta of the PD speed controller, 1/s.
    gain: float
    #: Derivative gain of the PD speed controller, s.
    kd: float = 0.05
    #: The paper's prediction timeframe ("roughly one second").
    horizon_s: float = 1.0


#: Result of ``tools/bench_compensation.py --tune-paper`` (see docs/results/README.md).
PAPER_TUNED = PaperTuning(mu=0.2, lam=-0.05, gain=3.0)


def paper_controller(tuning: PaperTuning = PAPER_TUNED) -> ConfigOverride:
    """The seed paper's method on our plant: eq. 1 predictor, eq. 2 target, PD speed output.

    No feed-forward, no prediction smoothing, no rate-bounded IK, no trust or
    outcome gains (the paper had none of them: everything ``ours`` adds is
    reset); the output is the paper's speed controller (joint speed
    proportional to the angle delta), run through the limit-keeping velocity
    stage.
    """

    def paper(cfg: Config) -> Config:
        pp = dataclasses.replace(
            cfg.predictor.paper, mu=tuning.mu, lam=tuning.lam, horizon_s=tuning.horizon_s
        )
        predictor = dataclasses.replace(cfg.predictor, kind="paper", paper=pp)
        comp = dataclasses.replace(
            cfg.compensation,
            feedforward=False,
            prediction_smoothing_s=0.0,
            ik_rate_bound=0.0,
            trust_margin=0.0,
            outcome_margin=0.0,
            resume_s=0.0,
            latch_at_now=False,
            output="proportional",
            proportional_gain=tuning.gain,
            proportional_kd=tuning.kd,
        )
        return dataclasses.replace(cfg, predictor=predictor, compensation=comp)

    return paper


#: Config override per named controller; ``None``: the run never engages compensation.
#: ``"ours"`` is the hardware configuration as shipped (hwconfig/orion7p.yaml);
#: ``"oracle"`` is the same configuration, its predictor replaced by the truth
#: (:data:`TRUTH_FED`) and trusted in full (:func:`_full_trust`).
CONTROLLERS: dict[str, ConfigOverride | None] = {
    "uncompensated": None,
    "paper": paper_controller(),
    "ours": _unchanged,
    "oracle": _full_trust,
}
#: Controllers whose daemon gets the simulator's true vehicle motion as its predictor.
TRUTH_FED = frozenset({"oracle"})


def default_daemon(cfg: Config, clock: Clock, buses: Mapping[str, BusConfig]) -> Daemon:
    return Daemon(cfg, clock, buses=buses)


_run_ids = itertools.count()


def unique_virtual_buses(cfg: Config, prefix: str | None = None) -> dict[str, BusConfig]:
    """Every configured bus on its own virtual channel, named uniquely in this process."""
    tag = prefix or f"cosim{os.getpid()}-{next(_run_ids)}"
    return {
        name: dataclasses.replace(b, interface="virtual", channel=f"{tag}-{name}")
        for name, b in cfg.can.buses.items()
    }


@dataclass(frozen=True, slots=True)
class EngageOutcome:
    """The compensation request and the daemon's answer."""

    t_s: float
    ok: bool
    mode: str
    message: str


@dataclass(frozen=True)
class CosimResult:
    scenario: str
    controller: str
    seed: int
    duration_s: float
    #: When compensation was (or, uncompensated, would have been) engaged; None: never.
    t_engage_s: float | None
    #: The request and the daemon's answer (None: not requested).
    engage: EngageOutcome | None
    log: SimLog
    daemon_snapshot: dict[str, Any]
    sim_stats: dict[str, Any]
    #: Real seconds the run took (not deterministic; everything else is).
    wall_time_s: float
    #: Heartbeats and COMP_MARGIN frames the vehicle side heard, and its station keeping.
    coupling: CouplingLog | None = None

    def deviation(self, t_from: float | None = None) -> TipDeviation:
        """:func:`tip_deviation` from ``t_from`` (default: the engage time, else 0)."""
        if t_from is None:
            t_from = self.t_engage_s if self.t_engage_s is not None else 0.0
        return tip_deviation(self.log, t_from)

    def summary(self) -> dict[str, Any]:
        """Plain data for printing or JSON (no arrays)."""
        return {
            "scenario": self.scenario,
            "controller": self.controller,
            "seed": self.seed,
            "duration_s": self.duration_s,
            "t_engage_s": self.t_engage_s,
            "engage": None if self.engage is None else dataclasses.asdict(self.engage),
            "deviation": self.deviation().as_dict(),
            "sim": self.sim_stats,
            "daemon": {
                k: self.daemon_snapshot.get(k)
                for k in ("mode", "faults", "rejected", "frames", "clamped")
            },
            "wall_time_s": round(self.wall_time_s, 3),
        }


def tip_deviation(log: SimLog, t_from: float, t_to: float | None = None) -> TipDeviation:
    """The tip's world displacement from its position at ``t_from``; RMS and max per axis, cm.

    The reference is the first logged sample at or after ``t_from``; every sample
    in ``[t_from, t_to]`` counts. A moving master's intended motion is not a
    deviation, and the orientation is scored too: see
    :class:`~orion_daemon.sim.deviation.TipDeviation`.
    """
    t_end = math.inf if t_to is None else t_to
    sel = (log.t >= t_from) & (log.t <= t_end)
    if not np.any(sel):
        raise ValueError(
            f"no logged sample in [{t_from}, {t_end}] s (log ends at "
            f"{log.t[-1] if len(log.t) else 'no samples'})"
        )
    p_int, r_int = intended_tool(
        log.vehicle_pose[sel][0], log.master_tool_pos[sel], log.master_tool_rot[sel]
    )
    err = log.tool_pos[sel] - p_int
    d = (err - err[0]) * 100.0
    norm = np.linalg.norm(d, axis=1)
    rms = np.sqrt(np.mean(d * d, axis=0))
    mx = np.max(np.abs(d), axis=0)
    err_rot = log.tool_rot[sel] @ np.swapaxes(r_int, 1, 2)
    angle = rotation_angle_deg(err_rot @ err_rot[0].T)
    return TipDeviation(
        t_from=t_from,
        t_to=float(log.t[sel][-1]),
        samples=int(np.count_nonzero(sel)),
        rms_cm=(float(rms[0]), float(rms[1]), float(rms[2])),
        max_cm=(float(mx[0]), float(mx[1]), float(mx[2])),
        rms_norm_cm=float(np.sqrt(np.mean(norm * norm))),
        max_norm_cm=float(np.max(norm)),
        orient_rms_deg=float(np.sqrt(np.mean(angle * angle))),
        orient_max_deg=float(np.max(angle)),
    )


def _controller(controller: Controller) -> tuple[str, ConfigOverride | None]:
    if isinstance(controller, str):
        if controller not in CONTROLLERS:
            raise ValueError(
                f"controller: got {controller!r}, expected one of {', '.join(CONTROLLERS)} "
                "or a config override"
            )
        return controller, CONTROLLERS[controller]
    return getattr(controller, "__name__", "custom"), controller


def _run_length(scenario: Scenario, duration_s: float | None) -> tuple[Scenario, float]:
    """The run's duration (default: the scenario's), and the scenario made long enough."""
    duration = scenario.duration_s if duration_s is None else float(duration_s)
    if not duration > 0:
        raise ValueError(f"duration_s must be > 0, got {duration}")
    if duration > scenario.duration_s:
        # the drift vehicle is generated for the scenario's duration: make it long enough
        scenario = dataclasses.replace(scenario, duration_s=duration)
    return scenario, duration


def _engage_at(scenario: Scenario, duration: float, engage_at_s: float | None) -> float | None:
    """When compensation is asked for: as given, else the scenario operator's switch."""
    t_engage = (
        engage_at_s if engage_at_s is not None else engage_time(build_master(scenario), duration)
    )
    if t_engage is not None and not 0.0 <= t_engage <= duration:
        raise ValueError(f"engage_at_s must lie in [0, {duration}] s, got {t_engage}")
    return t_engage


def _open_on_one_clock(clock: VirtualClock, daemon: Daemon, sim: CanSimulator) -> None:
    """Open both processes' buses (or neither) and let the clock drain them as it settles."""
    daemon.open()
    try:
        sim.open()
    except BaseException:
        daemon.edge.close()
        raise
    clock.add_pump(daemon.edge.pump)
    clock.add_pump(sim.edge.pump)


def _feed_truth(name: str, daemon: Daemon, sim: CanSimulator) -> None:
    """Replace the daemon's predictor by the simulator's true vehicle motion."""
    if sim.keeper is not None:
        raise ValueError(
            f"controller {name!r} reads the vehicle's future pose, which station keeping "
            "makes depend on frames not sent yet: run it without station keeping"
        )
    ctl = daemon.controller
    ctl.predictor = TruthPredictor(sim.motion, ctl.predictor.lookahead_s, sim.scenario_time)


async def run_cosim_async(
    cfg: Config,
    scenario: Scenario,
    *,
    controller: Controller = "uncompensated",
    duration_s: float | None = None,
    seed: int | None = None,
    engage_at_s: float | None = None,
    plant_params: PlantParams | None = None,
    daemon_factory: DaemonFactory = default_daemon,
    channel_prefix: str | None = None,
    sim_cfg: Config | None = None,
    station_keeping: StationKeepingParams | None = None,
) -> CosimResult:
    """:func:`run_cosim` on the running event loop."""
    wall0 = time.perf_counter()
    name, override = _controller(controller)
    scenario, duration = _run_length(scenario, duration_s)
    run_seed = scenario.seed if seed is None else seed
    world_cfg = cfg if sim_cfg is None else sim_cfg
    if override is not None:
        cfg = override(cfg)
    check_same_wire(cfg, world_cfg)
    t_engage = _engage_at(scenario, duration, engage_at_s)
    plant = plant_params if plant_params is not None else load_plant_params(DEFAULT_PLANT)

    clock = VirtualClock()
    buses = unique_virtual_buses(cfg, channel_prefix)
    daemon = daemon_factory(cfg, clock, buses)
    sim = CanSimulator(
        world_cfg, scenario, plant, clock, buses, run_seed, station_keeping=station_keeping
    )
    if name in TRUTH_FED:
        _feed_truth(name, daemon, sim)
    engage: list[EngageOutcome] = []
    stop = asyncio.Event()
    _open_on_one_clock(clock, daemon, sim)

    async def engage_task(t: float) -> None:
        await clock.sleep_until(t)
        res = daemon.request_mode(Mode.COMPENSATED)
        engage.append(EngageOutcome(clock.now(), res.ok, res.mode.name.lower(), res.message))

    runners = [
        asyncio.create_task(daemon.run(stop, receive=False), name="daemon"),
        asyncio.create_task(sim.run(stop, receive=False), name="sim"),
    ]
    engager = None
    if override is not None and t_engage is not None:
        engager = asyncio.create_task(engage_task(t_engage), name="engage")
    try:
        await clock.run_until(duration)
        snapshot = daemon.snapshot()
    finally:
        stop.set()
        if engager is not None and not engager.done():
            engager.cancel()
        # the daemon ends with a planned stop, which takes virtual time
        await clock.run_down(lambda: all(r.done() for r in runners), 1.0 / cfg.tasks.command_hz)
        # a runner that failed re-raises here; both end on the stop event
        await asyncio.gather(*runners)
        if engager is not None and not engager.cancelled():
            engager.result()
    return CosimResult(
        scenario=scenario.name,
        controller=name,
        seed=run_seed,
        duration_s=duration,
        t_engage_s=t_engage,
        engage=engage[0] if engage else None,
        log=sim.sim_log(),
        daemon_snapshot=snapshot,
        sim_stats=sim.stats(),
        wall_time_s=time.perf_counter() - wall0,
        coupling=sim.coupling_log(),
    )


def run_cosim(
    cfg: Config,
    scenario: Scenario,
    *,
    controller: Controller = "uncompensated",
    duration_s: float | None = None,
    seed: int | None = None,
    engage_at_s: float | None = None,
    plant_params: PlantParams | None = None,
    daemon_factory: DaemonFactory = default_daemon,
    channel_prefix: str | None = None,
    sim_cfg: Config | None = None,
    station_keeping: StationKeepingParams | None = None,
) -> CosimResult:
    """Run the daemon against the simulator for ``duration_s`` of virtual time.

    ``controller``: ``"uncompensated"`` (never engages), ``"paper"``, ``"ours"``,
    ``"oracle"`` (see :data:`CONTROLLERS`) or a config override, which engages.
    ``sim_cfg``: the simulated world's configuration (default ``cfg``), e.g.
    with the arm's true mount pose where ``cfg`` has a calibration error; it
    must agree with ``cfg`` on buses, frames and joints.
    ``duration_s`` defaults to the scenario's, ``seed`` to the scenario's seed,
    ``engage_at_s`` to the scenario operator's first "compensate" switch,
    ``plant_params`` to ``hwconfig/sim_plant.yaml``, ``station_keeping`` to the
    scenario's (``StationKeepingParams(enabled=False)`` turns it off; see
    :mod:`orion_daemon.sim.station_keeping`).
    """
    return asyncio.run(
        run_cosim_async(
            cfg,
            scenario,
            controller=controller,
            duration_s=duration_s,
            seed=seed,
            engage_at_s=engage_at_s,
            plant_params=plant_params,
            daemon_factory=daemon_factory,
            channel_prefix=channel_prefix,
            sim_cfg=sim_cfg,
            station_keeping=station_keeping,
        )
    )
