"""Vehicle-motion predictors: where will the vehicle be when the command takes effect?

Pure and clock-free: every input carries its own receive timestamp
(:class:`~orion_daemon.records.NavSample`), every query names the time it asks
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

:func:`evaluate` replays a known trajectory through a predictor so the tuning
of the defaults can be reproduced (``evaluate(make_predictor(cfg),
circle(0.2, 0.1), 5.0, 1.0, 0.003, seed=1)``).

Conventions
-----------
* A pose is ``(x, y, z, roll, pitch, yaw)`` as in :mod:`orion_daemon.records`.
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

import bisect
import math
from collections import deque
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Literal, Protocol

import numpy as np

from orion_daemon.records import ANGULAR_AXES, NavKind, NavSample
from orion_daemon.schema import Invalid, check_positive

N_AXES = 6
#: Fixes an axis takes before its innovations estimate the fix noise (its start-up
#: transient is not noise).
NOISE_MATCH_AFTER = 4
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


# --------------------------------------------------------------------------- config


def _check_nonneg(key: str, value: float, unit: str) -> None:
    if not value >= 0:
        raise Invalid(key, value, f"a value >= 0 {unit}")


@dataclass(frozen=True, slots=True)
class PaperParams:
    """Parameters of equation 1 of the seed paper.

    ``mu``/``lam`` defaults are the single best pair of a grid search over the
    paper's scenarios (20 cm radius, 5/10/20 cm/s, 5 Hz, 3 mm noise, 1 s horizon);
    the paper too used one "previously optimized" pair for all trials.
    """

    mu: float = 0.6
    lam: float = 0.25
    horizon_s: float = 1.0
    latency_s: float = 0.05
    #: EMA coefficient of the acceleration filter; 2/(5+1) is "IIR of window 5".
    accel_alpha: float = 2.0 / 6.0
    #: Our addition: restart an axis' differences after a gap this long.
    max_gap_s: float = 2.0
    #: Our addition: never extrapolate further than this past an axis' last fix.
    max_extrapolation_s: float = 3.0
    min_fixes: int = 3

    def check(self) -> None:
        _check_nonneg("horizon_s", self.horizon_s, "s")
        _check_nonneg("latency_s", self.latency_s, "s")
        if not 0.0 < self.accel_alpha <= 1.0:
            raise Invalid("accel_alpha", self.accel_alpha, "a value in (0, 1]")
        check_positive("max_gap_s", self.max_gap_s, "a gap > 0 s")
        check_positive("max_extrapolation_s", self.max_extrapolation_s, "a time > 0 s")
        if self.min_fixes < 1:
            raise Invalid("min_fixes", self.min_fixes, "an integer >= 1")

    @property
    def lookahead_s(self) -> float:
        return self.latency_s + self.horizon_s


@dataclass(frozen=True, slots=True)
class KalmanParams:
    """Parameters of :class:`KalmanPredictor`; every field has a tuned default.

    Units are per axis kind: translational fields in m, rotational in rad.
    Which fields matter depends on ``model`` (see :class:`KalmanPredictor`).
    """

    model: Literal["harmonic", "ca"] = "harmonic"
    #: Measurement noise σ: position fix, attitude fix, DVL velocity.
    sigma_position_m: float = 0.003
    sigma_angle_rad: float = 0.003
    sigma_velocity_mps: float = 0.01
    #: harmonic: white-acceleration spectral density, m²/s³ and rad²/s³.
    q_accel_translation: float = 3e-4
    q_accel_rotation: float = 3e-4
    #: harmonic: random-walk density of the centre of motion, m²/s and rad²/s.
    q_centre_translation: float = 3e-5
    q_centre_rotation: float = 3e-5
    #: harmonic: random-walk density of ω², (rad/s)⁴/s.
    q_omega2: float = 1e-3
    #: harmonic: highest oscillation frequency believed, rad/s.
    max_omega_radps: float = 2.0
    #: harmonic: frequency assumed when an axis first starts, rad/s.
    init_omega_radps: float = 1.0
    #: ca: white-jerk spectral density, m²/s⁵ and rad²/s⁵.
    q_translation: float = 0.01
    q_rotation: float = 0.01
    #: ca: time constant with which the extrapolated acceleration decays, s.
    accel_decay_s: float = 0.6
    #: Process-noise adaptation: EMA coefficient of each axis' normalised
    #: innovation squared (NIS) per fix (0 disables); while the NIS mean exceeds
    #: 1 the model's process noise is scaled by it, at most by ``adapt_limit``.
    adapt_alpha: float = 0.1
    adapt_limit: float = 100.0
    #: Innovation gate: reject when y²/S exceeds this chi-square value (1 dof).
    gate_chi2: float = 25.0
    #: Robust update: an innovation beyond ``huber_k`` σ (of S) is believed
    #: with its variance scaled by ``|ν|/huber_k`` (Huber weight) instead of
    #: in full; only past the gate is a fix refused. 0 disables.
    huber_k: float = 3.0
    #: Measurement-noise adaptation (covariance matching): EMA coefficient per
    #: fix of each axis' estimate of its fix variance, ``E[y²] − P⁻``, from the
    #: innovations clipped at ``noise_clip_chi2``·S so that outliers barely
    #: move it. The configured σ is the starting value; the estimate stays
    #: within [σ/``noise_range``, σ·``noise_range``]. 0 disables.
    noise_alpha: float = 0.05
    noise_clip_chi2: float = 9.0
    noise_range: float = 30.0
    #: After this many consecutive gated fixes on an axis, accept and move it there.
    max_consecutive_outliers: int = 5
    #: Restart an axis whose previous fix is older than this (a lost fix or two
    #: at 1 Hz is not a gap: the covariance grows with the interval anyway).
    max_gap_s: float = 5.0
    #: Never extrapolate further than this past an axis' last fix.
    max_extrapolation_s: float = 5.0
    #: Prior σ when an axis (re)starts, per axis unit: velocity, acceleration
    #: (ca), centre of motion (harmonic) and ω² ((rad/s)², harmonic).
    init_sigma_velocity: float = 0.3
    init_sigma_accel: float = 0.3
    init_sigma_centre: float = 0.3
    init_sigma_omega2: float = 1.0
    min_fixes: int = 3
    #: Nav-receive to command-effect latency and the prediction horizon, s.
    latency_s: float = 0.05
    horizon_s: float = 1.0

    def check(self) -> None:
        if self.model not in ("harmonic", "ca"):
            raise Invalid("model", self.model, "one of 'harmonic', 'ca'")
        check_positive("sigma_position_m", self.sigma_position_m, "a σ > 0 m")
        check_positive("sigma_angle_rad", self.sigma_angle_rad, "a σ > 0 rad")
        check_positive("sigma_velocity_mps", self.sigma_velocity_mps, "a σ > 0 m/s")
        for key in (
            "q_accel_translation",
            "q_accel_rotation",
            "q_centre_translation",
            "q_centre_rotation",
            "q_omega2",
            "q_translation",
            "q_rotation",
        ):
            check_positive(key, getattr(self, key), "a spectral density > 0")
        check_positive("max_omega_radps", self.max_omega_radps, "a frequency > 0 rad/s")
        if not 0.0 <= self.init_omega_radps <= self.max_omega_radps:
            raise Invalid(
                "init_omega_radps", self.init_omega_radps, "a frequency in [0, max_omega_radps]"
            )
        check_positive("accel_decay_s", self.accel_decay_s, "a time constant > 0 s")
        if not 0.0 <= self.adapt_alpha <= 1.0:
            raise Invalid("adapt_alpha", self.adapt_alpha, "a value in [0, 1]")
        if not self.adapt_limit >= 1.0:
            raise Invalid("adapt_limit", self.adapt_limit, "a factor >= 1")
        if not self.gate_chi2 >= 1.0:
            raise Invalid("gate_chi2", self.gate_chi2, "a chi-square threshold >= 1")
        if not 0.0 <= self.huber_k <= math.sqrt(self.gate_chi2):
            raise Invalid("huber_k", self.huber_k, "a threshold in [0, sqrt(gate_chi2)] σ")
        if not 0.0 <= self.noise_alpha <= 1.0:
            raise Invalid("noise_alpha", self.noise_alpha, "a value in [0, 1]")
        if not self.noise_clip_chi2 >= 1.0:
            raise Invalid("noise_clip_chi2", self.noise_clip_chi2, "a chi-square value >= 1")
        if not self.noise_range >= 1.0:
            raise Invalid("noise_range", self.noise_range, "a factor >= 1")
        if self.max_consecutive_outliers < 1:
            raise Invalid("max_consecutive_outliers", self.max_consecutive_outliers, "an int >= 1")
        check_positive("max_gap_s", self.max_gap_s, "a gap > 0 s")
        check_positive("max_extrapolation_s", self.max_extrapolation_s, "a time > 0 s")
        for key in (
            "init_sigma_velocity",
            "init_sigma_accel",
            "init_sigma_centre",
            "init_sigma_omega2",
        ):
            check_positive(key, getattr(self, key), "a σ > 0")
        if self.min_fixes < 1:
            raise Invalid("min_fixes", self.min_fixes, "an integer >= 1")
        _check_nonneg("latency_s", self.latency_s, "s")
        _check_nonneg("horizon_s", self.horizon_s, "s")

    @property
    def lookahead_s(self) -> float:
        return self.latency_s + self.horizon_s


@dataclass(frozen=True, slots=True)
class PredictorConfig:
    """Which predictor runs, and the parameters of both (one place for the lookahead)."""

    kind: Literal["paper", "kalman"] = "kalman"
    paper: PaperParams = field(default_factory=PaperParams)
    kalman: KalmanParams = field(default_factory=KalmanParams)

    def check(self) -> None:
        self.paper.check()
        self.kalman.check()

    @property
    def lookahead_s(self) -> float:
        return self.paper.lookahead_s if self.kind == "paper" else self.kalman.lookahead_s


def make_predictor(cfg: PredictorConfig) -> Predictor:
    """Build the configured predictor; raises :class:`Invalid` on nonsense parameters."""
    if cfg.kind == "paper":
        return PaperPredictor(cfg.paper)
    if cfg.kind == "kalman":
        return KalmanPredictor(cfg.kalman)
    raise Invalid("kind", cfg.kind, "one of 'paper', 'kalman'")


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


# --------------------------------------------------------------------------- paper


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

    def reset(self) -> None:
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


# --------------------------------------------------------------------------- kalman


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

    def adapt(self, nis: float, alpha: float, limit: float) -> None:
        """Inflate the process noise while innovations stay larger than the model expects."""
        self.nis += alpha * (nis - self.nis)
        self.qscale = min(max(self.nis, 1.0), limit)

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


def rpy_to_matrix(roll: float, pitch: float, yaw: float) -> tuple[tuple[float, ...], ...]:
    """``Rz(yaw)·Ry(pitch)·Rx(roll)`` as row tuples (pinocchio's ``rpyToMatrix``)."""
    cr, sr = math.cos(roll), math.sin(roll)
    cp, sp = math.cos(pitch), math.sin(pitch)
    cy, sy = math.cos(yaw), math.sin(yaw)
    return (
        (cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr),
        (sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr),
        (-sp, cp * sr, cp * cr),
    )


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
    and missed fixes need nothing special. It is also inflated while an
    axis' innovations stay larger than the model expects (running mean of
    the normalised innovation squared, ``adapt_alpha``), so unmodelled motion
    widens the filter instead of tripping the gate fix after fix. Pose fixes measure ``p``; DVL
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
        self._var_bounds = tuple(
            (v, v * p.noise_range**2) for v in self._var_z
        )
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
        with ``y²`` a lagging filter would read its own lag as noise, believe
        the fixes less and lag more. Clipped at ``noise_clip_chi2``·S so an
        outlier barely moves the estimate.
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
                ax.adapt(min(nis, p.gate_chi2), p.adapt_alpha, p.adapt_limit)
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
        rot = rpy_to_matrix(rpy[0], rpy[1], rpy[2])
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


