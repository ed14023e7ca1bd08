#!/usr/bin/env bash
# A non-editable install from this checkout into a throwaway venv, run from
# outside the checkout: the demo and the simulator must find their hardware
# configuration, plant data and scenarios as package data.
set -euo pipefail
repo="$(cd "$(dirname "$0")/.." && pwd)"
venv="$(mktemp -d -t orion-install.XXXXXX)"
trap 'rm -rf "$venv"' EXIT
python3 -m venv "$venv"
"$venv/bin/python" -m pip install -q --disable-pip-version-check "$repo" 2>&1 \
    | grep -v "^WARNING: Location" || true
cd "$venv"
"$venv/bin/orion-daemon" --demo --duration 4 >demo.txt
grep -q "compensated" demo.txt
"$venv/bin/orion-sim" --list >list.txt
grep -q paper_r20_20_00_s05 list.txt
"$venv/bin/orion-sim" --scenario paper_r20_20_00_s05 --inprocess --duration 3 >sim.txt
"$venv/bin/orion-daemon" --config "$("$venv/bin/python" -c \
    'from orion_daemon.sim.paths import DEFAULT_CONFIG; print(DEFAULT_CONFIG)')" --check >check.txt
echo "non-editable install: demo, orion-sim --list/--scenario and --check ran from $venv"
