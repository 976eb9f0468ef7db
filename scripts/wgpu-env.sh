# Sourced by the wgpu scripts: their own target folder (the CPU build's artefacts stay valid)
# and, where no GPU driver was chosen, Mesa's lavapipe.
lvp=/usr/share/vulkan/icd.d/lvp_icd.x86_64.json
if [ ! -f "$lvp" ] && [ -z "${VK_ICD_FILENAMES:-}" ] && [ "${RPIN_SKIP_APT:-0}" != 1 ]; then
  SUDO=""; [ "$(id -u)" -ne 0 ] && SUDO=sudo
  $SUDO apt-get update -qq
  DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y -qq mesa-vulkan-drivers
fi
export CARGO_TARGET_DIR="${CARGO_TARGET_DIR:-target-wgpu}"
# Only lavapipe, unless the caller chose drivers: otherwise wgpu may pick a GPU, or fall back to
# OpenGL on llvmpipe when Vulkan is missing.
if [ -z "${VK_ICD_FILENAMES:-}" ] && [ -f "$lvp" ]; then
  export VK_ICD_FILENAMES=$lvp
fi
if [ -z "${XDG_RUNTIME_DIR:-}" ]; then
  XDG_RUNTIME_DIR=$(mktemp -d)
  export XDG_RUNTIME_DIR
fi
