"""Encode and decode every frame of the DBC into typed records.

The wire format is data (``hwconfig/orion7p.dbc``); this module binds each
*frame role* the daemon knows (``master_a``, ``command_b``, ``nav_attitude``…)
to a DBC message, checks at start-up that the message has what the role needs,
and then

* decodes raw frames into :mod:`orion_daemon.core.records` records, rejecting a
  frame with a wrong length, an unknown ID, a bad CRC, a repeated or skipped
  alive counter, a value outside the DBC range or a non-finite value — each
  rejection is a :class:`Rejected` value carrying its :class:`Reason`, never an
  exception;
* encodes outgoing frames with pure builder functions (counter and CRC filled
  in), so every frame can be tested against a byte table.

CRC-8: SAE J1850 (poly 0x1D, init 0xFF, final XOR 0xFF) over the 11-bit frame
ID (low byte, high byte) and bytes 0..6; the CRC sits in byte 7.
"""

from __future__ import annotations

import enum
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import cantools
import cantools.database

from orion_daemon.can.crc import crc_seed, crc_update
from orion_daemon.core.errors import ConfigError
from orion_daemon.core.records import (
    ArmFeedbackAux,
    ArmFeedbackHalf,
    CommandAux,
    CommandHalf,
    InputsRecord,
    MarginRecord,
    MasterArmHalf,
    MasterAux,
    NavKind,
    NavSample,
    Record,
    StatusRecord,
)

if TYPE_CHECKING:
    from orion_daemon.config.model import Config

COUNTER_MODULO = 16
CRC_BYTE = 7


class Reason(enum.Enum):
    """Why an input frame was rejected. The value is the counter's public name."""

    UNKNOWN_ID = "unknown_id"
    BAD_LENGTH = "bad_length"
    BAD_CRC = "bad_crc"
    COUNTER_REPEAT = "counter_repeat"
    COUNTER_SKIP = "counter_skip"
    OUT_OF_RANGE = "out_of_range"
    NOT_FINITE = "not_finite"
    DECODE_ERROR = "decode_error"
    ERROR_FRAME = "error_frame"
    REMOTE_FRAME = "remote_frame"


@dataclass(frozen=True, slots=True)
class Rejected:
    reason: Reason
    frame_id: int
    detail: str


# What each role needs from its DBC message: value signals in record order.
_JOINT_SIGNALS = {0: ("J1", "J2", "J3"), 3: ("J4", "J5", "J6")}
#: DAEMON_INPUTS: one bit per input frame role, in frame order (role, DBC signal).
INPUT_BITS: tuple[tuple[str, str], ...] = (
    ("master_a", "MasterA"),
    ("master_b", "MasterB"),
    ("master_aux", "MasterAux"),
    ("feedback_a", "FeedbackA"),
    ("feedback_b", "FeedbackB"),
    ("feedback_aux", "FeedbackAux"),
    ("nav_pos_xy", "NavPosXY"),
    ("nav_pos_z", "NavPosZ"),
    ("nav_attitude", "NavAttitude"),
    ("nav_velocity", "NavVelocity"),
)
ROLE_SIGNALS: dict[str, tuple[str, ...]] = {
    "master_a": _JOINT_SIGNALS[0],
    "master_b": _JOINT_SIGNALS[3],
    "master_aux": ("Jaw", "CompRequest", "Deadman"),
    "feedback_a": _JOINT_SIGNALS[0],
    "feedback_b": _JOINT_SIGNALS[3],
    "feedback_aux": ("Jaw", "ArmFault"),
    "command_a": (*_JOINT_SIGNALS[0], "Mode"),
    "command_b": (*_JOINT_SIGNALS[3], "Mode"),
    "command_aux": ("Jaw", "Mode"),
    "nav_pos_xy": ("X", "Y"),
    "nav_pos_z": ("Z",),
    "nav_attitude": ("Roll", "Pitch", "Yaw"),
    "nav_velocity": ("VelX", "VelY", "VelZ"),
    "status": ("Mode", "Faults", "AgeMaster", "AgeFeedback", "AgeNav", "Rejects"),
    "status_margin": ("MarginX", "MarginY", "MarginZ", "CorrX", "CorrY", "CorrZ", "Closest"),
    "status_inputs": tuple(signal for _, signal in INPUT_BITS),
}
_FIRST_JOINT = {"a": 0, "b": 3}


