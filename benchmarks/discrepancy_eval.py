"""Discrepancy map on simulated buildings that differ from their drawings.

For each scenario (a building, a seed, a set of alterations) two bags are simulated with
``prior-slam simulate`` (Kinect depth, the automatic room tour): the altered building and the
building exactly as drawn. The prior is always the UNALTERED plan's (``prior-slam prior``).
Each bag is then analysed with two pose sources:

- ``known``: the depth scans mapped onto the prior at the /ground_truth poses
  (``prior-slam discrepancy RUN --known-poses BAG --prior PRIOR``): the discrepancy step alone;
- ``slam``: ``prior-slam slam BAG --prior PRIOR`` then ``prior-slam discrepancy RUN``: the
  whole product, where pose error can smear walls into false changes.

Printed per scenario and pose source: region-level recall (a change counts as found when a
region of the right kind has a cell within MARGIN of it: ``remove_wall`` -> missing,
``add_box`` / ``block_door`` -> obstruction, ``shift_wall`` -> missing at the old place AND
obstruction at the new one), precision (a region is right when it overlaps a change of its
kind), both targeted >= 0.8, and the regions of the exact-plan run (target 0). For the SLAM
runs also the pose error (mean position error against /ground_truth in the plan's frame, and
the aligned ATE RMSE) with the exact building, with the altered one (a wrong prior), and with
the uninformative prior on the altered one.

The defaults of DiscrepancyConfig were tuned on the scenario marked ``tuning`` only
(``--tune`` prints that sweep); the others are held out. ``mlstruct302`` is a real building:
the west part of floor 302 of MLSTRUCT-FP (../shared/datasets/floorplans_mlstruct_fp, or
under $PRIOR_SLAM_DATASETS; read in place), its wall rectangles rasterised into a plan under
--out with the facade closed.
``office_s1`` and ``mlstruct302_s1`` (other seeds, other changes) were added after the analysis
was last changed and first run with it as it is.

Run: .venv/bin/python benchmarks/discrepancy_eval.py [--only arena_s0] [--pictures docs/images]
     [--tune] [--rerun]
Bags, priors and run directories go under --out (default out/discrepancy). Subprocesses run
offline tools only (no DDS). Everything is seeded.
"""
from __future__ import annotations

import argparse
import itertools
import json
import math
import os
import shlex
import shutil
import subprocess
import sys
import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from prior_slam.core.discrepancy import Discrepancy, DiscrepancyConfig, analyse  # noqa: E402
from prior_slam.core.sim_world import Alteration, parse_alterations  # noqa: E402
from prior_slam.io.mapio import load_map_state  # noqa: E402

CLI = [sys.executable, '-m', 'prior_slam']
EXPECT = {'remove_wall': ('missing',), 'add_box': ('obstruction',),
          'block_door': ('obstruction',), 'shift_wall': ('missing', 'obstruction')}
MARGIN = 0.15  # m: a region overlaps a change when one of its cells comes this close
SIM_ARGS = ['--tour', '--rate', '5', '--quiet']


@dataclass(frozen=True)
class Scenario:
    name: str
    plan: str
    seed: int
    alterations: tuple[str, ...]
    role: str                      # 'tuning' or 'test'


