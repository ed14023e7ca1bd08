"""``orion-viz``: the daemon's telemetry in Foxglove, live (WebSocket) and/or as MCAP.

A separate process, so the real-time daemon carries no visualization server:
it subscribes to the daemon's ``subscribe`` stream on the control socket
(whose per-client queue drops the oldest samples, so this viewer can never
slow the daemon), does the forward kinematics itself, and publishes with
``foxglove-sdk``: a Foxglove WebSocket server on 127.0.0.1:8765 by default
(``--listen HOST:PORT``; ``--no-server`` for none) and/or an MCAP file
(``--mcap FILE``). If the daemon goes away it reconnects once a second, unless
``--exit-on-disconnect``.

With ``--can`` it also reads the configured CAN buses (``--channel-map``,
``--interface`` as for the daemon), receive-only: every frame is published
decoded (:mod:`orion_daemon.viz.can_input`); ``--no-daemon`` then shows the
buses alone, with no daemon to subscribe to.
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import json
import signal
import sys
from pathlib import Path
from typing import Any

import structlog

from orion_daemon import __version__
from orion_daemon.core.errors import BusError, ConfigError
from orion_daemon.runtime.logs import configure_logging

DEFAULT_SOCKET = Path("/run/orion-daemon/control.sock")
DEFAULT_CONFIG = Path("/etc/orion-daemon/orion7p.yaml")
_PACKAGE_CONFIG = Path(__file__).resolve().parents[1] / "hwconfig" / "orion7p.yaml"
DEFAULT_LISTEN = "127.0.0.1:8765"
EXIT_OK, EXIT_FAILURE, EXIT_USAGE, EXIT_NO_DAEMON = 0, 1, 2, 3


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="orion-viz",
        description="Show orion-daemon's telemetry in Foxglove (WebSocket server and/or MCAP).",
    )
    p.add_argument(
        "--socket",
        type=Path,
        default=None,
        help=f"daemon control socket (default: $ORION_SOCKET, else {DEFAULT_SOCKET})",
    )
    p.add_argument(
        "--config",
        type=Path,
        default=None,
        help=f"hardware configuration for the arm model (default: {DEFAULT_CONFIG}, "
        "else the one shipped in the package)",
    )
    p.add_argument(
        "--listen",
        default=DEFAULT_LISTEN,
        metavar="HOST:PORT",
        help=f"Foxglove WebSocket address (default {DEFAULT_LISTEN}; port 0: any free)",
    )
    p.add_argument("--no-server", action="store_true", help="serve no WebSocket (MCAP only)")
    p.add_argument(
        "--mcap", type=Path, default=None, metavar="FILE", help="record to this MCAP file"
    )
    p.add_argument(
        "--can",
        action="store_true",
        help="also read the configured CAN buses, receive-only, and publish every frame decoded",
    )
    p.add_argument(
        "--channel-map",
        default=None,
        metavar="BUS=CHANNEL,...",
        help="with --can: put buses on other channels (e.g. arm=vcan0,nav=vcan1)",
    )
    p.add_argument("--interface", default=None, help="with --can: python-can interface for all")
    p.add_argument(
        "--no-daemon",
        action="store_true",
        help="do not subscribe to the daemon (needs --can: the buses alone)",
    )
    p.add_argument("--rate", type=float, default=20.0, help="samples per second (0.1 to 50)")
    p.add_argument("--queue", type=int, default=32, help="daemon-side queue length (1 to 256)")
    p.add_argument("--duration", type=float, default=None, help="stop after this many seconds")
    p.add_argument(
        "--exit-on-disconnect",
        action="store_true",
        help="stop when the daemon closes the connection instead of reconnecting",
    )
    p.add_argument("--log-level", choices=["debug", "info", "warning", "error"], default="info")
    p.add_argument("--version", action="version", version=f"orion-viz {__version__}")
    return p  # fmt: skip


def parse_listen(text: str) -> tuple[str, int]:
    host, sep, port = text.rpartition(":")
    if not sep or not host or not port.isdigit() or not 0 <= int(port) <= 65535:
        raise ValueError(f"--listen: got {text!r}, expected HOST:PORT (e.g. {DEFAULT_LISTEN})")
    return host.strip("[]"), int(port)


async def subscribe(
    path: Path, rate: float, queue: int, on_sample: Any, log: Any, stop: asyncio.Event
) -> str:
    """Read one connection's samples into ``on_sample``; returns why it ended."""
    reader, writer = await asyncio.open_unix_connection(str(path), limit=1 << 22)
    try:
        req = {"v": 1, "id": 1, "cmd": "subscribe", "rate_hz": rate, "queue": queue}
        writer.write(json.dumps(req).encode() + b"\n")
        await writer.drain()
        while not stop.is_set():
            read = asyncio.ensure_future(reader.readline())
            halt = asyncio.ensure_future(stop.wait())
            done, _ = await asyncio.wait({read, halt}, return_when=asyncio.FIRST_COMPLETED)
            if read not in done:
                read.cancel()
                return "stopped"
            halt.cancel()
            line = read.result()
            if not line:
                return "daemon closed the connection"
            msg = json.loads(line)
            if msg.get("event") == "sample":
                on_sample(msg)
            elif msg.get("id") == 1 and msg.get("ok") is False:
                raise ConfigError(f"subscribe refused: {msg['error']['message']}")
            elif msg.get("id") == 1:
                log.info("viz_subscribed", **msg["result"])
        return "stopped"
    finally:
        writer.close()


