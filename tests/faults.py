"""Fault scenarios on the in-process daemon, each measured on the wire.

Shared by ``tests/test_safety.py`` (which asserts the targets) and
``tools/fault_figures.py`` (which prints the figures). A :class:`Rig` drives
the daemon of a :class:`~tests.harness.Harness` one command tick at a time: a
moving replica master at 100 Hz, navigation at 5 Hz, and a fault injected
between two ticks; it decodes every command frame the daemon sends and
records, per tick, the command vector the arm would hold and the daemon's
status bits.

Figures, per fault (ticks are command ticks, 10 ms with the shipped config):

* ``detect_ticks``: fault onset (the last good frame, the release, the link
  going down) to the first tick whose status shows it;
* ``safe_ticks``: detection to the first tick the daemon commands the safe
  state (planned stop, then hold), and ``rest_ticks`` to the command at rest;
* ``recovery_step``: the largest command change from one tick to the next
  after the fault ends, per joint in units of one tick of its velocity limit
  (``1.0`` = ``v_max·dt``; the wire's 0.0002 rad quantum adds up to 0.12);
* ``max_step``: the same over the whole run.
"""

from __future__ import annotations

import errno
import itertools
import math
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import can
import numpy as np

from orion_daemon.core.modes import Mode, Status
from orion_daemon.core.records import CommandAux, CommandHalf, InputsRecord
from tests.harness import Harness, load_test_config

Q_STEP = 0.0002  # joint resolution on the wire
Q0 = (0.0, 0.6, -0.8, 0.0, 0.9, 0.0)


def master_motion(t: float) -> tuple[float, ...]:
    """A replica master moving every joint at up to ~70 % of its velocity limit."""
    w = 1.0
    amp = (0.1, 0.1, 0.09, 0.15, 0.15, 0.1)
    return tuple(q + a * math.sin(w * t + i) for i, (q, a) in enumerate(zip(Q0, amp, strict=True)))


def vehicle_motion(t: float) -> tuple[float, ...]:
    return (
        0.05 * math.sin(0.8 * t),
        0.03 * math.cos(0.8 * t) - 0.03,
        0.02 * math.sin(0.5 * t),
        math.radians(1.0) * math.sin(0.3 * t),
        math.radians(0.5) * math.sin(0.25 * t),
        math.radians(1.5) * math.sin(0.2 * t),
    )


class LinkFault:
    """Fault injection on one of the daemon's (virtual) buses: the link goes down.

    While down, a send fails as SocketCAN's does (``CanOperationError``,
    errno ENETDOWN), the first receive raises the same error once, and frames
    sent by the peer are lost.
    """

    def __init__(self, bus: can.BusABC) -> None:
        self.bus = bus
        self.down = False
        self._rx_error_pending = False
        self._send = bus.send
        self._recv = bus.recv
        bus.send = self.send  # type: ignore[method-assign]
        bus.recv = self.recv  # type: ignore[method-assign]

    def set_down(self, down: bool) -> None:
        self.down = down
        self._rx_error_pending = down

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        if self.down:
            raise can.CanOperationError("Failed to transmit: Network is down", errno.ENETDOWN)
        self._send(msg, timeout)

    def recv(self, timeout: float | None = None) -> can.Message | None:
        if not self.down:
            return self._recv(timeout)
        while self._recv(0) is not None:  # lost on the dead link
            pass
        if self._rx_error_pending:
            self._rx_error_pending = False
            raise can.CanOperationError("Failed to receive: Network is down", errno.ENETDOWN)
        return None


@dataclass
class Tick:
    t: float
    q: tuple[float, ...] | None  # the command the arm holds after this tick
    bits: int
    mode: Mode
    holding: bool
    sets: list[tuple[int, tuple[str, ...]]]  # (counter, roles) of the frames of this tick
    cq: tuple[float, ...] | None  # the daemon's own (unquantised) command
    n_out: int  # command sets sent so far


@dataclass
class Figures:
    fault: str
    detect_ticks: int | None
    safe_ticks: int | None
    rest_ticks: int | None
    recovery_step: float
    max_step: float
    timeout_ticks: int
    notes: dict[str, Any] = field(default_factory=dict)

    def as_dict(self) -> dict[str, Any]:
        return {
            "fault": self.fault,
            "detect_ticks": self.detect_ticks,
            "timeout_ticks": self.timeout_ticks,
            "safe_ticks": self.safe_ticks,
            "rest_ticks": self.rest_ticks,
            "recovery_step_vdt": round(self.recovery_step, 3),
            "max_step_vdt": round(self.max_step, 3),
            **self.notes,
        }