# --------------------------------------------------------------------------- scoring


class ResidualScorer:
    """Live self-scoring: each prediction against the navigation fix that later arrives.

    Call :meth:`record` with every prediction the control loop acts on (made
    for a future time), and :meth:`score` with every navigation pose fix. A fix
    at time ``t`` is compared, axis by axis, with the recorded predictions
    linearly interpolated to ``t`` (only if two recorded predictions bracket
    ``t`` no more than ``max_match_gap_s`` apart); residual = fix − prediction
    (angles wrapped into [-π, π)). :meth:`rms` is the RMS residual per axis over
    the last ``window_s`` seconds of fix time. Memory is bounded by the
    ``maxlen`` of every deque.
    """

    def __init__(
        self,
        window_s: float = 30.0,
        *,
        max_predictions: int = 1024,
        max_residuals: int = 4096,
        max_match_gap_s: float = 0.25,
    ) -> None:
        check_positive("window_s", window_s, "a window > 0 s")
        check_positive("max_match_gap_s", max_match_gap_s, "a gap > 0 s")
        if max_predictions < 2:
            raise Invalid("max_predictions", max_predictions, "an integer >= 2")
        if max_residuals < 1:
            raise Invalid("max_residuals", max_residuals, "an integer >= 1")
        self.window_s = window_s
        self.max_match_gap_s = max_match_gap_s
        self._pred_t: deque[float] = deque(maxlen=max_predictions)
        self._pred_pose: deque[tuple[float, ...]] = deque(maxlen=max_predictions)
        self._res: list[deque[tuple[float, float]]] = [
            deque(maxlen=max_residuals) for _ in range(N_AXES)
        ]
        self._latest = -math.inf

    def reset(self) -> None:
        self._pred_t.clear()
        self._pred_pose.clear()
        for d in self._res:
            d.clear()
        self._latest = -math.inf

    def record(self, prediction: Prediction) -> None:
        """Keep a prediction; a newer one for an earlier time supersedes later entries."""
        t = prediction.t
        if not math.isfinite(t):
            return
        pt = self._pred_t
        while pt and pt[-1] >= t:
            pt.pop()
            self._pred_pose.pop()
        pt.append(t)
        self._pred_pose.append(prediction.pose)

    def score(self, sample: NavSample) -> int:
        """Score one navigation fix; returns how many axes got a residual."""
        if sample.kind is not NavKind.POSE or _malformed(sample) or not _finite(sample):
            return 0
        t = sample.t
        pt = self._pred_t
        k = bisect.bisect_left(pt, t)
        if k == len(pt):
            return 0
        t1 = pt[k]
        if t1 == t:
            k0, w = k, 0.0
        elif k == 0:
            return 0
        else:
            t0 = pt[k - 1]
            if t1 - t0 > self.max_match_gap_s:
                return 0
            k0, w = k - 1, (t - t0) / (t1 - t0)
        pose0 = self._pred_pose[k0]
        pose1 = self._pred_pose[k0 + 1] if w > 0.0 else pose0
        for i, z in zip(sample.axes, sample.values, strict=True):
            predicted = pose0[i] + w * (pose1[i] - pose0[i])
            r = wrap_angle(z - predicted) if _IS_ANGLE[i] else z - predicted
            self._res[i].append((t, r))
        self._latest = max(self._latest, t)
        # predictions older than this fix can match no later fix, keep one to bracket
        while len(pt) > 2 and pt[1] <= t:
            pt.popleft()
            self._pred_pose.popleft()
        return len(sample.axes)

    def _in_window(self, i: int) -> list[float]:
        start = self._latest - self.window_s
        return [r for (t, r) in self._res[i] if t > start]

    def rms(self) -> tuple[float, ...]:
        """RMS residual per pose axis over the window; ``nan`` for an axis with none."""
        out = []
        for i in range(N_AXES):
            rs = self._in_window(i)
            out.append(math.sqrt(sum(r * r for r in rs) / len(rs)) if rs else math.nan)
        return tuple(out)

    def count(self) -> tuple[int, ...]:
        """Residuals per pose axis in the window."""
        return tuple(len(self._in_window(i)) for i in range(N_AXES))


