"""Where the building differs from its drawing: the prior-versus-posterior discrepancy map.

Input: the prior log-odds ``l0`` (logit of the floor-plan prior, 0 where the plan says
nothing), the posterior log-odds ``logodds`` of the SLAM map and ``counts``, how many scans
observed each cell (``OccupancyGridMap.l0 / .logodds / .counts``, all on one grid).

The EVIDENCE of a cell is what the observations added to the prior, ``e = logodds - l0``; with
the Bayes update rule it is the sum of the inverse sensor model's log-odds over every reading of
the cell (METHOD section 3), so thresholds on it count agreeing readings, not single ones:

  class        rule                                                              grid value
  unobserved   fewer than ``min_observations`` readings                          -1
  no_prior     observed, the plan makes no claim (``|l0| <= prior_margin``)      1
  agrees       observed, and neither of the two below                            0
  missing      drawn as wall (l0 > margin), posterior free (l < 0),              50
               evidence e <= -evidence_threshold
  obstruction  drawn as free (l0 < -margin), posterior occupied (l > 0),         100
               evidence e >= evidence_threshold

``grid value`` is the nav_msgs/OccupancyGrid coding of the ``prior_discrepancy`` topic (RViz's
"costmap" colour scheme draws 100 magenta, 50 mid-spectrum, 0 and -1 transparent or grey).

A drawn wall that is really there a little off its drawn place (a drawing inaccuracy, or the
sub-cell pose noise of the map) is not a change: a ``missing`` cell with an observed-occupied
cell, or a drawn-wall cell not observed enough to judge, within ``tolerance`` metres is demoted
to ``agrees`` (the second case is a wall face seen only along its length: the drawn wall covers
a sliver of the cell the beams cross free, the wall behind is never seen), and so is an
``obstruction`` cell within ``tolerance`` of a drawn wall. A ``missing`` cell also needs the
whole CROSS-SECTION of its drawn wall seen free: along the wall's normal, through the drawn
wall to both faces and ``tolerance`` beyond them, every cell observed and none occupied. So a
thick drawn wall the map shows thinner, or displaced within its drawn thickness (a SLAM map's
small registration error against the drawing), is the same wall, while a wall the beams
crossed and went on beyond is missing. Cells of one kind are grouped into regions (connected
components, 8-neighbour, bridging gaps up to ``merge_distance``); regions smaller than
``min_region_area`` square metres are dropped and their cells demoted to ``agrees``. With
``tolerance`` 0 every cell is judged on its own (none of these demotions).
"""
from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field, replace
from collections.abc import Iterable
from typing import Any

import cv2
import numpy as np

from prior_slam.core.grid import GridSpec, expit
from prior_slam.core.ism import OccupancyGridMap
from prior_slam.core.scan import Scan
from prior_slam.errors import ConfigError

UNOBSERVED = 0
AGREES = 1
MISSING = 2
OBSTRUCTION = 3
NO_PRIOR = 4

CLASS_NAMES = {UNOBSERVED: 'unobserved', AGREES: 'agrees', MISSING: 'missing',
               OBSTRUCTION: 'obstruction', NO_PRIOR: 'no_prior'}
KINDS = ('missing', 'obstruction')
# Colours (RGB in [0, 1]) of the kinds in pictures and RViz markers: Okabe-Ito orange and
# blue, which colour-blind readers tell apart.
KIND_COLOURS = {'missing': (0.90, 0.62, 0.0), 'obstruction': (0.0, 0.45, 0.70)}

# OccupancyGrid coding of the published discrepancy grid (documented in the module docstring).
GRID_VALUES = {UNOBSERVED: -1, AGREES: 0, MISSING: 50, OBSTRUCTION: 100, NO_PRIOR: 1}


