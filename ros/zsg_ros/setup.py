"""catkin_python_setup() reads this: the zsg_ros Python package lives in src/."""

from catkin_pkg.python_setup import generate_distutils_setup
from setuptools import setup

setup(**generate_distutils_setup(packages=["zsg_ros"], package_dir={"": "src"}))
