from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import pytest

from prior_slam.core.fastslam import FastSlam, FastSlamConfig
from prior_slam.core.grid import GridSpec, cast_rays
from prior_slam.core.motion import wrap
from prior_slam.core.scan import Scan
from prior_slam.errors import ConfigError, PoseError, ScanError

WORLD = GridSpec(0.05, 200, 160, -5.0, -4.0)       # a 10 m x 8 m room with a pillar and a wall


def world() -> np.ndarray:
    occ = np.zeros(WORLD.shape, dtype=bool)
    occ[:2, :] = occ[-2:, :] = True
    occ[:, :2] = occ[:, -2:] = True
    occ[60:80, 120:130] = True                      # pillar
    occ[100:102, 30:90] = True                      # inner wall
    return occ


@dataclass
class PriorGrid:
    p_occ: np.ndarray
    spec: GridSpec


def scan_at(occ: np.ndarray, pose: np.ndarray, stamp: int) -> Scan:
    angles = np.radians(np.arange(-90, 90, 2.0))
    r = cast_rays(occ, WORLD, pose[0], pose[1], pose[2] + angles, 8.0)
    return Scan(r.astype(np.float32), float(angles[0]), math.radians(2.0), 0.05, 8.0,
                stamp_ns=stamp)


def path(n: int) -> np.ndarray:
    t = np.linspace(0, 2 * math.pi, n)
    return np.column_stack([2.5 * np.cos(t), 1.8 * np.sin(t), t + math.pi / 2])


def test_filter_localises_on_the_prior_from_a_wrong_start() -> None:
    occ = world()
    prior = PriorGrid(np.where(occ, 0.8, 0.5), WORLD)
    truth = path(40)
    rng = np.random.default_rng(5)
    cfg = FastSlamConfig(particles=20, seed=1, minimum_travel_distance=0.0,
                         minimum_travel_heading=0.0)
    start = truth[0] + np.array([0.2, -0.15, 0.06])         # 25 cm and 3.4 deg off
    slam = FastSlam(cfg, np.random.default_rng(cfg.seed), prior=prior, initial_pose=start)
    odom = truth[0].copy()
    errors = []
    for k, pose in enumerate(truth):
        if k:   # odometry with 5 % scale error and a heading drift
            d = pose - truth[k - 1]
            odom = odom + np.array([1.05 * d[0], 1.05 * d[1], d[2] + 0.01])
            odom = odom + rng.normal(0, [0.01, 0.01, 0.005])
        slam.process(tuple(odom), scan_at(occ, pose, k + 1))
        errors.append(math.hypot(slam.pose[0] - pose[0], slam.pose[1] - pose[1]))
    # the start was 25 cm off; the first scan, matched against the prior's walls, fixes it
    # bound: about two cells (the default configuration peaks at 0.100 m on this run, where
    # the odometry's 5 % scale error pulls the motion samples ahead of the matched pose); a
    # filter that loses the prior's walls drifts by the odometry error, metres by the end
    assert max(errors) < 0.12
    assert abs(math.remainder(slam.pose[2] - truth[-1][2], 2 * math.pi)) < math.radians(2)
    assert slam.stats['updates'] == 40
    assert slam.covariance.shape == (3, 3) and slam.particle_poses.shape == (20, 3)


def test_per_particle_maps_build_a_map_and_share_most_patches() -> None:
    occ = world()
    truth = path(12)
    cfg = FastSlamConfig(particles=8, map_mode='per_particle', seed=2, patch_size=16,
                         minimum_travel_distance=0.0, minimum_travel_heading=0.0,
                         initial_map_size=12.0)
    slam = FastSlam(cfg, initial_pose=tuple(truth[0]))
    for k, pose in enumerate(truth):
        slam.process(tuple(pose), scan_at(occ, pose, k + 1))
    m = slam.map
    assert (m.probability() > 0.5).sum() > 200            # walls were mapped
    # maps and fields of 8 particles in less than half of 8 dense float32 copies of both
    assert slam.stats['map_bytes'] < 8 * 2 * m.spec.width * m.spec.height * 4 / 2
    assert math.hypot(slam.pose[0] - truth[-1][0], slam.pose[1] - truth[-1][1]) < 0.1


