"""What one output tick of the trajectory stage reports, and the names of its results.

Kept apart from :mod:`orion_daemon.motion.trajectory` (which re-exports every
name) so that the planner's module holds the planning alone.
"""

from __future__ import annotations

from dataclasses import dataclass

from orion_daemon.core.records import JointVector

#: Relative slack on velocity, acceleration and jerk limits.
RELATIVE_TOLERANCE = 1e-6

# Result names beyond ruckig's own ("Working", "Finished", "Error…").
FEED_FORWARD_DROPPED = "FeedForwardDropped"  # plan with target velocity refused; went to rest
POSITION_LIMIT_BRAKE = "PositionLimitBrake"  # no plan stayed inside the position limits
UNSYNCHRONIZED = "Unsynchronized"  # synchronised plan failed; joints planned one by one
REJECTED_TARGET = "RejectedTarget"  # NaN/inf target: braking
STOPPING = "Stopping"  # planned stop under way
STOPPED = "Stopped"  # planned stop finished: at rest
HOLD = "Hold"  # even the brake failed: state held unchanged (should not happen)


@dataclass(frozen=True, slots=True)
class TrajectoryStep:
    """One output tick.

    ``ok`` is False only when a target was unusable or ruckig reported an
    error; the output is limit-respecting either way. ``result`` names what
    produced the output (a ruckig result name or one of this module's names).
    ``clamped`` says a target position or velocity was cut to the limits.
    """

    q: JointVector
    v: JointVector
    a: JointVector
    ok: bool
    result: str
    clamped: bool
