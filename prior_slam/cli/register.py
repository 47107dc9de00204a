"""`prior-slam register PRIOR.yaml BAG -o OUT.yaml`: register a prior to a bag's first scans.

The drawing behind a prior is placed in the map frame by hand; the robot's first scans, at
their odometry poses from the start pose (``--initial-pose``, in that map frame), show where
the walls really are. The prior is moved by the rigid correction that brings its walls onto
the scans (core/registration.py) and written in the same format as `prior-slam prior`.

A prior on a coarse grid has its walls up to a cell from where they are drawn (a cell is a wall
wherever a wall pixel falls in it), and the fit inherits that; ``--fit-prior`` fits the same
drawing made on a finer grid instead and moves PRIOR by what that fit finds. ``--plan`` also
writes the drawing's plan YAML with its origin moved by the correction (NAME_plan.yaml): a
prior rebuilt from it with `prior-slam prior` has its walls rasterised afresh where the
correction puts them, instead of resampled.
"""
from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path
from typing import Any

from prior_slam.errors import ConfigError


def add_arguments(parser: argparse.ArgumentParser) -> None:
    from prior_slam.cli.slam import add_bag_arguments
    from prior_slam.core.registration import RegistrationConfig

    d = RegistrationConfig()
    parser.add_argument('prior', type=Path, help='prior YAML made by `prior-slam prior`')
    parser.add_argument('bag', help='rosbag2 directory (or ROS 1 .bag) with scans and odometry')
    parser.add_argument('-o', '--output', type=Path, required=True,
                        help='output stem or YAML: writes NAME.yaml, .pgm, .npy and .png')
    parser.add_argument('--scans', type=int, default=d.scans, metavar='K',
                        help=f'register to the first K scans that hold a hit (default '
                             f'{d.scans})')
    parser.add_argument('--fit-prior', type=Path, metavar='FINE.yaml',
                        help='fit this prior instead (the same drawing, same placement, made '
                             'on a finer grid, e.g. a quarter of the cell size) and move PRIOR '
                             'by the correction it gives')
    parser.add_argument('--plan', type=Path, metavar='PLAN.yaml',
                        help='the plan YAML PRIOR was made from: also write NAME_plan.yaml, '
                             'the same drawing placed by the correction (origin moved), to '
                             'rebuild the prior from with `prior-slam prior`')
    parser.add_argument('--initial-pose', nargs=3, type=float, metavar=('X', 'Y', 'YAW'),
                        default=(0.0, 0.0, 0.0),
                        help='the robot\'s pose in the map frame at the bag\'s first odometry '
                        'message (m, m, rad), as for `prior-slam slam`')
    add_bag_arguments(parser)
    parser.add_argument('--min-inlier-fraction', type=float, default=d.min_inlier_fraction,
                        help='refuse the result when fewer end points end on a prior wall '
                             f'(default {d.min_inlier_fraction})')
    parser.add_argument('--max-shift', type=float, default=d.max_shift, metavar='M',
                        help='refuse a correction that moves the walls seen by more than this '
                             f'(default {d.max_shift} m; a drawing turned about a far corner '
                             'moves them further than its error near the robot)')
    parser.add_argument('--max-yaw', type=float, default=d.max_yaw, metavar='DEG',
                        help=f'refuse a larger turn (default {d.max_yaw} deg)')
    parser.add_argument('--as-drawn', action='store_true',
                        help='do not try the drawing at other scales, mirrored or turned (by '
                             'default a reading that fits clearly better refuses the result '
                             'and is named)')
    parser.add_argument('--rigid', action='store_true',
                        help="keep the scans at their odometry poses (do not refine them)")
    parser.add_argument('--force', action='store_true', help='overwrite existing outputs')


