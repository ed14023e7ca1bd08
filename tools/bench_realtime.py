#!/usr/bin/env python3
"""The real daemon on the real clock with realistic traffic: CPU, punctuality, start-up.

    python tools/bench_realtime.py [--duration S] [--hz 100,500] [--load idle,hog] [--json]

For each (``command_hz``, ``load``) the real ``orion-daemon`` (its own
``main()``, control socket, READY notification, MonotonicClock) runs as a
child process. This process is the feeder: master arm, arm feedback (each
100 Hz, three frames), navigation (5 Hz, four frames) at the configured
periods, with a 6-DOF vehicle drift so the IK target moves every cycle. Once
the daemon is READY and its predictor has fixes the feeder switches it to
compensated over the control socket, waits ``--settle`` seconds and measures
for ``--duration`` seconds.

Transport: each configured bus is a pair of connected UDP sockets on
127.0.0.1 (a four-line python-can interface registered in the daemon child
only, ``orionudp``). Like SocketCAN it has a descriptor, so the daemon takes
the same path as in service (``loop.add_reader`` on the asyncio loop, no
receive thread), and the command frames carry kernel receive timestamps
(``SO_TIMESTAMPNS``, taken when the daemon's ``send()`` hands the datagram
over): the command frame intervals are independent of the daemon's own
histograms and of when the feeder gets round to reading them. A feeder
*thread* on python-can's virtual bus would share the daemon's GIL and its
CPU accounting and force the Notifier's thread path; a separate process with
its own CPU figure (``feeder_cpu_pct``) perturbs less and is measured apart.

``load``: ``idle`` (nothing else started) or ``hog`` (one busy-looping
process per core at normal priority, started before the daemon). ``--sched``:
the daemon's scheduling, by default as the unit sets it (``SCHED_FIFO`` 10;
needs root; the feeder then runs SCHED_FIFO one level below the daemon, as
the bus's other nodes, which do not share this CPU), or ``other``.

Per run: ``cpu_pct`` (daemon process, user+system, % of one core, over the
window), ``rss_mb``, ``ready_s`` (spawn → READY=1 on the notify socket),
``interval_p50_ms``/``interval_p99_ms``/``interval_max_ms`` (command_a frame
spacing from its kernel timestamps), ``lateness_p99_ms`` and ``overruns``
(the daemon's command task over the window, from its status histograms; a
bucket's upper edge), ``duration_s``, ``gc_max_ms`` (longest GC pause since
the daemon started); besides, ``orionctl_status_ms`` (wall time of one
``orionctl status`` after the window), ``cpu_sys_pct``, ``compute_p99_ms``,
``feeder_cpu_pct``, ``steal_pct`` (the machine's CPU time stolen by the
hypervisor over the window, % of all CPUs' time), ``compute_max_ms_by_task``
(each task's longest tick since start), ``task_busy_pct`` (wall time inside each task's ticks, % of
the window) and frame counts. ``no_inputs``: the daemon's CPU share
with no inputs at all (bypass, timers only; ``--no-inputs S``). ``--json``
prints ``{"runs": [...], "no_inputs": {...}, ...}``.
A 10-minute run: ``--duration 600``.
"""

from __future__ import annotations

import argparse
import contextlib
import itertools
import json
import math
import os
import signal
import socket
import struct
import subprocess
import sys
import tempfile
import time
from collections.abc import Iterator, Mapping, Sequence
from pathlib import Path
from typing import Any

import yaml

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from tools.drift import BENCH_DRIFT

# One datagram per CAN frame: arbitration ID, DLC, 8 data bytes.
WIRE = struct.Struct("<IB8s")
INTERFACE = "orionudp"
SO_TIMESTAMPNS = getattr(socket, "SO_TIMESTAMPNS", 35)  # Linux asm-generic value
Q_MASTER = (0.0, 0.5, -0.7, 0.0, 0.7, 0.0)


