"""Simulated navigation sensors: a pose fix source and an optional DVL.

:class:`NavSensor` samples a :class:`~orion_daemon.sim.vehicle.VehicleMotion`
at fixed measurement times and hands out each sample once its delivery time
has come (:meth:`NavSensor.due`). Each sample keeps both times: the
measurement time ``t_measured`` (for scoring a prediction against the truth)
and the delivery time ``t_delivered`` (when the daemon can first have it; the
CAN front-end stamps the real receive time on top).

Imperfections, all configured in :class:`NavSensorParams`:

* Gaussian noise on position (m) and attitude (rad);
* latency, plus optional uniform jitter (so deliveries can reorder; ``due``
  always returns them sorted by delivery time);
* dropouts: a probability per fix, and burst outages (start, duration);
* outliers: with a probability, a jump of ``outlier_position_m`` in a random
  direction (and ``outlier_angle_rad`` on each angle with a random sign); with
  ``outlier_position_max_m`` set, each outlier's size is drawn log-uniformly
  in ``[outlier_position_m, outlier_position_max_m]`` (a 0.2 m glitch as likely
  as a 2 m one, per factor of size);
* quantisation of the reported values (1 mm / 0.01° by default);
* a DVL at its own rate: vehicle-frame linear velocity with noise and a
  constant vehicle-frame bias (``bias_mps``, a misaligned or miscalibrated DVL).

Determinism: the pose stream, the DVL stream and the outlier sizes each draw
from their own generator spawned from the seed, and every sample draws the
same count of numbers whether it is dropped or not, so the output depends on
the seed and the parameters only, never on how often ``due`` is called. (The
outlier-size stream is a third child of the seed: the first two, and so every
scenario without a size range, are unchanged by it.)
"""

from __future__ import annotations

import heapq
import itertools
import math
from dataclasses import dataclass

import numpy as np

from orion_daemon.config.schema import Invalid, check_positive, check_range
from orion_daemon.core.records import NavKind, NavSample
from orion_daemon.sim.vehicle import VehicleMotion, body_linear_velocity

Triple = tuple[float, float, float]


@dataclass(frozen=True, slots=True)
class Outage:
    """No fix is measured in ``[start_s, start_s + duration_s)``."""

    start_s: float
    duration_s: float

    def check(self) -> None:
        check_range("start_s", self.start_s, 0.0, math.inf, "s")
        check_positive("duration_s", self.duration_s, "an outage duration > 0 s")


@dataclass(frozen=True, slots=True)
class DvlParams:
    rate_hz: float = 8.0
    sigma_mps: float = 0.005
    latency_s: float = 0.0
    quantum_mps: float = 0.001
    #: Constant error of every sample in the vehicle frame, m/s.
    bias_mps: Triple = (0.0, 0.0, 0.0)

    def check(self) -> None:
        check_range("rate_hz", self.rate_hz, 0.01, 1000.0, "Hz")
        check_range("sigma_mps", self.sigma_mps, 0.0, 10.0, "m/s")
        for i, b in enumerate(self.bias_mps):
            check_range(f"bias_mps[{i}]", b, -1.0, 1.0, "m/s")
        check_range("latency_s", self.latency_s, 0.0, 10.0, "s")
        check_range("quantum_mps", self.quantum_mps, 0.0, 1.0, "m/s (0: no quantisation)")


@dataclass(frozen=True, slots=True)
class NavSensorParams:
    """Pose-fix source. Lengths m, angles rad, times s."""

    rate_hz: float = 5.0
    first_fix_s: float = 0.0
    latency_s: float = 0.0
    latency_jitter_s: float = 0.0
    sigma_position_m: float = 0.003
    sigma_angle_rad: float = 0.0
    dropout_probability: float = 0.0
    outages: tuple[Outage, ...] = ()
    outlier_probability: float = 0.0
    outlier_position_m: float = 1.0
    #: None: every outlier is ``outlier_position_m``; else sizes are log-uniform
    #: in [outlier_position_m, outlier_position_max_m].
    outlier_position_max_m: float | None = None
    outlier_angle_rad: float = 0.0
    quantum_position_m: float = 0.001
    quantum_angle_rad: float = 0.00017453292519943296  # 0.01°
    dvl: DvlParams | None = None

    def check(self) -> None:
        check_range("rate_hz", self.rate_hz, 0.01, 1000.0, "Hz")
        check_range("first_fix_s", self.first_fix_s, 0.0, math.inf, "s")
        check_range("latency_s", self.latency_s, 0.0, 10.0, "s")
        check_range("latency_jitter_s", self.latency_jitter_s, 0.0, 10.0, "s")
        check_range("sigma_position_m", self.sigma_position_m, 0.0, 100.0, "m")
        check_range("sigma_angle_rad", self.sigma_angle_rad, 0.0, 1.0, "rad")
        check_range("dropout_probability", self.dropout_probability, 0.0, 1.0)
        check_range("outlier_probability", self.outlier_probability, 0.0, 1.0)
        check_range("outlier_position_m", self.outlier_position_m, 0.0, 1000.0, "m")
        if self.outlier_position_max_m is not None:
            if not self.outlier_position_m > 0:
                raise Invalid(
                    "outlier_position_m",
                    self.outlier_position_m,
                    "a size > 0 m when outlier_position_max_m is set (log-uniform range)",
                )
            check_range(
                "outlier_position_max_m",
                self.outlier_position_max_m,
                self.outlier_position_m,
                1000.0,
                "m (from outlier_position_m up)",
            )
        check_range("outlier_angle_rad", self.outlier_angle_rad, 0.0, math.pi, "rad")
        check_range("quantum_position_m", self.quantum_position_m, 0.0, 1.0, "m (0: none)")
        check_range("quantum_angle_rad", self.quantum_angle_rad, 0.0, 0.1, "rad (0: none)")


