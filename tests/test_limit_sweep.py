"""The output stage is stable for any consistent set of joint limits, not only the shipped ones.

A speed loop that is stable on the shipped limits can limit-cycle when the
limits change (raising the velocity limits ×3 with the old working pose made
both controllers oscillate: 20/20/0 @ 20 cm/s, ours 8.5/7.2/2.6 ->
12.6/4.5/5.6 cm). Faster limits, scaled consistently (velocity, acceleration
and jerk together, and the plant's servo speed with them), can only help a
stable loop: the deviation at ×3 must not exceed the deviation at ×1, and the
calibrated (faster) profile must not be worse than the mock-up.
"""

from __future__ import annotations

import dataclasses

import pytest

from orion_daemon.config.model import Config
from orion_daemon.sim.cosim import Controller, paper_controller, run_cosim
from orion_daemon.sim.paths import SCENARIOS
from orion_daemon.sim.plant import PlantParams
from orion_daemon.sim.profile import load_profile_config, load_profile_plant, profile_scenario
from orion_daemon.sim.scenario import load_scenario

SCENARIO = SCENARIOS / "paper_r20_20_00_s20.yaml"
DURATION_S = 20.0  # three quarters of a period after engaging at 2 s


def _scaled(factor: float, accel_too: bool = True) -> tuple[Config, PlantParams]:
    cfg = load_profile_config("mockup")
    plant = load_profile_plant("mockup")
    a = factor if accel_too else 1.0
    joints = tuple(
        dataclasses.replace(
            j, velocity=j.velocity * factor, acceleration=j.acceleration * a, jerk=j.jerk * a
        )
        for j in cfg.arm.joints
    )
    cfg = dataclasses.replace(cfg, arm=dataclasses.replace(cfg.arm, joints=joints))
    plant = dataclasses.replace(
        plant,
        joints=tuple(
            dataclasses.replace(j, max_velocity=j.max_velocity * factor) for j in plant.joints
        ),
    )
    return cfg, plant


def _rms(cfg: Config, plant: PlantParams, controller: str, profile: str = "mockup") -> float:
    scenario = profile_scenario(profile, load_scenario(SCENARIO))  # type: ignore[arg-type]
    ctl: Controller = paper_controller() if controller == "paper" else "ours"
    res = run_cosim(cfg, scenario, controller=ctl, duration_s=DURATION_S, plant_params=plant)
    assert res.engage is not None
    assert res.engage.ok
    assert res.daemon_snapshot["predictor"]["trajectory_errors"] == 0
    return res.deviation().rms_norm_cm


@pytest.mark.parametrize("controller", ["ours", "paper"])
def test_faster_limits_never_make_it_worse(controller: str) -> None:
    rms = {f: _rms(*_scaled(f), controller) for f in (0.5, 1.0, 3.0)}
    assert rms[3.0] <= rms[1.0], rms
    # the case that limit-cycled: velocity ×3, acceleration and jerk as shipped
    fast_v = _rms(*_scaled(3.0, accel_too=False), controller)
    assert fast_v <= rms[1.0], (fast_v, rms)


@pytest.mark.parametrize("controller", ["ours", "paper"])
def test_calibrated_limits_are_stable(controller: str) -> None:
    mockup = _rms(*_scaled(1.0), controller)
    dfki = _rms(load_profile_config("dfki"), load_profile_plant("dfki"), controller, "dfki")
    assert dfki <= mockup, (dfki, mockup)
