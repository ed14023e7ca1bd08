#!/usr/bin/env python3
"""Randomized robustness suite: the compensation on motion and sensors it was never tuned for.

Regenerate docs/results/robustness.md, robustness.json and robustness_efficiency.png::

    nice -n 10 .venv/bin/python tools/bench_robustness.py --out docs/results

Print one JSON object instead (``cases`` and ``summary``)::

    nice -n 10 .venv/bin/python tools/bench_robustness.py --json

Every case is drawn from one documented distribution (:func:`draw_case`,
seeded: ``--seed`` is the base seed, each case's seed is drawn from it with
numpy's ``SeedSequence``, none is picked by hand) and run in the in-process
co-simulation with four controllers on the same plant, the same vehicle
motion and the same sensor noise: ``uncompensated``, ``paper``, ``ours``
(hwconfig/orion7p.yaml as shipped, the same file for every case) and
``oracle`` (``ours`` fed the true future vehicle pose and trusting it in full:
the arm's own limit).
The daemon always runs the shipped configuration; the simulated world runs it
with the arm's *true* mount pose, which differs from the configured one by the
case's calibration error.

The distribution (uniform unless stated; "log-uniform" is uniform in log):

* **vehicle** (``irregular``, :mod:`orion_daemon.sim.scenario`): on x and y
  2-3 world sines each, on z a heave swell (period 6-16 s, 1-5 cm) plus one
  sine (0-2 cm), on roll, pitch and yaw 1-2 sines each; every sine has a
  log-uniform period in 4-40 s and a random phase. Per axis the amplitudes
  split a total (x, y: 3-12 cm; roll, pitch, yaw: 0.3-3°) with random weights,
  and a term's peak speed is capped at 8 cm/s. Body-frame surge, sway and
  heave: one sine each, 0-4 cm (2 cm for heave), period log-uniform 4-40 s.
  A random walk on all six axes (wander-rate σ 2-10 mm/s on x/y, 1-5 mm/s on
  z, 0.02-0.2 °/s on the angles, correlation time 5-20 s) bounded by a box of
  6/6/3 cm and 1°: attitude stays within ±4°.
* **navigation**: fixes log-uniform 1-10 Hz, position noise σ log-uniform
  1-20 mm, attitude noise σ log-uniform 0.02-0.3°, latency 0-0.4 s with a
  jitter of 0-20 % of it, dropouts 0-10 % of fixes, in a quarter of the cases
  one outage of 0.5-2.5 s, outliers 0-3 % of fixes with sizes log-uniform in
  0.2-3 m (random direction). A DVL in half of the cases: 4-10 Hz, noise σ
  2-20 mm/s, a constant bias of up to ±10 mm/s per axis, latency 0-0.1 s.
* **mount calibration error** (truth − config): a random direction of
  0-3 cm and a random rotation axis of 0-2°.
* **operator**: the master at the working pose of drift_station_keeping.yaml
  ± 0.1 rad per joint, still in half of the cases, otherwise slow sines on
  1-3 joints (0.02-0.08 rad, periods 15-40 s). Compensation is requested at
  8 s; every case runs 45 s and is scored from the engagement on.

Scores (per case and controller): ``rms_cm`` (x, y, z) and ``rms_norm_cm`` of
the tool tip's deviation from where the operator puts it, ``orient_rms_deg``
of its orientation (:class:`~orion_daemon.sim.deviation.TipDeviation`), and
``violations``: commands, as the simulated arm received them, beyond a
joint's position, velocity, acceleration or jerk limit (:func:`count_violations`).
Efficiency is ``1 − RMS_comp / RMS_uncomp`` (per axis, of the norm, of the
orientation). ``--quick``: 8 cases; ``--cases N``; ``--workers N`` (default:
every core, one process each); ``--dump DIR`` writes each case's scenario
YAML (loadable by ``load_scenario``) and its mount error.
"""

from __future__ import annotations

import argparse
import concurrent.futures
import dataclasses
import io
import json
import math
import multiprocessing
import os
import sys
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any, cast

REPO = Path(__file__).resolve().parents[1]
# This checkout's package, whatever an editable install elsewhere points at.
sys.path.insert(0, str(REPO))

import numpy as np
import yaml

from orion_daemon.config.limits import JointLimit
from orion_daemon.config.load import load_config
from orion_daemon.config.model import Config
from orion_daemon.runtime.logs import configure_logging
from orion_daemon.sim.cosim import ControllerName, run_cosim
from orion_daemon.sim.scenario import Scenario, scenario_from_dict

