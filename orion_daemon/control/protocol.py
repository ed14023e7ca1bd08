"""The control protocol's wire format, shared by the daemon's server and ``orionctl``.

Versioned JSON lines, one request and one reply per line
(docs/control-protocol.md). Standard library only: ``orionctl`` imports this
module and nothing else of the daemon, so it starts fast.
"""

from __future__ import annotations

import json
import math
from collections.abc import Mapping
from typing import Any

PROTOCOL_VERSION = 1
TELEMETRY_MIN_HZ = 0.1
TELEMETRY_MAX_HZ = 50.0
TELEMETRY_DEFAULT_HZ = 1.0
#: ``subscribe`` queue lengths a client may ask for, and the default.
QUEUE_MIN = 1
QUEUE_MAX = 256
QUEUE_DEFAULT = 16
#: Mode names a client may request (FAULT is latched by the daemon, left by reset).
REQUESTABLE_MODES = ("bypass", "compensated", "hold")
#: Request fields besides the envelope (v, id, cmd): name -> required.
COMMANDS: Mapping[str, Mapping[str, bool]] = {
    "hello": {},
    "status": {},
    "mode": {"mode": True},
    "param_list": {},
    "param_get": {"name": True},
    "param_set": {"name": True, "value": True},
    "reset": {},
    "relatch": {},
    "telemetry": {"rate_hz": False},
    "telemetry_stop": {},
    "subscribe": {"rate_hz": False, "queue": False},
    "unsubscribe": {},
}
ENVELOPE = frozenset({"v", "id", "cmd"})
#: Error codes that mean the request itself was rejected (counted in stats()).
REJECT_CODES = ("malformed", "too_large", "unsupported_version", "unknown_command", "bad_args")


def encode_line(obj: Mapping[str, Any]) -> bytes:
    """One protocol line. Non-finite floats become null (JSON has no NaN)."""
    try:
        text = json.dumps(obj, separators=(",", ":"), allow_nan=False, default=str)
    except ValueError:
        text = json.dumps(_finite(obj), separators=(",", ":"), allow_nan=False, default=str)
    return text.encode() + b"\n"


def _finite(x: Any) -> Any:
    if isinstance(x, float):
        return x if math.isfinite(x) else None
    if isinstance(x, Mapping):
        return {k: _finite(v) for k, v in x.items()}
    if isinstance(x, list | tuple):
        return [_finite(v) for v in x]
    return x
