#!/usr/bin/env bash
# Install everything the tests need, then lint, type-check, check the import layers and the installed wheel,
# and run the whole suite. CI runs exactly this.
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/install.sh
bash .ci/browser-setup.sh
bash scripts/fetch.sh
.venv/bin/ruff check voxeltrack app tests
.venv/bin/ruff format --check voxeltrack app tests
.venv/bin/mypy
.venv/bin/lint-imports --no-cache  # the import layers (pyproject.toml, [tool.importlinter])
bash scripts/check_wheel.sh
export OMP_WAIT_POLICY=PASSIVE
.venv/bin/pytest -p no:cacheprovider "$@"
