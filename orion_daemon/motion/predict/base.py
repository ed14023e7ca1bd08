"""Types every vehicle-motion predictor shares: the prediction, its counters, the
interface, and the screening of navigation samples both predictors make first."""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Protocol

from orion_daemon.core.records import ANGULAR_AXES, NavKind, NavSample

N_AXES = 6
_TWO_PI = 2.0 * math.pi
_IS_ANGLE = tuple(i in ANGULAR_AXES for i in range(N_AXES))


def wrap_angle(a: float) -> float:
    """``a`` wrapped into [-π, π)."""
    return (a + math.pi) % _TWO_PI - math.pi


@dataclass(frozen=True, slots=True)
class Prediction:
    """Predicted vehicle state at time ``t`` (pose, its rate and acceleration).

    All three are 6-tuples of floats in pose-axis order: m, m/s, m/s² for the
    translational axes, rad, rad/s, rad/s² (unwrapped) for the angular ones.
    """

    t: float
    pose: tuple[float, ...]
    velocity: tuple[float, ...]
    accel: tuple[float, ...]


@dataclass(slots=True)
class PredictorStats:
    """Counters of what ``update()`` did with each sample; cumulative across reset()."""

    accepted: int = 0
    rejected_outlier: int = 0
    rejected_out_of_order: int = 0
    rejected_nonfinite: int = 0
    rejected_malformed: int = 0  # bad axis indices, length mismatch, duplicate axes
    ignored: int = 0  # well-formed but unusable (e.g. DVL for the paper predictor)
    reinitialised: int = 0  # axis restarts after a long gap or a run of outliers

    @property
    def rejected(self) -> int:
        return (
            self.rejected_outlier
            + self.rejected_out_of_order
            + self.rejected_nonfinite
            + self.rejected_malformed
        )


class Predictor(Protocol):
    """What the control loop needs from a vehicle-motion predictor."""

    name: str

    def update(self, sample: NavSample) -> bool:
        """Feed one navigation sample; ``False`` (and counted) if refused. Never raises."""
        ...

    def predict(self, t: float) -> Prediction:
        """Full 6-DOF state extrapolated to ``t`` (usually ``now + lookahead_s``)."""
        ...

    def hold(self, t: float | None) -> None:
        """Refine the estimate of the pose at instant ``t`` (the present: at or after
        the last fix) with the fixes that follow; None: stop."""
        ...

    def held(self) -> tuple[float, ...] | None:
        """The best estimate of the pose at the held instant (None: nothing held)."""
        ...

    def reset(self) -> None:
        """Forget the motion estimate (counters are kept)."""
        ...

    @property
    def ready(self) -> bool:
        """Every axis has had enough fixes to predict."""
        ...

    @property
    def stats(self) -> PredictorStats: ...

    @property
    def lookahead_s(self) -> float:
        """Configured latency + horizon: predict for ``now + lookahead_s``."""
        ...

    def age(self, t: float) -> float:
        """Seconds from the oldest axis' last accepted fix to ``t`` (inf before any)."""
        ...


# --------------------------------------------------------------------------- input checks


def _malformed(sample: NavSample) -> bool:
    axes = sample.axes
    if len(axes) == 0 or len(axes) != len(sample.values) or len(set(axes)) != len(axes):
        return True
    limit = 3 if sample.kind is NavKind.VELOCITY else N_AXES
    return any(not (isinstance(a, int) and 0 <= a < limit) for a in axes)


def _finite(sample: NavSample) -> bool:
    isfinite = math.isfinite
    return isfinite(sample.t) and all(isfinite(v) for v in sample.values)


def _usable(sample: NavSample, stats: PredictorStats) -> bool:
    """The checks every predictor makes first; a refused sample is counted by reason."""
    if _malformed(sample):
        stats.rejected_malformed += 1
        return False
    if not _finite(sample):
        stats.rejected_nonfinite += 1
        return False
    return True


def _unwrap_near(z: float, reference: float) -> float:
    """The angle equal to ``z`` modulo 2π that is closest to ``reference``."""
    return reference + wrap_angle(z - reference)
