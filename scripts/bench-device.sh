#!/usr/bin/env bash
# The device figures of docs/performance.md: `firmware-sim qemu` on random car images (2×32 and 2×64, ReLU)
# for the Cortex-M4F (default and VMLA code generation) and the Cortex-M7 builds — instructions under QEMU
# (-icount shift=0, deterministic), the ensemble in blocks of 1, 2 and 4, every timed planner configuration
# (actions checked bit for bit against x86), the stack high-water mark, and the cycle estimates of the
# profile run (firmware_sim::cycles), with the integer kernels (SMLAD) for the 2×32 image. Writes OUT (default results/bench/<date>-device.txt).
set -euo pipefail
cd "$(dirname "$0")/.."
out=${1:-results/bench/$(date +%F)-device.txt}
mkdir -p "$(dirname "$out")"
tmp=$(mktemp -d)
trap 'rm -rf "$tmp"' EXIT
cargo build --release -q -p pacoh-host -p firmware-sim
# The 2×32 image carries its 16-bit integer copy (format version 4: the integer kernels are profiled too);
# the 2×64 one does not (with it, 291 672 bytes, it would not fit the 256 KiB model slot beside the f32 weights).
target/release/pacoh build-image --random --seed 1 --arch car-2x32 --integer --out "$tmp/car-2x32.img" >/dev/null
target/release/pacoh build-image --random --seed 1 --arch car-2x64 --out "$tmp/car-2x64.img" >/dev/null
{
  echo "# $(date -u +%FT%TZ) commit $(git rev-parse --short HEAD)$(git diff --quiet -- . ":(exclude)$out" || echo +dirty); $(rustc --version); $(qemu-system-arm --version | head -1)"
  for run in "car-2x32 cortex-m4f m4" "car-2x32 cortex-m4f vmla" "car-2x64 cortex-m4f m4" "car-2x32 cortex-m7 m4" "car-2x64 cortex-m7 m4"; do
    set -- $run
    echo
    echo "## firmware-sim qemu $1.img --target $2 --codegen $3"
    target/release/firmware-sim qemu "$tmp/$1.img" --target "$2" --codegen "$3" 2>&1 \
      | grep -v -E '^ {4}[0-9]  |^ {3}[0-9]{2}  |^       (mean|std) |^probe  '
  done
} | tee "$out"
