"""Vehicle-motion predictors: known trajectories, noise, gaps, outliers, wrap, DVL, scoring."""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np
import pytest

from orion_daemon.config.motion import KalmanParams, PaperParams, PredictorConfig
from orion_daemon.config.schema import Invalid, load_dataclass
from orion_daemon.core.errors import ConfigError
from orion_daemon.core.records import NavKind, NavSample
from orion_daemon.motion.predict import Prediction, Predictor, make_predictor, wrap_angle
from orion_daemon.motion.predict.kalman import KalmanPredictor
from orion_daemon.motion.predict.kalman_axes import (
    AxisFilter,
    CAAxis,
    FixedPoint,
    HarmonicAxis,
    correct,
    innovation,
)
from orion_daemon.motion.predict.paper import PaperPredictor
from orion_daemon.motion.predict.scorer import ResidualScorer
from tools.predictor_eval import Ramp, Sinusoid, best_paper_params, circle, evaluate

ALL = (0, 1, 2, 3, 4, 5)


def pose_fix(t: float, values: tuple[float, ...], axes: tuple[int, ...] = ALL) -> NavSample:
    return NavSample(t, NavKind.POSE, axes, values)


def kalman(**kw: object) -> KalmanPredictor:
    return KalmanPredictor(KalmanParams(**kw))  # type: ignore[arg-type]


def feed(pred: Predictor, traj: Ramp | Sinusoid, t0: float, t1: float, rate: float = 5.0) -> None:
    for k in range(round((t1 - t0) * rate)):
        t = t0 + k / rate
        assert pred.update(pose_fix(t, traj.pose(t)))


def paper_taylor() -> PaperPredictor:
    return PaperPredictor(PaperParams(mu=1.0, lam=0.5))


def kalman_ca() -> KalmanPredictor:
    return kalman(model="ca")


PREDICTORS = [
    pytest.param(paper_taylor, id="paper"),
    pytest.param(kalman, id="kalman-harmonic"),
    pytest.param(kalman_ca, id="kalman-ca"),
]

# --------------------------------------------------------------------------- known trajectories


@pytest.mark.parametrize("factory", PREDICTORS)
def test_constant_velocity_is_exact_after_warmup(factory: Callable[[], Predictor]) -> None:
    ramp = Ramp((0.1, -0.2, 3.0, 0.01, -0.02, 0.5), (0.05, -0.03, 0.01, 0.01, 0.0, 0.02))
    err = evaluate(factory(), ramp, 5.0, 1.0, 0.0, seed=0, duration_s=40.0, warmup_s=30.0, axes=ALL)
    assert err < 1e-6


@pytest.mark.parametrize(
    ("factory", "bound"),
    [(paper_taylor, 0.12), (kalman, 0.01), (kalman_ca, 0.09)],
    ids=["paper", "kalman-harmonic", "kalman-ca"],
)
def test_noise_free_sinusoid_error_is_bounded(
    factory: Callable[[], Predictor], bound: float
) -> None:
    err = evaluate(factory(), circle(0.2, 0.2), 5.0, 1.0, 0.0, seed=0, axes=(0, 1))
    assert err < bound


@pytest.mark.parametrize(("speed", "ratio"), [(0.05, 0.95), (0.2, 0.3)])
def test_kalman_beats_best_paper_on_noisy_sinusoids(speed: float, ratio: float) -> None:
    """Against the paper's μ/λ tuned for each scenario (measured: 0.73 and 0.17)."""
    traj = circle(0.2, speed)
    _, (paper_err,) = best_paper_params(
        [traj],
        5.0,
        1.0,
        0.003,
        seed=3,
        mus=(0.4, 0.6, 0.8, 1.0),
        lams=(-0.3, -0.1, 0.1, 0.3, 0.5),
        axes=(0, 1),
    )
    kalman_err = evaluate(kalman(), traj, 5.0, 1.0, 0.003, seed=3, axes=(0, 1))
    assert kalman_err < ratio * paper_err, (kalman_err, paper_err)


