"""Grid geometry and probability conventions shared by every module.

Conventions (docs/METHOD.md section 1):
- A grid array has shape (height, width) and is indexed ``[row, col]``; row 0 is the BOTTOM
  row (smallest y), as in nav_msgs/OccupancyGrid. Image files are flipped on read and write only.
- Inside the code occupancy is P(occupied) or its log-odds l = log(p / (1 - p)). The thesis's
  P(empty) values (p_wall, p_space, ISM 0.9/0.1) are converted at the configuration boundary
  with :func:`p_occ_from_p_empty`.
- The grid's origin is the world pose of the bottom-left corner of cell (0, 0); grids are axis
  aligned in their frame (origin yaw 0), as nav2 uses them.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from prior_slam.errors import ConfigError

LOG_ODDS_CLAMP = 10.0


def logit(p: np.ndarray | float) -> np.ndarray | float:
    """Log-odds of a probability (no clipping: callers keep p inside (0, 1))."""
    p = np.asarray(p, dtype=np.float64)
    return np.log(p / (1.0 - p))


def expit(l: np.ndarray | float) -> np.ndarray | float:
    """Probability from log-odds."""
    return 1.0 / (1.0 + np.exp(-np.asarray(l, dtype=np.float64)))


def p_occ_from_p_empty(p_empty: float) -> float:
    """Thesis convention (probability the cell is EMPTY) to ROS's P(occupied)."""
    return 1.0 - p_empty


def occupancy_values(p_occ: np.ndarray, unknown: np.ndarray | None = None) -> np.ndarray:
    """Graded OccupancyGrid data: round(100 * p_occ) as int8, -1 where ``unknown``."""
    data = np.rint(np.clip(p_occ, 0.0, 1.0) * 100.0).astype(np.int8)
    if unknown is not None:
        data[unknown] = -1
    return data


def trinary_values(p_occ: np.ndarray, occupied_thresh: float = 0.65,
                   free_thresh: float = 0.25, unknown: np.ndarray | None = None) -> np.ndarray:
    """Trinary OccupancyGrid data (0 free, 100 occupied, -1 unknown) that AMCL and costmaps read."""
    data = np.full(p_occ.shape, -1, dtype=np.int8)
    data[p_occ > occupied_thresh] = 100
    data[p_occ < free_thresh] = 0
    if unknown is not None:
        data[unknown] = -1
    return data


@dataclass(frozen=True)
class GridSpec:
    """Size and placement of an axis-aligned grid: cell (row 0, col 0) is bottom-left."""

    resolution: float
    width: int
    height: int
    origin_x: float = 0.0
    origin_y: float = 0.0

    def __post_init__(self) -> None:
        if not (math.isfinite(self.resolution) and self.resolution > 0):
            msg = f'grid resolution must be a positive number, got {self.resolution!r}'
            raise ConfigError(msg)
        if self.width < 1 or self.height < 1:
            msg = f'grid size must be at least 1 x 1 cells, got {self.width} x {self.height}'
            raise ConfigError(msg)
        if not (math.isfinite(self.origin_x) and math.isfinite(self.origin_y)):
            msg = f'grid origin must be finite, got ({self.origin_x!r}, {self.origin_y!r})'
            raise ConfigError(msg)

    @property
    def shape(self) -> tuple[int, int]:
        return (self.height, self.width)

    @property
    def size_m(self) -> tuple[float, float]:
        return (self.width * self.resolution, self.height * self.resolution)

    def world_to_cell(self, x: np.ndarray | float, y: np.ndarray | float
                      ) -> tuple[np.ndarray, np.ndarray]:
        """(row, col) integer indexes of the cells holding world points (may be outside)."""
        col = np.floor((np.asarray(x) - self.origin_x) / self.resolution).astype(np.int64)
        row = np.floor((np.asarray(y) - self.origin_y) / self.resolution).astype(np.int64)
        return row, col

    def cell_to_world(self, row: np.ndarray | float, col: np.ndarray | float
                      ) -> tuple[np.ndarray, np.ndarray]:
        """World (x, y) of cell centres."""
        x = self.origin_x + (np.asarray(col, dtype=np.float64) + 0.5) * self.resolution
        y = self.origin_y + (np.asarray(row, dtype=np.float64) + 0.5) * self.resolution
        return x, y

    def contains(self, row: np.ndarray, col: np.ndarray) -> np.ndarray:
        row = np.asarray(row)
        col = np.asarray(col)
        return (row >= 0) & (row < self.height) & (col >= 0) & (col < self.width)


CAST_RAYS_MAX_SAMPLES = 10_000_000  # bounds the memory one call may take (about 400 MB)


def cast_rays(occupied: np.ndarray, spec: GridSpec, x: float, y: float, angles: np.ndarray,
              max_range: float, step: float | None = None) -> np.ndarray:
    """Range from (x, y) along each world angle to the first occupied cell (vectorised march).

    ``occupied`` is a bool grid of ``spec``'s shape. Rays that leave the grid or reach
    ``max_range`` without a hit return +inf. The march samples every ``step`` metres (default
    a quarter cell), so the result is exact to within ``step``.
    """
    if occupied.shape != spec.shape:
        msg = f'occupied grid shape {occupied.shape} does not match spec {spec.shape}'
        raise ConfigError(msg)
    step = spec.resolution / 4.0 if step is None else step
    angles = np.asarray(angles, dtype=np.float64)
    for name, v in (('x', x), ('y', y), ('max_range', max_range), ('step', step)):
        if not math.isfinite(v):
            msg = f'cast_rays {name} must be finite, got {v!r}'
            raise ConfigError(msg)
    if not (max_range > 0 and step > 0):
        msg = f'cast_rays max_range and step must be > 0, got {max_range!r}, {step!r}'
        raise ConfigError(msg)
    if not np.isfinite(angles).all():
        raise ConfigError('cast_rays angles must be finite')
    if max(angles.size, 1) * (max_range / step) > CAST_RAYS_MAX_SAMPLES:
        msg = (f'cast_rays would take {angles.size} x {max_range / step:.0f} samples (more '
               f'than {CAST_RAYS_MAX_SAMPLES}): max_range {max_range!r} m is too long')
        raise ConfigError(msg)
    dists = np.arange(step, max_range + step * 0.5, step)
    if angles.size == 0 or dists.size == 0:
        return np.full(angles.size, np.inf)
    xs = x + np.cos(angles)[:, None] * dists[None, :]
    ys = y + np.sin(angles)[:, None] * dists[None, :]
    row, col = spec.world_to_cell(xs, ys)
    inside = spec.contains(row, col)
    hit = np.zeros(row.shape, dtype=bool)
    hit[inside] = occupied[row[inside], col[inside]]
    first = np.argmax(hit, axis=1)
    any_hit = hit[np.arange(len(angles)), first]
    out = np.full(len(angles), np.inf)
    out[any_hit] = dists[first[any_hit]]
    return out
