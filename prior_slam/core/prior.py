"""The informative prior grid of a floor plan (docs/METHOD.md section 2).

A cell is a wall when the fraction of its area covered by wall pixels is at least
``wall_fraction`` (default: any wall pixel). Wall cells get P(empty) = p_wall, the rest of the
building p_space; outside the building outline the prior is 0.5 (unknown) or p_space. The
thesis's P(empty) parameters are turned into P(occupied) here, at the configuration boundary,
and kept away from 0 and 1 (clamp to [0.1, 0.9] by default, or the thesis's multiply by 0.9).

Geometry: plan pixel (col c, row r counted from the top) of a drawing h pixels high covers
plan-frame x in [c, c + 1) * res and y in [h - r - 1, h - r) * res; the plan frame is placed
in the map frame by its origin (x, y, yaw), the pose of the bottom-left corner of the drawing,
as in a nav2 map YAML. The grid is axis aligned in the map frame and covers the drawing's
extent; a rotated drawing is rotated into it.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import cv2
import numpy as np

from prior_slam.core.grid import GridSpec, p_occ_from_p_empty
from prior_slam.core.walls import MODES as EXTRACTIONS
from prior_slam.core.walls import WallConfig, enclosing_rectangle, extract_walls
from prior_slam.errors import ConfigError
from prior_slam.io.plan import FloorPlan

KEEP_AWAY = ('clamp', 'multiply')
OUTSIDE = ('unknown', 'space')
PRIOR_MODES = ('informative', 'uninformative')
CLAMP_RANGE = (0.1, 0.9)
MULTIPLY_FACTOR = 0.9


def _number(name: str, value: object) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        msg = f'prior config field {name!r} must be a number, got {value!r}'
        raise ConfigError(msg)
    v = float(value)
    if not math.isfinite(v):
        msg = f'prior config field {name!r} must be finite, got {value!r}'
        raise ConfigError(msg)
    return v


@dataclass
class PriorConfig:
    """How a plan becomes a prior. p_wall and p_space are P(cell is EMPTY), as in the thesis."""

    resolution: float = 0.05           # metres per grid cell
    wall_fraction: float = 0.0         # wall cell if wall-pixel fraction >= this (0: any pixel)
    p_wall: float = 0.2                # P(empty) of a wall cell
    p_space: float = 0.9               # P(empty) of a free cell inside the building
    keep_away: str = 'clamp'           # 'clamp' to [0.1, 0.9] or 'multiply' by 0.9
    outside: str = 'unknown'           # outside the building outline: 'unknown' (0.5) | 'space'
    mode: str = 'informative'          # or 'uninformative' (0.5 everywhere)
    extraction: str = 'extracted'      # or 'as_is' (every dark pixel is a wall)
    allow_unusual: bool = False        # allow p_wall / p_space outside 0 < p_wall < .5 < p_space < 1
    max_door_width: float = 1.5        # metres: gaps the building outline bridges
    walls: WallConfig = field(default_factory=WallConfig)

    def validate(self) -> None:
        res = _number('resolution', self.resolution)
        if not res > 0:
            msg = f"prior config field 'resolution' must be > 0, got {self.resolution!r}"
            raise ConfigError(msg)
        f = _number('wall_fraction', self.wall_fraction)
        if not 0.0 <= f <= 1.0:
            msg = f"prior config field 'wall_fraction' must be in [0, 1], got {f!r}"
            raise ConfigError(msg)
        if not _number('max_door_width', self.max_door_width) >= 0:
            msg = f"prior config field 'max_door_width' must be >= 0, got {self.max_door_width!r}"
            raise ConfigError(msg)
        for name, allowed in (('keep_away', KEEP_AWAY), ('outside', OUTSIDE),
                              ('mode', PRIOR_MODES), ('extraction', EXTRACTIONS)):
            if getattr(self, name) not in allowed:
                msg = (f'prior config field {name!r} must be one of {list(allowed)}, '
                       f'got {getattr(self, name)!r}')
                raise ConfigError(msg)
        pw = _number('p_wall', self.p_wall)
        ps = _number('p_space', self.p_space)
        for name, v in (('p_wall', pw), ('p_space', ps)):
            if not 0.0 <= v <= 1.0:
                msg = f'prior config field {name!r} must be a probability in [0, 1], got {v!r}'
                raise ConfigError(msg)
        if not self.allow_unusual:
            if not 0.0 < pw < 0.5:
                msg = (f"prior config field 'p_wall' (P(empty) of a wall cell) must be in "
                       f'(0, 0.5), got {pw!r}; set allow_unusual to use it anyway')
                raise ConfigError(msg)
            if not 0.5 < ps < 1.0:
                msg = (f"prior config field 'p_space' (P(empty) of free space) must be in "
                       f'(0.5, 1), got {ps!r}; set allow_unusual to use it anyway')
                raise ConfigError(msg)
        for name, v in (('p_wall', pw), ('p_space', ps)):
            kept = self.keep_away_from_bounds(v)
            if not 0.0 < kept < 1.0:
                msg = (f'prior config field {name!r} = {v!r} gives P(empty) {kept!r} after '
                       f"keep_away {self.keep_away!r}; the prior must stay inside (0, 1)")
                raise ConfigError(msg)
        self.walls.validate()

    def keep_away_from_bounds(self, p_empty: float) -> float:
        """P(empty) kept away from 0 and 1: clamp to [0.1, 0.9] or multiply by 0.9."""
        if self.keep_away == 'multiply':
            return p_empty * MULTIPLY_FACTOR
        return min(max(p_empty, CLAMP_RANGE[0]), CLAMP_RANGE[1])

    @property
    def p_occ_wall(self) -> float:
        return p_occ_from_p_empty(self.keep_away_from_bounds(self.p_wall))

    @property
    def p_occ_space(self) -> float:
        return p_occ_from_p_empty(self.keep_away_from_bounds(self.p_space))


@dataclass
class PriorGrid:
    """A prior map: P(occupied) per cell, bottom row first, with what it was made of."""

    p_occ: np.ndarray      # float64 (H, W), row 0 = bottom (smallest y)
    spec: GridSpec
    walls: np.ndarray      # bool (H, W): cells the plan marks as wall
    inside: np.ndarray     # bool (H, W): cells inside the building outline
    unknown: np.ndarray    # bool (H, W): cells published as unknown (-1)

    def __post_init__(self) -> None:
        for name in ('p_occ', 'walls', 'inside', 'unknown'):
            a = getattr(self, name)
            if a.shape != self.spec.shape:
                msg = f'prior grid {name} shape {a.shape} does not match grid {self.spec.shape}'
                raise ConfigError(msg)


# --- geometry ------------------------------------------------------------------------------

def _plan_corners(plan: FloorPlan) -> np.ndarray:
    """Map-frame corners of the drawing: (4, 2)."""
    w_m, h_m = plan.size_m
    ox, oy, yaw = plan.origin
    c, s = math.cos(yaw), math.sin(yaw)
    local = np.array([[0.0, 0.0], [w_m, 0.0], [w_m, h_m], [0.0, h_m]])
    return local @ np.array([[c, s], [-s, c]]) + np.array([ox, oy])


# 10^8 cells: 500 m x 500 m at 0.05 m, far beyond a building; a prior grid costs ~20 bytes a cell
# while it is built, so a resolution typo (2 for 0.02 m per pixel) is refused, not run out of
# memory.
MAX_PRIOR_CELLS = 100_000_000


def plan_grid_spec(plan: FloorPlan, resolution: float) -> GridSpec:
    """The axis-aligned grid covering the drawing's extent in the map frame.

    For an unrotated plan the grid's origin is the plan's origin, so grid cells line up with
    the drawing's bottom-left corner exactly.
    """
    if not (math.isfinite(resolution) and resolution > 0):
        msg = f"prior config field 'resolution' must be > 0, got {resolution!r}"
        raise ConfigError(msg)
    corners = _plan_corners(plan)
    lo = corners.min(axis=0)
    hi = corners.max(axis=0)
    if abs(plan.origin[2]) < 1e-12:
        lo = np.array(plan.origin[:2], dtype=np.float64)
    span = (hi - lo) / resolution
    width = max(1, int(math.ceil(span[0] - 1e-9)))
    height = max(1, int(math.ceil(span[1] - 1e-9)))
    if width * height > MAX_PRIOR_CELLS:
        extent = hi - lo
        msg = (f'the prior of this drawing ({extent[0]:.4g} m x {extent[1]:.4g} m) at '
               f'{resolution!r} m per cell would be {width} x {height} cells, over the '
               f'{MAX_PRIOR_CELLS:.0e} a prior may have: check the plan\'s resolution (metres '
               'per pixel) and the prior resolution')
        raise ConfigError(msg)
    return GridSpec(resolution, width, height, float(lo[0]), float(lo[1]))


def _fraction_axis(edges_px: np.ndarray, n_px: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Sparse weights (cell, pixel, overlap in pixels) of pixels [i, i+1) over cell edges."""
    cells, pix, wts = [], [], []
    for k in range(len(edges_px) - 1):
        a, b = edges_px[k], edges_px[k + 1]
        i0 = max(0, int(math.floor(a)))
        i1 = min(n_px, int(math.ceil(b)))
        if i1 <= i0:
            continue
        i = np.arange(i0, i1)
        w = np.minimum(i + 1, b) - np.maximum(i, a)
        ok = w > 1e-9
        cells.append(np.full(int(ok.sum()), k))
        pix.append(i[ok])
        wts.append(w[ok])
    if not cells:
        return np.zeros(0, int), np.zeros(0, int), np.zeros(0)
    return np.concatenate(cells), np.concatenate(pix), np.concatenate(wts)


