cmake_minimum_required(VERSION 3.0.2)
project(zsg_ros)

find_package(catkin REQUIRED COMPONENTS message_generation actionlib_msgs sensor_msgs geometry_msgs std_msgs)

catkin_python_setup()
add_action_files(DIRECTORY action FILES Ground.action)
generate_messages(DEPENDENCIES actionlib_msgs sensor_msgs geometry_msgs std_msgs)
catkin_package(CATKIN_DEPENDS message_runtime actionlib_msgs sensor_msgs geometry_msgs std_msgs)

catkin_install_python(PROGRAMS nodes/zsg_bridge DESTINATION ${CATKIN_PACKAGE_BIN_DESTINATION})
install(DIRECTORY launch DESTINATION ${CATKIN_PACKAGE_SHARE_DESTINATION})
