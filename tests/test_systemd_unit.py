"""The shipped systemd unit and networkd files: valid, hardened, consistent with the config.

* ``systemd-analyze verify`` on the unit exactly as shipped. verify insists that
  ExecStart's binary exists, so it runs with ``--root`` on a scratch tree that
  holds the distribution's units, a byte-identical copy of ours, and an
  executable stand-in at the ExecStart path. (It does not resolve ``User=``;
  tools/install-service.sh creates the user.)
* ``systemd-analyze security --offline=true``: overall exposure ≤ 2.0.
* The daemon itself, started under the unit's syscall filter (built from the
  unit's own SystemCallFilter=/SystemCallErrorNumber= lines, with libseccomp as
  systemd does) and under the kernel's W^X lock (MemoryDenyWriteExecute=).
* The networkd files: every key is one networkd knows, bitrates equal the config's.
"""

from __future__ import annotations

import configparser
import ctypes
import ctypes.util
import errno
import json
import os
import re
import shutil
import subprocess
import sys
from collections.abc import Mapping
from pathlib import Path

import pytest
import yaml

from orion_daemon import main as daemon_main

REPO = Path(__file__).resolve().parents[1]
UNIT = REPO / "systemd" / "orion-daemon.service"
NETWORK_FILES = sorted((REPO / "systemd").glob("80-orion-can*.network"))
HWCONFIG = REPO / "hwconfig" / "orion7p.yaml"
SYSTEMD_ANALYZE = shutil.which("systemd-analyze")
NETWORKD = next(
    (
        p
        for p in (Path("/usr/lib/systemd/systemd-networkd"), Path("/lib/systemd/systemd-networkd"))
        if p.exists()
    ),
    None,
)
MAX_EXPOSURE = 2.0

needs_analyze = pytest.mark.skipif(
    SYSTEMD_ANALYZE is None, reason="systemd-analyze not installed (apt-get install systemd)"
)


def _analyze(*args: str) -> subprocess.CompletedProcess[str]:
    assert SYSTEMD_ANALYZE is not None
    return subprocess.run(
        [SYSTEMD_ANALYZE, "--no-pager", *args],
        capture_output=True,
        text=True,
        timeout=60,
        check=False,
    )


def unit_entries(path: Path) -> list[tuple[str, str, str]]:
    """``(section, key, value)`` in file order; repeated keys stay separate entries."""
    entries: list[tuple[str, str, str]] = []
    section = ""
    pending = ""
    for raw in path.read_text().splitlines():
        line = pending + raw.strip()
        pending = ""
        if not line or line[0] in "#;":
            continue
        if line.endswith("\\"):
            pending = line[:-1] + " "
            continue
        if line.startswith("[") and line.endswith("]"):
            section = line[1:-1]
            continue
        key, sep, value = line.partition("=")
        assert sep, f"{path.name}: not a key=value line: {raw!r}"
        entries.append((section, key.strip(), value.strip()))
    return entries


def unit_values(key: str, section: str = "Service") -> list[str]:
    return [v for s, k, v in unit_entries(UNIT) if s == section and k == key]


def unit_value(key: str, section: str = "Service") -> str:
    values = unit_values(key, section)
    assert len(values) == 1, f"{key}= appears {len(values)} times in [{section}]"
    return values[0]


def timespan_seconds(text: str) -> float:
    """A systemd time span in seconds, parsed by systemd itself."""
    r = _analyze("timespan", text)
    assert r.returncode == 0, r.stderr
    m = re.search(r"μs:\s*(\d+)", r.stdout)
    assert m, r.stdout
    return int(m.group(1)) / 1e6


def hwconfig() -> dict[str, object]:
    data = yaml.safe_load(HWCONFIG.read_text())
    assert isinstance(data, dict)
    return data


# -- systemd-analyze ---------------------------------------------------------------


def _scratch_root(tmp: Path, *, with_binary: bool) -> Path:
    root = tmp / "root"
    for units in (Path("/usr/lib/systemd/system"), Path("/lib/systemd/system")):
        dest = root / units.relative_to("/")
        if units.is_dir() and not dest.exists():
            shutil.copytree(units, dest, symlinks=True)
    unit_dir = root / "etc/systemd/system"
    unit_dir.mkdir(parents=True)
    shutil.copyfile(UNIT, unit_dir / UNIT.name)
    assert (unit_dir / UNIT.name).read_bytes() == UNIT.read_bytes()
    if with_binary:
        exe = root / unit_value("ExecStart").split()[0].lstrip("/")
        exe.parent.mkdir(parents=True)
        exe.write_text("#!/bin/sh\nexit 0\n")
        exe.chmod(0o755)
    return root


