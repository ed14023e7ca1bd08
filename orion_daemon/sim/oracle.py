"""The oracle: a "predictor" that knows the true future vehicle pose.

The ``oracle`` controller of :mod:`orion_daemon.sim.cosim` is the shipped
compensation (same IK, output stage, limits and lookahead as ``ours``) with
its predictor replaced by :class:`TruthPredictor`, which reads the
simulator's ground-truth :class:`~orion_daemon.sim.vehicle.VehicleMotion`.
What is left of its deviation is the arm's: its limits, its output stage and
the mount-pose calibration error, none of it prediction. Comparing a row's
``ours`` with its ``oracle`` splits that row's error into prediction and arm.

It exists only in the simulator: nothing outside :mod:`orion_daemon.sim` can
know the future.
"""

from __future__ import annotations

import math
from collections.abc import Callable

from orion_daemon.core.records import NavSample
from orion_daemon.motion.predict import Prediction, PredictorStats
from orion_daemon.sim.vehicle import VehicleMotion

#: Half-step of the central difference that gives the acceleration, s.
ACCEL_STEP_S = 1e-3


class TruthPredictor:
    """A :class:`~orion_daemon.motion.predict.Predictor` answering with the true vehicle state.

    ``predict(t)`` returns the true pose, its exact rate and (central
    difference of the rate) its acceleration at scenario time
    ``to_scenario_time(t)``. Navigation samples are accepted and counted (so
    the daemon's status reads as usual) but not used. It is ready at once:
    the daemon's own navigation-freshness rules still apply.
    """

    name = "oracle"

    def __init__(
        self,
        motion: VehicleMotion,
        lookahead_s: float,
        to_scenario_time: Callable[[float], float] = lambda t: t,
    ) -> None:
        self.motion = motion
        self._lookahead = float(lookahead_s)
        self._to_scenario = to_scenario_time
        self._stats = PredictorStats()
        self._last_t = -math.inf
        self._held_t: float | None = None

    def update(self, sample: NavSample) -> bool:
        self._stats.accepted += 1
        self._last_t = max(self._last_t, sample.t)
        return True

    def predict(self, t: float) -> Prediction:
        ts = max(0.0, self._to_scenario(t))
        pose = self.motion.pose(ts)
        vel = self.motion.velocity(ts)
        lo = max(0.0, ts - ACCEL_STEP_S)
        hi = ts + ACCEL_STEP_S
        acc = (self.motion.velocity(hi) - self.motion.velocity(lo)) / (hi - lo)
        return Prediction(
            t,
            tuple(float(x) for x in pose),
            tuple(float(x) for x in vel),
            tuple(float(x) for x in acc),
        )

    def reset(self) -> None:
        self._last_t = -math.inf

    @property
    def ready(self) -> bool:
        return True

    @property
    def stats(self) -> PredictorStats:
        return self._stats

    @property
    def lookahead_s(self) -> float:
        return self._lookahead

    def age(self, t: float) -> float:
        return t - self._last_t

    def hold(self, t: float | None) -> None:
        self._held_t = t

    def held(self) -> tuple[float, ...] | None:
        return None if self._held_t is None else self.predict(self._held_t).pose  # the truth