ARENA = (
    'remove_wall:2.1,1.9,2.8,2.1',          # part of the wall between rooms A and C
    'add_box:2.0,0.5,2.4,0.9',              # a block in room A
    'block_door:1.42,2.72,1.58,3.48',       # the doorway between rooms B and C
    'shift_wall:1.42,2.06,1.58,2.68,0.4,0.0',  # the B/C partition's foot stands 0.4 m east
)
OFFICE = (
    'remove_wall:6.3,3.2,7.0,3.6',          # a stretch of the corridor's south wall gone
    'add_box:1.0,1.0,1.6,1.6',              # a block in the south-west room
    'block_door:8.85,1.0,9.15,1.9',         # the door between the two south-east rooms
    'shift_wall:3.85,5.3,4.15,7.7,0.6,0.0',  # a north partition stands 0.6 m east
)
# Held out: the arena again with another seed and other changes in other places.
ARENA_OTHER = (
    'block_door:0.35,1.93,1.15,2.12',       # the doorway between rooms A and B closed
    'remove_wall:1.6,1.9,2.4,2.1',          # an opening from room A into room C
    'add_box:0.4,2.9,0.8,3.3',              # a block in room B
    'shift_wall:1.42,3.52,1.58,3.88,0.5,0.0',  # the B/C partition's head stands 0.5 m east
)
# Held out: a real building, the west part of MLSTRUCT-FP floor 302 (a row of rooms either
# side of a corridor, 16 cm walls), with its facade closed (the drawing has window gaps).
MLSTRUCT_DIR = Path(os.environ.get('PRIOR_SLAM_DATASETS', REPO.parent / 'shared' / 'datasets'),
                    'floorplans_mlstruct_fp')
MLSTRUCT_PLAN = 'plans/mlstruct302_west.yaml'    # made under --out by mlstruct_plan()
MLSTRUCT = (
    'remove_wall:1.0,7.45,2.0,7.73',        # 1 m of the corridor's north wall gone
    'add_box:10.0,2.5,10.6,3.1',            # a block in the south-east room
    'block_door:5.0,7.51,5.89,7.67',        # the north-west room's east door (it has two)
    'shift_wall:7.75,9.5,7.99,11.5,0.5,0.0',  # 2 m of the north partition stands 0.5 m east
)
# Held out, added after the analysis was last changed: other seeds, other changes.
OFFICE_OTHER = (
    'remove_wall:0.6,4.7,1.4,4.9',          # a stretch of the corridor's north wall gone
    'add_box:10.2,6.0,10.8,6.6',            # a block in the north-east room
    'block_door:7.2,3.36,8.09,3.44',        # a south room's corridor door (it has another way in)
    'shift_wall:7.9,5.8,8.1,7.3,-0.5,0.0',  # 1.5 m of a north partition stands 0.5 m west
)
MLSTRUCT_OTHER = (
    'remove_wall:8.5,5.9,9.5,6.16',         # 1 m of the corridor's south wall gone
    'add_box:3.5,10.0,4.1,10.6',            # a block in the north-west room
    'block_door:3.01,7.51,3.61,7.67',       # the north-west room's west door (it has two)
    'shift_wall:7.75,2.0,7.99,4.0,-0.5,0.0',  # 2 m of the south partition stands 0.5 m west
)
SCENARIOS = (
    Scenario('arena_s0', 'config/plans/arena.yaml', 0, ARENA, 'tuning'),
    Scenario('office_s0', 'config/plans/office.yaml', 0, OFFICE, 'test'),
    Scenario('arena_s1', 'config/plans/arena.yaml', 1, ARENA_OTHER, 'test'),
    Scenario('mlstruct302', MLSTRUCT_PLAN, 0, MLSTRUCT, 'test'),
    Scenario('office_s1', 'config/plans/office.yaml', 1, OFFICE_OTHER, 'test'),
    Scenario('mlstruct302_s1', MLSTRUCT_PLAN, 1, MLSTRUCT_OTHER, 'test'),
)


