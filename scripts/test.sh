#!/usr/bin/env bash
# Install everything the tests need, then lint, type-check, check the installed wheel and run the whole
# suite. CI runs exactly this.
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/install.sh
bash .ci/browser-setup.sh
bash scripts/fetch.sh
.venv/bin/ruff check voxeltrack app tests
.venv/bin/ruff format --check voxeltrack app tests
.venv/bin/mypy
bash scripts/check_wheel.sh
export OMP_WAIT_POLICY=PASSIVE
.venv/bin/pytest -p no:cacheprovider "$@"
