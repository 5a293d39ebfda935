"""Conversions between ROS messages (rclpy classes or rosbags dataclasses) and core types."""
