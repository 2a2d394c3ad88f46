<?xml version="1.0"?>
<package format="3">
  <name>stair_detector</name>
  <version>0.1.0</version>
  <description>Finds staircases in laser point clouds (Velodyne HDL-32E, tilting Hokuyo URG-04LX) and
    measures them: floor, steps, rise, run, width, slope, height, edge distances and railing.</description>
  <maintainer email="stair-detector@example.org">stair_detector developers</maintainer>
  <license>BSD-3-Clause</license>

  <buildtool_depend>catkin</buildtool_depend>

  <exec_depend>rospy</exec_depend>
  <exec_depend>sensor_msgs</exec_depend>
  <exec_depend>std_msgs</exec_depend>
  <exec_depend>geometry_msgs</exec_depend>
  <exec_depend>visualization_msgs</exec_depend>
  <exec_depend>diagnostic_msgs</exec_depend>
  <exec_depend>tf2_ros</exec_depend>
  <exec_depend>tf2_msgs</exec_depend>
  <exec_depend>genpy</exec_depend>
  <exec_depend>rosbag</exec_depend>
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-yaml</exec_depend>
  <!-- open3d, rosbags, matplotlib and tqdm come from PyPI: `make setup` installs them in .venv -->

  <test_depend>rostest</test_depend>
</package>
