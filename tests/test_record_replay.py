"""Record and replay: the fixture replays exactly, logs are candump, errors take one line."""

from __future__ import annotations

import dataclasses
import io
import os
import re
import signal
import subprocess
import sys
from pathlib import Path

import can
import pytest

from orion_daemon.can.codec import Codec
from orion_daemon.can.crc import crc8
from orion_daemon.config.model import STATUS_ROLES, Config, OperatorConfig
from orion_daemon.replay import record_cmd
from orion_daemon.replay.compare import compare
from orion_daemon.replay.log import (
    FIXTURE_EPOCH,
    US,
    LogFrame,
    ReplayLog,
    load_log,
    resolve_origin,
)
from orion_daemon.replay.main import main as replay_main
from orion_daemon.replay.replay import ReplayResult, replay
from orion_daemon.sim.fixture import record_cosim
from orion_daemon.sim.paths import SCENARIOS
from orion_daemon.sim.scenario import load_scenario
from tests.harness import HWCONFIG, REPO, Peer, load_test_config, virtual_buses

FIXTURE = REPO / "tests" / "data" / "cosim_paper_r10_comp.log"
SCENARIO = SCENARIOS / "paper_r10_10_10_s02.yaml"
LINE = re.compile(r"^\((\d+\.\d{6})\) (\S+) ([0-9A-F]{3})#([0-9A-F]{16}) [RT]$")


@pytest.fixture(scope="module")
def cfg() -> Config:
    return load_test_config()


@pytest.fixture(scope="module")
def codec(cfg: Config) -> Codec:
    return Codec.from_config(cfg)


def run_replay(*argv: str) -> tuple[int, str, str]:
    out, err = io.StringIO(), io.StringIO()
    code = replay_main(["--config", str(HWCONFIG), *argv], stdout=out, stderr=err)
    return code, out.getvalue(), err.getvalue()


def mode_of(codec: Codec, f: LogFrame) -> int:
    raw = codec.by_id[f.frame.frame_id].message.decode(f.frame.data, decode_choices=False)
    return int(raw.get("Mode", -1))  # -1: a frame without a mode (COMP_MARGIN)


# ---------------------------------------------------------------- the fixture
def test_fixture_is_a_compensated_run_from_the_daemons_start(cfg: Config, codec: Codec) -> None:
    log = load_log(FIXTURE, cfg)
    assert FIXTURE.stat().st_size < 500_000
    origin, why = resolve_origin(log, cfg)
    assert origin == round(FIXTURE_EPOCH * US)
    assert "heartbeat" in why
    commands = log.outputs(codec=codec)
    modes = [mode_of(codec, f) for f in commands]
    assert modes[0] == 0
    assert modes[-1] == 1
    t_engage = next(f.us for f, m in zip(commands, modes, strict=True) if m == 1) - origin
    assert t_engage == 2 * US
    assert (log.last_us - origin) / US > 7.9


def test_fixture_replays_every_command_frame_exactly(tmp_path: Path, cfg: Config) -> None:
    out = tmp_path / "commands.log"
    code, stdout, stderr = run_replay(
        "--log", str(FIXTURE), "-o", str(out), "--compare", "--time-tolerance", "0"
    )
    assert (code, stderr) == (0, ""), stdout
    lines = stdout.splitlines()
    assert lines[0].startswith("replayed 7.990 s of log (4914 input frames) in ")
    assert lines[0].endswith(
        "origin 1700000000.000000 (one status period before the daemon's first heartbeat)"
    )
    assert lines[1] == "mode at 2.000000 s: compensated (scripted) ok: bypass -> compensated"
    assert lines[2] == f"wrote 2394 frames to {out}"
    assert lines[3] == (
        "compare (exact payload, times within 0 µs): 2394 frame pairs (ARM_CMD_A 798, "
        "ARM_CMD_B 798, ARM_CMD_AUX 798), 0 mismatch(es), largest time difference 0 µs, "
        "largest signal difference ARM_CMD_A 0 LSB, ARM_CMD_B 0 LSB, ARM_CMD_AUX 0 LSB"
    )
    # The written log is candump -L, the same frames and times as the recorded commands.
    produced = out.read_text().splitlines()
    recorded = [
        line
        for line in FIXTURE.read_text().splitlines()
        if line.split()[2][:3] in ("100", "101", "102")
    ]
    assert [line[:-2] for line in produced] == [line[:-2] for line in recorded]
    assert all(line.endswith(" T") for line in produced)


