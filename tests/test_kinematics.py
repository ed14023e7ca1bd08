"""Kinematic model and IK: FK against the published joint centres, IK round trips,
joint limits, saturation with position priority, URDF checks."""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import numpy as np
import pinocchio as pin
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from orion_daemon.config.motion import IkParams
from orion_daemon.config.schema import Invalid
from orion_daemon.core.errors import ConfigError
from orion_daemon.motion.kinematics import (
    BOX_FLOOR_M,
    ArmKinematics,
    load_arm_model,
    se3_error,
)

URDF = Path(__file__).resolve().parents[1] / "hwconfig" / "orion7p.urdf"
JOINTS = ("azimuth", "shoulder", "elbow", "roll", "pitch", "wrist")
TOOL = "tool_link"
HOME = np.array([0.0, 1.57, -1.57, 0.0, 1.57, 0.0])  # facts file
SHOULDER = np.array([0.0696, 0.0, 0.0154])

# Joint centres at q = 0 in the base frame, from the facts file.
CENTRES_AT_ZERO = {
    "azimuth": (0.0, 0.0, 0.0),
    "shoulder": (0.0696, 0.0, 0.0154),
    "elbow": (0.6257, 0.0, 0.0031),
    "roll": (0.7606, 0.0, -0.1906),
    "pitch": (0.7606, 0.0, -0.5065),
    "wrist": (0.7606, 0.0, -0.6996),
}


@pytest.fixture(scope="module")
def model() -> pin.Model:
    return load_arm_model(URDF, JOINTS, TOOL)


def make_arm(model: pin.Model, **overrides: object) -> ArmKinematics:
    params = dataclasses.replace(IkParams(), **overrides)  # type: ignore[arg-type]
    return ArmKinematics(model, TOOL, model.lowerPositionLimit, model.upperPositionLimit, params)


@pytest.fixture(scope="module")
def arm(model: pin.Model) -> ArmKinematics:
    return make_arm(model)


def random_q(rng: np.random.Generator, arm: ArmKinematics, margin: float = 0.05) -> np.ndarray:
    return rng.uniform(arm.lower + margin, arm.upper - margin)


def well_conditioned(arm: ArmKinematics, q: np.ndarray) -> bool:
    """Away from the wrist singularity (pitch 0) and the shoulder singularity
    (wrist centre on the azimuth axis): there a few mm of tool travel can need
    more roll or azimuth than the limits allow, so a "nearby" target is not
    reachable at all."""
    data = arm._model.createData()
    pin.forwardKinematics(arm._model, data, q)
    centre = data.oMi[arm._model.getJointId("pitch")].translation
    return abs(q[4]) > 0.2 and math.hypot(centre[0], centre[1]) > 0.1


def within_limits(arm: ArmKinematics, q: np.ndarray) -> bool:
    return bool(np.all(q >= arm.lower) and np.all(q <= arm.upper))


# -- model -------------------------------------------------------------------------


def test_fk_at_zero_reproduces_joint_centres(model: pin.Model) -> None:
    data = model.createData()
    pin.forwardKinematics(model, data, np.zeros(model.nq))
    for name, centre in CENTRES_AT_ZERO.items():
        placed = data.oMi[model.getJointId(name)].translation
        assert np.linalg.norm(placed - np.array(centre)) < 1e-3, name


def test_tool_sits_on_the_tool_axis_beyond_the_flange(arm: ArmKinematics) -> None:
    tool = arm.fk(np.zeros(6))
    flange = np.array(CENTRES_AT_ZERO["wrist"])
    # At q = 0 the tool axis points along -z of the base.
    assert np.linalg.norm(tool.translation - (flange + np.array([0.0, 0.0, -0.21]))) < 1e-3
    assert np.allclose(tool.rotation[:, 0], [0.0, 0.0, -1.0], atol=1e-9)


def test_model_mass_and_velocity_limits(model: pin.Model) -> None:
    assert sum(inertia.mass for inertia in model.inertias) == pytest.approx(54.0)
    assert list(model.velocityLimit) == pytest.approx([0.17, 0.17, 0.15, 0.25, 0.30, 0.15])
    assert model.upperPositionLimit[5] == pytest.approx(2 * math.pi)


