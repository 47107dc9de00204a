"""Map and trajectory evaluation: the library behind ``prior-slam evaluate`` and the experiments.

Maps (nav2 YAML + image, ``.npy`` with a YAML of the same stem beside it, or a run's
``.npz`` snapshot) are scored on the TRUTH's grid. Each map is brought onto that grid by world
coordinates, so maps of other extents, origins, resolutions and yaws compare fairly:

- every map cell centre is placed in the world (origin and yaw of its grid) and dropped into the
  truth cell holding it; a truth cell takes the MAXIMUM occupancy of the map cells that land in
  it (a finer map: "a cell is a wall if any part of it is", as the truth is rasterised, METHOD
  section 7), and is unknown only if all of them are unknown;
- a truth cell that no map cell centre lands in (a coarser map) takes the map cell under its own
  centre (nearest neighbour);
- truth cells outside the map's extent are unknown (p = 0.5).

Truth cells that the truth itself marks unknown (a robot-made reference map's unexplored
outside) are left out of the score: they are neither wall nor free.
"""
from __future__ import annotations

import math
import os
import re
import zipfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from prior_slam.core.grid import GridSpec
from prior_slam.core.metrics import MapScore, f2_score
from prior_slam.core.trajectory_metrics import (RelationsError, TrajectoryError2D,
                                               absolute_trajectory_error, relations_error)
from prior_slam.errors import ConfigError, MapFileError, TrajectoryError
from prior_slam.io.mapio import MapFile, load_map, parse_origin, parse_positive, read_yaml_mapping

UNKNOWN_MODES = ('negative', 'ignore')
POSITIVE_CLASSES = ('occupied', 'free')


@dataclass
class Grid:
    """An occupancy grid placed in the world: P(occupied) bottom row first, and unknown cells."""

    p_occ: np.ndarray               # float64 (h, w); 0.5 where unknown
    unknown: np.ndarray             # bool (h, w)
    spec: GridSpec
    yaw: float = 0.0
    meta: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        if self.p_occ.shape != self.spec.shape or self.unknown.shape != self.spec.shape:
            msg = (f'grid arrays {self.p_occ.shape} / {self.unknown.shape} do not match the '
                   f'grid size {self.spec.shape}')
            raise MapFileError(msg)


@dataclass
class Truth:
    """A true wall grid: occupied cells and cells the truth does not know."""

    occupied: np.ndarray            # bool (h, w)
    unknown: np.ndarray             # bool (h, w)
    spec: GridSpec
    yaw: float = 0.0


# ---------------------------------------------------------------------------------- loading

def _spec_from_yaml(yaml_path: Path, shape: tuple[int, int]) -> tuple[GridSpec, float]:
    src = f'map YAML {str(yaml_path)!r}'
    doc = read_yaml_mapping(yaml_path)
    for key in ('resolution', 'origin'):
        if key not in doc:
            msg = f'{src}: missing field {key!r}'
            raise MapFileError(msg)
    res = parse_positive(doc['resolution'], 'resolution', src)
    ox, oy, oyaw = parse_origin(doc['origin'], src)
    return GridSpec(resolution=res, width=shape[1], height=shape[0], origin_x=ox,
                    origin_y=oy), oyaw


def _load_npy(path: Path) -> np.ndarray:
    if path.is_dir():
        msg = f'map array {str(path)!r} is a directory, not a file'
        raise MapFileError(msg)
    try:
        arr = np.load(path, allow_pickle=False)
    except FileNotFoundError as err:
        msg = f'map array {str(path)!r} does not exist'
        raise MapFileError(msg) from err
    except (OSError, ValueError, EOFError) as err:   # EOFError: an empty file
        msg = f'map array {str(path)!r} cannot be read: {err}'
        raise MapFileError(msg) from err
    if arr.ndim != 2 or arr.size == 0:
        msg = f'map array {str(path)!r} must be a 2-D grid, got shape {arr.shape}'
        raise MapFileError(msg)
    return arr


