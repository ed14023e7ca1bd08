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
import contextlib
import dataclasses
import itertools
import os
import time
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import structlog

from orion_daemon.canbus import BusPort, BusTap, LogFormatError, LogWriter, RawFrame, read_log
from orion_daemon.clock import VirtualClock
from orion_daemon.codec import Codec
from orion_daemon.config import BusConfig, Config
from orion_daemon.daemon import INPUT_ROLES, Daemon
from orion_daemon.errors import OrionError
from orion_daemon.modes import INITIAL_MODE, Mode
from orion_daemon.records import CommandAux, CommandHalf, MasterAux, StatusRecord

#: Daemon output roles (everything else in a log is replayed as input).
COMMAND_ROLES = ("command_a", "command_b", "command_aux")
STATUS_ROLE = "status"
#: A recorded time this close to a periodic tick is taken to be that tick.
SNAP_S = 1.5e-6
#: The epoch :func:`record_cosim` puts virtual time 0 (the daemon's start) at.
FIXTURE_EPOCH = 1_700_000_000.0
US = 1_000_000


class ReplayError(OrionError):
    """A log that cannot be replayed (missing, unreadable, unknown channels, empty)."""


# ====================================================================== recording
@dataclass(frozen=True, slots=True)
class RecordSummary:
    path: Path
    frames: int
    per_bus: dict[str, int]
    seconds: float  # wall time recorded
    bus_errors: int


class Recorder:
    """Every frame on ``buses`` into one log file; never sends.

    ``log_channels`` names each bus's lines (default: the bus's channel);
    ``stamp`` replaces receive timestamps (virtual time). ``keep`` filters
    frames (e.g. a time window) before they are written.
    """

    def __init__(
        self,
        buses: Mapping[str, BusConfig],
        path: Path,
        *,
        log_channels: Mapping[str, str] | None = None,
        stamp: Callable[[], float] | None = None,
        keep: Callable[[RawFrame], bool] | None = None,
        log: Any = None,
    ) -> None:
        self.path = path
        self._keep = keep
        self._writer: LogWriter | None = None
        self._tap = BusTap(buses, self._on_frame, log_channels=log_channels, stamp=stamp, log=log)
        self._t_open = 0.0
        self._summary: RecordSummary | None = None

    def _on_frame(self, bus: str, frame: RawFrame) -> None:
        if self._writer is None:  # a late delivery after close
            return
        if self._keep is None or self._keep(frame):
            self._writer.write(frame)

    @property
    def frames(self) -> int:
        return 0 if self._writer is None else self._writer.frames

    def open(self) -> None:
        """Open the buses, then the file (BusError / OSError; nothing is left open)."""
        self._tap.open()
        try:
            self._writer = LogWriter(self.path)
        except BaseException:
            self._tap.close()
            raise
        self._t_open = time.monotonic()

    def start(self, loop: asyncio.AbstractEventLoop) -> None:
        """Receive through Notifiers on ``loop`` (real time)."""
        self._tap.start(loop)

    def pump(self) -> int:
        """Drain every bus now (virtual time, and the last frames at close)."""
        return self._tap.pump()

    async def aclose(self) -> RecordSummary:
        """Stop reception, write what is still queued, flush and close."""
        self._tap.close_receivers()
        # Deliveries the Notifier threads handed to the loop before they stopped.
        await asyncio.sleep(0)
        await asyncio.sleep(0)
        return self.close()

    def close(self) -> RecordSummary:
        """Write what is still queued on the buses, flush and close; safe to call twice."""
        if self._summary is not None:
            return self._summary
        if self._writer is not None:
            self._tap.close_receivers()
            self.pump()
        self._tap.close()
        frames = self.frames
        if self._writer is not None:
            self._writer.close()
        self._writer = None
        self._summary = RecordSummary(
            self.path,
            frames,
            dict(self._tap.received),
            time.monotonic() - self._t_open,
            self._tap.errors,
        )
        return self._summary


