"""orion-viz's CAN input: the buses read receive-only and published decoded.

``orion-viz --can --no-daemon`` runs in this process on python-can's
virtual bus (a process-wide bus, so a peer bus here is on the same wire) and
writes MCAP; a peer sends feedback and navigation frames built with the codec,
one with a broken CRC and one with an ID the DBC does not bind, until the viewer
stops. The MCAP read back holds each frame on its topic with its signals as
encoded; the peer hears nothing from the viewer.
"""

from __future__ import annotations

import threading
import uuid
from pathlib import Path

import can
import pytest

from orion_daemon.can.codec import Codec
from orion_daemon.viz.main import EXIT_OK, EXIT_USAGE, main
from orion_daemon.viz.mcapread import read_mcap
from tests.harness import load_test_config

CONFIG = load_test_config.__defaults__[0]  # type: ignore[index]
UNKNOWN_ID = 0x3A5


def _frames(codec: Codec) -> list[tuple[str, can.Message]]:
    fb_id, fb = codec.encode("feedback_a", [0.1, -0.2, 0.3], 5)
    nav_id, nav = codec.encode("nav_pos_xy", [12.345, -6.789], 9)
    bad = bytearray(fb)
    bad[7] ^= 0xFF  # CRC byte
    return [
        ("arm", can.Message(arbitration_id=fb_id, data=fb, is_extended_id=False)),
        ("arm", can.Message(arbitration_id=fb_id, data=bytes(bad), is_extended_id=False)),
        ("arm", can.Message(arbitration_id=UNKNOWN_ID, data=b"\x01\x02", is_extended_id=False)),
        ("nav", can.Message(arbitration_id=nav_id, data=nav, is_extended_id=False)),
    ]


def test_can_input_publishes_every_frame_decoded_and_sends_nothing(tmp_path: Path) -> None:
    cfg = load_test_config()
    codec = Codec.from_config(cfg)
    tag = uuid.uuid4().hex[:8]
    channels = {"arm": f"viz-{tag}-arm", "nav": f"viz-{tag}-nav"}
    out = tmp_path / "can.mcap"
    args = [
        "--config", str(CONFIG), "--can", "--no-daemon", "--no-server", "--mcap", str(out),
        "--interface", "virtual", "--duration", "2",
        "--channel-map", ",".join(f"{b}={c}" for b, c in channels.items()),
    ]  # fmt: skip
    peers = {b: can.Bus(interface="virtual", channel=c) for b, c in channels.items()}
    frames = _frames(codec)
    done = threading.Event()
    periods: list[int] = []

    def send() -> None:
        # every 10 ms until the viewer has stopped (it opens its buses after start-up)
        while not done.wait(0.01):
            for bus, msg in frames:
                peers[bus].send(msg)
            periods.append(1)

    sender = threading.Thread(target=send)
    sender.start()
    try:
        code = main(args)  # signal handlers: the main thread
    finally:
        done.set()
        sender.join(timeout=30)
    try:
        heard = [m for p in peers.values() for m in iter(lambda p=p: p.recv(0), None)]  # type: ignore[misc]
    finally:
        for p in peers.values():
            p.shutdown()
    assert code == EXIT_OK
    assert len(periods) > 10
    assert heard == [], "the viewer sent frames onto the bus"
    messages = list(read_mcap(out, log_time_order=False))
    by_topic: dict[str, list[dict[str, object]]] = {}
    for m in messages:
        assert m.schema == "orion.CanFrame"
        by_topic.setdefault(m.topic, []).append(m.message)
    assert set(by_topic) == {"/can/arm/ARM_FB_A", "/can/arm/unknown", "/can/nav/NAV_POS_XY"}
    fb = by_topic["/can/arm/ARM_FB_A"]
    good = [f for f in fb if f["crc_ok"]]
    broken = [f for f in fb if not f["crc_ok"]]
    # each period sends one good and one broken ARM_FB_A: the viewer shows both. The
    # sender runs on while the viewer opens and closes its buses, so its first and its
    # last period may each be cut between the two (broken first, good last).
    assert len(good) > 10
    assert len(good) - len(broken) in (-1, 0, 1)
    for f in good:
        signals = f["signals"]
        assert isinstance(signals, dict)
        assert (f["bus"], f["id"], f["name"]) == ("arm", "0x120", "ARM_FB_A")
        assert signals["J1"] == pytest.approx(0.1, abs=1e-4)
        assert signals["J2"] == pytest.approx(-0.2, abs=1e-4)
        assert signals["J3"] == pytest.approx(0.3, abs=1e-4)
        assert signals["Counter"] == 5
    for f in by_topic["/can/nav/NAV_POS_XY"]:
        signals = f["signals"]
        assert isinstance(signals, dict)
        assert signals["X"] == pytest.approx(12.345, abs=1e-3)
        assert signals["Y"] == pytest.approx(-6.789, abs=1e-3)
    unknown = by_topic["/can/arm/unknown"]
    assert {(f["id"], f["name"], f["data"]) for f in unknown} == {("0x3a5", None, "0102")}
    # one log time per frame, in receive order on each topic
    for topic in by_topic:
        times = [m.log_time for m in messages if m.topic == topic]
        assert times == sorted(times)


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["--no-daemon", "--mcap", "x.mcap"], "--no-daemon needs --can"),
        (["--channel-map", "arm=vcan0"], "--channel-map and --interface need --can"),
    ],
)
def test_can_options_are_refused_without_can(
    args: list[str], message: str, capsys: pytest.CaptureFixture[str]
) -> None:
    assert main(["--config", str(CONFIG), *args]) == EXIT_USAGE
    assert message in capsys.readouterr().err


def test_unknown_bus_in_channel_map_is_named(capsys: pytest.CaptureFixture[str]) -> None:
    code = main(
        ["--config", str(CONFIG), "--can", "--no-daemon", "--no-server", "--mcap",
         "/tmp/never.mcap", "--channel-map", "tether=vcan3"]
    )  # fmt: skip
    assert code == EXIT_USAGE
    assert "--channel-map: got bus 'tether', expected one of: arm, nav" in capsys.readouterr().err
