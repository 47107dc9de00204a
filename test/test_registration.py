"""Registering a prior to scans: a drawing placed off by a known amount is put back."""
from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from prior_slam.cli import main
from prior_slam.core.grid import GridSpec
from prior_slam.core.prior import PriorGrid
from prior_slam.core.registration import (RegistrationConfig, RegistrationError,
                                          apply_correction, correction_matrix, grid_centre,
                                          register_points, register_prior, scan_endpoints)
from prior_slam.core.scan import Scan

REPO = Path(__file__).resolve().parents[1]
RES = 0.05
SPEC = GridSpec(RES, 180, 140, 0.0, 0.0)
# wall boxes (x0, y0, x1, y1) of the drawing, their faces on cell edges: two rooms, a door,
# two pillars
BOXES = [(0.5, 0.5, 8.5, 0.7), (0.5, 6.3, 8.5, 6.5), (0.5, 0.5, 0.7, 6.5), (8.3, 0.5, 8.5, 6.5),
         (4.4, 0.7, 4.5, 3.0), (4.4, 4.0, 4.5, 6.3), (2.0, 2.0, 2.6, 2.4), (6.2, 4.6, 7.0, 5.0)]
POSES = [(2.0, 3.5, 0.3), (3.0, 1.5, 1.8), (6.5, 2.0, -2.0), (6.0, 5.5, 3.0), (1.5, 5.0, -0.7)]


def drawing_prior(boxes: list[tuple[float, float, float, float]] = BOXES) -> PriorGrid:
    walls = np.zeros(SPEC.shape, bool)
    for x0, y0, x1, y1 in boxes:
        walls[round(y0 / RES):round(y1 / RES), round(x0 / RES):round(x1 / RES)] = True
    inside = np.zeros(SPEC.shape, bool)
    inside[10:130, 10:170] = True
    p = np.where(walls, 0.8, 0.1)
    p[~inside] = 0.5
    return PriorGrid(p_occ=p, spec=SPEC, walls=walls, inside=inside, unknown=~inside)


def ray_box(ox: float, oy: float, dx: np.ndarray, dy: np.ndarray,
            box: tuple[float, float, float, float]) -> np.ndarray:
    """Distance along unit rays from (ox, oy) to an axis-aligned box (+inf: missed)."""
    x0, y0, x1, y1 = box
    tmin = np.full(dx.shape, -np.inf)
    tmax = np.full(dx.shape, np.inf)
    for o, d, lo, hi in ((ox, dx, x0, x1), (oy, dy, y0, y1)):
        with np.errstate(divide='ignore', invalid='ignore'):
            t1, t2 = (lo - o) / d, (hi - o) / d
        inside = lo <= o <= hi
        a = np.where(d == 0, -np.inf if inside else np.inf, np.minimum(t1, t2))
        b = np.where(d == 0, np.inf if inside else -np.inf, np.maximum(t1, t2))
        tmin, tmax = np.maximum(tmin, a), np.minimum(tmax, b)
    return np.where((tmax >= tmin) & (tmin > 0), tmin, np.inf)


def scans_of_moved_building(correction: tuple[float, float, float],
                            poses: list[tuple[float, float, float]], noise: float = 0.0,
                            beams: int = 360, fov: float = 2 * math.pi, seed: int = 0,
                            boxes: list[tuple[float, float, float, float]] = BOXES
                            ) -> list[Scan]:
    """Exact scans at map-frame sensor poses of a building that is the drawing moved by
    ``correction`` (dx, dy, dyaw about the grid centre)."""
    inv = np.linalg.inv(correction_matrix(*correction, grid_centre(SPEC)))
    rng = np.random.default_rng(seed)
    inc = fov / beams
    amin = -fov / 2
    out = []
    for x, y, yaw in poses:
        o = inv @ np.array([x, y, 1.0])
        ang = amin + inc * np.arange(beams) + yaw - correction[2]
        r = np.full(beams, np.inf)
        for b in boxes:
            r = np.minimum(r, ray_box(o[0], o[1], np.cos(ang), np.sin(ang), b))
        r = r + noise * rng.standard_normal(beams)
        r[r > 6.0] = np.inf
        out.append(Scan(ranges=r, angle_min=amin, angle_increment=inc, range_min=0.05,
                        range_max=6.0))
    return out


