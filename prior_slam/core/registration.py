"""Registering a prior grid to the robot's first scans (a drawing placed by hand, made exact).

A drawing is placed in the map frame by hand (its YAML origin), typically a wall's thickness
and a degree or two off. The first scans, taken at odometry poses in that same map frame,
show where the walls really are. :func:`register_prior` finds the rigid correction of the
prior that brings its walls onto the scan end points; :func:`apply_correction` moves the prior
by it, on the same cells.

Method: the prior's walls (P(occupied) > 0.5, known cells) give a signed distance field in
metres, zero on the walls' faces (the boundary between a wall cell and a free cell), positive
in free space and negative inside walls; it is read with bilinear interpolation and its
gradient. The end points of the hit beams of the first ``scans`` scans are moved by an SE(2)
transform (rotation about their centroid) that minimises the robust (Tukey) sum of squared
field values, by Levenberg-Marquardt. Coarse to fine: the field is first blurred and the
robust scale wide (a basin of tens of centimetres), then sharper; several starts (yaw and
translation offsets) run, and the one with the lowest fine cost wins, so a drawing 0.3 m and
5 deg off is found. Odometry drifts within a few scans by as much as a drawing is off, so the
scans' poses are then refined jointly with the correction (``refine_poses``): each pose may
leave its odometry within the odometry's uncertainty (``odometry_alphas``, per increment
between scans), the first scan's pose being the anchor that ties the map frame to the start
pose. The result is refused (RegistrationError, naming the value) when there are too few end
points, too few of them end on a wall after registration, the walls seen do not fix every
direction (a corridor), the correction's standard deviation (from the fit's Hessian) is too
large, or the correction is larger than a hand placement can be.

Convention: the correction moves the prior; a point x of the prior goes to
R(dyaw) (x - centre) + centre + (dx, dy), ``centre`` being the centre of the prior's grid in
the map frame (the same centre common.misregistered turns a drawing about).
"""
from __future__ import annotations

import math
from collections.abc import Iterable, Sequence
from dataclasses import asdict, dataclass, field
from typing import Any

import cv2
import numpy as np

from prior_slam.core.grid import GridSpec
from prior_slam.core.ism import usable_beams
from prior_slam.core.prior import PriorGrid
from prior_slam.core.scan import Scan
from prior_slam.errors import ConfigError, PriorSlamError


# A point counts as on a face turned towards its sensor while the field's slope along its beam
# is below this fraction of the slope's size (0: exactly perpendicular; a little above keeps
# beams that graze a wall, whose slope along the beam is about zero).
FACING_TOLERANCE = 0.25


# Readings of a drawing that no rigid correction reaches, tried after the fit: the plan's scale
# misread (its resolution off by these factors), the drawing mirrored (scanned or exported
# flipped), or turned by a quarter turn or more. One that puts clearly more end points on a wall
# than the drawing as placed (ALTERNATIVE_MARGIN more of them) refuses the registration and is
# named, instead of a rigid correction fitted to the wrong drawing.
ALTERNATIVE_SCALES = (0.8, 0.85, 0.9, 0.94, 0.97, 1.03, 1.06, 1.1, 1.15, 1.2)
ALTERNATIVE_MARGIN = 0.15


class RegistrationError(PriorSlamError):
    """The prior cannot be registered to the scans, or the result is not trustworthy."""


@dataclass
class RegistrationConfig:
    """How a prior is registered to scans (distances in metres, angles in degrees)."""

    scans: int = 15                   # first scans with end points (hits) that are used
    max_points: int = 5000            # end points kept (evenly spread over the scans)
    coarse_points: int = 800          # of them, used on the first (coarsest) level
    min_points: int = 100             # fewer usable end points than this: refused
    max_range: float | None = None    # beams longer than this are left out (default: scan's)
    # coarse to fine: (field blur sd, Tukey scale) per level
    levels: tuple[tuple[float, float], ...] = ((0.2, 0.8), (0.05, 0.3), (0.0, 0.12))
    start_yaws: tuple[float, ...] = (-6.0, -3.0, 0.0, 3.0, 6.0)
    start_shift: float = 0.2          # translation starts at 0 and +-this along x and y
    max_iterations: int = 40          # per level and start
    inlier_distance: float = 0.1      # an end point within this of a prior wall face is an inlier
    min_inlier_fraction: float = 0.5  # after registration, or the result is refused
    min_constraint: float = 0.05      # weakest translation direction's mean squared normal
    max_shift: float = 1.0            # larger corrections are refused
    max_yaw: float = 15.0
    # The scans' own poses are refined with the correction (each scan's pose may move from
    # its odometry within the odometry's uncertainty; the first scan's pose is the anchor).
    refine_poses: bool = True
    # End points must sit on wall faces turned towards their sensor (see ``facing``): without
    # it a drawing can be fitted a wall's thickness off, every end point on the far face.
    facing_faces: bool = True
    # odometry noise per increment between scans, in the variance form of core/motion.py:
    # typical wheel odometry, sd 4.5% of a turn (+1.3 deg per metre) and 4.5% of a distance
    # (+2.2 cm per radian)
    odometry_alphas: tuple[float, float, float, float] = (0.002, 0.0005, 0.002, 0.0005)
    point_sigma: float = 0.05         # m: a scan end point's distance noise
    effective_points: int = 60        # a scan's end points weigh as this many independent ones
    max_sd_shift: float = 0.1         # m: a less certain correction is refused
    max_sd_yaw: float = 2.0           # deg
    # m: the correction's standard deviation at the prior's farthest walls (a corner of their
    # bounding box): a yaw fixed by a few walls near the start swings walls 30 m away by
    # decimetres; such a registration is refused (use scans spread over more of the building)
    max_sd_walls: float = 0.2
    # try the drawing at other scales, mirrored and turned (ALTERNATIVE_SCALES), and refuse
    # when one of them fits clearly better than the drawing as placed
    alternatives: bool = True
    # a correction that lowers the share of end points near a wall (whichever face) by more
    # than this, and does not raise the share on faces turned to the sensors, is refused: the
    # fit's optimum is then not where the scans lie on the walls
    max_near_loss: float = 0.02

    def validate(self) -> None:
        for name in ('scans', 'max_points', 'coarse_points', 'min_points', 'max_iterations'):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int) or v < 1:
                msg = f'registration field {name!r} must be an integer >= 1, got {v!r}'
                raise ConfigError(msg)
        for name in ('start_shift', 'inlier_distance', 'min_inlier_fraction', 'min_constraint',
                     'max_near_loss',
                     'max_shift', 'max_yaw', 'point_sigma', 'effective_points', 'max_sd_shift',
                     'max_sd_yaw', 'max_sd_walls',
                     *(f'odometry_alphas[{i}]' for i in range(4))):
            if name.startswith('odometry_alphas'):
                if len(self.odometry_alphas) != 4:
                    msg = ("registration field 'odometry_alphas' must hold 4 numbers, got "
                           f'{self.odometry_alphas!r}')
                    raise ConfigError(msg)
                v = self.odometry_alphas[int(name[-2])]
            else:
                v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) \
                    or v < 0:
                msg = f'registration field {name!r} must be a finite number >= 0, got {v!r}'
                raise ConfigError(msg)
        if self.point_sigma <= 0 or self.effective_points < 1:
            msg = (f"registration fields 'point_sigma' and 'effective_points' must be > 0, got "
                   f'{self.point_sigma!r}, {self.effective_points!r}')
            raise ConfigError(msg)
        if self.inlier_distance <= 0:
            msg = f"registration field 'inlier_distance' must be > 0, got {self.inlier_distance!r}"
            raise ConfigError(msg)
        if self.min_inlier_fraction > 1:
            msg = ("registration field 'min_inlier_fraction' must be in [0, 1], got "
                   f'{self.min_inlier_fraction!r}')
            raise ConfigError(msg)
        if self.max_range is not None and not (math.isfinite(self.max_range)
                                               and self.max_range > 0):
            msg = f"registration field 'max_range' must be > 0, got {self.max_range!r}"
            raise ConfigError(msg)
        if not self.levels:
            raise ConfigError("registration field 'levels' must not be empty")
        for blur, scale in self.levels:
            if not (math.isfinite(blur) and blur >= 0 and math.isfinite(scale) and scale > 0):
                msg = (f"registration field 'levels' needs (blur >= 0, scale > 0) pairs, got "
                       f'{(blur, scale)!r}')
                raise ConfigError(msg)
        if not self.start_yaws or not all(math.isfinite(y) for y in self.start_yaws):
            msg = f"registration field 'start_yaws' must be finite degrees, got {self.start_yaws!r}"
            raise ConfigError(msg)


