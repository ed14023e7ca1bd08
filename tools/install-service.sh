#!/usr/bin/env bash
# Install orion-daemon as a systemd service on the ROV's topside computer.
#
#   sudo tools/install-service.sh [options]
#
# What it does (docs/service.md explains each step), safe to run again for an
# upgrade:
#   1. system group and user `orion` (no home, no login shell); --operator
#      USER adds a human account to the group so it may use the control socket
#   2. a virtualenv at /opt/orion-daemon/venv with this checkout pip-installed
#   3. hwconfig/ copied to /etc/orion-daemon/ (root:orion, 0640), never
#      overwriting a file that is already there unless --overwrite-config
#   4. `orion-daemon --check` on the installed config, as user orion
#   5. the unit to /etc/systemd/system/, and with --networkd the can0/can1
#      .network files to /etc/systemd/network/
#   6. systemctl daemon-reload, enable, and (unless --no-start) restart
#
# --dry-run prints every command that would change the system and runs none.

set -euo pipefail

readonly SERVICE=orion-daemon
readonly SERVICE_USER=orion
readonly SERVICE_GROUP=orion
readonly PREFIX=/opt/orion-daemon
readonly VENV=$PREFIX/venv
readonly CONFIG_DIR=/etc/orion-daemon
readonly CONFIG_FILE=$CONFIG_DIR/orion7p.yaml
readonly UNIT_DIR=/etc/systemd/system
readonly NETWORK_DIR=/etc/systemd/network

SOURCE=$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)
PYTHON=python3
PIP_ARGS=()
OPERATORS=()
DRY_RUN=0
START=1
NETWORKD=0
OVERWRITE_CONFIG=0

usage() {
    cat <<EOF
usage: $(basename "$0") [options]

  --source DIR         checkout to install (default: the one holding this script: $SOURCE)
  --python PY          interpreter for the venv, Python >= 3.11 (default: python3)
  --pip-arg ARG        extra argument for pip install, repeatable; offline from a
                       wheel directory: --pip-arg=--no-index --pip-arg=--find-links=/media/usb/wheels
  --operator USER      add USER to group $SERVICE_GROUP (may use the control socket), repeatable
  --networkd           install and apply the can0/can1 networkd files, enable systemd-networkd
  --overwrite-config   replace files in $CONFIG_DIR (the old ones are kept as *.bak-DATE)
  --no-start           install and enable, but do not (re)start the service now
  --dry-run            print what would be done; change nothing
  -h, --help           this text
EOF
}

die() {
    echo "install-service: error: $*" >&2
    exit 1
}

note() {
    echo "install-service: $*"
}

# Every command that changes the system goes through run(): printed, and
# executed unless --dry-run.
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
        --source) SOURCE=${2:?--source needs a directory}; shift 2 ;;
        --source=*) SOURCE=${1#*=}; shift ;;
        --python) PYTHON=${2:?--python needs an interpreter}; shift 2 ;;
        --python=*) PYTHON=${1#*=}; shift ;;
        --pip-arg) PIP_ARGS+=("${2:?--pip-arg needs a value}"); shift 2 ;;
        --pip-arg=*) PIP_ARGS+=("${1#*=}"); shift ;;
        --operator) OPERATORS+=("${2:?--operator needs a user name}"); shift 2 ;;
        --operator=*) OPERATORS+=("${1#*=}"); shift ;;
        --networkd) NETWORKD=1; shift ;;
        --overwrite-config) OVERWRITE_CONFIG=1; shift ;;
        --no-start) START=0; shift ;;
        --dry-run) DRY_RUN=1; shift ;;
        -h | --help) usage; exit 0 ;;
        *) usage >&2; die "unknown option: $1" ;;
    esac
done

SOURCE=$(cd "$SOURCE" && pwd) || die "no such directory: $SOURCE"
[[ -f $SOURCE/pyproject.toml && -d $SOURCE/orion_daemon ]] \
    || die "$SOURCE is not an orion-daemon checkout (no pyproject.toml / orion_daemon/)"
[[ -f $SOURCE/systemd/$SERVICE.service ]] || die "missing $SOURCE/systemd/$SERVICE.service"
[[ -f $SOURCE/hwconfig/$(basename "$CONFIG_FILE") ]] \
    || die "missing $SOURCE/hwconfig/$(basename "$CONFIG_FILE")"

if [[ $DRY_RUN -eq 0 ]]; then
    [[ $(id -u) -eq 0 ]] || die "run as root (sudo $0 ...), or try --dry-run"
    command -v systemctl >/dev/null || die "systemctl not found: this installs a systemd service"
fi
command -v "$PYTHON" >/dev/null || die "interpreter not found: $PYTHON (see --python)"
"$PYTHON" -c 'import sys; sys.exit(sys.version_info < (3, 11))' \
    || die "$PYTHON is older than Python 3.11"
for op in "${OPERATORS[@]}"; do
    getent passwd "$op" >/dev/null || die "--operator $op: no such user"
done

[[ $DRY_RUN -eq 1 ]] && note "dry run: nothing below is executed"

# -- 1. user and group ------------------------------------------------------------
if getent group "$SERVICE_GROUP" >/dev/null; then
    note "group $SERVICE_GROUP exists"
