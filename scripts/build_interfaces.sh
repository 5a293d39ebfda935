#!/usr/bin/env bash
# Build the loopgnn_interfaces messages with plain cmake and install them into a venv.
#
# Usage: scripts/build_interfaces.sh VENV [--clean]
#
# The ROS wheels (rclpy, rosidl_*, ament_cmake*) install a ROS prefix into the venv itself:
# VENV/share/<pkg>/cmake (CMake configs), VENV/lib/lib*.so (libraries), VENV/include, and their Python
# packages in VENV/lib/python3.X/site-packages. So the venv is the install prefix here too
# (CMAKE_INSTALL_PREFIX = CMAKE_PREFIX_PATH = AMENT_PREFIX_PATH = VENV): the generated Python package
# lands in site-packages and the typesupport libraries in VENV/lib, which the wheels' bootstrapper
# (ros_wheels_bootstrapper.pth) puts on LD_LIBRARY_PATH; an RPATH to VENV/lib is set as well.
#
# Steps: rewrite the wheels' exported Python/numpy include dirs to this venv's (idempotent), configure,
# build, install, then import the messages and load their typesupport to prove it works.
# A rerun with nothing changed takes a few seconds. --clean removes the build dir and the installed files
# first. Fails loudly on any error.
set -euo pipefail

die() { echo "build_interfaces: error: $*" >&2; exit 1; }

[[ $# -ge 1 ]] || die "usage: $0 VENV [--clean]"
[[ -d "$1" ]] || die "venv '$1' does not exist: run 'make setup' (or python3 -m venv) first"
VENV=$(cd "$1" && pwd)
CLEAN=${2:-}
ROOT=$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)
SRC=$ROOT/interfaces/loopgnn_interfaces
BUILD=${LOOPGNN_INTERFACES_BUILD_DIR:-$ROOT/build/loopgnn_interfaces}
PY=$VENV/bin/python
JOBS=${LOOPGNN_BUILD_JOBS:-2}

[[ -x "$PY" ]] || die "$PY not found: '$VENV' is not a venv"
[[ -f "$SRC/CMakeLists.txt" ]] || die "$SRC/CMakeLists.txt missing"
command -v cmake >/dev/null || die "cmake not found: install it (apt-get install cmake)"
command -v c++ >/dev/null || die "no C++ compiler: install one (apt-get install g++)"
for pkg in ament_cmake rosidl_default_generators rosidl_generator_py rosidl_typesupport_fastrtps_c; do
  [[ -d "$VENV/share/$pkg/cmake" ]] ||
    die "$VENV/share/$pkg missing: install the pinned requirements first (pip install -r requirements.txt)"
done

if [[ "$CLEAN" == "--clean" ]]; then
  if [[ -f "$BUILD/install_manifest.txt" ]]; then
    xargs -d '\n' rm -f <"$BUILD/install_manifest.txt"
  fi
  rm -rf "$BUILD" "$VENV/lib/python3."*/site-packages/loopgnn_interfaces "$VENV/share/loopgnn_interfaces" \
    "$VENV/include/loopgnn_interfaces"
elif [[ -n "$CLEAN" ]]; then
  die "unknown option '$CLEAN' (expected --clean)"
fi

"$PY" "$ROOT/scripts/patch_ros_cmake_exports.py" "$VENV"

export AMENT_PREFIX_PATH="$VENV${AMENT_PREFIX_PATH:+:$AMENT_PREFIX_PATH}"
export CMAKE_PREFIX_PATH="$VENV${CMAKE_PREFIX_PATH:+:$CMAKE_PREFIX_PATH}"
export PATH="$VENV/bin:$PATH"
export LD_LIBRARY_PATH="$VENV/lib${LD_LIBRARY_PATH:+:$LD_LIBRARY_PATH}"

mkdir -p "$BUILD"
# The venv's share/ holds the wheels' package.xml files and the build dir a copy of ours: keep colcon out.
touch "$VENV/COLCON_IGNORE" "$BUILD/COLCON_IGNORE"
# Configure once; later builds re-run configure by themselves when CMakeLists.txt or package.xml change.
if [[ ! -f "$BUILD/Makefile" ]] || ! grep -qx "CMAKE_INSTALL_PREFIX:PATH=$VENV" "$BUILD/CMakeCache.txt"; then
  cmake -S "$SRC" -B "$BUILD" -Wno-dev \
    -DCMAKE_BUILD_TYPE=Release \
    -DCMAKE_INSTALL_PREFIX="$VENV" \
    -DCMAKE_PREFIX_PATH="$VENV" \
    -DCMAKE_INSTALL_RPATH="$VENV/lib" \
    -DPython3_EXECUTABLE="$PY" \
    -DPython3_FIND_VIRTUALENV=ONLY \
    -DBUILD_TESTING=OFF >"$BUILD/configure.log" 2>&1 ||
    { tail -n 40 "$BUILD/configure.log" >&2; die "cmake configure failed (full log: $BUILD/configure.log)"; }
fi
cmake --build "$BUILD" -j "$JOBS" >"$BUILD/build.log" 2>&1 ||
  { grep -n -B2 -A8 -m5 "error" "$BUILD/build.log" >&2 || tail -n 40 "$BUILD/build.log" >&2
    die "build failed (full log: $BUILD/build.log)"; }
cmake --install "$BUILD" >"$BUILD/install.log" 2>&1 ||
  { tail -n 40 "$BUILD/install.log" >&2; die "install failed (full log: $BUILD/install.log)"; }

# Prove it: import in a fresh interpreter (through the wheels' bootstrapper) and load the C typesupport.
env -u _ROS_WHEELS_BOOTSTRAP_COMPLETE "$PY" - <<'EOF' || die "loopgnn_interfaces was installed but cannot be used"
from rclpy.type_support import check_for_type_support

from loopgnn_interfaces.msg import Keyframe, LoopClosure, LoopClosureArray

for cls in (Keyframe, LoopClosure, LoopClosureArray):
    check_for_type_support(cls)
print("loopgnn_interfaces: Keyframe, LoopClosure, LoopClosureArray importable with typesupport")
EOF