@dataclass
class Registration:
    """The correction of a prior (see the module docstring) and how well it fits."""

    dx: float
    dy: float
    dyaw: float                         # rad
    centre: tuple[float, float]         # map-frame point the rotation is about
    diagnostics: dict[str, Any] = field(default_factory=dict)

    def matrix(self) -> np.ndarray:
        """3x3 homogeneous map-frame transform of the correction (prior -> registered)."""
        return correction_matrix(self.dx, self.dy, self.dyaw, self.centre)

    def transform(self, xy: np.ndarray) -> np.ndarray:
        """Map-frame points of the prior moved by the correction."""
        m = self.matrix()
        xy = np.asarray(xy, dtype=np.float64)
        return xy @ m[:2, :2].T + m[:2, 2]

    def as_dict(self) -> dict[str, Any]:
        d = asdict(self)
        d['dyaw_deg'] = math.degrees(self.dyaw)
        d['centre'] = list(self.centre)
        return d


def correction_matrix(dx: float, dy: float, dyaw: float, centre: Sequence[float]
                      ) -> np.ndarray:
    """3x3 transform x -> R(dyaw) (x - centre) + centre + (dx, dy)."""
    c, s = math.cos(dyaw), math.sin(dyaw)
    r = np.array([[c, -s], [s, c]])
    ctr = np.asarray(centre, dtype=np.float64)
    m = np.eye(3)
    m[:2, :2] = r
    m[:2, 2] = ctr - r @ ctr + np.array([dx, dy])
    return m


def correction_about(matrix: np.ndarray, centre: Sequence[float]
                     ) -> tuple[float, float, float]:
    """(dx, dy, dyaw) of a 3x3 rigid map-frame transform as a correction about ``centre``
    (the inverse of ``correction_matrix``)."""
    m = np.asarray(matrix, dtype=np.float64)
    rc = np.asarray(centre, dtype=np.float64)
    t = m[:2, :2] @ rc + m[:2, 2] - rc
    return float(t[0]), float(t[1]), math.atan2(m[1, 0], m[0, 0])


def moved_origin(origin: Sequence[float], matrix: np.ndarray) -> tuple[float, float, float]:
    """A drawing's origin (x, y, yaw of its bottom-left corner in the map frame) moved by a
    3x3 map-frame transform (a correction's ``matrix()``): a prior rebuilt from the drawing
    placed there has its walls where the correction puts them, rasterised afresh."""
    x, y, yaw = (float(v) for v in origin)
    m = np.asarray(matrix, dtype=np.float64)
    p = m @ np.array([x, y, 1.0])
    turned = yaw + math.atan2(m[1, 0], m[0, 0])
    return (float(p[0]), float(p[1]), math.atan2(math.sin(turned), math.cos(turned)))


def grid_centre(spec: GridSpec) -> tuple[float, float]:
    """The map-frame centre of a grid (the rotation centre of corrections)."""
    return (spec.origin_x + 0.5 * spec.width * spec.resolution,
            spec.origin_y + 0.5 * spec.height * spec.resolution)


# ---------------------------------------------------------------------------------- inputs

def scan_endpoints(scans: Iterable[Scan], sensor_poses: Iterable[Sequence[float]],
                   max_range: float | None = None) -> np.ndarray:
    """(N, 2) map-frame end points of the hit beams of ``scans`` seen from ``sensor_poses``
    (the sensor's pose in the map frame at each scan)."""
    out = []
    for scan, pose in zip(scans, sensor_poses, strict=False):
        x, y, yaw = (float(v) for v in pose)
        if not (math.isfinite(x) and math.isfinite(y) and math.isfinite(yaw)):
            msg = f'registration sensor pose must be finite, got {tuple(pose)!r}'
            raise ConfigError(msg)
        rmax = scan.range_max if max_range is None else min(max_range, scan.range_max)
        a, ln, hit = usable_beams(scan, rmax)
        a, ln = a[hit], ln[hit]
        if a.size:
            out.append(np.column_stack([x + ln * np.cos(yaw + a), y + ln * np.sin(yaw + a)]))
    if not out:
        return np.zeros((0, 2))
    return np.concatenate(out)


def wall_mask(prior: PriorGrid) -> np.ndarray:
    """The prior's wall cells: P(occupied) > 0.5 and known."""
    return (np.asarray(prior.p_occ) > 0.5) & ~np.asarray(prior.unknown, dtype=bool)


