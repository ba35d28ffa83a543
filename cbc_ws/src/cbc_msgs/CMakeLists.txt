cmake_minimum_required(VERSION 3.8)
project(cbc_msgs)

find_package(ament_cmake REQUIRED)
find_package(rosidl_default_generators REQUIRED)
find_package(std_msgs REQUIRED)
find_package(geometry_msgs REQUIRED)
find_package(builtin_interfaces REQUIRED)

rosidl_generate_interfaces(${PROJECT_NAME}
  "msg/Detection.msg"
  "msg/DetectionArray.msg"
  "msg/Neighbor.msg"
  "msg/NeighborArray.msg"
  "msg/InteractionGraph.msg"
  "msg/RobotState.msg"
  "msg/SwarmState.msg"
  "msg/NodeStats.msg"
  "msg/CameraStamps.msg"
  DEPENDENCIES std_msgs geometry_msgs builtin_interfaces
)

ament_export_dependencies(rosidl_default_runtime)
ament_package()
