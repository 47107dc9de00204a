from __future__ import annotations

import json
import math

import numpy as np
import pytest

from prior_slam.cli import main as cli_main
from prior_slam.conversions.family import ROSBAGS, header
from prior_slam.conversions.pose import fill_pose
from prior_slam.core.grid import GridSpec, cast_rays
from prior_slam.core.scan import Scan
from prior_slam.errors import PriorSlamError
from prior_slam.io.bag import BagReader, BagWriter
from prior_slam.io.mapio import load_map
from prior_slam.io.trajectory import read_tum

WORLD = GridSpec(0.05, 160, 120, -4.0, -3.0)


def room() -> np.ndarray:
    """WORLD's walls: the outer ones and a pillar."""
    occ = np.zeros(WORLD.shape, dtype=bool)
    occ[:2, :] = occ[-2:, :] = occ[:, :2] = occ[:, -2:] = True
    occ[80:100, 100:110] = True
    return occ


def write_bag(path, n: int = 16, stamp_shift: dict[tuple[str, int], int] | None = None,
              scans_from: int = 0) -> None:
    """``stamp_shift``: (topic, message index) -> ns added to that message's header stamp
    (not to its bag time). ``scans_from``: the first step with a scan (the odometry and the
    truth run from step 0)."""
    shift = stamp_shift or {}
    occ = room()
    angles = np.radians(np.arange(-90, 90, 2.0))
    with BagWriter(path, compress=False) as bag:
        bag.add_topic('/scan', 'sensor_msgs/msg/LaserScan')
        bag.add_topic('/odom', 'nav_msgs/msg/Odometry')
        bag.add_topic('/ground_truth', 'nav_msgs/msg/Odometry')
        for k in range(n):
            t = 1_000_000_000 + k * 200_000_000
            x, y, yaw = -1.5 + 0.2 * k, 0.1 * math.sin(k / 3), 0.02 * k
            r = cast_rays(occ, WORLD, x, y, yaw + angles, 6.0).astype(np.float32)
            scan = ROSBAGS.new('sensor_msgs/msg/LaserScan',
                               header=header(ROSBAGS, t + shift.get(('/scan', k), 0),
                                             'base_link'),
                               angle_min=float(angles[0]), angle_max=float(angles[-1]),
                               angle_increment=math.radians(2.0), range_min=0.05,
                               range_max=6.0, ranges=r)
            for topic, pose in (('/odom', (x * 1.03, y, yaw)), ('/ground_truth', (x, y, yaw))):
                od = ROSBAGS.new('nav_msgs/msg/Odometry',
                                 header=header(ROSBAGS, t - 1000 + shift.get((topic, k), 0),
                                               'odom'))
                fill_pose(od.pose.pose, *pose)
                bag.write(topic, t - 1000, od)
            if k >= scans_from:
                bag.write('/scan', t, scan)


@pytest.fixture
def small_bag(tmp_path):
    path = tmp_path / 'bag'
    write_bag(path)
    return path


def test_slam_cli_writes_every_output_and_is_deterministic(small_bag, tmp_path, capsys) -> None:
    outs = [tmp_path / 'a', tmp_path / 'b']
    for out in outs:
        assert cli_main(['slam', str(small_bag), '-o', str(out), '--particles', '8',
                         '--seed', '3', '--no-progress']) == 0
    a = outs[0]
    for name in ('map.yaml', 'map.pgm', 'map_probability.yaml', 'map_probability.png',
                 'map.png', 'trajectory.tum', 'metrics.json'):
        assert (a / name).is_file(), name
    traj = read_tum(a / 'trajectory.tum')
    assert len(traj) == 16                               # one line for every scan
    metrics = json.loads((a / 'metrics.json').read_text())
    assert metrics['scans'] == 16 and metrics['particles'] == 8
    assert metrics['ate']['rmse'] < 0.1                  # odometry alone drifts 3 % (~9 cm)
    snaps = sorted((a / 'snapshots').glob('map_*.npz'))
    assert snaps
    with np.load(snaps[-1]) as z:
        assert z['p_occ'].ndim == 2 and float(z['resolution']) == pytest.approx(0.05)
        assert int(z['update']) == metrics['updates']
    m = load_map(a / 'map.yaml')
    assert set(np.unique(m.data)) <= {-1, 0, 100} and (m.data == 100).any()
    assert (a / 'trajectory.tum').read_bytes() == (outs[1] / 'trajectory.tum').read_bytes()
    assert 'scans' in capsys.readouterr().out


def test_slam_and_register_take_the_start_pose_at_the_bags_first_odometry(tmp_path) -> None:
    # The scanner starts 1.2 m into the drive (a camera that comes up after the base, or
    # first images lost in the recording): the start pose given is the robot's at the bag's
    # first odometry, as fastslam_node takes it, and the first scan is placed where the
    # odometry has taken the robot since (it was placed at the start pose, 1.2 m off).
    from prior_slam.offline import read_first_scans, run_slam

    bag = tmp_path / 'bag'
    write_bag(bag, scans_from=6)
    run_slam(bag, tmp_path / 'out', initial_pose=(-1.5, 0.0, 0.0))
    traj = read_tum(tmp_path / 'out' / 'trajectory.tum')
    truth = (-1.5 + 0.2 * 6, 0.1 * math.sin(2.0), 0.12)
    assert len(traj) == 10
    assert math.hypot(traj[0, 1] - truth[0], traj[0, 2] - truth[1]) < 0.1, traj[0]
    _scans, poses = read_first_scans(str(bag), 3, (-1.5, 0.0, 0.0))
    assert math.hypot(poses[0][0] - truth[0], poses[0][1] - truth[1]) < 0.1, poses[0]