@dataclass(frozen=True, slots=True)
class _Field:
    """One little-endian integer signal: where its bits are and cantools' conversion."""

    name: str
    start: int
    length: int
    signed: bool
    conversion: Any  # cantools BaseConversion: raw <-> scaled, exactly as cantools does it

    @property
    def mask(self) -> int:
        return (1 << self.length) - 1


class _Layout:
    """Bit packing of a frame whose signals are all little-endian integers.

    cantools compiles a general codec per message; for the daemon's layouts a
    shift-and-mask over one 64-bit integer does the same packing, and the
    scaling still goes through each signal's own cantools conversion object, so
    the results are identical (``tests/test_codec.py`` checks that against
    cantools on random frames). It is kept because it pays on the command path
    (three encodes per output tick): ``tools/bench_bypass.py`` prints both,
    ``encode_us`` against ``encode_cantools_us`` (measured on a busy 2-core machine:
    encode 17.2 against 26.8 µs, decode 17.1 against 19.9 µs per frame).
    Frames with big-endian or IEEE-float signals keep the cantools path.
    """

    def __init__(self, fields: Sequence[_Field]) -> None:
        self.fields = tuple(fields)
        self._unpack = tuple(
            (f.name, f.start, f.mask, f.signed, 1 << (f.length - 1), 1 << f.length, f.conversion)
            for f in self.fields
        )
        self._pack = tuple((f.name, f.start, f.mask, f.conversion) for f in self.fields)

    @classmethod
    def of(cls, msg: Any) -> _Layout | None:
        fields = []
        for s in msg.signals:
            if s.byte_order != "little_endian" or s.conversion.is_float or s.multiplexer_ids:
                return None
            fields.append(_Field(s.name, s.start, s.length, s.is_signed, s.conversion))
        return cls(fields)

    def decode(self, data: bytes | bytearray) -> dict[str, float]:
        raw = int.from_bytes(data, "little")
        out: dict[str, float] = {}
        for name, start, mask, signed, sign_bit, span, conv in self._unpack:
            v = (raw >> start) & mask
            if signed and v & sign_bit:
                v -= span
            out[name] = conv.raw_to_scaled(v, False)
        return out

    def encode(self, values: Mapping[str, float | int], length: int) -> bytearray:
        raw = 0
        for name, start, mask, conv in self._pack:
            raw |= (int(conv.numeric_scaled_to_raw(values[name])) & mask) << start
        return bytearray(raw.to_bytes(length, "little"))


@dataclass(frozen=True, slots=True)
class FrameSpec:
    """A frame role bound to its DBC message."""

    role: str
    name: str
    frame_id: int
    length: int
    message: Any  # cantools Message
    signals: tuple[str, ...]
    ranges: tuple[tuple[float, float], ...]  # DBC [min, max] per value signal
    slack: tuple[float, ...]  # half a quantisation step: decoded floats may sit just outside
    to_si: tuple[float, ...]  # factor from DBC unit to SI (deg -> rad)
    layout: _Layout | None = None  # fast path; None: cantools' own codec
    reserved: tuple[str, ...] = ()  # DBC signals no role value fills: encoded as 0
    crc_seed: int = 0xFF  # CRC register after the frame ID bytes

    def crc_ok(self, data: bytes | bytearray) -> bool:
        """The payload's last byte is the CRC of the others (ID-seeded); length unchecked."""
        return bool(crc_update(data[:CRC_BYTE], self.crc_seed) ^ 0xFF == data[CRC_BYTE])

    def raw_signals(self, data: bytes | bytearray) -> dict[str, Any]:
        """Every DBC signal in DBC units, unchecked; raises what cantools raises.

        The fast layout where it binds and ``data`` has the frame's length,
        else cantools' own decoder.
        """
        if self.layout is not None and len(data) == self.length:
            return self.layout.decode(data)
        raw: dict[str, Any] = self.message.decode(bytes(data), decode_choices=False, scaling=True)
        return raw


