"""How much of the floor a prior's building outline encloses: a check, not part of the prior.

A building outline with an opening wider than ``max_door_width`` (a glass facade drawn as thin
lines, a wide entrance, a wall the drawing leaves out) lets the outside flood in: the rooms
behind it are "outside the building" (unknown) and only the walls carry the prior. The share
of the free cells within the walls' convex hull that the outline encloses says so (an L- or
U-shaped building encloses 0.6-0.8 of its hull; a leaking outline a few per cent).
"""
from __future__ import annotations

import cv2
import numpy as np

LOW_ENCLOSURE = 0.5   # below this share of the hull the outline most likely leaks


def enclosed_share(walls: np.ndarray, inside: np.ndarray) -> float:
    """Share of the non-wall cells inside the walls' convex hull that ``inside`` holds
    (1.0 for a drawing without walls: nothing to enclose)."""
    pts = cv2.findNonZero(walls.astype(np.uint8))
    if pts is None:
        return 1.0
    hull = np.zeros(walls.shape, np.uint8)
    cv2.fillConvexPoly(hull, cv2.convexHull(pts), 1)
    floor = hull.view(bool) & ~walls
    total = int(np.count_nonzero(floor))
    if total == 0:
        return 1.0
    return float(np.count_nonzero(floor & inside)) / total


def leak_warning(walls: np.ndarray, inside: np.ndarray, max_door_width: float,
                 option: str = '--max-door-width') -> str | None:
    """A warning when the outline encloses under LOW_ENCLOSURE of its hull, else None."""
    share = enclosed_share(walls, inside)
    if share >= LOW_ENCLOSURE:
        return None
    return (f'the building outline encloses only {share:.0%} of the floor its walls span: an '
            f'opening wider than max_door_width ({max_door_width:g} m) probably lets the '
            'outside in, and the rooms behind it are unknown instead of free; if so, raise '
            f'{option} to the opening\'s width')


# A drawing whose longer side is outside this span (m) at its resolution is almost surely read
# at the wrong scale (a resolution in mm or cm per pixel taken as metres, or the reverse).
PLAUSIBLE_SPAN_M = (1.0, 2000.0)


def prior_warnings(walls: np.ndarray, inside: np.ndarray, extent_m: tuple[float, float],
                   max_door_width: float, option: str = '--max-door-width',
                   resolution_option: str = 'the plan YAML\'s resolution') -> list[str]:
    """What a user should hear about a prior built from a drawing: no wall found, a scale no
    building has, or an outline that leaks (:func:`leak_warning`)."""
    out = []
    span = max(extent_m)
    if not (PLAUSIBLE_SPAN_M[0] <= span <= PLAUSIBLE_SPAN_M[1]):
        out.append(f'the drawing spans {extent_m[0]:.3g} x {extent_m[1]:.3g} m at its '
                   f'resolution, and buildings are {PLAUSIBLE_SPAN_M[0]:g} to '
                   f'{PLAUSIBLE_SPAN_M[1]:g} m across: is {resolution_option} (metres per '
                   f'pixel) right?')
    if not walls.any():
        out.append('no wall was found in the drawing: the prior holds free space and unknown '
                   'only, and maps as if there were no drawing; check that its walls are '
                   'drawn darker than the paper, or build it with the as_is extraction')
    elif not out:
        leak = leak_warning(walls, inside, max_door_width, option)
        if leak:
            out.append(leak)
    return out