@needs_analyze
def test_unit_verifies_without_a_single_warning(tmp_path: Path) -> None:
    root = _scratch_root(tmp_path, with_binary=True)
    r = _analyze("verify", f"--root={root}", UNIT.name)
    # Unknown keys and bad values are warnings with exit status 0: demand silence.
    assert (r.returncode, r.stdout, r.stderr) == (0, "", "")


@needs_analyze
def test_verify_checks_the_shipped_exec_start_path(tmp_path: Path) -> None:
    # The same tree without the stand-in binary: verify must object, naming
    # our ExecStart path, so the clean run above really checked our unit.
    root = _scratch_root(tmp_path, with_binary=False)
    r = _analyze("verify", f"--root={root}", UNIT.name)
    assert r.returncode != 0
    assert "/opt/orion-daemon/venv/bin/orion-daemon" in r.stderr


@needs_analyze
def test_security_exposure_is_at_most_two() -> None:
    r = _analyze("security", "--offline=true", os.fspath(UNIT))
    assert r.returncode == 0, r.stderr
    m = re.search(r"Overall exposure level for orion-daemon\.service:\s*([0-9.]+)", r.stdout)
    assert m, r.stdout
    exposure = float(m.group(1))
    print(f"systemd-analyze security --offline=true: overall exposure {exposure}")
    assert exposure <= MAX_EXPOSURE, r.stdout


# -- what the unit promises, against the code and the config ----------------------------


@pytest.mark.parametrize(
    ("key", "expected"),
    [
        ("Type", "notify"),
        ("NotifyAccess", "main"),
        ("Restart", "on-failure"),
        ("User", "orion"),
        ("Group", "orion"),
        ("RuntimeDirectory", "orion-daemon"),
        ("RuntimeDirectoryMode", "0750"),
        ("ConfigurationDirectory", "orion-daemon"),
        ("KillSignal", "SIGTERM"),
        ("UMask", "0007"),
        ("ProtectSystem", "strict"),
        ("PrivateDevices", "yes"),
        ("PrivateUsers", "yes"),
        ("NoNewPrivileges", "yes"),
        ("CapabilityBoundingSet", ""),
        ("AmbientCapabilities", ""),
        ("RestrictAddressFamilies", "AF_CAN AF_UNIX"),
        ("IPAddressDeny", "any"),
        ("MemoryDenyWriteExecute", "yes"),
        ("RestrictRealtime", "yes"),
    ],
)
def test_unit_setting(key: str, expected: str) -> None:
    assert unit_value(key) == expected


def test_no_dynamic_user_and_no_private_network() -> None:
    # A dynamic user has no stable group for operators; a private network
    # namespace would hide can0/can1.
    assert unit_values("DynamicUser") == []
    assert unit_values("PrivateNetwork") == []


def test_exec_start_runs_the_venv_entry_point_on_the_installed_config() -> None:
    argv = unit_value("ExecStart").split()
    assert argv[0] == "/opt/orion-daemon/venv/bin/orion-daemon"
    assert argv[1:] == ["--config", os.fspath(daemon_main.DEFAULT_CONFIG)]
    config_dir = Path("/etc") / unit_value("ConfigurationDirectory")
    assert daemon_main.DEFAULT_CONFIG.parent == config_dir
    # The installer copies hwconfig/ there: the named file must be in it.
    assert (REPO / "hwconfig" / daemon_main.DEFAULT_CONFIG.name).is_file()


def test_a_config_error_is_not_restarted_but_a_bus_error_is() -> None:
    prevent = unit_value("RestartPreventExitStatus").split()
    assert str(daemon_main.EXIT_CONFIG) in prevent
    assert str(daemon_main.EXIT_BUS) not in prevent
    assert str(daemon_main.EXIT_FAILURE) not in prevent


def test_control_socket_lives_in_the_runtime_directory() -> None:
    control = hwconfig()["control"]
    assert isinstance(control, dict)
    socket_path = Path(control["socket"])
    assert socket_path.parent == Path("/run") / unit_value("RuntimeDirectory")


@needs_analyze
def test_watchdog_leaves_the_command_task_room() -> None:
    watchdog = timespan_seconds(unit_value("WatchdogSec"))
    assert 0.5 <= watchdog <= 10.0
    tasks = hwconfig()["tasks"]
    assert isinstance(tasks, dict)
    tick = 1.0 / float(tasks["command_hz"])
    # WatchdogGate pings every interval/2 + at most one tick: keep that far
    # inside the interval.
    assert tick < watchdog / 4
    assert timespan_seconds(unit_value("TimeoutStopSec")) >= 1.0


