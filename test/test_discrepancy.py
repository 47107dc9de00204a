"""The discrepancy map: per-cell classes, region grouping, the CLI over a run directory."""
from __future__ import annotations

import json
import math

import numpy as np
import pytest

from prior_slam.core.discrepancy import (AGREES, GRID_VALUES, MISSING, NO_PRIOR, OBSTRUCTION,
                                         UNOBSERVED, DiscrepancyConfig, analyse, classify)
from prior_slam.core.grid import GridSpec, logit
from prior_slam.errors import ConfigError

HIT = float(logit(0.9))     # one reading of the accurate sensor model, occupied
FREE = float(logit(0.1))    # one reading, free
L_WALL = float(logit(0.8))  # thesis prior p_wall 0.2 (P(empty)) -> p_occ 0.8
L_SPACE = float(logit(0.1))  # p_space 0.9 -> p_occ 0.1


def _room(spec: GridSpec) -> np.ndarray:
    """Prior log-odds of a room: walls on the border rows / columns (2 cells thick), free
    inside."""
    l0 = np.full(spec.shape, L_SPACE)
    l0[:2, :] = l0[-2:, :] = l0[:, :2] = l0[:, -2:] = L_WALL
    return l0


def _observe(l0: np.ndarray, readings: dict[str, tuple[np.ndarray, int]]
             ) -> tuple[np.ndarray, np.ndarray]:
    """Posterior and counts: each named mask read ``n`` times free or hit."""
    post = l0.copy()
    counts = np.zeros(l0.shape, dtype=np.int32)
    for kind, (mask, n) in readings.items():
        post[mask] += n * (HIT if kind.startswith('hit') else FREE)
        counts[mask] += n
    return post, counts


def test_classify_gives_each_cell_class_on_a_hand_made_grid() -> None:
    l0 = np.array([[L_WALL, L_WALL, L_SPACE, L_SPACE, 0.0, L_WALL]])
    post = l0 + np.array([[3 * FREE, 3 * HIT, 3 * HIT, 3 * FREE, 3 * HIT, 0.0]])
    counts = np.array([[3, 3, 3, 3, 3, 0]])
    classes, evidence = classify(l0, post, counts)
    assert classes.tolist() == [[MISSING, AGREES, OBSTRUCTION, AGREES, NO_PRIOR, UNOBSERVED]]
    np.testing.assert_allclose(evidence, post - l0)


def test_classify_ignores_a_single_contradicting_reading() -> None:
    l0 = np.array([[L_WALL, L_SPACE]])
    post = l0 + np.array([[FREE, HIT]])
    # Seen often enough, but only one reading contradicts the plan (the rest agree with it).
    post_mixed = l0 + np.array([[FREE + 2 * HIT, HIT + 2 * FREE]])
    for counts, p in ((np.array([[1, 1]]), post), (np.array([[3, 3]]), post_mixed)):
        classes, _ = classify(l0, p, counts)
        assert (classes == AGREES).all() or (classes == UNOBSERVED).all()


def test_classify_needs_the_minimum_number_of_observations() -> None:
    l0 = np.array([[L_WALL]])
    post = l0 + 5 * FREE
    cfg = DiscrepancyConfig(min_observations=6)
    assert classify(l0, post, np.array([[5]]), cfg)[0][0, 0] == UNOBSERVED
    assert classify(l0, post, np.array([[6]]), cfg)[0][0, 0] == MISSING


def test_classify_thresholds_the_evidence_not_the_posterior() -> None:
    l0 = np.array([[L_WALL]])
    post = l0 + 2 * FREE  # posterior free after two readings: evidence 4.39
    counts = np.array([[3]])
    at_4 = DiscrepancyConfig(evidence_threshold=4.0)
    assert classify(l0, post, counts, at_4)[0][0, 0] == MISSING
    assert classify(l0, post, counts, DiscrepancyConfig(evidence_threshold=5.0))[0][0, 0] == AGREES


