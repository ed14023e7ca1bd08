"""Compensation benchmark end to end, and the limits of the proportional (paper) output stage."""

from __future__ import annotations

import dataclasses
import json
import math
import subprocess
import sys
from collections.abc import Sequence
from pathlib import Path

import numpy as np
import pinocchio as pin
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from orion_daemon.config.limits import JointLimit
from orion_daemon.config.model import Config
from orion_daemon.config.motion import CompensationParams, PredictorConfig
from orion_daemon.motion.controller import Controller, IkTarget
from orion_daemon.motion.kinematics import ArmKinematics, load_arm_model
from orion_daemon.motion.trajectory import (
    POSITION_TOLERANCE,
    REJECTED_TARGET,
    RELATIVE_TOLERANCE,
    JointTrajectory,
    TrajectoryStep,
)
from orion_daemon.sim.cosim import CONTROLLERS, PAPER_TUNED, paper_controller
from tests.harness import load_test_config

REPO = Path(__file__).resolve().parents[1]
BENCH = REPO / "tools" / "bench_compensation.py"
DT = 0.01


@pytest.fixture(scope="module")
def cfg() -> Config:
    return load_test_config()


# --- the benchmark ------------------------------------------------------------------


@pytest.fixture(scope="module")
def bench_json() -> dict[str, object]:
    """One short scenario, three controllers, through the script's own command line."""
    out = subprocess.run(
        [
            sys.executable,
            str(BENCH),
            "--quick",
            "--json",
            "--scenarios",
            "paper_r20_20_00_s05",
            "--duration",
            "8",
            "--workers",
            "1",
        ],
        capture_output=True,
        text=True,
        timeout=120,
        check=True,
        cwd=REPO,
    )
    lines = [line for line in out.stdout.splitlines() if line.strip()]
    assert len(lines) == 1, out.stdout  # one JSON object, nothing else on stdout
    data = json.loads(lines[0])
    assert isinstance(data, dict)
    return data


def test_json_contract(bench_json: dict[str, object]) -> None:
    rows = bench_json["rows"]
    assert isinstance(rows, list)
    assert sorted(r["controller"] for r in rows) == ["oracle", "ours", "paper", "uncompensated"]
    for r in rows:
        assert r["scenario"] == "paper_r20_20_00_s05"
        assert r["profile"] == "mockup"  # --quick runs the mock-up profile
        assert r["table1_cm"] == {"x": 1.49, "y": 1.69, "z": 0.27}  # the scenario's table_row
        margins = r["joint_margin_rad"]
        assert list(margins) == ["azimuth", "shoulder", "elbow", "roll", "pitch", "wrist"]
        assert all(m > 0.0 for m in margins.values())
        for key in ("rms_cm", "max_cm"):
            assert set(r[key]) == {"x", "y", "z"}
            assert all(isinstance(v, float) and v >= 0.0 for v in r[key].values())
        assert all(r["rms_cm"][a] <= r["max_cm"][a] + 1e-12 for a in "xyz")
        assert 0.0 <= r["orient_rms_deg"] <= r["orient_max_deg"] + 1e-12
    tuning = bench_json["paper_tuning"]
    assert isinstance(tuning, dict)
    assert tuning["mu"] == PAPER_TUNED.mu
    assert tuning["lam"] == PAPER_TUNED.lam


def test_compensation_reduces_the_deviation(bench_json: dict[str, object]) -> None:
    rows = {r["controller"]: r for r in bench_json["rows"]}  # type: ignore[attr-defined]
    uncomp = rows["uncompensated"]["rms_cm"]
    # The vehicle moves in x and y only: those are the axes to compensate.
    for name in ("paper", "ours", "oracle"):
        for axis in ("x", "y"):
            assert rows[name]["rms_cm"][axis] < 0.5 * uncomp[axis], (name, axis, rows)
    # The oracle knows the future: nothing the predictor can do beats it by much.
    assert rows["oracle"]["rms_norm_cm"] < 1.1 * rows["ours"]["rms_norm_cm"]


def test_controllers_select_their_variants(cfg: Config) -> None:
    assert CONTROLLERS["uncompensated"] is None
    ours = CONTROLLERS["ours"]
    assert ours is not None
    assert ours(cfg) == cfg
    oracle = CONTROLLERS["oracle"]
    assert oracle is not None
    # ours' configuration (its predictor is swapped by the cosim), the truth trusted in full
    assert oracle(cfg) == dataclasses.replace(
        cfg, compensation=dataclasses.replace(cfg.compensation, trust_margin=0.0)
    )
    paper = paper_controller(dataclasses.replace(PAPER_TUNED, mu=0.7, lam=0.1, gain=3.0))(cfg)
    assert paper.predictor.kind == "paper"
    assert (paper.predictor.paper.mu, paper.predictor.paper.lam) == (0.7, 0.1)
    assert paper.predictor.paper.horizon_s == 1.0
    comp = paper.compensation
    assert comp.output == "proportional"
    assert comp.proportional_gain == 3.0
    assert not comp.feedforward
    assert comp.prediction_smoothing_s == 0.0
    # everything ours adds on top of the paper's method is off
    assert cfg.compensation.ik_rate_bound > 0.0
    assert comp.ik_rate_bound == 0.0
    assert cfg.compensation.trust_margin > 0.0
    assert cfg.compensation.outcome_margin > 0.0
    assert comp.trust_margin == 0.0
    assert comp.outcome_margin == 0.0
    assert comp.resume_s == 0.0
    assert cfg.compensation.latch_at_now
    assert not comp.latch_at_now
    assert paper.arm == cfg.arm
    assert paper.can == cfg.can


# --- the proportional output stage keeps every limit ---------------------------------


