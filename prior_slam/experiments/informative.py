"""Experiment 1: informative vs uninformative prior (thesis Figs 5.14, 5.18, 5.21).

Known-pose mapping (OccupancyGridMap at the true poses, as the thesis did) of every simulated
run, once from the informative prior (p_wall 0.2, p_space 0.9) and once from 0.5 everywhere;
final and time-averaged F2 for 3 vs 1 readings per pose and a fine vs a coarse grid, with the
gain in points and relative to the uninformative prior.
"""
from __future__ import annotations

import time
from pathlib import Path
from typing import Any

import numpy as np

from prior_slam.experiments import common
from prior_slam.experiments.runner import Job, print_progress, run_jobs

VERSION = '1'
NAME = 'informative'
READINGS = [3, 1]
RESOLUTIONS = [0.05, 0.1]


def map_job(config: dict[str, Any], workdir: Path) -> dict[str, Any]:
    from prior_slam.experiments.data import read_run

    run = read_run(config['bag'])
    out: dict[str, Any] = {}
    for mode in ('informative', 'uninformative'):
        prior = common.prior_grid(config['plan'], config['resolution'], mode=mode)
        truth = common.truth_on(prior.spec, config['truth'])
        series = common.known_pose_f2(run, prior, truth, config['sensor_model'])
        out[mode] = {'series': series, 'final': series[-1],
                     'mean': float(np.mean(series[1:])) if len(series) > 1 else series[0]}
    out['scans'] = len(run.scans)
    return out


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
        rows.append({'building': c['building'], 'readings': c['readings'],
                     'resolution': c['resolution'], 'seed': c['seed'],
                     'scans': r.result['scans'],
                     'final_informative': inf['final'], 'final_uninformative': uni['final'],
                     'mean_informative': inf['mean'], 'mean_uninformative': uni['mean'],
                     'gain_final': common.gain(inf['final'], uni['final']),
                     'gain_mean': common.gain(inf['mean'], uni['mean']),
                     'series_informative': inf['series'],
                     'series_uninformative': uni['series']})
    doc = {'experiment': NAME, 'seeds': opts.seeds, 'rows': rows,
           'failed': [f.summary() for f in sim_report.failed + report.failed],
           'wall_s': time.perf_counter() - t0}
    common.save_results(opts, NAME, doc)
    return doc
