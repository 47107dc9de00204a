"""The odometry motion model (Thrun, Burgard, Fox: sample_motion_model_odometry).

Odometry between two poses is decomposed into a rotation ``rot1``, a translation ``trans`` and
a rotation ``rot2``; each is perturbed by zero-mean Gaussian noise whose standard deviation
grows with the motion (the AMCL "diff" parametrisation):

    sd(rot1) = sqrt(alpha1 rot1^2 + alpha2 trans^2)
    sd(trans) = sqrt(alpha3 trans^2 + alpha4 (rot1^2 + rot2^2))
    sd(rot2) = sqrt(alpha1 rot2^2 + alpha2 trans^2)

All particles are moved at once; the random generator is passed in.
"""
from __future__ import annotations

import math

import numpy as np

from prior_slam.errors import ConfigError, PoseError


def wrap(a: np.ndarray | float) -> np.ndarray | float:
    """Angle(s) wrapped to [-pi, pi)."""
    return (np.asarray(a) + np.pi) % (2.0 * np.pi) - np.pi


def check_pose(pose: tuple[float, float, float] | np.ndarray, name: str) -> tuple[float, ...]:
    """The pose as three finite floats, or PoseError naming ``name``."""
    try:
        x, y, yaw = (float(v) for v in pose)
    except (TypeError, ValueError) as err:
        msg = f'{name} must be three numbers (x, y, yaw), got {pose!r}'
        raise PoseError(msg) from err
    if not all(math.isfinite(v) for v in (x, y, yaw)):
        msg = f'{name} must be finite, got ({x!r}, {y!r}, {yaw!r})'
        raise PoseError(msg)
    return x, y, yaw


def odometry_delta(prev: tuple[float, float, float], cur: tuple[float, float, float]
                   ) -> tuple[float, float, float]:
    """(rot1, trans, rot2) taking odometry pose ``prev`` to ``cur``.

    For a translation shorter than 1 mm ``rot1`` is 0 (its direction is noise), so a turn on
    the spot is all ``rot2``. Driving backwards reads as a negative translation, not as two
    spurious half turns (which would inflate the rotational noise).
    """
    dx, dy = cur[0] - prev[0], cur[1] - prev[1]
    trans = math.hypot(dx, dy)
    if trans < 1e-3:
        rot1 = 0.0
    else:
        rot1 = float(wrap(math.atan2(dy, dx) - prev[2]))
        if abs(rot1) > math.pi / 2.0:       # driving backwards
            rot1 = float(wrap(rot1 + math.pi))
            trans = -trans
    rot2 = float(wrap(cur[2] - prev[2] - rot1))
    return rot1, trans, rot2


class OdometryMotionModel:
    """Samples new particle poses from the odometry motion between two odometry poses."""

    def __init__(self, alpha1: float = 0.05, alpha2: float = 0.01, alpha3: float = 0.05,
                 alpha4: float = 0.01) -> None:
        for name, v in (('alpha1', alpha1), ('alpha2', alpha2), ('alpha3', alpha3),
                        ('alpha4', alpha4)):
            if not (math.isfinite(v) and v >= 0.0):
                msg = f'motion model field {name!r} must be >= 0, got {v!r}'
                raise ConfigError(msg)
        self.alpha = (alpha1, alpha2, alpha3, alpha4)

    def sample(self, poses: np.ndarray, prev_odom: tuple[float, float, float],
               odom: tuple[float, float, float], rng: np.random.Generator) -> np.ndarray:
        """(N, 3) poses moved by the odometry ``prev_odom -> odom`` with sampled noise."""
        rot1, trans, rot2 = odometry_delta(prev_odom, odom)
        a1, a2, a3, a4 = self.alpha
        n = len(poses)
        sd_r1 = math.sqrt(a1 * rot1 * rot1 + a2 * trans * trans)
        sd_t = math.sqrt(a3 * trans * trans + a4 * (rot1 * rot1 + rot2 * rot2))
        sd_r2 = math.sqrt(a1 * rot2 * rot2 + a2 * trans * trans)
        noise = rng.standard_normal((n, 3)) if n else np.zeros((0, 3))
        r1 = rot1 + sd_r1 * noise[:, 0]
        t = trans + sd_t * noise[:, 1]
        r2 = rot2 + sd_r2 * noise[:, 2]
        return self.apply(poses, r1, t, r2)

    @staticmethod
    def apply(poses: np.ndarray, rot1: np.ndarray | float, trans: np.ndarray | float,
              rot2: np.ndarray | float) -> np.ndarray:
        """Poses moved by (rot1, trans, rot2) (no noise)."""
        out = np.empty_like(np.asarray(poses, dtype=np.float64))
        heading = poses[:, 2] + rot1
        out[:, 0] = poses[:, 0] + trans * np.cos(heading)
        out[:, 1] = poses[:, 1] + trans * np.sin(heading)
        out[:, 2] = wrap(heading + rot2)
        return out
