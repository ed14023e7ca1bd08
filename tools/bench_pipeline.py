#!/usr/bin/env python3
"""Cost of one compensated control cycle, stage by stage, for both predictors.

    python tools/bench_pipeline.py [--cycles N] [--json]

One cycle is what the daemon does per command tick in compensated mode, run
back to back on this machine: decode a master-arm frame, predict the vehicle
pose (with a navigation fix folded in every 10th cycle, as 5 Hz navigation at
a 50 Hz predictor rate), compensation + IK (warm-started), one ruckig step,
encode the three command frames. The vehicle moves on a 6-DOF drift, so the IK
target moves every cycle. Each stage is timed with perf_counter; medians and
p99 over all cycles after a warm-up. ``--json`` prints one object for the
default predictor (keys cycle_p50_us, cycle_p99_us, predict_us, ik_us,
ik_iterations, ruckig_us, floor_us, cycle_over_floor) with the per-predictor
figures under "predictors".

floor_us: what the same library work costs with no glue around it, timed in
the same run: one pinocchio FK (forwardKinematics + updateFramePlacement);
for the IK at the cycle's median iteration count n (at least one), n + 1
residuals (computeFrameJacobian, log3) and n 6×6 solves; for the
feed-forward two computeFrameJacobian and one 6×6 solve; one ruckig update
of the configured output interface; the three command encodes; in a tight
loop on preallocated arrays. cycle_p50_us / floor_us is what the Python around them
costs (target ≤ 2).

``--gap-ms G``: the default predictor's cycle and floor timed once more with
a sleep of G ms before each (``cycle_gap_p50_us``, ``floor_gap_us``,
``gap_ms``), as the daemon's cycles run on the real clock: after each sleep
the caches are cold, and back-to-back figures understate what a cycle costs
there.
"""

from __future__ import annotations

import argparse
import dataclasses
import gc
import json
import statistics
import sys
import time
from pathlib import Path
from typing import Literal

import numpy as np
import pinocchio as pin
from ruckig import ControlInterface, InputParameter, OutputParameter, Ruckig

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from orion_daemon.can.codec import Codec
from orion_daemon.config.load import load_config
from orion_daemon.config.model import Config
from orion_daemon.core.records import MasterArmHalf, NavKind, NavSample
from orion_daemon.motion.compensation import pose6_to_se3
from orion_daemon.motion.controller import Controller
from orion_daemon.motion.kinematics import arm_kinematics
from orion_daemon.motion.linalg import _solve_vec
from tools.drift import BENCH_DRIFT

Q_MASTER = (0.0, 0.5, -0.7, 0.0, 0.7, 0.0)
NAV_EVERY = 10


vehicle = BENCH_DRIFT


def nav_samples(t: float) -> list[NavSample]:
    p = vehicle(t)
    return [
        NavSample(t, NavKind.POSE, (0, 1), p[0:2]),
        NavSample(t, NavKind.POSE, (2,), p[2:3]),
        NavSample(t, NavKind.POSE, (3, 4, 5), p[3:6]),
    ]


def p(xs: list[float], q: float) -> float:
    s = sorted(xs)
    return s[min(len(s) - 1, int(q * len(s)))]


