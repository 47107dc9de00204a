"""Depth image to planar laser scan (METHOD section 5): the thesis's strip average, vectorised.

A depth camera (Kinect) sees the walls in a horizontal band of rows. For each image column u
the valid depths of a strip of ``height`` rows centred on ``row`` are reduced to one depth z
(mean of the valid pixels, as in the thesis; median; or min, which is what
depthimage_to_laserscan does: the closest pixel whose range is within [range_min, range_max],
else the closest pixel). Depth is along the optical axis, so the range along the ray is

    r = z * sqrt(1 + ((u - cx) / fx)^2),   bearing phi = -atan((u - cx) / fx).

Columns are not evenly spaced in angle, and LaserScan needs uniform angles increasing
counter-clockwise. The scan has one beam per image column, spread uniformly from the bearing of
the rightmost column (angle_min) to that of the leftmost (angle_max). Each column goes to the
beam nearest its bearing. Near the image edges, where columns are densest, several columns can
share a beam; the beam keeps the closest reading, as depthimage_to_laserscan does (a near
obstacle is never hidden by a far one). Near the centre, where columns are sparsest, a few beams
get no column. depthimage_to_laserscan leaves those beams NaN, which leaves gaps in every wall.
Here such a beam takes the reading of the column whose bearing is nearest, which is less than
half a pixel away, so a wall the camera saw completely gives a complete scan.

Ranges follow REP 117:
- NaN: no data (fewer than ``min_valid`` valid pixels in the column);
- +inf: the column saw nothing within range_max (the reduced range is beyond range_max, or, for
  32FC1 images, which can say "too far" with +inf pixels, at least ``min_valid`` +inf pixels
  and too few finite ones);
- -inf: the reduced range is below range_min (the obstacle is too close to measure).

Invalid pixels: 16UC1 0 (units of ``depth_scale`` metres, millimetres by default); 32FC1 NaN,
+-inf, 0 and negative values. Decoders return float32 metres with NaN for invalid pixels.

Encodings (REP 118): 16UC1 / mono16 and 32FC1 raw images, honouring ``step`` (row padding) and
``is_bigendian``; sensor_msgs/CompressedImage in image_transport's "compressedDepth" format
(a 12-byte header: int32 format, two float32 quantisation parameters; then a PNG, or RVL, of
the 16-bit depth or, for 32FC1, of the quantised inverse depth); and plain 16-bit PNG.
"""
from __future__ import annotations

import math
import struct
from dataclasses import dataclass
from typing import Any

import numpy as np

from prior_slam.core.scan import Scan
from prior_slam.errors import ConfigError, DepthImageError

REDUCERS = ('mean', 'median', 'min')
RAW_ENCODINGS = ('16UC1', 'mono16', '32FC1')
MM = 0.001

# image_transport compressedDepth defaults (compressed_depth_image_transport parameters)
DEFAULT_DEPTH_MAX = 10.0
DEFAULT_DEPTH_QUANTIZATION = 100.0
_HEADER = struct.Struct('<iff')  # compressionFormat (INV_DEPTH = 0), depthParam[2]


@dataclass(frozen=True)
class Intrinsics:
    """Pinhole intrinsics of the depth image (from sensor_msgs/CameraInfo P, else K)."""

    fx: float
    fy: float
    cx: float
    cy: float
    width: int
    height: int

    def __post_init__(self) -> None:
        for name in ('fx', 'fy'):
            v = float(getattr(self, name))
            if not (math.isfinite(v) and v > 0.0):
                msg = f'camera intrinsics field {name!r} must be finite and > 0, got {v!r}'
                raise DepthImageError(msg)
        for name in ('cx', 'cy'):
            v = float(getattr(self, name))
            if not math.isfinite(v):
                msg = f'camera intrinsics field {name!r} must be finite, got {v!r}'
                raise DepthImageError(msg)
        for name in ('width', 'height'):
            v = getattr(self, name)
            if int(v) != v or int(v) < 1:
                msg = f'camera intrinsics field {name!r} must be an integer >= 1, got {v!r}'
                raise DepthImageError(msg)

    @property
    def horizontal_fov(self) -> float:
        """Angle (rad) between the rays through the centres of the outermost columns."""
        return (math.atan(self.cx / self.fx)
                + math.atan((self.width - 1 - self.cx) / self.fx))


def nominal_intrinsics(width: int, height: int, fov_deg: float = 58.0) -> Intrinsics:
    """Square-pixel intrinsics centred on the image with a horizontal field of view ``fov_deg``.

    Only for when no CameraInfo exists: a Kinect v1 is nominally 58 deg wide (fx ~ 578 at 640
    columns), while its calibrated fx is nearer 525 (62.7 deg).
    """
    if not (math.isfinite(fov_deg) and 0.0 < fov_deg < 180.0):
        msg = f'field of view fov_deg must be in (0, 180) degrees, got {fov_deg!r}'
        raise ConfigError(msg)
    if int(width) < 2 or int(height) < 1:
        msg = f'image size must be at least 2 x 1 pixels, got {width!r} x {height!r}'
        raise DepthImageError(msg)
    cx = (int(width) - 1) / 2.0
    fx = cx / math.tan(math.radians(fov_deg) / 2.0)
    return Intrinsics(fx, fx, cx, (int(height) - 1) / 2.0, int(width), int(height))


