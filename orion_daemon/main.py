"""``orion-daemon``: the service's entry point and the package's composition root.

It loads the configuration, cross-checks it against the DBC and the URDF
(:func:`check_hardware`), wires the daemon, its CAN edge and its control
socket together and runs them. ``--demo`` runs the daemon against the
simulator (:mod:`orion_daemon.sim.demo`).
"""

from __future__ import annotations

import argparse
import asyncio
import dataclasses
import gc
import signal
import sys
from pathlib import Path

import structlog

from orion_daemon import __version__
from orion_daemon.config.load import load_config
from orion_daemon.config.model import Config
from orion_daemon.config.overrides import override_buses
from orion_daemon.core.errors import BusError, ConfigError
from orion_daemon.runtime.clock import MonotonicClock, precise_event_loop
from orion_daemon.runtime.logs import configure_logging

DEFAULT_CONFIG = Path("/etc/orion-daemon/orion7p.yaml")

EXIT_OK = 0
EXIT_CONFIG = 2
EXIT_BUS = 3
EXIT_FAILURE = 1


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="orion-daemon",
        description="Vehicle-motion compensation daemon for the Orion 7P manipulator.",
    )
    p.add_argument(
        "--config",
        type=Path,
        default=DEFAULT_CONFIG,
        help=f"hardware configuration YAML (default: {DEFAULT_CONFIG})",
    )
    p.add_argument(
        "--check",
        action="store_true",
        help="validate the config, DBC and URDF, print a summary and exit",
    )
    p.add_argument(
        "--virtual",
        action="store_true",
        help="map every bus onto python-can's in-process virtual bus",
    )
    p.add_argument(
        "--channel-map",
        default=None,
        metavar="BUS=CHANNEL,...",
        help="override bus channels, e.g. arm=vcan0,nav=vcan1",
    )
    p.add_argument(
        "--interface",
        default=None,
        help="python-can interface for every bus (overrides the config)",
    )
    p.add_argument(
        "--demo",
        action="store_true",
        help="run against the built-in simulator on the virtual bus and print results",
    )
    p.add_argument(
        "--duration",
        type=float,
        default=None,
        help="stop after this many seconds (default: run until SIGINT/SIGTERM)",
    )
    p.add_argument(
        "--socket",
        type=Path,
        default=None,
        help="control socket path (overrides control.socket in the config)",
    )
    p.add_argument("--log-level", choices=["debug", "info", "warning", "error"], default=None)
    p.add_argument("--version", action="version", version=f"orion-daemon {__version__}")
    return p


def check_hardware(cfg: Config) -> None:
    """Cross-check a loaded configuration against its DBC and URDF; ConfigError naming the file.

    The DBC must define every frame the config names, with the signals the codec
    needs and ranges covering the joint limits; the URDF must define the
    configured joints, in order, and the tool frame.
    """
    from orion_daemon.can.codec import Codec
    from orion_daemon.motion.kinematics import load_arm_model

    Codec.from_config(cfg)
    load_arm_model(cfg.arm.urdf, cfg.arm.joint_names, cfg.arm.tool_frame)


def summary(cfg: Config) -> str:
    """Human-readable summary printed by ``--check``."""
    from orion_daemon.can.codec import Codec

    codec = Codec.from_config(cfg)
    lines = [f"config OK: {cfg.source}", f"  DBC  {cfg.can.dbc}", f"  URDF {cfg.arm.urdf}"]
    lines.append("  buses:")
    for name, b in cfg.can.buses.items():
        lines.append(f"    {name:<8} {b.interface}:{b.channel} @ {b.bitrate} bit/s")
    lines.append(f"  frames ({len(codec.specs)}):")
    for role, spec in codec.specs.items():
        bus = cfg.can.bus_of_role(role)
        lines.append(f"    {spec.frame_id:#05x} {spec.name:<14} {role:<13} bus {bus}")
    lines.append("  joints (rad, rad/s, rad/s², rad/s³):")
    for j in cfg.arm.joints:
        lines.append(
            f"    {j.name:<9} [{j.min:+.4f}, {j.max:+.4f}]  v {j.velocity:.3f}  "
            f"a {j.acceleration:.3f}  j {j.jerk:.3f}"
        )
    t = cfg.tasks
    lines.append(
        f"  tasks: command {t.command_hz:g} Hz, compensation {t.compensation_hz:g} Hz, "
        f"predictor {t.predictor_hz:g} Hz, status {t.status_hz:g} Hz, margin {t.margin_hz:g} Hz"
    )
    return "\n".join(lines)