def bench(
    cfg: Config, kind: Literal["paper", "kalman"], cycles: int, gap_s: float = 0.0
) -> dict[str, float]:
    cfg = dataclasses.replace(cfg, predictor=dataclasses.replace(cfg.predictor, kind=kind))
    kin = arm_kinematics(cfg)
    m = cfg.arm.mount
    dt = 1.0 / cfg.tasks.command_hz
    ctl = Controller(
        kin, cfg.arm.joints, pose6_to_se3((*m.xyz, *m.rpy)), cfg.predictor, cfg.compensation, dt
    )
    codec = Codec.from_config(cfg)
    # Warm-up in the daemon's own order: navigation, predictions, then engage.
    t = 0.0
    for k in range(1500):
        t = k * dt
        if k % (NAV_EVERY * 2) == 0:
            for s in nav_samples(t):
                ctl.nav_in(s)
        ctl.predictor_tick(t, True)
    q = np.array(Q_MASTER)
    assert ctl.engage(t, q, np.zeros(6), hold=False), "predictor not ready"
    fid, payload = codec.encode("master_a", list(Q_MASTER[0:3]), 0)
    stages: dict[str, list[float]] = {
        k: [] for k in ("decode", "predict", "ik", "ruckig", "encode")
    }
    cycle: list[float] = []
    iterations: list[int] = []
    counter = 0
    gc.collect()
    gc.freeze()
    for k in range(cycles):
        t += dt
        if k % NAV_EVERY == 0:
            for s in nav_samples(t - 0.05):
                ctl.nav_in(s)
        if gap_s:
            time.sleep(gap_s)
        t0 = time.perf_counter()
        rec = codec.decode(fid, payload, t)
        t1 = time.perf_counter()
        ctl.predictor_tick(t, True)
        t2 = time.perf_counter()
        ctl.compensation_tick(t, q, True)
        t3 = time.perf_counter()
        step = ctl.output_tick(t)
        t4 = time.perf_counter()
        counter = (counter + 1) % 16
        codec.encode("command_a", [*step.q[0:3], 1.0], counter)
        codec.encode("command_b", [*step.q[3:6], 1.0], counter)
        codec.encode("command_aux", [0.05, 1.0], counter)
        t5 = time.perf_counter()
        assert isinstance(rec, MasterArmHalf)
        for name, a, b in (
            ("decode", t0, t1),
            ("predict", t1, t2),
            ("ik", t2, t3),
            ("ruckig", t3, t4),
            ("encode", t4, t5),
        ):
            stages[name].append(b - a)
        cycle.append(t5 - t0)
        assert ctl.last_ik is not None
        iterations.append(ctl.last_ik.iterations)
    gc.unfreeze()
    warm = cycles // 10
    out = {
        "cycle_p50_us": 1e6 * statistics.median(cycle[warm:]),
        "cycle_p99_us": 1e6 * p(cycle[warm:], 0.99),
        "predict_us": 1e6 * statistics.median(stages["predict"][warm:]),
        "ik_us": 1e6 * statistics.median(stages["ik"][warm:]),
        "ik_iterations": float(statistics.median(iterations[warm:])),
        "ik_iterations_max": float(max(iterations[warm:])),
        "ruckig_us": 1e6 * statistics.median(stages["ruckig"][warm:]),
        "decode_us": 1e6 * statistics.median(stages["decode"][warm:]),
        "encode3_us": 1e6 * statistics.median(stages["encode"][warm:]),
    }
    return {k: round(v, 1) for k, v in out.items()}


