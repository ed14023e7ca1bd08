#!/usr/bin/env python3
"""Compensation benchmark in the form of the seed paper's Table I, plus its Figures 3-6.

Regenerate everything in docs/results/ (table1.md, table1.csv, table1.json, fig*.png)::

    .venv/bin/python tools/bench_compensation.py

Every scenario in orion_daemon/sim/scenarios/ runs in the in-process co-simulation
(daemon + simulated plant + navigation sensor, virtual time, deterministic per
seed) with four controllers on the same plant and the same sensor noise:

* ``uncompensated``: bypass, compensation never engaged;
* ``paper``: the seed paper's method (eq. 1 predictor with one μ/λ set for all
  rows, eq. 2 target, PD speed controller as output; no feed-forward, no
  smoothing, no rate-bounded IK), :func:`orion_daemon.sim.cosim.paper_controller`;
* ``ours``: hwconfig/orion7p.yaml as shipped;
* ``oracle``: ``ours`` fed the true future vehicle pose (same IK, output
  stage, limits and lookahead): the arm's own limit, so ours − oracle is
  the prediction's share of a row's error.

The score is the tool tip's world-frame displacement from where it was when
compensation engaged (:func:`orion_daemon.sim.cosim.tip_deviation`): RMS and
max per axis, cm; and the tool's orientation error, RMS and max in degrees.

Options: ``--quick`` (2 scenarios x 4 controllers x 15 s, for CI; writes
nothing unless ``--out`` is given), ``--json`` (one JSON object on stdout:
``{"rows": [{"scenario", "controller", "rms_cm": {x,y,z}, "max_cm": {x,y,z},
"orient_rms_deg", ...}], "table": [...], "orientation": [...], ...}``),
``--tune-paper`` (grid search of the paper controller's μ/λ and speed gain
over all Table I rows, objective: mean over rows of the 3-D RMS tip deviation;
writes docs/results/paper_tuning.json and benchmarks with the result),
``--scenarios a,b``, ``--duration S``, ``--no-plots``, ``--mcap DIR``
(each run's ground truth as ``DIR/<scenario>_<controller>.mcap``, for Foxglove).
Two worker processes (the target machine has two cores).
"""

from __future__ import annotations

import argparse
import csv
import dataclasses
import io
import itertools
import json
import math
import multiprocessing
import sys
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from orion_daemon.sim.paths import SCENARIOS

REPO = Path(__file__).resolve().parents[1]
# This checkout's package, whatever an editable install elsewhere points at.
sys.path.insert(0, str(REPO))

import numpy as np

from orion_daemon.config.load import load_config
from orion_daemon.config.model import Config
from orion_daemon.runtime.daemon import Daemon
from orion_daemon.runtime.logs import configure_logging
from orion_daemon.sim.cosim import (
    CONTROLLERS,
    PAPER_TUNED,
    PaperTuning,
    default_daemon,
    paper_controller,
    run_cosim,
)
from orion_daemon.sim.scenario import Scenario, load_scenario

RESULTS = REPO / "docs" / "results"
HWCONFIG = REPO / "hwconfig" / "orion7p.yaml"
CONTROLLER_NAMES = ("uncompensated", "paper", "ours", "oracle")
AXES = ("x", "y", "z")
QUICK_SCENARIOS = ("paper_r20_20_00_s05", "paper_r10_10_10_s02")
QUICK_DURATION_S = 15.0
WORKERS = 2

#: Scenarios whose time series the figures need (paper's Fig. 3-6).
FIG3 = "paper_r20_20_00_s10"
FIG4 = "paper_r20_20_00_s05"
FIG5 = "paper_r10_10_10_s02"
FIG6 = "paper_r20_20_10_s10"
RECORDED = {FIG3, FIG4, FIG5, FIG6}

#: Grid of --tune-paper (μ, λ of eq. 1; speed gain of the PD output, 1/s).
TUNE_MU = (0.0, 0.1, 0.2, 0.3, 0.45)
TUNE_LAM = (-0.05, 0.0, 0.05)
TUNE_GAIN = (1.0, 2.0, 3.0)
TUNE_DURATION_S = 30.0