async def record_until(
    buses: Mapping[str, BusConfig],
    path: Path,
    stop: asyncio.Event,
    *,
    duration_s: float | None = None,
    log_channels: Mapping[str, str] | None = None,
    on_open: Callable[[], None] | None = None,
    log: Any = None,
) -> RecordSummary:
    """Record in real time until ``stop`` is set or ``duration_s`` has passed."""
    rec = Recorder(buses, path, log_channels=log_channels, log=log)
    rec.open()
    loop = asyncio.get_running_loop()
    try:
        rec.start(loop)
        if on_open is not None:
            on_open()
        if duration_s is not None:
            with contextlib.suppress(TimeoutError):
                await asyncio.wait_for(stop.wait(), timeout=duration_s)
        else:
            await stop.wait()
    finally:
        summary = await rec.aclose()
    return summary


def record_cosim(
    cfg: Config,
    scenario: Any,
    path: Path,
    *,
    duration_s: float,
    controller: Any = "ours",
    engage_at_s: float | None = None,
    epoch: float = FIXTURE_EPOCH,
    seed: int | None = None,
) -> Any:
    """Run :func:`~orion_daemon.sim.cosim.run_cosim` with a recorder on its buses.

    Frames are stamped ``epoch + clock.now()`` (the daemon starts at
    ``epoch``) and named by the configuration's channels (``can0``, ``can1``),
    as a recording on the vehicle would be. Frames of the final instant
    (``t == duration_s``, when the run stops and the daemon's shutdown frames go
    out) are left out, so the log ends with the last complete tick.
    Returns the :class:`~orion_daemon.sim.cosim.CosimResult`.
    """
    from orion_daemon.sim.cosim import default_daemon, run_cosim

    recorders: list[Recorder] = []
    names = {name: b.channel for name, b in cfg.can.buses.items()}

    def factory(c: Config, clock: Any, buses: Mapping[str, BusConfig]) -> Daemon:
        def keep(frame: RawFrame) -> bool:
            return bool(clock.now() < duration_s)

        rec = Recorder(
            buses, path, log_channels=names, stamp=lambda: epoch + clock.now(), keep=keep
        )
        rec.open()
        recorders.append(rec)
        clock.add_pump(rec.pump)  # before the daemon's: inputs are logged as they arrive
        return default_daemon(c, clock, buses)

    try:
        result = run_cosim(
            cfg,
            scenario,
            controller=controller,
            duration_s=duration_s,
            seed=seed,
            engage_at_s=engage_at_s,
            daemon_factory=factory,
        )
    finally:
        for rec in recorders:
            rec.close()
    return result


# ====================================================================== the log
@dataclass(frozen=True, slots=True)
class LogFrame:
    """A recorded frame placed on a configured bus, at integer microseconds."""

    us: int  # absolute log time, µs
    bus: str
    frame: RawFrame
    output: bool  # a daemon output (command/status), not replayed


@dataclass(frozen=True)
class ReplayLog:
    path: Path
    frames: tuple[LogFrame, ...]
    #: the channel name each bus had in the log (for writing the outputs back)
    channel_of: dict[str, str]

    @property
    def first_us(self) -> int:
        return self.frames[0].us

    @property
    def last_us(self) -> int:
        return self.frames[-1].us

    def inputs(self) -> list[LogFrame]:
        return [f for f in self.frames if not f.output]

    def outputs(self, *, with_status: bool = False, codec: Codec | None = None) -> list[LogFrame]:
        if with_status or codec is None:
            return [f for f in self.frames if f.output]
        status_id = codec.frame_id(STATUS_ROLE)
        return [f for f in self.frames if f.output and f.frame.frame_id != status_id]


