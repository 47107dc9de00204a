"""Experiment 3: localisation with the extracted-walls prior, the as-is prior and no prior (Ch. 6).

The FastSLAM core runs over each simulated run's odometry and scans (motion proposal, as in the
thesis, and the scan-matched proposal) from the true start pose, so the estimate shares the
map frame with the ground truth; the pose error is the unaligned and the SE(2)-aligned ATE.
"""
from __future__ import annotations

import time
from pathlib import Path
from typing import Any

import numpy as np

from prior_slam.experiments import common
from prior_slam.experiments.runner import Job, print_progress, run_jobs

VERSION = '2'
CODE = {'slam_job': common.MAPPING_CODE + (
    'core/fastslam.py', 'core/measurement.py', 'core/motion.py', 'core/particle_maps.py',
    'core/resample.py', 'core/scanmatch.py', 'core/trajectory_metrics.py',
    'experiments/localisation.py')}
NAME = 'localisation'
PRIORS = ('extracted', 'as_is', 'none')
PROPOSALS = ('motion', 'scanmatch')


def slam_job(config: dict[str, Any], workdir: Path) -> dict[str, Any]:
    from prior_slam.core.fastslam import FastSlam, FastSlamConfig
    from prior_slam.core.trajectory_metrics import absolute_trajectory_error
    from prior_slam.errors import PriorSlamError
    from prior_slam.experiments.data import read_run

    run = read_run(config['bag'])
    if run.truth is None:
        raise ValueError('the bag has no /ground_truth')
    prior = None
    if config['prior'] != 'none':
        prior = common.prior_grid(config['plan'], 0.05, extraction=config['prior'])
    cfg = FastSlamConfig(particles=int(config['particles']), proposal=config['proposal'],
                         seed=int(config['seed']), resolution=0.05)
    slam = FastSlam(cfg, np.random.default_rng(int(config['seed'])), prior=prior,
                    initial_pose=tuple(run.truth[0]), sensor_pose=run.sensor_pose)
    poses, dropped = [], 0
    t0 = time.perf_counter()
    for scan, odom in zip(run.scans, run.odom, strict=True):
        try:
            slam.process(tuple(odom), scan)
        except PriorSlamError:
            dropped += 1
        poses.append(slam.pose)
    wall = time.perf_counter() - t0
    t = run.stamps.astype(np.float64) * 1e-9
    est = np.column_stack([t, np.asarray(poses)])
    ref = np.column_stack([t, run.truth])
    odo = np.column_stack([t, run.odom])
    out = {'ate': absolute_trajectory_error(est, ref, align=False, tolerance=0.0).as_dict(),
           'ate_aligned': absolute_trajectory_error(est, ref, align=True,
                                                    tolerance=0.0).as_dict(),
           'odometry_ate_aligned': absolute_trajectory_error(odo, ref, align=True,
                                                             tolerance=0.0).as_dict(),
           'scans': len(run.scans), 'updates': int(slam.stats['updates']),
           'dropped': dropped, 'slam_s': wall}
    return out


def run(opts: common.Options) -> dict[str, Any]:
    t0 = time.perf_counter()
    plans = common.buildings(opts)
    sims, sim_report = common.simulate_all(opts, plans, [3], opts.seeds)
    particles = 30 if opts.full else 15
    jobs = [Job(f'{__name__}:slam_job',
                {'bag': sim['bag'], 'plan': str(plans[b]), 'prior': prior,
                 'proposal': proposal, 'particles': particles, 'seed': seed,
                 'building': b},
                f'{NAME} {b} {prior} {proposal} seed {seed}')
            for (b, _n, seed), sim in sims.items() for prior in PRIORS for proposal in PROPOSALS]
    report = run_jobs(jobs, opts.cache, opts.work, opts.jobs, opts.rerun,
                      progress=print_progress)
    rows = []
    for r in report.results:
        if r.ok:
            c = r.job.config
            rows.append({'building': c['building'], 'prior': c['prior'],
                         'proposal': c['proposal'], 'seed': c['seed'],
                         'particles': c['particles'], **r.result})
    doc = {'experiment': NAME, 'seeds': opts.seeds, 'rows': rows,
           'failed': [f.summary() for f in sim_report.failed + report.failed],
           'wall_s': time.perf_counter() - t0}
    common.save_results(opts, NAME, doc)
    return doc
