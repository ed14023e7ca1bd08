"""The simulated vehicle's station keeping on COMP_MARGIN (orion_daemon/sim/station_keeping.py)."""

from __future__ import annotations

import dataclasses
import json
from typing import Any

import numpy as np
import pytest

from orion_daemon.config.load import load_config
from orion_daemon.core.errors import ConfigError
from orion_daemon.core.records import MarginRecord
from orion_daemon.runtime.clock import VirtualClock
from orion_daemon.sim.can_sim import CanSimulator
from orion_daemon.sim.cosim import run_cosim
from orion_daemon.sim.main import main as sim_main
from orion_daemon.sim.paths import DEFAULT_CONFIG, DEFAULT_PLANT, SCENARIOS
from orion_daemon.sim.plant import load_plant_params
from orion_daemon.sim.scenario import load_scenario, scenario_from_dict
from orion_daemon.sim.station_keeping import (
    NO_MARGIN,
    StationKeeper,
    StationKeepingParams,
    StationKeptMotion,
)
from orion_daemon.sim.vehicle import SumOfSines

DRIFT = SCENARIOS / "drift_station_keeping.yaml"
PARAMS = StationKeepingParams()


def _run(
    keeper: StationKeeper, c: tuple[float, float, float] | None, t_frames: float, t_end: float
) -> tuple[np.ndarray, np.ndarray]:
    """Margin frames at 10 Hz until ``t_frames``; offset and velocity every 5 ms until ``t_end``.

    The state is asked for before each frame, as the simulator does (its nav reads ahead).
    """
    o, v = [], []
    for i in range(round(t_end / 0.005)):
        t = i * 0.005
        state = keeper.state(t)
        o.append(state[0])
        v.append(state[1])
        if i % 20 == 0 and t < t_frames:
            keeper.on_margin(t, None if c is None else np.asarray(c, dtype=np.float64))
    return np.array(o), np.array(v)


@pytest.mark.parametrize("sign", [1.0, -1.0])
def test_moves_along_the_correction_within_its_bounds(sign: float) -> None:
    keeper = StationKeeper(PARAMS)
    o, v = _run(keeper, (sign * 0.5, 0.0, 0.0), 30.0, 30.0)
    assert sign * o[-1, 0] > 0.3  # well on its way towards the leash
    assert np.all(sign * np.diff(o[:, 0]) >= -1e-12)  # never back against the correction
    np.testing.assert_array_equal(o[:, 1:], 0.0)
    speed = np.linalg.norm(v, axis=1)
    assert speed.max() <= PARAMS.max_speed_mps + 1e-12
    assert speed.max() > 0.9 * PARAMS.max_speed_mps  # the bound is what limits it
    acc = np.linalg.norm(np.diff(v, axis=0), axis=1) / 0.005
    assert acc.max() <= PARAMS.max_accel_mps2 * (1 + 1e-9)
    # nothing moves before the first frame has acted
    assert np.all(o[: int(PARAMS.delay_s / 0.005)] == 0.0)


def test_the_setpoint_stays_on_its_leash() -> None:
    keeper = StationKeeper(dataclasses.replace(PARAMS, max_offset_m=0.1))
    o, _ = _run(keeper, (0.0, -0.3, 0.0), 40.0, 40.0)
    np.testing.assert_allclose(keeper.setpoint(), [0.0, -0.1, 0.0])
    assert o[:, 1].min() >= -0.1 - 1e-3  # first order: settles onto it, no big overshoot
    assert o[-1, 1] == pytest.approx(-0.1, abs=2e-3)


def test_the_setpoint_leads_the_vehicle_by_at_most_max_lead() -> None:
    keeper = StationKeeper(PARAMS)
    leads = []
    for i in range(2000):  # 20 s of a large correction: the speed bound holds the vehicle back
        t = i * 0.01
        o, _ = keeper.state(t)
        leads.append(keeper.setpoint() - o)
        if i % 10 == 0:
            keeper.on_margin(t, np.array([0.4, 0.0, 0.0]))
    lead = np.array(leads)
    assert lead[:, 0].max() > 0.9 * PARAMS.max_lead_m  # it does run ahead ...
    assert lead[:, 0].max() <= PARAMS.max_lead_m + 1e-3  # ... but no further (one step's motion)


