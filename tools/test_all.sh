#!/usr/bin/env bash
# The whole test suite, from a fresh clone: system packages (when root), the
# project venv, lint, strict typing, unit and in-process tests, then the real
# SocketCAN tier (directly where the kernel has vcan, else in a virtme-ng guest).
set -euo pipefail
cd "$(dirname "$0")/.."

if [ "$(id -u)" = 0 ] && command -v apt-get >/dev/null; then
    bash tools/ci_install.sh
fi
if [ ! -x .venv/bin/python ]; then
    python3 -m venv .venv
fi
.venv/bin/python -m pip install -q --disable-pip-version-check -e '.[dev,vcan]'

echo "== ruff"
.venv/bin/ruff check .
.venv/bin/ruff format --check .
echo "== import contracts"
.venv/bin/lint-imports
echo "== mypy --strict"
.venv/bin/mypy
echo "== pytest"
# One worker per core: the suite is CPU-bound (on 2 cores 95 s against 187 s serial,
# both measured on this project's CI machine).
.venv/bin/pytest -q -n auto
echo "== non-editable install"
bash tools/check_install.sh
echo "== vcan tier"
.venv/bin/python tools/vcan_tier.py -q
