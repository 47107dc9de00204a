"""Where the simulated robot drives: waypoints or a tour of the rooms, as a timed drive.

- Free space is the world's floor eroded by the robot's radius (a TurtleBot is 0.18 m). A tour
  keeps to the building: the free space inside its outline (the prior's outline, doorways up to
  ``max_door_width`` bridged), not the paper around a drawing or the empty corners of a rotated
  one (:func:`building_outline`).
- Rooms: peaks of the distance transform of free space, taken greedily (the largest clearance
  first) and suppressing a disk around each, so every room, and long corridors every few
  metres, get one visit point.
- Paths: A* on an 8-connected grid (``plan_resolution``), shortened by line of sight.
- The drive is what a TurtleBot's waypoint follower does: turn on the spot to face the next
  point, drive straight, each with a trapezoidal velocity profile (``max_speed``,
  ``max_turn_rate``, and their accelerations). At every room of a tour the robot turns a full
  circle so the camera sees every wall.
- Stop-and-read protocol (the thesis): the drive stops every ``stop_spacing`` metres and every
  ``stop_angle`` of turning; readings are taken only while stopped.
"""
from __future__ import annotations

import heapq
import math
import os
from bisect import bisect_right
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from prior_slam.core.grid import GridSpec
from prior_slam.errors import ConfigError, TrajectoryError


@dataclass(frozen=True)
class DriveConfig:
    max_speed: float = 0.25          # m/s
    max_turn_rate: float = 0.8       # rad/s
    accel: float = 0.5               # m/s^2
    turn_accel: float = 1.5          # rad/s^2
    robot_radius: float = 0.18       # m (TurtleBot 2)
    clearance: float = 0.1           # m kept free beyond the radius when planning
    plan_resolution: float = 0.05    # m, A* grid
    stop_spacing: float = 0.75       # m between stops (stop-and-read)
    stop_angle: float = math.radians(60.0)   # rad of turning between stops (~ the Kinect's FOV)
    settle: float = 0.5              # s standing still before the first reading of a stop
    room_spin: bool = True           # turn a full circle at each room of a tour
    room_separation: float = 1.6     # m, minimum distance between two visit points of a tour
    min_room_clearance: float = 0.45  # m, clearance a visit point needs (smaller: passage)
    max_door_width: float = 1.5      # m, openings the building outline of a tour bridges

    def __post_init__(self) -> None:
        for name in ('max_speed', 'max_turn_rate', 'accel', 'turn_accel', 'robot_radius',
                     'plan_resolution', 'stop_spacing', 'stop_angle', 'room_separation',
                     'min_room_clearance', 'max_door_width'):
            v = float(getattr(self, name))
            if not (math.isfinite(v) and v > 0.0):
                msg = f'drive field {name!r} must be > 0, got {v!r}'
                raise ConfigError(msg)
        for name in ('clearance', 'settle'):
            v = float(getattr(self, name))
            if not (math.isfinite(v) and v >= 0.0):
                msg = f'drive field {name!r} must be >= 0, got {v!r}'
                raise ConfigError(msg)


# -- timed motion segments -------------------------------------------------------------------

def _trapezoid(distance: float, vmax: float, acc: float) -> tuple[float, float, float]:
    """(duration, time spent accelerating, peak speed) of a rest-to-rest move."""
    d = abs(distance)
    if d == 0.0:
        return 0.0, 0.0, 0.0
    if d >= vmax * vmax / acc:
        ta = vmax / acc
        return d / vmax + ta, ta, vmax
    ta = math.sqrt(d / acc)
    return 2.0 * ta, ta, acc * ta


def _progress(t: float, duration: float, ta: float, vpeak: float, acc: float
              ) -> tuple[float, float]:
    """(distance covered, speed) at time t of a trapezoidal move."""
    t = min(max(t, 0.0), duration)
    if t < ta:
        return 0.5 * acc * t * t, acc * t
    cruise = duration - 2.0 * ta
    if t < ta + cruise:
        return 0.5 * acc * ta * ta + vpeak * (t - ta), vpeak
    rest = duration - t
    total = 0.5 * acc * ta * ta * 2.0 + vpeak * cruise
    return total - 0.5 * acc * rest * rest, acc * rest


