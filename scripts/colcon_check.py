"""Build prior_slam with colcon in a scratch workspace and check the ROS 2 install layout.

Checks that every node's executable lands in install/prior_slam/lib/prior_slam/ (where
`ros2 run prior_slam <node>` looks), the ament index marker in
share/ament_index/resource_index/packages/, and package.xml and config/ in share/prior_slam/.
Exit code 0 when all is there, 1 with a list of what is missing.
"""
from __future__ import annotations

import os
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))


def main() -> int:
    from prior_slam.nodes import NODES

    with tempfile.TemporaryDirectory(prefix='prior_slam_colcon_') as ws:
        src = Path(ws) / 'src' / 'prior_slam'
        shutil.copytree(REPO, src, ignore=shutil.ignore_patterns(
            '.venv', '.git', 'build', 'install', 'log', 'out', '*.egg-info', '__pycache__',
            'bags', '.pytest_cache', '.hypothesis'))
        colcon = Path(sys.executable).with_name('colcon')
        env = dict(os.environ, COLCON_LOG_PATH=str(Path(ws) / 'log'))
        proc = subprocess.run([str(colcon), 'build', '--base-paths', 'src',
                               '--event-handlers', 'console_direct-'],
                              cwd=ws, env=env, capture_output=True, text=True, check=False)
        if proc.returncode != 0:
            print(proc.stdout[-4000:], proc.stderr[-4000:], sep='\n')
            print(f'colcon build failed with exit code {proc.returncode}')
            return 1
        inst = Path(ws) / 'install' / 'prior_slam'
        expected = [inst / 'lib' / 'prior_slam' / n for n in [*NODES, 'prior-slam']]
        expected += [inst / 'share' / 'ament_index' / 'resource_index' / 'packages' / 'prior_slam',
                     inst / 'share' / 'prior_slam' / 'package.xml']
        expected += [inst / 'share' / 'prior_slam' / 'config' / p.name
                     for p in sorted((REPO / 'config').glob('*.yaml'))]
        missing = [str(p.relative_to(ws)) for p in expected if not p.exists()]
        not_exec = [str(p.relative_to(ws)) for p in expected[:len(NODES) + 1]
                    if p.exists() and not os.access(p, os.X_OK)]
        if missing or not_exec:
            for m in missing:
                print(f'missing: {m}')
            for m in not_exec:
                print(f'not executable: {m}')
            return 1
        print(f'colcon build ok: {len(NODES)} node executables and prior-slam in '
              'install/prior_slam/lib/prior_slam/, ament index marker, package.xml, '
              f'{len(expected) - len(NODES) - 3} config files')
    return 0


if __name__ == '__main__':
    sys.exit(main())
