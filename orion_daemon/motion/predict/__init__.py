"""Vehicle-motion predictors: where will the vehicle be when the command takes effect?

Pure and clock-free: every input carries its own receive timestamp
(:class:`~orion_daemon.core.records.NavSample`), every query names the time it asks
about. Nothing here reads a clock, touches CAN or awaits anything.

Two predictors share the :class:`Predictor` interface:

* :class:`PaperPredictor` (``"paper"``): equation 1 of the seed paper, kept as
  the baseline it was published as.
* :class:`KalmanPredictor` (``"kalman"``, the default): a per-axis
  constant-acceleration Kalman filter on irregular timestamps with outlier
  gating, gap re-initialisation and DVL velocity fusion, extrapolated with a
  decaying acceleration (see the class docstring for why).

:class:`ResidualScorer` scores either one live: each prediction is kept and
compared with the navigation fix that later arrives for that time.

``tools/predictor_eval.py`` replays a known trajectory through a predictor so
the tuning of the defaults can be reproduced (``evaluate(make_predictor(cfg),
circle(0.2, 0.1), 5.0, 1.0, 0.003, seed=1)``).

Modules: :mod:`~orion_daemon.motion.predict.base` (the shared types and input
screening), :mod:`~orion_daemon.motion.predict.paper`,
:mod:`~orion_daemon.motion.predict.kalman` (its axis models in
:mod:`~orion_daemon.motion.predict.kalman_axes`), :mod:`~orion_daemon.motion.predict.scorer`.

Conventions
-----------
* A pose is ``(x, y, z, roll, pitch, yaw)`` as in :mod:`orion_daemon.core.records`.
* :class:`Prediction` holds plain Python tuples of floats (no numpy): building
  and reading them costs less than converting arrays, and ``predict()`` runs on
  every control tick.
* Angles are *unwrapped*: a yaw that crosses ±π keeps growing past π instead of
  jumping by 2π, so compensation never sees a 2π step. Wrap them yourself if
  you need them in (-π, π].
* ``update()`` never raises. It returns ``True`` when the sample changed the
  estimate; every refusal is counted in :class:`PredictorStats`.
"""

from __future__ import annotations

from orion_daemon.config.motion import PredictorConfig
from orion_daemon.config.schema import Invalid
from orion_daemon.motion.predict.base import (
    N_AXES,
    Prediction,
    Predictor,
    PredictorStats,
    wrap_angle,
)
from orion_daemon.motion.predict.kalman import KalmanPredictor
from orion_daemon.motion.predict.paper import PaperPredictor
from orion_daemon.motion.predict.scorer import ResidualScorer

__all__ = [
    "N_AXES",
    "KalmanPredictor",
    "PaperPredictor",
    "Prediction",
    "Predictor",
    "PredictorStats",
    "ResidualScorer",
    "make_predictor",
    "wrap_angle",
]


def make_predictor(cfg: PredictorConfig) -> Predictor:
    """Build the configured predictor; raises :class:`Invalid` on nonsense parameters."""
    if cfg.kind == "paper":
        return PaperPredictor(cfg.paper)
    if cfg.kind == "kalman":
        return KalmanPredictor(cfg.kalman)
    raise Invalid("kind", cfg.kind, "one of 'paper', 'kalman'")
