"""bag_player_node and `prior-slam play`: bags written in tmp_path, replayed over real DDS."""
from __future__ import annotations

import os
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from prior_slam.conversions.family import ROSBAGS, header
from prior_slam.errors import BagError, ConfigError
from prior_slam.io.bag import BagWriter
from prior_slam.player import PlayerConfig, parse_remaps

T0 = 1_700_000_000_000_000_000  # ns


def odom(t_ns: int) -> Any:
    return ROSBAGS.new('nav_msgs/msg/Odometry', header=header(ROSBAGS, t_ns, 'odom'),
                       child_frame_id='base_link')


def laser(t_ns: int, n: int = 8) -> Any:
    return ROSBAGS.new('sensor_msgs/msg/LaserScan', header=header(ROSBAGS, t_ns, 'laser'),
                       angle_min=-0.5, angle_max=0.5, angle_increment=1.0 / (n - 1),
                       range_min=0.1, range_max=5.0,
                       ranges=np.full(n, 1.0 + (t_ns % 1000) / 1000.0, dtype=np.float32))


def write_bag(path: Path, odom_times: list[int], scan_times: list[int] = (),
              tf_count: int = 0, map_at: int | None = None) -> Path:
    with BagWriter(path) as w:
        w.add_topic('/odom', 'nav_msgs/msg/Odometry')
        if scan_times:
            w.add_topic('/scan', 'sensor_msgs/msg/LaserScan')
        if tf_count:
            w.add_topic('/tf', 'tf2_msgs/msg/TFMessage')
        if map_at is not None:
            w.add_topic('/map', 'nav_msgs/msg/OccupancyGrid')
        events = [(t, 'odom') for t in odom_times] + [(t, 'scan') for t in scan_times]
        events += [(odom_times[0] + k, 'tf') for k in range(tf_count)]
        if map_at is not None:
            events.append((map_at, 'map'))
        for t, kind in sorted(events):
            if kind == 'odom':
                w.write('/odom', t, odom(t))
            elif kind == 'scan':
                w.write('/scan', t, laser(t))
            elif kind == 'tf':
                w.write('/tf', t, ROSBAGS.new('tf2_msgs/msg/TFMessage'))
            else:
                grid = ROSBAGS.new('nav_msgs/msg/OccupancyGrid',
                                   header=header(ROSBAGS, t, 'map'),
                                   data=np.zeros(4, dtype=np.int8))
                grid.info.width, grid.info.height, grid.info.resolution = 2, 2, 0.05
                w.write('/map', t, grid)
    return path


class Recorder:
    """A node that records (receive time, stamp ns) per topic."""

    def __init__(self, context: Any, topics: dict[str, Any], latched: tuple[str, ...] = ()):
        from rclpy.node import Node
        from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy

        self.node = Node('recorder', context=context)
        self.got: dict[str, list[tuple[float, int]]] = {t: [] for t in topics}
        self.frames: dict[str, list[str]] = {t: [] for t in topics}
        for topic, cls in topics.items():
            qos = QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE,
                             durability=(DurabilityPolicy.TRANSIENT_LOCAL if topic in latched
                                         else DurabilityPolicy.VOLATILE))
            self.node.create_subscription(cls, topic, self._callback(topic), qos)

    def _callback(self, topic: str) -> Any:
        def _cb(msg: Any) -> None:
            stamp = msg.clock if hasattr(msg, 'clock') else msg.header.stamp
            self.got[topic].append((time.monotonic(), stamp.sec * 10 ** 9 + stamp.nanosec))
            if hasattr(msg, 'header'):
                self.frames[topic].append(msg.header.frame_id)
        return _cb

    def stamps(self, topic: str) -> list[int]:
        return [s for _, s in self.got[topic]]


def start_player(context: Any, **params: Any) -> Any:
    from rclpy.parameter import Parameter

    from prior_slam.nodes.bag_player_node import make_node

    params.setdefault('exit_on_end', False)
    return make_node(context=context,
                     parameter_overrides=[Parameter(k, value=v) for k, v in params.items()])


@pytest.fixture
def executor(ros_context: Any) -> Any:
    from rclpy.executors import SingleThreadedExecutor

    ex = SingleThreadedExecutor(context=ros_context)
    yield ex
    for node in list(ex.get_nodes()):
        if hasattr(node, 'player'):
            node.player.stop()
        node.destroy_node()
    ex.shutdown()


