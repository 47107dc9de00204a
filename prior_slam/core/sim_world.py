"""The 3-D world a simulated robot drives through, built from a floor plan.

The walls of the plan (a bool mask in the plan image's row order, top row first, as
:func:`prior_slam.core.walls.extract_walls` returns it) are extruded to ``wall_height``; the
floor is the plane z = 0; clutter boxes (furniture the plan does not show) stand on the floor
with their own heights. The world is a height field on a raster in the map frame: each cell
holds the height of what stands on it (0 = free floor).

Alterations make the building differ from its drawing (the situation a discrepancy check
looks for). Each is an axis-aligned rectangle in map metres:

- ``remove_wall:x0,y0,x1,y1``: the wall inside the rectangle is not built;
- ``add_box:x0,y0,x1,y1``: a full-height block (pillar, new partition) the plan does not show;
- ``block_door:x0,y0,x1,y1``: the rectangle (a doorway) is closed by a full-height wall;
- ``shift_wall:x0,y0,x1,y1,dx,dy``: the wall inside the rectangle stands (dx, dy) metres away.

Alterations change the true building, so they are part of the true grid; clutter is not (the
true grid is the layout, as the thesis scores maps against the building's walls).
"""
from __future__ import annotations

import math
import re
from dataclasses import dataclass, field

import numpy as np

from prior_slam.core.grid import GridSpec
from prior_slam.errors import ConfigError

ALTERATIONS = {'remove_wall': 4, 'add_box': 4, 'block_door': 4, 'shift_wall': 6}


