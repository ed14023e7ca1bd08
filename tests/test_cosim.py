"""Daemon and simulator together in virtual time: following, ground truth, scoring, determinism."""

from __future__ import annotations

import dataclasses
import json
import math
from collections.abc import Iterator, Mapping
from pathlib import Path

import numpy as np
import pinocchio as pin
import pytest
import structlog

from orion_daemon.config.model import BusConfig, Config, TaskRates
from orion_daemon.core.errors import ConfigError
from orion_daemon.core.modes import Mode
from orion_daemon.runtime.clock import Clock
from orion_daemon.runtime.daemon import Daemon
from orion_daemon.sim.cosim import CosimResult, default_daemon, run_cosim, tip_deviation
from orion_daemon.sim.deviation import rotation_angle_deg
from orion_daemon.sim.main import main
from orion_daemon.sim.master import JointSine, Waypoint
from orion_daemon.sim.oracle import TruthPredictor
from orion_daemon.sim.paths import SCENARIOS
from orion_daemon.sim.scenario import Scenario, SinusoidVehicle, build_vehicle, load_scenario
from tests.harness import load_test_config

REPO = Path(__file__).resolve().parents[1]

Q_STEP = 0.0002


def scenario(name: str) -> Scenario:
    return load_scenario(SCENARIOS / f"{name}.yaml")


@pytest.fixture(scope="module")
def cfg() -> Config:
    return load_test_config()


@pytest.fixture(scope="module")
def moving_master(cfg: Config) -> tuple[Scenario, CosimResult]:
    """Bypass, 5 s: a rotating, translating vehicle and an operator moving the arm 1 s → 3 s."""
    s = scenario("sixdof_r10_10_05_s05_rpy")
    q0 = s.master.q0
    q1 = (q0[0] + 0.15, q0[1] - 0.1, q0[2] + 0.1, q0[3] + 0.2, q0[4] - 0.15, q0[5] + 0.2)
    master = dataclasses.replace(
        s.master, waypoints=(Waypoint(1.0, q0), Waypoint(3.0, q1, jaw=0.08))
    )
    s = dataclasses.replace(s, master=master)
    return s, run_cosim(cfg, s, controller="uncompensated", duration_s=5.0)


@pytest.fixture(scope="module")
def held_runs(cfg: Config) -> tuple[CosimResult, CosimResult, CosimResult]:
    """Bypass, master held, 2 s plus one vehicle period (6.3 s): twice with the
    scenario's seed; and 3 s with another seed."""
    s = scenario("paper_r20_20_00_s20")
    a = run_cosim(cfg, s, controller="uncompensated", duration_s=8.5)
    b = run_cosim(cfg, s, controller="uncompensated", duration_s=8.5)
    c = run_cosim(cfg, s, controller="uncompensated", duration_s=3.0, seed=s.seed + 1)
    return a, b, c


def test_arm_follows_the_master_in_bypass(
    cfg: Config, moving_master: tuple[Scenario, CosimResult]
) -> None:
    _, res = moving_master
    log = res.log
    assert res.sim_stats["rejected"] == {}
    assert res.daemon_snapshot["rejected"] == {}
    assert res.engage is None  # uncompensated never asks
    assert res.daemon_snapshot["mode"] == "bypass"
    assert set(log.cmd_mode[log.t > 0.05].tolist()) == {int(Mode.BYPASS)}
    # the setpoint is the master, one frame period late at most, quantised twice on the wire
    dq_max = np.max(np.abs(np.diff(log.q_master, axis=0)), axis=0)
    lag = np.abs(log.q_setpoint - log.q_master)[log.t > 0.05]
    assert np.all(lag <= dq_max + 2 * Q_STEP)
    assert np.max(np.abs(log.q_master[-1] - log.q_master[0])) > 0.1  # the master did move
    # the arm got there after the move: within deadband, backlash and wire quantisation
    settled = log.t >= 4.5
    err = np.abs(log.q_true[settled] - log.q_master[settled])
    assert np.all(err < 0.004), err.max(axis=0)
    assert log.jaw[-1] == pytest.approx(0.08, abs=1e-3)
    limits = np.array([j.velocity for j in cfg.arm.joints])
    speed = np.abs(np.diff(log.q_true, axis=0)) / np.diff(log.t)[:, None]
    assert np.all(speed <= limits * 1.01)


