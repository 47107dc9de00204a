"""nav2 map_server map files: YAML + image, read and written with nav2's semantics.

Reading follows nav2_map_server's map_io: the pixel shade (mean of the colour channels) gives
occ = (255 - shade) / 255 (or shade / 255 with ``negate``); ``trinary`` maps occ >
occupied_thresh to 100, occ < free_thresh to 0 and the rest to -1; ``scale`` maps the middle
linearly and treats transparent pixels as unknown; ``raw`` keeps the pixel value. Image row 0
is the top of the picture; grid row 0 is the bottom (the flip happens here and only here).
"""
from __future__ import annotations

import json
import math
import os
import zipfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import yaml

from prior_slam.core.grid import GridSpec, trinary_values
from prior_slam.errors import MapFileError
from prior_slam.io.atomic import atomic_path, write_text_atomic

MODES = ('trinary', 'scale', 'raw')


def read_yaml_mapping(path: str | os.PathLike[str], what: str = 'map YAML') -> dict[str, Any]:
    """Load a YAML file that must hold a mapping; errors name the file."""
    p = Path(path)
    try:
        text = p.read_text(encoding='utf-8')
    except FileNotFoundError as err:
        msg = f'{what} {str(p)!r} does not exist'
        raise MapFileError(msg) from err
    except (OSError, UnicodeDecodeError) as err:
        msg = f'{what} {str(p)!r} cannot be read: {err}'
        raise MapFileError(msg) from err
    try:
        doc = yaml.safe_load(text)
    except yaml.YAMLError as err:
        msg = f'{what} {str(p)!r} is not valid YAML: {str(err).splitlines()[0]}'
        raise MapFileError(msg) from err
    if not isinstance(doc, dict):
        msg = f'{what} {str(p)!r} must hold a mapping of fields, got {type(doc).__name__}'
        raise MapFileError(msg)
    return doc


def parse_positive(value: Any, name: str, source: str) -> float:
    if isinstance(value, bool):    # YAML's yes/true is not a number
        msg = f'{source}: field {name!r} must be a number, got {value!r}'
        raise MapFileError(msg)
    try:
        v = float(value)
    except (TypeError, ValueError) as err:
        msg = f'{source}: field {name!r} must be a number, got {value!r}'
        raise MapFileError(msg) from err
    if not (math.isfinite(v) and v > 0):
        msg = f'{source}: field {name!r} must be > 0, got {value!r}'
        raise MapFileError(msg)
    return v


def _parse_fraction(value: Any, name: str, source: str) -> float:
    """A threshold in [0, 1] (MapFileError naming the field otherwise)."""
    ok = not isinstance(value, bool)
    try:
        v = float(value) if ok else math.nan
    except (TypeError, ValueError):
        v = math.nan
    if not (0.0 <= v <= 1.0):
        msg = f'{source}: field {name!r} must be a number from 0 to 1, got {value!r}'
        raise MapFileError(msg)
    return v


def _parse_negate(value: Any, source: str) -> bool:
    """nav2's negate: 0 / 1 (or a YAML boolean)."""
    if isinstance(value, bool) or value in (0, 1):
        return bool(value)
    msg = f'{source}: field \'negate\' must be 0 or 1, got {value!r}'
    raise MapFileError(msg)


def parse_origin(value: Any, source: str, name: str = 'origin') -> tuple[float, float, float]:
    if not isinstance(value, (list, tuple)) or len(value) != 3:
        msg = f'{source}: field {name!r} must be three numbers [x, y, yaw], got {value!r}'
        raise MapFileError(msg)
    try:
        out = tuple(float(v) for v in value)
    except (TypeError, ValueError) as err:
        msg = f'{source}: field {name!r} must be three numbers [x, y, yaw], got {value!r}'
        raise MapFileError(msg) from err
    if not all(math.isfinite(v) for v in out):
        msg = f'{source}: field {name!r} must be finite, got {value!r}'
        raise MapFileError(msg)
    return out  # type: ignore[return-value]


def read_image(path: str | os.PathLike[str], source: str) -> np.ndarray:
    """Read an image file unchanged (8/16 bit, grey/RGB/RGBA); errors name the file."""
    p = Path(path)
    if p.is_dir():
        msg = f'{source}: image {str(p)!r} is a directory, not an image file'
        raise MapFileError(msg)
    if not p.is_file():
        msg = f'{source}: image {str(p)!r} does not exist'
        raise MapFileError(msg)
    img = cv2.imread(str(p), cv2.IMREAD_UNCHANGED)
    if img is None or img.size == 0:
        msg = f'{source}: image {str(p)!r} cannot be decoded (empty, truncated or not an image)'
        raise MapFileError(msg)
    if (img.ndim == 2 or img.shape[2] == 3) and _has_exif(p):
        # IMREAD_UNCHANGED ignores the EXIF orientation a camera or phone scan records; the
        # drawing is what a viewer shows, so decode it again with the orientation applied
        # (that flag keeps depth and colour, and there is no alpha to lose).
        oriented = cv2.imread(str(p), cv2.IMREAD_ANYDEPTH | cv2.IMREAD_ANYCOLOR)
        if oriented is not None and oriented.dtype == img.dtype and oriented.size == img.size:
            img = oriented
    return img


