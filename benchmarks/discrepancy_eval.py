"""Discrepancy map on simulated buildings that differ from their drawings.

For each building (the bundled office and arena plans) and each set of alterations, the
simulator's world is built from the plan with the alterations, the robot tours the rooms with
an ideal level laser of the Kinect's field of view and noisy wheel odometry, and the FastSLAM
core maps with the UNALTERED plan as prior. Printed per run:

- region-level recall (an alteration counts as found when a region of the right kind overlaps
  it: ``remove_wall`` -> missing, ``add_box`` / ``block_door`` -> obstruction, ``shift_wall`` ->
  missing at the old place AND obstruction at the new one) and precision (a region is right
  when it overlaps an alteration of its kind); target >= 0.8 both;
- the regions found in a run whose plan is exact (target 0);
- the mean position error of the estimate against the true pose, with the exact plan, with the
  altered building (a wrong prior) and with the uninformative prior on the altered building:
  the wrong prior must stay close to the exact one and below the uninformative one.

Run: .venv/bin/python benchmarks/discrepancy_eval.py [--particles 20] [--seed 0]
No DDS is started. Everything is seeded.
"""
from __future__ import annotations

import argparse
import math
import sys
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from prior_slam.core.discrepancy import DiscrepancyConfig, analyse_map  # noqa: E402
from prior_slam.core.fastslam import FastSlam, FastSlamConfig  # noqa: E402
from prior_slam.core.prior import PriorConfig, build_prior, uninformative_prior  # noqa: E402
from prior_slam.core.scan import Scan  # noqa: E402
from prior_slam.core.sim_sensors import DepthRenderer  # noqa: E402
from prior_slam.core.sim_world import parse_alterations  # noqa: E402
from prior_slam.io.plan import load_plan  # noqa: E402
from prior_slam.sim_record import SimConfig, image_times, prepare  # noqa: E402

BUILDINGS = {
    'office': ('config/plans/office.yaml', [
        'remove_wall:6.3,3.2,7.0,3.6',          # a stretch of the corridor's south wall gone
        'add_box:1.0,1.0,1.6,1.6',              # a block in the south-west room
        'block_door:8.85,1.0,9.15,1.9',         # the door between the two south-east rooms
        'shift_wall:3.85,5.3,4.15,7.7,0.6,0.0',  # a north partition stands 0.6 m east
    ]),
    'arena': ('config/plans/arena.yaml', [
        'block_door:1.42,2.72,1.58,3.48',       # the doorway between rooms B and C
        'add_box:2.0,0.5,2.4,0.9',              # a block in room A
        'remove_wall:1.9,1.93,2.7,2.12',        # part of the wall between A and C
    ]),
}
EXPECT = {'remove_wall': ('missing',), 'add_box': ('obstruction',),
          'block_door': ('obstruction',), 'shift_wall': ('missing', 'obstruction')}
MARGIN = 0.15  # m: a region overlaps a change when it comes this close to its rectangle


def changes(alterations: list) -> list[tuple[str, tuple[float, float, float, float]]]:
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


def region_hits(disc, rect) -> set[int]:
    """Ids of regions with a cell within MARGIN of ``rect``."""
    x0, y0, x1, y1 = rect
    rows, cols = np.nonzero(disc.labels)
    xs, ys = disc.spec.cell_to_world(rows, cols)
    near = ((xs >= x0 - MARGIN) & (xs <= x1 + MARGIN) & (ys >= y0 - MARGIN)
            & (ys <= y1 + MARGIN))
    return set(disc.labels[rows[near], cols[near]].tolist())


