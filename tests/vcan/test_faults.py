"""Bus faults on real SocketCAN: the arm link goes down and up under a running daemon.

``ip link set vcan0 down`` makes the kernel fail every send on the link with
ENETDOWN and report ENETDOWN once to every socket bound to it, while frames
already in a socket's receive queue stay there and are read after the error.
The daemon must turn the outage into BUS_ERROR/TX_ERROR states, set for as
long as the link is down and cleared once it is up and working, log each
change once per outage as a JSON event with the errno, hold the arm, join the
master again through the jerk-limited stage (no command step beyond one tick of
the velocity limit), and never print a traceback.

The daemon runs with the tier's rate profile (tests/vcan/test_e2e.py); the
master is a python-can client in this process that keeps sending through the
outage (its sends fail while the link is down) and stands at a different pose
once the link is back, so the recovery has somewhere to go.
"""

from __future__ import annotations

import itertools
import json
import shutil
import signal
import socket
import subprocess
import threading
import time
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass, field
from datetime import datetime
from pathlib import Path
from typing import Any

import can
import numpy as np
import pytest
from can.interfaces.socketcan import SocketcanBus

from orion_daemon.can.codec import Codec
from orion_daemon.config.load import load_config
from orion_daemon.config.model import Config
from orion_daemon.core.modes import Mode
from orion_daemon.core.records import CommandHalf

from .conftest import (
    ManagedProcess,
    SpawnFactory,
    resolve_program,
    schedule_like_the_unit,
    wait_until,
)
from .test_e2e import (
    ARM,
    CHANNEL_MAP,
    ID_COMMAND_A,
    ID_COMMAND_B,
    ID_STATUS,
    PROFILE,
    Q_STEP,
    REPO,
    START_TIMEOUT,
    Frame,
    decode_all,
    dump_to_file,
    dumped_frames,
    profile_config,
    record_figures,
)

OUTAGES = 2
#: How long the link stays down, from ``ip link set down``: long enough for the
#: master timeout, many failed command ticks and a few heartbeats.
OUTAGE_S = 2.0
#: Status polls over the control socket (each one builds the daemon's whole
#: snapshot): seldom, to leave the guest's CPUs to the daemon. The figures are
#: timed from the daemon's own log, not from the polls.
POLL_S = 0.25
#: After the fault shows, the link stays down at least this long, polled throughout.
HELD_DOWN_S = 1.0
DETECT_TIMEOUT = 10.0
RECOVER_TIMEOUT = 20.0
POSE_A = (0.0, 0.6, -0.8, 0.0, 0.9, 0.0)
#: Where the master stands after an outage: several ticks of velocity limit away.
POSE_B = (0.06, 0.6, -0.75, 0.08, 0.9, 0.0)
AUX = (0.02, 0.0, 1.0)  # jaw, no compensation request, deadman pressed
LINK_BITS = {"BUS_ERROR", "TX_ERROR"}
BUS_EVENTS = ("can_bus_fault", "can_tx_fault", "can_bus_recovered", "can_tx_recovered")


def ip_link(state: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        ["ip", "link", "set", ARM, state], capture_output=True, text=True, check=False, timeout=10
    )


class Master(threading.Thread):
    """A replica master on the arm link: MASTER_ARM_A, _B and _AUX once per period.

    It keeps its schedule and its alive counter through an outage, as a master arm
    does (a send that fails is counted and the frame is lost).
    """

    def __init__(self, codec: Codec, period_s: float) -> None:
        super().__init__(name="master", daemon=True)
        self.codec = codec
        self.period_s = period_s
        self.pose: tuple[float, ...] = POSE_A
        self.bus = SocketcanBus(channel=ARM)
        self.halt = threading.Event()
        self.sent = 0
        self.failed = 0

    def run(self) -> None:
        start = time.monotonic()
        for k in itertools.count():
            delay = start + k * self.period_s - time.monotonic()
            if delay < -self.period_s:  # starved: keep the period, do not burst to catch up
                start, delay = time.monotonic() - k * self.period_s, 0.0
            if self.halt.wait(max(delay, 0.0)):
                return
            q = self.pose
            for role, values in (("master_a", q[0:3]), ("master_b", q[3:6]), ("master_aux", AUX)):
                frame_id, data = self.codec.encode(role, values, k % 16)
                try:
                    self.bus.send(
                        can.Message(arbitration_id=frame_id, data=data, is_extended_id=False)
                    )
                    self.sent += 1
                except can.CanError:
                    self.failed += 1

    def close(self) -> None:
        self.halt.set()
        self.join(timeout=5)
        self.bus.shutdown()


