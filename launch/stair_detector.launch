<?xml version="1.0"?>
<!-- The stair detector on a live PointCloud2 topic.
     roslaunch stair_detector stair_detector.launch input:=/velodyne_points gravity_frame:=base_footprint rviz:=true -->
<launch>
  <arg name="input" default="/velodyne_points" doc="sensor_msgs/PointCloud2 topic to analyse (remapped to the node's 'input')"/>
  <arg name="config" default="$(find stair_detector)/cfg/stair_detector.yaml"
       doc="detector parameters, loaded into the node's private namespace"/>
  <arg name="gravity_frame" default=""
       doc="tf frame whose -z is gravity (base_footprint, odom...); empty: up is estimated from each cloud"/>
  <arg name="floor_frame" default=""
       doc="tf frame whose origin lies on the floor under the robot, z up (base_footprint): the cloud frame's height in it is floor.sensor_height_m; empty: as configured"/>
  <arg name="gravity_timeout_s" default="0.05" doc="how long to wait for those tfs, per cloud"/>
  <arg name="rviz" default="false" doc="also start rviz with launch/stair_detector.rviz"/>
  <arg name="fixed_frame" default="velodyne" doc="rviz fixed frame (usually the cloud's frame_id)"/>
  <arg name="node_name" default="stair_detector"/>
  <arg name="output" default="screen"/>

  <node name="$(arg node_name)" pkg="stair_detector" type="stair_detector_node" output="$(arg output)">
    <remap from="input" to="$(arg input)"/>
    <rosparam command="load" file="$(arg config)"/>
    <param name="gravity_frame" type="str" value="$(arg gravity_frame)"/>
    <param name="floor_frame" type="str" value="$(arg floor_frame)"/>
    <param name="gravity_timeout_s" type="double" value="$(arg gravity_timeout_s)"/>
  </node>

  <node if="$(arg rviz)" name="$(arg node_name)_rviz" pkg="rviz" type="rviz"
        args="-d $(find stair_detector)/launch/stair_detector.rviz -f $(arg fixed_frame)"/>
</launch>
