"""Fuzzed messages into every node callback: nothing escapes, faults are throttled, work goes on.

Each test builds the real node in its own rclpy context, calls its subscription callbacks
directly with generated messages (seeded, bounded), then sends well-formed messages over DDS
and checks a subscriber still receives the node's output. The node's FaultLog writes through
a recorder that forwards to the node's own logger, so the test can count what was logged.
"""
from __future__ import annotations

import math
import time
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from strategies import (
    T0_NS,
    camera_infos,
    compressed_depth_images,
    depth_images,
    initial_poses,
    laser_scans,
    occupancy_grids,
    odometries,
)

FUZZ = settings(derandomize=True, max_examples=150, deadline=None, database=None,
                suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])
LATER_NS = 3_000_000_000_000_000_000 // 1000  # 3e15 ns: after every fuzzed stamp


class RecordingLogger:
    """Forwards to the node's logger and remembers (level, text) of every line it wrote.

    One method per severity, each calling the logger from its own line: rclpy keys a logger's
    settings by call site and refuses two severities from one line.
    """

    def __init__(self, inner: Any) -> None:
        self.inner = inner
        self.lines: list[tuple[str, str]] = []

    def info(self, text: str) -> None:
        self.lines.append(('info', text))
        self.inner.info(text)

    def warn(self, text: str) -> None:
        self.lines.append(('warn', text))
        self.inner.warning(text)

    warning = warn

    def error(self, text: str) -> None:
        self.lines.append(('error', text))
        self.inner.error(text)


def watch_faults(faults: Any) -> RecordingLogger:
    rec = RecordingLogger(faults._logger)
    faults._logger = rec
    return rec


class KindTagger:
    """Wraps FaultLog.report so each logged line can be traced back to its kind."""

    def __init__(self, faults: Any, rec: RecordingLogger) -> None:
        self.faults = faults
        self.rec = rec
        self.kinds: list[str] = []   # kind of each line the recorder received, in order
        original = faults.report

        def report(kind: str, message: str, level: str = 'error') -> None:
            before = len(rec.lines)
            original(kind, message, level)
            if len(rec.lines) > before:
                self.kinds.append(kind)

        faults.report = report

    def check(self, elapsed: float) -> None:
        counts = self.faults.counts
        assert counts, 'no fault was reported at all'
        assert len(self.kinds) == len(self.rec.lines)
        allowed = 1 + math.floor(elapsed / self.faults._interval)
        for kind, count in counts.items():
            logged = self.kinds.count(kind)
            assert 1 <= logged <= allowed, (kind, logged, count, allowed)
        assert len(self.rec.lines) < sum(counts.values()), 'repeated faults were not throttled'


def executor(context: Any, *nodes: Any) -> Any:
    from rclpy.executors import SingleThreadedExecutor

    ex = SingleThreadedExecutor(context=context)
    for n in nodes:
        ex.add_node(n)
    return ex


def latched() -> Any:
    from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy

    return QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                      durability=DurabilityPolicy.TRANSIENT_LOCAL)


# -- depth_to_scan_node ----------------------------------------------------------------------

def _depth_node(context: Any) -> Any:
    from prior_slam.nodes.depth_to_scan_node import DepthToScanNode

    return DepthToScanNode(context=context)


def _good_depth(stamp_ns: int) -> tuple[Any, Any]:
    from prior_slam.conversions.image import camera_info_msg, depth_image_msg
    from prior_slam.core.depth import nominal_intrinsics

    intr = nominal_intrinsics(64, 48, 58.0)
    depth = np.full((48, 64), 2.0, np.float32)
    return (camera_info_msg(intr, stamp_ns, 'camera_depth_optical_frame'),
            depth_image_msg(depth, '16UC1', stamp_ns, 'camera_depth_optical_frame'))


def _scans_still_flow(context: Any, node: Any, spin_until: Any) -> None:
    """A well-formed camera info + image over DDS gives a LaserScan a subscriber receives."""
    from rclpy.node import Node
    from rclpy.qos import qos_profile_sensor_data
    from sensor_msgs.msg import CameraInfo, Image, LaserScan

    peer = Node('fuzz_peer', context=context)
    got: list[Any] = []
    peer.create_subscription(LaserScan, 'scan', got.append, 10)
    info_pub = peer.create_publisher(CameraInfo, 'depth/camera_info', qos_profile_sensor_data)
    img_pub = peer.create_publisher(Image, 'depth/image_raw', qos_profile_sensor_data)
    ex = executor(context, node, peer)
    k = 0

    def send_and_check() -> bool:
        nonlocal k
        k += 1
        info, img = _good_depth(LATER_NS + k * 33_000_000)
        info_pub.publish(info)
        img_pub.publish(img)
        return bool(got)

    try:
        assert spin_until(ex, send_and_check, timeout=15.0), 'no scan after the fuzzed input'
        scan = got[-1]
        assert len(scan.ranges) == 64
        assert np.isfinite(np.asarray(scan.ranges)).any()
    finally:
        ex.shutdown()
        peer.destroy_node()


