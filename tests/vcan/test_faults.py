"""Bus faults on real SocketCAN: the arm link goes down and up under a running daemon.

``ip link set vcan0 down`` makes the kernel fail every send on the link with
ENETDOWN and report ENETDOWN once on every socket bound to it; the daemon
must turn that into BUS_ERROR/TX_ERROR states (set while the link is down,
cleared when it is up and working again), log each change once as a JSON
event with the errno, hold the arm, and never print a traceback.
"""

from __future__ import annotations

import json
import shutil
import signal
import socket
import subprocess
import threading
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import can
import pytest
from can.interfaces.socketcan import SocketcanBus

from orion_daemon.can.codec import Codec
from orion_daemon.config.load import load_config

from .conftest import SpawnFactory, wait_until

REPO = Path(__file__).resolve().parents[2]
CONFIG = REPO / "hwconfig" / "orion7p.yaml"
ARM = "vcan0"
OUTAGES = 2


def ip_link(state: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        ["ip", "link", "set", ARM, state], capture_output=True, text=True, check=False, timeout=10
    )


class Master(threading.Thread):
    """A replica master on vcan0 at 100 Hz (deadman pressed); sends may fail while down."""

    def __init__(self, codec: Codec) -> None:
        super().__init__(daemon=True)
        self.codec = codec
        self.bus = SocketcanBus(channel=ARM)
        self.stop = threading.Event()
        self.failed = 0

    def run(self) -> None:
        k = 0
        while not self.stop.wait(0.01):
            for role, values in (
                ("master_a", [0.0, 0.6, -0.8]),
                ("master_b", [0.0, 0.9, 0.0]),
                ("master_aux", [0.02, 0.0, 1.0]),
            ):
                fid, data = self.codec.encode(role, values, k % 16)
                try:
                    self.bus.send(can.Message(arbitration_id=fid, data=data, is_extended_id=False))
                except can.CanError:
                    self.failed += 1
            k += 1

    def close(self) -> None:
        self.stop.set()
        self.join(timeout=5)
        self.bus.shutdown()


@pytest.fixture
def master(vcan_channels: tuple[str, str]) -> Iterator[Master]:
    m = Master(Codec.from_config(load_config(CONFIG)))
    m.start()
    yield m
    m.close()


def status(sock: Path) -> dict[str, Any]:
    """The daemon's snapshot over its control socket (the protocol's ``status``).

    Spoken directly rather than through orionctl: a fresh python process per poll
    takes seconds to start in a TCG guest on a busy host.
    """
    with socket.socket(socket.AF_UNIX, socket.SOCK_STREAM) as conn:
        conn.settimeout(30)
        conn.connect(str(sock))
        conn.sendall(b'{"v": 1, "id": 1, "cmd": "status"}\n')
        reply = conn.makefile("rb").readline()
    message = json.loads(reply)
    assert message["ok"], message
    snap: dict[str, Any] = message["result"]
    return snap


def test_link_down_and_up_sets_and_clears_bus_error_without_a_traceback(
    vcan_channels: tuple[str, str], spawn: SpawnFactory, tmp_path: Path, master: Master
) -> None:
    if shutil.which("ip") is None:
        pytest.skip("no ip(8) to take the link down")
    sock = tmp_path / "ctl.sock"
    daemon = spawn(
        "orion-daemon",
        "--config",
        str(CONFIG),
        "--channel-map",
        f"arm={vcan_channels[0]},nav={vcan_channels[1]}",
        "--socket",
        str(sock),
        lifetime=600,
    )
    # A TCG guest on a busy host starts python slowly.
    wait_until(sock.exists, 300, what=f"the control socket {sock}")

    def fresh() -> bool:
        try:
            return "MASTER_STALE" not in status(sock)["faults"]
        except ConnectionRefusedError:  # bound, not yet listening
            return False

    wait_until(fresh, 60, what="a fresh master stream")
    try:
        for _ in range(OUTAGES):
            down = ip_link("down")
            if down.returncode != 0:
                pytest.skip(f"cannot take {ARM} down: {down.stderr.strip()}")
            snap = wait_until(
                lambda: (
                    s
                    if {"BUS_ERROR", "TX_ERROR"} <= set((s := status(sock))["faults"])
                    and s["bypass_holding"]
                    else None
                ),
                10,
                what="BUS_ERROR and TX_ERROR while the link is down",
            )
            assert snap["bus_faults"] == {"arm": "ENETDOWN"}
            assert ip_link("up").returncode == 0
            wait_until(
                lambda: not {"BUS_ERROR", "TX_ERROR", "MASTER_STALE"} & set(status(sock)["faults"]),
                10,
                what="BUS_ERROR and TX_ERROR cleared once the link is up",
            )
    finally:
        ip_link("up")
    daemon.send_signal(signal.SIGTERM)
    result = daemon.wait(30)
    assert result.returncode == 0
    lines = daemon.stderr_text().splitlines()
    assert "Traceback" not in daemon.stderr_text()
    events = [json.loads(line) for line in lines]  # every line is a JSON log event
    names = [e["event"] for e in events]
    bus_events = [
        (e["event"], e.get("bus"), e.get("fault"), e.get("by"), e.get("errno_name"))
        for e in events
        if e["event"].startswith("can_")
    ]
    for name in ("can_bus_fault", "can_tx_fault", "can_bus_recovered", "can_tx_recovered"):
        assert names.count(name) == OUTAGES, (name, names.count(name), bus_events[:40])
    for e in events:
        if e["event"] in ("can_bus_fault", "can_tx_fault"):
            assert e["errno"] == 100
            assert e["errno_name"] == "ENETDOWN"