def test_scans_below_the_travel_gate_get_the_odometry_propagated_pose() -> None:
    occ = world()
    slam = FastSlam(FastSlamConfig(particles=5), initial_pose=(1.0, 0.0, math.pi / 2))
    assert slam.process((0.0, 0.0, 0.0), scan_at(occ, np.array([1.0, 0.0, math.pi / 2]), 1))
    gated = slam.process((0.05, 0.0, 0.0), scan_at(occ, np.array([1.0, 0.05, math.pi / 2]), 2))
    assert gated is False
    assert slam.pose == pytest.approx((1.0, 0.05, math.pi / 2))


def test_same_seed_gives_the_same_trajectory() -> None:
    occ = world()
    truth = path(8)
    runs = []
    for _ in range(2):
        slam = FastSlam(FastSlamConfig(particles=6, seed=9, minimum_travel_distance=0.0,
                                       max_odometry_jump=5.0),
                        initial_pose=tuple(truth[0]))
        runs.append([(slam.process(tuple(p), scan_at(occ, p, k + 1)), slam.pose)
                     for k, p in enumerate(truth)])
    assert runs[0] == runs[1]


def test_bad_scans_and_odometry_are_refused_with_named_errors() -> None:
    occ = world()
    slam = FastSlam(FastSlamConfig(particles=4))
    good = scan_at(occ, np.zeros(3), 10)
    slam.process((0.0, 0.0, 0.0), good)
    all_nan = Scan(np.full(90, np.nan), -1.5, 0.03, 0.05, 8.0, stamp_ns=11)
    with pytest.raises(ScanError, match='ranges'):
        slam.process((0.0, 0.0, 0.0), all_nan)
    with pytest.raises(PoseError, match='odometry pose'):
        slam.process((float('nan'), 0.0, 0.0), good)
    with pytest.raises(PoseError, match='jumped'):
        slam.process((50.0, 0.0, 0.0), scan_at(occ, np.zeros(3), 12))
    with pytest.raises(ScanError, match='backwards'):
        slam.process((50.0, 0.0, 0.0), scan_at(occ, np.zeros(3), 5))
    # after the jump the odometry is re-anchored: the filter carries on from its estimate
    assert slam.process((50.1, 0.0, 0.0), scan_at(occ, np.zeros(3), 13)) is False
    assert slam.pose[0] == pytest.approx(0.1, abs=1e-9)
    mixed = np.asarray(good.ranges).copy()
    mixed[::3] = np.nan
    mixed[1::7] = -2.0
    slam.process((50.3, 0.0, 0.0), Scan(mixed, good.angle_min, good.angle_increment, 0.05,
                                         8.0, stamp_ns=14))
    assert np.isfinite(slam.pose).all()


def test_a_blind_turn_spreads_the_particles_as_gated_updates_do() -> None:
    # A depth camera turning on the spot past a wall closer than its minimum range sees
    # nothing for half a turn. Its particles must spread as if the scans had held readings
    # (motion sampled once per travel gate), not as one 3 rad step, whose noise (it grows
    # with the step's motion squared) is several times wider.
    occ = world()
    cfg = FastSlamConfig(particles=400)
    empty = np.full(90, np.nan)

    def heading_spread(blind: bool) -> float:
        slam = FastSlam(cfg, np.random.default_rng(3))
        slam.process((0.0, 0.0, 0.0), scan_at(occ, np.zeros(3), 1))
        for k in range(1, 61):                      # 0.05 rad per scan, 3 rad in all
            yaw = 0.05 * k
            if blind:
                with pytest.raises(ScanError):
                    slam.process((0.0, 0.0, yaw), Scan(empty, -1.5, 0.03, 0.05, 8.0,
                                                       stamp_ns=1 + k))
            else:
                # free rays only: an update moves the particles, no hit reweights them
                slam.process((0.0, 0.0, yaw), Scan(np.full(90, np.inf), -1.5, 0.03, 0.05,
                                                   8.0, stamp_ns=1 + k))
        # then a scan of free rays only past the gate: an update with no hit to reweight
        assert slam.process((0.0, 0.0, 3.5), Scan(np.full(90, np.inf), -1.5, 0.03, 0.05, 8.0,
                                                  stamp_ns=100))
        yaw = slam.particle_poses[:, 2]
        d = wrap(yaw - math.atan2(np.sin(yaw).mean(), np.cos(yaw).mean()))
        return float(np.sqrt(np.mean(d * d)))

    one_step = math.sqrt(cfg.alpha1) * 3.5          # the spread of a single 3.5 rad step
    blind, seen = heading_spread(True), heading_spread(False)
    assert blind < 0.5 * one_step
    assert blind == pytest.approx(seen, rel=0.35)


