"""Map F2 and trajectory metrics against hand-computed cases, and `prior-slam evaluate`."""
from __future__ import annotations

import json
import math

import numpy as np
import pytest

from prior_slam.cli import main as cli_main
from prior_slam.core.grid import GridSpec
from prior_slam.core.trajectory_metrics import relative_motion
from prior_slam.errors import MapFileError, TrajectoryError
from prior_slam.evaluation import (Grid, Truth, evaluate_map, evaluate_trajectory, load_grid,
                                   load_truth, resample_to, score_on_truth, time_average)
from prior_slam.io.mapio import save_map
from prior_slam.io.trajectory import write_tum

from conftest import dataset_file


def room_walls() -> np.ndarray:
    """6 x 8 cells: a closed box of 24 wall cells (bottom 8, top 8, left 4, right 4)."""
    walls = np.zeros((6, 8), dtype=bool)
    walls[0, :] = walls[5, :] = True
    walls[:, 0] = walls[:, 7] = True
    return walls


def as_grid(p: np.ndarray, spec: GridSpec, unknown: np.ndarray | None = None) -> Grid:
    unknown = np.zeros(p.shape, dtype=bool) if unknown is None else unknown
    return Grid(np.where(unknown, 0.5, p).astype(np.float64), unknown, spec)


SPEC = GridSpec(resolution=0.1, width=8, height=6, origin_x=-0.4, origin_y=0.2)
TRUTH = Truth(room_walls(), np.zeros((6, 8), dtype=bool), SPEC)


# ------------------------------------------------------------------------------------- maps

def test_f2_of_a_perfect_map_is_one() -> None:
    p = np.where(room_walls(), 0.9, 0.1)
    s = score_on_truth(as_grid(p, SPEC), TRUTH)
    assert (s.f2, s.precision, s.recall, s.tp, s.fp, s.fn) == (1.0, 1.0, 1.0, 24, 0, 0)


def test_f2_of_an_empty_map_is_zero() -> None:
    unknown = np.ones((6, 8), dtype=bool)
    s = score_on_truth(as_grid(np.full((6, 8), 0.5), SPEC, unknown), TRUTH)
    assert (s.f2, s.tp, s.fn, s.fp) == (0.0, 0, 24, 0)


def test_f2_with_one_wall_missing_matches_the_hand_computed_value() -> None:
    walls = room_walls()
    walls[1:5, 7] = False           # the right wall (4 cells) is missing
    s = score_on_truth(as_grid(np.where(walls, 0.9, 0.1), SPEC), TRUTH)
    # TP 20, FN 4, FP 0: F2 = 5*20 / (5*20 + 4*4 + 0)
    assert (s.tp, s.fn, s.fp) == (20, 4, 0)
    assert s.f2 == pytest.approx(100 / 116)
    assert s.recall == pytest.approx(20 / 24)


def test_f2_counts_an_extra_wall_as_false_positives() -> None:
    walls = room_walls()
    walls[3, 1:7] = True            # an extra interior wall of 6 cells
    s = score_on_truth(as_grid(np.where(walls, 0.9, 0.1), SPEC), TRUTH)
    assert (s.tp, s.fp, s.fn) == (24, 6, 0)
    assert s.f2 == pytest.approx(120 / 126)
    assert s.precision == pytest.approx(24 / 30)


def test_unknown_cells_count_as_negative_or_are_left_out() -> None:
    p = np.where(room_walls(), 0.9, 0.1)
    unknown = np.zeros((6, 8), dtype=bool)
    unknown[:, 6:] = True           # right two columns unexplored: 6 wall + 2 border cells
    g = as_grid(p, SPEC, unknown)
    neg = score_on_truth(g, TRUTH, unknown='negative')
    ign = score_on_truth(g, TRUTH, unknown='ignore')
    # right column (6 walls) + column 6 (top and bottom walls) are unknown: 8 wall cells
    assert (neg.tp, neg.fn) == (16, 8)
    assert neg.f2 == pytest.approx(80 / 112)
    assert (ign.tp, ign.fn, ign.f2) == (16, 0, 1.0)


def test_positive_class_free_scores_free_cells() -> None:
    walls = room_walls()
    p = np.where(walls, 0.9, 0.1)
    p[2, 2] = 0.9                   # one free cell wrongly occupied
    s = score_on_truth(as_grid(p, SPEC), TRUTH, positive='free')
    assert (s.tp, s.fn, s.fp) == (23, 1, 0)


def test_a_finer_map_is_scored_on_the_truth_grid_by_world_coordinates() -> None:
    # the same room at 0.05 m: each truth cell is 2 x 2 map cells; only ONE of the four holds
    # the wall, which is enough (a cell is a wall if any part of it is)
    fine = GridSpec(resolution=0.05, width=16, height=12, origin_x=-0.4, origin_y=0.2)
    p = np.full((12, 16), 0.1)
    rows, cols = np.nonzero(room_walls())
    p[rows * 2 + 1, cols * 2] = 0.9
    s = score_on_truth(as_grid(p, fine), TRUTH)
    assert (s.tp, s.fp, s.fn) == (24, 0, 0)


