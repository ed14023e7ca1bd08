"""Compensated mode end to end in-process: virtual bus, virtual clock, moving vehicle.

Only command frames (decoded like the arm would) are used to judge where the
tool is commanded; the vehicle's true motion is known to the test.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable

import numpy as np
import pytest

from orion_daemon.core.modes import Mode, Status
from orion_daemon.core.records import CommandHalf, StatusRecord
from orion_daemon.motion.compensation import pose6_to_se3
from orion_daemon.motion.trajectory import TrajectoryStep
from tests.harness import Harness, load_test_config

Q0 = (0.0, 0.5, -0.7, 0.0, 0.7, 0.0)  # a mid-workspace master pose, tool ~1 m out
DT = 0.01
NAV_EVERY = 20  # 5 Hz navigation


def vehicle_6dof(t: float) -> tuple[float, ...]:
    """A slow 6-DOF drift: 5 cm / 3 cm / 2 cm sway-surge-heave, 1.5° roll, 2° yaw."""
    w = 0.4
    return (
        0.05 * math.sin(w * t),
        0.03 * math.cos(w * t) - 0.03,
        0.02 * math.sin(0.7 * w * t),
        math.radians(1.5) * math.sin(0.3 * t),
        math.radians(0.5) * math.sin(0.25 * t),
        math.radians(2.0) * math.sin(0.2 * t),
    )


class Run:
    """Drives the harness: master at 100 Hz, navigation at 5 Hz, collects commands."""

    def __init__(self, h: Harness, vehicle: Callable[[float], tuple[float, ...]]) -> None:
        self.h = h
        self.vehicle = vehicle
        self.k = 0
        self.nav_on = True
        self.master: tuple[float, ...] = Q0
        self.comp = False
        self.cmd: list[float | None] = [None] * 6
        self.samples: list[tuple[float, np.ndarray]] = []  # (t, full command q)
        self.beats: list[StatusRecord] = []

    @property
    def t(self) -> float:
        return self.k * DT

    async def step(self, n: int = 1) -> None:
        for _ in range(n):
            t = self.t
            self.h.peer.send("arm", "master_a", self.master[0:3])
            self.h.peer.send("arm", "master_b", self.master[3:6])
            # Jaw, the CompRequest switch, the deadman (pressed).
            self.h.peer.send("arm", "master_aux", [0.02, float(self.comp), 1.0])
            if self.nav_on and self.k % NAV_EVERY == 0:
                p = self.vehicle(t)
                self.h.peer.send("nav", "nav_pos_xy", p[0:2])
                self.h.peer.send("nav", "nav_pos_z", p[2:3])
                self.h.peer.send("nav", "nav_attitude", [p[3], p[4], p[5] % (2 * math.pi)])
            await self.h.advance(DT)
            self.k += 1
            for rec in self.h.peer.decode_all("arm"):
                if isinstance(rec, CommandHalf):
                    self.cmd[rec.first_joint : rec.first_joint + 3] = rec.q
                    if rec.first_joint == 3 and None not in self.cmd:
                        self.samples.append((self.t, np.array(self.cmd, dtype=float)))
                elif isinstance(rec, StatusRecord):
                    self.beats.append(rec)

    def world_tool(self, t: float, q: np.ndarray, lookahead: float) -> np.ndarray:
        d = self.h.daemon
        m = d.cfg.arm.mount
        vMa = pose6_to_se3((*m.xyz, *m.rpy))
        W = pose6_to_se3(self.vehicle(t + lookahead)) * vMa * d.kin.fk(q)
        return np.asarray(W.translation).copy()


def assert_within_limits(h: Harness, samples: list[tuple[float, np.ndarray]]) -> None:
    """Positions within limits; velocities from successive frames within limits.

    Frames are quantised to 0.0002 rad, so a finite-difference velocity carries up
    to 2 steps / dt of quantisation error on top of the true value.
    """
    lims = h.daemon.limits
    lo = np.array([j.min for j in lims])
    hi = np.array([j.max for j in lims])
    vmax = np.array([j.velocity for j in lims])
    q = np.array([s[1] for s in samples])
    t = np.array([s[0] for s in samples])
    assert (q >= lo - 1e-4).all()
    assert (q <= hi + 1e-4).all()
    dq = np.diff(q, axis=0)
    dt = np.diff(t)
    ok = dt > 0
    v = np.abs(dq[ok] / dt[ok, None])
    assert (v <= vmax + 2 * 0.0002 / DT).all(), f"velocity {v.max(0)} over {vmax}"


async def engage(run: Run, warmup_s: float = 10.0) -> float:
    await run.step(round(warmup_s / DT))
    result = run.h.daemon.request_mode(Mode.COMPENSATED)
    assert result.ok, result.message
    return run.t


async def test_tool_holds_still_in_the_world(channel_prefix: str) -> None:
    async with Harness(load_test_config(), channel_prefix) as h:
        run = Run(h, vehicle_6dof)
        t_engage = await engage(run)
        la = h.daemon.controller.predictor.lookahead_s
        await run.step(round(30.0 / DT))
        # Reference: the tool's world pose commanded at engagement (zero offset).
        first = next(s for s in run.samples if s[0] > t_engage)
        ref = run.world_tool(first[0], first[1], la)
        settled = [s for s in run.samples if s[0] > t_engage + 5.0]
        err = np.array([run.world_tool(t, q, la) - ref for t, q in settled])
        rms = np.sqrt((err**2).mean(axis=0))
        moved = np.array([run.world_tool(t, np.array(Q0), la) - ref for t, _ in settled])
        print(
            "world-frame deviation RMS cm: compensated",
            rms * 100,
            "uncompensated",
            np.sqrt((moved**2).mean(axis=0)) * 100,
        )
        # Stated tolerance: 1 cm RMS and 3 cm max per axis (the vehicle moves the
        # uncompensated tool by up to ~9 cm here), with prediction ~1 s ahead.
        assert (rms < 0.01).all(), rms
        assert (np.abs(err).max(axis=0) < 0.03).all(), np.abs(err).max(axis=0)
        assert (np.sqrt((moved**2).mean(axis=0)) > 2 * rms).any()
        assert_within_limits(h, run.samples)
        assert h.daemon.mode == Mode.COMPENSATED


async def test_output_steps_respect_every_limit(channel_prefix: str) -> None:
    """The ruckig stage's own outputs (unquantised): position, velocity, acceleration, jerk."""
    async with Harness(load_test_config(), channel_prefix) as h:
        run = Run(h, vehicle_6dof)
        await engage(run)
        ctl = h.daemon.controller
        steps = []
        output_tick = ctl.output_tick

        def recording_tick(now: float) -> TrajectoryStep:
            step = output_tick(now)
            steps.append(step)
            return step

        ctl.output_tick = recording_tick  # type: ignore[method-assign]
        await run.step(1500)
        assert len(steps) >= 1490
        lims = h.daemon.limits
        q = np.array([s.q for s in steps])
        v = np.array([s.v for s in steps])
        a = np.array([s.a for s in steps])
        tol = 1 + 1e-6
        for i, lim in enumerate(lims):
            assert lim.min - 1e-9 <= q[:, i].min()
            assert q[:, i].max() <= lim.max + 1e-9
            assert np.abs(v[:, i]).max() <= lim.velocity * tol
            assert np.abs(a[:, i]).max() <= lim.acceleration * tol
            jerk = np.abs(np.diff(a[:, i])) / DT
            assert jerk.max() <= lim.jerk * tol + 1e-9


