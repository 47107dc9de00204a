"""prior-slam bringup: planning the processes, supervising real nodes, stopping them."""
from __future__ import annotations

import re
import signal
import time
from pathlib import Path

import pytest
from processes import alive, bringup

from prior_slam.bringup import BringupChoices, ProcessSpec, parse_set, plan_bringup, ros_value
from prior_slam.conversions.family import ROSBAGS, header
from prior_slam.errors import ConfigError
from prior_slam.io.bag import BagWriter

REPO = Path(__file__).resolve().parents[1]
T0 = 1_700_000_000_000_000_000


def write_bag(path: Path, seconds: float = 1.0, with_scan: bool = False) -> Path:
    with BagWriter(path) as w:
        w.add_topic('/odom', 'nav_msgs/msg/Odometry')
        if with_scan:
            w.add_topic('/scan', 'sensor_msgs/msg/LaserScan')
        for k in range(int(seconds * 20)):
            t = T0 + k * 50_000_000
            w.write('/odom', t, ROSBAGS.new('nav_msgs/msg/Odometry',
                                            header=header(ROSBAGS, t, 'odom')))
            if with_scan:
                w.write('/scan', t, ROSBAGS.new('sensor_msgs/msg/LaserScan',
                                                header=header(ROSBAGS, t, 'laser')))
    return path


def small_config(tmp_path: Path, loop: bool = False) -> Path:
    """A bringup of depth_to_scan_node (the real node) and the player, in tmp_path."""
    (tmp_path / 'player.yaml').write_text(
        'bag_player_node:\n  ros__parameters:\n'
        f'    loop: {"true" if loop else "false"}\n    rate: 1.0\n')
    cfg = tmp_path / 'bringup.yaml'
    cfg.write_text(f"""
bringup:
  nodes:
    depth_to_scan_node:
      params_file: {REPO / 'config' / 'depth_to_scan.yaml'}
      remap: {{depth/image_raw: /camera/depth/image_raw}}
      inputs: [/camera/depth/image_raw]
      outputs: [/scan]
  depth_nodes: [depth_to_scan_node]
  options:
    output_dir: [depth_to_scan_node.output_frame]
  with_bag: {{parameters: {{use_sim_time: true}}}}
  player: {{params_file: player.yaml}}
  supervisor: {{stop_timeout: 10.0, linger: 0.2}}
""")
    return cfg


# -- planning ----------------------------------------------------------------------------------

def test_ros_value_writes_values_rcl_parses():
    assert ros_value(True) == 'true'
    assert ros_value(1.5) == '1.5'
    assert ros_value('/tmp/a b') == '/tmp/a b'
    assert ros_value('1.0') == "'1.0'"
    assert ros_value(['/a', '/b']) == '[/a, /b]'
    # rcl refuses a sequence of mixed numbers; whole numbers alone the nodes widen themselves
    assert ros_value([1.025, 1.025, 0]) == '[1.025, 1.025, 0.0]'
    assert ros_value([1, 2, 0]) == '[1, 2, 0]'


@pytest.mark.dds
def test_set_values_in_the_readmes_forms_reach_the_node(tmp_path):
    # `--set "fastslam_node.initial_pose=[1.025, 1.025, 0]"` and `=[1, 2, 0]`: the node must
    # get past rcl's parsing and its own typing to the next check (here: particles 0).
    import subprocess

    for pose in ([1.025, 1.025, 0], [1, 2, 0]):
        spec = ProcessSpec(name='fastslam_node', module='prior_slam.nodes.fastslam_node',
                           parameters={'initial_pose': pose, 'map_update_interval': 5,
                                       'output_dir': str(tmp_path), 'particles': 0})
        proc = subprocess.run(spec.command(), capture_output=True, text=True, timeout=60)
        assert proc.returncode == 2 and 'particles' in proc.stderr, proc.stderr


def test_parse_set_reads_yaml_values_and_raises_on_bad_items():
    assert parse_set('fastslam_node.particles=50') == ('fastslam_node', 'particles', 50)
    assert parse_set('a.b=[1, 2]') == ('a', 'b', [1, 2])
    with pytest.raises(ConfigError, match="'particles=50'"):
        parse_set('particles=50')