def status(sock: Path) -> dict[str, Any]:
    """The daemon's snapshot over its control socket: orionctl's ``status`` request.

    Spoken directly rather than through orionctl for the polls: a fresh python
    process per poll takes seconds in a TCG guest.
    """
    with socket.socket(socket.AF_UNIX, socket.SOCK_STREAM) as conn:
        conn.settimeout(30)
        conn.connect(str(sock))
        conn.sendall(b'{"v": 1, "id": 1, "cmd": "status"}\n')
        reply = conn.makefile("rb").readline()
    message = json.loads(reply)
    assert message["ok"], message
    snap: dict[str, Any] = message["result"]
    return snap


def orionctl_status(sock: Path) -> dict[str, Any]:
    result = subprocess.run(
        [resolve_program("orionctl"), "--socket", str(sock), "status", "--json"],
        capture_output=True,
        text=True,
        timeout=60,
        check=False,
        stdin=subprocess.DEVNULL,
    )
    assert result.returncode == 0, f"orionctl status: {result.returncode} {result.stderr}"
    snap: dict[str, Any] = json.loads(result.stdout)
    return snap


def at_pose(snap: dict[str, Any], pose: Sequence[float]) -> bool:
    q = snap["command_q"]
    return q is not None and all(abs(a - b) <= 2 * Q_STEP for a, b in zip(q, pose, strict=True))


Snapshot = dict[str, Any]


def joined(pose: Sequence[float]) -> Callable[[Snapshot], bool]:
    """A snapshot condition: bypass passes the master at ``pose`` through, no fault."""

    def check(snap: Snapshot) -> bool:
        return (
            not snap["bypass_holding"]
            and not snap["returning_to_master"]
            and not snap["command_tx_outage"]
            and not {*LINK_BITS, "MASTER_STALE"} & set(snap["faults"])
            and at_pose(snap, pose)
        )

    return check


def log_events(daemon: ManagedProcess) -> list[dict[str, Any]]:
    """The daemon's JSON log so far (a partial last line is left for later)."""
    out = []
    for line in daemon.stderr_text().splitlines():
        try:
            out.append(json.loads(line))
        except json.JSONDecodeError:
            continue
    return out


def wall(event: dict[str, Any]) -> float:
    return datetime.fromisoformat(event["timestamp"]).timestamp()


