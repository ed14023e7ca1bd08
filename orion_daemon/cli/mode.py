"""``orionctl mode bypass|compensated|hold``: ask the daemon for a mode transition."""

from __future__ import annotations

import argparse
from typing import Any

from orion_daemon.cli import EXIT_OK, Context

MODES = ("bypass", "compensated", "hold")


def add_subparser(subparsers: Any) -> None:
    p = subparsers.add_parser(
        "mode", help="request a mode (the daemon checks the transition and its guards)"
    )
    p.add_argument("mode", choices=MODES)
    p.set_defaults(func=run)


def run(args: argparse.Namespace, ctx: Context) -> int:
    with ctx.client() as client:
        result = client.request("mode", mode=args.mode)
    ctx.print(f"mode: {result['previous']} -> {result['mode']}")
    return EXIT_OK
