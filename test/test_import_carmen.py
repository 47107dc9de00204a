"""`prior-slam import-carmen`: CARMEN logs (FLASER, ROBOTLASER1, ODOM) as bags."""
from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from prior_slam.cli import main as cli_main
from prior_slam.io.bag import BagReader

from conftest import dataset_file


def _flaser(n: int, stamp: float, odom: tuple[float, float, float]) -> str:
    ranges = [1.0 + 0.01 * i for i in range(n)]
    ranges[0] = 81.91                                        # the SICK's "no return"
    x, y, th = odom
    vals = ' '.join(f'{r:.2f}' for r in ranges)
    return f'FLASER {n} {vals} {x} {y} {th} {x} {y} {th} {stamp:.6f} host {stamp:.6f}\n'


def _robotlaser(stamp: float) -> str:
    n = 181
    ranges = ' '.join(['2.00'] * (n - 1) + ['30.00'])
    # laser 0.1 m ahead of a robot at (1, 2) facing +y: laser at (1, 2.1)
    return (f'ROBOTLASER1 0 -1.5708 3.14159 0.017453 20.0 0.01 0 {n} {ranges} 0 '
            f'1.0 2.1 1.5708 1.0 2.0 1.5708 0.0 0.0 0.0 0.0 0.0 {stamp:.6f} host {stamp:.6f}\n')


def _bag(path: Path) -> dict[str, list]:
    out: dict[str, list] = {}
    with BagReader(path) as reader:
        for topic, t, msg in reader.messages():
            out.setdefault(topic, []).append((t, msg))
    return out


@pytest.mark.parametrize('beams', [180, 181, 360, 361])
def test_import_carmen_writes_flaser_scans_with_their_beam_count(tmp_path, beams) -> None:
    log = tmp_path / 'a.clf'
    log.write_text('# a comment\nPARAM robot_width 0.5 host 0\n'
                   + _flaser(beams, 100.25, (0.0, 0.0, 0.0))
                   + _flaser(beams, 100.5, (0.1, 0.0, 0.05)))
    assert cli_main(['import-carmen', str(log), '-o', str(tmp_path / 'b'), '--quiet']) == 0
    msgs = _bag(tmp_path / 'b')
    assert set(msgs) == {'/scan', '/odom'}                   # FLASER has no mounting
    (t0, scan), (t1, _scan1) = msgs['/scan']
    assert (t0, t1) == (100_250_000_000, 100_500_000_000)
    assert scan.header.frame_id == 'laser' and len(scan.ranges) == beams
    assert math.isinf(scan.ranges[0]) and scan.ranges[1] == pytest.approx(1.01)
    assert scan.angle_min == pytest.approx(-math.pi / 2)
    span = math.pi if beams % 2 else math.pi * (beams - 1) / beams
    assert scan.angle_max - scan.angle_min == pytest.approx(span, abs=1e-6)
    odom = msgs['/odom']
    assert [t for t, _ in odom] == [t0, t1]                  # from the laser lines
    assert odom[1][1].pose.pose.position.x == pytest.approx(0.1)
    assert (odom[1][1].header.frame_id, odom[1][1].child_frame_id) == ('odom', 'base_link')


def test_import_carmen_uses_odom_lines_and_robotlaser_mounting(tmp_path) -> None:
    log = tmp_path / 'r.log'
    log.write_text('ODOM 1.0 2.0 1.5708 0.3 0.1 0.0 10.000000 host 10.0\n'
                   + _robotlaser(10.05)
                   + 'ODOM 1.0 2.03 1.5708 0.3 0.1 0.0 10.100000 host 10.1\n')
    assert cli_main(['import-carmen', str(log), '-o', str(tmp_path / 'b'), '--quiet']) == 0
    msgs = _bag(tmp_path / 'b')
    assert [t for t, _ in msgs['/odom']] == [10_000_000_000, 10_100_000_000]
    assert msgs['/odom'][0][1].twist.twist.linear.x == pytest.approx(0.3)
    scan = msgs['/scan'][0][1]
    assert len(scan.ranges) == 181 and scan.range_max == pytest.approx(20.0)
    assert math.isinf(scan.ranges[-1])                       # 30 m beyond its 20 m max range
    tf = msgs['/tf_static'][0][1].transforms[0]
    assert (tf.header.frame_id, tf.child_frame_id) == ('base_link', 'laser')
    assert tf.transform.translation.x == pytest.approx(0.1, abs=1e-4)
    assert tf.transform.translation.y == pytest.approx(0.0, abs=1e-4)


