"""CAN frames (raw and decoded) and other time series into MCAP, so any run opens in Foxglove.

The project's own log format stays the candump log (canplayer, cantools and
python-can read it); MCAP is the second output where a run is to be looked at:
``orionctl record --mcap``, ``orion-replay --mcap``, ``bench_compensation.py
--mcap``. Channels are JSON with a JSON schema (Foxglove plots any field):

* ``/can/<channel>/frames``: every frame as it was (``id``, ``data`` hex,
  ``dlc``, ``rx``, extended/remote/error flags);
* ``/can/<channel>/<MESSAGE>``: the DBC-decoded signals of every frame whose
  ID the DBC knows (scaled values, choices as numbers), e.g. ``ARM_FB_A``.

Log times are the frames' own times in ns (SocketCAN: since the epoch).
Requires the ``mcap`` package (the ``viz`` extra).
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any, BinaryIO

import cantools
import cantools.database

from orion_daemon.can.logfile import RawFrame

RAW_SCHEMA: dict[str, Any] = {
    "title": "orion.CanFrame",
    "type": "object",
    "properties": {
        "id": {"type": "integer"},
        "data": {"type": "string", "description": "payload, hex"},
        "dlc": {"type": "integer"},
        "rx": {"type": "boolean", "description": "received (true) or sent by the logger"},
        "extended": {"type": "boolean"},
        "remote": {"type": "boolean"},
        "error": {"type": "boolean"},
    },
}


def _finite(x: Any) -> Any:
    if isinstance(x, float) and not math.isfinite(x):
        return None
    return x


class McapJson:
    """An MCAP file of JSON channels, each registered on first use."""

    def __init__(self, path: Path) -> None:
        from mcap.writer import Writer

        self.path = path
        self._file: BinaryIO = path.open("wb")
        self._writer = Writer(self._file)
        self._writer.start(profile="", library="orion-daemon")
        self._channels: dict[str, int] = {}
        self._schemas: dict[str, int] = {}
        self.counts: dict[str, int] = {}

    def channel(self, topic: str, schema: dict[str, Any]) -> int:
        if topic not in self._channels:
            name = str(schema.get("title", topic))
            if name not in self._schemas:
                self._schemas[name] = self._writer.register_schema(
                    name=name, encoding="jsonschema", data=json.dumps(schema).encode()
                )
            self._channels[topic] = self._writer.register_channel(
                topic=topic, message_encoding="json", schema_id=self._schemas[name]
            )
            self.counts[topic] = 0
        return self._channels[topic]

    def write(
        self, topic: str, schema: dict[str, Any], t_s: float, message: dict[str, Any]
    ) -> None:
        channel = self.channel(topic, schema)
        ns = max(0, round(t_s * 1e9))
        data = json.dumps({k: _finite(v) for k, v in message.items()}, allow_nan=False)
        self._writer.add_message(
            channel_id=channel,
            log_time=ns,
            publish_time=ns,
            data=data.encode(),
            sequence=self.counts[topic],
        )
        self.counts[topic] += 1

    def close(self) -> None:
        self._writer.finish()  # type: ignore[no-untyped-call]
        self._file.close()


class CanMcap:
    """Writes CAN frames raw and DBC-decoded into a :class:`McapJson`."""

    def __init__(self, out: McapJson, dbc: Path) -> None:
        self.out = out
        db = cantools.database.load_file(str(dbc), strict=True)
        assert isinstance(db, cantools.database.can.Database)
        self._db = db
        self._schemas: dict[int, dict[str, Any]] = {}
        self.undecodable = 0

    def _schema(self, msg: Any) -> dict[str, Any]:
        if msg.frame_id not in self._schemas:
            self._schemas[msg.frame_id] = {
                "title": f"orion.dbc.{msg.name}",
                "type": "object",
                "properties": {
                    s.name: {"type": "number", "description": s.unit or ""} for s in msg.signals
                },
            }
        return self._schemas[msg.frame_id]

    def frame(self, f: RawFrame, channel: str | None = None) -> None:
        ch = channel or f.channel or "can"
        self.out.write(
            f"/can/{ch}/frames",
            RAW_SCHEMA,
            f.t,
            {
                "id": f.frame_id,
                "data": f.data.hex(),
                "dlc": len(f.data),
                "rx": f.is_rx,
                "extended": f.is_extended_id,
                "remote": f.is_remote_frame,
                "error": f.is_error_frame,
            },
        )
        if f.is_error_frame or f.is_remote_frame:
            return
        try:
            msg = self._db.get_message_by_frame_id(f.frame_id)
        except KeyError:
            return
        try:
            signals = msg.decode(f.data, decode_choices=False, scaling=True)
        except Exception:  # a frame the DBC cannot decode (length): kept raw only
            self.undecodable += 1
            return
        assert isinstance(signals, dict)
        self.out.write(f"/can/{ch}/{msg.name}", self._schema(msg), f.t, dict(signals))


def log_to_mcap(frames: Any, dbc: Path, out: Path) -> dict[str, int]:
    """Write every :class:`RawFrame` of ``frames`` to ``out``; messages per topic."""
    writer = McapJson(out)
    try:
        can_out = CanMcap(writer, dbc)
        for f in frames:
            can_out.frame(f)
    finally:
        writer.close()
    return dict(writer.counts)