def test_a_coarser_shifted_map_takes_the_cell_under_each_truth_cell() -> None:
    # truth 4 x 4 cells of 0.1 m at origin 0; map 2 x 2 cells of 0.2 m, its left column a wall
    spec = GridSpec(resolution=0.1, width=4, height=4)
    walls = np.zeros((4, 4), dtype=bool)
    walls[:, :2] = True
    coarse = GridSpec(resolution=0.2, width=2, height=2)
    g = as_grid(np.array([[0.9, 0.1], [0.9, 0.1]]), coarse)
    r = resample_to(g, spec)
    assert np.array_equal(r.p_occ > 0.5, walls)
    # shifted by one coarse cell to the right, the map no longer covers the truth's left half
    moved = GridSpec(resolution=0.2, width=2, height=2, origin_x=0.2)
    r = resample_to(as_grid(np.array([[0.9, 0.1], [0.9, 0.1]]), moved), spec)
    assert r.unknown[:, :2].all() and (r.p_occ[:, 2:] > 0.5).all()


def test_a_rotated_map_is_placed_by_its_yaw() -> None:
    spec = GridSpec(resolution=1.0, width=3, height=3, origin_x=-1.5, origin_y=-1.5)
    walls = np.zeros((3, 3), dtype=bool)
    walls[2, 1] = True              # cell north of the centre
    truth = Truth(walls, np.zeros((3, 3), dtype=bool), spec)
    p = np.full((3, 3), 0.1)
    p[1, 2] = 0.9                   # cell east of the centre in the map's own frame
    # the map's frame is turned +90 deg about the world origin: its east is the world's north
    spec_r = GridSpec(resolution=1.0, width=3, height=3, origin_x=1.5, origin_y=-1.5)
    g = Grid(p, np.zeros((3, 3), dtype=bool), spec_r, yaw=math.pi / 2)
    assert score_on_truth(g, truth).f2 == 1.0


def test_evaluate_map_reads_nav2_files_and_snapshots(tmp_path) -> None:
    walls = room_walls()
    save_map(tmp_path / 'truth.yaml', np.where(walls, 1.0, 0.0), SPEC)
    part = walls.copy()
    part[1:5, 7] = False
    save_map(tmp_path / 'map.yaml', np.where(part, 0.9, 0.1), SPEC, mode='scale')
    snaps = tmp_path / 'run' / 'snapshots'
    snaps.mkdir(parents=True)
    stages = [np.zeros_like(walls), walls & (np.arange(8) < 4)[None, :], part]
    for update, stage in zip((0, 5, 10), stages, strict=True):
        np.savez(snaps / f'map_{update:06d}.npz', p_occ=np.where(stage, 0.9, 0.5),
                 resolution=SPEC.resolution, origin_x=SPEC.origin_x, origin_y=SPEC.origin_y,
                 stamp_ns=update * 10**8, update=update)
    r = evaluate_map(tmp_path / 'map.yaml', tmp_path / 'truth.yaml',
                     snapshots=tmp_path / 'run')
    assert r['f2'] == pytest.approx(100 / 116)
    series = r['snapshots']['series']
    assert [e['update'] for e in series] == [0, 5, 10]
    # stage 1: left half = bottom 4 + top 4 + left 4 = 12 TP, 12 FN -> 60 / 108
    assert [e['f2'] for e in series] == pytest.approx([0.0, 60 / 108, 100 / 116])
    assert r['snapshots']['final_f2'] == pytest.approx(100 / 116)
    # step average over updates 0..10: 0 for 5 updates, 60/108 for 5, the last for 1
    assert r['snapshots']['mean_f2'] == pytest.approx((5 * 60 / 108 + 100 / 116) / 11)


def test_npy_grids_take_their_placement_from_the_yaml_beside_them(tmp_path) -> None:
    save_map(tmp_path / 'truth.yaml', np.where(room_walls(), 1.0, 0.0), SPEC)
    np.save(tmp_path / 'truth.npy', room_walls())
    t = load_truth(tmp_path / 'truth.npy')
    assert np.array_equal(t.occupied, room_walls()) and t.spec == SPEC
    np.save(tmp_path / 'alone.npy', room_walls())
    with pytest.raises(MapFileError, match='alone.yaml'):
        load_grid(tmp_path / 'alone.npy')


def test_time_average_is_the_plain_mean_when_every_update_is_sampled() -> None:
    assert time_average(np.array([0.2, 0.4, 0.6]), np.array([1, 2, 3])) == pytest.approx(0.4)


# ------------------------------------------------------------------------------ trajectories

def straight_line() -> np.ndarray:
    t = np.arange(4.0)
    return np.column_stack([t, t, np.zeros(4), np.zeros(4)])


def test_ate_of_a_rotated_and_shifted_trajectory_is_zero_after_alignment() -> None:
    ref = straight_line()
    # estimate: the reference turned +90 deg about the origin, then moved by (1, 0)
    est = np.column_stack([ref[:, 0], 1.0 - ref[:, 2], ref[:, 1], ref[:, 3] + math.pi / 2])
    r = evaluate_trajectory(est, reference=ref)
    assert r['ate']['rmse'] == pytest.approx(0.0, abs=1e-12)
    assert r['ate']['rot_rmse_deg'] == pytest.approx(0.0, abs=1e-9)
    assert r['ate']['align_yaw_deg'] == pytest.approx(-90.0)
    # unaligned errors 1, 1, sqrt(5), sqrt(13): RMSE = sqrt(20 / 4)
    assert r['ate_unaligned']['rmse'] == pytest.approx(math.sqrt(5.0))
    assert r['ate_unaligned']['rot_rmse_deg'] == pytest.approx(90.0)
    assert evaluate_trajectory(est, reference=ref, align=False)['ate']['rmse'] == \
        pytest.approx(math.sqrt(5.0))