def test_plan_bringup_with_a_bag_adds_the_player_sim_time_and_drops_produced_topics(tmp_path):
    bag = write_bag(tmp_path / 'bag', with_scan=True)
    specs, settings = plan_bringup(small_config(tmp_path),
                                   BringupChoices(bag=str(bag), rate=2.0,
                                                  sets=['depth_to_scan_node.range_max=2.5']),
                                   ['/odom', '/scan', '/camera/depth/image_raw'])
    names = [s.name for s in specs]
    assert names == ['depth_to_scan_node', 'bag_player_node']
    depth, player = specs
    assert depth.parameters == {'use_sim_time': True, 'range_max': 2.5}
    assert player.parameters['rate'] == 2.0
    assert player.parameters['topics'] == ['/odom', '/camera/depth/image_raw']
    assert player.parameters['wait_for_subscribers'] == ['/camera/depth/image_raw']
    assert settings['linger'] == 0.2
    cmd = depth.command()
    assert cmd[cmd.index('--ros-args') + 1:] == [
        '--params-file', str(REPO / 'config' / 'depth_to_scan.yaml'),
        '-p', 'use_sim_time:=true', '-p', 'range_max:=2.5',
        '-r', 'depth/image_raw:=/camera/depth/image_raw']


def test_plan_bringup_raises_when_no_depth_leaves_no_node(tmp_path):
    bag = write_bag(tmp_path / 'bag', with_scan=True)
    with pytest.raises(ConfigError, match='enables no node'):
        plan_bringup(small_config(tmp_path), BringupChoices(bag=str(bag), no_depth=True),
                     ['/odom', '/scan'])


def test_plan_bringup_raises_on_unknown_nodes_and_missing_files(tmp_path):
    cfg = small_config(tmp_path)
    with pytest.raises(ConfigError, match="'fastslam_node' is not started"):
        plan_bringup(cfg, BringupChoices(sets=['fastslam_node.particles=5']))
    with pytest.raises(ConfigError, match='does not exist'):
        plan_bringup(cfg, BringupChoices(bag=str(tmp_path / 'nope')))
    with pytest.raises(ConfigError, match="options.plan"):
        plan_bringup(cfg, BringupChoices(plan=str(cfg)))


def test_plan_bringup_refuses_a_set_of_a_parameter_the_node_does_not_declare(tmp_path):
    # rclpy takes `-p partciles:=100` without a word and the node maps with its default
    cfg = REPO / 'config' / 'bringup.yaml'
    with pytest.raises(ConfigError, match=r"fastslam_node has no parameter 'partciles'; "
                       r"did you mean 'particles'"):
        plan_bringup(cfg, BringupChoices(sets=['fastslam_node.partciles=100']))
    with pytest.raises(ConfigError, match=r"prior_map_node has no parameter 'p_wal'; "
                       r"did you mean 'p_wall'"):
        plan_bringup(cfg, BringupChoices(sets=['prior_map_node.p_wal=0.1']))
    with pytest.raises(ConfigError, match=r"node 'fastslam' is not started .*did you mean "
                       r"'fastslam_node'"):
        plan_bringup(cfg, BringupChoices(sets=['fastslam.particles=100']))
    bag = write_bag(tmp_path / 'bag')
    with pytest.raises(ConfigError, match=r"bag_player_node has no parameter 'rat'; "
                       r"did you mean 'rate'"):
        plan_bringup(small_config(tmp_path), BringupChoices(bag=str(bag), sets=['player.rat=2']),
                     ['/odom'])
    with pytest.raises(ConfigError, match=r"has no parameter 'zzz'; its parameters: .*scan_row"):
        plan_bringup(small_config(tmp_path), BringupChoices(sets=['depth_to_scan_node.zzz=1']))
    # the nodes' own names, and what rclpy declares on every node, go through
    specs, _ = plan_bringup(cfg, BringupChoices(sets=[
        'fastslam_node.particles=100', 'fastslam_node.discrepancy.tolerance=0.2',
        'fastslam_node.use_sim_time=true', 'prior_map_node.p_wall=0.1',
        'depth_to_scan_node.scan_row=3']))
    slam = next(s for s in specs if s.name == 'fastslam_node')
    assert slam.parameters['particles'] == 100 and slam.parameters['use_sim_time'] is True


