#!/usr/bin/env bash
# Every check: formatting, lints, the host build and tests (the QEMU firmware tests, the numbers fixture, the
# examples and a bounded fuzz of the image decoder and of the car's protocol side among them), the no_std build
# for the Cortex-M4F.
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh
step() { echo; echo "==> $*"; }
# The MuJoCo plants are built and tested unless setup skipped MuJoCo (PACOH_SKIP_MUJOCO=1).
# Doctests get no rustflags, so not the rpath of .cargo/config.toml: they find the library on LD_LIBRARY_PATH.
mujoco=(--features firmware-sim/mujoco,pacoh-host/mujoco)
export LD_LIBRARY_PATH="$PWD/.mujoco/lib${LD_LIBRARY_PATH:+:$LD_LIBRARY_PATH}"
[ "${PACOH_SKIP_MUJOCO:-0}" = 1 ] && mujoco=()
step "rustfmt"
cargo fmt --all --check
(cd firmware-sim/firmware && cargo fmt --check)
step "clippy (host workspace, all targets; firmware)"
cargo clippy --workspace --all-targets ${mujoco[@]+"${mujoco[@]}"} --quiet -- -D warnings
cargo clippy -p firmware-sim --lib --quiet -- -D warnings   # and its cfg branches without MuJoCo
(cd firmware-sim/firmware && cargo clippy --release --quiet -- -D warnings && cargo clippy --release --quiet --features serial-link -- -D warnings)
step "pacoh-core for thumbv7em-none-eabihf (no std, no alloc)"
cargo build -p pacoh-core --target thumbv7em-none-eabihf --release --quiet
step "docs"
RUSTDOCFLAGS="-D warnings" cargo doc --workspace --no-deps ${mujoco[@]+"${mujoco[@]}"} --quiet
# The examples run as tests (each asserts its result); the bounded fuzz of the image decoder and of the car's
# protocol side runs inside the same pass, with PACOH_FUZZ_CASES cases per property.
step "tests (host, the examples, the firmware under QEMU, ${PACOH_FUZZ_CASES:=100000} fuzz cases per property)"
PACOH_FUZZ_CASES=$PACOH_FUZZ_CASES cargo test --workspace ${mujoco[@]+"${mujoco[@]}"}
echo; echo "all checks passed"
