"""Per-particle log-odds maps and distance fields that share unchanged patches (copy on write).

The grid is cut into ``patch`` x ``patch`` cell blocks. Each particle holds a table of patch
ids; a patch is stored once however many particles refer to it, with a reference count.
Resampling copies tables (a few bytes per patch), never cells. Writing into a patch that other
particles also hold first copies that one patch. A patch no particle has written reads as the
prior (``l0``) and costs nothing. Memory therefore grows with what the particles' maps do NOT
share: roughly the patches each particle has changed since its lineage split.

Every particle also has its own likelihood field (distance to its nearest matching obstacle),
stored the same way (:class:`PatchedField`). It is refreshed incrementally: only the field
patches within the distance cap of a cell whose matching occupancy flipped in that particle's
map are recomputed, all of them in one OpenCV call over a mosaic of patch blocks. Lookups read
every particle's own field in one vectorised gather, so scan matching and weighting cost about
what they cost on one shared field.

All patches live in one array per kind (a pool), so reads and writes over many particles are
single numpy gathers and scatters rather than loops over patches.
"""
from __future__ import annotations

import math

import numpy as np

from prior_slam.core.grid import GridSpec
from prior_slam.core.ism import apply_update, grown_spec
from prior_slam.core.measurement import cell_distances, distance_transform, exact_metres
from prior_slam.errors import ConfigError


# cells update_many applies in one pass (its index arrays take ~50 bytes a cell)
UPDATE_BATCH = 1 << 20


class _Pool:
    """Reference-counted (capacity, p, p) float32 patch storage."""

    def __init__(self, patch: int) -> None:
        self.patch = patch
        self.data = np.zeros((16, patch, patch), dtype=np.float32)
        self.refs = np.zeros(16, dtype=np.int64)
        self._free: list[int] = list(range(15, -1, -1))

    def alloc(self, k: int) -> np.ndarray:
        """``k`` fresh ids, each with reference count 1 (contents undefined)."""
        if k > len(self._free):
            old = len(self.refs)
            new = max(2 * old, old + k)
            data = np.empty((new, self.patch, self.patch), dtype=np.float32)
            data[:old] = self.data
            self.data = data
            self.refs = np.concatenate([self.refs, np.zeros(new - old, dtype=np.int64)])
            self._free.extend(range(new - 1, old - 1, -1))
        ids = np.array(self._free[len(self._free) - k:][::-1], dtype=np.int64)
        del self._free[len(self._free) - k:]
        self.refs[ids] = 1
        return ids

    def recount(self, tables: np.ndarray, held: np.ndarray | None = None) -> None:
        """Reference counts from the tables (and one for each of ``held``); ids nothing
        holds any more are freed."""
        ids = tables[tables >= 0].ravel()
        if held is not None and held.size:
            ids = np.concatenate([ids, held.ravel()])
        refs = np.bincount(ids, minlength=len(self.refs))
        freed = np.flatnonzero((refs == 0) & (self.refs > 0))
        self._free.extend(int(i) for i in freed)
        self.refs = refs.astype(np.int64)

    def release(self, ids: np.ndarray) -> None:
        """Drop one reference of each of ``ids`` (repeats allowed); free what reaches 0."""
        np.subtract.at(self.refs, ids, 1)
        gone = np.unique(ids[self.refs[ids] == 0])
        self._free.extend(int(i) for i in gone)

    def live(self) -> int:
        return int(np.count_nonzero(self.refs))


def _divmod(v: np.ndarray, p: int) -> tuple[np.ndarray, np.ndarray]:
    """(v // p, v % p) elementwise; a shift and a mask when ``p`` is a power of two (numpy's
    integer division and remainder are several times slower, and np.divmod far slower)."""
    if p & (p - 1) == 0:
        return v >> (p.bit_length() - 1), v & (p - 1)
    q = v // p
    return q, v - q * p


def _div(v: np.ndarray, p: int) -> np.ndarray:
    """v // p elementwise (a shift when ``p`` is a power of two)."""
    return v >> (p.bit_length() - 1) if p & (p - 1) == 0 else v // p


def _mix64(v: np.ndarray) -> np.ndarray:
    """A 64-bit hash of each uint64 (splitmix64's finaliser)."""
    with np.errstate(over='ignore'):
        v = (v + np.uint64(0x9E3779B97F4A7C15)) & np.uint64(0xFFFFFFFFFFFFFFFF)
        v = (v ^ (v >> np.uint64(30))) * np.uint64(0xBF58476D1CE4E5B9)
        v = (v ^ (v >> np.uint64(27))) * np.uint64(0x94D049BB133111EB)
        return v ^ (v >> np.uint64(31))


