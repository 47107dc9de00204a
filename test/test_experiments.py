"""The experiment runner (pool, failures, cache), the Pareto filter and the prior sweep."""
from __future__ import annotations

import math
import os
from pathlib import Path

import numpy as np
import pytest

from prior_slam.core.grid import GridSpec, cast_rays
from prior_slam.core.ism import OccupancyGridMap
from prior_slam.core.metrics import f2_score
from prior_slam.core.scan import Scan
from prior_slam.experiments.runner import Job, run_jobs
from prior_slam.experiments.sweep import (classes_from_prior, l0_of, pareto_front, precompute,
                                          sweep)

# ------------------------------------------------------------------ job functions (workers)


def job_square(config: dict, workdir: Path) -> dict:
    marker = Path(config['log'])
    with open(marker, 'a', encoding='utf-8') as handle:
        handle.write(f"{config['x']}\n")
    return {'square': config['x'] ** 2}


def job_raise(config: dict, workdir: Path) -> dict:
    msg = f"bad value x={config['x']}"
    raise ValueError(msg)


def job_crash(config: dict, workdir: Path) -> dict:
    os._exit(7)


def job_output(config: dict, workdir: Path) -> dict:
    out = workdir / 'result.txt'
    out.write_text('done')
    with open(config['log'], 'a', encoding='utf-8') as handle:
        handle.write('ran\n')
    return {'outputs': [str(out)]}


def runs_logged(log: Path) -> list[str]:
    return log.read_text().split() if log.exists() else []


# ------------------------------------------------------------------------------------ runner

def test_runner_reports_failing_runs_and_finishes_the_rest(tmp_path) -> None:
    log = tmp_path / 'log'
    jobs = [Job('test_experiments:job_square', {'x': x, 'log': str(log)}, f'sq{x}')
            for x in range(4)]
    jobs.insert(1, Job('test_experiments:job_raise', {'x': 5}, 'raises'))
    jobs.insert(3, Job('test_experiments:job_crash', {'x': 6}, 'crashes'))
    report = run_jobs(jobs, tmp_path / 'cache', n_jobs=2)
    by = report.by_label()
    assert [r.job.label for r in report.results] == [j.label for j in jobs]
    assert {r.job.label for r in report.failed} == {'raises', 'crashes'}
    assert 'ValueError: bad value x=5' in by['raises'].error
    assert 'exit code 7' in by['crashes'].error
    assert [by[f'sq{x}'].result['square'] for x in range(4)] == [0, 1, 4, 9]
    assert sorted(runs_logged(log)) == ['0', '1', '2', '3']


def test_runner_cache_skips_unchanged_configurations(tmp_path) -> None:
    log = tmp_path / 'log'
    jobs = [Job('test_experiments:job_square', {'x': x, 'log': str(log)}, f'sq{x}')
            for x in range(3)]
    first = run_jobs(jobs, tmp_path / 'cache', n_jobs=2)
    assert len(first.computed) == 3
    again = run_jobs(jobs, tmp_path / 'cache', n_jobs=2)
    assert len(again.computed) == 0 and all(r.cached for r in again.results)
    assert [r.result['square'] for r in again.results] == [0, 1, 4]
    changed = jobs[:2] + [Job('test_experiments:job_square', {'x': 7, 'log': str(log)}, 'sq7')]
    third = run_jobs(changed, tmp_path / 'cache', n_jobs=2)
    assert [r.job.label for r in third.computed] == ['sq7']
    assert sorted(runs_logged(log)) == ['0', '1', '2', '7']
    forced = run_jobs(jobs[:1], tmp_path / 'cache', rerun=True)
    assert len(forced.computed) == 1


def test_runner_does_not_cache_failures_and_reruns_when_outputs_vanish(tmp_path) -> None:
    log = tmp_path / 'log'
    bad = [Job('test_experiments:job_raise', {'x': 1}, 'raises')]
    assert len(run_jobs(bad, tmp_path / 'cache').failed) == 1
    assert len(run_jobs(bad, tmp_path / 'cache').failed) == 1
    job = [Job('test_experiments:job_output', {'log': str(log)}, 'out')]
    r = run_jobs(job, tmp_path / 'cache', work_root=tmp_path / 'work')
    out = Path(r.results[0].result['outputs'][0])
    assert out.is_file() and run_jobs(job, tmp_path / 'cache').results[0].cached
    out.unlink()
    assert not run_jobs(job, tmp_path / 'cache', work_root=tmp_path / 'work').results[0].cached
    assert runs_logged(log) == ['ran', 'ran']