HWCONFIG = REPO / "hwconfig" / "orion7p.yaml"
RESULTS = REPO / "docs" / "results"
CONTROLLER_NAMES = ("uncompensated", "paper", "ours", "oracle")
AXES = ("x", "y", "z")
DEFAULT_SEED = 11
DEFAULT_CASES = 50
QUICK_CASES = 8
DURATION_S = 45.0
ENGAGE_S = 8.0
#: The working pose of tools/scenarios/drift_station_keeping.yaml (reach and limits there).
WORK_POSE = (0.0, 0.5, -0.7, 0.0, 0.7, 0.0)
PERIOD_RANGE_S = (4.0, 40.0)
MAX_TERM_SPEED_MPS = 0.08
MAX_MOUNT_ERROR_M = 0.03
MAX_MOUNT_ERROR_DEG = 2.0

# ------------------------------------------------------------------ the distribution


def _log_uniform(rng: np.random.Generator, lo: float, hi: float) -> float:
    return float(math.exp(rng.uniform(math.log(lo), math.log(hi))))


def _period(rng: np.random.Generator) -> float:
    return round(_log_uniform(rng, *PERIOD_RANGE_S), 3)


def _phase(rng: np.random.Generator) -> float:
    return round(float(rng.uniform(0.0, 2.0 * math.pi)), 4)


def _split(rng: np.random.Generator, total: float, n: int) -> list[float]:
    w = rng.dirichlet(np.ones(n))
    return [float(total * x) for x in w]


def _translation_sines(
    rng: np.random.Generator, axis: str, total_m: float, n: int
) -> list[dict[str, Any]]:
    out = []
    for a in _split(rng, total_m, n):
        period = _period(rng)
        a = min(a, MAX_TERM_SPEED_MPS * period / (2.0 * math.pi))
        out.append(
            {"axis": axis, "amplitude": round(a, 5), "period_s": period, "phase_rad": _phase(rng)}
        )
    return out


def _random_direction(rng: np.random.Generator) -> np.ndarray:
    v = rng.standard_normal(3)
    return v / (float(np.linalg.norm(v)) or 1.0)


@dataclasses.dataclass(frozen=True)
class Case:
    """One drawn case: the scenario (as validated data) and the mount-pose error."""

    name: str
    seed: int
    scenario_data: dict[str, Any]
    mount_error_m: tuple[float, float, float]
    mount_error_deg: tuple[float, float, float]

    def scenario(self) -> Scenario:
        return scenario_from_dict(self.scenario_data, f"case {self.name}")

    def conditions(self) -> dict[str, Any]:
        """The case's drawn conditions in a few numbers (for tables)."""
        nav = self.scenario_data["nav"]
        master = self.scenario_data["master"]
        return {
            "nav_rate_hz": nav["rate_hz"],
            "nav_sigma_mm": round(nav["sigma_position_m"] * 1000.0, 2),
            "nav_latency_s": nav["latency_s"],
            "dropout": nav["dropout_probability"],
            "outages": len(nav.get("outages", [])),
            "outlier": nav["outlier_probability"],
            "dvl": nav.get("dvl") is not None,
            "mount_error_cm": round(float(np.linalg.norm(self.mount_error_m)) * 100.0, 2),
            "mount_error_deg": round(float(np.linalg.norm(self.mount_error_deg)), 2),
            "master_moving": bool(master.get("sines")),
        }


