"""Scan matching of many particles at once on a distance field.

The score of a pose is sum_b exp(-d_b^2 / 2 sigma^2), d_b the distance from beam b's end point
to the nearest obstacle (bilinear in the likelihood field, capped at its ``max_dist``, so a
beam far from every wall adds nothing and cannot pull the pose: the per-beam penalty is
bounded).

Two matchers, both over all particles and all beams in one array operation per iteration:

- :func:`gauss_newton` (the default): iteratively reweighted Gauss-Newton on that score with
  the analytic gradient of the bilinear field, as Hector SLAM and Cartographer's ceres matcher
  do. The spread sigma shrinks from a wide value (a wide basin for the first steps) to
  ``sigma`` (sub-cell accuracy: the bilinear field is continuous, so the optimum is not tied to
  the cell lattice); a step that lowers the score is refused and the particle's trust region
  halved. One gather per iteration, so ten iterations cost what two hill-climbing moves do.
- :func:`hill_climb`: GMapping's matcher: each particle tries the six moves (+-x, +-y, +-yaw)
  at the current step, takes the best if it improves, and halves the steps when none does.
"""
from __future__ import annotations

from collections.abc import Callable

import numpy as np

from prior_slam.core.measurement import transform_points

# distances(x (M, B), y (M, B), rows (M,)) -> (M, B) distance field values; ``rows`` says which
# particle each row belongs to (per-particle maps), shared-map fields ignore it.
DistanceFn = Callable[[np.ndarray, np.ndarray, np.ndarray], np.ndarray]

# distances_and_gradient(x, y, rows) -> (d, dd/dx, dd/dy), each (M, B)
GradientFn = Callable[[np.ndarray, np.ndarray, np.ndarray],
                      tuple[np.ndarray, np.ndarray, np.ndarray]]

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


