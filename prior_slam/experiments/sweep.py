"""Known-pose mapping for every (p_wall, p_space) pair at once, and the Pareto filter.

METHOD section 8: score each candidate prior by known-pose mapping over a set of scenarios.
The scans and poses do not change between candidates, only the prior does, so the inverse
sensor model runs ONCE per scan (:func:`precompute`): its log-odds contributions (cells and
values, :func:`prior_slam.core.ism.scan_cells`) are stored and replayed for every candidate.

The map update is l_k = clip(l_k-1 + delta_k, -c, c) (core/ism.apply_update, rule ``bayes``).
Without the clamp, l_T = l_0 + sum(delta) and each pair would cost one addition per cell; the
clamp makes the order matter (a wall seen free twenty times saturates, and later hits move it
from the clamp, not from l_0 + sum). To stay EXACTLY equal to direct mapping, the replay keeps
the clamp, and uses this: a cell's log-odds depends on the prior only through its own l_0, and
every wall cell of a candidate starts at the same l_0(p_wall), every space cell at l_0(p_space).
So the cells of each class are replayed once per candidate VALUE (21 values, not 441 pairs),
vectorised over the values, with the confusion counts (TP, FP, FN) of each class updated
incrementally from the cells each scan changes. A pair's counts are then the sum of its wall
value's, its space value's and the fixed cells' counts, after every update: F2 over time for all
441 pairs from 2 x 21 replays. The ISM itself depends on a cell's prior only through the sign of
its own l_0 (core/ism.HIT_BAND_CELLS: a free sample just before a hit does not lower a prior
wall), so each scan's contributions are stored twice, as for a cell of no wall and as for a
prior wall, and each replayed cell takes the one its starting value calls for.
"""
from __future__ import annotations

from collections.abc import Iterable, Sequence
from dataclasses import dataclass

import numpy as np

from prior_slam.core.grid import LOG_ODDS_CLAMP, GridSpec, logit
from prior_slam.core.ism import SENSOR_MODELS, check_choice, scan_cells, usable_beams
from prior_slam.core.scan import Scan
from prior_slam.errors import ConfigError

# Priors of exactly 0 or 1 have infinite log-odds. The sweep keeps candidate priors inside
# [EPS, 1 - EPS] so the unit square's edges stay distinct candidates (p_space = 1 is a
# certainly-empty cell that three wall readings still overturn); the chosen values are then
# clamped or multiplied for use, as the thesis did (METHOD section 2).
SWEEP_EPS = 0.01


@dataclass
class Contributions:
    """The ISM log-odds of every scan of a run on one grid: flat cell indexes and values.

    ``wall_deltas`` are the values on the same cells had the prior called every cell a wall
    (l0 > 0; 0 for a cell that then goes unobserved).
    """

    spec: GridSpec
    cells: list[np.ndarray]
    deltas: list[np.ndarray]
    sensor_model: str
    wall_deltas: list[np.ndarray]

    def __len__(self) -> int:
        return len(self.cells)


def precompute(spec: GridSpec, scans: Iterable[tuple[Scan, tuple[float, float, float]]],
               sensor_model: str = 'accurate', max_range: float = 0.0) -> Contributions:
    """Run the inverse sensor model once per (scan, sensor pose in the map frame).

    Cells outside ``spec`` are dropped (they are outside the scored grid). ``max_range`` caps
    the usable range as OccupancyGridMap's ``max_range`` does (0: the scan's range_max).
    """
    check_choice(sensor_model, SENSOR_MODELS, 'sensor_model')
    cells, deltas, wall_deltas = [], [], []
    all_walls = np.ones(spec.shape)
    for scan, pose in scans:
        usable = min(max_range, scan.range_max) if max_range > 0 else scan.range_max
        angles, lengths, hit = usable_beams(scan, usable)
        rows, cols, delta = scan_cells(spec, pose, angles, lengths, hit, usable, sensor_model)
        inside = spec.contains(rows, cols)
        flat = (rows[inside] * spec.width + cols[inside]).astype(np.int64)
        cells.append(flat)
        deltas.append(delta[inside].astype(np.float64))
        # as a prior wall: a subset of the same cells (each cell at most once per scan)
        wr, wc, wd = scan_cells(spec, pose, angles, lengths, hit, usable, sensor_model,
                                all_walls)
        w_in = spec.contains(wr, wc)
        order = np.argsort(flat)
        at = order[np.searchsorted(flat, (wr[w_in] * spec.width + wc[w_in]).astype(np.int64),
                                   sorter=order)]
        wall = np.zeros(flat.size)
        wall[at] = wd[w_in]
        wall_deltas.append(wall)
    return Contributions(spec, cells, deltas, sensor_model, wall_deltas)