def _has_exif(path: Path) -> bool:
    with open(path, 'rb') as handle:
        head = handle.read(1 << 16)
    return b'Exif' in head or head[:4] in (b'II*\x00', b'MM\x00*')


def pgm_maxval(path: str | os.PathLike[str]) -> int | None:
    """The maxval of a binary or ASCII PGM (P5 / P2) header, or None for another file."""
    try:
        with open(path, 'rb') as handle:
            head = handle.read(4096)
    except OSError:
        return None
    if head[:2] not in (b'P5', b'P2'):
        return None
    fields: list[bytes] = []
    for line in head[2:].split(b'\n'):
        fields.extend(line.split(b'#', 1)[0].split())
        if len(fields) >= 3:
            break
    try:
        return int(fields[2])
    except (IndexError, ValueError):
        return None


def image_shade_and_alpha(img: np.ndarray, maxval: int | None = None
                          ) -> tuple[np.ndarray, np.ndarray | None]:
    """Shade in [0, 255] (float, mean of colour channels) and alpha in [0, 1] (or None).

    16-bit data is scaled by its ``maxval`` (a PGM header's; default 65535), as nav2's image
    library does: a 16-bit PGM with maxval 1000 has white at 1000."""
    scale = ((maxval or 65535) / 255.0) if img.dtype == np.uint16 else 1.0
    data = img.astype(np.float64) / scale
    if data.ndim == 2:
        return data, None
    channels = data.shape[2]
    if channels == 4:
        return data[:, :, :3].mean(axis=2), data[:, :, 3] / 255.0
    if channels == 2:  # grey + alpha
        return data[:, :, 0], data[:, :, 1] / 255.0
    return data[:, :, :3].mean(axis=2), None


@dataclass
class MapFile:
    """A loaded nav2 map: OccupancyGrid data and the continuous P(occupied), bottom row first."""

    spec: GridSpec
    data: np.ndarray          # int8 (height, width): 0..100, -1 unknown, nav2 semantics
    p_occ: np.ndarray         # float64 (height, width): occupancy probability from the shade
    unknown: np.ndarray       # bool (height, width): cells nav2 would call unknown
    origin_yaw: float = 0.0
    meta: dict[str, Any] = field(default_factory=dict)


def load_map(yaml_path: str | os.PathLike[str]) -> MapFile:
    """Load a nav2 map_server YAML and its image."""
    src = str(yaml_path)
    doc = read_yaml_mapping(yaml_path)
    for key in ('image', 'resolution', 'origin'):
        if key not in doc:
            msg = f'map YAML {src!r}: missing field {key!r}'
            raise MapFileError(msg)
    res = parse_positive(doc['resolution'], 'resolution', f'map YAML {src!r}')
    ox, oy, oyaw = parse_origin(doc['origin'], f'map YAML {src!r}')
    mode = str(doc.get('mode', 'trinary'))
    if mode not in MODES:
        msg = f'map YAML {src!r}: field \'mode\' must be one of {MODES}, got {mode!r}'
        raise MapFileError(msg)
    negate = _parse_negate(doc.get('negate', 0), f'map YAML {src!r}')
    occ_th = _parse_fraction(doc.get('occupied_thresh', 0.65), 'occupied_thresh',
                             f'map YAML {src!r}')
    free_th = _parse_fraction(doc.get('free_thresh', 0.196), 'free_thresh', f'map YAML {src!r}')
    if mode != 'raw' and not free_th < occ_th:
        msg = (f'map YAML {src!r}: free_thresh ({free_th:g}) must be below occupied_thresh '
               f'({occ_th:g})')
        raise MapFileError(msg)
    img_path = Path(str(doc['image']))
    if not img_path.is_absolute():
        img_path = Path(yaml_path).parent / img_path
    img = read_image(img_path, f'map YAML {src!r}')
    shade, alpha = image_shade_and_alpha(img, pgm_maxval(img_path))
    if mode == 'trinary' and alpha is not None:
        # nav2 averages the opacity into the shade of a trinary map (transparent white reads
        # as occ 0.25), so a transparent pixel is not simply free
        shade = (3.0 * shade + 255.0 * alpha) / 4.0
    shade = np.flipud(shade)
    alpha = None if alpha is None else np.flipud(alpha)
    p_occ = shade / 255.0 if negate else (255.0 - shade) / 255.0
    if mode == 'raw':
        # nav2: the shade (0..255) is the cell's value; outside 0..100 it is unknown, as
        # map_saver writes unknown (-1) as 255
        raw = np.rint(shade).astype(np.int64)
        data = np.where((raw >= 0) & (raw <= 100), raw, -1).astype(np.int8)
        unknown = data < 0
    elif mode == 'trinary':
        data = trinary_values(p_occ, occ_th, free_th)
        unknown = data == -1
    else:
        data = np.full(p_occ.shape, -1, dtype=np.int8)
        mid = (p_occ >= free_th) & (p_occ <= occ_th)
        span = occ_th - free_th
        if span > 0:
            data[mid] = np.rint((p_occ[mid] - free_th) / span * 100.0).astype(np.int8)
        data[p_occ > occ_th] = 100
        data[p_occ < free_th] = 0
        unknown = np.zeros(p_occ.shape, dtype=bool)
        if alpha is not None:
            unknown = alpha < 1.0
            data[unknown] = -1
    h, w = p_occ.shape
    spec = GridSpec(resolution=res, width=w, height=h, origin_x=ox, origin_y=oy)
    return MapFile(spec=spec, data=data, p_occ=np.ascontiguousarray(p_occ),
                   unknown=np.ascontiguousarray(unknown), origin_yaw=oyaw, meta=doc)


