#!/usr/bin/env python3
"""Drift benchmark of the station-keeping coupling: the vehicle consuming COMP_MARGIN or not.

Regenerate docs/results/station_keeping.md and station_keeping.png::

    nice -n 10 .venv/bin/python tools/bench_station_keeping.py --out docs/results

Print one JSON object instead::

    nice -n 10 .venv/bin/python tools/bench_station_keeping.py --json

Each drift scenario (``drift_station_keeping``: the shipped 60 s drift inside a
±15/15/10 cm box; ``drift_loose_station``: a slow, wide drift inside
±60/60/30 cm, 120 s, wide enough that the arm saturates) runs in the in-process
co-simulation, compensated with the shipped configuration (``ours``), twice:
without station keeping (the scenario's motion alone) and with the
simulator's station-keeping model (:mod:`orion_daemon.sim.station_keeping`,
default parameters) re-centring the vehicle along the daemon's suggested
correction. Virtual time, so every figure is deterministic for the seed; the
runs are spread over ``--workers`` processes (default 2).

Scores per run, from the engagement on: the tool tip's deviation RMS per axis
and of the norm, and of the orientation
(:class:`~orion_daemon.sim.deviation.TipDeviation`); the share of heartbeats
carrying COMP_SATURATED; the time with the margin below ``--threshold`` (2 cm)
on any axis and the smallest margin, both from the COMP_MARGIN frames the
vehicle heard (the daemon's latest complete margin, rebuilt every few
seconds: a margin frame lags the arm by up to that); the share of frames
with no margin; the station keeper's offset RMS (norm, world frame) and its
largest value.
"""

from __future__ import annotations

import argparse
import json
import multiprocessing
import sys
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

REPO = Path(__file__).resolve().parents[1]
# This checkout's package, whatever an editable install elsewhere points at.
sys.path.insert(0, str(REPO))

import numpy as np

from orion_daemon.config.load import load_config
from orion_daemon.runtime.logs import configure_logging
from orion_daemon.sim.cosim import CosimResult, run_cosim
from orion_daemon.sim.deviation import intended_tool
from orion_daemon.sim.paths import SCENARIOS
from orion_daemon.sim.scenario import load_scenario
from orion_daemon.sim.station_keeping import NO_MARGIN, StationKeepingParams

HWCONFIG = REPO / "hwconfig" / "orion7p.yaml"
RESULTS = REPO / "docs" / "results"
SCENARIO_NAMES = ("drift_station_keeping", "drift_loose_station")
WORKERS = 2
THRESHOLD_M = 0.02
#: Plot samples per second of the time series.
SERIES_HZ = 10.0


@dataclass(frozen=True, slots=True)
class Job:
    scenario: str
    station_keeping: bool
    duration_s: float | None = None


def _quiet() -> None:
    configure_logging("warning")


def tip_norm_series(res: CosimResult) -> tuple[np.ndarray, np.ndarray]:
    """|tip deviation| (cm) per logged sample from the engagement on, as ``tip_deviation``."""
    log = res.log
    t0 = res.t_engage_s or 0.0
    sel = log.t >= t0
    p_int, _ = intended_tool(
        log.vehicle_pose[sel][0], log.master_tool_pos[sel], log.master_tool_rot[sel]
    )
    err = log.tool_pos[sel] - p_int
    d = (err - err[0]) * 100.0
    return log.t[sel], np.linalg.norm(d, axis=1)


def score(res: CosimResult, threshold_m: float) -> dict[str, Any]:
    """The benchmark's figures for one run (see the module docstring)."""
    c = res.coupling
    assert c is not None
    t0 = res.t_engage_s or 0.0
    dev = res.deviation()
    beats = c.status_t >= t0
    sat = c.saturated()[beats]
    frames = c.margin_t >= t0
    valid = frames & (c.closest != NO_MARGIN)
    margin_min = np.min(c.margin_m, axis=1)
    period = float(np.median(np.diff(c.margin_t))) if len(c.margin_t) > 1 else 0.0
    low = valid & (margin_min < threshold_m)
    off = c.offset_m[c.offset_t >= t0] if len(c.offset_t) else np.zeros((0, 3))
    off_norm = np.linalg.norm(off, axis=1)
    return {
        "tip_rms_cm": [round(x, 3) for x in dev.rms_cm],
        "tip_rms_norm_cm": round(dev.rms_norm_cm, 3),
        "tip_max_norm_cm": round(dev.max_norm_cm, 3),
        "orient_rms_deg": round(dev.orient_rms_deg, 3),
        "saturated_share": round(float(np.mean(sat)), 4) if len(sat) else None,
        "heartbeats": int(np.count_nonzero(beats)),
        "margin_frames": int(np.count_nonzero(frames)),
        "no_margin_share": round(
            1.0 - int(np.count_nonzero(valid)) / max(1, int(np.count_nonzero(frames))), 4
        ),
        "time_margin_below_s": round(float(np.count_nonzero(low)) * period, 2),
        "min_margin_cm": round(float(np.min(margin_min[valid])) * 100.0, 1)
        if np.any(valid)
        else None,
        "offset_rms_cm": round(float(np.sqrt(np.mean(off_norm**2))) * 100.0, 2)
        if len(off)
        else 0.0,
        "offset_max_cm": round(float(np.max(off_norm)) * 100.0, 2) if len(off) else 0.0,
    }


