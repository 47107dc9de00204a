"""Resampling as pure functions from (log) weights to particle indexes (filterpy's shape).

Every function takes the random generator as an argument; none touches global state.
"""
from __future__ import annotations

import numpy as np

from prior_slam.errors import ConfigError


def normalise_log_weights(log_w: np.ndarray) -> np.ndarray:
    """Weights summing to 1 from log weights (max subtracted before exp, -inf allowed)."""
    log_w = np.asarray(log_w, dtype=np.float64)
    if log_w.size == 0:
        raise ConfigError('cannot normalise an empty weight vector')
    finite = np.isfinite(log_w)
    if not finite.any():
        return np.full(log_w.shape, 1.0 / log_w.size)
    w = np.zeros_like(log_w)
    w[finite] = np.exp(log_w[finite] - log_w[finite].max())
    return w / w.sum()


def effective_sample_size(weights: np.ndarray) -> float:
    """N_eff = 1 / sum(w^2) of normalised weights."""
    w = np.asarray(weights, dtype=np.float64)
    return float(1.0 / np.sum(w * w))


def systematic_resample(weights: np.ndarray, rng: np.random.Generator,
                        count: int | None = None) -> np.ndarray:
    """Low-variance (systematic) resampling: one random offset, ``count`` evenly spaced draws.

    Returns sorted indexes in [0, len(weights)); even weights return every index once.
    """
    w = np.asarray(weights, dtype=np.float64)
    n = len(w) if count is None else int(count)
    if len(w) == 0 or n < 1:
        msg = f'resampling needs weights and count >= 1, got {len(w)} weights, count {n}'
        raise ConfigError(msg)
    if not (np.all(np.isfinite(w)) and np.all(w >= 0) and w.sum() > 0):
        raise ConfigError('resampling weights must be finite, >= 0 and not all 0')
    cum = np.cumsum(w / w.sum())
    cum[-1] = 1.0
    positions = (rng.random() + np.arange(n)) / n
    return np.minimum(np.searchsorted(cum, positions, side='right'), len(w) - 1)


def multinomial_resample(weights: np.ndarray, rng: np.random.Generator,
                         count: int | None = None) -> np.ndarray:
    """Independent draws with probability ``weights`` (for comparison; more variance)."""
    w = np.asarray(weights, dtype=np.float64)
    n = len(w) if count is None else int(count)
    return np.sort(rng.choice(len(w), size=n, p=w / w.sum()))
