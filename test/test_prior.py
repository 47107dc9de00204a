"""The prior grid: a golden plan, geometry, files, configuration and the CLI."""
from __future__ import annotations

import dataclasses
import math
import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest

from prior_slam.core.grid import GridSpec
from prior_slam.core.prior import (PriorConfig, PriorGrid, build_prior, cell_fractions,
                                   plan_grid_spec, rasterise_mask, uninformative_prior)
from prior_slam.errors import ConfigError, PlanError
from prior_slam.io.plan import FloorPlan, load_plan
from prior_slam.io.prior_file import load_prior, save_prior


def _plan(mask: np.ndarray, res: float = 0.01, origin=(0.0, 0.0, 0.0)) -> FloorPlan:
    rgb = np.where(mask[:, :, None], 0, 255).astype(np.uint8).repeat(3, axis=2)
    return FloorPlan(path=Path('golden.yaml'), image_path=Path('golden.png'), rgb=rgb,
                     ink=mask.astype(np.float32), resolution=res, origin=origin)


def _golden() -> np.ndarray:
    """A 20 x 15 px drawing (1 cm/px) of a 4 x 3 cell room: walls one pixel thick."""
    m = np.zeros((15, 20), bool)
    m[0, :] = m[-1, :] = True
    m[:, 0] = m[:, -1] = True
    return m


def test_golden_plan_gives_the_exact_grid_bottom_row_first() -> None:
    m = _golden()
    m[6:9, 0] = False                                   # a doorway in the left wall, rows 6-8
    prior = build_prior(_plan(m), PriorConfig(extraction='as_is', outside='space'))
    w, s = 0.8, 0.1                                     # P(occupied) of wall, of space
    expected = np.array([[w, w, w, w], [w, s, s, w], [w, w, w, w]])
    # Rows 6-8 from the top are in grid row 1 (pixel rows 5-9 from the top), which still holds
    # wall pixels in rows 5 and 9: with the default rule (any wall pixel) it stays a wall.
    np.testing.assert_allclose(prior.p_occ, expected)
    assert prior.spec == GridSpec(0.05, 4, 3, 0.0, 0.0)
    half = build_prior(_plan(m), PriorConfig(extraction='as_is', outside='space',
                                             wall_fraction=0.5))
    np.testing.assert_allclose(half.p_occ[1], [s, s, s, s])  # 2 and 5 of 25 px are wall
    assert half.p_occ[0, 1] == pytest.approx(s)          # 5 of 25 pixels < 0.5
    assert not half.walls[0].any()


def test_top_row_of_the_drawing_is_the_top_row_of_the_grid() -> None:
    m = np.zeros((10, 10), bool)
    m[0, :] = True
    walls = rasterise_mask(m, _plan(m), plan_grid_spec(_plan(m), 0.05))
    assert walls[1].all() and not walls[0].any()


def test_cell_fractions_are_exact_for_non_integer_cell_sizes() -> None:
    rng = np.random.default_rng(4)
    m = rng.random((37, 53)) < 0.3
    plan = _plan(m, res=0.013)
    spec = plan_grid_spec(plan, 0.05)
    frac = cell_fractions(m, plan, spec)
    # Reference: supersample every pixel 10 x 10 and count samples per cell.
    fine = np.kron(np.flipud(m).astype(np.int64), np.ones((10, 10), np.int64))
    ys, xs = np.nonzero(fine)
    col = np.floor((xs + 0.5) * 0.0013 / 0.05).astype(int)
    row = np.floor((ys + 0.5) * 0.0013 / 0.05).astype(int)
    ref = np.zeros(spec.shape)
    np.add.at(ref, (row, col), 1.0)
    ref *= (0.0013 ** 2) / (0.05 ** 2)
    np.testing.assert_allclose(frac, ref, atol=0.02)
    assert frac.max() <= 1.0 and frac.min() >= 0.0


