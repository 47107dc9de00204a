"""FastSLAM over a recorded bag without DDS: the engine of ``prior-slam slam``.

The bag's odometry is read first and interpolated to each scan's stamp; the scans (or depth
images turned into scans by core/depth.DepthToScan when the bag has no scan topic) are then fed
to the core in stamp order, as fast as the machine allows. The sensor's pose on the robot comes
from /tf_static (base frame -> the scan's frame) when the bag has it. Outputs (see
:func:`run_slam`) are written file by file, each atomically.
"""
from __future__ import annotations

import json
import math
import os
import time
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from prior_slam.conversions.pose import (is_base_frame, pose2d_from_pose, turned_over,
                                         yaw_from_quaternion)
from prior_slam.conversions.scan import scan_from_msg
from prior_slam.conversions.time import stamp_to_ns
from prior_slam.core.fastslam import FastSlam, FastSlamConfig, compose, inverse
from prior_slam.core.scan import Scan
from prior_slam.errors import (BagError, ConfigError, DepthImageError, OdomGapError,
                               PoseError, PriorSlamError, ScanError)
from prior_slam.io.atomic import atomic_path, refuse_existing, write_text_atomic
from prior_slam.io.bag import BagReader
from prior_slam.io.mapio import read_yaml_mapping, save_map, shade_of
from prior_slam.io.trajectory import write_tum

SCAN_TOPIC = '/scan'
ODOM_TOPIC = '/odom'
DEPTH_TOPIC = '/camera/depth/image_raw'
CAMERA_INFO_TOPIC = '/camera/depth/camera_info'   # found beside the depth topic if not named
GROUND_TRUTH_TOPIC = '/ground_truth'
# Two odometry samples further apart than this (s) are not interpolated between: the robot may
# have turned a corner in the gap, and a straight line would spread the turn over it. As
# fastslam_node's odom_max_gap.
ODOM_MAX_GAP_S = 1.0


def _node_parameters(path: str | os.PathLike[str], node: str) -> dict[str, Any]:
    """The ``node: ros__parameters:`` mapping of a parameter file (ConfigError if none).

    The sections that name the node in any namespace (``node``, ``/node``, ``/**/node``) or
    every node (``/**``) are merged in file order, as rcl does."""
    doc = read_yaml_mapping(path, 'fastslam parameter file')
    names = (node, f'/{node}', f'/**/{node}', '/**')
    sections = [v.get('ros__parameters') for k, v in doc.items()
                if k in names and isinstance(v, dict)]
    params = None
    for part in sections:
        if isinstance(part, dict):
            params = {**(params or {}), **part}
    if not isinstance(params, dict):
        msg = (f'fastslam parameter file {str(path)!r} has no {node}: ros__parameters: '
               f'section')
        raise ConfigError(msg)
    return params


def load_config_file(path: str | os.PathLike[str], node: str = 'fastslam_node'
                     ) -> dict[str, Any]:
    """The core's keys from a fastslam parameter file (``node: ros__parameters: {...}``).

    Keys the core does not know (topics, frames: the node's) are left out; a file without the
    node section, or a non-mapping, is a ConfigError.
    """
    known = set(FastSlamConfig.field_names())
    return {k: v for k, v in _node_parameters(path, node).items() if k in known}


def node_parameter(path: str | os.PathLike[str], name: str, default: Any,
                   node: str = 'fastslam_node') -> Any:
    """One of the node's own parameters (not the core's) from a parameter file."""
    return _node_parameters(path, node).get(name, default)


def _count(n: int, noun: str) -> str:
    return f'{n} {noun}' + ('' if n == 1 else 's')


def _gap_ns(odom_max_gap: float | None) -> int | None:
    """``odom_max_gap`` (s, None: no limit) in ns; ConfigError when not positive."""
    if odom_max_gap is None:
        return None
    if not (isinstance(odom_max_gap, (int, float)) and odom_max_gap > 0
            and math.isfinite(odom_max_gap)):
        msg = f'odom_max_gap must be a positive number of seconds, got {odom_max_gap!r}'
        raise ConfigError(msg)
    return int(round(odom_max_gap * 1e9))


def interpolate_odometry(odom: np.ndarray, t_ns: int, tolerance_ns: int = 200_000_000,
                         max_gap_ns: int | None = None) -> tuple[float, float, float] | None:
    """Odometry pose at ``t_ns`` from (n, 4) rows (t_ns, x, y, yaw); None if out of span.

    Between samples the pose is linear in x, y and in the shortest yaw difference; a stamp
    within ``tolerance_ns`` of either end takes the end pose. A stamp strictly between two
    samples more than ``max_gap_ns`` apart raises OdomGapError (None: no limit).
    """
    t = odom[:, 0]
    if len(t) == 0 or t_ns < t[0] - tolerance_ns or t_ns > t[-1] + tolerance_ns:
        return None
    i = int(np.searchsorted(t, t_ns))
    if i <= 0:
        return tuple(odom[0, 1:])  # type: ignore[return-value]
    if i >= len(t):
        return tuple(odom[-1, 1:])  # type: ignore[return-value]
    a, b = odom[i - 1], odom[i]
    span = b[0] - a[0]
    if t_ns == b[0]:
        return tuple(b[1:])  # type: ignore[return-value]
    if max_gap_ns is not None and span > max_gap_ns:
        msg = (f'scan stamp {t_ns * 1e-9:.3f} s falls in a {span * 1e-9:.1f} s gap in the '
               f'odometry (odom_max_gap {max_gap_ns * 1e-9:g} s): the robot may have turned in it')
        raise OdomGapError(msg)
    f = 0.0 if span <= 0 else (t_ns - a[0]) / span
    dyaw = math.atan2(math.sin(b[3] - a[3]), math.cos(b[3] - a[3]))
    yaw = a[3] + f * dyaw
    return (a[1] + f * (b[1] - a[1]), a[2] + f * (b[2] - a[2]),
            math.atan2(math.sin(yaw), math.cos(yaw)))


