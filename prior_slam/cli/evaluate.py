"""`prior-slam evaluate`: score a map (F2) or a trajectory (ATE, relations error).

    prior-slam evaluate map MAP.yaml --truth TRUTH.yaml [--unknown negative|ignore]
        [--threshold 0.5] [--positive occupied|free] [--snapshots DIR] [--json]
    prior-slam evaluate trajectory EST.tum (--relations REL | --reference REF.tum)
        [--no-align] [--tolerance S] [--json]

Maps on other extents or resolutions are compared on the truth's grid (see
prior_slam.evaluation). ``--json`` prints exactly one JSON object.
"""
from __future__ import annotations

import argparse
import json
import math
import sys

from prior_slam.errors import ConfigError


def _threshold(text: str) -> float:
    try:
        v = float(text)
    except ValueError as err:
        raise argparse.ArgumentTypeError(f'must be a number, got {text!r}') from err
    if not (0.0 < v < 1.0):
        raise argparse.ArgumentTypeError(f'must be in (0, 1), got {text!r}')
    return v


def _seconds(text: str) -> float:
    try:
        v = float(text)
    except ValueError as err:
        raise argparse.ArgumentTypeError(f'must be a number of seconds, got {text!r}') from err
    if not (math.isfinite(v) and v >= 0):
        raise argparse.ArgumentTypeError(f'must be >= 0 seconds, got {text!r}')
    return v


def add_arguments(parser: argparse.ArgumentParser) -> None:
    sub = parser.add_subparsers(dest='what', metavar='WHAT', required=True)
    m = sub.add_parser('map', help='F2, precision and recall of a map against the true grid')
    m.add_argument('map', help='map to score: nav2 YAML, .npy (YAML of the same stem beside '
                               'it) or a snapshot .npz')
    m.add_argument('--truth', required=True, help='true grid: nav2 YAML or .npy')
    m.add_argument('--unknown', choices=('negative', 'ignore'), default='negative',
                   help="the map's unknown cells count as predicted negative (default) or are "
                        'left out of the score')
    m.add_argument('--positive', choices=('occupied', 'free'), default='occupied',
                   help='the positive class (default occupied: walls)')
    m.add_argument('--threshold', type=_threshold, default=0.5,
                   help='a cell is predicted occupied when P(occupied) > this (default 0.5)')
    m.add_argument('--snapshots', metavar='DIR',
                   help="a run's folder (DIR/snapshots/map_*.npz): also F2 over time")
    m.add_argument('--json', action='store_true', help='print one JSON object')
    t = sub.add_parser('trajectory', help='ATE against a reference, or the relations error')
    t.add_argument('estimate', help='estimated trajectory, TUM format (t x y z qx qy qz qw)')
    g = t.add_mutually_exclusive_group(required=True)
    g.add_argument('--relations', help='relations file (t1 t2 x y z roll pitch yaw)')
    g.add_argument('--reference', help='reference trajectory, TUM format')
    t.add_argument('--no-align', action='store_true',
                   help='no SE(2) alignment: the frames are shared')
    t.add_argument('--tolerance', type=_seconds, default=0.05,
                   help='seconds a reference stamp may lie outside the estimate (default 0.05)')
    t.add_argument('--max-gap', type=_seconds, default=None, metavar='S',
                   help='seconds between two poses beyond which a stamp between them is left '
                        'out, not interpolated (default: max(1, 10 x the median spacing); 0: '
                        'no limit)')
    t.add_argument('--json', action='store_true', help='print one JSON object')


def _warn(report: dict) -> None:
    for text in report.get('warnings', ()):
        print(f'warning: {text}', file=sys.stderr)


def run(args: argparse.Namespace) -> int:
    from prior_slam import evaluation

    if args.what == 'map':
        report = evaluation.evaluate_map(args.map, args.truth, threshold=args.threshold,
                                         unknown=args.unknown, positive=args.positive,
                                         snapshots=args.snapshots)
        _warn(report)
        print(json.dumps(report) if args.json else evaluation.map_report_table(report))
        return 0
    if args.what == 'trajectory':
        from prior_slam.io.trajectory import read_relations, read_tum

        est = read_tum(args.estimate)
        ref = read_tum(args.reference) if args.reference else None
        read_warnings: list[str] = []
        rel = read_relations(args.relations, read_warnings) if args.relations else None
        report = evaluation.evaluate_trajectory(est, reference=ref, relations=rel,
                                                align=not args.no_align,
                                                tolerance=args.tolerance,
                                                max_gap=(math.inf if args.max_gap == 0
                                                         else args.max_gap))
        report['warnings'] = read_warnings + report.get('warnings', [])
        report['estimate'] = args.estimate
        report['reference' if ref is not None else 'relations_file'] = (args.reference
                                                                       or args.relations)
        _warn(report)
        print(json.dumps(report) if args.json else evaluation.trajectory_report_table(report))
        return 0
    msg = f'unknown evaluation {args.what!r}'
    raise ConfigError(msg)
