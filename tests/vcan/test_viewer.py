"""orion-viz --can on real SocketCAN: it publishes every frame on the links, sends none.

The viewer runs with no daemon (``--no-daemon``) on vcan0/vcan1 and records
MCAP; ``cansend`` puts codec-built frames on both links (a good and a broken-CRC
ARM_FB_A, an ID the DBC does not bind, a NAV_POS_XY) and ``candump`` records
everything on them. Stopped with SIGTERM, the viewer publishes what its sockets
still hold, so the recording holds exactly the frames candump saw, decoded; and
candump saw nothing but what cansend sent.
"""

from __future__ import annotations

import json
import signal
from pathlib import Path

import pytest

from orion_daemon.can.codec import Codec
from orion_daemon.config.load import load_config
from orion_daemon.viz.mcapread import read_mcap

from .conftest import CandumpFactory, SpawnFactory, cansend

REPO = Path(__file__).resolve().parents[2]
CONFIG = REPO / "hwconfig" / "orion7p.yaml"
# Start-up in the TCG guest is slow (python with pinocchio and foxglove: ~20 s).
START_TIMEOUT = 90.0
UNKNOWN_ID = 0x3A5


def test_viewer_publishes_every_frame_decoded_and_sends_none(
    can_utils: tuple[str, str], candump: CandumpFactory, spawn: SpawnFactory, tmp_path: Path
) -> None:
    arm, nav = can_utils
    codec = Codec.from_config(load_config(CONFIG))
    recorder = candump(arm, nav, lifetime=240.0)
    out = tmp_path / "viewer.mcap"
    viewer = spawn(
        "orion-viz", "--config", str(CONFIG), "--can", "--no-daemon", "--no-server",
        "--mcap", str(out), "--channel-map", f"arm={arm},nav={nav}", lifetime=240.0,
    )  # fmt: skip
    viewer.wait_for_output("viz_can", START_TIMEOUT, stream="stderr")

    fb_id, fb = codec.encode("feedback_a", [0.1, -0.2, 0.3], 5)
    nav_id, pos = codec.encode("nav_pos_xy", [12.345, -6.789], 9)
    broken = fb[:7] + bytes([fb[7] ^ 0xFF])
    sent = [
        (arm, fb_id, fb),
        (arm, fb_id, broken),
        (arm, UNKNOWN_ID, b"\x01\x02"),
        (nav, nav_id, pos),
    ]
    for channel, frame_id, data in sent:
        cansend(channel, f"{frame_id:03X}#{data.hex().upper()}")
    # vcan delivers to every socket on the link within the send: once candump has
    # the last frame, so do the viewer's sockets.
    recorder.wait_for(lambda m: m.arbitration_id == nav_id)
    result = viewer.stop(signal.SIGTERM)
    seen = recorder.stop()

    assert result.returncode == 0, result.stderr
    stopped = next(
        json.loads(line) for line in result.stderr.splitlines() if '"viz_stopped"' in line
    )
    assert stopped["can_frames"] == {"arm": 3, "nav": 1}, stopped
    on_bus = [(m.channel, m.arbitration_id, bytes(m.data)) for m in seen]
    assert on_bus == sent, "a frame on the links that cansend did not send (the viewer's?)"

    messages = list(read_mcap(out, log_time_order=False))
    assert {m.schema for m in messages} == {"orion.CanFrame"}
    topics = [m.topic for m in messages]
    assert topics == [
        "/can/arm/ARM_FB_A", "/can/arm/ARM_FB_A", "/can/arm/unknown", "/can/nav/NAV_POS_XY"
    ]  # fmt: skip
    good, bad, unknown, position = (m.message for m in messages)
    assert (good["id"], good["crc_ok"], bad["crc_ok"]) == ("0x120", True, False)
    assert good["signals"]["J1"] == pytest.approx(0.1, abs=1e-4)
    assert good["signals"]["J3"] == pytest.approx(0.3, abs=1e-4)
    assert bad["data"] == broken.hex()
    assert (unknown["name"], unknown["data"]) == (None, "0102")
    assert position["signals"]["X"] == pytest.approx(12.345, abs=1e-3)
    assert position["signals"]["Y"] == pytest.approx(-6.789, abs=1e-3)
    # stamped with the kernel's receive time, the one candump printed
    for m, frame in zip(messages, seen, strict=True):
        assert m.message["t"] == pytest.approx(frame.timestamp, abs=0.5)