@dataclass(frozen=True)
class Box:
    """A box standing on the floor: centre (x, y) in the map frame, size, yaw, height (m)."""

    x: float
    y: float
    size_x: float
    size_y: float
    height: float
    yaw: float = 0.0

    def __post_init__(self) -> None:
        for name in ('x', 'y', 'size_x', 'size_y', 'height', 'yaw'):
            v = float(getattr(self, name))
            if not math.isfinite(v):
                msg = f'box field {name!r} must be finite, got {v!r}'
                raise ConfigError(msg)
        for name in ('size_x', 'size_y', 'height'):
            if float(getattr(self, name)) <= 0.0:
                msg = f'box field {name!r} must be > 0, got {getattr(self, name)!r}'
                raise ConfigError(msg)

    def contains(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        c, s = math.cos(self.yaw), math.sin(self.yaw)
        dx, dy = np.asarray(x) - self.x, np.asarray(y) - self.y
        u, v = c * dx + s * dy, -s * dx + c * dy
        return (np.abs(u) <= self.size_x / 2.0) & (np.abs(v) <= self.size_y / 2.0)


@dataclass(frozen=True)
class Alteration:
    """One change of the building against its drawing (see the module docstring)."""

    kind: str
    values: tuple[float, ...]

    def __post_init__(self) -> None:
        if self.kind not in ALTERATIONS:
            msg = f'alteration kind must be one of {sorted(ALTERATIONS)}, got {self.kind!r}'
            raise ConfigError(msg)
        if len(self.values) != ALTERATIONS[self.kind]:
            msg = (f'alteration {self.kind!r} needs {ALTERATIONS[self.kind]} numbers, got '
                   f'{len(self.values)}: {self.values!r}')
            raise ConfigError(msg)
        if not all(math.isfinite(v) for v in self.values):
            msg = f'alteration {self.kind!r} values must be finite, got {self.values!r}'
            raise ConfigError(msg)
        x0, y0, x1, y1 = self.values[:4]
        if x0 == x1 or y0 == y1:
            msg = f'alteration {self.kind!r} rectangle is empty: {self.values[:4]!r}'
            raise ConfigError(msg)

    @property
    def rect(self) -> tuple[float, float, float, float]:
        x0, y0, x1, y1 = self.values[:4]
        return min(x0, x1), min(y0, y1), max(x0, x1), max(y0, y1)


def parse_alterations(text: str) -> list[Alteration]:
    """Alterations from ``kind:v,v,v,v[,kind:v,...]`` (``;`` also separates them)."""
    out: list[Alteration] = []
    for item in re.split(r'[;,]\s*(?=[A-Za-z_]+:)|;', text.strip()):
        item = item.strip()
        if not item:
            continue
        kind, sep, rest = item.partition(':')
        if not sep:
            msg = f'alteration must look like kind:x0,y0,x1,y1, got {item!r}'
            raise ConfigError(msg)
        try:
            values = tuple(float(v) for v in rest.split(',') if v.strip())
        except ValueError as err:
            msg = f'alteration {kind!r} values must be numbers, got {rest!r}'
            raise ConfigError(msg) from err
        out.append(Alteration(kind.strip(), values))
    return out


@dataclass(frozen=True)
class PlanFrame:
    """Where a plan image lies in the map frame (its YAML's resolution and origin)."""

    resolution: float
    shape: tuple[int, int]                     # (rows, cols) of the image
    origin: tuple[float, float, float] = (0.0, 0.0, 0.0)

    def pixel_centres_to_map(self, row: np.ndarray, col: np.ndarray
                             ) -> tuple[np.ndarray, np.ndarray]:
        """Map (x, y) of image pixel centres (row counted from the top)."""
        h = self.shape[0]
        u = (np.asarray(col, dtype=np.float64) + 0.5) * self.resolution
        v = (h - np.asarray(row, dtype=np.float64) - 0.5) * self.resolution
        ox, oy, yaw = self.origin
        c, s = math.cos(yaw), math.sin(yaw)
        return ox + c * u - s * v, oy + s * u + c * v

    def map_to_pixel(self, x: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(row from top, col) integer image pixels holding map points (may be outside)."""
        ox, oy, yaw = self.origin
        c, s = math.cos(yaw), math.sin(yaw)
        dx, dy = np.asarray(x, dtype=np.float64) - ox, np.asarray(y, dtype=np.float64) - oy
        u, v = c * dx + s * dy, -s * dx + c * dy
        col = np.floor(u / self.resolution).astype(np.int64)
        row = self.shape[0] - 1 - np.floor(v / self.resolution).astype(np.int64)
        return row, col

    def render_spec(self) -> GridSpec:
        """An axis-aligned grid at the plan's resolution covering the whole image."""
        h, w = self.shape
        ox, oy, yaw = self.origin
        if abs(yaw) < 1e-12:
            return GridSpec(self.resolution, w, h, ox, oy)
        corners_u = np.array([0.0, w, w, 0.0]) * self.resolution
        corners_v = np.array([0.0, 0.0, h, h]) * self.resolution
        c, s = math.cos(yaw), math.sin(yaw)
        xs, ys = ox + c * corners_u - s * corners_v, oy + s * corners_u + c * corners_v
        x0, y0 = float(xs.min()), float(ys.min())
        width = max(1, math.ceil((float(xs.max()) - x0) / self.resolution))
        height = max(1, math.ceil((float(ys.max()) - y0) / self.resolution))
        return GridSpec(self.resolution, width, height, x0, y0)


def _window(frame: PlanFrame, rect: tuple[float, float, float, float]
            ) -> tuple[slice, slice]:
    """Image rows and columns holding every pixel whose centre may fall in the map-frame
    rectangle (x0, y0, x1, y1): the box of its corners' pixels, a pixel wider."""
    x0, y0, x1, y1 = rect
    r, c = frame.map_to_pixel(np.array([x0, x1, x1, x0]), np.array([y0, y0, y1, y1]))
    h, w = frame.shape
    return (slice(int(np.clip(r.min() - 1, 0, h)), int(np.clip(r.max() + 2, 0, h))),
            slice(int(np.clip(c.min() - 1, 0, w)), int(np.clip(c.max() + 2, 0, w))))


def apply_alterations(walls: np.ndarray, frame: PlanFrame,
                      alterations: list[Alteration]) -> np.ndarray:
    """The wall mask (image row order) of the building as built, given its drawing's mask.

    Each alteration looks only at the pixels of its rectangle's window (a drawing of tens of
    millions of pixels would otherwise need gigabytes of pixel coordinates)."""
    out = np.asarray(walls, dtype=bool).copy()
    for alt in alterations:
        x0, y0, x1, y1 = alt.rect
        rs, cs = _window(frame, alt.rect)
        rows, cols = np.mgrid[rs, cs]
        px, py = frame.pixel_centres_to_map(rows, cols)
        inside = (px >= x0) & (px <= x1) & (py >= y0) & (py <= y1)
        if not inside.any():
            msg = (f'alteration {alt.kind!r} rectangle {alt.rect!r} does not cover any pixel of '
                   'the plan')
            raise ConfigError(msg)
        win = out[rs, cs]                       # a view: writes go to ``out``
        if alt.kind == 'remove_wall':
            win[inside] = False
        elif alt.kind in ('add_box', 'block_door'):
            win[inside] = True
        else:  # shift_wall
            dx, dy = alt.values[4], alt.values[5]
            moving = inside & win
            win[moving] = False
            r, c = frame.map_to_pixel(px[moving] + dx, py[moving] + dy)
            ok = (r >= 0) & (r < out.shape[0]) & (c >= 0) & (c < out.shape[1])
            out[r[ok], c[ok]] = True
    return out


@dataclass
class World:
    """A height field in the map frame: walls, clutter and the floor (z = 0)."""

    spec: GridSpec
    height: np.ndarray          # float32 (rows, cols), bottom row first; 0 = free floor
    walls: np.ndarray           # bool (rows, cols) of the building as built, bottom row first
    wall_height: float
    clutter: list[Box] = field(default_factory=list)

    @property
    def occupied(self) -> np.ndarray:
        """Cells the robot cannot drive through (walls and clutter)."""
        return self.height > 0.0

    def with_clutter(self, boxes: list[Box]) -> World:
        height = self.height.copy()
        rows, cols = np.indices(self.spec.shape)
        xs, ys = self.spec.cell_to_world(rows, cols)
        for box in boxes:
            r = math.hypot(box.size_x, box.size_y) / 2.0
            near = ((np.abs(xs - box.x) <= r + self.spec.resolution)
                    & (np.abs(ys - box.y) <= r + self.spec.resolution))
            inside = np.zeros(self.spec.shape, dtype=bool)
            inside[near] = box.contains(xs[near], ys[near])
            height[inside] = np.maximum(height[inside], np.float32(box.height))
        return World(self.spec, height, self.walls, self.wall_height, [*self.clutter, *boxes])


def build_world(walls_image: np.ndarray, frame: PlanFrame, wall_height: float = 2.5,
                alterations: list[Alteration] | None = None) -> World:
    """The world of a plan's wall mask (image row order), after ``alterations``."""
    if not (math.isfinite(wall_height) and wall_height > 0.0):
        msg = f'wall height must be > 0 m, got {wall_height!r}'
        raise ConfigError(msg)
    if walls_image.shape != frame.shape:
        msg = f'wall mask shape {walls_image.shape} does not match the plan {frame.shape}'
        raise ConfigError(msg)
    built = apply_alterations(walls_image, frame, alterations or [])
    spec = frame.render_spec()
    if abs(frame.origin[2]) < 1e-12:
        walls = np.flipud(built).copy()
    else:
        rows, cols = np.indices(spec.shape)
        xs, ys = spec.cell_to_world(rows, cols)
        r, c = frame.map_to_pixel(xs, ys)
        ok = (r >= 0) & (r < built.shape[0]) & (c >= 0) & (c < built.shape[1])
        walls = np.zeros(spec.shape, dtype=bool)
        walls[ok] = built[r[ok], c[ok]]
    height = np.where(walls, np.float32(wall_height), np.float32(0.0)).astype(np.float32)
    return World(spec=spec, height=height, walls=walls, wall_height=float(wall_height))


def random_clutter(world: World, count: int, rng: np.random.Generator,
                   keep_clear: np.ndarray | None = None, clearance: float = 0.05,
                   route_clearance: float = 0.35,
                   size_range: tuple[float, float] = (0.2, 0.6),
                   height_range: tuple[float, float] = (0.3, 1.0)) -> list[Box]:
    """``count`` boxes on free floor, each ``clearance`` m away from walls and other boxes.

    ``keep_clear`` (bool grid of the world's shape) marks cells a box must stay
    ``route_clearance`` m away from (the robot's route: at least the robot's radius), so the
    route stays drivable. Fewer boxes are placed when the floor has no room for more.
    """
    import cv2

    if count < 0:
        msg = f'clutter count must be >= 0, got {count}'
        raise ConfigError(msg)
    boxes: list[Box] = []
    occupied = world.occupied
    if clearance < 0 or route_clearance < 0:
        msg = f'clutter clearances must be >= 0, got {clearance!r}, {route_clearance!r}'
        raise ConfigError(msg)
    res = world.spec.resolution
    blocked = occupied.copy()
    route_dist = np.full(world.spec.shape, np.inf, dtype=np.float32)
    if keep_clear is not None and keep_clear.any():
        route_dist = cv2.distanceTransform((~keep_clear).astype(np.uint8), cv2.DIST_L2, 5) * res
    rows, cols = np.indices(world.spec.shape)
    xs, ys = world.spec.cell_to_world(rows, cols)
    for _ in range(count):
        dist = cv2.distanceTransform((~blocked).astype(np.uint8), cv2.DIST_L2, 5) * res
        sx, sy = rng.uniform(*size_range, size=2)
        h = rng.uniform(*height_range)
        yaw = rng.uniform(-math.pi, math.pi)
        half = math.hypot(sx, sy) / 2.0
        cand = np.argwhere((dist > half + clearance) & (route_dist > half + route_clearance))
        if cand.size == 0:
            break
        r, c = cand[rng.integers(len(cand))]
        x, y = world.spec.cell_to_world(r, c)
        box = Box(float(x), float(y), float(sx), float(sy), float(h), float(yaw))
        boxes.append(box)
        blocked = blocked | box.contains(xs, ys)
    return boxes
