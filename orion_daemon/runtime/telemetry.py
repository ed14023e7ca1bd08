"""The compact telemetry sample behind the control protocol's ``subscribe`` stream.

``status`` answers an operator's question once; a viewer (orion-viz) wants the
same few numbers many times a second and the raw poses and joint vectors to
draw the arm in the world. :func:`sample` reads them from the daemon's
latest-value state without computing anything heavy (no FK, no IK: the viewer
does that in its own process), so sampling at the protocol's highest rate
costs the daemon's loop tens of microseconds.

:class:`EventDiff` turns consecutive samples into log events (mode changes,
faults raised and cleared, input rejections), which a viewer shows as a log.

Poses are 6-vectors ``[x, y, z, roll, pitch, yaw]`` (m, rad) in the
navigation's world frame, as the daemon uses them everywhere; a tool pose in
the arm base frame is ``[x, y, z, qx, qy, qz, qw]``.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import TYPE_CHECKING, Any

import numpy as np

from orion_daemon.core.modes import status_names
from orion_daemon.motion.compensation import se3_to_pose6

if TYPE_CHECKING:
    import pinocchio as pin

    from orion_daemon.runtime.daemon import Daemon


def _vec(xs: Sequence[float | None] | None, digits: int = 6) -> list[float] | None:
    """A full vector rounded for the wire, or None while any element is unknown."""
    if xs is None or any(x is None for x in xs):
        return None
    out = [round(float(x), digits) for x in xs]  # type: ignore[arg-type]
    return out if all(math.isfinite(x) for x in out) else None


def _pose6(M: pin.SE3 | None) -> list[float] | None:
    return None if M is None else _vec(se3_to_pose6(M))


def _tool_pose(M: pin.SE3 | None) -> list[float] | None:
    if M is None:
        return None
    import pinocchio as pin

    quat = pin.Quaternion(np.asarray(M.rotation))
    return _vec([*np.asarray(M.translation).tolist(), quat.x, quat.y, quat.z, quat.w])


def sample(daemon: Daemon) -> dict[str, Any]:
    """One telemetry sample of ``daemon`` at its clock's now (plain JSON data)."""
    now = daemon.clock.now()
    ctl = daemon.controller
    bits = int(daemon.status_bits(now))
    pred = ctl.prediction
    target = ctl.target
    mount = daemon.cfg.arm.mount
    margin = daemon.margin
    return {
        "t": round(now, 6),
        "mode": daemon.mode.name.lower(),
        "fault_bits": bits,
        "faults": status_names(bits),
        "fault_reason": daemon.fault_reason,
        "input_age_s": {
            s: (None if (a := daemon.age(s, now)) is None else round(a, 4)) for s in daemon.timeouts
        },
        "rejected_total": daemon.edge.stats.rejected_total,
        "master_q": _vec(daemon.master_q),
        "feedback_q": _vec(daemon.feedback_q),
        "command_q": _vec(daemon.command_q),
        "target_q": None if target is None else _vec(target.q),
        "nav_pose": _vec(daemon.nav_pose),
        "predicted": None if pred is None else {"t": round(pred.t, 6), "pose": _vec(pred.pose)},
        "latched": _pose6(ctl.compensator.latched) if ctl.engaged else None,
        "hold_pose": _tool_pose(ctl._hold_pose) if ctl.engaged else None,
        "mount": [*mount.xyz, *mount.rpy],
        "engaged": ctl.engaged,
        "blend": round(ctl.blend.value(now), 4),
        "saturated": target is not None and ctl.engaged and target.saturated,
        "residual_rms": [None if math.isnan(x) else round(x, 6) for x in ctl.scorer.rms()],
        "margin": None if margin is None else margin.as_dict(),
        "tasks": {
            name: {
                "ticks": t.ticks,
                "overruns": t.overruns,
                "lateness_p99_us": t.lateness.summary_us()["p99_us"],
                "lateness_max_us": t.lateness.summary_us()["max_us"],
                "compute_p99_us": t.compute.summary_us()["p99_us"],
                "compute_max_us": t.compute.summary_us()["max_us"],
            }
            for name, t in daemon.timing.items()
        },
    }


class EventDiff:
    """Log events implied by two consecutive samples (what changed in between)."""

    def __init__(self) -> None:
        self._last: dict[str, Any] | None = None

    def events(self, s: dict[str, Any]) -> list[dict[str, Any]]:
        prev, self._last = self._last, s
        if prev is None:
            return [{"level": "info", "message": f"subscribed in mode {s['mode']}"}]
        out: list[dict[str, Any]] = []
        if s["mode"] != prev["mode"]:
            level = "error" if s["mode"] == "fault" else "info"
            why = f": {s['fault_reason']}" if s["mode"] == "fault" and s["fault_reason"] else ""
            out.append({"level": level, "message": f"mode {prev['mode']} -> {s['mode']}{why}"})
        before, after = set(prev["faults"]), set(s["faults"])
        for name in sorted(after - before):
            out.append({"level": "warning", "message": f"{name} raised"})
        for name in sorted(before - after):
            out.append({"level": "info", "message": f"{name} cleared"})
        rejected = s["rejected_total"] - prev["rejected_total"]
        if rejected > 0:
            out.append({"level": "warning", "message": f"{rejected} input frame(s) rejected"})
        return out
