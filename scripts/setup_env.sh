#!/usr/bin/env bash
# One-step, idempotent set-up of the hvts_ros development environment:
#   1. a virtualenv in .venv (git-ignored) with the pinned requirements.txt;
#   2. repair of the ROS wheels' CMake exports (they name the manylinux build
#      container's /opt/python/... include paths);
#   3. build and install the hvts_msgs interface package (msg_defs/) into the
#      venv prefix with rosidl;
#   4. install hvts_ros itself (editable) into the venv;
#   5. register hvts_ros in the venv's ament index as colcon would (the editable
#      install skips data_files): share/ament_index/resource_index/packages/hvts_ros,
#      share/hvts_ros/package.xml and share/hvts_ros/config (links into the work tree, as
#      `colcon build --symlink-install`), so get_package_share_directory('hvts_ros') works.
# Each step keeps a stamp (hash of its inputs) in .venv/.hvts-stamps and is
# skipped when its inputs have not changed, so a second run takes a few seconds; a
# changed msg_defs/msg/*.msg rebuilds hvts_msgs (a fresh venv builds it anyway).
set -euo pipefail
cd "$(dirname "$0")/.."
ROOT=$(pwd)
# one set-up at a time (make test in two shells at once would build hvts_msgs over each other):
# the second waits on a lock on this script, then finds the stamps current
if [ -z "${HVTS_SETUP_LOCKED:-}" ] && command -v flock >/dev/null; then
  exec env HVTS_SETUP_LOCKED=1 flock "$ROOT/scripts/setup_env.sh" bash "$ROOT/scripts/setup_env.sh" "$@"
fi
PY=${PYTHON:-python3}
VENV="$ROOT/.venv"
STAMPS="$VENV/.hvts-stamps"

hash_of() { cat "$@" | sha256sum | cut -c1-16; }
stamp_ok() { [ -f "$STAMPS/$1" ] && [ "$(cat "$STAMPS/$1")" = "$2" ]; }
stamp_set() { mkdir -p "$STAMPS"; echo "$2" > "$STAMPS/$1"; }

if [ ! -x "$VENV/bin/python" ]; then
  echo "[setup] creating virtualenv $VENV"
  "$PY" -m venv "$VENV"
fi
VPY="$VENV/bin/python"

h=$(hash_of requirements.txt)
if ! stamp_ok requirements "$h"; then
  echo "[setup] installing pinned requirements (about 30 s on first use)"
  "$VPY" -m pip install -q --disable-pip-version-check -r requirements.txt 2>&1 | { grep -v "is ignored: it is neither" || true; }
  stamp_set requirements "$h"
fi

h=$(hash_of requirements.txt scripts/setup_env.sh)
if ! stamp_ok cmake-exports "$h"; then
  echo "[setup] repairing the wheels' CMake exports"
  "$VPY" - <<'PYEOF'
import glob, sys, sysconfig, numpy
inc = sysconfig.get_paths()['include']
npinc = numpy.get_include()
n = 0
for f in glob.glob(sys.prefix + '/share/*/cmake/*.cmake'):
    text = open(f).read()
    if '/opt/python/' not in text:
        continue
    new = text.replace('/opt/python/cp311-cp311/lib/python3.11/site-packages/numpy/_core/include', npinc)
    new = new.replace('/opt/python/cp311-cp311/include/python3.11', inc)
    if new != text:
        open(f, 'w').write(new)
        n += 1
print(f'[setup] {n} CMake export files repaired')
PYEOF
  stamp_set cmake-exports "$h"
fi

h=$(hash_of requirements.txt msg_defs/CMakeLists.txt msg_defs/package.xml msg_defs/msg/*.msg)
if ! stamp_ok hvts_msgs "$h" || ! "$VPY" -c 'import hvts_msgs.msg' 2>/dev/null; then
  echo "[setup] building hvts_msgs from msg_defs/ with rosidl"
  rm -rf "$ROOT/build/hvts_msgs"; mkdir -p "$ROOT/build"
  export AMENT_PREFIX_PATH="$VENV" CMAKE_PREFIX_PATH="$VENV"
  export PATH="$VENV/bin:$PATH" VIRTUAL_ENV="$VENV"
  export LD_LIBRARY_PATH="$VENV/lib${LD_LIBRARY_PATH:+:$LD_LIBRARY_PATH}"
  cmake -S msg_defs -B build/hvts_msgs -DCMAKE_INSTALL_PREFIX="$VENV" \
    -DPython3_EXECUTABLE="$VPY" -DBUILD_TESTING=OFF -DCMAKE_BUILD_TYPE=Release > build/hvts_msgs.log 2>&1 \
    || { cat build/hvts_msgs.log; exit 1; }
  cmake --build build/hvts_msgs -j 2 >> build/hvts_msgs.log 2>&1 || { tail -50 build/hvts_msgs.log; exit 1; }
  cmake --install build/hvts_msgs >> build/hvts_msgs.log 2>&1 || { tail -50 build/hvts_msgs.log; exit 1; }
  stamp_set hvts_msgs "$h"
fi

h=$(hash_of setup.py setup.cfg package.xml)
if ! stamp_ok hvts_ros "$h"; then
  echo "[setup] installing hvts_ros (editable)"
  "$VPY" -m pip install -q --disable-pip-version-check --no-deps --no-build-isolation -e . 2>&1 | { grep -v "is ignored: it is neither" || true; }
  # setup.cfg puts the executables in lib/hvts_ros (the ros2 run layout); link them
  # into the venv's bin/ as well so that .venv/bin/hvts works
  for exe in "$VENV"/lib/hvts_ros/*; do ln -sf "$exe" "$VENV/bin/$(basename "$exe")"; done
  stamp_set hvts_ros "$h"
fi

# step 5 runs every time (a few links): it follows a moved or re-cloned work tree
mkdir -p "$VENV/share/ament_index/resource_index/packages" "$VENV/share/hvts_ros"
ln -sfn "$ROOT/resource/hvts_ros" "$VENV/share/ament_index/resource_index/packages/hvts_ros"
ln -sfn "$ROOT/package.xml" "$VENV/share/hvts_ros/package.xml"
ln -sfn "$ROOT/LICENSE" "$VENV/share/hvts_ros/LICENSE"
if [ -d "$VENV/share/hvts_ros/config" ] && [ ! -L "$VENV/share/hvts_ros/config" ]; then
  rm -rf "$VENV/share/hvts_ros/config"  # a copy from a non-editable install
fi
ln -sfn "$ROOT/config" "$VENV/share/hvts_ros/config"
