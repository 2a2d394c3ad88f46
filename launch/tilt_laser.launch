<?xml version="1.0"?>
<!-- A tilting 2D laser (Hokuyo URG-04LX on a pan-tilt unit) into the stair detector:
     LaserScan + tf -> tilt_scan_assembler (one PointCloud2 per sweep) -> stair_detector.
       roslaunch stair_detector tilt_laser.launch scan:=/scan fixed_frame:=base_link
       roslaunch stair_detector tilt_laser.launch sim:=true kind:=ascending seed:=3 rviz:=true
     The detector assumes the sensor near the cloud's origin: assemble in the robot's frame
     (base_link) while the robot stands still during a sweep, as in the thesis. -->
<launch>
  <arg name="sim" default="false" doc="also start the simulated tilting URG-04LX (sim_tilt_laser_node)"/>
  <arg name="kind" default="ascending" doc="sim: scene kind (ascending, descending, pitched, ramp, room)"/>
  <arg name="seed" default="0" doc="sim: scene seed"/>
  <arg name="scans_per_sweep" default="150" doc="sim: scans per nod (150 = 30 s period at 10 Hz)"/>
  <arg name="scan" default="/scan" doc="sensor_msgs/LaserScan topic of the tilting laser"/>
  <arg name="cloud" default="/input" doc="assembled sweeps (PointCloud2): the assembler's 'input', the detector's input"/>
  <arg name="fixed_frame" default="base_link" doc="frame the scans are assembled in (laser_assembler's ~fixed_frame)"/>
  <arg name="max_scans" default="400" doc="rolling buffer size and the most scans of one sweep"/>
  <arg name="tf_cache_time_secs" default="10.0" doc="tf cache; scans wait this long for their transform"/>
  <arg name="detector" default="true" doc="start stair_detector on the assembled sweeps"/>
  <arg name="config" default="$(find stair_detector)/cfg/stair_detector.yaml" doc="detector parameters"/>
  <arg name="gravity_frame" default="" doc="tf frame whose -z is gravity; empty: up estimated per cloud"/>
  <arg name="rviz" default="false" doc="also start rviz"/>
  <arg name="output" default="screen"/>

  <node if="$(arg sim)" name="sim_tilt_laser" pkg="stair_detector" type="sim_tilt_laser_node" output="$(arg output)">
    <remap from="scan" to="$(arg scan)"/>
    <param name="kind" type="str" value="$(arg kind)"/>
    <param name="seed" type="int" value="$(arg seed)"/>
    <param name="scans_per_sweep" type="int" value="$(arg scans_per_sweep)"/>
  </node>

  <node name="tilt_scan_assembler" pkg="stair_detector" type="tilt_scan_assembler_node" output="$(arg output)">
    <remap from="scan" to="$(arg scan)"/>
    <remap from="input" to="$(arg cloud)"/>
    <param name="fixed_frame" type="str" value="$(arg fixed_frame)"/>
    <param name="max_scans" type="int" value="$(arg max_scans)"/>
    <param name="tf_cache_time_secs" type="double" value="$(arg tf_cache_time_secs)"/>
  </node>

  <include if="$(arg detector)" file="$(find stair_detector)/launch/stair_detector.launch">
    <arg name="input" value="$(arg cloud)"/>
    <arg name="config" value="$(arg config)"/>
    <arg name="gravity_frame" value="$(arg gravity_frame)"/>
    <arg name="rviz" value="$(arg rviz)"/>
    <arg name="fixed_frame" value="$(arg fixed_frame)"/>
    <arg name="output" value="$(arg output)"/>
  </include>

  <!-- without the detector, rviz on the assembled cloud alone -->
  <node if="$(eval arg('rviz') and not arg('detector'))" name="tilt_laser_rviz" pkg="rviz" type="rviz"
        args="-d $(find stair_detector)/launch/stair_detector.rviz -f $(arg fixed_frame)"/>
</launch>
