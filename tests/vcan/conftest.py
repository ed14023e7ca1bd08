"""Fixtures and helpers for the vcan tier: real SocketCAN links, can-utils, child processes.

Every test under tests/vcan is marked ``vcan``; the default run excludes them and
``python tools/vcan_tier.py`` runs them (directly, or in a guest whose kernel has vcan).
Without vcan0/vcan1 the tests skip with the reason.

Later end-to-end tests import the helper types for annotations with
``from .conftest import CandumpRecorder, ManagedProcess, ...``.
"""

from __future__ import annotations

import io
import os
import re
import secrets
import shlex
import shutil
import signal
import socket
import struct
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Iterator, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Protocol, TypeVar

import can
import pytest
from can.interfaces.socketcan import SocketcanBus
from can.io.canutils import CanutilsLogReader

VCAN_DIR = Path(__file__).resolve().parent
CHANNELS: tuple[str, str] = ("vcan0", "vcan1")
CAN_UTILS = ("candump", "cansend", "cangen")
IFF_UP = 0x1

# Extended ID the candump recorder uses to learn that candump is listening. Tests that
# count every frame on a link filter it out (CandumpRecorder does so itself).
SYNC_ID = 0x1FFFFFF0
# canfd_frame.flags bit for bit-rate switching, as candump -L prints it after "##".
CANFD_BRS = 0x01

T = TypeVar("T")


# ------------------------------------------------------------------------ marking


@pytest.hookimpl(tryfirst=True)
def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    # tryfirst: the marker must exist before `-m` deselects; the hook sees every item of
    # the session, so only this folder's are marked.
    for item in items:
        if item.path.is_relative_to(VCAN_DIR):
            item.add_marker(pytest.mark.vcan)


# -------------------------------------------------------------------------- links


def af_can_available() -> bool:
    try:
        sock = socket.socket(socket.AF_CAN, socket.SOCK_RAW, socket.CAN_RAW)
    except (AttributeError, OSError):
        return False
    sock.close()
    return True


def link_is_up(name: str) -> bool:
    flags = Path("/sys/class/net", name, "flags")
    try:
        return bool(int(flags.read_text().strip(), 16) & IFF_UP)
    except (OSError, ValueError):
        return False


def vcan_unavailable_reason() -> str:
    """Why the tier cannot run in this process, or "" when vcan0 and vcan1 are usable."""
    hint = "run the tier with `python tools/vcan_tier.py`"
    if not af_can_available():
        return f"this kernel has no AF_CAN sockets; {hint}"
    missing = [name for name in CHANNELS if not Path("/sys/class/net", name).exists()]
    if missing:
        return f"no {' and '.join(missing)} interface; {hint}"
    down = [name for name in CHANNELS if not link_is_up(name)]
    if down:
        return f"{' and '.join(down)} is down (`ip link set up {down[0]}`)"
    return ""


@pytest.fixture(scope="session")
def vcan_channels() -> tuple[str, str]:
    """The two vcan links of the tier, ("vcan0", "vcan1"); skips when they are missing."""
    reason = vcan_unavailable_reason()
    if reason:
        pytest.skip(reason)
    return CHANNELS


@pytest.fixture(scope="session")
def can_utils(vcan_channels: tuple[str, str]) -> tuple[str, str]:
    """vcan_channels, and can-utils on PATH (skips when they are not installed)."""
    missing = [tool for tool in CAN_UTILS if shutil.which(tool) is None]
    if missing:
        pytest.skip(f"can-utils missing ({', '.join(missing)}): apt-get install can-utils")
    return vcan_channels


# --------------------------------------------------------------------- python-can


BusFactory = Callable[..., can.BusABC]