# the messages odometry may come as (an Odometry, or a pose stream such as a motion-capture
# or localisation output)
ODOM_TYPES = ('nav_msgs/msg/Odometry', 'geometry_msgs/msg/PoseStamped',
              'geometry_msgs/msg/PoseWithCovarianceStamped')


def _pose_of(msg: Any) -> tuple[float, float, float]:
    """(x, y, yaw) of an Odometry, PoseStamped or PoseWithCovarianceStamped message."""
    pose = msg.pose
    if hasattr(pose, 'pose'):
        pose = pose.pose
    return pose2d_from_pose(pose)


class StaticTransforms(dict):
    """child frame -> (parent frame, planar transform x, y, yaw), and in ``down`` the child
    frames mounted upside down in their parent (conversions/pose.turned_over: a scanner frame
    whose z axis points down, an optical frame whose y axis points up)."""

    def __init__(self) -> None:
        super().__init__()
        self.down: set[str] = set()


# Bag time (s) from the first /tf message within which a mounting /tf_static lacks is looked for
# on /tf (a ROS 1 static_transform_publisher sends it there, again and again, from when it was
# started): reading stops earlier once the frames asked for are placed.
TF_FALLBACK_SECONDS = 60.0


def _tf_topics(topics: dict[str, str]) -> list[str]:
    """The bag's /tf topics (also namespaced ones, ``/robot1/tf``)."""
    return [t for t in topics if t == '/tf' or t.endswith('/tf')]


def _add_transform(out: StaticTransforms, tf: Any) -> None:
    child = str(tf.child_frame_id).lstrip('/')
    tr = tf.transform.translation
    try:
        yaw = yaw_from_quaternion(tf.transform.rotation)
    except PoseError:
        return
    yaw = _forward_yaw(tf.transform.rotation, yaw)
    out[child] = (str(tf.header.frame_id).lstrip('/'), (float(tr.x), float(tr.y), yaw))
    if turned_over(tf.transform.rotation):
        out.down.add(child)
    else:
        out.down.discard(child)


def static_transforms(reader: BagReader, frames: tuple[str, ...] = (),
                      base: str | None = None) -> StaticTransforms:
    """child frame -> (parent frame, planar transform) from the bag's /tf_static topics (also
    namespaced ones, ``/robot1/tf_static``), then for frames they lack, from its /tf topics (a
    ROS 1 static_transform_publisher, or a driver that sends its mounting on /tf): the first
    TF_FALLBACK_SECONDS of them, or fewer once every one of ``frames`` is placed on the base
    (:func:`mount_chain` with ``base``)."""
    out = StaticTransforms()
    topics = list(reader.topics)
    statics = [t for t in topics if t == '/tf_static' or t.endswith('/tf_static')]
    if statics:
        for _, _, msg in reader.messages(statics):
            for tf in getattr(msg, 'transforms', ()):
                _add_transform(out, tf)
    wanted = [f for f in frames if f]

    def placed() -> bool:
        return bool(wanted) and all(mount_chain(out, f, base) is not None for f in wanted)

    dynamic = _tf_topics(reader.topics)
    if not dynamic or placed():
        return out
    stop = None
    for _, t, msg in reader.messages(dynamic):
        if stop is None:
            stop = t + int(TF_FALLBACK_SECONDS * 1e9)
        if t > stop:
            break
        new = False
        for tf in getattr(msg, 'transforms', ()):
            if str(tf.child_frame_id).lstrip('/') not in out:    # only what /tf_static lacks
                _add_transform(out, tf)
                new = True
        if new and placed():
            break
    return out


def _forward_yaw(q: Any, yaw: float) -> float:
    """Heading of the frame's looking direction in its parent's plane.

    A frame whose z axis lies in the parent's plane is an optical frame (REP 103: z forward,
    x right, y down), as a depth camera's is: a scan made from its image looks along z, so the
    heading is that of z (its quaternion's yaw would be 90 deg off). Otherwise it is ``yaw``,
    the heading of x.
    """
    w, x, y, z = float(q.w), float(q.x), float(q.y), float(q.z)
    n = math.sqrt(w * w + x * x + y * y + z * z) or 1.0
    w, x, y, z = w / n, x / n, y / n, z / n
    zx, zy, zz = 2.0 * (x * z + w * y), 2.0 * (y * z - w * x), 1.0 - 2.0 * (x * x + y * y)
    if abs(zz) < 0.5:
        return math.atan2(zy, zx)
    return yaw


def sensor_pose_from_tf(static: dict[str, tuple[str, tuple[float, float, float]]],
                        frame: str, base: str | None = None
                        ) -> tuple[float, float, float] | None:
    """The pose of ``frame`` in the robot's base frame by chaining static transforms."""
    found = mounting_from_tf(static, frame, base)
    return None if found is None else found[1]


def mounting_from_tf(static: dict[str, tuple[str, tuple[float, float, float]]], frame: str,
                     base: str | None = None
                     ) -> tuple[str, tuple[float, float, float]] | None:
    """(the base frame, planar pose of ``frame`` in it) by chaining static transforms."""
    found = mount_chain(static, frame, base)
    return None if found is None else (found[0], found[1])


def mount_chain(static: dict[str, tuple[str, tuple[float, float, float]]], frame: str,
                base: str | None = None
                ) -> tuple[str, tuple[float, float, float], bool] | None:
    """(the base frame, planar pose of ``frame`` in it, whether ``frame`` is upside down in
    it) by chaining static transforms up to the robot's base: ``base`` (the odometry's child
    frame) when the chain reaches it, else the first body frame (``is_base_frame``) on it; a
    link of a StaticTransforms' ``down`` set turns what is below it over."""
    frame = frame.lstrip('/')
    base = (base or '').lstrip('/') or None
    if frame == base or is_base_frame(frame):
        return frame, (0.0, 0.0, 0.0), False
    down = getattr(static, 'down', set())
    chain = []
    cur = frame
    end = None                  # links up to the first body frame
    for _ in range(32):
        if cur not in static:
            break
        parent, tf = static[cur]
        chain.append((tf, cur in down))
        if parent == base:
            end = len(chain)
            break
        if end is None and is_base_frame(parent):
            end = len(chain)
            if base is None:
                break
        cur = parent
    if end is None:
        return None
    pose, flip = (0.0, 0.0, 0.0), 1.0
    for (x, y, yaw), turned in reversed(chain[:end]):
        # below a frame that is turned over, y and yaw run the other way
        pose = compose(pose, (x, flip * y, flip * yaw))
        if turned:
            flip = -flip
    top = frame
    for _ in range(end):
        top = static[top][0]
    return top, pose, flip < 0


