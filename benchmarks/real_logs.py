"""Accuracy of `prior-slam slam` on real logs (prints figures; writes map pictures on request).

- Intel (910 scans, raw odometry): the logs are written as bags to a temporary directory, then
  `prior-slam slam` runs in a subprocess (wall time of the whole process is reported). Score:
  Kümmerle relations error over the relations whose two stamps are scans of the subset
  (stamps matched within 1 ms); GMapping's corrected poses of the same scans are scored on the
  same relations as the baseline, and raw odometry for scale.
- MIT CSAIL (1988 scans, raw odometry): ATE after SE(2) alignment against GMapping's corrected
  trajectory (406 scans), whose stamps are recovered by matching its range vectors against the
  raw log.
- TurtleBot 4 (real ROS 2 bag): map beside the robot-made map of the same floor.

Every run's figures go to out/real_logs.json (``--json`` to change it) for the results report:
per run the accuracy, the wall time of the whole `prior-slam slam` process, its peak RSS, the
core time and the machine's load average. numpy runs on one thread (OMP_NUM_THREADS=1).

Usage: .venv/bin/python benchmarks/real_logs.py [--only intel,csail,turtlebot] [--images DIR]
       [--particles N] [--seeds 0,1,2] [--csail-seeds 0,1,2,3,4,5] [--map-mode M]
       [--config FILE] [--json PATH]
"""
from __future__ import annotations

import argparse
import gzip
import json
import math
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from prior_slam.conversions.family import ROSBAGS, header  # noqa: E402
from prior_slam.conversions.pose import fill_pose  # noqa: E402
from prior_slam.core.trajectory_metrics import (absolute_trajectory_error,  # noqa: E402
                                                relations_error)
from prior_slam.io.bag import BagWriter  # noqa: E402
from prior_slam.io.carmen import read_carmen  # noqa: E402
from prior_slam.io.trajectory import read_relations, read_tum  # noqa: E402

DATASETS = Path(os.environ.get('PRIOR_SLAM_DATASETS', REPO.parent / 'shared' / 'datasets'))
INTEL = DATASETS / 'carmen_intel_910scan_odom_and_corrected_json'
# The SICK LMS's maximum reading; CARMEN logs mark "no return" with 81.83 / 81.91 m.
LMS_RANGE_MAX = 50.0


def write_laser_bag(path: Path, records: list[tuple[float, np.ndarray, float, float,
                                                    tuple[float, float, float]]],
                    range_max: float, frame: str = 'base_laser') -> None:
    """A bag with /scan and /odom from (stamp s, ranges, angle_min, increment, odom pose)."""
    with BagWriter(path, compress=False) as bag:
        bag.add_topic('/scan', 'sensor_msgs/msg/LaserScan')
        bag.add_topic('/odom', 'nav_msgs/msg/Odometry')
        for stamp, ranges, a0, inc, odom in records:
            ns = int(round(stamp * 1e9))
            r = np.asarray(ranges, dtype=np.float32).copy()
            r[r > range_max] = np.inf
            scan = ROSBAGS.new('sensor_msgs/msg/LaserScan', header=header(ROSBAGS, ns, frame),
                               angle_min=a0, angle_max=a0 + inc * (len(r) - 1),
                               angle_increment=inc, range_min=0.0, range_max=range_max,
                               ranges=r, intensities=np.zeros(0, np.float32))
            od = ROSBAGS.new('nav_msgs/msg/Odometry', header=header(ROSBAGS, ns, 'odom'),
                             child_frame_id='base_link')
            fill_pose(od.pose.pose, *odom)
            bag.write('/odom', ns, od)
            bag.write('/scan', ns, scan)


RESULTS: dict = {'runs': []}


def run_cli(bag: Path, out: Path, extra: list[str]) -> tuple[float, dict]:
    """Run `prior-slam slam` in its own process; (wall s, metrics) with peak RSS and load."""
    cmd = [str(REPO / '.venv' / 'bin' / 'prior-slam'), 'slam', str(bag), '-o', str(out),
           '--no-progress', '--force', *extra]
    env = dict(os.environ, OMP_NUM_THREADS='1', OPENBLAS_NUM_THREADS='1')
    load = os.getloadavg()[0]
    t0 = time.perf_counter()
    proc = subprocess.Popen(cmd, env=env)
    _, status, usage = os.wait4(proc.pid, 0)
    wall = time.perf_counter() - t0
    if os.waitstatus_to_exitcode(status) != 0:
        raise subprocess.CalledProcessError(os.waitstatus_to_exitcode(status), cmd)
    metrics = json.loads((out / 'metrics.json').read_text())
    metrics['wall_seconds'] = round(wall, 2)
    metrics['peak_rss_mib'] = round(usage.ru_maxrss / 1024.0, 1)   # Linux: KiB
    metrics['load_average'] = round(load, 2)
    return wall, metrics


def _seed_of(extra: list[str]) -> int:
    return int(extra[extra.index('--seed') + 1]) if '--seed' in extra else 0


