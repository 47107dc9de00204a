"""Measurement models: the likelihood field and the beam model, vectorised over particles.

The likelihood field holds, for every cell, the distance (m) from its centre to the nearest
occupied cell (log-odds > 0, so prior walls count before they are seen), capped at
``max_dist``. It is computed with OpenCV's exact Euclidean distance transform and refreshed only
around the cells a scan changed. Lookups interpolate bilinearly between cell centres, which makes
the field smooth enough for scan matching below the cell size.
"""
from __future__ import annotations

import math

import cv2
import numpy as np

from prior_slam.core.grid import GridSpec


def distance_transform(occupied: np.ndarray, resolution: float, max_dist: float) -> np.ndarray:
    """float32 distance (m) to the nearest True cell of ``occupied``, capped at ``max_dist``."""
    if not occupied.any():
        return np.full(occupied.shape, max_dist, dtype=np.float32)
    return exact_metres(cell_distances(occupied), resolution, max_dist)


def cell_distances(occupied: np.ndarray) -> np.ndarray:
    """OpenCV's float32 distance, in cells, to the nearest True cell (see distance_transform)."""
    # OpenCV measures to the zero pixels: the free cells as 1s, a byte view of the negation
    src = np.logical_not(occupied).view(np.uint8)
    return cv2.distanceTransform(src, cv2.DIST_L2, cv2.DIST_MASK_PRECISE)


def exact_metres(dist: np.ndarray, resolution: float, max_dist: float) -> np.ndarray:
    """:func:`cell_distances` output made exact and turned into capped metres (in place)."""
    # The exact distance in cells is the root of an integer (dr^2 + dc^2). OpenCV's float
    # result can differ in its last bit from call to call (its vector code depends on the
    # buffer's alignment), which made runs with the same seed drift apart: recover the
    # integer and take the root in numpy, so the field is bit-identical every time.
    # (float32 suffices: squares of at most ~cap cells are exact integers after rounding, and
    # IEEE multiply and sqrt are correctly rounded, so every step is reproducible.)
    np.minimum(dist, np.float32(max_dist / resolution + 1.0), out=dist)
    np.multiply(dist, dist, out=dist)
    np.rint(dist, out=dist)
    np.sqrt(dist, out=dist)
    np.multiply(dist, np.float32(resolution), out=dist)
    return np.minimum(dist, np.float32(max_dist), out=dist)


