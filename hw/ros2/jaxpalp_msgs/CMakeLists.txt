cmake_minimum_required(VERSION 3.8)
project(jaxpalp_msgs)

find_package(ament_cmake REQUIRED)
find_package(rosidl_default_generators REQUIRED)
find_package(builtin_interfaces REQUIRED)
find_package(std_msgs REQUIRED)
find_package(geometry_msgs REQUIRED)

rosidl_generate_interfaces(${PROJECT_NAME}
  "msg/Session.msg"
  "msg/SweepCommand.msg"
  "msg/SweepRecord.msg"
  "msg/Belief.msg"
  "msg/Abort.msg"
  "msg/Resume.msg"
  "msg/Result.msg"
  "msg/Indentation.msg"
  "msg/Tactile.msg"
  "msg/Recording.msg"
  "msg/RigStatus.msg"
  "srv/FindZero.srv"
  "srv/SetStiffness.srv"
  "srv/GetStatus.srv"
  "srv/Stop.srv"
  "action/Sweep.action"
  DEPENDENCIES builtin_interfaces std_msgs geometry_msgs
)

ament_export_dependencies(rosidl_default_runtime)
ament_package()
