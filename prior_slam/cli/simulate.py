"""`prior-slam simulate PLAN.yaml -o BAG`: record a simulated TurtleBot + Kinect drive."""
from __future__ import annotations

import argparse
import json
import math
import sys

from prior_slam.core.sim_sensors import KinectModel, Mount
from prior_slam.core.sim_trajectory import DriveConfig
from prior_slam.core.sim_world import parse_alterations
from prior_slam.errors import ConfigError


def _floats(text: str, n: int, what: str) -> tuple[float, ...]:
    try:
        vals = tuple(float(v) for v in text.split(','))
    except ValueError as err:
        msg = f'{what} must be {n} comma-separated numbers, got {text!r}'
        raise ConfigError(msg) from err
    if len(vals) != n or not all(math.isfinite(v) for v in vals):
        msg = f'{what} must be {n} finite comma-separated numbers, got {text!r}'
        raise ConfigError(msg)
    return vals


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument('plan', help='floor-plan YAML (image, resolution, origin)')
    parser.add_argument('-o', '--output', required=True, help='bag directory to write')
    parser.add_argument('--force', action='store_true', help='replace an existing bag/truth')
    g = parser.add_argument_group('drive')
    route = g.add_mutually_exclusive_group()
    route.add_argument('--waypoints', help='YAML list of [x, y] or [x, y, yaw] (map frame)')
    route.add_argument('--tour', action='store_true',
                       help='tour the rooms of the plan automatically (the default)')
    g.add_argument('--start', help='start pose x,y,yaw (default: first waypoint / room)')
    g.add_argument('--readings-per-pose', type=int, default=0, choices=(0, 1, 2, 3),
                   help='stop-and-read: readings per stop (0: images while driving)')
    g.add_argument('--rate', type=float, default=30.0, help='depth image rate, Hz (30)')
    g.add_argument('--odom-rate', type=float, default=20.0, help='odometry rate, Hz (20)')
    g.add_argument('--duration', type=float, help='stop recording after this many seconds')
    g.add_argument('--max-speed', type=float, default=0.25, help='m/s (0.25)')
    g.add_argument('--max-turn-rate', type=float, default=0.8, help='rad/s (0.8)')
    g.add_argument('--stop-spacing', type=float, default=0.75,
                   help='m between stops in stop-and-read (0.75)')
    g.add_argument('--stop-angle', type=float, default=60.0,
                   help='degrees of turning between stops in stop-and-read (60)')
    g.add_argument('--no-spin', action='store_true', help='do not turn a circle in each room')
    g.add_argument('--max-door-width', type=float, default=1.5,
                   help='m, openings of the building outline a tour bridges: the tour keeps '
                        'inside the outline (1.5, as the prior)')
    g.add_argument('--alphas', default='0.02,0.002,0.02,0.002',
                   help='odometry noise alpha1..alpha4 (variance form)')
    w = parser.add_argument_group('world')
    w.add_argument('--walls', choices=('as_is', 'extracted'), default='as_is',
                   help='plan pixels that are walls: every dark pixel (default), or extracted walls')
    w.add_argument('--wall-height', type=float, default=2.5, help='m (2.5)')
    w.add_argument('--clutter', type=int, default=0, help='random boxes the plan does not show')
    w.add_argument('--alter', action='append', default=[],
                   help='remove_wall:x0,y0,x1,y1 | add_box:... | block_door:... | '
                        'shift_wall:x0,y0,x1,y1,dx,dy (comma-joined or repeated)')
    w.add_argument('--truth-resolution', type=float, default=0.05,
                   help='cell size of the saved true grid, m (0.05)')
    c = parser.add_argument_group('camera')
    c.add_argument('--camera-height', type=float, default=0.29, help='m above the floor (0.29)')
    c.add_argument('--camera-x', type=float, default=-0.087, help='m ahead of base_link')
    c.add_argument('--tilt', type=float, default=0.0, help='degrees, positive looks down')
    c.add_argument('--max-depth', type=float, default=4.5, help='m (4.5)')
    c.add_argument('--min-depth', type=float, default=0.4, help='m (0.4)')
    c.add_argument('--dropout', type=float, default=0.002, help='fraction of missing pixels')
    c.add_argument('--no-noise', action='store_true', help='exact depth (mm steps only)')
    c.add_argument('--scan', nargs='?', const='ideal', default='none', choices=('none', 'ideal'),
                   help='also record /scan from an ideal level laser at the camera')
    o = parser.add_argument_group('output')
    o.add_argument('--seed', type=int, default=0)
    o.add_argument('--storage', choices=('sqlite3', 'mcap'), default='sqlite3')
    o.add_argument('--quiet', action='store_true')


def run(args: argparse.Namespace) -> int:
    from prior_slam.sim_record import SimConfig, simulate

    alterations = [a for text in args.alter for a in parse_alterations(text)]
    kinect = KinectModel(max_depth=args.max_depth, min_depth=args.min_depth,
                         dropout=args.dropout)
    if args.no_noise:
        kinect = kinect.ideal()
    cfg = SimConfig(
        rate=args.rate, readings_per_pose=args.readings_per_pose, odom_rate=args.odom_rate,
        seed=args.seed, wall_height=args.wall_height, walls=args.walls,
        mount=Mount(x=args.camera_x, height=args.camera_height, tilt=math.radians(args.tilt)),
        kinect=kinect, alphas=_floats(args.alphas, 4, '--alphas'),  # type: ignore[arg-type]
        clutter=args.clutter, alterations=alterations, scan=args.scan, duration=args.duration,
        waypoints=args.waypoints,
        start=_floats(args.start, 3, '--start') if args.start else None,  # type: ignore
        truth_resolution=args.truth_resolution, storage=args.storage,
        drive=DriveConfig(max_speed=args.max_speed, max_turn_rate=args.max_turn_rate,
                          stop_spacing=args.stop_spacing,
                          stop_angle=math.radians(args.stop_angle),
                          room_spin=not args.no_spin, max_door_width=args.max_door_width))

    live = sys.stderr.isatty()   # a terminal redraws one line; a log gets a line a tenth

    def progress(done: int, total: int) -> None:
        if args.quiet:
            return
        if live and (done % 10 == 0 or done == total):
            print(f'\rrendered {done}/{total} depth images', end='', file=sys.stderr,
                  flush=True)
        elif not live and (done == total or done % max(1, total // 10) == 0):
            print(f'rendered {done}/{total} depth images', file=sys.stderr, flush=True)

    def warn(message: str) -> None:
        print(f'prior-slam simulate: warning: {message}', file=sys.stderr, flush=True)

    summary = simulate(args.plan, args.output, cfg, force=args.force, progress=progress,
                       warn=warn)
    if not args.quiet:
        if live:
            print(file=sys.stderr)
        print(json.dumps(summary, indent=2))
    return 0
