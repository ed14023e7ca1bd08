"""The edge's alive-counter check times silences on the kernel's receive stamps.

A stuck sender replays one frame (same counter, valid CRC). The check rejects
every repeat unless the frame ID was silent for longer than its resync window
(a sender that restarted). If silences were timed on when this process got to
the frame, a stall of the process (a backlog read late) would look like one,
and the first repeat read after it would be taken as fresh.
"""

from __future__ import annotations

import can

from orion_daemon.can.codec import Codec, CounterCheck
from orion_daemon.can.edge import CanEdge
from orion_daemon.config.model import BusConfig
from orion_daemon.core.records import Record
from tests.harness import load_test_config

RESYNC_S = 0.2


def stuck_master_after_a_stall(interface: str) -> tuple[list[Record], dict[str, int]]:
    """Live MASTER_ARM_A frames every 40 ms, then the same frame again and again;
    the reading process stalls 1 s (loop time) in the middle of the repeats."""
    cfg = load_test_config()
    codec = Codec.from_config(cfg)
    fid = codec.frame_id("master_a")
    loop_t = [0.0]
    got: list[Record] = []
    edge = CanEdge(
        {"arm": BusConfig(interface=interface, channel="unused")},
        codec,
        lambda: loop_t[0],
        got.append,
        {"arm": ["master_a"]},
        counters=CounterCheck({fid: RESYNC_S}),
    )
    stamp = 1000.0
    for counter in range(5):  # live
        _, data = codec.encode("master_a", [0.1, 0.2, 0.3], counter)
        edge.handle_message(
            "arm", can.Message(arbitration_id=fid, data=data, timestamp=stamp, is_extended_id=False)
        )
        stamp += 0.04
        loop_t[0] += 0.04
    for k in range(10):  # stuck: the last frame repeated every 40 ms on the wire
        if k == 3:
            loop_t[0] += 1.0  # the process stalls; the kernel keeps stamping on time
        msg = can.Message(arbitration_id=fid, data=data, timestamp=stamp, is_extended_id=False)
        edge.handle_message("arm", msg)
        stamp += 0.04
        loop_t[0] += 0.04
    return got, dict(edge.stats.rejected)


def test_a_stall_of_the_reader_lets_no_repeat_through_on_socketcan() -> None:
    got, rejected = stuck_master_after_a_stall("socketcan")
    assert len(got) == 5  # the live frames only
    assert rejected == {"counter_repeat": 10}


def test_without_kernel_stamps_the_loop_time_is_all_there_is() -> None:
    # A virtual bus's stamps are not the kernel's: the check falls back on loop
    # time, and there the stall is indistinguishable from a silence.
    got, rejected = stuck_master_after_a_stall("virtual")
    assert len(got) == 6
    assert rejected == {"counter_repeat": 9}
