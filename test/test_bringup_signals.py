"""prior-slam bringup stopped by a signal at its very start, while the nodes import."""
from __future__ import annotations

import re
import signal
import sys
from pathlib import Path

import pytest
from processes import OutputProcess, alive

PRIOR_SLAM = str(Path(sys.executable).with_name('prior-slam'))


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
