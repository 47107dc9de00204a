"""fastslam_node: occupancy-grid FastSLAM over DDS, starting from the floor-plan prior.

Subscribes ``scan`` (best effort, keep last 50), ``odom`` (nav_msgs/Odometry), ``prior_map``
(transient_local) and ``initialpose`` (RViz's 2D Pose Estimate). Publishes ``map`` (trinary,
transient_local), ``map_probability`` (graded), ``pose``, ``particles``, ``trajectory``,
``map_to_odom`` (and /tf when tf2_ros is importable), and with a prior that draws something
``prior_discrepancy`` + ``prior_discrepancy_regions``. Service ``save_map`` (std_srvs/Trigger); the same files are
written on shutdown; ``resume_from`` maps on from such a saved run (prior_slam.io.resume).
The filter is prior_slam.core.fastslam; this module only wires it.
"""
from __future__ import annotations

import dataclasses
import math
import os
import sys
import time
from collections import deque
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from prior_slam.conversions.pose import is_base_frame
from prior_slam.core.discrepancy import (KIND_COLOURS, DiscrepancyConfig, RegionIds,
                                         analyse_map)
from prior_slam.core.grid import GridSpec, occupancy_values, trinary_values
from prior_slam.core.rowlog import RowLog
from prior_slam.errors import ConfigError, OdomGapError, PoseError, PriorSlamError
from prior_slam.io.resume import earlier_timeline_name
from prior_slam.offline import ODOM_MAX_GAP_S
from prior_slam.nodes.common import (FaultLog, add_choice_validator, declare, declared_names,
                                     run_node, take_message, widen_live_sets)

try:  # a real ROS 2 install; absent from the PyPI rclpy
    import tf2_ros  # type: ignore[import-not-found]
except ImportError:  # pragma: no cover - depends on the install
    tf2_ros = None

NAME = 'fastslam_node'
MAX_PENDING = 1000   # scans that may wait for odometry (over 15 s of a 60 Hz sensor)

# The trajectory topic is for drawing: at most this many poses, spread along the path. Each
# one is a Python message, so the whole path of an hour at 30 scans/s (108 000 poses) took 16 s
# to build every map_update_interval, and the node fell behind its scans; trajectory.tum keeps
# every pose.
PATH_MAX_POSES = 1000
CLOCK_WAIT_S = 5.0         # s of wall time without /clock, under use_sim_time, before a warning
SCAN_QUEUE = 50            # scans DDS keeps for the node while it is busy
# odometry DDS keeps for the node while it is busy: a 100 Hz base (a bag replayed 4x faster
# sends 400 a second) overflowed 50 in a one-second update, and the scans in the hole were
# dropped as an odometry gap. Before a scan is looked up, the odometry waiting up to its stamp
# is taken (rclpy's executor takes one message per wait: with scans queued behind a slow
# filter, one per scan, and 1000 overflowed after 10 s of lag at 100 Hz); the queue holds only
# the odometry ahead of the scans taken, SCAN_QUEUE scans' worth at most. That is
# ODOM_PER_SCAN x SCAN_QUEUE messages: 1000 held 5 s of a 200 Hz base, exactly the lag of 50
# queued 10 Hz scans, and lost the oldest (gaps of 1-3 s); here 200 Hz odometry against a 5 Hz
# scanner (an LDS-01), with a factor of two to spare.
ODOM_PER_SCAN = 80
ODOM_QUEUE = ODOM_PER_SCAN * SCAN_QUEUE

# Descriptions of the filter's parameters (FastSlamConfig fields); their ranges and choices are
# FastSlamConfig's own. Fields not listed are declared too, described by name.
CORE_DESCRIPTIONS: dict[str, str] = {
    'particles': 'number of particles',
    'map_mode': 'shared (thesis Algorithm 6.1) | per_particle (Rao-Blackwellised)',
    'proposal': 'scanmatch (GMapping improved proposal) | motion (thesis)',
    'measurement_model': 'likelihood_field | beam',
    'beams': 'beams used to weight particles',
    'scanmatch_beams': 'beams used to scan-match (0 = every usable beam)',
    'resolution': 'map cell size, m (a prior fixes its own)',
    'alpha1': 'odometry noise: rotation from rotation',
    'alpha2': 'odometry noise: rotation from translation',
    'alpha3': 'odometry noise: translation from translation',
    'alpha4': 'odometry noise: translation from rotation',
    'minimum_travel_distance': 'm travelled before the next filter update',
    'minimum_travel_heading': 'rad turned before the next filter update',
    'sensor_model': ('inverse sensor model: accurate 0.9/0.1 | weak 0.8/0.2 | thesis_exact | '
                     'thesis_exact_weak'),
    'update_rule': 'bayes (default) | literal (thesis Eq. 4.11 as printed)',
    'max_laser_range': ('usable range, m (0 = automatic: no-return beams clear free space to '
                        'the 99th percentile of the hit ranges seen so far)'),
    'resample_threshold': 'resample when N_eff / N falls below this',
    'observation_gain': ('a scan\'s log-likelihood is divided by this before it enters the '
                         'weights (beams are not independent; GMapping\'s ogain)'),
    'unknown_likelihood': ('likelihood floor of a weighting beam ending in a never-observed '
                           'cell (0 = off; try 0.55 for a depth camera mapping without a '
                           'prior)'),
    'seed': 'random seed of the filter',
}

DISCREPANCY_PARAMS = {
    'min_observations': (1, 1000, 'readings a cell needs before it is judged'),
    'evidence_threshold': (0.01, 100.0, 'log-odds the observations must add against the plan'),
    'tolerance': (0.0, 5.0, 'm: a wall this close to its drawn place is not a change'),
    'merge_distance': (0.0, 5.0, 'm: changed cells this close form one region'),
    'min_region_area': (0.0, 1000.0, 'm^2: smaller regions are dropped'),
}


# -- odometry buffer (no ROS) ----------------------------------------------------------------

def _interp_pose(p0: Sequence[float], p1: Sequence[float], f: float) -> tuple[float, float, float]:
    dyaw = math.atan2(math.sin(p1[2] - p0[2]), math.cos(p1[2] - p0[2]))
    yaw = p0[2] + f * dyaw
    return (p0[0] + f * (p1[0] - p0[0]), p0[1] + f * (p1[1] - p0[1]),
            math.atan2(math.sin(yaw), math.cos(yaw)))