@pytest.fixture(autouse=True)
def _no_bus_left_open(monkeypatch: pytest.MonkeyPatch) -> Iterator[None]:
    """Fails a test that leaves a SocketCAN bus open (python-can's own test habit)."""
    created: list[SocketcanBus] = []
    original_init = SocketcanBus.__init__

    def tracking_init(self: SocketcanBus, *args: Any, **kwargs: Any) -> None:
        original_init(self, *args, **kwargs)
        created.append(self)

    monkeypatch.setattr(SocketcanBus, "__init__", tracking_init)
    yield
    leaked = [bus for bus in created if not bus._is_shutdown]
    for bus in leaked:
        bus.shutdown()
    if leaked:
        channels = ", ".join(str(bus.channel_info) for bus in leaked)
        pytest.fail(f"test left {len(leaked)} bus(es) open: {channels}")


@pytest.fixture
def open_bus(vcan_channels: tuple[str, str]) -> Iterator[BusFactory]:
    """``open_bus(channel, **kwargs)`` opens a python-can SocketCAN bus closed at teardown."""
    opened: list[can.BusABC] = []

    def factory(channel: str, **kwargs: Any) -> can.BusABC:
        bus = can.Bus(interface="socketcan", channel=channel, **kwargs)
        opened.append(bus)
        return bus

    yield factory
    for bus in opened:
        bus.shutdown()


def recv_until(
    bus: can.BusABC, match: Callable[[can.Message], bool], timeout: float = 10.0
) -> can.Message:
    """The first frame on ``bus`` that ``match`` accepts, within ``timeout`` seconds."""
    deadline = time.monotonic() + timeout
    seen = 0
    while (remaining := deadline - time.monotonic()) > 0:
        message = bus.recv(timeout=remaining)
        if message is None:
            break
        if match(message):
            return message
        seen += 1
    raise AssertionError(f"no matching frame on {bus.channel_info} in {timeout} s ({seen} others)")


# ---------------------------------------------------------------------- deadlines


def wait_until(
    condition: Callable[[], T | bool | None],
    timeout: float,
    *,
    what: str = "condition",
    interval: float = 0.01,
) -> T:
    """Polls ``condition`` until it returns something truthy and returns that.

    A deadline, not a sleep: it returns as soon as the condition holds and fails with
    ``what`` in the message when it never does.
    """
    deadline = time.monotonic() + timeout
    while True:
        result = condition()
        if result:
            return result  # type: ignore[return-value]
        if time.monotonic() >= deadline:
            raise AssertionError(f"timed out after {timeout} s waiting for {what}")
        time.sleep(interval)


def wait_for_file(path: Path, timeout: float, *, contains: str | None = None) -> str:
    """The text of ``path`` once it exists (and holds ``contains``, when given)."""

    def ready() -> str | None:
        try:
            text = path.read_text(encoding="utf-8", errors="replace")
        except FileNotFoundError:
            return None
        if contains is not None and contains not in text:
            return None
        return text or " "

    label = f"{path}" + (f" to contain {contains!r}" if contains is not None else "")
    return wait_until(ready, timeout, what=label)


# ---------------------------------------------------------------------- can-utils


def run_canutil(argv: Sequence[str], timeout: float = 10.0) -> subprocess.CompletedProcess[str]:
    """Runs a can-utils command to completion (bounded by ``timeout``), returning its result."""
    return subprocess.run(
        list(argv),
        capture_output=True,
        text=True,
        timeout=timeout,
        check=False,
        stdin=subprocess.DEVNULL,
    )


def _checked(result: subprocess.CompletedProcess[str]) -> None:
    if result.returncode != 0:
        command = shlex.join(result.args)
        raise AssertionError(f"{command} exited {result.returncode}: {result.stderr.strip()}")


def cansend(channel: str, frame: str, timeout: float = 10.0) -> None:
    """``cansend CHANNEL FRAME`` (e.g. ``123#DEADBEEF``, ``1ABCDE01#00``, ``123##1AA``)."""
    _checked(run_canutil(["cansend", channel, frame], timeout))


def cangen(
    channel: str,
    count: int,
    *,
    gap_ms: float = 1.0,
    options: Sequence[str] = (),
    timeout: float = 30.0,
) -> None:
    """``cangen`` sending exactly ``count`` frames ``gap_ms`` apart (``options``: -I, -L, -D...)."""
    if count <= 0:
        raise ValueError(f"cangen count must be positive, got {count}")
    argv = ["cangen", channel, "-n", str(count), "-g", str(gap_ms), *options]
    _checked(run_canutil(argv, timeout))


