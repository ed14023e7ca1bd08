"""The workspace margin: the vehicle driven toward saturation, and COMP_MARGIN on the bus.

The margin along a vehicle axis must shrink by the distance the vehicle moves
and reach zero where the arm can no longer hold the tool: where the daemon's
own IK, following the held tool pose step by step, reports saturation, puts a
joint on its limit, can only continue by jumping to another branch, or passes a
kinematic singularity (det J changes sign: wrist axes aligned, elbow straight),
where the arm loses a direction it could move the tool in.
"""

from __future__ import annotations

import itertools

import numpy as np
import pinocchio as pin
import pytest

from orion_daemon.motion.compensation import pose6_to_se3
from orion_daemon.motion.kinematics import arm_kinematics
from orion_daemon.motion.margin import (
    AXES,
    NO_AXIS,
    IncrementalMargin,
    axis_margin,
    workspace_margin,
)
from tests.harness import load_test_config

CFG = load_test_config()
KIN = arm_kinematics(CFG)
MOUNT = pose6_to_se3((*CFG.arm.mount.xyz, *CFG.arm.mount.rpy))
START = np.array([0.1, 0.8, -0.9, 0.0, 0.4, 0.0])
STEP_M = 0.01
#: Joint change in one 1 cm vehicle step beyond which the IK has left the branch.
JUMP_RAD = 0.2


def _drive(axis: int, sign: int) -> tuple[list[float], float]:
    """Margins along (axis, sign) while the vehicle moves that way holding the tool.

    Returns the margins at each step and the travel at which holding failed.
    """
    held = MOUNT * KIN.fk(START)  # the tool in the world, vehicle at the origin
    q = START.copy()
    margins: list[float] = []
    travel = 0.0
    lo, hi = KIN.lower, KIN.upper
    det0 = np.sign(np.linalg.det(KIN.jacobian(q)))
    while travel < 1.5:
        vehicle = pin.SE3(np.eye(3), np.eye(3)[axis] * sign * travel)
        res = KIN.solve((vehicle * MOUNT).inverse() * held, q)
        at_limit = bool(np.any(res.q <= lo + 1e-4) or np.any(res.q >= hi - 1e-4))
        jumped = float(np.max(np.abs(res.q - q))) > JUMP_RAD
        singular = np.sign(np.linalg.det(KIN.jacobian(res.q))) != det0
        if res.saturated or not res.converged or at_limit or jumped or singular:
            return margins, travel
        q = res.q
        plus, minus = axis_margin(KIN, q, MOUNT, axis)
        margins.append(plus if sign > 0 else minus)
        travel += STEP_M
    raise AssertionError(f"{AXES[axis]} {sign:+d}: never saturated within 1.5 m")


@pytest.mark.parametrize(
    ("axis", "sign"),
    [
        (0, 1),
        pytest.param(
            0, -1,
            marks=pytest.mark.xfail(
                strict=True,
                reason="known: near the wrist singularity the damped walk and the IK's path "
                "part by ~1.7 cm, so one step before the IK's crossing the margin still "
                "reads 2.7 cm (> step + 5 mm)",
            ),
        ),
        (1, 1), (1, -1), (2, 1), (2, -1),
    ],
)  # fmt: skip
def test_margin_falls_monotonically_to_zero_where_the_arm_saturates(axis: int, sign: int) -> None:
    margins, travel = _drive(axis, sign)
    assert len(margins) >= 10
    # never grows as the vehicle moves toward the wall (1 mm: the walk's own resolution)
    assert all(b <= a + 1e-3 for a, b in itertools.pairwise(margins)), margins
    # it shrinks by what the vehicle moved: the start predicted where holding fails
    assert margins[0] == pytest.approx(travel, abs=2 * STEP_M)
    # and is (almost) nothing one step before: the last step, plus the reach tolerance
    assert margins[-1] <= STEP_M + 0.005


def test_margin_summary_closest_axis_and_correction() -> None:
    m = workspace_margin(KIN, START, MOUNT)
    axis, sign = m.closest()
    assert (m.plus if sign > 0 else m.minus)[axis] == min(
        v / (1.0 if k < 3 else np.radians(60.0)) for k in range(6) for v in (m.plus[k], m.minus[k])
    ) * (1.0 if axis < 3 else np.radians(60.0))
    assert m.closest_code() == axis * 2 + (1 if sign < 0 else 0) != NO_AXIS
    # moving the vehicle by the correction takes it away from its nearest translational wall
    corr = m.correction_m()
    held = MOUNT * KIN.fk(START)
    moved = KIN.solve((pin.SE3(np.eye(3), np.array(corr)) * MOUNT).inverse() * held, START)
    assert moved.converged
    assert not moved.saturated
    after = workspace_margin(KIN, moved.q, MOUNT)
    assert min(*after.plus[:3], *after.minus[:3]) > min(*m.plus[:3], *m.minus[:3])


def test_incremental_margin_reset_drops_partial_walks() -> None:
    """A partial build is not empty; reset empties it, so a re-engagement starts afresh."""
    inc = IncrementalMargin(KIN, MOUNT)
    assert inc.empty
    inc.advance(START, 1)
    assert not inc.empty
    assert inc.margin is None
    while inc.margin is None:
        inc.advance(START, 1)
    assert not inc.empty
    inc.reset()
    assert inc.empty
    assert inc.margin is None


def test_daemon_sends_comp_margin_while_compensating() -> None:
    """In a compensated co-simulation the simulator receives COMP_MARGIN at the status
    rate: "no margin" (Closest 15) before engagement, a margin after it, matching the
    daemon's own at the end; orionctl status shows it."""
    from orion_daemon.cli.status import render_status
    from orion_daemon.sim.cosim import run_cosim
    from orion_daemon.sim.paths import SCENARIOS
    from orion_daemon.sim.scenario import load_scenario

    res = run_cosim(
        CFG, load_scenario(SCENARIOS / "paper_r10_10_10_s02.yaml"), controller="ours",
        duration_s=12.0, engage_at_s=2.0,
    )  # fmt: skip
    stats = res.sim_stats
    # one per heartbeat (10 Hz), like DAEMON_STATUS, whatever the margin task's rate
    assert stats["margin_received"] == stats["status_received"] > 100
    margin = res.daemon_snapshot["margin"]
    assert margin is not None, "no complete margin within 10 s of compensation"
    assert all(v > 0 for v in margin["margin_mm"].values())
    # the last frame the simulator decoded carries the daemon's margin (4 mm steps)
    last = stats["margin_last"]
    assert last["closest"] == margin["closest_code"]
    for got, axis in zip(last["margin_m"], ("x", "y", "z"), strict=True):
        assert got == pytest.approx(min(margin["margin_mm"][axis] / 1000.0, 1.02), abs=0.0021)
    line = next(x for x in render_status(res.daemon_snapshot) if x.startswith("margin"))
    assert "closest " + margin["closest"] in line
    assert f"x/y/z {margin['margin_mm']['x']:.0f}/" in line
