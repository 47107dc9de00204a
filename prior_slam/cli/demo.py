"""`prior-slam demo`: the arena bag through the real nodes with both priors, scored and drawn."""
from __future__ import annotations

import argparse
from pathlib import Path


def add_arguments(parser: argparse.ArgumentParser) -> None:
    from prior_slam.demo import DemoOptions

    d = DemoOptions()
    parser.add_argument('--bag', type=Path, default=d.bag,
                        help=f'bag to replay, with <BAG>_truth.yaml beside it (default {d.bag})')
    parser.add_argument('--plan', type=Path, default=d.plan,
                        help=f'floor plan of the informative prior (default {d.plan})')
    parser.add_argument('--output', '-o', type=Path, default=d.output,
                        help=f'results folder (default {d.output})')
    parser.add_argument('--rate', type=float, default=d.rate,
                        help=f'replay speed factor (default {d.rate:g})')
    parser.add_argument('--set', dest='sets', action='append', default=[],
                        metavar='NODE.PARAM=VALUE', help='parameter override for both runs')
    parser.add_argument('--config', type=Path, help='bringup YAML (default: the package one)')
    parser.add_argument('--force', action='store_true',
                        help='replace --output even if the demo did not make it')
    parser.add_argument('--verbose', action='store_true',
                        help="show the nodes' output (default: written to nodes.log)")


def run(args: argparse.Namespace) -> int:
    from prior_slam.demo import DemoOptions, run_demo

    opts = DemoOptions(bag=args.bag, output=args.output, plan=args.plan, rate=args.rate,
                       force=args.force, config=args.config, sets=list(args.sets),
                       quiet=not args.verbose)
    return run_demo(opts)
