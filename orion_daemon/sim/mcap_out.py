"""A simulated run's ground truth as MCAP, so a benchmark run opens in Foxglove.

Topics (JSON, one message per log sample, log time = scenario time in ns):

* ``/sim/truth``: ``vehicle_pose`` (world x y z roll pitch yaw), ``tool_pos``
  (world, m), ``tip_deviation_mm`` (tool minus its position at engagement,
  once engaged), ``q_true``, ``q_setpoint``, ``q_master`` (rad), ``cmd_mode``
  (the mode field of the last command, -1 before any), ``holding``;
* ``/sim/nav_fix``: every navigation fix as sent (measured time, position,
  attitude, ``outlier``).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from orion_daemon.can.mcap_log import McapJson
from orion_daemon.sim.simlog import SimLog

TRUTH_SCHEMA: dict[str, Any] = {"title": "orion.sim.Truth", "type": "object"}
FIX_SCHEMA: dict[str, Any] = {"title": "orion.sim.NavFix", "type": "object"}


def simlog_to_mcap(log: SimLog, path: Path, t_engage_s: float | None = None) -> dict[str, int]:
    """Write ``log`` to ``path``; messages per topic."""
    out = McapJson(path)
    try:
        i0 = None if t_engage_s is None else int(np.searchsorted(log.t, t_engage_s))
        for i, t in enumerate(log.t):
            msg: dict[str, Any] = {
                "vehicle_pose": log.vehicle_pose[i].tolist(),
                "tool_pos": log.tool_pos[i].tolist(),
                "q_true": log.q_true[i].tolist(),
                "q_setpoint": log.q_setpoint[i].tolist(),
                "q_master": log.q_master[i].tolist(),
                "cmd_mode": int(log.cmd_mode[i]),
                "holding": bool(log.holding[i]),
                "tip_deviation_mm": None,
            }
            if i0 is not None and i >= i0 and i0 < len(log.t):
                d = (log.tool_pos[i] - log.tool_pos[i0]) * 1000.0
                msg["tip_deviation_mm"] = {
                    "x": float(d[0]), "y": float(d[1]), "z": float(d[2]),
                    "norm": float(np.linalg.norm(d)),
                }  # fmt: skip
            out.write("/sim/truth", TRUTH_SCHEMA, float(t), msg)
        for j, t in enumerate(log.fix_t_measured):
            out.write(
                "/sim/nav_fix",
                FIX_SCHEMA,
                float(t),
                {
                    "position": log.fix_position[j].tolist(),
                    "attitude": log.fix_attitude[j].tolist(),
                    "outlier": bool(log.fix_outlier[j]),
                },
            )
    finally:
        out.close()
    return dict(out.counts)
