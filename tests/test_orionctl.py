"""orionctl against a daemon running in this process, over a real Unix socket.

The CLI's ``main(argv, stdout=, stderr=)`` runs in a worker thread while the
event loop serves the socket; the daemon runs on the virtual clock, so nothing
in a snapshot changes unless a test advances time, and the output can be
compared exactly. Process-level behaviour (exit status of the real entry
point, another user's permissions, Ctrl-C in a live view) runs orionctl as a
subprocess.
"""

from __future__ import annotations

import asyncio
import contextlib
import io
import json
import os
import pty
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
from collections.abc import AsyncIterator, Iterator
from pathlib import Path
from typing import Any

import pytest

from orion_daemon.cli import DEFAULT_SOCKET, default_socket
from orion_daemon.cli.main import main
from orion_daemon.cli.status import render_status
from orion_daemon.cli.watch import LEAVE
from orion_daemon.config.model import ControlConfig
from orion_daemon.config.tunables import TunableSpec
from orion_daemon.control.server import ControlServer
from orion_daemon.core.modes import Mode
from orion_daemon.runtime.daemon import Daemon
from orion_daemon.runtime.params import ParamRegistry, Tunable
from orion_daemon.runtime.timing import Histogram
from tests.harness import Harness, load_test_config

REPO = Path(__file__).resolve().parents[1]
NOBODY = 65534


@pytest.fixture
def sock_path() -> Iterator[Path]:
    d = Path(tempfile.mkdtemp(prefix="orion-ctl-", dir="/tmp"))
    yield d / "control.sock"
    shutil.rmtree(d, ignore_errors=True)


class ProbeDaemon(Daemon):
    """The daemon with a parameter set of its own, so listings are exact."""

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        self.probe: dict[str, Any] = {"gain": 0.25, "shape": "sine"}
        self.probe_params = ParamRegistry()
        self.probe_params.register(
            Tunable(
                TunableSpec("probe_gain", "test", "gain", "a test gain", low=0.0, high=1.0),
                get=lambda: self.probe["gain"],
                apply=lambda v: self.probe.__setitem__("gain", v),
            )
        )
        self.probe_params.register(
            Tunable(
                TunableSpec(
                    "probe_shape",
                    "test",
                    "shape",
                    "a test choice",
                    kind=str,
                    choices=("sine", "square"),
                ),
                get=lambda: self.probe["shape"],
                apply=lambda v: self.probe.__setitem__("shape", v),
            )
        )

    def params(self) -> ParamRegistry:
        return self.probe_params


@contextlib.asynccontextmanager
async def daemon_at(
    prefix: str, path: Path, **control: Any
) -> AsyncIterator[tuple[Harness, ControlServer]]:
    async with Harness(load_test_config(), prefix, daemon_cls=ProbeDaemon) as h:
        server = ControlServer(h.daemon, ControlConfig(socket=path, **control), h.clock)
        await server.start()
        task = asyncio.create_task(server.serve())
        try:
            yield h, server
        finally:
            task.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await task


async def orionctl(
    path: Path | None, *argv: str, out: io.StringIO | None = None
) -> tuple[int, str, str]:
    """Run ``orionctl --socket PATH ARGV...``; (exit code, stdout, stderr)."""
    stdout, stderr = out or io.StringIO(), io.StringIO()
    args = (["--socket", str(path)] if path is not None else []) + list(argv)
    code = await asyncio.to_thread(main, args, stdout=stdout, stderr=stderr)
    return code, stdout.getvalue(), stderr.getvalue()


async def idle(server: ControlServer) -> None:
    """Wait until the server has seen every earlier connection close."""
    for _ in range(100_000):
        if server.stats()["clients"] == 0:
            return
        await asyncio.sleep(0)
    raise AssertionError("a connection never closed")


def probe(h: Harness) -> ProbeDaemon:
    assert isinstance(h.daemon, ProbeDaemon)
    return h.daemon


def fixed_timing(h: Harness) -> None:
    """Replace the measured compute times (real CPU time) with known ones."""
    for t in h.daemon.timing.values():
        t.compute = Histogram()
        for x in (10e-6, 12e-6, 30e-6):
            t.compute.add(x)


