<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>contingency_ros</name>
  <version>0.5.0</version>
  <description>Hierarchical contingency planning for an unprotected left turn: a vectorised
    simulator, Double-DQN optimal and contingency policies, a belief-based planner that rolls
    every policy out under sampled target behaviours, and the ROS 2 nodes around them.</description>
  <maintainer email="dev@contingency-ros.invalid">contingency_ros developers</maintainer>
  <license>Apache-2.0</license>

  <!-- Every package the code imports (checked by test/test_packaging.py). Python libraries
       by their rosdep keys; those without a key for Ubuntu noble (Jazzy) are installed by
       pip and listed in the README: numba, safetensors, mcap, mcap-ros2-support, zstandard,
       lz4. torch, gymnasium and matplotlib are only for training and plotting (pip extras
       `train` and `plot`): the nodes do not import them. -->
  <exec_depend>rclpy</exec_depend>
  <exec_depend>launch</exec_depend>
  <exec_depend>launch_ros</exec_depend>
  <exec_depend>ament_index_python</exec_depend>
  <exec_depend>rcl_interfaces</exec_depend>
  <exec_depend>lifecycle_msgs</exec_depend>
  <exec_depend>std_srvs</exec_depend>
  <exec_depend>contingency_msgs</exec_depend>
  <exec_depend>std_msgs</exec_depend>
  <exec_depend>geometry_msgs</exec_depend>
  <exec_depend>nav_msgs</exec_depend>
  <exec_depend>visualization_msgs</exec_depend>
  <depend>tf2_msgs</depend>
  <exec_depend>diagnostic_msgs</exec_depend>
  <exec_depend>rosgraph_msgs</exec_depend>
  <exec_depend>builtin_interfaces</exec_depend>
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-yaml</exec_depend>
  <exec_depend>python3-tqdm</exec_depend>

  <!-- What test/ imports beyond the above (setup.py's `test`, `train` and `view` extras), by
       rosdep key (a -pip key where rosdep installs it with pip). The bag tests read with
       mcap and mcap-ros2-support, exec dependencies above (README); the viewer test also needs
       foxglove-sdk (the `view` extra), which has no rosdep key. -->
  <test_depend>python3-pytest</test_depend>
  <test_depend>python3-pytest-timeout</test_depend>
  <test_depend>sensor_msgs</test_depend>
  <test_depend>python3-matplotlib</test_depend>
  <test_depend>python3-torch</test_depend>
  <test_depend>python3-gymnasium-pip</test_depend>
  <test_depend>python3-rosbags-pip</test_depend>
  <test_depend>python3-websockets</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