def intel(tmp: Path, extra: list[str], images: Path | None) -> None:
    raw = json.load(gzip.open(INTEL / 'intel_gfs.json.gz'))['map']
    corr = json.load(gzip.open(INTEL / 'intel_corrected_log.json.gz'))['map']
    keys = sorted(raw, key=float)
    recs = [(float(k), np.array(raw[k]['range']), -math.pi / 2, math.pi / 180,
             (raw[k]['x'], raw[k]['y'], raw[k]['theta'])) for k in keys]
    bag = tmp / 'intel_bag'
    if not bag.exists():
        write_laser_bag(bag, recs, LMS_RANGE_MAX)
    wall, metrics = run_cli(bag, tmp / 'intel_out', extra)
    est = read_tum(tmp / 'intel_out' / 'trajectory.tum')
    rel = read_relations(DATASETS / 'carmen_slam_benchmark_relations' / 'intel.relations')
    stamps = np.array([float(k) for k in keys])

    def covered(t: np.ndarray) -> np.ndarray:
        i = np.clip(np.searchsorted(stamps, t), 1, len(stamps) - 1)
        return np.minimum(np.abs(stamps[i] - t), np.abs(stamps[i - 1] - t)) < 1e-3

    rel = rel[covered(rel[:, 0]) & covered(rel[:, 1])]
    gm = np.array([(float(k), corr[k]['x'], corr[k]['y'], corr[k]['theta']) for k in keys])
    od = np.array([(float(k), raw[k]['x'], raw[k]['y'], raw[k]['theta']) for k in keys])
    print(f'Intel: {len(keys)} scans, {len(rel)} relations with both stamps in the subset, '
          f'seed {_seed_of(extra)}')
    scores = {}
    for name, traj in (('prior-slam', est), ('GMapping (published)', gm), ('raw odometry', od)):
        e = relations_error(traj, rel, tolerance=1e-3)
        scores[name] = {'trans_mean_m': e.trans_mean, 'trans_std_m': e.trans_std,
                        'trans_max_m': e.trans_max, 'rot_mean_deg': e.rot_mean_deg,
                        'rot_std_deg': e.rot_std_deg, 'relations': e.used}
        print(f'  {name:22s} trans {e.trans_mean:.4f} +- {e.trans_std:.4f} m '
              f'(max {e.trans_max:.3f}), rot {e.rot_mean_deg:.3f} +- {e.rot_std_deg:.3f} deg, '
              f'{e.used} relations')
    print(f'  wall time of `prior-slam slam` (whole process): {wall:.1f} s, peak RSS '
          f'{metrics["peak_rss_mib"]:.0f} MiB; core {metrics["core_seconds"]:.1f} s, '
          f'{metrics["updates"]} updates, {metrics["ms_per_update"]:.1f} ms per update, '
          f'{metrics["particles"]} particles (load average {metrics["load_average"]:.1f})')
    RESULTS['runs'].append({'log': 'intel', 'seed': _seed_of(extra), 'relations': scores,
                            'target': {'trans_mean_m': 0.035, 'rot_mean_deg': 1.0,
                                       'wall_seconds': 58.0},
                            'metrics': metrics})
    if images:
        _picture(tmp / 'intel_out' / 'map.png', images / 'slam_intel.png')


def csail(tmp: Path, extra: list[str], images: Path | None) -> None:
    log = read_carmen(DATASETS / 'carmen_mit_csail_raw' / 'mit-csail.clf')
    recs = [(s.stamp, s.ranges, s.angle_min, s.angle_increment, s.odometry) for s in log.scans]
    ref_log = read_carmen(DATASETS / 'carmen_corrected_logs_radish' / 'csail-corrected.log.gz')
    # recover the corrected scans' stamps: each matches one raw scan's range vector exactly
    raw_r = np.array([np.nan_to_num(s.ranges, posinf=99.0) for s in log.scans])
    ref = []
    for s in ref_log.scans:
        r = np.nan_to_num(s.ranges, posinf=99.0)
        d = np.abs(raw_r - r[None, :]).max(axis=1)
        i = int(np.argmin(d))
        if d[i] < 0.011:
            ref.append((log.scans[i].stamp, *s.laser_pose))
    ref = np.array(sorted(ref))
    bag = tmp / 'csail_bag'
    if not bag.exists():
        write_laser_bag(bag, recs, LMS_RANGE_MAX)
    wall, metrics = run_cli(bag, tmp / 'csail_out', extra)
    est = read_tum(tmp / 'csail_out' / 'trajectory.tum')
    e = absolute_trajectory_error(est, ref, align=True, tolerance=1e-3)
    od = np.array([(s.stamp, *s.odometry) for s in log.scans])
    eo = absolute_trajectory_error(od, ref, align=True, tolerance=1e-3)
    print(f'MIT CSAIL: {len(log.scans)} scans, reference {len(ref)} poses (of '
          f'{len(ref_log.scans)} corrected scans matched by ranges)')
    print(f'  prior-slam   ATE rmse {e.rmse:.3f} m, mean {e.mean:.3f}, max {e.max:.3f}, '
          f'rot rmse {e.rot_rmse_deg:.2f} deg')
    print(f'  raw odometry ATE rmse {eo.rmse:.3f} m')
    print(f'  wall time {wall:.1f} s, peak RSS {metrics["peak_rss_mib"]:.0f} MiB; '
          f'{metrics["updates"]} updates, {metrics["ms_per_update"]:.1f} ms per update '
          f'(load average {metrics["load_average"]:.1f})')
    RESULTS['runs'].append({'log': 'csail', 'seed': _seed_of(extra),
                            'ate': {'prior-slam': e.as_dict(), 'raw odometry': eo.as_dict()},
                            'reference_poses': int(len(ref)), 'target': {'ate_rmse_m': 0.15},
                            'metrics': metrics})
    if images:
        _picture(tmp / 'csail_out' / 'map.png', images / 'slam_csail.png')


