"""rosbag2 bags of a run: the format, the one writer and the one reader (rosbags, no rclpy)."""
