"""Simulated sensors: a Kinect depth camera rendered from a :class:`World`, and wheel odometry.

Depth rendering (exact geometry, then the sensor model):

1. Each pixel (u, v) looks along d = ((u - cx) / fx, (v - cy) / fy, 1) in the optical frame.
   In the robot frame, with the camera pitched down by ``tilt``, that ray has the horizontal
   direction (cos(tilt) - b sin(tilt), -a) and rises -(sin(tilt) + b cos(tilt)) per unit of
   optical depth (a = (u - cx) / fx, b = (v - cy) / fy).
2. One 2-D ray per azimuth is traced through the world's height field with an exact grid
   traversal (every cell boundary crossing, all rays at once). Runs of equal height along the
   ray are the obstacles it passes. A level camera has one azimuth per image column, exactly; a
   tilted camera's columns are not vertical planes, so its pixels take the nearest of a fan of
   azimuths spaced a quarter of a pixel apart (under 1 mm lateral error at 4 m).
3. Per pixel the 3-D ray meets the first obstacle whose front face it hits below the top, the
   top of a box it descends onto, or the floor (z = 0, at horizontal distance h / slope when the
   pixel looks down); above a wall's top it sees nothing. Depth along the optical axis is the
   horizontal distance divided by the ray's horizontal length per unit of optical depth.

Kinect model (Khoshelham and Elberink 2012; OpenNI's disparity calibration): Gaussian noise with
sd = noise_base + noise_quad z^2, inverse depth quantised in disparity steps of
``disparity_step`` 1/m (raw 11-bit disparity: 1/z = 3.3309 - 0.0030711 d), millimetre units,
no data under ``min_depth`` and beyond ``max_depth``, missing pixels where the depth jumps by
more than ``edge_jump`` between neighbours (the projector's shadow at object edges) and on a
random ``dropout`` fraction of pixels. The Kinect matches 9x9 windows to find disparity, so its
noise is correlated between neighbouring pixels: white noise is blurred by a Gaussian of
``noise_correlation`` pixels and rescaled to unit variance (this also keeps bags small).

Odometry: Thrun's odometry motion model (:class:`prior_slam.core.motion.OdometryMotionModel`,
alpha1..alpha4 in the variance form) applied to each true increment between odometry messages
and integrated into the odometry pose. The noise is per increment, so for a given alpha the
drift depends on the odometry rate (variance grows with the sum of squared increments).
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from prior_slam.core.grid import GridSpec
from prior_slam.core.motion import OdometryMotionModel
from prior_slam.core.sim_world import World
from prior_slam.errors import ConfigError

MAX_RUNS = 6   # obstacles kept per ray; later ones are hidden behind full-height walls


@dataclass(frozen=True)
class Mount:
    """The camera on the robot: position in base_link (m) and pitch down from level (rad)."""

    x: float = -0.087            # TurtleBot 2: the Kinect sits 8.7 cm behind the base centre
    y: float = 0.0
    height: float = 0.29         # camera centre above the floor
    tilt: float = 0.0            # positive pitches the camera down

    def __post_init__(self) -> None:
        for name in ('x', 'y', 'height', 'tilt'):
            v = float(getattr(self, name))
            if not math.isfinite(v):
                msg = f'camera mount field {name!r} must be finite, got {v!r}'
                raise ConfigError(msg)
        if self.height <= 0.0:
            msg = f'camera mount field \'height\' must be > 0 m, got {self.height!r}'
            raise ConfigError(msg)
        if abs(self.tilt) > math.radians(45.0):
            msg = f'camera mount field \'tilt\' must be within +-45 deg, got {self.tilt!r} rad'
            raise ConfigError(msg)


@dataclass(frozen=True)
class KinectModel:
    """Intrinsics and error model of a Kinect v1 depth camera (defaults: 640x480, fx = 525)."""

    width: int = 640
    height: int = 480
    fx: float = 525.0
    fy: float = 525.0
    cx: float = 319.5
    cy: float = 239.5
    min_depth: float = 0.4
    max_depth: float = 4.5
    noise_base: float = 1.0e-3        # m
    noise_quad: float = 1.5e-3        # 1/m (sd = base + quad z^2)
    disparity_step: float = 3.0711e-3  # 1/m per raw disparity unit; 0 = no disparity steps
    edge_jump: float = 0.1            # m; <= 0 keeps edge pixels
    dropout: float = 0.002            # fraction of pixels randomly missing
    noise_correlation: float = 2.0    # px: sd of the Gaussian that correlates the noise

    def __post_init__(self) -> None:
        if self.width < 1 or self.height < 1:
            msg = f'camera size must be at least 1 x 1, got {self.width} x {self.height}'
            raise ConfigError(msg)
        for name in ('fx', 'fy', 'cx', 'cy', 'min_depth', 'max_depth', 'noise_base',
                     'noise_quad', 'disparity_step', 'edge_jump', 'dropout',
                     'noise_correlation'):
            v = float(getattr(self, name))
            if not math.isfinite(v):
                msg = f'Kinect model field {name!r} must be finite, got {v!r}'
                raise ConfigError(msg)
        if self.fx <= 0 or self.fy <= 0:
            msg = f'Kinect focal lengths must be > 0, got fx {self.fx!r}, fy {self.fy!r}'
            raise ConfigError(msg)
        if not 0.0 <= self.min_depth < self.max_depth:
            msg = (f'Kinect depth limits must satisfy 0 <= min_depth < max_depth, got '
                   f'{self.min_depth!r}, {self.max_depth!r}')
            raise ConfigError(msg)
        if self.max_depth > 65.0:
            msg = f'Kinect max_depth must be <= 65 m (16-bit millimetres), got {self.max_depth!r}'
            raise ConfigError(msg)
        for name in ('noise_base', 'noise_quad', 'disparity_step', 'noise_correlation'):
            if float(getattr(self, name)) < 0.0:
                msg = f'Kinect model field {name!r} must be >= 0, got {getattr(self, name)!r}'
                raise ConfigError(msg)
        if not 0.0 <= self.dropout < 1.0:
            msg = f'Kinect model field \'dropout\' must be in [0, 1), got {self.dropout!r}'
            raise ConfigError(msg)

    def ideal(self) -> KinectModel:
        """The same camera with every error source off (exact depth, millimetre units)."""
        from dataclasses import replace

        return replace(self, noise_base=0.0, noise_quad=0.0, disparity_step=0.0,
                       edge_jump=0.0, dropout=0.0)

    @property
    def horizontal_fov(self) -> tuple[float, float]:
        """(right-most, left-most) bearing of the image columns of a level camera (rad)."""
        return (-math.atan((self.width - 1 - self.cx) / self.fx), math.atan(self.cx / self.fx))


class _PixelRays:
    """Per-pixel ray geometry of a camera on a mount (computed once per camera).

    The fan of 2-D rays is the reference's (one per column for a level camera, a quarter of a
    pixel apart for a tilted one), so the two renderers agree to the last bit. Per fan ray it
    also keeps the steepest upward slope and the longest horizontal reach of its pixels, so a
    trace can stop a ray at the first run every one of its pixels meets, and as soon as every
    pixel is past the floor or beyond the maximum depth.
    """

    def __init__(self, model: KinectModel, mount: Mount) -> None:
        u = (np.arange(model.width, dtype=np.float64) - model.cx) / model.fx
        v = (np.arange(model.height, dtype=np.float64) - model.cy) / model.fy
        a, b = np.meshgrid(u, v)                       # (h, w)
        ct, st = math.cos(mount.tilt), math.sin(mount.tilt)
        fwd = ct - b * st
        if (fwd <= 1e-6).any():
            msg = f'camera tilt {mount.tilt!r} rad makes pixels look straight down'
            raise ConfigError(msg)
        left = -a
        up = -(st + b * ct)
        self.horiz = np.hypot(fwd, left)               # horizontal length per unit depth
        self.slope = up / self.horiz                   # rise per metre of horizontal travel
        az = np.arctan2(left, fwd)                     # bearing in the robot frame
        self.level = abs(mount.tilt) < 1e-12
        if self.level:
            self.fan = az[0].copy()                    # one exact azimuth per column
            index = np.broadcast_to(np.arange(model.width), az.shape)
        else:
            step = 0.25 / max(model.fx, 1.0)
            lo, hi = float(az.min()), float(az.max())
            n = int(math.ceil((hi - lo) / step)) + 1
            self.fan = lo + step * np.arange(n)
            index = np.clip(np.rint((az - lo) / step).astype(np.int64), 0, n - 1)
        self.index = index
        self.max_horiz = float(self.horiz.max())
        n_fan = len(self.fan)
        flat = np.ascontiguousarray(index).ravel()
        self.flat_index = flat
        self.flat_slope = self.slope.ravel()
        self.flat_down = self.flat_slope < 0
        # Steepest rise and longest reach per unit depth among each fan ray's pixels (fan rays
        # no pixel uses get -inf and 0: they stop at once).
        self.fan_up = np.full(n_fan, -np.inf)
        np.maximum.at(self.fan_up, flat, self.flat_slope)
        self.fan_horiz = np.zeros(n_fan)
        np.maximum.at(self.fan_horiz, flat, self.horiz.ravel())
        self.used = np.zeros(n_fan, dtype=bool)
        self.used[flat] = True
        hc = mount.height
        with np.errstate(divide='ignore'):
            floor = np.where(self.slope < 0, -hc / np.where(self.slope < 0, self.slope, -1.0),
                             np.inf)
        self.floor_s = floor                           # horizontal distance to the floor
        # Where every pixel of a fan ray that looks down meets the floor (or +inf).
        self.fan_floor = np.where(self.fan_up < 0, -hc / np.where(self.fan_up < 0,
                                                                  self.fan_up, -1.0), np.inf)
        self.depth_floor = np.where(np.isfinite(floor), floor / self.horiz, 0.0)
        self.depth_floor[self.depth_floor > model.max_depth] = 0.0


def _grid_exit(gx: float, gy: float, dx: np.ndarray, dy: np.ndarray, width: int, height: int
               ) -> np.ndarray:
    """Distance (cells) along each ray from (gx, gy) to where it leaves the grid for good."""
    out = np.full(dx.shape, np.inf)
    with np.errstate(divide='ignore', invalid='ignore'):
        for g, d, n in ((gx, dx, width), (gy, dy, height)):
            far = np.where(d > 0, (n - g) / d, np.where(d < 0, -g / d, np.inf))
            out = np.minimum(out, far)
    return np.maximum(out, 0.0)


def _ranks(r_idx: np.ndarray, m: int) -> np.ndarray:
    """Rank of each event within its row, for events sorted by row (as np.nonzero gives)."""
    n_per = np.bincount(r_idx, minlength=m)
    return np.arange(len(r_idx)) - (np.cumsum(n_per) - n_per)[r_idx]


def pad_height(height: np.ndarray) -> np.ndarray:
    """A height field with a border of two free cells, for :func:`trace_runs`'s ``padded``."""
    return np.pad(np.asarray(height, dtype=np.float32), 2)


