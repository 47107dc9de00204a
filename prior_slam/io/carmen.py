"""CARMEN laser logs (``.clf``, ``.log``, optionally gzip-compressed) as plain records.

Understood lines (other message types and comments are skipped):

- ``FLASER n r_1..r_n x y theta odom_x odom_y odom_theta ipc_timestamp host logger_timestamp``:
  ``n`` beams spread evenly over the front laser's field of view, centred ahead: the ``fov``
  argument (deg), else the log's ``PARAM laser_front_laser_fov`` (deg; a value of at most
  2 pi is rad, as older CARMEN writes it: ``3.14159``) with ``laser_front_laser_resolution``
  (deg), else 180 deg when ``n`` is 180, 181, 360 or 361 (1 or 0.5 deg steps from -90 deg; an
  odd count includes both ends). Any other count without a field of view is refused rather
  than guessed.
- ``RAWLASER1 type start_angle fov resolution max_range accuracy remission_mode n r_1..r_n
  m rem_1..rem_m ipc_timestamp host logger_timestamp``: angles from the line; no pose (the
  odometry comes from the ODOM lines).
- ``ROBOTLASER1 type start_angle fov resolution max_range accuracy remission_mode n r_1..r_n
  m rem_1..rem_m laser_x laser_y laser_theta robot_x robot_y robot_theta tv rv fwd side turn
  ipc_timestamp host logger_timestamp``: angles from the line itself.
- ``ODOM x y theta tv rv accel ipc_timestamp host logger_timestamp``.
- ``PARAM name value ...``: kept in ``CarmenLog.params`` (the laser's field of view, and its
  mounting ``robot_frontlaser_offset`` / ``_side_offset`` (m) / ``_angular_offset`` (rad)).

CARMEN marks "no return" with the scanner's maximum reading (81.83 m, 81.91 m, ...): readings
at or above ``no_return_range`` become +inf (REP 117). Negative readings become NaN (no data).
"""
from __future__ import annotations

import dataclasses
import gzip
import math
import os
import warnings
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
    params: dict[str, str] = field(default_factory=dict)    # PARAM name -> value (the last)


# Beam counts a 180 deg FLASER fan explains (1 or 0.5 deg steps, with or without the last end).
FAN_180_BEAMS = (180, 181, 360, 361)
FRONT_FOV = 'laser_front_laser_fov'
FRONT_RESOLUTION = 'laser_front_laser_resolution'
FRONT_MOUNT = ('robot_frontlaser_offset', 'robot_frontlaser_side_offset',
               'robot_frontlaser_angular_offset')


def flaser_angles(n: int, fov_deg: float = 180.0, resolution_deg: float | None = None
                  ) -> tuple[float, float]:
    """(angle_min, angle_increment) of an ``n``-beam FLASER line over ``fov_deg``, centred.

    The step is the field of view over ``n`` beams (even ``n``) or ``n - 1`` steps (odd ``n``,
    both ends included). A ``resolution_deg`` whose ``n`` or ``n - 1`` steps span the field of
    view to half a step fixes it instead, and the field of view is those steps (a log's
    ``3.14159`` rad with 0.5 deg steps is 180 deg).
    """
    if n < 2:
        msg = f'FLASER field num_readings must be at least 2, got {n}'
        raise LogFileError(msg)
    span = math.radians(fov_deg)
    steps = n if n % 2 == 0 else n - 1
    if resolution_deg is not None and resolution_deg > 0:
        res = math.radians(resolution_deg)
        near = min((n, n - 1), key=lambda k: abs(res * k - span))
        if abs(res * near - span) <= 0.5 * res:
            steps, span = near, math.radians(resolution_deg * near)
    return -span / 2.0, span / steps


def _param_float(log: CarmenLog, name: str, source: str) -> float | None:
    if name not in log.params:
        return None
    try:
        v = float(log.params[name])
    except ValueError:
        v = math.nan
    if not math.isfinite(v):
        msg = f'{source}: PARAM {name} is not a number ({log.params[name]!r})'
        raise LogFileError(msg)
    return v


