"""Experiment 1: informative vs uninformative prior (thesis Figs 5.14, 5.18, 5.21).

Known-pose mapping (OccupancyGridMap at the true poses, as the thesis did) of every simulated
run from the informative prior (p_wall 0.2, p_space 0.9) and from 0.5 everywhere; final and
time-averaged F2 for 3 vs 1 readings per pose and a fine vs a coarse grid, with the gain in
points and relative to the uninformative prior.

The simulated building is built from its drawing, so the informative prior placed exactly IS
the truth (F2 1.0 before the first scan): its gain only measures how little the scans spoil it.
The thesis's prior came from a drawing of a real building, placed by hand. So each run is also
mapped from the ``misregistered`` prior (common.misregistered: the drawing 0.1 m and 1.5 deg
off), and from the ``registered`` prior: the misregistered one registered to the run's first
scans at their odometry poses (common.registered, core/registration.py; the fit on the same
drawing at a quarter of the cell size, as `prior-slam register --fit-prior`), what a user gets who
places the drawing by eye and lets the robot's first scans correct it: the honest comparison.
F2 is scored on the cells the tour explored (common.observed_box), which is the whole
building on a full tour. Each job also counts how many scans observe each
true wall cell (the thesis's 1 reading per pose: each cell seen once or twice).
"""
from __future__ import annotations

import time
from pathlib import Path
from typing import Any

import numpy as np

from prior_slam.experiments import common
from prior_slam.experiments.runner import Job, print_progress, run_jobs

VERSION = '3'
CODE = {'map_job': common.REGISTRATION_CODE + ('experiments/informative.py',)}
NAME = 'informative'
READINGS = [3, 1]
RESOLUTIONS = [0.05, 0.1]


def map_job(config: dict[str, Any], workdir: Path) -> dict[str, Any]:
    from prior_slam.experiments.data import read_run

    run = read_run(config['bag'])
    out: dict[str, Any] = {}
    exact = common.prior_grid(config['plan'], config['resolution'], mode='informative')
    box = common.observed_box(run, exact.spec)
    registered, registration = common.registered(
        exact, run, int(config['seed']), box,
        common.fit_prior(config['plan'], config['resolution']))
    priors = {'informative': exact,
              'misregistered': common.misregistered(exact, int(config['seed'])),
              'registered': registered,
              'uninformative': common.prior_grid(config['plan'], config['resolution'],
                                                 mode='uninformative')}
    truth = common.truth_on(exact.spec, config['truth'])
    for mode, prior in priors.items():
        series = common.known_pose_f2(run, prior, truth, config['sensor_model'], box)
        out[mode] = {'series': series, 'final': series[-1],
                     'mean': float(np.mean(series[1:])) if len(series) > 1 else series[0]}
    out['scans'] = len(run.scans)
    out['registration'] = registration
    out['box'] = list(box)
    out['wall_observations'] = wall_observations(run, exact.spec, truth, box)
    return out


def wall_observations(run: Any, spec: Any, truth: np.ndarray, box: tuple[int, int, int, int]
                      ) -> dict[str, Any]:
    """How many scans observe each true wall cell in ``box``: a histogram and the median."""
    from prior_slam.core.ism import scan_cells, usable_beams

    count = np.zeros(spec.shape, dtype=np.int64)
    for scan, pose in zip(run.scans, run.sensor_poses(), strict=True):
        a, ln, hit = usable_beams(scan, scan.range_max)
        rows, cols, _d = scan_cells(spec, pose, a, ln, hit, scan.range_max, 'accurate')
        ok = spec.contains(rows, cols)
        count[rows[ok], cols[ok]] += 1
    b0, b1, a0, a1 = box
    walls = count[b0:b1, a0:a1][truth[b0:b1, a0:a1]]
    seen = walls[walls > 0]
    bins = {'0': int(np.count_nonzero(walls == 0)), '1': int(np.count_nonzero(walls == 1)),
            '2': int(np.count_nonzero(walls == 2)),
            '3-5': int(np.count_nonzero((walls >= 3) & (walls <= 5))),
            '>5': int(np.count_nonzero(walls > 5))}
    return {'cells': int(walls.size), 'histogram': bins,
            'median_seen': float(np.median(seen)) if seen.size else 0.0}


def run(opts: common.Options) -> dict[str, Any]:
    t0 = time.perf_counter()
    plans = common.buildings(opts)
    sims, sim_report = common.simulate_all(opts, plans, READINGS, opts.seeds)
    jobs = []
    for (building, readings, seed), sim in sims.items():
        for res in RESOLUTIONS:
            jobs.append(Job(f'{__name__}:map_job',
                            {'bag': sim['bag'], 'truth': sim['truth'],
                             'plan': str(plans[building]), 'resolution': res,
                             'sensor_model': 'accurate', 'building': building,
                             'readings': readings, 'seed': seed},
                            f'{NAME} {building} {readings}pp {res} m seed {seed}'))
    report = run_jobs(jobs, opts.cache, opts.work, opts.jobs, opts.rerun,
                      progress=print_progress)
    rows = []
    for r in report.results:
        if not r.ok:
            continue
        c = r.job.config
        inf, uni = r.result['informative'], r.result['uninformative']
        mis, reg = r.result['misregistered'], r.result['registered']
        rows.append({'building': c['building'], 'readings': c['readings'],
                     'resolution': c['resolution'], 'seed': c['seed'],
                     'scans': r.result['scans'],
                     'final_informative': inf['final'], 'final_uninformative': uni['final'],
                     'mean_informative': inf['mean'], 'mean_uninformative': uni['mean'],
                     'gain_final': common.gain(inf['final'], uni['final']),
                     'gain_mean': common.gain(inf['mean'], uni['mean']),
                     'final_misregistered': mis['final'], 'mean_misregistered': mis['mean'],
                     'gain_final_misregistered': common.gain(mis['final'], uni['final']),
                     'gain_mean_misregistered': common.gain(mis['mean'], uni['mean']),
                     'final_registered': reg['final'], 'mean_registered': reg['mean'],
                     'gain_final_registered': common.gain(reg['final'], uni['final']),
                     'gain_mean_registered': common.gain(reg['mean'], uni['mean']),
                     'registration': r.result['registration'],
                     'wall_observations': r.result['wall_observations'],
                     'series_registered': reg['series'],
                     'series_misregistered': mis['series'],
                     'series_informative': inf['series'],
                     'series_uninformative': uni['series']})
    doc = {'experiment': NAME, 'seeds': opts.seeds, 'rows': rows,
           'failed': [f.summary() for f in sim_report.failed + report.failed],
           'wall_s': time.perf_counter() - t0}
    common.save_results(opts, NAME, doc)
    return doc
