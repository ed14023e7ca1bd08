"""Frame integrity and planned stops on real SocketCAN (issue 10, points 1-4, 6 and 7).

One orion-daemon serves the whole module (a process start costs ~20 s in the tier's
guest); a replica master arm in this process (python-can, a thread with absolute
deadlines) drives it on vcan0, and every check is made from the bus (candump,
decoded with the project's codec) and ``orionctl status --json``. The tests run in
file order and each starts from the daemon passing the moving master through:
stuck master, one missing frame ID, counters per tick, deadman, and SIGTERM last
(it ends the module's daemon).

Every bound comes from the rate profile (test_e2e.PROFILE) and the configured
limits: detection within the stream's timeout plus one command tick, no command
step beyond one tick of a joint's velocity limit plus the wire's quantum.
"""

from __future__ import annotations

import functools
import itertools
import json
import math
import os
import signal
import threading
import time
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import can
import cantools
import numpy as np
import pytest

from orion_daemon.can.codec import Codec
from orion_daemon.config.load import load_config
from orion_daemon.core.modes import Mode, Status
from orion_daemon.core.records import CommandHalf
from orion_daemon.motion.stopping import stopping_distance

from .conftest import schedule_like_the_unit
from .test_e2e import (
    ARM,
    DBC,
    ID_COMMAND_A,
    ID_COMMAND_AUX,
    ID_COMMAND_B,
    ID_COMMANDS,
    ID_MASTER_A,
    ID_MASTER_B,
    ID_STATUS,
    PROFILE,
    Q_STEP,
    START_TIMEOUT,
    FilteredCandump,
    Frame,
    Rig,
    daemon_args,
    decode_all,
    profile_config,
    record_figures,
    start_process,
)

ID_MASTER_AUX = 0x112
ID_DAEMON_INPUTS = 0x10A
#: Hold mode is watched this long for its per-tick sets.
HOLD_WINDOW_S = 2.0
ID_MASTER_ROLES = {ID_MASTER_A: "master_a", ID_MASTER_B: "master_b", ID_MASTER_AUX: "master_aux"}
MASTER_NAMES = ("MASTER_ARM_A", "MASTER_ARM_B", "MASTER_AUX")
# What the tests read on the arm bus: commands, heartbeat, DAEMON_INPUTS, master frames.
ARM_FILTERS = ((0x100, 0x7FC), (ID_STATUS, 0x7FF), (0x10A, 0x7FF), (0x110, 0x7FC))

#: The replica master's pose: a sine about a mid-workspace pose, per cycle index (not
#: wall time), so a late cycle in the guest never makes a larger step; every joint at
#: most SPEED_SHARE of its velocity limit. The bypass join hands over to passthrough
#: only within return_tolerance_rad (2 mrad) of the master, and the daemon estimates
#: the master's speed from its frames' receive times: in the TCG guest, with the master
#: at half its velocity limits, 4 of 5 joins did not hand over within 60 s. At 0.15 the
#: estimate's error (proportional to the speed) stays within what the join absorbs.
Q0 = (0.0, 0.6, -0.8, 0.0, 0.9, 0.0)
MASTER_W = 1.0  # rad/s of the sine
SPEED_SHARE = 0.15
JAW = 0.05

#: A stop-request (SIGTERM) ends the process within this (issue 10), plus GUEST_EXIT_SLACK_S.
EXIT_LIMIT_S = 2.0
#: In the TCG guest (~1/20 of native speed) the exit took 0.96 s and 1.11 s from the
#: signal (two runs, tcg-guest profile): the planned stop was on the bus 0.22 s after
#: it, the rest is the process ending (buses closed, gc, interpreter teardown). One
#: second more covers that teardown taking twice as long on a loaded host; on a host
#: with vcan (shipped profile) the 2 s hold without it.
GUEST_EXIT_SLACK_S = 1.0 if os.environ.get("VCAN_TIER_IN_GUEST") == "1" else 0.0


# ------------------------------------------------------------------ the master arm


