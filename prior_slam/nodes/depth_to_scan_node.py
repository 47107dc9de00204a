"""depth_to_scan_node: Kinect depth images to sensor_msgs/LaserScan (the thesis's strip average).

Subscribes ``depth/image_raw`` (sensor_msgs/Image) or, with ``use_compressed``,
``depth/image_raw/compressedDepth`` (sensor_msgs/CompressedImage), and ``depth/camera_info``,
all with sensor-data QoS so best-effort camera drivers connect; publishes ``scan`` (reliable,
depth 10) stamped with the image's stamp in ``output_frame``. The conversion is
:class:`prior_slam.core.depth.DepthToScan`, rebuilt only when the camera or a parameter changes.

With ``wait_for_subscriber`` the inputs are subscribed only once a reader of ``scan`` is matched
(as depthimage_to_laserscan's ROS 1 node subscribed on connection). A replayed bag's player
waits for subscribers on the image topics, so it then waits for the whole chain. Without it
the player began as soon as this node was up, and the scans of the first images went to no one
whenever discovery matched fastslam_node's scan reader a few seconds late (silently: no node
drops them; three of the short bag's seven images, now and then).
"""
from __future__ import annotations

from typing import Any

from rclpy.event_handler import PublisherEventCallbacks
from rclpy.node import Node
from rclpy.qos import QoSProfile, ReliabilityPolicy, qos_profile_sensor_data

from prior_slam.conversions.family import RCLPY
from prior_slam.conversions.image import (
    depth_raw_from_compressed_msg,
    depth_raw_from_image_msg,
    intrinsics_from_camera_info,
)
from prior_slam.conversions.scan import scan_to_msg
from prior_slam.conversions.time import stamp_to_ns
from prior_slam.core.depth import (
    REDUCERS,
    DepthScanConfig,
    DepthToScan,
    Intrinsics,
    nominal_intrinsics,
    strip_row_for_height,
)
from prior_slam.errors import ConfigError, PriorSlamError
from prior_slam.nodes.common import (FaultLog, add_choice_validator, declare, run_node,
                                     widen_live_sets)

# name -> (default, description, lo, hi)
PARAMETERS: dict[str, tuple[Any, str, float | None, float | None]] = {
    'scan_row': (-1, 'centre row of the strip (pixels); -1 = the principal point row cy', -1,
                 100000),
    'scan_height': (20, 'rows in the strip reduced to one range per column (thesis: 20)', 1,
                    100000),
    'camera_height': (0.0, 'mounting height of a level camera (m); > 0 picks the strip row '
                      'that sees target_height at target_distance (overrides scan_row)', 0.0,
                      100.0),
    'upside_down': (False, 'the camera is mounted upside down (rolled 180 deg about its '
                    'optical axis): camera_height counts the strip row from the other side of '
                    'cy; the scans are as the camera sees them, so place output_frame turned '
                    'over (z down) in tf', None, None),
    'target_height': (1.0, 'height of the wall band to scan (m), with camera_height', 0.0,
                      100.0),
    'target_distance': (2.0, 'distance at which the strip sees target_height (m)', 0.01, 100.0),
    'reducer': ('mean', 'mean of the valid pixels (thesis) | median | min (closest, as '
                'depthimage_to_laserscan)', None, None),
    'min_valid': (1, 'a column with fewer valid pixels has no reading (NaN)', 1, 100000),
    'range_min': (0.4, 'readings closer than this (m) are -inf (REP 117)', 0.0, 1000.0),
    'range_max': (3.0, 'readings beyond this (m) are +inf, no return (REP 117)', 0.0, 1000.0),
    'output_frame': ('camera_depth_frame', 'frame_id of the published scans (x forward, '
                     'z up; not the optical frame)', None, None),
    'depth_scale': (0.001, 'metres per unit of 16UC1 depth (0.001 = millimetres, REP 118)',
                    1e-6, 1.0),
    'scan_time': (1.0 / 30.0, 'time between scans written into each LaserScan (s)', 0.0, 10.0),
    'use_fallback_fov': (False, 'convert images that arrive before any camera info, with a '
                         'centred pinhole of fallback_fov_deg', None, None),
    'fallback_fov_deg': (58.0, 'horizontal field of view (deg) used only without camera info '
                         '(Kinect v1 nominal: 58)', 1.0, 179.0),
    'use_compressed': (False, 'subscribe depth/image_raw/compressedDepth (CompressedImage) '
                       'instead of depth/image_raw (read-only)', None, None),
    'wait_for_subscriber': (False, 'subscribe the depth image and camera info only once a '
                            'subscriber of scan is matched, so a replayed bag waiting for its '
                            'subscribers waits for the scans\' consumer too (read-only)',
                            None, None),
}
READ_ONLY = ('use_compressed', 'wait_for_subscriber')


