"""Loading a hardware configuration: YAML in, a validated frozen :class:`Config` out.

Only the YAML is parsed here; the DBC and URDF it names are resolved relative
to the file and checked against it by the composition root
(:func:`orion_daemon.main.check_hardware`), which needs the CAN codec and the
kinematics. Any problem is one ``ConfigError`` naming file, key, value and
expectation.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

from orion_daemon.config.model import Config
from orion_daemon.config.schema import load_dataclass, read_yaml
from orion_daemon.core.errors import ConfigError


def _resolve(base: Path, p: Path) -> Path:
    return p if p.is_absolute() else (base / p)


def load_config(path: Path) -> Config:
    """Load and validate a hardware configuration file (its DBC and URDF are only located)."""
    path = Path(path)
    data = read_yaml(path)
    if isinstance(data, dict) and "source" in data:
        raise ConfigError(f"{path}: source: got {data['source']!r}, expected no such key")
    cfg = load_dataclass(Config, data, str(path))
    base = path.parent
    arm = dataclasses.replace(cfg.arm, urdf=_resolve(base, cfg.arm.urdf))
    can_cfg = dataclasses.replace(cfg.can, dbc=_resolve(base, cfg.can.dbc))
    cfg = dataclasses.replace(cfg, arm=arm, can=can_cfg, source=path)
    return cfg