def mlstruct_plan(out: Path, x_range: tuple[float, float] = (1.0, 15.6), floor: int = 302,
                  resolution: float = 0.02, facade: float = 0.16) -> Path | None:
    """Rasterise an MLSTRUCT-FP floor's wall rectangles (``fp.json``) over ``x_range`` into a
    plan (PNG + YAML) under ``out``, the crop's lower-left corner at the map origin, with a
    ``facade`` m wall around it. None when the data set is not there."""
    import cv2
    import yaml

    src = MLSTRUCT_DIR / 'fp.json'
    if not src.is_file():
        return None
    yaml_path = out / MLSTRUCT_PLAN
    if yaml_path.is_file():
        return yaml_path
    rects = [r for r in json.loads(src.read_text())['rect'].values() if r['floorID'] == floor]
    y0 = min(min(r['y']) for r in rects)
    y1 = max(max(r['y']) for r in rects)
    x0, x1 = x_range
    w, h = round((x1 - x0) / resolution), round((y1 - y0) / resolution)
    img = np.full((h, w), 255, np.uint8)
    for r in rects:
        pts = np.stack([(np.array(r['x']) - x0) / resolution,
                        (y1 - np.array(r['y'])) / resolution], axis=1)
        cv2.fillPoly(img, [np.round(pts).astype(np.int32)], 0)
    t = round(facade / resolution)
    img[:t, :] = img[-t:, :] = 0
    img[:, :t] = img[:, -t:] = 0
    yaml_path.parent.mkdir(parents=True, exist_ok=True)
    cv2.imwrite(str(yaml_path.with_suffix('.png')), img)
    yaml_path.write_text(yaml.safe_dump({
        'image': yaml_path.with_suffix('.png').name, 'resolution': resolution,
        'origin': [0.0, 0.0, 0.0]}))
    return yaml_path


def sh(cmd: list[str], log: list[str]) -> None:
    """Run one CLI command (printed as the user would type it); raise on failure."""
    shown = 'prior-slam ' + ' '.join(shlex.quote(c) for c in cmd[len(CLI):])
    log.append(shown)
    print(f'  $ {shown}', flush=True)
    proc = subprocess.run(cmd, cwd=REPO, capture_output=True, text=True, check=False)
    if proc.returncode != 0:
        tail = (proc.stderr or proc.stdout).strip().splitlines()[-1:] or ['no output']
        msg = f'{shown} exited {proc.returncode}: {tail[0]}'
        raise RuntimeError(msg)


def changes(alterations: list[Alteration]) -> list[tuple[str, tuple[float, ...]]]:
    out = []
    for alt in alterations:
        x0, y0, x1, y1 = alt.rect
        for kind in EXPECT[alt.kind]:
            if alt.kind == 'shift_wall' and kind == 'obstruction':
                dx, dy = alt.values[4], alt.values[5]
                out.append((kind, (x0 + dx, y0 + dy, x1 + dx, y1 + dy)))
            else:
                out.append((kind, (x0, y0, x1, y1)))
    return out


def region_hits(disc: Discrepancy, rect: tuple[float, ...]) -> set[int]:
    """Ids of regions with a cell within MARGIN of ``rect``."""
    x0, y0, x1, y1 = rect
    rows, cols = np.nonzero(disc.labels)
    xs, ys = disc.spec.cell_to_world(rows, cols)
    near = ((xs >= x0 - MARGIN) & (xs <= x1 + MARGIN) & (ys >= y0 - MARGIN)
            & (ys <= y1 + MARGIN))
    return set(disc.labels[rows[near], cols[near]].tolist())


@dataclass
class Score:
    changes: int
    found: int
    regions: int
    right: int
    exact_regions: int

    @property
    def recall(self) -> float:
        return self.found / self.changes if self.changes else 0.0

    @property
    def precision(self) -> float:
        return self.right / self.regions if self.regions else 1.0

    def __add__(self, other: Score) -> Score:
        return Score(self.changes + other.changes, self.found + other.found,
                     self.regions + other.regions, self.right + other.right,
                     self.exact_regions + other.exact_regions)


def score(altered: Discrepancy, exact: Discrepancy, alts: list[Alteration]) -> Score:
    want = changes(alts)
    matched: set[int] = set()
    found = 0
    kinds = {r.id: r.kind for r in altered.regions}
    for kind, rect in want:
        ids = {i for i in region_hits(altered, rect) if kinds.get(i) == kind}
        found += bool(ids)
        matched |= ids
    return Score(len(want), found, len(altered.regions), len(matched), len(exact.regions))


def analysed(run_dir: Path, cfg: DiscrepancyConfig) -> Discrepancy:
    s = load_map_state(run_dir / 'map_state.npz')
    return analyse(s.l0, s.logodds, s.counts, s.spec, cfg)


