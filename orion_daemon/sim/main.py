"""``orion-sim``: the simulated master arm, arm and navigation, in virtual or real time.

Two ways to run:

* ``orion-sim --scenario X --inprocess [--controller ours|paper|oracle|uncompensated] [--json]``
  runs the daemon and the simulator together in virtual time (a 60 s scenario
  takes seconds) and prints the true tool-tip deviation, uncompensated against
  the chosen controller;
* ``orion-sim --config hwconfig/orion7p.yaml --scenario X [--channel-map arm=vcan0,nav=vcan1]
  [--interface socketcan] [--duration S]`` runs the simulator alone on real
  buses in real time, for a real ``orion-daemon`` process to run against. It
  logs the true tip deviation so far periodically and a summary at the end;
  SIGINT/SIGTERM stop it cleanly.

``--list`` lists the scenarios; ``--log-csv PATH`` writes the ground-truth time
series. ``--station-keeping`` / ``--no-station-keeping`` turn the vehicle's
station keeping on COMP_MARGIN on or off in any mode (default: the scenario's
``station_keeping`` key; :mod:`orion_daemon.sim.station_keeping`).
"""

from __future__ import annotations

import argparse
import asyncio
import dataclasses
import json
import math
import signal
import sys
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import structlog

from orion_daemon.config.load import load_config
from orion_daemon.config.model import Config
from orion_daemon.config.overrides import override_buses
from orion_daemon.core.errors import BusError, ConfigError
from orion_daemon.runtime.clock import MonotonicClock
from orion_daemon.runtime.logs import configure_logging
from orion_daemon.sim.can_sim import DEFAULT_LOG_RATE_HZ, CanSimulator
from orion_daemon.sim.deviation import TipDeviation
from orion_daemon.sim.paths import DEFAULT_CONFIG, DEFAULT_PLANT, SCENARIOS
from orion_daemon.sim.plant import PlantParams, load_plant_params
from orion_daemon.sim.scenario import Scenario, list_scenarios, load_scenario
from orion_daemon.sim.simlog import SimLog
from orion_daemon.sim.station_keeping import StationKeepingParams

DEFAULT_SCENARIOS = SCENARIOS
CONTROLLER_CHOICES = ("ours", "paper", "oracle", "uncompensated")

EXIT_OK = 0
EXIT_FAILURE = 1
EXIT_CONFIG = 2
EXIT_BUS = 3


class UsageError(Exception):
    """A command-line value that cannot be used (exit 2)."""


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="orion-sim",
        description="Simulated Orion 7P arm, master arm and navigation for orion-daemon.",
    )
    p.add_argument("--scenario", help="scenario YAML file, or the name of one in --scenario-dir")
    p.add_argument(
        "--scenario-dir",
        type=Path,
        default=DEFAULT_SCENARIOS,
        help=f"where scenario names are looked up (default: {DEFAULT_SCENARIOS})",
    )
    p.add_argument("--list", action="store_true", help="list the scenarios and exit")
    p.add_argument(
        "--config",
        type=Path,
        default=DEFAULT_CONFIG,
        help=f"hardware configuration YAML (default: {DEFAULT_CONFIG})",
    )
    p.add_argument(
        "--plant",
        type=Path,
        default=DEFAULT_PLANT,
        help=f"simulated plant parameters (default: {DEFAULT_PLANT})",
    )
    p.add_argument("--seed", type=int, default=None, help="random seed (default: the scenario's)")
    p.add_argument(
        "--duration",
        type=float,
        default=None,
        help="seconds to run (default: the scenario's duration)",
    )
    p.add_argument(
        "--log-csv",
        type=Path,
        default=None,
        help="write the ground-truth time series to this CSV file",
    )
    p.add_argument("--log-level", choices=["debug", "info", "warning", "error"], default=None)
    p.add_argument(
        "--station-keeping",
        action=argparse.BooleanOptionalAction,
        default=None,
        help="the vehicle re-centres itself on the daemon's COMP_MARGIN (default: as the "
        "scenario's station_keeping key says; its parameters, else the defaults)",
    )
    g = p.add_argument_group("in-process co-simulation (virtual time)")
    g.add_argument(
        "--inprocess",
        action="store_true",
        help="run the daemon and the simulator together in virtual time",
    )
    g.add_argument(
        "--controller",
        choices=CONTROLLER_CHOICES,
        default="ours",
        help="controller compared against the uncompensated run (default: ours)",
    )
    g.add_argument(
        "--engage-at",
        type=float,
        default=None,
        help="engage compensation at this time, s (default: the scenario's switch)",
    )
    g.add_argument("--json", action="store_true", help="print the results as JSON")
    _add_realtime_args(p)
    return p


