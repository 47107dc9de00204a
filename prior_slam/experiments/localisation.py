"""Experiment 3: localisation with the extracted-walls prior, the as-is prior and no prior (Ch. 6).

`prior-slam slam` (prior_slam.offline.run_slam, with the shipped config/fastslam.yaml) runs over
each simulated run's odometry and Kinect scans (motion proposal, as in the thesis, and the
scan-matched proposal) from the true start pose, so the estimate shares the map frame with the
ground truth; the pose error is the unaligned and the SE(2)-aligned ATE.
"""
from __future__ import annotations

import hashlib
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
    'offline.py', 'experiments/localisation.py')}
NAME = 'localisation'
PRIORS = ('extracted', 'as_is', 'none')
PROPOSALS = ('motion', 'scanmatch')


def slam_job(config: dict[str, Any], workdir: Path) -> dict[str, Any]:
    """`prior-slam slam` (prior_slam.offline.run_slam) over the bag with config/fastslam.yaml,
    the given proposal, particles and seed, from the true start pose."""
    import dataclasses

    from prior_slam.core.fastslam import FastSlamConfig
    from prior_slam.core.trajectory_metrics import absolute_trajectory_error
    from prior_slam.experiments.data import read_run
    from prior_slam.offline import (load_config_file, pose_at_first_odometry, read_ground_truth,
                                    run_slam)

    run = read_run(config['bag'])
    if run.truth is None:
        raise ValueError('the bag has no /ground_truth')
    params = load_config_file(common.REPO / 'config' / 'fastslam.yaml')
    cfg = FastSlamConfig(**params)
    cfg = dataclasses.replace(cfg, proposal=config['proposal'], seed=int(config['seed']),
                              **({'particles': int(config['particles'])}
                                 if config.get('particles') else {}))
    prior = None
    if config['prior'] != 'none':
        prior = common.prior_grid(config['plan'], cfg.resolution, extraction=config['prior'])
    t0 = time.perf_counter()
    # the true pose where `prior-slam slam` takes initial_pose: at the bag's first odometry
    start = pose_at_first_odometry(config['bag'], read_ground_truth(config['bag']))
    result = run_slam(config['bag'], workdir / 'slam', config=cfg, prior=prior,
                      initial_pose=tuple(float(v) for v in start), force=True,
                      snapshot_every=0)
    wall = time.perf_counter() - t0
    est = result.trajectory
    t = run.stamps.astype(np.float64) * 1e-9
    ref = np.column_stack([t, run.truth])
    odo = np.column_stack([t, run.odom])
    tol = 0.05
    out = {'ate': absolute_trajectory_error(est, ref, align=False, tolerance=tol).as_dict(),
           'ate_aligned': absolute_trajectory_error(est, ref, align=True,
                                                    tolerance=tol).as_dict(),
           'odometry_ate_aligned': absolute_trajectory_error(odo, ref, align=True,
                                                             tolerance=0.0).as_dict(),
           'scans': int(result.metrics['scans']), 'updates': int(result.metrics['updates']),
           'particles': int(cfg.particles), 'dropped': result.metrics.get('skipped', {}),
           'slam_s': wall}
    return out


def run(opts: common.Options) -> dict[str, Any]:
    t0 = time.perf_counter()
    plans = common.buildings(opts)
    sims, sim_report = common.simulate_all(opts, plans, [3], opts.seeds)
    particles = 0     # 0: the parameter file's
    # the parameter file's values are part of every run's cache key: an edited default
    # re-runs the runs it feeds
    params = hashlib.sha256((common.REPO / 'config' / 'fastslam.yaml').read_bytes()).hexdigest()
    jobs = [Job(f'{__name__}:slam_job',
                {'bag': sim['bag'], 'plan': str(plans[b]), 'prior': prior,
                 'proposal': proposal, 'particles': particles, 'seed': seed,
                 'building': b, 'parameters': params[:16]},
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
                         **r.result})
    doc = {'experiment': NAME, 'seeds': opts.seeds, 'rows': rows,
           'failed': [f.summary() for f in sim_report.failed + report.failed],
           'wall_s': time.perf_counter() - t0}
    common.save_results(opts, NAME, doc)
    return doc
