"""Walls out of a floor-plan drawing (../shared/METHOD.md section 2, thesis chapter 3).

Two modes:

``as_is``
    Every inked pixel is a wall, as in the thesis's comparison: text, door arcs, furniture and
    dimension lines all count.
``extracted``
    Keep the walls and drop the annotation:

    1. binarise the line work: ink strength is the darkest colour channel (so pale and
       coloured strokes on white or transparent paper count), normalised by a high percentile
       of the drawing's own ink, then a fixed fraction (default) or Otsu threshold; walls
       filled in a paler tone than that threshold (grey poché in a drawing lettered in black)
       are line work too (:func:`_pale_fills`);
    2. keep the wall layer (coloured drawings): CAD drawings put walls, furniture, text,
       dimensions and tiles on layers of their own colour. The ink's hues are clustered (plus
       one cluster of black and grey ink); each cluster is scored by the area of thin parallel
       stroke pairs at wall spacing (``min_wall_thickness`` .. ``max_wall_thickness``) that
       stay parallel for at least ``min_pair_length`` and meet a pair of the other orientation
       (walls join at T and L junctions; windows, railings, counters and bath rims run alone;
       stair flights and tiles fill areas wider than a wall and do not count). Clusters
       scoring at least ``layer_keep_fraction`` of the best are kept. A monochrome drawing, or
       one without such pairs, keeps all its ink (this is a deviation from the thesis, which
       binarises everything: on a full CAD drawing furniture outlines are drawn exactly like
       walls and only their layer tells them apart);
    3. fill walls drawn as outlines: paper regions enclosed by strokes (the gap between two
       parallel outline strokes, the cells of a hatching) are filled when no point of them lies
       farther than half the maximum wall thickness from a stroke, and axis-parallel stroke
       pairs whose distance fits a wall thickness are filled over their common length even
       when the outline is not closed; fills that merge into areas wider than any wall (tiled
       floors, packed furniture) are rejected. A building's outline drawn thicker than
       ``max_wall_thickness`` (a masonry outer wall round thin partitions) widens it for the
       drawing (:func:`outlined_thickness`, up to ``MAX_AUTO_THICKNESS``);
    4. morphological opening with a square kernel thinner than the thinnest wall and thicker
       than annotation strokes removes text, arcs, door leaves, dimension lines and furniture
       outlines;
    5. geodesic reconstruction (dilation masked by the solid drawing, for a distance of about
       one kernel) recovers the exact wall outline the opening shaved off, without leaking far
       along strokes attached to a wall;
    6. leftovers shorter than ``min_wall_length`` are dropped;
    7. single-line drawings (hand-drawn plans, sketches, simple blueprints): when the long
       straight thin strokes the steps above leave unexplained outweigh the walls they found
       (in metres), the drawing draws its walls as single strokes and
       :func:`single_line_walls` replaces steps 3 to 6 (``single_line``: 'auto', 'on', 'off').

All sizes are metres in :class:`WallConfig`, converted through the plan's resolution. Large
drawings are processed at ``work_resolution`` metres per pixel (never finer than the drawing)
and the result is scaled back to the drawing's size; walls are far thicker than that step.
Only the box around the ink is processed (a sheet's margins are paper).
"""
from __future__ import annotations

import math
from dataclasses import dataclass, fields, replace

import cv2
import numpy as np

from prior_slam.errors import ConfigError, PlanError
from prior_slam.io.plan import FloorPlan

MODES = ('extracted', 'as_is')
BINARISATIONS = ('fraction', 'otsu')
SINGLE_LINE = ('auto', 'on', 'off')
NEUTRAL = 180          # layer label of unsaturated ink (black, grey): hues are 0..179
MIN_CHROMA = 64        # max - min channel (0..255) under which ink counts as neutral
MIN_LAYER_SHARE = 0.01  # colours holding less of the ink are not a layer of their own
MAX_LAYERS = 10        # the largest colour layers scored (CAD drawings use a handful)
SCORE_RESOLUTION = 0.02  # metres per pixel colour layers and loose lines are scored at
MAX_THICKNESS = 5.0    # metres: no wall is thicker (a thickness given in millimetres is refused)
MAX_LENGTH = 20.0      # metres: bound of the other lengths (text size, wall and pair length)
MAX_OPENING = 2.5      # metres: widest doorway or window gap cut in a single-stroke wall
MAX_AUTO_THICKNESS = 1.0  # metres: thickest outlined wall read past max_wall_thickness unasked
HOLLOW_ELONGATION = 8.0  # an outlined wall's hollow is at least this many widths long
HOLLOW_SPREAD = 2.5    # ... and spread round the rooms: its convex hull this many times its area
CORNER_WIDENING = 1.25  # the corners of a wall's hollow are up to this much wider than it
SOLID_EDGE_SHARE = 0.2  # paper with a solid wall along this share of its edge is no wall's hollow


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
        for f in fields(self):       # a YAML 'no' or 'true' where another type belongs
            v = getattr(self, f.name)
            if isinstance(f.default, bool) and not isinstance(v, bool):
                msg = f'wall config field {f.name!r} must be true or false, got {v!r}'
                raise ConfigError(msg)
            if isinstance(f.default, float) and (isinstance(v, bool)
                                                 or not isinstance(v, (int, float))):
                msg = f'wall config field {f.name!r} must be a number, got {v!r}'
                raise ConfigError(msg)
        for name in ('min_wall_thickness', 'max_wall_thickness', 'min_wall_length',
                     'max_text_size', 'opening_fraction', 'work_resolution', 'ink_fraction',
                     'min_pair_length', 'single_line_thickness'):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
                msg = f'wall config field {name!r} must be a positive number, got {v!r}'
                raise ConfigError(msg)
        for name, bound, what in (
                ('min_wall_thickness', MAX_THICKNESS, 'no wall is that thick'),
                ('max_wall_thickness', MAX_THICKNESS, 'no wall is that thick'),
                ('single_line_thickness', MAX_THICKNESS, 'no wall is that thick'),
                ('min_wall_length', MAX_LENGTH, 'longer than a room'),
                ('max_text_size', MAX_LENGTH, 'larger than a room'),
                ('min_pair_length', MAX_LENGTH, 'longer than a room'),
                ('work_resolution', 1.0, 'coarser than any wall')):
            v = getattr(self, name)
            if v > bound:
                msg = (f'wall config field {name!r} is {v!r} m, more than {bound!r} m ({what}); '
                       'sizes are in metres, not millimetres')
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
        types = {f.name: f.type for f in fields(cls)}
        values = dict(values)
        for name, v in values.items():
            if name == 'single_line' and isinstance(v, bool):
                values[name] = 'on' if v else 'off'       # YAML 1.1 reads on / off as booleans
            elif types[name] in ('float', float) and isinstance(v, str):
                try:
                    values[name] = float(v)                # YAML 1.1 reads 1e-3 as a string
                except ValueError:
                    pass                                   # validate names the field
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


