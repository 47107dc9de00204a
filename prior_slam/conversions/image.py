"""sensor_msgs/Image, CompressedImage (depth) and CameraInfo <-> arrays and Intrinsics.

Readers accept rclpy messages and rosbags dataclasses alike; builders make either family
(``family=RCLPY`` or ``ROSBAGS``). Pixel data is handed over as uint8 numpy arrays.
Depth conventions (REP 118): 16UC1 in millimetres with 0 = invalid, 32FC1 in metres with
NaN = invalid; arrays returned as metres are float32 with NaN where invalid.
"""
from __future__ import annotations

from typing import Any

import numpy as np

from prior_slam.conversions.family import RCLPY, RclpyFamily, RosbagsFamily, header
from prior_slam.core.depth import (
    MM,
    Intrinsics,
    decode_compressed_depth,
    decode_compressed_raw,
    depth_view,
    encode_compressed_depth,
    encode_png16,
    to_metres,
)
from prior_slam.errors import DepthImageError

Family = RclpyFamily | RosbagsFamily


def depth_raw_from_image_msg(msg: Any) -> np.ndarray:
    """The pixels of a depth Image as uint16 units or float32 metres (a view when possible)."""
    return depth_view(msg.data, str(msg.encoding), int(msg.width), int(msg.height),
                      int(msg.step), bool(msg.is_bigendian))


def depth_from_image_msg(msg: Any, depth_scale: float = MM) -> np.ndarray:
    """A depth Image (16UC1 / mono16 / 32FC1) as float32 metres, NaN where invalid."""
    return to_metres(depth_raw_from_image_msg(msg), depth_scale)


def depth_raw_from_compressed_msg(msg: Any) -> np.ndarray:
    """A compressed depth image (compressedDepth PNG / RVL, 16-bit PNG), unscaled."""
    return decode_compressed_raw(str(msg.format), msg.data)


def depth_from_compressed_msg(msg: Any, depth_scale: float = MM) -> np.ndarray:
    """A compressed depth image as float32 metres, NaN where invalid."""
    return decode_compressed_depth(str(msg.format), msg.data, depth_scale)


def _projection(msg: Any) -> tuple[float, float, float, float] | None:
    """(fx, fy, cx, cy) of a CameraInfo's projection matrix P (``p``; ROS 1 ``P``) when it is
    usable: 12 finite values, fx and fy > 0. None otherwise (unset, all zero, malformed)."""
    p = getattr(msg, 'p', None)
    if p is None:
        p = getattr(msg, 'P', None)
    if p is None:
        return None
    try:
        p = np.asarray(p, dtype=np.float64).reshape(-1)
    except (TypeError, ValueError):
        return None
    if p.size != 12:
        return None
    fx, fy, cx, cy = float(p[0]), float(p[5]), float(p[2]), float(p[6])
    if not (np.isfinite([fx, fy, cx, cy]).all() and fx > 0.0 and fy > 0.0):
        return None
    return fx, fy, cx, cy


def intrinsics_from_camera_info(msg: Any) -> Intrinsics:
    """Intrinsics of the image a CameraInfo describes, with its ROI and binning applied.

    fx, fy, cx, cy come from the projection matrix P (of the rectified image), as
    image_geometry and depthimage_to_laserscan take them, when P is usable (finite, fx and
    fy > 0); from K otherwise. Raises DepthImageError for an uncalibrated camera (K all zero)
    or a zero image size. A ROS 1 CameraInfo (read from a ROS 1 bag) names the matrices
    ``K`` and ``P``.
    """
    k = getattr(msg, 'k', None)
    if k is None:
        k = getattr(msg, 'K', None)
    if k is None:
        raise DepthImageError("camera info has no field 'k' (or ROS 1 'K')")
    k = np.asarray(k, dtype=np.float64).reshape(-1)
    if k.size != 9:
        msg_ = f'camera info field \'k\' must have 9 values, got {k.size}'
        raise DepthImageError(msg_)
    fx, fy, cx, cy = float(k[0]), float(k[4]), float(k[2]), float(k[5])
    if fx == 0.0 and fy == 0.0:
        raise DepthImageError("camera info field 'k' is all zero (the camera is uncalibrated)")
    projection = _projection(msg)
    if projection is not None:
        fx, fy, cx, cy = projection
    width, height = int(msg.width), int(msg.height)
    roi = msg.roi
    if int(roi.width) > 0 and int(roi.height) > 0:
        cx -= int(roi.x_offset)
        cy -= int(roi.y_offset)
        width, height = int(roi.width), int(roi.height)
    bx, by = max(int(msg.binning_x), 1), max(int(msg.binning_y), 1)
    if bx > 1 or by > 1:
        fx, cx, width = fx / bx, cx / bx, width // bx
        fy, cy, height = fy / by, cy / by, height // by
    if width < 1 or height < 1:
        msg_ = f'camera info image size must be at least 1 x 1, got {width} x {height}'
        raise DepthImageError(msg_)
    return Intrinsics(fx=fx, fy=fy, cx=cx, cy=cy, width=width, height=height)