def front_laser_mount(log: CarmenLog, source: str = 'CARMEN log'
                      ) -> tuple[float, float, float] | None:
    """The front laser's pose on the robot (x forward m, y left m, yaw rad) from the log's
    ``PARAM robot_frontlaser_*offset`` lines (missing ones 0), or None without any."""
    vals = [_param_float(log, name, source) for name in FRONT_MOUNT]
    if all(v is None for v in vals):
        return None
    if vals[2] is not None and abs(vals[2]) > 2 * math.pi:
        msg = (f'{source}: PARAM {FRONT_MOUNT[2]} {vals[2]:g} is more than a full turn; it is '
               f'radians: are these degrees? (give the mounting with --laser-offset X Y YAW_DEG)')
        raise LogFileError(msg)
    return tuple(0.0 if v is None else v for v in vals)  # type: ignore[return-value]


def _place_flaser(log: CarmenLog, fov_deg: float | None, source: str) -> None:
    """Give the FLASER scans their angles, from ``fov_deg`` or the log's PARAM lines."""
    res = None
    if fov_deg is None:
        fov_deg = _param_float(log, FRONT_FOV, source)
        res = _param_float(log, FRONT_RESOLUTION, source)
        if fov_deg is not None and 0 < fov_deg <= 2 * math.pi + 1e-3:
            fov_deg = math.degrees(fov_deg)    # older CARMEN writes it in rad (3.14159)
    if fov_deg is not None and not 0 < fov_deg <= 360:
        msg = f'{source}: the front laser field of view must be in (0, 360] deg, got {fov_deg!r}'
        raise LogFileError(msg)
    for i, s in enumerate(log.scans):
        if s.kind != 'FLASER':
            continue
        n = len(s.ranges)
        if fov_deg is None and n not in FAN_180_BEAMS:
            msg = (f'{source} line {s.lineno}: FLASER with {n} readings and no PARAM '
                   f'{FRONT_FOV}: its field of view is unknown (a 180 deg fan has '
                   f'{", ".join(map(str, FAN_180_BEAMS))}); give it with --fov DEG')
            raise LogFileError(msg)
        a0, inc = flaser_angles(n, 180.0 if fov_deg is None else fov_deg, res)
        log.scans[i] = dataclasses.replace(s, angle_min=a0, angle_increment=inc)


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
                      no_return_range: float, kind: str = 'ROBOTLASER1') -> CarmenScan:
    """A ROBOTLASER1 line, or (``kind`` RAWLASER1) the same laser fields without the poses."""
    n_tail = 12 if kind == 'ROBOTLASER1' else 1     # the poses and velocities, or the stamp
    try:
        head = _floats(parts[2:7], f'a {kind} header field', lineno, source)
        n = int(parts[8])
        m = int(parts[9 + n])
    except (IndexError, ValueError) as err:
        msg = f'{source} line {lineno}: {kind} header or reading counts are malformed'
        raise LogFileError(msg) from err
    rest = 10 + n + m
    if len(parts) < rest + n_tail:
        msg = (f'{source} line {lineno}: {kind} with {n} readings needs {rest + n_tail} '
               f'fields, got {len(parts)}')
        raise LogFileError(msg)
    start, fov, res, max_range = head[0], head[1], head[2], head[3]
    ranges = _floats(parts[9:9 + n], f'a {kind} reading', lineno, source)
    tail = _floats(parts[rest:rest + n_tail], f'a {kind} pose field', lineno, source)
    if n > 1:
        inc = fov / (n - 1) if abs(res * (n - 1) - fov) < abs(res * n - fov) else fov / n
    else:
        inc = res
    if not (math.isfinite(inc) and inc > 0):
        msg = f'{source} line {lineno}: {kind} angular_resolution must be > 0, got {res!r}'
        raise LogFileError(msg)
    limit = min(no_return_range, max_range) if max_range > 0 else no_return_range
    host = parts[rest + n_tail] if len(parts) > rest + n_tail else ''
    logger = (_floats(parts[rest + n_tail + 1:rest + n_tail + 2], f'the {kind} logger_timestamp',
                      lineno, source)[0] if len(parts) > rest + n_tail + 1 else 0.0)
    nan3 = (math.nan, math.nan, math.nan)
    odom = tuple(tail[3:6]) if kind == 'ROBOTLASER1' else nan3
    pose = tuple(tail[0:3]) if kind == 'ROBOTLASER1' else nan3
    return CarmenScan(stamp=tail[-1], ranges=_ranges(ranges, limit), angle_min=start,
                      angle_increment=inc, odometry=odom,  # type: ignore[arg-type]
                      laser_pose=pose, kind=kind,  # type: ignore[arg-type]
                      max_range=max_range if max_range > 0 else math.inf, host=host,
                      logger_stamp=logger, lineno=lineno)


