"""The numpy / OpenCV core of prior_slam. Nothing below this package imports rclpy."""
