"""Soak: replay a bundled bag in a loop at a high rate through the nodes; print RSS and latency.

The nodes run as `prior-slam bringup` starts them (prior_map_node, depth_to_scan_node,
fastslam_node, without use_sim_time). This script is the player: it reads the bag once and
publishes its depth images, camera info and odometry again and again, each loop's stamps
shifted past the previous loop's, so the filter keeps working instead of dropping "old" data.
At every loop start it re-sends the pose the filter estimated at the first scan as
/initialpose (the robot is carried back to where it started, as a looped recording implies),
so the map covers the same building every loop: memory must level off, not grow with scans.

Every --interval seconds it prints, per node, the resident memory (VmRSS) and, for the
filter, the poses received and the update latency (depth image published -> pose with that
stamp received, median and 95th percentile). Usage:

    .venv/bin/python benchmarks/soak.py --minutes 3 --rate 5
"""
from __future__ import annotations

import argparse
import os
import signal
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path
from typing import Any

import numpy as np

REPO = Path(__file__).resolve().parents[1]
TOPICS = ('/camera/depth/image_raw', '/camera/depth/camera_info', '/odom')


def rss_mb(pid: int) -> float:
    try:
        for line in Path(f'/proc/{pid}/status').read_text().splitlines():
            if line.startswith('VmRSS:'):
                return int(line.split()[1]) / 1024.0
    except OSError:
        pass
    return float('nan')


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument('--bag', default=str(REPO / 'bags' / 'arena_3pp'))
    ap.add_argument('--minutes', type=float, default=3.0)
    ap.add_argument('--rate', type=float, default=5.0, help='playback speed factor')
    ap.add_argument('--interval', type=float, default=15.0, help='s between reports')
    ap.add_argument('--particles', type=int, default=30)
    args = ap.parse_args()

    from prior_slam.player import ensure_large_data_transport
    from prior_slam.rosenv import claim_domain_id, ensure_localhost_discovery

    ensure_localhost_discovery()
    os.environ['ROS_DOMAIN_ID'] = str(claim_domain_id())
    ensure_large_data_transport(os.environ)  # type: ignore[arg-type]

    import rclpy
    from geometry_msgs.msg import PoseWithCovarianceStamped
    from nav_msgs.msg import Odometry
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.node import Node
    from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
    from rclpy.serialization import deserialize_message
    from sensor_msgs.msg import CameraInfo, Image

    from prior_slam.bringup import BringupChoices, config_dir, plan_bringup
    from prior_slam.io.bag import BagReader

    types = {'/camera/depth/image_raw': Image, '/camera/depth/camera_info': CameraInfo,
             '/odom': Odometry}
    with BagReader(args.bag) as reader:
        reader.require_topics(TOPICS)
        msgs = [(conn.topic, t, deserialize_message(bytes(raw), types[conn.topic]))
                for conn, t, raw in reader.raw(TOPICS)]
        t0, t1 = reader.start_time, reader.end_time
    span = t1 - t0 + 1_000_000_000
    scans_per_loop = sum(1 for m in msgs if m[0] == TOPICS[0])

    out = Path(tempfile.mkdtemp(prefix='prior_slam_soak_'))
    specs, _ = plan_bringup(config_dir() / 'bringup.yaml',
                            BringupChoices(output_dir=str(out / 'map'),
                                           sets=[f'fastslam_node.particles={args.particles}']))
    procs: dict[str, subprocess.Popen[bytes]] = {}
    for spec in specs:
        procs[spec.name] = subprocess.Popen(spec.command(), env=dict(os.environ),
                                            stdout=subprocess.DEVNULL,
                                            stderr=open(out / f'{spec.name}.log', 'wb'))

    rclpy.init()
    node = Node('soak_player')
    latched = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                         durability=DurabilityPolicy.TRANSIENT_LOCAL)
    pubs = {topic: node.create_publisher(cls, topic, 10) for topic, cls in types.items()}
    init_pub = node.create_publisher(PoseWithCovarianceStamped, '/initialpose', 10)
    sent: dict[int, float] = {}
    latencies: list[float] = []
    first_pose: list[Any] = []
    received = [0]

    def on_pose(msg: Any) -> None:
        stamp = msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec
        t = sent.pop(stamp, None)
        if t is not None:
            latencies.append(time.monotonic() - t)
        received[0] += 1
        if not first_pose:
            first_pose.append(msg)

    node.create_subscription(PoseWithCovarianceStamped, '/pose', on_pose, latched)
    ex = SingleThreadedExecutor()
    ex.add_node(node)
    spin = threading.Thread(target=ex.spin, daemon=True)
    spin.start()

    print(f'soak: {args.bag} ({scans_per_loop} depth images per loop) at rate {args.rate:g} '
          f'for {args.minutes:g} min; logs in {out}', flush=True)
    time.sleep(5.0)  # let the nodes start and the prior latch (a fixed warm-up, not a sync)
    names = [s.name for s in specs]
    print('  t[s]  loop  scans_sent  poses  lat_med[ms]  lat_p95[ms]  '
          + '  '.join(f'{n}[MB]' for n in names), flush=True)
    rows: list[tuple[float, int, float]] = []
    start = time.monotonic()
    end = start + args.minutes * 60.0
    next_report = start + args.interval
    loop = 0
    scans_sent = 0
    try:
        while time.monotonic() < end:
            if loop > 0 and first_pose:
                reset = first_pose[0]
                reset.header.stamp.sec, reset.header.stamp.nanosec = 0, 0
                init_pub.publish(reset)
            wall0 = time.monotonic()
            shift = loop * span
            for topic, t, msg in msgs:
                deadline = wall0 + (t - t0) / 1e9 / args.rate
                while (now := time.monotonic()) < deadline:
                    time.sleep(min(0.01, deadline - now))
                base = msg.header.stamp
                orig = base.sec * 1_000_000_000 + base.nanosec
                new = orig + shift
                base.sec, base.nanosec = divmod(new, 1_000_000_000)
                if topic == TOPICS[0]:
                    sent[new] = time.monotonic()
                    scans_sent += 1
                pubs[topic].publish(msg)
                base.sec, base.nanosec = divmod(orig, 1_000_000_000)
                if time.monotonic() >= next_report:
                    next_report += args.interval
                    el = time.monotonic() - start
                    lat = np.asarray(latencies[-200:]) * 1e3
                    med = float(np.median(lat)) if lat.size else float('nan')
                    p95 = float(np.percentile(lat, 95)) if lat.size else float('nan')
                    mem = [rss_mb(procs[n].pid) for n in names]
                    rows.append((el, received[0], mem[names.index('fastslam_node')]))
                    print(f'{el:6.0f}  {loop:4d}  {scans_sent:10d}  {received[0]:5d}  '
                          f'{med:11.1f}  {p95:11.1f}  '
                          + '  '.join(f'{m:{len(n) + 4}.1f}' for n, m in zip(names, mem)),
                          flush=True)
                if time.monotonic() >= end:
                    break
            loop += 1
    finally:
        for p in procs.values():
            p.send_signal(signal.SIGINT)
        for p in procs.values():
            try:
                p.wait(30)
            except subprocess.TimeoutExpired:
                p.kill()
        ex.shutdown()
        spin.join(5.0)
        node.destroy_node()
        rclpy.try_shutdown()
    if len(rows) >= 4:
        half = len(rows) // 2
        (ta, pa, ma), (tb, pb, mb) = rows[half], rows[-1]
        growth = (mb - ma) / max(pb - pa, 1) * 1000.0
        print(f'fastslam_node RSS {rows[0][2]:.1f} MB at {rows[0][0]:.0f} s, {ma:.1f} MB at '
              f'{ta:.0f} s, {mb:.1f} MB at {tb:.0f} s: {growth:+.2f} MB per 1000 poses over '
              f'the second half ({pb - pa} poses)')
    return 0


if __name__ == '__main__':
    sys.exit(main())
