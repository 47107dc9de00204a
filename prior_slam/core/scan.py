"""A planar range scan as arrays (the core's view of sensor_msgs/LaserScan).

Ranges follow REP 117: NaN = no data, +inf = no return within range_max, -inf = too close.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np

from prior_slam.errors import ScanError


@dataclass(frozen=True)
class Scan:
    ranges: np.ndarray          # float32/64 (n,), metres, REP 117 specials allowed
    angle_min: float            # rad, angle of ranges[0] in the sensor frame
    angle_increment: float      # rad, > 0 counter-clockwise (< 0: the beams turn clockwise)
    range_min: float
    range_max: float
    stamp_ns: int = 0
    frame_id: str = ''

    def __post_init__(self) -> None:
        r = np.asarray(self.ranges)
        if r.ndim != 1 or r.size == 0:
            msg = f'scan ranges must be a non-empty 1-D array, got shape {r.shape}'
            raise ScanError(msg)
        for name in ('angle_min', 'angle_increment', 'range_min', 'range_max'):
            v = getattr(self, name)
            if not math.isfinite(v):
                msg = f'scan field {name!r} must be finite, got {v!r}'
                raise ScanError(msg)
        if self.angle_increment == 0.0:
            msg = 'scan field \'angle_increment\' must not be 0'
            raise ScanError(msg)
        if not (0.0 <= self.range_min < self.range_max):
            msg = (f'scan range limits must satisfy 0 <= range_min < range_max, got '
                   f'{self.range_min!r}, {self.range_max!r}')
            raise ScanError(msg)

    def mirrored(self) -> Scan:
        """The same beams seen from the frame turned over (a scanner mounted upside down,
        z axis down: a beam at angle a in its frame is at -a in the upright one)."""
        return replace(self, angle_min=-self.angle_min, angle_increment=-self.angle_increment)

    @property
    def angles(self) -> np.ndarray:
        return self.angle_min + self.angle_increment * np.arange(len(self.ranges))

    @property
    def angle_max(self) -> float:
        return self.angle_min + self.angle_increment * (len(self.ranges) - 1)

    def valid_mask(self) -> np.ndarray:
        """Finite ranges within [range_min, range_max] (hits)."""
        r = np.asarray(self.ranges, dtype=np.float64)
        with np.errstate(invalid='ignore'):
            return np.isfinite(r) & (r >= self.range_min) & (r <= self.range_max)

    def no_return_mask(self) -> np.ndarray:
        """Beams that saw nothing within range_max (+inf, or finite beyond range_max)."""
        r = np.asarray(self.ranges, dtype=np.float64)
        with np.errstate(invalid='ignore'):
            return (r == np.inf) | (np.isfinite(r) & (r > self.range_max))
