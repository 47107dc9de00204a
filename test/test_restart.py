"""Restarting nodes: fastslam_node maps on from its saved run, the prior is re-latched.

The nodes run as processes exactly as `prior-slam bringup` starts them (the same planned
commands), so one of them can be killed and restarted while the others carry on.
"""
from __future__ import annotations

import os
import signal
import subprocess
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import yaml
from processes import OutputProcess

from prior_slam.bringup import BringupChoices, bag_topics, config_dir, plan_bringup
from prior_slam.io.mapio import load_map_state
from prior_slam.io.resume import onto

REPO = Path(__file__).resolve().parents[1]
BAG = REPO / 'bags' / 'arena_3pp'

pytestmark = [pytest.mark.dds, pytest.mark.slow]


def node_process(cmd: list[str]) -> OutputProcess:
    """One node process, with the transport bringup gives its nodes."""
    from prior_slam.player import ensure_large_data_transport

    env = dict(os.environ)
    ensure_large_data_transport(env)
    return OutputProcess(cmd, env)


def _specs(out: Path, rate: float) -> dict[str, Any]:
    specs, _ = plan_bringup(config_dir() / 'bringup.yaml',
                            BringupChoices(bag=str(BAG), rate=rate, output_dir=str(out)),
                            bag_topics(str(BAG)))
    return {s.name: s for s in specs}


@pytest.mark.skipif(not BAG.is_dir(), reason='bags/arena_3pp is not built')
def test_fastslam_node_killed_mid_replay_resumes_its_saved_run_where_the_robot_drove(
        tmp_path: Path, ros_context: Any, spin_until: Any) -> None:
    from geometry_msgs.msg import PoseWithCovarianceStamped
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.node import Node

    watcher = Node('pose_watcher', context=ros_context)
    poses: list[Any] = []
    watcher.create_subscription(PoseWithCovarianceStamped, '/pose', poses.append, 50)
    ex = SingleThreadedExecutor(context=ros_context)
    ex.add_node(watcher)
    first_out = tmp_path / 'first'
    specs = _specs(first_out, rate=5.0)
    procs: dict[str, OutputProcess] = {}
    try:
        for name in ('prior_map_node', 'depth_to_scan_node', 'fastslam_node',
                     'bag_player_node'):
            procs[name] = node_process(specs[name].command())
            if name == 'prior_map_node':
                assert procs[name].wait_for(r'published prior', 60.0), procs[name].text
        slam = procs['fastslam_node']
        assert slam.wait_for(r'mapping started: .* with a prior', 60.0), slam.text
        # let it map a few scans, then kill it (SIGTERM: it saves on the way out)
        assert spin_until(ex, lambda: len(poses) >= 4, timeout=60.0), slam.text
        assert slam.stop(signal.SIGTERM) == 0, slam.text
        saved = yaml.safe_load((first_out / 'last_pose.yaml').read_text())
        resume = [float(saved['x']), float(saved['y']), float(saved['yaw'])]
        first_rows = np.loadtxt(first_out / 'trajectory.tum', ndmin=2)
        first_counts = load_map_state(first_out / 'map_state.npz')

        # carried on in the same folder, as the README says
        spec = specs['fastslam_node']
        spec.parameters = {**spec.parameters, 'resume_from': str(first_out)}
        again = procs['fastslam_node'] = node_process(spec.command())
        assert again.wait_for(r'mapping started: .* from the resumed map', 60.0), again.text
        assert procs['bag_player_node'].proc.wait(120.0) == 0, procs['bag_player_node'].text
        assert again.stop(signal.SIGINT) == 0, again.text
    finally:
        stuck = []
        for p in procs.values():            # every one, even when one will not stop
            try:
                p.stop()
            except subprocess.TimeoutExpired as err:
                stuck.append(err)
        ex.shutdown()
        watcher.destroy_node()
    assert not stuck, f'a node did not stop on SIGINT: {stuck[0]}'
    all_rows = np.loadtxt(first_out / 'trajectory.tum', ndmin=2)
    # the saved trajectory holds both runs: the first run's rows, then the second's
    assert np.allclose(all_rows[:len(first_rows)], first_rows, atol=1e-6)
    rows = all_rows[len(first_rows):]
    assert len(rows) >= 2, 'the restarted node mapped nothing'
    # The replay does not pause while the node restarts: the robot drives on (at 5x, under
    # load, often more than a metre of bag time) before the restarted node's first scan. The
    # node starts at the saved pose plus the drive its odometry shows since: its first pose is
    # as far from the saved one as the robot truly drove (moved ~ 0 would be the drive lost).
    from prior_slam.conversions.pose import pose2d_from_pose
    from prior_slam.conversions.time import stamp_to_ns
    from prior_slam.io.bag import BagReader
    from prior_slam.offline import interpolate_odometry

    with BagReader(BAG) as reader:
        truth = np.asarray([(stamp_to_ns(m.header.stamp) or t, *pose2d_from_pose(m.pose.pose))
                            for _, t, m in reader.messages(['/ground_truth'])])
    was, now = (interpolate_odometry(truth, int(round(t * 1e9)))
                for t in (first_rows[-1, 0], rows[0, 0]))
    assert was is not None and now is not None
    drove = np.hypot(now[0] - was[0], now[1] - was[1])
    moved = np.hypot(rows[0, 1] - resume[0], rows[0, 2] - resume[1])
    assert abs(moved - drove) <= 0.3, (moved, drove)
    assert rows[0, 0] > first_rows[-1, 0]
    # one map of both runs: the drawing's prior kept as l0, the counts of both
    both = load_map_state(first_out / 'map_state.npz')
    assert np.allclose(onto(first_counts.l0, first_counts.spec, both.spec), both.l0, atol=1e-6)
    before = onto(first_counts.counts, first_counts.spec, both.spec)
    assert (both.counts >= before).all() and (both.counts > before).any()


def test_prior_map_node_restarted_re_latches_the_prior_for_late_subscribers(
        ros_context: Any, spin_until: Any, tmp_path: Path) -> None:
    from nav_msgs.msg import OccupancyGrid
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.node import Node
    from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy

    plan = REPO / 'config' / 'plans' / 'arena.yaml'
    spec = _specs_prior(plan)
    qos = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                     durability=DurabilityPolicy.TRANSIENT_LOCAL)
    first = node_process(spec)
    try:
        assert first.wait_for(r'published prior', 60.0), first.text
        first.stop(signal.SIGKILL)      # killed: no chance to say goodbye
        second = node_process(spec)
        try:
            assert second.wait_for(r'published prior', 60.0), second.text
            # a subscriber that joins only now, after the restart, still gets the prior
            late = Node('late_subscriber', context=ros_context)
            got: list[Any] = []
            late.create_subscription(OccupancyGrid, 'prior_map', got.append, qos)
            ex = SingleThreadedExecutor(context=ros_context)
            ex.add_node(late)
            try:
                assert spin_until(ex, lambda: bool(got), timeout=20.0), 'prior not re-latched'
            finally:
                ex.shutdown()
                late.destroy_node()
            grid = got[0]
            assert grid.info.width * grid.info.height == len(grid.data) > 100
            data = np.asarray(grid.data, dtype=np.int8)
            assert (data > 50).any() and ((data >= 0) & (data < 50)).any()
        finally:
            second.stop()
    finally:
        first.stop()


def _specs_prior(plan: Path) -> list[str]:
    specs, _ = plan_bringup(config_dir() / 'bringup.yaml', BringupChoices(plan=str(plan)))
    return next(s for s in specs if s.name == 'prior_map_node').command()
