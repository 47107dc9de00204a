"""Experiment 2: wrong priors (thesis Fig 5.10) against the uninformative prior.

The plan's wall mask is edited BEFORE the prior is built (so the prior builder treats the
edit as the drawing): ``missing_section`` blanks the walls of one quarter of the building,
``missing_walls`` drops a random share of wall pieces, ``extra_wall`` draws a wall the
building does not have across its middle. Each is mapped with known poses and scored
against the true building.
"""
from __future__ import annotations

import time
from pathlib import Path
from typing import Any

import numpy as np

from prior_slam.errors import ConfigError
from prior_slam.experiments import common
from prior_slam.experiments.runner import Job, print_progress, run_jobs

VERSION = '2'
CODE = {'map_job': common.MAPPING_CODE + ('experiments/wrong_priors.py',)}
NAME = 'wrong_priors'
VARIANTS: dict[str, dict[str, Any] | None] = {
    'correct': None,
    'missing_section': {'kind': 'missing_section', 'quarter': 1},
    'missing_walls': {'kind': 'missing_walls', 'share': 0.5, 'piece': 1.0},
    'extra_wall': {'kind': 'extra_wall', 'thickness': 0.1},
}


def edit_walls(walls: np.ndarray, resolution: float, edit: dict[str, Any], seed: int = 0
               ) -> np.ndarray:
    """An edited copy of a plan-pixel wall mask (top row first); see the module docstring."""
    out = walls.copy()
    rows, cols = np.nonzero(walls)
    if rows.size == 0:
        return out
    r0, r1, c0, c1 = rows.min(), rows.max() + 1, cols.min(), cols.max() + 1
    kind = edit.get('kind')
    if kind == 'missing_section':
        # quarter 0..3: top-left, top-right, bottom-left, bottom-right of the walls' extent
        q = int(edit.get('quarter', 1))
        rm, cm = (r0 + r1) // 2, (c0 + c1) // 2
        rs = slice(r0, rm) if q in (0, 1) else slice(rm, r1)
        cs = slice(c0, cm) if q in (0, 2) else slice(cm, c1)
        out[rs, cs] = False
        return out
    if kind == 'missing_walls':
        # cut the walls into square pieces of ``piece`` metres; drop a random share of them
        n = max(1, int(round(float(edit.get('piece', 1.0)) / resolution)))
        rng = np.random.default_rng(seed)
        tiles = {(r // n, c // n) for r, c in zip(rows, cols, strict=True)}
        tiles_sorted = sorted(tiles)
        drop = rng.random(len(tiles_sorted)) < float(edit.get('share', 0.5))
        for (tr, tc), d in zip(tiles_sorted, drop, strict=True):
            if d:
                out[tr * n:(tr + 1) * n, tc * n:(tc + 1) * n] = False
        return out
    if kind == 'extra_wall':
        # a wall across the middle of the extent, along its longer side, with a 1 m doorway
        t = max(1, int(round(float(edit.get('thickness', 0.1)) / resolution)))
        door = int(round(1.0 / resolution))
        if (c1 - c0) >= (r1 - r0):
            rm = (r0 + r1) // 2
            out[rm:rm + t, c0:c1] = True
            cm = (c0 + c1) // 2
            out[rm:rm + t, cm - door // 2:cm + door // 2] = walls[rm:rm + t,
                                                                  cm - door // 2:cm + door // 2]
        else:
            cm = (c0 + c1) // 2
            out[r0:r1, cm:cm + t] = True
            rm = (r0 + r1) // 2
            out[rm - door // 2:rm + door // 2, cm:cm + t] = walls[rm - door // 2:rm + door // 2,
                                                                  cm:cm + t]
        return out
    msg = f"wall edit field 'kind' must be missing_section, missing_walls or extra_wall, " \
          f'got {kind!r}'
    raise ConfigError(msg)


def map_job(config: dict[str, Any], workdir: Path) -> dict[str, Any]:
    from prior_slam.experiments.data import read_run

    from prior_slam.core.prior import PriorConfig, build_prior
    from prior_slam.core.walls import extract_walls
    from prior_slam.io.plan import load_plan

    run = read_run(config['bag'])
    out: dict[str, Any] = {}
    spec = None
    truth = None
    box = None
    # One extraction for every variant (a large drawing's costs seconds and gigabytes); the
    # priors are then built as common.prior_grid builds them.
    plan = load_plan(config['plan'])
    walls = extract_walls(plan, 'extracted', PriorConfig().walls)
    for variant in [*VARIANTS, 'uninformative']:
        mode = 'uninformative' if variant == 'uninformative' else 'informative'
        cfg = PriorConfig(resolution=config['resolution'], mode=mode, allow_unusual=True)
        edit = VARIANTS.get(variant)
        mask = None if mode == 'uninformative' else (
            edit_walls(walls, plan.resolution, edit, config['seed']) if edit else walls)
        prior = build_prior(plan, cfg, walls_top_first=mask)
        if spec is None or prior.spec != spec:
            spec = prior.spec
            truth = common.truth_on(spec, config['truth'])
            box = common.observed_box(run, spec)
        series = common.known_pose_f2(run, prior, truth, config['sensor_model'], box)
        out[variant] = {'series': series, 'final': series[-1],
                        'mean': float(np.mean(series[1:])) if len(series) > 1 else series[0],
                        'prior_f2': series[0]}
    return out


def run(opts: common.Options) -> dict[str, Any]:
    t0 = time.perf_counter()
    plans = common.buildings(opts)
    sims, sim_report = common.simulate_all(opts, plans, [1], opts.seeds)
    jobs = [Job(f'{__name__}:map_job',
                {'bag': sim['bag'], 'truth': sim['truth'], 'plan': str(plans[b]),
                 'resolution': 0.05, 'sensor_model': 'accurate', 'building': b,
                 'readings': n, 'seed': seed}, f'{NAME} {b} {n}pp seed {seed}')
            for (b, n, seed), sim in sims.items()]
    report = run_jobs(jobs, opts.cache, opts.work, opts.jobs, opts.rerun,
                      progress=print_progress)
    rows = []
    for r in report.results:
        if r.ok:
            c = r.job.config
            rows.append({'building': c['building'], 'readings': c['readings'],
                         'seed': c['seed'], **{v: {k: r.result[v][k] for k in
                                                   ('final', 'mean', 'prior_f2', 'series')}
                                               for v in r.result}})
    doc = {'experiment': NAME, 'seeds': opts.seeds, 'variants': [*VARIANTS, 'uninformative'],
           'rows': rows, 'failed': [f.summary() for f in sim_report.failed + report.failed],
           'wall_s': time.perf_counter() - t0}
    common.save_results(opts, NAME, doc)
    return doc
