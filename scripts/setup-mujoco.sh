#!/usr/bin/env bash
# Fetches MuJoCo 3.17.0 and Gymnasium's MJCF models into .mujoco/ (see scripts/setup.sh); idempotent, and it
# leaves a complete .mujoco/ or none of what it was building (each part is unpacked into a temporary folder and
# moved into place).
#   .mujoco/lib/libmujoco.so.3.17.0 (+ libmujoco.so)   what `mujoco-rs` links and the binaries load
#   .mujoco/assets/*.xml                                Gymnasium's MuJoCo models
#   .mujoco/venv/                                       Python with `mujoco` and `gymnasium` (the peer test)
set -euo pipefail
cd "$(dirname "$0")/.."
MJ_VERSION=3.17.0
GYM_VERSION=1.4.0
dir=.mujoco
mkdir -p "$dir/wheels"
wheel() { ls "$dir"/wheels/"$1"-"$2"-*.whl 2>/dev/null | head -n 1; }
if [ -z "$(wheel mujoco "$MJ_VERSION")" ] || [ -z "$(wheel gymnasium "$GYM_VERSION")" ]; then
  echo "setup: downloading the mujoco $MJ_VERSION and gymnasium $GYM_VERSION wheels" >&2
  python3 -m pip download --quiet --no-deps -d "$dir/wheels" "mujoco==$MJ_VERSION" "gymnasium==$GYM_VERSION"
fi
if [ ! -f "$dir/lib/libmujoco.so.$MJ_VERSION" ]; then
  tmp=$(mktemp -d "$dir/lib.XXXXXX")
  unzip -q -j "$(wheel mujoco "$MJ_VERSION")" "mujoco/libmujoco.so.$MJ_VERSION" -d "$tmp"
  ln -s "libmujoco.so.$MJ_VERSION" "$tmp/libmujoco.so"
  chmod 755 "$tmp"; rm -rf "$dir/lib"; mv "$tmp" "$dir/lib"
fi
if [ ! -f "$dir/assets/half_cheetah.xml" ]; then
  tmp=$(mktemp -d "$dir/assets.XXXXXX")
  unzip -q -j "$(wheel gymnasium "$GYM_VERSION")" 'gymnasium/envs/mujoco/assets/*.xml' -d "$tmp"
  chmod 755 "$tmp"; rm -rf "$dir/assets"; mv "$tmp" "$dir/assets"
fi
if [ ! -x "$dir/venv/bin/python" ] || ! "$dir/venv/bin/python" -c "import gymnasium.envs.mujoco, mujoco" 2>/dev/null; then
  echo "setup: a Python environment with mujoco and gymnasium in $dir/venv" >&2
  rm -rf "$dir/venv.tmp"
  python3 -m venv "$dir/venv.tmp"
  "$dir/venv.tmp/bin/pip" install --quiet "$(wheel mujoco "$MJ_VERSION")" "$(wheel gymnasium "$GYM_VERSION")" imageio packaging
  rm -rf "$dir/venv"; mv "$dir/venv.tmp" "$dir/venv"
fi