def give_inputs(h: Harness) -> None:
    h.peer.send("arm", "feedback_a", [0.1, 0.8, -0.9])
    h.peer.send("arm", "feedback_b", [0.0, 0.4, 0.0])
    h.peer.send("arm", "feedback_aux", [0.02, 0.0])
    h.peer.send("arm", "master_aux", [0.02, 0.0, 1.0])  # deadman pressed


# ---------------------------------------------------------------- layout
SNAPSHOT: dict[str, Any] = {
    "mode": "compensated",
    "faults": ["FEEDBACK_STALE", "COMP_SATURATED"],
    "fault_reason": None,
    "input_age_s": {"master": 0.0123, "feedback": 0.25, "nav": None},
    "rejected": {"bad_crc": 2, "counter_skip": 0, "unknown_id": 1},
    "frames": {"received": 120, "accepted": 117, "sent": 300, "tx_errors": 0, "bus_errors": 1},
    "clamped": {"azimuth": 0, "shoulder": 3, "elbow": 0, "roll": 0, "pitch": 0, "wrist": 12},
    "command_q": [0.1, -0.25, 1.0, 0.0, 0.5, -3.14159],
    "saturated": True,
    "margin": {
        "margin_mm": {"x": 399.4, "y": 645.2, "z": 12.0},
        "margin_deg": {"roll": 60.0, "pitch": 26.14, "yaw": 18.99},
        "closest": "-z",
        "correction_mm": [-96.3, 52.8, 196.6],
    },
    "predictor": {
        "name": "kalman",
        "ready": True,
        "engaged": True,
        "blend": 0.75,
        "residual_rms": [0.0123, 0.004, None, 0.001, 0.0025, 0.01],
    },
    "control": {
        "clients": 2,
        "requests": 40,
        "rejected": {"malformed": 1, "too_large": 0, "unknown_command": 2},
        "refused_busy": 0,
        "dropped_slow": 1,
    },
    "tasks": {
        "command": {
            "period_s": 0.01,
            "ticks": 1000,
            "overruns": 2,
            "lateness": {"n": 1000, "p99_us": 251.2, "max_us": 900.0},
            "compute": {"n": 1000, "p50_us": 12.6, "p99_us": 50.1, "max_us": 40.0},
        },
        "status": {
            "period_s": 0.1,
            "ticks": 100,
            "overruns": 0,
            "lateness": {"n": 100, "p99_us": 1.0, "max_us": 0.0},
            "compute": {"n": 100, "p50_us": 63.1, "p99_us": 199.5, "max_us": 210.0},
        },
    },
}

EXPECTED_LAYOUT = """\
mode          compensated
faults        FEEDBACK_STALE COMP_SATURATED
fault reason  -
inputs           age s  state
  master         0.012  ok
  feedback       0.250  stale
  nav                -  ok
predictor     kalman  ready yes  engaged yes  blend 0.75
residual rms  x 0.0123  y 0.0040  z -  roll 0.0010  pitch 0.0025  yaw 0.0100
saturated     yes
margin        x/y/z 399/645/12 mm  roll/pitch/yaw 60.0/26.1/19.0°  closest -z  corr -96/+53/+197 mm
clamped       azimuth 0  shoulder 3  elbow 0  roll 0  pitch 0  wrist 12
command q     +0.1000 -0.2500 +1.0000 +0.0000 +0.5000 -3.1416
frames        received 120  accepted 117  sent 300  tx errors 0  bus errors 1
rejected      total 3  bad_crc 2  unknown_id 1
control       clients 2  requests 40  rejected 3  busy 0  dropped 1
tasks            ticks  overruns  period ms  late p99 ms  cpu p50 us  cpu p99 us  cpu max us
  command         1000         2      10.00        0.251        12.6        40.0        40.0
  status           100         0     100.00        0.001        63.1       199.5       210.0"""


def test_status_layout_is_fixed_and_aligned() -> None:
    assert "\n".join(render_status(SNAPSHOT)) == EXPECTED_LAYOUT


def test_status_layout_without_predictor_or_control() -> None:
    snap = {k: v for k, v in SNAPSHOT.items() if k not in ("predictor", "control", "saturated")}
    lines = render_status(snap)
    assert lines[7:10] == [
        "predictor     -",
        "residual rms  -",
        "saturated     yes",  # from the COMP_SATURATED fault bit
    ]
    assert not any(line.startswith("control") for line in lines)


