"""zsg_ros: the ROS 1 bridge to zsg-serve (`zsg_ros.bridge`). The action's generated message
classes (`zsg_ros.msg`) live in another directory (catkin's devel space, or target/ros/python
from `make ros-msgs`): the package path is extended to find them."""

__path__ = __import__("pkgutil").extend_path(__path__, __name__)
