"""Trajectory accuracy (docs/METHOD.md section 9): ATE and the Kümmerle relations error.

Trajectories are (n, 4) arrays of t, x, y, yaw sorted by t (io/trajectory.read_tum gives them).
"""
from __future__ import annotations

import math
from dataclasses import asdict, dataclass

import numpy as np

from prior_slam.errors import TrajectoryError


def wrap_angle(a: np.ndarray | float) -> np.ndarray | float:
    return (np.asarray(a) + np.pi) % (2.0 * np.pi) - np.pi


def _check(traj: np.ndarray, name: str) -> np.ndarray:
    traj = np.asarray(traj, dtype=np.float64)
    if traj.ndim != 2 or traj.shape[1] != 4 or len(traj) == 0:
        msg = f'{name} trajectory must be an (n, 4) array of t, x, y, yaw, got {traj.shape}'
        raise TrajectoryError(msg)
    if not np.isfinite(traj).all():
        msg = f'{name} trajectory holds non-finite values'
        raise TrajectoryError(msg)
    order = np.argsort(traj[:, 0], kind='stable')
    return traj[order]


GAP_MIN_S = 1.0        # the automatic gap limit is at least this ...
GAP_SPACINGS = 10.0    # ... and this many of the trajectory's median spacings


def gap_limit(traj: np.ndarray) -> float:
    """The automatic limit (s) beyond which two consecutive poses of ``traj`` are a gap that
    is not interpolated across: max(1 s, 10 x its median spacing)."""
    t = np.asarray(traj, dtype=np.float64)[:, 0]
    spacing = float(np.median(np.diff(t))) if len(t) > 1 else 0.0
    return max(GAP_MIN_S, GAP_SPACINGS * spacing)


def interpolate_poses(traj: np.ndarray, times: np.ndarray, tolerance: float = 0.0,
                      max_gap: float | None = math.inf) -> tuple[np.ndarray, np.ndarray]:
    """Poses of ``traj`` at ``times`` (linear in x, y and unwrapped yaw) and a validity mask.

    A time outside the trajectory's span is valid only within ``tolerance`` seconds of its end,
    where the end pose is used. A time inside a gap of more than ``max_gap`` seconds between
    two poses (None: :func:`gap_limit`) is valid only within ``tolerance`` of either pose: a
    straight line drawn across a 20 s dropout is not a pose anyone measured.
    """
    traj = _check(traj, 'estimated')
    times = np.asarray(times, dtype=np.float64)
    t = traj[:, 0]
    yaw = np.unwrap(traj[:, 3])
    out = np.column_stack([times, np.interp(times, t, traj[:, 1]),
                           np.interp(times, t, traj[:, 2]),
                           wrap_angle(np.interp(times, t, yaw))])
    valid = (times >= t[0] - tolerance) & (times <= t[-1] + tolerance)
    limit = gap_limit(traj) if max_gap is None else max_gap
    if len(t) > 1 and math.isfinite(limit):
        i = np.clip(np.searchsorted(t, times), 1, len(t) - 1)
        before, after = times - t[i - 1], t[i] - times
        inside = (before > tolerance) & (after > tolerance)
        valid &= ~(inside & (t[i] - t[i - 1] > limit))
    return out, valid


def gap_count(traj: np.ndarray, times: np.ndarray, tolerance: float,
              max_gap: float | None) -> int:
    """How many of ``times`` inside ``traj``'s span :func:`interpolate_poses` leaves out for
    falling in a gap."""
    t = np.asarray(traj, dtype=np.float64)[:, 0]
    times = np.asarray(times, dtype=np.float64)
    span = (times >= t[0] - tolerance) & (times <= t[-1] + tolerance)
    return int((span & ~interpolate_poses(traj, times, tolerance, max_gap)[1]).sum())


def align_se2(src_xy: np.ndarray, dst_xy: np.ndarray) -> tuple[float, np.ndarray]:
    """Rotation angle and translation minimising |R src + t - dst|^2 (2-D Umeyama, no scale)."""
    if len(src_xy) < 2:
        return 0.0, (dst_xy.mean(axis=0) - src_xy.mean(axis=0)) if len(src_xy) else np.zeros(2)
    mu_s, mu_d = src_xy.mean(axis=0), dst_xy.mean(axis=0)
    a, b = src_xy - mu_s, dst_xy - mu_d
    theta = math.atan2(float(np.sum(a[:, 0] * b[:, 1] - a[:, 1] * b[:, 0])),
                       float(np.sum(a[:, 0] * b[:, 0] + a[:, 1] * b[:, 1])))
    rot = np.array([[math.cos(theta), -math.sin(theta)], [math.sin(theta), math.cos(theta)]])
    return theta, mu_d - rot @ mu_s


@dataclass(frozen=True)
class TrajectoryError2D:
    rmse: float
    mean: float
    max: float
    rot_rmse_deg: float
    count: int
    aligned: bool
    align_yaw_deg: float = 0.0
    gap_skipped: int = 0      # poses left out for falling in a gap of the interpolated one

    def as_dict(self) -> dict[str, float]:
        return asdict(self)


