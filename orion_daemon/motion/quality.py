"""How far to trust the prediction, per vehicle axis, from its own live score.

The compensation moves the arm by the predicted vehicle motion since the
latch, ``d̂``; what it leaves is ``d − d̂ = r``, the prediction error, which
the :class:`~orion_daemon.motion.predict.scorer.ResidualScorer` measures
against every arriving fix. Scaling an axis' compensated motion by ``g``
leaves ``(1 − g)·d + g·r``; with ``r`` uncorrelated with ``d`` its mean
square is ``(1 − g)²·D² + g²·R²``, which is below ``D²`` (doing nothing)
for every ``g < 2·D²/(D² + R²)``. :class:`AxisGain` uses
``g = min(1, margin·D²/(D² + R²))`` with ``margin`` < 2: full compensation
while the prediction error is well below the motion (R² ≤ D²·(margin − 1)),
graded down towards none as it approaches it, and never past the break-even
point. ``D²`` is the variance of the accepted fixes (the motion's spread; a
drift away from the latch is counted only as far as the window sees it, on
the safe side), ``R²`` the robust mean square of the residuals, both over
the same window. The gain follows its target at no more than ``1/fade_s`` per
second, so a sudden loss of trust is a fade, never a jump.
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Sequence

from orion_daemon.core.records import ANGULAR_AXES, NavKind, NavSample

N_AXES = 6
_IS_ANGLE = tuple(i in ANGULAR_AXES for i in range(N_AXES))


def _wrap(a: float) -> float:
    return (a + math.pi) % (2.0 * math.pi) - math.pi


class SlewedGains:
    """Gains in [0, 1] that follow their targets at no more than ``1/fade_s`` per second."""

    def __init__(self, n: int, fade_s: float) -> None:
        self.fade_s = fade_s
        self._target = [1.0] * n
        self._value = [1.0] * n
        self._t: float | None = None

    def reset_gains(self) -> None:
        """Every gain and target back to 1, no slew in progress."""
        self._target = [1.0] * len(self._target)
        self._value = [1.0] * len(self._value)
        self._t = None

    def value(self, now: float) -> tuple[float, ...]:
        """The gains at ``now``: each moves towards its target at ≤ 1/fade_s per second."""
        if self._t is not None and now > self._t:
            step = (now - self._t) / self.fade_s
            for i, goal in enumerate(self._target):
                g = self._value[i]
                self._value[i] = min(goal, g + step) if goal > g else max(goal, g - step)
        self._t = now if self._t is None else max(self._t, now)
        return tuple(self._value)

    @property
    def target(self) -> tuple[float, ...]:
        return tuple(self._target)


class AxisGain(SlewedGains):
    """Per-axis trust in the prediction, in [0, 1], slewed in time."""

    def __init__(self, window_s: float, margin: float, fade_s: float) -> None:
        super().__init__(N_AXES, fade_s)
        self.window_s = window_s
        self.margin = margin
        self._fixes: list[deque[tuple[float, float]]] = [deque(maxlen=2048) for _ in range(N_AXES)]
        self._anchor: tuple[float, ...] | None = None

    def anchor(self, pose: Sequence[float]) -> None:
        """The vehicle pose from which the compensated motion counts (at a latch)."""
        self._anchor = tuple(float(x) for x in pose)

    def fix(self, sample: NavSample) -> None:
        """An accepted pose fix."""
        if sample.kind is not NavKind.POSE:
            return
        for i, z in zip(sample.axes, sample.values, strict=True):
            fixes = self._fixes[i]
            fixes.append((sample.t, z))
            # retarget reads one window back from the last fix appended; two are
            # kept, so a fix that arrives out of order (by up to a window) still
            # sees every fix of its window.
            while fixes[0][0] < sample.t - 2.0 * self.window_s:
                fixes.popleft()

    def retarget(self, residual_ms: Sequence[float]) -> None:
        """New targets from the residuals' mean squares (nan: no score yet, keep)."""
        anchor = self._anchor
        if anchor is None:
            return
        for i in range(N_AXES):
            r2 = residual_ms[i]
            fixes = self._fixes[i]
            if math.isnan(r2) or not fixes:
                continue
            start = fixes[-1][0] - self.window_s
            a = anchor[i]
            if _IS_ANGLE[i]:
                ds = [_wrap(z - a) for t, z in fixes if t > start]
            else:
                ds = [z - a for t, z in fixes if t > start]
            # The motion's own spread, not the distance from the anchor: the
            # anchor is a prediction, and a wrong one must not look like motion.
            mean = sum(ds) / len(ds)
            d2 = sum((d - mean) ** 2 for d in ds) / len(ds)
            total = d2 + r2
            self._target[i] = 1.0 if total <= 0.0 else min(1.0, self.margin * d2 / total)

    @property
    def anchor_pose(self) -> tuple[float, ...] | None:
        return self._anchor


__all__ = ["AxisGain", "SlewedGains"]
