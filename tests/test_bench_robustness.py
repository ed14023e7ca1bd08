"""The randomized robustness suite: its draw, its violation count and its command line."""

from __future__ import annotations

import dataclasses
import importlib.util
import json
import math
import subprocess
import sys
from pathlib import Path
from types import ModuleType

import numpy as np
import pytest

from orion_daemon.config.limits import JointLimit
from orion_daemon.config.load import load_config
from orion_daemon.config.model import Config
from orion_daemon.sim.scenario import IrregularVehicle, load_scenario

REPO = Path(__file__).resolve().parents[1]
BENCH = REPO / "tools" / "bench_robustness.py"
HWCONFIG = REPO / "hwconfig" / "orion7p.yaml"
DT = 0.01
Q = 0.0002  # command resolution, rad


def _load_bench() -> ModuleType:
    spec = importlib.util.spec_from_file_location("bench_robustness", BENCH)
    assert spec is not None
    assert spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    sys.modules["bench_robustness"] = module  # dataclasses resolve their module
    spec.loader.exec_module(module)
    return module


bench = _load_bench()


@pytest.fixture(scope="module")
def cfg() -> Config:
    return load_config(HWCONFIG)


# --- the draw ---------------------------------------------------------------------------


def test_case_seeds_are_drawn_from_the_base_seed() -> None:
    a = bench.case_seeds(11, 50)
    assert a == bench.case_seeds(11, 50)
    assert a[:8] == bench.case_seeds(11, 8)  # --quick runs the first cases of the full suite
    assert len(set(a)) == 50
    assert a != bench.case_seeds(12, 50)
    assert all(0 <= s < 2**31 for s in a)


def test_cases_are_deterministic_and_inside_the_documented_ranges() -> None:
    seeds = bench.case_seeds(11, 60)
    assert bench.draw_case(0, seeds[0]) == bench.draw_case(0, seeds[0])
    rates, sigmas, dvl, moving, outages = [], [], 0, 0, 0
    for i, seed in enumerate(seeds):
        case = bench.draw_case(i, seed)
        s = case.scenario()
        nav = s.nav
        assert 1.0 <= nav.rate_hz <= 10.0
        assert 0.001 <= nav.sigma_position_m <= 0.02
        assert 0.0 <= nav.latency_s <= 0.4
        assert 0.0 <= nav.dropout_probability <= 0.1
        assert 0.0 <= nav.outlier_probability <= 0.03
        assert (nav.outlier_position_m, nav.outlier_position_max_m) == (0.2, 3.0)
        rates.append(nav.rate_hz)
        sigmas.append(nav.sigma_position_m)
        outages += bool(nav.outages)
        if nav.dvl is not None:
            dvl += 1
            assert all(abs(b) <= 0.01 for b in nav.dvl.bias_mps)
        moving += bool(s.master.sines)
        assert float(np.linalg.norm(case.mount_error_m)) <= 0.03 + 1e-9
        assert float(np.linalg.norm(case.mount_error_deg)) <= 2.0 + 1e-6
        v = s.vehicle
        assert isinstance(v, IrregularVehicle)
        periods = [x.period_s for x in v.sines if x.axis != "z"]
        assert all(4.0 <= p <= 40.0 for p in periods)
        for axis in ("roll", "pitch", "yaw"):
            total = sum(x.amplitude for x in v.sines if x.axis == axis)
            assert v.random_walk is not None
            assert total + v.random_walk.box_deg[0] <= 4.0 + 1e-9  # attitude within ±4°
        assert {x.axis for x in v.sines} >= {"x", "y", "z", "roll", "pitch", "yaw", "surge"}
        assert s.master.switches[0].t_s == bench.ENGAGE_S
    # the ranges are really covered, not only respected
    assert min(rates) < 1.5
    assert max(rates) > 7.0
    assert min(sigmas) < 0.002
    assert max(sigmas) > 0.012
    assert 15 < dvl < 45
    assert 15 < moving < 45
    assert 5 < outages < 30


def test_dumped_case_loads_as_a_scenario_file(tmp_path: Path) -> None:
    import yaml

    case = bench.draw_case(3, bench.case_seeds(11, 4)[3])
    path = tmp_path / "case03.yaml"
    path.write_text(yaml.safe_dump(case.scenario_data, sort_keys=False))
    assert load_scenario(path) == case.scenario()


def test_true_world_differs_from_the_daemon_only_by_the_mount_error(cfg: Config) -> None:
    case = bench.draw_case(0, bench.case_seeds(11, 1)[0])
    world = bench.true_world_config(cfg, case)
    assert dataclasses.replace(world, arm=cfg.arm) == cfg
    assert dataclasses.replace(world.arm, mount=cfg.arm.mount) == cfg.arm
    np.testing.assert_allclose(
        np.subtract(world.arm.mount.xyz, cfg.arm.mount.xyz), case.mount_error_m
    )
    np.testing.assert_allclose(
        np.degrees(np.subtract(world.arm.mount.rpy, cfg.arm.mount.rpy)), case.mount_error_deg
    )


# --- violations -------------------------------------------------------------------------

LIMIT = JointLimit(name="j", min=-1.0, max=1.0, velocity=0.2, acceleration=0.6, jerk=3.0)