@dataclasses.dataclass(frozen=True)
class Job:
    scenario: str
    controller: str
    duration_s: float | None
    tuning: PaperTuning
    record: bool
    mcap_dir: Path | None = None


def _quiet() -> None:
    configure_logging("warning")


def _recording_daemon(store: dict[str, list[Any]]) -> Any:
    """A daemon factory that also logs every new prediction (for Fig. 3)."""

    def factory(cfg: Config, clock: Any, buses: Any) -> Daemon:
        daemon = default_daemon(cfg, clock, buses)
        ctl = daemon.controller
        tick = ctl.predictor_tick

        def predictor_tick(now: float, nav_fresh: bool) -> None:
            tick(now, nav_fresh)
            p = ctl.prediction
            if p is not None and (not store["t"] or store["t"][-1] != p.t):
                store["t"].append(p.t)
                store["pose"].append(p.pose[:3])

        ctl.predictor_tick = predictor_tick  # type: ignore[method-assign]
        return daemon

    return factory


def run_job(job: Job) -> dict[str, Any]:
    """One scenario with one controller; plain data back (picklable)."""
    _quiet()
    cfg = load_config(HWCONFIG)
    scenario = load_scenario(SCENARIOS / f"{job.scenario}.yaml")
    controller: Any = job.controller
    if job.controller == "paper":
        controller = paper_controller(job.tuning)
    store: dict[str, list[Any]] = {"t": [], "pose": []}
    factory = _recording_daemon(store) if job.record else default_daemon
    res = run_cosim(
        cfg, scenario, controller=controller, duration_s=job.duration_s, daemon_factory=factory
    )
    dev = res.deviation()
    if job.mcap_dir is not None:
        from orion_daemon.sim.mcap_out import simlog_to_mcap

        job.mcap_dir.mkdir(parents=True, exist_ok=True)
        simlog_to_mcap(res.log, job.mcap_dir / f"{job.scenario}_{job.controller}.mcap",
                       res.t_engage_s)  # fmt: skip
    out: dict[str, Any] = {
        "scenario": job.scenario,
        "controller": job.controller,
        "rms_cm": dict(zip(AXES, dev.rms_cm, strict=True)),
        "max_cm": dict(zip(AXES, dev.max_cm, strict=True)),
        "rms_norm_cm": dev.rms_norm_cm,
        "max_norm_cm": dev.max_norm_cm,
        "orient_rms_deg": dev.orient_rms_deg,
        "orient_max_deg": dev.orient_max_deg,
        "duration_s": res.duration_s,
        "t_engage_s": res.t_engage_s,
        "engaged": res.engage is not None and res.engage.ok,
        "trajectory_errors": res.daemon_snapshot.get("predictor", {}).get("trajectory_errors"),
        "wall_time_s": res.wall_time_s,
    }
    if job.controller != "uncompensated" and not out["engaged"]:
        raise RuntimeError(f"{job.scenario}/{job.controller}: compensation refused: {res.engage}")
    if job.record:
        log = res.log
        t0 = res.t_engage_s or 0.0
        sel = log.t >= t0
        tips = log.tool_pos[sel]
        out["series"] = {
            "t": log.t[sel].tolist(),
            "tip_cm": ((tips - tips[0]) * 100.0).tolist(),
            "vehicle_t": log.t.tolist(),
            "vehicle_xyz": log.vehicle_pose[:, :3].tolist(),
            "fix_t": log.fix_t_measured.tolist(),
            "fix_xyz": log.fix_position.tolist(),
            "pred_t": store["t"],
            "pred_xyz": store["pose"],
        }
    return out


def run_jobs(jobs: Sequence[Job], workers: int) -> list[dict[str, Any]]:
    if workers <= 1:
        return [run_job(j) for j in jobs]
    # Longest first keeps both workers busy to the end.
    order = sorted(range(len(jobs)), key=lambda i: -(jobs[i].duration_s or 60.0))
    with multiprocessing.get_context("spawn").Pool(workers, initializer=_quiet) as pool:
        done = pool.map(run_job, [jobs[i] for i in order], chunksize=1)
    results: list[dict[str, Any] | None] = [None] * len(jobs)
    for i, r in zip(order, done, strict=True):
        results[i] = r
    return [r for r in results if r is not None]