def _array_to_probability(arr: np.ndarray, source: str) -> tuple[np.ndarray, np.ndarray]:
    """(p_occ, unknown) from a grid array: bool walls, int8 OccupancyGrid data or P(occupied)."""
    if arr.dtype == bool:
        p = arr.astype(np.float64)
        return p, np.zeros(arr.shape, dtype=bool)
    if np.issubdtype(arr.dtype, np.integer):
        values = arr.astype(np.int64)
        if values.min() < -1 or values.max() > 100:
            msg = (f'map array {source}: integer cells must be OccupancyGrid data in -1..100, '
                   f'got {values.min()}..{values.max()}')
            raise MapFileError(msg)
        unknown = values < 0
        p = np.where(unknown, 0.5, values / 100.0)
        return p, unknown
    p = arr.astype(np.float64)
    finite = np.isfinite(p)
    if finite.any() and (p[finite].min() < 0.0 or p[finite].max() > 1.0):
        msg = (f'map array {source}: float cells must be P(occupied) in [0, 1], got '
               f'{p[finite].min():.3g}..{p[finite].max():.3g}')
        raise MapFileError(msg)
    unknown = ~finite | (p == 0.5)
    return np.where(finite, p, 0.5), unknown


def map_file_probability(m: MapFile) -> np.ndarray:
    """P(occupied) of a loaded nav2 map as nav2 reads it, with the YAML's own thresholds: a
    trinary map's occupied cells 1 and free cells 0, a scale map's shade put through its
    thresholds (above occupied_thresh 1, below free_thresh 0, linear between; not rounded to
    nav2's percent), a raw map's value / 100; unknown cells 0.5 (and flagged unknown)."""
    mode = str(m.meta.get('mode', 'trinary'))
    if mode == 'scale':
        occ_th = float(m.meta.get('occupied_thresh', 0.65))
        free_th = float(m.meta.get('free_thresh', 0.196))
        prob = np.clip((m.p_occ - free_th) / (occ_th - free_th), 0.0, 1.0)
    else:
        prob = m.data.astype(np.float64) / 100.0
    return np.where(m.unknown, 0.5, prob)


def load_grid(path: str | os.PathLike[str]) -> Grid:
    """Load a map to score: a nav2 YAML, a ``.npy`` (placed by the YAML of the same stem) or a
    snapshot ``.npz`` (p_occ, resolution, origin_x, origin_y)."""
    p = Path(path)
    suffix = p.suffix.lower()
    if suffix == '.npz':
        return load_snapshot(p)
    if suffix == '.npy':
        arr = _load_npy(p)
        yaml_path = p.with_suffix('.yaml')
        if not yaml_path.is_file():
            msg = (f'map array {str(p)!r} needs a map YAML {yaml_path.name!r} beside it for its '
                   'resolution and origin')
            raise MapFileError(msg)
        spec, yaw = _spec_from_yaml(yaml_path, arr.shape)
        prob, unknown = _array_to_probability(arr, repr(str(p)))
        return Grid(prob, unknown, spec, yaw, {'source': str(p)})
    if suffix not in ('.yaml', '.yml'):
        msg = f'map {str(p)!r} must be a nav2 map YAML, a .npy grid or a .npz snapshot'
        raise MapFileError(msg)
    m = load_map(p)
    mode = str(m.meta.get('mode', 'trinary'))
    prob = map_file_probability(m)
    return Grid(prob, m.unknown.copy(), m.spec, m.origin_yaw, {'source': str(p), 'mode': mode})


