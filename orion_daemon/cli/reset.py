"""``orionctl reset``: clear a latched fault (the daemon lands in hold)."""

from __future__ import annotations

import argparse
from typing import Any

from orion_daemon.cli import EXIT_OK, Context


def add_subparser(subparsers: Any) -> None:
    p = subparsers.add_parser("reset", help="reset a latched fault (the arm then holds)")
    p.set_defaults(func=run)


def run(args: argparse.Namespace, ctx: Context) -> int:
    with ctx.client() as client:
        result = client.request("reset")
    ctx.print(f"reset: {result['message']} (mode {result['mode']})")
    return EXIT_OK
