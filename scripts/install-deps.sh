#!/usr/bin/env bash
# Installs, with apt and only when missing, what the GPU tests run on:
#   always        Mesa's lavapipe (a Vulkan software adapter), when no Vulkan
#                 driver is present, so the GPU tests have an adapter;
#   --gl          Mesa's GL through EGL (llvmpipe), for scripts/test-gl.sh;
#   --validation  the Khronos Vulkan validation layer, for scripts/test-validation.sh;
#   --mpi         OpenMPI and libclang, to build `--features mpi` (rsmpi runs
#                 bindgen) and run tests/mpi.rs under mpirun.
# When everything is there it fetches nothing, so every script may call it.
set -euo pipefail
packages=()
if ! ls /usr/share/vulkan/icd.d/*.json /etc/vulkan/icd.d/*.json >/dev/null 2>&1; then
  packages+=(mesa-vulkan-drivers libvulkan1)
fi
for want in "$@"; do
  case "$want" in
    --gl)
      # EGL's Mesa vendor file, and the software rasterizer it loads.
      if ! ls /usr/share/glvnd/egl_vendor.d/*mesa*.json /usr/lib/*/dri/swrast_dri.so >/dev/null 2>&1; then
        packages+=(libegl1 libegl-mesa0 libgl1-mesa-dri)
      fi
      ;;
    --validation)
      if ! ls /usr/share/vulkan/explicit_layer.d/VkLayer_khronos_validation.json >/dev/null 2>&1; then
        packages+=(vulkan-validationlayers)
      fi
      ;;
    --mpi)
      if ! command -v mpicc >/dev/null 2>&1 || ! command -v mpirun >/dev/null 2>&1 \
        || ! ls /usr/lib/llvm-*/lib/libclang.so >/dev/null 2>&1; then
        packages+=(libopenmpi-dev openmpi-bin libclang-dev)
      fi
      ;;
    *)
      echo "usage: scripts/install-deps.sh [--gl] [--validation] [--mpi]" >&2
      exit 2
      ;;
  esac
done
if [ "${#packages[@]}" -eq 0 ]; then
  exit 0
fi
SUDO=""
if [ "$(id -u)" -ne 0 ]; then SUDO="sudo"; fi
$SUDO apt-get update -qq
DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y -qq "${packages[@]}" >/dev/null
