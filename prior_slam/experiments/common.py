"""What the experiments share: options, the simulated runs, priors, truth grids, mapping."""
from __future__ import annotations

import json
import os
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from prior_slam.core.grid import GridSpec
from prior_slam.errors import ConfigError
from prior_slam.io.atomic import write_text_atomic

REPO = Path(__file__).resolve().parents[2]
PLANS = REPO / 'config' / 'plans'
DATASETS = Path(os.environ.get('PRIOR_SLAM_DATASETS', REPO.parent / 'shared' / 'datasets'))
WRS_BLUEPRINT = 'ros_maps/wrs2020_arena_map_and_blueprint/wrs-arena-blueprint.jpg'

# The source each job's result depends on (runner.code_fingerprint): a change re-runs it. A
# simulation is not listed: a recorded bag is data, a valid run of its world with its own true
# grid, whatever later changes the simulator's speed; re-record with --rerun or by deleting
# OUT/bags.
MAPPING_CODE = ('core/grid.py', 'core/ism.py', 'core/prior.py', 'core/walls.py',
                'core/metrics.py', 'core/scan.py', 'core/depth.py', 'io/plan.py', 'io/bag.py',
                'io/mapio.py', 'conversions/*.py', 'evaluation.py', 'experiments/common.py',
                'experiments/data.py')
# ... and of the experiments that register the misregistered prior (common.registered)
REGISTRATION_CODE = MAPPING_CODE + ('core/registration.py',)

# How far a drawing placed by hand in the map frame is off (the 'misregistered' prior): a
# wall's thickness and a degree or two, the registration a user gets by eye from a PDF.
MISREGISTER_SHIFT = 0.1         # m, in a seeded random direction
MISREGISTER_YAW = 1.5           # degrees, seeded random sign


@dataclass
class Options:
    """Command-line choices shared by every experiment."""

    out: Path = Path('out/experiments')
    seeds: list[int] = field(default_factory=lambda: [0, 1])
    jobs: int = 2
    rerun: bool = False
    full: bool = False              # MLSTRUCT floor 302 too; partial tours without a time limit
    buildings: list[str] | None = None
    tours: dict[str, list[str]] = field(default_factory=dict)  # simulate options, as run

    @property
    def cache(self) -> Path:
        return self.out / 'cache'

    @property
    def work(self) -> Path:
        return self.out / 'work'

    @property
    def bags(self) -> Path:
        return self.out / 'bags'

    @property
    def plans(self) -> Path:
        return self.out / 'plans'


def buildings(opts: Options) -> dict[str, Path]:
    """Plan YAMLs of the buildings: the bundled arena and office, MLSTRUCT-FP floors and the
    WRS arena blueprint (the last two written to out/ when the datasets are present)."""
    out: dict[str, Path] = {}
    for name in ('arena', 'office'):
        if (PLANS / f'{name}.yaml').is_file():
            out[name] = PLANS / f'{name}.yaml'
    if (DATASETS / 'floorplans_mlstruct_fp' / 'fp.json').is_file():
        from prior_slam.experiments.data import mlstruct_plan_yaml

        for floor in ('748', '1058') + (('302',) if opts.full else ()):
            try:
                out[f'mlstruct_{floor}'] = mlstruct_plan_yaml(DATASETS, floor, opts.plans)
            except ConfigError:
                continue
    wrs = DATASETS / WRS_BLUEPRINT
    if wrs.is_file():
        # The blueprint is a dimensioned 6 m x 4 m room; its image width spans the 6 m.
        import cv2

        img = cv2.imread(str(wrs), cv2.IMREAD_GRAYSCALE)
        if img is not None:
            res = 6.0 / img.shape[1]
            p = opts.plans / 'wrs_arena.yaml'
            write_text_atomic(p, f'image: {wrs}\nresolution: {res!r}\norigin: [0.0, 0.0, 0.0]\n')
            out['wrs_arena'] = p
    if opts.buildings:
        chosen: dict[str, Path] = {}
        for b in opts.buildings:
            if b in out:
                chosen[b] = out[b]
                continue
            path = Path(b)
            if path.suffix.lower() in ('.yaml', '.yml'):
                # a user's own building: its floor-plan YAML, simulated from its drawing
                if not path.is_file():
                    msg = f'building plan {b!r} does not exist'
                    raise ConfigError(msg)
                name = path.stem
                if name in out or name in chosen:
                    name = f'{path.parent.name}_{path.stem}'
                chosen[name] = path.resolve()
                continue
            msg = (f'unknown building {b!r}; have {sorted(out)}, or give a floor-plan YAML '
                   f'(your own building)')
            raise ConfigError(msg)
        out = chosen
    return out


