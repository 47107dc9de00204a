"""How bringup runs a node process: Ctrl-C held from the first instruction until the node takes it.

Bringup starts each node with SIGINT blocked (:func:`block_sigint`, in the child before exec;
the mask survives exec) and runs :func:`run`, which records SIGINT before unblocking it. A
SIGINT sent while the interpreter starts or the node imports numpy and rclpy (a Ctrl-C in the
first second or so of a bringup) is therefore neither lost nor raised as a KeyboardInterrupt
traceback from the middle of an import: it waits, pending, until it is recorded, and then

* a node of this package (its ``main`` goes through :func:`prior_slam.nodes.common.run_node`)
  finds it recorded and ends at once, exit code 0, without starting;
* any other module's ``main`` is not called (the process ends with exit code 0 after its
  import); if none came, its ``main`` runs with Python's default SIGINT handling.

Only the standard library is used here, so the window before the handler is in place is the
interpreter's start-up alone, and there SIGINT is blocked.
"""
from __future__ import annotations

import importlib
import signal
import sys
import threading
from collections.abc import Sequence
from typing import Any

_HELD: list[int] | None = None   # SIGINTs recorded by hold_sigint's handler, while it is in place


def block_sigint() -> None:
    """Block SIGINT in the calling thread (a ``preexec_fn``: the child keeps it across exec)."""
    signal.pthread_sigmask(signal.SIG_BLOCK, {signal.SIGINT})


def _record(signum: int, _frame: Any) -> None:
    if _HELD is not None:
        _HELD.append(signum)


def hold_sigint() -> list[int]:
    """Record SIGINT instead of raising it, then unblock it (one blocked meanwhile is recorded
    now); the list returned gets the signals' numbers. A SIGINT ignored at start stays ignored."""
    global _HELD
    if _HELD is None:
        _HELD = []
    if threading.current_thread() is threading.main_thread():
        if signal.getsignal(signal.SIGINT) is not signal.SIG_IGN:
            signal.signal(signal.SIGINT, _record)
        signal.pthread_sigmask(signal.SIG_UNBLOCK, {signal.SIGINT})
    return _HELD


def held_sigint() -> list[int] | None:
    """The list :func:`hold_sigint` records into while its handler is the one in place, else
    None (run_node then records SIGINT itself)."""
    return _HELD if signal.getsignal(signal.SIGINT) is _record else None


def run(name: str, module: str, argv: Sequence[str] | None = None) -> int:
    """Run ``module``'s ``main(argv)`` as node ``name``, Ctrl-C held as the module docstring says."""
    held = hold_sigint()
    argv = list(sys.argv if argv is None else argv)
    argv[0] = sys.argv[0] = name
    main = importlib.import_module(module).main
    if held:
        return 0   # stopped while starting: nothing was started
    if not module.startswith('prior_slam.nodes.') and held_sigint() is not None:
        signal.signal(signal.SIGINT, signal.default_int_handler)
    return int(main(argv) or 0)


# The console scripts (setup.py; `ros2 run prior_slam NODE`) start here too, so a Ctrl-C while
# a node started by hand still imports numpy and rclpy ends it without a traceback, as under
# bringup (there SIGINT is blocked from exec; here the window left is the interpreter's start).
def prior_map_node() -> int:
    return run('prior_map_node', 'prior_slam.nodes.prior_map_node')


def depth_to_scan_node() -> int:
    return run('depth_to_scan_node', 'prior_slam.nodes.depth_to_scan_node')


def fastslam_node() -> int:
    return run('fastslam_node', 'prior_slam.nodes.fastslam_node')


def bag_player_node() -> int:
    return run('bag_player_node', 'prior_slam.nodes.bag_player_node')
