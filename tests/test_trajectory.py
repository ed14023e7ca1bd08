"""Jerk-limited joint trajectory: limits hold whatever the targets, targets are reached."""

from __future__ import annotations

import itertools
import math
from collections.abc import Sequence

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from ruckig import (
    ControlInterface,
    InputParameter,
    OutputParameter,
    Result,
    Ruckig,
    RuckigError,
    Trajectory,
)

from orion_daemon.config.limits import JointLimit
from orion_daemon.motion.trajectory import (
    FEED_FORWARD_DROPPED,
    POSITION_LIMIT_BRAKE,
    POSITION_TOLERANCE,
    REJECTED_TARGET,
    RELATIVE_TOLERANCE,
    STOPPED,
    STOPPING,
    UNSYNCHRONIZED,
    JointTrajectory,
    TrajectoryStep,
    max_stoppable_speed,
    stopping_distance,
)

D = math.radians
# Orion 7P position and velocity limits (facts file); acceleration and jerk are
# plausible test values.
LIMITS = (
    JointLimit("azimuth", -D(60), D(60), 0.17, 0.5, 2.0),
    JointLimit("shoulder", -D(90), D(90), 0.17, 0.5, 2.0),
    JointLimit("elbow", -D(90), D(60), 0.13, 0.5, 2.0),
    JointLimit("roll", -D(135), D(135), 0.085, 0.5, 2.0),
    JointLimit("pitch", -D(90), D(90), 0.26, 0.5, 2.0),
    JointLimit("wrist", -D(360), D(360), 0.15, 0.5, 2.0),
)
N = len(LIMITS)
RATES_HZ = (100.0, 500.0)
# Results of a tick that followed the target (ok and not braking).
TRACKING = {"Working", "Finished", FEED_FORWARD_DROPPED, UNSYNCHRONIZED}


class LimitChecker:
    """Asserts every output is inside the limits and the jerk between ticks too."""

    def __init__(self, dt: float, first: tuple[Sequence[float], ...]) -> None:
        self.dt = dt
        self.prev_a = list(first[2])
        self.worst_jerk_ratio = 0.0

    def check(self, step: TrajectoryStep) -> None:
        rel = 1.0 + RELATIVE_TOLERANCE
        for i, lim in enumerate(LIMITS):
            q, v, a = step.q[i], step.v[i], step.a[i]
            assert all(math.isfinite(x) for x in (q, v, a)), step
            assert lim.min - POSITION_TOLERANCE <= q <= lim.max + POSITION_TOLERANCE, (i, step)
            assert abs(v) <= lim.velocity * rel, (i, step)
            assert abs(a) <= lim.acceleration * rel, (i, step)
            jerk = abs(a - self.prev_a[i]) / self.dt
            assert jerk <= lim.jerk * rel, (i, jerk, step)
            self.worst_jerk_ratio = max(self.worst_jerk_ratio, jerk / lim.jerk)
        self.prev_a = list(step.a)


def make(rate_hz: float, q0: Sequence[float] | None = None) -> JointTrajectory:
    tj = JointTrajectory(LIMITS, 1.0 / rate_hz)
    tj.reset([0.0] * N if q0 is None else q0)
    return tj


def run_until_rest_at(
    tj: JointTrajectory, target: Sequence[float], seconds: float
) -> list[TrajectoryStep]:
    checker = LimitChecker(tj.dt, tj.state)
    steps = []
    for _ in range(math.ceil(seconds / tj.dt)):
        step = tj.step(target)
        checker.check(step)
        steps.append(step)
        if step.result == "Finished":
            break
    return steps


# --- limits hold, whatever comes in -------------------------------------------------

finite_or_not = st.one_of(
    st.floats(-12.0, 12.0, allow_nan=False),
    st.sampled_from([math.nan, math.inf, -math.inf, 1e300, -1e300]),
)


Segment = tuple[list[float], list[float] | None, list[float] | None, int]


