"""Experiment 4: choosing (p_wall, p_space) by multi-objective optimisation (METHOD section 8).

For each inverse sensor model (accurate 0.9/0.1, weak 0.8/0.2), every pair of a 0.05 grid over
the unit square is scored by known-pose mapping on every scenario (building x readings per
pose x the drawing placed exactly, misregistered (common.misregistered) or misregistered and
then registered to the run's first scans (common.registered, fitted at a quarter of the cell size);
averaged over seeds) by final and time-averaged F2, on the cells the tour explored; the
non-dominated pairs are the Pareto shortlist, and the reported optimum is the shortlisted pair
with the highest mean of all objectives (when several pairs tie for it, the centroid of the
tied region, reported with the region's extent). The 441 pairs cost little more than one run each: see experiments/sweep.py.

The same sweep also runs with the thesis's literal inverse sensor model (``thesis_exact`` and
``thesis_exact_weak``: the cells beyond each hit marked occupied too, METHOD section 4), reported
apart (``thesis_ism``): the sound model is the one prior_slam maps with, the literal one shows
how much of the paper's optimum comes from its sensor model.
"""
from __future__ import annotations

import time
from pathlib import Path
from typing import Any

import numpy as np

from prior_slam.core.grid import logit
from prior_slam.core.ism import SENSOR_MODELS as SENSOR_MODELS_ISM
from prior_slam.core.prior import CLAMP_RANGE
from prior_slam.experiments import common
from prior_slam.experiments.runner import Job, print_progress, run_jobs
from prior_slam.experiments.sweep import SWEEP_EPS, pareto_front, precompute, sweep

VERSION = '4'
CODE = {'sweep_job': common.REGISTRATION_CODE + ('experiments/sweep.py',
                                                 'experiments/optimise.py')}
PLACEMENTS = ('exact', 'misregistered', 'registered')
NAME = 'optimise'
SENSOR_MODELS = ('accurate', 'weak')
THESIS_MODELS = ('thesis_exact', 'thesis_exact_weak')   # the same strengths, beyond hits marked
PAPER_OPTIMUM = {'accurate': (0.2, 1.0), 'weak': (0.4, 0.75),
                 'thesis_exact': (0.2, 1.0), 'thesis_exact_weak': (0.4, 0.75)}
GRID = np.round(np.arange(0.0, 1.0 + 1e-9, 0.05), 2)


def sweep_job(config: dict[str, Any], workdir: Path) -> dict[str, Any]:
    from prior_slam.experiments.data import read_run

    run = read_run(config['bag'])
    exact = common.prior_grid(config['plan'], config['resolution'])
    truth = common.truth_on(exact.spec, config['truth'])
    b0, b1, a0, a1 = common.observed_box(run, exact.spec)
    scored = np.zeros(exact.spec.shape, dtype=bool)
    scored[b0:b1, a0:a1] = True
    out: dict[str, Any] = {'scans': len(run.scans), 'models': {}}
    registered, out['registration'] = common.registered(
        exact, run, int(config['seed']), (b0, b1, a0, a1),
        common.fit_prior(config['plan'], config['resolution']))
    placed = {'exact': exact, 'misregistered': common.misregistered(exact, int(config['seed'])),
              'registered': registered}
    # how many of the explored wall cells each placement keeps and adds against the exact one;
    # 'roundtrip': the misregistered grid moved back by the exact inverse (what nearest-cell
    # resampling alone costs, with no registration error)
    ex_walls = exact.walls & scored
    cells = {**placed, 'roundtrip': common.moved_back(placed['misregistered'], exact,
                                                      int(config['seed']))}
    out['wall_cells'] = {k: {'exact': int(ex_walls.sum()),
                             'missing': int((ex_walls & ~v.walls).sum()),
                             'extra': int((v.walls & scored & ~exact.walls).sum())}
                         for k, v in cells.items() if k != 'exact'}
    classes = {}
    for placement in PLACEMENTS:
        prior = placed[placement]
        cls = np.zeros(prior.spec.shape, dtype=np.int8)
        cls[prior.inside] = 2
        cls[prior.walls] = 1
        classes[placement] = cls
    for model in config['sensor_models']:
        t0 = time.perf_counter()
        contrib = precompute(exact.spec, zip(run.scans, run.sensor_poses(), strict=True), model)
        one: dict[str, Any] = {'precompute_s': time.perf_counter() - t0, 'sweep_s': 0.0}
        for placement in PLACEMENTS:
            t2 = time.perf_counter()
            res = sweep(contrib, classes[placement], truth, GRID, GRID, scored=scored)
            one['sweep_s'] += time.perf_counter() - t2
            one[placement] = {'final': res.final.tolist(), 'mean': res.mean.tolist()}
        one['sweep_s'] /= len(PLACEMENTS)
        out['models'][model] = one
    return out