def test_every_subcommand_module_is_listed() -> None:
    """``SUBCOMMANDS`` is a list, not a discovery (start-up time): it must name
    every module of the package that defines ``add_subparser``, and only those."""
    import importlib
    import pkgutil

    import orion_daemon.cli as package
    from orion_daemon.cli.main import SUBCOMMANDS

    found = sorted(
        info.name
        for info in pkgutil.iter_modules(package.__path__)
        if hasattr(importlib.import_module(f"orion_daemon.cli.{info.name}"), "add_subparser")
    )
    assert list(SUBCOMMANDS) == found


def test_orionctl_starts_without_the_heavy_modules() -> None:
    """A fresh interpreter running ``orionctl --help`` imports none of the
    daemon's numerical stack and neither ``dataclasses`` nor ``inspect``."""
    probe = (
        "import sys; from orion_daemon.cli.main import main\n"
        "try:\n    main(['--help'])\nexcept SystemExit:\n    pass\n"
        "heavy = ('numpy', 'pinocchio', 'can', 'cantools', 'structlog', 'yaml', 'ruckig',"
        " 'dataclasses', 'inspect')\n"
        "print(sorted(m for m in heavy if m in sys.modules), file=sys.stderr)"
    )
    out = subprocess.run(
        [sys.executable, "-c", probe], capture_output=True, text=True, check=True, cwd=REPO
    )
    assert out.stderr.strip() == "[]"


def test_default_socket_is_the_daemons_default(monkeypatch: pytest.MonkeyPatch) -> None:
    assert ControlConfig().socket == DEFAULT_SOCKET
    monkeypatch.delenv("ORION_SOCKET", raising=False)
    assert default_socket() == DEFAULT_SOCKET
    monkeypatch.setenv("ORION_SOCKET", "/tmp/elsewhere.sock")
    assert default_socket() == Path("/tmp/elsewhere.sock")


# ---------------------------------------------------------------- against a daemon
async def test_status_against_the_daemon(channel_prefix: str, sock_path: Path) -> None:
    async with daemon_at(channel_prefix, sock_path) as (h, _):
        give_inputs(h)
        await h.advance(0.45)
        h.peer.send("arm", "master_a", [0.1, 0.8, -0.9])
        h.peer.send("arm", "master_b", [0.0, 0.4, 0.0])
        h.peer.send("arm", "master_aux", [0.02, 0.0, 1.0])
        await h.advance(0.05)
        fixed_timing(h)
        code, out, err = await orionctl(sock_path, "status")
        assert (code, err) == (0, "")
        lines = out.splitlines()
        faults = " ".join(h.daemon.snapshot()["faults"])
        assert "MASTER_STALE" not in faults
        assert "FEEDBACK_STALE" in faults
        expected = [
            "mode          bypass",
            f"faults        {faults}",
            "fault reason  -",
            "inputs           age s  state",
            "  master         0.050  ok",
            "  feedback       0.500  stale",
            "  nav                -  stale",
            "residual rms  x -  y -  z -  roll -  pitch -  yaw -",
            "saturated     no",
            "margin        -",
            "clamped       azimuth 0  shoulder 0  elbow 0  roll 0  pitch 0  wrist 0",
            "command q     +0.1000 +0.8000 -0.9000 +0.0000 +0.4000 +0.0000",
            "rejected      none",
            "control       clients 1  requests 1  rejected 0  busy 0  dropped 0",
            "tasks            ticks  overruns  period ms  late p99 ms"
            "  cpu p50 us  cpu p99 us  cpu max us",
            "  command           50         0      10.00        0.001"
            "        12.6        30.0        30.0",
            "  status             5         0     100.00        0.001"
            "        12.6        30.0        30.0",
        ]
        assert [line for line in lines if line in expected] == expected


async def test_status_json_is_the_result_object(channel_prefix: str, sock_path: Path) -> None:
    async with daemon_at(channel_prefix, sock_path) as (h, _):
        await h.advance(0.2)
        code, out, err = await orionctl(sock_path, "status", "--json")
        assert (code, err) == (0, "")
        result = json.loads(out)
        assert out == json.dumps(result, indent=2) + "\n"
        snap = json.loads(json.dumps(h.daemon.snapshot()))  # the clock has not moved since
        # the GC figures move between the two reads; tests/test_control.py checks them
        assert {k: v for k, v in result.items() if k not in ("control", "gc")} == {
            k: v for k, v in snap.items() if k != "gc"
        }
        assert result["control"]["requests"] == 1


