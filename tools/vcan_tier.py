"""Run the real-SocketCAN test tier (``pytest -m vcan tests/vcan``) wherever it can run.

Usage: ``python tools/vcan_tier.py [pytest args...]`` with the project venv's python.

1. The host kernel has vcan (an AF_CAN socket opens and vcan0/vcan1 exist or can be
   created): vcan0 and vcan1 are brought up and the tier runs directly.
2. Otherwise, when virtme-ng (``vng``), QEMU and a ``/boot/vmlinuz-*`` kernel with vcan
   are present: a throwaway guest boots that kernel on the host's own filesystem
   (read-only), creates vcan0/vcan1 and runs the tier with this same python.
3. Otherwise one line ``vcan tier skipped: <why>`` is printed and the exit code is 0.

The exit code is pytest's; 124 means the guest did not finish in time, 125 that it
failed to boot or to set up the vcan links. Settings (environment variables):

    VCAN_TIER_MODE          auto (default) | host | guest: force one path
    VCAN_TIER_TIMEOUT       seconds for boot plus tier (default 1200)
    VCAN_TIER_BOOT_TIMEOUT  seconds until the guest must be up (default 300)
    VCAN_TIER_KERNEL        guest kernel image (default: newest /boot/vmlinuz-* with vcan)
    VCAN_TIER_MEMORY        guest memory (default 2G)
    VCAN_TIER_CPUS          guest CPUs (default 2)
    VCAN_TIER_KVM           1 to let the guest use KVM (default 0: TCG, always works)
    VCAN_TIER_PROFILE       rate profile of tests/vcan/test_e2e.py: shipped | tcg-guest
                            (default: tcg-guest in the guest, shipped on a host with vcan)
    VCAN_TIER_RESULTS       folder kept for the guest's console log and JUnit XML
                            (default: a temporary folder, removed after a green run)
"""

from __future__ import annotations

import contextlib
import os
import platform
import re
import shlex
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import IO

REPO = Path(__file__).resolve().parent.parent
CHANNELS = ("vcan0", "vcan1")
TIER_PATH = "tests/vcan"

EXIT_TIMEOUT = 124
EXIT_BOOT_FAILURE = 125
# Exit code of the guest script when the vcan links cannot be made; outside pytest's 0..5.
GUEST_SETUP_FAILED = 90

MARK_UP = "VCAN-TIER-GUEST-UP"
MARK_SETUP = "VCAN-TIER-SETUP-DONE"
MARK_DONE = "VCAN-TIER-DONE"

CONSOLE_TAIL_LINES = 200
SYSTEM_PATH = "/usr/local/sbin:/usr/local/bin:/usr/sbin:/usr/bin:/sbin:/bin"


#: The tests' measured figures, one JSON object per line (tests/vcan/test_e2e.py).
FIGURES_FILE = "figures.jsonl"


def log(message: str) -> None:
    print(f"vcan tier: {message}", flush=True)


def env_float(name: str, default: float) -> float:
    raw = os.environ.get(name, "")
    if not raw:
        return default
    try:
        value = float(raw)
    except ValueError:
        raise SystemExit(f"vcan tier: {name}={raw!r} is not a number of seconds") from None
    if value <= 0:
        raise SystemExit(f"vcan tier: {name}={raw!r} must be positive")
    return value


def venv_bin() -> Path:
    # Not resolved: a venv's python is a symlink, and the venv is its folder, not the target.
    return Path(sys.executable).parent


def pytest_base_args() -> list[str]:
    return [sys.executable, "-m", "pytest", "-m", "vcan", TIER_PATH]


# --------------------------------------------------------------------------- host path


def af_can_available() -> bool:
    try:
        sock = socket.socket(socket.AF_CAN, socket.SOCK_RAW, socket.CAN_RAW)
    except (AttributeError, OSError):
        return False
    sock.close()
    return True


def link_exists(name: str) -> bool:
    return Path("/sys/class/net", name).exists()


def run_quiet(argv: Sequence[str], timeout: float = 30.0) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        list(argv),
        capture_output=True,
        text=True,
        timeout=timeout,
        check=False,
        stdin=subprocess.DEVNULL,
    )