class MasterArm(threading.Thread):
    """A replica master arm: MASTER_ARM_A, MASTER_ARM_B, MASTER_AUX once per period.

    ``stuck`` freezes its output (the last cycle's frames re-sent bit-identical: same
    counter, valid CRC) while its pose goes on; ``omit`` leaves frame roles out;
    ``deadman`` is the MASTER_AUX.Deadman level.
    """

    def __init__(self, bus: can.BusABC, codec: Codec, vmax: Sequence[float], period: float):
        super().__init__(name="master-arm", daemon=True)
        self.bus = bus
        self.codec = codec
        self.period = period
        self.amplitude = [SPEED_SHARE * v / MASTER_W for v in vmax]
        self.stuck = False
        self.omit: frozenset[str] = frozenset()
        self.deadman = True
        self.repeats = 0  # frames sent while stuck
        self.late_cycles = 0  # cycles sent more than a period after their deadline
        self._counters = dict.fromkeys(ID_MASTER_ROLES.values(), 0)
        self._last: dict[str, tuple[int, bytes]] = {}
        self._halt = threading.Event()
        self.k = 0

    def pose(self, k: int) -> list[float]:
        t = k * self.period
        return [
            q + a * math.sin(MASTER_W * t + i)
            for i, (q, a) in enumerate(zip(Q0, self.amplitude, strict=True))
        ]

    def _cycle(self) -> None:
        q = self.pose(self.k)
        values = {
            "master_a": q[0:3],
            "master_b": q[3:6],
            "master_aux": [JAW, 0.0, 1.0 if self.deadman else 0.0],
        }
        stuck, omit = self.stuck, self.omit
        for role, vals in values.items():
            if role in omit:
                continue
            if stuck and role in self._last:
                frame_id, payload = self._last[role]
                self.repeats += 1
            else:
                frame_id, payload = self.codec.encode(role, vals, self._counters[role])
                self._counters[role] = (self._counters[role] + 1) % 16
                self._last[role] = (frame_id, payload)
            self.bus.send(can.Message(arbitration_id=frame_id, data=payload, is_extended_id=False))
        self.k += 1

    def run(self) -> None:
        deadline = time.monotonic()
        while not self._halt.is_set():
            self._cycle()
            deadline += self.period
            late = time.monotonic() - deadline
            if late > self.period:
                self.late_cycles += 1
            self._halt.wait(max(0.0, -late))

    def stop(self) -> None:
        self._halt.set()
        self.join(timeout=5.0)


# ---------------------------------------------------------------------- the rig


@dataclass
class IntegrityRig:
    rig: Rig
    master: MasterArm
    vmax: np.ndarray
    amax: np.ndarray
    jmax: np.ndarray

    @property
    def dt(self) -> float:
        return 1.0 / self.rig.cfg.tasks.command_hz

    @property
    def timeout(self) -> float:
        return self.rig.cfg.can.master.timeout_s

    @property
    def stop_s(self) -> float:
        """The longest planned stop the limits allow (full speed to rest), plus two ticks."""
        return float(np.max(self.vmax / self.amax + self.amax / self.jmax)) + 2 * self.dt


