#!/usr/bin/env python3
"""Bypass latency and codec cost, in-process on python-can's virtual bus.

    python tools/bench_bypass.py [--frames N] [--json]

bypass: from a master-arm frame waiting in the daemon's receive queue to its
command frame handed to the bus (receive, decode, clamp, encode, send), timed
per frame around the edge's receive pump. decode/encode: the codec's cost per
frame, median over every frame role of the DBC.
"""

from __future__ import annotations

import argparse
import asyncio
import dataclasses
import json
import statistics
import sys
import time
from pathlib import Path

import can

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from orion_daemon.can.codec import ROLE_SIGNALS
from orion_daemon.config.load import load_config
from orion_daemon.runtime.clock import VirtualClock
from orion_daemon.runtime.daemon import Daemon
from orion_daemon.runtime.logs import configure_logging


def percentile(xs: list[float], q: float) -> float:
    s = sorted(xs)
    return s[min(len(s) - 1, int(q * len(s)))]


async def bench_bypass(frames: int) -> list[float]:
    cfg = load_config(REPO / "hwconfig" / "orion7p.yaml")
    buses = {
        n: dataclasses.replace(b, interface="virtual", channel=f"bench-{n}")
        for n, b in cfg.can.buses.items()
    }
    daemon = Daemon(cfg, VirtualClock(), buses=buses)
    daemon.open()
    peer = can.Bus(interface="virtual", channel=buses["arm"].channel)
    codec = daemon.codec
    samples: list[float] = []
    try:
        # A whole master cycle (deadman pressed) and one command tick first: raw
        # passthrough starts only once every master frame is fresh.
        for role, values in (
            ("master_a", [0.1, 0.5, -0.5]),
            ("master_b", [0.1, 0.5, -0.5]),
            ("master_aux", [0.02, 0.0, 1.0]),
        ):
            fid, data = codec.encode(role, values, 15)
            peer.send(can.Message(arbitration_id=fid, data=data, is_extended_id=False))
        daemon.edge.pump()
        daemon.command_tick(0.0)
        while peer.recv(0) is not None:
            pass
        for i in range(frames):
            role = "master_a" if i % 2 == 0 else "master_b"
            fid, data = codec.encode(role, [0.1 + 1e-4 * (i % 100), 0.5, -0.5], i // 2)
            peer.send(can.Message(arbitration_id=fid, data=data, is_extended_id=False))
            t0 = time.perf_counter()
            handled = daemon.edge.pump()
            samples.append(time.perf_counter() - t0)
            assert handled == 1
            out = peer.recv(0)
            assert out is not None
            assert out.arbitration_id in (0x100, 0x101), out
    finally:
        daemon.edge.close()
        peer.shutdown()
    assert daemon.edge.stats.rejected_total == 0
    return samples[frames // 10 :]  # drop warm-up


def bench_codec(reps: int, *, fast_path: bool = True) -> tuple[float, float]:
    """Median decode and encode time per frame over every role, s.

    ``fast_path=False`` runs the same codec with cantools' own packing for every
    frame (no ``_Layout``): the figure the fast path has to beat to be kept.
    """
    cfg = load_config(REPO / "hwconfig" / "orion7p.yaml")
    from orion_daemon.can.codec import Codec

    codec = Codec.from_config(cfg)
    if not fast_path:
        codec = Codec({k: dataclasses.replace(v, layout=None) for k, v in codec.specs.items()})
    dec, enc = [], []
    for role in ROLE_SIGNALS:
        values = [0.0] * len(ROLE_SIGNALS[role])
        fid, payload = codec.encode(role, values, 0)
        t0 = time.perf_counter()
        for i in range(reps):
            codec.encode(role, values, i)
        enc.append((time.perf_counter() - t0) / reps)
        t0 = time.perf_counter()
        for _ in range(reps):
            codec.decode(fid, payload, 0.0)
        dec.append((time.perf_counter() - t0) / reps)
    return statistics.median(dec), statistics.median(enc)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--frames", type=int, default=20000)
    ap.add_argument("--json", action="store_true", help="print one JSON object")
    args = ap.parse_args()
    configure_logging("warning", force_json=True)
    samples = asyncio.run(bench_bypass(args.frames))
    dec, enc = bench_codec(max(1000, args.frames // 10))
    dec_ct, enc_ct = bench_codec(max(1000, args.frames // 10), fast_path=False)
    result = {
        "bypass_p50_us": round(1e6 * statistics.median(samples), 1),
        "bypass_p99_us": round(1e6 * percentile(samples, 0.99), 1),
        "decode_us": round(1e6 * dec, 2),
        "encode_us": round(1e6 * enc, 2),
        "decode_cantools_us": round(1e6 * dec_ct, 2),
        "encode_cantools_us": round(1e6 * enc_ct, 2),
    }
    if args.json:
        print(json.dumps(result))
    else:
        print(
            f"bypass frame -> command ({len(samples)} frames): "
            f"p50 {result['bypass_p50_us']} µs, p99 {result['bypass_p99_us']} µs"
            " (target p99 < 200)"
        )
        print(
            f"codec per frame: decode {result['decode_us']} µs, encode {result['encode_us']} µs"
            f" (cantools' own packing: {result['decode_cantools_us']} / "
            f"{result['encode_cantools_us']} µs)"
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
