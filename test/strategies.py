"""Hypothesis strategies for the messages prior_slam's nodes read, valid and broken.

Every strategy builds real rclpy messages (the types the nodes subscribe to). The broken ones
cover what drivers and bags actually send: sizes that disagree with ``step`` or ``width *
height``, empty arrays, NaN / inf / negative ranges and depths, zero or negative resolutions,
huge claimed dimensions with tiny data (so memory stays bounded: a node must check sizes before
allocating), non-unit quaternions, stamps that jump backwards and forwards, unknown encodings.
"""
from __future__ import annotations

import math
from typing import Any

import numpy as np
from hypothesis import strategies as st

from prior_slam.conversions.family import RCLPY, header

T0_NS = 1_000_000_000_000  # 1000 s: fuzzed stamps live around here, valid follow-ups later

SPECIAL_FLOATS = [0.0, -0.0, 1.0, -1.0, math.nan, math.inf, -math.inf, 1e-9, 1e30, -1e30]
HUGE_DIMS = [0, 1, 2, 640, 2**16, 2**31 - 1, 2**32 - 1]
ENCODINGS = ['16UC1', '32FC1', 'mono16', 'rgb8', 'bgr8', 'mono8', '8UC1', '16SC1', '64FC1', '',
             'garbage', '16uc1']
FORMATS = ['16UC1; compressedDepth png', '16UC1; compressedDepth rvl', '32FC1; compressedDepth',
           '16UC1; compressedDepth', '16UC1; png', 'mono16; png', 'png', 'jpeg', 'rgb8; jpeg',
           '', 'garbage; compressedDepth zzz']

# Floats a float32 / float64 message field accepts, with the special values over-represented.
any_float = st.one_of(st.sampled_from(SPECIAL_FLOATS),
                      st.floats(allow_nan=True, allow_infinity=True, width=32))
small_float = st.floats(-10.0, 10.0, allow_nan=False, width=32)
dims = st.one_of(st.sampled_from(HUGE_DIMS), st.integers(0, 64))


def stamps(base_ns: int = T0_NS) -> st.SearchStrategy[int]:
    """Stamps near ``base_ns`` that may jump seconds to years backwards or forwards."""
    jump = st.one_of(st.integers(-2_000_000_000, 2_000_000_000),
                     st.sampled_from([-10**12, -10**15, 10**12, 10**15, -base_ns, 0]))
    return jump.map(lambda j: max(0, min(base_ns + j, (2**31 - 1) * 10**9)))


def _header(stamp_ns: int, frame_id: str) -> Any:
    return header(RCLPY, stamp_ns, frame_id)


frame_ids = st.sampled_from(['', 'camera_depth_frame', 'laser', 'odom', 'map', 'base_link',
                             'x' * 300])


@st.composite
def byte_data(draw: st.DrawFn, max_size: int = 4096) -> np.ndarray:
    """Pixel bytes: empty, random, or a random length of zeros (kept small)."""
    size = draw(st.one_of(st.sampled_from([0, 1, 2, 3, 4, 7, 8]), st.integers(0, max_size)))
    if draw(st.booleans()):
        return np.zeros(size, dtype=np.uint8)
    seed = draw(st.integers(0, 2**32 - 1))
    return np.random.default_rng(seed).integers(0, 256, size, dtype=np.uint8)


