cmake_minimum_required(VERSION 3.19)  # cmake_language(DEFER)
project(kilobot_interfaces)

find_package(ament_cmake REQUIRED)
find_package(rosidl_default_generators REQUIRED)
find_package(action_msgs REQUIRED)
find_package(rcl_interfaces REQUIRED)

rosidl_generate_interfaces(${PROJECT_NAME}
  "msg/Tick.msg"
  "msg/Hit.msg"
  "msg/WeibullFit.msg"
  "msg/FirstPassageFit.msg"
  "msg/Summary.msg"
  "msg/TrialEvent.msg"
  "srv/GetSummary.srv"
  "action/Evaluate.action"
  DEPENDENCIES action_msgs rcl_interfaces
)

include("${CMAKE_CURRENT_SOURCE_DIR}/../cmake/wheel_include_fix.cmake")
kilobot_drop_missing_includes()

ament_export_dependencies(rosidl_default_runtime)
ament_package()