# ------------------------------------------------------------------------------- simulation

def simulate(config: dict[str, Any], workdir: Path) -> dict[str, Any]:
    """Job: record a simulated run of a plan with `prior-slam simulate` (a real bag in out/)."""
    bag = Path(config['bag'])
    if bag.exists():
        import shutil

        shutil.rmtree(bag) if bag.is_dir() else bag.unlink()
        for extra in bag.parent.glob(f'{bag.name}_truth.*'):
            extra.unlink()
    bag.parent.mkdir(parents=True, exist_ok=True)
    cmd = [sys.executable, '-m', 'prior_slam', 'simulate', str(config['plan']), '-o', str(bag),
           '--seed', str(config['seed']), *[str(a) for a in config.get('args', [])]]
    t0 = time.perf_counter()
    proc = subprocess.run(cmd, capture_output=True, text=True, check=False)
    if proc.returncode != 0:
        tail = (proc.stderr or proc.stdout).strip().splitlines()[-1:] or ['no output']
        msg = f'prior-slam simulate exited {proc.returncode}: {tail[0]}'
        raise RuntimeError(msg)
    truth = truth_path(bag)
    return {'bag': str(bag), 'truth': str(truth), 'command': ' '.join(cmd[2:]),
            'wall_s': time.perf_counter() - t0, 'outputs': [str(bag), str(truth)]}


def truth_path(bag: Path) -> Path:
    for suffix in ('.yaml', '.npy'):
        p = bag.parent / f'{bag.name}_truth{suffix}'
        if p.exists():
            return p
    return bag.parent / f'{bag.name}_truth.yaml'


# ------------------------------------------------------------------------ priors and truth

def prior_grid(plan_yaml: str | Path, resolution: float, mode: str = 'informative',
               extraction: str = 'extracted', p_wall: float = 0.2, p_space: float = 0.9,
               walls_edit: dict[str, Any] | None = None, seed: int = 0) -> Any:
    """The prior of a plan (core/prior.build_prior), optionally from an edited wall mask."""
    from prior_slam.core.prior import PriorConfig, build_prior
    from prior_slam.core.walls import extract_walls
    from prior_slam.io.plan import load_plan

    plan = load_plan(plan_yaml)
    cfg = PriorConfig(resolution=resolution, mode=mode, extraction=extraction, p_wall=p_wall,
                      p_space=p_space, allow_unusual=True)
    walls = None
    if mode == 'informative':
        walls = extract_walls(plan, extraction, cfg.walls)
        if walls_edit:
            from prior_slam.experiments.wrong_priors import edit_walls

            walls = edit_walls(walls, plan.resolution, walls_edit, seed)
    return build_prior(plan, cfg, walls_top_first=walls)


def misregistration(seed: int, shift: float = MISREGISTER_SHIFT,
                    yaw_deg: float = MISREGISTER_YAW) -> tuple[float, float, float]:
    """(dx, dy, dyaw rad) of the seeded misplacement: ``shift`` metres in a seeded direction
    and ``yaw_deg`` with a seeded sign, the rotation about the grid's centre."""
    rng = np.random.default_rng(10_000 + int(seed))
    ang = rng.uniform(0.0, 2.0 * np.pi)
    yaw = float(yaw_deg) * (1.0 if rng.random() < 0.5 else -1.0)
    return shift * float(np.cos(ang)), shift * float(np.sin(ang)), float(np.radians(yaw))


def misregistered(prior: Any, seed: int, shift: float = MISREGISTER_SHIFT,
                  yaw_deg: float = MISREGISTER_YAW) -> Any:
    """The prior moved rigidly by ``shift`` metres (seeded direction) and ``yaw_deg`` (seeded
    sign) about the grid's centre, on the same cells: the prior of a drawing registered by eye.

    In simulation the building is built from its drawing, so an informative prior that is
    placed exactly equals the truth (F2 1.0 before the first scan). Real drawings are placed
    by hand and are off by about a wall's thickness; this is that situation.
    """
    import cv2

    from prior_slam.core.prior import PriorGrid

    dx, dy, yaw = misregistration(seed, shift, yaw_deg)
    res = prior.spec.resolution
    h, w = prior.spec.shape
    # cell (row up, col right) coordinates; cv2 works in (x=col, y=row)
    m = cv2.getRotationMatrix2D(((w - 1) / 2.0, (h - 1) / 2.0), -np.degrees(yaw), 1.0)
    m[0, 2] += dx / res
    m[1, 2] += dy / res

    def warp(a: np.ndarray, border: float) -> np.ndarray:
        return cv2.warpAffine(a.astype(np.float64), m, (w, h), flags=cv2.INTER_NEAREST,
                              borderMode=cv2.BORDER_CONSTANT, borderValue=border)

    return PriorGrid(p_occ=warp(prior.p_occ, 0.5), spec=prior.spec,
                     walls=warp(prior.walls, 0.0) > 0.5, inside=warp(prior.inside, 0.0) > 0.5,
                     unknown=warp(prior.unknown, 1.0) > 0.5)


