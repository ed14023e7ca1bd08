"""Record every bus to one candump log, and replay a log through a real daemon.

**Recording** (:class:`Recorder`, :func:`record_until`, ``orionctl record``):
every configured bus is opened receive-only (nothing is ever sent) and every
frame heard — inputs *and* the daemon's own commands and heartbeat — goes to
one candump ``-L`` log (python-can's ``Logger``, ``.log``), each line naming
the channel it was heard on. :func:`record_cosim` records an in-process
co-simulation in virtual time, stamping each frame ``epoch + clock.now()``,
so the daemon started at exactly ``epoch`` on the log's time base.

**Replay** (:func:`load_log`, :func:`replay`, ``orion-replay``): the log's
input frames (every frame that is not a daemon output: master, feedback, nav,
and foreign traffic, which the daemon must reject again) are put on python-can
virtual buses at their recorded times, relative to an *origin* (the daemon's
start; default the log's first frame), into a real :class:`Daemon` under a
:class:`VirtualClock`. What it sends is collected with virtual timestamps.

Mode changes are taken from the recording: the recorded command and status
frames carry the daemon's Mode signal, and where it changes the replay asks
the replay daemon for the same mode at that instant, ahead of the daemon's
own periodic ticks (as an ``orionctl mode`` request handled between two ticks
would be). With ``operator.comp_switch`` configured, a bypass/compensated change
that coincides with a CompRequest edge in the recorded master frames is left
to the daemon (it reacts to the replayed switch itself) and only checked.

Exactness: candump timestamps have 1 µs resolution. An input frame within
:data:`SNAP_S` of a tick of its stream's period (``can.master.period_s``...) or
of a daemon task period, counted from the origin as :func:`run_periodic`
counts (``k * period``), is replayed at exactly that tick; a log recorded in
virtual time from the daemon's start therefore replays bit-exactly.

:func:`compare` pairs produced and recorded output frames per frame ID in
order and checks payload bytes (default) or decoded signals within a number
of quantisation steps, and the times within a tolerance.
"""

from __future__ import annotations

import asyncio
import dataclasses
import itertools
import os
import time
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import structlog

from orion_daemon.can.codec import Codec
from orion_daemon.can.logfile import BusPort, LogWriter, RawFrame
from orion_daemon.config.model import STATUS_ROLES, Config
from orion_daemon.config.overrides import virtual_buses
from orion_daemon.core.modes import INITIAL_MODE, Mode
from orion_daemon.core.records import CommandAux, CommandHalf, MasterAux, StatusRecord
from orion_daemon.replay.log import (
    SNAP_S,
    US,
    LogFrame,
    ReplayError,
    ReplayLog,
)
from orion_daemon.runtime.clock import VirtualClock
from orion_daemon.runtime.daemon import INPUT_ROLES, Daemon


# ====================================================================== replay
@dataclass(frozen=True, slots=True)
class ModeEvent:
    """A mode the recording shows, and what the replay daemon did about it."""

    t_s: float  # since the origin
    target: str
    source: str  # "scripted" (requested by the replay) or "switch" (the daemon's own)
    ok: bool
    message: str


@dataclass(frozen=True)
class ReplayResult:
    origin_us: int
    produced: tuple[LogFrame, ...]
    inputs: int
    mode_events: tuple[ModeEvent, ...]
    log_seconds: float  # origin -> last frame
    wall_seconds: float
    daemon_snapshot: dict[str, Any]

    @property
    def speed(self) -> float:
        """Seconds of log replayed per second of wall time."""
        return self.log_seconds / self.wall_seconds if self.wall_seconds > 0 else float("inf")


class _Snapper:
    """Recorded µs times -> the exact float of the periodic tick they stand for."""

    def __init__(self, cfg: Config, codec: Codec) -> None:
        t = cfg.tasks
        self._task_periods = [
            1.0 / t.command_hz,
            1.0 / t.compensation_hz,
            1.0 / t.predictor_hz,
            1.0 / t.status_hz,
        ]
        streams = {"master": cfg.can.master, "feedback": cfg.can.feedback, "nav": cfg.can.nav}
        self._stream_period: dict[int, float] = {
            codec.frame_id(role): streams[stream].period_s
            for stream, roles in INPUT_ROLES.items()
            for role in roles
        }

    def __call__(self, rel_us: int, frame_id: int | None = None) -> float:
        t = rel_us / US
        periods = self._task_periods
        if frame_id is not None and frame_id in self._stream_period:
            periods = [self._stream_period[frame_id], *periods]
        for p in periods:
            tick = round(t / p) * p
            if abs(tick - t) <= SNAP_S:
                return tick
        return t


