"""`prior-slam convert-depth IN_BAG -o OUT_BAG`: add a LaserScan topic computed from depth images.

Writes a copy of a rosbag2 bag in which every message is copied raw with its timestamp, and
each depth image (sensor_msgs/Image, or CompressedImage in the compressedDepth / 16-bit PNG
formats) is followed by its scan at the same timestamp, stamped with the image's header stamp.
The conversion is :class:`prior_slam.core.depth.DepthToScan`, the same as depth_to_scan_node's.

The intrinsics come from the camera info topic: the first camera info in the bag serves the
images recorded before it (a camera's intrinsics do not change), later ones replace it. A bag
without camera info is converted with a centred pinhole of ``--fallback-fov`` degrees.
The output is written beside OUT_BAG and renamed into place when complete. When the bag's
/tf_static places the images' frame but not the scans' (``--output-frame``), a transform placing
the scans' frame level at the camera's planar pose is added to /tf_static, so a consumer of the
scans finds the scanner where the camera is. A camera mounted upside down (its optical frame
rolled about the optical axis, y up) makes scans that turn clockwise: their frame is added
turned over (z down), as an upside-down scanner's is, and ``--camera-height`` counts the strip
row from the other side of cy.
"""
from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path
from typing import Any

from prior_slam.conversions.depth_scans import DepthScans, first_intrinsics, pick_info_topic
from prior_slam.conversions.family import ROSBAGS
from prior_slam.conversions.scan import scan_to_msg
from prior_slam.core.depth import REDUCERS, DepthScanConfig, Intrinsics
from prior_slam.errors import BagError, ConfigError, PriorSlamError
from prior_slam.io.atomic import refuse_existing_bag, staged_dir
from prior_slam.io.bag import BagReader, BagWriter, typestore

IMAGE = 'sensor_msgs/msg/Image'
COMPRESSED = 'sensor_msgs/msg/CompressedImage'
CAMERA_INFO = 'sensor_msgs/msg/CameraInfo'
LASER_SCAN = 'sensor_msgs/msg/LaserScan'
TF_MESSAGE = 'tf2_msgs/msg/TFMessage'


def add_arguments(parser: argparse.ArgumentParser) -> None:
    d = DepthScanConfig()
    parser.add_argument('in_bag', metavar='IN_BAG', help='rosbag2 directory with depth images')
    parser.add_argument('-o', '--output', required=True, metavar='OUT_BAG',
                        help='bag to write (refused if it exists, unless --force)')
    parser.add_argument('--force', action='store_true', help='replace an existing OUT_BAG')
    parser.add_argument('--depth-topic', default='/camera/depth/image_raw',
                        help='Image or CompressedImage depth topic (default %(default)s; if '
                        'absent, its /compressedDepth variant is used)')
    parser.add_argument('--info-topic', default=None,
                        help='CameraInfo topic (default: camera_info beside the depth topic, '
                        'else /camera/depth/camera_info, else the bag\'s only CameraInfo '
                        'topic; a topic named here must be in the bag)')
    parser.add_argument('--scan-topic', default='/scan', help='topic to add (default /scan)')
    strip = parser.add_argument_group('strip and ranges')
    strip.add_argument('--row', type=float, default=None,
                       help='centre row of the strip (default: the principal point row cy)')
    strip.add_argument('--scan-height', type=int, default=d.height,
                       help='rows in the strip (default %(default)s)')
    strip.add_argument('--camera-height', type=float, default=None,
                       help='level camera mounting height (m): pick the row that sees '
                       '--target-height at --target-distance')
    strip.add_argument('--target-height', type=float, default=1.0,
                       help='wall height to scan (m, default %(default)s)')
    strip.add_argument('--target-distance', type=float, default=2.0,
                       help='distance for --target-height (m, default %(default)s)')
    strip.add_argument('--reducer', choices=REDUCERS, default=d.reducer,
                       help='mean of valid pixels (thesis), median, or min (closest)')
    strip.add_argument('--min-valid', type=int, default=d.min_valid,
                       help='fewer valid pixels in a column -> no reading (default %(default)s)')
    strip.add_argument('--range-min', type=float, default=d.range_min,
                       help='m (default %(default)s)')
    strip.add_argument('--range-max', type=float, default=d.range_max,
                       help='m (default %(default)s)')
    strip.add_argument('--depth-scale', type=float, default=d.depth_scale,
                       help='metres per unit of 16-bit depth (default %(default)s = mm)')
    strip.add_argument('--output-frame', default=d.output_frame,
                       help='frame_id of the scans (default %(default)s)')
    strip.add_argument('--fallback-fov', type=float, default=d.fallback_fov_deg,
                       help='horizontal field of view (deg) when the bag has no camera info '
                       '(default %(default)s)')
    strip.add_argument('--scan-time', type=float, default=1.0 / 30.0,
                       help='LaserScan scan_time (s, default 1/30)')


