"""Tests of the pure simulation models: plant, vehicle motion, nav sensor, master arm, scenarios."""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path
from typing import Any

import numpy as np
import pinocchio as pin
import pytest
from numpy.typing import NDArray

from orion_daemon.core.errors import ConfigError
from orion_daemon.sim.master import JointSine, MasterArm, MasterParams, SwitchEvent, Waypoint
from orion_daemon.sim.navsensor import DvlParams, NavSensor, NavSensorParams, Outage
from orion_daemon.sim.paths import SCENARIOS
from orion_daemon.sim.plant import (
    ArmPlant,
    JawPlantParams,
    JointPlantParams,
    PlantParams,
    load_plant_params,
)
from orion_daemon.sim.scenario import (
    ForwardKinematics,
    GroundTruth,
    Scenario,
    build_master,
    build_nav,
    build_vehicle,
    list_scenarios,
    load_scenario,
    pose_to_se3,
    tool_world_pose,
)
from orion_daemon.sim.vehicle import (
    IrregularMotion,
    RandomWalk,
    Sinusoid6Dof,
    SinusoidMotion,
    StationKeepingDrift,
    SumOfSines,
    VehicleMotion,
    body_linear_velocity,
)

ROOT = Path(__file__).resolve().parents[1]
PLANT_YAML = ROOT / "hwconfig" / "sim_plant.yaml"
URDF = ROOT / "hwconfig" / "orion7p.urdf"
WORK_POSE = (0.0, 0.5, -0.7, 0.0, 0.7, 0.0)
DT = 0.001


# --- plant --------------------------------------------------------------------------------


def one_joint(**changes: Any) -> PlantParams:
    joint = JointPlantParams(name="j", min=-1.0, max=1.0, max_velocity=0.2)
    joint = dataclasses.replace(joint, **changes)
    return PlantParams(joints=(joint,), command_timeout_s=0.2, feedback_latency_s=0.0)


def run(plant: ArmPlant, q: tuple[float, ...], seconds: float, every: int = 10) -> list[float]:
    """Re-send ``q`` every ``every`` ms for ``seconds``; return joint 0's true angle per ms."""
    trace = []
    for k in range(round(seconds / DT)):
        if k % every == 0:
            plant.command(q, 0.0)
        plant.advance(DT)
        trace.append(plant.true_q()[0])
    return trace


def test_yaml_plant_follows_a_step_within_velocity_limits_and_settles() -> None:
    params = load_plant_params(PLANT_YAML)
    assert params.joint_names == ("azimuth", "shoulder", "elbow", "roll", "pitch", "wrist")
    plant = ArmPlant(params, WORK_POSE, 0.05)
    target = tuple(q + 0.3 for q in WORK_POSE)
    prev = np.array(plant.true_q())
    peak = np.zeros(6)
    vmax = np.array([j.max_velocity for j in params.joints])
    for k in range(5000):
        if k % 10 == 0:
            plant.command(target, 0.05)
        plant.advance(DT)
        now = np.array(plant.true_q())
        speed = np.abs(now - prev) / DT
        assert np.all(speed <= vmax * (1 + 1e-9)), (k, speed, vmax)
        peak = np.maximum(peak, speed)
        prev = now
    assert np.all(peak > 0.95 * vmax)  # a 0.3 rad step saturates every valve
    tolerance = [
        j.deadband_error_rad + j.backlash_rad / 2 + j.encoder_step_rad for j in params.joints
    ]
    error = np.abs(np.array(plant.true_q()) - np.array(target))
    assert np.all(error <= tolerance), (error, tolerance)


def test_setpoint_change_inside_the_deadband_does_not_move_the_joint() -> None:
    params = one_joint(backlash_rad=0.0, encoder_counts_per_rev=2**24)
    joint = params.joints[0]
    plant = ArmPlant(params, (0.0,))
    start = plant.true_q()[0]
    run(plant, (0.8 * joint.deadband_error_rad,), 2.0)
    assert plant.true_q()[0] == start
    run(plant, (3.0 * joint.deadband_error_rad,), 2.0)
    assert plant.true_q()[0] > start + joint.deadband_error_rad


def test_integral_action_removes_the_deadband_error() -> None:
    params = one_joint(backlash_rad=0.0, encoder_counts_per_rev=2**24, ki=2.0)
    joint = params.joints[0]
    plant = ArmPlant(params, (0.0,))
    run(plant, (0.8 * joint.deadband_error_rad,), 4.0)
    assert plant.true_q()[0] > 0.4 * joint.deadband_error_rad


def test_backlash_shows_between_actuator_encoder_and_link() -> None:
    backlash = 0.01
    # kp 2: an over-damped loop, so no overshoot takes up the backlash on the way in
    params = one_joint(backlash_rad=backlash, encoder_counts_per_rev=2**24, kp=2.0)
    plant = ArmPlant(params, (0.0,))
    run(plant, (0.2,), 3.0)
    lag_up = plant.measured()[0][0] - plant.true_q()[0]
    assert lag_up == pytest.approx(backlash / 2, abs=1e-6)  # link trails the actuator
    run(plant, (0.1,), 3.0)
    lag_down = plant.measured()[0][0] - plant.true_q()[0]
    assert lag_down == pytest.approx(-backlash / 2, abs=1e-6)


