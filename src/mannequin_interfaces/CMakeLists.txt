cmake_minimum_required(VERSION 3.8)
project(mannequin_interfaces)

find_package(ament_cmake REQUIRED)
find_package(rosidl_default_generators REQUIRED)
find_package(std_msgs REQUIRED)
find_package(geometry_msgs REQUIRED)
find_package(sensor_msgs REQUIRED)
find_package(shape_msgs REQUIRED)

rosidl_generate_interfaces(${PROJECT_NAME}
  "msg/RegionError.msg"
  "msg/JammingState.msg"
  "msg/ImitationRound.msg"
  "srv/SetJamming.srv"
  "srv/CaptureScan.srv"
  "srv/PredictDeformation.srv"
  "srv/EvaluateScan.srv"
  "srv/PlanImitation.srv"
  "action/MoveActuators.action"
  "action/ImitateBody.action"
  "action/PlanBody.action"
  "action/PredictSkin.action"
  DEPENDENCIES std_msgs geometry_msgs sensor_msgs shape_msgs
)

ament_export_dependencies(rosidl_default_runtime)
ament_package()