def test_origin_translates_the_grid_and_yaw_rotates_the_plan_into_it() -> None:
    m = np.zeros((10, 20), bool)
    m[:, 0] = True                                      # left edge of the drawing
    plan = _plan(m, origin=(2.0, -1.0, math.pi / 2))
    spec = plan_grid_spec(plan, 0.05)
    assert (spec.width, spec.height) == (2, 4)
    assert spec.origin_x == pytest.approx(1.9) and spec.origin_y == pytest.approx(-1.0)
    walls = rasterise_mask(m, plan, spec)
    # Rotated 90 deg counter-clockwise, the drawing's left edge lies along the bottom row.
    assert walls[0].all() and not walls[1:].any()
    shifted = plan_grid_spec(_plan(m, origin=(2.0, -1.0, 0.0)), 0.05)
    assert (shifted.origin_x, shifted.origin_y) == (2.0, -1.0)


def test_outside_the_outline_is_unknown_by_default_and_space_on_request() -> None:
    m = np.zeros((40, 40), bool)
    m[10, 10:31] = m[30, 10:31] = True
    m[10:31, 10] = m[10:31, 30] = True
    unknown = build_prior(_plan(m), PriorConfig(extraction='as_is'))
    assert unknown.unknown[0, 0] and unknown.p_occ[0, 0] == 0.5
    assert not unknown.unknown[4, 4] and unknown.p_occ[4, 4] == pytest.approx(0.1)
    space = build_prior(_plan(m), PriorConfig(extraction='as_is', outside='space'))
    assert not space.unknown.any() and space.p_occ[0, 0] == pytest.approx(0.1)


def test_keep_away_clamps_or_multiplies_as_the_thesis_describes() -> None:
    clamp = PriorConfig(p_wall=0.05, p_space=1.0, allow_unusual=True)
    assert (clamp.p_occ_wall, clamp.p_occ_space) == pytest.approx((0.9, 0.1))
    mult = PriorConfig(p_wall=0.2, p_space=1.0, keep_away='multiply', allow_unusual=True)
    assert (mult.p_occ_wall, mult.p_occ_space) == pytest.approx((0.82, 0.1))


def test_uninformative_prior_is_one_half_everywhere() -> None:
    spec = GridSpec(0.05, 5, 4)
    prior = uninformative_prior(spec)
    assert (prior.p_occ == 0.5).all() and prior.unknown.all()
    built = build_prior(_plan(_golden()), PriorConfig(mode='uninformative'))
    assert (built.p_occ == 0.5).all()


@pytest.mark.parametrize('field,kwargs', [
    ('resolution', {'resolution': 0.0}), ('resolution', {'resolution': -1.0}),
    ('p_wall', {'p_wall': 0.5}), ('p_wall', {'p_wall': 0.7}), ('p_space', {'p_space': 0.4}),
    ('p_space', {'p_space': 1.0}), ('wall_fraction', {'wall_fraction': 1.5}),
    ('keep_away', {'keep_away': 'scale'}), ('outside', {'outside': 'wall'}),
    ('mode', {'mode': 'random'}), ('extraction', {'extraction': 'magic'}),
    ('p_wall', {'p_wall': 0.0, 'keep_away': 'multiply', 'allow_unusual': True})])
def test_prior_config_raises_naming_the_field(field: str, kwargs: dict) -> None:
    with pytest.raises(ConfigError, match=field):
        PriorConfig(**kwargs).validate()


def test_unusual_prior_is_accepted_only_when_asked_for() -> None:
    PriorConfig(p_wall=0.7, p_space=0.3, allow_unusual=True).validate()


def test_prior_files_round_trip_exactly_and_within_one_percent_without_npy(tmp_path) -> None:
    m = _golden()
    prior = build_prior(_plan(m), PriorConfig(extraction='as_is', p_wall=0.33, p_space=0.77))
    paths = save_prior(tmp_path / 'room', prior)
    assert {p.suffix for p in paths.values()} == {'.yaml', '.pgm', '.npy', '.png'}
    assert 'mode: scale' in paths['yaml'].read_text()
    back = load_prior(paths['yaml'])
    np.testing.assert_array_equal(back.p_occ, prior.p_occ)
    np.testing.assert_array_equal(back.unknown, prior.unknown)
    assert back.spec == prior.spec
    paths['npy'].unlink()
    approx = load_prior(paths['yaml'])
    assert np.abs(approx.p_occ - prior.p_occ).max() <= 0.01
    np.testing.assert_array_equal(approx.unknown, prior.unknown)