def test_a_record_with_a_negative_timestamp_is_left_out_and_reported(tmp_path, capsys) -> None:
    # Real logs carry the odd glitched stamp (one ODOM line at -2.88 s in the middle of the
    # Freiburg 101 log): that record is dropped with a warning, the rest is kept.
    log = tmp_path / 'g.log'
    log.write_text('ODOM 0.0 0.0 0.0 0 0 0 10.000000 host 10.0\n'
                   + _flaser(180, 10.05, (0.0, 0.0, 0.0))
                   + 'ODOM 0.1 0.0 0.0 0 0 0 -2.884230 host -2.88\n'
                   + 'ODOM 0.2 0.0 0.0 0 0 0 10.200000 host 10.2\n')
    assert cli_main(['import-carmen', str(log), '-o', str(tmp_path / 'b'), '--quiet']) == 0
    err = capsys.readouterr().err
    assert 'left out 1 record' in err and 'ODOM on line 3' in err and '-2.88423' in err
    msgs = _bag(tmp_path / 'b')
    assert [t for t, _ in msgs['/odom']] == [10_000_000_000, 10_200_000_000]
    assert len(msgs['/scan']) == 1


def test_lines_the_log_clock_cannot_place_are_left_out_not_moved_to_the_start(
        tmp_path, capsys) -> None:
    # One laser line stamped far back, ODOM lines stamped 0 among positive stamps (about half
    # of the Freiburg 079 log's) would be played at the start of the bag; two neighbours that
    # merely swapped places are sorted.
    lines = []
    for k in range(40):
        t = 158.0 + 0.1 * k
        lines.append(f'ODOM {0.01 * k} 0.0 0.0 0 0 0 {0.0 if k % 2 else t:.6f} host {t}\n')
        lines.append(_flaser(180, 1.0 if k == 20 else t + 0.05, (0.01 * k, 0.0, 0.0)))
    lines[11], lines[13] = lines[13], lines[11]        # laser lines 5 and 6 swapped
    log = tmp_path / 'g.log'
    log.write_text(''.join(lines))
    assert cli_main(['import-carmen', str(log), '-o', str(tmp_path / 'b'), '--quiet']) == 0
    err = capsys.readouterr().err
    assert 'left out 1 laser line(s) stamped far from' in err and 'line 42,' in err, err
    assert 'left out 20 ODOM line(s) stamped 0' in err and 'line 3,' in err, err
    msgs = _bag(tmp_path / 'b')
    scans = [t for t, _ in msgs['/scan']]
    assert len(scans) == 39 and scans == sorted(scans) and scans[0] == 158_050_000_000
    odom = [t for t, _ in msgs['/odom']]
    assert len(odom) == 20 and min(odom) == 158_000_000_000


