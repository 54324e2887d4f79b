cmake_minimum_required(VERSION 3.16)
project(voxafford_interfaces)

find_package(ament_cmake REQUIRED)
find_package(rosidl_default_generators REQUIRED)
find_package(sensor_msgs REQUIRED)
find_package(geometry_msgs REQUIRED)
find_package(builtin_interfaces REQUIRED)

rosidl_generate_interfaces(${PROJECT_NAME}
  "msg/StageTiming.msg"
  "srv/DetectAffordance.srv"
  "srv/Pick.srv"
  "srv/ResetScene.srv"
  DEPENDENCIES sensor_msgs geometry_msgs builtin_interfaces
)

ament_export_dependencies(rosidl_default_runtime)
ament_package()