@pytest.fixture(scope="module")
def integrity(
    can_utils: tuple[str, str], tmp_path_factory: pytest.TempPathFactory
) -> Iterator[IntegrityRig]:
    """orion-daemon (log level warning) on vcan0/vcan1 with the replica master driving it."""
    workdir = tmp_path_factory.mktemp("integrity")
    config_path = profile_config(workdir)
    cfg = load_config(config_path)
    socket_path = workdir / "control.sock"
    codec = Codec.from_config(cfg)
    vmax = np.array([j.velocity for j in cfg.arm.joints])
    # Its socket keeps only an ID nobody sends: it must not queue the daemon's traffic.
    bus = can.Bus(
        interface="socketcan", channel=ARM, can_filters=[{"can_id": 0x7FE, "can_mask": 0x7FF}]
    )
    master = MasterArm(bus, codec, vmax.tolist(), cfg.can.master.period_s)
    started = time.monotonic()
    # At warning a clean run logs nothing: stderr after SIGTERM must stay empty.
    args = daemon_args(config_path, socket_path, "--log-level", "warning")
    daemon = start_process(workdir, "orion-daemon", *args)
    rig = Rig(cfg, codec, workdir, config_path, socket_path, daemon, processes=[daemon])
    rig.scheduling = schedule_like_the_unit(daemon)
    beats = FilteredCandump({ARM: ((ID_STATUS, 0x7FF),)}, workdir / "start.log", lifetime=300)
    try:
        master.start()
        beats.start(timeout=30.0)
        beats.wait(lambda f: f.frame_id == ID_STATUS, START_TIMEOUT, "first heartbeat")
        beats.stop()
        print(
            f"\norion-daemon up in {time.monotonic() - started:.1f} s; profile {PROFILE.name}:"
            f" commands {cfg.tasks.command_hz:g} Hz, master every {cfg.can.master.period_s} s,"
            f" timeout {cfg.can.master.timeout_s} s; daemon at {rig.scheduling}"
        )
        yield IntegrityRig(
            rig,
            master,
            vmax,
            np.array([j.acceleration for j in cfg.arm.joints]),
            np.array([j.jerk for j in cfg.arm.joints]),
        )
    finally:
        beats.stop()
        master.stop()
        bus.shutdown()
        daemon.stop()


@pytest.fixture
def arm_log(integrity: IntegrityRig, tmp_path: Path) -> Iterator[FilteredCandump]:
    """candump of the arm bus (commands, heartbeat, inputs, master), stopped at teardown."""
    recorder = FilteredCandump({ARM: ARM_FILTERS}, tmp_path / "arm.log", lifetime=300.0)
    recorder.start(timeout=30.0)
    yield recorder
    recorder.stop()


# ------------------------------------------------------------------ bus reading


@functools.cache
def inputs_db() -> cantools.database.can.Database:
    """The DBC, read by cantools itself (not the project's codec) for DAEMON_INPUTS."""
    db = cantools.database.load_file(str(DBC))
    assert isinstance(db, cantools.database.can.Database)
    return db


def stderr_tail(path: Path, offset: int) -> str:
    with path.open("rb") as f:
        f.seek(offset)
        return f.read().decode("utf-8", errors="replace")


@dataclass
class _Passing:
    run: int = 0
    master: bytes = b""


def wait_passthrough(log: FilteredCandump, after: float, timeout: float = 30.0) -> Frame:
    """Waits until three ARM_CMD_A in a row after ``after`` (wall time) carry the (moving)
    master's MASTER_ARM_A pose: the daemon passes the master through."""
    state = _Passing()

    def passing(f: Frame) -> bool:
        if f.t <= after:
            return False
        if f.frame_id == ID_MASTER_A:
            state.master = f.data[0:6]
        elif f.frame_id == ID_COMMAND_A and f.mode == Mode.BYPASS:
            state.run = state.run + 1 if f.data[0:6] == state.master else 0
        return state.run >= 3

    return log.wait(passing, timeout, "commands passing the master through")


def stale_beat(bit: Status, after: float) -> Callable[[Frame], bool]:
    return lambda f: f.frame_id == ID_STATUS and f.t > after and bool(f.faults & bit)


def joint_commands(codec: Codec, frames: Sequence[Frame]) -> list[tuple[float, list[float]]]:
    """(time, 6 joints) per command set: ARM_CMD_A's joints, then ARM_CMD_B's."""
    out: list[tuple[float, list[float]]] = []
    q: list[float | None] = [None] * 6
    for f in frames:
        if f.frame_id not in (ID_COMMAND_A, ID_COMMAND_B):
            continue
        (rec,) = decode_all(codec, [f])
        assert isinstance(rec, CommandHalf)
        q[rec.first_joint : rec.first_joint + 3] = rec.q
        if rec.first_joint == 3 and None not in q:
            out.append((f.t, [float(v) for v in q]))  # type: ignore[arg-type]
    return out


