from __future__ import annotations

import math
import tracemalloc

import numpy as np
import pytest

from prior_slam.core.grid import GridSpec, logit
from prior_slam.core.ism import OccupancyGridMap
from prior_slam.core.measurement import distance_transform
from prior_slam.core.particle_maps import PatchedField, PatchedGrids
from prior_slam.core.scan import Scan
from prior_slam.errors import ConfigError

SPEC = GridSpec(0.1, 40, 40, -2.0, -2.0)


def one_beam(r: float, range_max: float = 5.0) -> Scan:
    return Scan(np.array([r], dtype=np.float64), 0.0, 0.01, 0.05, range_max)


def test_a_prior_wall_cell_seen_free_updates_exactly_by_the_log_odds_rule() -> None:
    l0 = np.zeros(SPEC.shape)
    l0[20, 25] = float(logit(0.8))           # prior wall (p_wall 0.2 as P(empty))
    m = OccupancyGridMap(SPEC, l0=l0)
    m.integrate(one_beam(1.0), (0.0, 0.0, 0.0))   # passes through cell (20, 25) at x=0.5
    m.integrate(one_beam(1.0), (0.0, 0.0, 0.0))
    assert m.logodds[20, 25] == pytest.approx(logit(0.8) + 2 * logit(0.1))
    assert m.probability()[20, 25] == pytest.approx(4 / 85)   # odds 4 * (1/9)^2
    # the end cell (x = 1.0 .. 1.1) is all hit: two scans give 2 * logit(0.9)
    assert m.logodds[20, 30] == pytest.approx(2 * logit(0.9))
    assert m.counts[20, 25] == 2


def test_literal_update_rule_follows_the_printed_equation() -> None:
    l0 = np.zeros(SPEC.shape)
    l0[20, 25] = float(logit(0.8))
    m = OccupancyGridMap(SPEC, l0=l0, update_rule='literal')
    m.integrate(one_beam(1.0), (0.0, 0.0, 0.0))
    m.integrate(one_beam(1.0), (0.0, 0.0, 0.0))
    # l1 = ism + l0 - l0 = ism ; l2 = ism + ism - l0
    assert m.logodds[20, 25] == pytest.approx(2 * logit(0.1) - logit(0.8))


def test_cells_outside_the_field_of_view_and_beyond_the_hit_are_untouched() -> None:
    l0 = np.full(SPEC.shape, 0.7)
    m = OccupancyGridMap(SPEC, l0=l0)
    m.integrate(one_beam(1.0), (0.0, 0.0, 0.0))
    assert m.logodds[20, 35] == 0.7          # beyond the hit
    assert m.logodds[30, 20] == 0.7          # beside the beam
    assert m.counts[20, 35] == 0


@pytest.mark.parametrize(('sensor_model', 'p_free', 'p_hit'),
                         [('thesis_exact', 0.9, 0.1), ('thesis_exact_weak', 0.8, 0.2)])
def test_the_literal_thesis_models_mark_beyond_the_hit_with_their_own_strength(
        sensor_model: str, p_free: float, p_hit: float) -> None:
    m = OccupancyGridMap(SPEC, sensor_model=sensor_model)
    m.integrate(one_beam(1.0, range_max=1.6), (0.0, 0.0, 0.0))
    assert m.logodds[20, 25] == pytest.approx(logit(1 - p_free))   # before the hit: free
    assert m.logodds[20, 30] == pytest.approx(logit(1 - p_hit))    # the hit
    assert m.logodds[20, 34] == pytest.approx(logit(1 - p_hit))    # beyond it: hit too
    assert m.logodds[20, 37] == 0.0                                 # beyond the usable range


