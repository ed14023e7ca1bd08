#!/usr/bin/env bash
# Remove the orion-daemon service installed by tools/install-service.sh.
#
#   sudo tools/uninstall-service.sh [--purge] [--dry-run]
#
# Always: stop and disable the service, remove its unit and /opt/orion-daemon
# (the venv and docs). With --purge also the configuration in /etc/orion-daemon,
# the networkd files for can0/can1, and the `orion` user and group (which ends
# every operator's membership). Without --purge a later install finds the
# site's configuration where it left it.

set -euo pipefail

readonly SERVICE=orion-daemon
readonly SERVICE_USER=orion
readonly SERVICE_GROUP=orion
readonly PREFIX=/opt/orion-daemon
readonly CONFIG_DIR=/etc/orion-daemon
readonly UNIT_FILE=/etc/systemd/system/$SERVICE.service
readonly NETWORK_DIR=/etc/systemd/network

PURGE=0
DRY_RUN=0

usage() {
    cat <<USAGE
usage: $(basename "$0") [--purge] [--dry-run]

  --purge     also remove $CONFIG_DIR, the can0/can1 networkd files and user/group $SERVICE_USER
  --dry-run   print what would be done; change nothing
USAGE
}

die() {
    echo "uninstall-service: error: $*" >&2
    exit 1
}

note() {
    echo "uninstall-service: $*"
}

run() {
    printf '+'
    printf ' %q' "$@"
    printf '\n'
    if [[ $DRY_RUN -eq 0 ]]; then
        "$@"
    fi
}

while [[ $# -gt 0 ]]; do
    case $1 in
        --purge) PURGE=1; shift ;;
        --dry-run) DRY_RUN=1; shift ;;
        -h | --help) usage; exit 0 ;;
        *) usage >&2; die "unknown option: $1" ;;
    esac
done

if [[ $DRY_RUN -eq 0 ]]; then
    [[ $(id -u) -eq 0 ]] || die "run as root (sudo $0 ...), or try --dry-run"
fi
[[ $DRY_RUN -eq 1 ]] && note "dry run: nothing below is executed"

have_systemctl=0
command -v systemctl >/dev/null && have_systemctl=1
# A running systemd (sd_booted(3)); a dry run plans for one.
systemd_running=0
if [[ $have_systemctl -eq 1 && ($DRY_RUN -eq 1 || -d /run/systemd/system) ]]; then
    systemd_running=1
fi

# SIGTERM: the daemon holds the arm at its last command and closes the buses.
if [[ $systemd_running -eq 1 ]]; then
    if [[ $DRY_RUN -eq 1 ]] || systemctl cat "$SERVICE.service" >/dev/null 2>&1; then
        run systemctl disable --now "$SERVICE.service"
    else
        note "$SERVICE.service is not known to systemd"
    fi
elif [[ $have_systemctl -eq 1 && -e $UNIT_FILE ]]; then
    run systemctl disable "$SERVICE.service"
fi
if [[ -e $UNIT_FILE ]]; then
    run rm -f -- "$UNIT_FILE"
fi
if [[ $systemd_running -eq 1 ]]; then
    run systemctl daemon-reload
    # Forget a failed state so `systemctl --failed` does not list a removed unit.
    if [[ $DRY_RUN -eq 1 ]]; then
        run systemctl reset-failed "$SERVICE.service"
    else
        systemctl reset-failed "$SERVICE.service" 2>/dev/null || true
    fi
fi
if [[ -e $PREFIX ]]; then
    run rm -rf -- "$PREFIX"
else
    note "$PREFIX is already gone"
fi

if [[ $PURGE -eq 0 ]]; then
    note "kept $CONFIG_DIR, networkd files and user $SERVICE_USER (remove them with --purge)"
    exit 0
fi

if [[ -e $CONFIG_DIR ]]; then
    run rm -rf -- "$CONFIG_DIR"
fi
removed_network=0
for f in "$NETWORK_DIR"/80-orion-can*.network; do
    [[ -e $f ]] || continue
    run rm -f -- "$f"
    removed_network=1
done
if [[ $removed_network -eq 1 && $systemd_running -eq 1 ]] \
    && systemctl is-active --quiet systemd-networkd.service 2>/dev/null; then
    run networkctl reload
fi
if getent passwd "$SERVICE_USER" >/dev/null; then
    run userdel "$SERVICE_USER"
fi
if getent group "$SERVICE_GROUP" >/dev/null; then
    run groupdel "$SERVICE_GROUP"
fi
note "purged"
