from __future__ import annotations

import numpy as np
import pytest

from prior_slam.core.resample import (effective_sample_size, normalise_log_weights,
                                      systematic_resample)
from prior_slam.errors import ConfigError


def test_systematic_resampling_keeps_every_particle_once_for_even_weights() -> None:
    idx = systematic_resample(np.full(50, 1 / 50), np.random.default_rng(1))
    np.testing.assert_array_equal(idx, np.arange(50))


def test_systematic_resampling_indexes_stay_in_range_and_follow_weights() -> None:
    rng = np.random.default_rng(2)
    w = rng.random(37) ** 4
    w /= w.sum()
    idx = systematic_resample(w, rng, count=1000)
    assert idx.min() >= 0 and idx.max() < 37
    counts = np.bincount(idx, minlength=37)
    # systematic resampling is exact to within one draw per particle
    assert np.all(np.abs(counts - 1000 * w) <= 1.0 + 1e-9)


def test_log_weights_normalise_without_overflow() -> None:
    w = normalise_log_weights(np.array([-1000.0, -1001.0, -np.inf]))
    np.testing.assert_allclose(w, [1 / (1 + np.exp(-1)), np.exp(-1) / (1 + np.exp(-1)), 0.0])
    assert effective_sample_size(np.full(8, 1 / 8)) == pytest.approx(8.0)


def test_resampling_raises_on_zero_weights() -> None:
    with pytest.raises(ConfigError, match='weights'):
        systematic_resample(np.zeros(4), np.random.default_rng(0))