def test_plan_bringup_refuses_a_missing_file_a_node_reads_as_it_starts(tmp_path):
    # the node would fail only once every node is up: said in one line before anything starts
    cfg = REPO / 'config' / 'bringup.yaml'
    missing = str(tmp_path / 'missing' / 'file.yaml')
    for item, message in (
            (f'prior_map_node.plan={missing}', f'prior_map_node.plan {missing!r} does not exist'),
            (f'prior_map_node.prior={missing}', 'prior_map_node.prior'),   # (and plan=)
            (f'fastslam_node.prior_file={tmp_path}', f'fastslam_node.prior_file '
                                                    f'{str(tmp_path)!r} is not a file'),
            (f'fastslam_node.resume_from={cfg}', f'fastslam_node.resume_from {str(cfg)!r} is '
                                                 f'not a folder'),
            ('fastslam_node.resume_from=no_such_run', "fastslam_node.resume_from "
                                                      "'no_such_run' does not exist (relative "
                                                      "to ")):
        sets = [item] + (['prior_map_node.plan='] if '.prior=' in item else [])
        with pytest.raises(ConfigError, match=re.escape(message)):
            plan_bringup(cfg, BringupChoices(sets=sets))
    # a value from the node's parameter file counts too; an empty one is unset
    (tmp_path / 'prior_map.yaml').write_text(
        f"/**/prior_map_node:\n  ros__parameters:\n    plan: {missing}\n    prior: ''\n")
    (tmp_path / 'bringup.yaml').write_text(
        'bringup:\n  nodes:\n    prior_map_node: {params_file: prior_map.yaml}\n')
    with pytest.raises(ConfigError, match=re.escape(f'prior_map_node.plan {missing!r}')):
        plan_bringup(tmp_path / 'bringup.yaml', BringupChoices())
    plan = str(REPO / 'config' / 'plans' / 'arena.yaml')
    specs, _ = plan_bringup(tmp_path / 'bringup.yaml',
                            BringupChoices(sets=[f'prior_map_node.plan={plan}']))
    assert specs[0].parameters['plan'] == plan


def test_bringup_with_a_missing_plan_starts_nothing_and_names_the_parameter(tmp_path):
    missing = str(tmp_path / 'missing' / 'file.yaml')
    run = bringup('--set', f'prior_map_node.plan={missing}', '--output-dir',
                  str(tmp_path / 'map'))
    code = run.finish(30.0)
    assert code == 2, run.text
    assert run.lines == [f'prior-slam bringup: error: prior_map_node.plan {missing!r} does '
                         f'not exist'], run.text


def test_the_input_path_parameters_bringup_checks_are_declared_by_their_nodes():
    from prior_slam.bringup import node_parameters
    from prior_slam.nodes import INPUT_PATHS, NODES

    for node, params in INPUT_PATHS.items():
        assert node in NODES
        names = node_parameters(f'prior_slam.nodes.{node}')
        assert names is not None and set(params) <= set(names), node
        assert set(params.values()) <= {'file', 'folder', 'file or folder'}, node


@pytest.mark.dds
def test_the_parameter_names_bringup_checks_are_those_each_node_declares(ros_context, tmp_path):
    # learnt without starting the node, they must be the running node's own
    from rclpy.parameter import Parameter

    from prior_slam.bringup import node_parameters
    from prior_slam.nodes import (bag_player_node, depth_to_scan_node, fastslam_node,
                                  prior_map_node)

    bag = write_bag(tmp_path / 'bag')
    builders = [
        (fastslam_node, lambda: fastslam_node.make_node(
            context=ros_context,
            parameter_overrides=[Parameter('output_dir', value=str(tmp_path / 'out'))])),
        (prior_map_node, lambda: prior_map_node.create_node(
            context=ros_context,
            parameter_overrides=[Parameter('plan', value=str(REPO / 'config' / 'plans'
                                                             / 'arena.yaml'))])),
        (depth_to_scan_node, lambda: depth_to_scan_node.DepthToScanNode(context=ros_context)),
        (bag_player_node, lambda: bag_player_node.make_node(
            context=ros_context,
            parameter_overrides=[Parameter('bag', value=str(bag)),
                                 Parameter('exit_on_end', value=False)])),
    ]
    for module, build in builders:
        node = build()
        try:
            running = set(node._parameters)
        finally:
            if hasattr(node, 'player'):
                node.player.stop()
            node.destroy_node()
        assert set(node_parameters(module.__name__)) == running, module.__name__