@st.composite
def target_sequences(draw: st.DrawFn) -> list[Segment]:
    """(target q, v or None, a or None, ticks to hold it) segments; wild on purpose."""
    segments = []
    for _ in range(draw(st.integers(1, 12))):
        far = draw(st.booleans())
        q = [
            draw(finite_or_not)
            if far
            else draw(st.floats(lim.min - 0.2, lim.max + 0.2, allow_nan=False))
            for lim in LIMITS
        ]
        v: list[float] | None = None
        if draw(st.booleans()):
            v = [
                draw(st.floats(-3.0 * lim.velocity, 3.0 * lim.velocity, allow_nan=False))
                for lim in LIMITS
            ]
            if draw(st.integers(0, 9)) == 0:
                v[draw(st.integers(0, N - 1))] = math.nan
        a: list[float] | None = None
        if draw(st.booleans()):
            a = [
                draw(st.floats(-3.0 * lim.acceleration, 3.0 * lim.acceleration, allow_nan=False))
                for lim in LIMITS
            ]
        segments.append((q, v, a, draw(st.sampled_from([1, 1, 2, 5, 40, 200]))))
    return segments


@st.composite
def start_states(draw: st.DrawFn) -> tuple[list[float], list[float], list[float]]:
    q = [draw(st.floats(lim.min, lim.max)) for lim in LIMITS]
    v = [draw(st.floats(-lim.velocity, lim.velocity)) for lim in LIMITS]
    a = [draw(st.floats(-lim.acceleration, lim.acceleration)) for lim in LIMITS]
    return q, v, a


@pytest.mark.parametrize("rate_hz", RATES_HZ)
@settings(max_examples=60, deadline=None)
@given(start=start_states(), segments=target_sequences())
def test_outputs_stay_within_limits_for_any_targets(
    rate_hz: float,
    start: tuple[list[float], list[float], list[float]],
    segments: list[Segment],
) -> None:
    tj = JointTrajectory(LIMITS, 1.0 / rate_hz)
    tj.reset(*start)
    checker = LimitChecker(tj.dt, tj.state)
    for q, v, a, ticks in segments:
        finite = all(math.isfinite(x) for x in (*q, *(v or ()), *(a or ())))
        for _ in range(ticks):
            step = tj.step(q, v, a)
            checker.check(step)
            if not finite:
                assert not step.ok
                assert step.result == REJECTED_TARGET
            else:
                assert step.ok == (not step.result.startswith("Error")), step
                if any(not lim.min <= x <= lim.max for x, lim in zip(q, LIMITS, strict=True)):
                    assert step.clamped


