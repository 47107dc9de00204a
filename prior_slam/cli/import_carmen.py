"""`prior-slam import-carmen LOG -o BAG`: a CARMEN laser log as a rosbag2 bag.

Written topics, stamped with the log's ipc timestamps (bag time = stamp):

- ``/scan`` (sensor_msgs/LaserScan, frame ``laser``): every FLASER / ROBOTLASER1 line (the
  RAWLASER1 lines of a log without those), FLASER over the field of view ``--fov`` or the
  log's ``PARAM laser_front_laser_fov`` give (180 deg for 180, 181, 360 or 361 beams without
  either; other counts are refused). Readings
  at or beyond the no-return range (``--max-range``, or the ROBOTLASER1 line's own maximum) are
  +inf, negative ones NaN (REP 117). ``range_max`` is that limit.
- ``/odom`` (nav_msgs/Odometry, odom -> base_link): the ODOM lines when the log has them (with
  their velocities), otherwise the odometry pose each laser line carries.
- ``/tf_static`` (base_link -> laser): the mounting: ``--laser-offset``, else, when ROBOTLASER1
  lines give the laser's pose and the robot's, their median offset, else the offset of the
  FLASER lines' laser pose from their robot pose when it is the same on every line and not
  zero (a corrected log's differ: ignored), else, for FLASER / RAWLASER1 lines, the log's
  ``PARAM robot_frontlaser_offset`` (``_side_offset``, ``_angular_offset``), 0 included. A
  log with none of these has no /tf_static.
"""
from __future__ import annotations

import argparse
import dataclasses
import math
import sys

import numpy as np

from prior_slam.errors import LogFileError


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument('log', help='CARMEN log (.clf / .log, optionally .gz)')
    parser.add_argument('-o', '--output', required=True, help='bag directory to write')
    parser.add_argument('--force', action='store_true', help='replace an existing bag')
    parser.add_argument('--storage', choices=('sqlite3', 'mcap'), default='sqlite3',
                        help='the bag\'s storage (default sqlite3)')
    parser.add_argument('--max-range', type=float, default=80.0,
                        help='readings at or beyond this are "no return" (+inf), m (80: '
                             "SICK LMS logs mark no return with 81.83 m)")
    parser.add_argument('--odom-source', choices=('auto', 'odom', 'laser'), default='auto',
                        help='ODOM lines, the odometry in the laser lines, or ODOM lines when '
                             'the log has them (auto)')
    parser.add_argument('--stamps', choices=('log', 'order'), default='log',
                        help="the log's timestamps (default), or the laser lines' order, one "
                             '--period apart, for a log whose timestamps do not increase (its '
                             'odometry then comes from the laser lines)')
    parser.add_argument('--period', type=float, default=0.1,
                        help='s between consecutive laser lines with --stamps order (0.1)')
    parser.add_argument('--fov', type=float, default=None, metavar='DEG',
                        help="the FLASER lines' field of view, deg, centred ahead (default: "
                             "the log's PARAM laser_front_laser_fov, else 180 for 180, 181, "
                             '360 or 361 beams)')
    parser.add_argument('--laser-offset', type=float, nargs=3, default=None,
                        metavar=('X', 'Y', 'YAW'),
                        help='the laser on the robot: m forward, m left, deg (default: the '
                             "ROBOTLASER1 lines' poses, else the log's PARAM "
                             'robot_frontlaser_offset / _side_offset / _angular_offset)')
    parser.add_argument('--laser-frame', default='laser',
                        help='frame_id of the scans, the child of base_link (default laser)')
    parser.add_argument('--quiet', action='store_true',
                        help='no summary line and no note on the laser mounting (warnings stay)')


def _offset(robot: tuple[float, float, float], laser: tuple[float, float, float]
            ) -> tuple[float, float, float]:
    """The laser pose in the robot's frame."""
    c, s = math.cos(robot[2]), math.sin(robot[2])
    dx, dy = laser[0] - robot[0], laser[1] - robot[1]
    dth = math.atan2(math.sin(laser[2] - robot[2]), math.cos(laser[2] - robot[2]))
    return c * dx + s * dy, -s * dx + c * dy, dth


def laser_mounting(scans: list) -> tuple[float, float, float] | None:  # noqa: ANN001
    """Median base_link -> laser offset of the ROBOTLASER1 lines, or None without any."""
    offs = [_offset(s.odometry, s.laser_pose) for s in scans if s.kind == 'ROBOTLASER1']
    if not offs:
        return None
    a = np.asarray(offs)
    yaw = math.atan2(float(np.median(np.sin(a[:, 2]))), float(np.median(np.cos(a[:, 2]))))
    return float(np.median(a[:, 0])), float(np.median(a[:, 1])), yaw


