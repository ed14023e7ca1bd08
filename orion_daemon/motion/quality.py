"""How far to trust the prediction, per vehicle axis, from its own live score.

The compensation moves the arm by the predicted vehicle motion since the
latch, ``û = p − a`` (p the prediction, a the vehicle pose at the latch);
the motion itself is ``u = z − a``, z the pose a navigation fix later
reports. Scaling an axis' compensated motion by ``g`` leaves the tool
``u − g·û`` from where the latch put it, of mean square
``E[u²] − 2g·E[u·û] + g²·E[û²]``: least at ``k* = E[u·û] / E[û²]``, and
back to ``E[u²]`` (doing nothing) at ``2k*``. The
:class:`~orion_daemon.motion.predict.scorer.ResidualScorer` estimates ``k*``
over its window from every fix and the prediction it had for that time
(:meth:`~orion_daemon.motion.predict.scorer.ResidualScorer.regression`), and
:class:`AxisGain` targets ``min(1, k* + se, margin·k*)`` (``se`` the
estimate's standard error, ``margin`` < 2): full compensation while the
prediction follows the motion, graded down as it stops doing so, 0 for a
prediction that moves against it, never past the break-even point (by the
estimate). The
standard error gives a gain that cannot be told from 1 the benefit of the
doubt: without it, the cap at 1 turns every estimate's scatter below 1 into
lost compensation on a good prediction (``min(1, k*)`` alone lost up to 4 %
on the public Table I rows: paper_r10_10_10_s10, mock-up, 3.44 → 3.58 cm
summed, ``tools/bench_compensation.py``). The sensor's noise is in ``z`` alone,
not in a prediction made before it, so ``k*`` does not grow or shrink with
the sensor's noise; an overshooting prediction (``û = 1.5·u``) gets
``1/1.5``, which a ratio of residual to motion that takes the two as
independent cannot tell from noise (case23 of ``tools/bench_robustness.py``,
x: 7.04 → 6.43 cm RMS against 5.83 uncompensated). An estimate waits until
its axis' fixes span half the window.

The gain follows its target at no more than ``1/fade_s`` per second, so a
sudden loss of trust is a fade, never a jump.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

N_AXES = 6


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

    def __init__(self, margin: float, fade_s: float) -> None:
        super().__init__(N_AXES, fade_s)
        self.margin = margin
        self._anchor: tuple[float, ...] | None = None

    def anchor(self, pose: Sequence[float]) -> None:
        """The vehicle pose from which the compensated motion counts (at a latch)."""
        self._anchor = tuple(float(x) for x in pose)

    def retarget(self, k_star: Sequence[tuple[float, float]]) -> None:
        """New targets ``min(1, k* + se, margin·k*)`` from each axis' least-squares
        gain and its standard error
        (:meth:`~orion_daemon.motion.predict.scorer.ResidualScorer.regression`;
        nan: no estimate yet, keep); a negative ``k*`` targets 0."""
        if self._anchor is None:
            return
        for i, (k, se) in enumerate(k_star):
            if not math.isnan(k):
                self._target[i] = max(0.0, min(1.0, k + se, self.margin * k))

    @property
    def anchor_pose(self) -> tuple[float, ...] | None:
        return self._anchor


__all__ = ["AxisGain", "SlewedGains"]