@dataclass(frozen=True)
class Segment:
    """One piece of the drive: 'hold' (stand still), 'turn' (on the spot) or 'drive' (straight).

    ``readings`` > 0 marks a stop of the stop-and-read protocol.
    """

    kind: str
    start: tuple[float, float, float]
    amount: float                   # turn: rad (signed); drive: m; hold: s
    duration: float
    ta: float = 0.0
    peak: float = 0.0
    acc: float = 0.0
    readings: int = 0

    def pose(self, t: float) -> tuple[float, float, float, float, float]:
        """(x, y, yaw, v, w) at time t into the segment."""
        x, y, yaw = self.start
        if self.kind == 'hold':
            return x, y, yaw, 0.0, 0.0
        s, v = _progress(t, self.duration, self.ta, self.peak, self.acc)
        sign = 1.0 if self.amount >= 0 else -1.0
        if self.kind == 'turn':
            a = yaw + sign * s
            return x, y, math.atan2(math.sin(a), math.cos(a)), 0.0, sign * v
        return x + s * math.cos(yaw), y + s * math.sin(yaw), yaw, v, 0.0

    @property
    def end(self) -> tuple[float, float, float]:
        x, y, yaw, _, _ = self.pose(self.duration)
        if self.kind == 'turn':
            a = self.start[2] + self.amount
            yaw = math.atan2(math.sin(a), math.cos(a))
        return x, y, yaw


@dataclass
class Drive:
    """A timed drive: consecutive segments from t = 0."""

    segments: list[Segment] = field(default_factory=list)
    _starts: list[float] = field(default_factory=list)

    @property
    def duration(self) -> float:
        return self._starts[-1] + self.segments[-1].duration if self.segments else 0.0

    def append(self, seg: Segment) -> None:
        self._starts.append(self.duration)
        self.segments.append(seg)

    def state(self, t: float) -> tuple[float, float, float, float, float]:
        """(x, y, yaw, v, w) at time t (clamped to the drive)."""
        if not self.segments:
            msg = 'the drive has no segments'
            raise TrajectoryError(msg)
        i = max(0, bisect_right(self._starts, t) - 1)
        return self.segments[i].pose(t - self._starts[i])

    def stops(self) -> list[tuple[float, float, int]]:
        """(start time, duration, readings) of every stop of the stop-and-read protocol."""
        return [(t0, s.duration, s.readings) for t0, s in zip(self._starts, self.segments)
                if s.readings > 0]


class DriveBuilder:
    """Builds a Drive from a sequence of poses with the TurtleBot's velocity limits."""

    def __init__(self, start: tuple[float, float, float], config: DriveConfig,
                 readings_per_pose: int = 0, rate: float = 30.0) -> None:
        self.cfg = config
        self.drive = Drive()
        self.pose = tuple(float(v) for v in start)
        self.readings = readings_per_pose
        self.rate = rate
        if readings_per_pose:
            self.stop()

    def stop(self) -> None:
        """Stand still for the readings of one pose (stop-and-read), or briefly otherwise."""
        if self.readings:
            duration = self.cfg.settle + self.readings / self.rate
            self.drive.append(Segment('hold', self.pose, duration, duration,  # type: ignore
                                      readings=self.readings))

    def hold(self, duration: float) -> None:
        if duration > 0:
            self.drive.append(Segment('hold', self.pose, duration, duration))  # type: ignore

    def turn(self, angle: float, stops: bool = True) -> None:
        """Turn on the spot by ``angle`` rad (signed), stopping every stop_angle if reading."""
        if abs(angle) < 1e-9:
            return
        pieces = 1
        if self.readings and stops:
            pieces = max(1, math.ceil(abs(angle) / self.cfg.stop_angle - 1e-9))
        for _ in range(pieces):
            a = angle / pieces
            dur, ta, peak = _trapezoid(a, self.cfg.max_turn_rate, self.cfg.turn_accel)
            seg = Segment('turn', self.pose, a, dur, ta, peak,  # type: ignore[arg-type]
                          self.cfg.turn_accel)
            self.drive.append(seg)
            self.pose = seg.end
            if self.readings and stops:
                self.stop()

    def face(self, yaw: float) -> None:
        d = math.atan2(math.sin(yaw - self.pose[2]), math.cos(yaw - self.pose[2]))
        self.turn(d, stops=abs(d) > self.cfg.stop_angle)

    def go_to(self, x: float, y: float) -> None:
        dx, dy = x - self.pose[0], y - self.pose[1]
        dist = math.hypot(dx, dy)
        if dist < 1e-6:
            return
        self.face(math.atan2(dy, dx))
        pieces = max(1, math.ceil(dist / self.cfg.stop_spacing - 1e-9)) if self.readings else 1
        for _ in range(pieces):
            d = dist / pieces
            dur, ta, peak = _trapezoid(d, self.cfg.max_speed, self.cfg.accel)
            seg = Segment('drive', self.pose, d, dur, ta, peak,  # type: ignore[arg-type]
                          self.cfg.accel)
            self.drive.append(seg)
            self.pose = seg.end
            if self.readings:
                self.stop()

    def spin(self) -> None:
        self.turn(2.0 * math.pi)


