"""The simulator's tour keeps to the building: a drawing on a sheet of paper, or rotated in its
map frame, is toured inside its walls, not round the paper or in the empty corners."""
from __future__ import annotations

import math
from pathlib import Path

import cv2
import numpy as np
import pytest

from prior_slam.cli import main as cli_main
from prior_slam.sim_record import SimConfig, prepare

RES = 0.05
WIDTH, HEIGHT = 6.0, 4.0     # the building, metres
WALL = 0.15


def _house(tmp_path: Path, margin: float, yaw: float = 0.0, front: float = 0.9,
           name: str = 'house') -> Path:
    """A 6 x 4 m house of two rooms (a 0.9 m door between them, a front door ``front`` m
    wide), drawn with ``margin`` m of white paper round it, the drawing rotated by ``yaw``."""
    px = round
    h, w = px((HEIGHT + 2 * margin) / RES), px((WIDTH + 2 * margin) / RES)
    img = np.full((h, w), 255, np.uint8)

    def box(x0: float, y0: float, x1: float, y1: float, value: int) -> None:
        # building metres, y up
        cv2.rectangle(img, (px((margin + x0) / RES), h - 1 - px((margin + y0) / RES)),
                      (px((margin + x1) / RES) - 1, h - px((margin + y1) / RES)), value, -1)

    box(0, 0, WIDTH, WALL, 0)
    box(0, HEIGHT - WALL, WIDTH, HEIGHT, 0)
    box(0, 0, WALL, HEIGHT, 0)
    box(WIDTH - WALL, 0, WIDTH, HEIGHT, 0)
    box(3.0, 0, 3.0 + WALL, HEIGHT, 0)
    box(3.0, 1.5, 3.0 + WALL, 2.4, 255)            # the door between the rooms
    box(1.0, 0, 1.0 + front, WALL, 255)            # the front door
    cv2.imwrite(str(tmp_path / f'{name}.png'), img)
    plan = tmp_path / f'{name}.yaml'
    plan.write_text(f'image: {name}.png\nresolution: {RES}\n'
                    f'origin: [{-margin}, {-margin}, {yaw}]\n')
    return plan


def _poses(plan: Path, cfg: SimConfig) -> tuple[np.ndarray, list[str], float]:
    scn = prepare(plan, cfg)
    ts = np.arange(0.0, scn.drive.duration + 1e-9, 0.25)
    return (np.array([scn.drive.state(float(t))[:2] for t in ts]), scn.warnings,
            scn.drive.duration)


def _house_frame(xy: np.ndarray, margin: float, yaw: float) -> tuple[np.ndarray, np.ndarray]:
    """Map points in the house's own metres (its corner at 0, 0), given the plan's origin."""
    c, s = math.cos(yaw), math.sin(yaw)
    dx, dy = xy[:, 0] + margin, xy[:, 1] + margin
    return c * dx + s * dy - margin, -s * dx + c * dy - margin


def _in_building(xy: np.ndarray, margin: float, yaw: float) -> np.ndarray:
    """Poses within the house's outer walls."""
    u, v = _house_frame(xy, margin, yaw)
    return (u > WALL) & (u < WIDTH - WALL) & (v > WALL) & (v < HEIGHT - WALL)


@pytest.mark.parametrize(('margin', 'yaw'), [(3.0, 0.0), (0.4, 0.5), (2.0, -0.3)],
                         ids=['paper-margin', 'rotated', 'rotated-on-paper'])
def test_tour_stays_inside_the_building(tmp_path: Path, margin: float, yaw: float) -> None:
    plan = _house(tmp_path, margin, yaw)
    xy, warnings, duration = _poses(plan, SimConfig(readings_per_pose=1))
    assert warnings == []
    inside = _in_building(xy, margin, yaw)
    assert inside.all(), f'{np.count_nonzero(~inside)} of {len(xy)} poses outside: {xy[~inside]}'
    # both rooms are visited
    u, _v = _house_frame(xy, margin, yaw)
    assert (u < 2.5).any() and (u > 3.6).any()
    assert duration > 30.0          # a circle in each room


