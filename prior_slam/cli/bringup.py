"""`prior-slam bringup`: the prior_slam nodes (and a bag player) as supervised processes."""
from __future__ import annotations

import argparse

# SIGINT / SIGTERM received before the supervisor takes the signals over (see early())
_EARLY_SIGNALS: list[int] = []


def _note(signum: int, _frame: object) -> None:
    _EARLY_SIGNALS.append(signum)


def early() -> None:
    """Record SIGINT / SIGTERM from the command's first moment, before its arguments are parsed
    and the run is planned; the supervisor takes over what came (a Ctrl-C then starts nothing,
    or stops what was started, as any Ctrl-C does, with no traceback from the middle of an
    import).

    SIGINT is caught even when bringup started with it ignored: a shell script's background
    job (``prior-slam bringup ... &``) starts so, and such a script stops it with ``kill -INT``,
    which must not be lost (nor honoured only once the nodes are up). ros2 launch catches it
    regardless too; a terminal's Ctrl-C does not reach a background job of an interactive
    shell, which runs it in a process group of its own.
    """
    import signal
    import threading

    if threading.current_thread() is threading.main_thread():
        for sig in (signal.SIGINT, signal.SIGTERM):
            signal.signal(sig, _note)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument('--bag', help='replay this bag (nodes use its /clock); without it the '
                        'nodes wait for a live robot and camera')
    parser.add_argument('--rate', type=float, default=1.0,
                        help='bag playback speed factor (default 1.0)')
    parser.add_argument('--start', type=float, default=0.0, metavar='S',
                        help='seconds of the bag to skip (default 0)')
    prior = parser.add_mutually_exclusive_group()
    prior.add_argument('--plan', metavar='PLAN.yaml',
                       help='build the informative prior from this floor plan')
    prior.add_argument('--prior', metavar='PRIOR.yaml',
                       help='use a prior written by `prior-slam prior`')
    prior.add_argument('--uninformative', action='store_true',
                       help='map from the uninformative 0.5 prior')
    parser.add_argument('--output-dir', metavar='DIR',
                        help='where fastslam_node saves the map and trajectory on shutdown')
    parser.add_argument('--set', dest='sets', action='append', default=[],
                        metavar='NODE.PARAM=VALUE',
                        help='override one parameter (YAML value), e.g. '
                        'fastslam_node.particles=50; repeatable')
    parser.add_argument('--no-depth', action='store_true',
                        help='do not start depth_to_scan_node (the robot or bag has /scan)')
    parser.add_argument('--config', metavar='BRINGUP.yaml',
                        help='bringup configuration (default: the package config/bringup.yaml)')
    parser.add_argument('--print', dest='print_only', action='store_true',
                        help='print the commands instead of running them')


def run(args: argparse.Namespace) -> int:
    from prior_slam.bringup import BringupChoices, run_bringup
    from prior_slam.errors import ConfigError

    if not args.rate > 0:
        msg = f'--rate must be > 0, got {args.rate!r}'
        raise ConfigError(msg)
    if not args.start >= 0:
        msg = f'--start must be >= 0, got {args.start!r}'
        raise ConfigError(msg)
    choices = BringupChoices(bag=args.bag, rate=args.rate, start=args.start, plan=args.plan,
                             prior=args.prior, uninformative=args.uninformative,
                             output_dir=args.output_dir, sets=args.sets, no_depth=args.no_depth)
    return run_bringup(choices, args.config, print_only=args.print_only,
                       early_signals=_EARLY_SIGNALS)
