#!/usr/bin/env bash
# The test command: installs the software adapter if needed, makes the Python
# venv that reads TensorBoard event files (tests/tensorboard.rs) and the
# Python package's venv (torch, Stable-Baselines3, Gymnasium), whose python
# GRIDNAV_TORCH_PYTHON names for the GRU's torch reference (tests/gru.rs),
# then runs every Rust test optimised (the CPU twins and lavapipe are slow
# unoptimised); then builds the Python package into that venv and runs its
# tests (python/tests). pytest's exit code 5 (no tests collected) fails the
# run like any other.
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/install-deps.sh
GRIDNAV_TEST_PYTHON="$(bash scripts/test-venv.sh)"
export GRIDNAV_TEST_PYTHON
py=$(bash scripts/test-venv.sh scripts/requirements-python.txt)
GRIDNAV_TORCH_PYTHON="$py"
export GRIDNAV_TORCH_PYTHON
cargo test --release "$@"
# maturin, the build backend, is in the venv; no build isolation keeps it offline.
PATH="$(dirname "$py"):$PATH" "$py" -m pip install --quiet --disable-pip-version-check --no-build-isolation ./python
"$py" -m pytest -q python/tests