@dataclass
class Outage:
    """One outage's times (wall clock: the kernel's receive timestamps' and the log's)."""

    down_t: float  # before `ip link set down`
    to_pose: tuple[float, ...]
    down_done_t: float = 0.0  # once it returned
    up_t: float = 0.0  # before `ip link set up`
    up_done_t: float = 0.0  # once it returned
    seen_t: float = 0.0  # the first status poll with BUS_ERROR and TX_ERROR
    clear_t: float = 0.0  # the first status poll with them (and MASTER_STALE) clear
    joined_t: float = 0.0  # the first status poll passing the master's new pose through
    polls_down: int = 0
    polls_without_fault: list[list[str]] = field(default_factory=list)
    first_step_vdt: float = 0.0
    max_step_vdt: float = 0.0

    def events(self, log: Sequence[dict[str, Any]]) -> list[dict[str, Any]]:
        """The log events from the outage to the master's pose passed through."""
        return [e for e in log if self.down_t <= wall(e) <= self.joined_t]

    def figures(self, log: Sequence[dict[str, Any]]) -> dict[str, Any]:
        """Times from the daemon's log: detection from `ip link set down` returning,
        recovery from `ip link set up` returning (its events may precede either)."""

        def first(name: str, since: float, zero: float) -> float | None:
            events = self.events(log)
            t = next((wall(e) for e in events if e["event"] == name and wall(e) >= since), None)
            return None if t is None else round(t - zero, 3)

        def down(name: str) -> float | None:
            return first(name, self.down_t, self.down_done_t)

        def up(name: str) -> float | None:
            return first(name, self.up_t, self.up_done_t)

        names = [e["event"] for e in self.events(log)]
        return {
            "ip_down_s": round(self.down_done_t - self.down_t, 3),
            "bus_fault_s": down("can_bus_fault"),
            "tx_fault_s": down("can_tx_fault"),
            "holding_s": down("bypass_holding"),
            "status_shows_s": round(self.seen_t - self.down_done_t, 3),
            "ip_up_s": round(self.up_done_t - self.up_t, 3),
            "bus_recovered_s": up("can_bus_recovered"),
            "tx_recovered_s": up("can_tx_recovered"),
            "passthrough_s": up("bypass_passthrough"),
            "status_clear_s": round(self.clear_t - self.up_done_t, 3),
            "holds": names.count("bypass_holding"),
            "joins": names.count("bypass_joining_master"),
            "polls_down": self.polls_down,
            "first_step_vdt": round(self.first_step_vdt, 3),
            "max_step_vdt": round(self.max_step_vdt, 3),
        }


def command_halves(codec: Codec, frames: Sequence[Frame], frame_id: int) -> list[CommandHalf]:
    halves = decode_all(codec, [f for f in frames if f.frame_id == frame_id])
    return [h for h in halves if isinstance(h, CommandHalf)]


def recovery_steps(cfg: Config, codec: Codec, frames: Sequence[Frame], outage: Outage) -> None:
    """The command steps around one outage, in units of one tick of velocity limit.

    ``first_step_vdt``: the first command after the link is back against the last one
    before it went down (the arm held that one all along); ``max_step_vdt``: the
    largest step between command sets that follow each other after the link is back,
    until the daemon passes the master through again (k counters apart: k ticks).
    """
    vmax = np.array([j.velocity for j in cfg.arm.joints])
    dt = 1.0 / cfg.tasks.command_hz
    quantum = 2 * Q_STEP
    first_step, max_step = 0.0, 0.0
    end = outage.joined_t + 0.5
    for frame_id, first in ((ID_COMMAND_A, 0), (ID_COMMAND_B, 3)):
        tick = vmax[first : first + 3] * dt
        halves = command_halves(codec, frames, frame_id)
        before = [h for h in halves if h.t < outage.down_done_t]
        during = [h for h in halves if outage.down_done_t <= h.t < outage.up_t]
        after = [h for h in halves if outage.up_t <= h.t <= end]
        assert before, f"no {frame_id:#x} before the outage"
        assert during == [], f"{frame_id:#x} went out while the link was down: {during[:3]}"
        assert after, f"no {frame_id:#x} after the outage"
        assert all(h.mode == Mode.BYPASS for h in after), [h.mode for h in after]
        step = (np.abs(np.array(after[0].q) - np.array(before[-1].q)) - quantum).clip(0) / tick
        first_step = max(first_step, float(step.max()))
        for prev, cur in itertools.pairwise(after):
            ticks = (cur.counter - prev.counter) % 16 or 16
            step = (np.abs(np.array(cur.q) - np.array(prev.q)) - quantum).clip(0) / tick
            max_step = max(max_step, float(step.max()) / ticks)
    outage.first_step_vdt, outage.max_step_vdt = first_step, max_step


@pytest.fixture
def master(vcan_channels: tuple[str, str], tmp_path: Path) -> Iterator[Master]:
    m = Master(Codec.from_config(load_config(profile_config(tmp_path))), PROFILE.input_period_s)
    m.start()
    yield m
    m.close()