# ------------------------------------------------------------------------ tuning


def tune_paper(scenarios: Sequence[str], duration_s: float, workers: int) -> dict[str, Any]:
    """Grid search of the paper controller over all rows; one set for all, as the paper."""
    grid = [
        PaperTuning(mu=mu, lam=lam, gain=gain)
        for mu, lam, gain in itertools.product(TUNE_MU, TUNE_LAM, TUNE_GAIN)
    ]
    jobs = [Job(s, "paper", duration_s, g, False) for g in grid for s in scenarios]
    results = run_jobs(jobs, workers)
    scored: list[dict[str, Any]] = []
    for k, g in enumerate(grid):
        rows = results[k * len(scenarios) : (k + 1) * len(scenarios)]
        scored.append(
            {
                "tuning": dataclasses.asdict(g),
                "objective_cm": float(np.mean([r["rms_norm_cm"] for r in rows])),
            }
        )
    best = min(scored, key=lambda s: s["objective_cm"])
    return {
        "objective": "mean over rows of the 3-D RMS tip deviation, cm",
        "scenarios": list(scenarios),
        "duration_s": duration_s,
        "grid": {"mu": TUNE_MU, "lam": TUNE_LAM, "gain": TUNE_GAIN},
        "best": best,
        "all": sorted(scored, key=lambda s: s["objective_cm"]),
    }


# ------------------------------------------------------------------------ table


def _fmt(x: float | None, digits: int = 2) -> str:
    return "–" if x is None or not math.isfinite(x) else f"{x:.{digits}f}"


def _ratio(a: float, b: float) -> float | None:
    return a / b if b > 1e-3 else None


def table_rows(
    results: Sequence[dict[str, Any]], scenarios: dict[str, Scenario]
) -> list[dict[str, Any]]:
    """One row per scenario and axis, every controller side by side."""
    by = {(r["scenario"], r["controller"]): r for r in results}
    rows = []
    for name in sorted({r["scenario"] for r in results}, key=_scenario_order):
        sc = scenarios[name]
        tr = sc.table_row
        for k, axis in enumerate(AXES):
            row: dict[str, Any] = {
                "scenario": name,
                "radius_cm": None if tr is None else "/".join(f"{v:g}" for v in tr.radius_cm),
                "speed_cm_s": None if tr is None else tr.speed_cm_s,
                "axis": axis,
                "paper_table_cm": None if tr is None else tr.deviation_cm[k],
            }
            for c in CONTROLLER_NAMES:
                r = by.get((name, c))
                row[f"{c}_rms_cm"] = None if r is None else r["rms_cm"][axis]
                row[f"{c}_max_cm"] = None if r is None else r["max_cm"][axis]
            o, p, u = row["ours_rms_cm"], row["paper_rms_cm"], row["uncompensated_rms_cm"]
            row["ours_over_paper"] = None if o is None or p is None else _ratio(o, p)
            row["ours_over_uncompensated"] = None if o is None or u is None else _ratio(o, u)
            rows.append(row)
    return rows


def orientation_rows(results: Sequence[dict[str, Any]]) -> list[dict[str, Any]]:
    """One row per scenario: the tool's orientation error, RMS and max in degrees."""
    by = {(r["scenario"], r["controller"]): r for r in results}
    rows = []
    for name in sorted({r["scenario"] for r in results}, key=_scenario_order):
        row: dict[str, Any] = {"scenario": name}
        for c in CONTROLLER_NAMES:
            r = by.get((name, c))
            row[f"{c}_rms_deg"] = None if r is None else r["orient_rms_deg"]
            row[f"{c}_max_deg"] = None if r is None else r["orient_max_deg"]
        rows.append(row)
    return rows


def _scenario_order(name: str) -> tuple[int, str]:
    return (0 if name.startswith("paper_") else 1, name)


