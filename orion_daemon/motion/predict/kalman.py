"""Per-axis Kalman filter on irregular timestamps, gated, with DVL fusion (the default
predictor; see :class:`KalmanPredictor`)."""

from __future__ import annotations

import math
from collections.abc import Sequence

import pinocchio as pin

from orion_daemon.config.motion import KalmanParams
from orion_daemon.core.records import ANGULAR_AXES, NavKind, NavSample
from orion_daemon.motion.predict.base import (
    _IS_ANGLE,
    N_AXES,
    Prediction,
    PredictorStats,
    _unwrap_near,
    _usable,
)

#: Fixes an axis takes before its innovations estimate the fix noise (its
#: start-up transient is not noise).
NOISE_MATCH_AFTER = 4


def _series_cs(x: float) -> tuple[float, float, float, float]:
    """``cos√x``, ``sin√x/√x`` and their derivatives in ``x``, valid for any sign of ``x``."""
    if abs(x) < 1e-2:  # series: the closed forms below lose precision near x = 0
        c = 1.0 - x / 2.0 + x * x / 24.0 - x * x * x / 720.0
        s = 1.0 - x / 6.0 + x * x / 120.0 - x * x * x / 5040.0
        dc = -0.5 + x / 12.0 - x * x / 240.0
        ds = -1.0 / 6.0 + x / 60.0 - x * x / 1680.0
        return c, s, dc, ds
    if x > 0.0:
        r = math.sqrt(x)
        c = math.cos(r)
        s = math.sin(r) / r
    else:
        r = math.sqrt(-x)
        c = math.cosh(r)
        s = math.sinh(r) / r
    return c, s, -0.5 * s, (c - s) / (2.0 * x)


class _AxisFilter:
    """One axis: state vector, full covariance, its own filter time and fix count."""

    __slots__ = ("P", "n", "nis", "qscale", "rejects", "t", "x")

    def __init__(self, dim: int) -> None:
        self.n = 0  # accepted position fixes since (re)start; 0 = uninitialised
        self.t = -math.inf
        self.x = [0.0] * dim
        self.P = [[0.0] * dim for _ in range(dim)]
        self.rejects = 0
        self.nis = 1.0  # running mean of the normalised innovation squared
        self.qscale = 1.0  # process-noise inflation it drives

    def adapt(self, nis: float, alpha: float, floor: float, limit: float) -> None:
        """Move the process-noise scale so that the NIS averages 1 (its log integrates NIS − 1).

        An integrator, not a proportional scale: the scale settles wherever the
        innovations match the model, whatever factor that takes, in either
        direction (``KalmanParams.adapt_alpha``).
        """
        self.nis += alpha * (nis - self.nis)
        self.qscale = min(max(self.qscale * math.exp(alpha * (nis - 1.0)), floor), limit)

    def propagated(self, dt: float) -> tuple[list[float], list[list[float]]]:
        """State and covariance ``dt`` after the filter time (not stored)."""
        raise NotImplementedError

    def extrapolate(self, h: float) -> tuple[float, float, float]:
        """Position, rate and acceleration ``h`` seconds after the filter time."""
        raise NotImplementedError

    def start(self, t: float, z: float, prior: Sequence[float]) -> None:
        """(Re)start at a position fix ``z``; ``prior`` holds the diagonal covariance."""
        raise NotImplementedError

    def shift(self, z: float, var_z: float) -> None:
        """Move the position estimate to ``z`` keeping the motion (after a jump)."""
        raise NotImplementedError

    def commit(self, t: float, x: list[float], P: list[list[float]], fix: bool) -> None:
        self.t = t
        self.x = x
        self.P = P
        if fix:
            # Only an accepted position fix ends a run of refused ones: a DVL
            # update in between says nothing about whether the position jumped.
            self.rejects = 0
            self.n += 1


def _innovation(
    x: list[float], P: list[list[float]], row: int, z: float, var_z: float
) -> tuple[float, float]:
    """Innovation and its variance for a measurement of state ``row`` (0 = p, 1 = v)."""
    return z - x[row], P[row][row] + var_z


