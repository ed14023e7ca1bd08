"""The compensation transform: frames, the paper's equation 2, blending, feed-forward twist."""

from __future__ import annotations

import math

import numpy as np
import numpy.typing as npt
import pinocchio as pin
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from orion_daemon.motion.compensation import (
    Compensator,
    blend_correction,
    blended_target,
    compensated_target,
    correction,
    pose6_to_se3,
    rpy_rate_to_angular_velocity,
    se3_to_pose6,
    smoothstep5,
)

# Mount of the arm on the vehicle's base link (facts file: RexROV model).
MOUNT_XYZ = np.array([1.3, -0.5, -0.615])

metres = st.floats(-20.0, 20.0, allow_nan=False)
small_angle = st.floats(-0.6, 0.6, allow_nan=False)  # a vehicle's roll/pitch
any_yaw = st.floats(-math.pi, math.pi, allow_nan=False)


@st.composite
def vehicle_poses(draw: st.DrawFn) -> tuple[float, ...]:
    return (
        draw(metres),
        draw(metres),
        draw(metres),
        draw(small_angle),
        draw(small_angle),
        draw(any_yaw),
    )


@st.composite
def tool_poses(draw: st.DrawFn) -> pin.SE3:
    reach = st.floats(-1.5, 1.5, allow_nan=False)
    rpy = st.floats(-math.pi, math.pi, allow_nan=False)
    pitch = st.floats(-1.5, 1.5, allow_nan=False)
    return pose6_to_se3((draw(reach), draw(reach), draw(reach), draw(rpy), draw(pitch), draw(rpy)))


@st.composite
def mounts(draw: st.DrawFn) -> pin.SE3:
    """The facts-file mount position, with an arbitrary mounting rotation."""
    rpy = st.floats(-math.pi, math.pi, allow_nan=False)
    rotation = pin.rpy.rpyToMatrix(draw(rpy), draw(st.floats(-1.5, 1.5)), draw(rpy))
    return pin.SE3(rotation, MOUNT_XYZ.copy())


def assert_se3_close(A: pin.SE3, B: pin.SE3, tol: float = 1e-9) -> None:
    np.testing.assert_allclose(A.homogeneous, B.homogeneous, atol=tol, rtol=0.0)


def twist_by_finite_difference(Tm: pin.SE3, Tp: pin.SE3, h: float) -> npt.NDArray[np.float64]:
    """Central difference of a placement: tool-point velocity and angular velocity."""
    v = (Tp.translation - Tm.translation) / (2.0 * h)
    w = pin.log3(Tp.rotation @ Tm.rotation.T) / (2.0 * h)
    return np.concatenate((v, w))


# --- pose conventions ---------------------------------------------------------


@given(vehicle_poses())
def test_pose6_rotation_is_rz_ry_rx(pose: tuple[float, ...]) -> None:
    x, y, z, roll, pitch, yaw = pose

    def rot(axis: int, angle: float) -> npt.NDArray[np.float64]:
        c, s = math.cos(angle), math.sin(angle)
        i, j = [(1, 2), (2, 0), (0, 1)][axis]
        R = np.eye(3)
        R[i, i], R[i, j], R[j, i], R[j, j] = c, -s, s, c
        return R

    M = pose6_to_se3(pose)
    np.testing.assert_allclose(M.rotation, rot(2, yaw) @ rot(1, pitch) @ rot(0, roll), atol=1e-12)
    np.testing.assert_allclose(M.translation, [x, y, z], atol=0.0)


@given(vehicle_poses())
def test_pose6_round_trip(pose: tuple[float, ...]) -> None:
    back = se3_to_pose6(pose6_to_se3(pose))
    assert all(isinstance(c, float) for c in back)
    np.testing.assert_allclose(back[0:3], pose[0:3], atol=0.0)
    # Angles compared through the rotation so yaw = ±π wraps cleanly.
    assert_se3_close(pose6_to_se3(back), pose6_to_se3(pose), tol=1e-12)