def absolute_trajectory_error(estimate: np.ndarray, reference: np.ndarray, align: bool = True,
                              tolerance: float = 0.05, max_gap: float | None = None
                              ) -> TrajectoryError2D:
    """ATE of ``estimate`` against ``reference`` (optionally SE(2) aligned).

    Poses are compared at the times of the sparser of the two, the denser one interpolated:
    an estimate kept only at a stop-and-read run's stops is not charged for a straight line
    drawn across the turn and the drive between them (interpolated at a 20 Hz truth's times
    it was, by up to half a 60 deg turn), and a dense estimate is scored at a sparse
    reference's poses. A time outside the interpolated trajectory's span counts within
    ``tolerance`` seconds of its end, and a time in a gap of the interpolated one longer than
    ``max_gap`` (None: :func:`gap_limit`) is left out (see :func:`interpolate_poses`).
    """
    ref = _check(reference, 'reference')
    est = _check(estimate, 'estimated')
    spans = (f'estimate {est[0, 0]:.3f} .. {est[-1, 0]:.3f} s, reference {ref[0, 0]:.3f} .. '
             f'{ref[-1, 0]:.3f} s')
    if len(est) < len(ref):
        gaps = gap_count(ref, est[:, 0], tolerance, max_gap)
        ref, valid = interpolate_poses(ref, est[:, 0], tolerance, max_gap)
    else:
        gaps = gap_count(est, ref[:, 0], tolerance, max_gap)
        est, valid = interpolate_poses(est, ref[:, 0], tolerance, max_gap)
    ref, est = ref[valid], est[valid]
    if len(ref) == 0:
        msg = (f'the estimate and the reference share no time span ({spans}'
               + ('; all fall in gaps of the other' if gaps else '; are they on the same '
                  'clock, in seconds?') + ')')
        raise TrajectoryError(msg)
    theta = 0.0
    xy = est[:, 1:3]
    yaw = est[:, 3]
    if align:
        theta, trans = align_se2(xy, ref[:, 1:3])
        c, s = math.cos(theta), math.sin(theta)
        xy = xy @ np.array([[c, s], [-s, c]]) + trans
        yaw = yaw + theta
    d = np.linalg.norm(xy - ref[:, 1:3], axis=1)
    dyaw = np.abs(wrap_angle(yaw - ref[:, 3]))
    return TrajectoryError2D(rmse=float(np.sqrt(np.mean(d ** 2))), mean=float(d.mean()),
                             max=float(d.max()),
                             rot_rmse_deg=float(np.degrees(np.sqrt(np.mean(dyaw ** 2)))),
                             count=len(d), aligned=align, align_yaw_deg=math.degrees(theta),
                             gap_skipped=gaps)


def relative_motion(p1: np.ndarray, p2: np.ndarray) -> np.ndarray:
    """(dx, dy, dyaw) of pose(s) p2 seen from p1, each (..., 3) x, y, yaw."""
    dx, dy = p2[..., 0] - p1[..., 0], p2[..., 1] - p1[..., 1]
    c, s = np.cos(p1[..., 2]), np.sin(p1[..., 2])
    return np.stack([c * dx + s * dy, -s * dx + c * dy, wrap_angle(p2[..., 2] - p1[..., 2])],
                    axis=-1)


@dataclass(frozen=True)
class RelationsError:
    trans_mean: float
    trans_std: float
    trans_max: float
    rot_mean_deg: float
    rot_std_deg: float
    rot_max_deg: float
    used: int
    total: int
    gap_skipped: int = 0      # relations left out for a stamp in a gap of the estimate

    def as_dict(self) -> dict[str, float]:
        return asdict(self)


def relations_error(estimate: np.ndarray, relations: np.ndarray, tolerance: float = 0.05,
                    max_gap: float | None = None) -> RelationsError:
    """Kümmerle et al. 2009 error of ``estimate`` over relations rows (t1, t2, dx, dy, dyaw).

    The poses at t1 and t2 are interpolated; relations with a stamp more than ``tolerance``
    outside the estimate are not used. Per relation e = ref^-1 * est (SE(2)); translational
    error |e_xy| (m), rotational |e_yaw| (deg).
    """
    rel = np.asarray(relations, dtype=np.float64)
    if rel.ndim != 2 or rel.shape[1] != 5:
        msg = f'relations must be an (n, 5) array of t1, t2, dx, dy, dyaw, got {rel.shape}'
        raise TrajectoryError(msg)
    p1, v1 = interpolate_poses(estimate, rel[:, 0], tolerance, max_gap)
    p2, v2 = interpolate_poses(estimate, rel[:, 1], tolerance, max_gap)
    in_span = (interpolate_poses(estimate, rel[:, 0], tolerance, math.inf)[1]
               & interpolate_poses(estimate, rel[:, 1], tolerance, math.inf)[1])
    ok = v1 & v2
    if not ok.any():
        est = _check(estimate, 'estimated')
        msg = (f'no relation has both stamps within the estimated trajectory (estimate '
               f'{est[0, 0]:.3f} .. {est[-1, 0]:.3f} s, relations {rel[:, :2].min():.3f} .. '
               f'{rel[:, :2].max():.3f} s'
               + ('; all fall in gaps of the estimate' if in_span.any() else
                  '; are they on the same clock?') + ')')
        raise TrajectoryError(msg)
    est_rel = relative_motion(p1[ok, 1:], p2[ok, 1:])
    ref_rel = rel[ok, 2:5]
    err = relative_motion(ref_rel, est_rel)  # ref^-1 * est, expressed in the reference frame
    t = np.linalg.norm(err[:, :2], axis=1)
    r = np.degrees(np.abs(err[:, 2]))
    return RelationsError(trans_mean=float(t.mean()), trans_std=float(t.std()),
                          trans_max=float(t.max()), rot_mean_deg=float(r.mean()),
                          rot_std_deg=float(r.std()), rot_max_deg=float(r.max()),
                          used=int(ok.sum()), total=len(rel),
                          gap_skipped=int((in_span & ~ok).sum()))