def turtlebot(tmp: Path, extra: list[str], images: Path | None) -> None:
    root = DATASETS / 'ros2_bag_turtlebot4_olin_mac'
    bag = root / 'bags' / 'macfirst_floor_take_2'
    wall, metrics = run_cli(bag, tmp / 'tb4_out', extra)
    print(f'TurtleBot 4: {metrics["scans"]} scans, {metrics["updates"]} updates, '
          f'{wall:.1f} s, sensor pose {metrics["sensor_pose"]} ({metrics["sensor_pose_source"]})')
    RESULTS['runs'].append({'log': 'turtlebot4', 'seed': _seed_of(extra), 'metrics': metrics})
    if images:
        import cv2
        ours = cv2.imread(str(tmp / 'tb4_out' / 'map.png'), cv2.IMREAD_GRAYSCALE)
        theirs = cv2.imread(str(root / 'maps' / 'mac_1st_floor_final.pgm'),
                            cv2.IMREAD_GRAYSCALE)
        # bring theirs (0.03 m) to our resolution before putting them side by side
        scale = 0.03 / metrics['resolution']
        theirs = cv2.resize(theirs, None, fx=scale, fy=scale, interpolation=cv2.INTER_AREA)
        h = max(ours.shape[0], theirs.shape[0])
        pad = [np.pad(im, ((0, h - im.shape[0]), (0, 10)), constant_values=255)
               for im in (ours, theirs)]
        images.mkdir(parents=True, exist_ok=True)
        cv2.imwrite(str(images / 'slam_turtlebot4.png'), np.hstack(pad))


def _picture(src: Path, dst: Path) -> None:
    import cv2
    img = cv2.imread(str(src), cv2.IMREAD_GRAYSCALE)
    occupied = img < 250
    ys, xs = np.nonzero(img != 205)
    if len(ys):
        img = img[max(ys.min() - 10, 0):ys.max() + 10, max(xs.min() - 10, 0):xs.max() + 10]
    del occupied
    dst.parent.mkdir(parents=True, exist_ok=True)
    cv2.imwrite(str(dst), img)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--only', default='intel,csail,turtlebot')
    parser.add_argument('--images', type=Path, help='write map pictures here (docs/images)')
    parser.add_argument('--particles', type=int)
    parser.add_argument('--seeds', default='0', help='comma-separated seeds, one run each')
    parser.add_argument('--csail-seeds', help='seeds for MIT CSAIL only (default: --seeds)')
    parser.add_argument('--map-mode')
    parser.add_argument('--config', type=Path, help='a fastslam parameter file for every run')
    parser.add_argument('--json', type=Path, default=REPO / 'out' / 'real_logs.json')
    args = parser.parse_args()
    if not (DATASETS / 'README.md').is_file():
        print(f'datasets not found at {DATASETS}; set PRIOR_SLAM_DATASETS', file=sys.stderr)
        return 2
    extra: list[str] = []
    if args.particles:
        extra += ['--particles', str(args.particles)]
    if args.map_mode:
        extra += ['--map-mode', args.map_mode]
    if args.config:
        extra += ['--config', str(args.config.resolve())]
    RESULTS.update({'cpu_count': os.cpu_count(), 'omp_num_threads': 1,
                    'load_average_start': list(os.getloadavg())})
    with tempfile.TemporaryDirectory(prefix='prior_slam_real_') as d:
        tmp = Path(d)
        for name in args.only.split(','):
            seeds = args.csail_seeds if name == 'csail' and args.csail_seeds else args.seeds
            for i, seed in enumerate(int(v) for v in seeds.split(',')):
                # pictures from the first seed only
                {'intel': intel, 'csail': csail, 'turtlebot': turtlebot}[name](
                    tmp, extra + ['--seed', str(seed)], args.images if i == 0 else None)
    from prior_slam.io.atomic import write_text_atomic
    args.json.parent.mkdir(parents=True, exist_ok=True)
    write_text_atomic(args.json, json.dumps(RESULTS, indent=2) + '\n')
    print(f'figures written to {args.json}')
    return 0


if __name__ == '__main__':
    sys.exit(main())
