#!/usr/bin/env bash
# The GPU-vs-CPU-twin tests again, on Mesa's GL llvmpipe adapter
# (WGPU_BACKEND=gl): naga's GLSL back end and wgpu's GL backend, which the
# Vulkan runs never reach. docs/portability.md.
#
# Every kernel runs here; two compile slowly on this path. On a cold shader
# cache the 64x64 maze kernels (env_reset, env_step) take minutes each:
# Mesa's GLSL compiler expands each variable index into the maze's
# 1024-word stack into a chain of selects (with constant indices the same
# kernel compiles in 0.4 s). Mesa keeps what it compiled in its disk cache
# (~/.cache/mesa_shader_cache), so later runs on the machine are quick.
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/install-deps.sh --gl
source scripts/gpu-twin-tests.sh
log=$(mktemp)
trap 'rm -f "$log"' EXIT
echo "== GPU-vs-twin tests on GL"
WGPU_BACKEND=gl run_gpu_twin_tests "$log"