class Rig:
    """Drives one Harness tick by tick; see the module docstring."""

    def __init__(self, h: Harness) -> None:
        self.h = h
        self.dt = 1.0 / h.cfg.tasks.command_hz
        self.k = 0
        self.master: Callable[[float], tuple[float, ...]] = master_motion
        self.send_roles = {"master_a", "master_b", "master_aux"}
        self.replay = False  # resend the last frames bit-identical (a stuck master)
        self.deadman = True
        self.nav_on = True
        self.ticks: list[Tick] = []
        self._cmd: list[float | None] = [None] * 6
        vmax = np.array([j.velocity for j in h.daemon.limits])
        self.vdt = vmax * self.dt
        self.frames: dict[str, tuple[int, bytes]] = {}
        # Every command set the daemon got onto the bus: (counter, its command q
        # unquantised, as the daemon held it after the set's last frame).
        self.out: list[tuple[int, tuple[float, ...]]] = []
        #: The latest DAEMON_INPUTS the daemon sent (which input frames it reports missing).
        self.inputs: InputsRecord | None = None
        edge = h.daemon.edge
        send = edge.send
        command_ids = {
            h.daemon.codec.frame_id(r) for r in ("command_a", "command_b", "command_aux")
        }

        def observed(bus: str, frame_id: int, data: bytes) -> bool:
            ok = send(bus, frame_id, data)
            q = h.daemon.command_q
            if ok and frame_id in command_ids and q is not None:
                counter = data[6] & 0x0F  # Counter: byte 6, low nibble
                if self.out and self.out[-1][0] == counter:
                    self.out[-1] = (counter, tuple(q))
                else:
                    self.out.append((counter, tuple(q)))
            return ok

        edge.send = observed  # type: ignore[method-assign]

    @property
    def t(self) -> float:
        return self.k * self.dt

    def _send(self, role: str, values: list[float] | tuple[float, ...]) -> None:
        peer = self.h.peer
        if self.replay:
            fid, data = self.frames[role]
            peer.send_raw("arm", fid, data)
            return
        counter = peer.counters.get(role, 0)
        peer.counters[role] = (counter + 1) % 16
        fid, data = self.h.daemon.codec.encode(role, values, counter)
        self.frames[role] = (fid, data)
        peer.send_raw("arm", fid, data)

    async def step(self, n: int = 1) -> None:
        d = self.h.daemon
        for _ in range(n):
            t = self.t
            q = self.master(t)
            if "master_a" in self.send_roles:
                self._send("master_a", q[0:3])
            if "master_b" in self.send_roles:
                self._send("master_b", q[3:6])
            if "master_aux" in self.send_roles:
                self._send("master_aux", [0.02, 0.0, 1.0 if self.deadman else 0.0])
            if self.nav_on and self.k % 20 == 0:
                p = vehicle_motion(t)
                self.h.peer.send("nav", "nav_pos_xy", p[0:2])
                self.h.peer.send("nav", "nav_pos_z", p[2:3])
                self.h.peer.send("nav", "nav_attitude", [p[3], p[4], p[5] % (2 * math.pi)])
            await self.h.advance(self.dt)
            self.k += 1
            sets: list[tuple[int, tuple[str, ...]]] = []
            for rec in self.h.peer.decode_all("arm"):
                if isinstance(rec, CommandHalf):
                    self._cmd[rec.first_joint : rec.first_joint + 3] = rec.q
                    role = "command_a" if rec.first_joint == 0 else "command_b"
                    sets.append((rec.counter, (role,)))
                elif isinstance(rec, CommandAux):
                    sets.append((rec.counter, ("command_aux",)))
                elif isinstance(rec, InputsRecord):
                    self.inputs = rec
            now = self.h.clock.now()
            full = None if None in self._cmd else tuple(float(x) for x in self._cmd)  # type: ignore[arg-type]
            cq = None if d.command_q is None else tuple(d.command_q)
            self.ticks.append(
                Tick(
                    now,
                    full,
                    int(d.status_bits(now)),
                    d.mode,
                    d.bypass_hold,
                    sets,
                    cq,
                    len(self.out),
                )
            )

    # ------------------------------------------------------------------ figures
    def steps(self, start: int = 0, wire: bool = False) -> list[float]:
        """Per command set from rig tick ``start``: the largest joint change from the
        previous set, in ticks of velocity limit (1.0 = v_max·dt).

        Of the daemon's own command by default; ``wire``: per rig tick, of what the
        frames carry (quantised to 0.0002 rad; a rig tick may hold 0 or 2 sets)."""
        if wire:
            out = []
            for a, b in zip(self.ticks[start:], self.ticks[start + 1 :], strict=False):
                if a.q is None or b.q is None:
                    out.append(0.0)
                    continue
                out.append(float(np.max(np.abs(np.subtract(b.q, a.q)) / self.vdt)))
            return out
        first = max(self.ticks[start].n_out - 1, 0) if start < len(self.ticks) else 0
        qs = [q for _, q in self.out[first:]]
        return [
            float(np.max(np.abs(np.subtract(b, a)) / self.vdt)) for a, b in itertools.pairwise(qs)
        ]

    def joined_error(self) -> float | None:
        """Largest joint error of the last command against the master's last frame."""
        d = self.h.daemon
        m = d.master_vector()
        if m is None or d.command_q is None or d.mode != Mode.BYPASS:
            return None
        return round(float(np.max(np.abs(np.subtract(d.command_q, m)))), 5)

    def max_dv(self, start: int = 0) -> float:
        """Largest per-tick velocity change of the daemon's command from ``start``,
        per joint in units of one tick of its acceleration limit (a_max·dt)."""
        amax = np.array([j.acceleration for j in self.h.daemon.limits])
        qs = [q for _, q in self.out[max(self.ticks[start].n_out - 2, 0) :]]
        worst = 0.0
        for a, b, c in zip(qs, qs[1:], qs[2:], strict=False):
            if a is None or b is None or c is None:
                continue
            dv = (np.subtract(c, b) - np.subtract(b, a)) / self.dt
            worst = max(worst, float(np.max(np.abs(dv) / (amax * self.dt))))
        return worst

    def first(self, start: int, pred: Callable[[Tick], bool]) -> int | None:
        for i in range(start, len(self.ticks)):
            if pred(self.ticks[i]):
                return i
        return None

    def rest_from(self, start: int) -> int | None:
        """First tick from ``start`` after which the command stays put for 10 ticks."""
        for i in range(start, len(self.ticks) - 10):
            window = [tk.q for tk in self.ticks[i : i + 11]]
            if all(w is not None and w == window[0] for w in window):
                return i
        return None

    def figures(
        self,
        fault: str,
        onset: int,
        detected: Callable[[Tick], bool],
        safe: Callable[[Tick], bool],
        recovery: int | None,
        timeout_s: float,
        **notes: Any,
    ) -> Figures:
        det = self.first(onset, detected)
        sf = None if det is None else self.first(det, safe)
        rest = None if det is None else self.rest_from(det)
        rec_steps = self.steps(recovery) if recovery is not None else [0.0]
        return Figures(
            fault=fault,
            detect_ticks=None if det is None else det - onset,
            safe_ticks=None if sf is None or det is None else sf - det,
            rest_ticks=None if rest is None or det is None else rest - det,
            recovery_step=max(rec_steps, default=0.0),
            max_step=max(self.steps(0), default=0.0),
            timeout_ticks=round(timeout_s / self.dt),
            notes={
                "recovery_step_wire_vdt": round(
                    max(self.steps(recovery, wire=True) if recovery is not None else [0.0]), 3
                ),
                "passthrough_at_end": self.h.daemon.mode == Mode.BYPASS
                and not (self.h.daemon.bypass_hold or self.h.daemon.returning),
                "joined_error_rad": self.joined_error(),
                **notes,
            },
        )


