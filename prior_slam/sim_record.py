"""Drive a simulated TurtleBot with a Kinect through a floor plan and record a rosbag2 bag.

Topics written (all stamped with the simulated time; the bag's receive time equals the stamp):

- /camera/depth/image_raw: sensor_msgs/Image 16UC1 (mm), frame camera_depth_optical_frame, at
  ``rate`` while driving, or ``readings_per_pose`` images at each stop (stop-and-read);
- /camera/depth/camera_info: sensor_msgs/CameraInfo, with every image;
- /odom: nav_msgs/Odometry from noisy wheel odometry, odom -> base_link, at ``odom_rate``;
- /ground_truth: nav_msgs/Odometry, the true pose, map -> base_link, at ``odom_rate``;
- /scan (optional): sensor_msgs/LaserScan of an ideal level laser at the camera, frame laser;
- /tf_static: tf2_msgs/TFMessage, base_link -> camera_depth_optical_frame (and -> laser), once.

Beside the bag: ``<bag>_truth.yaml`` + ``.pgm`` (nav2 trinary map of the building as built, in
the plan's map frame) and ``<bag>_truth.npy`` (the same grid as bool, bottom row first).
Everything random comes from one seed, split into independent streams per purpose, so the same
seed and options give the same messages.
"""
from __future__ import annotations

import math
import os
import shutil
import tempfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from prior_slam.conversions.family import ROSBAGS
from prior_slam.conversions.image import camera_info_msg, depth_image_msg
from prior_slam.conversions.pose import odometry_msg, transform_stamped_msg
from prior_slam.conversions.scan import scan_to_msg
from prior_slam.core.depth import Intrinsics
from prior_slam.core.motion import OdometryMotionModel
from prior_slam.core.prior import plan_grid_spec, rasterise_mask
from prior_slam.core.scan import Scan
from prior_slam.core.sim_sensors import (DepthRenderer, KinectModel, Mount, OdometrySimulator,
                                         kinect_measure)
from prior_slam.core.sim_trajectory import (Drive, DriveConfig, PlanningGrid, build_drive,
                                            building_outline, load_waypoints, order_tour,
                                            room_points)
from prior_slam.core.sim_world import Alteration, PlanFrame, build_world, random_clutter
from prior_slam.core.walls import extract_walls
from prior_slam.errors import ConfigError, TrajectoryError
from prior_slam.io.atomic import refuse_existing, refuse_existing_bag
from prior_slam.io.bag import BagWriter
from prior_slam.io.mapio import save_map
from prior_slam.io.plan import load_plan

DEPTH_TOPIC = '/camera/depth/image_raw'
INFO_TOPIC = '/camera/depth/camera_info'
ODOM_TOPIC = '/odom'
TRUTH_TOPIC = '/ground_truth'
SCAN_TOPIC = '/scan'
TF_STATIC_TOPIC = '/tf_static'
OPTICAL_FRAME = 'camera_depth_optical_frame'
LASER_FRAME = 'laser'
SCAN_MODES = ('none', 'ideal')
# Below this share of the building's free space reachable from the start, a tour warns that
# rooms are closed off (a blocked door): the rest of the building is never seen.
MIN_REACHABLE_SHARE = 0.75
# Odometry covariance advertised on /odom (x, y, z, roll, pitch, yaw): what a TurtleBot's
# driver reports; unobservable axes get a huge variance.
_ODOM_COV = np.diag([1e-3, 1e-3, 1e6, 1e6, 1e6, 3e-2])