def moved_back(mis: Any, exact: Any, seed: int) -> Any:
    """The misregistered prior moved back by the exact inverse of its misplacement (about
    the grid's centre), as apply_correction would with a perfect registration."""
    from prior_slam.core.registration import (apply_correction, correction_about,
                                              correction_matrix, grid_centre)

    centre = grid_centre(exact.spec)
    inv = np.linalg.inv(correction_matrix(*misregistration(seed), centre))
    return apply_correction(mis, correction_about(inv, centre))


def odometry_sensor_poses(run: Any) -> list[tuple[float, float, float]]:
    """The sensor's map-frame pose at each scan as the filter sees it: the recorded odometry
    moved so that the first scan's robot pose is the true start pose."""
    from prior_slam.core.fastslam import compose, inverse

    if run.truth is None:
        raise ConfigError('the run has no true start pose (/ground_truth)')
    start, first = tuple(run.truth[0]), tuple(run.odom[0])
    back = compose(start, inverse(first))
    return [compose(compose(back, tuple(o)), run.sensor_pose) for o in run.odom]


def registered(exact: Any, run: Any, seed: int, box: tuple[int, int, int, int] | None = None,
               fine: Any = None) -> tuple[Any, dict[str, Any]]:
    """The misregistered prior (``misregistered(exact, seed)``) registered to the run's first
    scans at their odometry poses (core/registration.py, default settings), and how far the
    result is from the exact placement: the mean and largest displacement of the drawing's
    wall cells (all of them, and those in ``box``, the explored region (r0, r1, c0, c1)) and
    the rotation left. A registration that is refused leaves the prior as placed by hand
    (what a user would keep), and says why.

    ``fine``: the same drawing on a finer grid (``fit_prior``), placed by hand the same way;
    the fit runs on it and its correction moves the coarse prior, as `prior-slam register
    --fit-prior` does (the README's advice)."""
    from prior_slam.core.registration import (RegistrationConfig, apply_correction,
                                              correction_matrix, grid_centre, register_prior)
    from prior_slam.errors import PriorSlamError

    mis = misregistered(exact, seed)
    spec = exact.spec
    m_mis = correction_matrix(*misregistration(seed), grid_centre(spec))
    rows, cols = np.nonzero(exact.walls)
    xy = np.column_stack(spec.cell_to_world(rows, cols))
    r0, r1, c0, c1 = box if box is not None else (0, spec.height, 0, spec.width)
    in_box = (rows >= r0) & (rows < r1) & (cols >= c0) & (cols < c1)

    def off(m: np.ndarray) -> dict[str, float]:
        moved = xy @ m[:2, :2].T + m[:2, 2]
        d = np.hypot(*(moved - xy).T)
        db = d[in_box] if in_box.any() else d
        return {'wall_shift_mean': float(d.mean()), 'wall_shift_max': float(d.max()),
                'explored_wall_shift_mean': float(db.mean()),
                'explored_wall_shift_max': float(db.max()),
                'yaw_deg': float(np.degrees(np.arctan2(m[1, 0], m[0, 0])))}

    info: dict[str, Any] = {'misregistration': off(m_mis)}
    fit = mis if fine is None else misregistered(fine, seed)
    if fine is not None:
        info['fit_resolution'] = float(fine.spec.resolution)
    try:
        reg = register_prior(fit, run.scans, odometry_sensor_poses(run))
    except PriorSlamError as err:
        info['refused'] = str(err)
        info['residual'] = info['misregistration']
        return mis, info
    info['correction'] = reg.as_dict()
    info['residual'] = off(reg.matrix() @ m_mis)
    # the same fit from the true poses, held: what it leaves when the poses are exact
    try:
        exact_poses = [tuple(p) for p in run.sensor_poses()]
        held = register_prior(fit, run.scans, exact_poses, RegistrationConfig(refine_poses=False))
        info['residual_true_poses'] = off(held.matrix() @ m_mis)
    except PriorSlamError as err:
        info['refused_true_poses'] = str(err)
    return apply_correction(mis, reg), info