async def test_engage_is_bumpless(channel_prefix: str) -> None:
    async with Harness(load_test_config(), channel_prefix) as h:
        run = Run(h, vehicle_6dof)
        await run.step(300)
        before = run.samples[-1][1]
        assert h.daemon.request_mode(Mode.COMPENSATED).ok
        await run.step(5)
        after = [s[1] for s in run.samples[-5:]]
        # Zero initial offset: the first compensated commands start where bypass left.
        assert np.abs(after[0] - before).max() < 0.002
        assert_within_limits(h, run.samples)


async def test_leaving_compensation_returns_to_master_then_passes_through(
    channel_prefix: str,
) -> None:
    async with Harness(load_test_config(), channel_prefix) as h:
        run = Run(h, vehicle_6dof)
        await engage(run)
        await run.step(800)  # the vehicle has moved: the command is away from the master
        away = np.abs(run.samples[-1][1] - np.array(Q0)).max()
        assert away > 0.01
        assert h.daemon.request_mode(Mode.BYPASS).ok
        assert h.daemon.returning
        await run.step(1000)
        assert not h.daemon.returning, "never converged on the master"
        assert_within_limits(h, run.samples)
        # Passthrough again: a new master frame becomes a command at once.
        run.master = (0.05, 0.5, -0.7, 0.0, 0.7, 0.0)
        await run.step(1)
        assert run.samples[-1][1] == pytest.approx(run.master, abs=0.0002)


