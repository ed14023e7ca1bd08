"""True vehicle motion: 6-DOF pose ``(x, y, z, roll, pitch, yaw)`` and its rate at time t.

Poses follow :mod:`orion_daemon.core.records`: world frame, metres and radians,
rotation ``Rz(yaw)·Ry(pitch)·Rx(roll)`` (pinocchio's ``rpy.rpyToMatrix``).
``velocity(t)`` is the exact time derivative of the pose vector (world-frame
linear velocity and Euler-angle rates), not a body twist;
:func:`body_linear_velocity` turns it into the vehicle-frame velocity a DVL
measures.

Reading of the seed paper's gantry trajectories
-----------------------------------------------
Table I gives each trial as "movement radius x/y/z [cm]" and "speed [cm/s]"
for a "sinusoid trajectory"; the paper does not define either further. This
module reads them as follows (:class:`SinusoidMotion`):

* every axis is a sinusoid of amplitude = its radius, all with one angular
  frequency ``ω``;
* x and y are in quadrature (y leads x by 90°), so 20/20/0 is a circle of
  20 cm radius in the horizontal plane — a "radius" in the plain sense;
* z is in phase with x, so 20/20/10 is that circle tilted (an ellipse in 3-D);
* ``ω = speed / max(radius)``: the largest axis reaches exactly ``speed`` at
  its peak and no axis exceeds it. For a circle this is also the constant
  speed along the path; with a z component in phase with x the path speed
  peaks at ``ω·sqrt(rx² + rz²)`` (11.2 cm/s for 20/20/10 @ 10 cm/s).

The resulting periods are 2π·r/speed: 6.3 s for 20 cm @ 20 cm/s, 25 s for
20 cm @ 5 cm/s, 31 s for 10 cm @ 2 cm/s. Phases and the centre are parameters,
so another reading is one scenario-file edit away.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Protocol

import numpy as np
import pinocchio as pin
from numpy.typing import NDArray

Vec = NDArray[np.float64]


class VehicleMotion(Protocol):
    """Anything that gives the true vehicle pose and its time derivative."""

    def pose(self, t: float) -> Vec:
        """``(x, y, z, roll, pitch, yaw)`` at ``t`` (shape (6,))."""
        ...

    def velocity(self, t: float) -> Vec:
        """d/dt of :meth:`pose` at ``t`` (shape (6,))."""
        ...


def body_linear_velocity(pose: Vec, velocity: Vec) -> Vec:
    """World-frame linear velocity rotated into the vehicle frame (what a DVL sees)."""
    R: Vec = pin.rpy.rpyToMatrix(float(pose[3]), float(pose[4]), float(pose[5]))
    out: Vec = R.T @ velocity[:3]
    return out


def _vec6(values: Sequence[float], what: str) -> Vec:
    arr = np.asarray(values, dtype=np.float64)
    if arr.shape != (6,):
        raise ValueError(f"{what} must have 6 values, got {arr.shape}")
    return arr


class SumOfSines:
    """``origin + Σ amplitude·sin(ω t + phase)`` per axis; exact derivative."""

    def __init__(
        self,
        terms: Sequence[tuple[int, float, float, float]],
        origin: Sequence[float] = (0.0,) * 6,
    ) -> None:
        """``terms``: (axis index 0..5, amplitude, angular frequency rad/s, phase rad)."""
        for axis, _a, omega, _p in terms:
            if not 0 <= axis < 6:
                raise ValueError(f"axis index must be 0..5, got {axis}")
            if omega < 0:
                raise ValueError(f"angular frequency must be ≥ 0, got {omega}")
        self.origin = _vec6(origin, "origin")
        k = len(terms)
        self._select = np.zeros((6, k))
        for i, (axis, _a, _w, _p) in enumerate(terms):
            self._select[axis, i] = 1.0
        self._amp = np.array([t[1] for t in terms], dtype=np.float64)
        self._omega = np.array([t[2] for t in terms], dtype=np.float64)
        self._phase = np.array([t[3] for t in terms], dtype=np.float64)
        self._amp_omega = self._amp * self._omega

    def pose(self, t: float) -> Vec:
        out: Vec = self.origin + self._select @ (self._amp * np.sin(self._omega * t + self._phase))
        return out

    def velocity(self, t: float) -> Vec:
        out: Vec = self._select @ (self._amp_omega * np.cos(self._omega * t + self._phase))
        return out


def paper_omega(radius: Sequence[float], speed: float) -> float:
    """Angular frequency of a Table I trial: ``speed / max(radius)`` (0 if it does not move)."""
    r = max(abs(x) for x in radius)
    if speed < 0:
        raise ValueError(f"speed must be ≥ 0, got {speed}")
    return speed / r if r > 0 else 0.0


#: Default phases of the translational sinusoids: y in quadrature with x, z in phase with x.
PAPER_PHASES: tuple[float, float, float] = (0.0, math.pi / 2, 0.0)


class SinusoidMotion(SumOfSines):
    """The paper's gantry trajectory (see the module docstring for the reading).

    ``radius`` in m per axis (x, y, z), ``speed`` in m/s.
    """

    def __init__(
        self,
        radius: Sequence[float],
        speed: float,
        phase: Sequence[float] = PAPER_PHASES,
        origin: Sequence[float] = (0.0,) * 6,
    ) -> None:
        if len(radius) != 3 or len(phase) != 3:
            raise ValueError("radius and phase need 3 values (x, y, z)")
        self.omega = paper_omega(radius, speed)
        self.radius = tuple(float(r) for r in radius)
        self.speed = float(speed)
        terms = [(i, float(radius[i]), self.omega, float(phase[i])) for i in range(3)]
        super().__init__(terms, origin)


class Sinusoid6Dof(SumOfSines):
    """:class:`SinusoidMotion` plus roll/pitch/yaw sinusoids.

    ``angular_amplitude`` in rad, ``angular_period`` in s (≤ 0 or inf: no motion),
    ``angular_phase`` in rad, each for (roll, pitch, yaw).
    """

    def __init__(
        self,
        radius: Sequence[float],
        speed: float,
        angular_amplitude: Sequence[float],
        angular_period: Sequence[float],
        angular_phase: Sequence[float] = (0.0, 0.0, 0.0),
        phase: Sequence[float] = PAPER_PHASES,
        origin: Sequence[float] = (0.0,) * 6,
    ) -> None:
        if not len(radius) == len(phase) == 3:
            raise ValueError("radius and phase need 3 values (x, y, z)")
        if not len(angular_amplitude) == len(angular_period) == len(angular_phase) == 3:
            raise ValueError("angular amplitude, period and phase need 3 values (roll, pitch, yaw)")
        self.omega = paper_omega(radius, speed)
        terms = [(i, float(radius[i]), self.omega, float(phase[i])) for i in range(3)]
        for i in range(3):
            period = float(angular_period[i])
            omega = 2.0 * math.pi / period if 0 < period < math.inf else 0.0
            terms.append((3 + i, float(angular_amplitude[i]), omega, float(angular_phase[i])))
        super().__init__(terms, origin)


class _BoxedHermite:
    """A process sampled on a grid (value ``x`` and derivative ``v`` per knot, 6 axes),
    evaluated by cubic Hermite interpolation and passed through ``box·tanh(x / box)``.

    Value and derivative are exact derivatives of each other everywhere; ``box = inf``
    leaves an axis unbounded.
    """

    def __init__(self, x: Vec, v: Vec, h: float, box: Vec, what: str) -> None:
        self._h = h
        self._t_end = (len(x) - 1) * h
        self._what = what
        # Hermite segments as cubic polynomials in s ∈ [0, 1]: c0 + c1 s + c2 s² + c3 s³
        p0, p1 = x[:-1], x[1:]
        m0, m1 = v[:-1] * h, v[1:] * h
        self._coef = np.stack(
            [p0, m0, -3 * p0 - 2 * m0 + 3 * p1 - m1, 2 * p0 + m0 - 2 * p1 + m1], axis=1
        )  # shape (segments, 4, 6)
        # an unbounded axis gets a box so large that b·tanh(x/b) == x to rounding
        self._box_safe = np.where(np.isfinite(box), box, 1e12)
        self._cache_t = math.nan
        self._cache: tuple[Vec, Vec] = (np.zeros(6), np.zeros(6))

    def at(self, t: float) -> tuple[Vec, Vec]:
        if t == self._cache_t:  # pose(t) and velocity(t) are usually asked together
            return self._cache
        if not 0.0 <= t <= self._t_end:
            raise ValueError(f"t = {t} outside the generated {self._what} [0, {self._t_end}] s")
        k = min(int(t / self._h), len(self._coef) - 1)
        s = t / self._h - k
        r = 1.0 / self._h
        basis = np.array([[1.0, s, s * s, s * s * s], [0.0, r, 2.0 * s * r, 3.0 * s * s * r]])
        x, dx = basis @ self._coef[k]
        b = self._box_safe
        th = np.tanh(x / b)
        self._cache = (b * th, dx * (1.0 - th * th))
        self._cache_t = t
        return self._cache


class StationKeepingDrift:
    """A vehicle holding station: sum of sines plus a seeded, bounded random drift.

    The random part of each axis is a damped stochastic oscillator (an
    Ornstein-Uhlenbeck process on velocity pulled back by a spring), so the
    pose is smooth and its velocity is a state, as for a vehicle with inertia
    under a station-keeping controller::

        dx = v dt,   dv = (-ω0² x - 2ζω0 v) dt + s dW,   ω0 = 2π / period

    with ``s`` chosen so the stationary standard deviation of ``x`` is
    ``sigma``. It is integrated once at construction on a fine grid and
    evaluated by cubic Hermite interpolation of (x, v), then passed through
    ``box·tanh(x / box)`` so it never leaves the station-keeping box. ``pose``
    and ``velocity`` are exact derivatives of each other everywhere.

    Per-axis arrays (6 values) use m for axes 0..2 and rad for 3..5; an axis
    with ``sigma = 0`` has no random part, ``box = inf`` disables the bound.
    """

    DAMPING = 1.0 / math.sqrt(2.0)

    def __init__(
        self,
        sines: SumOfSines,
        sigma: Sequence[float],
        period: Sequence[float],
        box: Sequence[float],
        duration: float,
        seed: int,
        grid_dt: float = 0.02,
        substeps: int = 10,
    ) -> None:
        self._sines = sines
        sig = _vec6(sigma, "sigma")
        per = _vec6(period, "period")
        self._box = _vec6(box, "box")
        if np.any(sig < 0) or np.any(per <= 0) or np.any(self._box <= 0):
            raise ValueError("sigma must be ≥ 0, period and box > 0")
        if duration <= 0 or grid_dt <= 0 or substeps < 1:
            raise ValueError("duration, grid_dt and substeps must be positive")
        self.duration = float(duration)
        self._h = float(grid_dt)
        n = math.ceil(self.duration / self._h) + 2
        rng = np.random.default_rng(np.random.SeedSequence(seed))
        w0 = 2.0 * math.pi / per
        zeta = self.DAMPING
        s = sig * np.sqrt(4.0 * zeta * w0**3)
        dt = self._h / substeps
        x = np.zeros((n, 6))
        v = np.zeros((n, 6))
        xi = np.zeros(6)
        vi = np.zeros(6)
        noise = rng.standard_normal((n - 1, substeps, 6)) * (s * math.sqrt(dt))
        spring = -(w0**2) * dt
        damper = 1.0 - 2.0 * zeta * w0 * dt
        for k in range(1, n):
            for w in noise[k - 1]:  # semi-implicit Euler: stable for ω0·dt ≪ 1
                vi = vi * damper + xi * spring + w
                xi = xi + vi * dt
            x[k] = xi
            v[k] = vi
        self._series = _BoxedHermite(x, v, self._h, self._box, "drift")

    def _random_part(self, t: float) -> tuple[Vec, Vec]:
        return self._series.at(t)

    def pose(self, t: float) -> Vec:
        out: Vec = self._sines.pose(t) + self._random_part(t)[0]
        return out

    def velocity(self, t: float) -> Vec:
        out: Vec = self._sines.velocity(t) + self._random_part(t)[1]
        return out


class RandomWalk:
    """A seeded, smooth random walk (a wander with no home), bounded by a box.

    Per axis the velocity is an Ornstein-Uhlenbeck process and the pose its
    integral, so the pose wanders without a restoring force (its spread grows
    like ``sigma_rate·sqrt(2·tau·t)`` for ``t ≫ tau``) but stays smooth, as for a
    vehicle with inertia whose station keeping is loose::

        dx = v dt,   dv = -v / tau dt + s dW,   s = sigma_rate · sqrt(2 / tau)

    integrated on a fine grid, evaluated by cubic Hermite interpolation of
    (x, v) and passed through ``box·tanh(x / box)``. It starts at zero with zero
    velocity. Per-axis arrays (6 values): m/s and m for axes 0..2, rad/s and rad
    for 3..5; ``sigma_rate = 0`` leaves an axis still.
    """

    def __init__(
        self,
        sigma_rate: Sequence[float],
        tau: float,
        box: Sequence[float],
        duration: float,
        seed: int,
        grid_dt: float = 0.02,
        substeps: int = 10,
    ) -> None:
        sig = _vec6(sigma_rate, "sigma_rate")
        bx = _vec6(box, "box")
        if np.any(sig < 0) or not tau > 0 or np.any(bx <= 0):
            raise ValueError("sigma_rate must be ≥ 0, tau and box > 0")
        if duration <= 0 or grid_dt <= 0 or substeps < 1:
            raise ValueError("duration, grid_dt and substeps must be positive")
        n = math.ceil(duration / grid_dt) + 2
        rng = np.random.default_rng(np.random.SeedSequence(seed))
        dt = grid_dt / substeps
        noise = rng.standard_normal((n - 1, substeps, 6)) * (sig * math.sqrt(2.0 / tau * dt))
        decay = 1.0 - dt / tau
        x = np.zeros((n, 6))
        v = np.zeros((n, 6))
        xi = np.zeros(6)
        vi = np.zeros(6)
        for k in range(1, n):
            for w in noise[k - 1]:  # semi-implicit Euler: stable for dt ≪ tau
                vi = vi * decay + w
                xi = xi + vi * dt
            x[k] = xi
            v[k] = vi
        self._series = _BoxedHermite(x, v, grid_dt, bx, "random walk")

    def pose(self, t: float) -> Vec:
        return self._series.at(t)[0]

    def velocity(self, t: float) -> Vec:
        return self._series.at(t)[1]


def _rpy_partials(roll: float, pitch: float, yaw: float) -> tuple[Vec, Vec, Vec]:
    """∂R/∂roll, ∂R/∂pitch, ∂R/∂yaw of ``R = Rz(yaw)·Ry(pitch)·Rx(roll)``."""
    cr, sr = math.cos(roll), math.sin(roll)
    cp, sp = math.cos(pitch), math.sin(pitch)
    cy, sy = math.cos(yaw), math.sin(yaw)
    rx = np.array([[1.0, 0.0, 0.0], [0.0, cr, -sr], [0.0, sr, cr]])
    ry = np.array([[cp, 0.0, sp], [0.0, 1.0, 0.0], [-sp, 0.0, cp]])
    rz = np.array([[cy, -sy, 0.0], [sy, cy, 0.0], [0.0, 0.0, 1.0]])
    drx = np.array([[0.0, 0.0, 0.0], [0.0, -sr, -cr], [0.0, cr, -sr]])
    dry = np.array([[-sp, 0.0, cp], [0.0, 0.0, 0.0], [-cp, 0.0, -sp]])
    drz = np.array([[-sy, -cy, 0.0], [cy, -sy, 0.0], [0.0, 0.0, 0.0]])
    return rz @ ry @ drx, rz @ dry @ rx, drz @ ry @ rx


class IrregularMotion:
    """World-frame sines, an optional random walk and body-frame surge/sway/heave.

    ``pose(t) = world(t) + walk(t)``, then the body-frame displacement
    ``b(t)`` (sines on surge, sway, heave) is added through the vehicle's
    attitude at ``t``: ``p += R(att) · b(t)``, as a vehicle that pitches while it
    surges moves along its own nose. ``velocity`` is the exact derivative
    (``Ṙ·b + R·ḃ`` for the body part).
    """

    def __init__(
        self,
        world: SumOfSines,
        body: SumOfSines | None = None,
        walk: RandomWalk | None = None,
    ) -> None:
        """``body``: a :class:`SumOfSines` on axes 0..2 read as surge, sway, heave."""
        self._world = world
        self._body = body
        self._walk = walk

    def _base(self, t: float) -> tuple[Vec, Vec]:
        p = self._world.pose(t)
        v = self._world.velocity(t)
        if self._walk is not None:
            p = p + self._walk.pose(t)
            v = v + self._walk.velocity(t)
        return p, v

    def pose(self, t: float) -> Vec:
        p, _ = self._base(t)
        if self._body is not None:
            b = self._body.pose(t)[:3]
            p = p.copy()
            p[:3] += pin.rpy.rpyToMatrix(float(p[3]), float(p[4]), float(p[5])) @ b
        return p

    def velocity(self, t: float) -> Vec:
        p, v = self._base(t)
        if self._body is not None:
            b = self._body.pose(t)[:3]
            bd = self._body.velocity(t)[:3]
            roll, pitch, yaw = float(p[3]), float(p[4]), float(p[5])
            d_roll, d_pitch, d_yaw = _rpy_partials(roll, pitch, yaw)
            r_dot = d_roll * v[3] + d_pitch * v[4] + d_yaw * v[5]
            v = v.copy()
            v[:3] += r_dot @ b + pin.rpy.rpyToMatrix(roll, pitch, yaw) @ bd
        return v
