"""The per-axis filter models of :class:`~orion_daemon.motion.predict.kalman.KalmanPredictor`.

One small Kalman filter per navigation axis, on irregular timestamps: the
constant-acceleration model (``ca``) and the harmonic one (``harmonic``, an
oscillation about a drifting centre with its frequency estimated), with the
scalar innovation and correction steps they share, on plain Python lists.
"""

from __future__ import annotations

import math
from collections.abc import Sequence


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


class AxisFilter:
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

    def transition(self, x: Sequence[float], dt: float) -> list[list[float]]:
        """The Jacobian of :meth:`propagated`'s state step over ``dt`` at state ``x``."""
        raise NotImplementedError

    def start(self, t: float, z: float, prior: Sequence[float]) -> None:
        """(Re)start at a position fix ``z``; ``prior`` holds the diagonal covariance."""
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


def innovation(
    x: list[float], P: list[list[float]], row: int, z: float, var_z: float
) -> tuple[float, float]:
    """Innovation and its variance for a measurement of state ``row`` (0 = p, 1 = v)."""
    return z - x[row], P[row][row] + var_z


def correct(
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


class CAAxis(AxisFilter):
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

    def transition(self, x: Sequence[float], dt: float) -> list[list[float]]:
        return [[1.0, dt, 0.5 * dt * dt], [0.0, 1.0, dt], [0.0, 0.0, 1.0]]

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


class HarmonicAxis(AxisFilter):
    """Oscillation about a drifting centre with an estimated frequency.

    State ``(p, v, c, w)``: ``p'' = -w·(p - c)`` plus white acceleration, where
    ``c`` is the centre (random walk) and ``w = ω²`` (random walk, kept within
    ``[W_MIN, w_max]``). ``w → 0`` is constant velocity; a small negative ``w``
    is allowed so that its estimate is not biased upwards by a clamp at 0.
    """

    __slots__ = ("a_max", "q_accel", "q_centre", "q_w", "w_init", "w_max")

    W_MIN = -0.05  # (rad/s)²: over 1 s, cosh√0.05 − 1 ≈ 2.5 %, a mild divergence

    def __init__(
        self,
        q_accel: float,
        q_centre: float,
        q_w: float,
        w_max: float,
        w_init: float,
        a_max: float = math.inf,
    ) -> None:
        super().__init__(4)
        self.a_max = a_max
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

    def transition(self, x: Sequence[float], dt: float) -> list[list[float]]:
        # the rows propagated() builds its covariance with (rows 2 and 3: identity)
        p, v, c, w = x
        d = p - c
        d2 = dt * dt
        cs, sn, dcs, dsn = _series_cs(w * d2)
        S = sn * dt
        W = w * S
        dC = dcs * d2
        dS = dsn * d2 * dt
        dW = S + w * dS
        return [
            [cs, S, 1.0 - cs, d * dC + v * dS],
            [-W, cs, W, -d * dW + v * dC],
            [0.0, 0.0, 1.0, 0.0],
            [0.0, 0.0, 0.0, 1.0],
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

    def clamp(self) -> None:
        """``w`` into its range; the centre no farther than the acceleration bound allows.

        The model's acceleration is ``w·(c − p)``: a centre far from the
        position at a high frequency is a vehicle accelerating beyond anything
        it can (a filter thrown off by a bad start), and its 1 s prediction
        would swing by metres. The centre is pulled in to ``a_max/w``.
        """
        w = min(max(self.x[3], self.W_MIN), self.w_max)
        self.x[3] = w
        if w > 0.0:
            reach = self.a_max / w
            p = self.x[0]
            self.x[2] = min(max(self.x[2], p - reach), p + reach)


class FixedPoint:
    """The state of one axis at a past instant, refined by every measurement since.

    A fixed-point smoother: the filter's state is augmented with ``x(t0)``,
    which no propagation moves and every update corrects through its
    covariance ``S`` with the running state (``S ← F·S`` on a step,
    ``x(t0) += S[row]·y/s`` on a measurement of state ``row``). Exact for a
    linear model, the extended filter's linearisation for the harmonic one; the
    same innovations and variances as the filter's own update, so it believes
    each measurement exactly as much as the filter did.

    ``t0`` is at or after the axis' filter time (an earlier one counts as the
    filter time). A measurement stamped before ``t0`` (a fix in flight at the
    hold, stamped its latency back) steps ``S`` back with the model's
    transition, without the process noise of that interval.
    """

    __slots__ = ("P", "S", "base", "frozen", "t", "x")

    def __init__(self, ax: AxisFilter, t0: float) -> None:
        x0, P0 = ax.propagated(max(0.0, t0 - ax.t))
        self.x = x0  # the estimate of the state at t0
        self.P = [row[:] for row in P0]  # its covariance
        self.S = [row[:] for row in P0]  # cov(running state at self.t, x(t0))
        self.t = t0
        self.base = x0  # where the next step is linearised
        self.frozen = False  # the axis restarted: the estimate stays as it is

    def measured(
        self,
        ax: AxisFilter,
        t: float,
        P_prior: list[list[float]],
        row: int,
        y: float,
        s: float,
    ) -> None:
        """The filter propagated to ``t`` (prior ``P_prior``) and takes ``y`` (variance ``s``)."""
        if self.frozen:
            return
        F = ax.transition(self.base, t - self.t)
        n = len(F)
        S = [[sum(F[i][k] * self.S[k][j] for k in range(n)) for j in range(n)] for i in range(n)]
        c = S[row]
        self.x = [xi + ci * y / s for xi, ci in zip(self.x, c, strict=True)]
        self.P = [[self.P[i][j] - c[i] * c[j] / s for j in range(n)] for i in range(n)]
        k = P_prior[row]
        self.S = [[S[i][j] - k[i] * c[j] / s for j in range(n)] for i in range(n)]
        self.t = t

    def committed(self, ax: AxisFilter) -> None:
        """The filter's corrected state: the next step is linearised there."""
        self.base = list(ax.x)