def l0_of(p_empty: np.ndarray | float, eps: float = SWEEP_EPS) -> np.ndarray:
    """Prior log-odds of occupancy of a cell whose prior P(empty) is ``p_empty``."""
    p_occ = np.clip(1.0 - np.asarray(p_empty, dtype=np.float64), eps, 1.0 - eps)
    return np.asarray(logit(p_occ))


def _replay(contrib: Contributions, members: np.ndarray, start: np.ndarray,
            truth_flat: np.ndarray, clamp: float) -> tuple[np.ndarray, np.ndarray]:
    """TP and FP over time of the cells ``members`` for each row of initial values ``start``.

    ``start`` is (n_values, n_members). Returns (tp, fp), each (n_updates + 1, n_values);
    row 0 is the prior itself.
    """
    n_cells = contrib.spec.width * contrib.spec.height
    local = np.full(n_cells, -1, dtype=np.int64)
    local[members] = np.arange(len(members))
    truth = truth_flat[members]
    lo = np.clip(start.astype(np.float64), -clamp, clamp)  # as OccupancyGridMap clamps l0
    prior_wall = lo > 0.0               # the cells whose ISM is that of a prior wall
    occ = lo > 0.0
    tp = [np.count_nonzero(occ & truth[None, :], axis=1)]
    fp = [np.count_nonzero(occ & ~truth[None, :], axis=1)]
    cur_tp, cur_fp = tp[0].copy(), fp[0].copy()
    for cells, delta, wall in zip(contrib.cells, contrib.deltas, contrib.wall_deltas,
                                  strict=True):
        loc = local[cells]
        keep = loc >= 0
        loc, d, dw = loc[keep], delta[keep], wall[keep]
        if loc.size:
            before = lo[:, loc] > 0.0
            step = np.where(prior_wall[:, loc], dw[None, :], d[None, :])
            new = np.clip(lo[:, loc] + step, -clamp, clamp)
            after = new > 0.0
            lo[:, loc] = new
            t = truth[loc][None, :]
            cur_tp = cur_tp + np.count_nonzero(after & t, axis=1) - np.count_nonzero(
                before & t, axis=1)
            cur_fp = cur_fp + np.count_nonzero(after & ~t, axis=1) - np.count_nonzero(
                before & ~t, axis=1)
        tp.append(cur_tp.copy())
        fp.append(cur_fp.copy())
    return np.asarray(tp), np.asarray(fp)


@dataclass
class SweepResult:
    """F2 after every update for every (p_wall, p_space) pair: f2[k, i, j], k = 0 the prior."""

    p_wall: np.ndarray
    p_space: np.ndarray
    f2: np.ndarray

    @property
    def final(self) -> np.ndarray:
        return self.f2[-1]

    @property
    def mean(self) -> np.ndarray:
        """Time-averaged F2 over the map updates (the prior alone, k = 0, is not an update)."""
        return self.f2[1:].mean(axis=0) if len(self.f2) > 1 else self.f2[0]


