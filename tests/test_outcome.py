"""The compensation measured by what the arm achieves, and the return after a navigation gap.

Two ways the compensation did worse than none on the randomized suite
(``tools/bench_robustness.py``), even with a perfect prediction (``oracle``):
an arm too slow for the sea applies its correction late, and every short
navigation gap re-latched the world reference where the vehicle had drifted
to, so the tool stayed off by that drift for the rest of the run. A
harmonic-filter axis thrown off at start-up (a centre 0.8 m away at ω = 2 rad/s)
predicted swings of metres from fixes within ±6 cm.
"""

from __future__ import annotations

import dataclasses
import itertools
import math
from collections.abc import Callable, Sequence

import numpy as np
import pinocchio as pin
import pytest

from orion_daemon.config.model import Config
from orion_daemon.core.records import NavKind, NavSample
from orion_daemon.motion.controller import Controller
from orion_daemon.motion.outcome import OutcomeGain, scale_goal, twist_scale
from orion_daemon.motion.predict.kalman_axes import HarmonicAxis
from tests.harness import load_test_config
from tests.test_robust_compensation import COMP_DT, Q0, make_controller

MARGIN, FLOOR = 1.5, 0.1


@pytest.fixture(scope="module")
def cfg() -> Config:
    return load_test_config()


# ------------------------------------------------------------------ OutcomeGain


def _point_fk(q: Sequence[float]) -> pin.SE3:
    """The toy arms' kinematics: the tool sits at the first three "joints"."""
    return pin.SE3(np.eye(3), np.array(q[0:3]))


def _toy_arm(lag_s: float, duration_s: float = 60.0) -> tuple[float, float, float, OutcomeGain]:
    """A vehicle swaying 10 cm on x (6 s period); an arm whose tool follows the
    correction it is sent ``lag_s`` late. Returns the RMS of the tool's world
    deviation uncompensated, at full gain, with the outcome gain, and the gain."""
    gain = OutcomeGain(window_s=20.0, margin=MARGIN, floor=FLOOR, fade_s=5.0)
    w = 2.0 * math.pi / 6.0
    p0 = np.array([1.0, 0.0, -0.5])
    reference = pin.SE3(np.eye(3), p0)
    latched = pin.SE3.Identity()

    def d(t: float) -> float:
        return 0.1 * math.sin(w * t)

    sent: list[tuple[float, float]] = []  # (t, x-gain used)
    unc, full, ours = [], [], []
    t = 0.0
    while t < duration_s:
        g = gain.value(t)[0]
        sent.append((t, g))
        # What the arm does now: the correction sent lag_s ago.
        t_lag = t - lag_s
        g_lag = next((gi for ti, gi in reversed(sent) if ti <= t_lag + 1e-9), 1.0)
        tool_x = p0[0] - g_lag * d(t_lag)
        asked = (-d(t), 0.0, 0.0, 0.0)  # the full-gain correction, world x
        gain.record(t, (tool_x, p0[1], p0[2]), reference, latched, (g, 1.0, 1.0, 1.0), asked)
        if round(t / COMP_DT) % 10 == 0:  # a fix every 0.2 s
            gain.observe(t, pin.SE3(np.eye(3), np.array([d(t), 0.0, 0.0])), _point_fk)
        if t > 30.0:
            unc.append(d(t))
            full.append(d(t) - d(t_lag))
            ours.append(d(t) - g_lag * d(t_lag))
        t = round(t + COMP_DT, 9)

    def rms(xs: list[float]) -> float:
        return math.sqrt(sum(x * x for x in xs) / len(xs))

    return rms(unc), rms(full), rms(ours), gain


def test_an_arm_that_keeps_up_keeps_full_compensation() -> None:
    unc, full, ours, gain = _toy_arm(lag_s=0.1)
    assert gain.target[0] == 1.0
    assert ours == pytest.approx(full)
    assert ours < 0.2 * unc


def test_an_arm_too_late_for_the_sea_is_scaled_down_and_never_worse_than_none() -> None:
    """2 s late on a 6 s sway: full compensation leaves 1.7× the uncompensated
    deviation; any correction adds to it (k* < 0), so the channel is switched off."""
    unc, full, ours, gain = _toy_arm(lag_s=2.0)
    assert full > 1.5 * unc
    assert gain.target[0] == 0.0
    assert ours == pytest.approx(unc, rel=1e-9)
    # channels with nothing to correct stay at full compensation
    assert gain.target[1:] == (1.0, 1.0, 1.0)


def test_a_late_arm_settles_between_the_two() -> None:
    """0.9 s late (54° on the 6 s sway): full compensation helps a little, the
    gain settles where it helps more."""
    unc, full, ours, gain = _toy_arm(lag_s=0.9)
    assert full < unc
    assert FLOOR < gain.target[0] < 1.0
    assert ours < full