def test_jacobian_matches_finite_differences(arm: ArmKinematics) -> None:
    rng = np.random.default_rng(7)
    h = 1e-6
    for _ in range(10):
        q = random_q(rng, arm)
        J = arm.jacobian(q)
        assert J.shape == (6, 6)
        base = arm.fk(q)
        for j in range(6):
            dq = np.zeros(6)
            dq[j] = h
            moved = arm.fk(q + dq)
            lin = (moved.translation - base.translation) / h
            ang = pin.log3(moved.rotation @ base.rotation.T) / h
            assert np.allclose(J[:3, j], lin, atol=1e-5)
            assert np.allclose(J[3:, j], ang, atol=1e-5)


def test_fk_jacobian_is_fk_and_jacobian_bit_for_bit(arm: ArmKinematics) -> None:
    """The margin walk relies on it: one pass gives exactly what the two calls give."""
    rng = np.random.default_rng(11)
    for _ in range(200):
        q = random_q(rng, arm)
        M, J = arm.fk_jacobian(q)
        M_ref = arm.fk(q)
        assert np.array_equal(M.translation, M_ref.translation)
        assert np.array_equal(M.rotation, M_ref.rotation)
        assert np.array_equal(J, arm.jacobian(q))
    # The pose is a copy: a later pass must not change it.
    M, _ = arm.fk_jacobian(HOME)
    kept = M.translation.copy()
    arm.fk_jacobian(np.zeros(6))
    assert np.array_equal(M.translation, kept)


def test_arm_has_an_own_data_workspace(model: pin.Model) -> None:
    a, b = make_arm(model), make_arm(model)
    pa = a.fk(HOME)
    b.fk(np.zeros(6))
    assert se3_error(a.fk(HOME), pa) == (0.0, 0.0)
    assert a._data is not b._data


# -- IK: reachable targets ------------------------------------------------------------


def test_round_trip_from_a_nearby_seed(arm: ArmKinematics) -> None:
    rng = np.random.default_rng(11)
    for _ in range(200):
        q_true = random_q(rng, arm)
        seed = np.clip(q_true + rng.normal(0.0, 0.01, 6), arm.lower, arm.upper)
        target = arm.fk(q_true)
        result = arm.solve(target, seed)
        assert result.converged, result
        assert not result.saturated
        assert result.iterations <= 4
        pos, rot = se3_error(arm.fk(result.q), target)
        assert pos <= arm.params.position_tolerance_m
        assert rot <= arm.params.orientation_tolerance_rad
        assert within_limits(arm, result.q)


def test_small_warm_step_needs_few_iterations(arm: ArmKinematics) -> None:
    rng = np.random.default_rng(12)
    counts: list[int] = []
    while len(counts) < 100:
        q = random_q(rng, arm, margin=0.2)
        if not well_conditioned(arm, q):
            continue
        target = pin.SE3(arm.fk(q))
        target.translation = target.translation + rng.normal(0.0, 0.003, 3)  # a few mm
        result = arm.solve(target, q)
        assert result.converged
        counts.append(result.iterations)
    assert max(counts) <= 3
    assert np.median(counts) <= 2


def test_round_trip_from_home(arm: ArmKinematics) -> None:
    rng = np.random.default_rng(13)
    for _ in range(100):
        q_true = random_q(rng, arm, margin=0.0)
        target = arm.fk(q_true)
        result = arm.solve(target, HOME)
        assert result.converged, result
        assert within_limits(arm, result.q)
        pos, rot = se3_error(arm.fk(result.q), target)
        assert pos <= arm.params.position_tolerance_m
        assert rot <= arm.params.orientation_tolerance_rad


def test_closed_form_is_exact_and_inside_limits(arm: ArmKinematics) -> None:
    assert arm.has_closed_form
    rng = np.random.default_rng(14)
    for _ in range(100):
        q_true = random_q(rng, arm, margin=0.0)
        target = arm.fk(q_true)
        solutions = arm.closed_form(target, q_true)
        assert solutions
        # Nearest first: the generating configuration itself.
        assert np.allclose(solutions[0], q_true, atol=1e-7)
        for q in solutions:
            assert within_limits(arm, q)
            pos, rot = se3_error(arm.fk(q), target)
            assert pos < 1e-6
            assert rot < 1e-6


def test_without_branch_search_cold_starts_may_fail_but_stay_in_limits(
    model: pin.Model,
) -> None:
    local = make_arm(model, branch_search=False)
    rng = np.random.default_rng(15)
    for _ in range(30):
        result = local.solve(local.fk(random_q(rng, local)), HOME)
        assert within_limits(local, result.q)
        assert result.converged or result.iterations > 0


# -- IK: limits and saturation --------------------------------------------------------

