#!/usr/bin/env bash
# The quick start's main job (for now): build a model image for the car, inspect it, and run it on the real
# Cortex-M4F firmware under QEMU, which prints its predictions and checks them against the host bit for bit.
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh
cargo build --release --quiet -p pacoh-host -p firmware-sim
out=target/demo
mkdir -p "$out"
./target/release/pacoh build-image --random --seed 1 --arch car-2x32 --out "$out/car.img"
./target/release/pacoh inspect "$out/car.img"
echo
./target/release/pacoh predict "$out/car.img" --input -1.04,-1.42,1.5708,0,0,0,0.2,-0.5
echo
./target/release/firmware-sim qemu "$out/car.img"
