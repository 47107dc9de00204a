"""fastslam_node over DDS: odometry + scans of a synthetic room become a map, pose and trajectory."""
from __future__ import annotations

import dataclasses
import math
import os
import re
import signal
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import yaml

from prior_slam.conversions.family import RCLPY, header
from prior_slam.conversions.grid import grid_to_msg
from prior_slam.conversions.pose import fill_pose
from prior_slam.conversions.scan import scan_to_msg
from prior_slam.conversions.slam_msgs import (compose, covariance3, covariance6, inverse,
                                              map_to_odom, region_markers)
from prior_slam.core.discrepancy import KIND_COLOURS, Region
from prior_slam.core.grid import GridSpec, cast_rays, occupancy_values
from prior_slam.core.scan import Scan
from prior_slam.errors import PoseError
from prior_slam.nodes.fastslam_node import OdomBuffer

RES = 0.05
T0 = 1_000_000_000_000  # 1000 s
DT = 200_000_000        # 0.2 s between scans


def _room() -> tuple[GridSpec, np.ndarray]:
    """A 6 m x 4 m room (walls 0.1 m thick) with a pillar, on a grid with a 0.5 m margin."""
    spec = GridSpec(RES, 140, 100, origin_x=-0.5, origin_y=-0.5)
    occ = np.zeros(spec.shape, bool)
    occ[10:12, 10:132] = occ[88:90, 10:132] = True
    occ[10:90, 10:12] = occ[10:90, 130:132] = True
    occ[40:50, 70:80] = True
    return spec, occ


def _path(n: int) -> list[tuple[float, float, float]]:
    """Along the room's south half, then turning north."""
    out = []
    for k in range(n):
        x = 1.0 + min(k, 20) * 0.1
        yaw = max(0, k - 20) * 0.15
        out.append((x, 1.0 + 0.02 * max(0, k - 20), yaw))
    return out


def _scan(spec: GridSpec, occ: np.ndarray, pose: tuple[float, float, float], stamp: int) -> Scan:
    angles = np.linspace(-math.pi, math.pi, 360, endpoint=False)
    ranges = cast_rays(occ, spec, pose[0], pose[1], angles + pose[2], max_range=8.0)
    return Scan(ranges=ranges.astype(np.float32), angle_min=-math.pi,
                angle_increment=2 * math.pi / 360, range_min=0.05, range_max=8.0,
                stamp_ns=stamp, frame_id='laser')


def _odom_msg(pose: tuple[float, float, float], stamp: int, q: tuple | None = None):
    msg = RCLPY.new('nav_msgs/msg/Odometry', header=header(RCLPY, stamp, 'odom'),
                    child_frame_id='base_link')
    fill_pose(msg.pose.pose, *pose)
    if q is not None:
        o = msg.pose.pose.orientation
        o.x, o.y, o.z, o.w = q
    return msg


class Feeder:
    """A test node publishing odometry and scans, and subscribing to the SLAM outputs."""

    def __init__(self, context, name: str = 'feeder') -> None:
        from geometry_msgs.msg import PoseWithCovarianceStamped
        from nav_msgs.msg import Odometry
        from rclpy.node import Node
        from rclpy.qos import qos_profile_sensor_data
        from sensor_msgs.msg import LaserScan

        self.node = Node(name, context=context)
        self.odom = self.node.create_publisher(Odometry, 'odom', 50)
        self.scan = self.node.create_publisher(LaserScan, 'scan', qos_profile_sensor_data)
        self.poses: list = []
        self.node.create_subscription(PoseWithCovarianceStamped, 'pose', self.poses.append,
                                      _latched())

    def send(self, spec, occ, pose, stamp, odom_pose=None) -> None:
        self.odom.publish(_odom_msg(odom_pose or pose, stamp))
        self.scan.publish(scan_to_msg(_scan(spec, occ, pose, stamp)))


def _latched():
    from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy

    return QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                      durability=DurabilityPolicy.TRANSIENT_LOCAL)


def _executor(context, *nodes):
    from rclpy.executors import SingleThreadedExecutor

    ex = SingleThreadedExecutor(context=context)
    for n in nodes:
        ex.add_node(n)
    return ex


def _slam_node(context, tmp_path: Path, **params):
    from rclpy.parameter import Parameter

    from prior_slam.nodes.fastslam_node import make_node

    values = {'particles': 8, 'map_update_interval': 0.2, 'output_dir': str(tmp_path / 'out'),
              'initial_pose': [1.0, 1.0, 0.0], 'minimum_travel_distance': 0.05,
              'minimum_travel_heading': 0.05, 'seed': 3}
    values.update(params)
    return make_node(context=context, parameter_overrides=[Parameter(k, value=v)
                                                           for k, v in values.items()])


def _connected(context, spin_until, tmp_path: Path, **params):
    """(fastslam node, feeder, executor), the feeder's odometry and scans matched."""
    slam = _slam_node(context, tmp_path, **params)
    feeder = Feeder(context)
    ex = _executor(context, slam, feeder.node)
    assert spin_until(ex, lambda: feeder.scan.get_subscription_count() > 0
                      and feeder.odom.get_subscription_count() > 0)
    return slam, feeder, ex


def _close(ex, *nodes) -> None:
    ex.shutdown()
    for n in nodes:
        n.destroy_node()


def _off_path(row: tuple[float, ...], k: int) -> float:
    """Distance (m) from a trajectory row (t, x, y, yaw) to the path's pose k."""
    truth = _path(60)[k]
    return math.hypot(row[1] - truth[0], row[2] - truth[1])


def _feed(ex, spin_until, feeder, slam, steps, spec, occ, start=0) -> None:
    for k in range(start, start + steps):
        pose = _path(60)[k]
        want = len(slam.trajectory) + 1
        feeder.send(spec, occ, pose, T0 + k * DT)
        assert spin_until(ex, lambda: len(slam.trajectory) >= want, 10.0), f'scan {k} not used'


def _drive_odometry_only(ex, spin_until, feeder, slam, steps, pose_of=None) -> None:
    """Odometry along _path (or ``pose_of(k)``) for ``steps`` steps and no scan, each message
    taken by the node before the next."""
    for k in range(steps):
        stamp = T0 + k * DT
        feeder.odom.publish(_odom_msg(pose_of(k) if pose_of else _path(60)[k], stamp))
        assert spin_until(ex, lambda: slam.odom.newest_ns == stamp)


# -- pure parts ------------------------------------------------------------------------------

def test_fault_log_throttles_and_counts_every_kind_for_the_end_of_the_run() -> None:
    from prior_slam.nodes.common import FaultLog

    lines = []

    class Logger:
        def warning(self, text): lines.append(text)
        error = info = debug = warning

    log = FaultLog(Logger(), interval=0.0)
    log.report('scan_future', 'scan dropped', 'warn')
    assert lines == ['scan dropped']
    log._interval = 3600.0                       # from now on everything is a repeat
    for _ in range(26):
        log.report('scan_future', 'scan dropped', 'warn')
    log.report('no_odom', 'waiting for odometry', 'info')
    assert len(lines) == 2                       # the repeats are not logged ...
    assert log.summary() == 'no_odom 1, scan_future 27'     # ... but counted for the end
    log._interval = 0.0
    log.report('scan_future', 'scan dropped', 'warn')
    assert lines[-1].startswith('scan dropped (26 more since the last report, ')


def test_odom_buffer_interpolates_the_pose_at_a_scan_stamp() -> None:
    buf = OdomBuffer(span_s=5.0)
    buf.add(0, (0.0, 0.0, 3.0))
    buf.add(100, (0.1, 0.2, -3.0))   # yaw wraps through pi
    raw, corrected = buf.lookup(25)
    assert raw[0] == pytest.approx(0.025) and raw[1] == pytest.approx(0.05)
    expected = 3.0 + 0.25 * (2 * math.pi - 6.0)   # a quarter of the short way round
    assert abs(math.atan2(math.sin(raw[2] - expected), math.cos(raw[2] - expected))) < 1e-9
    assert corrected == pytest.approx(raw)
    assert buf.lookup(101) is None   # newer than the newest odometry: wait for it
    with pytest.raises(PoseError, match='older than the odometry buffer'):
        buf.lookup(-1)


def test_odom_buffer_raises_when_time_goes_backwards_and_restarts_after_a_long_jump_back() -> None:
    buf = OdomBuffer(span_s=1.0)
    buf.add(2_000_000_000, (0.0, 0.0, 0.0))
    with pytest.raises(PoseError, match='backwards'):
        buf.add(1_500_000_000, (0.0, 0.0, 0.0))
    buf.add(100, (0.0, 0.0, 0.0))     # 2 s back: a restarted bag, start again
    assert buf.restarts == 1 and len(buf) == 1


def test_odom_buffer_absorbs_an_odometry_jump() -> None:
    buf = OdomBuffer(max_jump=0.5)
    buf.add(0, (0.0, 0.0, 0.0))
    buf.add(10, (0.1, 0.0, 0.0))
    with pytest.raises(PoseError, match='jumped'):
        buf.add(20, (5.0, 5.0, 1.0))
    after = (5.0 + 0.1 * math.cos(1.0), 5.0 + 0.1 * math.sin(1.0), 1.0)
    buf.add(30, after)               # 0.1 m forward along its heading after the jump
    raw, corrected = buf.lookup(30)
    assert raw == pytest.approx(after)
    assert corrected == pytest.approx((0.2, 0.0, 0.0), abs=1e-9)