def test_paper_equation_by_hand() -> None:
    p = PaperPredictor(PaperParams(mu=0.6, lam=0.25, accel_alpha=1.0 / 3.0))
    for t, x in ((0.0, 0.0), (0.2, 0.02), (0.4, 0.06)):
        assert p.update(pose_fix(t, (x,), axes=(0,)))
    # V = (0.06-0.02)/0.2 = 0.2, A = (0.2-0.1)/0.2 = 0.5; Δt = 1 s from the last fix
    assert p.predict(1.4).pose[0] == pytest.approx(0.06 + 0.6 * 0.2 * 1.0 + 0.25 * 0.5 * 1.0)
    assert p.update(pose_fix(0.6, (0.12,), axes=(0,)))
    # V = 0.3, A_raw = 0.5: EMA stays 0.5; then A_raw = (0.2-0.3)/0.2 = -0.5 -> 0.5 + (-1)/3
    assert p.update(pose_fix(0.8, (0.16,), axes=(0,)))
    a = 0.5 + (-0.5 - 0.5) / 3.0
    pred = p.predict(1.3)
    assert pred.pose[0] == pytest.approx(0.16 + 0.6 * 0.2 * 0.5 + 0.25 * a * 0.25)
    assert pred.velocity[0] == pytest.approx(0.6 * 0.2 + 2 * 0.25 * a * 0.5)


# --------------------------------------------------------------------------- robustness


def test_missing_fixes_keep_error_bounded() -> None:
    traj = circle(0.2, 0.1)
    full = evaluate(kalman(), traj, 5.0, 1.0, 0.003, seed=4, duration_s=40.0)
    dropped = evaluate(kalman(), traj, 5.0, 1.0, 0.003, seed=4, duration_s=40.0, drop_fraction=0.4)
    assert dropped < 0.02
    assert dropped < 2.0 * full


def test_long_gap_reinitialises_and_waits_for_fixes() -> None:
    k = kalman(max_gap_s=1.0, min_fixes=3)
    ramp = Ramp((0.0,) * 6, (0.1, 0.0, 0.0, 0.0, 0.0, 0.0))
    feed(k, ramp, 0.0, 4.0)
    assert k.ready
    assert k.age(4.0) == pytest.approx(0.2)
    assert k.update(pose_fix(10.0, ramp.pose(10.0)))
    assert k.stats.reinitialised == 6
    assert not k.ready
    assert k.predict(10.0).pose[0] == pytest.approx(1.0)
    assert k.predict(10.0).velocity[0] == 0.0  # restarted at rest
    feed(k, ramp, 10.2, 10.6)
    assert k.ready


def test_kalman_rejects_spike_and_prediction_is_undisturbed() -> None:
    rng = np.random.default_rng(5)
    traj = circle(0.2, 0.1)
    clean, spiked = kalman(), kalman()
    for k in range(150):
        t = k / 5.0
        truth = traj.pose(t)
        values = tuple(
            float(v + 0.003 * n) for v, n in zip(truth, rng.standard_normal(6), strict=True)
        )
        assert clean.update(pose_fix(t, values))
        if k == 100:
            bad = (values[0] + 5.0, *values[1:])
            assert not spiked.update(pose_fix(t, bad))
            continue
        assert spiked.update(pose_fix(t, values))
    assert spiked.stats.rejected_outlier == 1
    assert spiked.stats.accepted == 149
    a, b = clean.predict(31.0).pose, spiked.predict(31.0).pose
    assert max(abs(x - y) for x, y in zip(a, b, strict=True)) < 0.002


