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


@pytest.mark.parametrize('damage', ['empty', 'truncated', 'random', 'npy'])
def test_a_damaged_map_state_is_one_clear_error(tmp_path, damage) -> None:
    import os

    from prior_slam.io.mapio import load_map_state

    spec = GridSpec(0.05, 50, 40, 0.0, 0.0)
    good = save_map_state(tmp_path / 'good.npz', np.zeros(spec.shape), np.zeros(spec.shape),
                          np.zeros(spec.shape, np.int32), spec)
    data = good.read_bytes()
    bad = tmp_path / 'map_state.npz'
    if damage == 'empty':
        bad.write_bytes(b'')
    elif damage == 'truncated':
        bad.write_bytes(data[:len(data) // 2])
    elif damage == 'random':
        bad.write_bytes(os.urandom(3000))
    else:
        np.save(tmp_path / 'a.npy', np.zeros(3))
        (tmp_path / 'a.npy').rename(bad)
    with pytest.raises(MapFileError, match='map_state.npz'):
        load_map_state(bad)


def test_restart_clock_starts_the_path_at_the_restart_pose_without_a_prior() -> None:
    # per_particle, no prior: the first scan after the restart is mapped, not matched; the
    # path must not carry the old timeline's odometry into the new one (it was ~1 m off).
    import math

    from prior_slam.core.grid import cast_rays
    from prior_slam.core.scan import Scan

    spec = GridSpec(0.05, 140, 100, -0.5, -0.5)
    occ = np.zeros(spec.shape, bool)
    occ[10:12, 10:132] = occ[88:90, 10:132] = occ[10:90, 10:12] = occ[10:90, 130:132] = True
    angles = np.linspace(-math.pi, math.pi, 360, endpoint=False)

    def scan(pose, stamp):
        r = cast_rays(occ, spec, pose[0], pose[1], angles + pose[2], max_range=8.0)
        return Scan(ranges=r.astype(np.float32), angle_min=-math.pi,
                    angle_increment=2 * math.pi / 360, range_min=0.05, range_max=8.0,
                    stamp_ns=stamp, frame_id='laser')

    slam = FastSlam(FastSlamConfig(particles=4, seed=1), initial_pose=(1.0, 1.0, 0.0))
    rows, anchors = [], []
    for k in range(10):                       # odometry 5 m away from the map frame
        pose = (1.0 + 0.1 * k, 1.0, 0.0)
        odom = (6.0 + 0.1 * k, 3.0, 0.0)
        slam.process(odom, scan(pose, 10**9 * (k + 1)))
    slam.restart_clock(1.0, 1.0, 0.0)
    for k in range(3):                        # the new timeline's odometry starts at 0
        pose = (1.0 + 0.1 * k, 1.0, 0.0)
        odom = (0.1 * k, 0.0, 0.0)
        slam.process(odom, scan(pose, 10**9 * (k + 1)))
        rows.append((k + 1.0, *slam.pose))
        anchors.append(slam.anchor(odom))
    path = slam.lineage_trajectory(np.asarray(rows), anchors)
    assert np.hypot(path[0, 1] - 1.0, path[0, 2] - 1.0) < 0.05
