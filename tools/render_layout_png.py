"""Render the orion-layout panels from an orion-viz MCAP recording with matplotlib.

Not a Foxglove screenshot: Foxglove is a desktop/web application that cannot
run headless here, so this draws the same panels (3-D arm in the world, mode
strip, tip deviation, predictor residuals, daemon events) from the same
topics, read back with the mcap reader. The figure says so in its title.

    .venv/bin/python tools/render_layout_png.py RUN.mcap docs/foxglove/orion-layout.png
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Any

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np
import pinocchio as pin

from orion_daemon.viz.mcapread import read_mcap

ARM = ("azimuth_link", "shoulder_link", "elbow_link", "roll_link", "pitch_link", "wrist_link",
       "tool_link")  # fmt: skip


def _se3(tr: Any) -> pin.SE3:
    q = pin.Quaternion(tr.rotation.w, tr.rotation.x, tr.rotation.y, tr.rotation.z)
    return pin.SE3(q.toRotationMatrix(), np.array([tr.translation.x, tr.translation.y,
                                                     tr.translation.z]))  # fmt: skip


def _world(tfs: dict[str, tuple[str, pin.SE3]], frame: str) -> pin.SE3 | None:
    M = pin.SE3.Identity()
    while frame != "world":
        if frame not in tfs:
            return None
        parent, T = tfs[frame]
        M = T * M
        frame = parent
    return M


def render(mcap: Path, out: Path) -> None:
    states: list[dict[str, Any]] = []
    tf_msgs: list[Any] = []
    logs: list[tuple[int, str]] = []
    t0: int | None = None
    for m in read_mcap(mcap):
        t0 = m.log_time if t0 is None else t0
        if m.topic == "/orion/state":
            states.append({"_t": (m.log_time - t0) / 1e9, **m.message})
        elif m.topic == "/tf":
            tf_msgs.append(m.message)
        elif m.topic == "/log":
            logs.append((m.log_time - (t0 or 0), m.message.message))
    t = np.array([s["_t"] for s in states])
    fig = plt.figure(figsize=(15, 9))
    fig.suptitle(
        "orion-layout panels drawn with matplotlib from an orion-viz MCAP recording "
        "(not a Foxglove screenshot)", fontsize=11,
    )  # fmt: skip
    grid = fig.add_gridspec(4, 2, width_ratios=[3, 2], hspace=0.5)
    ax3 = fig.add_subplot(grid[0:3, 0], projection="3d")
    tfs = {tr.child_frame_id: (tr.parent_frame_id, _se3(tr)) for tr in tf_msgs[-1].transforms}
    tips = []
    for msg in tf_msgs:
        d = {tr.child_frame_id: (tr.parent_frame_id, _se3(tr)) for tr in msg.transforms}
        tip = _world(d, "fb/tool_link")
        if tip is not None:
            tips.append(np.asarray(tip.translation))
    for prefix, style in (("fb", dict(color="tab:orange", lw=4)),
                          ("cmd", dict(color="tab:blue", lw=1.5, ls="--"))):  # fmt: skip
        pts = [_world(tfs, "arm_base")] + [_world(tfs, f"{prefix}/{link}") for link in ARM]
        xyz = np.array([np.asarray(p.translation) for p in pts if p is not None])
        ax3.plot(
            xyz[:, 0],
            xyz[:, 1],
            xyz[:, 2],
            marker="o",
            ms=4,
            label="arm (feedback)" if prefix == "fb" else "arm (command)",
            **style,
        )
    if tips:
        tr = np.array(tips)
        ax3.plot(tr[:, 0], tr[:, 1], tr[:, 2], color="gray", lw=0.8, label="tool tip trail")
    for frame, color, label in (("held", "red", "held point"), ("vehicle", "black", "vehicle"),
                                ("vehicle_predicted", "purple", "predicted vehicle")):  # fmt: skip
        p = _world(tfs, frame)
        if p is not None:
            x, y, z = np.asarray(p.translation)
            ax3.scatter([x], [y], [z], color=color, s=40, label=label)
    ax3.set_xlabel("x [m]")
    ax3.set_ylabel("y [m]")
    ax3.set_zlabel("z [m]")
    ax3.set_title("3D: arm in the world (frame: world)")
    ax3.legend(loc="upper left", fontsize=8)
    ax3.set_box_aspect((1, 1, 0.8))
    ax_mode = fig.add_subplot(grid[3, 0])
    ax_mode.step(t, [s["mode_code"] for s in states], where="post", label="mode")
    ax_mode.step(t, [s["saturated"] for s in states], where="post", label="saturated (0/1)")
    ax_mode.set_yticks([0, 1, 2, 3], ["bypass", "compensated", "hold", "fault"])
    ax_mode.set_title("State transitions: mode")
    ax_mode.set_xlabel("t [s]")
    ax_mode.legend(fontsize=8)
    ax_dev = fig.add_subplot(grid[0, 1])
    for axis in ("x", "y", "z", "norm"):
        ax_dev.plot(t, [np.nan if s["tip_deviation_mm"] is None else s["tip_deviation_mm"][axis]
                        for s in states], label=axis)  # fmt: skip
    ax_dev.set_title("Tip deviation from the held point [mm]")
    ax_dev.legend(fontsize=8, ncol=4)
    ax_res = fig.add_subplot(grid[1, 1])
    for axis in ("x", "y", "z"):
        ax_res.plot(t, [np.nan if s["residual_rms"][axis] is None else s["residual_rms"][axis]
                        for s in states], label=axis)  # fmt: skip
    ax_res.set_title("Predictor residual RMS [m]")
    ax_res.legend(fontsize=8, ncol=3)
    ax_age = fig.add_subplot(grid[2, 1])
    for stream in ("master", "feedback", "nav"):
        ax_age.plot(t, [np.nan if s["input_age_s"][stream] is None else s["input_age_s"][stream]
                        for s in states], label=stream)  # fmt: skip
    ax_age.plot(t, [s["blend"] for s in states], label="blend", color="black", lw=1)
    ax_age.set_title("Input ages [s], compensation blend")
    ax_age.legend(fontsize=8, ncol=4)
    ax_log = fig.add_subplot(grid[3, 1])
    ax_log.axis("off")
    ax_log.set_title("Log: daemon events (first lines)")
    shown = [f"{ns / 1e9:7.2f} s  {text}" for ns, text in logs[:8]]
    ax_log.text(0.0, 1.0, "\n".join(shown), va="top", family="monospace", fontsize=8)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=90)
    print(out)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("mcap", type=Path)
    p.add_argument("out", type=Path)
    args = p.parse_args(argv)
    render(args.mcap, args.out)
    return 0


if __name__ == "__main__":
    sys.exit(main())