def test_stale_npy_that_does_not_match_the_map_is_ignored(tmp_path) -> None:
    prior = build_prior(_plan(_golden()), PriorConfig(extraction='as_is', outside='space'))
    paths = save_prior(tmp_path / 'room', prior)
    np.save(paths['npy'], np.full(prior.spec.shape, 0.99))
    assert np.abs(load_prior(paths['yaml']).p_occ - prior.p_occ).max() <= 0.01


def _write_plan(tmp_path: Path, origin: str = '[0.5, -1.0, 0.0]') -> Path:
    img = np.full((150, 200), 255, np.uint8)
    cv2.rectangle(img, (5, 5), (194, 144), 0, 10)
    cv2.imwrite(str(tmp_path / 'plan.png'), img)
    (tmp_path / 'plan.yaml').write_text(f'image: plan.png\nresolution: 0.01\norigin: {origin}\n')
    return tmp_path / 'plan.yaml'


def _cli(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, '-m', 'prior_slam', 'prior', *args],
                          capture_output=True, text=True, timeout=120)


def test_prior_cli_writes_the_four_files_matching_build_prior(tmp_path) -> None:
    plan_yaml = _write_plan(tmp_path)
    r = _cli(str(plan_yaml), '-o', str(tmp_path / 'out' / 'room'), '--p-wall', '0.3')
    assert r.returncode == 0, r.stderr
    back = load_prior(tmp_path / 'out' / 'room.yaml')
    ref = build_prior(load_plan(plan_yaml), PriorConfig(p_wall=0.3))
    np.testing.assert_allclose(back.p_occ, ref.p_occ)
    assert back.spec == ref.spec and (back.spec.origin_x, back.spec.origin_y) == (0.5, -1.0)
    assert (tmp_path / 'out' / 'room.png').is_file()
    again = _cli(str(plan_yaml), '-o', str(tmp_path / 'out' / 'room'))
    assert again.returncode == 2 and '--force' in again.stderr


@pytest.mark.parametrize('args,field', [
    (['--resolution', '0'], 'resolution'), (['--p-wall', '0.5'], 'p_wall'),
    (['--p-space', '1.2'], 'p_space'), (['--origin', '1', '2'], 'origin'),
    (['--origin', '1', 'x', '0'], 'origin'), (['--plan-resolution', '-1'], 'plan_resolution')])
def test_prior_cli_exits_2_naming_the_field_and_writes_nothing(tmp_path, args, field) -> None:
    plan_yaml = _write_plan(tmp_path)
    r = _cli(str(plan_yaml), '-o', str(tmp_path / 'out' / 'room'), *args)
    assert r.returncode == 2
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and field in lines[0]
    assert not (tmp_path / 'out').exists()


@pytest.mark.parametrize('origin', ['[0, 0]', '[0, a, 0]', 'nope'])
def test_plan_with_a_bad_origin_raises_naming_origin(tmp_path, origin: str) -> None:
    with pytest.raises(PlanError, match='origin'):
        load_plan(_write_plan(tmp_path, origin))
    r = _cli(str(tmp_path / 'plan.yaml'), '-o', str(tmp_path / 'out' / 'room'))
    assert r.returncode == 2 and 'origin' in r.stderr and not (tmp_path / 'out').exists()


def test_unreadable_plan_image_exits_2_and_writes_nothing(tmp_path) -> None:
    plan_yaml = _write_plan(tmp_path)
    (tmp_path / 'plan.png').write_bytes(b'not a png')
    r = _cli(str(plan_yaml), '-o', str(tmp_path / 'out' / 'room'))
    assert r.returncode == 2 and 'plan.png' in r.stderr
    assert not (tmp_path / 'out').exists()


def test_rotated_plan_keeps_its_wall_area() -> None:
    m = _golden()
    flat = build_prior(_plan(m), PriorConfig(extraction='as_is'))
    turned = build_prior(dataclasses.replace(_plan(m), origin=(0.0, 0.0, math.pi)),
                         PriorConfig(extraction='as_is'))
    np.testing.assert_array_equal(np.rot90(flat.walls, 2), turned.walls)