@pytest.mark.parametrize('correction', [(0.04, -0.03, 1.0), (-0.1, 0.07, -1.5),
                                        (0.3, 0.0, 5.0), (-0.21, 0.21, -5.0)])
def test_a_known_misplacement_is_recovered(correction: tuple[float, float, float]) -> None:
    corr = (correction[0], correction[1], math.radians(correction[2]))
    scans = scans_of_moved_building(corr, POSES)
    reg = register_prior(drawing_prior(), scans, POSES)
    assert reg.centre == pytest.approx(grid_centre(SPEC))
    assert math.hypot(reg.dx - corr[0], reg.dy - corr[1]) < 0.01
    assert abs(math.degrees(reg.dyaw) - correction[2]) < 0.2
    d = reg.diagnostics
    assert d['inlier_fraction_after'] > 0.99
    assert d['rms_after'] < d['rms_before']
    assert d['scans'] == len(POSES)


def test_noisy_scans_are_registered_within_a_centimetre() -> None:
    corr = (0.1, 0.05, math.radians(-1.5))
    scans = scans_of_moved_building(corr, POSES, noise=0.01, seed=3)
    reg = register_prior(drawing_prior(), scans, POSES)
    assert math.hypot(reg.dx - corr[0], reg.dy - corr[1]) < 0.01
    assert abs(math.degrees(reg.dyaw - corr[2])) < 0.2


def test_drifting_odometry_is_absorbed_by_refining_the_scan_poses() -> None:
    corr = (0.08, -0.06, math.radians(1.5))
    true_poses = [(2.0, 3.5, k * 1.2) for k in range(6)]
    scans = scans_of_moved_building(corr, true_poses, beams=90, fov=math.radians(57))
    # odometry from the exact start: yaw drifts by 1 deg per scan
    odom = [(x, y, yaw + math.radians(1.0) * k) for k, (x, y, yaw) in enumerate(true_poses)]
    rigid = register_prior(drawing_prior(), scans, odom, RegistrationConfig(refine_poses=False))
    joint = register_prior(drawing_prior(), scans, odom)
    err = [abs(math.degrees(r.dyaw - corr[2])) for r in (rigid, joint)]
    assert err[1] < 0.3
    assert err[1] < err[0]


def test_applying_a_correction_moves_the_prior_on_its_own_cells() -> None:
    prior = drawing_prior()
    moved = apply_correction(prior, (0.1, -0.05, 0.0))     # 2 cells right, 1 down
    assert moved.spec == prior.spec
    assert np.array_equal(moved.p_occ[:-1, 2:], prior.p_occ[1:, :-2])
    assert np.array_equal(moved.walls[:-1, 2:], prior.walls[1:, :-2])
    # cells that came from outside the grid are unknown
    assert np.all(moved.p_occ[:, :2] == 0.5) and moved.unknown[:, :2].all()
    assert not moved.walls[:, :2].any()
    # a rotation keeps the categories: every value is one the prior had
    turned = apply_correction(prior, (0.0, 0.0, math.radians(3.0)))
    assert set(np.unique(turned.p_occ)) <= set(np.unique(prior.p_occ))
    assert not np.array_equal(turned.walls, prior.walls)


def test_registering_the_applied_correction_undoes_it() -> None:
    corr = (0.12, -0.04, math.radians(2.0))
    scans = scans_of_moved_building(corr, POSES)
    prior = drawing_prior()
    reg = register_prior(prior, scans, POSES)
    again = register_prior(apply_correction(prior, reg), scans, POSES)
    # what is left is below the cells' quantisation of the rotated drawing
    assert math.hypot(again.dx, again.dy) < 0.03
    assert abs(math.degrees(again.dyaw)) < 0.3


