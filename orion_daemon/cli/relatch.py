"""``orionctl relatch``: take the current tool pose as the new world reference."""

from __future__ import annotations

import argparse
from typing import Any

from orion_daemon.cli import EXIT_OK, Context


def add_subparser(subparsers: Any) -> None:
    p = subparsers.add_parser(
        "relatch", help="re-latch the compensation reference (compensated mode only)"
    )
    p.set_defaults(func=run)


def run(args: argparse.Namespace, ctx: Context) -> int:
    with ctx.client() as client:
        result = client.request("relatch")
    ctx.print(f"relatch: {result['message']} (mode {result['mode']})")
    return EXIT_OK