# -- the daemon under the unit's sandbox ---------------------------------------------

# Runs in a child: load a seccomp filter like systemd's, optionally lock W^X,
# check the lock holds, then exec the daemon. Exit 97/98 = the sandbox failed
# to take effect (so a passing daemon would prove nothing).
_SANDBOX_RUNNER = r"""
import ctypes, json, mmap, os, sys
spec = json.loads(sys.argv[1])
if spec["mdwe"]:
    libc = ctypes.CDLL(None, use_errno=True)
    if libc.prctl(65, 1, 0, 0, 0) != 0:  # PR_SET_MDWE, PR_MDWE_REFUSE_EXEC_GAIN
        sys.exit(98)
    try:
        mmap.mmap(-1, 4096, prot=mmap.PROT_READ | mmap.PROT_WRITE | mmap.PROT_EXEC)
        sys.exit(98)
    except OSError:
        pass
if spec["allow"] is not None:
    lib = ctypes.CDLL(spec["libseccomp"], use_errno=True)
    lib.seccomp_init.restype = ctypes.c_void_p
    lib.seccomp_init.argtypes = [ctypes.c_uint32]
    lib.seccomp_rule_add.argtypes = [ctypes.c_void_p, ctypes.c_uint32, ctypes.c_int, ctypes.c_uint]
    lib.seccomp_load.argtypes = [ctypes.c_void_p]
    lib.seccomp_syscall_resolve_name.argtypes = [ctypes.c_char_p]
    ctx = lib.seccomp_init(spec["default_action"])
    for name in spec["allow"]:
        nr = lib.seccomp_syscall_resolve_name(name.encode())
        if nr >= 0:
            lib.seccomp_rule_add(ctx, 0x7FFF0000, nr, 0)  # SCMP_ACT_ALLOW
    if lib.seccomp_load(ctx) != 0:
        sys.exit(97)
    if spec["probe_eperm"]:
        try:
            os.setpriority(os.PRIO_PROCESS, 0, os.getpriority(os.PRIO_PROCESS, 0))
            sys.exit(97)  # setpriority (@resources) went through: no filter
        except PermissionError:
            pass
os.execv(sys.executable, [sys.executable, *spec["argv"]])
"""

_DAEMON_ARGV = ["-m", "orion_daemon.main", "--demo", "--duration", "1"]


def _syscall_group(name: str, cache: dict[str, set[str]]) -> set[str]:
    """Expand ``@group`` (recursively) or a plain syscall name, as systemd does."""
    if not name.startswith("@"):
        return {name}
    if name not in cache:
        r = _analyze("syscall-filter", name)
        assert r.returncode == 0, r.stderr
        names: set[str] = set()
        for line in r.stdout.splitlines()[1:]:
            line = line.strip()
            if line and not line.startswith("#"):
                names |= _syscall_group(line, cache)
        cache[name] = names
    return cache[name]


def unit_syscall_allow_list() -> list[str]:
    """The allow list the unit's SystemCallFilter= lines build, in their order."""
    cache: dict[str, set[str]] = {}
    allowed: set[str] = set()
    filters = unit_values("SystemCallFilter")
    assert filters, "the unit has no SystemCallFilter="
    assert not filters[0].startswith("~"), "expected an allow list first"
    for value in filters:
        deny = value.startswith("~")
        for item in value.removeprefix("~").split():
            names = _syscall_group(item.split(":")[0], cache)
            allowed = allowed - names if deny else allowed | names
    return sorted(allowed)


def _seccomp_default_action() -> int:
    values = unit_values("SystemCallErrorNumber")
    if not values:
        return 0x80000000  # SCMP_ACT_KILL_PROCESS: systemd's default
    number: int = getattr(errno, values[0])
    return 0x00050000 | number  # SCMP_ACT_ERRNO(number)


def _run_sandboxed(spec: Mapping[str, object]) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-c", _SANDBOX_RUNNER, json.dumps(spec)],
        capture_output=True,
        text=True,
        timeout=120,
        cwd=REPO,
        check=False,
    )


LIBSECCOMP = ctypes.util.find_library("seccomp")