def max_step_vdt(ir: IntegrityRig, frames: Sequence[Frame]) -> float:
    """Largest change between successive command frames of one ID, per joint, in units
    of one tick of its velocity limit (1.0 = v_max·dt; the quantum adds Q_STEP/(v·dt))."""
    worst = 0.0
    for frame_id, first in ((ID_COMMAND_A, 0), (ID_COMMAND_B, 3)):
        halves = [
            r
            for r in decode_all(ir.rig.codec, [f for f in frames if f.frame_id == frame_id])
            if isinstance(r, CommandHalf)
        ]
        for prev, cur in itertools.pairwise(halves):
            step = np.abs(np.array(cur.q) - np.array(prev.q))
            worst = max(worst, float((step / (ir.vmax[first : first + 3] * ir.dt)).max()))
    return worst


def step_bound_vdt(ir: IntegrityRig) -> float:
    """One tick of velocity limit plus the wire's quantum, on the slowest joint."""
    return 1.0 + Q_STEP / float((ir.vmax * ir.dt).min()) + 1e-9


def _repeat_run(frames: Sequence[Frame], frame_id: int) -> list[Frame]:
    """The longest run of bit-identical frames of one ID and the frame after it: the
    stuck sender's last live frame (it repeats that one), its repeats, its first frame
    after. A live sender never repeats a payload back to back (its counter moves on)."""
    own = [f for f in frames if f.frame_id == frame_id]
    best: tuple[int, int] = (0, 0)
    start = 0
    for i in range(1, len(own) + 1):
        if i == len(own) or own[i].data != own[start].data:
            if i - start > best[1] - best[0]:
                best = (start, i)
            start = i
    first, end = best
    assert end - first >= 2, f"no repeated {frame_id:#05x} frame"
    assert end < len(own), f"{frame_id:#05x} never resumed"
    return own[first : end + 1]


def stuck_run(frames: Sequence[Frame], frame_id: int) -> tuple[float, float]:
    """(first, next) kernel times of the longest run of bit-identical frames of one ID."""
    run = _repeat_run(frames, frame_id)
    return run[0].t, run[-1].t


def repeats_after_silence(
    frames: Sequence[Frame], frame_id: int, silence_s: float, slack_s: float = 0.001
) -> tuple[int, int]:
    """(certain, possible) repeats of the stuck run that follow a silence of that ID
    longer than ``silence_s``: there the counter check starts afresh (a restarted
    sender) and takes the repeat. Gaps within ``slack_s`` of it count as possible."""
    run = _repeat_run(frames, frame_id)[:-1]
    gaps = [b.t - a.t for a, b in itertools.pairwise(run)]
    certain = sum(g > silence_s + slack_s for g in gaps)
    return certain, certain + sum(abs(g - silence_s) <= slack_s for g in gaps)


def held_commands(
    ir: IntegrityRig, frames: Sequence[Frame], start: float, end: float
) -> list[list[float]]:
    sets = joint_commands(ir.rig.codec, [f for f in frames if start <= f.t <= end])
    return [q for _, q in sets]


def master_stale_frames(snapshot: dict[str, Any]) -> list[str]:
    return [s["frame"] for s in snapshot["stale_frames"] if s["frame"] in MASTER_NAMES]


# ------------------------------------------------------------------------ tests


