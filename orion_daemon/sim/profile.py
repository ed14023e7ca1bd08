"""Plant profiles: which simulated arm (and which arm limits) a co-simulation runs against.

Two arms are modelled:

* ``mockup`` — ``hwconfig/sim_plant.yaml`` with ``hwconfig/orion7p.yaml`` as
  shipped: the conservative profile (the mock-up's planning velocity limits,
  a slow literature-guess servo). Every tuning of ``ours`` is judged on it.
* ``dfki`` — ``hwconfig/sim_plant_dfki.yaml`` with the arm limits of
  ``hwconfig/orion7p_dfki.yaml``: the plant calibrated (``tools/calibrate_plant.py``)
  so that the seed paper's method reproduces the paper's Table I, i.e. the arm
  the paper measured on.

``orion7p_dfki.yaml`` is an *overlay*: it holds only ``arm.joints`` (the
planning limits that match the faster calibrated arm) and ``testbed_nav``
(the gantry's position readout, :class:`TestbedNav`); everything else —
URDF, mount, CAN, tasks and the compensation tuning — is read from the
shipped ``orion7p.yaml``, so the two profiles can never drift apart in
anything but the arm. The overlay must name the same joints in the same order.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from pathlib import Path
from typing import Literal

from orion_daemon.config.limits import JointLimit
from orion_daemon.config.load import load_config
from orion_daemon.config.model import Config
from orion_daemon.config.schema import check_range, load_dataclass, read_yaml
from orion_daemon.core.errors import ConfigError
from orion_daemon.sim.paths import HWCONFIG
from orion_daemon.sim.plant import PlantParams, load_plant_params
from orion_daemon.sim.scenario import Scenario

ProfileName = Literal["mockup", "dfki"]
PROFILES: tuple[ProfileName, ...] = ("mockup", "dfki")


@dataclass(frozen=True, slots=True)
class ProfileFiles:
    """The files a profile is made of (``arm_overlay`` None: the shipped limits)."""

    plant: Path
    hwconfig: Path
    arm_overlay: Path | None


PROFILE_FILES: dict[ProfileName, ProfileFiles] = {
    "mockup": ProfileFiles(HWCONFIG / "sim_plant.yaml", HWCONFIG / "orion7p.yaml", None),
    "dfki": ProfileFiles(
        HWCONFIG / "sim_plant_dfki.yaml",
        HWCONFIG / "orion7p.yaml",
        HWCONFIG / "orion7p_dfki.yaml",
    ),
}


@dataclass(frozen=True, slots=True)
class _ArmOverlay:
    joints: tuple[JointLimit, ...]


@dataclass(frozen=True, slots=True)
class TestbedNav:
    """The testbed's own position source, replacing the scenarios' navigation noise.

    The DFKI gantry reports its position from its own axis encoders, far more
    precisely than the acoustic/inertial navigation the scenarios model
    (σ 3 mm): a property of the testbed, the same for every row.
    """

    sigma_position_m: float

    def check(self) -> None:
        check_range("sigma_position_m", self.sigma_position_m, 0.0, 1.0, "m")


@dataclass(frozen=True, slots=True)
class _Overlay:
    arm: _ArmOverlay
    testbed_nav: TestbedNav | None = None


def _read_overlay(path: Path) -> _Overlay:
    return load_dataclass(_Overlay, read_yaml(path), str(path))


def apply_arm_overlay(cfg: Config, path: Path) -> Config:
    """``cfg`` with its joint limits replaced by those of the overlay file ``path``."""
    overlay = _read_overlay(path)
    names = tuple(j.name for j in overlay.arm.joints)
    if names != cfg.arm.joint_names:
        raise ConfigError(
            f"{path}: arm.joints: got {list(names)}, expected the joints of "
            f"{cfg.source} in its order: {list(cfg.arm.joint_names)}"
        )
    arm = dataclasses.replace(cfg.arm, joints=overlay.arm.joints)
    arm.check()  # home must stay inside the (possibly narrower) limits
    return dataclasses.replace(cfg, arm=arm)


def load_profile_config(name: ProfileName) -> Config:
    """The daemon configuration of profile ``name`` (shipped config + arm overlay)."""
    files = PROFILE_FILES[name]
    cfg = load_config(files.hwconfig)
    if files.arm_overlay is not None:
        cfg = apply_arm_overlay(cfg, files.arm_overlay)
    return cfg


def load_profile_plant(name: ProfileName) -> PlantParams:
    """The simulated arm of profile ``name``."""
    return load_plant_params(PROFILE_FILES[name].plant)


def profile_scenario(name: ProfileName, scenario: Scenario) -> Scenario:
    """``scenario`` as run on profile ``name`` (the testbed's position source, if it has one)."""
    overlay_path = PROFILE_FILES[name].arm_overlay
    if overlay_path is None:
        return scenario
    tb = _read_overlay(overlay_path).testbed_nav
    if tb is None:
        return scenario
    nav = dataclasses.replace(scenario.nav, sigma_position_m=tb.sigma_position_m)
    return dataclasses.replace(scenario, nav=nav)


__all__ = [
    "PROFILES",
    "PROFILE_FILES",
    "ProfileName",
    "apply_arm_overlay",
    "load_profile_config",
    "load_profile_plant",
    "profile_scenario",
]
