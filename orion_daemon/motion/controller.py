"""Compensated mode: predictor, compensation + IK, and the jerk-limited output stage.

Three pieces of work, each run by its own periodic task in the daemon and
sharing state by latest-value handoff:

* :meth:`Controller.predictor_tick` drains the navigation samples received
  since the last tick (a bounded buffer), updates the predictor, scores its
  earlier predictions against them, and publishes the vehicle pose predicted
  for the time a command issued now takes effect.
* :meth:`Controller.compensation_tick` turns the operator's master pose and
  the latest prediction into an arm target: ``C^s · armMtool_master`` (see
  :mod:`orion_daemon.motion.compensation`), solves the IK, and maps the predicted
  vehicle velocity (and acceleration) through the Jacobian for feed-forward.
  ``s`` is the blend: it fades out when navigation goes stale and back in when
  it returns.
* :meth:`Controller.output_tick` runs ruckig at the command rate towards the
  latest IK target (extrapolated with its feed-forward velocity), or brings the
  arm to a planned stop. Every output respects the joint limits.

Nothing here does I/O or reads a clock; ``now`` comes in as an argument.
"""

from __future__ import annotations

import collections
import dataclasses
import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import pinocchio as pin

from orion_daemon.config.limits import JointLimit
from orion_daemon.config.motion import CompensationParams, PredictorConfig
from orion_daemon.core.records import NavKind, NavSample
from orion_daemon.motion.compensation import (
    Compensator,
    pose6_to_se3,
    se3_to_pose6,
    smoothstep5,
)
from orion_daemon.motion.kinematics import ArmKinematics, IkResult
from orion_daemon.motion.linalg import FloatArray, damped_pinv_apply
from orion_daemon.motion.outcome import (
    OutcomeGain,
    correction_sent,
    rounded,
    scale_goal,
    twist_scale,
)
from orion_daemon.motion.predict import Prediction, Predictor, make_predictor
from orion_daemon.motion.predict.base import wrap_angle
from orion_daemon.motion.predict.scorer import ResidualScorer
from orion_daemon.motion.quality import AxisGain
from orion_daemon.motion.trajectory import JointTrajectory, TrajectoryStep

NAV_BUFFER = 64  # samples between two predictor ticks; more is a stalled task, not data
#: A prediction made longer ago than this is not used: the predictor task has
#: stalled (it normally publishes every 20 ms); the compensation fades out.
PREDICTION_STALE_S = 0.25


@dataclass(frozen=True, slots=True)
class IkTarget:
    """What the compensation task hands to the output task."""

    t: float
    q: tuple[float, ...]
    v: tuple[float, ...]  # feed-forward joint velocity
    a: tuple[float, ...]  # feed-forward joint acceleration
    saturated: bool
    converged: bool


class Blend:
    """A smooth fade of the compensation between two levels (quintic smoothstep)."""

    def __init__(self, value: float = 0.0) -> None:
        self._from = value
        self._to = value
        self._t0 = 0.0
        self._duration = 1.0

    def value(self, now: float) -> float:
        x = (now - self._t0) / self._duration if self._duration > 0 else 1.0
        return self._from + (self._to - self._from) * smoothstep5(x)

    def set(self, value: float) -> None:
        self._from = self._to = value

    def fade_to(self, target: float, now: float, duration: float) -> None:
        current = self.value(now)
        self._from, self._to, self._t0 = current, target, now
        self._duration = duration * abs(target - current)  # a partial fade takes its share

    def fading(self, now: float) -> bool:
        return self.value(now) != self._to

    @property
    def target(self) -> float:
        return self._to


@dataclass(frozen=True, slots=True)
class _Glide:
    """The latch moving to another world reference: the one held before a navigation
    gap, or at engage the vehicle's pose at the engage instant."""

    start: pin.SE3  # worldMvehicle_0 on return (continuous with the target in use)
    xi: FloatArray  # log6(start⁻¹ · reference latch)
    anchor_start: tuple[float, ...]
    anchor_end: tuple[float, ...]
    t0: float
    duration: float
    #: Engage: the instant whose vehicle pose the reference is; None: a fixed
    #: reference. The fixes that arrive during the glide refine the
    #: predictor's estimate of that pose (``Predictor.hold``), and the glide
    #: follows it.
    at: float | None = None