def test_pose6_rejects_wrong_length() -> None:
    with pytest.raises(ValueError, match="6 components"):
        pose6_to_se3((1.0, 2.0, 3.0))


# --- the transform --------------------------------------------------------------


@given(
    st.tuples(metres, metres, metres),
    st.tuples(metres, metres, metres),
    tool_poses(),
)
def test_pure_translation_is_papers_equation_2(
    P_0: tuple[float, float, float], P_e: tuple[float, float, float], master: pin.SE3
) -> None:
    """No rotation anywhere: M_t = M_0 + (P_0 − P_e), orientation unchanged."""
    vehicleMarm = pin.SE3(np.eye(3), MOUNT_XYZ.copy())
    worldMvehicle_0 = pose6_to_se3((*P_0, 0.0, 0.0, 0.0))
    worldMvehicle_pred = pose6_to_se3((*P_e, 0.0, 0.0, 0.0))

    target = compensated_target(vehicleMarm, worldMvehicle_0, worldMvehicle_pred, master)

    expected = master.translation + (np.array(P_0) - np.array(P_e))
    np.testing.assert_allclose(target.translation, expected, atol=1e-12)
    np.testing.assert_allclose(target.rotation, master.rotation, atol=1e-15)


@settings(max_examples=200)
@given(mounts(), vehicle_poses(), vehicle_poses(), tool_poses())
def test_tool_stays_put_in_the_world(
    vehicleMarm: pin.SE3, pose_0: tuple[float, ...], pose_pred: tuple[float, ...], master: pin.SE3
) -> None:
    worldMvehicle_0 = pose6_to_se3(pose_0)
    worldMvehicle_pred = pose6_to_se3(pose_pred)

    target = compensated_target(vehicleMarm, worldMvehicle_0, worldMvehicle_pred, master)

    latched_world = worldMvehicle_0 * vehicleMarm * master
    assert_se3_close(worldMvehicle_pred * vehicleMarm * target, latched_world)

    comp = Compensator(vehicleMarm)
    comp.latch(worldMvehicle_0)
    assert_se3_close(comp.target(worldMvehicle_pred, master, 1.0), target)


@given(st.floats(-0.1, 0.1, allow_nan=False), tool_poses())
def test_roll_about_the_lever_arm_moves_the_target_by_the_chord(
    roll: float, master: pin.SE3
) -> None:
    """A pure roll θ of the vehicle moves the target by 2·sin(θ/2)·(distance to roll axis)."""
    vehicleMarm = pin.SE3(np.eye(3), MOUNT_XYZ.copy())
    worldMvehicle_0 = pose6_to_se3((5.0, -3.0, -100.0, 0.0, 0.0, 0.7))
    worldMvehicle_pred = worldMvehicle_0 * pose6_to_se3((0.0, 0.0, 0.0, roll, 0.0, 0.0))

    target = compensated_target(vehicleMarm, worldMvehicle_0, worldMvehicle_pred, master)

    tool_in_vehicle = (vehicleMarm * master).translation
    distance_to_roll_axis = math.hypot(tool_in_vehicle[1], tool_in_vehicle[2])
    moved = float(np.linalg.norm(target.translation - master.translation))
    assert moved == pytest.approx(
        2.0 * abs(math.sin(roll / 2.0)) * distance_to_roll_axis, abs=1e-12
    )


def test_two_degree_roll_with_the_orion_mount_moves_the_tool_about_five_cm() -> None:
    """Facts file: with the ~1.5 m lever arm a 2° roll moves the tool by ~5 cm."""
    vehicleMarm = pin.SE3(np.eye(3), MOUNT_XYZ.copy())
    master = pin.SE3(np.eye(3), np.array([0.76, 0.0, -0.7]))
    worldMvehicle_0 = pin.SE3.Identity()
    worldMvehicle_pred = pose6_to_se3((0.0, 0.0, 0.0, math.radians(2.0), 0.0, 0.0))

    target = compensated_target(vehicleMarm, worldMvehicle_0, worldMvehicle_pred, master)

    moved = float(np.linalg.norm(target.translation - master.translation))
    assert 0.04 < moved < 0.06


