"""Map quality metrics (docs/METHOD.md section 7)."""
from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np

from prior_slam.errors import ConfigError


@dataclass(frozen=True)
class MapScore:
    f2: float
    precision: float
    recall: float
    tp: int
    fp: int
    fn: int
    tn: int

    def as_dict(self) -> dict[str, float]:
        return asdict(self)


def f2_score(p_occ: np.ndarray, truth_occupied: np.ndarray, threshold: float = 0.5,
             unknown: np.ndarray | None = None, unknown_is_negative: bool = True,
             beta: float = 2.0) -> MapScore:
    """F-beta (default F2 = 5TP / (5TP + 4FN + FP)) of a map against a true wall grid.

    Predicted occupied: p_occ > threshold; cells at 0.5 count as negative, so an unexplored wall
    is a false negative. ``unknown`` cells count as negative (default) or are left out of the
    score (``unknown_is_negative=False``).
    """
    if p_occ.shape != truth_occupied.shape:
        msg = f'map shape {p_occ.shape} does not match truth shape {truth_occupied.shape}'
        raise ConfigError(msg)
    pred = p_occ > threshold
    truth = truth_occupied.astype(bool)
    keep = np.ones(pred.shape, dtype=bool)
    if unknown is not None:
        if unknown_is_negative:
            pred = pred & ~unknown
        else:
            keep = ~unknown
    tp = int(np.count_nonzero(pred & truth & keep))
    fp = int(np.count_nonzero(pred & ~truth & keep))
    fn = int(np.count_nonzero(~pred & truth & keep))
    tn = int(np.count_nonzero(~pred & ~truth & keep))
    b2 = beta * beta
    denom = (1 + b2) * tp + b2 * fn + fp
    f = (1 + b2) * tp / denom if denom else 0.0
    precision = tp / (tp + fp) if tp + fp else 0.0
    recall = tp / (tp + fn) if tp + fn else 0.0
    return MapScore(f2=float(f), precision=float(precision), recall=float(recall),
                    tp=tp, fp=fp, fn=fn, tn=tn)
