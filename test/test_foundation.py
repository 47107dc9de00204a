"""The shared foundation: grid geometry, map files, bags, the DDS fixture, the CLI front door."""
from __future__ import annotations

import os
import subprocess
import sys
import tracemalloc

import cv2
import numpy as np
import pytest

from prior_slam.core.grid import GridSpec, cast_rays, expit, logit
from prior_slam.core.metrics import f2_score
from prior_slam.errors import ConfigError, MapFileError, OutputExistsError
from prior_slam.io.bag import BagReader, BagWriter, msg_class
from prior_slam.io.mapio import load_map, save_map, shade_of


def test_grid_world_to_cell_round_trips_cell_centres() -> None:
    spec = GridSpec(0.05, 40, 30, origin_x=-1.0, origin_y=2.0)
    rows, cols = np.meshgrid(np.arange(30), np.arange(40), indexing='ij')
    x, y = spec.cell_to_world(rows, cols)
    r2, c2 = spec.world_to_cell(x, y)
    assert (r2 == rows).all() and (c2 == cols).all()


def test_grid_spec_raises_on_bad_resolution() -> None:
    with pytest.raises(ConfigError, match='resolution'):
        GridSpec(0.0, 3, 3)


def test_logit_expit_are_inverse() -> None:
    p = np.linspace(0.01, 0.99, 50)
    np.testing.assert_allclose(expit(logit(p)), p)


def test_cast_rays_hits_a_wall_at_known_distance() -> None:
    spec = GridSpec(0.1, 50, 50)
    occ = np.zeros(spec.shape, dtype=bool)
    occ[:, 40] = True  # wall at x in [4.0, 4.1)
    r = cast_rays(occ, spec, 1.05, 2.55, np.array([0.0, np.pi, np.pi / 2]), max_range=10.0)
    assert abs(r[0] - 2.95) <= spec.resolution / 4 + 1e-9
    assert np.isinf(r[1]) and np.isinf(r[2])


def test_map_scale_mode_round_trips_to_one_percent(tmp_path) -> None:
    spec = GridSpec(0.05, 7, 5, 1.5, -2.0)
    p = np.random.default_rng(3).random(spec.shape)
    save_map(tmp_path / 'm.yaml', p, spec, mode='scale')
    m = load_map(tmp_path / 'm.yaml')
    assert m.spec == spec
    assert np.abs(m.data.astype(float) - np.rint(p * 100)).max() <= 1
    assert np.abs(m.p_occ - p).max() < 0.01


def test_map_trinary_mode_keeps_unknown_free_and_occupied(tmp_path) -> None:
    spec = GridSpec(0.05, 3, 1)
    save_map(tmp_path / 't.yaml', np.array([[0.1, 0.5, 0.9]]), spec)
    assert load_map(tmp_path / 't.yaml').data.tolist() == [[0, -1, 100]]


def test_map_first_row_of_grid_is_bottom_of_image(tmp_path) -> None:
    import cv2

    spec = GridSpec(1.0, 2, 2)
    p = np.array([[1.0, 1.0], [0.0, 0.0]])  # bottom row occupied
    save_map(tmp_path / 'b.yaml', p, spec)
    img = cv2.imread(str(tmp_path / 'b.pgm'), cv2.IMREAD_UNCHANGED)
    assert img[1].tolist() == [0, 0] and img[0].tolist() == [254, 254]


def test_load_map_raises_naming_the_field(tmp_path) -> None:
    (tmp_path / 'bad.yaml').write_text('image: x.pgm\nresolution: -1\norigin: [0, 0, 0]\n')
    with pytest.raises(MapFileError, match="'resolution'"):
        load_map(tmp_path / 'bad.yaml')
    (tmp_path / 'bad2.yaml').write_text('image: x.pgm\nresolution: 1\norigin: [0, 0]\n')
    with pytest.raises(MapFileError, match="'origin'"):
        load_map(tmp_path / 'bad2.yaml')