@pytest.fixture(scope="module")
def fixture_replay(cfg: Config) -> tuple[ReplayLog, int, ReplayResult]:
    log = load_log(FIXTURE, cfg)
    origin, _ = resolve_origin(log, cfg)
    return log, origin, replay(cfg, log, origin_us=origin, with_status=True)


def test_status_frames_replay_exactly_too(
    codec: Codec, fixture_replay: tuple[ReplayLog, int, ReplayResult]
) -> None:
    log, origin, res = fixture_replay
    cmp = compare(log.outputs(with_status=True), res.produced, codec, origin)
    assert cmp.ok, cmp.summary_lines()
    assert cmp.compared["DAEMON_STATUS"] == 79
    assert res.speed > 1.0


def _alter(src: Path, dst: Path, frame_id: int, nth: int, change: int, *, fix_crc: bool) -> str:
    """Copy a log, adding ``change`` to J1 (raw) of the ``nth`` frame of ``frame_id``."""
    lines = src.read_text().splitlines()
    seen = 0
    for i, line in enumerate(lines):
        m = LINE.match(line)
        assert m, line
        if int(m.group(3), 16) != frame_id:
            continue
        if seen == nth:
            data = bytearray(bytes.fromhex(m.group(4)))
            j1 = int.from_bytes(data[0:2], "little", signed=True) + change
            data[0:2] = j1.to_bytes(2, "little", signed=True)
            if fix_crc:
                data[7] = crc8(frame_id, data[:7])
            lines[i] = f"({m.group(1)}) {m.group(2)} {m.group(3)}#{data.hex().upper()} R"
            dst.write_text("\n".join(lines) + "\n")
            return m.group(1)
        seen += 1
    raise AssertionError("frame not found")


def test_an_altered_command_frame_is_reported(tmp_path: Path) -> None:
    bad = tmp_path / "altered.log"
    stamp = _alter(FIXTURE, bad, 0x100, 500, +3, fix_crc=False)
    t = float(stamp) - FIXTURE_EPOCH
    code, stdout, stderr = run_replay("--log", str(bad), "--compare")
    assert (code, stderr) == (1, "")
    first = next(line for line in stdout.splitlines() if line.startswith("first mismatch:"))
    assert first.startswith(f"first mismatch: ARM_CMD_A #500 at {t:.6f} s: recorded ")
    assert first.endswith(": J1 differs by 3 LSB (0.0006)")
    assert "1 mismatch(es)" in stdout.splitlines()[-1]


def test_tolerance_counts_quantisation_steps(
    codec: Codec, fixture_replay: tuple[ReplayLog, int, ReplayResult]
) -> None:
    log, origin, res = fixture_replay
    recorded = log.outputs(codec=codec)
    status_ids = {codec.frame_id(role) for role in STATUS_ROLES}
    produced = [f for f in res.produced if f.frame.frame_id not in status_ids]
    # One recorded ARM_CMD_B one step off (CRC recomputed, so the frame is valid).
    i = [k for k, f in enumerate(recorded) if f.frame.frame_id == 0x101][300]
    data = bytearray(recorded[i].frame.data)
    j4 = int.from_bytes(data[0:2], "little", signed=True) - 1
    data[0:2] = j4.to_bytes(2, "little", signed=True)
    data[7] = crc8(0x101, data[:7])
    frame = dataclasses.replace(recorded[i].frame, data=bytes(data))
    recorded[i] = dataclasses.replace(recorded[i], frame=frame)
    exact = compare(recorded, produced, codec, origin)
    assert [(m.frame, m.index) for m in exact.mismatches] == [("ARM_CMD_B", 300)]
    assert exact.mismatches[0].detail.endswith(": J4, CRC differ; J4 differs by 1 LSB (0.0002)")
    assert compare(recorded, produced, codec, origin, tolerance_lsb=0).mismatches
    within = compare(recorded, produced, codec, origin, tolerance_lsb=1)
    assert within.ok
    assert within.max_lsb["ARM_CMD_B"] == 1