def _area_fractions(mask_bottom_first: np.ndarray, px_w: float, px_h: float, x0: float,
                    y0: float, spec: GridSpec) -> np.ndarray:
    """Fraction of each cell's area covered by an axis-aligned raster of px_w x px_h pixels.

    The raster's pixel (row 0 = bottom, col 0) has its lower-left corner at (x0, y0). Exact
    (pixel-area weighted) for any ratio of pixel to cell size: rows are summed with per-cell
    overlap weights, then columns through the same weights on a running sum.
    """
    h, w = mask_bottom_first.shape
    edges_y = (spec.origin_y + np.arange(spec.height + 1) * spec.resolution - y0) / px_h
    edges_x = (spec.origin_x + np.arange(spec.width + 1) * spec.resolution - x0) / px_w
    m = mask_bottom_first
    cy, py, wy = _fraction_axis(edges_y, h)
    rows = np.zeros((spec.height, w), dtype=np.float64)
    if cy.size:
        # Cell-row sums of the pixel rows, weighted by overlap, in chunks of cell rows (each
        # pixel row touches at most a few cells, so this is one pass over the raster).
        step = 64
        for k0 in range(0, spec.height, step):
            sel = (cy >= k0) & (cy < k0 + step)
            if not sel.any():
                continue
            c_sel, p_sel, w_sel = cy[sel], py[sel], wy[sel]
            contrib = m[p_sel].astype(np.float32) * w_sel[:, None].astype(np.float32)
            starts = np.flatnonzero(np.r_[True, c_sel[1:] != c_sel[:-1]])
            rows[c_sel[starts]] = np.add.reduceat(contrib, starts, axis=0)
    # Columns: a running sum along x, sampled at the (fractional) cell edges.
    csum = np.zeros((spec.height, w + 1), dtype=np.float64)
    np.cumsum(rows, axis=1, out=csum[:, 1:])
    ex = np.clip(edges_x, 0.0, float(w))
    i = np.minimum(np.floor(ex).astype(np.int64), w - 1)
    t = ex - i
    at = csum[:, i] * (1.0 - t) + csum[:, np.minimum(i + 1, w)] * t
    covered = np.diff(at, axis=1)
    cell_px = spec.resolution * spec.resolution / (px_w * px_h)
    return np.clip(covered / cell_px, 0.0, 1.0)