def draw_case(index: int, seed: int) -> Case:
    """Case ``index`` of the suite, drawn from ``seed`` alone (module docstring)."""
    rng = np.random.default_rng(seed)
    sines: list[dict[str, Any]] = []
    for axis in ("x", "y"):
        sines += _translation_sines(rng, axis, rng.uniform(0.03, 0.12), int(rng.integers(2, 4)))
    sines.append(
        {
            "axis": "z",
            "amplitude": round(float(rng.uniform(0.01, 0.05)), 5),
            "period_s": round(float(rng.uniform(6.0, 16.0)), 3),
            "phase_rad": _phase(rng),
        }
    )
    sines += _translation_sines(rng, "z", rng.uniform(0.0, 0.02), 1)
    for axis in ("roll", "pitch", "yaw"):
        n = int(rng.integers(1, 3))
        for a in _split(rng, rng.uniform(0.3, 3.0), n):
            sines.append(
                {
                    "axis": axis,
                    "amplitude": round(a, 4),
                    "period_s": _period(rng),
                    "phase_rad": _phase(rng),
                }
            )
    for axis, top in (("surge", 0.04), ("sway", 0.04), ("heave", 0.02)):
        sines += _translation_sines(rng, axis, rng.uniform(0.0, top), 1)
    walk = {
        "sigma_mps": [
            round(float(rng.uniform(0.002, 0.01)), 5),
            round(float(rng.uniform(0.002, 0.01)), 5),
            round(float(rng.uniform(0.001, 0.005)), 5),
        ],
        "sigma_dps": [round(float(rng.uniform(0.02, 0.2)), 4) for _ in range(3)],
        "tau_s": round(float(rng.uniform(5.0, 20.0)), 3),
        "box_m": [0.06, 0.06, 0.03],
        "box_deg": [1.0, 1.0, 1.0],
    }
    latency = round(float(rng.uniform(0.0, 0.4)), 4)
    nav: dict[str, Any] = {
        "rate_hz": round(_log_uniform(rng, 1.0, 10.0), 3),
        "latency_s": latency,
        "latency_jitter_s": round(latency * float(rng.uniform(0.0, 0.2)), 4),
        "sigma_position_m": round(_log_uniform(rng, 0.001, 0.02), 5),
        "sigma_angle_rad": round(math.radians(_log_uniform(rng, 0.02, 0.3)), 6),
        "dropout_probability": round(float(rng.uniform(0.0, 0.1)), 4),
        "outlier_probability": round(float(rng.uniform(0.0, 0.03)), 4),
        "outlier_position_m": 0.2,
        "outlier_position_max_m": 3.0,
    }
    if rng.random() < 0.25:
        nav["outages"] = [
            {
                "start_s": round(float(rng.uniform(ENGAGE_S + 5.0, DURATION_S - 5.0)), 3),
                "duration_s": round(float(rng.uniform(0.5, 2.5)), 3),
            }
        ]
    if rng.random() < 0.5:
        nav["dvl"] = {
            "rate_hz": round(float(rng.uniform(4.0, 10.0)), 3),
            "sigma_mps": round(_log_uniform(rng, 0.002, 0.02), 5),
            "bias_mps": [round(float(rng.uniform(-0.01, 0.01)), 5) for _ in range(3)],
            "latency_s": round(float(rng.uniform(0.0, 0.1)), 4),
        }
    q0 = [round(q + float(rng.uniform(-0.1, 0.1)), 4) for q in WORK_POSE]
    master: dict[str, Any] = {
        "q0": q0,
        "jaw": 0.05,
        "comp": False,
        "switches": [{"t_s": ENGAGE_S, "comp": True}],
    }
    if rng.random() < 0.5:
        joints = rng.choice(6, size=int(rng.integers(1, 4)), replace=False)
        master["sines"] = [
            {
                "joint": int(j),
                "amplitude_rad": round(float(rng.uniform(0.02, 0.08)), 4),
                "period_s": round(float(rng.uniform(15.0, 40.0)), 3),
                "phase_rad": _phase(rng),
            }
            for j in sorted(joints)
        ]
    mount_m = _random_direction(rng) * rng.uniform(0.0, MAX_MOUNT_ERROR_M)
    mount_deg = _random_direction(rng) * rng.uniform(0.0, MAX_MOUNT_ERROR_DEG)
    name = f"case{index:02d}"
    data = {
        "name": name,
        "description": f"bench_robustness case {index}, seed {seed}",
        "duration_s": DURATION_S,
        "seed": seed,
        "vehicle": {"type": "irregular", "sines": sines, "random_walk": walk},
        "nav": nav,
        "master": master,
    }
    case = Case(
        name,
        seed,
        data,
        tuple(round(float(x), 5) for x in mount_m),  # type: ignore[arg-type]
        tuple(round(float(x), 4) for x in mount_deg),  # type: ignore[arg-type]
    )
    case.scenario()  # validated exactly as a scenario file is
    return case


def case_seeds(base_seed: int, n: int) -> list[int]:
    """``n`` case seeds drawn from ``base_seed`` (31-bit, so they fit a scenario's ``seed``)."""
    state = np.random.SeedSequence(base_seed).generate_state(n, dtype=np.uint32)
    return [int(s) & 0x7FFFFFFF for s in state]


