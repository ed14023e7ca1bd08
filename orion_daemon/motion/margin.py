"""Workspace margin: how far the vehicle may still move before the arm cannot hold the tool.

While compensating, the tool's world pose is held, so every vehicle motion is
undone by the arm: a vehicle translation ``+d`` moves the tool target by ``-d``
in the arm frame, a vehicle rotation turns it about the vehicle's origin the
other way. The margin along one vehicle axis and sign is the travel at which
that path of targets leaves what the arm can reach inside its joint limits —
where the IK starts to report saturation. The ROV's station keeping can use it
(the seed paper's proposed coupling): keep every margin away from zero, and
re-centre the vehicle along the suggested correction.

The path is followed by Euler continuation on the damped Jacobian inverse
(``J⁺``): from the current joint vector, each step goes 0.8 of the remaining
joint-limit distance predicted by the linearisation (at most ``max_step``),
then Newton corrections put it on the exact target and the Jacobian there
gives the next direction. The walk stops at a joint limit (margin exact to
the last step's linearisation), when the tool no longer follows the straight
path (reach: the arm stretched out or folded onto a singularity, detected by
the tracking error), or at ``max_travel``. Cost: three pinocchio passes
(pose and Jacobian at once) and three 6×6 solves per trial step, no IK solves;
``tools/bench_margin.py`` measured 0.165-0.167 ms per step (median) and 28 ms for a
complete margin, all twelve walks, back to back on the 2-core CI machine.

Pure numerics: no CAN, no clock.
"""

from __future__ import annotations

import math
from collections.abc import Generator
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt
import pinocchio as pin

from orion_daemon.motion.kinematics import ArmKinematics
from orion_daemon.motion.linalg import damped_pinv_apply

FloatArray = npt.NDArray[np.float64]
AXES = ("x", "y", "z", "roll", "pitch", "yaw")
#: ``ClosestAxis`` code for "no margin known" (not holding, no position).
NO_AXIS = 15


@dataclass(frozen=True, slots=True)
class MarginParams:
    #: Travel beyond which a direction counts as free (m, rad).
    max_travel_m: float = 1.0
    max_travel_rad: float = math.radians(60.0)
    #: Largest continuation step (m, rad of vehicle motion).
    max_step_m: float = 0.05
    max_step_rad: float = math.radians(8.0)
    #: Remaining linear travel below which the walk ends (m, rad).
    finish_m: float = 0.01
    finish_rad: float = math.radians(0.5)
    #: Where the arm cannot follow (reach), the travel is bisected down to this (m, rad).
    resolution_m: float = 0.001
    resolution_rad: float = math.radians(0.1)
    #: Continuation steps per direction at most.
    max_steps: int = 60
    #: Tool position error (m) off the straight path at which reach is lost.
    reach_tolerance_m: float = 0.005
    #: Tool orientation error (rad) at which the arm no longer holds the tool: the
    #: wrist cannot pass its singularity (roll and wrist axes aligned) without a flip.
    orientation_tolerance_rad: float = 0.02
    #: Joint motion per unit of vehicle motion (rad/m, rad/rad) beyond which the arm
    #: is at a singularity: following would take joint speeds no drift allows.
    max_joint_rate: float = 20.0
    #: Newton corrections onto the exact target after each step.
    corrections: int = 2
    damping: float = 0.05


@dataclass(frozen=True, slots=True)
class Margin:
    """Margins per vehicle axis and sign: ``plus[k]``/``minus[k]`` (m or rad, >= 0)."""

    plus: tuple[float, ...]
    minus: tuple[float, ...]

    def per_axis(self) -> tuple[float, ...]:
        """The nearer wall of each axis."""
        return tuple(min(p, m) for p, m in zip(self.plus, self.minus, strict=True))

    def closest(self, params: MarginParams = MarginParams()) -> tuple[int, int]:
        """``(axis, sign)`` nearest saturation, travel relative to each axis's ``max_travel``."""
        best = (0, 1)
        best_frac = math.inf
        for k in range(6):
            scale = params.max_travel_m if k < 3 else params.max_travel_rad
            for sign, value in ((1, self.plus[k]), (-1, self.minus[k])):
                frac = value / scale
                if frac < best_frac:
                    best, best_frac = (k, sign), frac
        return best

    def closest_code(self, params: MarginParams = MarginParams()) -> int:
        """``axis * 2 + (1 if negative)``: 0 = +x, 1 = -x, ... 11 = -yaw."""
        axis, sign = self.closest(params)
        return axis * 2 + (1 if sign < 0 else 0)

    def correction_m(self) -> tuple[float, float, float]:
        """Vehicle translation (vehicle frame, m) that centres the arm in its margins."""
        return tuple((p - m) / 2.0 for p, m in zip(self.plus[:3], self.minus[:3], strict=True))  # type: ignore[return-value]

    def envelope_m(self) -> tuple[tuple[float, ...], tuple[float, ...]]:
        """The box of vehicle positions (vehicle frame, from here) the arm can follow."""
        return tuple(-m for m in self.minus[:3]), tuple(self.plus[:3])

    def as_dict(self, params: MarginParams = MarginParams()) -> dict[str, object]:
        axis, sign = self.closest(params)
        trans = {
            a: round(v * 1000.0, 1) for a, v in zip(AXES[:3], self.per_axis()[:3], strict=True)
        }
        rot = {
            a: round(math.degrees(v), 2) for a, v in zip(AXES[3:], self.per_axis()[3:], strict=True)
        }
        return {
            "margin_mm": trans,
            "margin_deg": rot,
            "plus": [round(v, 5) for v in self.plus],
            "minus": [round(v, 5) for v in self.minus],
            "closest": f"{'+' if sign > 0 else '-'}{AXES[axis]}",
            "closest_code": self.closest_code(params),
            "correction_mm": [round(v * 1000.0, 1) for v in self.correction_m()],
            "envelope_m": [[round(v, 4) for v in side] for side in self.envelope_m()],
        }