FRACTION_TOLERANCE = 1e-6    # of a cell's area: far below one pixel of any drawing


def rasterise_mask(mask_top_first: np.ndarray, plan: FloorPlan, spec: GridSpec,
                   wall_fraction: float = 0.0) -> np.ndarray:
    """Bool (H, W) grid cells of ``spec`` whose wall-pixel fraction is >= ``wall_fraction``.

    ``mask_top_first`` is a plan-pixel mask (h, w) in the drawing's row order. The plan's origin
    (x, y, yaw) places it in the map frame; ``wall_fraction`` 0 means any wall pixel. A mask of
    another size is taken to cover the whole drawing (a shrunk or enlarged copy of it).
    """
    if mask_top_first.ndim != 2 or mask_top_first.size == 0:
        msg = f'mask must be a non-empty 2-D array, got shape {mask_top_first.shape}'
        raise ConfigError(msg)
    if not 0.0 <= wall_fraction <= 1.0:
        msg = f"field 'wall_fraction' must be in [0, 1], got {wall_fraction!r}"
        raise ConfigError(msg)
    frac = cell_fractions(mask_top_first, plan, spec)
    if wall_fraction <= 0.0:
        return frac > 1e-6
    # the fractions are summed from float32 pixel weights (half the memory of a large
    # drawing's rows): a cell wholly under ink can come to 1 - 6e-8, which must still count
    return frac >= wall_fraction - FRACTION_TOLERANCE