def _parse_odom(parts: list[str], lineno: int, source: str) -> CarmenOdometry:
    if len(parts) < 8:
        msg = f'{source} line {lineno}: ODOM needs at least 8 fields, got {len(parts)}'
        raise LogFileError(msg)
    v = _floats(parts[1:8], 'an ODOM field', lineno, source)
    return CarmenOdometry(stamp=v[6], pose=(v[0], v[1], v[2]), tv=v[3], rv=v[4],
                          lineno=lineno)


# A log whose first positive stamp is past this is in absolute time (Unix seconds), where a
# stamp of 0 cannot be a real instant.
_ABSOLUTE_S = 3600.0
_AROUND = 4             # lines on each side a line's stamp is checked against
_END_FAR_S = 60.0       # at either end of the log only one side is known: a bigger margin


def _side_medians(t: np.ndarray, k: int) -> tuple[np.ndarray, np.ndarray]:
    """Per record, the median stamp of the ``k`` records before it and of the ``k`` after it
    (NaN where there are none)."""
    n = len(t)
    padded = np.concatenate([np.full(k, np.nan), t, np.full(k, np.nan)])
    windows = np.lib.stride_tricks.sliding_window_view(padded, k)   # windows[i] = padded[i:i+k]
    with warnings.catch_warnings():
        warnings.simplefilter('ignore', RuntimeWarning)            # all-NaN at the ends
        before = np.nanmedian(windows[:n], axis=1)                 # t[i-k:i]
        after = np.nanmedian(windows[k + 1:k + 1 + n], axis=1)     # t[i+1:i+k+1]
    return before, after