def trace_runs(height: np.ndarray, spec: GridSpec, x: float, y: float, angles: np.ndarray,
               max_range: float | np.ndarray, max_runs: int | None = None,
               opaque_from: np.ndarray | None = None, chunk_cells: int = 64,
               padded: np.ndarray | None = None
               ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Obstacle runs along 2-D rays through a height field (exact cell traversal).

    Returns (s_in, s_out, h), each (len(angles), K): the distances (m) where each ray enters
    and leaves the k-th run of equal non-zero height, and that height (0 = no run); K is the
    largest number of runs a ray has (at least 1), or ``max_runs``. Cells outside the grid are
    free. ``max_range`` is one distance or one per ray.

    The rays are traced in chunks of ``chunk_cells`` cells along their length (the crossings
    of one chunk computed and sorted at once, as :func:`reference_trace_runs` does for the
    whole ray), and a ray stops where it leaves the grid, at ``max_range``, and, when
    ``opaque_from`` (a (len(angles), 2) array of (rise per metre, height at 0 m)) is given, at
    the first run at least as tall as ``height0 + rise * s_in``: the run every pixel of that
    ray meets, so nothing behind it can be seen. Runs are the same as the reference's (a run
    that spans a chunk boundary is continued, not split). ``padded`` is
    ``pad_height(height)``, for callers that trace the same world many times.
    """
    res = spec.resolution
    n_rays = len(angles)
    if padded is None:
        padded = pad_height(height)
    flat_h = padded.ravel()
    pw = padded.shape[1]
    gx, gy = (x - spec.origin_x) / res, (y - spec.origin_y) / res
    dx, dy = np.cos(angles), np.sin(angles)
    reach = np.broadcast_to(np.asarray(max_range, dtype=np.float64) / res, (n_rays,)).copy()
    reach = np.minimum(reach, _grid_exit(gx, gy, dx, dy, spec.width, spec.height) + 1.0)
    if not (0.0 <= gx <= spec.width and 0.0 <= gy <= spec.height):
        # Far outside the grid: the ray may cross it later; trace the plain way.
        return _trace_outside(height, spec, x, y, angles, max_range, max_runs)
    adx, ady = np.abs(dx), np.abs(dy)
    fx_, fy_ = math.floor(gx), math.floor(gy)
    first_x = np.where(dx > 0, fx_ + 1.0 - gx, 1.0 if gx == fx_ else gx - fx_)
    first_y = np.where(dy > 0, fy_ + 1.0 - gy, 1.0 if gy == fy_ else gy - fy_)
    cap = 8
    s_in = np.full((n_rays, cap), np.inf)
    s_out = np.full((n_rays, cap), np.inf)
    hh = np.zeros((n_rays, cap), dtype=np.float64)
    count = np.zeros(n_rays, dtype=np.int64)
    last_run = np.full(n_rays, np.iinfo(np.int64).max // 2)   # the run that hides the rest
    h_prev = np.zeros(n_rays, dtype=np.float32)
    active = np.flatnonzero(reach > 0)
    start = np.zeros(n_rays)
    step = np.arange(chunk_cells + 2, dtype=np.float64)
    while active.size:
        m = len(active)
        s0 = start[active]
        s1 = np.minimum(s0 + chunk_cells, reach[active])
        dxa, dya = dx[active], dy[active]
        axes = ((first_x[active], adx[active]), (first_y[active], ady[active]))
        # Crossings per axis in a chunk: at most chunk * |d| + 1 (one more for rounding).
        widths = [min(len(step), int(math.ceil(chunk_cells * float(ad.max()))) + 2)
                  for _f, ad in axes]
        s = np.empty((m, 1 + sum(widths)))
        s[:, 0] = s0
        col0 = 1
        for (first, ad), n_step in zip(axes, widths):
            with np.errstate(divide='ignore', invalid='ignore'):
                k0 = np.maximum(np.ceil(s0 * ad - first), 0.0)
                cr = s[:, col0:col0 + n_step]
                np.divide(first[:, None] + (k0[:, None] + step[None, :n_step]), ad[:, None],
                          out=cr)
            cr[ad < 1e-12] = np.inf
            col0 += n_step
        s.sort(axis=1)
        np.minimum(s, s1[:, None], out=s)
        mid = s[:, :-1] + s[:, 1:]
        mid *= 0.5
        # Cells (in the padded grid: the border keeps every index inside).
        cf = np.floor(gx + mid * dxa[:, None])
        rf = np.floor(gy + mid * dya[:, None])
        rf += 2.0
        rf *= pw
        cf += 2.0
        rf += cf
        h = flat_h.take(rf.astype(np.intp))
        zero = s[:, 1:] <= s[:, :-1]
        zr, zc = np.nonzero(zero[:, 1:])
        h[zr, zc + 1] = h[zr, zc]
        hp = h_prev[active]
        h[:, 0] = np.where(zero[:, 0], hp, h[:, 0])
        tail = s[:, :-1] >= s1[:, None]
        h[tail] = 0.0
        pos = h > 0
        change = h[:, 1:] != h[:, :-1]
        starts = np.empty(h.shape, dtype=bool)
        starts[:, 0] = h[:, 0] != hp
        starts[:, 1:] = change
        starts &= pos
        ends = np.empty(h.shape, dtype=bool)
        ends[:, :-1] = change
        ends[:, -1] = True
        ends &= pos
        cont = (hp > 0) & (h[:, 0] == hp)            # a run goes on from the last chunk
        base = count[active]
        r_s, c_s = np.nonzero(starts)
        n_new = np.bincount(r_s, minlength=m)
        need = int((base + n_new).max(initial=0))
        if need > cap:
            grow = max(need, 2 * cap) - cap
            s_in = np.concatenate([s_in, np.full((n_rays, grow), np.inf)], axis=1)
            s_out = np.concatenate([s_out, np.full((n_rays, grow), np.inf)], axis=1)
            hh = np.concatenate([hh, np.zeros((n_rays, grow))], axis=1)
            cap += grow
        rays = active[r_s]
        slot = base[r_s] + _ranks(r_s, m)
        s_in[rays, slot] = s[r_s, c_s] * res
        hh[rays, slot] = h[r_s, c_s]
        r_e, c_e = np.nonzero(ends)
        slot_e = base[r_e] + _ranks(r_e, m) - cont[r_e]
        s_out[active[r_e], slot_e] = s[r_e, c_e + 1] * res
        count[active] = base + n_new
        last = np.maximum(h.shape[1] - tail.sum(axis=1) - 1, 0)
        h_prev[active] = h[np.arange(m), last]
        done = s1 >= reach[active]
        if opaque_from is not None and len(rays):
            rise, h0 = opaque_from[rays, 0], opaque_from[rays, 1]
            with np.errstate(invalid='ignore'):
                opaque = hh[rays, slot] >= h0 + rise * s_in[rays, slot]
            closed = np.zeros(n_rays, dtype=bool)
            closed[rays[opaque]] = True
            done |= closed[active]
            np.minimum.at(last_run, rays[opaque], slot[opaque])
        start[active] = s1
        active = active[~done]
    # Runs behind the one that hides everything (found later in the same chunk) go.
    count = np.minimum(count, last_run + 1)
    behind = np.arange(cap)[None, :] >= count[:, None]
    s_in[behind], s_out[behind], hh[behind] = np.inf, np.inf, 0.0
    k = max(1, int(count.max(initial=0)))
    if max_runs is not None:
        k = max_runs
        if k > cap:
            extra = k - cap
            s_in = np.concatenate([s_in, np.full((n_rays, extra), np.inf)], axis=1)
            s_out = np.concatenate([s_out, np.full((n_rays, extra), np.inf)], axis=1)
            hh = np.concatenate([hh, np.zeros((n_rays, extra))], axis=1)
    return s_in[:, :k], s_out[:, :k], hh[:, :k]


def _trace_outside(height: np.ndarray, spec: GridSpec, x: float, y: float,
                   angles: np.ndarray, max_range: float | np.ndarray, max_runs: int | None
                   ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Runs seen from a point outside the grid (the reference traversal, every run kept)."""
    reach = float(np.max(max_range))
    n = max(1, max_runs or 0, int(math.ceil(reach / spec.resolution)) + 2)
    s_in, s_out, h = reference_trace_runs(height, spec, x, y, angles, reach, max_runs=n)
    cut = np.broadcast_to(np.asarray(max_range, dtype=np.float64), (len(angles),))
    far = s_in >= cut[:, None]
    s_in, s_out, h = s_in.copy(), s_out.copy(), h.copy()
    s_in[far], s_out[far], h[far] = np.inf, np.inf, 0.0
    k = max(1, int((h > 0).sum(axis=1).max(initial=0))) if max_runs is None else max_runs
    return s_in[:, :k], s_out[:, :k], h[:, :k]


