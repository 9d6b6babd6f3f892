#!/usr/bin/env bash
# Fetches MuJoCo 3.17.0 and Gymnasium's MJCF models into .mujoco/ (see scripts/setup.sh and docs/mujoco.md);
# idempotent, and an interrupted run leaves no half-made part behind (the library and the models are unpacked
# into a temporary folder and moved into place; the Python environment is checked by importing from it).
#   .mujoco/lib/libmujoco.so.3.17.0 (+ libmujoco.so)   what `mujoco-rs` links and the binaries load
#   .mujoco/assets/*.xml                                Gymnasium's MuJoCo models
#   .mujoco/venv/                                       Python with `mujoco` and `gymnasium` (the peer test)
set -euo pipefail
cd "$(dirname "$0")/.."
MJ_VERSION=3.17.0
GYM_VERSION=1.4.0
dir=.mujoco
mkdir -p "$dir/wheels"
py=$(python3 -c 'import sys; print(f"cp{sys.version_info[0]}{sys.version_info[1]}")')
# wheel NAME VERSION: the cached wheel (MuJoCo's for this Python), or nothing.
wheel() {
  local tag="py3"; [ "$1" = mujoco ] && tag="$py"
  ls "$dir"/wheels/"$1"-"$2"-"$tag"-*.whl 2>/dev/null | head -n 1
}
# Temporary folders of an interrupted run go with it.
tmp=""
trap 'if [ -n "$tmp" ]; then rm -rf "$tmp"; fi' EXIT
# extract WHEEL PREFIX SUFFIX DEST: the wheel's members under PREFIX ending in SUFFIX, flat into DEST.
extract() {
  python3 - "$@" <<'PY'
import os, sys, zipfile
wheel, prefix, suffix, dest = sys.argv[1:]
with zipfile.ZipFile(wheel) as z:
    names = [n for n in z.namelist() if n.startswith(prefix) and n.endswith(suffix)]
    if not names:
        sys.exit(f"setup: {wheel} has no {prefix}*{suffix}")
    for n in names:
        with open(os.path.join(dest, os.path.basename(n)), "wb") as f:
            f.write(z.read(n))
PY
}
if [ -z "$(wheel mujoco "$MJ_VERSION")" ] || [ -z "$(wheel gymnasium "$GYM_VERSION")" ]; then
  echo "setup: downloading the mujoco $MJ_VERSION and gymnasium $GYM_VERSION wheels" >&2
  python3 -m pip download --quiet --no-deps -d "$dir/wheels" "mujoco==$MJ_VERSION" "gymnasium==$GYM_VERSION"
fi
if [ ! -f "$dir/lib/libmujoco.so.$MJ_VERSION" ]; then
  tmp=$(mktemp -d "$dir/lib.XXXXXX")
  extract "$(wheel mujoco "$MJ_VERSION")" "mujoco/libmujoco.so.$MJ_VERSION" "" "$tmp"
  ln -s "libmujoco.so.$MJ_VERSION" "$tmp/libmujoco.so"
  chmod 755 "$tmp"; rm -rf "$dir/lib"; mv "$tmp" "$dir/lib"; tmp=""
fi
if [ ! -f "$dir/assets/.gymnasium-$GYM_VERSION" ]; then
  tmp=$(mktemp -d "$dir/assets.XXXXXX")
  extract "$(wheel gymnasium "$GYM_VERSION")" gymnasium/envs/mujoco/assets/ .xml "$tmp"
  touch "$tmp/.gymnasium-$GYM_VERSION"
  chmod 755 "$tmp"; rm -rf "$dir/assets"; mv "$tmp" "$dir/assets"; tmp=""
fi
if [ ! -x "$dir/venv/bin/python" ] || ! "$dir/venv/bin/python" -c "import gymnasium.envs.mujoco, mujoco" 2>/dev/null; then
  echo "setup: a Python environment with mujoco and gymnasium in $dir/venv" >&2
  # (made in place: a venv does not survive a move; an interrupted one fails the check above and is remade)
  rm -rf "$dir/venv"
  python3 -m venv "$dir/venv"
  "$dir/venv/bin/pip" install --quiet "$(wheel mujoco "$MJ_VERSION")" "$(wheel gymnasium "$GYM_VERSION")" imageio packaging
fi
