"""Wall extraction: a synthetic drawing with annotation, real plans with metric ground truth."""
from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest

from prior_slam.core.walls import WallConfig, binarise, extract_walls, wall_layers
from prior_slam.errors import ConfigError, PlanError
from prior_slam.io.plan import FloorPlan, image_to_ink, load_plan

RES = 0.01  # metres per pixel of the synthetic drawing


def _plan_from_bgr(bgr: np.ndarray, res: float = RES) -> FloorPlan:
    rgb, ink = image_to_ink(bgr)
    return FloorPlan(path=Path('synthetic.yaml'), image_path=Path('synthetic.png'), rgb=rgb,
                     ink=ink, resolution=res)


def synthetic_drawing(colour: tuple[int, int, int] = (0, 0, 0)
                      ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A 6 m x 4 m room at 1 cm/px: (BGR drawing, true wall mask, annotation mask).

    Walls: a filled 15 cm outer wall with a 90 cm doorway, an inner wall drawn as two outline
    strokes 12 cm apart (CAD style) and a hatched pillar wall. Annotation: room text, a door
    leaf with its swing arc, a dimension line with ticks and a table outline.
    """
    h, w = 400, 600
    img = np.full((h, w, 3), 255, np.uint8)
    walls = np.zeros((h, w), np.uint8)
    # Outer wall, filled, 15 cm, with a doorway in the bottom wall (x 100..190).
    for m in (img, walls):
        val = colour if m is img else 1
        cv2.rectangle(m, (20, 20), (579, 34), val, -1)
        cv2.rectangle(m, (20, 365), (99, 379), val, -1)
        cv2.rectangle(m, (190, 365), (579, 379), val, -1)
        cv2.rectangle(m, (20, 20), (34, 379), val, -1)
        cv2.rectangle(m, (565, 20), (579, 379), val, -1)
    # Inner wall as a double outline (two strokes 12 cm apart, closed at both ends).
    cv2.rectangle(img, (350, 35), (362, 280), colour, 2)
    walls[35:281, 350:363] = 1
    # A hatched wall piece (outline + diagonal hatching), 20 cm thick.
    cv2.rectangle(img, (400, 200), (564, 220), colour, 2)
    for x in range(400, 565, 8):
        cv2.line(img, (x, 220), (x + 20, 200), colour, 1)
    walls[200:221, 400:565] = 1
    annot = np.zeros((h, w), np.uint8)
    layer = np.full((h, w, 3), 255, np.uint8)
    # Door leaf and swing arc at the doorway.
    cv2.line(layer, (100, 364), (100, 274), colour, 2)
    cv2.ellipse(layer, (100, 364), (90, 90), 0, 270, 360, colour, 1)
    # Text, a dimension line with ticks and numbers, a table.
    cv2.putText(layer, 'LIVING 24 m2', (80, 150), cv2.FONT_HERSHEY_SIMPLEX, 0.7, colour, 2)
    cv2.line(layer, (35, 330), (349, 330), colour, 1)
    for x in (35, 349):
        cv2.line(layer, (x - 6, 336), (x + 6, 324), colour, 1)
    cv2.putText(layer, '3.15', (170, 322), cv2.FONT_HERSHEY_PLAIN, 1.0, colour, 1)
    cv2.rectangle(layer, (420, 80), (520, 150), colour, 1)
    annot_mask = (layer < 128).any(axis=2) & ~walls.astype(bool)
    img[annot_mask] = layer[annot_mask]
    annot[annot_mask] = 1
    return img, walls.astype(bool), annot.astype(bool)


def _overlap(pred: np.ndarray, truth: np.ndarray) -> tuple[float, float]:
    """(IoU, fraction of truth found)."""
    inter = np.count_nonzero(pred & truth)
    return inter / max(1, np.count_nonzero(pred | truth)), inter / max(1, truth.sum())


@pytest.mark.parametrize('colour', [(0, 0, 0), (40, 200, 40), (200, 200, 0)])
def test_extracted_keeps_walls_and_drops_text_arcs_and_dimensions(colour) -> None:
    img, walls, annot = synthetic_drawing(colour)
    pred = extract_walls(_plan_from_bgr(img), 'extracted')
    iou, found = _overlap(pred, walls)
    assert iou >= 0.85 and found >= 0.9
    # Almost none of the annotation survives.
    assert np.count_nonzero(pred & annot) <= 0.05 * annot.sum()
    # The doorway stays open: no wall pixel between the door jambs.
    assert not pred[365:380, 110:180].any()


def test_as_is_keeps_every_dark_pixel_including_annotation() -> None:
    img, walls, annot = synthetic_drawing()
    pred = extract_walls(_plan_from_bgr(img), 'as_is')
    assert pred[(img < 128).any(axis=2)].all() and not pred[(img == 255).all(axis=2)].any()
    assert np.count_nonzero(pred & annot) >= 0.9 * annot.sum()
    # The double outline is not filled as-is, so its interior is missing.
    assert not pred[100:200, 354:359].any()
    assert _overlap(pred, walls)[0] < _overlap(extract_walls(_plan_from_bgr(img)), walls)[0]


def test_pale_drawing_on_transparent_paper_extracts_like_a_black_one() -> None:
    img, walls, _ = synthetic_drawing()
    pale = np.full((*img.shape[:2], 4), 0, np.uint8)          # transparent paper
    ink = (img < 128).any(axis=2)
    pale[ink] = (255, 230, 200, 255)                          # pale blue strokes, opaque
    pred = extract_walls(_plan_from_bgr(pale), 'extracted')
    assert _overlap(pred, walls)[0] >= 0.85


def test_thickness_bounds_are_metres_so_scale_changes_nothing() -> None:
    img, walls, _ = synthetic_drawing()
    coarse = cv2.resize(img, (300, 200), interpolation=cv2.INTER_AREA)
    truth = cv2.resize(walls.astype(np.uint8), (300, 200), interpolation=cv2.INTER_NEAREST)
    pred = extract_walls(_plan_from_bgr(coarse, res=2 * RES), 'extracted')
    assert _overlap(pred, truth.astype(bool))[0] >= 0.75


def test_a_drawing_without_line_work_is_refused_saying_why() -> None:
    for mode in ('extracted', 'as_is'):
        with pytest.raises(PlanError, match='blank'):
            extract_walls(_plan_from_bgr(np.full((50, 80, 3), 255, np.uint8)), mode)
    dark = np.full((50, 80, 3), 30, np.uint8)
    cv2.line(dark, (5, 25), (75, 25), (255, 255, 255), 3)      # white lines on a dark page
    with pytest.raises(PlanError, match='invert'):
        extract_walls(_plan_from_bgr(dark), 'as_is')


@pytest.mark.parametrize('sheet', [240, 225, 205])
def test_a_tinted_sheet_with_little_ink_is_paper(sheet: int) -> None:
    # Tinted paper, or the grey "unknown" of a robot-made map, with under 1 % of dark ink:
    # the sheet is not line work, however little ink there is.
    img = np.full((400, 400, 3), sheet, np.uint8)
    img[:40, :40] = 254                                      # a little white, as free space
    cv2.rectangle(img, (100, 100), (300, 300), (0, 0, 0), 1)
    ink = binarise(img, WallConfig())
    line = np.zeros(ink.shape, np.uint8)
    cv2.rectangle(line, (100, 100), (300, 300), 1, 1)
    assert line.sum() < 0.01 * img.shape[0] * img.shape[1]
    assert np.array_equal(ink, line.astype(bool))


def test_pale_lines_binarise_by_the_drawings_own_ink() -> None:
    rgb = np.full((20, 20, 3), 255, np.uint8)
    rgb[5, :] = 200                                     # the only line work: pale grey
    assert binarise(rgb, WallConfig())[5].all()
    assert not binarise(rgb, WallConfig())[10].any()


@pytest.mark.parametrize('field,value', [('min_wall_thickness', 0.0),
                                         ('max_wall_thickness', -1.0),
                                         ('binarisation', 'magic')])
def test_wall_config_raises_naming_the_field(field: str, value: object) -> None:
    with pytest.raises(ConfigError, match=field):
        WallConfig(**{field: value}).validate()


def test_max_thickness_below_min_raises() -> None:
    with pytest.raises(ConfigError, match='max_wall_thickness'):
        WallConfig(min_wall_thickness=0.3, max_wall_thickness=0.1).validate()


def test_unknown_mode_raises_naming_it() -> None:
    plan = _plan_from_bgr(np.full((10, 10, 3), 255, np.uint8))
    with pytest.raises(ConfigError, match="'outlined'"):
        extract_walls(plan, 'outlined')


def _write_plan(tmp_path: Path, img: np.ndarray) -> Path:
    cv2.imwrite(str(tmp_path / 'plan.png'), img)
    (tmp_path / 'plan.yaml').write_text(f'image: plan.png\nresolution: {RES}\n'
                                        'origin: [0, 0, 0]\n')
    return tmp_path / 'plan.yaml'


def _cli(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, '-m', 'prior_slam', *args], capture_output=True,
                          text=True, timeout=120)


def test_walls_cli_writes_mask_and_preview_and_refuses_to_overwrite(tmp_path) -> None:
    img, walls, _ = synthetic_drawing()
    plan_yaml = _write_plan(tmp_path, img)
    out = tmp_path / 'out'
    assert _cli('walls', str(plan_yaml), '-o', str(out)).returncode == 0
    mask = cv2.imread(str(out / 'walls.png'), cv2.IMREAD_UNCHANGED)
    assert mask.dtype == np.uint8 and mask.shape == img.shape[:2]
    assert set(np.unique(mask).tolist()) == {0, 255}
    np.testing.assert_array_equal(mask == 255, extract_walls(load_plan(plan_yaml)))
    preview = cv2.imread(str(out / 'walls_preview.png'))
    assert preview.shape == img.shape
    before = (out / 'walls.png').read_bytes()
    again = _cli('walls', str(plan_yaml), '-o', str(out), '--mode', 'as_is')
    assert again.returncode == 2 and 'exists' in again.stderr
    assert (out / 'walls.png').read_bytes() == before
    assert _cli('walls', str(plan_yaml), '-o', str(out), '--mode', 'as_is',
                '--force').returncode == 0
    assert (out / 'walls.png').read_bytes() != before


def test_walls_cli_exits_2_naming_an_unreadable_plan(tmp_path) -> None:
    (tmp_path / 'p.yaml').write_text('image: missing.png\nresolution: 0.01\n')
    r = _cli('walls', str(tmp_path / 'p.yaml'), '-o', str(tmp_path / 'o'))
    assert r.returncode == 2
    assert len(r.stderr.strip().splitlines()) == 1 and 'missing.png' in r.stderr
    assert not (tmp_path / 'o').exists()


# --- colour layers ------------------------------------------------------------------------

def colour_layer_drawing() -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A 6 m x 4 m flat at 1 cm/px drawn in CAD layers: (BGR, true walls, furniture).

    Walls are green double lines 15 cm apart (outline and a T-shaped partition); furniture,
    drawn darker than the walls (black), is a 2 m kitchen counter and a 1.8 m bath, each a
    narrow double outline, plus black text.
    """
    h, w = 400, 600
    img = np.full((h, w, 3), 255, np.uint8)
    walls = np.zeros((h, w), np.uint8)
    green = (60, 190, 60)
    for x0, y0, x1, y1 in ((20, 20, 579, 35), (20, 364, 579, 379), (20, 20, 35, 379),
                           (564, 20, 579, 379), (300, 35, 315, 364), (315, 200, 564, 215)):
        cv2.rectangle(walls, (x0, y0), (x1, y1), 1, -1)
    # Outlines of the wall network: the boundary of the union, as a CAD export draws it.
    contours, _ = cv2.findContours(walls, cv2.RETR_CCOMP, cv2.CHAIN_APPROX_NONE)
    cv2.drawContours(img, contours, -1, green, 2)
    furniture = np.zeros((h, w), np.uint8)
    layer = np.full((h, w, 3), 255, np.uint8)
    cv2.rectangle(layer, (60, 60), (260, 70), (0, 0, 0), 2)         # counter, 2 m x 10 cm
    cv2.rectangle(layer, (60, 66), (260, 95), (0, 0, 0), 1)         # its worktop edge
    cv2.rectangle(layer, (360, 260), (540, 330), (0, 0, 0), 2)      # bath 1.8 m x 0.7 m
    cv2.rectangle(layer, (368, 268), (532, 322), (0, 0, 0), 2)      # its rim
    cv2.putText(layer, 'KITCHEN', (80, 160), cv2.FONT_HERSHEY_SIMPLEX, 0.8, (0, 0, 0), 2)
    ink = (layer < 128).any(axis=2) & ~walls.astype(bool)
    img[ink] = layer[ink]
    furniture[ink] = 1
    return img, walls.astype(bool), furniture.astype(bool)


def test_colour_layers_keep_the_wall_colour_even_when_it_is_not_the_darkest() -> None:
    img, walls, furniture = colour_layer_drawing()
    plan = _plan_from_bgr(img)
    pred = extract_walls(plan)
    iou, found = _overlap(pred, walls)
    assert iou >= 0.85 and found >= 0.9
    assert np.count_nonzero(pred & furniture) <= 0.05 * furniture.sum()
    # Without colour layers the counter's and bath's double outlines pass for walls.
    mixed = extract_walls(plan, config=WallConfig(colour_layers=False))
    assert np.count_nonzero(mixed & furniture) > 5 * max(1, np.count_nonzero(pred & furniture))


def test_colour_layers_score_only_the_layer_of_joined_double_lines() -> None:
    img, _, _ = colour_layer_drawing()
    plan = _plan_from_bgr(img)
    cfg = WallConfig()
    ink = binarise(plan.rgb, cfg)
    kept, scores = wall_layers(plan.rgb, ink, plan.resolution, cfg)
    assert len(scores) == 2 and sorted(scores.values())[0] == 0.0 < max(scores.values())
    greenish = (plan.rgb[:, :, 1].astype(int) - plan.rgb[:, :, 0] > 60) & ink
    assert kept[greenish].all() and not kept[ink & ~greenish].any()


def test_colour_layer_running_one_way_only_is_not_taken_for_walls() -> None:
    img, walls, _ = colour_layer_drawing()
    # A balcony railing in blue: double lines 10 cm apart along the building, 5 m long, in a
    # margin added above the drawing.
    img = np.vstack([np.full((60, img.shape[1], 3), 255, np.uint8), img])
    walls = np.vstack([np.zeros((60, walls.shape[1]), bool), walls])
    railing = np.zeros(walls.shape, np.uint8)
    for y in (20, 30):
        cv2.line(img, (40, y), (540, y), (200, 60, 0), 2)
        cv2.line(railing, (40, y), (540, y), 1, 2)
    cv2.line(img, (40, 20), (40, 30), (200, 60, 0), 2)
    cv2.line(img, (540, 20), (540, 30), (200, 60, 0), 2)
    plan = _plan_from_bgr(img)
    pred = extract_walls(plan)
    assert _overlap(pred, walls)[0] >= 0.85
    assert not pred[10:40].any()
    # The same railing in the wall colour passes for a wall.
    img[railing.astype(bool)] = (60, 190, 60)
    img[20:31, 40:42] = (60, 190, 60)
    assert extract_walls(_plan_from_bgr(img))[10:40].any()


def test_monochrome_drawing_keeps_all_its_ink_for_extraction() -> None:
    img, _, _ = synthetic_drawing()
    plan = _plan_from_bgr(img)
    ink = binarise(plan.rgb, WallConfig())
    kept, scores = wall_layers(plan.rgb, ink, plan.resolution, WallConfig())
    assert scores == {} and np.array_equal(kept, ink)


@pytest.mark.parametrize('frame_px', [2, 3, 5])
def test_a_thin_sheet_frame_round_solid_walls_does_not_turn_them_into_single_lines(
        frame_px: int) -> None:
    # A 10 m x 8 m building of 15 cm solid walls, 2 m inside a 2-5 cm sheet frame: the frame
    # is long loose line work, and the single-stroke reading used to win the choice and keep
    # the frame alone (building-wall recall 0). (A 5 cm frame line is as thick as a thin wall
    # and may stay; the prior does not take it for the outline.)
    img = np.full((1200, 1400, 3), 255, np.uint8)
    walls = np.zeros(img.shape[:2], np.uint8)
    for m in (img, walls):
        val = (0, 0, 0) if m is img else 1
        cv2.rectangle(m, (200, 200), (1200, 1000), val, 15)
        cv2.line(m, (700, 200), (700, 1000), val, 15)
        cv2.line(m, (200, 600), (650, 600), val, 15)
    img[993:1008, 400:500] = 255                                    # the entrance
    walls[993:1008, 400:500] = 0
    cv2.rectangle(img, (20, 20), (1380, 1180), (0, 0, 0), frame_px)
    cv2.rectangle(img, (1000, 1080), (1380, 1180), (0, 0, 0), frame_px)   # title block
    pred = extract_walls(_plan_from_bgr(img))
    _, found = _overlap(pred, walls.astype(bool))
    assert found > 0.95


def test_black_line_work_on_yellowed_paper_through_jpeg_stays_one_layer() -> None:
    # A scan of an old print: cream paper, JPEG. Dark pixels a few levels off grey have a
    # high HSV saturation; read as colour they split the black line work into false layers,
    # and the walls of all but one were thrown away.
    img, walls, _ = synthetic_drawing()
    cream = np.array([221, 232, 236], np.float64)                  # BGR of yellowed paper
    tinted = (img.astype(np.float64) / 255.0 * cream).astype(np.uint8)
    ok, buf = cv2.imencode('.jpg', tinted, [cv2.IMWRITE_JPEG_QUALITY, 90])
    assert ok
    plan = _plan_from_bgr(cv2.imdecode(buf, cv2.IMREAD_COLOR))
    ink = binarise(plan.rgb, WallConfig())
    kept, scores = wall_layers(plan.rgb, ink, plan.resolution, WallConfig())
    assert scores == {} and np.array_equal(kept, ink)
    clean = extract_walls(_plan_from_bgr(img))
    iou, _ = _overlap(extract_walls(plan), clean)
    assert iou >= 0.9


# --- single-line drawings -------------------------------------------------------------------

def single_line_drawing() -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A 6 m x 4 m room at 1 cm/px with walls drawn as single 2 px strokes.

    (BGR, true wall lines, annotation): an outline with a 90 cm doorway and a partition meeting
    it in a T; a dimension line with arrowheads above the room and one with ticks inside; a
    filled furniture box against the outline and a thin-outlined 1.5 m bed inside a room.
    """
    h, w = 460, 640
    img = np.full((h, w, 3), 255, np.uint8)
    lines = np.zeros((h, w), np.uint8)
    for m, val in ((img, (90, 60, 40)), (lines, 1)):
        cv2.line(m, (20, 60), (620, 60), val, 2)
        cv2.line(m, (20, 60), (20, 440), val, 2)
        cv2.line(m, (620, 60), (620, 440), val, 2)
        cv2.line(m, (20, 440), (250, 440), val, 2)            # doorway 250..340
        cv2.line(m, (340, 440), (620, 440), val, 2)
        cv2.line(m, (400, 60), (400, 330), val, 2)            # partition, T on the top wall
    annot = np.full((h, w, 3), 255, np.uint8)
    black = (0, 0, 0)
    cv2.arrowedLine(annot, (320, 25), (22, 25), black, 1, tipLength=0.04)
    cv2.arrowedLine(annot, (320, 25), (618, 25), black, 1, tipLength=0.04)
    cv2.putText(annot, '6.00', (300, 18), cv2.FONT_HERSHEY_PLAIN, 1.0, black, 1)
    cv2.line(annot, (40, 250), (380, 250), black, 1)          # inside, architectural ticks
    for x in (40, 380):
        cv2.line(annot, (x - 6, 256), (x + 6, 244), black, 1)
    cv2.putText(annot, '3.40', (190, 244), cv2.FONT_HERSHEY_PLAIN, 1.0, black, 1)
    cv2.rectangle(annot, (22, 120), (80, 200), (200, 120, 40), -1)   # filled box at the wall
    cv2.rectangle(annot, (440, 150), (590, 240), black, 1)           # bed outline, 1.5 m
    ink = (annot < 128).any(axis=2)
    ink |= (annot[:, :, 0] == 200)
    img[ink & ~lines.astype(bool)] = annot[ink & ~lines.astype(bool)]
    annotation = ink & ~cv2.dilate(lines, np.ones((15, 15), np.uint8)).astype(bool)
    return img, lines.astype(bool), annotation


def test_single_line_walls_are_kept_and_dimensions_and_furniture_dropped() -> None:
    img, lines, annotation = single_line_drawing()
    pred = extract_walls(_plan_from_bgr(img))
    # Every wall line is covered by the walls drawn (single_line_thickness thick).
    assert np.count_nonzero(pred & lines) >= 0.95 * lines.sum()
    assert np.count_nonzero(pred & annotation) <= 0.03 * annotation.sum()
    assert not pred[:40].any()                                    # the dimension line above
    assert not pred[250, 100:360].any()                           # the dimension line inside
    assert not pred[195:200, 460:570].any()                       # the bed's far edge
    assert not pred[400:460, 262:328].any()                       # the doorway stays open
    # Walls come out at the thickness asked for, in metres.
    col = pred[300, 380:420]
    assert 8 <= int(col.sum()) <= 13


def test_single_line_off_misses_thin_walls_and_on_gives_what_auto_chose() -> None:
    img, lines, _ = single_line_drawing()
    plan = _plan_from_bgr(img)
    off = extract_walls(plan, config=WallConfig(single_line='off'))
    assert np.count_nonzero(off & lines) <= 0.5 * lines.sum()
    on = extract_walls(plan, config=WallConfig(single_line='on'))
    np.testing.assert_array_equal(on, extract_walls(plan))


def test_double_line_drawing_is_not_taken_for_a_single_line_one() -> None:
    img, walls, _ = synthetic_drawing()
    plan = _plan_from_bgr(img)
    auto = extract_walls(plan)
    np.testing.assert_array_equal(auto, extract_walls(plan, config=WallConfig(single_line='off')))


@pytest.mark.parametrize('field,value', [('single_line', 'sometimes'),
                                         ('layer_keep_fraction', 0.0),
                                         ('min_pair_length', -1.0),
                                         ('single_line_thickness', float('nan'))])
def test_new_wall_config_fields_raise_naming_the_field(field: str, value: object) -> None:
    with pytest.raises(ConfigError, match=field):
        WallConfig(**{field: value}).validate()


# --- real plans ---------------------------------------------------------------------------

def _accuracy_module():
    bench = Path(__file__).resolve().parents[1] / 'benchmarks'
    sys.path.insert(0, str(bench))
    try:
        import walls_accuracy
    finally:
        sys.path.remove(str(bench))
    return walls_accuracy


SHRINK = 2  # the real plans are tested on half-size copies (~1 cm/px, the working resolution)


@pytest.fixture(scope='module')
def full_drawing(datasets) -> tuple[FloorPlan, np.ndarray]:
    """MLSTRUCT-FP floor 302 (a full apartment drawing) at half size, with its wall truth."""
    acc = _accuracy_module()
    floors, rects = acc.load_floors(datasets)
    plan = acc.floor_plan(datasets, floors['302'], shrink=SHRINK)
    truth = acc.truth_mask(plan.shape, rects, '302', float(floors['302']['scale']) / SHRINK)
    return plan, truth


@pytest.mark.slow
def test_real_full_drawing_reaches_the_iou_target_and_beats_as_is_clearly(full_drawing) -> None:
    acc = _accuracy_module()
    plan, truth = full_drawing
    iou, precision, recall = acc.scores(extract_walls(plan), truth)
    assert iou >= 0.5, (iou, precision, recall)
    as_is = acc.scores(extract_walls(plan, 'as_is'), truth)
    assert iou >= 4.0 * as_is[0] and precision >= 4.0 * as_is[1]


@pytest.mark.parametrize('shape,dtype', [((700, 33), np.uint8), ((600, 40), np.uint16),
                                         ((513, 21, 3), np.uint8), ((800, 17, 4), np.uint8),
                                         ((300, 9, 4), np.uint16), ((257, 5, 2), np.uint8),
                                         ((1, 5, 3), np.uint8)])
def test_image_to_ink_by_blocks_equals_the_whole_image_at_once(shape, dtype) -> None:
    """The drawing is converted a block of rows at a time (a large scan would need gigabytes at
    once): grey, 16-bit, colour, alpha and grey+alpha images give the same arrays."""
    from prior_slam.io.plan import INK_BLOCK_ROWS, _block_to_ink

    assert shape[0] == 1 or shape[0] > INK_BLOCK_ROWS     # several blocks, and a ragged last one
    img = np.random.default_rng(0).integers(0, np.iinfo(dtype).max + 1, shape, dtype=dtype)
    whole_rgb, whole_ink = _block_to_ink(img)
    rgb, ink = image_to_ink(img)
    assert rgb.dtype == np.uint8 and ink.dtype == np.float32
    assert np.array_equal(rgb, whole_rgb) and np.array_equal(ink, whole_ink)
    if len(shape) == 3 and shape[2] == 4 and dtype == np.uint8:
        clear = img[:, :, 3] == 0                                 # transparent is paper
        assert (rgb[clear] == 255).all() and (ink[clear] == 0).all()


def _room(h: int = 120, w: int = 200) -> np.ndarray:
    img = np.full((h, w), 255, np.uint8)
    cv2.rectangle(img, (10, 10), (w - 11, h - 11), 0, 8)
    return img


def test_a_plan_yaml_with_negate_reads_the_drawing_as_its_negative(tmp_path: Path) -> None:
    # nav2's negate: 1 (white is occupied): the negative of a drawing is the same plan
    cv2.imwrite(str(tmp_path / 'pos.png'), _room())
    cv2.imwrite(str(tmp_path / 'neg.png'), 255 - _room())
    for name, extra in (('pos', ''), ('neg', 'negate: 1\n')):
        (tmp_path / f'{name}.yaml').write_text(f'image: {name}.png\nresolution: 0.01\n{extra}')
    pos, neg = load_plan(tmp_path / 'pos.yaml'), load_plan(tmp_path / 'neg.yaml')
    assert np.array_equal(extract_walls(pos, 'as_is'), extract_walls(neg, 'as_is'))
    assert 'negate' not in neg.extra
    (tmp_path / 'bad.yaml').write_text('image: neg.png\nresolution: 0.01\nnegate: 2\n')
    with pytest.raises(PlanError, match="'negate'.*2"):
        load_plan(tmp_path / 'bad.yaml')


def test_a_jpeg_is_read_the_way_its_exif_orientation_shows_it(tmp_path: Path) -> None:
    pil = pytest.importorskip('PIL.Image', reason='Pillow writes the EXIF orientation tag')
    stored = np.ascontiguousarray(np.rot90(_room(), 1))      # the camera's pixel order
    im = pil.fromarray(stored)
    exif = im.getexif()
    exif[0x0112] = 6                                          # shown rotated 90 deg clockwise
    im.save(tmp_path / 'scan.jpg', exif=exif, quality=95)
    (tmp_path / 'scan.yaml').write_text('image: scan.jpg\nresolution: 0.01\n')
    plan = load_plan(tmp_path / 'scan.yaml')
    assert plan.shape == _room().shape                        # as a viewer shows it


@pytest.mark.parametrize('text,field', [('resolution: true', 'resolution'),
                                        ('resolution: 0.01\nwalls: [1, 2]', 'walls'),
                                        ('resolution: 0.01\nwalls: {colour_layers: "no"}',
                                         'colour_layers'),
                                        ('resolution: 0.01\nwalls: {min_wall_thickness: true}',
                                         'min_wall_thickness')])
def test_walls_cli_refuses_a_plan_field_of_the_wrong_type_naming_it(tmp_path: Path, text: str,
                                                                    field: str) -> None:
    cv2.imwrite(str(tmp_path / 'p.png'), _room())
    (tmp_path / 'p.yaml').write_text(f'image: p.png\n{text}\n')
    r = subprocess.run([sys.executable, '-m', 'prior_slam', 'walls', str(tmp_path / 'p.yaml'),
                        '-o', str(tmp_path / 'w.png')], capture_output=True, text=True,
                       timeout=120)
    lines = r.stderr.strip().splitlines()
    assert r.returncode == 2 and len(lines) == 1 and repr(field) in lines[0], r.stderr


def _score(walls: np.ndarray, truth: np.ndarray, tol: int = 2) -> tuple[float, float]:
    """(precision, recall) of a wall mask, ``tol`` pixels of slack either way."""
    k = np.ones((2 * tol + 1, 2 * tol + 1), np.uint8)
    near_truth = cv2.dilate(truth.astype(np.uint8), k).view(bool)
    near_walls = cv2.dilate(walls.astype(np.uint8), k).view(bool)
    precision = np.count_nonzero(walls & near_truth) / max(1, np.count_nonzero(walls))
    recall = np.count_nonzero(truth.view(bool) & near_walls) / max(1, np.count_nonzero(truth))
    return precision, recall


def _house(outer: float = 0.2, inner: float = 0.12) -> np.ndarray:
    """True wall mask (uint8 0/1) of a 10 m x 7 m house of four rooms at 1 cm/px, walls of
    ``outer`` and ``inner`` metres, doorways 0.9 m."""
    m = np.zeros((800, 1100), np.uint8)
    e, i = round(outer / RES), round(inner / RES)
    for x0, y0, x1, y1 in ((50, 50, 1050, 50 + e), (50, 750 - e, 450, 750),
                           (540, 750 - e, 1050, 750), (50, 50, 50 + e, 750),
                           (1050 - e, 50, 1050, 750)):
        m[y0:y1, x0:x1] = 1
    m[50:300, 500:500 + i] = 1                     # partition with a doorway 300..390
    m[390:750, 500:500 + i] = 1
    m[400:400 + i, 50:250] = 1                     # cross wall with a doorway 250..340
    m[400:400 + i, 340:1050] = 1
    return m


@pytest.mark.parametrize('grey', [180, 220])
def test_walls_filled_grey_beside_black_text_are_kept(grey: int) -> None:
    # Architectural drawings often fill their walls grey (poché) and letter the rooms in
    # black: the ink threshold, set by the black text, must not make the walls paper.
    truth = _house()
    img = np.full(truth.shape + (3,), 255, np.uint8)
    img[truth > 0] = grey
    for text, (x, y) in (('LIVING', (150, 250)), ('KITCHEN', (650, 200)), ('BED 1', (150, 600)),
                         ('BATH', (700, 600)), ('HALL', (300, 500)), ('STORE', (850, 500))):
        cv2.putText(img, text, (x, y), cv2.FONT_HERSHEY_SIMPLEX, 1.2, (0, 0, 0), 3,
                    cv2.LINE_AA)
    walls = extract_walls(_plan_from_bgr(img))
    precision, recall = _score(walls, truth)
    assert recall >= 0.95 and precision >= 0.95, (precision, recall)
    assert extract_walls(_plan_from_bgr(img), 'as_is')[truth > 0].mean() >= 0.95


def test_a_grey_room_and_shaded_paper_are_not_walls() -> None:
    # A tint wider than any wall (a room shaded grey) and a gradual shading of the sheet
    # (uneven light on a scan) stay paper; the black walls are kept.
    truth = _house()
    img = np.full(truth.shape + (3,), 255, np.uint8)
    shade = np.linspace(0, 60, truth.shape[1]).astype(np.uint8)
    img -= shade[None, :, None]
    img[420:730, 530:1030] = 200                   # one room tinted grey
    img[truth > 0] = 0
    cv2.putText(img, 'OFFICE', (150, 250), cv2.FONT_HERSHEY_SIMPLEX, 1.2, (0, 0, 0), 3)
    precision, recall = _score(extract_walls(_plan_from_bgr(img)), truth)
    assert recall >= 0.95 and precision >= 0.95, (precision, recall)


@pytest.mark.parametrize('field,value', [('min_wall_thickness', 80.0),
                                         ('max_wall_thickness', 500.0),
                                         ('single_line_thickness', 100.0),
                                         ('min_wall_length', 300.0),
                                         ('max_text_size', 250.0),
                                         ('min_pair_length', 1000.0)])
def test_wall_sizes_in_millimetres_are_refused(field: str, value: float) -> None:
    with pytest.raises(ConfigError, match=f'{field}.*millimetres'):
        WallConfig(**{field: value}).validate()


@pytest.mark.parametrize('how', ['options', 'yaml'])
def test_walls_cli_refuses_thicknesses_in_millimetres_in_one_line(tmp_path: Path,
                                                                  how: str) -> None:
    # Before, this tried to allocate gigabytes (a traceback) or ran for minutes.
    cv2.imwrite(str(tmp_path / 'p.png'), _room())
    walls = 'walls: {min_wall_thickness: 100, max_wall_thickness: 200}\n' if how == 'yaml' else ''
    (tmp_path / 'p.yaml').write_text(f'image: p.png\nresolution: 0.01\n{walls}')
    opts = ['--min-wall-thickness', '80', '--max-wall-thickness', '500'] if how == 'options' else []
    r = subprocess.run([sys.executable, '-m', 'prior_slam', 'walls', str(tmp_path / 'p.yaml'),
                        '-o', str(tmp_path / 'out'), *opts], capture_output=True, text=True,
                       timeout=120)
    lines = r.stderr.strip().splitlines()
    assert r.returncode == 2 and len(lines) == 1 and 'millimetres' in lines[0], r.stderr
    assert not (tmp_path / 'out').exists()


def _single_line_house() -> tuple[np.ndarray, np.ndarray]:
    """(BGR drawing, true wall lines) of a house drawn in single 2 px strokes at 1 cm/px,
    its walls cut by doorways and windows into networks that do not touch: a window next to
    a corner leaves a 0.6 m stub, and one wall piece stands between two doorways."""
    lines = np.zeros((1000, 1200), np.uint8)
    for p0, p1 in (((50, 50), (200, 50)), ((350, 50), (1050, 50)),      # top, window
                   ((1050, 50), (1050, 110)), ((1050, 300), (1050, 750)),  # right, window
                   ((50, 50), (50, 750)), ((50, 750), (450, 750)), ((540, 750), (1050, 750)),
                   ((600, 50), (600, 350)), ((600, 440), (600, 750)),      # partition, door
                   ((690, 450), (850, 450)), ((940, 450), (1050, 450))):   # two doors
        cv2.line(lines, p0, p1, 1, 2)
    img = np.full(lines.shape + (3,), 255, np.uint8)
    img[lines > 0] = 0
    for text, (x, y) in (('LIVING', (200, 400)), ('KITCHEN', (700, 250)), ('BED', (750, 600))):
        cv2.putText(img, text, (x, y), cv2.FONT_HERSHEY_SIMPLEX, 0.8, (0, 0, 0), 2)
    return img, lines


def _single_line_score(img: np.ndarray, lines: np.ndarray) -> tuple[float, float]:
    walls = extract_walls(_plan_from_bgr(img), config=WallConfig(single_line='on'))
    band = cv2.dilate(lines, np.ones((15, 15), np.uint8)).view(bool)     # 0.1 m lines + 2 px
    near = cv2.dilate(walls.view(np.uint8), np.ones((5, 5), np.uint8)).view(bool)
    precision = np.count_nonzero(walls & band) / max(1, np.count_nonzero(walls))
    return precision, np.count_nonzero(lines.view(bool) & near) / np.count_nonzero(lines)


@pytest.mark.parametrize('frame', [False, True])
def test_single_line_walls_cut_apart_by_openings_are_all_kept(frame: bool) -> None:
    # Doorways and windows split a single-line plan's walls into separate networks; each is a
    # wall where it carries on another wall's line across the opening. A sheet frame with
    # its title block round the drawing is not a wall network that outweighs the building.
    img, lines = _single_line_house()
    if frame:
        cv2.rectangle(img, (10, 10), (1189, 989), (0, 0, 0), 2)
        cv2.rectangle(img, (700, 850), (1189, 989), (0, 0, 0), 2)
        cv2.line(img, (700, 910), (1189, 910), (0, 0, 0), 1)
        cv2.putText(img, 'GROUND FLOOR 1:100', (720, 890), cv2.FONT_HERSHEY_SIMPLEX, 0.7,
                    (0, 0, 0), 1)
    precision, recall = _single_line_score(img, lines)
    assert recall >= 0.95 and precision >= 0.95, (precision, recall)


def test_a_closed_single_line_outer_wall_is_not_taken_for_a_sheet_frame() -> None:
    # A single-line building whose closed outer wall holds everything else (all walls joined
    # to it, text and a table inside) keeps its walls.
    lines = np.zeros((700, 900), np.uint8)
    cv2.rectangle(lines, (20, 20), (879, 679), 1, 2)
    for p0, p1 in (((400, 20), (400, 300)), ((400, 390), (400, 679)), ((400, 350), (879, 350))):
        cv2.line(lines, p0, p1, 1, 2)
    img = np.full(lines.shape + (3,), 255, np.uint8)
    img[lines > 0] = 0
    cv2.rectangle(img, (100, 400), (300, 500), (0, 0, 0), 1)              # a table
    cv2.putText(img, 'OFFICE', (120, 200), cv2.FONT_HERSHEY_SIMPLEX, 0.8, (0, 0, 0), 2)
    precision, recall = _single_line_score(img, lines)
    assert recall >= 0.95, (precision, recall)


def test_a_plan_yamls_walls_section_reads_yaml_on_off_and_exponents() -> None:
    import yaml

    from prior_slam.core.walls import WallConfig

    doc = yaml.safe_load('walls:\n  single_line: on\n  min_pair_length: 5e-1\n')['walls']
    assert doc == {'single_line': True, 'min_pair_length': '5e-1'}     # what YAML 1.1 gives
    cfg = WallConfig.from_mapping(doc)
    assert cfg.single_line == 'on' and cfg.min_pair_length == 0.5
    assert WallConfig.from_mapping({'single_line': False}).single_line == 'off'
    with pytest.raises(ConfigError, match='min_pair_length'):
        WallConfig.from_mapping({'min_pair_length': 'long'})


def _outlined(truth: np.ndarray) -> np.ndarray:
    """A BGR drawing of the walls in ``truth`` as 2 px outlines (CAD style), rooms lettered."""
    edge = truth - cv2.erode(truth, np.ones((5, 5), np.uint8))
    img = np.full(truth.shape + (3,), 255, np.uint8)
    img[edge > 0] = 0
    for text, (x, y) in (('LIVING 24 m2', (200, 260)), ('KITCHEN', (650, 250)),
                         ('BED 1', (200, 600)), ('BATH', (700, 600))):
        cv2.putText(img, text, (x, y), cv2.FONT_HERSHEY_SIMPLEX, 0.6, (0, 0, 0), 1, cv2.LINE_AA)
    return img


@pytest.mark.parametrize('outer', [0.6, 0.8])
@pytest.mark.parametrize('shrink', [1, 2])
def test_an_outlined_outer_wall_thicker_than_max_wall_thickness_is_filled(outer: float,
                                                                          shrink: int) -> None:
    # Masonry outer walls of 0.6 - 0.8 m drawn as outlines round 0.15 m partitions: the hollow
    # of the outer wall (joined to the partitions' hollows) is wider than max_wall_thickness
    # (0.5 m), and left unfilled the drawing read as single strokes (precision 0.73, recall
    # 0.14 at 0.6 m).
    truth = _house(outer=outer, inner=0.15)
    img = _outlined(truth)
    if shrink > 1:
        size = (truth.shape[1] // shrink, truth.shape[0] // shrink)
        img = cv2.resize(img, size, interpolation=cv2.INTER_AREA)
        truth = cv2.resize(truth, size, interpolation=cv2.INTER_NEAREST)
    walls = extract_walls(_plan_from_bgr(img, RES * shrink))
    precision, recall = _score(walls, truth)
    assert precision >= 0.95 and recall >= 0.95, (precision, recall)


def test_a_long_strip_between_two_lines_does_not_pass_for_a_thick_wall() -> None:
    # A sheet frame and a dimension line 0.7 m apart enclose a long strip as thin as a thick
    # wall's hollow, but it holds no rooms: max_wall_thickness stays as set.
    from prior_slam.core.walls import outlined_thickness

    def ink_of(truth: np.ndarray) -> np.ndarray:
        return binarise(_plan_from_bgr(_outlined(truth)).rgb, WallConfig(), RES)

    sheet = np.pad(_house(outer=0.3, inner=0.15), 100)
    frame = np.zeros(sheet.shape, np.uint8)
    h, w = sheet.shape
    cv2.rectangle(frame, (5, 5), (w - 6, h - 6), 1, 2)
    cv2.line(frame, (5, 80), (w - 6, 80), 1, 1)          # a dimension line across the sheet
    ink = ink_of(sheet) | frame.view(bool)
    assert outlined_thickness(ink, RES, WallConfig()) == 0.0
    thick = ink_of(np.pad(_house(outer=0.7, inner=0.15), 100)) | frame.view(bool)
    assert 0.6 <= outlined_thickness(thick, RES, WallConfig()) <= 0.75


def _ring_building(wall: float, stroke: float, partitions: bool = False,
                   dimension: bool = False) -> tuple[np.ndarray, np.ndarray]:
    """A 12 m x 8 m building at 2 cm/px whose outer wall (``wall`` thick) is drawn as two
    strokes ``stroke`` thick: (BGR drawing, the outer wall's band). With ``partitions``,
    solid 0.1 m partitions join the inner stroke; with ``dimension``, a 12 m dimension line
    with end ticks runs 0.5 m below the building."""
    px = lambda metres: int(round(metres / 0.02))  # noqa: E731
    img = np.full((500, 700, 3), 255, np.uint8)
    x0, y0, x1, y1 = px(1), px(1), px(13), px(9)
    t, s = px(wall), px(stroke)
    band = np.zeros(img.shape[:2], bool)
    band[y0:y1, x0:x1] = True
    band[y0 + t:y1 - t, x0 + t:x1 - t] = False
    img[band] = 0
    img[y0 + s:y1 - s, x0 + s:x1 - s] = 255
    img[y0 + t - s:y1 - t + s, x0 + t - s:x1 - t + s] = 0
    img[y0 + t:y1 - t, x0 + t:x1 - t] = 255
    if partitions:
        img[y0 + t:y1 - t, px(6):px(6.1)] = 0
        img[px(5):px(5.1), px(6):x1 - t] = 0
    if dimension:
        y = y1 + px(0.5)
        cv2.line(img, (x0, y), (x1, y), (0, 0, 0), 1)
        for x in (x0, x1):
            cv2.line(img, (x, y - 5), (x, y + 5), (0, 0, 0), 1)
    return img, band


@pytest.mark.parametrize('wall', [0.3, 0.8])
@pytest.mark.parametrize('stroke', [0.04, 0.06])
def test_an_outline_drawn_with_a_heavy_pen_is_filled(wall: float, stroke: float) -> None:
    # A 0.6 mm pen at 1:100 draws 0.06 m strokes, 3 px at 2 cm/px: they survived the opening
    # that finds walls drawn solid, and the hollow between them passed for a gap beside a
    # solid wall: the wall came out as two thin lines (15 % of the 0.8 m band, 40 % of the 0.3 m).
    img, band = _ring_building(wall, stroke)
    walls = extract_walls(_plan_from_bgr(img, 0.02))
    assert walls[band].mean() >= 0.97, walls[band].mean()
    assert not walls[~cv2.dilate(band.view(np.uint8), np.ones((5, 5), np.uint8)).view(bool)].any()


def test_an_outlined_outer_wall_joined_by_solid_partitions_is_filled() -> None:
    # Solid partitions meeting the inner stroke of a 1 px outline made its whole hollow pass
    # for a gap beside a solid wall: the outer stroke was dropped and the band left empty (9 %).
    img, band = _ring_building(0.8, 0.02, partitions=True)
    walls = extract_walls(_plan_from_bgr(img, 0.02))
    assert walls[band].mean() >= 0.97, walls[band].mean()
    assert walls[150:240, 300:305].all()                       # the partition at x = 6 m


def test_a_dimension_line_under_an_outlined_building_leaves_its_wall_filled() -> None:
    # The strip between the dimension line and the outline pairs like a wall's two strokes;
    # with the outline's hollow it is wider than any wall, and both were dropped (20 % of
    # the band left: its strokes).
    img, band = _ring_building(0.8, 0.02, dimension=True)
    walls = extract_walls(_plan_from_bgr(img, 0.02))
    assert walls[band].mean() >= 0.97, walls[band].mean()
    assert not walls[452:].any()                              # the strip and the dimension line
