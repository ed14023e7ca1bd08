"""``orionctl param get|set|list``: the daemon's tunable parameters."""

from __future__ import annotations

import argparse
import json
from typing import Any

from orion_daemon.cli import EXIT_OK, Context


def add_subparser(subparsers: Any) -> None:
    p = subparsers.add_parser("param", help="get, set or list tunable parameters")
    sub = p.add_subparsers(dest="param_command", metavar="ACTION", required=True)
    get = sub.add_parser("get", help="print one parameter")
    get.add_argument("name")
    get.set_defaults(func=run_get)
    set_ = sub.add_parser(
        "set", help="set one parameter (the daemon validates it against its range)"
    )
    set_.add_argument("name")
    set_.add_argument("value", help='a JSON value (0.5, true, "name"); anything else is a string')
    set_.set_defaults(func=run_set)
    list_ = sub.add_parser("list", help="every parameter with its value and range")
    list_.set_defaults(func=run_list)


def parse_value(text: str) -> Any:
    """JSON if it parses (numbers, true/false, quoted strings), else the text itself."""
    try:
        return json.loads(text)
    except json.JSONDecodeError:
        return text


def show(value: Any) -> str:
    return json.dumps(value)


def run_get(args: argparse.Namespace, ctx: Context) -> int:
    with ctx.client() as client:
        result = client.request("param_get", name=args.name)
    ctx.print(f"{result['name']} = {show(result['value'])}")
    return EXIT_OK


def run_set(args: argparse.Namespace, ctx: Context) -> int:
    with ctx.client() as client:
        result = client.request("param_set", name=args.name, value=parse_value(args.value))
    ctx.print(f"{result['name']}: {show(result['previous'])} -> {show(result['value'])}")
    return EXIT_OK


def run_list(args: argparse.Namespace, ctx: Context) -> int:
    with ctx.client() as client:
        params: list[dict[str, Any]] = client.request("param_list")["params"]
    if not params:
        ctx.print("no tunable parameters")
        return EXIT_OK
    rows = [("name", "value", "range", "doc")] + [
        (p["name"], show(p["value"]), str(p["range"]), str(p["doc"])) for p in params
    ]
    widths = [max(len(r[i]) for r in rows) for i in range(3)]
    ctx.print(
        *(
            f"{r[0]:<{widths[0]}}  {r[1]:<{widths[1]}}  {r[2]:<{widths[2]}}  {r[3]}".rstrip()
            for r in rows
        )
    )
    return EXIT_OK
