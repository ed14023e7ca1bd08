"""The CAN simulator alone on the virtual bus: what it sends, how it takes commands."""

from __future__ import annotations

import asyncio
import dataclasses
import math
import signal
import subprocess
import sys
from collections import defaultdict
from pathlib import Path

import numpy as np
import pytest

from orion_daemon.can.codec import Codec, CounterCheck, Rejected
from orion_daemon.can.crc import crc8
from orion_daemon.config.model import Config
from orion_daemon.core.records import (
    ArmFeedbackAux,
    ArmFeedbackHalf,
    MasterArmHalf,
    MasterAux,
    NavKind,
    NavSample,
    Record,
)
from orion_daemon.runtime.clock import VirtualClock
from orion_daemon.sim.can_sim import CanSimulator
from orion_daemon.sim.cosim import tip_deviation
from orion_daemon.sim.master import JointSine
from orion_daemon.sim.paths import SCENARIOS
from orion_daemon.sim.plant import PlantParams, load_plant_params
from orion_daemon.sim.scenario import Scenario, build_master, build_nav, load_scenario
from orion_daemon.sim.wire import wrap_attitude
from tests.harness import Peer, load_test_config, virtual_buses
from tests.procs import close, read_until

REPO = Path(__file__).resolve().parents[1]
PLANT = REPO / "hwconfig" / "sim_plant.yaml"
Q_STEP = 0.0002  # joint resolution on the wire
TARGET_DELTA = (0.05, -0.05, 0.05, 0.1, -0.1, 0.1)


def sixdof_scenario() -> Scenario:
    """Vehicle rotating about a yaw of -30° (so yaw must wrap to 330° on the wire),
    DVL on, and a master arm that is not still (a sine on the azimuth)."""
    s = load_scenario(SCENARIOS / "sixdof_r10_10_05_s05_rpy.yaml")
    vehicle = dataclasses.replace(s.vehicle, origin_deg=(0.0, 0.0, -30.0))
    master = dataclasses.replace(s.master, sines=(JointSine(0, 0.05, 2.0),))
    return dataclasses.replace(s, vehicle=vehicle, master=master)


class Rig:
    """A simulator on virtual buses under a virtual clock, with a peer in the daemon's seat."""

    def __init__(self, prefix: str, scenario: Scenario | None = None) -> None:
        self.cfg: Config = load_test_config()
        self.scenario = scenario or load_scenario(SCENARIOS / "paper_r20_20_10_s05.yaml")
        self.plant_params: PlantParams = load_plant_params(PLANT)
        self.clock = VirtualClock()
        self.buses = virtual_buses(self.cfg, prefix)
        self.sim = CanSimulator(self.cfg, self.scenario, self.plant_params, self.clock, self.buses)
        self.codec = Codec.from_config(self.cfg)
        self.peer = Peer(self.codec, self.buses)
        self.stop = asyncio.Event()
        self._task: asyncio.Task[None] | None = None

    async def __aenter__(self) -> Rig:
        self.sim.open()
        self.clock.add_pump(self.sim.edge.pump)
        self._task = asyncio.create_task(self.sim.run(self.stop, receive=False))
        await self.clock.settle()
        return self

    async def __aexit__(self, *exc: object) -> None:
        if self._task is not None:
            self.stop.set()
            await self.clock.settle()
            await asyncio.wait_for(self._task, timeout=5)
        self.peer.close()

    def command(self, q: tuple[float, ...], jaw: float) -> None:
        self.peer.send("arm", "command_a", [*q[0:3], 0.0])
        self.peer.send("arm", "command_b", [*q[3:6], 0.0])
        self.peer.send("arm", "command_aux", [jaw, 0.0])

    def feedback(self) -> list[ArmFeedbackHalf]:
        return [r for r in self.peer.decode_all("arm") if isinstance(r, ArmFeedbackHalf)]


def last_feedback_q(halves: list[ArmFeedbackHalf]) -> tuple[float, ...]:
    q = [math.nan] * 6
    for h in halves:
        q[h.first_joint : h.first_joint + 3] = h.q
    return tuple(q)