def load_truth(path: str | os.PathLike[str], threshold: float = 0.5) -> Truth:
    """Load a true wall grid. A nav2 YAML's walls are nav2's occupied cells (data == 100) and
    its unknown cells stay unknown; an array's walls are True / 100 / P(occupied) > threshold."""
    p = Path(path)
    if p.suffix.lower() not in ('.yaml', '.yml', '.npz', '.npy'):
        msg = (f'truth {str(p)!r} must be a nav2 map YAML, a .npy grid (with a map YAML of the '
               f'same stem beside it) or a .npz snapshot')
        raise MapFileError(msg)
    if p.suffix.lower() in ('.yaml', '.yml'):
        m = load_map(p)
        mode = str(m.meta.get('mode', 'trinary'))
        occupied = m.data == 100 if mode != 'raw' else m.data > 50
        return Truth(occupied & ~m.unknown, m.unknown.copy(), m.spec, m.origin_yaw)
    if p.suffix.lower() == '.npz':
        g = load_snapshot(p)
        return Truth((g.p_occ > threshold) & ~g.unknown, g.unknown, g.spec, g.yaw)
    g = load_grid(p)
    arr = _load_npy(p)
    # An array truth has unknown cells only where it says so (NaN or -1), never at 0.5.
    if arr.dtype == bool:
        unknown = np.zeros(arr.shape, dtype=bool)
    elif np.issubdtype(arr.dtype, np.integer):
        unknown = arr < 0
    else:
        unknown = ~np.isfinite(arr)
    return Truth((g.p_occ > threshold) & ~unknown, unknown, g.spec, g.yaw)


_SNAPSHOT_KEYS = ('p_occ', 'resolution', 'origin_x', 'origin_y')


def load_snapshot(path: str | os.PathLike[str]) -> Grid:
    """One map snapshot of a run (``snapshots/map_*.npz``)."""
    p = Path(path)
    try:
        with np.load(p, allow_pickle=False) as z:
            missing = [k for k in _SNAPSHOT_KEYS if k not in z.files]
            if missing:
                msg = f'snapshot {str(p)!r}: missing field {missing[0]!r}'
                raise MapFileError(msg)
            prob = np.asarray(z['p_occ'], dtype=np.float64)

            def scalar(key: str, kind: type, default: Any = None) -> Any:
                if key not in z.files:
                    return default
                v = z[key]
                if v.ndim != 0 and v.size != 1:
                    msg = f'snapshot {str(p)!r}: field {key!r} must be one number, got shape ' \
                          f'{v.shape}'
                    raise MapFileError(msg)
                return kind(v.reshape(()))

            res = scalar('resolution', float)
            ox, oy = scalar('origin_x', float), scalar('origin_y', float)
            yaw = scalar('origin_yaw', float, 0.0)
            stamp = scalar('stamp_ns', int, 0)
            update = scalar('update', int, -1)
            unknown = (np.asarray(z['unknown'], dtype=bool) if 'unknown' in z.files
                       else prob == 0.5)
    except MapFileError:
        raise
    except FileNotFoundError as err:
        msg = f'snapshot {str(p)!r} does not exist'
        raise MapFileError(msg) from err
    except (OSError, ValueError, KeyError, TypeError, EOFError, zipfile.BadZipFile) as err:
        msg = f'snapshot {str(p)!r} cannot be read ({type(err).__name__}: {err}); is it ' \
              f'complete?'
        raise MapFileError(msg) from err
    if not (math.isfinite(res) and res > 0):
        msg = f'snapshot {str(p)!r}: field \'resolution\' must be > 0, got {res!r}'
        raise MapFileError(msg)
    if prob.ndim != 2 or prob.size == 0:
        msg = f'snapshot {str(p)!r}: field \'p_occ\' must be a 2-D grid, got shape {prob.shape}'
        raise MapFileError(msg)
    spec = GridSpec(resolution=res, width=prob.shape[1], height=prob.shape[0], origin_x=ox,
                    origin_y=oy)
    prob = np.where(np.isfinite(prob), prob, 0.5)
    return Grid(prob, unknown, spec, yaw, {'source': str(p), 'stamp_ns': stamp,
                                           'update': update})


# ------------------------------------------------------------------------------- resampling

def _cell_centres_world(spec: GridSpec, yaw: float) -> tuple[np.ndarray, np.ndarray]:
    rows, cols = np.indices(spec.shape)
    lx = (cols + 0.5) * spec.resolution
    ly = (rows + 0.5) * spec.resolution
    c, s = math.cos(yaw), math.sin(yaw)
    return spec.origin_x + c * lx - s * ly, spec.origin_y + s * lx + c * ly