def test_a_slightly_turned_plan_keeps_its_walls_narrow() -> None:
    # A drawing placed 1.5 deg off square covers a few more cells (its walls now cross cell
    # rows), but it is not widened by the resampling itself: no faint fringe of ink counted as
    # "any wall pixel".
    from prior_slam.io.plan import load_plan

    plan = load_plan(Path(__file__).resolve().parents[1] / 'config' / 'plans' / 'office.yaml')
    cfg = PriorConfig(resolution=0.05)
    flat = int(build_prior(plan, cfg).walls.sum())
    turned = build_prior(dataclasses.replace(plan, origin=(0.0, 0.0, math.radians(1.5))), cfg)
    assert flat < turned.walls.sum() < 1.1 * flat


@pytest.mark.parametrize('name', ['[draft] v2', 'a:b #c', 'plain_name'])
def test_prior_cli_output_names_that_yaml_would_misread_load_back(tmp_path, name: str) -> None:
    plan_yaml = _write_plan(tmp_path)
    r = _cli(str(plan_yaml), '-o', str(tmp_path / name))
    assert r.returncode == 0, r.stderr
    back = load_prior(tmp_path / f'{name}.yaml')
    assert back.spec == build_prior(load_plan(plan_yaml)).spec
    if name == 'plain_name':
        assert 'image: plain_name.pgm\n' in (tmp_path / f'{name}.yaml').read_text()


@pytest.mark.parametrize('stem', ['.', 'folder', 'folder/'])
def test_prior_cli_refuses_a_folder_as_the_output_stem(tmp_path, stem: str) -> None:
    plan_yaml = _write_plan(tmp_path)
    (tmp_path / 'folder').mkdir()
    r = subprocess.run([sys.executable, '-m', 'prior_slam', 'prior', str(plan_yaml), '-o', stem],
                       capture_output=True, text=True, timeout=120, cwd=tmp_path)
    lines = r.stderr.strip().splitlines()
    assert r.returncode == 2 and len(lines) == 1 and 'folder' in lines[0], r.stderr
    assert not list((tmp_path / 'folder').iterdir())
    assert not list(tmp_path.glob('*.pgm'))


def test_prior_cli_refuses_a_grid_too_large_to_be_a_building(tmp_path) -> None:
    # 2 m per pixel typed for 0.02: a 400 m x 300 m sheet at 0.01 m is 1.2e9 cells
    plan_yaml = _write_plan(tmp_path)
    plan_yaml.write_text(plan_yaml.read_text().replace('resolution: 0.01', 'resolution: 2'))
    r = _cli(str(plan_yaml), '-o', str(tmp_path / 'p'), '--resolution', '0.01')
    lines = r.stderr.strip().splitlines()
    assert r.returncode == 2 and len(lines) == 1 and '40000 x 30000 cells' in lines[0], r.stderr


@pytest.mark.parametrize('outline', ['corner gap', 'dashed'])
def test_an_outline_open_at_a_corner_or_dashed_still_encloses_its_rooms(tmp_path,
                                                                       outline: str) -> None:
    # Closing bridges a gap along a wall, not one at an outside corner (both walls stopping
    # 0.6 m short of it) nor the corners of a dashed outline: the rooms must not read as
    # outside the building (unknown).
    img = np.full((500, 700), 255, np.uint8)                 # 7 m x 5 m at 0.01 m per pixel
    x0, y0, x1, y1 = 50, 50, 650, 450
    cv2.rectangle(img, (x0, y0), (x1, y1), 0, 15)
    cv2.line(img, (350, y0), (350, y1), 0, 15)
    if outline == 'corner gap':
        img[y0 - 10:y0 + 60, x0 - 10:x0 + 60] = 255            # the top-left corner missing
    else:
        for t in range(0, 700, 100):                         # 0.4 m gaps every metre
            img[:, t + 60:t + 100][img[:, t + 60:t + 100] == 0] = 255
            img[t + 60:t + 100, :][img[t + 60:t + 100, :] == 0] = 255
    cv2.imwrite(str(tmp_path / 'plan.png'), img)
    (tmp_path / 'plan.yaml').write_text('image: plan.png\nresolution: 0.01\norigin: [0, 0, 0]\n')
    prior = build_prior(load_plan(tmp_path / 'plan.yaml'), PriorConfig(extraction='as_is'))
    assert prior.spec.shape == (100, 140)                    # 0.05 m cells, bottom row first
    rows, cols = np.indices(prior.spec.shape)
    rooms = (rows >= 13) & (rows < 87) & (cols >= 13) & (cols < 127) & ~prior.walls
    rooms &= ~((rows >= 67) & (cols < 33))                   # within 1 m of the open corner
    assert prior.unknown[rooms].mean() < 0.02
    assert prior.unknown[:1].all() and prior.unknown[:, :1].all()   # the sheet's margin


