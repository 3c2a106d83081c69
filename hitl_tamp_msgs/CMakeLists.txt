cmake_minimum_required(VERSION 3.8)
project(hitl_tamp_msgs)

# The interfaces of the HITL-TAMP system, for C++ and Python users. The Rust crate in this
# folder (Cargo.toml) generates its own types from the same .msg/.srv/.action files; the
# std_interfaces/ folder holds Rust-only copies of standard interfaces and is not built here.

find_package(ament_cmake REQUIRED)
find_package(rosidl_default_generators REQUIRED)
find_package(builtin_interfaces REQUIRED)
find_package(geometry_msgs REQUIRED)
find_package(sensor_msgs REQUIRED)
find_package(std_msgs REQUIRED)
find_package(trajectory_msgs REQUIRED)

rosidl_generate_interfaces(${PROJECT_NAME}
  "msg/EpisodeEvent.msg"
  "msg/FleetStatus.msg"
  "msg/Literal.msg"
  "msg/ObjectState.msg"
  "msg/ObjectStateArray.msg"
  "msg/PlanAction.msg"
  "msg/RobotStatus.msg"
  "msg/Segment.msg"
  "msg/TaskState.msg"
  "srv/EnqueueRobot.srv"
  "srv/EstimateObjects.srv"
  "srv/PlanTamp.srv"
  "srv/ReleaseRobot.srv"
  "srv/ResetScene.srv"
  "action/RunEpisode.action"
  DEPENDENCIES builtin_interfaces geometry_msgs sensor_msgs std_msgs trajectory_msgs
)

ament_export_dependencies(rosidl_default_runtime)
ament_package()