@dataclass
class SimConfig:
    rate: float = 30.0                   # Hz, depth images
    readings_per_pose: int = 0           # 0: continuous images; 1 or 3: stop-and-read
    odom_rate: float = 20.0              # Hz, /odom and /ground_truth
    seed: int = 0
    wall_height: float = 2.5
    walls: str = 'as_is'                 # how the plan becomes walls: 'as_is' | 'extracted'
    mount: Mount = field(default_factory=Mount)
    kinect: KinectModel = field(default_factory=KinectModel)
    alphas: tuple[float, float, float, float] = (0.02, 0.002, 0.02, 0.002)
    clutter: int = 0
    alterations: list[Alteration] = field(default_factory=list)
    scan: str = 'none'
    duration: float | None = None        # s, cut the drive short
    waypoints: str | None = None         # YAML file; None: tour of the rooms
    start: tuple[float, float, float] | None = None
    truth_resolution: float = 0.05
    drive: DriveConfig = field(default_factory=DriveConfig)
    storage: str = 'sqlite3'
    start_time: float = 1_700_000_000.0  # s, stamp of the first message

    def validate(self) -> None:
        for name in ('rate', 'odom_rate', 'truth_resolution'):
            v = float(getattr(self, name))
            if not (math.isfinite(v) and v > 0):
                msg = f'simulation field {name!r} must be > 0, got {v!r}'
                raise ConfigError(msg)
        if self.readings_per_pose not in (0, 1, 2, 3, 4, 5):
            msg = f'readings per pose must be 0 (continuous) to 5, got {self.readings_per_pose!r}'
            raise ConfigError(msg)
        if self.scan not in SCAN_MODES:
            msg = f'scan mode must be one of {list(SCAN_MODES)}, got {self.scan!r}'
            raise ConfigError(msg)
        if self.walls not in ('as_is', 'extracted'):
            msg = f"walls must be 'as_is' or 'extracted', got {self.walls!r}"
            raise ConfigError(msg)
        if self.duration is not None and not (math.isfinite(self.duration)
                                              and self.duration > 0):
            msg = f'duration must be > 0 s, got {self.duration!r}'
            raise ConfigError(msg)
        if self.clutter < 0:
            msg = f'clutter must be >= 0 boxes, got {self.clutter!r}'
            raise ConfigError(msg)
        if not 0.0 <= self.start_time < 4e9:
            msg = f'start time must be in [0, 4e9) s, got {self.start_time!r}'
            raise ConfigError(msg)
        OdometryMotionModel(*self.alphas)


def truth_paths(bag: str | os.PathLike[str]) -> tuple[Path, Path, Path]:
    """(YAML, PGM, NPY) of the true grid saved beside ``bag``."""
    b = Path(bag)
    stem = b.parent / f'{b.name}_truth'
    return stem.with_suffix('.yaml'), stem.with_suffix('.pgm'), stem.with_suffix('.npy')


def optical_rotation(tilt: float) -> tuple[float, float, float, float]:
    """Quaternion (x, y, z, w) of camera_depth_optical_frame in base_link for a pitch ``tilt``.

    The optical frame has z forward, x right, y down (REP 103); a positive tilt pitches the
    camera down (a rotation by +tilt about base_link's y axis).
    """
    optical = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])
    c, s = math.cos(tilt), math.sin(tilt)
    pitch = np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])
    r = pitch @ optical
    w = math.sqrt(max(0.0, 1.0 + r[0, 0] + r[1, 1] + r[2, 2])) / 2.0
    if w > 1e-6:
        x = (r[2, 1] - r[1, 2]) / (4.0 * w)
        y = (r[0, 2] - r[2, 0]) / (4.0 * w)
        z = (r[1, 0] - r[0, 1]) / (4.0 * w)
    else:  # pragma: no cover (a half turn; not reachable with |tilt| <= 45 deg)
        x = math.sqrt(max(0.0, 1.0 + r[0, 0] - r[1, 1] - r[2, 2])) / 2.0
        y = (r[0, 1] + r[1, 0]) / (4.0 * x)
        z = (r[0, 2] + r[2, 0]) / (4.0 * x)
        w = (r[2, 1] - r[1, 2]) / (4.0 * x)
    return float(x), float(y), float(z), float(w)


@dataclass
class Scenario:
    """Everything decided before recording: the world, the drive, the true grid."""

    world: Any
    world_with_clutter: Any
    drive: Drive
    truth: np.ndarray
    truth_spec: Any
    frame: PlanFrame
    warnings: list[str] = field(default_factory=list)