def truth_at_scans(bag: Path) -> np.ndarray:
    """(n, 4) t (s), x, y, yaw of /ground_truth at each scan's stamp."""
    from prior_slam.experiments.data import read_run

    run = read_run(bag)
    assert run.truth is not None
    return np.column_stack([run.stamps * 1e-9, run.truth])


def pose_error(run_dir: Path, truth: np.ndarray) -> tuple[float, float]:
    """(mean position error in the plan's frame, aligned ATE RMSE) of a slam run, m."""
    from prior_slam.io.trajectory import read_tum

    est = read_tum(run_dir / 'trajectory.tum')
    xs = np.interp(truth[:, 0], est[:, 0], est[:, 1])
    ys = np.interp(truth[:, 0], est[:, 0], est[:, 2])
    mean = float(np.mean(np.hypot(xs - truth[:, 1], ys - truth[:, 2])))
    metrics = json.loads((run_dir / 'metrics.json').read_text())
    ate = float(metrics.get('ate', {}).get('rmse', math.nan))
    return mean, ate


@dataclass
class Prepared:
    scn: Scenario
    alts: list[Alteration]
    bags: dict[str, Path]          # 'altered' / 'exact'
    prior: Path
    runs: dict[tuple[str, str], Path]   # (pose source, bag kind) -> run dir
    errors: dict[str, tuple[float, float]]
    commands: list[str]


def prepare(scn: Scenario, out: Path, rerun: bool, pose_sources: list[str], jobs: int
            ) -> Prepared:
    name = Path(scn.plan).stem
    log: list[str] = []
    if scn.plan == MLSTRUCT_PLAN:
        made = mlstruct_plan(out)
        if made is None:
            msg = f'{scn.name} needs the MLSTRUCT-FP data in {MLSTRUCT_DIR}'
            raise FileNotFoundError(msg)
        scn = Scenario(scn.name, str(made), scn.seed, scn.alterations, scn.role)
    prior = out / 'priors' / f'{name}.yaml'
    if rerun or not prior.is_file():
        sh([*CLI, 'prior', scn.plan, '-o', str(prior.with_suffix('')), '--force'], log)
    alts = parse_alterations(';'.join(scn.alterations))
    bags = {'altered': out / 'bags' / f'{scn.name}_altered',
            'exact': out / 'bags' / f'{scn.name}_exact'}

    def simulate(kind: str) -> None:
        bag = bags[kind]
        if not rerun and (bag / 'metadata.yaml').is_file():
            return
        cmd = [*CLI, 'simulate', scn.plan, '-o', str(bag), *SIM_ARGS, '--seed', str(scn.seed),
               '--force']
        if kind == 'altered':
            cmd += ['--alter', ';'.join(scn.alterations)]
        sh(cmd, log)

    with ThreadPoolExecutor(jobs) as pool:
        list(pool.map(simulate, bags))
    truth = {k: truth_at_scans(b) for k, b in bags.items()}
    runs: dict[tuple[str, str], Path] = {}
    errors: dict[str, tuple[float, float]] = {}
    tasks = []
    for kind, bag in bags.items():
        if 'known' in pose_sources:
            d = out / 'known' / bag.name
            runs[('known', kind)] = d
            tasks.append([*CLI, 'discrepancy', str(d), '--known-poses', str(bag), '--prior',
                          str(prior), '--force'])
    if 'slam' in pose_sources:
        # The filter starts at the bag's first true pose (as a user would set it on the plan).
        start = {k: [f'{v:.4f}' for v in t[0, 1:]] for k, t in truth.items()}
        for kind, bag in bags.items():
            d = out / 'slam' / bag.name
            runs[('slam', kind)] = d
            tasks.append([*CLI, 'slam', str(bag), '-o', str(d), '--prior', str(prior),
                          '--initial-pose', *start[kind], '--no-progress', '--force'])
        d = out / 'slam' / f'{bags["altered"].name}_uninformative'
        runs[('slam_uninformative', 'altered')] = d
        tasks.append([*CLI, 'slam', str(bags['altered']), '-o', str(d), '--initial-pose',
                      *start['altered'], '--no-progress', '--force'])

    def run_task(cmd: list[str]) -> None:
        """Make the map (reused when present), then always analyse it with today's defaults."""
        slam = cmd[len(CLI)] == 'slam'
        target = Path(cmd[cmd.index('-o') + 1]) if slam else Path(cmd[len(CLI) + 1])
        made = target / ('metrics.json' if slam else 'map_state.npz')
        if rerun or not made.is_file():
            sh(cmd, log)
        else:
            log.append('prior-slam ' + ' '.join(shlex.quote(c) for c in cmd[len(CLI):]))
        if not slam or '--prior' in cmd:
            sh([*CLI, 'discrepancy', str(target), '--force'], log)

    with ThreadPoolExecutor(jobs) as pool:
        list(pool.map(run_task, tasks))
    if 'slam' in pose_sources:
        for key, d in runs.items():
            if key[0].startswith('slam'):
                errors['_'.join(key)] = pose_error(d, truth[key[1]])
    return Prepared(scn, alts, bags, prior, runs, errors, sorted(set(log)))