def test_measured_is_quantised_and_delayed() -> None:
    params = dataclasses.replace(
        one_joint(backlash_rad=0.0, encoder_counts_per_rev=3600), feedback_latency_s=0.005
    )
    step = params.joints[0].encoder_step_rad
    assert params.latency_steps == 5
    plant = ArmPlant(params, (0.0,))
    truth: list[float] = []
    measured: list[float] = []
    for k in range(1500):
        if k % 10 == 0:
            plant.command((0.2,), 0.0)
        plant.advance(DT)
        truth.append(plant.true_q()[0])
        measured.append(plant.measured()[0][0])
    counts = np.array(measured) / step
    np.testing.assert_allclose(counts, np.round(counts), atol=1e-9)
    assert any(abs(m - t) > step / 4 for m, t in zip(measured, truth, strict=True))
    for k in range(5, len(truth)):
        assert measured[k] == pytest.approx(round(truth[k - 5] / step) * step, abs=1e-12)
    assert measured[4] == 0.0  # the initial pose still in the delay line


def test_command_timeout_holds_the_arm() -> None:
    params = one_joint(backlash_rad=0.0)
    joint = params.joints[0]
    plant = ArmPlant(params, (0.0,))
    assert plant.timed_out  # never commanded: holds its initial pose
    run(plant, (0.9,), 1.0)
    assert not plant.timed_out
    q_last = plant.true_q()[0]
    t_command = plant.time - 0.010  # run() sent its last command 10 sub-steps before its end
    while not plant.timed_out:
        plant.advance(DT)
    assert plant.time - t_command == pytest.approx(params.command_timeout_s + DT)
    q_at_timeout = plant.true_q()[0]
    assert q_at_timeout > q_last  # it kept going until the watchdog fired
    for _ in range(3000):
        plant.advance(DT)
    coast = joint.max_velocity * joint.tau_s + joint.deadband_error_rad + joint.encoder_step_rad
    assert abs(plant.true_q()[0] - q_at_timeout) <= coast
    assert plant.true_q()[0] < 0.5  # far from the commanded 0.9
    # held where it was when the watchdog fired (one sub-step of motion before q_at_timeout)
    held = joint.encoder_step_rad + joint.max_velocity * DT
    assert plant.setpoint()[0] == pytest.approx(q_at_timeout, abs=held)
    run(plant, (0.9,), 6.0)
    assert plant.true_q()[0] == pytest.approx(0.9, abs=joint.deadband_error_rad + 1e-4)


def test_hard_stops_and_jaw_rate_limit() -> None:
    params = dataclasses.replace(one_joint(), jaw=JawPlantParams(speed_mps=0.05))
    plant = ArmPlant(params, (0.9,), jaw0=0.0)
    for k in range(3000):
        if k % 10 == 0:
            plant.command((2.0,), 1.0)
        plant.advance(DT)
        assert plant.true_q()[0] <= 1.0
        if k == 999:
            assert plant.jaw() == pytest.approx(0.05, abs=1e-9)
    # the actuator sits on the stop; the link trails it by half the backlash
    backlash = params.joints[0].backlash_rad
    assert plant.true_q()[0] == pytest.approx(1.0 - backlash / 2, abs=1e-9)
    assert plant.jaw() == params.jaw.max


class ReferencePlant:
    """The plant one sub-step at a time (:meth:`HydraulicJoint.step`), as
    :meth:`ArmPlant.advance` stepped before it ran whole frames: what it must
    equal bit for bit."""

    def __init__(self, params: PlantParams, q0: tuple[float, ...], jaw0: float) -> None:
        plant = ArmPlant(params, q0, jaw0)
        self.joints = plant._joints
        self.setpoint = [j.hold() for j in self.joints]
        self.jaw = plant.jaw()
        self.jaw_target = self.jaw
        self.jaw_step = params.jaw.speed_mps * params.dt
        self.timeout = params.command_timeout_s * params.internal_rate_hz
        self.steps = 0
        self.last_command = -math.inf
        self.timed_out = True
        self.lo, self.hi = params.jaw.min, params.jaw.max
        self.delay = plant._delay

    def command(self, q: tuple[float, ...], jaw: float) -> None:
        self.setpoint = list(q)
        self.jaw_target = min(max(jaw, self.lo), self.hi)
        self.last_command = self.steps
        self.timed_out = False

    def sub_step(self) -> None:
        self.steps += 1
        if not self.timed_out and self.steps - self.last_command > self.timeout:
            self.timed_out = True
            self.setpoint = [j.hold() for j in self.joints]
            self.jaw_target = self.jaw
        enc = tuple(j.step(s) for j, s in zip(self.joints, self.setpoint, strict=True))
        err = self.jaw_target - self.jaw
        if err > self.jaw_step:
            self.jaw += self.jaw_step
        elif err < -self.jaw_step:
            self.jaw -= self.jaw_step
        else:
            self.jaw = self.jaw_target
        self.delay.append((enc, self.jaw))