@pytest.mark.parametrize("hold", [True, False])
def test_frames_while_saturated_hold_the_setpoint(hold: bool) -> None:
    keeper = StationKeeper(dataclasses.replace(PARAMS, hold_when_saturated=hold))
    for i in range(100):
        t = i * 0.1
        keeper.state(t)
        keeper.on_margin(t, np.array([0.3, 0.0, 0.0]), saturated=True)
    o, _ = keeper.state(10.0)
    if hold:
        assert np.all(o == 0.0)
        assert keeper.stats.saturated_frames == 100
    else:
        assert o[0] > 0.05


def test_a_correction_inside_the_deadband_does_nothing() -> None:
    keeper = StationKeeper(PARAMS)
    o, _ = _run(keeper, (0.009, -0.009, 0.005), 10.0, 10.0)
    assert np.all(o == 0.0)


def test_no_margin_and_no_frames_hold_still() -> None:
    keeper = StationKeeper(PARAMS)
    o, _ = _run(keeper, None, 0.0, 5.0)  # no frame at all
    assert np.all(o == 0.0)
    keeper = StationKeeper(PARAMS)
    o, _ = _run(keeper, None, 5.0, 5.0)  # frames that carry no margin
    assert np.all(o == 0.0)
    assert keeper.stats.no_margin_frames == 50


def test_the_setpoint_is_held_once_frames_time_out() -> None:
    keeper = StationKeeper(PARAMS)
    _run(keeper, (0.2, 0.0, 0.0), 1.95, 2.0)  # last frame at 1.9 s
    t_hold = 1.9 + PARAMS.delay_s + PARAMS.timeout_s
    keeper.state(t_hold + 0.05)
    s_held = keeper.setpoint()
    keeper.state(30.0)
    np.testing.assert_array_equal(keeper.setpoint(), s_held)
    assert 0.0 < s_held[0] < 0.2 * (t_hold + 0.1) / PARAMS.integral_time_s
    o, v = keeper.state(30.0)
    assert o[0] == pytest.approx(s_held[0], abs=1e-4)  # the vehicle settled on it
    assert abs(v[0]) < 1e-4


def test_pose_is_the_base_motion_plus_the_offset() -> None:
    base = SumOfSines([(0, 0.1, 0.5, 0.0), (5, 0.3, 0.3, 0.0)])
    keeper = StationKeeper(PARAMS)
    motion = StationKeptMotion(base, keeper)
    rec = MarginRecord(0.0, (0.2, 0.2, 0.2), (0.0, 0.1, 0.0), closest=2, counter=0)
    for t in np.arange(0.0, 10.0, 0.1):
        motion.pose(float(t))
        motion.on_margin(float(t), dataclasses.replace(rec, t=float(t)))
    t = 7.123
    o, _ = keeper.state(t)
    np.testing.assert_allclose(motion.pose(t)[:3], base.pose(t)[:3] + o)
    np.testing.assert_array_equal(motion.pose(t)[3:], base.pose(t)[3:])
    # the correction is in the vehicle frame: yawed, +y of the vehicle is partly -x of the world
    assert o[1] > 0.0
    assert o[0] < 0.0
    h = 1e-4
    fd = (motion.pose(t + h) - motion.pose(t - h)) / (2 * h)
    np.testing.assert_allclose(motion.velocity(t), fd, atol=1e-6)
    # a frame without a margin stops the integral as a timeout does
    motion.on_margin(10.0, dataclasses.replace(rec, t=10.0, closest=NO_MARGIN))
    assert keeper.stats.no_margin_frames == 1


# ---------------------------------------------------------------- scenario key
def _drift_data(**station_keeping: Any) -> dict[str, Any]:
    import yaml

    data: dict[str, Any] = yaml.safe_load(DRIFT.read_text())
    data["station_keeping"] = station_keeping
    return data


def test_scenario_key_loads_and_defaults() -> None:
    s = scenario_from_dict(_drift_data(enabled=True, max_speed_mps=0.03), "t.yaml")
    assert s.station_keeping == dataclasses.replace(PARAMS, max_speed_mps=0.03)
    assert load_scenario(DRIFT).station_keeping is None