# --------------------------------------------------------------- daemon child
def _register_interface() -> None:
    """Make ``orionudp`` a python-can interface in this (daemon) process only."""
    import can
    import can.interfaces
    import can.util

    class UdpPairBus(can.BusABC):
        """``channel`` = ``LOCALPORT:PEERPORT`` on 127.0.0.1; one frame per datagram."""

        def __init__(self, channel: str, **kwargs: Any) -> None:
            local, peer = (int(p) for p in str(channel).split(":"))
            self._sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            self._sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 20)
            self._sock.bind(("127.0.0.1", local))
            self._sock.connect(("127.0.0.1", peer))
            self._sock.setblocking(False)
            self.channel_info = f"udp 127.0.0.1:{local}->{peer}"
            super().__init__(channel=channel, **kwargs)

        def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
            if timeout != 0:
                import select

                if not select.select([self._sock], [], [], timeout)[0]:
                    return None, False
            try:
                data = self._sock.recv(64)
            except BlockingIOError:
                return None, False
            fid, dlc, payload = WIRE.unpack(data)
            msg = can.Message(
                timestamp=time.time(), arbitration_id=fid, data=payload[:dlc], is_extended_id=False
            )
            return msg, False

        def send(self, msg: can.Message, timeout: float | None = None) -> None:
            self._sock.send(WIRE.pack(msg.arbitration_id, msg.dlc, bytes(msg.data)))

        def fileno(self) -> int:
            return self._sock.fileno()

        def shutdown(self) -> None:
            self._sock.close()
            super().shutdown()

    mod = sys.modules[__name__]
    mod.UdpPairBus = UdpPairBus  # type: ignore[attr-defined]
    can.interfaces.BACKENDS[INTERFACE] = (__name__, "UdpPairBus")
    valid = frozenset({*can.interfaces.VALID_INTERFACES, INTERFACE})
    can.interfaces.VALID_INTERFACES = valid
    can.util.VALID_INTERFACES = valid  # type: ignore[attr-defined]


def daemon_child(argv: list[str]) -> int:
    sched = os.environ.pop("ORION_BENCH_SCHED", "other")
    if sched.startswith("fifo:"):
        # What the unit's CPUSchedulingPolicy=fifo makes systemd do before exec.
        try:
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(int(sched[5:])))
        except PermissionError:
            msg = "bench_realtime: SCHED_FIFO needs root or CAP_SYS_NICE (or --sched other)"
            print(msg, file=sys.stderr)
            return 2
    _register_interface()
    from orion_daemon.main import main as daemon_main

    return daemon_main(argv)


# --------------------------------------------------------------------- feeder
#: A 6-DOF drift: the IK target moves every compensation cycle.
vehicle = BENCH_DRIFT


def vehicle_velocity(t: float) -> tuple[float, float, float]:
    return (0.05 * math.cos(0.25 * t), -0.05 * math.sin(0.25 * t), 0.01 * math.cos(0.2 * t))


def free_port_pairs(n: int) -> list[tuple[int, int]]:
    """``n`` (daemon port, feeder port) pairs the kernel says are free now."""
    socks = []
    for _ in range(2 * n):
        s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        s.bind(("127.0.0.1", 0))
        socks.append(s)
    ports = [s.getsockname()[1] for s in socks]
    for s in socks:
        s.close()
    return [(ports[2 * i], ports[2 * i + 1]) for i in range(n)]


