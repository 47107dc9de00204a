"""The messages of the FastSLAM node: pose with covariance, particles, path, map -> odom, regions.

Every builder takes plain numbers / arrays and a message family (rclpy by default), so the
same code serves the live node and bag writers. Frames: the estimate is in ``map``, odometry in
``odom``; the published map -> odom transform is the one that makes map -> odom -> base equal
to the estimate (REP 105).
"""
from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import numpy as np

from prior_slam.conversions.family import RCLPY, RclpyFamily, RosbagsFamily, header
from prior_slam.conversions.pose import fill_pose, pose2d_from_pose, quaternion_from_yaw
from prior_slam.conversions.time import stamp_to_ns
from prior_slam.errors import PoseError

Family = RclpyFamily | RosbagsFamily

# Rows / columns of x, y and yaw in a ROS 6x6 covariance (x, y, z, roll, pitch, yaw).
_COV_INDEX = (0, 1, 5)


# -- planar frames ---------------------------------------------------------------------------

def compose(a: Sequence[float], b: Sequence[float]) -> tuple[float, float, float]:
    """a (+) b: the pose ``b``, given in frame ``a``, expressed in a's parent frame."""
    c, s = math.cos(a[2]), math.sin(a[2])
    yaw = math.atan2(math.sin(a[2] + b[2]), math.cos(a[2] + b[2]))
    return (a[0] + c * b[0] - s * b[1], a[1] + s * b[0] + c * b[1], yaw)


def inverse(a: Sequence[float]) -> tuple[float, float, float]:
    c, s = math.cos(a[2]), math.sin(a[2])
    return (-c * a[0] - s * a[1], s * a[0] - c * a[1], -a[2])


def map_to_odom(map_pose: Sequence[float], odom_pose: Sequence[float]
                ) -> tuple[float, float, float]:
    """The map -> odom transform from the base's pose in map and in odom at the same instant."""
    return compose(map_pose, inverse(odom_pose))


# -- covariance ------------------------------------------------------------------------------

def covariance6(cov3: np.ndarray) -> np.ndarray:
    """Row-major 36 float64 of a ROS 6x6 covariance holding a planar (x, y, yaw) covariance."""
    cov3 = np.asarray(cov3, dtype=np.float64).reshape(3, 3)
    out = np.zeros((6, 6))
    out[np.ix_(_COV_INDEX, _COV_INDEX)] = cov3
    return out.reshape(36)


def covariance3(cov36: Sequence[float]) -> np.ndarray:
    """The planar (x, y, yaw) 3x3 block of a row-major ROS 6x6 covariance."""
    c = np.asarray(cov36, dtype=np.float64).reshape(6, 6)
    return c[np.ix_(_COV_INDEX, _COV_INDEX)].copy()


# -- messages out ----------------------------------------------------------------------------

def pose_with_covariance_msg(pose: Sequence[float], cov3: np.ndarray, frame_id: str,
                             stamp_ns: int, family: Family = RCLPY) -> Any:
    """geometry_msgs/PoseWithCovarianceStamped of a planar pose and its 3x3 covariance."""
    p = fill_pose(family.new('geometry_msgs/msg/Pose'), *pose)
    pwc = family.new('geometry_msgs/msg/PoseWithCovariance', pose=p,
                     covariance=covariance6(cov3))
    return family.new('geometry_msgs/msg/PoseWithCovarianceStamped',
                      header=header(family, stamp_ns, frame_id), pose=pwc)


def pose_array_msg(poses: np.ndarray, frame_id: str, stamp_ns: int,
                   family: Family = RCLPY) -> Any:
    """geometry_msgs/PoseArray of (N, 3) planar poses (the particles)."""
    out = [fill_pose(family.new('geometry_msgs/msg/Pose'), x, y, yaw)
           for x, y, yaw in np.asarray(poses, dtype=np.float64).reshape(-1, 3)]
    return family.new('geometry_msgs/msg/PoseArray', header=header(family, stamp_ns, frame_id),
                      poses=out)


def pose_stamped_msg(pose: Sequence[float], frame_id: str, stamp_ns: int,
                     family: Family = RCLPY) -> Any:
    return family.new('geometry_msgs/msg/PoseStamped', header=header(family, stamp_ns, frame_id),
                      pose=fill_pose(family.new('geometry_msgs/msg/Pose'), *pose))


def thin_path(rows: np.ndarray, max_poses: int) -> np.ndarray:
    """At most ``max_poses`` of (N, 4) rows t, x, y, yaw, spread evenly along the distance
    travelled, the first and the last always kept (a path to draw, not to measure)."""
    n = len(rows)
    if n <= max_poses:
        return rows
    s = np.concatenate([[0.0], np.cumsum(np.hypot(np.diff(rows[:, 1]), np.diff(rows[:, 2])))])
    idx = np.searchsorted(s, np.linspace(0.0, s[-1], max(max_poses - 1, 1)))
    idx = np.unique(np.concatenate([[0], np.minimum(idx, n - 1), [n - 1]]))
    return rows[idx]