def paper_strength(hist: np.ndarray) -> int:
    """The strength of the sheet: the drawing's dominant tone (line work is thin, so most
    pixels are paper: white, tinted, or the grey "unknown" of a robot-made map)."""
    return int(np.argmax(hist))


def _paper_floor(hist: np.ndarray, config: WallConfig) -> int:
    """The uint8 strength from which a pixel is ink at all: ``min_ink`` above the sheet."""
    band = int(math.ceil(config.min_ink * 255.0))
    paper = paper_strength(hist)
    return paper + band if paper >= band else band


def ink_threshold(strength: np.ndarray, config: WallConfig) -> int:
    """The uint8 strength at and above which a pixel is line work (256: none is).

    Paper is whatever is within ``min_ink`` of the dominant tone or below ``min_ink``: on a
    tinted sheet, or a robot-made map that is mostly grey "unknown", the sheet is not ink
    however little ink there is (normalising by the ink's 99th percentile alone would, when
    the ink is under 1 % of the rest, make the tint the ink). A drawing whose dominant tone is
    dark (light lines on a dark page) thus has no line work.
    """
    hist = cv2.calcHist([strength], [0], None, [256], [0, 256]).reshape(-1).astype(np.float64)
    floor = _paper_floor(hist, config)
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


def _pale_fills(strength: np.ndarray, threshold: int, res: float, config: WallConfig
                ) -> np.ndarray:
    """Areas filled in a tone paler than ``threshold`` whose shape is a wall's (poché).

    Drawings often fill their walls grey while the text and symbols are black: the threshold,
    set by the strongest ink, then falls between the two and the walls would be paper. Ink of
    any tone above the sheet that stays solid under the opening that keeps walls (at least the
    opening kernel thick, so no halo of a stroke, scanner speckle or thin grey line) and is no
    wider than the thickest wall (areas wider than that, a room or a floor tinted grey, are
    left out) in pieces at least ``min_pair_length`` long is line work too.
    """
    empty = np.zeros(strength.shape, dtype=bool)
    hist = cv2.calcHist([strength], [0], None, [256], [0, 256]).reshape(-1)
    floor = _paper_floor(hist, config)
    k = _px(config.opening_fraction * config.min_wall_thickness, res, 2)
    # Too few pale pixels for one short wall: nothing to look for.
    if floor >= threshold or float(hist[floor:threshold].sum()) < k * _px(
            config.min_wall_length, res):
        return empty
    # A fill stands out from the paper right beside it (the darkest tone a wall thickness
    # away); uneven light or a scan's shading changes the sheet's tone only gradually.
    wide_k = _square(int(math.ceil(config.max_wall_thickness / res)) + 2)
    # Averaged over the opening kernel, noise (speckle, JPEG blocks) flattens, a fill does not.
    # Only the pale pixels are looked at: a black stroke's halo is not a fill.
    smooth = cv2.blur(strength, (k, k))
    beside = cv2.erode(smooth, _square(2 * wide_k.shape[0] + 1))
    contrast = 2 * (floor - paper_strength(hist))
    toned = (cv2.subtract(smooth, beside) >= contrast).view(np.uint8)
    toned &= ((strength >= floor) & (strength < threshold)).view(np.uint8)
    solid = cv2.morphologyEx(toned, cv2.MORPH_OPEN, _square(k))
    if not solid.any():
        return empty
    wide = cv2.morphologyEx(solid, cv2.MORPH_OPEN, wide_k)
    walls = cv2.subtract(solid, wide)
    walls = cv2.morphologyEx(walls, cv2.MORPH_OPEN, _square(k))   # slivers along tinted areas
    if not walls.any():
        return empty
    # The averaging shaved the fill's edges: grow it back over its own tone.
    pale = (strength >= floor) & (strength < threshold)
    walls = _reconstruct(walls.view(bool), pale, k)
    # Filled walls are as thick as a wall over most of their area and join into long pieces
    # (across the strokes drawn over them: a door leaf, a window line); a blurred or faded
    # stroke is thinner, and its pale dashes are short.
    # (somewhere the whole square of a wall's thickness is of the fill's tone; the square a
    # pixel less than the thinnest wall, for anti-aliased edges).
    square = _square(_px(config.min_wall_thickness, res, 2) - 1)
    core = cv2.erode(cv2.blur(strength, (3, 3)), square)
    thick = cv2.dilate((cv2.subtract(core, beside) >= contrast).view(np.uint8), square)
    thick = thick.view(bool) & walls
    bridge = cv2.dilate(walls.view(np.uint8), _square(
        2 * _px(0.5 * config.min_wall_thickness, res) + 1))
    n, labels, stats, _ = cv2.connectedComponentsWithStats(bridge, connectivity=8)
    longest = np.maximum(stats[:, cv2.CC_STAT_WIDTH], stats[:, cv2.CC_STAT_HEIGHT])
    keep = longest >= max(config.min_pair_length, config.min_wall_length) / res
    # Mostly thick: strokes pass the test only where they cross or end in an arrowhead.
    area = np.bincount(labels[walls], minlength=n)
    keep &= 2 * np.bincount(labels[thick], minlength=n) >= area
    keep[0] = False
    return keep[labels] & walls