@dataclass(frozen=True)
class DiscrepancyConfig:
    """Thresholds of the discrepancy analysis (log-odds units unless stated)."""

    min_observations: int = 3        # readings a cell needs before it is judged at all
    evidence_threshold: float = 3.0  # |logodds - l0| a change needs (about 1.4 accurate
    #                                  readings' worth beyond the prior, 2.2 weak ones)
    prior_margin: float = 0.1        # |l0| at or below this: the plan makes no claim
    tolerance: float = 0.1           # m: a wall within this of its drawn place is not a change
    merge_distance: float = 0.1      # m: cells of one kind this close form one region
    min_region_area: float = 0.01    # m^2: smaller regions are dropped (4 cells at 5 cm)

    def __post_init__(self) -> None:
        checks = (('min_observations', self.min_observations >= 1, 'an integer >= 1'),
                  ('evidence_threshold', self.evidence_threshold > 0, 'a number > 0'),
                  ('prior_margin', self.prior_margin >= 0, 'a number >= 0'),
                  ('tolerance', self.tolerance >= 0, 'a number >= 0'),
                  ('merge_distance', self.merge_distance >= 0, 'a number >= 0'),
                  ('min_region_area', self.min_region_area >= 0, 'a number >= 0'))
        for name, ok, valid in checks:
            value = getattr(self, name)
            if not ok or not math.isfinite(float(value)):
                msg = (f'discrepancy parameter {name!r} out of range, got {value!r} '
                       f'(valid: {valid}, finite)')
                raise ConfigError(msg)

    @classmethod
    def from_mapping(cls, values: dict[str, Any]) -> DiscrepancyConfig:
        known = set(cls.__dataclass_fields__)
        unknown = sorted(set(values) - known)
        if unknown:
            msg = f'unknown discrepancy parameter {unknown[0]!r} (known: {sorted(known)})'
            raise ConfigError(msg)
        out: dict[str, Any] = {}
        for name, value in values.items():
            kind = int if name == 'min_observations' else float
            try:
                out[name] = kind(value)
            except (TypeError, ValueError) as err:
                msg = f'discrepancy parameter {name!r} must be a number, got {value!r}'
                raise ConfigError(msg) from err
        return cls(**out)


@dataclass
class Region:
    """A connected group of changed cells."""

    id: int                                # 1-based, largest first (RegionIds: stable)
    kind: str                              # 'missing' | 'obstruction'
    cells: int
    area: float                            # m^2
    centroid: tuple[float, float]          # m, map frame
    bbox: tuple[float, float, float, float]  # x_min, y_min, x_max, y_max (cell edges), m
    evidence: float                        # mean |logodds - l0| over the cells (log-odds)
    observations: float                    # mean readings per cell
    confidence: float                      # mean posterior probability of the observed state

    def to_dict(self) -> dict[str, Any]:
        d = asdict(self)
        d['centroid'] = list(self.centroid)
        d['bbox'] = list(self.bbox)
        return d


@dataclass
class Discrepancy:
    """Per-cell classes (the constants above), the evidence and the regions."""

    spec: GridSpec
    classes: np.ndarray            # uint8 (H, W)
    evidence: np.ndarray           # float (H, W): logodds - l0
    labels: np.ndarray             # int32 (H, W): region id, 0 = none
    regions: list[Region] = field(default_factory=list)
    config: DiscrepancyConfig = field(default_factory=DiscrepancyConfig)
    # Share of the cells the drawing makes a claim about that were observed at least
    # min_observations times: 'walls' (drawn wall) and 'building' (drawn wall or free).
    observed: dict[str, float] = field(default_factory=dict)

    def coverage_warning(self) -> str | None:
        """A warning when less than ``LOW_COVERAGE`` of the drawn building was observed: few
        regions then say little about whether the building matches its drawing."""
        share = self.observed.get('building')
        if share is None or share >= LOW_COVERAGE:
            return None
        return (f'only {share:.0%} of the building the drawing covers was observed '
                f'({self.observed.get("walls", 0.0):.0%} of its walls): the rest is not '
                f'judged, so few or no regions do not mean it matches the drawing '
                f'(unobserved cells are grey in discrepancy.png)')

    def grid_values(self) -> np.ndarray:
        """int8 OccupancyGrid data of the classes (coding in the module docstring)."""
        lut = np.zeros(max(GRID_VALUES) + 1, dtype=np.int8)
        for cls, value in GRID_VALUES.items():
            lut[cls] = value
        return lut[self.classes]

    def summary(self) -> dict[str, int]:
        out = {name: int((self.classes == cls).sum()) for cls, name in CLASS_NAMES.items()}
        for kind in KINDS:
            out[f'{kind}_regions'] = sum(1 for r in self.regions if r.kind == kind)
        return out

    def to_dict(self) -> dict[str, Any]:
        s = self.spec
        return {'resolution': s.resolution, 'width': s.width, 'height': s.height,
                'origin': [s.origin_x, s.origin_y, 0.0], 'config': asdict(self.config),
                'cells': self.summary(), 'observed': dict(self.observed),
                'regions': [r.to_dict() for r in self.regions]}