def test_stuck_master_goes_stale_within_its_timeout_and_the_commands_hold(
    integrity: IntegrityRig, arm_log: FilteredCandump
) -> None:
    ir, rig, master = integrity, integrity.rig, integrity.master
    wait_passthrough(arm_log, time.time())
    before = rig.status()
    frozen_at = time.time()
    master.stuck = True
    beat = arm_log.wait(stale_beat(Status.MASTER_STALE, frozen_at), 30, "MASTER_STALE heartbeat")
    # Held once the planned stop (at most the longest one the limits allow) is over.
    arm_log.wait(
        lambda f: f.frame_id == ID_STATUS and f.t > beat.t + ir.stop_s,
        30,
        "heartbeat after the stop",
    )
    snapshot = rig.status()  # still stuck
    repeats_sent = master.repeats
    master.stuck = False
    resumed_at = time.time()
    wait_passthrough(arm_log, resumed_at)
    after = rig.status()
    repeats_total = master.repeats
    frames = arm_log.frames()

    runs = [stuck_run(frames, frame_id) for frame_id in ID_MASTER_ROLES]
    # A repeat after a silence longer than the timeout passes the counter check as a
    # restarted sender would: the test's own sender stalling in a slow guest does that.
    after_silence = [repeats_after_silence(frames, i, ir.timeout) for i in ID_MASTER_ROLES]
    taken_min = sum(c for c, _ in after_silence)
    taken_max = sum(p for _, p in after_silence)
    # The stream is stale once its first frame is: from the earliest last live frame.
    last_live = min(first for first, _ in runs)
    first_resumed = min(end for _, end in runs)
    deadline = last_live + ir.timeout + ir.dt
    beats = [f for f in frames if f.frame_id == ID_STATUS and deadline < f.t < first_resumed]
    detect_s = beat.t - last_live
    # Not one repeat may refresh the stream: each is rejected as a repeated counter.
    rise = after["rejected"].get("counter_repeat", 0) - before["rejected"].get("counter_repeat", 0)
    # The commands hold: from the end of the longest planned stop to the master's return
    # every command set is the same pose (it follows nothing, not the frozen master).
    held = held_commands(ir, frames, deadline + ir.stop_s, first_resumed)
    worst = max_step_vdt(ir, frames)
    early = [
        (round(f.t - last_live, 3), hex(f.faults))
        for f in frames
        if f.frame_id == ID_STATUS and last_live < f.t < first_resumed
    ][:6]
    print(
        f"\nstuck master: {repeats_total} repeats sent, {rise} rejected as counter_repeat;"
        f" MASTER_STALE {detect_s:.3f} s after the last live frame (timeout {ir.timeout} s +"
        f" tick {ir.dt} s); first heartbeats (s after it, faults) {early}; {len(beats)}"
        f" heartbeats while stuck; sender late cycles {master.late_cycles}; repeats after a"
        f" silence over the timeout {taken_min}-{taken_max}"
    )
    record_figures(
        "stuck_master",
        detect_s=round(detect_s, 4),
        max_step_vdt=round(worst, 3),
        repeats=repeats_total,
        rejected_repeats=rise,
        repeats_after_silence=taken_max,
    )
    assert repeats_total - taken_max <= rise <= repeats_total - taken_min, (
        rise,
        repeats_total,
        after_silence,
    )
    assert beats, "no heartbeat between the detection deadline and the master's return"
    assert all(f.faults & Status.MASTER_STALE for f in beats), early
    # The heartbeat comes every 1/status_hz: detected within timeout + tick, reported
    # by the next beat at the latest.
    assert detect_s <= ir.timeout + ir.dt + 1.0 / rig.cfg.tasks.status_hz, detect_s
    assert "MASTER_STALE" in snapshot["faults"]
    assert snapshot["bypass_holding"] is True
    assert master_stale_frames(snapshot) == list(MASTER_NAMES)
    assert repeats_sent > 0
    assert len(held) >= 2, held
    assert all(q == held[0] for q in held)
    # No step anywhere: passthrough, the stop, the hold and the join back.
    assert worst <= step_bound_vdt(ir), worst
    rig.assert_daemon_alive()


