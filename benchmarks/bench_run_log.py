"""Memory and time of what fastslam_node keeps per scan for the whole run.

Per processed scan the node keeps its trajectory row (t, x, y, yaw) and its place on the
particle lineage (FastSlam.anchor: update, odometry x, y, yaw). This script appends those rows
for a simulated run (30 scans/s for --minutes) into core.rowlog.RowLog, as the node does, and,
as the baseline in the same run, into lists of tuples, as the node did before. It prints the
memory each holds (tracemalloc), per scan and per minute at 30 Hz, and the time to turn the
trajectory into the (n, 4) array the node publishes and saves from (each map interval).

    .venv/bin/python benchmarks/bench_run_log.py [--minutes 60]
"""
from __future__ import annotations

import argparse
import time
import tracemalloc

import numpy as np

from prior_slam.core.rowlog import RowLog

RATE = 30.0


def _rows(n: int) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(0)
    return rng.normal(size=(n, 4)), rng.normal(size=(n, 3))


def with_lists(traj: np.ndarray, odom: np.ndarray) -> tuple[int, float]:
    tracemalloc.start()
    rows: list[tuple[float, ...]] = []
    anchors: list[tuple[int, tuple[float, ...]]] = []
    for k, (r, o) in enumerate(zip(traj.tolist(), odom.tolist(), strict=True)):
        rows.append((r[0], r[1], r[2], r[3]))
        anchors.append((k // 3, (o[0], o[1], o[2])))
    held = tracemalloc.get_traced_memory()[0]
    tracemalloc.stop()
    t0 = time.perf_counter()
    np.asarray(rows, dtype=np.float64).reshape(-1, 4)
    return held, time.perf_counter() - t0


def with_row_logs(traj: np.ndarray, odom: np.ndarray) -> tuple[int, float]:
    tracemalloc.start()
    rows, anchors = RowLog(4), RowLog(4)
    for k, (r, o) in enumerate(zip(traj.tolist(), odom.tolist(), strict=True)):
        rows.append((r[0], r[1], r[2], r[3]))
        anchors.append((float(k // 3), o[0], o[1], o[2]))
    held = tracemalloc.get_traced_memory()[0]
    tracemalloc.stop()
    t0 = time.perf_counter()
    rows.array()
    return held, time.perf_counter() - t0


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument('--minutes', type=float, default=60.0)
    args = ap.parse_args()
    n = int(args.minutes * 60 * RATE)
    traj, odom = _rows(n)
    print(f'{n} scans ({args.minutes:g} min at {RATE:g} Hz)')
    base_b, base_t = with_lists(traj, odom)
    new_b, new_t = with_row_logs(traj, odom)
    for name, b, t in (('lists of tuples (baseline)', base_b, base_t),
                       ('RowLog', new_b, new_t)):
        print(f'  {name:27s} {b / 2**20:8.1f} MiB held, {b / n:6.1f} B/scan, '
              f'{b / args.minutes / 2**20:6.2f} MiB/min; trajectory array {1000 * t:7.2f} ms')
    print(f'  ratio: memory {base_b / new_b:.1f}x less, array {base_t / max(new_t, 1e-9):.0f}x '
          f'faster')
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