def unplaced_frame_warning(frame: str) -> str | None:
    """The warning for scans in ``frame`` when the bag's transforms do not place it on the
    robot's base (None for no frame or a body frame: the scanner is at the base)."""
    if not frame or is_base_frame(frame):
        return None
    return (f'scans are in frame {frame!r} and the bag\'s transforms do not place it on the '
            f'robot\'s base: mapping with the scanner at the base, facing forward; pass '
            f'--sensor-pose X Y YAW if it is not there')


@dataclass
class SlamResult:
    out_dir: Path
    metrics: dict[str, Any]
    trajectory: np.ndarray       # (n, 4) t (s), x, y, yaw for every scan


def _depth_scans(reader: BagReader, depth_topic: str, info_topic: str,
                 config: Any = None) -> Any:
    """Yield (bag time, Scan) made from depth images with core/depth.DepthToScan, or (bag time,
    DepthImageError) for an image that cannot be converted (the caller drops it and goes on).

    The scans keep the image's frame, whose mounting /tf_static gives (an optical frame looks
    along its z axis, see :func:`_forward_yaw`)."""
    from prior_slam.conversions.depth_scans import DepthScans, first_intrinsics
    from prior_slam.core.depth import DepthScanConfig

    intrinsics, refused = first_intrinsics(m for _, _, m in reader.messages([info_topic]))
    if intrinsics is None:
        msg = f'camera info topic {info_topic!r} holds no usable camera info ({refused})'
        raise BagError(msg)
    scans = DepthScans(config or DepthScanConfig(), intrinsics)
    for topic, t, msg in reader.messages([depth_topic, info_topic]):
        if topic == info_topic:
            try:
                scans.camera_info(msg)
            except DepthImageError:
                pass    # an uncalibrated camera info: the intrinsics before it stay
            continue
        try:
            scan = scans.convert(msg, frame_id=str(msg.header.frame_id))
        except DepthImageError as err:
            yield t, err
            continue
        yield t, scan


# A message whose header stamp sits this far from its neighbours', measured against the times
# the bag recorded them, is stamped wrong (a driver's clock glitch, one message in the future):
# kept, it would make every message after it "go back in time" until its stamp came round.
# Measured against the neighbours (four each side), not the whole bag: a simulation recorded
# slower than real time lets header and bag time drift apart, but slowly.
FAR_STAMP_NS = 5_000_000_000
FAR_STAMP_NEIGHBOURS = 4


class FarStampError(ScanError):
    """A scan whose stamp is far from its neighbours' (far_from_recording)."""


def far_from_recording(offsets_ns: np.ndarray, half: int = FAR_STAMP_NEIGHBOURS,
                       tolerance_ns: int = FAR_STAMP_NS) -> np.ndarray:
    """Mask of the messages whose (header stamp - bag time) is more than ``tolerance_ns``
    from the median of the ``half`` messages before and after it."""
    o = np.asarray(offsets_ns, dtype=np.float64)
    n = len(o)
    if n < 3:
        return np.zeros(n, dtype=bool)
    pad = np.concatenate([np.full(half, np.nan), o, np.full(half, np.nan)])
    win = np.lib.stride_tricks.sliding_window_view(pad, 2 * half + 1).copy()
    win[:, half] = np.nan                                   # not itself
    with np.errstate(all='ignore'):
        ref = np.nanmedian(win, axis=1)
    return np.abs(o - ref) > tolerance_ns


def _item_stamp(item: Any) -> int | None:
    if isinstance(item, Scan):
        return item.stamp_ns or None
    header = getattr(item, 'header', None)
    return stamp_to_ns(header.stamp) or None if header is not None else None


def _drop_far_stamps(source: Iterator[tuple[int, Any]]) -> Iterator[tuple[int, Any]]:
    """``source`` with each scan whose stamp is far from its neighbours' (the rule of
    far_from_recording, on a stream) replaced by a FarStampError the consumer counts; looks
    FAR_STAMP_NEIGHBOURS items ahead."""
    from collections import deque

    half = FAR_STAMP_NEIGHBOURS
    before: deque[float] = deque(maxlen=half)       # offsets of the items already given
    ahead: deque[tuple[int, Any, float]] = deque()

    def judge(t: int, item: Any, off: float) -> tuple[int, Any]:
        others = [o for o in (*before, *(a[2] for a in ahead)) if not math.isnan(o)]
        if not math.isnan(off):
            before.append(off)
            if len(others) >= 2 and abs(off - float(np.median(others))) > FAR_STAMP_NS:
                return t, FarStampError(f'scan stamp {off * 1e-9:+.1f} s from its bag time, '
                                        f'far from its neighbours\' (a wrong stamp): left out')
        return t, item

    for t, item in source:
        stamp = _item_stamp(item)
        ahead.append((t, item, float(stamp - t) if stamp is not None else math.nan))
        if len(ahead) > half:
            yield judge(*ahead.popleft())
    while ahead:
        yield judge(*ahead.popleft())


def as_scan(item: Any) -> Scan:
    """The Scan of an item of :attr:`BagScans.source`: a Scan, a LaserScan message, or the
    PriorSlamError a depth image that could not be converted left (raised here)."""
    if isinstance(item, Scan):
        return item
    if isinstance(item, PriorSlamError):
        raise item
    return scan_from_msg(item)