def signed_field(walls: np.ndarray, resolution: float) -> np.ndarray:
    """Signed distance (m) at cell centres to the walls' faces: + in free space, - in walls.

    A free cell next to a wall is +res/2, a wall cell next to free space -res/2, so the
    bilinear reading is zero on the boundary between them (where a beam ends).
    """
    w = walls.astype(bool)
    if not w.any():
        raise RegistrationError('the prior has no wall cells (P(occupied) > 0.5) to register to')
    out_d = cv2.distanceTransform(np.where(w, 0, 255).astype(np.uint8), cv2.DIST_L2,
                                  cv2.DIST_MASK_PRECISE)
    if (~w).any():
        in_d = cv2.distanceTransform(np.where(w, 255, 0).astype(np.uint8), cv2.DIST_L2,
                                     cv2.DIST_MASK_PRECISE)
    else:
        in_d = np.zeros(w.shape, np.float32)
    d = np.where(w, -(in_d.astype(np.float64) - 0.5), out_d.astype(np.float64) - 0.5)
    return d * resolution


def _blurred(field_m: np.ndarray, sigma_m: float, resolution: float) -> np.ndarray:
    if sigma_m <= 0:
        return field_m
    s = sigma_m / resolution
    k = int(2 * math.ceil(3 * s) + 1)
    return cv2.GaussianBlur(field_m, (k, k), s, borderType=cv2.BORDER_REPLICATE)


