"""Prior grids on disk: a nav2 map (YAML + PGM, ``mode: scale``), the exact floats, a picture.

``save_prior('out/office', prior)`` writes

- ``office.yaml`` + ``office.pgm``: a nav2 map_server map with graded values (``mode: scale``,
  thresholds 1.0 / 0.0), so map_server loads data = round(100 * P(occupied)); unknown cells are
  written as 0.5;
- ``office.npy``: the exact float64 P(occupied), bottom row first, with NaN where unknown;
- ``office.png``: a picture (white free, black wall, mid grey unknown, top row first).

``load_prior`` reads the exact ``.npy`` when it lies beside the YAML and matches the grid's
size, else the PGM through nav2's rules (within the 1% quantisation); any nav2 map YAML loads.
"""
from __future__ import annotations

import os
from pathlib import Path

import cv2
import numpy as np

from prior_slam.core.prior import PriorGrid
from prior_slam.errors import MapFileError
from prior_slam.io.atomic import atomic_path
from prior_slam.io.mapio import load_map, save_map

SUFFIXES = ('.yaml', '.pgm', '.npy', '.png')


def prior_paths(stem: str | os.PathLike[str]) -> dict[str, Path]:
    """The four files of a prior called ``stem`` (a path without suffix)."""
    text = os.fspath(stem)
    base = Path(text)
    if not base.name or base.name in ('.', '..') or text.endswith(('/', os.sep)) \
            or base.is_dir():
        msg = (f'output {text!r} must name the prior\'s files, not a folder: give a stem such '
               f'as {os.path.join(text or ".", "room")!r}')
        raise MapFileError(msg)
    if base.suffix in SUFFIXES:
        base = base.with_suffix('')
    return {s[1:]: base.with_name(base.name + s) for s in SUFFIXES}


def prior_picture(prior: PriorGrid) -> np.ndarray:
    """uint8 grey picture, top row first: shade 255 * (1 - P(occupied)), unknown 205."""
    img = np.rint(255.0 * (1.0 - np.clip(prior.p_occ, 0.0, 1.0))).astype(np.uint8)
    img[prior.unknown] = 205
    return np.ascontiguousarray(np.flipud(img))


def save_prior(stem: str | os.PathLike[str], prior: PriorGrid) -> dict[str, Path]:
    """Write NAME.yaml, NAME.pgm, NAME.npy and NAME.png atomically; returns their paths.

    Callers check for existing files first (io.atomic.refuse_existing): this overwrites.
    """
    paths = prior_paths(stem)
    exact = np.where(prior.unknown, np.nan, prior.p_occ).astype(np.float64)
    with atomic_path(paths['npy']) as tmp:
        with open(tmp, 'wb') as handle:
            np.save(handle, exact)
    with atomic_path(paths['png']) as tmp:
        if not cv2.imwrite(str(tmp), prior_picture(prior)):
            msg = f'cannot write prior picture {str(paths["png"])!r}'
            raise MapFileError(msg)
    # a prior's unknown is P 0.5 (no information): grey in the PGM, as nav2 and RViz show it
    # (the transparent-unknown PNG of a SLAM map would take NAME.png, the picture's name)
    save_map(paths['yaml'], np.where(prior.unknown, 0.5, prior.p_occ), prior.spec,
             mode='scale')
    return paths


def load_prior(yaml_path: str | os.PathLike[str]) -> PriorGrid:
    """A PriorGrid from a saved prior (exact floats when present) or any nav2 map YAML.

    Walls are the cells with P(occupied) > 0.5; ``inside`` is every known cell.
    """
    m = load_map(yaml_path)
    p = m.p_occ
    unknown = m.unknown.copy()
    if str(m.meta.get('mode', 'trinary')) == 'trinary':
        p = np.where(m.data < 0, 0.5, m.data.astype(np.float64) / 100.0)
    npy = Path(yaml_path).with_suffix('.npy')
    if npy.is_file():
        try:
            exact = np.load(npy, allow_pickle=False)
        except (OSError, ValueError) as err:
            msg = f'prior values {str(npy)!r} cannot be read: {err}'
            raise MapFileError(msg) from err
        # Trust the floats only if they describe this very grid (same size, same picture).
        if exact.shape == m.spec.shape and exact.dtype.kind == 'f':
            known = ~np.isnan(exact)
            approx = np.where(known, exact, 0.5)
            if np.all(np.abs(approx - np.where(unknown, 0.5, p)) <= 0.01 + 1e-9):
                p = approx
                unknown = ~known
    p = np.where(unknown, 0.5, p).astype(np.float64)
    return PriorGrid(p_occ=np.ascontiguousarray(p), spec=m.spec, walls=p > 0.5,
                     inside=~unknown, unknown=np.ascontiguousarray(unknown))
