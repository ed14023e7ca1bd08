"""orion-viz end to end: the daemon and simulator live, the viewer as its own process.

``orion-sim --live`` runs the daemon and the simulator in real time on the
virtual bus and serves the control socket; ``orion-viz`` subscribes to it. One
test speaks Foxglove's WebSocket protocol to the viewer (``websockets`` as the
client, subprotocol ``foxglove.sdk.v1``, which the SDK's server requires and
whose messages are those of ``foxglove.websocket.v1``; messages decoded with
protobuf from the schemas the server advertises); the other has it write MCAP
and reads the file back.
"""

from __future__ import annotations

import asyncio
import base64
import json
import shutil
import statistics
import struct
import subprocess
import sys
import tempfile
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pinocchio as pin
import pytest
import websockets
from google.protobuf import descriptor_pb2, descriptor_pool, message_factory

from orion_daemon.motion.compensation import pose6_to_se3
from orion_daemon.motion.kinematics import arm_kinematics
from orion_daemon.viz.mcapread import read_mcap
from tests import procs
from tests.harness import load_test_config

TOPICS = {
    "/tf": "foxglove.FrameTransforms",
    "/scene/arm": "foxglove.SceneUpdate",
    "/scene/markers": "foxglove.SceneUpdate",
    "/orion/state": "orion.State",
    "/log": "foxglove.Log",
}
ENGAGE_AT_S = 2.0


def _spawn(*args: str) -> subprocess.Popen[str]:
    return subprocess.Popen(
        [sys.executable, *args], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True
    )


@pytest.fixture(scope="module")
def live_socket() -> Iterator[Path]:
    """A daemon + simulator running live for the module's tests."""
    d = Path(tempfile.mkdtemp(prefix="orion-viz-", dir="/tmp"))
    sock = d / "control.sock"
    proc = _spawn(
        "-m", "orion_daemon.sim.main", "--scenario", "paper_r20_20_00_s05", "--live", str(sock),
        "--duration", "120", "--engage-at", str(ENGAGE_AT_S), "--log-level", "info",
    )  # fmt: skip
    try:
        procs.read_until(proc, "live_ready")
        yield sock
    finally:
        procs.close(proc)
        shutil.rmtree(d, ignore_errors=True)


def _viz(sock: Path, *extra: str) -> subprocess.Popen[str]:
    return _spawn(
        "-m", "orion_daemon.viz.main", "--socket", str(sock), "--config",
        str(load_test_config.__defaults__[0]),  # type: ignore[index]
        "--rate", "20", *extra,
    )  # fmt: skip


def _se3(translation: Any, rotation: Any) -> pin.SE3:
    q = pin.Quaternion(rotation.w, rotation.x, rotation.y, rotation.z)
    return pin.SE3(q.toRotationMatrix(), np.array([translation.x, translation.y, translation.z]))


def _resolve(tfs: dict[str, tuple[str, pin.SE3]], child: str, root: str = "world") -> pin.SE3:
    """Compose parent transforms from ``root`` down to ``child``."""
    M = pin.SE3.Identity()
    frame = child
    while frame != root:
        parent, T = tfs[frame]
        M = T * M
        frame = parent
    return M


def _check_frames(tfs: dict[str, tuple[str, pin.SE3]], state: dict[str, Any]) -> None:
    """The transforms against the daemon's kinematics and the navigation pose, to 1 mm."""
    cfg = load_test_config()
    kin = arm_kinematics(cfg)
    mount = pose6_to_se3((*cfg.arm.mount.xyz, *cfg.arm.mount.rpy))
    nav = pose6_to_se3(state["nav_pose"])
    assert np.linalg.norm(_resolve(tfs, "vehicle").translation - nav.translation) < 1e-3
    assert np.allclose(_resolve(tfs, "vehicle").rotation, nav.rotation, atol=1e-3)
    for prefix, key in (("fb", "feedback_q"), ("cmd", "command_q")):
        expect = nav * mount * kin.fk(state[key])
        got = _resolve(tfs, f"{prefix}/tool_link")
        assert np.linalg.norm(got.translation - expect.translation) < 1e-3, prefix
        assert np.allclose(got.rotation, expect.rotation, atol=1e-3)
        # the link frames sit on the arm: the tool is never at the arm base
        assert np.linalg.norm(_resolve(tfs, f"{prefix}/tool_link", "arm_base").translation) > 0.3