def binarise(rgb: np.ndarray, config: WallConfig, res: float | None = None) -> np.ndarray:
    """Bool mask of inked pixels (True = line work), robust to pale and coloured drawings.

    With the drawing's resolution ``res`` (metres per pixel), walls filled in a paler tone
    than the strongest ink are line work too (:func:`_pale_fills`).
    """
    s = ink_strength(rgb)
    t = ink_threshold(s, config)
    ink = s >= t
    if res is not None and t < 256:
        ink |= _pale_fills(s, t, res, config)
    return ink


def _px(metres: float, res: float, minimum: int = 1) -> int:
    return max(minimum, int(round(metres / res)))


def _square(n: int) -> np.ndarray:
    """An odd-sided square kernel (even kernels shift OpenCV's opening by a pixel)."""
    n = max(1, n) | 1
    return np.ones((n, n), dtype=np.uint8)


def _opening(u8: np.ndarray, n: int) -> np.ndarray:
    """Opening by an n x n square, n odd or even (an even kernel's erosion and dilation
    anchored at mirrored corners, so nothing shifts)."""
    if n % 2:
        return cv2.morphologyEx(u8, cv2.MORPH_OPEN, _square(n))
    k = np.ones((n, n), np.uint8)
    a = n // 2
    return cv2.dilate(cv2.erode(u8, k, anchor=(a - 1, a - 1)), k, anchor=(a, a))


def _line_kernel(size: tuple[int, int]) -> np.ndarray:
    """A kernel of (columns, rows) = ``size``, each side made odd."""
    return np.ones(tuple(v | 1 for v in size[::-1]), np.uint8)


def _enclosed_paper(ink: np.ndarray, res: float, cfg: WallConfig
                    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray,
                               np.ndarray] | None:
    """(labels of the paper regions; each region's width, common width and area in pixels;
    whether it can be the inside of an outlined wall at all), or None without paper.

    A region's width is twice the largest distance of its paper from a stroke; its common
    width is the width it keeps along at least ``min_pair_length`` of its middle line (the
    corners and junctions of a wall's hollow are wider than the wall). Label 0 (ink), the
    paper round the drawing and gaps against a wall already drawn solid (between it and a
    dimension line, a door leaf or a cupboard) cannot be a wall's inside.
    """
    paper = (~ink).astype(np.uint8)
    n, labels = cv2.connectedComponents(paper, connectivity=4)
    if n <= 1:
        return None
    dist = cv2.distanceTransform(paper, cv2.DIST_L2, 3)
    maxd = np.zeros(n, dtype=np.float64)
    np.maximum.at(maxd, labels.ravel(), dist.ravel())
    area = np.bincount(labels.ravel(), minlength=n).astype(np.float64)
    # The middle line: paper at least as far from the strokes as its neighbours.
    ridge = (dist > 0) & (dist >= cv2.dilate(dist, _square(3)) - 1e-3)
    lab, d = labels[ridge], dist[ridge]
    order = np.lexsort((-d, lab))
    lab, d = lab[order], d[order]
    count = np.bincount(lab, minlength=n)
    has = count > 0
    pick = np.searchsorted(lab, np.arange(n)) + np.minimum(count, _px(cfg.min_pair_length, res))
    common = np.zeros(n, dtype=np.float64)
    common[has] = d[pick[has] - 1]
    ok = np.ones(n, dtype=bool)
    # A wall drawn solid is at least min_wall_thickness thick: heavier outline strokes (a
    # 0.6 mm pen at 1:100 draws 0.06 m) are strokes, not walls.
    thick = _opening(ink.view(np.uint8), _px(cfg.min_wall_thickness, res, 2))
    # Solid ink shorter than a wall (where the strokes of a letter cross, a letter written
    # over an outline at a coarse resolution) is no wall drawn solid.
    thick = _drop_short(thick.view(bool), res, cfg).view(np.uint8)
    if thick.any():
        # A region along a solid wall (a gap between it and a dimension line) has it along a
        # good share of its edge; the hollow of an outline the solid partitions join touches
        # them only where they meet it.
        touch = cv2.dilate(thick, _square(3)).view(bool) & ~ink
        edge = cv2.dilate(ink.view(np.uint8), _square(3)).view(bool) & ~ink
        along = np.bincount(labels[touch], minlength=n)
        ok &= along < SOLID_EDGE_SHARE * np.maximum(np.bincount(labels[edge], minlength=n), 1)
    ok[0] = False                                     # label 0 is ink
    border = np.concatenate([labels[0], labels[-1], labels[:, 0], labels[:, -1]])
    ok[border] = False                                # the paper around the drawing
    return labels, 2.0 * maxd + 1.0, 2.0 * common + 1.0, area, ok


def _one_width(width: np.ndarray, common: np.ndarray) -> np.ndarray:
    """Regions as wide as their common width but at corners and junctions (pixels)."""
    return width <= CORNER_WIDENING * common + 3.0


def _long_hollow(among: np.ndarray, labels: np.ndarray, width: np.ndarray,
                 common: np.ndarray, area: np.ndarray, res: float, cfg: WallConfig
                 ) -> np.ndarray:
    """The regions of ``among`` long and thin like the hollow of a building's outlined walls:
    of one width but at corners and junctions, many times longer than wide, several metres
    long, and round the rooms (its convex hull at least :data:`HOLLOW_SPREAD` times its own
    area, though a doorway cuts the ring; a strip between a sheet's frame and a dimension
    line, or between the rows of a title block, holds nothing)."""
    out = (among & _one_width(width, common)
           & (area >= HOLLOW_ELONGATION * common * common)
           & (area / np.maximum(common, 1.0) * res >= 4.0 * cfg.min_pair_length))
    out[0] = False
    for i in np.flatnonzero(out):
        points = cv2.findNonZero((labels == i).view(np.uint8))
        out[i] = cv2.contourArea(cv2.convexHull(points)) >= HOLLOW_SPREAD * area[i]
    return out