def test_too_few_end_points_are_refused_naming_the_count() -> None:
    scans = scans_of_moved_building((0.0, 0.0, 0.0), POSES[:1], beams=40)
    n = len(scan_endpoints(scans, POSES[:1]))
    assert 0 < n < 100
    with pytest.raises(RegistrationError, match=rf'too few scan end points.*: {n} \(need at '
                                                r'least 100'):
        register_prior(drawing_prior(), scans, POSES[:1])


def test_scans_of_another_building_are_refused() -> None:
    other = [(1.0, 1.0, 3.0, 1.3), (1.0, 1.0, 1.3, 5.5), (3.5, 2.0, 7.5, 2.4), (6.0, 3.0, 6.4, 6.0)]
    scans = scans_of_moved_building((0.0, 0.0, 0.0), POSES, boxes=other)
    prior = drawing_prior(BOXES[6:])          # only the two pillars
    with pytest.raises(RegistrationError, match='inlier fraction 0.[0-4][0-9]{2} after'):
        register_prior(prior, scans, POSES)


@pytest.mark.parametrize('scale', [1.1, 0.9])
def test_a_drawing_at_the_wrong_scale_is_refused_naming_the_scale(scale: float) -> None:
    # The plan's resolution misread by 10%: no rigid correction fits it, but a rigid fit still
    # puts many end points on walls near the robot; the drawing at the right scale fits far
    # better, and is named, instead of a correction fitted to the wrong drawing.
    cx, cy = 4.5, 3.5
    building = [(cx + scale * (x0 - cx), cy + scale * (y0 - cy), cx + scale * (x1 - cx),
                 cy + scale * (y1 - cy)) for x0, y0, x1, y1 in BOXES]
    poses = POSES[:2]
    scans = scans_of_moved_building((0.0, 0.0, 0.0), poses, boxes=building)
    with pytest.raises(RegistrationError, match=rf'better at {scale:g} times its scale'):
        register_prior(drawing_prior(), scans, poses)
    # with the check off the drawing is registered as it is (the user's call)
    as_drawn = RegistrationConfig(alternatives=False, min_inlier_fraction=0.0, max_shift=10.0,
                                  max_near_loss=1.0,
                                  max_sd_shift=10.0, max_sd_yaw=90.0, max_sd_walls=10.0)
    register_prior(drawing_prior(), scans, poses, as_drawn)


def test_a_mirrored_drawing_is_refused_as_mirrored() -> None:
    # an asymmetric building, and the drawing of it flipped left to right about its middle
    # (the outer walls still match, the inner ones do not); the drawing unflipped fits
    drawn = [(0.5, 0.5, 8.5, 0.7), (0.5, 6.3, 8.5, 6.5), (0.5, 0.5, 0.7, 6.5),
             (8.3, 0.5, 8.5, 6.5), (2.4, 0.7, 2.6, 4.0), (5.5, 4.4, 8.3, 4.6),
             (6.3, 1.5, 6.9, 2.1)]
    building = [(9.0 - x1, y0, 9.0 - x0, y1) for x0, y0, x1, y1 in drawn]
    poses = [(4.0, 3.0, 0.3), (4.5, 5.5, 1.8)]
    scans = scans_of_moved_building((0.0, 0.0, 0.0), poses, boxes=building)
    with pytest.raises(RegistrationError, match=r'better mirrored \(100% .* against 7\d% as '
                                                r'placed\); the drawing looks flipped'):
        register_prior(drawing_prior(drawn), scans, poses)
    right = scans_of_moved_building((0.0, 0.0, 0.0), poses, boxes=drawn)
    assert register_prior(drawing_prior(drawn), right, poses).diagnostics[
        'inlier_fraction_after'] > 0.99