def _add_realtime_args(p: argparse.ArgumentParser) -> None:
    """The real-time modes' options: the daemon alongside (--live), or real buses."""
    lv = p.add_argument_group("real time, daemon and simulator in one process (no CAN needed)")
    lv.add_argument(
        "--live",
        type=Path,
        default=None,
        metavar="SOCKET",
        help="run the daemon too, on the virtual bus, serving its control socket at SOCKET "
        "(for orionctl and orion-viz); --engage-at applies",
    )
    r = p.add_argument_group("real time, on real buses")
    r.add_argument(
        "--channel-map",
        default=None,
        help="bus channels, e.g. arm=vcan0,nav=vcan1 (default: the config's)",
    )
    r.add_argument(
        "--interface",
        default=None,
        help="python-can interface for every bus, e.g. socketcan (default: the config's)",
    )
    r.add_argument(
        "--report-every",
        type=float,
        default=5.0,
        help="seconds between progress log lines (default: 5)",
    )
    r.add_argument(
        "--truth-hz",
        type=_positive_hz,
        default=DEFAULT_LOG_RATE_HZ,
        help=f"ground-truth sample rate (tip deviation, --log-csv), Hz "
        f"(default: {DEFAULT_LOG_RATE_HZ:g}); lower it where CPU is scarce",
    )


# ------------------------------------------------------------------------------ helpers
def resolve_scenario(arg: str, directory: Path) -> Path:
    path = Path(arg)
    if path.is_file():
        return path
    named = directory / f"{arg}.yaml"
    if named.is_file():
        return named
    known = ", ".join(p.stem for p in list_scenarios(directory)) or "none"
    raise UsageError(f"--scenario: got {arg!r}, expected a scenario file or one of: {known}")


def with_station_keeping(scenario: Scenario, enabled: bool | None) -> Scenario:
    """The scenario with its station keeping turned on or off (None: as it is)."""
    if enabled is None:
        return scenario
    params = scenario.station_keeping or StationKeepingParams()
    return dataclasses.replace(
        scenario, station_keeping=dataclasses.replace(params, enabled=enabled)
    )


def _fmt_dev(label: str, dev: TipDeviation, wall: float | None) -> str:
    cells = [
        *dev.rms_cm,
        *dev.max_cm,
        dev.rms_norm_cm,
        dev.max_norm_cm,
        dev.orient_rms_deg,
        dev.orient_max_deg,
    ]
    tail = f" {wall:8.2f}" if wall is not None else ""
    return f"{label:<15}" + "".join(f" {c:7.2f}" for c in cells) + tail


DEV_HEADER = (
    f"{'':<15} {'rms x':>7} {'rms y':>7} {'rms z':>7} {'max x':>7} {'max y':>7} {'max z':>7}"
    f" {'|d|rms':>7} {'|d|max':>7} {'°rms':>7} {'°max':>7}"
)


def list_text(directory: Path) -> str:
    lines = []
    for path in list_scenarios(directory):
        try:
            s = load_scenario(path)
        except ConfigError as exc:
            lines.append(f"{path.stem:<28} (invalid: {exc})")
            continue
        lines.append(f"{s.name:<28} {s.duration_s:6.0f} s  {s.vehicle.type:<12} {s.description}")
    return "\n".join(lines)


# ------------------------------------------------------------------------------ modes
def run_inprocess(
    cfg: Config, scenario: Scenario, plant: PlantParams, args: argparse.Namespace
) -> int:
    from orion_daemon.sim.cosim import ControllerName, CosimResult, run_cosim

    controllers: list[ControllerName] = ["uncompensated"]
    if args.controller != "uncompensated":
        controllers.append(args.controller)
    results: dict[str, CosimResult] = {}
    for controller in controllers:
        results[controller] = run_cosim(
            cfg,
            scenario,
            controller=controller,
            duration_s=args.duration,
            seed=args.seed,
            engage_at_s=args.engage_at,
            plant_params=plant,
        )
    chosen = results[controllers[-1]]
    if args.log_csv is not None:
        chosen.log.to_csv(args.log_csv)
    # every run is scored from the same instant: when the chosen controller engaged
    t_from = chosen.t_engage_s if chosen.t_engage_s is not None else 0.0
    if args.json:
        out: dict[str, Any] = {"scenario": scenario.name, "t_from": t_from, "runs": {}}
        for name, res in results.items():
            summary = res.summary()
            summary["deviation"] = res.deviation(t_from).as_dict()
            out["runs"][name] = summary
        print(json.dumps(out, indent=2))
        return EXIT_OK
    print(
        f"scenario {scenario.name}: {chosen.duration_s:g} s virtual time, seed {chosen.seed}; "
        f"true tool-tip deviation from t = {t_from:g} s [cm; orientation °]"
    )
    print(DEV_HEADER + f" {'real s':>8}")
    for name, res in results.items():
        print(_fmt_dev(name, res.deviation(t_from), res.wall_time_s))
    for name, res in results.items():
        if res.engage is not None and not res.engage.ok:
            print(
                f"note: {name}: compensation refused at t = {res.engage.t_s:g} s: "
                f"{res.engage.message}"
            )
        rejected = res.sim_stats["rejected"]
        if rejected:
            print(f"note: {name}: the arm rejected command frames: {rejected}")
    return EXIT_OK


