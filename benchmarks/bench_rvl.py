"""RVL (compressedDepth rvl) decoding time per 640x480 frame (target: under 5 ms, noisy or not).

Frames: the real TUM RGB-D depth frame (../shared/datasets/tum_rgbd_single_frame_open3d, when
present; 19 % holes in large patches, so about 1500 runs), a noisy Kinect-like frame (walls at
0.8-4 m, 20 % scattered holes: about 50 000 runs, one per hole), a frame of single valid pixels
between single holes (the most runs a frame can have) and an all-invalid frame. For each, the
median milliseconds per frame (wall clock and the thread's CPU time) of core.depth.rvl_decode
beside the plain per-run loop it replaced, reference_rvl_decode (the baseline, measured in the
same run on fewer frames), their CPU-time ratio, and whether the two gave the same image. The
target is judged on wall time.

    .venv/bin/python benchmarks/bench_rvl.py [--repeat 30] [--all-cores]
"""
from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

import cv2
import numpy as np

from prior_slam.core.depth import reference_rvl_decode, rvl_decode, rvl_encode

REPO = Path(__file__).resolve().parents[1]
TUM = Path(os.environ.get('PRIOR_SLAM_DATASETS', REPO.parent / 'shared' / 'datasets'),
           'tum_rgbd_single_frame_open3d', 'TUM_depth.png')
TARGET_MS = 5.0


def frames() -> list[tuple[str, np.ndarray]]:
    rng = np.random.default_rng(0)
    out = []
    if TUM.is_file():
        out.append(('TUM frame (real)', cv2.imread(str(TUM), cv2.IMREAD_UNCHANGED)))
    base = rng.uniform(800, 4000, size=(1, 640)) + rng.normal(0, 10, size=(480, 640))
    noisy = np.clip(base, 0, 65535).astype(np.uint16)
    noisy[rng.random(noisy.shape) < 0.2] = 0
    out.append(('noisy, 20 % holes', noisy))
    every_other = np.zeros((480, 640), np.uint16)
    every_other.reshape(-1)[1::2] = rng.integers(1, 65536, size=every_other.size // 2)
    out.append(('every other pixel', every_other))
    out.append(('all invalid', np.zeros((480, 640), np.uint16)))
    return out


def median_ms(fn, data: bytes, repeat: int) -> tuple[float, float]:
    """Median (wall, CPU) milliseconds of ``fn(data)``: on a shared machine the CPU time of the
    thread is the steadier figure (it leaves out the time other jobs held the core)."""
    fn(data)
    wall, cpu = [], []
    for _ in range(repeat):
        t0, c0 = time.perf_counter(), time.thread_time()
        fn(data)
        cpu.append(time.thread_time() - c0)
        wall.append(time.perf_counter() - t0)
    return float(np.median(wall)) * 1e3, float(np.median(cpu)) * 1e3


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--repeat', type=int, default=30, help='frames timed per decoder call')
    parser.add_argument('--all-cores', action='store_true', help='do not pin to one CPU')
    args = parser.parse_args()
    if not args.all_cores and hasattr(os, 'sched_setaffinity'):
        os.sched_setaffinity(0, {sorted(os.sched_getaffinity(0))[-1]})
    print(f'RVL decoding, ms per frame, median wall / CPU time (target < {TARGET_MS:g} ms)')
    print(f'{"frame":20s} {"bytes":>7s} {"vectorised":>13s} {"loop":>13s} {"ratio":>6s}  '
          f'same  target')
    for name, img in frames():
        data = rvl_encode(img)
        same = np.array_equal(rvl_decode(data), reference_rvl_decode(data))
        fast, fast_cpu = median_ms(rvl_decode, data, args.repeat)
        slow, slow_cpu = median_ms(reference_rvl_decode, data, max(3, args.repeat // 10))
        print(f'{name:20s} {len(data):7d} {fast:6.2f} /{fast_cpu:6.2f} {slow:6.1f} /'
              f'{slow_cpu:6.1f} {slow_cpu / fast_cpu:5.0f}x  {"yes " if same else "NO  "}  '
              f'{"met" if fast < TARGET_MS else "MISSED"}')
    return 0


if __name__ == '__main__':
    sys.exit(main())