def test_package_bringup_config_plans_the_three_nodes_with_the_arena_defaults():
    if not (REPO / 'config' / 'fastslam.yaml').is_file():
        pytest.skip('config/fastslam.yaml is not in this tree')
    specs, _ = plan_bringup(REPO / 'config' / 'bringup.yaml',
                            BringupChoices(uninformative=True, output_dir='/tmp/x'))
    by = {s.name: s for s in specs}
    assert list(by) == ['prior_map_node', 'depth_to_scan_node', 'fastslam_node']
    assert Path(by['prior_map_node'].parameters['plan']).is_file()
    assert by['prior_map_node'].parameters['mode'] == 'uninformative'
    assert by['fastslam_node'].parameters['output_dir'] == '/tmp/x'
    assert 'use_sim_time' not in by['fastslam_node'].parameters  # live robot: wall time
    # the images are subscribed once fastslam_node reads the scans, so a player waiting for
    # subscribers on the images waits for the scans' reader too
    assert by['depth_to_scan_node'].parameters['wait_for_subscriber'] is True
    # ... and fastslam_node reads the scans once the prior is in: the player waits for it too
    assert by['fastslam_node'].parameters['subscribe_scans_after_prior'] is True


# -- supervising real processes ------------------------------------------------------------------

def test_bringup_exits_nonzero_and_stops_the_others_when_a_node_dies(tmp_path):
    bag = write_bag(tmp_path / 'bag', seconds=2.0)
    run = bringup('--config', str(small_config(tmp_path, loop=True)), '--bag', str(bag),
                  '--set', 'depth_to_scan_node.range_max=-1.0')
    code = run.finish(60.0)
    assert code == 1, run.text
    assert re.search(r'^\[depth_to_scan_node\]\s+.*range_max', run.text, re.M), run.text
    assert 'depth_to_scan_node exited with code 2; stopping the others' in run.text
    assert run.pids() and not any(alive(p) for p in run.pids().values())


def test_bringup_stops_every_node_on_ctrl_c_within_seconds_and_prefixes_output(tmp_path):
    bag = write_bag(tmp_path / 'bag', seconds=2.0)
    run = bringup('--config', str(small_config(tmp_path, loop=True)), '--bag', str(bag))
    assert run.wait_for(r'^\[bag_player_node\]\s+.*playing'), run.text
    pids = run.pids()
    assert set(pids) == {'depth_to_scan_node', 'bag_player_node'}
    assert all(alive(p) for p in pids.values())
    run.proc.send_signal(signal.SIGINT)
    start = time.monotonic()
    code = run.finish(30.0)
    took = time.monotonic() - start
    assert code == 0, run.text
    assert took < 15.0
    assert 'received SIGINT; stopping every node' in run.text
    assert not any(alive(p) for p in pids.values())
    names = ('bringup', 'depth_to_scan_node', 'bag_player_node')
    assert all(re.match(r'\[(%s)\] ' % '|'.join(names), line) for line in run.lines), run.text
    # The player printed its summary on the way out, through the prefix.
    assert re.search(r'^\[bag_player_node\]\s+played \d+ messages', run.text, re.M)


def test_bringup_stops_the_nodes_when_the_bag_ends_and_exits_zero(tmp_path):
    bag = write_bag(tmp_path / 'bag', seconds=0.5)
    run = bringup('--config', str(small_config(tmp_path)), '--bag', str(bag), '--rate', '2')
    code = run.finish(60.0)
    assert code == 0, run.text
    assert 'the bag ended' in run.text
    assert re.search(r'^\[bag_player_node\]\s+10  /odom', run.text, re.M), run.text
    assert not any(alive(p) for p in run.pids().values())