# -- free space, rooms and paths -------------------------------------------------------------

def clearance_map(occupied: np.ndarray, resolution: float) -> np.ndarray:
    """Distance (m) from every cell to the nearest occupied cell (or the grid's border)."""
    import cv2

    free = np.pad(~occupied, 1, constant_values=False).astype(np.uint8)
    return cv2.distanceTransform(free, cv2.DIST_L2, 5)[1:-1, 1:-1] * resolution


def _coarsen(fine: np.ndarray, spec: GridSpec, cfg: DriveConfig, how: str
             ) -> tuple[np.ndarray, GridSpec]:
    """``fine`` (``spec``'s shape) on the planning grid: each coarse cell the 'min' or 'max' of
    its fine cells (the last partial row and column of cells are dropped)."""
    factor = max(1, round(cfg.plan_resolution / spec.resolution))
    h, w = spec.height // factor, spec.width // factor
    if h < 1 or w < 1:
        msg = f'the world is smaller than one planning cell of {cfg.plan_resolution} m'
        raise ConfigError(msg)
    blocks = fine[:h * factor, :w * factor].reshape(h, factor, w, factor)
    coarse = blocks.min(axis=(1, 3)) if how == 'min' else blocks.max(axis=(1, 3))
    return coarse, GridSpec(spec.resolution * factor, w, h, spec.origin_x, spec.origin_y)


def building_outline(walls: np.ndarray, spec: GridSpec, cfg: DriveConfig
                     ) -> tuple[np.ndarray | None, str | None]:
    """The planning grid's cells inside the building outline of ``walls`` (bool, ``spec``'s
    shape, bottom row first), with doorways up to ``cfg.max_door_width`` bridged: the outline
    the prior draws (:func:`prior_slam.core.prior.build_prior`). (None, why) when there is no
    outline to keep a tour in: no wall, or an outline that leaks."""
    from prior_slam.core.outline import LOW_ENCLOSURE, enclosed_share
    from prior_slam.core.prior import _inside_outline

    coarse, cspec = _coarsen(walls, spec, cfg, 'max')
    if not coarse.any():
        return None, 'the plan has no wall, so no building outline'
    inside = _inside_outline(coarse, cspec, cfg.max_door_width)
    share = enclosed_share(coarse, inside)
    if share < LOW_ENCLOSURE:
        return None, (f'the building outline encloses only {share:.0%} of the floor its walls '
                      f'span: an opening wider than --max-door-width ({cfg.max_door_width:g} m) '
                      'probably lets the outside in (raise it to the opening\'s width)')
    return inside, None