def test_depth_node_survives_fuzzed_images_and_camera_infos_and_still_publishes(
        ros_context: Any, spin_until: Any) -> None:
    node = _depth_node(ros_context)
    faults = node.faults
    tagger = KindTagger(faults, watch_faults(faults))
    started = time.monotonic()
    good_info, _ = _good_depth(T0_NS)

    @FUZZ
    @given(info=st.one_of(camera_infos(), st.just(good_info)), img=depth_images())
    def feed(info: Any, img: Any) -> None:
        node._on_camera_info(info)
        node._on_image(img)

    try:
        feed()
        tagger.check(time.monotonic() - started)
        assert faults.counts.get('depth_image', 0) > 0
        assert faults.counts.get('camera_info', 0) > 0
        _scans_still_flow(ros_context, node, spin_until)
    finally:
        node.destroy_node()


def test_depth_node_survives_fuzzed_compressed_images(ros_context: Any) -> None:
    node = _depth_node(ros_context)
    faults = node.faults
    tagger = KindTagger(faults, watch_faults(faults))
    started = time.monotonic()
    good_info, _ = _good_depth(T0_NS)
    node._on_camera_info(good_info)

    @FUZZ
    @given(msg=compressed_depth_images())
    def feed(msg: Any) -> None:
        node._on_compressed(msg)

    try:
        feed()
        tagger.check(time.monotonic() - started)
        assert faults.counts.get('depth_image', 0) > 0
    finally:
        node.destroy_node()


# -- fastslam_node ---------------------------------------------------------------------------

def _slam_node(context: Any, tmp_path: Path) -> Any:
    from rclpy.parameter import Parameter

    from prior_slam.nodes.fastslam_node import make_node

    values = {'particles': 4, 'beams': 30, 'scanmatch_beams': 60, 'map_update_interval': 0.2,
              'output_dir': str(tmp_path / 'out'), 'minimum_travel_distance': 0.0,
              'minimum_travel_heading': 0.0, 'seed': 5}
    return make_node(context=context,
                     parameter_overrides=[Parameter(k, value=v) for k, v in values.items()])


def _room_scan(stamp_ns: int, x: float) -> Any:
    """A LaserScan of a 6 x 4 m box room seen from (x, 2)."""
    from prior_slam.conversions.family import RCLPY, header

    angles = np.linspace(-math.pi, math.pi, 180, endpoint=False)
    c, s = np.cos(angles), np.sin(angles)
    with np.errstate(divide='ignore'):
        tx = np.where(c > 0, (6.0 - x) / c, np.where(c < 0, -x / c, np.inf))
        ty = np.where(s > 0, 2.0 / s, np.where(s < 0, 2.0 / -s, np.inf))
    ranges = np.minimum(tx, ty).astype(np.float32)
    return RCLPY.new('sensor_msgs/msg/LaserScan', header=header(RCLPY, stamp_ns, 'laser'),
                     angle_min=-math.pi, angle_max=float(angles[-1]),
                     angle_increment=2 * math.pi / 180, range_min=0.05, range_max=10.0,
                     ranges=ranges)


def _odom(stamp_ns: int, x: float) -> Any:
    from prior_slam.conversions.pose import odometry_msg

    return odometry_msg((x, 2.0, 0.0), (0.1, 0.0), 'odom', 'base_link', stamp_ns)


def _poses_still_flow(context: Any, node: Any, spin_until: Any) -> None:
    """Well-formed odometry + scans over DDS give a pose a subscriber receives."""
    from geometry_msgs.msg import PoseWithCovarianceStamped
    from nav_msgs.msg import Odometry
    from rclpy.node import Node
    from rclpy.qos import qos_profile_sensor_data
    from sensor_msgs.msg import LaserScan

    peer = Node('fuzz_peer', context=context)
    got: list[Any] = []
    peer.create_subscription(PoseWithCovarianceStamped, 'pose', got.append, latched())
    odom_pub = peer.create_publisher(Odometry, 'odom', 50)
    scan_pub = peer.create_publisher(LaserScan, 'scan', qos_profile_sensor_data)
    ex = executor(context, node, peer)
    k = 0
    first = len(got)

    def send_and_check() -> bool:
        nonlocal k
        k += 1
        t = LATER_NS + k * 100_000_000
        x = 2.0 + 0.01 * k
        odom_pub.publish(_odom(t - 50_000_000, x))
        odom_pub.publish(_odom(t + 50_000_000, x + 0.01))
        scan_pub.publish(_room_scan(t, x + 0.005))
        return any(int(p.header.stamp.sec) * 10**9 + int(p.header.stamp.nanosec) >= LATER_NS
                   for p in got[first:])

    try:
        assert spin_until(ex, send_and_check, timeout=20.0), 'no pose after the fuzzed input'
        p = got[-1].pose.pose.position
        assert math.isfinite(p.x) and math.isfinite(p.y)
    finally:
        ex.shutdown()
        peer.destroy_node()


