"""Bad files into the real CLIs and nodes: one line naming the file and the problem, exit 2.

Every case runs ``prior-slam <command>`` (or a node with ``--params-file``) as a subprocess
and checks: exit code 2, no traceback, the last stderr line is the error and names the file,
and an output that already existed is left byte for byte as it was.
"""
from __future__ import annotations

import os
import shutil
import subprocess
import sys
from collections.abc import Callable
from pathlib import Path

import pytest

from prior_slam.conversions.family import ROSBAGS, header
from prior_slam.io.bag import BagWriter

REPO = Path(__file__).resolve().parents[1]
EXE = str(Path(sys.executable).with_name('prior-slam'))
T0 = 1_700_000_000_000_000_000

pytestmark = pytest.mark.dds  # play and the nodes start DDS before they read their inputs


def run(*args: str, timeout: float = 60.0) -> subprocess.CompletedProcess[str]:
    return subprocess.run([EXE, *args], capture_output=True, text=True, timeout=timeout,
                          env=dict(os.environ), stdin=subprocess.DEVNULL, check=False)


def assert_one_line_error(res: subprocess.CompletedProcess[str], *names: str) -> str:
    """Exit 2, no traceback, and the last stderr line is the error naming ``names``."""
    assert res.returncode == 2, (res.returncode, res.stdout[-2000:], res.stderr[-2000:])
    assert 'Traceback' not in res.stderr + res.stdout, res.stderr
    lines = [ln for ln in res.stderr.splitlines() if ln.strip()]
    assert lines, 'no error message'
    last = lines[-1]
    assert 'error' in last, last
    for name in names:
        assert name in last, (name, last)
    # the CLI's own output is the one line; anything before it comes from rcl's logger
    ours = [ln for ln in lines if ln.startswith(('prior-slam', 'prior_map_node',
                                                 'fastslam_node', 'depth_to_scan_node',
                                                 'bag_player_node'))]
    assert len(ours) == 1, lines
    return last


# -- plan files --------------------------------------------------------------------------------

def _plan(tmp: Path, yaml_text: str | None, image: bytes | None, name: str = 'plan') -> Path:
    yml = tmp / f'{name}.yaml'
    if image is not None:
        (tmp / f'{name}.png').write_bytes(image)
    if yaml_text is not None:
        yml.write_text(yaml_text)
    return yml


GOOD_YAML = 'image: {name}.png\nresolution: 0.01\norigin: [-0.2, -0.2, 0.0]\n'


def _png() -> bytes:
    return (REPO / 'config' / 'plans' / 'arena.png').read_bytes()