@pytest.mark.parametrize(('case', 'laser_left', 'odom_left', 'source'), [
    ('first laser line far behind', 39, 80, 'odom'),
    ('last laser line far ahead', 39, 80, 'odom'),
    ('second laser line far behind', 39, 80, 'odom'),
    ('swap right after a 30 s pause', 40, 80, 'odom'),
    ('every ODOM line stamped 0', 40, 40, 'laser'),
    ('denormal ODOM stamps', 40, 75, 'odom'),
])
def test_the_clock_check_leaves_out_only_the_lines_it_cannot_place(
        tmp_path, capsys, case, laser_left, odom_left, source) -> None:
    laser = [500.0 + 0.2 * k + (30.0 if k >= 20 else 0.0) for k in range(40)]
    odom = [500.0 + 0.1 * k + (30.0 if k >= 40 else 0.0) for k in range(80)]
    if case == 'first laser line far behind':
        laser[0] -= 1000.0
    elif case == 'last laser line far ahead':
        laser[-1] += 1000.0
    elif case == 'second laser line far behind':
        laser[1] -= 1000.0
    elif case == 'swap right after a 30 s pause':
        laser[20], laser[21] = laser[21], laser[20]
    elif case == 'every ODOM line stamped 0':
        odom = [0.0] * 80
    else:
        for k in range(10, 15):
            odom[k] = 1.2e-71
    log = tmp_path / 'c.log'
    text = ''.join(f'ODOM {0.01 * k} 0.0 0.0 0 0 0 {t!r} host 1\n' for k, t in enumerate(odom))
    text += ''.join(_flaser(180, laser[k], (0.01 * k, 0.0, 0.0)) for k in range(40))
    log.write_text(text)
    assert cli_main(['import-carmen', str(log), '-o', str(tmp_path / 'b')]) == 0
    err = capsys.readouterr().err
    assert f'from {source} lines' in err, err
    msgs = _bag(tmp_path / 'b')
    scans = [t for t, _ in msgs['/scan']]
    assert len(scans) == laser_left and len(msgs['/odom']) == odom_left, err
    span = (scans[-1] - scans[0]) * 1e-9
    assert 35.0 < span < 40.0                       # 7.8 s of lines and the 30 s pause