else
    run groupadd --system "$SERVICE_GROUP"
fi
if getent passwd "$SERVICE_USER" >/dev/null; then
    note "user $SERVICE_USER exists"
else
    nologin=$(command -v nologin || echo /usr/sbin/nologin)
    run useradd --system --gid "$SERVICE_GROUP" --no-create-home --home-dir /nonexistent \
        --shell "$nologin" --comment "orion-daemon service" "$SERVICE_USER"
fi
for op in "${OPERATORS[@]}"; do
    if id -nG "$op" | tr ' ' '\n' | grep -qx "$SERVICE_GROUP"; then
        note "operator $op is already in group $SERVICE_GROUP"
    else
        run usermod --append --groups "$SERVICE_GROUP" "$op"
        note "operator $op: log out and in again for the group to apply"
    fi
done

# -- 2. virtualenv and package -------------------------------------------------------
# Root-owned and read-only to the service (ProtectSystem=strict in the unit).
run install -d -m 0755 -o root -g root "$PREFIX" "$PREFIX/docs"
if [[ -x $VENV/bin/python ]]; then
    note "venv $VENV exists: upgrading the package in it"
else
    run "$PYTHON" -m venv "$VENV"
fi
run "$VENV/bin/python" -m pip install --disable-pip-version-check \
    ${PIP_ARGS[@]+"${PIP_ARGS[@]}"} --upgrade "$SOURCE"
run install -m 0644 -o root -g root "$SOURCE/docs/service.md" "$PREFIX/docs/service.md"

# -- 3. configuration ---------------------------------------------------------------
# Copied as a tree: orion7p.yaml names its DBC and URDF relative to its own
# directory, so they keep working side by side in $CONFIG_DIR.
run install -d -m 0750 -o root -g "$SERVICE_GROUP" "$CONFIG_DIR"
stamp=$(date +%Y%m%d-%H%M%S)
while IFS= read -r -d '' src; do
    rel=${src#"$SOURCE/hwconfig/"}
    dest=$CONFIG_DIR/$rel
    if [[ -d $src ]]; then
        run install -d -m 0750 -o root -g "$SERVICE_GROUP" "$dest"
    elif [[ ! -e $dest ]]; then
        run install -m 0640 -o root -g "$SERVICE_GROUP" "$src" "$dest"
    elif cmp -s "$src" "$dest"; then
        note "config $dest is up to date"
    elif [[ $OVERWRITE_CONFIG -eq 1 ]]; then
        run cp -p "$dest" "$dest.bak-$stamp"
        run install -m 0640 -o root -g "$SERVICE_GROUP" "$src" "$dest"
    else
        note "config $dest differs from $src: keeping the installed one" \
            "(compare with: diff $dest $src; replace with --overwrite-config)"
    fi
done < <(find "$SOURCE/hwconfig" -mindepth 1 -print0 | sort -z)

# -- 4. check the installed config as the service will read it ----------------------
if [[ $DRY_RUN -eq 0 ]]; then
    note "checking $CONFIG_FILE as user $SERVICE_USER"
fi
run runuser -u "$SERVICE_USER" -- "$VENV/bin/orion-daemon" --check --config "$CONFIG_FILE" \
    || die "the installed configuration does not load (see above); fix $CONFIG_DIR and run again"

# -- 5. unit and networkd files -----------------------------------------------------
# Without a running systemd (a chroot or container building a machine image)
# units can still be enabled, but not reloaded or started; a dry run plans for
# a booted machine.
systemd_running=0
if [[ $DRY_RUN -eq 1 || -d /run/systemd/system ]]; then
    systemd_running=1
fi

run install -m 0644 -o root -g root "$SOURCE/systemd/$SERVICE.service" "$UNIT_DIR/$SERVICE.service"
if [[ $NETWORKD -eq 1 ]]; then
    run install -d -m 0755 "$NETWORK_DIR"
    for f in "$SOURCE"/systemd/80-orion-can*.network; do
        run install -m 0644 -o root -g root "$f" "$NETWORK_DIR/$(basename "$f")"
    done
    run systemctl enable systemd-networkd.service
    if [[ $systemd_running -eq 1 ]]; then
        if systemctl is-active --quiet systemd-networkd.service 2>/dev/null; then
            run networkctl reload
        else
            run systemctl start systemd-networkd.service
        fi
    fi
fi

# -- 6. systemd ----------------------------------------------------------------------
if [[ $systemd_running -eq 1 ]]; then
    run systemctl daemon-reload
fi
run systemctl enable "$SERVICE.service"
if [[ $systemd_running -eq 0 ]]; then
    note "systemd is not running here: $SERVICE is enabled and starts at the next boot"
elif [[ $START -eq 1 ]]; then
    # restart, not start: an upgrade must replace the running daemon.
    run systemctl restart "$SERVICE.service"
    if [[ $DRY_RUN -eq 0 ]]; then
        systemctl --no-pager --lines=5 status "$SERVICE.service" || true
    fi
else
    note "not started (--no-start): systemctl start $SERVICE"
fi
note "done. Logs: journalctl -u $SERVICE -f"