class Feeder:
    """Sends the daemon's inputs on schedule and timestamps its command frames."""

    def __init__(self, cfg: Any, ports: Mapping[str, tuple[int, int]]) -> None:
        from orion_daemon.can.codec import Codec

        self.codec = Codec.from_config(cfg)
        self.socks: dict[str, socket.socket] = {}
        for bus, (daemon_port, feeder_port) in ports.items():
            s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            s.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 21)
            s.setsockopt(socket.SOL_SOCKET, SO_TIMESTAMPNS, 1)
            s.bind(("127.0.0.1", feeder_port))
            s.connect(("127.0.0.1", daemon_port))
            s.setblocking(False)
            self.socks[bus] = s
        self.bus_of = {
            "master": cfg.can.master.bus,
            "feedback": cfg.can.feedback.bus,
            "nav": cfg.can.nav.bus,
        }
        self.cmd_bus = cfg.can.command.bus
        self.cmd_id = self.codec.frame_id("command_a")
        self.master_period = cfg.can.master.period_s
        self.nav_every = max(1, round(cfg.can.nav.period_s / cfg.can.master.period_s))
        self.counters: dict[str, int] = {}
        self.command_t: list[float] = []  # kernel timestamps of command_a frames
        self.recording = False
        self.frames_sent = 0

    def _send(self, stream: str, role: str, values: Sequence[float]) -> None:
        c = self.counters.get(role, 0)
        self.counters[role] = (c + 1) % 16
        fid, payload = self.codec.encode(role, list(values), c)
        with contextlib.suppress(BlockingIOError, ConnectionRefusedError):
            self.socks[self.bus_of[stream]].send(WIRE.pack(fid, len(payload), payload.ljust(8)))
            self.frames_sent += 1

    def tick(self, k: int, t: float) -> None:
        q = [qi + 0.02 * math.sin(0.5 * t + i) for i, qi in enumerate(Q_MASTER)]
        self._send("master", "master_a", q[0:3])
        self._send("master", "master_b", q[3:6])
        self._send("master", "master_aux", [0.05, 0.0, 1.0])
        self._send("feedback", "feedback_a", q[0:3])
        self._send("feedback", "feedback_b", q[3:6])
        self._send("feedback", "feedback_aux", [0.05, 0.0])
        if k % self.nav_every == 0:
            p = vehicle(t)
            self._send("nav", "nav_pos_xy", p[0:2])
            self._send("nav", "nav_pos_z", p[2:3])
            self._send("nav", "nav_attitude", p[3:6])
            self._send("nav", "nav_velocity", vehicle_velocity(t))
        self.drain()

    def drain(self) -> None:
        sock = self.socks[self.cmd_bus]
        while True:
            try:
                data, anc, _, _ = sock.recvmsg(64, 64)
            except (BlockingIOError, ConnectionRefusedError):
                return
            if not self.recording or WIRE.unpack(data)[0] != self.cmd_id:
                continue
            for level, kind, raw in anc:
                if level == socket.SOL_SOCKET and kind == SO_TIMESTAMPNS:
                    sec, nsec = struct.unpack("@ll", raw[:16])
                    self.command_t.append(sec + 1e-9 * nsec)

    def run_until(self, deadline: float, start: float) -> None:
        """Feed on absolute deadlines (time.sleep is clock_nanosleep) until ``deadline``."""
        k = round((time.monotonic() - start) / self.master_period) + 1
        while True:
            t_k = start + k * self.master_period
            if t_k >= deadline:
                break
            delay = t_k - time.monotonic()
            if delay > 0:
                time.sleep(delay)
            self.tick(k, t_k - start)
            k += 1

    def close(self) -> None:
        for s in self.socks.values():
            s.close()


# ------------------------------------------------------------------ measuring
def proc_cpu_s(pid: int) -> tuple[float, float]:
    """(user, system) CPU seconds of a process, all its threads."""
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    tck = os.sysconf("SC_CLK_TCK")
    return int(fields[11]) / tck, int(fields[12]) / tck


def machine_jiffies() -> tuple[int, int]:
    """(steal, total) jiffies of every CPU since boot, from /proc/stat: the time the
    hypervisor ran something else while a vCPU had work, which no priority here
    can win back."""
    fields = [int(x) for x in Path("/proc/stat").read_text().splitlines()[0].split()[1:]]
    steal = fields[7] if len(fields) > 7 else 0
    return steal, sum(fields[:8])


def proc_rss_mb(pid: int) -> float:
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) / 1024
    return float("nan")


def quantile(xs: Sequence[float], q: float) -> float:
    s = sorted(xs)
    return s[min(len(s) - 1, max(0, math.ceil(q * len(s)) - 1))] if s else float("nan")


def hist_delta_quantile(
    before: Sequence[Sequence[float]], after: Sequence[Sequence[float]], q: float
) -> float:
    """Quantile (bucket upper edge, µs) of the samples added between two histograms."""
    old = {float(edge): int(n) for edge, n in before}
    delta = [(float(edge), int(n) - old.get(float(edge), 0)) for edge, n in after]
    total = sum(max(0, n) for _, n in delta)
    if total == 0:
        return 0.0
    rank, acc = max(1, math.ceil(q * total)), 0
    for edge, n in sorted(delta):
        acc += max(0, n)
        if acc >= rank:
            return float(edge)
    return float(delta[-1][0])


def status(sock_path: Path) -> dict[str, Any]:
    from orion_daemon.cli.client import ControlClient

    with ControlClient(sock_path, timeout=5.0) as c:
        return c.request("status")


def request_compensated(sock_path: Path) -> str:
    from orion_daemon.cli.client import ControlClient, RequestFailed

    with ControlClient(sock_path, timeout=5.0) as c:
        try:
            return str(c.request("mode", mode="compensated").get("mode"))
        except RequestFailed as exc:
            return f"refused: {exc.reason}"


