#!/usr/bin/env bash
# System packages the project needs, installing only what is missing:
# - headless OpenGL for MuJoCo's offscreen renderer (Mesa llvmpipe through EGL);
# - Debian's chromium, the browser tests/services/test_console.py drives through Playwright (Playwright's own
#   browser downloads are never used). DEXFACTORY_NO_BROWSER=1 leaves it out; that test then skips.
set -euo pipefail
wanted=(libegl1 libgl1 libgl1-mesa-dri)
[[ ${DEXFACTORY_NO_BROWSER:-0} == 1 ]] || wanted+=(chromium)
missing=()
for pkg in "${wanted[@]}"; do
  dpkg -s "$pkg" >/dev/null 2>&1 || missing+=("$pkg")
done
if ((${#missing[@]})); then
  echo "installing ${missing[*]}"
  SUDO=""; [[ $(id -u) -ne 0 ]] && SUDO="sudo"
  $SUDO apt-get update -qq && $SUDO apt-get install -y -qq "${missing[@]}"
fi