@pytest.mark.parametrize("encoder", ["actuator", "link"])
def test_advance_equals_the_sub_step_definition_bit_for_bit(encoder: str) -> None:
    """Whole frames at once (joints run their sub-steps in one call, split where the
    watchdog fires) against one sub-step at a time: every state and every delayed
    measurement identical, through saturation, deadband, hard stops, backlash, the
    jaw's rate limit, integral action and watchdog holds mid-frame."""
    params = load_plant_params(PLANT_YAML)
    joints = tuple(dataclasses.replace(j, ki=0.5) if i == 1 else j for i, j in
                   enumerate(params.joints))  # fmt: skip
    params = dataclasses.replace(params, joints=joints, encoder=encoder)  # type: ignore[arg-type]
    rng = np.random.default_rng(4)
    fast = ArmPlant(params, WORK_POSE, jaw0=0.02)
    ref = ReferencePlant(params, WORK_POSE, jaw0=0.02)
    fired = 0
    for frame in range(600):
        if rng.random() < 0.9 or frame < 5:  # gaps long enough for the watchdog, now and then
            q = tuple(w + 0.4 * rng.standard_normal() for w in WORK_POSE)
            jaw = float(rng.uniform(-0.01, 0.11))
            fast.command(q, jaw)
            ref.command(q, jaw)
        was = fast.timed_out
        dt = float(rng.choice([0.0004, 0.001, 0.01, 0.0123, 0.05, 0.25]))
        fast.advance(dt)
        n = round(fast.time / params.dt) - ref.steps
        for _ in range(n):
            ref.sub_step()
        fired += fast.timed_out and not was
        assert fast.timed_out == ref.timed_out
        assert fast.measured() == ref.delay[0]
        assert fast.true_q() == tuple(j.link for j in ref.joints)
        assert fast.jaw() == ref.jaw
        assert fast.setpoint() == tuple(ref.setpoint)
    assert fired >= 3


def test_advance_carries_fractions_of_a_sub_step() -> None:
    plant = ArmPlant(one_joint(), (0.0,))
    plant.advance(0.0004)
    assert plant.time == 0.0
    plant.advance(0.0006)
    assert plant.time == pytest.approx(0.001)
    plant.advance(0.0255)
    assert plant.time == pytest.approx(0.026)


def write(tmp_path: Path, name: str, text: str) -> Path:
    path = tmp_path / name
    path.write_text(text, encoding="utf-8")
    return path


def test_bad_plant_file_names_file_and_key(tmp_path: Path) -> None:
    text = PLANT_YAML.read_text(encoding="utf-8").replace("deadband: 0.01", "deadband: 0.9", 1)
    path = write(tmp_path, "plant.yaml", text)
    with pytest.raises(ConfigError, match=r"plant\.yaml: joints\[0\]\.deadband: got 0\.9"):
        load_plant_params(path)
    text = PLANT_YAML.read_text(encoding="utf-8").replace("tau_s: 0.1", "tau: 0.1", 1)
    with pytest.raises(ConfigError, match=r"joints\[0\]\.tau: .*no such key"):
        load_plant_params(write(tmp_path, "plant2.yaml", text))
    # the sub-step may be coarser than 1 ms (the vcan tier's guest runs 250 Hz), not beyond 5 ms
    text = PLANT_YAML.read_text(encoding="utf-8")
    coarse = text.replace("internal_rate_hz: 1000.0", "internal_rate_hz: 250.0", 1)
    assert load_plant_params(write(tmp_path, "plant3.yaml", coarse)).latency_steps == 0
    too_coarse = text.replace("internal_rate_hz: 1000.0", "internal_rate_hz: 150.0", 1)
    with pytest.raises(ConfigError, match=r"internal_rate_hz: got 150"):
        load_plant_params(write(tmp_path, "plant4.yaml", too_coarse))


# --- vehicle ------------------------------------------------------------------------------


def drift(seed: int) -> StationKeepingDrift:
    sines = SumOfSines([(2, 0.03, 2 * math.pi / 7.0, 0.0)])
    return StationKeepingDrift(
        sines,
        sigma=(0.05, 0.05, 0.03, 0.02, 0.02, 0.02),
        period=(20.0, 20.0, 15.0, 8.0, 9.0, 30.0),
        box=(0.1, 0.1, 0.08, 0.05, 0.05, math.inf),
        duration=60.0,
        seed=seed,
    )


def walk(seed: int) -> RandomWalk:
    return RandomWalk(
        sigma_rate=(0.01, 0.01, 0.005, 0.003, 0.003, 0.003),
        tau=8.0,
        box=(0.06, 0.06, 0.03, 0.02, 0.02, math.inf),
        duration=60.0,
        seed=seed,
    )


def irregular(seed: int) -> IrregularMotion:
    """World sines on every axis, body-frame surge/sway/heave and a random walk."""
    world = SumOfSines(
        [
            (0, 0.05, 2 * math.pi / 11.0, 0.3),
            (1, 0.04, 2 * math.pi / 7.0, 1.1),
            (2, 0.03, 2 * math.pi / 9.0, 2.0),
            (3, 0.04, 2 * math.pi / 6.0, 0.5),
            (4, 0.03, 2 * math.pi / 13.0, 1.5),
            (5, 0.06, 2 * math.pi / 23.0, 2.5),
        ]
    )
    body = SumOfSines(
        [(0, 0.04, 2 * math.pi / 5.0, 0.1), (1, 0.03, 2 * math.pi / 17.0, 0.2), (2, 0.02, 1.0, 0)]
    )
    return IrregularMotion(world, body, walk(seed))