@dataclass
class BagScans:
    """What a bag offers a scan consumer: its odometry rows (ns, x, y, yaw) sorted by stamp,
    its static transforms, and the (bag ns, LaserScan message or Scan) items in order."""
    odom: np.ndarray
    static: dict[str, tuple[str, tuple[float, float, float]]]
    source: Iterator[tuple[int, Any]]
    use_depth: bool
    odom_dropped: dict[str, int] = field(default_factory=dict)  # kind -> messages left out
    base_frame: str | None = None       # the odometry's child frame, when it names one
    notes: list[str] = field(default_factory=list)   # where the odometry came from, if not
                                                     # the topic asked for


def open_scans(reader: BagReader, bag: str | os.PathLike[str], scan_topic: str = SCAN_TOPIC,
               odom_topic: str = ODOM_TOPIC, depth_topic: str = DEPTH_TOPIC,
               camera_info_topic: str | None = None, depth_config: Any = None
               ) -> BagScans:
    """The odometry and scans of an open bag. With no ``scan_topic`` but a depth topic and
    its camera info, the depth core makes the scans; the camera info topic is
    ``camera_info_topic`` when given (it must be in the bag), else the one beside the depth
    topic, as convert-depth finds it (conversions/depth_scans.pick_info_topic). Missing topics
    or no usable odometry raise a BagError naming them.

    ``odom_topic`` may be a /tf topic: the odometry is then its odom -> base transforms
    (:func:`tf_odometry`); so it is too, with a note, when the default ODOM_TOPIC is missing
    and the bag has no other Odometry topic (one it has is named in the refusal)."""
    from prior_slam.conversions.depth_scans import CAMERA_INFO, pick_info_topic

    topics = reader.topics
    if depth_topic not in topics and f'{depth_topic}/compressedDepth' in topics:
        depth_topic = f'{depth_topic}/compressedDepth'       # as convert-depth takes it
    notes: list[str] = []
    use_tf = odom_topic in _tf_topics(topics)
    tf_found = None
    # the frame the scans come in: /tf odometry is taken for the robot that carries it
    sensor_topic = scan_topic if scan_topic in topics else depth_topic
    sensor_frame = first_frame(reader, sensor_topic) if sensor_topic in topics else ''
    if odom_topic not in topics:
        others = sorted(t for t, ty in topics.items()
                        if ty == ODOM_TYPES[0] and 'truth' not in t.lower())
        tf_rows = (tf_odometry(reader, frame=sensor_frame)
                   if odom_topic == ODOM_TOPIC and _tf_topics(topics) else None)
        if others:
            also = (f', or --odom-topic {tf_rows[0]} for its {tf_rows[1]} -> {tf_rows[2]} '
                    f'transforms' if tf_rows else '')
            which = (f'its Odometry topic is {others[0]!r}: pass --odom-topic {others[0]}'
                     if len(others) == 1 else
                     f'its Odometry topics are {", ".join(others)}: choose one with '
                     f'--odom-topic')
            msg = f'bag {str(bag)!r} has no topic {odom_topic!r}; {which}{also}'
            raise BagError(msg)
        if tf_rows is None:
            reader.require_topics([odom_topic])
        use_tf, tf_found, odom_topic = True, tf_rows, tf_rows[0]
    info_topic = None
    if scan_topic not in topics and depth_topic in topics:
        info_topic = pick_info_topic(topics, depth_topic, camera_info_topic)
        if info_topic is None:
            infos = sorted(t for t, ty in topics.items() if ty == CAMERA_INFO)
            which = (f'none of its CameraInfo topics {infos} is beside it' if infos
                     else 'the bag has no CameraInfo topic')
            msg = (f'bag {str(bag)!r} has no topic {scan_topic!r}, and its depth topic '
                   f'{depth_topic!r} has no camera info ({which}; name one with '
                   f'--camera-info-topic)')
            raise BagError(msg)
    use_depth = info_topic is not None
    if scan_topic not in topics and not use_depth:
        have = ', '.join(sorted(topics)) or 'none'
        msg = (f'bag {str(bag)!r} has no topic {scan_topic!r} and no depth topic '
               f'{depth_topic!r} (topics: {have}; choose them with --scan-topic, '
               f'--depth-topic)')
        raise BagError(msg)
    wanted = [] if use_tf else [(odom_topic, ODOM_TYPES, '--odom-topic')]
    if not use_depth:
        wanted.append((scan_topic, ('sensor_msgs/msg/LaserScan',), '--scan-topic'))
    for topic, types, option in wanted:
        if topics[topic] not in types:
            msg = (f'bag {str(bag)!r}: topic {topic!r} holds {topics[topic]}, not '
                   f'{" or ".join(types)} (choose another with {option})')
            raise BagError(msg)
    rows = []
    backwards = unusable = 0
    first_refusal = ''
    read = []
    base_frame = None
    if use_tf:
        found = tf_found or tf_odometry(reader, [odom_topic], frame=sensor_frame)
        if found is None:
            msg = (f'bag {str(bag)!r}: topic {odom_topic!r} holds no odom -> base transforms '
                   f'to take as odometry')
            raise BagError(msg)
        _, parent, base_frame, read, unusable, first_refusal = found
        notes.append(f'odometry: the {parent} -> {base_frame} transforms on {odom_topic}'
                     + (f' (the bag has no Odometry topic {ODOM_TOPIC!r})' if tf_found else ''))
    else:
        for _, t, msg in reader.messages([odom_topic]):
            if base_frame is None:
                base_frame = str(getattr(msg, 'child_frame_id', '') or '').lstrip('/') or None
            try:
                x, y, yaw = _pose_of(msg)
            except PriorSlamError as err:
                unusable += 1
                first_refusal = first_refusal or str(err)
                continue
            read.append((stamp_to_ns(msg.header.stamp) or t, t, x, y, yaw))
    stamped = np.array([[r[0], r[1]] for r in read], dtype=np.int64).reshape(-1, 2)
    far = far_from_recording(stamped[:, 0] - stamped[:, 1])
    for (stamp, _t, x, y, yaw), off in zip(read, far, strict=True):
        if off:
            continue
        if rows and stamp <= rows[-1][0]:
            # older than the odometry before it (time going backwards) or a repeat: dropped,
            # as fastslam_node drops it, so the history stays the one the robot reported
            backwards += stamp < rows[-1][0]
            continue
        rows.append((stamp, x, y, yaw))
    if not rows:
        msg = (f'bag {str(bag)!r}: topic {odom_topic!r} holds no usable odometry'
               + (f' (first refused: {first_refusal})' if first_refusal else ''))
        raise BagError(msg)
    odom = np.asarray(rows, dtype=np.float64)
    static = static_transforms(reader, (first_frame(reader, depth_topic if use_depth
                                                     else scan_topic),), base_frame)
    if use_depth:
        source: Iterator[tuple[int, Any]] = _depth_scans(reader, depth_topic, info_topic,
                                                         depth_config)
    else:
        source = ((t, msg) for _, t, msg in reader.messages([scan_topic]))
    return BagScans(odom, static, _drop_far_stamps(source), use_depth,
                    {k: v for k, v in (('odometry_backwards', backwards),
                                       ('odometry_unusable', unusable),
                                       ('odometry_stamp_far_from_recording', int(far.sum())))
                     if v}, base_frame, notes)