@pytest.mark.parametrize("rate_hz", RATES_HZ)
def test_jumping_target_every_tick_between_the_limits(rate_hz: float) -> None:
    """Bang-bang targets at opposite limits, flipping each tick, with full feed-forward."""
    tj = make(rate_hz)
    checker = LimitChecker(tj.dt, tj.state)
    lows = [lim.min - 1.0 for lim in LIMITS]
    highs = [lim.max + 1.0 for lim in LIMITS]
    for k in range(int(30 * rate_hz)):
        # Flip slowly enough for the joints to get near the limits, then fast.
        phase = (k // 50) % 2 if k < 15 * rate_hz else k % 2
        q = highs if phase else lows
        v = [(1.0 if phase else -1.0) * lim.velocity for lim in LIMITS]
        step = tj.step(q, v)
        checker.check(step)
        assert step.clamped
    # It did push on the jerk limit, so the check above had something to check.
    assert checker.worst_jerk_ratio > 0.99


# --- targets are reached ------------------------------------------------------------


@st.composite
def moves(draw: st.DrawFn) -> tuple[list[float], list[float]]:
    """A start and a target inside the limits, each joint moving up to 1 rad."""
    start = [draw(st.floats(lim.min, lim.max)) for lim in LIMITS]
    target = [
        lim.clamp(q0 + draw(st.floats(-1.0, 1.0))) for q0, lim in zip(start, LIMITS, strict=True)
    ]
    return start, target


@pytest.mark.parametrize("rate_hz", RATES_HZ)
@settings(max_examples=15, deadline=None)
@given(move=moves())
def test_reaches_a_reachable_target(rate_hz: float, move: tuple[list[float], list[float]]) -> None:
    start, target = move
    tj = make(rate_hz, start)
    # Slowest move: 1 rad of roll at 0.085 rad/s, plus ramps.
    steps = run_until_rest_at(tj, target, seconds=20.0)
    last = steps[-1]
    assert last.result == "Finished"
    assert all(s.ok and not s.clamped for s in steps)
    for i in range(N):
        assert last.q[i] == pytest.approx(target[i], abs=1e-9)
        assert last.v[i] == pytest.approx(0.0, abs=1e-9)
        assert last.a[i] == pytest.approx(0.0, abs=1e-9)
    # And it stays there.
    again = tj.step(target)
    assert again.q == pytest.approx(last.q, abs=1e-12)
    assert again.result == "Finished"


@pytest.mark.parametrize("rate_hz", RATES_HZ)
def test_target_outside_the_limits_ends_exactly_at_the_limit(rate_hz: float) -> None:
    tj = make(rate_hz)
    far = [lim.max + 5.0 for lim in LIMITS]
    steps = run_until_rest_at(tj, far, seconds=100.0)
    assert steps[-1].result == "Finished"
    assert all(s.clamped for s in steps)
    for i, lim in enumerate(LIMITS):
        assert steps[-1].q[i] == pytest.approx(lim.max, abs=1e-9)
        assert max(s.q[i] for s in steps) <= lim.max + POSITION_TOLERANCE


def track_sinusoid(rate_hz: float, *, with_v: bool, with_a: bool) -> float:
    """Max tracking error over the last 8 s (a period) of 16 s of a sinusoid on every joint."""
    tj = make(rate_hz)
    checker = LimitChecker(tj.dt, tj.state)
    amplitude, omega = 0.05, 2.0 * math.pi / 8.0  # ~5 cm at the tip, 8 s period
    worst = 0.0
    for k in range(int(16 * rate_hz)):
        t = (k + 1) * tj.dt
        q = [0.1 + amplitude * math.sin(omega * t)] * N
        v = [amplitude * omega * math.cos(omega * t)] * N
        a = [-amplitude * omega**2 * math.sin(omega * t)] * N
        step = tj.step(q, v if with_v else None, a if with_a else None)
        checker.check(step)
        assert step.ok, step
        assert step.result in TRACKING, step
        if t > 8.0:
            worst = max(worst, *(abs(x - y) for x, y in zip(step.q, q, strict=True)))
    return worst


@pytest.mark.parametrize("rate_hz", RATES_HZ)
def test_feed_forward_improves_tracking_of_a_moving_target(rate_hz: float) -> None:
    position_only = track_sinusoid(rate_hz, with_v=False, with_a=False)
    with_velocity = track_sinusoid(rate_hz, with_v=True, with_a=False)
    with_acceleration = track_sinusoid(rate_hz, with_v=True, with_a=True)
    # Position only lags by ~v·(plan horizon): millimetres of joint angle.
    assert 1e-3 < position_only < 1e-2
    assert with_velocity < position_only
    # With the full target state every plan starts on the curve: no bursts.
    assert with_acceleration < 5e-4
    assert with_acceleration < 0.2 * with_velocity


@pytest.mark.parametrize("rate_hz", RATES_HZ)
def test_stale_target_with_feed_forward_does_not_coast_on(rate_hz: float) -> None:
    """The same (q, v) repeated: reach it, then come back to rest there, not run away."""
    tj = make(rate_hz)
    checker = LimitChecker(tj.dt, tj.state)
    q = [0.2] * N
    v = [0.05] * N
    steps = []
    for _ in range(int(20 * rate_hz)):
        step = tj.step(q, v)
        checker.check(step)
        steps.append(step)
    last = steps[-1]
    assert last.result == "Finished"
    for i in range(N):
        assert last.q[i] == pytest.approx(0.2, abs=1e-9)
        assert last.v[i] == pytest.approx(0.0, abs=1e-12)
    # It did pass through the target at speed once (the feed-forward was used).
    assert any(s.result == "Finished" and s.v[0] > 0.04 for s in steps)


@pytest.mark.parametrize("rate_hz", RATES_HZ)
def test_feed_forward_into_a_limit_is_cut(rate_hz: float) -> None:
    """At the upper limit, a target velocity pushing outwards is cut to zero."""
    tj = make(rate_hz, [lim.max for lim in LIMITS])
    checker = LimitChecker(tj.dt, tj.state)
    push = [lim.velocity for lim in LIMITS]
    for _ in range(int(5 * rate_hz)):
        step = tj.step([lim.max for lim in LIMITS], push)
        checker.check(step)
        assert step.clamped
        assert step.q == pytest.approx([lim.max for lim in LIMITS], abs=POSITION_TOLERANCE)
        assert step.v == pytest.approx([0.0] * N, abs=1e-12)


@pytest.mark.parametrize("rate_hz", RATES_HZ)
def test_target_racing_towards_a_limit_stops_inside(rate_hz: float) -> None:
    """Target running into the limit, feed-forward still pushing outwards: stops in time."""
    start = [lim.max - 0.3 for lim in LIMITS]
    tj = make(rate_hz, start)
    checker = LimitChecker(tj.dt, tj.state)
    for k in range(int(15 * rate_hz)):
        t = k * tj.dt
        q = [
            min(lim.max - 0.01, q0 + 0.5 * lim.velocity * t)
            for q0, lim in zip(start, LIMITS, strict=True)
        ]
        v = [lim.velocity for lim in LIMITS]
        step = tj.step(q, v)
        checker.check(step)
        assert step.ok
    for i, lim in enumerate(LIMITS):
        assert tj.state[0][i] == pytest.approx(lim.max - 0.01, abs=1e-9)
        assert tj.state[1][i] == pytest.approx(0.0, abs=1e-12)


@pytest.mark.parametrize("rate_hz", RATES_HZ)
@pytest.mark.parametrize("gap", [0.0, 1e-4, 0.002, 0.02])
def test_target_accelerating_out_of_a_limit_is_held_inside(rate_hz: float, gap: float) -> None:
    """Target state just inside the limit, moving and accelerating outwards, held or creeping."""
    tj = make(rate_hz, [lim.max - 0.3 for lim in LIMITS])
    checker = LimitChecker(tj.dt, tj.state)
    for k in range(int(12 * rate_hz)):
        creep = 0.0 if k % 2 else 1e-6 * (k % 7)  # same target twice, then a new one
        q = [lim.max - gap - creep for lim in LIMITS]
        v = [0.5 * lim.velocity for lim in LIMITS]
        a = [lim.acceleration for lim in LIMITS]
        step = tj.step(q, v, a)
        checker.check(step)
        # Shaped into a target that can be planned to, not refused and dropped.
        assert step.result in {"Working", "Finished", POSITION_LIMIT_BRAKE}, step
        assert step.clamped


class FailingWithFeedForward:
    """Wraps a Ruckig: any update with a target velocity raises, as ruckig's profile search can.

    Like the real failure it leaves the output touched (its time advanced by a
    tick) and ruckig's remembered input as it was.
    """

    def __init__(self, inner: Ruckig) -> None:
        self.inner = inner
        self.raised = 0

    def update(self, inp: InputParameter, out: OutputParameter) -> Result:
        if any(inp.target_velocity):
            self.raised += 1
            out.time += self.inner.delta_time
            raise RuckigError("[ruckig] error in step 1, dof: 0 input: (test)")
        return self.inner.update(inp, out)

    def reset(self) -> None:
        self.inner.reset()


@pytest.mark.parametrize("rate_hz", RATES_HZ)
def test_failed_feed_forward_plan_falls_back_without_skipping_ahead(rate_hz: float) -> None:
    """Regression: a raising call must not leave ruckig sampling on a stale plan (jerk ×2)."""
    tj = make(rate_hz)
    failing = FailingWithFeedForward(tj._otg)
    tj._otg = failing
    checker = LimitChecker(tj.dt, tj.state)
    for _ in range(int(3 * rate_hz)):
        step = tj.step([0.5] * N, [0.05] * N)
        checker.check(step)
        assert step.ok
        assert step.result == FEED_FORWARD_DROPPED
    assert failing.raised == int(3 * rate_hz)
    assert checker.worst_jerk_ratio > 0.99  # it did move, at the jerk limit


@pytest.mark.parametrize("rate_hz", RATES_HZ)
def test_unreachable_target_motion_is_shaped_not_dropped(rate_hz: float) -> None:
    """At −v_max, a target acceleration towards +v cannot have been reached: it is cut."""
    tj = make(rate_hz)
    checker = LimitChecker(tj.dt, tj.state)
    q = [0.0] * N
    q[5] = -1.0
    v = [0.0] * N
    v[5] = -LIMITS[5].velocity
    for ta in (1e-300, 1e-8, 0.3):
        a = [0.0] * N
        a[5] = ta
        step = tj.step(q, v, a)
        checker.check(step)
        assert step.result in {"Working", "Finished"}, step


# --- invalid targets and stops -------------------------------------------------------


@pytest.mark.parametrize("rate_hz", RATES_HZ)
@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf])
def test_non_finite_target_brakes_and_reports(rate_hz: float, bad: float) -> None:
    tj = make(rate_hz)
    checker = LimitChecker(tj.dt, tj.state)
    for _ in range(int(2 * rate_hz)):
        checker.check(tj.step([lim.max for lim in LIMITS]))
    moving = max(abs(v) for v in tj.state[1])
    assert moving > 0.05
    speeds = []
    for _ in range(int(10 * rate_hz)):
        step = tj.step([0.0, bad, 0.0, 0.0, 0.0, 0.0])
        checker.check(step)
        assert not step.ok
        assert step.result == REJECTED_TARGET
        speeds.append(max(abs(v) for v in step.v))
    assert speeds[-1] == 0.0
    assert tj.at_rest
    # A good target afterwards is followed again.
    step = tj.step([0.0] * N)
    assert step.ok
    assert step.result in TRACKING