def test_ate_compares_poses_at_the_times_of_the_sparser_trajectory() -> None:
    # A stop-and-read run keeps poses only at its stops; the truth is dense. Each stop turns the
    # robot 60 deg on the spot (at t = 1..2 s of each 3 s leg), then it waits.
    t = np.arange(0.0, 12.0 + 1e-9, 0.05)
    leg = np.clip(np.mod(t, 3.0) - 1.0, 0.0, 1.0) + np.floor(t / 3.0)
    truth = np.column_stack([t, np.zeros_like(t), np.zeros_like(t), np.radians(60.0) * leg])
    stops = truth[::60]                                   # t = 0, 3, 6, 9, 12: exact poses
    for est, ref in ((stops, truth), (truth, stops)):
        r = evaluate_trajectory(est, reference=ref, align=False)
        assert r['ate']['count'] == len(stops)
        assert r['ate']['rot_rmse_deg'] == pytest.approx(0.0, abs=1e-9)
    # off by 2 deg at every stop: the error at the stops, not a line across each turn
    off = stops.copy()
    off[:, 3] += math.radians(2.0)
    r = evaluate_trajectory(off, reference=truth, align=False)
    assert r['ate']['rot_rmse_deg'] == pytest.approx(2.0)


def loop_trajectory() -> np.ndarray:
    t = np.linspace(0.0, 20.0, 81)
    a = t / 20.0 * 2 * math.pi
    return np.column_stack([t, 3 * np.cos(a), 2 * np.sin(a), a + math.pi / 2])


def relations_of(traj: np.ndarray, step: int = 4) -> np.ndarray:
    i = np.arange(0, len(traj) - step, step)
    rel = relative_motion(traj[i, 1:], traj[i + step, 1:])
    return np.column_stack([traj[i, 0], traj[i + step, 0], rel])


def test_relations_built_from_the_trajectory_give_zero_error() -> None:
    traj = loop_trajectory()
    rel = relations_of(traj)
    e = evaluate_trajectory(traj, relations=rel)['relations']
    assert e['used'] == e['total'] == len(rel)
    assert e['trans_mean'] == pytest.approx(0.0, abs=1e-9)
    assert e['rot_max_deg'] == pytest.approx(0.0, abs=1e-9)


def test_a_known_relation_perturbation_gives_the_known_error() -> None:
    traj = loop_trajectory()
    rel = relations_of(traj)
    rel[3, 2] += 0.1                # one relation 10 cm longer
    rel[7, 4] += math.radians(2.0)  # another turned by 2 deg
    e = evaluate_trajectory(traj, relations=rel)['relations']
    n = len(rel)
    assert e['trans_max'] == pytest.approx(0.1)
    assert e['trans_mean'] == pytest.approx(0.1 / n)
    assert e['rot_max_deg'] == pytest.approx(2.0)
    assert e['rot_mean_deg'] == pytest.approx(2.0 / n)


def test_relations_interpolate_between_poses_and_honour_the_tolerance_at_the_ends() -> None:
    est = np.array([[0.0, 0.0, 0.0, 0.0], [1.0, 1.0, 0.0, 0.0], [2.0, 2.0, 0.0, 0.0]])
    rel = np.array([[0.5, 1.5, 1.0, 0.0, 0.0],      # between poses: exact by interpolation
                    [1.0, 2.03, 1.0, 0.0, 0.0],     # 0.03 s after the end: end pose used
                    [1.0, 2.2, 1.2, 0.0, 0.0],      # 0.2 s after the end: left out
                    [-0.04, 1.0, 1.0, 0.0, 0.0]])   # 0.04 s before the start: start pose used
    e = evaluate_trajectory(est, relations=rel, tolerance=0.05)['relations']
    assert (e['used'], e['total']) == (3, 4)
    assert e['trans_max'] == pytest.approx(0.0, abs=1e-12)
    e0 = evaluate_trajectory(est, relations=rel, tolerance=0.0)['relations']
    assert e0['used'] == 1
    with pytest.raises(TrajectoryError, match='no relation'):
        evaluate_trajectory(est, relations=rel[2:3], tolerance=0.05)


# -------------------------------------------------------------------------------------- CLI

def test_cli_evaluate_map_prints_one_json_object(tmp_path, capsys) -> None:
    save_map(tmp_path / 'truth.yaml', np.where(room_walls(), 1.0, 0.0), SPEC)
    walls = room_walls()
    walls[1:5, 7] = False
    save_map(tmp_path / 'map.yaml', np.where(walls, 1.0, 0.0), SPEC)
    code = cli_main(['evaluate', 'map', str(tmp_path / 'map.yaml'), '--truth',
                     str(tmp_path / 'truth.yaml'), '--json'])
    out = capsys.readouterr().out
    assert code == 0
    doc = json.loads(out)
    assert doc['f2'] == pytest.approx(100 / 116) and doc['fn'] == 4
    assert cli_main(['evaluate', 'map', str(tmp_path / 'map.yaml'), '--truth',
                     str(tmp_path / 'truth.yaml')]) == 0
    assert 'F2' in capsys.readouterr().out


