"""End to end on real SocketCAN: orion-daemon, orion-sim, orionctl and can-utils as processes.

One daemon serves the whole module (a process start costs seconds in the tier's
guest); the simulator joins it after the bypass and canplayer tests, which need the
buses to themselves. Every check is made from the bus alone: what candump recorded,
decoded with the DBC (cantools' command line, or the project's codec). The tests run
in file order: bypass, canplayer fixture, mode switches, compensated, bad input.

candump runs with kernel filters (only the IDs a test reads) and its lines are parsed
here with a split, not python-can's log reader: under TCG the guest has two slow CPUs
for the daemon, the simulator and the test, and the arm bus carries ~900 frames/s.
"""

from __future__ import annotations

import itertools
import json
import os
import re
import signal
import subprocess
import sys
import time
from collections import Counter
from collections.abc import Callable, Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, NamedTuple, Protocol

import numpy as np
import pytest
import yaml
from numpy.typing import NDArray

from orion_daemon.can.codec import Codec, Rejected
from orion_daemon.can.crc import crc8
from orion_daemon.config.load import load_config
from orion_daemon.config.model import Config
from orion_daemon.config.motion import IkParams
from orion_daemon.core.modes import Mode, Status
from orion_daemon.core.records import ArmFeedbackHalf, CommandHalf, MasterArmHalf, NavSample, Record
from orion_daemon.motion.compensation import pose6_to_se3
from orion_daemon.motion.kinematics import ArmKinematics, load_arm_model
from orion_daemon.runtime.daemon import INPUT_ROLES

from .conftest import (
    SYNC_ID,
    CandumpRecorder,
    ManagedProcess,
    SpawnFactory,
    resolve_program,
    run_canutil,
    schedule_like_an_arm_controller,
    schedule_like_the_unit,
    wait_until,
)

REPO = Path(__file__).resolve().parents[2]
CONFIG = REPO / "hwconfig" / "orion7p.yaml"
PLANT = REPO / "hwconfig" / "sim_plant.yaml"
DBC = REPO / "hwconfig" / "orion7p.dbc"
ARM, NAV = "vcan0", "vcan1"
CHANNEL_MAP = f"arm={ARM},nav={NAV}"
# The gentlest paper scenario: a 10/10/10 cm circle at 2 cm/s, 3 mm nav noise, 5 Hz.
SCENARIO = "paper_r10_10_10_s02"

Q_STEP = 0.0002  # joint resolution on the wire, rad
JAW_STEP = 0.00005  # jaw resolution on the wire, m
# Process start-up in the TCG guest is slow (a python that imports python-can ~7 s,
# the daemon with pinocchio ~20 s): readiness waits are generous.
START_TIMEOUT = 90.0
PROCESS_LIFETIME = 600.0
ORIONCTL_TIMEOUT = 60.0


def record_figures(test: str, **figures: object) -> None:
    """Append a test's measured figures to ``$VCAN_TIER_FIGURES`` (JSON lines), if set.

    ``tools/vcan_tier.py`` sets it and prints the file after the tier, so the figures
    (e.g. the compensated test's command rate) show in ``pytest -q`` runs too. Written
    before a test's assertions: a failing run reports what it measured.
    """
    path = os.environ.get("VCAN_TIER_FIGURES", "")
    if not path:
        return
    with open(path, "a", encoding="utf-8") as out:
        out.write(json.dumps({"test": test, **figures}) + "\n")


@dataclass(frozen=True)
class RateProfile:
    """The rates the daemon and the simulator run at in this tier (a config overlay)."""

    name: str
    command_hz: float
    compensation_hz: float
    predictor_hz: float
    #: The simulated master arm's and arm's frame period (master and feedback), s.
    input_period_s: float
    #: The canplayer fixture's timestamps are stretched by this factor.
    playback_stretch: float
    #: orion-sim's ground-truth sample rate (--truth-hz): the tests score from the
    #: bus, the simulator's truth only feeds its progress line.
    truth_hz: float = 100.0
    #: The daemon's heartbeat rate.
    status_hz: float = 10.0
    #: The daemon's workspace-margin walk rate (a walk step per tick).
    margin_hz: float = 50.0
    #: orion-sim's plant sub-step rate (``internal_rate_hz`` of hwconfig/sim_plant.yaml).
    plant_hz: float = 1000.0


#: The shipped configuration's rates: where the kernel has vcan (a real machine).
SHIPPED = RateProfile("shipped", 100.0, 50.0, 50.0, 0.01, 1.0)
#: The emulated (TCG) guest of tools/vcan_tier.py cannot hold the shipped rates: its two
#: vCPUs run the daemon, the simulator, candump and the test at ~1/20 of native speed
#: (docs/vcan-tier.md). At half the rates the daemon and the simulator each took 91-95 %
#: of a vCPU and commands came at 40 of 50 Hz on an idle host; at a quarter (25 Hz,
#: frames every 40 ms) they took 82 and 84 % and commands came at 22.8 of 25 Hz on an
#: idle host once the tier had grown (fresh clone, 20:55), so every rate is a fifth of
#: the shipped one; the master and feedback timeouts are 5 frame periods. At a fifth the
#: two still took 90 % each (commands 17.2 of 20 Hz): most of the simulator's work is
#: its 100 Hz ground truth (22 of 30 ms per simulated second natively,
#: tools/bench_sim.py), which the tests do not use, so it samples at 10 Hz here. The
#: daemon's longest tick was its status tick (heartbeat + six margin-walk steps: 1.45 ms
#: mean natively against 0.16 ms for a command tick), which in a guest ~30x slower than
#: native held the loop past the 50 ms command deadline behind it (commands 14.6 of 20
#: Hz in a slow guest). The margin walk is now a task of its own, one step a tick (0.22
#: ms natively), here at 10 Hz, a fifth of the shipped 50: no tick is longer than 0.3 ms
#: natively, and the daemon took 51 % of a vCPU, commands 19.9 of 20 Hz (23:14 run).
#: Every daemon runs at the shipped unit's SCHED_FIFO 10 (schedule_like_the_unit): at
#: normal priority a slow guest's command lateness p99 was a whole 50 ms period with 39
#: overruns in 2982 ticks, on an equally slow one at the unit's 25 ms with 3 in 2905.
#: Master and feedback frames come every 100 ms, half the command rate: on a slow host
#: (12-24 14:31, fresh clone) the daemon took 77 % and the simulator 82 % of a vCPU
#: with frames every 50 ms, and commands came at 18.6 of 20 Hz (40 overruns, lateness
#: p99 a whole period) where a fast one had given 49 and 53 % and 20.05 Hz. Every frame
#: is a system call into the emulated kernel for its sender, each receiver and the
#: three recorders, so the input frames are what was cut; the command rate stays.
#: The simulated arm sub-steps at 250 Hz instead of 1 kHz. The simulator took as much of
#: a vCPU as the daemon (49-58 % against 45-57 %), and its plant steps at 1 kHz whatever
#: the frame rates: natively 11-12 ms of CPU per simulated second at 1 kHz against 3-4 ms
#: at 250 Hz (same minute). In virtual time the coarser step moves the tool by less than
#: 0.01 cm (compensated paper_r10_10_10_s05: 1.117 -> 1.110 cm RMS |d|;
#: paper_r20_20_00_s10: 6.441 -> 6.431 cm). First guest run with it: simulator 42 %,
#: daemon 56 % of a vCPU.
TCG_GUEST = RateProfile(
    "tcg-guest",
    20.0,
    10.0,
    10.0,
    0.1,
    5.0,
    truth_hz=10.0,
    status_hz=5.0,
    margin_hz=10.0,
    plant_hz=250.0,
)
PROFILES = {p.name: p for p in (SHIPPED, TCG_GUEST)}
#: VCAN_TIER_PROFILE names one; default: tcg-guest inside the tier's guest, else shipped.
PROFILE = PROFILES[
    os.environ.get("VCAN_TIER_PROFILE")
    or (TCG_GUEST.name if os.environ.get("VCAN_TIER_IN_GUEST") == "1" else SHIPPED.name)
]
# Compensated run: seconds recorded after engagement, and the start of the scored
# window within it.
COMP_WINDOW_S = 20.0
COMP_SETTLE_S = 2.0
# World tool deviation allowed while compensated, per axis: the in-process tolerance.
RMS_TOLERANCE_M, MAX_TOLERANCE_M = 0.01, 0.03
# A periodic stream "keeps its rate" with at least this share of its frames on the bus.
RATE_SHARE = 0.95