def test_ground_truth_tool_pose_is_world_vehicle_mount_fk(
    cfg: Config, moving_master: tuple[Scenario, CosimResult]
) -> None:
    s, res = moving_master
    log = res.log
    model = pin.buildModelFromUrdf(str(cfg.arm.urdf))
    data = model.createData()
    tool = model.getFrameId(cfg.arm.tool_frame)
    mount = cfg.arm.mount
    vehicleMarm = pin.SE3(pin.rpy.rpyToMatrix(*mount.rpy), np.array(mount.xyz))
    motion = build_vehicle(s, res.seed)
    for i in range(0, len(log.t), 37):
        pose = motion.pose(float(log.t[i]))
        assert np.allclose(log.vehicle_pose[i], pose)
        worldMvehicle = pin.SE3(pin.rpy.rpyToMatrix(*pose[3:]), pose[:3].copy())
        pin.framesForwardKinematics(model, data, log.q_true[i])
        worldMtool = worldMvehicle * vehicleMarm * data.oMf[tool]
        assert np.allclose(log.tool_pos[i], worldMtool.translation, atol=1e-12)
        assert np.allclose(log.tool_rot[i], worldMtool.rotation, atol=1e-12)
    assert np.ptp(log.vehicle_pose[:, 3:], axis=0).min() > 0.001  # the vehicle did rotate


def test_uncompensated_tip_rides_with_the_vehicle(
    held_runs: tuple[CosimResult, CosimResult, CosimResult],
) -> None:
    res = held_runs[0]
    log = res.log
    assert res.t_engage_s == 2.0  # the scenario's switch, used as the reference time
    dev = res.deviation()
    assert dev == tip_deviation(log, 2.0)
    assert dev.t_from == 2.0
    assert dev.samples == np.count_nonzero(log.t >= 2.0)
    # a held arm on a translating vehicle: the tip moves exactly as the vehicle does
    sel = log.t >= 2.0
    moved = (log.vehicle_pose[sel, :3] - log.vehicle_pose[sel][0, :3]) * 100.0
    assert dev.rms_cm == pytest.approx(np.sqrt(np.mean(moved**2, axis=0)), abs=0.05)
    assert dev.max_cm == pytest.approx(np.max(np.abs(moved), axis=0), abs=0.05)
    # ... which over a whole period is between the radius and the diameter of the circle
    vehicle = scenario("paper_r20_20_00_s20").vehicle
    assert isinstance(vehicle, SinusoidVehicle)
    radius_cm = 100.0 * np.array(vehicle.radius_m)
    assert radius_cm[0] <= dev.max_cm[0] <= 2 * radius_cm[0]
    assert radius_cm[1] <= dev.max_cm[1] <= 2 * radius_cm[1]
    assert dev.max_cm[2] < 0.01  # no heave in this scenario
    with pytest.raises(ValueError, match="no logged sample"):
        tip_deviation(log, 99.0)


def test_same_seed_same_log_other_seed_other_noise(
    held_runs: tuple[CosimResult, CosimResult, CosimResult],
) -> None:
    a, b, c = held_runs
    arrays_a, arrays_b = a.log.arrays(), b.log.arrays()
    assert arrays_a.keys() == arrays_b.keys()
    for name, arr in arrays_a.items():
        assert np.array_equal(arr, arrays_b[name], equal_nan=True), name
    assert a.sim_stats == b.sim_stats
    n_fix, n_truth = len(c.log.fix_t_measured), len(c.log.t)
    assert n_fix > 10
    assert np.array_equal(a.log.fix_t_measured[:n_fix], c.log.fix_t_measured)
    assert not np.array_equal(a.log.fix_position[:n_fix], c.log.fix_position)
    # the gantry is not random, and what the arm does does not depend on nav in bypass
    assert np.array_equal(a.log.vehicle_pose[:n_truth], c.log.vehicle_pose)
    assert np.array_equal(a.log.q_true[:n_truth], c.log.q_true)


class RefusingDaemon(Daemon):
    """A build without compensated mode, whatever the working tree's daemon can do."""

    def guard(self, target: Mode) -> str | None:
        if target == Mode.COMPENSATED:
            return "compensated mode is not available in this build"
        return super().guard(target)


def refusing_daemon(cfg: Config, clock: Clock, buses: Mapping[str, BusConfig]) -> Daemon:
    return RefusingDaemon(cfg, clock, buses=buses)