def test_a_later_arm_is_scaled_to_below_doing_nothing() -> None:
    """1.2 s late (72°): full compensation is worse than none (1.18×); scaled
    down, it is better than none again."""
    unc, full, ours, gain = _toy_arm(lag_s=1.2)
    assert full > 1.1 * unc
    assert FLOOR < gain.target[0] < 0.7
    assert ours < unc


def test_an_arm_that_does_not_move_leaves_the_gain_alone() -> None:
    """Feedback that never changes (an arm not following, or a test feeder):
    nothing achieved of a measurable correction is no evidence, and no
    division by it."""
    gain = OutcomeGain(window_s=20.0, margin=MARGIN, floor=FLOOR, fade_s=5.0)
    reference = pin.SE3(np.eye(3), np.array([1.0, 0.0, -0.5]))

    t = 0.0
    while t < 40.0:
        d = 0.1 * math.sin(t)
        gain.record(t, (1.0, 0.0, -0.5), reference, pin.SE3.Identity(), (1, 1, 1, 1), (-d, 0, 0, 0))
        if round(t / COMP_DT) % 10 == 0:
            assert gain.observe(t, pin.SE3(np.eye(3), np.array([d, 0.0, 0.0])), _point_fk)
        t = round(t + COMP_DT, 9)
    assert gain.target == (1.0, 1.0, 1.0, 1.0)


def _overshooting_arm(gain_of_t: Callable[[float], float]) -> OutcomeGain:
    """An arm that moves 3× the x correction it is sent, at once, while the x gain
    it is sent follows ``gain_of_t``; 16 s, a fix every 0.2 s."""
    gain = OutcomeGain(window_s=10.0, margin=MARGIN, floor=FLOOR, fade_s=5.0)
    p0 = np.array([1.0, 0.0, -0.5])
    reference = pin.SE3(np.eye(3), p0)

    t = 0.0
    while t < 16.0:
        d = 0.1 * math.sin(2.0 * math.pi * t / 6.0)
        g = gain_of_t(t)
        tool = (p0[0] - 3.0 * g * d, p0[1], p0[2])
        gain.record(t, tool, reference, pin.SE3.Identity(), (g, 1.0, 1.0, 1.0), (-d, 0, 0, 0))
        if round(t / COMP_DT) % 10 == 0:
            gain.observe(t, pin.SE3(np.eye(3), np.array([d, 0.0, 0.0])), _point_fk)
        t = round(t + COMP_DT, 9)
    return gain


def test_a_channel_whose_gain_is_moving_is_not_observed() -> None:
    """The arm's position answers the gain of a servo lag before: a fix while the
    gain moves is no evidence of the arm's outcome per unit gain (divided by
    the gain of the moment, a falling gain reads as an overshooting arm and
    drives the gain down further). Steady, the same overshoot is measured
    (k* = 1/3, target = margin·k*); falling by 0.05 per second, it is not."""
    steady = _overshooting_arm(lambda t: 1.0)
    assert steady.target[0] == pytest.approx(MARGIN / 3.0, rel=0.02)
    falling = _overshooting_arm(lambda t: 1.0 - 0.05 * t)
    assert falling.target[0] == 1.0
    assert falling.observations == steady.observations  # the other channels still are


def test_scale_goal_scales_per_world_axis() -> None:
    reference = pin.SE3(np.eye(3), np.array([1.0, 0.0, -0.5]))
    correction = pin.SE3(pin.rpy.rpyToMatrix(0.0, 0.0, 0.2), np.array([0.1, 0.2, 0.3]))
    goal = correction * reference
    worldRarm = pin.rpy.rpyToMatrix(0.0, 0.0, math.pi / 2)  # arm x = world y
    assert scale_goal(goal, reference, worldRarm, (1, 1, 1, 1)).isApprox(goal, 1e-12)
    assert scale_goal(goal, reference, worldRarm, (0, 0, 0, 0)).isApprox(reference, 1e-12)
    half = scale_goal(goal, reference, worldRarm, (1.0, 0.0, 1.0, 0.5))
    delta_w = worldRarm @ (goal.translation - reference.translation)
    got_w = worldRarm @ (half.translation - reference.translation)
    assert got_w == pytest.approx([delta_w[0], 0.0, delta_w[2]], abs=1e-12)
    angle = np.linalg.norm(pin.log3(half.rotation @ reference.rotation.T))
    assert angle == pytest.approx(0.1, abs=1e-12)
    S = twist_scale(worldRarm, (1.0, 0.0, 1.0, 0.5))
    v_arm = np.array([1.0, 0.0, 0.0, 0.0, 0.0, 1.0])  # arm x = world y: removed
    assert S @ v_arm == pytest.approx([0.0, 0.0, 0.0, 0.0, 0.0, 0.5], abs=1e-12)