ID_COMMAND_A, ID_COMMAND_B, ID_COMMAND_AUX = 0x100, 0x101, 0x102
ID_COMMANDS = (ID_COMMAND_A, ID_COMMAND_B, ID_COMMAND_AUX)
ID_STATUS = 0x108
ID_MASTER_A, ID_MASTER_B = 0x110, 0x111
ID_FEEDBACK_A, ID_FEEDBACK_B = 0x120, 0x121
ID_NAV_POSE = (0x200, 0x201, 0x202)

# candump filters (id:mask) for what the tests read.
COMMANDS_AND_STATUS = ((0x100, 0x7FC), (ID_STATUS, 0x7FF))  # 0x100..0x103 and 0x108
FEEDBACK_AB = ((0x120, 0x7FE),)  # 0x120, 0x121
MASTER_AB = ((0x110, 0x7FE),)  # 0x110, 0x111
NAV_ALL = ((0x200, 0x7FC),)  # 0x200..0x203
NOT_READY = (
    Status.MASTER_STALE
    | Status.FEEDBACK_STALE
    | Status.NAV_STALE
    | Status.PREDICTOR_NOT_READY
    | Status.NO_POSITION
)

FloatArray = NDArray[np.float64]
CompletedText = subprocess.CompletedProcess[str]


# ------------------------------------------------------------------ frames off the bus


class Frame(NamedTuple):
    """One ``candump -L`` line: kernel receive time, link, standard ID, payload."""

    t: float
    channel: str
    frame_id: int
    data: bytes

    @property
    def crc_ok(self) -> bool:
        return len(self.data) == 8 and crc8(self.frame_id, self.data[:7]) == self.data[7]

    @property
    def mode(self) -> int:
        """Mode of a command frame (byte 6, high nibble) or a heartbeat (byte 0, low)."""
        if self.frame_id == ID_STATUS:
            return self.data[0] & 0x0F
        return self.data[6] >> 4

    @property
    def counter(self) -> int:
        """Alive counter of a command frame (byte 6, low nibble)."""
        return self.data[6] & 0x0F

    @property
    def faults(self) -> int:
        """Fault bits of a heartbeat."""
        return int.from_bytes(self.data[1:3], "little")


def parse_frame(line: str) -> Frame | None:
    """A classic 11-bit frame from a ``candump -L`` line; None for anything else.

    A trailing direction flag (``R``/``T``, as python-can writes logs) is ignored.
    """
    fields = line.split()
    if len(fields) < 3:
        return None
    stamp, channel, frame = fields[0:3]
    frame_id, sep, payload = frame.partition("#")
    if sep != "#" or len(frame_id) != 3 or payload.startswith(("#", "R")):
        return None
    return Frame(float(stamp.strip("()")), channel, int(frame_id, 16), bytes.fromhex(payload))


class FilteredCandump(CandumpRecorder):
    """The tier's candump recorder with kernel filters per link, read without python-can.

    ``filters`` maps each link to (id, mask) pairs; an empty tuple records everything
    on that link. The recorder's sync frame passes a filter of its own.
    """

    def __init__(
        self,
        filters: Mapping[str, Sequence[tuple[int, int]]],
        log_path: Path,
        *,
        lifetime: float,
    ) -> None:
        super().__init__(list(filters), log_path, lifetime=lifetime)
        specs = []
        for channel, pairs in filters.items():
            if pairs:
                parts = [f"{i:03X}:{m:03X}" for i, m in pairs] + [f"{SYNC_ID:08X}:1FFFFFFF"]
                specs.append(",".join([channel, *parts]))
            else:
                specs.append(channel)
        self.argv = ["stdbuf", "-oL", "candump", "-L", *specs]
        self._parsed: list[Frame] = []
        self._seen_lines = 0

    def frames(self) -> list[Frame]:
        """Every recorded standard frame so far, parsed once."""
        lines = self.lines
        for line in lines[self._seen_lines :]:
            frame = parse_frame(line)
            if frame is not None:
                self._parsed.append(frame)
        self._seen_lines = len(lines)
        return list(self._parsed)

    def select(self, *ids: int, channel: str | None = None) -> list[Frame]:
        return [
            f
            for f in self.frames()
            if f.frame_id in ids and (channel is None or f.channel == channel)
        ]

    def wait(
        self, match: Callable[[Frame], bool], timeout: float, what: str, *, start: int = 0
    ) -> Frame:
        """The first recorded frame ``match`` accepts, polling up to ``timeout`` seconds.

        ``start``: frames recorded before that index (``len(frames())`` at some earlier
        moment) are not looked at, so a frame from before a request cannot answer it.
        """
        deadline = time.monotonic() + timeout
        checked = start
        while True:
            frames = self.frames()
            for frame in frames[checked:]:
                if match(frame):
                    return frame
            checked = len(frames)
            if not self.running:
                raise AssertionError(f"candump ended while waiting for {what}")
            if time.monotonic() >= deadline:
                raise AssertionError(f"no {what} in {timeout} s ({checked} other frames)")
            time.sleep(0.05)


def dump_to_file(spawn: SpawnFactory, *specs: str, ready: Sequence[str]) -> ManagedProcess:
    """``candump -L SPECS`` writing straight into a file, once each ``ready`` text is in it.

    For the high-rate frames a test only reads afterwards: parsing them live in this
    process would take CPU from the daemon in the guest.
    """
    dump = spawn("stdbuf", "-oL", "candump", "-L", *specs, lifetime=300.0)
    wait_until(
        lambda: all(text in dump.stdout_text() for text in ready),
        30,
        what=f"candump writing {', '.join(ready)}",
    )
    return dump


def dumped_frames(dump: ManagedProcess) -> list[Frame]:
    """The frames a ``dump_to_file`` candump wrote, after ending it (SIGINT flushes)."""
    dump.stop(signal.SIGINT)
    return [f for line in dump.stdout_text().splitlines() if (f := parse_frame(line))]


class CaptureFactory(Protocol):
    def __call__(
        self, filters: Mapping[str, Sequence[tuple[int, int]]], *, lifetime: float = 300.0
    ) -> FilteredCandump: ...