# ---------------------------------------------------------------- round trips
@pytest.mark.parametrize("by_switch", [False, True])
def test_record_replay_round_trip_on_the_virtual_bus(
    tmp_path: Path, cfg: Config, codec: Codec, by_switch: bool
) -> None:
    """A fresh virtual-time recording replays exactly, engaged by a request or by the switch."""
    run_cfg = (
        dataclasses.replace(cfg, operator=OperatorConfig(comp_switch=True)) if by_switch else cfg
    )
    path = tmp_path / "run.log"
    scenario = load_scenario(SCENARIO)
    # uncompensated: no engage request; the daemon engages on the master's switch itself
    result = record_cosim(
        run_cfg, scenario, path, duration_s=3.0, controller="uncompensated" if by_switch else "ours"
    )
    assert by_switch or (result.engage is not None and result.engage.ok)
    log = load_log(path, run_cfg)
    origin, _ = resolve_origin(log, run_cfg)
    assert origin == round(FIXTURE_EPOCH * US)
    res = replay(run_cfg, log, origin_us=origin, with_status=True)
    # Scripted, the request is at the instant asked for; by the switch, the daemon acts
    # on the master frame that carries the edge, within one master period of it.
    period = run_cfg.can.master.period_s
    assert [(e.t_s, e.target, e.source, e.ok) for e in res.mode_events] == [
        (pytest.approx(2.0, abs=period + 1e-9) if by_switch else 2.0, "compensated",
         "switch" if by_switch else "scripted", True)
    ]  # fmt: skip
    recorded = log.outputs(with_status=True)
    assert any(mode_of(codec, f) == 1 for f in recorded)
    cmp = compare(recorded, res.produced, codec, origin)
    assert cmp.ok, cmp.summary_lines()
    if by_switch:
        # Scripting this change ahead of the ticks (no switch configured) is one tick early.
        plain = replay(cfg, load_log(path, cfg), origin_us=origin, with_status=True)
        assert not compare(recorded, plain.produced, codec, origin).ok


# ---------------------------------------------------------------- orionctl record
def test_orionctl_record_writes_a_candump_log(tmp_path: Path, cfg: Config, codec: Codec) -> None:
    out_path = tmp_path / "run.log"
    prefix = f"rec{os.getpid()}"
    channels = f"arm={prefix}-arm,nav={prefix}-nav"
    args = record_cmd.build_parser().parse_args(
        [
            "--config",
            str(HWCONFIG),
            "--virtual",
            "--channel-map",
            channels,
            "-o",
            str(out_path),
            "--duration",
            "0.05",
        ]
    )
    stdout, stderr = io.StringIO(), io.StringIO()
    peer = Peer(codec, virtual_buses(cfg, prefix))
    sent: list[tuple[str, int, bytes]] = []

    def traffic() -> None:
        for role, values in [
            ("master_a", [0.1, 0.5, -0.7]),
            ("master_b", [0.0, 0.7, 0.2]),
            ("command_a", [0.1, 0.5, -0.7, 0.0]),
        ]:
            fid, data = codec.encode(role, values, 3)
            peer.send_raw("arm", fid, data)
            sent.append((f"{prefix}-arm", fid, data))
        fid, data = codec.encode("nav_pos_z", [12.5], 7)
        peer.send_raw("nav", fid, data)
        sent.append((f"{prefix}-nav", fid, data))
        peer.send_raw("arm", 0x7FF, b"\x01\x02")
        sent.append((f"{prefix}-arm", 0x7FF, b"\x01\x02"))

    try:
        code = record_cmd.run(args, stdout, stderr, on_open=traffic)
    finally:
        peer.close()
    assert (code, stderr.getvalue()) == (0, "")
    lines = stdout.getvalue().splitlines()
    assert lines[0] == (
        f"recording arm (virtual:{prefix}-arm), nav (virtual:{prefix}-nav) to {out_path} for 0.05 s"
    )
    assert re.fullmatch(rf"recorded 5 frames \(arm 4, nav 1\) in \d+\.\d s to {out_path}", lines[1])
    # python-can reads it back: every frame, its channel and payload, in order per channel
    with can.LogReader(out_path) as reader:
        got = [(str(m.channel), m.arbitration_id, bytes(m.data)) for m in reader]
    for channel in (f"{prefix}-arm", f"{prefix}-nav"):
        assert [g for g in got if g[0] == channel] == [s for s in sent if s[0] == channel]
    # cantools decodes it with the project's DBC
    decoded = subprocess.run(
        [sys.executable, "-m", "cantools", "decode", "--single-line", str(cfg.can.dbc)],
        stdin=out_path.open(),
        capture_output=True,
        text=True,
        check=True,
    ).stdout
    assert "MASTER_ARM_A(J1: 0.1 rad, J2: 0.5 rad, J3: -0.7" in decoded
    assert "NAV_POS_Z(Z: 12.5 m, Counter: 7" in decoded
    assert "ARM_CMD_A(J1: 0.1 rad" in decoded
    assert "Mode: BYPASS" in decoded


