"""nav_msgs/OccupancyGrid <-> arrays (bottom row first, as the message stores them)."""
from __future__ import annotations

import math
from typing import Any

import numpy as np

from prior_slam.conversions.family import RCLPY, RclpyFamily, RosbagsFamily, header
from prior_slam.conversions.pose import fill_pose, yaw_from_quaternion
from prior_slam.core.grid import GridSpec
from prior_slam.errors import MapFileError


def grid_to_msg(data: np.ndarray, spec: GridSpec, frame_id: str, stamp_ns: int = 0,
                family: RclpyFamily | RosbagsFamily = RCLPY) -> Any:
    """An OccupancyGrid holding int8 ``data`` (height, width; row 0 = bottom)."""
    if data.shape != spec.shape:
        msg = f'grid data shape {data.shape} does not match spec {spec.shape}'
        raise MapFileError(msg)
    origin = fill_pose(family.new('geometry_msgs/msg/Pose'), spec.origin_x, spec.origin_y, 0.0)
    hdr = header(family, stamp_ns, frame_id)
    info = family.new('nav_msgs/msg/MapMetaData', map_load_time=hdr.stamp,
                      resolution=float(spec.resolution), width=int(spec.width),
                      height=int(spec.height), origin=origin)
    flat = np.ascontiguousarray(data, dtype=np.int8).reshape(-1)
    return family.new('nav_msgs/msg/OccupancyGrid', header=hdr, info=info, data=flat)


def grid_from_msg(msg: Any) -> tuple[np.ndarray, GridSpec]:
    """(int8 data (height, width), spec) of an OccupancyGrid; raises MapFileError if invalid.

    Checked as nav2 checks maps: finite positive resolution, finite origin, non-empty frame_id,
    len(data) == width * height, and an axis-aligned origin (yaw 0).
    """
    info = msg.info
    # The message carries float32: 0.05 arrives as 0.05000000074505806; keep float32's digits.
    res = float(f'{float(info.resolution):.7g}')
    w, h = int(info.width), int(info.height)
    if not (math.isfinite(res) and res > 0):
        m = f'occupancy grid resolution must be > 0, got {res!r}'
        raise MapFileError(m)
    if w < 1 or h < 1:
        m = f'occupancy grid must be at least 1 x 1, got {w} x {h}'
        raise MapFileError(m)
    data = np.asarray(msg.data, dtype=np.int8)
    if data.size != w * h:
        m = f'occupancy grid data has {data.size} cells, expected width*height = {w * h}'
        raise MapFileError(m)
    if not str(msg.header.frame_id):
        raise MapFileError('occupancy grid header.frame_id is empty')
    ox, oy = float(info.origin.position.x), float(info.origin.position.y)
    if not (math.isfinite(ox) and math.isfinite(oy)):
        m = f'occupancy grid origin must be finite, got ({ox!r}, {oy!r})'
        raise MapFileError(m)
    try:
        yaw = yaw_from_quaternion(info.origin.orientation)
    except ValueError as err:
        raise MapFileError(f'occupancy grid origin orientation: {err}') from err
    if abs(yaw) > 1e-6:
        m = f'occupancy grid origin must be axis aligned (yaw 0), got yaw {yaw!r}'
        raise MapFileError(m)
    return data.reshape(h, w), GridSpec(res, w, h, ox, oy)


def p_occ_from_data(data: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(P(occupied), unknown mask) from OccupancyGrid values (0..100, -1 unknown)."""
    unknown = data < 0
    p = np.where(unknown, 50, np.clip(data, 0, 100)).astype(np.float64) / 100.0
    return p, unknown