def prepare_host_links() -> tuple[list[str], str]:
    """Bring vcan0/vcan1 up on this host. Returns (links created here, reason if impossible)."""
    if not af_can_available():
        return [], "host kernel has no AF_CAN sockets"
    if shutil.which("ip") is None:
        return [], "no `ip` command (iproute2) on this host"
    created: list[str] = []
    missing = [name for name in CHANNELS if not link_exists(name)]
    if missing and shutil.which("modprobe"):
        run_quiet(["modprobe", "vcan"])
    for name in missing:
        result = run_quiet(["ip", "link", "add", "dev", name, "type", "vcan"])
        if result.returncode != 0:
            remove_host_links(created)
            return [], f"`ip link add dev {name} type vcan` failed: {result.stderr.strip()}"
        created.append(name)
    for name in CHANNELS:
        result = run_quiet(["ip", "link", "set", "up", name])
        if result.returncode != 0:
            remove_host_links(created)
            return [], f"`ip link set up {name}` failed: {result.stderr.strip()}"
    return created, ""


def print_figures(path: Path) -> None:
    """Print the figures the tier's tests measured (``VCAN_TIER_FIGURES``, JSON lines)."""
    try:
        lines = path.read_text(encoding="utf-8").splitlines()
    except OSError:
        return
    for line in lines:
        log(f"figures {line}")


def remove_host_links(names: Sequence[str]) -> None:
    for name in names:
        run_quiet(["ip", "link", "delete", name])


def run_on_host(pytest_args: Sequence[str], created: Sequence[str]) -> int:
    timeout = env_float("VCAN_TIER_TIMEOUT", 1200.0)
    log(f"host kernel has vcan; running on {', '.join(CHANNELS)} directly")
    started = time.monotonic()
    figures = Path(tempfile.mkdtemp(prefix="vcan-tier-")) / FIGURES_FILE
    env = {**os.environ, "VCAN_TIER_FIGURES": str(figures)}
    try:
        proc = subprocess.Popen(
            [*pytest_base_args(), *pytest_args], cwd=REPO, env=env, stdin=subprocess.DEVNULL
        )
        try:
            code = proc.wait(timeout=timeout)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()
            log(f"tier did not finish within {timeout:.0f} s")
            return EXIT_TIMEOUT
    finally:
        remove_host_links(created)
        print_figures(figures)
        shutil.rmtree(figures.parent, ignore_errors=True)
    log(f"tier took {time.monotonic() - started:.1f} s (pytest exit {code})")
    return code


# -------------------------------------------------------------------------- guest path


@dataclass(frozen=True)
class GuestTools:
    vng: Path
    qemu: Path
    kernel: Path


def kernel_version_key(path: Path) -> list[int | str]:
    parts = re.split(r"(\d+)", path.name.removeprefix("vmlinuz-"))
    return [int(part) if part.isdigit() else part for part in parts]


def kernel_has_vcan(kernel: Path) -> bool:
    release = kernel.name.removeprefix("vmlinuz-")
    config = kernel.with_name(f"config-{release}")
    if config.is_file():
        text = config.read_text(errors="replace")
        if "CONFIG_CAN_VCAN=y" in text:
            return True
        if "CONFIG_CAN_VCAN=m" not in text:
            return False
    module_dir = Path("/lib/modules", release, "kernel/drivers/net/can")
    return module_dir.is_dir() and any(module_dir.glob("vcan.ko*"))


def find_guest_tools() -> tuple[GuestTools | None, str]:
    search_path = os.pathsep.join([str(venv_bin()), os.environ.get("PATH", "")])
    vng = shutil.which("vng", path=search_path)
    if vng is None:
        return None, f"no virtme-ng `vng` next to {sys.executable} or on PATH"
    if shutil.which("virtme-run", path=search_path) is None:
        return None, "virtme-ng is incomplete: no `virtme-run`"
    qemu_name = f"qemu-system-{platform.machine()}"
    qemu = shutil.which(qemu_name)
    if qemu is None:
        return None, f"no {qemu_name} (Debian package qemu-system-x86)"
    override = os.environ.get("VCAN_TIER_KERNEL", "")
    if override:
        candidates = [Path(override)]
    else:
        candidates = sorted(Path("/boot").glob("vmlinuz-*"), key=kernel_version_key, reverse=True)
    if not candidates:
        return None, "no guest kernel /boot/vmlinuz-* (Debian package linux-image-amd64)"
    readable = [path for path in candidates if path.is_file() and os.access(path, os.R_OK)]
    if not readable:
        return None, f"guest kernel not readable: {', '.join(map(str, candidates))}"
    with_vcan = [path for path in readable if kernel_has_vcan(path)]
    if not with_vcan:
        return None, f"no guest kernel with vcan among {', '.join(map(str, readable))}"
    return GuestTools(vng=Path(vng), qemu=Path(qemu), kernel=with_vcan[0]), ""