class TwoTone:
    """The paper's circle plus a faster, smaller oscillation the harmonic model cannot fit."""

    def __init__(self) -> None:
        self.slow = circle(0.2, 0.1)
        self.fast = Sinusoid((0.05, 0.05, 0.0, 0.0, 0.0, 0.0), 1.7, (0.3, 1.9, 0, 0, 0, 0))

    def pose(self, t: float) -> tuple[float, ...]:
        return tuple(a + b for a, b in zip(self.slow.pose(t), self.fast.pose(t), strict=True))

    def velocity(self, t: float) -> tuple[float, ...]:
        v = zip(self.slow.velocity(t), self.fast.velocity(t), strict=True)
        return tuple(a + b for a, b in v)


def test_unmodelled_motion_inflates_noise_instead_of_gating() -> None:
    adaptive, fixed = kalman(), kalman(adapt_alpha=0.0, q_accel_translation=1e-4)
    err = evaluate(adaptive, TwoTone(), 5.0, 1.0, 0.003, seed=8, axes=(0, 1))
    fixed_err = evaluate(fixed, TwoTone(), 5.0, 1.0, 0.003, seed=8, axes=(0, 1))
    assert adaptive.stats.rejected_outlier == 0
    assert fixed.stats.rejected_outlier > 10  # the failure the adaptation prevents
    assert err < 0.1
    assert err < fixed_err


def test_process_noise_scale_settles_where_the_innovations_match_the_model() -> None:
    """From the shipped (smooth-sea) process noise: rough motion raises the scale
    until the NIS averages about 1, a clean circle does not; and the raised
    filter predicts the rough motion better than one held at the configured noise."""
    shipped = {"q_accel_translation": 1e-5, "q_omega2": 1e-4}
    rough, held = kalman(**shipped), kalman(**shipped, adapt_alpha=0.0)
    err = evaluate(rough, TwoTone(), 5.0, 0.2, 0.003, seed=8, axes=(0, 1))
    held_err = evaluate(held, TwoTone(), 5.0, 0.2, 0.003, seed=8, axes=(0, 1))
    scales = [rough._axes[i].qscale for i in (0, 1)]
    assert min(scales) > 10.0, scales
    assert err < 0.7 * held_err, (err, held_err)
    smooth = kalman(**shipped)
    evaluate(smooth, circle(0.2, 0.05), 5.0, 0.2, 0.003, seed=8, axes=(0, 1))
    scales = [smooth._axes[i].qscale for i in (0, 1)]
    assert max(scales) < 5.0, scales
    # The running NIS mean of the adapted axes is near 1 (consistent), both cases.
    for pred in (rough, smooth):
        nis = [pred._axes[i].nis for i in (0, 1)]
        assert all(0.3 < n < 3.0 for n in nis), nis


def test_paper_has_no_gate() -> None:
    p = PaperPredictor()
    ramp = Ramp((0.0,) * 6, (0.1, 0.0, 0.0, 0.0, 0.0, 0.0))
    feed(p, ramp, 0.0, 2.0)
    assert p.update(pose_fix(2.0, (5.0,), axes=(0,)))
    assert p.predict(2.0).pose[0] == 5.0
    assert p.stats.rejected_outlier == 0


def test_persistent_jump_is_believed_after_consecutive_outliers() -> None:
    k = kalman(max_consecutive_outliers=3)
    still = Ramp((0.0,) * 6, (0.0,) * 6)
    feed(k, still, 0.0, 4.0)
    results = [k.update(pose_fix(4.0 + 0.2 * j, (2.0,), axes=(0,))) for j in range(5)]
    assert results == [False, False, False, True, True]
    assert k.stats.rejected_outlier == 3
    assert k.predict(5.0).pose[0] == pytest.approx(2.0, abs=0.01)


@pytest.mark.parametrize("factory", PREDICTORS)
def test_out_of_order_fix_is_rejected_and_counted(factory: Callable[[], Predictor]) -> None:
    p = factory()
    ramp = Ramp((0.0,) * 6, (0.1, 0.0, 0.0, 0.0, 0.0, 0.0))
    feed(p, ramp, 0.0, 2.0)
    before = p.predict(3.0)
    assert not p.update(pose_fix(1.5, ramp.pose(1.5)))
    assert p.stats.rejected_out_of_order == 1
    assert p.predict(3.0) == before


