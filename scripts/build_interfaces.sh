#!/usr/bin/env bash
# Build the loopgnn_interfaces messages (and tf2_msgs where none exists) with plain cmake into a venv.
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
# Steps: rewrite the wheels' exported Python/numpy include dirs to this venv's (idempotent); then, for each
# package, configure, build, install; then import the messages and load their typesupport to prove it works.
# tf2_msgs (the pose graph's map -> odom on /tf) is not among the PyPI wheels: when `import tf2_msgs` fails,
# or it was built here before, interfaces/tf2_msgs (the standard definitions) is built first; a tf2_msgs
# from elsewhere (a system ROS, AMENT_PREFIX_PATH) is used as it is.
# A rerun with nothing changed takes a few seconds. --clean removes the build dir and the installed files
# first. Fails loudly on any error.
set -euo pipefail

die() { echo "build_interfaces: error: $*" >&2; exit 1; }

[[ $# -ge 1 ]] || die "usage: $0 VENV [--clean]"
[[ -d "$1" ]] || die "venv '$1' does not exist: run 'make setup' (or python3 -m venv) first"
VENV=$(cd "$1" && pwd)
CLEAN=${2:-}
ROOT=$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)
BUILD_ROOT=${LOOPGNN_INTERFACES_BUILD_DIR:-$ROOT/build}
PY=$VENV/bin/python
JOBS=${LOOPGNN_BUILD_JOBS:-2}

[[ -x "$PY" ]] || die "$PY not found: '$VENV' is not a venv"
command -v cmake >/dev/null || die "cmake not found: install it (apt-get install cmake)"
command -v c++ >/dev/null || die "no C++ compiler: install one (apt-get install g++)"
for pkg in ament_cmake rosidl_default_generators rosidl_generator_py rosidl_typesupport_fastrtps_c; do
  [[ -d "$VENV/share/$pkg/cmake" ]] ||
    die "$VENV/share/$pkg missing: install the pinned requirements first (pip install -r requirements.txt)"
done

# Configure (once: later builds re-run configure by themselves when CMakeLists.txt or package.xml
# change), build and install package $1 of interfaces/.
build_package() {
  local name=$1 src=$ROOT/interfaces/$1 build=$BUILD_ROOT/$1
  [[ -f "$src/CMakeLists.txt" ]] || die "$src/CMakeLists.txt missing"
  mkdir -p "$build"
  # The venv's share/ holds the wheels' package.xml files and the build dir a copy of ours: keep colcon out.
  touch "$VENV/COLCON_IGNORE" "$build/COLCON_IGNORE"
  if [[ ! -f "$build/Makefile" ]] || ! grep -qx "CMAKE_INSTALL_PREFIX:PATH=$VENV" "$build/CMakeCache.txt"; then
    cmake -S "$src" -B "$build" -Wno-dev \
      -DCMAKE_BUILD_TYPE=Release \
      -DCMAKE_INSTALL_PREFIX="$VENV" \
      -DCMAKE_PREFIX_PATH="$VENV" \
      -DCMAKE_INSTALL_RPATH="$VENV/lib" \
      -DPython3_EXECUTABLE="$PY" \
      -DPython3_FIND_VIRTUALENV=ONLY \
      -DBUILD_TESTING=OFF >"$build/configure.log" 2>&1 ||
      { tail -n 40 "$build/configure.log" >&2; die "$name: cmake configure failed (full log: $build/configure.log)"; }
  fi
  cmake --build "$build" -j "$JOBS" >"$build/build.log" 2>&1 ||
    { grep -n -B2 -A8 -m5 "error" "$build/build.log" >&2 || tail -n 40 "$build/build.log" >&2
      die "$name: build failed (full log: $build/build.log)"; }
  cmake --install "$build" >"$build/install.log" 2>&1 ||
    { tail -n 40 "$build/install.log" >&2; die "$name: install failed (full log: $build/install.log)"; }
}

# Remove what an earlier run of this script installed for package $1, and its build dir.
clean_package() {
  local build=$BUILD_ROOT/$1
  if [[ -f "$build/install_manifest.txt" ]]; then
    xargs -d '\n' rm -f <"$build/install_manifest.txt"
  fi
  rm -rf "$build" "$VENV/lib/python3."*/site-packages/"$1" "$VENV/share/$1" "$VENV/include/$1"
}

if [[ "$CLEAN" == "--clean" ]]; then
  clean_package loopgnn_interfaces
  [[ -f "$BUILD_ROOT/tf2_msgs/install_manifest.txt" ]] && clean_package tf2_msgs
elif [[ -n "$CLEAN" ]]; then
  die "unknown option '$CLEAN' (expected --clean)"
fi

"$PY" "$ROOT/scripts/patch_ros_cmake_exports.py" "$VENV"

export AMENT_PREFIX_PATH="$VENV${AMENT_PREFIX_PATH:+:$AMENT_PREFIX_PATH}"
export CMAKE_PREFIX_PATH="$VENV${CMAKE_PREFIX_PATH:+:$CMAKE_PREFIX_PATH}"
export PATH="$VENV/bin:$PATH"
export LD_LIBRARY_PATH="$VENV/lib${LD_LIBRARY_PATH:+:$LD_LIBRARY_PATH}"

if [[ -f "$BUILD_ROOT/tf2_msgs/install_manifest.txt" ]] ||
  ! env -u _ROS_WHEELS_BOOTSTRAP_COMPLETE "$PY" -c "import tf2_msgs.msg" 2>/dev/null; then
  build_package tf2_msgs
else
  echo "build_interfaces: tf2_msgs exists already ($("$PY" -c "import tf2_msgs; print(tf2_msgs.__path__[0])")): not built"
fi
build_package loopgnn_interfaces

# Prove it: import in a fresh interpreter (through the wheels' bootstrapper) and load the C typesupport.
env -u _ROS_WHEELS_BOOTSTRAP_COMPLETE "$PY" - <<'EOF' || die "loopgnn_interfaces was installed but cannot be used"
from rclpy.type_support import check_for_type_support

from loopgnn_interfaces.msg import Keyframe, LoopClosure, LoopClosureArray
from tf2_msgs.msg import TFMessage

for cls in (Keyframe, LoopClosure, LoopClosureArray, TFMessage):
    check_for_type_support(cls)
print("loopgnn_interfaces: Keyframe, LoopClosure, LoopClosureArray importable with typesupport (and tf2_msgs)")
EOF
