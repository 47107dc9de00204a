"""depth_to_scan_node over DDS: depth images and camera info in, LaserScans out."""
from __future__ import annotations

import math

import numpy as np
import pytest

from prior_slam.core.depth import DepthScanConfig, DepthToScan, Intrinsics

pytestmark = pytest.mark.dds

INTR = Intrinsics(fx=120.0, fy=120.0, cx=79.5, cy=59.5, width=160, height=120)


def _wall(distance: float = 1.5) -> np.ndarray:
    u = np.arange(INTR.width, dtype=np.float64)
    z = distance / (math.sin(0.3) * (u - INTR.cx) / INTR.fx + math.cos(0.3))
    return np.tile(z, (INTR.height, 1)).astype(np.float32)


class Rig:
    """The node under test plus a driver node that publishes images and collects scans."""

    def __init__(self, ros_context, overrides: dict | None = None) -> None:
        from rclpy.executors import SingleThreadedExecutor
        from rclpy.node import Node
        from rclpy.parameter import Parameter
        from rclpy.qos import qos_profile_sensor_data
        from sensor_msgs.msg import CameraInfo, CompressedImage, Image, LaserScan

        from prior_slam.nodes.depth_to_scan_node import DepthToScanNode

        params = [Parameter(k, value=v) for k, v in (overrides or {}).items()]
        self.node = DepthToScanNode(context=ros_context, parameter_overrides=params)
        self.driver = Node('depth_driver', context=ros_context)
        self.scans: list = []
        self.driver.create_subscription(LaserScan, 'scan', self.scans.append, 10)
        self.image_pub = self.driver.create_publisher(Image, 'depth/image_raw',
                                                      qos_profile_sensor_data)
        self.compressed_pub = self.driver.create_publisher(
            CompressedImage, 'depth/image_raw/compressedDepth', qos_profile_sensor_data)
        self.info_pub = self.driver.create_publisher(CameraInfo, 'depth/camera_info',
                                                     qos_profile_sensor_data)
        self.executor = SingleThreadedExecutor(context=ros_context)
        self.executor.add_node(self.node)
        self.executor.add_node(self.driver)

    def close(self) -> None:
        self.executor.shutdown()
        self.node.destroy_node()
        self.driver.destroy_node()


@pytest.fixture
def rig_factory(ros_context):
    rigs: list[Rig] = []

    def make(overrides: dict | None = None) -> Rig:
        rigs.append(Rig(ros_context, overrides))
        return rigs[-1]

    yield make
    for r in rigs:
        r.close()


def _publish_until_scan(rig: Rig, spin_until, make_msg, info: bool = True,
                        timeout: float = 10.0) -> bool:
    from prior_slam.conversions.image import camera_info_msg

    def step() -> bool:
        if info:
            rig.info_pub.publish(camera_info_msg(INTR, 1, 'camera_depth_optical_frame'))
        rig.image_pub.publish(make_msg())
        return bool(rig.scans)

    return spin_until(rig.executor, step, timeout=timeout)


def test_node_turns_depth_images_into_scans_with_header_angles_and_ranges(
        rig_factory, spin_until) -> None:
    from prior_slam.conversions.image import depth_image_msg

    rig = rig_factory({'output_frame': 'kinect_scan', 'range_max': 5.0})
    stamp = 1_700_000_000_123_456_789
    depth = _wall()
    assert _publish_until_scan(rig, spin_until,
                               lambda: depth_image_msg(depth, '32FC1', stamp, 'optical'))
    scan = rig.scans[0]
    assert scan.header.frame_id == 'kinect_scan'
    assert (scan.header.stamp.sec, scan.header.stamp.nanosec) == (1_700_000_000, 123_456_789)
    expected = DepthToScan(DepthScanConfig(range_max=5.0), INTR).convert(depth)
    assert scan.angle_min == pytest.approx(-math.atan((INTR.width - 1 - INTR.cx) / INTR.fx))
    assert scan.angle_max == pytest.approx(math.atan(INTR.cx / INTR.fx))
    assert scan.angle_increment == pytest.approx(expected.angle_increment)
    assert len(scan.ranges) == INTR.width
    np.testing.assert_allclose(np.asarray(scan.ranges), expected.ranges, rtol=1e-6)
    assert (scan.range_min, scan.range_max) == (pytest.approx(0.4), pytest.approx(5.0))


