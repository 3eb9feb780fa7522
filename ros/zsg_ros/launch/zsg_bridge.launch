<!-- The bridge beside an RGB-D camera driver (openni2_launch / realsense2_camera topic names;
     remap for others). zsg-serve runs elsewhere: `zsg serve` or its container.
     roslaunch zsg_ros zsg_bridge.launch server:=ws://127.0.0.1:8080/ws -->
<launch>
  <arg name="server" default="ws://127.0.0.1:8080/ws" doc="zsg-serve's stream URL"/>
  <arg name="api_key" default="" doc="zsg-serve's ZSG_API_KEY, when it has one"/>
  <arg name="mode" default="on_query" doc="on_query: a caption grounds the newest frame; continuous: every frame"/>
  <arg name="top_k" default="1"/>
  <arg name="min_score" default="0.0"/>
  <arg name="clouds" default="true" doc="publish the object's PointCloud2 and centroid"/>
  <arg name="compressed" default="false" doc="subscribe to image/compressed (JPEG/PNG, sent as it is)"/>
  <arg name="image" default="/camera/rgb/image_raw"/>
  <arg name="depth" default="/camera/depth_registered/image_raw"/>
  <arg name="camera_info" default="/camera/depth_registered/camera_info"/>
  <arg name="caption" default="/zsg/caption"/>

  <node pkg="zsg_ros" type="zsg_bridge" name="zsg_bridge" output="screen">
    <param name="server" value="$(arg server)"/>
    <param name="api_key" value="$(arg api_key)"/>
    <param name="mode" value="$(arg mode)"/>
    <param name="top_k" value="$(arg top_k)"/>
    <param name="min_score" value="$(arg min_score)"/>
    <param name="clouds" value="$(arg clouds)"/>
    <param name="compressed" value="$(arg compressed)"/>
    <remap from="image" to="$(arg image)"/>
    <remap from="image/compressed" to="$(arg image)/compressed"/>
    <remap from="depth" to="$(arg depth)"/>
    <remap from="camera_info" to="$(arg camera_info)"/>
    <remap from="caption" to="$(arg caption)"/>
  </node>
</launch>