far_targets = st.tuples(
    st.floats(-3.0, 3.0), st.floats(-3.0, 3.0), st.floats(-3.0, 3.0),
    st.floats(-math.pi, math.pi), st.floats(-1.5, 1.5), st.floats(-math.pi, math.pi),
)  # fmt: skip


@settings(max_examples=60, deadline=None)
@given(pose=far_targets, seed_index=st.integers(0, 3))
def test_limits_always_respected(
    arm: ArmKinematics, pose: tuple[float, ...], seed_index: int
) -> None:
    x, y, z, r, p, yaw = pose
    target = pin.SE3(pin.rpy.rpyToMatrix(r, p, yaw), np.array([x, y, z]))
    seeds = [HOME, np.zeros(6), arm.lower, arm.upper]
    result = arm.solve(target, seeds[seed_index])
    assert within_limits(arm, result.q)
    assert np.all(np.isfinite(result.q))
    assert result.iterations <= arm.params.max_iterations
    if result.converged:
        assert not result.saturated
        assert result.position_error_m <= arm.params.position_tolerance_m


def test_seed_outside_limits_and_nan_never_raise(arm: ArmKinematics) -> None:
    result = arm.solve(arm.fk(HOME), arm.upper + 1.0)
    assert within_limits(arm, result.q)
    bad_seed = HOME.copy()
    bad_seed[2] = math.nan
    result = arm.solve(arm.fk(HOME), bad_seed)
    assert within_limits(arm, result.q)
    assert result.converged
    nan_target = pin.SE3(np.eye(3), np.array([math.nan, 0.0, 0.0]))
    result = arm.solve(nan_target, HOME)
    assert not result.converged
    assert result.saturated
    assert np.array_equal(result.q, HOME)


def best_reachable_distance(
    arm: ArmKinematics, point: np.ndarray, rng: np.random.Generator
) -> float:
    """Brute force: random configurations, then a compass search on FK alone."""
    lo, hi = arm.lower, arm.upper
    starts = [random_q(rng, arm, margin=0.0) for _ in range(400)]

    def dist(q: np.ndarray) -> float:
        return float(np.linalg.norm(arm.fk(q).translation - point))

    starts.sort(key=dist)
    best = math.inf
    for q in starts[:4]:
        d = dist(q)
        step = 0.2
        while step > 1e-5:
            improved = False
            for j in range(5):  # the wrist joint does not move the tool point
                for sign in (1.0, -1.0):
                    trial = q.copy()
                    trial[j] = min(max(trial[j] + sign * step, lo[j]), hi[j])
                    dt = dist(trial)
                    if dt < d:
                        q, d, improved = trial, dt, True
            if not improved:
                step *= 0.5
        best = min(best, d)
    return best


def test_unreachable_target_gives_the_closest_position(model: pin.Model) -> None:
    arm = make_arm(model, max_iterations=200)
    rng = np.random.default_rng(21)
    for _ in range(3):
        direction = rng.normal(size=3)
        direction[0] = abs(direction[0]) + 0.5
        direction /= np.linalg.norm(direction)
        point = SHOULDER + 1.7 * direction  # reach is about 1.48 m
        brute = best_reachable_distance(arm, point, rng)
        positions = []
        for rotation in (np.eye(3), pin.rpy.rpyToMatrix(*rng.uniform(-3.0, 3.0, 3))):
            result = arm.solve(pin.SE3(rotation, point), HOME)
            assert not result.converged
            assert result.saturated
            assert within_limits(arm, result.q)
            assert result.position_error_m <= brute + 1e-3
            positions.append(result.position_error_m)
        # Orientation may not spoil position: both orientations reach equally far.
        assert abs(positions[0] - positions[1]) < 1e-3


def test_reachable_position_with_impossible_orientation_keeps_position(
    arm: ArmKinematics,
) -> None:
    # Home pose position, tool turned to point back at the arm: the wrist cannot.
    home = arm.fk(HOME)
    flipped = pin.SE3(home.rotation @ pin.rpy.rpyToMatrix(0.0, 0.0, math.pi), home.translation)
    result = arm.solve(flipped, HOME)
    assert not result.converged
    assert result.saturated
    assert result.position_error_m < arm.params.position_tolerance_m
    assert result.orientation_error_rad > 0.5
    assert within_limits(arm, result.q)