class Codec:
    """Frame roles bound to a DBC; pure encode, checked decode."""

    def __init__(self, specs: Mapping[str, FrameSpec]) -> None:
        self.specs = dict(specs)
        self.by_id: dict[int, FrameSpec] = {s.frame_id: s for s in specs.values()}

    # ------------------------------------------------------------------ loading
    @classmethod
    def from_config(cls, cfg: Config) -> Codec:
        roles = cfg.can.frames.roles()
        codec = cls.from_dbc(cfg.can.dbc, roles, cfg.can.frame_ids)
        codec._check_covers_limits(cfg)
        return codec

    @classmethod
    def from_dbc(
        cls, dbc: Path, roles: Mapping[str, str], frame_ids: Mapping[str, int] | None = None
    ) -> Codec:
        try:
            db = cantools.database.load_file(str(dbc), strict=True)
            if not isinstance(db, cantools.database.can.Database):
                raise TypeError("not a CAN database")
        except FileNotFoundError:
            raise ConfigError(f"{dbc}: cannot read: no such file") from None
        except Exception as exc:  # cantools raises several unrelated types on bad input
            raise ConfigError(f"{dbc}: not a valid DBC file: {exc}") from None
        overrides = dict(frame_ids or {})
        specs: dict[str, FrameSpec] = {}
        for role, name in roles.items():
            try:
                msg = db.get_message_by_name(name)
            except KeyError:
                raise ConfigError(
                    f"{dbc}: frames.{role}: got {name!r}, expected a message defined in the DBC"
                    f" (has: {', '.join(sorted(m.name for m in db.messages))})"
                ) from None
            specs[role] = _bind(dbc, role, msg, overrides.pop(name, None))
        if overrides:
            bad = next(iter(overrides))
            raise ConfigError(
                f"{dbc}: can.frame_ids.{bad}: got {overrides[bad]!r}, "
                "expected an override for a frame the config uses"
            )
        ids: dict[int, str] = {}
        for spec in specs.values():
            if spec.frame_id in ids and ids[spec.frame_id] != spec.name:
                raise ConfigError(
                    f"{dbc}: {spec.name}: got frame ID {spec.frame_id:#x}, "
                    f"expected an ID not already used by {ids[spec.frame_id]}"
                )
            ids[spec.frame_id] = spec.name
        return cls(specs)

    def _check_covers_limits(self, cfg: Config) -> None:
        for role_prefix in ("master", "feedback", "command"):
            for half, first in _FIRST_JOINT.items():
                spec = self.specs[f"{role_prefix}_{half}"]
                for i in range(3):
                    lim = cfg.arm.joints[first + i]
                    lo, hi = spec.ranges[i]
                    if lo > lim.min or hi < lim.max:
                        raise ConfigError(
                            f"{cfg.can.dbc}: {spec.name}.{spec.signals[i]}: got range "
                            f"[{lo}, {hi}], expected a range covering joint {lim.name} limits "
                            f"[{lim.min}, {lim.max}]"
                        )
            spec = self.specs[f"{role_prefix}_aux"]
            lo, hi = spec.ranges[0]
            if lo > cfg.arm.jaw.min or hi < cfg.arm.jaw.max:
                raise ConfigError(
                    f"{cfg.can.dbc}: {spec.name}.Jaw: got range [{lo}, {hi}], expected a range "
                    f"covering the jaw limits [{cfg.arm.jaw.min}, {cfg.arm.jaw.max}]"
                )

    # ------------------------------------------------------------------ decode
    def decode(
        self,
        frame_id: int,
        data: bytes | bytearray,
        t: float,
        counters: CounterCheck | None = None,
        counter_t: float | None = None,
    ) -> Record | Rejected:
        """Decode one frame's payload; never raises for bad input.

        With ``counters``, the alive counter is supervised as well (inputs); without,
        it is only reported (records of received commands carry it). ``counter_t``
        is the time the counter check measures silences on (default ``t``).
        """
        spec = self.by_id.get(frame_id)
        if spec is None:
            return Rejected(Reason.UNKNOWN_ID, frame_id, f"no frame {frame_id:#x} on this bus")
        if len(data) != spec.length:
            return Rejected(
                Reason.BAD_LENGTH, frame_id, f"{spec.name}: {len(data)} bytes, want {spec.length}"
            )
        if not spec.crc_ok(data):
            return Rejected(Reason.BAD_CRC, frame_id, f"{spec.name}: CRC mismatch")
        try:
            raw = spec.raw_signals(data)
        except Exception as exc:  # cantools' decode errors are not one type
            return Rejected(Reason.DECODE_ERROR, frame_id, f"{spec.name}: {exc}")
        counter = int(raw["Counter"])
        if counters is not None:
            bad = counters.check(frame_id, counter, t if counter_t is None else counter_t)
            if bad is not None:
                return Rejected(bad, frame_id, f"{spec.name}: counter {counter}")
        values = []
        for sig, (lo, hi), k, slack in zip(
            spec.signals, spec.ranges, spec.to_si, spec.slack, strict=True
        ):
            v = float(raw[sig])
            if not math.isfinite(v):
                return Rejected(Reason.NOT_FINITE, frame_id, f"{spec.name}.{sig} = {v}")
            if not lo - slack <= v <= hi + slack:
                return Rejected(
                    Reason.OUT_OF_RANGE, frame_id, f"{spec.name}.{sig} = {v} not in [{lo}, {hi}]"
                )
            values.append(v * k)
        return _make_record(spec.role, values, counter, t)

    # ------------------------------------------------------------------ encode
    def encode(self, role: str, values: Sequence[float], counter: int) -> tuple[int, bytes]:
        """Pure builder: ``(frame_id, payload)`` for ``role`` with SI ``values``.

        Values are clamped into the DBC range: encoding can never fail at run time
        for a finite value; callers enforce the real limits before this.
        """
        spec = self.specs[role]
        signals: dict[str, float | int] = {}
        for sig, v, (lo, hi), k in zip(spec.signals, values, spec.ranges, spec.to_si, strict=True):
            phys = v / k
            if not math.isfinite(phys):
                raise ValueError(f"{spec.name}.{sig}: non-finite value {v!r}")
            signals[sig] = min(max(phys, lo), hi)
        signals["Counter"] = counter % COUNTER_MODULO
        signals["CRC"] = 0
        for name in spec.reserved:
            signals[name] = 0
        if spec.layout is not None:
            payload = spec.layout.encode(signals, spec.length)
        else:
            payload = bytearray(spec.message.encode(signals, scaling=True, strict=False))
        payload[CRC_BYTE] = crc_update(payload[:CRC_BYTE], spec.crc_seed) ^ 0xFF
        return spec.frame_id, bytes(payload)

    def frame_id(self, role: str) -> int:
        return self.specs[role].frame_id