def _normal() -> None:
    """In a child: back to normal scheduling (the feeder may be SCHED_FIFO)."""
    os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))


@contextlib.contextmanager
def feeder_priority(sched: str) -> Iterator[None]:
    """With a SCHED_FIFO daemon the feeder runs SCHED_FIFO one level below it.

    The feeder stands for the other nodes on the bus, which do not share this
    machine's CPU: it must not be delayed by the load (a late master frame is
    an input timeout), and one level below the daemon it never preempts it.
    """
    if not sched.startswith("fifo:"):
        yield
        return
    prio = max(1, int(sched[5:]) - 1)
    os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(prio))
    try:
        yield
    finally:
        os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))


def _recv_or_empty(sock: socket.socket) -> str:
    try:
        return sock.recv(4096).decode()
    except TimeoutError:
        return ""


def time_orionctl(sock_path: Path) -> float:
    """Wall time of one ``orionctl status`` (a fresh interpreter, as an operator runs it)."""
    argv = [sys.executable, "-c", "import sys; from orion_daemon.cli.main import main; "
            "sys.exit(main())", "--socket", str(sock_path), "status"]  # fmt: skip
    t0 = time.monotonic()
    subprocess.run(argv, check=True, stdout=subprocess.DEVNULL, cwd=REPO, preexec_fn=_normal)
    return 1e3 * (time.monotonic() - t0)


@contextlib.contextmanager
def hogs(load: str) -> Iterator[list[subprocess.Popen[bytes]]]:
    procs: list[subprocess.Popen[bytes]] = []
    if load == "hog":
        for _ in range(os.cpu_count() or 1):
            procs.append(subprocess.Popen([sys.executable, "-c", "while True: pass"]))
    try:
        yield procs
    finally:
        for p in procs:
            p.kill()
        for p in procs:
            p.wait()


def write_config(base: Path, command_hz: float, out: Path) -> Path:
    """The shipped config with only ``tasks.command_hz`` changed (paths made absolute)."""
    doc = yaml.safe_load(base.read_text())
    doc["tasks"]["command_hz"] = command_hz
    doc["can"]["dbc"] = str((base.parent / doc["can"]["dbc"]).resolve())
    doc["arm"]["urdf"] = str((base.parent / doc["arm"]["urdf"]).resolve())
    out.write_text(yaml.safe_dump(doc, sort_keys=False))
    return out