def shade_of(p_occ: np.ndarray, overwrite: bool = False) -> np.ndarray:
    """The picture shade rint(255 * (1 - p_occ)) as uint8, p_occ clipped to [0, 1].

    Computed in one float64 buffer (``p_occ`` itself with ``overwrite``), not one per step: on
    a map of tens of millions of cells each step's temporary is hundreds of MB, at the end of
    a run that holds the filter too."""
    buf = np.clip(p_occ, 0.0, 1.0, out=p_occ if overwrite else None)
    np.subtract(1.0, buf, out=buf)
    np.multiply(255.0, buf, out=buf)
    np.rint(buf, out=buf)
    return buf.astype(np.uint8)


def save_map(yaml_path: str | os.PathLike[str], p_occ: np.ndarray, spec: GridSpec,
             mode: str = 'trinary', unknown: np.ndarray | None = None,
             occupied_thresh: float = 0.65, free_thresh: float = 0.25,
             origin_yaw: float = 0.0) -> tuple[Path, Path]:
    """Write ``p_occ`` (bottom row first) as a nav2 map: YAML + PGM beside it, atomically.

    ``trinary``: map_saver's picture (0 occupied, 254 free, 205 unknown) with the given
    thresholds. ``scale``: the graded probability as shade 255 * (1 - p_occ), thresholds 1.0 /
    0.0 so nav2 loads data = round(100 * p_occ); with ``unknown``, the picture is a PNG whose
    unknown cells are transparent (nav2's scale mode reads them as unknown; a PGM has no alpha,
    and a grey 0.5 would read back as an observed cell).
    """
    if p_occ.shape != spec.shape:
        msg = f'map shape {p_occ.shape} does not match grid {spec.shape}'
        raise MapFileError(msg)
    yaml_path = Path(yaml_path)
    with_alpha = mode == 'scale' and unknown is not None
    pgm_path = yaml_path.with_suffix('.png' if with_alpha else '.pgm')
    if mode == 'trinary':
        data = trinary_values(p_occ, occupied_thresh, free_thresh, unknown)
        img = np.full(p_occ.shape, 205, dtype=np.uint8)
        img[data == 0] = 254
        img[data == 100] = 0
        # The YAML's thresholds only steer loading: 0 -> occ 1.0, 254 -> 0.004, 205 -> 0.196.
        # free_thresh 0.196 (map_server's classic value) keeps 205 unknown on load; nav2's
        # saver default 0.25 would turn every unknown cell free.
        doc_th = (0.65, 0.196)
    elif mode == 'scale':
        if unknown is not None:
            img = shade_of(np.where(unknown, 0.5, p_occ), overwrite=True)
        else:
            img = shade_of(p_occ)
        if with_alpha:
            img = np.dstack([img, img, img, np.where(unknown, np.uint8(0), np.uint8(255))])
        doc_th = (1.0, 0.0)
    else:
        msg = f"map mode must be 'trinary' or 'scale' for writing, got {mode!r}"
        raise MapFileError(msg)
    with atomic_path(pgm_path) as tmp:
        if not cv2.imwrite(str(tmp), np.ascontiguousarray(np.flipud(img))):
            msg = f'cannot write map image {str(pgm_path)!r}'
            raise MapFileError(msg)
    doc = (f'image: {yaml_scalar(pgm_path.name)}\n'
           f'mode: {mode}\n'
           f'resolution: {spec.resolution!r}\n'
           f'origin: [{spec.origin_x!r}, {spec.origin_y!r}, {origin_yaw!r}]\n'
           f'negate: 0\n'
           f'occupied_thresh: {doc_th[0]!r}\n'
           f'free_thresh: {doc_th[1]!r}\n')
    write_text_atomic(yaml_path, doc)
    return yaml_path, pgm_path