@pytest.mark.parametrize("rate_hz", RATES_HZ)
def test_stop_reaches_rest_within_limits(rate_hz: float) -> None:
    tj = make(rate_hz)
    checker = LimitChecker(tj.dt, tj.state)
    for _ in range(int(3 * rate_hz)):
        checker.check(tj.step([lim.min for lim in LIMITS]))
    assert not tj.at_rest
    before = tj.state
    steps = tj.stop()
    for step in steps:
        checker.check(step)
        assert step.ok
    assert [s.result for s in steps[:-1]] == [STOPPING] * (len(steps) - 1)
    assert steps[-1].result == STOPPED
    assert tj.at_rest
    # Shortest stop from at most v_max at a_max, j_max: well under v/a + 2a/j.
    bound = max(lim.velocity / lim.acceleration + 2 * lim.acceleration / lim.jerk for lim in LIMITS)
    assert len(steps) * tj.dt <= bound + tj.dt
    # Each joint kept moving the way it was going until it stopped (no reversal).
    for i in range(N):
        if before[1][i] < 0:
            assert all(s.v[i] <= 1e-12 for s in steps)
    # stop() at rest is a single, still tick.
    again = tj.stop()
    assert len(again) == 1
    assert again[0].result == STOPPED
    assert again[0].q == steps[-1].q