# --------------------------------------------------------------------------- evaluation


class Trajectory(Protocol):
    """A known vehicle motion: pose and its rate at any time."""

    def pose(self, t: float) -> tuple[float, ...]: ...

    def velocity(self, t: float) -> tuple[float, ...]: ...


@dataclass(frozen=True, slots=True)
class Sinusoid:
    """``pose_i(t) = offset_i + amplitude_i · sin(ω·t + phase_i)`` on every axis."""

    amplitude: tuple[float, ...]
    omega: float
    phase: tuple[float, ...] = (0.0,) * N_AXES
    offset: tuple[float, ...] = (0.0,) * N_AXES

    def pose(self, t: float) -> tuple[float, ...]:
        w = self.omega
        return tuple(
            o + a * math.sin(w * t + ph)
            for a, ph, o in zip(self.amplitude, self.phase, self.offset, strict=True)
        )

    def velocity(self, t: float) -> tuple[float, ...]:
        w = self.omega
        return tuple(
            a * w * math.cos(w * t + ph) for a, ph in zip(self.amplitude, self.phase, strict=True)
        )


@dataclass(frozen=True, slots=True)
class Ramp:
    """Constant velocity: ``pose(t) = start + rate·t``."""

    start: tuple[float, ...]
    rate: tuple[float, ...]

    def pose(self, t: float) -> tuple[float, ...]:
        return tuple(s + r * t for s, r in zip(self.start, self.rate, strict=True))

    def velocity(self, t: float) -> tuple[float, ...]:
        return self.rate


