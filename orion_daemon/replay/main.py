"""``orion-replay``: a recorded log's inputs through a real daemon in virtual time.

Writes the command frames the daemon produced to a candump log and, with
``--compare``, checks them frame by frame against the recorded ones. See
docs/record-replay.md for the time origin, mode changes and tolerances.

Exit codes: 0 replayed (and matched), 1 ``--compare`` found a mismatch,
2 bad command line or an unusable config or log (one ``error:`` line).
"""

from __future__ import annotations

import argparse
import sys
import traceback
from pathlib import Path
from typing import Any, TextIO

from orion_daemon import __version__

PROG = "orion-replay"
EXIT_OK = 0
EXIT_MISMATCH = 1
EXIT_USAGE = 2


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog=PROG,
        description="Replay a recorded candump log's input frames through orion-daemon "
        "in virtual time and write (and optionally compare) the command frames it sends.",
        epilog="exit codes: 0 ok, 1 --compare found a mismatch, 2 usage or unusable input",
    )
    p.add_argument("--config", type=Path, required=True, help="hardware configuration YAML")
    p.add_argument("--log", type=Path, required=True, help="recorded log (candump -L, .log)")
    p.add_argument(
        "-o", "--output", type=Path, default=None, help="write the produced frames here (.log)"
    )
    p.add_argument(
        "--channel-map",
        metavar="BUS=CHANNEL,...",
        default=None,
        help="which log channel each bus was recorded on (default: the config's channels, "
        "and orion-<bus>), e.g. arm=vcan0,nav=vcan1",
    )
    p.add_argument(
        "--origin",
        default="auto",
        metavar="auto|first|SECONDS",
        help="when the recorded daemon started, on the log's time base (default auto: "
        "from its first heartbeat if the log has it, else the log's first frame)",
    )
    p.add_argument(
        "--with-status",
        action="store_true",
        help="also write and compare DAEMON_STATUS frames",
    )
    p.add_argument("--compare", action="store_true", help="diff against the recorded frames")
    p.add_argument(
        "--tolerance-lsb",
        type=int,
        default=None,
        metavar="N",
        help="compare decoded signals within N quantisation steps (joint LSB 0.0002 rad), "
        "Mode exactly, ignoring Counter and CRC (default: exact payload bytes)",
    )
    p.add_argument(
        "--time-tolerance",
        type=float,
        default=None,
        metavar="S",
        help="largest time difference of a matching frame pair (default: one command period)",
    )
    p.add_argument(
        "--mcap",
        type=Path,
        default=None,
        metavar="FILE",
        help="write the run to FILE as MCAP: the log's input frames and the produced "
        "command frames, raw and DBC-decoded (opens in Foxglove)",
    )
    p.add_argument("--debug", action="store_true", help="show tracebacks and daemon logs")
    p.add_argument("--version", action="version", version=f"{PROG} {__version__}")
    return p


class _Usage(Exception):
    pass


def write_mcap(path: Path, cfg: Any, log: Any, produced: Any) -> int:
    """The replayed run as MCAP: inputs under ``/can/<channel>``, produced frames under
    ``/replay/<channel>`` (so recorded and replayed commands can be plotted together)."""
    import dataclasses

    from orion_daemon.can.mcap_log import CanMcap, McapJson
    from orion_daemon.replay.log import US

    out = McapJson(path)
    try:
        can_out = CanMcap(out, cfg.can.dbc)
        frames = [(f.us, f, "") for f in log.inputs()]
        frames += [(f.us, f, "replay/") for f in produced]
        frames.sort(key=lambda x: x[0])
        for us, f, prefix in frames:
            channel = prefix + log.channel_of.get(f.bus, f.bus)
            can_out.frame(dataclasses.replace(f.frame, t=us / US), channel)
    finally:
        out.close()
    return len(frames)


def run(args: argparse.Namespace, out: TextIO, err: TextIO) -> int:
    from orion_daemon.can.codec import Codec
    from orion_daemon.config.load import load_config
    from orion_daemon.replay.compare import compare
    from orion_daemon.replay.log import US, load_log, parse_channel_map, resolve_origin
    from orion_daemon.replay.replay import replay, write_frames
    from orion_daemon.runtime.logs import configure_logging

    if args.tolerance_lsb is not None and args.tolerance_lsb < 0:
        raise _Usage(f"--tolerance-lsb: got {args.tolerance_lsb}, expected N >= 0")
    if args.time_tolerance is not None and not args.time_tolerance >= 0:
        raise _Usage(f"--time-tolerance: got {args.time_tolerance:g}, expected S >= 0")
    configure_logging("debug" if args.debug else "warning", err)
    cfg = load_config(args.config)
    mapping = parse_channel_map(args.channel_map, cfg) if args.channel_map else None
    log = load_log(args.log, cfg, mapping)
    origin, why = resolve_origin(log, cfg, args.origin)
    result = replay(cfg, log, origin_us=origin, with_status=args.with_status)

    def p(line: str) -> None:
        out.write(line + "\n")

    p(
        f"replayed {result.log_seconds:.3f} s of log ({result.inputs} input frames) in "
        f"{result.wall_seconds:.2f} s ({result.speed:.1f} s of log per s), origin "
        f"{result.origin_us / US:.6f} ({why})"
    )
    for ev in result.mode_events:
        state = "ok" if ev.ok else "REFUSED"
        p(f"mode at {ev.t_s:.6f} s: {ev.target} ({ev.source}) {state}: {ev.message}")
    if args.output is not None:
        n = write_frames(args.output, result.produced)
        p(f"wrote {n} frames to {args.output}")
    if args.mcap is not None:
        n = write_mcap(args.mcap, cfg, log, result.produced)
        p(f"wrote {n} frames, raw and decoded, to {args.mcap}")
    if not args.compare:
        return EXIT_OK
    codec = Codec.from_config(cfg)
    tol = args.time_tolerance if args.time_tolerance is not None else 1.0 / cfg.tasks.command_hz
    recorded = [f for f in log.outputs(with_status=args.with_status, codec=codec)]
    recorded = [f for f in recorded if f.us >= result.origin_us]
    cmp = compare(
        recorded,
        result.produced,
        codec,
        result.origin_us,
        tolerance_lsb=args.tolerance_lsb,
        time_tolerance_s=tol,
    )
    for line in cmp.summary_lines():
        p(line)
    return EXIT_OK if cmp.ok else EXIT_MISMATCH


def main(
    argv: list[str] | None = None, *, stdout: TextIO | None = None, stderr: TextIO | None = None
) -> int:
    from orion_daemon.core.errors import OrionError

    out = stdout if stdout is not None else sys.stdout
    err = stderr if stderr is not None else sys.stderr
    parser = build_parser()
    try:
        args = parser.parse_args(argv)
    except SystemExit as exc:  # --help, --version or a usage error, already printed
        return exc.code if isinstance(exc.code, int) else EXIT_USAGE
    try:
        return run(args, out, err)
    except (_Usage, OrionError) as exc:
        if args.debug:
            traceback.print_exc(file=err)
        err.write(f"{PROG}: error: {exc}\n")
        return EXIT_USAGE
    except OSError as exc:
        if args.debug:
            traceback.print_exc(file=err)
        err.write(f"{PROG}: error: {exc}\n")
        return EXIT_USAGE


if __name__ == "__main__":
    sys.exit(main())
