"""The shipped Foxglove layout is what tools/make_foxglove_layout.py writes, and it only
names topics and message fields that orion-viz publishes."""

from __future__ import annotations

import json
import re
from pathlib import Path
from typing import Any

from orion_daemon.viz.publish import STATE_SCHEMA
from tests.test_viz import TOPICS
from tools.make_foxglove_layout import OUT, layout_text


def _strings(node: Any) -> list[str]:
    if isinstance(node, str):
        return [node]
    if isinstance(node, dict):
        return [s for k, v in node.items() for s in (_strings(k) + _strings(v))]
    if isinstance(node, list):
        return [s for v in node for s in _strings(v)]
    return []


def test_shipped_layout_is_the_generated_one() -> None:
    assert Path(OUT).read_text() == layout_text(), "run tools/make_foxglove_layout.py"


def test_layout_names_only_published_topics_and_fields() -> None:
    layout = json.loads(Path(OUT).read_text())
    panels = [n for n in _walk(layout) if isinstance(n, dict) and n.get("type") == "panel"]
    kinds = {p["panelType"] for p in panels}
    assert {"ThreeDee", "Plot", "StateTransitions", "Log", "RawMessages"} <= kinds
    strings = _strings(layout)
    topics = {s.split(".")[0] for s in strings if re.fullmatch(r"/[a-z/_]+(\.[a-z_0-9.]+)?", s)}
    assert topics <= set(TOPICS), topics - set(TOPICS)
    fields = {s.split(".")[1] for s in strings if s.startswith("/orion/state.")}
    assert fields <= set(STATE_SCHEMA["properties"]), fields - set(STATE_SCHEMA["properties"])


def _walk(node: Any) -> list[Any]:
    out = [node]
    if isinstance(node, dict):
        for v in node.values():
            out.extend(_walk(v))
    elif isinstance(node, list):
        for v in node:
            out.extend(_walk(v))
    return out