@dataclass
class LinkRig:
    """The daemon under test, its control socket and the master feeding it."""

    daemon: ManagedProcess
    sock: Path
    master: Master

    def poll(self, check: Callable[[Snapshot], bool], timeout: float, what: str) -> Snapshot:
        """The first status snapshot ``check`` accepts, polled every POLL_S."""

        def once() -> Snapshot | None:
            self.assert_alive()
            try:
                snap = status(self.sock)
            except ConnectionRefusedError:  # bound, not yet listening
                return None
            return snap if check(snap) else None

        return wait_until(once, timeout, what=what, interval=POLL_S)

    def assert_alive(self) -> None:
        assert self.daemon.running, f"orion-daemon exited:\n{self.daemon.stderr_text()[-3000:]}"

    def fault_event(self, since: float) -> dict[str, Any] | None:
        return next(
            (
                e
                for e in log_events(self.daemon)
                if e["event"] == "can_bus_fault" and wall(e) >= since
            ),
            None,
        )

    def outage(self, to_pose: tuple[float, ...], *, cli: bool) -> Outage:
        """The arm link down for OUTAGE_S, the master moved meanwhile, then up again.

        ``cli``: also read the state with orionctl while the link is down (a python
        process start costs seconds in the guest, so once per run).
        """
        outage = Outage(time.time(), to_pose)
        down = ip_link("down")
        if down.returncode != 0:
            pytest.skip(f"cannot take {ARM} down: {down.stderr.strip()}")
        outage.down_done_t = time.time()
        self.master.pose = to_pose  # lost while the link is down: seen only after it
        try:
            self.poll(
                lambda s: set(s["faults"]) >= LINK_BITS and s["bypass_holding"],
                DETECT_TIMEOUT,
                "BUS_ERROR and TX_ERROR, holding, while the link is down",
            )
            outage.seen_t = time.time()
            since = outage.down_t
            wait_until(
                lambda: self.fault_event(since),
                DETECT_TIMEOUT,
                what="a can_bus_fault event",
                interval=POLL_S,
            )
            # The operator's view; then the fault must last as long as the link is
            # down: every poll until then shows it (it must not flap).
            if cli:
                seen = orionctl_status(self.sock)
                assert set(seen["faults"]) >= LINK_BITS, seen["faults"]
                assert seen["bus_faults"] == {"arm": "ENETDOWN"}, seen["bus_faults"]
            until = max(outage.down_t + OUTAGE_S, time.time() + HELD_DOWN_S)
            while time.time() < until:
                snap = status(self.sock)
                outage.polls_down += 1
                if not set(snap["faults"]) >= LINK_BITS or not snap["bypass_holding"]:
                    outage.polls_without_fault.append(snap["faults"])
                time.sleep(POLL_S)  # a poll interval, not a wait for something
        finally:
            outage.up_t = time.time()
            up = ip_link("up")
            outage.up_done_t = time.time()
        assert up.returncode == 0, up.stderr
        self.poll(
            lambda s: not {*LINK_BITS, "MASTER_STALE"} & set(s["faults"]),
            RECOVER_TIMEOUT,
            "BUS_ERROR, TX_ERROR and MASTER_STALE cleared once the link is up",
        )
        outage.clear_t = time.time()
        snap = self.poll(joined(to_pose), RECOVER_TIMEOUT, "bypass joined the master's new pose")
        outage.joined_t = time.time()
        assert snap["bus_faults"] == {}, snap["bus_faults"]
        assert snap["tx_faults"] == {}, snap["tx_faults"]
        return outage


def figures_of(
    outages: Sequence[Outage],
    log: Sequence[dict[str, Any]],
    master: Master,
    times: dict[str, float],
) -> dict[str, Any]:
    bus_events = [e for e in log if e["event"] in BUS_EVENTS]
    return {
        "profile": PROFILE.name,
        "outage_s": OUTAGE_S,
        "fault_events": sum(e["event"] in ("can_bus_fault", "can_tx_fault") for e in bus_events),
        "bus_events": len(bus_events),
        "master_frames": {"sent": master.sent, "failed": master.failed},
        **{k: round(v, 1) for k, v in times.items()},
        "outages": [o.figures(log) for o in outages],
    }


