"""Per-particle log-odds maps that share unchanged patches (copy on write).

The grid is cut into ``patch`` x ``patch`` cell blocks. Each particle holds a table of patch
ids; a patch is stored once however many particles refer to it, with a reference count.
Resampling copies tables (a few bytes per patch), never cells. Writing into a patch that other
particles also hold first copies that one patch. A patch no particle has written reads as the
prior (``l0``) and costs nothing. Memory therefore grows with what the particles' maps do NOT
share: roughly the patches each particle has changed since its lineage split.
"""
from __future__ import annotations

import numpy as np

from prior_slam.core.grid import GridSpec
from prior_slam.core.ism import apply_update, grown_spec
from prior_slam.errors import ConfigError


class PatchedGrids:
    """``count`` log-odds grids over one GridSpec, stored as shared, copy-on-write patches."""

    def __init__(self, spec: GridSpec, count: int, l0: np.ndarray | None = None,
                 patch: int = 32, update_rule: str = 'bayes', clamp: float = 10.0) -> None:
        if patch < 4:
            msg = f'patch size must be at least 4 cells, got {patch}'
            raise ConfigError(msg)
        if spec.width % patch or spec.height % patch:
            spec, _, _ = grown_spec(spec, 0, spec.height - 1, 0, spec.width - 1, patch)
            if l0 is not None:
                pad = np.zeros(spec.shape)
                pad[:l0.shape[0], :l0.shape[1]] = l0
                l0 = pad
        self.spec = spec
        self.patch = int(patch)
        self.update_rule = update_rule
        self.clamp = float(clamp)
        self.l0 = np.zeros(spec.shape) if l0 is None else np.asarray(l0, dtype=np.float64)
        ph, pw = spec.height // patch, spec.width // patch
        self.tables = np.full((count, ph, pw), -1, dtype=np.int32)
        self._data: list[np.ndarray | None] = []     # patch id -> (patch, patch) float32
        self._refs = np.zeros(0, dtype=np.int64)
        self._free: list[int] = []
        self.copies = 0                              # patches copied on write so far

    @property
    def count(self) -> int:
        return self.tables.shape[0]

    # -- storage -------------------------------------------------------------------------------
    def _new_patch(self, data: np.ndarray) -> int:
        if self._free:
            pid = self._free.pop()
            self._data[pid] = data
        else:
            pid = len(self._data)
            self._data.append(data)
            if pid >= len(self._refs):
                self._refs = np.concatenate([self._refs, np.zeros(max(16, len(self._refs)),
                                                                  dtype=np.int64)])
        self._refs[pid] = 1
        return pid

    def _l0_patch(self, pr: int, pc: int) -> np.ndarray:
        p = self.patch
        return self.l0[pr * p:(pr + 1) * p, pc * p:(pc + 1) * p].astype(np.float32)

    def patch_bytes(self) -> int:
        """Bytes held by stored patches (the per-particle map memory)."""
        return sum(d.nbytes for d in self._data if d is not None) + self.tables.nbytes

    def stored_patches(self) -> int:
        return sum(1 for d in self._data if d is not None)

    def full_copy_bytes(self) -> int:
        """What one dense float32 map per particle would take."""
        return self.count * self.spec.width * self.spec.height * 4

    # -- growth and resampling -----------------------------------------------------------------
    def ensure_cells(self, row_min: int, row_max: int, col_min: int, col_max: int,
                     l0: np.ndarray | None = None) -> bool:
        s = self.spec
        if row_min >= 0 and col_min >= 0 and row_max < s.height and col_max < s.width:
            return False
        new, dr, dc = grown_spec(s, row_min, row_max, col_min, col_max, self.patch)
        tables = np.full((self.count, new.height // self.patch, new.width // self.patch), -1,
                         dtype=np.int32)
        pr, pc = dr // self.patch, dc // self.patch
        tables[:, pr:pr + self.tables.shape[1], pc:pc + self.tables.shape[2]] = self.tables
        if l0 is None:
            l0 = np.zeros(new.shape)
            l0[dr:dr + s.height, dc:dc + s.width] = self.l0
        self.tables, self.l0, self.spec = tables, l0, new
        return True

    def resample(self, indexes: np.ndarray) -> None:
        """Particle i becomes a copy of particle indexes[i] (tables only; patches shared)."""
        self.tables = self.tables[np.asarray(indexes)]
        refs = np.bincount(self.tables[self.tables >= 0].ravel(), minlength=len(self._refs))
        for pid in np.flatnonzero((refs == 0) & (self._refs > 0)):
            self._data[pid] = None
            self._free.append(int(pid))
        self._refs = refs.astype(np.int64)

    # -- reading and writing -------------------------------------------------------------------
    def window(self, j: int, r0: int, r1: int, c0: int, c1: int) -> np.ndarray:
        """Particle ``j``'s log-odds over rows r0:r1, cols c0:c1 (clipped to the grid)."""
        p = self.patch
        r0, c0 = max(r0, 0), max(c0, 0)
        r1, c1 = min(r1, self.spec.height), min(c1, self.spec.width)
        out = self.l0[r0:r1, c0:c1].astype(np.float32)
        table = self.tables[j]
        for pr in range(r0 // p, (r1 - 1) // p + 1):
            for pc in range(c0 // p, (c1 - 1) // p + 1):
                pid = table[pr, pc]
                if pid < 0:
                    continue
                a0, a1 = max(pr * p, r0), min((pr + 1) * p, r1)
                b0, b1 = max(pc * p, c0), min((pc + 1) * p, c1)
                out[a0 - r0:a1 - r0, b0 - c0:b1 - c0] = \
                    self._data[pid][a0 - pr * p:a1 - pr * p, b0 - pc * p:b1 - pc * p]
        return out

    def dense(self, j: int) -> np.ndarray:
        """Particle ``j``'s whole log-odds grid (float64)."""
        return self.window(j, 0, self.spec.height, 0, self.spec.width).astype(np.float64)

    def update(self, j: int, rows: np.ndarray, cols: np.ndarray, delta: np.ndarray) -> None:
        """Apply ISM log-odds ``delta`` to particle ``j``'s cells (copying shared patches)."""
        p = self.patch
        key = (rows // p) * self.tables.shape[2] + cols // p
        order = np.argsort(key, kind='stable')
        key, rows, cols, delta = key[order], rows[order], cols[order], delta[order]
        bounds = np.flatnonzero(np.diff(key)) + 1
        starts = np.concatenate([[0], bounds])
        ends = np.concatenate([bounds, [len(key)]])
        table = self.tables[j]
        for a, b in zip(starts, ends):
            pr, pc = int(rows[a]) // p, int(cols[a]) // p
            pid = int(table[pr, pc])
            if pid < 0:
                pid = self._new_patch(self._l0_patch(pr, pc))
                table[pr, pc] = pid
            elif self._refs[pid] > 1:
                self._refs[pid] -= 1
                pid = self._new_patch(self._data[pid].copy())
                table[pr, pc] = pid
                self.copies += 1
            data = self._data[pid]
            lr, lc = rows[a:b] - pr * p, cols[a:b] - pc * p
            l0 = self.l0[rows[a:b], cols[a:b]]
            data[lr, lc] = apply_update(data[lr, lc].astype(np.float64), l0, delta[a:b],
                                        self.update_rule, self.clamp)