def prepare(plan_path: str | os.PathLike[str], cfg: SimConfig) -> Scenario:
    """Load the plan, build the world, plan the drive, place clutter, rasterise the truth."""
    cfg.validate()
    plan = load_plan(plan_path)
    drawn = extract_walls(plan, cfg.walls)
    frame = PlanFrame(plan.resolution, plan.shape, plan.origin)
    world = build_world(drawn, frame, cfg.wall_height, cfg.alterations)
    seeds = np.random.SeedSequence(cfg.seed).spawn(4)
    clutter_rng = np.random.default_rng(seeds[2])
    grid = PlanningGrid.from_world(world.occupied, world.spec, cfg.drive)
    warnings: list[str] = []
    if cfg.waypoints is not None:
        goals = load_waypoints(cfg.waypoints)
        spin = False
        if cfg.start is not None:
            start = cfg.start
        else:
            first = goals.pop(0)
            yaw = first[2]
            if yaw is None:
                nxt = goals[0] if goals else (first[0] + 1.0, first[1], None)
                yaw = math.atan2(nxt[1] - first[1], nxt[0] - first[0])
            start = (first[0], first[1], yaw)
    else:
        spin = True
        grid, why = _tour_grid(grid, world, cfg)
        if why is not None:
            warnings.append(f'{why}: the tour may leave the building (it visits the clearest '
                            'free space of the whole drawing); give --waypoints to choose '
                            'where the robot drives')
        if cfg.start is not None:
            start = cfg.start
            r0 = grid.nearest_free(start[0], start[1], what='start')
        else:
            r0 = None
        points = room_points(grid, cfg.drive, reachable_from=r0)
        if cfg.start is None:
            start = (points[0][0], points[0][1], 0.0)
            points = points[1:]
        ordered = order_tour(grid, points, start[:2])
        goals = [(x, y, None) for x, y in ordered]
        share = grid.reachable_share(grid.nearest_free(start[0], start[1], what='start'),
                                     cfg.drive.min_room_clearance)
        if why is None and share < MIN_REACHABLE_SHARE:
            # a door blocked by an alteration, or one narrower than the robot, closes rooms
            # off: the tour visits only the part it starts in, and the rest is never seen
            cause = ('; an --alter change or a door narrower than the robot closes the rest '
                     'off' if cfg.alterations else '; a door narrower than the robot, or a '
                     'closed-off part of the drawing, keeps it out of reach')
            warnings.append(f'the tour reaches {share:.0%} of the building\'s free space from '
                            f'its start ({start[0]:.2f}, {start[1]:.2f}){cause}: the rest is '
                            'never seen; give --start in the part to map, or --waypoints')
    grid.nearest_free(start[0], start[1], what='start')
    r, c = world.spec.world_to_cell(start[0], start[1])
    if world.spec.contains(np.array(r), np.array(c)) and world.occupied[int(r), int(c)]:
        # the robot cannot stand in a wall (a waypoint there is reached at the nearest free
        # point, a start cannot be moved without the tour starting somewhere else)
        msg = f'start ({start[0]:.2f}, {start[1]:.2f}) is inside a wall of the plan'
        raise TrajectoryError(msg)
    rates = cfg.rate
    drive = build_drive(grid, goals, start, cfg.drive, cfg.readings_per_pose, rates, spin)
    with_clutter = world
    if cfg.clutter:
        route = _route_mask(drive, world.spec, cfg.drive.robot_radius)
        boxes = random_clutter(world, cfg.clutter, clutter_rng, keep_clear=route,
                               route_clearance=cfg.drive.robot_radius + 0.05)
        with_clutter = world.with_clutter(boxes)
    built = _built_mask(drawn, frame, cfg.alterations)
    spec = plan_grid_spec(plan, cfg.truth_resolution)
    truth = rasterise_mask(built, plan, spec, 0.0)
    return Scenario(world, with_clutter, drive, truth, spec, frame, warnings)


def _tour_grid(grid: PlanningGrid, world: Any, cfg: SimConfig
               ) -> tuple[PlanningGrid, str | None]:
    """The planning grid of a tour: the free space inside the building's outline, so the
    visit points and the paths between them stay in the building (not on the paper around a
    drawing, nor in the empty corners of a rotated one). The whole grid, and why, when the
    outline is not found or leaks, when a given start is outside it, or when it holds no room
    for a tour."""
    inside, why = building_outline(world.walls, world.spec, cfg.drive)
    if inside is None:
        return grid, why
    within = grid.within(inside)
    if cfg.start is not None:
        x, y = cfg.start[0], cfg.start[1]
        try:
            within.nearest_free(x, y, what='start')
        except TrajectoryError:
            return grid, f'the start ({x:.2f}, {y:.2f}) is outside the building outline'
    try:
        room_points(within, cfg.drive)
    except TrajectoryError:
        return grid, (f'the building outline holds no room with '
                      f'{cfg.drive.min_room_clearance} m of clearance')
    return within, None


def _built_mask(drawn: np.ndarray, frame: PlanFrame, alterations: list[Alteration]
                ) -> np.ndarray:
    from prior_slam.core.sim_world import apply_alterations

    return apply_alterations(drawn, frame, alterations)