def test_analyse_finds_a_removed_wall_segment_as_one_missing_region() -> None:
    spec = GridSpec(0.05, 80, 60, origin_x=-1.0, origin_y=2.0)
    l0 = _room(spec)
    l0[28:31, 10:70] = L_WALL          # an interior wall, 3 cells thick
    removed = np.zeros(spec.shape, bool)
    removed[28:31, 30:50] = True        # a 1 m stretch of it is gone: seen free through
    surface = np.zeros(spec.shape, bool)
    surface[28, 10:30] = surface[28, 50:70] = True  # the rest is seen where it is drawn
    interior = np.zeros(spec.shape, bool)
    interior[2:-2, 2:-2] = True
    interior &= ~removed & ~surface & (l0 < 0)
    post, counts = _observe(l0, {'free_room': (interior, 4), 'free_gap': (removed, 4),
                                 'hit_wall': (surface, 4)})
    d = analyse(l0, post, counts, spec)
    assert [r.kind for r in d.regions] == ['missing']
    region = d.regions[0]
    # Cells within the tolerance (0.1 m) of the remaining wall's ends are not counted.
    assert 44 <= region.cells <= 60
    assert region.area == pytest.approx(region.cells * 0.05 ** 2)
    assert region.centroid[0] == pytest.approx(-1.0 + 40 * 0.05)
    assert region.centroid[1] == pytest.approx(2.0 + 29.5 * 0.05, abs=0.05)
    assert region.bbox == pytest.approx((0.6, 3.4, 1.4, 3.55))
    assert region.evidence == pytest.approx(-4 * FREE)
    assert region.observations == pytest.approx(4.0)
    assert 0.99 < region.confidence < 1.0
    assert (d.labels == 1).sum() == region.cells
    assert (d.classes[28:31, 33:47] == MISSING).all() and (d.labels[28:31, 33:47] == 1).all()
    assert not (d.labels[~removed]).any()


def test_analyse_finds_a_box_as_an_obstruction_region_and_reports_its_geometry() -> None:
    spec = GridSpec(0.05, 80, 60)
    l0 = _room(spec)
    box = np.zeros(spec.shape, bool)
    box[20:22, 30:40] = True           # the visible face of a box, 0.5 m wide
    box[20:28, 30:32] = True           # and its side
    free = (l0 < 0) & ~box
    post, counts = _observe(l0, {'free': (free, 3), 'hit_box': (box, 3)})
    d = analyse(l0, post, counts, spec)
    assert [r.kind for r in d.regions] == ['obstruction']
    r = d.regions[0]
    assert r.cells == int(box.sum())
    assert r.bbox == pytest.approx((1.5, 1.0, 2.0, 1.4))
    assert d.grid_values()[box].tolist() == [GRID_VALUES[OBSTRUCTION]] * int(box.sum())


def test_analyse_drops_regions_smaller_than_the_minimum_area() -> None:
    spec = GridSpec(0.05, 60, 60)
    l0 = _room(spec)
    speck = np.zeros(spec.shape, bool)
    speck[30:32, 30:32] = True         # 0.01 m^2 of clutter
    big = np.zeros(spec.shape, bool)
    big[10:14, 10:20] = True           # 0.1 m^2
    free = (l0 < 0) & ~speck & ~big
    post, counts = _observe(l0, {'free': (free, 3), 'hit_a': (speck, 3), 'hit_b': (big, 3)})
    d = analyse(l0, post, counts, spec, DiscrepancyConfig(min_region_area=0.02))
    assert len(d.regions) == 1 and d.regions[0].cells == 40
    assert (d.classes[speck] == AGREES).all()
    d_all = analyse(l0, post, counts, spec, DiscrepancyConfig(min_region_area=0.0))
    assert len(d_all.regions) == 2
    assert [r.id for r in d_all.regions] == [1, 2] and d_all.regions[0].cells == 40


