"""Parameters of the motion pipeline: predictor, compensation, inverse kinematics.

Plain frozen values, checked at the door like the rest of the configuration;
the code that uses them lives in :mod:`orion_daemon.motion`. Nothing here
imports numerical libraries, so loading a configuration stays cheap.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Literal

from orion_daemon.config.schema import Invalid, check_positive
from orion_daemon.config.tunables import check_section


def _check_nonneg(key: str, value: float, unit: str) -> None:
    if not value >= 0:
        raise Invalid(key, value, f"a value >= 0 {unit}")


class _Prediction:
    """What both predictors' parameters share: the fix rules and the lookahead.

    A base without fields of its own (the dataclasses below declare them, with
    their own defaults), so the rules are written once for both.
    """

    __slots__ = ()
    latency_s: float
    horizon_s: float
    max_gap_s: float
    max_extrapolation_s: float
    min_fixes: int

    def _check_fixes(self) -> None:
        check_positive("max_gap_s", self.max_gap_s, "a gap > 0 s")
        check_positive("max_extrapolation_s", self.max_extrapolation_s, "a time > 0 s")
        if self.min_fixes < 1:
            raise Invalid("min_fixes", self.min_fixes, "an integer >= 1")

    @property
    def lookahead_s(self) -> float:
        return self.latency_s + self.horizon_s


@dataclass(frozen=True, slots=True)
class PaperParams(_Prediction):
    """Parameters of equation 1 of the seed paper.

    ``mu``/``lam`` defaults are the single best pair of a grid search over the
    paper's scenarios (20 cm radius, 5/10/20 cm/s, 5 Hz, 3 mm noise, 1 s horizon);
    the paper too used one "previously optimized" pair for all trials.
    """

    mu: float = 0.6
    lam: float = 0.25
    horizon_s: float = 1.0
    latency_s: float = 0.05
    #: EMA coefficient of the acceleration filter; 2/(5+1) is "IIR of window 5".
    accel_alpha: float = 2.0 / 6.0
    #: Our addition: restart an axis' differences after a gap this long.
    max_gap_s: float = 2.0
    #: Our addition: never extrapolate further than this past an axis' last fix.
    max_extrapolation_s: float = 3.0
    min_fixes: int = 3

    def check(self) -> None:
        check_section("predictor.paper", self)
        _check_nonneg("latency_s", self.latency_s, "s")
        if not 0.0 < self.accel_alpha <= 1.0:
            raise Invalid("accel_alpha", self.accel_alpha, "a value in (0, 1]")
        self._check_fixes()


@dataclass(frozen=True, slots=True)
class KalmanParams(_Prediction):
    """Parameters of :class:`KalmanPredictor`; every field has a tuned default.

    Units are per axis kind: translational fields in m, rotational in rad.
    Which fields matter depends on ``model`` (see :class:`KalmanPredictor`).
    """

    model: Literal["harmonic", "ca"] = "harmonic"
    #: Measurement noise σ: position fix, attitude fix, DVL velocity.
    sigma_position_m: float = 0.003
    sigma_angle_rad: float = 0.003
    sigma_velocity_mps: float = 0.01
    #: harmonic: white-acceleration spectral density, m²/s³ and rad²/s³.
    q_accel_translation: float = 3e-4
    q_accel_rotation: float = 3e-4
    #: harmonic: random-walk density of the centre of motion, m²/s and rad²/s.
    q_centre_translation: float = 3e-5
    q_centre_rotation: float = 3e-5
    #: harmonic: random-walk density of ω², (rad/s)⁴/s.
    q_omega2: float = 1e-3
    #: harmonic: highest oscillation frequency believed, rad/s.
    max_omega_radps: float = 2.0
    #: harmonic: frequency assumed when an axis first starts, rad/s.
    init_omega_radps: float = 1.0
    #: ca: white-jerk spectral density, m²/s⁵ and rad²/s⁵.
    q_translation: float = 0.01
    q_rotation: float = 0.01
    #: ca: time constant with which the extrapolated acceleration decays, s.
    accel_decay_s: float = 0.6
    #: Process-noise adaptation (NIS matching): per position fix, the log of each
    #: axis' process-noise scale moves by ``adapt_alpha``·(NIS − 1), the NIS clipped
    #: at ``adapt_clip`` (an outlier barely moves it), the scale kept within
    #: [``adapt_floor``, ``adapt_limit``] of the configured noise. A consistent
    #: filter's NIS averages 1: larger means the motion is rougher than the
    #: model assumes (it lags), smaller that it is smoother. 0 disables.
    adapt_alpha: float = 0.1
    adapt_floor: float = 0.3
    adapt_limit: float = 1000.0
    adapt_clip: float = 9.0
    #: Innovation gate: reject when y²/S exceeds this chi-square value (1 dof).
    gate_chi2: float = 25.0
    #: Robust update: an innovation beyond ``huber_k`` σ (of S) is believed
    #: with its variance scaled by ``|ν|/huber_k`` (Huber weight) instead of
    #: in full; only past the gate is a fix refused. 0 disables.
    huber_k: float = 3.0
    #: Measurement-noise adaptation (covariance matching): EMA coefficient per
    #: fix of each axis' estimate of its fix variance, from the differences of
    #: consecutive innovations clipped at ``noise_clip_chi2``·S so that
    #: outliers barely move it. The configured σ is the starting value and the
    #: floor; the estimate stays below σ·``noise_range``. 0 disables.
    noise_alpha: float = 0.05
    noise_clip_chi2: float = 9.0
    noise_range: float = 30.0
    #: harmonic: the most a vehicle accelerates, m/s² and rad/s²: bounds the
    #: centre's distance from the position (``|w·(c − p)|``), so a filter thrown
    #: off by a bad start cannot predict swings of metres.
    max_accel_translation: float = 1.0
    max_accel_rotation: float = 1.0
    #: After this many consecutive gated fixes on an axis, the axis starts over at the fix.
    max_consecutive_outliers: int = 5
    #: Restart an axis whose previous fix is older than this (a lost fix or two
    #: at 1 Hz is not a gap: the covariance grows with the interval anyway).
    max_gap_s: float = 5.0
    #: Never extrapolate further than this past an axis' last fix.
    max_extrapolation_s: float = 5.0
    #: Prior σ when an axis (re)starts, per axis unit: velocity, acceleration
    #: (ca), centre of motion (harmonic) and ω² ((rad/s)², harmonic).
    init_sigma_velocity: float = 0.3
    init_sigma_accel: float = 0.3
    init_sigma_centre: float = 0.3
    init_sigma_omega2: float = 1.0
    min_fixes: int = 3
    #: Nav-receive to command-effect latency and the prediction horizon, s.
    latency_s: float = 0.05
    horizon_s: float = 1.0

    def check(self) -> None:
        check_section("predictor.kalman", self)
        if self.model not in ("harmonic", "ca"):
            raise Invalid("model", self.model, "one of 'harmonic', 'ca'")
        check_positive("sigma_position_m", self.sigma_position_m, "a σ > 0 m")
        check_positive("sigma_angle_rad", self.sigma_angle_rad, "a σ > 0 rad")
        check_positive("sigma_velocity_mps", self.sigma_velocity_mps, "a σ > 0 m/s")
        for key in (
            "q_accel_translation",
            "q_accel_rotation",
            "q_centre_translation",
            "q_centre_rotation",
            "q_omega2",
            "q_translation",
            "q_rotation",
        ):
            check_positive(key, getattr(self, key), "a spectral density > 0")
        check_positive("max_omega_radps", self.max_omega_radps, "a frequency > 0 rad/s")
        if not 0.0 <= self.init_omega_radps <= self.max_omega_radps:
            raise Invalid(
                "init_omega_radps", self.init_omega_radps, "a frequency in [0, max_omega_radps]"
            )
        check_positive("accel_decay_s", self.accel_decay_s, "a time constant > 0 s")
        if not 0.0 <= self.adapt_alpha <= 1.0:
            raise Invalid("adapt_alpha", self.adapt_alpha, "a value in [0, 1]")
        if not self.adapt_limit >= 1.0:
            raise Invalid("adapt_limit", self.adapt_limit, "a factor >= 1")
        if not 0.0 < self.adapt_floor <= 1.0:
            raise Invalid("adapt_floor", self.adapt_floor, "a factor in (0, 1]")
        if not self.adapt_clip >= 1.0:
            raise Invalid("adapt_clip", self.adapt_clip, "a chi-square value >= 1")
        if not self.gate_chi2 >= 1.0:
            raise Invalid("gate_chi2", self.gate_chi2, "a chi-square threshold >= 1")
        if not 0.0 <= self.huber_k <= self.gate_chi2**0.5:
            raise Invalid("huber_k", self.huber_k, "a threshold in [0, sqrt(gate_chi2)] σ")
        if not 0.0 <= self.noise_alpha <= 1.0:
            raise Invalid("noise_alpha", self.noise_alpha, "a value in [0, 1]")
        if not self.noise_clip_chi2 >= 1.0:
            raise Invalid("noise_clip_chi2", self.noise_clip_chi2, "a chi-square value >= 1")
        if not self.noise_range >= 1.0:
            raise Invalid("noise_range", self.noise_range, "a factor >= 1")
        check_positive(
            "max_accel_translation", self.max_accel_translation, "an acceleration > 0 m/s²"
        )
        check_positive("max_accel_rotation", self.max_accel_rotation, "an acceleration > 0 rad/s²")
        if self.max_consecutive_outliers < 1:
            raise Invalid("max_consecutive_outliers", self.max_consecutive_outliers, "an int >= 1")
        for key in (
            "init_sigma_velocity",
            "init_sigma_accel",
            "init_sigma_centre",
            "init_sigma_omega2",
        ):
            check_positive(key, getattr(self, key), "a σ > 0")
        self._check_fixes()


@dataclass(frozen=True, slots=True)
class PredictorConfig:
    """Which predictor runs, and the parameters of both (one place for the lookahead)."""

    kind: Literal["paper", "kalman"] = "kalman"
    paper: PaperParams = field(default_factory=PaperParams)
    kalman: KalmanParams = field(default_factory=KalmanParams)

    def check(self) -> None:
        check_section("predictor", self)
        self.paper.check()
        self.kalman.check()

    @property
    def lookahead_s(self) -> float:
        return self.paper.lookahead_s if self.kind == "paper" else self.kalman.lookahead_s


@dataclass(frozen=True, slots=True)
class CompensationParams:
    """How compensation engages, fades and hands back to the master."""

    #: Fade time of the compensation when navigation is lost or comes back, s.
    fade_s: float = 1.0
    #: compensated -> bypass: joint error below which straight passthrough resumes, rad.
    return_tolerance_rad: float = 0.002
    #: Map the predicted vehicle velocity/acceleration through the Jacobian.
    feedforward: bool = True
    #: Damping of the Jacobian pseudo-inverse used for feed-forward.
    feedforward_damping: float = 1e-3
    #: Navigation back within this time of its loss: the compensation returns
    #: to the world reference it held before (gliding there, see
    #: ``resume_speed_*``) instead of latching a new one where the vehicle has
    #: drifted to. Longer gaps, or 0, latch anew (zero offset).
    resume_s: float = 30.0
    #: Speed of that glide back: the slower of the two sets its duration
    #: (never shorter than ``fade_s``), m/s and rad/s.
    resume_speed_m_s: float = 0.05
    resume_speed_rad_s: float = 0.05
    #: Engaging holds the tool where it is at that instant: ``P_0`` is the
    #: vehicle's pose then (the seed paper's definition), estimated by the
    #: predictor and refined by the fixes that follow (a fixed-point smoother),
    #: and the latch glides there from the prediction it starts from, so there
    #: is no step (the glide and speeds of a resume). False: ``P_0`` is the
    #: prediction at engage itself (zero offset), which holds the tool a
    #: lookahead's worth of vehicle motion, plus that young prediction's
    #: error, away from where it was, for as long as the latch stands.
    latch_at_now: bool = True
    #: Sliding window of the live predictor residual, s.
    residual_window_s: float = 10.0
    #: Per-axis trust in the prediction from its live residuals
    #: (:mod:`orion_daemon.motion.quality`): an axis' compensated motion is
    #: scaled by ``min(1, k* + se, trust_margin·k*)``, ``k*`` the least-squares
    #: gain of the predicted motion on the fixes over ``residual_window_s`` and
    #: ``se`` its standard error; below 2 it never does worse than no
    #: compensation over the window. 0 disables.
    trust_margin: float = 1.5
    #: Per world axis and for the orientation, how much of its compensation
    #: the arm turns into stillness, measured live from its feedback
    #: (:mod:`orion_daemon.motion.outcome`): a channel the arm cannot hold (a
    #: sea faster than its joints) is scaled down towards ``outcome_floor``,
    #: by the same break-even rule as ``trust_margin``. 0 disables.
    outcome_margin: float = 1.5
    #: Sliding window of that measurement, s.
    outcome_window_s: float = 20.0
    #: Least share of the compensation kept on a channel (so that what it
    #: achieves stays measurable), in (0, 1].
    outcome_floor: float = 0.1
    #: The outcome gains move by at most 1/outcome_fade_s per second.
    outcome_fade_s: float = 5.0
    #: A new navigation fix moves the prediction at once; the change is blended
    #: in over this time (quintic, continuous in position and velocity) so the
    #: arm target has no steps at the navigation rate. 0 disables.
    prediction_smoothing_s: float = 0.0
    #: Time-synchronise the joints of the output stage (all arrive together). A
    #: target that moves every tick is tracked far more closely unsynchronised:
    #: synchronised, the joint with the longest way slows all the others.
    synchronized_output: bool = True
    #: Output stage. ``"ruckig"``: jerk-limited tracking of the target position
    #: (with its feed-forward velocity and acceleration). ``"proportional"``: the
    #: seed paper's speed controller, each joint commanded at the speed
    #: ``gain·Δq + kd·dΔq/dt`` (Δq = target − command) through the jerk-limited
    #: velocity interface, which keeps every limit.
    output: Literal["ruckig", "proportional"] = "ruckig"
    #: Bound each IK solve to what the joints can travel in ``ik_rate_bound``
    #: compensation cycles at their velocity limits, around the previous
    #: solution (0: only the position limits). A target moving faster than the
    #: arm then saturates the whole arm consistently, position before
    #: orientation, instead of leaving slow joints behind.
    ik_rate_bound: float = 0.0
    #: proportional: speed per angle delta, 1/s.
    proportional_gain: float = 4.0
    #: proportional: derivative gain on the angle delta, s (0: a P speed controller).
    proportional_kd: float = 0.0
    #: The output stage extrapolates a target along its feed-forward for at most
    #: this many compensation periods past the target's stamp, then holds it
    #: (feed-forward zero). A fresh target is up to one predictor period old
    #: when made and is replaced one compensation period later: 2 covers that,
    #: while a frozen target (predictor restarting, compensation task late)
    #: never drives a joint open-loop.
    max_extrapolation_periods: float = 2.0
    #: COMP_SATURATED: the commanded tool pose misses the compensated target
    #: by more than this (position, m, or orientation, rad). A solve held back
    #: by the per-cycle rate bound by less is catching up, not saturated.
    saturation_tolerance_m: float = 0.005
    saturation_tolerance_rad: float = 0.0175

    def check(self) -> None:
        check_section("compensation", self)
        if not self.feedforward_damping >= 0.0:
            raise Invalid("feedforward_damping", self.feedforward_damping, "a value >= 0")
        check_positive("residual_window_s", self.residual_window_s, "a window > 0 s")
        if not self.resume_s >= 0.0:
            raise Invalid("resume_s", self.resume_s, "a time >= 0 s (0: off)")
        check_positive("resume_speed_m_s", self.resume_speed_m_s, "a speed > 0 m/s")
        check_positive("resume_speed_rad_s", self.resume_speed_rad_s, "a rate > 0 rad/s")
        if not 0.0 <= self.trust_margin < 2.0:
            raise Invalid("trust_margin", self.trust_margin, "a factor in [0, 2) (0: off)")
        if not 0.0 <= self.outcome_margin < 2.0:
            raise Invalid("outcome_margin", self.outcome_margin, "a factor in [0, 2) (0: off)")
        check_positive("outcome_window_s", self.outcome_window_s, "a window > 0 s")
        if not 0.0 < self.outcome_floor <= 1.0:
            raise Invalid("outcome_floor", self.outcome_floor, "a share in (0, 1]")
        check_positive("outcome_fade_s", self.outcome_fade_s, "a time > 0 s")
        if not self.prediction_smoothing_s >= 0.0:
            raise Invalid("prediction_smoothing_s", self.prediction_smoothing_s, "a time >= 0 s")
        if self.output not in ("ruckig", "proportional"):
            raise Invalid("output", self.output, "one of 'ruckig', 'proportional'")
        if not self.proportional_kd >= 0.0:
            raise Invalid("proportional_kd", self.proportional_kd, "a gain >= 0 s")
        check_positive("saturation_tolerance_m", self.saturation_tolerance_m, "a tolerance > 0 m")
        check_positive(
            "saturation_tolerance_rad", self.saturation_tolerance_rad, "a tolerance > 0 rad"
        )
        if not 0.0 <= self.max_extrapolation_periods <= 10.0:
            raise Invalid(
                "max_extrapolation_periods",
                self.max_extrapolation_periods,
                "a number of compensation periods in [0, 10]",
            )


@dataclass(frozen=True, slots=True)
class IkParams:
    """Tuning of the inverse kinematics; every field may be set in the config."""

    max_iterations: int = 30
    #: DLS damping λ of both task levels (m for position, rad for orientation).
    damping: float = 1e-3
    position_tolerance_m: float = 1e-4
    orientation_tolerance_rad: float = 1e-3
    #: Metres per radian when position and orientation error are reported as one
    #: number (``IkResult.error``); the solve itself puts position first (outside
    #: a rate-bound box, see ``bounded_orientation_weight``).
    orientation_weight: float = 0.1
    #: Metres per radian at which a *rate-bounded* solve (a per-call box, one
    #: cycle's joint travel) prices orientation against position, instead of the
    #: strict position priority (motion/kinematics.py). The box is a one-cycle
    #: limit, so the error it leaves is carried into the next cycle's seed: with
    #: position first the wrist is spent on position cycle after cycle and the
    #: orientation error piles up. 0 keeps strict priority in the box as well.
    #: 0.4 m/rad is the Orion 7P's wrist-centre-to-jaw-tip distance (0.403 m in the
    #: URDF): turning the wrist by θ to serve position moves the jaw tip by about
    #: 0.4·θ, so this weight prices the two uses of the same wrist motion alike.
    bounded_orientation_weight: float = 0.4
    #: Extra damping per squared residual (Levenberg-Marquardt style): keeps the
    #: steps towards an unreachable target from overshooting.
    residual_damping: float = 0.3
    #: Largest joint step of one iteration (the whole step is scaled, never one joint).
    max_step_rad: float = 0.3
    #: A step this small with the target not met means a stationary point: saturated.
    stall_step_rad: float = 1e-7
    #: When the iteration from the seed cannot meet the target, try the closed-form
    #: solutions of the spherical wrist (all elbow/wrist branches inside the
    #: limits, nearest the seed first) as seeds. Helps cold starts; it can pick a
    #: different branch than the seed's, far away in joint space.
    branch_search: bool = True
    #: Iterations from the seed before the branch search is tried.
    branch_search_after: int = 4

    def check(self) -> None:
        if self.max_iterations < 1:
            raise Invalid("max_iterations", self.max_iterations, "an iteration count >= 1")
        check_positive("damping", self.damping, "a damping factor > 0")
        check_positive("position_tolerance_m", self.position_tolerance_m, "a tolerance > 0 m")
        check_positive(
            "orientation_tolerance_rad", self.orientation_tolerance_rad, "a tolerance > 0 rad"
        )
        check_positive("orientation_weight", self.orientation_weight, "a weight > 0 m/rad")
        if not (
            math.isfinite(self.bounded_orientation_weight) and self.bounded_orientation_weight >= 0
        ):
            raise Invalid(
                "bounded_orientation_weight",
                self.bounded_orientation_weight,
                "a finite weight >= 0 m/rad",
            )
        if self.branch_search_after < 1:
            raise Invalid(
                "branch_search_after", self.branch_search_after, "an iteration count >= 1"
            )
        if not self.residual_damping >= 0.0:
            raise Invalid("residual_damping", self.residual_damping, "a value >= 0")
        check_positive("max_step_rad", self.max_step_rad, "a step limit > 0 rad")
        if not 0.0 < self.stall_step_rad < self.max_step_rad:
            raise Invalid(
                "stall_step_rad",
                self.stall_step_rad,
                f"a value > 0 and below max_step_rad ({self.max_step_rad})",
            )
