"""`prior-slam walls PLAN.yaml -o DIR`: the wall mask of a floor plan and a preview picture."""
from __future__ import annotations

import argparse
from pathlib import Path

import cv2
import numpy as np

from prior_slam.core.walls import MODES, WallConfig, extract_walls, plan_wall_config
from prior_slam.errors import MapFileError
from prior_slam.io.atomic import atomic_path, refuse_existing
from prior_slam.io.plan import FloorPlan, load_plan


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument('plan', type=Path, help='floor-plan YAML (image, resolution, origin)')
    parser.add_argument('-o', '--output', type=Path, required=True,
                        help='output folder for walls.png and walls_preview.png')
    parser.add_argument('--mode', choices=MODES, default='extracted',
                        help="'extracted' keeps only walls (default); 'as_is': every dark pixel")
    parser.add_argument('--force', action='store_true', help='overwrite existing outputs')
    wall_options(parser)


def wall_options(parser: argparse.ArgumentParser) -> None:
    """Options of WallConfig, in metres (shared with `prior-slam prior`)."""
    g = parser.add_argument_group('wall extraction (lengths in metres)')
    d = WallConfig()
    g.add_argument('--min-wall-thickness', type=float, default=None,
                   help=f'thinnest wall drawn (default {d.min_wall_thickness})')
    g.add_argument('--max-wall-thickness', type=float, default=None,
                   help=f'thickest wall; widest outline gap filled (default {d.max_wall_thickness})')
    g.add_argument('--min-wall-length', type=float, default=None,
                   help=f'shorter pieces are dropped (default {d.min_wall_length})')
    g.add_argument('--max-text-size', type=float, default=None,
                   help=f'ink pieces fitting in this box are annotation (default {d.max_text_size})')
    g.add_argument('--binarisation', choices=('fraction', 'otsu'), default=None,
                   help=f'ink threshold rule (default {d.binarisation})')


def wall_config(args: argparse.Namespace, plan: FloorPlan | None = None) -> WallConfig:
    """WallConfig from the plan YAML's optional ``walls:`` section, then the command line."""
    values: dict[str, object] = {}
    for name in ('min_wall_thickness', 'max_wall_thickness', 'min_wall_length',
                 'max_text_size', 'binarisation'):
        v = getattr(args, name, None)
        if v is not None:
            values[name] = v
    if plan is None:
        return WallConfig.from_mapping(values)
    return plan_wall_config(plan, values)


def preview(plan: FloorPlan, walls: np.ndarray) -> np.ndarray:
    """BGR picture: the drawing faded, walls in solid red over it (uint8 throughout: a
    10000 x 8000 px drawing in float would take gigabytes)."""
    bgr = np.ascontiguousarray(plan.rgb[:, :, ::-1])
    img = cv2.addWeighted(bgr, 0.45, np.full_like(bgr, 255), 0.55, 0.0)
    img[walls] = (30, 30, 220)
    return img


def run(args: argparse.Namespace) -> int:
    out = Path(args.output)
    targets = [out / 'walls.png', out / 'walls_preview.png']
    for t in targets:
        refuse_existing(t, args.force)
    plan = load_plan(args.plan)
    cfg = wall_config(args, plan)
    walls = extract_walls(plan, args.mode, cfg)
    for target, img in zip(targets, (walls.astype(np.uint8) * 255, preview(plan, walls))):
        with atomic_path(target) as tmp:
            if not cv2.imwrite(str(tmp), img):
                msg = f'cannot write {str(target)!r}'
                raise MapFileError(msg)
    h, w = walls.shape
    print(f'{targets[0]}: {w} x {h} px, {np.count_nonzero(walls) / walls.size:.1%} wall '
          f'({args.mode}); preview {targets[1]}')
    return 0