def circle(radius_m: float, speed_mps: float, z_radius_m: float = 0.0) -> Sinusoid:
    """The paper's scenario: x/y circle of ``radius_m`` at tangential ``speed_mps``.

    ``z_radius_m`` adds a heave sinusoid at the same frequency.
    """
    omega = speed_mps / radius_m
    return Sinusoid(
        amplitude=(radius_m, radius_m, z_radius_m, 0.0, 0.0, 0.0),
        omega=omega,
        phase=(0.0, 0.5 * math.pi, 0.25 * math.pi, 0.0, 0.0, 0.0),
    )


def evaluate(
    predictor: Predictor,
    trajectory: Trajectory,
    rate_hz: float,
    horizon_s: float,
    noise_m: float,
    seed: int,
    *,
    duration_s: float = 60.0,
    warmup_s: float = 10.0,
    tick_hz: float = 50.0,
    axes: Sequence[int] = (0, 1, 2),
    noise_rad: float = 0.0,
    dvl_sigma_mps: float | None = None,
    drop_fraction: float = 0.0,
    fix_hook: Callable[[NavSample], None] | None = None,
) -> float:
    """RMS error of ``predictor`` predicting ``horizon_s`` ahead on ``trajectory``.

    Pose fixes of all six axes arrive at ``rate_hz`` with Gaussian noise
    (``noise_m`` on x/y/z, ``noise_rad`` on angles; ``drop_fraction`` of them
    lost at random); with ``dvl_sigma_mps`` set, DVL frames (vehicle frame)
    arrive half-way between fixes. At every control tick (``tick_hz``) the
    predictor is asked for ``tick + horizon_s`` and compared with the truth
    there; the result is the RMS over ``axes`` and all ticks after
    ``warmup_s``. Deterministic for a given ``seed``. Resets the predictor first.
    """
    rng = np.random.default_rng(seed)
    predictor.reset()
    period = 1.0 / rate_hz
    events: list[tuple[float, int]] = []  # (time, 0 = fix, 1 = dvl, 2 = tick)
    n_fix = int(duration_s * rate_hz)
    events += [(k * period, 0) for k in range(n_fix)]
    if dvl_sigma_mps is not None:
        events += [((k + 0.5) * period, 1) for k in range(n_fix)]
    events += [(k / tick_hz, 2) for k in range(int(duration_s * tick_hz))]
    events.sort()
    sq = 0.0
    count = 0
    sigma = [noise_rad if _IS_ANGLE[i] else noise_m for i in range(N_AXES)]
    all_axes = tuple(range(N_AXES))
    for t, what in events:
        if what == 0:
            noise = rng.standard_normal(N_AXES)
            if drop_fraction > 0.0 and rng.random() < drop_fraction:
                continue
            truth = trajectory.pose(t)
            values = tuple(float(truth[i] + sigma[i] * noise[i]) for i in all_axes)
            sample = NavSample(t, NavKind.POSE, all_axes, values)
            predictor.update(sample)
            if fix_hook is not None:
                fix_hook(sample)
        elif what == 1:
            assert dvl_sigma_mps is not None
            noise = rng.standard_normal(3)
            pose = trajectory.pose(t)
            vw = trajectory.velocity(t)
            rot = rpy_to_matrix(pose[3], pose[4], pose[5])
            body = tuple(
                float(sum(rot[r][c] * vw[r] for r in range(3)) + dvl_sigma_mps * noise[c])
                for c in range(3)
            )
            predictor.update(NavSample(t, NavKind.VELOCITY, (0, 1, 2), body))
        elif t >= warmup_s:
            target = t + horizon_s
            predicted = predictor.predict(target).pose
            truth = trajectory.pose(target)
            for i in axes:
                err = predicted[i] - truth[i]
                sq += err * err
                count += 1
    return math.sqrt(sq / count) if count else math.nan