def test_slam_cli_refuses_an_existing_directory_without_force(small_bag, tmp_path, capsys) -> None:
    out = tmp_path / 'out'
    out.mkdir()
    assert cli_main(['slam', str(small_bag), '-o', str(out), '--no-progress']) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and '--force' in err[0]
    assert cli_main(['slam', str(small_bag), '-o', str(out), '--no-progress', '--force',
                     '--particles', '4']) == 0


def test_slam_cli_force_over_a_run_leaves_only_the_new_runs_snapshots(small_bag, tmp_path,
                                                                      capsys) -> None:
    # Another run's snapshots left beside the new ones would make `evaluate map --snapshots`
    # score a mix of two runs (its "final" F2 an old map's).
    out = tmp_path / 'out'
    assert cli_main(['slam', str(small_bag), '-o', str(out), '--particles', '4',
                     '--snapshot-every', '1', '--no-progress']) == 0
    before = {p.name for p in (out / 'snapshots').glob('map_*.npz')}
    (out / 'snapshots' / 'notes.txt').write_text('mine')
    short = tmp_path / 'short'
    write_bag(short, n=4)
    assert cli_main(['slam', str(short), '-o', str(out), '--particles', '4', '--force',
                     '--snapshot-every', '100', '--no-progress']) == 0
    after = {p.name for p in (out / 'snapshots').glob('map_*.npz')}
    metrics = json.loads((out / 'metrics.json').read_text())
    assert after == {f"map_{metrics['updates']:05d}.npz"}      # the new run's last snapshot
    assert len(before) > len(after)
    assert metrics['stale_snapshots_removed'] == len(before - after)
    assert (out / 'snapshots' / 'notes.txt').read_text() == 'mine'


def test_slam_cli_exits_2_with_one_line_on_an_unreadable_bag(tmp_path, capsys) -> None:
    bad = tmp_path / 'bad.bag'
    bad.write_bytes(b'not a bag at all')
    assert cli_main(['slam', str(bad), '-o', str(tmp_path / 'o'), '--no-progress']) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and 'bad.bag' in err[0]


def test_slam_cli_names_a_topic_of_the_wrong_type_in_one_line(small_bag, tmp_path,
                                                               capsys) -> None:
    for option in (['--scan-topic', '/odom'], ['--odom-topic', '/scan']):
        assert cli_main(['slam', str(small_bag), '-o', str(tmp_path / 'o'), '--no-progress',
                         *option]) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and f"topic {option[1]!r} holds" in err[0], err
        assert option[0] in err[0]


@pytest.mark.parametrize('topic', ['/odom', '/scan'])
def test_slam_leaves_out_one_message_stamped_far_from_its_neighbours(tmp_path, topic) -> None:
    # The first odometry (or scan) stamped 30 s ahead by a driver's clock glitch: every later
    # message looked "older" and half the bag was dropped. Only that one is left out now.
    from prior_slam.offline import run_slam

    bag = tmp_path / 'bag'
    write_bag(bag, n=40, stamp_shift={(topic, 0): 30 * 10**9})
    m = run_slam(bag, tmp_path / 'out').metrics
    kind = ('odometry_stamp_far_from_recording' if topic == '/odom'
            else 'scan_stamp_far_from_recording')
    assert m['skipped'].get(kind) == 1, m['skipped']
    assert m['scans'] >= 39 - (topic == '/odom')
    t = read_tum(tmp_path / 'out' / 'trajectory.tum')[:, 0]
    assert np.all(np.diff(t) > 0)


def test_sensor_pose_of_an_optical_frame_looks_along_its_z_axis() -> None:
    """A depth camera's optical frame (z forward, x right, y down) under base_link, as
    /tf_static carries it: its scan looks along z, so the planar heading is 0, not -90 deg."""
    from types import SimpleNamespace

    from prior_slam.offline import _forward_yaw, sensor_pose_from_tf

    q = SimpleNamespace(x=-0.5, y=0.5, z=-0.5, w=0.5)     # REP 103 optical rotation
    assert _forward_yaw(q, -math.pi / 2) == pytest.approx(0.0, abs=1e-9)
    turned = SimpleNamespace(x=0.0, y=0.0, z=math.sin(0.3), w=math.cos(0.3))   # planar 0.6 rad
    assert _forward_yaw(turned, 0.6) == pytest.approx(0.6)
    static = {'camera_depth_optical_frame': ('camera_link', (0.0, 0.0, 0.0)),
              'camera_link': ('base_link', (0.1, 0.0, 0.25))}
    assert sensor_pose_from_tf(static, 'camera_depth_optical_frame') == pytest.approx(
        (0.1, 0.0, 0.25))