def yaml_scalar(text: str) -> str:
    """``text`` as a YAML scalar: plain when it reads back as itself, else double-quoted
    (a file name such as '[draft] v2.pgm' or 'a:b #c.pgm' would otherwise be a list or a cut)."""
    try:
        plain = yaml.safe_load(f'k: {text}\n')
    except yaml.YAMLError:
        plain = None
    if isinstance(plain, dict) and plain.get('k') == text:
        return text
    return json.dumps(text, ensure_ascii=False)   # a JSON string is a YAML double-quoted one


# --- map state: the log-odds behind a map, for the discrepancy analysis ----------------------

MAP_STATE_ARRAYS = ('logodds', 'l0', 'counts')


@dataclass
class MapState:
    """Posterior log-odds, prior log-odds and observation counts of one map (bottom row first)."""

    spec: GridSpec
    logodds: np.ndarray
    l0: np.ndarray
    counts: np.ndarray


def save_map_state(path: str | os.PathLike[str], logodds: np.ndarray, l0: np.ndarray,
                   counts: np.ndarray, spec: GridSpec) -> Path:
    """Write ``map_state.npz`` (logodds, l0, counts, resolution, origin_x, origin_y) atomically."""
    for name, a in (('logodds', logodds), ('l0', l0), ('counts', counts)):
        if np.shape(a) != spec.shape:
            msg = f'map state {name} shape {np.shape(a)} does not match grid {spec.shape}'
            raise MapFileError(msg)
    path = Path(path)
    with atomic_path(path) as tmp:
        with open(tmp, 'wb') as handle:
            np.savez_compressed(handle, logodds=np.asarray(logodds, np.float32),
                                l0=np.asarray(l0, np.float32),
                                counts=np.asarray(counts, np.int32),
                                resolution=spec.resolution, origin_x=spec.origin_x,
                                origin_y=spec.origin_y)
    return path


def load_map_state(path: str | os.PathLike[str]) -> MapState:
    """Read a ``map_state.npz``; MapFileError naming the file and the field when unusable."""
    p = Path(path)
    if not p.is_file():
        msg = f'map state {str(p)!r} does not exist'
        raise MapFileError(msg)
    if p.stat().st_size == 0:
        msg = f'map state {str(p)!r} is empty'
        raise MapFileError(msg)
    try:
        z = np.load(p, allow_pickle=False)
        if not hasattr(z, 'files'):            # a plain .npy under the name
            raise ValueError('not an .npz archive')
        with z:
            arrays = {k: z[k] for k in z.files}
    except (OSError, ValueError, EOFError, zipfile.BadZipFile) as err:
        why = 'not an .npz archive' if 'pickle' in str(err) else str(err)
        msg = f'map state {str(p)!r} cannot be read (truncated or not a map state?): {why}'
        raise MapFileError(msg) from err
    for key in (*MAP_STATE_ARRAYS, 'resolution', 'origin_x', 'origin_y'):
        if key not in arrays:
            msg = f'map state {str(p)!r}: missing field {key!r}'
            raise MapFileError(msg)
    logodds = arrays['logodds'].astype(np.float64)
    if logodds.ndim != 2:
        msg = f'map state {str(p)!r}: field \'logodds\' must be 2-D, got shape {logodds.shape}'
        raise MapFileError(msg)
    h, w = logodds.shape
    try:
        spec = GridSpec(float(arrays['resolution']), w, h, float(arrays['origin_x']),
                        float(arrays['origin_y']))
    except ValueError as err:
        msg = f'map state {str(p)!r}: {err}'
        raise MapFileError(msg) from err
    for key in ('l0', 'counts'):
        if arrays[key].shape != logodds.shape:
            msg = (f'map state {str(p)!r}: field {key!r} has shape {arrays[key].shape}, '
                   f'expected {logodds.shape}')
            raise MapFileError(msg)
    return MapState(spec=spec, logodds=logodds, l0=arrays['l0'].astype(np.float64),
                    counts=arrays['counts'].astype(np.int64))
