"""What the experiments read: a recorded run (scans, odometry, true poses) and the buildings.

A run is read from a rosbag2 bag as the offline tools read it: ``/scan`` when the bag has it,
otherwise the Kinect depth stream through the depth-to-scan core (METHOD section 5); odometry
from ``/odom`` and the true pose from ``/ground_truth`` (a simulator's bag), both interpolated
to each scan's stamp; the sensor's mounting from ``/tf_static`` (base frame -> scan frame).
"""
from __future__ import annotations

import json
import math
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from prior_slam.conversions.pose import pose2d_from_pose
from prior_slam.conversions.scan import scan_from_msg
from prior_slam.conversions.time import stamp_to_ns
from prior_slam.core.scan import Scan
from prior_slam.errors import BagError, ConfigError
from prior_slam.io.atomic import write_text_atomic
from prior_slam.io.bag import BagReader

DEPTH_TOPIC = '/camera/depth/image_raw'
INFO_TOPIC = '/camera/depth/camera_info'


@dataclass
class Run:
    """Scans with the odometry and true pose of the robot base at each scan's stamp."""

    scans: list[Scan]
    odom: np.ndarray                 # (n, 3) x, y, yaw in the odom frame
    truth: np.ndarray | None         # (n, 3) in the map frame, or None without /ground_truth
    stamps: np.ndarray               # (n,) ns
    sensor_pose: tuple[float, float, float] = (0.0, 0.0, 0.0)
    meta: dict[str, Any] = field(default_factory=dict)

    def sensor_poses(self) -> list[tuple[float, float, float]]:
        """The sensor's true pose in the map frame at each scan (known-pose mapping)."""
        if self.truth is None:
            raise BagError('the run has no /ground_truth: known-pose mapping needs it')
        sx, sy, syaw = self.sensor_pose
        out = []
        for x, y, yaw in self.truth:
            c, s = math.cos(yaw), math.sin(yaw)
            out.append((x + c * sx - s * sy, y + s * sx + c * sy, yaw + syaw))
        return out


def _interp_poses(t: np.ndarray, poses: np.ndarray, at: np.ndarray) -> np.ndarray:
    yaw = np.unwrap(poses[:, 2])
    return np.column_stack([np.interp(at, t, poses[:, 0]), np.interp(at, t, poses[:, 1]),
                            np.interp(at, t, yaw)])


def _axis_yaw(q: Any, optical: bool) -> float:
    """Heading in the parent's plane of the frame's forward axis: x, or z for an optical frame
    (REP 103: z forward, x right, y down), whose scan looks along z."""
    w, x, y, z = float(q.w), float(q.x), float(q.y), float(q.z)
    if optical:   # R @ (0, 0, 1)
        fx, fy = 2.0 * (x * z + w * y), 2.0 * (y * z - w * x)
    else:         # R @ (1, 0, 0)
        fx, fy = 1.0 - 2.0 * (y * y + z * z), 2.0 * (x * y + w * z)
    return math.atan2(fy, fx)


def _static_transforms(reader: BagReader) -> dict[tuple[str, str], tuple[float, float, float]]:
    out: dict[tuple[str, str], tuple[float, float, float]] = {}
    if '/tf_static' not in reader.topics:
        return out
    for _topic, _t, msg in reader.messages(['/tf_static']):
        for tf in msg.transforms:
            tr = tf.transform.translation
            optical = str(tf.child_frame_id).endswith('_optical_frame')
            out[(tf.header.frame_id, tf.child_frame_id)] = (
                float(tr.x), float(tr.y), _axis_yaw(tf.transform.rotation, optical))
    return out


def _mount(transforms: dict[tuple[str, str], tuple[float, float, float]], frame: str
           ) -> tuple[float, float, float]:
    """Planar pose of ``frame`` in the base frame, chaining static transforms up to the root."""
    x, y, yaw = 0.0, 0.0, 0.0
    child = frame
    parents = {c: (p, v) for (p, c), v in transforms.items()}
    for _ in range(16):
        if child not in parents:
            break
        parent, (px, py, pyaw) = parents[child]
        c, s = math.cos(pyaw), math.sin(pyaw)
        x, y, yaw = px + c * x - s * y, py + s * x + c * y, pyaw + yaw
        child = parent
    return x, y, yaw