async def start_bypass(h: Harness) -> Rig:
    rig = Rig(h)
    await rig.step(100)  # 1 s of passthrough of a moving master
    assert not h.daemon.bypass_hold
    assert not h.daemon.returning
    return rig


async def start_compensated(h: Harness) -> Rig:
    rig = Rig(h)
    await rig.step(1000)  # navigation warm-up (predictor ready)
    result = h.daemon.request_mode(Mode.COMPENSATED)
    assert result.ok, result.message
    await rig.step(200)
    return rig


def _stale(bit: Status) -> Callable[[Tick], bool]:
    return lambda tk: bool(tk.bits & bit)


def _holding(tk: Tick) -> bool:
    return tk.holding


# ---------------------------------------------------------------------- scenarios
async def stuck_master(prefix: str) -> tuple[Figures, Rig]:
    """MASTER_ARM_A/B/AUX replayed bit-identical for 2 s, then the live master again."""
    cfg = load_test_config()
    async with Harness(cfg, prefix) as h:
        rig = await start_bypass(h)
        onset = len(rig.ticks) - 1  # the last fresh cycle was this tick's
        rig.replay = True
        await rig.step(200)
        rig.replay = False
        recovery = len(rig.ticks) - 1
        await rig.step(300)
        fig = rig.figures(
            "stuck_master",
            onset,
            _stale(Status.MASTER_STALE),
            _holding,
            recovery,
            cfg.can.master.timeout_s,
            rejected_repeats=h.daemon.edge.stats.rejected["counter_repeat"],
        )
        return fig, rig


