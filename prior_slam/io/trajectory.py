"""Trajectories in TUM format (``t x y z qx qy qz qw``) and Kümmerle relations files."""
from __future__ import annotations

import math
import os
from pathlib import Path

import numpy as np

from prior_slam.conversions.pose import quaternion_from_yaw
from prior_slam.errors import TrajectoryError
from prior_slam.io.atomic import write_text_atomic


def _read_rows(path: str | os.PathLike[str], columns: int, what: str,
               quaternion_at: int | None = None, linenos: list[int] | None = None
               ) -> np.ndarray:
    """The numeric rows of a whitespace (or comma) separated file; ``quaternion_at``: the
    column of a quaternion, normalised (a zero one is refused); ``linenos`` gets each row's
    line number."""
    p = Path(path)
    if p.is_dir():
        msg = f'{what} {str(p)!r} is a directory, not a file'
        raise TrajectoryError(msg)
    if not p.is_file():
        msg = f'{what} {str(p)!r} does not exist'
        raise TrajectoryError(msg)
    try:
        lines = p.read_text(encoding='utf-8-sig').splitlines()    # a leading BOM is dropped
    except UnicodeDecodeError as err:
        msg = (f'{what} {str(p)!r} is not UTF-8 text (byte {err.start}: '
               f'{err.object[err.start:err.start + 1]!r}); save it as plain text')
        raise TrajectoryError(msg) from err
    except OSError as err:
        msg = f'{what} {str(p)!r} cannot be read: {err}'
        raise TrajectoryError(msg) from err
    rows = []
    for lineno, line in enumerate(lines, 1):
        text = line.strip()
        if not text or text.startswith('#'):
            continue
        parts = text.replace(',', ' ').split()
        if len(parts) != columns:
            msg = f'{what} {str(p)!r} line {lineno}: expected {columns} numbers, got {len(parts)}'
            raise TrajectoryError(msg)
        try:
            row = [float(v) for v in parts]
        except ValueError as err:
            msg = f'{what} {str(p)!r} line {lineno}: not a number ({err})'
            raise TrajectoryError(msg) from err
        if not all(math.isfinite(v) for v in row):
            msg = f'{what} {str(p)!r} line {lineno}: values must be finite, got {text!r}'
            raise TrajectoryError(msg)
        if quaternion_at is not None:
            q = row[quaternion_at:quaternion_at + 4]
            norm = math.sqrt(sum(v * v for v in q))
            if norm < 1e-6:
                msg = (f'{what} {str(p)!r} line {lineno}: quaternion (qx qy qz qw) is zero, '
                       f'got {" ".join(parts[quaternion_at:quaternion_at + 4])}')
                raise TrajectoryError(msg)
            row[quaternion_at:quaternion_at + 4] = [v / norm for v in q]
        rows.append(row)
        if linenos is not None:
            linenos.append(lineno)
    if not rows:
        msg = f'{what} {str(p)!r} holds no rows'
        raise TrajectoryError(msg)
    return np.asarray(rows, dtype=np.float64)


def read_tum(path: str | os.PathLike[str]) -> np.ndarray:
    """(n, 4) array of t, x, y, yaw from a TUM trajectory file (planar yaw from the quaternion,
    normalised first)."""
    lines: list[int] = []
    a = _read_rows(path, 8, 'trajectory', quaternion_at=4, linenos=lines)
    # The same stamp twice: a repeated line is dropped; two different poses at one instant
    # leave the trajectory undefined there, and are refused.
    qx, qy, qz, qw = a[:, 4], a[:, 5], a[:, 6], a[:, 7]
    yaw = np.arctan2(2.0 * (qw * qz + qx * qy), 1.0 - 2.0 * (qy * qy + qz * qz))
    out = np.column_stack([a[:, 0], a[:, 1], a[:, 2], yaw])
    order = np.argsort(out[:, 0], kind='stable')
    same = np.flatnonzero(np.diff(out[order, 0]) == 0)
    if len(same):
        i, j = order[same], order[same + 1]
        turn = np.abs(np.arctan2(np.sin(out[i, 3] - out[j, 3]), np.cos(out[i, 3] - out[j, 3])))
        differ = (np.abs(out[i, 1:3] - out[j, 1:3]).max(axis=1) > 1e-9) | (turn > 1e-9)
        if differ.any():
            k = int(np.flatnonzero(differ)[0])
            first, second = sorted((lines[i[k]], lines[j[k]]))
            msg = (f'trajectory {str(path)!r} lines {first} and {second}: two different poses '
                   f'at t={float(out[i[k], 0])!r} ({int(differ.sum())} stamp(s) like it)')
            raise TrajectoryError(msg)
        out = np.delete(out, j, axis=0)
    return out


def write_tum(path: str | os.PathLike[str], poses: np.ndarray) -> Path:
    """Write (n, 4) t, x, y, yaw rows as TUM lines, atomically."""
    lines = []
    for t, x, y, yaw in np.asarray(poses, dtype=np.float64):
        if not all(math.isfinite(v) for v in (t, x, y, yaw)):
            msg = f'trajectory pose at t={t!r} is not finite'
            raise TrajectoryError(msg)
        qx, qy, qz, qw = quaternion_from_yaw(yaw)
        lines.append(f'{t:.9f} {x:.6f} {y:.6f} 0.000000 {qx:.9f} {qy:.9f} {qz:.9f} {qw:.9f}\n')
    return write_text_atomic(path, ''.join(lines))


def read_relations(path: str | os.PathLike[str],
                   warnings: list[str] | None = None) -> np.ndarray:
    """(n, 5) array of t1, t2, dx, dy, dyaw from a relations file (``t1 t2 x y z r p y``).

    The evaluation is planar: z, roll and pitch are not compared. When a relation has any
    (beyond 1 cm / 0.6 deg), a line saying so is added to ``warnings``."""
    linenos: list[int] = []
    a = _read_rows(path, 8, 'relations file', linenos=linenos)
    # a relation's yaw is a relative turn in radians, within a turn: a larger one is degrees
    # (scored as radians, 30 deg would be 4.8 rad, an error of ~80 deg on average)
    big = np.flatnonzero(np.abs(a[:, 7]) > 2.0 * math.pi)
    if big.size:
        k = int(big[0])
        msg = (f'relations file {str(path)!r} line {linenos[k]}: yaw {a[k, 7]:g} is more than a '
               f'full turn ({big.size} of {len(a)} relations are); yaw, roll and pitch are '
               f'radians: are these degrees?')
        raise TrajectoryError(msg)
    z, tilt = float(np.abs(a[:, 4]).max()), float(np.abs(a[:, 5:7]).max())
    if warnings is not None and (z > 0.01 or tilt > 0.01):
        warnings.append(f'relations file {str(path)!r} has 3-D relations (|z| up to {z:.3g} m, '
                        f'roll / pitch up to {math.degrees(tilt):.2g} deg): only x, y and yaw '
                        f'are compared')
    return np.column_stack([a[:, 0], a[:, 1], a[:, 2], a[:, 3], a[:, 7]])