def test_cli_evaluate_trajectory_reports_ate_and_relations(tmp_path, capsys) -> None:
    traj = loop_trajectory()
    write_tum(tmp_path / 'est.tum', traj)
    moved = traj.copy()
    moved[:, 1] += 0.3
    write_tum(tmp_path / 'ref.tum', moved)
    assert cli_main(['evaluate', 'trajectory', str(tmp_path / 'est.tum'), '--reference',
                     str(tmp_path / 'ref.tum'), '--json']) == 0
    doc = json.loads(capsys.readouterr().out)
    assert doc['ate']['rmse'] == pytest.approx(0.0, abs=1e-5)
    assert doc['ate_unaligned']['rmse'] == pytest.approx(0.3, abs=1e-5)
    rel = relations_of(traj)
    (tmp_path / 'rel').write_text(''.join(
        f'{a:.9f} {b:.9f} {x:.9f} {y:.9f} 0 0 0 {w:.9f}\n' for a, b, x, y, w in rel))
    assert cli_main(['evaluate', 'trajectory', str(tmp_path / 'est.tum'), '--relations',
                     str(tmp_path / 'rel')]) == 0
    assert 'relations used' in capsys.readouterr().out


def test_cli_evaluate_bad_input_is_one_line_and_exit_2(tmp_path, capsys) -> None:
    save_map(tmp_path / 'truth.yaml', np.where(room_walls(), 1.0, 0.0), SPEC)
    code = cli_main(['evaluate', 'map', str(tmp_path / 'missing.yaml'), '--truth',
                     str(tmp_path / 'truth.yaml'), '--json'])
    err = capsys.readouterr().err
    assert code == 2 and len(err.strip().splitlines()) == 1 and 'missing.yaml' in err
    (tmp_path / 'bad.tum').write_text('1 2 3\n')
    code = cli_main(['evaluate', 'trajectory', str(tmp_path / 'bad.tum'), '--reference',
                     str(tmp_path / 'bad.tum')])
    err = capsys.readouterr().err
    assert code == 2 and 'line 1' in err and len(err.strip().splitlines()) == 1


def test_intel_gmapping_poses_score_the_published_relations_error(datasets) -> None:
    import gzip

    corrected = dataset_file(datasets, 'carmen_intel_910scan_odom_and_corrected_json/'
                                       'intel_corrected_log.json.gz')
    rel_path = dataset_file(datasets, 'carmen_slam_benchmark_relations/intel.relations')
    from prior_slam.io.trajectory import read_relations

    doc = json.loads(gzip.decompress(corrected.read_bytes()))['map']
    est = np.array(sorted([float(k), v['x'], v['y'], v['theta']] for k, v in doc.items()))
    rel = read_relations(rel_path)
    times = est[:, 0]
    near = lambda t: np.min(np.abs(times - t[:, None]), axis=1) < 1e-6  # noqa: E731
    inside = rel[near(rel[:, 0]) & near(rel[:, 1])]
    e = evaluate_trajectory(est, relations=inside, tolerance=0.0)['relations']
    # the 90 relations with both stamps among the scans; GMapping's published poses score
    # about 0.037 +- 0.027 m and under 1 deg on them, raw odometry metres
    assert e['used'] == 90
    assert e['trans_mean'] == pytest.approx(0.037, abs=0.005)
    assert e['trans_std'] == pytest.approx(0.027, abs=0.005)
    assert e['rot_mean_deg'] < 1.0


def test_tum_quaternions_are_normalised_and_a_zero_or_nan_row_is_named(tmp_path) -> None:
    from prior_slam.io.trajectory import read_tum

    yaw = 0.7
    qz, qw = math.sin(yaw / 2), math.cos(yaw / 2)
    (tmp_path / 'scaled.tum').write_text(f'1.0 0 0 0 0 0 {3 * qz} {3 * qw}\n')
    assert read_tum(tmp_path / 'scaled.tum')[0, 3] == pytest.approx(yaw)
    for name, row in (('zero.tum', '2.0 1 2 0 0 0 0 0'), ('nan.tum', '2.0 nan 2 0 0 0 0 1')):
        (tmp_path / name).write_text(f'1.0 0 0 0 0 0 0 1\n{row}\n')
        with pytest.raises(TrajectoryError, match=f"{name}' line 2"):
            read_tum(tmp_path / name)


def test_a_map_that_misses_the_truth_is_refused_or_warned_not_scored_silently(
        tmp_path, capsys) -> None:
    save_map(tmp_path / 'truth.yaml', np.where(room_walls(), 1.0, 0.0), SPEC)
    far = GridSpec(0.1, 8, 6, origin_x=1000.0, origin_y=0.2)      # 1 km away
    save_map(tmp_path / 'far.yaml', np.where(room_walls(), 1.0, 0.0), far)
    args = ['evaluate', 'map', str(tmp_path / 'far.yaml'), '--truth', str(tmp_path / 'truth.yaml')]
    # unknown cells left out: nothing at all is scored
    assert cli_main([*args, '--unknown', 'ignore']) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and 'no cell' in err[0] and 'origins' in err[0]
    # unknown cells negative: every truth wall missed, F2 0, with a warning saying why
    assert cli_main([*args, '--json']) == 0
    captured = capsys.readouterr()
    doc = json.loads(captured.out)
    assert doc['f2'] == 0.0 and doc['overlap_cells'] == 0
    assert 'warning: no known cell of the map' in captured.err


