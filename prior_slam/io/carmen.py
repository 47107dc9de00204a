"""CARMEN laser logs (``.clf``, ``.log``, optionally gzip-compressed) as plain records.

Understood lines (other message types, ``PARAM`` and comments are skipped):

- ``FLASER n r_1..r_n x y theta odom_x odom_y odom_theta ipc_timestamp host logger_timestamp``:
  ``n`` beams spread evenly over 180 deg from -90 deg (right) to +90 deg (left). 180 or 360 beams
  are 1 or 0.5 deg steps starting at -90 deg; 181 or 361 beams include both ends.
- ``ROBOTLASER1 type start_angle fov resolution max_range accuracy remission_mode n r_1..r_n
  m rem_1..rem_m laser_x laser_y laser_theta robot_x robot_y robot_theta tv rv fwd side turn
  ipc_timestamp host logger_timestamp``: angles from the line itself.
- ``ODOM x y theta tv rv accel ipc_timestamp host logger_timestamp``.

CARMEN marks "no return" with the scanner's maximum reading (81.83 m, 81.91 m, ...): readings
at or above ``no_return_range`` become +inf (REP 117). Negative readings become NaN (no data).
"""
from __future__ import annotations

import bisect
import gzip
import math
import os
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from prior_slam.errors import LogFileError

NO_RETURN_RANGE = 80.0


@dataclass(frozen=True)
class CarmenScan:
    """One laser reading: stamp (ipc seconds), ranges (m, +inf = no return), angles, poses."""

    stamp: float
    ranges: np.ndarray                       # float32 (n,)
    angle_min: float                         # rad, sensor frame
    angle_increment: float                   # rad
    odometry: tuple[float, float, float]     # raw odometry pose of the robot (x, y, theta)
    laser_pose: tuple[float, float, float]   # the line's laser/robot pose (x, y, theta)
    max_range: float = math.inf              # the scanner's maximum range when the line says
    kind: str = 'FLASER'
    host: str = ''
    logger_stamp: float = 0.0
    lineno: int = 0                          # line of the log it came from

    @property
    def angles(self) -> np.ndarray:
        return self.angle_min + self.angle_increment * np.arange(len(self.ranges))


@dataclass(frozen=True)
class CarmenOdometry:
    stamp: float
    pose: tuple[float, float, float]
    tv: float = 0.0
    rv: float = 0.0
    lineno: int = 0


@dataclass
class CarmenLog:
    scans: list[CarmenScan] = field(default_factory=list)
    odometry: list[CarmenOdometry] = field(default_factory=list)
    skipped: dict[str, int] = field(default_factory=dict)   # message type -> lines skipped


def flaser_angles(n: int) -> tuple[float, float]:
    """(angle_min, angle_increment) of an ``n``-beam FLASER line (180 deg field of view)."""
    if n < 2:
        msg = f'FLASER field num_readings must be at least 2, got {n}'
        raise LogFileError(msg)
    inc = math.pi / n if n % 2 == 0 else math.pi / (n - 1)
    return -math.pi / 2.0, inc


def _floats(parts: list[str], what: str, lineno: int, source: str) -> list[float]:
    try:
        return [float(v) for v in parts]
    except ValueError as err:
        msg = f'{source} line {lineno}: {what} is not a number ({err})'
        raise LogFileError(msg) from err


def _ranges(values: list[float], no_return_range: float) -> np.ndarray:
    r = np.asarray(values, dtype=np.float32)
    r[r >= no_return_range] = np.inf
    r[r < 0] = np.nan
    return r