class OdomBuffer:
    """Time-ordered odometry poses, interpolated to scan stamps.

    A message older than the newest one is refused (PoseError, time going backwards), unless
    time jumped back by more than the buffer's span (a replayed bag restarted): then the buffer
    starts again. A jump of more than ``max_jump`` metres (or ``max_jump_yaw`` rad) between
    consecutive messages, beyond what a robot at ``max_speed`` (m/s) and ``max_turn_rate``
    (rad/s) covers in the time between them (a base driver that paused for seconds while the
    robot moved is not a jump), is reported and absorbed: the buffer keeps an offset so the
    poses it hands out move continuously (a reset odometry does not teleport the robot);
    ``raw`` poses (for map -> odom) are unaffected.

    A buffer that ``holds`` (the next timeline's odometry, kept aside until the scans reach
    it) keeps its oldest messages beyond the span, up to ODOM_QUEUE of them.
    """

    def __init__(self, span_s: float = 5.0, max_jump: float = 1.0,
                 max_jump_yaw: float = 1.5, max_speed: float = 2.0,
                 max_turn_rate: float = 4.0, max_gap_s: float = ODOM_MAX_GAP_S) -> None:
        self.span_ns = int(span_s * 1e9)
        # Two messages further apart than this are not interpolated between: the robot may have
        # turned a corner in the gap, and a straight line would spread the turn over it.
        self.max_gap_ns = int(max_gap_s * 1e9)
        self.gap_ns = 0                  # the gap the last message closed (0: none)
        self.max_jump = max_jump
        self.max_jump_yaw = max_jump_yaw
        self.max_speed = max_speed
        self.max_turn_rate = max_turn_rate
        self._t: deque[int] = deque()
        self._raw: deque[tuple[float, float, float]] = deque()
        self._offset = (0.0, 0.0, 0.0)   # corrected = offset (+) raw
        self.restarts = 0
        self.holds = False
        self.arrival_ns = 0              # when its newest message arrived (wall ns)

    def next_timeline(self) -> 'OdomBuffer':
        """An empty buffer like this one, holding, for the odometry of a timeline that
        restarted (it keeps this one's offset, so the corrected poses stay continuous)."""
        new = OdomBuffer(max_jump=self.max_jump, max_jump_yaw=self.max_jump_yaw,
                         max_speed=self.max_speed, max_turn_rate=self.max_turn_rate)
        new.span_ns, new.max_gap_ns = self.span_ns, self.max_gap_ns
        new._offset = self._offset
        new.restarts = self.restarts + 1
        new.holds = True
        return new

    def distance_ns(self, stamp_ns: int) -> float:
        """How far ``stamp_ns`` lies from the newest message (inf when empty)."""
        return abs(stamp_ns - self._t[-1]) if self._t else math.inf

    def restarted_by(self, stamp_ns: int) -> bool:
        """True when a message stamped ``stamp_ns`` starts the buffer again: time jumped back
        by more than its span."""
        return bool(self._t) and self._t[-1] - stamp_ns > self.span_ns

    def __len__(self) -> int:
        return len(self._t)

    @property
    def newest_ns(self) -> int | None:
        return self._t[-1] if self._t else None

    @property
    def oldest_ns(self) -> int | None:
        return self._t[0] if self._t else None

    def add(self, stamp_ns: int, raw: tuple[float, float, float]) -> None:
        from prior_slam.conversions.slam_msgs import compose, inverse

        self.gap_ns = 0
        if self._t:
            last_t, last = self._t[-1], self._raw[-1]
            if stamp_ns < last_t:
                if last_t - stamp_ns <= self.span_ns:
                    msg = (f'odometry stamp {stamp_ns * 1e-9:.3f} s is older than the previous '
                           f'{last_t * 1e-9:.3f} s (time going backwards)')
                    raise PoseError(msg)
                self.clear()
                self.restarts += 1
            elif stamp_ns == last_t:
                return
            else:
                step = math.hypot(raw[0] - last[0], raw[1] - last[1])
                turn = abs(math.atan2(math.sin(raw[2] - last[2]), math.cos(raw[2] - last[2])))
                dt = (stamp_ns - last_t) * 1e-9
                self.gap_ns = stamp_ns - last_t if stamp_ns - last_t > self.max_gap_ns else 0
                if (step > self.max_jump + self.max_speed * dt
                        or turn > self.max_jump_yaw + self.max_turn_rate * dt):
                    # Absorb the jump: the corrected pose stays where it was.
                    corrected_last = compose(self._offset, last)
                    self._offset = compose(corrected_last, inverse(raw))
                    self._t.clear()
                    self._raw.clear()
                    self._t.append(stamp_ns)
                    self._raw.append(raw)
                    msg = (f'odometry jumped {step:.2f} m / {math.degrees(turn):.0f} deg in '
                           f'{dt:.2f} s between two messages (more than odom_max_jump '
                           f'{self.max_jump} m + odom_max_speed {self.max_speed} m/s x the time); '
                           f'the jump is ignored')
                    raise PoseError(msg)
        self._t.append(stamp_ns)
        self._raw.append(raw)
        while len(self._t) > 2 and (len(self._t) > ODOM_QUEUE if self.holds
                                    else self._t[-1] - self._t[1] > self.span_ns):
            self._t.popleft()
            self._raw.popleft()

    def clear(self) -> None:
        self._t.clear()
        self._raw.clear()

    def nearest(self, stamp_ns: int) -> tuple[tuple[float, float, float],
                                               tuple[float, float, float]] | None:
        """(raw, corrected) odometry of the message nearest ``stamp_ns`` in time; None when
        the buffer is empty."""
        from prior_slam.conversions.slam_msgs import compose

        if not self._t:
            return None
        i = min(range(len(self._t)), key=lambda k: abs(self._t[k] - stamp_ns))
        return self._raw[i], compose(self._offset, self._raw[i])

    def lookup(self, stamp_ns: int) -> tuple[tuple[float, float, float],
                                              tuple[float, float, float]] | None:
        """(raw, corrected) odometry at ``stamp_ns``; None if newer than the newest message.

        Raises PoseError when ``stamp_ns`` is older than the buffer.
        """
        from prior_slam.conversions.slam_msgs import compose

        if not self._t:
            return None
        if stamp_ns > self._t[-1]:
            return None
        if stamp_ns < self._t[0]:
            msg = (f'scan stamp {stamp_ns * 1e-9:.3f} s is older than the odometry buffer '
                   f'({self._t[0] * 1e-9:.3f} .. {self._t[-1] * 1e-9:.3f} s)')
            raise PoseError(msg)
        times = self._t
        i = int(np.searchsorted(np.fromiter(times, dtype=np.int64, count=len(times)), stamp_ns))
        if times[i] == stamp_ns:
            raw = self._raw[i]
        else:
            t0, t1 = times[i - 1], times[i]
            if t1 - t0 > self.max_gap_ns:
                msg = (f'scan stamp {stamp_ns * 1e-9:.3f} s falls in a {(t1 - t0) * 1e-9:.1f} s '
                       f'gap in the odometry (odom_max_gap {self.max_gap_ns * 1e-9:g} s): the '
                       f'robot may have turned in it')
                raise OdomGapError(msg)
            raw = _interp_pose(self._raw[i - 1], self._raw[i], (stamp_ns - t0) / (t1 - t0))
        return raw, compose(self._offset, raw)


# -- the node --------------------------------------------------------------------------------

