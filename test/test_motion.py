from __future__ import annotations

import math

import numpy as np
import pytest

from prior_slam.core.motion import OdometryMotionModel, odometry_delta
from prior_slam.errors import ConfigError


def test_zero_noise_motion_reproduces_the_odometry() -> None:
    model = OdometryMotionModel(0.0, 0.0, 0.0, 0.0)
    prev, cur = (1.0, 2.0, 0.3), (1.5, 2.8, 1.2)
    start = np.array([[1.0, 2.0, 0.3], [1.0, 2.0, 0.3]])
    out = model.sample(start, prev, cur, np.random.default_rng(0))
    np.testing.assert_allclose(out, np.array([cur, cur]), atol=1e-12)


def test_motion_is_applied_in_each_particles_own_frame() -> None:
    model = OdometryMotionModel(0.0, 0.0, 0.0, 0.0)
    # odometry drives 1 m forward; a particle facing +y must move along +y
    out = model.sample(np.array([[0.0, 0.0, math.pi / 2]]), (0, 0, 0), (1, 0, 0),
                       np.random.default_rng(0))
    np.testing.assert_allclose(out[0], [0.0, 1.0, math.pi / 2], atol=1e-12)


def test_odometry_delta_reads_reversing_as_negative_translation() -> None:
    rot1, trans, rot2 = odometry_delta((0.0, 0.0, 0.0), (-1.0, 0.0, 0.0))
    assert trans == pytest.approx(-1.0)
    assert rot1 == pytest.approx(0.0) and rot2 == pytest.approx(0.0)


def test_motion_noise_spread_grows_with_alphas_and_is_seeded() -> None:
    model = OdometryMotionModel(0.1, 0.1, 0.1, 0.1)
    start = np.zeros((2000, 3))
    a = model.sample(start, (0, 0, 0), (1, 0, 0), np.random.default_rng(3))
    b = model.sample(start, (0, 0, 0), (1, 0, 0), np.random.default_rng(3))
    np.testing.assert_array_equal(a, b)
    # sd(trans) = sqrt(alpha3 * 1) = 0.316; sd(rot1) = sqrt(alpha2 * 1) = 0.316
    assert np.std(np.hypot(a[:, 0], a[:, 1])) == pytest.approx(math.sqrt(0.1), rel=0.1)
    assert np.mean(a[:, 0]) == pytest.approx(1.0 * math.exp(-0.1), abs=0.05)


def test_motion_model_raises_on_negative_alpha() -> None:
    with pytest.raises(ConfigError, match='alpha3'):
        OdometryMotionModel(0.1, 0.1, -0.1, 0.1)
