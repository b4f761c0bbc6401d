<?xml version="1.0" encoding="UTF-8" ?>
<!--
  contingency_ros's default Fast DDS participant profile (Fast DDS 2.14, ROS 2 Jazzy's).
  Only the participant discovery timing differs from Fast DDS's defaults:
  - leaseAnnouncement 0.5 s (default 3 s): a participant that started before another learns of
    it at the other's next announcement, so the stack's nodes, started together, find each
    other's services within about half a second instead of about three;
  - leaseDuration 5 s (default 20 s): a node that died without leaving (SIGKILL) leaves the
    graph after 5 s.
  Transports, QoS and the discovery range (ROS_AUTOMATIC_DISCOVERY_RANGE) stay as rmw_fastrtps
  sets them. The nodes use it only where FASTRTPS_DEFAULT_PROFILES_FILE is unset
  (contingency_ros.ros.runtime_env.prepare_environment): a profile of your own wins.
-->
<profiles xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">
  <participant profile_name="contingency_ros_discovery" is_default_profile="true">
    <rtps>
      <builtin>
        <discovery_config>
          <leaseDuration><sec>5</sec></leaseDuration>
          <leaseAnnouncement><sec>0</sec><nanosec>500000000</nanosec></leaseAnnouncement>
        </discovery_config>
      </builtin>
    </rtps>
  </participant>
</profiles>
