"""Simulator speed: per-frame times of the depth renderer, the Kinect model and the whole frame.

For the arena and office plans (config/plans/), with a level camera and one tilted down by
``--tilt`` degrees, on poses taken along the plan's seeded room tour, prints the median and p95
per-frame CPU time of:

- render: :meth:`DepthRenderer.render` (exact geometry) beside ``reference_render`` (the
  original fan-of-rays renderer kept in the module);
- kinect: :func:`kinect_measure` beside ``reference_kinect_measure``;
- frame: render + Kinect model + the Image and CameraInfo messages serialised to CDR, as
  ``prior-slam simulate`` does per depth image (target: well under 30 ms level and tilted);

each with the speed-up ratio measured in the same run, then the wall time of
``prior-slam simulate config/plans/arena.yaml --tour --readings-per-pose 1`` in a fresh process,
beside the same command run with the reference renderer and Kinect model put back (the
``--baseline`` path of this script).

With ``--mlstruct FLOOR_ID`` it also times a whole simulation of one MLSTRUCT-FP floor from
../shared/datasets (plan YAML written to a temporary directory: resolution 1/scale, origin
[0, -height/scale, 0]) with a short tour, and reports where the time goes (prepare vs frames).

    .venv/bin/python benchmarks/bench_sim.py [--frames 30] [--baseline-frames 8] [--tilt 10]
        [--skip-cli] [--mlstruct 302] [--mlstruct-duration 20]

The machine is shared: figures are noisy; the ratios (measured in the same run) are steadier.
"""
from __future__ import annotations

import argparse
import json
import math
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any, Callable

import numpy as np

from prior_slam.rosenv import claim_domain_id, ensure_localhost_discovery

ensure_localhost_discovery()
os.environ.setdefault('ROS_DOMAIN_ID', str(claim_domain_id()))

from prior_slam.conversions.family import ROSBAGS  # noqa: E402
from prior_slam.conversions.image import camera_info_msg, depth_image_msg  # noqa: E402
from prior_slam.core import sim_sensors  # noqa: E402
from prior_slam.core.depth import Intrinsics  # noqa: E402
from prior_slam.core.sim_sensors import DepthRenderer, KinectModel, Mount  # noqa: E402
from prior_slam.io.bag import typestore  # noqa: E402
from prior_slam.sim_record import SimConfig, prepare  # noqa: E402

REPO = Path(__file__).resolve().parents[1]
PLANS = ('arena', 'office')
DATASETS = Path(os.environ.get('PRIOR_SLAM_DATASETS', REPO.parent / 'shared' / 'datasets'))


def percentiles(times: list[float]) -> tuple[float, float]:
    """(median, p95) in milliseconds."""
    a = np.asarray(times) * 1000.0
    return float(np.median(a)), float(np.percentile(a, 95))


def timed(fn: Callable[[Any], Any], items: list[Any]) -> list[float]:
    out = []
    for item in items:
        t0 = time.process_time()
        fn(item)
        out.append(time.process_time() - t0)
    return out


def tour_poses(plan: Path, n: int) -> tuple[Any, list[tuple[float, float, float]]]:
    """The plan's world and ``n`` poses spread along its seeded tour."""
    scn = prepare(plan, SimConfig(seed=1, readings_per_pose=1))
    ts = np.linspace(0.0, scn.drive.duration, n + 2)[1:-1]
    return scn.world_with_clutter, [tuple(scn.drive.state(float(t))[:3]) for t in ts]


def encoder(model: KinectModel) -> Callable[[np.ndarray], None]:
    intr = Intrinsics(fx=model.fx, fy=model.fy, cx=model.cx, cy=model.cy, width=model.width,
                      height=model.height)
    store = typestore()

    def encode(mm: np.ndarray) -> None:
        stamp = 1_700_000_000_000_000_000
        info = camera_info_msg(intr, stamp, 'camera_depth_optical_frame', ROSBAGS)
        img = depth_image_msg(mm, '16UC1', stamp, 'camera_depth_optical_frame', ROSBAGS)
        store.serialize_cdr(info, 'sensor_msgs/msg/CameraInfo')
        store.serialize_cdr(img, 'sensor_msgs/msg/Image')

    return encode


def row(label: str, new: list[float], ref: list[float]) -> None:
    nm, np95 = percentiles(new)
    rm, rp95 = percentiles(ref)
    print(f'  {label:<8} optimised median {nm:7.2f} ms  p95 {np95:7.2f} ms   reference median '
          f'{rm:7.1f} ms  p95 {rp95:7.1f} ms   speed-up x{rm / max(nm, 1e-9):.1f}')


