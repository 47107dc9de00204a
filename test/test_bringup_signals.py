"""prior-slam bringup stopped by a signal at its very start: while it plans, while nodes import."""
from __future__ import annotations

import os
import re
import shutil
import signal
import subprocess
import sys
import threading
from pathlib import Path

import pytest
from processes import OutputProcess, alive
from test_bringup import small_config, write_bag

PRIOR_SLAM = str(Path(sys.executable).with_name('prior-slam'))


def _ignore_sigint() -> None:   # as a non-interactive shell starts a background job (`... &`)
    signal.signal(signal.SIGINT, signal.SIG_IGN)


class IgnoringStart(OutputProcess):
    """An OutputProcess that starts with SIGINT ignored."""

    def __init__(self, cmd: list[str]) -> None:
        self.proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                                     text=True, stdin=subprocess.DEVNULL,
                                     preexec_fn=_ignore_sigint)
        self.lines = []
        self._t = threading.Thread(target=self._read, daemon=True)
        self._t.start()


@pytest.mark.dds
@pytest.mark.parametrize('sigint_at_start', ['default', 'ignored'])
def test_a_sigint_while_bringup_plans_stops_it_before_any_node_starts(tmp_path,
                                                                      sigint_at_start):
    # The bag's metadata.yaml is a FIFO: bringup's planning reads it, and blocks there until
    # the test writes it, so the SIGINT lands while bringup plans, for certain. Started with
    # SIGINT ignored (a background job of a shell script, then `kill -INT`), it must not be
    # lost; started as from a terminal, it must not end in a traceback or exit code 130.
    bag = write_bag(tmp_path / 'bag', seconds=1.0)
    meta = bag / 'metadata.yaml'
    shutil.move(meta, tmp_path / 'metadata.yaml')
    os.mkfifo(meta)
    cmd = [PRIOR_SLAM, 'bringup', '--config', str(small_config(tmp_path)), '--bag', str(bag)]
    run = IgnoringStart(cmd) if sigint_at_start == 'ignored' else OutputProcess(cmd)
    try:
        opened: list[int] = []
        opener = threading.Thread(target=lambda: opened.append(os.open(meta, os.O_WRONLY)),
                                  daemon=True)
        opener.start()
        opener.join(30.0)         # returns once bringup opened the FIFO to read it: planning
        assert opened, run.text
        os.replace(tmp_path / 'metadata.yaml', meta)   # later reads get the file itself
        run.proc.send_signal(signal.SIGINT)
        with os.fdopen(opened[0], 'w') as fifo:
            fifo.write(meta.read_text())
        code = run.finish(30.0)
    finally:
        run.kill()
    assert code == 0, run.text
    assert 'Traceback' not in run.text, run.text
    assert run.pids() == {}, run.text
    assert re.fullmatch(r'\[bringup\]\s+received SIGINT before any node started',
                        run.lines[-1]), run.text


@pytest.mark.dds
def test_a_ctrl_c_while_the_nodes_import_stops_them_without_a_traceback(tmp_path):
    # Ctrl-C right after the nodes are started: each is still importing numpy and rclpy, where
    # a SIGINT raised KeyboardInterrupt (a traceback per node, exit code 1).
    out = tmp_path / 'map'
    run = OutputProcess([PRIOR_SLAM, 'bringup', '--uninformative', '--output-dir', str(out)])
    try:
        assert run.wait_for(r'started fastslam_node \(pid \d+\)', 60.0), run.text
        run.proc.send_signal(signal.SIGINT)
        code = run.finish(60.0)
    finally:
        run.kill()
    pids = run.pids()
    assert set(pids) == {'prior_map_node', 'depth_to_scan_node', 'fastslam_node'}, run.text
    assert code == 0, run.text
    assert 'Traceback' not in run.text and 'KeyboardInterrupt' not in run.text, run.text
    assert re.search(r'all stopped \(exit codes: prior_map_node 0, depth_to_scan_node 0, '
                     r'fastslam_node 0\)', run.text), run.text
    for name in pids:   # one line per node at most
        assert sum(line.startswith(f'[{name}]') for line in run.lines) <= 1, run.text
    assert not any(alive(p) for p in pids.values())


def _has_loaded(pid: int, library: str) -> bool:
    try:
        return library in Path(f'/proc/{pid}/maps').read_text()
    except OSError:
        return False


@pytest.mark.dds
@pytest.mark.parametrize('node', ['prior_map_node', 'fastslam_node'])
def test_a_node_started_by_hand_ends_cleanly_on_a_ctrl_c_while_it_imports(tmp_path, node):
    # `ros2 run prior_slam NODE` (the console script) and a Ctrl-C while the node still imports
    # numpy and rclpy: it raised KeyboardInterrupt in the middle of an import (a traceback,
    # exit code 1). The signal is sent once numpy is loaded, so the import is under way.
    import time

    script = str(Path(sys.executable).with_name(node))
    args = {'prior_map_node': ['-p', f'plan:={Path(__file__).parents[1]}/config/plans/arena.yaml'],
            'fastslam_node': ['-p', f'output_dir:={tmp_path / "out"}']}[node]
    proc = subprocess.Popen([script, '--ros-args', *args], stdout=subprocess.PIPE,
                            stderr=subprocess.STDOUT, text=True, stdin=subprocess.DEVNULL)
    try:
        deadline = time.monotonic() + 30.0
        while not _has_loaded(proc.pid, 'numpy') and proc.poll() is None:
            assert time.monotonic() < deadline, 'the node never loaded numpy'
            time.sleep(0.002)      # polling the condition, not waiting in its place
        proc.send_signal(signal.SIGINT)
        out, _ = proc.communicate(timeout=60.0)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 0, out
    assert 'Traceback' not in out and 'KeyboardInterrupt' not in out, out


def test_every_node_has_a_console_entry_that_holds_ctrl_c() -> None:
    from prior_slam.nodes import NODES, entry

    assert all(callable(getattr(entry, node, None)) for node in NODES)
