"""The method, free of ROS: nothing below this package imports rclpy or rosbags."""