def test_walking_out_of_reach_is_continuous_and_saturates(arm: ArmKinematics) -> None:
    start = arm.fk(HOME)
    direction = start.translation - SHOULDER
    direction /= np.linalg.norm(direction)
    q = HOME.copy()
    saturated_seen = False
    for k in range(200):
        target = pin.SE3(start.rotation, start.translation + 0.005 * k * direction)
        result = arm.solve(target, q)
        assert within_limits(arm, result.q)
        # Whole-arm consistency: a 5 mm step of the target never jumps the arm.
        assert float(np.max(np.abs(result.q - q))) < 0.35
        if result.saturated:
            saturated_seen = True
            assert not result.converged
        elif saturated_seen:
            pytest.fail("a farther target converged after saturation")
        q = result.q
    assert saturated_seen
    # Stretched towards the target: the last reach is close to the arm's maximum.
    final_reach = float(np.linalg.norm(arm.fk(q).translation - SHOULDER))
    assert final_reach > 1.4


# -- config errors ----------------------------------------------------------------------


def test_wrong_joint_names_name_file_and_both_lists(tmp_path: Path) -> None:
    names = ("azimuth", "shoulder", "elbow", "roll", "pitch", "wrist_roll")
    with pytest.raises(ConfigError) as err:
        load_arm_model(URDF, names, TOOL)
    message = str(err.value)
    assert str(URDF) in message
    assert "wrist_roll" in message
    assert "'wrist'" in message
    assert "joints in URDF" in message


def test_renamed_joint_in_urdf(tmp_path: Path) -> None:
    broken = tmp_path / "renamed.urdf"
    broken.write_text(URDF.read_text().replace('name="elbow"', 'name="elbow_joint"'))
    with pytest.raises(ConfigError) as err:
        load_arm_model(broken, JOINTS, TOOL)
    assert str(broken) in str(err.value)
    assert "elbow_joint" in str(err.value)


def test_missing_tool_frame(tmp_path: Path) -> None:
    with pytest.raises(ConfigError) as err:
        load_arm_model(URDF, JOINTS, "gripper_tip")
    assert str(URDF) in str(err.value)
    assert "gripper_tip" in str(err.value)


def test_unreadable_and_invalid_urdf(tmp_path: Path) -> None:
    missing = tmp_path / "absent.urdf"
    with pytest.raises(ConfigError, match=r"absent\.urdf"):
        load_arm_model(missing, JOINTS, TOOL)
    garbage = tmp_path / "garbage.urdf"
    garbage.write_text("<robot name='x'><link name='a'><joint></robot>")
    with pytest.raises(ConfigError, match=r"garbage\.urdf"):
        load_arm_model(garbage, JOINTS, TOOL)


# -- params ---------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("field", "value"),
    [
        ("max_iterations", 0),
        ("damping", 0.0),
        ("position_tolerance_m", -1e-4),
        ("orientation_tolerance_rad", 0.0),
        ("orientation_weight", 0.0),
        ("bounded_orientation_weight", -0.1),
        ("bounded_orientation_weight", math.nan),
        ("bounded_orientation_weight", math.inf),
        ("residual_damping", -1.0),
        ("max_step_rad", 0.0),
        ("stall_step_rad", 1.0),
        ("branch_search_after", 0),
    ],
)
def test_params_check_rejects_nonsense(field: str, value: float) -> None:
    params = dataclasses.replace(IkParams(), **{field: value})  # type: ignore[arg-type]
    with pytest.raises(Invalid) as err:
        params.check()
    assert err.value.key == field


def test_default_params_pass_check() -> None:
    IkParams().check()


def test_se3_error() -> None:
    a = pin.SE3(np.eye(3), np.zeros(3))
    b = pin.SE3(pin.rpy.rpyToMatrix(0.0, 0.0, 0.3), np.array([0.0, 0.4, 0.3]))
    pos, rot = se3_error(a, b)
    assert pos == pytest.approx(0.5)
    assert rot == pytest.approx(0.3)


def test_per_call_bounds_narrow_one_solve_only(arm: ArmKinematics) -> None:
    """A rate-bounded solve stays in its box and leaves the arm's limits as they were."""
    q0 = np.array([0.0, 0.5, -0.7, 0.0, 0.7, 0.0])
    target = arm.fk(q0 + np.array([0.2, -0.1, 0.15, 0.1, -0.1, 0.05]))  # far for one cycle
    reach = np.full(6, 0.01)
    lo_before, hi_before = arm.lower, arm.upper
    bounded = arm.solve(target, q0, lower=q0 - reach, upper=q0 + reach)
    assert np.all(bounded.q >= q0 - reach - 1e-12)
    assert np.all(bounded.q <= q0 + reach + 1e-12)
    assert bounded.saturated
    assert not bounded.converged
    # Closer to the target than the seed: the box is used, not just the seed returned.
    assert bounded.position_error_m < float(
        np.linalg.norm(target.translation - arm.fk(q0).translation)
    )
    np.testing.assert_array_equal(arm.lower, lo_before)
    np.testing.assert_array_equal(arm.upper, hi_before)
    free = arm.solve(target, q0)
    assert free.converged