# The grid registration fits on, as a fraction of the prior's cell: a cell is a wall wherever
# a wall pixel falls in it, so a grid's wall faces lie up to a cell from the drawn ones and a fit
# inherits part of that. A quarter leaves the explored walls of the arena, office and WRS arena
# 0.002 / 0.016 / 0.007 m off on average where a half left 0.006 / 0.021 / 0.021 m (seeds 0-3,
# docs/RESULTS.md), for 0.1-0.4 s more per fit; an eighth gained little more on seeds 0-1.
FIT_FRACTION = 0.25


def fit_prior(plan_yaml: str | Path, resolution: float) -> Any:
    """The drawing's prior on the grid registration fits (FIT_FRACTION of the cell size)."""
    return prior_grid(plan_yaml, resolution * FIT_FRACTION)


def observed_box(run: Any, spec: GridSpec, margin: float = 0.5
                 ) -> tuple[int, int, int, int]:
    """(r0, r1, c0, c1) of the cells any scan of ``run`` observes, grown by ``margin`` metres
    and kept on ``spec``: the region a partial tour of a large floor explored."""
    from prior_slam.core.ism import scan_cells, usable_beams

    lo = np.array([spec.height, spec.width])
    hi = np.array([-1, -1])
    for scan, pose in zip(run.scans, run.sensor_poses(), strict=True):
        a, ln, hit = usable_beams(scan, scan.range_max)
        rows, cols, _d = scan_cells(spec, pose, a, ln, hit, scan.range_max, 'accurate')
        if rows.size:
            lo = np.minimum(lo, [rows.min(), cols.min()])
            hi = np.maximum(hi, [rows.max(), cols.max()])
    if hi[0] < 0:
        return 0, spec.height, 0, spec.width
    g = int(np.ceil(margin / spec.resolution))
    return (max(0, int(lo[0]) - g), min(spec.height, int(hi[0]) + g + 1),
            max(0, int(lo[1]) - g), min(spec.width, int(hi[1]) + g + 1))


def truth_on(spec: GridSpec, truth_file: str | Path) -> np.ndarray:
    """The true walls on ``spec``: a cell is a wall if any true wall cell falls in it."""
    from prior_slam.evaluation import Grid, load_truth, resample_to

    t = load_truth(truth_file)
    g = Grid(t.occupied.astype(np.float64), np.zeros(t.occupied.shape, bool), t.spec, t.yaw)
    return resample_to(g, spec).p_occ > 0.5


def known_pose_f2(run: Any, prior: Any, truth: np.ndarray, sensor_model: str,
                  box: tuple[int, int, int, int] | None = None) -> list[float]:
    """F2 after every scan of known-pose mapping (OccupancyGridMap at the true poses), on the
    cells ``box`` (r0, r1, c0, c1) of the prior's grid (default: all of them)."""
    from prior_slam.core.grid import logit
    from prior_slam.core.ism import OccupancyGridMap
    from prior_slam.core.metrics import f2_score

    p = np.clip(prior.p_occ, 1e-4, 1 - 1e-4)
    l0 = np.where(np.abs(p - 0.5) < 1e-9, 0.0, logit(p))
    m = OccupancyGridMap(prior.spec, l0=l0, sensor_model=sensor_model)
    spec = prior.spec
    b0, b1, a0, a1 = (0, spec.height, 0, spec.width) if box is None else box
    t = truth[b0:b1, a0:a1]
    series = [f2_score(m.probability()[b0:b1, a0:a1], t).f2]
    for scan, pose in zip(run.scans, run.sensor_poses(), strict=True):
        m.integrate(scan, pose)
        r0 = int(round((spec.origin_y - m.spec.origin_y) / spec.resolution))
        c0 = int(round((spec.origin_x - m.spec.origin_x) / spec.resolution))
        pm = m.probability()[r0 + b0:r0 + b1, c0 + a0:c0 + a1]
        series.append(f2_score(pm, t).f2)
    return series


def save_results(opts: Options, name: str, doc: dict[str, Any]) -> Path:
    path = opts.out / name / 'results.json'
    if opts.buildings:
        doc = dict(doc, buildings_given=list(opts.buildings))   # names or plan YAMLs, as run
    # what reproduces this file: the options as given and where they were given
    doc = dict(doc, invocation={'cwd': os.getcwd(), 'out': str(opts.out), 'seeds': opts.seeds,
                                'jobs': opts.jobs, 'full': opts.full,
                                'buildings': opts.buildings, 'tours': dict(opts.tours)})
    write_text_atomic(path, json.dumps(doc, indent=1, allow_nan=True))
    return path