def resolve_origin(log: ReplayLog, cfg: Config, spec: str = "auto") -> tuple[int, str]:
    """The daemon's start on the log's time base (µs) and how it was found.

    ``spec``: ``"first"`` (the log's first frame), a timestamp in seconds, or
    ``"auto"``: one status period before the log's first DAEMON_STATUS frame if
    that frame's Counter is 0 (a daemon's first heartbeat goes out one period
    after its start, with counter 0: the recording saw the daemon start), else
    the first frame.
    """
    if spec == "first":
        return log.first_us, "the log's first frame"
    if spec != "auto":
        try:
            return round(float(spec) * US), "given"
        except ValueError:
            raise ReplayError(
                f"--origin: got {spec!r}, expected auto, first or a log timestamp in s"
            ) from None
    codec = Codec.from_config(cfg)
    status_id = codec.frame_id(STATUS_ROLE)
    for f in log.frames:
        if f.output and f.frame.frame_id == status_id:
            rec = codec.decode(f.frame.frame_id, f.frame.data, 0.0)
            if isinstance(rec, StatusRecord) and rec.counter == 0:
                us = f.us - round(US / cfg.tasks.status_hz)
                return us, "one status period before the daemon's first heartbeat"
            break
    return log.first_us, "the log's first frame (no first heartbeat in the log)"


def default_channel_map(cfg: Config) -> dict[str, str]:
    """Log channel -> bus: the configured channels and ``orion-<bus>`` (``--virtual``)."""
    out = {b.channel: name for name, b in cfg.can.buses.items()}
    for name in cfg.can.buses:
        out.setdefault(f"orion-{name}", name)
    return out


def parse_channel_map(text: str, cfg: Config) -> dict[str, str]:
    """``vcan0=arm,vcan1=nav`` -> ``{"vcan0": "arm", ...}`` (log channel -> bus)."""
    out: dict[str, str] = {}
    for item in text.split(","):
        channel, sep, bus = (s.strip() for s in item.partition("="))
        if not sep or not channel or bus not in cfg.can.buses:
            raise ReplayError(
                f"--channel-map: got {item.strip()!r}, expected CHANNEL=BUS with BUS one of "
                + ", ".join(cfg.can.buses)
            )
        out[channel] = bus
    return out


def output_ids(cfg: Config, codec: Codec) -> dict[str, frozenset[int]]:
    """Bus -> the frame IDs the daemon sends on it."""
    out: dict[str, set[int]] = {}
    for role in COMMAND_ROLES:
        out.setdefault(cfg.can.command.bus, set()).add(codec.frame_id(role))
    out.setdefault(cfg.can.status.bus, set()).add(codec.frame_id(STATUS_ROLE))
    return {bus: frozenset(ids) for bus, ids in out.items()}


def load_log(path: Path, cfg: Config, channel_map: Mapping[str, str] | None = None) -> ReplayLog:
    """Read a log and put every frame on a configured bus (ReplayError if it cannot)."""
    if not path.is_file():
        raise ReplayError(f"{path}: no such log file")
    mapping = dict(channel_map) if channel_map is not None else default_channel_map(cfg)
    codec = Codec.from_config(cfg)
    outs = output_ids(cfg, codec)
    frames: list[LogFrame] = []
    channel_of: dict[str, str] = {}
    try:
        for raw in read_log(path):
            bus = mapping.get(raw.channel)
            if bus is None:
                known = ", ".join(f"{c}={b}" for c, b in mapping.items())
                raise ReplayError(
                    f"{path}: frame {len(frames) + 1} is on channel {raw.channel!r}, "
                    f"which is not mapped to a bus (mapped: {known}); use --channel-map CHANNEL=BUS"
                )
            channel_of.setdefault(bus, raw.channel)
            output = (
                not raw.is_extended_id
                and not raw.is_error_frame
                and raw.frame_id in outs.get(bus, ())
            )
            frames.append(LogFrame(round(raw.t * US), bus, raw, output))
    except LogFormatError as exc:
        raise ReplayError(str(exc)) from exc
    except OSError as exc:
        raise ReplayError(f"{path}: cannot read: {exc.strerror or exc}") from exc
    if not frames:
        raise ReplayError(f"{path}: the log holds no frames")
    frames.sort(key=lambda f: f.us)  # stable: a merged log keeps each instant's order
    for name, b in cfg.can.buses.items():
        channel_of.setdefault(name, b.channel)
    return ReplayLog(path, tuple(frames), channel_of)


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
    status_id = codec.frame_id(STATUS_ROLE)
    tag = f"replay{os.getpid()}-{next(_replay_ids)}"
    buses = {
        name: dataclasses.replace(b, interface="virtual", channel=f"{tag}-{name}")
        for name, b in cfg.can.buses.items()
    }
    clock = VirtualClock()
    quiet = daemon_log if daemon_log is not None else structlog.get_logger("orion.replay")
    daemon = Daemon(cfg, clock, buses=buses, log=quiet)
    produced: list[LogFrame] = []
    collecting = True

    def collect(bus: str, frame: RawFrame) -> None:
        if not collecting:
            return
        if frame.frame_id == status_id and not with_status:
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

    async def play() -> None:
        i = 0
        while i < len(inputs):
            t = inputs[i][0]
            await clock.sleep_until(t)
            while i < len(inputs) and inputs[i][0] <= t:
                port.send(inputs[i][1].bus, inputs[i][1].frame)
                i += 1

    async def follow(change: _ModeChange) -> None:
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
    helpers = [asyncio.create_task(follow(c), name="mode") for c in changes]
    helpers.append(asyncio.create_task(play(), name="play"))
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
        await clock.settle()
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