async def _serve_realtime(sim: CanSimulator, duration: float | None, log: Any) -> None:
    stop = asyncio.Event()
    loop = asyncio.get_running_loop()
    for sig in (signal.SIGINT, signal.SIGTERM):
        loop.add_signal_handler(sig, _on_signal, stop, sig, log)
    try:
        await sim.run(stop, receive=True, until_s=duration)
    finally:
        for sig in (signal.SIGINT, signal.SIGTERM):
            loop.remove_signal_handler(sig)


def _on_signal(stop: asyncio.Event, sig: signal.Signals, log: Any) -> None:
    log.info("signal_received", signal=sig.name)
    stop.set()


def _positive_hz(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"got {text!r}, expected a rate in Hz") from None
    if not value > 0.0:
        raise argparse.ArgumentTypeError(f"got {text}, expected a rate > 0 Hz")
    return value


def run_realtime(
    cfg: Config, scenario: Scenario, plant: PlantParams, args: argparse.Namespace
) -> int:
    buses = override_buses(cfg, args.channel_map, args.interface)
    log = structlog.get_logger("orion.sim")
    report = args.report_every if args.report_every and args.report_every > 0 else None
    sim = CanSimulator(
        cfg,
        scenario,
        plant,
        MonotonicClock(),
        buses,
        args.seed,
        log_rate_hz=args.truth_hz,
        progress_s=report,
        log=log,
    )
    sim.open()
    asyncio.run(_serve_realtime(sim, args.duration or scenario.duration_s, log))
    sim_log = sim.sim_log()
    dev = sim.deviation.result()
    log.info(
        "sim_summary",
        scenario=scenario.name,
        t=round(float(sim_log.t[-1]), 3) if len(sim_log.t) else 0.0,
        deviation=None if dev is None else dev.as_dict(),
        **sim.stats(),
    )
    if args.log_csv is not None:
        sim_log.to_csv(args.log_csv)
    print(realtime_summary(scenario, sim_log, dev, sim.stats()))
    return EXIT_OK


def realtime_summary(
    scenario: Scenario, log: SimLog, dev: TipDeviation | None, stats: Mapping[str, Any]
) -> str:
    t_end = float(log.t[-1]) if len(log.t) else 0.0
    lines = [
        f"orion-sim {scenario.name}: {t_end:.1f} s, {stats['command_halves_applied']} "
        f"command halves applied, rejected {stats['rejected'] or 'none'}, "
        f"watchdog holds {stats['watchdog_holds']}"
    ]
    if dev is None:
        lines.append("tip deviation: no samples after the engage time")
    else:
        lines.append(f"true tool-tip deviation from t = {dev.t_from:g} s [cm; orientation °]")
        lines.append(DEV_HEADER)
        lines.append(_fmt_dev("this run", dev, None))
    return "\n".join(lines)


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        if args.list:
            print(list_text(args.scenario_dir))
            return EXIT_OK
        if args.scenario is None:
            raise UsageError("--scenario is required (see --list)")
        if args.duration is not None and not (math.isfinite(args.duration) and args.duration > 0):
            raise UsageError(f"--duration: got {args.duration}, expected a time > 0 s")
        scenario = load_scenario(resolve_scenario(args.scenario, args.scenario_dir))
        if args.duration is not None and args.duration > scenario.duration_s:
            scenario = dataclasses.replace(scenario, duration_s=args.duration)
        scenario = with_station_keeping(scenario, args.station_keeping)
        sk = scenario.station_keeping
        if args.inprocess and args.controller == "oracle" and sk is not None and sk.enabled:
            raise UsageError(
                "--controller oracle reads the vehicle's future pose: not with station keeping"
            )
        duration = args.duration or scenario.duration_s
        if args.engage_at is not None and not 0.0 <= args.engage_at <= duration:
            raise UsageError(
                f"--engage-at: got {args.engage_at}, expected a time in [0, {duration}] s"
            )
        cfg = load_config(args.config)
        plant = load_plant_params(args.plant)
    except (ConfigError, UsageError) as exc:
        print(f"orion-sim: error: {exc}", file=sys.stderr)
        return EXIT_CONFIG
    configure_logging(args.log_level or ("warning" if args.inprocess else cfg.logging.level))
    try:
        if args.inprocess:
            return run_inprocess(cfg, scenario, plant, args)
        if args.live is not None:
            from orion_daemon.sim.live import run_live

            return asyncio.run(
                run_live(
                    cfg, scenario, plant, args.live, duration_s=duration, seed=args.seed,
                    engage_at_s=args.engage_at,
                )
            )  # fmt: skip
        return run_realtime(cfg, scenario, plant, args)
    except (ConfigError, UsageError) as exc:
        print(f"orion-sim: error: {exc}", file=sys.stderr)
        return EXIT_CONFIG
    except BusError as exc:
        structlog.get_logger("orion.sim").error("bus_open_failed", error=str(exc))
        print(f"orion-sim: error: {exc}", file=sys.stderr)
        return EXIT_BUS


if __name__ == "__main__":
    sys.exit(main())