def markdown(
    rows: Sequence[dict[str, Any]],
    meta: dict[str, Any],
    orientation: Sequence[dict[str, Any]] = (),
) -> str:
    tuning = meta["paper_tuning"]
    out = io.StringIO()
    out.write("# Compensation benchmark (seed paper, Table I form)\n\n")
    out.write(
        "Tip deviation (world-frame displacement of the tool tip from where it was when "
        "compensation engaged), RMS and max per axis in cm, over "
        f"{meta['duration_label']} of each scenario, same plant and same sensor noise "
        "(same seed) for every controller. *Table I* is the paper's own figure, for "
        "reference (its deviation measure is not stated). Ratios are of RMS values.\n\n"
    )
    out.write(
        f"Paper method: eq. 1 with μ = {tuning['mu']}, λ = {tuning['lam']} "
        f"(horizon {tuning['horizon_s']} s), PD speed controller gain {tuning['gain']} 1/s, "
        f"kd {tuning['kd']} s; one set for all rows (`--tune-paper`). "
        "Ours: hwconfig/orion7p.yaml as shipped. Oracle: ours fed the true future "
        "vehicle pose (same IK, output stage, limits and lookahead): what is left is the "
        "arm's, the rest of ours is prediction.\n\n"
    )
    out.write(
        "| movement radius x/y/z [cm] | speed [cm/s] | axis | Table I | uncomp. RMS | "
        "uncomp. max | paper RMS | paper max | ours RMS | ours max | oracle RMS | oracle max | "
        "ours/paper | ours/uncomp. |\n"
    )
    out.write("|---|---|---|---|---|---|---|---|---|---|---|---|---|---|\n")
    last = None
    for r in rows:
        first = r["scenario"] != last
        last = r["scenario"]
        label = (r["radius_cm"] or r["scenario"]) if first else ""
        speed = (_fmt(r["speed_cm_s"], 0) if r["speed_cm_s"] is not None else "") if first else ""
        out.write(
            f"| {label} | {speed} | {r['axis']} | {_fmt(r['paper_table_cm'])} | "
            f"{_fmt(r['uncompensated_rms_cm'])} | {_fmt(r['uncompensated_max_cm'])} | "
            f"{_fmt(r['paper_rms_cm'])} | {_fmt(r['paper_max_cm'])} | "
            f"**{_fmt(r['ours_rms_cm'])}** | {_fmt(r['ours_max_cm'])} | "
            f"{_fmt(r.get('oracle_rms_cm'))} | {_fmt(r.get('oracle_max_cm'))} | "
            f"{_fmt(r['ours_over_paper'])} | {_fmt(r['ours_over_uncompensated'], 3)} |\n"
        )
    if orientation:
        out.write(
            "\nTool orientation error (the tool's rotation away from the orientation held at "
            "engagement), RMS / max in degrees:\n\n| scenario | "
            + " | ".join(CONTROLLER_NAMES)
            + " |\n|---|"
            + "---|" * len(CONTROLLER_NAMES)
            + "\n"
        )
        for o in orientation:
            cells = [
                f"{_fmt(o[f'{c}_rms_deg'])} / {_fmt(o[f'{c}_max_deg'])}" for c in CONTROLLER_NAMES
            ]
            out.write(f"| {o['scenario']} | " + " | ".join(cells) + " |\n")
    out.write(
        f"\nScenarios without a Table I figure are named by file. Wall time "
        f"{meta['wall_time_s']:.0f} s with {meta['workers']} workers.\n"
    )
    return out.getvalue()