@dataclass(frozen=True)
class CandumpLine:
    line: str
    message: can.Message


class CandumpRecorder:
    """``candump -L`` as a background recorder whose log lines parse with python-can.

    ``start()`` returns once candump provably listens on every channel (a sync frame
    sent on each came back in its output); ``stop()`` ends it and returns the frames.
    """

    def __init__(
        self,
        channels: Sequence[str],
        log_path: Path,
        *,
        error_frames: bool = False,
        lifetime: float = 120.0,
    ) -> None:
        if not channels:
            raise ValueError("candump needs at least one channel")
        self.channels = tuple(channels)
        self.log_path = log_path
        self.lifetime = lifetime
        specs = [f"{name},#FFFFFFFF" if error_frames else name for name in self.channels]
        # Line-buffered: candump's stdout is a pipe, and frames must show up as they come.
        self.argv = ["stdbuf", "-oL", "candump", "-L", *specs]
        self._token = secrets.token_bytes(8)
        self._sync_suffix = f"{SYNC_ID:08X}#{self._token.hex().upper()}"
        self._lines: list[str] = []
        self._changed = threading.Condition()
        self._proc: subprocess.Popen[str] | None = None
        self._reader: threading.Thread | None = None
        self._stderr_path = log_path.with_suffix(".stderr")
        self._watchdog: threading.Timer | None = None
        self.expired = False
        self.returncode: int | None = None

    def start(self, timeout: float = 15.0) -> CandumpRecorder:
        with self._stderr_path.open("w") as stderr:
            self._proc = subprocess.Popen(
                self.argv,
                stdin=subprocess.DEVNULL,
                stdout=subprocess.PIPE,
                stderr=stderr,
                text=True,
                start_new_session=True,
            )
        # Bounded lifetime: a recorder nobody stops still ends (its frames stay readable).
        self._watchdog = threading.Timer(self.lifetime, self._expire)
        self._watchdog.daemon = True
        self._watchdog.start()
        self._reader = threading.Thread(target=self._read, name="candump-reader", daemon=True)
        self._reader.start()
        for channel in self.channels:
            self._sync(channel, timeout)
        return self

    def _read(self) -> None:
        assert self._proc is not None
        assert self._proc.stdout is not None
        for line in self._proc.stdout:
            with self._changed:
                self._lines.append(line.rstrip("\n"))
                self._changed.notify_all()
        with self._changed:
            self._changed.notify_all()

    def _sync(self, channel: str, timeout: float) -> None:
        frame = struct.pack("=IB3x8s", SYNC_ID | socket.CAN_EFF_FLAG, 8, self._token)
        wanted = f" {channel} {self._sync_suffix}"
        deadline = time.monotonic() + timeout
        with socket.socket(socket.AF_CAN, socket.SOCK_RAW, socket.CAN_RAW) as sock:
            sock.bind((channel,))
            while True:
                sock.send(frame)
                with self._changed:
                    self._changed.wait_for(
                        lambda: (
                            any(line.endswith(wanted) for line in self._lines) or not self.running
                        ),
                        timeout=0.05,
                    )
                    if any(line.endswith(wanted) for line in self._lines):
                        return
                if not self.running:
                    raise AssertionError(f"candump exited early: {self.stderr_text()}")
                if time.monotonic() >= deadline:
                    self.stop()
                    raise AssertionError(f"candump did not start listening on {channel}")

    def _expire(self) -> None:
        if self.running and self._proc is not None:
            self.expired = True
            self._proc.kill()

    @property
    def running(self) -> bool:
        return self._proc is not None and self._proc.poll() is None

    def stderr_text(self) -> str:
        try:
            return self._stderr_path.read_text(errors="replace").strip()
        except FileNotFoundError:
            return ""

    def _frame_lines(self) -> list[str]:
        with self._changed:
            return [line for line in self._lines if line and not line.endswith(self._sync_suffix)]

    @property
    def lines(self) -> list[str]:
        """The ``candump -L`` lines so far, without the recorder's own sync frames."""
        return self._frame_lines()

    def records(self) -> list[CandumpLine]:
        return [CandumpLine(line, parse_candump_line(line)) for line in self._frame_lines()]

    def messages(self) -> list[can.Message]:
        return [record.message for record in self.records()]

    def wait_for(self, match: Callable[[can.Message], bool], timeout: float = 10.0) -> can.Message:
        """The first recorded frame that ``match`` accepts, waiting up to ``timeout`` s."""
        deadline = time.monotonic() + timeout
        checked = 0
        with self._changed:
            while True:
                frames = [line for line in self._lines if not line.endswith(self._sync_suffix)]
                for line in frames[checked:]:
                    message = parse_candump_line(line)
                    if match(message):
                        return message
                checked = len(frames)
                remaining = deadline - time.monotonic()
                if remaining <= 0 or not self.running:
                    raise AssertionError(
                        f"candump saw no matching frame in {timeout} s ({checked} others)"
                    )
                self._changed.wait(timeout=remaining)

    def stop(self, timeout: float = 10.0) -> list[can.Message]:
        """Ends candump (SIGINT, then SIGKILL), saves its log and returns the frames."""
        proc = self._proc
        if self._watchdog is not None:
            self._watchdog.cancel()
        if proc is not None and proc.poll() is None:
            proc.send_signal(signal.SIGINT)
            try:
                proc.wait(timeout=timeout)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait()
        if proc is not None:
            self.returncode = proc.returncode
        if self._reader is not None:
            self._reader.join(timeout=timeout)
        self.log_path.write_text("".join(f"{line}\n" for line in self._frame_lines()))
        return self.messages()