@dataclass
class PlanningGrid:
    """A coarse grid of cells the robot's centre may occupy (clearance above its radius)."""

    spec: GridSpec
    free: np.ndarray          # bool
    clearance: np.ndarray     # float m

    @classmethod
    def from_world(cls, occupied: np.ndarray, spec: GridSpec, cfg: DriveConfig) -> PlanningGrid:
        clear = clearance_map(occupied, spec.resolution)
        # A coarse cell is as clear as its least clear fine cell.
        coarse, cspec = _coarsen(clear, spec, cfg, 'min')
        return cls(cspec, coarse > cfg.robot_radius + cfg.clearance, coarse)

    def within(self, inside: np.ndarray) -> PlanningGrid:
        """The same grid with only the free cells in ``inside`` (bool, this grid's shape)."""
        return PlanningGrid(self.spec, self.free & inside, self.clearance)

    def cell(self, x: float, y: float) -> tuple[int, int]:
        r, c = self.spec.world_to_cell(x, y)
        return int(r), int(c)

    def reachable_share(self, cell: tuple[int, int], room_clearance: float) -> float:
        """Share of the free space the robot can drive to from ``cell`` (8-connected), counted
        over the parts that hold a room (somewhere ``room_clearance`` clear): the inside of a
        table or a column drawn as an outline is free but no room, and is left out."""
        import cv2

        if not self.free[cell]:
            return 0.0
        n, labels = cv2.connectedComponents(self.free.astype(np.uint8), connectivity=8)
        best = np.zeros(n)
        np.maximum.at(best, labels[self.free], self.clearance[self.free])
        sizes = np.bincount(labels[self.free], minlength=n).astype(float)
        rooms = best >= room_clearance
        rooms[labels[cell]] = True
        return float(sizes[labels[cell]] / sizes[rooms].sum())

    def nearest_free(self, x: float, y: float, what: str) -> tuple[int, int]:
        r, c = self.cell(x, y)
        if self.spec.contains(np.array(r), np.array(c)) and self.free[r, c]:
            return r, c
        cand = np.argwhere(self.free)
        if cand.size == 0:
            msg = 'the plan has no free space wide enough for the robot'
            raise TrajectoryError(msg)
        d = np.hypot(cand[:, 0] - r, cand[:, 1] - c)
        best = cand[int(np.argmin(d))]
        if d.min() * self.spec.resolution > 0.5:
            msg = (f'{what} ({x:.2f}, {y:.2f}) is not in free space (nearest free point is '
                   f'{d.min() * self.spec.resolution:.2f} m away)')
            raise TrajectoryError(msg)
        return int(best[0]), int(best[1])

    def line_free(self, a: tuple[int, int], b: tuple[int, int]) -> bool:
        n = int(max(abs(b[0] - a[0]), abs(b[1] - a[1])) * 2) + 2
        rr = np.rint(np.linspace(a[0], b[0], n)).astype(int)
        cc = np.rint(np.linspace(a[1], b[1], n)).astype(int)
        return bool(self.free[rr, cc].all())

    def _search_tables(self) -> tuple[list[bool], list[float], list[float]]:
        """Flat free flags and the costs of a straight and of a diagonal step into each cell,
        built once per grid (a grid is not changed after it is made). The costs are computed
        in the clearance's own precision, as numpy computes step by step."""
        tables = self.__dict__.get('_tables')
        if tables is None:
            # Prefer cells away from walls: a small cost for low clearance keeps paths centred.
            penalty = 1.0 + 0.5 * np.clip(0.6 - self.clearance, 0.0, None) / 0.6
            tables = (self.free.ravel().tolist(), (1.0 * penalty).ravel().tolist(),
                      (math.sqrt(2) * penalty).ravel().tolist())
            self.__dict__['_tables'] = tables
        return tables

    def astar(self, a: tuple[int, int], b: tuple[int, int]) -> list[tuple[int, int]]:
        """Shortest 8-connected path of free cells from a to b (inclusive).

        Cells are flat indices r * w + c into Python lists (the heap orders equal costs by that
        index, as it would by (r, c)): numpy element access costs more than the search."""
        if a == b:
            return [a]
        h, w = self.free.shape
        free, straight, diagonal = self._search_tables()
        inf = math.inf
        g: dict[int, float] = {}
        parent: dict[int, int] = {}
        ka, kb = a[0] * w + a[1], b[0] * w + b[1]
        br, bc = b
        g[ka] = 0.0
        heap = [(0.0, ka)]
        moves = [(-1, 0, straight), (1, 0, straight), (0, -1, straight), (0, 1, straight),
                 (-1, -1, diagonal), (-1, 1, diagonal), (1, -1, diagonal), (1, 1, diagonal)]
        hypot, heappop, heappush = math.hypot, heapq.heappop, heapq.heappush
        while heap:
            f, k = heappop(heap)
            if k == kb:
                break
            cr, cc = divmod(k, w)
            gc = g[k]
            if f - hypot(cr - br, cc - bc) > gc + 1e-9:
                continue
            for dr, dc, cost in moves:
                r, c = cr + dr, cc + dc
                if 0 <= r < h and 0 <= c < w:
                    n = r * w + c
                    if free[n]:
                        ng = gc + cost[n]
                        if ng < g.get(n, inf):
                            g[n] = ng
                            parent[n] = k
                            heappush(heap, (ng + hypot(r - br, c - bc), n))
        if kb not in g:
            pa, pb = self.spec.cell_to_world(*a), self.spec.cell_to_world(*b)
            msg = (f'no drivable path from ({float(pa[0]):.2f}, {float(pa[1]):.2f}) to '
                   f'({float(pb[0]):.2f}, {float(pb[1]):.2f}): a doorway narrower than the '
                   'robot, or the point is in another room with no door')
            raise TrajectoryError(msg)
        path = [kb]
        while path[-1] != ka:
            path.append(parent[path[-1]])
        return [divmod(k, w) for k in reversed(path)]

    def shortcut(self, path: list[tuple[int, int]]) -> list[tuple[int, int]]:
        """Keep only the corners a straight drive needs (greedy line of sight)."""
        out = [path[0]]
        i = 0
        while i < len(path) - 1:
            j = len(path) - 1
            while j > i + 1 and not self.line_free(path[i], path[j]):
                j -= 1
            out.append(path[j])
            i = j
        return out

    def route(self, a_xy: tuple[float, float], b_xy: tuple[float, float]
              ) -> list[tuple[float, float]]:
        """World points of a drivable polyline from a to b (ending exactly at b's cell)."""
        a = self.nearest_free(*a_xy, what='start')
        b = self.nearest_free(*b_xy, what='waypoint')
        cells = self.shortcut(self.astar(a, b))
        pts = [tuple(float(v) for v in self.spec.cell_to_world(r, c)) for r, c in cells[1:]]
        return pts  # type: ignore[return-value]