def _mounted_bag(path, rotation, parent='base_link', tf_topic='/tf_static',
                 turn: float = 0.0, flip: bool = False, odom_topic: str = '/odom',
                 base: str = '', busy: int = 0, other_robot: bool = False) -> None:
    """write_bag's room and drive, the scanner in frame 'laser' mounted by ``rotation`` (a
    quaternion x, y, z, w) under ``parent`` on ``tf_topic`` (None: no transform); its beams
    are where such a scanner sees: turned by ``turn`` and, when ``flip``, clockwise.

    The odometry of the robot's ``base`` frame (its child_frame_id; '' leaves it unset) is on
    ``odom_topic``, or as odom -> ``base`` transforms when that is '/tf'. ``busy`` /tf
    messages (odom -> base_link, 1 ms apart) come before the mounting. ``other_robot`` adds a
    second robot's odometry on /tf (robot2/odom -> robot2/base_link, standing still, sent
    three times as often)."""
    from prior_slam.conversions.pose import quaternion_from_yaw, transform_stamped_msg

    occ = room()
    angles = np.radians(np.arange(-90, 90, 2.0))
    with BagWriter(path, compress=False) as bag:
        bag.add_topic('/scan', 'sensor_msgs/msg/LaserScan')
        if odom_topic != '/tf':
            bag.add_topic(odom_topic, 'nav_msgs/msg/Odometry')
        for topic in {tf_topic, '/tf' if busy or odom_topic == '/tf' else None} - {None}:
            bag.add_topic(topic, 'tf2_msgs/msg/TFMessage')
        for k in range(busy):
            tf = transform_stamped_msg((0.0, 0.0, 0.0), (0.0, 0.0, 0.0, 1.0), 'odom',
                                       'base_link', 1 + k * 1_000_000, ROSBAGS)
            bag.write('/tf', 1 + k * 1_000_000, ROSBAGS.new('tf2_msgs/msg/TFMessage',
                                                            transforms=[tf]))
        if tf_topic:
            at = 1 + busy * 1_000_000
            tf = transform_stamped_msg((0.0, 0.0, 0.2), rotation, parent, 'laser', at, ROSBAGS)
            bag.write(tf_topic, at, ROSBAGS.new('tf2_msgs/msg/TFMessage', transforms=[tf]))
        for k in range(16):
            t = 1_000_000_000 + k * 200_000_000
            x, y, yaw = -1.5 + 0.2 * k, 0.1 * math.sin(k / 3), 0.02 * k
            seen = turn + (-angles if flip else angles)
            r = cast_rays(occ, WORLD, x, y, yaw + seen, 6.0).astype(np.float32)
            scan = ROSBAGS.new('sensor_msgs/msg/LaserScan', header=header(ROSBAGS, t, 'laser'),
                               angle_min=float(angles[0]), angle_max=float(angles[-1]),
                               angle_increment=math.radians(2.0), range_min=0.05,
                               range_max=6.0, ranges=r)
            if odom_topic == '/tf':
                tf = transform_stamped_msg((x, y, 0.0), quaternion_from_yaw(yaw), 'odom', base,
                                           t - 1000, ROSBAGS)
                bag.write('/tf', t - 1000, ROSBAGS.new('tf2_msgs/msg/TFMessage',
                                                       transforms=[tf]))
                for j in range(3 if other_robot else 0):
                    tf = transform_stamped_msg((2.0, 1.0, 0.0), (0.0, 0.0, 0.0, 1.0),
                                               'robot2/odom', 'robot2/base_link',
                                               t - 900 + j, ROSBAGS)
                    bag.write('/tf', t - 900 + j, ROSBAGS.new('tf2_msgs/msg/TFMessage',
                                                              transforms=[tf]))
            else:
                od = ROSBAGS.new('nav_msgs/msg/Odometry',
                                 header=header(ROSBAGS, t - 1000, 'odom'), child_frame_id=base)
                fill_pose(od.pose.pose, x, y, yaw)
                bag.write(odom_topic, t - 1000, od)
            bag.write('/scan', t, scan)
    return occ


@pytest.mark.parametrize('case', ['upright', 'upside_down', 'namespaced', 'on_tf', 'unplaced',
                                  'chassis', 'on_busy_tf', 'odom_on_tf'])
def test_slam_takes_the_scanners_mount_from_wherever_the_bag_has_it(tmp_path, capsys,
                                                                     case) -> None:
    # An upside-down lidar (roll pi), a TurtleBot 4's namespaced /robot1/tf_static with a
    # lidar turned 90 deg under robot1/base_link, and a mount sent on /tf (ROS 1's
    # static_transform_publisher) all map the room where it is; a mount the bag does not
    # have is mapped at the base, with a warning. So does a lidar on a base frame named
    # otherwise (the odometry's child frame), a mount sent on /tf after 300 other /tf
    # messages, and a robot whose odometry is only on /tf (odom -> base_footprint).
    half = math.sqrt(0.5)
    bag = tmp_path / case
    kwargs = {'upright': dict(rotation=(0.0, 0.0, 0.0, 1.0)),
              'upside_down': dict(rotation=(1.0, 0.0, 0.0, 0.0), flip=True),
              'namespaced': dict(rotation=(0.0, 0.0, half, half), turn=math.pi / 2,
                                 parent='robot1/base_link', tf_topic='/robot1/tf_static'),
              'on_tf': dict(rotation=(0.0, 0.0, half, half), turn=math.pi / 2, tf_topic='/tf'),
              'unplaced': dict(rotation=(0.0, 0.0, 0.0, 1.0), tf_topic=None),
              'chassis': dict(rotation=(0.0, 0.0, half, half), turn=math.pi / 2,
                              parent='chassis', base='chassis'),
              'on_busy_tf': dict(rotation=(0.0, 0.0, half, half), turn=math.pi / 2,
                                 tf_topic='/tf', busy=300),
              'odom_on_tf': dict(rotation=(0.0, 0.0, half, half), turn=math.pi / 2,
                                 parent='base_footprint', odom_topic='/tf',
                                 base='base_footprint')}[case]
    occ = _mounted_bag(bag, **kwargs)
    out = tmp_path / 'out'
    assert cli_main(['slam', str(bag), '-o', str(out), '--no-progress']) == 0
    err = capsys.readouterr().err
    metrics = json.loads((out / 'metrics.json').read_text())
    assert metrics['sensor_upside_down'] is (case == 'upside_down')
    m = load_map(out / 'map.yaml')
    walls = np.argwhere(m.data > 50)
    # the map frame is the robot's start, (-1.5, 0, 0) in the room
    xs = m.spec.origin_x + (walls[:, 1] + 0.5) * m.spec.resolution - 1.5
    ys = m.spec.origin_y + (walls[:, 0] + 0.5) * m.spec.resolution
    r, c = WORLD.world_to_cell(xs, ys)
    ok = (r >= 0) & (r < WORLD.height) & (c >= 0) & (c < WORLD.width)
    near = np.zeros(len(xs), bool)
    for dr in (-1, 0, 1):
        for dc in (-1, 0, 1):
            rr = np.clip(r + dr, 0, WORLD.height - 1)
            cc = np.clip(c + dc, 0, WORLD.width - 1)
            near |= ok & occ[rr, cc]
    assert len(walls) > 100
    if case == 'unplaced':
        assert "frame 'laser'" in err and '--sensor-pose' in err
        assert metrics['warnings'] and metrics['sensor_pose_source'] == 'none'
    else:
        assert near.mean() > 0.9, (case, near.mean())
        assert metrics['sensor_pose_source'] == 'tf'
        assert 'do not place it' not in err
    note = 'odometry: the odom -> base_footprint transforms on /tf'
    assert (note in err) is (case == 'odom_on_tf')