def test_a_truth_without_the_positive_class_is_refused(tmp_path, capsys) -> None:
    nowalls = np.zeros(room_walls().shape)
    save_map(tmp_path / 'truth.yaml', nowalls, SPEC)
    save_map(tmp_path / 'map.yaml', nowalls, SPEC)
    args = ['evaluate', 'map', str(tmp_path / 'map.yaml'), '--truth', str(tmp_path / 'truth.yaml')]
    assert cli_main(args) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and 'no wall cell' in err[0]
    assert cli_main([*args, '--positive', 'free', '--json']) == 0
    assert json.loads(capsys.readouterr().out)['f2'] == 1.0


def test_a_trajectory_with_two_poses_at_one_stamp_is_refused_naming_the_lines(tmp_path) -> None:
    from prior_slam.io.trajectory import read_tum

    traj = loop_trajectory()[:10]
    write_tum(tmp_path / 'a.tum', traj)
    lines = (tmp_path / 'a.tum').read_text().splitlines(keepends=True)
    (tmp_path / 'rep.tum').write_text(''.join(lines[:5] + [lines[4]] + lines[5:]))
    assert np.allclose(read_tum(tmp_path / 'rep.tum'), read_tum(tmp_path / 'a.tum'))
    moved = lines[4].split()
    moved[1] = str(float(moved[1]) + 5.0)
    (tmp_path / 'dup.tum').write_text(''.join(lines[:5] + [' '.join(moved) + '\n'] + lines[5:]))
    with pytest.raises(TrajectoryError, match=r'lines 5 and 6: two different poses at t=\d'):
        read_tum(tmp_path / 'dup.tum')
    flipped = lines[4].split()            # the same rotation, the quaternion's sign flipped
    flipped[4:] = [str(-float(v)) for v in flipped[4:]]
    (tmp_path / 'flip.tum').write_text(''.join(lines[:5] + [' '.join(flipped) + '\n']
                                               + lines[5:]))
    assert np.allclose(read_tum(tmp_path / 'flip.tum'), read_tum(tmp_path / 'a.tum'))


def test_trajectory_warnings_for_a_degenerate_alignment_and_a_partial_estimate(
        tmp_path, capsys) -> None:
    traj = loop_trajectory()
    write_tum(tmp_path / 'ref.tum', traj)
    write_tum(tmp_path / 'one.tum', traj[5:6])
    assert cli_main(['evaluate', 'trajectory', str(tmp_path / 'one.tum'), '--reference',
                     str(tmp_path / 'ref.tum'), '--json']) == 0
    captured = capsys.readouterr()
    doc = json.loads(captured.out)
    assert doc['ate']['count'] == 1 and len(doc['warnings']) == 2
    assert 'alignment' in captured.err and 'spans 0.0 s of' in captured.err
    # a robot turning on the spot: aligning positions fixes no rotation
    spin = traj.copy()
    spin[:, 1:3] = [1.0, 2.0]
    write_tum(tmp_path / 'spin.tum', spin)
    assert cli_main(['evaluate', 'trajectory', str(tmp_path / 'spin.tum'), '--reference',
                     str(tmp_path / 'spin.tum')]) == 0
    assert 'hardly moves' in capsys.readouterr().err
    # every 10th pose over the whole run (a stop-and-read estimate) covers it all
    write_tum(tmp_path / 'sparse.tum', traj[::10])
    assert cli_main(['evaluate', 'trajectory', str(tmp_path / 'sparse.tum'), '--reference',
                     str(tmp_path / 'ref.tum')]) == 0
    assert 'warning' not in capsys.readouterr().err


def test_a_reader_that_goes_away_ends_the_command_quietly(tmp_path) -> None:
    import os
    import subprocess
    import sys

    traj = loop_trajectory()
    write_tum(tmp_path / 'ref.tum', traj)
    read, write = os.pipe()
    os.close(read)                               # `... | head` that has already gone
    proc = subprocess.run([sys.executable, '-m', 'prior_slam', 'evaluate', 'trajectory',
                           str(tmp_path / 'ref.tum'), '--reference', str(tmp_path / 'ref.tum')],
                          stdout=write, stderr=subprocess.PIPE, text=True, timeout=60)
    os.close(write)
    assert proc.returncode == 1 and proc.stderr == '', proc.stderr


# ------------------------------------------------------------- nav2 map files as nav2 reads them

def _write_map(tmp_path, name: str, img: np.ndarray, **fields) -> str:
    import cv2

    image = f'{name}.png' if img.ndim == 3 or img.dtype == np.uint16 else f'{name}.pgm'
    assert cv2.imwrite(str(tmp_path / image), img)
    doc = {'image': image, 'resolution': 0.1, 'origin': [0.0, 0.0, 0.0], 'negate': 0,
           'occupied_thresh': 0.65, 'free_thresh': 0.196}
    doc.update(fields)
    (tmp_path / f'{name}.yaml').write_text(
        ''.join(f'{k}: {json.dumps(v) if not isinstance(v, str) else v}\n'
                for k, v in doc.items()))
    return str(tmp_path / f'{name}.yaml')