# ------------------------------------------------------------------------------ what it sends
async def test_sends_master_feedback_and_nav_at_their_rates_with_valid_frames(
    channel_prefix: str,
) -> None:
    scenario = sixdof_scenario()
    async with Rig(channel_prefix, scenario) as rig:
        cfg = rig.cfg
        check = CounterCheck({})  # no resync: every frame must be exactly the next counter
        seen: dict[str, list[tuple[float, Record]]] = defaultdict(list)
        rejected: list[Rejected] = []
        step = 0.005
        for k in range(1, 202):  # to 1.005 s: the 100 ticks of a 10 ms stream up to 1.0 s
            await rig.clock.run_until(k * step)
            for bus in ("arm", "nav"):
                for msg in rig.peer.drain(bus):
                    rec = rig.codec.decode(msg.arbitration_id, msg.data, rig.clock.now(), check)
                    if isinstance(rec, Rejected):
                        rejected.append(rec)
                        continue
                    role = rig.codec.by_id[msg.arbitration_id].role
                    seen[role].append((rig.clock.now(), rec))
        assert rejected == []
        assert not set(seen) & {"command_a", "command_b", "command_aux", "status"}

        for role, period in (
            ("master_a", cfg.can.master.period_s),
            ("master_aux", cfg.can.master.period_s),
            ("feedback_b", cfg.can.feedback.period_s),
            ("feedback_aux", cfg.can.feedback.period_s),
        ):
            times = np.array([t for t, _ in seen[role]])
            assert len(times) == round(1.0 / period), role
            assert np.allclose(np.diff(times), period), role

        # master frames carry the operator's arm at the tick time (ticks at k·period)
        master = build_master(scenario)
        for k, (_, rec) in enumerate(seen["master_a"], start=1):
            assert isinstance(rec, MasterArmHalf)
            t_tick = k * cfg.can.master.period_s
            assert rec.q == pytest.approx(master.q(t_tick)[0:3], abs=Q_STEP / 2 + 1e-9)
        aux = [rec for _, rec in seen["master_aux"]]
        assert all(isinstance(r, MasterAux) and r.deadman for r in aux)
        assert [r.comp_request for r in aux if isinstance(r, MasterAux)] == [False] * len(aux)
        # an arm never commanded reports its initial pose, the master's q0
        q0 = scenario.master.q0
        for _, rec in seen["feedback_b"]:
            assert isinstance(rec, ArmFeedbackHalf)
            assert rec.q == pytest.approx(q0[3:6], abs=Q_STEP)
        assert all(
            isinstance(r, ArmFeedbackAux) and r.arm_fault == 0 for _, r in seen["feedback_aux"]
        )

        # navigation: exactly what an identically seeded sensor delivers, when it delivers it
        expected = build_nav(scenario, rig.sim.seed).due(rig.clock.now())
        fixes = [o for o in expected if o.position is not None]
        dvl = [o for o in expected if o.velocity is not None]
        assert fixes
        assert dvl
        xy = seen["nav_pos_xy"]
        att = seen["nav_attitude"]
        vel = seen["nav_velocity"]
        assert len(xy) == len(seen["nav_pos_z"]) == len(att) == len(fixes)
        assert len(vel) == len(dvl)
        for out, (t_rx, rec), (_, rec_att) in zip(fixes, xy, att, strict=True):
            assert isinstance(rec, NavSample)
            assert isinstance(rec_att, NavSample)
            assert out.position is not None
            assert out.attitude is not None
            assert out.t_delivered <= t_rx < out.t_delivered + step + 1e-9
            assert rec.axes == (0, 1)
            assert rec.values == pytest.approx(out.position[0:2], abs=0.0006)
            roll, pitch, yaw = rec_att.values
            assert 0.0 <= yaw < 2 * math.pi
            assert math.degrees(yaw) == pytest.approx(330.0, abs=2.0)
            want = wrap_attitude(*out.attitude)
            assert (roll, pitch, yaw) == pytest.approx(want, abs=math.radians(0.006))
        for out, (_, rec) in zip(dvl, vel, strict=True):
            assert isinstance(rec, NavSample)
            assert rec.kind == NavKind.VELOCITY
            assert out.velocity is not None
            assert rec.values == pytest.approx(out.velocity, abs=0.0006)
        log = rig.sim.sim_log()
        assert np.array_equal(log.fix_t_measured, [o.t_measured for o in fixes])
        assert np.array_equal(log.dvl_t_measured, [o.t_measured for o in dvl])