@st.composite
def depth_images(draw: st.DrawFn) -> Any:
    """sensor_msgs/Image, mostly malformed, sometimes well formed with hostile depths."""
    stamp = draw(stamps())
    frame = draw(frame_ids)
    if draw(st.booleans()):
        # Well formed layout, hostile content: NaN / inf / negative / zero / huge depths.
        enc = draw(st.sampled_from(['16UC1', '32FC1', 'mono16']))
        w, h = draw(st.integers(1, 48)), draw(st.integers(1, 24))
        itemsize = 4 if enc == '32FC1' else 2
        pad = draw(st.sampled_from([0, 0, 1, 2, 3, 8]))
        step = w * itemsize + pad
        big = draw(st.booleans())
        if enc == '32FC1':
            fill = draw(st.sampled_from([math.nan, math.inf, -math.inf, -1.0, 0.0, 1.5, 1e30]))
            vals = np.full((h, w), fill, dtype='>f4' if big else '<f4')
            vals[::2, ::3] = draw(st.floats(-5.0, 20.0, width=32))
        else:
            vals = np.full((h, w), draw(st.sampled_from([0, 1, 400, 1500, 65535])),
                           dtype='>u2' if big else '<u2')
        rows = vals.view(np.uint8).reshape(h, w * itemsize)
        data = np.zeros((h, step), dtype=np.uint8)
        data[:, :w * itemsize] = rows
        data = data.reshape(-1)
        if draw(st.booleans()):
            data = data[:draw(st.integers(0, data.size))]      # truncated
        return RCLPY.new('sensor_msgs/msg/Image', header=_header(stamp, frame), height=h,
                         width=w, encoding=enc, is_bigendian=int(big), step=step, data=data)
    w, h = draw(dims), draw(dims)
    step = draw(st.one_of(st.sampled_from([0, 1, 2 * w % 2**32, 4 * w % 2**32, 2**32 - 1]),
                          st.integers(0, 2**32 - 1)))
    return RCLPY.new('sensor_msgs/msg/Image', header=_header(stamp, frame), height=h, width=w,
                     encoding=draw(st.sampled_from(ENCODINGS)),
                     is_bigendian=draw(st.sampled_from([0, 1, 255])), step=step,
                     data=draw(byte_data()))


def _png(depth: np.ndarray) -> bytes:
    import cv2

    ok, buf = cv2.imencode('.png', depth)
    assert ok
    return buf.tobytes()


@st.composite
def compressed_depth_images(draw: st.DrawFn) -> Any:
    """sensor_msgs/CompressedImage: unknown formats, random or truncated PNG / RVL payloads."""
    fmt = draw(st.sampled_from(FORMATS))
    kind = draw(st.sampled_from(['random', 'png', 'png_header', 'truncated_png', 'png8']))
    if kind == 'random':
        data = draw(byte_data(512)).tobytes()
    else:
        h, w = draw(st.integers(1, 16)), draw(st.integers(1, 16))
        img = np.full((h, w), draw(st.sampled_from([0, 700, 65535])), np.uint16)
        if kind == 'png8':
            img = img.astype(np.uint8)
        png = _png(img)
        if kind == 'png_header':   # compressedDepth: a 12-byte config header then the PNG
            hdr = np.array([draw(st.sampled_from([0, 1, 2, 99]))], '<i4').tobytes()
            hdr += np.array([draw(any_float), draw(any_float)], '<f4').tobytes()
            png = hdr + png
        if kind == 'truncated_png':
            png = png[:draw(st.integers(0, len(png) - 1))]
        data = png
    return RCLPY.new('sensor_msgs/msg/CompressedImage',
                     header=_header(draw(stamps()), draw(frame_ids)), format=fmt,
                     data=np.frombuffer(data, dtype=np.uint8))


@st.composite
def camera_infos(draw: st.DrawFn) -> Any:
    """sensor_msgs/CameraInfo with zero / NaN / negative K, ROI and binning, odd sizes."""
    msg = RCLPY.new('sensor_msgs/msg/CameraInfo', header=_header(draw(stamps()), draw(frame_ids)))
    msg.width, msg.height = draw(dims), draw(dims)
    k = np.array([draw(any_float), 0.0, draw(any_float), 0.0, draw(any_float), draw(any_float),
                  0.0, 0.0, 1.0])
    if draw(st.booleans()):
        k[:] = 0.0
    msg.k = k
    msg.distortion_model = draw(st.sampled_from(['plumb_bob', '', 'equidistant', 'weird']))
    msg.d = [draw(any_float) for _ in range(draw(st.integers(0, 8)))]
    msg.binning_x, msg.binning_y = draw(st.sampled_from([0, 1, 2, 2**32 - 1])), draw(
        st.sampled_from([0, 1, 3]))
    roi = msg.roi
    roi.x_offset, roi.y_offset = draw(dims), draw(dims)
    roi.width, roi.height = draw(dims), draw(dims)
    return msg


