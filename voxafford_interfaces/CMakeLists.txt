cmake_minimum_required(VERSION 3.16)
project(voxafford_interfaces)

find_package(ament_cmake REQUIRED)
find_package(rosidl_default_generators REQUIRED)
find_package(sensor_msgs REQUIRED)
find_package(geometry_msgs REQUIRED)
find_package(builtin_interfaces REQUIRED)
find_package(action_msgs REQUIRED)

rosidl_generate_interfaces(${PROJECT_NAME}
  "msg/RankedGrasp.msg"
  "msg/StageTiming.msg"
  "srv/DetectAffordance.srv"
  "srv/Pick.srv"
  "srv/PlanGrasps.srv"
  "srv/ResetScene.srv"
  "action/Pick.action"
  DEPENDENCIES sensor_msgs geometry_msgs builtin_interfaces action_msgs
)

ament_export_dependencies(rosidl_default_runtime)
ament_package()
