"""``orionctl record``: every configured bus into one candump log, until stopped.

Listens only (nothing is sent), so it records the daemon's own commands and
heartbeat with everything else. Stops on SIGINT, SIGTERM or ``--duration``,
writing what is still queued before closing the file. See docs/record-replay.md.

orionctl itself stays standard-library only (it must start fast and run where
the daemon's numerical stack is not installed): the recording runs in a child
process, ``python -m orion_daemon.replay.record_cmd``, which opens the buses.
Its output is passed through and SIGINT/SIGTERM are forwarded to it.
"""

from __future__ import annotations

import argparse
import signal
import subprocess
import sys
from pathlib import Path
from types import FrameType
from typing import Any

from orion_daemon.cli import Context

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
    p.add_argument(
        "--mcap",
        type=Path,
        default=None,
        metavar="FILE",
        help="also write the recording to FILE as MCAP, raw frames and DBC-decoded signals "
        "(opens in Foxglove)",
    )
    p.set_defaults(func=run)


def _child_argv(args: argparse.Namespace) -> list[str]:
    argv = [sys.executable, "-m", "orion_daemon.replay.record_cmd", "--config", str(args.config)]
    argv += ["-o", str(args.output)]
    if args.virtual:
        argv.append("--virtual")
    if args.channel_map is not None:
        argv += ["--channel-map", args.channel_map]
    if args.duration is not None:
        argv += ["--duration", repr(args.duration)]
    if args.mcap is not None:
        argv += ["--mcap", str(args.mcap)]
    return argv


def run(args: argparse.Namespace, ctx: Context) -> int:
    """Run the recorder as a child process; its exit code is ours."""
    child = subprocess.Popen(
        _child_argv(args), stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True
    )

    def forward(signum: int, frame: FrameType | None) -> None:
        child.send_signal(signum)

    previous = {sig: signal.signal(sig, forward) for sig in (signal.SIGINT, signal.SIGTERM)}
    try:
        assert child.stdout is not None
        assert child.stderr is not None
        for line in child.stdout:
            ctx.out.write(line)
            ctx.out.flush()
        ctx.err.write(child.stderr.read())
        return child.wait()
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, handler)
