"""``orionctl`` entry point: global options, subcommand discovery, one-line errors."""

from __future__ import annotations

import argparse
import importlib
import sys
import traceback
from pathlib import Path
from typing import Any, TextIO

from orion_daemon import __version__
from orion_daemon.cli import (
    DEFAULT_SOCKET,
    DEFAULT_TIMEOUT_S,
    EXIT_OK,
    EXIT_USAGE,
    SOCKET_ENV,
    CliError,
    Context,
    default_socket,
)

PROG = "orionctl"
EXIT_INTERRUPTED = 130  # the shell's convention for a SIGINT


def parser_class(out: TextIO, err: TextIO) -> type[argparse.ArgumentParser]:
    """An ArgumentParser class printing to the streams main() was given.

    A class rather than an instance option so nested subparsers, which argparse
    creates as ``type(parent)()``, print to the same streams.
    """

    class Parser(argparse.ArgumentParser):
        def _print_message(self, message: str, file: Any = None) -> None:
            # Every argparse output (help, usage, errors, --version) goes through here.
            if message:
                (err if file is sys.stderr else out).write(message)

    return Parser


#: The modules of this package that define ``add_subparser``, by name. Listed,
#: not discovered: ``pkgutil.iter_modules`` imports ``inspect``. Without it and
#: ``dataclasses``, ``orionctl --help`` took 74 ms median against 85 ms (20 fresh
#: interpreters each, this machine). tests/test_orionctl.py checks the list.
SUBCOMMANDS = ("mode", "param", "record", "relatch", "reset", "status", "watch")


def subcommand_modules() -> list[Any]:
    """Every subcommand module (:data:`SUBCOMMANDS`), imported."""
    return [importlib.import_module(f"orion_daemon.cli.{name}") for name in SUBCOMMANDS]


def build_parser(out: TextIO, err: TextIO) -> argparse.ArgumentParser:
    cls = parser_class(out, err)
    p = cls(
        prog=PROG,
        description="Control and inspect a running orion-daemon over its local socket.",
        epilog="exit codes: 0 ok, 1 refused or request error, 2 usage, 3 daemon not running, "
        "4 permission denied on the socket, 5 protocol error or timeout",
    )
    p.add_argument(
        "--socket",
        type=Path,
        default=None,
        help=f"control socket (default: ${SOCKET_ENV} or {DEFAULT_SOCKET})",
    )
    p.add_argument(
        "--timeout",
        type=float,
        default=DEFAULT_TIMEOUT_S,
        help=f"seconds to wait for the daemon (default: {DEFAULT_TIMEOUT_S:g})",
    )
    p.add_argument("--debug", action="store_true", help="show tracebacks on errors")
    p.add_argument("--version", action="version", version=f"{PROG} {__version__}")
    subparsers = p.add_subparsers(
        title="commands", dest="command", metavar="COMMAND", parser_class=cls
    )
    subparsers.required = True
    for mod in subcommand_modules():
        mod.add_subparser(subparsers)
    return p


def main(
    argv: list[str] | None = None, *, stdout: TextIO | None = None, stderr: TextIO | None = None
) -> int:
    out = stdout if stdout is not None else sys.stdout
    err = stderr if stderr is not None else sys.stderr
    parser = build_parser(out, err)
    try:
        args = parser.parse_args(argv)
    except SystemExit as exc:  # --help, --version or a usage error, already printed
        return exc.code if isinstance(exc.code, int) else EXIT_USAGE
    if not args.timeout > 0:
        parser.print_usage(err)
        err.write(f"{PROG}: error: --timeout: got {args.timeout:g}, expected a time > 0 s\n")
        return EXIT_USAGE
    ctx = Context(
        socket=args.socket or default_socket(),
        timeout=args.timeout,
        out=out,
        err=err,
        debug=args.debug,
    )
    try:
        code: int = args.func(args, ctx)
    except CliError as exc:
        if args.debug:
            traceback.print_exc(file=err)
        err.write(f"{PROG}: error: {exc.message}\n")
        return exc.exit_code
    except KeyboardInterrupt:  # Ctrl-C outside a live view: no traceback
        return EXIT_INTERRUPTED
    except BrokenPipeError:  # `orionctl status | head`: the reader left, nothing to say
        return EXIT_OK
    return code


if __name__ == "__main__":
    sys.exit(main())