def cached_exports(results: Path) -> list[tuple[str, Path]]:
    """Folders re-exported to the guest as extra 9p shares that it mounts with cache=loose.

    virtme-ng's root share is uncached, so every import stats and reads over 9p; under
    TCG that made `import can` take ~20 s. The tree, the venv and the base python are
    read-only for the run, so a loose cache is safe and cuts python start-up by 2-4x.
    """
    candidates = sorted({REPO, Path(sys.prefix).resolve(), Path(sys.base_prefix).resolve()})
    exports: list[Path] = []
    for path in candidates:
        if any(path.is_relative_to(kept) for kept in exports):
            continue
        if results.is_relative_to(path):
            # Mounting over it would hide the results share that vng mounted at boot.
            continue
        exports.append(path)
    return [(f"vcantiercache{index}", path) for index, path in enumerate(exports)]


def guest_script(
    results: Path, pytest_args: Sequence[str], exports: Sequence[tuple[str, Path]]
) -> str:
    """The script the guest runs as root; the tree is read-only, results/ and /tmp are not."""
    quoted_pytest = shlex.join(
        [
            *pytest_base_args(),
            "-p",
            "no:cacheprovider",
            # Its import alone costs ~20 s under TCG, and the tier has no property tests.
            "-p",
            "no:hypothesispytest",
            f"--junitxml={results / 'junit.xml'}",
            *pytest_args,
        ]
    )
    passed_env = {
        "CI": os.environ.get("CI", ""),
        "PYTHONDONTWRITEBYTECODE": "1",
        "PYTHONUNBUFFERED": "1",
        "VCAN_TIER_IN_GUEST": "1",
        "VCAN_TIER_FIGURES": str(results / FIGURES_FILE),
        # tests/vcan/test_e2e.py's rate profile (empty: tcg-guest in the guest).
        "VCAN_TIER_PROFILE": os.environ.get("VCAN_TIER_PROFILE", ""),
        "MPLBACKEND": "Agg",
        "TMPDIR": "/tmp",
        # /root is read-only in the guest; anything that writes under $HOME goes here.
        "HOME": "/tmp/vcan-tier-home",
        "XDG_CACHE_HOME": "/tmp/vcan-tier-home/.cache",
    }
    env_lines = "\n".join(f"export {key}={shlex.quote(value)}" for key, value in passed_env.items())
    links = " ".join(CHANNELS)
    mount_options = "ro,trans=virtio,version=9p2000.L,msize=512000,access=any,cache=loose"
    mounts = "\n".join(
        f"mount -t 9p -o {mount_options} {tag} {shlex.quote(str(path))}"
        f" || echo 'vcan tier: {tag} not mounted; {path} stays uncached'"
        for tag, path in exports
    )
    return f"""#!/bin/bash
set -u
echo "{MARK_UP} $(date +%s.%N)"
# Kernel messages would interleave with the test output on the console.
dmesg -n 1 2>/dev/null || true
{env_lines}
export PATH={shlex.quote(str(venv_bin()))}:{SYSTEM_PATH}
mkdir -p "$HOME"
{mounts}
modprobe vcan 2>/dev/null || true
for link in {links}; do
    ip link add dev "$link" type vcan || exit {GUEST_SETUP_FAILED}
    ip link set up "$link" || exit {GUEST_SETUP_FAILED}
done
echo "{MARK_SETUP} $(date +%s.%N)"
cd {shlex.quote(str(REPO))} || exit {GUEST_SETUP_FAILED}
{quoted_pytest}
rc=$?
echo "$rc" > {shlex.quote(str(results / "pytest.rc"))}
echo "{MARK_DONE} rc=$rc $(date +%s.%N)"
exit "$rc"
"""