@pytest.fixture
def capture(can_utils: tuple[str, str], tmp_path: Path) -> Iterator[CaptureFactory]:
    """``capture({"vcan0": [(id, mask)...]})``: a started FilteredCandump, stopped at teardown."""
    recorders: list[FilteredCandump] = []

    def factory(
        filters: Mapping[str, Sequence[tuple[int, int]]], *, lifetime: float = 300.0
    ) -> FilteredCandump:
        log_path = tmp_path / f"candump-{len(recorders)}.log"
        recorder = FilteredCandump(filters, log_path, lifetime=lifetime)
        recorders.append(recorder)
        recorder.start(timeout=30.0)
        return recorder

    yield factory
    for recorder in recorders:
        recorder.stop()


def command_in(mode: Mode) -> Callable[[Frame], bool]:
    """Matches an ARM_CMD_A frame produced in ``mode``."""
    return lambda f: f.frame_id == ID_COMMAND_A and f.mode == mode


def status_in(mode: Mode) -> Callable[[Frame], bool]:
    """Matches a DAEMON_STATUS frame reporting ``mode``."""
    return lambda f: f.frame_id == ID_STATUS and f.mode == mode


def ready_status(frame: Frame) -> bool:
    """A heartbeat saying master, feedback and navigation flow and the predictor is ready."""
    return frame.frame_id == ID_STATUS and frame.crc_ok and not frame.faults & NOT_READY


def dedupe(values: Sequence[Any]) -> list[Any]:
    """Consecutive repeats collapsed: the sequence of distinct states in order."""
    out: list[Any] = []
    for value in values:
        if not out or out[-1] != value:
            out.append(value)
    return out


def decode_all(codec: Codec, frames: Sequence[Frame]) -> list[Record]:
    out: list[Record] = []
    for f in frames:
        rec = codec.decode(f.frame_id, f.data, f.t)
        assert not isinstance(rec, Rejected), f"undecodable frame {f}: {rec}"
        out.append(rec)
    return out


# ---------------------------------------------------------------------- processes


def cpu_seconds(pid: int) -> float:
    """User + system CPU time of a running process (/proc), in seconds."""
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


@dataclass
class Rig:
    """The module's daemon (and later its simulator) and where their files are."""

    cfg: Config
    codec: Codec
    workdir: Path
    config_path: Path
    socket: Path
    daemon: ManagedProcess
    sim: ManagedProcess | None = None
    processes: list[ManagedProcess] = field(default_factory=list)
    #: The daemon's scheduling (:func:`schedule_like_the_unit`), for the reports.
    scheduling: str = "normal priority"
    #: The simulator's (:func:`schedule_like_an_arm_controller`).
    sim_scheduling: str = "normal priority"

    def orionctl(self, *args: str, timeout: float = ORIONCTL_TIMEOUT) -> CompletedText:
        return subprocess.run(
            [resolve_program("orionctl"), "--socket", str(self.socket), *args],
            capture_output=True,
            text=True,
            timeout=timeout,
            check=False,
            stdin=subprocess.DEVNULL,
        )

    def status(self) -> dict[str, Any]:
        result = self.orionctl("status", "--json")
        assert result.returncode == 0, f"orionctl status: {result.returncode} {result.stderr}"
        snapshot: dict[str, Any] = json.loads(result.stdout)
        return snapshot

    def request_mode(self, mode: str, timeout: float = 60.0) -> str:
        """``orionctl mode MODE``, retried while the daemon refuses (exit 1), with a deadline."""
        deadline = time.monotonic() + timeout
        refusals: list[str] = []
        while True:
            result = self.orionctl("mode", mode)
            if result.returncode == 0:
                return result.stdout.strip()
            assert result.returncode == 1, (
                f"orionctl mode {mode}: exit {result.returncode}: {result.stderr.strip()}"
            )
            refusals.append(result.stderr.strip())
            if time.monotonic() >= deadline:
                raise AssertionError(f"orionctl mode {mode} refused until the deadline: {refusals}")

    def assert_daemon_alive(self) -> None:
        assert self.daemon.running, f"orion-daemon exited:\n{self.daemon.stderr_text()[-3000:]}"

    def cpu(self) -> dict[str, float]:
        """CPU seconds used so far by the daemon, the simulator and this test process."""
        out = {"daemon": cpu_seconds(self.daemon.pid), "test": time.process_time()}
        if self.sim is not None and self.sim.running:
            out["sim"] = cpu_seconds(self.sim.pid)
        return out


def cpu_since(rig: Rig, before: Mapping[str, float], wall: float) -> str:
    now = rig.cpu()
    used = {k: now[k] - before[k] for k in now if k in before}
    return ", ".join(f"{k} {v:.1f} s ({100 * v / wall:.0f} %)" for k, v in used.items())


def start_process(rig_dir: Path, program: str, *args: str) -> ManagedProcess:
    return ManagedProcess(
        [resolve_program(program), *args], rig_dir, lifetime=PROCESS_LIFETIME, cwd=REPO
    )


def daemon_args(config_path: Path, socket_path: Path, *extra: str) -> tuple[str, ...]:
    """orion-daemon's arguments in the tier: the profile's config on vcan0/vcan1."""
    return (
        "--config",
        str(config_path),
        "--interface",
        "socketcan",
        "--channel-map",
        CHANNEL_MAP,
        "--socket",
        str(socket_path),
        *extra,
    )


@pytest.fixture(scope="module")
def rig(can_utils: tuple[str, str], tmp_path_factory: pytest.TempPathFactory) -> Iterator[Rig]:
    """orion-daemon on vcan0/vcan1 for the whole module, up once its log says so."""
    workdir = tmp_path_factory.mktemp("e2e")
    config_path = profile_config(workdir)
    cfg = load_config(config_path)
    socket_path = workdir / "control.sock"
    started = time.monotonic()
    daemon = start_process(workdir, "orion-daemon", *daemon_args(config_path, socket_path))
    rig = Rig(
        cfg, Codec.from_config(cfg), workdir, config_path, socket_path, daemon, processes=[daemon]
    )
    rig.scheduling = schedule_like_the_unit(daemon)
    try:
        daemon.wait_for_output('"daemon_started"', timeout=START_TIMEOUT, stream="stderr")
        print(
            f"\norion-daemon up in {time.monotonic() - started:.1f} s; rate profile"
            f" {PROFILE.name}: commands {PROFILE.command_hz:g} Hz, compensation"
            f" {PROFILE.compensation_hz:g} Hz, predictor {PROFILE.predictor_hz:g} Hz,"
            f" master and feedback every {1000 * PROFILE.input_period_s:g} ms, simulated"
            f" plant at {PROFILE.plant_hz:g} Hz; daemon at"
            f" {rig.scheduling}"
        )
        yield rig
    finally:
        for process in reversed(rig.processes):
            process.stop()