def test_target_before_latch_is_refused() -> None:
    comp = Compensator(pin.SE3.Identity())
    assert comp.latched is None
    with pytest.raises(RuntimeError, match="latch"):
        comp.target(pin.SE3.Identity(), pin.SE3.Identity(), 1.0)
    comp.latch(pin.SE3.Identity())
    assert comp.latched is not None
    comp.unlatch()
    assert comp.latched is None


def test_latch_copies_its_argument() -> None:
    comp = Compensator(pin.SE3(np.eye(3), MOUNT_XYZ.copy()))
    pose = pose6_to_se3((1.0, 2.0, 3.0, 0.1, 0.2, 0.3))
    comp.latch(pose)
    pose.translation = np.zeros(3)
    latched = comp.latched
    assert latched is not None
    np.testing.assert_allclose(latched.translation, [1.0, 2.0, 3.0])


# --- blending -------------------------------------------------------------------


@given(mounts(), vehicle_poses(), vehicle_poses(), tool_poses())
def test_blend_end_points(
    vehicleMarm: pin.SE3, pose_0: tuple[float, ...], pose_pred: tuple[float, ...], master: pin.SE3
) -> None:
    comp = Compensator(vehicleMarm)
    comp.latch(pose6_to_se3(pose_0))
    pred = pose6_to_se3(pose_pred)
    full = compensated_target(vehicleMarm, pose6_to_se3(pose_0), pred, master)

    assert_se3_close(comp.target(pred, master, 0.0), master, tol=0.0)
    assert_se3_close(comp.target(pred, master, -0.5), master, tol=0.0)
    assert_se3_close(comp.target(pred, master, 1.0), full, tol=1e-12)
    assert_se3_close(comp.target(pred, master, 1.5), full, tol=1e-12)
    # Just inside the ends the log/exp path joins the exact end points.
    assert_se3_close(comp.target(pred, master, 1e-12), master, tol=1e-9)
    assert_se3_close(comp.target(pred, master, 1.0 - 1e-12), full, tol=1e-9)


@given(
    vehicle_poses(),
    vehicle_poses(),
    tool_poses(),
    st.floats(0.0, 1.0),
    st.floats(0.0, 1.0),
)
def test_blend_moves_along_one_screw(
    pose_0: tuple[float, ...],
    pose_pred: tuple[float, ...],
    master: pin.SE3,
    s1: float,
    s2: float,
) -> None:
    """target(s2)·target(s1)⁻¹ = C^(s2−s1): the step is proportional to Δs, so no jumps."""
    vehicleMarm = pin.SE3(pin.rpy.rpyToMatrix(0.0, 0.0, math.pi), MOUNT_XYZ.copy())
    C = correction(vehicleMarm, pose6_to_se3(pose_0), pose6_to_se3(pose_pred))
    xi = pin.log6(C).vector

    step = blended_target(C, master, s2) * blended_target(C, master, s1).inverse()

    np.testing.assert_allclose(pin.log6(step).vector, (s2 - s1) * xi, atol=1e-9)


def test_blend_correction_is_identity_and_c_at_the_ends() -> None:
    C = pose6_to_se3((0.1, -0.2, 0.05, 0.02, -0.01, 0.03))
    assert_se3_close(blend_correction(C, 0.0), pin.SE3.Identity(), tol=0.0)
    assert_se3_close(blend_correction(C, 1.0), C, tol=0.0)
    half = blend_correction(C, 0.5)
    assert_se3_close(half * half, C, tol=1e-12)