def test_step_stop_one_tick_at_a_time() -> None:
    tj = make(100.0)
    for _ in range(100):
        tj.step([1.0] * N)
    speeds = []
    for _ in range(200):
        step = tj.step_stop()
        speeds.append(max(abs(v) for v in step.v))
        if step.result == STOPPED:
            break
    assert step.result == STOPPED
    assert all(b <= a + 1e-12 for a, b in itertools.pairwise(speeds))


# --- reset ------------------------------------------------------------------------------


def test_step_before_reset_is_refused() -> None:
    tj = JointTrajectory(LIMITS, 0.01)
    with pytest.raises(RuntimeError, match="reset"):
        tj.step([0.0] * N)


def test_bad_construction_and_calls_are_refused() -> None:
    with pytest.raises(ValueError, match="dt"):
        JointTrajectory(LIMITS, 0.0)
    with pytest.raises(ValueError, match="dt"):
        JointTrajectory(LIMITS, math.nan)
    with pytest.raises(ValueError, match="joint"):
        JointTrajectory([], 0.01)
    tj = make(100.0)
    with pytest.raises(ValueError, match="6 values"):
        tj.step([0.0] * 5)
    with pytest.raises(ValueError, match="finite"):
        tj.reset([math.nan] + [0.0] * 5)
    with pytest.raises(ValueError, match="6 values"):
        tj.reset([0.0] * 6, [0.0] * 3)