@dataclass(frozen=True, slots=True)
class NavOutput:
    """One delivered sample. A pose fix has ``position`` and ``attitude``; a DVL
    sample has ``velocity`` (vehicle frame, m/s) only. ``outlier`` marks a fix
    the simulator corrupted on purpose (for scoring, never seen by the daemon).
    """

    t_measured: float
    t_delivered: float
    position: Triple | None = None
    attitude: Triple | None = None
    velocity: Triple | None = None
    outlier: bool = False

    def as_nav_samples(self, t_receive: float | None = None) -> tuple[NavSample, ...]:
        """The daemon-side records for this sample, stamped ``t_receive``
        (default: the delivery time)."""
        t = self.t_delivered if t_receive is None else t_receive
        out: list[NavSample] = []
        if self.position is not None:
            out.append(NavSample(t, NavKind.POSE, (0, 1, 2), self.position))
        if self.attitude is not None:
            out.append(NavSample(t, NavKind.POSE, (3, 4, 5), self.attitude))
        if self.velocity is not None:
            out.append(NavSample(t, NavKind.VELOCITY, (0, 1, 2), self.velocity))
        return tuple(out)


def _quantise3(v: np.ndarray, q: float) -> Triple:
    if q > 0:
        v = np.floor(v / q + 0.5) * q
    return (float(v[0]), float(v[1]), float(v[2]))


class NavSensor:
    """See the module docstring. ``due(t)`` must be called with non-decreasing ``t``."""

    def __init__(self, motion: VehicleMotion, params: NavSensorParams, seed: int) -> None:
        self.motion = motion
        self.params = params
        pose_seq, dvl_seq, size_seq = np.random.SeedSequence(seed).spawn(3)
        self._pose_rng = np.random.default_rng(pose_seq)
        self._dvl_rng = np.random.default_rng(dvl_seq)
        self._size_rng = np.random.default_rng(size_seq)
        self._pose_k = 0
        self._dvl_k = 0
        self._pending: list[tuple[float, int, NavOutput]] = []
        self._order = itertools.count()
        self._last_t = -math.inf
        self.dropped = 0  # fixes lost to dropouts and outages so far
        self.outliers = 0  # outliers generated so far

    def _pose_fix(self, tm: float) -> NavOutput | None:
        p = self.params
        rng = self._pose_rng
        # fixed draw count per fix: noise 6, dropout 1, outlier 1 + direction 3 + signs 3, jitter 1
        noise = rng.standard_normal(6)
        u_drop, u_out = rng.random(2)
        direction = rng.standard_normal(3)
        signs = np.where(rng.random(3) < 0.5, -1.0, 1.0)
        u_jitter = rng.random()
        u_size = self._size_rng.random() if p.outlier_position_max_m is not None else 0.0
        if u_drop < p.dropout_probability or any(
            o.start_s <= tm < o.start_s + o.duration_s for o in p.outages
        ):
            self.dropped += 1
            return None
        truth = self.motion.pose(tm)
        pos = truth[:3] + noise[:3] * p.sigma_position_m
        att = truth[3:] + noise[3:] * p.sigma_angle_rad
        outlier = bool(u_out < p.outlier_probability)
        if outlier:
            norm = float(np.linalg.norm(direction)) or 1.0
            size = p.outlier_position_m
            if p.outlier_position_max_m is not None:
                size *= (p.outlier_position_max_m / p.outlier_position_m) ** u_size
            pos = pos + direction / norm * size
            att = att + signs * p.outlier_angle_rad
            self.outliers += 1
        td = tm + p.latency_s + u_jitter * p.latency_jitter_s
        return NavOutput(
            t_measured=tm,
            t_delivered=td,
            position=_quantise3(pos, p.quantum_position_m),
            attitude=_quantise3(att, p.quantum_angle_rad),
            outlier=outlier,
        )

    def _dvl_sample(self, tm: float, dvl: DvlParams) -> NavOutput:
        noise = self._dvl_rng.standard_normal(3)
        v = body_linear_velocity(self.motion.pose(tm), self.motion.velocity(tm))
        v = v + noise * dvl.sigma_mps + np.asarray(dvl.bias_mps)
        return NavOutput(
            t_measured=tm,
            t_delivered=tm + dvl.latency_s,
            velocity=_quantise3(v, dvl.quantum_mps),
        )

    def _push(self, out: NavOutput) -> None:
        heapq.heappush(self._pending, (out.t_delivered, next(self._order), out))

    def due(self, t: float) -> list[NavOutput]:
        """Every not yet returned sample with ``t_delivered ≤ t``, in delivery order."""
        if t < self._last_t:
            raise ValueError(f"due() time went backwards: {t} < {self._last_t}")
        self._last_t = t
        p = self.params
        # a fix can be delivered no earlier than its measurement time + latency
        while (tm := p.first_fix_s + self._pose_k / p.rate_hz) + p.latency_s <= t:
            self._pose_k += 1
            fix = self._pose_fix(tm)
            if fix is not None:
                self._push(fix)
        if p.dvl is not None:
            while (tm := p.first_fix_s + self._dvl_k / p.dvl.rate_hz) + p.dvl.latency_s <= t:
                self._dvl_k += 1
                self._push(self._dvl_sample(tm, p.dvl))
        out: list[NavOutput] = []
        while self._pending and self._pending[0][0] <= t:
            out.append(heapq.heappop(self._pending)[2])
        return out