def test_analyse_keeps_separate_changes_apart_and_merges_a_split_one() -> None:
    spec = GridSpec(0.05, 80, 40)
    l0 = _room(spec)
    a = np.zeros(spec.shape, bool)
    a[15:20, 10:20] = True
    a[15:20, 21:30] = True             # one change with a one-cell crack of noise
    b = np.zeros(spec.shape, bool)
    b[15:20, 50:60] = True             # another, 1 m away
    free = (l0 < 0) & ~a & ~b
    post, counts = _observe(l0, {'free': (free, 3), 'hit_a': (a, 3), 'hit_b': (b, 3)})
    d = analyse(l0, post, counts, spec, DiscrepancyConfig(merge_distance=0.1))
    assert sorted(r.cells for r in d.regions) == [50, 95]
    d_strict = analyse(l0, post, counts, spec, DiscrepancyConfig(merge_distance=0.0,
                                                                   min_region_area=0.0))
    assert len(d_strict.regions) == 3


def test_analyse_does_not_flag_a_wall_seen_one_cell_off_its_drawn_place() -> None:
    spec = GridSpec(0.05, 60, 60)
    l0 = np.full(spec.shape, L_SPACE)
    l0[30, 5:55] = L_WALL              # a drawn wall, one cell thick
    seen = np.zeros(spec.shape, bool)
    seen[31, 5:55] = True              # the real wall is one cell (5 cm) north of it
    free = np.zeros(spec.shape, bool)
    free[10:30, 5:55] = True
    free[30, 5:55] = True              # so the drawn cells are seen free
    post, counts = _observe(l0, {'free': (free, 4), 'hit': (seen, 4)})
    assert analyse(l0, post, counts, spec).regions == []
    # Without the tolerance both lines are changes.
    d = analyse(l0, post, counts, spec, DiscrepancyConfig(tolerance=0.0))
    assert sorted(r.kind for r in d.regions) == ['missing', 'obstruction']


def test_analyse_does_not_flag_a_wall_sliver_seen_free_along_an_unobserved_wall() -> None:
    """A wall face seen only along its length: the drawing's wall covers a sliver of the inner
    cells, beams run through them free, the wall cells behind are never observed."""
    spec = GridSpec(0.05, 60, 60)
    l0 = np.full(spec.shape, L_SPACE)
    l0[:, 0:3] = L_WALL                # a drawn outer wall, 3 cells thick
    free = np.zeros(spec.shape, bool)
    free[5:55, 2:40] = True            # the inner wall cells are seen free, the rest never
    post, counts = _observe(l0, {'free': (free, 5)})
    assert analyse(l0, post, counts, spec).regions == []
    d = analyse(l0, post, counts, spec, DiscrepancyConfig(tolerance=0.0))
    assert [r.kind for r in d.regions] == ['missing']


def _thick_wall(spec: GridSpec, top: int, thickness: int) -> np.ndarray:
    l0 = np.full(spec.shape, L_SPACE)
    l0[top:top + thickness, 5:55] = L_WALL
    return l0


@pytest.mark.parametrize('vertical', [False, True])
def test_analyse_does_not_flag_a_thick_wall_seen_at_its_far_face(vertical: bool) -> None:
    """A drawn wall four cells (0.2 m) thick, seen at its far face: the three near rows are
    crossed free, the wall stands 0.15 m behind the drawn face, beyond the tolerance of the
    first row but within the drawn wall: the same wall, not a change."""
    spec = GridSpec(0.05, 60, 60)
    l0 = _thick_wall(spec, 30, 4)
    free = np.zeros(spec.shape, bool)
    free[10:33, 5:55] = True
    hit = np.zeros(spec.shape, bool)
    hit[33, 5:55] = True
    if vertical:
        l0, free, hit = l0.T.copy(), free.T.copy(), hit.T.copy()
    post, counts = _observe(l0, {'free': (free, 4), 'hit': (hit, 4)})
    assert analyse(l0, post, counts, spec).regions == []
    d = analyse(l0, post, counts, spec, DiscrepancyConfig(tolerance=0.0))
    assert [r.kind for r in d.regions] == ['missing']


