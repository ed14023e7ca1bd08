"""Compensation that never drives the arm open-loop and never jumps.

Two failures seen on motion and sensors the shipped config was not tuned for:
the output stage extrapolating a frozen target along its last feed-forward
for as long as the target stayed frozen (seconds), and a restarting predictor
switching the compensation without a fade. Both are reproduced here on the
controller itself, with the shipped configuration.
"""

from __future__ import annotations

import dataclasses
import itertools
import math

import numpy as np
import pytest

from orion_daemon.config.model import Config
from orion_daemon.core.records import NavKind, NavSample
from orion_daemon.motion.compensation import pose6_to_se3
from orion_daemon.motion.controller import Controller, IkTarget
from orion_daemon.motion.kinematics import arm_kinematics
from orion_daemon.motion.predict.base import Prediction
from orion_daemon.motion.predict.scorer import ResidualScorer
from orion_daemon.motion.quality import AxisGain
from tests.harness import load_test_config

Q0 = np.array([0.0, 0.5, -0.7, 0.0, 0.7, 0.0])  # the scenarios' working pose
COMMAND_DT = 0.01
COMP_DT = 0.02


@pytest.fixture(scope="module")
def cfg() -> Config:
    return load_test_config()


def make_controller(cfg: Config, **comp: object) -> Controller:
    params = dataclasses.replace(cfg.compensation, **comp)  # type: ignore[arg-type]
    params.check()
    mount = cfg.arm.mount
    return Controller(
        arm_kinematics(cfg),
        cfg.arm.joints,
        pose6_to_se3((*mount.xyz, *mount.rpy)),
        cfg.predictor,
        params,
        COMMAND_DT,
        COMP_DT,
    )


@pytest.mark.parametrize("output", ["ruckig", "proportional"])
def test_a_frozen_target_with_feedforward_is_not_followed_open_loop(
    cfg: Config, output: str
) -> None:
    """A target that stops being refreshed (predictor restarting for 2.4 s) while
    carrying a feed-forward velocity: the joints stop near it instead of running
    on at that velocity for the whole 2.4 s (shoulder 0.1 rad/s: 0.24 rad)."""
    ctl = make_controller(cfg, output=output)
    ctl.reset_output(Q0, np.zeros(6))
    v_ff = (0.0, 0.1, -0.1, 0.0, 0.1, 0.0)
    ctl.target = IkTarget(0.0, tuple(Q0.tolist()), v_ff, (0.0,) * 6, False, True)
    now = 0.0
    steps = []
    while now < 2.4:
        now += COMMAND_DT
        steps.append(ctl.output_tick(now))
    h_max = ctl.params.max_extrapolation_periods * COMP_DT
    hold = Q0 + np.array(v_ff) * h_max
    # Open-loop it would have run 0.24 rad; bounded, no step ever gets further
    # from the start than the held point plus the braking distance of the
    # speed reached meanwhile, and the arm settles at the held point.
    furthest = max(float(np.abs(np.array(s.q) - Q0).max()) for s in steps)
    assert furthest < 0.02, furthest
    assert float(np.abs(np.array(steps[-1].q) - hold).max()) < 2e-3
    assert max(abs(v) for v in steps[-1].v) < 2e-3


def vehicle(t: float) -> tuple[float, ...]:
    """A 20 cm sway at 0.2 m/s peak with a little heave; no rotation."""
    w = 1.0
    return (0.2 * math.sin(w * t), 0.05 * math.sin(0.7 * w * t), 0.0, 0.0, 0.0, 0.0)


def feed(ctl: Controller, t: float) -> None:
    pose = vehicle(t)
    ctl.nav_in(NavSample(t, NavKind.POSE, (0, 1, 2), pose[0:3]))
    ctl.nav_in(NavSample(t, NavKind.POSE, (3, 4, 5), pose[3:6]))


def test_a_predictor_restart_fades_the_compensation_instead_of_jumping(cfg: Config) -> None:
    """The predictor restarts while navigation stays fresh (it forgets its
    estimate and needs fixes again): the compensation fades out from the last
    good prediction and back in; the arm target never jumps."""
    ctl = make_controller(cfg)
    fix_period = 0.2
    next_fix = 0.0
    now = 0.0
    targets: list[tuple[float, np.ndarray]] = []
    blends: list[float] = []
    engaged = False
    restarted = False
    while now < 12.0:
        if now >= next_fix - 1e-9:
            feed(ctl, next_fix)
            next_fix += fix_period
        ctl.predictor_tick(now, nav_fresh=True)
        if not engaged and now >= 2.0:
            assert ctl.engage(now, Q0, np.zeros(6), hold=True)
            engaged = True
        if engaged and not restarted and now >= 6.0:
            ctl.predictor.reset()  # an axis restart, for every axis at once
            restarted = True
        if engaged:
            ctl.compensation_tick(now, Q0, nav_fresh=True)
            assert ctl.target is not None
            targets.append((now, np.array(ctl.target.q)))
            blends.append(ctl.blend.value(now))
        now = round(now + COMP_DT, 9)
    after = [b for (t, _), b in zip(targets, blends, strict=True) if t > 6.0]
    assert min(after) < 0.5  # it faded
    assert blends[-1] == 1.0  # and came back
    steps = [float(np.abs(b - a).max()) for (_, a), (_, b) in itertools.pairwise(targets)]
    # The vehicle itself moves the target by up to ~3 mrad per 20 ms here; the
    # restart (a 3 cm prediction step, 12 cm of motion missed while not ready)
    # adds no step of its own.
    assert max(steps) < 0.012, max(steps)


