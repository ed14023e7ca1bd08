"""Config validation: every kind of mistake fails at start-up with one precise message."""

from __future__ import annotations

import dataclasses
import re
import shutil
import subprocess
import sys
from pathlib import Path
from typing import Any

import pytest
import yaml

from orion_daemon.config.load import load_config
from orion_daemon.config.overrides import virtual_buses
from orion_daemon.config.schema import Invalid
from orion_daemon.config.tunables import TUNABLES, TunableSpec
from orion_daemon.core.errors import ConfigError
from orion_daemon.main import check_hardware

REPO = Path(__file__).resolve().parents[1]
HW = REPO / "hwconfig"


@pytest.fixture
def hw(tmp_path: Path) -> Path:
    """A private copy of hwconfig/ to break."""
    for f in ("orion7p.yaml", "orion7p.dbc", "orion7p.urdf"):
        shutil.copy(HW / f, tmp_path / f)
    return tmp_path / "orion7p.yaml"


def edit(path: Path, change: object) -> None:
    data = yaml.safe_load(path.read_text())
    change(data)  # type: ignore[operator]
    path.write_text(yaml.safe_dump(data))


def expect_error(path: Path, *fragments: str) -> str:
    with pytest.raises(ConfigError) as info:
        check_hardware(load_config(path))
    msg = str(info.value)
    assert "\n" not in msg, "one message, one line"
    for fragment in fragments:
        assert fragment in msg, f"{fragment!r} not in {msg!r}"
    return msg


def test_shipped_config_loads() -> None:
    cfg = load_config(HW / "orion7p.yaml")
    assert cfg.arm.joint_names == ("azimuth", "shoulder", "elbow", "roll", "pitch", "wrist")
    assert cfg.can.dbc == HW / "orion7p.dbc"


def test_unknown_key(hw: Path) -> None:
    edit(hw, lambda d: d["tasks"].update(command_hzz=100.0))
    expect_error(hw, str(hw), "tasks.command_hzz", "100.0", "no such key", "command_hz")


def test_missing_key(hw: Path) -> None:
    edit(hw, lambda d: d["can"]["nav"].pop("timeout_s"))
    expect_error(hw, str(hw), "can.nav.timeout_s", "<missing>", "a value (number)")


def test_wrong_type(hw: Path) -> None:
    edit(hw, lambda d: d["can"]["buses"]["arm"].update(bitrate="fast"))
    expect_error(hw, "can.buses.arm.bitrate", "'fast'", "an integer")


def test_bool_is_not_a_number(hw: Path) -> None:
    edit(hw, lambda d: d["arm"]["joints"][0].update(max=True))
    expect_error(hw, "arm.joints[0].max", "True", "a finite number")


def test_min_above_max(hw: Path) -> None:
    edit(hw, lambda d: d["arm"]["joints"][2].update(min=1.5, max=1.0))
    expect_error(hw, "arm.joints[2].max", "1.0", "greater than min (1.5)")


def test_negative_rate(hw: Path) -> None:
    edit(hw, lambda d: d["tasks"].update(command_hz=-5.0))
    expect_error(hw, "tasks.command_hz", "-5.0", "a rate > 0 Hz")


def test_rate_above_500(hw: Path) -> None:
    edit(hw, lambda d: d["tasks"].update(command_hz=1000.0))
    expect_error(hw, "tasks.command_hz", "1000.0", "<= 500 Hz")


def test_timeout_shorter_than_period(hw: Path) -> None:
    edit(hw, lambda d: d["can"]["master"].update(timeout_s=0.005))
    expect_error(hw, "can.master.timeout_s", "0.005", "period_s (0.01 s)")


def test_stream_on_unknown_bus(hw: Path) -> None:
    edit(hw, lambda d: d["can"]["nav"].update(bus="can7"))
    expect_error(hw, "can.nav.bus", "'can7'", "one of the buses: arm, nav")


def test_home_outside_limits(hw: Path) -> None:
    edit(hw, lambda d: d["arm"].update(home=[2.0, 0, 0, 0, 0, 0]))
    expect_error(hw, "arm.home[0]", "2.0", "azimuth limits")