def _message_class(channel: dict[str, Any]) -> Any:
    fds = descriptor_pb2.FileDescriptorSet.FromString(base64.b64decode(channel["schema"]))
    pool = descriptor_pool.DescriptorPool()
    pending = list(fds.file)
    while pending:  # dependencies first, whatever order the set lists them in
        progress = False
        for f in list(pending):
            try:
                pool.Add(f)
            except TypeError:
                continue
            pending.remove(f)
            progress = True
        assert progress, f"unresolvable schema for {channel['topic']}"
    return message_factory.GetMessageClass(pool.FindMessageTypeByName(channel["schemaName"]))


async def _request(sock: Path, mode: str) -> dict[str, Any]:
    """Ask the daemon for a mode over its control socket (as orionctl mode MODE)."""
    reader, writer = await asyncio.open_unix_connection(str(sock))
    writer.write(json.dumps({"v": 1, "id": 1, "cmd": "mode", "mode": mode}).encode() + b"\n")
    await writer.drain()
    reply: dict[str, Any] = json.loads(await asyncio.wait_for(reader.readline(), 10))
    writer.close()
    return reply


async def _foxglove_client(port: int, sock: Path) -> dict[str, Any]:
    """Subscribe to every channel; once data flows, put the daemon in hold; collect until
    the mode change is in /log and a hold sample has a full /tf."""
    uri = f"ws://127.0.0.1:{port}"
    got: dict[str, Any] = {"server_info": None, "channels": {}, "by_time": {}, "logs": []}
    async with websockets.connect(uri, subprotocols=["foxglove.sdk.v1"]) as ws:  # type: ignore[list-item]
        assert ws.subprotocol == "foxglove.sdk.v1"
        decoders: dict[int, tuple[str, Any]] = {}
        asked = False
        for _ in range(4000):
            raw = await asyncio.wait_for(ws.recv(), 20)
            if isinstance(raw, str):
                msg = json.loads(raw)
                if msg["op"] == "serverInfo":
                    got["server_info"] = msg
                elif msg["op"] == "advertise":
                    subs = []
                    for ch in msg["channels"]:
                        got["channels"][ch["topic"]] = ch
                        sub_id = len(decoders) + 1
                        decode = (
                            json.loads
                            if ch["encoding"] == "json"
                            else _message_class(ch).FromString
                        )
                        decoders[sub_id] = (ch["topic"], decode)
                        subs.append({"id": sub_id, "channelId": ch["id"]})
                    await ws.send(json.dumps({"op": "subscribe", "subscriptions": subs}))
                continue
            assert raw[0] == 0x01, "message data opcode"
            sub_id, log_time = struct.unpack_from("<IQ", raw, 1)
            topic, decode = decoders[sub_id]
            message = decode(raw[13:])
            if topic == "/log":
                got["logs"].append(message)
                continue
            got["by_time"].setdefault(log_time, {})[topic] = message
            sample = got["by_time"][log_time]
            state = sample.get("/orion/state")
            if (
                not asked
                and not got.get("engage_reply", {}).get("ok", False)
                and state is not None
                and state["mode"] == "bypass"
                and "/tf" in sample
            ):
                # the scripted engagement may have been refused (predictor not yet
                # ready on a loaded machine): ask again until accepted, as an operator
                # would; never after that (a late bypass sample must not undo the hold)
                got["engage_reply"] = await _request(sock, "compensated")
            if not asked and state is not None and state["mode"] == "compensated":
                got["hold_reply"] = await _request(sock, "hold")
                asked = True
            seen_hold = any("compensated -> hold" in m.message for m in got["logs"])
            ready = state is not None and "/tf" in sample and state["mode"] == "hold"
            if ready and seen_hold and state["tip_deviation_mm"] is not None:
                got["final"] = sample
                return got
    last = next((v["/orion/state"] for v in reversed(got["by_time"].values())
                 if "/orion/state" in v), None)  # fmt: skip
    raise AssertionError(
        f"no hold sample with transforms arrived; hold request: {got.get('hold_reply')}, "
        f"engage request: {got.get('engage_reply')}, "
        f"last state: {last and (last['mode'], last['faults'], last['tip_deviation_mm'])}, "
        f"logs: {[m.message for m in got['logs']][-10:]}"
    )