def profile_config(workdir: Path) -> Path:
    """The shipped config with the rates of :data:`PROFILE` (daemon and simulator alike)."""
    raw = yaml.safe_load(CONFIG.read_text())
    raw["arm"]["urdf"] = str((CONFIG.parent / raw["arm"]["urdf"]).resolve())
    raw["can"]["dbc"] = str((CONFIG.parent / raw["can"]["dbc"]).resolve())
    for stream in ("master", "feedback"):
        raw["can"][stream]["period_s"] = PROFILE.input_period_s
        shipped_timeout = float(raw["can"][stream]["timeout_s"])
        raw["can"][stream]["timeout_s"] = max(shipped_timeout, 5 * PROFILE.input_period_s)
    raw["tasks"]["command_hz"] = PROFILE.command_hz
    raw["tasks"]["compensation_hz"] = PROFILE.compensation_hz
    raw["tasks"]["predictor_hz"] = PROFILE.predictor_hz
    raw["tasks"]["status_hz"] = PROFILE.status_hz
    raw["tasks"]["margin_hz"] = PROFILE.margin_hz
    path = workdir / f"profile-{PROFILE.name}.yaml"
    path.write_text(yaml.safe_dump(raw, sort_keys=False))
    return path


def profile_plant(workdir: Path) -> Path:
    """The shipped simulated plant with the sub-step rate of :data:`PROFILE`."""
    raw = yaml.safe_load(PLANT.read_text())
    raw["internal_rate_hz"] = PROFILE.plant_hz
    path = workdir / f"plant-{PROFILE.name}.yaml"
    path.write_text(yaml.safe_dump(raw, sort_keys=False))
    return path


@pytest.fixture
def with_sim(rig: Rig) -> Rig:
    """The module's rig with orion-sim running the scenario (started on first use)."""
    if rig.sim is None:
        rig.sim = start_process(
            rig.workdir,
            "orion-sim",
            "--config",
            str(rig.config_path),
            "--scenario",
            SCENARIO,
            "--interface",
            "socketcan",
            "--channel-map",
            CHANNEL_MAP,
            "--duration",
            str(PROCESS_LIFETIME),
            "--report-every",
            "10",
            "--truth-hz",
            f"{PROFILE.truth_hz:g}",
            "--plant",
            str(profile_plant(rig.workdir)),
        )
        rig.processes.append(rig.sim)
        rig.sim_scheduling = schedule_like_an_arm_controller(rig.sim)
    return rig


def sim_progress(rig: Rig) -> str:
    """The simulator's last progress line (its ground truth, for the report)."""
    if rig.sim is None:
        return "-"
    lines = [line for line in rig.sim.stderr_text().splitlines() if "sim_progress" in line]
    return lines[-1] if lines else "-"


# ---------------------------------------------------------------------- 1. bypass


CANTOOLS_LINE = re.compile(
    r"^\((?P<ts>[\d.]+)\)\s+(?P<channel>\S+)\s+(?P<frame>\S+)\s+::\s+(?P<body>.*)$"
)
CANTOOLS_SIGNAL = re.compile(r"(\w+): ([^,()]+?)(?: (?:rad|m|s|deg|m/s))?(?=, |\)$)")


@dataclass(frozen=True)
class Decoded:
    """One frame as cantools' command line decoded it."""

    frame_id: int
    data: bytes
    name: str
    signals: dict[str, str]

    def number(self, signal: str) -> float:
        return float(self.signals[signal])


def cantools_decode(log: Path) -> list[Decoded]:
    """``python -m cantools decode --single-line DBC < log``, one Decoded per frame."""
    with log.open() as stdin:
        result = subprocess.run(
            [sys.executable, "-m", "cantools", "decode", "--single-line", str(DBC)],
            stdin=stdin,
            capture_output=True,
            text=True,
            timeout=120,
            check=False,
        )
    assert result.returncode == 0, result.stderr
    out: list[Decoded] = []
    for line in result.stdout.splitlines():
        match = CANTOOLS_LINE.match(line.strip())
        assert match is not None, f"cantools printed an unexpected line: {line!r}"
        frame_id, _, payload = match["frame"].partition("#")
        name, _, rest = match["body"].partition("(")
        signals = dict(CANTOOLS_SIGNAL.findall("(" + rest))
        out.append(Decoded(int(frame_id, 16), bytes.fromhex(payload), name, signals))
    return out


def cansend_role(codec: Codec, role: str, values: Sequence[float], counter: int) -> None:
    frame_id, payload = codec.encode(role, values, counter)
    result = run_canutil(["cansend", ARM, f"{frame_id:03X}#{payload.hex().upper()}"])
    assert result.returncode == 0, result.stderr


def test_bypass_master_frames_come_back_as_limited_commands(
    rig: Rig, capture: CaptureFactory, tmp_path: Path
) -> None:
    """A continuous master stream past the joint limits comes back clamped, one set per cycle.

    The daemon passes the master through only while its stream is whole (MASTER_ARM_A,
    MASTER_ARM_B and MASTER_AUX fresh, deadman pressed): the stream is played with
    canplayer, one complete cycle per master period, as a master arm sends it.
    """
    assert rig.sim is None, "the bypass test needs the arm bus without the simulator: run it first"
    codec = rig.codec
    recorder = capture({ARM: COMMANDS_AND_STATUS})
    recorder.wait(lambda f: f.frame_id == ID_STATUS, 30, "heartbeat")
    az, _, elbow = rig.cfg.arm.joints[0:3]
    # Within the DBC range (J1 ±1.2, J3 -1.7..1.2) but past the joint limits on purpose.
    sent_a = [(1.15, 0.7, -1.65)]
    sent_b = [(0.21, -0.33, 1.5)]
    cycles = 40
    period = PROFILE.input_period_s
    lines = []
    for k in range(cycles):
        t = 1_700_000_000.0 + k * period
        for role, values in (
            ("master_a", sent_a[0]),
            ("master_b", sent_b[0]),
            ("master_aux", (0.05, 0.0, 1.0)),  # jaw, no compensation request, deadman pressed
        ):
            frame_id, payload = codec.encode(role, values, k)
            lines.append(f"({t:.6f}) can0 {frame_id:03X}#{payload.hex().upper()}")
    played = tmp_path / "master.log"
    played.write_text("\n".join(lines) + "\n")
    result = run_canutil(["canplayer", "-I", str(played), f"{ARM}=can0"], 120)
    assert result.returncode == 0, result.stderr

    _, last_b = codec.encode("command_b", [*sent_b[-1], float(Mode.BYPASS)], 0)
    recorder.wait(
        lambda f: f.frame_id == ID_COMMAND_B and f.data[0:6] == last_b[0:6], 30, "last B command"
    )
    _, jaw = codec.encode("command_aux", [0.05, float(Mode.BYPASS)], 0)
    recorder.wait(
        lambda f: f.frame_id == ID_COMMAND_AUX and f.data[0:2] == jaw[0:2], 30, "jaw command"
    )
    # A clamped command shows in the next heartbeat.
    recorder.wait(
        lambda f: f.frame_id == ID_STATUS and bool(f.faults & Status.LIMIT_CLAMPED),
        30,
        "heartbeat with LIMIT_CLAMPED",
    )
    recorder.stop()

    decoded = cantools_decode(recorder.log_path)
    commands = [d for d in decoded if d.frame_id in ID_COMMANDS]
    assert commands, "no command frame on the bus"
    for d in commands:
        assert len(d.data) == 8
        assert crc8(d.frame_id, d.data[:7]) == d.data[7], f"bad CRC on {d}"
        assert int(d.signals["CRC"]) == d.data[7]
        assert d.signals["Mode"] == "BYPASS", d
    # One alive counter per command set: A, B and AUX of a set share it, and it counts
    # up by one per set and wraps at 16, so each ID's counters run on without a gap.
    # (AUX, the jaw, joins the sets from the first MASTER_AUX on.)
    per_id = {
        frame_id: [int(d.signals["Counter"]) for d in commands if d.frame_id == frame_id]
        for frame_id in ID_COMMANDS
    }
    # (A set may lack a frame when a master cycle's frames straddle its close, so the
    # sets are read from all three IDs in time order.)
    for frame_id in ID_COMMANDS:
        assert per_id[frame_id], f"no frame {frame_id:#x}"
    sets = [k for k, _ in itertools.groupby(int(d.signals["Counter"]) for d in commands)]
    assert sets == [(sets[0] + i) % 16 for i in range(len(sets))], sets

    def limited(q: Sequence[float], first: int) -> tuple[float, ...]:
        joints = rig.cfg.arm.joints[first : first + 3]
        return tuple(min(max(v, j.min), j.max) for v, j in zip(q, joints, strict=True))

    def seen(name: str, signals: tuple[str, str, str]) -> list[tuple[float, ...]]:
        return dedupe([tuple(d.number(s) for s in signals) for d in commands if d.name == name])

    # Every command is the master's pose clamped into the limits: while the stream is
    # whole it is passed through, and before it is (the first frames of the first cycle)
    # the daemon holds the clamped pose it has; after it, it holds the last one.
    want_a = dedupe([limited(q, 0) for q in sent_a])
    got_a = seen("ARM_CMD_A", ("J1", "J2", "J3"))
    assert len(got_a) == len(want_a), (got_a, want_a)
    np.testing.assert_allclose(np.array(got_a), np.array(want_a), atol=Q_STEP)
    # The clamped values sit on the limits, not past them by a rounding step.
    assert max(q[0] for q in got_a) <= az.max + 1e-9
    assert max(q[0] for q in got_a) == pytest.approx(az.max, abs=Q_STEP)
    assert min(q[2] for q in got_a) >= elbow.min - 1e-9
    assert min(q[2] for q in got_a) == pytest.approx(elbow.min, abs=Q_STEP)
    want_b = dedupe([limited(q, 3) for q in sent_b])
    got_b = seen("ARM_CMD_B", ("J4", "J5", "J6"))
    assert len(got_b) == len(want_b), (got_b, want_b)
    np.testing.assert_allclose(np.array(got_b), np.array(want_b), atol=Q_STEP)
    jaws = [d.number("Jaw") for d in commands if d.name == "ARM_CMD_AUX"]
    assert jaws[-1] == pytest.approx(0.05, abs=JAW_STEP)
    beats = [d for d in decoded if d.frame_id == ID_STATUS]
    assert beats
    assert all(d.signals["Mode"] == "BYPASS" for d in beats)
    rig.assert_daemon_alive()


