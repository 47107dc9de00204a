"""Depth -> scan speed: the core's frames/s on 640x480 images, and the node's latency over DDS.

Prints, for 16UC1 and 32FC1 640x480 Kinect-like frames and every reducer, the vectorised core's
frames per second on one core (target >= 2000) beside the plain per-pixel reference loop's
(measured on fewer frames), then the latency from image publish to scan receipt through a
depth_to_scan_node subprocess at 30 Hz over DDS: median, p99 and dropped frames (target:
none dropped, median under 5 ms).

The node part runs twice, each in fresh processes: with Fast DDS's default transports, and with
a shared-memory segment large enough for a whole 614 KB image (the XML profile that
the README gives). With the default 512 KiB segment, a 640x480 16UC1 image does not
fit, goes out as UDP fragments, and best-effort (sensor-data) delivery loses many of them.

    .venv/bin/python benchmarks/bench_depth.py [--seconds 1.0] [--node-frames 300]
"""
from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np

from prior_slam.rosenv import claim_domain_id, ensure_localhost_discovery

ensure_localhost_discovery()
os.environ['ROS_DOMAIN_ID'] = str(claim_domain_id())

from prior_slam.core.depth import (  # noqa: E402
    REDUCERS,
    DepthScanConfig,
    DepthToScan,
    Intrinsics,
    reference_depth_to_scan,
    to_metres,
)

SHM_PROFILE = """<?xml version="1.0" encoding="UTF-8"?>
<profiles xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">
  <transport_descriptors>
    <transport_descriptor>
      <transport_id>shm_large</transport_id>
      <type>SHM</type>
      <segment_size>16777216</segment_size>
      <maxMessageSize>4194304</maxMessageSize>
    </transport_descriptor>
  </transport_descriptors>
  <participant profile_name="large_shm" is_default_profile="true">
    <rtps>
      <userTransports><transport_id>shm_large</transport_id></userTransports>
      <useBuiltinTransports>true</useBuiltinTransports>
    </rtps>
  </participant>
</profiles>
"""

KINECT = Intrinsics(fx=525.0, fy=525.0, cx=319.5, cy=239.5, width=640, height=480)


def kinect_frames(n: int, seed: int = 0) -> list[np.ndarray]:
    """Walls at 0.8-4 m with 20 % holes, in millimetres."""
    rng = np.random.default_rng(seed)
    frames = []
    for _ in range(n):
        base = rng.uniform(800, 4000, size=(1, 640)) + rng.normal(0, 10, size=(480, 640))
        mm = np.clip(base, 0, 65535).astype(np.uint16)
        mm[rng.random(mm.shape) < 0.2] = 0
        frames.append(mm)
    return frames


def fps(fn, frames: list[np.ndarray], seconds: float) -> float:
    fn(frames[0])
    n = 0
    t0 = time.perf_counter()
    while True:
        for f in frames:
            fn(f)
        n += len(frames)
        dt = time.perf_counter() - t0
        if dt >= seconds:
            return n / dt


def bench_core(seconds: float) -> None:
    frames16 = kinect_frames(8)
    frames32 = [to_metres(f) for f in frames16]
    print('core, 640x480, one core (frames/s; target >= 2000)')
    print(f'{"reducer":8s} {"encoding":8s} {"vectorised":>11s} {"reference":>10s} {"ratio":>8s}'
          f'  target')
    for reducer in REDUCERS:
        cfg = DepthScanConfig(reducer=reducer)
        conv = DepthToScan(cfg, KINECT)
        for name, frames in (('16UC1', frames16), ('32FC1', frames32)):
            fast = fps(conv.convert, frames, seconds)
            t0 = time.perf_counter()
            for f in frames[:2]:
                reference_depth_to_scan(f, cfg, KINECT)
            slow = 2 / (time.perf_counter() - t0)
            print(f'{reducer:8s} {name:8s} {fast:11.0f} {slow:10.1f} {fast / slow:7.0f}x  '
                  f'{"met" if fast >= 2000 else "MISSED"}')