def room_points(grid: PlanningGrid, cfg: DriveConfig, reachable_from: tuple[int, int] | None
                = None) -> list[tuple[float, float]]:
    """Visit points of a tour: distance-transform peaks, largest clearance first."""
    import cv2

    free = grid.free
    if reachable_from is None and free.any():
        # Only the free space the first (clearest) visit point connects to: a real drawing
        # has closed-off areas (shafts, stairs, other units) the robot cannot drive to.
        i = int(np.argmax(np.where(free, grid.clearance, -1.0)))
        reachable_from = divmod(i, free.shape[1])
    if reachable_from is not None:
        _n, labels = cv2.connectedComponents(free.astype(np.uint8), connectivity=8)
        free = free & (labels == labels[reachable_from])
    clear = np.where(free, grid.clearance, 0.0)
    rows, cols = np.indices(free.shape)
    xs, ys = grid.spec.cell_to_world(rows, cols)
    out: list[tuple[float, float]] = []
    while True:
        i = int(np.argmax(clear))
        r, c = divmod(i, clear.shape[1])
        if clear[r, c] < cfg.min_room_clearance:
            break
        x, y = float(xs[r, c]), float(ys[r, c])
        out.append((x, y))
        radius = max(cfg.room_separation, 1.5 * float(grid.clearance[r, c]))
        clear[np.hypot(xs - x, ys - y) < radius] = 0.0
    if not out:
        msg = (f'the plan has no room with {cfg.min_room_clearance} m of clearance for a tour; '
               'give waypoints instead')
        raise TrajectoryError(msg)
    return out