# A stand-in node: notes its start, the SIGINT it gets and its exit, a moment after the SIGINT.
STAND_IN = """
import os, signal, sys, time

def main(argv):
    name, log = sys.argv[0], os.environ['STOP_LOG']
    got = []
    signal.signal(signal.SIGINT, lambda *_: got.append(time.monotonic()))
    with open(log, 'a') as f:
        f.write(f'{name} up\\n')
    while not got:
        time.sleep(0.01)
    with open(log, 'a') as f:
        f.write(f'{name} sigint\\n')
    time.sleep(0.3)
    with open(log, 'a') as f:
        f.write(f'{name} exit\\n')
    return 0
"""


def test_bringup_stops_the_nodes_one_after_another_the_player_first(tmp_path):
    # Each node tears its DDS participant down as it exits; Fast DDS hangs that teardown for
    # ever when a peer leaves at the same moment, so no two stop together.
    import io
    import os

    from prior_slam.bringup import PLAYER, Supervisor

    (tmp_path / 'stand_in.py').write_text(STAND_IN)
    log = tmp_path / 'stops.log'
    names = ['first_node', 'second_node', PLAYER]
    sup = Supervisor([ProcessSpec(n, 'stand_in') for n in names], out=io.StringIO(),
                     env={**os.environ, 'PYTHONPATH': str(tmp_path), 'STOP_LOG': str(log)},
                     large_data=False, stop_timeout=10.0)
    try:
        sup.start()
        deadline = time.monotonic() + 20.0
        while time.monotonic() < deadline and (
                not log.exists() or log.read_text().count(' up') < len(names)):
            time.sleep(0.05)
    finally:
        sup.stop_all()
    events = [line for line in log.read_text().splitlines() if not line.endswith(' up')]
    order = [PLAYER, 'second_node', 'first_node']
    assert events == [f'{n} {e}' for n in order for e in ('sigint', 'exit')], events
    assert sup.codes == {n: 0 for n in names}


def test_process_spec_command_runs_the_node_module_with_ros_args():
    spec = ProcessSpec('n', 'prior_slam.nodes.bag_player_node', None, {'rate': 2.0},
                       {'a': '/b'})
    cmd = spec.command('python3')
    assert cmd[:3] == ['python3', '-u', '-c']
    assert "run('n', 'prior_slam.nodes.bag_player_node')" in cmd[3]
    assert cmd[4:] == ['--ros-args', '-p', 'rate:=2.0', '-r', 'a:=/b']


def test_plan_bringup_takes_the_scanners_mounting_from_the_bags_tf_static(tmp_path):
    # tf2 is not installed to look the mounting up live: replaying a bag, bringup reads it
    # from the bag (a TurtleBot 4's lidar is turned 90 deg on its mount); --set still wins.
    import math

    import numpy as np

    from prior_slam.bringup import bag_mounting
    from prior_slam.conversions.family import ROSBAGS, header
    from prior_slam.conversions.pose import quaternion_from_yaw, transform_stamped_msg
    from prior_slam.io.bag import BagWriter

    bag = tmp_path / 'lidar'
    with BagWriter(bag) as w:
        w.add_topic('/tf_static', 'tf2_msgs/msg/TFMessage')
        w.add_topic('/scan', 'sensor_msgs/msg/LaserScan')
        tf = transform_stamped_msg((0.05, -0.01, 0.2), quaternion_from_yaw(math.pi / 2),
                                   'base_link', 'rplidar_link', 1, ROSBAGS)
        w.write('/tf_static', 1, ROSBAGS.new('tf2_msgs/msg/TFMessage', transforms=[tf]))
        w.write('/scan', 2, ROSBAGS.new('sensor_msgs/msg/LaserScan',
                                        header=header(ROSBAGS, 2, 'rplidar_link'),
                                        ranges=np.ones(4, np.float32)))
    frame, pose, upside_down = bag_mounting(str(bag), ['/camera/depth/image_raw', '/scan'])
    assert frame == 'rplidar_link' and not upside_down
    assert pose == pytest.approx((0.05, -0.01, math.pi / 2))
    cfg = REPO / 'config' / 'bringup.yaml'
    for sets, want in (([], [0.05, -0.01, math.pi / 2]),
                       (['fastslam_node.sensor_pose=[0.0, 0.0, 0.0]'], [0.0, 0.0, 0.0])):
        specs, _ = plan_bringup(cfg, BringupChoices(bag=str(bag), no_depth=True, sets=sets),
                                ['/scan', '/tf_static'],
                                mounting=lambda t: bag_mounting(str(bag), t))
        slam = {s.name: s for s in specs}['fastslam_node']
        assert slam.parameters['sensor_pose'] == pytest.approx(want)
    assert 'sensor_upside_down' not in slam.parameters