@pytest.mark.parametrize("factory", PREDICTORS)
def test_non_finite_and_malformed_input_rejected(factory: Callable[[], Predictor]) -> None:
    p = factory()
    feed(p, Ramp((0.0,) * 6, (0.1,) * 6), 0.0, 2.0)
    before = p.predict(3.0)
    assert not p.update(pose_fix(2.0, (math.nan,), axes=(0,)))
    assert not p.update(pose_fix(math.inf, (0.1,), axes=(0,)))
    assert not p.update(NavSample(2.0, NavKind.VELOCITY, (0, 1, 2), (0.0, math.inf, 0.0)))
    assert p.stats.rejected_nonfinite == 3
    assert not p.update(pose_fix(2.0, (0.1, 0.2), axes=(0,)))
    assert not p.update(pose_fix(2.0, (0.1,), axes=(6,)))
    assert not p.update(pose_fix(2.0, (0.1, 0.1), axes=(1, 1)))
    assert p.stats.rejected_malformed == 3
    assert p.predict(3.0) == before


@pytest.mark.parametrize("factory", PREDICTORS)
def test_yaw_unwraps_across_pi(factory: Callable[[], Predictor]) -> None:
    p = factory()
    rate = 0.3  # rad/s, crossing +π at t ≈ 0.47 s and again at 21.4 s
    for k in range(150):
        t = k / 5.0
        assert p.update(pose_fix(t, (wrap_angle(3.0 + rate * t),), axes=(5,)))
        yaw = p.predict(t + 1.0)
        assert abs(wrap_angle(yaw.pose[5] - (3.0 + rate * (t + 1.0)))) < 0.05 or k < 10
        if k >= 10:
            assert yaw.velocity[5] == pytest.approx(rate, abs=0.02)
    # continuous: the unwrapped prediction kept growing past π instead of jumping 2π
    assert p.predict(29.8).pose[5] == pytest.approx(3.0 + rate * 29.8, abs=0.02)


def test_dvl_velocity_fusion_improves_estimate() -> None:
    # yawed vehicle, so that a wrong rotation of the DVL vector would hurt
    traj = Sinusoid(
        amplitude=(0.2, 0.2, 0.0, 0.0, 0.0, 0.0),
        omega=0.5,
        phase=(0.0, 0.5 * math.pi, 0.0, 0.0, 0.0, 0.0),
        offset=(0.0, 0.0, 0.0, 0.05, -0.1, 2.5),
    )
    args = (traj, 5.0, 1.0, 0.01)
    without = evaluate(kalman(sigma_position_m=0.01), *args, seed=6, duration_s=40.0, axes=(0, 1))
    dvl = kalman(sigma_position_m=0.01, sigma_velocity_mps=0.005)
    fused = evaluate(dvl, *args, seed=6, duration_s=40.0, axes=(0, 1), dvl_sigma_mps=0.005)
    assert dvl.stats.rejected == 0
    assert fused < 0.8 * without


def test_partial_dvl_and_paper_dvl_are_ignored() -> None:
    k, p = kalman(), PaperPredictor()
    for pred in (k, p):
        feed(pred, Ramp((0.0,) * 6, (0.0,) * 6), 0.0, 1.0)
        before = pred.predict(2.0)
        assert not pred.update(NavSample(1.0, NavKind.VELOCITY, (0, 1), (0.1, 0.1)))
        assert pred.stats.ignored == 1
        assert pred.predict(2.0) == before
    assert p.update(NavSample(1.0, NavKind.VELOCITY, (0, 1, 2), (0.1, 0.1, 0.0))) is False


# --------------------------------------------------------------------------- lifecycle and config


