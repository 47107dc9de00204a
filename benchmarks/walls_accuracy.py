"""Wall extraction accuracy on real floor plans with metric wall ground truth.

Reads the MLSTRUCT-FP test floors (../shared/datasets/floorplans_mlstruct_fp: wall rectangles
in metres, px/m scale per floor), rasterises the rectangles as the truth, runs both extraction
modes and prints wall-pixel IoU, precision and recall per floor, against the targets
(IoU >= 0.7 on the structural floors 748 and 1058, >= 0.5 on the full drawing 302). With
--wrs-picture it also extracts the walls of the single-line WRS arena blueprint
(ros_maps/wrs2020_arena_map_and_blueprint) and writes the drawing beside its walls.

    .venv/bin/python benchmarks/walls_accuracy.py [--datasets DIR] [--floors 302 748]
        [--shrink 2] [--pictures DIR] [--wrs-picture docs/images/walls_wrs_blueprint.png]
"""
from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

import cv2
import numpy as np

from prior_slam.core.walls import WallConfig, extract_walls
from prior_slam.io.plan import FloorPlan, image_to_ink
from prior_slam.errors import PriorSlamError
from prior_slam.io.atomic import atomic_path, refuse_existing
from prior_slam.io.mapio import read_image

REPO = Path(__file__).resolve().parents[1]
DEFAULT_DATASETS = Path(os.environ.get('PRIOR_SLAM_DATASETS', REPO.parent / 'shared' / 'datasets'))
FOLDER = 'floorplans_mlstruct_fp'
WRS = 'ros_maps/wrs2020_arena_map_and_blueprint/wrs-arena-blueprint.jpg'
TARGETS = {'302': 0.5, '748': 0.7, '1058': 0.7}


def load_floors(root: Path) -> tuple[dict, dict]:
    doc = json.loads((root / FOLDER / 'fp.json').read_text())
    return doc['floor'], doc['rect']


