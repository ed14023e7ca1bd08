"""A frame's DBC signals as they are on the wire, for viewers (``orion-viz --can``).

Unlike :meth:`~orion_daemon.can.codec.Codec.decode`, which checks a frame
before the daemon acts on it, this only shows it: no range or counter check,
a broken CRC flagged rather than rejected, every signal (counter and CRC
included) by its DBC name in DBC units.
"""

from __future__ import annotations

from dataclasses import dataclass

from orion_daemon.can.codec import Codec


@dataclass(frozen=True, slots=True)
class FrameSignals:
    """One frame's signals by DBC name, in DBC units."""

    name: str
    role: str
    values: dict[str, float]
    crc_ok: bool


def frame_signals(codec: Codec, frame_id: int, data: bytes | bytearray) -> FrameSignals | None:
    """The signals of a frame the codec binds; ``None`` for any other ID.

    A payload cantools cannot decode (e.g. too short) gives no signals and
    ``crc_ok`` False.
    """
    spec = codec.by_id.get(frame_id)
    if spec is None:
        return None
    crc_ok = len(data) == spec.length and spec.crc_ok(data)
    try:
        raw = spec.raw_signals(data)
    except Exception:  # cantools' decode errors are not one type
        return FrameSignals(spec.name, spec.role, {}, False)
    return FrameSignals(spec.name, spec.role, {k: float(v) for k, v in raw.items()}, crc_ok)