# ------------------------------------------------------------------------------------ Pareto

def test_pareto_filter_keeps_exactly_the_non_dominated_points() -> None:
    pts = np.array([[0.9, 0.1],    # best first objective
                    [0.1, 0.9],    # best second objective
                    [0.5, 0.5],    # a trade-off nobody beats on both
                    [0.4, 0.4],    # dominated by [0.5, 0.5]
                    [0.5, 0.5],    # a duplicate of a front point: kept
                    [0.9, 0.05],   # dominated by [0.9, 0.1] (equal, then worse)
                    [0.2, 0.2]])
    assert pareto_front(pts).tolist() == [True, True, True, False, True, False, False]


# ------------------------------------------------------------------------------------- sweep

def arena() -> tuple[GridSpec, np.ndarray]:
    spec = GridSpec(resolution=0.1, width=40, height=30)
    walls = np.zeros(spec.shape, dtype=bool)
    walls[0, :] = walls[-1, :] = walls[:, 0] = walls[:, -1] = True
    walls[:18, 20] = True              # a partition with a doorway above it
    walls[15, 20:32] = True
    return spec, walls


def scans_in(spec: GridSpec, walls: np.ndarray, poses: list[tuple[float, float, float]],
             n_beams: int = 90, fov: float = math.radians(58.0), max_range: float = 3.0
             ) -> list[tuple[Scan, tuple[float, float, float]]]:
    out = []
    angles = np.linspace(-fov / 2, fov / 2, n_beams)
    for k, (x, y, yaw) in enumerate(poses):
        r = cast_rays(walls, spec, x, y, angles + yaw, max_range)
        scan = Scan(ranges=r, angle_min=float(angles[0]),
                    angle_increment=float(angles[1] - angles[0]), range_min=0.4,
                    range_max=max_range, stamp_ns=k)
        out.append((scan, (x, y, yaw)))
    return out


def tour() -> list[tuple[float, float, float]]:
    poses = []
    for i, (x, y) in enumerate([(1.0, 1.0), (1.5, 2.2), (1.0, 1.5), (2.5, 2.5), (3.0, 1.0)]):
        for j in range(4):
            poses.append((x, y, i * 0.7 + j * math.pi / 2))
    return poses


def direct_f2(spec, walls, prior_cls, scans, p_wall, p_space, clamp, sensor_model
              ) -> list[float]:
    l0 = np.zeros(spec.shape)
    l0[prior_cls == 1] = l0_of(p_wall)
    l0[prior_cls == 2] = l0_of(p_space)
    m = OccupancyGridMap(spec, l0=l0, sensor_model=sensor_model, clamp=clamp)
    out = [f2_score(m.probability(), walls).f2]
    for scan, pose in scans:
        m.integrate(scan, pose)
        # the map may grow; score the original extent (an exact integer shift)
        r0 = int(round((spec.origin_y - m.spec.origin_y) / spec.resolution))
        c0 = int(round((spec.origin_x - m.spec.origin_x) / spec.resolution))
        p = m.probability()[r0:r0 + spec.height, c0:c0 + spec.width]
        out.append(f2_score(p, walls).f2)
    return out


@pytest.mark.parametrize('sensor_model', ['accurate', 'weak', 'thesis_exact_weak'])
def test_precomputed_sweep_equals_direct_mapping_for_every_checked_pair(sensor_model) -> None:
    spec, walls = arena()
    plan_walls = walls.copy()
    plan_walls[15, 20:32] = False       # the prior misses a wall
    plan_walls[25, 5:15] = True         # and has one the building lacks
    cls = np.where(plan_walls, 1, 2).astype(np.int8)
    cls[:, 35:] = 0                     # a strip outside the drawing: prior 0.5
    scans = scans_in(spec, walls, tour())
    contrib = precompute(spec, scans, sensor_model)
    values = np.round(np.arange(0.0, 1.0001, 0.25), 2)
    clamp = 3.0                         # low, so the clamp is hit and order matters
    res = sweep(contrib, cls, walls, values, values, clamp=clamp)
    assert res.f2.shape == (len(scans) + 1, len(values), len(values))
    for i, j in [(1, 4), (0, 3), (2, 2), (4, 0)]:
        expected = direct_f2(spec, walls, cls, scans, values[i], values[j], clamp, sensor_model)
        assert res.f2[:, i, j] == pytest.approx(expected, abs=1e-12)
    assert res.mean[1, 4] == pytest.approx(np.mean(res.f2[1:, 1, 4]))