def write_csv(path: Path, rows: Sequence[dict[str, Any]]) -> None:
    with path.open("w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(rows[0].keys()))
        w.writeheader()
        for r in rows:
            w.writerow({k: ("" if v is None else v) for k, v in r.items()})


# ------------------------------------------------------------------------ figures


def plots(results: Sequence[dict[str, Any]], out_dir: Path) -> list[Path]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    by = {(r["scenario"], r["controller"]): r for r in results if "series" in r}
    colours = {
        "uncompensated": "0.6",
        "paper": "tab:orange",
        "ours": "tab:blue",
        "oracle": "tab:green",
    }
    written = []

    if (FIG3, "paper") in by and (FIG3, "ours") in by:
        fig, ax = plt.subplots(figsize=(10, 4.5))
        s = by[(FIG3, "ours")]["series"]
        vt, vx = np.array(s["vehicle_t"]), np.array(s["vehicle_xyz"])[:, 0] * 100
        ax.plot(vt, vx, color="k", lw=1.2, label="true vehicle x")
        ax.plot(
            np.array(s["fix_t"]),
            np.array(s["fix_xyz"])[:, 0] * 100,
            ".",
            ms=3,
            color="0.5",
            label="navigation fixes (5 Hz)",
        )
        for c in ("paper", "ours"):
            ss = by[(FIG3, c)]["series"]
            pt = np.array(ss["pred_t"])
            ax.plot(
                pt,
                np.array(ss["pred_xyz"])[:, 0] * 100,
                lw=1,
                color=colours[c],
                label=f"{c}: prediction, plotted at the time it predicts",
            )
        ax.set_xlim(10, 40)
        ax.set_xlabel("time [s]")
        ax.set_ylabel("x [cm]")
        ax.set_title("Fig. 3: measured vs predicted vehicle x, 20/20/0 cm @ 10 cm/s")
        ax.grid(alpha=0.3)
        ax.legend(loc="lower left", fontsize=8)
        written.append(_save(fig, out_dir / "fig3_prediction.png"))

    for fig_name, scen, title in (
        ("fig4_tip_20_20_0_s05.png", FIG4, "Fig. 4: tip displacement, 20/20/0 cm @ 5 cm/s"),
        ("fig5_tip_10_10_10_s02.png", FIG5, "Fig. 5: tip displacement, 10/10/10 cm @ 2 cm/s"),
    ):
        if not all((scen, c) in by for c in CONTROLLER_NAMES):
            continue
        fig, axs = plt.subplots(3, 2, figsize=(12, 8), sharex=True)
        for k, axis in enumerate(AXES):
            for col, zoom in enumerate((False, True)):
                a = axs[k, col]
                for c in CONTROLLER_NAMES:
                    if zoom and c == "uncompensated":
                        continue
                    ss = by[(scen, c)]["series"]
                    a.plot(ss["t"], np.array(ss["tip_cm"])[:, k], lw=1, color=colours[c], label=c)
                a.set_ylabel(f"{axis} [cm]")
                a.grid(alpha=0.3)
        axs[0, 0].set_title("compensated vs uncompensated")
        axs[0, 1].set_title("compensated only (zoom)")
        axs[0, 0].legend(fontsize=8, loc="upper right")
        axs[0, 1].legend(fontsize=8, loc="upper right")
        axs[2, 0].set_xlabel("time [s]")
        axs[2, 1].set_xlabel("time [s]")
        fig.suptitle(title)
        written.append(_save(fig, out_dir / fig_name))

    if all((FIG6, c) in by for c in ("paper", "ours")):
        fig = plt.figure(figsize=(12, 5.5))
        paths = {c: np.array(by[(FIG6, c)]["series"]["tip_cm"]) for c in ("paper", "ours")}
        lim = max(1.0, *(float(np.max(np.abs(p))) for p in paths.values()))
        for i, (c, tip) in enumerate(paths.items()):
            a = fig.add_subplot(1, 2, i + 1, projection="3d")
            a.plot(tip[:, 0], tip[:, 1], tip[:, 2], lw=0.8, color=colours[c])
            for setter in (a.set_xlim, a.set_ylim, a.set_zlim):
                setter(-lim, lim)
            a.set_xlabel("x [cm]")
            a.set_ylabel("y [cm]")
            a.set_zlabel("z [cm]")
            a.set_title(f"{c}: RMS |d| {by[(FIG6, c)]['rms_norm_cm']:.2f} cm")
        fig.suptitle(
            "Fig. 6: 3-D tip displacement, 20/20/10 cm @ 10 cm/s (both panels on one scale)"
        )
        written.append(_save(fig, out_dir / "fig6_tip3d_20_20_10_s10.png"))
    return written


def _save(fig: Any, path: Path) -> Path:
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    import matplotlib.pyplot as plt

    plt.close(fig)
    return path


# ------------------------------------------------------------------------ main


def main(argv: Sequence[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--quick", action="store_true", help="2 scenarios x 15 s, for CI")
    ap.add_argument("--json", action="store_true", help="print one JSON object only")
    ap.add_argument("--tune-paper", action="store_true", help="grid-search the paper baseline")
    ap.add_argument("--scenarios", help="comma-separated scenario names (default: all)")
    ap.add_argument("--duration", type=float, help="seconds per run (default: the scenario's)")
    ap.add_argument("--out", type=Path, help="results directory (default: docs/results)")
    ap.add_argument("--no-plots", action="store_true")
    ap.add_argument("--workers", type=int, default=WORKERS)
    ap.add_argument(
        "--mcap", type=Path, default=None, metavar="DIR",
        help="also write each run's ground truth to DIR/<scenario>_<controller>.mcap",
    )  # fmt: skip
    args = ap.parse_args(argv)
    _quiet()

    if args.scenarios:
        names = [n.strip() for n in args.scenarios.split(",") if n.strip()]
    elif args.quick:
        names = list(QUICK_SCENARIOS)
    else:
        names = sorted((p.stem for p in SCENARIOS.glob("*.yaml")), key=_scenario_order)
    scenarios = {n: load_scenario(SCENARIOS / f"{n}.yaml") for n in names}
    duration = (
        args.duration if args.duration is not None else (QUICK_DURATION_S if args.quick else None)
    )
    out_dir: Path | None = args.out if args.out is not None else (None if args.quick else RESULTS)
    say = (lambda *a: print(*a, file=sys.stderr)) if args.json else print

    wall0 = time.perf_counter()
    tuning = PAPER_TUNED
    tune_report = None
    if args.tune_paper:
        rows = [n for n in names if scenarios[n].table_row is not None]
        tune_report = tune_paper(rows, duration or TUNE_DURATION_S, args.workers)
        tuning = PaperTuning(**tune_report["best"]["tuning"])
        say(
            f"paper tuning: {tuning} objective {tune_report['best']['objective_cm']:.3f} cm "
            f"({time.perf_counter() - wall0:.0f} s)"
        )
        if tuning != PAPER_TUNED:
            say("note: differs from PAPER_TUNED in orion_daemon/sim/cosim.py; update it there")
        if out_dir is not None:
            out_dir.mkdir(parents=True, exist_ok=True)
            (out_dir / "paper_tuning.json").write_text(json.dumps(tune_report, indent=1) + "\n")

    record = out_dir is not None and not args.no_plots
    jobs = [
        Job(n, c, duration, tuning, record and n in RECORDED, args.mcap)
        for n in names
        for c in CONTROLLER_NAMES
        if CONTROLLERS.get(c, "missing") != "missing"
    ]
    t_bench = time.perf_counter()
    results = run_jobs(jobs, args.workers)
    bench_wall = time.perf_counter() - t_bench
    rows = table_rows(results, scenarios)
    orientation = orientation_rows(results)
    meta = {
        "paper_tuning": dataclasses.asdict(tuning),
        "duration_label": f"{duration:g} s" if duration else "the full duration",
        "duration_s": duration,
        "wall_time_s": bench_wall,
        "workers": args.workers,
        "quick": args.quick,
    }
    md = markdown(rows, meta, orientation)
    summary = {
        "rows": [
            {
                k: r[k]
                for k in (
                    "scenario",
                    "controller",
                    "rms_cm",
                    "max_cm",
                    "rms_norm_cm",
                    "max_norm_cm",
                    "orient_rms_deg",
                    "orient_max_deg",
                    "duration_s",
                    "wall_time_s",
                )
            }
            for r in results
        ],
        "table": rows,
        "orientation": orientation,
        **meta,
    }
    if out_dir is not None:
        out_dir.mkdir(parents=True, exist_ok=True)
        (out_dir / "table1.md").write_text(md)
        write_csv(out_dir / "table1.csv", rows)
        (out_dir / "table1.json").write_text(json.dumps(summary, indent=1) + "\n")
        if record:
            for p in plots(results, out_dir):
                say(f"wrote {p.relative_to(REPO) if p.is_relative_to(REPO) else p}")
    if args.json:
        print(json.dumps(summary))
    else:
        print(md)
    say(f"benchmark wall time {bench_wall:.1f} s ({len(jobs)} runs, {args.workers} workers)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