def test_orionctl_record_stops_cleanly_on_sigint(tmp_path: Path) -> None:
    out_path = tmp_path / "idle.log"
    proc = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "orion_daemon.cli.main",
            "record",
            "--config",
            str(HWCONFIG),
            "--virtual",
            "-o",
            str(out_path),
        ],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        cwd=REPO,
    )
    assert proc.stdout is not None
    first = proc.stdout.readline()  # printed once the buses and the file are open
    assert first == (
        f"recording arm (virtual:orion-arm), nav (virtual:orion-nav) to {out_path} "
        "until SIGINT/SIGTERM\n"
    )
    proc.send_signal(signal.SIGINT)
    rest, err = proc.communicate(timeout=20)
    assert (proc.returncode, err) == (0, "")
    assert re.fullmatch(rf"recorded 0 frames \(arm 0, nav 0\) in \d+\.\d s to {out_path}\n", rest)
    assert out_path.exists()


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["--duration", "0"], "--duration: got 0, expected a time > 0 s"),
        (["--channel-map", "arm"], "--channel-map: got 'arm', expected BUS=CHANNEL"),
    ],
)
def test_orionctl_record_refuses_bad_options(tmp_path: Path, argv: list[str], message: str) -> None:
    from orion_daemon.cli.main import main

    out, err = io.StringIO(), io.StringIO()
    code = main(
        ["record", "--config", str(HWCONFIG), "-o", str(tmp_path / "x.log"), *argv],
        stdout=out,
        stderr=err,
    )
    assert code == 1
    assert err.getvalue().startswith(f"orionctl: error: {message}")
    assert err.getvalue().count("\n") == 1
    assert not (tmp_path / "x.log").exists()


# ---------------------------------------------------------------- replay refusals
def test_replay_refuses_a_missing_log(tmp_path: Path) -> None:
    missing = tmp_path / "nope.log"
    assert run_replay("--log", str(missing)) == (
        2,
        "",
        f"orion-replay: error: {missing}: no such log file\n",
    )


def test_replay_refuses_unknown_channels_and_takes_a_map(tmp_path: Path, codec: Codec) -> None:
    path = tmp_path / "vcan.log"
    fid, data0 = codec.encode("master_a", [0.0, 0.5, -0.7], 0)
    nav_fid, data1 = codec.encode("nav_pos_z", [1.0], 1)
    path.write_text(
        f"(1700000000.010000) vcan0 {fid:03X}#{data0.hex().upper()} R\n"
        f"(1700000000.020000) vcan7 {nav_fid:03X}#{data1.hex().upper()} R\n"
    )
    code, out, err = run_replay("--log", str(path))
    assert (code, out) == (2, "")
    assert err == (
        f"orion-replay: error: {path}: frame 1 is on channel 'vcan0', which is not mapped to "
        "a bus (mapped: arm=can0, nav=can1, arm=orion-arm, nav=orion-nav); "
        "use --channel-map BUS=CHANNEL\n"
    )
    code, out, err = run_replay("--log", str(path), "--channel-map", "arm=vcan0")
    assert (code, out) == (2, "")
    assert err == (
        f"orion-replay: error: {path}: frame 2 is on channel 'vcan7', which is not mapped to "
        "a bus (mapped: arm=vcan0); use --channel-map BUS=CHANNEL\n"
    )
    code, out, err = run_replay("--log", str(path), "--channel-map", "arm=vcan0,nav=vcan7")
    assert (code, err) == (0, "")
    assert out.startswith("replayed 0.010 s of log (2 input frames)")


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("", "the log holds no frames"),
        ("(1.000000) can0 110#00\nnot a frame\n", "2: not a candump log line: 'not a frame'"),
    ],
)
def test_replay_refuses_unreadable_logs(tmp_path: Path, text: str, message: str) -> None:
    path = tmp_path / "bad.log"
    path.write_text(text)
    code, out, err = run_replay("--log", str(path))
    assert (code, out) == (2, "")
    assert err.startswith(f"orion-replay: error: {path}")
    assert message in err
    assert err.count("\n") == 1