def _series(res: CosimResult) -> dict[str, list[float]]:
    """Downsampled time series for the figure."""
    c = res.coupling
    assert c is not None
    log = res.log
    step = max(1, round(1.0 / (SERIES_HZ * float(np.median(np.diff(log.t))))))
    t_tip, tip = tip_norm_series(res)
    valid = c.closest != NO_MARGIN
    return {
        "t": log.t[::step].round(2).tolist(),
        "vehicle_x": log.vehicle_pose[::step, 0].round(4).tolist(),
        "vehicle_y": log.vehicle_pose[::step, 1].round(4).tolist(),
        "tip_t": t_tip[::step].round(2).tolist(),
        "tip_cm": tip[::step].round(3).tolist(),
        "margin_t": c.margin_t[valid].round(2).tolist(),
        "margin_cm": (np.min(c.margin_m[valid], axis=1) * 100.0).round(1).tolist(),
        "sat_t": c.status_t[c.saturated()].round(2).tolist(),
    }


def run_job(job: Job) -> dict[str, Any]:
    cfg = load_config(HWCONFIG)
    scenario = load_scenario(SCENARIOS / f"{job.scenario}.yaml")
    sk = StationKeepingParams(enabled=job.station_keeping)
    res = run_cosim(cfg, scenario, controller="ours", duration_s=job.duration_s, station_keeping=sk)
    out: dict[str, Any] = {
        "scenario": job.scenario,
        "station_keeping": job.station_keeping,
        "duration_s": res.duration_s,
        "seed": res.seed,
        "t_engage_s": res.t_engage_s,
        "engaged": res.engage is not None and res.engage.ok,
        "mode_at_end": res.daemon_snapshot.get("mode"),
        **score(res, THRESHOLD_M),
        "wall_time_s": round(res.wall_time_s, 1),
    }
    out["series"] = _series(res)
    return out


def run_jobs(jobs: Sequence[Job], workers: int) -> list[dict[str, Any]]:
    if workers <= 1:
        return [run_job(j) for j in jobs]
    with multiprocessing.get_context("spawn").Pool(workers, initializer=_quiet) as pool:
        return pool.map(run_job, jobs, chunksize=1)


# ------------------------------------------------------------------------ outputs
def plot(results: Sequence[dict[str, Any]], path: Path) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    names = sorted(
        {r["scenario"] for r in results},
        key=lambda n: SCENARIO_NAMES.index(n) if n in SCENARIO_NAMES else 99,
    )
    fig, axes = plt.subplots(len(names), 3, figsize=(15, 3.6 * len(names)), squeeze=False)
    style = {False: ("0.45", "without station keeping"), True: ("tab:blue", "with station keeping")}
    for row, name in enumerate(names):
        ax_v, ax_m, ax_t = axes[row]
        for r in results:
            if r["scenario"] != name:
                continue
            s = r["series"]
            colour, label = style[r["station_keeping"]]
            ax_v.plot(s["t"], np.asarray(s["vehicle_x"]) * 100, color=colour, label=f"x, {label}")
            ax_v.plot(
                s["t"], np.asarray(s["vehicle_y"]) * 100, color=colour, ls="--", label=f"y, {label}"
            )
            ax_m.plot(s["margin_t"], s["margin_cm"], color=colour, label=label)
            ax_t.plot(s["tip_t"], s["tip_cm"], color=colour, lw=0.8, label=label)
            if s["sat_t"]:
                ax_t.plot(s["sat_t"], np.zeros(len(s["sat_t"])), "|", color=colour, ms=10)
        ax_m.axhline(THRESHOLD_M * 100, color="tab:red", lw=0.8, ls=":")
        ax_v.set_title(f"{name}: vehicle position (world)")
        ax_v.set_ylabel("cm")
        ax_m.set_title("smallest margin in COMP_MARGIN (x, y, z)")
        ax_m.set_ylabel("cm")
        ax_t.set_title("|tool-tip deviation| (ticks at 0: COMP_SATURATED)")
        ax_t.set_ylabel("cm")
        for ax in (ax_v, ax_m, ax_t):
            ax.set_xlabel("scenario time, s")
            ax.grid(alpha=0.3)
        ax_v.legend(fontsize=7)
        ax_m.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def _cell(v: Any, fmt: str) -> str:
    return "–" if v is None else format(v, fmt)