class DepthRenderer:
    """Renders ideal depth images (metres, 0 = nothing seen) of a world from robot poses."""

    def __init__(self, world: World, model: KinectModel | None = None,
                 mount: Mount | None = None) -> None:
        self.world = world
        self.model = model or KinectModel()
        self.mount = mount or Mount()
        self._rays = _PixelRays(self.model, self.mount)
        self._fan: _FanRays | None = None
        rays = self._rays
        self._opaque = np.stack([rays.fan_up, np.full(len(rays.fan), self.mount.height)],
                                axis=1)
        self._reach = np.minimum(
            self.model.max_depth * rays.fan_horiz + self.world.spec.resolution,
            rays.fan_floor + 2.0 * self.world.spec.resolution)
        self._reach[~rays.used] = 0.0
        self._padded = pad_height(self.world.height)

    def _fan_rays(self) -> _FanRays:
        if self._fan is None:
            self._fan = _FanRays(self.model, self.mount)
        return self._fan

    def camera_position(self, pose: tuple[float, float, float]) -> tuple[float, float]:
        x, y, yaw = pose
        c, s = math.cos(yaw), math.sin(yaw)
        return x + c * self.mount.x - s * self.mount.y, y + s * self.mount.x + c * self.mount.y

    def render(self, pose: tuple[float, float, float]) -> np.ndarray:
        """Exact depth along the optical axis (float64 metres, 0 where nothing within range).

        The same geometry as :func:`reference_render`, in float64 with the same expressions
        (so the same bits): the fan rays are traced once each, stopping at the first run all
        their pixels meet, and each pixel then tests only the runs its ray has, pixels of rays
        with fewer runs dropping out run by run.
        """
        rays = self._rays
        cam_x, cam_y = self.camera_position(pose)
        s_in, s_out, h = trace_runs(self.world.height, self.world.spec, cam_x, cam_y,
                                    pose[2] + rays.fan, self._reach, opaque_from=self._opaque,
                                    padded=self._padded)
        hc = self.mount.height
        n_runs = (h > 0).sum(axis=1)
        s_hit = rays.floor_s.ravel().copy()
        fi, t, down = rays.flat_index, rays.flat_slope, rays.flat_down
        pix = None                                     # None: every pixel
        for k in range(int(n_runs.max(initial=0))):
            if k > 0:                                  # only pixels whose ray has run k
                keep = n_runs[fi] > k
                pix = np.flatnonzero(keep) if pix is None else pix[keep]
                fi, t, down = fi[keep], t[keep], down[keep]
            si, so, hh = s_in[fi, k], s_out[fi, k], h[fi, k]
            with np.errstate(invalid='ignore', over='ignore'):
                z_in = hc + t * si
                z_out = hc + t * so
                front = (z_in >= 0.0) & (z_in <= hh)
                top = down & (z_in > hh) & (z_out <= hh)
                cand = np.where(front, si, np.inf)
                if top.any():
                    cand[top] = (hh[top] - hc) / t[top]
            if pix is None:
                np.minimum(s_hit, cand, out=s_hit)
            else:
                s_hit[pix] = np.minimum(s_hit[pix], cand)
        depth = s_hit.reshape(rays.slope.shape) / rays.horiz
        depth[~np.isfinite(depth) | (depth > self.model.max_depth)] = 0.0
        return depth

    def ideal_scan_ranges(self, pose: tuple[float, float, float], angles: np.ndarray,
                          max_range: float) -> np.ndarray:
        """Ranges of an ideal planar laser at the camera's position and height (m, +inf none).

        The beam is level at the camera height: it hits the first obstacle taller than that
        (every run before it counts, however many there are).
        """
        cam_x, cam_y = self.camera_position(pose)
        angles = np.asarray(angles, dtype=np.float64)
        level = np.stack([np.zeros(len(angles)), np.full(len(angles), self.mount.height)],
                         axis=1)
        s_in, _s_out, h = trace_runs(self.world.height, self.world.spec, cam_x, cam_y,
                                     pose[2] + angles, max_range + 0.01, opaque_from=level,
                                     padded=self._padded)
        tall = h >= self.mount.height
        r = np.where(tall, s_in, np.inf).min(axis=1)
        r[r > max_range] = np.inf
        return r