def first_frame(reader: BagReader, topic: str) -> str:
    """The frame of the first message on ``topic`` ('' if none)."""
    for _, _, msg in reader.messages([topic]):
        return str(getattr(getattr(msg, 'header', None), 'frame_id', '') or '').lstrip('/')
    return ''


def odometry_child_frame(reader: BagReader, topic: str) -> str | None:
    """The child frame (the robot's base) of the first message on an odometry ``topic``."""
    for _, _, msg in reader.messages([topic]):
        return str(getattr(msg, 'child_frame_id', '') or '').lstrip('/') or None
    return None


def _is_odom_frame(frame: str) -> bool:
    """Whether ``frame`` is an odometry frame (REP 105 ``odom``, namespaced or not, or a
    variant such as ``odom_combined`` or ``wheel_odom``)."""
    return 'odom' in frame.strip('/').rsplit('/', 1)[-1]


def tf_odometry(reader: BagReader, topics: list[str] | None = None, frame: str = ''
                ) -> tuple[str, str, str, list[tuple[int, int, float, float, float]], int,
                           str] | None:
    """The odometry a bag sends only on /tf (a TurtleBot's odom -> base_footprint): (its
    topic, the odom frame, the base frame, rows (stamp ns, bag ns, x, y, yaw), transforms
    refused, the first refusal), from the transforms of ``topics`` (default: the bag's /tf
    topics) whose parent is an odometry frame: to the frame the scans' ``frame`` is mounted
    on (another robot's odometry in the same bag is not this one's), else to a body frame
    (``is_base_frame``) if one is there; of several, the one sent most often. None if there
    is none."""
    topics = topics if topics is not None else _tf_topics(reader.topics)
    if not topics:
        return None
    carriers = set()            # the scans' frame and every frame it hangs from
    if frame:
        static = static_transforms(reader, (frame,))
        cur = frame.lstrip('/')
        for _ in range(32):
            carriers.add(cur)
            if cur not in static:
                break
            cur = static[cur][0]
    pairs: dict[tuple[str, str, str], list[Any]] = {}
    refused: dict[tuple[str, str, str], list[str]] = {}
    for topic, t, msg in reader.messages(topics):
        for tf in getattr(msg, 'transforms', ()):
            parent = str(tf.header.frame_id).lstrip('/')
            if not _is_odom_frame(parent):
                continue
            key = (topic, parent, str(tf.child_frame_id).lstrip('/'))
            rows = pairs.setdefault(key, [])
            try:
                x, y = float(tf.transform.translation.x), float(tf.transform.translation.y)
                yaw = yaw_from_quaternion(tf.transform.rotation)
                if not (math.isfinite(x) and math.isfinite(y)):
                    raise PoseError(f'transform translation must be finite, got ({x!r}, {y!r})')
            except PoseError as err:
                refused.setdefault(key, []).append(str(err))
                continue
            rows.append((stamp_to_ns(tf.header.stamp) or t, t, x, y, yaw))
    if not pairs:
        return None
    key = max(pairs, key=lambda k: (k[2] in carriers, is_base_frame(k[2]),
                                    len(pairs[k]) + len(refused.get(k, ()))))
    bad = refused.get(key, [])
    return (*key, pairs[key], len(bad), bad[0] if bad else '')


def read_ground_truth(bag: str | Path, topic: str = GROUND_TRUTH_TOPIC) -> np.ndarray:
    """(n, 4) t, x, y, yaw of the bag's true poses (t in seconds of header stamp)."""
    from prior_slam.conversions.pose import pose2d_from_pose

    rows = []
    with BagReader(bag) as reader:
        reader.require_topics([topic])
        for _topic, _t, msg in reader.messages([topic]):
            x, y, yaw = pose2d_from_pose(msg.pose.pose)
            rows.append((stamp_to_ns(msg.header.stamp) * 1e-9, x, y, yaw))
    return np.asarray(rows, dtype=np.float64)


def pose_at_first_odometry(bag: str | Path, rows: np.ndarray,
                           odom_topic: str = ODOM_TOPIC) -> np.ndarray:
    """(x, y, yaw) of ``rows`` (t s, x, y, yaw: a ground truth) at the header stamp of the bag's
    first odometry message: the pose initial_pose is given at, by fastslam_node and by
    `prior-slam slam` (ground truth from motion capture often starts before the base driver,
    and the robot may move meanwhile). The first row for a bag without odometry, or whose
    truth starts after it."""
    first = None
    with BagReader(bag) as reader:
        if odom_topic in reader.topics:
            for _topic, _t, msg in reader.messages([odom_topic]):
                first = stamp_to_ns(msg.header.stamp)
                break
    if first is None:
        return rows[0, 1:]
    ns = np.column_stack([np.round(rows[:, 0] * 1e9), rows[:, 1:]])
    pose = interpolate_odometry(ns, first, tolerance_ns=0)
    if pose is None:
        return rows[0, 1:] if first < ns[0, 0] else rows[-1, 1:]
    return np.asarray(pose, dtype=np.float64)