def test_fastslam_node_survives_fuzzed_scans_odometry_priors_and_initial_poses(
        ros_context: Any, tmp_path: Path, spin_until: Any) -> None:
    node = _slam_node(ros_context, tmp_path)
    faults = node.faults
    tagger = KindTagger(faults, watch_faults(faults))
    started = time.monotonic()
    # Good odometry and scans mixed in, and fuzzed scans stamped in sequence with odometry
    # around them, so the filter really runs on what the fuzzer made.
    clock = {'t': T0_NS, 'x': 1.0}

    def advance() -> tuple[int, float]:
        clock['t'] += 100_000_000
        clock['x'] += 0.02
        t, x = clock['t'], clock['x']
        node._on_odom(_odom(t - 50_000_000, x - 0.01))
        node._on_odom(_odom(t + 50_000_000, x + 0.01))
        return t, x

    @FUZZ
    @given(kind=st.sampled_from(['odom', 'scan', 'scan_in_time', 'prior', 'initialpose',
                                 'good']),
           odom=odometries(), scan=laser_scans(), grid=occupancy_grids(),
           pose=initial_poses())
    def feed(kind: str, odom: Any, scan: Any, grid: Any, pose: Any) -> None:
        if kind == 'odom':
            node._on_odom(odom)
        elif kind == 'scan':
            node._on_scan(scan)
        elif kind == 'scan_in_time':
            t, _x = advance()
            scan.header.stamp.sec, scan.header.stamp.nanosec = divmod(t, 10**9)
            node._on_scan(scan)
        elif kind == 'prior':
            node._on_prior(grid)
        elif kind == 'initialpose':
            node._on_initial_pose(pose)
        else:
            t, x = advance()
            node._on_scan(_room_scan(t, x))

    try:
        feed()
        tagger.check(time.monotonic() - started)
        for kind in ('odom', 'scan', 'initialpose'):
            assert faults.counts.get(kind, 0) > 0, kind
        _poses_still_flow(ros_context, node, spin_until)
        assert node.slam is not None
        # the map the filter keeps stays bounded whatever the fuzzed poses and ranges said
        assert node.slam.map.logodds.size < 50_000_000
    finally:
        node.destroy_node()


def test_fastslam_node_drops_malformed_priors_and_takes_the_first_valid_one(
        ros_context: Any, tmp_path: Path) -> None:
    from prior_slam.conversions.grid import grid_to_msg
    from prior_slam.core.grid import GridSpec

    node = _slam_node(ros_context, tmp_path)
    faults = node.faults
    tagger = KindTagger(faults, watch_faults(faults))
    started = time.monotonic()

    @FUZZ
    @given(grid=occupancy_grids())
    def feed(grid: Any) -> None:
        node.prior = None       # every fuzzed grid is judged as if it were the first prior
        node._on_prior(grid)

    try:
        feed()
        tagger.check(time.monotonic() - started)
        assert faults.counts.get('prior', 0) > 0
        node.prior = None
        spec = GridSpec(0.05, 40, 30, -1.0, -0.5)
        data = np.zeros(spec.shape, np.int8)
        data[0, :] = 100
        node._on_prior(grid_to_msg(data, spec, 'map', T0_NS))
        assert node.prior is not None
        assert node.prior.spec.shape == (30, 40)
        assert node.prior.p_occ[0, 5] > 0.5 > node.prior.p_occ[10, 5]
    finally:
        node.destroy_node()


def test_fastslam_node_rejects_live_sets_it_cannot_use_and_keeps_running(
        ros_context: Any, tmp_path: Path) -> None:
    from rclpy.parameter import Parameter

    node = _slam_node(ros_context, tmp_path)
    try:
        for name, value in (('map_update_interval', 0.0), ('map_update_interval', -1.0),
                            ('discrepancy.tolerance', -1.0), ('transform_publish_period', 1e9)):
            result = node.set_parameters([Parameter(name, value=value)])[0]
            assert not result.successful, (name, value)
        assert node.get_parameter('map_update_interval').value == pytest.approx(0.2)
    finally:
        node.destroy_node()
