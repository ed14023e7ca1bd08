#!/usr/bin/env python3
"""Fit the simulated arm so that the seed paper's method reproduces the paper's Table I.

The paper measured its method (eq. 1 predictor, eq. 2 target, PD speed
controller) on the real Orion 7P at the DFKI gantry testbed; ``table_row`` in
each ``orion_daemon/sim/scenarios/paper_*.yaml`` holds its published RMS deviation x/y/z.
Our simulator runs the same method (``paper_controller()``, one μ/λ/gain set
for every row, ``PAPER_TUNED``) against a plant; this script varies the
*plant* — never the method, never a row — until the simulated deviations
match the published ones, and prints the per-cell ratios sim/Table I.

Usage (deterministic: the same command prints the same figures)::

    nice -n 10 .venv/bin/python tools/calibrate_plant.py                # check hwconfig/*_dfki.yaml
    nice -n 10 .venv/bin/python tools/calibrate_plant.py --profile mockup
    nice -n 10 .venv/bin/python tools/calibrate_plant.py --fit          # coordinate search
    nice -n 10 .venv/bin/python tools/calibrate_plant.py --set kp=12 --set vel_scale=2

Fitted parameters (one value for the whole arm or for one joint, never for a row;
see :class:`Candidate`):
servo gain ``kp`` (the shoulder's and the elbow's their own when set: ``shoulder_kp``,
``elbow_kp``), valve lag ``tau_s``, valve ``deadband``, a velocity-limit
scale ``vel_scale`` on the Orion 7P data-sheet limits (plant and planning
limits alike), the planning acceleration ``accel`` (jerk = 5 × accel, as the
shipped config) and the testbed's position noise ``nav_sigma_m`` (the gantry's
own readout replaces the scenarios' navigation noise). The objective is the
sum over the 24 cells of ``log(sim / Table I)²`` plus the same over the 8 row
sums (weight 2): a log error treats 2× too big and 2× too small alike, and
the row sums keep one bad axis from being traded against another.

``--q0 a,b,c,d,e,f`` tries another working pose for every row (the pose review);
``--json`` prints one JSON object (cells, ratios, counts) on stdout.

The paper's method is :func:`~orion_daemon.sim.cosim.paper_controller` as the
benchmark runs it (``PAPER_TUNED``, no IK rate bound: the paper had none).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import multiprocessing
import sys
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from orion_daemon.config.limits import JointLimit
from orion_daemon.config.model import Config
from orion_daemon.runtime.logs import configure_logging
from orion_daemon.sim.cosim import paper_controller, run_cosim
from orion_daemon.sim.paths import SCENARIOS
from orion_daemon.sim.plant import PlantParams
from orion_daemon.sim.profile import (
    PROFILES,
    ProfileName,
    load_profile_config,
    load_profile_plant,
    profile_scenario,
)
from orion_daemon.sim.scenario import load_scenario

TABLE1 = (
    "paper_r10_10_10_s02",
    "paper_r10_10_10_s05",
    "paper_r10_10_10_s10",
    "paper_r20_20_00_s05",
    "paper_r20_20_00_s10",
    "paper_r20_20_00_s20",
    "paper_r20_20_10_s05",
    "paper_r20_20_10_s10",
)
AXES = ("x", "y", "z")
#: Orion 7P data-sheet velocity limits, rad/s (orion7p-facts.md), the base of ``vel_scale``.
DATASHEET_VELOCITY = (0.17, 0.17, 0.15, 0.25, 0.30, 0.15)
CELL_TOL = 0.30
ROW_TOL = 0.20


@dataclasses.dataclass(frozen=True)
class Candidate:
    """One plant hypothesis: every value applies to the whole arm or one joint (no per-row knob)."""

    kp: float = 5.0
    tau_s: float = 0.1
    deadband: float = 0.01
    vel_scale: float = 1.0
    accel: float = 0.6
    #: Position noise of the testbed's position source (the gantry's own readout), m.
    nav_sigma_m: float = 0.003
    #: Servo gains of the shoulder and the elbow, 1/s (0: ``kp``). Per joint, not per
    #: row: at the working pose the shoulder carries the tip's z, the elbow (with the
    #: pitch joint) its x, so the two are told apart by the z and x columns.
    shoulder_kp: float = 0.0
    elbow_kp: float = 0.0

    def with_(self, **kw: float) -> Candidate:
        return dataclasses.replace(self, **kw)


def build(c: Candidate, base: ProfileName = "mockup") -> tuple[Config, PlantParams]:
    """The daemon config and the plant of candidate ``c`` (built on ``base``'s files)."""
    cfg = load_profile_config(base)
    plant = load_profile_plant(base)
    own_kp = {"shoulder": c.shoulder_kp, "elbow": c.elbow_kp}
    joints = tuple(
        dataclasses.replace(
            j,
            kp=own_kp.get(j.name) or c.kp,
            tau_s=c.tau_s,
            deadband=c.deadband,
            max_velocity=v * c.vel_scale,
        )
        for j, v in zip(plant.joints, DATASHEET_VELOCITY, strict=True)
    )
    plant = dataclasses.replace(plant, joints=joints)
    limits = tuple(
        JointLimit(
            name=j.name,
            min=j.min,
            max=j.max,
            velocity=v * c.vel_scale,
            acceleration=c.accel * (4.0 / 3.0 if j.name in ("roll", "pitch") else 1.0),
            jerk=5.0 * c.accel * (4.0 / 3.0 if j.name in ("roll", "pitch") else 1.0),
        )
        for j, v in zip(cfg.arm.joints, DATASHEET_VELOCITY, strict=True)
    )
    cfg = dataclasses.replace(cfg, arm=dataclasses.replace(cfg.arm, joints=limits))
    return cfg, plant


@dataclasses.dataclass(frozen=True)
class Job:
    scenario: str
    candidate: Candidate | None  # None: the profile's files as they are
    profile: ProfileName
    duration_s: float | None
    q0: tuple[float, ...] | None = None


def run_job(job: Job) -> tuple[float, float, float]:
    configure_logging("warning")
    if job.candidate is None:
        cfg, plant = load_profile_config(job.profile), load_profile_plant(job.profile)
    else:
        cfg, plant = build(job.candidate)
    scenario = profile_scenario(job.profile, load_scenario(SCENARIOS / f"{job.scenario}.yaml"))
    if job.candidate is not None:
        nav = dataclasses.replace(scenario.nav, sigma_position_m=job.candidate.nav_sigma_m)
        scenario = dataclasses.replace(scenario, nav=nav)
    if job.q0 is not None:
        scenario = dataclasses.replace(
            scenario, master=dataclasses.replace(scenario.master, q0=job.q0)
        )
    res = run_cosim(
        cfg,
        scenario,
        controller=paper_controller(),
        duration_s=job.duration_s,
        plant_params=plant,
    )
    rms = res.deviation().rms_cm
    return (rms[0], rms[1], rms[2])


def evaluate(jobs_of: Sequence[Job], pool: Any | None) -> list[tuple[float, float, float]]:
    if pool is None:
        return [run_job(j) for j in jobs_of]
    return list(pool.map(run_job, jobs_of, chunksize=1))


def published() -> dict[str, tuple[float, float, float]]:
    out = {}
    for name in TABLE1:
        tr = load_scenario(SCENARIOS / f"{name}.yaml").table_row
        assert tr is not None, name
        out[name] = tr.deviation_cm
    return out


def score(sim: dict[str, tuple[float, float, float]]) -> dict[str, Any]:
    """Ratios sim / Table I per cell and per row sum, the counts and the objective."""
    pub = published()
    cells: list[dict[str, Any]] = []
    rows: list[dict[str, Any]] = []
    obj = 0.0
    for name in TABLE1:
        for k, axis in enumerate(AXES):
            r = sim[name][k] / pub[name][k]
            cells.append(
                {
                    "scenario": name,
                    "axis": axis,
                    "sim_cm": sim[name][k],
                    "table1_cm": pub[name][k],
                    "ratio": r,
                }
            )
            obj += math.log(r) ** 2
        rs = sum(sim[name]) / sum(pub[name])
        rows.append(
            {
                "scenario": name,
                "sim_sum_cm": sum(sim[name]),
                "table1_sum_cm": sum(pub[name]),
                "ratio": rs,
            }
        )
        obj += 2.0 * math.log(rs) ** 2
    return {
        "cells": cells,
        "rows": rows,
        "cells_within_30pct": sum(abs(c["ratio"] - 1.0) <= CELL_TOL for c in cells),
        "rows_within_20pct": sum(abs(r["ratio"] - 1.0) <= ROW_TOL for r in rows),
        "objective": obj,
    }


def run_candidate(
    c: Candidate | None,
    profile: ProfileName,
    duration: float | None,
    pool: Any | None,
    q0: tuple[float, ...] | None = None,
) -> dict[str, Any]:
    jobs = [Job(n, c, profile, duration, q0) for n in TABLE1]
    sims = evaluate(jobs, pool)
    return score(dict(zip(TABLE1, sims, strict=True)))


def report(s: dict[str, Any], title: str) -> str:
    lines = [
        f"## {title}",
        "",
        "| scenario | axis | sim RMS cm | Table I cm | ratio |",
        "|---|---|---|---|---|",
    ]
    for c in s["cells"]:
        flag = "" if abs(c["ratio"] - 1) <= CELL_TOL else " ✗"
        lines.append(
            f"| {c['scenario']} | {c['axis']} | {c['sim_cm']:.2f} | "
            f"{c['table1_cm']:.2f} | {c['ratio']:.2f}{flag} |"
        )
    lines += ["", "| scenario | sim x+y+z cm | Table I x+y+z cm | ratio |", "|---|---|---|---|"]
    for r in s["rows"]:
        flag = "" if abs(r["ratio"] - 1) <= ROW_TOL else " ✗"
        lines.append(
            f"| {r['scenario']} | {r['sim_sum_cm']:.2f} | {r['table1_sum_cm']:.2f} | "
            f"{r['ratio']:.2f}{flag} |"
        )
    lines += [
        "",
        f"cells within ±30 %: {s['cells_within_30pct']}/24; row sums within ±20 %: "
        f"{s['rows_within_20pct']}/8; objective {s['objective']:.3f}",
        "",
    ]
    return "\n".join(lines)


#: The coordinate search: each parameter's candidate values, tried in this order.
GRID: dict[str, tuple[float, ...]] = {
    "kp": (5.0, 8.0, 12.0, 16.0, 24.0),
    "vel_scale": (1.0, 1.5, 2.0, 3.0),
    "accel": (0.6, 1.2, 2.4),
    "tau_s": (0.05, 0.1, 0.2),
    "deadband": (0.005, 0.01, 0.02),
    "nav_sigma_m": (0.0005, 0.0015, 0.003),
    "elbow_kp": (0.0, 5.0, 10.0, 15.0, 20.0),
    "shoulder_kp": (0.0, 45.0, 60.0, 90.0),
}


def fit(start: Candidate, duration: float | None, pool: Any | None, rounds: int) -> Candidate:
    """Coordinate search over :data:`GRID`; prints every evaluation."""
    cache: dict[Candidate, float] = {}

    def obj(c: Candidate) -> float:
        if c not in cache:
            t0 = time.perf_counter()
            s = run_candidate(c, "mockup", duration, pool)
            cache[c] = s["objective"]
            print(
                f"  {c}: objective {s['objective']:.3f}, cells {s['cells_within_30pct']}/24, "
                f"rows {s['rows_within_20pct']}/8 ({time.perf_counter() - t0:.0f} s)",
                file=sys.stderr,
                flush=True,
            )
        return cache[c]

    best = start
    for _ in range(rounds):
        moved = False
        for key, values in GRID.items():
            for v in values:
                c = best.with_(**{key: v})
                if obj(c) < obj(best):
                    best, moved = c, True
        if not moved:
            break
    return best


def main(argv: Sequence[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument(
        "--profile",
        choices=PROFILES,
        default="dfki",
        help="check this profile's files (default: dfki)",
    )
    ap.add_argument(
        "--set",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="evaluate a Candidate (fields of Candidate) instead of the files",
    )
    ap.add_argument("--fit", action="store_true", help="coordinate search from --set values")
    ap.add_argument("--rounds", type=int, default=2)
    ap.add_argument("--duration", type=float, help="seconds per run (default: the scenario's)")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--json", action="store_true")
    ap.add_argument("--q0", help="working pose to try instead of the scenarios' (comma-separated)")
    args = ap.parse_args(argv)
    configure_logging("warning")
    pool = multiprocessing.get_context("spawn").Pool(args.workers) if args.workers > 1 else None
    try:
        cand: Candidate | None = None
        if args.set or args.fit:
            kw = {}
            for item in args.set:
                key, _, value = item.partition("=")
                kw[key] = float(value)
            cand = Candidate(**kw)
        if args.fit:
            assert cand is not None
            cand = fit(cand, args.duration, pool, args.rounds)
            print(f"best: {cand}", file=sys.stderr)
        q0 = None if args.q0 is None else tuple(float(v) for v in args.q0.split(","))
        s = run_candidate(cand, args.profile, args.duration, pool, q0)
    finally:
        if pool is not None:
            pool.close()
            pool.join()
    title = f"candidate {cand}" if cand is not None else f"profile {args.profile}"
    if args.json:
        print(json.dumps({"title": title, **s}))
    else:
        print(report(s, title))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
