"""SIGINT / SIGTERM at seeded random moments of a bag replay through `prior-slam bringup`.

Whenever the signal lands, every process exits within a few seconds and whatever fastslam_node
saved is complete and loadable: map.yaml + image, map_probability, map_state.npz,
trajectory.tum and last_pose.yaml (each written to a temporary file and renamed), with no
temporary file left behind. PRIOR_SLAM_SHUTDOWN_RUNS sets the number of runs (default 6).
"""
from __future__ import annotations

import os
import random
import signal
import time
from pathlib import Path

import numpy as np
import pytest
import yaml
from processes import alive, bringup

REPO = Path(__file__).resolve().parents[1]
BAG = REPO / 'bags' / 'arena_short'
RUNS = int(os.environ.get('PRIOR_SLAM_SHUTDOWN_RUNS', '6'))
RATE = 4.0              # the 16 s bag plays in about 4 s
EXIT_BOUND = 20.0       # s from the signal to every process gone (nodes need ~1 s to save)

pytestmark = [pytest.mark.dds, pytest.mark.slow]


def check_saved(out: Path) -> int:
    """Every saved file is complete and loadable; returns the number of poses (0: none)."""
    from prior_slam.io.mapio import load_map, load_map_state

    leftovers = [p.name for p in out.glob('.*')] if out.is_dir() else []
    assert not leftovers, f'temporary files left in {out}: {leftovers}'
    if not (out / 'map.yaml').exists():
        names = sorted(p.name for p in out.iterdir()) if out.is_dir() else []
        assert names == [], f'a partial set of map files: {names}'
        return 0
    m = load_map(out / 'map.yaml')
    prob = load_map(out / 'map_probability.yaml')
    assert m.spec == prob.spec
    state = load_map_state(out / 'map_state.npz')
    assert np.asarray(state.logodds).shape == m.spec.shape
    rows = np.loadtxt(out / 'trajectory.tum', ndmin=2)
    assert rows.shape[1] == 8 and len(rows) >= 1
    assert np.isfinite(rows).all()
    last = yaml.safe_load((out / 'last_pose.yaml').read_text())
    assert last['x'] == pytest.approx(rows[-1, 1], abs=1e-6)
    assert last['y'] == pytest.approx(rows[-1, 2], abs=1e-6)
    return len(rows)


@pytest.mark.skipif(not BAG.is_dir(), reason='bags/arena_short is not built')
def test_bringup_stops_cleanly_and_saves_loadable_maps_whenever_a_signal_arrives(
        tmp_path: Path) -> None:
    rng = random.Random(20170101)
    saved_runs = 0
    for run in range(RUNS):
        sig = (signal.SIGINT, signal.SIGTERM)[run % 2]
        out = tmp_path / f'run{run}'
        b = bringup('--bag', str(BAG), '--rate', str(RATE), '--output-dir', str(out))
        try:
            assert b.wait_for(r'\[bag_player_node\].*playing', 60.0), '\n'.join(b.lines)
            # a seeded moment: from right after playback starts to past the bag's end
            delay = rng.uniform(0.0, 16.0 / RATE + 1.0)
            deadline = time.monotonic() + delay
            while time.monotonic() < deadline and b.proc.poll() is None:
                time.sleep(0.02)  # waiting for the chosen moment, not synchronising
            pids = b.pids()
            signalled = time.monotonic()
            if b.proc.poll() is None:
                b.proc.send_signal(sig)
            code = b.proc.wait(EXIT_BOUND)
            took = time.monotonic() - signalled
            b.join()
            left = [n for n, pid in pids.items() if alive(pid)]
            assert not left, f'still running after {took:.1f} s: {left}'
            assert code in (0, 1), (code, '\n'.join(b.lines[-30:]))
            assert took < EXIT_BOUND
            assert not any('Traceback' in ln for ln in b.lines), '\n'.join(b.lines)
            if check_saved(out):
                saved_runs += 1
        finally:
            b.kill()
    # the seeded moments include ones after mapping started: those runs saved a map
    assert saved_runs >= 1


@pytest.mark.dds
def test_a_failed_take_counts_as_shutdown_only_once_the_context_has_shut_down(
        ros_context: object) -> None:
    """run_node's grace for rclpy's signal thread: it waits for a shutdown, never invents one."""
    import threading

    from prior_slam.nodes.common import shut_down_within

    ok = ros_context.ok  # type: ignore[attr-defined]
    assert not shut_down_within(ok, 0.05)          # a context that stays up is a fault
    closer = threading.Thread(target=ros_context.shutdown)  # type: ignore[attr-defined]
    closer.start()                                 # shut down from another thread, as rclpy's
    try:                                           # signal thread does
        assert shut_down_within(ok, 30.0)
    finally:
        closer.join()
    assert not ok()


def test_a_task_half_built_when_ctrl_c_arrived_prints_nothing_at_exit() -> None:
    # Ctrl-C inside rclpy.task.Task.__init__ leaves a task whose __del__ fails; Python then
    # printed "Exception ignored in: Future.__del__ ... AttributeError" as a node exited.
    import subprocess
    import sys

    code = ('import gc, sys\n'
            'from rclpy.task import Task\n'
            'from prior_slam.nodes.common import quiet_half_built_tasks\n'
            'if sys.argv[1] == "quiet":\n'
            '    quiet_half_built_tasks()\n'
            'task = Task.__new__(Task)\n'     # as KeyboardInterrupt leaves it: no attributes
            'del task\n'
            'gc.collect()\n')
    quiet = subprocess.run([sys.executable, '-c', code, 'quiet'], capture_output=True,
                           text=True, timeout=60)
    loud = subprocess.run([sys.executable, '-c', code, 'loud'], capture_output=True,
                          text=True, timeout=60)
    assert quiet.returncode == loud.returncode == 0
    assert "no attribute '_exception'" in loud.stderr        # what it printed before
    assert quiet.stderr == '', quiet.stderr


@pytest.mark.parametrize('spin', ['prior_slam', 'rclpy'])
def test_a_context_shut_down_without_waking_the_executor_still_ends_the_spin(spin) -> None:
    # rclpy's Ctrl-C thread shuts the context down at the C level, after waking the wait; when
    # the executor had already gone back to waiting, nothing woke it again and the node never
    # stopped (1 in 40-60 Ctrl-Cs under load). The same shutdown, with no wake at all:
    # rclpy.spin waits on for ever, the nodes' spin ends within its poll.
    import subprocess
    import sys

    code = ('import os, sys, threading, time\n'
            'os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")\n'
            'import rclpy\n'
            'from rclpy.node import Node\n'
            'from prior_slam.nodes.common import _spin\n'
            'rclpy.init()\n'
            'node = Node("spinner")\n'
            'ctx = rclpy.get_default_context()\n'
            'threading.Timer(0.5, lambda: ctx.handle.shutdown()).start()\n'
            't0 = time.monotonic()\n'
            'try:\n'
            '    _spin(node, []) if sys.argv[1] == "prior_slam" else rclpy.spin(node)\n'
            'except Exception:\n'
            '    pass\n'
            'print(round(time.monotonic() - t0, 2))\n'
            'os._exit(0)\n')
    try:
        proc = subprocess.run([sys.executable, '-c', code, spin], capture_output=True,
                              text=True, timeout=8)
    except subprocess.TimeoutExpired:
        assert spin == 'rclpy'            # rclpy's own spin never ends: what the nodes hit
        return
    assert spin == 'prior_slam', 'rclpy.spin ended by itself: the workaround may be unneeded'
    assert proc.returncode == 0, proc.stderr
    assert float(proc.stdout.split()[-1]) < 5.0