@dataclass(frozen=True)
class DepthScanConfig:
    """How a depth image becomes a scan (names follow depthimage_to_laserscan where they exist).

    row: centre row of the strip (may be fractional); None = the principal point row cy.
    height: number of rows in the strip (the thesis: 20; depthimage_to_laserscan: scan_height).
    reducer: 'mean' of the valid pixels (the thesis), 'median', or 'min' (the closest within
        [range_min, range_max], as depthimage_to_laserscan; else the closest).
    min_valid: a column with fewer valid pixels has no reading (NaN).
    range_min, range_max: metres, REP 117 outside them.
    fallback_fov_deg: horizontal field of view used only when no CameraInfo exists.
    output_frame: frame_id of the scans (the depth camera's optical frame is NOT the right
        frame: a LaserScan's x axis points along the optical axis z).
    depth_scale: metres per unit of 16-bit depth (0.001: millimetres, REP 118; TUM: 0.0002).
    """

    row: float | None = None
    height: int = 20
    reducer: str = 'mean'
    min_valid: int = 1
    range_min: float = 0.4
    range_max: float = 3.0
    fallback_fov_deg: float = 58.0
    output_frame: str = 'camera_depth_frame'
    depth_scale: float = MM

    def validate(self) -> DepthScanConfig:
        """Raise ConfigError naming the first bad field; return self."""
        if self.row is not None and not math.isfinite(float(self.row)):
            msg = f'depth scan field \'row\' must be finite or None, got {self.row!r}'
            raise ConfigError(msg)
        if int(self.height) != self.height or self.height < 1:
            msg = f'depth scan field \'height\' must be an integer >= 1, got {self.height!r}'
            raise ConfigError(msg)
        if self.reducer not in REDUCERS:
            msg = f'depth scan field \'reducer\' must be one of {list(REDUCERS)}, got ' \
                  f'{self.reducer!r}'
            raise ConfigError(msg)
        if int(self.min_valid) != self.min_valid or not 1 <= self.min_valid <= self.height:
            msg = (f'depth scan field \'min_valid\' must be an integer in [1, height='
                   f'{self.height}], got {self.min_valid!r}')
            raise ConfigError(msg)
        for name in ('range_min', 'range_max'):
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= 0.0):
                msg = f'depth scan field {name!r} must be finite and >= 0, got {v!r}'
                raise ConfigError(msg)
        if not self.range_min < self.range_max:
            msg = (f'depth scan fields must satisfy range_min < range_max, got range_min '
                   f'{self.range_min!r}, range_max {self.range_max!r}')
            raise ConfigError(msg)
        if not (math.isfinite(self.fallback_fov_deg) and 0.0 < self.fallback_fov_deg < 180.0):
            msg = (f'depth scan field \'fallback_fov_deg\' must be in (0, 180), got '
                   f'{self.fallback_fov_deg!r}')
            raise ConfigError(msg)
        if not (math.isfinite(self.depth_scale) and self.depth_scale > 0.0):
            msg = f'depth scan field \'depth_scale\' must be > 0, got {self.depth_scale!r}'
            raise ConfigError(msg)
        frame = self.output_frame
        if not isinstance(frame, str) or not frame.strip('/') or frame != frame.strip() \
                or frame.startswith('/'):
            # tf2 refuses frame ids with a leading slash, and a scan with none is unplaceable
            msg = (f'depth scan field \'output_frame\' must be a frame name (no leading '
                   f'slash), got {frame!r}')
            raise ConfigError(msg)
        return self


def strip_row_for_height(camera_height: float, target_height: float, target_distance: float,
                         intrinsics: Intrinsics, upside_down: bool = False) -> int:
    """The row where a level camera at ``camera_height`` sees ``target_height`` at
    ``target_distance``.

    v = cy + fy * (camera_height - target_height) / target_distance (METHOD section 5),
    rounded. A camera mounted low sees walls above its centre row; pick a wall height clear of
    furniture. A camera mounted upside down (rolled 180 deg about its optical axis) has its
    image rows reversed: v = cy - fy * (camera_height - target_height) / target_distance.
    """
    for name, v in (('camera_height', camera_height), ('target_height', target_height)):
        if not math.isfinite(v):
            msg = f'strip geometry field {name!r} must be finite, got {v!r}'
            raise ConfigError(msg)
    if not (math.isfinite(target_distance) and target_distance > 0.0):
        msg = (f"strip geometry field 'target_distance' must be finite and > 0, got "
               f'{target_distance!r}')
        raise ConfigError(msg)
    sign = -1.0 if upside_down else 1.0
    v = intrinsics.cy + sign * intrinsics.fy * (camera_height - target_height) / target_distance
    row = int(math.floor(v + 0.5))
    if not 0 <= row < intrinsics.height:
        msg = (f'strip row {row} for camera_height {camera_height!r}, target_height '
               f'{target_height!r}, target_distance {target_distance!r} is outside the image '
               f'rows [0, {intrinsics.height})')
        raise DepthImageError(msg)
    return row


def strip_rows(config: DepthScanConfig, intrinsics: Intrinsics) -> tuple[int, int]:
    """First row and end row (exclusive) of the strip; raises DepthImageError outside the image.

    The strip is centred on the row: 20 rows about cy = 239.5 are rows 230..249.
    """
    centre = intrinsics.cy if config.row is None else float(config.row)
    r0 = int(math.floor(centre - config.height / 2.0 + 0.5))
    r1 = r0 + int(config.height)
    if r0 < 0 or r1 > intrinsics.height:
        msg = (f'depth strip rows [{r0}, {r1}) (row {centre!r}, height {config.height}) are '
               f'outside the image rows [0, {intrinsics.height})')
        raise DepthImageError(msg)
    return r0, r1


def beam_geometry(intrinsics: Intrinsics) -> tuple[np.ndarray, float, float]:
    """(bearing of every column, angle_min, angle_increment) of the scan, one beam per column."""
    u = np.arange(intrinsics.width, dtype=np.float64)
    phi = -np.arctan((u - intrinsics.cx) / intrinsics.fx)
    angle_min = float(phi[-1])
    inc = (float(phi[0]) - angle_min) / max(intrinsics.width - 1, 1)
    return phi, angle_min, inc


def beam_columns(intrinsics: Intrinsics) -> tuple[np.ndarray, np.ndarray]:
    """(columns, beam start offsets): the columns each beam reduces, grouped by beam.

    Column u goes to the beam nearest its bearing; a beam no column reaches takes the column
    whose bearing is nearest to the beam's angle.
    """
    phi, angle_min, inc = beam_geometry(intrinsics)
    n = intrinsics.width
    beam = np.clip(np.rint((phi - angle_min) / inc), 0, n - 1).astype(np.int64)
    cols = np.arange(n, dtype=np.int64)
    empty = np.setdiff1d(np.arange(n), beam)
    if empty.size:
        # phi decreases with u: search the ascending reversed bearings
        ang = angle_min + inc * empty
        rev = phi[::-1]
        j = np.clip(np.searchsorted(rev, ang), 1, n - 1)
        nearer_left = (ang - rev[j - 1]) <= (rev[j] - ang)
        jr = np.where(nearer_left, j - 1, j)
        beam = np.concatenate([beam, empty])
        cols = np.concatenate([cols, n - 1 - jr])
    order = np.argsort(beam, kind='stable')
    beam, cols = beam[order], cols[order]
    starts = np.flatnonzero(np.r_[True, beam[1:] != beam[:-1]])
    return cols, starts


