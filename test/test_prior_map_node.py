"""prior_map_node: a real publisher and a late subscriber over DDS, in one process."""
from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest

from prior_slam.core.grid import occupancy_values
from prior_slam.core.prior import PriorConfig, build_prior
from prior_slam.io.plan import load_plan

pytestmark = pytest.mark.dds


def _plan(tmp_path: Path) -> Path:
    """A 4 m x 3 m room: 10 cm walls, a doorway, at 1 cm per pixel, origin (1, -2)."""
    img = np.full((300, 400), 255, np.uint8)
    cv2.rectangle(img, (5, 5), (394, 294), 0, 10)
    img[120:200, 0:20] = 255                               # doorway in the left wall
    cv2.imwrite(str(tmp_path / 'room.png'), img)
    (tmp_path / 'room.yaml').write_text('image: room.png\nresolution: 0.01\n'
                                        'origin: [1.0, -2.0, 0.0]\n')
    return tmp_path / 'room.yaml'


def _subscribe(node, received: list) -> None:
    from nav_msgs.msg import OccupancyGrid
    from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

    qos = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1,
                     reliability=ReliabilityPolicy.RELIABLE,
                     durability=DurabilityPolicy.TRANSIENT_LOCAL)
    node.create_subscription(OccupancyGrid, 'prior_map', received.append, qos)


def test_late_subscriber_receives_the_prior_with_its_metadata_and_values(
        tmp_path, ros_context, spin_until) -> None:
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.node import Node
    from rclpy.parameter import Parameter

    from prior_slam.nodes.prior_map_node import create_node

    plan_yaml = _plan(tmp_path)
    pub = create_node(context=ros_context,
                      parameter_overrides=[Parameter('plan', value=str(plan_yaml)),
                                           Parameter('p_wall', value=0.3)])
    executor = SingleThreadedExecutor(context=ros_context)
    executor.add_node(pub)
    executor.spin_once(timeout_sec=0.1)
    # The subscriber joins after the only publication.
    sub = Node('late_listener', context=ros_context)
    received: list = []
    _subscribe(sub, received)
    executor.add_node(sub)
    try:
        assert spin_until(executor, lambda: bool(received), timeout=15.0)
        msg = received[-1]
        expected = build_prior(load_plan(plan_yaml), PriorConfig(p_wall=0.3))
        assert msg.header.frame_id == 'map'
        assert msg.info.width == expected.spec.width == 80
        assert msg.info.height == expected.spec.height == 60
        assert msg.info.resolution == pytest.approx(0.05)
        assert (msg.info.origin.position.x, msg.info.origin.position.y) == (1.0, -2.0)
        data = np.asarray(msg.data, dtype=np.int8).reshape(60, 80)
        np.testing.assert_array_equal(data, occupancy_values(expected.p_occ, expected.unknown))
        assert set(np.unique(data).tolist()) <= {-1, 10, 70}
        assert (data == 70).sum() > 200 and (data == 10).sum() > 2000
    finally:
        executor.shutdown()
        sub.destroy_node()
        pub.destroy_node()


def test_live_sets_are_refused_when_invalid_and_republish_when_valid(
        tmp_path, ros_context, spin_until) -> None:
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.node import Node
    from rclpy.parameter import Parameter

    from prior_slam.nodes.prior_map_node import create_node

    pub = create_node(context=ros_context,
                      parameter_overrides=[Parameter('plan', value=str(_plan(tmp_path)))])
    sub = Node('listener', context=ros_context)
    received: list = []
    _subscribe(sub, received)
    executor = SingleThreadedExecutor(context=ros_context)
    executor.add_node(pub)
    executor.add_node(sub)
    try:
        assert spin_until(executor, lambda: bool(received), timeout=15.0)
        before = pub.prior.p_occ.copy()
        # Out of the declared range: refused by the descriptor, value kept.
        r = pub.set_parameters([Parameter('p_space', value=1.5)])[0]
        assert not r.successful
        assert pub.get_parameter('p_space').value == pytest.approx(0.9)
        # In range but not a sound prior (p_wall >= 0.5): refused with the field named.
        r = pub.set_parameters([Parameter('p_wall', value=0.6)])[0]
        assert not r.successful and 'p_wall' in r.reason
        r = pub.set_parameters([Parameter('mode', value='bogus')])[0]
        assert not r.successful and 'mode' in r.reason
        np.testing.assert_array_equal(pub.prior.p_occ, before)
        # A valid set rebuilds and republishes.
        n = len(received)
        r = pub.set_parameters([Parameter('mode', value='uninformative')])[0]
        assert r.successful
        assert spin_until(executor, lambda: len(received) > n, timeout=15.0)
        assert set(np.asarray(received[-1].data).tolist()) == {-1}
    finally:
        executor.shutdown()
        sub.destroy_node()
        pub.destroy_node()