def _make_node_class() -> type:
    from rclpy.node import Node

    class FastSlamNode(Node):
        def __init__(self, **kwargs: Any) -> None:
            super().__init__(NAME, **kwargs)
            self._declare_parameters()
            self._build_static()
            # topics of the map publishers a subscription matched since the last map period
            self.matched_topics: set[str] = set()
            self.matched_events = True     # False: the rmw has none, subscribers are counted
            self.map_topics: dict[str, Any] = {}   # their publishers, by topic as created
            self._create_interfaces()

        # ---- parameters ----------------------------------------------------------------
        def _declare_parameters(self) -> None:
            from prior_slam.core.fastslam import FastSlamConfig

            d = declare
            p: dict[str, Any] = {}
            p['map_frame'] = d(self, 'map_frame', 'map', 'frame of the map and the estimate',
                               read_only=True)
            p['odom_frame'] = d(self, 'odom_frame', 'odom', 'frame of the odometry',
                                read_only=True)
            p['base_frame'] = d(self, 'base_frame', 'base_link', 'the robot frame odometry '
                                'tracks', read_only=True)
            p['map_update_interval'] = d(
                self, 'map_update_interval', 2.0, 's between map publications', 0.05, 3600.0)
            p['transform_publish_period'] = d(
                self, 'transform_publish_period', 0.05,
                's between map -> odom publications (0 = only after each scan)', 0.0, 10.0)
            p['odom_buffer_duration'] = d(
                self, 'odom_buffer_duration', 5.0, 's of odometry kept to interpolate scans',
                0.1, 600.0, read_only=True)
            p['transform_timeout'] = d(
                self, 'transform_timeout', 0.5, 's a scan may be ahead of the newest odometry '
                'before it is dropped (it waits for odometry meanwhile)', 0.0, 60.0)
            p['odom_max_jump'] = d(
                self, 'odom_max_jump', 1.0, 'm between consecutive odometry messages read as '
                'a jump (reported and ignored), beyond what odom_max_speed covers in the time '
                'between them', 0.01, 1000.0, read_only=True)
            p['odom_max_gap'] = d(
                self, 'odom_max_gap', ODOM_MAX_GAP_S, 's between two odometry messages beyond '
                'which the scans between them are dropped, not given an interpolated pose', 0.01,
                600.0,
                read_only=True)
            p['odom_max_speed'] = d(
                self, 'odom_max_speed', 2.0, 'm/s the robot may have driven between two '
                'odometry messages (a paused driver is not a jump)', 0.0, 1000.0,
                read_only=True)
            p['sensor_pose'] = d(
                self, 'sensor_pose', [0.0, 0.0, 0.0], '[x, y, yaw] of the scan frame in '
                'base_frame (used when tf2 is unavailable)', read_only=True)
            p['sensor_upside_down'] = d(
                self, 'sensor_upside_down', False, 'the scanner is mounted upside down (z axis '
                'down, or a depth camera\'s optical y axis up: its scans turn clockwise); with '
                'tf2 the transform says so itself', read_only=True)
            p['initial_pose'] = d(
                self, 'initial_pose', [0.0, 0.0, 0.0], '[x, y, yaw] of the robot in the map '
                'frame at the first scan received (e.g. a saved last_pose.yaml)', read_only=True)
            p['prior_file'] = d(
                self, 'prior_file', '', 'a prior YAML written by `prior-slam prior` (instead '
                'of the prior_map topic)', read_only=True)
            p['resume_from'] = d(
                self, 'resume_from', '', 'an output_dir saved by an earlier run: map on from '
                'its map and last pose (its prior comes with it)', read_only=True)
            p['resume_odometry'] = d(
                self, 'resume_odometry', True, 'with resume_from: add the drive the odometry '
                'shows since the saved pose (false if the odometry was reset meanwhile)',
                read_only=True)
            p['wait_for_prior'] = d(
                self, 'wait_for_prior', False, 'do not start mapping before a prior arrives',
                read_only=True)
            p['subscribe_scans_after_prior'] = d(
                self, 'subscribe_scans_after_prior', False, 'with wait_for_prior: subscribe '
                'scan only once the prior has arrived (a replayed bag\'s player that waits for '
                'the chain\'s subscribers then waits for the prior too, and no scan is dropped '
                'for want of it)', read_only=True)
            p['output_dir'] = d(
                self, 'output_dir', 'prior_slam_map', 'where save_map and shutdown write the '
                'map, probability map, trajectory and last pose', read_only=True)
            p['overwrite'] = d(
                self, 'overwrite', False, 'allow replacing a map already in output_dir',
                read_only=True)
            p['publish_particles'] = d(self, 'publish_particles', True,
                                       'publish the particle cloud')
            for name, (lo, hi, desc) in DISCREPANCY_PARAMS.items():
                default = getattr(DiscrepancyConfig(), name)
                p[f'discrepancy.{name}'] = d(self, f'discrepancy.{name}', default, desc, lo, hi)
            core: dict[str, Any] = {}
            for f in dataclasses.fields(FastSlamConfig):
                default = f.default if f.default is not dataclasses.MISSING else (
                    f.default_factory() if f.default_factory is not dataclasses.MISSING else None)
                if default is None or not isinstance(default, (bool, int, float, str, list)):
                    continue
                desc = CORE_DESCRIPTIONS.get(f.name, f'filter parameter {f.name}')
                lo, hi = FastSlamConfig._RANGES.get(f.name, (None, None))
                core[f.name] = d(self, f.name, default, desc, lo, hi,
                                 choices=FastSlamConfig._CHOICES.get(f.name), read_only=True)
            self.params = p
            self.core_values = core
            # Cross-field checks and choices are the core config's: refuse at start.
            self.config = FastSlamConfig.from_mapping(core)
            self.discrepancy_config = DiscrepancyConfig.from_mapping(
                {k: p[f'discrepancy.{k}'] for k in DISCREPANCY_PARAMS})
            for name in ('sensor_pose', 'initial_pose'):
                v = p[name]
                if len(v) != 3 or not all(math.isfinite(float(x)) for x in v):
                    msg = f'parameter {name!r} must be three finite numbers [x, y, yaw], got {v!r}'
                    raise ConfigError(msg)
                if abs(float(v[2])) > 2.0 * math.pi + 1e-9:
                    msg = (f'parameter {name!r} yaw {float(v[2]):g} is more than a full turn: it '
                           f'is in radians (if you meant {float(v[2]):g} deg, give '
                           f'{math.radians(float(v[2])):.4f})')
                    raise ConfigError(msg)

        def _check_live(self, new: dict[str, Any]) -> str | None:
            keys = {k: v for k, v in new.items() if k.startswith('discrepancy.')}
            if keys:
                merged = {k: self.params[f'discrepancy.{k}'] for k in DISCREPANCY_PARAMS}
                merged.update({k.split('.', 1)[1]: v for k, v in keys.items()})
                try:
                    DiscrepancyConfig.from_mapping(merged)
                except ConfigError as err:
                    return str(err)
            return None

        def _on_set(self, params: list[Any]) -> None:
            for prm in params:
                self.params[prm.name] = prm.value
                if prm.name.startswith('discrepancy.'):
                    self.discrepancy_config = DiscrepancyConfig.from_mapping(
                        {k: self.params[f'discrepancy.{k}'] for k in DISCREPANCY_PARAMS})
                elif prm.name == 'map_update_interval':
                    self._restart_map_timer()
                elif prm.name == 'transform_publish_period':
                    self._restart_tf_timer()

        # ---- state -----------------------------------------------------------------------
        def _build_static(self) -> None:
            p = self.params
            self.faults = FaultLog(self.get_logger())
            self.odom = OdomBuffer(p['odom_buffer_duration'], p['odom_max_jump'],
                                   max_speed=p['odom_max_speed'],
                                   max_gap_s=p['odom_max_gap'])
            # The odometry of a replay that restarted, while scans of the old pass may still
            # come (a node behind its scans): kept aside, and followed once a scan jumps back
            # too (see _add_odom and _time_jumped_back).
            self.odom_next: OdomBuffer | None = None
            self.slam: Any = None
            self.prior: Any = None
            self._fit_scans: list[Any] | None = []   # the first scans, to check the prior by
            self.prior_fit: str | None = None          # 'fits', or the warning it gave
            # region ids that stay with their place over the run's discrepancy updates
            self.region_ids = RegionIds()
            self._said_no_discrepancy = False   # logged once: a prior that draws nothing
            # scans waiting for the odometry to cover their stamps (a laggy base or EKF);
            # bounded, and a scan pushed out is reported (see _on_scan)
            self.pending: deque[tuple[Any, int]] = deque()    # (scan, node time it came)
            # one row per processed scan for the whole run: (t s, x, y, yaw) and where the
            # scan sits on the particle lineage (FastSlam.anchor), as arrays, not tuples
            self.trajectory = RowLog(4)
            self.anchors = RowLog(4)
            self.last_scan_ns: int | None = None
            # None until a scan is processed: before it nothing says where odom sits in map
            self.last_map_to_odom: tuple[float, float, float] | None = None
            self.map_version_published = -1
            self.map_subscribers: dict[Any, int] = {}   # per map publisher, at the last period
            self.trajectory_published = 0
            self.trajectory_key: tuple[Any, ...] | None = None   # _trajectory_key when published
            self.initial_pose = tuple(float(v) for v in p['initial_pose'])
            # odometry at the first odometry message or scan the node received, whichever came
            # first: initial_pose is the robot's pose there, even when the filter can only start
            # at a later scan (that scan dropped for want of odometry, the prior or the sensor's
            # transform, or lost on the way)
            self.start_odom: tuple[float, float, float] | None = None
            self.start_scan_ns: int | None = None   # that scan's stamp, until start_odom is known
            self.scans_received = 0                 # every scan that came, used or not
            self.initial_cov: np.ndarray | None = None
            self.sensor_pose: tuple[float, float, float] | None = None
            self.sensor_upside_down = False
            self.output_dir = Path(os.path.expanduser(p['output_dir']))
            self.resume: Any = None       # the saved run mapping goes on from
            self.start_map: Any = None    # its map, as the filter's starting log-odds
            self.last_raw_odom: tuple[float, float, float] | None = None
            # the robot's frame as the odometry names it (its child_frame_id): a scan in it
            # needs no mounting
            self.odom_child_frame = ''
            # The odometry followed: its (header.frame_id, child_frame_id), fixed by the first
            # message, and when its last message arrived (wall ns). Another publisher on the
            # topic (a stray driver, a bag replayed while the robot runs) would interleave its
            # poses with these, and the motion model would integrate the jumps between the two
            # frames: its messages are dropped (see _from_odom_source).
            self.odom_source: tuple[str, str] | None = None
            self.odom_source_arrival = 0
            self.odom_publishers_warned = False
            self.first_pass: np.ndarray | None = None   # the poses before a jump back in time
            # every earlier timeline's poses (a replay restarted, or a resumed run played from
            # an earlier stamp): saved beside trajectory.tum, so no pose is lost
            self.earlier_timelines: list[np.ndarray] = []
            self.earlier_names: list[str] = []           # their files, one each
            if p['resume_from']:
                self._load_resume()
            same_dir = (self.resume is not None
                        and self.output_dir.resolve() == self.resume.run_dir.resolve())
            if not p['overwrite'] and not same_dir and (self.output_dir / 'map.yaml').exists():
                msg = (f"output_dir {str(self.output_dir)!r} already holds a map.yaml; set "
                       f"'output_dir' elsewhere or 'overwrite' to true")
                raise PriorSlamError(msg)
            if p['prior_file']:
                from prior_slam.io.prior_file import load_prior

                self.prior = load_prior(p['prior_file'])
                self.get_logger().info(f'prior loaded from {p["prior_file"]}')
                if not any(self.initial_pose):
                    self._warn_start_at_origin()

        def _warn_start_at_origin(self) -> None:
            self.get_logger().warning(
                "initial_pose is [0, 0, 0]: the robot is taken to start at the prior's "
                'origin; set initial_pose or publish initialpose (RViz 2D Pose '
                'Estimate) if it does not')

        def _load_resume(self) -> None:
            from prior_slam.io.resume import StartMap, load_resume

            p = self.params
            if p['prior_file']:
                msg = ("set 'resume_from' or 'prior_file', not both (a saved run holds its own "
                       'prior)')
                raise ConfigError(msg)
            if any(self.initial_pose):
                msg = (f"set 'resume_from' or 'initial_pose', not both ('resume_from' starts "
                       f"at the saved pose; got initial_pose {list(self.initial_pose)})")
                raise ConfigError(msg)
            self.resume = load_resume(p['resume_from'])
            state = self.resume.state
            self.start_map = StartMap(spec=state.spec, l0=state.logodds)
            self.initial_pose = self.resume.pose
            odom, frame = self.resume.odom, self.resume.odom_frame
            if not p['resume_odometry']:
                carried = 'the odometry since is not added (resume_odometry false)'
            elif odom is None:
                carried = 'its last_pose.yaml holds no odometry pose, so none is added'
            elif frame is not None and frame != p['odom_frame']:
                carried = (f'its odometry was in {frame!r}, not {p["odom_frame"]!r}, so none '
                           f'is added')
            else:
                self.start_odom = odom   # _start_filter adds the drive since this pose
                carried = 'plus the drive its odometry shows since'
            if len(self.resume.trajectory):
                # the saved run's last scan: a new one at or before it is of an earlier
                # timeline (the bag replayed from its start), handled like a jump back in time
                self.last_scan_ns = int(round(float(self.resume.trajectory[-1, 0]) * 1e9))
            if abs(self.config.resolution - state.spec.resolution) > 1e-9:
                self.get_logger().info(
                    f'the resumed map keeps its {state.spec.resolution:g} m cells (resolution '
                    f'{self.config.resolution:g} is for a new map)')
            x, y, yaw = self.initial_pose
            self.get_logger().info(
                f'resuming {str(self.resume.run_dir)!r}: {state.spec.width} x '
                f'{state.spec.height} cells, {len(self.resume.trajectory)} poses; starting at '
                f'x={x:.2f} y={y:.2f} yaw={math.degrees(yaw):.1f} deg, {carried}')

        def _waiting_for_prior(self) -> bool:
            return bool(self.params['wait_for_prior'] and self.prior is None
                        and self.resume is None)

        def full_map(self) -> Any:
            """The estimate's map with the resumed run's history: the drawing's prior as l0
            and the observations of both runs as counts (the filter's own map starts from the
            saved log-odds, which it takes as its prior)."""
            import copy

            from prior_slam.io.resume import onto

            grid = self.slam.map
            if self.resume is None:
                return grid
            state = self.resume.state
            out = copy.copy(grid)
            out.l0 = onto(state.l0, state.spec, grid.spec, 0.0)
            out.counts = grid.counts + onto(state.counts, state.spec, grid.spec, 0).astype(
                grid.counts.dtype)
            return out

        # ---- interfaces ------------------------------------------------------------------
        def _create_interfaces(self) -> None:
            from geometry_msgs.msg import (PoseArray, PoseWithCovarianceStamped,
                                           TransformStamped)
            from nav_msgs.msg import OccupancyGrid, Odometry, Path as PathMsg
            from rclpy.qos import (DurabilityPolicy, HistoryPolicy, QoSProfile,
                                   ReliabilityPolicy, qos_profile_sensor_data)
            from std_srvs.srv import Trigger
            from visualization_msgs.msg import MarkerArray

            latched = QoSProfile(depth=1, history=HistoryPolicy.KEEP_LAST,
                                 reliability=ReliabilityPolicy.RELIABLE,
                                 durability=DurabilityPolicy.TRANSIENT_LOCAL)
            self.pub_map = self._map_publisher(OccupancyGrid, 'map', latched)
            self.pub_prob = self._map_publisher(OccupancyGrid, 'map_probability', latched)
            self.pub_disc = self._map_publisher(OccupancyGrid, 'prior_discrepancy', latched)
            self.pub_regions = self._map_publisher(MarkerArray, 'prior_discrepancy_regions',
                                                   latched)
            self.pub_pose = self.create_publisher(PoseWithCovarianceStamped, 'pose', latched)
            self.pub_particles = self.create_publisher(PoseArray, 'particles', 10)
            self.pub_traj = self._map_publisher(PathMsg, 'trajectory', latched)
            self.pub_m2o = self.create_publisher(TransformStamped, 'map_to_odom', 10)
            self.tf_broadcaster = None
            self.tf_buffer = None
            if tf2_ros is not None:  # pragma: no cover - needs a full ROS 2 install
                self.tf_broadcaster = tf2_ros.TransformBroadcaster(self)
                self.tf_buffer = tf2_ros.Buffer()
                self.tf_listener = tf2_ros.TransformListener(self.tf_buffer, self)
            # Best effort, as drivers publish (sensor-data QoS), but a deeper queue than its 5:
            # while a map is published (tens of ms on a large map) a 40 Hz scanner sends more.
            scans_qos = QoSProfile(depth=SCAN_QUEUE, history=HistoryPolicy.KEEP_LAST,
                                   reliability=qos_profile_sensor_data.reliability,
                                   durability=qos_profile_sensor_data.durability)
            self._scans_qos = scans_qos
            self.scan_sub = None
            if not (self.params['subscribe_scans_after_prior'] and self._waiting_for_prior()):
                self._subscribe_scans()
            # best effort too: it matches reliable odometry publishers and the best-effort ones
            # of some bases and bridges (micro-ROS), which a reliable subscription never hears
            odom_qos = QoSProfile(depth=ODOM_QUEUE, history=HistoryPolicy.KEEP_LAST,
                                  reliability=ReliabilityPolicy.BEST_EFFORT)
            self.odom_sub = self._odom_subscription(Odometry, odom_qos)
            self.create_subscription(OccupancyGrid, 'prior_map', self._on_prior, latched)
            self.create_subscription(PoseWithCovarianceStamped, 'initialpose',
                                     self._on_initial_pose, 10)
            self.create_service(Trigger, 'save_map', self._on_save_map)
            self.map_timer = None
            self.tf_timer = None
            self._restart_map_timer()
            self._restart_tf_timer()
            # Those timers run on the node's clock: with use_sim_time and no /clock they never
            # fire, and map, trajectory and map_to_odom are never published. Say so once.
            self.clock_missing = False
            self.clock_timer = None
            if self.get_parameter('use_sim_time').value:
                from rclpy.clock import Clock, ClockType

                self.clock_timer = self.create_timer(
                    CLOCK_WAIT_S, self._check_clock, clock=Clock(clock_type=ClockType.STEADY_TIME))
            # Validate first (ranges are rclpy's; cross-field checks here), apply after.
            add_choice_validator(self, {}, self._check_live)
            widen_live_sets(self)
            self.add_post_set_parameters_callback(self._on_set)
            if self._waiting_for_prior():
                self.get_logger().info('waiting for a prior on prior_map')

        def _odom_subscription(self, kind: Any, qos: Any) -> Any:
            """The odometry subscription; it warns once when a second publisher joins the
            topic (its matched events; an rmw without them leaves that to _from_odom_source)."""
            from rclpy.event_handler import SubscriptionEventCallbacks

            def matched(info: Any) -> None:
                if info.current_count <= 1:
                    self.odom_publishers_warned = False     # warn of the next one again
                elif not self.odom_publishers_warned:
                    self.odom_publishers_warned = True
                    self.get_logger().warning(
                        f'{info.current_count} publishers on {self.odom_sub.topic_name}'
                        f'{self._odom_publisher_names()}: the node follows one odometry, in '
                        f'odom_frame {self.params["odom_frame"]!r} if it hears it; messages in '
                        f'other frames are dropped (counted as odom_source)')

            try:
                return self.create_subscription(
                    kind, 'odom', self._on_odom_with_info, qos,
                    event_callbacks=SubscriptionEventCallbacks(matched=matched))
            except Exception:  # noqa: BLE001 - an rmw without matched events
                return self.create_subscription(kind, 'odom', self._on_odom_with_info, qos)

        def _odom_publisher_names(self) -> str:
            """' (from node_a, node_b)': the nodes publishing the odometry topic."""
            names = sorted({f'{i.node_namespace.rstrip("/")}/{i.node_name}'
                            for i in self.get_publishers_info_by_topic(self.odom_sub.topic_name)})
            return f' (from {", ".join(names)})' if names else ''

        def _subscribe_scans(self) -> None:
            from sensor_msgs.msg import LaserScan

            if self.scan_sub is None:
                self.scan_sub = self.create_subscription(LaserScan, 'scan', self._on_scan,
                                                         self._scans_qos)

        def _restart_map_timer(self) -> None:
            if self.map_timer is not None:
                self.destroy_timer(self.map_timer)
            self.map_timer = self.create_timer(float(self.params['map_update_interval']),
                                               self._publish_maps)

        def _restart_tf_timer(self) -> None:
            if self.tf_timer is not None:
                self.destroy_timer(self.tf_timer)
                self.tf_timer = None
            period = float(self.params['transform_publish_period'])
            if period > 0:
                self.tf_timer = self.create_timer(period, self._publish_transform_now)

        # ---- callbacks -------------------------------------------------------------------
        def _on_odom(self, msg: Any, info: Any = None) -> None:
            self._add_odom(msg, info)
            self._drain_pending()

        def _on_odom_with_info(self, msg: Any, info: Any) -> None:
            # rclpy hands a callback the message info only when it takes two arguments
            self._on_odom(msg, info)

        def _take_odometry(self, stamp_ns: int) -> None:
            """Add the odometry waiting in the subscription's queue, in order, until it
            reaches ``stamp_ns`` (the rest waits, as it did, for the executor or a later scan:
            the buffer does not run ahead of the scans)."""
            for _ in range(ODOM_QUEUE):
                if self.odom_next is not None:
                    return            # the next timeline's: the scans of this one come first
                newest = self.odom.newest_ns
                if newest is not None and newest >= stamp_ns:
                    return
                taken = take_message(self.odom_sub, with_info=True)
                if taken is None:
                    return
                self._add_odom(*taken)

        def _add_odom(self, msg: Any, info: Any = None) -> None:
            from prior_slam.conversions.slam_msgs import odometry_from_msg

            try:
                stamp, pose = odometry_from_msg(msg)
                arrival = int((info or {}).get('received_timestamp') or 0) or time.time_ns()
                if not self._from_odom_source(msg, stamp, arrival):
                    return
                self._note_odom_frame(msg)
                if (self.odom_next is None and self.odom.restarted_by(stamp)
                        and (self.last_scan_ns is not None or self.pending)):
                    # A replay restarted: its scans may still be behind the old pass's last
                    # ones, which need the old pass's odometry.
                    self.odom_next = self.odom.next_timeline()
                # each message to the timeline its stamp is nearest (a message of the old pass
                # may still come after the new pass's first)
                buffer = self.odom
                if self.odom_next is not None and (
                        not len(self.odom_next)
                        or self.odom_next.distance_ns(stamp) <= self.odom.distance_ns(stamp)):
                    buffer = self.odom_next
                buffer.arrival_ns = arrival
                buffer.add(stamp, pose)
                if (buffer is self.odom and self.slam is None and self.start_odom is None
                        and self.start_scan_ns is None):
                    # initial_pose is the robot's pose when the node first hears of it: here,
                    # odometry before any scan (a first scan lost on the way, or a camera
                    # that comes up after the base, must not move the start to a later pose).
                    # The buffer's pose, as scans look theirs up: a jump it absorbed moved it
                    # off the message's own.
                    self.start_odom = buffer.nearest(stamp)[1]
                if buffer.gap_ns:
                    self.faults.report(
                        'odom_gap', f'odometry came back after a {buffer.gap_ns * 1e-9:.1f} s '
                        f'gap; the scans inside it are dropped (odom_max_gap '
                        f'{self.params["odom_max_gap"]} s), mapping goes on from the next one',
                        'warn')
            except PriorSlamError as err:
                self.faults.report('odom', f'odometry dropped: {err}', 'warn')

        def _from_odom_source(self, msg: Any, stamp_ns: int, arrival: int) -> bool:
            """True for a message of the odometry the node follows; a message of another source
            is reported (odom_source) and False.

            The source is the frames of the first message (header.frame_id, child_frame_id),
            or of the first in odom_frame (the frame map -> odom is published for) when the
            first was not. A message in other frames is another publisher's. So is one in the
            same frames but further back in time than the buffer's span while the topic has
            several publishers and the odometry followed still sends (a bag replayed while the
            robot runs; alone, or after a player was killed and its endpoint lingers, that is a
            replay restarting, and the buffer starts again). When the source followed has sent
            nothing for odom_max_gap (by arrival time, so a node busy with a long update does
            not count as silence), the new one is followed instead: a driver restarted with
            other frames.
            """
            topic = self.odom_sub.topic_name
            source = (str(msg.header.frame_id or '').lstrip('/'),
                      str(msg.child_frame_id or '').lstrip('/'))
            if self.odom_source is None:
                self.odom_source = source
            if source != self.odom_source:
                silent = (arrival - self.odom_source_arrival) * 1e-9
                odom_frame = self.params['odom_frame']
                if source[0] == odom_frame and self.odom_source[0] != odom_frame:
                    silent = math.inf      # the odom_frame the node publishes map -> odom for
                if silent <= float(self.params['odom_max_gap']):
                    self.faults.report(
                        'odom_source', f'odometry dropped: a message on {topic} in frames '
                        f'{source[0]!r} -> {source[1]!r}, while the odometry followed is in '
                        f'{self.odom_source[0]!r} -> {self.odom_source[1]!r}; '
                        f'{self.count_publishers(topic)} publishers on {topic}'
                        f'{self._odom_publisher_names()}: stop or remap the other one', 'warn')
                    return False
                why = (f'is not in odom_frame {odom_frame!r}' if math.isinf(silent) else
                       f'has been silent for {silent:.1f} s')
                self.get_logger().warning(
                    f'the odometry on {topic} in {self.odom_source[0]!r} -> '
                    f'{self.odom_source[1]!r} {why}: following the odometry in '
                    f'{source[0]!r} -> {source[1]!r} from now on')
                self.odom_source = source
            else:
                newest = self.odom.newest_ns
                still_sends = ((arrival - self.odom.arrival_ns) * 1e-9
                               <= float(self.params['odom_max_gap']))
                if (newest is not None and newest - stamp_ns > self.odom.span_ns
                        and still_sends and self.count_publishers(topic) > 1):
                    self.faults.report(
                        'odom_source', f'odometry dropped: a message on {topic} stamped '
                        f'{(newest - stamp_ns) * 1e-9:.1f} s before the newest while '
                        f'{self.count_publishers(topic)} nodes publish it'
                        f'{self._odom_publisher_names()} (a bag replayed while the robot '
                        f'runs?): the odometry followed is the newer one', 'warn')
                    return False
            self.odom_source_arrival = arrival
            return True

        def _note_odom_frame(self, msg: Any) -> None:
            frame = str(getattr(msg, 'child_frame_id', '') or '').lstrip('/')
            if frame:
                self.odom_child_frame = frame

        def _on_prior(self, msg: Any) -> None:
            from prior_slam.conversions.grid import grid_from_msg, p_occ_from_data

            if self.params['prior_file']:
                return                          # the prior file was asked for: it stays
            if self.resume is not None:
                self.faults.report('prior_resume', 'prior_map ignored: mapping goes on from '
                                   'resume_from, which holds its own prior', 'info')
                return
            if self.slam is not None:
                why = ('a newer prior arrived after mapping started; it is ignored (restart '
                       'the node to map with it)' if self.prior is not None else
                       'a prior arrived after mapping started; it is ignored (set '
                       'wait_for_prior to use it)')
                self.faults.report('prior_late', why, 'warn')
                return
            try:
                data, spec = grid_from_msg(msg)
                # OccupancyGrid stores the resolution as float32: recover the decimal value
                # (0.05, not 0.05000000074505806) so the map lattice is the prior's exactly.
                spec = dataclasses.replace(spec, resolution=float(str(np.float32(
                    spec.resolution))))
                p_occ, unknown = p_occ_from_data(data)
                new_prior = _prior_grid(p_occ, unknown, spec)
            except PriorSlamError as err:
                self.faults.report('prior', f'prior_map dropped: {err}')
                return
            replaced = self.prior is not None
            self.prior = new_prior
            self._subscribe_scans()
            self.get_logger().info(f'prior {"replaced by a newer one" if replaced else "received"}'
                                   f': {spec.width} x {spec.height} cells at {spec.resolution} m')
            if not replaced and not any(self.initial_pose) and new_prior.walls.any():
                self._warn_start_at_origin()

        def _on_initial_pose(self, msg: Any) -> None:
            from prior_slam.conversions.slam_msgs import initial_pose_from_msg

            try:
                pose, cov = initial_pose_from_msg(msg)
            except PriorSlamError as err:
                self.faults.report('initialpose', f'initialpose dropped: {err}')
                return
            if msg.header.frame_id and msg.header.frame_id != self.params['map_frame']:
                self.faults.report('initialpose', f'initialpose dropped: frame '
                                   f'{msg.header.frame_id!r} is not {self.params["map_frame"]!r}')
                return
            if self.slam is None:
                self.initial_pose, self.initial_cov = pose, cov
                self.start_odom = None  # the robot's pose now: at the next odometry or scan
                self.start_scan_ns = None
            else:
                self.slam.reset_pose(*pose, covariance=cov)
            self.get_logger().info(f'initial pose set to x={pose[0]:.2f} y={pose[1]:.2f} '
                                   f'yaw={math.degrees(pose[2]):.1f} deg')

        def _on_scan(self, msg: Any) -> None:
            from prior_slam.conversions.scan import scan_from_msg

            self.scans_received += 1
            try:
                # A scan with no usable range goes on to the filter all the same: it refuses
                # the scan but follows its odometry (see FastSlam.process).
                scan = scan_from_msg(msg)
            except PriorSlamError as err:
                self.faults.report('scan', f'scan dropped: {err}', 'warn')
                return
            if self.last_scan_ns is not None and scan.stamp_ns <= self.last_scan_ns:
                if self.last_scan_ns - scan.stamp_ns > self.odom.span_ns:
                    self._time_jumped_back(scan.stamp_ns)
                else:
                    zero = ' (the scan driver leaves stamps at 0)' if not scan.stamp_ns else ''
                    self.faults.report('scan_time', f'scan dropped: stamp '
                                       f'{scan.stamp_ns * 1e-9:.3f} s is not after the '
                                       f'previous scan\'s (time going backwards){zero}', 'warn')
                    return
            if self.start_odom is None and self.start_scan_ns is None:
                self.start_scan_ns = scan.stamp_ns     # initial_pose is the robot's pose here
            if len(self.pending) >= MAX_PENDING:
                old = self.pending.popleft()[0]
                self.faults.report('scan_queue', f'scan dropped: {MAX_PENDING} scans wait for '
                                   f'odometry to reach their stamps (the oldest, '
                                   f'{old.stamp_ns * 1e-9:.3f} s, is pushed out); is odometry '
                                   f'late or missing?', 'warn')
            self.pending.append((scan, self._now_ns()))
            self._drain_pending()

        def _time_jumped_back(self, stamp_ns: int) -> None:
            """A scan far older than the last one: the replay restarted or looped (or the
            simulator was reset). The map is kept; the robot is put where the estimate had it
            at that stamp (the start, for a stamp before the run) and mapping goes on. The old
            pass's scans still waiting are mapped with the odometry still queued; those past
            its last odometry are dropped and counted."""
            self._drain_pending()
            newest = self.odom.newest_ns
            for scan, _came in self.pending:
                self.faults.report(
                    'scan_time_jump', f'scan dropped: stamp {scan.stamp_ns * 1e-9:.3f} s is past '
                    f'the odometry of its pass'
                    f'{f" (newest {newest * 1e-9:.3f} s)" if newest is not None else ""}, which '
                    f'will not come now that time jumped back', 'warn')
            self.pending.clear()
            traj = self.trajectory_array()
            if len(traj):
                # named now, once: clear of this run's other timelines and of the files an
                # earlier run left in the folder (a run resumed into it again)
                old = self.output_dir.glob('trajectory_from_*.tum') \
                    if self.output_dir.is_dir() else ()
                self.earlier_names.append(earlier_timeline_name(
                    traj, {*self.earlier_names, *(f.name for f in old)}))
                self.earlier_timelines.append(traj)
            # Where the robot was at that stamp: by the first pass's estimate, so a loop played
            # again and again does not compound each pass's error into the next start.
            if self.first_pass is None:
                self.first_pass = traj
            elif len(self.first_pass):
                traj = self.first_pass
            t = stamp_ns * 1e-9
            if not len(traj):
                pose = tuple(float(v) for v in self.slam.pose)
            elif t <= traj[0, 0]:
                pose = tuple(float(v) for v in traj[0, 1:])
            else:
                from prior_slam.offline import interpolate_odometry

                rows = np.column_stack([np.round(traj[:, 0] * 1e9), traj[:, 1:]])
                found = interpolate_odometry(rows, stamp_ns, tolerance_ns=0)
                pose = found if found is not None else tuple(float(v) for v in traj[-1, 1:])
            back = (self.last_scan_ns - stamp_ns) * 1e-9
            self.faults.report(
                'time_jump', f'time jumped back {back:.1f} s (a replay restarted or looped, '
                f'or a simulator reset): the map is kept, the robot is put at x={pose[0]:.2f} '
                f'y={pose[1]:.2f}, where the estimate had it then, and the trajectory starts '
                f'again', 'warn')
            if self.slam is not None:
                self.slam.restart_clock(*pose)
            else:                          # a resumed run replayed from an earlier stamp
                self.initial_pose, self.start_odom, self.initial_cov = pose, None, None
                self.start_scan_ns = None
            if self.odom_next is not None:    # the new pass's odometry, kept aside
                self.odom, self.odom_next = self.odom_next, None
                self.odom.holds = False
            elif self.odom.restarted_by(stamp_ns):
                self.odom.clear()          # still the old timeline's: wait for the new one
            self.trajectory.clear()
            self.anchors.clear()
            if self.resume is not None:       # its trajectory is of an earlier timeline too
                self.resume = dataclasses.replace(self.resume,
                                                  trajectory=np.empty((0, 4)))
            self.last_scan_ns = None

        def _anchor_start(self) -> None:
            """start_odom: the odometry at the first scan received, once the odometry covers
            its stamp (the first scan may be dropped, as too far ahead of the odometry, and the
            robot drives on before one is processed); the nearest message when the odometry
            began after it or has a gap there."""
            if self.start_odom is not None or self.start_scan_ns is None:
                return
            try:
                found = self.odom.lookup(self.start_scan_ns)
            except PoseError:
                found = self.odom.nearest(self.start_scan_ns)
            if found is not None:
                self.start_odom = found[1]
                self.start_scan_ns = None

        def _drain_pending(self) -> None:
            timeout_ns = int(float(self.params['transform_timeout']) * 1e9)
            self._anchor_start()
            while self.pending:
                scan, came_ns = self.pending[0]
                self._take_odometry(scan.stamp_ns)   # what came while others were processed
                try:
                    odom = self.odom.lookup(scan.stamp_ns)
                except PoseError as err:
                    self.pending.popleft()
                    self.faults.report('scan_odom_gap' if isinstance(err, OdomGapError)
                                       else 'scan_old', f'scan dropped: {err}', 'warn')
                    continue
                if odom is None:
                    newest = self.odom.newest_ns
                    # Ahead by more than the timeout, and waited that long (node time) since
                    # it came: after a pause in the executor, a scan is taken before the
                    # odometry that came with it, and must not be judged before that has run.
                    # Beyond the timeout and the buffer's span too, the stamp is wrong: at once.
                    ahead = scan.stamp_ns - newest if newest is not None else 0
                    if ahead > timeout_ns and (ahead > timeout_ns + self.odom.span_ns
                                               or self._now_ns() - came_ns > timeout_ns):
                        self.pending.popleft()
                        self.faults.report(
                            'scan_future', f'scan dropped: stamp {scan.stamp_ns * 1e-9:.3f} s '
                            f'is {(scan.stamp_ns - newest) * 1e-9:.2f} s ahead of the newest '
                            f'odometry (transform_timeout {self.params["transform_timeout"]} s)',
                            'warn')
                        continue
                    if newest is None:
                        self.faults.report('no_odom', 'waiting for odometry on odom', 'info')
                    return  # wait for odometry to cover it
                self.pending.popleft()
                self._process(scan, *odom)

        def _process(self, scan: Any, raw_odom: tuple[float, float, float],
                     odom: tuple[float, float, float]) -> None:
            from prior_slam.conversions.slam_msgs import map_to_odom

            if self.slam is None and not self._start_filter(scan, odom):
                return
            if self.sensor_upside_down:
                scan = scan.mirrored()
            try:
                self.slam.process(odom, scan)
            except PriorSlamError as err:
                self.faults.report('process', f'scan dropped: {err}', 'warn')
                return
            self._check_prior_fit(scan, odom)
            self.last_scan_ns = scan.stamp_ns
            self.last_raw_odom = raw_odom
            pose = tuple(float(v) for v in self.slam.pose)
            self.trajectory.append((scan.stamp_ns * 1e-9, *pose))
            self.anchors.append(self.slam.anchor(odom))
            self.last_map_to_odom = map_to_odom(pose, raw_odom)
            self._publish_pose(scan.stamp_ns)
            if float(self.params['transform_publish_period']) == 0.0:
                self._publish_transform(scan.stamp_ns)

        def _check_prior_fit(self, scan: Any, odom: tuple[float, float, float]) -> None:
            """Once, on the first scans that see something, where the odometry alone puts
            them: warn when the drawing's walls, as placed, miss most of their end points
            (core.registration.prior_fit_warning; the filter would be pulled to them)."""
            from prior_slam.core.fastslam import compose, inverse
            from prior_slam.core.ism import usable_beams
            from prior_slam.core.registration import PRIOR_FIT_SCANS, prior_fit_warning

            if self._fit_scans is None or self.prior is None or self.resume is not None:
                return
            if not usable_beams(scan, scan.range_max)[2].any():
                return
            robot = compose(self.initial_pose, compose(inverse(self.start_odom), odom))
            self._fit_scans.append((scan, compose(robot, self.slam.sensor_pose)))
            if len(self._fit_scans) < PRIOR_FIT_SCANS:
                return
            scans, poses = zip(*self._fit_scans, strict=True)
            self._fit_scans = None
            warning = prior_fit_warning(self.prior, list(scans), list(poses))
            self.prior_fit = warning or 'fits'
            if warning is not None:
                self.get_logger().warning(warning.replace('`prior-slam register PRIOR BAG`',
                                                          '`prior-slam register` on a bag'))

        def _start_filter(self, scan: Any, odom: tuple[float, float, float]) -> bool:
            from prior_slam.core.fastslam import FastSlam, compose, inverse

            self._anchor_start()
            if self.start_odom is None:
                self.start_odom = odom
            if self._waiting_for_prior():
                self.faults.report('no_prior', 'scan dropped: waiting for a prior on prior_map',
                                   'info')
                return False
            sensor = self._sensor_pose(scan.frame_id)
            if sensor is None:
                return False
            # Scans dropped while the node waited for the prior (or the sensor's transform)
            # did not stop the robot: start where the odometry has taken it since the first
            # one (under load a replayed bag's first scan came before its prior, and the
            # estimate started a turn behind the robot).
            start = compose(self.initial_pose, compose(inverse(self.start_odom), odom))
            if self.resume is not None and self.resume.odom is not None \
                    and self.start_odom == self.resume.odom:
                saved = self.resume.odom
                drive = math.hypot(odom[0] - saved[0], odom[1] - saved[1])
                if math.hypot(odom[0], odom[1]) < 0.05 and drive > 0.5:
                    self.get_logger().warning(
                        f'the odometry is at its origin, {drive:.2f} m from where the saved '
                        f'run left it: if the robot\'s base restarted, restart this node with '
                        f'resume_odometry false (it now starts {drive:.2f} m from the saved '
                        f'pose)')
            rng = np.random.default_rng(int(self.config.seed))
            start_map = self.start_map if self.start_map is not None else self.prior
            self.slam = FastSlam(self.config, rng=rng, prior=start_map,
                                 initial_pose=start, sensor_pose=sensor)
            if self.initial_cov is not None:
                self.slam.reset_pose(*start, covariance=self.initial_cov)
            source = ('from the resumed map' if self.resume is not None else
                      'with a prior' if self.prior is not None else 'without a prior')
            self.get_logger().info(
                f'mapping started: {self.config.particles} particles, {source}, sensor at '
                f'{tuple(round(v, 3) for v in sensor)}, robot at x={start[0]:.2f} '
                f'y={start[1]:.2f} yaw={math.degrees(start[2]):.1f} deg')
            return True

        def _sensor_pose(self, frame_id: str) -> tuple[float, float, float] | None:
            if self.sensor_pose is not None:
                return self.sensor_pose
            if self.tf_buffer is not None and frame_id:  # pragma: no cover - real ROS 2 only
                from rclpy.time import Time

                from prior_slam.conversions.pose import yaw_from_quaternion

                try:
                    t = self.tf_buffer.lookup_transform(self.params['base_frame'], frame_id,
                                                        Time())
                except Exception as err:  # noqa: BLE001 (tf2 raises several types)
                    self.faults.report('tf', f'scan dropped: no transform '
                                       f'{self.params["base_frame"]} -> {frame_id}: {err}',
                                       'warn')
                    return None
                from prior_slam.conversions.pose import turned_over

                tr = t.transform
                self.sensor_pose = (tr.translation.x, tr.translation.y,
                                    yaw_from_quaternion(tr.rotation))
                self.sensor_upside_down = turned_over(tr.rotation)
                return self.sensor_pose
            self.sensor_pose = tuple(float(v) for v in self.params['sensor_pose'])
            self.sensor_upside_down = bool(self.params['sensor_upside_down'])
            # the robot's frame: the odometry's child frame (as the offline tool takes it),
            # base_frame, or a body frame by name (base_link, base_footprint, namespaced or not)
            base = self.odom_child_frame or self.params['base_frame']
            frame = frame_id.lstrip('/')
            if frame and frame not in (base, self.params['base_frame']) \
                    and not is_base_frame(frame) and not any(self.sensor_pose):
                # Without tf2 the mounting is the parameter; left at its default, a laser turned
                # on its mount (a TurtleBot 4's is at 90 deg) would map rotated.
                self.get_logger().warning(
                    f'scans are in frame {frame!r}, not {base!r}, and tf2 is not available: '
                    'taking the scanner at the robot\'s origin, facing forward; set '
                    f'sensor_pose to [x, y, yaw] of {frame!r} in {base!r} if it is not')
            return self.sensor_pose

        # ---- publishing ------------------------------------------------------------------
        def _check_clock(self) -> None:
            self.clock_timer.cancel()
            if self.get_clock().now().nanoseconds == 0:
                self.clock_missing = True
                self.get_logger().warning(
                    f'use_sim_time is true but no /clock came in {CLOCK_WAIT_S:g} s: map, '
                    f'trajectory and map_to_odom are published on /clock\'s time and wait for '
                    f'it (play the bag with its clock, or set use_sim_time false)')

        def _now_ns(self) -> int:
            return int(self.get_clock().now().nanoseconds)

        def _publish_pose(self, stamp_ns: int) -> None:
            from prior_slam.conversions.slam_msgs import pose_array_msg, pose_with_covariance_msg

            frame = self.params['map_frame']
            self.pub_pose.publish(pose_with_covariance_msg(
                self.slam.pose, np.asarray(self.slam.covariance), frame, stamp_ns))
            if self.params['publish_particles']:
                self.pub_particles.publish(pose_array_msg(
                    np.asarray(self.slam.particle_poses), frame, stamp_ns))

        def _publish_transform(self, stamp_ns: int) -> bool:
            """Publish map -> odom; False (nothing sent) until a scan has been processed."""
            from prior_slam.conversions.slam_msgs import transform_msg

            if self.slam is None or self.last_map_to_odom is None:
                return False
            msg = transform_msg(self.last_map_to_odom, self.params['map_frame'],
                                self.params['odom_frame'], stamp_ns)
            self.pub_m2o.publish(msg)
            if self.tf_broadcaster is not None:  # pragma: no cover - real ROS 2 only
                self.tf_broadcaster.sendTransform(msg)
            return True

        def _publish_transform_now(self) -> bool:
            # Stamped now, as slam_toolbox does, so TF consumers can use it right away.
            return self._publish_transform(max(self._now_ns(), self.last_scan_ns or 0))

        def _publish_maps(self) -> None:
            from prior_slam.conversions.grid import grid_to_msg
            from prior_slam.conversions.slam_msgs import path_msg, region_markers

            if self.slam is None:
                return
            joined = self._joined_publishers()
            frame = self.params['map_frame']
            stamp = self.last_scan_ns or self._now_ns()
            if self._trajectory_moved() or self.pub_traj in joined:
                self.trajectory_published = len(self.trajectory)
                self.trajectory_key = self._trajectory_key()
                self.pub_traj.publish(path_msg(self.trajectory_array(), frame, stamp,
                                               max_poses=PATH_MAX_POSES))
            grid = self.full_map()
            version = getattr(grid, 'version', len(self.trajectory))
            if version != self.map_version_published:
                joined = set(self._map_publishers())     # a new map goes to every subscriber
            elif not joined:
                return  # nothing new and no one new: do not resend a large grid
            self.map_version_published = version
            p_occ = grid.probability()
            unknown = (grid.counts == 0) & (grid.l0 == 0.0)
            if self.pub_map in joined:
                self.pub_map.publish(grid_to_msg(trinary_values(p_occ, unknown=unknown),
                                                 grid.spec, frame, stamp))
            if self.pub_prob in joined:
                self.pub_prob.publish(grid_to_msg(occupancy_values(p_occ, unknown), grid.spec,
                                                  frame, stamp))
            if (self.prior is not None or self.resume is not None) \
                    and joined & {self.pub_disc, self.pub_regions}:
                if not (np.abs(grid.l0) > self.discrepancy_config.prior_margin).any():
                    # An uninformative prior draws nothing to differ from: every cell would be
                    # 'no prior'. Publish no discrepancy, and say so once.
                    if not self._said_no_discrepancy:
                        self._said_no_discrepancy = True
                        self.get_logger().info(
                            'the prior draws no wall or free space (uninformative): '
                            'prior_discrepancy and prior_discrepancy_regions are not published')
                    return
                try:
                    disc = self.region_ids.assign(analyse_map(grid, self.discrepancy_config))
                except PriorSlamError as err:
                    self.faults.report('discrepancy', f'discrepancy not computed: {err}')
                    return
                if self.pub_disc in joined:
                    self.pub_disc.publish(grid_to_msg(disc.grid_values(), grid.spec, frame,
                                                      stamp))
                if self.pub_regions in joined:
                    self.pub_regions.publish(region_markers(disc.regions, frame, stamp,
                                                            KIND_COLOURS))

        def _trajectory_key(self) -> tuple[Any, ...]:
            """What the drawn trajectory depends on: the map's version (a filter update, which
            may redraw a per_particle path) and the newest pose."""
            last = tuple(float(v) for v in self.trajectory[-1][1:]) if self.trajectory else ()
            return getattr(self.slam.map, 'version', None), last

        def _trajectory_moved(self) -> bool:
            """The trajectory has something new to draw since it was last published. A robot
            standing still adds a pose per scan, each where the last one was: the path drawn is
            the same, and it is not resent (as an unchanged map is not; trajectory.tum keeps
            every pose). A cleared trajectory (time jumped back) is new."""
            n = len(self.trajectory)
            if n == self.trajectory_published:
                return False
            if n < self.trajectory_published or self.trajectory_key is None:
                return True
            version, last = self._trajectory_key()
            old_version, old_last = self.trajectory_key
            if version != old_version or not old_last:
                return True
            tolerance = 0.5 * self.slam.map.spec.resolution   # a change the map would show
            return (math.hypot(last[0] - old_last[0], last[1] - old_last[1]) > tolerance
                    or abs(math.atan2(math.sin(last[2] - old_last[2]),
                                      math.cos(last[2] - old_last[2]))) > math.radians(1.0))

        def _map_publisher(self, kind: Any, topic: str, qos: Any) -> Any:
            """A publisher that notes each subscription matched to it (see
            _joined_publishers); without matched events in the rmw, a plain publisher."""
            from rclpy.event_handler import PublisherEventCallbacks

            def matched(info: Any) -> None:
                if info.total_count_change > 0:
                    self.matched_topics.add(topic)

            try:
                pub = self.create_publisher(
                    kind, topic, qos, event_callbacks=PublisherEventCallbacks(matched=matched))
            except Exception:  # noqa: BLE001 - an rmw without matched events
                self.matched_events = False
                pub = self.create_publisher(kind, topic, qos)
            self.map_topics[topic] = pub
            return pub

        def _map_publishers(self) -> tuple[Any, ...]:
            return (self.pub_map, self.pub_prob, self.pub_disc, self.pub_regions)

        def _joined_publishers(self) -> set[Any]:
            """The map and trajectory publishers a subscription joined since the last map
            period. A volatile subscriber (not transient_local) that joins once the robot
            stands still would otherwise get no map until it changes; it gets it within one
            map_update_interval, and no one else makes an unchanged grid go out again. Joins
            come from the publishers' matched events (a viewer that re-subscribes, leaving and
            joining within one period, leaves the count as it was); without them, from a
            rise in the subscriber count."""
            pubs = (*self._map_publishers(), self.pub_traj)
            if self.matched_events:
                joined = {self.map_topics[topic] for topic in self.matched_topics}
                self.matched_topics.clear()
                return joined
            joined = set()
            for pub in pubs:
                count = pub.get_subscription_count()
                if count > self.map_subscribers.get(pub, 0):
                    joined.add(pub)
                self.map_subscribers[pub] = count
            return joined

        def trajectory_array(self) -> np.ndarray:
            """Every processed scan's pose; in per_particle mode along the best particle's
            path (the RBPF's path estimate, which a late loop closure corrects)."""
            traj = self.trajectory.array()
            if self.slam is not None and self.slam.config.map_mode == 'per_particle':
                traj = self.slam.lineage_trajectory(traj, self.anchors.array())
            if self.resume is not None and len(self.resume.trajectory):
                traj = np.vstack([self.resume.trajectory, traj])
            return traj

        # ---- saving ----------------------------------------------------------------------
        def save(self) -> str:
            """Write the map files into output_dir; returns a one-line summary."""
            from prior_slam.io.atomic import write_text_atomic
            from prior_slam.io.mapio import save_map, save_map_state
            from prior_slam.io.resume import last_pose_text
            from prior_slam.io.trajectory import write_tum

            if self.slam is None or not self.trajectory:
                msg = 'nothing to save yet: no scan has been processed'
                raise PriorSlamError(msg)
            out = self.output_dir
            out.mkdir(parents=True, exist_ok=True)
            grid = self.full_map()
            p_occ = grid.probability()
            unknown = (grid.counts == 0) & (grid.l0 == 0.0)
            save_map(out / 'map.yaml', p_occ, grid.spec, mode='trinary', unknown=unknown)
            save_map(out / 'map_probability.yaml', p_occ, grid.spec, mode='scale',
                     unknown=unknown)
            traj = self.trajectory_array()
            write_tum(out / 'trajectory.tum', traj)
            for name, earlier in zip(self.earlier_names, self.earlier_timelines, strict=True):
                write_tum(out / name, earlier)
            save_map_state(out / 'map_state.npz', grid.logodds, grid.l0, grid.counts, grid.spec)
            write_text_atomic(out / 'last_pose.yaml',
                              last_pose_text(traj[-1][1:], self.last_raw_odom,
                                             self.params['map_frame'], self.params['odom_frame']))
            before = (f'; {len(self.earlier_timelines)} earlier timeline(s) in '
                      f'{", ".join(self.earlier_names)}'
                      if self.earlier_timelines else '')
            return (f'map saved to {out} ({len(traj)} poses from {self.scans_received} scans '
                    f'received{before})')

        def _on_save_map(self, request: Any, response: Any) -> Any:
            try:
                response.message = self.save()
                response.success = True
            except (PriorSlamError, OSError) as err:
                response.success, response.message = False, str(err)
            return response

        def on_shutdown(self) -> None:
            if self.pending:        # in the summary of the run: never mapped, though received
                self.faults.counts['scan_waiting_at_exit'] = len(self.pending)
            if self.slam is None or not self.trajectory:
                # rclpy's context may be gone already: not through the ROS logger
                print(f'{NAME}: shutting down; no map to save', file=sys.stderr)
                return
            print(f'{NAME}: {self.save()}', file=sys.stderr)

    return FastSlamNode


def _prior_grid(p_occ: np.ndarray, unknown: np.ndarray, spec: GridSpec) -> Any:
    """A core PriorGrid from a prior_map message's probabilities (unknown cells: 0.5).

    Values are kept inside [0.1, 0.9] (METHOD section 2), so a trinary map (0 / 100) used as
    a prior becomes p_space 0.9 / p_wall 0.2 instead of an unshakeable certainty.
    """
    from prior_slam.core.prior import PriorGrid

    p = np.clip(np.where(unknown, 0.5, p_occ), 0.1, 0.9)
    return PriorGrid(p_occ=p, spec=spec, walls=(p > 0.5) & ~unknown, inside=~unknown,
                     unknown=unknown.copy())


def make_node(**kwargs: Any) -> Any:
    """Build the node (rclpy must be initialised); kwargs go to rclpy's Node."""
    return _make_node_class()(**kwargs)


def parameter_names() -> tuple[str, ...]:
    """The parameters the node declares, learnt without starting it."""
    return declared_names(_make_node_class()._declare_parameters)


def main(args: Sequence[str] | None = None) -> int:
    return run_node(make_node, args)


if __name__ == '__main__':
    sys.exit(main())
