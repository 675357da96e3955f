#!/usr/bin/env bash
# Headless OpenGL for MuJoCo's offscreen renderer (Mesa llvmpipe through EGL). Installs only what is missing.
set -euo pipefail
missing=()
for pkg in libegl1 libgl1 libgl1-mesa-dri; do
  dpkg -s "$pkg" >/dev/null 2>&1 || missing+=("$pkg")
done
if ((${#missing[@]})); then
  echo "installing ${missing[*]} (headless OpenGL)"
  SUDO=""; [[ $(id -u) -ne 0 ]] && SUDO="sudo"
  $SUDO apt-get update -qq && $SUDO apt-get install -y -qq "${missing[@]}"
fi