def _correct(
    x: list[float], P: list[list[float]], row: int, y: float, s: float
) -> tuple[list[float], list[list[float]]]:
    """Kalman update with a scalar measurement of state ``row``: H = e_row."""
    c = P[row]  # = (P·Hᵀ)ᵀ, P symmetric
    k = [ci / s for ci in c]
    x2 = [xi + ki * y for xi, ki in zip(x, k, strict=True)]
    P2 = [
        [pij - ki * cj for pij, cj in zip(Pi, c, strict=True)] for Pi, ki in zip(P, k, strict=True)
    ]
    return x2, P2


class _CAAxis(_AxisFilter):
    """White-jerk constant-acceleration model, state (p, v, a)."""

    __slots__ = ("q", "tau")

    def __init__(self, q: float, tau: float) -> None:
        super().__init__(3)
        self.q = q
        self.tau = tau

    def propagated(self, dt: float) -> tuple[list[float], list[list[float]]]:
        p, v, a = self.x
        h = 0.5 * dt * dt
        (p00, p01, p02), (_, p11, p12), (_, _, p22) = self.P
        # F·P·Fᵀ + Q with F = [[1, dt, dt²/2], [0, 1, dt], [0, 0, 1]], white-jerk Q
        r00 = p00 + dt * p01 + h * p02
        r01 = p01 + dt * p11 + h * p12
        r02 = p02 + dt * p12 + h * p22
        r11 = p11 + dt * p12
        r12 = p12 + dt * p22
        q = self.q * self.qscale
        d2 = dt * dt
        d3 = d2 * dt
        n00 = r00 + dt * r01 + h * r02 + q * d3 * d2 / 20.0
        n01 = r01 + dt * r02 + q * d2 * d2 / 8.0
        n02 = r02 + q * d3 / 6.0
        n11 = r11 + dt * r12 + q * d3 / 3.0
        n12 = r12 + q * d2 / 2.0
        n22 = p22 + q * dt
        return [p + dt * v + h * a, v + dt * a, a], [
            [n00, n01, n02],
            [n01, n11, n12],
            [n02, n12, n22],
        ]

    def extrapolate(self, h: float) -> tuple[float, float, float]:
        p, v, a = self.x
        tau = self.tau
        e = math.exp(-h / tau)
        return p + v * h + a * tau * (tau * (e - 1.0) + h), v + a * tau * (1.0 - e), a * e

    def start(self, t: float, z: float, prior: Sequence[float]) -> None:
        self.t = t
        self.x = [z, 0.0, 0.0]
        self.P = [[prior[i] if i == j else 0.0 for j in range(3)] for i in range(3)]
        self.n = 1
        self.rejects = 0

    def shift(self, z: float, var_z: float) -> None:
        self.x[0] = z
        row = self.P[0]
        for i in range(3):
            row[i] = self.P[i][0] = 0.0
        row[0] = var_z