def test_sweep_prefers_an_informative_prior_over_an_uninformative_one() -> None:
    spec, walls = arena()
    cls = classes_from_prior(np.where(walls, 0.8, 0.1))
    contrib = precompute(spec, scans_in(spec, walls, tour()[:6]), 'accurate')
    values = np.array([0.2, 0.5, 0.9])
    res = sweep(contrib, cls, walls, values, values)
    assert res.final[0, 2] > res.final[1, 1] + 0.2


# ------------------------------------------------------------ cache key, priors, protocol

def test_cache_key_changes_when_the_source_a_job_runs_changes(tmp_path, monkeypatch) -> None:
    import sys

    from prior_slam.experiments.runner import code_fingerprint, config_key

    module = sys.modules[__name__]
    (tmp_path / 'core').mkdir()
    src = tmp_path / 'core' / 'model.py'
    src.write_text('A = 1\n')
    monkeypatch.setattr(module, 'CODE', {'job_square': ('core/*.py',)}, raising=False)
    monkeypatch.setattr(module, 'CODE_ROOT', tmp_path, raising=False)
    func = f'{__name__}:job_square'
    before, fp = config_key(func, {'x': 1}), code_fingerprint(func)
    assert fp and config_key(func, {'x': 1}) == before
    src.write_text('A = 2\n')
    assert code_fingerprint(func) != fp and config_key(func, {'x': 1}) != before
    assert code_fingerprint(f'{__name__}:job_raise') == ''


def test_cache_key_changes_when_the_drawing_a_job_reads_changes(tmp_path) -> None:
    from prior_slam.experiments.runner import config_key

    (tmp_path / 'floor.png').write_bytes(b'first drawing')
    (tmp_path / 'floor.yaml').write_text('image: floor.png\nresolution: 0.02\n'
                                         'origin: [0, 0, 0]\n')
    config = {'plan': str(tmp_path / 'floor.yaml'), 'seed': 0}
    before = config_key('prior_slam.experiments.common:simulate', config)
    (tmp_path / 'floor.png').write_bytes(b'edited drawing')
    assert config_key('prior_slam.experiments.common:simulate', config) != before


def test_experiments_take_a_users_own_floor_plan_as_a_building(tmp_path) -> None:
    from prior_slam.errors import ConfigError
    from prior_slam.experiments import common

    mine = tmp_path / 'levels' / 'floor3.yaml'
    mine.parent.mkdir()
    mine.write_text('image: floor3.png\nresolution: 0.02\norigin: [0, 0, 0]\n')
    opts = common.Options(out=tmp_path / 'out', buildings=['arena', str(mine)])
    got = common.buildings(opts)
    assert list(got) == ['arena', 'floor3'] and got['floor3'] == mine.resolve()
    for bad, why in ((str(tmp_path / 'none.yaml'), 'does not exist'),
                     ('atlantis', 'or give a floor-plan YAML')):
        with pytest.raises(ConfigError, match=why):
            common.buildings(common.Options(out=tmp_path / 'out', buildings=[bad]))


def prior_of(spec: GridSpec, walls: np.ndarray):
    from prior_slam.core.prior import PriorGrid

    return PriorGrid(p_occ=np.where(walls, 0.8, 0.1), spec=spec, walls=walls.copy(),
                     inside=np.ones(spec.shape, bool), unknown=np.zeros(spec.shape, bool))


def test_misregistered_prior_moves_the_walls_on_the_same_cells() -> None:
    from prior_slam.experiments.common import misregistered

    _spec, inner = arena()
    walls = np.pad(inner, 5)                     # a margin round the building, as plan grids have
    spec = GridSpec(resolution=0.1, width=walls.shape[1], height=walls.shape[0])
    prior = prior_of(spec, walls)
    same = misregistered(prior, seed=0, shift=0.0, yaw_deg=0.0)
    assert np.array_equal(same.walls, walls) and np.array_equal(same.p_occ, prior.p_occ)
    moved = misregistered(prior, seed=0, shift=0.2, yaw_deg=1.5)
    assert moved.spec == spec and moved.p_occ.shape == spec.shape
    f2 = f2_score(moved.p_occ, walls).f2
    assert 0.0 < f2 < 0.9
    assert abs(int(moved.walls.sum()) - int(walls.sum())) < 0.2 * walls.sum()
    assert np.array_equal(moved.walls, misregistered(prior, seed=0, shift=0.2).walls)
    assert not np.array_equal(moved.walls, misregistered(prior, seed=1, shift=0.2).walls)


