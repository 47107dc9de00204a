"""Resuming a saved run: last_pose.yaml round trip, grids placed on a grown map, bad files."""
from __future__ import annotations

import numpy as np
import pytest

from prior_slam.core.fastslam import FastSlam, FastSlamConfig
from prior_slam.core.grid import GridSpec
from prior_slam.errors import MapFileError
from prior_slam.io.mapio import save_map_state
from prior_slam.io.resume import (StartMap, last_pose_text, load_resume, onto,
                                  read_last_pose)


def test_last_pose_round_trips_with_and_without_the_odometry_pose(tmp_path) -> None:
    path = tmp_path / 'last_pose.yaml'
    path.write_text(last_pose_text((1.25, -2.5, 0.3), (10.0, 4.0, -3.1), 'map', 'odom'))
    pose, odom, frame = read_last_pose(path)
    assert pose == (1.25, -2.5, 0.3) and odom == (10.0, 4.0, -3.1) and frame == 'odom'
    # a file saved before the odometry pose was kept beside the estimate still resumes
    path.write_text('# last estimate in map\nx: 1.0\ny: 2.0\nyaw: 0.5\n')
    assert read_last_pose(path) == ((1.0, 2.0, 0.5), None, None)


@pytest.mark.parametrize(('text', 'field'), [
    ('x: 1.0\ny: 2.0\n', "'yaw'"),
    ('x: 1.0\ny: true\nyaw: 0\n', "'y'"),
    ('x: 1.0\ny: 2.0\nyaw: 0\nodom: [1, 2]\n', "'odom'"),
    ('x: 1.0\ny: 2.0\nyaw: 0\nodom: [1, 2, .nan]\n', "'odom'"),
])
def test_a_bad_last_pose_is_refused_naming_the_field(tmp_path, text, field) -> None:
    path = tmp_path / 'last_pose.yaml'
    path.write_text(text)
    with pytest.raises(MapFileError, match=field):
        read_last_pose(path)


def test_onto_places_a_grid_in_a_grown_map_and_refuses_another_lattice() -> None:
    small = GridSpec(0.05, 4, 3, origin_x=1.0, origin_y=2.0)
    grown = GridSpec(0.05, 10, 8, origin_x=0.9, origin_y=1.85)   # 2 cells west, 3 south
    values = np.arange(12, dtype=np.float64).reshape(3, 4)
    out = onto(values, small, grown, fill=-1.0)
    assert out.shape == (8, 10)
    assert np.array_equal(out[3:6, 2:6], values)
    assert (out == -1.0).sum() == 80 - 12
    with pytest.raises(MapFileError, match='lattice'):
        onto(values, small, GridSpec(0.05, 10, 8, origin_x=0.925, origin_y=1.85))
    with pytest.raises(MapFileError, match='resolution'):
        onto(values, small, GridSpec(0.1, 10, 8, origin_x=0.9, origin_y=1.8))


def test_load_resume_names_the_file_a_run_lacks(tmp_path) -> None:
    with pytest.raises(MapFileError, match='not a folder'):
        load_resume(tmp_path / 'none')
    with pytest.raises(MapFileError, match='last_pose.yaml'):
        load_resume(tmp_path)
    (tmp_path / 'last_pose.yaml').write_text(last_pose_text((0, 0, 0), None, 'map', 'odom'))
    with pytest.raises(MapFileError, match='map_state.npz'):
        load_resume(tmp_path)
    spec = GridSpec(0.05, 5, 4, 0.0, 0.0)
    save_map_state(tmp_path / 'map_state.npz', np.full(spec.shape, 2.0), np.zeros(spec.shape),
                   np.ones(spec.shape, np.int32), spec)
    resume = load_resume(tmp_path)
    assert resume.odom is None and len(resume.trajectory) == 0
    assert resume.state.spec == spec


def test_fastslam_starts_from_a_log_odds_map_as_it_is() -> None:
    spec = GridSpec(0.05, 20, 10, 0.0, 0.0)
    l0 = np.zeros(spec.shape)
    l0[3, 4], l0[5, 6] = 9.9, -9.95          # beyond what a P(occupied) prior keeps
    slam = FastSlam(FastSlamConfig(particles=2), prior=StartMap(spec=spec, l0=l0))
    m = slam.map     # grown to the patch lattice, around the same cells
    assert np.allclose(m.logodds, onto(l0, spec, m.spec), atol=1e-5)   # kept as float32
    with pytest.raises(Exception, match='shape'):
        FastSlam(FastSlamConfig(particles=2), prior=StartMap(spec=spec, l0=l0[:5]))