def test_a_pause_in_the_scans_is_driven_through_and_a_teleport_is_not() -> None:
    # The camera stops for 7 s while the odometry goes on (0.35 m/s): the 2.45 m between the
    # scans on either side are driven, not a jump; the same 2.45 m in 0.1 s is one.
    occ = world()
    s = 10 ** 8                                           # 0.1 s in ns
    for gap_ns, jumps in ((70 * s, 0), (s, 1)):
        slam = FastSlam(FastSlamConfig(particles=8), np.random.default_rng(0),
                        initial_pose=(-1.5, -0.5, 0.0))
        slam.process((0.0, 0.0, 0.0), scan_at(occ, np.array([-1.5, -0.5, 0.0]), s))
        there = np.array([-1.5 + 2.45, -0.5, 0.0])
        if jumps:
            with pytest.raises(PoseError, match=r'jumped 2\.450 m in 0\.10 s'):
                slam.process((2.45, 0.0, 0.0), scan_at(occ, there, s + gap_ns))
            assert slam.pose[0] == pytest.approx(-1.5, abs=0.05)     # stays where it was
        else:
            assert slam.process((2.45, 0.0, 0.0), scan_at(occ, there, s + gap_ns)) is True
            assert np.hypot(*(np.asarray(slam.pose[:2]) - there[:2])) < 0.1
        assert slam.stats['odometry_jumps'] == jumps


def test_odometry_is_followed_through_scans_that_hold_nothing() -> None:
    # A depth camera crossing open space beyond its range sees nothing for metres; the filter
    # refuses those scans but follows their odometry, so the next usable scan is neither taken
    # for an odometry jump nor mapped where the robot was before the stretch.
    occ = world()
    slam = FastSlam(FastSlamConfig(particles=4, max_odometry_jump=0.5),
                    np.random.default_rng(0))
    slam.process((0.0, 0.0, 0.0), scan_at(occ, np.zeros(3), 1))
    empty = np.full(90, np.nan)
    for k in range(1, 11):           # 0.2 m per scan, 2 m in all
        with pytest.raises(ScanError, match='ranges'):
            slam.process((0.2 * k, 0.0, 0.0), Scan(empty, -1.5, 0.03, 0.05, 8.0,
                                                   stamp_ns=1 + k))
        # the particles move (with motion noise) each time the odometry passes the gate
        assert slam.pose[0] == pytest.approx(0.2 * k, abs=0.3)
    assert slam.stats['blind_moves'] >= 3
    slam.process((2.1, 0.0, 0.0), scan_at(occ, np.array([2.1, 0.0, 0.0]), 20))
    assert slam.stats['odometry_jumps'] == 0
    assert slam.pose[0] == pytest.approx(2.1, abs=0.2)
    # The same when the robot starts facing nothing: its first usable scan is mapped where
    # the odometry has taken it, not at the start.
    late = FastSlam(FastSlamConfig(particles=4, max_odometry_jump=0.5),
                    np.random.default_rng(0), initial_pose=(0.5, 0.0, 0.0))
    for k in range(6):
        with pytest.raises(ScanError):
            late.process((0.2 * k, 0.1 * k, 0.05 * k), Scan(empty, -1.5, 0.03, 0.05, 8.0,
                                                           stamp_ns=1 + k))
    assert late.stats['updates'] == 0
    truth = np.array([0.5 + 1.2, 0.6, 0.3])
    assert late.process((1.2, 0.6, 0.3), scan_at(occ, truth, 10)) is True
    assert np.allclose(late.pose, truth, atol=1e-9)
    assert np.allclose(late.particle_poses, truth, atol=1e-9)
    assert late.process((1.2, 0.6, 0.3), scan_at(occ, truth, 11)) is False   # gated
    assert np.allclose(late.pose, truth, atol=1e-9)
    # ... and its map is the one a filter started there would make
    there = FastSlam(FastSlamConfig(particles=4), np.random.default_rng(0),
                     initial_pose=tuple(truth))
    there.process((1.2, 0.6, 0.3), scan_at(occ, truth, 10))
    def walls(m) -> set[tuple[int, int]]:   # occupied cells, in cells of the map frame
        r, c = np.nonzero(m.logodds > 0)
        return set(zip((r + round(m.spec.origin_y / m.spec.resolution)).tolist(),
                       (c + round(m.spec.origin_x / m.spec.resolution)).tolist(), strict=True))

    assert len(walls(late.map)) > 50
    assert walls(late.map) == walls(there.map)