def kinect_measure(depth: np.ndarray, model: KinectModel, rng: np.random.Generator
                   ) -> np.ndarray:
    """The uint16 millimetre image a Kinect would return for an exact ``depth`` (0 = no data).

    The same random draws and float64 arithmetic as :func:`reference_kinect_measure` (so the
    same image for the same generator state), with fewer passes over the image: edges from
    one pair of differences per axis, and the inverse-depth steps and range limits applied in
    place.
    """
    z = np.asarray(depth, dtype=np.float64)
    valid = z > 0.0
    if model.edge_jump > 0.0:
        zz = z if bool(valid.all()) else np.where(valid, z, 0.0)
        jump = np.zeros(z.shape, dtype=bool)
        d = np.abs(zz[1:] - zz[:-1]) > model.edge_jump
        jump[:-1] = d
        jump[1:] |= d
        d = np.abs(zz[:, 1:] - zz[:, :-1]) > model.edge_jump
        jump[:, :-1] |= d
        jump[:, 1:] |= d
        valid &= ~jump
    noise = rng.standard_normal(z.shape)
    if model.noise_correlation > 0.0:
        import cv2

        noise = cv2.GaussianBlur(noise, (0, 0), model.noise_correlation,
                                 borderType=cv2.BORDER_REFLECT)
        noise /= max(float(noise.std()), 1e-12)
    if model.noise_base > 0.0 or model.noise_quad > 0.0:
        sd = z * z
        sd *= model.noise_quad
        sd += model.noise_base
        sd *= noise
        z = z + sd
    if model.disparity_step > 0.0:
        pos = z > 0
        w = np.divide(1.0, z, out=np.zeros(z.shape), where=pos)
        w /= model.disparity_step
        np.rint(w, out=w)
        w *= model.disparity_step
        z = np.divide(1.0, w, out=np.zeros(z.shape), where=w > 0)
    valid &= z >= model.min_depth
    valid &= z <= model.max_depth
    if model.dropout > 0:
        valid &= rng.random(z.shape) >= model.dropout
    mm = z * 1000.0
    np.rint(mm, out=mm)
    mm[~valid] = 0.0
    return mm.astype(np.uint16)


