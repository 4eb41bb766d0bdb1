"""The ROS 2 nodes of musculo_ros and their support; kept light to import."""