def test_refused_engagement_is_recorded_and_the_run_goes_on(cfg: Config) -> None:
    def slow_heartbeat(c: Config) -> Config:
        return dataclasses.replace(c, tasks=dataclasses.replace(c.tasks, status_hz=5.0))

    assert isinstance(cfg.tasks, TaskRates)
    res = run_cosim(
        cfg,
        scenario("paper_r20_20_10_s05"),
        controller=slow_heartbeat,
        duration_s=3.0,
        engage_at_s=1.5,
        daemon_factory=refusing_daemon,
    )
    assert res.controller == "slow_heartbeat"
    assert res.engage is not None
    assert res.engage.t_s == 1.5
    assert not res.engage.ok
    assert res.engage.mode == "bypass"
    assert "not available" in res.engage.message
    assert res.t_engage_s == 1.5
    assert res.log.t[-1] == pytest.approx(3.0)
    # the override reached the daemon: a 5 Hz heartbeat for 3 s
    assert res.sim_stats["status_received"] == 15
    assert res.sim_stats["rejected"] == {}


@pytest.fixture
def restore_logging() -> Iterator[None]:
    """The CLI configures structlog for the process, onto pytest's capture stream."""
    saved = structlog.get_config()
    yield
    structlog.configure(**saved)


@pytest.mark.usefixtures("restore_logging")
def test_inprocess_cli_prints_both_runs_as_json(
    capsys: pytest.CaptureFixture[str], tmp_path: Path
) -> None:
    csv_path = tmp_path / "truth.csv"
    code = main(
        [
            "--scenario", "paper_r20_20_00_s10", "--inprocess", "--controller", "paper",
            "--duration", "3", "--json", "--log-csv", str(csv_path),
        ]
    )  # fmt: skip
    assert code == 0
    out = json.loads(capsys.readouterr().out)
    assert out["scenario"] == "paper_r20_20_00_s10"
    assert set(out["runs"]) == {"uncompensated", "paper"}
    unc = out["runs"]["uncompensated"]["deviation"]
    assert unc["t_from"] == out["t_from"] == 2.0
    assert unc["max_cm"][0] > 1.0  # 10 cm/s for a second
    assert all(math.isfinite(x) for x in out["runs"]["paper"]["deviation"]["rms_cm"])
    assert len(csv_path.read_text().splitlines()) == 1 + 300


@pytest.mark.usefixtures("restore_logging")
def test_cli_lists_scenarios_and_names_bad_input(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["--list"]) == 0
    listed = capsys.readouterr().out
    for path in SCENARIOS.glob("*.yaml"):
        assert path.stem in listed
    assert main(["--scenario", "no_such_scenario", "--inprocess"]) == 2
    err = capsys.readouterr().err
    assert err.startswith("orion-sim: error: --scenario: got 'no_such_scenario'")
    assert main(["--scenario", "paper_r20_20_00_s10", "--channel-map", "arm"]) == 2
    assert "expected BUS=CHANNEL" in capsys.readouterr().err


def test_a_60_s_scenario_in_virtual_time(cfg: Config) -> None:
    s = scenario("paper_r20_20_10_s05")
    res = run_cosim(cfg, s, controller="uncompensated")
    print(f"\n60 s cosim ({s.name}, uncompensated): {res.wall_time_s:.2f} s real time")
    log = res.log
    assert res.duration_s == s.duration_s == 60.0
    assert len(log.t) == round(60.0 * 100)
    assert res.sim_stats["rejected"] == {}
    assert res.daemon_snapshot["rejected"] == {}
    assert res.sim_stats["watchdog_holds"] == 0
    # 5 Hz fixes measured at k/5 s and delivered 50 ms later, all within the minute
    assert len(log.fix_t_measured) == 300
    assert np.allclose(log.fix_t_sent - log.fix_t_measured, s.nav.latency_s)


# --- the world's own config, orientation, a moving master, the oracle -----------------------


def test_the_world_can_run_another_mount_than_the_daemon(cfg: Config) -> None:
    """A mount calibration error: the simulated arm sits where the daemon does not think."""
    s = scenario("paper_r20_20_00_s20")
    error = (0.02, -0.01, 0.015)
    mount = cfg.arm.mount
    x, y, z = mount.xyz
    shifted = dataclasses.replace(mount, xyz=(x + error[0], y + error[1], z + error[2]))
    world = dataclasses.replace(cfg, arm=dataclasses.replace(cfg.arm, mount=shifted))
    same = run_cosim(cfg, s, duration_s=0.5)
    moved = run_cosim(cfg, s, duration_s=0.5, sim_cfg=world)
    # the vehicle has no attitude: the whole tool moves by the mount error, nothing else
    np.testing.assert_allclose(moved.log.tool_pos - same.log.tool_pos, [error] * len(same.log.t))
    np.testing.assert_array_equal(moved.log.q_true, same.log.q_true)
    rewired = dataclasses.replace(
        world, can=dataclasses.replace(world.can, reject_log_interval_s=1.0)
    )
    with pytest.raises(ConfigError, match="differ in can"):
        run_cosim(cfg, s, duration_s=0.5, sim_cfg=rewired)