async def test_navigation_loss_fades_out_and_back(channel_prefix: str) -> None:
    cfg = load_test_config()
    async with Harness(cfg, channel_prefix) as h:
        run = Run(h, vehicle_6dof)
        await engage(run)
        await run.step(500)
        run.nav_on = False
        await run.step(round((cfg.can.nav.timeout_s + 0.2) / DT))
        ctl = h.daemon.controller
        assert run.beats[-1].faults & Status.NAV_STALE
        assert ctl.blend.target == 0.0
        await run.step(round((cfg.compensation.fade_s + 1.5) / DT))
        assert ctl.blend.value(h.clock.now()) == 0.0
        # Plain master tracking: the command has settled on the master.
        assert np.abs(run.samples[-1][1] - np.array(Q0)).max() < 0.002
        run.nav_on = True
        await run.step(100)
        assert ctl.blend.target == 1.0
        assert ctl.nav_ok
        await run.step(round((cfg.compensation.fade_s + 0.5) / DT))
        assert ctl.blend.value(h.clock.now()) == 1.0
        assert h.daemon.mode == Mode.COMPENSATED
        assert_within_limits(h, run.samples)


async def test_hold_without_navigation_stops_in_joint_space(channel_prefix: str) -> None:
    async with Harness(load_test_config(), channel_prefix) as h:
        run = Run(h, vehicle_6dof)
        run.nav_on = False
        run.master = (0.1, 0.5, -0.7, 0.0, 0.7, 0.0)
        await run.step(100)
        assert h.daemon.request_mode(Mode.HOLD).ok
        run.master = (0.3, 0.6, -0.5, 0.2, 0.5, 0.1)  # the operator moves: ignored
        await run.step(300)
        last = [s[1] for s in run.samples[-50:]]
        assert np.abs(last[-1] - last[0]).max() < 1e-9
        assert last[-1] == pytest.approx([0.1, 0.5, -0.7, 0.0, 0.7, 0.0], abs=0.0003)


async def test_refusals_name_the_reason(channel_prefix: str) -> None:
    async with Harness(load_test_config(), channel_prefix) as h:
        run = Run(h, vehicle_6dof)
        run.nav_on = False
        await run.step(50)
        r = h.daemon.request_mode(Mode.COMPENSATED)
        assert not r.ok
        assert r.message == "navigation is stale"
        run.nav_on = True
        await run.step(15)  # one fix: navigation is fresh, the predictor is not ready
        r = h.daemon.request_mode(Mode.COMPENSATED)
        assert not r.ok
        assert r.message == "predictor not ready (too few navigation fixes)"
        h.daemon.latch_fault("test")
        r = h.daemon.request_mode(Mode.BYPASS)
        assert not r.ok
        assert r.message == "a fault is latched: reset it first"
        assert h.daemon.reset_fault().ok
        assert h.daemon.mode == Mode.HOLD


async def test_master_switch_engages_and_releases(channel_prefix: str) -> None:
    cfg = load_test_config()
    cfg = dataclasses.replace(cfg, operator=dataclasses.replace(cfg.operator, comp_switch=True))
    async with Harness(cfg, channel_prefix) as h:
        run = Run(h, vehicle_6dof)
        await run.step(1000)
        run.comp = True  # CompRequest on
        await run.step(1)
        assert h.daemon.mode == Mode.COMPENSATED
        run.comp = False
        await run.step(1)
        assert h.daemon.snapshot()["mode"] == "bypass"


