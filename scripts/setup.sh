#!/usr/bin/env bash
# Set up evennicer in ./.venv: the one system library Open3D needs (libusb-1.0), then the package
# with the CPU build of torch pinned by constraints.txt, and the rerun viewer (the `viz` extra; the
# tests read its recordings). `scripts/setup.sh dev` adds the test tools (and dv-processing, which
# writes the AEDAT4 files the tests read).
# GPU users: install a CUDA torch into .venv first and set EVENNICER_NO_CONSTRAINTS=1.
set -euo pipefail
cd "$(dirname "$0")/.."
if ! ldconfig -p 2>/dev/null | grep -q 'libusb-1.0.so.0'; then
  if [ "$(id -u)" = 0 ]; then
    apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq libusb-1.0-0 >/dev/null
  elif command -v sudo >/dev/null 2>&1; then
    sudo apt-get update -qq && sudo DEBIAN_FRONTEND=noninteractive apt-get install -y -qq libusb-1.0-0 >/dev/null
  else
    echo "scripts/setup.sh: Open3D needs libusb-1.0 (Debian/Ubuntu: apt-get install libusb-1.0-0)" >&2
    exit 1
  fi
fi
extras="[viz${1:+,$1}]"
constraints=(-c constraints.txt)
[ "${EVENNICER_NO_CONSTRAINTS:-0}" = 1 ] && constraints=()
[ -x .venv/bin/python ] || python3 -m venv .venv
.venv/bin/pip install -q "${constraints[@]}" -e ".${extras}"