def _recorded_mode(codec: Codec, f: LogFrame) -> int | None:
    rec = codec.decode(f.frame.frame_id, f.frame.data, 0.0)
    if isinstance(rec, CommandHalf | CommandAux | StatusRecord):
        return rec.mode
    return None


@dataclass
class _ModeChange:
    t: float
    target: Mode
    by_switch: bool
    #: later recorded frames still in this mode: retry times after a refusal
    retries: list[float] = field(default_factory=list)


def _mode_changes(
    cfg: Config, codec: Codec, log: ReplayLog, origin_us: int, snap: _Snapper
) -> list[_ModeChange]:
    """The recorded mode changes, in log order.

    With ``operator.comp_switch``, a bypass/compensated change is the daemon's
    own reaction to the master's switch when a CompRequest edge in that
    direction comes *before* the first frame in the new mode in the log (a
    daemon answers the switch frame at once) and at most one command period
    earlier; a change that shows before the edge was requested otherwise.
    """
    command_period_us = round(US / cfg.tasks.command_hz)
    aux_id = codec.frame_id("master_aux")
    switch = bool(getattr(getattr(cfg, "operator", None), "comp_switch", False))
    changes: list[_ModeChange] = []
    mode = int(INITIAL_MODE)
    comp_request = False
    last_edge: tuple[int, bool] | None = None  # (µs, CompRequest after the edge)
    for f in log.frames:
        if f.us < origin_us:
            continue
        if not f.output:
            if f.frame.frame_id == aux_id:
                rec = codec.decode(f.frame.frame_id, f.frame.data, 0.0)
                if isinstance(rec, MasterAux):
                    if rec.comp_request != comp_request:
                        last_edge = (f.us, rec.comp_request)
                    comp_request = rec.comp_request
            continue
        m = _recorded_mode(codec, f)
        if m is None or m not in Mode._value2member_map_:
            continue
        t = snap(f.us - origin_us, f.frame.frame_id)
        if m == mode:
            if changes and (not changes[-1].retries or changes[-1].retries[-1] != t):
                changes[-1].retries.append(t)
            continue
        target = Mode(m)
        by_switch = (
            switch
            and {Mode(mode), target} == {Mode.BYPASS, Mode.COMPENSATED}
            and last_edge is not None
            and last_edge[1] == (target == Mode.COMPENSATED)
            and f.us - last_edge[0] <= command_period_us
        )
        changes.append(_ModeChange(t, target, by_switch))
        last_edge = None
        mode = m
    for c in changes:
        c.retries = [r for r in c.retries if r > c.t]
    return changes


def _apply_mode(daemon: Daemon, target: Mode) -> tuple[bool, str]:
    if daemon.mode == target:
        return True, f"already {target.name.lower()}"
    if daemon.mode == Mode.FAULT and target == Mode.HOLD:
        res = daemon.reset_fault()
    else:
        res = daemon.request_mode(target)
    return res.ok, res.message


_replay_ids = itertools.count()


async def _play(
    clock: VirtualClock, port: BusPort, inputs: Sequence[tuple[float, LogFrame]]
) -> None:
    """Put each input frame on its bus at its (snapped) time."""
    i = 0
    while i < len(inputs):
        t = inputs[i][0]
        await clock.sleep_until(t)
        while i < len(inputs) and inputs[i][0] <= t:
            port.send(inputs[i][1].bus, inputs[i][1].frame)
            i += 1


async def _follow(
    clock: VirtualClock, daemon: Daemon, change: _ModeChange, events: list[ModeEvent]
) -> None:
    """Ask the replay daemon for a recorded mode change at its instant (see the module doc)."""
    name = change.target.name.lower()
    if change.by_switch:
        # The daemon reacts to the replayed CompRequest edge itself; check just after.
        await clock.sleep_until(change.t + SNAP_S)
        if daemon.mode == change.target:
            events.append(ModeEvent(change.t, name, "switch", True, "by the master's switch"))
            return
        ok, msg = _apply_mode(daemon, change.target)
        events.append(ModeEvent(clock.now(), name, "scripted", ok, f"switch missed; {msg}"))
        return
    for t in [change.t, *change.retries]:
        await clock.sleep_until(t)
        ok, msg = _apply_mode(daemon, change.target)
        events.append(ModeEvent(t, name, "scripted", ok, msg))
        if ok:
            return


