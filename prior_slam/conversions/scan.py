"""sensor_msgs/LaserScan <-> :class:`prior_slam.core.scan.Scan`."""
from __future__ import annotations

from typing import Any

import numpy as np

from prior_slam.conversions.family import RCLPY, RclpyFamily, RosbagsFamily, header
from prior_slam.conversions.time import stamp_to_ns
from prior_slam.core.scan import Scan
from prior_slam.errors import ScanError


def scan_from_msg(msg: Any) -> Scan:
    """A Scan from an rclpy or rosbags LaserScan; raises ScanError on malformed fields."""
    ranges = np.asarray(msg.ranges, dtype=np.float32)
    n = ranges.size
    if n == 0:
        raise ScanError('scan has no ranges')
    inc = float(msg.angle_increment)
    expected = (float(msg.angle_max) - float(msg.angle_min)) / inc + 1.0 if inc else float('nan')
    if not np.isfinite(expected) or abs(expected - n) > 1.5:
        msg_ = (f'scan angles do not match its {n} ranges: angle_min {msg.angle_min!r}, '
                f'angle_max {msg.angle_max!r}, angle_increment {msg.angle_increment!r}')
        raise ScanError(msg_)
    return Scan(ranges=ranges, angle_min=float(msg.angle_min), angle_increment=inc,
                range_min=float(msg.range_min), range_max=float(msg.range_max),
                stamp_ns=stamp_to_ns(msg.header.stamp), frame_id=str(msg.header.frame_id))


def scan_to_msg(scan: Scan, family: RclpyFamily | RosbagsFamily = RCLPY,
                scan_time: float = 0.0, time_increment: float = 0.0) -> Any:
    """A LaserScan of ``family`` (rclpy by default) holding ``scan``."""
    return family.new('sensor_msgs/msg/LaserScan',
                      header=header(family, scan.stamp_ns, scan.frame_id),
                      angle_min=float(scan.angle_min), angle_max=float(scan.angle_max),
                      angle_increment=float(scan.angle_increment),
                      time_increment=float(time_increment), scan_time=float(scan_time),
                      range_min=float(scan.range_min), range_max=float(scan.range_max),
                      ranges=np.asarray(scan.ranges, dtype=np.float32),
                      intensities=np.zeros(0, dtype=np.float32))
