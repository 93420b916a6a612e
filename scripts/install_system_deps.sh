#!/usr/bin/env bash
# Debian packages for headless MuJoCo rendering (EGL through Mesa's llvmpipe on CPU, or the GPU's EGL).
# Installs only what is missing; needs root (or sudo) only when something is missing.
set -euo pipefail
need=()
ldconfig -p | grep -q 'libEGL.so.1 ' || need+=(libegl1)
ldconfig -p | grep -q 'libEGL_mesa.so.0' || need+=(libegl-mesa0)
ldconfig -p | grep -q 'libGL.so.1 ' || need+=(libgl1)
[ -e /usr/lib/x86_64-linux-gnu/dri/swrast_dri.so ] || [ -e /usr/lib/aarch64-linux-gnu/dri/swrast_dri.so ] \
  || need+=(libgl1-mesa-dri)
ldconfig -p | grep -q 'libgbm.so.1 ' || need+=(libgbm1)
command -v ffmpeg >/dev/null 2>&1 || true   # PyAV bundles its own FFmpeg; the binary is not needed.
if [ ${#need[@]} -eq 0 ]; then exit 0; fi
echo "installing Debian packages for offscreen rendering: ${need[*]}"
SUDO=""; [ "$(id -u)" -eq 0 ] || SUDO="sudo"
$SUDO apt-get update -qq
DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y -qq --no-install-recommends "${need[@]}"
