"""The recorder behind ``orionctl record`` (run as ``python -m orion_daemon.replay.record_cmd``).

orionctl parses the user's command line and runs this module in a child
process with the same options, so that orionctl itself imports nothing but the
standard library. Errors are one ``orionctl: error: …`` line on stderr, exit 1.
"""

from __future__ import annotations

import argparse
import asyncio
import dataclasses
import signal
import sys
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import TextIO

import structlog

from orion_daemon.config.load import load_config
from orion_daemon.config.overrides import override_buses, virtual_buses
from orion_daemon.core.errors import BusError, ConfigError, OrionError
from orion_daemon.replay.recorder import RecordSummary, record_until
from orion_daemon.runtime.logs import configure_logging

EXIT_OK = 0
EXIT_FAILED = 1


class RecordError(OrionError):
    """A recording that cannot start or could not be written."""


def build_parser() -> argparse.ArgumentParser:
    """The options orionctl passes on (its own ``record`` parser documents them)."""
    p = argparse.ArgumentParser(prog="orionctl record")
    p.add_argument("--config", type=Path, required=True)
    p.add_argument("--virtual", action="store_true")
    p.add_argument("--channel-map", default=None)
    p.add_argument("-o", "--output", type=Path, required=True)
    p.add_argument("--duration", type=float, default=None)
    p.add_argument("--mcap", type=Path, default=None)
    return p


def run(
    args: argparse.Namespace,
    out: TextIO,
    err: TextIO,
    *,
    on_open: Callable[[], None] | None = None,
) -> int:
    """``on_open`` is called once the buses and the file are open (tests put traffic there)."""

    def say(line: str) -> None:
        out.write(line + "\n")
        out.flush()

    if args.duration is not None and not args.duration > 0:
        raise RecordError(f"--duration: got {args.duration:g}, expected a time > 0 s")
    if args.output.suffix != ".log":
        raise RecordError(f"-o: got {str(args.output)!r}, expected a candump log named *.log")
    try:
        cfg = load_config(args.config)
        buses = override_buses(cfg, args.channel_map, None)
    except ConfigError as exc:
        raise RecordError(str(exc)) from exc
    if args.virtual:
        buses = (
            {n: dataclasses.replace(b, interface="virtual") for n, b in buses.items()}
            if args.channel_map
            else virtual_buses(cfg)
        )
    configure_logging("warning", err)
    log = structlog.get_logger("orion.record")

    async def main() -> RecordSummary:
        stop = asyncio.Event()
        loop = asyncio.get_running_loop()
        for sig in (signal.SIGINT, signal.SIGTERM):
            loop.add_signal_handler(sig, stop.set)

        def opened() -> None:
            where = ", ".join(f"{n} ({b.interface}:{b.channel})" for n, b in buses.items())
            until = f"for {args.duration:g} s" if args.duration else "until SIGINT/SIGTERM"
            say(f"recording {where} to {args.output} {until}")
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
        raise RecordError(str(exc)) from exc
    except OSError as exc:
        raise RecordError(f"{args.output}: cannot write: {exc.strerror or exc}") from exc
    per_bus = ", ".join(f"{n} {summary.per_bus.get(n, 0)}" for n in buses)
    errors = f", {summary.bus_errors} bus error(s)" if summary.bus_errors else ""
    say(
        f"recorded {summary.frames} frames ({per_bus}) in {summary.seconds:.1f} s "
        f"to {summary.path}{errors}"
    )
    if args.mcap is not None:
        from orion_daemon.can.logfile import read_log
        from orion_daemon.can.mcap_log import log_to_mcap

        # From the finished candump log: the recording path itself stays as it
        # was (and as fast), and the MCAP holds exactly what the log holds.
        counts = log_to_mcap(read_log(args.output), cfg.can.dbc, args.mcap)
        raw = sum(n for t, n in counts.items() if t.endswith("/frames"))
        say(f"wrote {raw} frames, raw and decoded ({len(counts)} topics), to {args.mcap}")
    return EXIT_OK


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        return run(args, sys.stdout, sys.stderr)
    except RecordError as exc:
        print(f"orionctl: error: {exc}", file=sys.stderr)
        return EXIT_FAILED


if __name__ == "__main__":
    sys.exit(main())