def _check_depth_array(depth: np.ndarray, intrinsics: Intrinsics) -> np.ndarray:
    depth = np.asarray(depth)
    if depth.ndim != 2 or depth.size == 0:
        msg = f'depth image must be a non-empty 2-D array, got shape {depth.shape}'
        raise DepthImageError(msg)
    if depth.shape != (intrinsics.height, intrinsics.width):
        msg = (f'depth image size {depth.shape[1]} x {depth.shape[0]} (width x height) does not '
               f'match the camera info {intrinsics.width} x {intrinsics.height}')
        raise DepthImageError(msg)
    if depth.dtype != np.uint16 and depth.dtype.kind != 'f':
        msg = f'depth image dtype must be uint16 or floating point, got {depth.dtype}'
        raise DepthImageError(msg)
    return depth


class DepthToScan:
    """Converts depth images to scans; everything that depends only on the camera is precomputed.

    ``convert`` takes uint16 depth (units of config.depth_scale; 0 = invalid) or float depth in
    metres (NaN, +-inf, <= 0 invalid). uint16 input is reduced without converting the image.
    """

    def __init__(self, config: DepthScanConfig, intrinsics: Intrinsics) -> None:
        self.config = config.validate()
        self.intrinsics = intrinsics
        if intrinsics.width < 2:
            msg = f'depth image width must be at least 2 columns, got {intrinsics.width}'
            raise DepthImageError(msg)
        self.r0, self.r1 = strip_rows(config, intrinsics)
        _, self.angle_min, self.angle_increment = beam_geometry(intrinsics)
        u = np.arange(intrinsics.width, dtype=np.float64)
        self._ray = np.sqrt(1.0 + ((u - intrinsics.cx) / intrinsics.fx) ** 2).astype(np.float32)
        self._cols, self._starts = beam_columns(intrinsics)
        self._k = int(config.height)
        self._u = np.arange(intrinsics.width)

    def reduce_strip(self, depth: np.ndarray) -> np.ndarray:
        """Per-column reduced depth (float32 metres): NaN = no data, +inf = nothing in range."""
        cfg = self.config
        strip = depth[self.r0:self.r1]
        is_float = False
        if strip.dtype == np.uint16:
            valid = strip != 0
            scale = np.float32(cfg.depth_scale)
            big = np.uint16(65535)
        else:
            if strip.dtype != np.float32:
                strip = strip.astype(np.float32)
            with np.errstate(invalid='ignore'):
                valid = (strip > 0.0) & (strip < np.inf)  # False for NaN, +-inf, <= 0
            is_float = True
            scale = np.float32(1.0)
            big = np.float32(np.inf)
        count = np.count_nonzero(valid, axis=0)
        if cfg.reducer == 'mean':
            if strip.dtype == np.uint16:
                total = strip.sum(axis=0, dtype=np.float32)  # invalid pixels are 0
            else:
                total = np.where(valid, strip, np.float32(0.0)).sum(axis=0, dtype=np.float32)
            with np.errstate(invalid='ignore', divide='ignore'):
                z = total / count.astype(np.float32)
        elif cfg.reducer == 'min':
            # as depthimage_to_laserscan: the closest pixel whose range along the ray is within
            # [range_min, range_max] (a speckle too close to measure is passed over, not kept
            # as the column's -inf); a column with no such pixel keeps its closest valid one,
            # which column_ranges makes -inf (too close) or +inf (beyond range_max)
            pix = np.where(valid, strip, big)
            with np.errstate(invalid='ignore', over='ignore'):
                r = pix.astype(np.float32) * scale * self._ray     # as column_ranges computes
                inside = valid & (r >= cfg.range_min) & (r <= cfg.range_max)
            closest = pix.min(axis=0)
            z = np.where(inside.any(axis=0), np.where(inside, pix, big).min(axis=0),
                         closest).astype(np.float32)
        else:  # median of the valid pixels: sort with invalid pixels last
            srt = np.sort(np.where(valid, strip, big), axis=0)
            lo = np.maximum(count - 1, 0) // 2
            hi = np.minimum(count // 2, self._k - 1)
            a = srt[lo, self._u].astype(np.float32)
            b = srt[hi, self._u].astype(np.float32)
            z = (a + b) * np.float32(0.5)
        if scale != 1.0:
            z = z * scale
        few = count < cfg.min_valid
        if few.any():
            z[few] = np.nan
            if is_float:  # 32FC1 can say "nothing within range" with +inf
                far = few & (np.count_nonzero(strip == np.inf, axis=0) >= cfg.min_valid)
                z[far] = np.inf
        return z.astype(np.float32, copy=False)

    def column_ranges(self, depth: np.ndarray) -> np.ndarray:
        """Per-column range along the ray with REP 117 specials (before binning)."""
        depth = _check_depth_array(depth, self.intrinsics)
        r = self.reduce_strip(depth) * self._ray
        cfg = self.config
        with np.errstate(invalid='ignore'):
            r = np.where(r > cfg.range_max, np.float32(np.inf), r)
            r = np.where(r < cfg.range_min, np.float32(-np.inf), r)
        return r

    def convert(self, depth_m: np.ndarray, stamp_ns: int = 0, frame_id: str = '') -> Scan:
        """The scan of one depth image; frame_id defaults to config.output_frame."""
        r = self.column_ranges(depth_m)
        # closest reading per beam; fmin ignores NaN (a beam is NaN only if all its columns are)
        ranges = np.fmin.reduceat(r[self._cols], self._starts).astype(np.float32, copy=False)
        return Scan(ranges=ranges, angle_min=self.angle_min,
                    angle_increment=self.angle_increment, range_min=self.config.range_min,
                    range_max=self.config.range_max, stamp_ns=int(stamp_ns),
                    frame_id=frame_id or self.config.output_frame)


def reference_depth_to_scan(depth: np.ndarray, config: DepthScanConfig,
                            intrinsics: Intrinsics, stamp_ns: int = 0,
                            frame_id: str = '') -> Scan:
    """The same conversion written pixel by pixel in plain Python (slow; for tests and benchmarks).

    It shares no code with :class:`DepthToScan` beyond the strip bounds and the documented
    geometry, so the two check each other.
    """
    config.validate()
    depth = _check_depth_array(depth, intrinsics)
    r0, r1 = strip_rows(config, intrinsics)
    w = intrinsics.width
    is_int = depth.dtype == np.uint16
    col_range: list[float] = []
    for u in range(w):
        vals: list[float] = []
        far = 0
        for v in range(r0, r1):
            d = depth[v, u]
            if is_int:
                if int(d) != 0:
                    vals.append(int(d) * config.depth_scale)
            else:
                x = float(d)
                if x == math.inf:
                    far += 1
                elif math.isfinite(x) and x > 0.0:
                    vals.append(x)
        if len(vals) < config.min_valid:
            col_range.append(math.inf if (not is_int and far >= config.min_valid) else math.nan)
            continue
        vals.sort()
        if config.reducer == 'mean':
            z = sum(vals) / len(vals)
        elif config.reducer == 'min':
            # the closest in-range pixel (vals is sorted), else the closest pixel
            ray = math.sqrt(1.0 + ((u - intrinsics.cx) / intrinsics.fx) ** 2)
            inside = [v for v in vals if config.range_min <= v * ray <= config.range_max]
            z = inside[0] if inside else vals[0]
        else:
            n = len(vals)
            z = vals[n // 2] if n % 2 else 0.5 * (vals[n // 2 - 1] + vals[n // 2])
        x = (u - intrinsics.cx) / intrinsics.fx
        r = z * math.sqrt(1.0 + x * x)
        if r > config.range_max:
            r = math.inf
        elif r < config.range_min:
            r = -math.inf
        col_range.append(r)
    bearing = [-math.atan((u - intrinsics.cx) / intrinsics.fx) for u in range(w)]
    a_min, a_max = bearing[-1], bearing[0]
    inc = (a_max - a_min) / (w - 1) if w > 1 else 0.0
    members: list[list[int]] = [[] for _ in range(w)]
    for u in range(w):
        k = min(max(int(round((bearing[u] - a_min) / inc)) if inc else 0, 0), w - 1)
        members[k].append(u)
    ranges = []
    for k in range(w):
        cols = members[k]
        if not cols:
            angle = a_min + k * inc
            cols = [min(range(w), key=lambda u: abs(bearing[u] - angle))]
        best = math.nan
        for u in cols:
            r = col_range[u]
            if math.isnan(r):
                continue
            if math.isnan(best) or r < best:
                best = r
        ranges.append(best)
    return Scan(ranges=np.asarray(ranges, dtype=np.float32), angle_min=a_min,
                angle_increment=inc if inc else 1.0, range_min=config.range_min,
                range_max=config.range_max, stamp_ns=int(stamp_ns),
                frame_id=frame_id or config.output_frame)


# ---------------------------------------------------------------------------------------------
# decoding and encoding

def _bytes_view(data: Any) -> np.ndarray:
    if isinstance(data, np.ndarray):
        return data.reshape(-1).view(np.uint8) if data.dtype != np.uint8 else data.reshape(-1)
    return np.frombuffer(memoryview(data), dtype=np.uint8)


def depth_view(data: bytes | np.ndarray | Any, encoding: str, width: int, height: int,
               step: int, is_bigendian: bool | int = False) -> np.ndarray:
    """The raw pixels of a depth image as (height, width) uint16 or float32, without scaling.

    A view into ``data`` when no byte swap is needed (row padding in ``step`` is skipped by
    striding). Raises DepthImageError on an unknown encoding, an empty image or a size that does
    not match ``step``.
    """
    if encoding not in RAW_ENCODINGS:
        msg = (f'unsupported depth encoding {encoding!r} (expected one of '
               f'{list(RAW_ENCODINGS)})')
        raise DepthImageError(msg)
    width, height, step = int(width), int(height), int(step)
    if width < 1 or height < 1:
        msg = f'depth image is empty: width {width}, height {height}'
        raise DepthImageError(msg)
    itemsize = 4 if encoding == '32FC1' else 2
    if step < width * itemsize:
        msg = (f'depth image step {step} is smaller than width {width} x {itemsize} bytes '
               f'({encoding})')
        raise DepthImageError(msg)
    buf = _bytes_view(data)
    if buf.size != step * height:
        msg = (f'depth image data has {buf.size} bytes, expected step {step} x height {height} '
               f'= {step * height}')
        raise DepthImageError(msg)
    order = '>' if is_bigendian else '<'
    dtype = np.dtype(f'{order}f4' if itemsize == 4 else f'{order}u2')
    if step % itemsize == 0:
        img = buf.view(dtype).reshape(height, step // itemsize)[:, :width]
    else:
        rows = buf.reshape(height, step)[:, :width * itemsize]
        img = np.ascontiguousarray(rows).view(dtype).reshape(height, width)
    if dtype.byteorder == '>' or (dtype.byteorder == '=' and not np.little_endian):
        img = img.astype(dtype.newbyteorder('='))
    return img


def to_metres(depth: np.ndarray, depth_scale: float = MM) -> np.ndarray:
    """float32 metres with NaN for invalid pixels, from uint16 units or float metres."""
    depth = np.asarray(depth)
    if depth.dtype == np.uint16:
        out = depth.astype(np.float32) * np.float32(depth_scale)
        out[depth == 0] = np.nan
        return out
    out = np.array(depth, dtype=np.float32)
    with np.errstate(invalid='ignore'):
        out[~((out > 0.0) & (out < np.inf))] = np.nan
    return out


def decode_depth(data: bytes | np.ndarray | Any, encoding: str, width: int, height: int,
                 step: int, is_bigendian: bool | int = False,
                 depth_scale: float = MM) -> np.ndarray:
    """A raw depth image (sensor_msgs/Image fields) as float32 metres, NaN where invalid.

    32FC1 +inf ("too far") becomes NaN here like every invalid pixel; DepthToScan, which reads
    the raw pixels through :func:`depth_view`, keeps it as "no return".
    """
    return to_metres(depth_view(data, encoding, width, height, step, is_bigendian), depth_scale)


# The most pixels a compressed depth image may claim before it is decoded (4096 x 4096: every
# depth camera made, with room). A few hundred bytes of PNG or RVL can claim a 12000 x 12000
# image; checked first, it is refused before 300 MB are allocated for it.
MAX_DECODED_PIXELS = 1 << 24


def _check_claimed_size(cols: int, rows: int, what: str) -> None:
    if cols * rows > MAX_DECODED_PIXELS:
        msg = (f'{what} claims {cols} x {rows} pixels, more than any depth camera makes '
               f'(at most {MAX_DECODED_PIXELS} pixels are decoded)')
        raise DepthImageError(msg)


def _imdecode16(png: bytes | np.ndarray, what: str) -> np.ndarray:
    import cv2

    buf = _bytes_view(png)
    if buf.size == 0:
        msg = f'{what} holds no image data'
        raise DepthImageError(msg)
    head = buf[:24].tobytes()
    if len(head) == 24 and head[:8] == b'\x89PNG\r\n\x1a\n' and head[12:16] == b'IHDR':
        cols, rows = struct.unpack('>II', head[16:24])
        _check_claimed_size(cols, rows, what)
    img = cv2.imdecode(buf, cv2.IMREAD_UNCHANGED)
    if img is None:
        msg = f'{what} is not a readable PNG ({buf.size} bytes)'
        raise DepthImageError(msg)
    if img.ndim != 2 or img.dtype != np.uint16:
        msg = (f'{what} must be a single-channel 16-bit image, got dtype {img.dtype} and shape '
               f'{img.shape}')
        raise DepthImageError(msg)
    return img


def _parse_format(fmt: str) -> tuple[str, str]:
    """(image encoding, codec) of a CompressedImage format; codec 'png', 'rvl' or 'plain'."""
    text = str(fmt).strip()
    head, _, tail = text.partition(';')
    enc = head.strip()
    tail = tail.strip().lower()
    if 'compresseddepth' in tail or 'compresseddepth' in enc.lower():
        if 'compresseddepth' in enc.lower():
            enc = '16UC1'
        codec = 'rvl' if 'rvl' in tail else 'png'
        if enc not in ('16UC1', 'mono16', '32FC1'):
            msg = f'unsupported compressedDepth image encoding {enc!r} in format {fmt!r}'
            raise DepthImageError(msg)
        return enc, codec
    if 'png' in tail or enc.lower() == 'png':
        if enc.lower() == 'png':
            enc = '16UC1'
        if enc not in ('16UC1', 'mono16'):
            msg = f'unsupported 16-bit PNG depth encoding {enc!r} in format {fmt!r}'
            raise DepthImageError(msg)
        return enc, 'plain'
    msg = (f'unsupported compressed depth format {fmt!r} (expected "16UC1; compressedDepth png",'
           f' "32FC1; compressedDepth png", "...; compressedDepth rvl" or a 16-bit "png")')
    raise DepthImageError(msg)


def decode_compressed_raw(fmt: str, data: bytes | np.ndarray | Any) -> np.ndarray:
    """A CompressedImage depth as uint16 units (16UC1) or float32 metres (32FC1), unscaled."""
    enc, codec = _parse_format(fmt)
    buf = _bytes_view(data)
    if codec == 'plain':
        return _imdecode16(buf, 'compressed depth image data')
    if buf.size <= _HEADER.size:
        msg = (f'compressedDepth data has {buf.size} bytes, not more than its '
               f'{_HEADER.size}-byte header')
        raise DepthImageError(msg)
    _fmt_code, quant_a, quant_b = _HEADER.unpack(buf[:_HEADER.size].tobytes())
    body = buf[_HEADER.size:]
    if codec == 'png':
        img = _imdecode16(body, 'compressedDepth PNG')
    else:
        img = rvl_decode(body)
    if enc != '32FC1':
        return img
    if not (math.isfinite(quant_a) and math.isfinite(quant_b)) or quant_a == 0.0:
        msg = (f'compressedDepth 32FC1 header has unusable quantisation parameters '
               f'depthParam {quant_a!r}, {quant_b!r}')
        raise DepthImageError(msg)
    inv = img.astype(np.float32)
    with np.errstate(divide='ignore', invalid='ignore'):
        out = np.float32(quant_a) / (inv - np.float32(quant_b))
    out[img == 0] = np.nan
    return out.astype(np.float32, copy=False)


def decode_compressed_depth(fmt: str, data: bytes | np.ndarray | Any,
                            depth_scale: float = MM) -> np.ndarray:
    """A sensor_msgs/CompressedImage depth (compressedDepth PNG or RVL, or 16-bit PNG) in metres.

    float32, NaN for invalid pixels. 16-bit data is in units of ``depth_scale`` (millimetres).
    """
    return to_metres(decode_compressed_raw(fmt, data), depth_scale)


def encode_compressed_depth(depth: np.ndarray, encoding: str = '16UC1', codec: str = 'png',
                            depth_max: float = DEFAULT_DEPTH_MAX,
                            depth_quantization: float = DEFAULT_DEPTH_QUANTIZATION,
                            png_level: int = 1, depth_scale: float = MM) -> tuple[str, bytes]:
    """(format, data) of an image_transport compressedDepth message, as its publisher makes it.

    ``depth`` is uint16 units or float metres (NaN invalid). 16UC1: depths beyond depth_max
    become 0 (invalid), as the publisher does. 32FC1: inverse depth quantised with
    A = q (q + 1), B = 1 - A / depth_max, v = A / z + B (0 = invalid or beyond depth_max).
    """
    import cv2

    if encoding not in ('16UC1', '32FC1'):
        msg = f'compressedDepth encoding must be 16UC1 or 32FC1, got {encoding!r}'
        raise DepthImageError(msg)
    if codec not in ('png', 'rvl'):
        msg = f'compressedDepth codec must be png or rvl, got {codec!r}'
        raise DepthImageError(msg)
    depth = np.asarray(depth)
    if depth.ndim != 2 or depth.size == 0:
        msg = f'depth image must be a non-empty 2-D array, got shape {depth.shape}'
        raise DepthImageError(msg)
    quant_a = quant_b = 0.0
    if encoding == '16UC1':
        if depth.dtype == np.uint16:
            img = depth.copy()
        else:
            m = np.asarray(depth, dtype=np.float64) / depth_scale
            with np.errstate(invalid='ignore'):
                ok = np.isfinite(m) & (m > 0) & (m < 65535.5)
            img = np.where(ok, np.rint(np.where(ok, m, 0)), 0).astype(np.uint16)
        img[img > np.uint16(min(65535, int(depth_max / depth_scale)))] = 0
    else:
        z = to_metres(depth, depth_scale).astype(np.float32)
        quant_a = float(np.float32(depth_quantization * (depth_quantization + 1.0)))
        quant_b = float(np.float32(1.0 - quant_a / depth_max))
        with np.errstate(invalid='ignore', divide='ignore'):
            ok = np.isfinite(z) & (z < depth_max) & (z > 0)
            inv = np.float32(quant_a) / np.where(ok, z, np.float32(1.0)) + np.float32(quant_b)
        # depths too close for 16 bits of inverse depth (< A / (65535 - B), 0.15 m by default)
        # become invalid rather than wrapping around as an unchecked cast would
        ok &= inv < np.float32(65536.0)
        img = np.where(ok, np.maximum(inv, 1), 0).astype(np.uint16)
    if codec == 'png':
        ok_enc, png = cv2.imencode('.png', img, [cv2.IMWRITE_PNG_COMPRESSION, int(png_level)])
        if not ok_enc:  # pragma: no cover (OpenCV always encodes uint16)
            raise DepthImageError('PNG encoding of the depth image failed')
        body = png.tobytes()
    else:
        body = rvl_encode(img)
    return f'{encoding}; compressedDepth {codec}', _HEADER.pack(0, quant_a, quant_b) + body


def encode_png16(depth: np.ndarray, depth_scale: float = MM) -> tuple[str, bytes]:
    """(format, data) of a plain 16-bit PNG CompressedImage ('16UC1; png')."""
    import cv2

    depth = np.asarray(depth)
    if depth.dtype != np.uint16:
        m = np.asarray(depth, dtype=np.float64) / depth_scale
        with np.errstate(invalid='ignore'):
            ok = np.isfinite(m) & (m > 0) & (m < 65535.5)
        depth = np.where(ok, np.rint(np.where(ok, m, 0)), 0).astype(np.uint16)
    ok_enc, png = cv2.imencode('.png', depth, [cv2.IMWRITE_PNG_COMPRESSION, 1])
    if not ok_enc:  # pragma: no cover
        raise DepthImageError('PNG encoding of the depth image failed')
    return '16UC1; png', png.tobytes()


# ---------------------------------------------------------------------------------------------
# RVL (Wilson 2017, "Fast lossless depth image compression"), as compressed_depth_image_transport
# frames it: uint32 cols, uint32 rows, then little-endian 32-bit words of 4-bit nibbles, most
# significant nibble first. Values are variable-length (3 bits per nibble, high bit = more):
# runs of (zero count, nonzero count, zigzag deltas of the nonzero pixels).

def _vle_nibbles(values: np.ndarray) -> np.ndarray:
    values = values.astype(np.int64)
    bits = np.zeros(values.shape, dtype=np.int64)
    nz = values > 0
    bits[nz] = np.floor(np.log2(values[nz])).astype(np.int64) + 1
    count = np.maximum(1, (bits + 2) // 3)
    total = int(count.sum())
    owner = np.repeat(np.arange(values.size), count)
    first = np.cumsum(count) - count
    pos = np.arange(total) - first[owner]
    nib = (values[owner] >> (3 * pos)) & 7
    more = pos < (count[owner] - 1)
    return (nib | (more.astype(np.int64) << 3)).astype(np.uint32)


def rvl_encode(img: np.ndarray) -> bytes:
    """RVL bytes (with the cols/rows prefix) of a uint16 image."""
    img = np.ascontiguousarray(img, dtype=np.uint16)
    rows, cols = img.shape
    flat = img.reshape(-1).astype(np.int64)
    n = flat.size
    nonzero = flat != 0
    # run boundaries: a run = zeros then nonzeros
    change = np.flatnonzero(np.diff(nonzero.astype(np.int8)) != 0) + 1
    bounds = np.r_[0, change, n]
    segs = [(int(a), int(b), bool(nonzero[a])) for a, b in zip(bounds[:-1], bounds[1:])]
    prev_vals = np.r_[0, flat[nonzero][:-1]]
    deltas = flat[nonzero] - prev_vals
    zig = (deltas << 1) ^ (deltas >> 63)
    parts: list[np.ndarray] = []
    di = 0
    i = 0
    while i < len(segs):
        zeros = 0
        a, b, is_nz = segs[i]
        if not is_nz:
            zeros = b - a
            i += 1
        nnz = 0
        if i < len(segs) and segs[i][2]:
            nnz = segs[i][1] - segs[i][0]
            i += 1
        parts.append(np.array([zeros, nnz], dtype=np.int64))
        if nnz:
            parts.append(zig[di:di + nnz])
            di += nnz
    values = np.concatenate(parts) if parts else np.zeros(0, dtype=np.int64)
    nib = _vle_nibbles(values)
    pad = (-nib.size) % 8
    nib = np.r_[nib, np.zeros(pad, dtype=np.uint32)].reshape(-1, 8)
    shifts = np.arange(28, -1, -4, dtype=np.uint32)
    words = np.bitwise_or.reduce(nib << shifts, axis=1).astype('<u4')
    return struct.pack('<II', cols, rows) + words.tobytes()


# Varints longer than this many nibbles (63 bits) only come from malformed data; their values
# are summed as the reference loop sums them (int64, each nibble past the 20th at bit 60).
_RVL_MAX_NIBBLES = 21
# Runs followed one by one before the decoder plans how to find the rest (see _rvl_run_starts).
_RVL_PROBE_RUNS = 512
# the right shift of a uint64 that keeps its last (most significant) n bytes, n = 0..8
_KEEP_LAST_BYTES = np.array([0] + [8 * (8 - n) for n in range(1, 9)], dtype=np.uint64)
# 8 digits a byte -> 4 of 6 bits a uint16 -> 2 of 12 bits a uint32 -> 24 bits
_DIGIT_MERGES = tuple(tuple(np.uint64(v) for v in step) for step in (
    (5, 0x00FF00FF00FF00FF, 0x0038003800380038),
    (10, 0x0000FFFF0000FFFF, 0x00000FC000000FC0),
    (20, 0x00000000FFFFFFFF, 0x0000000000FFF000)))
# byte -> its two nibbles as bytes, high one first (a little-endian uint16 per byte)
_NIBBLE_PAIRS = ((np.arange(256) >> 4) | ((np.arange(256) & 0xF) << 8)).astype('<u2')


def _rvl_pack8(window: np.ndarray, ends: np.ndarray, lengths: np.ndarray) -> np.ndarray:
    """The values of up to 8 nibbles ending at ``ends`` (longer ones: their last 8), as uint64.

    ``window[i]`` holds the digits (nibbles & 7) i - 7 to i, one a byte, little-endian: the
    value's own are its last ``length`` bytes, packed 3 bits a digit by shift-and-merge steps.
    """
    x = np.take(window, ends)
    x >>= np.take(_KEEP_LAST_BYTES, lengths, mode='clip')  # clip: 8 bytes at most
    for shift, keep, moved in _DIGIT_MERGES:
        low = x & keep
        x >>= shift
        x &= moved
        x |= low
    return x


def _rvl_values(body: np.ndarray) -> np.ndarray:
    """The varints of an RVL body in order, int32 (int64 past 10 nibbles).

    DepthImageError if it holds no complete value.
    """
    whole = body[:body.size - body.size % 4]
    # each little-endian word's nibbles, most significant first: its bytes in reverse order
    nib = np.take(_NIBBLE_PAIRS, whole.view('<u4').byteswap().view(np.uint8)).view(np.uint8)
    ends = np.flatnonzero(nib < 8)
    if ends.size == 0:
        msg = f'RVL depth data of {body.size} bytes holds no complete value'
        raise DepthImageError(msg)
    lengths = np.diff(ends, prepend=-1)
    most = int(lengths.max())
    if most > _RVL_MAX_NIBBLES:
        starts = ends - lengths + 1
        nib = nib[:ends[-1] + 1].astype(np.int64)
        pos = np.minimum(np.arange(nib.size) - np.repeat(starts, lengths), 20)
        return np.add.reduceat((nib & 7) << (3 * pos), starts)
    kind = np.int32 if most <= 10 else np.int64  # 10 nibbles: 30 bits
    padded = np.zeros(8 + nib.size, dtype=np.uint8)  # 8 bytes before the first for the windows
    digits = np.bitwise_and(nib, 7, out=padded[8:])
    window = np.ndarray((nib.size,), dtype='<u8', buffer=padded, offset=1, strides=(1,))
    longer = np.flatnonzero(lengths > 1)
    if 3 * longer.size < lengths.size:  # mostly one nibble: a real frame's small deltas
        values = np.take(digits, ends).astype(kind)
        values[longer] = _rvl_pack8(window, np.take(ends, longer), np.take(lengths, longer))
    else:
        values = _rvl_pack8(window, ends, lengths).astype(kind)
    for more in range(9, most + 1):  # longer ones only in malformed data: one gather a nibble
        which = np.flatnonzero(lengths == more)
        first = ends[which] - (more - 1)
        value = np.zeros(which.size, dtype=kind)
        for shift in range(more):
            value |= digits[first + shift].astype(kind) << (3 * shift)
        values[which] = value
    return values


def _rvl_run_starts(values: np.ndarray) -> np.ndarray:
    """The indexes into ``values`` of every run header (zero count, nonzero count), in order.

    A run starting at value i is followed by one at i + 2 + values[i + 1] (a negative count is
    read as 0 here, and refused by the caller); the chain ends at len(values). That chain is
    sequential, so it is followed in Python, one step per run when the runs are few (a real
    frame has about a thousand) and 2**k runs a step when they are many (every hole in a noisy
    frame starts one): the 2**k-step successor of every value comes from k vectorised doublings,
    and the runs in between are filled in by 2**k - 1 vectorised steps.
    """
    nv = values.size
    heads: list[int] = []
    add = heads.append
    seen = memoryview(values)
    x = 0
    for _ in range(_RVL_PROBE_RUNS):
        if x + 1 >= nv:
            break
        add(x)
        x += 2 + max(seen[x + 1], 0)
    else:
        if x + 1 < nv:
            # 2**k ~ 40 * runs left / values: one doubling (a pass over every value) costs
            # about as much as 40 Python steps per hundred values
            left = len(heads) * (nv - x) / x
            k = max(0, round(math.log2(max(1.0, 40.0 * left / nv))))
            if k == 0:
                while x + 1 < nv:
                    add(x)
                    x += 2 + max(seen[x + 1], 0)
            else:
                return _rvl_run_starts_strided(values, np.asarray(heads, dtype=np.int64), x, k)
    if x < nv:
        add(x)  # the last value alone: a header without its nonzero count
    return np.asarray(heads, dtype=np.int64)


def _rvl_run_starts_strided(values: np.ndarray, heads: np.ndarray, x: int, k: int) -> np.ndarray:
    nv = values.size
    index = np.int32 if nv < (1 << 30) else np.int64
    nxt = np.full(nv + 1, nv, dtype=index)  # nxt[nv] = nv ends every chain
    step = np.clip(values[1:], 0, nv).astype(index, copy=False)
    step += np.arange(2, nv + 1, dtype=index)
    np.minimum(step, nv, out=nxt[:nv - 1])
    jump = nxt
    for _ in range(k):
        jump = np.take(jump, jump)
    strided: list[int] = []
    add = strided.append
    far = memoryview(jump)
    while x < nv:
        add(x)
        x = far[x]
    col = np.asarray(strided, dtype=index)
    cols = [col]
    for _ in range((1 << k) - 1):
        col = np.take(nxt, col)
        cols.append(col)
    rest = np.stack(cols, axis=1).reshape(-1)
    return np.concatenate((heads, rest[rest < nv]))


def _rvl_header(data: bytes | np.ndarray) -> tuple[int, int, np.ndarray]:
    """(cols, rows, body bytes) of RVL data; DepthImageError if it is cut or claims too much."""
    buf = _bytes_view(data)
    if buf.size < 8:
        msg = f'RVL depth data has {buf.size} bytes, less than its 8-byte size prefix'
        raise DepthImageError(msg)
    cols, rows = struct.unpack('<II', buf[:8].tobytes())
    if cols * rows == 0:
        msg = f'RVL depth image is empty: cols {cols}, rows {rows}'
        raise DepthImageError(msg)
    # No bound from the data's length: RVL codes a run of invalid (0) pixels of any length in a
    # few nibbles, so a frame of open space or a covered lens is tiny.
    _check_claimed_size(cols, rows, 'RVL depth data')
    return cols, rows, buf[8:]


def rvl_decode(data: bytes | np.ndarray) -> np.ndarray:
    """A uint16 image from RVL bytes (with the cols/rows prefix); DepthImageError if malformed.

    Vectorised: a 640 x 480 frame takes a few milliseconds, noisy or not (the plain loop,
    :func:`reference_rvl_decode`, takes tens to hundreds).
    """
    cols, rows, body = _rvl_header(data)
    n = cols * rows
    values = _rvl_values(body)
    nv = values.size
    # every run the chain reaches, then one more at nv: "no value left"
    heads = np.append(_rvl_run_starts(values), nv)
    paired = heads + 1 < nv
    at = np.where(paired, heads, 0)
    zeros = np.where(paired, np.clip(values[at], -1, n + 1), 0)
    nnz = np.where(paired, np.clip(values[np.minimum(at + 1, nv - 1)], -1, n + 1), 0)
    # pixels before each run; exact up to the first bad run, where the search below stops
    before = np.cumsum(zeros + nnz) - (zeros + nnz)
    first_nz = before + zeros
    bad = paired & ((zeros < 0) | (nnz < 0) | (first_nz + nnz > n) | (heads + 2 + nnz > nv))
    stop = ~paired | bad | (first_nz + nnz == n)
    k = int(np.argmax(stop))  # the last run is unpaired, so one stops
    if not paired[k]:
        msg = f'RVL depth data ends after {int(before[k])} of {n} pixels'
        raise DepthImageError(msg)
    if bad[k]:
        px = int(before[k]) + int(values[heads[k]])
        msg = f'RVL depth data is malformed at pixel {px} of {n}'
        raise DepthImageError(msg)
    runs = heads[:k + 1]
    # the pixel values: a running sum of the deltas (0 at the two counts of every run), in
    # the low 16 bits (uint32 sums are fast and wrap as uint16 ones would)
    zig = values[:int(runs[-1]) + 2 + int(nnz[k])].astype(np.uint32)
    level = (zig >> 1) ^ (0 - (zig & 1))
    level[runs] = 0
    level[runs + 1] = 0
    np.cumsum(level, dtype=np.uint32, out=level)
    # then each value once, but a run's zero count as that many invalid pixels (0) and its
    # nonzero count as none
    level[runs] = 0
    times = np.ones(level.size, dtype=np.intp)
    times[runs] = zeros[:k + 1]
    times[runs + 1] = 0
    out = np.repeat(level.astype(np.uint16), times)
    return out.reshape(rows, cols)


def reference_rvl_decode(data: bytes | np.ndarray) -> np.ndarray:
    """The plain loop over the runs that :func:`rvl_decode` is checked and timed against.

    Same output and errors on every stream whose counts fit in 63 bits (varints of at most 21
    nibbles, far beyond any image); it is too slow for a camera (tens of ms a frame).
    """
    cols, rows, body = _rvl_header(data)
    n = cols * rows
    words = np.frombuffer(body[:body.size - body.size % 4].tobytes(), dtype='<u4')
    shifts = np.arange(28, -1, -4, dtype=np.uint32)
    nib = ((words[:, None] >> shifts) & 0xF).reshape(-1).astype(np.int64)
    ends = np.flatnonzero((nib & 8) == 0)
    if ends.size == 0:
        msg = f'RVL depth data of {body.size} bytes holds no complete value'
        raise DepthImageError(msg)
    nib = nib[:ends[-1] + 1]
    starts = np.r_[0, ends[:-1] + 1]
    pos = np.minimum(np.arange(nib.size) - np.repeat(starts, ends - starts + 1), 20)
    values = np.add.reduceat((nib & 7) << (3 * pos), starts)
    out = np.zeros(n, dtype=np.uint16)
    deltas_idx: list[np.ndarray] = []
    targets: list[np.ndarray] = []
    vi = 0
    px = 0
    nv = values.size
    while px < n:
        if vi + 1 >= nv:
            msg = f'RVL depth data ends after {px} of {n} pixels'
            raise DepthImageError(msg)
        zeros, nnz = int(values[vi]), int(values[vi + 1])
        vi += 2
        px += zeros
        if px + nnz > n or vi + nnz > nv:
            msg = f'RVL depth data is malformed at pixel {px} of {n}'
            raise DepthImageError(msg)
        if nnz:
            deltas_idx.append(np.arange(vi, vi + nnz))
            targets.append(np.arange(px, px + nnz))
        vi += nnz
        px += nnz
    if targets:
        zig = values[np.concatenate(deltas_idx)]
        delta = (zig >> 1) ^ -(zig & 1)
        out[np.concatenate(targets)] = (np.cumsum(delta) & 0xFFFF).astype(np.uint16)
    return out.reshape(rows, cols)