def test_config_refuses_unknown_keys_and_out_of_range_values() -> None:
    with pytest.raises(ConfigError, match='partikles'):
        FastSlamConfig.from_mapping({'partikles': 10})
    with pytest.raises(ConfigError, match='resample_threshold'):
        FastSlamConfig.from_mapping({'resample_threshold': 1.5})
    with pytest.raises(ConfigError, match='map_mode'):
        FastSlamConfig.from_mapping({'map_mode': 'global'})
    assert FastSlamConfig.from_mapping({'particles': 12.0, 'alpha1': 1}).particles == 12


def test_reset_pose_moves_every_particle_there() -> None:
    slam = FastSlam(FastSlamConfig(particles=50), np.random.default_rng(0))
    slam.reset_pose(1.0, 2.0, 0.5, covariance=np.diag([0.01, 0.01, 0.001]))
    assert slam.pose == (1.0, 2.0, 0.5)
    assert np.std(slam.particle_poses[:, 0]) == pytest.approx(0.1, rel=0.3)
    with pytest.raises(PoseError, match='covariance'):
        slam.reset_pose(0.0, 0.0, 0.0, covariance=np.ones((2, 2)))


def test_filter_beats_odometry_by_far_on_the_first_intel_scans(datasets) -> None:
    """Real data: 200 scans of the Intel lab (raw odometry), relations inside that piece.

    Bound: mean translational relation error under 0.2 m and under a quarter of raw
    odometry's on the same relations (both computed here). A filter that loses track or
    ignores the scans lands at odometry's level or above.
    """
    import gzip
    import json

    from prior_slam.core.trajectory_metrics import relations_error
    from prior_slam.io.trajectory import read_relations

    from conftest import dataset_file

    raw = json.load(gzip.open(dataset_file(
        datasets, 'carmen_intel_910scan_odom_and_corrected_json/intel_gfs.json.gz')))['map']
    rel = read_relations(dataset_file(
        datasets, 'carmen_slam_benchmark_relations/intel.relations'))
    keys = sorted(raw, key=float)[:200]
    stamps = np.array([float(k) for k in keys])
    slam = FastSlam(FastSlamConfig(particles=10, scanmatch_beams=90))
    traj = []
    for k in keys:
        r = np.array(raw[k]['range'], dtype=np.float32)
        r[r >= 80.0] = np.inf
        scan = Scan(r, -math.pi / 2, math.pi / 180, 0.0, 50.0, stamp_ns=int(float(k) * 1e9))
        slam.process((raw[k]['x'], raw[k]['y'], raw[k]['theta']), scan)
        traj.append((float(k), *slam.pose))

    def covered(t: np.ndarray) -> np.ndarray:
        return np.min(np.abs(stamps[:, None] - t[None, :]), axis=0) < 1e-3

    rel = rel[covered(rel[:, 0]) & covered(rel[:, 1])]
    err = relations_error(np.array(traj), rel, tolerance=1e-3)
    odom = np.array([(float(k), raw[k]['x'], raw[k]['y'], raw[k]['theta']) for k in keys])
    base = relations_error(odom, rel, tolerance=1e-3)
    assert err.used >= 10
    assert err.trans_mean < 0.2
    assert err.trans_mean < 0.25 * base.trans_mean


def test_usable_range_follows_the_hits_and_stops_no_return_beams_there() -> None:
    """A 50 m laser in a room whose walls are 2-4 m away clears 4 m, not 50 m."""
    slam = FastSlam(FastSlamConfig(initial_map_size=12.0))
    r = np.full(181, np.inf, dtype=np.float32)
    r[:120] = np.linspace(2.0, 4.0, 120)
    scan = Scan(r, -math.pi / 2, math.pi / 180, 0.05, 50.0, stamp_ns=1)
    assert 3.9 <= slam.usable_range(scan) <= 4.05
    slam.process((0.0, 0.0, 0.0), scan)
    m = slam.map
    seen = np.argwhere(m.counts > 0)
    x, y = m.spec.cell_to_world(seen[:, 0], seen[:, 1])
    assert np.hypot(x, y).max() < 4.2             # the no-return beams stopped at ~4 m
    # a fixed max_laser_range wins, and never exceeds the scan's range_max
    fixed = FastSlam(FastSlamConfig(max_laser_range=80.0))
    assert fixed.usable_range(scan) == 50.0
    # a Kinect-like scan keeps its full 3 m
    kinect = FastSlam(FastSlamConfig())
    k = Scan(np.linspace(0.8, 3.0, 100).astype(np.float32), -0.5, 0.01, 0.4, 3.0)
    assert kinect.usable_range(k) == pytest.approx(3.0, abs=0.05)