class LikelihoodField:
    """Capped distance-to-obstacle field over a grid, with local refresh and batched lookups."""

    def __init__(self, spec: GridSpec, occupied: np.ndarray, max_dist: float = 0.5) -> None:
        self.spec = spec
        self.max_dist = float(max_dist)
        self.dist = distance_transform(occupied, spec.resolution, self.max_dist)
        self.has_obstacles = bool(occupied.any())

    def refresh(self, spec: GridSpec, logodds: np.ndarray,
                window: tuple[int, int, int, int] | None, occupied_fn=None) -> None:  # noqa: ANN001
        """Follow a map that may have grown and whose occupancy changed inside ``window``.

        ``logodds`` is the map (occupied = log-odds > 0). Only the window grown by the cap
        distance is recomputed: cells further away keep their distance, because no change can
        reach them within ``max_dist``.
        """
        if spec != self.spec:
            dr = int(round((self.spec.origin_y - spec.origin_y) / spec.resolution))
            dc = int(round((self.spec.origin_x - spec.origin_x) / spec.resolution))
            dist = np.full(spec.shape, self.max_dist, dtype=np.float32)
            oh, ow = self.spec.height, self.spec.width
            dist[dr:dr + oh, dc:dc + ow] = self.dist
            self.dist, self.spec = dist, spec
            # the new cells next to the old edge are within the cap of the old obstacles:
            # recompute the old extent with its margin (once per growth, which is rare)
            self._recompute(spec, logodds, (dr, dr + oh, dc, dc + ow), occupied_fn)
        if window is None:
            return
        self._recompute(spec, logodds, window, occupied_fn)

    def _recompute(self, spec: GridSpec, logodds: np.ndarray,
                   window: tuple[int, int, int, int], occupied_fn=None) -> None:  # noqa: ANN001
        m = int(math.ceil(self.max_dist / spec.resolution)) + 2
        r0, r1, c0, c1 = window
        # the block the result is written to, and the bigger block it is computed from
        ir0, ir1 = max(r0 - m, 0), min(r1 + m, spec.height)
        ic0, ic1 = max(c0 - m, 0), min(c1 + m, spec.width)
        or0, or1 = max(ir0 - m, 0), min(ir1 + m, spec.height)
        oc0, oc1 = max(ic0 - m, 0), min(ic1 + m, spec.width)
        if occupied_fn is None:
            block = logodds[or0:or1, oc0:oc1] > 0.0
        else:   # occupied_fn((r0, r1, c0, c1)) -> bool block
            block = occupied_fn((or0, or1, oc0, oc1))
        d = distance_transform(block, spec.resolution, self.max_dist)
        self.dist[ir0:ir1, ic0:ic1] = d[ir0 - or0:ir1 - or0, ic0 - oc0:ic1 - oc0]
        self.has_obstacles = self.has_obstacles or bool(block.any())

    def distances(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        """Bilinearly interpolated distance at world points (``max_dist`` outside the grid)."""
        return bilinear(self.dist, self.spec, x, y, self.max_dist)


def _cell_corners(field: np.ndarray, spec: GridSpec, x: np.ndarray, y: np.ndarray,
                  layers: np.ndarray | None) -> tuple[np.ndarray, ...]:
    """The four cell-centre values around each point, its position inside them, and a mask of
    points outside the grid (their corners are clipped to the edge).

    ``field`` is an array (H, W), a stack (L, H, W) read through ``layers``, or an object with
    ``shape`` and ``corners(layers, r0, c0)`` (each particle's own field, patched)."""
    h, w = field.shape[-2:]
    inv = np.float32(1.0 / spec.resolution)
    fx = (np.asarray(x, dtype=np.float32) - np.float32(spec.origin_x)) * inv - np.float32(0.5)
    fy = (np.asarray(y, dtype=np.float32) - np.float32(spec.origin_y)) * inv - np.float32(0.5)
    c0f = np.floor(fx)
    r0f = np.floor(fy)
    tx = fx - c0f
    ty = fy - r0f
    c0 = c0f.astype(np.int64)
    r0 = r0f.astype(np.int64)
    outside_mask = (c0 < 0) | (r0 < 0) | (c0 >= w - 1) | (r0 >= h - 1)
    np.clip(c0, 0, w - 2, out=c0)
    np.clip(r0, 0, h - 2, out=r0)
    if not isinstance(field, np.ndarray):     # a per-particle field (core/particle_maps.py)
        return (*field.corners(layers, r0, c0), tx, ty, outside_mask)
    flat = field.reshape(-1)
    idx = r0 * w + c0
    if layers is not None:
        idx += (np.asarray(layers, dtype=np.int64) * (h * w))[:, None]
    return (flat[idx], flat[idx + 1], flat[idx + w], flat[idx + (w + 1)], tx, ty,
            outside_mask)


def bilinear(field: np.ndarray, spec: GridSpec, x: np.ndarray, y: np.ndarray,
             outside: float, layers: np.ndarray | None = None) -> np.ndarray:
    """Values of a cell-centred ``field`` at world points, bilinear, ``outside`` beyond it.

    With ``layers`` (one index per row of ``x``), ``field`` is a stack (L, H, W) and row i of
    the points reads layer ``layers[i]``: one gather for many particles' own fields.
    """
    v00, v01, v10, v11, tx, ty, outside_mask = _cell_corners(field, spec, x, y, layers)
    top = v00 + (v01 - v00) * tx
    bot = v10 + (v11 - v10) * tx
    out = top + (bot - top) * ty
    if outside_mask.any():
        out[outside_mask] = outside
    return out


def transform_points(poses: np.ndarray, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """World x, y (N, B) of robot-frame ``points`` (B, 2) seen from each of ``poses`` (N, 3)."""
    c = np.cos(poses[:, 2]).astype(np.float32)[:, None]
    s = np.sin(poses[:, 2]).astype(np.float32)[:, None]
    pts = np.asarray(points, dtype=np.float32)
    px, py = pts[None, :, 0], pts[None, :, 1]
    x0 = poses[:, 0:1].astype(np.float32)
    y0 = poses[:, 1:2].astype(np.float32)
    return x0 + c * px - s * py, y0 + s * px + c * py


def likelihood_field_log_likelihood(field: LikelihoodField, poses: np.ndarray,
                                    points: np.ndarray, sigma: float, z_hit: float = 0.9,
                                    z_rand: float = 0.1) -> np.ndarray:
    """Per-particle log p(z | x, m) of the likelihood-field model (Thrun ch. 6.4).

    p(beam) = z_hit exp(-d^2 / 2 sigma^2) + z_rand, with d the distance from the beam's end
    point to the nearest obstacle; the constant normalisers are dropped (they cancel).
    """
    if len(points) == 0:
        return np.zeros(len(poses))
    x, y = transform_points(poses, points)
    d = field.distances(x, y)
    p = z_hit * np.exp(-(d * d) / (2.0 * sigma * sigma)) + z_rand
    return np.log(p).sum(axis=1)


def cast_ranges(field: LikelihoodField, origins: np.ndarray, angles: np.ndarray,
                max_range: float, iterations: int = 48) -> np.ndarray:
    """Expected ranges (M, B) by sphere tracing the distance field from ``origins`` (M, 3).

    Each step advances by the distance to the nearest obstacle (at least half a cell), so a
    ray crosses open space in a few steps; rays that reach ``max_range`` return it.
    """
    res = field.spec.resolution
    a = origins[:, 2:3] + angles[None, :]
    ca, sa = np.cos(a), np.sin(a)
    t = np.zeros(a.shape)
    done = np.zeros(a.shape, dtype=bool)
    for _ in range(iterations):
        x = origins[:, 0:1] + ca * t
        y = origins[:, 1:2] + sa * t
        d = field.distances(x, y).astype(np.float64)
        hit = d < 0.5 * res
        done |= hit | (t >= max_range)
        if done.all():
            break
        t = np.where(done, t, t + np.maximum(d - 0.5 * res, 0.5 * res))
    return np.minimum(t, max_range)


def beam_log_likelihood(field: LikelihoodField, poses: np.ndarray, sensor: tuple[float, ...],
                        angles: np.ndarray, ranges: np.ndarray, max_range: float,
                        sigma: float = 0.1, z_hit: float = 0.8, z_short: float = 0.05,
                        z_max: float = 0.05, z_rand: float = 0.1, lambda_short: float = 0.5
                        ) -> np.ndarray:
    """Per-particle log p(z | x, m) of the beam model (Thrun ch. 6.3) on the distance field.

    ``ranges`` (B,) are the measured ranges of the beams at sensor-frame ``angles``, +inf for
    no return (scored by z_max).
    """
    if len(angles) == 0:
        return np.zeros(len(poses))
    sx, sy, syaw = sensor
    c, s = np.cos(poses[:, 2]), np.sin(poses[:, 2])
    origins = np.column_stack([poses[:, 0] + c * sx - s * sy, poses[:, 1] + s * sx + c * sy,
                               poses[:, 2] + syaw])
    expected = cast_ranges(field, origins, angles, max_range)
    z = np.broadcast_to(np.minimum(ranges, max_range), expected.shape)
    no_return = np.broadcast_to(~np.isfinite(ranges) | (ranges >= max_range), expected.shape)
    p_hit = np.exp(-0.5 * ((z - expected) / sigma) ** 2) / (sigma * math.sqrt(2 * math.pi))
    p_short = np.where(z <= expected, lambda_short * np.exp(-lambda_short * z), 0.0)
    p = z_hit * p_hit + z_short * p_short + z_rand / max_range
    p = np.where(no_return, z_max + z_rand / max_range, p)
    return np.log(p).sum(axis=1)


def bilinear_with_gradient(field: np.ndarray, spec: GridSpec, x: np.ndarray, y: np.ndarray,
                           outside: float, layers: np.ndarray | None = None
                           ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """:func:`bilinear` values and their world-frame gradient (d/dx, d/dy) from one gather.

    The gradient is that of the bilinear interpolant inside the cell (exact, piecewise
    linear); points outside the grid read ``outside`` with a zero gradient.
    """
    v00, v01, v10, v11, tx, ty, outside_mask = _cell_corners(field, spec, x, y, layers)
    inv = np.float32(1.0 / spec.resolution)
    top = v00 + (v01 - v00) * tx
    bot = v10 + (v11 - v10) * tx
    out = top + (bot - top) * ty
    gx = ((v01 - v00) + ((v11 - v10) - (v01 - v00)) * ty) * inv
    gy = (bot - top) * inv
    if outside_mask.any():
        out[outside_mask] = outside
        gx[outside_mask] = 0.0
        gy[outside_mask] = 0.0
    return out, gx, gy