class DepthToScanNode(Node):
    def __init__(self, **kwargs: Any) -> None:
        super().__init__('depth_to_scan_node', **kwargs)
        for name, (default, desc, lo, hi) in PARAMETERS.items():
            declare(self, name, default, desc, lo, hi,
                    choices=REDUCERS if name == 'reducer' else None,
                    read_only=name in READ_ONLY)
        self.faults = FaultLog(self.get_logger())
        self._config = self._config_from(self._values())  # start-up check: raises ConfigError
        self._intrinsics: Intrinsics | None = None
        self._info_refused = ''          # why the last camera info was refused
        self._converter: DepthToScan | None = None
        add_choice_validator(self, {'reducer': REDUCERS}, extra=self._check_live)
        widen_live_sets(self)
        self.add_post_set_parameters_callback(self._on_parameters_set)

        self._depth_topic = ('depth/image_raw/compressedDepth'
                             if self.get_parameter('use_compressed').value else 'depth/image_raw')
        self.subscribed = False          # the inputs are subscribed
        self.images_received = 0         # depth images that came (converted or not)
        self.scans_published = 0
        lazy = bool(self.get_parameter('wait_for_subscriber').value)
        events = PublisherEventCallbacks(matched=self._on_matched) if lazy else None
        self._pub = self.create_publisher(
            RCLPY.cls('sensor_msgs/msg/LaserScan'), 'scan',
            QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE),
            event_callbacks=events)
        if not lazy or self._pub.get_subscription_count() > 0:
            self._subscribe_inputs()
        else:
            self.get_logger().info(
                f'waiting for a subscriber on {self._pub.topic_name} before subscribing '
                f'{self.resolve_topic_name(self._depth_topic)} (wait_for_subscriber)')

    def _on_matched(self, status: Any) -> None:
        if status.current_count > 0 and not self.subscribed:
            self._subscribe_inputs()

    def _subscribe_inputs(self) -> None:
        """Subscribe the camera info and the depth images (once)."""
        self.subscribed = True
        self.create_subscription(RCLPY.cls('sensor_msgs/msg/CameraInfo'), 'depth/camera_info',
                                 self._on_camera_info, qos_profile_sensor_data)
        if self.get_parameter('use_compressed').value:
            self.create_subscription(RCLPY.cls('sensor_msgs/msg/CompressedImage'),
                                     self._depth_topic, self._on_compressed,
                                     qos_profile_sensor_data)
        else:
            self.create_subscription(RCLPY.cls('sensor_msgs/msg/Image'), self._depth_topic,
                                     self._on_image, qos_profile_sensor_data)

    # -- parameters -----------------------------------------------------------------------
    def _values(self) -> dict[str, Any]:
        return {name: self.get_parameter(name).value for name in PARAMETERS}

    @staticmethod
    def _config_from(v: dict[str, Any]) -> DepthScanConfig:
        row = None if int(v['scan_row']) < 0 else float(v['scan_row'])
        return DepthScanConfig(row=row, height=int(v['scan_height']), reducer=str(v['reducer']),
                               min_valid=int(v['min_valid']), range_min=float(v['range_min']),
                               range_max=float(v['range_max']),
                               fallback_fov_deg=float(v['fallback_fov_deg']),
                               output_frame=str(v['output_frame']),
                               depth_scale=float(v['depth_scale'])).validate()

    def _check_live(self, new: dict[str, Any]) -> str | None:
        merged = {**self._values(), **{k: v for k, v in new.items() if k in PARAMETERS}}
        try:
            self._config_from(merged)
        except ConfigError as err:
            return str(err)
        return None

    def _on_parameters_set(self, _params: list[Any]) -> None:
        self._config = self._config_from(self._values())
        self._converter = None  # rebuilt with the new strip on the next image

    # -- callbacks ------------------------------------------------------------------------
    def _on_camera_info(self, msg: Any) -> None:
        try:
            intrinsics = intrinsics_from_camera_info(msg)
        except PriorSlamError as err:
            self.faults.report('camera_info', f'ignored a camera info: {err}')
            self._info_refused = str(err)
            return
        self._info_refused = ''

        if intrinsics != self._intrinsics:
            self._intrinsics = intrinsics
            self._converter = None

    def _on_image(self, msg: Any) -> None:
        self.images_received += 1
        try:
            depth = depth_raw_from_image_msg(msg)
        except PriorSlamError as err:
            self.faults.report('depth_image', f'dropped a depth image: {err}')
            return
        self._publish(depth, msg.header)

    def _on_compressed(self, msg: Any) -> None:
        self.images_received += 1
        try:
            depth = depth_raw_from_compressed_msg(msg)
        except PriorSlamError as err:
            self.faults.report('depth_image', f'dropped a compressed depth image: {err}')
            return
        self._publish(depth, msg.header)

    def _publish(self, depth: Any, hdr: Any) -> None:
        try:
            converter = self._converter_for(depth.shape[1], depth.shape[0])
            if converter is None:
                return
            scan = converter.convert(depth, stamp_to_ns(hdr.stamp))
        except PriorSlamError as err:
            self.faults.report('conversion', f'dropped a depth image: {err}')
            return
        self._pub.publish(scan_to_msg(scan, RCLPY,
                                      scan_time=float(self.get_parameter('scan_time').value)))
        self.scans_published += 1

    def run_summary(self) -> str:
        """The line printed when the node stops: what came and what went out (a replay that
        played N images and a node that heard fewer lost some on the way); none before the
        inputs were subscribed."""
        if not self.subscribed:
            return ''
        return (f'{self.images_received} depth images received, '
                f'{self.scans_published} scans published')

    def _converter_for(self, width: int, height: int) -> DepthToScan | None:
        conv = self._converter
        if conv is not None and (self._intrinsics is not None
                                 or (conv.intrinsics.width, conv.intrinsics.height)
                                 == (width, height)):
            return conv
        intrinsics = self._intrinsics
        if intrinsics is None:
            if not self.get_parameter('use_fallback_fov').value:
                refused = self._info_refused
                what = (f'no usable camera info on depth/camera_info (the last was refused: '
                        f'{refused})' if refused else 'no camera info on depth/camera_info yet')
                self.faults.report(
                    'no_camera_info', f'{what}; skipping images from {self._depth_topic} (set '
                    f'use_fallback_fov to convert them with a '
                    f'{self._config.fallback_fov_deg:g} deg field of view)', level='info')
                return None
            intrinsics = nominal_intrinsics(width, height, self._config.fallback_fov_deg)
        config = self._config
        cam_h = float(self.get_parameter('camera_height').value)
        if cam_h > 0.0:
            row = strip_row_for_height(cam_h, float(self.get_parameter('target_height').value),
                                       float(self.get_parameter('target_distance').value),
                                       intrinsics,
                                       bool(self.get_parameter('upside_down').value))
            config = DepthScanConfig(**{**config.__dict__, 'row': float(row)})
        # the fallback converter is replaced as soon as camera info arrives
        self._converter = DepthToScan(config, intrinsics)
        return self._converter


def parameter_names() -> tuple[str, ...]:
    """The parameters the node declares (its PARAMETERS table), without starting it."""
    return tuple(PARAMETERS)


def main(args: list[str] | None = None) -> int:
    return run_node(DepthToScanNode, args)


if __name__ == '__main__':
    import sys

    sys.exit(main())