async def test_mode_change_and_refused_transition(channel_prefix: str, sock_path: Path) -> None:
    async with daemon_at(channel_prefix, sock_path) as (h, server):
        give_inputs(h)
        await h.advance(0.05)
        assert await orionctl(sock_path, "mode", "hold") == (0, "mode: bypass -> hold\n", "")
        assert h.daemon.mode == Mode.HOLD
        await idle(server)
        # No navigation ever arrived: the daemon refuses, and says why.
        reason = h.daemon.guard(Mode.COMPENSATED)
        assert reason is not None
        assert await orionctl(sock_path, "mode", "compensated") == (
            1,
            "",
            f"orionctl: error: refused: {reason}\n",
        )
        assert await orionctl(sock_path, "mode", "bypass") == (0, "mode: hold -> bypass\n", "")


async def test_reset_and_relatch(channel_prefix: str, sock_path: Path) -> None:
    async with daemon_at(channel_prefix, sock_path) as (h, _):
        assert await orionctl(sock_path, "reset") == (
            1,
            "",
            "orionctl: error: refused: no fault is latched\n",
        )
        give_inputs(h)
        await h.advance(0.05)
        h.daemon.latch_fault("test fault")
        assert await orionctl(sock_path, "reset") == (
            0,
            "reset: fault reset; holding (mode hold)\n",
            "",
        )
        refusal = h.daemon.relatch()
        assert not refusal.ok
        assert await orionctl(sock_path, "relatch") == (
            1,
            "",
            f"orionctl: error: refused: {refusal.message}\n",
        )


async def test_param_commands(channel_prefix: str, sock_path: Path) -> None:
    async with daemon_at(channel_prefix, sock_path) as (h, _):
        assert await orionctl(sock_path, "param", "list") == (
            0,
            "name         value   range                   doc\n"
            "probe_gain   0.25    a number in [0.0, 1.0]  a test gain\n"
            'probe_shape  "sine"  one of sine, square     a test choice\n',
            "",
        )
        assert await orionctl(sock_path, "param", "get", "probe_gain") == (
            0,
            "probe_gain = 0.25\n",
            "",
        )
        assert await orionctl(sock_path, "param", "set", "probe_gain", "0.75") == (
            0,
            "probe_gain: 0.25 -> 0.75\n",
            "",
        )
        assert probe(h).probe["gain"] == 0.75
        # Not JSON: sent as a string, which the registry names in its refusal.
        assert await orionctl(sock_path, "param", "set", "probe_shape", "square") == (
            0,
            'probe_shape: "sine" -> "square"\n',
            "",
        )
        assert await orionctl(sock_path, "param", "set", "probe_gain", "2") == (
            1,
            "",
            "orionctl: error: probe_gain: got 2, expected a number in [0.0, 1.0]\n",
        )
        assert await orionctl(sock_path, "param", "set", "probe_gain", "high") == (
            1,
            "",
            "orionctl: error: probe_gain: got 'high', expected a number in [0.0, 1.0]\n",
        )
        assert await orionctl(sock_path, "param", "set", "probe_shape", "triangle") == (
            1,
            "",
            "orionctl: error: probe_shape: got 'triangle', expected one of sine, square\n",
        )
        assert await orionctl(sock_path, "param", "get", "nope") == (
            1,
            "",
            "orionctl: error: nope: no such parameter (known: probe_gain, probe_shape)\n",
        )
        assert probe(h).probe == {"gain": 0.75, "shape": "square"}


async def test_param_list_when_there_are_none(channel_prefix: str, sock_path: Path) -> None:
    async with daemon_at(channel_prefix, sock_path) as (h, _):
        probe(h).probe_params = ParamRegistry()
        assert await orionctl(sock_path, "param", "list") == (0, "no tunable parameters\n", "")


async def test_watch_once_prints_one_plain_frame(channel_prefix: str, sock_path: Path) -> None:
    async with daemon_at(channel_prefix, sock_path) as (h, server):
        give_inputs(h)
        await h.advance(0.3)
        fixed_timing(h)
        code, watched, err = await orionctl(sock_path, "watch", "--once", "--rate", "4")
        assert (code, err) == (0, "")
        await idle(server)
        _, status, _ = await orionctl(sock_path, "status")
        frame = watched.splitlines()
        assert frame[:2] == [f"orion-daemon at {sock_path}  4 Hz  frame 0", ""]
        # The same view as status; only the request counter differs.
        control = "control       clients 1  requests {}  rejected 0  busy 0  dropped 0"
        assert control.format(2) in status.splitlines()
        assert frame[2:] == [
            control.format(1) if line.startswith("control") else line
            for line in status.splitlines()
        ]
        assert "\x1b" not in watched