def test_per_particle_fields_equal_a_fresh_transform_of_each_particles_map() -> None:
    """The incrementally refreshed, shared-patch fields are exact, through resampling."""
    from prior_slam.core.measurement import distance_transform

    occ = world()
    truth = path(10)
    prior = PriorGrid(np.where(occ, 0.7, 0.4), WORLD)     # walls and mildly free rooms
    # a wide motion model, so the particles' weights part and resampling runs
    cfg = FastSlamConfig(particles=6, map_mode='per_particle', seed=4, patch_size=16,
                         minimum_travel_distance=0.0, minimum_travel_heading=0.0,
                         resample_threshold=0.9, alpha1=0.02, alpha2=0.0025, alpha3=0.01,
                         alpha4=0.0025)
    slam = FastSlam(cfg, prior=prior, initial_pose=tuple(truth[0]))
    for k, pose in enumerate(truth):
        slam.process(tuple(pose), scan_at(occ, pose, k + 1))
        grids, field = slam._grids, slam._pfield
        l0 = grids.l0.astype(np.float32)
        for j in range(grids.count):
            lo = grids.dense(j).astype(np.float32)
            holds = grids.occupancy(j)
            # observed cells (their log-odds left l0) hold a scan above the threshold, the
            # others where the prior draws a wall; a cell back at exactly l0 is ambiguous here
            moved = lo != l0
            np.testing.assert_array_equal(holds[moved], lo[moved] > cfg.match_threshold)
            same = ~moved
            assert holds[same & (l0 > 0)].all()
            assert not holds[same & (l0 <= cfg.match_threshold)].any()
            want = distance_transform(holds, grids.spec.resolution, cfg.likelihood_max_dist)
            np.testing.assert_array_equal(field.dense(j), want)
    assert slam.stats['resamples'] > 0
    # rooms at p_space 0.6 (l0 -0.41, above match_threshold -1) are not obstacles
    assert field.base[80, 100] == pytest.approx(cfg.likelihood_max_dist)


@pytest.mark.parametrize('mode', ['per_particle', 'shared'])
def test_fields_stay_exact_when_the_map_grows(mode: str) -> None:
    """A map started small grows as the robot sees beyond it; the new cells next to the old
    edge are within the cap of obstacles mapped before the growth, and must know them."""
    from prior_slam.core.measurement import distance_transform

    occ = world()
    truth = path(14)
    cfg = FastSlamConfig(particles=5, map_mode=mode, seed=3, patch_size=16,
                         minimum_travel_distance=0.0, minimum_travel_heading=0.0,
                         initial_map_size=3.0)
    slam = FastSlam(cfg, initial_pose=tuple(truth[0]))
    sizes = []
    for k, pose in enumerate(truth):
        slam.process(tuple(pose), scan_at(occ, pose, k + 1))
        sizes.append(slam._map.spec.shape)
        if mode == 'shared':
            m, field = slam._map, slam._field
            want = distance_transform(m.match_occupied(), m.spec.resolution,
                                      cfg.likelihood_max_dist)
            np.testing.assert_array_equal(field.dist, want)
            continue
        grids, field = slam._grids, slam._pfield
        for j in range(grids.count):
            want = distance_transform(grids.occupancy(j), grids.spec.resolution,
                                      cfg.likelihood_max_dist)
            np.testing.assert_array_equal(field.dense(j), want)
    assert len(set(sizes)) > 1            # the map grew