# ====================================================================== compare
@dataclass(frozen=True, slots=True)
class Mismatch:
    frame: str  # DBC message name
    index: int  # n-th frame of that ID (0-based)
    t_s: float  # since the origin (recorded frame, or produced if none was recorded)
    detail: str

    def line(self) -> str:
        return f"{self.frame} #{self.index} at {self.t_s:.6f} s: {self.detail}"


@dataclass(frozen=True)
class Comparison:
    compared: dict[str, int]  # frame name -> pairs compared
    mismatches: tuple[Mismatch, ...]  # every mismatching pair or unpaired frame, by time
    criterion: str
    max_lsb: dict[str, int]  # frame name -> largest signal difference seen (raw steps)
    max_dt_us: int

    @property
    def ok(self) -> bool:
        return not self.mismatches

    @property
    def first(self) -> Mismatch | None:
        return self.mismatches[0] if self.mismatches else None

    def summary_lines(self) -> list[str]:
        total = sum(self.compared.values())
        per = ", ".join(f"{n} {c}" for n, c in self.compared.items())
        lines = [
            f"compare ({self.criterion}): {total} frame pairs ({per}), "
            f"{len(self.mismatches)} mismatch(es), largest time difference "
            f"{self.max_dt_us} µs, largest signal difference "
            + (", ".join(f"{n} {v} LSB" for n, v in self.max_lsb.items()) or "0 LSB")
        ]
        if self.first is not None:
            lines.insert(0, f"first mismatch: {self.first.line()}")
        return lines


def _raw_signals(codec: Codec, frame_id: int, data: bytes) -> dict[str, int] | None:
    spec = codec.by_id.get(frame_id)
    if spec is None or len(data) != spec.length:
        return None
    try:
        raw = spec.message.decode(bytes(data), decode_choices=False, scaling=False)
    except Exception:  # cantools' decode errors are not one type
        return None
    return {k: int(v) for k, v in raw.items()}


def _signal_step(codec: Codec, frame_id: int, name: str) -> float:
    return float(codec.by_id[frame_id].message.get_signal_by_name(name).scale)


