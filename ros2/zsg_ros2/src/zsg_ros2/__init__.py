"""zsg-serve's ROS 2 node on Cyclone DDS: `python -m zsg_ros2 --ros-args -r image:=/camera/color/image_raw`."""