def _parse_flaser(parts: list[str], lineno: int, source: str,
                  no_return_range: float) -> CarmenScan:
    try:
        n = int(parts[1])
    except (IndexError, ValueError) as err:
        msg = f'{source} line {lineno}: FLASER field num_readings is missing or not an integer'
        raise LogFileError(msg) from err
    if len(parts) < 2 + n + 7:
        msg = (f'{source} line {lineno}: FLASER with {n} readings needs {n + 9} fields, '
               f'got {len(parts)}')
        raise LogFileError(msg)
    vals = _floats(parts[2:2 + n + 7], 'a FLASER field', lineno, source)
    a0, inc = flaser_angles(n)
    pose = tuple(vals[n:n + 3])
    odom = tuple(vals[n + 3:n + 6])
    host = parts[2 + n + 7] if len(parts) > 2 + n + 7 else ''
    logger = (_floats(parts[2 + n + 8:2 + n + 9], 'the FLASER logger_timestamp', lineno,
                      source)[0] if len(parts) > 2 + n + 8 else 0.0)
    return CarmenScan(stamp=vals[n + 6], ranges=_ranges(vals[:n], no_return_range),
                      angle_min=a0, angle_increment=inc, odometry=odom,  # type: ignore[arg-type]
                      laser_pose=pose, kind='FLASER', host=host,  # type: ignore[arg-type]
                      logger_stamp=logger, lineno=lineno)


def _parse_robotlaser(parts: list[str], lineno: int, source: str,
                      no_return_range: float) -> CarmenScan:
    try:
        head = _floats(parts[2:7], 'a ROBOTLASER1 header field', lineno, source)
        n = int(parts[8])
        m = int(parts[9 + n])
    except (IndexError, ValueError) as err:
        msg = f'{source} line {lineno}: ROBOTLASER1 header or reading counts are malformed'
        raise LogFileError(msg) from err
    rest = 10 + n + m
    if len(parts) < rest + 12:
        msg = (f'{source} line {lineno}: ROBOTLASER1 with {n} readings needs {rest + 12} '
               f'fields, got {len(parts)}')
        raise LogFileError(msg)
    start, fov, res, max_range = head[0], head[1], head[2], head[3]
    ranges = _floats(parts[9:9 + n], 'a ROBOTLASER1 reading', lineno, source)
    tail = _floats(parts[rest:rest + 12], 'a ROBOTLASER1 pose field', lineno, source)
    if n > 1:
        inc = fov / (n - 1) if abs(res * (n - 1) - fov) < abs(res * n - fov) else fov / n
    else:
        inc = res
    if not (math.isfinite(inc) and inc > 0):
        msg = f'{source} line {lineno}: ROBOTLASER1 angular_resolution must be > 0, got {res!r}'
        raise LogFileError(msg)
    limit = min(no_return_range, max_range) if max_range > 0 else no_return_range
    host = parts[rest + 12] if len(parts) > rest + 12 else ''
    logger = (_floats(parts[rest + 13:rest + 14], 'the ROBOTLASER1 logger_timestamp', lineno,
                      source)[0] if len(parts) > rest + 13 else 0.0)
    return CarmenScan(stamp=tail[11], ranges=_ranges(ranges, limit), angle_min=start,
                      angle_increment=inc, odometry=tuple(tail[3:6]),  # type: ignore[arg-type]
                      laser_pose=tuple(tail[0:3]), kind='ROBOTLASER1',  # type: ignore[arg-type]
                      max_range=max_range if max_range > 0 else math.inf, host=host,
                      logger_stamp=logger, lineno=lineno)


def _parse_odom(parts: list[str], lineno: int, source: str) -> CarmenOdometry:
    if len(parts) < 8:
        msg = f'{source} line {lineno}: ODOM needs at least 8 fields, got {len(parts)}'
        raise LogFileError(msg)
    v = _floats(parts[1:8], 'an ODOM field', lineno, source)
    return CarmenOdometry(stamp=v[6], pose=(v[0], v[1], v[2]), tv=v[3], rv=v[4],
                          lineno=lineno)


def _longest_in_order(stamps: np.ndarray) -> np.ndarray:
    """Indexes of the longest run of records, in file order, whose stamps never decrease."""
    tails: list[float] = []          # smallest last stamp of a kept run of each length
    tail_at: list[int] = []
    parent = np.full(len(stamps), -1, dtype=np.int64)
    for i, t in enumerate(stamps):
        k = bisect.bisect_right(tails, float(t))
        if k > 0:
            parent[i] = tail_at[k - 1]
        if k == len(tails):
            tails.append(float(t))
            tail_at.append(i)
        else:
            tails[k], tail_at[k] = float(t), i
    out = []
    i = tail_at[-1] if tail_at else -1
    while i >= 0:
        out.append(i)
        i = int(parent[i])
    return np.asarray(out[::-1], dtype=np.int64)