def _bind(dbc: Path, role: str, msg: Any, override: int | None) -> FrameSpec:
    want = ROLE_SIGNALS[role]
    names = {s.name for s in msg.signals}
    for sig in (*want, "Counter", "CRC"):
        if sig not in names:
            raise ConfigError(
                f"{dbc}: {msg.name}: got signals {sorted(names)}, "
                f"expected a signal {sig!r} (frame role {role})"
            )
    crc = msg.get_signal_by_name("CRC")
    if crc.start != CRC_BYTE * 8 or crc.length != 8 or crc.byte_order != "little_endian":
        raise ConfigError(
            f"{dbc}: {msg.name}.CRC: got start bit {crc.start} length {crc.length}, "
            "expected 8 bits in byte 7 (start bit 56, little-endian)"
        )
    counter = msg.get_signal_by_name("Counter")
    if counter.length != 4:
        raise ConfigError(
            f"{dbc}: {msg.name}.Counter: got length {counter.length}, expected a 4-bit counter"
        )
    if msg.length != 8 or msg.is_extended_frame:
        raise ConfigError(
            f"{dbc}: {msg.name}: got length {msg.length}, expected a standard-ID 8-byte frame"
        )
    ranges = []
    factors = []
    slack = []
    for sig in want:
        s = msg.get_signal_by_name(sig)
        lo = s.minimum if s.minimum is not None else s.scale * _raw_min(s) + s.offset
        hi = s.maximum if s.maximum is not None else s.scale * _raw_max(s) + s.offset
        ranges.append((float(lo), float(hi)))
        slack.append(abs(float(s.scale)) / 2)
        factors.append(math.pi / 180.0 if (s.unit or "") == "deg" else 1.0)
    frame_id = msg.frame_id if override is None else override
    return FrameSpec(
        role=role,
        name=msg.name,
        frame_id=frame_id,
        length=msg.length,
        message=msg,
        signals=want,
        ranges=tuple(ranges),
        slack=tuple(slack),
        layout=_Layout.of(msg),
        reserved=tuple(s.name for s in msg.signals if s.name not in (*want, "Counter", "CRC")),
        crc_seed=crc_seed(frame_id),
        to_si=tuple(factors),
    )