@pytest.mark.parametrize("factory", PREDICTORS)
def test_ready_reset_and_prediction_before_data(factory: Callable[[], Predictor]) -> None:
    p = factory()
    assert not p.ready
    first = p.predict(1.0)
    assert isinstance(first, Prediction)
    assert first.pose == (0.0,) * 6
    assert p.age(1.0) == math.inf
    feed(p, Ramp((0.0,) * 6, (0.1,) * 6), 0.0, 2.0)
    assert p.ready
    p.reset()
    assert not p.ready
    assert p.stats.accepted == 10  # counters survive a reset


def test_extrapolation_is_capped() -> None:
    k = kalman(max_extrapolation_s=2.0)
    feed(k, Ramp((0.0,) * 6, (0.1, 0.0, 0.0, 0.0, 0.0, 0.0)), 0.0, 2.0)
    assert k.predict(100.0).pose == pytest.approx(k.predict(1.8 + 2.0).pose, abs=1e-12)


@pytest.mark.parametrize("axis", [CAAxis(1e-3, 0.6), HarmonicAxis(1e-3, 1e-4, 1e-3, 4.0, 0.04)])
def test_transition_is_the_jacobian_of_the_covariance_step(axis: AxisFilter) -> None:
    """F·P·Fᵀ + Q from :meth:`transition` equals what :meth:`propagated` computes."""
    rng = np.random.default_rng(3)
    n = len(axis.x)
    axis.x = [0.12, -0.03, 0.05, 0.3][:n]
    A = rng.standard_normal((n, n))
    P = A @ A.T * 1e-4
    dt = 0.37
    axis.P = [[0.0] * n for _ in range(n)]
    Q = np.array(axis.propagated(dt)[1])
    axis.P = P.tolist()
    F = np.array(axis.transition(axis.x, dt))
    assert np.array(axis.propagated(dt)[1]) == pytest.approx(F @ P @ F.T + Q, rel=1e-9, abs=1e-15)


def test_fixed_point_is_the_rts_smoother_for_a_linear_model() -> None:
    """On the constant-acceleration axis (linear) the fixed-point estimate of a past
    instant equals the Rauch-Tung-Striebel smoother's, computed here from the
    stored filter steps, to rounding."""
    rng = np.random.default_rng(5)
    ax = CAAxis(1e-3, 0.6)
    var_z = 0.003**2
    ax.start(0.0, 0.0, (var_z, 0.1, 0.1))
    t0 = 0.9  # between fixes
    stored: list[tuple[float, np.ndarray, np.ndarray, np.ndarray, np.ndarray]] = []
    fp: FixedPoint | None = None
    for k in range(1, 20):
        t = 0.2 * k
        if fp is None and t > t0:
            fp = FixedPoint(ax, t0)
            # the smoother's chain starts at t0: its prior there is the propagated state
            x0, P0 = ax.propagated(t0 - ax.t)
            stored.append((t0, np.array(x0), np.array(P0), np.array(x0), np.array(P0)))
        x, P = ax.propagated(t - ax.t)
        y, s = innovation(x, P, 0, 0.05 * math.sin(t) + 0.003 * float(rng.standard_normal()), var_z)
        if fp is not None:
            fp.measured(ax, t, P, 0, y, s)
        xp, Pp = np.array(x), np.array(P)
        x, P = correct(x, P, 0, y, s)
        ax.commit(t, x, P, fix=True)
        if fp is not None:
            fp.committed(ax)
            stored.append((t, xp, Pp, np.array(x), np.array(P)))
    assert fp is not None
    # RTS backward pass from the last step to t0
    xs, Ps = stored[-1][3], stored[-1][4]
    for (t_k, _, _, xf, Pf), (t_n, xp, Pp, _, _) in zip(
        reversed(stored[:-1]), reversed(stored[1:]), strict=True
    ):
        F = np.array(ax.transition(xf.tolist(), t_n - t_k))
        G = Pf @ F.T @ np.linalg.inv(Pp)
        xs = xf + G @ (xs - xp)
        Ps = Pf + G @ (Ps - Pp) @ G.T
    assert np.array(fp.x) == pytest.approx(xs, rel=1e-9, abs=1e-12)
    assert np.array(fp.P) == pytest.approx(Ps, rel=1e-6, abs=1e-15)