MOTIONS: dict[str, VehicleMotion] = {
    "irregular": irregular(3),
    "walk": walk(5),
    "sinusoid": SinusoidMotion((0.2, 0.2, 0.1), 0.1),
    "sixdof": Sinusoid6Dof(
        (0.1, 0.1, 0.05), 0.05, (0.035, 0.026, 0.017), (8.0, 11.0, 17.0), (0.0, 0.7, 1.9)
    ),
    "drift": drift(7),
}


@pytest.mark.parametrize("name", sorted(MOTIONS))
def test_velocity_matches_finite_differences_of_pose(name: str) -> None:
    motion = MOTIONS[name]
    h = 1e-6
    for t in np.linspace(0.01, 59.9, 97):
        fd = (motion.pose(t + h) - motion.pose(t - h)) / (2 * h)
        np.testing.assert_allclose(motion.velocity(t), fd, atol=1e-6, err_msg=f"t={t}")


def test_paper_sinusoid_reading() -> None:
    motion = SinusoidMotion((0.2, 0.2, 0.1), 0.1)
    ts = np.linspace(0.0, 2 * math.pi / motion.omega, 2001)
    poses = np.array([motion.pose(t) for t in ts])
    vels = np.array([motion.velocity(t) for t in ts])
    np.testing.assert_allclose(np.max(np.abs(poses[:, :3]), axis=0), (0.2, 0.2, 0.1), atol=1e-6)
    np.testing.assert_allclose(np.max(np.abs(vels[:, :3]), axis=0), (0.1, 0.1, 0.05), atol=1e-6)
    radius_xy = np.hypot(poses[:, 0], poses[:, 1])
    np.testing.assert_allclose(radius_xy, 0.2, atol=1e-9)  # x/y in quadrature: a circle
    np.testing.assert_allclose(poses[:, 2], poses[:, 0] / 2, atol=1e-12)  # z in phase with x
    assert np.all(poses[:, 3:] == 0)


def test_drift_is_seeded_and_stays_in_its_box() -> None:
    a, b, c = drift(7), drift(7), drift(8)
    ts = np.linspace(0.0, 60.0, 601)
    pa = np.array([a.pose(t) for t in ts])
    np.testing.assert_array_equal(pa, np.array([b.pose(t) for t in ts]))
    assert not np.allclose(pa, np.array([c.pose(t) for t in ts]))
    box = np.array([0.1, 0.1, 0.08 + 0.03, 0.05, 0.05])
    assert np.all(np.abs(pa[:, :5]) <= box)
    assert np.all(np.std(pa, axis=0) > 0.005)  # every axis actually drifts
    with pytest.raises(ValueError, match="outside"):
        a.pose(100.0)


def test_random_walk_is_seeded_wanders_and_stays_in_its_box() -> None:
    a, b, c = walk(7), walk(7), walk(8)
    ts = np.linspace(0.0, 60.0, 601)
    pa = np.array([a.pose(t) for t in ts])
    np.testing.assert_array_equal(pa, np.array([b.pose(t) for t in ts]))
    assert not np.allclose(pa, np.array([c.pose(t) for t in ts]))
    np.testing.assert_array_equal(pa[0], np.zeros(6))  # a walk starts where it is
    assert np.all(np.abs(pa[:, :5]) <= np.array([0.06, 0.06, 0.03, 0.02, 0.02]))
    assert np.all(np.ptp(pa, axis=0) > 0.003)  # every axis actually wanders
    with pytest.raises(ValueError, match="outside the generated random walk"):
        a.pose(100.0)


def test_body_frame_surge_moves_along_the_vehicle_heading() -> None:
    heading = math.radians(90.0)
    world = SumOfSines([], origin=(1.0, 2.0, 3.0, 0.0, 0.0, heading))
    surge = SumOfSines([(0, 0.1, 2 * math.pi / 8.0, 0.0)])  # surge only
    motion = IrregularMotion(world, surge)
    p = motion.pose(2.0)  # a quarter period: surge = +0.1 m along the nose
    np.testing.assert_allclose(p[:3], (1.0, 2.1, 3.0), atol=1e-12)  # the nose points at +y
    np.testing.assert_allclose(p[3:], (0.0, 0.0, heading), atol=1e-12)
    # heave along the vehicle's own z: rolled 90° it points along world -y
    rolled = IrregularMotion(
        SumOfSines([], origin=(0.0, 0.0, 0.0, math.pi / 2, 0.0, 0.0)),
        SumOfSines([(2, 0.1, 2 * math.pi / 8.0, 0.0)]),
    )
    np.testing.assert_allclose(rolled.pose(2.0)[:3], (0.0, -0.1, 0.0), atol=1e-12)


def _rpy_reference(roll: float, pitch: float, yaw: float) -> NDArray[np.float64]:
    """``Rz(yaw)·Ry(pitch)·Rx(roll)`` as three rotations about the axes (exponential map)."""
    x, y, z = np.eye(3)
    out: NDArray[np.float64] = pin.exp3(yaw * z) @ pin.exp3(pitch * y) @ pin.exp3(roll * x)
    return out


def test_rpy_to_matrix_is_the_documented_convention_over_random_angles() -> None:
    """pinocchio's rpyToMatrix, which the simulator uses, is ``Rz·Ry·Rx`` to 1e-12."""
    rng = np.random.default_rng(20261216)
    angles = rng.uniform(-2 * math.pi, 2 * math.pi, size=(5000, 3))
    worst = max(
        float(np.abs(_rpy_reference(r, p, y) - pin.rpy.rpyToMatrix(r, p, y)).max())
        for r, p, y in angles
    )
    assert worst < 1e-12