def test_analyse_finds_a_thick_wall_crossed_free_through_and_beyond() -> None:
    """The same thick wall removed: beams cross all its rows and the room behind, so it is
    missing; a wall standing farther than the tolerance behind its far face does not explain
    it either."""
    spec = GridSpec(0.05, 60, 60)
    l0 = _thick_wall(spec, 30, 4)
    free = np.zeros(spec.shape, bool)
    free[10:40, 5:55] = True
    hit = np.zeros(spec.shape, bool)
    hit[40, 5:55] = True               # 0.15 m behind the drawn far face
    post, counts = _observe(l0, {'free': (free, 4), 'hit': (hit, 4)})
    d = analyse(l0, post, counts, spec)
    assert 'missing' in [r.kind for r in d.regions]
    region = next(r for r in d.regions if r.kind == 'missing')
    assert region.bbox[1] == pytest.approx(30 * 0.05) and region.bbox[3] == pytest.approx(34 * 0.05)
    # Its rows beyond the tolerance of the far wall are judged missing across the whole length
    # but the ends, where the cross-section no longer lies on a straight wall.
    assert (d.classes[30:32, 10:50] == MISSING).all()


def test_analyse_does_not_judge_a_thick_wall_whose_band_beyond_was_not_observed() -> None:
    """Beams crossed the drawn wall but nothing behind its far face was observed: the wall may
    stand right there, so nothing is missing."""
    spec = GridSpec(0.05, 60, 60)
    l0 = _thick_wall(spec, 30, 4)
    free = np.zeros(spec.shape, bool)
    free[10:34, 5:55] = True
    post, counts = _observe(l0, {'free': (free, 4)})
    assert analyse(l0, post, counts, spec).regions == []


def test_analyse_of_an_exact_plan_seen_with_noise_has_no_region() -> None:
    rng = np.random.default_rng(7)
    spec = GridSpec(0.05, 100, 80)
    l0 = _room(spec)
    l0[40:42, 2:60] = L_WALL
    wall = l0 > 0
    counts = rng.integers(0, 8, spec.shape)
    # Each reading agrees with the plan with probability 0.85 (sensor and pose noise).
    agree = rng.binomial(counts, 0.85)
    n_hit = np.where(wall, agree, counts - agree)
    post = l0 + n_hit * HIT + (counts - n_hit) * FREE
    d = analyse(l0, post, counts, spec)
    assert d.regions == []


def test_analyse_raises_naming_the_mismatched_shapes() -> None:
    spec = GridSpec(0.05, 4, 3)
    with pytest.raises(ConfigError, match='shape'):
        analyse(np.zeros((3, 4)), np.zeros((3, 5)), np.zeros((3, 4)), spec)
    with pytest.raises(ConfigError, match='non-finite'):
        analyse(np.zeros((3, 4)), np.full((3, 4), np.nan), np.zeros((3, 4)), spec)


def test_discrepancy_config_raises_on_out_of_range_and_unknown_fields() -> None:
    with pytest.raises(ConfigError, match="'evidence_threshold'"):
        DiscrepancyConfig(evidence_threshold=-1.0)
    # The error says what is valid, not only that this is not.
    with pytest.raises(ConfigError,
                       match=r"'tolerance' out of range, got -1.0 \(valid: a number >= 0"):
        DiscrepancyConfig(tolerance=-1.0)
    with pytest.raises(ConfigError, match="'min_area'"):
        DiscrepancyConfig.from_mapping({'min_area': 1.0})
    cfg = DiscrepancyConfig.from_mapping({'min_observations': '4', 'tolerance': 0.2})
    assert cfg.min_observations == 4 and cfg.tolerance == 0.2