def test_one_missing_master_frame_is_stale_and_named(
    integrity: IntegrityRig, arm_log: FilteredCandump
) -> None:
    """Only MASTER_ARM_A stops (B and AUX go on): MASTER_STALE, and it is named."""
    ir, rig, master = integrity, integrity.rig, integrity.master
    wait_passthrough(arm_log, time.time())
    omitted_at = time.time()
    master.omit = frozenset({"master_a"})
    beat = arm_log.wait(stale_beat(Status.MASTER_STALE, omitted_at), 30, "MASTER_STALE heartbeat")
    inputs = arm_log.wait(
        lambda f: f.frame_id == ID_DAEMON_INPUTS and f.t > beat.t, 30, "DAEMON_INPUTS after it"
    )
    snapshot = rig.status()
    master.omit = frozenset()
    restored_at = time.time()
    wait_passthrough(arm_log, restored_at)
    frames = arm_log.frames()

    last_a = max(f.t for f in frames if f.frame_id == ID_MASTER_A and f.t < restored_at)
    back_a = min(f.t for f in frames if f.frame_id == ID_MASTER_A and f.t > last_a)
    deadline = last_a + ir.timeout + ir.dt
    beats = [f for f in frames if f.frame_id == ID_STATUS and deadline < f.t < back_a]
    detect_s = beat.t - last_a
    others = [
        f for f in frames if f.frame_id in (ID_MASTER_B, ID_MASTER_AUX) and last_a < f.t < back_a
    ]
    print(
        f"\nMASTER_ARM_A missing {back_a - last_a:.2f} s ({len(others)} B/AUX frames meanwhile):"
        f" MASTER_STALE {detect_s:.3f} s after its last frame; stale frames"
        f" {master_stale_frames(snapshot)}"
    )
    assert others, "MASTER_ARM_B and MASTER_AUX did not go on"
    assert beats
    assert all(f.faults & Status.MASTER_STALE for f in beats)
    assert detect_s <= ir.timeout + ir.dt + 1.0 / rig.cfg.tasks.status_hz, detect_s
    # DAEMON_INPUTS: one bit per input frame; the master's says A alone is missing.
    # DAEMON_INPUTS, decoded by cantools: one bit per input frame, 1 = missing.
    signals = inputs_db().get_message_by_frame_id(ID_DAEMON_INPUTS).decode(inputs.data)
    assert isinstance(signals, dict)
    master_bits = {name: signals[name] for name in ("MasterA", "MasterB", "MasterAux")}
    assert master_bits == {"MasterA": 1, "MasterB": 0, "MasterAux": 0}, signals
    assert master_stale_frames(snapshot) == ["MASTER_ARM_A"]
    assert "MASTER_STALE" in snapshot["faults"]
    assert snapshot["bypass_holding"] is True
    # No ARM_CMD_A follows a stale half, and nothing steps: hold, then join back.
    held = held_commands(ir, frames, deadline + ir.stop_s, back_a)
    assert len(held) >= 2
    assert all(q == held[0] for q in held)
    worst = max_step_vdt(ir, frames)
    record_figures("missing_master_a", detect_s=round(detect_s, 4), max_step_vdt=round(worst, 3))
    assert worst <= step_bound_vdt(ir), worst
    rig.assert_daemon_alive()


def test_the_command_frames_of_each_tick_share_one_counter(
    integrity: IntegrityRig, arm_log: FilteredCandump
) -> None:
    """In hold every command tick sends one set (A, B, AUX: one counter, next one +1);
    in passthrough each master cycle is one set, never two frames of one ID."""
    ir, rig = integrity, integrity.rig
    wait_passthrough(arm_log, time.time())
    rig.request_mode("hold")
    first = arm_log.wait(lambda f: f.frame_id == ID_COMMAND_A and f.mode == Mode.HOLD, 30, "hold")
    ticks = round(HOLD_WINDOW_S * rig.cfg.tasks.command_hz)
    arm_log.wait(
        lambda f: f.frame_id == ID_COMMAND_AUX and f.t > first.t + HOLD_WINDOW_S,
        30 + HOLD_WINDOW_S,
        f"{ticks} hold ticks",
    )
    rig.request_mode("bypass")
    wait_passthrough(arm_log, time.time())
    commands = [f for f in arm_log.frames() if f.frame_id in ID_COMMANDS]

    sets = [
        (counter, [f for f in group])
        for counter, group in itertools.groupby(commands, key=lambda f: f.counter)
    ]
    gaps = [(b[0] - a[0]) % 16 for a, b in itertools.pairwise(sets)]
    hold = [
        ids
        for _, group in sets
        if all(f.mode == Mode.HOLD for f in group)
        for ids in [[f.frame_id for f in group]]
    ]
    print(
        f"\n{len(sets)} command sets, {len(hold)} in hold over {HOLD_WINDOW_S} s"
        f" ({rig.cfg.tasks.command_hz:g} Hz); counter gaps {sorted(set(gaps))}"
    )
    assert set(gaps) == {1}, gaps
    for _, group in sets:
        ids = [f.frame_id for f in group]
        # (A passthrough set is one master cycle as it arrives: not always A first.)
        assert len(set(ids)) == len(ids), [hex(i) for i in ids]
    # Hold: every tick one whole set, one counter (the edges may be a passthrough set).
    assert len(hold) >= ticks - 1, (len(hold), ticks)
    assert all(ids == list(ID_COMMANDS) for ids in hold[1:-1]), hold  # A, B, AUX in order
    assert max_step_vdt(ir, commands) <= step_bound_vdt(ir)
    rig.assert_daemon_alive()