@pytest.mark.parametrize("model", ["harmonic", "ca"])
def test_the_held_estimate_of_an_instant_improves_with_the_fixes_after_it(model: str) -> None:
    """hold(t0): at once the filter's own estimate of t0; 2 s of noisy fixes later,
    over 10 seeds, much nearer the truth at t0 than that first estimate."""
    traj = Sinusoid((0.1, 0.05, 0.02, 0.01, 0.01, 0.02), 0.4)
    first, later = [], []
    for seed in range(10):
        rng = np.random.default_rng(seed)
        k = kalman(model=model)
        assert k.held() is None
        t0 = 4.03 + 0.017 * seed
        held_yet = False
        for i in range(40):
            t = 0.2 * i
            if t > t0 and not held_yet:
                k.hold(t0)
                held_yet = True
                at_once = k.held()
                # the filter's own step (propagated) against predict()'s extrapolation
                # of the same state over < 0.2 s: predict() decays CA's acceleration
                # (accel_decay_s) and inlines the harmonic series differently
                assert at_once == pytest.approx(k.predict(t0).pose, abs=1e-3)
                first.append(np.abs(np.array(at_once) - traj.pose(t0))[:3].max())
            noisy = tuple(v + 0.005 * float(rng.standard_normal()) for v in traj.pose(t))
            k.update(pose_fix(t, noisy))
        held = k.held()
        assert held is not None
        later.append(np.abs(np.array(held) - traj.pose(t0))[:3].max())
        k.hold(None)
        assert k.held() is None
    assert np.mean(later) < 0.6 * np.mean(first), (np.mean(later), np.mean(first))
    paper = paper_taylor()
    feed(paper, traj, 0.0, 2.0)
    paper.hold(1.8)
    assert paper.held() == paper.predict(1.8).pose


def test_config_defaults_loading_and_check() -> None:
    cfg = load_dataclass(PredictorConfig, {"kalman": {"horizon_s": 0.8}}, "test.yaml")
    assert cfg.kind == "kalman"
    assert cfg.lookahead_s == pytest.approx(0.8 + KalmanParams().latency_s)
    assert isinstance(make_predictor(cfg), KalmanPredictor)
    paper = make_predictor(PredictorConfig(kind="paper"))
    assert isinstance(paper, PaperPredictor)
    assert paper.lookahead_s == PaperParams().lookahead_s
    with pytest.raises(ConfigError, match=r"kalman\.sigma_position_m: got -0\.001"):
        load_dataclass(PredictorConfig, {"kalman": {"sigma_position_m": -0.001}}, "test.yaml")
    with pytest.raises(ConfigError, match="no such key"):
        load_dataclass(PredictorConfig, {"kalman": {"sigma": 1.0}}, "test.yaml")
    for bad in (
        {"gate_chi2": 0.5},
        {"max_gap_s": 0.0},
        {"latency_s": -0.1},
        {"q_omega2": math.nan},
        {"init_omega_radps": 5.0},
    ):
        with pytest.raises(Invalid):
            KalmanParams(**bad).check()  # type: ignore[arg-type]
    with pytest.raises(Invalid, match="accel_alpha"):
        PaperParams(accel_alpha=0.0).check()


# --------------------------------------------------------------------------- residual scorer


def pred(t: float, x: float = 0.0, yaw: float = 0.0) -> Prediction:
    zero = (0.0,) * 6
    return Prediction(t, (x, 0.0, 0.0, 0.0, 0.0, yaw), zero, zero)