def floor_plan(root: Path, floor: dict, shrink: int = 1) -> FloorPlan:
    """A FloorPlan for one floor: 1 / scale metres per pixel, rows from the top = -y * scale.

    ``shrink`` > 1 composites the drawing onto white paper and shrinks it by that factor (by
    area) in memory first: a quicker, coarser copy of the same floor.
    """
    path = root / FOLDER / floor['image']
    img = read_image(path, str(path))
    if shrink > 1:
        if img.ndim == 3 and img.shape[2] == 4 and img.dtype == np.uint8:
            a = cv2.merge([img[:, :, 3]] * 3)
            img = cv2.add(cv2.multiply(img[:, :, :3], a, scale=1.0 / 255.0),
                          cv2.bitwise_not(a))
        img = cv2.resize(img, (img.shape[1] // shrink, img.shape[0] // shrink),
                         interpolation=cv2.INTER_AREA)
    rgb, ink = image_to_ink(img)
    res = shrink / float(floor['scale'])
    h = ink.shape[0]
    return FloorPlan(path=path, image_path=path, rgb=rgb, ink=ink, resolution=res,
                     origin=(0.0, -h * res, 0.0))


def truth_mask(shape: tuple[int, int], rects: dict, floor_id: str, scale: float) -> np.ndarray:
    """Rasterise the floor's wall rectangles (metres) onto the drawing's pixels."""
    out = np.zeros(shape, dtype=np.uint8)
    shift = 4
    for r in rects.values():
        if str(r['floorID']) != str(floor_id):
            continue
        pts = np.stack([np.asarray(r['x']) * scale, -np.asarray(r['y']) * scale], axis=1)
        cv2.fillPoly(out, [np.rint(pts * (1 << shift)).astype(np.int32)], 1, cv2.LINE_8, shift)
    return out.astype(bool)


def scores(pred: np.ndarray, truth: np.ndarray) -> tuple[float, float, float]:
    tp = float(np.count_nonzero(pred & truth))
    fp = float(np.count_nonzero(pred & ~truth))
    fn = float(np.count_nonzero(~pred & truth))
    iou = tp / (tp + fp + fn) if tp + fp + fn else 0.0
    precision = tp / (tp + fp) if tp + fp else 0.0
    recall = tp / (tp + fn) if tp + fn else 0.0
    return iou, precision, recall


def evaluate(root: Path, floor_id: str, mode: str, config: WallConfig | None = None
             ) -> tuple[float, float, float, float]:
    floors, rects = load_floors(root)
    plan = floor_plan(root, floors[floor_id])
    truth = truth_mask(plan.shape, rects, floor_id, float(floors[floor_id]['scale']))
    t0 = time.perf_counter()
    pred = extract_walls(plan, mode, config)
    dt = time.perf_counter() - t0
    return (*scores(pred, truth), dt)


def wrs_picture(root: Path, out: Path, force: bool = False) -> None:
    """The WRS blueprint (a dimensioned 6 m wide room: its width spans 6 m) and its walls."""
    refuse_existing(out, force, 'picture')
    path = root / WRS
    img = read_image(path, str(path))
    rgb, ink = image_to_ink(img)
    plan = FloorPlan(path=path, image_path=path, rgb=rgb, ink=ink,
                     resolution=6.0 / ink.shape[1])
    t0 = time.perf_counter()
    walls = extract_walls(plan)
    dt = time.perf_counter() - t0
    bgr = np.ascontiguousarray(rgb[:, :, ::-1])
    over = bgr.copy()
    over[walls] = (40, 40, 220)
    gap = np.full((bgr.shape[0], 16, 3), 255, np.uint8)
    out.parent.mkdir(parents=True, exist_ok=True)
    with atomic_path(out) as tmp:
        if not cv2.imwrite(str(tmp), np.hstack([bgr, gap, over])):
            raise OSError(f'cannot write {out}')
    print(f'WRS blueprint: {np.count_nonzero(walls)} wall pixels of {walls.size}, '
          f'{dt:.2f} s -> {out}')


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument('--datasets', type=Path, default=DEFAULT_DATASETS)
    ap.add_argument('--floors', nargs='*', default=None)
    ap.add_argument('--shrink', type=int, default=1,
                    help='shrink each drawing by this factor in memory first (tests use 2)')
    ap.add_argument('--pictures', type=Path, default=None,
                    help='write truth/prediction overlays (green truth, red extra, blue missed)')
    ap.add_argument('--wrs-picture', type=Path, default=None,
                    help='write the WRS blueprint beside its extracted walls to this PNG')
    ap.add_argument('--force', action='store_true', help='overwrite an existing --wrs-picture')
    args = ap.parse_args(argv)
    if not (args.datasets / FOLDER / 'fp.json').is_file():
        print(f'no {FOLDER}/fp.json under {args.datasets}', file=sys.stderr)
        return 2
    if args.wrs_picture is not None:
        try:
            refuse_existing(args.wrs_picture, args.force, 'picture')
        except PriorSlamError as err:
            print(err, file=sys.stderr)
            return 2
    floors, rects = load_floors(args.datasets)
    ids = args.floors or sorted(floors, key=int)
    print(f'{"floor":>6} {"mode":>10} {"IoU":>6} {"prec":>6} {"recall":>6} {"time s":>7}  target')
    for fid in ids:
        plan = floor_plan(args.datasets, floors[fid], args.shrink)
        truth = truth_mask(plan.shape, rects, fid, float(floors[fid]['scale']) / args.shrink)
        for mode in ('extracted', 'as_is'):
            t0 = time.perf_counter()
            pred = extract_walls(plan, mode)
            dt = time.perf_counter() - t0
            iou, p, r = scores(pred, truth)
            target = ''
            if mode == 'extracted' and fid in TARGETS:
                met = 'met' if iou >= TARGETS[fid] else 'MISSED'
                target = f'IoU >= {TARGETS[fid]} {met}'
            print(f'{fid:>6} {mode:>10} {iou:6.3f} {p:6.3f} {r:6.3f} {dt:7.2f}  {target}',
                  flush=True)
            if args.pictures is not None and mode == 'extracted':
                args.pictures.mkdir(parents=True, exist_ok=True)
                pic = np.full((*plan.shape, 3), 255, np.uint8)
                pic[pred & truth] = (0, 160, 0)
                pic[pred & ~truth] = (0, 0, 255)
                pic[~pred & truth] = (255, 0, 0)
                cv2.imwrite(str(args.pictures / f'walls_eval_{fid}.png'), pic)
    if args.wrs_picture is not None:
        if (args.datasets / WRS).is_file():
            try:
                wrs_picture(args.datasets, args.wrs_picture, args.force)
            except PriorSlamError as err:
                print(err, file=sys.stderr)
                return 2
        else:
            print(f'no {WRS} under {args.datasets}', file=sys.stderr)
    return 0


if __name__ == '__main__':
    sys.exit(main())