def test_body_velocity_rotates_into_the_vehicle_frame() -> None:
    pose = np.array([0.0, 0.0, 0.0, 0.1, -0.2, math.pi / 2])
    R = pin.rpy.rpyToMatrix(0.1, -0.2, math.pi / 2)
    v = np.array([1.0, 2.0, 3.0, 0.0, 0.0, 0.0])
    np.testing.assert_allclose(R @ body_linear_velocity(pose, v), v[:3], atol=1e-12)


# --- nav sensor ---------------------------------------------------------------------------


def test_nav_rate_latency_and_quantisation() -> None:
    motion = SinusoidMotion((0.2, 0.2, 0.0), 0.2)
    params = NavSensorParams(rate_hz=5.0, latency_s=0.05, sigma_position_m=0.0)
    nav = NavSensor(motion, params, seed=1)
    outs = []
    for k in range(1, 10001):  # poll at 1 kHz for 10 s
        t = k * DT
        for o in nav.due(t):
            assert o.t_delivered <= t < o.t_delivered + DT + 1e-9  # delivered on time
            outs.append(o)
    tm = np.array([o.t_measured for o in outs])
    np.testing.assert_allclose(np.diff(tm), 0.2, atol=1e-12)
    assert len(outs) == 50  # 0.0 .. 9.8 s; the 9.8 s fix arrives at 9.85 s
    for o in outs:
        assert o.t_delivered == pytest.approx(o.t_measured + 0.05)
        assert o.position is not None
        assert o.attitude is not None
        assert o.velocity is None
        truth = motion.pose(o.t_measured)
        np.testing.assert_allclose(o.position, truth[:3], atol=0.0005 + 1e-12)
        mm = np.array(o.position) * 1000
        np.testing.assert_allclose(mm, np.round(mm), atol=1e-6)


def test_nav_output_does_not_depend_on_polling() -> None:
    motion = MOTIONS["sixdof"]
    params = NavSensorParams(
        latency_s=0.1,
        latency_jitter_s=0.3,
        sigma_angle_rad=0.001,
        dropout_probability=0.2,
        outlier_probability=0.1,
        dvl=DvlParams(rate_hz=7.0, latency_s=0.03),
    )
    fine = NavSensor(motion, params, seed=3)
    polled = [o for k in range(1, 20001) for o in fine.due(k * DT)]
    coarse = NavSensor(motion, params, seed=3).due(20.0)
    assert polled == coarse
    delivered = [o.t_delivered for o in coarse]
    assert delivered == sorted(delivered)
    other = NavSensor(motion, params, seed=4).due(20.0)
    assert other != coarse


def test_nav_noise_dropouts_outages_and_outliers() -> None:
    motion = SinusoidMotion((0.0, 0.0, 0.0), 0.0)  # still: every error is the sensor's
    params = NavSensorParams(
        rate_hz=100.0,
        sigma_position_m=0.01,
        sigma_angle_rad=0.002,
        dropout_probability=0.2,
        outages=(Outage(start_s=10.0, duration_s=5.0),),
        outlier_probability=0.05,
        outlier_position_m=2.0,
        quantum_position_m=0.0,
        quantum_angle_rad=0.0,
    )
    nav = NavSensor(motion, params, seed=11)
    outs = nav.due(100.0)
    n_total = 100 * 100 + 1
    in_outage = 5 * 100
    assert not any(10.0 <= o.t_measured < 15.0 for o in outs)
    kept_fraction = len(outs) / (n_total - in_outage)
    assert 0.77 < kept_fraction < 0.83
    assert nav.dropped == n_total - len(outs)
    pos = np.array([o.position for o in outs])
    att = np.array([o.attitude for o in outs])
    flagged = np.array([o.outlier for o in outs])
    assert 0.04 < flagged.mean() < 0.06
    assert nav.outliers == flagged.sum()
    err = np.linalg.norm(pos, axis=1)
    assert np.all(np.abs(err[flagged] - 2.0) < 0.1)
    assert np.all(err[~flagged] < 0.1)
    assert np.std(pos[~flagged], axis=0) == pytest.approx([0.01] * 3, rel=0.1)
    assert np.std(att, axis=0) == pytest.approx([0.002] * 3, rel=0.1)


def test_outlier_sizes_spread_over_their_range_and_leave_other_fixes_unchanged() -> None:
    motion = SinusoidMotion((0.0, 0.0, 0.0), 0.0)
    base = NavSensorParams(
        rate_hz=100.0,
        sigma_position_m=0.002,
        outlier_probability=0.1,
        outlier_position_m=0.2,
        quantum_position_m=0.0,
    )
    ranged = dataclasses.replace(base, outlier_position_max_m=3.0)
    fixed = NavSensor(motion, base, seed=4).due(60.0)
    spread = NavSensor(motion, ranged, seed=4).due(60.0)
    assert [o.outlier for o in fixed] == [o.outlier for o in spread]
    sizes = []
    for a, b in zip(fixed, spread, strict=True):
        if a.outlier:
            sizes.append(float(np.linalg.norm(np.array(b.position))))
        else:  # the noise stream is the same: only outlier sizes draw from the new one
            assert a.position == b.position
    sizes_a = np.array(sizes)
    assert len(sizes_a) > 400
    assert sizes_a.min() >= 0.2 - 0.01
    assert sizes_a.max() <= 3.0 + 0.01
    # log-uniform: as many between 0.2 and 0.775 m as between 0.775 and 3 m (geometric mean)
    below = np.count_nonzero(sizes_a < math.sqrt(0.2 * 3.0))
    assert 0.4 < below / len(sizes_a) < 0.6