def _world_to_cell(spec: GridSpec, yaw: float, x: np.ndarray, y: np.ndarray
                   ) -> tuple[np.ndarray, np.ndarray]:
    dx, dy = x - spec.origin_x, y - spec.origin_y
    c, s = math.cos(yaw), math.sin(yaw)
    lx, ly = c * dx + s * dy, -s * dx + c * dy
    return (np.floor(ly / spec.resolution).astype(np.int64),
            np.floor(lx / spec.resolution).astype(np.int64))


def same_grid(a: GridSpec, ay: float, b: GridSpec, by: float) -> bool:
    tol = 1e-9 * max(a.resolution, b.resolution)
    return (a.shape == b.shape and abs(a.resolution - b.resolution) <= tol
            and abs(a.origin_x - b.origin_x) <= tol and abs(a.origin_y - b.origin_y) <= tol
            and abs(ay - by) <= 1e-12)


def resample_to(grid: Grid, spec: GridSpec, yaw: float = 0.0) -> Grid:
    """``grid`` on the cells of ``spec`` (see the module docstring for the rule)."""
    if same_grid(grid.spec, grid.yaw, spec, yaw):
        return grid
    h, w = spec.shape
    best = np.full(h * w, -np.inf)
    known = np.zeros(h * w, dtype=bool)
    hit = np.zeros(h * w, dtype=bool)
    # map cell centres -> target cells: max of the known cells' occupancy, known if any is
    # known (an unknown cell's 0.5 must not outvote known free cells beside it)
    mx, my = _cell_centres_world(grid.spec, grid.yaw)
    r, c = _world_to_cell(spec, yaw, mx, my)
    inside = (r >= 0) & (r < h) & (c >= 0) & (c < w)
    idx = (r * w + c)[inside]
    seen = ~grid.unknown[inside]
    np.maximum.at(best, idx[seen], grid.p_occ[inside][seen])
    known[idx[seen]] = True
    hit[idx] = True
    # the remaining target cells: the map cell under their centre
    tx, ty = _cell_centres_world(spec, yaw)
    sr, sc = _world_to_cell(grid.spec, grid.yaw, tx.ravel(), ty.ravel())
    gh, gw = grid.spec.shape
    under = (sr >= 0) & (sr < gh) & (sc >= 0) & (sc < gw) & ~hit
    best[under] = grid.p_occ[sr[under], sc[under]]
    known[under] = ~grid.unknown[sr[under], sc[under]]
    p = np.where(known, best, 0.5).reshape(h, w)
    unknown = (~known).reshape(h, w)
    return Grid(p, unknown, spec, yaw, dict(grid.meta, resampled=True))


# ---------------------------------------------------------------------------------- scoring

def score_on_truth(grid: Grid, truth: Truth, threshold: float = 0.5, unknown: str = 'negative',
                   positive: str = 'occupied') -> MapScore:
    """F2, precision and recall of ``grid`` against ``truth``, on the truth's grid."""
    if unknown not in UNKNOWN_MODES:
        msg = f'unknown must be one of {UNKNOWN_MODES}, got {unknown!r}'
        raise ConfigError(msg)
    if positive not in POSITIVE_CLASSES:
        msg = f'positive must be one of {POSITIVE_CLASSES}, got {positive!r}'
        raise ConfigError(msg)
    if not (0.0 < threshold < 1.0):
        msg = f'threshold must be in (0, 1), got {threshold!r}'
        raise ConfigError(msg)
    g = resample_to(grid, truth.spec, truth.yaw)
    prob = g.p_occ
    truth_pos = truth.occupied
    if positive == 'free':
        # predicted free: P(occupied) below 1 - threshold; true free: known and not a wall
        prob = 1.0 - prob
        truth_pos = ~truth.occupied & ~truth.unknown
    # Truth-unknown cells never count; the map's unknown cells are negative or left out.
    scored_unknown = truth.unknown.copy()
    if unknown == 'ignore':
        scored_unknown |= g.unknown
    else:
        prob = np.where(g.unknown, 0.0, prob)
    return f2_score(prob, truth_pos, threshold=threshold, unknown=scored_unknown,
                    unknown_is_negative=False)