# ------------------------------------------------------------- 1b. canplayer fixture


FIXTURE = REPO / "tests" / "data" / "cosim_paper_r10_comp.log"


def stretched(lines: Sequence[str], factor: float) -> list[str]:
    """``candump -L`` lines with the time since the first one multiplied by ``factor``."""
    if factor == 1.0:
        return list(lines)
    t0 = float(lines[0].split()[0].strip("()"))
    out = []
    for line in lines:
        stamp, rest = line.split(maxsplit=1)
        t = t0 + factor * (float(stamp.strip("()")) - t0)
        out.append(f"({t:.6f}) {rest}")
    return out


def test_canplayer_fixture_drives_the_daemon(
    rig: Rig, capture: CaptureFactory, tmp_path: Path
) -> None:
    """The committed co-simulation log (can0 = arm, can1 = nav) played onto vcan.

    Only its inputs are played: canplayer sends every frame of a log, and the recorded
    daemon's commands and heartbeats would mix with the live daemon's. In the
    tcg-guest profile its timestamps are stretched ×5 (master and feedback at 20 Hz).
    """
    assert rig.sim is None, "the playback needs the buses without the simulator: run it early"
    inputs = tmp_path / "inputs.log"
    # Every frame the daemon sends (commands, heartbeat, workspace margin).
    own_roles = (
        "command_a",
        "command_b",
        "command_aux",
        "status",
        "status_margin",
        "status_inputs",
    )
    own_ids = {f"{rig.codec.frame_id(role):03X}" for role in own_roles}
    lines = FIXTURE.read_text().splitlines()
    played = [line for line in lines if line.split()[2].split("#")[0] not in own_ids]
    played = stretched(played, PROFILE.playback_stretch)
    assert {line.split()[1] for line in played} == {"can0", "can1"}
    inputs.write_text("\n".join(played) + "\n")
    master_a = [parse_frame(line) for line in played if line.split()[2].startswith("110#")]
    q_master = {tuple(f.data[0:6]) for f in master_a if f is not None}
    assert len(q_master) == 1, "the fixture's master arm is expected to stand still"

    recorder = capture({ARM: (*COMMANDS_AND_STATUS, (ID_MASTER_A, 0x7FF))})
    recorder.wait(lambda f: f.frame_id == ID_STATUS, 30, "heartbeat")
    before = rig.status()
    started = time.time()
    result = run_canutil(["canplayer", "-I", str(inputs), f"{ARM}=can0", f"{NAV}=can1"], 120)
    finished = time.time()
    assert result.returncode == 0, result.stderr
    recorder.wait(lambda f: f.frame_id == ID_STATUS and f.t > finished, 30, "heartbeat after")
    after = rig.status()
    recorder.stop()
    rig.assert_daemon_alive()

    frames = recorder.frames()
    masters = [f for f in frames if f.frame_id == ID_MASTER_A and started <= f.t <= finished]
    assert masters, "candump saw none of the played master frames"
    # Bypass passes every master frame on at once as a command; the stale-master hold
    # (which repeats the last command) starts only when no master frame came for the
    # master timeout, so up to then every ARM_CMD_A answers one played master frame.
    stale_s = rig.cfg.can.master.timeout_s
    window = (masters[0].t, masters[-1].t + stale_s)
    commands = [f for f in frames if f.frame_id == ID_COMMAND_A and window[0] <= f.t < window[1]]
    # A hold tick may still repeat the earlier command before the first frame is read.
    first = next((i for i, f in enumerate(commands) if tuple(f.data[0:6]) in q_master), 0)
    commands = commands[first:]
    beats = [f for f in frames if f.frame_id == ID_STATUS and started <= f.t <= finished]
    rejected = {
        reason: n - before["rejected"].get(reason, 0)
        for reason, n in after["rejected"].items()
        if n != before["rejected"].get(reason, 0)
    }
    print(
        f"\ncanplayer: {len(played)} frames in {finished - started:.1f} s"
        f" ({len(master_a)} ARM_MASTER_A); candump saw {len(masters)} ARM_MASTER_A and"
        f" {len(commands)} ARM_CMD_A answering them, {len(beats)} heartbeats; daemon"
        f" rejected {rejected}"
    )
    # No frame is lost anywhere. The fixture's alive counters run on without a gap, so
    # a played frame the daemon missed would show as a counter_skip (or, 15 in a row, a
    # counter_repeat); one candump missed shows as a missing frame or counter gap here.
    assert rejected == {}, rejected
    assert len(masters) == len(master_a), "candump missed played master frames"
    # Commands come as sets: one per master cycle while the stream is passed through, one
    # per command tick while the daemon joins the master or holds (the per-frame rules of
    # docs/can-frames.md), so their count is not the played frames'; that none of those
    # was lost is what the rejection counters (every counter gap would show) and candump
    # say. Every set carries the master's (clamped) pose, counters without a gap.
    assert commands, "no command answered the played master frames"
    # One counter per command set (A, B and AUX of a set share it): in time order the
    # sets' counters run on by one. (A set may lack its A frame when a master cycle's
    # frames straddle the set's close, so the sets are read from all three IDs.)
    in_window = [
        f for f in frames if f.frame_id in ID_COMMANDS and commands[0].t <= f.t <= commands[-1].t
    ]
    sets = [k for k, _ in itertools.groupby(f.counter for f in in_window)]
    gaps = [(b - a) % 16 for a, b in itertools.pairwise(sets)]
    assert set(gaps) == {1}, Counter(gaps)
    assert all(f.crc_ok and f.mode == Mode.BYPASS for f in commands)
    assert {tuple(f.data[0:6]) for f in commands} == q_master
    # The daemon took every stream: master, feedback and navigation fresh, predictor ready.
    fresh = [f for f in beats if ready_status(f)]
    assert fresh, [hex(f.faults) for f in beats]