def sample(field_m: np.ndarray, spec: GridSpec, x: np.ndarray, y: np.ndarray
           ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Bilinear (value, d/dx, d/dy, inside) of a cell-centre field at map points."""
    u = (x - spec.origin_x) / spec.resolution - 0.5
    v = (y - spec.origin_y) / spec.resolution - 0.5
    h, w = field_m.shape
    inside = (u >= 0) & (u <= w - 1) & (v >= 0) & (v <= h - 1)
    j0 = np.clip(np.floor(u).astype(np.int64), 0, max(w - 2, 0))
    i0 = np.clip(np.floor(v).astype(np.int64), 0, max(h - 2, 0))
    j1 = np.minimum(j0 + 1, w - 1)
    i1 = np.minimum(i0 + 1, h - 1)
    fu = np.clip(u - j0, 0.0, 1.0)
    fv = np.clip(v - i0, 0.0, 1.0)
    f00, f01 = field_m[i0, j0], field_m[i0, j1]
    f10, f11 = field_m[i1, j0], field_m[i1, j1]
    bottom = f00 + (f01 - f00) * fu
    top = f10 + (f11 - f10) * fu
    val = bottom + (top - bottom) * fv
    gx = ((f01 - f00) * (1 - fv) + (f11 - f10) * fv) / spec.resolution
    gy = (top - bottom) / spec.resolution
    return val, gx, gy, inside


# ---------------------------------------------------------------------------- optimisation

def _tukey(r: np.ndarray, c: float) -> tuple[np.ndarray, np.ndarray]:
    """(weight, rho) of Tukey's biweight at scale ``c``."""
    z = np.minimum((r / c) ** 2, 1.0)
    w = (1.0 - z) ** 2
    rho = (c * c / 6.0) * (1.0 - (1.0 - z) ** 3)
    return w, rho


def _moved(pts: np.ndarray, ctr: np.ndarray, p: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Points rotated by p[2] about ``ctr`` and shifted by p[:2]; and d(point)/d(yaw)."""
    c, s = math.cos(p[2]), math.sin(p[2])
    d = pts - ctr
    rx = c * d[:, 0] - s * d[:, 1]
    ry = s * d[:, 0] + c * d[:, 1]
    q = np.column_stack([rx + ctr[0] + p[0], ry + ctr[1] + p[1]])
    dq = np.column_stack([-ry, rx])
    return q, dq


def facing(gx: np.ndarray, gy: np.ndarray, rays: np.ndarray | None, yaw: float
           ) -> np.ndarray | bool:
    """Whether each point sits on a wall face that faces its sensor.

    A beam ends on the face it meets first: going on along the beam the field falls (into the
    wall). A point whose field rises along its beam sits on the far face of a wall, a
    wall's thickness from where the sensor saw it; it is not a match (the fit would otherwise
    happily slide a drawing by one wall thickness). ``rays``: unit beam directions (N, 2) in
    the frame before the correction, turned here by its ``yaw``; None: no test.
    """
    if rays is None:
        return True
    c, s = math.cos(yaw), math.sin(yaw)
    along = gx * (c * rays[:, 0] - s * rays[:, 1]) + gy * (s * rays[:, 0] + c * rays[:, 1])
    return along <= FACING_TOLERANCE * np.hypot(gx, gy)


def _evaluate(field_m: np.ndarray, spec: GridSpec, pts: np.ndarray, ctr: np.ndarray,
              p: np.ndarray, c: float, rays: np.ndarray | None = None
              ) -> tuple[float, tuple[np.ndarray, ...]]:
    """Mean Tukey cost of the moved points (a point off the grid, or on a wall face turned
    away from its sensor, costs the maximum) and what a Gauss-Newton step needs there
    (residuals, weights, Jacobian)."""
    q, dq = _moved(pts, ctr, p)
    val, gx, gy, inside = sample(field_m, spec, q[:, 0], q[:, 1])
    w, rho = _tukey(val, c)
    inside = inside & facing(gx, gy, rays, float(p[2]))
    rho = np.where(inside, rho, c * c / 6.0)
    w = np.where(inside, w, 0.0)
    jac = np.column_stack([gx, gy, gx * dq[:, 0] + gy * dq[:, 1]])
    return float(np.mean(rho)), (val, w, jac)


def _cost(field_m: np.ndarray, spec: GridSpec, pts: np.ndarray, ctr: np.ndarray,
          p: np.ndarray, c: float, rays: np.ndarray | None = None) -> float:
    return _evaluate(field_m, spec, pts, ctr, p, c, rays)[0]


def _damped_step(hess: np.ndarray, grad: np.ndarray, lam: float, cost: float, v: np.ndarray,
                 evaluate: Any) -> tuple[tuple[Any, ...] | None, float]:
    """One Levenberg-Marquardt step from ``v``: the damping grows tenfold until a step does
    not raise the cost (at most 8 tries). Returns ((v + step, its cost, its parts, step) or
    None, the damping for the next step); ``evaluate(v) -> (cost, parts)``."""
    for _ in range(8):
        a = hess + lam * np.diag(np.diag(hess) + 1e-12)
        try:
            step = -np.linalg.solve(a, grad)
        except np.linalg.LinAlgError:
            lam *= 10.0
            continue
        cand = v + step
        new, parts = evaluate(cand)
        if new <= cost:
            return (cand, new, parts, step), max(lam / 3.0, 1e-7)
        lam *= 10.0
    return None, lam


def _lm(field_m: np.ndarray, spec: GridSpec, pts: np.ndarray, ctr: np.ndarray,
        p: np.ndarray, c: float, iterations: int, rays: np.ndarray | None = None
        ) -> tuple[np.ndarray, int]:
    """Levenberg-Marquardt with Tukey IRLS weights; returns the parameters and iterations.

    Stops when a step moves the points less than 1e-5 m (translation, and rotation times
    the points' spread) or the cost stops falling."""
    lam = 1e-3
    cost, (val, w, jac) = _evaluate(field_m, spec, pts, ctr, p, c, rays)
    spread = max(float(np.sqrt(np.mean(np.sum((pts - ctr) ** 2, axis=1)))), 1e-3)
    it = 0
    for it in range(1, iterations + 1):  # noqa: B007
        if not np.any(w > 0):
            break
        jw = jac * w[:, None]
        accepted, lam = _damped_step(jw.T @ jac, jw.T @ val, lam, cost, p,
                                     lambda q: _evaluate(field_m, spec, pts, ctr, q, c, rays))
        if accepted is None:
            break
        p, new, (val, w, jac), step = accepted
        small = math.hypot(step[0], step[1]) + abs(step[2]) * spread < 1e-5
        stalled = cost - new <= 1e-12 * max(cost, 1e-12)
        cost = new
        if small or stalled:
            break
    return p, it


def _fit(levels: list[np.ndarray], scales: list[float], spec: GridSpec, pts: np.ndarray,
         ctr: np.ndarray, starts: list[np.ndarray], iterations: int, coarse_points: int,
         rays: np.ndarray | None = None) -> tuple[np.ndarray, int, int, int]:
    """Coarse to fine from every start: all starts on the first level (on at most
    ``coarse_points`` points), then the distinct results on the finer levels. Returns the
    parameters with the lowest fine cost, the iterations of that start, of all starts, and
    the index of the winning start."""
    pick = _even(len(pts), coarse_points)
    sub = pts[pick]
    sub_rays = None if rays is None else rays[pick]
    total = 0
    found: list[tuple[np.ndarray, int, int]] = []    # (parameters, iterations, start index)
    for k, s in enumerate(starts):
        p, it = _lm(levels[0], spec, sub, ctr, s.copy(), scales[0], iterations, sub_rays)
        total += it
        if any(math.hypot(*(p[:2] - q[:2])) < 0.01 and abs(p[2] - q[2]) < 2e-3
               for q, _i, _k in found):
            continue
        found.append((p, it, k))
    best: tuple[float, np.ndarray, int, int] | None = None
    for p, it, k in found:
        for fld, c in zip(levels[1:], scales[1:], strict=True):
            p, more = _lm(fld, spec, pts, ctr, p, c, iterations, rays)
            it += more
            total += more
        cost = _cost(levels[-1], spec, pts, ctr, p, scales[-1], rays)
        # a later start must be clearly better to replace an earlier (smaller) one
        if best is None or cost < best[0] - 1e-9:
            best = (cost, p, it, k)
    assert best is not None
    return best[1], best[2], total, best[3]


def _even(n: int, count: int) -> np.ndarray:
    if n <= count:
        return np.arange(n)
    return np.unique(np.linspace(0, n - 1, count).round().astype(np.int64))


def _pose_points(poses: np.ndarray, local: np.ndarray, idx: np.ndarray) -> np.ndarray:
    """Map-frame points of sensor-frame ``local`` points seen from ``poses[idx]``."""
    c, s = np.cos(poses[idx, 2]), np.sin(poses[idx, 2])
    return np.column_stack([poses[idx, 0] + c * local[:, 0] - s * local[:, 1],
                            poses[idx, 1] + s * local[:, 0] + c * local[:, 1]])


def _rays(pts: np.ndarray, poses: np.ndarray, idx: np.ndarray) -> np.ndarray:
    """Unit directions from each point's sensor (``poses[idx]``) to the point."""
    d = pts - poses[idx, :2]
    return d / np.maximum(np.hypot(d[:, 0], d[:, 1]), 1e-9)[:, None]


def _relative(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Pose b in a's frame."""
    c, s = math.cos(a[2]), math.sin(a[2])
    dx, dy = b[0] - a[0], b[1] - a[1]
    return np.array([c * dx + s * dy, -s * dx + c * dy,
                     math.atan2(math.sin(b[2] - a[2]), math.cos(b[2] - a[2]))])


def _odometry_terms(poses: np.ndarray, incs: np.ndarray, sd: np.ndarray) -> np.ndarray:
    """Whitened odometry residuals (K-1, 3): each relative pose against its odometry."""
    out = np.zeros((len(incs), 3))
    for i in range(len(incs)):
        rel = _relative(poses[i], poses[i + 1])
        e = _relative(incs[i], rel)
        out[i] = e / sd[i]
    return out


def _refine_poses(fld: np.ndarray, spec: GridSpec, local: np.ndarray, idx: np.ndarray,
                  poses0: np.ndarray, ctr: np.ndarray, p0: np.ndarray, c: float,
                  cfg: RegistrationConfig, use_rays: bool = True
                  ) -> tuple[np.ndarray, np.ndarray, int, np.ndarray]:
    """Joint refinement of the correction and the scans' poses (the first pose fixed): Tukey
    point terms plus the odometry between consecutive scans, by Levenberg-Marquardt. Returns
    the correction's parameters, the poses, the iterations and the correction's covariance."""
    k = len(poses0)
    a1, a2, a3, a4 = cfg.odometry_alphas
    incs = np.array([_relative(poses0[i], poses0[i + 1]) for i in range(k - 1)])
    trans = np.hypot(incs[:, 0], incs[:, 1])
    rot = np.abs(incs[:, 2])
    sd_t = np.sqrt(a3 * trans ** 2 + a4 * rot ** 2 + 1e-3 ** 2)
    sd_r = np.sqrt(a1 * rot ** 2 + a2 * trans ** 2 + math.radians(0.05) ** 2)
    sd = np.column_stack([sd_t, sd_t, sd_r])
    pw = _point_weights(idx, k, cfg)
    n_var = 3 * k           # correction (3) and poses 1..k-1 (3 each)

    def unpack(v: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        poses = poses0.copy()
        poses[1:] = v[3:].reshape(k - 1, 3)
        return v[:3], poses

    def total(v: np.ndarray) -> tuple[float, Any]:
        p, poses = unpack(v)
        e = _pose_points(poses, local, idx)
        q, dq = _moved(e, ctr, p)
        val, gx, gy, inside = sample(fld, spec, q[:, 0], q[:, 1])
        w, rho = _tukey(val, c)
        if use_rays:
            inside = inside & facing(gx, gy, _rays(e, poses, idx), float(p[2]))
        rho = np.where(inside, rho, c * c / 6.0)
        w = np.where(inside, w, 0.0)
        odo = _odometry_terms(poses, incs, sd)
        cost = float(np.sum(pw * rho) + 0.5 * np.sum(odo ** 2))
        return cost, (p, poses, e, val, gx, gy, w, dq, odo)

    def normal_equations(v: np.ndarray, parts: Any) -> tuple[np.ndarray, np.ndarray]:
        p, poses, e, val, gx, gy, w, dq, odo = parts
        ct, st = math.cos(p[2]), math.sin(p[2])
        # d r / d e = g^T R_T
        ge_x = gx * ct + gy * st
        ge_y = -gx * st + gy * ct
        rz = e - poses[idx, :2]
        jt = np.column_stack([gx, gy, gx * dq[:, 0] + gy * dq[:, 1]])
        jp = np.column_stack([ge_x, ge_y, -ge_x * rz[:, 1] + ge_y * rz[:, 0]])
        ww = w * pw
        hess = np.zeros((n_var, n_var))
        grad = np.zeros(n_var)
        hess[:3, :3] = (jt * ww[:, None]).T @ jt
        grad[:3] = (jt * ww[:, None]).T @ val
        for i in range(1, k):
            sel = idx == i
            if not sel.any():
                continue
            js, jps, ws, vs = jt[sel], jp[sel], ww[sel], val[sel]
            o = 3 * i
            hess[o:o + 3, o:o + 3] = (jps * ws[:, None]).T @ jps
            cross = (js * ws[:, None]).T @ jps
            hess[:3, o:o + 3] = cross
            hess[o:o + 3, :3] = cross.T
            grad[o:o + 3] = (jps * ws[:, None]).T @ vs
        # odometry terms: numerical Jacobians of each whitened residual in its two poses
        h = 1e-6
        for i in range(k - 1):
            cols = [c0 for c0 in (3 * i, 3 * (i + 1)) if c0 > 0]
            base = odo[i]
            jac = np.zeros((3, n_var))
            for c0 in cols:
                for d in range(3):
                    vv = v.copy()
                    vv[c0 + d] += h
                    _p, pp = unpack(vv)
                    jac[:, c0 + d] = (_relative(incs[i], _relative(pp[i], pp[i + 1])) / sd[i]
                                      - base) / h
            hess += jac.T @ jac
            grad += jac.T @ base
        return hess, grad

    v = np.concatenate([p0, poses0[1:].ravel()])
    cost, parts = total(v)
    lam = 1e-3
    it = 0
    for it in range(1, cfg.max_iterations + 1):  # noqa: B007
        hess, grad = normal_equations(v, parts)
        accepted, lam = _damped_step(hess, grad, lam, cost, v, total)
        if accepted is None:
            break
        v, new, parts, step = accepted
        stalled = cost - new <= 1e-12 * max(cost, 1e-12)
        cost = new
        if np.max(np.abs(step)) < 1e-6 or stalled:
            break
    hess, _grad = normal_equations(v, parts)
    p, poses = unpack(v)
    return p, poses, it, _marginal(hess)


def _sd_at_walls(cov: np.ndarray, walls: np.ndarray, spec: GridSpec, ctr: np.ndarray
                 ) -> float:
    """Largest standard deviation (m) of where the fit (parameters' covariance ``cov``, its
    rotation about ``ctr``) puts a wall of the prior. The variance of a point's displacement
    is a convex quadratic of its position, so over the walls' bounding box it is largest at a
    corner; the corners stand for the farthest walls."""
    rows, cols = np.nonzero(walls)
    if rows.size == 0 or not np.isfinite(cov).all():
        return float('inf')
    xs = spec.origin_x + (np.array([cols.min(), cols.max() + 1])) * spec.resolution
    ys = spec.origin_y + (np.array([rows.min(), rows.max() + 1])) * spec.resolution
    worst = 0.0
    for x in xs:
        for y in ys:
            jac = np.array([[1.0, 0.0, -(y - ctr[1])], [0.0, 1.0, x - ctr[0]]])
            worst = max(worst, float(np.trace(jac @ cov @ jac.T)))
    return math.sqrt(max(worst, 0.0))


def _marginal(hess: np.ndarray) -> np.ndarray:
    """3x3 covariance of the first three parameters (the correction) from a Hessian."""
    try:
        return np.linalg.inv(hess)[:3, :3]
    except np.linalg.LinAlgError:
        return np.full((3, 3), np.inf)


def _point_weights(idx: np.ndarray, k: int, cfg: RegistrationConfig) -> np.ndarray:
    """Information of each end point: 1 / point_sigma^2, a scan's points together weighing
    at most as ``effective_points`` independent ones (their errors are correlated)."""
    counts = np.bincount(idx, minlength=k).astype(np.float64)
    return np.minimum(1.0, cfg.effective_points / np.maximum(counts[idx], 1.0)) \
        / cfg.point_sigma ** 2


def _rigid_covariance(fld: np.ndarray, spec: GridSpec, pts: np.ndarray, idx: np.ndarray,
                      ctr: np.ndarray, p: np.ndarray, c: float, cfg: RegistrationConfig,
                      rays: np.ndarray | None = None) -> np.ndarray:
    """Covariance of a rigid fit's parameters (Gauss-Newton Hessian of the point terms)."""
    _cost_, (_val, w, jac) = _evaluate(fld, spec, pts, ctr, p, c, rays)
    ww = w * _point_weights(idx, int(idx.max()) + 1 if idx.size else 1, cfg)
    return _marginal((jac * ww[:, None]).T @ jac)


def _register(prior: PriorGrid, local: np.ndarray, idx: np.ndarray, poses0: np.ndarray,
              cfg: RegistrationConfig, refine: bool, beams: bool = True) -> Registration:
    """Correction from sensor-frame end points ``local`` of scans ``idx`` at ``poses0``
    (``beams``: the points were seen from those poses, so the facing test applies)."""
    n_all = len(local)
    if n_all < cfg.min_points:
        msg = (f'too few scan end points to register the prior: {n_all} (need at least '
               f'{cfg.min_points}; use more scans)')
        raise RegistrationError(msg)
    keep = _even(n_all, cfg.max_points)
    local, idx = local[keep], idx[keep]
    pts0 = _pose_points(poses0, local, idx)
    spec = prior.spec
    fine = signed_field(wall_mask(prior), spec.resolution)
    levels = [_blurred(fine, b, spec.resolution) for b, _c in cfg.levels]
    scales = [float(c) for _b, c in cfg.levels]
    c_fine = scales[-1]
    ctr = pts0.mean(axis=0)
    starts = []
    sh = cfg.start_shift
    offsets = [(0.0, 0.0)] + ([(sh, 0.0), (-sh, 0.0), (0.0, sh), (0.0, -sh)] if sh > 0 else [])
    for yaw in cfg.start_yaws:
        for ox, oy in offsets:
            starts.append(np.array([ox, oy, math.radians(yaw)]))
    starts.sort(key=lambda s: (abs(s[2]), math.hypot(s[0], s[1])))
    use_rays = beams and cfg.facing_faces
    p, it_best, iterations, k_best = _fit(levels, scales, spec, pts0, ctr, starts,
                                          cfg.max_iterations, cfg.coarse_points,
                                          _rays(pts0, poses0, idx) if use_rays else None)
    rigid = p.copy()
    poses = poses0
    it_joint = 0
    if refine and len(poses0) > 1:
        p, poses, it_joint, cov = _refine_poses(fine, spec, local, idx, poses0, ctr, p, c_fine,
                                                cfg, use_rays)
    else:
        at = _pose_points(poses, local, idx)
        cov = _rigid_covariance(fine, spec, at, idx, ctr, p, c_fine, cfg,
                                _rays(at, poses, idx) if use_rays else None)
    sd_shift = float(math.sqrt(max(cov[0, 0] + cov[1, 1], 0.0)))
    sd_yaw = float(math.degrees(math.sqrt(max(cov[2, 2], 0.0))))
    sd_walls = _sd_at_walls(cov, wall_mask(prior), spec, ctr)
    pts = _pose_points(poses, local, idx)
    rays = _rays(pts, poses, idx) if use_rays else None
    cost = _cost(fine, spec, pts, ctr, p, c_fine, rays)

    def stats(at_poses: np.ndarray, par: np.ndarray
              ) -> tuple[float, float, np.ndarray, np.ndarray, float]:
        at = _pose_points(at_poses, local, idx)
        q, _dq = _moved(at, ctr, par)
        val, gx, gy, inside = sample(fine, spec, q[:, 0], q[:, 1])
        near = inside & (np.abs(val) <= cfg.inlier_distance)
        if use_rays:
            inside = inside & facing(gx, gy, _rays(at, at_poses, idx), float(par[2]))
        inl = inside & (np.abs(val) <= cfg.inlier_distance)
        frac = float(np.count_nonzero(inl)) / len(at)
        rms = float(np.sqrt(np.mean(val[inl] ** 2))) if inl.any() else float('nan')
        # near: within the distance of a wall whichever face (the facing test set aside)
        return frac, rms, inl, np.column_stack([gx, gy]), float(np.count_nonzero(near)) / len(at)

    frac0, rms0, _i0, _g0, near0 = stats(poses0, np.zeros(3))
    frac_r, rms_r, _ir, _gr, near_r = stats(poses0, rigid)
    frac1, rms1, inl, grad, near1 = stats(poses, p)
    # (when no other reading could fit clearly better, there is nothing to try)
    if cfg.alternatives and max(frac_r, frac1) + ALTERNATIVE_MARGIN <= 1.0:
        # from the unshifted starts only (the coarse level's wide basin does the rest)
        alt = _best_alternative(fine, levels, scales, spec, pts0, ctr,
                                [st for st in starts if not st[0] and not st[1]], cfg,
                                _rays(pts0, poses0, idx) if use_rays else None)
        # better by both measures: on faces turned to the sensors, and near a wall at all (a
        # map whose walls are traces around the surface has half its true end points past
        # the traces' middle, where the facing test alone prefers a drawing shrunk a little)
        if alt is not None and alt[1] >= max(frac_r, frac1) + ALTERNATIVE_MARGIN \
                and alt[3] >= max(near_r, near1) + ALTERNATIVE_MARGIN:
            msg = (f'registration refused: the drawing fits the scans better {alt[0]} '
                   f'({alt[1]:.0%} of the end points within {cfg.inlier_distance} m of a wall, '
                   f'against {max(frac_r, frac1):.0%} as placed); {alt[2]}')
            raise RegistrationError(msg)
    # how well the inliers' wall normals fix the translation in every direction
    if inl.any():
        g = grad[inl]
        g = g / np.maximum(np.linalg.norm(g, axis=1, keepdims=True), 1e-12)
        constraint = float(np.linalg.eigvalsh(g.T @ g / len(g))[0])
    else:
        constraint = 0.0
    # the fitted transform moves the points onto the prior; the correction is its inverse
    # (moving the prior onto the points), expressed about the grid's centre
    centre = grid_centre(spec)
    dx, dy, dyaw = correction_about(np.linalg.inv(correction_matrix(p[0], p[1], p[2], ctr)),
                                    centre)
    moves = poses - poses0
    diag = {'points': int(n_all), 'points_used': int(len(pts)), 'scans': int(len(poses0)),
            'starts': len(starts), 'start': [float(v) for v in starts[k_best]],
            'iterations': int(it_best), 'iterations_all_starts': int(iterations),
            'iterations_joint': int(it_joint), 'cost': cost,
            'inlier_distance': cfg.inlier_distance,
            'inlier_fraction_before': frac0, 'inlier_fraction_rigid': frac_r,
            'inlier_fraction_after': frac1, 'near_fraction_before': near0,
            'near_fraction_after': near1,
            'rms_before': rms0, 'rms_rigid': rms_r, 'rms_after': rms1, 'constraint': constraint,
            'sd_shift': sd_shift, 'sd_yaw_deg': sd_yaw, 'sd_walls': sd_walls,
            'pose_refinement_max_m': float(np.max(np.hypot(moves[:, 0], moves[:, 1]))),
            'pose_refinement_max_deg': float(np.degrees(np.max(np.abs(moves[:, 2]))))}
    reg = Registration(dx, dy, dyaw, centre, diag)
    if frac1 < cfg.min_inlier_fraction:
        shown = math.floor(frac1 * 1000) / 1000     # never rounded up to the bound
        msg = (f'registration not trustworthy: inlier fraction {shown:.3f} after registration '
               f'is below min_inlier_fraction {cfg.min_inlier_fraction} (end points within '
               f'{cfg.inlier_distance} m of a prior wall)')
        raise RegistrationError(msg)
    if near1 < near0 - cfg.max_near_loss and frac1 <= frac0:
        # the fit's optimum is not where the end points lie near walls, and it does not put
        # more of them on faces turned to their sensors either: the walls are not drawn where
        # the scans see them (a map's traces around the surfaces), and moving the drawing
        # there would make it fit worse (a drawing placed a little off can lose a few "near"
        # points to a correct fit, while its faces fit better: that one is kept)
        msg = (f'registration refused: the correction it found leaves fewer end points near '
               f'a wall ({near1:.0%} within {cfg.inlier_distance} m) than the drawing as '
               f'placed ({near0:.0%}); if the drawing fits as placed, use it as it is')
        raise RegistrationError(msg)
    if constraint < cfg.min_constraint:
        msg = (f'registration not trustworthy: constraint {constraint:.3f} is below '
               f'min_constraint {cfg.min_constraint} (the walls seen do not fix the position '
               f'in every direction; use more scans)')
        raise RegistrationError(msg)
    if not (sd_shift <= cfg.max_sd_shift and sd_yaw <= cfg.max_sd_yaw):
        msg = (f'registration not trustworthy: its standard deviation {sd_shift:.3f} m, '
               f'{sd_yaw:.2f} deg exceeds max_sd_shift {cfg.max_sd_shift} m or max_sd_yaw '
               f'{cfg.max_sd_yaw} deg (too little of the prior seen, or seen only far from '
               f'the start through drifting odometry)')
        raise RegistrationError(msg)
    if not sd_walls <= cfg.max_sd_walls:
        msg = (f'registration not trustworthy: it leaves the farthest walls of the prior '
               f'uncertain by {sd_walls:.3f} m (standard deviation; max_sd_walls '
               f'{cfg.max_sd_walls} m): the walls seen fix the rotation too loosely for a '
               f'building this large (use more scans, spread over more of it)')
        raise RegistrationError(msg)
    # the largest displacement of a point the scans saw
    moved = float(np.linalg.norm(reg.transform(pts) - pts, axis=1).max())
    if moved > cfg.max_shift or abs(math.degrees(dyaw)) > cfg.max_yaw:
        msg = (f'registration not trustworthy: the correction moves the walls seen by '
               f'{moved:.2f} m and {math.degrees(dyaw):.1f} deg (max_shift {cfg.max_shift} m, '
               f'max_yaw {cfg.max_yaw} deg)')
        raise RegistrationError(msg)
    return reg


def _alternatives() -> list[tuple[str, np.ndarray, str]]:
    """(description, linear map applied to the scan points about their centroid, advice)
    for each reading of the drawing in ALTERNATIVE_SCALES, mirrored and turned."""
    out = []
    for f in ALTERNATIVE_SCALES:
        # the drawing at f times its scale is the points at 1/f times theirs
        out.append((f'at {f:g} times its scale', np.eye(2) / f,
                    f'check the plan\'s resolution or scale bar (it looks {f:g} times the '
                    f'one given)'))
    for k in range(4):
        c, s = round(math.cos(k * math.pi / 2)), round(math.sin(k * math.pi / 2))
        turn = np.array([[c, -s], [s, c]], dtype=np.float64)
        if k:
            out.append((f'turned by {90 * k} deg', turn,
                        'check the yaw of the plan\'s origin'))
        out.append(('mirrored' + (f' and turned by {90 * k} deg' if k else ''),
                    turn @ np.diag([-1.0, 1.0]),
                    'the drawing looks flipped: mirror the image'))
    return out


def _best_alternative(fine: np.ndarray, levels: list[np.ndarray], scales: list[float],
                      spec: GridSpec, pts: np.ndarray, ctr: np.ndarray,
                      starts: list[np.ndarray], cfg: RegistrationConfig,
                      rays: np.ndarray | None) -> tuple[str, float, str, float] | None:
    """The alternative reading of the drawing (``_alternatives``) whose rigid fit puts most
    end points within ``inlier_distance`` of a wall face: (description, that fraction,
    advice, the fraction within that distance of a wall whichever face), or None when there
    are no points."""
    if not len(pts):
        return None
    best: tuple[str, float, str, float] | None = None
    for what, lin, advice in _alternatives():
        q = (pts - ctr) @ lin.T + ctr
        r = None
        if rays is not None:
            r = rays @ lin.T
            r /= np.maximum(np.hypot(r[:, 0], r[:, 1]), 1e-12)[:, None]
        p, _it, _tot, _k = _fit(levels, scales, spec, q, ctr, starts, cfg.max_iterations,
                                cfg.coarse_points, r)
        moved, _dq = _moved(q, ctr, p)
        val, gx, gy, inside = sample(fine, spec, moved[:, 0], moved[:, 1])
        near = float(np.count_nonzero(inside & (np.abs(val) <= cfg.inlier_distance))) / len(q)
        if r is not None:
            inside = inside & facing(gx, gy, r, float(p[2]))
        frac = float(np.count_nonzero(inside & (np.abs(val) <= cfg.inlier_distance))) / len(q)
        if best is None or frac > best[1]:
            best = (what, frac, advice, near)
    return best


def placed_fit(prior: PriorGrid, scans: Sequence[Scan], sensor_poses: Sequence[Sequence[float]],
               config: RegistrationConfig | None = None) -> tuple[float, int]:
    """(share of the hit end points of the first ``config.scans`` scans that lie within
    ``inlier_distance`` of a prior wall face turned towards their sensor, the number of end
    points) with the prior where it is placed: how well the drawing fits, uncorrected."""
    cfg = config or RegistrationConfig()
    cfg.validate()
    loc, ix, poses = _first_end_points(scans, sensor_poses, cfg)
    if not len(loc) or not wall_mask(prior).any():
        return float('nan'), 0
    pts = _pose_points(poses, loc, ix)
    fld = signed_field(wall_mask(prior), prior.spec.resolution)
    val, gx, gy, inside = sample(fld, prior.spec, pts[:, 0], pts[:, 1])
    if cfg.facing_faces:
        inside = inside & facing(gx, gy, _rays(pts, poses, ix), 0.0)
    inl = inside & (np.abs(val) <= cfg.inlier_distance)
    return float(np.count_nonzero(inl)) / len(pts), len(pts)


# A prior on whose walls fewer of the first scans' end points lie than this, where the drawing
# is placed, is reported: a drawing that far off (misplaced, at the wrong scale, mirrored, of
# another floor) pulls the filter to where its walls are and can map worse than no prior.
# The first few scans only, before odometry drifts, and a generous distance: this is a check
# for drawings far off (a metre, several degrees, a scale some per cent wrong), not a fit.
PRIOR_FIT_WARNING = 0.5
PRIOR_FIT_SCANS = 5
PRIOR_FIT_DISTANCE = 0.2


def prior_fit_warning(prior: PriorGrid, scans: Sequence[Scan],
                      sensor_poses: Sequence[Sequence[float]]) -> str | None:
    """A warning when the prior's walls, as placed, miss most end points of the first scans
    (core.registration.placed_fit); None when they fit or there is nothing to judge."""
    share, n = placed_fit(prior, scans, sensor_poses,
                          RegistrationConfig(scans=PRIOR_FIT_SCANS,
                                             inlier_distance=PRIOR_FIT_DISTANCE))
    if n < 100 or not share < PRIOR_FIT_WARNING:
        return None
    k = min(len(scans), PRIOR_FIT_SCANS)
    return (f'only {share:.0%} of the {n} end points of the first {k} scans lie within '
            f'{PRIOR_FIT_DISTANCE} m of the prior\'s walls where its drawing is placed '
            f'(furniture the drawing lacks explains some): a drawing misplaced, at the wrong '
            f'scale, mirrored or of another floor can map worse than no prior; `prior-slam '
            f'register PRIOR BAG` checks and corrects the placement')


def register_points(prior: PriorGrid, points: np.ndarray,
                    config: RegistrationConfig | None = None) -> Registration:
    """The rigid correction that brings the prior's walls onto map-frame ``points`` (N, 2)."""
    cfg = config or RegistrationConfig()
    cfg.validate()
    pts = np.asarray(points, dtype=np.float64).reshape(-1, 2)
    pts = pts[np.isfinite(pts).all(axis=1)]
    return _register(prior, pts, np.zeros(len(pts), np.int64), np.zeros((1, 3)), cfg,
                     refine=False, beams=False)


def register_prior(prior: PriorGrid, scans: Sequence[Scan],
                   sensor_poses: Sequence[Sequence[float]],
                   config: RegistrationConfig | None = None) -> Registration:
    """Register ``prior`` to the first ``config.scans`` of ``scans`` that hold a hit, taken at
    ``sensor_poses`` (the sensor's pose in the map frame the prior's placement defines:
    odometry from the start pose). Scans that see nothing (a depth camera facing open space
    beyond its range) are passed over, so a robot that starts in a hall still registers on
    the walls it meets first. With ``refine_poses`` the used scans' poses are refined too,
    within the odometry's uncertainty from the first of them, which anchors the correction."""
    cfg = config or RegistrationConfig()
    cfg.validate()
    if len(scans) != len(sensor_poses):
        msg = (f'registration needs one sensor pose per scan, got {len(sensor_poses)} for '
               f'{len(scans)} scans')
        raise ConfigError(msg)
    loc, ix, poses = _first_end_points(scans, sensor_poses, cfg)
    if not np.isfinite(poses).all():
        raise ConfigError('registration sensor poses must be finite')
    return _register(prior, loc, ix, poses, cfg, refine=cfg.refine_poses)


def _first_end_points(scans: Sequence[Scan], sensor_poses: Sequence[Sequence[float]],
                      cfg: RegistrationConfig) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(sensor-frame hit end points (N, 2), the index of each one's scan, those scans' sensor
    poses (K, 3)) of the first ``cfg.scans`` scans that hold a hit."""
    local, idx, used = [], [], []
    for scan, pose in zip(scans, sensor_poses, strict=True):
        if len(used) == cfg.scans:
            break
        rmax = scan.range_max if cfg.max_range is None else min(cfg.max_range, scan.range_max)
        a, ln, hit = usable_beams(scan, rmax)
        a, ln = a[hit], ln[hit]
        if a.size == 0:
            continue
        local.append(np.column_stack([ln * np.cos(a), ln * np.sin(a)]))
        idx.append(np.full(len(a), len(used), np.int64))
        used.append([float(v) for v in pose])
    poses = np.asarray(used, dtype=np.float64).reshape(-1, 3)
    loc = np.concatenate(local) if local else np.zeros((0, 2))
    ix = np.concatenate(idx) if idx else np.zeros(0, np.int64)
    return loc, ix, poses


# ------------------------------------------------------------------------------ applying it

def apply_correction(prior: PriorGrid, reg: Registration | Sequence[float]) -> PriorGrid:
    """The prior moved by a correction, on the same cells (nearest-cell resampling: the values
    stay the prior's categories); cells that come from outside the grid are unknown (0.5).

    ``reg`` is a Registration or (dx, dy, dyaw) about the grid's centre.
    """
    spec = prior.spec
    if isinstance(reg, Registration):
        m = reg.matrix()
    else:
        dx, dy, dyaw = (float(v) for v in reg)
        m = correction_matrix(dx, dy, dyaw, grid_centre(spec))
    res = spec.resolution
    # map point of cell index (col, row) is origin + (index + 0.5) res; in index space the
    # same rotation, and the translation of the cell-centre origin
    to_map = np.array([[res, 0.0, spec.origin_x + 0.5 * res],
                       [0.0, res, spec.origin_y + 0.5 * res], [0.0, 0.0, 1.0]])
    cells = np.linalg.inv(to_map) @ m @ to_map
    h, w = spec.shape

    def warp(a: np.ndarray, border: float) -> np.ndarray:
        return cv2.warpAffine(np.asarray(a, dtype=np.float64), cells[:2], (w, h),
                              flags=cv2.INTER_NEAREST, borderMode=cv2.BORDER_CONSTANT,
                              borderValue=border)

    return PriorGrid(p_occ=warp(prior.p_occ, 0.5), spec=spec,
                     walls=warp(prior.walls, 0.0) > 0.5, inside=warp(prior.inside, 0.0) > 0.5,
                     unknown=warp(prior.unknown, 1.0) > 0.5)
