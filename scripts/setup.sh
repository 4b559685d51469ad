#!/usr/bin/env bash
# Creates .venv and installs hrc-cell with its test tools. Called by `make setup`.
# System packages: libusb-1.0 (pyrealsense2 needs it) and chromium (the web page test).
# Installed with apt-get when running as root; otherwise we say what is missing.
set -euo pipefail
cd "$(dirname "$0")/.."

need_apt=()
if ! ldconfig -p 2>/dev/null | grep -q 'libusb-1.0.so.0'; then need_apt+=(libusb-1.0-0); fi
if ! command -v chromium >/dev/null 2>&1; then need_apt+=(chromium); fi
if [ ${#need_apt[@]} -gt 0 ]; then
  if [ "$(id -u)" = 0 ] && command -v apt-get >/dev/null; then
    echo "setup: installing system packages: ${need_apt[*]}"
    apt-get update -qq
    DEBIAN_FRONTEND=noninteractive apt-get install -y -qq "${need_apt[@]}" >/dev/null
  else
    echo "setup: MISSING system packages: ${need_apt[*]} (install them as root:" \
         "apt-get install ${need_apt[*]}); pyrealsense2 needs libusb, the web test needs chromium" >&2
  fi
fi

PYTHON=${PYTHON:-python3.11}
command -v "$PYTHON" >/dev/null || PYTHON=python3
if [ ! -x .venv/bin/python ]; then
  "$PYTHON" -m venv .venv
  .venv/bin/pip install -q --upgrade pip
fi
# torch==2.13.0 is taken from the CPU wheel on this machine's disk (see README).
.venv/bin/pip install -q -e ".[test]"
touch .venv/.installed
echo "setup: .venv ready"
