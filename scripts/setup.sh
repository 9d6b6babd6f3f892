#!/usr/bin/env bash
# Installs what the build needs beyond the Rust toolchain. The toolchain itself, its components (rustfmt,
# clippy) and the Cortex-M4F target are named in rust-toolchain.toml, which rustup reads; the target is added
# here only if this rustup did not install it. qemu-system-arm (the firmware tests), slurm-wlm and munge (the
# Slurm sweep test) come from apt-get.
set -euo pipefail
cd "$(dirname "$0")/.."
rustup show active-toolchain >/dev/null
if ! rustup target list --installed | grep -qx thumbv7em-none-eabihf; then
  echo "setup: adding the thumbv7em-none-eabihf target" >&2
  rustup target add thumbv7em-none-eabihf
fi
if ! command -v qemu-system-arm >/dev/null 2>&1; then
  echo "setup: installing qemu-system-arm" >&2
  sudo=""; [ "$(id -u)" -eq 0 ] || sudo="sudo"
  $sudo apt-get update -qq
  DEBIAN_FRONTEND=noninteractive $sudo apt-get install -y -qq qemu-system-arm >/dev/null
fi
command -v qemu-system-arm >/dev/null 2>&1 || { echo "setup: qemu-system-arm still missing" >&2; exit 1; }
# Slurm and munge for the test that runs `pacoh sweep` on a real single-node cluster (it starts and stops its
# own daemons; installing the packages starts none on a machine without systemd).
if ! command -v slurmctld >/dev/null 2>&1 || ! command -v munged >/dev/null 2>&1; then
  echo "setup: installing slurm-wlm and munge" >&2
  sudo=""; [ "$(id -u)" -eq 0 ] || sudo="sudo"
  $sudo apt-get update -qq
  DEBIAN_FRONTEND=noninteractive $sudo apt-get install -y -qq --no-install-recommends slurm-wlm munge >/dev/null
fi
command -v slurmctld >/dev/null 2>&1 || { echo "setup: slurm-wlm still missing" >&2; exit 1; }
# MuJoCo for the MuJoCo plants (cargo feature `mujoco`): the shared library from the PyPI `mujoco` wheel (3.17.0,
# the version `mujoco-rs 7.0.0+mj-3.17.0` binds), the MJCF models from the PyPI `gymnasium` wheel, unpacked into
# .mujoco/ (not committed; .cargo/config.toml points the build at .mujoco/lib and links with an rpath to it), and
# a Python environment with both packages for the test that steps Gymnasium's own environments beside ours.
# PACOH_SKIP_MUJOCO=1 skips it (nothing MuJoCo is then built or tested).
if [ "${PACOH_SKIP_MUJOCO:-0}" != 1 ]; then
  bash scripts/setup-mujoco.sh
fi