def _received(q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Commands as the arm receives them: quantised, each instant twice (two halves)."""
    qq = np.round(q / Q) * Q
    t = np.arange(len(q)) * DT
    return np.repeat(t, 2), np.repeat(qq[:, None], 2, axis=0)


def _sine(omega: float, amplitude: float, seconds: float = 12.0) -> np.ndarray:
    t = np.arange(round(seconds / DT)) * DT
    q: np.ndarray = amplitude * np.sin(omega * t)
    return q


#: Sinusoids at 95 % of one limit each (v = Aω, a = Aω², j = Aω³ against 0.2, 0.6, 3).
NEAR = {
    "velocity": (0.5, 0.95 * 0.2 / 0.5),
    "acceleration": (3.0, 0.95 * 0.6 / 9.0),
    "jerk": (5.0, 0.95 * 3.0 / 125.0),
}


@pytest.mark.parametrize("kind", sorted(NEAR))
def test_a_trajectory_inside_the_limits_has_no_violation(kind: str) -> None:
    omega, amplitude = NEAR[kind]
    out = bench.count_violations(*_received(_sine(omega, amplitude)), [LIMIT], DT, Q)
    assert out == {"position": 0, "velocity": 0, "acceleration": 0, "jerk": 0, "total": 0}


@pytest.mark.parametrize(
    ("kind", "factor"), [("velocity", 1.1), ("acceleration", 1.1), ("jerk", 1.3)]
)
def test_each_limit_is_caught(kind: str, factor: float) -> None:
    """Above a limit: caught. (The windowed difference attenuates a fast oscillation: a
    5 rad/s jerk by 12 %, hence 1.3 there.)"""
    omega, amplitude = NEAR[kind]
    out = bench.count_violations(
        *_received(_sine(omega, amplitude * factor / 0.95)), [LIMIT], DT, Q
    )
    assert out[kind] > 0
    assert out["total"] >= out[kind]
    assert out["position"] == 0


def test_positions_and_steps_are_caught() -> None:
    beyond = np.full(100, 1.01)
    out = bench.count_violations(*_received(beyond), [LIMIT], DT, Q)
    assert out["position"] == 100
    assert out["total"] == 100
    # a 0.2 rad/s ramp from rest: its acceleration and jerk at the start are unbounded
    ramp = np.concatenate((np.zeros(50), np.arange(200) * DT * 0.19))
    out = bench.count_violations(*_received(ramp), [LIMIT], DT, Q)
    assert out["acceleration"] > 0
    assert out["jerk"] > 0
    assert out["velocity"] == 0


def test_a_gap_in_the_commands_is_not_read_as_a_jump() -> None:
    omega, amplitude = NEAR["velocity"]
    t, qq = _received(_sine(omega, amplitude))
    keep = (t < 2.0) | (t > 2.5)  # half a second of commands lost: q moved 0.1 rad meanwhile
    out = bench.count_violations(t[keep], qq[keep], [LIMIT], DT, Q)
    assert out["total"] == 0
    t2 = t.copy()
    t2[t2 > 2.5] -= 0.51  # the same values as if no time had passed: a jump
    assert bench.count_violations(t2[keep], qq[keep], [LIMIT], DT, Q)["velocity"] > 0


def test_command_resolution_comes_from_the_dbc(cfg: Config) -> None:
    assert bench.command_quantum_rad(cfg) == pytest.approx(Q)


# --- the command line -------------------------------------------------------------------


def test_json_contract_and_report(tmp_path: Path) -> None:
    out = subprocess.run(
        [
            sys.executable,
            str(BENCH),
            "--cases",
            "1",
            "--duration",
            "12",
            "--controllers",
            "ours,oracle",
            "--workers",
            "1",
            "--json",
            "--out",
            str(tmp_path),
        ],
        capture_output=True,
        text=True,
        timeout=300,
        check=True,
        cwd=REPO,
    )
    lines = [line for line in out.stdout.splitlines() if line.strip()]
    assert len(lines) == 1, out.stdout
    data = json.loads(lines[0])
    rows = data["cases"]
    assert sorted(r["controller"] for r in rows) == ["oracle", "ours", "uncompensated"]
    for r in rows:
        assert r["case"] == "case00"
        assert r["seed"] == bench.case_seeds(bench.DEFAULT_SEED, 1)[0]
        assert len(r["rms_cm"]) == 3
        assert all(x >= 0.0 for x in r["rms_cm"])
        assert r["rms_norm_cm"] >= max(r["rms_cm"])
        assert math.isfinite(r["orient_rms_deg"])
        assert isinstance(r["violations"], int)
    by = {r["controller"]: r for r in rows}
    assert by["ours"]["engaged"] is True
    assert by["oracle"]["rms_norm_cm"] < by["uncompensated"]["rms_norm_cm"]
    summary = data["summary"]
    assert summary["n_cases"] == 1
    assert summary["violations_total"] == sum(r["violations"] for r in rows)
    assert set(summary["ours_efficiency_nonnegative_cases"]) == {"x", "y", "z", "orient", "all"}
    assert "median" in summary["eff_ours_over_oracle"]
    assert "no_limit_violation" in summary["done_when"]
    md = (tmp_path / "robustness.md").read_text()
    assert "| case00 |" in md
    assert (tmp_path / "robustness_efficiency.png").stat().st_size > 1000
    assert json.loads((tmp_path / "robustness.json").read_text())["summary"] == summary
