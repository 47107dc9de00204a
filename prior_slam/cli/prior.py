"""`prior-slam prior PLAN.yaml -o DIR/NAME`: the informative prior grid of a floor plan."""
from __future__ import annotations

import argparse
import sys
import dataclasses
import math
from pathlib import Path

import numpy as np

from prior_slam.cli.walls import wall_config, wall_options
from prior_slam.core.prior import (KEEP_AWAY, OUTSIDE, PRIOR_MODES, PriorConfig, build_prior)
from prior_slam.core.walls import MODES as EXTRACTIONS
from prior_slam.errors import ConfigError
from prior_slam.io.atomic import refuse_existing
from prior_slam.io.plan import load_plan
from prior_slam.io.prior_file import prior_paths, save_prior


def add_arguments(parser: argparse.ArgumentParser) -> None:
    d = PriorConfig()
    parser.add_argument('plan', type=Path, help='floor-plan YAML (image, resolution, origin)')
    parser.add_argument('-o', '--output', type=Path, required=True,
                        help='output stem DIR/NAME: writes NAME.yaml, .pgm, .npy and .png')
    parser.add_argument('--force', action='store_true', help='overwrite existing outputs')
    g = parser.add_argument_group('prior (p_wall, p_space: probability the cell is EMPTY)')
    g.add_argument('--resolution', type=float, default=d.resolution,
                   help=f'grid cell size in metres (default {d.resolution})')
    g.add_argument('--wall-fraction', type=float, default=d.wall_fraction,
                   help='a cell is a wall if its wall-pixel fraction >= this (default 0: any)')
    g.add_argument('--p-wall', type=float, default=d.p_wall,
                   help=f'P(empty) of wall cells (default {d.p_wall})')
    g.add_argument('--p-space', type=float, default=d.p_space,
                   help=f'P(empty) of free cells (default {d.p_space})')
    g.add_argument('--keep-away', choices=KEEP_AWAY, default=d.keep_away,
                   help='keep values off 0 and 1: clamp to [0.1, 0.9] (default) or multiply by 0.9')
    g.add_argument('--outside', choices=OUTSIDE, default=d.outside,
                   help='outside the building outline: unknown (0.5, default) or space')
    g.add_argument('--mode', choices=PRIOR_MODES, default=d.mode,
                   help='informative (default) or uninformative (0.5 everywhere)')
    g.add_argument('--extraction', choices=EXTRACTIONS, default=d.extraction,
                   help='walls extracted (default) or the drawing as_is')
    g.add_argument('--allow-unusual', action='store_true',
                   help='accept p_wall / p_space outside 0 < p_wall < 0.5 < p_space < 1')
    g.add_argument('--max-door-width', type=float, default=d.max_door_width,
                   help=f'gaps the building outline bridges, metres (default {d.max_door_width})')
    pose = parser.add_argument_group('plan pose and scale (override the plan YAML)')
    pose.add_argument('--origin', nargs='+', default=None, metavar='V',
                      help='x y yaw of the drawing\'s bottom-left corner in the map frame')
    pose.add_argument('--plan-resolution', type=float, default=None,
                      help='metres per plan pixel')
    wall_options(parser)


def parse_origin_arg(values: list[str]) -> tuple[float, float, float]:
    text = ' '.join(values).replace(',', ' ').split()
    try:
        nums = tuple(float(v) for v in text)
    except ValueError as err:
        msg = f"field 'origin' must be three numbers x y yaw, got {' '.join(values)!r}"
        raise ConfigError(msg) from err
    if len(nums) != 3 or not all(math.isfinite(v) for v in nums):
        msg = f"field 'origin' must be three finite numbers x y yaw, got {' '.join(values)!r}"
        raise ConfigError(msg)
    return nums  # type: ignore[return-value]


def run(args: argparse.Namespace) -> int:
    # Check everything before reading the drawing or writing anything.
    cfg = PriorConfig(resolution=args.resolution, wall_fraction=args.wall_fraction,
                      p_wall=args.p_wall, p_space=args.p_space, keep_away=args.keep_away,
                      outside=args.outside, mode=args.mode, extraction=args.extraction,
                      allow_unusual=args.allow_unusual, max_door_width=args.max_door_width)
    origin = parse_origin_arg(args.origin) if args.origin is not None else None
    if args.plan_resolution is not None and not (math.isfinite(args.plan_resolution)
                                                 and args.plan_resolution > 0):
        msg = f"field 'plan_resolution' must be > 0, got {args.plan_resolution!r}"
        raise ConfigError(msg)
    cfg.validate()
    paths = prior_paths(args.output)
    for p in paths.values():
        refuse_existing(p, args.force)
    plan = load_plan(args.plan)
    if origin is not None:
        plan = dataclasses.replace(plan, origin=origin)
    if args.plan_resolution is not None:
        plan = dataclasses.replace(plan, resolution=float(args.plan_resolution))
    cfg.walls = wall_config(args, plan)
    cfg.validate()
    prior = build_prior(plan, cfg)
    save_prior(args.output, prior)
    if cfg.mode == 'informative':
        from prior_slam.core.outline import prior_warnings

        extent = (plan.rgb.shape[1] * plan.resolution, plan.rgb.shape[0] * plan.resolution)
        where = "the plan's resolution (--plan-resolution)"
        for warning in prior_warnings(prior.walls, prior.inside, extent, cfg.max_door_width,
                                      resolution_option=where):
            print(f'prior-slam prior: warning: {warning}', file=sys.stderr)
    s = prior.spec
    print(f'{paths["yaml"]}: {s.width} x {s.height} cells of {s.resolution} m, origin '
          f'({s.origin_x:.3f}, {s.origin_y:.3f}); {np.count_nonzero(prior.walls)} wall cells, '
          f'{np.count_nonzero(prior.unknown)} unknown; also {paths["npy"].name}, '
          f'{paths["pgm"].name}, {paths["png"].name}')
    return 0