def comparison(results: Sequence[dict[str, Any]]) -> list[str]:
    """One line per scenario: what turning station keeping on changed."""
    out = []
    for name in SCENARIO_NAMES:
        by = {r["station_keeping"]: r for r in results if r["scenario"] == name}
        if set(by) != {False, True}:
            continue
        off, on = by[False], by[True]
        sat = [
            None if r["saturated_share"] is None else 100 * r["saturated_share"] for r in (off, on)
        ]
        out.append(
            f"- `{name}`, station keeping off → on: heartbeats saturated "
            f"{_cell(sat[0], '.1f')} % → {_cell(sat[1], '.1f')} %, tip RMS norm "
            f"{off['tip_rms_norm_cm']:.2f} → {on['tip_rms_norm_cm']:.2f} cm, orientation RMS "
            f"{off['orient_rms_deg']:.2f} → {on['orient_rms_deg']:.2f}°, time with a margin "
            f"below {THRESHOLD_M * 100:g} cm {off['time_margin_below_s']:.1f} → "
            f"{on['time_margin_below_s']:.1f} s, smallest margin "
            f"{_cell(off['min_margin_cm'], '.1f')} → {_cell(on['min_margin_cm'], '.1f')} cm; "
            f"the vehicle was moved {on['offset_rms_cm']:.1f} cm RMS "
            f"(at most {on['offset_max_cm']:.1f} cm)."
        )
    return out


