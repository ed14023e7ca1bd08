"""The compensation transform: where the tool must go so it stays put in the world.

When compensation is engaged the daemon latches the vehicle pose
``worldMvehicle_0``. From then on the operator's master pose ``armMtool_master``
is meant in that latched vehicle frame, and the arm has to undo whatever the
vehicle has done since::

    armMtool_target = (vehicleMarm)⁻¹ · (worldMvehicle_pred)⁻¹ · worldMvehicle_0
                      · vehicleMarm · armMtool_master

so that ``worldMvehicle_pred · vehicleMarm · armMtool_target`` equals the
latched world pose ``worldMvehicle_0 · vehicleMarm · armMtool_master``. With no
vehicle rotation this is the seed paper's equation 2, ``M_t = M_0 + (P_0 − P_e)``.

The correction ``C`` (everything left of ``armMtool_master``) is faded in and
out along its own screw, ``C^s = exp6(s · log6 C)``, so engaging, disengaging
or losing navigation never makes the target jump.

Pure math: no clock, no I/O. Everything here runs once per control cycle.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
import numpy.typing as npt
import pinocchio as pin

FloatArray = npt.NDArray[np.float64]

Pose6 = tuple[float, float, float, float, float, float]
#: A plain sequence or a numpy vector.
Vector = Sequence[float] | FloatArray


def pose6_to_se3(pose: Vector) -> pin.SE3:
    """``(x, y, z, roll, pitch, yaw)`` → placement, with ``R = Rz(yaw)·Ry(pitch)·Rx(roll)``."""
    if len(pose) != 6:
        raise ValueError(f"a pose has 6 components, got {len(pose)}")
    rotation = pin.rpy.rpyToMatrix(float(pose[3]), float(pose[4]), float(pose[5]))
    return pin.SE3(rotation, np.array([pose[0], pose[1], pose[2]], dtype=np.float64))


def se3_to_pose6(M: pin.SE3) -> Pose6:
    """Inverse of :func:`pose6_to_se3`; pitch comes back in [−π/2, π/2]."""
    p = M.translation
    rpy = pin.rpy.matrixToRpy(M.rotation)
    return (
        float(p[0]),
        float(p[1]),
        float(p[2]),
        float(rpy[0]),
        float(rpy[1]),
        float(rpy[2]),
    )


def smoothstep5(x: float) -> float:
    """Quintic smoothstep: 0 → 0, 1 → 1, zero slope and curvature at both ends.

    Inputs outside [0, 1] saturate, so a caller can feed ``elapsed / duration``
    without clamping it first.
    """
    if x <= 0.0:
        return 0.0
    if x >= 1.0:
        return 1.0
    return x * x * x * (x * (6.0 * x - 15.0) + 10.0)


def correction(
    vehicleMarm: pin.SE3, worldMvehicle_0: pin.SE3, worldMvehicle_pred: pin.SE3
) -> pin.SE3:
    """``C = (vehicleMarm)⁻¹ (worldMvehicle_pred)⁻¹ worldMvehicle_0 vehicleMarm``.

    The rigid motion, in the arm base frame, that undoes the vehicle's motion
    since the latch.
    """
    return vehicleMarm.actInv(worldMvehicle_pred.actInv(worldMvehicle_0 * vehicleMarm))


def compensated_target(
    vehicleMarm: pin.SE3,
    worldMvehicle_0: pin.SE3,
    worldMvehicle_pred: pin.SE3,
    armMtool_master: pin.SE3,
) -> pin.SE3:
    """Full compensation: ``C · armMtool_master`` (see the module docstring)."""
    return correction(vehicleMarm, worldMvehicle_0, worldMvehicle_pred) * armMtool_master


def blend_correction(C: pin.SE3, s: float) -> pin.SE3:
    """``C^s`` along C's screw: s = 0 → identity, s = 1 → C, continuous in between.

    ``s`` is clamped to [0, 1]; the end points skip log/exp so they are exact.
    """
    if s <= 0.0:
        return pin.SE3.Identity()
    if s >= 1.0:
        return C
    return pin.exp6(s * pin.log6(C).vector)


def blended_target(C: pin.SE3, armMtool_master: pin.SE3, s: float) -> pin.SE3:
    """``C^s · armMtool_master``: compensation faded by ``s`` ∈ [0, 1]."""
    return blend_correction(C, s) * armMtool_master


def rpy_rate_to_angular_velocity(worldRvehicle: FloatArray, rpy_rate: Vector) -> FloatArray:
    """World-frame angular velocity from roll/pitch/yaw rates.

    For ``R = Rz(y)·Ry(p)·Rx(r)``: ``ω = ṙ·(R x̂) + ṗ·(Rz(y) ŷ) + ẏ·ẑ``. ``R x̂`` is
    R's first column and ``Rz(y) ŷ = (−sin y, cos y, 0)``, read off the same
    column, so no angles are extracted. (Singular at pitch = ±90°, where yaw is
    undefined; a vehicle never gets there, and the yaw axis is used then.)
    """
    r_dot, p_dot, y_dot = float(rpy_rate[0]), float(rpy_rate[1]), float(rpy_rate[2])
    c0 = worldRvehicle[:, 0]
    norm = math.hypot(float(c0[0]), float(c0[1]))
    if norm > 1e-12:
        cy, sy = float(c0[0]) / norm, float(c0[1]) / norm
    else:
        cy, sy = 1.0, 0.0
    return np.array(
        [
            r_dot * c0[0] - p_dot * sy,
            r_dot * c0[1] + p_dot * cy,
            r_dot * c0[2] + y_dot,
        ],
        dtype=np.float64,
    )


class Compensator:
    """Holds the mount and the latched vehicle pose; turns predictions into targets.

    ``latch()`` when compensation engages (the master pose is from then on meant
    in the latched vehicle frame); ``target()`` and ``target_twist()`` every
    control cycle.
    """

    def __init__(self, vehicleMarm: pin.SE3) -> None:
        self._vehicleMarm = pin.SE3(vehicleMarm)
        self._armMvehicle = vehicleMarm.inverse()
        # Adjoint of armMvehicle: maps a vehicle-frame twist into the arm frame.
        self._ad_armMvehicle: FloatArray = np.asarray(self._armMvehicle.action)
        self._latched: pin.SE3 | None = None
        self._latched_arm: pin.SE3 | None = None  # worldMvehicle_0 · vehicleMarm

    @property
    def vehicleMarm(self) -> pin.SE3:
        return pin.SE3(self._vehicleMarm)

    @property
    def latched(self) -> pin.SE3 | None:
        """The latched ``worldMvehicle_0``, or None before the first latch."""
        return None if self._latched is None else pin.SE3(self._latched)

    @property
    def latched_arm(self) -> pin.SE3 | None:
        """``worldMvehicle_0 · vehicleMarm`` (not a copy: a latch replaces it, never edits it)."""
        return self._latched_arm

    def latch(self, worldMvehicle_0: pin.SE3) -> None:
        self._latched = pin.SE3(worldMvehicle_0)
        self._latched_arm = worldMvehicle_0 * self._vehicleMarm

    def unlatch(self) -> None:
        self._latched = None
        self._latched_arm = None

    def correction(self, worldMvehicle_pred: pin.SE3) -> pin.SE3:
        """The full correction C for a predicted vehicle pose."""
        if self._latched_arm is None:
            raise RuntimeError("Compensator.latch() must be called before use")
        return self._armMvehicle * worldMvehicle_pred.actInv(self._latched_arm)

    def target(
        self, worldMvehicle_pred: pin.SE3, armMtool_master: pin.SE3, blend: float
    ) -> pin.SE3:
        """``C^blend · armMtool_master``; blend is clamped to [0, 1]."""
        if blend <= 0.0:
            return pin.SE3(armMtool_master)
        return blended_target(self.correction(worldMvehicle_pred), armMtool_master, blend)

    def target_twist(
        self,
        worldMvehicle_pred: pin.SE3,
        vehicle_rate: Vector,
        armMtool_master: pin.SE3,
        blend: float,
        target: pin.SE3 | None = None,
    ) -> FloatArray:
        """Velocity of :meth:`target` caused by the vehicle's predicted motion.

        ``target`` may pass the :meth:`target` pose already computed for the same
        arguments (saves recomputing it at full blend).

        ``vehicle_rate`` is the time derivative of the vehicle pose 6-vector:
        world-frame linear velocity, then roll/pitch/yaw rates. The master pose
        and ``blend`` are taken as constant over the cycle. Returns
        ``(v, ω)`` of the target tool frame, both expressed in the arm base
        frame, ``v`` being the velocity of the tool point (pinocchio's
        LOCAL_WORLD_ALIGNED convention), ready for ``J⁺ · twist``.
        """
        if blend <= 0.0:
            return np.zeros(6, dtype=np.float64)
        R_wv = np.asarray(worldMvehicle_pred.rotation)
        v_world = np.array(vehicle_rate[0:3], dtype=np.float64)
        w_world = rpy_rate_to_angular_velocity(R_wv, vehicle_rate[3:6])
        # Body twist ν_b of worldMvehicle_pred. d/dt (P⁻¹) = −ν_b^ · P⁻¹, hence
        # Ċ = (−Ad(armMvehicle) ν_b)^ · C: C's spatial twist, in the arm frame.
        nu_body = pin.Motion(R_wv.T @ v_world, R_wv.T @ w_world)
        nu_C = self._armMvehicle.act(nu_body)
        if blend >= 1.0:
            if target is None:
                target = self.correction(worldMvehicle_pred) * armMtool_master
            px, py, pz = target.translation.tolist()
            vx, vy, vz = nu_C.linear.tolist()
            wx, wy, wz = nu_C.angular.tolist()
            # Velocity of the tool point: v_origin + ω × p, negated with the twist.
            # (Written out on floats: np.cross costs more than the rest of the cycle.)
            return np.array(
                [
                    -(vx + wy * pz - wz * py),
                    -(vy + wz * px - wx * pz),
                    -(vz + wx * py - wy * px),
                    -wx,
                    -wy,
                    -wz,
                ],
                dtype=np.float64,
            )
        C = self.correction(worldMvehicle_pred)
        # Blended, D = exp6(s·ξ), ξ = log6(C): D's body twist is
        # Jexp6(s·ξ) · s · Jlog6(C) · (C's body twist).
        s = float(blend)
        xi = pin.log6(C).vector
        nu_C_body = -C.actInv(nu_C).vector
        nu_D_body = pin.Jexp6(s * xi) @ (s * (pin.Jlog6(C) @ nu_C_body))
        target = pin.exp6(s * xi) * armMtool_master
        nu_T_body = armMtool_master.actInv(pin.Motion(nu_D_body))
        R_t = np.asarray(target.rotation)
        out = np.empty(6, dtype=np.float64)
        out[0:3] = R_t @ nu_T_body.linear
        out[3:6] = R_t @ nu_T_body.angular
        return out


__all__ = [
    "Compensator",
    "Pose6",
    "Vector",
    "blend_correction",
    "blended_target",
    "compensated_target",
    "correction",
    "pose6_to_se3",
    "rpy_rate_to_angular_velocity",
    "se3_to_pose6",
    "smoothstep5",
]
