"""Wall extraction: a synthetic drawing with annotation, real plans with metric ground truth."""
from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest

from prior_slam.core.walls import WallConfig, binarise, extract_walls
from prior_slam.errors import ConfigError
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


def test_blank_drawing_has_no_walls() -> None:
    plan = _plan_from_bgr(np.full((50, 80, 3), 255, np.uint8))
    assert not extract_walls(plan).any() and not extract_walls(plan, 'as_is').any()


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


# --- real plans ---------------------------------------------------------------------------

def _accuracy_module():
    bench = Path(__file__).resolve().parents[1] / 'benchmarks'
    sys.path.insert(0, str(bench))
    try:
        import walls_accuracy
    finally:
        sys.path.remove(str(bench))
    return walls_accuracy


_SCORES: dict[tuple[str, str], tuple[float, float, float]] = {}


def _score(datasets: Path, floor: str, mode: str) -> tuple[float, float, float]:
    """(IoU, precision, recall) of one floor and mode, computed once per run."""
    if (floor, mode) not in _SCORES:
        acc = _accuracy_module()
        floors, rects = acc.load_floors(datasets)
        plan = acc.floor_plan(datasets, floors[floor])
        truth = acc.truth_mask(plan.shape, rects, floor, float(floors[floor]['scale']))
        _SCORES[(floor, mode)] = acc.scores(extract_walls(plan, mode), truth)
    return _SCORES[(floor, mode)]


@pytest.mark.slow
@pytest.mark.parametrize('floor,target', [('748', 0.7), ('1058', 0.7)])
def test_real_structural_plans_reach_the_iou_target(datasets, floor: str, target: float) -> None:
    iou, precision, recall = _score(datasets, floor, 'extracted')
    assert iou >= target, (iou, precision, recall)


@pytest.mark.slow
def test_real_full_drawing_extracted_beats_as_is_clearly(datasets) -> None:
    extracted = _score(datasets, '302', 'extracted')
    as_is = _score(datasets, '302', 'as_is')
    assert extracted[0] >= 2.0 * as_is[0] and extracted[2] >= 5.0 * as_is[2]