def _fill_enclosed_thin(ink: np.ndarray, res: float, cfg: WallConfig) -> np.ndarray:
    """Paper regions enclosed by ink and nowhere wider than the thickest wall (but at the
    corners and junctions of a long wall's hollow)."""
    found = _enclosed_paper(ink, res, cfg)
    if found is None:
        return np.zeros(ink.shape, dtype=bool)
    labels, width, common, area, ok = found
    # Paper farther than half a max wall thickness from every stroke is not inside a wall.
    top = cfg.max_wall_thickness / res + 3.0
    # The corners and junctions of a wall's hollow are wider than the wall.
    wide = ok & (width > top)
    corners = wide & (common <= top) & _one_width(width, common)
    ok &= ~wide | corners
    width = np.where(corners, common, width)
    # What is left is thin. Keep the long ones (the inside of an outlined wall) and the small
    # cells of a hatching; a compact pocket (between a door leaf, its arc and a dimension line)
    # is not a wall.
    hatch_cell = width <= cfg.min_wall_thickness / res
    long_thin = area >= 2.0 * width * width
    ok &= hatch_cell | long_thin
    return ok[labels]


def outlined_thickness(ink: np.ndarray, res: float, cfg: WallConfig) -> float:
    """Metres: the thickest wall drawn as an outline, when thicker than ``max_wall_thickness``
    (up to :data:`MAX_AUTO_THICKNESS`), else 0.

    The hollow of an outlined wall is a paper region enclosed by strokes, as wide as the wall
    and many times longer (a building's outline: tens of metres; the hollows of the walls
    that join it make one region with it). A thick masonry outer wall drawn so is wider than
    the thin partitions ``max_wall_thickness`` is set for, and without this its hollow (and
    every hollow joined to it) would be left unfilled. Rooms and corridors are wider or far
    less elongated, and strips between parallel lines (a frame and a dimension line) do not
    spread round rooms.
    """
    found = _enclosed_paper(ink, res, cfg)
    if found is None:
        return 0.0
    labels, width, common, area, ok = found
    metres = common * res
    thicker = ok & (metres > cfg.max_wall_thickness) & (metres <= MAX_AUTO_THICKNESS)
    wall = _long_hollow(thicker, labels, width, common, area, res, cfg)
    return float(metres[wall].max()) if wall.any() else 0.0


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
    # No run of paper is longer than the picture: kernels (and the padding) past its size
    # change nothing but the memory taken.
    size = max(ink.shape) + 2
    hi = min(int(math.ceil(cfg.max_wall_thickness / res)) + 2, size)
    run = min(_px(cfg.min_wall_length, res, 3), size)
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
        wide = cv2.morphologyEx(u8, cv2.MORPH_CLOSE, _line_kernel(across))
        thin = cv2.morphologyEx(u8, cv2.MORPH_CLOSE, _line_kernel(lo_k))
        cand = cv2.subtract(wide, thin)
        cand = cv2.morphologyEx(cand, cv2.MORPH_OPEN, _line_kernel(along))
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


def _reject_wide(fill: np.ndarray, ink: np.ndarray, res: float, cfg: WallConfig,
                 edge: bool = False) -> np.ndarray:
    """Drop filled regions that, with the strokes, make areas wider than any wall (with
    ``edge``, also those that only run along the edge of such an area)."""
    if not fill.any():
        return fill
    solid = (fill | ink).astype(np.uint8)
    k = _px(1.4 * cfg.max_wall_thickness, res, 3)
    core = cv2.erode(solid, _square(k))
    if not core.any():
        return fill
    n, labels = cv2.connectedComponents(fill.astype(np.uint8), connectivity=8)
    near_core = cv2.dilate(core, _square(k + 2 if edge else 3)).astype(bool)
    bad = np.zeros(n, dtype=bool)
    bad[np.unique(labels[near_core & fill])] = True
    bad[0] = True
    return ~bad[labels]


