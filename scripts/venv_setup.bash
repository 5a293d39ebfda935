# Source this file: the pip-installed ROS 2 Jazzy of a venv as a colcon underlay.
#
# Usage: source scripts/venv_setup.bash [VENV]      (default: the .venv of this clone, made by `make setup`)
#
# It is this machine's `source /opt/ros/jazzy/setup.bash`. The ros-* wheels install a ROS prefix into the
# venv itself (VENV/share/<pkg>/cmake, VENV/lib/lib*.so, the Python packages in site-packages), so the venv
# is the prefix that colcon, CMake and the ament index search: AMENT_PREFIX_PATH (where
# rosidl_typesupport_c finds the typesupport implementations at configure time), CMAKE_PREFIX_PATH,
# LD_LIBRARY_PATH and PATH (the venv's python runs the ament_python build and the installed executables).
# `make setup` has already rewritten the wheels' exported include dirs (scripts/patch_ros_cmake_exports.py).

_loopgnn_venv=${1:-$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)/.venv}
if [[ ! -x "$_loopgnn_venv/bin/python" || ! -d "$_loopgnn_venv/share/ament_cmake" ]]; then
  echo "venv_setup.bash: '$_loopgnn_venv' is not a venv with the ROS wheels: run 'make setup' first" >&2
  unset _loopgnn_venv
  return 1
fi
_loopgnn_venv=$(cd "$_loopgnn_venv" && pwd)
export VIRTUAL_ENV=$_loopgnn_venv
export PATH="$_loopgnn_venv/bin${PATH:+:$PATH}"
export AMENT_PREFIX_PATH="$_loopgnn_venv${AMENT_PREFIX_PATH:+:$AMENT_PREFIX_PATH}"
export CMAKE_PREFIX_PATH="$_loopgnn_venv${CMAKE_PREFIX_PATH:+:$CMAKE_PREFIX_PATH}"
export LD_LIBRARY_PATH="$_loopgnn_venv/lib${LD_LIBRARY_PATH:+:$LD_LIBRARY_PATH}"
export ROS_DISTRO=jazzy ROS_VERSION=2 ROS_PYTHON_VERSION=3
unset _loopgnn_venv