async def _serve(cfg: Config, args: argparse.Namespace) -> int:
    from orion_daemon.config.overrides import virtual_buses
    from orion_daemon.control.server import ControlServer
    from orion_daemon.runtime.daemon import Daemon
    from orion_daemon.runtime.notify import SystemdNotifier

    log = structlog.get_logger("orion.daemon")
    buses = (
        virtual_buses(cfg)
        if args.virtual
        else override_buses(cfg, args.channel_map, args.interface)
    )
    clock = MonotonicClock()
    notifier = SystemdNotifier(log=log.bind(component="notify"))
    daemon = Daemon(cfg, clock, buses=buses, log=log, notifier=notifier, stagger=True)
    stop = asyncio.Event()
    loop = asyncio.get_running_loop()
    for sig in (signal.SIGINT, signal.SIGTERM):
        loop.add_signal_handler(sig, _on_signal, stop, sig, log)
    if args.duration is not None:
        loop.call_later(args.duration, stop.set)
    control_cfg = cfg.control
    if args.socket is not None:
        control_cfg = dataclasses.replace(control_cfg, socket=args.socket)
    server = ControlServer(daemon, control_cfg, clock, log.bind(component="control"))
    daemon.snapshot_sources["control"] = server.stats
    daemon.open()
    try:
        await server.start()  # a bad socket path fails start-up here, before READY
    except BaseException:
        daemon.edge.close()
        raise
    # Objects that live for the whole run need no cycle collection; freezing them
    # keeps the collector's pauses short on the control path. Start-up garbage is
    # collected first (frozen, it would never be), and the freeze ends with the
    # run: the daemon sits in reference cycles, and objects still frozen at
    # interpreter exit are never freed (nanobind then reports every ruckig
    # object as leaked on stderr).
    gc.collect()
    gc.freeze()
    try:
        await daemon.run(stop, services=[server.serve])
    finally:
        gc.unfreeze()
        daemon.snapshot_sources.clear()  # the server <-> daemon cycle
    notifier.close()
    return EXIT_OK


def _on_signal(stop: asyncio.Event, sig: signal.Signals, log: structlog.BoundLogger) -> None:
    log.info("signal_received", signal=sig.name)
    stop.set()


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    if args.demo:
        from orion_daemon.sim.demo import run_demo

        return run_demo(args.config if args.config != DEFAULT_CONFIG else None, args.duration)
    try:
        cfg = load_config(args.config)
    except ConfigError as exc:
        print(f"orion-daemon: error: {exc}", file=sys.stderr)
        return EXIT_CONFIG
    if args.check:
        try:
            check_hardware(cfg)
        except ConfigError as exc:
            print(f"orion-daemon: error: {exc}", file=sys.stderr)
            return EXIT_CONFIG
        print(summary(cfg))
        return EXIT_OK
    configure_logging(args.log_level or cfg.logging.level)
    try:
        with asyncio.Runner(loop_factory=precise_event_loop) as runner:
            return runner.run(_serve(cfg, args))
    except BusError as exc:
        structlog.get_logger("orion.daemon").error("bus_open_failed", error=str(exc))
        print(f"orion-daemon: error: {exc}", file=sys.stderr)
        return EXIT_BUS
    except ConfigError as exc:  # e.g. the control socket path is unusable
        structlog.get_logger("orion.daemon").error("startup_failed", error=str(exc))
        print(f"orion-daemon: error: {exc}", file=sys.stderr)
        return EXIT_CONFIG
    finally:
        # The run's objects are unreachable now but for their cycles: free them
        # while the interpreter is whole, not at its teardown.
        gc.collect()


if __name__ == "__main__":
    sys.exit(main())