def run(args: argparse.Namespace) -> int:
    from prior_slam.cli.slam import depth_config as depth_options
    from prior_slam.core.registration import (RegistrationConfig, RegistrationError,
                                              apply_correction, register_prior)
    from prior_slam.io.atomic import refuse_existing, write_text_atomic
    from prior_slam.io.prior_file import load_prior, prior_paths, save_prior
    from prior_slam.offline import read_first_scans

    if args.scans < 1:
        msg = f'--scans must be >= 1, got {args.scans}'
        raise ConfigError(msg)
    from prior_slam.cli import check_pose_yaw

    pose = check_pose_yaw(args.initial_pose, '--initial-pose')
    cfg = RegistrationConfig(scans=args.scans, min_inlier_fraction=args.min_inlier_fraction,
                             refine_poses=not args.rigid, max_shift=args.max_shift,
                             max_yaw=args.max_yaw, alternatives=not args.as_drawn)
    cfg.validate()
    paths = prior_paths(args.output)
    plan = None
    if args.plan is not None:
        paths['plan'] = paths['yaml'].with_name(paths['yaml'].stem + '_plan.yaml')
        plan = _read_plan(args.plan)
    for p in paths.values():
        refuse_existing(p, args.force)
    if not Path(args.prior).is_file():
        msg = f'prior {str(args.prior)!r} does not exist'
        raise ConfigError(msg)
    prior = load_prior(args.prior)
    if plan is not None:
        _check_plan_places(args.plan, plan[2], prior.spec)
    fit = prior
    if args.fit_prior is not None:
        if not Path(args.fit_prior).is_file():
            msg = f'--fit-prior {str(args.fit_prior)!r} does not exist'
            raise ConfigError(msg)
        fit = load_prior(args.fit_prior)
        overlap = _overlap(prior.spec, fit.spec)
        if overlap < 0.5:
            msg = (f'--fit-prior {str(args.fit_prior)!r} covers {overlap:.0%} of the prior\'s '
                   f'area: it is not the same drawing in the same place')
            raise ConfigError(msg)
    warnings: list[str] = []
    notes: list[str] = []
    scans, poses = read_first_scans(args.bag, args.scans, pose, args.scan_topic,
                                    args.odom_topic, args.depth_topic, args.camera_info_topic,
                                    tuple(args.sensor_pose) if args.sensor_pose else None,
                                    depth_config=depth_options(args), warnings=warnings,
                                    notes=notes)
    for note in notes:
        print(f'note: {note}', file=sys.stderr)
    for warning in warnings:
        print(f'warning: {warning}', file=sys.stderr)
    try:
        reg = register_prior(fit, scans, poses, cfg)
    except RegistrationError as err:
        if not warnings:
            raise
        # the fit sees the scans where the assumed mounting puts them: say so with the refusal
        msg = f'{err}; but first check the scanner\'s mounting: {"; ".join(warnings)}'
        raise RegistrationError(msg) from err
    save_prior(args.output, apply_correction(prior, reg))
    if plan is not None:
        write_text_atomic(paths['plan'], _moved_plan(plan[0], plan[1], reg))
    d = reg.diagnostics
    print(f'{paths["yaml"]}: correction dx {reg.dx:+.3f} m, dy {reg.dy:+.3f} m, '
          f'dyaw {math.degrees(reg.dyaw):+.2f} deg about ({reg.centre[0]:.3f}, '
          f'{reg.centre[1]:.3f}) (the grid centre'
          + (f' of {args.fit_prior}, {fit.spec.resolution:g} m cells' if fit is not prior
             else '') + ')')
    print(f'{d["scans"]} scans, {d["points"]} end points ({d["points_used"]} used); within '
          f'{d["inlier_distance"]} m of a wall: {d["inlier_fraction_before"]:.2f} before, '
          f'{d["inlier_fraction_after"]:.2f} after; their RMS distance '
          f'{d["rms_before"]:.3f} m before, {d["rms_after"]:.3f} m after; '
          f'{d["iterations"] + d["iterations_joint"]} iterations; standard deviation '
          f'{d["sd_shift"]:.3f} m, {d["sd_yaw_deg"]:.2f} deg; constraint {d["constraint"]:.2f}')
    if plan is not None:
        print(f'{paths["plan"]}: {args.plan} placed by the correction; rebuild the prior from '
              f'it with `prior-slam prior` for walls rasterised afresh')
    return 0