class Controller:
    """State and work of the compensated mode for one arm."""

    def __init__(
        self,
        kin: ArmKinematics,
        limits: tuple[JointLimit, ...],
        vehicleMarm: pin.SE3,
        predictor_cfg: PredictorConfig,
        params: CompensationParams,
        command_dt: float,
        compensation_dt: float = 0.02,
    ) -> None:
        self.kin = kin
        self.limits = limits
        self.params = params
        self.predictor_cfg = predictor_cfg
        self.predictor: Predictor = make_predictor(predictor_cfg)
        self.scorer = ResidualScorer(params.residual_window_s)
        self.gain = AxisGain(params.trust_margin, params.fade_s)
        self._gained: pin.SE3 | None = None  # the trust-scaled prediction last used
        self.outcome = OutcomeGain(
            params.outcome_window_s,
            params.outcome_margin,
            params.outcome_floor,
            params.outcome_fade_s,
        )
        self.compensator = Compensator(vehicleMarm)
        self._vmax = np.array([lim.velocity for lim in limits])
        self.compensation_dt = compensation_dt
        self.trajectory = JointTrajectory(
            limits, command_dt, synchronized=params.synchronized_output
        )
        self._nav: collections.deque[NavSample] = collections.deque(maxlen=NAV_BUFFER)
        self.nav_dropped = 0
        # Latest-value handoffs.
        self.prediction: Prediction | None = None
        self._pred_se3: tuple[Prediction, pin.SE3] | None = None
        self._master_fk: tuple[bytes, pin.SE3] | None = None
        self._jump: tuple[float, ...] | None = None  # prediction change being blended in
        self._jump_t = 0.0
        self.target: IkTarget | None = None
        self._delta: list[float] | None = None  # proportional output: last angle delta
        self.last_step: TrajectoryStep | None = None
        # Compensation state.
        self.blend = Blend(0.0)
        self.nav_ok = False
        self._frozen_pred: pin.SE3 | None = None
        # Navigation gap: when it began, and the latch and trust anchor held before.
        self._lost: tuple[float, pin.SE3, tuple[float, ...]] | None = None
        self._glide: _Glide | None = None
        self.resumed = 0
        self._hold_pose: pin.SE3 | None = None  # HOLD: the tool pose to keep
        self._q_seed: FloatArray | None = None
        self.engaged = False
        # Figures for status.
        self.ik_iterations: collections.deque[int] = collections.deque(maxlen=1000)
        self.ik_saturated = 0
        self.ik_not_converged = 0
        self.trajectory_errors = 0
        self.last_ik: IkResult | None = None

    # ---------------------------------------------------------------- predictor
    def nav_in(self, sample: NavSample) -> None:
        """Receive path: hand a navigation sample to the next predictor tick."""
        if len(self._nav) == self._nav.maxlen:
            self.nav_dropped += 1
        self._nav.append(sample)

    def predictor_tick(self, now: float, nav_fresh: bool) -> None:
        t_pred = now + self.predictor.lookahead_s
        before = self._published(t_pred) if self._nav and self.predictor.ready else None
        fixes = False
        t_fix = -math.inf
        while self._nav:
            sample = self._nav.popleft()
            self.scorer.score(sample)
            if self.predictor.update(sample) and sample.kind is NavKind.POSE:
                fixes = True
                t_fix = max(t_fix, sample.t)
        anchor = self.gain.anchor_pose
        if fixes and self.params.trust_margin > 0.0 and anchor is not None:
            self.gain.retarget(self.scorer.regression(anchor))
        if fixes and self.engaged and self.outcome.enabled and self.predictor.ready:
            # The vehicle where the predictor now puts it at the fix's time: the
            # arm's outcome is judged against the best estimate there is.
            vehicle = pose6_to_se3(self.predictor.predict(t_fix).pose)
            self.outcome.observe(t_fix, vehicle * self.compensator.vehicleMarm, self.kin.fk)
        if not (nav_fresh and self.predictor.ready):
            return
        raw = self.predictor.predict(t_pred)
        # The live score is of the predictor itself, not of the smoothing.
        self.scorer.record(raw)
        if before is not None and self.params.prediction_smoothing_s > 0.0:
            self._jump = tuple(b - r for b, r in zip(before.pose, raw.pose, strict=True))
            self._jump_t = t_pred
        self.prediction = self._smoothed(raw)

    def _published(self, t: float) -> Prediction:
        return self._smoothed(self.predictor.predict(t))

    def _smoothed(self, raw: Prediction) -> Prediction:
        tau = self.params.prediction_smoothing_s
        if self._jump is None or tau <= 0.0:
            return raw
        x = (raw.t - self._jump_t) / tau
        if x >= 1.0:
            self._jump = None
            return raw
        x = max(x, 0.0)
        keep = 1.0 - smoothstep5(x)
        rate = -30.0 * x * x * (1.0 - x) * (1.0 - x) / tau  # d(keep)/dt
        return Prediction(
            raw.t,
            tuple(p + j * keep for p, j in zip(raw.pose, self._jump, strict=True)),
            tuple(v + j * rate for v, j in zip(raw.velocity, self._jump, strict=True)),
            raw.accel,
        )

    def set_predictor(self, cfg: PredictorConfig) -> None:
        """Replace the predictor (not while compensating: a new one needs warm-up)."""
        self.predictor_cfg = cfg
        self.predictor = make_predictor(cfg)
        self.scorer.reset()
        self.prediction = None
        self._jump = None

    def set_paper_params(self, **changes: Any) -> None:
        params = dataclasses.replace(self.predictor_cfg.paper, **changes)
        params.check()
        self.predictor_cfg = dataclasses.replace(self.predictor_cfg, paper=params)
        if self.predictor.name == "paper":
            self.predictor.params = params  # type: ignore[attr-defined]

    # ------------------------------------------------------------- engagement
    def _latch(self, latched: pin.SE3, vehicle: pin.SE3) -> None:
        """Latch the compensation; the trust scaling counts motion from ``vehicle``."""
        self.compensator.latch(latched)
        self.gain.anchor(se3_to_pose6(vehicle))
        self._gained = None
        self._glide = None
        self._lost = None
        self.predictor.hold(None)

    def _latch_here(self, now: float, pred: pin.SE3) -> None:
        """Latch at the prediction (no step), then glide to the vehicle's pose at ``now``.

        The prediction is for a lookahead ahead, and a young filter's is the
        least certain: latched as it is, the tool would be held that far from
        where the operator engaged (``latch_at_now``). The predictor holds
        ``now`` and refines its estimate of it with each fix during the glide.
        """
        self._latch(pred, pred)
        if not self.params.latch_at_now or not self.predictor.ready:
            return
        self.predictor.hold(now)
        here = self.predictor.held()
        assert here is not None  # just held
        self._start_glide(now, pose6_to_se3(here), here, at=now)

    def _trusted(self, now: float, pred: pin.SE3) -> pin.SE3:
        """The live prediction with each axis' motion since the latch scaled by its trust."""
        self._gained = pred
        if self.params.trust_margin <= 0.0 or self.prediction is None:
            return pred
        g = self.gain.value(now)
        anchor = self.gain.anchor_pose
        if anchor is None or min(g) >= 1.0:
            return pred
        pose = self.prediction.pose
        scaled = [
            a + gi * (wrap_angle(p - a) if i >= 3 else p - a)
            for i, (p, a, gi) in enumerate(zip(pose, anchor, g, strict=True))
        ]
        self._gained = pose6_to_se3(scaled)
        return self._gained

    def predicted_vehicle(self) -> pin.SE3 | None:
        if self._frozen_pred is not None:
            return self._frozen_pred
        pred = self.prediction
        if pred is None:
            return None
        if self._pred_se3 is None or self._pred_se3[0] is not pred:
            self._pred_se3 = (pred, pose6_to_se3(pred.pose))  # once per prediction
        return self._pred_se3[1]

    def engage(self, now: float, q_now: FloatArray, v_now: FloatArray, hold: bool) -> bool:
        """Latch ``P_0`` with zero offset and start tracking from the arm's state.

        ``hold`` keeps the current tool pose instead of following the master.
        """
        pred = self.predicted_vehicle()
        if pred is None:
            return False
        self._frozen_pred = None
        self._latch_here(now, pred)
        self.blend.set(1.0)
        self.nav_ok = True
        self.resumed = 0
        self._hold_pose = self.kin.fk(q_now) if hold else None
        self._q_seed = np.array(q_now, dtype=np.float64)
        self.trajectory.reset(list(q_now), list(v_now))
        self.target = None
        self._delta = None
        self.outcome.reset()
        self.engaged = True
        return True

    def engage_joint_hold(self, q_now: FloatArray, v_now: FloatArray) -> None:
        """Hold in joint space (no navigation): a planned stop, then stay."""
        self.engaged = False
        self.target = None
        self._hold_pose = None
        self.trajectory.reset(list(q_now), list(v_now))

    def relatch(self) -> bool:
        """Re-latch ``P_0`` to the current prediction (the target returns to the master)."""
        pred = self.predicted_vehicle()
        if pred is None or not self.engaged:
            return False
        self._latch(pred, pred)
        self.outcome.reset()  # a new reference: what the arm achieves is measured anew
        return True

    def disengage(self) -> None:
        self.engaged = False
        self.predictor.hold(None)
        self.target = None
        self._hold_pose = None
        self._frozen_pred = None

    # ------------------------------------------------------------ compensation
    def compensation_tick(
        self,
        now: float,
        master_q: FloatArray | None,
        nav_fresh: bool,
        master_v: FloatArray | None = None,
        feedback_q: Sequence[float] | None = None,
    ) -> None:
        """IK target for the latest prediction and master pose.

        ``master_v`` is the master arm's joint velocity: the operator's own
        motion is fed forward as well, so the output does not lag the master
        while compensating (the vehicle part comes from the prediction).
        ``feedback_q`` (the arm's measured joints, None when stale) feeds the
        live measurement of what the compensation achieves (:mod:`.outcome`).
        """
        if not self.engaged:
            return
        self._track_navigation(now, nav_fresh and self._prediction_usable(now))
        self._glide_tick(now)
        pred = self.predicted_vehicle()
        velocity: tuple[float, ...] = ()
        accel: tuple[float, ...] = ()
        if pred is not None and self._frozen_pred is None and self.prediction is not None:
            pred = self._trusted(now, pred)
            g = self.gain.value(now) if self.params.trust_margin > 0.0 else (1.0,) * 6
            velocity = tuple(v * gi for v, gi in zip(self.prediction.velocity, g, strict=True))
            accel = tuple(a * gi for a, gi in zip(self.prediction.accel, g, strict=True))
        if self._hold_pose is not None:
            reference = self._hold_pose
        elif master_q is not None:
            reference = self._master_pose(master_q)
        else:
            return  # no master: the output task keeps the last target
        s = self.blend.value(now) if pred is not None else 0.0
        full = reference if pred is None else self.compensator.target(pred, reference, s)
        goal, scale = self._outcome_scaled(now, pred, full, reference, s, feedback_q)
        seed = self._q_seed if self._q_seed is not None else master_q
        assert seed is not None
        if self.params.ik_rate_bound > 0.0 and self._q_seed is not None:
            reach = self._vmax * (self.params.ik_rate_bound * self.compensation_dt)
            result = self.kin.solve(goal, seed, lower=seed - reach, upper=seed + reach)
        else:
            result = self.kin.solve(goal, seed)
        self.last_ik = result
        self.ik_iterations.append(result.iterations)
        saturated, converged = self._ik_flags(result)
        if saturated:
            self.ik_saturated += 1
        if not converged:
            self.ik_not_converged += 1
        self._q_seed = result.q
        v = a = (0.0,) * len(self.limits)
        if self.params.feedforward:
            if self._hold_pose is not None:
                master_v = None  # holding: the master's motion is not followed
            if pred is not None and s > 0.0 and velocity:
                v, a = self._feedforward(
                    pred,
                    velocity,
                    accel,
                    reference,
                    s,
                    result.q,
                    full,
                    master_q,
                    master_v,
                    scale,
                )
            elif master_v is not None:
                v = tuple(master_v.tolist())  # target == master: joint for joint
        # The target belongs to the instant its prediction was made for (the
        # predictor runs on its own timer); the output task extrapolates from there.
        t_target = now
        if self.prediction is not None and self._frozen_pred is None:
            t_target = self.prediction.t - self.predictor.lookahead_s
        self.target = IkTarget(t_target, tuple(result.q.tolist()), v, a, saturated, converged)

    def _outcome_scaled(
        self,
        now: float,
        pred: pin.SE3 | None,
        full: pin.SE3,
        reference: pin.SE3,
        s: float,
        feedback_q: Sequence[float] | None,
    ) -> tuple[pin.SE3, FloatArray | None]:
        """The target scaled by the outcome gains (and its twist map); records the tick."""
        if pred is None or not self.outcome.enabled:
            return full, None
        og = self.outcome.value(now)
        goal, scale = full, None
        worldRarm = np.asarray(pred.rotation) @ np.asarray(self.compensator.vehicleMarm.rotation)
        if s > 0.0 and min(og) < 1.0:
            goal = scale_goal(full, reference, worldRarm, og)
            scale = twist_scale(worldRarm, og)
        latched = self.compensator.latched_arm
        if feedback_q is not None and latched is not None:
            sent = correction_sent(full, reference, worldRarm)
            gains = [s * g for g in og]
            self.outcome.record(now, feedback_q, reference, latched, gains, sent)
        return goal, scale

    def _ik_flags(self, result: IkResult) -> tuple[bool, bool]:
        """(saturated, converged) as the status bits report them.

        Saturated: the solution misses the target by more than the stated
        tolerances (``saturation_tolerance_m``/``_rad``): the commanded tool
        pose is really not the compensated one. Not converged: the iteration
        budget ran out while still improving; a solve that stopped at the
        closest reachable pose (the rate bound or a joint limit) did finish.
        """
        p = self.params
        saturated = (
            result.position_error_m > p.saturation_tolerance_m
            or result.orientation_error_rad > p.saturation_tolerance_rad
        )
        return saturated, result.converged or result.saturated

    def _master_pose(self, master_q: FloatArray) -> pin.SE3:
        """FK of the master, recomputed only when the master moved (it often stands still)."""
        key = master_q.tobytes()
        if self._master_fk is None or self._master_fk[0] != key:
            self._master_fk = (key, self.kin.fk(master_q))
        return self._master_fk[1]

    def _prediction_usable(self, now: float) -> bool:
        """The predictor is ready and its latest prediction is current.

        A restarting axis (after a gap or a believed jump) makes the predictor
        not ready while navigation is still fresh: that is treated exactly like
        lost navigation, a fade-out from the last good prediction, held still,
        and a fade back in once it is ready again; never a jump.
        """
        pred = self.prediction
        if pred is None or not self.predictor.ready:
            return False
        made = pred.t - self.predictor.lookahead_s
        return now - made <= PREDICTION_STALE_S

    def _track_navigation(self, now: float, nav_fresh: bool) -> None:
        if self.nav_ok and not nav_fresh:
            # Navigation lost (or the predictor restarting): keep the last
            # prediction and fade the correction out.
            self.nav_ok = False
            gained = self._gained
            self._frozen_pred = gained if gained is not None else self.predicted_vehicle()
            self.blend.fade_to(0.0, now, self.params.fade_s)
            self._remember_reference(now)
        elif not self.nav_ok and nav_fresh and self.prediction is not None:
            self.nav_ok = True
            pred = pose6_to_se3(self.prediction.pose)
            s = self.blend.value(now)
            lost = self._lost
            if s <= 0.0 or self._frozen_pred is None:
                self._latch(pred, pred)  # zero offset now, fade back in
                self.blend.set(0.0)
            else:
                # Fade-out incomplete: latch so the new correction equals the one in
                # use (C_new(pred) == C_old^s), then fade from there.
                current = self.compensator.target(self._frozen_pred, pin.SE3.Identity(), s)
                vMa = self.compensator.vehicleMarm
                self._latch(pred * vMa * current * vMa.inverse(), pred)
                self.blend.set(1.0)
            self._frozen_pred = None
            self.blend.fade_to(1.0, now, self.params.fade_s)
            if lost is not None and now - lost[0] <= self.params.resume_s:
                self._start_glide(now, lost[1], lost[2])

    def _remember_reference(self, now: float) -> None:
        """At a navigation loss: the world reference to come back to (kept over a glide)."""
        if self.params.resume_s <= 0.0:
            return
        if self._glide is not None:
            g = self._glide
            end = g.start * pin.exp6(pin.Motion(g.xi))
            self._lost = (now, end, g.anchor_end)
            self._glide = None
            self.predictor.hold(None)
            return
        latched, anchor = self.compensator.latched, self.gain.anchor_pose
        if latched is not None and anchor is not None:
            self._lost = (now, latched, anchor)

    def _start_glide(
        self,
        now: float,
        reference: pin.SE3,
        anchor: tuple[float, ...],
        at: float | None = None,
    ) -> None:
        """Move the latch from the one just made (continuous) to ``reference``.

        ``at``: the engage glide, to the vehicle's pose at that instant (see
        :class:`_Glide`); otherwise a resume, counted in ``resumed``.
        """
        start = self.compensator.latched
        start_anchor = self.gain.anchor_pose
        if start is None or start_anchor is None:
            return
        xi = np.asarray(pin.log6(start.actInv(reference)).vector, dtype=np.float64)
        p = self.params
        duration = max(
            p.fade_s,
            float(np.linalg.norm(xi[0:3])) / p.resume_speed_m_s,
            float(np.linalg.norm(xi[3:6])) / p.resume_speed_rad_s,
        )
        self._glide = _Glide(pin.SE3(start), xi, start_anchor, anchor, now, duration, at)
        if at is None:
            self.resumed += 1

    def _reestimate(self, g: _Glide) -> _Glide:
        """The engage glide towards the predictor's latest estimate of its instant."""
        end = self.predictor.held()
        if end is None or end == g.anchor_end:
            return g
        xi = np.asarray(pin.log6(g.start.actInv(pose6_to_se3(end))).vector, dtype=np.float64)
        self._glide = dataclasses.replace(g, xi=xi, anchor_end=end)
        return self._glide

    def _glide_tick(self, now: float) -> None:
        g = self._glide
        if g is None:
            return
        if g.at is not None and self.predictor.ready and self._frozen_pred is None:
            g = self._reestimate(g)
        x = smoothstep5((now - g.t0) / g.duration)
        self.compensator.latch(g.start * pin.exp6(pin.Motion(x * g.xi)))
        self.gain.anchor(
            [
                a + x * (wrap_angle(b - a) if i >= 3 else b - a)
                for i, (a, b) in enumerate(zip(g.anchor_start, g.anchor_end, strict=True))
            ]
        )
        if x >= 1.0:
            self._glide = None
            self.predictor.hold(None)

    def _feedforward(
        self,
        pred: pin.SE3,
        velocity: tuple[float, ...],
        accel_rate: tuple[float, ...],
        reference: pin.SE3,
        s: float,
        q: FloatArray,
        goal: pin.SE3,
        master_q: FloatArray | None,
        master_v: FloatArray | None,
        scale: FloatArray | None = None,
    ) -> tuple[tuple[float, ...], tuple[float, ...]]:
        """Joint velocity and acceleration feed-forward; ``goal`` is the full-gain target.

        ``scale`` (:func:`~orion_daemon.motion.outcome.twist_scale`) scales the
        vehicle's part of the twist as the outcome gains scaled the target.
        """
        twist = self.compensator.target_twist(pred, velocity, reference, s, target=goal)
        if scale is not None:
            twist = scale @ twist
        if master_v is not None and master_q is not None:
            # The master tool's own twist, carried through the (momentarily
            # constant) correction: target = C·master, so v_t = R_C·v_m, ω_t = R_C·ω_m.
            tw = self.kin.jacobian(master_q) @ master_v
            R_C = np.asarray(goal.rotation) @ np.asarray(reference.rotation).T
            twist = twist + np.concatenate((R_C @ tw[0:3], R_C @ tw[3:6]))
        J = self.kin.jacobian(q)
        damping = self.params.feedforward_damping
        if self.params.output == "proportional":
            # The speed controller takes a velocity only: no acceleration to map.
            qd = damped_pinv_apply(J, twist, damping)
            return tuple(qd.tolist()), (0.0,) * len(self.limits)
        # The twist is linear in the vehicle rate (for a constant master pose), so the
        # same map applied to the predicted acceleration gives the target's
        # acceleration up to the (small) quadratic terms.
        accel = self.compensator.target_twist(pred, accel_rate, reference, s)
        if scale is not None:
            accel = scale @ accel
        both = damped_pinv_apply(J, np.column_stack((twist, accel)), damping)
        return tuple(both[:, 0].tolist()), tuple(both[:, 1].tolist())

    # ------------------------------------------------------------------ output
    def output_tick(self, now: float) -> TrajectoryStep:
        """One command-rate step towards the latest target (or a planned stop)."""
        tgt = self.target
        if tgt is None:
            self._delta = None
            step = self.trajectory.step_stop()
        else:
            h = max(0.0, now - tgt.t)
            h_max = self.params.max_extrapolation_periods * self.compensation_dt
            if h > h_max:
                # Stale: hold where the extrapolation ended, with no feed-forward.
                q = [
                    qi + vi * h_max + 0.5 * ai * h_max * h_max
                    for qi, vi, ai in zip(tgt.q, tgt.v, tgt.a, strict=True)
                ]
                v = [0.0] * len(q)
                a = v
            else:
                q = [
                    qi + vi * h + 0.5 * ai * h * h
                    for qi, vi, ai in zip(tgt.q, tgt.v, tgt.a, strict=True)
                ]
                v = [vi + ai * h for vi, ai in zip(tgt.v, tgt.a, strict=True)]
                a = list(tgt.a)
            if self.params.output == "proportional":
                step = self._proportional_step(q, v)
            else:
                step = self.trajectory.step(q, v, a)
        if not step.ok:
            self.trajectory_errors += 1
        self.last_step = step
        return step

    def _proportional_step(self, q: list[float], v_ff: list[float]) -> TrajectoryStep:
        """The seed paper's output: joint speed proportional to the angle delta (PD).

        ``v_ff`` (zero without feed-forward) is added to the speed: the delta
        then only has to correct the error, not drive the motion.
        """
        p = self.params
        q_cmd = self.trajectory.state[0]
        delta = [t - qc for t, qc in zip(q, q_cmd, strict=True)]
        previous = self._delta
        self._delta = delta
        v = [vf + p.proportional_gain * d for vf, d in zip(v_ff, delta, strict=True)]
        if previous is not None and p.proportional_kd > 0.0:
            k = p.proportional_kd / self.trajectory.dt
            v = [vi + k * (d - d0) for vi, d, d0 in zip(v, delta, previous, strict=True)]
        return self.trajectory.step_velocity(v)

    def track(self, q: FloatArray, v: FloatArray | None = None) -> TrajectoryStep:
        """One step towards a joint target (the master, joined on return to bypass).

        With ``v`` (the master's joint velocity) the output arrives on a moving
        master moving with it, so the hand-over to passthrough has no step.
        """
        step = self.trajectory.step(list(q), None if v is None else list(v))
        if not step.ok:
            self.trajectory_errors += 1
        self.last_step = step
        return step

    def reset_output(self, q: FloatArray, v: FloatArray) -> None:
        self._delta = None
        self.trajectory.reset(list(q), list(v))

    # ------------------------------------------------------------------ status
    def snapshot(self, now: float) -> dict[str, Any]:
        rms = self.scorer.rms()
        stats = self.predictor.stats
        ik = self.last_ik
        return {
            "name": self.predictor.name,
            "ready": self.predictor.ready,
            "lookahead_s": self.predictor.lookahead_s,
            "residual_rms": [None if math.isnan(x) else round(x, 5) for x in rms],
            "residual_count": list(self.scorer.count()),
            "accepted": stats.accepted,
            "rejected_outlier": stats.rejected_outlier,
            "rejected_out_of_order": stats.rejected_out_of_order,
            "rejected": stats.rejected,
            "nav_dropped": self.nav_dropped,
            "blend": round(self.blend.value(now), 4),
            "resumed": self.resumed,
            "gliding": self._glide is not None,
            "outcome": {
                "gain": rounded(self.outcome.value(now)),
                "target": rounded(self.outcome.target),
                "observations": self.outcome.observations,
            },
            "engaged": self.engaged,
            "ik": {
                "iterations_median": _median(self.ik_iterations),
                "iterations_max": max(self.ik_iterations, default=0),
                "saturated": self.ik_saturated,
                "not_converged": self.ik_not_converged,
                "last_position_error_m": None if ik is None else round(ik.position_error_m, 6),
            },
            "trajectory_errors": self.trajectory_errors,
        }


def _median(xs: collections.deque[int]) -> float:
    if not xs:
        return 0.0
    s = sorted(xs)
    return float(s[len(s) // 2])


__all__ = ["Blend", "Controller", "IkTarget"]
