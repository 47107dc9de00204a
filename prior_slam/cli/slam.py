"""`prior-slam slam BAG -o DIR`: FastSLAM over a bag offline (no DDS), map and trajectory out."""
from __future__ import annotations

import argparse
import json
import sys

from prior_slam.errors import ConfigError


def add_bag_arguments(parser: argparse.ArgumentParser) -> None:
    """The topics a bag's scans and odometry are read from, and the sensor's pose on the
    robot (shared by every command that reads them as `prior-slam slam` does)."""
    parser.add_argument('--scan-topic', default='/scan')
    parser.add_argument('--odom-topic', default='/odom',
                        help='odometry topic (Odometry or PoseStamped); /tf: the odom -> base '
                        'transforms, which are also used when the bag has no Odometry topic')
    parser.add_argument('--depth-topic', default='/camera/depth/image_raw')
    parser.add_argument('--camera-info-topic', default=None,
                        help='CameraInfo topic of the depth images (default: camera_info '
                        'beside --depth-topic, else /camera/depth/camera_info, else the bag\'s '
                        'only CameraInfo topic)')
    parser.add_argument('--sensor-pose', nargs=3, type=float, metavar=('X', 'Y', 'YAW'),
                        help='sensor pose on the robot (default: from /tf_static, else 0 0 0)')
    from prior_slam.core.depth import REDUCERS, DepthScanConfig

    d = DepthScanConfig()
    g = parser.add_argument_group('depth images (a bag without the scan topic; as '
                                  'convert-depth and depth_to_scan_node)')
    g.add_argument('--depth-scale', type=float, default=d.depth_scale,
                   help='metres per unit of 16-bit depth (default %(default)s = mm; TUM: 0.0002)')
    g.add_argument('--range-min', type=float, default=d.range_min, help='m (default %(default)s)')
    g.add_argument('--range-max', type=float, default=d.range_max, help='m (default %(default)s)')
    g.add_argument('--row', type=float, default=None,
                   help='centre row of the strip (default: the principal point row cy)')
    g.add_argument('--scan-height', type=int, default=d.height,
                   help='rows in the strip (default %(default)s)')
    g.add_argument('--reducer', choices=REDUCERS, default=d.reducer,
                   help='mean of valid pixels (thesis), median, or min (closest)')


def depth_config(args: argparse.Namespace) -> object:
    """The DepthScanConfig of :func:`add_bag_arguments`' depth options (ConfigError naming a
    bad one)."""
    from prior_slam.core.depth import DepthScanConfig

    return DepthScanConfig(row=args.row, height=args.scan_height, reducer=args.reducer,
                           range_min=args.range_min, range_max=args.range_max,
                           depth_scale=args.depth_scale).validate()


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument('bag', help='rosbag2 directory (or ROS 1 .bag) with scans and odometry')
    parser.add_argument('-o', '--output', required=True, metavar='DIR',
                        help='output directory (refused if it exists, unless --force)')
    parser.add_argument('--prior', metavar='YAML', help='prior made by `prior-slam prior`')
    parser.add_argument('--initial-pose', nargs=3, type=float, metavar=('X', 'Y', 'YAW'),
                        default=None, help='the robot\'s pose in the map frame at the bag\'s first '
                        'odometry message, as fastslam_node takes initial_pose (m, m, rad; '
                        'default 0 0 0, which with --prior is the prior\'s origin)')
    parser.add_argument('--config', metavar='YAML',
                        help='fastslam parameter file (fastslam_node: ros__parameters: ...)')
    parser.add_argument('--particles', type=int, help='number of particles')
    parser.add_argument('--seed', type=int, help='random seed (runs are deterministic per seed)')
    parser.add_argument('--map-mode', choices=('shared', 'per_particle'))
    add_bag_arguments(parser)
    parser.add_argument('--odom-max-gap', type=float, default=None, metavar='S',
                        help='s between two odometry messages beyond which a scan between them '
                        'is dropped, not given a pose interpolated through the gap (default: '
                        'odom_max_gap of --config, else 1.0; 0: no limit)')
    parser.add_argument('--ground-truth-topic', default='/ground_truth')
    parser.add_argument('--snapshot-every', type=int, default=10, metavar='N',
                        help='write a map snapshot every N updates (default 10; 0: only the last)')
    parser.add_argument('--no-progress', action='store_true', help='no progress bar')
    parser.add_argument('--force', action='store_true', help='write into an existing DIR')


def run(args: argparse.Namespace) -> int:
    from prior_slam.core.fastslam import FastSlamConfig
    from prior_slam.offline import load_config_file, run_slam

    values = load_config_file(args.config) if args.config else {}
    if args.particles is not None:
        values['particles'] = args.particles
    if args.seed is not None:
        values['seed'] = args.seed
    if args.map_mode is not None:
        values['map_mode'] = args.map_mode
    if args.snapshot_every < 0:
        msg = f'--snapshot-every must be >= 0, got {args.snapshot_every}'
        raise ConfigError(msg)
    config = FastSlamConfig.from_mapping(values)
    gap = args.odom_max_gap
    if gap is None:
        from prior_slam.offline import ODOM_MAX_GAP_S, node_parameter

        gap = node_parameter(args.config, 'odom_max_gap', ODOM_MAX_GAP_S) if args.config \
            else ODOM_MAX_GAP_S
    elif gap == 0:
        gap = None
    prior = None
    if args.prior:
        from prior_slam.io.prior_file import load_prior
        prior = load_prior(args.prior)
        if args.initial_pose is None:
            print('warning: --prior without --initial-pose: the robot is taken to start at '
                  "(0, 0, 0) of the prior's map frame", file=sys.stderr)
    from prior_slam.cli import check_pose_yaw

    initial_pose = (check_pose_yaw(args.initial_pose, '--initial-pose')
                    if args.initial_pose is not None else (0.0, 0.0, 0.0))
    if args.sensor_pose is not None:
        check_pose_yaw(args.sensor_pose, '--sensor-pose')
    result = run_slam(args.bag, args.output, config=config, prior=prior,
                      initial_pose=initial_pose, scan_topic=args.scan_topic,
                      odom_topic=args.odom_topic, depth_topic=args.depth_topic,
                      camera_info_topic=args.camera_info_topic,
                      ground_truth_topic=args.ground_truth_topic,
                      sensor_pose=tuple(args.sensor_pose) if args.sensor_pose else None,
                      depth_config=depth_config(args), force=args.force, progress=not args.no_progress and sys.stderr.isatty(),
                      snapshot_every=args.snapshot_every, odom_max_gap=gap)
    m = result.metrics
    line = (f'{m["scans"]} scans, {m["updates"]} updates, {m["particles"]} particles, '
            f'{m["run_seconds"]:.1f} s -> {result.out_dir}')
    if 'ate' in m:
        line += f' (ATE {m["ate"]["rmse"]:.3f} m after SE(2) alignment)'
    print(line)
    if m.get('skipped'):
        print('skipped: ' + json.dumps(m['skipped']), file=sys.stderr)
    for note in m.get('notes', []):
        print(f'note: {note}', file=sys.stderr)
    for warning in m.get('warnings', []):
        print(f'warning: {warning}', file=sys.stderr)
    return 0
