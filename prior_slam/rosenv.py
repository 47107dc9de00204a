"""DDS environment defaults for every process prior_slam starts.

Fast DDS sends discovery traffic out of the machine's network interfaces unless told otherwise.
Every script, test fixture and bringup of this package keeps discovery on the local host
(``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST``) unless the user chose a range, and tests take a
``ROS_DOMAIN_ID`` that no other run on the machine holds.
"""
from __future__ import annotations

import atexit
import fcntl
import os
import tempfile
from pathlib import Path

_held_locks: list[object] = []


def ensure_localhost_discovery(env: dict[str, str] | None = None) -> dict[str, str]:
    """Set ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST in ``env`` (default os.environ) unless set."""
    target = os.environ if env is None else env
    if not target.get('ROS_AUTOMATIC_DISCOVERY_RANGE'):
        target['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
    return target  # type: ignore[return-value]


def claim_domain_id(first: int = 1, last: int = 100) -> int:
    """Return a ROS_DOMAIN_ID no other process on this machine holds, and hold it.

    The claim is an flock on a file in the temp directory, released when the process exits, so
    parallel test runs never share a domain.
    """
    lock_dir = Path(tempfile.gettempdir()) / 'prior_slam_domains'
    lock_dir.mkdir(exist_ok=True)
    start = first + os.getpid() % (last - first + 1)
    for k in range(last - first + 1):
        domain = first + (start - first + k) % (last - first + 1)
        handle = open(lock_dir / f'{domain}.lock', 'w')  # noqa: SIM115 (held until exit)
        try:
            fcntl.flock(handle, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            handle.close()
            continue
        _held_locks.append(handle)
        atexit.register(handle.close)
        return domain
    msg = f'no free ROS_DOMAIN_ID in [{first}, {last}]'
    raise RuntimeError(msg)


def isolated_test_env() -> int:
    """Configure os.environ for a test run: localhost discovery and a domain of its own."""
    ensure_localhost_discovery()
    domain = claim_domain_id()
    os.environ['ROS_DOMAIN_ID'] = str(domain)
    return domain