def test_deadman_release_stops_and_holds_then_rejoins_the_master_without_a_step(
    integrity: IntegrityRig, arm_log: FilteredCandump
) -> None:
    ir, rig, master = integrity, integrity.rig, integrity.master
    wait_passthrough(arm_log, time.time())
    released_at = time.time()
    master.deadman = False
    beat = arm_log.wait(stale_beat(Status.DEADMAN_RELEASED, released_at), 30, "DEADMAN_RELEASED")
    arm_log.wait(
        lambda f: f.frame_id == ID_STATUS and f.t > beat.t + ir.stop_s,
        30,
        "heartbeat after the stop",
    )
    snapshot = rig.status()
    master.deadman = True
    pressed_at = time.time()
    joined = wait_passthrough(arm_log, pressed_at)
    frames = arm_log.frames()

    def deadman_bit(f: Frame) -> bool:
        return f.frame_id == ID_MASTER_AUX and bool(f.data[2] & 0x02)

    release = next(
        f.t
        for f in frames
        if f.frame_id == ID_MASTER_AUX and f.t > released_at - 1 and not deadman_bit(f)
    )
    press = next(
        f.t
        for f in frames
        if f.frame_id == ID_MASTER_AUX and f.t > max(release, pressed_at - 1) and deadman_bit(f)
    )
    detect_s = beat.t - release
    held = held_commands(ir, frames, release + ir.dt + ir.stop_s, press)
    masters = {
        f.data[0:6]
        for f in frames
        if f.frame_id == ID_MASTER_A and release + ir.stop_s < f.t < press
    }
    worst = max_step_vdt(ir, frames)
    print(
        f"\ndeadman released {press - release:.2f} s: DEADMAN_RELEASED {detect_s:.3f} s after;"
        f" {len(held)} held sets while the master sent {len(masters)} distinct poses;"
        f" rejoined {joined.t - press:.2f} s after pressing; largest step {worst:.3f} v·dt"
    )
    assert detect_s <= ir.dt + 1.0 / rig.cfg.tasks.status_hz, detect_s
    assert snapshot["deadman"]["pressed"] is False
    assert snapshot["bypass_holding"] is True
    assert "DEADMAN_RELEASED" in snapshot["faults"]
    assert len(masters) > 1, "the master did not move while the deadman was released"
    assert len(held) >= 2
    assert all(q == held[0] for q in held), "the command did not hold"
    record_figures(
        "deadman",
        detect_s=round(detect_s, 4),
        join_s=round(joined.t - press, 3),
        max_step_vdt=round(worst, 3),
    )
    assert worst <= step_bound_vdt(ir), worst
    rig.assert_daemon_alive()