def evaluate(p: Prepared, source: str, cfg: DiscrepancyConfig) -> tuple[Score, Discrepancy,
                                                                         Discrepancy]:
    alt = analysed(p.runs[(source, 'altered')], cfg)
    ok = analysed(p.runs[(source, 'exact')], cfg)
    return score(alt, ok, p.alts), alt, ok


def tune(tuning: Prepared, sources: list[str]) -> None:
    """Sweep the thresholds on the tuning scenario (both pose sources pooled)."""
    grid = {'min_observations': (2, 3, 5), 'evidence_threshold': (2.0, 3.0, 4.5, 6.0),
            'tolerance': (0.05, 0.1, 0.15),
            'min_region_area': (0.0, 0.005, 0.01, 0.02, 0.03, 0.05)}
    print(f'\ntuning sweep on {tuning.scn.name} ({" + ".join(sources)} pose sources pooled)')
    print(f'{"min_obs":>7} {"evidence":>8} {"tol":>5} {"area":>6} {"recall":>6} '
          f'{"prec":>5} {"exact":>5}')
    states = {s: (load_map_state(tuning.runs[(s, 'altered')] / 'map_state.npz'),
                  load_map_state(tuning.runs[(s, 'exact')] / 'map_state.npz')) for s in sources}
    for values in itertools.product(*grid.values()):
        cfg = DiscrepancyConfig(**dict(zip(grid, values)))
        total = Score(0, 0, 0, 0, 0)
        for a, e in states.values():
            da = analyse(a.l0, a.logodds, a.counts, a.spec, cfg)
            de = analyse(e.l0, e.logodds, e.counts, e.spec, cfg)
            total = total + score(da, de, tuning.alts)
        print(f'{values[0]:>7} {values[1]:>8.1f} {values[2]:>5.2f} {values[3]:>6.3f} '
              f'{total.recall:>6.2f} {total.precision:>5.2f} {total.exact_regions:>5}')


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument('--out', type=Path, default=REPO / 'out' / 'discrepancy')
    ap.add_argument('--only', action='append', choices=[s.name for s in SCENARIOS],
                    help='scenarios to run (repeatable; default all)')
    ap.add_argument('--pose-source', choices=('known', 'slam', 'both'), default='both')
    ap.add_argument('--rerun', action='store_true', help='re-simulate and re-run everything')
    ap.add_argument('--tune', action='store_true', help='print the sweep on the tuning scenario')
    ap.add_argument('--jobs', type=int, default=2)
    ap.add_argument('--pictures', type=Path, default=None,
                    help='copy the discrepancy.png of each building\'s first scenario here as '
                         'discrepancy_<building>.png')
    ap.add_argument('--picture-source', choices=('known', 'slam'), default='known',
                    help='pose source of the pictures (default %(default)s; slam pictures are '
                         'named discrepancy_<building>_slam.png)')
    args = ap.parse_args()
    sources = ['known', 'slam'] if args.pose_source == 'both' else [args.pose_source]
    chosen = [s for s in SCENARIOS if not args.only or s.name in args.only]
    cfg = DiscrepancyConfig()
    print(f'defaults: {cfg}')
    t0 = time.perf_counter()
    prepared = []
    for scn in chosen:
        print(f'\n== {scn.name} ({scn.role}): {scn.plan}, seed {scn.seed}, '
              f'{len(scn.alterations)} alterations', flush=True)
        prepared.append(prepare(scn, args.out, args.rerun, sources, args.jobs))
    print('\ncommands (each output is reused on the next run unless --rerun):')
    for p in prepared:
        for c in p.commands:
            print(f'  {c}')
    totals: dict[tuple[str, str], Score] = {}
    print(f'\n{"scenario":<10} {"role":<7} {"poses":<6} {"changes":>7} {"found":>5} '
          f'{"regions":>7} {"right":>5} {"recall":>6} {"prec":>5} {"exact-plan regions":>18}')
    for p in prepared:
        for source in sources:
            s, alt, ok = evaluate(p, source, cfg)
            key = (p.scn.role, source)
            totals[key] = totals.get(key, Score(0, 0, 0, 0, 0)) + s
            print(f'{p.scn.name:<10} {p.scn.role:<7} {source:<6} {s.changes:>7} {s.found:>5} '
                  f'{s.regions:>7} {s.right:>5} {s.recall:>6.2f} {s.precision:>5.2f} '
                  f'{s.exact_regions:>18}')
            for r in alt.regions + ok.regions:
                where = 'altered' if r in alt.regions else 'exact'
                print(f'    {where:<7} #{r.id} {r.kind:<11} {r.area:5.3f} m^2 at '
                      f'({r.centroid[0]:.2f}, {r.centroid[1]:.2f}) evidence {r.evidence:.1f}')
    print()
    for (role, source), s in sorted(totals.items()):
        ok = min(s.recall, s.precision) >= 0.8 and s.exact_regions == 0
        print(f'{role:<7} {source:<6} recall {s.recall:.2f} ({s.found}/{s.changes}), precision '
              f'{s.precision:.2f} ({s.right}/{s.regions}), exact-plan regions '
              f'{s.exact_regions}: target (>= 0.8, >= 0.8, 0) {"met" if ok else "MISSED"}')
    if 'slam' in sources:
        print('\npose error of `prior-slam slam` (mean position error in the plan frame / '
              'aligned ATE RMSE, m)')
        print(f'{"scenario":<10} {"exact plan":>14} {"altered (wrong prior)":>22} '
              f'{"altered, uninformative":>23}')
        for p in prepared:
            e = p.errors
            cells = [f'{e[k][0]:.3f} / {e[k][1]:.3f}' for k in
                     ('slam_exact', 'slam_altered', 'slam_uninformative_altered')]
            print(f'{p.scn.name:<10} {cells[0]:>14} {cells[1]:>22} {cells[2]:>23}')
    if args.tune:
        tuning = [p for p in prepared if p.scn.role == 'tuning']
        if tuning:
            tune(tuning[0], sources)
    if args.pictures is not None:
        args.pictures.mkdir(parents=True, exist_ok=True)
        seen: set[str] = set()
        for p in prepared:
            building = Path(p.scn.plan).stem
            if building in seen:
                continue
            seen.add(building)
            src = p.runs[(args.picture_source, 'altered')] / 'discrepancy.png'
            suffix = '_slam' if args.picture_source == 'slam' else ''
            dst = args.pictures / f'discrepancy_{building}{suffix}.png'
            shutil.copyfile(src, dst)
            print(f'picture: {dst} (from {src})')
    print(f'\nwall time {time.perf_counter() - t0:.0f} s')
    return 0


if __name__ == '__main__':
    sys.exit(main())