def test_prior_cli_warns_when_the_outline_leaks_through_a_wide_opening(tmp_path) -> None:
    # A building whose whole east wall is missing (a glass facade the drawing leaves out):
    # the rooms are unknown, and the user is told to raise --max-door-width.
    img = np.full((500, 700), 255, np.uint8)
    cv2.rectangle(img, (50, 50), (650, 450), 0, 15)
    cv2.line(img, (200, 50), (200, 450), 0, 15)         # a small west room stays enclosed
    plan_yaml = tmp_path / 'plan.yaml'
    for name, gap in (('closed', False), ('open', True)):
        drawn = img.copy()
        if gap:
            drawn[40:460, 640:660] = 255
        cv2.imwrite(str(tmp_path / f'drawing_{name}.png'), drawn)
        plan_yaml.write_text(f'image: drawing_{name}.png\nresolution: 0.01\n'
                             'origin: [0, 0, 0]\n')
        r = _cli(str(plan_yaml), '-o', str(tmp_path / name), '--extraction', 'as_is')
        assert r.returncode == 0, r.stderr
        assert ('--max-door-width' in r.stderr) == gap, r.stderr
    r = _cli(str(plan_yaml), '-o', str(tmp_path / 'wide'), '--extraction', 'as_is',
             '--max-door-width', '4.5')
    assert r.returncode == 0 and 'warning' not in r.stderr, r.stderr
    assert load_prior(tmp_path / 'wide.yaml').unknown.mean() < \
        load_prior(tmp_path / 'open.yaml').unknown.mean()


def _building_on_a_sheet(tmp_path: Path, frame: bool, core: float = 0.0,
                         entrance: bool = True, filled_block: bool = False) -> PriorGrid:
    """A 10 m x 6 m building with two rooms and a 1 m entrance, 2 m inside a sheet frame with
    a title block (or no frame); ``core``: instead of the partition, a free-standing core
    taking that share of the floor, centred in the open plan. 1 cm per pixel, 0.05 m cells."""
    img = np.full((1000, 1400), 255, np.uint8)                # 14 m x 10 m
    cv2.rectangle(img, (200, 200), (1200, 800), 0, 15)
    if entrance:
        img[793:808, 600:700] = 255                           # the entrance, south wall
    if core:
        hw, hh = int(500 * math.sqrt(core)), int(300 * math.sqrt(core))
        cv2.rectangle(img, (700 - hw, 500 - hh), (700 + hw, 500 + hh), 0, 15)
    else:
        cv2.line(img, (500, 200), (500, 800), 0, 15)
        img[400:480, 493:508] = 255                           # a door in the partition
    if frame:
        cv2.rectangle(img, (20, 20), (1380, 980), 0, 6)
        cv2.rectangle(img, (1000, 880), (1380, 980), 0, -1 if filled_block else 4)
        cv2.line(img, (1000, 930), (1380, 930), 0, 4)         # title block joined to it
    cv2.imwrite(str(tmp_path / 'plan.png'), img)
    (tmp_path / 'plan.yaml').write_text('image: plan.png\nresolution: 0.01\norigin: [0, 0, 0]\n')
    return build_prior(load_plan(tmp_path / 'plan.yaml'), PriorConfig(extraction='as_is'))


