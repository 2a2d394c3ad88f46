<?xml version="1.0"?>
<!-- Replays a bag into the stair detector on simulated time.
     roslaunch stair_detector replay.launch bag:=/path/to/stairs.bag topic:=/velodyne_points rviz:=true -->
<launch>
  <arg name="bag" doc="bag file to play (required)"/>
  <arg name="topic" default="/velodyne_points" doc="the bag's sensor_msgs/PointCloud2 topic"/>
  <arg name="config" default="$(find stair_detector)/cfg/stair_detector.yaml"/>
  <arg name="gravity_frame" default="" doc="tf frame whose -z is gravity; the bag must hold /tf for it"/>
  <arg name="floor_frame" default="" doc="tf frame on the floor under the robot (base_footprint); the bag must hold /tf for it"/>
  <arg name="rviz" default="false"/>
  <arg name="fixed_frame" default="velodyne"/>
  <arg name="rate" default="1.0" doc="playback speed factor"/>
  <arg name="topics" default="$(arg topic)"
       doc="topics played, space-separated; add /tf /tf_static with gravity_frame (every one must get a subscriber)"/>
  <arg name="play_args" default="" doc="more rosbag play options, e.g. --loop or -s 10"/>
  <arg name="node_name" default="stair_detector"/>

  <param name="use_sim_time" value="true"/>

  <include file="$(find stair_detector)/launch/stair_detector.launch">
    <arg name="input" value="$(arg topic)"/>
    <arg name="config" value="$(arg config)"/>
    <arg name="gravity_frame" value="$(arg gravity_frame)"/>
    <arg name="floor_frame" value="$(arg floor_frame)"/>
    <arg name="rviz" value="$(arg rviz)"/>
    <arg name="fixed_frame" value="$(arg fixed_frame)"/>
    <arg name="node_name" value="$(arg node_name)"/>
  </include>

  <!-- Debian's rosbag play. It waits for a subscriber on every played topic (the detector needs a
       few seconds to import open3d), so no cloud of the bag is lost; publishes /clock from the bag. -->
  <node name="$(arg node_name)_player" pkg="rosbag" type="play" output="screen"
        args="--clock --wait-for-subscribers -r $(arg rate) $(arg play_args) --topics $(arg topics) --bags $(arg bag)"/>
</launch>