class Checker:
    def __init__(self, limits: Sequence[JointLimit], a0: Sequence[float]) -> None:
        self.limits = limits
        self.prev_a = list(a0)

    def check(self, step: TrajectoryStep) -> None:
        rel = 1.0 + RELATIVE_TOLERANCE
        for i, lim in enumerate(self.limits):
            q, v, a = step.q[i], step.v[i], step.a[i]
            assert all(math.isfinite(x) for x in (q, v, a)), step
            assert lim.min - POSITION_TOLERANCE <= q <= lim.max + POSITION_TOLERANCE, (i, step)
            assert abs(v) <= lim.velocity * rel, (i, step)
            assert abs(a) <= lim.acceleration * rel, (i, step)
            assert abs(a - self.prev_a[i]) / DT <= lim.jerk * rel, (i, step)
        self.prev_a = list(step.a)


def make_controller(cfg: Config, **params: object) -> Controller:
    model = load_arm_model(cfg.arm.urdf, cfg.arm.joint_names, cfg.arm.tool_frame)
    joints = cfg.arm.joints
    kin = ArmKinematics(
        model, cfg.arm.tool_frame, [j.min for j in joints], [j.max for j in joints], cfg.ik
    )
    comp = CompensationParams(output="proportional", **params)  # type: ignore[arg-type]
    comp.check()
    return Controller(kin, joints, pin.SE3.Identity(), PredictorConfig(), comp, DT)


wild = st.one_of(
    st.floats(-8.0, 8.0, allow_nan=False),
    st.sampled_from([math.nan, math.inf, -math.inf, 1e300]),
)


@st.composite
def start_state(draw: st.DrawFn, limits: Sequence[JointLimit]) -> tuple[list[float], ...]:
    q = [draw(st.floats(lim.min, lim.max)) for lim in limits]
    v = [draw(st.floats(-lim.velocity, lim.velocity)) for lim in limits]
    a = [draw(st.floats(-lim.acceleration, lim.acceleration)) for lim in limits]
    return q, v, a


_LIMITS = load_test_config().arm.joints


@settings(max_examples=25, deadline=None)
@given(
    start=start_state(_LIMITS),
    targets=st.lists(
        st.tuples(st.lists(wild, min_size=6, max_size=6), st.sampled_from([1, 3, 20, 150])),
        min_size=1,
        max_size=6,
    ),
    gain=st.floats(0.5, 20.0),  # the whole range the config and the socket accept
    kd=st.floats(0.0, 1.0),
    feedforward=st.lists(st.floats(-1.0, 1.0), min_size=6, max_size=6),
)
def test_proportional_output_keeps_every_limit(
    cfg: Config,
    start: tuple[list[float], ...],
    targets: list[tuple[list[float], int]],
    gain: float,
    kd: float,
    feedforward: list[float],
) -> None:
    ctl = make_controller(cfg, proportional_gain=gain, proportional_kd=kd)
    q0, v0, a0 = start
    ctl.trajectory.reset(q0, v0, a0)
    checker = Checker(cfg.arm.joints, ctl.trajectory.state[2])
    now = 0.0
    for q, ticks in targets:
        ctl.target = IkTarget(now, tuple(q), tuple(feedforward), (0.0,) * 6, False, True)
        for _ in range(ticks):
            now += DT
            step = ctl.output_tick(now)
            checker.check(step)
            if not all(map(math.isfinite, q)):
                assert step.result == REJECTED_TARGET
                assert not step.ok


def test_proportional_output_reaches_a_target_at_a_speed_proportional_to_the_delta(
    cfg: Config,
) -> None:
    ctl = make_controller(cfg, proportional_gain=2.0)
    q0 = np.array([0.0, 0.5, -0.7, 0.0, 0.7, 0.0])
    ctl.trajectory.reset(list(q0))
    goal = q0 + np.array([0.02, -0.02, 0.01, 0.03, -0.01, 0.02])
    ctl.target = IkTarget(0.0, tuple(goal), (0.0,) * 6, (0.0,) * 6, False, True)
    checker = Checker(cfg.arm.joints, (0.0,) * 6)
    speeds = []
    for k in range(600):
        step = ctl.output_tick(k * DT)
        checker.check(step)
        speeds.append(np.array(step.v))
    assert np.max(np.abs(np.array(step.q) - goal)) < 1e-4
    # Once the acceleration transient is over, speed ~ gain × remaining delta.
    q_mid = np.array(ctl.trajectory.state[0])
    assert np.allclose(np.array(step.v), 2.0 * (goal - q_mid), atol=1e-4)
    peak = np.max(np.abs(speeds), axis=0)
    assert np.all(peak <= 2.0 * np.abs(goal - q0) + 1e-9)  # never faster than gain × delta


def test_speed_target_towards_a_position_limit_stops_inside() -> None:
    lim = JointLimit("j", -1.0, 1.0, 0.3, 0.6, 3.0)
    tj = JointTrajectory([lim], DT)
    tj.reset([0.95], [0.3], [0.0])  # at full speed, 5 cm from the limit
    checker = Checker([lim], (0.0,))
    for _ in range(400):
        step = tj.step_velocity([10.0])  # "keep going", far beyond the velocity limit
        checker.check(step)
    assert step.v[0] == pytest.approx(0.0, abs=1e-9)
    assert step.q[0] <= 1.0 + POSITION_TOLERANCE
    assert step.clamped


def test_speed_target_is_reached_away_from_the_limits() -> None:
    lim = JointLimit("j", -3.0, 3.0, 0.3, 0.6, 3.0)
    tj = JointTrajectory([lim], DT)
    tj.reset([0.0])
    for _ in range(200):
        step = tj.step_velocity([0.2])
    assert step.v[0] == pytest.approx(0.2, abs=1e-9)
    assert not step.clamped