def test_replay_refuses_a_bad_channel_map() -> None:
    code, out, err = run_replay("--log", str(FIXTURE), "--channel-map", "wing=vcan0")
    assert (code, out) == (2, "")
    assert err == (
        "orion-replay: error: --channel-map: got bus 'wing', expected one of: arm, nav\n"
    )
    code, out, err = run_replay("--log", str(FIXTURE), "--channel-map", "arm=vcan0,nav=vcan0")
    assert (code, out) == (2, "")
    assert err == (
        "orion-replay: error: --channel-map: got buses arm and nav both on channel 'vcan0', "
        "expected one channel per bus\n"
    )


# ---------------------------------------------------------------- compare
def _frames(codec: Codec, spec: list[tuple[int, str, list[float]]]) -> list[LogFrame]:
    from orion_daemon.can.logfile import RawFrame

    out = []
    for i, (us, role, values) in enumerate(spec):
        fid, data = codec.encode(role, values, i)
        out.append(LogFrame(us, "arm", RawFrame(us / US, "can0", fid, data), True))
    return out


def test_compare_reports_missing_extra_and_late_frames(codec: Codec) -> None:
    rec = _frames(
        codec, [(10_000, "command_a", [0.1, 0.2, 0.3, 0]), (20_000, "command_aux", [0.05, 0])]
    )
    late = _frames(codec, [(12_000, "command_a", [0.1, 0.2, 0.3, 0])])
    cmp = compare(rec, late, codec, 0, time_tolerance_s=0.001)
    assert [m.line() for m in cmp.mismatches] == [
        "ARM_CMD_A #0 at 0.010000 s: produced at 0.012000 s, +2000 µs from the recording",
        "ARM_CMD_AUX #0 at 0.020000 s: recorded, but the replay sent none",
    ]
    assert compare(rec[:1], late, codec, 0, time_tolerance_s=0.002).ok
    extra = _frames(codec, [(10_000, "command_a", [0.1, 0.2, 0.3, 0])] * 2)
    cmp = compare(rec[:1] + rec[:1], extra[:1] + extra, codec, 0)
    assert [m.line() for m in cmp.mismatches] == [
        "ARM_CMD_A #2 at 0.010000 s: sent by the replay, not in the recording"
    ]
    # after the recording ended nothing is compared
    tail = _frames(
        codec, [(10_000, "command_a", [0.1, 0.2, 0.3, 0]), (90_000, "command_b", [0, 0, 0, 0])]
    )
    assert compare(rec[:1], tail, codec, 0).ok


def test_compare_mode_must_match_even_within_tolerance(codec: Codec) -> None:
    a = _frames(codec, [(10_000, "command_a", [0.1, 0.2, 0.3, 0])])
    b = _frames(codec, [(10_000, "command_a", [0.1, 0.2, 0.3, 1])])
    cmp = compare(a, b, codec, 0, tolerance_lsb=5)
    assert [m.detail for m in cmp.mismatches] == ["Mode 0 recorded, 1 produced"]


def test_replay_log_keeps_its_channel_names(tmp_path: Path, cfg: Config) -> None:
    log = load_log(FIXTURE, cfg)
    assert isinstance(log, ReplayLog)
    assert log.channel_of == {"arm": "can0", "nav": "can1"}
    assert {f.bus for f in log.frames} == {"arm", "nav"}
