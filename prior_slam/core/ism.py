"""The inverse sensor model (METHOD section 4) and the log-odds map with a prior (section 3).

Each beam is sampled every half cell from the sensor to its end point. Samples before the
measured range are *free*; the cell holding the end point is *hit* (as many samples as a cell
holds, so a lone end cell is all hit). Per cell and scan:

    p_empty = p_hit + (p_free - p_hit) * n_free / (n_free + n_hit)

(thesis Eq. 5.6, P(empty) convention), converted to P(occupied) = 1 - p_empty and to log-odds.
A +inf reading, or one beyond the usable range, marks free space up to that range and no hit;
NaN, -inf, negative and below-range_min readings mark nothing. Cells no beam reaches are not
touched. ``thesis_exact`` (0.9/0.1) and ``thesis_exact_weak`` (0.8/0.2) also mark the samples
BEYOND the end point (up to the usable range) as hit, as the literal thesis text does. For
``accurate`` and ``weak``, a free sample within HIT_BAND_CELLS before its hit does not lower a
cell the prior calls a wall (a departure from section 4; see HIT_BAND_CELLS).

Update rules (section 3): ``bayes`` l_k = l_k-1 + logit(ISM) for observed cells, with
l_0 = logit(prior); ``literal`` l_k = logit(ISM) + l_k-1 - l_0 (thesis Eq. 4.11 as printed).
"""
from __future__ import annotations

import math

import cv2
import numpy as np

from prior_slam.core.grid import LOG_ODDS_CLAMP, GridSpec, expit
from prior_slam.core.scan import Scan
from prior_slam.errors import ConfigError, ScanError

# sensor model -> (p_free, p_hit) in the thesis's P(empty) convention
SENSOR_MODELS: dict[str, tuple[float, float]] = {
    'accurate': (0.9, 0.1), 'weak': (0.8, 0.2), 'thesis_exact': (0.9, 0.1),
    'thesis_exact_weak': (0.8, 0.2)}
# the models that also mark the samples beyond the end point as hit (the literal thesis text)
BEYOND_MODELS = ('thesis_exact', 'thesis_exact_weak')
UPDATE_RULES = ('bayes', 'literal')
SAMPLES_PER_CELL = 2
HIT_MARGIN_CELLS = 0.0   # free samples this many cells before a hit are left unobserved
# A free sample within HIT_BAND_CELLS cells before its beam's hit does not lower a cell the
# prior calls a wall (l0 > 0); every other cell is cleared as METHOD section 4 says. This is a
# departure from section 4 ("free (before z)") for the 'accurate' and 'weak' models only (the
# literal thesis models keep the text). The hit just behind such a sample is the evidence that
# the wall is there, a few cm off: the likelihood field pulls end points towards occupied cell
# centres, so the pose estimate sits a few cm inside the walls it sees, and without this the
# beams would clear the prior wall's face cells just before their end points (one free reading,
# logit 0.9 = 2.2, outweighs a prior wall, logit 0.8 = 1.39). That feeds itself: a face cleared
# moves the nearest obstacle back and the next estimate further in (on a 12-lap simulated tour
# of the arena the map's F2 fell from 0.99 to 0.56). A wall the building lacks is still cleared
# by the beams passing through it to a farther obstacle, since their end points are far from
# it; and without a prior (l0 = 0 everywhere) nothing changes. Leaving the band unobserved for
# every cell instead (HIT_MARGIN_CELLS) also kept the prior's walls, but cost accuracy on real
# logs without a prior.
HIT_BAND_CELLS = 2.0
# Bounds that keep one hostile scan or pose (range_max 1e6 m, a pose 1e7 m away) from asking
# for gigabytes: a map larger than MAX_MAP_CELLS (500 m x 500 m at 5 cm) or a scan needing more
# than MAX_SCAN_SAMPLES beam samples is refused with a ScanError instead.
MAX_MAP_CELLS = 100_000_000
MAX_SCAN_SAMPLES = 50_000_000


def check_choice(value: str, choices: tuple[str, ...] | list[str] | dict, name: str) -> str:
    if value not in choices:
        msg = f'{name} must be one of {sorted(choices)}, got {value!r}'
        raise ConfigError(msg)
    return value