def out_of_time(stamps: Sequence[float], log_has_positive: bool | None = None
                ) -> tuple[np.ndarray, np.ndarray]:
    """Which records of one kind, in file order, a log's clock cannot place: (zero, off).

    ``zero``: stamped 0 (or a denormal such as 1.2e-71) while the log (``log_has_positive``:
    its other lines too) has positive stamps: a logger glitch (about half the ODOM lines of the
    Freiburg 079 log). Only the first record of a log in relative time may sit at 0. ``off``: a stamp far (over a
    second, or ten typical steps) from the stamps of the lines before it and from those after
    it: a line stamped far back or ahead. Neighbours that merely swapped places, and the first
    lines after a pause in logging, are near one side and are kept. At either end of the log
    only one side is known, and the margin is a minute. Both are boolean masks over
    ``stamps``; negative or non-finite stamps are the caller's to leave out first.
    """
    t = np.asarray(stamps, dtype=np.float64)
    zero = np.zeros(len(t), dtype=bool)
    positive = np.flatnonzero(t >= 1e-6)
    if log_has_positive is None:
        log_has_positive = bool(len(positive))
    if log_has_positive:
        zero = t < 1e-6      # 0, or a denormal such as 1.2e-71 (Freiburg 079, Intel)
        relative = not len(positive) or t[positive[0]] <= _ABSOLUTE_S
        if relative and len(t) and t[0] == 0 and (len(t) == 1 or t[1] != 0):
            zero[0] = False          # a log in relative time may start at 0
    off = np.zeros(len(t), dtype=bool)
    alive = np.flatnonzero(~zero)
    if len(alive) <= 2:
        return zero, off
    steps = np.diff(np.sort(t[alive]))
    steps = steps[steps > 0]
    far = max(1.0, 10.0 * (float(np.median(steps)) if len(steps) else 0.0))
    # Where glitches crowd (the Freiburg 079 log has a stretch where every other ODOM line is
    # one), they pull the medians of good lines too: leave out the worst lines first, those
    # further off than both neighbours, and judge the rest again without them.
    for _ in range(100):
        r = t[alive]
        before, after = _side_medians(r, _AROUND)
        with np.errstate(invalid='ignore'):
            dev_before, dev_after = np.abs(r - before), np.abs(r - after)
        both = ~np.isnan(before) & ~np.isnan(after)
        dev = np.where(both, np.fmin(dev_before, dev_after),
                       np.where(np.isnan(before), dev_after, dev_before))
        dev = np.nan_to_num(dev, nan=0.0)
        limit = np.where(both, far, max(far, _END_FAR_S))
        worst = ((dev > limit) & (dev >= np.r_[-np.inf, dev[:-1]])
                 & (dev >= np.r_[dev[1:], -np.inf]))
        if not worst.any() or len(alive) - np.count_nonzero(worst) <= 2:
            break
        off[alive[worst]] = True
        alive = alive[~worst]
    return zero, off


def read_carmen(path: str | os.PathLike[str],
                no_return_range: float = NO_RETURN_RANGE,
                fov: float | None = None) -> CarmenLog:
    """Parse a CARMEN log into scans and odometry records, in file order.

    ``fov`` (deg) is the FLASER lines' field of view, over the log's PARAM lines. RAWLASER1
    lines are the scans only of a log without FLASER and ROBOTLASER1 lines (they are the same
    laser's readings without the poses); otherwise they are skipped.

    Raises LogFileError naming the file and line on a malformed FLASER / ROBOTLASER1 /
    RAWLASER1 / ODOM line, a FLASER line whose field of view is unknown, or when the file is
    missing, unreadable or holds no laser reading.
    """
    p = Path(path)
    source = f'CARMEN log {str(p)!r}'
    if not p.is_file():
        msg = f'{source} does not exist'
        raise LogFileError(msg)
    log = CarmenLog()
    raw: list[CarmenScan] = []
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
                elif kind == 'RAWLASER1':
                    raw.append(_parse_robotlaser(parts, lineno, source, no_return_range,
                                                 kind='RAWLASER1'))
                elif kind == 'PARAM' and len(parts) >= 3:
                    log.params[parts[1]] = parts[2]
                    log.skipped[kind] = log.skipped.get(kind, 0) + 1
                else:
                    log.skipped[kind] = log.skipped.get(kind, 0) + 1
    except (OSError, EOFError, gzip.BadGzipFile) as err:
        msg = f'{source} cannot be read: {err}'
        raise LogFileError(msg) from err
    if not log.scans:
        log.scans = raw
    elif raw:
        log.skipped['RAWLASER1'] = len(raw)
    if not log.scans:
        held = {**log.skipped, **({'ODOM': len(log.odometry)} if log.odometry else {})}
        what = (', '.join(f'{k} {v}' for k, v in sorted(held.items())) if held
                else 'no message line')
        msg = f'{source} holds no FLASER, ROBOTLASER1 or RAWLASER1 line (it holds: {what})'
        raise LogFileError(msg)
    _place_flaser(log, fov, source)
    return log
