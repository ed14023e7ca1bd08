"""CPU cost of the workspace margin walk, as the daemon spends it per status tick.

    .venv/bin/python tools/bench_margin.py     # prints one JSON object

Process CPU time (not wall time), so other load on the machine inflates it
less; still, measure on a quiet machine for the figures that count.
"""

from __future__ import annotations

import json
import statistics
import sys
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

import numpy as np

from orion_daemon.config.load import load_config
from orion_daemon.motion.compensation import pose6_to_se3
from orion_daemon.motion.kinematics import arm_kinematics
from orion_daemon.motion.margin import IncrementalMargin, workspace_margin
from orion_daemon.runtime.daemon import MARGIN_STEPS_PER_TICK


def main() -> int:
    cfg = load_config(REPO / "hwconfig" / "orion7p.yaml")
    kin = arm_kinematics(cfg)
    mount = pose6_to_se3((*cfg.arm.mount.xyz, *cfg.arm.mount.rpy))
    q = np.array([0.1, 0.8, -0.9, 0.0, 0.4, 0.0])
    inc = IncrementalMargin(kin, mount)
    per_tick: list[float] = []
    ticks_to_complete = None
    for tick in range(400):
        t0 = time.process_time()
        inc.advance(q, MARGIN_STEPS_PER_TICK)
        per_tick.append(time.process_time() - t0)
        if ticks_to_complete is None and inc.margin is not None:
            ticks_to_complete = tick + 1
    full: list[float] = []
    for _ in range(10):
        t0 = time.process_time()
        workspace_margin(kin, q, mount)
        full.append(time.process_time() - t0)
    per_tick.sort()
    print(json.dumps({
        "steps_per_tick": MARGIN_STEPS_PER_TICK,
        "tick_cpu_ms": {"p50": round(1e3 * statistics.median(per_tick), 3),
                        "p99": round(1e3 * per_tick[int(0.99 * len(per_tick))], 3),
                        "max": round(1e3 * per_tick[-1], 3)},
        "ticks_per_complete_margin": ticks_to_complete,
        "full_margin_cpu_ms_median": round(1e3 * statistics.median(full), 2),
    }))  # fmt: skip
    return 0


if __name__ == "__main__":
    sys.exit(main())