def run_of(scans) -> object:
    from prior_slam.experiments.data import Run

    poses = np.array([p for _s, p in scans], dtype=np.float64)
    return Run(scans=[s for s, _p in scans], odom=poses, truth=poses,
               stamps=np.arange(len(scans), dtype=np.int64))


def test_observed_box_covers_what_the_scans_see_and_not_the_rest() -> None:
    from prior_slam.experiments.common import observed_box

    spec = GridSpec(resolution=0.1, width=200, height=100)
    walls = np.zeros(spec.shape, dtype=bool)
    walls[[0, -1], :] = walls[:, [0, -1]] = True
    walls[:, 40] = True                          # the robot stays left of this wall
    run = run_of(scans_in(spec, walls, [(1.0, 5.0, 0.0), (2.0, 5.0, math.pi / 2)],
                          max_range=4.0))
    r0, r1, c0, c1 = observed_box(run, spec, margin=0.5)
    assert c1 <= 40 + 5 + 1 and c0 == 0          # up to the wall it hits, plus the margin
    assert r1 - r0 < spec.height and r1 > 70     # up to the range, not the whole floor
    whole = observed_box(run, spec, margin=100.0)
    assert whole == (0, spec.height, 0, spec.width)


def test_wall_observation_counts_match_the_scans_that_hit_each_cell() -> None:
    from prior_slam.experiments.informative import wall_observations

    spec, walls = arena()
    scans = scans_in(spec, walls, [(1.0, 1.5, 0.0)] * 3 + [(1.0, 1.5, math.pi)])
    obs = wall_observations(run_of(scans), spec, walls, (0, spec.height, 0, spec.width))
    h = obs['histogram']
    assert obs['cells'] == int(walls.sum()) == sum(h.values())
    assert h['3-5'] > 0 and h['1'] > 0 and h['0'] > h['1']   # 3 looks east, 1 west, rest unseen
    assert obs['median_seen'] in (1.0, 2.0, 3.0)


def test_shortlist_among_admissible_pairs_keeps_walls_below_and_space_above_half() -> None:
    from prior_slam.experiments.optimise import GRID, admissible_pairs, shortlist

    pw, ps = np.meshgrid(GRID, GRID, indexing='ij')
    final = np.stack([1.0 - np.abs(pw - 0.7) - np.abs(ps - 0.3)])   # best outside the quadrant
    mean = final * 0.5
    full = shortlist(final, mean)
    adm = shortlist(final, mean, admissible_pairs())
    assert full['best'] == [0.7, 0.3]
    assert adm['best'] == [0.45, 0.55]
    assert all(a < 0.5 < b for a, b, _s in adm['front'])


def test_by_seed_finds_each_seeds_optimum_and_the_paired_gap_to_the_paper() -> None:
    from prior_slam.experiments.optimise import GRID, by_seed

    pw, ps = np.meshgrid(GRID, GRID, indexing='ij')

    def bowl(w: float, s: float) -> list:
        return (1.0 - np.abs(pw - w) - np.abs(ps - s)).tolist()

    # two scenarios, three seeds; seed 2's optimum sits elsewhere
    centres = {0: (0.1, 0.75), 1: (0.1, 0.75), 2: (0.2, 0.8)}
    scen = {('a', 1, 'registered'): [], ('b', 1, 'registered'): []}
    for k in scen:
        for seed, (w, s) in centres.items():
            scen[k].append({'final': bowl(w, s), 'mean': bowl(w, s), 'seed': seed})
    out = by_seed(scen, sorted(scen), [0.1, 0.75], (0.2, 1.0))
    assert out['seeds'] == [0, 1, 2]
    assert out['best'] == [[0.1, 0.75], [0.1, 0.75], [0.2, 0.8]]
    # paper (0.2, 1.0) against (0.1, 0.75): -0.35 for seeds 0 and 1; seed 2: -0.2 - (-0.15)
    assert np.allclose(out['paper_minus_best'], [-0.35, -0.35, -0.05])
    assert np.isclose(out['mean_difference'], -0.25)
    assert np.isclose(out['se_difference'], np.std([-0.35, -0.35, -0.05], ddof=1) / np.sqrt(3))


