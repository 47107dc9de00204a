"""Scan matching of many particles at once: coarse-to-fine hill climbing on a distance field.

The score of a pose is sum_b exp(-d_b^2 / 2 sigma^2), d_b the distance from beam b's end point
to the nearest obstacle (bilinear in the likelihood field). As in GMapping's matcher, each
particle tries the six moves (+-x, +-y, +-yaw) at the current step, takes the best if it
improves, and halves the steps when none does; here all particles and all beams are evaluated
in one array operation per iteration.
"""
from __future__ import annotations

from collections.abc import Callable

import numpy as np

from prior_slam.core.measurement import transform_points

# distances(x (M, B), y (M, B), rows (M,)) -> (M, B) distance field values; ``rows`` says which
# particle each row belongs to (per-particle maps), shared-map fields ignore it.
DistanceFn = Callable[[np.ndarray, np.ndarray, np.ndarray], np.ndarray]

_MOVES = np.array([[1, 0, 0], [-1, 0, 0], [0, 1, 0], [0, -1, 0], [0, 0, 1], [0, 0, -1]],
                  dtype=np.float64)


def score(distances: DistanceFn, poses: np.ndarray, points: np.ndarray, rows: np.ndarray,
          sigma: float) -> np.ndarray:
    x, y = transform_points(poses, points)
    d = distances(x, y, rows)
    return np.exp(d * d * np.float32(-0.5 / (sigma * sigma))).sum(axis=1, dtype=np.float64)


def hill_climb(distances: DistanceFn, poses: np.ndarray, points: np.ndarray, sigma: float,
               linear_step: float, angular_step: float, levels: int = 5,
               iterations: int = 6, anneal: bool = True) -> tuple[np.ndarray, np.ndarray]:
    """Refined (N, 3) poses and their scores, starting from ``poses``.

    ``points`` (B, 2) are the beam end points in the robot frame. With ``anneal`` the score's
    spread follows the step (sigma_level = max(sigma, linear step)), which widens the basin
    of the coarse levels so a particle a few steps off still climbs towards the walls.
    """
    poses = np.array(poses, dtype=np.float64, copy=True)
    n = len(poses)
    idx = np.arange(n)
    lin, ang = float(linear_step), float(angular_step)
    best = np.zeros(n)
    for _ in range(levels):
        sig = max(sigma, lin) if anneal else sigma
        best = score(distances, poses, points, idx, sig)
        scale = np.array([lin, lin, ang])
        active = np.ones(n, dtype=bool)
        for _ in range(iterations):
            act = np.flatnonzero(active)
            if act.size == 0:
                break
            cand = (poses[act][:, None, :] + _MOVES[None, :, :] * scale).reshape(-1, 3)
            s = score(distances, cand, points, np.repeat(act, 6), sig).reshape(act.size, 6)
            k = np.argmax(s, axis=1)
            top = s[np.arange(act.size), k]
            better = top > best[act]
            moved = act[better]
            poses[moved] = cand.reshape(act.size, 6, 3)[better, k[better]]
            best[moved] = top[better]
            active[act[~better]] = False
        lin *= 0.5
        ang *= 0.5
    if anneal:
        best = score(distances, poses, points, idx, sigma)
    return poses, best
