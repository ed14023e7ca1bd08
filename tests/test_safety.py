"""Input faults and bus faults: detected per frame, every degraded path a planned motion.

Each scenario runs the real daemon in-process (virtual bus, virtual clock)
through :mod:`tests.faults`, which measures on the wire what the arm gets.
Targets (docs/can-frames.md): detection within the stream's timeout (plus
the tick that notices it), safe state within 2 output ticks of detection,
no command step at recovery beyond one tick of velocity limit (plus the
wire's 0.0002 rad quantum).
"""

from __future__ import annotations

import dataclasses

import pytest
from structlog.testing import capture_logs

from orion_daemon.core.modes import Mode, Status
from orion_daemon.core.records import StatusRecord
from tests import faults
from tests.harness import Harness, load_test_config

# One quantum of the wire on the smallest v_max·dt (0.15 rad/s · 10 ms): 0.0002 / 0.0015.
QUANTUM_VDT = 0.0002 / 0.0015


def assert_targets(fig: faults.Figures) -> None:
    assert fig.detect_ticks is not None, f"{fig.fault}: never detected"
    assert fig.detect_ticks <= fig.timeout_ticks + 1, fig.as_dict()
    assert fig.safe_ticks is not None, fig.as_dict()
    assert fig.safe_ticks <= 2, fig.as_dict()
    assert fig.recovery_step <= 1.0 + QUANTUM_VDT, fig.as_dict()


async def test_stuck_master_is_stale_within_its_timeout_and_rejoins_without_a_step(
    channel_prefix: str,
) -> None:
    fig, rig = await faults.stuck_master(channel_prefix)
    assert_targets(fig)
    # Every one of the 600 repeats was rejected (none refreshed the stream).
    assert fig.notes["rejected_repeats"] == 600
    # While stuck, the arm holds: the command does not follow anything.
    assert fig.detect_ticks is not None
    held = [tk.q for tk in rig.ticks[110 + fig.detect_ticks : 300]]
    assert all(q == held[0] for q in held)
    # And at the end the command is on the master again (passed through, or joined
    # and following it within a few mrad until a hand-over keeps within one tick).
    assert fig.notes["joined_error_rad"] is not None
    assert fig.notes["joined_error_rad"] < 0.005


async def test_one_missing_frame_id_is_reported_by_name_within_its_timeout(
    channel_prefix: str,
) -> None:
    fig, _rig = await faults.missing_frame(channel_prefix, "master_a")
    assert_targets(fig)
    assert fig.notes["reported_missing"] == ["MASTER_ARM_A"]
    # DAEMON_INPUTS names it on the bus too (this rig sends no feedback: missing too).
    on_bus = fig.notes["missing_on_bus"]
    assert [r for r in on_bus if r.startswith("master")] == ["master_a"], on_bus
    assert {"feedback_a", "feedback_b", "feedback_aux"} <= set(on_bus), on_bus
    # No command for the frozen half while it was missing: ARM_CMD_A held, like B.
    for role in ("master_b", "master_aux"):
        fig_b, _ = await faults.missing_frame(channel_prefix + role, role)
        assert_targets(fig_b)


async def test_missing_nav_frame_makes_navigation_stale_and_is_named(channel_prefix: str) -> None:
    async with Harness(load_test_config(), channel_prefix) as h:
        rig = faults.Rig(h)
        await rig.step(300)
        assert not h.daemon.stale("nav")
        sent = h.peer.send

        def no_attitude(bus: str, role: str, values: object, counter: int | None = None) -> None:
            if role != "nav_attitude":
                sent(bus, role, values, counter)  # type: ignore[arg-type]

        h.peer.send = no_attitude  # type: ignore[method-assign]
        await rig.step(round(h.cfg.can.nav.timeout_s / rig.dt) + 2)
        assert h.daemon.stale("nav")
        stale = [f["frame"] for f in h.daemon.snapshot()["stale_frames"]]
        assert "NAV_ATTITUDE" in stale
        assert "NAV_POS_XY" not in stale
        # NAV_VELOCITY is optional in the shipped config: reported, never required.
        assert "NAV_VELOCITY" in stale
        assert "navigation is stale" in h.daemon.request_mode(Mode.COMPENSATED).message


async def test_counters_pair_on_every_tick(channel_prefix: str) -> None:
    async with Harness(load_test_config(), channel_prefix) as h:
        rig = await faults.start_compensated(h)
        comp = [tk for tk in rig.ticks if tk.mode == Mode.COMPENSATED]
        assert len(comp) >= 190
        previous = None
        for tk in comp:
            counters = {c for c, _ in tk.sets}
            roles = sorted(r for _, rs in tk.sets for r in rs)
            # One set per tick: A, B and AUX, one counter, no extra AUX on MASTER_AUX.
            assert roles == ["command_a", "command_aux", "command_b"], roles
            assert len(counters) == 1
            (counter,) = counters
            if previous is not None:
                assert counter == (previous + 1) % 16
            previous = counter


async def test_bypass_sets_survive_a_lost_master_frame(channel_prefix: str) -> None:
    async with Harness(load_test_config(), channel_prefix) as h:
        rig = await faults.start_bypass(h)
        rig.send_roles.discard("master_a")  # one cycle without MASTER_ARM_A
        await rig.step(1)
        rig.send_roles.add("master_a")
        await rig.step(50)
        sets = [tk.sets for tk in rig.ticks[-50:]]
        for s in sets:
            counters = {c for c, _ in s}
            assert len(counters) == 1, s  # every later cycle is one complete set again
            assert sorted(r for _, rs in s for r in rs) == [
                "command_a",
                "command_aux",
                "command_b",
            ]