def _config(args: argparse.Namespace) -> DepthScanConfig:
    if not (math.isfinite(args.scan_time) and 0.0 <= args.scan_time <= 10.0):
        msg = f'--scan-time must be from 0 to 10 s, got {args.scan_time!r}'
        raise ConfigError(msg)
    return DepthScanConfig(row=args.row, height=args.scan_height, reducer=args.reducer,
                           min_valid=args.min_valid, range_min=args.range_min,
                           range_max=args.range_max, fallback_fov_deg=args.fallback_fov,
                           output_frame=args.output_frame,
                           depth_scale=args.depth_scale).validate()


def _camera_mounting(reader: BagReader, depth_topic: str) -> tuple[Any, Any]:
    """(the bag's static transforms, offline.mount_chain of the first depth image's frame:
    base frame, planar pose, upside down; None when the transforms do not place it)."""
    from prior_slam.offline import mount_chain, static_transforms

    static = static_transforms(reader)
    if not static:
        return static, None
    for _, _, msg in reader.messages([depth_topic]):
        frame = str(msg.header.frame_id)
        return static, (mount_chain(static, frame) if frame else None)
    return static, None


def _output_frame_mounting(reader: BagReader, depth_topic: str, output_frame: str,
                           camera: tuple[Any, Any] | None = None) -> Any:
    """A /tf_static message placing the scans' frame, when the bag's static transforms place
    the depth images' frame but not it (a scan consumer would find the scanner at the robot's
    origin): at the camera's planar pose in the base frame, level, or turned over (z down) when
    the camera is mounted upside down, so a consumer mirrors the scans as it does an upside-down
    scanner's. None otherwise. ``camera``: :func:`_camera_mounting`'s result, if known."""
    from prior_slam.conversions.pose import quaternion_from_yaw, transform_stamped_msg

    static, found = camera if camera is not None else _camera_mounting(reader, depth_topic)
    if not static or output_frame.lstrip('/') in static or found is None:
        return None
    base, (x, y, yaw), upside_down = found
    # turned over: the heading yaw, then half a turn about the scan's x axis (z down)
    rotation = ((math.cos(yaw / 2.0), math.sin(yaw / 2.0), 0.0, 0.0) if upside_down
                else quaternion_from_yaw(yaw))
    tf = transform_stamped_msg((x, y, 0.0), rotation, base, output_frame.lstrip('/'),
                               reader.start_time, ROSBAGS)
    return ROSBAGS.new(TF_MESSAGE, transforms=[tf])


def _warn_mirrored_output_frame(camera: tuple[Any, Any], output_frame: str) -> None:
    """Warn when the bag already places the scans' frame, and one of it and the camera is
    upside down and the other is not: the scans would be read mirrored."""
    from prior_slam.offline import mount_chain

    static, found = camera
    frame = output_frame.lstrip('/')
    if found is None or frame not in static:
        return
    placed = mount_chain(static, frame)
    if placed is not None and bool(placed[2]) != bool(found[2]):
        which = 'the camera is upside down and it is not' if found[2] else \
            'it is upside down and the camera is not'
        print(f'prior-slam convert-depth: warning: the bag places the scans\' frame '
              f'{frame!r}, but {which}: the scans will read mirrored; choose another '
              f'--output-frame', file=sys.stderr)


def _add_like(writer: BagWriter, conn: Any) -> None:
    """Add a topic to ``writer`` with the source connection's definition and recorded QoS.

    Types outside the Jazzy typestore (a robot's own messages) keep their recorded definition.
    """
    ext = getattr(conn, 'ext', None)
    qos = list(getattr(ext, 'offered_qos_profiles', ()) or ())
    msgdef = getattr(getattr(conn, 'msgdef', None), 'data', None)
    inner = writer._writer  # noqa: SLF001 (BagWriter has no add-with-definition call)
    if conn.msgtype in typestore().types:
        c = inner.add_connection(conn.topic, conn.msgtype, typestore=typestore(),
                                 offered_qos_profiles=qos)
    else:
        c = inner.add_connection(conn.topic, conn.msgtype, msgdef=msgdef,
                                 rihs01=getattr(conn, 'digest', None), offered_qos_profiles=qos)
    writer._conns[conn.topic] = c  # noqa: SLF001