def test_node_refuses_to_start_on_an_out_of_range_parameter(tmp_path) -> None:
    plan_yaml = _plan(tmp_path)
    code = ('import sys\nfrom prior_slam.nodes.prior_map_node import main\n'
            'sys.exit(main())\n')
    proc = subprocess.run(
        [sys.executable, '-c', code, '--ros-args', '-p', f'plan:={plan_yaml}',
         '-p', 'resolution:=-0.05'], capture_output=True, text=True, timeout=60)
    assert proc.returncode != 0
    lines = [ln for ln in proc.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1 and 'resolution' in lines[0]


def test_node_refuses_to_start_without_a_readable_plan(tmp_path) -> None:
    code = ('import sys\nfrom prior_slam.nodes.prior_map_node import main\n'
            'sys.exit(main())\n')
    proc = subprocess.run(
        [sys.executable, '-c', code, '--ros-args', '-p', f'plan:={tmp_path / "missing.yaml"}'],
        capture_output=True, text=True, timeout=60)
    assert proc.returncode == 2
    lines = [ln for ln in proc.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1 and 'missing.yaml' in lines[0]


def test_node_warns_when_the_outline_leaks_and_max_door_width_closes_it(
        tmp_path, ros_context, capfd) -> None:
    from rclpy.parameter import Parameter

    from prior_slam.nodes.prior_map_node import create_node

    img = np.full((300, 400), 255, np.uint8)
    cv2.rectangle(img, (5, 5), (394, 294), 0, 10)
    img[0:300, 385:400] = 255                              # the east wall left out (2.9 m)
    cv2.imwrite(str(tmp_path / 'open.png'), img)
    (tmp_path / 'open.yaml').write_text('image: open.png\nresolution: 0.01\n')
    unknown = []
    for width, warned in ((1.5, True), (3.5, False)):
        capfd.readouterr()
        node = create_node(context=ros_context, parameter_overrides=[
            Parameter('plan', value=str(tmp_path / 'open.yaml')),
            Parameter('extraction', value='as_is'), Parameter('max_door_width', value=width)])
        try:
            err = capfd.readouterr().err
            assert ('max_door_width parameter' in err) == warned, err
            unknown.append(float(node.prior.unknown.mean()))
        finally:
            node.destroy_node()
    assert unknown[1] < 0.5 * unknown[0]                   # the room is free once enclosed


def test_node_reads_the_plan_yamls_walls_section_as_the_prior_cli_does(tmp_path) -> None:
    # The same plan must give the same prior on the robot (bringup) as on the desk (`prior`):
    # the walls: section's thresholds apply, and a bad or misspelt field stops the node.
    from prior_slam.cli.walls import wall_config
    from prior_slam.nodes.prior_map_node import make_prior

    arena = Path(__file__).resolve().parents[1] / 'config' / 'plans' / 'arena.png'
    values = {'plan': '', 'prior': '', 'frame_id': 'map', 'resolution': 0.05,
              'wall_fraction': 0.0, 'p_wall': 0.2, 'p_space': 0.9, 'keep_away': 'clamp',
              'outside': 'unknown', 'mode': 'informative', 'extraction': 'extracted',
              'allow_unusual': False, 'max_door_width': 1.5}
    plans = {}
    for name, section in (('plain', ''), ('thick', 'walls:\n  min_wall_thickness: 0.3\n'),
                          ('bad', 'walls:\n  max_wall_thickness: -1\n'),
                          ('typo', 'walls:\n  max_wall_thicknes: 0.4\n')):
        plans[name] = tmp_path / f'{name}.yaml'
        plans[name].write_text(f'image: {arena}\nresolution: 0.01\n{section}')
    node_thick = make_prior({**values, 'plan': str(plans['thick'])})
    cli_thick = build_prior(load_plan(plans['thick']), PriorConfig(
        walls=wall_config(type('Args', (), {})(), load_plan(plans['thick']))))
    assert np.array_equal(node_thick.walls, cli_thick.walls)
    plain = make_prior({**values, 'plan': str(plans['plain'])})
    assert node_thick.walls.sum() != plain.walls.sum()      # the section changed the walls
    from prior_slam.errors import ConfigError
    for name, field in (('bad', 'max_wall_thickness'), ('typo', 'max_wall_thicknes')):
        with pytest.raises(ConfigError, match=field):
            make_prior({**values, 'plan': str(plans[name])})


def test_a_saved_prior_refuses_live_sets_of_parameters_it_is_not_made_with(
        tmp_path, ros_context, spin_until) -> None:
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.parameter import Parameter

    from prior_slam.io.prior_file import save_prior
    from prior_slam.nodes.prior_map_node import create_node

    saved = save_prior(tmp_path / 'saved', build_prior(load_plan(_plan(tmp_path)),
                                                       PriorConfig()))['yaml']
    pub = create_node(context=ros_context,
                      parameter_overrides=[Parameter('prior', value=str(saved))])
    executor = SingleThreadedExecutor(context=ros_context)
    executor.add_node(pub)
    try:
        for name, value in (('p_wall', 0.3), ('resolution', 5.0)):
            r = pub.set_parameters([Parameter(name, value=value)])[0]
            assert not r.successful and f"parameter {name!r} shapes a prior built from " \
                "'plan'" in r.reason, r.reason
        assert pub.get_parameter('resolution').value == pytest.approx(0.05)
        # switching to a plan with its own settings in one set is what the user meant
        r = pub.set_parameters_atomically([Parameter('prior', value=''),
                                            Parameter('plan', value=str(_plan(tmp_path))),
                                            Parameter('p_wall', value=0.3)])
        assert r.successful, r.reason
        assert pub.prior.p_occ.max() == pytest.approx(0.7)
    finally:
        executor.shutdown()
        pub.destroy_node()