def test_discrepancy_to_dict_is_json_ready() -> None:
    spec = GridSpec(0.05, 40, 40)
    l0 = _room(spec)
    box = np.zeros(spec.shape, bool)
    box[15:20, 15:25] = True
    post, counts = _observe(l0, {'free': ((l0 < 0) & ~box, 3), 'hit': (box, 3)})
    doc = json.loads(json.dumps(analyse(l0, post, counts, spec).to_dict()))
    assert doc['cells']['obstruction'] == 50 and doc['cells']['obstruction_regions'] == 1
    assert doc['regions'][0]['kind'] == 'obstruction' and len(doc['regions'][0]['bbox']) == 4


def _run_dir(tmp_path):
    from prior_slam.io.mapio import save_map_state

    spec = GridSpec(0.05, 80, 60, origin_x=-1.0, origin_y=-1.0)
    l0 = _room(spec)
    l0[28:31, 10:70] = L_WALL
    gap = np.zeros(spec.shape, bool)
    gap[28:31, 30:50] = True
    box = np.zeros(spec.shape, bool)
    box[10:16, 50:60] = True
    free = (l0 < 0) & ~box
    post, counts = _observe(l0, {'free': (free | gap, 4), 'hit': (box, 4)})
    run = tmp_path / 'run'
    run.mkdir()
    save_map_state(run / 'map_state.npz', post, l0, counts, spec)
    return run


def test_discrepancy_cli_writes_the_picture_and_the_regions(tmp_path, capsys) -> None:
    import cv2

    from prior_slam.cli import main

    run = _run_dir(tmp_path)
    assert main(['discrepancy', str(run)]) == 0
    doc = json.loads((run / 'discrepancy.json').read_text())
    assert sorted(r['kind'] for r in doc['regions']) == ['missing', 'obstruction']
    assert doc['grid_values']['missing'] == 50 and doc['resolution'] == 0.05
    img = cv2.imread(str(run / 'discrepancy.png'))
    assert img is not None and img.shape[0] > 100
    # Both kinds' colours are in the picture.
    from prior_slam.core.discrepancy import KIND_COLOURS

    for rgb in KIND_COLOURS.values():
        bgr = np.array([round(255 * c) for c in rgb[::-1]])
        assert (np.abs(img.astype(int) - bgr).sum(axis=2) < 12).any()
    assert 'missing' in capsys.readouterr().out