_SNAP_RE = re.compile(r'^map_.*\.npz$')


def snapshot_paths(directory: str | os.PathLike[str]) -> list[Path]:
    """A run's snapshots: DIR/snapshots/map_*.npz (or DIR/map_*.npz), in name order."""
    d = Path(directory)
    if (d / 'snapshots').is_dir():
        d = d / 'snapshots'
    if not d.is_dir():
        msg = f'snapshot directory {str(d)!r} does not exist'
        raise MapFileError(msg)
    paths = sorted(p for p in d.iterdir() if _SNAP_RE.match(p.name))
    if not paths:
        msg = f'snapshot directory {str(d)!r} holds no map_*.npz files'
        raise MapFileError(msg)
    return paths


def time_average(values: np.ndarray, updates: np.ndarray) -> float:
    """Mean over map updates of a step function sampled at ``updates`` (each value holds until
    the next sample; the last for one update). Equal to the plain mean when every update was
    sampled."""
    values = np.asarray(values, dtype=np.float64)
    if len(values) == 0:
        return 0.0
    updates = np.asarray(updates, dtype=np.float64)
    if len(values) == 1 or np.any(np.diff(updates) <= 0):
        return float(values.mean())
    weights = np.append(np.diff(updates), 1.0)
    return float(np.sum(values * weights) / np.sum(weights))


def f2_over_time(directory: str | os.PathLike[str], truth: Truth, threshold: float = 0.5,
                 unknown: str = 'negative', positive: str = 'occupied') -> dict[str, Any]:
    """F2 of every snapshot of a run, its final value and its time (update) average."""
    series = []
    for i, path in enumerate(snapshot_paths(directory)):
        g = load_snapshot(path)
        s = score_on_truth(g, truth, threshold, unknown, positive)
        update = g.meta['update'] if g.meta['update'] >= 0 else i
        series.append({'file': path.name, 'update': int(update),
                       'stamp_ns': int(g.meta['stamp_ns']), 'f2': s.f2,
                       'precision': s.precision, 'recall': s.recall})
    series.sort(key=lambda e: (e['update'], e['stamp_ns']))
    f2 = np.array([e['f2'] for e in series])
    upd = np.array([e['update'] for e in series])
    return {'count': len(series), 'final_f2': float(f2[-1]),
            'mean_f2': time_average(f2, upd), 'series': series}


def evaluate_map(map_path: str | os.PathLike[str], truth_path: str | os.PathLike[str],
                 threshold: float = 0.5, unknown: str = 'negative', positive: str = 'occupied',
                 snapshots: str | os.PathLike[str] | None = None) -> dict[str, Any]:
    """Everything ``prior-slam evaluate map`` reports, as one JSON-ready dict."""
    truth = load_truth(truth_path)
    grid = load_grid(map_path)
    s = score_on_truth(grid, truth, threshold, unknown, positive)
    if s.tp + s.fp + s.fn + s.tn == 0:
        why = ('the truth has no known cell' if truth.unknown.all() else
               'no known cell of the map lies on a known cell of the truth (check both '
               'origins and resolutions)')
        msg = f'no cell of {str(truth_path)!r} was scored: {why}'
        raise MapFileError(msg)
    what = 'wall' if positive == 'occupied' else 'free'
    if s.tp + s.fn == 0:
        msg = (f'{str(truth_path)!r} has no {what} cell among the scored cells: F2, precision '
               f'and recall of the {what} class are undefined (use --positive '
               f'{"free" if positive == "occupied" else "occupied"}?)')
        raise MapFileError(msg)
    # a map that misses the truth's grid altogether scores F2 0 with unknown=negative: say so
    overlap = int((~resample_to(grid, truth.spec, truth.yaw).unknown & ~truth.unknown).sum())
    warnings = []
    if overlap == 0:
        warnings.append(f'no known cell of the map lies on a known cell of the truth: every '
                        f'truth {what} cell counts as missed (check both origins and '
                        f'resolutions)')
    out: dict[str, Any] = {
        'kind': 'map', 'map': str(map_path), 'truth': str(truth_path),
        'threshold': threshold, 'unknown': unknown, 'positive': positive,
        'truth_grid': {'resolution': truth.spec.resolution, 'width': truth.spec.width,
                       'height': truth.spec.height, 'origin': [truth.spec.origin_x,
                                                               truth.spec.origin_y, truth.yaw]},
        'resampled': not same_grid(grid.spec, grid.yaw, truth.spec, truth.yaw),
        'overlap_cells': overlap, 'warnings': warnings,
        **s.as_dict(),
    }
    if snapshots is not None:
        out['snapshots'] = f2_over_time(snapshots, truth, threshold, unknown, positive)
    return out