def test_orientation_error_follows_the_vehicle_attitude_uncompensated(cfg: Config) -> None:
    still = run_cosim(cfg, scenario("paper_r20_20_00_s20"), duration_s=6.0).deviation()
    assert still.orient_rms_deg < 0.01  # a translating vehicle does not turn the tool
    res = run_cosim(cfg, scenario("sixdof_r10_10_05_s05_rpy"), duration_s=12.0)
    dev = res.deviation()
    log = res.log
    sel = log.t >= 2.0
    # the held arm turns with the vehicle: the tool's rotation is the vehicle's
    R = np.array([pin.rpy.rpyToMatrix(*p[3:]) for p in log.vehicle_pose[sel]])
    angle = rotation_angle_deg(R @ R[0].T)
    assert dev.orient_rms_deg == pytest.approx(float(np.sqrt(np.mean(angle**2))), abs=0.05)
    assert dev.orient_max_deg == pytest.approx(float(angle.max()), abs=0.05)
    assert dev.orient_rms_deg > 0.5


def test_a_moving_master_is_not_a_deviation(cfg: Config) -> None:
    """Still vehicle, operator moving the arm: only the arm's lag behind the master counts."""
    s = scenario("paper_r20_20_00_s20")
    master = dataclasses.replace(
        s.master,
        sines=(JointSine(0, 0.08, 20.0), JointSine(1, 0.05, 25.0, 1.0), JointSine(4, 0.06, 15.0)),
    )
    still = SinusoidVehicle(type="sinusoid", radius_m=(0.0, 0.0, 0.0), speed_mps=0.0)
    s = dataclasses.replace(s, vehicle=still, master=master)
    res = run_cosim(cfg, s, duration_s=12.0)
    log = res.log
    sel = log.t >= 2.0
    raw = np.linalg.norm(log.tool_pos[sel] - log.tool_pos[sel][0], axis=1) * 100.0
    dev = res.deviation()
    assert float(np.sqrt(np.mean(raw**2))) > 3.0  # the tool really moved
    assert dev.rms_norm_cm < 0.25 * float(np.sqrt(np.mean(raw**2)))
    # what is left is the arm's lag behind the master (plant deadband and backlash):
    # no more than the joint errors swing, through a lever of at most 1.5 m
    lag = np.abs(log.q_true[sel] - log.q_master[sel]).sum(axis=1)
    assert dev.max_norm_cm <= 100.0 * 1.5 * 2.0 * float(lag.max())


def test_truth_predictor_is_the_vehicle_motion() -> None:
    s = scenario("sixdof_r10_10_05_s05_rpy")
    motion = build_vehicle(s)
    oracle = TruthPredictor(motion, 0.15, lambda t: t - 1.0)
    assert oracle.ready
    assert oracle.lookahead_s == 0.15
    p = oracle.predict(5.0)
    np.testing.assert_allclose(p.pose, motion.pose(4.0), atol=1e-12)
    np.testing.assert_allclose(p.velocity, motion.velocity(4.0), atol=1e-12)
    h = 1e-4
    acc = (motion.velocity(4.0 + h) - motion.velocity(4.0 - h)) / (2 * h)
    np.testing.assert_allclose(p.accel, acc, atol=1e-6)


def test_oracle_is_ours_fed_the_truth(cfg: Config) -> None:
    s = scenario("sixdof_r10_10_05_s05_rpy")
    seen: list[Daemon] = []

    def factory(c: Config, clock: Clock, buses: Mapping[str, BusConfig]) -> Daemon:
        seen.append(default_daemon(c, clock, buses))
        return seen[-1]

    unc = run_cosim(cfg, s, duration_s=14.0).deviation()
    res = run_cosim(cfg, s, controller="oracle", duration_s=14.0, daemon_factory=factory)
    assert res.engage is not None
    assert res.engage.ok
    ctl = seen[0].controller
    assert isinstance(ctl.predictor, TruthPredictor)
    # the shipped compensation, the truth trusted in full
    assert ctl.params == dataclasses.replace(cfg.compensation, trust_margin=0.0)
    assert ctl.predictor.lookahead_s == cfg.predictor.lookahead_s
    dev = res.deviation()
    assert dev.rms_norm_cm < 0.3 * unc.rms_norm_cm
    assert dev.orient_rms_deg < 0.5 * unc.orient_rms_deg