def test_inf_marks_free_to_range_max_and_nan_marks_nothing() -> None:
    m = OccupancyGridMap(SPEC)
    scan = Scan(np.array([np.inf, np.nan, -1.0]), 0.0, math.pi / 2, 0.05, 1.5)
    m.integrate(scan, (0.0, 0.0, 0.0))
    row = m.logodds[20, 20:40]
    assert np.all(row[:15] < 0) and np.all(row[15:] == 0)   # free up to 1.5 m, no hit
    assert np.all(m.logodds[21:40, 20] == 0)                 # the NaN beam (+y) marks nothing


def test_weak_sensor_model_uses_0_8_and_0_2() -> None:
    m = OccupancyGridMap(SPEC, sensor_model='weak')
    m.integrate(one_beam(1.0), (0.0, 0.0, 0.0))
    assert m.logodds[20, 25] == pytest.approx(logit(0.2))
    assert m.logodds[20, 30] == pytest.approx(logit(0.8))


def test_the_map_grows_when_a_scan_leaves_it_and_keeps_the_frame() -> None:
    m = OccupancyGridMap(GridSpec(0.1, 10, 10, 0.0, 0.0), grow_chunk=8)
    m.integrate(one_beam(3.0), (0.5, 0.5, math.pi))        # towards -x, out of the grid
    assert m.spec.origin_x < -2.5
    row, col = m.spec.world_to_cell(-2.45, 0.55)
    assert m.probability()[row, col] > 0.5                   # the hit at x = -2.5
    x, _ = m.spec.cell_to_world(0, col)
    assert (x - 0.05) / 0.1 == pytest.approx(round((x - 0.05) / 0.1))  # same lattice


def test_unknown_sensor_model_raises_naming_the_field() -> None:
    with pytest.raises(ConfigError, match='sensor_model'):
        OccupancyGridMap(SPEC, sensor_model='perfect')


def test_copy_on_write_never_changes_another_particles_map() -> None:
    grids = PatchedGrids(GridSpec(0.1, 64, 64), 3, patch=16)
    rows, cols = np.array([5, 6, 40]), np.array([5, 5, 40])
    grids.update(0, rows, cols, np.array([1.0, 1.0, 1.0]))
    grids.resample(np.array([0, 0, 0]))           # all three share particle 0's patches
    stored = grids.stored_patches()
    grids.update(1, np.array([5]), np.array([5]), np.array([2.0]))
    assert grids.dense(0)[5, 5] == pytest.approx(1.0)
    assert grids.dense(2)[5, 5] == pytest.approx(1.0)
    assert grids.dense(1)[5, 5] == pytest.approx(3.0)
    assert grids.dense(1)[40, 40] == pytest.approx(1.0)   # untouched patch still shared
    assert grids.stored_patches() == stored + 1           # exactly one patch was copied
    assert grids.patch_bytes() < grids.full_copy_bytes() / 4


def _shared_grids() -> PatchedGrids:
    """Eight particles over 256 x 256 cells, sharing a first scan's patches."""
    grids = PatchedGrids(GridSpec(0.05, 256, 256), 8, patch=32)
    r, c = np.mgrid[0:256:3, 0:256:5]
    grids.update(0, r.ravel(), c.ravel(), np.full(r.size, 0.9))
    grids.resample(np.zeros(8, dtype=np.int64))
    return grids