def test_plan_bringup_tells_fastslam_node_of_an_upside_down_scanner(tmp_path):
    import numpy as np

    from prior_slam.bringup import bag_mounting
    from prior_slam.conversions.family import ROSBAGS, header
    from prior_slam.conversions.pose import transform_stamped_msg
    from prior_slam.io.bag import BagWriter

    bag = tmp_path / 'under'
    with BagWriter(bag) as w:
        w.add_topic('/tf_static', 'tf2_msgs/msg/TFMessage')
        w.add_topic('/scan', 'sensor_msgs/msg/LaserScan')
        tf = transform_stamped_msg((0.1, 0.0, 0.05), (1.0, 0.0, 0.0, 0.0),    # roll pi
                                   'base_link', 'laser', 1, ROSBAGS)
        w.write('/tf_static', 1, ROSBAGS.new('tf2_msgs/msg/TFMessage', transforms=[tf]))
        w.write('/scan', 2, ROSBAGS.new('sensor_msgs/msg/LaserScan',
                                        header=header(ROSBAGS, 2, 'laser'),
                                        ranges=np.ones(4, np.float32)))
    assert bag_mounting(str(bag), ['/scan'])[2] is True
    specs, _ = plan_bringup(REPO / 'config' / 'bringup.yaml',
                            BringupChoices(bag=str(bag), no_depth=True), ['/scan', '/tf_static'],
                            mounting=lambda t: bag_mounting(str(bag), t))
    slam = {s.name: s for s in specs}['fastslam_node']
    assert slam.parameters['sensor_upside_down'] is True
    assert slam.parameters['sensor_pose'] == pytest.approx([0.1, 0.0, 0.0])


def test_plan_bringup_tells_fastslam_node_of_an_upside_down_depth_camera(tmp_path):
    # a camera rolled 180 deg about its optical axis (its optical y axis up): the scans
    # depth_to_scan_node makes of it turn clockwise, as an upside-down scanner's
    import numpy as np

    from prior_slam.bringup import bag_mounting
    from prior_slam.conversions.family import ROSBAGS
    from prior_slam.conversions.image import depth_image_msg
    from prior_slam.conversions.pose import transform_stamped_msg
    from prior_slam.io.bag import BagWriter
    from prior_slam.sim_record import optical_rotation

    qx, qy, qz, qw = optical_rotation(0.0)
    bag = tmp_path / 'camera'
    with BagWriter(bag) as w:
        w.add_topic('/tf_static', 'tf2_msgs/msg/TFMessage')
        w.add_topic('/camera/depth/image_raw', 'sensor_msgs/msg/Image')
        for name, q in (('optical', (qx, qy, qz, qw)), ('turned', (qy, -qx, qw, -qz))):
            tf = transform_stamped_msg((-0.087, 0.0, 0.3), q, 'base_link', name, 1, ROSBAGS)
            w.write('/tf_static', 1, ROSBAGS.new('tf2_msgs/msg/TFMessage', transforms=[tf]))
        w.write('/camera/depth/image_raw', 2, depth_image_msg(
            np.full((4, 4), 1000, np.uint16), '16UC1', 2, 'turned', ROSBAGS))
    frame, pose, upside_down = bag_mounting(str(bag), ['/camera/depth/image_raw'])
    assert frame == 'turned' and upside_down is True
    assert pose == pytest.approx((-0.087, 0.0, 0.0), abs=1e-9)
    specs, _ = plan_bringup(REPO / 'config' / 'bringup.yaml', BringupChoices(bag=str(bag)),
                            ['/camera/depth/image_raw', '/tf_static'],
                            mounting=lambda t: bag_mounting(str(bag), t))
    by_name = {s.name: s for s in specs}
    assert by_name['fastslam_node'].parameters['sensor_upside_down'] is True
    # the depth node counts a camera_height strip row from the other side of cy
    assert by_name['depth_to_scan_node'].parameters['upside_down'] is True
    # a camera the right way up, and --set, leave it as the user's config says
    specs, _ = plan_bringup(REPO / 'config' / 'bringup.yaml',
                            BringupChoices(bag=str(bag),
                                           sets=['depth_to_scan_node.upside_down=false']),
                            ['/camera/depth/image_raw', '/tf_static'],
                            mounting=lambda t: bag_mounting(str(bag), t))
    assert {s.name: s for s in specs}['depth_to_scan_node'].parameters['upside_down'] is False


