#!/usr/bin/env bash
# Vulkan validation (docs/portability.md): the GPU-vs-CPU-twin tests and a
# smoke training on lavapipe under the Khronos validation layer, in two
# passes: synchronization validation (.ci/vk-sync) and GPU-assisted
# validation (.ci/vk-gpuav). Fails on any validation error.
#
# Debian's layer (vulkan-validationlayers 1.3.239) takes its settings from
# the vk_layer_settings.txt in VK_LAYER_SETTINGS_PATH and ignores the
# VK_KHRONOS_VALIDATION_* variables. wgpu itself asks for synchronization
# validation whenever the layer is loaded, so the GPU-assisted pass checks
# both. The layer writes to the process's stdout directly, past cargo's
# test capture, so each pass's whole output is kept and searched.
#
# Warnings (report_flags = error,warn) are shown and allowed. None appear on
# lavapipe today; best-practices checks are not enabled.
#
# Self-check: each pass first runs a deliberate misuse (invalid SPIR-V,
# tests/portability.rs, ignored by plain `cargo test`) and fails unless the
# error search below finds the layer's report of it. A layer that is not
# loaded, a settings file it did not read, or a search that no longer
# matches the layer's messages fails the script instead of passing silently.
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/install-deps.sh --validation
source scripts/gpu-twin-tests.sh

# The layer's message lines: "VUID-...(ERROR / SPEC): msgNum: ... - Validation Error: [ ... ]".
errors() { grep -E 'Validation Error:|\(ERROR / ' "$1"; }
warnings() { grep -E 'Validation (Performance )?Warning:|\(WARN / ' "$1"; }

cargo build --release --bin gridnav
work=$(mktemp -d)
trap 'rm -rf "$work"' EXIT

for pass in sync gpuav; do
  echo "== Vulkan validation: $pass"
  log="$work/$pass.log"
  : >"$log"
  (
    export WGPU_BACKEND=vulkan
    export VK_INSTANCE_LAYERS=VK_LAYER_KHRONOS_validation
    export VK_LAYER_SETTINGS_PATH="$PWD/.ci/vk-$pass"

    cargo test --release --test portability -- --ignored --exact \
      invalid_spirv_is_reported_by_the_validation_layer >"$work/self-check.log" 2>&1 ||
      { cat "$work/self-check.log"; exit 1; }
    if ! errors "$work/self-check.log" >/dev/null; then
      cat "$work/self-check.log"
      echo "error: $pass: the layer did not report the deliberate misuse, so this pass could not fail" >&2
      exit 1
    fi

    run_gpu_twin_tests "$log"
    ./target/release/gridnav train --preset smoke --backend vulkan --quiet \
      --out "$work/smoke-$pass" 2>&1 | tee -a "$log"
  )
  if errors "$log"; then
    echo "error: $pass: the validation layer reported the errors above" >&2
    exit 1
  fi
  if warnings "$log"; then
    echo "($pass: the warnings above are allowed)"
  fi
done
echo "Vulkan validation: no errors in either pass"