def test_a_raw_map_reads_values_outside_0_to_100_as_unknown(tmp_path) -> None:
    # nav2's map_saver writes unknown (-1) as 255 in raw mode, and its loader reads any value
    # outside 0..100 back as unknown; a colour picture's value is the mean of its channels
    tmp = tmp_path
    img = np.array([[0, 100, 255], [50, 101, 200]], dtype=np.uint8)
    g = load_grid(_write_map(tmp, 'raw', img, mode='raw'))
    np.testing.assert_array_equal(g.unknown, np.flipud([[False, False, True],
                                                         [False, True, True]]))
    assert g.p_occ[1, 1] == pytest.approx(1.0) and g.p_occ[0, 0] == pytest.approx(0.5)
    rgb = np.dstack([np.full((2, 2), 90, np.uint8), np.full((2, 2), 100, np.uint8),
                     np.full((2, 2), 110, np.uint8)])
    assert (load_grid(_write_map(tmp, 'rgb', rgb, mode='raw')).p_occ == 1.0).all()


def test_a_trinary_map_is_scored_with_its_own_thresholds(tmp_path) -> None:
    # pixels of occ 0.45 are walls under occupied_thresh 0.4, pixels of occ 0.55 free under
    # free_thresh 0.6: nav2 reads them so, and so must the score
    img = np.full((6, 8), 255 - round(0.55 * 255), np.uint8)
    img[np.flipud(room_walls())] = 255 - round(0.45 * 255)
    np.save(tmp_path / 'truth.npy', room_walls())
    (tmp_path / 'truth.yaml').write_text('image: truth.pgm\nresolution: 0.1\n'
                                         'origin: [0.0, 0.0, 0.0]\n')
    with pytest.raises(MapFileError, match='free_thresh'):
        load_grid(_write_map(tmp_path, 'inverted', img, occupied_thresh=0.4, free_thresh=0.6))
    r = evaluate_map(_write_map(tmp_path, 'low', img, occupied_thresh=0.5, free_thresh=0.499),
                     tmp_path / 'truth.npy')
    assert (r['tp'], r['fp'], r['fn']) == (0, 24, 24)   # 0.55 walls, 0.45 free
    r = evaluate_map(_write_map(tmp_path, 'wide', img, occupied_thresh=0.4, free_thresh=0.3),
                     tmp_path / 'truth.npy')
    assert (r['tp'], r['fp'], r['fn']) == (24, 24, 0)   # 0.45 and 0.55 both walls
    r = evaluate_map(_write_map(tmp_path, 'ok', img, occupied_thresh=0.42, free_thresh=0.41),
                     tmp_path / 'truth.npy')
    assert (r['tp'], r['fp'], r['fn']) == (24, 24, 0)


def test_thresholds_that_cannot_be_read_are_one_line_naming_the_field(tmp_path,
                                                                      capsys) -> None:
    img = np.full((6, 8), 254, np.uint8)
    np.save(tmp_path / 'truth.npy', room_walls())
    (tmp_path / 'truth.yaml').write_text('image: t.pgm\nresolution: 0.1\norigin: [0, 0, 0]\n')
    cases = {'occupied_thresh': 'high', 'free_thresh': 'null', 'negate': 'maybe'}
    for field_name, value in cases.items():
        path = _write_map(tmp_path, field_name, img, **{field_name: value})
        assert cli_main(['evaluate', 'map', path, '--truth', str(tmp_path / 'truth.npy')]) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and f"field '{field_name}'" in err[0], err
    path = _write_map(tmp_path, 'list', img, occupied_thresh=[1])
    assert cli_main(['evaluate', 'map', path, '--truth', str(tmp_path / 'truth.npy')]) == 2
    assert "field 'occupied_thresh' must be a number from 0 to 1, got [1]" in \
        capsys.readouterr().err
    path = _write_map(tmp_path, 'big', img, occupied_thresh=1.5)
    assert cli_main(['evaluate', 'map', path, '--truth', str(tmp_path / 'truth.npy')]) == 2
    assert 'got 1.5' in capsys.readouterr().err


def test_a_16_bit_pgm_is_scaled_by_its_maxval(tmp_path) -> None:
    # white is maxval (1000 here), not 65535: the picture is free space, not walls
    body = np.full((6, 8), 1000, dtype='>u2')
    body[0, 0] = 0
    header = b'P5\n# written by a scanner\n8 6\n1000\n'
    (tmp_path / 'm.pgm').write_bytes(header + body.tobytes())
    (tmp_path / 'm.yaml').write_text('image: m.pgm\nresolution: 0.1\norigin: [0, 0, 0]\n')
    g = load_grid(tmp_path / 'm.yaml')
    assert g.p_occ[-1, 0] == 1.0 and (g.p_occ.ravel()[:-8] == 0.0).all()
    assert not g.unknown.any()


def test_a_transparent_pixel_of_a_trinary_map_is_read_as_nav2_reads_it(tmp_path) -> None:
    # nav2 averages the opacity into a trinary map's shade: transparent white is occ 0.25,
    # unknown between free_thresh 0.196 and occupied_thresh 0.65
    img = np.full((2, 2, 4), 255, np.uint8)
    img[0, 0, 3] = 0
    g = load_grid(_write_map(tmp_path, 'alpha', img))
    np.testing.assert_array_equal(g.unknown, [[False, False], [True, False]])