def test_selection_rules_pick_the_pair_each_rule_means() -> None:
    from prior_slam.experiments.optimise import GRID, selection_rules

    pw, ps = np.meshgrid(GRID, GRID, indexing='ij')

    def bowl(w: float, s: float, depth: float = 1.0) -> np.ndarray:
        return depth * (1.0 - np.abs(pw - w) - np.abs(ps - s))

    # scenario 0 (1 reading): final F2 peaks steeply at 0.1 / 0.75, time-averaged at 0.2 / 0.6;
    # scenario 1 (3 readings): both peak, shallowly, at 0.3 / 0.95
    final = np.stack([bowl(0.1, 0.75, 2.0), bowl(0.3, 0.95, 0.5)])
    mean = np.stack([bowl(0.2, 0.6), bowl(0.3, 0.95, 0.5)])
    out = selection_rules(final, mean, (0.2, 1.0), [1, 3])
    assert out['readings_3']['best'] == [0.3, 0.95]
    assert out['time_averaged']['best'] == [0.2, 0.6]
    assert out['final']['best'] == [0.1, 0.75]          # the steep bowl wins the sum
    assert np.isclose(out['final']['distance_to_paper'], np.hypot(0.1, 0.25))
    # the worst objective is highest where no bowl is far down: never at an outer corner
    w = out['worst_case']['best']
    assert 0.1 <= w[0] <= 0.3 and 0.6 <= w[1] <= 0.95
    assert out['readings_1']['best'] == [0.1, 0.75]
    for rule in out.values():
        assert rule['best'][0] < 0.5 < rule['best'][1]    # admissible pairs only
    # a scenario no pair changes is everyone's worst: the second worst decides (leximin)
    lex = selection_rules(np.stack([np.zeros((21, 21)), bowl(0.3, 0.6) + 5.0]),
                          np.stack([np.zeros((21, 21)), bowl(0.3, 0.6) + 5.0]), (0.2, 1.0),
                          [1, 3])
    assert lex['worst_case']['best'] == [0.3, 0.6] and lex['worst_case']['tied'] == 1
    # a flat objective ties everywhere: the centroid of the admissible quadrant
    flat = selection_rules(np.zeros((1, 21, 21)), np.zeros((1, 21, 21)), (0.2, 1.0), [1])
    assert flat['mean']['best'] == [0.225, 0.775] and flat['mean']['tied'] == 100


@pytest.mark.parametrize('sensor_model', ['accurate', 'weak'])
def test_overturn_counts_the_readings_the_map_update_needs(sensor_model) -> None:
    from prior_slam.core.grid import expit, logit
    from prior_slam.core.ism import SENSOR_MODELS, apply_update
    from prior_slam.core.prior import CLAMP_RANGE, PriorConfig
    from prior_slam.experiments.optimise import GRID, overturn

    p_free, p_hit = SENSOR_MODELS[sensor_model]
    hit, free = np.array([logit(1.0 - p_hit)]), np.array([logit(1.0 - p_free)])

    def readings(l0: float, delta: np.ndarray, done) -> int:
        l, n = np.array([l0]), 0
        while not done(expit(l)[0]):
            l = apply_update(l, np.array([l0]), delta, 'bayes', 10.0)
            n += 1
        return n

    for p_wall in GRID[GRID < 0.5]:
        for p_space in GRID[GRID > 0.5]:
            cfg = PriorConfig(p_wall=float(p_wall), p_space=float(p_space))
            want = overturn(float(p_wall), float(p_space), sensor_model, CLAMP_RANGE)
            assert readings(logit(cfg.p_occ_space), hit, lambda p: p > 0.5) == want['hits']
            assert readings(logit(cfg.p_occ_wall), free, lambda p: p <= 0.5) == want['frees']
            swept = overturn(float(p_wall), float(p_space), sensor_model)
            assert readings(float(l0_of(p_space)), hit, lambda p: p > 0.5) == swept['hits']
            assert readings(float(l0_of(p_wall)), free, lambda p: p <= 0.5) == swept['frees']
    # the paper's weak pair and a pair 0.2 from it act alike; the accurate pair differs
    assert overturn(0.4, 0.75, 'weak', CLAMP_RANGE) == overturn(0.2, 0.7, 'weak')
    assert overturn(0.2, 1.0, 'accurate', CLAMP_RANGE) == {'hits': 2, 'frees': 1}


