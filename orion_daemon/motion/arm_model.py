"""The arm's pinocchio model, loaded from its URDF and checked against the configuration.

Apart from :mod:`~orion_daemon.motion.kinematics` so that the start-up check
(``main``'s cross-check of the DBC and URDF) reads as one job: any mismatch is
one :class:`~orion_daemon.core.errors.ConfigError` naming the file.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import pinocchio as pin

from orion_daemon.core.errors import ConfigError


def load_arm_model(urdf_path: Path, joint_names: Sequence[str], tool_frame: str) -> pin.Model:
    """Build the arm model from a URDF and check it against the configured names.

    The URDF's actuated joints must be exactly ``joint_names`` in that order,
    each with one configuration coordinate; ``tool_frame`` must be a frame of
    the model. Any problem is one :class:`ConfigError` naming the file.
    """
    source = str(urdf_path)
    if not urdf_path.is_file():
        raise ConfigError(f"{source}: cannot read URDF: no such file")
    try:
        model = pin.buildModelFromUrdf(source)
    except (RuntimeError, ValueError, OSError) as exc:
        detail = " ".join(str(exc).split()) or type(exc).__name__
        raise ConfigError(f"{source}: not a valid URDF: {detail}") from None
    urdf_joints = [str(model.names[i]) for i in range(1, model.njoints)]
    wanted = [str(n) for n in joint_names]
    if urdf_joints != wanted:
        raise ConfigError(
            f"{source}: joints do not match the config: joints in URDF: {urdf_joints}, "
            f"config names: {wanted}"
        )
    if model.nq != len(wanted) or model.nv != len(wanted):
        multi = [str(model.names[i]) for i in range(1, model.njoints) if model.joints[i].nq != 1]
        raise ConfigError(
            f"{source}: every joint needs one coordinate (revolute/prismatic); "
            f"joints with more: {multi}"
        )
    if not model.existFrame(tool_frame):
        frames = [str(f.name) for f in model.frames]
        raise ConfigError(f"{source}: no tool frame {tool_frame!r}; frames in URDF: {frames}")
    return model
