#!/usr/bin/env bash
# The test command: installs the software adapter if needed, makes the Python
# venv that reads TensorBoard event files (tests/tensorboard.rs), then runs
# every test optimised (the CPU twins and lavapipe are slow unoptimised).
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/install-deps.sh
GRIDNAV_TEST_PYTHON="$(bash scripts/test-venv.sh)"
export GRIDNAV_TEST_PYTHON
cargo test --release "$@"