async def missing_frame(prefix: str, role: str = "master_a") -> tuple[Figures, Rig]:
    """One frame ID of the master stream (default MASTER_ARM_A) missing for 2 s."""
    cfg = load_test_config()
    async with Harness(cfg, prefix) as h:
        rig = await start_bypass(h)
        onset = len(rig.ticks) - 1
        rig.send_roles.discard(role)
        name = h.daemon.codec.specs[role].name
        await rig.step(200)
        missing = [
            f["frame"]
            for f in h.daemon.snapshot()["stale_frames"]
            if f["frame"].startswith("MASTER")
        ]
        on_bus = [] if rig.inputs is None else list(rig.inputs.missing)
        rig.send_roles.add(role)
        recovery = len(rig.ticks) - 1
        await rig.step(300)
        return rig.figures(
            f"missing_{name}",
            onset,
            _stale(Status.MASTER_STALE),
            _holding,
            recovery,
            cfg.can.master.timeout_s,
            reported_missing=missing,
            missing_on_bus=on_bus,
        ), rig


async def deadman_bypass(prefix: str) -> tuple[Figures, Rig]:
    """Deadman released for 3 s while the master moves (bypass), then pressed again."""
    cfg = load_test_config()
    async with Harness(cfg, prefix) as h:
        rig = await start_bypass(h)
        rig.deadman = False
        onset = len(rig.ticks)  # released in the next tick's MASTER_AUX
        await rig.step(300)
        rig.deadman = True
        recovery = len(rig.ticks) - 1
        await rig.step(400)
        return rig.figures(
            "deadman_bypass",
            onset,
            _stale(Status.DEADMAN_RELEASED),
            _holding,
            recovery,
            cfg.can.master.timeout_s,
            mode_after=h.daemon.mode.name.lower(),
        ), rig


async def deadman_compensated(prefix: str) -> tuple[Figures, Rig]:
    """Deadman released for 3 s while compensating, then pressed again."""
    cfg = load_test_config()
    async with Harness(cfg, prefix) as h:
        rig = await start_compensated(h)
        rig.deadman = False
        onset = len(rig.ticks)
        await rig.step(300)
        rig.deadman = True
        recovery = len(rig.ticks) - 1
        await rig.step(400)
        return rig.figures(
            "deadman_compensated",
            onset,
            _stale(Status.DEADMAN_RELEASED),
            _holding,
            recovery,
            cfg.can.master.timeout_s,
            mode_after=h.daemon.mode.name.lower(),
        ), rig


async def link_down(prefix: str, compensated: bool) -> tuple[Figures, Rig, list[str]]:
    """The arm bus's link down for 2.4 s (sends fail with ENETDOWN), then up again."""
    cfg = load_test_config()
    async with Harness(cfg, prefix) as h:
        rig = await (start_compensated(h) if compensated else start_bypass(h))
        fault = LinkFault(h.daemon.edge._buses["arm"])
        fault.set_down(True)
        onset = len(rig.ticks)
        await rig.step(240)
        fault.set_down(False)
        recovery = len(rig.ticks) - 1
        await rig.step(400)
        cleared = rig.first(recovery, lambda tk: not tk.bits & (Status.BUS_ERROR | Status.TX_ERROR))
        fig = rig.figures(
            "link_down_" + ("compensated" if compensated else "bypass"),
            onset,
            _stale(Status.BUS_ERROR),
            lambda tk: tk.holding or bool(tk.bits & Status.TX_ERROR),
            recovery,
            cfg.can.master.timeout_s,
            clear_ticks=None if cleared is None else cleared - recovery,
            bus_errors=h.daemon.edge.stats.bus_errors,
        )
        faults = list(h.daemon.edge.bus_faults) + list(h.daemon.edge.tx_faults)
        return fig, rig, faults


async def stop_request(prefix: str) -> tuple[Figures, Rig, bool]:
    """A stop request (what SIGTERM/SIGINT do) while compensating at speed."""
    cfg = load_test_config()
    h = Harness(cfg, prefix)
    await h.__aenter__()
    try:
        rig = await start_compensated(h)
        onset = len(rig.ticks)
        h.stop.set()
        t_stop = h.clock.now()
        while h._task is not None and not h._task.done() and h.clock.now() - t_stop < 3.0:
            await rig.step(1)
        ended = h._task is not None and h._task.done()
        exit_s = h.clock.now() - t_stop
        await rig.step(20)  # the daemon is gone: the arm holds the last command
        await h.shutdown()
        fig = rig.figures(
            "stop_request_compensated",
            onset,
            lambda tk: True,
            lambda tk: True,
            None,
            cfg.can.master.timeout_s,
            exit_s=round(exit_s, 3),
            max_dv_adt=round(rig.max_dv(onset - 1), 3),
        )
        return fig, rig, ended
    finally:
        await h.__aexit__()