def test_f2_of_perfect_and_empty_maps() -> None:
    truth = np.zeros((4, 4), dtype=bool)
    truth[0] = True
    assert f2_score(truth.astype(float), truth).f2 == 1.0
    assert f2_score(np.full((4, 4), 0.5), truth).f2 == 0.0


def test_bag_writer_round_trips_and_refuses_to_overwrite(tmp_path) -> None:
    string = msg_class('std_msgs/msg/String')
    for storage in ('sqlite3', 'mcap'):
        path = tmp_path / storage
        with BagWriter(path, storage=storage) as w:
            w.add_topic('/x', 'std_msgs/msg/String')
            for i in range(5):
                w.write('/x', 1_000 + i, string(data=f'm{i}'))
        with BagReader(path) as r:
            assert r.counts == {'/x': 5}
            assert [m.data for _, _, m in r.messages()] == [f'm{i}' for i in range(5)]
        with pytest.raises(OutputExistsError):
            BagWriter(path)


def test_ros_environment_is_isolated_for_tests() -> None:
    assert os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] == 'LOCALHOST' or \
        os.environ.get('ROS_AUTOMATIC_DISCOVERY_RANGE')
    assert 1 <= int(os.environ['ROS_DOMAIN_ID']) <= 100


@pytest.mark.dds
def test_dds_fixture_delivers_a_message(ros_context, spin_until) -> None:
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.node import Node
    from std_msgs.msg import String

    node = Node('fixture_probe', context=ros_context)
    got: list[str] = []
    node.create_subscription(String, 'probe', lambda m: got.append(m.data), 10)
    pub = node.create_publisher(String, 'probe', 10)
    ex = SingleThreadedExecutor(context=ros_context)
    ex.add_node(node)
    assert spin_until(ex, lambda: (pub.publish(String(data='x')), bool(got))[1], timeout=10)
    node.destroy_node()


def test_cli_unknown_command_exits_non_zero() -> None:
    proc = subprocess.run([sys.executable, '-m', 'prior_slam', 'no-such-command'],
                          capture_output=True, text=True, check=False)
    assert proc.returncode == 2


def test_the_map_shade_is_made_in_one_buffer_with_the_same_bytes() -> None:
    rng = np.random.default_rng(1)
    p = np.concatenate([rng.random(1 << 20), [-0.1, 0.0, 0.5, 1.0, 1.2, 0.5 / 255, 2.5 / 255]])
    want = np.rint(255.0 * (1.0 - np.clip(p, 0.0, 1.0))).astype(np.uint8)
    tracemalloc.start()
    got = shade_of(p)
    peak = tracemalloc.get_traced_memory()[1]
    tracemalloc.stop()
    np.testing.assert_array_equal(got, want)
    # one float64 buffer and the picture: a map's end-of-run pictures need no more
    assert peak < 10 * p.size


def test_a_graded_map_with_unknown_cells_is_written_without_float_copies_per_step(
        tmp_path) -> None:
    spec = GridSpec(0.05, 1024, 1024)
    rng = np.random.default_rng(2)
    p = rng.random(spec.shape)
    unknown = rng.random(spec.shape) < 0.3
    tracemalloc.start()
    save_map(tmp_path / 'm.yaml', p, spec, mode='scale', unknown=unknown)
    peak = tracemalloc.get_traced_memory()[1]
    tracemalloc.stop()
    # one float64 buffer (the probabilities with unknown cells at 0.5) and the RGBA picture
    assert peak < 14 * p.size
    img = np.flipud(cv2.imread(str(tmp_path / 'm.png'), cv2.IMREAD_UNCHANGED))
    shade = np.rint(255.0 * (1.0 - np.where(unknown, 0.5, p))).astype(np.uint8)
    np.testing.assert_array_equal(img[:, :, 0], shade)
    np.testing.assert_array_equal(img[:, :, 3], np.where(unknown, 0, 255))
