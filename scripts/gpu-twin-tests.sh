# Sourced by scripts/test-gl.sh and scripts/test-validation.sh: the tests
# that hold the GPU kernels against their CPU twins, and how to run them.

# "FILE TEST": tests/FILE.rs holds TEST. Each must run and pass; a renamed
# or moved test fails the script instead of dropping out of it.
GPU_TWIN_TESTS=(
  "env gpu_env_kernels_are_bit_exact_with_cpu_twins"
  "rollout gpu_rollout_matches_cpu_twin"
  "rollout kernels_without_naga_runtime_checks_compute_what_the_checked_build_does"
  "gae gpu_kernels_match_cpu_twins"
  "grad gpu_gradient_matches_cpu_twin"
  "grad gpu_gradient_matches_cpu_twin_over_stages"
  "eval gpu_evaluation_matches_cpu_backend_and_runs_whole_episodes"
  "train gpu_update_matches_cpu_backend"
  "min_reachable gpu_min_reachable_is_bit_exact_with_the_twins"
  "gru_kernel the_adapter_matches_the_twin_in_any_chunks"
)

# run_gpu_twin_tests LOG: runs them (optimised, on the adapter WGPU_BACKEND
# names), appending everything they print to LOG as well as showing it.
run_gpu_twin_tests() {
  local log=$1 pair name
  local files=() names=()
  for pair in "${GPU_TWIN_TESTS[@]}"; do
    name=${pair%% *}
    if [[ " ${files[*]} " != *" --test $name "* ]]; then
      files+=(--test "$name")
    fi
    names+=("${pair#* }")
  done
  local status=0
  cargo test --release "${files[@]}" -- --exact "${names[@]}" 2>&1 | tee -a "$log" || status=$?
  if [ "$status" -ne 0 ]; then
    return "$status"
  fi
  for name in "${names[@]}"; do
    if ! grep -q "^test $name \.\.\. ok$" "$log"; then
      echo "error: $name did not run (renamed or moved? update scripts/gpu-twin-tests.sh)" >&2
      return 1
    fi
  done
}