def test_node_skips_images_until_camera_info_arrives(rig_factory, spin_until) -> None:
    from prior_slam.conversions.image import depth_image_msg

    rig = rig_factory()
    msg = depth_image_msg(_wall(), '16UC1', 5, 'optical')
    got_fault = spin_until(rig.executor, lambda: (rig.image_pub.publish(msg),
                           rig.node.faults.counts.get('no_camera_info', 0) >= 3)[1])
    assert got_fault and not rig.scans
    assert _publish_until_scan(rig, spin_until, lambda: msg)


def test_node_told_to_wait_subscribes_its_inputs_only_once_scan_has_a_reader(
        ros_context, spin_until) -> None:
    # A replayed bag's player waits for subscribers on the images: with the inputs subscribed
    # only once the scans have a reader, it waits for the scans' consumer too, and the first
    # images' scans are not sent to a reader discovery has not matched yet (lost silently).
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.node import Node
    from rclpy.parameter import Parameter
    from rclpy.qos import qos_profile_sensor_data
    from sensor_msgs.msg import CameraInfo, Image, LaserScan

    from prior_slam.conversions.image import camera_info_msg, depth_image_msg
    from prior_slam.nodes.depth_to_scan_node import DepthToScanNode

    node = DepthToScanNode(context=ros_context,
                           parameter_overrides=[Parameter('wait_for_subscriber', value=True)])
    driver = Node('depth_driver', context=ros_context)
    executor = SingleThreadedExecutor(context=ros_context)
    executor.add_node(node)
    executor.add_node(driver)
    try:
        assert not [s.topic_name for s in node.subscriptions]
        image_pub = driver.create_publisher(Image, 'depth/image_raw', qos_profile_sensor_data)
        info_pub = driver.create_publisher(CameraInfo, 'depth/camera_info',
                                           qos_profile_sensor_data)
        scans: list = []
        driver.create_subscription(LaserScan, 'scan', scans.append, 10)
        assert spin_until(executor, lambda: bool(list(node.subscriptions)))
        assert sorted(s.topic_name for s in node.subscriptions) == [
            '/depth/camera_info', '/depth/image_raw']
        msg = depth_image_msg(_wall(), '32FC1', 5, 'optical')

        def step() -> bool:
            info_pub.publish(camera_info_msg(INTR, 1, 'camera_depth_optical_frame'))
            image_pub.publish(msg)
            return bool(scans)

        assert spin_until(executor, step)
    finally:
        executor.shutdown()
        node.destroy_node()
        driver.destroy_node()


def test_node_subscribes_its_inputs_at_once_by_default(rig_factory) -> None:
    # a live camera's images are converted whether or not anyone reads the scans yet
    rig = rig_factory()
    assert sorted(s.topic_name for s in rig.node.subscriptions) == [
        '/depth/camera_info', '/depth/image_raw']


def test_node_uses_the_fallback_fov_without_camera_info_when_told(rig_factory,
                                                                  spin_until) -> None:
    from prior_slam.conversions.image import depth_image_msg

    rig = rig_factory({'use_fallback_fov': True, 'fallback_fov_deg': 60.0})
    msg = depth_image_msg(np.full((120, 160), 2.0, np.float32), '32FC1', 5, 'optical')
    assert _publish_until_scan(rig, spin_until, lambda: msg, info=False)
    scan = rig.scans[0]
    assert scan.angle_max - scan.angle_min == pytest.approx(math.radians(60.0))


def test_node_drops_malformed_images_and_keeps_running(rig_factory, spin_until) -> None:
    from prior_slam.conversions.image import camera_info_msg, depth_image_msg

    rig = rig_factory()
    bad = depth_image_msg(_wall(), '16UC1', 5, 'optical')
    bad.step = bad.step + 2  # data no longer matches step * height
    wrong = depth_image_msg(_wall(), '16UC1', 5, 'optical')
    wrong.encoding = 'rgb8'

    def faults() -> int:
        return rig.node.faults.counts.get('depth_image', 0)

    def send_bad() -> bool:
        rig.info_pub.publish(camera_info_msg(INTR, 1, 'o'))
        rig.image_pub.publish(bad)
        rig.image_pub.publish(wrong)
        return faults() >= 4
    assert spin_until(rig.executor, send_bad)
    assert not rig.scans
    good = depth_image_msg(_wall(), '16UC1', 7, 'optical')
    assert _publish_until_scan(rig, spin_until, lambda: good)