@pytest.mark.parametrize('filled_block', [False, True])
def test_a_sheet_frame_around_the_building_is_not_its_outline(tmp_path, filled_block) -> None:
    # Taken for the outline, the frame made the 2 m band between it and the building free
    # space; the band is outside the building (unknown), as it is on a sheet without a frame.
    # A title block (or dimension lines) joined to the frame and filled solid is no wall
    # thickness of the frame's.
    framed = _building_on_a_sheet(tmp_path, frame=True, filled_block=filled_block)
    bare = _building_on_a_sheet(tmp_path, frame=False)
    rows, cols = np.indices(framed.spec.shape)
    band = ((cols > 2) & (cols < 37)) | ((rows > 2) & (rows < 37))   # 0.15-1.85 m margin
    band &= ~framed.walls
    assert framed.unknown[band].mean() > 0.98
    rooms = (rows > 43) & (rows < 157) & (cols > 43) & (cols < 237) & ~framed.walls
    assert framed.unknown[rooms].mean() < 0.02
    off_frame = ~framed.walls          # the frame's own lines are drawing, kept as walls
    assert np.array_equal(framed.unknown[off_frame], bare.unknown[off_frame])


@pytest.mark.parametrize(('core', 'entrance'), [(0.05, True), (0.5, False)])
def test_an_outer_wall_around_a_free_standing_core_stays_the_outline(tmp_path, core: float,
                                                                     entrance: bool) -> None:
    # An open-plan floor: the outer wall is a rectangle holding a core it does not touch,
    # closed all round on an upper floor. It is as thick as the core's walls, so it is no
    # sheet frame, however much of the floor the core takes.
    prior = _building_on_a_sheet(tmp_path, frame=False, core=core, entrance=entrance)
    rows, cols = np.indices(prior.spec.shape)
    floor = (rows > 43) & (rows < 157) & (cols > 43) & (cols < 237) & ~prior.walls
    assert prior.unknown[floor].mean() < 0.02


def test_a_cell_wholly_under_wall_ink_is_a_wall_at_wall_fraction_1_for_any_ratio() -> None:
    # 0.013 m pixels in 0.05 m cells: every cell inside an all-ink drawing is covered exactly
    # once; the sums must not round it below 1
    m = np.ones((200, 300), bool)
    plan = _plan(m, res=0.013)
    spec = plan_grid_spec(plan, 0.05)
    walls = rasterise_mask(m, plan, spec, wall_fraction=1.0)
    inner = cell_fractions(m, plan, spec)[:-1, :-1]    # the last row / column stick out
    assert (inner > 1 - 1e-6).all() and walls[:-1, :-1].all()


def test_prior_cli_warns_when_no_wall_is_found_or_the_scale_is_no_buildings(tmp_path) -> None:
    plan_yaml = _write_plan(tmp_path)
    blank = np.full((150, 200), 255, np.uint8)
    cv2.putText(blank, 'A', (90, 80), cv2.FONT_HERSHEY_SIMPLEX, 0.5, 0, 1)   # a label only
    cv2.imwrite(str(tmp_path / 'blank.png'), blank)
    (tmp_path / 'blank.yaml').write_text('image: blank.png\nresolution: 0.05\n'
                                         'origin: [0, 0, 0]\n')
    r = _cli(str(tmp_path / 'blank.yaml'), '-o', str(tmp_path / 'b'))
    assert r.returncode == 0 and 'warning: no wall was found in the drawing' in r.stderr, \
        r.stderr
    r = _cli(str(plan_yaml), '-o', str(tmp_path / 'tiny'), '--plan-resolution', '0.0001')
    assert r.returncode == 0, r.stderr
    assert "the drawing spans 0.02 x 0.015 m at its resolution" in r.stderr
    assert "is the plan's resolution (--plan-resolution) (metres per pixel) right?" \
        in r.stderr
    r = _cli(str(plan_yaml), '-o', str(tmp_path / 'ok'))
    assert r.returncode == 0 and 'warning' not in r.stderr, r.stderr
