"""Operating modes, the one transition table, and the status/fault bits."""

from __future__ import annotations

import enum
from collections.abc import Mapping


class Mode(enum.IntEnum):
    """Operating mode; the value is what the status and command frames carry."""

    BYPASS = 0  # master-arm angles straight through, position limits only
    COMPENSATED = 1  # tool held in the world against predicted vehicle motion
    HOLD = 2  # tool held still (in the world with navigation, else in joint space)
    FAULT = 3  # latched; commands hold position until an explicit reset


#: Which transitions may be requested from each mode. Guards (navigation healthy,
#: predictor ready, ...) are checked by the daemon on top of this table.
TRANSITIONS: Mapping[Mode, frozenset[Mode]] = {
    Mode.BYPASS: frozenset({Mode.COMPENSATED, Mode.HOLD, Mode.FAULT}),
    Mode.COMPENSATED: frozenset({Mode.BYPASS, Mode.HOLD, Mode.FAULT}),
    Mode.HOLD: frozenset({Mode.BYPASS, Mode.COMPENSATED, Mode.FAULT}),
    # Leaving FAULT is only possible through reset(), which lands in HOLD.
    Mode.FAULT: frozenset(),
}

INITIAL_MODE = Mode.BYPASS


def transition_refusal(current: Mode, target: Mode) -> str | None:
    """``None`` if the table allows ``current -> target``, else why not."""
    if target == current:
        return None
    if target in TRANSITIONS[current]:
        return None
    if current == Mode.FAULT:
        return "a fault is latched: reset it first"
    return f"no transition from {current.name.lower()} to {target.name.lower()}"


class Status(enum.IntFlag):
    """Fault and condition bits of the status heartbeat (16 bits on the wire)."""

    MASTER_STALE = 1 << 0
    FEEDBACK_STALE = 1 << 1
    NAV_STALE = 1 << 2
    COMP_SATURATED = 1 << 3
    LIMIT_CLAMPED = 1 << 4  # a command was clamped to a position limit since the last beat
    INPUT_REJECTED = 1 << 5  # an input frame was rejected since the last beat
    TX_ERROR = 1 << 6
    BUS_ERROR = 1 << 7
    PREDICTOR_NOT_READY = 1 << 8
    ARM_FAULT = 1 << 9  # the arm's controller reports a fault
    TRAJECTORY_ERROR = 1 << 10  # the trajectory generator failed and fell back to a stop
    FAULT_LATCHED = 1 << 11
    NO_POSITION = 1 << 12  # no master or feedback position known yet: nothing is commanded
    COMP_FADING = 1 << 13  # compensation fading in or out
    IK_NOT_CONVERGED = 1 << 14
    DEADMAN_RELEASED = 1 << 15  # a wired deadman is released (or not yet seen): holding


def status_names(bits: int) -> list[str]:
    """Names of the set bits, lowest first."""
    return [flag.name for flag in Status if flag.name and bits & flag]