def test_odom_buffer_takes_a_pause_in_the_odometry_for_driving_not_a_jump() -> None:
    # A base driver that stops publishing for 4 s while the robot drives 0.35 m/s and turns:
    # 1.4 m and 90 deg since the last message are motion, kept; the same in 20 ms is a jump.
    s = 1_000_000_000
    for gap_ns, jumped in ((4 * s, False), (s // 50, True)):
        buf = OdomBuffer(max_jump=1.0)
        buf.add(0, (0.0, 0.0, 0.0))
        if jumped:
            with pytest.raises(PoseError, match=r'jumped 1\.40 m / 90 deg in 0\.02 s'):
                buf.add(gap_ns, (1.4, 0.0, math.pi / 2))
            assert buf.lookup(gap_ns)[1] == pytest.approx((0.0, 0.0, 0.0), abs=1e-9)
        else:
            buf.add(gap_ns, (1.4, 0.0, math.pi / 2))
            assert buf.lookup(gap_ns)[1] == pytest.approx((1.4, 0.0, math.pi / 2))
            # ... but a scan inside those 4 s gets no pose: the turn may have come anywhere in
            # them, and a straight line through it would spread the turn over the gap
            assert buf.gap_ns == gap_ns
            from prior_slam.nodes.fastslam_node import OdomGapError
            with pytest.raises(OdomGapError, match=r'falls in a 4\.0 s gap'):
                buf.lookup(gap_ns // 2)
            buf.add(gap_ns + s // 50, (1.4, 0.01, math.pi / 2))
            assert buf.gap_ns == 0


def test_odom_buffer_gives_the_message_nearest_a_stamp_outside_it() -> None:
    buf = OdomBuffer(span_s=5.0)
    assert buf.nearest(0) is None
    buf.add(100, (1.0, 0.0, 0.0))
    buf.add(200, (2.0, 0.0, 0.0))
    assert buf.nearest(10)[0] == (1.0, 0.0, 0.0)      # before the odometry began
    assert buf.nearest(190)[1] == pytest.approx((2.0, 0.0, 0.0))


def test_odom_buffer_keeps_only_its_span() -> None:
    buf = OdomBuffer(span_s=1.0)
    for k in range(50):
        buf.add(k * 100_000_000, (k * 0.01, 0.0, 0.0))
    assert buf.oldest_ns >= buf.newest_ns - 1_100_000_000
    with pytest.raises(PoseError):
        buf.lookup(0)


def test_odom_buffer_of_the_next_timeline_keeps_what_came_before_the_scans_reach_it() -> None:
    # The new pass's odometry waits aside while the old pass's last scans are mapped: its first
    # messages must still be there when the scans jump back, however long that took.
    buf = OdomBuffer(span_s=1.0)
    with pytest.raises(PoseError):                 # absorbed: the buffer gets an offset
        for k, x in enumerate((0.0, 5.0)):
            buf.add(100 * 10**9 + k * 10**8, (x, 0.0, 0.0))
    assert buf.restarted_by(90 * 10**9) and not buf.restarted_by(100 * 10**9 - 5 * 10**8)
    nxt = buf.next_timeline()
    for k in range(50):                            # 5 s of it, past the 1 s span
        nxt.add(10 * 10**9 + k * 10**8, (k * 0.01, 0.0, 0.0))
    assert nxt.oldest_ns == 10 * 10**9 and nxt.restarts == 1
    assert nxt.lookup(10 * 10**9)[1] == pytest.approx((-5.0, 0.0, 0.0))   # buf's offset kept
    nxt.holds = False                              # followed: its span again
    nxt.add(15 * 10**9, (0.5, 0.0, 0.0))
    assert nxt.oldest_ns >= 14 * 10**9 - 10**8

def test_path_msg_thins_a_long_path_evenly_along_it_and_keeps_both_ends() -> None:
    from prior_slam.conversions.slam_msgs import path_msg

    # 20 000 poses: a 10 s stop at the start (300 poses in one place), then 100 m straight
    t = np.arange(20_000) / 30.0
    x = np.concatenate([np.zeros(300), np.linspace(0.0, 100.0, 19_700)])
    rows = np.column_stack([t, x, np.zeros_like(x), np.zeros_like(x)])
    msg = path_msg(rows, 'map', 5, max_poses=1000)
    xs = np.array([p.pose.position.x for p in msg.poses])
    assert 900 <= len(xs) <= 1000
    assert xs[0] == 0.0 and xs[-1] == 100.0
    assert msg.poses[-1].header.stamp.sec == int(t[-1])
    assert np.all(np.diff(xs) > 0.05) and np.diff(xs).max() < 0.15    # even, no pile at the stop
    short = path_msg(rows[:50], 'map', 5, max_poses=1000)
    assert len(short.poses) == 50                                   # short paths whole


def test_slam_msgs_map_to_odom_makes_map_odom_base_equal_the_estimate() -> None:
    est, odom = (2.0, -1.0, 0.7), (0.4, 0.3, -0.2)
    m2o = map_to_odom(est, odom)
    assert compose(m2o, odom) == pytest.approx(est)
    assert compose(inverse(est), est) == pytest.approx((0.0, 0.0, 0.0), abs=1e-12)


def test_slam_msgs_covariance_round_trips_through_the_6x6_layout() -> None:
    c = np.array([[0.1, 0.01, 0.002], [0.01, 0.2, 0.003], [0.002, 0.003, 0.05]])
    c6 = covariance6(c).reshape(6, 6)
    assert c6[0, 0] == 0.1 and c6[1, 1] == 0.2 and c6[5, 5] == 0.05 and c6[0, 5] == 0.002
    assert c6[2, 2] == 0.0 and c6[3, 3] == 0.0
    np.testing.assert_array_equal(covariance3(c6.reshape(36)), c)


def test_region_markers_hold_a_box_and_a_label_per_region() -> None:
    r = Region(id=2, kind='missing', cells=40, area=0.1, centroid=(1.0, 2.0),
               bbox=(0.5, 1.5, 1.5, 2.5), evidence=6.0, observations=4.0, confidence=0.97)
    msg = region_markers([r], 'map', T0, KIND_COLOURS)
    assert [m.action for m in msg.markers] == [3, 0, 0]
    box, text = msg.markers[1], msg.markers[2]
    assert box.type == 1 and box.id == 4 and box.scale.x == pytest.approx(1.0)
    assert (box.pose.position.x, box.pose.position.y) == pytest.approx((1.0, 2.0))
    assert text.type == 9 and text.id == 5 and text.text.startswith('#2 missing')
    assert box.header.frame_id == 'map'


# -- over DDS --------------------------------------------------------------------------------

@pytest.mark.dds
def test_fastslam_node_turns_odometry_and_scans_into_map_pose_and_trajectory(
        ros_context, spin_until, tmp_path) -> None:
    from geometry_msgs.msg import PoseArray, TransformStamped
    from nav_msgs.msg import OccupancyGrid, Path as PathMsg
    from rclpy.node import Node
    from std_srvs.srv import Trigger

    from prior_slam.io.mapio import load_map
    from prior_slam.io.trajectory import read_tum

    spec, occ = _room()
    slam = _slam_node(ros_context, tmp_path)
    feeder = Feeder(ros_context)
    got: dict[str, list] = {'particles': [], 'm2o': []}
    feeder.node.create_subscription(PoseArray, 'particles', got['particles'].append, 10)
    feeder.node.create_subscription(TransformStamped, 'map_to_odom', got['m2o'].append, 10)
    ex = _executor(ros_context, slam, feeder.node)
    try:
        assert spin_until(ex, lambda: feeder.odom.get_subscription_count() > 0
                          and feeder.scan.get_subscription_count() > 0)
        _feed(ex, spin_until, feeder, slam, 30, spec, occ)
        truth = _path(60)[29]
        est = slam.trajectory[-1]
        assert math.hypot(est[1] - truth[0], est[2] - truth[1]) < 0.1
        assert spin_until(ex, lambda: len(feeder.poses) > 0 and len(got['particles']) > 0
                          and len(got['m2o']) > 0)
        pose = feeder.poses[-1]
        assert pose.header.frame_id == 'map'
        assert len(got['particles'][-1].poses) == 8
        m2o = got['m2o'][-1]
        assert (m2o.header.frame_id, m2o.child_frame_id) == ('map', 'odom')

        # A subscriber that joins late still gets the map (transient_local).
        late = Node('late', context=ros_context)
        maps: dict[str, list] = {'map': [], 'prob': [], 'traj': []}
        late.create_subscription(OccupancyGrid, 'map', maps['map'].append, _latched())
        late.create_subscription(OccupancyGrid, 'map_probability', maps['prob'].append,
                                 _latched())
        late.create_subscription(PathMsg, 'trajectory', maps['traj'].append, _latched())
        ex.add_node(late)
        assert spin_until(ex, lambda: all(maps.values()))
        m = maps['map'][-1]
        assert m.header.frame_id == 'map'
        data = np.asarray(m.data, dtype=np.int8).reshape(m.info.height, m.info.width)
        assert set(np.unique(data).tolist()) <= {-1, 0, 100}
        # The room's walls the robot saw are occupied where they are, the floor free.
        mspec = GridSpec(m.info.resolution, m.info.width, m.info.height,
                         m.info.origin.position.x, m.info.origin.position.y)
        r, c = mspec.world_to_cell(np.array([3.0, 3.0, 2.0]), np.array([0.08, 1.0, 2.0]))
        assert data[r[0], c[0]] == 100 and data[r[1], c[1]] == 0 and data[r[2], c[2]] == 0
        prob = np.asarray(maps['prob'][-1].data, dtype=np.int8)
        assert len(np.unique(prob)) > 3   # graded
        # The trajectory is republished at the map interval, with every scan's pose.
        assert spin_until(ex, lambda: len(maps['traj'][-1].poses) == len(slam.trajectory) == 30)
        assert maps['traj'][-1].poses[-1].header.stamp.sec == (T0 + 29 * DT) // 10**9

        # save_map writes map, probability map, trajectory and the last pose.
        client = late.create_client(Trigger, 'save_map')
        assert spin_until(ex, client.service_is_ready)
        future = client.call_async(Trigger.Request())
        assert spin_until(ex, future.done)
        assert future.result().success, future.result().message
        out = tmp_path / 'out'
        assert load_map(out / 'map.yaml').data.shape == load_map(
            out / 'map_probability.yaml').data.shape
        assert len(read_tum(out / 'trajectory.tum')) == len(slam.trajectory)
        last = yaml.safe_load((out / 'last_pose.yaml').read_text())
        assert last['x'] == pytest.approx(slam.trajectory[-1][1])
    finally:
        ex.shutdown()
        slam.destroy_node()
        feeder.node.destroy_node()


@pytest.mark.dds
def test_fastslam_node_survives_bad_messages_and_keeps_processing(
        ros_context, spin_until, tmp_path) -> None:
    spec, occ = _room()
    slam, feeder, ex = _connected(ros_context, spin_until, tmp_path)
    try:
        _feed(ex, spin_until, feeder, slam, 5, spec, occ)
        n = len(slam.trajectory)
        stamp = T0 + 5 * DT
        good = _scan(spec, occ, _path(60)[5], stamp)
        bad_scans = [
            Scan(np.full(360, np.nan, np.float32), good.angle_min, good.angle_increment,
                 0.05, 8.0, stamp, 'laser'),                               # all NaN
            Scan(good.ranges, good.angle_min, good.angle_increment, 0.05, 8.0,
                 T0 + 2 * DT, 'laser'),                                    # time going back
            Scan(good.ranges, good.angle_min, good.angle_increment, 0.05, 8.0,
                 stamp + 60 * 1_000_000_000, 'laser'),                     # far in the future
        ]
        feeder.odom.publish(_odom_msg(_path(60)[5], stamp, q=(0.0, 0.0, 0.9, 0.9)))  # non-unit
        feeder.odom.publish(_odom_msg(_path(60)[5], T0 + DT))              # time going back
        feeder.odom.publish(_odom_msg(_path(60)[5], stamp))
        for s in bad_scans:
            feeder.scan.publish(scan_to_msg(s))
        empty = scan_to_msg(good)
        empty.ranges = []
        feeder.scan.publish(empty)                                         # empty scan
        half_nan = good.ranges.copy()
        half_nan[::2] = np.nan
        kinds = ('scan', 'scan_time', 'scan_future', 'odom')
        assert spin_until(ex, lambda: all(slam.faults.counts.get(k, 0) > 0 for k in kinds)), \
            slam.faults.counts
        assert len(slam.trajectory) == n
        # A scan with some NaN ranges (REP 117: no data) is used, and so are later valid ones.
        feeder.scan.publish(scan_to_msg(Scan(half_nan, good.angle_min, good.angle_increment,
                                             0.05, 8.0, stamp, 'laser')))
        assert spin_until(ex, lambda: len(slam.trajectory) == n + 1)
        # An odometry jump is reported and does not teleport the estimate.
        k = 6
        jump = (_path(60)[k][0] + 30.0, _path(60)[k][1], _path(60)[k][2])
        feeder.odom.publish(_odom_msg(jump, T0 + k * DT - DT // 2))
        feeder.send(spec, occ, _path(60)[k], T0 + k * DT,
                    odom_pose=(jump[0] + 0.1, jump[1], jump[2]))
        assert spin_until(ex, lambda: len(slam.trajectory) == n + 2)
        assert slam.faults.counts.get('odom', 0) >= 2
        est = slam.trajectory[-1]
        assert abs(est[1] - _path(60)[k][0]) < 0.5
        _feed(ex, spin_until, feeder, slam, 3, spec, occ, start=8)
        # Odometry runs on for 7 s without scans; a scan stamped before its 5 s buffer is old.
        last = T0 + 10 * DT
        for j in range(1, 15):
            feeder.odom.publish(_odom_msg(_path(60)[10], last + j * 500_000_000))
        assert spin_until(ex, lambda: slam.odom.newest_ns == last + 14 * 500_000_000)
        late_scan = _scan(spec, occ, _path(60)[10], last + 100_000_000)
        feeder.scan.publish(scan_to_msg(late_scan))
        assert spin_until(ex, lambda: slam.faults.counts.get('scan_old', 0) > 0)
        assert len(slam.trajectory) == n + 5
    finally:
        ex.shutdown()
        slam.destroy_node()
        feeder.node.destroy_node()


def _prior_msg(spec: GridSpec, occ: np.ndarray):
    p = np.where(occ, 0.8, 0.1)
    return grid_to_msg(occupancy_values(p), spec, 'map')


@pytest.mark.dds
def test_fastslam_node_picks_up_a_transient_local_prior_and_publishes_its_discrepancy(
        ros_context, spin_until, tmp_path) -> None:
    from nav_msgs.msg import OccupancyGrid
    from rclpy.node import Node
    from visualization_msgs.msg import MarkerArray

    spec, occ = _room()
    drawn = occ.copy()
    drawn[20:80, 100:102] = True    # the drawing has a wall across the room that is not there
    prior_node = Node('prior_pub', context=ros_context)
    pub = prior_node.create_publisher(OccupancyGrid, 'prior_map', _latched())
    pub.publish(_prior_msg(spec, drawn))   # published BEFORE the SLAM node exists
    slam = _slam_node(ros_context, tmp_path, wait_for_prior=True,
                      **{'discrepancy.min_observations': 2})
    feeder = Feeder(ros_context)
    got: dict[str, list] = {'disc': [], 'regions': []}
    feeder.node.create_subscription(OccupancyGrid, 'prior_discrepancy', got['disc'].append,
                                    _latched())
    feeder.node.create_subscription(MarkerArray, 'prior_discrepancy_regions',
                                    got['regions'].append, _latched())
    ex = _executor(ros_context, slam, feeder.node, prior_node)
    try:
        assert spin_until(ex, lambda: slam.prior is not None)
        assert spin_until(ex, lambda: feeder.scan.get_subscription_count() > 0
                          and feeder.odom.get_subscription_count() > 0)
        _feed(ex, spin_until, feeder, slam, 20, spec, occ)
        # The map is the prior's grid: same origin and resolution.
        assert slam.slam.map.spec.resolution == RES
        assert spin_until(ex, lambda: got['regions'] and any(
            m.text.split()[1:2] == ['missing'] for m in got['regions'][-1].markers if m.type == 9))
        d = got['disc'][-1]
        assert d.header.frame_id == 'map'
        data = np.asarray(d.data, np.int8).reshape(d.info.height, d.info.width)
        assert set(np.unique(data).tolist()) <= {-1, 0, 1, 50, 100}
        dspec = GridSpec(d.info.resolution, d.info.width, d.info.height,
                         d.info.origin.position.x, d.info.origin.position.y)
        r, c = dspec.world_to_cell(np.array([4.55]), np.array([1.0]))
        assert data[r[0], c[0]] == 50     # the phantom wall, seen through, is 'missing'
        assert _off_path(slam.trajectory[-1], 19) < 0.1
        assert slam.prior_fit == 'fits'   # one wall too many: the drawing still fits
    finally:
        _close(ex, slam, feeder.node, prior_node)


@pytest.mark.dds
def test_fastslam_node_publishes_no_discrepancy_with_an_uninformative_prior(
        ros_context, spin_until, tmp_path) -> None:
    """A prior that draws nothing has nothing to differ from: the map is published, the
    discrepancy grid (every cell 'no prior') and its regions are not."""
    from nav_msgs.msg import OccupancyGrid
    from rclpy.node import Node
    from visualization_msgs.msg import MarkerArray

    spec, occ = _room()
    prior_node = Node('prior_pub', context=ros_context)
    pub = prior_node.create_publisher(OccupancyGrid, 'prior_map', _latched())
    pub.publish(grid_to_msg(np.full(spec.shape, -1, np.int8), spec, 'map'))
    slam = _slam_node(ros_context, tmp_path, wait_for_prior=True)
    feeder = Feeder(ros_context)
    got: dict[str, list] = {'map': [], 'disc': [], 'regions': []}
    feeder.node.create_subscription(OccupancyGrid, 'map', got['map'].append, _latched())
    feeder.node.create_subscription(OccupancyGrid, 'prior_discrepancy', got['disc'].append,
                                    _latched())
    feeder.node.create_subscription(MarkerArray, 'prior_discrepancy_regions',
                                    got['regions'].append, _latched())
    ex = _executor(ros_context, slam, feeder.node, prior_node)
    try:
        assert spin_until(ex, lambda: slam.prior is not None)
        assert spin_until(ex, lambda: feeder.scan.get_subscription_count() > 0
                          and feeder.odom.get_subscription_count() > 0)
        _feed(ex, spin_until, feeder, slam, 8, spec, occ)
        # Two maps heard, at two publish periods: the discrepancy would have come with them.
        # A latched reader keeps the last map only, so under load two publications in a row
        # can arrive as one: the robot drives on until a second one is heard.
        k = 8
        while len(got['map']) < 2 and k < 30:
            _feed(ex, spin_until, feeder, slam, 1, spec, occ, start=k)
            spin_until(ex, lambda: len(got['map']) >= 2, 1.0)
            k += 1
        assert len(got['map']) >= 2
        assert got['disc'] == [] and got['regions'] == []
        assert slam._said_no_discrepancy              # and it said why, once
    finally:
        _close(ex, slam, feeder.node, prior_node)


@pytest.mark.dds
def test_fastslam_node_warns_when_the_first_scans_miss_the_priors_walls(
        ros_context, spin_until, tmp_path) -> None:
    from nav_msgs.msg import OccupancyGrid
    from rclpy.node import Node

    spec, occ = _room()
    off = np.roll(occ, (14, 14), axis=(0, 1))       # the drawing placed 0.7 m, 0.7 m off
    prior_node = Node('prior_pub', context=ros_context)
    pub = prior_node.create_publisher(OccupancyGrid, 'prior_map', _latched())
    pub.publish(_prior_msg(spec, off))
    slam = _slam_node(ros_context, tmp_path, wait_for_prior=True)
    feeder = Feeder(ros_context)
    ex = _executor(ros_context, slam, feeder.node, prior_node)
    try:
        assert spin_until(ex, lambda: slam.prior is not None)
        assert spin_until(ex, lambda: feeder.scan.get_subscription_count() > 0
                          and feeder.odom.get_subscription_count() > 0)
        _feed(ex, spin_until, feeder, slam, 6, spec, occ)
        assert slam.prior_fit is not None and slam.prior_fit.startswith('only '), slam.prior_fit
        assert 'prior-slam register' in slam.prior_fit
    finally:
        _close(ex, slam, feeder.node, prior_node)


@pytest.mark.dds
def test_fastslam_node_starts_where_the_odometry_took_the_robot_while_it_waited_for_the_prior(
        ros_context, spin_until, tmp_path) -> None:
    # initial_pose is the robot's pose at the first scan. Scans that come before the prior are
    # dropped, but the robot keeps moving: the filter must start 1 m further on, where the
    # odometry says it is, not at initial_pose (further than scan matching reaches).
    from nav_msgs.msg import OccupancyGrid
    from rclpy.node import Node

    spec, occ = _room()
    slam = _slam_node(ros_context, tmp_path, wait_for_prior=True)
    feeder = Feeder(ros_context)
    prior_node = Node('late_prior', context=ros_context)
    pub = prior_node.create_publisher(OccupancyGrid, 'prior_map', _latched())
    ex = _executor(ros_context, slam, feeder.node, prior_node)
    try:
        assert spin_until(ex, lambda: feeder.scan.get_subscription_count() > 0
                          and feeder.odom.get_subscription_count() > 0)
        for k in range(10):                              # 1 m along x, no prior yet
            feeder.send(spec, occ, _path(60)[k], T0 + k * DT)
            assert spin_until(ex, lambda: slam.faults.counts.get('no_prior', 0) > k, 10.0)
        assert slam.slam is None and not slam.trajectory
        pub.publish(_prior_msg(spec, occ))
        assert spin_until(ex, lambda: slam.prior is not None)
        _feed(ex, spin_until, feeder, slam, 5, spec, occ, start=10)
        assert _off_path(slam.trajectory[0], 10) < 0.1
        assert _off_path(slam.trajectory[-1], 14) < 0.1
    finally:
        _close(ex, slam, feeder.node, prior_node)


@pytest.mark.dds
def test_fastslam_node_told_to_subscribe_the_scans_only_once_the_prior_has_come(
        ros_context, spin_until, tmp_path) -> None:
    # A replayed bag's player waits for the chain's subscribers (depth_to_scan_node subscribes
    # the images once the scans have a reader): with no scan reader before the prior, it waits
    # for the prior too, and no scan is dropped for want of it.
    from nav_msgs.msg import OccupancyGrid
    from rclpy.node import Node

    spec, occ = _room()
    slam = _slam_node(ros_context, tmp_path, wait_for_prior=True,
                      subscribe_scans_after_prior=True)
    prior_node = Node('late_prior', context=ros_context)
    pub = prior_node.create_publisher(OccupancyGrid, 'prior_map', _latched())
    ex = _executor(ros_context, slam, prior_node)
    try:
        topics = [s.topic_name for s in slam.subscriptions]
        assert '/odom' in topics and '/scan' not in topics
        pub.publish(_prior_msg(spec, occ))
        assert spin_until(ex, lambda: slam.prior is not None)
        assert '/scan' in [s.topic_name for s in slam.subscriptions]
    finally:
        _close(ex, slam, prior_node)


@pytest.mark.dds
def test_fastslam_node_anchors_initial_pose_at_the_first_scan_even_when_it_was_dropped(
        ros_context, spin_until, tmp_path) -> None:
    # initial_pose is the robot's pose at the first scan the node received. Scans that run
    # ahead of the odometry for longer than transform_timeout are dropped, but the robot
    # drives on: the filter must start 1 m further on, where the odometry has taken it since
    # that first scan, not at initial_pose (further than scan matching reaches).
    from rclpy.parameter import Parameter

    spec, occ = _room()
    slam, feeder, ex = _connected(ros_context, spin_until, tmp_path, transform_timeout=0.0)
    try:
        feeder.odom.publish(_odom_msg(_path(60)[0], T0 - DT))
        assert spin_until(ex, lambda: slam.odom.newest_ns == T0 - DT)
        for k in range(10):                     # 1 m along x, each scan before its odometry
            stamp = T0 + k * DT
            feeder.scan.publish(scan_to_msg(_scan(spec, occ, _path(60)[k], stamp)))
            assert spin_until(ex, lambda: slam.faults.counts.get('scan_future', 0) > k)
            feeder.odom.publish(_odom_msg(_path(60)[k], stamp))
            assert spin_until(ex, lambda: slam.odom.newest_ns == stamp)
        assert slam.slam is None and not slam.trajectory
        assert slam.set_parameters([Parameter('transform_timeout', value=5.0)])[0].successful
        _feed(ex, spin_until, feeder, slam, 5, spec, occ, start=10)
        assert _off_path(slam.trajectory[0], 10) < 0.1, slam.trajectory[0]
        assert _off_path(slam.trajectory[-1], 14) < 0.1, slam.trajectory[-1]
    finally:
        _close(ex, slam, feeder.node)


@pytest.mark.dds
def test_fastslam_node_anchors_initial_pose_at_the_first_odometry_when_it_comes_before_a_scan(
        ros_context, spin_until, tmp_path) -> None:
    # initial_pose is the robot's pose when the node first hears of it. The odometry runs for
    # 1 m before any scan comes (the first scans lost on the way, or a camera that comes up
    # after the base): the filter must start where the odometry has taken the robot since its
    # first message, not at initial_pose at the first scan (further than scan matching reaches).
    spec, occ = _room()
    slam, feeder, ex = _connected(ros_context, spin_until, tmp_path)
    try:
        _drive_odometry_only(ex, spin_until, feeder, slam, 10)
        assert slam.slam is None and not slam.trajectory
        _feed(ex, spin_until, feeder, slam, 5, spec, occ, start=10)
        assert _off_path(slam.trajectory[0], 10) < 0.1, slam.trajectory[0]
        assert _off_path(slam.trajectory[-1], 14) < 0.1, slam.trajectory[-1]
    finally:
        _close(ex, slam, feeder.node)


@pytest.mark.dds
def test_fastslam_node_anchors_the_start_in_the_odometry_as_it_absorbed_a_jump(
        ros_context, spin_until, tmp_path) -> None:
    # The odometry jumps (a base driver restarted elsewhere) and the node absorbs the jump:
    # scans look their poses up in the corrected odometry. An initial pose set after it (RViz,
    # before the first scan) is anchored on the next message: in the corrected odometry too,
    # or the start lands as far off as the jump.
    from geometry_msgs.msg import PoseWithCovarianceStamped

    from prior_slam.core.fastslam import compose, inverse

    spec, occ = _room()
    slam, feeder, ex = _connected(ros_context, spin_until, tmp_path)
    jump = (6.0, -4.0, 2.0)

    def raw(k: int) -> tuple[float, float, float]:      # the same drive, seen from the jump
        return tuple(compose(jump, compose(inverse(_path(60)[0]), _path(60)[k])))

    try:
        pub = feeder.node.create_publisher(PoseWithCovarianceStamped, 'initialpose', 10)
        assert spin_until(ex, lambda: pub.get_subscription_count() > 0)
        feeder.odom.publish(_odom_msg(_path(60)[0], T0 - 2 * DT))
        assert spin_until(ex, lambda: slam.odom.newest_ns == T0 - 2 * DT)
        feeder.odom.publish(_odom_msg(jump, T0 - DT))
        assert spin_until(ex, lambda: slam.odom.newest_ns == T0 - DT)
        msg = PoseWithCovarianceStamped()
        msg.header.frame_id = 'map'
        fill_pose(msg.pose.pose, *_path(60)[0])
        pub.publish(msg)
        assert spin_until(ex, lambda: slam.start_odom is None)
        _drive_odometry_only(ex, spin_until, feeder, slam, 10, raw)
        for k in range(10, 15):
            want = len(slam.trajectory) + 1
            feeder.send(spec, occ, _path(60)[k], T0 + k * DT, odom_pose=raw(k))
            assert spin_until(ex, lambda: len(slam.trajectory) >= want, 10.0), k
        assert _off_path(slam.trajectory[0], 10) < 0.1, slam.trajectory[0]
    finally:
        _close(ex, slam, feeder.node)


@pytest.mark.dds
def test_fastslam_node_gives_a_late_volatile_subscriber_the_map_of_a_robot_standing_still(
        ros_context, spin_until, tmp_path) -> None:
    # The map is sent when it changes; a subscriber that is not transient_local and joins
    # once the robot stands still must still get it within a map period, and an unchanged map
    # is not sent again to no one new.
    from nav_msgs.msg import OccupancyGrid, Path as PathMsg
    from rclpy.node import Node
    from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy

    spec, occ = _room()
    slam, feeder, ex = _connected(ros_context, spin_until, tmp_path)   # 0.2 s map period
    late = Node('late_volatile', context=ros_context)
    try:
        _feed(ex, spin_until, feeder, slam, 5, spec, occ)
        assert spin_until(ex, lambda: slam.map_version_published == getattr(
            slam.full_map(), 'version', len(slam.trajectory)))        # the last map is out
        volatile = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                              durability=DurabilityPolicy.VOLATILE)
        maps: list = []
        paths: list = []
        late.create_subscription(OccupancyGrid, 'map', maps.append, volatile)
        late.create_subscription(PathMsg, 'trajectory', paths.append, volatile)
        ex.add_node(late)
        assert spin_until(ex, lambda: bool(maps) and bool(paths), 5.0), (len(maps), len(paths))
        assert maps[0].info.width > 0 and len(paths[0].poses) == 5
        # no one new and nothing new: not sent again (ten map periods)
        assert not spin_until(ex, lambda: len(maps) > 1, 2.0), len(maps)
    finally:
        _close(ex, slam, feeder.node, late)


@pytest.mark.dds
def test_fastslam_node_gives_the_map_to_a_viewer_that_subscribes_again(
        ros_context, spin_until, tmp_path) -> None:
    # A viewer that drops its volatile subscription and makes a new one at once (as a tool
    # re-subscribing does) leaves the subscriber count as it was: the new subscription must
    # still get the map of a robot standing still within a map period.
    from nav_msgs.msg import OccupancyGrid
    from rclpy.node import Node
    from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy

    spec, occ = _room()
    slam, feeder, ex = _connected(ros_context, spin_until, tmp_path)   # 0.2 s map period
    viewer = Node('viewer', context=ros_context)
    try:
        _feed(ex, spin_until, feeder, slam, 5, spec, occ)
        volatile = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                              durability=DurabilityPolicy.VOLATILE)
        first: list = []
        sub = viewer.create_subscription(OccupancyGrid, 'map', first.append, volatile)
        ex.add_node(viewer)
        assert spin_until(ex, lambda: bool(first), 5.0)
        # nothing new for a while: the map stays as it is
        assert not spin_until(ex, lambda: len(first) > 1, 1.0), len(first)
        again: list = []
        viewer.destroy_subscription(sub)
        viewer.create_subscription(OccupancyGrid, 'map', again.append, volatile)
        assert spin_until(ex, lambda: bool(again), 5.0), 'no map after subscribing again'
        assert again[0].info.width > 0
    finally:
        _close(ex, slam, feeder.node, viewer)


@pytest.mark.dds
def test_fastslam_node_refuses_an_out_of_range_parameter(ros_context, tmp_path) -> None:
    from rclpy.exceptions import InvalidParameterValueException
    from rclpy.parameter import Parameter

    with pytest.raises(InvalidParameterValueException):
        _slam_node(ros_context, tmp_path, particles=0)
    slam = _slam_node(ros_context, tmp_path)
    try:
        bad = slam.set_parameters([Parameter('map_update_interval', value=-1.0)])[0]
        assert not bad.successful
        assert slam.get_parameter('map_update_interval').value == 0.2
        ro = slam.set_parameters([Parameter('particles', value=50)])[0]
        assert not ro.successful
        ok = slam.set_parameters([Parameter('discrepancy.min_region_area', value=0.5)])[0]
        assert ok.successful and slam.discrepancy_config.min_region_area == 0.5
        ok = slam.set_parameters([Parameter('map_update_interval', value=1.0)])[0]
        assert ok.successful and slam.map_timer.timer_period_ns == 1_000_000_000
    finally:
        slam.destroy_node()


def _node_cmd(*params: str) -> list[str]:
    cmd = [sys.executable, '-m', 'prior_slam.nodes.fastslam_node', '--ros-args']
    for p in params:
        cmd += ['-p', p]
    return cmd


@pytest.mark.dds
def test_fastslam_node_exits_with_one_line_on_a_bad_parameter(tmp_path) -> None:
    proc = subprocess.run(_node_cmd('particles:=0', f'output_dir:={tmp_path}'),
                          capture_output=True, text=True, timeout=60)
    assert proc.returncode == 2
    lines = [ln for ln in proc.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1 and 'particles' in lines[0]


@pytest.mark.dds
def test_fastslam_node_saves_the_map_on_sigint(ros_context, spin_until, tmp_path) -> None:
    from prior_slam.io.mapio import load_map, load_map_state
    from prior_slam.io.trajectory import read_tum

    out = tmp_path / 'run'
    proc = subprocess.Popen(
        _node_cmd('particles:=5', f'output_dir:={out}', 'initial_pose:=[1.0, 1.0, 0.0]',
                  'minimum_travel_distance:=0.05', 'map_update_interval:=0.5'),
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=dict(os.environ))
    spec, occ = _room()
    feeder = Feeder(ros_context)
    ex = _executor(ros_context, feeder.node)
    try:
        assert spin_until(ex, lambda: feeder.scan.get_subscription_count() > 0
                          and feeder.odom.get_subscription_count() > 0, 30.0)
        for k in range(8):
            def used(k=k) -> bool:
                return len(feeder.poses) > 0 and (feeder.poses[-1].header.stamp.sec * 10**9
                                                  + feeder.poses[-1].header.stamp.nanosec
                                                  == T0 + k * DT)
            # Discovery is asymmetric: the first messages may go out before the node's
            # subscriptions match, so resend (a repeated stamp is dropped by the node).
            for _ in range(10):
                feeder.send(spec, occ, _path(60)[k], T0 + k * DT)
                if spin_until(ex, used, 2.0):
                    break
            assert used(), f'scan {k} not used'
        proc.send_signal(signal.SIGINT)
        _, err = proc.communicate(timeout=30)
        assert proc.returncode == 0, err
        assert 'map saved' in err
        # every scan that came counts, the resent ones (dropped as repeats) too
        found = re.search(r'\(8 poses from (\d+) scans received\)', err)
        assert found and int(found.group(1)) >= 8, err
        m = load_map(out / 'map.yaml')
        assert (m.data == 100).any() and (m.data == 0).any()
        assert len(read_tum(out / 'trajectory.tum')) == 8
        state = load_map_state(out / 'map_state.npz')
        assert state.spec == m.spec and state.counts.max() >= 1
        assert (out / 'last_pose.yaml').is_file()
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
        ex.shutdown()
        feeder.node.destroy_node()


@pytest.mark.dds
def test_fastslam_node_refuses_to_start_over_an_existing_map(tmp_path) -> None:
    (tmp_path / 'map.yaml').write_text('image: map.pgm\n')
    proc = subprocess.run(_node_cmd(f'output_dir:={tmp_path}'), capture_output=True, text=True,
                          timeout=60)
    assert proc.returncode == 2 and 'overwrite' in proc.stderr
    assert (tmp_path / 'map.yaml').read_text() == 'image: map.pgm\n'


@pytest.mark.dds
def test_fastslam_node_warns_when_scans_need_a_mounting_it_cannot_look_up(
        ros_context, tmp_path, capfd) -> None:
    # Without tf2 (as here) the mounting is the sensor_pose parameter: scans in a frame of
    # their own with sensor_pose left at its default are said to be taken at the origin.
    from prior_slam.nodes import fastslam_node

    if fastslam_node.tf2_ros is not None:      # pragma: no cover - a full ROS 2 install
        pytest.skip('tf2_ros is importable: the node looks the mounting up instead')
    for frame, params, warned in (('base_link', {}, False), ('rplidar_link', {}, True),
                                  ('rplidar_link', {'sensor_pose': [0.0, 0.0, 1.5708]}, False)):
        slam = _slam_node(ros_context, tmp_path, **params)
        try:
            capfd.readouterr()
            slam._sensor_pose(frame)
            err = capfd.readouterr().err
            assert ("'rplidar_link'" in err and 'sensor_pose' in err) == warned, (frame, err)
        finally:
            slam.destroy_node()


@pytest.mark.dds
def test_fastslam_node_takes_the_odometrys_child_frame_for_the_robots_base(
        ros_context, spin_until, tmp_path, capfd) -> None:
    # A base whose odometry tracks 'chassis' and a driver that stamps its scans 'chassis':
    # they need no mounting. Scans in another frame are placed on the odometry's 'chassis'.
    from prior_slam.nodes import fastslam_node

    if fastslam_node.tf2_ros is not None:      # pragma: no cover - a full ROS 2 install
        pytest.skip('tf2_ros is importable: the node looks the mounting up instead')
    spec, occ = _room()
    for k, (scan_frame, warned) in enumerate((('chassis', False), ('laser', True))):
        slam, feeder, ex = _connected(ros_context, spin_until, tmp_path,
                                      output_dir=str(tmp_path / f'out{k}'))
        try:
            capfd.readouterr()
            pose, stamp = _path(60)[0], T0
            odom = _odom_msg(pose, stamp)
            odom.child_frame_id = 'chassis'
            scan = dataclasses.replace(_scan(spec, occ, pose, stamp), frame_id=scan_frame)
            feeder.odom.publish(odom)
            feeder.scan.publish(scan_to_msg(scan))
            assert spin_until(ex, lambda: len(slam.trajectory) >= 1)
            err = capfd.readouterr().err
            assert ('scans are in frame' in err) == warned, (scan_frame, err)
            if warned:
                assert "frame 'laser', not 'chassis'" in err and "in 'chassis'" in err, err
        finally:
            _close(ex, slam, feeder.node)


@pytest.mark.dds
def test_fastslam_node_keeps_the_odometry_that_came_while_it_was_busy(
        ros_context, spin_until, tmp_path) -> None:
    # A 100 Hz base during a one-second update (or a bag replayed fast): the odometry piles up
    # until the node spins again, and what DDS did not keep is a hole the scans fall into.
    from nav_msgs.msg import Odometry
    from rclpy.node import Node

    slam = _slam_node(ros_context, tmp_path, odom_buffer_duration=10.0)
    pub_node = Node('fast_base', context=ros_context)
    pub = pub_node.create_publisher(Odometry, 'odom', 1000)
    ex = _executor(ros_context, slam, pub_node)
    try:
        assert spin_until(ex, lambda: pub.get_subscription_count() > 0)
        for k in range(400):                  # 4 s of odometry, the node not spinning
            pub.publish(_odom_msg((1.0 + 0.001 * k, 1.0, 0.0), T0 + k * 10**7))
        assert spin_until(ex, lambda: len(slam.odom) >= 400, 10.0), len(slam.odom)
    finally:
        _close(ex, slam, pub_node)


@pytest.mark.dds
def test_fastslam_node_hears_odometry_published_best_effort(ros_context, spin_until,
                                                           tmp_path) -> None:
    # some bases and bridges publish odometry best effort: a reliable subscription never
    # matches them, and the node waited for odometry for ever
    from nav_msgs.msg import Odometry
    from rclpy.node import Node
    from rclpy.qos import qos_profile_sensor_data

    slam = _slam_node(ros_context, tmp_path)
    pub_node = Node('best_effort_base', context=ros_context)
    pub = pub_node.create_publisher(Odometry, 'odom', qos_profile_sensor_data)
    ex = _executor(ros_context, slam, pub_node)
    try:
        assert spin_until(ex, lambda: pub.get_subscription_count() > 0)
        for k in range(50):                   # best effort: send until one is heard
            pub.publish(_odom_msg((1.0, 1.0, 0.0), T0 + k * 10**7))
            if spin_until(ex, lambda: len(slam.odom) > 0, 0.2):
                break
        assert len(slam.odom) > 0
    finally:
        _close(ex, slam, pub_node)


@pytest.mark.dds
def test_fastslam_node_publishes_no_map_to_odom_before_its_first_processed_scan(
        ros_context, spin_until, tmp_path) -> None:
    # A scanner spinning up sends empty scans first: the filter is started, but until a
    # scan is processed nothing places odom in the map. An identity map -> odom then was
    # a jump of initial_pose (here 1.4 m) for every TF consumer.
    from prior_slam.conversions.slam_msgs import map_to_odom

    spec, occ = _room()
    slam, feeder, ex = _connected(ros_context, spin_until, tmp_path)
    try:
        empty = _scan(spec, occ, _path(60)[0], T0)
        empty.ranges[:] = 0.0                          # below range_min: no usable reading
        feeder.odom.publish(_odom_msg(_path(60)[0], T0))
        feeder.scan.publish(scan_to_msg(empty))
        assert spin_until(ex, lambda: slam.faults.counts.get('process', 0) > 0, 10.0)
        assert slam.slam is not None and slam._publish_transform_now() is False
        _feed(ex, spin_until, feeder, slam, 1, spec, occ, start=1)
        assert slam._publish_transform_now() is True
        want = map_to_odom(tuple(slam.trajectory[-1][1:]), _path(60)[1])
        assert slam.last_map_to_odom == pytest.approx(want)
    finally:
        _close(ex, slam, feeder.node)


@pytest.mark.dds
def test_fastslam_node_says_when_use_sim_time_has_no_clock(ros_context, spin_until,
                                                           tmp_path) -> None:
    # its map and transform timers run on /clock's time: without one they never fire
    from builtin_interfaces.msg import Time
    from rclpy.node import Node
    from rosgraph_msgs.msg import Clock

    slam = _slam_node(ros_context, tmp_path, use_sim_time=True)
    ex = _executor(ros_context, slam)
    try:
        assert spin_until(ex, lambda: slam.clock_missing, 15.0)
    finally:
        _close(ex, slam)
    slam = _slam_node(ros_context, tmp_path, use_sim_time=True)
    clock_node = Node('clock_pub', context=ros_context)
    clock = clock_node.create_publisher(Clock, '/clock', 10)
    ex = _executor(ros_context, slam, clock_node)
    try:
        assert spin_until(ex, lambda: clock.get_subscription_count() > 0)
        clock.publish(Clock(clock=Time(sec=100)))
        assert spin_until(ex, lambda: slam.get_clock().now().nanoseconds > 0)
        assert spin_until(ex, lambda: not slam.clock_timer.is_ready() and
                          slam.clock_timer.is_canceled(), 15.0)
        assert not slam.clock_missing
    finally:
        _close(ex, slam, clock_node)


@pytest.mark.dds
def test_fastslam_node_warns_of_a_start_at_the_priors_origin_from_the_topic_or_a_file(
        ros_context, tmp_path, capfd) -> None:
    # initial_pose left at [0, 0, 0] with a prior: the robot is taken to stand at the prior's
    # origin, often a corner of the drawing outside the building. Whichever way the prior
    # comes, the user is told how to say where the robot is.
    from prior_slam.core.prior import PriorGrid
    from prior_slam.io.prior_file import save_prior

    spec, occ = _room()
    prior = PriorGrid(np.where(occ, 0.8, 0.1), spec, occ, np.ones_like(occ),
                      np.zeros_like(occ))
    saved = save_prior(tmp_path / 'prior', prior)['yaml']
    for pose, warned in (([0.0, 0.0, 0.0], True), ([1.0, 1.0, 0.0], False)):
        capfd.readouterr()
        slam = _slam_node(ros_context, tmp_path, initial_pose=pose)
        try:
            slam._on_prior(_prior_msg(spec, occ))
            assert slam.prior is not None
            err = capfd.readouterr().err
            assert ('initialpose' in err) == warned, (pose, err)
        finally:
            slam.destroy_node()
        capfd.readouterr()
        slam = _slam_node(ros_context, tmp_path, initial_pose=pose, prior_file=str(saved))
        try:
            err = capfd.readouterr().err
            assert ('initialpose' in err) == warned, (pose, err)
        finally:
            slam.destroy_node()


def _along(x: float) -> tuple[float, float, float]:
    return (x, 1.0, 0.0)


@pytest.mark.dds
def test_fastslam_node_resumed_from_its_saved_run_maps_on_where_the_robot_drove_meanwhile(
        ros_context, spin_until, tmp_path) -> None:
    # The first node maps the room's west half and is stopped; the robot drives 2 m on
    # while no node runs (further than scan matching reaches). A node with resume_from starts
    # from the saved map and pose plus that drive, and saves one map of both runs: the
    # drawing's prior as l0, the counts of both, the whole trajectory.
    from nav_msgs.msg import OccupancyGrid
    from rclpy.node import Node

    from prior_slam.io.mapio import load_map_state
    from prior_slam.io.resume import onto, read_last_pose
    from prior_slam.io.trajectory import read_tum

    spec, occ = _room()
    out = tmp_path / 'out'
    to_odom = (0.7, -0.3, 0.4)            # odometry has a frame of its own
    prior_node = Node('prior_pub', context=ros_context)
    pub = prior_node.create_publisher(OccupancyGrid, 'prior_map', _latched())
    pub.publish(_prior_msg(spec, occ))
    slam = _slam_node(ros_context, tmp_path, wait_for_prior=True)
    feeder = Feeder(ros_context)
    ex = _executor(ros_context, slam, feeder.node, prior_node)

    def feed(node, ks) -> None:
        for k in ks:
            pose = _along(1.0 + 0.1 * k)
            want = len(node.trajectory) + 1
            feeder.send(spec, occ, pose, T0 + k * DT, odom_pose=compose(to_odom, pose))
            assert spin_until(ex, lambda: len(node.trajectory) >= want, 10.0), f'scan {k}'

    try:
        assert spin_until(ex, lambda: slam.prior is not None)
        assert spin_until(ex, lambda: feeder.scan.get_subscription_count() > 0
                          and feeder.odom.get_subscription_count() > 0)
        feed(slam, range(12))
        slam.save()
        first = load_map_state(out / 'map_state.npz')
        first_rows = read_tum(out / 'trajectory.tum')
        saved_pose, saved_odom, frame = read_last_pose(out / 'last_pose.yaml')
        assert frame == 'odom'
        assert np.allclose(saved_odom, compose(to_odom, _along(2.1)), atol=1e-9)
        ex.remove_node(slam)
        slam.destroy_node()

        again = _slam_node(ros_context, tmp_path, resume_from=str(out), initial_pose=[0., 0., 0.],
                           wait_for_prior=True)
        ex.add_node(again)
        assert again.prior is None and again.resume is not None
        assert spin_until(ex, lambda: feeder.odom.get_subscription_count() > 0)
        feed(again, range(32, 40))                    # x 4.2 .. 4.9: 2.1 m on
        assert _off_path_x(again.trajectory[0], 4.2) < 0.1
        assert _off_path_x(again.trajectory[-1], 4.9) < 0.1
        assert again.faults.counts.get('prior_resume', 0) >= 1    # the latched prior: ignored
        again.save()
        ex.remove_node(again)
        again.destroy_node()
    finally:
        _close(ex, feeder.node, prior_node)
    both = load_map_state(out / 'map_state.npz')
    assert np.allclose(onto(first.l0, first.spec, both.spec), both.l0, atol=1e-6)
    assert np.abs(both.l0).max() > 0             # the drawing's prior, not the resumed map
    before = onto(first.counts, first.spec, both.spec)
    assert (both.counts >= before).all() and (both.counts > before).sum() > 100
    rows = read_tum(out / 'trajectory.tum')
    assert len(rows) == len(first_rows) + 8
    assert np.allclose(rows[:len(first_rows)], first_rows)


def _off_path_x(row: tuple[float, ...], x: float) -> float:
    return math.hypot(row[1] - x, row[2] - 1.0)


@pytest.mark.dds
def test_fastslam_node_refuses_a_resume_it_cannot_use(tmp_path) -> None:
    missing = tmp_path / 'nowhere'
    proc = subprocess.run(_node_cmd(f'resume_from:={missing}', f'output_dir:={tmp_path}/o'),
                          capture_output=True, text=True, timeout=60)
    assert proc.returncode == 2 and 'resume_from' in proc.stderr and 'nowhere' in proc.stderr
    run = tmp_path / 'run'
    run.mkdir()
    (run / 'last_pose.yaml').write_text('x: 1.0\ny: 2.0\nyaw: nan\n')
    proc = subprocess.run(_node_cmd(f'resume_from:={run}', f'output_dir:={run}'),
                          capture_output=True, text=True, timeout=60)
    assert proc.returncode == 2 and "'yaw'" in proc.stderr, proc.stderr
    proc = subprocess.run(_node_cmd(f'resume_from:={run}', 'prior_file:=p.yaml',
                                    f'output_dir:={run}'),
                          capture_output=True, text=True, timeout=60)
    assert proc.returncode == 2 and 'prior_file' in proc.stderr, proc.stderr


@pytest.mark.dds
def test_fastslam_node_maps_on_when_a_replay_restarts_and_time_jumps_back(
        ros_context, spin_until, tmp_path) -> None:
    # A looped or restarted bag sends its stamps again: the node used to drop every scan of
    # the second pass as "time going backwards". It keeps the map, puts the robot where the
    # first pass had it at that stamp, and maps on.
    spec, occ = _room()
    slam, feeder, ex = _connected(ros_context, spin_until, tmp_path)
    try:
        _feed(ex, spin_until, feeder, slam, 45, spec, occ)      # 9 s: past the 5 s buffer
        updates = slam.slam.stats['updates']
        for k in range(10):                                     # the same 0 .. 1.8 s again
            feeder.send(spec, occ, _path(60)[k], T0 + k * DT)
            assert spin_until(ex, lambda: slam.faults.counts.get('time_jump', 0) == 1
                              and len(slam.trajectory) == k + 1, 10.0), f'scan {k} not used'
        assert slam.faults.counts.get('time_jump', 0) == 1
        assert len(slam.trajectory) == 10                       # the second pass's poses
        assert slam.trajectory[0][0] == pytest.approx(T0 * 1e-9)
        assert all(_off_path(row, k) < 0.1 for k, row in enumerate(slam.trajectory))
        assert slam.slam.stats['updates'] > updates
    finally:
        _close(ex, slam, feeder.node)



@pytest.mark.dds
def test_fastslam_node_saves_each_pass_of_a_looped_replay_in_a_file_of_its_own(
        ros_context, spin_until, tmp_path) -> None:
    # Every pass of a loop starts at the same stamp: named by it alone, the passes' files
    # were one file, rewritten by each pass (13 of 34 poses kept over four passes).
    from prior_slam.io.trajectory import read_tum

    spec, occ = _room()
    slam, feeder, ex = _connected(ros_context, spin_until, tmp_path)
    try:
        for passes, scans in enumerate((30, 30, 5)):                # 6 s, past the 5 s buffer
            for k in range(scans):
                feeder.send(spec, occ, _path(60)[k], T0 + k * DT)
                assert spin_until(ex, lambda: len(slam.trajectory) == k + 1
                                  and slam.faults.counts.get('time_jump', 0) == passes,
                                  10.0), (passes, k)
        said = slam.save()
    finally:
        _close(ex, slam, feeder.node)
    out = tmp_path / 'out'
    names = sorted(f.name for f in out.glob('trajectory_from_*.tum'))
    assert names == [f'trajectory_from_{T0 * 1e-9:.3f}.tum',
                     f'trajectory_from_{T0 * 1e-9:.3f}_2.tum'], names
    assert [len(read_tum(out / n)) for n in names] == [30, 30]
    assert len(read_tum(out / 'trajectory.tum')) == 5
    assert ', '.join(names) in said


@pytest.mark.dds
def test_fastslam_node_maps_the_last_scans_of_a_replay_after_the_next_ones_odometry_came(
        ros_context, spin_until, tmp_path) -> None:
    # A node behind its scans when a replay restarts: the new pass's odometry arrives before
    # the last scans of the old pass are processed. It emptied the odometry buffer, and those
    # scans were dropped as ahead of the odometry; a scan still waiting for odometry that never
    # came (its pass ended) was dropped unseen when the new pass's scans arrived.
    spec, occ = _room()
    slam, feeder, ex = _connected(ros_context, spin_until, tmp_path)
    try:
        _feed(ex, spin_until, feeder, slam, 40, spec, occ)      # 8 s: past the 5 s buffer
        for k in range(40, 45):                                 # the old pass's last odometry
            feeder.odom.publish(_odom_msg(_path(60)[k], T0 + k * DT))
        for k in range(5):                                      # the new pass's first
            feeder.odom.publish(_odom_msg(_path(60)[k], T0 + k * DT))
        assert not spin_until(ex, lambda: False, 1.0)           # all taken by the node
        for k in range(40, 46):                                 # 45: past its odometry
            feeder.scan.publish(scan_to_msg(_scan(spec, occ, _path(60)[k], T0 + k * DT)))
        assert spin_until(ex, lambda: len(slam.trajectory) == 45 and len(slam.pending) == 1,
                          10.0), (len(slam.trajectory), slam.faults.counts)
        for k in range(10):
            if k >= 5:
                feeder.odom.publish(_odom_msg(_path(60)[k], T0 + k * DT))
            feeder.scan.publish(scan_to_msg(_scan(spec, occ, _path(60)[k], T0 + k * DT)))
            assert spin_until(ex, lambda n=k + 1: slam.faults.counts.get('time_jump', 0) == 1
                              and len(slam.trajectory) == n, 10.0), \
                (k, len(slam.trajectory), slam.faults.counts)
        assert len(slam.earlier_timelines) == 1 and len(slam.earlier_timelines[0]) == 45
        assert slam.faults.counts.get('scan_future', 0) == 0, slam.faults.counts
        assert slam.faults.counts.get('scan_time_jump', 0) == 1, slam.faults.counts
        assert all(_off_path(row, k) < 0.1 for k, row in enumerate(slam.trajectory))
    finally:
        _close(ex, slam, feeder.node)



@pytest.mark.dds
def test_fastslam_node_counts_the_scans_still_waiting_for_odometry_when_it_stops(
        ros_context, spin_until, tmp_path) -> None:
    # The last scans of a bag often come after its last odometry: they wait, and were missing
    # from the run's summary of what was not mapped.
    spec, occ = _room()
    slam, feeder, ex = _connected(ros_context, spin_until, tmp_path)
    try:
        _feed(ex, spin_until, feeder, slam, 3, spec, occ)
        _queue_scans(slam, feeder, ex, spin_until, spec, occ, range(3, 5))
        slam.on_shutdown()
        assert slam.faults.counts.get('scan_waiting_at_exit') == 2, slam.faults.counts
        assert len(slam.trajectory) == 3
    finally:
        _close(ex, slam, feeder.node)

def _queue_scans(slam, feeder, ex, spin_until, spec, occ, steps) -> None:
    """Publish the scans of path steps ``steps`` one by one, each kept waiting (pending)."""
    for i, k in enumerate(steps):
        feeder.scan.publish(scan_to_msg(_scan(spec, occ, _path(60)[k], T0 + k * DT)))
        assert spin_until(ex, lambda n=i + 1: len(slam.pending) == n), f'scan {k} not kept'


@pytest.mark.dds
def test_fastslam_node_waits_for_late_odometry_without_losing_scans(
        ros_context, spin_until, tmp_path) -> None:
    # Odometry 30 scans behind (a laggy base or EKF), inside transform_timeout: the scans
    # wait; none may be thrown away unseen.
    spec, occ = _room()
    slam, feeder, ex = _connected(ros_context, spin_until, tmp_path, transform_timeout=10.0)
    try:
        feeder.odom.publish(_odom_msg(_path(60)[0], T0 - DT))   # odometry exists, but lags
        assert spin_until(ex, lambda: len(slam.odom) == 1)
        _queue_scans(slam, feeder, ex, spin_until, spec, occ, range(30))
        for k in range(31):
            feeder.odom.publish(_odom_msg(_path(60)[k], T0 + k * DT))
            assert spin_until(ex, lambda: len(slam.odom) >= 2 and slam.odom.newest_ns
                              == T0 + k * DT), f'odometry {k} not received'
        assert len(slam.trajectory) == 30 and not slam.pending
        assert slam.faults.counts.get('scan_queue', 0) == 0
    finally:
        _close(ex, slam, feeder.node)


@pytest.mark.dds
def test_fastslam_node_keeps_a_burst_of_scans_that_came_while_it_was_busy(
        ros_context, spin_until, tmp_path) -> None:
    # 20 scans arrive while the node does not spin (busy publishing a map): the scan queue
    # keeps them all (sensor-data QoS keeps 5, and a 40 Hz scanner lost scans).
    spec, occ = _room()
    slam, feeder, ex = _connected(ros_context, spin_until, tmp_path, transform_timeout=60.0)
    try:
        for k in range(21):
            feeder.odom.publish(_odom_msg(_path(60)[k], T0 + k * DT))
        assert spin_until(ex, lambda: len(slam.odom) == 21)
        for k in range(20):
            feeder.scan.publish(scan_to_msg(_scan(spec, occ, _path(60)[k], T0 + k * DT)))
        # a loaded machine takes seconds a scan: wait for all of them, not a fixed time
        assert spin_until(ex, lambda: len(slam.trajectory) == 20, 60.0), len(slam.trajectory)
    finally:
        _close(ex, slam, feeder.node)


@pytest.mark.dds
def test_fastslam_node_judges_a_scan_ahead_of_odometry_only_after_it_has_waited(
        ros_context, spin_until, tmp_path) -> None:
    # After a pause in the executor (a long map publication), scans are taken before the
    # odometry that came with them: a scan stamped far ahead of the newest odometry it has
    # seen is kept until it has waited transform_timeout, so the odometry behind it covers it.
    # (It was dropped at once as "ahead of the newest odometry" though odometry was on time.)
    spec, occ = _room()
    slam, feeder, ex = _connected(ros_context, spin_until, tmp_path, transform_timeout=5.0)
    try:
        feeder.odom.publish(_odom_msg(_path(60)[0], T0))
        assert spin_until(ex, lambda: len(slam.odom) == 1)
        # stamps 6.0 .. 7.8 s after the newest odometry: far beyond the 5 s timeout
        late = [30 + k for k in range(10)]
        _queue_scans(slam, feeder, ex, spin_until, spec, occ, late)
        for k in range(1, late[-1] + 1):
            feeder.odom.publish(_odom_msg(_path(60)[k], T0 + k * DT))
        assert spin_until(ex, lambda: not slam.pending and len(slam.trajectory) == len(late))
        assert slam.faults.counts.get('scan_future', 0) == 0
    finally:
        _close(ex, slam, feeder.node)


@pytest.mark.dds
def test_fastslam_node_turns_over_the_scans_of_an_upside_down_scanner(
        ros_context, spin_until, tmp_path) -> None:
    # A lidar mounted upside down sees the room clockwise: with sensor_upside_down its scans
    # are turned over and the room is mapped where it is (tf2, when installed, says so itself).
    spec, occ = _room()
    slam, feeder, ex = _connected(ros_context, spin_until, tmp_path, sensor_upside_down=True)
    try:
        for k in range(26):                   # straight on, then turning left
            pose = _path(60)[k]
            # the beam at angle a of the turned-over scanner looks along yaw - a
            flipped = _scan(spec, occ, pose, T0 + k * DT)
            flipped = Scan(flipped.ranges[::-1].copy(), flipped.angle_min + flipped.angle_increment,
                           flipped.angle_increment, flipped.range_min, flipped.range_max,
                           flipped.stamp_ns, flipped.frame_id)
            feeder.odom.publish(_odom_msg(pose, T0 + k * DT))
            feeder.scan.publish(scan_to_msg(flipped))
            assert spin_until(ex, lambda: len(slam.trajectory) == k + 1, 10.0), f'scan {k}'
        assert all(_off_path(row, k) < 0.05 for k, row in enumerate(slam.trajectory))
        grid = slam.full_map()
        r, c = grid.spec.world_to_cell(np.array([0.05, 3.0]), np.array([1.0, 1.0]))
        p = grid.probability()
        assert p[r[0], c[0]] > 0.5 and p[r[1], c[1]] < 0.5     # the west wall; the floor
    finally:
        _close(ex, slam, feeder.node)


@pytest.mark.dds
def test_fastslam_node_maps_with_the_newest_prior_that_came_before_mapping(
        ros_context, spin_until, tmp_path) -> None:
    from nav_msgs.msg import OccupancyGrid
    from rclpy.node import Node

    spec, occ = _room()
    coarse = GridSpec(0.1, 70, 50, origin_x=-0.5, origin_y=-0.5)
    prior_node = Node('prior_pub', context=ros_context)
    pub = prior_node.create_publisher(OccupancyGrid, 'prior_map', _latched())
    slam = _slam_node(ros_context, tmp_path, wait_for_prior=True)
    ex = _executor(ros_context, slam, prior_node)
    try:
        pub.publish(_prior_msg(coarse, np.zeros(coarse.shape, bool)))
        assert spin_until(ex, lambda: slam.prior is not None)
        pub.publish(_prior_msg(spec, occ))                  # republished, corrected
        assert spin_until(ex, lambda: slam.prior.spec.resolution == RES)
        assert slam.prior.walls.any()
    finally:
        _close(ex, slam, prior_node)


@pytest.mark.dds
def test_whole_numbers_are_taken_for_double_parameters(ros_context, tmp_path) -> None:
    # `--set "fastslam_node.initial_pose=[1, 2, 0]"` (the README's own form) and
    # `ros2 param set ... map_update_interval 1` give integers; rclpy refused them for doubles.
    from rclpy.parameter import Parameter

    slam = _slam_node(ros_context, tmp_path, initial_pose=[1, 2, 0], map_update_interval=5)
    try:
        assert slam.initial_pose == (1.0, 2.0, 0.0)
        assert slam.get_parameter('map_update_interval').value == 5.0
        ok = slam.set_parameters([Parameter('map_update_interval', value=1)])[0]
        assert ok.successful, ok.reason
        assert slam.map_timer.timer_period_ns == 1_000_000_000
        bad = slam.set_parameters([Parameter('map_update_interval', value='soon')])[0]
        assert not bad.successful
    finally:
        slam.destroy_node()


@pytest.mark.dds
def test_a_resumed_run_replayed_from_its_start_writes_a_trajectory_that_reads_back(
        ros_context, spin_until, tmp_path) -> None:
    # The same bag played again into a resumed node: its scans are older than the saved run's
    # last. They are a new timeline (handled as a jump back in time), not rows to append: the
    # appended file held two poses per stamp, which evaluate and the next resume refused.
    from prior_slam.io.trajectory import read_tum

    spec, occ = _room()
    out = tmp_path / 'out'
    slam, feeder, ex = _connected(ros_context, spin_until, tmp_path)
    try:
        _feed(ex, spin_until, feeder, slam, 35, spec, occ)          # 7 s
        slam.save()
        ex.remove_node(slam)
        slam.destroy_node()
        again = _slam_node(ros_context, tmp_path, resume_from=str(out), initial_pose=[0., 0., 0.])
        ex.add_node(again)
        assert spin_until(ex, lambda: feeder.odom.get_subscription_count() > 0)
        for k in range(5):                                          # from the start again
            feeder.send(spec, occ, _path(60)[k], T0 + k * DT)
            assert spin_until(ex, lambda: len(again.trajectory) == k + 1, 10.0), f'scan {k}'
        assert again.faults.counts.get('time_jump', 0) == 1
        assert all(_off_path(row, k) < 0.1 for k, row in enumerate(again.trajectory))
        again.save()
        ex.remove_node(again)
        again.destroy_node()
    finally:
        _close(ex, feeder.node)
    rows = read_tum(out / 'trajectory.tum')
    assert len(rows) == 5 and np.all(np.diff(rows[:, 0]) > 0)
    # the first run's 35 poses, which the new timeline replaced, are kept in a file of their own
    # (saving into the folder resumed from overwrote them)
    (kept,) = out.glob('trajectory_from_*.tum')
    first = read_tum(kept)
    assert len(first) == 35 and first[0, 0] == pytest.approx(T0 * 1e-9)


@pytest.mark.dds
def test_a_run_resumed_again_into_its_folder_keeps_every_earlier_timeline(
        ros_context, spin_until, tmp_path) -> None:
    # Each resume of the same bag into the same folder ends a timeline that starts at the
    # same stamp: named by that stamp alone, the second one overwrote the first run's poses.
    from prior_slam.io.trajectory import read_tum

    spec, occ = _room()
    out = tmp_path / 'out'
    slam, feeder, ex = _connected(ros_context, spin_until, tmp_path)
    nodes = [slam]

    def resume_and_replay(scans: int):
        node = _slam_node(ros_context, tmp_path, resume_from=str(out), initial_pose=[0., 0., 0.])
        nodes.append(node)
        ex.add_node(node)
        for k in range(scans):                                      # from the start again
            feeder.send(spec, occ, _path(60)[k], T0 + k * DT)
            assert spin_until(ex, lambda: len(node.trajectory) == k + 1, 10.0), f'scan {k}'
        return node

    def stop(node) -> None:
        node.save()
        ex.remove_node(node)
        node.destroy_node()

    try:
        _feed(ex, spin_until, feeder, slam, 35, spec, occ)          # 7 s
        stop(slam)
        stop(resume_and_replay(35))
        first = (out / f'trajectory_from_{T0 * 1e-9:.3f}.tum').read_bytes()
        stop(resume_and_replay(5))
    finally:
        _close(ex, feeder.node)
    kept = sorted(out.glob('trajectory_from_*.tum'))
    assert [f.name for f in kept] == [f'trajectory_from_{T0 * 1e-9:.3f}.tum',
                                      f'trajectory_from_{T0 * 1e-9:.3f}_2.tum']
    assert kept[0].read_bytes() == first                    # the first run's, untouched
    assert [len(read_tum(f)) for f in kept] == [35, 35]
    assert len(read_tum(out / 'trajectory.tum')) == 5


def _odom_between_scans(j: int, per_scan: int):
    """Odometry message j along _path, ``per_scan`` of them a scan interval (DT)."""
    a, b = _path(60)[j // per_scan], _path(60)[j // per_scan + 1]
    f = (j % per_scan) / per_scan
    pose = tuple(u + f * (v - u) for u, v in zip(a, b, strict=True))
    return _odom_msg(pose, T0 + j * (DT // per_scan))


def _witness(context, *topics):
    """A node reading ``topics`` (name, type), and {name: messages heard}: it tells when what
    was published has been delivered."""
    from rclpy.node import Node
    from rclpy.qos import QoSProfile, ReliabilityPolicy

    node = Node('witness', context=context)
    heard: dict[str, list] = {}
    for name, kind in topics:
        heard[name] = []
        node.create_subscription(kind, name, heard[name].append,
                                 QoSProfile(depth=1000, reliability=ReliabilityPolicy.BEST_EFFORT))
    return node, heard


@pytest.mark.dds
def test_fastslam_node_keeps_odometry_that_comes_while_scans_are_processed(
        ros_context, spin_until, tmp_path, monkeypatch) -> None:
    # A slow filter (many particles) and a fast base: each scan callback is long, and the
    # odometry of that time waits in the subscription's queue. rclpy's executor takes one
    # message per subscription per wait, so with scans queued it took one odometry message per
    # scan and the queue overflowed: odometry was lost and the scans in the hole were dropped
    # as an odometry gap. Here the queue holds 8 and 5 more come during every scan callback.
    from nav_msgs.msg import Odometry
    from sensor_msgs.msg import LaserScan

    from prior_slam.nodes import fastslam_node

    monkeypatch.setattr(fastslam_node, 'ODOM_QUEUE', 8)
    spec, occ = _room()
    slam, feeder, ex = _connected(ros_context, spin_until, tmp_path, transform_timeout=60.0,
                                  odom_max_gap=0.05)
    witness, heard = _witness(ros_context, ('odom', Odometry), ('scan', LaserScan))
    odom_heard, scans_heard = heard['odom'], heard['scan']
    wex = _executor(ros_context, witness)
    per_scan, n_scans = 5, 12
    sent = [0]

    def publish_odometry(count: int) -> None:
        for _ in range(count):
            feeder.odom.publish(_odom_between_scans(sent[0], per_scan))
            sent[0] += 1
        assert spin_until(wex, lambda: len(odom_heard) == sent[0]), 'odometry not delivered'

    scan_sub = next(s for s in slam.subscriptions if s.topic_name.endswith('/scan'))
    on_scan = scan_sub.callback

    def busy_scan(msg) -> None:
        on_scan(msg)
        publish_odometry(per_scan)          # came while the scan was being processed

    scan_sub.callback = busy_scan
    try:
        assert spin_until(wex, lambda: feeder.odom.get_subscription_count() > 1
                          and feeder.scan.get_subscription_count() > 1)
        publish_odometry(1)
        assert spin_until(ex, lambda: len(slam.odom) == 1)
        for k in range(n_scans):            # queued: the executor takes them one a wait
            feeder.scan.publish(scan_to_msg(_scan(spec, occ, _path(60)[k], T0 + k * DT)))
        assert spin_until(wex, lambda: len(scans_heard) == n_scans), 'scans not delivered'
        assert spin_until(ex, lambda: len(slam.trajectory) == n_scans or slam.faults.counts,
                          60.0)
        assert slam.faults.counts == {}
        assert len(slam.trajectory) == n_scans
    finally:
        _close(wex, witness)
        _close(ex, slam, feeder.node)


@pytest.mark.dds
def test_fastslam_node_takes_waiting_odometry_only_as_far_as_the_scan(
        ros_context, spin_until, tmp_path) -> None:
    # A scan that waited while 8 s of odometry came after it: the node takes the odometry up to
    # the scan's stamp, not all of it (the 5 s buffer would have moved past the scan).
    from nav_msgs.msg import Odometry
    from sensor_msgs.msg import LaserScan

    spec, occ = _room()
    slam, feeder, ex = _connected(ros_context, spin_until, tmp_path)
    witness, heard = _witness(ros_context, ('odom', Odometry), ('scan', LaserScan))
    wex = _executor(ros_context, witness)
    try:
        assert spin_until(wex, lambda: feeder.odom.get_subscription_count() > 1
                          and feeder.scan.get_subscription_count() > 1)
        feeder.odom.publish(_odom_between_scans(0, 10))
        assert spin_until(ex, lambda: len(slam.odom) == 1)
        feeder.scan.publish(scan_to_msg(_scan(spec, occ, _path(60)[5], T0 + 5 * DT)))
        for j in range(1, 400):                        # 8 s at 50 Hz
            feeder.odom.publish(_odom_between_scans(j, 10))
        assert spin_until(wex, lambda: len(heard['odom']) == 400 and heard['scan'])
        assert spin_until(ex, lambda: len(slam.trajectory) == 1 or slam.faults.counts)
        assert slam.faults.counts == {}
        assert spin_until(ex, lambda: slam.odom.newest_ns == T0 + 399 * (DT // 10))
    finally:
        _close(wex, witness)
        _close(ex, slam, feeder.node)


def test_the_odometry_queue_holds_the_odometry_of_every_queued_scan() -> None:
    # While the node works through its SCAN_QUEUE scans, the odometry ahead of them waits in
    # the DDS queue: for a 200 Hz base and a 5 Hz scanner (an LDS-01) that is 40 messages a
    # scan. A queue of exactly that lag (1000 against 50 queued 10 Hz scans at 200 Hz) lost
    # the oldest messages live, and the node reported odometry gaps that were not there.
    from prior_slam.nodes import fastslam_node

    odometry_hz, scan_hz = 200.0, 5.0
    lag_s = fastslam_node.SCAN_QUEUE / scan_hz
    assert fastslam_node.ODOM_QUEUE >= 2 * odometry_hz * lag_s

@pytest.mark.dds
def test_fastslam_node_drops_an_initial_pose_whose_covariance_is_not_positive_semi_definite(
        ros_context, spin_until, tmp_path) -> None:
    # The particles are drawn from the covariance: one with a negative variance raised inside
    # the callback and stopped the node.
    from geometry_msgs.msg import PoseWithCovarianceStamped

    spec, occ = _room()
    slam, feeder, ex = _connected(ros_context, spin_until, tmp_path)
    try:
        pub = feeder.node.create_publisher(PoseWithCovarianceStamped, 'initialpose', 10)
        assert spin_until(ex, lambda: pub.get_subscription_count() > 0)
        _feed(ex, spin_until, feeder, slam, 3, spec, occ)
        msg = PoseWithCovarianceStamped()
        msg.header.frame_id = 'map'
        fill_pose(msg.pose.pose, 1.2, 1.0, 0.0)
        cov = np.zeros(36)
        cov[1] = 1.0                               # x-y correlation with no variance
        msg.pose.covariance = cov
        pub.publish(msg)
        assert spin_until(ex, lambda: slam.faults.counts.get('initialpose', 0) == 1)
        _feed(ex, spin_until, feeder, slam, 2, spec, occ, start=3)
        assert _off_path(slam.trajectory.array()[-1], 4) < 0.15
    finally:
        _close(ex, slam, feeder.node)

def _second_odometry(context, name: str):
    """(node, publisher) of another odometry publisher on odom."""
    from nav_msgs.msg import Odometry
    from rclpy.node import Node

    node = Node(name, context=context)
    return node, node.create_publisher(Odometry, 'odom', 50)

@pytest.mark.dds
def test_fastslam_node_follows_one_odometry_when_two_publish_it_in_different_frames(
        ros_context, spin_until, tmp_path, capfd) -> None:
    # A second publisher on odom in other frames (a stray driver): its poses, interleaved with
    # the robot's, made every message a jump. The node says so, follows the odometry in
    # odom_frame and counts the other's messages as dropped.
    spec, occ = _room()
    slam, feeder, ex = _connected(ros_context, spin_until, tmp_path)
    stray_node, stray = _second_odometry(ros_context, 'stray_odom')
    ex.add_node(stray_node)
    try:
        assert spin_until(ex, lambda: stray.get_subscription_count() > 0)
        capfd.readouterr()
        for k in range(25):
            pose = _path(60)[k]
            want = len(slam.trajectory) + 1
            other = _odom_msg((pose[0] + 3.0, pose[1] - 2.0, pose[2] + 1.0), T0 + k * DT - 10**7)
            other.header.frame_id = 'odom_stray'
            stray.publish(other)                 # first, so it is heard before the robot's
            feeder.send(spec, occ, pose, T0 + k * DT)
            assert spin_until(ex, lambda: len(slam.trajectory) >= want), f'scan {k} not used'
        assert max(_off_path(row, k) for k, row in enumerate(slam.trajectory.array())) < 0.15
        assert slam.faults.counts.get('odom_source', 0) >= 20, slam.faults.counts
        assert slam.odom_source == ('odom', 'base_link')
        err = capfd.readouterr().err
        assert err.count('2 publishers on /odom (from /feeder, /stray_odom)') >= 1, err
        assert "in frames 'odom_stray' -> 'base_link', while the odometry followed is in " \
               "'odom' -> 'base_link'" in err, err
    finally:
        _close(ex, slam, feeder.node, stray_node)

@pytest.mark.dds
def test_fastslam_node_ignores_a_bag_replaying_odometry_while_the_robot_runs(
        ros_context, spin_until, tmp_path) -> None:
    # The same frames, but stamps 100 s behind the robot's, from a second publisher: each one
    # was taken for a replay restarting and emptied the odometry buffer.
    spec, occ = _room()
    slam, feeder, ex = _connected(ros_context, spin_until, tmp_path)
    bag_node, bag = _second_odometry(ros_context, 'bag_player')
    ex.add_node(bag_node)
    try:
        assert spin_until(ex, lambda: bag.get_subscription_count() > 0)
        for k in range(25):
            pose = _path(60)[k]
            want = len(slam.trajectory) + 1
            feeder.send(spec, occ, pose, T0 + k * DT)
            bag.publish(_odom_msg((pose[0] + 2.0, pose[1], pose[2]), T0 - 100 * 10**9 + k * DT))
            assert spin_until(ex, lambda: len(slam.trajectory) >= want), f'scan {k} not used'
        assert slam.odom.restarts == 0
        assert slam.faults.counts.get('odom_source', 0) >= 20, slam.faults.counts
        assert max(_off_path(row, k) for k, row in enumerate(slam.trajectory.array())) < 0.15
    finally:
        _close(ex, slam, feeder.node, bag_node)


@pytest.mark.dds
def test_fastslam_node_takes_a_replay_played_again_after_the_old_player_died(
        ros_context, spin_until, tmp_path) -> None:
    # A player killed (kill -9) leaves its endpoint on odom until its lease runs out: the new
    # player's first messages, stamped back in time, were dropped as a bag replayed while the
    # robot runs, though the old one sends nothing; its first scans lost their odometry.
    spec, occ = _room()
    slam, feeder, ex = _connected(ros_context, spin_until, tmp_path, odom_max_gap=0.5)
    again = Feeder(ros_context, 'player_again')     # feeder stays, silent: a dead endpoint
    ex.add_node(again.node)
    try:
        _feed(ex, spin_until, feeder, slam, 40, spec, occ)      # 8 s: past the 5 s buffer
        assert spin_until(ex, lambda: again.odom.get_subscription_count() > 0
                          and again.scan.get_subscription_count() > 0)
        assert not spin_until(ex, lambda: False, 0.7)           # the old one is silent
        for k in range(5):
            again.odom.publish(_odom_msg(_path(60)[k], T0 + k * DT))
        assert spin_until(ex, lambda: (slam.odom_next or slam.odom).newest_ns == T0 + 4 * DT
                          or slam.faults.counts.get('odom_source', 0) > 0)
        for k in range(10):
            if k >= 5:
                again.odom.publish(_odom_msg(_path(60)[k], T0 + k * DT))
            again.scan.publish(scan_to_msg(_scan(spec, occ, _path(60)[k], T0 + k * DT)))
            assert spin_until(ex, lambda n=k + 1: len(slam.trajectory) == n
                              and slam.faults.counts.get('time_jump', 0) == 1, 10.0), \
                (k, len(slam.trajectory), slam.faults.counts)
        assert slam.faults.counts.get('odom_source', 0) == 0, slam.faults.counts
    finally:
        _close(ex, slam, feeder.node, again.node)


@pytest.mark.dds
def test_fastslam_node_warns_of_a_second_odometry_publisher_each_time_one_joins(
        ros_context, spin_until, tmp_path, capfd) -> None:
    # The warning was given once per run: a second publisher joining after the first had gone
    # was not named.
    slam, feeder, ex = _connected(ros_context, spin_until, tmp_path)
    first_node, first = _second_odometry(ros_context, 'stray_one')
    ex.add_node(first_node)
    second_node = None
    try:
        assert spin_until(ex, lambda: 'stray_one' in capfd.readouterr().err
                          or slam.odom_publishers_warned)
        ex.remove_node(first_node)
        first_node.destroy_node()
        assert spin_until(ex, lambda: slam.count_publishers('/odom') == 1
                          and not slam.odom_publishers_warned)
        capfd.readouterr()
        second_node, second = _second_odometry(ros_context, 'stray_two')
        ex.add_node(second_node)
        assert spin_until(ex, lambda: slam.odom_publishers_warned)
        err = capfd.readouterr().err
        assert '2 publishers on /odom (from /feeder, /stray_two)' in err, err
    finally:
        _close(ex, slam, feeder.node, *([second_node] if second_node else []))


@pytest.mark.dds
def test_fastslam_node_follows_new_odometry_once_the_one_it_followed_has_gone_silent(
        ros_context, spin_until, tmp_path, capfd) -> None:
    # A driver restarted under other frames: while the first still publishes, the new one's
    # messages are dropped; once the first has been silent for odom_max_gap, it is followed.
    import time

    slam, feeder, ex = _connected(ros_context, spin_until, tmp_path, odom_max_gap=0.5)
    other_node, other = _second_odometry(ros_context, 'restarted_base')
    ex.add_node(other_node)

    def send(pub, frame: str, k: int) -> None:
        msg = _odom_msg((1.0 + 0.01 * k, 1.0, 0.0), T0 + k * 10**7)
        msg.header.frame_id = frame
        pub.publish(msg)

    try:
        assert spin_until(ex, lambda: other.get_subscription_count() > 0)
        send(feeder.odom, 'wheel_odom', 0)
        assert spin_until(ex, lambda: slam.odom_source == ('wheel_odom', 'base_link'))
        send(other, 'base_odom', 1)
        assert spin_until(ex, lambda: slam.faults.counts.get('odom_source', 0) == 1)
        assert slam.odom_source == ('wheel_odom', 'base_link')
        capfd.readouterr()
        assert spin_until(ex, lambda: time.time_ns() - slam.odom_source_arrival > 0.6e9)
        send(other, 'base_odom', 2)
        assert spin_until(ex, lambda: slam.odom_source == ('base_odom', 'base_link'))
        assert slam.faults.counts.get('odom_source', 0) == 1
        err = capfd.readouterr().err
        assert "'wheel_odom' -> 'base_link' has been silent for" in err, err
    finally:
        _close(ex, slam, feeder.node, other_node)


@pytest.mark.dds
def test_fastslam_node_does_not_resend_the_trajectory_of_a_robot_standing_still(
        ros_context, spin_until, tmp_path) -> None:
    # Each scan of a parked robot adds a pose where the last one was: the path drawn is the
    # same, and it is not resent every map period; a subscriber joining then still gets it.
    from nav_msgs.msg import Path as PathMsg
    from rclpy.node import Node
    from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy

    spec, occ = _room()
    slam, feeder, ex = _connected(ros_context, spin_until, tmp_path)   # 0.2 s map period
    viewer = Node('viewer', context=ros_context)
    try:
        paths: list = []
        viewer.create_subscription(PathMsg, 'trajectory', paths.append, _latched())
        ex.add_node(viewer)
        _feed(ex, spin_until, feeder, slam, 5, spec, occ)
        assert spin_until(ex, lambda: bool(paths) and len(paths[-1].poses) == 5)
        heard = len(paths)
        parked = _path(60)[4]
        for k in range(5, 15):
            want = len(slam.trajectory) + 1
            feeder.send(spec, occ, parked, T0 + k * DT)
            assert spin_until(ex, lambda: len(slam.trajectory) >= want)
            assert not spin_until(ex, lambda: len(paths) > heard, 0.25), len(paths)
        late: list = []
        volatile = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                              durability=DurabilityPolicy.VOLATILE)
        viewer.create_subscription(PathMsg, 'trajectory', late.append, volatile)
        assert spin_until(ex, lambda: bool(late), 5.0), 'no trajectory for a late subscriber'
        assert len(late[0].poses) == 15
        # moving again, it is sent again
        heard = len(paths)
        for k in range(15, 18):
            want = len(slam.trajectory) + 1
            feeder.send(spec, occ, _path(60)[k - 10], T0 + k * DT)
            assert spin_until(ex, lambda: len(slam.trajectory) >= want)
        assert spin_until(ex, lambda: len(paths) > heard, 5.0)
    finally:
        _close(ex, slam, feeder.node, viewer)