def test_wrap_attitude_keeps_the_rotation_and_the_dbc_ranges() -> None:
    import pinocchio as pin

    rng = np.random.default_rng(7)
    for _ in range(200):
        r, p, y = rng.uniform(-10.0, 10.0, 3)
        wr, wp, wy = wrap_attitude(r, p, y)
        assert -math.pi <= wr <= math.pi
        assert -math.pi / 2 <= wp <= math.pi / 2
        assert 0.0 <= wy < 2 * math.pi
        R = pin.rpy.rpyToMatrix(r, p, y)
        assert np.allclose(pin.rpy.rpyToMatrix(wr, wp, wy), R, atol=1e-12)
    assert wrap_attitude(0.0, 0.0, -1e-18)[2] == 0.0


# ------------------------------------------------------------------------------ commands
async def test_follows_commands_within_velocity_limits(channel_prefix: str) -> None:
    async with Rig(channel_prefix) as rig:
        q0 = rig.scenario.master.q0
        target = tuple(q + d for q, d in zip(q0, TARGET_DELTA, strict=True))
        period = 1.0 / rig.cfg.tasks.command_hz
        early: tuple[float, ...] | None = None
        for k in range(round(3.0 / period)):
            rig.command(target, 0.07)
            await rig.clock.advance(period)
            if k == round(0.1 / period) - 1:
                early = rig.sim.plant.true_q()
        assert rig.sim.edge.stats.rejected_total == 0
        assert rig.sim.counters.command_halves_applied == 2 * round(3.0 / period)
        joints = rig.plant_params.joints
        # 0.1 s in: moving towards the target, no faster than the joint can
        assert early is not None
        for i, j in enumerate(joints):
            moved = (early[i] - q0[i]) * math.copysign(1.0, TARGET_DELTA[i])
            assert 0.0 < moved <= j.max_velocity * 0.1 + 1e-9, j.name
        log = rig.sim.sim_log()
        speed = np.abs(np.diff(log.q_true, axis=0)) / np.diff(log.t)[:, None]
        vmax = np.array([j.max_velocity for j in joints])
        assert np.all(speed <= vmax * (1 + 1e-6))
        assert np.all(speed.max(axis=0) > 0.5 * vmax)  # it did use its speed
        # arrived: within the valve deadband, encoder and wire quantisation of the target
        fb = last_feedback_q(rig.feedback())
        for i, j in enumerate(joints):
            tol = j.deadband_error_rad + j.encoder_step_rad + Q_STEP
            assert fb[i] == pytest.approx(target[i], abs=tol), j.name
        assert rig.sim.plant.jaw() == pytest.approx(0.07, abs=1e-4)
        assert not rig.sim.plant.timed_out


async def test_rejects_bad_crc_repeated_and_skipped_counters(channel_prefix: str) -> None:
    async with Rig(channel_prefix) as rig:
        q0 = rig.scenario.master.q0
        a = [q0[0] + 0.1, q0[1], q0[2], 0.0]
        b = [q0[0] - 0.1, q0[1], q0[2], 0.0]
        stats = rig.sim.edge.stats

        async def send(values: list[float], counter: int, corrupt: bool = False) -> None:
            fid, data = rig.codec.encode("command_a", values, counter)
            if corrupt:
                data = data[:7] + bytes([data[7] ^ 0x5A])
                assert data[7] != crc8(fid, data[:7])
            rig.peer.send_raw("arm", fid, data)
            await rig.clock.advance(0.01)

        def setpoint_az() -> float:
            return rig.sim.plant.setpoint()[0]

        await send(a, 0)
        assert setpoint_az() == pytest.approx(a[0], abs=Q_STEP)
        await send(b, 1, corrupt=True)
        assert stats.rejected["bad_crc"] == 1
        assert setpoint_az() == pytest.approx(a[0], abs=Q_STEP)
        await send(b, 0)  # the counter of the last accepted frame again: stale
        assert stats.rejected["counter_repeat"] == 1
        assert setpoint_az() == pytest.approx(a[0], abs=Q_STEP)
        await send(b, 5)  # frames lost: rejected, and the check resynchronises on 5
        assert stats.rejected["counter_skip"] == 1
        assert setpoint_az() == pytest.approx(a[0], abs=Q_STEP)
        await send(b, 6)
        assert setpoint_az() == pytest.approx(b[0], abs=Q_STEP)
        assert stats.rejected_total == 3
        assert rig.sim.counters.command_halves_applied == 2