class _HarmonicAxis(_AxisFilter):
    """Oscillation about a drifting centre with an estimated frequency.

    State ``(p, v, c, w)``: ``p'' = -w·(p - c)`` plus white acceleration, where
    ``c`` is the centre (random walk) and ``w = ω²`` (random walk, kept within
    ``[W_MIN, w_max]``). ``w → 0`` is constant velocity; a small negative ``w``
    is allowed so that its estimate is not biased upwards by a clamp at 0.
    """

    __slots__ = ("q_accel", "q_centre", "q_w", "w_init", "w_max")

    W_MIN = -0.05  # (rad/s)²: over 1 s, cosh√0.05 − 1 ≈ 2.5 %, a mild divergence

    def __init__(
        self, q_accel: float, q_centre: float, q_w: float, w_max: float, w_init: float
    ) -> None:
        super().__init__(4)
        self.w_init = w_init
        self.q_accel = q_accel
        self.q_centre = q_centre
        self.q_w = q_w
        self.w_max = w_max

    def propagated(self, dt: float) -> tuple[list[float], list[list[float]]]:
        p, v, c, w = self.x
        d = p - c
        d2 = dt * dt
        cs, sn, dcs, dsn = _series_cs(w * d2)
        S = sn * dt  # sin(ω dt)/ω
        W = w * S  # ω sin(ω dt)
        # derivatives in w (chain rule through x = w·dt²)
        dC = dcs * d2
        dS = dsn * d2 * dt
        dW = S + w * dS
        # Jacobian rows 0 and 1 (rows 2 and 3 are the identity)
        f00, f01, f02, f03 = cs, S, 1.0 - cs, d * dC + v * dS
        f10, f11, f12, f13 = -W, cs, W, -d * dW + v * dC
        P0, P1, P2, P3 = self.P
        a0 = [f00 * P0[j] + f01 * P1[j] + f02 * P2[j] + f03 * P3[j] for j in range(4)]
        a1 = [f10 * P0[j] + f11 * P1[j] + f12 * P2[j] + f13 * P3[j] for j in range(4)]
        qa = self.q_accel * self.qscale
        n00 = a0[0] * f00 + a0[1] * f01 + a0[2] * f02 + a0[3] * f03 + qa * d2 * dt / 3.0
        n01 = a0[0] * f10 + a0[1] * f11 + a0[2] * f12 + a0[3] * f13 + qa * d2 / 2.0
        n11 = a1[0] * f10 + a1[1] * f11 + a1[2] * f12 + a1[3] * f13 + qa * dt
        n22 = P2[2] + self.q_centre * dt
        n33 = P3[3] + self.q_w * dt
        return [c + d * cs + v * S, -d * W + v * cs, c, w], [
            [n00, n01, a0[2], a0[3]],
            [n01, n11, a1[2], a1[3]],
            [a0[2], a1[2], n22, P2[3]],
            [a0[3], a1[3], P2[3], n33],
        ]

    def extrapolate(self, h: float) -> tuple[float, float, float]:
        p, v, c, w = self.x
        d = p - c
        x = w * h * h
        if abs(x) < 1e-2:
            cs = 1.0 - x / 2.0 + x * x / 24.0
            S = h * (1.0 - x / 6.0 + x * x / 120.0)
        elif x > 0.0:
            r = math.sqrt(w)
            cs = math.cos(r * h)
            S = math.sin(r * h) / r
        else:
            r = math.sqrt(-w)
            cs = math.cosh(r * h)
            S = math.sinh(r * h) / r
        dh = d * cs + v * S
        return c + dh, v * cs - d * w * S, -w * dh

    def start(self, t: float, z: float, prior: Sequence[float]) -> None:
        self.t = t
        w = min(max(self.x[3], self.W_MIN), self.w_max) if self.n > 0 else self.w_init
        self.x = [z, 0.0, z, w]
        self.P = [[prior[i] if i == j else 0.0 for j in range(4)] for i in range(4)]
        self.n = 1
        self.rejects = 0

    def shift(self, z: float, var_z: float) -> None:
        jump = z - self.x[0]
        self.x[0] = z
        self.x[2] += jump
        for i in range(4):
            self.P[0][i] = self.P[i][0] = 0.0
        self.P[0][0] = var_z

    def clamp(self) -> None:
        self.x[3] = min(max(self.x[3], self.W_MIN), self.w_max)


