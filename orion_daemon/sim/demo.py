"""``orion-daemon --demo``: the daemon at work with no CAN hardware.

Runs the real daemon in-process on python-can's virtual bus, under a virtual
clock, against the simulated Orion 7P and ROV (``orion_daemon.sim``): a vehicle
drifting on one of the seed paper's sinusoids, 5 Hz navigation with noise, a
master arm the operator holds still. It runs the scenario twice on the same
plant and the same sensor noise — once in bypass (the tool rides with the
vehicle) and once compensated — and prints the tool tip's world-frame
deviation for both, second by second and as RMS / max per axis.
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

from orion_daemon.config.load import load_config
from orion_daemon.core.errors import ConfigError
from orion_daemon.runtime.logs import configure_logging
from orion_daemon.sim.paths import DEFAULT_CONFIG, SCENARIOS

_CANDIDATES = (DEFAULT_CONFIG, Path("/etc/orion-daemon/orion7p.yaml"))
DEFAULT_SCENARIO = "paper_r20_20_00_s05.yaml"


def _default_config() -> Path:
    for path in _CANDIDATES:
        if path.exists():
            return path
    raise ConfigError(
        "no hardware configuration found (looked in "
        + ", ".join(str(p) for p in _CANDIDATES)
        + "): pass --config"
    )


def run_demo(config: Path | None, duration: float | None) -> int:
    from orion_daemon.sim.cosim import run_cosim
    from orion_daemon.sim.scenario import load_scenario

    configure_logging("warning")
    try:
        cfg_path = config or _default_config()
        cfg = load_config(cfg_path)
        scenario = load_scenario(SCENARIOS / DEFAULT_SCENARIO)
    except ConfigError as exc:
        print(f"orion-daemon: error: {exc}", file=sys.stderr)
        return 2
    duration = duration or 30.0
    print(f"orion-daemon demo: {scenario.name} ({scenario.description.strip().splitlines()[0]})")
    print(f"  {duration:g} s of simulated time on python-can's virtual bus, run twice on the")
    print("  same plant and sensor noise: bypass, then compensated (engaged by the operator)")
    runs = {}
    for controller in ("uncompensated", "ours"):
        runs[controller] = run_cosim(cfg, scenario, controller=controller, duration_s=duration)
    off, on = runs["uncompensated"], runs["ours"]
    t_engage = on.t_engage_s or 0.0
    engage = on.engage
    if engage is not None:
        print(f"  t = {t_engage:g} s: mode request -> {engage.message}")
    print()
    print(f"{'t [s]':>6}  {'tip deviation |d| [cm]':>24}")
    print(f"{'':>6}  {'bypass':>11} {'compensated':>12}")
    for t in np.arange(t_engage + 2.0, duration + 1e-9, 2.0):
        print(f"{t:6.0f}  {_norm_at(off, t_engage, t):11.2f} {_norm_at(on, t_engage, t):12.2f}")
    print()
    print("world-frame deviation of the tool tip since engagement (cm):")
    print(f"  {'':<13} {'RMS x':>7} {'RMS y':>7} {'RMS z':>7} {'max |d|':>8}")
    for name, run in (("bypass", off), ("compensated", on)):
        d = run.deviation(t_engage)
        rx, ry, rz = d.rms_cm
        print(f"  {name:<13} {rx:7.2f} {ry:7.2f} {rz:7.2f} {d.max_norm_cm:8.2f}")
    snap = on.daemon_snapshot
    print(
        f"daemon at the end: mode {snap['mode']}, status {','.join(snap['faults']) or 'OK'}, "
        f"{snap['frames']['sent']} frames sent, "
        f"{sum(snap['rejected'].values())} input frames rejected"
    )
    return 0


def _norm_at(run: object, t_from: float, t: float) -> float:
    from orion_daemon.sim.cosim import CosimResult

    assert isinstance(run, CosimResult)
    log = run.log
    i0 = int(np.searchsorted(log.t, t_from))
    i = min(int(np.searchsorted(log.t, t)), len(log.t) - 1)
    return float(np.linalg.norm(log.tool_pos[i] - log.tool_pos[i0]) * 100.0)


if __name__ == "__main__":
    sys.exit(run_demo(None, None))