# ------------------------------------------------------------------ 2. mode switches


def test_cli_switches_modes_visible_on_the_bus(with_sim: Rig, capture: CaptureFactory) -> None:
    rig = with_sim
    started = time.monotonic()
    recorder = capture({ARM: COMMANDS_AND_STATUS})
    # The simulator is up and the predictor has enough navigation: from the heartbeat.
    recorder.wait(ready_status, START_TIMEOUT, "heartbeat with every input fresh")
    print(f"\nsimulator flowing and predictor ready after {time.monotonic() - started:.1f} s")
    steps = [
        ("compensated", Mode.COMPENSATED, "bypass -> compensated"),
        ("hold", Mode.HOLD, "compensated -> hold"),
        ("bypass", Mode.BYPASS, "hold -> bypass"),
    ]
    for name, mode, printed in steps:
        asked = time.monotonic()
        # The last step returns to bypass, which the first heartbeats already showed:
        # only frames recorded after the request may answer it.
        mark = len(recorder.frames())
        output = rig.request_mode(name)
        assert printed in output, output
        recorder.wait(command_in(mode), 30, f"command frame in {name}", start=mark)
        recorder.wait(status_in(mode), 30, f"heartbeat in {name}", start=mark)
        print(f"orionctl mode {name}: on the bus {time.monotonic() - asked:.1f} s after asking")
    recorder.stop()

    want = [int(Mode.BYPASS), int(Mode.COMPENSATED), int(Mode.HOLD), int(Mode.BYPASS)]
    for frame_id in ID_COMMANDS:
        modes = dedupe([f.mode for f in recorder.select(frame_id)])
        assert modes[-len(want) :] == want, (hex(frame_id), modes)
    beats = recorder.select(ID_STATUS)
    assert all(f.crc_ok for f in beats)
    modes = dedupe([f.mode for f in beats])
    assert modes[-len(want) :] == want, modes
    rig.assert_daemon_alive()


# ------------------------------------------------------------------ 3. compensated


@dataclass(frozen=True)
class JointSeries:
    t: FloatArray
    q: FloatArray  # (N, 6)


def after_a_half() -> Callable[[Frame], bool]:
    """A ``wait`` match for the first MASTER_ARM_B recorded after a MASTER_ARM_A: a
    capture may start between the two halves of a period, and a B half alone is
    no joint vector (:func:`joint_series`)."""
    seen_a = False

    def match(frame: Frame) -> bool:
        nonlocal seen_a
        if frame.frame_id == ID_MASTER_A:
            seen_a = True
        return seen_a and frame.frame_id == ID_MASTER_B

    return match


def joint_series(records: Sequence[Record]) -> JointSeries:
    """Full joint vectors, one per B half (sent after its A half in the same period)."""
    half: list[float] | None = None
    times: list[float] = []
    rows: list[list[float]] = []
    for rec in records:
        if not isinstance(rec, MasterArmHalf | ArmFeedbackHalf | CommandHalf):
            continue
        if rec.first_joint == 0:
            half = list(rec.q)
        elif half is not None:
            times.append(rec.t)
            rows.append([*half, *rec.q])
    return JointSeries(np.array(times), np.array(rows, dtype=np.float64).reshape(-1, 6))


def nav_pose_at(records: Sequence[Record], t: FloatArray) -> FloatArray:
    """Vehicle pose (x, y, z, roll, pitch, yaw) from the NAV frames, interpolated at ``t``."""
    axes: dict[int, list[tuple[float, float]]] = {i: [] for i in range(6)}
    for rec in records:
        if isinstance(rec, NavSample) and rec.kind.value == "pose":
            for axis, value in zip(rec.axes, rec.values, strict=True):
                axes[axis].append((rec.t, value))
    out = np.empty((len(t), 6))
    for axis, points in axes.items():
        assert len(points) >= 2, f"too few navigation fixes for axis {axis}"
        ts = np.array([p[0] for p in points])
        vs = np.array([p[1] for p in points])
        out[:, axis] = np.interp(t, ts, np.unwrap(vs) if axis >= 3 else vs)
    return out


def kinematics(cfg: Config) -> ArmKinematics:
    model = load_arm_model(cfg.arm.urdf, cfg.arm.joint_names, cfg.arm.tool_frame)
    lower = [j.min for j in cfg.arm.joints]
    upper = [j.max for j in cfg.arm.joints]
    return ArmKinematics(model, cfg.arm.tool_frame, lower, upper, IkParams())


def world_tool(kin: ArmKinematics, cfg: Config, poses: FloatArray, q: FloatArray) -> FloatArray:
    """worldMvehicle · vehicleMarm (hwconfig arm.mount) · FK(q): the tool point in the world."""
    mount = cfg.arm.mount
    vehicle_m_arm = pose6_to_se3((*mount.xyz, *mount.rpy))
    return np.array(
        [
            np.asarray((pose6_to_se3(p) * vehicle_m_arm * kin.fk(qi)).translation)
            for p, qi in zip(poses, q, strict=True)
        ]
    ).reshape(-1, 3)


def cm(values: FloatArray) -> str:
    return "[" + " ".join(f"{100 * v:.2f}" for v in values) + "]"