@needs_analyze
@pytest.mark.skipif(
    LIBSECCOMP is None, reason="libseccomp not installed (apt-get install libseccomp2)"
)
@pytest.mark.skipif(sys.platform != "linux", reason="seccomp is Linux-only")
def test_daemon_runs_under_the_units_syscall_filter() -> None:
    spec = {
        "libseccomp": LIBSECCOMP,
        "allow": unit_syscall_allow_list(),
        "default_action": _seccomp_default_action(),
        "probe_eperm": bool(unit_values("SystemCallErrorNumber")),
        "mdwe": False,
        "argv": _DAEMON_ARGV,
    }
    r = _run_sandboxed(spec)
    assert r.returncode != 97, "the seccomp filter did not take effect"
    # -31 would be SIGSYS: a call the filter kills on (e.g. OpenBLAS's mbind()
    # without SystemCallErrorNumber=EPERM).
    assert r.returncode == 0, f"exit {r.returncode}\n{r.stderr[-2000:]}"


def _kernel_has_mdwe() -> bool:
    r = subprocess.run(
        [sys.executable, "-c", "import ctypes,sys; sys.exit(ctypes.CDLL(None).prctl(65,1,0,0,0))"],
        capture_output=True,
        check=False,
    )
    return r.returncode == 0


@pytest.mark.skipif(
    sys.platform != "linux" or not _kernel_has_mdwe(),
    reason="kernel without PR_SET_MDWE (Linux >= 6.3) to stand in for MemoryDenyWriteExecute=",
)
def test_daemon_runs_with_writable_executable_memory_refused() -> None:
    assert unit_value("MemoryDenyWriteExecute") == "yes"
    spec = {"allow": None, "mdwe": True, "probe_eperm": False, "argv": _DAEMON_ARGV}
    r = _run_sandboxed(spec)
    assert r.returncode != 98, "PR_SET_MDWE did not take effect"
    assert r.returncode == 0, f"exit {r.returncode}\n{r.stderr[-2000:]}"


# -- networkd files -----------------------------------------------------------------


def _network(path: Path) -> configparser.ConfigParser:
    cp = configparser.ConfigParser(strict=True, interpolation=None, comment_prefixes=("#", ";"))
    cp.optionxform = str  # type: ignore[assignment,method-assign]
    cp.read_string(path.read_text(), source=path.name)
    return cp


def _socketcan_bitrates() -> dict[str, int]:
    can = hwconfig()["can"]
    assert isinstance(can, dict)
    return {
        b["channel"]: int(b["bitrate"])
        for b in can["buses"].values()
        if b["interface"] == "socketcan"
    }


def test_every_socketcan_bus_has_a_network_file() -> None:
    names = {_network(p)["Match"]["Name"] for p in NETWORK_FILES}
    assert names == set(_socketcan_bitrates())


@pytest.mark.parametrize("path", NETWORK_FILES, ids=lambda p: p.name)
def test_network_file_bitrate_matches_the_config(path: Path) -> None:
    cp = _network(path)
    name = cp["Match"]["Name"]
    assert re.fullmatch(r"can\d+", name)
    assert int(cp["CAN"]["BitRate"]) == _socketcan_bitrates()[name]


@needs_analyze
@pytest.mark.parametrize("path", NETWORK_FILES, ids=lambda p: p.name)
def test_network_file_restart_sec_is_a_time_span(path: Path) -> None:
    assert 0.0 < timespan_seconds(_network(path)["CAN"]["RestartSec"]) <= 5.0


@pytest.mark.skipif(NETWORKD is None, reason="systemd-networkd not installed")
@pytest.mark.parametrize("path", NETWORK_FILES, ids=lambda p: p.name)
def test_network_file_uses_only_keys_networkd_knows(path: Path) -> None:
    # networkd's directive table (gperf) is compiled into its binary as
    # "Section.Key" strings: an unknown or misspelt key is not among them.
    assert NETWORKD is not None
    known = set(re.findall(rb"[A-Z][A-Za-z]+\.[A-Z][A-Za-z0-9]+", NETWORKD.read_bytes()))
    cp = _network(path)
    used = {f"{s}.{k}".encode() for s in cp.sections() for k in cp[s]}
    assert used, path
    assert used <= known, used - known


# -- install / uninstall scripts ---------------------------------------------------

INSTALL = REPO / "tools" / "install-service.sh"
UNINSTALL = REPO / "tools" / "uninstall-service.sh"