async def test_deadman_release_stops_and_holds_in_bypass_then_joins_the_master(
    channel_prefix: str,
) -> None:
    fig, rig = await faults.deadman_bypass(channel_prefix)
    assert_targets(fig)
    assert fig.rest_ticks is not None
    assert fig.rest_ticks < 100
    # Held at rest for the rest of the 3 s while the master went on moving.
    assert fig.detect_ticks is not None
    hold = [tk.q for tk in rig.ticks[100 + fig.detect_ticks + fig.rest_ticks : 400]]
    assert len(hold) > 150
    assert all(q == hold[0] for q in hold)
    assert fig.notes["joined_error_rad"] is not None
    assert fig.notes["joined_error_rad"] < 0.005
    assert fig.max_step <= 1.0 + QUANTUM_VDT


async def test_deadman_release_ends_compensation_and_it_comes_back_only_on_request(
    channel_prefix: str,
) -> None:
    fig, _rig = await faults.deadman_compensated(channel_prefix)
    assert_targets(fig)
    assert fig.notes["mode_after"] == "bypass"
    assert fig.max_step <= 1.0 + QUANTUM_VDT


async def test_deadman_not_wired_is_ignored_and_polarity_is_configurable(
    channel_prefix: str,
) -> None:
    cfg = load_test_config()
    for deadman, level, moves in (
        (dataclasses.replace(cfg.operator.deadman, wired=False), 0.0, True),
        (dataclasses.replace(cfg.operator.deadman, pressed_level=0), 0.0, True),
        (dataclasses.replace(cfg.operator.deadman, pressed_level=0), 1.0, False),
    ):
        operator = dataclasses.replace(cfg.operator, deadman=deadman)
        async with Harness(
            dataclasses.replace(cfg, operator=operator), f"{channel_prefix}{level}{moves}"
        ) as h:
            rig = faults.Rig(h)
            rig.deadman = level == 1.0
            await rig.step(100)
            assert (not h.daemon.bypass_hold) is moves


async def test_link_down_sets_and_clears_bus_error_logged_once(channel_prefix: str) -> None:
    with capture_logs() as logs:
        fig, _rig, left = await faults.link_down(channel_prefix, compensated=False)
    assert_targets(fig)
    assert left == [], "faults still set after the link came back"
    assert fig.notes["clear_ticks"] is not None
    assert fig.notes["clear_ticks"] <= 1
    events = [e["event"] for e in logs]
    for event in ("can_bus_fault", "can_tx_fault", "can_tx_recovered", "can_bus_recovered"):
        assert events.count(event) == 1, (event, events.count(event))
    fault = next(e for e in logs if e["event"] == "can_tx_fault")
    assert fault["errno"] == 100
    assert fault["errno_name"] == "ENETDOWN"


async def test_tx_outage_while_compensating_resumes_without_a_step(channel_prefix: str) -> None:
    fig, rig, left = await faults.link_down(channel_prefix, compensated=True)
    assert_targets(fig)
    assert left == []
    assert rig.h.daemon.mode == Mode.COMPENSATED


async def test_stop_request_while_compensating_is_a_planned_stop(channel_prefix: str) -> None:
    fig, _rig, ended = await faults.stop_request(channel_prefix)
    assert ended, "the daemon did not end within 3 s of the stop request"
    assert fig.notes["exit_s"] <= 2.0
    # No velocity step: the command decelerates within the acceleration limit.
    assert fig.notes["max_dv_adt"] <= 1.0 + 1e-6
    assert fig.max_step <= 1.0 + QUANTUM_VDT
    assert fig.rest_ticks is not None


async def test_bus_off_and_error_passive_are_states(channel_prefix: str) -> None:
    import can

    async with Harness(load_test_config(), channel_prefix) as h:
        await h.advance(0.1)
        bus = h.peer.buses["arm"]
        bus.send(can.Message(arbitration_id=0x040, is_error_frame=True, dlc=8))  # bus-off
        await h.advance(0.1)
        assert h.daemon.edge.bus_faults == {"arm": "bus_off"}
        assert Status.BUS_ERROR.name in h.daemon.snapshot()["faults"]
        bus.send(can.Message(arbitration_id=0x100, is_error_frame=True, dlc=8))  # restarted
        await h.advance(0.1)
        assert h.daemon.edge.bus_faults == {}
        passive = bytes([0, 0x20, 0, 0, 0, 0, 0, 0])
        bus.send(can.Message(arbitration_id=0x004, is_error_frame=True, data=passive))
        h.peer.send("arm", "master_a", [0.0, 0.5, -0.5])  # still receives: still passive
        await h.advance(0.1)
        assert h.daemon.edge.bus_faults == {"arm": "error_passive"}
        active = bytes([0, 0x40, 0, 0, 0, 0, 0, 0])
        bus.send(can.Message(arbitration_id=0x004, is_error_frame=True, data=active))
        await h.advance(0.3)
        assert h.daemon.edge.bus_faults == {}
        beats = [r for r in h.peer.decode_all("arm") if isinstance(r, StatusRecord)]
        assert not beats[-1].faults & Status.BUS_ERROR


@pytest.mark.parametrize("fault", ["stuck", "deadman"])
async def test_no_command_leaves_the_velocity_limit_in_any_fault(
    channel_prefix: str, fault: str
) -> None:
    fig, rig = await (
        faults.stuck_master(channel_prefix)
        if fault == "stuck"
        else faults.deadman_bypass(channel_prefix)
    )
    cmds = [tk.q for tk in rig.ticks if tk.q is not None]
    assert len(cmds) > 400
    assert fig.max_step <= 1.0 + QUANTUM_VDT
