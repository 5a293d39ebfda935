# tf2_msgs of ROS 2 Jazzy (geometry2), messages and service, for a machine whose ROS comes from the PyPI
# wheels, which ship no tf2_msgs. scripts/build_interfaces.sh builds it only when `import tf2_msgs` fails; on a
# system ROS the real package exists and this one is never built (COLCON_IGNORE keeps colcon away from it).
# The LookupTransform action of the original is left out: nothing here uses it.
cmake_minimum_required(VERSION 3.16)
project(tf2_msgs)

find_package(ament_cmake REQUIRED)
find_package(rosidl_default_generators REQUIRED)
find_package(builtin_interfaces REQUIRED)
find_package(geometry_msgs REQUIRED)

rosidl_generate_interfaces(${PROJECT_NAME}
  "msg/TF2Error.msg"
  "msg/TFMessage.msg"
  "srv/FrameGraph.srv"
  DEPENDENCIES builtin_interfaces geometry_msgs
)

ament_export_dependencies(rosidl_default_runtime)
ament_package()