def path_msg(poses: np.ndarray, frame_id: str, stamp_ns: int, family: Family = RCLPY,
             max_poses: int | None = None) -> Any:
    """nav_msgs/Path of (N, 4) rows t [s], x, y, yaw (thinned to ``max_poses``, thin_path)."""
    rows = np.asarray(poses, dtype=np.float64).reshape(-1, 4)
    if max_poses is not None:
        rows = thin_path(rows, max_poses)
    out = [pose_stamped_msg((x, y, yaw), frame_id, int(round(t * 1e9)), family)
           for t, x, y, yaw in rows]
    return family.new('nav_msgs/msg/Path', header=header(family, stamp_ns, frame_id), poses=out)


def transform_msg(transform: Sequence[float], parent: str, child: str, stamp_ns: int,
                  family: Family = RCLPY) -> Any:
    """geometry_msgs/TransformStamped of a planar transform parent -> child."""
    x, y, yaw = transform
    qx, qy, qz, qw = quaternion_from_yaw(yaw)
    tr = family.new('geometry_msgs/msg/Transform',
                    translation=family.new('geometry_msgs/msg/Vector3', x=float(x), y=float(y),
                                           z=0.0),
                    rotation=family.new('geometry_msgs/msg/Quaternion', x=qx, y=qy, z=qz, w=qw))
    return family.new('geometry_msgs/msg/TransformStamped',
                      header=header(family, stamp_ns, parent), child_frame_id=child,
                      transform=tr)


def _colour(family: Family, rgb: Sequence[float], alpha: float) -> Any:
    return family.new('std_msgs/msg/ColorRGBA', r=float(rgb[0]), g=float(rgb[1]),
                      b=float(rgb[2]), a=float(alpha))


def region_markers(regions: Sequence[Any], frame_id: str, stamp_ns: int,
                   colours: dict[str, Sequence[float]], family: Family = RCLPY,
                   namespace: str = 'prior_discrepancy', height: float = 0.05) -> Any:
    """visualization_msgs/MarkerArray: a DELETEALL, then per region a box and a text label.

    A region needs ``id, kind, bbox (x0, y0, x1, y1), centroid, area, confidence``. The box
    (CUBE over the bounding box, translucent, in the kind's colour) has id ``2 * id``, the label
    (TEXT_VIEW_FACING ``#id kind area``) ``2 * id + 1``, both in ``namespace``.
    """
    hdr = header(family, stamp_ns, frame_id)
    markers = [family.new('visualization_msgs/msg/Marker', header=hdr, ns=namespace, id=0,
                          action=3)]  # DELETEALL: regions that vanished go away
    for r in regions:
        x0, y0, x1, y1 = r.bbox
        rgb = colours.get(r.kind, (1.0, 1.0, 1.0))
        box_pose = fill_pose(family.new('geometry_msgs/msg/Pose'), (x0 + x1) / 2,
                             (y0 + y1) / 2, 0.0)
        box_pose.position.z = height / 2
        markers.append(family.new(
            'visualization_msgs/msg/Marker', header=hdr, ns=namespace, id=2 * int(r.id),
            type=1, action=0, pose=box_pose,  # CUBE, ADD
            scale=family.new('geometry_msgs/msg/Vector3', x=float(x1 - x0), y=float(y1 - y0),
                             z=float(height)),
            color=_colour(family, rgb, 0.5), frame_locked=True))
        text_pose = fill_pose(family.new('geometry_msgs/msg/Pose'), *r.centroid, 0.0)
        text_pose.position.z = 0.3
        markers.append(family.new(
            'visualization_msgs/msg/Marker', header=hdr, ns=namespace, id=2 * int(r.id) + 1,
            type=9, action=0, pose=text_pose,  # TEXT_VIEW_FACING, ADD
            scale=family.new('geometry_msgs/msg/Vector3', x=0.0, y=0.0, z=0.25),
            color=_colour(family, rgb, 1.0), frame_locked=True,
            text=f'#{r.id} {r.kind} {r.area:.2f} m2 ({100 * r.confidence:.0f}%)'))
    return family.new('visualization_msgs/msg/MarkerArray', markers=markers)


# -- messages in -----------------------------------------------------------------------------

def odometry_from_msg(msg: Any) -> tuple[int, tuple[float, float, float]]:
    """(stamp ns, (x, y, yaw)) of a nav_msgs/Odometry; PoseError on NaN or a bad quaternion."""
    try:
        return stamp_to_ns(msg.header.stamp), pose2d_from_pose(msg.pose.pose)
    except ValueError as err:
        raise PoseError(f'odometry: {err}') from err


def initial_pose_from_msg(msg: Any) -> tuple[tuple[float, float, float], np.ndarray]:
    """((x, y, yaw), 3x3 covariance) of a PoseWithCovarianceStamped (RViz 2D Pose Estimate)."""
    try:
        pose = pose2d_from_pose(msg.pose.pose)
    except ValueError as err:
        raise PoseError(f'initial pose: {err}') from err
    cov = covariance3(msg.pose.covariance)
    if not np.isfinite(cov).all():
        raise PoseError('initial pose: covariance holds non-finite values')
    # the filter draws the particles from it (FastSlam.reset_pose): a variance below zero
    # would raise there, inside the node's callback
    if np.linalg.eigvalsh(0.5 * (cov + cov.T)).min() < -1e-9:
        msg = (f'initial pose: the x, y, yaw covariance is not positive semi-definite '
               f'({np.round(cov, 6).tolist()})')
        raise PoseError(msg)
    return pose, cov