def vng_command(
    tools: GuestTools, results: Path, script: Path, exports: Sequence[tuple[str, Path]]
) -> list[str]:
    command = [
        str(tools.vng),
        "--run",
        str(tools.kernel),
        "--user",
        "root",
        "--cwd",
        str(REPO),
        "--rwdir",
        str(results),
        "--memory",
        os.environ.get("VCAN_TIER_MEMORY", "2G"),
        "--cpus",
        os.environ.get("VCAN_TIER_CPUS", "2"),
        "--qemu",
        str(tools.qemu),
        # Boot messages go to the console log, shown when the guest fails.
        "--verbose",
        "--exec",
        f"bash {shlex.quote(str(script))}",
    ]
    for tag, path in exports:
        fsdev = f"local,id={tag},path={path},security_model=none,readonly=on,multidevs=remap"
        device = f"-device virtio-9p-pci,fsdev={tag},mount_tag={tag}"
        # One `=`-joined argument: vng's argparse reads a separate "-fsdev ..." as a flag.
        command[-2:-2] = [f"--qemu-opts=-fsdev {fsdev} {device}"]
    if os.environ.get("VCAN_TIER_KVM", "0") != "1":
        # Nested KVM may be offered and still hang the guest; TCG is slower but sure.
        command.insert(1, "--disable-kvm")
    return command


class ConsoleReader:
    """Copies the guest's console to a log file, echoing the tier's own lines live."""

    def __init__(self, stream: IO[str], log_path: Path) -> None:
        self._stream = stream
        self._log_path = log_path
        self._lock = threading.Lock()
        self.up_at: float | None = None
        self.setup_at: float | None = None
        self.done_at: float | None = None
        self.thread = threading.Thread(target=self._run, name="vcan-tier-console", daemon=True)
        self.up_event = threading.Event()

    def start(self) -> None:
        self.thread.start()

    def _run(self) -> None:
        with self._log_path.open("w", encoding="utf-8") as log_file:
            for raw_line in self._stream:
                now = time.monotonic()
                line = raw_line.rstrip("\r\n")
                log_file.write(line + "\n")
                log_file.flush()
                self._handle(line, now)

    def _handle(self, line: str, now: float) -> None:
        with self._lock:
            if line.startswith(MARK_UP) and self.up_at is None:
                self.up_at = now
                self.up_event.set()
                return
            if line.startswith(MARK_SETUP) and self.setup_at is None:
                self.setup_at = now
                return
            if line.startswith(MARK_DONE) and self.done_at is None:
                self.done_at = now
                return
            if self.up_at is not None and self.done_at is None:
                print(line, flush=True)

    def tail(self, count: int) -> list[str]:
        lines = self._log_path.read_text(encoding="utf-8", errors="replace").splitlines()
        return lines[-count:]


def signal_group(pgid: int, sig: signal.Signals) -> None:
    with contextlib.suppress(ProcessLookupError):
        os.killpg(pgid, sig)


def group_alive(pgid: int) -> bool:
    try:
        os.killpg(pgid, 0)
    except ProcessLookupError:
        return False
    return True


def stop_process_group(proc: subprocess.Popen[str]) -> None:
    """End vng and anything left in its session (it was started in a new one): TERM, then KILL."""
    pgid = proc.pid
    if proc.poll() is None:
        signal_group(pgid, signal.SIGTERM)
        with contextlib.suppress(subprocess.TimeoutExpired):
            proc.wait(timeout=10.0)
    if group_alive(pgid):
        signal_group(pgid, signal.SIGTERM)
        deadline = time.monotonic() + 5.0
        while time.monotonic() < deadline and group_alive(pgid):
            time.sleep(0.1)
    if group_alive(pgid) or proc.poll() is None:
        signal_group(pgid, signal.SIGKILL)
        proc.wait()


def read_guest_rc(results: Path) -> int | None:
    rc_file = results / "pytest.rc"
    try:
        return int(rc_file.read_text().strip())
    except (OSError, ValueError):
        return None


