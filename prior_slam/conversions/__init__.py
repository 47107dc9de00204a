"""The only place where ROS messages meet numpy arrays.

Functions here read rclpy messages and rosbags dataclasses alike (they share field names) and
build output messages of whichever family the caller passes (a message class). One module per
message family: grid (OccupancyGrid), scan (LaserScan), image (Image, CompressedImage,
CameraInfo), pose (Odometry, Pose, quaternions, Path, TransformStamped), time (stamps).
"""