# A FLASER line's laser pose minus its robot pose is the mounting when it is the same on every
# line (within these): in a corrected log the first pose is the corrected one, and it differs.
FLASER_MOUNT_SPREAD = (1e-3, 1e-3)       # m, rad (standard deviation over the lines)


def flaser_mounting(scans: list) -> tuple[float, float, float] | None:  # noqa: ANN001
    """The base_link -> laser offset the FLASER lines' two poses give, when it is the same
    on every line and not zero; None otherwise."""
    offs = [_offset(s.odometry, s.laser_pose) for s in scans if s.kind == 'FLASER']
    if len(offs) < 2:
        return None
    a = np.asarray(offs)
    if (a[:, :2].std(axis=0).max() > FLASER_MOUNT_SPREAD[0]
            or a[:, 2].std() > FLASER_MOUNT_SPREAD[1]):
        return None
    mount = tuple(float(v) for v in np.median(a, axis=0))
    if math.hypot(mount[0], mount[1]) < 1e-3 and abs(mount[2]) < 1e-3:
        return None
    return mount  # type: ignore[return-value]


def _in_time(log_path: str, scans: list, odometry: list) -> tuple[list, list]:
    """The records the log's clock can place, the others left out with a warning.

    A line stamped 0 in a log of positive stamps, or far back or ahead of the lines around it,
    would be played at that instant: at the start of the bag, or after its end. More laser
    lines out of order than two, or one in a hundred, mean the stamps are not the log's clock
    at all: refused, with the hint to place the lines by their order.
    """
    from prior_slam.io.carmen import out_of_time

    kept = []
    positive = any(r.stamp > 0 for r in (*scans, *odometry))
    for kind, records in (('laser', scans), ('ODOM', odometry)):
        zero, backwards = out_of_time([r.stamp for r in records], positive)
        if kind == 'laser' and backwards.sum() > max(2.0, 0.01 * len(records)):
            first = records[int(np.flatnonzero(backwards)[0])]
            msg = (f'CARMEN log {log_path!r}: {int(backwards.sum())} of {len(records)} laser '
                   f'lines are stamped far from the lines around them (first: line '
                   f'{first.lineno}, timestamp {first.stamp!r}); import it with --stamps order '
                   f'to place them by their order')
            raise LogFileError(msg)
        for mask, why in ((zero, 'stamped 0 among positive timestamps'),
                          (backwards, 'stamped far from the lines around them')):
            if mask.any():
                first = records[int(np.flatnonzero(mask)[0])]
                print(f'warning: CARMEN log {log_path!r}: left out {int(mask.sum())} {kind} '
                      f'line(s) {why} (first: line {first.lineno}, timestamp {first.stamp!r})',
                      file=sys.stderr)
        kept.append([r for r, bad in zip(records, zero | backwards) if not bad])
    if not kept[0]:
        msg = (f'CARMEN log {log_path!r}: no laser reading has a usable timestamp (all '
               f'{len(scans)} are stamped 0 or out of time); import it with --stamps order '
               f'to place them by their order')
        raise LogFileError(msg)
    return kept[0], kept[1]