def test_dvl_bias_is_a_constant_vehicle_frame_offset() -> None:
    motion = Sinusoid6Dof((0.2, 0.2, 0.1), 0.1, (0.0, 0.0, 0.5), (1.0, 1.0, 13.0))
    bias = (0.01, -0.005, 0.002)
    params = NavSensorParams(
        dvl=DvlParams(rate_hz=8.0, sigma_mps=0.0, quantum_mps=0.0, bias_mps=bias)
    )
    outs = [o for o in NavSensor(motion, params, seed=0).due(10.0) if o.velocity is not None]
    for o in outs:
        true = body_linear_velocity(motion.pose(o.t_measured), motion.velocity(o.t_measured))
        np.testing.assert_allclose(np.array(o.velocity) - true, bias, atol=1e-12)


def test_dvl_reports_vehicle_frame_velocity() -> None:
    motion = Sinusoid6Dof((0.2, 0.2, 0.1), 0.1, (0.0, 0.0, 0.5), (1.0, 1.0, 13.0))
    params = NavSensorParams(dvl=DvlParams(rate_hz=8.0, sigma_mps=0.0, quantum_mps=0.0))
    outs = [o for o in NavSensor(motion, params, seed=0).due(10.0) if o.velocity is not None]
    assert len(outs) == 81
    rotated = 0
    for o in outs:
        pose, vel = motion.pose(o.t_measured), motion.velocity(o.t_measured)
        R = pin.rpy.rpyToMatrix(*pose[3:])
        np.testing.assert_allclose(R @ np.array(o.velocity), vel[:3], atol=1e-12)
        rotated += not np.allclose(np.array(o.velocity), vel[:3], atol=1e-3)
        samples = o.as_nav_samples()
        assert len(samples) == 1
        assert samples[0].values == o.velocity
    assert rotated > 40  # the yaw really turns the DVL's axes


# --- master arm ---------------------------------------------------------------------------


def test_master_hold_path_sines_and_switches() -> None:
    hold = MasterArm(MasterParams(q0=WORK_POSE))
    assert hold.q(0.0) == hold.q(42.0) == WORK_POSE
    q1 = tuple(q + 0.2 for q in WORK_POSE)
    q2 = tuple(q - 0.1 for q in WORK_POSE)
    params = MasterParams(
        q0=WORK_POSE,
        jaw=0.02,
        waypoints=(Waypoint(t_s=2.0, q=q1, jaw=0.06), Waypoint(t_s=4.0, q=q2)),
        interpolation="linear",
        switches=(SwitchEvent(t_s=1.0, comp=True), SwitchEvent(t_s=3.0, deadman=False)),
    )
    linear = MasterArm(params)
    np.testing.assert_allclose(linear.q(1.0), np.add(WORK_POSE, 0.1))
    np.testing.assert_allclose(linear.q(3.0), np.add(WORK_POSE, 0.05))
    assert linear.q(10.0) == q2
    assert linear.jaw(1.0) == pytest.approx(0.04)
    assert linear.jaw(10.0) == 0.06
    assert [linear.comp_request(t) for t in (0.5, 1.0, 5.0)] == [False, True, True]
    assert [linear.deadman(t) for t in (0.5, 2.9, 3.0)] == [True, True, False]
    smooth = MasterArm(dataclasses.replace(params, interpolation="smooth"))
    np.testing.assert_allclose(smooth.q(1.0), linear.q(1.0))  # symmetric midpoint
    eps = 1e-4
    rate_at_knot = (np.array(smooth.q(2.0 + eps)) - np.array(smooth.q(2.0 - eps))) / (2 * eps)
    np.testing.assert_allclose(rate_at_knot, 0.0, atol=1e-3)
    wobble = MasterArm(
        MasterParams(q0=WORK_POSE, sines=(JointSine(joint=1, amplitude_rad=0.01, period_s=4.0),))
    )
    assert wobble.q(1.0)[1] == pytest.approx(WORK_POSE[1] + 0.01)
    assert wobble.q(1.0)[0] == WORK_POSE[0]


# --- scenarios ----------------------------------------------------------------------------


def test_every_scenario_file_loads_and_builds() -> None:
    paths = list_scenarios(SCENARIOS)
    assert len([p for p in paths if p.name.startswith("paper_")]) == 8
    assert any(p.name.startswith("sixdof_") for p in paths)
    assert any(p.name == "drift_station_keeping.yaml" for p in paths)
    for path in paths:
        s = load_scenario(path)
        assert s.name == path.stem
        motion = build_vehicle(s)
        pose = motion.pose(s.duration_s)
        assert np.all(np.isfinite(pose))
        assert build_nav(s, motion=motion).due(1.0)
        assert len(build_master(s).q(0.0)) == 6
        if s.name.startswith("paper_"):
            assert s.table_row is not None
            speed = s.table_row.speed_cm_s / 100
            assert isinstance(motion, SinusoidMotion)
            assert motion.speed == pytest.approx(speed)
            assert motion.radius == pytest.approx(tuple(r / 100 for r in s.table_row.radius_cm))