def one_run(
    base_cfg: Path,
    command_hz: float,
    load: str,
    duration: float,
    settle: float,
    sched: str,
    *,
    feed: bool = True,
    profile: Path | None = None,
) -> dict[str, Any]:
    from orion_daemon.config.load import load_config

    with (
        tempfile.TemporaryDirectory(prefix="orion-rt-") as tmp_s,
        hogs(load),
        feeder_priority(sched),
    ):
        tmp = Path(tmp_s)
        cfg_path = write_config(base_cfg, command_hz, tmp / "orion7p.yaml")
        cfg = load_config(cfg_path)
        buses = list(cfg.can.buses)
        ports = dict(zip(buses, free_port_pairs(len(buses)), strict=True))
        feeder = Feeder(cfg, ports)
        notify = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
        notify.bind(str(tmp / "notify"))
        ctl = tmp / "control.sock"
        chan = ",".join(f"{b}={d}:{f}" for b, (d, f) in ports.items())
        argv = [
            sys.executable,
            str(Path(__file__).resolve()),
            "--daemon-child",
            "--config",
            str(cfg_path),
            "--interface",
            INTERFACE,
            "--channel-map",
            chan,
            "--socket",
            str(ctl),
            "--log-level",
            "warning",
        ]
        env = {
            **os.environ,
            "NOTIFY_SOCKET": str(tmp / "notify"),
            "PYTHONUNBUFFERED": "1",
            "ORION_BENCH_SCHED": sched,
        }
        t_spawn = time.monotonic()
        # The daemon's log goes to a file: a pipe nobody reads would stall it when full.
        log_file = (tmp / "daemon.log").open("wb")
        daemon = subprocess.Popen(argv, env=env, stderr=log_file, stdout=log_file)
        try:
            notify.settimeout(0.2)
            while "READY=1" not in _recv_or_empty(notify).split("\n"):
                if daemon.poll() is not None or time.monotonic() - t_spawn > 30.0:
                    raise RuntimeError(f"daemon not READY (exit code {daemon.returncode})")
            ready_s = time.monotonic() - t_spawn
            if not feed:
                # No inputs at all: what the daemon costs just keeping its timers.
                time.sleep(settle)
                cpu0, w0 = proc_cpu_s(daemon.pid), time.monotonic()
                time.sleep(duration)
                cpu1, w1 = proc_cpu_s(daemon.pid), time.monotonic()
                return {
                    "sched": sched,
                    "cpu_pct": round(100 * (sum(cpu1) - sum(cpu0)) / (w1 - w0), 2),
                    "duration_s": round(w1 - w0, 2),
                    "ready_s": round(ready_s, 3),
                }
            start = time.monotonic()
            # Inputs flow; engage compensation as soon as the daemon accepts it.
            mode, tries = "", 0
            while mode != "compensated":
                feeder.run_until(time.monotonic() + 0.25, start)
                mode = request_compensated(ctl)
                tries += 1
                if tries > 80:
                    raise RuntimeError(f"daemon would not compensate: {mode}")
            feeder.run_until(time.monotonic() + settle, start)
            s0 = status(ctl)
            cpu0, w0 = proc_cpu_s(daemon.pid), time.monotonic()
            fcpu0 = time.process_time()
            steal0 = machine_jiffies()
            spy = None
            if profile is not None:
                # A sampling profile of the window (py-spy, dev extra), as collapsed stacks.
                profile.mkdir(parents=True, exist_ok=True)
                out_txt = profile / f"daemon_{command_hz:g}hz_{load}_{sched}.txt"
                spy = subprocess.Popen(
                    [str(Path(sys.executable).parent / "py-spy"), "record", "-p", str(daemon.pid),
                     "-d", str(int(duration)), "-r", "500", "--nonblocking", "--idle",
                     "--format", "raw", "-o", str(out_txt)],
                    stdout=subprocess.DEVNULL,
                )  # fmt: skip
            feeder.recording = True
            feeder.run_until(w0 + duration, start)
            feeder.recording = False
            if spy is not None:
                spy.wait()
            cpu1, w1 = proc_cpu_s(daemon.pid), time.monotonic()
            fcpu1 = time.process_time()
            steal1 = machine_jiffies()
            s1 = status(ctl)
            rss = proc_rss_mb(daemon.pid)
            orionctl_ms = time_orionctl(ctl)
        finally:
            daemon.send_signal(signal.SIGTERM)
            try:
                daemon.wait(timeout=10)
            except subprocess.TimeoutExpired:
                daemon.kill()
                daemon.wait()
            feeder.close()
            notify.close()
            log_file.close()
            if daemon.returncode != 0:
                sys.stderr.write((tmp / "daemon.log").read_text(errors="replace")[-2000:])
    c0, c1 = s0["tasks"]["command"], s1["tasks"]["command"]
    ts = feeder.command_t
    iv = [1e3 * (b - a) for a, b in itertools.pairwise(ts)]
    gc_pause = (s1.get("gc") or {}).get("pause") or {}
    window = w1 - w0
    return {
        "command_hz": command_hz,
        "load": load,
        "sched": sched,
        "cpu_pct": round(100 * (sum(cpu1) - sum(cpu0)) / window, 2),
        "cpu_sys_pct": round(100 * (cpu1[1] - cpu0[1]) / window, 2),
        "rss_mb": round(rss, 1),
        "ready_s": round(ready_s, 3),
        "interval_p50_ms": round(quantile(iv, 0.5), 3),
        "interval_p99_ms": round(quantile(iv, 0.99), 3),
        "interval_max_ms": round(max(iv), 3) if iv else None,
        "lateness_p99_ms": round(
            1e-3
            * hist_delta_quantile(
                c0["lateness"]["histogram_us"], c1["lateness"]["histogram_us"], 0.99
            ),
            3,
        ),
        "overruns": c1["overruns"] - c0["overruns"],
        "duration_s": round(window, 2),
        "gc_max_ms": round(1e-3 * gc_pause["max_us"], 3) if "max_us" in gc_pause else None,
        "orionctl_status_ms": round(orionctl_ms, 1),
        "gc_collections": (s1.get("gc") or {}).get("collections"),
        "gaps": sum(1 for x in iv if x > 1.5e3 / command_hz),
        "lateness_max_ms": round(1e-3 * c1["lateness"]["max_us"], 3),
        "compute_max_ms": round(1e-3 * c1["compute"]["max_us"], 3),
        "commands_seen": len(ts),
        "commands_expected": round(window * command_hz),
        "compute_p99_ms": round(
            1e-3
            * hist_delta_quantile(
                c0["compute"]["histogram_us"], c1["compute"]["histogram_us"], 0.99
            ),
            3,
        ),
        "feeder_cpu_pct": round(100 * (fcpu1 - fcpu0) / window, 2),
        "steal_pct": round(100 * (steal1[0] - steal0[0]) / max(1, steal1[1] - steal0[1]), 2),
        "compute_max_ms_by_task": {
            name: round(1e-3 * t["compute"]["max_us"], 3) for name, t in s1["tasks"].items()
        },
        "task_busy_pct": task_busy_pct(s0["tasks"], s1["tasks"], window),
        "mode_end": s1["mode"],
        "exit_code": daemon.returncode,
    }