def test_a_long_update_is_applied_in_slices_with_the_maps_of_one_pass() -> None:
    rng = np.random.default_rng(3)
    layers = np.repeat(np.arange(8), 256 * 256)
    cells = np.tile(np.arange(256 * 256), 8)
    delta = rng.choice([-0.4, 0.85, 0.0], size=cells.size)
    one, sliced = _shared_grids(), _shared_grids()
    sliced.update_batch = 5000                    # slices cut patches and particles anywhere
    a = one.update_many(layers, cells // 256, cells % 256, delta, threshold=0.5)
    b = sliced.update_many(layers, cells // 256, cells % 256, delta, threshold=0.5)
    for x, y in zip(a, b, strict=True):
        np.testing.assert_array_equal(x, y)
    for j in range(8):
        np.testing.assert_array_equal(one.dense(j), sliced.dense(j))
        np.testing.assert_array_equal(one.occupancy(j), sliced.occupancy(j))


def test_a_long_update_holds_index_arrays_for_one_slice_not_for_every_cell() -> None:
    grids = _shared_grids()
    grids.update_batch = 1 << 14
    n = 8 * 256 * 256
    layers = np.repeat(np.arange(8), 256 * 256)
    cells = np.tile(np.arange(256 * 256), 8)
    rows, cols, delta = cells // 256, cells % 256, np.full(n, -0.4)   # no flips returned
    tracemalloc.start()
    grids.update_many(layers, rows, cols, delta, threshold=0.5)
    held, peak = tracemalloc.get_traced_memory()
    tracemalloc.stop()
    # the copied patches stay (4 bytes a cell); the per-cell temporaries of one pass over
    # all n cells would add ~50 bytes a cell at the peak
    assert peak - held < 4 * n


def test_the_per_particle_field_keeps_the_prior_field_once_not_beside_its_patches() -> None:
    spec = GridSpec(0.05, 512, 384)
    l0 = np.zeros(spec.shape)
    l0[100:104, 50:300] = 2.0                     # a prior wall
    grids = PatchedGrids(spec, 4, l0, patch=32)
    field = PatchedField(grids, 0.5, -1.0)
    want = distance_transform(l0 > 0.0, spec.resolution, 0.5)
    np.testing.assert_array_equal(field.base, want)
    np.testing.assert_array_equal(field.dense(2), want)
    # a grid-sized field is held once (its patches in the pool), not again as a dense array:
    # on a large map every byte per cell counts
    dense = sum(v.nbytes for v in vars(field).values()
                if isinstance(v, np.ndarray) and v.size >= spec.width * spec.height)
    assert dense == 0


def _random_scan(rng: np.random.Generator, beams: int, poses: int):
    """A 5 m x 5 m grid, ``beams`` random beams (70% hits) and ``poses`` random sensor poses."""
    spec = GridSpec(0.05, 100, 100, -2.5, -2.5)
    angles = np.linspace(-1.5, 1.5, beams)
    lengths = rng.uniform(0.2, 3.0, beams)
    hit = rng.random(beams) < 0.7
    pose_array = np.column_stack([rng.uniform(-0.5, 0.5, (poses, 2)),
                                  rng.uniform(-3, 3, poses)])
    return spec, angles, lengths, hit, pose_array


@pytest.mark.parametrize('prior', [False, True])
@pytest.mark.parametrize('sensor_model', ['accurate', 'thesis_exact'])
def test_cells_of_many_poses_at_once_equal_one_pose_at_a_time(sensor_model: str,
                                                               prior: bool) -> None:
    from prior_slam.core.ism import scan_cells, scan_cells_many

    rng = np.random.default_rng(3)
    spec, angles, lengths, hit, poses = _random_scan(rng, 40, 11)
    l0 = np.where(rng.random(spec.shape) < 0.3, 1.4, -0.4) if prior else None
    layers, rows, cols, delta = scan_cells_many(spec, poses, angles, lengths, hit, 3.0,
                                                sensor_model, l0)
    for i, pose in enumerate(poses):
        r, c, d = scan_cells(spec, tuple(pose), angles, lengths, hit, 3.0, sensor_model, l0)
        mine = layers == i
        want = sorted(zip(r.tolist(), c.tolist(), np.round(d, 12).tolist()))
        got = sorted(zip(rows[mine].tolist(), cols[mine].tolist(),
                         np.round(delta[mine], 12).tolist()))
        assert got == want and len(want) > 100


def grazing_wall_map(prior: bool) -> tuple[OccupancyGridMap, list[int], Scan, tuple]:
    """A wall two cells thick (x 1.0 .. 1.1) along y, seen at a grazing 30 deg from a pose
    estimate 4 cm too close to it (the likelihood field pulls end points into walls): the end
    point lies inside the wall, and the beam crosses the wall's face cells just before it."""
    spec = GridSpec(0.05, 80, 80, -2.0, -2.0)
    wall_cols = [int(round((x + 2.0) / 0.05)) for x in (1.0, 1.05)]
    l0 = np.zeros(spec.shape)
    if prior:
        l0[:, wall_cols] = float(logit(0.8))
    m = OccupancyGridMap(spec, l0=l0)
    angle = math.radians(30.0)
    r = (1.0 + 0.04) / math.sin(angle)      # sensor at x = 0, the beam ends 4 cm into the wall
    return m, wall_cols, Scan(np.array([r]), 0.0, 0.01, 0.05, 5.0), (0.0, 0.0, math.pi / 2 - angle)


def test_a_beam_ending_inside_a_prior_wall_leaves_the_walls_face_cells_standing() -> None:
    m, wall_cols, scan, pose = grazing_wall_map(prior=True)
    before = m.logodds.copy()
    for _ in range(5):
        m.integrate(scan, pose)
    assert np.all(m.logodds[:, wall_cols] >= logit(0.8))   # no wall cell was lowered
    assert (m.logodds[:, wall_cols] > before[:, wall_cols]).any()   # the hit raised one
    # free space well before the wall is still cleared
    r0, c0 = m.spec.world_to_cell(0.5 * math.cos(pose[2]), 0.5 * math.sin(pose[2]))
    assert m.logodds[int(r0), int(c0)] == -m.clamp             # five free readings, clamped
    # without the prior the same cells the beam crosses before its end cell are cleared
    n, _, _, _ = grazing_wall_map(prior=False)
    for _ in range(5):
        n.integrate(scan, pose)
    assert (n.logodds[:, wall_cols] < 0).any()


def test_an_occupied_cell_the_prior_does_not_call_a_wall_is_cleared_next_to_a_hit() -> None:
    # the same grazing beam on a map without a prior whose face cells a few hits made occupied
    m, wall_cols, scan, pose = grazing_wall_map(prior=False)
    m.logodds[:, wall_cols] = 2.0
    m.counts[:, wall_cols] = 1
    m.integrate(scan, pose)
    assert (m.logodds[:, wall_cols] < 2.0).any()


def test_a_prior_wall_a_beam_passes_through_to_a_farther_hit_is_cleared() -> None:
    l0 = np.zeros(SPEC.shape)
    l0[20, 25] = float(logit(0.8))           # a wall the building lacks, 0.5 m before the hit
    m = OccupancyGridMap(SPEC, l0=l0)
    m.integrate(one_beam(1.0), (0.0, 0.0, 0.0))
    assert m.logodds[20, 25] == pytest.approx(logit(0.8) + logit(0.1))


@pytest.mark.parametrize('sensor_model', ['accurate', 'weak', 'thesis_exact'])
def test_without_a_prior_wall_the_cells_are_those_of_no_prior(sensor_model: str) -> None:
    from prior_slam.core.ism import scan_cells_many

    spec, angles, lengths, hit, poses = _random_scan(np.random.default_rng(5), 60, 7)
    want = scan_cells_many(spec, poses, angles, lengths, hit, 3.0, sensor_model)
    for l0 in (np.zeros(spec.shape), np.full(spec.shape, -0.4)):
        got = scan_cells_many(spec, poses, angles, lengths, hit, 3.0, sensor_model, l0)
        for a, b in zip(got, want, strict=True):
            np.testing.assert_array_equal(a, b)
    # a prior that calls everything a wall changes the accurate and weak models only
    walls = scan_cells_many(spec, poses, angles, lengths, hit, 3.0, sensor_model,
                            np.ones(spec.shape))
    same = all(a.shape == b.shape and np.array_equal(a, b) for a, b in zip(walls, want))
    assert same == (sensor_model == 'thesis_exact')