def test_discrepancy_cli_refuses_to_overwrite_and_reports_a_missing_state(tmp_path,
                                                                          capsys) -> None:
    from prior_slam.cli import main

    run = _run_dir(tmp_path)
    (run / 'discrepancy.json').write_text('mine')
    assert main(['discrepancy', str(run)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and '--force' in err[0]
    assert (run / 'discrepancy.json').read_text() == 'mine'
    assert main(['discrepancy', str(run), '--force']) == 0
    assert main(['discrepancy', str(tmp_path)]) == 2
    assert 'map_state.npz' in capsys.readouterr().err
    # Known-pose mapping needs the drawing to compare with, and --prior needs a bag to map.
    assert main(['discrepancy', str(tmp_path / 'new'), '--known-poses', str(tmp_path)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and '--prior' in err[0]
    assert main(['discrepancy', str(run), '--prior', str(tmp_path / 'p.yaml'), '--force']) == 2
    assert '--known-poses' in capsys.readouterr().err


def test_discrepancy_finds_exactly_a_removed_wall_and_a_box_in_a_simulated_arena(tmp_path,
                                                                                 capsys) -> None:
    """The whole path at known poses: simulate a bag of the altered arena (Kinect depth, a
    few stop-and-read frames), make the prior of the unaltered plan, map the depth scans at
    /ground_truth onto it and analyse: exactly the two alterations come out, each as its kind."""
    from pathlib import Path

    from prior_slam.cli import main

    plan = Path(__file__).resolve().parents[1] / 'config' / 'plans' / 'arena.yaml'
    removed = (2.0, 1.9, 2.6, 2.1)     # part of the wall between rooms A and C
    box = (0.5, 0.9, 1.0, 1.3)         # a block in room A
    waypoints = tmp_path / 'waypoints.yaml'
    # Stand in room A and turn from the removed stretch towards the box.
    waypoints.write_text('[[1.6, 0.4, 1.05], [1.6, 0.4, 2.6]]\n')
    bag = tmp_path / 'arena_altered'
    alter = (f'remove_wall:{",".join(map(str, removed))};'
             f'add_box:{",".join(map(str, box))}')
    assert main(['simulate', str(plan), '-o', str(bag), '--waypoints', str(waypoints),
                 '--readings-per-pose', '3', '--alter', alter, '--quiet']) == 0
    prior = tmp_path / 'prior' / 'arena'
    assert main(['prior', str(plan), '-o', str(prior)]) == 0
    run = tmp_path / 'run'
    assert main(['discrepancy', str(run), '--known-poses', str(bag),
                 '--prior', f'{prior}.yaml']) == 0
    doc = json.loads((run / 'discrepancy.json').read_text())
    regions = doc['regions']
    assert sorted(r['kind'] for r in regions) == ['missing', 'obstruction'], regions

    def overlaps(bbox, rect, margin=0.1):
        return (bbox[0] <= rect[2] + margin and bbox[2] >= rect[0] - margin
                and bbox[1] <= rect[3] + margin and bbox[3] >= rect[1] - margin)

    by_kind = {r['kind']: r for r in regions}
    assert overlaps(by_kind['missing']['bbox'], removed)
    assert overlaps(by_kind['obstruction']['bbox'], box)
    assert not overlaps(by_kind['missing']['bbox'], box)
    assert (run / 'map_state.npz').is_file() and (run / 'discrepancy.png').is_file()
    # The map state is the user's now: a second run without --force refuses to replace it.
    assert main(['discrepancy', str(run), '--known-poses', str(bag),
                 '--prior', f'{prior}.yaml']) == 2
    assert '--force' in capsys.readouterr().err


def _band(spec: GridSpec, angle: float, lo: float, hi: float) -> np.ndarray:
    """Cells whose signed distance (cells) from a line through the grid's centre at ``angle``
    lies in [lo, hi)."""
    rows, cols = np.indices(spec.shape)
    d = (cols - spec.width / 2) * -np.sin(angle) + (rows - spec.height / 2) * np.cos(angle)
    return (d >= lo) & (d < hi)


@pytest.mark.parametrize('angle_deg', [30.0, 45.0, 120.0])
def test_analyse_judges_a_sloping_thick_wall_across_its_thickness(angle_deg: float) -> None:
    """Walls need not be axis-aligned: a 4-cell-thick wall at an angle, seen at its far face,
    is no change; crossed free through and beyond, it is missing."""
    spec = GridSpec(0.05, 80, 80)
    a = math.radians(angle_deg)
    l0 = np.full(spec.shape, L_SPACE)
    l0[_band(spec, a, 0.0, 4.0)] = L_WALL
    near_side = _band(spec, a, -20.0, 3.0)
    far_face = _band(spec, a, 3.0, 4.0)
    post, counts = _observe(l0, {'free': (near_side, 4), 'hit': (far_face, 4)})
    assert analyse(l0, post, counts, spec).regions == []
    through = _band(spec, a, -20.0, 20.0)
    post, counts = _observe(l0, {'free': (through, 4)})
    d = analyse(l0, post, counts, spec)
    assert [r.kind for r in d.regions] == ['missing']
    # All of the wall but its ends at the grid's edge, where the cross-section leaves the map.
    interior = _band(spec, a, 0.0, 4.0) & (np.hypot(*(np.indices(spec.shape) - 40.0)) < 30)
    assert (d.classes[interior] == MISSING).mean() > 0.9


def test_analyse_judges_thin_walls_beside_a_large_solid_block() -> None:
    """A drawing with a large solid block (a stairwell, a shaft) keeps judging its ordinary
    walls: a thin wall seen one cell off is no change, a removed stretch of it is missing."""
    spec = GridSpec(0.05, 100, 80)
    l0 = np.full(spec.shape, L_SPACE)
    l0[50:75, 60:95] = L_WALL          # a solid block 1.25 x 1.75 m
    l0[30:32, 5:55] = L_WALL           # a wall 2 cells thick
    free = np.zeros(spec.shape, bool)
    free[10:32, 5:55] = True
    hit = np.zeros(spec.shape, bool)
    hit[32, 5:55] = True               # seen one cell behind its drawn far face
    post, counts = _observe(l0, {'free': (free, 4), 'hit': (hit, 4)})
    assert analyse(l0, post, counts, spec).regions == []
    hit[32, 20:40] = False
    free[30:45, 20:40] = True          # a metre of it gone: seen through into the room behind
    post, counts = _observe(l0, {'free': (free, 4), 'hit': (hit, 4)})
    d = analyse(l0, post, counts, spec)
    assert [r.kind for r in d.regions] == ['missing']
    assert d.regions[0].centroid[0] == pytest.approx(1.5, abs=0.1)


def test_discrepancy_cli_reports_how_much_was_observed_and_warns_when_little(tmp_path,
                                                                           capsys) -> None:
    """Nothing seen is not the building matching: the observed share of the drawn building
    is printed and recorded, and a map that observed little of it is warned about."""
    from prior_slam.cli import main
    from prior_slam.io.mapio import load_map_state, save_map_state

    run = _run_dir(tmp_path)
    assert main(['discrepancy', str(run)]) == 0
    out = capsys.readouterr()
    doc = json.loads((run / 'discrepancy.json').read_text())
    assert doc['observed']['building'] > 0.8 and doc['warnings'] == []
    assert f'observed {doc["observed"]["building"]:.0%} of the drawn building' in out.out
    assert 'warning' not in out.err
    state = load_map_state(run / 'map_state.npz')
    blind = tmp_path / 'blind'
    blind.mkdir()
    save_map_state(blind / 'map_state.npz', state.l0, state.l0, np.zeros_like(state.counts),
                   state.spec)
    assert main(['discrepancy', str(blind)]) == 0
    out = capsys.readouterr()
    assert '0 missing and 0 obstruction regions; observed 0% of the drawn building' in out.out
    assert 'warning: only 0% of the building' in out.err
    doc = json.loads((blind / 'discrepancy.json').read_text())
    assert doc['observed'] == {'walls': 0.0, 'building': 0.0} and len(doc['warnings']) == 1


def test_discrepancy_cli_repeats_the_warnings_the_slam_run_recorded(tmp_path, capsys) -> None:
    from prior_slam.cli import main

    run = _run_dir(tmp_path)
    (run / 'metrics.json').write_text(json.dumps({'warnings': ['the drawing is far off']}))
    assert main(['discrepancy', str(run)]) == 0
    err = capsys.readouterr().err
    assert 'warning: the drawing is far off (recorded by the run in' in err
    doc = json.loads((run / 'discrepancy.json').read_text())
    assert doc['warnings'][0].startswith('the drawing is far off')


@pytest.fixture(scope='module')
def arena_bag(tmp_path_factory):
    """A simulated bag of the unaltered arena (Kinect depth, stop-and-read frames) and the
    arena's prior."""
    from pathlib import Path

    from prior_slam.cli import main

    tmp = tmp_path_factory.mktemp('arena')
    plan = Path(__file__).resolve().parents[1] / 'config' / 'plans' / 'arena.yaml'
    waypoints = tmp / 'waypoints.yaml'
    # In room A, facing the east wall, then the south wall near its east end.
    waypoints.write_text('[[2.0, 1.0, 0.0], [2.0, 1.0, -1.57]]\n')
    bag = tmp / 'arena'
    assert main(['simulate', str(plan), '-o', str(bag), '--waypoints', str(waypoints),
                 '--readings-per-pose', '3', '--quiet']) == 0
    assert main(['prior', str(plan), '-o', str(tmp / 'prior' / 'arena')]) == 0
    return bag, tmp / 'prior' / 'arena.yaml', plan


@pytest.mark.parametrize('origin', ['[0.0, -0.2, 0.0]', '[-0.2, -0.2, 0.0524]'])
def test_discrepancy_at_known_poses_warns_of_a_misplaced_drawing(tmp_path, capsys, arena_bag,
                                                                 origin: str) -> None:
    """A drawing placed 0.2 m or 3 deg off makes false regions at known poses: the analysis
    says the drawing does not fit the scans and points at `prior-slam register`; the drawing
    placed right gets no such warning."""
    from prior_slam.cli import main

    bag, prior, plan = arena_bag
    assert main(['discrepancy', str(tmp_path / 'right'), '--known-poses', str(bag),
                 '--prior', str(prior)]) == 0
    assert 'register' not in capsys.readouterr().err
    off = tmp_path / 'off.yaml'
    off.write_text(f'image: {plan.parent / "arena.png"}\nresolution: 0.01\norigin: {origin}\n')
    assert main(['prior', str(off), '-o', str(tmp_path / 'prior_off')]) == 0
    capsys.readouterr()
    run = tmp_path / 'off'
    assert main(['discrepancy', str(run), '--known-poses', str(bag),
                 '--prior', str(tmp_path / 'prior_off.yaml')]) == 0
    err = capsys.readouterr().err
    assert 'warning: only ' in err and '`prior-slam register PRIOR BAG`' in err
    assert 'misplaced, not where the building changed' in err
    doc = json.loads((run / 'discrepancy.json').read_text())
    assert any('prior-slam register' in w for w in doc['warnings'])


def test_region_ids_stay_with_their_place_over_updates() -> None:
    """analyse numbers regions largest first, so a new larger change renumbers the others;
    RegionIds keeps each place's id over a run, gives new places new ids and never gives an
    id to another place."""
    from prior_slam.core.discrepancy import RegionIds

    spec = GridSpec(0.05, 80, 60, origin_x=-1.0, origin_y=-1.0)
    l0 = _room(spec)
    free = l0 < 0
    small, large, other = (np.zeros(spec.shape, bool) for _ in range(3))
    small[10:14, 10:15] = True
    large[30:40, 40:55] = True
    other[45:50, 15:20] = True

    def update(*boxes):
        hit = np.zeros(spec.shape, bool)
        for b in boxes:
            hit |= b
        post, counts = _observe(l0, {'free': (free & ~hit, 4), 'hit': (hit, 4)})
        return ids.assign(analyse(l0, post, counts, spec))

    def id_at(disc, box):
        found = {int(v) for v in np.unique(disc.labels[box]) if v}
        assert len(found) == 1, found
        return found.pop()

    ids = RegionIds()
    d1 = update(small)
    assert [r.id for r in d1.regions] == [1] and id_at(d1, small) == 1
    d2 = update(small, large)
    assert analyse(l0, *_observe(l0, {'free': (free & ~(small | large), 4),
                                       'hit': (small | large, 4)}), spec).regions[0].cells \
        == int(large.sum())                    # analyse alone would number the new one 1
    assert id_at(d2, small) == 1 and id_at(d2, large) == 2
    assert [r.id for r in d2.regions] == [2, 1]         # still largest first
    d3 = update(large)                                   # the small one is not seen now
    assert [r.id for r in d3.regions] == [2]
    d4 = update(small, large, other)
    assert id_at(d4, small) == 1 and id_at(d4, large) == 2 and id_at(d4, other) == 3
    assert {r.id: r.centroid for r in d4.regions}[1] == d1.regions[0].centroid
