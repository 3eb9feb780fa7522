"""`python -m zsg_ros2 [--ros-args -r FROM:=TO -p NAME:=VALUE ...]`: the node (zsg_ros2.node)."""

import sys

from .node import main

sys.exit(main())