def _task_rate(q_tool: FloatArray, R: FloatArray, c: FloatArray, k: int) -> FloatArray:
    """The tool twist (arm frame) a unit +k vehicle motion asks of the arm.

    Vehicle translation +e_k: the target moves by -R e_k. Vehicle rotation about
    +e_k at its origin ``c``: the target turns back about the same axis.
    """
    u = np.zeros(6)
    if k < 3:
        u[:3] = -R[:, k]
        return u
    w = -R[:, k - 3]
    r = q_tool - c
    u[0] = w[1] * r[2] - w[2] * r[1]
    u[1] = w[2] * r[0] - w[0] * r[2]
    u[2] = w[0] * r[1] - w[1] * r[0]
    u[3:] = w
    return u


def _target(armMvehicle: pin.SE3, vehicleMtool0: pin.SE3, k: int, s: float) -> pin.SE3:
    """The tool target (arm frame) once the vehicle has moved by ``s`` along axis ``k``."""
    xi = np.zeros(6)
    xi[k] = s
    V = pin.exp6(pin.Motion(xi))  # vehicle motion in its own frame
    result: pin.SE3 = armMvehicle * V.inverse() * vehicleMtool0
    return result


def _pose_error(M: pin.SE3, target: pin.SE3) -> FloatArray:
    """Twist (arm frame: tool point velocity, angular rate) from tool pose ``M`` to ``target``."""
    R = np.asarray(M.rotation)
    e = np.empty(6)
    e[:3] = np.asarray(target.translation) - np.asarray(M.translation)
    e[3:] = R @ pin.log3(R.T @ np.asarray(target.rotation))
    return e


def _walk(
    kin: ArmKinematics,
    q0: FloatArray,
    armMvehicle: pin.SE3,
    k: int,
    sign: int,
    params: MarginParams,
    lo: FloatArray,
    hi: FloatArray,
) -> Generator[None, None, float]:
    """The margin walk of one direction, one trial step per ``next()``; returns the margin.

    Each pose the walk visits gets one pinocchio pass (:meth:`ArmKinematics.fk_jacobian`):
    the tool pose and the Jacobian there serve its error, its correction and, once the
    step is taken, the next step's direction.
    """
    rotational = k >= 3
    cap = params.max_travel_rad if rotational else params.max_travel_m
    max_step = params.max_step_rad if rotational else params.max_step_m
    finish = params.finish_rad if rotational else params.finish_m
    resolution = params.resolution_rad if rotational else params.resolution_m
    M, J = kin.fk_jacobian(q0)
    vehicleMtool0 = armMvehicle.inverse() * M
    R = np.asarray(armMvehicle.rotation)
    c = np.asarray(armMvehicle.translation)
    q = q0.copy()
    s = 0.0
    linear = math.inf
    steps = 0
    det0 = float(np.sign(np.linalg.det(J))) or 1.0
    while steps < params.max_steps:
        steps += 1
        u = _task_rate(np.asarray(M.translation), R, c, k) * sign
        dq = damped_pinv_apply(J, u, params.damping)
        with np.errstate(divide="ignore", invalid="ignore"):
            room = np.where(dq > 0, (hi - q) / dq, np.where(dq < 0, (lo - q) / dq, np.inf))
        linear = min(float(np.min(np.maximum(room, 0.0))), cap - s)
        if linear <= finish:
            return min(s + linear, cap)  # close to the limit: the linearisation is exact enough
        step = min(0.8 * linear, max_step)
        while True:
            # Euler step, then Newton corrections onto the exact target of travel s.
            target = _target(armMvehicle, vehicleMtool0, k, sign * (s + step))
            q_next = np.clip(q + step * dq, lo, hi)
            for _ in range(params.corrections):
                M_c, J_c = kin.fk_jacobian(q_next)
                e = _pose_error(M_c, target)
                q_next = np.clip(q_next + damped_pinv_apply(J_c, e, params.damping), lo, hi)
            M_next, J_next = kin.fk_jacobian(q_next)
            err = _pose_error(M_next, target)
            # joint motion per vehicle motion over the step (not at one point: right
            # at a passable singularity the instantaneous rate is unbounded)
            rate = float(np.max(np.abs(q_next - q))) / step
            tracking = (
                float(np.linalg.norm(err[:3])) <= params.reach_tolerance_m
                and float(np.linalg.norm(err[3:])) <= params.orientation_tolerance_rad
                and rate <= params.max_joint_rate
            )
            # det J changes sign only through a singularity (wrist aligned, elbow
            # straight): the margin ends there, and bisection finds where.
            if tracking and float(np.linalg.det(J_next)) * det0 > 0.0:
                break
            if step <= resolution:
                return s  # the arm cannot follow: out of reach, or a singularity
            step *= 0.5
            steps += 1
            yield
        q, M, J = q_next, M_next, J_next
        s += step
        yield
        if s >= cap - 1e-12:
            return cap
    return min(s + linear, cap)