def parse_candump_line(line: str) -> can.Message:
    """One ``candump -L`` line as a python-can Message, via python-can's own log reader."""
    messages = list(CanutilsLogReader(io.StringIO(line + "\n")))
    if len(messages) != 1:
        raise ValueError(f"not one candump -L frame: {line!r}")
    message: can.Message = messages[0]
    return message


CANDUMP_LINE = re.compile(r"^\((?P<ts>\d+\.\d{6})\) (?P<channel>\S+) (?P<frame>\S+)$")


class CandumpFactory(Protocol):
    def __call__(
        self, *channels: str, error_frames: bool = False, lifetime: float = 120.0
    ) -> CandumpRecorder: ...


@pytest.fixture
def candump(can_utils: tuple[str, str], tmp_path: Path) -> Iterator[CandumpFactory]:
    """``candump("vcan0", ...)`` starts a listening recorder; stopped at teardown."""
    recorders: list[CandumpRecorder] = []

    def factory(
        *channels: str, error_frames: bool = False, lifetime: float = 120.0
    ) -> CandumpRecorder:
        name = "-".join(channels) or "none"
        log_path = tmp_path / f"candump-{name}-{len(recorders)}.log"
        recorder = CandumpRecorder(channels, log_path, error_frames=error_frames, lifetime=lifetime)
        recorders.append(recorder)
        return recorder.start()

    yield factory
    for recorder in recorders:
        recorder.stop()


# ------------------------------------------------------------------ child processes


@dataclass(frozen=True)
class ProcessResult:
    argv: tuple[str, ...]
    returncode: int
    stdout: str
    stderr: str
    expired: bool
    """True when the process outlived its lifetime and was ended for it."""


def resolve_program(program: str) -> str:
    """A console script of this venv (orion-daemon, orion-sim, orionctl), or any program."""
    if os.sep in program:
        return program
    # Not resolved: the venv's bin folder is the python symlink's own folder.
    in_venv = Path(sys.executable).parent / program
    if in_venv.is_file() and os.access(in_venv, os.X_OK):
        return str(in_venv)
    found = shutil.which(program)
    if found is None:
        raise FileNotFoundError(f"{program}: not in {in_venv.parent} nor on PATH")
    return found