def sweep(contrib: Contributions, prior_class: np.ndarray, truth: np.ndarray,
          p_wall: Sequence[float], p_space: Sequence[float],
          fixed_l0: np.ndarray | None = None, scored: np.ndarray | None = None,
          clamp: float = LOG_ODDS_CLAMP, eps: float = SWEEP_EPS, beta: float = 2.0
          ) -> SweepResult:
    """Known-pose mapping F2 for every pair (see the module docstring).

    ``prior_class`` (on ``contrib.spec``): 1 wall cell (prior p_wall), 2 space cell (p_space),
    0 a cell whose prior does not depend on the pair (log-odds ``fixed_l0``, default 0, i.e.
    0.5: outside the building). ``truth``: bool walls. ``scored``: the cells that count.
    """
    spec = contrib.spec
    if prior_class.shape != spec.shape or truth.shape != spec.shape:
        msg = (f'prior classes {prior_class.shape} and truth {truth.shape} must match the '
               f'grid {spec.shape}')
        raise ConfigError(msg)
    cls = prior_class.ravel()
    if not np.isin(cls, (0, 1, 2)).all():
        raise ConfigError('prior_class cells must be 0 (fixed), 1 (wall) or 2 (space)')
    truth_flat = truth.ravel().astype(bool)
    keep = np.ones(cls.shape, dtype=bool) if scored is None else scored.ravel().astype(bool)
    fixed = (np.zeros(spec.shape) if fixed_l0 is None else np.asarray(fixed_l0)).ravel()
    pw = np.asarray(p_wall, dtype=np.float64)
    ps = np.asarray(p_space, dtype=np.float64)
    groups = []
    for label, values in ((1, pw), (2, ps)):
        members = np.flatnonzero((cls == label) & keep)
        start = np.repeat(l0_of(values, eps)[:, None], len(members), axis=1)
        groups.append((members, _replay(contrib, members, start, truth_flat, clamp)))
    members_f = np.flatnonzero((cls == 0) & keep)
    tp_f, fp_f = _replay(contrib, members_f, fixed[members_f][None, :], truth_flat, clamp)
    (mw, (tp_w, fp_w)), (ms, (tp_s, fp_s)) = groups
    n_pos = (np.count_nonzero(truth_flat[mw]), np.count_nonzero(truth_flat[ms]),
             np.count_nonzero(truth_flat[members_f]))
    tp = tp_w[:, :, None] + tp_s[:, None, :] + tp_f[:, 0, None, None]
    fp = fp_w[:, :, None] + fp_s[:, None, :] + fp_f[:, 0, None, None]
    fn = sum(n_pos) - tp
    b2 = beta * beta
    denom = (1 + b2) * tp + b2 * fn + fp
    with np.errstate(invalid='ignore', divide='ignore'):
        f2 = np.where(denom > 0, (1 + b2) * tp / np.maximum(denom, 1), 0.0)
    return SweepResult(pw, ps, f2.astype(np.float64))


def pareto_front(objectives: np.ndarray) -> np.ndarray:
    """Mask of the non-dominated rows of ``objectives`` (n, m), every objective maximised.

    A row is dominated when another row is >= in every objective and > in at least one.
    Duplicate rows are all kept.
    """
    obj = np.asarray(objectives, dtype=np.float64)
    if obj.ndim != 2:
        msg = f'objectives must be an (n, m) array, got shape {obj.shape}'
        raise ConfigError(msg)
    n = len(obj)
    keep = np.ones(n, dtype=bool)
    for i in range(n):
        ge = np.all(obj >= obj[i], axis=1)
        gt = np.any(obj > obj[i], axis=1)
        if np.any(ge & gt):
            keep[i] = False
    return keep


def classes_from_prior(p_occ_prior: np.ndarray) -> np.ndarray:
    """Prior classes of a built prior: 1 where it says wall, 2 space, 0 uninformative (0.5)."""
    cls = np.zeros(p_occ_prior.shape, dtype=np.int8)
    cls[p_occ_prior > 0.5] = 1
    cls[p_occ_prior < 0.5] = 2
    return cls