def test_tour_of_the_drawing_without_paper_is_unchanged(tmp_path: Path) -> None:
    """A building drawn edge to edge has no outside to stay out of: the same drive."""
    plan = _house(tmp_path, 0.1)
    xy, warnings, _ = _poses(plan, SimConfig(readings_per_pose=1))
    assert warnings == [] and _in_building(xy, 0.1, 0.0).all()


def test_a_leaking_outline_falls_back_to_the_whole_drawing_with_a_warning(tmp_path: Path,
                                                                         capsys) -> None:
    # a 1.9 m front opening is wider than max_door_width: the outline leaks
    plan = _house(tmp_path, 3.0, front=1.9)
    _xy, warnings, _ = _poses(plan, SimConfig(readings_per_pose=1, duration=5.0))
    assert len(warnings) == 1
    assert 'max-door-width' in warnings[0] and '--waypoints' in warnings[0]
    # raising --max-door-width over the opening keeps the tour inside again
    cfg = SimConfig(readings_per_pose=1)
    cfg.drive = type(cfg.drive)(max_door_width=2.5)
    xy, warnings, _ = _poses(plan, cfg)
    assert warnings == [] and _in_building(xy, 3.0, 0.0).all()
    # the CLI says so on stderr
    assert cli_main(['simulate', str(plan), '-o', str(tmp_path / 'bag'), '--duration', '0.5',
                     '--rate', '2', '--quiet']) == 0
    err = capsys.readouterr().err
    assert 'prior-slam simulate: warning: the building outline encloses only' in err


def test_a_start_outside_the_building_is_the_users_and_is_kept(tmp_path: Path) -> None:
    plan = _house(tmp_path, 3.0)
    start = (-1.5, -1.5, 0.0)          # on the paper, outside the house
    scn = prepare(plan, SimConfig(readings_per_pose=1, start=start, duration=5.0))
    assert scn.drive.state(0.0)[:2] == pytest.approx(start[:2])
    assert len(scn.warnings) == 1 and 'outside the building outline' in scn.warnings[0]


def test_waypoints_outside_the_building_are_driven(tmp_path: Path) -> None:
    plan = _house(tmp_path, 3.0)
    way = tmp_path / 'way.yaml'
    way.write_text('- [-1.5, -1.5]\n- [1.5, 1.5]\n- [-1.5, 5.0]\n')
    scn = prepare(plan, SimConfig(readings_per_pose=1, waypoints=str(way)))
    assert scn.warnings == []
    end = scn.drive.state(scn.drive.duration)[:2]
    assert end == pytest.approx((-1.5, 5.0), abs=0.06)


def test_a_tour_warns_when_an_alteration_closes_rooms_off(tmp_path: Path) -> None:
    # The door between the two rooms is blocked in the building (not in its drawing): the tour
    # visits only the room it starts in, and says so, with where it starts.
    from prior_slam.core.sim_world import parse_alterations

    plan = _house(tmp_path, 0.1)
    xy, warnings, _ = _poses(plan, SimConfig(readings_per_pose=1))
    assert warnings == []
    block = parse_alterations('block_door:2.95,1.4,3.25,2.5')
    xy, warnings, _ = _poses(plan, SimConfig(readings_per_pose=1, alterations=block))
    u, _v = _house_frame(xy, 0.1, 0.0)
    assert (u < 2.9).all() or (u > 3.2).all()          # one room only
    (warning,) = warnings
    assert 'the tour reaches' in warning and '--alter' in warning and '--start' in warning
    assert f'({xy[0, 0]:.2f}, {xy[0, 1]:.2f})' in warning


def test_the_summary_gives_the_start_pose(tmp_path: Path, capsys: pytest.CaptureFixture[str]
                                          ) -> None:
    # A tour picks its own start; the user needs it for --initial-pose when mapping the bag.
    import json

    plan = _house(tmp_path, 0.1)
    assert cli_main(['simulate', str(plan), '-o', str(tmp_path / 'bag'), '--tour',
                     '--readings-per-pose', '1', '--duration', '2']) == 0
    summary = json.loads(capsys.readouterr().out)
    xy, _warnings, _ = _poses(plan, SimConfig(readings_per_pose=1))
    x, y, yaw = summary['start']
    assert (x, y) == pytest.approx(tuple(xy[0]), abs=1e-3) and math.isfinite(yaw)
