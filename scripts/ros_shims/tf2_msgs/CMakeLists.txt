# Minimal stand-in for ROS 2 Jazzy's tf2_msgs (not on PyPI): only TFMessage, with the identical definition,
# so it is wire compatible with the real package. Built by scripts/setup_env.sh ONLY in the pip environment
# when `import tf2_msgs` fails; a ROS 2 Jazzy installation has the real package and never builds this.
cmake_minimum_required(VERSION 3.8)
project(tf2_msgs)

find_package(ament_cmake REQUIRED)
find_package(rosidl_default_generators REQUIRED)
find_package(geometry_msgs REQUIRED)

rosidl_generate_interfaces(${PROJECT_NAME}
  "msg/TFMessage.msg"
  DEPENDENCIES geometry_msgs
)

ament_export_dependencies(rosidl_default_runtime)
ament_package()