# ------------------------------------------------------------ navigation gaps


def drift(t: float) -> tuple[float, ...]:
    """5 cm/s of steady surge with a 10 cm sway: the vehicle is elsewhere after a gap."""
    return (0.05 * t, 0.1 * math.sin(0.8 * t), 0.0, 0.0, 0.0, 0.01 * math.sin(0.5 * t))


def _gap_run(ctl: Controller, gap: tuple[float, float], end: float) -> list[np.ndarray]:
    targets: list[np.ndarray] = []
    next_fix = 0.0
    now = 0.0
    engaged = False
    while now < end:
        fresh = not gap[0] <= now < gap[1]
        if now >= next_fix - 1e-9:
            if fresh:
                pose = drift(next_fix)
                ctl.nav_in(NavSample(next_fix, NavKind.POSE, (0, 1, 2), pose[0:3]))
                ctl.nav_in(NavSample(next_fix, NavKind.POSE, (3, 4, 5), pose[3:6]))
            next_fix += 0.2
        ctl.predictor_tick(now, nav_fresh=fresh)
        if not engaged and now >= 3.0:
            assert ctl.engage(now, Q0, np.zeros(6), hold=True)
            engaged = True
        if engaged:
            ctl.compensation_tick(now, Q0, nav_fresh=fresh)
            if now < gap[0]:
                # the world reference held before the gap (the engage glide is over by then)
                latched = ctl.compensator.latched
            assert ctl.target is not None
            targets.append(np.array(ctl.target.q))
        now = round(now + COMP_DT, 9)
    ctl.engaged_latch = latched  # type: ignore[attr-defined]
    return targets


def test_after_a_short_gap_the_compensation_glides_back_to_its_world_reference(
    cfg: Config,
) -> None:
    """A 2 s navigation gap (the fade completes) while the vehicle surges 10 cm:
    the compensation comes back to the world pose it held, not to a new one
    where the vehicle drifted, at the configured glide speed, with no jump."""
    ctl = make_controller(cfg)
    targets = _gap_run(ctl, (6.0, 8.0), 16.0)
    assert ctl.resumed == 1
    assert not ctl.snapshot(16.0)["gliding"]
    before = ctl.engaged_latch  # type: ignore[attr-defined]
    after = ctl.compensator.latched
    assert after is not None
    assert np.linalg.norm(after.translation - before.translation) < 1e-9
    steps = [float(np.abs(b - a).max()) for a, b in itertools.pairwise(targets)]
    assert max(steps) < 0.012, max(steps)


def test_after_a_long_gap_the_compensation_latches_anew(cfg: Config) -> None:
    ctl = make_controller(cfg, resume_s=1.0)
    _gap_run(ctl, (6.0, 8.0), 12.0)
    assert ctl.resumed == 0
    before = ctl.engaged_latch  # type: ignore[attr-defined]
    after = ctl.compensator.latched
    assert after is not None
    # latched where the vehicle was on return: ~5 s of 5 cm/s further on
    assert np.linalg.norm(after.translation - before.translation) > 0.15


def test_an_operator_relatch_cancels_the_return(cfg: Config) -> None:
    ctl = make_controller(cfg)
    _gap_run(ctl, (6.0, 8.0), 8.5)
    assert ctl.snapshot(8.5)["gliding"]
    assert ctl.relatch()
    assert not ctl.snapshot(8.5)["gliding"]


# ------------------------------------------------------------ harmonic filter


def test_a_centre_far_off_at_a_high_frequency_is_pulled_in() -> None:
    """|w·(c − p)| is the model's acceleration: bounded by what a vehicle can do."""
    ax = HarmonicAxis(1e-5, 3e-5, 1e-3, 4.0, 1.0, a_max=1.0)
    ax.start(0.0, 0.0, (1e-4, 1.0, 1.0, 1.0))
    ax.x = [0.0, -1.4, -0.84, 4.0]  # the state seen in the suite
    ax.clamp()
    assert ax.x[2] == pytest.approx(-0.25)
    assert abs(ax.x[3] * (ax.x[2] - ax.x[0])) <= 1.0 + 1e-12
    ax.x = [0.0, 0.0, -0.84, 0.01]  # slow motion about a far centre: allowed
    ax.clamp()
    assert ax.x[2] == -0.84


def test_a_filter_refused_by_its_own_fixes_starts_over(cfg: Config) -> None:
    """After max_consecutive_outliers refusals the axis restarts at the fix at
    rest instead of keeping the motion that made it refuse them."""
    from orion_daemon.motion.predict.kalman import KalmanPredictor

    params = dataclasses.replace(cfg.predictor.kalman, max_consecutive_outliers=3)
    k = KalmanPredictor(params)
    for j in range(20):
        k.update(NavSample(0.2 * j, NavKind.POSE, (0, 1, 2, 3, 4, 5), (0.0,) * 6))
    k._axes[0].x[1] = 2.0  # thrown off: 2 m/s that the fixes do not show
    results = [k.update(NavSample(4.0 + 0.2 * j, NavKind.POSE, (0,), (0.0,))) for j in range(4)]
    assert results[-1]
    assert k._axes[0].x[1] == 0.0
    assert k.predict(5.0).pose[0] == pytest.approx(0.0, abs=1e-9)


