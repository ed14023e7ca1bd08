"""Where the simulator's data lives: package data, so a non-editable install has it too.

``orion_daemon/hwconfig`` is the top-level ``hwconfig/`` of a checkout (a link
in the source tree, copied into the wheel): the reference hardware
configuration, DBC, URDF and plant profiles. The scenarios are package data of
:mod:`orion_daemon.sim`.
"""

from __future__ import annotations

from pathlib import Path

_PACKAGE = Path(__file__).resolve().parent.parent
HWCONFIG = _PACKAGE / "hwconfig"
SCENARIOS = Path(__file__).resolve().parent / "scenarios"
DEFAULT_CONFIG = HWCONFIG / "orion7p.yaml"
DEFAULT_PLANT = HWCONFIG / "sim_plant.yaml"