def test_reset_keeps_a_consistent_state_exactly() -> None:
    tj = JointTrajectory(LIMITS, 0.01)
    q, v, a = [0.1] * N, [0.05] * N, [-0.1] * N
    assert tj.reset(q, v, a) is False
    assert tj.state == (tuple(q), tuple(v), tuple(a))


def test_reset_makes_an_impossible_state_holdable() -> None:
    tj = JointTrajectory(LIMITS, 0.01)
    q = [lim.max + 0.1 for lim in LIMITS]  # outside
    q[1] = LIMITS[1].max - 0.001  # inside, but racing outwards
    v = [0.0] * N
    v[1] = LIMITS[1].velocity
    a = [0.0] * N
    a[2] = LIMITS[2].acceleration  # with v at the limit: would overshoot it
    v[2] = -LIMITS[2].velocity * 2  # and too fast
    assert tj.reset(q, v, a) is True
    q1, v1, _a1 = tj.state
    for i, lim in enumerate(LIMITS):
        assert lim.min <= q1[i] <= lim.max
        assert abs(v1[i]) <= lim.velocity
    assert v1[1] < LIMITS[1].velocity
    checker = LimitChecker(tj.dt, tj.state)
    for step in tj.stop():
        checker.check(step)


# --- the stopping-distance helpers -------------------------------------------------------


@given(
    v=st.floats(0.0, 2.0),
    a_max=st.floats(0.05, 5.0),
    j_max=st.floats(0.1, 50.0),
)
def test_stopping_distance_matches_ruckig(v: float, a_max: float, j_max: float) -> None:
    inp = InputParameter(1)
    inp.control_interface = ControlInterface.Velocity
    inp.current_position, inp.current_velocity, inp.current_acceleration = [0.0], [v], [0.0]
    inp.target_velocity, inp.target_acceleration = [0.0], [0.0]
    inp.max_velocity, inp.max_acceleration, inp.max_jerk = [max(v, 1e-3)], [a_max], [j_max]
    trajectory = Trajectory(1)
    assert Ruckig(1).calculate(inp, trajectory) in (Result.Working, Result.Finished)
    expected = trajectory.position_extrema[0].max
    assert stopping_distance(v, a_max, j_max) == pytest.approx(expected, rel=1e-9, abs=1e-12)
    assert stopping_distance(-v, a_max, j_max) == stopping_distance(v, a_max, j_max)


@given(
    distance=st.floats(-1.0, 10.0),
    a_max=st.floats(0.05, 5.0),
    j_max=st.floats(0.1, 50.0),
    dt=st.sampled_from([0.0, 0.002, 0.01]),
)
def test_max_stoppable_speed_inverts_the_distance(
    distance: float, a_max: float, j_max: float, dt: float
) -> None:
    v = max_stoppable_speed(distance, a_max, j_max, dt)
    if distance <= 0.0:
        assert v == 0.0
        return
    assert v * dt + stopping_distance(v, a_max, j_max) <= distance
    faster = v * (1.0 + 1e-9) + 1e-15
    assert faster * dt + stopping_distance(faster, a_max, j_max) > distance * (1.0 - 1e-12)
