"""Fault figures: ticks to detection, to the safe state, to rest; the command step at recovery.

Runs each fault scenario of ``tests/faults.py`` on the in-process daemon
(virtual bus, virtual clock: the figures count command ticks and do not
depend on the machine's load) and prints one JSON object per fault::

    .venv/bin/python tools/fault_figures.py [--json]

Targets (issue 10): ``detect_ticks <= timeout_ticks`` (+1: the tick that
notices), ``safe_ticks <= 2``, ``recovery_step_vdt <= 1`` (largest joint
change per command set after the fault ends, in ticks of that joint's
velocity limit; ``recovery_step_wire_vdt`` is the same on the wire, with its
0.0002 rad quantum). ``exit_s`` is virtual time from the stop request to the
daemon's end; ``max_dv_adt`` the largest per-tick velocity change of the stop
in ticks of acceleration limit.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import sys
from pathlib import Path
from typing import Any

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from orion_daemon.runtime.logs import configure_logging
from tests import faults


async def collect() -> list[dict[str, Any]]:
    out: list[dict[str, Any]] = []
    fig, _ = await faults.stuck_master("ff-stuck")
    out.append(fig.as_dict())
    for role in ("master_a", "master_b", "master_aux"):
        fig, _ = await faults.missing_frame(f"ff-miss-{role}", role)
        out.append(fig.as_dict())
    fig, _ = await faults.deadman_bypass("ff-dm-b")
    out.append(fig.as_dict())
    fig, _ = await faults.deadman_compensated("ff-dm-c")
    out.append(fig.as_dict())
    for comp in (False, True):
        fig, _, left = await faults.link_down(f"ff-link-{comp}", compensated=comp)
        out.append({**fig.as_dict(), "faults_left": left})
    fig, _, ended = await faults.stop_request("ff-stop")
    out.append({**fig.as_dict(), "ended": ended})
    return out


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--json", action="store_true", help="one JSON document instead of lines")
    args = p.parse_args()
    configure_logging("error")
    figures = asyncio.run(collect())
    if args.json:
        print(json.dumps({"faults": figures}, indent=1))
    else:
        for f in figures:
            print(json.dumps(f))
    return 0


if __name__ == "__main__":
    sys.exit(main())