def test_slam_names_the_odometry_topic_the_bag_has_instead_of_odom(tmp_path, capsys) -> None:
    # one Odometry topic under another name (a ground truth is not one): named, not guessed
    bag = tmp_path / 'wheel'
    _mounted_bag(bag, (0.0, 0.0, 0.0, 1.0), odom_topic='/wheel/odom')
    assert cli_main(['slam', str(bag), '-o', str(tmp_path / 'out'), '--no-progress']) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "no topic '/odom'" in err[0], err
    assert '--odom-topic /wheel/odom' in err[0]
    assert not (tmp_path / 'out').exists()


def test_slam_reads_odometry_from_tf_when_asked(tmp_path, capsys) -> None:
    # --odom-topic /tf takes the odom -> base transforms even when the bag has an /odom
    bag = tmp_path / 'both'
    _mounted_bag(bag, (0.0, 0.0, 0.0, 1.0), odom_topic='/tf', base='base_link')
    out = tmp_path / 'out'
    assert cli_main(['slam', str(bag), '-o', str(out), '--no-progress',
                     '--odom-topic', '/tf']) == 0
    err = capsys.readouterr().err
    assert 'odometry: the odom -> base_link transforms on /tf' in err
    assert 'no Odometry topic' not in err
    assert json.loads((out / 'metrics.json').read_text())['scans'] == 16


def test_slam_takes_the_tf_odometry_of_the_robot_that_carries_the_scanner(tmp_path,
                                                                          capsys) -> None:
    # two robots' odometry on /tf: the other one's, sent more often, was taken, and the
    # scanner mapped as if it rode on a robot standing still
    bag = tmp_path / 'two'
    _mounted_bag(bag, (0.0, 0.0, 0.0, 1.0), odom_topic='/tf', base='base_link',
                 other_robot=True)
    out = tmp_path / 'out'
    assert cli_main(['slam', str(bag), '-o', str(out), '--no-progress']) == 0
    err = capsys.readouterr().err
    assert 'odometry: the odom -> base_link transforms on /tf' in err, err
    from prior_slam.io.trajectory import read_tum

    traj = read_tum(out / 'trajectory.tum')
    assert traj[-1, 1] - traj[0, 1] == pytest.approx(3.0, abs=0.1)   # it drove 3 m


def _room_prior(tmp_path):
    """WORLD's room as a prior file, in the room's frame."""
    from prior_slam.core.prior import PriorGrid
    from prior_slam.io.prior_file import save_prior

    occ = room()
    prior = PriorGrid(p_occ=np.where(occ, 0.9, 0.2), spec=WORLD, walls=occ,
                      inside=np.ones(WORLD.shape, bool), unknown=np.zeros(WORLD.shape, bool))
    save_prior(tmp_path / 'room_prior', prior)
    return tmp_path / 'room_prior.yaml'


def test_register_warns_of_an_unplaced_scanner_and_says_so_when_it_refuses(tmp_path,
                                                                           capsys) -> None:
    # a lidar turned 90 deg that the bag does not place: the scans look turned, and the
    # refusal names the mounting, not only the drawing
    prior = _room_prior(tmp_path)
    bag = tmp_path / 'unplaced'
    _mounted_bag(bag, (0.0, 0.0, 0.0, 1.0), tf_topic=None, turn=math.pi / 2)
    argv = ['register', str(prior), str(bag), '-o', str(tmp_path / 'reg.yaml'),
            '--initial-pose', '-1.5', '0', '0']
    assert cli_main(argv) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 2, err
    assert err[0].startswith('warning: ') and "frame 'laser'" in err[0]
    assert 'registration' in err[1] and "check the scanner's mounting" in err[1]
    assert "frame 'laser'" in err[1] and '--sensor-pose' in err[1]
    # placed by hand, it registers, and nothing is said of the mounting
    assert cli_main([*argv, '--sensor-pose', '0', '0', str(math.pi / 2)]) == 0
    assert 'laser' not in capsys.readouterr().err


def test_slam_warns_when_the_first_scans_miss_the_priors_walls(tmp_path, capsys) -> None:
    # The arena drawing where it belongs fits the bag's first scans; placed a metre off (or at
    # the wrong scale, or another floor's) it would pull the filter to its walls: warned.
    from pathlib import Path

    from prior_slam.core.registration import apply_correction
    from prior_slam.io.prior_file import load_prior, save_prior

    repo = Path(__file__).resolve().parents[1]
    assert cli_main(['prior', str(repo / 'config' / 'plans' / 'arena.yaml'), '-o',
                     str(tmp_path / 'arena')]) == 0
    save_prior(tmp_path / 'off', apply_correction(load_prior(tmp_path / 'arena.yaml'),
                                                  (0.7, -0.7, 0.0)))
    capsys.readouterr()
    for name, warned in (('arena', False), ('off', True)):
        out = tmp_path / f'run_{name}'
        assert cli_main(['slam', str(repo / 'bags' / 'arena_short'), '-o', str(out),
                         '--prior', str(tmp_path / f'{name}.yaml'), '--initial-pose', '1.025',
                         '1.025', '0', '--no-progress']) == 0
        err = capsys.readouterr().err
        assert ('of the prior\'s walls where its drawing is placed' in err) is warned, err
        assert any('prior-slam register' in w for w in json.loads(
            (out / 'metrics.json').read_text())['warnings']) is warned


