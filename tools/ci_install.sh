#!/usr/bin/env bash
# Installs the system packages that CI and the vcan tier need (Debian/Ubuntu, as root).
#
#   can-utils        candump/cansend/cangen for the vcan tier
#   systemd          systemd-analyze verify for the unit files
#   iproute2, kmod   `ip link add ... type vcan`, `modprobe vcan`
#   coreutils        stdbuf (line-buffered candump)
#   shellcheck       lints the service install/uninstall scripts (tests/test_systemd_unit.py)
#   qemu-system-*, linux-image-*, busybox-static
#                    the virtme-ng guest that runs the tier where the host kernel has no vcan
#
# Idempotent: packages already installed are not touched and apt is not called at all
# when nothing is missing. Quiet: apt's output goes to a log printed only on failure.
# Bounded: every apt step has a timeout (CI_INSTALL_TIMEOUT seconds each, default 900).
set -euo pipefail

step_timeout="${CI_INSTALL_TIMEOUT:-900}"

packages=(can-utils systemd iproute2 kmod coreutils busybox-static shellcheck)
case "$(dpkg --print-architecture 2>/dev/null || echo unknown)" in
    amd64) packages+=(qemu-system-x86 linux-image-amd64) ;;
    arm64) packages+=(qemu-system-arm linux-image-arm64) ;;
    *) echo "ci_install: no guest kernel package for this architecture; the vcan tier needs a host with vcan" ;;
esac

if ! command -v apt-get >/dev/null 2>&1; then
    echo "ci_install: apt-get not found; install by hand: ${packages[*]}" >&2
    exit 1
fi

missing=()
for package in "${packages[@]}"; do
    status="$(dpkg-query -W -f='${db:Status-Status}' "$package" 2>/dev/null || true)"
    if [[ "$status" != "installed" ]]; then
        missing+=("$package")
    fi
done

if [[ ${#missing[@]} -eq 0 ]]; then
    echo "ci_install: all ${#packages[@]} system packages already installed"
    exit 0
fi

if [[ "$(id -u)" -ne 0 ]]; then
    echo "ci_install: missing ${missing[*]}; run as root (or: sudo apt-get install ${missing[*]})" >&2
    exit 1
fi

log="$(mktemp -t ci-install.XXXXXX.log)"
run() {
    if ! timeout "$step_timeout" "$@" >>"$log" 2>&1; then
        echo "ci_install: failed (or took over ${step_timeout} s): $*" >&2
        tail -n 60 "$log" >&2
        exit 1
    fi
}

export DEBIAN_FRONTEND=noninteractive
# The guest boots the kernel with virtme-ng's own initramfs; building Debian's is wasted time.
export INITRD=No
started=$SECONDS
echo "ci_install: installing ${missing[*]}"
run apt-get update -qq
# No recommends: qemu would pull a GUI stack and the kernel firmware blobs, none of which
# a headless guest uses. The guest does not use the distribution's initramfs either.
run apt-get install -y -qq --no-install-recommends "${missing[@]}"
echo "ci_install: done in $((SECONDS - started)) s"
rm -f "$log"
