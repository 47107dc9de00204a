"""`prior-slam`: the command-line front door for offline work.

Each sub-command lives in its own module of this package with two functions,
``add_arguments(parser)`` and ``run(args) -> int``; it is imported only when used. A
PriorSlamError (or a file the OS cannot open) becomes one line on stderr and exit code 2.
"""
from __future__ import annotations

import argparse
import importlib
import os
import sys
from collections.abc import Sequence

from prior_slam.errors import PriorSlamError

# command name -> (module, one-line help)
COMMANDS: dict[str, tuple[str, str]] = {
    'walls': ('walls', 'extract the walls of a floor plan (walls.png + preview)'),
    'prior': ('prior', 'build the informative prior grid of a floor plan (nav2 map + .npy)'),
    'register': ('register', "move a prior onto a bag's first scans (a drawing placed by hand)"),
    'convert-depth': ('convert_depth', 'add a LaserScan topic computed from a depth topic to a copy of a bag'),
    'simulate': ('simulate', 'drive a simulated TurtleBot + Kinect through a plan, record a bag'),
    'play': ('play', 'replay a bag over DDS with /clock'),
    'import-carmen': ('import_carmen', 'turn a CARMEN laser log into a bag with /scan and /odom'),
    'bringup': ('bringup', 'start the prior_slam nodes (and a bag player) without ros2 launch'),
    'slam': ('slam', 'run FastSLAM over a bag offline, write the map and trajectory'),
    'evaluate': ('evaluate', 'score a map (F2) or a trajectory (ATE, relations error)'),
    'discrepancy': ('discrepancy', 'find where the building differs from its drawing'),
    'experiments': ('experiments', "reproduce the thesis's experiments"),
    'demo': ('demo', 'replay the bundled arena bag with both priors and report'),
}


def check_pose_yaw(pose: Sequence[float], option: str) -> tuple[float, float, float]:
    """``pose`` (x, y, yaw) as floats; ConfigError when it is not finite or its yaw is more
    than a full turn (radians are meant; 95 is most likely degrees)."""
    import math

    from prior_slam.errors import ConfigError

    x, y, yaw = (float(v) for v in pose)
    if not all(math.isfinite(v) for v in (x, y, yaw)):
        msg = f'{option} must be finite, got {(x, y, yaw)!r}'
        raise ConfigError(msg)
    if abs(yaw) > 2.0 * math.pi + 1e-9:
        msg = (f'{option} yaw {yaw:g} is more than a full turn: it is in radians (if you meant '
               f'{yaw:g} deg, give {math.radians(yaw):.4f})')
        raise ConfigError(msg)
    return x, y, yaw


def one_line(err: BaseException) -> str:
    """The error's text on one line (YAML and schema parsers put newlines in theirs)."""
    return ' '.join(str(err).split()) or type(err).__name__


def _load(name: str):  # noqa: ANN202
    return importlib.import_module(f'prior_slam.cli.{COMMANDS[name][0]}')


def build_parser(only: str | None = None) -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog='prior-slam', description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest='command', metavar='COMMAND', required=True)
    for name, (_module, help_text) in COMMANDS.items():
        p = sub.add_parser(name, help=help_text, description=help_text)
        if only is None or only == name:
            try:
                _load(name).add_arguments(p)
            except ModuleNotFoundError:
                p.set_defaults(_missing=True)
    return parser


def os_reason(err: OSError) -> str:
    """An OSError in words a user acts on (the path first, then what is wrong with it)."""
    import errno

    path = err.filename
    if path is None:
        return one_line(err)
    reasons = {errno.EEXIST: 'is in the way (a file where a folder must be created?)',
               errno.ENOTDIR: 'has a file where a folder must be',
               errno.EACCES: 'is not writable (permission denied)',
               errno.EROFS: 'is on a read-only file system',
               errno.ENOSPC: 'has no space left on its device',
               errno.EISDIR: 'is a folder where a file must be',
               errno.ENOENT: 'does not exist'}
    why = reasons.get(err.errno or 0, err.strerror or one_line(err))
    return f'cannot use {str(path)!r}: it {why}'


def _early(name: str) -> None:
    """Run the command's ``early()``, if it has one: what it must do before its arguments are
    parsed (bringup catches SIGINT / SIGTERM from its first moment)."""
    try:
        early = getattr(_load(name), 'early', None)
    except ModuleNotFoundError:
        return
    if early is not None:
        early()


def main(argv: Sequence[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    only = next((a for a in argv if a in COMMANDS), None)
    try:
        if only is not None:
            _early(only)
        args = build_parser(only).parse_args(argv)
    except KeyboardInterrupt:
        return 130
    if getattr(args, '_missing', False):
        print(f'prior-slam {args.command}: error: this command is not available in this build',
              file=sys.stderr)
        return 2
    try:
        code = int(_load(args.command).run(args) or 0)
        sys.stdout.flush()   # a reader that went away is found here, not at exit
        return code
    except PriorSlamError as err:
        print(f'prior-slam {args.command}: error: {one_line(err)}', file=sys.stderr)
        return 2
    except BrokenPipeError:
        # the reader went away (`... | head`): stop quietly, as other command-line tools do
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
        return 1
    except OSError as err:
        print(f'prior-slam {args.command}: error: {os_reason(err)}', file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        return 130


if __name__ == '__main__':
    sys.exit(main())