def test_best_path_follows_the_resampling_parents_back() -> None:
    slam = FastSlam(FastSlamConfig(particles=3), initial_pose=(0.0, 0.0, 0.0))
    p = [np.array([[0.0, 0, 0], [1, 0, 0], [2, 0, 0]]),
         np.array([[10.0, 0, 0], [11, 0, 0], [12, 0, 0]]),
         np.array([[20.0, 0, 0], [21, 0, 0], [22, 0, 0]])]
    odom = (0.0, 0.0, 0.0)
    # update 1 resampled: particle i came from particle parents[i] of update 0
    slam._lineage = [(p[0], None, odom), (p[1], np.array([2, 2, 0]), odom), (p[2], None, odom)]
    slam._best = 1
    np.testing.assert_array_equal(slam.best_path()[:, 0], [2.0, 11.0, 21.0])
    slam._best = 2
    np.testing.assert_array_equal(slam.best_path()[:, 0], [0.0, 12.0, 22.0])
    # a row after update 2, odometry 0.5 m further: its lineage pose moved by that
    traj = np.array([[1.0, 0.0, 0.0, 0.0]])
    out = slam.lineage_trajectory(traj, [(2, 0.5, 0.0, 0.0)])
    np.testing.assert_allclose(out[0], [1.0, 22.5, 0.0, 0.0])


def test_the_travel_gate_follows_the_sensor_range_and_field_of_view() -> None:
    occ = world()
    pose = np.array([0.0, 0.0, 0.0])
    wide = scan_at(occ, pose, 1)                          # 180 deg, walls 2.5-5 m away
    a = np.radians(np.arange(-29, 29, 1.0))               # a 58 deg depth-camera scan, 3 m
    r = cast_rays(occ, WORLD, 0.0, 0.0, a, 8.0)
    r[r > 3.0] = np.inf
    narrow = Scan(r.astype(np.float32), float(a[0]), math.radians(1.0), 0.05, 3.0, stamp_ns=1)
    cfg = FastSlamConfig(particles=3)
    gates = {}
    for name, scan in (('wide', wide), ('narrow', narrow)):
        slam = FastSlam(cfg, initial_pose=(0.0, 0.0, 0.0))
        beams = slam._prepare(scan)
        gates[name] = (slam.travel_gate(beams), beams.extra['usable_range'])
    (wd, wh), wide_range = gates['wide']
    (nd, nh), narrow_range = gates['narrow']
    assert wh == pytest.approx(min(0.5, 0.16 * math.radians(178.0)))   # 2 deg beams
    assert wd == pytest.approx(min(1.0, 0.07 * wide_range))
    assert nh == pytest.approx(0.16 * math.radians(57.0))
    assert nd == pytest.approx(0.07 * narrow_range) and nd <= 0.21
    # the same 0.2 m step updates the filter behind the short sensor only
    for scan, want in ((wide, False), (narrow, True)):
        slam = FastSlam(cfg, initial_pose=(0.0, 0.0, 0.0))
        slam.process((0.0, 0.0, 0.0), scan)
        moved = Scan(scan.ranges, scan.angle_min, scan.angle_increment, scan.range_min,
                     scan.range_max, stamp_ns=2)
        assert slam.process((0.2, 0.0, 0.0), moved) is want


@pytest.mark.parametrize('mode', ['per_particle', 'shared'])
def test_unknown_likelihood_lifts_end_points_in_unobserved_cells_only(mode: str) -> None:
    # A weighting beam that ends in territory the map has never seen no longer scores like one
    # that ends in space the map knows to be free (which contradicts the scan).
    import dataclasses

    occ = world()
    first = scan_at(occ, np.zeros(3), 1)            # maps the half of the room in front (x > 0)
    a = math.radians(40.0)                          # a beam of the first scan, 3 m along it
    known_free, unseen, off_grid = (3 * math.cos(a), 3 * math.sin(a)), (-2.5, -2.0), (20.0, 0.0)
    # (each more than 0.5 m from every wall)

    def log_likelihoods(u: float) -> list[float]:
        slam = FastSlam(FastSlamConfig(particles=1, map_mode=mode, unknown_likelihood=u),
                        np.random.default_rng(0))
        slam.process((0.0, 0.0, 0.0), first)
        beams = slam._prepare(first)
        return [float(slam._log_likelihood(
            np.zeros((1, 3)), dataclasses.replace(beams, weight_points=np.array([p])))[0])
            for p in (known_free, unseen, off_grid)]

    off = log_likelihoods(0.0)
    assert off[0] == pytest.approx(math.log(0.1), abs=1e-4)     # far from every wall: z_rand
    assert off[1] == pytest.approx(off[0]) and off[2] == pytest.approx(off[0])
    on = log_likelihoods(0.55)
    assert on[0] == pytest.approx(off[0])
    assert on[1] == pytest.approx(math.log(0.55)) and on[2] == pytest.approx(math.log(0.55))
    with pytest.raises(ConfigError, match='unknown_likelihood'):
        FastSlamConfig(unknown_likelihood=1.5)


