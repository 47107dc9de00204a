from __future__ import annotations

import math

import numpy as np
import pytest

from prior_slam.core.grid import GridSpec
from prior_slam.core.measurement import (LikelihoodField, beam_log_likelihood, bilinear,
                                         bilinear_with_gradient,
                                         likelihood_field_log_likelihood)
from prior_slam.core.scanmatch import gauss_newton, hill_climb

SPEC = GridSpec(0.05, 100, 100, -2.5, -2.5)


def wall_at_x(x: float) -> np.ndarray:
    occ = np.zeros(SPEC.shape, dtype=bool)
    _, col = SPEC.world_to_cell(x, 0.0)
    occ[:, col] = True
    return occ


def test_likelihood_field_holds_the_capped_distance_to_the_nearest_wall() -> None:
    field = LikelihoodField(SPEC, wall_at_x(1.025), max_dist=0.5)
    d = field.distances(np.array([[1.025, 0.825, 0.0, 1.525]]), np.array([[0.0, 0.0, 0.0, 0.0]]))
    np.testing.assert_allclose(d[0], [0.0, 0.2, 0.5, 0.5], atol=1e-5)


def test_bilinear_lookup_matches_a_plain_loop() -> None:
    rng = np.random.default_rng(4)
    f = rng.random(SPEC.shape).astype(np.float32)
    x = rng.uniform(-2.4, 2.4, (3, 5))
    y = rng.uniform(-2.4, 2.4, (3, 5))
    out = bilinear(f, SPEC, x, y, 9.0)
    for i in range(3):
        for j in range(5):
            fx = (x[i, j] + 2.5) / 0.05 - 0.5
            fy = (y[i, j] + 2.5) / 0.05 - 0.5
            c, r = int(math.floor(fx)), int(math.floor(fy))
            tx, ty = fx - c, fy - r
            ref = (f[r, c] * (1 - tx) * (1 - ty) + f[r, c + 1] * tx * (1 - ty)
                   + f[r + 1, c] * (1 - tx) * ty + f[r + 1, c + 1] * tx * ty)
            assert out[i, j] == pytest.approx(ref, abs=1e-4)


def test_local_refresh_equals_a_full_recompute() -> None:
    occ = wall_at_x(1.0)
    field = LikelihoodField(SPEC, occ, max_dist=0.4)
    logodds = np.where(occ, 2.0, -1.0)
    logodds[50:55, 20:23] = 3.0
    field.refresh(SPEC, logodds, (50, 55, 20, 23))
    fresh = LikelihoodField(SPEC, logodds > 0, max_dist=0.4)
    np.testing.assert_allclose(field.dist, fresh.dist, atol=1e-6)


def test_likelihood_field_prefers_the_pose_that_puts_end_points_on_the_wall() -> None:
    field = LikelihoodField(SPEC, wall_at_x(1.025))
    points = np.array([[1.0, y] for y in np.linspace(-1, 1, 21)])
    poses = np.array([[0.025, 0.0, 0.0], [0.2, 0.0, 0.0], [0.0, 0.0, 0.3]])
    ll = likelihood_field_log_likelihood(field, poses, points, sigma=0.1)
    assert np.argmax(ll) == 0


def test_beam_model_prefers_the_true_pose() -> None:
    field = LikelihoodField(SPEC, wall_at_x(1.025))
    angles = np.linspace(-0.5, 0.5, 11)
    ranges = 1.0 / np.cos(angles)
    poses = np.array([[0.3, 0.0, 0.0], [0.0, 0.0, 0.0], [-0.3, 0.0, 0.0]])
    ll = beam_log_likelihood(field, poses, (0.0, 0.0, 0.0), angles, ranges, 4.0)
    assert np.argmax(ll) == 1


def test_hill_climbing_pulls_offset_particles_onto_a_corner() -> None:
    occ = wall_at_x(1.025)
    _, col = SPEC.world_to_cell(0.0, 0.0)
    row, _ = SPEC.world_to_cell(0.0, 1.025)
    occ[row, :] = True                       # a second wall at y = 1.0: a corner
    field = LikelihoodField(SPEC, occ)
    ys = np.linspace(-1, 0.9, 20)
    xs = np.linspace(-1, 0.9, 20)
    points = np.vstack([np.column_stack([np.full(20, 1.0), ys]),
                        np.column_stack([xs, np.full(20, 1.0)])])
    start = np.array([[0.08, -0.06, 0.04], [-0.05, 0.07, -0.03]])
    out, _ = hill_climb(lambda x, y, rows: field.distances(x, y), start, points, 0.05,
                        0.1, 0.05, levels=6, iterations=8)
    np.testing.assert_allclose(out, [[0.025, 0.025, 0.0]] * 2, atol=0.02)