# -- the reference implementation (the original, slower code) ------------------------------

class _FanRays:
    """The reference renderer's rays: nearest of a fan of azimuths (a quarter pixel apart)."""

    def __init__(self, model: KinectModel, mount: Mount) -> None:
        u = (np.arange(model.width, dtype=np.float64) - model.cx) / model.fx
        v = (np.arange(model.height, dtype=np.float64) - model.cy) / model.fy
        a, b = np.meshgrid(u, v)                       # (h, w)
        ct, st = math.cos(mount.tilt), math.sin(mount.tilt)
        fwd = ct - b * st
        if (fwd <= 1e-6).any():
            msg = f'camera tilt {mount.tilt!r} rad makes pixels look straight down'
            raise ConfigError(msg)
        left = -a
        up = -(st + b * ct)
        self.horiz = np.hypot(fwd, left)               # horizontal length per unit depth
        self.slope = up / self.horiz                   # rise per metre of horizontal travel
        az = np.arctan2(left, fwd)                     # bearing in the robot frame
        if abs(mount.tilt) < 1e-12:
            self.fan = az[0].copy()                    # one exact azimuth per column
            self.index = np.broadcast_to(np.arange(model.width), az.shape)
        else:
            step = 0.25 / max(model.fx, 1.0)
            lo, hi = float(az.min()), float(az.max())
            n = int(math.ceil((hi - lo) / step)) + 1
            self.fan = lo + step * np.arange(n)
            self.index = np.clip(np.rint((az - lo) / step).astype(np.int64), 0, n - 1)
        self.max_horiz = float(self.horiz.max())