class ManagedProcess:
    """A child process with a bounded lifetime whose stdout/stderr go to files.

    Files rather than pipes: a chatty child never blocks on a full pipe, and the output so
    far can be read at any time (``stdout_text()``) to wait for a readiness line.
    """

    def __init__(
        self,
        argv: Sequence[str],
        log_dir: Path,
        *,
        lifetime: float = 60.0,
        env: Mapping[str, str] | None = None,
        cwd: Path | None = None,
        name: str | None = None,
    ) -> None:
        self.argv = tuple(argv)
        label = name or Path(self.argv[0]).name
        self.stdout_path = log_dir / f"{label}.stdout"
        self.stderr_path = log_dir / f"{label}.stderr"
        counter = 1
        while self.stdout_path.exists():
            counter += 1
            self.stdout_path = log_dir / f"{label}-{counter}.stdout"
            self.stderr_path = log_dir / f"{label}-{counter}.stderr"
        child_env = dict(os.environ)
        child_env.setdefault("PYTHONUNBUFFERED", "1")
        if env is not None:
            child_env.update(env)
        with self.stdout_path.open("w") as stdout, self.stderr_path.open("w") as stderr:
            self._proc = subprocess.Popen(
                self.argv,
                stdin=subprocess.DEVNULL,
                stdout=stdout,
                stderr=stderr,
                env=child_env,
                cwd=cwd,
                start_new_session=True,
            )
        self.pid = self._proc.pid
        self.expired = False
        self._watchdog = threading.Timer(lifetime, self._expire)
        self._watchdog.daemon = True
        self._watchdog.start()

    def _expire(self) -> None:
        if self._proc.poll() is None:
            self.expired = True
            self._end_group(signal.SIGTERM, grace=5.0)

    def _end_group(self, sig: signal.Signals, grace: float) -> None:
        for each in (sig, signal.SIGKILL):
            try:
                os.killpg(self.pid, each)
            except ProcessLookupError:
                return
            try:
                self._proc.wait(timeout=grace)
                return
            except subprocess.TimeoutExpired:
                continue

    @property
    def running(self) -> bool:
        return self._proc.poll() is None

    def send_signal(self, sig: signal.Signals) -> None:
        self._proc.send_signal(sig)

    def stdout_text(self) -> str:
        return self.stdout_path.read_text(encoding="utf-8", errors="replace")

    def stderr_text(self) -> str:
        return self.stderr_path.read_text(encoding="utf-8", errors="replace")

    def wait_for_output(self, text: str, timeout: float, *, stream: str = "stdout") -> str:
        """Waits until ``text`` appears in the process's stdout (or stderr)."""
        read = self.stdout_text if stream == "stdout" else self.stderr_text

        def seen() -> str | None:
            output = read()
            if text in output:
                return output
            if not self.running:
                raise AssertionError(
                    f"{self.argv[0]} exited {self._proc.returncode} before printing {text!r}:"
                    f"\n{self.stderr_text()}"
                )
            return None

        return wait_until(seen, timeout, what=f"{text!r} from {self.argv[0]}")

    def _result(self) -> ProcessResult:
        self._watchdog.cancel()
        return ProcessResult(
            argv=self.argv,
            returncode=self._proc.returncode,
            stdout=self.stdout_text(),
            stderr=self.stderr_text(),
            expired=self.expired,
        )

    def wait(self, timeout: float) -> ProcessResult:
        """Waits for the process to exit by itself; fails (and ends it) after ``timeout``."""
        try:
            self._proc.wait(timeout=timeout)
        except subprocess.TimeoutExpired:
            self._end_group(signal.SIGTERM, grace=5.0)
            result = self._result()
            raise AssertionError(
                f"{self.argv[0]} still running after {timeout} s; stderr:\n{result.stderr}"
            ) from None
        return self._result()

    def stop(self, sig: signal.Signals = signal.SIGTERM, grace: float = 10.0) -> ProcessResult:
        """Ends the process (``sig``, then SIGKILL after ``grace`` s) and returns its result."""
        if self._proc.poll() is None:
            self._end_group(sig, grace)
        return self._result()