def admissible_pairs() -> np.ndarray:
    """(21, 21) mask of the pairs the method means: p_wall < 0.5 < p_space (METHOD section 1:
    a wall cell is more likely occupied than not, free space more likely empty)."""
    return (GRID[:, None] < 0.5) & (GRID[None, :] > 0.5)


def shortlist(final: np.ndarray, mean: np.ndarray, allowed: np.ndarray | None = None
              ) -> dict[str, Any]:
    """Pareto shortlist over pairs of (scenarios, 21, 21) final and mean F2 arrays, among the
    ``allowed`` pairs (a (21, 21) mask; default all)."""
    n = final.shape[1] * final.shape[2]
    obj = np.concatenate([final.reshape(len(final), n), mean.reshape(len(mean), n)]).T
    if allowed is not None:
        obj = np.where(allowed.reshape(n, 1), obj, -1.0)
    front = pareto_front(obj)
    if allowed is not None:
        front &= allowed.ravel()
    score = obj.mean(axis=1)
    top = float(np.max(np.where(front, score, -np.inf)))
    tied = np.flatnonzero(front & (score >= top - 1e-9))
    ti, tj = np.divmod(tied, final.shape[2])
    region = {'p_wall': [float(GRID[ti].min()), float(GRID[ti].max())],
              'p_space': [float(GRID[tj].min()), float(GRID[tj].max())], 'pairs': len(tied)}
    members = [(float(GRID[k // final.shape[2]]), float(GRID[k % final.shape[2]]),
                float(score[k])) for k in np.flatnonzero(front)]
    members.sort(key=lambda m: -m[2])
    return {'best': [float(np.round(GRID[ti].mean(), 3)), float(np.round(GRID[tj].mean(), 3))],
            'best_score': top, 'tied_region': region,
            'front': members, 'score': score.reshape(final.shape[1:]).tolist()}


def run(opts: common.Options) -> dict[str, Any]:
    t0 = time.perf_counter()
    plans = common.buildings(opts)
    sims, sim_report = common.simulate_all(opts, plans, [3, 1], opts.seeds)
    jobs = [Job(f'{__name__}:sweep_job',
                {'bag': sim['bag'], 'truth': sim['truth'], 'plan': str(plans[b]),
                 'resolution': 0.05, 'sensor_models': list(SENSOR_MODELS + THESIS_MODELS),
                 'building': b, 'readings': n, 'seed': seed}, f'{NAME} {b} {n}pp seed {seed}')
            for (b, n, seed), sim in sims.items()]
    report = run_jobs(jobs, opts.cache, opts.work, opts.jobs, opts.rerun,
                      progress=print_progress)
    models = {model: m for model in SENSOR_MODELS + THESIS_MODELS
              if (m := summarise(report, model)) is not None}
    registrations = [{'building': r.job.config['building'], 'readings': r.job.config['readings'],
                      'seed': r.job.config['seed'], **r.result['registration'],
                      'wall_cells': r.result['wall_cells']}
                     for r in report.results if r.ok]
    doc = {'experiment': NAME, 'seeds': opts.seeds, 'grid': GRID.tolist(),
           'models': {k: v for k, v in models.items() if k in SENSOR_MODELS},
           'thesis_ism': {k: v for k, v in models.items() if k in THESIS_MODELS},
           'registrations': registrations, 'labels': [j.label for j in jobs],
           'failed': [f.summary() for f in sim_report.failed + report.failed],
           'wall_s': time.perf_counter() - t0}
    common.save_results(opts, NAME, doc)
    return doc


def summarise(report: Any, model: str) -> dict[str, Any] | None:
    """The shortlists of one inverse sensor model over every scenario of the sweep runs."""
    scen: dict[tuple[str, int, str], list[dict[str, Any]]] = {}
    for r in report.results:
        c = r.job.config
        one = r.result['models'].get(model) if r.ok else None
        if one is not None:
            for placement in PLACEMENTS:
                scen.setdefault((c['building'], c['readings'], placement), []).append(
                    {**one[placement], 'sweep_s': one['sweep_s'], 'seed': c['seed'],
                     'precompute_s': one['precompute_s']})
    if not scen:
        return None
    keys = sorted(scen)
    final = np.array([np.mean([np.array(x['final']) for x in scen[k]], axis=0)
                      for k in keys])
    mean = np.array([np.mean([np.array(x['mean']) for x in scen[k]], axis=0)
                     for k in keys])
    sl = shortlist(final, mean)
    pw, ps = PAPER_OPTIMUM[model]
    sl['paper'] = [pw, ps]
    sl['distance_to_paper'] = float(np.hypot(sl['best'][0] - pw, sl['best'][1] - ps))
    adm = shortlist(final, mean, admissible_pairs())
    adm['distance_to_paper'] = float(np.hypot(adm['best'][0] - pw, adm['best'][1] - ps))
    sl['admissible'] = {k: adm[k] for k in ('best', 'best_score', 'tied_region', 'front',
                                             'distance_to_paper')}
    sl['admissible']['seeds'] = by_seed(scen, keys, adm['best'], (pw, ps))
    # the same per placement (exact / misregistered / registered), to show what decides
    # p_wall
    sl['by_placement'] = {}
    for placement in PLACEMENTS:
        sel = [i for i, k in enumerate(keys) if k[2] == placement]
        if sel:
            one = shortlist(final[sel], mean[sel], admissible_pairs())
            sl['by_placement'][placement] = {k: one[k] for k in
                                             ('best', 'best_score', 'tied_region')}
            sl['by_placement'][placement]['seeds'] = by_seed(
                scen, [keys[i] for i in sel], one['best'], (pw, ps))
    reg = [i for i, k in enumerate(keys) if k[2] == 'registered']
    if reg:
        sl['selection_rules'] = selection_rules(final[reg], mean[reg], (pw, ps),
                                                [keys[i][1] for i in reg])
    sl['overturn'] = {'paper': overturn(pw, ps, model, CLAMP_RANGE),
                      'optimum': overturn(*adm['best'], model),
                      **{f'optimum_{k}': overturn(*v['best'], model)
                         for k, v in sl['by_placement'].items()}}
    sl['scenarios'] = [f'{b} {n}pp {p}' for b, n, p in keys]
    sl['final_by_scenario'] = final.tolist()
    sl['mean_by_scenario'] = mean.tolist()
    sl['mean_final'] = final.mean(axis=0).tolist()
    sl['sweep_s'] = float(np.mean([x['sweep_s'] for v in scen.values() for x in v]))
    sl['precompute_s'] = float(np.mean([x['precompute_s'] for v in scen.values()
                                        for x in v]))
    return sl


RULES = {
    'mean': 'highest mean of all objectives (the reported optimum)',
    'final': 'highest mean final F2',
    'time_averaged': 'highest mean time-averaged F2',
    'worst_case': 'highest worst objective, then second worst, ... (leximin)',
    'minimax_regret': 'smallest largest shortfall from each objective\'s best (minimax regret)',
    'readings_1': 'highest mean objective, 1 reading per pose only',
    'readings_3': 'highest mean objective, 3 readings per pose only',
}


def selection_rules(final: np.ndarray, mean: np.ndarray, paper: tuple[float, float],
                    readings: list[int]) -> dict[str, dict[str, Any]]:
    """The admissible pair each rule of RULES picks from (scenarios, 21, 21) final and mean F2
    arrays (``readings``: each scenario's readings per pose), with its distance to ``paper``:
    whether the optimum depends on how one pair is chosen from the Pareto set."""
    allowed = admissible_pairs()
    both = np.concatenate([final, mean])
    best_each = np.where(allowed, both, -np.inf).max(axis=(1, 2), keepdims=True)
    per = np.array(readings + readings)
    scores = {'mean': both.mean(axis=0), 'final': final.mean(axis=0),
              'time_averaged': mean.mean(axis=0), 'worst_case': both.min(axis=0),
              'minimax_regret': -(best_each - both).max(axis=0)}
    for n in (1, 3):
        if (per == n).any():
            scores[f'readings_{n}'] = both[per == n].mean(axis=0)
    out = {}
    for rule, score in scores.items():
        s = np.where(allowed, score, -np.inf)
        tied = s >= s.max() - 1e-9
        if rule == 'worst_case':
            tied = _leximin(both, tied)
        ti, tj = np.nonzero(tied)     # ties: the centroid, as shortlist()
        pw, ps = float(np.round(GRID[ti].mean(), 3)), float(np.round(GRID[tj].mean(), 3))
        out[rule] = {'best': [pw, ps], 'tied': len(ti),
                     'distance_to_paper': float(np.hypot(pw - paper[0], ps - paper[1]))}
    return out


def _leximin(objectives: np.ndarray, tied: np.ndarray) -> np.ndarray:
    """Among the ``tied`` pairs of a max-min choice, those best on the second-worst objective,
    then the third, ... (leximin): a flat worst objective (a scenario no pair changes) would
    otherwise tie half the square."""
    ranked = np.sort(objectives.reshape(len(objectives), -1), axis=0)     # worst first
    keep = tied.ravel().copy()
    for row in ranked:
        top = row[keep].max()
        keep &= row >= top - 1e-9
    return keep.reshape(tied.shape)


def overturn(p_wall: float, p_space: float, model: str,
             bounds: tuple[float, float] = (SWEEP_EPS, 1.0 - SWEEP_EPS)) -> dict[str, int]:
    """How many readings overturn a prior built with (p_wall, p_space) on a cell a scan sees
    wholly hit or wholly free (the ISM's full strength; mixed cells get less): ``hits`` make a
    prior space cell a wall (p_occ > 0.5), ``frees`` make a prior wall cell no wall. The
    probabilities are kept within ``bounds`` first: the sweep's by default (what it scored),
    core.prior's CLAMP_RANGE for a pair as the paper used it. Two pairs with the same counts
    classify every such cell alike after every scan; they differ only on mixed cells and at
    the log-odds clamp."""
    p_free, p_hit = SENSOR_MODELS_ISM[model]
    lo, hi = bounds
    l_wall = float(logit(1.0 - min(max(p_wall, lo), hi)))
    l_space = float(logit(1.0 - min(max(p_space, lo), hi)))
    up, down = float(logit(1.0 - p_hit)), float(logit(1.0 - p_free))
    tol = 1e-9
    return {'hits': int(np.ceil((tol - l_space) / up + 1e-12)) if l_space <= tol else 0,
            'frees': int(np.ceil((l_wall - tol) / -down - 1e-12)) if l_wall > tol else 0}


def by_seed(scen: dict[tuple[str, int, str], list[dict[str, Any]]],
            keys: list[tuple[str, int, str]], best: list[float], paper: tuple[float, float]
            ) -> dict[str, Any]:
    """Whether an optimum is seed noise: the admissible optimum of each seed's scenarios alone,
    and the paired difference of the mean objective between the optimum ``best`` and the
    ``paper``'s pair over the seeds every scenario has (mean and its standard error)."""
    seeds = sorted(set.intersection(*({x['seed'] for x in scen[k]} for k in keys)))
    at = {tuple(p): (int(np.argmin(np.abs(GRID - p[0]))), int(np.argmin(np.abs(GRID - p[1]))))
          for p in (tuple(best), paper)}
    out: dict[str, Any] = {'seeds': seeds, 'best': [], 'paper_minus_best': []}
    for seed in seeds:
        runs = [next(x for x in scen[k] if x['seed'] == seed) for k in keys]
        final = np.array([x['final'] for x in runs])
        mean = np.array([x['mean'] for x in runs])
        one = shortlist(final, mean, admissible_pairs())
        score = np.array(one['score'])
        out['best'].append(one['best'])
        out['paper_minus_best'].append(float(score[at[paper]] - score[at[tuple(best)]]))
    d = np.array(out['paper_minus_best'])
    out['mean_difference'] = float(d.mean()) if len(d) else None
    out['se_difference'] = float(d.std(ddof=1) / np.sqrt(len(d))) if len(d) > 1 else None
    return out
