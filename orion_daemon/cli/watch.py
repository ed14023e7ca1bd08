"""``orionctl watch``: a live view of the status, redrawn from the telemetry stream.

On a terminal the view is redrawn in place on the alternate screen (plain ANSI,
no curses dependency) and Ctrl-C leaves it with the terminal as it was. Off a
terminal, or with ``--once``/``--frames``, frames are printed one after the
other, separated by a blank line.
"""

from __future__ import annotations

import argparse
from typing import Any

from orion_daemon.cli import EXIT_OK, EXIT_USAGE, Context
from orion_daemon.cli.status import render_status

MIN_HZ, MAX_HZ = 0.1, 50.0  # what the daemon accepts (protocol limits)
ENTER = "\x1b[?1049h\x1b[?25l"  # alternate screen, hide the cursor
LEAVE = "\x1b[?25h\x1b[?1049l"  # show the cursor, back to the normal screen
HOME = "\x1b[H"
CLEAR_LINE = "\x1b[K"
CLEAR_BELOW = "\x1b[J"


def add_subparser(subparsers: Any) -> None:
    p = subparsers.add_parser("watch", help="live status view (Ctrl-C to leave)")
    p.add_argument(
        "--rate", type=float, default=2.0, help=f"frames per second, {MIN_HZ:g}..{MAX_HZ:g}"
    )
    p.add_argument("--once", action="store_true", help="print one frame and exit")
    p.add_argument("--frames", type=int, default=None, help="exit after this many frames")
    p.set_defaults(func=run)


def frame(ctx: Context, rate_hz: float, seq: int, snap: dict[str, Any]) -> list[str]:
    header = f"orion-daemon at {ctx.socket}  {rate_hz:g} Hz  frame {seq}"
    return [header, "", *render_status(snap)]


def run(args: argparse.Namespace, ctx: Context) -> int:
    if not MIN_HZ <= args.rate <= MAX_HZ:
        ctx.err.write(
            f"orionctl: error: --rate: got {args.rate:g}, expected {MIN_HZ:g}..{MAX_HZ:g} Hz\n"
        )
        return EXIT_USAGE
    limit = 1 if args.once else args.frames
    if limit is not None and limit < 1:
        ctx.err.write(f"orionctl: error: --frames: got {limit}, expected at least 1\n")
        return EXIT_USAGE
    live = limit is None and ctx.out.isatty()
    shown = 0
    with ctx.client() as client:
        stream = client.telemetry(args.rate)
        if live:
            ctx.out.write(ENTER)
        try:
            for event in stream:
                lines = frame(ctx, args.rate, int(event.get("seq", shown)), event["result"])
                if live:
                    body = "".join(line + CLEAR_LINE + "\n" for line in lines)
                    ctx.out.write(HOME + body + CLEAR_BELOW)
                    ctx.out.flush()
                else:
                    ctx.print(*([""] if shown else []), *lines)
                shown += 1
                if limit is not None and shown >= limit:
                    break
        except KeyboardInterrupt:
            pass  # the way out of a live view
        finally:
            if live:
                ctx.out.write(LEAVE)
                ctx.out.flush()
    return EXIT_OK