@pytest.mark.parametrize('mode', ['per_particle', 'shared'])
def test_a_filter_whose_scans_all_held_nothing_has_a_map_of_its_grids_shape(mode: str) -> None:
    # A Kinect facing nothing for a whole (short) run: the filter never updates, and the map
    # it saves must still be one grid (its cells the spec's shape), not a crash at save time.
    slam = FastSlam(FastSlamConfig(map_mode=mode), np.random.default_rng(0),
                    initial_pose=(14.875, 1.975, 0.0))
    for k in range(3):
        with pytest.raises(ScanError):
            slam.process((0.1 * k, 0.0, 0.0), Scan(np.full(90, np.nan), -1.5, 0.03, 0.05, 8.0,
                                                   stamp_ns=1 + k))
    m = slam.map
    assert slam.stats['updates'] == 0
    assert m.logodds.shape == m.spec.shape


def _fan(occ: np.ndarray, pose: np.ndarray, stamp: int, fan_deg: float,
         blind: bool = False) -> Scan:
    angles = np.radians(np.arange(-fan_deg / 2, fan_deg / 2 + 1e-9, 2.0))
    r = cast_rays(occ, WORLD, pose[0], pose[1], pose[2] + angles, 8.0).astype(np.float32)
    if blind:
        r[:] = np.inf
    return Scan(r, float(angles[0]), math.radians(2.0), 0.05, 8.0, stamp_ns=stamp)


@pytest.mark.parametrize('mode', ['shared', 'per_particle'])
def test_a_wide_scan_with_no_return_inside_mapped_walls_clears_nothing(mode: str) -> None:
    # A blocked or failing lidar sends +inf on every beam: mapped, those beams cleared every
    # wall around the robot, the prior's too. A 58 deg depth-camera fan that sees nothing
    # (open space ahead, or a wall the prior has and the building lacks) is mapped as ever.
    occ = world()
    prior = PriorGrid(np.where(occ, 0.8, 0.4), WORLD)
    truth = path(40)
    cfg = FastSlamConfig(particles=6, map_mode=mode, seed=4, minimum_travel_distance=0.0,
                         minimum_travel_heading=0.0)
    slam = FastSlam(cfg, prior=prior, initial_pose=tuple(truth[0]))
    for k in range(4):
        slam.process(tuple(truth[k]), _fan(occ, truth[k], k + 1, 360.0))
    mapped = slam.map.probability().copy()
    for k in range(4, 8):
        with pytest.raises(ScanError, match='blocked or failing scanner'):
            slam.process(tuple(truth[k]), _fan(occ, truth[k], k + 1, 360.0, blind=True))
    np.testing.assert_array_equal(slam.map.probability(), mapped)
    assert math.dist(slam.pose[:2], truth[7][:2]) < 0.25      # odometry followed meanwhile
    assert slam.process(tuple(truth[8]), _fan(occ, truth[8], 9, 360.0))
    # the narrow fan is mapped: its free beams lower the occupancy of what they cross
    before = slam.map.probability().copy()
    assert slam.process(tuple(truth[9]), _fan(occ, truth[9], 10, 58.0, blind=True))
    after = slam.map.probability()
    assert (after < 0.2).sum() > (before < 0.2).sum() + 100
    # and a wide fan in open space (no wall within its range) too
    open_cfg = FastSlamConfig(particles=6, map_mode=mode, seed=4, max_laser_range=1.0,
                              minimum_travel_distance=0.0, minimum_travel_heading=0.0)
    slam = FastSlam(open_cfg, prior=prior, initial_pose=(0.0, 0.0, 0.0))
    assert slam.process((0.0, 0.0, 0.0), _fan(occ, np.zeros(3), 1, 360.0, blind=True))