def test_residual_scorer_by_hand() -> None:
    s = ResidualScorer(window_s=10.0)
    s.record(pred(1.0, x=0.0))
    s.record(pred(1.1, x=0.1))
    s.record(pred(1.2, x=0.1, yaw=3.1))
    assert s.score(pose_fix(1.05, (0.08,), axes=(0,))) == 1  # predicted 0.05 -> +0.03
    assert s.score(pose_fix(1.1, (0.06,), axes=(0,))) == 1  # predicted 0.10 -> -0.04
    assert s.score(pose_fix(1.2, (-3.1,), axes=(5,))) == 1  # wrapped: +(2π - 6.2)
    rms = s.rms()
    assert rms[0] == pytest.approx(math.sqrt((0.03**2 + 0.04**2) / 2))
    assert rms[5] == pytest.approx(2 * math.pi - 6.2)
    assert math.isnan(rms[1])
    assert s.count() == (2, 0, 0, 0, 0, 1)
    # a fix with no bracketing predictions is not scored
    assert s.score(pose_fix(5.0, (0.0,), axes=(0,))) == 0
    # the window follows fix time: old residuals leave it
    s.record(pred(20.0, x=1.0))
    s.record(pred(20.2, x=1.0))
    assert s.score(pose_fix(20.1, (1.01,), axes=(0,))) == 1
    assert s.count()[0] == 1
    assert s.rms()[0] == pytest.approx(0.01)


def test_residual_scorer_gap_and_bounded_memory() -> None:
    s = ResidualScorer(window_s=1e6, max_predictions=8, max_residuals=5, max_match_gap_s=0.2)
    s.record(pred(0.0))
    s.record(pred(1.0))
    assert s.score(pose_fix(0.5, (0.0,), axes=(0,))) == 0  # predictions too far apart
    for k in range(100):
        s.record(pred(2.0 + 0.01 * k, x=0.01 * k))
    assert len(s._pred_t) == 8
    for k in range(20):
        s.record(pred(3.0 + 0.1 * k))
        s.record(pred(3.05 + 0.1 * k))
        s.score(pose_fix(3.02 + 0.1 * k, (0.0,), axes=(0,)))
    assert s.count()[0] == 5


def test_scorer_keeps_only_its_window() -> None:
    """An hour of 5 Hz fixes: what the scorer keeps (and scans on every fix, for
    the residuals and the trust's regression) is one window of them, not
    everything up to its memory bounds."""
    window = 10.0
    s = ResidualScorer(window_s=window)
    for k in range(5 * 3600):
        t = 0.2 * k
        s.record(pred(t - 0.1, x=0.01 * math.sin(t - 0.1)))
        s.record(pred(t + 0.1, x=0.01 * math.sin(t + 0.1)))
        s.score(pose_fix(t, (0.01 * math.sin(t), 0.0, 0.0), axes=(0, 1, 2)))
    per_window = round(5 * window)
    assert max(len(d) for d in s._res) <= per_window
    assert s.count()[0] == per_window
    # a prediction that follows the motion keeps full trust
    assert s.regression((0.0,) * 6)[0][0] == pytest.approx(1.0, abs=0.01)


def test_residual_scorer_live_on_predictor() -> None:
    """Scoring a predictor live gives about the error evaluate() measures offline."""
    k = kalman()
    scorer = ResidualScorer(window_s=30.0)
    traj = circle(0.2, 0.1)
    offline = evaluate(k, traj, 5.0, 1.0, 0.003, seed=7, duration_s=40.0, axes=(0,))
    k.reset()
    rng = np.random.default_rng(7)
    for tick in range(40 * 50):
        t = tick / 50.0
        if tick % 10 == 0:
            truth = traj.pose(t)
            fix = pose_fix(
                t,
                tuple(
                    float(v + 0.003 * n) for v, n in zip(truth, rng.standard_normal(6), strict=True)
                ),
            )
            k.update(fix)
            scorer.score(fix)
        if t >= 10.0:
            scorer.record(k.predict(t + 1.0))
    live = scorer.rms()[0]
    assert scorer.count()[0] > 100
    # the live residual includes the fix noise (3 mm) on top of the prediction error
    assert math.hypot(offline, 0.003) == pytest.approx(live, rel=0.35)