def test_plan_bringup_warns_of_a_bag_without_what_a_node_needs(tmp_path):
    # A bag with namespaced topics (/robot1/scan) or no odometry: the nodes would wait for
    # ever and bringup ended with only "no map to save". It says so up front.
    bag = tmp_path / 'bag'
    bag.mkdir()
    cfg = REPO / 'config' / 'bringup.yaml'
    for topics, missing in ((['/robot1/scan', '/robot1/odom'], ["'/scan'", "'/odom'"]),
                            (['/camera/depth/image_raw/compressedDepth',
                              '/camera/depth/camera_info', '/odom'], []),
                            (['/odom'], ["'/camera/depth/image_raw'"])):
        no_depth = topics[0].endswith('scan')
        _specs, settings = plan_bringup(cfg, BringupChoices(bag=str(bag), no_depth=no_depth),
                                        topics)
        got = settings.get('warnings', [])
        assert len(got) == len(missing), got
        for text, name in zip(got, missing, strict=True):
            assert name in text and 'needs' in text and topics[0] in text


def test_plan_bringup_says_where_a_bag_without_odom_has_its_odometry(tmp_path):
    # odometry under another name is named (remap to it); odometry only on /tf (a TurtleBot's
    # odom -> base_footprint), which fastslam_node cannot read, points to `prior-slam slam`
    bag = tmp_path / 'bag'
    bag.mkdir()
    cfg = REPO / 'config' / 'bringup.yaml'
    for topics, hint in ((['/scan', '/wheel/odom', '/tf'], "'/wheel/odom' is the odometry"),
                         (['/scan', '/tf', '/tf_static'], 'prior-slam slam')):
        _specs, settings = plan_bringup(cfg, BringupChoices(bag=str(bag), no_depth=True),
                                        topics)
        got = settings.get('warnings', [])
        assert len(got) == 1 and "no '/odom'" in got[0] and hint in got[0], got
    # the player renaming the bag's odometry to /odom supplies it: nothing to warn of
    _specs, settings = plan_bringup(
        cfg, BringupChoices(bag=str(bag), no_depth=True,
                            sets=["bag_player_node.remap=['/wheel/odom:=/odom']"]),
        ['/scan', '/wheel/odom', '/tf'])
    assert not settings.get('warnings'), settings.get('warnings')


def test_bag_mounting_places_the_scanner_on_the_odometrys_child_frame(tmp_path):
    # a robot whose base frame is 'chassis' (its odometry's child_frame_id), the lidar on it
    import math

    import numpy as np

    from prior_slam.bringup import bag_mounting
    from prior_slam.conversions.pose import quaternion_from_yaw, transform_stamped_msg

    bag = tmp_path / 'chassis'
    with BagWriter(bag) as w:
        w.add_topic('/tf_static', 'tf2_msgs/msg/TFMessage')
        w.add_topic('/odom', 'nav_msgs/msg/Odometry')
        w.add_topic('/scan', 'sensor_msgs/msg/LaserScan')
        tf = transform_stamped_msg((0.2, 0.05, 0.3), quaternion_from_yaw(math.pi / 2),
                                   'chassis', 'laser', 1, ROSBAGS)
        w.write('/tf_static', 1, ROSBAGS.new('tf2_msgs/msg/TFMessage', transforms=[tf]))
        w.write('/odom', 2, ROSBAGS.new('nav_msgs/msg/Odometry', header=header(ROSBAGS, 2, 'odom'),
                                        child_frame_id='chassis'))
        w.write('/scan', 3, ROSBAGS.new('sensor_msgs/msg/LaserScan',
                                        header=header(ROSBAGS, 3, 'laser'),
                                        ranges=np.ones(4, np.float32)))
    frame, pose, upside_down = bag_mounting(str(bag), ['/scan', '/odom'])
    assert frame == 'laser' and not upside_down
    assert pose == pytest.approx((0.2, 0.05, math.pi / 2))