def run_slam(plan_path: str, alterations: list, prior_mode: str, particles: int, seed: int,
             rate: float) -> tuple[FastSlam, float, int]:
    cfg = SimConfig(rate=rate, seed=seed, alterations=alterations, scan='ideal')
    scn = prepare(REPO / plan_path, cfg)
    plan = load_plan(REPO / plan_path)
    prior = build_prior(plan, PriorConfig(resolution=0.05))
    if prior_mode == 'uninformative':
        prior = uninformative_prior(prior.spec)
    renderer = DepthRenderer(scn.world, cfg.kinect, cfg.mount)
    k = cfg.kinect
    lo, hi = k.horizontal_fov
    angles = np.linspace(lo, hi, 160)
    from prior_slam.core.motion import OdometryMotionModel
    from prior_slam.core.sim_sensors import OdometrySimulator

    rng = np.random.default_rng(seed)
    start = scn.drive.state(0.0)[:3]
    odo = OdometrySimulator(OdometryMotionModel(*cfg.alphas), start, rng)
    slam = FastSlam(FastSlamConfig(particles=particles, seed=seed), prior=prior,
                    initial_pose=tuple(start),
                    sensor_pose=(cfg.mount.x, cfg.mount.y, 0.0))
    errors = []
    for t in image_times(scn.drive, cfg, scn.drive.duration):
        x, y, yaw = scn.drive.state(t)[:3]
        odom = odo.step((x, y, yaw)) if t > 0 else odo.pose.copy()
        ranges = renderer.ideal_scan_ranges((x, y, yaw), angles, k.max_depth)
        ranges[ranges < k.min_depth] = -np.inf
        scan = Scan(ranges=ranges.astype(np.float32), angle_min=float(lo),
                    angle_increment=float((hi - lo) / (len(angles) - 1)),
                    range_min=k.min_depth, range_max=k.max_depth,
                    stamp_ns=int(1e9 + t * 1e9))
        try:
            slam.process(tuple(odom), scan)
        except ValueError:
            continue
        errors.append(math.hypot(slam.pose[0] - x, slam.pose[1] - y))
    print(f'  {plan_path} {len(alterations)} alterations, {prior_mode} prior: mean position '
          f'error {np.mean(errors):.3f} m, max {np.max(errors):.3f} m over {len(errors)} scans',
          flush=True)
    return slam, float(np.mean(errors)), len(errors)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument('--particles', type=int, default=20)
    ap.add_argument('--seed', type=int, default=0)
    ap.add_argument('--rate', type=float, default=5.0, help='scans per second of drive')
    ap.add_argument('--pictures', type=Path, default=None,
                    help='write discrepancy_<building>.png pictures into this folder')
    ap.add_argument('--only', choices=sorted(BUILDINGS), default=None)
    args = ap.parse_args()
    dcfg = DiscrepancyConfig()
    tp = fp = found = expected = 0
    exact_regions = 0
    rows = []
    for name, (plan_path, alts_text) in BUILDINGS.items():
        if args.only and name != args.only:
            continue
        alts = parse_alterations(';'.join(alts_text))
        t0 = time.perf_counter()
        slam_alt, err_alt, n = run_slam(plan_path, alts, 'plan', args.particles, args.seed,
                                        args.rate)
        disc = analyse_map(slam_alt.map, dcfg)
        if args.pictures is not None:
            from prior_slam.cli.discrepancy import render_png

            m = slam_alt.map
            render_png(args.pictures / f'discrepancy_{name}.png', disc, m.logodds, m.l0,
                       title=f'{name}: the building differs from its drawing')
        want = changes(alts)
        matched: set[int] = set()
        hit = 0
        for kind, rect in want:
            ids = {i for i in region_hits(disc, rect)
                   if disc.regions[i - 1].kind == kind}
            hit += bool(ids)
            matched |= ids
        right = sum(1 for r in disc.regions if r.id in matched)
        tp += right
        fp += len(disc.regions) - right
        found += hit
        expected += len(want)
        slam_ok, err_ok, _ = run_slam(plan_path, [], 'plan', args.particles, args.seed,
                                      args.rate)
        disc_ok = analyse_map(slam_ok.map, dcfg)
        exact_regions += len(disc_ok.regions)
        _, err_uninf, _ = run_slam(plan_path, alts, 'uninformative', args.particles, args.seed,
                                   args.rate)
        secs = time.perf_counter() - t0
        rows.append((name, len(want), hit, len(disc.regions), right, len(disc_ok.regions),
                     err_ok, err_alt, err_uninf, n, secs))
        for r in disc.regions:
            print(f'  {name} region #{r.id} {r.kind:<11} {r.area:5.2f} m^2 at '
                  f'({r.centroid[0]:.2f}, {r.centroid[1]:.2f}) '
                  f'{"matches a change" if r.id in matched else "FALSE"}')
        for r in disc_ok.regions:
            print(f'  {name} exact-plan region #{r.id} {r.kind} {r.area:.2f} m^2 at '
                  f'({r.centroid[0]:.2f}, {r.centroid[1]:.2f})')
    print(f'\n{"building":<8} {"changes":>7} {"found":>5} {"regions":>7} {"right":>5} '
          f'{"exact-plan regions":>18} {"err exact":>9} {"err wrong":>9} {"err uninf":>9} '
          f'{"scans":>5} {"s":>5}')
    for r in rows:
        print(f'{r[0]:<8} {r[1]:>7} {r[2]:>5} {r[3]:>7} {r[4]:>5} {r[5]:>18} {r[6]:>9.3f} '
              f'{r[7]:>9.3f} {r[8]:>9.3f} {r[9]:>5} {r[10]:>5.0f}')
    recall = found / expected if expected else 0.0
    precision = tp / (tp + fp) if tp + fp else 0.0
    print(f'\nregion recall {recall:.2f} ({found}/{expected}), precision {precision:.2f} '
          f'({tp}/{tp + fp}); target >= 0.8 both: {"met" if min(recall, precision) >= 0.8 else "MISSED"}')
    print(f'regions with an exact plan: {exact_regions} (target 0: '
          f'{"met" if exact_regions == 0 else "MISSED"})')
    return 0


if __name__ == '__main__':
    sys.exit(main())