# ------------------------------------------------------------------------------ trajectories

def evaluate_trajectory(estimate: np.ndarray, reference: np.ndarray | None = None,
                        relations: np.ndarray | None = None, align: bool = True,
                        tolerance: float = 0.05, max_gap: float | None = None
                        ) -> dict[str, Any]:
    """ATE against a reference trajectory (aligned and unaligned) and/or the relations error.

    ``max_gap``: seconds between two poses of the interpolated trajectory beyond which a stamp
    between them is left out (None: core.trajectory_metrics.gap_limit; math.inf: no limit)."""
    if reference is None and relations is None:
        raise TrajectoryError('give a reference trajectory or a relations file')
    if not (math.isfinite(tolerance) and tolerance >= 0):
        msg = f'tolerance must be a number of seconds >= 0, got {tolerance!r}'
        raise ConfigError(msg)
    warnings: list[str] = []
    out: dict[str, Any] = {'kind': 'trajectory', 'poses': int(len(estimate)),
                           'tolerance': tolerance, 'warnings': warnings}
    if max_gap is not None and not (max_gap > 0):
        msg = f'max_gap must be a number of seconds > 0, got {max_gap!r}'
        raise ConfigError(msg)
    if reference is not None:
        unaligned: TrajectoryError2D = absolute_trajectory_error(estimate, reference, False,
                                                                 tolerance, max_gap)
        out['ate_unaligned'] = unaligned.as_dict()
        out['reference_poses'] = int(len(reference))
        if align:
            aligned = absolute_trajectory_error(estimate, reference, True, tolerance, max_gap)
            out['ate'] = aligned.as_dict()
            extent = float(np.hypot(*np.ptp(reference[:, 1:3], axis=0)))
            if extent < 0.2 and aligned.count >= 3:
                warnings.append(f'the reference hardly moves ({extent:.2f} m across): the '
                                f'SE(2) alignment\'s rotation is arbitrary; see the unaligned '
                                f'figures')
            if aligned.count < 3:
                warnings.append(f'only {aligned.count} pose(s) compared: the SE(2) alignment '
                                f'fits them (nearly) exactly, so the aligned ATE says little; '
                                f'see the unaligned one')
        else:
            out['ate'] = unaligned.as_dict()
        if unaligned.gap_skipped:
            sparse, dense, traj = (('reference', 'estimate', estimate)
                                   if len(reference) < len(estimate)
                                   else ('estimate', 'reference', reference))
            warnings.append(f'{unaligned.gap_skipped} {sparse} pose(s) fall in gaps of the '
                            f'{dense} longer than {_gap_text(max_gap, traj)} and are left out, '
                            f'not compared with a straight line across the gap (--max-gap)')
        # coverage in time, not in poses: a stop-and-read estimate is sparse but complete
        ref_t0, ref_t1 = float(np.min(reference[:, 0])), float(np.max(reference[:, 0]))
        est_t0, est_t1 = float(np.min(estimate[:, 0])), float(np.max(estimate[:, 0]))
        span = ref_t1 - ref_t0
        covered = max(0.0, min(ref_t1, est_t1) - max(ref_t0, est_t0))
        if span > 0 and covered < 0.5 * span:
            warnings.append(f'the estimate spans {covered:.1f} s of the reference\'s '
                            f'{span:.1f} s: the ATE is of that part only')
    if relations is not None:
        rel: RelationsError = relations_error(estimate, relations, tolerance, max_gap)
        out['relations'] = rel.as_dict()
        if rel.gap_skipped:
            warnings.append(f'{rel.gap_skipped} relation(s) have a stamp in a gap of the '
                            f'estimate longer than {_gap_text(max_gap, estimate)} and are left '
                            f'out (--max-gap)')
    return out