#: The shipped unit, whose real-time scheduling the tier gives every daemon it starts.
UNIT = VCAN_DIR.parents[1] / "systemd" / "orion-daemon.service"
UNIT_POLICIES = {"fifo": os.SCHED_FIFO, "rr": os.SCHED_RR, "other": os.SCHED_OTHER}


def unit_scheduling() -> tuple[str, int]:
    """``(policy, priority)`` from the unit's CPUSchedulingPolicy= and CPUSchedulingPriority=."""
    values: dict[str, str] = {}
    for line in UNIT.read_text().splitlines():
        key, sep, value = line.strip().partition("=")
        if sep and key in ("CPUSchedulingPolicy", "CPUSchedulingPriority"):
            values[key] = value.strip()
    policy = values.get("CPUSchedulingPolicy", "other")
    if policy not in UNIT_POLICIES:
        raise ValueError(f"{UNIT.name}: CPUSchedulingPolicy={policy} is not one of {UNIT_POLICIES}")
    return policy, int(values.get("CPUSchedulingPriority", "0"))


def schedule_like_the_unit(process: ManagedProcess) -> str:
    """Give a started orion-daemon the scheduling the shipped unit gives it; say which.

    systemd sets it before the daemon's ``exec``; here the test sets it on the running
    process right after the start, while the daemon is still importing, and every thread
    the daemon starts later inherits it. In production nothing else on the topside
    computer runs above the daemon. Where the test may not set it (not root, no
    CAP_SYS_NICE, or no real-time budget) the daemon stays at normal priority and the
    returned text says so, for the test's report.
    """
    policy, priority = unit_scheduling()
    return _set_scheduling(process, policy, priority)


def schedule_like_an_arm_controller(process: ManagedProcess) -> str:
    """Give a started orion-sim real-time scheduling one step below the daemon's; say which.

    The simulator stands in for the arm's controller and the vehicle's navigation, which
    on a rig run on their own hardware and apply a command as it arrives. In the tier's
    guest they share two emulated vCPUs with the daemon, three candumps and the test; at
    normal priority the simulator's receive fell behind whenever the real-time daemon
    ran, and the arm applied commands up to 0.87 s after they were on the bus (p90
    0.61 s, against p50 22 ms and max 83 ms in a run where it kept up): that lag, not
    the compensation, made the red compensated runs it was measured in
    (docs/vcan-tier.md). One step below the unit's priority the daemon still always
    comes first; candump and the test stay at normal priority. Where it may not be set
    the simulator stays at normal priority and the returned text says so.
    """
    policy, priority = unit_scheduling()
    if policy == "other":
        return "normal priority (the unit sets no real-time policy)"
    return _set_scheduling(process, policy, priority - 1)


def _set_scheduling(process: ManagedProcess, policy: str, priority: int) -> str:
    try:
        os.sched_setscheduler(process.pid, UNIT_POLICIES[policy], os.sched_param(priority))
    except OSError as error:
        return f"normal priority ({policy}:{priority} refused: {error})"
    actual = os.sched_getscheduler(process.pid)
    assert actual == UNIT_POLICIES[policy], (policy, actual)
    return f"{policy}:{os.sched_getparam(process.pid).sched_priority}"


class SpawnFactory(Protocol):
    def __call__(
        self,
        program: str,
        *args: str,
        lifetime: float = 60.0,
        env: Mapping[str, str] | None = None,
        cwd: Path | None = None,
    ) -> ManagedProcess: ...


@pytest.fixture
def spawn(tmp_path: Path) -> Iterator[SpawnFactory]:
    """``spawn("orion-sim", "--flag", lifetime=30)`` starts a child; ended at teardown."""
    processes: list[ManagedProcess] = []
    log_dir = tmp_path / "processes"
    log_dir.mkdir()

    def factory(
        program: str,
        *args: str,
        lifetime: float = 60.0,
        env: Mapping[str, str] | None = None,
        cwd: Path | None = None,
    ) -> ManagedProcess:
        process = ManagedProcess(
            [resolve_program(program), *args], log_dir, lifetime=lifetime, env=env, cwd=cwd
        )
        processes.append(process)
        return process

    yield factory
    for process in processes:
        process.stop()