def test_one_long_wall_does_not_fix_the_position_and_is_refused() -> None:
    wall = [(0.5, 0.5, 8.5, 0.7)]
    scans = scans_of_moved_building((0.0, 0.05, 0.0), [(4.0, 2.0, -math.pi / 2)],
                                    beams=200, fov=math.radians(120), boxes=wall)
    with pytest.raises(RegistrationError, match='constraint 0.0[0-4][0-9]* is below'):
        register_prior(drawing_prior(wall), scans, [(4.0, 2.0, -math.pi / 2)])


def test_a_prior_without_walls_is_refused() -> None:
    prior = drawing_prior()
    flat = PriorGrid(p_occ=np.full(SPEC.shape, 0.5), spec=SPEC, walls=np.zeros(SPEC.shape, bool),
                     inside=np.ones(SPEC.shape, bool), unknown=np.ones(SPEC.shape, bool))
    pts = scan_endpoints(scans_of_moved_building((0, 0, 0), POSES), POSES)
    assert len(pts) > 1000
    register_points(prior, pts)
    with pytest.raises(RegistrationError, match='no wall cells'):
        register_points(flat, pts)


# ------------------------------------------------------------------------------------ CLI

@pytest.fixture
def misplaced_prior(tmp_path: Path) -> Path:
    """The arena's prior moved off by (0.1 m, -0.05 m, 2 deg), written as `prior` writes it."""
    from prior_slam.io.prior_file import load_prior, save_prior

    assert main(['prior', str(REPO / 'config' / 'plans' / 'arena.yaml'), '-o',
                 str(tmp_path / 'arena')]) == 0
    prior = load_prior(tmp_path / 'arena.yaml')
    save_prior(tmp_path / 'off', apply_correction(prior, (0.1, -0.05, math.radians(2.0))))
    return tmp_path / 'off.yaml'


