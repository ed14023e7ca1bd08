"""MCAP everywhere a log is useful: orionctl record --mcap and orion-replay --mcap.

Each file is read back with the mcap reader: topics, schemas, message counts
against the candump log it came from, decoded signals, time order.
"""

from __future__ import annotations

import io
import os
from pathlib import Path

import pytest

from orion_daemon.can.codec import Codec
from orion_daemon.can.logfile import read_log
from orion_daemon.config.model import Config
from orion_daemon.replay import record_cmd
from orion_daemon.replay.main import main as replay_main
from orion_daemon.viz.mcapread import read_mcap
from tests.harness import HWCONFIG, REPO, Peer, load_test_config, virtual_buses

FIXTURE = REPO / "tests" / "data" / "cosim_paper_r10_comp.log"


@pytest.fixture(scope="module")
def cfg() -> Config:
    return load_test_config()


def test_orionctl_record_writes_mcap_of_raw_and_decoded_frames(tmp_path: Path, cfg: Config) -> None:
    codec = Codec.from_config(cfg)
    prefix = f"mrec{os.getpid()}"
    log_path, mcap_path = tmp_path / "run.log", tmp_path / "run.mcap"
    args = record_cmd.build_parser().parse_args(
        ["--config", str(HWCONFIG), "--virtual", "--channel-map",
         f"arm={prefix}-arm,nav={prefix}-nav", "-o", str(log_path), "--duration", "0.05",
         "--mcap", str(mcap_path)]
    )  # fmt: skip
    peer = Peer(codec, virtual_buses(cfg, prefix))

    def traffic() -> None:
        peer.send("arm", "master_a", [0.1, 0.5, -0.7])
        peer.send("nav", "nav_pos_z", [12.5])
        peer.send_raw("arm", 0x7FF, b"\x01\x02")  # not in the DBC: raw only

    out, err = io.StringIO(), io.StringIO()
    try:
        assert record_cmd.run(args, out, err, on_open=traffic) == 0
    finally:
        peer.close()
    assert out.getvalue().splitlines()[-1] == (
        f"wrote 3 frames, raw and decoded (4 topics), to {mcap_path}"
    )
    msgs = list(read_mcap(mcap_path, log_time_order=False))
    topics = {m.topic: m.schema for m in msgs}
    assert topics == {
        f"/can/{prefix}-arm/frames": "orion.CanFrame",
        f"/can/{prefix}-arm/MASTER_ARM_A": "orion.dbc.MASTER_ARM_A",
        f"/can/{prefix}-nav/frames": "orion.CanFrame",
        f"/can/{prefix}-nav/NAV_POS_Z": "orion.dbc.NAV_POS_Z",
    }
    master = next(m.message for m in msgs if m.topic.endswith("MASTER_ARM_A"))
    assert master["J1"] == pytest.approx(0.1, abs=1e-4)
    assert master["J3"] == pytest.approx(-0.7, abs=1e-4)
    assert next(m.message for m in msgs if m.topic.endswith("NAV_POS_Z"))["Z"] == pytest.approx(
        12.5
    )
    raw = [m.message for m in msgs if m.topic.endswith("/frames")]
    frames = list(read_log(log_path))
    assert sorted((r["id"], r["data"]) for r in raw) == sorted(
        (f.frame_id, f.data.hex()) for f in frames
    )
    # the log's own times, in ns
    assert sorted(m.log_time for m in msgs if m.topic.endswith("/frames")) == sorted(
        round(f.t * 1e9) for f in frames
    )


def test_orion_replay_writes_mcap_of_inputs_and_produced_commands(tmp_path: Path) -> None:
    mcap_path = tmp_path / "replay.mcap"
    out, err = io.StringIO(), io.StringIO()
    code = replay_main(
        ["--config", str(HWCONFIG), "--log", str(FIXTURE), "--mcap", str(mcap_path)],
        stdout=out, stderr=err,
    )  # fmt: skip
    assert (code, err.getvalue()) == (0, "")
    lines = out.getvalue().splitlines()
    assert lines[0].startswith("replayed 7.990 s of log (4914 input frames)")
    assert lines[-1] == f"wrote {4914 + 2394} frames, raw and decoded, to {mcap_path}"
    msgs = list(read_mcap(mcap_path, log_time_order=False))
    counts: dict[str, int] = {}
    for m in msgs:
        counts[m.topic] = counts.get(m.topic, 0) + 1
    raw_inputs = sum(n for t, n in counts.items() if t.endswith("/frames") and "/replay/" not in t)
    raw_out = sum(n for t, n in counts.items() if t.endswith("/frames") and "/replay/" in t)
    assert (raw_inputs, raw_out) == (4914, 2394)
    replayed_cmd = {t: n for t, n in counts.items() if "/replay/" in t and "ARM_CMD" in t}
    assert sorted(replayed_cmd.values()) == [798, 798, 798]
    times = [m.log_time for m in msgs]
    assert times == sorted(times)
    modes = {m.message["Mode"] for m in msgs if m.topic.endswith("ARM_CMD_A")}
    assert {0, 1} <= modes  # bypass, then compensated (the fixture engages at 2 s)


def test_bench_compensation_writes_mcap_of_each_runs_ground_truth(tmp_path: Path) -> None:
    from orion_daemon.sim.cosim import PAPER_TUNED, run_cosim
    from orion_daemon.sim.mcap_out import simlog_to_mcap
    from orion_daemon.sim.paths import SCENARIOS
    from orion_daemon.sim.scenario import load_scenario
    from tools.bench_compensation import Job, run_job

    run_job(Job("paper_r10_10_10_s02", "ours", 3.0, PAPER_TUNED, False, tmp_path))
    written = list(read_mcap(tmp_path / "paper_r10_10_10_s02_ours.mcap"))
    assert {m.topic for m in written} == {"/sim/truth", "/sim/nav_fix"}
    # the writer against the run's own log: every sample, its time and values
    res = run_cosim(
        load_test_config(), load_scenario(SCENARIOS / "paper_r10_10_10_s02.yaml"),
        controller="ours", duration_s=3.0,
    )  # fmt: skip
    counts = simlog_to_mcap(res.log, tmp_path / "direct.mcap", res.t_engage_s)
    msgs = [m for m in read_mcap(tmp_path / "direct.mcap") if m.topic == "/sim/truth"]
    assert counts["/sim/truth"] == len(msgs) == len(res.log.t)
    assert counts["/sim/nav_fix"] == len(res.log.fix_t_measured)
    assert [m.log_time for m in msgs] == [round(t * 1e9) for t in res.log.t]
    assert msgs[-1].message["tool_pos"] == pytest.approx(res.log.tool_pos[-1].tolist())
    engaged = [m for m in msgs if m.message["tip_deviation_mm"] is not None]
    assert engaged
    assert engaged[0].message["tip_deviation_mm"]["norm"] == 0.0