def gain(informative: float, uninformative: float) -> dict[str, float]:
    rel = (informative - uninformative) / uninformative if uninformative > 0 else float('inf')
    return {'points': informative - uninformative, 'relative': rel}


# `prior-slam simulate` options per readings-per-pose protocol (the thesis: stop, take 1 or 3
# readings, move on). The arena is toured whole (a circle in each room, as the bundled bags);
# larger floors get a quick pass (no circles, stops further apart) and, for the MLSTRUCT
# floors (tens of metres across), a time limit: a partial tour scored on the part it explored
# (observed_box), which keeps one run to a minute or two.
# The dataset drawings carry text, dimension lines and door arcs: their simulated building is
# built from the extracted walls (--walls extracted), as a real building has no walls where the
# drawing has labels; the bundled drawings are clean (every dark pixel is a wall).
# A user's plan YAML may give its own tour instead (its `tour:` key, plan_tour).
TOUR_ARGS = {
    'arena': [],
    'office': ['--no-spin', '--stop-spacing', '1.5', '--stop-angle', '120'],
    'wrs_arena': ['--walls', 'extracted', '--stop-spacing', '1.0'],
}
PARTIAL_TOUR = ['--walls', 'extracted', '--no-spin', '--stop-spacing', '1.5', '--stop-angle',
                '120', '--duration', '90']


# set by the experiments for every run; a plan's `tour:` may not give them
EXPERIMENT_SIM_OPTIONS = ('--tour', '--readings-per-pose', '--seed', '-o', '--output', '--quiet')


def sim_args(readings: int, full: bool, building: str = 'arena',
             tour: list[str] | None = None) -> list[str]:
    """The `prior-slam simulate` options of a run; ``tour``: a plan's own (its `tour:` key),
    in place of the partial tour of a building without TOUR_ARGS."""
    extra = TOUR_ARGS.get(building, PARTIAL_TOUR)
    if tour is not None and building not in TOUR_ARGS:
        extra = tour
    elif full and building not in TOUR_ARGS:
        extra = extra[:-2]
    return ['--tour', '--readings-per-pose', str(readings), '--quiet', *extra]


def plan_tour(plan: str | Path) -> list[str] | None:
    """The plan YAML's `tour:` (`prior-slam simulate` options for its tour, a list or one
    string), or None without one."""
    import shlex

    import yaml

    try:
        doc = yaml.safe_load(Path(plan).read_text(encoding='utf-8'))
    except (OSError, UnicodeDecodeError, yaml.YAMLError):
        return None             # the simulation reports what is wrong with the file
    if not isinstance(doc, dict) or doc.get('tour') is None:
        return None
    tour = doc['tour']
    if isinstance(tour, str):
        tour = shlex.split(tour)
    if not isinstance(tour, list) or not all(isinstance(a, (str, int, float))
                                             and not isinstance(a, bool) for a in tour):
        msg = (f"plan YAML {str(plan)!r}: 'tour' must be a list of `prior-slam simulate` "
               f"options (or one string of them), got {doc['tour']!r}")
        raise ConfigError(msg)
    tour = [str(a) for a in tour]
    taken = sorted({a.split('=', 1)[0] for a in tour} & set(EXPERIMENT_SIM_OPTIONS))
    if taken:
        msg = (f"plan YAML {str(plan)!r}: 'tour' may not give {', '.join(taken)} (the "
               'experiments set them for every run)')
        raise ConfigError(msg)
    return tour


def simulate_all(opts: Options, plans: dict[str, Path], readings: list[int],
                 seeds: list[int]) -> tuple[dict[tuple[str, int, int], dict[str, Any]], Any]:
    """Record (or reuse) one bag per building x readings per pose x seed."""
    from prior_slam.experiments.runner import Job, print_progress, run_jobs

    jobs = []
    for name, plan in plans.items():
        tour = None if name in TOUR_ARGS else plan_tour(plan)
        opts.tours[name] = sim_args(0, opts.full, name, tour)[4:]
        for n in readings:
            for seed in seeds:
                bag = opts.bags / f'{name}_{n}pp_s{seed}'
                jobs.append(Job('prior_slam.experiments.common:simulate',
                                {'plan': str(plan), 'bag': str(bag.resolve()), 'seed': seed,
                                 'args': sim_args(n, opts.full, name, tour), 'building': name,
                                 'readings': n},
                                f'simulate {name} {n}pp seed {seed}'))
    report = run_jobs(jobs, opts.cache, opts.work, opts.jobs, opts.rerun,
                      progress=print_progress)
    out = {}
    for r in report.results:
        if r.ok:
            c = r.job.config
            out[(c['building'], int(c['readings']), int(c['seed']))] = r.result
    return out, report