def true_world_config(cfg: Config, case: Case) -> Config:
    """The simulated world: ``cfg`` with the arm's true mount (configured + the error)."""
    mount = cfg.arm.mount
    (x, y, z), (ex, ey, ez) = mount.xyz, case.mount_error_m
    (r, p, w), (er, ep, ew) = mount.rpy, (math.radians(a) for a in case.mount_error_deg)
    true_mount = dataclasses.replace(
        mount, xyz=(x + ex, y + ey, z + ez), rpy=(r + er, p + ep, w + ew)
    )
    return dataclasses.replace(cfg, arm=dataclasses.replace(cfg.arm, mount=true_mount))


# ------------------------------------------------------------------ limit violations

#: Window (command periods) of the finite differences for velocity, acceleration, jerk.
DIFF_WINDOW = {"velocity": 5, "acceleration": 10, "jerk": 20}


def command_quantum_rad(cfg: Config) -> float:
    """The coarsest joint resolution of the command frames (from the DBC)."""
    import cantools

    db = cantools.database.load_file(str(cfg.can.dbc))
    assert isinstance(db, cantools.database.can.Database)
    scales = [
        abs(float(sig.scale))
        for msg in db.messages
        if msg.frame_id in (256, 257)
        for sig in msg.signals
        if sig.name.startswith("J")
    ]
    return max(scales)


def count_violations(
    t: np.ndarray,
    q: np.ndarray,
    limits: Sequence[JointLimit],
    period_s: float,
    quantum_rad: float,
) -> dict[str, int]:
    """Commands beyond a joint limit, as received: position, velocity, acceleration, jerk.

    ``t`` (C,), ``q`` (C, n): every accepted command half with the full joint
    vector after it; halves received at one instant are one command. Over each
    run of commands ``period_s`` apart, the n-th derivative is the n-th
    difference across ``DIFF_WINDOW`` periods: a B-spline-weighted average of
    the true derivative, so it exceeds the limit only where the true one does,
    plus the most quantisation can add (``e = quantum/2`` per value: ``2e/T``,
    ``4e/T²``, ``8e/T³`` for a window ``T``: 4 mm/s, 0.04 rad/s², 0.1 rad/s³
    at 100 Hz and 0.0002 rad). Excursions shorter than the window are averaged
    down (a 5 rad/s oscillation's jerk by 12 %) and can be missed; the output
    stage's own unquantised checks are in the tests.
    Returns the count of flagged commands per kind and ``total`` (flagged by
    any kind, counted once).
    """
    out = {"position": 0, "velocity": 0, "acceleration": 0, "jerk": 0, "total": 0}
    if len(t) == 0:
        return out
    # one command per instant: the last half received at it carries both
    keep = np.append(np.diff(t) > 1e-9, True)
    t, q = t[keep], q[keep]
    e = 0.5 * quantum_rad
    rel = 1.0 + 1e-6
    lo = np.array([lim.min for lim in limits]) - e
    hi = np.array([lim.max for lim in limits]) + e
    bad = np.zeros(len(t), dtype=bool)
    pos_bad = ((q < lo) | (q > hi)).any(axis=1)
    out["position"] = int(np.count_nonzero(pos_bad))
    bad |= pos_bad
    # runs of evenly spaced commands
    gaps = np.abs(np.diff(t) - period_s) > 0.01 * period_s
    starts = np.concatenate(([0], np.nonzero(gaps)[0] + 1))
    ends = np.concatenate((np.nonzero(gaps)[0] + 1, [len(t)]))
    coeffs = {"velocity": (-1.0, 1.0), "acceleration": (1.0, -2.0, 1.0)}
    coeffs["jerk"] = (-1.0, 3.0, -3.0, 1.0)
    limit_of = {
        "velocity": np.array([lim.velocity for lim in limits]),
        "acceleration": np.array([lim.acceleration for lim in limits]),
        "jerk": np.array([lim.jerk for lim in limits]),
    }
    for kind, c in coeffs.items():
        k = DIFF_WINDOW[kind]
        order = len(c) - 1
        span = k * period_s
        tol = (2.0**order) * e / span**order
        flagged = np.zeros(len(t), dtype=bool)
        for s0, s1 in zip(starts, ends, strict=True):
            seg = q[s0:s1]
            m = len(seg) - order * k
            if m <= 0:
                continue
            d = sum(ci * seg[j * k : j * k + m] for j, ci in enumerate(c)) / span**order
            over = (np.abs(d) > limit_of[kind] * rel + tol).any(axis=1)
            # the command that completes the window is the one that broke the limit
            flagged[s0 + order * k : s1] |= over
        out[kind] = int(np.count_nonzero(flagged))
        bad |= flagged
    out["total"] = int(np.count_nonzero(bad))
    return out