def _error6(arm: ArmKinematics, q: np.ndarray, target: pin.SE3) -> np.ndarray:
    """The IK's 6-D error: position (m), then the rotation vector (rad), base axes."""
    at = arm.fk(q)
    return np.concatenate(
        [target.translation - at.translation, pin.log3(target.rotation @ at.rotation.T)]
    )


def _priced(arm: ArmKinematics, q0: np.ndarray, target: pin.SE3) -> np.ndarray:
    """The rate-bounded step's row prices, as the module docstring states them."""
    w = arm.params.bounded_orientation_weight
    rows = np.array([1.0, 1.0, 1.0, w, w, w])
    price: np.ndarray = rows / np.sqrt((rows * _error6(arm, q0, target)) ** 2 + BOX_FLOOR_M**2)
    return price


def test_rate_bounded_solve_is_the_priced_optimum_of_its_box(arm: ArmKinematics) -> None:
    """No pose in the box has a smaller priced error than the rate-bounded solve's."""
    rng = np.random.default_rng(7)
    q0 = np.array([0.1, 0.6, -0.6, -0.1, 0.6, 0.05])
    reach = np.array([0.0034, 0.0034, 0.003, 0.005, 0.006, 0.003])  # one 50 Hz cycle
    for _ in range(5):
        goal = arm.fk(q0 + rng.uniform(-0.05, 0.05, 6))  # well out of one cycle's reach
        price = _priced(arm, q0, goal)
        result = arm.solve(goal, q0, lower=q0 - reach, upper=q0 + reach)
        assert np.all(np.abs(result.q - q0) <= reach + 1e-12)
        best = float(np.linalg.norm(price * _error6(arm, result.q, goal)))
        corners = q0 + reach * rng.choice([-1.0, 1.0], size=(200, 6))
        inside = q0 + reach * rng.uniform(-1.0, 1.0, size=(200, 6))
        others = min(
            float(np.linalg.norm(price * _error6(arm, q, goal)))
            for q in np.vstack([corners, inside])
        )
        assert best <= others + 1e-6, (best, others)


def test_rate_bounded_tracking_of_a_sway_too_fast_for_the_joints(model: pin.Model) -> None:
    """Cycle after cycle of a target the joints cannot keep up with (15 cm, 3 s sway
    with ±3° of roll and pitch: 31 cm/s peak), each solve seeded by the last.

    Strict position priority with pinned limits (``bounded_orientation_weight``
    0) spends the wrist on position; the priced box step leaves less error in
    position and in orientation alike.
    """
    strict = make_arm(model, bounded_orientation_weight=0.0)
    priced = make_arm(model)
    q0 = np.array([0.1, 0.6, -0.6, -0.1, 0.6, 0.05])
    start = strict.fk(q0)
    reach = np.array([0.17, 0.17, 0.15, 0.26, 0.30, 0.15]) * 0.02  # velocity limits, 50 Hz
    rms: dict[str, tuple[float, float]] = {}
    for name, kin in (("strict", strict), ("priced", priced)):
        q = q0.copy()
        pos2 = rot2 = 0.0
        cycles = 300
        for k in range(cycles):
            phase = 2.0 * math.pi * 0.02 * k / 3.0
            sway = 0.15 * math.sin(phase)
            tilt = pin.rpy.rpyToMatrix(
                0.05 * math.sin(phase + 1.0), 0.05 * math.cos(0.7 * phase), 0.0
            )
            goal = pin.SE3(
                tilt @ start.rotation, start.translation + np.array([0.3 * sway, sway, 0.3 * sway])
            )
            q = kin.solve(goal, q, lower=q - reach, upper=q + reach).q
            pos, rot = se3_error(kin.fk(q), goal)
            pos2, rot2 = pos2 + pos * pos, rot2 + rot * rot
        rms[name] = (math.sqrt(pos2 / cycles), math.sqrt(rot2 / cycles))
    (strict_pos, strict_rot), (priced_pos, priced_rot) = rms["strict"], rms["priced"]
    assert priced_pos < 0.9 * strict_pos, rms
    assert priced_rot < 0.5 * strict_rot, rms
