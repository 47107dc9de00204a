"""SIGINT / SIGTERM at seeded random moments of a bag replay through `prior-slam bringup`.

Whenever the signal lands, every process exits within a few seconds and whatever fastslam_node
saved is complete and loadable: map.yaml + image, map_probability, map_state.npz,
trajectory.tum and last_pose.yaml (each written to a temporary file and renamed), with no
temporary file left behind. PRIOR_SLAM_SHUTDOWN_RUNS sets the number of runs (default 6).
"""
from __future__ import annotations

import os
import random
import re
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest
import yaml

REPO = Path(__file__).resolve().parents[1]
BAG = REPO / 'bags' / 'arena_short'
RUNS = int(os.environ.get('PRIOR_SLAM_SHUTDOWN_RUNS', '6'))
RATE = 4.0              # the 16 s bag plays in about 4 s
EXIT_BOUND = 20.0       # s from the signal to every process gone (nodes need ~1 s to save)

pytestmark = [pytest.mark.dds, pytest.mark.slow]


class Bringup:
    """`prior-slam bringup` as a subprocess whose output lines are collected as they come."""

    def __init__(self, *args: str) -> None:
        exe = Path(sys.executable).with_name('prior-slam')
        self.proc = subprocess.Popen([str(exe), 'bringup', *args], stdout=subprocess.PIPE,
                                     stderr=subprocess.STDOUT, text=True, env=dict(os.environ),
                                     stdin=subprocess.DEVNULL)
        self.lines: list[str] = []
        self._t = threading.Thread(target=self._read, daemon=True)
        self._t.start()

    def _read(self) -> None:
        assert self.proc.stdout is not None
        for line in self.proc.stdout:
            self.lines.append(line.rstrip('\n'))

    def wait_for(self, pattern: str, timeout: float) -> bool:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if any(re.search(pattern, ln) for ln in list(self.lines)):
                return True
            if self.proc.poll() is not None:
                self._t.join(2.0)
                return any(re.search(pattern, ln) for ln in self.lines)
            time.sleep(0.02)  # polling a condition with a timeout
        return False

    def pids(self) -> dict[str, int]:
        out = {}
        for line in list(self.lines):
            m = re.search(r'started (\S+) \(pid (\d+)\)', line)
            if m:
                out[m.group(1)] = int(m.group(2))
        return out

    def kill(self) -> None:
        if self.proc.poll() is None:
            self.proc.kill()
        for pid in self.pids().values():
            if alive(pid):
                os.kill(pid, signal.SIGKILL)


def alive(pid: int) -> bool:
    try:
        stat = Path(f'/proc/{pid}/stat').read_text()
    except OSError:
        return False
    return stat.rsplit(')', 1)[1].split()[0] != 'Z'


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
        b = Bringup('--bag', str(BAG), '--rate', str(RATE), '--output-dir', str(out))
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
            b._t.join(5.0)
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