def corner_field() -> LikelihoodField:
    occ = wall_at_x(1.025)
    row, _ = SPEC.world_to_cell(0.0, 1.025)
    occ[row, :] = True                       # a second wall at y = 1.0: a corner
    return LikelihoodField(SPEC, occ)


def corner_points() -> np.ndarray:
    ys = np.linspace(-1, 0.9, 20)
    xs = np.linspace(-1, 0.9, 20)
    return np.vstack([np.column_stack([np.full(20, 1.0), ys]),
                      np.column_stack([xs, np.full(20, 1.0)])])


def test_bilinear_gradient_matches_central_differences() -> None:
    field = corner_field()
    rng = np.random.default_rng(3)
    x = rng.uniform(-1.5, 1.5, (4, 50))
    y = rng.uniform(-1.5, 1.5, (4, 50))
    d, gx, gy = bilinear_with_gradient(field.dist, SPEC, x, y, field.max_dist)
    np.testing.assert_allclose(d, bilinear(field.dist, SPEC, x, y, field.max_dist), atol=1e-6)
    e = 1e-4
    # points a step away from a cell-centre line, where the interpolant has a kink
    fx = (x - SPEC.origin_x) / SPEC.resolution - 0.5
    fy = (y - SPEC.origin_y) / SPEC.resolution - 0.5
    smooth = (np.abs(fx - np.round(fx)) > 0.01) & (np.abs(fy - np.round(fy)) > 0.01)
    num_x = (bilinear(field.dist, SPEC, x + e, y, 0.5) - bilinear(field.dist, SPEC, x - e, y,
                                                                   0.5)) / (2 * e)
    num_y = (bilinear(field.dist, SPEC, x, y + e, 0.5) - bilinear(field.dist, SPEC, x, y - e,
                                                                   0.5)) / (2 * e)
    np.testing.assert_allclose(gx[smooth], num_x[smooth], atol=2e-2)
    np.testing.assert_allclose(gy[smooth], num_y[smooth], atol=2e-2)


def test_gauss_newton_pulls_offset_particles_onto_a_corner_below_a_cell() -> None:
    field = corner_field()
    start = np.array([[0.08, -0.06, 0.04], [-0.05, 0.07, -0.03], [0.12, 0.1, -0.08]])
    out, score = gauss_newton(
        lambda x, y, rows: bilinear_with_gradient(field.dist, SPEC, x, y, field.max_dist),
        start, corner_points(), 0.05, 0.3, 12, max_step=0.3, max_turn=0.3,
        turn_search=0.2, turn_step=0.05)
    # the walls' cell centres sit at x = y = 1.025, so the best pose is (0.025, 0.025, 0);
    # a tenth of a cell, well below the lattice a cell-step search is tied to
    np.testing.assert_allclose(out[:, :2], [[0.025, 0.025]] * 3, atol=0.005)
    np.testing.assert_allclose(out[:, 2], 0.0, atol=math.radians(0.3))
    assert (score > 0.95 * 40).all()


def test_gauss_newton_keeps_the_odometry_along_a_corridor() -> None:
    """Two walls parallel to y constrain x and yaw only; y must stay where the motion put it."""
    occ = wall_at_x(1.025)
    _, col = SPEC.world_to_cell(-1.025, 0.0)
    occ[:, col] = True
    field = LikelihoodField(SPEC, occ)
    ys = np.linspace(-1.5, 1.5, 30)
    points = np.vstack([np.column_stack([np.full(30, 1.0), ys]),
                        np.column_stack([np.full(30, -1.0), ys])])
    poses = np.array([[0.06, 0.3, 0.02], [-0.05, -0.2, -0.02]])
    out, _ = gauss_newton(
        lambda x, y, rows: bilinear_with_gradient(field.dist, SPEC, x, y, field.max_dist),
        poses, points, 0.05, 0.3, 12, max_step=0.3, max_turn=0.3)
    # the wall cells' centres sit at x = +-1.025: centred between them, x = 0, yaw 0
    np.testing.assert_allclose(out[:, 0], 0.0, atol=0.005)
    np.testing.assert_allclose(out[:, 2], 0.0, atol=math.radians(0.3))
    np.testing.assert_allclose(out[:, 1], poses[:, 1], atol=0.01)      # along the walls
