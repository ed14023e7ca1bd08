"""Benchmark ArmKinematics.solve(): µs per solve and iterations.

Cases:
  warm_mid  a 1 s sinusoidal tool path (5/4/3 cm) sampled at 100 Hz (a few mm
            per step) around a pose inside all limits, each solve warm-started
            from the previous solution
  warm_home the same path around the facts-file home pose (at the shoulder
            and pitch limits, so mostly saturated)
  cold      random reachable targets, seeded from home
  saturated a target walking out of reach along the arm in 5 mm steps, warm
  closed    the closed-form solver alone (all branches) on the cold targets

Usage: python tools/bench_ik.py [--urdf PATH] [--repeat N] [--json]
"""

from __future__ import annotations

import argparse
import json
import math
import statistics
import sys
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import pinocchio as pin

from orion_daemon.config.motion import IkParams
from orion_daemon.motion.kinematics import ArmKinematics, IkResult, load_arm_model

JOINTS = ("azimuth", "shoulder", "elbow", "roll", "pitch", "wrist")
HOME = np.array([0.0, 1.57, -1.57, 0.0, 1.57, 0.0])
#: A pose well inside every limit. The facts-file home pose sits within 1 mrad of
#: the shoulder and pitch limits, so most tool motions around it are past limits.
MID = np.array([0.0, 0.8, -0.6, 0.0, 0.9, 0.0])
DEFAULT_URDF = Path(__file__).resolve().parents[1] / "hwconfig" / "orion7p.urdf"


def _stats(samples_s: Sequence[float], iterations: Sequence[int], ok: int) -> dict[str, Any]:
    us = sorted(1e6 * s for s in samples_s)
    p99 = us[min(len(us) - 1, math.ceil(0.99 * len(us)) - 1)]
    return {
        "n": len(us),
        "median_us": round(statistics.median(us), 1),
        "p99_us": round(p99, 1),
        "iterations_median": statistics.median(iterations) if iterations else 0,
        "iterations_max": max(iterations) if iterations else 0,
        "ok": ok,
    }


def _timed(arm: ArmKinematics, target: pin.SE3, seed: np.ndarray) -> tuple[float, IkResult]:
    t0 = time.perf_counter()
    result = arm.solve(target, seed)
    return time.perf_counter() - t0, result


def bench_warm(arm: ArmKinematics, centre_q: np.ndarray, repeat: int) -> dict[str, Any]:
    centre = arm.fk(centre_q)
    rate_hz, duration_s = 100.0, 1.0
    amplitude = np.array([0.05, 0.04, 0.03])  # m: 5 cm surge, 4 cm sway, 3 cm heave
    freq = np.array([1.0, 0.5, 1.0])  # Hz
    times: list[float] = []
    iterations: list[int] = []
    ok = 0
    for _ in range(repeat):
        q = centre_q.copy()
        for k in range(int(rate_hz * duration_s)):
            t = k / rate_hz
            offset = amplitude * np.sin(2.0 * math.pi * freq * t)
            target = pin.SE3(centre.rotation, centre.translation + offset)
            dt, result = _timed(arm, target, q)
            times.append(dt)
            iterations.append(result.iterations)
            ok += result.converged
            q = result.q
    return _stats(times, iterations, ok)


def _cold_targets(arm: ArmKinematics, n: int) -> list[pin.SE3]:
    rng = np.random.default_rng(1)
    return [arm.fk(rng.uniform(arm.lower, arm.upper)) for _ in range(n)]


def bench_cold(arm: ArmKinematics, targets: Sequence[pin.SE3]) -> dict[str, Any]:
    times: list[float] = []
    iterations: list[int] = []
    ok = 0
    for target in targets:
        dt, result = _timed(arm, target, HOME)
        times.append(dt)
        iterations.append(result.iterations)
        ok += result.converged
    return _stats(times, iterations, ok)


def bench_saturated(arm: ArmKinematics) -> dict[str, Any]:
    start = arm.fk(HOME)
    shoulder = np.array([0.0696, 0.0, 0.0154])
    direction = (start.translation - shoulder) / np.linalg.norm(start.translation - shoulder)
    q = HOME.copy()
    times: list[float] = []
    iterations: list[int] = []
    saturated = 0
    for k in range(250):
        target = pin.SE3(start.rotation, start.translation + 0.005 * k * direction)
        dt, result = _timed(arm, target, q)
        if result.saturated:
            times.append(dt)
            iterations.append(result.iterations)
            saturated += 1
        q = result.q
    return _stats(times, iterations, saturated)


def bench_closed_form(arm: ArmKinematics, targets: Sequence[pin.SE3]) -> dict[str, Any]:
    times: list[float] = []
    ok = 0
    for target in targets:
        t0 = time.perf_counter()
        solutions = arm.closed_form(target, HOME)
        times.append(time.perf_counter() - t0)
        ok += bool(solutions)
    return _stats(times, [], ok)


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0] if __doc__ else None)
    parser.add_argument("--urdf", type=Path, default=DEFAULT_URDF)
    parser.add_argument("--tool-frame", default="tool_link")
    parser.add_argument("--repeat", type=int, default=5, help="passes over the warm path")
    parser.add_argument("--cold", type=int, default=300, help="number of cold targets")
    parser.add_argument("--json", action="store_true", help="print one JSON object")
    args = parser.parse_args(argv)

    model = load_arm_model(args.urdf, JOINTS, args.tool_frame)
    arm = ArmKinematics(
        model, args.tool_frame, model.lowerPositionLimit, model.upperPositionLimit, IkParams()
    )
    targets = _cold_targets(arm, args.cold)
    arm.solve(arm.fk(HOME), HOME)  # warm up caches and lazy imports
    results = {
        "warm_mid": bench_warm(arm, MID, args.repeat),
        "warm_home": bench_warm(arm, HOME, args.repeat),
        "cold": bench_cold(arm, targets),
        "saturated": bench_saturated(arm),
        "closed_form": bench_closed_form(arm, targets),
    }
    if args.json:
        print(json.dumps(results, sort_keys=True))
        return 0
    header = ("case", "n", "median µs", "p99 µs", "iter med", "iter max", "ok")
    print(f"{header[0]:<12}" + "".join(f"{h:>10}" for h in header[1:]))
    for name, r in results.items():
        print(
            f"{name:<12}{r['n']:>10}{r['median_us']:>10.1f}{r['p99_us']:>10.1f}"
            f"{r['iterations_median']:>10}{r['iterations_max']:>10}{r['ok']:>6}"
        )
    print("ok: converged (warm, cold), saturated (saturated), solutions found (closed_form)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