def test_slam_cli_warns_when_a_prior_comes_without_a_start_pose(small_bag, tmp_path,
                                                                capsys) -> None:
    # A prior fixes the map frame: a run that starts the robot at its origin by default maps
    # the scans against the drawing from the wrong place, so the user is told once.
    from prior_slam.core.prior import PriorGrid
    from prior_slam.io.prior_file import save_prior

    occ = np.zeros(WORLD.shape, dtype=bool)
    occ[:2, :] = occ[-2:, :] = occ[:, :2] = occ[:, -2:] = True
    p = np.where(occ, 0.8, 0.1)
    no = np.zeros(WORLD.shape, dtype=bool)
    save_prior(tmp_path / 'prior', PriorGrid(p, WORLD, occ, ~no, no))
    prior = str(tmp_path / 'prior.yaml')
    args = ['slam', str(small_bag), '--prior', prior, '--particles', '4', '--no-progress']
    assert cli_main([*args, '-o', str(tmp_path / 'a')]) == 0
    assert '--initial-pose' in capsys.readouterr().err
    assert cli_main([*args, '-o', str(tmp_path / 'b'), '--initial-pose', '-1.5', '0', '0']) == 0
    assert '--initial-pose' not in capsys.readouterr().err


def _write_depth_bag(path, images, info_at: int = 0, ros1: bool = False,
                     compressed: bool = False, prefix: str = '/camera/depth',
                     info: bool = True) -> None:
    """A bag with odometry and depth images of a wall 2 m ahead on ``prefix``/image_raw;
    camera info (on ``prefix``/camera_info, unless not ``info``) first written with image
    ``info_at``. ``images`` items: 'mm' (16UC1), 'inf' (32FC1, left half +inf), 'rgb' (a
    colour image on the depth topic)."""
    from prior_slam.conversions.image import camera_info_msg, depth_image_msg
    from prior_slam.core.depth import Intrinsics

    intr = Intrinsics(fx=60.0, fy=60.0, cx=39.5, cy=29.5, width=80, height=60)
    if ros1:
        from rosbags.rosbag1 import Writer
        from rosbags.typesys import Stores, get_typestore

        store = get_typestore(Stores.ROS1_NOETIC)
        t = store.types
        with Writer(path) as w:
            conns = {topic: w.add_connection(topic, ty, typestore=store) for topic, ty in (
                ('/odom', 'nav_msgs/msg/Odometry'), ('/camera/depth/image_raw',
                 'sensor_msgs/msg/Image'), ('/camera/depth/camera_info',
                                            'sensor_msgs/msg/CameraInfo'))}
            for i in range(len(images)):
                ns = 1_000_000_000 + i * 100_000_000
                hdr = t['std_msgs/msg/Header'](seq=i, stamp=t['builtin_interfaces/msg/Time'](
                    sec=ns // 10**9, nanosec=ns % 10**9), frame_id='base_link')
                pose = t['geometry_msgs/msg/Pose'](
                    position=t['geometry_msgs/msg/Point'](x=0.02 * i, y=0.0, z=0.0),
                    orientation=t['geometry_msgs/msg/Quaternion'](x=0.0, y=0.0, z=0.0, w=1.0))
                zero = t['geometry_msgs/msg/Vector3'](x=0.0, y=0.0, z=0.0)
                od = t['nav_msgs/msg/Odometry'](
                    header=hdr, child_frame_id='base_link',
                    pose=t['geometry_msgs/msg/PoseWithCovariance'](pose=pose,
                                                                    covariance=np.zeros(36)),
                    twist=t['geometry_msgs/msg/TwistWithCovariance'](
                        twist=t['geometry_msgs/msg/Twist'](linear=zero, angular=zero),
                        covariance=np.zeros(36)))
                w.write(conns['/odom'], ns, store.serialize_ros1(od, 'nav_msgs/msg/Odometry'))
                k = [intr.fx, 0.0, intr.cx, 0.0, intr.fy, intr.cy, 0.0, 0.0, 1.0]
                roi = t['sensor_msgs/msg/RegionOfInterest'](x_offset=0, y_offset=0, height=0,
                                                             width=0, do_rectify=False)
                info = t['sensor_msgs/msg/CameraInfo'](
                    header=hdr, height=intr.height, width=intr.width, distortion_model='plumb_bob',
                    D=np.zeros(5), K=np.array(k), R=np.eye(3).ravel(), P=np.zeros(12),
                    binning_x=0, binning_y=0, roi=roi)
                w.write(conns['/camera/depth/camera_info'], ns,
                        store.serialize_ros1(info, 'sensor_msgs/msg/CameraInfo'))
                a = np.full((intr.height, intr.width), 2000, '<u2')
                im = t['sensor_msgs/msg/Image'](header=hdr, height=intr.height, width=intr.width,
                                                encoding='16UC1', is_bigendian=0,
                                                step=2 * intr.width, data=a.view(np.uint8).ravel())
                w.write(conns['/camera/depth/image_raw'], ns,
                        store.serialize_ros1(im, 'sensor_msgs/msg/Image'))
        return
    with BagWriter(path, compress=False) as bag:
        bag.add_topic('/odom', 'nav_msgs/msg/Odometry')
        depth = f'{prefix}/image_raw' + ('/compressedDepth' if compressed else '')
        bag.add_topic(depth, 'sensor_msgs/msg/CompressedImage' if compressed
                      else 'sensor_msgs/msg/Image')
        if info:
            bag.add_topic(f'{prefix}/camera_info', 'sensor_msgs/msg/CameraInfo')
        for i, kind in enumerate(images):
            t = 1_000_000_000 + i * 100_000_000
            od = ROSBAGS.new('nav_msgs/msg/Odometry', header=header(ROSBAGS, t - 1000, 'odom'))
            fill_pose(od.pose.pose, 0.02 * i, 0.0, 0.0)
            bag.write('/odom', t - 1000, od)
            if kind == 'rgb':
                img = ROSBAGS.new('sensor_msgs/msg/Image', header=header(ROSBAGS, t, 'base_link'),
                                  height=intr.height, width=intr.width, encoding='rgb8',
                                  is_bigendian=0, step=3 * intr.width,
                                  data=np.zeros(3 * intr.width * intr.height, np.uint8))
            elif kind == 'inf':
                m = np.full((intr.height, intr.width), 2.0, np.float32)
                m[:, :intr.width // 2] = np.inf
                img = ROSBAGS.new('sensor_msgs/msg/Image', header=header(ROSBAGS, t, 'base_link'),
                                  height=intr.height, width=intr.width, encoding='32FC1',
                                  is_bigendian=0, step=4 * intr.width,
                                  data=m.astype('<f4').reshape(-1).view(np.uint8))
            elif compressed:
                from prior_slam.conversions.image import compressed_depth_msg

                img = compressed_depth_msg(np.full((intr.height, intr.width), 2000, np.uint16),
                                           t, 'base_link', ROSBAGS)
            else:
                img = depth_image_msg(np.full((intr.height, intr.width), 2000, np.uint16),
                                      '16UC1', t, 'base_link', ROSBAGS)
            bag.write(depth, t, img)
            if info and i >= info_at:
                bag.write(f'{prefix}/camera_info', t + 1,
                          camera_info_msg(intr, t, 'base_link', ROSBAGS))


def _depth_source(path):
    from prior_slam.offline import as_scan, open_scans

    out = []
    with BagReader(path) as reader:
        for _, item in open_scans(reader, path).source:
            try:
                out.append(as_scan(item))
            except PriorSlamError as err:
                out.append(err)
    return out


def test_slam_takes_the_compressed_depth_topic_when_the_raw_one_is_absent(tmp_path) -> None:
    # A bag recorded with image_transport's compressedDepth only, as convert-depth reads it
    path = tmp_path / 'bag'
    _write_depth_bag(path, ['mm', 'mm', 'mm'], compressed=True)
    scans = _depth_source(path)
    assert len(scans) == 3 and all(isinstance(s, Scan) for s in scans)
    np.testing.assert_allclose(scans[0].ranges.min(), 2.0, rtol=1e-3)


def test_slam_depth_path_keeps_no_return_beams_and_converts_images_before_camera_info(
        tmp_path) -> None:
    # 32FC1 +inf says "nothing within range": a no-return beam that clears free space, as
    # convert-depth and depth_to_scan_node make it. Images recorded before the first camera
    # info are converted with it (a camera's intrinsics do not change).
    path = tmp_path / 'bag'
    _write_depth_bag(path, ['mm', 'inf', 'mm', 'inf'], info_at=2)
    scans = _depth_source(path)
    assert len(scans) == 4 and all(isinstance(s, Scan) for s in scans)
    far = scans[1].ranges
    assert np.isposinf(far).sum() >= 35 and not np.isnan(far).any()
    assert np.isfinite(scans[0].ranges).all()
    np.testing.assert_allclose(scans[0].ranges.min(), 2.0, rtol=1e-3)


def test_slam_drops_a_malformed_depth_image_and_goes_on(tmp_path) -> None:
    path = tmp_path / 'bag'
    _write_depth_bag(path, ['mm', 'mm', 'rgb', 'mm', 'mm'])
    out = tmp_path / 'run'
    assert cli_main(['slam', str(path), '-o', str(out), '--particles', '4',
                     '--no-progress']) == 0
    metrics = json.loads((out / 'metrics.json').read_text())
    assert metrics['source'] == 'depth' and metrics['scans'] == 4
    assert metrics['skipped'] == {'bad_depth_image': 1}
    assert "'rgb8'" in metrics['skip_reasons']['bad_depth_image']


def test_slam_reads_a_ros1_depth_bag(tmp_path) -> None:
    # ROS 1 names the camera matrix K, not k
    path = tmp_path / 'depth.bag'
    _write_depth_bag(path, ['mm'] * 6, ros1=True)
    scans = _depth_source(path)
    assert len(scans) == 6 and all(isinstance(s, Scan) for s in scans)
    np.testing.assert_allclose(scans[0].ranges.min(), 2.0, rtol=1e-3)


def test_slam_drops_odometry_that_goes_back_in_time_as_the_node_does(tmp_path) -> None:
    # A message stamped 2 s early carrying a later pose: sorted into the history it would bend
    # the trajectory; dropped, the run is the clean bag's.
    clean = tmp_path / 'clean'
    write_bag(clean)
    with BagReader(clean) as r:
        late = [m for _, t, m in r.messages(['/odom'])][12]
    extra = tmp_path / 'extra'
    with BagReader(clean) as r, BagWriter(extra, compress=False) as w:
        for topic in r.topics:
            w.add_topic(topic, r.topics[topic])
        for topic, t, msg in r.messages():
            w.write(topic, t, msg)
            if topic == '/odom' and t == 1_000_000_000 + 8 * 200_000_000 - 1000:
                early = ROSBAGS.new('nav_msgs/msg/Odometry',
                                    header=header(ROSBAGS, t - 2_000_000_000, 'odom'))
                early.pose.pose = late.pose.pose
                w.write('/odom', t + 1, early)
    runs = {}
    for name, bag in (('clean', clean), ('extra', extra)):
        out = tmp_path / f'run_{name}'
        assert cli_main(['slam', str(bag), '-o', str(out), '--particles', '4', '--seed', '1',
                         '--no-progress']) == 0
        runs[name] = (read_tum(out / 'trajectory.tum'),
                      json.loads((out / 'metrics.json').read_text()))
    np.testing.assert_array_equal(runs['extra'][0], runs['clean'][0])
    assert runs['extra'][1]['skipped'] == {'odometry_backwards': 1}


def test_slam_depth_options_reach_the_conversion(tmp_path) -> None:
    # A camera whose 16-bit units are not millimetres (TUM's 1/5000 m, here 1/2000 m): the
    # wall 2000 units ahead is at 1 m, not 2 m.
    path = tmp_path / 'bag'
    _write_depth_bag(path, ['mm'] * 5)
    walls_x = {}
    for name, extra in (('mm', []), ('half', ['--depth-scale', '0.0005'])):
        out = tmp_path / name
        assert cli_main(['slam', str(path), '-o', str(out), '--particles', '4',
                         '--no-progress', *extra]) == 0
        m = load_map(out / 'map.yaml')
        rows, cols = np.nonzero(m.data == 100)
        xs, _ = m.spec.cell_to_world(rows, cols)
        walls_x[name] = float(np.median(xs))
    assert walls_x['mm'] == pytest.approx(2.0, abs=0.15)
    assert walls_x['half'] == pytest.approx(1.0, abs=0.15)
    assert cli_main(['slam', str(path), '-o', str(tmp_path / 'bad'), '--range-max', '-1',
                     '--no-progress']) == 2


def _turn_in_a_gap_bag(path) -> list[tuple[float, float, float, float]]:
    """The robot drives 1 m along x, turns 90 deg on the spot and drives 1 m along y; the
    odometry is silent for the 3 s around the turn while the scanner goes on. Returns the true
    (t s, x, y, yaw) of each scan."""
    occ = room()
    angles = np.radians(np.arange(-90, 90, 2.0))

    def truth(t: float) -> tuple[float, float, float]:
        if t < 4.0:
            return -2.0 + 0.25 * t, -1.0, 0.0
        if t < 5.0:
            return -1.0, -1.0, (t - 4.0) * math.pi / 2
        return -1.0, -1.0 + 0.25 * (t - 5.0), math.pi / 2

    scans = []
    with BagWriter(path, compress=False) as bag:
        bag.add_topic('/scan', 'sensor_msgs/msg/LaserScan')
        bag.add_topic('/odom', 'nav_msgs/msg/Odometry')
        for k in range(181):                       # odometry at 20 Hz for 9 s
            t = k * 0.05
            if 3.0 < t < 6.0:
                continue                           # the gap
            ns = 1_000_000_000 + int(round(t * 1e9))
            od = ROSBAGS.new('nav_msgs/msg/Odometry', header=header(ROSBAGS, ns, 'odom'))
            fill_pose(od.pose.pose, *truth(t))
            bag.write('/odom', ns, od)
        for k in range(45):                        # scans at 5 Hz
            t = k * 0.2 + 0.01
            x, y, yaw = truth(t)
            ns = 1_000_000_000 + int(round(t * 1e9))
            r = cast_rays(occ, WORLD, x, y, yaw + angles, 6.0).astype(np.float32)
            scan = ROSBAGS.new('sensor_msgs/msg/LaserScan',
                               header=header(ROSBAGS, ns, 'base_link'),
                               angle_min=float(angles[0]), angle_max=float(angles[-1]),
                               angle_increment=math.radians(2.0), range_min=0.05,
                               range_max=6.0, ranges=r)
            bag.write('/scan', ns, scan)
            scans.append((t, x, y, yaw))
    return scans


def test_slam_drops_the_scans_inside_a_gap_in_the_odometry(tmp_path, capsys) -> None:
    # Interpolated through the gap, the 90 deg turn would be spread over 3 s of straight
    # driving; as fastslam_node, the scans inside the gap are dropped instead and the run goes
    # on from the first scan after it with the odometry's whole motion.
    bag = tmp_path / 'bag'
    truth = _turn_in_a_gap_bag(bag)
    inside = [t for t, *_ in truth if 3.0 < t < 6.0]
    out = tmp_path / 'run'
    assert cli_main(['slam', str(bag), '-o', str(out), '--particles', '4', '--seed', '1',
                     '--no-progress', '--initial-pose', '-2', '-1', '0']) == 0
    err = capsys.readouterr().err
    metrics = json.loads((out / 'metrics.json').read_text())
    assert metrics['skipped'] == {'scan_odom_gap': len(inside)}
    assert 'falls in a 3.0 s gap in the odometry' in metrics['skip_reasons']['scan_odom_gap']
    assert f'{len(inside)} scans fell in 1 gap in the odometry longer than odom_max_gap 1 s' \
        in err
    traj = read_tum(out / 'trajectory.tum')
    assert not ((traj[:, 0] - 1.0 > 3.0) & (traj[:, 0] - 1.0 < 6.0)).any()
    end = truth[-1]
    assert math.hypot(traj[-1, 1] - end[1], traj[-1, 2] - end[2]) < 0.1
    # the limit is the user's: with none, every scan is kept (and given an interpolated pose)
    out0 = tmp_path / 'run0'
    assert cli_main(['slam', str(bag), '-o', str(out0), '--particles', '4', '--seed', '1',
                     '--no-progress', '--initial-pose', '-2', '-1', '0',
                     '--odom-max-gap', '0']) == 0
    assert json.loads((out0 / 'metrics.json').read_text())['skipped'] == {}
    assert len(read_tum(out0 / 'trajectory.tum')) == len(truth)


def test_slam_odom_max_gap_comes_from_the_config_file_and_is_checked(tmp_path, capsys) -> None:
    bag = tmp_path / 'bag'
    _turn_in_a_gap_bag(bag)
    cfg = tmp_path / 'fastslam.yaml'
    cfg.write_text('fastslam_node:\n  ros__parameters:\n    odom_max_gap: 5.0\n'
                   '    particles: 4\n')
    out = tmp_path / 'run'
    assert cli_main(['slam', str(bag), '-o', str(out), '--config', str(cfg),
                     '--no-progress']) == 0
    assert json.loads((out / 'metrics.json').read_text())['skipped'] == {}
    capsys.readouterr()
    assert cli_main(['slam', str(bag), '-o', str(tmp_path / 'bad'), '--odom-max-gap', '-1',
                     '--no-progress']) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err == ['prior-slam slam: error: odom_max_gap must be a positive number of seconds, got -1.0']


def _optical_bag(path, upside_down: bool) -> None:
    """A still robot whose depth camera (frame 'optical', on /tf_static under base_link) sees a
    wall 2 m ahead and a box 1 m away on the robot's right; ``upside_down``: the camera is
    rolled 180 deg about its optical axis, so the box is on the image's left."""
    from prior_slam.conversions.image import camera_info_msg, depth_image_msg
    from prior_slam.conversions.pose import transform_stamped_msg
    from prior_slam.core.depth import Intrinsics
    from prior_slam.sim_record import optical_rotation

    intr = Intrinsics(fx=60.0, fy=60.0, cx=39.5, cy=29.5, width=80, height=60)
    qx, qy, qz, qw = optical_rotation(0.0)
    if upside_down:       # q * (0, 0, 1, 0): half a turn about the optical z axis
        qx, qy, qz, qw = qy, -qx, qw, -qz
    img = np.full((intr.height, intr.width), 2000, np.uint16)
    right = slice(60, 80) if not upside_down else slice(0, 20)
    img[:, right] = 1000
    with BagWriter(path, compress=False) as bag:
        bag.add_topic('/odom', 'nav_msgs/msg/Odometry')
        bag.add_topic('/tf_static', 'tf2_msgs/msg/TFMessage')
        bag.add_topic('/camera/depth/image_raw', 'sensor_msgs/msg/Image')
        bag.add_topic('/camera/depth/camera_info', 'sensor_msgs/msg/CameraInfo')
        tf = transform_stamped_msg((0.0, 0.0, 0.3), (qx, qy, qz, qw), 'base_link', 'optical',
                                   1, ROSBAGS)
        bag.write('/tf_static', 1, ROSBAGS.new('tf2_msgs/msg/TFMessage', transforms=[tf]))
        for i in range(4):
            t = 1_000_000_000 + i * 100_000_000
            od = ROSBAGS.new('nav_msgs/msg/Odometry', header=header(ROSBAGS, t - 1000, 'odom'))
            fill_pose(od.pose.pose, 0.0, 0.0, 0.0)
            bag.write('/odom', t - 1000, od)
            bag.write('/camera/depth/camera_info', t, camera_info_msg(intr, t, 'optical', ROSBAGS))
            bag.write('/camera/depth/image_raw', t,
                      depth_image_msg(img, '16UC1', t, 'optical', ROSBAGS))


@pytest.mark.parametrize('upside_down', [False, True])
def test_slam_turns_over_the_scans_of_an_upside_down_depth_camera(tmp_path, upside_down) -> None:
    # A camera rolled 180 deg about its optical axis sees the robot's right on its image's
    # left: its scans are mirrored, as an upside-down scanner's, so the box stays on the right.
    from prior_slam.offline import read_first_scans, run_slam

    bag = tmp_path / 'bag'
    _optical_bag(bag, upside_down)
    m = run_slam(bag, tmp_path / 'out').metrics
    assert m['source'] == 'depth' and m['sensor_upside_down'] is upside_down
    grid = load_map(tmp_path / 'out' / 'map.yaml')
    cells = np.argwhere(grid.data > 50)
    xs = grid.spec.origin_x + (cells[:, 1] + 0.5) * grid.spec.resolution
    ys = grid.spec.origin_y + (cells[:, 0] + 0.5) * grid.spec.resolution
    box = (xs > 0.8) & (xs < 1.2)
    assert box.sum() >= 3 and (ys[box] < 0.0).all(), ys[box]
    # `register` reads the first scans the same way
    scans, _ = read_first_scans(str(bag), 1, (0.0, 0.0, 0.0))
    near = scans[0].angles[np.asarray(scans[0].ranges) < 1.5]
    assert near.size and (near < 0.0).all()


def test_slam_finds_the_camera_info_beside_a_named_depth_topic(tmp_path, capsys) -> None:
    # `--depth-topic /kinect/depth/image_raw` without --camera-info-topic: the camera info is
    # the one beside it, as convert-depth finds it, not the default /camera/depth/camera_info
    bag = tmp_path / 'bag'
    _write_depth_bag(bag, ['mm'] * 4, prefix='/kinect/depth')
    assert cli_main(['slam', str(bag), '-o', str(tmp_path / 'out'), '--no-progress',
                     '--depth-topic', '/kinect/depth/image_raw']) == 0
    m = json.loads((tmp_path / 'out' / 'metrics.json').read_text())
    assert m['source'] == 'depth' and m['scans'] == 4
    # no camera info anywhere: what is missing is named
    bare = tmp_path / 'bare'
    _write_depth_bag(bare, ['mm'] * 2, prefix='/kinect/depth', info=False)
    capsys.readouterr()
    assert cli_main(['slam', str(bare), '-o', str(tmp_path / 'o2'), '--no-progress',
                     '--depth-topic', '/kinect/depth/image_raw']) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "'/kinect/depth/image_raw' has no camera info" in err[0], err
    assert '--camera-info-topic' in err[0]
    # a camera info topic named but not in the bag is named
    assert cli_main(['slam', str(bag), '-o', str(tmp_path / 'o3'), '--no-progress',
                     '--depth-topic', '/kinect/depth/image_raw',
                     '--camera-info-topic', '/nope']) == 2
    assert "'/nope' is not in the bag" in capsys.readouterr().err
    # neither a scan topic nor the depth topic
    assert cli_main(['slam', str(bag), '-o', str(tmp_path / 'o4'), '--no-progress']) == 2
    err = capsys.readouterr().err
    assert "no topic '/scan' and no depth topic '/camera/depth/image_raw'" in err, err