def test_a_finer_maps_unknown_cells_do_not_outvote_its_known_ones() -> None:
    # a 0.05 m map of which one quarter of each 0.1 m truth cell is observed (free, or wall on
    # the truth's walls): each truth cell takes its known quarter, not the unknown 0.5
    fine = GridSpec(resolution=0.05, width=16, height=12, origin_x=SPEC.origin_x,
                    origin_y=SPEC.origin_y)
    walls = np.kron(room_walls(), np.ones((2, 2), dtype=bool))
    unknown = np.ones((12, 16), dtype=bool)
    unknown[::2, ::2] = False
    g = as_grid(np.where(walls, 0.9, 0.1), fine, unknown)
    r = resample_to(g, SPEC)
    assert not r.unknown.any()
    np.testing.assert_array_equal(r.p_occ > 0.5, room_walls())
    free = score_on_truth(g, TRUTH, positive='free')
    assert free.f2 == 1.0
    assert score_on_truth(g, TRUTH, threshold=0.3).fp == 0


def test_the_graded_map_a_run_writes_keeps_its_unknown_cells(tmp_path) -> None:
    p = np.where(room_walls(), 0.9, 0.2)
    unknown = np.zeros((6, 8), dtype=bool)
    unknown[2:4, 2:5] = True
    yaml_path, image = save_map(tmp_path / 'map_probability.yaml', p, SPEC, mode='scale',
                                unknown=unknown)
    assert image.suffix == '.png'
    g = load_grid(yaml_path)
    np.testing.assert_array_equal(g.unknown, unknown)
    np.testing.assert_allclose(g.p_occ[~unknown], p[~unknown], atol=1 / 255)
    s = score_on_truth(g, TRUTH, unknown='ignore', positive='free')
    assert (s.tp, s.fp, s.fn) == (48 - 24 - 6, 0, 0)


def test_unreadable_arrays_snapshots_and_trajectories_are_one_line(tmp_path, capsys) -> None:
    import zipfile

    np.save(tmp_path / 'truth.npy', room_walls())
    (tmp_path / 'truth.yaml').write_text('image: t.pgm\nresolution: 0.1\norigin: [0, 0, 0]\n')
    (tmp_path / 'empty.npy').write_bytes(b'')
    (tmp_path / 'empty.yaml').write_text('image: e.pgm\nresolution: 0.1\norigin: [0, 0, 0]\n')
    good = tmp_path / 'snap.npz'
    np.savez_compressed(good, p_occ=np.full((6, 8), 0.2), resolution=0.1, origin_x=0.0,
                        origin_y=0.0)
    (tmp_path / 'cut.npz').write_bytes(good.read_bytes()[:40])
    np.savez(tmp_path / 'res.npz', p_occ=np.full((6, 8), 0.2), resolution=np.array([0.1, 0.2]),
             origin_x=0.0, origin_y=0.0)
    np.savez(tmp_path / 'nores.npz', p_occ=np.full((6, 8), 0.2), origin_x=0.0, origin_y=0.0)
    (tmp_path / 'a.pgm').write_bytes(b'P5\n8 6\n255\n' + bytes(48))
    truth = str(tmp_path / 'truth.npy')
    cases = [
        (['evaluate', 'map', str(tmp_path / 'empty.npy'), '--truth', truth], 'cannot be read'),
        (['evaluate', 'map', str(tmp_path / 'cut.npz'), '--truth', truth], 'is it complete?'),
        (['evaluate', 'map', str(tmp_path / 'res.npz'), '--truth', truth],
         "field 'resolution' must be one number, got shape (2,)"),
        (['evaluate', 'map', str(tmp_path / 'nores.npz'), '--truth', truth],
         "snapshot '" + str(tmp_path / 'nores.npz') + "': missing field 'resolution'"),
        (['evaluate', 'map', str(good), '--truth', str(tmp_path / 'a.pgm')],
         "truth '" + str(tmp_path / 'a.pgm') + "' must be a nav2 map YAML"),
    ]
    tum = tmp_path / 'est.tum'
    tum.write_bytes('1 0 0 0 0 0 0 1\n'.encode('utf-16'))
    cases.append((['evaluate', 'trajectory', str(tum), '--reference', str(tum)],
                  'is not UTF-8 text'))
    cases.append((['evaluate', 'trajectory', str(tmp_path), '--reference', str(tum)],
                  'is a directory, not a file'))
    for argv, want in cases:
        assert cli_main(argv) == 2, argv
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and want in err[0], (argv, err)
    assert not zipfile.is_zipfile(tmp_path / 'cut.npz')


def test_a_tum_file_with_a_byte_order_mark_is_read(tmp_path) -> None:
    from prior_slam.io.trajectory import read_tum

    path = tmp_path / 'bom.tum'
    path.write_bytes(b'\xef\xbb\xbf' + b'1 0.5 0 0 0 0 0 1\n2 1.0 0 0 0 0 0 1\n')
    np.testing.assert_allclose(read_tum(path)[:, :2], [[1.0, 0.5], [2.0, 1.0]])