def _unique_keys(keys: np.ndarray, size: int) -> np.ndarray:
    """Sorted distinct values of non-negative ``keys`` below ``size`` (a counting pass)."""
    return np.flatnonzero(np.bincount(keys, minlength=size))


def _blocks(dense: np.ndarray, p: int) -> np.ndarray:
    """(rows/p, cols/p, p, p) view of a dense grid cut into patches."""
    h, w = dense.shape
    return dense.reshape(h // p, p, w // p, p).transpose(0, 2, 1, 3)


def _assemble(table: np.ndarray, data: np.ndarray, base: np.ndarray, p: int) -> np.ndarray:
    """One particle's dense grid from its patch ``table`` (``base`` where unwritten)."""
    blocks = np.where((table >= 0)[:, :, None, None], data[np.maximum(table, 0)],
                      _blocks(base, p))
    return blocks.transpose(0, 2, 1, 3).reshape(base.shape)


def _gather(tables: np.ndarray, pool: _Pool, base: np.ndarray, layers: np.ndarray,
            r: np.ndarray, c: np.ndarray) -> np.ndarray:
    """Values at cells (r, c) of particles ``layers`` (broadcast); ``base`` where unwritten."""
    p = pool.patch
    pr, rr = _divmod(r, p)
    pc, cc = _divmod(c, p)
    pid = tables[layers, pr, pc]
    vals = pool.data[np.maximum(pid, 0), rr, cc]
    own = pid >= 0
    if not own.all():
        vals = np.where(own, vals, base[r, c])
    return vals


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
        self._l0f = self.l0.astype(np.float32)
        ph, pw = spec.height // patch, spec.width // patch
        self.tables = np.full((count, ph, pw), -1, dtype=np.int64)
        self._pool = _Pool(self.patch)
        # matching occupancy of every stored patch (same ids), kept beside the log-odds so
        # field refreshes read bytes, not floats
        self._occ = np.zeros((len(self._pool.refs), patch, patch), dtype=bool)
        self.threshold = 0.0
        self.copies = 0                              # patches copied on write so far
        self.update_batch = UPDATE_BATCH             # cells applied at once by update_many

    @property
    def count(self) -> int:
        return self.tables.shape[0]

    @property
    def l0(self) -> np.ndarray:
        return self._l0

    @l0.setter
    def l0(self, value: np.ndarray) -> None:
        self._l0 = np.asarray(value, dtype=np.float64)
        self._l0f = self._l0.astype(np.float32)
        self._l0_occ = self._l0f > 0.0      # an unobserved cell holds a scan if a prior wall

    # -- memory --------------------------------------------------------------------------------
    def patch_bytes(self) -> int:
        """Bytes held by stored patches (the per-particle map memory)."""
        return self.stored_patches() * self.patch * self.patch * 4 + self.tables.nbytes

    def stored_patches(self) -> int:
        return self._pool.live()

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
        self.tables = _grow_tables(self.tables, new, dr, dc, self.patch)
        if l0 is None:
            l0 = np.zeros(new.shape)
            l0[dr:dr + s.height, dc:dc + s.width] = self.l0
        self.l0, self.spec = l0, new
        return True

    def resample(self, indexes: np.ndarray) -> None:
        """Particle i becomes a copy of particle indexes[i] (tables only; patches shared)."""
        self.tables = self.tables[np.asarray(indexes)]
        self._pool.recount(self.tables)

    # -- reading -------------------------------------------------------------------------------
    def values(self, layers: np.ndarray, rows: np.ndarray, cols: np.ndarray) -> np.ndarray:
        """float32 log-odds of particles ``layers`` at cells (rows, cols), inside the grid."""
        return _gather(self.tables, self._pool, self._l0f, layers, rows, cols)

    def window(self, j: int, r0: int, r1: int, c0: int, c1: int) -> np.ndarray:
        """Particle ``j``'s log-odds over rows r0:r1, cols c0:c1 (clipped to the grid)."""
        r0, c0 = max(r0, 0), max(c0, 0)
        r1, c1 = min(r1, self.spec.height), min(c1, self.spec.width)
        rr = np.arange(r0, r1)[:, None]
        cc = np.arange(c0, c1)[None, :]
        return self.values(np.int64(j), rr, cc)

    def dense(self, j: int) -> np.ndarray:
        """Particle ``j``'s whole log-odds grid (float64)."""
        return _assemble(self.tables[j], self._pool.data, self._l0f,
                         self.patch).astype(np.float64)

    def occupancy(self, j: int) -> np.ndarray:
        """Particle ``j``'s matching occupancy over the whole grid (see occupied_blocks)."""
        return _assemble(self.tables[j], self._occ, self._l0_occ, self.patch)

    def occupied_blocks(self, layers: np.ndarray, prs: np.ndarray, pcs: np.ndarray,
                        margin: int) -> np.ndarray:
        """Matching occupancy (K, p + 2m, p + 2m) around patches (prs, pcs) of ``layers``.

        A cell holds a scan when the particle observed it above ``threshold`` (as given to
        :meth:`update_many`), or never observed it and the prior calls it a wall (l0 > 0).
        Cells outside the grid are free.
        """
        p, m = self.patch, margin
        ph, pw = self.tables.shape[1:]
        k = len(prs)
        out = np.zeros((k, p + 2 * m, p + 2 * m), dtype=bool)
        base = _blocks(self._l0_occ, p)
        # (offset in patches, source rows/cols inside that patch, destination rows/cols)
        parts = ((-1, slice(p - m, p), slice(0, m)), (0, slice(0, p), slice(m, m + p)),
                 (1, slice(0, m), slice(m + p, p + 2 * m)))
        for dr, src_r, dst_r in parts:
            nr = prs + dr
            for dc, src_c, dst_c in parts:
                nc = pcs + dc
                ok = (nr >= 0) & (nr < ph) & (nc >= 0) & (nc < pw)
                if not ok.any():
                    continue
                sel = np.flatnonzero(ok)
                r, c = nr[sel], nc[sel]
                pid = self.tables[layers[sel], r, c]
                own = pid >= 0                   # written patches, the rest read the prior
                if own.all():
                    out[sel, dst_r, dst_c] = self._occ[pid, src_r, src_c]
                    continue
                o = np.flatnonzero(own)
                u = np.flatnonzero(~own)
                out[sel[o], dst_r, dst_c] = self._occ[pid[o], src_r, src_c]
                out[sel[u], dst_r, dst_c] = base[r[u], c[u], src_r, src_c]
        return out

    # -- writing -------------------------------------------------------------------------------
    def update(self, j: int, rows: np.ndarray, cols: np.ndarray, delta: np.ndarray) -> None:
        """Apply ISM log-odds ``delta`` to particle ``j``'s cells (copying shared patches)."""
        self.update_many(np.full(len(rows), j, dtype=np.int64), rows, cols, delta)

    def update_many(self, layers: np.ndarray, rows: np.ndarray, cols: np.ndarray,
                    delta: np.ndarray, threshold: float | None = None
                    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray] | None:
        """Apply ``delta`` at (layers, rows, cols); no cell may repeat within one particle.

        Shared patches are copied first (unwritten ones start from l0). With ``threshold``,
        returns the (layers, rows, cols) whose matching occupancy (see
        :meth:`occupied_blocks`) flipped, and for each whether the cell holds a scan now.
        """
        if len(rows) == 0:
            return None if threshold is None else (rows, rows, rows, rows.astype(bool))
        layers = np.asarray(layers, dtype=np.int64)
        rows = np.asarray(rows, dtype=np.int64)
        cols = np.asarray(cols, dtype=np.int64)
        delta = np.asarray(delta)
        n, step = len(rows), self.update_batch
        if n <= step:
            return self._update_batch(layers, rows, cols, delta, threshold)
        # The per-cell index arrays cost tens of bytes a cell: a scan observed by every
        # particle at long range is tens of millions of cells, so it is applied in slices.
        # A slice sees the patches the ones before it copied (now its particle's own), so
        # the maps are the same as in one pass.
        parts = [self._update_batch(layers[i:i + step], rows[i:i + step], cols[i:i + step],
                                    delta[i:i + step], threshold) for i in range(0, n, step)]
        if threshold is None:
            return None
        return tuple(np.concatenate(a) for a in zip(*parts, strict=True))

    def _update_batch(self, layers: np.ndarray, rows: np.ndarray, cols: np.ndarray,
                      delta: np.ndarray, threshold: float | None
                      ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray] | None:
        p = self.patch
        ph, pw = self.tables.shape[1:]
        prow, rrow = _divmod(rows, p)
        pcol, rcol = _divmod(cols, p)
        key = layers * (ph * pw) + prow * pw + pcol
        ukey = _unique_keys(key, self.tables.size)
        flat = self.tables.reshape(-1)
        pid = flat[ukey]
        pool = self._pool
        shared = pid >= 0
        shared[shared] = pool.refs[pid[shared]] > 1
        fresh = pid < 0
        need = shared | fresh
        if need.any():
            new = pool.alloc(int(need.sum()))
            src = pid[need]
            kpos = ukey[need] % (ph * pw)
            block = np.where((src >= 0)[:, None, None], pool.data[np.maximum(src, 0)],
                             _blocks(self._l0f, p)[kpos // pw, kpos % pw])
            pool.data[new] = block
            if len(self._occ) < len(pool.refs):
                occ = np.zeros((len(pool.refs), p, p), dtype=bool)
                occ[:len(self._occ)] = self._occ
                self._occ = occ
            self._occ[new] = np.where((src >= 0)[:, None, None],
                                      self._occ[np.maximum(src, 0)],
                                      _blocks(self._l0_occ, p)[kpos // pw, kpos % pw])
            old = src[src >= 0]
            if old.size:
                pool.release(old)
                self.copies += int(old.size)
            flat[ukey[need]] = new
        # one flat index per cell into the pools (and, for the literal rule, into the prior)
        at = flat[key] * (p * p) + rrow * p + rcol
        data = pool.data.reshape(-1)
        before = data[at]
        if self.update_rule == 'bayes':      # l0 enters only the literal rule
            after = np.clip(before + delta.astype(np.float32), -self.clamp, self.clamp)
        else:
            grid_at = rows * self.spec.width + cols
            after = apply_update(before.astype(np.float64), self._l0.reshape(-1)[grid_at],
                                 delta, self.update_rule, self.clamp).astype(np.float32)
        data[at] = after
        thr = self.threshold if threshold is None else float(threshold)
        self.threshold = thr
        # every cell written here is observed: it holds a scan above the threshold (a wall
        # hit once and missed once, back at exactly l0, still does)
        occ = self._occ.reshape(-1)
        was = occ[at]
        now = after > thr
        occ[at] = now
        if threshold is None:
            return None
        flip = was != now
        return layers[flip], rows[flip], cols[flip], now[flip]


def _grow_tables(tables: np.ndarray, new: GridSpec, dr: int, dc: int, p: int) -> np.ndarray:
    out = np.full((tables.shape[0], new.height // p, new.width // p), -1, dtype=np.int64)
    pr, pc = dr // p, dc // p
    out[:, pr:pr + tables.shape[1], pc:pc + tables.shape[2]] = tables
    return out


class PatchedField:
    """Each particle's capped distance field over the grids' lattice, copy-on-write patches.

    Unwritten patches read ``base``: the field of the prior's walls (l0 > 0), the same for
    every particle. :meth:`refresh` recomputes exactly the patches a set of occupancy flips
    can reach; :meth:`corners` serves the bilinear lookups of core/measurement.py.
    """

    def __init__(self, grids: PatchedGrids, max_dist: float, threshold: float) -> None:
        self.grids = grids
        self.max_dist = float(max_dist)
        self.threshold = float(threshold)
        grids.threshold = self.threshold     # the occupancy its patches keep
        self.patch = grids.patch
        self.spec = grids.spec
        # a centre cell's capped distance only depends on cells within the cap, so a block
        # needs a margin of the cap in cells (the tolerance keeps 0.5 / 0.05 at 10)
        self.margin = max(1, int(math.ceil(self.max_dist / grids.spec.resolution - 1e-9)))
        if self.margin > self.patch:
            msg = (f'likelihood_max_dist {max_dist} m spans {self.margin} cells, more than the '
                   f'patch size {self.patch}: raise patch_size')
            raise ConfigError(msg)
        self.tables = np.full(grids.tables.shape, -1, dtype=np.int64)
        self._pool = _Pool(self.patch)
        self._base_ids = np.zeros((0, 0), dtype=np.int64)
        self._base_from_prior()
        self.recomputed = 0                  # field patches refreshed so far
        self.distinct = 0                    # of them, distinct blocks transformed

    def _base_from_prior(self) -> None:
        base = distance_transform(self.grids.l0 > 0.0, self.spec.resolution, self.max_dist)
        # The base is kept only as patches in the pool (held for good, not counted as
        # stored), so a lookup reads every particle's field, written or not, from one array,
        # and no second copy of a grid-sized field is held beside them.
        if self._base_ids.size:
            self._pool.release(self._base_ids.ravel())
        p = self.patch
        ph, pw = base.shape[0] // p, base.shape[1] // p
        ids = self._pool.alloc(ph * pw)
        self._pool.data[ids] = _blocks(base, p).reshape(-1, p, p)
        self._base_ids = ids.reshape(ph, pw)

    @property
    def base(self) -> np.ndarray:
        """The prior's field over the whole grid (float32), read from its patches."""
        return self._tiled(self._base_ids)

    def _tiled(self, ids: np.ndarray) -> np.ndarray:
        """The dense grid of the pool patches ``ids`` (one per patch of the grid)."""
        return self._pool.data[ids].transpose(0, 2, 1, 3).reshape(self.spec.shape)

    @property
    def shape(self) -> tuple[int, int]:
        return self.spec.shape

    def follow_growth(self) -> None:
        """Match the grids after they grew (same lattice, shifted by whole patches)."""
        g = self.grids.spec
        if g == self.spec:
            return
        res = g.resolution
        dr = int(round((self.spec.origin_y - g.origin_y) / res))
        dc = int(round((self.spec.origin_x - g.origin_x) / res))
        oh, ow = self.tables.shape[1], self.tables.shape[2]    # old extent, in patches
        self.tables = _grow_tables(self.tables, g, dr, dc, self.patch)
        self.spec = g
        self._base_from_prior()
        # The new patches around the old extent read the prior's field, but they lie within
        # the cap of obstacles the particles mapped near the old edge: transform that ring
        # (one patch wide, as the cap is at most a patch) for every particle.
        p = self.patch
        ph, pw = self.tables.shape[1:]
        pr0, pc0 = dr // p, dc // p
        rr, cc = np.mgrid[max(pr0 - 1, 0):min(pr0 + oh + 1, ph),
                          max(pc0 - 1, 0):min(pc0 + ow + 1, pw)]
        ring = ~((rr >= pr0) & (rr < pr0 + oh) & (cc >= pc0) & (cc < pc0 + ow))
        pos = (rr * pw + cc)[ring]
        if pos.size:
            lay = np.arange(self.tables.shape[0], dtype=np.int64)[:, None] * (ph * pw)
            self._transform(np.sort((lay + pos[None, :]).ravel()))

    def resample(self, indexes: np.ndarray) -> None:
        self.tables = self.tables[np.asarray(indexes)]
        self._pool.recount(self.tables, self._base_ids)

    def stored_patches(self) -> int:
        return self._pool.live() - self._base_ids.size

    def patch_bytes(self) -> int:
        """Bytes held by stored field patches and the tables."""
        return self.stored_patches() * self.patch * self.patch * 4 + self.tables.nbytes

    def refresh(self, layers: np.ndarray, rows: np.ndarray, cols: np.ndarray,
                now: np.ndarray | None = None) -> None:
        """Bring the fields up to date after the cells (layers, rows, cols) flipped.

        ``now`` says, per flip, whether the cell now holds a scan. A patch within the cap of a
        cell that stopped holding one (or of any flip, without ``now``) is transformed again
        from its particle's occupancy. A patch only cells that started holding one can reach
        keeps its distances and takes, cell by cell, the distance to each new obstacle when
        that is smaller: obstacles only added can only bring distances down, and the nearest
        one decides, so both ways give the same exact field.
        """
        self.follow_growth()
        if len(rows) == 0:
            return
        p, m = self.patch, self.margin
        ph, pw = self.tables.shape[1:]
        # the patches each flip's cap square touches (m <= p: at most 3 x 3 of them, and
        # steps of m reach each one)
        keys = np.empty((9, len(rows)), dtype=np.int64)
        for i, (dr, dc) in enumerate((a, b) for a in (-m, 0, m) for b in (-m, 0, m)):
            pr = np.clip(_div(rows + dr, p), 0, ph - 1)
            pc = np.clip(_div(cols + dc, p), 0, pw - 1)
            keys[i] = layers * (ph * pw) + pr * pw + pc
        if now is None:
            self._transform(_unique_keys(keys.ravel(), self.tables.size))
            return
        now = np.asarray(now, dtype=bool)
        full = _unique_keys(keys[:, ~now].ravel(), self.tables.size)
        self._transform(full)
        added = _unique_keys(keys[:, now].ravel(), self.tables.size)
        added = added[~np.isin(added, full, assume_unique=True)]
        self._lower(added, layers[now], rows[now], cols[now])

    def _transform(self, ukey: np.ndarray) -> None:
        """Recompute the field patches ``ukey`` (layer * patches + patch) from occupancy."""
        if ukey.size == 0:
            return
        p, m = self.patch, self.margin
        ph, pw = self.tables.shape[1:]
        lay = ukey // (ph * pw)
        pos = ukey % (ph * pw)
        prs, pcs = pos // pw, pos % pw
        occ = self.grids.occupied_blocks(lay, prs, pcs, m)
        k, side = occ.shape[0], occ.shape[1]
        # particles' maps mostly agree cell for cell: transform each distinct block once
        packed = np.ascontiguousarray(np.packbits(occ.reshape(k, -1), axis=1))
        _, first, inverse, counts = np.unique(packed.view(f'V{packed.shape[1]}').ravel(),
                                              return_index=True, return_inverse=True,
                                              return_counts=True)
        u = len(first)
        centres = np.full((u, p, p), np.float32(self.max_dist), dtype=np.float32)
        blocks = occ[first]
        busy = np.flatnonzero(blocks.any(axis=(1, 2)))   # an empty block's field is the cap
        if busy.size:
            # one transform over the blocks stacked; a block's centre is more than the cap
            # away from any other block, so they cannot see each other; only the centres are
            # kept, so only they are made exact (elementwise, the same as on the whole)
            raw = cell_distances(blocks[busy].reshape(busy.size * side, side))
            centres[busy] = exact_metres(
                np.ascontiguousarray(raw.reshape(busy.size, side, side)[:, m:m + p, m:m + p]),
                self.spec.resolution, self.max_dist)
        flat = self.tables.reshape(-1)
        old = flat[ukey]
        held = old >= 0
        if held.any():
            self._pool.release(old[held])
        ids = self._pool.alloc(u)
        self._pool.data[ids] = centres
        self._pool.refs[ids] = counts
        flat[ukey] = ids[inverse.ravel()]
        self.distinct += u
        self.recomputed += k

    def _disc(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(dr, dc, distance) of the cells closer than the cap to a cell, distances exactly
        as the transform makes them (so a lowered cell equals a transformed one bit for bit)."""
        m = self.margin
        dr, dc = np.mgrid[-m:m + 1, -m:m + 1]
        d = exact_metres(np.sqrt((dr * dr + dc * dc).astype(np.float32)).ravel(),
                         self.spec.resolution, self.max_dist)
        near = d < np.float32(self.max_dist)
        return dr.ravel()[near], dc.ravel()[near], d[near]

    def _lower(self, ukey: np.ndarray, layers: np.ndarray, rows: np.ndarray,
               cols: np.ndarray) -> None:
        """Lower the field patches ``ukey`` to the distance to the new obstacles (layers,
        rows, cols) wherever that is smaller; each patch is copied first (copy on write).

        Particles' maps mostly agree: patches that start from the same stored patch at the
        same place and gain obstacles in the same cells end the same, so each such group is
        lowered once and shared (as the transform shares equal occupancy blocks)."""
        if ukey.size == 0:
            return
        p, m = self.patch, self.margin
        ph, pw = self.tables.shape[1:]
        npp = ph * pw
        h, w = self.spec.shape
        flat = self.tables.reshape(-1)
        old = flat[ukey]
        pos = ukey % npp
        src = np.where(old >= 0, old, self._base_ids.reshape(-1)[pos])
        slot = np.full(self.tables.size, -1, dtype=np.int64)
        slot[ukey] = np.arange(len(ukey))
        # the patches each new obstacle reaches (its cap square spans at most 3 x 3)
        pair_k, pair_f = [], []
        for dr in (-m, 0, m):
            for dc in (-m, 0, m):
                pr, pc = _div(rows + dr, p), _div(cols + dc, p)
                inside = (pr >= 0) & (pr < ph) & (pc >= 0) & (pc < pw)
                k = np.where(inside, slot[layers * npp + np.clip(pr, 0, ph - 1) * pw
                                          + np.clip(pc, 0, pw - 1)], -1)
                sel = np.flatnonzero(k >= 0)
                pair_k.append(k[sel])
                pair_f.append(sel)
        pk, pf = np.concatenate(pair_k), np.concatenate(pair_f)
        pair = np.unique(pk * len(rows) + pf)
        pk, pf = pair // len(rows), pair % len(rows)
        # a patch's signature: its source patch and place, and the cells of the obstacles
        # that reach it (summed 64-bit hashes of the cell indexes: a collision is ~2^-64)
        cell_hash = _mix64((rows * w + cols).astype(np.uint64))
        sums = np.zeros(len(ukey), dtype=np.uint64)
        np.add.at(sums, pk, cell_hash[pf])
        counts = np.bincount(pk, minlength=len(ukey))
        sig = np.column_stack([src, pos, sums.view(np.int64), counts])
        _, first, group = np.unique(sig, axis=0, return_index=True, return_inverse=True)
        group = group.ravel()
        ids = self._pool.alloc(len(first))
        data = self._pool.data
        data[ids] = data[src[first]]
        lead = np.zeros(len(ukey), dtype=bool)
        lead[first] = True
        # stamp only the obstacles that reach a group's first patch, only into such patches
        need = np.unique(pf[lead[pk]])
        dr, dc, dist = self._disc()
        r = (rows[need][:, None] + dr[None, :]).ravel()
        c = (cols[need][:, None] + dc[None, :]).ravel()
        val = np.broadcast_to(dist[None, :], (len(need), len(dist))).ravel()
        lay = np.repeat(layers[need], len(dist))
        inside = (r >= 0) & (r < h) & (c >= 0) & (c < w)
        if not inside.all():
            r, c, val, lay = r[inside], c[inside], val[inside], lay[inside]
        pr, rr = _divmod(r, p)
        pc, cc = _divmod(c, p)
        k = slot[lay * npp + pr * pw + pc]
        ok = k >= 0                         # cells in transformed patches are already exact
        ok[ok] = lead[k[ok]]
        tgt = ids[group[k[ok]]]
        np.minimum.at(data.reshape(-1), tgt * (p * p) + rr[ok] * p + cc[ok], val[ok])
        held = old >= 0
        if held.any():
            self._pool.release(old[held])
        self._pool.refs[ids] = np.bincount(group, minlength=len(first))
        flat[ukey] = ids[group]
        self.distinct += len(first)
        self.recomputed += len(ukey)

    def corners(self, layers: np.ndarray | None, r0: np.ndarray, c0: np.ndarray
                ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Field at the four cell centres (r0, c0), (r0, c0+1), (r0+1, c0), (r0+1, c0+1)."""
        if layers is None:
            raise ConfigError('a per-particle field is read with one layer per point row')
        lay = np.asarray(layers, dtype=np.int64)[:, None]
        p = self.patch
        pp = p * p
        data = self._pool.data.reshape(-1)
        pr, rr = _divmod(r0, p)
        pc, cc = _divmod(c0, p)
        pid = self.tables[lay, pr, pc]
        pid = np.where(pid >= 0, pid, self._base_ids[pr, pc])
        at = pid * pp + rr * p + cc
        # a 2 x 2 block inside one patch (all but its last row and column) is read there;
        # only blocks straddling patches look up their other corners' patches
        edge = (rr == p - 1) | (cc == p - 1)
        a01, a10, a11 = at + 1, at + p, at + (p + 1)
        if edge.any():
            lay_e = np.broadcast_to(lay, r0.shape)[edge]
            r, c = r0[edge], c0[edge]
            a01[edge] = self._flat_index(lay_e, r, c + 1)
            a10[edge] = self._flat_index(lay_e, r + 1, c)
            a11[edge] = self._flat_index(lay_e, r + 1, c + 1)
        return data[at], data[a01], data[a10], data[a11]

    def _flat_index(self, lay: np.ndarray, r: np.ndarray, c: np.ndarray) -> np.ndarray:
        """Index into the flat pool of cell (r, c) of particles ``lay`` (base if unwritten)."""
        p = self.patch
        pr, rr = _divmod(r, p)
        pc, cc = _divmod(c, p)
        pid = self.tables[lay, pr, pc]
        pid = np.where(pid >= 0, pid, self._base_ids[pr, pc])
        return pid * (p * p) + rr * p + cc

    def dense(self, j: int) -> np.ndarray:
        """Particle ``j``'s whole field (float32)."""
        table = self.tables[j]
        return self._tiled(np.where(table >= 0, table, self._base_ids))