def play_and_record(executor: Any, ros_context: Any, spin_until: Any, bag: Path,
                    listen: dict[str, Any], timeout: float = 15.0,
                    latched: tuple[str, ...] = (), **params: Any) -> tuple[Any, Recorder]:
    rec = Recorder(ros_context, listen, latched)
    executor.add_node(rec.node)
    params.setdefault('wait_for_subscribers', [t for t in listen if t not in latched])
    player = start_player(ros_context, bag=str(bag), **params)
    executor.add_node(player)
    assert spin_until(executor, player.player.finished.is_set, timeout)
    assert player.player.error is None
    return player, rec


def odom_cls() -> Any:
    from nav_msgs.msg import Odometry

    return Odometry


def test_player_preserves_message_count_and_order_per_topic(tmp_path, ros_context, executor,
                                                            spin_until):
    from sensor_msgs.msg import LaserScan

    odom_t = [T0 + k * 20_000_000 for k in range(40)]
    scan_t = [T0 + 5_000_000 + k * 33_000_000 for k in range(25)]
    bag = write_bag(tmp_path / 'bag', odom_t, scan_t)
    player, rec = play_and_record(executor, ros_context, spin_until, bag,
                                  {'/odom': odom_cls(), '/scan': LaserScan}, rate=4.0)
    assert spin_until(executor, lambda: len(rec.got['/scan']) == 25
                      and len(rec.got['/odom']) == 40, 5.0)
    assert rec.stamps('/odom') == odom_t
    assert rec.stamps('/scan') == scan_t
    assert player.player.counts() == {'/odom': 40, '/scan': 25}


@pytest.mark.parametrize('rate', [1.0, 5.0])
def test_player_keeps_recorded_gaps_divided_by_the_rate(tmp_path, ros_context, executor,
                                                        spin_until, rate):
    rng = np.random.default_rng(3)
    gaps = rng.uniform(0.04, 0.16, size=14) * (rate if rate > 1 else 1.0)
    times = [T0 + int(g) for g in np.concatenate([[0.0], np.cumsum(gaps)]) * 1e9]
    bag = write_bag(tmp_path / 'bag', times)
    _player, rec = play_and_record(executor, ros_context, spin_until, bag,
                                   {'/odom': odom_cls()}, rate=rate)
    assert spin_until(executor, lambda: len(rec.got['/odom']) == len(times), 5.0)
    received = np.array([w for w, _ in rec.got['/odom']])
    expected = np.diff(times) / 1e9 / rate
    measured = np.diff(received)
    # Behaviour, not a benchmark: gaps follow the recording within a generous tolerance on a
    # busy machine, and the whole span matches to 20 %.
    assert np.median(np.abs(measured - expected)) < 0.03
    span = received[-1] - received[0]
    assert abs(span - expected.sum()) < 0.2 * expected.sum() + 0.05


def test_player_publishes_clock_spanning_the_bag_in_order(tmp_path, ros_context, executor,
                                                          spin_until):
    from rosgraph_msgs.msg import Clock

    times = [T0 + k * 50_000_000 for k in range(20)]
    bag = write_bag(tmp_path / 'bag', times)
    _player, rec = play_and_record(executor, ros_context, spin_until, bag,
                                   {'/clock': Clock, '/odom': odom_cls()}, rate=2.0,
                                   clock_rate_hz=50.0)
    assert spin_until(executor, lambda: bool(rec.got['/clock'])
                      and rec.stamps('/clock')[-1] == times[-1], 5.0)
    clock = np.array(rec.stamps('/clock'))
    assert np.all(np.diff(clock) >= 0)
    assert clock[0] >= times[0] and clock[-1] == times[-1]
    # 0.95 s of bag at rate 2 with 50 Hz ticks: about 24 ticks, many more than the messages'.
    assert len(clock) >= 10


def test_player_skips_unknown_types_and_plays_the_rest(tmp_path, ros_context, executor,
                                                       spin_until):
    times = [T0 + k * 10_000_000 for k in range(10)]
    bag = write_bag(tmp_path / 'bag', times, tf_count=30)
    player, rec = play_and_record(executor, ros_context, spin_until, bag,
                                  {'/odom': odom_cls()}, rate=5.0)
    assert spin_until(executor, lambda: len(rec.got['/odom']) == 10, 5.0)
    assert '/tf' in player.player.skipped
    assert 'tf2_msgs/msg/TFMessage' in player.player.skipped['/tf']
    assert '/tf' not in player.player.counts()
    assert 'skipped   /tf' in player.player.summary()


