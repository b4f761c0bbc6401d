cmake_minimum_required(VERSION 3.8)
project(contingency_msgs)

find_package(ament_cmake REQUIRED)
find_package(rosidl_default_generators REQUIRED)
find_package(std_msgs REQUIRED)

rosidl_generate_interfaces(${PROJECT_NAME}
  "msg/PerceivedTarget.msg"
  "msg/PerceivedScene.msg"
  "msg/TargetTruth.msg"
  "msg/GroundTruth.msg"
  "msg/PolicyEstimate.msg"
  "msg/TargetBelief.msg"
  "msg/PlannerDecision.msg"
  "msg/PolicyAction.msg"
  "msg/PolicyDescription.msg"
  "msg/PolicyStatus.msg"
  "msg/PlannerPolicies.msg"
  "msg/EpisodeEvent.msg"
  DEPENDENCIES std_msgs
)

ament_export_dependencies(rosidl_default_runtime)
ament_package()