def task_busy_pct(t0: dict[str, Any], t1: dict[str, Any], window: float) -> dict[str, float]:
    """Wall time inside each task's ticks over the window, % of it (its compute histogram).

    Wall time, not CPU time: the daemon's clock around a tick also counts its
    send calls, where the loopback transport delivers the datagram to the
    feeder's socket on the sender's time, and that need not show in ``cpu_pct``
    (at 100 Hz the command task's share here exceeds what a py-spy profile of
    the same window sees of it).
    """
    out = {}
    for name, after in t1.items():
        before = t0[name]["compute"]
        busy = after["compute"]["mean_us"] * after["compute"]["n"] - (
            before["mean_us"] * before["n"]
        )
        out[name] = round(1e-4 * busy / window, 2)
    return out


def main() -> int:
    if len(sys.argv) > 1 and sys.argv[1] == "--daemon-child":
        return daemon_child(sys.argv[2:])
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--duration", type=float, default=20.0, help="measured seconds per run")
    ap.add_argument("--settle", type=float, default=2.0, help="seconds compensated before")
    ap.add_argument("--hz", default="100,500", help="command_hz values, comma-separated")
    ap.add_argument("--load", default="idle,hog", help="loads: idle, hog (comma-separated)")
    ap.add_argument(
        "--sched",
        default="fifo:10",
        help="daemon scheduling: fifo:PRIO (SCHED_FIFO, as systemd/orion-daemon.service sets "
        "it; needs root) or other (SCHED_OTHER), comma-separated (default: fifo:10)",
    )
    ap.add_argument(
        "--no-inputs",
        type=float,
        default=10.0,
        metavar="S",
        help="also measure the daemon's CPU with no inputs for S seconds (0: skip)",
    )
    ap.add_argument(
        "--profile",
        type=Path,
        default=None,
        metavar="DIR",
        help="record each window with py-spy (collapsed stacks, idle included) into DIR",
    )
    ap.add_argument("--config", type=Path, default=REPO / "hwconfig" / "orion7p.yaml")
    ap.add_argument("--json", action="store_true", help="print one JSON object")
    args = ap.parse_args()
    runs = []
    for sched in args.sched.split(","):
        for load in args.load.split(","):
            for hz in (float(h) for h in args.hz.split(",")):
                r = one_run(
                    args.config,
                    hz,
                    load.strip(),
                    args.duration,
                    args.settle,
                    sched,
                    profile=args.profile,
                )
                runs.append(r)
                if not args.json:
                    print(json.dumps(r), flush=True)
    out: dict[str, Any] = {"runs": runs}
    if args.no_inputs > 0:
        sched = args.sched.split(",")[0]
        cfg_hz = float(yaml.safe_load(args.config.read_text())["tasks"]["command_hz"])
        out["no_inputs"] = one_run(
            args.config, cfg_hz, "idle", args.no_inputs, args.settle, sched, feed=False
        )
        if not args.json:
            print(json.dumps({"no_inputs": out["no_inputs"]}), flush=True)
    out |= {
        "cpus": os.cpu_count(),
        "loadavg_1m": round(os.getloadavg()[0], 2),
        "transport": "udp loopback pair per bus, feeder in its own process",
    }
    if args.json:
        print(json.dumps(out))
    return 0


if __name__ == "__main__":
    sys.exit(main())
