#!/usr/bin/env bash
# The test command: installs the software adapter if needed, then runs every
# test optimised (the CPU twins and lavapipe are slow unoptimised).
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/install-deps.sh
cargo test --release "$@"