def test_node_reads_compressed_depth_when_told(rig_factory, spin_until) -> None:
    from prior_slam.conversions.image import camera_info_msg, compressed_depth_msg

    rig = rig_factory({'use_compressed': True, 'range_max': 5.0})
    depth = _wall()
    msg = compressed_depth_msg(depth, 9, 'optical', codec='rvl')

    def step() -> bool:
        rig.info_pub.publish(camera_info_msg(INTR, 1, 'o'))
        rig.compressed_pub.publish(msg)
        return bool(rig.scans)
    assert spin_until(rig.executor, step)
    expected = DepthToScan(DepthScanConfig(range_max=5.0), INTR).convert(
        np.rint(depth * 1000).astype(np.uint16))
    np.testing.assert_allclose(np.asarray(rig.scans[0].ranges), expected.ranges, rtol=1e-6)


def test_node_refuses_out_of_range_and_inconsistent_parameters(rig_factory) -> None:
    from rclpy.parameter import Parameter

    rig = rig_factory()
    node = rig.node
    for name, value in (('scan_height', 0), ('range_max', -1.0), ('reducer', 'average'),
                        ('range_min', 3.5), ('min_valid', 21)):
        result = node.set_parameters([Parameter(name, value=value)])[0]
        assert not result.successful, name
    assert node.get_parameter('scan_height').value == 20
    ok = node.set_parameters([Parameter('reducer', value='median'),
                              Parameter('scan_height', value=10)])
    assert all(r.successful for r in ok)
    assert node._config.reducer == 'median' and node._config.height == 10


def test_node_upside_down_camera_height_counts_the_strip_row_from_the_other_side(
        ros_context) -> None:
    from rclpy.parameter import Parameter

    from prior_slam.core.depth import strip_row_for_height
    from prior_slam.nodes.depth_to_scan_node import DepthToScanNode

    rows = {}
    for upside_down in (False, True):
        node = DepthToScanNode(context=ros_context, parameter_overrides=[
            Parameter('camera_height', value=0.3), Parameter('scan_height', value=4),
            Parameter('upside_down', value=upside_down)])
        try:
            node._intrinsics = INTR
            conv = node._converter_for(INTR.width, INTR.height)
            rows[upside_down] = conv.r0 + 2
        finally:
            node.destroy_node()
    assert rows[False] == strip_row_for_height(0.3, 1.0, 2.0, INTR)
    assert rows[True] == strip_row_for_height(0.3, 1.0, 2.0, INTR, upside_down=True)
    assert rows[True] > INTR.cy > rows[False]


def test_node_refuses_a_bad_configuration_at_start_up(ros_context) -> None:
    from rclpy.parameter import Parameter

    from prior_slam.errors import ConfigError
    from prior_slam.nodes.depth_to_scan_node import DepthToScanNode

    with pytest.raises(ConfigError, match='range_min < range_max'):
        DepthToScanNode(context=ros_context,
                        parameter_overrides=[Parameter('range_min', value=4.0)])


def test_the_node_counts_every_dropped_image_when_it_stops(ros_context) -> None:
    # as run by `ros2 run`: the throttled log shows the first drop, and the line printed at
    # the end counts all of them by kind
    import signal
    import sys
    import time
    from pathlib import Path

    from rclpy.node import Node
    from rclpy.qos import qos_profile_sensor_data
    from sensor_msgs.msg import Image

    from prior_slam.conversions.image import depth_image_msg
    from processes import OutputProcess

    node = OutputProcess([str(Path(sys.executable).with_name('depth_to_scan_node')),
                          '--ros-args', '-r', 'depth/image_raw:=/bad_depth'])
    pub_node = Node('bad_depth_driver', context=ros_context)
    pub = pub_node.create_publisher(Image, '/bad_depth', qos_profile_sensor_data)
    wrong = depth_image_msg(_wall(), '16UC1', 5, 'optical')
    wrong.encoding = 'rgb8'
    try:
        deadline = time.monotonic() + 30.0
        while time.monotonic() < deadline and not node.wait_for('dropped a depth image', 0.1):
            pub.publish(wrong)
        assert node.wait_for('dropped a depth image', 0.1), node.text
        code = node.stop(signal.SIGINT)
    finally:
        pub_node.destroy_node()
        if node.proc.poll() is None:
            node.proc.kill()
    assert code == 0, node.text
    assert any('messages dropped or waited on during the run, by kind: depth_image'
               in line for line in node.lines), node.text
    # and the line of what came and went: images the player sent and the node never heard
    # (lost on the way) show as a shortfall here
    counts = [line for line in node.lines if 'depth images received,' in line]
    assert len(counts) == 1 and counts[0].rstrip().endswith(' 0 scans published'), node.text
    assert int(counts[0].split('depth_to_scan_node: ')[1].split()[0]) >= 1, node.text