def test_many_laser_lines_out_of_order_are_refused_with_the_order_hint(tmp_path, capsys) -> None:
    log = tmp_path / 'm.log'
    log.write_text(''.join(_flaser(180, 100.0 + k if k % 3 == 0 else 500.0 + 0.1 * k,
                                   (0.0, 0.0, 0.0)) for k in range(1, 30)))
    assert cli_main(['import-carmen', str(log), '-o', str(tmp_path / 'b')]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and 'stamped far from' in err[0] and '--stamps order' in err[0]


def test_a_compressed_log_is_read_whatever_its_name(tmp_path) -> None:
    import gzip

    log = tmp_path / 'fr101.clf'                       # gzip inside, a plain log's name
    with gzip.open(log, 'wt') as handle:
        handle.write(_flaser(180, 10.0, (0.0, 0.0, 0.0)) + _flaser(180, 10.1, (0.1, 0.0, 0.0)))
    assert cli_main(['import-carmen', str(log), '-o', str(tmp_path / 'b'), '--quiet']) == 0
    assert len(_bag(tmp_path / 'b')['/scan']) == 2


def test_a_log_whose_timestamps_do_not_increase_is_refused_or_placed_by_order(
        tmp_path, capsys) -> None:
    # Some published logs print every stamp as 0 (Freiburg campus) or with six digits
    # (1.13486e+09 for a whole run): they would map every scan at one instant.
    log = tmp_path / 'z.log'
    log.write_text(''.join(_flaser(180, 0.0, (0.1 * k, 0.0, 0.0)) for k in range(5)))
    out = tmp_path / 'b'
    assert cli_main(['import-carmen', str(log), '-o', str(out)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and '--stamps order' in err[0] and '4 of 4' in err[0]
    assert not out.exists()
    assert cli_main(['import-carmen', str(log), '-o', str(out), '--stamps', 'order',
                     '--period', '0.2', '--quiet']) == 0
    msgs = _bag(out)
    assert [t for t, _ in msgs['/scan']] == [k * 200_000_000 for k in range(5)]
    assert [m.pose.pose.position.x for _, m in msgs['/odom']] == pytest.approx(
        [0.1 * k for k in range(5)])
    assert cli_main(['import-carmen', str(log), '-o', str(tmp_path / 'c'), '--stamps',
                     'order', '--odom-source', 'odom']) == 2


def test_import_carmen_reports_a_bad_line_by_number_and_exits_2(tmp_path, capsys) -> None:
    log = tmp_path / 'bad.clf'
    log.write_text(_flaser(180, 1.0, (0, 0, 0)) + 'FLASER 180 1.0 2.0 oops\n')
    out = tmp_path / 'b'
    assert cli_main(['import-carmen', str(log), '-o', str(out)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and 'line 2' in err[0]
    assert not out.exists()


@pytest.mark.parametrize('kind', ['FLASER', 'ROBOTLASER1'])
def test_a_logger_timestamp_that_is_not_a_number_is_reported_by_line(tmp_path, capsys,
                                                                    kind: str) -> None:
    line = _flaser(180, 2.0, (0, 0, 0)) if kind == 'FLASER' else _robotlaser(2.0)
    log = tmp_path / 'bad.clf'
    log.write_text(_flaser(180, 1.0, (0, 0, 0)) + line.rsplit(' ', 1)[0] + ' nan?\n')
    assert cli_main(['import-carmen', str(log), '-o', str(tmp_path / 'b')]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and 'line 2' in err[0] and 'logger_timestamp' in err[0]


def test_import_carmen_refuses_to_overwrite_without_force(tmp_path, capsys) -> None:
    log = tmp_path / 'a.clf'
    log.write_text(_flaser(181, 1.0, (0, 0, 0)))
    out = tmp_path / 'b'
    assert cli_main(['import-carmen', str(log), '-o', str(out), '--quiet']) == 0
    assert cli_main(['import-carmen', str(log), '-o', str(out), '--quiet']) == 2
    assert '--force' in capsys.readouterr().err
    assert cli_main(['import-carmen', str(log), '-o', str(out), '--quiet', '--force']) == 0


def test_import_carmen_converts_the_mit_csail_log(datasets, tmp_path) -> None:
    log = dataset_file(datasets, 'carmen_mit_csail_raw/mit-csail.clf')
    out = tmp_path / 'csail'
    assert cli_main(['import-carmen', str(log), '-o', str(out), '--quiet',
                     '--storage', 'mcap']) == 0
    with BagReader(out) as reader:
        assert reader.counts == {'/scan': 1988, '/odom': 1988}
        stamps = []
        for n, (topic, t, msg) in enumerate(reader.messages(['/scan'])):
            stamps.append(t)
            if n == 0:
                r = np.asarray(msg.ranges)
                assert len(r) == 361 and np.isinf(r).any() and np.isfinite(r).sum() > 200
                assert r[np.isfinite(r)].max() < 80.0
    assert (np.diff(stamps) > 0).all()
    assert stamps[0] == 1134864629_895182000


def test_a_log_whose_laser_lines_are_all_stamped_0_points_to_stamps_order(tmp_path,
                                                                            capsys) -> None:
    # As the Radish Freiburg campus log: ODOM lines carry stamps, every FLASER line has 0.
    lines = []
    for k in range(10):
        lines.append(f'ODOM {0.1 * k} 0.0 0.0 0 0 0 {25.0 + 0.1 * k:.6f} pippo 0\n')
        lines.append(_flaser(180, 0.0, (0.1 * k, 0.0, 0.0)))
    log = tmp_path / 'campus.log'
    log.write_text(''.join(lines))
    assert cli_main(['import-carmen', str(log), '-o', str(tmp_path / 'b'), '--quiet']) == 2
    err = capsys.readouterr().err.strip().splitlines()[-1]
    assert 'no laser reading has a usable timestamp (all 10 are stamped 0 or out of time)' \
        in err and 'import it with --stamps order' in err, err
    assert not (tmp_path / 'b').exists()
    assert cli_main(['import-carmen', str(log), '-o', str(tmp_path / 'b'), '--quiet',
                     '--stamps', 'order']) == 0
    assert len(_bag(tmp_path / 'b')['/scan']) == 10


def test_a_record_with_a_pose_that_is_not_finite_is_left_out_naming_its_line(tmp_path,
                                                                             capsys) -> None:
    lines = [_flaser(180, 100.0 + 0.1 * k, (0.1 * k, 0.0, 0.0)) for k in range(6)]
    lines[3] = _flaser(180, 100.3, (math.nan, 0.0, 0.0))
    log = tmp_path / 'nan.clf'
    log.write_text(''.join(lines))
    assert cli_main(['import-carmen', str(log), '-o', str(tmp_path / 'b'), '--quiet']) == 0
    err = capsys.readouterr().err
    assert 'left out 1 odometry record(s) whose pose is not finite (first: line 4' in err, err
    msgs = _bag(tmp_path / 'b')
    assert len(msgs['/scan']) == 6 and len(msgs['/odom']) == 5
    assert cli_main(['import-carmen', str(log), '-o', str(tmp_path / 'c'),
                     '--laser-frame', '']) == 2
    assert "--laser-frame must be a frame name, got ''" in capsys.readouterr().err


@pytest.mark.parametrize('params, beams, first, step', [
    # a 270 deg, 0.5 deg scanner: 541 beams from -135 deg to +135 deg
    ('PARAM laser_front_laser_fov 270.0 nohost 0\n'
     'PARAM laser_front_laser_resolution 0.5 nohost 0\n', 541, -135.0, 0.5),
    # the corrected CSAIL log writes laser_front_laser_fov 3.14159 (rad) with 0.5 (deg) steps:
    # exactly as without the params
    ('PARAM laser_front_laser_resolution 0.5 b21 1.0\n'
     'PARAM laser_front_laser_fov 3.14159 b21 1.0\n', 361, -90.0, 0.5)])
def test_flaser_takes_its_field_of_view_from_the_log_params(tmp_path, params, beams, first,
                                                            step) -> None:
    log = tmp_path / 'fan.log'
    log.write_text(params + _flaser(beams, 1.0, (0, 0, 0)))
    assert cli_main(['import-carmen', str(log), '-o', str(tmp_path / 'b'), '--quiet']) == 0
    scan = _bag(tmp_path / 'b')['/scan'][0][1]
    assert scan.angle_min == np.float32(math.radians(first))
    assert scan.angle_increment == np.float32(math.radians(step))
    assert scan.angle_max == pytest.approx(-math.radians(first), abs=1e-6)


def test_an_unexplained_flaser_beam_count_is_refused_unless_fov_is_given(tmp_path,
                                                                         capsys) -> None:
    log = tmp_path / 'wide.log'
    log.write_text(_flaser(541, 1.0, (0, 0, 0)))
    out = tmp_path / 'b'
    assert cli_main(['import-carmen', str(log), '-o', str(out)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and '541' in err[0] and '--fov' in err[0]
    assert not out.exists()
    assert cli_main(['import-carmen', str(log), '-o', str(out), '--quiet', '--fov', '270']) == 0
    scan = _bag(out)['/scan'][0][1]
    assert scan.angle_min == pytest.approx(math.radians(-135))
    assert scan.angle_increment == pytest.approx(math.radians(0.5))


def test_flaser_mounting_comes_from_the_offset_params_and_the_option_wins(tmp_path) -> None:
    log = tmp_path / 'off.log'
    log.write_text('PARAM robot_frontlaser_offset 0.2 nohost 0\n'
                   'PARAM robot_frontlaser_side_offset -0.05 nohost 0\n'
                   'PARAM robot_frontlaser_angular_offset 0.1 nohost 0\n'
                   + _flaser(180, 1.0, (0, 0, 0)) + _flaser(180, 1.1, (0.1, 0, 0)))
    assert cli_main(['import-carmen', str(log), '-o', str(tmp_path / 'b'), '--quiet']) == 0
    (_, msg), = _bag(tmp_path / 'b')['/tf_static']
    tf = msg.transforms[0]
    assert (tf.header.frame_id, tf.child_frame_id) == ('base_link', 'laser')
    assert (tf.transform.translation.x, tf.transform.translation.y) == pytest.approx((0.2, -0.05))
    assert 2 * math.atan2(tf.transform.rotation.z, tf.transform.rotation.w) == pytest.approx(0.1)
    assert cli_main(['import-carmen', str(log), '-o', str(tmp_path / 'c'), '--quiet',
                     '--laser-offset', '0.3', '0', '90']) == 0
    tf = _bag(tmp_path / 'c')['/tf_static'][0][1].transforms[0]
    assert (tf.transform.translation.x, tf.transform.translation.y) == pytest.approx((0.3, 0.0))
    assert 2 * math.atan2(tf.transform.rotation.z, tf.transform.rotation.w) == pytest.approx(
        math.pi / 2)


def test_a_zero_offset_param_still_places_the_laser(tmp_path) -> None:
    # as the Intel log: PARAM robot_frontlaser_offset 0.0
    log = tmp_path / 'zero.log'
    log.write_text('PARAM robot_frontlaser_offset 0.0 nohost 0\n' + _flaser(180, 1.0, (0, 0, 0)))
    assert cli_main(['import-carmen', str(log), '-o', str(tmp_path / 'b'), '--quiet']) == 0
    tf = _bag(tmp_path / 'b')['/tf_static'][0][1].transforms[0]
    assert (tf.transform.translation.x, tf.transform.translation.y) == (0.0, 0.0)


def _flaser_on(mount: tuple[float, float, float], stamp: float,
               robot: tuple[float, float, float]) -> str:
    """A FLASER line whose laser pose is ``mount`` (x, y, yaw) on the robot at ``robot``."""
    x, y, th = robot
    lx = x + math.cos(th) * mount[0] - math.sin(th) * mount[1]
    ly = y + math.sin(th) * mount[0] + math.cos(th) * mount[1]
    vals = ' '.join(['2.00'] * 180)
    return (f'FLASER 180 {vals} {lx:.6f} {ly:.6f} {th + mount[2]:.6f} {x} {y} {th} '
            f'{stamp:.6f} host {stamp:.6f}\n')


def test_flaser_lines_that_place_the_laser_alike_give_its_mounting(tmp_path, capsys) -> None:
    # the laser pose of every line 0.2 m ahead, 0.05 m left, 0.3 rad turned from the robot's:
    # the mounting, also against a PARAM that says otherwise (it put end points 0.2 m off)
    mount = (0.2, 0.05, 0.3)
    lines = ''.join(_flaser_on(mount, 1.0 + 0.1 * k, (0.1 * k, 0.02 * k, 0.05 * k))
                    for k in range(5))
    for name, text in (('lines', lines),
                       ('param', 'PARAM robot_frontlaser_offset 0.5 nohost 0\n' + lines)):
        log = tmp_path / f'{name}.log'
        log.write_text(text)
        assert cli_main(['import-carmen', str(log), '-o', str(tmp_path / name)]) == 0
        err = capsys.readouterr().err
        assert 'note: the laser is mounted at (0.200, 0.050) m, 17.2 deg' in err, err
        assert ('which they outvote' in err) == (name == 'param')
        tf = _bag(tmp_path / name)['/tf_static'][0][1].transforms[0]
        assert (tf.transform.translation.x, tf.transform.translation.y) == pytest.approx(
            mount[:2], abs=1e-5)
        assert 2 * math.atan2(tf.transform.rotation.z, tf.transform.rotation.w) == \
            pytest.approx(mount[2], abs=1e-5)
    # lines whose two poses differ from line to line (a corrected log) say nothing of it
    drift = ''.join(_flaser_on((0.01 * k, 0.0, 0.0), 1.0 + 0.1 * k, (0.1 * k, 0.0, 0.0))
                    for k in range(5))
    (tmp_path / 'drift.log').write_text(drift)
    assert cli_main(['import-carmen', str(tmp_path / 'drift.log'), '-o',
                     str(tmp_path / 'drift'), '--quiet']) == 0
    assert '/tf_static' not in _bag(tmp_path / 'drift')


def test_an_angular_offset_param_in_degrees_is_refused(tmp_path, capsys) -> None:
    log = tmp_path / 'deg.log'
    log.write_text('PARAM robot_frontlaser_angular_offset 17.1887 nohost 0\n'
                   + _flaser(180, 1.0, (0, 0, 0)))
    assert cli_main(['import-carmen', str(log), '-o', str(tmp_path / 'b')]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and 'robot_frontlaser_angular_offset 17.1887' in err[0], err
    assert 'degrees' in err[0] and not (tmp_path / 'b').exists()


def _rawlaser(stamp: float, n: int = 241) -> str:
    ranges = ' '.join(['2.00'] * n)
    # 240 deg at 1 deg from -120 deg, 5.6 m max range
    return (f'RAWLASER1 0 -2.094395 4.188790 0.017453 5.6 0.01 0 {n} {ranges} 0 '
            f'{stamp:.6f} host {stamp:.6f}\n')


def test_a_log_of_rawlaser1_and_odom_lines_is_imported(tmp_path) -> None:
    log = tmp_path / 'raw.log'
    log.write_text('PARAM robot_frontlaser_offset 0.1 nohost 0\n'
                   'ODOM 0.0 0.0 0.0 0.0 0.0 0.0 1.000000 host 1.0\n' + _rawlaser(1.05)
                   + 'ODOM 0.1 0.0 0.0 0.0 0.0 0.0 1.100000 host 1.1\n' + _rawlaser(1.15))
    assert cli_main(['import-carmen', str(log), '-o', str(tmp_path / 'b'), '--quiet']) == 0
    msgs = _bag(tmp_path / 'b')
    assert [t for t, _ in msgs['/scan']] == [1_050_000_000, 1_150_000_000]
    assert [t for t, _ in msgs['/odom']] == [1_000_000_000, 1_100_000_000]
    scan = msgs['/scan'][0][1]
    assert len(scan.ranges) == 241 and scan.range_max == pytest.approx(5.6)
    assert scan.angle_min == pytest.approx(math.radians(-120), abs=1e-5)
    assert scan.angle_increment == pytest.approx(math.radians(1), abs=1e-6)
    assert msgs['/tf_static'][0][1].transforms[0].transform.translation.x == pytest.approx(0.1)


def test_rawlaser1_without_odom_lines_is_refused(tmp_path, capsys) -> None:
    log = tmp_path / 'raw.log'
    log.write_text(_rawlaser(1.05) + _rawlaser(1.15))
    assert cli_main(['import-carmen', str(log), '-o', str(tmp_path / 'b')]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and 'RAWLASER1' in err[0] and 'ODOM' in err[0]


def test_rawlaser1_lines_beside_flaser_lines_are_skipped(tmp_path, capsys) -> None:
    log = tmp_path / 'both.log'
    log.write_text(_rawlaser(1.0) + _flaser(180, 1.0, (0, 0, 0))
                   + _rawlaser(1.1) + _flaser(180, 1.1, (0.1, 0, 0)))
    assert cli_main(['import-carmen', str(log), '-o', str(tmp_path / 'b')]) == 0
    assert len(_bag(tmp_path / 'b')['/scan']) == 2
    assert 'RAWLASER1 2' in capsys.readouterr().err


def test_a_log_without_laser_lines_says_what_it_holds(tmp_path, capsys) -> None:
    log = tmp_path / 'odom.log'
    log.write_text('PARAM robot_frontlaser_offset 0.0 nohost 0\n'
                   'ODOM 0.0 0.0 0.0 0.0 0.0 0.0 1.000000 host 1.0\n'
                   'ODOM 0.1 0.0 0.0 0.0 0.0 0.0 1.100000 host 1.1\n'
                   'NEFF 30 1.1 host 1.1\n')
    assert cli_main(['import-carmen', str(log), '-o', str(tmp_path / 'b')]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and 'ODOM 2' in err[0] and 'NEFF 1' in err[0] and 'PARAM 1' in err[0]