def test_link_down_and_up_sets_and_clears_bus_error_once_without_a_traceback(
    can_utils: tuple[str, str], spawn: SpawnFactory, tmp_path: Path, master: Master
) -> None:
    if shutil.which("ip") is None:
        pytest.skip("no ip(8) to take the link down")
    config_path = profile_config(tmp_path)
    cfg = load_config(config_path)
    codec = Codec.from_config(cfg)
    sock = tmp_path / "control.sock"
    started = time.monotonic()
    daemon = spawn(
        "orion-daemon",
        *("--config", str(config_path), "--interface", "socketcan"),
        *("--channel-map", CHANNEL_MAP, "--socket", str(sock)),
        lifetime=300,
        cwd=REPO,
    )
    scheduling = schedule_like_the_unit(daemon)
    daemon.wait_for_output('"daemon_started"', timeout=START_TIMEOUT, stream="stderr")
    times = {"daemon_up_s": time.monotonic() - started}
    wait_until(sock.exists, 30, what=f"the control socket {sock}")
    # candump -D: stay through the outage (by default it exits when a link goes down).
    dump = dump_to_file(
        spawn,
        *("-D", f"{ARM},{ID_COMMAND_A:03X}:7FE,{ID_STATUS:03X}:7FF"),
        ready=(f" {ARM} {ID_COMMAND_B:03X}#",),
    )
    rig = LinkRig(daemon, sock, master)
    rig.poll(joined(POSE_A), 60, "bypass passing the master through at pose A")
    times["ready_s"] = time.monotonic() - started
    outages = [rig.outage(POSE_B if n % 2 == 0 else POSE_A, cli=n == 0) for n in range(OUTAGES)]
    times["runtime_s"] = time.monotonic() - started
    frames = dumped_frames(dump)
    rig.assert_alive()
    daemon.send_signal(signal.SIGTERM)
    result = daemon.wait(30)

    for outage in outages:
        recovery_steps(cfg, codec, frames, outage)
    events = [json.loads(line) for line in result.stderr.splitlines()]  # every line is JSON
    bus_events = [e for e in events if e["event"] in BUS_EVENTS]
    figures = figures_of(outages, events, master, times)
    print(f"\nlink down/up ({PROFILE.name}, daemon at {scheduling}): {json.dumps(figures)}")
    record_figures("link_down_up", **figures)

    assert result.returncode == 0, result.stderr[-3000:]
    assert "Traceback" not in result.stderr
    for outage in outages:
        assert outage.polls_without_fault == [], (
            f"{len(outage.polls_without_fault)} of {outage.polls_down} polls while the link"
            f" was down without BUS_ERROR/TX_ERROR: {outage.polls_without_fault[:5]}"
        )
    # Each state change once per outage, with the errno: no flapping.
    compact = [(e["event"], e.get("bus"), e.get("errno_name"), e.get("by")) for e in bus_events]
    for o in outages:
        window = [e["event"] for e in o.events(bus_events)]
        assert sorted(window) == sorted(BUS_EVENTS), (window, compact[:40])
    for name in BUS_EVENTS:
        assert [e["event"] for e in bus_events].count(name) == OUTAGES, (name, compact[:40])
    for e in bus_events:
        assert e["bus"] == "arm", e
        if e["event"] in ("can_bus_fault", "can_tx_fault"):
            assert (e["errno"], e["errno_name"]) == (100, "ENETDOWN"), e
    # A planned recovery: the arm held the last command through the outage, and the
    # commands join the master's new pose at most one tick of velocity limit at a time
    # (the wire's quantum aside).
    for outage in outages:
        assert outage.first_step_vdt <= 1.0, outage
        assert outage.max_step_vdt <= 1.0, outage