def floor(cfg: Config, iterations: int, reps: int, gap_s: float = 0.0) -> float:
    """Median µs of the cycle's library calls alone (see the module docstring)."""
    kin = arm_kinematics(cfg)
    model, data, fid = kin._model, kin._data, kin._frame_id
    codec = Codec.from_config(cfg)
    n = len(cfg.arm.joints)
    dt = 1.0 / cfg.tasks.command_hz
    otg, inp, out = Ruckig(n, dt), InputParameter(n), OutputParameter(n)
    inp.max_velocity = [j.velocity for j in cfg.arm.joints]
    inp.max_acceleration = [j.acceleration for j in cfg.arm.joints]
    inp.max_jerk = [j.jerk for j in cfg.arm.joints]
    inp.current_position = list(Q_MASTER)
    inp.current_velocity = [0.0] * n
    inp.current_acceleration = [0.0] * n
    velocity = cfg.compensation.output == "proportional"
    if velocity:
        inp.control_interface = ControlInterface.Velocity
        inp.target_velocity = [0.01] * n
    else:
        inp.target_position = [q + 0.01 for q in Q_MASTER]
    inp.target_acceleration = [0.0] * n
    q = np.array(Q_MASTER)
    R_t = np.eye(3)
    e = np.full(6, 1e-3)
    damp = 1e-6 * np.eye(n)
    lwa = pin.LOCAL_WORLD_ALIGNED
    cmd = [*Q_MASTER[0:3], 1.0]
    times: list[float] = []
    for k in range(reps):
        if gap_s:
            time.sleep(gap_s)
        t0 = time.perf_counter()
        pin.forwardKinematics(model, data, q)
        pin.updateFramePlacement(model, data, fid)
        # IK: the residual (J and the pose error) at the seed and after each step.
        for i in range(max(1, iterations) + 1):
            J = pin.computeFrameJacobian(model, data, q, fid, lwa)
            pin.log3(R_t @ data.oMf[fid].rotation.T)
            if i:
                _solve_vec(J.T @ J + damp, J.T @ e)
        # Feed-forward: J at the master and at the solution, one damped solve.
        pin.computeFrameJacobian(model, data, q, fid, lwa)
        J = pin.computeFrameJacobian(model, data, q, fid, lwa)
        _solve_vec(J @ J.T + damp, e)
        otg.update(inp, out)
        c = k % 16
        codec.encode("command_a", cmd, c)
        codec.encode("command_b", cmd, c)
        codec.encode("command_aux", [0.05, 1.0], c)
        times.append(time.perf_counter() - t0)
    return 1e6 * statistics.median(times[reps // 10 :])


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--cycles", type=int, default=5000)
    ap.add_argument("--config", type=Path, default=REPO / "hwconfig" / "orion7p.yaml")
    ap.add_argument(
        "--gap-ms",
        type=float,
        default=0.0,
        help="also time the default predictor's cycle and floor with this sleep before each "
        "(the command period: caches as cold as on the real clock)",
    )
    ap.add_argument("--gap-cycles", type=int, default=1000, help="cycles of the --gap-ms run")
    ap.add_argument("--json", action="store_true", help="print one JSON object")
    args = ap.parse_args()
    cfg = load_config(args.config)
    kinds: tuple[Literal["paper", "kalman"], ...] = ("kalman", "paper")
    results = {kind: bench(cfg, kind, args.cycles) for kind in kinds}
    for r in results.values():
        r["floor_us"] = round(floor(cfg, int(r["ik_iterations"]), args.cycles), 1)
        r["cycle_over_floor"] = round(r["cycle_p50_us"] / r["floor_us"], 2)
    default = results[cfg.predictor.kind]
    if args.gap_ms > 0.0:
        gap = bench(cfg, cfg.predictor.kind, args.gap_cycles, args.gap_ms / 1e3)
        default["gap_ms"] = args.gap_ms
        default["cycle_gap_p50_us"] = gap["cycle_p50_us"]
        default["floor_gap_us"] = round(
            floor(cfg, int(default["ik_iterations"]), args.gap_cycles, args.gap_ms / 1e3), 1
        )
    if args.json:
        print(json.dumps({**default, "predictor": cfg.predictor.kind, "predictors": results}))
        return 0
    cols = (
        "cycle_p50_us",
        "cycle_p99_us",
        "decode_us",
        "predict_us",
        "ik_us",
        "ruckig_us",
        "encode3_us",
        "ik_iterations",
        "ik_iterations_max",
        "floor_us",
        "cycle_over_floor",
    )
    print(f"{'predictor':<10}" + "".join(f"{c:>18}" for c in cols))
    for kind, r in results.items():
        print(f"{kind:<10}" + "".join(f"{r[c]:>18}" for c in cols))
    if args.gap_ms > 0.0:
        print(
            f"with {args.gap_ms:g} ms asleep before each cycle: cycle median "
            f"{default['cycle_gap_p50_us']} µs, floor {default['floor_gap_us']} µs"
        )
    print("target: whole cycle median < 130 µs (one CAN frame time at 1 Mbit/s), ≤ 2× floor_us")
    return 0


if __name__ == "__main__":
    sys.exit(main())
