"""Closed-form inverse kinematics of the spherical wrist (seeds for the numerical IK).

The Orion 7P's roll, pitch and wrist axes meet at one point: given the tool
pose, the wrist centre fixes azimuth, shoulder and elbow (two azimuth × two
elbow branches), and the wrist rotation is then a z-b-z Euler set (two
branches). :func:`wrist_geometry` reads the numbers from the model once (None
when the model lacks the structure); :func:`closed_form_solutions` returns the
solutions inside the limits, nearest a reference first.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt
import pinocchio as pin

FloatArray = npt.NDArray[np.float64]


@dataclass(frozen=True, slots=True)
class WristGeometry:
    """Numbers of the closed-form solution, read from the model once.

    Structure (checked in :func:`_wrist_geometry`): azimuth about z; shoulder and
    elbow axes parallel and perpendicular to it; roll, pitch and wrist axes meet
    at one point, the wrist centre; the tool point lies on the wrist axis. The
    wrist is then a z-b-z Euler set about (roll, pitch, wrist) with b ⟂ z.
    """

    base_M_azimuth: pin.SE3
    shoulder_origin: tuple[float, float, float]  # in the azimuth joint frame
    plane_x: tuple[float, float, float]  # shoulder frame x, y at q = 0: the arm plane
    plane_y: tuple[float, float, float]
    plane_normal: tuple[float, float]  # shoulder axis (x, y; its z is 0)
    plane_offset: float  # wrist-centre offset along the shoulder axis
    upper_arm: tuple[float, float]  # shoulder → elbow, in the arm plane
    forearm: tuple[float, float]  # elbow → wrist centre, in the arm plane
    pitch_axis_angle: float  # τ with pitch axis = Rz(τ)·y in the roll frame
    tool_M_euler: FloatArray  # rotation from the Euler set's end frame to the tool frame
    tool_axis: FloatArray  # wrist axis in tool-frame coordinates
    tool_distance: float  # wrist centre → tool point along the wrist axis


def wrist_geometry(model: pin.Model, frame_id: int) -> WristGeometry | None:
    """Read the closed-form geometry, or None when the model lacks the structure."""
    tol = 1e-6
    if model.njoints != 7 or int(model.frames[frame_id].parentJoint) != 6:
        return None
    kinds = [model.joints[i].shortname() for i in range(1, 7)]
    if kinds != ["JointModelRZ"] * 5 + ["JointModelRX"]:
        return None
    M = [pin.SE3(model.jointPlacements[i]) for i in range(7)]
    ez = np.array([0.0, 0.0, 1.0])
    ex = np.array([1.0, 0.0, 0.0])
    R2 = np.array(M[2].rotation)
    n = R2[:, 2]
    R3 = np.array(M[3].rotation)
    t5 = np.array(M[5].translation)
    R5 = np.array(M[5].rotation)
    R6 = np.array(M[6].rotation)
    t6 = np.array(M[6].translation)
    tool = pin.SE3(model.frames[frame_id].placement)
    t_tool = np.array(tool.translation)
    structure = (
        abs(n[2]) < tol  # shoulder axis ⟂ azimuth axis
        and abs(R3[2, 2] - 1.0) < tol  # elbow axis ∥ shoulder axis
        and float(np.hypot(t5[0], t5[1])) < tol  # pitch centre on the roll axis
        and float(np.linalg.norm(R5 @ ex - ez)) < tol  # at pitch 0 wrist axis = roll axis
        and abs(float(R5[:, 2] @ ez)) < tol  # pitch axis ⟂ roll axis
        and float(np.linalg.norm(R6 @ ex - ex)) < tol  # wrist axis = pitch frame x
        and float(np.hypot(t6[1], t6[2])) < tol  # wrist centre on the wrist axis
        and float(np.hypot(t_tool[1], t_tool[2])) < tol  # tool point on the wrist axis
    )
    if not structure:
        return None
    t2 = np.array(M[2].translation)
    t3 = np.array(M[3].translation)
    c_elbow = np.array(M[4].translation) + np.array(M[4].rotation) @ t5
    forearm = R3 @ c_elbow  # elbow → wrist centre in shoulder axes at elbow = 0
    b = R5[:, 2]
    # Roll frame → wrist frame = Rz(roll)·Rot(b, pitch)·Rz(wrist)·(R5·R6); with
    # b = Rz(τ)·y this is Rz(roll + τ)·Ry(pitch)·Rz(wrist − τ)·(R5·R6), a ZYZ set.
    euler_M_wrist = R5 @ R6
    tool_rot = np.array(tool.rotation)
    return WristGeometry(
        base_M_azimuth=M[1],
        shoulder_origin=(float(t2[0]), float(t2[1]), float(t2[2])),
        plane_x=(float(R2[0, 0]), float(R2[1, 0]), float(R2[2, 0])),
        plane_y=(float(R2[0, 1]), float(R2[1, 1]), float(R2[2, 1])),
        plane_normal=(float(n[0]), float(n[1])),
        plane_offset=float(t2 @ n + t3[2] + forearm[2]),
        upper_arm=(float(t3[0]), float(t3[1])),
        forearm=(float(forearm[0]), float(forearm[1])),
        pitch_axis_angle=math.atan2(-float(b[0]), float(b[1])),
        tool_M_euler=(euler_M_wrist @ tool_rot).T,
        tool_axis=tool_rot.T @ ex,
        tool_distance=float(t6[0] + t_tool[0]),
    )


def wrap_near(angle: float, ref: float) -> float:
    """``angle`` shifted by a multiple of 2π to lie within π of ``ref``."""
    return angle + 2.0 * math.pi * round((ref - angle) / (2.0 * math.pi))


def closed_form_solutions(
    g: WristGeometry,
    model: pin.Model,
    data: pin.Data,
    target: pin.SE3,
    q_ref: npt.ArrayLike,
    lo: FloatArray,
    hi: FloatArray,
) -> list[FloatArray]:
    """Every closed-form solution for ``target`` inside ``[lo, hi]``, nearest ``q_ref`` first."""

    ref = [float(v) for v in np.asarray(q_ref, dtype=np.float64).reshape(len(lo))]
    lo_l = lo.tolist()
    hi_l = hi.tolist()
    R_t = np.asarray(target.rotation, dtype=np.float64)
    centre = np.asarray(target.translation) - g.tool_distance * (R_t @ g.tool_axis)
    cx, cy, cz = (float(v) for v in g.base_M_azimuth.actInv(centre))
    target_M_euler = R_t @ g.tool_M_euler
    # Azimuth: the wrist centre must lie in the arm plane, plane_offset along
    # the shoulder axis: A cos θ0 + B sin θ0 = offset.
    nx, ny = g.plane_normal
    A = cx * nx + cy * ny
    B = cy * nx - cx * ny
    rho = math.hypot(A, B)
    if rho < 1e-9 or abs(g.plane_offset) > rho:
        return []
    phi = math.atan2(B, A)
    spread = math.acos(g.plane_offset / rho)
    l1x, l1y = g.upper_arm
    l2x, l2y = g.forearm
    L1 = math.hypot(l1x, l1y)
    L2 = math.hypot(l2x, l2y)
    alpha = math.atan2(l1y, l1x) - math.atan2(l2y, l2x)
    sx, sy, sz = g.shoulder_origin
    px, py, pz = g.plane_x
    qx, qy, qz = g.plane_y
    tau = g.pitch_axis_angle
    q_arm = np.zeros(len(lo))
    out: list[list[float]] = []
    for az_raw in (phi + spread, phi - spread):
        az = wrap_near(az_raw, 0.0)
        ca, sa = math.cos(az), math.sin(az)
        rx = ca * cx + sa * cy - sx  # wrist centre in the azimuth link frame,
        ry = -sa * cx + ca * cy - sy  # relative to the shoulder
        rz = cz - sz
        X = rx * px + ry * py + rz * pz
        Y = rx * qx + ry * qy + rz * qz
        k = (X * X + Y * Y - L1 * L1 - L2 * L2) / (2.0 * L1 * L2)
        if abs(k) > 1.0:
            continue
        for bend in (math.acos(k), -math.acos(k)):
            el = wrap_near(bend + alpha, 0.0)
            ce, se = math.cos(el), math.sin(el)
            vx = l1x + ce * l2x - se * l2y
            vy = l1y + se * l2x + ce * l2y
            sh = wrap_near(math.atan2(Y, X) - math.atan2(vy, vx), 0.0)
            q_arm[0], q_arm[1], q_arm[2] = az, sh, el
            pin.forwardKinematics(model, data, q_arm)
            # Wrist rotation in the roll joint frame (roll = 0): a ZYZ set.
            K = (np.asarray(data.oMi[4].rotation).T @ target_M_euler).tolist()
            beta = math.atan2(math.hypot(K[0][2], K[1][2]), K[2][2])
            if beta < 1e-9:  # wrist singular: only roll + wrist is defined
                roll = ref[3]
                wrist = math.atan2(K[1][0], K[0][0]) - roll
            else:
                roll = math.atan2(K[1][2], K[0][2]) - tau
                wrist = math.atan2(K[2][1], -K[2][0]) + tau
            for r, p, w in ((roll, beta, wrist), (roll + math.pi, -beta, wrist + math.pi)):
                q = [az, sh, el, wrap_near(r, ref[3]), p, wrap_near(w, ref[5])]
                if all(
                    lo_i - 1e-9 <= v <= hi_i + 1e-9
                    for v, lo_i, hi_i in zip(q, lo_l, hi_l, strict=True)
                ):
                    out.append(q)
    out.sort(key=lambda q: sum((v - r) ** 2 for v, r in zip(q, ref, strict=True)))
    return [np.minimum(np.maximum(np.array(q), lo), hi) for q in out]