def test_compensated_tool_holds_still_in_the_world(
    with_sim: Rig, capture: CaptureFactory, spawn: SpawnFactory
) -> None:
    rig = with_sim
    codec = rig.codec
    heartbeats = capture({ARM: ((ID_STATUS, 0x7FF),)}, lifetime=COMP_WINDOW_S + 200)
    heartbeats.wait(ready_status, START_TIMEOUT, "heartbeat with every input fresh")
    # The master arm's pose, from a short recording of its frames before engaging.
    masters = capture({ARM: MASTER_AB})
    masters.wait(after_a_half(), 30, "MASTER_ARM_B after a MASTER_ARM_A")
    masters.stop()
    master = joint_series(decode_all(codec, masters.select(ID_MASTER_A, ID_MASTER_B)))
    assert len(master.t) > 0
    q_master = master.q[-1]
    dump = dump_to_file(
        spawn,
        f"{ARM},{ID_COMMAND_A:03X}:7FF,{ID_FEEDBACK_A:03X}:7FE",
        f"{NAV},{ID_NAV_POSE[0]:03X}:7FC",
        ready=(f" {ARM} {ID_FEEDBACK_B:03X}#", f" {NAV} {ID_NAV_POSE[2]:03X}#"),
    )

    rig.request_mode("compensated")
    engaged = heartbeats.wait(status_in(Mode.COMPENSATED), 30, "compensated heartbeat")
    cpu_before, wall_before = rig.cpu(), time.monotonic()
    heartbeats.wait(
        lambda f: f.frame_id == ID_STATUS and f.t > engaged.t + COMP_WINDOW_S + 0.5,
        COMP_WINDOW_S + 90,
        "the end of the compensated window",
    )
    load = cpu_since(rig, cpu_before, time.monotonic() - wall_before)
    heartbeats.stop()
    rig.assert_daemon_alive()

    recorded = dumped_frames(dump)
    t_engage = next(f.t for f in recorded if command_in(Mode.COMPENSATED)(f))
    inside = [f for f in recorded if t_engage <= f.t <= t_engage + COMP_WINDOW_S]
    arm_frames = [f for f in inside if f.channel == ARM]
    feedback = joint_series(
        decode_all(codec, [f for f in arm_frames if f.frame_id in (ID_FEEDBACK_A, ID_FEEDBACK_B)])
    )
    commands = [f for f in arm_frames if f.frame_id == ID_COMMAND_A]
    beats = [f for f in heartbeats.select(ID_STATUS) if t_engage <= f.t <= t_engage + COMP_WINDOW_S]
    nav = decode_all(codec, [f for f in recorded if f.channel == NAV and f.frame_id in ID_NAV_POSE])
    fixes = len([f for f in inside if f.channel == NAV and f.frame_id == ID_NAV_POSE[0]])
    faults = Counter(str(bit.name) for f in beats for bit in Status if f.faults & bit)
    travel = np.abs(feedback.q - feedback.q[0]).max(axis=0)
    print(
        f"\ncompensated window {COMP_WINDOW_S:g} s: feedback {len(feedback.t) / COMP_WINDOW_S:.0f}"
        f" Hz, commands {len(commands) / COMP_WINDOW_S:.0f} Hz, nav fixes"
        f" {fixes / COMP_WINDOW_S:.1f} Hz, heartbeats {len(beats)}, faults in heartbeats"
        f" {dict(faults)}; joint travel rad {np.round(travel, 3)}; CPU {load}"
        f"\nsimulator at {rig.sim_scheduling}: {sim_progress(rig)}"
    )
    assert all(f.crc_ok for f in commands)
    assert all(f.mode == Mode.COMPENSATED for f in commands), "left compensated mode"

    kin = kinematics(rig.cfg)
    t = feedback.t
    poses = nav_pose_at(nav, t)
    tool = world_tool(kin, rig.cfg, poses, feedback.q)
    # Where the tool would be uncompensated: the master's pose, moved by the vehicle.
    unmoved = world_tool(kin, rig.cfg, poses, np.tile(q_master, (len(t), 1)))
    scored = t >= t_engage + COMP_SETTLE_S
    err = tool[scored] - tool[0]
    moved = unmoved[scored] - unmoved[0]
    rms = np.sqrt((err**2).mean(axis=0))
    peak = np.abs(err).max(axis=0)
    rms_moved = np.sqrt((moved**2).mean(axis=0))
    peak_moved = np.abs(moved).max(axis=0)
    print(
        f"world tool deviation from engagement, cm (x y z), {scored.sum()} samples over"
        f" {t[scored][-1] - t[scored][0]:.1f} s: compensated RMS {cm(rms)} max {cm(peak)};"
        f" uncompensated RMS {cm(rms_moved)} max {cm(peak_moved)}"
    )
    # Rates first: a starved run fails here, saying what it saw. Each executed command
    # tick advances the trajectory one period, so a daemon that misses ticks lags in
    # time and its tool deviation says nothing about the compensation.
    rate = len(commands) / COMP_WINDOW_S
    feedback_hz = len(feedback.t) / COMP_WINDOW_S
    print(
        f"command rate {rate:.1f} Hz of {PROFILE.command_hz:g} (profile {PROFILE.name}),"
        f" feedback {feedback_hz:.1f} Hz of {1 / PROFILE.input_period_s:g}; tolerance"
        f" {100 * RMS_TOLERANCE_M:g} cm RMS, {100 * MAX_TOLERANCE_M:g} cm max per axis"
    )
    record_figures(
        "compensated",
        profile=PROFILE.name,
        command_hz=round(rate, 2),
        profile_command_hz=PROFILE.command_hz,
        feedback_hz=round(feedback_hz, 2),
        rms_cm=[round(100 * float(v), 3) for v in rms],
        max_cm=[round(100 * float(v), 3) for v in peak],
        uncompensated_rms_cm=[round(100 * float(v), 3) for v in rms_moved],
        cpu=load,
        daemon_scheduling=rig.scheduling,
        sim_scheduling=rig.sim_scheduling,
        # The daemon's own account of each task (since start): where its time goes.
        tasks={
            name: {
                "ticks": t["ticks"],
                "overruns": t["overruns"],
                "compute_mean_us": t["compute"]["mean_us"],
                "lateness_p99_us": t["lateness"]["p99_us"],
            }
            for name, t in rig.status()["tasks"].items()
        },
    )
    assert rate >= RATE_SHARE * PROFILE.command_hz, (
        f"daemon starved: commands at {rate:.1f} Hz of {PROFILE.command_hz:g} (CPU {load})"
    )
    assert feedback_hz >= RATE_SHARE / PROFILE.input_period_s, (
        f"simulator starved: feedback at {feedback_hz:.1f} Hz (CPU {load})"
    )
    # The in-process tolerance (tests/test_compensated.py: virtual time, the commanded
    # pose, the true vehicle motion): 1 cm RMS and 3 cm max per axis. Here the tool's
    # pose is estimated from the bus, so it includes the 3 mm (1 sigma) navigation noise
    # interpolated between 5 Hz fixes (~0.3 cm RMS, ~1 cm at a peak) and the simulated
    # hydraulic arm. The same score from a virtual-time run of this scenario (feedback
    # angles, true vehicle pose, engaged at 2, 7 or 13 s): RMS 0.27-0.68 cm, max 0.65-1.18
    # cm per axis, the shipped and the tcg-guest rates alike; uncompensated 6-15 cm RMS.
    assert (rms < RMS_TOLERANCE_M).all(), rms
    assert (peak < MAX_TOLERANCE_M).all(), peak
    norm_rms = float(np.sqrt((err**2).sum(axis=1).mean()))
    norm_rms_moved = float(np.sqrt((moved**2).sum(axis=1).mean()))
    assert norm_rms_moved > 0.05, norm_rms_moved
    assert norm_rms < norm_rms_moved / 4, (norm_rms, norm_rms_moved)


# -------------------------------------------------------------------- 4. bad input


CANGEN_FRAME = re.compile(r"\b(?P<id>[0-9A-F]{3})#(?P<data>R|[0-9A-F.]*)")


def cangen_frames(stdout: str) -> Counter[tuple[int, bytes]]:
    """What ``cangen -v`` printed it sent, as a multiset of (ID, payload)."""
    sent: Counter[tuple[int, bytes]] = Counter()
    for line in stdout.splitlines():
        match = CANGEN_FRAME.search(line)
        if match is None:
            continue
        data = b"" if match["data"] == "R" else bytes.fromhex(match["data"].replace(".", ""))
        sent[(int(match["id"], 16), data)] += 1
    return sent