def _raw_min(s: Any) -> int:
    length = int(s.length)
    return -(1 << (length - 1)) if s.is_signed else 0


def _raw_max(s: Any) -> int:
    length = int(s.length)
    return (1 << (length - 1)) - 1 if s.is_signed else (1 << length) - 1


def _make_record(role: str, v: list[float], counter: int, t: float) -> Record:
    if role in ("master_a", "master_b"):
        return MasterArmHalf(t, _FIRST_JOINT[role[-1]], tuple(v))
    if role in ("feedback_a", "feedback_b"):
        return ArmFeedbackHalf(t, _FIRST_JOINT[role[-1]], tuple(v))
    if role == "master_aux":
        return MasterAux(t, v[0], v[1] >= 0.5, v[2] >= 0.5)
    if role == "feedback_aux":
        return ArmFeedbackAux(t, v[0], int(v[1]))
    if role in ("command_a", "command_b"):
        return CommandHalf(t, _FIRST_JOINT[role[-1]], tuple(v[:3]), int(v[3]), counter)
    if role == "command_aux":
        return CommandAux(t, v[0], int(v[1]), counter)
    if role == "nav_pos_xy":
        return NavSample(t, NavKind.POSE, (0, 1), (v[0], v[1]))
    if role == "nav_pos_z":
        return NavSample(t, NavKind.POSE, (2,), (v[0],))
    if role == "nav_attitude":
        return NavSample(t, NavKind.POSE, (3, 4, 5), (v[0], v[1], v[2]))
    if role == "nav_velocity":
        return NavSample(t, NavKind.VELOCITY, (0, 1, 2), (v[0], v[1], v[2]))
    if role == "status":
        return StatusRecord(t, int(v[0]), int(v[1]), v[2], v[3], v[4], int(v[5]), counter)
    if role == "status_margin":
        return MarginRecord(t, (v[0], v[1], v[2]), (v[3], v[4], v[5]), int(v[6]), counter)
    if role == "status_inputs":
        missing = tuple(r for (r, _), bit in zip(INPUT_BITS, v, strict=True) if bit >= 0.5)
        return InputsRecord(t, missing, counter)
    raise KeyError(role)  # unreachable: roles are checked at load


class CounterCheck:
    """Alive-counter supervision per frame ID (E2E style).

    A frame whose counter equals the previous one is a repeat (a stuck sender:
    stale data); one that jumps by more than one is a skip (lost frames): both
    are rejected, and a skip resynchronises on the new value so that only one
    frame is lost.

    Only a *silence* of more than ``resync_s`` (no frame of that ID at all,
    repeats included) lets any counter through again (the sender restarted).
    The silence is timed from the last frame that reached the check, not from
    the last accepted one: a sender replaying one frame forever is rejected
    forever, and the stream goes stale after its timeout like a silent one.
    """

    def __init__(self, resync_s: Mapping[int, float]) -> None:
        self._resync_s = dict(resync_s)
        self._last: dict[int, int] = {}  # frame ID -> last counter value taken as current
        self._seen: dict[int, float] = {}  # frame ID -> time of the last frame checked

    def check(self, frame_id: int, counter: int, t: float) -> Reason | None:
        prev = self._last.get(frame_id)
        seen = self._seen.get(frame_id)
        self._seen[frame_id] = t
        if prev is None or seen is None or t - seen > self._resync_s.get(frame_id, math.inf):
            self._last[frame_id] = counter
            return None
        step = (counter - prev) % COUNTER_MODULO
        if step == 0:
            return Reason.COUNTER_REPEAT
        self._last[frame_id] = counter
        if step != 1:
            return Reason.COUNTER_SKIP
        return None

    def reset(self) -> None:
        self._last.clear()
        self._seen.clear()
