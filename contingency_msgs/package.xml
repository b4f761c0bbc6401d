<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>contingency_msgs</name>
  <version>0.3.0</version>
  <description>Messages of the contingency_ros stack: the scene the planner may perceive
    (PerceivedScene, PerceivedTarget), the simulator's hidden ground truth (GroundTruth,
    TargetTruth) for recording and evaluation, the episode events (EpisodeEvent), the policies'
    descriptions and actions (PolicyDescription, PolicyAction) and the planner's decisions and
    view of the policies (PlannerDecision, PolicyEstimate, TargetBelief,
    PlannerPolicies, PolicyStatus).</description>
  <maintainer email="dev@contingency-ros.invalid">contingency_ros developers</maintainer>
  <license>Apache-2.0</license>

  <buildtool_depend>ament_cmake</buildtool_depend>
  <buildtool_depend>rosidl_default_generators</buildtool_depend>

  <depend>std_msgs</depend>

  <exec_depend>rosidl_default_runtime</exec_depend>

  <member_of_group>rosidl_interface_packages</member_of_group>

  <export>
    <build_type>ament_cmake</build_type>
  </export>
</package>