GOOD = """\
name: t
duration_s: 10.0
seed: 1
vehicle:
  type: sinusoid
  radius_m: [0.1, 0.1, 0.0]
  speed_mps: 0.05
master:
  q0: [0.0, 0.5, -0.7, 0.0, 0.7, 0.0]
"""


@pytest.mark.parametrize(
    ("old", "new", "pattern"),
    [
        ("speed_mps: 0.05", "speed_mps: -1", r"vehicle\.speed_mps: got -1\.0"),
        ("speed_mps: 0.05", "speed: 0.05", r"vehicle\.speed: got 0\.05, expected no such key"),
        ("type: sinusoid", "type: wobble", r"vehicle\.type: got 'wobble', expected one of"),
        ("  type: sinusoid\n", "", r"vehicle\.type: got <missing>"),
        ("radius_m: [0.1, 0.1, 0.0]", "radius_m: [0.1, 0.1]", r"vehicle\.radius_m: got \[0\.1"),
        ("seed: 1", "seed: one", r"seed: got 'one', expected an integer"),
        ("master:", "nav: {rate_hz: 0}\nmaster:", r"nav\.rate_hz: got 0\.0"),
        ("master:", "colour: red\nmaster:", r"colour: got 'red', expected no such key"),
        (
            "master:",
            "nav: {outlier_position_m: 0.5, outlier_position_max_m: 0.2}\nmaster:",
            r"nav\.outlier_position_max_m: got 0\.2, expected a value in \[0\.5, 1000",
        ),
        (
            "master:",
            "nav: {outlier_position_m: 0.0, outlier_position_max_m: 2.0}\nmaster:",
            r"nav\.outlier_position_m: got 0\.0, expected a size > 0 m",
        ),
        (
            "master:",
            "nav: {dvl: {bias_mps: [0.0, 2.0, 0.0]}}\nmaster:",
            r"nav\.dvl\.bias_mps\[1\]: got 2\.0",
        ),
    ],
)
def test_bad_scenario_file_names_file_and_key(
    tmp_path: Path, old: str, new: str, pattern: str
) -> None:
    assert old in GOOD
    load_scenario(write(tmp_path, "good.yaml", GOOD))
    path = write(tmp_path, "bad.yaml", GOOD.replace(old, new))
    with pytest.raises(ConfigError, match=r"bad\.yaml: " + pattern):
        load_scenario(path)


IRREGULAR = """\
name: t
duration_s: 10.0
seed: 1
vehicle:
  type: irregular
  sines:
    - {axis: x, amplitude: 0.05, period_s: 11.0, phase_rad: 0.3}
    - {axis: yaw, amplitude: 2.0, period_s: 23.0, phase_rad: 1.0}
    - {axis: surge, amplitude: 0.03, period_s: 5.0, phase_rad: 0.0}
  random_walk:
    sigma_mps: [0.005, 0.005, 0.002]
    sigma_dps: [0.1, 0.1, 0.1]
    tau_s: 10.0
    box_m: [0.06, 0.06, 0.03]
    box_deg: [1.0, 1.0, 1.0]
nav:
  outlier_probability: 0.02
  outlier_position_m: 0.2
  outlier_position_max_m: 3.0
  dvl: {bias_mps: [0.01, 0.0, -0.01]}
master:
  q0: [0.0, 0.5, -0.7, 0.0, 0.7, 0.0]
"""


def test_irregular_scenario_loads_and_builds_its_motion(tmp_path: Path) -> None:
    s = load_scenario(write(tmp_path, "irregular.yaml", IRREGULAR))
    motion = build_vehicle(s)
    assert isinstance(motion, IrregularMotion)
    t = 2.75
    pose = motion.pose(t)
    walk_part = pose - build_vehicle(s, seed=1).pose(t)
    np.testing.assert_array_equal(walk_part, np.zeros(6))  # seeded: the same walk
    assert not np.allclose(pose, build_vehicle(s, seed=2).pose(t))  # another seed, another walk
    yaw = math.radians(2.0) * math.sin(2 * math.pi * t / 23.0 + 1.0)
    assert abs(pose[5] - yaw) <= math.radians(1.0)  # the yaw sine in degrees, plus a 1° walk
    assert s.nav.outlier_position_max_m == 3.0
    assert s.nav.dvl is not None
    assert s.nav.dvl.bias_mps == (0.01, 0.0, -0.01)


