"""Offline evaluation of the vehicle-motion predictors on known trajectories.

Used by the tests and to reproduce the predictor defaults' tuning, e.g.::

    evaluate(make_predictor(cfg), circle(0.2, 0.1), 5.0, 1.0, 0.003, seed=1)

replays a known trajectory through a predictor and scores its prediction
``horizon_s`` ahead. Not part of the daemon: nothing in ``orion_daemon``
imports it.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Protocol

import numpy as np
import pinocchio as pin

from orion_daemon.config.motion import PaperParams
from orion_daemon.core.records import ANGULAR_AXES, NavKind, NavSample
from orion_daemon.motion.predict import N_AXES, PaperPredictor, Predictor

_IS_ANGLE = tuple(i in ANGULAR_AXES for i in range(N_AXES))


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
            rot = pin.rpy.rpyToMatrix(pose[3], pose[4], pose[5]).tolist()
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
