"""Carrying a fastslam_node run on after a restart, from the files it saved.

A run's output_dir holds ``map_state.npz`` (the log-odds, the drawing's prior log-odds and the
observation counts), ``trajectory.tum`` and ``last_pose.yaml`` (the last estimate and the
odometry pose it was made at). A node started with ``resume_from`` set to that folder maps on
from there: the saved log-odds are its starting map (the first run's posterior is the second
run's prior, so nothing seen is lost), it starts at the saved pose moved by the odometry since,
and what it saves holds both runs (the drawing's prior, the summed counts, the whole path; a
replay from an earlier stamp is a new timeline, and the earlier one is kept in a file of its
own, :func:`earlier_timeline_name`).
"""
from __future__ import annotations

import math
import os
from collections.abc import Collection, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from prior_slam.core.grid import GridSpec
from prior_slam.errors import MapFileError
from prior_slam.io.mapio import MapState, load_map_state, read_yaml_mapping
from prior_slam.io.trajectory import read_tum

LAST_POSE = 'last_pose.yaml'
MAP_STATE = 'map_state.npz'
TRAJECTORY = 'trajectory.tum'

Pose = tuple[float, float, float]


def earlier_timeline_name(trajectory: np.ndarray, taken: Collection[str] = ()) -> str:
    """File name of a timeline a jump back in time ended (a replay restarted, or a resumed run
    played from an earlier stamp): ``trajectory_from_T.tum``, T its first stamp in seconds.
    trajectory.tum holds the newest timeline; a TUM file must not go back in time, so each
    earlier one is a file of its own. A name in ``taken`` (another pass of a looped replay,
    which starts at the same stamp, or a file an earlier run left in the folder resumed into)
    is not reused: ``trajectory_from_T_2.tum``, ``_3``, ... The caller names a timeline once,
    so saving it again rewrites only its own file."""
    base = f'trajectory_from_{float(trajectory[0, 0]):.3f}'
    name, k = f'{base}.tum', 2
    while name in taken:
        name, k = f'{base}_{k}.tum', k + 1
    return name


def last_pose_text(pose: Sequence[float], odom: Sequence[float] | None, map_frame: str,
                   odom_frame: str) -> str:
    """The text of ``last_pose.yaml``: the estimate in ``map_frame`` and, when known, the
    odometry pose (in ``odom_frame``) it was made at."""
    x, y, yaw = (float(v) for v in pose)
    text = (f'# last estimate in {map_frame}; restart with '
            f'initial_pose: [{x:.4f}, {y:.4f}, {yaw:.5f}] (or resume_from this folder)\n'
            f'x: {x!r}\ny: {y!r}\nyaw: {yaw!r}\nmap_frame: {map_frame}\n')
    if odom is not None:
        ox, oy, oyaw = (float(v) for v in odom)
        text += f'odom_frame: {odom_frame}\nodom: [{ox!r}, {oy!r}, {oyaw!r}]\n'
    return text


def _number(doc: dict, key: str, source: str) -> float:
    value = doc.get(key)
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        msg = f'{source}: field {key!r} must be a finite number, got {value!r}'
        raise MapFileError(msg)
    return float(value)


def read_last_pose(path: str | os.PathLike[str]) -> tuple[Pose, Pose | None, str | None]:
    """(pose, odometry pose or None, odom_frame or None) from a ``last_pose.yaml``."""
    source = f'last pose {str(path)!r}'
    doc = read_yaml_mapping(path, 'last pose')
    pose = (_number(doc, 'x', source), _number(doc, 'y', source), _number(doc, 'yaw', source))
    if 'odom' not in doc:
        return pose, None, None   # written before the odometry was saved beside the pose
    raw = doc['odom']
    if not isinstance(raw, list) or len(raw) != 3:
        msg = f'{source}: field \'odom\' must be [x, y, yaw], got {raw!r}'
        raise MapFileError(msg)
    odom = tuple(_number({'odom': v}, 'odom', source) for v in raw)
    frame = doc.get('odom_frame')
    return pose, odom, (str(frame) if frame is not None else None)  # type: ignore[return-value]


@dataclass(frozen=True)
class StartMap:
    """A starting map in log-odds, for FastSlam's ``prior`` (which takes an ``l0`` as it is,
    where a PriorGrid's P(occupied) is converted and kept off 0 and 1)."""

    spec: GridSpec
    l0: np.ndarray          # float64 (H, W) log-odds of occupancy, row 0 = bottom


@dataclass(frozen=True)
class Resume:
    """What a saved run hands the next one."""

    run_dir: Path
    pose: Pose
    odom: Pose | None          # odometry at ``pose``; None for a run saved without it
    odom_frame: str | None
    state: MapState            # logodds = where mapping goes on from; l0 = the drawing's prior
    trajectory: np.ndarray     # (n, 4) t, x, y, yaw of the saved run


def load_resume(run_dir: str | os.PathLike[str]) -> Resume:
    """Read a saved run; MapFileError naming the missing or bad file."""
    d = Path(os.path.expanduser(str(run_dir)))
    if not d.is_dir():
        msg = f'resume_from {str(d)!r} is not a folder of a saved run'
        raise MapFileError(msg)
    pose, odom, odom_frame = read_last_pose(d / LAST_POSE)
    state = load_map_state(d / MAP_STATE)
    traj_path = d / TRAJECTORY
    trajectory = read_tum(traj_path) if traj_path.is_file() else np.empty((0, 4))
    return Resume(d, pose, odom, odom_frame, state, trajectory)


def onto(values: np.ndarray, spec_from: GridSpec, spec_to: GridSpec,
         fill: float = 0.0) -> np.ndarray:
    """``values`` of grid ``spec_from`` placed in the (grown) grid ``spec_to``.

    The two grids must share cell size and lattice (a grown map adds whole cells around the
    old ones); cells of ``spec_to`` outside ``spec_from`` get ``fill``.
    """
    res = spec_to.resolution
    if abs(spec_from.resolution - res) > 1e-9 * max(1.0, res):
        msg = (f'grid resolution {spec_from.resolution} m does not match the map\'s {res} m')
        raise MapFileError(msg)
    fc = (spec_from.origin_x - spec_to.origin_x) / res
    fr = (spec_from.origin_y - spec_to.origin_y) / res
    dc, dr = int(round(fc)), int(round(fr))
    if abs(fc - dc) > 1e-3 or abs(fr - dr) > 1e-3:
        msg = 'the saved grid is not on the map\'s cell lattice'
        raise MapFileError(msg)
    out = np.full(spec_to.shape, fill, dtype=np.asarray(values).dtype)
    h, w = spec_from.shape
    r0, c0 = max(dr, 0), max(dc, 0)
    r1, c1 = min(dr + h, spec_to.height), min(dc + w, spec_to.width)
    if r1 > r0 and c1 > c0:
        out[r0:r1, c0:c1] = values[r0 - dr:r1 - dr, c0 - dc:c1 - dc]
    return out