async def run(args: argparse.Namespace, log: Any) -> int:
    import os

    import foxglove

    from orion_daemon.can.codec import Codec
    from orion_daemon.config.load import load_config
    from orion_daemon.config.overrides import override_buses
    from orion_daemon.viz.can_input import CanInput
    from orion_daemon.viz.geometry import ArmChain
    from orion_daemon.viz.publish import Publisher

    socket_path = args.socket or Path(os.environ.get("ORION_SOCKET", DEFAULT_SOCKET))
    cfg = load_config(args.config)
    context = foxglove.Context()
    publisher = Publisher(ArmChain.from_config(cfg), context, codec=Codec.from_config(cfg))
    can_input = None
    if args.can:
        buses = override_buses(cfg, args.channel_map, args.interface)
        can_input = CanInput(buses, publisher.publish_frame, log)
    server = writer = None
    if not args.no_server:
        host, port = parse_listen(args.listen)
        server = foxglove.start_server(name="orion-viz", host=host, port=port, context=context)
        log.info("viz_listening", host=host, port=server.port, url=f"ws://{host}:{server.port}")
    if args.mcap is not None:
        writer = foxglove.open_mcap(args.mcap, allow_overwrite=True, context=context)
        log.info("viz_recording", mcap=str(args.mcap))
    stop = asyncio.Event()
    loop = asyncio.get_running_loop()
    for sig in (signal.SIGINT, signal.SIGTERM):
        loop.add_signal_handler(sig, stop.set)
    if args.duration is not None:
        loop.call_later(args.duration, stop.set)
    try:
        if can_input is not None:
            can_input.start(loop)
            log.info("viz_can", buses={n: f"{b.interface}:{b.channel}" for n, b in buses.items()})
        if args.no_daemon:
            await stop.wait()
        while not stop.is_set():
            try:
                why = await subscribe(
                    socket_path, args.rate, args.queue, publisher.publish, log, stop
                )
            except (FileNotFoundError, ConnectionRefusedError) as exc:
                why = f"daemon not reachable at {socket_path}: {exc.strerror or exc}"
            log.info("viz_disconnected", reason=why, samples=publisher.published)
            if stop.is_set() or args.exit_on_disconnect:
                break
            with contextlib.suppress(TimeoutError):
                await asyncio.wait_for(stop.wait(), 1.0)
    finally:
        if can_input is not None:
            can_input.close()
        if writer is not None:
            writer.close()
        if server is not None:
            server.stop()
        can = {} if can_input is None else {"can_frames": can_input.received}
        log.info("viz_stopped", samples=publisher.published, **can)
    return EXIT_OK


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    if args.config is None:
        args.config = DEFAULT_CONFIG if DEFAULT_CONFIG.exists() else _PACKAGE_CONFIG
    configure_logging(args.log_level)
    log = structlog.get_logger("orion.viz")
    if not 0.1 <= args.rate <= 50.0 or not 1 <= args.queue <= 256:
        print("orion-viz: error: --rate must be in [0.1, 50], --queue in [1, 256]", file=sys.stderr)
        return EXIT_USAGE
    if args.no_daemon and not args.can:
        print("orion-viz: error: --no-daemon needs --can (nothing to show)", file=sys.stderr)
        return EXIT_USAGE
    if (args.channel_map or args.interface) and not args.can:
        print("orion-viz: error: --channel-map and --interface need --can", file=sys.stderr)
        return EXIT_USAGE
    if args.no_server and args.mcap is None:
        print("orion-viz: error: --no-server needs --mcap (nothing to do)", file=sys.stderr)
        return EXIT_USAGE
    try:
        parse_listen(args.listen)
        return asyncio.run(run(args, log))
    except (ConfigError, ValueError) as exc:
        print(f"orion-viz: error: {exc}", file=sys.stderr)
        return EXIT_USAGE
    except BusError as exc:
        print(f"orion-viz: error: {exc}", file=sys.stderr)
        return EXIT_FAILURE
    except KeyboardInterrupt:
        return EXIT_OK


if __name__ == "__main__":
    sys.exit(main())
