"""Planar poses: quaternions, Pose / Odometry / TransformStamped <-> (x, y, yaw)."""
from __future__ import annotations

import math
from typing import Any

from prior_slam.errors import PoseError

# The robot's body frames (REP 105): a scan in one of them needs no mounting transform.
BASE_FRAMES = ('base_link', 'base_footprint')


def is_base_frame(frame: str) -> bool:
    """Whether ``frame`` is a body frame of BASE_FRAMES, namespaced or not
    (``robot1/base_link`` as a multi-robot or TurtleBot 4 namespace gives it)."""
    return frame.strip('/').rsplit('/', 1)[-1] in BASE_FRAMES


def z_axis_down(q: Any) -> bool:
    """Whether a frame with rotation ``q`` (a quaternion message) has its z axis pointing
    down in its parent (a 2-D scanner mounted upside down: its scans turn clockwise)."""
    x, y, w = float(q.x), float(q.y), float(q.w)
    z = float(q.z)
    n = x * x + y * y + z * z + w * w
    if not math.isfinite(n) or n == 0.0:
        return False
    return 1.0 - 2.0 * (x * x + y * y) / n < -0.5


def is_optical(q: Any) -> bool:
    """Whether a frame with rotation ``q`` has its z axis in its parent's plane: an optical
    frame (REP 103: z forward, x right, y down), as a camera's is, looks along z."""
    x, y, z, w = float(q.x), float(q.y), float(q.z), float(q.w)
    n = x * x + y * y + z * z + w * w
    if not math.isfinite(n) or n == 0.0:
        return False
    return abs(1.0 - 2.0 * (x * x + y * y) / n) < 0.5


def turned_over(q: Any) -> bool:
    """Whether a frame with rotation ``q`` is mounted upside down in its parent, so the planar
    scan made from it turns clockwise and must be mirrored (Scan.mirrored).

    A scanner frame (z axis out of the parent's plane) is upside down when its z axis points
    down (:func:`z_axis_down`). An optical frame (:func:`is_optical`) is upside down when its
    y axis, which points down in an upright camera's image, points up: the camera is rolled
    about its optical axis and its image is turned over, left-right and top-bottom.
    """
    if not is_optical(q):
        return z_axis_down(q)
    x, y, z, w = float(q.x), float(q.y), float(q.z), float(q.w)
    n = x * x + y * y + z * z + w * w
    # z component of the frame's y axis in the parent
    return 2.0 * (y * z + w * x) / n > 0.5


def yaw_from_quaternion(q: Any, tolerance: float = 0.05) -> float:
    """Yaw of a quaternion message; raises PoseError if it is NaN or far from unit length.

    Quaternions within ``tolerance`` of unit length are normalised (drivers send slightly
    off-unit ones); all-zero, NaN and clearly non-unit ones are refused.
    """
    x, y, z, w = float(q.x), float(q.y), float(q.z), float(q.w)
    n = math.sqrt(x * x + y * y + z * z + w * w)
    if not math.isfinite(n) or abs(n - 1.0) > tolerance:
        msg = f'orientation quaternion must be unit length, got norm {n!r}'
        raise PoseError(msg)
    x, y, z, w = x / n, y / n, z / n, w / n
    return math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))


def quaternion_from_yaw(yaw: float) -> tuple[float, float, float, float]:
    """(x, y, z, w) of a rotation by ``yaw`` about z."""
    return (0.0, 0.0, math.sin(yaw / 2.0), math.cos(yaw / 2.0))


def pose2d_from_pose(pose: Any) -> tuple[float, float, float]:
    """(x, y, yaw) of a geometry_msgs/Pose; raises PoseError on NaN/inf position."""
    x, y = float(pose.position.x), float(pose.position.y)
    if not (math.isfinite(x) and math.isfinite(y)):
        msg = f'pose position must be finite, got ({x!r}, {y!r})'
        raise PoseError(msg)
    return x, y, yaw_from_quaternion(pose.orientation)


def fill_pose(pose: Any, x: float, y: float, yaw: float) -> Any:
    """Write (x, y, yaw) into a geometry_msgs/Pose message in place and return it."""
    pose.position.x, pose.position.y, pose.position.z = float(x), float(y), 0.0
    qx, qy, qz, qw = quaternion_from_yaw(yaw)
    pose.orientation.x, pose.orientation.y = qx, qy
    pose.orientation.z, pose.orientation.w = qz, qw
    return pose


def odometry_msg(pose: tuple[float, float, float], velocity: tuple[float, float], frame_id: str,
                 child_frame_id: str, stamp_ns: int, family: Any = None,
                 pose_covariance: Any = None, twist_covariance: Any = None) -> Any:
    """A nav_msgs/Odometry of a planar robot: pose (x, y, yaw) in ``frame_id`` and body
    velocity (forward m/s, turn rad/s) in ``child_frame_id``; covariances are 36 floats."""
    import numpy as np

    from prior_slam.conversions.family import RCLPY, header

    fam = RCLPY if family is None else family
    msg = fam.new('nav_msgs/msg/Odometry', header=header(fam, stamp_ns, frame_id),
                  child_frame_id=child_frame_id)
    fill_pose(msg.pose.pose, *pose)
    msg.twist.twist.linear.x = float(velocity[0])
    msg.twist.twist.angular.z = float(velocity[1])
    for target, cov in ((msg.pose, pose_covariance), (msg.twist, twist_covariance)):
        if cov is not None:
            values = np.asarray(cov, dtype=np.float64).reshape(36)
            target.covariance = values if fam.name == 'rosbags' else values.tolist()
    return msg


def transform_stamped_msg(translation: tuple[float, float, float],
                          rotation: tuple[float, float, float, float], parent: str, child: str,
                          stamp_ns: int, family: Any = None) -> Any:
    """A geometry_msgs/TransformStamped (3-D translation, quaternion x, y, z, w)."""
    from prior_slam.conversions.family import RCLPY, header

    fam = RCLPY if family is None else family
    msg = fam.new('geometry_msgs/msg/TransformStamped', header=header(fam, stamp_ns, parent),
                  child_frame_id=child)
    t, q = msg.transform.translation, msg.transform.rotation
    t.x, t.y, t.z = (float(v) for v in translation)
    q.x, q.y, q.z, q.w = (float(v) for v in rotation)
    return msg
