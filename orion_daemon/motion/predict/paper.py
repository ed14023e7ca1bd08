"""Equation 1 of the seed paper, kept as the baseline it was published as."""

from __future__ import annotations

import math

from orion_daemon.config.motion import PaperParams
from orion_daemon.core.records import NavKind, NavSample
from orion_daemon.motion.predict.base import (
    _IS_ANGLE,
    N_AXES,
    Prediction,
    PredictorStats,
    _unwrap_near,
    _usable,
)


class PaperPredictor:
    """Equation 1 of the seed paper: ``P_e = P_t + μ·V_t·Δt + λ·A_t·Δt²``.

    Literal reading (paper): ``V_t = x_{t-1} - x_t`` and ``A_t = v_{t-1} - v_t``
    are per-sample differences, previous minus current, with no time base; μ and
    λ then absorb both the sign and the sample interval, and Δt is left loose.

    Our reading (implemented): rates, current minus previous, divided by each
    axis' own sample interval, ``V = (x_k - x_{k-1}) / (t_k - t_{k-1})`` and
    ``A_raw = (V_k - V_{k-1}) / (t_k - t_{k-1})``, so that μ·V·Δt and λ·A·Δt² are
    horizon terms in metres (μ = 1, λ = ½ is the exact Taylor expansion). The
    paper's "infinite-response filter with a window width of 5" on the
    acceleration is an exponential moving average with α = 2/(5+1):
    ``A ← A + α·(A_raw − A)``. Δt is the prediction horizon measured from the
    axis' last fix to the requested time ``t``, which makes the predictor
    usable at any ``t`` (between fixes the horizon grows, the anchor stays).

    Per axis, each with its own timestamps; angles unwrapped against the
    previous fix. No outlier gating (the paper has none); a sample that is not
    newer than an axis' last one is refused as out of order. DVL samples are
    ignored (counted). Our additions, which do not change equation 1: after a
    gap longer than ``max_gap_s`` an axis restarts its differences, and Δt is
    capped at ``max_extrapolation_s``.

    ``predict()`` reports ``d P_e / dΔt = μ·V + 2·λ·A·Δt`` as velocity and
    ``2·λ·A`` as acceleration.
    """

    name = "paper"

    def __init__(self, params: PaperParams | None = None) -> None:
        self.params = params if params is not None else PaperParams()
        self.params.check()
        self._stats = PredictorStats()
        self._pos = [0.0] * N_AXES
        self._vel = [0.0] * N_AXES
        self._acc = [0.0] * N_AXES
        self._t = [-math.inf] * N_AXES
        self._n = [0] * N_AXES
        self._held: tuple[float, ...] | None = None

    def reset(self) -> None:
        self._held = None
        self._pos = [0.0] * N_AXES
        self._vel = [0.0] * N_AXES
        self._acc = [0.0] * N_AXES
        self._t = [-math.inf] * N_AXES
        self._n = [0] * N_AXES

    @property
    def stats(self) -> PredictorStats:
        return self._stats

    @property
    def ready(self) -> bool:
        return min(self._n) >= self.params.min_fixes

    @property
    def lookahead_s(self) -> float:
        return self.params.lookahead_s

    def age(self, t: float) -> float:
        return t - min(self._t)

    def hold(self, t: float | None) -> None:
        self._held = None if t is None else self.predict(t).pose

    def held(self) -> tuple[float, ...] | None:
        """Eq. 1 has no smoother: the estimate from the hold, as then."""
        return self._held

    def update(self, sample: NavSample) -> bool:
        st = self._stats
        if not _usable(sample, st):
            return False
        if sample.kind is not NavKind.POSE:
            st.ignored += 1
            return False
        t = sample.t
        if any(t <= self._t[i] for i in sample.axes):
            st.rejected_out_of_order += 1
            return False
        alpha = self.params.accel_alpha
        for i, z in zip(sample.axes, sample.values, strict=True):
            n = self._n[i]
            dt = t - self._t[i]
            if n > 0 and dt > self.params.max_gap_s:
                n = 0
                st.reinitialised += 1
            if n == 0:
                self._pos[i] = z
                self._vel[i] = 0.0
                self._acc[i] = 0.0
            else:
                if _IS_ANGLE[i]:
                    z = _unwrap_near(z, self._pos[i])
                v = (z - self._pos[i]) / dt
                if n >= 2:
                    a_raw = (v - self._vel[i]) / dt
                    a = a_raw if n == 2 else self._acc[i] + alpha * (a_raw - self._acc[i])
                    self._acc[i] = a
                self._vel[i] = v
                self._pos[i] = z
            self._t[i] = t
            self._n[i] = n + 1
        st.accepted += 1
        return True

    def predict(self, t: float) -> Prediction:
        mu = self.params.mu
        lam = self.params.lam
        cap = self.params.max_extrapolation_s
        pose = []
        vel = []
        acc = []
        for i in range(N_AXES):
            # an axis never fixed has t = -inf and zero state: h = cap predicts 0
            h = t - self._t[i]
            if h > cap:
                h = cap
            elif h < -cap:
                h = -cap
            a = self._acc[i]
            pose.append(self._pos[i] + mu * self._vel[i] * h + lam * a * h * h)
            vel.append(mu * self._vel[i] + 2.0 * lam * a * h)
            acc.append(2.0 * lam * a)
        return Prediction(t, tuple(pose), tuple(vel), tuple(acc))