def test_player_selects_and_remaps_topics(tmp_path, ros_context, executor, spin_until):
    from sensor_msgs.msg import LaserScan

    odom_t = [T0 + k * 10_000_000 for k in range(10)]
    bag = write_bag(tmp_path / 'bag', odom_t, [T0 + k * 15_000_000 for k in range(6)])
    listen = {'/robot/odom': odom_cls(), '/odom': odom_cls(), '/scan': LaserScan}
    player, rec = play_and_record(executor, ros_context, spin_until, bag, listen, rate=5.0,
                                  topics=['/odom'], remap=['odom:=/robot/odom'],
                                  wait_for_subscribers=['/robot/odom'])
    assert spin_until(executor, lambda: len(rec.got['/robot/odom']) == 10, 5.0)
    executor.spin_once(timeout_sec=0.2)
    assert rec.stamps('/robot/odom') == odom_t
    assert rec.got['/odom'] == [] and rec.got['/scan'] == []
    assert 'from /odom' in player.player.summary()


def test_player_starts_at_the_first_message_it_plays(tmp_path, ros_context, executor,
                                                     spin_until):
    # One scan recorded an hour before the odometry (a sim-time stamp among wall-clock ones):
    # playing only /odom must not idle for that hour first.
    odom_t = [T0 + k * 10_000_000 for k in range(5)]
    bag = write_bag(tmp_path / 'bag', odom_t, [T0 - 3600 * 10**9])
    _player, rec = play_and_record(executor, ros_context, spin_until, bag, {'/odom': odom_cls()},
                                   topics=['/odom'])
    assert spin_until(executor, lambda: len(rec.got['/odom']) == 5, 10.0)
    assert rec.stamps('/odom') == odom_t


def test_player_start_offset_skips_early_messages_but_keeps_latched_ones(
        tmp_path, ros_context, executor, spin_until):
    from nav_msgs.msg import OccupancyGrid

    times = [T0 + k * 100_000_000 for k in range(10)]
    bag = write_bag(tmp_path / 'bag', times, map_at=T0 + 50_000_000)
    _player, rec = play_and_record(executor, ros_context, spin_until, bag,
                                   {'/odom': odom_cls(), '/map': OccupancyGrid},
                                   latched=('/map',), rate=5.0, start_offset=0.45)
    assert spin_until(executor, lambda: len(rec.got['/odom']) == 5 and rec.got['/map'], 5.0)
    assert rec.stamps('/odom') == times[5:]
    assert rec.stamps('/map') == [T0 + 50_000_000]
    # A subscriber that joins after the end still receives the latched map.
    late = Recorder(ros_context, {'/map': OccupancyGrid}, latched=('/map',))
    executor.add_node(late.node)
    assert spin_until(executor, lambda: bool(late.got['/map']), 5.0)


def test_player_plays_ros1_bags_converted_to_ros2(tmp_path, ros_context, executor, spin_until):
    from rosbags.rosbag1 import Writer
    from rosbags.typesys import Stores, get_typestore

    store = get_typestore(Stores.ROS1_NOETIC)
    Odom = store.types['nav_msgs/msg/Odometry']
    path = tmp_path / 'old.bag'
    times = [T0 + k * 20_000_000 for k in range(5)]
    with Writer(path) as w:
        conn = w.add_connection('/odom', Odom.__msgtype__, typestore=store)
        for k, t in enumerate(times):
            msg = ROSBAGS.new('nav_msgs/msg/Odometry', header=header(ROSBAGS, t, 'odom'))
            hdr = store.types['std_msgs/msg/Header'](seq=k, stamp=msg.header.stamp,
                                                     frame_id='odom')
            ros1 = Odom(header=hdr, child_frame_id='base_link', pose=msg.pose, twist=msg.twist)
            w.write(conn, t, store.serialize_ros1(ros1, Odom.__msgtype__))
    _player, rec = play_and_record(executor, ros_context, spin_until, path,
                                   {'/odom': odom_cls()}, rate=5.0)
    assert spin_until(executor, lambda: len(rec.got['/odom']) == 5, 5.0)
    assert rec.stamps('/odom') == times
    assert rec.frames['/odom'] == ['odom'] * 5


