"""The shipped parameter files reach their nodes as rcl reads them, in any namespace."""
from __future__ import annotations

from pathlib import Path

import pytest
import yaml

REPO = Path(__file__).resolve().parents[1]
FILES = {'fastslam.yaml': 'fastslam_node', 'prior_map.yaml': 'prior_map_node',
         'depth_to_scan.yaml': 'depth_to_scan_node', 'bag_player.yaml': 'bag_player_node'}


def _file_values(name: str, node: str) -> dict:
    doc = yaml.safe_load((REPO / 'config' / name).read_text())
    (section,) = [v for k, v in doc.items() if k.rsplit('/', 1)[-1] == node]
    return section['ros__parameters']


@pytest.mark.dds
@pytest.mark.parametrize('namespace', ['/', '/tb3', '/robots/tb3'])
@pytest.mark.parametrize('name', sorted(FILES))
def test_a_shipped_parameter_file_reaches_its_node_under_a_namespace(name, namespace) -> None:
    # A robot team runs the nodes under its robot's namespace (-r __ns:=/tb3). A file keyed
    # `fastslam_node:` is read by rcl as /fastslam_node only: under /tb3 every value in it
    # was silently ignored (prior_map_node then said its plan was not set).
    import rclpy
    from rclpy.node import Node

    from conftest import DOMAIN_ID

    node_name = FILES[name]
    want = _file_values(name, node_name)
    context = rclpy.Context()
    rclpy.init(context=context, domain_id=DOMAIN_ID,
               args=['--ros-args', '--params-file', str(REPO / 'config' / name),
                     '-r', f'__ns:={namespace}'])
    try:
        node = Node(node_name, context=context, start_parameter_services=False,
                    automatically_declare_parameters_from_overrides=True)
        try:
            assert node.get_namespace() == namespace
            got = {k: node.get_parameter(k).value for k in want}
            for key, value in want.items():
                if isinstance(value, list):
                    assert list(got[key]) == pytest.approx(value), key
                else:
                    assert got[key] == value, key
        finally:
            node.destroy_node()
    finally:
        rclpy.try_shutdown(context=context)


def test_the_offline_tools_read_the_shipped_fastslam_file_and_merge_wildcards(tmp_path) -> None:
    from prior_slam.offline import load_config_file, node_parameter

    shipped = load_config_file(REPO / 'config' / 'fastslam.yaml')
    assert shipped['particles'] == _file_values('fastslam.yaml', 'fastslam_node')['particles']
    f = tmp_path / 'p.yaml'
    f.write_text('/**:\n  ros__parameters:\n    particles: 7\n    seed: 2\n'
                 '/**/fastslam_node:\n  ros__parameters:\n    particles: 9\n    odom_max_gap: 3.0\n')
    values = load_config_file(f)
    assert (values['particles'], values['seed']) == (9, 2)
    assert node_parameter(f, 'odom_max_gap', 1.0) == 3.0