def bench_node(n_frames: int, label: str, rate: float = 30.0) -> None:
    import rclpy
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.node import Node
    from rclpy.qos import qos_profile_sensor_data
    from sensor_msgs.msg import CameraInfo, Image, LaserScan

    from prior_slam.conversions.image import camera_info_msg, depth_image_msg

    proc = subprocess.Popen(
        [sys.executable, '-m', 'prior_slam.nodes.depth_to_scan_node', '--ros-args',
         '--log-level', 'warn'], env=dict(os.environ))
    rclpy.init()
    node = Node('depth_bench_driver')
    received: dict[int, int] = {}
    node.create_subscription(LaserScan, 'scan', lambda m: received.__setitem__(
        m.header.stamp.sec * 1_000_000_000 + m.header.stamp.nanosec, time.time_ns()), 50)
    img_pub = node.create_publisher(Image, 'depth/image_raw', qos_profile_sensor_data)
    info_pub = node.create_publisher(CameraInfo, 'depth/camera_info', qos_profile_sensor_data)
    executor = SingleThreadedExecutor()
    executor.add_node(node)
    spinner = threading.Thread(target=executor.spin, daemon=True)
    spinner.start()
    msg = depth_image_msg(kinect_frames(1)[0], '16UC1', 0, 'camera_depth_optical_frame')
    info = camera_info_msg(KINECT, 0, 'camera_depth_optical_frame')
    try:
        deadline = time.monotonic() + 30.0
        while not received and time.monotonic() < deadline:  # warm-up: discovery + info
            info_pub.publish(info)
            ns = time.time_ns()
            msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(ns, 1_000_000_000)
            img_pub.publish(msg)
            time.sleep(0.05)
        if not received:
            print('node: no scan within 30 s of start-up')
            return
        time.sleep(0.2)
        received.clear()
        sent: dict[int, int] = {}
        period = 1.0 / rate
        t_next = time.monotonic()
        for i in range(n_frames):
            if i % 30 == 0:
                info_pub.publish(info)
            ns = time.time_ns()
            msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(ns, 1_000_000_000)
            img_pub.publish(msg)
            sent[ns] = ns
            t_next += period
            time.sleep(max(0.0, t_next - time.monotonic()))
        time.sleep(0.5)
        lat = np.array([(received[k] - k) / 1e6 for k in sent if k in received])
        dropped = len(sent) - lat.size
        med = float(np.median(lat)) if lat.size else float('nan')
        p99 = float(np.percentile(lat, 99)) if lat.size else float('nan')
        print(f'node over DDS ({label}), 640x480 16UC1 at {rate:g} Hz, {len(sent)} frames: median '
              f'{med:.2f} ms, p99 {p99:.2f} ms, dropped {dropped} (target: 0 dropped, median '
              f'< 5 ms: {"met" if dropped == 0 and med < 5.0 else "MISSED"})')
    finally:
        executor.shutdown()
        node.destroy_node()
        rclpy.try_shutdown()
        proc.terminate()
        try:
            proc.wait(timeout=10)
        except subprocess.TimeoutExpired:
            proc.kill()


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--seconds', type=float, default=1.0, help='per core measurement')
    parser.add_argument('--node-frames', type=int, default=300, help='frames sent to the node')
    parser.add_argument('--all-cores', action='store_true',
                        help='do not pin the core measurement to one CPU')
    parser.add_argument('--node-only', default=None, help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.node_only:
        bench_node(args.node_frames, args.node_only)
        return 0
    if not args.all_cores and hasattr(os, 'sched_setaffinity'):
        cpus = sorted(os.sched_getaffinity(0))
        os.sched_setaffinity(0, {cpus[-1]})
    bench_core(args.seconds)
    if hasattr(os, 'sched_setaffinity'):  # the node and its driver get every core again
        os.sched_setaffinity(0, set(range(os.cpu_count() or 1)))
    with tempfile.TemporaryDirectory() as tmp:
        profile = Path(tmp) / 'large_shm.xml'
        profile.write_text(SHM_PROFILE)
        for label, extra in (('Fast DDS default transports', {}),
                             ('16 MiB shared-memory segment',
                              {'FASTRTPS_DEFAULT_PROFILES_FILE': str(profile)})):
            env = {**os.environ, **extra}
            env.pop('ROS_DOMAIN_ID')  # each run claims its own domain
            subprocess.run([sys.executable, __file__, '--node-only', label, '--node-frames',
                            str(args.node_frames)], env=env, check=False)
    return 0


if __name__ == '__main__':
    sys.exit(main())