def test_player_config_raises_on_bad_values():
    with pytest.raises(ConfigError, match="'rate'"):
        PlayerConfig(bag='b', rate=0.0)
    with pytest.raises(ConfigError, match="'start_offset'"):
        PlayerConfig(bag='b', start_offset=-1.0)
    with pytest.raises(ConfigError, match="'odom=/x'"):
        parse_remaps(['odom=/x'])
    assert parse_remaps(['odom:=/robot/odom']) == {'/odom': '/robot/odom'}


def test_player_raises_on_a_topic_the_bag_lacks(tmp_path, ros_context):
    bag = write_bag(tmp_path / 'bag', [T0, T0 + 1])
    with pytest.raises(BagError, match="'/nope'"):
        start_player(ros_context, bag=str(bag), topics=['/nope'])


def test_player_refuses_a_start_offset_past_the_end_of_the_bag(tmp_path, ros_context):
    bag = write_bag(tmp_path / 'bag', [T0, T0 + 2_000_000_000])          # lasts 2 s
    with pytest.raises(ConfigError, match=r"'start_offset' \(1000.0 s\).*lasts 2.000 s"):
        start_player(ros_context, bag=str(bag), start_offset=1000.0)
    empty = write_bag(tmp_path / 'empty', [])                        # a topic, no messages
    with pytest.raises(ConfigError, match='holds no messages'):
        start_player(ros_context, bag=str(empty))


def test_play_cli_reports_unknown_types_once_and_prints_a_summary(tmp_path):
    times = [T0 + k * 10_000_000 for k in range(10)]
    bag = write_bag(tmp_path / 'bag', times, tf_count=50)
    exe = Path(sys.executable).with_name('prior-slam')
    proc = subprocess.run([str(exe), 'play', str(bag), '--rate', '5'], capture_output=True,
                          text=True, timeout=60, env=dict(os.environ))
    assert proc.returncode == 0, proc.stderr
    assert proc.stderr.count("skipping topic '/tf'") == 1
    assert 'played 10 messages' in proc.stdout
    assert '10  /odom' in proc.stdout


def test_play_cli_exits_2_with_one_line_for_a_missing_bag(tmp_path):
    exe = Path(sys.executable).with_name('prior-slam')
    proc = subprocess.run([str(exe), 'play', str(tmp_path / 'none')], capture_output=True,
                          text=True, timeout=60)
    assert proc.returncode == 2
    assert 'does not exist' in proc.stderr
    assert len(proc.stderr.strip().splitlines()) == 1


def test_play_cli_delivers_every_kinect_sized_image_to_a_best_effort_subscriber(
        tmp_path, ros_context, spin_until):
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.node import Node
    from rclpy.qos import qos_profile_sensor_data
    from sensor_msgs.msg import Image

    n = 20
    times = [T0 + k * 100_000_000 for k in range(n)]
    with BagWriter(tmp_path / 'bag', compress=False) as w:
        w.add_topic('/camera/depth/image_raw', 'sensor_msgs/msg/Image')
        for t in times:
            w.write('/camera/depth/image_raw', t, ROSBAGS.new(
                'sensor_msgs/msg/Image', header=header(ROSBAGS, t, 'camera'), height=480,
                width=640, encoding='16UC1', step=1280,
                data=np.full(640 * 480 * 2, t % 251, dtype=np.uint8)))
    node = Node('camera_listener', context=ros_context)
    got: list[int] = []
    node.create_subscription(Image, '/camera/depth/image_raw',
                             lambda m: got.append(len(m.data)), qos_profile_sensor_data)
    ex = SingleThreadedExecutor(context=ros_context)
    ex.add_node(node)
    env = {k: v for k, v in os.environ.items() if 'PROFILES_FILE' not in k}
    exe = Path(sys.executable).with_name('prior-slam')
    proc = subprocess.Popen([str(exe), 'play', str(tmp_path / 'bag'), '--rate', '2',
                             '--wait-for', '/camera/depth/image_raw'],
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, env=env)
    try:
        assert spin_until(ex, lambda: len(got) == n or proc.poll() is not None, 30.0)
        spin_until(ex, lambda: len(got) == n, 2.0)
    finally:
        out = proc.communicate(timeout=30)[0]
        ex.shutdown()
        node.destroy_node()
    assert proc.returncode == 0, out
    # 600 KiB images do not fit Fast DDS's default shared-memory segment; without the player's
    # large-data profile most of them are lost to a best-effort reader.
    assert got == [640 * 480 * 2] * n