_MU_GRID = tuple(round(0.1 * k, 2) for k in range(16))
_LAM_GRID = tuple(round(0.05 * k, 2) for k in range(-6, 13))


def best_paper_params(
    trajectories: Sequence[Trajectory],
    rate_hz: float,
    horizon_s: float,
    noise_m: float,
    seed: int,
    *,
    mus: Sequence[float] = _MU_GRID,
    lams: Sequence[float] = _LAM_GRID,
    duration_s: float = 60.0,
    axes: Sequence[int] = (0, 1, 2),
) -> tuple[PaperParams, tuple[float, ...]]:
    """Grid-search the paper's μ/λ for the lowest mean RMS over ``trajectories``.

    Returns the best parameters and their RMS error on each trajectory. With a
    single trajectory this is the paper's predictor tuned for that scenario.
    """
    best: tuple[PaperParams, tuple[float, ...]] | None = None
    for mu in mus:
        for lam in lams:
            params = PaperParams(mu=mu, lam=lam, horizon_s=horizon_s)
            errs = tuple(
                evaluate(
                    PaperPredictor(params),
                    trajectory,
                    rate_hz,
                    horizon_s,
                    noise_m,
                    seed,
                    duration_s=duration_s,
                    axes=axes,
                )
                for trajectory in trajectories
            )
            if best is None or sum(errs) < sum(best[1]):
                best = (params, errs)
    assert best is not None
    return best
