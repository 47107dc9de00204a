"""`prior-slam experiments NAME|all`: reproduce the thesis's experiments.

    prior-slam experiments informative|wrong_priors|localisation|optimise|all
        [--seeds 0 1] [--jobs 2] [--out out/experiments] [--buildings arena office]
        [--full] [--rerun]

Simulated bags go to OUT/bags, each run's result to OUT/cache (keyed by its configuration, so
a re-run only does what changed), each experiment's summary to OUT/NAME/results.json: the
last invocation's buildings and seeds only (the runs of earlier ones stay cached).
"""
from __future__ import annotations

import argparse
import importlib
import json
import os
import sys
from pathlib import Path

from prior_slam.errors import ConfigError


def add_arguments(parser: argparse.ArgumentParser) -> None:
    from prior_slam.experiments import EXPERIMENTS

    parser.add_argument('name', choices=[*EXPERIMENTS, 'all'], help='experiment to run')
    parser.add_argument('--seeds', type=int, nargs='+', default=[0, 1],
                        help='simulation seeds (default 0 1)')
    parser.add_argument('--jobs', type=int, default=os.cpu_count() or 1,
                        help='parallel runs (default: the number of cores)')
    parser.add_argument('--out', default='out/experiments', help='output folder (default out/experiments)')
    parser.add_argument('--buildings', nargs='+', help='only these buildings')
    parser.add_argument('--full', action='store_true',
                        help='also MLSTRUCT-FP floor 302, and the partially toured buildings '
                             '(MLSTRUCT floors, your plans without a `tour:`) toured without '
                             'the 90 s time limit')
    parser.add_argument('--rerun', action='store_true', help='ignore cached runs')


def buildings_in(results: Path) -> set[str]:
    """The buildings an experiment's results.json reports (none if it is not there)."""
    try:
        doc = json.loads(results.read_text(encoding='utf-8'))
    except (OSError, ValueError):
        return set()
    if not isinstance(doc, dict):
        return set()
    got = {r.get('building') for r in doc.get('rows') or [] if isinstance(r, dict)}
    for model in (doc.get('models') or {}).values():
        got |= {str(x).split()[0] for x in model.get('scenarios', []) if str(x).split()}
    return {str(b) for b in got if b}


def run(args: argparse.Namespace) -> int:
    from prior_slam.experiments import EXPERIMENTS
    from prior_slam.experiments.common import Options

    if args.jobs < 1:
        msg = f'--jobs must be >= 1, got {args.jobs}'
        raise ConfigError(msg)
    opts = Options(out=Path(args.out), seeds=list(args.seeds), jobs=args.jobs,
                   rerun=args.rerun, full=args.full, buildings=args.buildings)
    names = list(EXPERIMENTS) if args.name == 'all' else [args.name]
    failed = 0
    for name in names:
        before = buildings_in(opts.out / name / 'results.json')
        doc = importlib.import_module(EXPERIMENTS[name]).run(opts)
        dropped = sorted(before - buildings_in(opts.out / name / 'results.json'))
        if dropped:
            print(f'prior-slam experiments: {opts.out / name / "results.json"} now holds this '
                  f'invocation\'s buildings only; it held {", ".join(dropped)} too (their runs '
                  'stay cached: give them all to --buildings to report them together)',
                  file=sys.stderr)
        failed += len(doc.get('failed', []))
        print(json.dumps({'experiment': name, 'wall_s': round(doc['wall_s'], 1),
                          'failed': doc.get('failed', []),
                          'results': str(opts.out / name / 'results.json')}))
    if failed:
        print(f'prior-slam experiments: {failed} run(s) failed (listed above)', file=sys.stderr)
    return 1 if failed else 0