def test_a_gap_in_the_reference_is_left_out_not_bridged_by_a_straight_line(tmp_path,
                                                                           capsys) -> None:
    # the robot drives a triangle; the 10 Hz motion-capture reference drops out for 20 s
    # over a corner. The estimate is the true path, so its error is 0 wherever there is truth.
    t = np.arange(0.0, 80.0, 0.1)
    side = np.minimum(t % 20.0, 20.0 - (t % 20.0))
    x, y = np.where(t < 40, t / 10, 8 - t / 10), np.where(t < 40, side / 10, -side / 10)
    true = np.column_stack([t, x, y, np.zeros_like(t)])
    ref = true[(t <= 15.0) | (t >= 35.0)]
    est = true[::2]                        # 5 Hz: the sparser one, compared at its stamps
    drop = (est[:, 0] > 15.0) & (est[:, 0] < 35.0)
    write_tum(tmp_path / 'est.tum', est)
    write_tum(tmp_path / 'ref.tum', ref)
    assert cli_main(['evaluate', 'trajectory', str(tmp_path / 'est.tum'), '--reference',
                     str(tmp_path / 'ref.tum'), '--json', '--no-align']) == 0
    out = capsys.readouterr()
    r = json.loads(out.out)
    assert r['ate']['rmse'] < 1e-9 and r['ate']['gap_skipped'] == int(drop.sum())
    assert f'{int(drop.sum())} estimate pose(s) fall in gaps of the reference longer than 1 s' \
        in out.err
    # with no limit the straight line across the dropout is charged as error
    assert cli_main(['evaluate', 'trajectory', str(tmp_path / 'est.tum'), '--reference',
                     str(tmp_path / 'ref.tum'), '--json', '--no-align', '--max-gap', '0']) == 0
    assert json.loads(capsys.readouterr().out)['ate']['rmse'] > 0.1


def test_relations_across_a_gap_in_the_estimate_are_left_out() -> None:
    from prior_slam.core.trajectory_metrics import relations_error

    t = np.arange(0.0, 30.0, 0.5)
    traj = np.column_stack([t, 0.1 * t, np.zeros_like(t), np.zeros_like(t)])
    rel = np.array([[1.0, 2.0, 0.1, 0.0, 0.0], [10.0, 20.0, 1.0, 0.0, 0.0],
                    [21.0, 22.0, 0.1, 0.0, 0.0]])
    holed = traj[(t < 9.0) | (t >= 21.0)]
    e = relations_error(holed, rel, tolerance=0.05)
    assert (e.used, e.gap_skipped) == (2, 1)
    assert relations_error(traj, rel).used == 3
    with pytest.raises(TrajectoryError, match='are they on the same clock'):
        relations_error(traj, rel + np.array([1e9, 1e9, 0, 0, 0]))


def test_3d_relations_are_compared_in_the_plane_and_said_to_be(tmp_path, capsys) -> None:
    t = np.arange(0.0, 10.0, 0.5)
    write_tum(tmp_path / 'est.tum', np.column_stack([t, 0.1 * t, 0 * t, 0 * t]))
    (tmp_path / 'flat.rel').write_text('1 2 0.1 0 0 0 0 0\n3 4 0.1 0 0 0 0 0\n')
    (tmp_path / 'tilt.rel').write_text('1 2 0.1 0 0.2 0 0.1 0\n3 4 0.1 0 0 0 0 0\n')
    for name, warned in (('flat', False), ('tilt', True)):
        assert cli_main(['evaluate', 'trajectory', str(tmp_path / 'est.tum'), '--relations',
                         str(tmp_path / f'{name}.rel'), '--json']) == 0
        out = capsys.readouterr()
        r = json.loads(out.out)
        assert r['relations']['trans_mean'] == pytest.approx(0.0, abs=1e-9)
        assert ('has 3-D relations (|z| up to 0.2 m, roll / pitch up to 5.7 deg)' in out.err) \
            == warned, out.err
        assert bool(r['warnings']) == warned


def test_relations_with_yaw_in_degrees_are_refused_naming_the_line(tmp_path, capsys) -> None:
    # A relation's yaw is a relative turn in radians: 90 read as radians is scored as an
    # error of tens of degrees, with exit 0. More than a full turn can only be degrees.
    t = np.arange(0.0, 10.0, 0.5)
    yaw = 0.3 * t
    write_tum(tmp_path / 'est.tum', np.column_stack([t, 0 * t, 0 * t, yaw]))
    (tmp_path / 'rad.rel').write_text('1 2 0 0 0 0 0 0.3\n3 5 0 0 0 0 0 0.6\n')
    (tmp_path / 'deg.rel').write_text('# t1 t2 x y z roll pitch yaw\n'
                                      '1 2 0 0 0 0 0 17.19\n3 5 0 0 0 0 0 34.38\n')
    assert cli_main(['evaluate', 'trajectory', str(tmp_path / 'est.tum'), '--relations',
                     str(tmp_path / 'rad.rel'), '--json']) == 0
    assert json.loads(capsys.readouterr().out)['relations']['rot_mean_deg'] == pytest.approx(
        0.0, abs=1e-6)
    assert cli_main(['evaluate', 'trajectory', str(tmp_path / 'est.tum'), '--relations',
                     str(tmp_path / 'deg.rel'), '--json']) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and 'line 2: yaw 17.19' in err[0] and 'degrees' in err[0], err


def test_trajectories_on_different_clocks_are_refused_with_both_spans(tmp_path,
                                                                      capsys) -> None:
    # an estimate stamped in seconds against a reference in nanoseconds
    t = np.arange(0.0, 10.0, 0.5) + 1.7e9
    traj = np.column_stack([t, 0.1 * t - 1.7e8, 0 * t, 0 * t])
    write_tum(tmp_path / 'est.tum', traj)
    write_tum(tmp_path / 'ref.tum', traj * np.array([1e9, 1, 1, 1]))
    assert cli_main(['evaluate', 'trajectory', str(tmp_path / 'est.tum'), '--reference',
                     str(tmp_path / 'ref.tum')]) == 2
    err = capsys.readouterr().err
    assert 'share no time span (estimate 1700000000.000 .. 1700000009.500 s, reference' in err
    assert 'same clock' in err
