#!/usr/bin/env bash
# Installs what the build needs beyond the Rust toolchain: the Cortex-M4F target and qemu-system-arm.
set -euo pipefail
if ! rustup target list --installed | grep -qx thumbv7em-none-eabihf; then
  echo "setup: adding the thumbv7em-none-eabihf target" >&2
  rustup target add thumbv7em-none-eabihf
fi
rustup target list --installed | grep -qx thumbv7em-none-eabihf || { echo "setup: thumbv7em-none-eabihf still missing" >&2; exit 1; }
for tool in clippy rustfmt; do
  cargo "$([ $tool = clippy ] && echo clippy || echo fmt)" --version >/dev/null 2>&1 || rustup component add "$tool"
done
if ! command -v qemu-system-arm >/dev/null 2>&1; then
  echo "setup: installing qemu-system-arm" >&2
  sudo=""; [ "$(id -u)" -eq 0 ] || sudo="sudo"
  $sudo apt-get update -qq
  DEBIAN_FRONTEND=noninteractive $sudo apt-get install -y -qq qemu-system-arm >/dev/null
fi
command -v qemu-system-arm >/dev/null 2>&1 || { echo "setup: qemu-system-arm still missing" >&2; exit 1; }