def test_plan_bringup_maps_a_laser_bags_own_scans_without_the_kinect_mount(tmp_path):
    # A laser robot's bag (/scan, /odom, no depth images): started, depth_to_scan_node would
    # wait for ever and the player would leave the bag's /scan out as "made by a node", and
    # bringup ended with no map and exit 0. It runs as --no-depth, and says so; the Kinect's
    # mount from the config is not applied to the laser (nor with --no-depth on the robot).
    bag = write_bag(tmp_path / 'laser', with_scan=True)
    cfg = REPO / 'config' / 'bringup.yaml'
    specs, settings = plan_bringup(cfg, BringupChoices(bag=str(bag)), ['/scan', '/odom'])
    names = {s.name: s for s in specs}
    assert 'depth_to_scan_node' not in names
    assert 'sensor_pose' not in names['fastslam_node'].parameters
    assert 'topics' not in names['bag_player_node'].parameters       # /scan is played
    assert any('has /scan and no depth images: started without depth_to_scan_node' in w
               for w in settings['warnings']), settings
    live, _ = plan_bringup(cfg, BringupChoices(no_depth=True))
    assert 'sensor_pose' not in {s.name: s for s in live}['fastslam_node'].parameters
    kinect, _ = plan_bringup(cfg, BringupChoices())
    assert {s.name: s for s in kinect}['fastslam_node'].parameters['sensor_pose'] == \
        pytest.approx([-0.087, 0.0, 0.0])


# A stand-in node that ignores SIGINT (a node stuck in its teardown) and exits on SIGTERM.
DEAF_STAND_IN = """
import os, signal, sys, time

def main(argv):
    name, log = sys.argv[0], os.environ['STOP_LOG']
    def note(event):
        with open(log, 'a') as f:
            f.write(f'{name} {event}\\n')
    signal.signal(signal.SIGINT, lambda *_: note('sigint'))
    signal.signal(signal.SIGTERM, lambda *_: (note('sigterm'), os._exit(0)))
    note('up')
    while True:
        time.sleep(0.01)
"""


def test_bringup_hurries_the_stop_on_a_second_signal(tmp_path):
    # Nodes are stopped one at a time, each given stop_timeout; a second Ctrl-C while a node
    # hangs must not leave the user waiting that out node after node: the node waited for and
    # the rest get SIGTERM at once.
    import io
    import os
    import threading

    from prior_slam.bringup import Supervisor

    (tmp_path / 'deaf.py').write_text(DEAF_STAND_IN)
    log = tmp_path / 'stops.log'
    names = ['first_node', 'second_node']
    out = io.StringIO()
    sup = Supervisor([ProcessSpec(n, 'deaf') for n in names], out=out,
                     env={**os.environ, 'PYTHONPATH': str(tmp_path), 'STOP_LOG': str(log)},
                     large_data=False, stop_timeout=60.0)

    def lines() -> list[str]:
        return log.read_text().splitlines() if log.exists() else []

    def second_ctrl_c() -> None:   # once the first node waited for has had its SIGINT
        deadline = time.monotonic() + 60.0
        while time.monotonic() < deadline and 'second_node sigint' not in lines():
            time.sleep(0.05)
        sup._on_signal(signal.SIGINT, None)

    try:
        sup.start()
        deadline = time.monotonic() + 20.0
        while time.monotonic() < deadline and sum(ln.endswith(' up') for ln in lines()) < 2:
            time.sleep(0.05)
    finally:
        hurry = threading.Thread(target=second_ctrl_c, daemon=True)
        hurry.start()
        sup.stop_all()
    events = [ln for ln in lines() if not ln.endswith(' up')]
    assert events == ['second_node sigint', 'second_node sigterm', 'first_node sigterm'], events
    assert 'signal received while stopping; terminating second_node' in out.getvalue()