def pose_fix(t: float, x: float) -> NavSample:
    return NavSample(t, NavKind.POSE, (0, 1, 2), (x, 0.0, 0.0))


def scored(
    motion: list[float], predicted: list[float], noise: list[float] | None = None
) -> ResidualScorer:
    """A scorer fed 5 Hz fixes of x = motion (+ noise) and predictions x = predicted."""
    s = ResidualScorer(window_s=10.0)
    zero = (0.0,) * 6
    for k, (d, p) in enumerate(zip(motion, predicted, strict=True)):
        t = 0.2 * k
        s.record(Prediction(t, (p, 0.0, 0.0, 0.0, 0.0, 0.0), zero, zero))
        s.score(pose_fix(t, d + (noise[k] if noise else 0.0)))
    return s


def test_trust_is_the_least_squares_gain_of_the_prediction() -> None:
    """The trust gain is what minimises the tool's mean square about the latch:
    a prediction that overshoots the motion 1.5× is scaled by 1/1.5, an
    unrelated one is switched off, and sensor noise (half the motion) does not
    lower the trust in a prediction that is right."""
    rng = np.random.default_rng(3)
    d = [0.1 * math.sin(0.2 * k) for k in range(50)]  # x: 7 cm RMS of motion
    anchor = (0.0,) * 6
    k, se = scored(d, [1.5 * x for x in d]).regression(anchor)[0]
    assert k == pytest.approx(1 / 1.5)
    assert se < 1e-9  # an exact fit
    unrelated = [0.1 * math.sin(0.2 * k + math.pi / 2) for k in range(50)]
    assert abs(scored(d, unrelated).regression(anchor)[0][0]) < 0.2
    noise = list(rng.normal(0.0, 0.035, 50))
    k, se = scored(d, d, noise).regression(anchor)[0]
    assert k == pytest.approx(1.0, abs=0.2)
    assert 0.0 < se < 0.2
    # an axis never scored has no estimate
    assert all(math.isnan(k) for k, _ in scored(d, d).regression(anchor)[1:])
    # at k* the mean square left is below doing nothing, and back to it at 2k*
    p = [1.5 * x for x in d]
    k = scored(d, p).regression(anchor)[0][0]

    def ms(g: float) -> float:
        return sum((x - g * y) ** 2 for x, y in zip(d, p, strict=True))

    assert ms(k) < ms(0.0)
    assert ms(2 * k) == pytest.approx(ms(0.0))


def test_trust_waits_for_half_a_window_of_fixes() -> None:
    """A filter's first seconds give no estimate (the gain keeps its target)."""
    d = [0.1 * math.sin(0.2 * k) for k in range(50)]
    anchor = (0.0,) * 6
    assert math.isnan(scored(d[:20], [0.3 * x for x in d[:20]]).regression(anchor)[0][0])
    assert scored(d[:30], [0.3 * x for x in d[:30]]).regression(anchor)[0][0] == pytest.approx(
        1 / 0.3
    )


def test_trust_falls_towards_no_compensation_when_the_prediction_is_as_bad_as_the_motion() -> None:
    """An axis whose prediction is no better than no prediction is scaled down
    to its least-squares gain, never past it, and only as fast as a fade allows."""
    gain = AxisGain(margin=1.5, fade_s=1.0)
    nan = (math.nan, math.nan)
    gain.retarget([(0.3, 0.0), nan, nan, nan, nan, nan])
    assert gain.target[0] == 1.0  # no latch yet: nothing to scale
    gain.anchor((0.0,) * 6)
    gain.retarget([(0.95, 0.1), nan, nan, nan, nan, nan])  # cannot be told from 1
    assert gain.target[0] == 1.0
    gain.retarget([(0.85, 0.05), nan, nan, nan, nan, nan])  # it can
    assert gain.target[0] == pytest.approx(0.9)
    gain.retarget([(0.2, 0.3), nan, nan, nan, nan, nan])  # never past 1.5·k*
    assert gain.target[0] == pytest.approx(0.3)
    gain.retarget([(-0.3, 0.1), nan, nan, nan, nan, nan])  # anti-correlated: off
    assert gain.target[0] == 0.0
    gain.retarget([(0.35, 0.05), nan, nan, nan, nan, nan])
    g = gain.target[0]
    assert g == pytest.approx(0.4)
    # axes never scored keep their trust
    assert gain.target[1:] == (1.0,) * 5
    # the value follows at no more than 1/fade_s per second
    assert gain.value(10.0)[0] == 1.0
    assert gain.value(10.1)[0] == pytest.approx(0.9)
    assert gain.value(20.0)[0] == pytest.approx(g)