async def test_watch_frames_follow_the_telemetry_stream(
    channel_prefix: str, sock_path: Path
) -> None:
    async with daemon_at(channel_prefix, sock_path) as (h, _):
        run = asyncio.ensure_future(orionctl(sock_path, "watch", "--rate", "2", "--frames", "3"))
        for _ in range(2000):  # virtual time moves on while the CLI reads its frames
            if run.done():
                break
            await h.advance(0.5)
            await asyncio.wait([run], timeout=0.005)
        code, out, err = await run
        assert (code, err) == (0, "")
        frames = out.split("\n\n")
        headers = [line for line in out.splitlines() if line.startswith("orion-daemon at")]
        assert headers == [f"orion-daemon at {sock_path}  2 Hz  frame {k}" for k in range(3)]
        assert len(frames) == 6  # header block and status block of each frame
        assert all(f.startswith("mode          bypass") for f in frames[1::2])


async def test_watch_on_a_terminal_redraws_in_place(channel_prefix: str, sock_path: Path) -> None:
    class Tty(io.StringIO):
        def isatty(self) -> bool:
            return True

    async with daemon_at(channel_prefix, sock_path) as (h, _):
        tty = Tty()
        run = asyncio.ensure_future(orionctl(sock_path, "watch", "--rate", "50", out=tty))
        while "frame 2" not in tty.getvalue():
            await h.advance(0.02)
            await asyncio.wait([run], timeout=0.005)
            assert not run.done()
    # The live view runs until interrupted or the daemon goes away (here: it stopped).
    code, out, err = await run
    assert out.startswith("\x1b[?1049h\x1b[?25l\x1b[H")
    assert "\x1b[K\n" in out
    assert out.endswith(LEAVE)
    assert (code, err) == (5, "orionctl: error: the daemon closed the connection\n")


# ---------------------------------------------------------------- failures
async def test_daemon_not_running(sock_path: Path) -> None:
    assert await orionctl(sock_path, "status") == (
        3,
        "",
        f"orionctl: error: daemon not running (no socket at {sock_path})\n",
    )
    leftover = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
    leftover.bind(str(sock_path))
    leftover.close()
    assert await orionctl(sock_path, "mode", "hold") == (
        3,
        "",
        f"orionctl: error: daemon not running (nothing listening on {sock_path})\n",
    )
    code, out, err = await orionctl(sock_path, "--debug", "status")
    assert (code, out) == (3, "")
    assert err.startswith("Traceback (most recent call last):\n")
    assert "ConnectionRefusedError" in err
    assert err.endswith(f"orionctl: error: daemon not running (nothing listening on {sock_path})\n")