def compare(
    recorded: Sequence[LogFrame],
    produced: Sequence[LogFrame],
    codec: Codec,
    origin_us: int,
    *,
    tolerance_lsb: int | None = None,
    time_tolerance_s: float = 0.0,
) -> Comparison:
    """Pair the frames of each ID in order and check each pair.

    ``tolerance_lsb=None``: payloads must be byte-identical (counter and CRC
    included). An integer N: every decoded signal but Counter and CRC must lie
    within N raw steps (joints: 0.0002 rad; jaw: 0.05 mm), Mode exactly.
    Times must agree within ``time_tolerance_s`` (µs resolution). Produced
    frames later than the last recorded output frame (plus the time tolerance)
    are not compared: the recording had ended.
    """
    tol_us = round(time_tolerance_s * US)
    end_us = max((f.us for f in recorded), default=origin_us) + tol_us
    by_id_r: dict[int, list[LogFrame]] = {}
    by_id_p: dict[int, list[LogFrame]] = {}
    for f in recorded:
        by_id_r.setdefault(f.frame.frame_id, []).append(f)
    for f in produced:
        if f.us <= end_us:
            by_id_p.setdefault(f.frame.frame_id, []).append(f)
    mismatches: list[tuple[int, Mismatch]] = []
    compared: dict[str, int] = {}
    max_lsb: dict[str, int] = {}
    max_dt = 0

    def name_of(fid: int) -> str:
        spec = codec.by_id.get(fid)
        return spec.name if spec is not None else f"{fid:#05x}"

    def rel(us: int) -> float:
        return (us - origin_us) / US

    for fid in sorted(set(by_id_r) | set(by_id_p)):
        name = name_of(fid)
        rs, ps = by_id_r.get(fid, []), by_id_p.get(fid, [])
        n = min(len(rs), len(ps))
        compared[name] = n
        for i in range(n):
            r, p = rs[i], ps[i]
            dt = p.us - r.us
            max_dt = max(max_dt, abs(dt))
            detail = _pair_difference(codec, fid, r.frame.data, p.frame.data, tolerance_lsb)
            if detail is not None:
                diff, lsb = detail
                max_lsb[name] = max(max_lsb.get(name, 0), lsb)
                if diff:
                    mismatches.append((r.us, Mismatch(name, i, rel(r.us), diff)))
                    continue
            if abs(dt) > tol_us:
                mismatches.append(
                    (
                        r.us,
                        Mismatch(
                            name,
                            i,
                            rel(r.us),
                            f"produced at {rel(p.us):.6f} s, {dt:+d} µs from the recording",
                        ),
                    )
                )
        for r in rs[n:]:
            mismatches.append(
                (r.us, Mismatch(name, len(ps), rel(r.us), "recorded, but the replay sent none"))
            )
        for i, p in enumerate(ps[n:], n):
            mismatches.append(
                (p.us, Mismatch(name, i, rel(p.us), "sent by the replay, not in the recording"))
            )
    mismatches.sort(key=lambda m: m[0])
    criterion = (
        "exact payload" if tolerance_lsb is None else f"signals within {tolerance_lsb} LSB"
    ) + f", times within {tol_us} µs"
    return Comparison(compared, tuple(m for _, m in mismatches), criterion, max_lsb, max_dt)


def _pair_difference(
    codec: Codec, fid: int, rec: bytes, prod: bytes, tolerance_lsb: int | None
) -> tuple[str, int] | None:
    """``(what differs or "", largest signal step difference)``; None: not decodable."""
    raw_r = _raw_signals(codec, fid, rec)
    raw_p = _raw_signals(codec, fid, prod)
    lsb = 0
    worst = ""
    worst_sig = ""
    if raw_r is not None and raw_p is not None:
        for sig, a in raw_r.items():
            if sig in ("Counter", "CRC", "Mode"):
                continue
            d = abs(raw_p.get(sig, a) - a)
            if d > lsb:
                lsb = d
                step = _signal_step(codec, fid, sig)
                worst, worst_sig = f"{sig} differs by {d} LSB ({d * step:.6g})", sig
    if tolerance_lsb is None:
        if rec == prod:
            return "", lsb
        what = "payload differs"
        if raw_r is not None and raw_p is not None:
            changed = [s for s in raw_r if raw_r[s] != raw_p.get(s)]
            if changed == [worst_sig]:
                what = worst
            else:
                what = ", ".join(changed) + " differ" + (f"; {worst}" if worst else "")
        return f"recorded {rec.hex().upper()} produced {prod.hex().upper()}: {what}", lsb
    if raw_r is None or raw_p is None:
        if rec == prod:
            return "", 0
        return f"recorded {rec.hex().upper()} produced {prod.hex().upper()}: undecodable", 0
    if raw_r.get("Mode") != raw_p.get("Mode"):
        return f"Mode {raw_r.get('Mode')} recorded, {raw_p.get('Mode')} produced", lsb
    if lsb > tolerance_lsb:
        return f"{worst} > {tolerance_lsb} LSB", lsb
    return "", lsb
