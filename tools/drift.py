"""Vehicle drifts that the benches and the fault tests feed to the daemon as navigation.

One shape, written once: a horizontal ellipse, a heave and three attitude sines
at slow, incommensurate rates, so the IK target moves on every axis every
compensation cycle. The fault tests (``tests/faults.py``) use a small one, the
real-time and pipeline benches (``tools/bench_realtime.py``,
``tools/bench_pipeline.py``) the same larger one, so their figures compare.
"""

from __future__ import annotations

import math
from dataclasses import dataclass


@dataclass(frozen=True, slots=True)
class VehicleDrift:
    """Pose ``(x, y, z, roll, pitch, yaw)`` at time ``t``: call it like a function of t."""

    #: Semi-axes along x and y, m, and angular rate, rad/s, of the horizontal
    #: ellipse (starting at the origin).
    sway_m: tuple[float, float]
    sway_radps: float
    #: Amplitude, m, and angular rate, rad/s, of the heave.
    heave_m: float
    heave_radps: float
    #: Roll, pitch and yaw amplitudes, degrees (at 0.3, 0.25 and 0.2 rad/s).
    attitude_deg: tuple[float, float, float]

    def __call__(self, t: float) -> tuple[float, ...]:
        (ax, ay), w = self.sway_m, self.sway_radps
        roll, pitch, yaw = self.attitude_deg
        return (
            ax * math.sin(w * t),
            ay * math.cos(w * t) - ay,
            self.heave_m * math.sin(self.heave_radps * t),
            math.radians(roll) * math.sin(0.3 * t),
            math.radians(pitch) * math.sin(0.25 * t),
            math.radians(yaw) * math.sin(0.2 * t),
        )


#: The benches' drift: a 20 cm circle at 5 cm/s, 5 cm of heave, a few degrees of attitude.
BENCH_DRIFT = VehicleDrift((0.2, 0.2), 0.25, 0.05, 0.2, (1.5, 0.5, 2.0))