# Below this share of the drawn building observed, the analysis warns that it judged little
# (a full tour of a building observes 75-95 % of it; most of the walls' far faces are hidden).
LOW_COVERAGE = 0.5

# Cells: the largest averaging window (Gaussian sigma) of the wall-normal estimate.
_NORMAL_WINDOW_MAX = 4.0


def _disk(radius_cells: int) -> np.ndarray:
    size = 2 * radius_cells + 1
    return cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (size, size))


def _near(mask: np.ndarray, radius_cells: int) -> np.ndarray:
    """Cells within ``radius_cells`` of a True cell of ``mask`` (the mask itself included)."""
    if radius_cells <= 0 or not mask.any():
        return mask.copy()
    return cv2.dilate(mask.astype(np.uint8), _disk(radius_cells)).astype(bool)


def _cells(metres: float, resolution: float) -> int:
    return int(math.floor(metres / resolution + 1e-9))


def wall_normals(drawn_wall: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Unit normal (x = column, y = row components) of the drawn walls at every cell.

    The dominant gradient orientation of the wall mask (the structure tensor, averaged over
    a window of about the walls' half thickness), so a cell in the middle of a thick wall
    gets the normal of its two faces. The sign is arbitrary (the cross-section goes both
    ways). The window is sized by the thickest 5 % of wall cells and capped at
    ``_NORMAL_WINDOW_MAX`` cells, so one large solid block in a drawing does not blur the
    normals of every wall near a junction.
    """
    mask = drawn_wall.astype(np.float32)
    inside = cv2.distanceTransform(drawn_wall.astype(np.uint8), cv2.DIST_L2, 5)
    half = float(np.percentile(inside[drawn_wall], 95)) if drawn_wall.any() else 0.0
    smooth = cv2.GaussianBlur(mask, (0, 0), 1.0)
    gx = cv2.Sobel(smooth, cv2.CV_32F, 1, 0, ksize=3)
    gy = cv2.Sobel(smooth, cv2.CV_32F, 0, 1, ksize=3)
    sigma = min(max(1.0, half), _NORMAL_WINDOW_MAX)
    jxx = cv2.GaussianBlur(gx * gx, (0, 0), sigma)
    jxy = cv2.GaussianBlur(gx * gy, (0, 0), sigma)
    jyy = cv2.GaussianBlur(gy * gy, (0, 0), sigma)
    theta = 0.5 * np.arctan2(2.0 * jxy, jxx - jyy)
    return np.cos(theta), np.sin(theta)


def wall_seen_across(drawn_wall: np.ndarray, seen_occupied: np.ndarray, observed: np.ndarray,
                     cells: np.ndarray, tol_cells: float) -> np.ndarray:
    """Which of ``cells`` (drawn-wall cells) have their wall seen, or not judged, across it.

    From each cell the cross-section runs along the wall's normal both ways, through the
    drawn wall to its faces and ``tol_cells`` beyond them. True where a cell of it is
    observed occupied, or is not observed enough to judge (the wall may stand there); False
    where the whole cross-section was seen free, i.e. where beams crossed the drawn wall and
    went on beyond the tolerance: the wall is not there.
    """
    out = np.zeros(drawn_wall.shape, dtype=bool)
    rows, cols = np.nonzero(cells)
    if rows.size == 0:
        return out
    h, w = drawn_wall.shape
    nx, ny = wall_normals(drawn_wall)
    nx, ny = nx[rows, cols], ny[rows, cols]
    inside = cv2.distanceTransform(drawn_wall.astype(np.uint8), cv2.DIST_L2, 5)
    step = 0.5
    reach = 2.0 * float(inside.max()) + tol_cells + 1.0
    s = np.arange(0.0, reach + step, step)
    blocked = np.zeros(rows.size, dtype=bool)
    for sign in (1.0, -1.0):
        rr = np.rint(rows[:, None] + sign * s[None, :] * ny[:, None]).astype(np.int64)
        cc = np.rint(cols[:, None] + sign * s[None, :] * nx[:, None]).astype(np.int64)
        valid = (rr >= 0) & (rr < h) & (cc >= 0) & (cc < w)
        rr, cc = np.clip(rr, 0, h - 1), np.clip(cc, 0, w - 1)
        in_wall = drawn_wall[rr, cc] & valid
        left = np.logical_or.accumulate(~in_wall, axis=1)
        # Distance walked since the cross-section left the drawn wall (the face is half a
        # step before the first sample outside it).
        first_out = np.where(left.any(axis=1), left.argmax(axis=1), s.size)
        s_face = np.where(first_out < s.size, s[np.minimum(first_out, s.size - 1)] - step / 2,
                          np.inf)
        band = ~left | (s[None, :] - s_face[:, None] <= tol_cells)
        bad = (seen_occupied[rr, cc] | ~observed[rr, cc] | ~valid) & band
        blocked |= bad.any(axis=1)
    out[rows[blocked], cols[blocked]] = True
    return out


def classify(l0: np.ndarray, logodds: np.ndarray, counts: np.ndarray,
             config: DiscrepancyConfig | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Per-cell classes (before tolerance and region filtering) and the evidence."""
    cfg = config or DiscrepancyConfig()
    l0 = np.asarray(l0, dtype=np.float64)
    post = np.asarray(logodds, dtype=np.float64)
    counts = np.asarray(counts)
    if not (l0.shape == post.shape == counts.shape) or l0.ndim != 2:
        msg = (f'prior, posterior and counts must be 2-D grids of one shape, got {l0.shape}, '
               f'{post.shape}, {counts.shape}')
        raise ConfigError(msg)
    for name, arr in (('prior log-odds', l0), ('posterior log-odds', post)):
        if not np.isfinite(arr).all():
            msg = f'{name} hold {int((~np.isfinite(arr)).sum())} non-finite cells'
            raise ConfigError(msg)
    evidence = post - l0
    observed = counts >= cfg.min_observations
    drawn_wall = l0 > cfg.prior_margin
    drawn_free = l0 < -cfg.prior_margin
    classes = np.full(l0.shape, UNOBSERVED, dtype=np.uint8)
    classes[observed] = AGREES
    classes[observed & ~drawn_wall & ~drawn_free] = NO_PRIOR
    classes[observed & drawn_wall & (post < 0) & (evidence <= -cfg.evidence_threshold)] = MISSING
    classes[observed & drawn_free & (post > 0)
            & (evidence >= cfg.evidence_threshold)] = OBSTRUCTION
    return classes, evidence


def analyse(l0: np.ndarray, logodds: np.ndarray, counts: np.ndarray, spec: GridSpec,
            config: DiscrepancyConfig | None = None) -> Discrepancy:
    """Classify every cell, group the changes into regions and drop the small ones."""
    cfg = config or DiscrepancyConfig()
    if tuple(np.shape(l0)) != spec.shape:
        msg = f'prior grid shape {np.shape(l0)} does not match grid spec {spec.shape}'
        raise ConfigError(msg)
    classes, evidence = classify(l0, logodds, counts, cfg)
    post = np.asarray(logodds, dtype=np.float64)
    counts = np.asarray(counts)
    res = spec.resolution
    tol = _cells(cfg.tolerance, res)
    observed = counts >= cfg.min_observations
    seen_occupied = observed & (post > 0)
    drawn_wall = np.asarray(l0) > cfg.prior_margin
    # A drawn wall observed slightly off its drawn place is the same wall, not a change.
    missing = classes == MISSING
    obstruction = classes == OBSTRUCTION
    if tol > 0:
        # The wall may stand right behind a drawn-wall cell seen free: observed occupied, or
        # drawn there and never observed enough to say otherwise (a wall face seen only along
        # its length, where the drawing's wall covers a sliver of the cell seen free).
        unjudged_wall = drawn_wall & ~observed
        missing &= ~_near(seen_occupied | unjudged_wall, tol)
        # ... or anywhere across the drawn wall's thickness and the tolerance band beyond its
        # faces: a thick drawn wall the map shows thinner or displaced within its drawn body
        # is the same wall. Missing needs that whole cross-section observed and none of it
        # occupied.
        missing &= ~wall_seen_across(drawn_wall, seen_occupied, observed, missing, tol)
        obstruction &= ~_near(drawn_wall, tol)
    classes[(classes == MISSING) & ~missing] = AGREES
    classes[(classes == OBSTRUCTION) & ~obstruction] = AGREES

    labels = np.zeros(spec.shape, dtype=np.int32)
    regions: list[Region] = []
    cell_area = res * res
    merge = _cells(cfg.merge_distance, res)
    found: list[tuple[str, np.ndarray]] = []
    for kind, mask in (('missing', missing), ('obstruction', obstruction)):
        if not mask.any():
            continue
        # Label the mask dilated by the merge radius, then keep the labels on the mask's cells,
        # so cells of one change split by a gap of noise stay one region.
        grown = _near(mask, merge // 2 + merge % 2) if merge > 0 else mask
        n, lab = cv2.connectedComponents(grown.astype(np.uint8), connectivity=8)
        lab = np.where(mask, lab, 0)
        for k in range(1, n):
            cells = lab == k
            if cells.any():
                found.append((kind, cells))
    found.sort(key=lambda item: -int(item[1].sum()))
    for kind, cells in found:
        n_cells = int(cells.sum())
        area = n_cells * cell_area
        if area < cfg.min_region_area:
            classes[cells] = AGREES
            continue
        rows, cols = np.nonzero(cells)
        xs, ys = spec.cell_to_world(rows, cols)
        p_occ = expit(post[cells])
        p_state = (1.0 - p_occ) if kind == 'missing' else p_occ
        region = Region(
            id=len(regions) + 1, kind=kind, cells=n_cells, area=float(area),
            centroid=(float(xs.mean()), float(ys.mean())),
            bbox=(float(spec.origin_x + cols.min() * res), float(spec.origin_y + rows.min() * res),
                  float(spec.origin_x + (cols.max() + 1) * res),
                  float(spec.origin_y + (rows.max() + 1) * res)),
            evidence=float(np.abs(evidence[cells]).mean()),
            observations=float(counts[cells].mean()),
            confidence=float(np.mean(p_state)))
        labels[cells] = region.id
        regions.append(region)
    drawn = drawn_wall | (np.asarray(l0) < -cfg.prior_margin)
    shares = {'walls': float(observed[drawn_wall].mean()) if drawn_wall.any() else 0.0,
              'building': float(observed[drawn].mean()) if drawn.any() else 0.0}
    return Discrepancy(spec=spec, classes=classes, evidence=evidence, labels=labels,
                       regions=regions, config=cfg, observed=shares)


class RegionIds:
    """Region ids that stay with their place over a run of analyses (a live map's updates).

    :func:`analyse` numbers the regions of one map largest first, so a new or grown region
    renumbers the others. :meth:`assign` gives each region of a new analysis the id of the
    region of the same kind it overlaps most (bounding boxes grown by ``margin`` metres,
    nearest centroid on a tie) among every region seen so far, each id to one region only;
    the others get ids never used before. An id that was given once is never given to a region
    somewhere else, and a region that vanishes for a while gets its id back if it returns.
    """

    def __init__(self, margin: float = 0.1) -> None:
        self.margin = float(margin)
        self.known: dict[int, Region] = {}     # id -> the region's latest extent
        self.next_id = 1

    def _score(self, new: Region, old: Region) -> tuple[float, float] | None:
        m = self.margin
        ax0, ay0, ax1, ay1 = new.bbox
        bx0, by0, bx1, by1 = old.bbox
        w = min(ax1, bx1 + m) - max(ax0, bx0 - m)
        h = min(ay1, by1 + m) - max(ay0, by0 - m)
        if new.kind != old.kind or w <= 0 or h <= 0:
            return None
        dist = math.hypot(new.centroid[0] - old.centroid[0], new.centroid[1] - old.centroid[1])
        return w * h, -dist

    def assign(self, disc: Discrepancy) -> Discrepancy:
        """``disc`` with its regions' ids (and ``labels``) made stable; the regions keep
        their order (largest first)."""
        pairs = []
        for i, r in enumerate(disc.regions):
            for rid, old in self.known.items():
                score = self._score(r, old)
                if score is not None:
                    pairs.append((score, i, rid))
        pairs.sort(key=lambda p: p[0], reverse=True)
        ids: dict[int, int] = {}
        taken: set[int] = set()
        for _score, i, rid in pairs:
            if i not in ids and rid not in taken:
                ids[i] = rid
                taken.add(rid)
        for i in range(len(disc.regions)):
            if i not in ids:
                ids[i] = self.next_id
                self.next_id += 1
        lut = np.zeros(max((r.id for r in disc.regions), default=0) + 1, dtype=np.int32)
        regions = []
        for i, r in enumerate(disc.regions):
            lut[r.id] = ids[i]
            regions.append(replace(r, id=ids[i]))
            self.known[ids[i]] = regions[-1]
        return replace(disc, regions=regions, labels=lut[disc.labels])


def prior_logodds(p_occ: np.ndarray) -> np.ndarray:
    """l0 of a prior's P(occupied), as the FastSLAM core makes it: 0 where the plan says 0.5."""
    p = np.clip(np.asarray(p_occ, dtype=np.float64), 1e-4, 1.0 - 1e-4)
    if not np.isfinite(p).all():
        raise ConfigError('prior p_occ holds non-finite values')
    l0 = np.log(p / (1.0 - p))
    l0[np.abs(p - 0.5) < 1e-9] = 0.0
    return l0


def known_pose_map(prior_p_occ: np.ndarray, spec: GridSpec, scans: Iterable[Scan],
                   sensor_poses: Iterable[tuple[float, float, float]],
                   sensor_model: str = 'accurate', max_range: float = 0.0) -> OccupancyGridMap:
    """Map ``scans`` at known map-frame sensor poses onto the prior (METHOD sections 3 and 4).

    This is the discrepancy step without localisation: with poses from an external reference
    (a simulator's ground truth, motion capture, a localiser one trusts) every difference left
    is the building's, not the filter's. Scans of unequal number and poses raise ConfigError.
    """
    grid = OccupancyGridMap(spec, prior_logodds(prior_p_occ), sensor_model=sensor_model,
                            max_range=max_range)
    scans, poses = list(scans), list(sensor_poses)
    if len(scans) != len(poses):
        msg = f'known-pose mapping needs one pose per scan, got {len(scans)} scans and ' \
              f'{len(poses)} poses'
        raise ConfigError(msg)
    for scan, pose in zip(scans, poses):
        grid.integrate(scan, pose)
    return grid


def analyse_map(grid_map: Any, config: DiscrepancyConfig | None = None) -> Discrepancy:
    """:func:`analyse` of an ``OccupancyGridMap`` (``l0``, ``logodds``, ``counts``, ``spec``)."""
    return analyse(grid_map.l0, grid_map.logodds, grid_map.counts, grid_map.spec, config)