def start_odometry(odom: np.ndarray, first_scan: tuple[float, float, float]
                   ) -> tuple[float, float, float]:
    """The odometry pose initial_pose is given at: the bag's first odometry message, where
    fastslam_node anchors it too (a camera that starts after the base, or first images lost
    in the recording, must not move the start to a later pose); the first scan's when the
    odometry is empty."""
    if not len(odom):
        return first_scan
    return (float(odom[0, 1]), float(odom[0, 2]), float(odom[0, 3]))


def read_first_scans(bag: str, count: int, initial_pose: tuple[float, float, float],
                     scan_topic: str = SCAN_TOPIC, odom_topic: str = ODOM_TOPIC,
                     depth_topic: str = DEPTH_TOPIC, camera_info_topic: str | None = None,
                     sensor_pose: tuple[float, float, float] | None = None,
                     depth_config: Any = None, odom_max_gap: float | None = ODOM_MAX_GAP_S,
                     warnings: list[str] | None = None, notes: list[str] | None = None
                     ) -> tuple[list[Any], list[tuple[float, float, float]]]:
    """The first ``count`` scans of a bag that hold a hit (made from depth images when it has
    no scan topic, as `prior-slam slam` does) and the sensor's map-frame pose at each: the
    odometry moved so that its first message's robot pose is ``initial_pose`` (as
    fastslam_node and `prior-slam slam` take it).

    ``warnings`` and ``notes``, when given, receive what `prior-slam slam` would say of the
    same bag: a scan frame the transforms do not place (:func:`unplaced_frame_warning`), and
    where the odometry came from when not from the topic asked for (BagScans.notes)."""
    from prior_slam.core.ism import usable_beams

    if not Path(bag).exists():
        msg = f'bag {bag!r} does not exist'
        raise BagError(msg)
    with BagReader(bag) as reader:
        bag_scans = open_scans(reader, bag, scan_topic, odom_topic, depth_topic,
                               camera_info_topic, depth_config=depth_config)
        odom, static, source = bag_scans.odom, bag_scans.static, bag_scans.source
        if notes is not None:
            notes.extend(bag_scans.notes)
        scans: list[Scan] = []
        poses: list[tuple[float, float, float]] = []
        first_odom = None
        mount = sensor_pose
        upside_down = False
        for t_bag, item in source:
            try:
                scan = as_scan(item)
            except PriorSlamError:
                continue
            try:
                pose = interpolate_odometry(odom, scan.stamp_ns or t_bag,
                                            max_gap_ns=_gap_ns(odom_max_gap))
            except OdomGapError:
                continue
            if pose is None:
                continue
            if first_odom is None:
                first_odom = start_odometry(odom, pose)
                if mount is None:
                    found = (mount_chain(static, scan.frame_id, bag_scans.base_frame)
                             if scan.frame_id else None)
                    mount = (0.0, 0.0, 0.0) if found is None else found[1]
                    upside_down = found is not None and found[2]
                    unplaced = unplaced_frame_warning(scan.frame_id) if found is None else None
                    if unplaced and warnings is not None:
                        warnings.append(unplaced)
            if upside_down:
                scan = scan.mirrored()
            base = compose(initial_pose, compose(inverse(first_odom), pose))
            if not usable_beams(scan, scan.range_max)[2].any():
                continue        # sees nothing: registration passes it over
            scans.append(scan)
            poses.append(compose(base, mount))
            if len(scans) >= count:
                break
    if not scans:
        msg = f'bag {bag!r}: no scan with odometry to register to'
        raise BagError(msg)
    return scans, poses