# ------------------------------------------------------------ engaging


@dataclasses.dataclass
class EngageRun:
    t0: float
    first: pin.SE3  # the latch made at engage
    targets: list[np.ndarray]


def _engage_run(
    ctl: Controller, noise_m: float, t_engage: float, end: float, seed: int = 7
) -> EngageRun:
    """The drift above, 5 Hz fixes with ``noise_m`` of position noise (seeded)."""
    rng = np.random.default_rng(seed)
    next_fix = 0.0
    now = 0.0
    run: EngageRun | None = None
    while now < end:
        if now >= next_fix - 1e-9:
            pose = drift(next_fix)
            noisy = tuple(p + noise_m * float(rng.standard_normal()) for p in pose[0:3])
            ctl.nav_in(NavSample(next_fix, NavKind.POSE, (0, 1, 2), noisy))
            ctl.nav_in(NavSample(next_fix, NavKind.POSE, (3, 4, 5), pose[3:6]))
            next_fix += 0.2
        ctl.predictor_tick(now, nav_fresh=True)
        if run is None and now >= t_engage:
            assert ctl.engage(now, Q0, np.zeros(6), hold=True)
            assert ctl.compensator.latched is not None
            run = EngageRun(now, pin.SE3(ctl.compensator.latched), [])
        if run is not None:
            ctl.compensation_tick(now, Q0, nav_fresh=True)
            assert ctl.target is not None
            run.targets.append(np.array(ctl.target.q))
        now = round(now + COMP_DT, 9)
    assert run is not None
    return run


def _position(t: float) -> np.ndarray:
    return np.array(drift(t)[0:3])


def test_engaging_holds_the_tool_where_it_was_without_a_step(cfg: Config) -> None:
    """Exact fixes: the latch starts at the prediction, a lookahead ahead of the
    vehicle (no step), and glides to the vehicle's pose at the engage instant:
    the tool is held where it was, not a lookahead's worth of motion further on."""
    ctl = make_controller(cfg)
    run = _engage_run(ctl, 0.0, 3.0, 6.0)
    latched = ctl.compensator.latched
    assert latched is not None
    assert not ctl.snapshot(6.0)["gliding"]
    assert ctl.resumed == 0  # an engage glide is not a resume
    h = 1e-6
    velocity = (_position(run.t0 + h) - _position(run.t0 - h)) / (2 * h)
    ahead = _position(run.t0) + velocity * ctl.predictor.lookahead_s  # x +7.5 mm, y -8.9 mm
    assert run.first.translation == pytest.approx(ahead, abs=0.001)
    assert latched.translation == pytest.approx(_position(run.t0), abs=0.001)
    steps = [float(np.abs(b - a).max()) for a, b in itertools.pairwise(run.targets)]
    assert max(steps) < 0.005, max(steps)


@pytest.mark.parametrize("noise_m", [0.003, 0.01])
def test_on_noisy_fixes_the_engage_reference_is_nearer_the_vehicle(
    cfg: Config, noise_m: float
) -> None:
    """Noisy fixes, 8 seeds and engage instants: the prediction latched at engage
    is off by the lookahead's motion and its own error for as long as the latch
    stands; the glide's end, the predictor's estimate of the vehicle at the
    engage instant refined by the fixes after it, is much nearer (3.0 against
    13.4 mm at 3 mm of noise, 7.0 against 30.5 mm at 10 mm, means over 12 seeds)."""
    errors: dict[bool, list[float]] = {False: [], True: []}
    for seed in range(8):
        for latch_at_now in (False, True):
            ctl = make_controller(cfg, latch_at_now=latch_at_now)
            run = _engage_run(ctl, noise_m, 3.0 + 0.07 * seed, 6.0, seed)
            latched = ctl.compensator.latched
            assert latched is not None
            err = float(np.linalg.norm(latched.translation - _position(run.t0)))
            errors[latch_at_now].append(err)
    assert np.mean(errors[True]) < 0.5 * np.mean(errors[False]), errors


def test_engaging_without_latch_at_now_holds_the_prediction(cfg: Config) -> None:
    ctl = make_controller(cfg, latch_at_now=False)
    run = _engage_run(ctl, 0.0, 3.0, 5.0)
    latched = ctl.compensator.latched
    assert latched is not None
    assert latched.isApprox(run.first, 1e-12)