def test_exact_odometry_and_narrow_scans_without_a_prior_keep_the_path_near_it() -> None:
    """A 58 deg, 3 m depth-camera scan fixes little of the pose, so every update of the best
    particle's path keeps most of its motion-noise draw: with a motion model near a good
    odometry's error (the defaults / 4, as the README suggests for such a robot) the path
    stays near an exact one (mean worst error over four seeds 0.34 m; 0.79 m with the
    defaults, set for real laser logs)."""
    occ = world()

    def kinect(pose: np.ndarray, stamp: int) -> Scan:
        a = np.radians(np.linspace(-29.0, 29.0, 120))
        r = cast_rays(occ, WORLD, pose[0], pose[1], pose[2] + a, 3.0)
        r = np.where(r >= 3.0, np.inf, r)
        return Scan(r.astype(np.float32), float(a[0]), float(a[1] - a[0]), 0.4, 3.0,
                    stamp_ns=stamp)

    truth = path(60)
    worst = []
    for seed in range(4):
        slam = FastSlam(FastSlamConfig(seed=seed, proposal='motion', alpha1=0.005,
                                       alpha2=0.000625, alpha3=0.0025, alpha4=0.000625),
                        initial_pose=tuple(truth[0]))
        rows, anchors = [], []
        for k, pose in enumerate(truth):
            try:
                slam.process(tuple(pose), kinect(pose, k + 1))
            except ScanError:
                pass                                     # facing open space: nothing in range
            rows.append((k, *slam.pose))
            anchors.append(slam.anchor(tuple(pose)))
        est = slam.lineage_trajectory(np.array(rows), anchors)
        worst.append(np.hypot(est[:, 1] - truth[:, 0], est[:, 2] - truth[:, 1]).max())
    assert np.mean(worst) < 0.5


@pytest.mark.parametrize('beams, step_deg', [(181, 1.0), (361, 0.5)])
def test_a_blocked_half_turn_scanner_is_refused_too(beams, step_deg) -> None:
    # A SICK-style 181 x 1 deg (or 361 x 0.5 deg) fan: its float32 step times its gaps spans
    # a hair under 180 deg, and a blocked one slipped past the check and cleared the walls
    occ = world()
    prior = PriorGrid(np.where(occ, 0.8, 0.4), WORLD)
    truth = path(40)
    cfg = FastSlamConfig(particles=6, seed=4, minimum_travel_distance=0.0,
                         minimum_travel_heading=0.0)

    def lidar(pose, stamp, blind):
        angles = np.radians(-90.0 + step_deg * np.arange(beams))
        r = cast_rays(occ, WORLD, pose[0], pose[1], pose[2] + angles, 8.0).astype(np.float32)
        if blind:
            r[:] = np.inf
        return Scan(r, float(angles[0]), float(np.float32(math.radians(step_deg))), 0.05, 8.0,
                    stamp_ns=stamp)

    slam = FastSlam(cfg, prior=prior, initial_pose=tuple(truth[0]))
    for k in range(4):
        slam.process(tuple(truth[k]), lidar(truth[k], k + 1, False))
    mapped = slam.map.probability().copy()
    for k in range(4, 8):
        with pytest.raises(ScanError, match='blocked or failing scanner'):
            slam.process(tuple(truth[k]), lidar(truth[k], k + 1, True))
    np.testing.assert_array_equal(slam.map.probability(), mapped)


def test_per_particle_maps_keep_the_prior_walls_next_to_each_particles_hits(monkeypatch) -> None:
    """Each particle's map is the prior plus the scan seen from its own pose, with the free
    samples just before a hit not lowering the prior's walls (core/ism.HIT_BAND_CELLS)."""
    from prior_slam.core import ism
    from prior_slam.core.ism import OccupancyGridMap

    occ = world()
    pose = path(10)[0]
    prior = PriorGrid(np.where(occ, 0.7, 0.4), WORLD)
    cfg = FastSlamConfig(particles=6, map_mode='per_particle', seed=4, patch_size=16)
    # started 4 cm off, so the particles' end points fall inside the walls
    slam = FastSlam(cfg, prior=prior, initial_pose=(pose[0] + 0.04, pose[1] - 0.03, pose[2]))
    scan = scan_at(occ, pose, 1)
    slam.process(tuple(pose), scan)
    grids = slam._grids
    differs = 0
    for j, p in enumerate(slam.particle_poses):
        ref = OccupancyGridMap(grids.spec, l0=grids.l0)
        ref.integrate(scan, tuple(p))
        np.testing.assert_allclose(grids.dense(j), ref.logodds, atol=1e-6)
        with monkeypatch.context() as mp:
            mp.setattr(ism, 'HIT_BAND_CELLS', 0.0)
            plain = OccupancyGridMap(grids.spec, l0=grids.l0)
            plain.integrate(scan, tuple(p))
        walls = grids.l0 > 0
        assert np.all(ref.logodds[walls] >= plain.logodds[walls])
        differs += int((ref.logodds[walls] > plain.logodds[walls]).any())
    assert differs > 0