def usable_beams(scan: Scan, max_range: float, free_range: float | None = None
                 ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(angles, lengths, hit) of the beams that observe anything.

    ``lengths`` is the measured range for a hit, or the free range for a no-return beam (+inf,
    or a finite reading beyond ``max_range``); beams that mark nothing are left out. The free
    range is ``free_range`` when given (a no-return beam then marks free space only that far,
    while hits up to ``max_range`` keep their full length), else ``max_range``.
    """
    r = np.asarray(scan.ranges, dtype=np.float64)
    angles = scan.angles
    with np.errstate(invalid='ignore'):
        hit = np.isfinite(r) & (r >= scan.range_min) & (r <= max_range) & (r > 0)
        no_return = (r == np.inf) | (np.isfinite(r) & (r > max_range))
    keep = hit | no_return
    lengths = np.where(hit, r, max_range if free_range is None else min(free_range, max_range))
    return angles[keep], lengths[keep], hit[keep]


def scan_cells(spec: GridSpec, sensor_pose: tuple[float, float, float], angles: np.ndarray,
               lengths: np.ndarray, hit: np.ndarray, max_range: float, sensor_model: str,
               l0: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(rows, cols, ism_logodds) of every cell one scan observes (cells may lie outside spec).

    ``angles`` are in the sensor frame; ``sensor_pose`` is the sensor's pose in the map frame.
    ``l0``: the prior's log-odds on ``spec`` (see HIT_BAND_CELLS; None: no prior walls).
    """
    _, rows, cols, delta = scan_cells_many(spec, np.asarray([sensor_pose], dtype=np.float64),
                                           angles, lengths, hit, max_range, sensor_model, l0)
    return rows, cols, delta


def scan_cells_many(spec: GridSpec, sensor_poses: np.ndarray, angles: np.ndarray,
                    lengths: np.ndarray, hit: np.ndarray, max_range: float, sensor_model: str,
                    l0: np.ndarray | None = None
                    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """:func:`scan_cells` of one scan seen from each of ``sensor_poses`` (N, 3) at once.

    Returns (layers, rows, cols, ism_logodds): the cells pose i observes carry layer i, each
    cell at most once per layer. The samples along the beams are laid out once and reused for
    every pose. ``l0`` (the prior's log-odds on ``spec``, shared by every pose): a free sample
    within HIT_BAND_CELLS before its hit does not count in a cell with l0 > 0 (a cell it alone
    reaches is left unobserved); cells outside ``spec`` have no prior.
    """
    p_free, p_hit = SENSOR_MODELS[sensor_model]
    res = spec.resolution
    step = res / SAMPLES_PER_CELL
    poses = np.asarray(sensor_poses, dtype=np.float64).reshape(-1, 3)
    e_i = np.zeros(0, np.int64)
    empty = (e_i, e_i, e_i, np.zeros(0))
    if len(angles) == 0 or len(poses) == 0:
        return empty
    # free samples: d = (k + 0.5) step for d < length
    n_free = np.floor(lengths / step - 0.5).astype(np.int64) + 1
    n_free = np.maximum(n_free, 0)
    _check_samples(int(n_free.sum()), lengths, max_range)
    beam = np.repeat(np.arange(len(angles)), n_free)
    start = np.cumsum(n_free) - n_free
    k = np.arange(beam.size) - np.repeat(start, n_free)
    d = (k + 0.5) * step
    hb = np.flatnonzero(hit)
    in_hit_beam = hit[beam]
    if HIT_MARGIN_CELLS > 0:
        # the last cell before a hit is not cleared either: a beam meeting a wall at a grazing
        # angle, or a pose a few cm off, would otherwise clear the wall's own cells on its way
        # in (one free reading outweighs a prior wall: logit 0.9 > logit 0.8)
        near_hit = in_hit_beam & (d > lengths[beam] - HIT_MARGIN_CELLS * res)
    else:
        near_hit = None
    # the free samples in the band before a hit, tested against the prior's walls per pose
    band = None
    if (l0 is not None and HIT_BAND_CELLS > 0 and sensor_model not in BEYOND_MODELS
            and hb.size and bool((l0 > 0.0).any())):
        band = np.flatnonzero(in_hit_beam & (d > lengths[beam] - HIT_BAND_CELLS * res))
        if near_hit is not None:
            band = band[~near_hit[band]]
    exact = sensor_model in BEYOND_MODELS and hb.size
    if exact:
        n_b = np.maximum(np.floor((max_range - lengths[hb]) / step).astype(np.int64), 0)
        _check_samples(int(n_b.sum()), lengths, max_range)
        bb = np.repeat(hb, n_b)
        st = np.cumsum(n_b) - n_b
        kk = np.arange(bb.size) - np.repeat(st, n_b) + 1
        db = lengths[bb] + kk * step
    # the samples in the sensor frame, once, as point lists; each pose then maps them to
    # cell coordinates with one affine transform (OpenCV, float32: cell indexes stay exact to
    # well below a cell within kilometres of the origin)
    ca, sa = np.cos(angles), np.sin(angles)
    free_pts = np.empty((beam.size, 1, 2), dtype=np.float32)
    free_pts[:, 0, 0] = ca[beam] * d
    free_pts[:, 0, 1] = sa[beam] * d
    end_pts = np.empty((len(angles), 1, 2), dtype=np.float32)
    end_pts[:, 0, 0] = ca * lengths
    end_pts[:, 0, 1] = sa * lengths
    if exact:
        beyond_pts = np.empty((bb.size, 1, 2), dtype=np.float32)
        beyond_pts[:, 0, 0] = ca[bb] * db
        beyond_pts[:, 0, 1] = sa[bb] * db
    # only a free sample within a cell diagonal of its beam's hit can share the hit's cell
    check = np.flatnonzero(in_hit_beam & (d >= lengths[beam] - 1.5 * res))
    check_beam = beam[check]
    keep_all = None if near_hit is None else ~near_hit
    inv = 1.0 / res

    def cells_of(pts: np.ndarray, m: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(col, row) cells of sensor-frame points under cell transform ``m`` (intp: numpy
        indexes with it directly)."""
        if pts.shape[0] == 0:
            z = np.zeros(0, dtype=np.intp)
            return z, z
        cr = np.floor(cv2.transform(pts, m)).astype(np.intp).reshape(-1, 2)
        return cr[:, 0], cr[:, 1]

    # per-cell log-odds for a cell only free samples reach (n_hit 0) and, by counts, for the
    # cells that hold a hit; the same expression as the mixed case so the two agree exactly
    def logodds(frac: np.ndarray) -> np.ndarray:
        p_occ = 1.0 - (p_hit + (p_free - p_hit) * frac)
        return np.log(p_occ / (1.0 - p_occ))

    free_only = float(logodds(np.ones(1))[0])
    out = []
    for j, (px, py, pyaw) in enumerate(poses):
        c, s = math.cos(pyaw) * inv, math.sin(pyaw) * inv
        m = np.array([[c, -s, (px - spec.origin_x) * inv], [s, c, (py - spec.origin_y) * inv]])
        ecol, erow = cells_of(end_pts, m)
        # every free sample lies between the sensor and its beam's end point, so their cells
        # (one cell of margin for rounding) bound the box the cells are counted in
        scol, srow = int(math.floor(m[0, 2])), int(math.floor(m[1, 2]))
        lo_c, hi_c = min(int(ecol.min()), scol), max(int(ecol.max()), scol)
        lo_r, hi_r = min(int(erow.min()), srow), max(int(erow.max()), srow)
        if exact:
            bcol, brow = cells_of(beyond_pts, m)
            if bcol.size:
                lo_c, hi_c = min(lo_c, int(bcol.min())), max(hi_c, int(bcol.max()))
                lo_r, hi_r = min(lo_r, int(brow.min())), max(hi_r, int(brow.max()))
        r0, c0 = lo_r - 1, lo_c - 1
        w = hi_c + 2 - c0
        size = (hi_r + 2 - r0) * w
        base = r0 * w + c0
        flat_e = erow * w + ecol - base
        fcol, frow = cells_of(free_pts, m)
        flat_f = frow * w + fcol - base
        # free samples in their own beam's end cell belong to the hit
        keep = np.ones(flat_f.size, dtype=bool) if keep_all is None else keep_all.copy()
        if check.size:
            keep[check] &= flat_f[check] != flat_e[check_beam]
        if band is not None and band.size:
            br, bc = frow[band], fcol[band]
            inside = (br >= 0) & (br < spec.height) & (bc >= 0) & (bc < spec.width)
            on_wall = np.zeros(band.size, dtype=bool)
            on_wall[inside] = l0[br[inside], bc[inside]] > 0.0
            keep[band[on_wall]] = False
        flat_f = flat_f[keep]
        flat_h = flat_e[hb]                   # each end cell holds SAMPLES_PER_CELL samples
        hweight = None
        if exact:
            flat_b = brow * w + bcol - base
            flat_b = flat_b[flat_b != flat_e[bb]]
            hweight = np.concatenate([np.full(flat_h.size, SAMPLES_PER_CELL, dtype=np.int64),
                                      np.ones(flat_b.size, dtype=np.int64)])
            flat_h = np.concatenate([flat_h, flat_b])
        if flat_f.size + flat_h.size == 0:
            continue
        # Mark the cells reached and the cells holding a hit (a byte per cell of the box;
        # numpy finds the set ones of a bool array fastest), then count samples only in the
        # few hit cells: every other observed cell is all free.
        seen = np.zeros(size, dtype=bool)
        seen[flat_f] = True
        seen[flat_h] = True
        obs = np.flatnonzero(seen)
        delta = np.full(obs.size, free_only)
        if flat_h.size:
            held = np.zeros(size, dtype=bool)
            held[flat_h] = True
            hits = np.flatnonzero(held[obs])
            hcells = obs[hits]
            nh = np.bincount(np.searchsorted(hcells, flat_h), weights=hweight,
                             minlength=hcells.size)
            if hweight is None:
                nh = nh * SAMPLES_PER_CELL
            shared = flat_f[held[flat_f]]
            nf = np.bincount(np.searchsorted(hcells, shared), minlength=hcells.size)
            f, h_ = nf.astype(np.float64), nh.astype(np.float64)
            delta[hits] = logodds(f / (f + h_))
        out.append((j, obs, delta, w, r0, c0))
    if not out:
        return empty
    # the box indexes become grid cells written straight into the joined outputs
    total = sum(part[1].size for part in out)
    layers = np.empty(total, dtype=np.int64)
    rows = np.empty(total, dtype=np.int64)
    cols = np.empty(total, dtype=np.int64)
    deltas = np.empty(total)
    a = 0
    for j, obs, delta, w, r0, c0 in out:
        b = a + obs.size
        layers[a:b] = j
        r = rows[a:b]
        np.floor_divide(obs, w, out=r)          # (np.divmod is many times slower)
        np.subtract(obs, r * w, out=cols[a:b])
        r += r0
        cols[a:b] += c0
        deltas[a:b] = delta
        a = b
    return layers, rows, cols, deltas


def _check_samples(total: int, lengths: np.ndarray, max_range: float) -> None:
    if total > MAX_SCAN_SAMPLES:
        longest = float(np.max(lengths)) if len(lengths) else 0.0
        msg = (f'scan needs {total} beam samples (more than {MAX_SCAN_SAMPLES}): usable range '
               f'{max_range!r} m, longest beam {longest!r} m; set max_laser_range')
        raise ScanError(msg)


def grown_spec(spec: GridSpec, row_min: int, row_max: int, col_min: int, col_max: int,
               chunk: int, margin: int = 0) -> tuple[GridSpec, int, int]:
    """A spec on the same cell lattice holding cells [row_min..row_max] x [col_min..col_max].

    It grows by whole ``chunk``-cell blocks (so patch grids stay aligned), ``margin`` cells
    beyond what is needed on each side that grows (so growing is rare), and returns the new
    spec with the (row, col) offset of the old grid inside it.
    """
    if row_min < 0:
        row_min -= margin
    if col_min < 0:
        col_min -= margin
    if row_max >= spec.height:
        row_max += margin
    if col_max >= spec.width:
        col_max += margin
    lo_r = min(0, (row_min // chunk) * chunk)
    lo_c = min(0, (col_min // chunk) * chunk)
    hi_r = max(spec.height, -(-(row_max + 1) // chunk) * chunk)
    hi_c = max(spec.width, -(-(col_max + 1) // chunk) * chunk)
    if (hi_r - lo_r) * (hi_c - lo_c) > MAX_MAP_CELLS:
        msg = (f'the map would grow to {hi_c - lo_c} x {hi_r - lo_r} cells (more than '
               f'{MAX_MAP_CELLS}) to hold cells rows {row_min}..{row_max}, cols '
               f'{col_min}..{col_max}: a pose or range this far out is refused')
        raise ScanError(msg)
    new = GridSpec(spec.resolution, int(hi_c - lo_c), int(hi_r - lo_r),
                   spec.origin_x + lo_c * spec.resolution, spec.origin_y + lo_r * spec.resolution)
    return new, int(-lo_r), int(-lo_c)


def apply_update(logodds: np.ndarray, l0: np.ndarray, delta: np.ndarray, rule: str,
                 clamp: float) -> np.ndarray:
    """New log-odds of observed cells from their current ``logodds``, prior ``l0`` and ISM."""
    new = logodds + delta if rule == 'bayes' else delta + logodds - l0
    return np.clip(new, -clamp, clamp)


class OccupancyGridMap:
    """One log-odds occupancy grid with a prior; grows when scans leave it."""

    def __init__(self, spec: GridSpec, l0: np.ndarray | None = None,
                 sensor_model: str = 'accurate', update_rule: str = 'bayes',
                 clamp: float = LOG_ODDS_CLAMP, max_range: float = 0.0,
                 grow_chunk: int = 64) -> None:
        check_choice(sensor_model, SENSOR_MODELS, 'sensor_model')
        check_choice(update_rule, UPDATE_RULES, 'update_rule')
        if not (math.isfinite(clamp) and clamp > 0):
            msg = f'log-odds clamp must be > 0, got {clamp!r}'
            raise ConfigError(msg)
        if l0 is None:
            l0 = np.zeros(spec.shape)
        l0 = np.asarray(l0, dtype=np.float64)
        if l0.shape != spec.shape:
            msg = f'prior log-odds shape {l0.shape} does not match grid {spec.shape}'
            raise ConfigError(msg)
        if not np.isfinite(l0).all():
            raise ConfigError('prior log-odds l0 must be finite (keep p_occ inside (0, 1))')
        self.spec = spec
        self.sensor_model = sensor_model
        self.update_rule = update_rule
        self.clamp = float(clamp)
        self.max_range = float(max_range)
        self.grow_chunk = int(grow_chunk)
        self.l0 = np.clip(l0, -self.clamp, self.clamp)
        self.logodds = self.l0.copy()
        self.counts = np.zeros(spec.shape, dtype=np.int32)
        self.version = 0
        # (row0, row1, col0, col1) of the cells the last integrate changed (exclusive ends)
        self.last_window: tuple[int, int, int, int] | None = None
        # the same for the cells whose occupancy for matching (see match_occupied) flipped
        self.flip_window: tuple[int, int, int, int] | None = None
        # log-odds above which an observed (or prior) cell counts as an obstacle to match
        # against; 0 = more likely occupied than not
        self.match_threshold = 0.0

    def ensure_cells(self, row_min: int, row_max: int, col_min: int, col_max: int) -> bool:
        """Grow so the given cell range (in current indexes) fits; True if the grid grew."""
        s = self.spec
        if row_min >= 0 and col_min >= 0 and row_max < s.height and col_max < s.width:
            return False
        margin = max(s.width, s.height) // 4
        new, dr, dc = grown_spec(s, row_min, row_max, col_min, col_max, self.grow_chunk, margin)
        for name, fill in (('l0', 0.0), ('logodds', 0.0), ('counts', 0)):
            old = getattr(self, name)
            arr = np.full(new.shape, fill, dtype=old.dtype)
            arr[dr:dr + s.height, dc:dc + s.width] = old
            setattr(self, name, arr)
        self.spec = new
        return True

    def usable_range(self, scan: Scan) -> float:
        return min(self.max_range, scan.range_max) if self.max_range > 0 else scan.range_max

    def integrate(self, scan: Scan, sensor_pose: tuple[float, float, float]) -> None:
        """Update the cells ``scan`` observes from the sensor's map-frame ``sensor_pose``."""
        max_range = self.usable_range(scan)
        angles, lengths, hit = usable_beams(scan, max_range)
        self.integrate_beams(angles, lengths, hit, max_range, sensor_pose)

    def integrate_beams(self, angles: np.ndarray, lengths: np.ndarray, hit: np.ndarray,
                        max_range: float, sensor_pose: tuple[float, float, float]) -> None:
        rows, cols, delta = scan_cells(self.spec, sensor_pose, angles, lengths, hit, max_range,
                                       self.sensor_model, self.l0)
        self.version += 1
        self.flip_window = None
        if rows.size == 0:
            self.last_window = None
            return
        r0, r1, c0, c1 = int(rows.min()), int(rows.max()), int(cols.min()), int(cols.max())
        if self.ensure_cells(r0, r1, c0, c1):
            # the grid grew: re-index on the new lattice (an exact integer shift)
            rows, cols, delta = scan_cells(self.spec, sensor_pose, angles, lengths, hit,
                                           max_range, self.sensor_model, self.l0)
            r0, r1, c0, c1 = int(rows.min()), int(rows.max()), int(cols.min()), int(cols.max())
        before = self.logodds[rows, cols]
        seen_before = self.counts[rows, cols] > 0
        after = apply_update(before, self.l0[rows, cols], delta, self.update_rule, self.clamp)
        self.logodds[rows, cols] = after
        self.counts[rows, cols] += 1
        self.last_window = (r0, r1 + 1, c0, c1 + 1)
        thr = self.match_threshold
        was = np.where(seen_before, before > thr, self.l0[rows, cols] > 0.0)
        flipped = was != (after > thr)
        if flipped.any():
            fr, fc = rows[flipped], cols[flipped]
            self.flip_window = (int(fr.min()), int(fr.max()) + 1, int(fc.min()),
                                int(fc.max()) + 1)
        else:
            self.flip_window = None

    def probability(self) -> np.ndarray:
        """P(occupied) of every cell."""
        return expit(self.logodds)

    def match_occupied(self, logodds: np.ndarray | None = None,
                       window: tuple[int, int, int, int] | None = None) -> np.ndarray:
        """Cells a scan is matched against: observed cells above match_threshold, and
        never-observed cells the prior calls walls (l0 > 0).

        With match_threshold < 0, a wall cell that one stray free reading pushed just below
        0 (hit once, missed once) still holds the scan, as GMapping's hit/visit ratio above
        0.25 does. The threshold applies to observed cells only: a prior that calls free
        space only mildly free (p_space 0.55, l0 -0.2) must not turn every room into a wall.
        """
        lo = self.logodds if logodds is None else logodds
        if window is None:
            return np.where(self.counts > 0, lo > self.match_threshold, self.l0 > 0.0)
        r0, r1, c0, c1 = window
        return np.where(self.counts[r0:r1, c0:c1] > 0, lo[r0:r1, c0:c1] > self.match_threshold,
                        self.l0[r0:r1, c0:c1] > 0.0)

    def occupied(self) -> np.ndarray:
        """Cells more likely occupied than not (prior walls count before they are seen)."""
        return self.logodds > 0.0

    def unknown(self) -> np.ndarray:
        """Cells never observed whose prior is uninformative."""
        return (self.counts == 0) & (self.l0 == 0.0)

    def copy(self) -> OccupancyGridMap:
        out = OccupancyGridMap.__new__(OccupancyGridMap)
        out.__dict__.update(self.__dict__)
        out.l0, out.logodds, out.counts = self.l0.copy(), self.logodds.copy(), self.counts.copy()
        return out