def test_dbc_lacks_a_frame(hw: Path) -> None:
    dbc = hw.parent / "orion7p.dbc"
    text = dbc.read_text()
    start = text.index("BO_ 513 NAV_POS_Z")
    end = text.index("BO_ 514")
    dbc.write_text(re.sub(r".*\b513\b.*\n", "", text[:start] + text[end:]))
    expect_error(hw, str(dbc), "frames.nav_pos_z", "'NAV_POS_Z'", "a message defined in the DBC")


def test_dbc_range_must_cover_limits(hw: Path) -> None:
    edit(hw, lambda d: d["arm"]["joints"][0].update(min=-1.3, max=1.3))
    expect_error(hw, "J1", "[-1.2, 1.2]", "azimuth limits [-1.3, 1.3]")


def test_frame_named_in_config_must_exist(hw: Path) -> None:
    edit(hw, lambda d: d["can"].update(frames={"status": "HEARTBEAT"}))
    expect_error(hw, "frames.status", "'HEARTBEAT'")


def test_id_override_and_clash(hw: Path) -> None:
    edit(hw, lambda d: d["can"].update(frame_ids={"DAEMON_STATUS": 0x7F0}))
    assert load_config(hw).can.frame_ids == {"DAEMON_STATUS": 0x7F0}
    edit(hw, lambda d: d["can"].update(frame_ids={"DAEMON_STATUS": 0x100}))
    expect_error(hw, "DAEMON_STATUS", "0x100", "ARM_CMD_A")


def test_urdf_joint_mismatch(hw: Path) -> None:
    edit(hw, lambda d: d["arm"]["joints"][3].update(name="forearm_roll"))
    expect_error(hw, "orion7p.urdf", "forearm_roll")


def test_unreadable_files(hw: Path) -> None:
    (hw.parent / "orion7p.dbc").unlink()
    expect_error(hw, "orion7p.dbc", "cannot read")
    expect_error(hw.parent / "absent.yaml", "absent.yaml", "cannot read")


def test_invalid_yaml(hw: Path) -> None:
    hw.write_text("version: [1\n")
    expect_error(hw, str(hw), "not valid YAML")


def run_cli(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "orion_daemon.main", *args],
        capture_output=True,
        text=True,
        timeout=60,
        check=False,
    )


def test_check_prints_summary() -> None:
    r = run_cli("--config", str(HW / "orion7p.yaml"), "--check")
    assert r.returncode == 0, r.stderr
    assert "config OK" in r.stdout
    assert "0x100 ARM_CMD_A" in r.stdout
    assert re.search(r"wrist\s+\[-6\.2832, \+6\.2832\]", r.stdout)


def test_check_fails_with_the_message(hw: Path) -> None:
    edit(hw, lambda d: d["tasks"].update(status_hz=0))
    r = run_cli("--config", str(hw), "--check")
    assert r.returncode == 2
    assert r.stderr.strip() == (
        f"orion-daemon: error: {hw}: tasks.status_hz: got 0.0, expected a rate > 0 Hz"
    )


def test_a_tunable_out_of_range_in_the_file_names_the_socket_range(hw: Path) -> None:
    edit(hw, lambda d: d["compensation"].update(fade_s=20.0))
    expect_error(hw, "compensation.fade_s", "20.0", "a number in [0.05, 10.0] s")


@pytest.mark.parametrize("spec", [s for s in TUNABLES if s.high is not None], ids=lambda s: s.name)
def test_every_tunable_has_one_range_for_the_file_and_the_socket(spec: TunableSpec) -> None:
    """Just past its high end, a tunable is refused by the loader's check() and by the socket."""
    from orion_daemon.runtime.clock import VirtualClock
    from orion_daemon.runtime.daemon import Daemon

    cfg = load_config(HW / "orion7p.yaml")
    assert spec.high is not None
    over = spec.high + 1.0
    section: Any = {
        "predictor.paper": cfg.predictor.paper,
        "predictor.kalman": cfg.predictor.kalman,
        "compensation": cfg.compensation,
    }[spec.section]
    bad = dataclasses.replace(section, **{spec.field: over})
    with pytest.raises(Invalid, match=re.escape(spec.describe())):
        bad.check()
    daemon = Daemon(cfg, VirtualClock(), buses=virtual_buses(cfg, f"tun-{spec.name}"))
    with pytest.raises(ValueError, match=re.escape(spec.describe())):
        daemon.params().set(spec.name, over)
    assert daemon.params().get(spec.name) == getattr(section, spec.field)