def run_slam(bag: str | os.PathLike[str], out_dir: str | os.PathLike[str],
             config: FastSlamConfig | None = None, prior: Any = None,
             initial_pose: tuple[float, float, float] = (0.0, 0.0, 0.0),
             scan_topic: str = SCAN_TOPIC, odom_topic: str = ODOM_TOPIC,
             depth_topic: str = DEPTH_TOPIC, camera_info_topic: str | None = None,
             ground_truth_topic: str = GROUND_TRUTH_TOPIC,
             sensor_pose: tuple[float, float, float] | None = None,
             depth_config: Any = None, force: bool = False,
             progress: bool = False, snapshot_every: int = 10,
             odom_max_gap: float | None = ODOM_MAX_GAP_S) -> SlamResult:
    """Run FastSLAM over ``bag`` and write, in ``out_dir``:

    map.yaml + map.pgm (trinary nav2 map), map_probability.yaml + .pgm (graded), map.png,
    trajectory.tum (one line per scan, map frame), metrics.json, and
    snapshots/map_NNNNN.npz (p_occ bottom row first, resolution, origin_x, origin_y,
    stamp_ns, update) every ``snapshot_every`` updates and after the last one. A scan inside
    a gap of more than ``odom_max_gap`` s in the odometry is dropped (None: no limit).
    """
    t_start = time.perf_counter()
    max_gap_ns = _gap_ns(odom_max_gap)
    gaps: set[int] = set()                  # the odometry gaps scans were dropped in
    out = refuse_existing(out_dir, force=force, what='output directory')
    config = config or FastSlamConfig()
    with BagReader(bag) as reader:
        topics = reader.topics
        scans_in = open_scans(reader, bag, scan_topic, odom_topic, depth_topic,
                              camera_info_topic, depth_config)
        odom, static, source, use_depth = (scans_in.odom, scans_in.static, scans_in.source,
                                           scans_in.use_depth)
        truth_rows = []
        if ground_truth_topic in topics:
            for _, t, msg in reader.messages([ground_truth_topic]):
                try:
                    x, y, yaw = _pose_of(msg)
                except (PriorSlamError, AttributeError):
                    continue
                truth_rows.append(((stamp_to_ns(msg.header.stamp) or t) * 1e-9, x, y, yaw))
        total = reader.counts.get(depth_topic if use_depth else scan_topic, 0)
        slam: FastSlam | None = None
        rows: list[tuple[float, float, float, float]] = []
        # per row: the update it follows (index into the filter's lineage) and its odometry
        anchors: list[tuple[float, float, float, float]] = []      # FastSlam.anchor rows
        skipped: dict[str, int] = dict(scans_in.odom_dropped)
        reasons: dict[str, str] = {}        # the first message of each kind dropped, and why
        snapshots = _Snapshots(out / 'snapshots')
        bar = None
        if progress:
            from tqdm import tqdm
            bar = tqdm(total=total, unit='scan', desc='slam', leave=False)
        sensor_source = 'argument' if sensor_pose is not None else 'none'
        mirrored = False                     # the scanner is mounted upside down
        warnings: list[str] = []
        if prior is not None and getattr(prior, 'walls', None) is not None \
                and prior.walls.any():
            from prior_slam.core.registration import PRIOR_FIT_SCANS, prior_fit_warning

            try:
                first, at = read_first_scans(str(bag), PRIOR_FIT_SCANS, initial_pose,
                                             scan_topic, odom_topic, depth_topic,
                                             camera_info_topic, sensor_pose, depth_config,
                                             odom_max_gap)
            except PriorSlamError:
                first, at = [], []                  # nothing to judge: the run says why
            fit = prior_fit_warning(prior, first, at) if first else None   # core.registration
            if fit is not None:
                warnings.append(fit)
        t_core = 0.0
        for t_bag, item in source:
            if bar is not None:
                bar.update(1)
            try:
                scan = as_scan(item)
            except PriorSlamError as err:
                kind = ('scan_stamp_far_from_recording' if isinstance(err, FarStampError)
                        else 'bad_depth_image' if use_depth else 'bad_scan')
                skipped[kind] = skipped.get(kind, 0) + 1
                reasons.setdefault(kind, f'{err} (bag time {t_bag})')
                continue
            stamp = scan.stamp_ns or t_bag
            try:
                pose = interpolate_odometry(odom, stamp, max_gap_ns=max_gap_ns)
            except OdomGapError as err:
                # as fastslam_node: dropped, not given a pose interpolated through the gap;
                # the filter goes on from the next scan with the odometry's whole motion
                skipped['scan_odom_gap'] = skipped.get('scan_odom_gap', 0) + 1
                reasons.setdefault('scan_odom_gap', f'{err} (bag time {t_bag})')
                gaps.add(int(np.searchsorted(odom[:, 0], stamp)))
                continue
            if pose is None:
                skipped['no_odometry'] = skipped.get('no_odometry', 0) + 1
                continue
            if slam is None:
                sp = sensor_pose
                if sp is None:
                    found = (mount_chain(static, scan.frame_id, scans_in.base_frame)
                             if scan.frame_id else None)
                    sp = None if found is None else found[1]
                    mirrored = found is not None and found[2]
                    sensor_source = ('none' if sp is None else 'base frame'
                                     if found[0] == scan.frame_id.lstrip('/') else 'tf')
                    unplaced = unplaced_frame_warning(scan.frame_id) if found is None else None
                    if unplaced:
                        warnings.append(unplaced)
                    if mirrored:
                        warnings.append(f'sensor frame {scan.frame_id!r} is mounted upside '
                                        f'down: its scans are turned over')
                # initial_pose is the robot's at the bag's first odometry: the filter starts
                # where the odometry has taken it since (the camera may start later)
                start = compose(initial_pose, compose(inverse(start_odometry(odom, pose)), pose))
                slam = FastSlam(config, np.random.default_rng(config.seed), prior=prior,
                                initial_pose=start, sensor_pose=sp or (0.0, 0.0, 0.0))
            if mirrored:        # from the first scan on: the mounting is known from it
                scan = scan.mirrored()
            c0 = time.perf_counter()
            try:
                updated = slam.process(pose, scan)
            except PriorSlamError as err:
                # the scan is dropped from the filter but keeps its trajectory line
                kind = type(err).__name__
                skipped[kind] = skipped.get(kind, 0) + 1
                reasons.setdefault(kind, f'{err} (bag time {t_bag})')
                try:
                    rows.append((stamp * 1e-9, *slam.propagate(pose)))
                    anchors.append(slam.anchor(pose))
                except PriorSlamError:
                    pass
                continue
            t_core += time.perf_counter() - c0
            rows.append((stamp * 1e-9, *slam.pose))
            anchors.append(slam.anchor(pose))
            if updated and snapshot_every > 0 and slam.stats['updates'] % snapshot_every == 0:
                snapshots.write(slam, stamp)
        if bar is not None:
            bar.close()
    if gaps:
        warnings.append(
            f'{_count(skipped["scan_odom_gap"], "scan")} fell in '
            f'{_count(len(gaps), "gap")} in the odometry longer '
            f'than odom_max_gap {odom_max_gap:g} s and were dropped (first: '
            f'{reasons["scan_odom_gap"]}); raise --odom-max-gap if the odometry is that sparse '
            f'by design')
    if slam is None or not rows:
        snapshots.close()
        why = '; '.join(f'{k}: {v}' for k, v in reasons.items())
        msg = (f'bag {str(bag)!r}: no scan could be processed (skipped: {skipped or "none"}'
               + (f'; first of each: {why}' if why else '') + ')')
        raise BagError(msg)
    out.mkdir(parents=True, exist_ok=True)
    snapshots.write(slam, int(round(rows[-1][0] * 1e9)))
    traj = np.asarray(rows, dtype=np.float64)
    if config.map_mode == 'per_particle':
        traj = slam.lineage_trajectory(traj, anchors)
    m = slam.map
    p_occ = m.probability()
    unknown = m.unknown()
    save_map(out / 'map.yaml', p_occ, m.spec, mode='trinary', unknown=unknown)
    save_map(out / 'map_probability.yaml', p_occ, m.spec, mode='scale', unknown=unknown)
    _write_png(out / 'map.png', p_occ, unknown)
    write_tum(out / 'trajectory.tum', traj)
    # The log-odds behind the map, for `prior-slam discrepancy RUN_DIR`.
    from prior_slam.io.mapio import save_map_state

    save_map_state(out / 'map_state.npz', m.logodds, m.l0, m.counts, m.spec)
    metrics: dict[str, Any] = {
        'bag': str(bag), 'source': 'depth' if use_depth else 'scan',
        'scans': len(rows), 'updates': int(slam.stats['updates']),
        'particles': int(config.particles), 'map_mode': config.map_mode,
        'proposal': config.proposal, 'seed': int(config.seed),
        'resamples': int(slam.stats['resamples']), 'skipped': skipped,
        'skip_reasons': reasons,
        'blind_moves': int(slam.stats['blind_moves']),
        'sensor_pose': list(slam.sensor_pose), 'sensor_pose_source': sensor_source,
        'sensor_upside_down': mirrored, 'warnings': warnings, 'notes': scans_in.notes,
        'map_size_cells': [m.spec.width, m.spec.height], 'resolution': m.spec.resolution,
        'core_seconds': round(t_core, 3),
        'ms_per_update': round(1000.0 * t_core / max(1, slam.stats['updates']), 3),
    }
    if truth_rows:
        from prior_slam.core.trajectory_metrics import absolute_trajectory_error
        try:
            ate = absolute_trajectory_error(traj, np.asarray(sorted(truth_rows)), align=True)
            metrics['ate'] = ate.as_dict()
        except PriorSlamError as err:
            metrics['ate_error'] = str(err)
    snapshots.close()
    stale = snapshots.remove_stale()
    if stale:
        metrics['stale_snapshots_removed'] = len(stale)
    metrics['run_seconds'] = round(time.perf_counter() - t_start, 3)
    write_text_atomic(out / 'metrics.json', json.dumps(metrics, indent=2) + '\n')
    return SlamResult(out, metrics, traj)


