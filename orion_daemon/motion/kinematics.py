"""Forward and inverse kinematics of the arm (pinocchio); no bus, no clock, no asyncio.

Frames follow pinocchio's ``aMb`` naming: ``armMtool`` is the tool frame's
placement in the arm base frame (``arm_base`` of the URDF).

The inverse kinematics is a damped least-squares iteration with two strict
priority levels: tool *position* first, tool *orientation* only inside the
null space of the position task. Joint limits are enforced inside every
iteration by an active set: a joint whose step would cross a limit is put on
that limit and the step of the remaining joints is solved again, so the free
joints compensate for the pinned one instead of carrying on as if it had
moved. When the target cannot be reached, the iteration settles on the
lexicographic optimum (closest reachable position, then the best orientation
at that position) and reports ``saturated=True``.

Inside a per-call box (the controller's one-cycle rate bound) the error left
is carried into the next cycle, and strict priority spends the wrist on
position cycle after cycle (robustness case 09: 13-14° of IK orientation error
on 3° of vehicle rotation). There the step is the exact optimum in the box
(:func:`~.linalg.box_qp`) of one error: the six rows in metres (orientation
times ``bounded_orientation_weight``), each priced relative to its own size at
the start of the solve (``BOX_FLOOR_M`` at least), so that no channel with
little to correct is made worse to serve one with much. With all rows at one
price, a 20 cm circle in x-y at 20 cm/s, too fast for the arm, had the z it
did not ask for drift from 1.15 to 4.11 cm RMS (the pinned strict step's
figure against the equal-price box step's).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
import numpy.typing as npt
import pinocchio as pin

from orion_daemon.config.motion import IkParams
from orion_daemon.motion.arm_model import load_arm_model
from orion_daemon.motion.linalg import FloatArray, _solve_mat, _solve_vec, box_qp
from orion_daemon.motion.wrist import closed_form_solutions, wrist_geometry

if TYPE_CHECKING:
    from orion_daemon.config.model import Config

#: Regularisation of the position null-space projector. The step itself is damped
#: by ``IkParams.damping``; the projector must stay (almost) exact, or orientation
#: leaks into the position task at an unreachable target.
_PROJECTOR_EPS2 = 1e-10

#: In a rate-bounded solve an error row smaller than this (m; orientation rows
#: at the jaw tip) is priced as if it were this large (see ``_row_weights``).
BOX_FLOOR_M = 0.005

#: Consecutive refused steps after which the iterate counts as stationary.
_MAX_REJECTIONS = 3


@dataclass(frozen=True, slots=True)
class IkResult:
    """Outcome of one IK solve; the solver never raises for numeric reasons."""

    q: FloatArray
    converged: bool
    iterations: int
    #: ``hypot(position_error_m, orientation_weight * orientation_error_rad)``, m.
    error: float
    position_error_m: float
    orientation_error_rad: float
    #: The target is out of reach or past the joint limits; ``q`` is the closest
    #: reachable pose (position first, then orientation).
    saturated: bool


def se3_error(a: pin.SE3, b: pin.SE3) -> tuple[float, float]:
    """Distance between two placements: (translation m, rotation angle rad)."""
    dp = np.asarray(a.translation) - np.asarray(b.translation)
    rot = np.asarray(a.rotation).T @ np.asarray(b.rotation)
    # Angle from the trace, clipped against rounding just past ±1.
    c = min(1.0, max(-1.0, 0.5 * (float(np.trace(rot)) - 1.0)))
    return math.sqrt(float(dp @ dp)), math.acos(c)


def arm_kinematics(cfg: Config) -> ArmKinematics:
    """The arm of a hardware configuration: its URDF, joints, limits and IK tuning."""
    model = load_arm_model(cfg.arm.urdf, cfg.arm.joint_names, cfg.arm.tool_frame)
    return ArmKinematics(
        model,
        cfg.arm.tool_frame,
        [j.min for j in cfg.arm.joints],
        [j.max for j in cfg.arm.joints],
        cfg.ik,
    )


class ArmKinematics:
    """FK, Jacobian and IK of one arm model; owns its pinocchio ``Data``.

    ``lower``/``upper`` are the joint limits the IK must respect (the config's,
    which may be narrower than the URDF's).
    """

    def __init__(
        self,
        model: pin.Model,
        tool_frame: str,
        lower: Sequence[float],
        upper: Sequence[float],
        params: IkParams,
    ) -> None:
        if not model.existFrame(tool_frame):
            raise ValueError(f"model has no frame {tool_frame!r}")
        nq = int(model.nq)
        if int(model.nv) != nq:
            raise ValueError("the arm model must have nq == nv")
        lo = np.array(lower, dtype=np.float64)
        hi = np.array(upper, dtype=np.float64)
        if lo.shape != (nq,) or hi.shape != (nq,):
            raise ValueError(f"need {nq} lower and upper limits, got {lo.shape} and {hi.shape}")
        if not (np.all(np.isfinite(lo)) and np.all(np.isfinite(hi)) and np.all(lo < hi)):
            raise ValueError(f"joint limits must be finite with lower < upper: {lo}, {hi}")
        params.check()
        self._model = model
        self._data = model.createData()
        self._frame_id = int(model.getFrameId(tool_frame))
        self._lo = lo
        self._hi = hi
        self._mid = 0.5 * (lo + hi)
        self._params = params
        self._nq = nq
        self._eye = np.eye(nq)
        self._damp_full = params.damping**2 * np.eye(nq)
        self._geometry = wrist_geometry(model, self._frame_id)
        self._trade = 0.0  # m/rad of the weighted step in a box; 0: strict priority
        self._price: FloatArray | None = None  # the box step's row weights, fixed per solve

    @property
    def nq(self) -> int:
        return self._nq

    @property
    def params(self) -> IkParams:
        return self._params

    @property
    def lower(self) -> FloatArray:
        return self._lo.copy()

    @property
    def upper(self) -> FloatArray:
        return self._hi.copy()

    @property
    def has_closed_form(self) -> bool:
        """True when the model has the spherical-wrist structure the closed form needs."""
        return self._geometry is not None

    def fk(self, q: npt.ArrayLike) -> pin.SE3:
        """``armMtool``: the tool frame in the arm base frame at joint angles ``q``."""
        qv = np.asarray(q, dtype=np.float64)
        pin.forwardKinematics(self._model, self._data, qv)
        return pin.SE3(pin.updateFramePlacement(self._model, self._data, self._frame_id))

    def fk_jacobian(self, q: npt.ArrayLike) -> tuple[pin.SE3, FloatArray]:
        """``(fk(q), jacobian(q))`` from one pinocchio pass, the same values as the two calls.

        ``computeFrameJacobian`` runs the forward kinematics and updates the tool
        placement on its way, so a caller that needs both pays for one pass.
        """
        qv = np.asarray(q, dtype=np.float64)
        fid = self._frame_id
        J = pin.computeFrameJacobian(self._model, self._data, qv, fid, pin.LOCAL_WORLD_ALIGNED)
        return pin.SE3(self._data.oMf[fid]), np.asarray(J, dtype=np.float64)

    def jacobian(self, q: npt.ArrayLike) -> FloatArray:
        """6×nq tool Jacobian, LOCAL_WORLD_ALIGNED: rows 0..2 linear velocity of the
        tool point in base axes, rows 3..5 angular velocity in base axes."""
        qv = np.asarray(q, dtype=np.float64)
        J = pin.computeFrameJacobian(
            self._model, self._data, qv, self._frame_id, pin.LOCAL_WORLD_ALIGNED
        )
        return np.array(J, dtype=np.float64)

    def solve(
        self,
        target: pin.SE3,
        q_seed: npt.ArrayLike,
        *,
        lower: FloatArray | None = None,
        upper: FloatArray | None = None,
    ) -> IkResult:
        """Joint angles that put the tool at ``target`` (``armMtool``), from ``q_seed``.

        Warm-started damped least squares; see the module docstring for the
        priorities. If that cannot meet the target and ``branch_search`` is on,
        the closed-form branches are tried as seeds; the first that converges
        wins, otherwise the local result (closest reachable pose) is returned.

        ``lower``/``upper`` narrow the limits for this solve only (one cycle's
        joint travel): the result is the closest pose in that box, weighted.
        """
        if lower is None and upper is None:
            return self._solve(target, q_seed)
        full = (self._lo, self._hi)
        lo = full[0] if lower is None else np.maximum(full[0], lower)
        hi = full[1] if upper is None else np.minimum(full[1], upper)
        self._lo, self._hi = lo, np.maximum(hi, lo)
        self._trade = self._params.bounded_orientation_weight
        self._price = None
        try:
            return self._solve(target, q_seed)
        finally:
            self._lo, self._hi = full
            self._trade = 0.0

    def _solve(self, target: pin.SE3, q_seed: npt.ArrayLike) -> IkResult:
        q = np.array(q_seed, dtype=np.float64).reshape(self._nq)
        if not math.isfinite(float(q @ q)):
            q = np.where(np.isfinite(q), q, self._mid)
        q = np.minimum(np.maximum(q, self._lo), self._hi)
        p_t = np.array(target.translation, dtype=np.float64)
        R_t = np.array(target.rotation, dtype=np.float64)
        if not (math.isfinite(float(p_t @ p_t)) and math.isfinite(float(np.sum(R_t)))):
            return self._result(q, False, 0, math.inf, math.inf, True)
        p = self._params
        if not p.branch_search or self._geometry is None:
            return self._iterate(p_t, R_t, q, p.max_iterations)
        # A warm start converges within a couple of iterations; one that has not
        # after branch_search_after is a cold start or a blocked branch: the
        # closed-form branches are cheaper than iterating on.
        first = self._iterate(p_t, R_t, q, min(p.branch_search_after, p.max_iterations))
        if first.converged:
            return first
        used = first.iterations
        for candidate in self.closed_form(target, q):
            trial = self._iterate(p_t, R_t, candidate, p.max_iterations - used)
            used += trial.iterations
            if trial.converged:
                return self._result(
                    trial.q, True, used, trial.position_error_m, trial.orientation_error_rad, False
                )
            if used >= p.max_iterations:
                break
        if first.saturated or used >= p.max_iterations:
            return self._result(
                first.q,
                False,
                used,
                first.position_error_m,
                first.orientation_error_rad,
                first.saturated,
            )
        rest = self._iterate(p_t, R_t, first.q, p.max_iterations - used)
        return self._result(
            rest.q,
            rest.converged,
            used + rest.iterations,
            rest.position_error_m,
            rest.orientation_error_rad,
            rest.saturated,
        )

    def closed_form(self, target: pin.SE3, q_ref: npt.ArrayLike) -> list[FloatArray]:
        """Closed-form solutions inside the limits, nearest ``q_ref`` first.

        Exact for a model with the ideal structure; otherwise a seed for
        :meth:`solve`. Up to 8 (2 azimuth × 2 elbow × 2 wrist branches); empty
        when the target is out of reach or the model lacks the structure (see
        :attr:`has_closed_form`).
        """
        if self._geometry is None:
            return []
        return closed_form_solutions(
            self._geometry, self._model, self._data, target, q_ref, self._lo, self._hi
        )

    # -- internals -----------------------------------------------------------------

    def _iterate(self, p_t: FloatArray, R_t: FloatArray, q: FloatArray, budget: int) -> IkResult:
        """The damped least-squares loop from ``q`` (already inside the limits).

        While the target looks reachable (the error at least halves each
        iteration and no limit is touched) it takes the plain damped Gauss-Newton
        step on the full 6-D error, which for a reachable target ends at the same
        solution as the prioritised step and costs a third of it. From the first
        sign of trouble it switches to the prioritised, limit-aware step (in a
        box: the priced box step) for the rest of the solve, so every
        non-converged result is that scheme's optimum.

        A step that does not improve the merit (position error plus a token
        weight on orientation; in a box, the priced norm) is taken back and
        retried with a smaller trust radius and a smaller share of the
        orientation step: moving in the position task's null space changes the
        position at second order, and without this a large orientation error
        would keep pushing the position off its optimum. When steps stop making
        progress the pose is a stationary point: ``saturated``.
        """
        p = self._params
        lo, hi = self._lo, self._hi
        # Steps must lower the merit (_merit): pos_err + merit_weight * ori_err,
        # one radian of orientation worth one position tolerance; in a box the priced norm.
        merit_weight = p.position_tolerance_m
        progress_floor = 1e-2 * p.position_tolerance_m
        radius = p.max_step_rad
        last_step = radius
        rejections = 0
        share = 1.0  # of the orientation step
        full_steps = True
        prev: tuple[FloatArray, FloatArray, FloatArray, float, float] | None = None
        converged = stalled = False
        iterations = 0
        while True:
            J, e, pos_err, ori_err = self._residual(q, p_t, R_t)
            if pos_err <= p.position_tolerance_m and ori_err <= p.orientation_tolerance_rad:
                converged = True
                break
            merit = self._merit(e, pos_err, ori_err, merit_weight)
            if prev is not None:
                prev_merit = self._merit(prev[2], prev[3], prev[4], merit_weight)
                worse = not merit < prev_merit  # also catches NaN
                if full_steps and (worse or pos_err + ori_err > 0.5 * (prev[3] + prev[4])):
                    full_steps = False  # not Newton-like progress: target may be out of reach
                    if worse:
                        q, J, e, pos_err, ori_err = prev
                elif worse:
                    q, J, e, pos_err, ori_err = prev
                    radius = 0.25 * min(radius, last_step)
                    share *= 0.25
                    rejections += 1
                    # Three refusals in a row shrink the step 64-fold: no nearby
                    # improvement is left, this is the closest reachable pose.
                    if rejections >= _MAX_REJECTIONS or radius < p.stall_step_rad:
                        stalled = True
                        break
                elif not full_steps:
                    rejections = 0
                    if prev_merit - merit < progress_floor:
                        stalled = True
                        break
                    radius = min(p.max_step_rad, 2.0 * radius)
                    share = min(1.0, 2.0 * share)
            if iterations >= budget:
                break
            dq, full_steps = self._next_step(J, e, q, pos_err, ori_err, share, full_steps)
            if dq is None:  # non-finite arithmetic: keep the last good q
                break
            step = float(abs(dq).max())
            if step < p.stall_step_rad:
                stalled = True
                break
            if step > radius:
                dq *= radius / step
                step = radius
            last_step = step
            prev = (q, J, e, pos_err, ori_err)
            q = np.minimum(np.maximum(q + dq, lo), hi)
            iterations += 1
        return self._result(q, converged, iterations, pos_err, ori_err, stalled)

    def _residual(
        self, q: FloatArray, p_t: FloatArray, R_t: FloatArray
    ) -> tuple[FloatArray, FloatArray, float, float]:
        """J at ``q``, the 6-D error to the target and its position and orientation norms.

        One pinocchio call gives the joint placements, the tool placement and J.
        """
        fid = self._frame_id
        J = pin.computeFrameJacobian(self._model, self._data, q, fid, pin.LOCAL_WORLD_ALIGNED)
        oMtool = self._data.oMf[fid]
        e = np.empty(6)
        e[:3] = p_t - oMtool.translation
        e[3:] = pin.log3(R_t @ oMtool.rotation.T)
        ep = e[:3]
        eo = e[3:]
        return J, e, math.sqrt(float(ep @ ep)), math.sqrt(float(eo @ eo))

    def _next_step(
        self,
        J: FloatArray,
        e: FloatArray,
        q: FloatArray,
        pos_err: float,
        ori_err: float,
        share: float,
        full_steps: bool,
    ) -> tuple[FloatArray | None, bool]:
        """The next joint step and whether plain Gauss-Newton steps are still in use.

        The plain damped step on the full error is kept while it stays inside
        the limits and the step bound; after that, the prioritised limit-aware
        step, whose Levenberg-Marquardt damping grows with the residual (a far,
        unreachable target makes the Gauss-Newton model poor). None: non-finite.
        """
        p = self._params
        if full_steps:
            dq = _solve_vec(J.T @ J + self._damp_full, J.T @ e)
            q_new = q + dq
            if (
                float(abs(dq).max()) <= p.max_step_rad  # also catches NaN
                and not (q_new < self._lo).any()
                and not (q_new > self._hi).any()
            ):
                return dq, True
        lam0 = p.damping * p.damping
        if self._trade > 0.0:
            lam2 = lam0 + p.residual_damping * (pos_err * pos_err + (self._trade * ori_err) ** 2)
            return self._box_step(J, e, q, lam2), False
        limited = self._limited_step(
            J,
            e,
            q,
            lam0 + p.residual_damping * pos_err * pos_err,
            lam0 + p.residual_damping * ori_err * ori_err,
            share,
        )
        return limited, False

    def _result(
        self,
        q: FloatArray,
        converged: bool,
        iterations: int,
        pos_err: float,
        ori_err: float,
        stalled: bool,
    ) -> IkResult:
        return IkResult(
            q=q,
            converged=converged,
            iterations=iterations,
            error=math.hypot(pos_err, self._params.orientation_weight * ori_err),
            position_error_m=pos_err,
            orientation_error_rad=ori_err,
            saturated=(not converged) and stalled,
        )

    def _limited_step(
        self,
        J: FloatArray,
        e: FloatArray,
        q: FloatArray,
        lam_pos2: float,
        lam_ori2: float,
        share: float,
    ) -> FloatArray | None:
        """Prioritised step with every joint kept inside its limits.

        Joints whose step would cross a limit are pinned on that limit; the free
        joints' step is then solved again with the pinned joints' motion taken
        out of the error. At most nq rounds, usually one.
        """
        dq = self._priority_step(J, e, lam_pos2, lam_ori2, share)
        if dq is None:
            return None
        q_new = q + dq
        out = (q_new < self._lo) | (q_new > self._hi)
        if not out.any():
            return dq
        pinned = np.zeros(self._nq, dtype=bool)
        pinned_dq = np.zeros(self._nq)
        for _ in range(self._nq):
            pinned |= out
            on_limit = np.minimum(np.maximum(q_new, self._lo), self._hi) - q
            pinned_dq[out] = on_limit[out]
            free = ~pinned
            if not free.any():
                return pinned_dq.copy()
            dq_free = self._priority_step(J * free, e - J @ pinned_dq, lam_pos2, lam_ori2, share)
            if dq_free is None:
                return None
            dq = np.where(pinned, pinned_dq, dq_free)
            q_new = q + dq
            out = ((q_new < self._lo) | (q_new > self._hi)) & free
            if not out.any():
                break
        return dq

    def _box_step(
        self, J: FloatArray, e: FloatArray, q: FloatArray, lam2: float
    ) -> FloatArray | None:
        """``argmin |P·(e − J·dq)|² + λ²·|dq|²`` with ``q + dq`` in the box.

        ``P``: the row prices (:meth:`_row_weights`). Exact (:func:`~.linalg.box_qp`);
        the rate-bound box is a few milliradians wide, so the linear model holds
        over all of it.
        """
        weights = self._row_weights(e)
        Jw, ew = J * weights[:, None], e * weights
        H = Jw.T @ Jw
        H.flat[:: self._nq + 1] += lam2
        return box_qp(H, Jw.T @ ew, self._lo - q, self._hi - q)

    def _row_weights(self, e: FloatArray) -> FloatArray:
        """Each error row priced relative to its own size at the solve's start.

        Rows in metres (orientation times ``_trade``), each divided by
        ``hypot(row, BOX_FLOOR_M)``: a channel with little to correct is not
        made worse to serve one with much (a circle in x-y must not push z).
        """
        if self._price is None:
            w = np.array([1.0, 1.0, 1.0, self._trade, self._trade, self._trade])
            self._price = w / np.sqrt((w * e) ** 2 + BOX_FLOOR_M**2)
        return self._price

    def _merit(self, e: FloatArray, pos_err: float, ori_err: float, weight: float) -> float:
        """What a step must lower: the box step's own objective, else pos + weight·ori."""
        if self._trade > 0.0:
            r = self._row_weights(e) * e
            return math.sqrt(float(r @ r))
        return pos_err + weight * ori_err

    def _priority_step(
        self, J: FloatArray, e: FloatArray, lam_pos2: float, lam_ori2: float, share: float
    ) -> FloatArray | None:
        """Damped two-level step: position task, then orientation in its null space."""
        Jp = J[:3]
        Jo = J[3:]
        JJ = Jp @ Jp.T
        m = np.empty((2, 3, 3))
        m[0] = JJ
        m[1] = JJ
        m[0].flat[::4] += lam_pos2
        m[1].flat[::4] += _PROJECTOR_EPS2
        rhs = np.empty((2, 3, self._nq + 1))
        rhs[:, :, 0] = e[:3]
        rhs[:, :, 1:] = Jp
        x = _solve_mat(m, rhs)
        dq1 = Jp.T @ x[0, :, 0]
        N = self._eye - Jp.T @ x[1, :, 1:]
        JoN = Jo @ N
        M2 = JoN @ JoN.T
        M2.flat[::4] += lam_ori2
        y = _solve_vec(M2, e[3:] - Jo @ dq1)
        # JoN.T = N @ Jo.T already lies in the null space of the position task.
        dq: FloatArray = dq1 + share * (JoN.T @ y)
        if not math.isfinite(float(dq @ dq)):
            return None
        return dq


#: load_arm_model is re-exported: the model and its solver are one import for their users.
__all__ = ["ArmKinematics", "IkResult", "arm_kinematics", "load_arm_model", "se3_error"]