def order_tour(grid: PlanningGrid, points: list[tuple[float, float]],
               start: tuple[float, float]) -> list[tuple[float, float]]:
    """Greedy nearest-next order of visit points by path length from ``start``.

    A path is never shorter than the straight line, so candidates are tried nearest first
    and the search stops once the straight-line distance exceeds the shortest path found: the
    same choice (ties to the earlier point) as routing to every point, with a few A* searches
    per step instead of one per remaining point (which took minutes on a 30 x 20 m floor).
    """
    left = list(points)
    order: list[tuple[float, float]] = []
    cur = start
    while left:
        best, best_len = 0, math.inf
        # A route ends at its goal's free cell: up to 0.5 m and a cell away from the goal.
        slack = 0.5 + grid.spec.resolution
        near = sorted(range(len(left)), key=lambda i: (math.dist(cur, left[i]), i))
        for i in near:
            if math.dist(cur, left[i]) - slack > best_len:
                break
            pts = [cur, *grid.route(cur, left[i])]
            length = sum(math.dist(pts[k], pts[k + 1]) for k in range(len(pts) - 1))
            if length < best_len or (length == best_len and i < best):
                best, best_len = i, length
        cur = left.pop(best)
        order.append(cur)
    return order


def build_drive(grid: PlanningGrid, goals: list[tuple[float, float, float | None]],
                start: tuple[float, float, float], cfg: DriveConfig, readings_per_pose: int,
                rate: float, spin_at_goals: bool) -> Drive:
    """The timed drive from ``start`` through ``goals`` (x, y, optional yaw)."""
    builder = DriveBuilder(start, cfg, readings_per_pose, rate)
    if spin_at_goals and cfg.room_spin:
        builder.spin()
    for gx, gy, gyaw in goals:
        for px, py in grid.route(builder.pose[:2], (gx, gy))[:-1]:
            builder.go_to(px, py)
        builder.go_to(gx, gy)
        if gyaw is not None:
            builder.face(gyaw)
        if spin_at_goals and cfg.room_spin:
            builder.spin()
    builder.hold(0.5)
    return builder.drive


def load_waypoints(path: str | os.PathLike[str]) -> list[tuple[float, float, float | None]]:
    """Waypoints from a YAML list of [x, y] or [x, y, yaw] (map frame, metres and radians)."""
    import yaml

    p = Path(path)
    src = f'waypoint file {str(p)!r}'
    try:
        doc = yaml.safe_load(p.read_text(encoding='utf-8'))
    except FileNotFoundError as err:
        raise TrajectoryError(f'{src} does not exist') from err
    except (OSError, yaml.YAMLError) as err:
        raise TrajectoryError(f'{src} cannot be read: {err}') from err
    if isinstance(doc, dict) and 'waypoints' in doc:
        doc = doc['waypoints']
    if not isinstance(doc, list) or not doc:
        msg = f'{src} must hold a non-empty list of [x, y] or [x, y, yaw], got {doc!r}'
        raise TrajectoryError(msg)
    out: list[tuple[float, float, float | None]] = []
    for i, item in enumerate(doc):
        if not isinstance(item, (list, tuple)) or len(item) not in (2, 3):
            msg = f'{src}: waypoint {i} must be [x, y] or [x, y, yaw], got {item!r}'
            raise TrajectoryError(msg)
        try:
            vals = [float(v) for v in item]
        except (TypeError, ValueError) as err:
            msg = f'{src}: waypoint {i} must be numbers, got {item!r}'
            raise TrajectoryError(msg) from err
        if not all(math.isfinite(v) for v in vals):
            msg = f'{src}: waypoint {i} must be finite, got {item!r}'
            raise TrajectoryError(msg)
        out.append((vals[0], vals[1], vals[2] if len(vals) == 3 else None))
    return out