async def test_holds_position_when_commands_stop(channel_prefix: str) -> None:
    async with Rig(channel_prefix) as rig:
        q0 = rig.scenario.master.q0
        target = (q0[0] + 0.3, *q0[1:])
        for _ in range(50):  # 0.5 s of commands, then silence
            rig.command(target, 0.05)
            await rig.clock.advance(0.01)
        t_stop = rig.clock.now()
        moving = rig.sim.plant.true_q()[0]
        assert moving > q0[0] + 0.02
        timeout = rig.plant_params.command_timeout_s
        await rig.clock.advance(timeout + 0.05)
        assert rig.sim.plant.timed_out
        assert rig.sim.counters.watchdog_holds == 1
        held = rig.sim.plant.setpoint()
        await rig.clock.advance(1.5)
        q_a = rig.sim.plant.true_q()
        await rig.clock.advance(1.0)
        q_b = rig.sim.plant.true_q()
        assert rig.sim.plant.setpoint() == held
        assert q_a == pytest.approx(q_b, abs=1e-6)  # at rest
        assert q_b[0] < target[0] - 0.1  # it stopped, it did not go on to the target
        fb = last_feedback_q(rig.feedback())
        assert fb[0] == pytest.approx(
            held[0], abs=rig.plant_params.joints[0].deadband_error_rad + Q_STEP
        )
        log = rig.sim.sim_log()
        assert not log.holding[(log.t > 0.05) & (log.t < t_stop)].any()
        assert log.holding[log.t > t_stop + timeout + 0.01].all()


async def test_keeps_the_daemon_heartbeat_and_scores_the_tip_online(channel_prefix: str) -> None:
    async with Rig(channel_prefix) as rig:
        rig.peer.send("arm", "status", [1.0, 4.0, 0.01, 0.02, 0.2, 0.0])
        await rig.clock.advance(3.0)
        status = rig.sim.last_status
        assert status is not None
        assert (status.mode, status.faults) == (1, 4)
        assert rig.sim.counters.status_received == 1
        online = rig.sim.deviation.result()
        assert online is not None
        assert rig.sim.deviation.t_from == 2.0  # the scenario's compensate switch
        offline = tip_deviation(rig.sim.sim_log(), 2.0)
        assert online.samples == offline.samples
        assert online.rms_cm == pytest.approx(offline.rms_cm, rel=1e-9)
        assert online.max_cm == pytest.approx(offline.max_cm, rel=1e-9)
        assert online.orient_rms_deg == pytest.approx(offline.orient_rms_deg, rel=1e-9)
        assert online.orient_max_deg == pytest.approx(offline.orient_max_deg, rel=1e-9)
        assert online.max_norm_cm > 0.5  # an uncommanded arm rides along with the vehicle


# ------------------------------------------------------------------------------ as a process
def _read_json_until(proc: subprocess.Popen[str], event: str, timeout: float = 60.0) -> None:
    read_until(proc, event, timeout)


def test_realtime_process_stops_cleanly_on_sigint(tmp_path: Path) -> None:
    csv_path = tmp_path / "truth.csv"
    proc = subprocess.Popen(
        [
            sys.executable, "-m", "orion_daemon.sim.main",
            "--scenario", "paper_r20_20_10_s05", "--interface", "virtual",
            "--channel-map", f"arm={tmp_path.name}-arm,nav={tmp_path.name}-nav",
            "--duration", "600", "--report-every", "0.2", "--log-csv", str(csv_path),
        ],
        stdin=subprocess.DEVNULL, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )  # fmt: skip
    try:
        _read_json_until(proc, "sim_progress")
        proc.send_signal(signal.SIGINT)
        _read_json_until(proc, "sim_summary")
        assert proc.wait(timeout=30) == 0
        assert proc.stdout is not None
        assert "tip deviation" in proc.stdout.read()
        header, *rows = csv_path.read_text().splitlines()
        assert header.startswith("t,vehicle_x,")
        assert len(rows) >= 10  # at least the 0.2 s before the progress line, at 100 Hz
    finally:
        close(proc)