PLAN_CASES: dict[str, Callable[[Path], tuple[Path, str]]] = {
    'missing yaml': lambda t: (t / 'nowhere.yaml', 'nowhere.yaml'),
    'empty yaml': lambda t: (_plan(t, '', _png()), 'plan.yaml'),
    'yaml not a mapping': lambda t: (_plan(t, '- image\n- resolution\n', _png()), 'plan.yaml'),
    'invalid yaml': lambda t: (_plan(t, 'image: [plan.png\nresolution: 0.01\n', _png()),
                               'plan.yaml'),
    'missing image': lambda t: (_plan(t, GOOD_YAML.format(name='plan'), None), 'plan.png'),
    'empty image': lambda t: (_plan(t, GOOD_YAML.format(name='plan'), b''), 'plan.png'),
    'truncated image': lambda t: (_plan(t, GOOD_YAML.format(name='plan'),
                                        _png()[:len(_png()) // 3]), 'plan.png'),
    'text as image': lambda t: (_plan(t, GOOD_YAML.format(name='plan'),
                                      b'this is not a picture\n' * 20), 'plan.png'),
    'zero resolution': lambda t: (_plan(t, GOOD_YAML.format(name='plan').replace(
        '0.01', '0'), _png()), 'resolution'),
    'negative resolution': lambda t: (_plan(t, GOOD_YAML.format(name='plan').replace(
        '0.01', '-0.05'), _png()), 'resolution'),
    'text resolution': lambda t: (_plan(t, GOOD_YAML.format(name='plan').replace(
        '0.01', 'fine'), _png()), 'resolution'),
    'short origin': lambda t: (_plan(t, GOOD_YAML.format(name='plan').replace(
        '[-0.2, -0.2, 0.0]', '[1.0]'), _png()), 'origin'),
}


# The plan loader is shared: `prior` meets every case, `walls` and `simulate` a few.
PLAN_RUNS = [('prior', c) for c in PLAN_CASES] + [
    ('walls', 'truncated image'), ('walls', 'invalid yaml'), ('simulate', 'missing image'),
    ('simulate', 'zero resolution')]


@pytest.mark.parametrize('command,case', PLAN_RUNS)
def test_plan_commands_exit_2_with_one_line_naming_the_bad_plan_file(
        tmp_path: Path, command: str, case: str) -> None:
    plan, name = PLAN_CASES[case](tmp_path)
    out = tmp_path / ('out.db3' if command == 'simulate' else 'out.yaml')
    res = run(command, str(plan), '-o', str(tmp_path / 'result'))
    assert_one_line_error(res, name)
    assert not (tmp_path / 'result').exists()
    assert not out.exists()


@pytest.mark.parametrize('command,output', [('walls', 'walls.png'), ('prior', 'prior.yaml'),
                                            ('simulate', 'sim_bag')])
def test_plan_commands_refuse_to_overwrite_an_existing_output(tmp_path: Path, command: str,
                                                              output: str) -> None:
    plan = REPO / 'config' / 'plans' / 'arena.yaml'
    target = tmp_path / output
    if output.endswith('bag'):
        target.mkdir()
        (target / 'keep.txt').write_text('recorded by the user')
    else:
        target.write_text('made by the user')
    before = sorted((p.name, p.read_bytes()) for p in ([target] if target.is_file()
                                                       else target.iterdir()))
    res = run(command, str(plan), '-o', str(target))
    assert_one_line_error(res, output)
    after = sorted((p.name, p.read_bytes()) for p in ([target] if target.is_file()
                                                      else target.iterdir()))
    assert after == before


@pytest.mark.parametrize('command,output', [('walls', 'walls.png'), ('prior', 'prior')])
def test_plan_commands_name_an_output_folder_that_is_a_file(tmp_path: Path, command: str,
                                                            output: str) -> None:
    plan = REPO / 'config' / 'plans' / 'arena.yaml'
    (tmp_path / 'notes.txt').write_text('made by the user')
    res = run(command, str(plan), '-o', str(tmp_path / 'notes.txt' / output))
    assert_one_line_error(res, 'notes.txt')
    assert 'Errno' not in res.stderr
    assert (tmp_path / 'notes.txt').read_text() == 'made by the user'


# -- bags --------------------------------------------------------------------------------------

def _odom_bag(path: Path, storage: str = 'sqlite3', n: int = 200) -> Path:
    with BagWriter(path, storage=storage, compress=False) as w:
        w.add_topic('/odom', 'nav_msgs/msg/Odometry')
        for k in range(n):
            t = T0 + k * 50_000_000
            w.write('/odom', t, ROSBAGS.new('nav_msgs/msg/Odometry',
                                            header=header(ROSBAGS, t, 'odom')))
    return path


def _cut_sqlite(tmp: Path) -> tuple[Path, str]:
    bag = _odom_bag(tmp / 'cut_bag')
    db = next(bag.glob('*.db3'))
    data = db.read_bytes()
    db.write_bytes(data[:len(data) // 2])
    return bag, 'cut_bag'


def _empty_db(tmp: Path) -> tuple[Path, str]:
    bag = _odom_bag(tmp / 'empty_db')
    next(bag.glob('*.db3')).write_bytes(b'')
    return bag, 'empty_db'


def _no_metadata(tmp: Path) -> tuple[Path, str]:
    bag = _odom_bag(tmp / 'no_meta')
    (bag / 'metadata.yaml').unlink()
    return bag, 'no metadata.yaml'


def _garbage_metadata(tmp: Path) -> tuple[Path, str]:
    bag = _odom_bag(tmp / 'bad_meta')
    (bag / 'metadata.yaml').write_text('rosbag2_bagfile_information: [1, 2\n')
    return bag, 'bad_meta'


def _unknown_schema_mcap(tmp: Path) -> tuple[Path, str]:
    from rosbags.rosbag2 import StoragePlugin, Writer

    path = tmp / 'odd_mcap'
    with Writer(path, version=9, storage_plugin=StoragePlugin.MCAP) as w:
        conn = w.add_connection('/thing', 'acme_msgs/msg/Gizmo',
                                msgdef='this ] is not { a message definition',
                                rihs01='RIHS01_' + '0' * 64)
        w.write(conn, T0, b'\x00\x01\x00\x00\x07\x00\x00\x00')
    return path, 'odd_mcap'


def _missing(tmp: Path) -> tuple[Path, str]:
    return tmp / 'no_such_bag', 'no_such_bag'


BAG_CASES = {'missing bag': _missing, 'cut-off sqlite3': _cut_sqlite,
             'empty sqlite3': _empty_db, 'no metadata': _no_metadata,
             'bad metadata': _garbage_metadata, 'mcap with an unknown schema':
             _unknown_schema_mcap}


# The bag reader is shared: `slam` meets every case, `convert-depth` and `play` a few.
BAG_RUNS = [('slam', c) for c in BAG_CASES] + [
    ('convert-depth', 'cut-off sqlite3'), ('convert-depth', 'mcap with an unknown schema'),
    ('play', 'missing bag'), ('play', 'cut-off sqlite3'), ('play', 'mcap with an unknown schema')]


@pytest.mark.parametrize('command,case', BAG_RUNS)
def test_bag_commands_exit_2_with_one_line_naming_the_bad_bag(tmp_path: Path, command: str,
                                                              case: str) -> None:
    bag, name = BAG_CASES[case](tmp_path)
    args = [command, str(bag)]
    if command != 'play':
        args += ['-o', str(tmp_path / 'result')]
    res = run(*args)
    assert_one_line_error(res, name)
    assert not (tmp_path / 'result').exists()


@pytest.mark.parametrize('command,topic', [('slam', 'scan'), ('convert-depth', 'depth')])
def test_bag_commands_name_the_topic_a_bag_is_missing(tmp_path: Path, command: str,
                                                      topic: str) -> None:
    bag = _odom_bag(tmp_path / 'odom_only')
    res = run(command, str(bag), '-o', str(tmp_path / 'result'))
    last = assert_one_line_error(res, 'odom_only')
    assert topic in last
    assert not (tmp_path / 'result').exists()


def test_convert_depth_refuses_to_overwrite_an_existing_bag(tmp_path: Path) -> None:
    src = REPO / 'bags' / 'arena_short'
    if not src.is_dir():
        pytest.skip('bags/arena_short is not built')
    out = _odom_bag(tmp_path / 'mine')
    before = {p.name: p.read_bytes() for p in out.iterdir()}
    res = run('convert-depth', str(src), '-o', str(out))
    assert_one_line_error(res, 'mine')
    assert {p.name: p.read_bytes() for p in out.iterdir()} == before


# -- logs, trajectories, truths ----------------------------------------------------------------

CARMEN_CASES = {
    'empty log': b'',
    'binary log': bytes(range(256)) * 8,
    'truncated FLASER': b'FLASER 180 1.0 2.0 3.0\n',
    'FLASER with text ranges': b'FLASER 3 a b c 0 0 0 0 0 0 1.0 host 1.0\n',
}


@pytest.mark.parametrize('case', ['empty log', 'binary log', 'truncated FLASER', 'missing log'])
def test_import_carmen_exits_2_with_one_line_naming_the_bad_log(tmp_path: Path,
                                                                case: str) -> None:
    log = tmp_path / 'robot.clf'
    if case != 'missing log':
        log.write_bytes(CARMEN_CASES[case])
    res = run('import-carmen', str(log), '-o', str(tmp_path / 'result'))
    assert_one_line_error(res, 'robot.clf')
    assert not (tmp_path / 'result').exists()


def _truth(tmp: Path) -> Path:
    src = REPO / 'bags' / 'arena_short_truth.yaml'
    if not src.is_file():
        pytest.skip('bags/arena_short_truth.yaml is not built')
    for suffix in ('.yaml', '.pgm'):
        shutil.copy(src.with_suffix(suffix), tmp / src.with_suffix(suffix).name)
    return tmp / src.name


@pytest.mark.parametrize('case', ['missing map', 'empty map yaml', 'truncated map image'])
def test_evaluate_map_exits_2_with_one_line_naming_the_bad_map(tmp_path: Path,
                                                               case: str) -> None:
    truth = _truth(tmp_path)
    m = tmp_path / 'mine.yaml'
    if case == 'empty map yaml':
        m.write_text('')
    elif case == 'truncated map image':
        m.write_text('image: mine.pgm\nresolution: 0.05\norigin: [0, 0, 0]\n'
                     'occupied_thresh: 0.65\nfree_thresh: 0.196\nnegate: 0\n')
        data = truth.with_suffix('.pgm').read_bytes()
        (tmp_path / 'mine.pgm').write_bytes(data[:len(data) // 4])
    res = run('evaluate', 'map', str(m), '--truth', str(truth))
    assert_one_line_error(res, 'mine.')


@pytest.mark.parametrize('text', ['', '1.0 a b c d e f g\n'])
def test_evaluate_trajectory_exits_2_with_one_line_naming_the_bad_trajectory(
        tmp_path: Path, text: str) -> None:
    est = tmp_path / 'estimate.tum'
    est.write_text(text)
    ref = tmp_path / 'reference.tum'
    ref.write_text(''.join(f'{t}.0 {t * 0.1} 0 0 0 0 0 1\n' for t in range(20)))
    help_text = run('evaluate', 'trajectory', '--help').stdout
    args = ['evaluate', 'trajectory', str(est)]
    args += ['--reference', str(ref)] if '--reference' in help_text else [str(ref)]
    res = run(*args)
    assert_one_line_error(res, 'estimate.tum')


# -- nodes with bad parameter files ------------------------------------------------------------

NODES = {'prior_map_node': 'prior_slam.nodes.prior_map_node',
         'fastslam_node': 'prior_slam.nodes.fastslam_node',
         'depth_to_scan_node': 'prior_slam.nodes.depth_to_scan_node'}


def run_node(name: str, params_file: Path, timeout: float = 60.0
             ) -> subprocess.CompletedProcess[str]:
    code = (f'import sys; sys.argv[0] = {name!r}; from {NODES[name]} import main; '
            f'sys.exit(main(sys.argv) or 0)')
    return subprocess.run([sys.executable, '-c', code, '--ros-args', '--params-file',
                           str(params_file)], capture_output=True, text=True, timeout=timeout,
                          env=dict(os.environ), stdin=subprocess.DEVNULL, check=False)


PARAM_CASES = {
    'missing file': (None, 'params.yaml'),
    'malformed yaml': ('{node}:\n  ros__parameters:\n    a: [1, 2\n', 'params.yaml'),
    'wrong type': ('{node}:\n  ros__parameters:\n    {num}: "lots"\n', '{num}'),
    'out of range': ('{node}:\n  ros__parameters:\n    {num}: -1000.0\n', '{num}'),
}
NUMERIC = {'prior_map_node': 'resolution', 'fastslam_node': 'map_update_interval',
           'depth_to_scan_node': 'range_max'}


# The parameter handling is run_node's and rclpy's: prior_map_node meets every case.
PARAM_RUNS = [('prior_map_node', c) for c in PARAM_CASES] + [
    ('fastslam_node', 'malformed yaml'), ('fastslam_node', 'out of range'),
    ('depth_to_scan_node', 'missing file'), ('depth_to_scan_node', 'wrong type')]


@pytest.mark.parametrize('node,case', PARAM_RUNS)
def test_nodes_exit_2_with_one_line_on_a_bad_parameter_file(tmp_path: Path, node: str,
                                                            case: str) -> None:
    text, name = PARAM_CASES[case]
    pf = tmp_path / 'params.yaml'
    if text is not None:
        extra = ("    plan: " + str(REPO / 'config' / 'plans' / 'arena.yaml') + "\n"
                 if node == 'prior_map_node' and case != 'malformed yaml' else '')
        extra += (f'    output_dir: {tmp_path / "out"}\n' if node == 'fastslam_node'
                  and case != 'malformed yaml' else '')
        pf.write_text(text.format(node=node, num=NUMERIC[node]) + extra)
    res = run_node(node, pf)
    assert_one_line_error(res, name.format(num=NUMERIC[node]))


def test_prior_map_node_exits_2_naming_a_truncated_plan_image(tmp_path: Path) -> None:
    plan = _plan(tmp_path, GOOD_YAML.format(name='plan'), _png()[:200])
    pf = tmp_path / 'params.yaml'
    pf.write_text(f'prior_map_node:\n  ros__parameters:\n    plan: {plan}\n')
    assert_one_line_error(run_node('prior_map_node', pf), 'plan.png')


def test_fastslam_node_refuses_an_output_dir_holding_a_map(tmp_path: Path) -> None:
    out = tmp_path / 'out'
    out.mkdir()
    (out / 'map.yaml').write_text('image: map.pgm\n')
    pf = tmp_path / 'params.yaml'
    pf.write_text(f'fastslam_node:\n  ros__parameters:\n    output_dir: {out}\n')
    assert_one_line_error(run_node('fastslam_node', pf), 'out')
    assert (out / 'map.yaml').read_text() == 'image: map.pgm\n'
