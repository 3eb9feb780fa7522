<?xml version="1.0"?>
<package format="3">
  <name>zsg_interfaces</name>
  <version>0.1.0</version>
  <description>The types of zsg-serve's ROS 2 node: the Ground service (a phrase in; found, detections, cloud, pose, extent out).</description>
  <maintainer email="zsg-serve@example.org">zsg-serve developers</maintainer>
  <license>Apache-2.0</license>

  <buildtool_depend>ament_cmake</buildtool_depend>
  <buildtool_depend>rosidl_default_generators</buildtool_depend>
  <depend>geometry_msgs</depend>
  <depend>sensor_msgs</depend>
  <depend>vision_msgs</depend>
  <exec_depend>rosidl_default_runtime</exec_depend>
  <member_of_group>rosidl_interface_packages</member_of_group>

  <export>
    <build_type>ament_cmake</build_type>
  </export>
</package>
