#!/usr/bin/env python3
"""CPU the simulator's own work costs per simulated second, with the daemon's traffic.

    python tools/bench_sim.py [--seconds 20] [--feedback-ms 10] [--json]

Runs the in-process co-simulation (daemon and simulator on one virtual bus, in
virtual time, scenario ``paper_r10_10_10_s02``, compensated from 2 s) and times,
with ``time.process_time``, everything the simulator does for the daemon: its
periodic ticks (arm, master, truth), the command frames it receives
(``on_record``) and the navigation it sends. The bus and the event loop are
shared with the daemon in-process and are not counted. Run it against another
tree (``PYTHONPATH=<tree> python tools/bench_sim.py``) to compare versions: it
only wraps :class:`~orion_daemon.sim.can_sim.CanSimulator` methods both have.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

from orion_daemon.sim import can_sim
from orion_daemon.sim.cosim import run_cosim
from orion_daemon.sim.scenario import load_scenario

try:
    from orion_daemon.config.load import load_config
except ImportError:  # a tree from before the package layout, to compare against
    from orion_daemon.config import load_config  # type: ignore[attr-defined,no-redef]

#: The tree whose simulator is measured (its config, scenario and code).
REPO = Path(can_sim.__file__).resolve().parents[2]
SCENARIO = "paper_r10_10_10_s02.yaml"
SCENARIO_DIRS = (REPO / "orion_daemon" / "sim" / "scenarios", REPO / "tools" / "scenarios")
WRAPPED = ("arm_tick", "master_tick", "truth_tick", "on_record", "send_nav")


def wrap(spent: dict[str, float]) -> None:
    """Accumulate the process time of each WRAPPED simulator method into ``spent``."""
    for name in WRAPPED:
        original: Callable[..., Any] = getattr(can_sim.CanSimulator, name)

        def timed(*args: Any, _f: Callable[..., Any] = original, _n: str = name) -> Any:
            t0 = time.process_time()
            try:
                return _f(*args)
            finally:
                spent[_n] += time.process_time() - t0

        setattr(can_sim.CanSimulator, name, timed)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--seconds", type=float, default=20.0, help="virtual seconds (default 20)")
    p.add_argument("--feedback-ms", type=float, default=10.0, help="master/feedback period, ms")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    args = p.parse_args(argv)
    cfg = load_config(REPO / "hwconfig" / "orion7p.yaml")
    period = args.feedback_ms / 1000.0
    can = dataclasses.replace(
        cfg.can,
        master=dataclasses.replace(cfg.can.master, period_s=period),
        feedback=dataclasses.replace(cfg.can.feedback, period_s=period),
    )
    cfg = dataclasses.replace(cfg, can=can)
    scenario = load_scenario(next(d / SCENARIO for d in SCENARIO_DIRS if (d / SCENARIO).is_file()))
    spent = dict.fromkeys(WRAPPED, 0.0)
    wrap(spent)
    result = run_cosim(cfg, scenario, controller="ours", duration_s=args.seconds, engage_at_s=2.0)
    total = sum(spent.values())
    out = {
        "tree": str(REPO),
        "seconds": args.seconds,
        "feedback_ms": args.feedback_ms,
        "sim_ms_per_s": round(1e3 * total / args.seconds, 3),
        "by_part_ms_per_s": {k: round(1e3 * v / args.seconds, 3) for k, v in spent.items()},
        "deviation_rms_cm": [round(x, 3) for x in result.deviation().rms_cm],
    }
    if args.json:
        print(json.dumps(out))
    else:
        print(
            f"{out['tree']}: simulator {out['sim_ms_per_s']} ms per simulated s"
            f" ({out['by_part_ms_per_s']}); tip RMS {out['deviation_rms_cm']} cm"
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