def read_run(bag: str | os.PathLike[str], scan_topic: str = '/scan',
             odom_topic: str = '/odom', truth_topic: str = '/ground_truth',
             depth_config: Any = None, every: int = 1) -> Run:
    """Read a bag as a run (see the module docstring); ``every`` keeps every n-th scan."""
    with BagReader(bag) as reader:
        topics = reader.topics
        scans: list[Scan] = []
        if scan_topic in topics:
            for _t, _ts, msg in reader.messages([scan_topic]):
                scans.append(scan_from_msg(msg))
        elif DEPTH_TOPIC in topics and INFO_TOPIC in topics:
            from prior_slam.conversions.image import (depth_raw_from_image_msg,
                                                      intrinsics_from_camera_info)
            from prior_slam.core.depth import DepthScanConfig, DepthToScan

            cfg = depth_config if depth_config is not None else DepthScanConfig()
            converter = None
            for topic, _ts, msg in reader.messages([INFO_TOPIC, DEPTH_TOPIC]):
                if topic == INFO_TOPIC:
                    if converter is None:
                        converter = DepthToScan(cfg, intrinsics_from_camera_info(msg))
                    continue
                if converter is None:
                    continue
                scans.append(converter.convert(depth_raw_from_image_msg(msg),
                                               stamp_to_ns(msg.header.stamp),
                                               str(msg.header.frame_id)))
        else:
            msg = (f'bag {str(bag)!r} has neither {scan_topic!r} nor the depth topics '
                   f'{DEPTH_TOPIC!r} + {INFO_TOPIC!r}')
            raise BagError(msg)
        if not scans:
            msg = f'bag {str(bag)!r} holds no scans'
            raise BagError(msg)
        scans = scans[::max(1, int(every))]

        def poses_of(topic: str) -> tuple[np.ndarray, np.ndarray] | None:
            if topic not in topics:
                return None
            t, p = [], []
            for _tp, _ts, msg in reader.messages([topic]):
                t.append(stamp_to_ns(msg.header.stamp))
                p.append(pose2d_from_pose(msg.pose.pose))
            if not t:
                return None
            return np.asarray(t, dtype=np.float64), np.asarray(p, dtype=np.float64)

        odom = poses_of(odom_topic)
        truth = poses_of(truth_topic)
        frames = _static_transforms(reader)
    stamps = np.array([s.stamp_ns for s in scans], dtype=np.int64)
    at = stamps.astype(np.float64)
    if odom is None:
        msg = f'bag {str(bag)!r} has no odometry on {odom_topic!r}'
        raise BagError(msg)
    sensor_frame = scans[0].frame_id
    return Run(scans=scans, odom=_interp_poses(*odom, at),
               truth=None if truth is None else _interp_poses(*truth, at), stamps=stamps,
               sensor_pose=_mount(frames, sensor_frame),
               meta={'bag': str(bag), 'sensor_frame': sensor_frame})


# --------------------------------------------------------------------------------- buildings

@dataclass(frozen=True)
class Building:
    """A floor plan the experiments drive through: a plan YAML (made on demand for datasets)."""

    name: str
    plan: str                        # plan YAML path (absolute, or made by :func:`plan_yaml`)
    source: str = ''                 # 'mlstruct:<floor id>' to write the YAML from fp.json


def mlstruct_plan_yaml(datasets: Path, floor_id: str, out_dir: Path) -> Path:
    """A plan YAML for an MLSTRUCT-FP floor: resolution 1/scale, origin [0, -height/scale, 0].

    The drawing stays in the datasets folder; the YAML points at it.
    """
    import cv2

    root = datasets / 'floorplans_mlstruct_fp'
    doc = json.loads((root / 'fp.json').read_text(encoding='utf-8'))
    floor = doc['floor'].get(str(floor_id))
    if floor is None:
        msg = f'MLSTRUCT-FP floor {floor_id!r} is not in fp.json (have {sorted(doc["floor"])})'
        raise ConfigError(msg)
    image = root / f"{floor['image']}.png"
    if not image.is_file():
        image = next(root.glob(f"{floor['image']}*"), image)
    img = cv2.imread(str(image), cv2.IMREAD_UNCHANGED)
    if img is None:
        msg = f'MLSTRUCT-FP floor {floor_id!r}: cannot read {str(image)!r}'
        raise ConfigError(msg)
    scale = float(floor['scale'])
    height = img.shape[0]
    out = out_dir / f'mlstruct_{floor_id}.yaml'
    write_text_atomic(out, f'image: {image}\nresolution: {1.0 / scale!r}\n'
                           f'origin: [0.0, {-height / scale!r}, 0.0]\n')
    return out