def cell_fractions(mask_top_first: np.ndarray, plan: FloorPlan, spec: GridSpec) -> np.ndarray:
    """Float (H, W) fraction of each grid cell covered by the mask over the drawing."""
    w_m, h_m = plan.size_m
    mh, mw = mask_top_first.shape
    px_w, px_h = w_m / mw, h_m / mh
    ox, oy, yaw = plan.origin
    mask = np.flipud(np.asarray(mask_top_first, dtype=bool))
    if abs(yaw) < 1e-12:
        return _area_fractions(mask, px_w, px_h, ox, oy, spec)
    # Rotate the drawing into an axis-aligned raster at its own pixel size (nearest pixel: a
    # pixel is ink or not, so a wall keeps its width and a one-pixel line stays unbroken; a
    # linear interpolation's faint fringe would count as "any wall pixel" and widen every
    # rotated wall by up to a cell), then take exact area fractions of that raster.
    px = min(px_w, px_h)
    corners = _plan_corners(plan)
    lo = corners.min(axis=0)
    hi = corners.max(axis=0)
    rw = max(1, int(math.ceil((hi[0] - lo[0]) / px - 1e-9)))
    rh = max(1, int(math.ceil((hi[1] - lo[1]) / px - 1e-9)))
    c, s = math.cos(yaw), math.sin(yaw)
    # Destination pixel corner (u, v) (v up) is world lo + (u, v) px; the source pixel
    # (bottom-first) of world point q is R^T (q - o) / (px_w, px_h).
    t = lo - np.array([ox, oy])
    inv = np.array([[c * px / px_w, s * px / px_w, (c * t[0] + s * t[1]) / px_w],
                    [-s * px / px_h, c * px / px_h, (-s * t[0] + c * t[1]) / px_h]])
    # OpenCV samples at pixel centres: shift by half a pixel on both sides.
    half = np.array([0.5, 0.5])
    inv[:, 2] += inv[:, :2] @ half - half
    rot = cv2.warpAffine(mask.astype(np.float32), inv, (rw, rh),
                         flags=cv2.INTER_NEAREST | cv2.WARP_INVERSE_MAP,
                         borderMode=cv2.BORDER_CONSTANT, borderValue=0.0)
    return _area_fractions(rot, px, px, float(lo[0]), float(lo[1]), spec)


def _runs(mask: np.ndarray, axis: int) -> np.ndarray:
    """Per True cell, the length of the run of True cells it lies in along ``axis`` (0:
    down the columns, 1: along the rows); 0 elsewhere."""
    m = mask if axis == 1 else mask.T
    h, w = m.shape
    d = np.diff(np.pad(m.astype(np.int8), ((0, 0), (1, 1))), axis=1)
    r0, c0 = np.nonzero(d == 1)
    _, c1 = np.nonzero(d == -1)          # row-major: each run's end follows its start
    delta = np.zeros((h, w + 1), np.int64)
    np.add.at(delta, (r0, c0), c1 - c0)
    np.add.at(delta, (r0, c1), -(c1 - c0))
    out = np.cumsum(delta, axis=1)[:, :w]
    return out if axis == 1 else out.T


def _sheet_frame(walls: np.ndarray, spec: GridSpec, max_door_width: float
                 ) -> np.ndarray | None:
    """The walls without the drawing's sheet frame, or None when there is no frame.

    A drawing sheet's frame (and the title block joined to it) is line work around the whole
    building: taken for the building's outline it makes the space between them inside, and
    the prior calls it free. The frame is the wall piece with the largest box when it is a
    rectangle holding all the other walls, drawn thinner than they are, not touching what
    they enclose, and what they enclose on their own is a large part of its inside (30 % or
    more). A building's outer wall is as thick as its other walls, and a core standing free
    inside an open-plan floor mostly encloses far less than that share.
    """
    found = enclosing_rectangle(walls)
    if found is None:
        return None
    frame, outer, (x, y, w, h) = found
    others = walls & ~frame
    # A frame is a drawn line, thinner than the walls (a building's closed outer wall round a
    # detached core or a ring of rooms is as thick as its other walls). Its thickness is read
    # where it runs along its box's edges (what is joined to it, a title block or dimension
    # lines filled as walls, does not count); the walls' is the cells' typical short run.
    rows_run, cols_run = _runs(frame, 1), _runs(frame, 0)
    edge = np.concatenate([cols_run[y, x:x + w], cols_run[y + h - 1, x:x + w],
                           rows_run[y:y + h, x], rows_run[y:y + h, x + w - 1]])
    edge = edge[edge > 0]
    if not len(edge):
        return None
    wall_runs = np.minimum(_runs(others, 1), _runs(others, 0))[others]
    if float(np.median(edge)) >= 0.75 * float(np.median(wall_runs)):
        return None
    enclosed = _inside_outline(others, spec, max_door_width) & ~others
    if np.count_nonzero(enclosed) < 0.3 * np.count_nonzero(outer & ~frame):
        return None
    near = cv2.dilate(frame.view(np.uint8), np.ones((5, 5), np.uint8)).view(bool)
    if (near & enclosed).any():
        return None
    return others


