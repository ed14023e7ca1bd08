#!/usr/bin/env python3
"""Regenerate the replay regression fixture: a recorded, compensated co-simulation.

    python tools/make_replay_fixture.py [-o tests/data/cosim_paper_r10_comp.log]
        [--scenario orion_daemon/sim/scenarios/paper_r10_10_10_s02.yaml] [--duration 8] [--engage 2]

Runs the daemon (hardware config as shipped) against the simulator in virtual
time with a recorder on the same virtual buses, compensation engaged at
``--engage`` seconds, and writes every frame of both buses to one candump log,
stamped ``1700000000 + virtual time`` (the daemon started at 1700000000.000000)
and named ``can0``/``can1`` as on the vehicle. Replaying it with
``--origin 1700000000`` reproduces every command frame exactly
(tests/test_record_replay.py); after a deliberate change of the daemon's
output, regenerate it and commit the new log with the change.
"""

from __future__ import annotations

import argparse
import logging
import sys
from pathlib import Path

import structlog

from orion_daemon.sim.paths import SCENARIOS

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from orion_daemon.config.load import load_config
from orion_daemon.replay.log import FIXTURE_EPOCH
from orion_daemon.sim.fixture import record_cosim
from orion_daemon.sim.scenario import load_scenario

DEFAULT_OUT = REPO / "tests" / "data" / "cosim_paper_r10_comp.log"
DEFAULT_SCENARIO = SCENARIOS / "paper_r10_10_10_s02.yaml"


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("-o", "--output", type=Path, default=DEFAULT_OUT)
    p.add_argument("--config", type=Path, default=REPO / "hwconfig" / "orion7p.yaml")
    p.add_argument("--scenario", type=Path, default=DEFAULT_SCENARIO)
    p.add_argument("--duration", type=float, default=8.0, help="virtual seconds (default 8)")
    p.add_argument("--engage", type=float, default=2.0, help="engage compensation at (s)")
    args = p.parse_args(argv)
    structlog.configure(wrapper_class=structlog.make_filtering_bound_logger(logging.WARNING))
    cfg = load_config(args.config)
    scenario = load_scenario(args.scenario)
    args.output.parent.mkdir(parents=True, exist_ok=True)
    result = record_cosim(
        cfg, scenario, args.output, duration_s=args.duration, engage_at_s=args.engage
    )
    if result.engage is None or not result.engage.ok:
        print(f"error: compensation was not engaged: {result.engage}", file=sys.stderr)
        return 1
    lines = sum(1 for _ in args.output.open())
    size_kb = args.output.stat().st_size / 1024
    print(
        f"wrote {args.output} ({lines} frames, {size_kb:.0f} KB): {scenario.name}, "
        f"{args.duration:g} s, compensated from {args.engage:g} s, daemon started at "
        f"{FIXTURE_EPOCH:.0f}; deviation {result.deviation().rms_norm_cm:.3f} cm RMS"
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