def _plan(script: Path, *args: str) -> tuple[subprocess.CompletedProcess[str], list[str]]:
    """Run a script with --dry-run; return the result and its planned commands."""
    r = subprocess.run(
        ["bash", os.fspath(script), "--dry-run", *args],
        capture_output=True,
        text=True,
        timeout=60,
        check=False,
    )
    commands = [line[2:] for line in r.stdout.splitlines() if line.startswith("+ ")]
    return r, commands


@pytest.mark.parametrize("script", [INSTALL, UNINSTALL], ids=lambda p: p.name)
def test_script_parses(script: Path) -> None:
    r = subprocess.run(
        ["bash", "-n", os.fspath(script)], capture_output=True, text=True, check=False
    )
    assert r.returncode == 0, r.stderr
    assert script.read_text().splitlines()[0] == "#!/usr/bin/env bash"
    assert "set -euo pipefail" in script.read_text()
    assert os.access(script, os.X_OK)


@pytest.mark.skipif(shutil.which("shellcheck") is None, reason="shellcheck not installed")
@pytest.mark.parametrize("script", [INSTALL, UNINSTALL], ids=lambda p: p.name)
def test_script_passes_shellcheck(script: Path) -> None:
    r = subprocess.run(
        ["shellcheck", os.fspath(script)], capture_output=True, text=True, check=False
    )
    assert r.returncode == 0, r.stdout


def test_install_plan_puts_the_files_where_the_unit_expects_them() -> None:
    r, plan = _plan(INSTALL, "--python", sys.executable, "--source", os.fspath(REPO))
    assert r.returncode == 0, r.stderr
    exec_start = unit_value("ExecStart").split()
    venv_python = Path(exec_start[0]).with_name("python")
    assert f"{venv_python} -m pip install --disable-pip-version-check --upgrade {REPO}" in plan
    # The installed config is checked with exactly the unit's command line.
    check = ["runuser", "-u", "orion", "--", exec_start[0], "--check", *exec_start[1:]]
    assert " ".join(check) in plan
    assert (
        f"install -m 0644 -o root -g root {REPO}/systemd/orion-daemon.service "
        "/etc/systemd/system/orion-daemon.service"
    ) in plan
    config_dir = Path("/etc") / unit_value("ConfigurationDirectory")
    if not (config_dir / daemon_main.DEFAULT_CONFIG.name).exists():
        assert (
            f"install -m 0640 -o root -g orion {REPO}/hwconfig/{daemon_main.DEFAULT_CONFIG.name} "
            f"{config_dir / daemon_main.DEFAULT_CONFIG.name}"
        ) in plan
    assert plan[-3:] == [
        "systemctl daemon-reload",
        "systemctl enable orion-daemon.service",
        "systemctl restart orion-daemon.service",
    ]
    assert not any("network" in c for c in plan)


def test_install_plan_options() -> None:
    r, plan = _plan(INSTALL, "--python", sys.executable, "--networkd", "--no-start")
    assert r.returncode == 0, r.stderr
    for name in ("80-orion-can0.network", "80-orion-can1.network"):
        assert (
            f"install -m 0644 -o root -g root {REPO}/systemd/{name} /etc/systemd/network/{name}"
            in plan
        )
    assert "systemctl enable systemd-networkd.service" in plan
    assert "systemctl restart orion-daemon.service" not in plan
    assert "systemctl enable orion-daemon.service" in plan


def test_a_dry_run_changes_nothing() -> None:
    if Path("/opt/orion-daemon").exists():
        pytest.skip("/opt/orion-daemon exists on this machine")
    r, plan = _plan(INSTALL, "--python", sys.executable)
    assert r.returncode == 0, r.stderr
    assert any(c.startswith("install -d -m 0755 -o root -g root /opt/orion-daemon") for c in plan)
    assert not Path("/opt/orion-daemon").exists()


def test_install_rejects_an_unknown_option() -> None:
    r, plan = _plan(INSTALL, "--python", sys.executable, "--frobnicate")
    assert r.returncode != 0
    assert "unknown option: --frobnicate" in r.stderr
    assert plan == []


@pytest.mark.skipif(shutil.which("systemctl") is None, reason="systemctl not installed")
def test_uninstall_plan() -> None:
    r, plan = _plan(UNINSTALL)
    assert r.returncode == 0, r.stderr
    assert plan[0] == "systemctl disable --now orion-daemon.service"
    assert not any("userdel" in c or "/etc/orion-daemon" in c for c in plan)
    r, plan = _plan(UNINSTALL, "--purge")
    assert r.returncode == 0, r.stderr
    if Path("/etc/orion-daemon").exists():
        assert "rm -rf -- /etc/orion-daemon" in plan