def _drop_text(ink: np.ndarray, res: float, cfg: WallConfig) -> np.ndarray:
    """Remove small isolated ink components (letters, digits, symbols), keep solid ones."""
    n, labels, stats, _ = cv2.connectedComponentsWithStats(ink.astype(np.uint8), connectivity=8)
    size = cfg.max_text_size / res
    w, h = stats[:, cv2.CC_STAT_WIDTH], stats[:, cv2.CC_STAT_HEIGHT]
    area = stats[:, cv2.CC_STAT_AREA]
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
    the peak it climbs to on the smoothed circular histogram. Ink of little chroma (the spread
    of its channels: black, grey, and dark pixels whose hue is noise) is one more layer,
    :data:`NEUTRAL`. Chroma, not HSV saturation: saturation is chroma over brightness, so a
    dark pixel a few levels off grey (JPEG artefacts, black lines on yellowed paper) would
    count as a strong colour and split black line work into false colour layers.
    """
    idx = np.flatnonzero(ink)
    if rgb.ndim != 3 or idx.size == 0:
        return idx, np.full(idx.size, NEUTRAL, np.int16)
    px = rgb.reshape(-1, 3)[idx].reshape(-1, 1, 3)
    hue = cv2.cvtColor(px, cv2.COLOR_RGB2HSV).reshape(-1, 3)[:, 0].astype(np.int64)
    flat = px.reshape(-1, 3)
    chroma = flat.max(axis=1).astype(np.int16) - flat.min(axis=1)
    coloured = chroma >= MIN_CHROMA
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


def _heal_crossings(mask: np.ndarray, res: float, cfg: WallConfig) -> np.ndarray:
    """``mask`` with short breaks in its horizontal and vertical strokes closed.

    Where a line of another layer crosses a stroke, the crossing pixels carry the other
    colour, so one layer alone shows its strokes broken there (by about a stroke's width).
    """
    n = _px(0.5 * cfg.min_wall_thickness, res, 2) | 1
    u8 = mask.view(np.uint8)
    rows = cv2.morphologyEx(u8, cv2.MORPH_CLOSE, np.ones((1, n), np.uint8))
    cols = cv2.morphologyEx(u8, cv2.MORPH_CLOSE, np.ones((n, 1), np.uint8))
    return (rows | cols).view(bool)


def _layer_score(cover: np.ndarray, res: float, cfg: WallConfig) -> float:
    """Square metres of joined double-line wall drawn by one ink layer.

    Pairs of thin parallel strokes at wall spacing over ``min_pair_length`` are filled
    (areas wider than any wall, as stair flights and tiles make, are not); the score is the
    fill of the pieces that meet a piece of the other orientation, counted twice in the
    orientation that has less of it. Walls meet walls at T and L junctions and run both ways;
    windows, railings and furniture edges mostly run alone or one way.
    """
    long_pairs = replace(cfg, min_wall_length=max(cfg.min_pair_length, cfg.min_wall_length))
    cover = _heal_crossings(cover, res, cfg)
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
    # A building's outline and partitions run both ways; a layer of mostly one orientation
    # (a façade's windows, a stair core's shaft sides) scores only what the other matches.
    kept = good[labels]
    rows = np.count_nonzero(kept & across_rows)
    cols = np.count_nonzero(kept & across_cols)
    return 2.0 * float(min(rows, cols)) * res * res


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
    # Score on whole blocks of pixels: a block is a layer's ink when a fifth of it is.
    step = max(1, int(SCORE_RESOLUTION / res))
    sw, sh = -(-w // step), -(-h // step)
    rows, cols = np.divmod(idx, w)
    cell = (rows // step) * sw + cols // step
    need = max(1, (step * step) // 5)
    scores: dict[int, float] = {}
    for v in big:
        count = np.bincount(cell[layer == v], minlength=sw * sh)
        cover = (count >= need).reshape(sh, sw)
        scores[v] = _layer_score(cover, res * step, cfg)
    best = max(scores.values())
    if best <= 0.0:
        return ink, scores
    keep = np.array([v for v, s in scores.items() if s >= cfg.layer_keep_fraction * best])
    sel = np.zeros(h * w, bool)
    sel[idx[np.isin(layer, keep)]] = True
    out = np.zeros(ink.shape, bool)
    # Give the kept strokes back the pixels where other layers' lines cross them.
    out[box] = _heal_crossings(sel.reshape(h, w), res, cfg) & ink[box]
    return out, scores


# --- single-line drawings -----------------------------------------------------------------

def _segment_pieces(seg: np.ndarray, thin: np.ndarray, solid: np.ndarray, gap: int,
                    min_len: float) -> list[tuple[float, float, float, float]]:
    """Pieces of one straight segment that follow drawn line work.

    The segment is sampled every pixel; a sample is drawn when a thin stroke lies within a
    pixel of it, or when it passes behind solid ink (furniture drawn against a wall hides the
    wall's line). It is cut wherever it crosses more than ``gap`` pixels of paper (a doorway
    stays open); pieces shorter than ``min_len`` pixels or running almost only behind solid
    ink (the edge of a box: under a fifth on thin strokes) are dropped.
    """
    x0, y0, x1, y1 = (float(v) for v in seg)
    n = int(math.ceil(math.hypot(x1 - x0, y1 - y0))) + 1
    t = np.linspace(0.0, 1.0, n)
    xs = np.clip(np.rint(x0 + t * (x1 - x0)).astype(np.intp), 0, thin.shape[1] - 1)
    ys = np.clip(np.rint(y0 + t * (y1 - y0)).astype(np.intp), 0, thin.shape[0] - 1)
    on_thin = thin[ys, xs]
    drawn = on_thin | solid[ys, xs]
    out = []
    # Runs of drawn samples, bridged over paper gaps up to ``gap`` samples.
    idx = np.flatnonzero(drawn)
    if idx.size == 0:
        return out
    cuts = np.flatnonzero(np.diff(idx) > gap + 1)
    starts = np.concatenate([[idx[0]], idx[cuts + 1]])
    ends = np.concatenate([idx[cuts], [idx[-1]]])
    for a, b in zip(starts, ends):
        if b - a + 1 < min_len or on_thin[a:b + 1].mean() < 0.2:
            continue
        out.append((x0 + t[a] * (x1 - x0), y0 + t[a] * (y1 - y0),
                    x0 + t[b] * (x1 - x0), y0 + t[b] * (y1 - y0)))
    return out


def _has_arrowhead(lines: np.ndarray, pieces: np.ndarray, x: float, y: float, res: float,
                   cfg: WallConfig, other: tuple[float, float] | None = None) -> bool:
    """True when a line ending at (x, y) ends in an arrowhead or tick.

    An arrowhead or an architectural tick is line work off the line within a short radius of
    its end. Line work along any straight piece is not: neither the line itself (Hough finds a
    stroke more than once) nor another wall meeting it at a junction. With the line's
    ``other`` end given, the line work must lie on both sides of the line, as an arrowhead's
    barbs and a tick do: a wall turning a corner into a stub shorter than a wall piece (a
    window or a doorway next to the corner) has it on one side only.
    """
    r = _px(0.5 * cfg.max_text_size, res, 3)
    h, w = lines.shape
    xa, xb = max(0, int(x) - r), min(w, int(x) + r + 1)
    ya, yb = max(0, int(y) - r), min(h, int(y) + r + 1)
    if xa >= xb or ya >= yb:
        return False
    along = np.zeros((yb - ya, xb - xa), np.uint8)
    # Only pieces whose box comes near the end can pass through the window.
    near_box = ((np.minimum(pieces[:, 0], pieces[:, 2]) <= xb + 2)
                & (np.maximum(pieces[:, 0], pieces[:, 2]) >= xa - 2)
                & (np.minimum(pieces[:, 1], pieces[:, 3]) <= yb + 2)
                & (np.maximum(pieces[:, 1], pieces[:, 3]) >= ya - 2))
    for x0, y0, x1, y1 in pieces[near_box]:
        cv2.line(along, (round(x0) - xa, round(y0) - ya), (round(x1) - xa, round(y1) - ya), 1, 5)
    yy, xx = np.mgrid[ya:yb, xa:xb]
    near = (xx - x) ** 2 + (yy - y) ** 2 <= r * r
    extra = lines[ya:yb, xa:xb] & ~along.view(bool) & near
    if int(np.count_nonzero(extra)) < r // 2:
        return False
    if other is None:
        return True
    side = (other[0] - x) * (yy - y) - (other[1] - y) * (xx - x)
    return bool(min(np.count_nonzero(extra & (side > 0)),
                    np.count_nonzero(extra & (side < 0))) >= max(1, r // 4))


def _collinear_across(piece: tuple[float, float, float, float],
                      kept: list[tuple[float, float, float, float]], reach: float,
                      tol: float) -> bool:
    """True when ``piece`` continues one of ``kept`` along the same line across a gap of at
    most ``reach`` pixels (a doorway or a window cut in one wall)."""
    x0, y0, x1, y1 = piece
    length = math.hypot(x1 - x0, y1 - y0)
    if length == 0.0 or not kept:
        return False
    ux, uy = (x1 - x0) / length, (y1 - y0) / length
    k = np.asarray(kept, dtype=np.float64).reshape(-1, 4)
    kl = np.hypot(k[:, 2] - k[:, 0], k[:, 3] - k[:, 1])
    ok = kl > 0
    # Parallel (within about 3 degrees) and on the same line (both ends within tol of it).
    cross = np.abs(ux * (k[:, 3] - k[:, 1]) - uy * (k[:, 2] - k[:, 0]))
    ok &= cross <= 0.05 * np.maximum(kl, 1e-9)
    for c in (0, 2):
        ok &= np.abs(ux * (k[:, c + 1] - y0) - uy * (k[:, c] - x0)) <= tol
    # Positions along the piece's line: the piece spans 0..length; the gap between the two
    # spans is what the opening would be.
    t0 = ux * (k[:, 0] - x0) + uy * (k[:, 1] - y0)
    t1 = ux * (k[:, 2] - x0) + uy * (k[:, 3] - y0)
    lo, hi = np.minimum(t0, t1), np.maximum(t0, t1)
    gap = np.maximum(lo - length, -hi)
    ok &= (gap >= -tol) & (gap <= reach)
    return bool(ok.any())


def _single_line_pieces(ink: np.ndarray, res: float, cfg: WallConfig
                        ) -> tuple[list[tuple[float, float, float, float]], float, np.ndarray]:
    """(the wall lines of a single-line drawing, the length in metres of its largest wall
    network, the solid ink as uint8): see :func:`single_line_walls`."""
    k = _px(cfg.opening_fraction * cfg.min_wall_thickness, res, 2)
    solid = cv2.morphologyEx(ink.view(np.uint8), cv2.MORPH_OPEN, _square(k))
    solid_near = cv2.dilate(solid, _square(3)).view(bool)
    thin = ink & ~solid_near
    thin_near = cv2.dilate(thin.view(np.uint8), _square(5)).view(bool)
    min_len = cfg.min_pair_length / res
    segs = cv2.HoughLinesP(thin.view(np.uint8), 1, math.pi / 360, _px(0.5 * cfg.min_pair_length,
                           res), minLineLength=min_len, maxLineGap=_px(cfg.min_pair_length, res))
    if segs is None:
        return [], 0.0, solid
    gap = _px(0.5 * cfg.min_wall_thickness, res, 2)
    pieces = [p for s in segs.reshape(-1, 4)
              for p in _segment_pieces(s, thin_near, solid_near.view(bool), gap, min_len)]
    walls = []
    ends = np.asarray(pieces, dtype=np.float64).reshape(-1, 4)
    for x0, y0, x1, y1 in pieces:
        if (_has_arrowhead(thin, ends, x0, y0, res, cfg, (x1, y1))
                or _has_arrowhead(thin, ends, x1, y1, res, cfg, (x0, y0))):
            continue
        walls.append((x0, y0, x1, y1, math.hypot(x1 - x0, y1 - y0)))
    net = np.zeros(ink.shape, np.uint8)
    for x0, y0, x1, y1, _ in walls:
        cv2.line(net, (round(x0), round(y0)), (round(x1), round(y1)), 1, 3)
    n, labels = cv2.connectedComponents(net, connectivity=8)
    if n <= 1:
        return [], 0.0, solid
    ids = [int(labels[round((y0 + y1) / 2), round((x0 + x1) / 2)]) for x0, y0, x1, y1, _ in walls]
    total = np.zeros(n)
    for i, (*_, length) in zip(ids, walls):
        total[i] += length
    total[0] = 0.0
    # Walls join into one network; a piece standing apart must be long on its own, or carry
    # on a kept wall's line across a doorway or window (doorways cut the walls of a plan into
    # networks of their own: a whole room's walls can hang together only across them).
    keep = total >= 0.5 * total.max()
    keep[0] = False
    reach = MAX_OPENING / res
    tol = max(2.0, 0.5 * cfg.single_line_thickness / res)
    while True:
        kept = [w[:4] for i, w in zip(ids, walls) if keep[i]]
        more = {i for i, w in zip(ids, walls)
                if not keep[i] and _collinear_across(w[:4], kept, reach, tol)}
        if not more:
            break
        keep[list(more)] = True
    lines = [w[:4] for i, w in zip(ids, walls) if keep[i]]
    return lines, float(total.max()) * res, solid


def single_line_walls(ink: np.ndarray, res: float, cfg: WallConfig) -> np.ndarray:
    """Walls of a drawing that draws them as single strokes (hand-drawn plans, sketches).

    Long straight thin strokes (Hough segments of at least ``min_pair_length``, following the
    line work and passing behind furniture drawn against them, cut at doorways) are walls,
    except dimension lines (an arrowhead or tick at an end) and pieces that join no wall
    network (a furniture outline standing in a room) and do not carry on a wall's line across
    an opening up to ``MAX_OPENING`` wide. A thin sheet frame round the drawing (and the title
    block joined to it) is not a wall when what it holds has a wall network of its own (at
    least a quarter of the frame's perimeter long: a building's closed outer wall that all
    walls join stays). Solid ink is kept only where it is elongated like a wall (long side >=
    ``min_pair_length``, short side <= the thickest wall): boxes are furniture. Kept lines are
    drawn ``single_line_thickness`` thick.
    """
    ink = _drop_text(ink, res, cfg)
    lines, _, solid = _single_line_pieces(ink, res, cfg)
    frame = _frame_strokes(ink)
    if frame is not None:
        inside = ink & ~frame
        _, _, (_, _, w, h) = enclosing_rectangle(ink)
        in_lines, best, in_solid = _single_line_pieces(inside, res, cfg)
        if best >= 0.25 * 2.0 * (w + h) * res:
            lines, solid = in_lines, in_solid
    out = np.zeros(ink.shape, np.uint8)
    thick = _px(cfg.single_line_thickness, res)
    for x0, y0, x1, y1 in lines:
        cv2.line(out, (round(x0), round(y0)), (round(x1), round(y1)), 1, thick)
    min_len = cfg.min_pair_length / res
    n, labels, stats, _ = cv2.connectedComponentsWithStats(solid, connectivity=8)
    long_side = np.maximum(stats[:, cv2.CC_STAT_WIDTH], stats[:, cv2.CC_STAT_HEIGHT])
    short_side = np.minimum(stats[:, cv2.CC_STAT_WIDTH], stats[:, cv2.CC_STAT_HEIGHT])
    elongated = (long_side >= min_len) & (short_side <= cfg.max_wall_thickness / res)
    elongated[0] = False
    return out.view(bool) | elongated[labels]


def _double_line_walls(ink: np.ndarray, res: float, config: WallConfig) -> np.ndarray:
    """Steps 2 to 5 of the ``extracted`` pipeline: filled, hatched and double-line walls."""
    solid = ink.copy()
    if config.fill_outlines:
        # Enclosed hollows first: a stroke parallel to an outline (a dimension line under the
        # building) pairs with it into a strip that, with the outline's hollow, is wider than
        # a wall; only the strip is dropped then, not the hollow.
        enclosed = _reject_wide(_fill_enclosed_thin(ink, res, config) & ~ink, ink, res, config)
        # Pairs that make a wide area are dropped, then those left along one (the strip).
        pairs = _reject_wide(_fill_parallel_pairs(ink, res, config) & ~ink & ~enclosed,
                             ink | enclosed, res, config)
        solid |= enclosed | _reject_wide(pairs, ink | enclosed, res, config, edge=True)
    k = _px(config.opening_fraction * config.min_wall_thickness, res, 2)
    seeds = cv2.morphologyEx(solid.astype(np.uint8), cv2.MORPH_OPEN, _square(k)).astype(bool)
    walls = _reconstruct(seeds, solid, k)
    return _drop_short(walls, res, config)


def _wall_length(walls: np.ndarray, res: float, cfg: WallConfig) -> float:
    """Metres of wall in a mask.

    A straight piece (no wider than the thickest wall, 2.5 times longer than wide) counts its
    long side; a sparse network (less than half its box) its area over a middle wall
    thickness; a compact blob (a box, a pillar) nothing.
    """
    _, _, stats, _ = cv2.connectedComponentsWithStats(walls.view(np.uint8), connectivity=8)
    bw = stats[1:, cv2.CC_STAT_WIDTH].astype(np.float64)
    bh = stats[1:, cv2.CC_STAT_HEIGHT].astype(np.float64)
    area = stats[1:, cv2.CC_STAT_AREA].astype(np.float64)
    long_side, short_side = np.maximum(bw, bh), np.minimum(bw, bh)
    straight = (short_side <= cfg.max_wall_thickness / res) & (long_side >= 2.5 * short_side)
    network = ~straight & (area < 0.5 * bw * bh)
    mid = 0.5 * (cfg.min_wall_thickness + cfg.max_wall_thickness) / res
    return float(long_side[straight].sum() + area[network].sum() / mid) * res


def _loose_line_length(ink: np.ndarray, walls: np.ndarray, res: float, cfg: WallConfig
                       ) -> float:
    """Metres of long straight thin strokes that no double-line or solid wall accounts for."""
    k = _px(cfg.opening_fraction * cfg.min_wall_thickness, res, 2)
    solid = cv2.morphologyEx(ink.view(np.uint8), cv2.MORPH_OPEN, _square(k))
    loose = _drop_text(ink & ~solid.view(bool), res, cfg).view(np.uint8)
    covered = walls.view(np.uint8) | solid
    step = max(1, int(SCORE_RESOLUTION / res))
    if step > 1:                       # a coarser raster is enough to measure lengths
        h, w = ink.shape
        size = (-(-w // step), -(-h // step))
        loose = cv2.resize(cv2.multiply(loose, 255), size, interpolation=cv2.INTER_AREA)
        loose = (loose >= 51).view(np.uint8)
        covered = cv2.resize(covered, size, interpolation=cv2.INTER_NEAREST) | cv2.resize(
            cv2.multiply(covered, 255), size, interpolation=cv2.INTER_AREA)
        covered = (covered > 0).view(np.uint8)
    sres = res * step
    covered = cv2.dilate(covered, _square(2 * _px(cfg.max_wall_thickness, sres) + 1))
    loose = cv2.bitwise_and(loose, cv2.bitwise_not(covered * 255) // 255)
    segs = cv2.HoughLinesP(loose, 1, math.pi / 360, _px(0.5 * cfg.min_pair_length, sres),
                           minLineLength=cfg.min_pair_length / sres, maxLineGap=2)
    if segs is None:
        return 0.0
    # Hough finds each stroke more than once: count the stroke pixels its segments cover.
    drawn = np.zeros(loose.shape, np.uint8)
    for x0, y0, x1, y1 in segs.reshape(-1, 4):
        cv2.line(drawn, (int(x0), int(y0)), (int(x1), int(y1)), 1, 1)
    return float(np.count_nonzero(drawn & loose)) * sres


def enclosing_rectangle(mask: np.ndarray) -> tuple[np.ndarray, np.ndarray,
                                                   tuple[int, int, int, int]] | None:
    """A rectangle drawn round everything else in ``mask`` (a sheet frame), or None.

    The piece with the largest box counts when that box holds every other True pixel strictly
    inside and the piece's outer contour fills at least 90 % of it. Returns the piece, its
    filled outer contour and its box (x, y, w, h).
    """
    n, labels, stats, _ = cv2.connectedComponentsWithStats(mask.astype(np.uint8), connectivity=8)
    if n <= 2:
        return None
    c = 1 + int(np.argmax(stats[1:, cv2.CC_STAT_WIDTH] * stats[1:, cv2.CC_STAT_HEIGHT]))
    x, y = int(stats[c, cv2.CC_STAT_LEFT]), int(stats[c, cv2.CC_STAT_TOP])
    w, h = int(stats[c, cv2.CC_STAT_WIDTH]), int(stats[c, cv2.CC_STAT_HEIGHT])
    piece = labels == c
    rows, cols = np.nonzero(mask & ~piece)
    if not (x < cols.min() and cols.max() < x + w - 1 and y < rows.min()
            and rows.max() < y + h - 1):
        return None
    contours, _ = cv2.findContours(piece.view(np.uint8), cv2.RETR_EXTERNAL,
                                   cv2.CHAIN_APPROX_SIMPLE)
    outer = np.zeros(mask.shape, np.uint8)
    cv2.drawContours(outer, contours, -1, 1, -1)
    if np.count_nonzero(outer) < 0.9 * w * h:
        return None
    return piece, outer.view(bool), (x, y, w, h)


def _frame_strokes(ink: np.ndarray) -> np.ndarray | None:
    """The strokes of a thin sheet frame round the drawing (:func:`enclosing_rectangle` whose
    ink is under a tenth of its box; a title block joined to it counts), or None."""
    found = enclosing_rectangle(ink)
    if found is None:
        return None
    frame, _, (_, _, w, h) = found
    return frame if np.count_nonzero(frame) <= 0.1 * w * h else None


def extract_walls_from_ink(ink: np.ndarray, res: float, config: WallConfig) -> np.ndarray:
    """The ``extracted`` pipeline on a binary drawing at ``res`` metres per pixel.

    Walls drawn filled, hatched or as double lines come first. With ``single_line='auto'`` a
    drawing whose long straight strokes are mostly not accounted for by such walls (more
    metres of loose long strokes than of walls) draws its walls as single strokes, and
    :func:`single_line_walls` takes over.
    """
    ink = _drop_text(ink, res, config)
    if config.single_line == 'on':
        return single_line_walls(ink, res, config)
    if config.fill_outlines:
        thickest = outlined_thickness(ink, res, config)
        if thickest > 0.0:
            # The strokes of the outline are part of the wall.
            config = replace(config, max_wall_thickness=thickest + 2.0 * res)
    walls = _double_line_walls(ink, res, config)
    if config.single_line != 'auto':
        return walls
    # A thin sheet frame round walls drawn solid or as double lines is long loose line work,
    # but no evidence that the walls are single strokes: it is left out of the choice (taken
    # in, a frame round a small building outweighed the building and only the frame was kept).
    judged = ink
    frame = _frame_strokes(ink) if walls.any() else None
    if frame is not None and (walls & ~frame).any():
        judged = ink & ~frame
    if _loose_line_length(judged, walls, res, config) > _wall_length(walls, res, config):
        return single_line_walls(ink, res, config)
    if not _draws_double_lines(ink, res, config):
        # No joined double-line walls anywhere: what the outline fill found between strokes
        # is furniture, corridors and parallel single walls, not walls drawn as two lines, and
        # counting it made the choice hang on a hair (a half-pixel shift of a single-line
        # blueprint flipped it). Only solid walls can outweigh the loose strokes then.
        # The single-stroke reading must then also find more wall than the outline one (a
        # drawing of solid and outlined walls has no long loose strokes that make a network).
        solid = _double_line_walls(ink, res, replace(config, fill_outlines=False))
        if _loose_line_length(judged, solid, res, config) > _wall_length(solid, res, config):
            single = single_line_walls(ink, res, config)
            if _wall_length(single, res, config) > _wall_length(walls, res, config):
                return single
    return walls


def _draws_double_lines(ink: np.ndarray, res: float, cfg: WallConfig) -> bool:
    """True when the drawing has joined double-line walls (:func:`_layer_score` > 0)."""
    step = max(1, int(SCORE_RESOLUTION / res))
    u8 = ink.view(np.uint8)
    if step > 1:
        h, w = ink.shape
        cover = cv2.resize(cv2.multiply(u8, 255), (-(-w // step), -(-h // step)),
                           interpolation=cv2.INTER_AREA) >= 51
    else:
        cover = ink
    return _layer_score(cover, res * step, cfg) > 0.0


def plan_wall_config(plan: FloorPlan, overrides: dict[str, object] | None = None) -> WallConfig:
    """WallConfig from the plan YAML's optional ``walls:`` section, then ``overrides``
    (ConfigError naming the field for a bad or unknown one)."""
    values: dict[str, object] = {}
    if 'walls' in plan.extra:
        section = plan.extra['walls']
        if not isinstance(section, dict):
            msg = (f"plan YAML {str(plan.path)!r}: field 'walls' must be a mapping of wall "
                   f'config fields, got {section!r}')
            raise ConfigError(msg)
        values.update(section)
    values.update(overrides or {})
    return WallConfig.from_mapping(values)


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
    ink = binarise(plan.rgb, cfg, plan.resolution)
    if not ink.any():
        _no_line_work(plan, cfg)
    if mode == 'as_is':
        return ink
    h, w = plan.shape
    res = plan.resolution
    factor = min(1.0, res / cfg.work_resolution)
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


def _no_line_work(plan: FloorPlan, cfg: WallConfig) -> None:
    """Raise PlanError for a drawing without line work, saying what its sheet looks like."""
    s = ink_strength(plan.rgb)
    hist = cv2.calcHist([s], [0], None, [256], [0, 256]).reshape(-1)
    paper = paper_strength(hist)
    share = float(hist[paper]) / max(1.0, float(hist.sum()))
    grey = 255 - paper
    if paper >= 128:
        why = ('its dominant tone is dark: light lines on a dark page (a blueprint, an inverted '
               'scan)? invert the drawing, or give a nav2 map YAML negate: 1')
    else:
        why = f'it is blank (min_ink {cfg.min_ink!r})'
    msg = (f'floor plan image {str(plan.image_path)!r} has no line work: {share:.0%} of its '
           f'pixels are one tone (grey {grey}: the sheet) and no pixel is darker than the sheet '
           f'by min_ink; {why}')
    raise PlanError(msg)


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
