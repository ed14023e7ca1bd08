"""Write docs/foxglove/orion-layout.json, the Foxglove layout for orion-viz's topics.

Built with foxglove-sdk's layout types so the file is in the format Foxglove
imports (Layouts -> Import from file); tests/test_foxglove_layout.py checks
that the shipped file is what this script writes and that every topic and
message path it names is one orion-viz publishes.

    .venv/bin/python tools/make_foxglove_layout.py [--out FILE]
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import foxglove.layouts as fl

REPO = Path(__file__).resolve().parents[1]
OUT = REPO / "docs" / "foxglove" / "orion-layout.json"
MODE_STATES = {0: "bypass", 1: "compensated", 2: "hold", 3: "fault"}
MODE_COLORS = {0: "#9e9e9e", 1: "#43a047", 2: "#1e88e5", 3: "#e53935"}


def _plot(title: str, paths: list[tuple[str, str]]) -> fl.PlotPanel:
    return fl.PlotPanel(
        title=title,
        config=fl.PlotConfig(
            paths=[fl.PlotSeries(value=v, label=label, enabled=True) for v, label in paths],
            show_legend=True,
            legend_display="top",
            is_synced=True,
            x_axis_val="timestamp",
            x_axis_label="time",
            show_x_axis_labels=True,
            show_y_axis_labels=True,
            min_y_value=None,
        ),
    )


def build() -> fl.Layout:
    scene = fl.ThreeDeePanel(
        title="Arm in the world",
        config=fl.ThreeDeeConfig(
            follow_tf="vehicle",
            follow_mode="follow-position",
            fixed_frame="world",
            camera_state=fl.ThreeDeeCameraState(distance=4.0),
            topics={
                "/scene/arm": fl.BaseRendererSceneUpdateTopicSettings(visible=True),
                "/scene/markers": fl.BaseRendererSceneUpdateTopicSettings(visible=True),
            },
            layers={
                "grid": fl.BaseRendererGridLayerSettings(
                    layer_id="foxglove.Grid", label="grid", frame_id="world", size=10,
                    divisions=20, visible=True, order=1,
                ),
            },
        ),
    )  # fmt: skip
    state = fl.StateTransitionsPanel(
        title="Mode",
        config=fl.StateTransitionsConfig(
            paths=[
                fl.StateTransitionsSeries(value="/orion/state.mode_code", label="mode",
                                          enabled=True),
                fl.StateTransitionsSeries(value="/orion/state.saturated", label="saturated",
                                          enabled=True),
                fl.StateTransitionsSeries(value="/orion/state.faults", label="status bits",
                                          enabled=True),
            ],
            is_synced=True,
            show_legend=True,
        ),
    )  # fmt: skip
    deviation = _plot(
        "Tip deviation from the held point (mm)",
        [(f"/orion/state.tip_deviation_mm.{a}", a) for a in ("x", "y", "z", "norm")],
    )
    residuals = _plot(
        "Predictor residual RMS (m, rad)",
        [(f"/orion/state.residual_rms.{a}", a) for a in ("x", "y", "z", "roll", "pitch", "yaw")],
    )
    ages = _plot(
        "Input ages (s), blend",
        [(f"/orion/state.input_age_s.{s}", s) for s in ("master", "feedback", "nav")]
        + [("/orion/state.blend", "blend")],
    )
    timing = _plot(
        "Task lateness / compute p99 (us)",
        [(f"/orion/state.tasks.command.{k}", f"command {k}")
         for k in ("lateness_p99_us", "compute_p99_us")]
        + [("/orion/state.tasks.compensation.compute_p99_us", "compensation compute_p99_us")]
    )  # fmt: skip
    margin = _plot(
        "Workspace margin (mm)", [(f"/orion/state.margin_mm.{a}", a) for a in ("x", "y", "z")]
    )
    log = fl.LogPanel(title="Daemon events", config=fl.LogConfig(topic_to_render="/log"))
    raw = fl.RawMessagesPanel(title="State", config=fl.RawMessagesConfig(topic_path="/orion/state"))
    plots = fl.TabContainer(
        tabs=[
            fl.TabItem(title="Deviation", content=deviation),
            fl.TabItem(title="Predictor", content=residuals),
            fl.TabItem(title="Inputs", content=ages),
            fl.TabItem(title="Timing", content=timing),
            fl.TabItem(title="Margin", content=margin),
        ]
    )
    right = fl.SplitContainer(
        direction="column",
        items=[
            fl.SplitItem(proportion=1, content=state),
            fl.SplitItem(proportion=2, content=plots),
            fl.SplitItem(proportion=1, content=log),
        ],
    )
    left = fl.SplitContainer(
        direction="column",
        items=[fl.SplitItem(proportion=3, content=scene), fl.SplitItem(proportion=1, content=raw)],
    )
    return fl.Layout(
        content=fl.SplitContainer(
            direction="row",
            items=[
                fl.SplitItem(proportion=3, content=left),
                fl.SplitItem(proportion=2, content=right),
            ],
        )
    )


def layout_text() -> str:
    return json.dumps(json.loads(build().to_json()), indent=2, sort_keys=True) + "\n"


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--out", type=Path, default=OUT)
    args = p.parse_args(argv)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(layout_text())
    print(args.out)
    return 0


if __name__ == "__main__":
    sys.exit(main())