async def test_socket_from_environment(
    channel_prefix: str, sock_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setenv("ORION_SOCKET", str(sock_path))
    async with daemon_at(channel_prefix, sock_path):
        assert await orionctl(None, "mode", "bypass") == (0, "mode: bypass -> bypass\n", "")


async def test_too_many_clients_is_one_error_line(channel_prefix: str, sock_path: Path) -> None:
    async with daemon_at(channel_prefix, sock_path, max_clients=1) as (_, server):
        reader, writer = await asyncio.open_unix_connection(str(sock_path))
        writer.write(b'{"cmd": "hello"}\n')
        await reader.readline()
        assert await orionctl(sock_path, "status") == (
            1,
            "",
            "orionctl: error: too many clients (at most 1)\n",
        )
        assert server.stats()["refused_busy"] == 1
        writer.close()


@contextlib.asynccontextmanager
async def fake_daemon(path: Path, reply: bytes | None) -> AsyncIterator[None]:
    """A listener that answers every line with ``reply`` (None: never answers)."""

    async def session(reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
        while await reader.readline():
            if reply is not None:
                writer.write(reply)
        writer.close()

    server = await asyncio.start_unix_server(session, str(path))
    try:
        yield
    finally:
        server.close()
        await server.wait_closed()


async def test_protocol_errors_and_timeouts(sock_path: Path) -> None:
    async with fake_daemon(sock_path, b"garbage\n"):
        assert await orionctl(sock_path, "status") == (
            5,
            "",
            "orionctl: error: not a protocol reply: b'garbage'\n",
        )
    async with fake_daemon(sock_path, b'{"v": 2, "id": 1, "ok": true, "result": {}}\n'):
        code, _, err = await orionctl(sock_path, "status")
        assert code == 5
        assert err.startswith("orionctl: error: not a protocol v1 reply: ")
    async with fake_daemon(sock_path, None):
        assert await orionctl(sock_path, "--timeout", "0.2", "status") == (
            5,
            "",
            "orionctl: error: no reply from the daemon within 0.2 s\n",
        )


async def test_usage_errors_exit_2(sock_path: Path) -> None:
    code, out, err = await orionctl(sock_path)
    assert (code, out) == (2, "")
    assert err.endswith("orionctl: error: the following arguments are required: COMMAND\n")
    code, _, err = await orionctl(sock_path, "mode", "fault")
    assert code == 2
    assert err.splitlines()[-1] == (
        "orionctl mode: error: argument mode: invalid choice: 'fault' "
        "(choose from 'bypass', 'compensated', 'hold')"
    )
    assert await orionctl(sock_path, "watch", "--rate", "100") == (
        2,
        "",
        "orionctl: error: --rate: got 100, expected 0.1..50 Hz\n",
    )
    code, out, _ = await orionctl(sock_path, "--help")
    assert code == 0
    for command in ("mode", "param", "relatch", "reset", "status", "watch"):
        assert f"    {command} " in out
    assert "3 daemon not running" in out


# ---------------------------------------------------------------- as a process
def run_cli(
    *argv: str, user: int | None = None, python: str = sys.executable
) -> subprocess.CompletedProcess[str]:
    """The real entry point as a process (optionally as another user)."""
    env = {
        "PATH": os.environ.get("PATH", "/usr/bin:/bin"),
        "PYTHONPATH": str(REPO),
        "PYTHONDONTWRITEBYTECODE": "1",
    }
    return subprocess.run(
        [python, "-m", "orion_daemon.cli.main", *argv],
        check=False,
        capture_output=True,
        text=True,
        timeout=60,
        cwd="/",
        env=env,
        user=user,
        group=user,
        extra_groups=[] if user is not None else None,
    )


def python_for(user: int) -> str | None:
    """An interpreter ``user`` may run (the venv's may live under root's home).

    orionctl needs only the standard library, so the system Python serves.
    """
    for candidate in dict.fromkeys([sys.executable, "/usr/bin/python3"]):
        try:
            probe = run_cli("--version", user=user, python=candidate)
        except OSError:
            continue
        if probe.returncode == 0 and probe.stdout.startswith("orionctl "):
            return candidate
    return None


def start_watch(sock_path: Path, tty: int) -> subprocess.Popen[bytes]:
    """``orionctl watch`` on a terminal, started as a shell starts a foreground job.

    What is under test is its way out (Ctrl-C), not how long it waits for a
    telemetry line: with the default 5 s, a test process stalled that long
    under a parallel suite ended it with exit 5 once (a fresh-clone run, 12-24),
    so it waits 30 s. SIGINT is reset to its default first: a suite started in
    the background by a non-interactive shell runs with SIGINT ignored, a child
    inherits that, and Python then installs no KeyboardInterrupt handler
    (seen on 12-24: ``SigIgn`` had SIGINT and SIGQUIT, ``SigCgt`` nothing). A
    terminal's foreground job never starts that way."""
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    cli = ["-m", "orion_daemon.cli.main", "--socket", str(sock_path), "--timeout", "30"]
    argv = [sys.executable, *cli, "watch"]
    foreground = (
        "import os, signal, sys; signal.signal(signal.SIGINT, signal.SIG_DFL); "
        "os.execv(sys.argv[1], sys.argv[1:])"
    )
    return subprocess.Popen(
        [sys.executable, "-c", foreground, *argv],
        stdin=tty,
        stdout=tty,
        stderr=tty,
        env=env,
        cwd="/",
    )


async def test_entry_point_exit_status(sock_path: Path) -> None:
    proc = await asyncio.to_thread(run_cli, "--socket", str(sock_path), "status")
    assert (proc.returncode, proc.stdout) == (3, "")
    assert proc.stderr == f"orionctl: error: daemon not running (no socket at {sock_path})\n"


async def test_permission_denied_on_the_socket(channel_prefix: str, sock_path: Path) -> None:
    async with daemon_at(channel_prefix, sock_path):
        expected = (
            f"orionctl: error: permission denied on {sock_path} (are you in the orion group?)\n"
        )
        if os.geteuid() == 0:
            # Root passes every permission check: ask as another user instead.
            python = await asyncio.to_thread(python_for, NOBODY)
            if python is None:
                pytest.skip("no Python interpreter that user nobody may run")
            os.chmod(sock_path.parent, 0o755)  # the directory is not what denies here
            denied = await asyncio.to_thread(
                run_cli, "--socket", str(sock_path), "status", user=NOBODY, python=python
            )
            assert (denied.returncode, denied.stdout, denied.stderr) == (4, "", expected)
            # The same user gets in once the socket's mode lets it: the mode was the reason.
            os.chmod(sock_path, 0o666)
            allowed = await asyncio.to_thread(
                run_cli, "--socket", str(sock_path), "mode", "bypass", user=NOBODY, python=python
            )
            assert (allowed.returncode, allowed.stderr) == (0, "")
            assert allowed.stdout == "mode: bypass -> bypass\n"
        else:
            os.chmod(sock_path, 0o000)
            assert await orionctl(sock_path, "status") == (4, "", expected)


def _catches_sigint(pid: int) -> bool:
    """Whether the process has a handler for SIGINT (Python's KeyboardInterrupt)."""
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("SigCgt:"):
            return bool(int(line.split()[1], 16) >> (signal.SIGINT - 1) & 1)
    return False


def _signal_state(pid: int) -> str:
    """What a stuck child was doing: its signal masks and its system call, from /proc."""
    fields = ("State", "SigPnd", "ShdPnd", "SigBlk", "SigIgn", "SigCgt")
    try:
        status = Path(f"/proc/{pid}/status").read_text().splitlines()
        syscall = Path(f"/proc/{pid}/syscall").read_text().split()[:2]
    except OSError as exc:
        return f"unreadable ({exc})"
    kept = [line.replace("\t", " ") for line in status if line.split(":")[0] in fields]
    return f"{'; '.join(kept)}; syscall {' '.join(syscall)}"


def _drain(fd: int, into: list[bytes]) -> None:
    """Read a pty master until the child side is gone (EIO), as a terminal does."""
    with contextlib.suppress(OSError):  # EIO once the child side is gone
        while chunk := os.read(fd, 65536):
            into.append(chunk)


async def test_ctrl_c_leaves_the_live_view_cleanly(channel_prefix: str, sock_path: Path) -> None:
    async with daemon_at(channel_prefix, sock_path):
        master, slave = pty.openpty()
        proc = await asyncio.to_thread(start_watch, sock_path, slave)
        os.close(slave)
        seen = b""
        later: list[bytes] = []
        drain: asyncio.Future[None] | None = None
        try:
            while b"frame 0" not in seen:
                chunk = await asyncio.to_thread(os.read, master, 65536)
                assert chunk, f"orionctl ended early: {seen!r}"
                seen += chunk
            # Like a terminal, keep reading while it exits: output nobody reads must
            # not be what keeps it from leaving.
            drain = asyncio.ensure_future(asyncio.to_thread(_drain, master, later))
            state = _signal_state(proc.pid)
            assert _catches_sigint(proc.pid), f"orionctl does not catch SIGINT: {state}"
            proc.send_signal(signal.SIGINT)
            try:
                code = await asyncio.to_thread(proc.wait, 30)
            except subprocess.TimeoutExpired:
                raise AssertionError(
                    f"orionctl still running 30 s after SIGINT; before it: {state}; "
                    f"now: {_signal_state(proc.pid)}; output: {(seen + b''.join(later))[-400:]!r}"
                ) from None
        finally:
            if proc.poll() is None:
                proc.kill()
                proc.wait()
            if drain is not None:
                await drain  # ends at EIO: the child is gone
            os.close(master)
        seen += b"".join(later)
        assert code == 0, seen[-400:]
        assert seen.endswith(LEAVE.encode())
        assert b"Traceback" not in seen