def test_bundled_buildings_keep_their_tours_and_a_users_plan_gives_its_own(
        tmp_path, monkeypatch) -> None:
    from prior_slam.errors import ConfigError
    from prior_slam.experiments import common, runner

    partial = ['--walls', 'extracted', '--no-spin', '--stop-spacing', '1.5', '--stop-angle',
               '120']
    head = ['--tour', '--readings-per-pose', '3', '--quiet']
    assert common.sim_args(3, False, 'arena') == head
    assert common.sim_args(3, False, 'office') == head + [
        '--no-spin', '--stop-spacing', '1.5', '--stop-angle', '120']
    assert common.sim_args(3, False, 'wrs_arena') == head + [
        '--walls', 'extracted', '--stop-spacing', '1.0']
    assert common.sim_args(3, False, 'mlstruct_748') == head + partial + ['--duration', '90']
    assert common.sim_args(3, True, 'mlstruct_748') == head + partial
    assert common.sim_args(3, False, 'arena', ['--no-spin']) == head
    assert common.sim_args(3, False, 'house', ['--no-spin']) == head + ['--no-spin']
    (tmp_path / 'house.yaml').write_text('image: house.png\nresolution: 0.02\n'
                                         "tour: [--no-spin, --stop-spacing, 1.0]\n")
    (tmp_path / 'plain.yaml').write_text('image: house.png\nresolution: 0.02\n')
    (tmp_path / 'text.yaml').write_text("image: house.png\ntour: '--stop-angle 90'\n")
    assert common.plan_tour(tmp_path / 'house.yaml') == ['--no-spin', '--stop-spacing', '1.0']
    assert common.plan_tour(tmp_path / 'plain.yaml') is None
    assert common.plan_tour(tmp_path / 'text.yaml') == ['--stop-angle', '90']
    for bad, why in (('tour: {a: 1}', 'must be a list'), ('tour: [--seed, 3]', '--seed'),
                     ('tour: [--readings-per-pose=2]', '--readings-per-pose')):
        (tmp_path / 'bad.yaml').write_text(f'image: house.png\n{bad}\n')
        with pytest.raises(ConfigError, match=why):
            common.plan_tour(tmp_path / 'bad.yaml')
    seen = []
    monkeypatch.setattr(runner, 'run_jobs', lambda jobs, *a, **k: seen.extend(jobs)
                        or runner.RunReport())
    opts = common.Options(out=tmp_path / 'out')
    common.simulate_all(opts, {'house': tmp_path / 'house.yaml',
                               'plain': tmp_path / 'plain.yaml'}, [1], [0])
    assert seen[0].config['args'] == ['--tour', '--readings-per-pose', '1', '--quiet',
                                      '--no-spin', '--stop-spacing', '1.0']
    assert seen[1].config['args'][4:] == partial + ['--duration', '90']
    assert opts.tours == {'house': ['--no-spin', '--stop-spacing', '1.0'],
                          'plain': partial + ['--duration', '90']}


def test_results_record_the_invocation_that_made_them(tmp_path, monkeypatch) -> None:
    import json

    from prior_slam.cli.experiments import buildings_in
    from prior_slam.experiments import common

    monkeypatch.chdir(tmp_path)
    opts = common.Options(out=Path('exp'), seeds=[3], jobs=1, full=True,
                          buildings=['bldg/house.yaml'], tours={'house': ['--no-spin']})
    path = common.save_results(opts, 'informative', {'rows': [{'building': 'house'}]})
    doc = json.loads(path.read_text())
    assert doc['invocation'] == {'cwd': str(tmp_path), 'out': 'exp', 'seeds': [3], 'jobs': 1,
                                 'full': True, 'buildings': ['bldg/house.yaml'],
                                 'tours': {'house': ['--no-spin']}}
    assert buildings_in(path) == {'house'}
    assert buildings_in(tmp_path / 'none.json') == set()
    path.write_text(json.dumps({'models': {'accurate': {'scenarios': ['arena 3pp exact']}}}))
    assert buildings_in(path) == {'arena'}