def test_foxglove_websocket_serves_the_arm_in_the_world(live_socket: Path) -> None:
    viz = _viz(live_socket, "--listen", "127.0.0.1:0", "--exit-on-disconnect")
    try:
        listening = procs.read_until(viz, "viz_listening")[-1]
        assert listening["host"] == "127.0.0.1"
        port = int(listening["port"])  # type: ignore[call-overload]
        got = asyncio.run(_foxglove_client(port, live_socket))
    finally:
        procs.close(viz)
    assert got["server_info"]["name"] == "orion-viz"
    assert {t: c["schemaName"] for t, c in got["channels"].items()} == TOPICS
    assert got["channels"]["/tf"]["encoding"] == "protobuf"
    final = got["final"]
    state = final["/orion/state"]
    tfs = {t.child_frame_id: (t.parent_frame_id, _se3(t.translation, t.rotation))
           for t in final["/tf"].transforms}  # fmt: skip
    assert {"vehicle", "vehicle_predicted", "arm_base", "held", "target"} <= set(tfs)
    assert tfs["arm_base"][0] == "vehicle"
    _check_frames(tfs, state)
    assert got["hold_reply"]["ok"] is True
    # Holding: the held point is the tool pose when hold engaged; the tip stays near it.
    held = _resolve(tfs, "held").translation
    tip = _resolve(tfs, "fb/tool_link").translation
    dev = state["tip_deviation_mm"]
    assert np.allclose((tip - held) * 1000.0, [dev["x"], dev["y"], dev["z"]], atol=1.0)
    assert dev["norm"] < 50.0
    hold = next(m for m in got["logs"] if "compensated -> hold" in m.message)
    assert (hold.name, hold.level) == ("orion-daemon", 2)  # foxglove.LogLevel INFO


def test_mcap_recording_reads_back(live_socket: Path, tmp_path: Path) -> None:
    out = tmp_path / "run.mcap"
    viz = _viz(live_socket, "--no-server", "--mcap", str(out), "--duration", "4")
    try:
        stopped = procs.read_until(viz, "viz_stopped")[-1]
        assert viz.wait(timeout=30) == 0
    finally:
        procs.close(viz)
    samples = int(stopped["samples"])  # type: ignore[call-overload]
    assert 60 <= samples <= 81  # 20 Hz for 4 s, the first at once
    messages = list(read_mcap(out, log_time_order=False))  # in the order written
    assert {m.topic: m.schema for m in messages} == TOPICS
    counts = {t: sum(1 for m in messages if m.topic == t) for t in TOPICS}
    assert counts["/tf"] == counts["/orion/state"] == counts["/scene/markers"] == samples
    assert 4 <= counts["/scene/arm"] <= 5  # once a second
    assert counts["/log"] >= 1
    times = [m.log_time for m in messages]
    assert times == sorted(times)
    states = [m.message for m in messages if m.topic == "/orion/state"]
    # the daemon's own spacing of the samples: 20 Hz on its clock
    assert statistics.median(np.diff([s["t"] for s in states])) == pytest.approx(0.05, abs=2e-3)
    state_times = [m.log_time for m in messages if m.topic == "/orion/state"]
    # message times keep the daemon's spacing (one offset for the whole run)
    offsets = [ns / 1e9 - st["t"] for ns, st in zip(state_times, states, strict=True)]
    assert max(offsets) - min(offsets) < 1e-5
    tf = [m for m in messages if m.topic == "/tf"][-1]
    state = states[-1]
    tfs = {t.child_frame_id: (t.parent_frame_id, _se3(t.translation, t.rotation))
           for t in tf.message.transforms}  # fmt: skip
    _check_frames(tfs, state)