# ------------------------------------------------------------------ one run


@dataclasses.dataclass(frozen=True)
class Job:
    index: int
    seed: int
    controller: str
    duration_s: float = DURATION_S


def _quiet() -> None:
    configure_logging("warning")


def run_job(job: Job) -> dict[str, Any]:
    """One case with one controller; plain data back (picklable)."""
    _quiet()
    cfg = load_config(HWCONFIG)
    case = draw_case(job.index, job.seed)
    res = run_cosim(
        cfg,
        case.scenario(),
        controller=cast(ControllerName, job.controller),
        sim_cfg=true_world_config(cfg, case),
        duration_s=job.duration_s,
    )
    dev = res.deviation()
    log = res.log
    viol = count_violations(
        log.cmd_t, log.cmd_q, cfg.arm.joints, 1.0 / cfg.tasks.command_hz, command_quantum_rad(cfg)
    )
    engaged = res.engage is not None and res.engage.ok
    return {
        "case": case.name,
        "seed": case.seed,
        "controller": job.controller,
        "rms_cm": list(dev.rms_cm),
        "rms_norm_cm": dev.rms_norm_cm,
        "orient_rms_deg": dev.orient_rms_deg,
        "violations": viol["total"],
        "violations_by_kind": {k: v for k, v in viol.items() if k != "total"},
        "max_norm_cm": dev.max_norm_cm,
        "orient_max_deg": dev.orient_max_deg,
        "engaged": engaged if job.controller != "uncompensated" else None,
        "engage_message": None if res.engage is None else res.engage.message,
        "wall_time_s": round(res.wall_time_s, 3),
    }


def run_jobs(jobs: Sequence[Job], workers: int, progress: bool = False) -> list[dict[str, Any]]:
    """Every job, in order; ``progress``: one line on stderr per finished run."""
    t0 = time.perf_counter()

    def report(k: int, r: dict[str, Any]) -> None:
        if progress:
            print(
                f"[{k}/{len(jobs)} {time.perf_counter() - t0:6.0f} s] {r['case']} "
                f"{r['controller']}: RMS |d| {r['rms_norm_cm']:.2f} cm",
                file=sys.stderr,
                flush=True,
            )

    if workers <= 1:
        out = []
        for k, j in enumerate(jobs, 1):
            out.append(run_job(j))
            report(k, out[-1])
        return out
    ctx = multiprocessing.get_context("spawn")
    with concurrent.futures.ProcessPoolExecutor(workers, mp_context=ctx, initializer=_quiet) as ex:
        futures = [ex.submit(run_job, j) for j in jobs]
        for k, f in enumerate(concurrent.futures.as_completed(futures), 1):
            report(k, f.result())
        return [f.result() for f in futures]


# ------------------------------------------------------------------ summary


def _eff(comp: float, unc: float) -> float | None:
    return 1.0 - comp / unc if unc > 0.0 else None


def efficiencies(by: dict[tuple[str, str], dict[str, Any]], case: str, ctl: str) -> dict[str, Any]:
    """Efficiency of ``ctl`` on ``case``: per axis, of the norm and of the orientation."""
    u = by[(case, "uncompensated")]
    c = by[(case, ctl)]
    out: dict[str, Any] = {
        axis: _eff(c["rms_cm"][k], u["rms_cm"][k]) for k, axis in enumerate(AXES)
    }
    out["norm"] = _eff(c["rms_norm_cm"], u["rms_norm_cm"])
    out["orient"] = _eff(c["orient_rms_deg"], u["orient_rms_deg"])
    return out


def _q(values: Sequence[float], p: float) -> float | None:
    return float(np.percentile(values, p)) if values else None


