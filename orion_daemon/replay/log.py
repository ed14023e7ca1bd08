"""A recorded candump log as the replay sees it: frames, channels, buses, origin."""

from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path

from orion_daemon.can.codec import Codec
from orion_daemon.can.logfile import LogFormatError, RawFrame, read_log
from orion_daemon.config.model import STATUS_ROLES, Config
from orion_daemon.config.overrides import parse_channel_map as parse_bus_channels
from orion_daemon.core.errors import ConfigError, OrionError
from orion_daemon.core.records import StatusRecord

#: Daemon output roles (everything else in a log is replayed as input).
COMMAND_ROLES = ("command_a", "command_b", "command_aux")
STATUS_ROLE = "status"
# The daemon's status-rate outputs (config.model.STATUS_ROLES: the heartbeat, the
# missing-inputs frame and the workspace margin) are compared only with --with-status.
#: A recorded time this close to a periodic tick is taken to be that tick.
SNAP_S = 1.5e-6
#: The epoch :func:`record_cosim` puts virtual time 0 (the daemon's start) at.
FIXTURE_EPOCH = 1_700_000_000.0
US = 1_000_000


class ReplayError(OrionError):
    """A log that cannot be replayed (missing, unreadable, unknown channels, empty)."""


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
        status_ids = {codec.frame_id(role) for role in STATUS_ROLES}
        return [f for f in self.frames if f.output and f.frame.frame_id not in status_ids]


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
    """``--channel-map arm=vcan0,nav=vcan1`` (BUS=CHANNEL, as every tool) -> log channel -> bus."""
    try:
        buses = parse_bus_channels(text, cfg.can.buses)
        channels: dict[str, str] = {}
        for bus, channel in buses.items():
            if channel in channels:
                raise ConfigError(
                    f"--channel-map: got buses {channels[channel]} and {bus} both on channel "
                    f"{channel!r}, expected one channel per bus"
                )
            channels[channel] = bus
    except ConfigError as exc:
        raise ReplayError(str(exc)) from None
    return channels


def output_ids(cfg: Config, codec: Codec) -> dict[str, frozenset[int]]:
    """Bus -> the frame IDs the daemon sends on it."""
    out: dict[str, set[int]] = {}
    for role in COMMAND_ROLES:
        out.setdefault(cfg.can.command.bus, set()).add(codec.frame_id(role))
    for role in STATUS_ROLES:
        out.setdefault(cfg.can.status.bus, set()).add(codec.frame_id(role))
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
                known = ", ".join(f"{b}={c}" for c, b in mapping.items())
                raise ReplayError(
                    f"{path}: frame {len(frames) + 1} is on channel {raw.channel!r}, "
                    f"which is not mapped to a bus (mapped: {known}); use --channel-map BUS=CHANNEL"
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