@pytest.mark.parametrize(
    ("old", "new", "pattern"),
    [
        (
            "{axis: x, amplitude: 0.05, period_s: 11.0, phase_rad: 0.3}",
            "{axis: x, amplitude: 0.05, period_s: 11.0}",
            r"vehicle\.sines\[0\]\.phase_rad: .*missing",
        ),
        ("axis: surge", "axis: forward", r"vehicle\.sines\[2\]\.axis: got 'forward'"),
        ("amplitude: 2.0", "amplitude: 50.0", r"vehicle\.sines\[1\]\.amplitude: got 50\.0"),
        ("amplitude: 0.03", "amplitude: 6.0", r"vehicle\.sines\[2\]\.amplitude: got 6\.0"),
        ("period_s: 5.0", "period_s: 0.1", r"vehicle\.sines\[2\]\.period_s: got 0\.1"),
        ("tau_s: 10.0", "tau_s: 0.0", r"vehicle\.random_walk\.tau_s: got 0\.0"),
        ("tau_s: 10.0", "tau: 10.0", r"vehicle\.random_walk\.tau: got 10\.0, expected no such"),
        (
            "box_m: [0.06, 0.06, 0.03]",
            "box_m: [0.06, 0.0, 0.03]",
            r"vehicle\.random_walk\.box_m\[1\]: got 0\.0",
        ),
    ],
)
def test_bad_irregular_scenario_names_file_and_key(
    tmp_path: Path, old: str, new: str, pattern: str
) -> None:
    assert old in IRREGULAR
    path = write(tmp_path, "bad.yaml", IRREGULAR.replace(old, new))
    with pytest.raises(ConfigError, match=r"bad\.yaml: " + pattern):
        load_scenario(path)


def test_irregular_vehicle_needs_some_motion(tmp_path: Path) -> None:
    text = (
        IRREGULAR.split("  sines:", maxsplit=1)[0]
        + "  sines: []\nmaster:\n  q0: [0, 0, 0, 0, 0, 0]\n"
    )
    with pytest.raises(ConfigError, match=r"vehicle\.sines: got \(\), expected at least one"):
        load_scenario(write(tmp_path, "bad.yaml", text))


def simulate(s: Scenario, seed: int, seconds: float) -> tuple[list[object], list[float]]:
    """A miniature closed loop: master → plant, vehicle → nav; the runner will do this for real."""
    motion = build_vehicle(s, seed)
    nav = build_nav(s, seed, motion)
    master = build_master(s)
    plant = ArmPlant(load_plant_params(PLANT_YAML), master.q(0.0), master.jaw(0.0))
    fixes: list[object] = []
    trace: list[float] = []
    for k in range(1, round(seconds / DT) + 1):
        t = k * DT
        if k % 10 == 0:
            plant.command(master.q(t), master.jaw(t))
        plant.advance(DT)
        fixes.extend(nav.due(t))
        trace.append(float(motion.pose(t)[0]) + plant.true_q()[1])
    return fixes, trace


def test_scenario_is_deterministic_for_a_seed() -> None:
    s = load_scenario(SCENARIOS / "drift_station_keeping.yaml")
    a = simulate(s, s.seed, 3.0)
    b = simulate(s, s.seed, 3.0)
    assert a == b
    c = simulate(s, s.seed + 1, 3.0)
    assert c[0] != a[0]
    assert c[1] != a[1]


# --- ground truth -------------------------------------------------------------------------


class FakeArm:
    """A planar-ish toy FK: enough to check the frame composition, not the arm."""

    def fk(self, q: np.ndarray) -> pin.SE3:
        return pin.SE3(pin.rpy.rpyToMatrix(q[3], q[4], q[0]), np.array([0.5 + q[1], q[2], -0.2]))


def real_arm() -> ForwardKinematics | None:
    try:
        from orion_daemon.config.motion import IkParams
        from orion_daemon.motion import kinematics
    except ImportError:
        return None
    if not URDF.is_file():
        return None
    names = ("azimuth", "shoulder", "elbow", "roll", "pitch", "wrist")
    model = kinematics.load_arm_model(URDF, names, "tool_link")
    return kinematics.ArmKinematics(
        model,
        "tool_link",
        model.lowerPositionLimit,
        model.upperPositionLimit,
        IkParams(),
    )


def test_ground_truth_composes_vehicle_mount_and_fk() -> None:
    kin: ForwardKinematics = real_arm() or FakeArm()
    vehicleMarm = pin.SE3(pin.rpy.rpyToMatrix(0.0, 0.0, 0.3), np.array([1.3, -0.5, -0.615]))
    motion = MOTIONS["sixdof"]
    truth = GroundTruth(motion, vehicleMarm, kin)
    q = np.array(WORK_POSE)
    for t in (0.0, 3.3, 12.0):
        pose = motion.pose(t)
        worldMvehicle = pose_to_se3(pose)
        np.testing.assert_allclose(worldMvehicle.rotation, _rpy_reference(*pose[3:]), atol=1e-12)
        expected = worldMvehicle * vehicleMarm * kin.fk(q)
        got = truth.tool_pose(t, q)
        assert got.isApprox(expected, 1e-12)
        assert tool_world_pose(worldMvehicle, vehicleMarm, q, kin).isApprox(expected, 1e-12)
    # composition order matters: a pure vehicle translation moves the tool by the same amount
    still = pose_to_se3((0.0,) * 6)
    moved = pose_to_se3((0.1, 0.0, 0.0, 0.0, 0.0, 0.0))
    a = tool_world_pose(still, vehicleMarm, q, kin)
    b = tool_world_pose(moved, vehicleMarm, q, kin)
    np.testing.assert_allclose(b.translation - a.translation, (0.1, 0.0, 0.0), atol=1e-12)
    # a vehicle yaw swings the tool about the vehicle origin through the lever arm
    yawed = pose_to_se3((0.0, 0.0, 0.0, 0.0, 0.0, 0.02))
    c = tool_world_pose(yawed, vehicleMarm, q, kin)
    lever = np.linalg.norm(a.translation[:2])
    assert np.linalg.norm(c.translation - a.translation) == pytest.approx(0.02 * lever, rel=1e-3)