# A log whose first positive stamp is past this is in absolute time (Unix seconds), where a
# stamp of 0 cannot be a real instant.
_ABSOLUTE_S = 3600.0


def out_of_time(stamps: Sequence[float]) -> tuple[np.ndarray, np.ndarray]:
    """Which records of one kind, in file order, a log's clock cannot place: (zero, backwards).

    ``zero``: stamped exactly 0 in a log whose stamps are otherwise positive (a logger glitch:
    about half the ODOM lines of the Freiburg 079 log), after a positive stamp, or before the
    first one when that is in absolute time. ``backwards``: records outside the longest run
    of the rest whose stamps never decrease, and far (over a second, or ten typical steps)
    from the stamps of the lines around them: a line stamped far back or ahead. Two
    neighbours that merely swapped places (the Intel log has a few) are not marked; sorting
    puts them right. Both are boolean masks over ``stamps``; negative or non-finite stamps are
    the caller's to leave out first.
    """
    t = np.asarray(stamps, dtype=np.float64)
    zero = np.zeros(len(t), dtype=bool)
    positive = np.flatnonzero(t > 0)
    if len(positive):
        first = int(positive[0])
        zero = t == 0
        if t[first] <= _ABSOLUTE_S:
            zero[:first] = False     # a log in relative time may start at 0
    backwards = np.zeros(len(t), dtype=bool)
    rest = np.flatnonzero(~zero)
    if len(rest) > 2:
        r = t[rest]
        in_order = _longest_in_order(r)
        off = np.ones(len(r), dtype=bool)
        off[in_order] = False
        step = np.diff(r[in_order])
        typical = float(np.median(step)) if len(step) else 0.0
        far = max(1.0, 10.0 * typical)
        for j in np.flatnonzero(off):
            around = np.concatenate([r[max(0, j - 2):j], r[j + 1:j + 3]])
            if abs(r[j] - float(np.median(around))) > far:
                backwards[rest[j]] = True
    return zero, backwards


def read_carmen(path: str | os.PathLike[str],
                no_return_range: float = NO_RETURN_RANGE) -> CarmenLog:
    """Parse a CARMEN log into scans and odometry records, in file order.

    Raises LogFileError naming the file and line on a malformed FLASER / ROBOTLASER1 / ODOM line,
    or when the file is missing, unreadable or holds no laser reading.
    """
    p = Path(path)
    source = f'CARMEN log {str(p)!r}'
    if not p.is_file():
        msg = f'{source} does not exist'
        raise LogFileError(msg)
    log = CarmenLog()
    try:
        with open(p, 'rb') as handle:
            compressed = handle.read(2) == b'\x1f\x8b'   # gzip's magic, whatever the name
    except OSError as err:
        msg = f'{source} cannot be read: {err}'
        raise LogFileError(msg) from err
    opener = gzip.open if compressed else open
    try:
        with opener(p, 'rt', encoding='utf-8', errors='replace') as handle:
            for lineno, line in enumerate(handle, 1):
                parts = line.split()
                if not parts or parts[0].startswith('#'):
                    continue
                kind = parts[0]
                if kind == 'FLASER':
                    log.scans.append(_parse_flaser(parts, lineno, source, no_return_range))
                elif kind == 'ROBOTLASER1':
                    log.scans.append(_parse_robotlaser(parts, lineno, source, no_return_range))
                elif kind == 'ODOM':
                    log.odometry.append(_parse_odom(parts, lineno, source))
                else:
                    log.skipped[kind] = log.skipped.get(kind, 0) + 1
    except (OSError, EOFError, gzip.BadGzipFile) as err:
        msg = f'{source} cannot be read: {err}'
        raise LogFileError(msg) from err
    if not log.scans:
        msg = f'{source} holds no FLASER or ROBOTLASER1 line'
        raise LogFileError(msg)
    return log