def markdown(results: Sequence[dict[str, Any]], meta: dict[str, Any], png: str) -> str:
    p = StationKeepingParams()
    lines = [
        "# Station keeping consuming COMP_MARGIN: the drift benchmark",
        "",
        "Generated by",
        "",
        "    nice -n 10 .venv/bin/python tools/bench_station_keeping.py --out docs/results",
        "",
        "Both drift scenarios run in the in-process co-simulation (virtual time, deterministic",
        "for the seed), compensated with the shipped configuration (`ours`), without and with",
        "the simulator's station-keeping model (`orion_daemon/sim/station_keeping.py`) moving",
        "the vehicle along the daemon's suggested correction (COMP_MARGIN, 0x109). Every",
        "figure is scored from the engagement on. `drift_station_keeping` is the shipped 60 s",
        "drift (±15/15/10 cm box); `drift_loose_station` is a slow, wide 120 s drift",
        "(±60/60/30 cm box, natural periods 100–140 s) in which the arm saturates without",
        "re-centring; it has no nav outage (`drift_station_keeping` has one of 3 s at 30 s:",
        "compensation fades out and, when navigation returns, glides back to the point it",
        "held; `compensation.resume_s`).",
        "",
        "| scenario | station keeping | tip RMS x / y / z, cm | tip RMS norm, cm "
        "| tip max norm, cm | orientation RMS, ° | heartbeats saturated "
        f"| time margin < {THRESHOLD_M * 100:g} cm, s | min margin, cm "
        "| frames without margin | offset RMS / max, cm |",
        "|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in results:
        rms = " / ".join(f"{x:.2f}" for x in r["tip_rms_cm"])
        sat = None if r["saturated_share"] is None else 100.0 * r["saturated_share"]
        lines.append(
            f"| {r['scenario']} | {'on' if r['station_keeping'] else 'off'} | {rms} "
            f"| {r['tip_rms_norm_cm']:.2f} | {r['tip_max_norm_cm']:.2f} "
            f"| {r['orient_rms_deg']:.2f} | {_cell(sat, '.1f')} % "
            f"| {r['time_margin_below_s']:.1f} | {_cell(r['min_margin_cm'], '.1f')} "
            f"| {100.0 * r['no_margin_share']:.1f} % "
            f"| {r['offset_rms_cm']:.1f} / {r['offset_max_cm']:.1f} |"
        )
    lines += ["", *comparison(results), ""]
    lines += [
        f"![vehicle position, margin and tip deviation per run]({png})",
        "",
        "Columns: *tip RMS* is the true tool tip's deviation from where the operator put it",
        "(`TipDeviation`, world frame); *heartbeats saturated* the share of STATUS heartbeats",
        "carrying COMP_SATURATED; *time margin <* and *min margin* come from the COMP_MARGIN",
        "frames the vehicle heard (the smallest of MarginX/Y/Z, frames with a margin only);",
        "the daemon rebuilds its margin every few seconds and repeats the latest complete one,",
        "so these lag the arm by up to that. *Frames without margin*: `Closest = 15` (before the",
        "first complete margin, or not holding). *Offset*: the station keeper's displacement of",
        "the vehicle from the scenario's motion (world frame, norm).",
        "",
        "## The model and its parameters",
        "",
        "The vehicle's station-keeping controller takes the suggested correction (vehicle frame,",
        "turned into the world frame with the vehicle's attitude when the frame arrived) as an",
        "offset to its set-point, fed in as an integral (`ds/dt = deadband(c) / T_i`: a correction",
        "is stale by up to the margin's rebuild time and repeated at 10 Hz, so a jump to",
        "`position + c` per frame would overshoot); the vehicle follows its set-point as a",
        "first-order response bounded in speed and acceleration. The set-point is kept within a",
        "leash of the station and a lead over the vehicle (anti-windup: while the speed bound",
        "holds the vehicle back a stale correction would drive the set-point on). A frame acts",
        "after a delay; a frame without a margin, none for the timeout, or one while the",
        "heartbeat reports COMP_SATURATED holds the set-point (the daemon walks its margin from",
        "the commanded joints, which no longer hold the tool while the arm is saturated; without",
        "this hold and the lead bound the loose drift drove the vehicle on past the opposite",
        "wall, to the leash). The vehicle's true pose is the scenario's motion plus the offset",
        "(translation only: the frame carries no rotation). Defaults",
        "(`StationKeepingParams`, scenario key `station_keeping`, `orion-sim --station-keeping`):",
        "",
        "| parameter | value |",
        "|---|---|",
        f"| integral time T_i | {p.integral_time_s:g} s |",
        f"| response time constant | {p.response_time_s:g} s |",
        f"| speed bound | {p.max_speed_mps * 100:g} cm/s |",
        f"| acceleration bound | {p.max_accel_mps2 * 100:g} cm/s² |",
        f"| deadband per axis | {p.deadband_m * 100:g} cm |",
        f"| set-point leash per axis | {p.max_offset_m * 100:g} cm |",
        f"| set-point lead over the vehicle, per axis (anti-windup) | {p.max_lead_m * 100:g} cm |",
        f"| hold the set-point while COMP_SATURATED | {'yes' if p.hold_when_saturated else 'no'} |",
        f"| delay of a frame | {p.delay_s:g} s |",
        f"| no-frame timeout | {p.timeout_s:g} s |",
        f"| integration step | {p.step_s * 1000:g} ms |",
        "",
        "## Reading it",
        "",
        "- In `drift_loose_station` the arm saturates where the drift passes the +x wall",
        "  (from about 90 s, the plot's right column); there the IK keeps the tool's",
        "  orientation, which had little to correct, and the saturation shows in x.",
        "  Re-centring keeps the margin off zero at the price of moving the vehicle by tens of",
        "  centimetres: the correction centres the arm between its walls, and at the working",
        "  pose that centre is not where the operator engaged (the first correction already",
        "  asks for about −11 cm in x).",
        "- In `drift_station_keeping` the margin never comes near zero with or without it; the",
        "  3 s nav outage, not saturation, is where most of its tip deviation comes from (the",
        "  tool follows the vehicle while the compensation is faded out, then glides back).",
        "- The margin in the frame is the latest complete one (rebuilt every few seconds, its",
        "  twelve walks started at different instants), so the loop runs on information seconds",
        "  old; that, and the 5 cm/s bound against drift speeds of a few cm/s, is why the",
        "  integral is slow.",
        "",
        f"{len(results)} runs, {meta['wall_time_s']:.0f} s wall time with "
        f"{meta['workers']} workers.",
        "",
    ]
    return "\n".join(lines)


def main(argv: Sequence[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0] if __doc__ else None)
    ap.add_argument("--json", action="store_true", help="print one JSON object")
    ap.add_argument(
        "--out", type=Path, default=RESULTS, help=f"output directory (default {RESULTS})"
    )
    ap.add_argument("--workers", type=int, default=WORKERS)
    ap.add_argument(
        "--duration", type=float, default=None, help="seconds per run (default: each scenario's)"
    )
    ap.add_argument(
        "--scenario", action="append", choices=SCENARIO_NAMES, help="only these (repeatable)"
    )
    args = ap.parse_args(argv)
    _quiet()
    names = args.scenario or list(SCENARIO_NAMES)
    jobs = [Job(n, sk, args.duration) for n in names for sk in (False, True)]
    wall0 = time.perf_counter()
    results = run_jobs(jobs, args.workers)
    meta = {
        "workers": args.workers,
        "wall_time_s": round(time.perf_counter() - wall0, 1),
        "threshold_m": THRESHOLD_M,
    }
    if args.json:
        runs = [{k: v for k, v in r.items() if k != "series"} for r in results]
        print(json.dumps({"meta": meta, "runs": runs}, indent=2))
        return 0
    args.out.mkdir(parents=True, exist_ok=True)
    png = plot(results, args.out / "station_keeping.png")
    md = args.out / "station_keeping.md"
    md.write_text(markdown(results, meta, png.name))
    print(f"wrote {md} and {png}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