def summarize(rows: Sequence[dict[str, Any]], cases: Sequence[str]) -> dict[str, Any]:
    """The figures of issue 11's "Done when", over ``cases``."""
    by = {(r["case"], r["controller"]): r for r in rows}
    present = sorted({r["controller"] for r in rows}, key=CONTROLLER_NAMES.index)
    eff = {c: {k: efficiencies(by, k, c) for k in cases} for c in present if c != "uncompensated"}
    out: dict[str, Any] = {"n_cases": len(cases), "controllers": present}
    out["efficiency_norm"] = {
        c: {
            "median": _q([e["norm"] for e in eff[c].values() if e["norm"] is not None], 50),
            "p10": _q([e["norm"] for e in eff[c].values() if e["norm"] is not None], 10),
            "min": min((e["norm"] for e in eff[c].values() if e["norm"] is not None), default=None),
        }
        for c in eff
    }
    for c in ("ours", "paper", "oracle"):
        if c not in eff:
            continue
        counts = {
            key: sum(1 for e in eff[c].values() if e[key] is not None and e[key] >= 0.0)
            for key in (*AXES, "orient")
        }
        counts["all"] = sum(
            1
            for e in eff[c].values()
            if all(e[key] is not None and e[key] >= 0.0 for key in (*AXES, "orient"))
        )
        out[f"{c}_efficiency_nonnegative_cases"] = counts
    if "ours" in eff and "oracle" in eff:
        ratios = [
            eff["ours"][k]["norm"] / eff["oracle"][k]["norm"]
            for k in cases
            if eff["oracle"][k]["norm"] is not None and eff["oracle"][k]["norm"] > 0.0
        ]
        out["eff_ours_over_oracle"] = {
            "median": _q(ratios, 50),
            "p10": _q(ratios, 10),
            "cases": len(ratios),
        }
    if "ours" in eff and "paper" in eff:
        rr = [
            by[(k, "ours")]["rms_norm_cm"] / by[(k, "paper")]["rms_norm_cm"]
            for k in cases
            if by[(k, "paper")]["rms_norm_cm"] > 0.0
        ]
        out["rms_ours_over_paper_median"] = _q(rr, 50)
        out["share_ours_le_paper"] = (
            sum(
                1
                for k in cases
                if by[(k, "ours")]["rms_norm_cm"] <= by[(k, "paper")]["rms_norm_cm"]
            )
            / len(cases)
            if cases
            else None
        )
    out["violations_total"] = sum(r["violations"] for r in rows)
    out["violations_by_controller"] = {
        c: sum(r["violations"] for r in rows if r["controller"] == c) for c in present
    }
    out["engage_refused"] = {
        c: sum(1 for r in rows if r["controller"] == c and r["engaged"] is False)
        for c in present
        if c != "uncompensated"
    }
    out["rms_norm_cm_median"] = {
        c: _q([by[(k, c)]["rms_norm_cm"] for k in cases], 50) for c in present
    }
    out["orient_rms_deg_median"] = {
        c: _q([by[(k, c)]["orient_rms_deg"] for k in cases], 50) for c in present
    }
    out["done_when"] = _done_when(out)
    return out


def _done_when(s: dict[str, Any]) -> dict[str, Any]:
    """Each target of the issue with today's value and whether it is met."""
    n = s["n_cases"]
    goals: dict[str, Any] = {}
    nonneg = s.get("ours_efficiency_nonnegative_cases")
    if nonneg is not None:
        goals["ours_eff_nonnegative_every_axis_and_orientation"] = {
            "value": nonneg["all"],
            "target": n,
            "met": nonneg["all"] == n,
        }
    goals["no_limit_violation"] = {
        "value": s["violations_total"],
        "target": 0,
        "met": s["violations_total"] == 0,
    }
    ratio = s.get("eff_ours_over_oracle")
    if ratio is not None and ratio["median"] is not None:
        goals["eff_ours_over_oracle_median"] = {
            "value": ratio["median"],
            "target": 0.8,
            "met": ratio["median"] >= 0.8,
        }
        goals["eff_ours_over_oracle_p10"] = {
            "value": ratio["p10"],
            "target": 0.5,
            "met": ratio["p10"] >= 0.5,
        }
    if s.get("rms_ours_over_paper_median") is not None:
        v = s["rms_ours_over_paper_median"]
        goals["rms_ours_over_paper_median"] = {"value": v, "target": 0.5, "met": v <= 0.5}
        sh = s["share_ours_le_paper"]
        goals["share_ours_le_paper"] = {"value": sh, "target": 0.95, "met": sh >= 0.95}
    return goals


# ------------------------------------------------------------------ report


def _f(x: float | None, digits: int = 2) -> str:
    return "–" if x is None or not math.isfinite(x) else f"{x:.{digits}f}"


