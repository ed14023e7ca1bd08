#!/usr/bin/env python3
"""What the simulated arm costs per simulated second, driven as the simulator drives it.

    python tools/bench_plant.py [--seconds 20] [--json]

Both plants run the same 100 Hz command stream (three command frames per 10 ms
period, as the daemon sends them: A, B and aux halves a few hundred µs apart)
and are read at each feedback tick (``--feedback-ms``, 10 by default; the vcan
tier's guest profile uses 20) and at each 100 Hz ground-truth tick:

* ``reference``: the plant stepped sub-step by sub-step in a Python loop
  (``tests/plant_reference.py``, the implementation before), advanced to every
  received frame as the simulator did;
* ``vectorised``: :class:`orion_daemon.sim.plant.ArmPlant`, commands scheduled
  at their arrival (``after_s``) and integrated once per tick.

Prints CPU milliseconds per simulated second (process time, median of
``--repeat`` runs) and their ratio; the two trajectories are checked to agree
(max link-angle difference printed). Figures are machine-dependent: compare the
two columns of one run, not runs on different machines.
"""

from __future__ import annotations

import argparse
import json
import math
import statistics
import sys
import time
from pathlib import Path
from typing import Any

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from orion_daemon.sim.plant import ArmPlant, load_plant_params  # noqa: E402
from tests.plant_reference import ReferenceArmPlant  # noqa: E402

WORK_POSE = (0.1, 0.5, -0.7, 0.0, 0.7, 0.0)
#: Offsets of the three command frames within a command period, s.
FRAME_OFFSETS = (0.0004, 0.0006, 0.0008)


def drive(
    plant: ArmPlant | ReferenceArmPlant, seconds: float, feedback_ms: int, scheduled: bool
) -> tuple[float, list[tuple[float, ...]]]:
    """CPU seconds to drive ``plant`` for ``seconds``, and its link angles per 10 ms."""
    truth: list[tuple[float, ...]] = []
    t_synced = 0.0
    started = time.process_time()
    for k in range(round(seconds * 100)):
        t = 0.01 * k
        q = tuple(q0 + 0.05 * math.sin(0.3 * (i + 1) * t) for i, q0 in enumerate(WORK_POSE))
        for offset in FRAME_OFFSETS:
            at = t + offset
            if scheduled and isinstance(plant, ArmPlant) and not plant.holds_after(at - t_synced):
                plant.command(q, 0.03, after_s=at - t_synced)
            else:
                plant.advance(at - t_synced)
                t_synced = at
                plant.command(q, 0.03)
        tick = t + 0.01
        plant.advance(tick - t_synced)  # the truth tick (and, when due, the feedback tick)
        t_synced = tick
        truth.append(plant.true_q())
        if (k + 1) % (feedback_ms // 10) == 0:
            plant.measured()
    return time.process_time() - started, truth


def bench(seconds: float, feedback_ms: int, repeat: int) -> dict[str, Any]:
    params = load_plant_params(REPO / "hwconfig" / "sim_plant.yaml")
    costs: dict[str, list[float]] = {"reference": [], "vectorised": []}
    diff = 0.0
    for _ in range(repeat):
        ref_s, ref = drive(ReferenceArmPlant(params, WORK_POSE, 0.03), seconds, feedback_ms, False)
        new_s, new = drive(ArmPlant(params, WORK_POSE, 0.03), seconds, feedback_ms, True)
        costs["reference"].append(ref_s)
        costs["vectorised"].append(new_s)
        pairs = zip(ref, new, strict=True)
        diff = max(diff, *(abs(a - b) for ra, rb in pairs for a, b in zip(ra, rb, strict=True)))
    out: dict[str, Any] = {"seconds": seconds, "feedback_ms": feedback_ms, "repeat": repeat}
    for name, values in costs.items():
        out[f"{name}_ms_per_s"] = round(1e3 * statistics.median(values) / seconds, 3)
    out["ratio"] = round(out["reference_ms_per_s"] / out["vectorised_ms_per_s"], 2)
    out["max_link_diff_rad"] = diff
    return out


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--seconds", type=float, default=20.0, help="simulated seconds (default 20)")
    p.add_argument("--repeat", type=int, default=3, help="runs per plant (default 3)")
    p.add_argument(
        "--feedback-ms", type=int, nargs="+", default=[10, 20], help="feedback periods, ms"
    )
    p.add_argument("--json", action="store_true", help="print one JSON object")
    args = p.parse_args(argv)
    runs = [bench(args.seconds, ms, args.repeat) for ms in args.feedback_ms]
    if args.json:
        print(json.dumps({"runs": runs}))
    else:
        for r in runs:
            print(
                f"feedback {r['feedback_ms']} ms: reference {r['reference_ms_per_s']} ms/s,"
                f" vectorised {r['vectorised_ms_per_s']} ms/s (x{r['ratio']}),"
                f" max link difference {r['max_link_diff_rad']:.1e} rad"
            )
    return 0


if __name__ == "__main__":
    sys.exit(main())