def test_sigterm_while_commanding_is_a_planned_stop_and_a_quiet_exit_0(
    integrity: IntegrityRig, arm_log: FilteredCandump
) -> None:
    """Last: it ends the module's daemon."""
    ir, rig = integrity, integrity.rig
    wait_passthrough(arm_log, time.time())
    stderr_before = rig.daemon.stderr_path.stat().st_size
    signalled_at = time.time()
    sent = time.monotonic()
    rig.daemon.send_signal(signal.SIGTERM)
    result = rig.daemon.wait(timeout=EXIT_LIMIT_S + GUEST_EXIT_SLACK_S)
    exit_s = time.monotonic() - sent
    # The bus after the daemon left: candump saw every frame it sent.
    arm_log.wait(
        lambda f: f.frame_id == ID_MASTER_A and f.t > signalled_at + exit_s,
        30,
        "master after the exit",
    )
    frames = arm_log.frames()
    window = [f for f in frames if f.frame_id in ID_COMMANDS and f.t >= signalled_at - 1.0]
    after = [f for f in window if f.t >= signalled_at]
    # The last command that passed the master through; the planned stop follows it.
    master_poses = {f.data[0:6] for f in frames if f.frame_id == ID_MASTER_A}
    last_pass = max(
        f.t for f in window if f.frame_id == ID_COMMAND_A and f.data[0:6] in master_poses
    )
    sets = joint_commands(rig.codec, window)
    q = np.array([s[1] for s in sets])
    first = next(i for i, (t, _) in enumerate(sets) if t >= last_pass)
    steps = np.abs(np.diff(q, axis=0))
    moving = int((steps[first:].max(axis=1) > Q_STEP + 1e-9).sum())
    # A planned stop from the master's speed covers a distance; re-sending the last pose
    # (a velocity step to zero) covers none. The master's speed: its last passthrough
    # set's change over one master period (its pose is a function of the cycle index).
    v_master = np.abs(q[first] - q[first - 1]) / rig.cfg.can.master.period_s
    expected = np.array(
        [stopping_distance(*vaj) for vaj in zip(v_master, ir.amax, ir.jmax, strict=True)]
    )
    j = int(np.argmax(expected))
    travel_share = float(abs(q[-1][j] - q[first][j]) / expected[j])
    accel = np.abs(np.diff(q, n=2, axis=0))  # per set: |q[k+1] - 2 q[k] + q[k-1]|
    worst = max_step_vdt(ir, window)
    tail = stderr_tail(rig.daemon.stderr_path, stderr_before)
    inside = accel[first + 1 :].max(axis=0) / (ir.amax * ir.dt**2) if len(accel) > first + 1 else []
    print(
        f"\nSIGTERM: exit {result.returncode} after {exit_s:.2f} s; {len(after)} command frames"
        f" after the signal, {moving} sets moving after the last passthrough; largest step"
        f" {worst:.3f} v·dt; joint {j + 1} stopped in {travel_share:.2f} of the distance a"
        f" planned stop from the master's speed takes; second difference in a·dt² at the"
        f" stop's start"
        f" {np.round(accel[first - 1] / (ir.amax * ir.dt**2), 2)}, inside {np.round(inside, 2)};"
        f" stderr after the signal {len(tail)} bytes"
    )
    record_figures(
        "sigterm",
        exit_s=round(exit_s, 3),
        last_command_s=round(after[-1].t - signalled_at, 3) if after else None,
        max_step_vdt=round(worst, 3),
        moving=moving,
        travel_share=round(travel_share, 3),
    )
    assert result.returncode == 0, result.stderr[-2000:]
    assert tail == "", tail
    assert all(json.loads(line) for line in result.stderr.splitlines()), "non-JSON on stderr"
    # A planned stop: the command goes on moving and decelerates (not the last pose
    # re-sent: a velocity step to zero), with no position step, and ends at rest (its
    # last trajectory step within the wire's quantum; the final set is sent twice).
    # The daemon plans the stop from its own estimate of the master's speed (two frames'
    # change over their receive interval rounded to whole master periods); the stop
    # covered 0.59-1.04 of the distance in the tier runs, and 0.20 once before the
    # rounding. A third of it tells a planned stop from the step to zero (0).
    assert travel_share >= 1 / 3, (travel_share, j, expected, q[first - 1 :])
    assert worst <= step_bound_vdt(ir), worst
    assert (steps[-2] <= Q_STEP + 1e-9).all(), q[-3:]
    assert exit_s <= EXIT_LIMIT_S + GUEST_EXIT_SLACK_S
