"""End to end: a short bag through prior_map_node, depth_to_scan_node and fastslam_node over DDS.

`prior-slam demo` machinery on bags/arena_short (16 s: the robot turns a circle in room A of the
arena, one depth image per pose): bringup starts the three nodes and the player as processes,
the demo process scores every map on /map_probability live, and the saved map and trajectory
are checked against the bag's true grid and /ground_truth.

Thresholds, from measured runs of this bag (the online filter is not bit-for-bit repeatable
because message timing varies): earlier three at rate 2 and two at rate 4 gave, with the
informative prior, final F2 0.68 - 0.83 and ATE in the map frame 0.12 - 0.22 m; the current
filter, four runs at rate 2, F2 0.92 and 0.056 m; the uninformative prior 0.12 - 0.14 F2.
The test asks F2 >= 0.5 with the plan's prior, at least 0.3 F2 points above the uninformative
run, and ATE <= 0.4 m (the arena is 3 x 4 m; twice the worst measured error): a broken link in
the chain (no scans, wrong frame, prior not received, a lost map) falls far below these.
"""
from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

from prior_slam.conversions.family import ROSBAGS, header

REPO = Path(__file__).resolve().parents[1]
BAG = REPO / 'bags' / 'arena_short'


@pytest.fixture(scope='module')
def demo_run(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, dict]:
    from prior_slam.demo import DemoOptions, run_demo

    if not (BAG / 'metadata.yaml').is_file():
        pytest.skip(f'{BAG} is not in this tree (scripts/make_bags.sh records it)')
    out = tmp_path_factory.mktemp('pipeline') / 'demo'
    with open(out.parent / 'stdout.txt', 'w', encoding='utf-8') as stream:
        code = run_demo(DemoOptions(bag=BAG, output=out, rate=2.0), out=stream)
    text = (out.parent / 'stdout.txt').read_text()
    assert code == 0, text + (out / 'nodes.log').read_text()
    return out, json.loads((out / 'metrics.json').read_text())


def _what_came(out: Path) -> str:
    """The nodes' lines on what was played, received and dropped: what a failure report needs
    to tell a message lost on the way from a filter that went wrong."""
    keys = ('[bag_player_node]', 'received', 'dropped', 'mapping started', 'WARN')
    return '\n'.join(line for line in (out / 'nodes.log').read_text().splitlines()
                     if any(k in line for k in keys) and 'tf2_msgs' not in line)


def test_pipeline_maps_the_short_bag_well_with_the_informative_prior(demo_run):
    out, metrics = demo_run
    inf = metrics['runs']['informative']
    assert inf['f2'] >= 0.5, _what_came(out)
    assert inf['poses'] >= 5  # the filter updated at the stops, not only the prior was scored


def test_pipeline_informative_prior_beats_the_uninformative_one(demo_run):
    _out, metrics = demo_run
    inf, uni = metrics['runs']['informative'], metrics['runs']['uninformative']
    assert uni['f2'] > 0.0  # the uninformative run mapped walls too
    assert inf['f2'] - uni['f2'] >= 0.3
    assert metrics['gain']['f2_points'] == pytest.approx(inf['f2'] - uni['f2'])


def test_pipeline_pose_follows_ground_truth_with_the_informative_prior(demo_run):
    out, metrics = demo_run
    assert metrics['runs']['informative']['ate_map_frame_m'] <= 0.4, _what_came(out)


def test_pipeline_scores_maps_received_over_dds_during_the_run(demo_run):
    _out, metrics = demo_run
    for run in metrics['runs'].values():
        series = run['f2_over_time']
        assert run['maps_scored_live'] == len(series) >= 2
        times = [t for t, _ in series]
        assert times == sorted(times)
        assert all(0.0 <= f2 <= 1.0 for _, f2 in series)


def test_pipeline_leaves_maps_trajectories_and_the_figure(demo_run):
    out, _metrics = demo_run
    for prior in ('informative', 'uninformative'):
        for name in ('map.yaml', 'map.pgm', 'map_probability.yaml', 'map.png',
                     'trajectory.tum'):
            assert (out / prior / name).is_file(), f'{prior}/{name}'
    for name in ('ground_truth.tum', 'demo.png', 'metrics.json', 'nodes.log', '.prior_slam_demo'):
        assert (out / name).is_file(), name
    assert not list(out.parent.glob('.demo.*'))  # the temporary folder was renamed into place


def _odometry(t_ns: int, frame: str, x: float, yaw: float):
    from prior_slam.conversions.pose import fill_pose

    msg = ROSBAGS.new('nav_msgs/msg/Odometry', header=header(ROSBAGS, t_ns, frame),
                      child_frame_id='base_link')
    fill_pose(msg.pose.pose, x, 1.0, yaw)
    return msg


@pytest.mark.parametrize('odom_from_s, want_x', [(10.0, 2.0), (0.0, 1.0)])
def test_the_demo_starts_the_robot_at_the_truth_of_the_first_odometry(tmp_path, odom_from_s,
                                                                      want_x):
    # Ground truth (motion capture) from 0 s, the base driver from 10 s, the robot driving at
    # 0.1 m/s meanwhile: fastslam_node takes initial_pose at the first odometry it hears, so
    # the demo must give the truth there (it gave the truth at 0 s, 1 m and 90 degrees off).
    from prior_slam.offline import pose_at_first_odometry, read_ground_truth
    from prior_slam.io.bag import BagWriter

    t0 = 1_700_000_000_000_000_000
    bag = tmp_path / 'bag'
    with BagWriter(bag) as w:
        w.add_topic('/ground_truth', 'nav_msgs/msg/Odometry')
        w.add_topic('/odom', 'nav_msgs/msg/Odometry')
        w.add_topic('/scan', 'sensor_msgs/msg/LaserScan')
        for k in range(201):                                        # 20 s at 10 Hz
            t = t0 + k * 100_000_000
            s = k * 0.1
            w.write('/ground_truth', t, _odometry(t, 'map', 1.0 + 0.1 * s, math.radians(9) * s))
            if s >= odom_from_s:
                w.write('/odom', t, _odometry(t, 'odom', 0.1 * (s - odom_from_s), 0.0))
            if k % 5 == 0:     # scans from 0 s: those before the odometry are placed by its first
                w.write('/scan', t, ROSBAGS.new('sensor_msgs/msg/LaserScan',
                                                header=header(ROSBAGS, t, 'laser'),
                                                angle_increment=0.1, range_max=5.0,
                                                ranges=np.ones(8, np.float32)))
    x, y, yaw = pose_at_first_odometry(bag, read_ground_truth(bag))
    assert (x, y) == (pytest.approx(want_x), pytest.approx(1.0))
    assert yaw == pytest.approx(math.radians(9) * odom_from_s)