def run(args: argparse.Namespace) -> int:
    from prior_slam.conversions.family import ROSBAGS
    from prior_slam.conversions.pose import (odometry_msg, quaternion_from_yaw,
                                             transform_stamped_msg)
    from prior_slam.conversions.scan import scan_to_msg
    from prior_slam.core.scan import Scan
    from prior_slam.errors import ConfigError
    from prior_slam.io.atomic import refuse_existing_bag, staged_dir
    from prior_slam.io.bag import BagWriter
    from prior_slam.io.carmen import front_laser_mount, read_carmen

    if not (math.isfinite(args.max_range) and args.max_range > 0):
        msg = f'--max-range must be > 0 m, got {args.max_range!r}'
        raise ConfigError(msg)
    if not args.laser_frame.strip('/') or args.laser_frame != args.laser_frame.strip():
        msg = f'--laser-frame must be a frame name, got {args.laser_frame!r}'
        raise ConfigError(msg)
    if args.fov is not None and not (math.isfinite(args.fov) and 0 < args.fov <= 360):
        msg = f'--fov must be in (0, 360] deg, got {args.fov!r}'
        raise ConfigError(msg)
    if args.laser_offset is not None and not all(math.isfinite(v) for v in args.laser_offset):
        msg = f'--laser-offset must be three numbers, got {args.laser_offset!r}'
        raise ConfigError(msg)
    bag = refuse_existing_bag(args.output, args.force, what='bag')
    log = read_carmen(args.log, no_return_range=args.max_range, fov=args.fov)
    raw_only = log.scans[0].kind == 'RAWLASER1'
    if raw_only and (args.odom_source == 'laser' or args.stamps == 'order'
                     or not log.odometry):
        msg = (f'CARMEN log {args.log!r}: its laser lines are RAWLASER1, which carry no '
               'odometry: it needs its ODOM lines (and their timestamps); '
               + ('it has none' if not log.odometry else
                  'drop --odom-source laser / --stamps order'))
        raise LogFileError(msg)
    if args.stamps == 'order':
        if not (math.isfinite(args.period) and args.period > 0):
            msg = f'--period must be > 0 s, got {args.period!r}'
            raise ConfigError(msg)
        if args.odom_source == 'odom':
            msg = ('--stamps order places the laser lines by their order; ODOM lines cannot be '
                   'placed among them (use --odom-source laser or auto)')
            raise ConfigError(msg)
        log.scans = [dataclasses.replace(r, stamp=k * args.period)
                     for k, r in enumerate(log.scans)]
        log.odometry = []
    else:
        # A record whose timestamp is negative or not a number (a logger glitch: one such ODOM
        # line sits in the middle of the Freiburg 101 log) cannot be placed in time: it is
        # left out and reported, and the rest of the log is kept.
        bad = [r for r in (*log.scans, *log.odometry)
               if not (math.isfinite(r.stamp) and r.stamp >= 0)]
        if bad:
            log.scans = [r for r in log.scans if math.isfinite(r.stamp) and r.stamp >= 0]
            log.odometry = [r for r in log.odometry if math.isfinite(r.stamp) and r.stamp >= 0]
            first = min(bad, key=lambda r: r.lineno)
            kind = getattr(first, 'kind', 'ODOM')
            print(f'warning: CARMEN log {args.log!r}: left out {len(bad)} record(s) with a '
                  f'negative or non-finite timestamp (first: {kind} on line {first.lineno}, '
                  f'timestamp {first.stamp!r})', file=sys.stderr)
            if not log.scans:
                msg = f'CARMEN log {args.log!r}: no laser reading has a valid timestamp'
                raise LogFileError(msg)
        log.scans, log.odometry = _in_time(args.log, log.scans, log.odometry)
        t = np.array([r.stamp for r in log.scans])
        stuck = int(np.count_nonzero(np.diff(t) <= 0))
        if stuck > max(2.0, 0.01 * (len(t) - 1)):
            msg = (f'CARMEN log {args.log!r}: the laser lines\' timestamps do not increase '
                   f'({stuck} of {len(t) - 1} consecutive pairs are equal or go backwards); '
                   'import it with --stamps order to place them by their order')
            raise LogFileError(msg)
    source = args.odom_source
    if source == 'auto':
        source = 'odom' if log.odometry else 'laser'
    if source == 'odom' and not log.odometry:
        msg = f'CARMEN log {args.log!r} has no ODOM line (use --odom-source laser)'
        raise LogFileError(msg)

    def ns(stamp: float) -> int:
        if not (math.isfinite(stamp) and stamp >= 0):
            msg = f'CARMEN log {args.log!r}: timestamp must be >= 0, got {stamp!r}'
            raise LogFileError(msg)
        return int(round(stamp * 1e6)) * 1000   # CARMEN stamps are microseconds

    events: list[tuple[int, int, object]] = []
    for i, s in enumerate(log.scans):
        events.append((ns(s.stamp), 1, i))
    if source == 'odom':
        events.extend((ns(o.stamp), 0, i) for i, o in enumerate(log.odometry))
    else:
        events.extend((ns(s.stamp), 0, -1 - i) for i, s in enumerate(log.scans))
    events.sort(key=lambda e: (e[0], e[1]))
    if args.laser_offset is not None:
        x, y, yaw = args.laser_offset
        mounting: tuple[float, float, float] | None = (x, y, math.radians(yaw))
    else:
        mounting = laser_mounting(log.scans)
        if mounting is None and any(s.kind != 'ROBOTLASER1' for s in log.scans):
            param = front_laser_mount(log, f'CARMEN log {args.log!r}')
            lines = flaser_mounting(log.scans)
            mounting = lines or param
            if lines is not None and not args.quiet:
                said = ('' if param is None else
                        f'; PARAM robot_frontlaser_*offset says ({param[0]:g}, {param[1]:g}, '
                        f'{math.degrees(param[2]):.1f} deg), which they outvote'
                        if max(abs(param[0] - lines[0]), abs(param[1] - lines[1])) > 0.01
                        or abs(param[2] - lines[2]) > math.radians(0.5) else '')
                print(f'note: the laser is mounted at ({lines[0]:.3f}, {lines[1]:.3f}) m, '
                      f'{math.degrees(lines[2]):.1f} deg on the robot, as every FLASER line\'s '
                      f'laser pose says{said}', file=sys.stderr)
    frame = args.laser_frame
    counts = {'/scan': 0, '/odom': 0, '/tf_static': 0}
    with staged_dir(bag) as tmp:
        with BagWriter(tmp, storage=args.storage, compress=True) as writer:
            writer.add_topic('/scan', 'sensor_msgs/msg/LaserScan')
            writer.add_topic('/odom', 'nav_msgs/msg/Odometry')
            if mounting is not None:
                writer.add_topic('/tf_static', 'tf2_msgs/msg/TFMessage')
                t0 = events[0][0]
                tf = transform_stamped_msg((mounting[0], mounting[1], 0.0),
                                           quaternion_from_yaw(mounting[2]), 'base_link',
                                           frame, t0, ROSBAGS)
                writer.write('/tf_static', t0,
                             ROSBAGS.new('tf2_msgs/msg/TFMessage', transforms=[tf]))
                counts['/tf_static'] += 1
            prev: tuple[int, tuple[float, float, float]] | None = None
            bad_odom: list[tuple[int, tuple[float, ...]]] = []   # (line, pose) left out
            for stamp, kind, idx in events:
                if kind == 1:
                    s = log.scans[idx]  # type: ignore[index]
                    limit = min(args.max_range, s.max_range)
                    ranges = np.asarray(s.ranges, dtype=np.float32).copy()
                    with np.errstate(invalid='ignore'):
                        ranges[ranges >= limit] = np.inf
                    scan = Scan(ranges=ranges, angle_min=float(s.angle_min),
                                angle_increment=float(s.angle_increment), range_min=0.0,
                                range_max=float(limit), stamp_ns=stamp, frame_id=frame)
                    writer.write('/scan', stamp, scan_to_msg(scan, ROSBAGS))
                    counts['/scan'] += 1
                    continue
                if idx >= 0:  # type: ignore[operator]
                    o = log.odometry[idx]  # type: ignore[index]
                    pose, vel, lineno = o.pose, (o.tv, o.rv), o.lineno
                else:
                    rec = log.scans[-1 - idx]  # type: ignore[operator]
                    pose, vel, lineno = rec.odometry, (0.0, 0.0), rec.lineno
                    if all(math.isfinite(v) for v in pose):
                        if prev is not None and stamp > prev[0]:
                            dt = (stamp - prev[0]) * 1e-9
                            rel = _offset(prev[1], pose)
                            vel = (rel[0] / dt, rel[2] / dt)
                        prev = (stamp, pose)
                if not all(math.isfinite(v) for v in (*pose, *vel)):
                    # one glitched record does not sink the log: left out, and said below
                    bad_odom.append((lineno, pose))
                    continue
                writer.write('/odom', stamp, odometry_msg(pose, vel, 'odom', 'base_link',
                                                          stamp, ROSBAGS))
                counts['/odom'] += 1
    if bad_odom:
        print(f'warning: CARMEN log {args.log!r}: left out {len(bad_odom)} odometry record(s) '
              f'whose pose is not finite (first: line {bad_odom[0][0]}, pose '
              f'{bad_odom[0][1]!r})', file=sys.stderr)
    if not args.quiet:
        skipped = ', '.join(f'{k} {v}' for k, v in sorted(log.skipped.items())) or 'none'
        when = (f'; stamped by order, {args.period:g} s apart' if args.stamps == 'order'
                else '')
        print(f'wrote {bag}: /scan {counts["/scan"]}, /odom {counts["/odom"]} (from {source} '
              f'lines), /tf_static {counts["/tf_static"]}; skipped lines: {skipped}{when}',
              file=sys.stderr)
    return 0
