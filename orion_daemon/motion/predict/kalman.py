"""Per-axis Kalman filter on irregular timestamps, gated, with DVL fusion (the default
predictor; see :class:`KalmanPredictor`)."""

from __future__ import annotations

import math

import pinocchio as pin

from orion_daemon.config.motion import KalmanParams
from orion_daemon.core.records import ANGULAR_AXES, NavKind, NavSample
from orion_daemon.motion.predict.base import (
    _IS_ANGLE,
    N_AXES,
    Prediction,
    PredictorStats,
    _unwrap_near,
    _usable,
)
from orion_daemon.motion.predict.kalman_axes import (
    AxisFilter,
    CAAxis,
    FixedPoint,
    HarmonicAxis,
    correct,
    innovation,
)

#: Fixes an axis takes before its innovations estimate the fix noise (its
#: start-up transient is not noise).
NOISE_MATCH_AFTER = 4


class KalmanPredictor:
    """Per-axis Kalman filter on irregular timestamps, gated, with DVL fusion.

    Two motion models (``KalmanParams.model``), both per axis:

    * ``"harmonic"`` (default): the axis oscillates about a drifting centre
      ``c`` with an estimated squared frequency ``w = ω²`` (state
      ``p, v, c, w``; extended Kalman filter), driven by white acceleration.
      ``w → 0`` is constant-velocity motion, so a transit is handled too.
    * ``"ca"``: white-jerk constant acceleration (state ``p, v, a``), whose
      extrapolated acceleration decays with time constant ``accel_decay_s``:
      ``p(t+h) = p + v·h + a·τ²·(e^{-h/τ} − 1 + h/τ)``.

    Why harmonic by default: vehicle motion on station is motion about a point
    (the paper's sinusoids, periods of 6–25 s). Over a ~1 s horizon a
    polynomial model (CA) is wrong at every reversal whatever its tuning,
    since at 5 Hz with mm noise it cannot estimate the jerk that would tell it
    the acceleration is about to turn; decaying the acceleration helps it a
    little (τ ≈ 0.6 s beat pure CA by ~10 %) but a fixed polynomial can only
    fit one frequency, which is also why the paper's μ/λ had to be tuned. The
    harmonic model learns the frequency from the data. On the paper's
    scenarios (20 cm radius, 5/10/20 cm/s, 5 Hz, 3 mm noise, 1 s horizon) it
    predicts to 1.0/1.2/0.8 cm RMS, where the paper's predictor with μ/λ tuned
    for each scenario reaches 1.4/3.4/4.5 cm and the CA model 2.5/2.8/7.6 cm;
    :func:`evaluate` reproduces the comparison. Its prediction is also bounded
    by the present amplitude of motion, where CA's ``a·h²`` is not. Known
    limit: a strong second, faster component (e.g. 5 cm at 1.7 rad/s on top
    of the 20 cm circle) is not one oscillation; there it is no better than
    the others (~7 cm, paper ~6 cm) — what is unpredictable at 1 s stays so.

    Process noise scales with each sample's own interval, so irregular rates
    and missed fixes need nothing special. Its scale is also adapted per axis
    so that the normalised innovation squared averages 1 (``adapt_alpha``:
    the scale's log integrates NIS − 1): the configured noise is only where
    it starts. Rough, several-period motion the model does not capture
    raises it until the filter keeps up; smooth motion lowers it. Why an
    integrator: a scale proportional to the NIS mean (the previous design)
    settles where the inflation has brought the NIS down, short of what the
    motion needs; on two seeded cases of ``tools/bench_robustness.py --quick``
    (4.6-9.5 s periods, ±3° roll) the tool's RMS deviation went from 12.1 and
    10.5 cm (uncompensated 13.4 and 11.5) to 6.6 and 5.1 cm; on the public
    scenarios the change is within ±0.06 cm per axis except 20/20/0 cm at
    10 cm/s (x 8.36 to 8.62 cm), where the arm's speed limits it. Pose fixes measure ``p``; DVL
    samples measure ``v`` of the translational axes after rotation from the
    vehicle frame into the world with the attitude estimate at the sample's
    time (isotropic DVL noise stays isotropic under rotation, so the per-axis
    updates are exact; a DVL sample must carry all three axes, a partial one
    is ignored and counted; a never-fixed attitude axis counts as 0).

    Robustness: the normalised innovation ``y²/S`` of every measured axis is
    gated against ``gate_chi2``; if any axis fails, the whole sample is refused
    (a corrupt frame is rarely corrupt in one field only). After
    ``max_consecutive_outliers`` refusals in a row an axis starts over at the
    next fix, at rest (a real jump, e.g. a navigation re-lock, must not lock
    the filter out forever; and fixes that agree with each other but not with
    the filter say its motion is wrong, so it is not kept). A sample older
    than an axis' filter time is refused as out of order. An axis whose last
    fix is older than ``max_gap_s`` restarts from the new fix at rest (and
    needs ``min_fixes`` again before :attr:`ready`). Angles are filtered
    unwrapped: each attitude fix is unwrapped against the prediction, so yaw
    crossing ±π is a small innovation.
    """

    name = "kalman"

    def __init__(self, params: KalmanParams | None = None) -> None:
        self.params = params if params is not None else KalmanParams()
        self.params.check()
        self._stats = PredictorStats()
        p = self.params
        self._var_z = tuple(
            (p.sigma_angle_rad if _IS_ANGLE[i] else p.sigma_position_m) ** 2 for i in range(N_AXES)
        )
        # Live estimate of each axis' fix variance (a property of the sensor:
        # kept across axis restarts, not across reset()).
        self._var_live = list(self._var_z)
        self._var_bounds = tuple((v, v * p.noise_range**2) for v in self._var_z)
        self._last_y = [math.nan] * N_AXES  # previous innovation per axis (noise matching)
        self._var_dvl = p.sigma_velocity_mps**2
        self._prior = tuple(self._make_prior(i) for i in range(N_AXES))
        self._harmonic = p.model == "harmonic"
        self._axes = self._make_axes()
        self._held_t: float | None = None
        self._held: list[FixedPoint | None] = [None] * N_AXES

    def _make_prior(self, i: int) -> tuple[float, ...]:
        p = self.params
        base = (self._var_z[i], p.init_sigma_velocity**2)
        if p.model == "ca":
            return (*base, p.init_sigma_accel**2)
        return (*base, p.init_sigma_centre**2, p.init_sigma_omega2**2)

    def _make_axes(self) -> list[AxisFilter]:
        p = self.params
        axes: list[AxisFilter] = []
        for i in range(N_AXES):
            angle = _IS_ANGLE[i]
            if p.model == "ca":
                q = p.q_rotation if angle else p.q_translation
                axes.append(CAAxis(q, p.accel_decay_s))
            else:
                qa = p.q_accel_rotation if angle else p.q_accel_translation
                qc = p.q_centre_rotation if angle else p.q_centre_translation
                a_max = p.max_accel_rotation if angle else p.max_accel_translation
                axes.append(
                    HarmonicAxis(
                        qa, qc, p.q_omega2, p.max_omega_radps**2, p.init_omega_radps**2, a_max
                    )
                )
        return axes

    def reset(self) -> None:
        self._axes = self._make_axes()
        self._var_live = list(self._var_z)
        self._last_y = [math.nan] * N_AXES
        self.hold(None)

    def _match_noise(self, i: int, y: float, s: float, p00: float) -> float:
        """Covariance matching of axis ``i``'s fix variance from consecutive innovations.

        For white innovations ``E[(y_k − y_{k−1})²]/2 = E[y²] = P⁻ + R``. The
        difference is used rather than ``y²`` itself because model error (motion
        the filter does not capture) shows as slowly varying, correlated
        innovations that cancel in the difference, while fix noise does not:
        with ``y²`` a lagging filter reads its own lag as noise, believes the
        fixes less and lags more (20 mm fixes, 10 cm circle at 5 cm/s, 5 Hz,
        0.15 s ahead: ``y²`` 4.0 cm RMS, differences 1.5 cm, none 8.2 cm;
        ``evaluate()``). Clipped at ``noise_clip_chi2``·S so an outlier barely
        moves the estimate.
        """
        p = self.params
        var = self._var_live[i]
        prev = self._last_y[i]
        self._last_y[i] = y
        if math.isnan(prev) or self._axes[i].n < NOISE_MATCH_AFTER:
            # Not converged yet: the state's own uncertainty dominates the
            # innovation, which then says little about the fixes.
            return var
        d2 = min(0.5 * (y - prev) ** 2, p.noise_clip_chi2 * s)
        lo, hi = self._var_bounds[i]
        var = min(max(var + p.noise_alpha * (max(d2 - p00, 0.0) - var), lo), hi)
        self._var_live[i] = var
        return var

    @property
    def stats(self) -> PredictorStats:
        return self._stats

    @property
    def ready(self) -> bool:
        need = self.params.min_fixes
        return all(ax.n >= need for ax in self._axes)

    @property
    def lookahead_s(self) -> float:
        return self.params.lookahead_s

    def age(self, t: float) -> float:
        return t - min(ax.t for ax in self._axes)

    def hold(self, t: float | None) -> None:
        """Refine the estimate of the pose at instant ``t`` with every fix from now on
        (:class:`~.kalman_axes.FixedPoint` per axis); None: stop."""
        self._held_t = t
        self._held = [
            FixedPoint(ax, t) if t is not None and ax.n > 0 else None for ax in self._axes
        ]

    def held(self) -> tuple[float, ...] | None:
        """The best estimate of the pose at the held instant; None when nothing is held.

        An axis that had no fix at the hold, or has restarted since, answers
        with its estimate from then (or the prediction, if it never had one).
        """
        t = self._held_t
        if t is None:
            return None
        if all(fp is not None for fp in self._held):  # every compensation tick of a glide
            return tuple(fp.x[0] for fp in self._held if fp is not None)
        fallback = self.predict(t).pose
        return tuple(fallback[i] if fp is None else fp.x[0] for i, fp in enumerate(self._held))

    # ----------------------------------------------------------------- update

    def update(self, sample: NavSample) -> bool:
        if not _usable(sample, self._stats):
            return False
        if sample.kind is NavKind.VELOCITY:
            return self._update_velocity(sample)
        return self._update_pose(sample)

    def _update_pose(self, sample: NavSample) -> bool:
        st = self._stats
        p = self.params
        t = sample.t
        axes = self._axes
        if any(t < axes[i].t for i in sample.axes):
            st.rejected_out_of_order += 1
            return False
        # First pass: propagate and gate every axis; nothing is stored until all pass.
        Plan = tuple[int, float, list[float], list[list[float]], float, float, bool]
        plans: list[Plan] = []
        outlier = False
        for i, z in zip(sample.axes, sample.values, strict=True):
            ax = axes[i]
            if ax.n == 0 or t - ax.t > p.max_gap_s:
                plans.append((i, z, [], [], 0.0, 0.0, False))
                continue
            x, P = ax.propagated(t - ax.t)
            if _IS_ANGLE[i]:
                z = _unwrap_near(z, x[0])
            var = self._var_live[i]
            y, s = innovation(x, P, 0, z, var)
            nis = y * y / s
            gated = nis > p.gate_chi2
            if p.noise_alpha > 0.0:
                var = self._match_noise(i, y, s, P[0][0])
            if p.adapt_alpha > 0.0:
                ax.adapt(min(nis, p.adapt_clip), p.adapt_alpha, p.adapt_floor, p.adapt_limit)
            if not gated and p.huber_k > 0.0 and nis > p.huber_k * p.huber_k:
                # Huber: believe a large innovation less, in proportion to its size
                s = P[0][0] + var * math.sqrt(nis) / p.huber_k
            if gated and ax.rejects < p.max_consecutive_outliers:
                outlier = True
            plans.append((i, z, x, P, y, s, gated))
        if outlier:
            for i, _, _, _, _, _, gated in plans:
                if gated:
                    axes[i].rejects += 1
            st.rejected_outlier += 1
            return False
        for i, z, x, P, y, s, gated in plans:
            ax = axes[i]
            if not x:
                if ax.n > 0:
                    st.reinitialised += 1
                    if _IS_ANGLE[i]:
                        z = _unwrap_near(z, ax.x[0])
                ax.start(t, z, (self._var_live[i], *self._prior[i][1:]))
                self._last_y[i] = math.nan
                self._freeze_held(i)
                continue
            if gated:
                # A run of refusals long enough to be believed: the fixes agree
                # with each other and not with the filter. Either the position
                # jumped (a re-lock) or the filter has gone wrong (a bad start);
                # its motion is not to be trusted in either case: start over
                # at the fix (and count as not ready until min_fixes again).
                st.reinitialised += 1
                ax.start(t, z, (self._var_live[i], *self._prior[i][1:]))
                self._last_y[i] = math.nan
                self._freeze_held(i)
                continue
            else:
                fp = self._held[i]
                if fp is not None:
                    fp.measured(ax, t, P, 0, y, s)
                x, P = correct(x, P, 0, y, s)
                ax.commit(t, x, P, fix=True)
            if isinstance(ax, HarmonicAxis):
                ax.clamp()
            if fp is not None:
                fp.committed(ax)
        st.accepted += 1
        return True

    def _freeze_held(self, i: int) -> None:
        fp = self._held[i]
        if fp is not None:
            fp.frozen = True

    def _update_velocity(self, sample: NavSample) -> bool:
        st = self._stats
        p = self.params
        t = sample.t
        if len(sample.axes) != 3:
            st.ignored += 1
            return False
        axes = self._axes
        if any(t < axes[i].t for i in range(3)):
            st.rejected_out_of_order += 1
            return False
        body = [0.0, 0.0, 0.0]
        for i, value in zip(sample.axes, sample.values, strict=True):
            body[i] = value
        rpy = [
            axes[i].extrapolate(t - axes[i].t)[0] if axes[i].n > 0 else 0.0 for i in ANGULAR_AXES
        ]
        rot = pin.rpy.rpyToMatrix(rpy[0], rpy[1], rpy[2]).tolist()
        world = [r[0] * body[0] + r[1] * body[1] + r[2] * body[2] for r in rot]
        plans: list[tuple[int, AxisFilter, list[float], list[list[float]], float, float]] = []
        for i in range(3):
            ax = axes[i]
            if ax.n == 0 or t - ax.t > p.max_gap_s:
                continue  # a velocity alone cannot start or restart an axis' position
            x, P = ax.propagated(t - ax.t)
            y, s = innovation(x, P, 1, world[i], self._var_dvl)
            if y * y > p.gate_chi2 * s:
                st.rejected_outlier += 1
                return False
            plans.append((i, ax, x, P, y, s))
        if not plans:
            st.ignored += 1
            return False
        for i, ax, x, P, y, s in plans:
            fp = self._held[i]
            if fp is not None:
                fp.measured(ax, t, P, 1, y, s)
            x, P = correct(x, P, 1, y, s)
            ax.commit(t, x, P, fix=False)  # readiness counts position fixes only
            if isinstance(ax, HarmonicAxis):
                ax.clamp()
            if fp is not None:
                fp.committed(ax)
        st.accepted += 1
        return True

    # ----------------------------------------------------------------- predict

    def predict(self, t: float) -> Prediction:
        cap = self.params.max_extrapolation_s
        if not self._harmonic:
            # an axis never fixed has t = -inf and zero state: h = cap predicts 0
            states = [ax.extrapolate(min(max(t - ax.t, -cap), cap)) for ax in self._axes]
            pose, vel, acc = zip(*states, strict=True)
            return Prediction(t, pose, vel, acc)
        # HarmonicAxis.extrapolate inlined: this runs on every control tick
        cos, sin, cosh, sinh, sqrt = math.cos, math.sin, math.cosh, math.sinh, math.sqrt
        pose_l = []
        vel_l = []
        acc_l = []
        for ax in self._axes:
            h = t - ax.t
            if h > cap:
                h = cap
            elif h < -cap:
                h = -cap
            p, v, c, w = ax.x
            d = p - c
            x = w * h * h
            if -1e-2 < x < 1e-2:
                cs = 1.0 - x / 2.0 + x * x / 24.0
                S = h * (1.0 - x / 6.0 + x * x / 120.0)
            elif x > 0.0:
                r = sqrt(w)
                cs = cos(r * h)
                S = sin(r * h) / r
            else:
                r = sqrt(-w)
                cs = cosh(r * h)
                S = sinh(r * h) / r
            dh = d * cs + v * S
            pose_l.append(c + dh)
            vel_l.append(v * cs - d * w * S)
            acc_l.append(-w * dh)
        return Prediction(t, tuple(pose_l), tuple(vel_l), tuple(acc_l))