def markdown(result: dict[str, Any], conditions: dict[str, dict[str, Any]]) -> str:
    s = result["summary"]
    meta = result["meta"]
    by = {(r["case"], r["controller"]): r for r in result["cases"]}
    cases = list(conditions)
    out = io.StringIO()
    out.write("# Robustness suite: randomized motion, sensors and calibration\n\n")
    out.write(
        f"{s['n_cases']} cases drawn from base seed {meta['base_seed']} "
        f"(`tools/bench_robustness.py`; the distribution is in its docstring), "
        f"{meta['duration_s']:g} s each, compensation requested at {meta['engage_s']:g} s "
        "and scored from there. Same plant, motion and sensor noise for every "
        "controller; the daemon runs hwconfig/orion7p.yaml as shipped, the simulated "
        "world the same with the case's mount-pose error. Regenerate with:\n\n"
        "    nice -n 10 .venv/bin/python tools/bench_robustness.py --out docs/results\n\n"
    )
    out.write("## Done when (issue 11)\n\n| target | today | goal | met |\n|---|---|---|---|\n")
    for key, g in s["done_when"].items():
        out.write(
            f"| {key} | {_f(g['value'], 3)} | {g['target']} | {'yes' if g['met'] else 'no'} |\n"
        )
    out.write("\n## Per controller\n\n")
    out.write(
        "| controller | median RMS \\|d\\| cm | median orient. RMS ° | median eff. | "
        "p10 eff. | min eff. | eff ≥ 0 x/y/z/orient/all | violations | refused |\n"
        "|---|---|---|---|---|---|---|---|---|\n"
    )
    for c in s["controllers"]:
        e = s["efficiency_norm"].get(c, {})
        nn = s.get(f"{c}_efficiency_nonnegative_cases")
        nn_s = "–" if nn is None else "/".join(str(nn[k]) for k in ("x", "y", "z", "orient", "all"))
        out.write(
            f"| {c} | {_f(s['rms_norm_cm_median'][c])} | {_f(s['orient_rms_deg_median'][c])} | "
            f"{_f(e.get('median'), 3)} | {_f(e.get('p10'), 3)} | {_f(e.get('min'), 3)} | "
            f"{nn_s} | {s['violations_by_controller'][c]} | "
            f"{s['engage_refused'].get(c, '–')} |\n"
        )
    out.write(
        "\nEfficiency = 1 − RMS\\|d\\|(controller) / RMS\\|d\\|(uncompensated) per case; "
        '"eff ≥ 0" counts cases. Violations: commands as received by the simulated arm '
        "beyond a position/velocity/acceleration/jerk limit.\n\n"
        "![efficiency per case](robustness_efficiency.png)\n\n## Cases\n\n"
    )
    out.write(
        "| case | nav Hz | σ mm | latency s | drop | outlier | DVL | mount cm/° | master | "
        + " | ".join(f"{c} RMS cm / °" for c in s["controllers"])
        + " |\n|"
        + "---|" * (9 + len(s["controllers"]))
        + "\n"
    )
    for k in cases:
        c = conditions[k]
        cells = [
            f"{_f(by[(k, ctl)]['rms_norm_cm'])} / {_f(by[(k, ctl)]['orient_rms_deg'])}"
            + (f" ({by[(k, ctl)]['violations']} viol.)" if by[(k, ctl)]["violations"] else "")
            for ctl in s["controllers"]
        ]
        out.write(
            f"| {k} | {c['nav_rate_hz']:.1f} | {c['nav_sigma_mm']:.1f} | "
            f"{c['nav_latency_s']:.2f} | {100 * c['dropout']:.0f} %"
            f"{' +outage' if c['outages'] else ''} | {100 * c['outlier']:.1f} % | "
            f"{'yes' if c['dvl'] else 'no'} | "
            f"{c['mount_error_cm']:.1f}/{c['mount_error_deg']:.1f} | "
            f"{'moving' if c['master_moving'] else 'still'} | " + " | ".join(cells) + " |\n"
        )
    out.write(
        f"\nWall time {meta['wall_time_s']:.0f} s with {meta['workers']} worker processes "
        "(shared machine: timing is indicative only).\n"
    )
    return out.getvalue()


def plot(result: dict[str, Any], path: Path) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rows = result["cases"]
    by = {(r["case"], r["controller"]): r for r in rows}
    cases = sorted({r["case"] for r in rows})
    present = result["summary"]["controllers"]
    colours = {"paper": "tab:orange", "ours": "tab:blue", "oracle": "tab:green"}
    eff = {
        c: {k: efficiencies(by, k, c)["norm"] for k in cases}
        for c in ("paper", "ours", "oracle")
        if c in present
    }
    key = "ours" if "ours" in eff else next(iter(eff))
    order = sorted(cases, key=lambda k: eff[key][k] if eff[key][k] is not None else -math.inf)
    fig, ax = plt.subplots(figsize=(10, 4.5))
    x = np.arange(len(order))
    for c, vals in eff.items():
        y = [vals[k] if vals[k] is not None else math.nan for k in order]
        ax.plot(x, y, "o-" if c == key else "o", ms=4, lw=1, color=colours[c], label=c)
    ax.axhline(0.0, color="k", lw=0.8)
    ax.set_xlabel(f"case, sorted by efficiency of {key}")
    ax.set_ylabel("efficiency 1 − RMS|d| / RMS|d| uncompensated")
    ax.set_title(f"Robustness suite: {len(cases)} drawn cases")
    ax.set_ylim(max(-1.0, ax.get_ylim()[0]), 1.0)
    ax.grid(alpha=0.3)
    ax.legend(loc="lower right")
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)
    return path