async def test_master_switch_ignored_unless_configured(channel_prefix: str) -> None:
    async with Harness(load_test_config(), channel_prefix) as h:
        run = Run(h, vehicle_6dof)
        await run.step(1000)
        run.comp = True
        await run.step(1)
        assert h.daemon.mode == Mode.BYPASS


async def test_master_motion_and_compensation_add(channel_prefix: str) -> None:
    """The operator keeps moving the master while compensated: the tool follows the
    master's pose held in the world (not in the vehicle), without lagging it."""
    async with Harness(load_test_config(), channel_prefix) as h:
        run = Run(h, vehicle_6dof)
        t_engage = await engage(run)
        la = h.daemon.controller.predictor.lookahead_s
        errs = []
        for k in range(2000):
            t = run.t
            # A slow sweep of azimuth and elbow by the operator.
            run.master = (
                0.06 * math.sin(0.5 * (t - t_engage)),
                0.5,
                -0.7 + 0.04 * math.sin(0.4 * (t - t_engage)),
                0.0,
                0.7,
                0.0,
            )
            await run.step()
            if k > 500:
                tc, qc = run.samples[-1]
                # Where the master's pose is meant to be in the world: latched frame.
                d = h.daemon
                m = d.cfg.arm.mount
                vMa = pose6_to_se3((*m.xyz, *m.rpy))
                latched = d.controller.compensator.latched
                assert latched is not None
                want = np.asarray((latched * vMa * d.kin.fk(np.array(run.master))).translation)
                errs.append(run.world_tool(tc, qc, la) - want)
        e = np.array(errs)
        rms = np.sqrt((e**2).mean(axis=0))
        print("master+vehicle: world deviation from the master's world pose, RMS cm", rms * 100)
        # 5 mm: without the master feed-forward the output lags the sweep (~7 mm here).
        assert (rms < 0.005).all(), rms


async def test_arm_fault_latches_a_fault_and_needs_a_reset(channel_prefix: str) -> None:
    async with Harness(load_test_config(), channel_prefix) as h:
        run = Run(h, vehicle_6dof)
        await engage(run)
        await run.step(100)
        h.peer.send("arm", "feedback_aux", [0.02, 4.0])  # the arm's controller: fault bit 2
        await run.step(1)
        assert h.daemon.mode == Mode.FAULT
        assert h.daemon.fault_reason == "arm reports fault bits 0x4"
        await run.step(300)  # a planned stop, then the position is held
        last = [s[1] for s in run.samples[-50:]]
        assert np.abs(last[-1] - last[0]).max() < 1e-9
        assert run.beats[-1].faults & Status.FAULT_LATCHED
        assert run.beats[-1].faults & Status.ARM_FAULT
        refused = h.daemon.reset_fault()
        assert not refused.ok
        assert refused.message == "the arm still reports fault bits 0x4"
        h.peer.send("arm", "feedback_aux", [0.02, 0.0])
        await run.step(1)
        assert h.daemon.reset_fault().ok
        assert h.daemon.snapshot()["mode"] == "hold"


async def test_tunables_are_validated_and_reach_the_controller(channel_prefix: str) -> None:
    async with Harness(load_test_config(), channel_prefix) as h:
        params = h.daemon.params()
        assert params.set("proportional_gain", 3.5) == 3.5
        assert h.daemon.controller.params.proportional_gain == 3.5
        with pytest.raises(ValueError, match=r"proportional_gain: got 50, expected a number in"):
            params.set("proportional_gain", 50)
        assert h.daemon.controller.params.proportional_gain == 3.5  # nothing changed
        params.set("mu", 0.8)
        assert h.daemon.controller.predictor_cfg.paper.mu == 0.8
        with pytest.raises(ValueError, match="no such parameter"):
            params.set("gain", 1.0)
        run = Run(h, vehicle_6dof)
        await engage(run)
        with pytest.raises(ValueError, match="cannot change while compensating"):
            params.set("predictor", "paper")
        assert params.get("predictor") == "kalman"