def run_in_guest(tools: GuestTools, pytest_args: Sequence[str]) -> int:
    total_timeout = env_float("VCAN_TIER_TIMEOUT", 1200.0)
    boot_timeout = min(env_float("VCAN_TIER_BOOT_TIMEOUT", 300.0), total_timeout)
    kept = os.environ.get("VCAN_TIER_RESULTS", "")
    if kept:
        results = Path(kept).resolve()
        results.mkdir(parents=True, exist_ok=True)
        for stale in ("pytest.rc", "junit.xml", "console.log", FIGURES_FILE):
            (results / stale).unlink(missing_ok=True)
    else:
        results = Path(tempfile.mkdtemp(prefix="vcan-tier-"))
    exports = cached_exports(results)
    script = results / "guest.sh"
    script.write_text(guest_script(results, pytest_args, exports), encoding="utf-8")
    console_log = results / "console.log"
    command = vng_command(tools, results, script, exports)
    env = dict(os.environ)
    env["PATH"] = os.pathsep.join([str(venv_bin()), env.get("PATH", "")])
    log(f"host kernel has no vcan; booting {tools.kernel} in a guest (virtme-ng)")

    started = time.monotonic()
    proc = subprocess.Popen(
        command,
        cwd=REPO,
        env=env,
        stdin=subprocess.DEVNULL,
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
        errors="replace",
        start_new_session=True,
    )
    assert proc.stdout is not None
    console = ConsoleReader(proc.stdout, console_log)
    console.start()

    failure = ""
    vng_code: int | None = None
    boot_deadline = started + boot_timeout
    while not console.up_event.wait(timeout=0.2):
        if proc.poll() is not None or time.monotonic() >= boot_deadline:
            break
    if not console.up_event.is_set() and proc.poll() is None:
        failure = f"guest did not come up within {boot_timeout:.0f} s"
    else:
        remaining = total_timeout - (time.monotonic() - started)
        try:
            vng_code = proc.wait(timeout=max(remaining, 0.0))
        except subprocess.TimeoutExpired:
            failure = f"guest did not finish within {total_timeout:.0f} s"
    # After a normal exit this only ends helpers that vng may have left holding the pipe.
    stop_process_group(proc)
    console.thread.join(timeout=10.0)
    finished = time.monotonic()

    if console.up_at is not None:
        log(f"guest boot took {console.up_at - started:.1f} s")
        tier_end = console.done_at if console.done_at is not None else finished
        tier_start = console.setup_at if console.setup_at is not None else console.up_at
        log(f"tier took {tier_end - tier_start:.1f} s in the guest")
    log(f"guest total {finished - started:.1f} s")

    print_figures(results / FIGURES_FILE)
    guest_rc = read_guest_rc(results)
    if failure:
        code = EXIT_TIMEOUT
    elif guest_rc is not None:
        code = guest_rc
    elif console.up_at is None:
        failure = f"guest failed to boot (vng exit {vng_code})"
        code = EXIT_BOOT_FAILURE
    elif vng_code == GUEST_SETUP_FAILED or console.setup_at is None:
        failure = f"guest could not create {', '.join(CHANNELS)} (vng exit {vng_code})"
        code = EXIT_BOOT_FAILURE
    else:
        failure = f"guest ended without a pytest result (vng exit {vng_code})"
        code = EXIT_BOOT_FAILURE

    if failure:
        log(failure)
        tail = console.tail(CONSOLE_TAIL_LINES)
        print(f"----- guest console (last {len(tail)} lines of {console_log}) -----")
        print("\n".join(tail))
        print("----- end of guest console -----", flush=True)
        log(f"console log and results kept in {results}")
    elif code != 0:
        # pytest's own report was already shown live; the full console is on disk.
        log(f"pytest exit {code}; console log and JUnit XML kept in {results}")
    elif not kept:
        shutil.rmtree(results, ignore_errors=True)
    return code


# ---------------------------------------------------------------------------- main


def main(argv: Sequence[str]) -> int:
    pytest_args = list(argv)
    mode = os.environ.get("VCAN_TIER_MODE", "auto")
    if mode not in {"auto", "host", "guest"}:
        raise SystemExit(f"vcan tier: VCAN_TIER_MODE={mode!r}, expected auto, host or guest")

    host_reason = "VCAN_TIER_MODE=guest"
    if mode in {"auto", "host"}:
        created, host_reason = prepare_host_links()
        if not host_reason:
            return run_on_host(pytest_args, created)
        if mode == "host":
            print(f"vcan tier skipped: {host_reason}", flush=True)
            return 0

    if os.environ.get("VCAN_TIER_IN_GUEST") == "1":
        print(f"vcan tier skipped: {host_reason}, and already inside a guest", flush=True)
        return 0
    tools, guest_reason = find_guest_tools()
    if tools is None:
        print(f"vcan tier skipped: {host_reason}; {guest_reason}", flush=True)
        return 0
    return run_in_guest(tools, pytest_args)


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