@pytest.mark.parametrize(
    ("key", "value", "named"),
    [
        ("max_speed_mps", 5.0, "station_keeping.max_speed_mps"),
        ("enabled", "yes", "station_keeping.enabled"),
        ("speed", 0.05, "station_keeping.speed"),
        ("timeout_s", 0.0, "station_keeping.timeout_s"),
        ("integral_time_s", -1.0, "station_keeping.integral_time_s"),
    ],
)
def test_scenario_key_is_validated(key: str, value: object, named: str) -> None:
    with pytest.raises(ConfigError, match=named.replace(".", r"\.")):
        scenario_from_dict(_drift_data(**{key: value}), "t.yaml")


# ---------------------------------------------------------------- in the simulator
def test_disabled_leaves_the_scenario_motion_alone() -> None:
    cfg = load_config(DEFAULT_CONFIG)
    plant = load_plant_params(DEFAULT_PLANT)
    scenario = load_scenario(DRIFT)
    off = CanSimulator(
        cfg, scenario, plant, VirtualClock(), station_keeping=StationKeepingParams(enabled=False)
    )
    assert off.keeper is None
    on = CanSimulator(cfg, scenario, plant, VirtualClock(), station_keeping=PARAMS)
    assert on.keeper is not None
    np.testing.assert_array_equal(off.motion.pose(3.0), on.motion.pose(3.0))  # nothing heard yet


def test_cosim_offset_responds_to_comp_margin() -> None:
    cfg = load_config(DEFAULT_CONFIG)
    scenario = load_scenario(DRIFT)
    res = run_cosim(cfg, scenario, controller="ours", duration_s=12.0, station_keeping=PARAMS)
    c = res.coupling
    assert c is not None
    valid = c.closest != NO_MARGIN
    assert np.any(valid)
    assert not np.all(valid)  # the first margin takes a while to build
    t_first = float(c.margin_t[valid][0])
    before = c.offset_t < t_first + PARAMS.delay_s
    assert np.all(c.offset_m[before] == 0.0)
    # the vehicle moved along the correction it was told (attitude is within a few degrees)
    corr = c.correction_m[valid]
    axis = int(np.argmax(np.abs(corr).mean(axis=0)))
    moved = c.offset_m[-1]
    assert abs(moved[axis]) > 0.02
    assert np.sign(moved[axis]) == np.sign(corr[:, axis].mean())
    speed = np.linalg.norm(np.diff(c.offset_m, axis=0), axis=1) / np.diff(c.offset_t)
    assert speed.max() <= PARAMS.max_speed_mps + 1e-9
    # the truth the simulator logged is the drifting motion plus the offset
    off = run_cosim(
        cfg, scenario, controller="ours", duration_s=12.0,
        station_keeping=StationKeepingParams(enabled=False),
    )  # fmt: skip
    assert off.coupling is not None
    assert len(off.coupling.offset_t) == 0
    k = int(np.searchsorted(res.log.t, 10.0))
    j = int(np.searchsorted(c.offset_t, res.log.t[k]))
    assert c.offset_t[j] == pytest.approx(res.log.t[k])
    np.testing.assert_allclose(
        res.log.vehicle_pose[k, :3] - off.log.vehicle_pose[k, :3], c.offset_m[j], atol=1e-9
    )
    with pytest.raises(ValueError, match="station keeping"):
        run_cosim(cfg, scenario, controller="oracle", duration_s=1.0, station_keeping=PARAMS)


def test_orion_sim_flag(capsys: pytest.CaptureFixture[str]) -> None:
    rc = sim_main(
        ["--scenario", "drift_station_keeping", "--inprocess", "--duration", "8", "--json",
         "--station-keeping"]
    )  # fmt: skip
    assert rc == 0
    out = json.loads(capsys.readouterr().out)
    ours = out["runs"]["ours"]["sim"]["station_keeping"]
    assert ours["frames"] > ours["no_margin_frames"] > 0
    # uncompensated, the daemon never holds the tool: every frame says "no margin"
    unc = out["runs"]["uncompensated"]["sim"]["station_keeping"]
    assert unc["frames"] == unc["no_margin_frames"] > 0
    assert unc["setpoint_m"] == [0.0, 0.0, 0.0]
    rc = sim_main(
        ["--scenario", "drift_station_keeping", "--inprocess", "--controller", "oracle",
         "--station-keeping"]
    )  # fmt: skip
    assert rc == 2