def _inside_outline(walls: np.ndarray, spec: GridSpec, max_door_width: float,
                    frames: int = 2) -> np.ndarray:
    """Cells inside the building outline: walls with doorways bridged, holes filled; a sheet
    frame around the building (up to ``frames`` of them) is not its outline."""
    if not walls.any():
        return np.zeros(walls.shape, dtype=bool)
    if frames > 0:
        building = _sheet_frame(walls, spec, max_door_width)
        if building is not None:
            return _inside_outline(building, spec, max_door_width, frames - 1) | walls
    k = max(1, int(math.ceil(max_door_width / spec.resolution)))
    pad = k + 1
    w = np.pad(walls.astype(np.uint8), pad)
    closed = cv2.morphologyEx(w, cv2.MORPH_CLOSE, np.ones((k, k), np.uint8))
    # The closing bridges gaps along a wall, not a gap at an outside corner (both walls
    # stopping short of it, or a dashed outline): there the outside is what a disc as wide as
    # a doorway can reach from the border, plus half its radius (the disc does not fit into
    # the building's own concave outside corners). Flood the outside from the (padded)
    # border within that; what it cannot reach is inside.
    free = (closed == 0).view(np.uint8)
    r = max(1, k // 2)
    disc = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * r + 1, 2 * r + 1))
    centres = cv2.erode(free, disc)
    reach = np.zeros((centres.shape[0] + 2, centres.shape[1] + 2), np.uint8)
    if centres[0, 0]:
        cv2.floodFill(centres, reach, (0, 0), 2)
    allowed = cv2.bitwise_and(free, cv2.dilate((centres == 2).view(np.uint8), disc))
    step = cv2.getStructuringElement(cv2.MORPH_CROSS, (3, 3))
    for _ in range((r + 1) // 2):   # the fringe grows through free cells only, never a wall
        allowed = cv2.bitwise_and(free, cv2.dilate(allowed, step))
    flood = np.where(allowed > 0, 0, 1).astype(np.uint8)
    ff_mask = np.zeros((flood.shape[0] + 2, flood.shape[1] + 2), np.uint8)
    cv2.floodFill(flood, ff_mask, (0, 0), 2)
    inside = (flood != 2)[pad:-pad, pad:-pad]
    if np.count_nonzero(inside & ~walls) == 0:
        # Nothing enclosed (a drawing of loose wall pieces): the walls' convex hull.
        pts = cv2.findNonZero(walls.astype(np.uint8))
        hull = cv2.convexHull(pts)
        hull_mask = np.zeros(walls.shape, np.uint8)
        cv2.fillConvexPoly(hull_mask, hull, 1)
        inside = hull_mask.astype(bool)
    return inside | walls


def uninformative_prior(spec: GridSpec) -> PriorGrid:
    """0.5 everywhere: the usual occupancy-grid start (every cell unknown)."""
    shape = spec.shape
    return PriorGrid(p_occ=np.full(shape, 0.5), spec=spec, walls=np.zeros(shape, bool),
                     inside=np.ones(shape, bool), unknown=np.ones(shape, bool))


def build_prior(plan: FloorPlan, config: PriorConfig | None = None,
                walls_top_first: np.ndarray | None = None) -> PriorGrid:
    """The prior grid of ``plan``; ``walls_top_first`` skips the extraction when given."""
    cfg = PriorConfig() if config is None else config
    cfg.validate()
    spec = plan_grid_spec(plan, cfg.resolution)
    if cfg.mode == 'uninformative':
        return uninformative_prior(spec)
    if walls_top_first is None:
        # The extraction's own (coarser) raster covers the same drawing: rasterise it directly.
        walls_top_first = extract_walls(plan, cfg.extraction, cfg.walls, full_size=False)
    walls = rasterise_mask(walls_top_first, plan, spec, cfg.wall_fraction)
    inside = _inside_outline(walls, spec, cfg.max_door_width)
    p = np.full(spec.shape, cfg.p_occ_space, dtype=np.float64)
    p[walls] = cfg.p_occ_wall
    unknown = np.zeros(spec.shape, dtype=bool)
    if cfg.outside == 'unknown':
        p[~inside] = 0.5
        unknown = ~inside
    return PriorGrid(p_occ=p, spec=spec, walls=walls, inside=inside, unknown=unknown)