def _read_plan(plan_yaml: Path) -> tuple[dict[str, Any], tuple[float, float, float], Any]:
    """The plan YAML's fields, its image named by an absolute path (the moved copy lives
    elsewhere), its origin and the loaded plan; read before the fit, so a bad plan costs no
    work."""
    from prior_slam.io.mapio import parse_origin, read_yaml_mapping
    from prior_slam.io.plan import load_plan

    if not Path(plan_yaml).is_file():
        msg = f'--plan {str(plan_yaml)!r} does not exist'
        raise ConfigError(msg)
    # the whole plan must load (its image decodes), as the copy will
    loaded = load_plan(plan_yaml)
    doc = read_yaml_mapping(plan_yaml, what='plan YAML')
    src = f'plan YAML {str(plan_yaml)!r}'
    if 'image' not in doc:
        msg = f"{src}: missing field 'image'"
        raise ConfigError(msg)
    origin = parse_origin(doc.get('origin', [0.0, 0.0, 0.0]), src)
    image = Path(str(doc['image']))
    if not image.is_absolute():
        image = (Path(plan_yaml).parent / image).resolve()
    return {**doc, 'image': str(image)}, origin, loaded


def _check_plan_places(plan_yaml: Path, plan: Any, spec: Any) -> None:
    """Refuse a plan that does not put the drawing where the prior has it.

    The moved plan is the plan YAML's own placement moved by the correction, so it is right
    only if the prior was made from that very placement. A prior made with `prior-slam prior
    --origin` or `--plan-resolution` (or from another plan) was placed otherwise, and moving
    the YAML's origin would place the drawing wrongly, silently. The grid a plan gives is
    exact (its origin is the drawing's corner, or the rotated drawing's lowest corner), so the
    comparison needs no tolerance beyond rounding.
    """
    from prior_slam.core.prior import plan_grid_spec

    want = plan_grid_spec(plan, spec.resolution)
    tol = 1e-6
    same_origin = (abs(want.origin_x - spec.origin_x) <= tol
                   and abs(want.origin_y - spec.origin_y) <= tol)
    if (want.width, want.height) == (spec.width, spec.height) and same_origin:
        return
    msg = (f'--plan {str(plan_yaml)!r} does not place the drawing where the prior has it: at '
           f'the prior\'s {spec.resolution:g} m cells it gives {want.width} x {want.height} cells '
           f'from ({want.origin_x:.3f}, {want.origin_y:.3f}), the prior has {spec.width} x '
           f'{spec.height} from ({spec.origin_x:.3f}, {spec.origin_y:.3f}); give the plan YAML '
           f'the prior was made from (a prior made with --origin or --plan-resolution needs a '
           f'plan YAML with that origin and resolution)')
    raise ConfigError(msg)


def _moved_plan(doc: dict[str, Any], origin: tuple[float, float, float], reg: Any) -> str:
    """The plan YAML text with its origin moved by the correction."""
    import yaml

    from prior_slam.core.registration import moved_origin

    moved = [round(v, 6) for v in moved_origin(origin, reg.matrix())]
    return yaml.safe_dump({**doc, 'origin': moved}, sort_keys=False)


def _overlap(a: Any, b: Any) -> float:
    """Share of grid ``a``'s area that grid ``b`` covers."""
    ax0, ay0 = a.origin_x, a.origin_y
    ax1, ay1 = ax0 + a.size_m[0], ay0 + a.size_m[1]
    bx0, by0 = b.origin_x, b.origin_y
    bx1, by1 = bx0 + b.size_m[0], by0 + b.size_m[1]
    w = max(0.0, min(ax1, bx1) - max(ax0, bx0))
    h = max(0.0, min(ay1, by1) - max(ay0, by0))
    return w * h / ((ax1 - ax0) * (ay1 - ay0))
