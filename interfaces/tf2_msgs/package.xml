<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>tf2_msgs</name>
  <version>0.36.0</version>
  <description>The standard tf2_msgs messages that /tf and /tf_static carry (TFMessage) and
    tf2's error report (TF2Error), written from their published definitions so that a venv
    with the PyPI ROS 2 wheels and no ROS install has them (scripts/build_msgs.sh builds this
    package only where no tf2_msgs is importable). The service FrameGraph and the action
    LookupTransform of the full package are not part of it.</description>
  <maintainer email="dev@contingency-ros.invalid">contingency_ros developers</maintainer>
  <license>Apache-2.0</license>

  <buildtool_depend>ament_cmake</buildtool_depend>
  <buildtool_depend>rosidl_default_generators</buildtool_depend>

  <depend>geometry_msgs</depend>

  <exec_depend>rosidl_default_runtime</exec_depend>

  <member_of_group>rosidl_interface_packages</member_of_group>

  <export>
    <build_type>ament_cmake</build_type>
  </export>
</package>
