"""The mathematics and the decisions of musculo_ros; nothing here imports ROS."""
