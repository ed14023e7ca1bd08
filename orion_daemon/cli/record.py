"""``orionctl record``: every configured bus into one candump log, until stopped.

Listens only (nothing is sent), so it records the daemon's own commands and
heartbeat with everything else. Stops on SIGINT, SIGTERM or ``--duration``,
writing what is still queued before closing the file. See docs/record-replay.md.
"""

from __future__ import annotations

import argparse
from collections.abc import Callable
from pathlib import Path
from typing import Any

from orion_daemon.cli import EXIT_OK, CliError, Context

DEFAULT_CONFIG = Path("/etc/orion-daemon/orion7p.yaml")


def add_subparser(subparsers: Any) -> None:
    p = subparsers.add_parser(
        "record",
        help="record every bus to one candump log (listen only; the daemon need not run)",
        description="Record every configured bus to one candump -L log (python-can's "
        "Logger), each line naming its channel; replay it with orion-replay, play it "
        "onto a bus with canplayer -I, decode it with cantools decode.",
    )
    p.add_argument(
        "--config",
        type=Path,
        default=DEFAULT_CONFIG,
        help=f"hardware configuration YAML (default: {DEFAULT_CONFIG})",
    )
    p.add_argument(
        "--virtual",
        action="store_true",
        help="listen on python-can's in-process virtual bus (orion-<bus> channels)",
    )
    p.add_argument(
        "--channel-map",
        metavar="BUS=CHANNEL,...",
        default=None,
        help="listen on other channels than the config's, e.g. arm=vcan0,nav=vcan1",
    )
    p.add_argument("-o", "--output", type=Path, required=True, help="log file to write (.log)")
    p.add_argument(
        "--duration",
        type=float,
        default=None,
        metavar="S",
        help="stop after S seconds (default: on SIGINT/SIGTERM)",
    )
    p.set_defaults(func=run)


def run(
    args: argparse.Namespace, ctx: Context, *, on_open: Callable[[], None] | None = None
) -> int:
    """``on_open`` is called once the buses and the file are open (tests put traffic there)."""
    import asyncio
    import dataclasses
    import signal

    import structlog

    from orion_daemon.config import load_config
    from orion_daemon.daemon import virtual_buses
    from orion_daemon.errors import BusError, ConfigError
    from orion_daemon.logs import configure_logging
    from orion_daemon.main import override_buses
    from orion_daemon.record import RecordSummary, record_until

    if args.duration is not None and not args.duration > 0:
        raise CliError(f"--duration: got {args.duration:g}, expected a time > 0 s")
    if args.output.suffix != ".log":
        raise CliError(f"-o: got {str(args.output)!r}, expected a candump log named *.log")
    try:
        cfg = load_config(args.config)
        buses = override_buses(cfg, args.channel_map, None)
    except ConfigError as exc:
        raise CliError(str(exc)) from exc
    if args.virtual:
        buses = (
            {n: dataclasses.replace(b, interface="virtual") for n, b in buses.items()}
            if args.channel_map
            else virtual_buses(cfg)
        )
    configure_logging("warning", ctx.err)
    log = structlog.get_logger("orion.record")

    async def main() -> RecordSummary:
        stop = asyncio.Event()
        loop = asyncio.get_running_loop()
        for sig in (signal.SIGINT, signal.SIGTERM):
            loop.add_signal_handler(sig, stop.set)

        def opened() -> None:
            where = ", ".join(f"{n} ({b.interface}:{b.channel})" for n, b in buses.items())
            until = f"for {args.duration:g} s" if args.duration else "until SIGINT/SIGTERM"
            ctx.print(f"recording {where} to {args.output} {until}")
            if on_open is not None:
                on_open()

        try:
            return await record_until(
                buses, args.output, stop, duration_s=args.duration, on_open=opened, log=log
            )
        finally:
            for sig in (signal.SIGINT, signal.SIGTERM):
                loop.remove_signal_handler(sig)

    try:
        summary = asyncio.run(main())
    except BusError as exc:
        raise CliError(str(exc)) from exc
    except OSError as exc:
        raise CliError(f"{args.output}: cannot write: {exc.strerror or exc}") from exc
    per_bus = ", ".join(f"{n} {summary.per_bus.get(n, 0)}" for n in buses)
    errors = f", {summary.bus_errors} bus error(s)" if summary.bus_errors else ""
    ctx.print(
        f"recorded {summary.frames} frames ({per_bus}) in {summary.seconds:.1f} s "
        f"to {summary.path}{errors}"
    )
    return EXIT_OK