def test_smoothstep5_shape() -> None:
    assert smoothstep5(0.0) == 0.0
    assert smoothstep5(1.0) == 1.0
    assert smoothstep5(-3.0) == 0.0
    assert smoothstep5(7.0) == 1.0
    assert smoothstep5(0.5) == pytest.approx(0.5, abs=1e-15)
    xs = np.linspace(0.0, 1.0, 1001)
    ys = np.array([smoothstep5(float(x)) for x in xs])
    assert np.all(np.diff(ys) > 0.0)
    h = 1e-4
    for end in (0.0, 1.0):
        # First and second derivatives vanish at both ends (O(h²) and O(h) residue).
        d1 = (smoothstep5(end + h) - smoothstep5(end - h)) / (2 * h)
        d2 = (smoothstep5(end + h) - 2 * smoothstep5(end) + smoothstep5(end - h)) / h**2
        assert abs(d1) < 1e-6
        assert abs(d2) < 1e-2
    for x in xs:
        assert smoothstep5(1.0 - float(x)) == pytest.approx(1.0 - smoothstep5(float(x)), abs=1e-12)


# --- feed-forward twist -----------------------------------------------------------


@given(vehicle_poses(), st.lists(st.floats(-0.5, 0.5), min_size=3, max_size=3))
def test_rpy_rates_to_angular_velocity_matches_pinocchio(
    pose: tuple[float, ...], rates: list[float]
) -> None:
    R = pose6_to_se3(pose).rotation
    J = pin.rpy.computeRpyJacobian(np.array(pose[3:6]), pin.ReferenceFrame.WORLD)
    np.testing.assert_allclose(rpy_rate_to_angular_velocity(R, rates), J @ rates, atol=1e-12)


rates = st.tuples(
    *([st.floats(-0.5, 0.5, allow_nan=False)] * 3 + [st.floats(-0.1, 0.1, allow_nan=False)] * 3)
)


@settings(max_examples=150)
@given(
    mounts(),
    vehicle_poses(),
    vehicle_poses(),
    rates,
    st.tuples(tool_poses(), st.one_of(st.just(1.0), st.floats(0.05, 0.95))),
)
def test_target_twist_matches_finite_differences(
    vehicleMarm: pin.SE3,
    pose_0: tuple[float, ...],
    pose_pred: tuple[float, ...],
    rate: tuple[float, ...],
    master_and_blend: tuple[pin.SE3, float],
) -> None:
    master, blend = master_and_blend
    comp = Compensator(vehicleMarm)
    comp.latch(pose6_to_se3(pose_0))
    # Keep the predicted pose near the latch, as it is in service (C far from a
    # half-turn, where log6 is singular).
    near = np.array(pose_0) + 0.1 * (np.array(pose_pred) - np.array(pose_0))
    rate_v = np.array(rate)
    h = 1e-6

    def target_at(t: float) -> pin.SE3:
        return comp.target(pose6_to_se3(near + rate_v * t), master, blend)

    twist = comp.target_twist(pose6_to_se3(near), rate_v, master, blend)
    expected = twist_by_finite_difference(target_at(-h), target_at(h), h)

    np.testing.assert_allclose(twist, expected, atol=1e-7)


def test_target_twist_is_zero_without_compensation() -> None:
    comp = Compensator(pin.SE3(np.eye(3), MOUNT_XYZ.copy()))
    comp.latch(pin.SE3.Identity())
    twist = comp.target_twist(
        pose6_to_se3((0.1, 0.0, 0.0, 0.0, 0.0, 0.0)),
        (0.2, 0.1, 0.0, 0.05, 0.0, 0.0),
        pin.SE3.Identity(),
        0.0,
    )
    np.testing.assert_array_equal(twist, np.zeros(6))


def test_target_twist_of_pure_surge_is_opposite_velocity() -> None:
    """Vehicle surging forward at 0.2 m/s with no rotation: the tool moves back at 0.2 m/s."""
    comp = Compensator(pin.SE3(np.eye(3), MOUNT_XYZ.copy()))
    comp.latch(pin.SE3.Identity())
    twist = comp.target_twist(
        pin.SE3.Identity(),
        (0.2, 0.0, 0.0, 0.0, 0.0, 0.0),
        pin.SE3(np.eye(3), np.array([0.8, 0.1, -0.5])),
        1.0,
    )
    np.testing.assert_allclose(twist, [-0.2, 0.0, 0.0, 0.0, 0.0, 0.0], atol=1e-15)
