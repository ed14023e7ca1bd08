"""Read an MCAP recording back: every message decoded (protobuf and JSON channels).

For tests and tools that check what a recording holds; Foxglove itself opens
the same files. Protobuf messages are decoded from the schema stored in the
file (``mcap-protobuf-support``), JSON ones with ``json``.
"""

from __future__ import annotations

import json
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from mcap.decoder import DecoderFactory as _Base
from mcap.reader import make_reader
from mcap.records import Schema


class JsonDecoderFactory(_Base):
    """Decodes channels whose message encoding is ``json``."""

    def decoder_for(
        self, message_encoding: str, schema: Schema | None
    ) -> Callable[[bytes], Any] | None:
        if message_encoding != "json":
            return None
        return json.loads


@dataclass(frozen=True, slots=True)
class Decoded:
    topic: str
    schema: str | None
    encoding: str
    log_time: int
    message: Any


def read_mcap(path: Path, *, log_time_order: bool = True) -> Iterator[Decoded]:
    """Every message of ``path`` decoded, in log-time order (else in file order)."""
    from mcap_protobuf.decoder import DecoderFactory as ProtobufDecoderFactory

    with path.open("rb") as f:
        reader = make_reader(f, decoder_factories=[ProtobufDecoderFactory(), JsonDecoderFactory()])
        messages = reader.iter_decoded_messages(log_time_order=log_time_order)
        for schema, channel, msg, decoded in messages:
            yield Decoded(
                channel.topic,
                schema.name if schema is not None else None,
                channel.message_encoding,
                msg.log_time,
                decoded,
            )
