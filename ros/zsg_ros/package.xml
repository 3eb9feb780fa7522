<?xml version="1.0"?>
<package format="2">
  <name>zsg_ros</name>
  <version>0.1.0</version>
  <description>Point at an object with words from ROS: a bridge node streaming RGB-D frames to zsg-serve and publishing the referred object's box, annotated image, point cloud and centroid; an actionlib Ground action.</description>
  <maintainer email="zsg-serve@example.org">zsg-serve developers</maintainer>
  <license>MIT</license>

  <buildtool_depend>catkin</buildtool_depend>
  <build_depend>message_generation</build_depend>
  <build_depend>actionlib_msgs</build_depend>
  <build_depend>sensor_msgs</build_depend>
  <build_depend>geometry_msgs</build_depend>
  <build_depend>std_msgs</build_depend>
  <exec_depend>message_runtime</exec_depend>
  <exec_depend>rospy</exec_depend>
  <exec_depend>actionlib</exec_depend>
  <exec_depend>actionlib_msgs</exec_depend>
  <exec_depend>message_filters</exec_depend>
  <exec_depend>sensor_msgs</exec_depend>
  <exec_depend>geometry_msgs</exec_depend>
  <exec_depend>std_msgs</exec_depend>
  <exec_depend>python3-numpy</exec_depend>
  <!-- The Python client of zsg-serve (clients/python: httpx, websockets >= 12) has no rosdep key:
       pip install ./clients/python into the Python that runs rospy (a venv with its system site packages). -->
  <exec_depend>python3-opencv</exec_depend>
</package>
