"""``orionctl status``: one snapshot of the daemon, as an aligned table or JSON."""

from __future__ import annotations

import argparse
import json
from collections.abc import Mapping
from typing import Any

from orion_daemon.cli import EXIT_OK, Context

LABEL = 14  # width of the left-hand label column
STREAMS = ("master", "feedback", "nav")
POSE_AXES = ("x", "y", "z", "roll", "pitch", "yaw")  # residual_rms order (m, m, m, rad, rad, rad)


def add_subparser(subparsers: Any) -> None:
    p = subparsers.add_parser("status", help="show mode, faults, inputs, timing and counters")
    p.add_argument("--json", action="store_true", help="print the status object as JSON")
    p.set_defaults(func=run)


def run(args: argparse.Namespace, ctx: Context) -> int:
    with ctx.client() as client:
        snap = client.request("status")
    if args.json:
        ctx.print(json.dumps(snap, indent=2))
    else:
        ctx.print(*render_status(snap))
    return EXIT_OK


def _row(label: str, text: str) -> str:
    return f"{label:<{LABEL}}{text}".rstrip()


def _num(x: Any, fmt: str) -> str:
    return "-" if not isinstance(x, int | float) or isinstance(x, bool) else format(x, fmt)


def _pairs(counts: Mapping[str, Any], *, nonzero: bool = False) -> str:
    items = [(k, v) for k, v in counts.items() if not nonzero or v]
    return "  ".join(f"{k} {v}" for k, v in items)


def _quantile(hist: Mapping[str, Any], key: str) -> Any:
    """A histogram quantile is its bucket's upper edge; no quantile exceeds the max."""
    q, top = hist.get(key), hist.get("max_us")
    if isinstance(q, int | float) and isinstance(top, int | float) and hist.get("n"):
        return min(q, top)
    return q


def _yes(x: Any) -> str:
    return "-" if x is None else ("yes" if x else "no")


def _predictor_rows(snap: Mapping[str, Any]) -> list[str]:
    pred = snap.get("predictor")
    pred = pred if isinstance(pred, Mapping) else {}
    head = "-"
    if pred:
        head = (
            f"{pred.get('name', '-')}  ready {_yes(pred.get('ready'))}  "
            f"engaged {_yes(pred.get('engaged'))}  blend {_num(pred.get('blend'), '.2f')}"
        )
    rms = pred.get("residual_rms")
    if isinstance(rms, list | tuple) and len(rms) == len(POSE_AXES):
        residual = "  ".join(f"{a} {_num(v, '.4f')}" for a, v in zip(POSE_AXES, rms, strict=True))
    else:
        residual = _num(rms, ".4f")
    faults = snap.get("faults") or []
    saturated = snap.get("saturated", "COMP_SATURATED" in faults)
    return [
        _row("predictor", head),
        _row("residual rms", residual),
        _row("saturated", _yes(saturated)),
        _row("margin", _margin_text(snap.get("margin"))),
    ]


def _margin_text(margin: Any) -> str:
    """The workspace margin (COMP_MARGIN): the nearer wall per vehicle axis, mm and deg."""
    if not isinstance(margin, Mapping):
        return "-"
    mm: Mapping[str, Any] = margin.get("margin_mm") or {}
    deg: Mapping[str, Any] = margin.get("margin_deg") or {}
    corr = margin.get("correction_mm") or []
    trans = "/".join(_num(mm.get(a), ".0f") for a in ("x", "y", "z"))
    rot = "/".join(_num(deg.get(a), ".1f") for a in ("roll", "pitch", "yaw"))
    text = f"x/y/z {trans} mm  roll/pitch/yaw {rot}°  closest {margin.get('closest', '-')}"
    if isinstance(corr, list) and len(corr) == 3:
        text += "  corr " + "/".join(_num(v, "+.0f") for v in corr) + " mm"
    return text


def render_status(snap: Mapping[str, Any]) -> list[str]:
    """The fixed status layout; fields the snapshot lacks print as ``-``."""
    faults: list[str] = list(snap.get("faults") or [])
    lines = [
        _row("mode", str(snap.get("mode", "-"))),
        _row("faults", " ".join(faults) or "none"),
        _row("fault reason", str(snap.get("fault_reason") or "-")),
        _row("inputs", f"{'age s':>8}  state"),
    ]
    ages: Mapping[str, Any] = snap.get("input_age_s") or {}
    for stream in STREAMS:
        state = "stale" if f"{stream.upper()}_STALE" in faults else "ok"
        lines.append(_row(f"  {stream}", f"{_num(ages.get(stream), '.3f'):>8}  {state}"))
    missing = snap.get("stale_frames") or []
    if missing:  # which frame IDs make a stream stale (or are optional and absent)
        names = [f"{m.get('frame', '?')} ({m.get('id', '?')})" for m in missing]
        lines.append(_row("missing", " ".join(names)))
    lines.extend(_predictor_rows(snap))
    lines.append(_row("clamped", _pairs(snap.get("clamped") or {}) or "-"))
    q = snap.get("command_q")
    lines.append(_row("command q", " ".join(f"{v:+.4f}" for v in q) if q else "-"))
    frames: Mapping[str, Any] = snap.get("frames") or {}
    lines.append(_row("frames", _pairs({k.replace("_", " "): v for k, v in frames.items()})))
    rejected: Mapping[str, int] = snap.get("rejected") or {}
    total = sum(rejected.values())
    lines.append(
        _row("rejected", f"total {total}  {_pairs(rejected, nonzero=True)}" if total else "none")
    )
    control = snap.get("control")
    if isinstance(control, Mapping):
        refused = sum((control.get("rejected") or {}).values())
        lines.append(
            _row(
                "control",
                f"clients {control.get('clients', '-')}  requests {control.get('requests', '-')}  "
                f"rejected {refused}  busy {control.get('refused_busy', '-')}  "
                f"dropped {control.get('dropped_slow', '-')}",
            )
        )
    lines.append(
        _row(
            "tasks",
            f"{'ticks':>8} {'overruns':>9} {'period ms':>10} {'late p99 ms':>12}"
            f" {'cpu p50 us':>11} {'cpu p99 us':>11} {'cpu max us':>11}",
        )
    )
    tasks: Mapping[str, Mapping[str, Any]] = snap.get("tasks") or {}
    for name, t in tasks.items():
        late: Mapping[str, Any] = t.get("lateness") or {}
        cpu: Mapping[str, Any] = t.get("compute") or {}
        period_ms = t["period_s"] * 1e3 if isinstance(t.get("period_s"), int | float) else None
        late_ms = late["p99_us"] / 1e3 if isinstance(late.get("p99_us"), int | float) else None
        lines.append(
            _row(
                f"  {name}",
                f"{_num(t.get('ticks'), 'd'):>8} {_num(t.get('overruns'), 'd'):>9}"
                f" {_num(period_ms, '.2f'):>10} {_num(late_ms, '.3f'):>12}"
                f" {_num(_quantile(cpu, 'p50_us'), '.1f'):>11}"
                f" {_num(_quantile(cpu, 'p99_us'), '.1f'):>11}"
                f" {_num(cpu.get('max_us'), '.1f'):>11}",
            )
        )
    return lines
