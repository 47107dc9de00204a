"""`prior-slam discrepancy RUN_DIR`: where the building differs from its drawing.

Reads RUN_DIR/map_state.npz (the prior and posterior log-odds and the observation counts, as
``prior-slam slam`` and fastslam_node's save_map write it) and writes discrepancy.png (the map
with the changed regions coloured by kind and numbered) and discrepancy.json (the regions).
"""
from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Any

import numpy as np

from prior_slam.core.discrepancy import (CLASS_NAMES, GRID_VALUES, KIND_COLOURS, Discrepancy,
                                         DiscrepancyConfig, analyse)
from prior_slam.core.grid import expit
from prior_slam.errors import MapFileError
from prior_slam.io.atomic import atomic_path, refuse_existing, write_text_atomic
from prior_slam.io.mapio import load_map_state

_DEFAULTS = DiscrepancyConfig()


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument('run_dir', type=Path, metavar='RUN_DIR',
                        help='a `prior-slam slam` output directory (or a node output_dir)')
    parser.add_argument('-o', '--output-dir', type=Path, default=None,
                        help='where to write discrepancy.png/.json (default: RUN_DIR)')
    parser.add_argument('--force', action='store_true', help='replace existing outputs')
    parser.add_argument('--min-observations', type=int, default=_DEFAULTS.min_observations,
                        help='readings a cell needs before it is judged (default %(default)s)')
    parser.add_argument('--evidence-threshold', type=float,
                        default=_DEFAULTS.evidence_threshold,
                        help='log-odds the readings must add against the plan '
                             '(default %(default)s)')
    parser.add_argument('--tolerance', type=float, default=_DEFAULTS.tolerance,
                        help='m: a wall this close to its drawn place is not a change '
                             '(default %(default)s)')
    parser.add_argument('--merge-distance', type=float, default=_DEFAULTS.merge_distance,
                        help='m: changed cells this close form one region (default %(default)s)')
    parser.add_argument('--min-region-area', type=float, default=_DEFAULTS.min_region_area,
                        help='m^2: smaller regions are dropped (default %(default)s)')


def render_png(path: Path, disc: Discrepancy, logodds: np.ndarray, l0: np.ndarray,
               title: str = '') -> Path:
    """The posterior map in grey, the drawing's walls as a faint outline, regions in colour."""
    import matplotlib

    matplotlib.use('Agg')
    import matplotlib.pyplot as plt
    from matplotlib.patches import Patch

    spec = disc.spec
    p = expit(logodds)
    grey = 1.0 - p
    rgb = np.repeat(grey[:, :, None], 3, axis=2)
    drawn = l0 > disc.config.prior_margin
    rgb[drawn & (p < 0.5)] = 0.5 * rgb[drawn & (p < 0.5)] + 0.5 * np.array([0.75, 0.75, 0.75])
    for kind, colour in KIND_COLOURS.items():
        cells = np.isin(disc.labels, [r.id for r in disc.regions if r.kind == kind])
        rgb[cells] = colour
    extent = (spec.origin_x, spec.origin_x + spec.width * spec.resolution,
              spec.origin_y, spec.origin_y + spec.height * spec.resolution)
    w_m, h_m = spec.size_m
    scale = 8.0 / max(w_m, h_m)
    fig, ax = plt.subplots(figsize=(max(4.0, w_m * scale + 1.5), max(3.0, h_m * scale + 1.0)),
                           dpi=120)
    ax.imshow(rgb, origin='lower', extent=extent, interpolation='nearest')
    for r in disc.regions:
        x0, y0, x1, y1 = r.bbox
        ax.add_patch(plt.Rectangle((x0, y0), x1 - x0, y1 - y0, fill=False, lw=0.8,
                                   ec=KIND_COLOURS[r.kind]))
        ax.annotate(str(r.id), (x1, y1), color='black', fontsize=8, weight='bold',
                    bbox={'boxstyle': 'round,pad=0.15', 'fc': 'white',
                          'ec': KIND_COLOURS[r.kind], 'lw': 0.8})
    handles = [Patch(color=KIND_COLOURS['missing'], label='missing: drawn wall, seen free'),
               Patch(color=KIND_COLOURS['obstruction'],
                     label='obstruction: drawn free, seen occupied'),
               Patch(color=(0.875, 0.875, 0.875), label='drawn wall, not seen')]
    ax.legend(handles=handles, loc='upper center', bbox_to_anchor=(0.5, -0.08), ncol=3,
              fontsize=7, frameon=False)
    ax.set_xlabel('x (m)')
    ax.set_ylabel('y (m)')
    counts = disc.summary()
    ax.set_title(title or f'{counts["missing_regions"]} missing, '
                 f'{counts["obstruction_regions"]} obstruction regions', fontsize=9)
    fig.tight_layout()
    with atomic_path(path) as tmp:
        fig.savefig(tmp, format='png')
    plt.close(fig)
    return path


def run(args: argparse.Namespace) -> int:
    run_dir: Path = args.run_dir
    if not run_dir.is_dir():
        msg = f'run directory {str(run_dir)!r} does not exist'
        raise MapFileError(msg)
    state = load_map_state(run_dir / 'map_state.npz')
    config = DiscrepancyConfig(min_observations=args.min_observations,
                               evidence_threshold=args.evidence_threshold,
                               tolerance=args.tolerance, merge_distance=args.merge_distance,
                               min_region_area=args.min_region_area)
    if not (np.abs(state.l0) > config.prior_margin).any():
        msg = (f'map state {str(run_dir / "map_state.npz")!r} has no prior (l0 is uninformative '
               f'everywhere): run with --prior to compare against a drawing')
        raise MapFileError(msg)
    out_dir: Path = args.output_dir or run_dir
    png = refuse_existing(out_dir / 'discrepancy.png', args.force)
    js = refuse_existing(out_dir / 'discrepancy.json', args.force)
    disc = analyse(state.l0, state.logodds, state.counts, state.spec, config)
    doc: dict[str, Any] = disc.to_dict()
    doc['grid_values'] = {CLASS_NAMES[c]: v for c, v in GRID_VALUES.items()}
    write_text_atomic(js, json.dumps(doc, indent=2) + '\n')
    render_png(png, disc, state.logodds, state.l0)
    s = disc.summary()
    print(f'{s["missing_regions"]} missing and {s["obstruction_regions"]} obstruction regions; '
          f'wrote {png} and {js}')
    for r in disc.regions:
        print(f'  #{r.id} {r.kind:<11} {r.area:6.2f} m^2 at ({r.centroid[0]:.2f}, '
              f'{r.centroid[1]:.2f}) confidence {r.confidence:.2f}')
    return 0