def _finish(walk: Generator[None, None, float]) -> float:
    """Run one margin walk to its end at once (no step budget); its margin."""
    while True:
        try:
            next(walk)
        except StopIteration as done:
            return float(done.value)


class IncrementalMargin:
    """The twelve margin walks spread over calls, at most ``steps`` trial steps a call.

    For a control loop: each walk costs tens of Jacobians, so a whole margin is
    built over many margin ticks, deterministically (a fixed step budget,
    not a time budget, so a replay reproduces it). A walk starts from the joint
    vector current at its start; :attr:`margin` is the latest complete set.
    """

    def __init__(
        self, kin: ArmKinematics, vehicleMarm: pin.SE3, params: MarginParams = MarginParams()
    ) -> None:
        self.kin = kin
        self.armMvehicle = vehicleMarm.inverse()
        self.params = params
        self.lo, self.hi = kin.lower, kin.upper
        self.margin: Margin | None = None
        self.reset()

    def reset(self) -> None:
        self.margin = None
        self._values: list[float | None] = [None] * 12
        self._index = 0
        self._walk: Generator[None, None, float] | None = None

    @property
    def empty(self) -> bool:
        """No margin and no walk under way (as after :meth:`reset`)."""
        return self.margin is None and self._walk is None and self._index == 0

    def advance(self, q: npt.ArrayLike, steps: int) -> None:
        """Spend up to ``steps`` trial steps; start walks from ``q`` as they begin."""
        for _ in range(steps):
            if self._walk is None:
                k, sign = divmod(self._index, 2)
                self._walk = _walk(
                    self.kin, np.asarray(q, dtype=np.float64), self.armMvehicle, k,
                    -1 if sign else 1, self.params, self.lo, self.hi,
                )  # fmt: skip
            try:
                next(self._walk)
            except StopIteration as done:
                self._values[self._index] = float(done.value)
                self._walk = None
                self._index = (self._index + 1) % 12
                if self._index == 0 and None not in self._values:
                    vals = [float(v) for v in self._values if v is not None]
                    self.margin = Margin(tuple(vals[0::2]), tuple(vals[1::2]))


def axis_margin(
    kin: ArmKinematics,
    q: npt.ArrayLike,
    vehicleMarm: pin.SE3,
    axis: int,
    params: MarginParams = MarginParams(),
) -> tuple[float, float]:
    """``(plus, minus)`` margins of one vehicle axis (0..5: x y z roll pitch yaw)."""
    q0 = np.asarray(q, dtype=np.float64)
    armMvehicle = vehicleMarm.inverse()
    lo, hi = kin.lower, kin.upper
    return (
        _finish(_walk(kin, q0, armMvehicle, axis, 1, params, lo, hi)),
        _finish(_walk(kin, q0, armMvehicle, axis, -1, params, lo, hi)),
    )


def workspace_margin(
    kin: ArmKinematics,
    q: npt.ArrayLike,
    vehicleMarm: pin.SE3,
    params: MarginParams = MarginParams(),
) -> Margin:
    """The margins of the arm at joint vector ``q`` holding its current tool pose."""
    q0 = np.asarray(q, dtype=np.float64)
    armMvehicle = vehicleMarm.inverse()
    lo, hi = kin.lower, kin.upper
    plus = tuple(_finish(_walk(kin, q0, armMvehicle, k, 1, params, lo, hi)) for k in range(6))
    minus = tuple(_finish(_walk(kin, q0, armMvehicle, k, -1, params, lo, hi)) for k in range(6))
    return Margin(plus, minus)