def test_cli_writes_the_registered_prior_and_refuses_to_overwrite(
        misplaced_prior: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    from prior_slam.io.prior_file import load_prior

    capsys.readouterr()
    out = tmp_path / 'registered.yaml'
    # the bundled arena bag starts at (1.025, 1.025, 0) in the arena's frame
    argv = ['register', str(misplaced_prior), str(REPO / 'bags' / 'arena_short'), '-o',
            str(out), '--initial-pose', '1.025', '1.025', '0']
    assert main(argv) == 0
    printed = capsys.readouterr().out
    assert 'correction dx' in printed and 'after' in printed
    for suffix in ('.yaml', '.pgm', '.npy', '.png'):
        assert out.with_suffix(suffix).is_file()
    before, after = load_prior(misplaced_prior), load_prior(out)
    truth = load_prior(tmp_path / 'arena.yaml')
    assert after.spec == before.spec
    # the registered walls overlap the drawing's true placement better than the misplaced ones
    overlap = [np.count_nonzero(g.walls & truth.walls) for g in (before, after)]
    assert overlap[1] > 1.5 * overlap[0]
    stamp = out.stat().st_mtime_ns
    assert main(argv) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and 'exists' in err[0] and '--force' in err[0]
    assert out.stat().st_mtime_ns == stamp
    assert main([*argv, '--force']) == 0
    # the limits on the correction are the user's: 0.1 m off is too far for --max-shift 0.05
    capsys.readouterr()
    assert main([*argv, '--force', '--max-shift', '0.05']) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and 'max_shift 0.05 m' in err[0]


def test_cli_fits_a_finer_prior_of_the_same_drawing_and_moves_the_given_one(
        misplaced_prior: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    from prior_slam.io.prior_file import load_prior, save_prior

    undo = np.linalg.inv(correction_matrix(0.1, -0.05, math.radians(2.0),
                                           grid_centre(load_prior(misplaced_prior).spec)))
    assert main(['prior', str(REPO / 'config' / 'plans' / 'arena.yaml'), '-o',
                 str(tmp_path / 'fine'), '--resolution', '0.025']) == 0
    save_prior(tmp_path / 'fine_off', apply_correction(load_prior(tmp_path / 'fine.yaml'),
                                                       (0.1, -0.05, math.radians(2.0))))
    common = ['register', str(misplaced_prior), str(REPO / 'bags' / 'arena_short'),
              '--initial-pose', '1.025', '1.025', '0']
    errors = []
    for name, extra in (('coarse', []), ('fine', ['--fit-prior',
                                                 str(tmp_path / 'fine_off.yaml')])):
        capsys.readouterr()
        assert main([*common, '-o', str(tmp_path / f'reg_{name}.yaml'), *extra]) == 0
        out = load_prior(tmp_path / f'reg_{name}.yaml')
        assert out.spec == load_prior(misplaced_prior).spec     # PRIOR's grid, moved
        # the correction printed, as a transform, against the exact undo
        words = capsys.readouterr().out.split()
        dx, dy = float(words[words.index('dx') + 1]), float(words[words.index('dy') + 1])
        dyaw = math.radians(float(words[words.index('dyaw') + 1]))
        m = correction_matrix(dx, dy, dyaw, grid_centre(out.spec))
        corners = np.array([[0.0, 0.0, 1.0], [3.0, 4.0, 1.0], [0.0, 4.0, 1.0], [3.0, 0.0, 1.0]])
        errors.append(float(np.abs((m - undo) @ corners.T)[:2].max()))
    # the fine fit lands nearer the exact undo than the coarse one, within a centimetre
    assert errors[1] < errors[0] and errors[1] < 0.01
    assert main([*common, '-o', str(tmp_path / 'x.yaml'), '--fit-prior',
                 str(tmp_path / 'missing.yaml')]) == 2
    assert 'fit-prior' in capsys.readouterr().err


def test_cli_writes_the_drawing_placed_by_the_correction(tmp_path: Path,
                                                         capsys: pytest.CaptureFixture[str]
                                                         ) -> None:
    # A user places the drawing by eye in its plan YAML (15 cm, 10 cm and 3 deg off), makes
    # the prior, registers it with --plan, and rebuilds the prior from the plan written.
    import yaml

    from prior_slam.io.prior_file import load_prior

    src = REPO / 'config' / 'plans' / 'arena.yaml'
    doc = yaml.safe_load(src.read_text(encoding='utf-8'))
    true_origin = np.array(doc['origin'], dtype=float)
    doc['image'] = str((src.parent / doc['image']).resolve())
    doc['origin'] = [float(true_origin[0]) + 0.15, float(true_origin[1]) + 0.1,
                     math.radians(3.0)]
    by_eye = tmp_path / 'by_eye.yaml'
    by_eye.write_text(yaml.safe_dump(doc), encoding='utf-8')
    for name, plan in (('truth', src), ('off', by_eye)):
        assert main(['prior', str(plan), '-o', str(tmp_path / name)]) == 0
    argv = ['register', str(tmp_path / 'off.yaml'), str(REPO / 'bags' / 'arena_short'),
            '-o', str(tmp_path / 'reg.yaml'), '--initial-pose', '1.025', '1.025', '0',
            '--plan', str(by_eye)]
    assert main(argv) == 0
    assert 'reg_plan.yaml' in capsys.readouterr().out
    moved = yaml.safe_load((tmp_path / 'reg_plan.yaml').read_text(encoding='utf-8'))
    assert Path(moved['image']).is_absolute() and moved['resolution'] == doc['resolution']

    def corners(origin: list[float]) -> np.ndarray:   # the drawing's corners in the map frame
        c, s_ = math.cos(origin[2]), math.sin(origin[2])
        local = np.array([[0.0, 0.0], [3.0, 0.0], [3.0, 4.0], [0.0, 4.0]])
        return local @ np.array([[c, s_], [-s_, c]]) + np.array(origin[:2])

    before = np.linalg.norm(corners(doc['origin']) - corners(list(true_origin)), axis=1).max()
    after = np.linalg.norm(corners(moved['origin']) - corners(list(true_origin)), axis=1).max()
    assert after < 0.08 and after < before / 3     # 7 scans fix the yaw to about 0.6 deg (sd)
    # the prior rebuilt from it overlaps the true prior's walls better than the one by eye
    assert main(['prior', str(tmp_path / 'reg_plan.yaml'), '-o', str(tmp_path / 'rebuilt')]) == 0
    truth = load_prior(tmp_path / 'truth.yaml')

    def overlap(name: str) -> float:     # share of its wall cells on a true wall cell
        p = load_prior(tmp_path / f'{name}.yaml')
        rr, cc = truth.spec.world_to_cell(*p.spec.cell_to_world(*np.nonzero(p.walls)))
        ok = truth.spec.contains(rr, cc)
        return float(truth.walls[rr[ok], cc[ok]].sum()) / max(1, int(p.walls.sum()))

    assert overlap('rebuilt') > overlap('off') + 0.2
    # an existing plan output is refused like the others
    assert main(argv) == 2 and 'exists' in capsys.readouterr().err
    # a plan whose drawing does not decode is refused before any work, naming the image
    (tmp_path / 'text.png').write_text('not an image')
    (tmp_path / 'broken.yaml').write_text('image: text.png\nresolution: 0.01\n')
    argv = argv[:3] + ['-o', str(tmp_path / 'reg2.yaml')] + argv[5:-1] + [
        str(tmp_path / 'broken.yaml')]
    assert main(argv) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and 'text.png' in err[0] and 'decoded' in err[0]
    assert not (tmp_path / 'reg2.yaml').exists()


def test_cli_plan_must_place_the_drawing_where_the_prior_has_it(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    # A prior placed with `prior --origin` (or --plan-resolution) is not where its plan YAML
    # puts the drawing: moving that YAML's origin would write a wrongly placed plan, silently.
    src = REPO / 'config' / 'plans' / 'arena.yaml'
    bag = str(REPO / 'bags' / 'arena_short')
    pose = ['--initial-pose', '1.025', '1.025', '0']
    for name, extra in (('moved', ['--origin', '-0.1', '-0.25', '0.0349']),
                        ('scaled', ['--plan-resolution', '0.0105']), ('same', [])):
        assert main(['prior', str(src), '-o', str(tmp_path / name), *extra]) == 0
        capsys.readouterr()
        code = main(['register', str(tmp_path / f'{name}.yaml'), bag, '-o',
                     str(tmp_path / f'{name}_reg.yaml'), *pose, '--plan', str(src)])
        err = capsys.readouterr().err.strip().splitlines()
        if name == 'same':
            assert code == 0 and (tmp_path / 'same_reg_plan.yaml').is_file()
            continue
        assert code == 2 and len(err) == 1
        assert 'does not place the drawing where the prior has it' in err[0]
        assert str(src) in err[0]
        assert not (tmp_path / f'{name}_reg.yaml').exists()
        assert not (tmp_path / f'{name}_reg_plan.yaml').exists()


def test_cli_missing_bag_is_one_line_and_exit_2(misplaced_prior: Path, tmp_path: Path,
                                                capsys: pytest.CaptureFixture[str]) -> None:
    capsys.readouterr()
    out = tmp_path / 'x.yaml'
    assert main(['register', str(misplaced_prior), str(tmp_path / 'no_such_bag'), '-o',
                 str(out)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and 'no_such_bag' in err[0]
    assert not out.exists()


def test_walls_seen_only_far_along_drifting_odometry_are_refused() -> None:
    # the first scan (the anchor) sees three points; the walls are seen only along 5 m of
    # odometry after it
    poses = [(1.5 + 0.5 * k, 3.5, 0.0) for k in range(11)]
    scans = scans_of_moved_building((0.05, 0.0, 0.0), poses, beams=180, fov=math.radians(57))
    first = scans[0]
    few = np.full(first.ranges.size, np.inf)
    few[:3] = first.ranges[:3]
    assert np.isfinite(few).sum() == 3
    scans[0] = Scan(ranges=few, angle_min=first.angle_min,
                    angle_increment=first.angle_increment, range_min=first.range_min,
                    range_max=first.range_max)
    # (the walls seen here fix the position only at about min_constraint, 0.049: that check
    # is set aside, this test is about the uncertainty the drifting odometry leaves)
    cfg = RegistrationConfig(scans=11, odometry_alphas=(0.02, 0.005, 0.02, 0.005),
                             min_constraint=0.0)
    with pytest.raises(RegistrationError, match=r'standard deviation 0\.[0-9]+ m'):
        register_prior(drawing_prior(), scans, poses, cfg)
    # held at their odometry poses (exact here) the same scans register
    held = register_prior(drawing_prior(), scans, poses,
                          RegistrationConfig(scans=11, refine_poses=False, min_constraint=0.0))
    assert abs(held.dx - 0.05) < 0.01


def test_scans_that_see_nothing_are_passed_over() -> None:
    # A robot starting in open space: its first scans hold no hit. Registration uses the
    # first scans that do, anchored at the first of them.
    corr = (0.1, 0.05, math.radians(-1.5))
    blind = [(4.0 + 0.1 * k, 3.5, 0.0) for k in range(4)]
    scans = scans_of_moved_building(corr, blind + POSES)
    for k in range(len(blind)):
        scans[k] = Scan(ranges=np.full(scans[k].ranges.size, np.nan),
                        angle_min=scans[k].angle_min, angle_increment=scans[k].angle_increment,
                        range_min=scans[k].range_min, range_max=scans[k].range_max)
    reg = register_prior(drawing_prior(), scans, blind + POSES, RegistrationConfig(scans=5))
    assert reg.diagnostics['scans'] == len(POSES)
    assert math.hypot(reg.dx - corr[0], reg.dy - corr[1]) < 0.01
    assert abs(math.degrees(reg.dyaw - corr[2])) < 0.2


def test_end_points_are_not_fitted_to_the_far_face_of_a_wall() -> None:
    # The robot sees a 0.2 m thick wall from one side; the building is the drawing moved by
    # exactly that thickness, so at the hand placement every end point on that wall already
    # lies on the drawing's far face. From that start alone (no other starts to rescue it) the
    # fit must still move the drawing by the wall's thickness.
    room = [(0.5, 0.5, 8.5, 0.7), (0.5, 6.3, 8.5, 6.5), (0.5, 0.5, 0.7, 6.5),
            (8.3, 0.5, 8.5, 6.5)]
    poses = [(7.2, 3.5, 0.0), (7.4, 2.5, 0.5), (7.3, 4.5, -0.5)]
    one_start = {'refine_poses': False, 'start_yaws': (0.0,), 'start_shift': 0.0}
    for corr in [(0.2, 0.0, 0.0), (0.2, 0.05, 0.0), (0.19, 0.0, math.radians(0.5))]:
        scans = scans_of_moved_building(corr, poses, boxes=room)
        reg = register_prior(drawing_prior(room), scans, poses, RegistrationConfig(**one_start))
        assert math.hypot(reg.dx - corr[0], reg.dy - corr[1]) < 0.01
        # without the facing test the far face is a perfect-looking fit, a wall's width off
        blind = register_prior(drawing_prior(room), scans, poses,
                               RegistrationConfig(**one_start, facing_faces=False))
        assert abs(blind.dx - corr[0]) > 0.15
        assert blind.diagnostics['inlier_fraction_after'] > 0.99


def test_a_rotation_too_loose_for_a_large_building_is_refused() -> None:
    # The same two noisy Kinect scans fix the yaw to about 0.7 deg (sd): enough for a 9 m
    # building, not for one whose far wall is 30 m away (0.3 m there).
    def prior_of_width(width_m: float) -> PriorGrid:
        spec = GridSpec(RES, round(width_m / RES), 140, 0.0, 0.0)
        walls = np.zeros(spec.shape, bool)
        for x0, y0, x1, y1 in [*BOXES, (width_m - 1.0, 0.5, width_m - 0.8, 6.5)]:
            walls[round(y0 / RES):round(y1 / RES), round(x0 / RES):round(x1 / RES)] = True
        inside = np.zeros(spec.shape, bool)
        inside[10:130, 10:spec.width - 10] = True
        p = np.where(walls, 0.8, 0.1)
        p[~inside] = 0.5
        return PriorGrid(p_occ=p, spec=spec, walls=walls, inside=inside, unknown=~inside)

    poses = POSES[:2]
    scans = scans_of_moved_building((0.0, 0.0, 0.0), poses, noise=0.02, beams=180,
                                    fov=math.radians(57))
    small = register_prior(prior_of_width(9.0), scans, poses)
    assert small.diagnostics['sd_walls'] < 0.2
    with pytest.raises(RegistrationError, match=r'farthest walls .* 0\.[0-9]+ m .*max_sd_walls'):
        register_prior(prior_of_width(30.0), scans, poses)



def test_a_robot_made_map_placed_right_is_not_called_the_wrong_scale_nor_moved(datasets) -> None:
    # The TurtleBot 4 bag's building, its own nav2 map as the prior (as_is, as the README
    # advises for robot-made maps), placed at the bag's start (found by a search independent
    # of the product: 97.7% of the first scans' end points within 0.1 m of the map's occupied
    # pixels). A robot-made map's walls are traces around the surfaces, so half the true end
    # points lie past a trace's middle: the registration must neither call it a drawing at
    # 1.03 times its scale nor move it off (it moved 0.18 m / 1.4 deg, to a worse fit).
    from prior_slam.core.prior import PriorConfig, build_prior
    from prior_slam.io.plan import load_plan
    from prior_slam.offline import read_first_scans

    from conftest import dataset_file

    root = dataset_file(datasets, 'ros2_bag_turtlebot4_olin_mac')
    prior = build_prior(load_plan(dataset_file(root, 'maps/mac_1st_floor_9_23.yaml')),
                        PriorConfig(extraction='as_is'))
    scans, poses = read_first_scans(str(dataset_file(root, 'bags/macfirst_floor_take_2')), 15,
                                    (6.445, -8.895, 1.7104))
    try:
        reg = register_prior(prior, scans, poses)
    except RegistrationError as err:
        assert 'times its scale' not in str(err), err
        assert 'than the drawing as placed' in str(err), err
    else:
        assert math.hypot(reg.dx, reg.dy) < 0.05 and abs(math.degrees(reg.dyaw)) < 0.5


@pytest.mark.parametrize('command', ['register', 'slam'])
def test_an_initial_yaw_in_degrees_is_refused_saying_so(command, tmp_path, capsys) -> None:
    from prior_slam.cli import main as cli_main

    (tmp_path / 'p.yaml').write_text('image: p.pgm\nresolution: 0.05\norigin: [0, 0, 0]\n')
    args = ([command, str(tmp_path / 'p.yaml'), str(tmp_path / 'bag')] if command == 'register'
            else [command, str(tmp_path / 'bag')])
    code = cli_main(args + ['-o', str(tmp_path / 'out'), '--initial-pose', '7.5', '20', '95'])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and len(err) == 1, err
    assert '--initial-pose yaw 95 is more than a full turn: it is in radians (if you meant ' \
        '95 deg, give 1.6581)' in err[0]