def reference_trace_runs(height: np.ndarray, spec: GridSpec, x: float, y: float,
                         angles: np.ndarray, max_range: float, max_runs: int = MAX_RUNS
                         ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Obstacle runs along 2-D rays through a height field (exact cell traversal).

    Returns (s_in, s_out, h), each (len(angles), max_runs): the distances (m) where each ray
    enters and leaves the k-th run of equal non-zero height, and that height (0 = no run).
    Cells outside the grid are free.
    """
    res = spec.resolution
    gx, gy = (x - spec.origin_x) / res, (y - spec.origin_y) / res
    reach = max_range / res
    dx, dy = np.cos(angles), np.sin(angles)
    n = int(math.ceil(reach)) + 2
    k = np.arange(1, n + 1, dtype=np.float64)

    def crossings(g: float, d: np.ndarray) -> np.ndarray:
        """Distances (in cells) to the grid lines a ray crosses along one axis."""
        fl = math.floor(g)
        first = np.where(d > 0, fl + 1.0 - g, 1.0 if g == fl else g - fl)
        with np.errstate(divide='ignore'):
            out = (first[:, None] + (k[None, :] - 1.0)) / np.abs(d)[:, None]
        out[np.abs(d) < 1e-12] = np.inf
        return out

    s = np.concatenate([np.zeros((len(angles), 1)), crossings(gx, dx), crossings(gy, dy)],
                       axis=1)
    s.sort(axis=1)
    s = np.minimum(s, reach)
    mid = 0.5 * (s[:, :-1] + s[:, 1:])
    col = np.floor(gx + mid * dx[:, None]).astype(np.int64)
    row = np.floor(gy + mid * dy[:, None]).astype(np.int64)
    inside = (row >= 0) & (row < spec.height) & (col >= 0) & (col < spec.width)
    h = np.zeros(mid.shape, dtype=np.float32)
    h[inside] = height[row[inside], col[inside]]
    # A zero-length segment (a ray through a cell corner) belongs to no cell: it takes the
    # height of the segment before it, so it neither splits a run nor invents one.
    zero = s[:, 1:] <= s[:, :-1]
    zr, zc = np.nonzero(zero[:, 1:])
    h[zr, zc + 1] = h[zr, zc]
    h[:, 0] = np.where(zero[:, 0], 0.0, h[:, 0])
    h[s[:, :-1] >= reach] = 0.0
    prev = np.concatenate([np.zeros((len(angles), 1), dtype=np.float32), h[:, :-1]], axis=1)
    nxt = np.concatenate([h[:, 1:], np.zeros((len(angles), 1), dtype=np.float32)], axis=1)
    starts = (h > 0) & (h != prev)
    ends = (h > 0) & (h != nxt)
    s_in = np.full((len(angles), max_runs), np.inf)
    s_out = np.full((len(angles), max_runs), np.inf)
    hh = np.zeros((len(angles), max_runs), dtype=np.float64)
    for flags, target, offset in ((starts, s_in, 0), (ends, s_out, 1)):
        rank = np.cumsum(flags, axis=1) - 1
        keep = flags & (rank < max_runs)
        r_idx, c_idx = np.nonzero(keep)
        target[r_idx, rank[r_idx, c_idx]] = s[r_idx, c_idx + offset] * res
        if offset == 0:
            hh[r_idx, rank[r_idx, c_idx]] = h[r_idx, c_idx]
    return s_in, s_out, hh


def reference_render(renderer: DepthRenderer, pose: tuple[float, float, float],
                     max_runs: int = MAX_RUNS) -> np.ndarray:
    """The original renderer, kept to check and time :meth:`DepthRenderer.render` against.

    Every pixel gathers its fan ray's runs as (H, W, max_runs) arrays (float64). The original
    kept ``MAX_RUNS`` runs per ray, so a pixel whose first hit is a later run (a ray grazing a
    rotated box's stepped edge makes many short runs) saw nothing; the optimised renderer keeps
    every run up to the first one that hides the rest, and equals this with a larger
    ``max_runs``.
    """
    rays = renderer._fan_rays()
    cam_x, cam_y = renderer.camera_position(pose)
    reach = renderer.model.max_depth * rays.max_horiz + renderer.world.spec.resolution
    s_in, s_out, h = reference_trace_runs(renderer.world.height, renderer.world.spec, cam_x,
                                          cam_y, pose[2] + rays.fan, reach, max_runs)
    hc = renderer.mount.height
    t = rays.slope[..., None]                       # (H, W, 1)
    idx = rays.index
    si, so, hh = s_in[idx], s_out[idx], h[idx]      # (H, W, K)
    with np.errstate(invalid='ignore', over='ignore'):
        z_in = hc + t * si
        z_out = hc + t * so
        front = (hh > 0) & (z_in >= 0.0) & (z_in <= hh)
        with np.errstate(divide='ignore'):
            top_s = np.where(t < 0, (hh - hc) / np.where(t < 0, t, -1.0), np.inf)
        top = (hh > 0) & (t < 0) & (z_in > hh) & (z_out <= hh)
        cand = np.where(front, si, np.where(top, top_s, np.inf))
    s_hit = cand.min(axis=2)
    slope = rays.slope
    with np.errstate(divide='ignore'):
        floor = np.where(slope < 0, -hc / np.where(slope < 0, slope, -1.0), np.inf)
    s_hit = np.minimum(s_hit, floor)
    depth = s_hit / rays.horiz
    depth[~np.isfinite(depth) | (depth > renderer.model.max_depth)] = 0.0
    return depth



def reference_kinect_measure(depth: np.ndarray, model: KinectModel, rng: np.random.Generator
                   ) -> np.ndarray:
    """The original Kinect model (float64 NumPy throughout), kept as the reference."""
    z = np.asarray(depth, dtype=np.float64)
    valid = z > 0.0
    if model.edge_jump > 0.0:
        jump = np.zeros(z.shape, dtype=bool)
        zz = np.where(valid, z, 0.0)
        dv = np.abs(np.diff(zz, axis=0)) > model.edge_jump
        dh = np.abs(np.diff(zz, axis=1)) > model.edge_jump
        jump[:-1] |= dv
        jump[1:] |= dv
        jump[:, :-1] |= dh
        jump[:, 1:] |= dh
        valid &= ~jump
    noise = rng.standard_normal(z.shape)
    if model.noise_correlation > 0.0:
        import cv2

        noise = cv2.GaussianBlur(noise, (0, 0), model.noise_correlation,
                                 borderType=cv2.BORDER_REFLECT)
        noise /= max(float(noise.std()), 1e-12)
    if model.noise_base > 0.0 or model.noise_quad > 0.0:
        z = z + (model.noise_base + model.noise_quad * z * z) * noise
    if model.disparity_step > 0.0:
        with np.errstate(divide='ignore'):
            w = np.where(z > 0, 1.0 / np.where(z > 0, z, 1.0), 0.0)
        wq = np.rint(w / model.disparity_step) * model.disparity_step
        z = np.where(wq > 0, 1.0 / np.where(wq > 0, wq, 1.0), 0.0)
    valid &= (z >= model.min_depth) & (z <= model.max_depth)
    if model.dropout > 0:
        valid &= rng.random(z.shape) >= model.dropout
    mm = np.where(valid, np.rint(z * 1000.0), 0.0)
    return mm.astype(np.uint16)


class OdometrySimulator:
    """Noisy wheel odometry: the motion model applied to true increments, integrated."""

    def __init__(self, model: OdometryMotionModel, start: tuple[float, float, float],
                 rng: np.random.Generator, odom_start: tuple[float, float, float] = (0, 0, 0)
                 ) -> None:
        self.model = model
        self.rng = rng
        self._true = tuple(float(v) for v in start)
        self.pose = np.array(odom_start, dtype=np.float64)

    def step(self, true_pose: tuple[float, float, float]) -> np.ndarray:
        """Advance to the next true pose; returns the odometry pose (x, y, yaw) in odom."""
        # The increment is expressed in the robot's frame, so transform it from the map frame's
        # true poses into the odom frame by starting the odometry at the same relative pose.
        prev = self._true
        cur = tuple(float(v) for v in true_pose)
        rel = _relative(prev, cur)
        moved = self.model.sample(np.array([[0.0, 0.0, 0.0]]), (0.0, 0.0, 0.0), rel, self.rng)
        dx, dy, dth = moved[0]
        x, y, th = self.pose
        c, s = math.cos(th), math.sin(th)
        self.pose = np.array([x + c * dx - s * dy, y + s * dx + c * dy,
                              math.atan2(math.sin(th + dth), math.cos(th + dth))])
        self._true = cur
        return self.pose.copy()


def _relative(a: tuple[float, ...], b: tuple[float, ...]) -> tuple[float, float, float]:
    """Pose b in the frame of pose a."""
    c, s = math.cos(a[2]), math.sin(a[2])
    dx, dy = b[0] - a[0], b[1] - a[1]
    dth = math.atan2(math.sin(b[2] - a[2]), math.cos(b[2] - a[2]))
    return c * dx + s * dy, -s * dx + c * dy, dth