def softnet_dropped() -> int:
    """Frames the kernel dropped from its per-CPU input backlogs (/proc/net/softnet_stat)."""
    lines = Path("/proc/net/softnet_stat").read_text().split("\n")
    return sum(int(line.split()[1], 16) for line in lines if line.strip())


def daemon_ids(cfg: Config, bus: str) -> frozenset[int]:
    """The frame IDs the daemon accepts on ``bus`` (what its CAN edge listens to)."""
    codec = Codec.from_config(cfg)
    streams = {"master": cfg.can.master, "feedback": cfg.can.feedback, "nav": cfg.can.nav}
    return frozenset(
        codec.frame_id(role)
        for stream, roles in INPUT_ROLES.items()
        if streams[stream].bus == bus
        for role in roles
    )


#: Random frames cangen sends, and the gap between them: 500 frames/s on top of the
#: simulator's traffic, a rate the daemon reads in the guest with its socket queue
#: (~200 frames) far from full. A -g 0 burst instead overflows the queue at once, and
#: how many frames it then reads depends only on when it is scheduled.
FLOOD_FRAMES = 200
FLOOD_GAP_MS = 50


def test_random_flood_is_rejected_and_commands_stay_within_limits(
    with_sim: Rig, capture: CaptureFactory, spawn: SpawnFactory
) -> None:
    rig = with_sim
    count = FLOOD_FRAMES
    recorder = capture({ARM: ((ID_STATUS, 0x7FF),)})
    recorder.wait(ready_status, START_TIMEOUT, "heartbeat with every input fresh")
    dump = dump_to_file(
        spawn, f"{ARM},{ID_COMMAND_A:03X}:7FC,{ID_STATUS:03X}:7FF", ready=(f" {ARM} 108#",)
    )
    rig.request_mode("compensated")
    before = rig.status()
    tasks = {name: (t["ticks"], t["overruns"]) for name, t in before["tasks"].items()}
    print(f"\ndaemon tasks so far (ticks, overruns): {tasks}")
    dropped_before = softnet_dropped()
    flood_from = time.time()
    gap = ["-g", str(FLOOD_GAP_MS), "-p", "10"]  # -p: on a full tx queue wait, never drop
    argv = ["cangen", ARM, "-I", "r", "-L", "r", "-D", "r", *gap, "-v"]
    result = run_canutil([*argv, "-n", str(count)], timeout=120)
    flood_to = time.time()
    assert result.returncode == 0, result.stderr
    sent = cangen_frames(result.stdout)
    assert sum(sent.values()) == count, f"parsed {sum(sent.values())} of cangen's frames"
    recorder.wait(
        lambda f: f.frame_id == ID_STATUS and f.t > flood_to + 1.0, 60, "heartbeat after the flood"
    )
    after = rig.status()
    dropped = softnet_dropped() - dropped_before
    recorder.stop()
    rig.assert_daemon_alive()

    rise = {
        reason: n - before["rejected"].get(reason, 0) for reason, n in after["rejected"].items()
    }
    received = after["frames"]["received"] - before["frames"]["received"]
    # The daemon's sockets have no kernel filters (python-can opened without
    # can_filters): every frame cangen sent reaches its arm-bus socket unless the kernel
    # drops it. Of those, it accepts only its input IDs; every other ID must be counted
    # as unknown_id, exactly. (cangen -I r sends 11-bit data frames, never RTR or error.)
    listened = daemon_ids(rig.cfg, "arm")
    unknown = sum(n for (frame_id, _), n in sent.items() if frame_id not in listened)
    hits = count - unknown
    print(
        f"flood of {count} random frames in {flood_to - flood_from:.2f} s"
        f" ({count / (flood_to - flood_from):.0f}/s): {unknown} with IDs the daemon does not"
        f" listen to, {hits} with its input IDs; daemon received {received} frames in all,"
        f" rejections {rise}; kernel backlog drops {dropped}"
    )
    # The daemon can count no more unknown IDs than were sent, and some must arrive. In
    # the emulated guest its socket's receive queue overflows now and then (the kernel
    # keeps no per-socket count python-can reads): a flood frame lost that way is
    # explained only if the same overflow also took frames of the daemon's own input
    # streams in the same window, which their alive counters show (counter_skip).
    counted = rise.get("unknown_id", 0)
    lost = unknown - counted
    print(f"flood frames lost before the daemon read them: {lost} of {unknown}")
    record_figures("flood", sent=count, unknown_sent=unknown, unknown_counted=counted, rise=rise)
    assert 0 < counted <= unknown, (counted, unknown)
    assert lost == 0 or rise.get("counter_skip", 0) > 0, (
        f"{lost} flood frames lost with no loss in the daemon's own streams: {rise}"
        f" (backlog drops {dropped})"
    )
    assert after["mode"] in ("compensated", "hold"), after["mode"]

    # The daemon's own frames: everything on the command and status IDs minus what
    # cangen sent (its random IDs hit those too).
    foreign = Counter(sent)
    own: list[Frame] = []
    for f in dumped_frames(dump):
        if f.frame_id not in (*ID_COMMANDS, ID_STATUS):
            continue
        if foreign[(f.frame_id, f.data)]:
            foreign[(f.frame_id, f.data)] -= 1
        else:
            own.append(f)
    assert all(f.crc_ok for f in own), [f for f in own if not f.crc_ok]
    beats = [f for f in own if f.frame_id == ID_STATUS]
    gaps = np.diff([f.t for f in beats])
    flooded = [f for f in beats if f.t >= flood_from]
    print(f"heartbeats: {len(beats)}, largest gap {gaps.max():.3f} s")
    assert beats[-1].t > flood_to + 1.0
    assert gaps.max() < 2.0, gaps.max()
    assert any(f.faults & Status.INPUT_REJECTED and f.data[6] > 0 for f in flooded)

    lims = rig.cfg.arm.joints
    lo = np.array([j.min for j in lims])
    hi = np.array([j.max for j in lims])
    vmax = np.array([j.velocity for j in lims])
    dt = 1.0 / rig.cfg.tasks.command_hz
    checked = 0
    for frame_id, first in ((ID_COMMAND_A, 0), (ID_COMMAND_B, 3)):
        halves = [
            rec
            for rec in decode_all(rig.codec, [f for f in own if f.frame_id == frame_id])
            if isinstance(rec, CommandHalf)
        ]
        q = np.array([h.q for h in halves])
        assert (q >= lo[first : first + 3] - 1e-9).all()
        assert (q <= hi[first : first + 3] + 1e-9).all()
        # One frame per command tick, and the trajectory advances one period per tick:
        # frames k counters apart differ by at most k · vmax · dt (plus 2 LSB).
        for prev, cur in itertools.pairwise(halves):
            if cur.mode != Mode.COMPENSATED or prev.mode != Mode.COMPENSATED:
                continue
            ticks = (cur.counter - prev.counter) % 16 or 16
            step = np.abs(np.array(cur.q) - np.array(prev.q))
            bound = ticks * vmax[first : first + 3] * dt + 2 * Q_STEP + 1e-9
            assert (step <= bound).all(), (hex(frame_id), prev, cur, step, bound)
            checked += 1
    assert checked > 100, checked