# ------------------------------------------------------------------ main


def main(argv: Sequence[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=(__doc__ or "").split("\n\n")[0])
    ap.add_argument("--quick", action="store_true", help=f"{QUICK_CASES} cases")
    ap.add_argument("--cases", type=int, help=f"number of cases (default {DEFAULT_CASES})")
    ap.add_argument("--seed", type=int, default=DEFAULT_SEED, help="base seed of the draw")
    ap.add_argument("--json", action="store_true", help="print one JSON object only")
    ap.add_argument("--out", type=Path, help="write robustness.md and the plot here")
    ap.add_argument("--dump", type=Path, help="write each case's scenario YAML here")
    ap.add_argument(
        "--controllers",
        default=",".join(CONTROLLER_NAMES),
        help="comma-separated subset (uncompensated is always run)",
    )
    ap.add_argument("--workers", type=int, default=os.cpu_count() or 1)
    ap.add_argument("--progress", action="store_true", help="a line on stderr per finished run")
    ap.add_argument(
        "--duration",
        type=float,
        default=DURATION_S,
        help=f"seconds per run (default {DURATION_S:g}; shorter only for smoke tests)",
    )
    args = ap.parse_args(argv)
    _quiet()
    n = args.cases if args.cases is not None else (QUICK_CASES if args.quick else DEFAULT_CASES)
    if n < 1:
        ap.error("--cases must be ≥ 1")
    if not ENGAGE_S + 1.0 <= args.duration <= DURATION_S:
        ap.error(f"--duration must lie in [{ENGAGE_S + 1.0:g}, {DURATION_S:g}] s")
    controllers = ["uncompensated"] + [
        c.strip() for c in args.controllers.split(",") if c.strip() and c.strip() != "uncompensated"
    ]
    for c in controllers:
        if c not in CONTROLLER_NAMES:
            ap.error(f"--controllers: {c!r} is not one of {', '.join(CONTROLLER_NAMES)}")
    say = (lambda *a: print(*a, file=sys.stderr)) if args.json else print
    seeds = case_seeds(args.seed, n)
    cases = [draw_case(i, s) for i, s in enumerate(seeds)]
    if args.dump is not None:
        args.dump.mkdir(parents=True, exist_ok=True)
        for case in cases:
            text = yaml.safe_dump(case.scenario_data, sort_keys=False)
            (args.dump / f"{case.name}.yaml").write_text(
                f"# mount error (truth - config): {list(case.mount_error_m)} m, "
                f"{list(case.mount_error_deg)} deg\n" + text
            )
    jobs = [Job(i, s, c, args.duration) for i, s in enumerate(seeds) for c in controllers]
    wall0 = time.perf_counter()
    rows = run_jobs(jobs, args.workers, progress=args.progress)
    wall = time.perf_counter() - wall0
    names = [c.name for c in cases]
    result: dict[str, Any] = {
        "cases": rows,
        "summary": summarize(rows, names),
        "meta": {
            "base_seed": args.seed,
            "n_cases": n,
            "duration_s": args.duration,
            "engage_s": ENGAGE_S,
            "workers": args.workers,
            "wall_time_s": wall,
            "conditions": {c.name: c.conditions() for c in cases},
        },
    }
    if args.out is not None:
        args.out.mkdir(parents=True, exist_ok=True)
        md = markdown(result, result["meta"]["conditions"])
        (args.out / "robustness.md").write_text(md)
        (args.out / "robustness.json").write_text(json.dumps(result, indent=1) + "\n")
        png = plot(result, args.out / "robustness_efficiency.png")
        say(f"wrote robustness.md, robustness.json and {png.name} in {args.out}")
    if args.json:
        print(json.dumps(result))
    else:
        say(json.dumps(result["summary"], indent=1))
    say(f"wall time {wall:.1f} s ({len(jobs)} runs, {args.workers} workers)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