async def replay_async(
    cfg: Config,
    log: ReplayLog,
    *,
    origin_us: int | None = None,
    with_status: bool = False,
    daemon_log: Any = None,
) -> ReplayResult:
    """:func:`replay` on the running event loop."""
    wall0 = time.perf_counter()
    origin = log.first_us if origin_us is None else origin_us
    if origin > log.last_us:
        raise ReplayError(
            f"{log.path}: origin {origin / US:.6f} is after the log's last frame "
            f"({log.last_us / US:.6f})"
        )
    codec = Codec.from_config(cfg)
    snap = _Snapper(cfg, codec)
    status_ids = {codec.frame_id(role) for role in STATUS_ROLES}
    buses = virtual_buses(cfg, f"replay{os.getpid()}-{next(_replay_ids)}")
    clock = VirtualClock()
    quiet = daemon_log if daemon_log is not None else structlog.get_logger("orion.replay")
    daemon = Daemon(cfg, clock, buses=buses, log=quiet)
    produced: list[LogFrame] = []
    collecting = True

    def collect(bus: str, frame: RawFrame) -> None:
        if not collecting:
            return
        if frame.frame_id in status_ids and not with_status:
            return
        t_rel = clock.now()
        us = origin + round(t_rel * US)
        out = dataclasses.replace(
            frame, t=origin / US + t_rel, channel=log.channel_of[bus], is_rx=False
        )
        produced.append(LogFrame(us, bus, out, True))

    port = BusPort(buses, collect, log=quiet)
    # Frames before the origin never reached the daemon being replayed.
    inputs = [(snap(f.us - origin, f.frame.frame_id), f) for f in log.inputs() if f.us >= origin]
    changes = _mode_changes(cfg, codec, log, origin, snap)
    events: list[ModeEvent] = []
    t_end = snap(log.last_us - origin)

    daemon.open()
    try:
        port.open()
    except BaseException:
        daemon.edge.close()
        raise
    clock.add_pump(daemon.edge.pump)
    clock.add_pump(port.pump)
    stop = asyncio.Event()
    # Mode followers first: at a shared instant they run ahead of the daemon's ticks.
    helpers = [asyncio.create_task(_follow(clock, daemon, c, events), name="mode") for c in changes]
    helpers.append(asyncio.create_task(_play(clock, port, inputs), name="play"))
    runner = asyncio.create_task(daemon.run(stop, receive=False), name="daemon")
    try:
        await clock.run_until(t_end)
        snapshot = daemon.snapshot()
        port.pump()
        collecting = False
    finally:
        collecting = False
        stop.set()
        for h in helpers:
            h.cancel()
        # the daemon ends with a planned stop, which takes virtual time
        await clock.run_down(runner.done, 1.0 / cfg.tasks.command_hz)
        port.close()
        await runner
        for h in helpers:
            if not h.cancelled() and h.done():
                h.result()
    return ReplayResult(
        origin_us=origin,
        produced=tuple(produced),
        inputs=len(inputs),
        mode_events=tuple(events),
        log_seconds=(log.last_us - origin) / US,
        wall_seconds=time.perf_counter() - wall0,
        daemon_snapshot=snapshot,
    )


def replay(
    cfg: Config,
    log: ReplayLog,
    *,
    origin_us: int | None = None,
    with_status: bool = False,
    daemon_log: Any = None,
) -> ReplayResult:
    """Feed ``log``'s inputs through a daemon in virtual time; collect what it sends.

    ``origin_us`` is the daemon's start on the log's time base (µs; default: the
    first frame). ``with_status`` keeps DAEMON_STATUS frames in the output.
    """
    return asyncio.run(
        replay_async(cfg, log, origin_us=origin_us, with_status=with_status, daemon_log=daemon_log)
    )


def write_frames(path: Path, frames: Iterable[LogFrame]) -> int:
    """Write frames to a log (python-can's Logger: ``.log`` is candump); returns the count."""
    writer = LogWriter(path)
    try:
        for f in frames:
            writer.write(f.frame)
    finally:
        writer.close()
    return writer.frames