def camera_info_msg(intrinsics: Intrinsics, stamp_ns: int = 0, frame_id: str = '',
                    family: Family = RCLPY) -> Any:
    """A CameraInfo of an undistorted pinhole camera with these intrinsics."""
    i = intrinsics
    k = np.array([i.fx, 0.0, i.cx, 0.0, i.fy, i.cy, 0.0, 0.0, 1.0])
    p = np.array([i.fx, 0.0, i.cx, 0.0, 0.0, i.fy, i.cy, 0.0, 0.0, 0.0, 1.0, 0.0])
    return family.new('sensor_msgs/msg/CameraInfo', header=header(family, stamp_ns, frame_id),
                      height=int(i.height), width=int(i.width), distortion_model='plumb_bob',
                      d=np.zeros(5, dtype=np.float64), k=k, r=np.eye(3).reshape(-1), p=p)


def _as_uint16(depth: np.ndarray, depth_scale: float) -> np.ndarray:
    depth = np.asarray(depth)
    if depth.dtype == np.uint16:
        return depth
    units = np.asarray(depth, dtype=np.float64) / depth_scale
    with np.errstate(invalid='ignore'):
        ok = np.isfinite(units) & (units > 0.0) & (units < 65535.5)
    return np.where(ok, np.rint(np.where(ok, units, 0.0)), 0.0).astype(np.uint16)


def depth_image_msg(depth: np.ndarray, encoding: str = '16UC1', stamp_ns: int = 0,
                    frame_id: str = '', family: Family = RCLPY,
                    depth_scale: float = MM) -> Any:
    """A depth Image ('16UC1' millimetres or '32FC1' metres) of float metres or uint16 units."""
    depth = np.asarray(depth)
    if depth.ndim != 2 or depth.size == 0:
        msg = f'depth image must be a non-empty 2-D array, got shape {depth.shape}'
        raise DepthImageError(msg)
    if encoding == '16UC1':
        pixels = np.ascontiguousarray(_as_uint16(depth, depth_scale), dtype='<u2')
    elif encoding == '32FC1':
        pixels = np.ascontiguousarray(to_metres(depth, depth_scale), dtype='<f4')
    else:
        msg = f'depth image encoding must be 16UC1 or 32FC1, got {encoding!r}'
        raise DepthImageError(msg)
    h, w = pixels.shape
    return family.new('sensor_msgs/msg/Image', header=header(family, stamp_ns, frame_id),
                      height=int(h), width=int(w), encoding=encoding, is_bigendian=0,
                      step=int(w * pixels.itemsize), data=pixels.reshape(-1).view(np.uint8))


def compressed_depth_msg(depth: np.ndarray, stamp_ns: int = 0, frame_id: str = '',
                         family: Family = RCLPY, encoding: str = '16UC1',
                         codec: str = 'png', depth_scale: float = MM) -> Any:
    """A CompressedImage as image_transport's compressedDepth publisher makes it.

    ``codec`` 'png' or 'rvl' (compressedDepth), or 'plain' for a bare 16-bit PNG ('16UC1; png').
    """
    if codec == 'plain':
        fmt, data = encode_png16(depth, depth_scale)
    else:
        fmt, data = encode_compressed_depth(depth, encoding, codec, depth_scale=depth_scale)
    return family.new('sensor_msgs/msg/CompressedImage',
                      header=header(family, stamp_ns, frame_id), format=fmt,
                      data=np.frombuffer(data, dtype=np.uint8))
