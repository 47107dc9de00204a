"""Walls out of a floor-plan drawing (../shared/METHOD.md section 2, thesis chapter 3).

Two modes:

``as_is``
    Every inked pixel is a wall, as in the thesis's comparison: text, door arcs, furniture and
    dimension lines all count.
``extracted``
    Keep the walls and drop the annotation:

    1. binarise the line work: ink strength is the darkest colour channel (so pale and
       coloured strokes on white or transparent paper count), normalised by a high percentile
       of the drawing's own ink, then a fixed fraction (default) or Otsu threshold;
    2. fill walls drawn as outlines: paper regions enclosed by strokes (the gap between two
       parallel outline strokes, the cells of a hatching) are filled when no point of them lies
       farther than half the maximum wall thickness from a stroke, and axis-parallel stroke
       pairs whose distance fits a wall thickness are filled over their common length even
       when the outline is not closed; fills that merge into areas wider than any wall (tiled
       floors, packed furniture) are rejected;
    3. morphological opening with a square kernel thinner than the thinnest wall and thicker
       than annotation strokes removes text, arcs, door leaves, dimension lines and furniture
       outlines;
    4. geodesic reconstruction (dilation masked by the solid drawing, for a distance of about
       one kernel) recovers the exact wall outline the opening shaved off, without leaking far
       along strokes attached to a wall;
    5. leftovers shorter than ``min_wall_length`` are dropped.

All sizes are metres in :class:`WallConfig`, converted through the plan's resolution. Large
drawings are processed at ``work_resolution`` metres per pixel (never finer than the drawing)
and the result is scaled back to the drawing's size; walls are far thicker than that step.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, fields, replace

import cv2
import numpy as np

from prior_slam.errors import ConfigError
from prior_slam.io.plan import FloorPlan

MODES = ('extracted', 'as_is')
BINARISATIONS = ('fraction', 'otsu')
SINGLE_LINE = ('auto', 'on', 'off')
NEUTRAL = 180          # layer label of unsaturated ink (black, grey): hues are 0..179
MIN_SATURATION = 64    # OpenCV saturation (0..255) under which ink counts as neutral
MIN_LAYER_SHARE = 0.01  # colours holding less of the ink are not a layer of their own
MAX_LAYERS = 10        # the largest colour layers scored (CAD drawings use a handful)
SCORE_RESOLUTION = 0.02  # metres per pixel colour layers are scored at (at most as fine)


@dataclass
class WallConfig:
    """Wall extraction settings; every length is in metres."""

    min_wall_thickness: float = 0.08   # thinnest wall drawn (interior partitions)
    max_wall_thickness: float = 0.5    # thickest wall: widest gap between outline strokes filled
    min_wall_length: float = 0.3       # shorter leftovers are dropped (text blobs, symbols)
    max_text_size: float = 0.25        # ink components whose box fits inside this are annotation
    opening_fraction: float = 0.6      # opening kernel side = this * min_wall_thickness
    work_resolution: float = 0.01      # metres per pixel the extraction runs at (at most)
    binarisation: str = 'fraction'     # 'fraction' of the ink's 99th percentile, or 'otsu'
    ink_fraction: float = 0.35         # threshold for 'fraction'
    min_ink: float = 0.04              # ink strength below this is paper (scanner noise, grid)
    fill_outlines: bool = True         # fill walls drawn as two parallel strokes or hatched
    colour_layers: bool = True         # keep only the ink colours that draw double-line walls
    min_pair_length: float = 1.0       # two strokes parallel this long at wall spacing: a wall
    layer_keep_fraction: float = 0.5   # keep colour layers scoring this fraction of the best
    single_line: str = 'auto'          # single-stroke walls: 'auto' (no double lines), 'on', 'off'
    single_line_thickness: float = 0.1  # thickness single-stroke walls are drawn with

    def validate(self) -> None:
        for name in ('min_wall_thickness', 'max_wall_thickness', 'min_wall_length',
                     'max_text_size', 'opening_fraction', 'work_resolution', 'ink_fraction',
                     'min_pair_length', 'single_line_thickness'):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
                msg = f'wall config field {name!r} must be a positive number, got {v!r}'
                raise ConfigError(msg)
        if self.max_wall_thickness < self.min_wall_thickness:
            msg = (f"wall config field 'max_wall_thickness' ({self.max_wall_thickness!r}) must be "
                   f">= 'min_wall_thickness' ({self.min_wall_thickness!r})")
            raise ConfigError(msg)
        if not self.ink_fraction < 1.0:
            msg = f"wall config field 'ink_fraction' must be < 1, got {self.ink_fraction!r}"
            raise ConfigError(msg)
        if not (0.0 <= self.min_ink < 1.0):
            msg = f"wall config field 'min_ink' must be in [0, 1), got {self.min_ink!r}"
            raise ConfigError(msg)
        if not (0.0 < self.layer_keep_fraction <= 1.0):
            msg = ("wall config field 'layer_keep_fraction' must be in (0, 1], "
                   f'got {self.layer_keep_fraction!r}')
            raise ConfigError(msg)
        if self.single_line not in SINGLE_LINE:
            msg = (f"wall config field 'single_line' must be one of {list(SINGLE_LINE)}, "
                   f'got {self.single_line!r}')
            raise ConfigError(msg)
        if self.binarisation not in BINARISATIONS:
            msg = (f"wall config field 'binarisation' must be one of {list(BINARISATIONS)}, "
                   f'got {self.binarisation!r}')
            raise ConfigError(msg)

    @classmethod
    def from_mapping(cls, values: dict[str, object]) -> WallConfig:
        """A config from a mapping (a plan YAML's ``walls:`` section); unknown keys raise."""
        known = {f.name for f in fields(cls)}
        unknown = sorted(set(values) - known)
        if unknown:
            msg = f'unknown wall config field {unknown[0]!r} (known: {sorted(known)})'
            raise ConfigError(msg)
        cfg = cls(**values)  # type: ignore[arg-type]
        cfg.validate()
        return cfg


def ink_strength(rgb: np.ndarray) -> np.ndarray:
    """Ink strength per pixel as uint8 0..255: 255 - the darkest colour channel.

    Unlike the grey level this makes saturated colours (a cyan or green wall line) as strong as
    black, and pale lines stay pale but above paper.
    """
    if rgb.ndim == 2:
        return cv2.bitwise_not(np.ascontiguousarray(rgb, dtype=np.uint8))
    darkest = cv2.min(cv2.min(np.ascontiguousarray(rgb[:, :, 0]), np.ascontiguousarray(
        rgb[:, :, 1])), np.ascontiguousarray(rgb[:, :, 2]))
    return cv2.bitwise_not(darkest)


def ink_threshold(strength: np.ndarray, config: WallConfig) -> int:
    """The uint8 strength at and above which a pixel is line work."""
    hist = cv2.calcHist([strength], [0], None, [256], [0, 256]).reshape(-1).astype(np.float64)
    floor = int(math.ceil(config.min_ink * 255.0))
    hist[:floor] = 0.0
    total = hist.sum()
    if total == 0:
        return 256
    if config.binarisation == 'otsu':
        levels = np.arange(256, dtype=np.float64)
        w0 = np.cumsum(hist)
        m0 = np.cumsum(hist * levels)
        w1 = total - w0
        mu0 = np.divide(m0, w0, out=np.zeros(256), where=w0 > 0)
        mu1 = np.divide(m0[-1] - m0, w1, out=np.zeros(256), where=w1 > 0)
        between = w0 * w1 * (mu0 - mu1) ** 2
        return max(int(np.argmax(between)) + 1, floor)
    # Normalise by the drawing's own strong ink (99th percentile of inked pixels), so a pale
    # plan binarises like a dark one.
    top = int(np.searchsorted(np.cumsum(hist), 0.99 * total))
    return max(int(math.ceil(config.ink_fraction * top)), floor)


def binarise(rgb: np.ndarray, config: WallConfig) -> np.ndarray:
    """Bool mask of inked pixels (True = line work), robust to pale and coloured drawings."""
    s = ink_strength(rgb)
    return s >= ink_threshold(s, config)


def _px(metres: float, res: float, minimum: int = 1) -> int:
    return max(minimum, int(round(metres / res)))


def _square(n: int) -> np.ndarray:
    """An odd-sided square kernel (even kernels shift OpenCV's opening by a pixel)."""
    n = max(1, n) | 1
    return np.ones((n, n), dtype=np.uint8)


def _fill_enclosed_thin(ink: np.ndarray, res: float, cfg: WallConfig) -> np.ndarray:
    """Paper regions enclosed by ink and nowhere wider than the thickest wall."""
    paper = (~ink).astype(np.uint8)
    n, labels = cv2.connectedComponents(paper, connectivity=4)
    if n <= 1:
        return np.zeros(ink.shape, dtype=bool)
    # Paper farther than half a max wall thickness from every stroke is not inside a wall.
    dist = cv2.distanceTransform(paper, cv2.DIST_L2, 3)
    wide = dist > 0.5 * cfg.max_wall_thickness / res + 1.0
    bad = np.bincount(labels[wide], minlength=n) > 0
    # A gap against a wall already drawn solid (between it and a dimension line, a door leaf
    # or a cupboard) is not the inside of an outlined wall.
    lo = max(2, int(math.floor(cfg.opening_fraction * cfg.min_wall_thickness / res)))
    thick = cv2.morphologyEx(ink.view(np.uint8), cv2.MORPH_OPEN, _square(lo))
    if thick.any():
        touch = cv2.dilate(thick, _square(3)).view(bool) & ~ink
        bad |= np.bincount(labels[touch], minlength=n) > 0
    bad[0] = True                                     # label 0 is ink
    border = np.concatenate([labels[0], labels[-1], labels[:, 0], labels[:, -1]])
    bad[border] = True                                # the paper around the drawing
    # What is left is thin. Keep the long ones (the inside of an outlined wall) and the small
    # cells of a hatching; a compact pocket (between a door leaf, its arc and a dimension line)
    # is not a wall.
    cand = ~bad[labels]
    lab = labels[cand]
    maxd = np.zeros(n, dtype=np.float64)
    np.maximum.at(maxd, lab, dist[cand])
    area = np.bincount(lab, minlength=n).astype(np.float64)
    width = 2.0 * maxd + 1.0
    hatch_cell = width <= cfg.min_wall_thickness / res
    long_thin = area >= 2.0 * width * width
    bad |= ~(hatch_cell | long_thin)
    return ~bad[labels]


def _fill_parallel_pairs(ink: np.ndarray, res: float, cfg: WallConfig) -> np.ndarray:
    """Paper between two axis-parallel strokes a wall thickness apart, over a wall's length."""
    across_rows, across_cols = _fill_parallel_pairs_hv(ink, res, cfg)
    return across_rows | across_cols


def _fill_parallel_pairs_hv(ink: np.ndarray, res: float, cfg: WallConfig
                            ) -> tuple[np.ndarray, np.ndarray]:
    """The fills of :func:`_fill_parallel_pairs`: (between vertical strokes, horizontal).

    A closing with a line kernel across the strokes fills every paper run up to that length
    between two ink pixels; runs that fit a wall thickness (filled by the long kernel, not by
    the short one) are kept where they go on for at least ``min_wall_length`` along the strokes.
    """
    lo = max(2, int(math.floor(cfg.opening_fraction * cfg.min_wall_thickness / res)))
    hi = int(math.ceil(cfg.max_wall_thickness / res)) + 2
    run = _px(cfg.min_wall_length, res, 3)
    # Only thin strokes bound an outline wall: a wall already drawn solid next to a parallel
    # dimension line or furniture edge is not the other half of a double line.
    u8 = ink.view(np.uint8)
    u8 = cv2.subtract(u8, cv2.morphologyEx(u8, cv2.MORPH_OPEN, _square(lo)))
    # Pad with paper so the closings do not fill against the picture's edge.
    pad = hi + run
    u8 = cv2.copyMakeBorder(u8, pad, pad, pad, pad, cv2.BORDER_CONSTANT, value=0)
    outs = []
    for across, along in (((1, hi), (run, 1)), ((hi, 1), (1, run))):
        lo_k = (1, lo) if across[0] == 1 else (lo, 1)
        wide = cv2.morphologyEx(u8, cv2.MORPH_CLOSE, np.ones(tuple(v | 1 for v in across[::-1]), np.uint8))
        thin = cv2.morphologyEx(u8, cv2.MORPH_CLOSE, np.ones(tuple(v | 1 for v in lo_k[::-1]), np.uint8))
        cand = cv2.subtract(wide, thin)
        cand = cv2.morphologyEx(cand, cv2.MORPH_OPEN, np.ones(tuple(v | 1 for v in along[::-1]), np.uint8))
        # Two straight parallel strokes bound a rectangle; curved or slanted pairs (a door
        # swing against its leaf, furniture) give ragged shapes.
        n, labels, stats, _ = cv2.connectedComponentsWithStats(cand, connectivity=4)
        box = stats[:, cv2.CC_STAT_WIDTH] * stats[:, cv2.CC_STAT_HEIGHT]
        bw, bh = stats[:, cv2.CC_STAT_WIDTH], stats[:, cv2.CC_STAT_HEIGHT]
        keep = (stats[:, cv2.CC_STAT_AREA] >= 0.6 * box) & (
            np.maximum(bw, bh) >= 2.5 * np.minimum(bw, bh))
        keep[0] = False
        outs.append(keep[labels][pad:-pad, pad:-pad])
    return outs[0], outs[1]


def _reject_wide(fill: np.ndarray, ink: np.ndarray, res: float, cfg: WallConfig) -> np.ndarray:
    """Drop filled regions that, with the strokes, make areas wider than any wall."""
    if not fill.any():
        return fill
    solid = (fill | ink).astype(np.uint8)
    k = _px(1.4 * cfg.max_wall_thickness, res, 3)
    core = cv2.erode(solid, _square(k))
    if not core.any():
        return fill
    n, labels = cv2.connectedComponents(fill.astype(np.uint8), connectivity=8)
    near_core = cv2.dilate(core, _square(3)).astype(bool)
    bad = np.zeros(n, dtype=bool)
    bad[np.unique(labels[near_core & fill])] = True
    bad[0] = True
    return ~bad[labels]


def _drop_text(ink: np.ndarray, res: float, cfg: WallConfig) -> np.ndarray:
    """Remove small isolated ink components (letters, digits, symbols), keep solid ones."""
    n, labels, stats, _ = cv2.connectedComponentsWithStats(ink.astype(np.uint8), connectivity=8)
    size = cfg.max_text_size / res
    w, h, area = stats[:, cv2.CC_STAT_WIDTH], stats[:, cv2.CC_STAT_HEIGHT], stats[:, cv2.CC_STAT_AREA]
    small = (np.maximum(w, h) <= size)
    solid = (area >= 0.7 * w * h) & (np.minimum(w, h) >= cfg.min_wall_thickness / res)
    drop = small & ~solid
    drop[0] = False
    return ink & ~drop[labels]


def _reconstruct(seed: np.ndarray, mask: np.ndarray, steps: int) -> np.ndarray:
    """Geodesic reconstruction of ``seed`` inside ``mask`` for at most ``steps`` pixels."""
    cur = (seed & mask).astype(np.uint8)
    m = mask.astype(np.uint8)
    k = cv2.getStructuringElement(cv2.MORPH_CROSS, (3, 3))
    for _ in range(steps):
        nxt = cv2.bitwise_and(cv2.dilate(cur, k), m)
        if np.array_equal(nxt, cur):
            break
        cur = nxt
    return cur.astype(bool)


def _drop_short(mask: np.ndarray, res: float, cfg: WallConfig) -> np.ndarray:
    n, labels, stats, _ = cv2.connectedComponentsWithStats(mask.astype(np.uint8), connectivity=8)
    longest = np.maximum(stats[:, cv2.CC_STAT_WIDTH], stats[:, cv2.CC_STAT_HEIGHT])
    keep = longest >= cfg.min_wall_length / res
    keep[0] = False
    return keep[labels]


# --- colour layers ------------------------------------------------------------------------

def ink_layers(rgb: np.ndarray, ink: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(flat indexes of the inked pixels, the colour layer of each).

    A layer is a hue cluster: the hues of saturated ink form peaks (CAD layers draw in a few
    pure colours; anti-aliasing against white paper keeps the hue), and every hue belongs to
    the peak it climbs to on the smoothed circular histogram. Unsaturated ink (black, grey) is
    one more layer, :data:`NEUTRAL`.
    """
    idx = np.flatnonzero(ink)
    if rgb.ndim != 3 or idx.size == 0:
        return idx, np.full(idx.size, NEUTRAL, np.int16)
    px = rgb.reshape(-1, 3)[idx].reshape(-1, 1, 3)
    hsv = cv2.cvtColor(px, cv2.COLOR_RGB2HSV).reshape(-1, 3)
    hue, sat = hsv[:, 0].astype(np.int64), hsv[:, 1]
    coloured = sat >= MIN_SATURATION
    hist = np.bincount(hue[coloured], minlength=180).astype(np.float64)
    smooth = sum(np.roll(hist, s) * (4 - abs(s)) for s in range(-3, 4))
    dest = np.arange(180)
    for _ in range(180):                        # hill-climb every hue to its peak
        left, right = (dest - 1) % 180, (dest + 1) % 180
        best = np.where(smooth[left] > smooth[dest], left, dest)
        best = np.where(smooth[right] > smooth[best], right, best)
        if np.array_equal(best, dest):
            break
        dest = best
    layer = np.where(coloured, dest[hue], NEUTRAL).astype(np.int16)
    return idx, layer


def _layer_score(cover: np.ndarray, res: float, cfg: WallConfig) -> float:
    """Square metres of joined double-line wall drawn by one ink layer.

    Pairs of thin parallel strokes at wall spacing over ``min_pair_length`` are filled
    (areas wider than any wall, as stair flights and tiles make, are not); the score is the
    fill of the pieces that meet a piece of the other orientation. Walls meet walls at T and
    L junctions; windows, railings and furniture edges mostly run alone.
    """
    long_pairs = replace(cfg, min_wall_length=max(cfg.min_pair_length, cfg.min_wall_length))
    across_rows, across_cols = _fill_parallel_pairs_hv(cover, res, long_pairs)
    fill = _reject_wide((across_rows | across_cols) & ~cover, cover, res, cfg)
    across_rows &= fill
    across_cols &= fill
    if not (across_rows.any() and across_cols.any()):
        return 0.0
    # Two fills meet when they come within a stroke pair's width (the strokes between them).
    reach = _square(_px(0.5 * cfg.min_wall_thickness, res, 1) * 2 + 1)
    meet = (cv2.dilate(across_rows.view(np.uint8), reach).view(bool)
            & cv2.dilate(across_cols.view(np.uint8), reach).view(bool))
    if not meet.any():
        return 0.0
    joined = cv2.dilate(fill.view(np.uint8), reach)
    n, labels = cv2.connectedComponents(joined, connectivity=8)
    good = np.zeros(n, bool)
    good[np.unique(labels[meet])] = True
    good[0] = False
    return float(np.count_nonzero(good[labels] & fill)) * res * res


def wall_layers(rgb: np.ndarray, ink: np.ndarray, res: float, cfg: WallConfig
                ) -> tuple[np.ndarray, dict[int, float]]:
    """The ink of the colour layers that draw the walls, and every scored layer's score.

    Walls are the longest, most connected straight double-line structure of an architectural
    drawing, and a CAD drawing puts them on a layer of their own colour. Each colour layer
    holding at least :data:`MIN_LAYER_SHARE` of the ink is scored by :func:`_layer_score`;
    layers scoring at least ``layer_keep_fraction`` of the best are kept. A monochrome drawing,
    or one where no layer draws double lines, keeps all its ink.
    """
    box = _bounds(ink, 2)
    if box is None or rgb.ndim != 3:
        return ink, {}
    idx, layer = ink_layers(rgb[box], ink[box])
    labels, counts = np.unique(layer, return_counts=True)
    big = [int(v) for v, c in sorted(zip(labels, counts), key=lambda t: -t[1])
           if c >= MIN_LAYER_SHARE * idx.size][:MAX_LAYERS]
    if len(big) < 2:
        return ink, {}
    h, w = ink[box].shape
    factor = min(1.0, res / SCORE_RESOLUTION)
    sw, sh = max(1, round(w * factor)), max(1, round(h * factor))
    sres = res * w / sw
    scores: dict[int, float] = {}
    for v in big:
        m = np.zeros(h * w, np.uint8)
        m[idx[layer == v]] = 255
        m = m.reshape(h, w)
        cover = (cv2.resize(m, (sw, sh), interpolation=cv2.INTER_AREA) >= 51
                 if factor < 0.999 else m.view(bool))
        scores[v] = _layer_score(cover, sres, cfg)
    best = max(scores.values())
    if best <= 0.0:
        return ink, scores
    keep = np.array([v for v, s in scores.items() if s >= cfg.layer_keep_fraction * best])
    sel = np.zeros(h * w, bool)
    sel[idx[np.isin(layer, keep)]] = True
    out = np.zeros(ink.shape, bool)
    out[box] = sel.reshape(h, w)
    return out, scores


def extract_walls_from_ink(ink: np.ndarray, res: float, config: WallConfig) -> np.ndarray:
    """The ``extracted`` pipeline on a binary drawing at ``res`` metres per pixel."""
    ink = _drop_text(ink, res, config)
    solid = ink.copy()
    if config.fill_outlines:
        fill = _fill_enclosed_thin(ink, res, config) | _fill_parallel_pairs(ink, res, config)
        solid |= _reject_wide(fill & ~ink, ink, res, config)
    k = _px(config.opening_fraction * config.min_wall_thickness, res, 2)
    seeds = cv2.morphologyEx(solid.astype(np.uint8), cv2.MORPH_OPEN, _square(k)).astype(bool)
    walls = _reconstruct(seeds, solid, k)
    return _drop_short(walls, res, config)


def extract_walls(plan: FloorPlan, mode: str = 'extracted',
                  config: WallConfig | None = None, full_size: bool = True) -> np.ndarray:
    """Bool (h, w) wall mask of ``plan`` in the image's row order (top first); True = wall.

    With ``full_size=False`` the mask may come at the (coarser) working resolution: it still
    covers the whole drawing, top row first.
    """
    if mode not in MODES:
        msg = f'wall extraction mode must be one of {list(MODES)}, got {mode!r}'
        raise ConfigError(msg)
    cfg = WallConfig() if config is None else config
    cfg.validate()
    if mode == 'as_is':
        return binarise(plan.rgb, cfg)
    h, w = plan.shape
    res = plan.resolution
    factor = min(1.0, res / cfg.work_resolution)
    ink = binarise(plan.rgb, cfg)
    if cfg.colour_layers:
        ink, _ = wall_layers(plan.rgb, ink, res, cfg)
    if factor < 0.999:
        # Shrink the binary by area: a pixel holding a fifth of a stroke stays ink, so thin
        # lines neither break nor vanish.
        sw, sh = max(1, round(w * factor)), max(1, round(h * factor))
        u8 = cv2.multiply(ink.view(np.uint8), 255)
        cover = cv2.resize(u8, (sw, sh), interpolation=cv2.INTER_AREA)
        walls = _extract_in_bounds(cover >= 51, res * w / sw, cfg)
        if not full_size:
            return walls
        return cv2.resize(walls.view(np.uint8), (w, h),
                          interpolation=cv2.INTER_NEAREST).view(bool)
    return _extract_in_bounds(ink, res, cfg)


def _bounds(mask: np.ndarray, margin: int) -> tuple[slice, slice] | None:
    """Row and column slices of the box around ``mask``'s True pixels, ``margin`` wider."""
    rows = np.flatnonzero(mask.any(axis=1))
    if rows.size == 0:
        return None
    cols = np.flatnonzero(mask.any(axis=0))
    h, w = mask.shape
    return (slice(max(0, rows[0] - margin), min(h, rows[-1] + 1 + margin)),
            slice(max(0, cols[0] - margin), min(w, cols[-1] + 1 + margin)))


def _extract_in_bounds(ink: np.ndarray, res: float, cfg: WallConfig) -> np.ndarray:
    """:func:`extract_walls_from_ink` on the box around the ink (a drawing's margins are
    paper, often most of the sheet); the paper margin kept keeps the outside connected."""
    box = _bounds(ink, _px(cfg.max_wall_thickness, res) + 4)
    out = np.zeros(ink.shape, dtype=bool)
    if box is not None:
        out[box] = extract_walls_from_ink(ink[box], res, cfg)
    return out
