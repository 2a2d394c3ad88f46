cmake_minimum_required(VERSION 3.0.2)
project(stair_detector)

find_package(catkin REQUIRED)

# The Python package lives in src/stair_detector; setup.py tells catkin where.
catkin_python_setup()

catkin_package()

catkin_install_python(PROGRAMS
  scripts/stair_detector_node
  scripts/tilt_scan_assembler_node
  scripts/sim_tilt_laser_node
  scripts/stair-detector
  DESTINATION ${CATKIN_PACKAGE_BIN_DESTINATION}
)

install(DIRECTORY launch cfg
  DESTINATION ${CATKIN_PACKAGE_SHARE_DESTINATION}
)

if(CATKIN_ENABLE_TESTING)
  find_package(rostest REQUIRED)
  add_rostest(test/ros/detector_node.test)
endif()
