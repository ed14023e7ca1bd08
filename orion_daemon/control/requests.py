"""Requests on the control socket: the envelope checked, arguments parsed, errors shaped.

Pure functions of one decoded request (no socket, no daemon), so the server's
dispatch and the command handlers share one reading of docs/control-protocol.md.
"""

from __future__ import annotations

import json
from typing import Any

from orion_daemon.control.protocol import (
    COMMANDS,
    ENVELOPE,
    PROTOCOL_VERSION,
    TELEMETRY_DEFAULT_HZ,
    TELEMETRY_MAX_HZ,
    TELEMETRY_MIN_HZ,
)


class RequestError(Exception):
    """A request that gets an ``ok: false`` reply."""

    def __init__(self, code: str, message: str, **extra: Any) -> None:
        super().__init__(message)
        self.code = code
        self.message = message
        self.extra = extra


def decode(line: bytes) -> dict[str, Any]:
    try:
        req = json.loads(line)
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise RequestError("malformed", f"not JSON: {exc}") from None
    if not isinstance(req, dict):
        raise RequestError("malformed", f"expected a JSON object, got {type(req).__name__}")
    return req


def validate(req: dict[str, Any]) -> str:
    """The command name, once the envelope and the command's fields check out."""
    v = req.get("v", PROTOCOL_VERSION)
    if v != PROTOCOL_VERSION or isinstance(v, bool):
        raise RequestError(
            "unsupported_version",
            f"v: got {v!r}, expected {PROTOCOL_VERSION}",
            supported=[PROTOCOL_VERSION],
        )
    if "cmd" not in req:
        raise RequestError("malformed", "missing 'cmd'")
    cmd = req["cmd"]
    if not isinstance(cmd, str):
        raise RequestError("malformed", f"cmd: got {cmd!r}, expected a string")
    if cmd not in COMMANDS:
        raise RequestError(
            "unknown_command", f"cmd: got {cmd!r}, expected one of {', '.join(COMMANDS)}"
        )
    fields = COMMANDS[cmd]
    for key in req:
        if key not in ENVELOPE and key not in fields:
            allowed = ", ".join(fields) or "none"
            raise RequestError("bad_args", f"{cmd}: unknown field {key!r} (fields: {allowed})")
    for key, required in fields.items():
        if required and key not in req:
            raise RequestError("bad_args", f"{cmd}: missing field {key!r}")
    return cmd


def error_reply(req_id: Any, code: str, message: str, **extra: Any) -> dict[str, Any]:
    return {
        "v": PROTOCOL_VERSION,
        "id": req_id,
        "ok": False,
        "error": {"code": code, "message": message, **extra},
    }


def string_arg(req: dict[str, Any], key: str) -> str:
    value = req[key]
    if not isinstance(value, str):
        raise RequestError("bad_args", f"{key}: got {value!r}, expected a string")
    return value


def rate_arg(req: dict[str, Any]) -> float:
    rate = req.get("rate_hz", TELEMETRY_DEFAULT_HZ)
    if (
        isinstance(rate, bool)
        or not isinstance(rate, int | float)
        or not TELEMETRY_MIN_HZ <= rate <= TELEMETRY_MAX_HZ
    ):
        raise RequestError(
            "bad_args",
            f"rate_hz: got {rate!r}, expected a number in "
            f"[{TELEMETRY_MIN_HZ}, {TELEMETRY_MAX_HZ}] Hz",
        )
    return float(rate)