def run(args: argparse.Namespace) -> int:
    config = _config(args)
    out = refuse_existing_bag(args.output, force=args.force)
    in_path = Path(args.in_bag)
    if out.resolve() == in_path.resolve():
        raise BagError(f'output bag {str(out)!r} is the input bag')
    with BagReader(in_path) as reader:
        if not reader._reader.is2:  # noqa: SLF001
            raise BagError(f'bag {str(in_path)!r} is a ROS 1 bag; convert it to rosbag2 first '
                           '(rosbags-convert)')
        topics = reader.topics
        depth_topic = args.depth_topic
        if depth_topic not in topics and f'{depth_topic}/compressedDepth' in topics:
            depth_topic = f'{depth_topic}/compressedDepth'
        reader.require_topics([depth_topic])
        depth_type = topics[depth_topic]
        if depth_type not in (IMAGE, COMPRESSED):
            raise BagError(f'depth topic {depth_topic!r} holds {depth_type}, expected {IMAGE} '
                           f'or {COMPRESSED}')
        if args.scan_topic in topics:
            raise BagError(f'bag {str(in_path)!r} already has a topic {args.scan_topic!r}; '
                           'choose another --scan-topic')
        info_topic = pick_info_topic(topics, depth_topic, args.info_topic)
        intrinsics: Intrinsics | None = None
        if info_topic is None:
            infos = sorted(t for t, ty in topics.items() if ty == CAMERA_INFO)
            which = (f'none of its CameraInfo topics {infos} is beside {depth_topic!r} (name '
                     'one with --info-topic)' if infos else 'the bag has no camera info')
            print(f'prior-slam convert-depth: warning: {which}; using a '
                  f'{config.fallback_fov_deg:g} deg field of view', file=sys.stderr)
        else:
            intrinsics, refused = first_intrinsics(m for _, _, m in reader.messages([info_topic]))
            if intrinsics is None:
                raise BagError(f'camera info topic {info_topic!r} holds no usable camera info '
                               f'({refused})')
        if args.camera_height is not None and not (args.camera_height >= 0):
            msg = f'--camera-height must be >= 0 m (0: off, as the node), got {args.camera_height!r}'
            raise ConfigError(msg)
        camera = _camera_mounting(reader, depth_topic)
        upside_down = camera[1] is not None and bool(camera[1][2])
        scans = DepthScans(config, intrinsics, camera_height=args.camera_height or None,
                           target_height=args.target_height,
                           target_distance=args.target_distance, upside_down=upside_down)
        mount = _output_frame_mounting(reader, depth_topic, config.output_frame, camera)
        _warn_mirrored_output_frame(camera, config.output_frame)
        written = dropped = 0
        first_drop = ''
        with staged_dir(out) as tmp:
            with BagWriter(tmp, storage=reader.storage) as writer:  # the input's storage
                for conn in reader._reader.connections:  # noqa: SLF001
                    _add_like(writer, conn)
                writer.add_topic(args.scan_topic, LASER_SCAN)
                if mount is not None:
                    if '/tf_static' not in topics:
                        writer.add_topic('/tf_static', TF_MESSAGE)
                    writer.write('/tf_static', reader.start_time, mount)
                deser = typestore().deserialize_cdr
                for conn, t, raw in reader.raw():
                    writer.write_raw(conn.topic, t, raw)
                    if conn.topic == info_topic:
                        try:
                            scans.camera_info(deser(raw, CAMERA_INFO))
                        except PriorSlamError as err:
                            print(f'prior-slam convert-depth: warning: camera info at {t} '
                                  f'ignored: {err}', file=sys.stderr)
                    elif conn.topic == depth_topic:
                        try:
                            scan = scans.convert(deser(raw, depth_type))
                        except ConfigError:
                            raise
                        except PriorSlamError as err:
                            dropped += 1
                            first_drop = first_drop or f'at {t}: {err}'
                            if dropped <= 3:
                                print(f'prior-slam convert-depth: warning: depth image at {t} '
                                      f'dropped: {err}', file=sys.stderr)
                            continue
                        writer.write(args.scan_topic, t,
                                     scan_to_msg(scan, ROSBAGS, scan_time=args.scan_time))
                        written += 1
                if written == 0:
                    # an empty scan topic is no conversion: nothing is written, and the
                    # first reason is given
                    msg = (f'no depth image on {depth_topic!r} could be converted ('
                           + (f'{dropped} dropped; first {first_drop}' if dropped else
                              'the topic holds no message') + ')')
                    raise BagError(msg)
    print(f'wrote {str(out)!r}: {written} scans on {args.scan_topic} from {depth_topic}'
          + (f', {dropped} malformed images dropped' if dropped else ''))
    return 0