def _route_mask(drive: Drive, spec: Any, radius: float) -> np.ndarray:
    """Cells the robot's body sweeps along the drive."""
    import cv2

    ts = np.arange(0.0, drive.duration + 0.05, 0.05)
    pts = np.array([drive.state(float(t))[:2] for t in ts])
    cols = (pts[:, 0] - spec.origin_x) / spec.resolution
    rows = (pts[:, 1] - spec.origin_y) / spec.resolution
    img = np.zeros(spec.shape, dtype=np.uint8)
    poly = np.stack([cols, rows], axis=1).round().astype(np.int32).reshape(-1, 1, 2)
    thick = max(1, int(round(2 * radius / spec.resolution)))
    cv2.polylines(img, [poly], False, 1, thickness=thick)
    return img.astype(bool)


def image_times(drive: Drive, cfg: SimConfig, end: float) -> list[float]:
    """Times (s from the start) of the depth images."""
    if cfg.readings_per_pose:
        out = []
        for t0, _dur, n in drive.stops():
            out.extend(t0 + cfg.drive.settle + i / cfg.rate for i in range(n))
        return [t for t in out if t <= end]
    n = int(math.floor(end * cfg.rate + 1e-9)) + 1
    return [i / cfg.rate for i in range(n)]


def simulate(plan_path: str | os.PathLike[str], bag_path: str | os.PathLike[str],
             cfg: SimConfig, force: bool = False, progress: Any = None,
             warn: Any = None) -> dict[str, Any]:
    """Record the bag and its true grid; returns a summary (counts, duration, files).
    ``warn`` (a callable taking a message) hears what the user should know about the drive."""
    bag = Path(bag_path)
    outputs = [bag, *truth_paths(bag)]
    for p in outputs:
        refuse_existing(p, force, what='output')
    refuse_existing_bag(bag, force, what='output')
    scn = prepare(plan_path, cfg)
    if warn is not None:
        for message in scn.warnings:
            warn(message)
    end = scn.drive.duration if cfg.duration is None else min(cfg.duration, scn.drive.duration)
    seeds = np.random.SeedSequence(cfg.seed).spawn(4)
    depth_rng = np.random.default_rng(seeds[0])
    odom_rng = np.random.default_rng(seeds[1])
    renderer = DepthRenderer(scn.world_with_clutter, cfg.kinect, cfg.mount)
    k = cfg.kinect
    intr = Intrinsics(fx=k.fx, fy=k.fy, cx=k.cx, cy=k.cy, width=k.width, height=k.height)
    t0_ns = int(round(cfg.start_time * 1e9))

    def ns(t: float) -> int:
        return t0_ns + int(round(t * 1e9))

    odom_times = [i / cfg.odom_rate for i in range(int(math.floor(end * cfg.odom_rate)) + 1)]
    img_times = image_times(scn.drive, cfg, end)
    events = sorted([(ns(t), 0, t) for t in odom_times] + [(ns(t), 1, t) for t in img_times])
    start_pose = scn.drive.state(0.0)[:3]
    odo = OdometrySimulator(OdometryMotionModel(*cfg.alphas), start_pose, odom_rng)
    last_odom = (odo.pose.copy(), 0.0)
    fov_lo, fov_hi = k.horizontal_fov
    n_beams = k.width
    scan_angles = np.linspace(fov_lo, fov_hi, n_beams)
    counts = {DEPTH_TOPIC: 0, INFO_TOPIC: 0, ODOM_TOPIC: 0, TRUTH_TOPIC: 0, TF_STATIC_TOPIC: 0}
    if cfg.scan != 'none':
        counts[SCAN_TOPIC] = 0

    bag.parent.mkdir(parents=True, exist_ok=True)
    tmp_parent = Path(tempfile.mkdtemp(prefix=f'.{bag.name}.', dir=bag.parent))
    try:
        tmp_bag = tmp_parent / bag.name
        with BagWriter(tmp_bag, storage=cfg.storage, compress=True) as writer:
            writer.add_topic(TF_STATIC_TOPIC, 'tf2_msgs/msg/TFMessage')
            writer.add_topic(ODOM_TOPIC, 'nav_msgs/msg/Odometry')
            writer.add_topic(TRUTH_TOPIC, 'nav_msgs/msg/Odometry')
            writer.add_topic(INFO_TOPIC, 'sensor_msgs/msg/CameraInfo')
            writer.add_topic(DEPTH_TOPIC, 'sensor_msgs/msg/Image')
            if cfg.scan != 'none':
                writer.add_topic(SCAN_TOPIC, 'sensor_msgs/msg/LaserScan')
            m = cfg.mount
            tfs = [transform_stamped_msg((m.x, m.y, m.height), optical_rotation(m.tilt),
                                         'base_link', OPTICAL_FRAME, t0_ns, ROSBAGS)]
            if cfg.scan != 'none':
                tfs.append(transform_stamped_msg((m.x, m.y, m.height), (0.0, 0.0, 0.0, 1.0),
                                                 'base_link', LASER_FRAME, t0_ns, ROSBAGS))
            writer.write(TF_STATIC_TOPIC, t0_ns,
                         ROSBAGS.new('tf2_msgs/msg/TFMessage', transforms=tfs))
            counts[TF_STATIC_TOPIC] += 1
            for stamp, kind, t in events:
                x, y, yaw, v, w = scn.drive.state(t)
                if kind == 0:
                    pose = odo.step((x, y, yaw)) if t > 0 else odo.pose.copy()
                    prev_pose, prev_t = last_odom
                    dt = t - prev_t
                    if dt > 0:
                        d = pose - prev_pose
                        c, s = math.cos(prev_pose[2]), math.sin(prev_pose[2])
                        fwd = (c * d[0] + s * d[1]) / dt
                        turn = math.atan2(math.sin(d[2]), math.cos(d[2])) / dt
                    else:
                        fwd, turn = 0.0, 0.0
                    last_odom = (pose.copy(), t)
                    writer.write(ODOM_TOPIC, stamp, odometry_msg(
                        tuple(pose), (fwd, turn), 'odom', 'base_link', stamp, ROSBAGS,
                        _ODOM_COV, _ODOM_COV))
                    writer.write(TRUTH_TOPIC, stamp, odometry_msg(
                        (x, y, yaw), (v, w), 'map', 'base_link', stamp, ROSBAGS))
                    counts[ODOM_TOPIC] += 1
                    counts[TRUTH_TOPIC] += 1
                    continue
                depth = renderer.render((x, y, yaw))
                mm = kinect_measure(depth, k, depth_rng)
                writer.write(INFO_TOPIC, stamp, camera_info_msg(intr, stamp, OPTICAL_FRAME,
                                                                ROSBAGS))
                writer.write(DEPTH_TOPIC, stamp, depth_image_msg(mm, '16UC1', stamp,
                                                                 OPTICAL_FRAME, ROSBAGS))
                counts[INFO_TOPIC] += 1
                counts[DEPTH_TOPIC] += 1
                if cfg.scan != 'none':
                    ranges = renderer.ideal_scan_ranges((x, y, yaw), scan_angles, k.max_depth)
                    ranges[ranges < k.min_depth] = -np.inf
                    scan = Scan(ranges=ranges.astype(np.float32), angle_min=float(fov_lo),
                                angle_increment=float((fov_hi - fov_lo) / (n_beams - 1)),
                                range_min=k.min_depth, range_max=k.max_depth, stamp_ns=stamp,
                                frame_id=LASER_FRAME)
                    writer.write(SCAN_TOPIC, stamp, scan_to_msg(scan, ROSBAGS,
                                                                scan_time=1.0 / cfg.rate))
                    counts[SCAN_TOPIC] += 1
                if progress is not None:
                    progress(counts[DEPTH_TOPIC], len(img_times))
        ty, tp, tn = truth_paths(tmp_bag)
        save_map(ty, scn.truth.astype(np.float64), scn.truth_spec, mode='trinary')
        np.save(tn, scn.truth)
        if force:
            for p in outputs:
                if p.is_dir():
                    shutil.rmtree(p)
                elif p.exists():
                    p.unlink()
        os.replace(tmp_bag, bag)
        for src, dst in zip((ty, tp, tn), truth_paths(bag)):
            os.replace(src, dst)
    finally:
        shutil.rmtree(tmp_parent, ignore_errors=True)
    return {'bag': str(bag), 'duration_s': end, 'counts': counts,
            'truth': [str(p) for p in truth_paths(bag)],
            'clutter': len(scn.world_with_clutter.clutter),
            'stops': len(scn.drive.stops()),
            'start': [round(float(v), 4) for v in scn.drive.state(0.0)[:3]]}