@st.composite
def laser_scans(draw: st.DrawFn, base_ns: int = T0_NS) -> Any:
    """sensor_msgs/LaserScan: empty, NaN/inf/negative ranges, inconsistent or NaN angles."""
    n = draw(st.one_of(st.sampled_from([0, 1, 2, 360]), st.integers(0, 1200)))
    fill = draw(st.sampled_from([math.nan, math.inf, -math.inf, -1.0, 0.0, 2.0, 1e30]))
    ranges = np.full(n, fill, dtype=np.float32)
    if n and draw(st.booleans()):
        seed = draw(st.integers(0, 2**32 - 1))
        ranges[::2] = np.random.default_rng(seed).uniform(-1.0, 12.0, ranges[::2].size)
    if draw(st.booleans()):
        a_min, inc = -math.pi, 2 * math.pi / max(n, 1)
        a_max = a_min + inc * (n - 1)
    else:
        a_min, a_max, inc = draw(any_float), draw(any_float), draw(any_float)
    r_min = draw(st.one_of(st.sampled_from([0.0, 0.05, -1.0, math.nan, 50.0]), small_float))
    r_max = draw(st.one_of(st.sampled_from([8.0, 0.0, -8.0, math.inf, math.nan, 1e6, 1e30]),
                           small_float))
    return RCLPY.new('sensor_msgs/msg/LaserScan', header=_header(draw(stamps(base_ns)),
                                                                 draw(frame_ids)),
                     angle_min=a_min, angle_max=a_max, angle_increment=inc,
                     time_increment=draw(any_float), scan_time=draw(any_float),
                     range_min=r_min, range_max=r_max, ranges=ranges,
                     intensities=np.zeros(draw(st.sampled_from([0, n, 3])), np.float32))


quaternions = st.one_of(
    st.tuples(any_float, any_float, any_float, any_float),
    st.sampled_from([(0.0, 0.0, 0.0, 0.0), (0.0, 0.0, 0.0, 2.0), (0.0, 0.0, 0.0, 1.0),
                     (0.0, 0.0, 0.7071, 0.7071), (1.0, 1.0, 1.0, 1.0)]))


def _fill(pose: Any, x: float, y: float, q: tuple[float, float, float, float]) -> None:
    pose.position.x, pose.position.y = x, y
    o = pose.orientation
    o.x, o.y, o.z, o.w = q


@st.composite
def odometries(draw: st.DrawFn, base_ns: int = T0_NS) -> Any:
    """nav_msgs/Odometry: NaN / inf / far positions, non-unit quaternions, jumping stamps."""
    msg = RCLPY.new('nav_msgs/msg/Odometry', header=_header(draw(stamps(base_ns)),
                                                            draw(frame_ids)),
                    child_frame_id='base_link')
    _fill(msg.pose.pose, draw(st.one_of(any_float, small_float)),
          draw(st.one_of(any_float, small_float)), draw(quaternions))
    return msg


@st.composite
def occupancy_grids(draw: st.DrawFn) -> Any:
    """nav_msgs/OccupancyGrid: zero/negative/NaN resolution, huge claimed size, odd values."""
    w, h = draw(dims), draw(dims)
    size = draw(st.one_of(st.just(min(w * h, 4096)), st.integers(0, 4096)))
    seed = draw(st.integers(0, 2**32 - 1))
    data = np.random.default_rng(seed).integers(-128, 128, size).astype(np.int8)
    msg = RCLPY.new('nav_msgs/msg/OccupancyGrid', header=_header(draw(stamps()), draw(frame_ids)))
    msg.info.resolution = draw(st.one_of(st.sampled_from([0.05, 0.0, -0.05, math.nan, math.inf,
                                                          1e-30, 1e30]), any_float))
    msg.info.width, msg.info.height = w, h
    _fill(msg.info.origin, draw(st.one_of(any_float, small_float)),
          draw(st.one_of(any_float, small_float)), draw(quaternions))
    msg.data = data.tolist()
    return msg


@st.composite
def initial_poses(draw: st.DrawFn) -> Any:
    """geometry_msgs/PoseWithCovarianceStamped: NaN poses, bad quaternions, NaN covariance."""
    msg = RCLPY.new('geometry_msgs/msg/PoseWithCovarianceStamped',
                    header=_header(draw(stamps()), draw(frame_ids)))
    _fill(msg.pose.pose, draw(st.one_of(any_float, small_float)),
          draw(st.one_of(any_float, small_float)), draw(quaternions))
    cov = np.zeros(36)
    cov[[0, 7, 35]] = [draw(any_float), draw(any_float), draw(any_float)]
    cov[1] = draw(any_float)
    msg.pose.covariance = cov
    return msg