class _Snapshots:
    """Writes map snapshots on a worker thread, so compressing and syncing them (most of a
    snapshot's cost, and both release the GIL) overlaps the filter instead of delaying it.

    The map block is copied on the caller's thread; :meth:`close` waits for every write and
    raises the first error, so a failed snapshot still fails the run.
    """

    def __init__(self, snap_dir: Path) -> None:
        from concurrent.futures import ThreadPoolExecutor

        self.snap_dir = snap_dir
        self._pool = ThreadPoolExecutor(max_workers=1, thread_name_prefix='snapshots')
        self._pending: list[Any] = []
        self._names: set[str] = set()

    def write(self, slam: FastSlam, stamp_ns: int) -> None:
        m = slam.map
        update = int(slam.stats['updates'])
        # crop to the cells that carry information (observed or with a prior): snapshots
        # stay small when long no-return beams have grown the grid far beyond the building
        known = (m.counts > 0) | (m.l0 != 0.0)
        rows, cols = np.flatnonzero(known.any(axis=1)), np.flatnonzero(known.any(axis=0))
        r0, r1 = (int(rows[0]), int(rows[-1]) + 1) if rows.size else (0, 1)
        c0, c1 = (int(cols[0]), int(cols[-1]) + 1) if cols.size else (0, 1)
        res = m.spec.resolution
        block = np.array(m.logodds[r0:r1, c0:c1], dtype=np.float32)
        fields = {'resolution': res, 'origin_x': m.spec.origin_x + c0 * res,
                  'origin_y': m.spec.origin_y + r0 * res, 'stamp_ns': np.int64(stamp_ns),
                  'update': np.int64(update)}
        self._pending = [f for f in self._pending if not f.done() or f.exception()]
        name = f'map_{update:05d}.npz'
        self._names.add(name)
        self._pending.append(self._pool.submit(_save_snapshot, self.snap_dir / name,
                                               block, fields))

    def close(self) -> None:
        """Wait for every write; re-raise the first that failed."""
        self._pool.shutdown(wait=True)
        for f in self._pending:
            f.result()

    def remove_stale(self) -> list[str]:
        """Delete the snapshots an earlier run left in the folder (``--force`` over a run):
        read with this run's, they would make its F2 over time another run's. Returns their
        names; files not named like a snapshot are left alone."""
        stale = sorted(p.name for p in self.snap_dir.glob('map_*.npz')
                       if p.name not in self._names and p.name[4:-4].isdigit())
        for name in stale:
            (self.snap_dir / name).unlink(missing_ok=True)
        return stale


def _save_snapshot(path: Path, logodds: np.ndarray, fields: dict[str, Any]) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    # float16 holds P(occupied) to 5e-4 (0.5 exactly): a quarter of float64's bytes to compress
    p = expit_block(logodds).astype(np.float16)
    with atomic_path(path) as tmp, open(tmp, 'wb') as handle:
        np.savez_compressed(handle, p_occ=p, **fields)


def expit_block(logodds: np.ndarray) -> np.ndarray:
    """P(occupied) of a block of log-odds (float32 arithmetic, enough for a snapshot)."""
    return 1.0 / (1.0 + np.exp(-logodds.astype(np.float32)))


def _write_png(path: Path, p_occ: np.ndarray, unknown: np.ndarray) -> None:
    img = shade_of(p_occ)
    img[unknown] = 205
    with atomic_path(path) as tmp:
        if not cv2.imwrite(str(tmp), np.ascontiguousarray(np.flipud(img))):
            msg = f'cannot write map picture {str(path)!r}'
            raise BagError(msg)
