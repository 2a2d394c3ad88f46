"""ROS 1 glue (rospy): `detector_node` runs the detector on PointCloud2 topics; `messages` turns a
DetectionResult into ROS messages. Importing this package imports nothing from rospy: import the
submodules."""