def gauss_newton(field: GradientFn, poses: np.ndarray, points: np.ndarray, sigma: float,
                 sigma_start: float, iterations: int = 10, max_step: float = 0.25,
                 max_turn: float = 0.15, anchor: float = 0.005, turn_search: float = 0.0,
                 turn_step: float = 0.05, values: DistanceFn | None = None
                 ) -> tuple[np.ndarray, np.ndarray]:
    """Refined (N, 3) poses and their scores (at ``sigma``), starting from ``poses``.

    ``points`` (B, 2) are the beam end points in the robot frame. Iteration k uses the spread
    sigma_k, geometric from ``sigma_start`` down to ``sigma``; the weights of the reweighted
    least squares are exp(-d^2 / 2 sigma_k^2) (the Welsch loss, whose influence vanishes for
    far beams). Steps are limited to ``max_step`` m and ``max_turn`` rad, and the pose never
    strays further than that from where it started (the motion sample: a proposal refines the
    odometry, it does not replace it). A weak spring to the start pose (``anchor``, as strong
    as that share of the beams' weight at 1 m) keeps directions the scan does not constrain (a
    corridor seen along its axis) at the odometry's value. A step that does not raise the score
    (at the current sigma) is refused and that particle's trust radius halved.

    With ``turn_search`` > 0 the climb starts from the best of the headings start +- k
    ``turn_step`` up to ``turn_search`` (scored at ``sigma_start``): odometry heading errors of
    5-10 deg per update (real logs) put far end points beyond the distance field's cap, where
    no gradient reaches; the search brings them back into the basin. ``values`` (the same
    field without gradients) makes that search cheaper; it must equal ``field``'s first output.
    """
    poses = np.array(poses, dtype=np.float64, copy=True)
    start = poses.copy()
    n = len(poses)
    pts = np.asarray(points, dtype=np.float32)
    if n == 0 or len(pts) == 0:
        return poses, np.zeros(n)
    rows = np.arange(n)
    iters = max(1, int(iterations))
    hi = max(float(sigma_start), float(sigma))
    sched = hi * (float(sigma) / hi) ** (np.arange(iters + 1) / iters)
    px, py = pts[None, :, 0], pts[None, :, 1]

    def world(p: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        c = np.cos(p[:, 2]).astype(np.float32)[:, None]
        s = np.sin(p[:, 2]).astype(np.float32)[:, None]
        rx = c * px - s * py              # rotated points (world offsets from the pose)
        ry = s * px + c * py
        return p[:, 0:1].astype(np.float32) + rx, p[:, 1:2].astype(np.float32) + ry, rx, ry

    def evaluate(p: np.ndarray, idx: np.ndarray
                 ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        x, y, rx, ry = world(p)
        d, gx, gy = field(x, y, idx)
        return d, gx, gy, rx, ry

    def score(d: np.ndarray, sig: float) -> np.ndarray:
        return np.exp(d * d * np.float32(-0.5 / (sig * sig))).sum(axis=1, dtype=np.float64)

    if turn_search > 0 and turn_step > 0:
        k = int(turn_search / turn_step)
        offs = turn_step * np.arange(-k, k + 1)
        cand = np.repeat(poses, len(offs), axis=0)
        cand[:, 2] += np.tile(offs, n)
        cand_rows = np.repeat(rows, len(offs))
        if values is None:
            cd = evaluate(cand, cand_rows)[0]
        else:
            cx, cy, _, _ = world(cand)
            cd = values(cx, cy, cand_rows)
        sc = score(cd, hi).reshape(n, len(offs))
        sc[:, k] *= 1.0 + 1e-6           # ties keep the odometry heading
        poses[:, 2] += offs[np.argmax(sc, axis=1)]
    d, gx, gy, rx, ry = evaluate(poses, rows)
    trust = np.ones(n)
    for k in range(iters):
        sig = float(sched[k])
        w = np.exp(d * d * np.float32(-0.5 / (sig * sig)))
        cur = w.sum(axis=1, dtype=np.float64)
        jt = gy * rx - gx * ry            # d(d)/d(yaw)
        wx, wy, wt = w * gx, w * gy, w * jt
        h = np.empty((n, 3, 3))
        h[:, 0, 0] = (wx * gx).sum(axis=1, dtype=np.float64)
        h[:, 0, 1] = h[:, 1, 0] = (wx * gy).sum(axis=1, dtype=np.float64)
        h[:, 0, 2] = h[:, 2, 0] = (wx * jt).sum(axis=1, dtype=np.float64)
        h[:, 1, 1] = (wy * gy).sum(axis=1, dtype=np.float64)
        h[:, 1, 2] = h[:, 2, 1] = (wy * jt).sum(axis=1, dtype=np.float64)
        h[:, 2, 2] = (wt * jt).sum(axis=1, dtype=np.float64)
        wd = w * d
        g = np.column_stack([(wd * gx).sum(axis=1, dtype=np.float64),
                             (wd * gy).sum(axis=1, dtype=np.float64),
                             (wd * jt).sum(axis=1, dtype=np.float64)])
        spring = anchor * cur + 1e-9
        off = poses - start
        h[:, [0, 1, 2], [0, 1, 2]] += spring[:, None]
        g += spring[:, None] * off
        step = -np.linalg.solve(h, g[:, :, None])[:, :, 0]
        lin = np.hypot(step[:, 0], step[:, 1])
        f = np.minimum(1.0, 0.5 * trust * max_step / np.maximum(lin, 1e-12))
        f = np.minimum(f, 0.5 * trust * max_turn / np.maximum(np.abs(step[:, 2]), 1e-12))
        total = off + step * f[:, None]
        reach = np.hypot(total[:, 0], total[:, 1])
        total[:, :2] *= np.minimum(1.0, max_step / np.maximum(reach, 1e-12))[:, None]
        total[:, 2] = np.clip(total[:, 2], -max_turn, max_turn)
        cand = start + total
        nd, ngx, ngy, nrx, nry = evaluate(cand, rows)
        better = score(nd, sig) > cur * (1.0 + 1e-7)
        poses[better] = cand[better]
        d[better], gx[better], gy[better] = nd[better], ngx[better], ngy[better]
        rx[better], ry[better] = nrx[better], nry[better]
        trust[~better] *= 0.5
    return poses, score(d, float(sigma))