def _gap_text(max_gap: float | None, traj: np.ndarray) -> str:
    from prior_slam.core.trajectory_metrics import gap_limit

    return f'{gap_limit(traj) if max_gap is None else max_gap:.3g} s'


# ----------------------------------------------------------------------------------- tables

def format_table(rows: list[tuple[str, str]], title: str = '') -> str:
    """A two-column table for people."""
    width = max((len(k) for k, _ in rows), default=0)
    lines = [title] if title else []
    lines += [f'  {k:<{width}}  {v}' for k, v in rows]
    return '\n'.join(lines)


def map_report_table(r: dict[str, Any]) -> str:
    g = r['truth_grid']
    rows = [('F2', f"{r['f2']:.4f}"), ('precision', f"{r['precision']:.4f}"),
            ('recall', f"{r['recall']:.4f}"),
            ('TP / FP / FN / TN', f"{r['tp']} / {r['fp']} / {r['fn']} / {r['tn']}"),
            ('positive class', r['positive']), ('unknown cells', r['unknown']),
            ('threshold', f"{r['threshold']:g}"),
            ('truth grid', f"{g['width']} x {g['height']} cells of {g['resolution']:g} m"),
            ('map resampled', 'yes (by world coordinates)' if r['resampled'] else 'no')]
    text = format_table(rows, f"map {r['map']} against {r['truth']}")
    snaps = r.get('snapshots')
    if snaps:
        text += '\n' + format_table(
            [('snapshots', str(snaps['count'])), ('final F2', f"{snaps['final_f2']:.4f}"),
             ('time-averaged F2', f"{snaps['mean_f2']:.4f}")], 'F2 over time')
        text += '\n    update        F2  precision  recall'
        for e in snaps['series']:
            text += (f"\n  {e['update']:>8d}  {e['f2']:8.4f}  {e['precision']:9.4f}"
                     f"  {e['recall']:6.4f}")
    return text


def trajectory_report_table(r: dict[str, Any]) -> str:
    parts = []
    if 'ate' in r:
        a, u = r['ate'], r['ate_unaligned']
        rows = [('poses compared', str(a['count']))]
        if a['aligned']:
            rows += [('ATE RMSE (SE(2) aligned)', f"{a['rmse']:.4f} m"),
                     ('ATE mean / max (aligned)', f"{a['mean']:.4f} / {a['max']:.4f} m"),
                     ('yaw RMSE (aligned)', f"{a['rot_rmse_deg']:.3f} deg"),
                     ('alignment rotation', f"{a['align_yaw_deg']:.3f} deg")]
        rows += [('ATE RMSE (unaligned)', f"{u['rmse']:.4f} m"),
                 ('ATE mean / max (unaligned)', f"{u['mean']:.4f} / {u['max']:.4f} m"),
                 ('yaw RMSE (unaligned)', f"{u['rot_rmse_deg']:.3f} deg")]
        parts.append(format_table(rows, 'absolute trajectory error'))
    if 'relations' in r:
        e = r['relations']
        rows = [('relations used', f"{e['used']} of {e['total']}"),
                ('translational mean +- std', f"{e['trans_mean']:.4f} +- {e['trans_std']:.4f} m"),
                ('translational max', f"{e['trans_max']:.4f} m"),
                ('rotational mean +- std',
                 f"{e['rot_mean_deg']:.3f} +- {e['rot_std_deg']:.3f} deg"),
                ('rotational max', f"{e['rot_max_deg']:.3f} deg")]
        parts.append(format_table(rows, 'relations error (Kuemmerle et al. 2009)'))
    return '\n'.join(parts)