def bench_frames(frames: int, baseline_frames: int, tilt_deg: float) -> None:
    model = KinectModel()
    encode = encoder(model)
    print(f'per-frame CPU time, {model.width}x{model.height}, {frames} poses along each tour '
          f'({baseline_frames} for the reference)')
    for name in PLANS:
        world, poses = tour_poses(REPO / 'config' / 'plans' / f'{name}.yaml', frames)
        few = poses[:: max(1, len(poses) // baseline_frames)][:baseline_frames]
        for tilt in (0.0, tilt_deg):
            renderer = DepthRenderer(world, model, Mount(tilt=math.radians(tilt)))
            renderer.render(poses[0])                           # warm caches
            print(f'{name}, camera tilt {tilt:g} deg:')
            depths = [renderer.render(p) for p in few]
            row('render', timed(renderer.render, poses),
                timed(lambda p: sim_sensors.reference_render(renderer, p), few))
            rng = np.random.default_rng(0)
            ref_rng = np.random.default_rng(0)
            row('kinect', timed(lambda d: sim_sensors.kinect_measure(d, model, rng), depths * 3),
                timed(lambda d: sim_sensors.reference_kinect_measure(d, model, ref_rng),
                      depths))

            def frame(p: tuple[float, float, float]) -> None:
                encode(sim_sensors.kinect_measure(renderer.render(p), model, rng))

            def ref_frame(p: tuple[float, float, float]) -> None:
                encode(sim_sensors.reference_kinect_measure(
                    sim_sensors.reference_render(renderer, p), model, ref_rng))

            row('frame', timed(frame, poses), timed(ref_frame, few))


def run_simulate(argv: list[str], baseline: bool) -> tuple[float, dict[str, Any]]:
    """Wall time (s) and summary of ``prior-slam simulate`` in a fresh process."""
    if baseline:
        cmd = [sys.executable, __file__, '--baseline', '--', *argv]
    else:
        cmd = [str(REPO / '.venv' / 'bin' / 'prior-slam'), *argv]
    t0 = time.perf_counter()
    done = subprocess.run(cmd, capture_output=True, text=True, check=False)
    wall = time.perf_counter() - t0
    if done.returncode != 0:
        msg = f'{" ".join(cmd)} failed ({done.returncode}): {done.stderr.strip()[-500:]}'
        raise RuntimeError(msg)
    return wall, json.loads(done.stdout)


def bench_cli(tmp: Path) -> None:
    argv = ['simulate', str(REPO / 'config' / 'plans' / 'arena.yaml'), '--tour',
            '--readings-per-pose', '1', '--seed', '1']
    new, summary = run_simulate([*argv, '-o', str(tmp / 'new')], baseline=False)
    ref, _ = run_simulate([*argv, '-o', str(tmp / 'ref')], baseline=True)
    n = summary['counts']['/camera/depth/image_raw']
    print(f'prior-slam simulate arena --tour --readings-per-pose 1 ({n} depth images, '
          f'{summary["duration_s"]:.1f} s of drive): wall {new:.2f} s, with the reference '
          f'renderer and Kinect model {ref:.2f} s, speed-up x{ref / new:.1f}')


def mlstruct_plan(tmp: Path, floor_id: str) -> Path:
    """A plan YAML for one MLSTRUCT-FP floor (resolution 1/scale, origin [0, -h/scale, 0])."""
    import cv2

    root = DATASETS / 'floorplans_mlstruct_fp'
    floor = json.loads((root / 'fp.json').read_text())['floor'][floor_id]
    image = root / floor['image']
    h = cv2.imread(str(image), cv2.IMREAD_UNCHANGED).shape[0]
    scale = float(floor['scale'])
    plan = tmp / f'mlstruct_{floor_id}.yaml'
    plan.write_text(f'image: {image}\nresolution: {1.0 / scale!r}\n'
                    f'origin: [0.0, {-h / scale!r}, 0.0]\n')
    return plan


def bench_mlstruct(tmp: Path, floor_id: str, duration: float) -> None:
    if not (DATASETS / 'floorplans_mlstruct_fp').is_dir():
        print(f'MLSTRUCT-FP floor {floor_id}: skipped, {DATASETS} is absent')
        return
    plan = mlstruct_plan(tmp, floor_id)
    cfg = SimConfig(seed=1, walls='extracted', duration=duration, rate=10.0)
    t0 = time.perf_counter()
    scn = prepare(plan, cfg)
    t_prep = time.perf_counter() - t0
    shape = scn.world.spec.shape
    print(f'MLSTRUCT-FP floor {floor_id} ({shape[1]} x {shape[0]} cells of '
          f'{scn.world.spec.resolution * 1000:.2f} mm): prepare (load, walls, world, tour of '
          f'{scn.drive.duration:.0f} s, truth) {t_prep:.1f} s')
    argv = ['simulate', str(plan), '-o', str(tmp / f'mlstruct_{floor_id}'), '--tour',
            '--walls', 'extracted', '--duration', f'{duration:g}', '--rate', '10', '--seed', '1']
    wall, summary = run_simulate(argv, baseline=False)
    n = summary['counts']['/camera/depth/image_raw']
    print(f'  prior-slam simulate --duration {duration:g} --rate 10: wall {wall:.1f} s for {n} '
          f'depth images')


def baseline_main(argv: list[str]) -> int:
    """``prior-slam simulate`` with the reference renderer and Kinect model put back."""
    from prior_slam import sim_record
    from prior_slam.cli import main as cli_main

    sim_sensors.DepthRenderer.render = sim_sensors.reference_render  # type: ignore[assignment]
    sim_record.kinect_measure = sim_sensors.reference_kinect_measure
    return cli_main(argv)


def main() -> int:
    if '--baseline' in sys.argv[1:2]:
        rest = sys.argv[2:]
        return baseline_main(rest[1:] if rest[:1] == ['--'] else rest)
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--frames', type=int, default=30)
    parser.add_argument('--baseline-frames', type=int, default=8)
    parser.add_argument('--tilt', type=float, default=10.0, help='degrees, the tilted camera')
    parser.add_argument('--skip-cli', action='store_true')
    parser.add_argument('--mlstruct', help='also simulate this MLSTRUCT-FP floor id (302...)')
    parser.add_argument('--mlstruct-duration', type=float, default=20.0)
    args = parser.parse_args()
    bench_frames(args.frames, args.baseline_frames, args.tilt)
    with tempfile.TemporaryDirectory() as tmp:
        if not args.skip_cli:
            bench_cli(Path(tmp))
        if args.mlstruct:
            bench_mlstruct(Path(tmp), args.mlstruct, args.mlstruct_duration)
    return 0


if __name__ == '__main__':
    sys.exit(main())