class KalmanPredictor:
    """Per-axis Kalman filter on irregular timestamps, gated, with DVL fusion.

    Two motion models (``KalmanParams.model``), both per axis:

    * ``"harmonic"`` (default): the axis oscillates about a drifting centre
      ``c`` with an estimated squared frequency ``w = ω²`` (state
      ``p, v, c, w``; extended Kalman filter), driven by white acceleration.
      ``w → 0`` is constant-velocity motion, so a transit is handled too.
    * ``"ca"``: white-jerk constant acceleration (state ``p, v, a``), whose
      extrapolated acceleration decays with time constant ``accel_decay_s``:
      ``p(t+h) = p + v·h + a·τ²·(e^{-h/τ} − 1 + h/τ)``.

    Why harmonic by default: vehicle motion on station is motion about a point
    (the paper's sinusoids, periods of 6–25 s). Over a ~1 s horizon a
    polynomial model (CA) is wrong at every reversal whatever its tuning,
    since at 5 Hz with mm noise it cannot estimate the jerk that would tell it
    the acceleration is about to turn; decaying the acceleration helps it a
    little (τ ≈ 0.6 s beat pure CA by ~10 %) but a fixed polynomial can only
    fit one frequency, which is also why the paper's μ/λ had to be tuned. The
    harmonic model learns the frequency from the data. On the paper's
    scenarios (20 cm radius, 5/10/20 cm/s, 5 Hz, 3 mm noise, 1 s horizon) it
    predicts to 1.0/1.2/0.8 cm RMS, where the paper's predictor with μ/λ tuned
    for each scenario reaches 1.4/3.4/4.5 cm and the CA model 2.5/2.8/7.6 cm;
    :func:`evaluate` reproduces the comparison. Its prediction is also bounded
    by the present amplitude of motion, where CA's ``a·h²`` is not. Known
    limit: a strong second, faster component (e.g. 5 cm at 1.7 rad/s on top
    of the 20 cm circle) is not one oscillation; there it is no better than
    the others (~7 cm, paper ~6 cm) — what is unpredictable at 1 s stays so.

    Process noise scales with each sample's own interval, so irregular rates
    and missed fixes need nothing special. Its scale is also adapted per axis
    so that the normalised innovation squared averages 1 (``adapt_alpha``:
    the scale's log integrates NIS − 1): the configured noise is only where
    it starts. Rough, several-period motion the model does not capture
    raises it until the filter keeps up; smooth motion lowers it. Why an
    integrator: a scale proportional to the NIS mean (the previous design)
    settles where the inflation has brought the NIS down, short of what the
    motion needs; on two seeded cases of ``tools/bench_robustness.py --quick``
    (4.6-9.5 s periods, ±3° roll) the tool's RMS deviation went from 12.1 and
    10.5 cm (uncompensated 13.4 and 11.5) to 6.6 and 5.1 cm; on the public
    scenarios the change is within ±0.06 cm per axis except 20/20/0 cm at
    10 cm/s (x 8.36 to 8.62 cm), where the arm's speed limits it. Pose fixes measure ``p``; DVL
    samples measure ``v`` of the translational axes after rotation from the
    vehicle frame into the world with the attitude estimate at the sample's
    time (isotropic DVL noise stays isotropic under rotation, so the per-axis
    updates are exact; a DVL sample must carry all three axes, a partial one
    is ignored and counted; a never-fixed attitude axis counts as 0).

    Robustness: the normalised innovation ``y²/S`` of every measured axis is
    gated against ``gate_chi2``; if any axis fails, the whole sample is refused
    (a corrupt frame is rarely corrupt in one field only). After
    ``max_consecutive_outliers`` refusals in a row an axis accepts the next
    fix and moves its position there, keeping its motion (a real jump, e.g. a
    navigation re-lock, must not lock the filter out forever). A sample older
    than an axis' filter time is refused as out of order. An axis whose last
    fix is older than ``max_gap_s`` restarts from the new fix at rest (and
    needs ``min_fixes`` again before :attr:`ready`). Angles are filtered
    unwrapped: each attitude fix is unwrapped against the prediction, so yaw
    crossing ±π is a small innovation.
    """

    name = "kalman"

    def __init__(self, params: KalmanParams | None = None) -> None:
        self.params = params if params is not None else KalmanParams()
        self.params.check()
        self._stats = PredictorStats()
        p = self.params
        self._var_z = tuple(
            (p.sigma_angle_rad if _IS_ANGLE[i] else p.sigma_position_m) ** 2 for i in range(N_AXES)
        )
        # Live estimate of each axis' fix variance (a property of the sensor:
        # kept across axis restarts, not across reset()).
        self._var_live = list(self._var_z)
        self._var_bounds = tuple((v, v * p.noise_range**2) for v in self._var_z)
        self._last_y = [math.nan] * N_AXES  # previous innovation per axis (noise matching)
        self._var_dvl = p.sigma_velocity_mps**2
        self._prior = tuple(self._make_prior(i) for i in range(N_AXES))
        self._harmonic = p.model == "harmonic"
        self._axes = self._make_axes()

    def _make_prior(self, i: int) -> tuple[float, ...]:
        p = self.params
        base = (self._var_z[i], p.init_sigma_velocity**2)
        if p.model == "ca":
            return (*base, p.init_sigma_accel**2)
        return (*base, p.init_sigma_centre**2, p.init_sigma_omega2**2)

    def _make_axes(self) -> list[_AxisFilter]:
        p = self.params
        axes: list[_AxisFilter] = []
        for i in range(N_AXES):
            angle = _IS_ANGLE[i]
            if p.model == "ca":
                q = p.q_rotation if angle else p.q_translation
                axes.append(_CAAxis(q, p.accel_decay_s))
            else:
                qa = p.q_accel_rotation if angle else p.q_accel_translation
                qc = p.q_centre_rotation if angle else p.q_centre_translation
                axes.append(
                    _HarmonicAxis(qa, qc, p.q_omega2, p.max_omega_radps**2, p.init_omega_radps**2)
                )
        return axes

    def reset(self) -> None:
        self._axes = self._make_axes()
        self._var_live = list(self._var_z)
        self._last_y = [math.nan] * N_AXES

    def _match_noise(self, i: int, y: float, s: float, p00: float) -> float:
        """Covariance matching of axis ``i``'s fix variance from consecutive innovations.

        For white innovations ``E[(y_k − y_{k−1})²]/2 = E[y²] = P⁻ + R``. The
        difference is used rather than ``y²`` itself because model error (motion
        the filter does not capture) shows as slowly varying, correlated
        innovations that cancel in the difference, while fix noise does not:
        with ``y²`` a lagging filter reads its own lag as noise, believes the
        fixes less and lags more (20 mm fixes, 10 cm circle at 5 cm/s, 5 Hz,
        0.15 s ahead: ``y²`` 4.0 cm RMS, differences 1.5 cm, none 8.2 cm;
        ``evaluate()``). Clipped at ``noise_clip_chi2``·S so an outlier barely
        moves the estimate.
        """
        p = self.params
        var = self._var_live[i]
        prev = self._last_y[i]
        self._last_y[i] = y
        if math.isnan(prev) or self._axes[i].n < NOISE_MATCH_AFTER:
            # Not converged yet: the state's own uncertainty dominates the
            # innovation, which then says little about the fixes.
            return var
        d2 = min(0.5 * (y - prev) ** 2, p.noise_clip_chi2 * s)
        lo, hi = self._var_bounds[i]
        var = min(max(var + p.noise_alpha * (max(d2 - p00, 0.0) - var), lo), hi)
        self._var_live[i] = var
        return var

    @property
    def stats(self) -> PredictorStats:
        return self._stats

    @property
    def ready(self) -> bool:
        need = self.params.min_fixes
        return all(ax.n >= need for ax in self._axes)

    @property
    def lookahead_s(self) -> float:
        return self.params.lookahead_s

    def age(self, t: float) -> float:
        return t - min(ax.t for ax in self._axes)

    # ----------------------------------------------------------------- update

    def update(self, sample: NavSample) -> bool:
        if not _usable(sample, self._stats):
            return False
        if sample.kind is NavKind.VELOCITY:
            return self._update_velocity(sample)
        return self._update_pose(sample)

    def _update_pose(self, sample: NavSample) -> bool:
        st = self._stats
        p = self.params
        t = sample.t
        axes = self._axes
        if any(t < axes[i].t for i in sample.axes):
            st.rejected_out_of_order += 1
            return False
        # First pass: propagate and gate every axis; nothing is stored until all pass.
        Plan = tuple[int, float, list[float], list[list[float]], float, float, bool]
        plans: list[Plan] = []
        outlier = False
        for i, z in zip(sample.axes, sample.values, strict=True):
            ax = axes[i]
            if ax.n == 0 or t - ax.t > p.max_gap_s:
                plans.append((i, z, [], [], 0.0, 0.0, False))
                continue
            x, P = ax.propagated(t - ax.t)
            if _IS_ANGLE[i]:
                z = _unwrap_near(z, x[0])
            var = self._var_live[i]
            y, s = _innovation(x, P, 0, z, var)
            nis = y * y / s
            gated = nis > p.gate_chi2
            if p.noise_alpha > 0.0:
                var = self._match_noise(i, y, s, P[0][0])
            if p.adapt_alpha > 0.0:
                ax.adapt(min(nis, p.adapt_clip), p.adapt_alpha, p.adapt_floor, p.adapt_limit)
            if not gated and p.huber_k > 0.0 and nis > p.huber_k * p.huber_k:
                # Huber: believe a large innovation less, in proportion to its size
                s = P[0][0] + var * math.sqrt(nis) / p.huber_k
            if gated and ax.rejects < p.max_consecutive_outliers:
                outlier = True
            plans.append((i, z, x, P, y, s, gated))
        if outlier:
            for i, _, _, _, _, _, gated in plans:
                if gated:
                    axes[i].rejects += 1
            st.rejected_outlier += 1
            return False
        for i, z, x, P, y, s, gated in plans:
            ax = axes[i]
            if not x:
                if ax.n > 0:
                    st.reinitialised += 1
                    if _IS_ANGLE[i]:
                        z = _unwrap_near(z, ax.x[0])
                ax.start(t, z, (self._var_live[i], *self._prior[i][1:]))
                self._last_y[i] = math.nan
                continue
            if gated:
                # a run of outliers long enough to be believed: the position jumped
                st.reinitialised += 1
                ax.x, ax.P = x, P
                ax.shift(z, self._var_live[i])
                ax.commit(t, ax.x, ax.P, fix=True)
            else:
                x, P = _correct(x, P, 0, y, s)
                ax.commit(t, x, P, fix=True)
            if isinstance(ax, _HarmonicAxis):
                ax.clamp()
        st.accepted += 1
        return True

    def _update_velocity(self, sample: NavSample) -> bool:
        st = self._stats
        p = self.params
        t = sample.t
        if len(sample.axes) != 3:
            st.ignored += 1
            return False
        axes = self._axes
        if any(t < axes[i].t for i in range(3)):
            st.rejected_out_of_order += 1
            return False
        body = [0.0, 0.0, 0.0]
        for i, value in zip(sample.axes, sample.values, strict=True):
            body[i] = value
        rpy = [
            axes[i].extrapolate(t - axes[i].t)[0] if axes[i].n > 0 else 0.0 for i in ANGULAR_AXES
        ]
        rot = pin.rpy.rpyToMatrix(rpy[0], rpy[1], rpy[2]).tolist()
        world = [r[0] * body[0] + r[1] * body[1] + r[2] * body[2] for r in rot]
        plans: list[tuple[_AxisFilter, list[float], list[list[float]], float, float]] = []
        for i in range(3):
            ax = axes[i]
            if ax.n == 0 or t - ax.t > p.max_gap_s:
                continue  # a velocity alone cannot start or restart an axis' position
            x, P = ax.propagated(t - ax.t)
            y, s = _innovation(x, P, 1, world[i], self._var_dvl)
            if y * y > p.gate_chi2 * s:
                st.rejected_outlier += 1
                return False
            plans.append((ax, x, P, y, s))
        if not plans:
            st.ignored += 1
            return False
        for ax, x, P, y, s in plans:
            x, P = _correct(x, P, 1, y, s)
            ax.commit(t, x, P, fix=False)  # readiness counts position fixes only
            if isinstance(ax, _HarmonicAxis):
                ax.clamp()
        st.accepted += 1
        return True

    # ----------------------------------------------------------------- predict

    def predict(self, t: float) -> Prediction:
        cap = self.params.max_extrapolation_s
        if not self._harmonic:
            # an axis never fixed has t = -inf and zero state: h = cap predicts 0
            states = [ax.extrapolate(min(max(t - ax.t, -cap), cap)) for ax in self._axes]
            pose, vel, acc = zip(*states, strict=True)
            return Prediction(t, pose, vel, acc)
        # _HarmonicAxis.extrapolate inlined: this runs on every control tick
        cos, sin, cosh, sinh, sqrt = math.cos, math.sin, math.cosh, math.sinh, math.sqrt
        pose_l = []
        vel_l = []
        acc_l = []
        for ax in self._axes:
            h = t - ax.t
            if h > cap:
                h = cap
            elif h < -cap:
                h = -cap
            p, v, c, w = ax.x
            d = p - c
            x = w * h * h
            if -1e-2 < x < 1e-2:
                cs = 1.0 - x / 2.0 + x * x / 24.0
                S = h * (1.0 - x / 6.0 + x * x / 120.0)
            elif x > 0.0:
                r = sqrt(w)
                cs = cos(r * h)
                S = sin(r * h) / r
            else:
                r = sqrt(-w)
                cs = cosh(r * h)
                S = sinh(r * h) / r
            dh = d * cs + v * S
            pose_l.append(c + dh)
            vel_l.append(v * cs - d * w * S)
            acc_l.append(-w * dh)
        return Prediction(t, tuple(pose_l), tuple(vel_l), tuple(acc_l))
