"""Speed of the FastSLAM core: time per update (median, p95) and per-particle map memory.

A synthetic 20 m x 16 m floor (walls, pillars) is scanned along a loop by a 180 deg laser
whose beam count varies; ``beams`` and ``scanmatch_beams`` are both set to that count. Each
configuration runs ``--updates`` filter updates after a warm-up; per_particle mode also
reports the bytes held by map patches against one dense map copy per particle as the run
grows. numpy runs on one thread (OMP_NUM_THREADS=1 is set before it loads). Both wall time and
the process's CPU time per update are printed, with the load average beside them: on a machine
other jobs share, CPU time is the fairer figure.

Usage: .venv/bin/python benchmarks/bench_fastslam.py [--particles 30,100,300]
       [--beams 60,180,640] [--modes shared,per_particle] [--updates 30]
"""
from __future__ import annotations

import argparse
import math
import os
import sys
import time
from pathlib import Path

os.environ.setdefault('OMP_NUM_THREADS', '1')
os.environ.setdefault('OPENBLAS_NUM_THREADS', '1')

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from prior_slam.core.fastslam import FastSlam, FastSlamConfig  # noqa: E402
from prior_slam.core.grid import GridSpec, cast_rays  # noqa: E402
from prior_slam.core.scan import Scan  # noqa: E402

WORLD = GridSpec(0.05, 400, 320, -10.0, -8.0)


def world() -> np.ndarray:
    occ = np.zeros(WORLD.shape, dtype=bool)
    occ[:2, :] = occ[-2:, :] = occ[:, :2] = occ[:, -2:] = True
    for r, c in ((60, 80), (200, 300), (250, 120), (100, 300)):
        occ[r:r + 20, c:c + 20] = True
    occ[160:162, 140:200] = True
    return occ


def run(particles: int, beams: int, mode: str, updates: int, occ: np.ndarray) -> None:
    n = updates + 5
    t = np.linspace(0, 2 * math.pi, n)
    path = np.column_stack([4 * np.cos(t), 3.5 * np.sin(t), t + math.pi / 2])
    angles = np.linspace(-math.pi / 2, math.pi / 2, beams)
    scans = [Scan(cast_rays(occ, WORLD, p[0], p[1], p[2] + angles, 15.0).astype(np.float32),
                  float(angles[0]), float(angles[1] - angles[0]), 0.05, 15.0,
                  stamp_ns=k + 1) for k, p in enumerate(path)]
    cfg = FastSlamConfig(particles=particles, beams=beams, scanmatch_beams=beams,
                         map_mode=mode, minimum_travel_distance=0.0,
                         minimum_travel_heading=0.0)
    slam = FastSlam(cfg, initial_pose=tuple(path[0]))
    times = []
    cpu = []
    memory = []
    for k, (pose, scan) in enumerate(zip(path, scans)):
        t0 = time.perf_counter()
        c0 = time.process_time()
        slam.process(tuple(pose), scan)
        dt = time.perf_counter() - t0
        dc = time.process_time() - c0
        if k >= 5:
            times.append(dt * 1000.0)
            cpu.append(dc * 1000.0)
        if mode == 'per_particle' and k in (5, n // 4, n // 2, 3 * n // 4, n - 1):
            # map and likelihood-field patches against a dense map and field per particle
            grids, field = slam._grids, slam._pfield
            memory.append((k, (grids.patch_bytes() + field.patch_bytes()) / particles / 1024.0,
                           2 * grids.full_copy_bytes() / particles / 1024.0))
    ms = np.array(times)
    cs = np.array(cpu)
    line = (f'{mode:12s} particles {particles:4d} beams {beams:4d}: wall median '
            f'{np.median(ms):7.1f} ms, p95 {np.percentile(ms, 95):7.1f} ms; cpu median '
            f'{np.median(cs):7.1f} ms, p95 {np.percentile(cs, 95):7.1f} ms per update '
            f'(load {os.getloadavg()[0]:.1f})')
    if memory:
        line += '; map+field KiB/particle (update: patches vs full copies) ' + ', '.join(
            f'{k}: {a:.0f} vs {b:.0f}' for k, a, b in memory)
    print(line, flush=True)


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument('--particles', default='30,100,300')
    p.add_argument('--beams', default='60,180,640')
    p.add_argument('--modes', default='shared,per_particle')
    p.add_argument('--updates', type=int, default=30)
    a = p.parse_args()
    occ = world()
    print(f'FastSLAM core, one process, OMP_NUM_THREADS={os.environ["OMP_NUM_THREADS"]}, '
          f'{os.cpu_count()} cores, load average {os.getloadavg()[0]:.1f} at start')
    for mode in a.modes.split(','):
        for n in (int(v) for v in a.particles.split(',')):
            for b in (int(v) for v in a.beams.split(',')):
                run(n, b, mode, a.updates, occ)
    return 0


if __name__ == '__main__':
    sys.exit(main())
